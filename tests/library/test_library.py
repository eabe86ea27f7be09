"""The library without its extras: it trains on its own, and a layer used without its extra names the extra.

The packages of the extras are installed here (``make install`` installs ``all``); a subprocess makes one of them
absent the way Python itself knows absence (``sys.modules[name] = None``: ``import`` raises ``ImportError`` and
``importlib.util.find_spec`` returns None), so what a core-only install sees is what these tests see.
``tests/library/core_only.py`` is the same check for a real core-only environment (README, "Installing").
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_dsr.extras import EXTRAS, MissingExtraError, missing_modules, require_extra
from sb3_dsr.svea import footage
from sb3_dsr.svea.augmentations import FootageOverlay

REPO = Path(__file__).resolve().parents[2]


def run_without(modules: tuple[str, ...], code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter in which ``modules`` cannot be imported."""
    prelude = "import sys\n" + "".join(f"sys.modules[{name!r}] = None\n" for name in modules)
    return subprocess.run([sys.executable, "-c", prelude + code], capture_output=True, text=True, cwd=REPO)


def test_drq_dsr_and_drq_train_without_importing_any_extra():
    """DrQDSR and DrQ train 50 steps on a pixel env defined in the script, and neither ``import sb3_dsr`` nor the
    training imports a package of the envs, zoo or research extras (beyond what SB3 imports on its own)."""
    result = subprocess.run(
        [sys.executable, "tests/library/core_only.py", "--beyond-sb3"], capture_output=True, text=True, cwd=REPO
    )
    assert result.returncode == 0, result.stderr
    assert "DrQDSR: 50 steps" in result.stdout and "core only: ok" in result.stdout


@pytest.mark.parametrize(
    ("missing", "code", "extra"),
    [
        (("dm_control",), "import envs", "envs"),
        (("highway_env",), "import envs", "envs"),
        (("rl_zoo3",), "import sb3_dsr.zoo.experiment", "zoo"),
        (("scipy",), "import sb3_dsr.experiments.runner", "research"),
        (("matplotlib",), "import sb3_dsr.analysis.probe", "research"),
    ],
)
def test_a_layer_without_its_extra_names_the_extra(missing, code, extra):
    result = run_without(missing, code)
    assert result.returncode != 0
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("sb3_dsr.extras.MissingExtraError") and f"'{extra}' extra" in last, result.stderr
    assert f'pip install "sb3-dsr[{extra}]"' in last and missing[0] in last


def test_the_zoo_command_without_rl_zoo3_names_the_zoo_extra():
    """``python -m sb3_dsr.zoo train --algo drq_dsr ...`` without rl-zoo3: exit code 2, the extra on stderr."""
    code = "from sb3_dsr.zoo.cli import main; sys.exit(main(['train', '--algo', 'drq_dsr', '--env', 'Pendulum-v1']))"
    result = run_without(("rl_zoo3",), code)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "'zoo' extra" in result.stderr and 'pip install "sb3-dsr[zoo]"' in result.stderr


def test_the_library_imports_without_any_extra():
    """With every extra's package absent, ``sb3_dsr`` and its algorithms, buffer and augmentations import."""
    absent = tuple(sorted({name for names in EXTRAS.values() for name in names}))
    code = "from sb3_dsr import DrQDSR, DrQ, CURL, PAD, SVEA, SequenceReplayBuffer, random_shift; print('ok')"
    result = run_without(absent, code)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr


@pytest.mark.extra("zoo")
@pytest.mark.extra("envs")
def test_require_extra_checks_without_importing():
    assert missing_modules("zoo") == []  # every extra is installed here
    require_extra("envs", "this test")
    with pytest.raises(ValueError, match="'gpu' is not an extra of sb3-dsr: use one of"):
        missing_modules("gpu")
    assert issubclass(MissingExtraError, ImportError)  # code that catches ImportError keeps working


def test_the_overlay_takes_its_footage_from_the_registered_source():
    """The library's overlay knows no environments: with no source it says how to get one; a source given or
    registered (``import envs`` registers its footage) is what it blends with."""
    frames = np.full((2, 8, 8, 3), 200, np.uint8)
    previous = footage.register_footage_source(None)
    try:
        with pytest.raises(LookupError, match=r"import envs \(sb3-dsr's 'envs' extra"):
            FootageOverlay()(th.zeros(1, 3, 8, 8, dtype=th.uint8))
        given = FootageOverlay(alpha=0.5, source=lambda *args: [frames])
        assert given(th.zeros(1, 3, 8, 8, dtype=th.uint8)).unique().tolist() == [100]
        footage.register_footage_source(lambda *args: [frames])
        assert FootageOverlay(alpha=1.0)(th.zeros(1, 6, 8, 8, dtype=th.uint8)).unique().tolist() == [200]
        with pytest.raises(TypeError, match="a footage source is a callable"):
            footage.register_footage_source("envs.videos")  # type: ignore[arg-type]
    finally:
        footage.register_footage_source(previous)


@pytest.mark.extra("envs")
def test_import_envs_registers_its_footage_for_the_overlay():
    import envs  # noqa: F401

    assert footage.footage_source().__module__ == "envs"


def test_the_saved_zip_table_and_the_zoo_table_name_the_same_algorithms():
    """The library's table of saved zips (whose ``load`` hint names rl-zoo3's ``--algo``) and the zoo's table of
    algorithms agree, so the library needs no import of the zoo for the hint."""
    from sb3_dsr.common.persistence import MODEL_CLASSES
    from sb3_dsr.zoo.registration import ALGORITHMS

    assert {name: f"{module}:{cls}" for name, (module, cls, _) in MODEL_CLASSES.items()} == ALGORITHMS
