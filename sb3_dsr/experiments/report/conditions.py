"""The return under each evaluation condition, the generalisation ratio and the distraction cost."""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_dsr.experiments.report.runs import Run, _fmt, _groups, mean_and_se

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
