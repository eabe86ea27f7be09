# sb3-dsr: every command a user or CI types. `make train` and `make test` set up .venv first.
SHELL := /bin/bash
VENV ?= .venv
PYTHON ?= $(VENV)/bin/python
STAMP ?= $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

ENV ?= DistractingDMC-reacher-easy-v0
ALGO ?= drq_dsr
SEED ?= 0
LOGDIR ?= logs
THREADS ?= 1

.PHONY: install gpu-wheels test test-fast test-lib test-zoo-oldest footage video-table davis driving-reference lint format train bench-train bench-speed bench-memory bench-zoo-hook bench-envs obs-grid driving-strip bench-dmc bench-driving bench-mini bench-gen bench-toy bench-smoke collect evidence report report-docs clean

# Every layer (setup.cfg's extras: envs, zoo, research, ray) and the test tools. An editable install cannot carry
# the rl-zoo3 start-up hook (sb3_dsr_zoo.pth): install-hook writes it.
$(STAMP): setup.cfg setup.py constraints.txt
	test -x $(PYTHON) || python3 -m venv $(VENV)
	$(PYTHON) -m pip install -q --upgrade pip
	$(PYTHON) -m pip install -q -c constraints.txt -e ".[all,test]"
	$(PYTHON) -m sb3_dsr.zoo install-hook
	touch $(STAMP)

install: $(STAMP)

# benchmarks/gpu_check.sh on a borrowed GPU machine that reaches no package registry (Python 3.12 with torch,
# numpy, scipy, matplotlib, opencv): the wheels of benchmarks/gpu_wheels.txt, versions from constraints.txt, go to
# GPU_WHEELS (carry it with the working tree: 64 MiB in all); gpu_check.sh installs them when it finds the folder.
GPU_WHEELS ?= .cache/gpu-wheels
GPU_WHEEL_TAGS = --only-binary=:all: --python-version 3.12 --implementation cp --platform manylinux2014_x86_64 \
	--platform manylinux_2_17_x86_64 --platform manylinux_2_28_x86_64
gpu-wheels:
	rm -rf $(GPU_WHEELS) && mkdir -p $(GPU_WHEELS)
	$(if $(wildcard $(PYTHON)),$(PYTHON),python3) -m pip download -q --no-deps $(GPU_WHEEL_TAGS) -c constraints.txt \
		-r benchmarks/gpu_wheels.txt -d $(GPU_WHEELS)
	@wheels=$$(du -cb $(GPU_WHEELS)/*.whl | tail -1 | cut -f1); tree=$$(git ls-files -z | xargs -0 du -cb | tail -1 | cut -f1); \
	total=$$((wheels + tree)); limit=$$((64 * 1024 * 1024)); \
	echo "$(GPU_WHEELS): $$(ls $(GPU_WHEELS)/*.whl | wc -l) wheels, $$((wheels / 1024)) KiB; working tree $$((tree / 1024)) KiB;" \
		"together $$((total / 1024)) KiB of the $$((limit / 1024)) KiB that travel"; \
	if [ $$total -le $$limit ]; then echo "fits: carry $(GPU_WHEELS) ($$(((limit - total) / 1024)) KiB to spare)"; \
	else echo "does not fit: $$(((total - limit) / 1024)) KiB over; trim benchmarks/gpu_wheels.txt"; exit 1; fi

# Everything; test-fast leaves out the tests marked slow (real training runs). TEST_WORKERS pytest-xdist workers,
# one per core, tests sharing a module fixture in one worker (conftest.py); TEST_WORKERS=0 runs serially.
TEST_WORKERS ?= 2
PYTEST_PARALLEL = $(if $(filter 0,$(TEST_WORKERS)),,-n $(TEST_WORKERS) --dist loadgroup)
test: $(STAMP)
	$(PYTHON) -m ruff check sb3_dsr envs tests benchmarks
	$(PYTHON) -m pytest -q $(PYTEST_PARALLEL) --durations=15 tests

test-fast: $(STAMP)
	$(PYTHON) -m pytest -q $(PYTEST_PARALLEL) --durations=10 -m "not slow" tests

# The library's tests alone (tests/library), less the slow ones, in LIB_VENV: only the core install
# (pip install -e ., no extra) and the test runner, so that they show the library needs no extra's package.
LIB_VENV ?= .venv-lib
LIB_STAMP = $(LIB_VENV)/.installed-stamp
$(LIB_STAMP): setup.cfg setup.py constraints.txt
	test -x $(LIB_VENV)/bin/python || python3 -m venv $(LIB_VENV)
	$(LIB_VENV)/bin/python -m pip install -q -c constraints.txt -e . pytest pytest-timeout pytest-xdist
	touch $(LIB_STAMP)

test-lib: $(LIB_STAMP)
	$(LIB_VENV)/bin/python -m pytest -q $(PYTEST_PARALLEL) --durations=5 -m "not slow" tests/library

# The rl-zoo3 and runner tests (train, enjoy, record_video, resume, -optimize, plots) again under the oldest
# rl-zoo3 that setup.cfg allows (the newest is what `make test` gets), less the evidence-step and Table 1 tests
# (their runs take the same rl-zoo3 path as the runner tests'; what they add is our code):
# that version goes into its own folder, put before site-packages on PYTHONPATH; nothing else changes.
ZOO_OLDEST ?= 2.8.0
ZOO_OLDEST_DIR ?= .cache/rl-zoo3-$(ZOO_OLDEST)
ZOO_OLDEST_PATH = PYTHONPATH=$(CURDIR)/$(ZOO_OLDEST_DIR)$(if $(PYTHONPATH),:$(PYTHONPATH))
test-zoo-oldest: $(STAMP)
	test -f $(ZOO_OLDEST_DIR)/rl_zoo3/__init__.py || $(PYTHON) -m pip install -q --no-deps --target $(ZOO_OLDEST_DIR) rl-zoo3==$(ZOO_OLDEST)
	$(ZOO_OLDEST_PATH) $(PYTHON) -c "import importlib.metadata as m, rl_zoo3; assert m.version('rl-zoo3') == '$(ZOO_OLDEST)', m.version('rl-zoo3'); print('rl-zoo3', m.version('rl-zoo3'), 'from', rl_zoo3.__file__)"
	$(ZOO_OLDEST_PATH) $(PYTHON) -m pytest -q $(PYTEST_PARALLEL) --durations=5 tests/zoo/test_zoo.py tests/zoo/test_zoo_tools.py \
		tests/research/test_runner.py -k "not evidence_step and not table1"

lint: $(STAMP)
	$(PYTHON) -m ruff check sb3_dsr envs tests benchmarks
	$(PYTHON) -m ruff format --check sb3_dsr envs tests benchmarks

format: $(STAMP)
	$(PYTHON) -m ruff check --fix sb3_dsr envs tests benchmarks
	$(PYTHON) -m ruff format sb3_dsr envs tests benchmarks

# The main job: DrQDSR on a DistractingDMC task (training videos), evaluated on the unseen test videos, through
# rl-zoo3 with the project's hyperparameters (hyperparams/$(ALGO).yml) and a progress bar. It ends with a
# summary (the evaluation return, where the logs and model are, how to watch the agent) and writes
# learning_curve.png and agent.gif next to the model. The budget is sized for about 10 minutes on 2 cores:
# STEPS agent steps (x4 frames), of which the first 1000 are random (learning_starts), batch 32 instead of
# Table A1's 256, 64x64 frames instead of 84x84 (ENV_KWARGS, the mini grid's settings; on another ENV the
# YAML's own env_kwargs unless ENV_KWARGS is given, since rl-zoo3's --env-kwargs replaces them all),
# EVAL_EPISODES test episodes every EVAL_FREQ steps. Torch threads: THREADS if given, else one per core that is
# idle over the second before the start (sb3_dsr/zoo/cores.py; two threads on two busy cores were 8x slower
# per gradient step than one, on idle cores 1.7x faster); the summary prints the count.
# Training stops once TIME_LIMIT minutes have passed since the start (after a checkpoint; the summary follows and
# says so), so that the job ends within about 10 minutes on a CPU slower than those measured; TIME_LIMIT= trains
# all STEPS. STEPS=125000 TRAIN_ARGS= ENV_KWARGS= TIME_LIMIT= is the paper's run. A killed or stopped run resumes:
# python -m sb3_dsr.zoo resume <run dir>.
STEPS ?= 2250
TIME_LIMIT ?= 9
EVAL_FREQ ?= 450
EVAL_EPISODES ?= 5
SAVE_FREQ ?= 1000
TRAIN_ARGS ?= -params batch_size:32
MAIN_JOB_ENV_KWARGS = action_repeat:4 size:64 "distraction:'hard'" "protocol:'paper'" "videos:'train'"
ENV_KWARGS ?= $(if $(filter DistractingDMC-reacher-easy-v0,$(ENV)),$(MAIN_JOB_ENV_KWARGS))
IDLE_CORES = $(shell $(PYTHON) -m sb3_dsr.zoo.cores)
TRAIN_THREADS = $(if $(filter command line environment environment override,$(origin THREADS)),$(THREADS),$(IDLE_CORES))
train: $(STAMP)
	$(PYTHON) -m sb3_dsr.zoo train --algo $(ALGO) --env $(ENV) -n $(STEPS) --seed $(SEED) -f $(LOGDIR) \
		--eval-freq $(EVAL_FREQ) --eval-episodes $(EVAL_EPISODES) --save-freq $(SAVE_FREQ) \
		--num-threads $(TRAIN_THREADS) --progress $(if $(TIME_LIMIT),--time-limit $(TIME_LIMIT)) \
		$(if $(ENV_KWARGS),--env-kwargs $(ENV_KWARGS)) $(TRAIN_ARGS)

# Experiment grids (sb3_dsr/experiments/grids.py) through the runner: runs whose results are in
# results/<grid>/ are skipped, finished ones are copied there, killed ones resume from their last checkpoint;
# RAY=auto (or $$RAY_ADDRESS) runs them on a Ray cluster; DEVICE=cuda puts new runs on the GPU (JOBS of them share
# it), GPUS_PER_RUN=0.25 gives each Ray task a share of one. `make report` renders results/$(GRID).
JOBS ?= 1
RESULTS ?= results
RUNNER = $(PYTHON) -m sb3_dsr.experiments.runner --jobs $(JOBS) --threads $(THREADS) $(if $(RAY),--ray $(RAY)) \
	$(if $(DEVICE),--device $(DEVICE)) $(if $(GPUS_PER_RUN),--gpus-per-run $(GPUS_PER_RUN))
# Table 1: six DistractingDMC tasks x 3 seeds x {drq, drq_dsr, curl, pad}, 500K frames each.
bench-dmc: $(STAMP)
	$(RUNNER) dmc --root $(LOGDIR)/dmc --results $(RESULTS)/dmc
# Table 2: DrivingDistracted-v0 x 3 seeds x {drq, drq_dsr, curl, pad}, 400K frames each.
bench-driving: $(STAMP)
	$(RUNNER) driving --root $(LOGDIR)/driving --results $(RESULTS)/driving
# Table 1 sized for a CPU: reacher-easy x 3 seeds x {drq, drq_dsr}, 50K frames at 64x64, batch 32 (~2 h on 2 cores).
bench-mini: JOBS = 2
bench-mini: $(STAMP)
	$(RUNNER) mini --root $(LOGDIR)/mini --results $(RESULTS)/mini
	$(MAKE) evidence GRID=mini
# The pre-registered generalisation grid (results/gen/PROTOCOL.md): walker-walk x 5 seeds x {drq, drq_dsr} and the
# finger-spin pilot, 50K frames, four evaluation conditions; bf16 on every run, so only where bf16 is native.
bench-gen: JOBS = 2
bench-gen: $(STAMP)
	$(RUNNER) gen --root $(LOGDIR)/gen --results $(RESULTS)/gen
# The pipeline end to end in about half an hour: reacher-easy x 2 seeds x {drq, drq_dsr}, 12K frames.
bench-smoke: $(STAMP)
	$(RUNNER) smoke --root $(LOGDIR)/smoke --results $(RESULTS)/smoke
# The pre-registered toy grids (results/toy_bridge/PROTOCOL.md, results/toy_terms/PROTOCOL.md): the walk from the
# noise toy toward DistractingDMC (B0-B3) and its term ablation, about 20-60 s of a core per run; results/GRID/runs.jsonl.
TOY_GRIDS = toy_bridge toy_terms
bench-toy: $(STAMP)
	$(PYTHON) -m sb3_dsr.experiments.toy_grids run toy_bridge --workers 2
	$(PYTHON) -m sb3_dsr.experiments.toy_grids run toy_terms --workers 2
# Copy the finished runs of GRID from its logs into results/GRID (the runner does this after every run).
GRID ?= mini
collect: $(STAMP)
	$(RUNNER) $(GRID) --root $(LOGDIR)/$(GRID) --results $(RESULTS)/$(GRID) --collect-only
# State probe, background-invariance score and t-SNE of every finished DistractingDMC run of GRID whose model is
# here, into results/GRID (what is there is skipped). The runner does it after each run; this catches up.
evidence: $(STAMP)
	$(PYTHON) -m sb3_dsr.experiments.evidence $(GRID) --root $(LOGDIR)/$(GRID) --results $(RESULTS)/$(GRID) \
		--threads $(THREADS)
# Markdown tables (mean ± s.e., best and final evaluation; IQM with 95% bootstrap CI; probe, invariance and
# t-SNE tables where the evidence step wrote them) and learning curves.
REPORT_IN ?= $(RESULTS)/$(GRID)
REPORT_OUT ?= reports/$(GRID)
report: $(STAMP)
	$(if $(filter $(GRID),$(TOY_GRIDS)),$(PYTHON) -m sb3_dsr.experiments.toy_grids report $(GRID) --out $(REPORT_OUT)/report.md,$(PYTHON) -m sb3_dsr.experiments.report $(REPORT_IN) --out $(REPORT_OUT) --grid $(GRID))
# The committed report of GRID (docs/results/GRID/: report.md and its PNGs) from the committed results/GRID; run it
# after committing a run. tests/research/test_docs.py checks that the committed report.md is what this makes.
REPORT_DOCS_IN = $(shell $(PYTHON) -c "from sb3_dsr.experiments.grids import report_inputs; print(*report_inputs('$(GRID)'))")
report-docs: $(STAMP)
	$(if $(filter $(GRID),$(TOY_GRIDS)),$(PYTHON) -m sb3_dsr.experiments.toy_grids report $(GRID) --out docs/results/$(GRID)/report.md,$(PYTHON) -m sb3_dsr.experiments.report $(REPORT_DOCS_IN) --out docs/results/$(GRID) --grid $(GRID))

# Gradient steps/s at batch 256 (stock SAC, DrQ variants, DrQDSR), then replay memory per transition.
bench-speed: $(STAMP)
	$(PYTHON) benchmarks/bench_speed.py
	$(PYTHON) benchmarks/bench_memory.py

bench-memory: $(STAMP)
	$(PYTHON) benchmarks/bench_memory.py

# What one step of `make train` costs (1 vs 2 torch threads), and the main job's projected wall time.
bench-train: $(STAMP)
	$(PYTHON) benchmarks/bench_train_budget.py

# Interpreter-start cost of the rl-zoo3 hook (sb3_dsr_zoo.pth), with and without it.
bench-zoo-hook: $(STAMP)
	$(PYTHON) benchmarks/bench_zoo_hook.py

# Agent steps/s: dm_control default vs ours (clean, hard), then highway-fast-v0 vs DrivingDistracted.
bench-envs: $(STAMP)
	$(PYTHON) benchmarks/bench_envs.py
	$(PYTHON) benchmarks/bench_driving.py --check

obs-grid: $(STAMP)
	$(PYTHON) benchmarks/obs_grid.py --out docs/observations.png

driving-strip: $(STAMP)
	$(PYTHON) benchmarks/driving_strip.py --out docs/driving.png

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .cache

# The Debian packages that ship the offline test footage (opencv-doc, visp-images-data); needs root.
footage:
	apt-get install -y --no-install-recommends opencv-doc visp-images-data

# The labelled table of every offline background sequence (docs/environments-dmc.md).
video-table: $(STAMP)
	$(PYTHON) -m envs.videos table

# DAVIS 2017 trainval 480p into DAVIS_ROOT (resumable, verified); prints the export line.
DAVIS_ROOT ?= data/davis
davis: $(STAMP)
	$(PYTHON) -m envs.davis fetch $(DAVIS_ROOT)

# Idle, random, constant throttle and highway-env's IDM/MOBIL driver on the same seeds (docs/environments-driving.md).
driving-reference: $(STAMP)
	$(PYTHON) benchmarks/driving_reference_policies.py --check
