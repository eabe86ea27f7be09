"""The report itself (``report.md`` and its figures) and the command line."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from sb3_dsr.common.atomic import write_text_atomic
from sb3_dsr.experiments import stats
from sb3_dsr.experiments.report.conditions import conditions_tables
from sb3_dsr.experiments.report.curves import plot_curves
from sb3_dsr.experiments.report.endpoints import gen_endpoints_intro, gen_endpoints_section
from sb3_dsr.experiments.report.representations import (
    probe_table,
    state_matched_runs,
    state_matched_tables,
    tsne_table,
)
from sb3_dsr.experiments.report.returns import (
    BASELINE_ALGO,
    aggregate_table,
    comparison_table,
    metrics_table,
    task_table,
)
from sb3_dsr.experiments.report.runs import find_runs, machines_table

#: Grids whose report opens with the endpoints their protocol fixed (:mod:`sb3_dsr.experiments.report.endpoints`).
ENDPOINT_GRIDS = ("gen",)


def write_report(
    roots: Sequence[str | Path],
    out_dir: str | Path,
    reps: int = 50_000,
    seed: int = 0,
    interval: str = stats.DEFAULT_DIFFERENCE_METHOD,
    grid: str | None = None,
) -> Path:
    """Write ``report.md`` and the PNGs for the runs below ``roots``; returns the report's path.

    :param reps: stratified-bootstrap resamples of the aggregate's intervals
    :param seed: seed of every bootstrap
    :param interval: the per-task difference interval, one of :data:`stats.DIFFERENCE_METHODS`
    :param grid: the grid the runs are of; for one of :data:`ENDPOINT_GRIDS` (``gen``), the report opens with its
        pre-registered endpoints, ``roots[0]`` being that grid's results folder
    """
    runs = find_runs(roots)
    if not runs:
        raise SystemExit(
            f"No run with evaluations (…/evaluations.npz beside sb3_dsr_run.json, or rl-zoo3's "
            f"<algo>/<env>_<id>/) below {', '.join(map(str, roots))}: run the grid first (make bench-mini), or "
            "give the results folder (results/<grid>)."
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pictures = plot_curves(runs, out)
    aggregate = aggregate_table(runs, reps=reps, seed=seed)
    parts = [
        "# Evaluation report",
        "",
        f"{len(runs)} runs from {', '.join(str(r) for r in roots)}. Returns are evaluation returns on the "
        "evaluation env of each run (sb3-dsr's YAML: unseen test videos / distractions), mean over its "
        "episodes; ± is the standard error over seeds. *Best* is the best evaluation of a run (the paper's "
        "Table 1 protocol, optimistic), *final* its last one. Budgets are in environment frames and agent "
        "steps: frames = agent steps x action repeat (the run's env kwargs, else the task's default). "
        "*Detectable difference*: the smallest true difference of mean returns that a two-sided two-sample "
        "t-test at the 5% level detects with 80% power, at the seeds and the observed standard deviation "
        "(noncentral t; `sb3_dsr.experiments.stats`); in the per-task table against an arm with as many seeds "
        "and the same spread as the row.",
        "",
    ]
    if grid in ENDPOINT_GRIDS:
        matched_runs, _, _ = state_matched_runs(roots)
        parts += [
            "## Pre-registered endpoints",
            "",
            gen_endpoints_intro(),
            "",
            gen_endpoints_section(runs, matched_runs, str(roots[0])),
            "",
        ]
    parts += ["## Per task", "", task_table(runs), ""]
    interval_name = (
        "Welch's t interval (Welch–Satterthwaite degrees of freedom)"
        if interval == "welch"
        else "a percentile bootstrap over seeds (10,000 resamples; too narrow at 3 seeds per arm)"
    )
    comparison = comparison_table(runs, method=interval, seed=seed)
    if comparison:
        parts += [
            f"## Against {BASELINE_ALGO}",
            "",
            f"Difference of the mean returns over seeds with its 95% interval by {interval_name}, for that "
            "comparison alone. *Welch p*: two-sided p-value of no difference; *Holm p*: adjusted by Holm over "
            "the table's comparisons of the same kind (every task and algorithm; final and best are two "
            "families), and a difference is called detected where it is below 0.05. *Final* is the primary "
            "number. The detectable difference is that of the pooled t-test at the two arms' pooled standard "
            "deviation; Welch's interval has a little less power (at 3 seeds per arm about 70% there instead of "
            "80%: `python -m sb3_dsr.experiments.stats`). Where it exceeds the effect sought, no difference "
            "detected means not testable at this power, not no effect.",
            "",
            comparison,
            "",
        ]
    metrics = metrics_table(runs)
    if metrics:
        parts += ["## Per-episode metrics at the final evaluation", "", metrics, ""]
    conditions = conditions_tables(runs)
    if conditions:
        parts += [
            "## Evaluation conditions",
            "",
            "The same deterministic policy at the same evaluation points behind the training videos (*train*), "
            "the unseen test videos (*test*, `evaluations.npz`), no distraction (*clean*) and the test videos "
            "with the Distracting Control Suite's camera and colour distractions at hard (*dcs_hard*); episode i "
            "of every condition and run starts from the same reset seed. *Final*: the last evaluation; *last 3*: "
            "the mean of the last three. The ratio test / train (generalisation; 1 = no gap) and the cost clean "
            "− train (what the training distraction costs) are computed per seed from its paired evaluations (the "
            "evaluation points and episodes both conditions have; seeds whose train return is not positive have no "
            "ratio), then mean ± s.e. over seeds.",
            "",
            conditions,
            "",
        ]
    matched = state_matched_tables(roots, method=interval, seed=seed)
    if matched:
        parts += [
            "## State-matched measures",
            "",
            "The trained encoder of each run on the same states for every model: the task's fixed random-action "
            "states, each drawn behind a training video, a test video and clean (`probe.json`'s `state_matched` "
            "section, `sb3_dsr.analysis.state_matched`), or, for runs whose probe predates them, the "
            "random-action states that a grid's saved t-SNE latents share (`reread.json`, "
            "`sb3_dsr.analysis.reread`: no clean renders). *Shift* a-b: mean distance between a state's latents "
            "under renders a and b over that between different states' (0 = the video does not move the latent, "
            "1 = the pairing is lost). *Retrieval* q -> train: share of the q renders whose nearest "
            "training-video render is the same state (chance: 1 / states). *Transfer*: normalised MSE of a ridge "
            "read-out of the state group fit on training-video renders and scored on test-video renders of "
            "held-out episodes (0 perfect, 1 = the mean). Mean ± s.e. over seeds. Against "
            f"{BASELINE_ALGO}: algorithm minus {BASELINE_ALGO}, the difference of the means over seeds with its "
            f"95% interval by {interval_name}; the seeds of two algorithms are different runs, so nothing is "
            "paired. The primary family is the files' `primary` list (below); which direction is better is "
            "theirs too. *Holm p*: Welch's p adjusted by Holm over the primary measures compared for that task "
            "and algorithm, the family the probe names as corrected for multiplicity; a difference is detected "
            "where it is below 0.05. Every other number here is secondary. The detectable difference is that of "
            "the pooled t-test at the two arms' pooled standard deviation (80% power, 5% level); where it exceeds "
            "the effect sought, no detected difference means not testable at this power.",
            "",
            matched,
            "",
        ]
    probes = probe_table(roots)
    if probes:
        parts += [
            "## What the encoders keep: state probe and background invariance",
            "",
            "On each run's final model (`python -m sb3_dsr.experiments.evidence`): normalised MSE of a ridge "
            "read-out of the true state from the frozen latent (0 = perfect, 1 = no better than the mean; "
            "*transfer* is fit on training-video episodes and scored on unseen test-video ones, *cross-fit* fit "
            "and scored on held-out test-video episodes), and the share of latent variance due to the background "
            "alone at a fixed state (0 = the background is ignored). *Random init* is the same network before "
            "training, the floor.",
            "",
            probes,
            "",
        ]
    tsne = tsne_table(roots, out)
    if tsne:
        table, tsne_pictures = tsne
        parts += [
            "## t-SNE: the same states behind training and test videos",
            "",
            "Pair distance ratio: median latent distance between the two renderings of one state over that "
            "between renderings of different states (0 = background ignored, about 1 = it dominates). The "
            "models are the runs' final ones (budgets in the per-task table).",
            "",
            table,
            "",
            *[f"![{p.stem}]({p.name})" for p in tsne_pictures],
            "",
        ]
    parts += [
        "## Aggregate",
        "",
        "rliable's definitions, computed by `sb3_dsr.experiments.stats`: the interquartile mean over tasks x "
        "seeds (DistractingDMC returns / 1000) and the probability of improvement over "
        f"{BASELINE_ALGO} (per task the chance that a run of the algorithm beats one of {BASELINE_ALGO}, the "
        "Mann-Whitney statistic with ties counted 1/2, averaged over tasks; 0.5 = no difference), each with a "
        f"95% stratified-bootstrap interval ({reps:,} resamples of the runs within each task). The detectable "
        "difference is that of the task mean of the scores (a stratified two-sample t-test at the per-task "
        "pooled spreads, 80% power, 5% level); the IQM's has no closed form. Every algorithm of a suite is "
        "counted on the same tasks with the same number of seeds (the lowest seeds of each), so that the rows "
        "compare; what that leaves out is listed below the table.",
        "",
        aggregate,
        "",
        "## Learning curves",
        "",
        *[f"![{p.stem}]({p.name})" for p in pictures[:1]],
        "",
        "Per task: " + ", ".join(f"[{p.stem.replace('curve_', '')}]({p.name})" for p in pictures[1:]),
        "",
        "## Where the runs ran",
        "",
        'From each run file\'s segments (a resumed run has one per start): `precision="auto"` runs the '
        "encoder in bf16 on CPUs with native bf16 and in fp32 elsewhere, so runs of one specification on "
        "different machines compute differently.",
        "",
        machines_table(runs),
        "",
    ]
    path = out / "report.md"
    write_text_atomic(path, "\n".join(parts))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sb3_dsr.experiments.report DIR ...`` (see the module documentation)."""
    parser = argparse.ArgumentParser(prog="python -m sb3_dsr.experiments.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("logdirs", nargs="+", help="results trees or rl-zoo3 log folders (searched recursively)")
    parser.add_argument("--out", default="reports/latest", help="output folder")
    parser.add_argument("--reps", type=int, default=50_000, help="bootstrap resamples (rliable's default)")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    parser.add_argument(
        "--interval",
        choices=stats.DIFFERENCE_METHODS,
        default=stats.DEFAULT_DIFFERENCE_METHOD,
        help="interval of the per-task differences (default: Welch's t; the bootstrap is too narrow at 3 seeds)",
    )
    parser.add_argument(
        "--grid",
        help=f"the grid the runs are of (its results folder first): {', '.join(ENDPOINT_GRIDS)} adds the endpoints "
        "its protocol fixed; other names add nothing",
    )
    args = parser.parse_args(argv)
    path = write_report(args.logdirs, args.out, reps=args.reps, seed=args.seed, interval=args.interval, grid=args.grid)
    print(path.read_text())
    print(f"\nwritten: {path}")
    return 0
