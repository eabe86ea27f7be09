"""rl-zoo3 integration of sb3-dsr, one module per concern.

* :mod:`sb3_dsr.zoo.hook`: the interpreter-start hook (``sb3_dsr_zoo.pth``) behind plain
  ``python -m rl_zoo3.train --algo drq_dsr``; imports nothing but ``os`` and ``sys``;
* :mod:`sb3_dsr.zoo.registration`: the table of algorithms, the environments, the hyperparameter files;
* :mod:`sb3_dsr.zoo.patches`: the hook's two changes to rl-zoo3;
* :mod:`sb3_dsr.zoo.experiment`: :class:`DSRExperimentManager` (rl-zoo3's ``ExperimentManager`` subclassed),
  :func:`run_rl_zoo3` and :func:`resume`;
* :mod:`sb3_dsr.zoo.callbacks`: resumable atomic checkpoints and the atomic evaluation log;
* :mod:`sb3_dsr.zoo.conditions`: further evaluation conditions (``eval_conditions``) and paired reset seeds;
* :mod:`sb3_dsr.zoo.runs`: the run file and preparing a run directory for its resume;
* :mod:`sb3_dsr.zoo.summary`: the end-of-run summary (evaluation, learning curve, video, commands);
* :mod:`sb3_dsr.zoo.cli`: ``python -m sb3_dsr.zoo``;
* :mod:`sb3_dsr.zoo.provenance`: the machine record each run file keeps (CPU, native bf16, threads, versions);
* :mod:`sb3_dsr.zoo.cores`: the cores idle now (``make train``'s torch threads).

The names below are imported lazily (PEP 562): the start-up hook imports this package at every interpreter
start, which must stay cheap.
"""

from __future__ import annotations

import importlib

# Not ``typing.TYPE_CHECKING``: importing typing would cost every interpreter start through the hook.
TYPE_CHECKING = False

_PUBLIC_NAMES = {
    "ALGORITHMS": "sb3_dsr.zoo.registration",
    "algorithm_class": "sb3_dsr.zoo.registration",
    "hyperparams_dir": "sb3_dsr.zoo.registration",
    "hyperparams_file": "sb3_dsr.zoo.registration",
    "DSRExperimentManager": "sb3_dsr.zoo.experiment",
    "Launch": "sb3_dsr.zoo.experiment",
    "YAML_EXTRAS": "sb3_dsr.zoo.experiment",
    "run_rl_zoo3": "sb3_dsr.zoo.experiment",
    "AtomicEvalCallback": "sb3_dsr.zoo.callbacks",
    "CHECKPOINT_MANIFEST": "sb3_dsr.zoo.callbacks",
    "Checkpoint": "sb3_dsr.zoo.callbacks",
    "ConditionEvaluation": "sb3_dsr.zoo.callbacks",
    "DMC_CONDITIONS": "sb3_dsr.zoo.conditions",
    "EvalCondition": "sb3_dsr.zoo.conditions",
    "parse_eval_conditions": "sb3_dsr.zoo.conditions",
    "ResumableCheckpointCallback": "sb3_dsr.zoo.callbacks",
    "latest_checkpoint": "sb3_dsr.zoo.callbacks",
    "RUN_FILE": "sb3_dsr.zoo.runs",
    "ResumeError": "sb3_dsr.zoo.runs",
    "read_run_file": "sb3_dsr.zoo.runs",
    "resume": "sb3_dsr.zoo.experiment",
    "summarize_run": "sb3_dsr.zoo.summary",
    "main": "sb3_dsr.zoo.cli",
}

__all__ = [
    "ALGORITHMS",
    "AtomicEvalCallback",
    "CHECKPOINT_MANIFEST",
    "Checkpoint",
    "ConditionEvaluation",
    "DMC_CONDITIONS",
    "DSRExperimentManager",
    "EvalCondition",
    "Launch",
    "RUN_FILE",
    "ResumableCheckpointCallback",
    "ResumeError",
    "YAML_EXTRAS",
    "algorithm_class",
    "hyperparams_dir",
    "hyperparams_file",
    "latest_checkpoint",
    "main",
    "parse_eval_conditions",
    "read_run_file",
    "resume",
    "run_rl_zoo3",
    "summarize_run",
]

if TYPE_CHECKING:
    from typing import Any

    from sb3_dsr.zoo.callbacks import (
        CHECKPOINT_MANIFEST,
        AtomicEvalCallback,
        Checkpoint,
        ConditionEvaluation,
        ResumableCheckpointCallback,
        latest_checkpoint,
    )
    from sb3_dsr.zoo.cli import main
    from sb3_dsr.zoo.conditions import DMC_CONDITIONS, EvalCondition, parse_eval_conditions
    from sb3_dsr.zoo.experiment import YAML_EXTRAS, DSRExperimentManager, Launch, resume, run_rl_zoo3
    from sb3_dsr.zoo.registration import ALGORITHMS, algorithm_class, hyperparams_dir, hyperparams_file
    from sb3_dsr.zoo.runs import RUN_FILE, ResumeError, read_run_file
    from sb3_dsr.zoo.summary import summarize_run


def __getattr__(name: str) -> Any:
    module = _PUBLIC_NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'sb3_dsr.zoo' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
