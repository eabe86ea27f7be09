"""What rl-zoo3 must know about sb3-dsr: the algorithms, the environments and where the hyperparameters are.

:data:`ALGORITHMS` is the one table of algorithms. A new algorithm joins rl-zoo3 (``--algo NAME`` of
``rl_zoo3.train``, ``enjoy``, ``record_video`` and ``python -m sb3_dsr.zoo``) by one line here and a
``hyperparams/NAME.yml`` file. The start-up hook's changes to rl-zoo3 that use these tables are in
:mod:`sb3_dsr.zoo.patches`.
"""

from __future__ import annotations

import importlib
import os
import sys
import warnings
from pathlib import Path
from typing import Any

__all__ = [
    "ALGORITHMS",
    "EVALUATOR_COMMANDS",
    "adapting_on_load",
    "algorithm_class",
    "hyperparams_dir",
    "hyperparams_file",
    "main_is_rl_zoo3_evaluator",
    "register_algorithms",
    "register_deployment_adaptation",
    "register_envs",
]

#: rl-zoo3 algorithm name -> ``"module:Class"`` of its SB3 algorithm class; ``hyperparams/<name>.yml`` holds
#: its hyperparameters.
ALGORITHMS: dict[str, str] = {
    "drq": "sb3_dsr.drq.drq:DrQ",
    "drq_dsr": "sb3_dsr.drq_dsr.drq_dsr:DrQDSR",
    "curl": "sb3_dsr.curl.curl:CURL",
    "pad": "sb3_dsr.pad.pad:PAD",
    "svea": "sb3_dsr.svea.svea:SVEA",
}


def algorithm_class(name: str) -> type:
    """The algorithm class of ``name`` in :data:`ALGORITHMS` (imported on first use)."""
    if name not in ALGORITHMS:
        raise ValueError(f"{name!r} is not an sb3-dsr algorithm: use one of {sorted(ALGORITHMS)}.")
    module_name, class_name = ALGORITHMS[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)


def hyperparams_dir() -> Path:
    """The folder of this project's rl-zoo3 YAML files.

    A wheel ships them as ``sb3_dsr/hyperparams/`` (copied there by ``setup.py``'s ``build_py``); an editable
    install or a source checkout reads the repository's top-level ``hyperparams/`` folder.
    """
    package = Path(__file__).resolve().parents[1]
    for candidate in (package / "hyperparams", package.parent / "hyperparams"):
        if (candidate / "drq_dsr.yml").is_file():
            return candidate
    raise FileNotFoundError(
        f"sb3-dsr's hyperparameter files are missing (looked in {package / 'hyperparams'} and "
        f"{package.parent / 'hyperparams'}): reinstall sb3-dsr (pip install .), or pass --conf-file."
    )


def hyperparams_file(algo: str) -> Path:
    """This project's YAML file of ``algo`` (a name of :data:`ALGORITHMS`)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"{algo!r} is not an sb3-dsr algorithm: use one of {sorted(ALGORITHMS)}.")
    path = hyperparams_dir() / f"{algo}.yml"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: every algorithm of sb3_dsr.zoo.ALGORITHMS needs its YAML file.")
    return path


def register_algorithms(algos: dict[str, Any]) -> None:
    """Add every algorithm of :data:`ALGORITHMS` to rl-zoo3's ``ALGOS`` dict (names already there are kept)."""
    for name in ALGORITHMS:
        if name not in algos:
            algos[name] = algorithm_class(name)


#: rl-zoo3's evaluation commands: a model of an algorithm that adapts during deployment (PAD) adapts when these
#: load it, as the paper evaluates its PAD row.
EVALUATOR_COMMANDS = ("rl_zoo3.enjoy", "rl_zoo3.record_video")


def main_is_rl_zoo3_evaluator() -> bool:
    """Whether the module this process runs as ``__main__`` is one of :data:`EVALUATOR_COMMANDS`
    (``python -m rl_zoo3.enjoy``): the program Python was asked to run, not its command line."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return getattr(spec, "name", None) in EVALUATOR_COMMANDS


def adapting_on_load(cls: type) -> type:
    """A subclass of ``cls`` (an algorithm with ``start_adapting``) whose ``load`` returns a plain ``cls`` model
    that adapts during deployment from then on, and says so: what rl-zoo3's evaluation commands load."""

    def load(_: type, path: Any, *args: Any, **kwargs: Any) -> Any:
        model = cls.load(path, *args, **kwargs)
        adapter = model.start_adapting()
        print(
            f"{cls.__name__.lower()}: policy adaptation during deployment: the encoder's shared convolutions are "
            f"updated online by the self-supervised loss ({adapter.batch_size} augmented copies per step, reset "
            "every episode); SB3_DSR_PAD_ADAPTATION=0 switches it off"
        )
        return model

    return type(cls.__name__, (cls,), {"load": classmethod(load), "__module__": cls.__module__})


def register_deployment_adaptation(algos: dict[str, Any]) -> list[str]:
    """In rl-zoo3's ``ALGOS``, replace each algorithm of :data:`ALGORITHMS` that adapts during deployment (has
    ``start_adapting``) by :func:`adapting_on_load` of it, for an evaluation command; returns their names.
    ``SB3_DSR_PAD_ADAPTATION=0`` (or false, no, off) leaves ``ALGOS`` as it is."""
    if os.environ.get("SB3_DSR_PAD_ADAPTATION", "1").strip().lower() in ("0", "false", "no", "off"):
        return []
    names = []
    for name in ALGORITHMS:
        cls = algorithm_class(name)
        if hasattr(cls, "start_adapting") and algos.get(name, cls) is cls:
            algos[name] = adapting_on_load(cls)
            names.append(name)
    return names


def register_envs() -> None:
    """Register the environment IDs of :mod:`envs` (``DistractingDMC-*``, ``DrivingDistracted-v0``); cheap."""
    from sb3_dsr.extras import MissingExtraError

    try:
        importlib.import_module("envs")
    except MissingExtraError as error:  # the zoo without the envs extra: rl-zoo3 runs on the user's own envs
        warnings.warn(
            f"sb3-dsr: DistractingDMC-* and DrivingDistracted-v0 are not registered: {error}",
            RuntimeWarning,
            stacklevel=2,
        )
    except ImportError as error:
        warnings.warn(
            f"sb3-dsr: the environment package 'envs' could not be imported ({error}); DistractingDMC and "
            "DrivingDistracted IDs are not registered. Reinstall sb3-dsr (pip install -e .).",
            RuntimeWarning,
            stacklevel=2,
        )
