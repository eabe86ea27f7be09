"""The interpreter-start hook that lets ``python -m rl_zoo3.train --algo drq_dsr`` work as typed.

rl-zoo3 builds the choices of ``--algo`` from ``rl_zoo3.utils.ALGOS`` when its command runs, and offers no
plugin mechanism for algorithms, so something must add ours to that dict before. The hook does that, and
nothing until it is needed:

* ``sb3_dsr_zoo.pth`` (in site-packages) runs :func:`install` at every interpreter start. It puts
  :class:`RLZooFinder` first on ``sys.meta_path`` and imports nothing beyond ``os`` and ``sys`` (both loaded
  already), so a bare ``python -c pass`` pays well under a millisecond for it
  (``benchmarks/bench_zoo_hook.py``).
* The finder acts only when one of the modules in :data:`TARGETS` is imported: it lets the normal finders
  locate the module, wraps its loader, and after the module has run calls the function that
  :data:`TARGETS` names (in :mod:`sb3_dsr.zoo.patches`). Only then are SB3, torch and the algorithms
  imported, by a process that imports rl-zoo3 (which imports them anyway).

Set ``SB3_DSR_ZOO_HOOK=0`` to switch the hook off for one command; ``python -m sb3_dsr.zoo`` never needs it.
Regular installs (``pip install .``) put the ``.pth`` file into site-packages; an editable install
(``pip install -e .``) cannot carry it, so there ``python -m sb3_dsr.zoo install-hook`` writes it
(:func:`install_pth`; ``make install`` does this).
"""

import os
import sys

__all__ = ["PTH_CONTENTS", "PTH_NAME", "TARGETS", "RLZooFinder", "install", "install_pth", "is_installed"]

#: rl-zoo3 module -> ``"module:function"`` run on it right after it has been executed.
TARGETS = {
    "rl_zoo3.utils": "sb3_dsr.zoo.patches:patch_rl_zoo3_utils",
    "rl_zoo3.exp_manager": "sb3_dsr.zoo.patches:patch_rl_zoo3_exp_manager",
    "rl_zoo3.hyperparams_opt": "sb3_dsr.zoo.patches:patch_rl_zoo3_hyperparams_opt",
}
#: The file name of the start-up line in site-packages, and its contents (``sb3_dsr_zoo.pth`` in the repository).
PTH_NAME = "sb3_dsr_zoo.pth"
PTH_CONTENTS = (
    "# sb3-dsr: teach rl-zoo3 the sb3-dsr algorithms when it is imported "
    "(sb3_dsr/zoo/hook.py; SB3_DSR_ZOO_HOOK=0 disables).\n"
    'import sys; exec("try:\\n import sb3_dsr.zoo.hook as _hook\\nexcept ImportError:\\n pass\\nelse:\\n _hook.install()")\n'
)
_DISABLED = ("0", "false", "no", "off")


class _PatchingLoader:
    """Delegates to the real loader and runs the module's patch after the module has been executed."""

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
        """The spec the other finders give for a module of :data:`TARGETS`, with a patching loader; else None."""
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
    """Run the function :data:`TARGETS` names for ``fullname`` on ``module``; a failure warns, rl-zoo3 keeps
    working for its own algorithms."""
    try:
        import importlib

        module_name, function_name = TARGETS[fullname].split(":")
        getattr(importlib.import_module(module_name), function_name)(module)
    except Exception as error:  # the other algorithms of rl-zoo3 must keep working
        import warnings

        warnings.warn(
            f"sb3-dsr could not register its algorithms with rl-zoo3 ({fullname}): {type(error).__name__}: "
            f"{error}. Check that sb3-dsr is installed in this environment (pip install -e .), use "
            "python -m sb3_dsr.zoo train ... instead, or set SB3_DSR_ZOO_HOOK=0 to switch the hook off.",
            RuntimeWarning,
            stacklevel=2,
        )


def is_installed() -> bool:
    """Whether an :class:`RLZooFinder` is on ``sys.meta_path``."""
    return any(type(finder).__name__ == "RLZooFinder" for finder in sys.meta_path)


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (idempotent) and patch the rl-zoo3 modules imported already.

    Does nothing when the environment variable ``SB3_DSR_ZOO_HOOK`` is ``0`` (or ``false``, ``no``, ``off``).
    """
    if os.environ.get("SB3_DSR_ZOO_HOOK", "1").strip().lower() in _DISABLED:
        return
    if not is_installed():
        sys.meta_path.insert(0, RLZooFinder())
    for fullname in TARGETS:
        module = sys.modules.get(fullname)
        if module is not None:
            apply_patch(fullname, module)


def default_site_packages() -> str:
    """The site-packages folder of this interpreter (of its virtual environment, if any)."""
    import sysconfig

    return sysconfig.get_paths()["purelib"]


def install_pth(site_packages: "str | os.PathLike[str] | None" = None) -> str:
    """Write :data:`PTH_CONTENTS` as :data:`PTH_NAME` into ``site_packages`` (atomically); return its path.

    :param site_packages: the folder (default: :func:`default_site_packages`)
    """
    from sb3_dsr.common.atomic import write_text_atomic

    path = os.path.join(os.fspath(site_packages or default_site_packages()), PTH_NAME)
    write_text_atomic(path, PTH_CONTENTS)
    return path


def uninstall_pth(site_packages: "str | os.PathLike[str] | None" = None) -> "str | None":
    """Delete :data:`PTH_NAME` from ``site_packages``; return its path, or None if there was none."""
    path = os.path.join(os.fspath(site_packages or default_site_packages()), PTH_NAME)
    try:
        os.remove(path)
    except FileNotFoundError:
        return None
    return path
