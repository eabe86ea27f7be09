"""The optional layers of sb3-dsr and the packages each needs: a clear error where one is used without its extra.

The library needs stable-baselines3, gymnasium, torch and numpy; the layers above it come with extras
(``setup.cfg``, docs/installing.md): ``envs`` (:mod:`envs`), ``zoo`` (:mod:`sb3_dsr.zoo`), ``research``
(:mod:`sb3_dsr.experiments`, :mod:`sb3_dsr.analysis`, ``benchmarks/``) and ``all``. A layer's entry module calls
:func:`require_extra` first: it looks the packages up without importing them. Imports only the standard library.
"""

from __future__ import annotations

import importlib.util

__all__ = ["EXTRAS", "MissingExtraError", "missing_modules", "require_extra"]

#: extra -> the import names that a layer's code needs at import time (what ``require_extra`` checks).
EXTRAS: dict[str, tuple[str, ...]] = {
    "envs": ("dm_control", "mujoco", "highway_env", "cv2", "av"),
    "zoo": ("rl_zoo3", "yaml"),
}
EXTRAS["research"] = ("scipy", "matplotlib", "sklearn", *EXTRAS["zoo"], *EXTRAS["envs"])


class MissingExtraError(ImportError):
    """A layer of sb3-dsr was used without the extra that installs its packages; the message names the extra."""


def missing_modules(extra: str) -> list[str]:
    """The import names of :data:`EXTRAS` ``[extra]`` that this environment cannot import."""
    if extra not in EXTRAS:
        raise ValueError(f"{extra!r} is not an extra of sb3-dsr: use one of {sorted(EXTRAS)}.")
    missing = []
    for name in EXTRAS[extra]:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):  # a broken package, or one whose __spec__ is None
            found = False
        if not found:
            missing.append(name)
    return missing


def require_extra(extra: str, what: str) -> None:
    """Raise :class:`MissingExtraError`, naming ``what`` needs it (e.g. ``"the environments of envs"``), if a
    package of ``extra`` (a key of :data:`EXTRAS`) is missing."""
    missing = missing_modules(extra)
    if missing:
        raise MissingExtraError(
            f"{what} needs sb3-dsr's '{extra}' extra, and this environment lacks {', '.join(missing)}: "
            f'install it with pip install "sb3-dsr[{extra}]" (from a checkout: pip install -e ".[{extra}]").',
            name=missing[0],
        )
