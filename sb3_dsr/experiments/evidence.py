"""The evidence step of a grid: the state probe, background-invariance score and t-SNE of every finished run.

    python -m sb3_dsr.experiments.evidence mini               # every finished DistractingDMC run of the grid
    python -m sb3_dsr.experiments.evidence mini --dry-run     # what would be done
    make evidence GRID=mini

The probe needs the run's final model, and models stay in the log root (they are not committed), so this runs
on the machine that trained the runs: the runner calls :func:`evidence_after_run` right after each finished
run, and this command catches up on what is missing (``make bench-mini`` ends with it). Its outputs go into the
results tree beside each run's evaluations and are committed with them:

* ``RESULTS/<algo>/<env>/seed_<seed>/probe.json`` and ``probe.md``: :func:`sb3_dsr.analysis.probe.run_probe`
  with its default arguments (the protocol's "no selection": every run, its final model), its
  ``state_matched`` section included;
* ``RESULTS/<algo>/<env>/seed_<seed>/state_matched_latents.npz``: written by the same probe, the final (and
  initial) encoder's latents of the task's fixed state set behind training videos, test videos and clean, with
  the states' targets (:func:`sb3_dsr.analysis.state_matched.save_state_matched_latents`), so that the
  state-matched measures can be recomputed without the model;
* ``RESULTS/<algo>/<env>/seed_<seed>/tsne_latents.npz``: :func:`sb3_dsr.analysis.tsne.run_latents`, the run's
  latents of states from its own policy and from random actions, behind training and test videos;
* ``RESULTS/tsne/<env>_seed<seed>.png`` and ``.json``: the t-SNE of the runs of one task and seed side by side
  (one panel per algorithm, in the grid's order), drawn from their latents files once all of them are in the
  results tree. It needs no model, so runs finished on different machines meet in one figure.

Whatever is already in the results tree is skipped, so the command can be run again at any time; a run that
is not finished yet (or whose model is on another machine) is listed and left for later. ``make report``
turns the probe and t-SNE files into tables (:mod:`sb3_dsr.experiments.report`).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import os
import sys
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_dsr.experiments.grids import ALGOS, RunSpec, grid, select
from sb3_dsr.experiments.layout import results_dir, run_dir, run_status

__all__ = [
    "PROBE_STEM",
    "STATE_MATCHED_FILE",
    "TSNE_DIR",
    "LATENTS_FILE",
    "EvidenceStep",
    "evidence_after_run",
    "latents_path",
    "plan_evidence",
    "probe_path",
    "run_evidence",
    "state_matched_path",
    "tsne_paths",
]

#: The probe's outputs in a run's results folder: ``probe.json`` and ``probe.md``.
PROBE_STEM = "probe"
#: A run's latents of the fixed state set (written with its probe) in its results folder.
STATE_MATCHED_FILE = "state_matched_latents.npz"
#: A run's t-SNE latents in its results folder.
LATENTS_FILE = "tsne_latents.npz"
#: The t-SNE figures' folder in the results tree.
TSNE_DIR = "tsne"
_DMC_PREFIX = "DistractingDMC-"


@dataclass(frozen=True)
class EvidenceStep:
    """One thing to do (or that waits): a probe or the t-SNE latents of one run, or the t-SNE figure of the runs
    of one task and seed."""

    kind: str  # "probe" | "latents" | "tsne"
    specs: tuple[RunSpec, ...]
    state: str  # "todo" | "done" | "waiting"
    why: str = ""

    @property
    def name(self) -> str:
        first = self.specs[0]
        if self.kind in ("probe", "latents"):
            return f"{self.kind} {first.name}"
        return f"tsne {first.env} seed {first.seed} ({', '.join(s.label for s in self.specs)})"


def probe_path(results: str | os.PathLike, spec: RunSpec) -> Path:
    """``probe.json`` of ``spec`` in the results tree."""
    return results_dir(results, spec) / f"{PROBE_STEM}.json"


def state_matched_path(results: str | os.PathLike, spec: RunSpec) -> Path:
    """``state_matched_latents.npz`` of ``spec`` in the results tree (written by its probe step)."""
    return results_dir(results, spec) / STATE_MATCHED_FILE


def latents_path(results: str | os.PathLike, spec: RunSpec) -> Path:
    """``tsne_latents.npz`` of ``spec`` in the results tree."""
    return results_dir(results, spec) / LATENTS_FILE


def tsne_paths(results: str | os.PathLike, env: str, seed: int) -> tuple[Path, Path]:
    """The figure and the statistics of the t-SNE of ``env``'s runs with ``seed``."""
    stem = Path(results) / TSNE_DIR / f"{env}_seed{seed}"
    return stem.with_suffix(".png"), stem.with_suffix(".json")


def _model_here(root: str | os.PathLike, spec: RunSpec, results: str | os.PathLike) -> tuple[bool, str]:
    """Whether the run's final model is in the log root, and if not why."""
    status, _ = run_status(root, spec, None)
    if status == "done":
        return True, ""
    collected, _ = run_status(root, spec, results)
    if collected == "collected":
        return False, f"finished elsewhere: its model is not under {run_dir(root, spec)}"
    return False, f"not finished ({status})"


def plan_evidence(
    specs: Sequence[RunSpec],
    root: str | os.PathLike,
    results: str | os.PathLike,
    pair_with: Sequence[RunSpec] | None = None,
) -> list[EvidenceStep]:
    """Every probe, latents file and t-SNE figure of the DistractingDMC runs in ``specs``, with its state, in
    the order they can be done (a figure after the latents it is drawn from).

    :param pair_with: the runs a t-SNE figure of a task and seed in ``specs`` sets side by side (default:
        ``specs``); give the whole grid when ``specs`` is part of it (``--algos``), so that the figure still
        compares the algorithms. Runs only in ``pair_with`` are not probed: their latents must be in ``results``.
    """
    dmc = [spec for spec in specs if spec.env.startswith(_DMC_PREFIX)]
    steps = []
    latents_coming = {}  # spec -> whether its latents file is there or can be made here
    for spec in dmc:
        here, why = _model_here(root, spec, results)
        for kind, output in (("probe", probe_path(results, spec)), ("latents", latents_path(results, spec))):
            if output.is_file():
                steps.append(EvidenceStep(kind, (spec,), "done"))
            else:
                steps.append(EvidenceStep(kind, (spec,), "todo" if here else "waiting", why))
        latents_coming[spec] = here or latents_path(results, spec).is_file()
    wanted = {(spec.env, spec.seed) for spec in dmc}
    by_task_seed: dict[tuple[str, int], list[RunSpec]] = defaultdict(list)
    for spec in dmc if pair_with is None else pair_with:
        if (spec.env, spec.seed) in wanted:
            by_task_seed[(spec.env, spec.seed)].append(spec)
            latents_coming.setdefault(spec, latents_path(results, spec).is_file())
    order = {algo: i for i, algo in enumerate(ALGOS)}
    for (env, seed), group in by_task_seed.items():
        if len({spec.label for spec in group}) < 2:
            continue  # t-SNE is a comparison: it needs two algorithms
        group = sorted(group, key=lambda spec: (order.get(spec.algo, len(order)), spec.label))
        if tsne_paths(results, env, seed)[1].is_file():
            steps.append(EvidenceStep("tsne", tuple(group), "done"))
            continue
        missing = [spec.label for spec in group if not latents_coming[spec]]
        why = f"waits for the latents of {', '.join(missing)}" if missing else ""
        steps.append(EvidenceStep("tsne", tuple(group), "waiting" if missing else "todo", why))
    return steps


@contextlib.contextmanager
def _step_lock(root: str | os.PathLike, step: EvidenceStep) -> Iterator[None]:
    """Hold a lock for ``step`` (in the log root, not the results tree), so that two runners finishing the runs
    of one t-SNE at once do not both compute it."""
    directory = Path(root) / ".evidence_locks"
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / (step.name.replace("/", "_").replace(" ", "_") + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def _output(results: str | os.PathLike, step: EvidenceStep) -> Path:
    first = step.specs[0]
    if step.kind == "probe":
        return probe_path(results, first)
    if step.kind == "latents":
        return latents_path(results, first)
    return tsne_paths(results, first.env, first.seed)[1]


def run_evidence(
    specs: Sequence[RunSpec],
    root: str | os.PathLike,
    results: str | os.PathLike,
    probe_kwargs: dict[str, Any] | None = None,
    tsne_kwargs: dict[str, Any] | None = None,
    log: Any = print,
    pair_with: Sequence[RunSpec] | None = None,
) -> list[EvidenceStep]:
    """Do every step of :func:`plan_evidence` that can be done; return the plan as it was before.

    :param specs: the grid's runs (others than DistractingDMC ones are ignored)
    :param pair_with: see :func:`plan_evidence`
    :param root: the grid's log root (where the models are)
    :param results: the results tree (outputs are written there; what is there is skipped)
    :param probe_kwargs: arguments of :func:`sb3_dsr.analysis.probe.run_probe` (default: its defaults)
    :param tsne_kwargs: arguments of :func:`sb3_dsr.analysis.tsne.run_latents` (default: its defaults; its
        ``seed`` also seeds the figure)
    :param log: where progress lines go
    """
    from sb3_dsr.analysis.probe import run_probe, write_outputs
    from sb3_dsr.analysis.tsne import load_latents, run_latents, save_latents, tsne_from_latents, write_tsne_outputs

    plan = plan_evidence(specs, root, results, pair_with)
    for step in plan:
        if step.state != "todo":
            continue
        with _step_lock(root, step):
            if _output(results, step).is_file():  # another runner did it meanwhile
                continue
            log(f"{step.name}: running")
            if step.kind == "probe":
                (spec,) = step.specs
                kwargs = {"latents_out": state_matched_path(results, spec), **(probe_kwargs or {})}
                result = run_probe(run_dir(root, spec), spec.env, **kwargs)
                written = write_outputs(result, results_dir(results, spec) / PROBE_STEM)
                if "state_matched" in result:
                    written.append(Path(kwargs["latents_out"]))
            elif step.kind == "latents":
                (spec,) = step.specs
                entry = run_latents(run_dir(root, spec), spec.env, label=spec.label, **(tsne_kwargs or {}))
                written = [save_latents(entry, latents_path(results, spec))]
            else:
                first = step.specs[0]
                entries = [load_latents(latents_path(results, spec)) for spec in step.specs]
                panels, stats = tsne_from_latents(entries, seed=(tsne_kwargs or {}).get("seed", 0))
                stats["run_seed"] = first.seed
                written = write_tsne_outputs(panels, stats, *tsne_paths(results, first.env, first.seed))
            log(f"{step.name}: wrote {', '.join(str(path) for path in written)}")
    return plan


def evidence_after_run(
    specs: Sequence[RunSpec],
    spec: RunSpec,
    root: str | os.PathLike,
    results: str | os.PathLike,
    kwargs: dict[str, dict[str, Any]] | None = None,
) -> str:
    """The evidence steps that the end of ``spec`` makes possible: its probe and t-SNE latents, and the t-SNE
    figure of its task and seed once the latents of every run of it in ``specs`` are in. Runs right after the run, while its model is surely on this
    machine. A failure is returned as text, not raised: the run itself is finished and collected, and
    ``make evidence`` redoes the step as long as the model is here.

    :param kwargs: ``{"probe": {...}, "tsne": {...}}``, arguments of the two tools (default: theirs)
    :return: one line saying what was done
    """
    kwargs = kwargs or {}
    group = [s for s in specs if s.env == spec.env and s.seed == spec.seed]
    lines: list[str] = []
    try:
        plan = run_evidence(group, root, results, kwargs.get("probe"), kwargs.get("tsne"), log=lines.append)
    except Exception as error:  # noqa: BLE001 - reported with the run; the run's own result stands
        return f"evidence step failed ({type(error).__name__}: {error}); `make evidence` redoes it"
    done = [step.name for step in plan if step.state == "todo" and _output(results, step).is_file()]
    return "evidence: " + ("; ".join(done) if done else "nothing new")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sb3_dsr.experiments.evidence GRID ...`` (see the module documentation)."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dsr.experiments.evidence", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("grid", help="which grid of sb3_dsr.experiments.grids")
    parser.add_argument("--root", default=None, help="log root of the grid (default: logs/<grid>)")
    parser.add_argument("--results", default=None, help="results tree of the grid (default: results/<grid>)")
    parser.add_argument("--algos", nargs="+", default=None, help="only these algorithms")
    parser.add_argument("--envs", nargs="+", default=None, help="only these envs (IDs or tasks: walker-stand)")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="only these seeds")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--dry-run", action="store_true", help="list the steps and their state, do nothing")
    parser.add_argument("--episodes", type=int, default=None, help="probe: episodes per set (default: the probe's)")
    parser.add_argument("--max-steps", type=int, default=None, help="probe and t-SNE: agent steps per episode")
    parser.add_argument("--states", type=int, default=None, help="t-SNE: states per run (default: the t-SNE's)")
    args = parser.parse_args(argv)
    try:
        root = args.root or os.path.join("logs", args.grid)
        results = args.results or os.path.join("results", args.grid)
        whole_grid = grid(args.grid, results)
        specs = select(whole_grid, args.algos, args.envs, args.seeds)
    except ValueError as error:  # an unknown grid, or a filter that names nothing in it
        print(f"error: {error}", file=sys.stderr)
        return 2
    if args.dry_run:
        for step in plan_evidence(specs, root, results, whole_grid):
            print(f"{step.state:8} {step.name}" + (f": {step.why}" if step.why else ""))
        return 0
    import torch as th

    th.set_num_threads(args.threads)
    probe_kwargs = {k: v for k, v in (("episodes", args.episodes), ("max_steps", args.max_steps)) if v is not None}
    tsne_kwargs = {k: v for k, v in (("n_states", args.states), ("max_steps", args.max_steps)) if v is not None}
    plan = run_evidence(specs, root, results, probe_kwargs, tsne_kwargs, pair_with=whole_grid)
    waiting = [step for step in plan if step.state == "waiting"]
    for step in waiting:
        print(f"left for later: {step.name}: {step.why}")
    done = sum(step.state != "waiting" for step in plan)
    print(f"{done} of {len(plan)} evidence steps are in {results}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
