"""Where a grid's runs live and what state each one is in, read from its folders.

The runner (:mod:`sb3_dsr.experiments.runner`) and the evidence step (:mod:`sb3_dsr.experiments.evidence`)
both need this; it lives here, below both, so that the runner can call the evidence step after each run
without the two modules importing each other.

* a run's rl-zoo3 directory under the grid's log root: ``ROOT/seed_<seed>/<algo>/<env>_1`` (:func:`run_dir`);
* its folder in the results tree: ``RESULTS/<algo>/<env>/seed_<seed>`` (:func:`results_dir`);
* :data:`DONE_FILE` in either says the run finished (:func:`finished_record`, :func:`run_status`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sb3_dsr.experiments.grids import RunSpec

__all__ = ["DONE_FILE", "RunFailed", "finished_record", "results_dir", "run_dir", "run_status"]

#: Written into a run directory once the run is finished, and into its results folder once collected.
DONE_FILE = "runner.json"


class RunFailed(RuntimeError):
    """A run's process failed or stopped short of its planned number of timesteps."""


def log_folder(root: str | os.PathLike, spec: RunSpec) -> Path:
    """The rl-zoo3 log folder (``-f``) of ``spec``: ``ROOT/seed_<seed>``, and a folder of its own below that for
    a variant (rl-zoo3 names run directories by algorithm and env only, so two variants would share one)."""
    folder = Path(root) / f"seed_{spec.seed}"
    return folder if spec.variant is None else folder / f"variant_{spec.variant}"


def run_dir(root: str | os.PathLike, spec: RunSpec) -> Path:
    """rl-zoo3's directory of ``spec`` under the grid's log root."""
    return log_folder(root, spec) / spec.algo / f"{spec.env}_1"


def results_dir(results: str | os.PathLike, spec: RunSpec) -> Path:
    """The folder of ``spec``'s results in the results tree: ``RESULTS/<label>/<env>/seed_<seed>``."""
    return Path(results) / spec.name


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        with open(path) as file:
            return json.load(file)
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def finished_record(directory: Path, spec: RunSpec) -> dict[str, Any] | None:
    """The done record in ``directory`` if it is there (raises :class:`RunFailed` if it is another run's)."""
    done = _read_json(directory / DONE_FILE)
    if done is None or done.get("status") != "done":
        return None
    if done.get("spec") != spec.to_dict():
        raise RunFailed(
            f"{directory} holds a finished run of a different specification ({done.get('spec')} vs "
            f"{spec.to_dict()}): use another --root / --results, or delete that directory to run it again."
        )
    return done


def run_status(
    root: str | os.PathLike, spec: RunSpec, results: str | os.PathLike | None = None
) -> tuple[str, int | None]:
    """``("collected", steps)`` (in the results tree), ``("done", steps)`` (finished in the logs),
    ``("resumable", checkpoint_steps)`` or ``("new", None)``."""
    from sb3_dsr.zoo.callbacks import latest_checkpoint
    from sb3_dsr.zoo.runs import RUN_FILE

    if results is not None:
        collected = finished_record(results_dir(results, spec), spec)
        if collected is not None:
            return "collected", collected.get("num_timesteps")
    directory = run_dir(root, spec)
    done = finished_record(directory, spec)
    if done is not None:
        return "done", done.get("num_timesteps")
    checkpoint = latest_checkpoint(directory)
    if checkpoint is not None and (directory / RUN_FILE).is_file():
        return "resumable", checkpoint.num_timesteps
    return "new", None
