"""Test-wide settings: MuJoCo renders offscreen through EGL, torch stays on one thread per worker.

The test files live in one folder per layer of the package (:data:`TEST_LAYERS`): ``tests/library`` (the
algorithms, the buffer, the augmentations: core install only), ``tests/envs``, ``tests/zoo`` (rl-zoo3) and
``tests/research`` (grids, runner, report, probes, benchmarks, docs). ``pytest tests/library`` (``make test-lib``,
in an environment with only the core install) imports none of the others, whose imports need the extras. A
library test that needs an extra's package says so with ``@pytest.mark.extra("envs")`` and is skipped, naming the
extra, where it is missing.

``make test`` runs the tests in two pytest-xdist workers (one per core of the 2-core machines this project runs
on): each worker, and every subprocess a test starts, keeps torch on one thread, since two threads per process on
two busy cores wait for each other (docs/speed.md).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
if "PYTEST_XDIST_WORKER" in os.environ:
    os.environ["OMP_NUM_THREADS"] = "1"  # inherited by the subprocesses the tests start
    import torch

    torch.set_num_threads(1)

import pytest  # noqa: E402

# Modules whose tests share a module-scoped fixture (a trained model, a finished run): each runs in one worker, in
# one piece, so the fixture is built once (`--dist loadgroup`); every other test is scheduled on its own.
SHARED_FIXTURE_MODULES = frozenset({"test_dmc_probe", "test_pad", "test_probe", "test_runner", "test_zoo"})


#: The folders of tests/, one per layer of the package (tests/library/test_imports.py FLOORS), bottom to top.
TEST_LAYERS = ("library", "envs", "zoo", "research")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "extra(name): needs the packages of sb3-dsr's extra NAME; skipped without")


def pytest_runtest_setup(item: pytest.Item) -> None:
    for marker in item.iter_markers("extra"):
        from sb3_dsr.extras import missing_modules

        missing = missing_modules(marker.args[0])
        if missing:
            pytest.skip(
                f"needs sb3-dsr's '{marker.args[0]}' extra (missing {', '.join(missing)}): pip install -e \".[{marker.args[0]}]\""
            )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.stem in SHARED_FIXTURE_MODULES:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))
    # Longest work first (the shared-fixture modules, then the slow tests), so that the two workers finish
    # together. A stable sort keeps each shared-fixture module's tests contiguous, as its fixture needs.
    items.sort(key=lambda item: (item.path.stem not in SHARED_FIXTURE_MODULES, item.get_closest_marker("slow") is None))
