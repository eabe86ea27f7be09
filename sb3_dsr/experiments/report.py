"""Markdown tables and learning curves from finished runs: per task and algorithm, and aggregated over tasks.

    python -m sb3_dsr.experiments.report DIR [DIR ...] [--out reports/NAME] [--reps 50000] [--interval welch]

Reads every run below the DIRs: a results tree (``results/<grid>/<algo>/<env>/seed_<n>/``, written by the
runner's collect step) or rl-zoo3 log folders (``<algo>/<env>_<id>/``). A run is a folder with an
``evaluations.npz``; its algorithm, env, seed and env kwargs come from sb3-dsr's ``sb3_dsr_run.json``,
else from rl-zoo3's ``<env>/config.yml`` and ``<env>/args.yml`` and the folder names; its action repeat from
those env kwargs, else the env's default for the task (:data:`envs.DMC_TASKS`). Every budget is stated in
both units: environment frames and agent steps (frames = agent steps x action repeat). It writes into
``--out``:

* ``report.md``: per task and algorithm the mean and standard error over seeds of the best evaluation
  (the paper's Table 1 number: best mean return over the evaluations) and of the final evaluation; each
  algorithm against DrQ per task: the difference of means with a 95% interval (Welch's by default,
  :mod:`sb3_dsr.experiments.stats`), Welch's p-value and its Holm adjustment; for tasks with per-episode
  metrics (``metric_*`` arrays, e.g. the driving task's Table 2 columns) the same columns at the final
  evaluation; then, per suite, the interquartile mean (IQM) over tasks x seeds with a 95%
  stratified-bootstrap interval and the probability of improvement over DrQ (rliable's definitions), of
  returns divided by 1000 for DistractingDMC (its maximum return) and of raw returns otherwise, every
  algorithm over the same tasks and number of seeds (:func:`common_tasks`; what that leaves out of a grid
  in progress is listed). Every results table states the smallest difference its seeds could detect
  (80% power, two-sided 5% level, at the observed spread);
* ``learning_curves.png`` (every task) and ``curve_<env>.png`` (one per task): evaluation return
  against environment frames (bottom axis) and agent steps (top axis), mean and standard error over seeds.
* where :mod:`sb3_dsr.experiments.evidence` has written them (``probe.json`` in a run's folder,
  ``tsne/*.json`` and ``.png``): the state probe and background-invariance scores per task and algorithm,
  mean and standard error over seeds, and the t-SNE figures (copied into ``--out``) with their pair distance
  ratios;
* where runs have evaluation conditions (``evaluations_<name>.npz`` beside ``evaluations.npz``, see
  :mod:`sb3_dsr.zoo.conditions`): per task and algorithm the return under each condition (final evaluation and
  mean of the last three), the generalisation ratio test/train and the distraction cost clean minus train,
  paired by seed; a run that lacks a condition its task's other runs (or its run file) have is listed as missing;
* where runs have them (``probe.json``'s ``state_matched`` section, or for runs whose probe predates it their
  grid's ``reread.json``, :mod:`sb3_dsr.analysis.reread`): the trained encoders' state-matched measures per task
  and algorithm (shift, retrieval with its chance level, transfer per state group) and, per task, each algorithm
  minus DrQ on the primary measures with a 95% interval, Welch's p, Holm over the primary family and the
  detectable difference; a run whose probe predates them and that no re-read covers is listed as such;
* where the runs ran: runs per CPU, device, encoder precision, torch version and code revision, from the
  machine record of each segment of the run files (:mod:`sb3_dsr.common.provenance`).

Evaluations are those rl-zoo3 made during training (sb3-dsr's YAML: every 10K frames, 10 episodes, on the
test videos). "Best" numbers pick the best of many noisy evaluations and are optimistic; "final" is not.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections import Counter, defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_dsr.common.atomic import atomic_path, copy_atomic, write_text_atomic
from sb3_dsr.experiments import stats
from sb3_dsr.experiments.grids import VARIANT_SEPARATOR

__all__ = [
    "ConditionEvaluations",
    "Run",
    "StateMatchedRun",
    "aggregate_table",
    "common_tasks",
    "budget",
    "comparison_table",
    "conditions_tables",
    "find_runs",
    "mean_and_se",
    "normalized_score",
    "plot_curves",
    "probe_table",
    "run_conditions",
    "state_matched_runs",
    "state_matched_tables",
    "task_table",
    "tsne_table",
    "write_report",
]

_RUN_DIR = re.compile(r"^(?P<env>.+)_(?P<id>\d+)$")
DMC_MAX_RETURN = 1000.0


@dataclass
class Run:
    """One rl-zoo3 run: its evaluations and what identifies it."""

    path: Path
    algo: str
    env: str
    seed: int | None
    action_repeat: int
    timesteps: np.ndarray  # (n_evals,) agent steps
    returns: np.ndarray  # (n_evals, n_episodes)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (n_evals, n_episodes)
    machines: list[dict[str, Any]] = field(default_factory=list)  # per segment of the run: where it ran

    @property
    def frames(self) -> np.ndarray:
        """Environment frames of each evaluation (agent steps x action repeat)."""
        return self.timesteps * self.action_repeat

    @property
    def mean_returns(self) -> np.ndarray:
        """Mean return of each evaluation over its episodes."""
        return self.returns.mean(axis=1)

    @property
    def best(self) -> float:
        """The best mean evaluation return (the paper's Table 1 number; optimistic)."""
        return float(self.mean_returns.max())

    @property
    def final(self) -> float:
        """The mean return of the last evaluation."""
        return float(self.mean_returns[-1])


class _ArgsLoader:
    """Reads rl-zoo3's args.yml (an OrderedDict dump) without constructing arbitrary Python objects."""

    @staticmethod
    def load(path: Path) -> dict[str, Any]:
        import yaml

        class Loader(yaml.SafeLoader):
            pass

        def ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
            (pairs,) = loader.construct_sequence(node, deep=True)
            return dict(pairs)

        Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered_dict)
        Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)
        with open(path) as file:
            return yaml.load(file, Loader=Loader) or {}


def _default_action_repeat(env: str) -> int:
    try:
        from envs import DMC_TASKS
    except ImportError:
        return 1
    match = re.match(r"^DistractingDMC-(?P<domain>.+)-(?P<task>[^-]+)-v\d+$", env)
    if match is None:
        return 1
    return int(DMC_TASKS.get((match["domain"], match["task"]), 4))


def _variant(path: Path) -> str | None:
    """The variant the runner's done record (``runner.json``, in the results tree) gives the run, if any."""
    record = path / "runner.json"
    if not record.is_file():
        return None
    try:
        return (json.loads(record.read_text()).get("spec") or {}).get("variant")
    except json.JSONDecodeError:
        return None


def _with_variant(algo: str, path: Path) -> str:
    """``algo``, or ``<algo>-<variant>`` for a run of a named variant (``RunSpec.variant``): its own row."""
    variant = _variant(path)
    return algo if variant is None else f"{algo}{VARIANT_SEPARATOR}{variant}"


def load_run(path: Path) -> Run | None:
    """The run in ``path`` (an rl-zoo3 run directory or a results folder), or None if it has no evaluations
    yet or nothing says which algorithm and env it is."""
    evaluations = path / "evaluations.npz"
    if not evaluations.is_file():
        return None
    run_file = path / "sb3_dsr_run.json"
    run = json.loads(run_file.read_text()) if run_file.is_file() else {}
    match = _RUN_DIR.match(path.name)
    env = run.get("env") or (match["env"] if match else None)
    algo = run.get("algo") or (path.parent.name if match else None)
    if env is None or algo is None:
        return None
    algo = _with_variant(algo, path)
    seed: int | None = None
    env_kwargs: dict[str, Any] = {}
    if run:
        seed, env_kwargs = run.get("seed"), run.get("env_kwargs") or {}
    else:
        # rl-zoo3 saves the env kwargs it used (the YAML's, or the command line's in their place) in config.yml;
        # args.yml has the command line's only.
        args = _ArgsLoader.load(path / env / "args.yml") if (path / env / "args.yml").is_file() else {}
        config = _ArgsLoader.load(path / env / "config.yml") if (path / env / "config.yml").is_file() else {}
        seed, env_kwargs = args.get("seed"), config.get("env_kwargs") or args.get("env_kwargs") or {}
    repeat = env_kwargs.get("action_repeat") if isinstance(env_kwargs, dict) else None
    with np.load(evaluations) as data:
        timesteps = np.asarray(data["timesteps"], dtype=np.int64)
        returns = np.asarray(data["results"], dtype=np.float64).reshape(len(timesteps), -1)
        metrics = {
            key[len("metric_") :]: np.asarray(data[key], dtype=np.float64).reshape(len(timesteps), -1)
            for key in data.files
            if key.startswith("metric_")
        }
    if timesteps.size == 0:
        return None
    return Run(
        path=path,
        algo=algo,
        env=env,
        seed=None if seed is None else int(seed),
        action_repeat=int(repeat) if repeat else _default_action_repeat(env),
        timesteps=timesteps,
        returns=returns,
        metrics=metrics,
        machines=[
            segment["machine"] for segment in run.get("segments", []) if isinstance(segment.get("machine"), dict)
        ],
    )


def find_runs(roots: Iterable[str | Path]) -> list[Run]:
    """Every run with evaluations below ``roots``, sorted by env, algo, seed."""
    runs = []
    for root in roots:
        for evaluations in sorted(Path(root).rglob("evaluations.npz")):
            run = load_run(evaluations.parent)
            if run is not None:
                runs.append(run)
    return sorted(runs, key=lambda r: (r.env, r.algo, -1 if r.seed is None else r.seed, str(r.path)))


# ------------------------------------------------------------------------------------------------ statistics
def mean_and_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (sample std with ddof=1 over sqrt(n); NaN for one value)."""
    array = np.asarray(values, dtype=np.float64)
    if array.size == 0:
        return math.nan, math.nan
    se = float(array.std(ddof=1) / math.sqrt(array.size)) if array.size > 1 else math.nan
    return float(array.mean()), se


def normalized_score(env: str, value: float | np.ndarray) -> float | np.ndarray:
    """DistractingDMC returns over 1000 (the suite's maximum); other returns as they are."""
    return value / DMC_MAX_RETURN if env.startswith("DistractingDMC-") else value


def suite(env: str) -> str:
    """The benchmark suite an env belongs to (its tasks are aggregated together)."""
    return "DistractingDMC" if env.startswith("DistractingDMC-") else env


def _count_label(value: int) -> str:
    """A count in a budget: 50000 -> 50K, 12500 -> 12.5K, 2000000 -> 2M; others with thousands separators."""
    if value >= 1_000_000 and value % 10_000 == 0:
        return f"{value / 1e6:g}M"
    if value >= 1_000 and value % 10 == 0:
        return f"{value / 1e3:g}K"
    return f"{value:,}"


def _span(values: Iterable[int]) -> str:
    ordered = sorted(set(values))
    low, high = _count_label(ordered[0]), _count_label(ordered[-1])
    return low if low == high else f"{low}-{high}"


def budget(runs: Sequence[Run]) -> str:
    """The runs' budget at their last evaluation in both units, e.g. ``50K frames (12.5K agent steps)``; a range
    where they differ (tasks of other action repeats, a run in progress)."""
    frames = _span(int(run.frames[-1]) for run in runs)
    steps = _span(int(run.timesteps[-1]) for run in runs)
    return f"{frames} frames ({steps} agent steps)"


# --------------------------------------------------------------------------------------------------- tables
def _fmt(mean: float, se: float, digits: int = 1) -> str:
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.{digits}f}" if math.isnan(se) else f"{mean:.{digits}f} ± {se:.{digits}f}"


def _groups(runs: Sequence[Run]) -> dict[tuple[str, str], list[Run]]:
    groups: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.env, run.algo)].append(run)
    return dict(sorted(groups.items()))


def _detectable(values: Sequence[float], digits: int = 1) -> str:
    """The smallest difference from another arm of as many seeds and the same spread as ``values`` that the
    two-sided two-sample t-test at 5% detects with 80% power (:func:`stats.minimum_detectable_difference`)."""
    if len(values) < 2:
        return "n/a"
    return f"{stats.minimum_detectable_difference(float(np.std(values, ddof=1)), len(values)):.{digits}f}"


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
#: The condition of ``evaluations.npz`` itself (rl-zoo3's evaluation env: the unseen test videos).
TEST_CONDITION = "test"
#: The order conditions are shown in; others follow alphabetically.
CONDITION_ORDER = ("train", "test", "clean", "dcs_hard")
#: Evaluations averaged in the "last three" column.
LAST_EVALUATIONS = 3


@dataclass
class ConditionEvaluations:
    """One run's evaluations under one condition.

    :param timesteps: (n_evals,) agent steps
    :param returns: (n_evals, n_episodes)
    :param reset_seeds: (n_evals, n_episodes) reset seed of each episode, ``None`` where the file has none
    """

    timesteps: np.ndarray
    returns: np.ndarray
    reset_seeds: np.ndarray | None

    def at(self, steps: Sequence[int], episodes: int | None = None) -> np.ndarray:
        """Mean return of the evaluations at ``steps`` (each must be one of :attr:`timesteps`), over their first
        ``episodes`` episodes (default: all)."""
        index = {int(t): i for i, t in enumerate(self.timesteps)}
        return np.array([self.returns[index[int(t)], :episodes].mean() for t in steps])


def _condition_name(path: Path) -> str:
    return TEST_CONDITION if path.name == "evaluations.npz" else path.stem.removeprefix("evaluations_")


def run_conditions(run: Run) -> dict[str, ConditionEvaluations]:
    """The conditions of ``run`` found in its folder: ``"test"`` (``evaluations.npz``) and one per
    ``evaluations_<name>.npz``; files without evaluations are left out (and so count as missing)."""
    found: dict[str, ConditionEvaluations] = {}
    for path in [run.path / "evaluations.npz", *sorted(run.path.glob("evaluations_*.npz"))]:
        if not path.is_file():
            continue
        with np.load(path) as data:
            timesteps = np.asarray(data["timesteps"], dtype=np.int64)
            if timesteps.size == 0:
                continue
            returns = np.asarray(data["results"], dtype=np.float64).reshape(len(timesteps), -1)
            seeds = np.asarray(data["reset_seeds"], dtype=np.int64) if "reset_seeds" in data.files else None
        found[_condition_name(path)] = ConditionEvaluations(timesteps, returns, seeds)
    return found


def _requested_conditions(run: Run) -> set[str]:
    """The conditions the run file says the run was asked to evaluate (empty for runs without that record)."""
    run_file = run.path / "sb3_dsr_run.json"
    if not run_file.is_file():
        return set()
    recorded = json.loads(run_file.read_text()).get("eval_conditions") or []
    return {str(item["name"]) for item in recorded if isinstance(item, dict) and "name" in item}


def _ordered(names: Iterable[str]) -> list[str]:
    names = set(names)
    return [n for n in CONDITION_ORDER if n in names] + sorted(names - set(CONDITION_ORDER))


def _run_label(run: Run) -> str:
    return f"{run.algo} {run.env} seed {run.seed} ({run.path})"


def _last(values: np.ndarray) -> float:
    return float(np.mean(values[-LAST_EVALUATIONS:]))


def _paired(a: ConditionEvaluations, b: ConditionEvaluations) -> tuple[np.ndarray, np.ndarray] | None:
    """Mean returns of ``a`` and ``b`` at the timesteps both evaluated (in order), over the episodes both ran
    (the first ``min`` of their episode counts: the same reset seeds); ``None`` if no timestep is shared."""
    common = sorted(set(a.timesteps.tolist()) & set(b.timesteps.tolist()))
    episodes = min(a.returns.shape[1], b.returns.shape[1])
    return (a.at(common, episodes), b.at(common, episodes)) if common else None


def _unpaired_seeds(run: Run, conditions: dict[str, ConditionEvaluations]) -> list[str]:
    """Conditions of ``run`` whose reset seeds are missing or differ from another condition's on the episodes and
    evaluations they share (their differences are then not paired by episode)."""
    problems = []
    names = _ordered(conditions)
    reference = next((n for n in names if conditions[n].reset_seeds is not None), None)
    for name in names:
        seeds = conditions[name].reset_seeds
        if seeds is None:
            problems.append(f"{name} (no reset_seeds)")
            continue
        if reference is None or name == reference:
            continue
        other = conditions[reference]
        assert other.reset_seeds is not None
        rows = {int(t): i for i, t in enumerate(other.timesteps)}
        width = min(seeds.shape[1], other.reset_seeds.shape[1])
        for i, t in enumerate(conditions[name].timesteps):
            j = rows.get(int(t))
            if j is not None and not np.array_equal(seeds[i, :width], other.reset_seeds[j, :width]):
                problems.append(f"{name} (reset seeds differ from {reference}'s)")
                break
    return problems


def conditions_tables(runs: Sequence[Run]) -> str | None:
    """Markdown: the evaluation conditions of the tasks whose runs have any besides ``test``.

    First, per task, algorithm and condition, the mean ± s.e. over seeds of the final evaluation's return and of
    the mean return of the last three evaluations. Then, per task and algorithm, paired by seed and episode (each
    seed's two conditions at the evaluations both made, over the episodes both ran): the generalisation ratio
    test/train and the distraction cost clean minus train, mean ± s.e. over seeds. Then the runs that lack a condition (of the task's other runs or of their
    own run file) as ``missing:`` lines, and runs whose conditions were not reset with the same seeds.
    ``None`` when no run has a condition besides ``test``.
    """
    per_run = {id(run): run_conditions(run) for run in runs}
    envs_with_conditions = {
        run.env
        for run in runs
        if set(per_run[id(run)]) - {TEST_CONDITION} or _requested_conditions(run) - {TEST_CONDITION}
    }
    if not envs_with_conditions:
        return None
    groups = {key: group for key, group in _groups(runs).items() if key[0] in envs_with_conditions}
    expected: dict[str, set[str]] = defaultdict(lambda: {TEST_CONDITION})
    for run in runs:
        if run.env in envs_with_conditions:
            expected[run.env] |= set(per_run[id(run)]) | _requested_conditions(run)
    returns_lines = [
        "| task | algorithm | condition | seeds | final eval return | mean of last 3 evals |",
        "|---|---|---|---|---|---|",
    ]
    gap_lines = [
        "| task | algorithm | seeds | test / train, final | test / train, last 3 | clean − train, final "
        "| clean − train, last 3 |",
        "|---|---|---|---|---|---|---|",
    ]
    notes: list[str] = []
    for (env, algo), group in groups.items():
        for name in _ordered(expected[env]):
            have = [per_run[id(run)][name] for run in group if name in per_run[id(run)]]
            final = mean_and_se([c.returns[-1].mean() for c in have])
            last = mean_and_se([_last(c.returns.mean(axis=1)) for c in have])
            returns_lines.append(f"| {env} | {algo} | {name} | {len(have)} | {_fmt(*final)} | {_fmt(*last)} |")
        ratio_final, ratio_last, cost_final, cost_last = [], [], [], []
        for run in group:
            conditions = per_run[id(run)]
            train = conditions.get("train")
            pair = _paired(conditions[TEST_CONDITION], train) if train and TEST_CONDITION in conditions else None
            if pair is not None:
                test_returns, train_returns = pair
                if train_returns[-1] > 0:
                    ratio_final.append(test_returns[-1] / train_returns[-1])
                if _last(train_returns) > 0:
                    ratio_last.append(_last(test_returns) / _last(train_returns))
            clean = conditions.get("clean")
            pair = _paired(clean, train) if clean and train else None
            if pair is not None:
                clean_returns, train_returns = pair
                cost_final.append(clean_returns[-1] - train_returns[-1])
                cost_last.append(_last(clean_returns) - _last(train_returns))
        counts = sorted({len(ratio_final), len(ratio_last), len(cost_final), len(cost_last)})
        seeds = str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
        cells = [_fmt(*mean_and_se(v), digits=3) for v in (ratio_final, ratio_last)]
        cells += [_fmt(*mean_and_se(v)) for v in (cost_final, cost_last)]
        gap_lines.append(f"| {env} | {algo} | {seeds} | " + " | ".join(cells) + " |")
        for run in group:
            conditions = per_run[id(run)]
            missing = [n for n in _ordered(expected[env]) if n not in conditions]
            if missing:
                files = ", ".join(
                    ("evaluations.npz" if n == TEST_CONDITION else f"evaluations_{n}.npz") for n in missing
                )
                notes.append(f"missing: {_run_label(run)}: {files}")
            unpaired = _unpaired_seeds(run, conditions)
            if unpaired:
                notes.append(f"not paired by reset seed: {_run_label(run)}: {', '.join(unpaired)}")
    parts = ["\n".join(returns_lines), "", "\n".join(gap_lines)]
    if notes:
        parts += ["", *[f"- {note}" for note in notes]]
    return "\n".join(parts)


def _machine_key(machine: dict[str, Any] | None) -> tuple[str, ...]:
    if machine is None:
        return ("not recorded",) * 6
    capability = str(machine.get("torch_cpu_capability", "?"))
    return (
        str(machine.get("cpu", "?")),
        capability + (", native bf16" if machine.get("cpu_native_bf16") else ""),
        str(machine.get("cuda") or machine.get("device", "?")),
        str(machine.get("encoder_dtype") or "float32 (stock policy)"),
        str(machine.get("torch", "?")),
        str(machine.get("code_revision") or "not a git checkout")[:12],
    )


def machines_table(runs: Sequence[Run]) -> str:
    """Where the runs ran: runs and run segments (a resumed run has several) per machine, software and encoder
    precision; runs from before the record was kept count as not recorded."""
    runs_per_key: dict[tuple[str, ...], set[int]] = defaultdict(set)
    segments_per_key: dict[tuple[str, ...], int] = defaultdict(int)
    for index, run in enumerate(runs):
        for machine in run.machines or [None]:
            key = _machine_key(machine)
            runs_per_key[key].add(index)
            segments_per_key[key] += 1
    lines = [
        "| CPU | torch CPU capability | device | encoder dtype | torch | code | runs | segments |",
        "|---|---|---|---|---|---|---:|---:|",
    ]
    for key in sorted(runs_per_key):
        lines.append("| " + " | ".join(key) + f" | {len(runs_per_key[key])} | {segments_per_key[key]} |")
    return "\n".join(lines)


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


def _count(count: int, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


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
#: The probe scores the report shows: (column, target group, metric), from each run's ``probe.json``.
PROBE_COLUMNS = (
    ("qpos, test transfer", "qpos", "test_transfer"),
    ("qpos, test cross-fit", "qpos", "test_crossfit"),
    ("qvel, test transfer", "qvel", "test_transfer"),
    ("task, test transfer", "task", "test_transfer"),
    ("reward, test transfer", "reward", "test_transfer"),
)


def _probe_files(roots: Iterable[str | Path]) -> list[dict[str, Any]]:
    """The probe results below ``roots`` (written by :mod:`sb3_dsr.experiments.evidence`), with their algorithm."""
    found = []
    for root in roots:
        for path in sorted(Path(root).rglob("probe.json")):
            result = json.loads(path.read_text())
            run_file = path.parent / "sb3_dsr_run.json"
            run = json.loads(run_file.read_text()) if run_file.is_file() else {}
            model = result.get("model", {})
            seed = run.get("seed", model.get("seed"))
            found.append(
                {
                    "env": result["env"],
                    "algo": _with_variant(run.get("algo") or model.get("algo") or "?", path.parent),
                    "seed": None if seed is None else int(seed),
                    "path": path.parent,
                    "result": result,
                }
            )
    return found


def probe_table(roots: Iterable[str | Path]) -> str | None:
    """Markdown: per task and algorithm, the state probe's normalised MSE and the background-variance share of
    the trained encoder and of its random initialisation (the floor), mean ± s.e. over seeds; with the
    training budget of the probed models in frames and agent steps."""
    found = _probe_files(roots)
    if not found:
        return None
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for item in found:
        groups[(item["env"], item["algo"])].append(item)
    header = [name for name, _, _ in PROBE_COLUMNS] + ["background share, test videos", "latent std, test videos"]
    lines = [
        "| task | algorithm | encoder | seeds | model at | " + " | ".join(header) + " |",
        "|---|---|---|---|---|" + "---|" * len(header),
    ]
    for (env, algo), group in sorted(groups.items()):
        model_at = _probed_budget(env, group)
        for encoder in ("trained", "init"):
            cells = []
            for _, target, metric in PROBE_COLUMNS:
                values = [
                    item["result"]["probe"][encoder]["targets"][target][metric]
                    for item in group
                    if target in item["result"]["probe"][encoder]["targets"]
                ]
                cells.append(_fmt(*mean_and_se([v for v in values if v is not None]), digits=3))
            shares = [item["result"]["invariance"][encoder].get("test_videos") for item in group]
            cells.append(_fmt(*mean_and_se([v for v in shares if v is not None]), digits=3))
            stds = [item["result"]["probe"][encoder]["latent_std"]["test"] for item in group]
            cells.append(_fmt(*mean_and_se(stds), digits=3))
            label = "trained" if encoder == "trained" else "random init"
            lines.append(f"| {env} | {algo} | {label} | {len(group)} | {model_at} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _probed_budget(env: str, group: Sequence[dict[str, Any]]) -> str:
    """The training budget of the probed models (``model.num_timesteps`` of ``probe.json``, agent steps) in both
    units; "?" where a probe file does not record it."""
    steps, frames = [], []
    for item in group:
        done = item["result"].get("model", {}).get("num_timesteps")
        if done is None:
            return "?"
        repeat = (item["result"].get("env_kwargs") or {}).get("action_repeat") or _default_action_repeat(env)
        steps.append(int(done))
        frames.append(int(done) * int(repeat))
    return f"{_span(frames)} frames ({_span(steps)} agent steps)"


# ------------------------------------------------------------------------------------- state-matched measures
#: What a re-read of a grid's saved t-SNE latents writes into its results folder (:mod:`sb3_dsr.analysis.reread`).
REREAD_FILE = "reread.json"
#: The shift and retrieval columns of the state-matched table: (column, measure path within an encoder's entry).
STATE_MATCHED_COLUMNS = (
    ("shift train-test", "shift.train_test"),
    ("shift train-clean", "shift.train_clean"),
    ("shift test-clean", "shift.test_clean"),
    ("retrieval test -> train", "retrieval.test_to_train"),
    ("retrieval clean -> train", "retrieval.clean_to_train"),
)
#: The transfer columns, per state group: read-out fit on training-video renders, scored on test-video renders.
STATE_MATCHED_TRANSFER_COLUMNS = (
    ("qpos", "transfer.qpos.train_to_test"),
    ("qvel", "transfer.qvel.train_to_test"),
    ("task", "transfer.task.train_to_test"),
)
#: Which direction of a primary measure is better, as the files spell it.
_DIRECTIONS = ("lower", "higher")


@dataclass
class StateMatchedRun:
    """One run's state-matched measures of its trained encoder: from its ``probe.json`` (``state_matched``
    section) or, for a run whose probe predates them, from its grid's ``reread.json``."""

    env: str
    algo: str
    seed: int | None
    path: Path  # the run's results folder
    source: str  # "probe" or "re-read"
    measures: dict[str, float]  # flat measure path (e.g. "shift.train_test") -> value
    primary: dict[str, str]  # primary measure path -> which direction is better ("lower" or "higher")
    states: int | None  # the number of states the measures were computed on
    fingerprint: str | None  # the fixed set's fingerprint (probe only: the same states have the same one)
    probe: dict[str, Any] = field(default_factory=dict)  # the run's probe.json ({} if none): the model's budget


def _flatten_measures(measures: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """``{"transfer.qpos.train_to_test": x, "shift.train_test": y, ...}`` of an encoder's nested measures; the
    per-dimension scores and missing (``None``) values are left out."""
    flat: dict[str, float] = {}
    for key, value in measures.items():
        if key == "per_dim":
            continue
        if isinstance(value, dict):
            flat.update(_flatten_measures(value, f"{prefix}{key}."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            flat[f"{prefix}{key}"] = float(value)
    return flat


def _primary_of(items: Sequence[dict[str, Any]], source: Path) -> dict[str, str]:
    """The ``primary`` list of a probe's section or a re-read as ``{measure: better}``, in its order."""
    primary = {}
    for item in items:
        if item.get("better") not in _DIRECTIONS:
            raise ValueError(
                f"{source}: primary measure {item.get('measure')!r} says better is {item.get('better')!r}, not one "
                f"of {_DIRECTIONS}: the file is not one sb3_dsr.analysis wrote; run its probe or re-read again."
            )
        primary[str(item["measure"])] = str(item["better"])
    return primary


def state_matched_runs(roots: Iterable[str | Path]) -> tuple[list[StateMatchedRun], list[str], list[Path]]:
    """The state-matched measures of every run below ``roots``.

    A run's own ``probe.json`` section is used where it has one; else its grid's ``reread.json`` entry (a run
    listed there by its latents file), without the transfer scores (:func:`state_matched_tables` says why).

    :return: ``(runs, predating, rereads)``: the runs sorted by env, algo and seed; a label for each run whose
        ``probe.json`` has no ``state_matched`` section and that no re-read covers; the re-read files used
    """
    covered: dict[Path, tuple[Path, dict[str, Any], dict[str, Any], Path]] = {}
    reread_files = []
    for root in roots:
        for path in sorted(Path(root).rglob(REREAD_FILE)):
            reread = json.loads(path.read_text())
            reread_files.append(path)
            for entry in reread.get("runs", []):
                folder = (path.parent / entry["file"]).parent
                covered[folder.resolve()] = (path, reread, entry, folder)
    runs, predating, probed = [], [], set()
    for item in _probe_files(roots):
        section, folder = item["result"].get("state_matched"), item["path"]
        if section is None:
            if folder.resolve() not in covered:
                predating.append(f"{item['algo']} {item['env']} seed {item['seed']} ({folder})")
            continue
        probed.add(folder.resolve())
        described = section.get("set", {})
        runs.append(
            StateMatchedRun(
                env=item["env"],
                algo=item["algo"],
                seed=item["seed"],
                path=folder,
                source="probe",
                measures=_flatten_measures(section["trained"]),
                primary=_primary_of(section.get("primary", []), folder / "probe.json"),
                states=described.get("states"),
                fingerprint=described.get("fingerprint"),
                probe=item["result"],
            )
        )
    used: set[Path] = set()
    for resolved, (path, reread, entry, folder) in covered.items():
        if resolved in probed:
            continue  # its own probe measured the task's fixed set
        used.add(path)
        probe_file = folder / "probe.json"
        measures = _flatten_measures(entry["measures"])
        runs.append(
            StateMatchedRun(
                env=entry["env"],
                algo=entry["algo"],
                seed=entry.get("seed"),
                path=folder,
                source="re-read",
                measures={k: v for k, v in measures.items() if not k.startswith("transfer.")},
                primary=_primary_of(reread.get("primary", []), path),
                states=reread.get("states", {}).get(entry["env"], {}).get("states"),
                fingerprint=None,
                probe=json.loads(probe_file.read_text()) if probe_file.is_file() else {},
            )
        )
    runs.sort(key=lambda r: (r.env, r.algo, -1 if r.seed is None else r.seed, str(r.path)))
    return runs, predating, [path for path in reread_files if path in used]


def _measure_values(group: Sequence[StateMatchedRun], measure: str) -> list[float]:
    return [run.measures[measure] for run in group if measure in run.measures]


def _measure_cell(group: Sequence[StateMatchedRun], measure: str) -> str:
    """Mean ± s.e. over the group's seeds that have ``measure``, with their count where some lack it."""
    values = _measure_values(group, measure)
    cell = _fmt(*mean_and_se(values), digits=3)
    return cell if len(values) in (0, len(group)) else f"{cell} ({_count(len(values), 'seed')})"


def _merged_primary(group: Sequence[StateMatchedRun]) -> dict[str, str]:
    """The primary measures of the runs (in their files' order), refused where two files disagree on a direction."""
    merged: dict[str, str] = {}
    for run in group:
        for measure, better in run.primary.items():
            if merged.setdefault(measure, better) != better:
                raise ValueError(
                    f"{run.path}: {measure} is better {better}, another run's file says {merged[measure]}: the "
                    "runs were measured by different versions of sb3_dsr.analysis; measure them again."
                )
    return merged


def _variant_base(algo: str) -> str | None:
    """The algorithm a named variant's label is of (``drq_dsr`` for ``drq_dsr-joint``), or None: a variant is
    compared with its own algorithm as well as with the baseline."""
    base, separator, _ = algo.partition(VARIANT_SEPARATOR)
    return base if separator else None


def state_matched_tables(
    roots: Iterable[str | Path],
    baseline: str = BASELINE_ALGO,
    method: str = stats.DEFAULT_DIFFERENCE_METHOD,
    seed: int = 0,
) -> str | None:
    """Markdown: the trained encoders' state-matched measures (:func:`state_matched_runs`).

    First, per task and algorithm, the mean ± s.e. over seeds of the shift and retrieval scores
    (:data:`STATE_MATCHED_COLUMNS`, with retrieval's chance level) and of the transfer scores
    (:data:`STATE_MATCHED_TRANSFER_COLUMNS`), with the probed models' budget. Then, per task, each algorithm
    minus ``baseline``, and a named variant minus its own algorithm (``drq_dsr-joint``
    minus ``drq_dsr``), on each primary measure (the files' ``primary`` lists, with the direction that is better):
    the difference of means with its 95% interval by ``method`` (:func:`stats.difference_interval`; the seeds of
    two algorithms are different runs, so nothing is paired), Welch's p-value, its Holm adjustment over the
    primary measures of that task and algorithm (:func:`stats.holm`), the smallest difference detectable at 80%
    power (:func:`stats.minimum_detectable_difference` at the pooled spread) and the verdict (detected where the
    Holm-adjusted p is below 0.05, in the direction the file calls better). Then notes: measures that could not
    be compared, what a re-read leaves out, runs whose probe predates the measures. ``None`` if no run below
    ``roots`` has a probe or a re-read.
    """
    runs, predating, rereads = state_matched_runs(roots)
    if not runs and not predating:
        return None
    groups: dict[tuple[str, str], list[StateMatchedRun]] = defaultdict(list)
    for run in runs:
        groups[(run.env, run.algo)].append(run)
    groups = dict(sorted(groups.items()))
    primary_all = _merged_primary(runs)
    header = [name for name, _ in STATE_MATCHED_COLUMNS]
    parts = [
        "Primary family: " + ", ".join(f"`{m}` ({better} is better)" for m, better in primary_all.items()) + "."
        if primary_all
        else "No run has state-matched measures.",
    ]
    notes: list[str] = []
    if groups:
        lines = [
            "| task | algorithm | seeds | model at | states (source) | " + " | ".join(header) + " | chance |",
            "|---|---|---|---|---|" + "---|" * (len(header) + 1),
        ]
        for (env, algo), group in groups.items():
            sources = ", ".join(sorted({f"{run.states} ({run.source})" for run in group}))
            chance = sorted({round(1 / v) for v in _measure_values(group, "retrieval.chance") if v > 0})
            cells = [_measure_cell(group, measure) for _, measure in STATE_MATCHED_COLUMNS]
            lines.append(
                f"| {env} | {algo} | {len(group)} | {_probed_budget(env, [{'result': r.probe} for r in group])} | "
                f"{sources} | " + " | ".join(cells) + f" | {', '.join(f'1/{n}' for n in chance) or 'n/a'} |"
            )
        parts += ["", "\n".join(lines)]
        with_transfer = {
            key: group
            for key, group in groups.items()
            if any(_measure_values(group, m) for _, m in STATE_MATCHED_TRANSFER_COLUMNS)
        }
        if with_transfer:
            lines = [
                "| task | algorithm | seeds | "
                + " | ".join(f"transfer {name}, train -> test" for name, _ in STATE_MATCHED_TRANSFER_COLUMNS)
                + " |",
                "|---|---|---|" + "---|" * len(STATE_MATCHED_TRANSFER_COLUMNS),
            ]
            for (env, algo), group in with_transfer.items():
                cells = [_measure_cell(group, measure) for _, measure in STATE_MATCHED_TRANSFER_COLUMNS]
                lines.append(f"| {env} | {algo} | {len(group)} | " + " | ".join(cells) + " |")
            parts += ["", "\n".join(lines)]
        for env in sorted({env for env, _ in groups}):
            prints = sorted({r.fingerprint for r in runs if r.env == env and r.fingerprint is not None})
            if len(prints) > 1:
                notes.append(
                    f"{env}: the runs' state sets differ (fingerprints {', '.join(prints)}), so their measures are "
                    "not on the same states."
                )
        rows = []
        comparisons = [
            (env, algo, reference_algo)
            for env, algo in groups
            for reference_algo in dict.fromkeys((baseline, _variant_base(algo)))
            if reference_algo is not None and algo != reference_algo and (env, reference_algo) in groups
        ]
        for env, algo, reference_algo in comparisons:
            group, reference = groups[(env, algo)], groups[(env, reference_algo)]
            family, skipped = [], []
            for measure, better in _merged_primary(group + reference).items():
                x, y = _measure_values(group, measure), _measure_values(reference, measure)
                if len(x) < 2 or len(y) < 2:
                    skipped.append(measure)
                    continue
                difference = stats.difference_interval(x, y, method=method, seed=seed)
                detectable = stats.minimum_detectable_difference(stats.pooled_sd(x, y), len(x), len(y))
                family.append((measure, better, difference, detectable))
            adjusted = stats.holm([item[2].p_value for item in family]) if family else []
            spent = _probed_budget(env, [{"result": r.probe} for r in group + reference])
            for (measure, better, difference, detectable), holm_p in zip(family, adjusted, strict=True):
                if holm_p < stats.ALPHA:
                    winner = algo if (difference.estimate < 0) == (better == "lower") else reference_algo
                    verdict = f"{winner} better"
                else:
                    verdict = "no detected difference"
                rows.append(
                    f"| {env} | {algo} | {reference_algo} | {difference.n_x} vs {difference.n_y} | {spent} | "
                    f"{measure} | {better} | "
                    f"{difference.estimate:+.3f} [{difference.low:+.3f}, {difference.high:+.3f}] | "
                    f"{difference.p_value:.3f} | {holm_p:.3f} | {detectable:.3f} | {verdict} |"
                )
            if skipped:
                why = " (a re-read has no transfer scores, below)" if any(r.source == "re-read" for r in group) else ""
                notes.append(
                    f"{env}, {algo} against {reference_algo}: Holm over the "
                    f"{_count(len(family), 'primary measure')} "
                    f"compared; not compared, fewer than 2 seeds with a value on a side{why}: {', '.join(skipped)}."
                )
        if rows:
            parts += [
                "",
                "\n".join(
                    [
                        "| task | algorithm | against | seeds | model at | measure | better | difference of "
                        "means [95% CI] | Welch p | Holm p | detectable difference (80% power) | verdict |",
                        "|---|---|---|---|---|---|---|---|---:|---:|---:|---|",
                        *rows,
                    ]
                ),
            ]
    for path in rereads:
        reread = json.loads(path.read_text())
        sets = "; ".join(
            f"{env}: {entry.get('states')} states of {len(entry.get('episodes', []))} episodes"
            for env, entry in sorted(reread.get("states", {}).items())
        )
        notes.append(
            f"{path}: a re-read of the runs' saved t-SNE latents on the random-action states they share ({sets}). "
            "Its transfer scores are left out: the probe holds out whole episodes, so with this few it is fit on "
            "one episode and scored on another, and the file lists transfer that generalises across episodes as "
            "not recomputable. Not in the file, as it says: "
            + "; ".join(f"{what}: {why}" for what, why in reread.get("not_recomputable", {}).items())
            + "."
        )
    notes += [f"no state-matched measures: probe predates them: {label}" for label in predating]
    if notes:
        parts += ["", *[f"- {note}" for note in notes]]
    return "\n".join(parts)


def tsne_table(roots: Iterable[str | Path], out_dir: Path) -> tuple[str, list[Path]] | None:
    """Markdown: the t-SNE figures below ``roots`` (copied into ``out_dir``) with each panel's pair distance
    ratio; ``None`` if there are none."""
    rows, pictures = [], []
    for root in roots:
        for path in sorted(Path(root).rglob("tsne/*.json")):
            stats = json.loads(path.read_text())
            png = path.with_suffix(".png")
            if png.is_file():
                target = out_dir / f"tsne_{png.stem}.png"
                copy_atomic(png, target)
                pictures.append(target)
            for label, panel in stats["panels"].items():
                rows.append(
                    f"| {stats['env']} | {stats.get('run_seed', '')} | {label} | {panel['pair_distance_ratio']:.3f} "
                    f"| {panel['tsne_pair_distance_ratio']:.3f} | {stats['states']} |"
                )
    if not rows:
        return None
    lines = [
        "| task | seed | algorithm | pair distance ratio (latent) | pair distance ratio (t-SNE plane) | states |",
        "|---|---|---|---|---|---|",
        *rows,
    ]
    return "\n".join(lines), pictures


# ---------------------------------------------------------------------------------------------------- plots
def curve(group: Sequence[Run]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frames, mean, s.e. and count over the group's runs of the mean evaluation return at each frame count."""
    by_frame: dict[int, list[float]] = defaultdict(list)
    for run in group:
        for frame, value in zip(run.frames, run.mean_returns, strict=True):
            by_frame[int(frame)].append(float(value))
    frames = np.array(sorted(by_frame))
    stats = [mean_and_se(by_frame[f]) for f in frames]
    mean = np.array([m for m, _ in stats])
    se = np.array([0.0 if math.isnan(s) else s for _, s in stats])
    count = np.array([len(by_frame[f]) for f in frames])
    return frames, mean, se, count


def _frames_label(value: float, _position: int) -> str:
    """Tick labels of a frame axis: 50K, 1.5M (full numbers overlap at the paper's 500K)."""
    if abs(value) >= 1e6:
        return f"{value / 1e6:g}M"
    return f"{value / 1e3:g}K" if abs(value) >= 1e3 else f"{value:g}"


def plot_curves(runs: Sequence[Run], out_dir: Path) -> list[Path]:
    """``learning_curves.png`` (all tasks) and ``curve_<env>.png`` per task; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    groups = _groups(runs)
    envs = sorted({env for env, _ in groups})
    algos = sorted({algo for _, algo in groups})
    colours = {algo: plt.get_cmap("tab10")(i) for i, algo in enumerate(algos)}
    written: list[Path] = []

    def draw(axis: Any, env: str) -> None:
        for algo in algos:
            group = groups.get((env, algo))
            if not group:
                continue
            frames, mean, se, _ = curve(group)
            for run in group:  # each seed, faint: with 3 seeds the spread is part of the answer
                axis.plot(run.frames, run.mean_returns, color=colours[algo], alpha=0.25, linewidth=0.8)
            label = f"{algo} ({len(group)} seed{'s' if len(group) > 1 else ''})"
            axis.plot(frames, mean, color=colours[algo], label=label, marker="o", markersize=3)
            axis.fill_between(frames, mean - se, mean + se, color=colours[algo], alpha=0.2)
        axis.set_title(env.replace("DistractingDMC-", "").replace("-v0", ""))
        axis.xaxis.set_major_formatter(FuncFormatter(_frames_label))
        repeats = sorted({run.action_repeat for algo in algos for run in groups.get((env, algo), [])})
        if len(repeats) == 1:  # both units: agent steps on a second axis on top
            repeat = repeats[0]
            steps = axis.secondary_xaxis("top", functions=(lambda f: f / repeat, lambda s: s * repeat))
            steps.xaxis.set_major_formatter(FuncFormatter(_frames_label))
            steps.set_xlabel(f"agent steps (action repeat {repeat})", fontsize=8)
            steps.tick_params(labelsize=8)
            axis.set_xlabel("environment frames")
        else:
            axis.set_xlabel(f"environment frames (agent steps x action repeat, {'/'.join(map(str, repeats))})")
        axis.set_ylabel("evaluation return")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)

    for env in envs:
        figure, axis = plt.subplots(figsize=(5, 3.5), dpi=110)
        draw(axis, env)
        figure.tight_layout()
        path = out_dir / f"curve_{env}.png"
        with atomic_path(path, ".png") as tmp:
            figure.savefig(tmp, format="png")
        plt.close(figure)
        written.append(path)
    columns = min(3, len(envs))
    rows = math.ceil(len(envs) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(5 * columns, 3.5 * rows), dpi=110, squeeze=False)
    for axis, env in zip(axes.flat, envs, strict=False):
        draw(axis, env)
    for axis in list(axes.flat)[len(envs) :]:
        axis.set_visible(False)
    figure.suptitle("Evaluation on unseen distractions\nmean ± s.e. over seeds; faint lines: each seed", fontsize=10)
    figure.tight_layout()
    path = out_dir / "learning_curves.png"
    with atomic_path(path, ".png") as tmp:
        figure.savefig(tmp, format="png")
    plt.close(figure)
    return [path, *written]


# --------------------------------------------------------------------------------------------------- report
def write_report(
    roots: Sequence[str | Path],
    out_dir: str | Path,
    reps: int = 50_000,
    seed: int = 0,
    interval: str = stats.DEFAULT_DIFFERENCE_METHOD,
) -> Path:
    """Write ``report.md`` and the PNGs for the runs below ``roots``; returns the report's path.

    :param reps: stratified-bootstrap resamples of the aggregate's intervals
    :param seed: seed of every bootstrap
    :param interval: the per-task difference interval, one of :data:`stats.DIFFERENCE_METHODS`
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
        "## Per task",
        "",
        task_table(runs),
        "",
    ]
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
    args = parser.parse_args(argv)
    path = write_report(args.logdirs, args.out, reps=args.reps, seed=args.seed, interval=args.interval)
    print(path.read_text())
    print(f"\nwritten: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
