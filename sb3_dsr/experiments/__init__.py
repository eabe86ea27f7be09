"""Experiment grids, their runner and their report: what ``make bench-*`` and ``make report`` run.

* :mod:`sb3_dsr.experiments.grids`: the runs of the paper's tables (:class:`RunSpec`, :data:`GRIDS`);
* :mod:`sb3_dsr.experiments.layout`: where a run's logs and results live and what state the run is in;
* :mod:`sb3_dsr.experiments.runner`: runs a grid (skip, resume, Ray) and collects finished runs into
  ``results/<grid>/`` (``python -m sb3_dsr.experiments.runner``);
* :mod:`sb3_dsr.experiments.evidence`: the state probe, invariance score and t-SNE of every finished run, into
  the same tree (``python -m sb3_dsr.experiments.evidence``);
* :mod:`sb3_dsr.experiments.report`: tables and learning curves from ``results/`` or rl-zoo3 logs
  (``python -m sb3_dsr.experiments.report``).
"""

from __future__ import annotations

import importlib
from typing import Any

from sb3_dsr.extras import require_extra

require_extra("research", "sb3_dsr.experiments (the grids, their runner and report)")

# Imported lazily (PEP 562), so that ``python -m sb3_dsr.experiments.runner`` does not import its own module twice.
_PUBLIC_NAMES = {
    "GRIDS": "sb3_dsr.experiments.grids",
    "RunSpec": "sb3_dsr.experiments.grids",
    "grid": "sb3_dsr.experiments.grids",
    "plan_evidence": "sb3_dsr.experiments.evidence",
    "run_evidence": "sb3_dsr.experiments.evidence",
    "find_runs": "sb3_dsr.experiments.report",
    "write_report": "sb3_dsr.experiments.report",
    "RunFailed": "sb3_dsr.experiments.layout",
    "RunResult": "sb3_dsr.experiments.runner",
    "collect_run": "sb3_dsr.experiments.runner",
    "run_grid": "sb3_dsr.experiments.runner",
    "run_status": "sb3_dsr.experiments.layout",
}
__all__ = sorted(_PUBLIC_NAMES)


def __getattr__(name: str) -> Any:
    module = _PUBLIC_NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'sb3_dsr.experiments' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
