"""The gen grid's pre-registered endpoints, computed as results/gen/PROTOCOL.md fixes them.

Per task, DrQDSR (``drq_dsr``) minus DrQ (``drq``) over seeds (different runs, so nothing is paired across
algorithms), each a difference of means with its 95% Welch interval (:func:`stats.welch_interval`):

- **primary**: the test-video return averaged over each run's last three evaluations; called a difference only
  where its interval excludes 0;
- **secondary**, Welch's p adjusted by Holm over these four per task: the test/train return ratio (the same
  last-three averages, paired by evaluation and episode within the run), the state-matched cross-split shift
  (train vs test renders), the nearest-neighbour retrieval test -> train, and the best test-video evaluation (the
  paper's Table 1 number, optimistic).

With each, the smallest difference detectable at 80% power (pooled t-test, two-sided 5%, at the observed pooled
spread), also in pooled standard deviations. The protocol's walker-walk is the primary task; finger-spin joins
only where its pilot (DrQ seed 0) reached :data:`~sb3_dsr.experiments.grids.FINGER_SPIN_PILOT_THRESHOLD` on the
training videos, and the section says where the pilot stands.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sb3_dsr.experiments import stats
from sb3_dsr.experiments.grids import FINGER_SPIN_PILOT_THRESHOLD, GEN_ACTION_REPEAT, finger_spin_pilot
from sb3_dsr.experiments.report.conditions import LAST_EVALUATIONS, TEST_CONDITION, _last, _paired, run_conditions
from sb3_dsr.experiments.report.representations import StateMatchedRun
from sb3_dsr.experiments.report.runs import Run, _count_label, _fmt, mean_and_se

TREATMENT, BASELINE = "drq_dsr", "drq"
PRIMARY_TASK = "DistractingDMC-walker-walk-v0"


@dataclass(frozen=True)
class Measure:
    """One endpoint: its name, which direction is better, how a run's value is read (None: the run has none) and
    the decimals it is printed with."""

    name: str
    better: str  # "higher" or "lower"
    value: Callable[[Run, StateMatchedRun | None], float | None]
    digits: int = 3


def last_three_test_return(run: Run, _: StateMatchedRun | None) -> float:
    """The primary endpoint of one run: its test-video return (``evaluations.npz``), mean of the last three."""
    return _last(run.mean_returns)


def generalisation_ratio(run: Run, _: StateMatchedRun | None) -> float | None:
    """last3(test) / last3(train) over the evaluations and episodes both conditions have (same reset seeds)."""
    conditions = run_conditions(run)
    if "train" not in conditions or TEST_CONDITION not in conditions:
        return None
    pair = _paired(conditions[TEST_CONDITION], conditions["train"])
    if pair is None or _last(pair[1]) <= 0:
        return None
    return _last(pair[0]) / _last(pair[1])


def _state_matched(measure: str) -> Callable[[Run, StateMatchedRun | None], float | None]:
    def value(_: Run, matched: StateMatchedRun | None) -> float | None:
        return None if matched is None else matched.measures.get(measure)

    return value


PRIMARY = Measure("test-video return, mean of the last 3 evaluations", "higher", last_three_test_return, digits=1)
SECONDARY = (
    Measure("test / train return ratio, last 3", "higher", generalisation_ratio),
    Measure("state-matched shift train-test", "lower", _state_matched("shift.train_test")),
    Measure("state-matched retrieval test -> train", "higher", _state_matched("retrieval.test_to_train")),
    Measure("best test-video evaluation", "higher", lambda run, _: run.best, digits=1),
)


@dataclass(frozen=True)
class Comparison:
    """``measure`` of DrQDSR against DrQ on one task."""

    measure: Measure
    treatment: list[float]
    baseline: list[float]
    difference: stats.Difference
    pooled_sd: float
    detectable: float


Arm = Sequence[tuple[Run, StateMatchedRun | None]]  # an algorithm's runs on a task, each with its measures


def compare(measure: Measure, treatment: Arm, baseline: Arm) -> Comparison | None:
    """``measure`` over the runs of both arms; None where an arm has fewer than 2 runs with a value."""
    x = [v for v in (measure.value(*pair) for pair in treatment) if v is not None and math.isfinite(v)]
    y = [v for v in (measure.value(*pair) for pair in baseline) if v is not None and math.isfinite(v)]
    if len(x) < 2 or len(y) < 2:
        return None
    sd = stats.pooled_sd(x, y)
    detectable = stats.minimum_detectable_difference(sd, len(x), len(y))
    return Comparison(measure, x, y, stats.welch_interval(x, y), sd, detectable)


def _row(comparison: Comparison, holm_p: float | None) -> str:
    d, digits = comparison.difference, comparison.measure.digits
    units = comparison.detectable / comparison.pooled_sd if comparison.pooled_sd > 0 else math.nan
    if holm_p is None:  # the primary endpoint: a difference only where the interval excludes 0
        verdict = f"{'DrQDSR' if d.estimate > 0 else 'DrQ'} higher" if d.excludes(0.0) else "no difference called"
        adjusted = "(primary)"
    else:
        better_is_higher = comparison.measure.better == "higher"
        winner = "DrQDSR" if (d.estimate > 0) == better_is_higher else "DrQ"
        verdict = f"{winner} better" if holm_p < stats.ALPHA else "not detected"
        adjusted = f"{holm_p:.3f}"
    return (
        f"| {comparison.measure.name} | {comparison.measure.better} | {d.n_x} vs {d.n_y} | "
        f"{_fmt(*mean_and_se(comparison.treatment), digits=digits)} | "
        f"{_fmt(*mean_and_se(comparison.baseline), digits=digits)} | "
        f"{d.estimate:+.{digits}f} [{d.low:+.{digits}f}, {d.high:+.{digits}f}] | {d.p_value:.3f} | {adjusted} | "
        f"{comparison.detectable:.{digits}f} ({units:.2f} sd) | {verdict} |"
    )


def _evaluation_points(runs: Sequence[Run]) -> str:
    """The agent steps of the last three evaluations, refused where the runs' differ (not the same endpoint)."""
    points = {tuple(int(t) for t in run.timesteps[-LAST_EVALUATIONS:]) for run in runs}
    if len(points) != 1:
        labels = ", ".join(f"{run.algo} seed {run.seed}: {run.timesteps.tolist()}" for run in runs)
        raise ValueError(
            f"The gen grid's runs of {runs[0].env} end on different evaluations ({labels}): the last-three endpoint "
            "needs every run finished at the grid's budget; finish the runs (the runner resumes them) first."
        )
    (steps,) = points
    repeat = runs[0].action_repeat
    frames = ", ".join(_count_label(s * repeat) for s in steps)
    return f"{frames} frames ({', '.join(map(_count_label, steps))} agent steps)"


def _pilot_line(results: str | None) -> str:
    _, pilot_return = finger_spin_pilot(results)
    if pilot_return is None:
        return (
            "finger-spin: its pilot (DrQ seed 0) has not run, so finger-spin is not part of this report "
            "(the protocol's rule: it joins only where the pilot reaches "
            f"{FINGER_SPIN_PILOT_THRESHOLD:g} on the training videos)."
        )
    admitted = pilot_return >= FINGER_SPIN_PILOT_THRESHOLD
    return (
        f"finger-spin pilot (DrQ seed 0): final training-video return {pilot_return:.1f} against the threshold "
        f"{FINGER_SPIN_PILOT_THRESHOLD:g}: {'admitted (seeds 0-2 of both join)' if admitted else 'not admitted'}."
    )


def gen_endpoints_section(runs: Sequence[Run], matched: Sequence[StateMatchedRun], results: str | None) -> str:
    """Markdown: the protocol's endpoints per task that has runs of both algorithms, then the pilot's standing."""
    by_folder = {m.path.resolve(): m for m in matched}
    tasks = sorted({run.env for run in runs}, key=lambda env: (env != PRIMARY_TASK, env))
    parts: list[str] = []
    for env in tasks:
        arms = {
            algo: [(run, by_folder.get(run.path.resolve())) for run in runs if run.env == env and run.algo == algo]
            for algo in (TREATMENT, BASELINE)
        }
        if not all(arms.values()):
            continue
        task_runs = [run for pairs in arms.values() for run, _ in pairs]
        primary = compare(PRIMARY, arms[TREATMENT], arms[BASELINE])
        secondary = [c for c in (compare(m, arms[TREATMENT], arms[BASELINE]) for m in SECONDARY) if c is not None]
        missing = [m.name for m in SECONDARY if m.name not in {c.measure.name for c in secondary}]
        adjusted = stats.holm([c.difference.p_value for c in secondary]) if secondary else []
        role = "primary task" if env == PRIMARY_TASK else "secondary task"
        lines = [
            f"**{env}** ({role}); last three evaluations at {_evaluation_points(task_runs)}.",
            "",
            "| endpoint | better | seeds (DrQDSR vs DrQ) | DrQDSR | DrQ | DrQDSR − DrQ [95% Welch CI] | Welch p "
            "| Holm p | detectable difference (80% power) | verdict |",
            "|---|---|---|---|---|---|---:|---:|---|---|",
        ]
        if primary is not None:
            lines.append(_row(primary, None))
        for comparison, holm_p in zip(secondary, adjusted, strict=True):
            lines.append(_row(comparison, float(holm_p)))
        parts += ["\n".join(lines), ""]
        if missing:
            note = f"- not compared (fewer than 2 runs with a value on a side): {', '.join(missing)}"
            parts += [f"{note}; Holm is over the {len(secondary)} compared", ""]
    parts.append(_pilot_line(results))
    return "\n".join(parts)


def gen_endpoints_intro() -> str:
    """What the section is and what the rest of the report is for this grid."""
    return (
        "As `results/gen/PROTOCOL.md` fixed them before the first run, on every finished run (no selection). "
        "Each row: DrQDSR minus DrQ, the difference of the means over seeds with its 95% Welch interval; the "
        "seeds of the two algorithms are different runs, so nothing is paired across them. The primary endpoint "
        "is called a difference only where its interval excludes 0. The secondary ones are one family per task: "
        "Welch's p adjusted by Holm over the four, detected where below 0.05. DrQDSR and DrQ columns: mean ± s.e. "
        "over seeds. The detectable difference is the smallest true difference that the pooled two-sample "
        "t-test (two-sided 5%) detects with 80% power at the observed pooled standard deviation, also in pooled "
        "standard deviations (2.02 at 5 seeds per arm); where it exceeds the effect sought, not detected means "
        "not testable at this budget, not no effect. The returns of 50K frames (action repeat "
        f"{GEN_ACTION_REPEAT}) are not the paper's 500K. Every other table of this report is descriptive for this "
        "grid: its Holm families are not the protocol's."
    )
