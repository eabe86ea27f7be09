"""The optional layers of sb3-dsr and the packages each needs: a clear error where one is used without its extra.

``pip install sb3-dsr`` installs the library (the algorithms, the buffer, the augmentations) on
stable-baselines3, gymnasium, torch and numpy. The layers above it come with extras (``setup.cfg``):

* ``envs``: the environments of :mod:`envs` (dm-control, MuJoCo, highway-env, OpenCV, PyAV, the footage);
* ``zoo``: the rl-zoo3 integration :mod:`sb3_dsr.zoo` (rl-zoo3, PyYAML, progress bar, TensorBoard, videos);
* ``research``: the experiment harness :mod:`sb3_dsr.experiments`, the probes :mod:`sb3_dsr.analysis` and
  ``benchmarks/`` (SciPy, Matplotlib, scikit-learn, and the two extras above);
* ``all``: every one of them.

:func:`require_extra` is what a layer's entry module calls first: it looks the packages up without importing
them (so the check costs a path lookup, not an import) and raises :class:`MissingExtraError`, naming the extra
to install, when one is missing. This module imports nothing outside the standard library.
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
    """Raise :class:`MissingExtraError` if a package of ``extra`` is missing.

    :param extra: a key of :data:`EXTRAS`.
    :param what: what needs it, for the message (e.g. ``"the environments of envs"``).
    """
    missing = missing_modules(extra)
    if missing:
        raise MissingExtraError(
            f"{what} needs sb3-dsr's '{extra}' extra, and this environment lacks {', '.join(missing)}: "
            f'install it with pip install "sb3-dsr[{extra}]" (from a checkout: pip install -e ".[{extra}]").',
            name=missing[0],
        )
