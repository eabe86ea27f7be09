"""Test-wide settings: MuJoCo renders offscreen through EGL, torch stays on one thread per worker, and every test
file is on one layer of the package (:data:`TEST_LAYERS`).

``pytest --layer library tests`` collects only the library's test files (``make test-lib``, which runs them in an
environment with only the core install): the other files are not even imported, since their imports need the
extras. A test of a library file that needs an extra's package says so with ``@pytest.mark.extra("envs")`` and is
skipped, naming the extra, where it is missing.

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


#: The layer of each test file (the package's layers: tests/test_imports.py FLOORS): library (the algorithms, the
#: buffer, the augmentations: core install only), envs, zoo (rl-zoo3), research (grids, runner, report, probes,
#: benchmarks, docs). A new test file joins one here (tests/test_imports.py fails on a file without a layer; such a
#: file still runs in make test, in no --layer run).
TEST_LAYERS = {
    "library": (
        "test_atomic test_augmentations test_buffers test_cores test_cpu_fast test_curl test_drq test_drq_dsr "
        "test_dsr_config test_dtft test_imports test_library test_losses test_memory test_pad test_provenance "
        "test_sb3_conformance test_svea"
    ).split(),
    "envs": "test_davis test_dmc test_dmcgb test_driving test_integration test_videos".split(),
    "zoo": "test_eval_conditions test_zoo test_zoo_tools".split(),
    "research": (
        "test_dmc_probe test_docs test_gpu_check test_grids test_model_classes test_probe test_report test_runner "
        "test_stats test_toy_grids"
    ).split(),
}
LAYER_OF = {stem: layer for layer, stems in TEST_LAYERS.items() for stem in stems}


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--layer", choices=sorted(TEST_LAYERS), default=None, help="collect only the test files of this layer"
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "extra(name): needs the packages of sb3-dsr's extra NAME; skipped without")


def pytest_ignore_collect(collection_path, config: pytest.Config) -> bool | None:  # noqa: ANN001
    layer = config.getoption("--layer")
    if collection_path.suffix != ".py" or not collection_path.name.startswith("test_"):
        return None
    return True if layer is not None and LAYER_OF.get(collection_path.stem) != layer else None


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
