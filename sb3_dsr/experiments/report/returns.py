"""Return tables: per task and algorithm, each algorithm against the baseline, and the aggregate over tasks."""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Sequence

import numpy as np

from sb3_dsr.experiments import stats
from sb3_dsr.experiments.report.runs import (
    Run,
    _count,
    _detectable,
    _fmt,
    _groups,
    budget,
    mean_and_se,
    normalized_score,
    suite,
)


def task_table(runs: Sequence[Run]) -> str:
    """Markdown: per task and algorithm, best and final evaluation return, mean ± s.e. over seeds, and the
    smallest difference detectable against an arm of as many seeds and the same spread (80% power)."""
    lines = [
        "| task | algorithm | seeds | budget (last eval) | best eval return | final eval return "
        "| detectable difference, best / final |",
        "|---|---|---|---|---|---|---|",
    ]
    for (env, algo), group in _groups(runs).items():
        best_values, final_values = [r.best for r in group], [r.final for r in group]
        best, final = mean_and_se(best_values), mean_and_se(final_values)
        detectable = f"{_detectable(best_values)} / {_detectable(final_values)}"
        lines.append(
            f"| {env} | {algo} | {len(group)} | {budget(group)} | {_fmt(*best)} | {_fmt(*final)} | {detectable} |"
        )
    return "\n".join(lines)


#: The baseline each algorithm is compared with in :func:`comparison_table` and :func:`aggregate_table`.
BASELINE_ALGO = "drq"


def comparison_table(
    runs: Sequence[Run], baseline: str = BASELINE_ALGO, method: str = stats.DEFAULT_DIFFERENCE_METHOD, seed: int = 0
) -> str | None:
    """Markdown: per task, each algorithm against ``baseline``, for the final and the best evaluation.

    Columns: the difference of the mean returns over seeds with its 95% interval by ``method``
    (:func:`stats.difference_interval`: Welch's by default), Welch's two-sided p-value, the p-value adjusted
    by Holm over the table's comparisons of the same kind (every task and algorithm, final and best apart),
    the smallest difference the two arms could detect (:func:`stats.minimum_detectable_difference` at their
    seeds and pooled standard deviation) and the verdict: a difference is detected where the Holm-adjusted
    p-value is below 0.05. Needs at least 2 seeds on both sides; ``None`` if no comparison can be made.
    """
    groups = _groups(runs)
    rows: list[tuple[str, str, str, str, stats.Difference, float]] = []
    for (env, algo), group in groups.items():
        reference = groups.get((env, baseline))
        if algo == baseline or reference is None or len(group) < 2 or len(reference) < 2:
            continue
        for which in ("final", "best"):
            values, ref_values = ([getattr(r, which) for r in g] for g in (group, reference))
            difference = stats.difference_interval(values, ref_values, method=method, seed=seed)
            detectable = stats.minimum_detectable_difference(
                stats.pooled_sd(values, ref_values), len(values), len(ref_values)
            )
            rows.append((env, algo, budget(group + reference), which, difference, detectable))
    if not rows:
        return None
    adjusted: dict[int, float] = {}
    for which in ("final", "best"):
        family = [i for i, row in enumerate(rows) if row[3] == which]
        adjusted.update(zip(family, stats.holm([rows[i][4].p_value for i in family]), strict=True))
    lines = [
        f"| task | algorithm | seeds vs {baseline} | budget (last eval) | which | difference of means [95% CI] "
        "| Welch p | Holm p | detectable difference (80% power) | verdict |",
        "|---|---|---|---|---|---|---:|---:|---:|---|",
    ]
    for i, (env, algo, spent, which, difference, detectable) in enumerate(rows):
        if adjusted[i] < stats.ALPHA:
            verdict = f"{algo if difference.estimate > 0 else baseline} better"
        else:
            verdict = "no detected difference"
        lines.append(
            f"| {env} | {algo} | {difference.n_x} vs {difference.n_y} | {spent} | {which} | "
            f"{difference.estimate:+.1f} [{difference.low:+.1f}, {difference.high:+.1f}] | "
            f"{difference.p_value:.3f} | {adjusted[i]:.3f} | {detectable:.1f} | {verdict} |"
        )
    return "\n".join(lines)


def metrics_table(runs: Sequence[Run]) -> str | None:
    """Markdown: per-episode metrics (e.g. Table 2's) at the final evaluation, mean ± s.e. over seeds, and the
    smallest difference of final return detectable against an arm of as many seeds and the same spread."""
    with_metrics = [run for run in runs if run.metrics]
    if not with_metrics:
        return None
    names = sorted({name for run in with_metrics for name in run.metrics})
    lines = [
        "| task | algorithm | seeds | budget (last eval) | final eval return | detectable difference | "
        + " | ".join(names)
        + " |",
        "|---|---|---|---|---|---|" + "---|" * len(names),
    ]
    for (env, algo), group in _groups(with_metrics).items():
        cells = [
            _fmt(*mean_and_se([r.metrics[n][-1].mean() for r in group if n in r.metrics]), digits=2) for n in names
        ]
        finals = [r.final for r in group]
        lines.append(
            f"| {env} | {algo} | {len(group)} | {budget(group)} | {_fmt(*mean_and_se(finals))} | "
            f"{_detectable(finals)} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------------------------- evaluation conditions
def _lowest_seeds(runs: Sequence[Run], envs: Sequence[str] | None, runs_per_task: int | None) -> dict[str, list[Run]]:
    """Per task (default: every task of ``runs``), its ``runs_per_task`` runs of lowest seed (default: as many as
    the task with the fewest has)."""
    by_env: dict[str, list[Run]] = defaultdict(list)
    for run in runs:
        by_env[run.env].append(run)
    envs = sorted(by_env) if envs is None else sorted(envs)
    n = min(len(by_env[env]) for env in envs) if runs_per_task is None else runs_per_task
    return {env: sorted(by_env[env], key=lambda r: -1 if r.seed is None else r.seed)[:n] for env in envs}


def score_matrix(
    runs: Sequence[Run], which: str, envs: Sequence[str] | None = None, runs_per_task: int | None = None
) -> tuple[np.ndarray, list[str]]:
    """(runs_per_task, num_tasks) normalized scores of one algorithm's runs, lowest seeds first.

    :param envs: the tasks (default: every task of ``runs``)
    :param runs_per_task: runs kept per task (default: the fewest any of the tasks has)
    """
    selected = _lowest_seeds(runs, envs, runs_per_task)
    columns = [[normalized_score(env, getattr(run, which)) for run in group] for env, group in selected.items()]
    return np.asarray(columns, dtype=np.float64).T, list(selected)


def common_tasks(runs_by_algo: dict[str, Sequence[Run]]) -> tuple[list[str], int]:
    """The tasks and the runs per task on which one suite's aggregate compares its algorithms.

    IQM pools tasks x runs, so algorithms aggregated over different tasks, or over different runs per task,
    are not comparable (while a grid is in progress, a task one algorithm has not reached would count for the
    other only). Every algorithm gets the same tasks and the same number of runs per task: of the tasks all
    algorithms have run, those with at least ``n`` runs of each, for the ``n`` that keeps the most task-runs
    (a tie goes to more runs per task, which gives the bootstrap within-task spread to resample).

    :return: (tasks, runs per task); no tasks where the algorithms have none in common
    """
    per_algo = [Counter(run.env for run in algo_runs) for algo_runs in runs_by_algo.values()]
    tasks = set().union(*per_algo)
    counts = {env: min(per_task[env] for per_task in per_algo) for env in tasks}  # the algorithm with the fewest
    best: tuple[int, int] = (0, 0)  # (task-runs, runs per task)
    for n in sorted(set(counts.values()) - {0}):
        best = max(best, (n * sum(count >= n for count in counts.values()), n))
    n = best[1]
    return (sorted(env for env, count in counts.items() if n and count >= n), n)


def aggregate_table(runs: Sequence[Run], reps: int = 50_000, seed: int = 0, baseline: str = BASELINE_ALGO) -> str:
    """Markdown: per suite and algorithm (best and final), over the tasks and runs per task of
    :func:`common_tasks`: the IQM with its 95% stratified-bootstrap interval (:func:`stats.iqm_interval`), the
    probability of improvement over ``baseline`` with its interval
    (:func:`stats.probability_of_improvement_interval`) and the smallest difference of the task-mean score
    from ``baseline`` detectable at 80% power (:func:`stats.mean_difference_mde`, per-task pooled spreads);
    then a line per suite naming what the common tasks leave out."""
    lines = [
        "| suite | algorithm | tasks x seeds | budget (last eval) | IQM best [95% CI] | IQM final [95% CI] "
        f"| P(better than {baseline}) best [95% CI] | P(better than {baseline}) final [95% CI] "
        f"| detectable difference from {baseline}, task mean, best / final |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    notes: list[str] = []
    by_suite: dict[str, dict[str, list[Run]]] = defaultdict(lambda: defaultdict(list))
    for run in runs:
        by_suite[suite(run.env)][run.algo].append(run)
    for name in sorted(by_suite):
        runs_by_algo = by_suite[name]
        envs, n = common_tasks(runs_by_algo)
        if not envs:
            notes.append(
                f"{name}: no task with runs of every algorithm ({', '.join(sorted(runs_by_algo))}), no aggregate."
            )
            continue
        matrices = {
            (algo, which): score_matrix(runs_by_algo[algo], which, envs, n)[0]
            for algo in runs_by_algo
            for which in ("best", "final")
        }
        for algo in sorted(runs_by_algo):
            cells = []
            for which in ("best", "final"):
                interval = stats.iqm_interval(matrices[(algo, which)], reps=reps, seed=seed)
                cells.append(f"{interval.estimate:.3f} [{interval.low:.3f}, {interval.high:.3f}]")
            detectable = []
            for which in ("best", "final"):
                if algo == baseline or baseline not in runs_by_algo:
                    cells.append("—" if algo == baseline else f"n/a (no {baseline})")
                    continue
                x, y = matrices[(algo, which)], matrices[(baseline, which)]
                poi = stats.probability_of_improvement_interval(x, y, reps=reps, seed=seed)
                cells.append(f"{poi.estimate:.2f} [{poi.low:.2f}, {poi.high:.2f}]")
                if n >= 2:
                    sds = [stats.pooled_sd(x[:, task], y[:, task]) for task in range(len(envs))]
                    detectable.append(f"{stats.mean_difference_mde(sds, n):.3f}")
            spent = budget([r for group in _lowest_seeds(runs_by_algo[algo], envs, n).values() for r in group])
            lines.append(
                f"| {name} | {algo} | {len(envs)} x {n} | {spent} | "
                + " | ".join(cells)
                + f" | {' / '.join(detectable) if detectable else ('—' if algo == baseline else 'n/a')} |"
            )
        left_out = []
        for algo in sorted(runs_by_algo):
            per_task = Counter(run.env for run in runs_by_algo[algo])
            left_out += [
                f"{env} ({algo}: {_count(count, 'run')})" for env, count in sorted(per_task.items()) if env not in envs
            ]
            extra = sum(count - n for env, count in per_task.items() if env in envs)
            if extra:
                left_out.append(f"{_count(extra, 'more run')} of {algo} on these tasks")
        notes.append(
            f"{name}: {', '.join(envs)}, the lowest {_count(n, 'seed')} of each"
            + (
                f"; left out so that every algorithm counts the same tasks and runs: {'; '.join(left_out)}."
                if left_out
                else "."
            )
        )
    return "\n".join(lines + [""] + [f"- {note}" for note in notes])


# ------------------------------------------------------------------------------------------------- evidence
