"""The start-up hook's three changes to rl-zoo3, the only changes sb3-dsr makes to it.

:mod:`sb3_dsr.zoo.hook` runs these when rl-zoo3's modules are imported (its :data:`~sb3_dsr.zoo.hook.TARGETS`):

* :func:`patch_rl_zoo3_utils`: adds our algorithms to ``rl_zoo3.utils.ALGOS`` (the dict the ``--algo``
  choices are built from) and imports :mod:`envs`, which registers the environment IDs, so that rl-zoo3's
  public ``--gym-packages envs`` is not needed on the command line;
* :func:`patch_rl_zoo3_exp_manager`: makes ``rl_zoo3.exp_manager.ExperimentManager`` name
  :class:`~sb3_dsr.zoo.experiment.DSRExperimentManager`, a subclass that behaves exactly as rl-zoo3's class
  for every other algorithm. No method of rl-zoo3's own class is replaced. When the process runs rl-zoo3's
  ``enjoy`` or ``record_video``, the ``ALGOS`` entry of PAD also becomes one that loads adapting models;
* :func:`patch_rl_zoo3_hyperparams_opt`: adds our Optuna samplers (:mod:`sb3_dsr.zoo.samplers`) to
  ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` and ``HYPERPARAMS_CONVERTER``, which ``-optimize`` reads.

They live here, above both :mod:`sb3_dsr.zoo.registration` (the tables) and :mod:`sb3_dsr.zoo.experiment` (the
class), so that neither of those imports the other's dependents.
"""

from __future__ import annotations

import sys
from typing import Any

from sb3_dsr.zoo.registration import (
    main_is_rl_zoo3_evaluator,
    register_algorithms,
    register_deployment_adaptation,
    register_envs,
)

__all__ = ["patch_rl_zoo3_exp_manager", "patch_rl_zoo3_hyperparams_opt", "patch_rl_zoo3_utils"]


def patch_rl_zoo3_utils(module: Any) -> None:
    """The hook's change to ``rl_zoo3.utils``: our algorithms join ``ALGOS``, our environments are registered."""
    register_algorithms(module.ALGOS)
    register_envs()


def patch_rl_zoo3_exp_manager(module: Any) -> None:
    """The hook's change to ``rl_zoo3.exp_manager``: its ``ExperimentManager`` name becomes our subclass.

    When :mod:`sb3_dsr.zoo.experiment` is itself the module that imports rl-zoo3, its class does not exist
    yet; that module then binds the name itself once the class is defined.

    ``python -m rl_zoo3.enjoy`` and ``record_video`` import this module from their own code, once Python has
    made them ``__main__`` (``rl_zoo3.utils`` is imported earlier, with the ``rl_zoo3`` package): here the
    ``ALGOS`` entry of PAD becomes one whose models adapt during deployment once loaded.
    """
    if main_is_rl_zoo3_evaluator():
        import rl_zoo3.utils

        register_deployment_adaptation(rl_zoo3.utils.ALGOS)
    experiment = sys.modules.get("sb3_dsr.zoo.experiment")
    if experiment is not None and not hasattr(experiment, "DSRExperimentManager"):
        return  # being defined right now (it imported rl-zoo3): it binds the name at its end
    from sb3_dsr.zoo.experiment import DSRExperimentManager

    if module.ExperimentManager is not DSRExperimentManager:
        module.ExperimentManager = DSRExperimentManager


def patch_rl_zoo3_hyperparams_opt(module: Any) -> None:
    """The hook's change to ``rl_zoo3.hyperparams_opt``: our algorithms get Optuna samplers and converters."""
    from sb3_dsr.zoo.samplers import register_samplers

    register_samplers(module.HYPERPARAMS_SAMPLER, module.HYPERPARAMS_CONVERTER)
