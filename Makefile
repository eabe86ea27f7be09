# sb3-dsr: every command a user or CI types. `make train` and `make test` set up .venv first.
SHELL := /bin/bash
VENV ?= .venv
PYTHON ?= $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

ENV ?= DistractingDMC-reacher-easy-v0
ALGO ?= drq_dsr
STEPS ?= 20000
SEED ?= 0
LOGDIR ?= logs

.PHONY: install test lint format train bench-speed bench-envs obs-grid bench-dmc bench-driving bench-mini report clean

$(STAMP): setup.cfg constraints.txt
	test -x $(PYTHON) || python3 -m venv $(VENV)
	$(PYTHON) -m pip install -q --upgrade pip
	$(PYTHON) -m pip install -q -c constraints.txt -e ".[test,report]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PYTHON) -m ruff check sb3_dsr envs tests benchmarks
	$(PYTHON) -m pytest -q --durations=15 tests

lint: $(STAMP)
	$(PYTHON) -m ruff check sb3_dsr envs tests benchmarks
	$(PYTHON) -m ruff format --check sb3_dsr envs tests benchmarks

format: $(STAMP)
	$(PYTHON) -m ruff check --fix sb3_dsr envs tests benchmarks
	$(PYTHON) -m ruff format sb3_dsr envs tests benchmarks

# The README's main job: a short DrQDSR run on a DistractingDMC task with the offline videos.
train: $(STAMP)
	$(PYTHON) -m sb3_dsr.train --algo $(ALGO) --env $(ENV) --steps $(STEPS) --seed $(SEED) --log-dir $(LOGDIR)

bench-speed: $(STAMP)
	$(PYTHON) benchmarks/bench_speed.py

bench-envs: $(STAMP)
	$(PYTHON) benchmarks/bench_envs.py

obs-grid: $(STAMP)
	$(PYTHON) benchmarks/obs_grid.py --out docs/observations.png

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
