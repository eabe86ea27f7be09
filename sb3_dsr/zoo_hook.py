"""Interpreter-start hook that teaches rl-zoo3 about ``drq`` and ``drq_dsr``; installed by ``sb3_dsr_zoo.pth``.

The ``.pth`` line runs :func:`install` at every interpreter start. It only puts :class:`RLZooFinder` at the
front of ``sys.meta_path`` and imports nothing beyond ``os`` and ``sys`` (both loaded already), so a
bare ``python -c pass`` pays well under a millisecond for it. The finder acts only when
``rl_zoo3.utils`` or ``rl_zoo3.exp_manager`` is imported: it lets the normal finders locate the module,
wraps its loader, and after the module has run calls :func:`sb3_dsr.zoo.patch_utils` /
:func:`sb3_dsr.zoo.patch_exp_manager` on it. Only then are SB3, torch and this package's algorithms
imported, by a process that imports rl-zoo3 (which imports them anyway).

Set ``SB3_DSR_ZOO_HOOK=0`` to switch the hook off for one command.
"""

import os
import sys

__all__ = ["RLZooFinder", "install", "is_installed"]

#: rl-zoo3 module -> the function of :mod:`sb3_dsr.zoo` that patches it right after it is executed.
TARGETS = {"rl_zoo3.utils": "patch_utils", "rl_zoo3.exp_manager": "patch_exp_manager"}
_DISABLED = ("0", "false", "no", "off")


class _PatchingLoader:
    """Delegates to the real loader and patches the module after it has been executed."""

    def __init__(self, loader, fullname: str) -> None:
        self._loader = loader
        self._fullname = fullname

    def create_module(self, spec):
        create = getattr(self._loader, "create_module", None)
        return create(spec) if create is not None else None

    def exec_module(self, module) -> None:
        self._loader.exec_module(module)
        apply_patch(self._fullname, module)

    def __getattr__(self, name: str):  # get_source, get_filename, is_package, get_resource_reader, ...
        return getattr(self._loader, name)


class RLZooFinder:
    """A ``sys.meta_path`` finder that only wraps the loaders of the modules in :data:`TARGETS`."""

    def __init__(self) -> None:
        self._searching: set[str] = set()

    def find_spec(self, fullname: str, path=None, target=None):
        if fullname not in TARGETS or fullname in self._searching:
            return None
        self._searching.add(fullname)
        try:
            spec = None
            for finder in sys.meta_path:
                find = getattr(finder, "find_spec", None)
                if finder is self or find is None:
                    continue
                spec = find(fullname, path, target)
                if spec is not None:
                    break
        finally:
            self._searching.discard(fullname)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return None
        spec.loader = _PatchingLoader(spec.loader, fullname)
        return spec


def apply_patch(fullname: str, module) -> None:
    """Run the :mod:`sb3_dsr.zoo` patch of ``fullname`` on ``module``; a failure warns, rl-zoo3 keeps working."""
    try:
        from sb3_dsr import zoo

        getattr(zoo, TARGETS[fullname])(module)
    except Exception as error:  # the other algorithms of rl-zoo3 must keep working
        import warnings

        warnings.warn(
            f"sb3-dsr could not register drq/drq_dsr with rl-zoo3 ({fullname}): {type(error).__name__}: {error}. "
            "Check that sb3-dsr is installed in this environment (pip install -e .), or set SB3_DSR_ZOO_HOOK=0 "
            "to switch the hook off.",
            RuntimeWarning,
            stacklevel=2,
        )


def is_installed() -> bool:
    """Whether an :class:`RLZooFinder` is on ``sys.meta_path``."""
    return any(type(finder).__name__ == "RLZooFinder" for finder in sys.meta_path)


def install(force: bool = False) -> None:
    """Put the finder first on ``sys.meta_path`` (idempotent); patch rl-zoo3 modules imported already.

    :param force: install even if ``SB3_DSR_ZOO_HOOK=0`` (``python -m sb3_dsr.zoo`` does)
    """
    if not force and os.environ.get("SB3_DSR_ZOO_HOOK", "1").strip().lower() in _DISABLED:
        return
    if not is_installed():
        sys.meta_path.insert(0, RLZooFinder())
    for fullname in TARGETS:
        module = sys.modules.get(fullname)
        if module is not None:
            apply_patch(fullname, module)
