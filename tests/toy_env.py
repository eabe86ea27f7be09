"""The toy pixel env (envs/toy.py) for the library's tests, also where the ``envs`` extra is not installed.

``import envs`` needs that extra (it is the environments' layer); ``envs/toy.py`` itself needs only numpy and
gymnasium, so without the extra the library's tests load that file on its own, the same code, as
``envs_toy_standalone``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from sb3_dsr.extras import MissingExtraError

try:
    from envs.toy import PixelPointMassEnv
except MissingExtraError:
    _spec = importlib.util.spec_from_file_location(
        "envs_toy_standalone", Path(__file__).resolve().parents[1] / "envs" / "toy.py"
    )
    _toy = importlib.util.module_from_spec(_spec)
    sys.modules[_spec.name] = _toy
    _spec.loader.exec_module(_toy)
    PixelPointMassEnv = _toy.PixelPointMassEnv

__all__ = ["PixelPointMassEnv"]
