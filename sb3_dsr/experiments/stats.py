"""Statistics for comparing algorithms over a few seeds: intervals on differences, IQM, probability of
improvement, Holm's correction and the smallest difference a design can detect.

    python -m sb3_dsr.experiments.stats [--designs 20000] [--seed 0]   # the simulation behind the defaults

Small pure functions on arrays of per-seed scores (one number per run, e.g. its final evaluation return):

* **Per task**, algorithm X against a baseline Y: the difference of means ``mean(X) - mean(Y)`` with a 95%
  confidence interval (:func:`difference_interval`). The default is Welch's t interval
  (:func:`welch_interval`): ``d ± t(0.975, df) * se`` with ``se = sqrt(s_x²/n_x + s_y²/n_y)`` and the
  Welch–Satterthwaite degrees of freedom ``df = se⁴ / ((s_x²/n_x)²/(n_x-1) + (s_y²/n_y)²/(n_y-1))``. It is the
  usual choice for 3-5 seeds per arm: it does not assume equal spreads and its coverage stays near nominal
  at these sizes. The percentile bootstrap over seeds (:func:`bootstrap_difference_interval`) is offered as
  an option but is not the default: with 3 seeds per arm a resampled mean takes at most 10 distinct values
  (the multisets of 3 out of 3), the difference at most 100, and the percentile interval is too narrow (it
  uses the plug-in spread and normal-like quantiles where a t with a few degrees of freedom is needed);
  ``python -m sb3_dsr.experiments.stats`` measures both coverages.
* **Across tasks**, rliable's definitions (Agarwal et al., 2021): the interquartile mean over all runs and
  tasks (:func:`iqm`, rliable's ``aggregate_iqm``: the 25% trimmed mean) and the probability of improvement
  (:func:`probability_of_improvement`, rliable's ``probability_of_improvement``: per task
  ``P(X > Y)`` estimated by the Mann-Whitney statistic ``U / (n_x n_y)``, ties counted 1/2, averaged over
  tasks), each with a 95% percentile interval under rliable's stratified bootstrap
  (:func:`stratified_bootstrap_interval`: every resample draws, independently for each cell of each
  ``(runs, tasks)`` matrix, one of the runs of the same task; rliable's ``StratifiedBootstrap`` with
  ``task_bootstrap=False`` and ``StratifiedIndependentBootstrap``).
* :func:`holm`: Holm's step-down adjustment of a family of p-values (family-wise error control).
* :func:`minimum_detectable_difference`: the smallest true difference that a two-sided two-sample t-test at
  level ``alpha`` (0.05) detects with probability ``power`` (0.8), for ``n_x`` and ``n_y`` seeds per arm and
  a given (observed, pooled) standard deviation ``s``. Exact by default: the test's power under the
  noncentral t, ``P(|T| > t(1-alpha/2, df))`` with ``T ~ t'(df = n_x + n_y - 2, ncp = delta / (s sqrt(1/n_x
  + 1/n_y)))``, solved for ``delta``; ``method="normal"`` gives the textbook approximation ``(t(1-alpha/2,
  df) + t(power, df)) * s * sqrt(1/n_x + 1/n_y)``. It is the pooled t-test's MDE; Welch's interval has a
  little less power at equal spreads (the simulation prints how much).

Why not rliable itself: rliable 1.2's ``rliable.library`` (its bootstrap) imports ``arch``, whose 7.x fails to
import under pandas 3 and whose 8.x rejects rliable's ``random_state`` argument (constraints.txt pins pandas 2.3
and arch 7.2, for rl-zoo3's plots, but the package allows pandas 3), so here the definitions are implemented
with numpy and scipy and tested against hand-built cases and against ``rliable.metrics`` (which imports without
``arch``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize
from scipy import stats as scipy_stats

__all__ = [
    "ALPHA",
    "CONFIDENCE",
    "DEFAULT_DIFFERENCE_METHOD",
    "DIFFERENCE_METHODS",
    "POWER",
    "Difference",
    "Interval",
    "bootstrap_difference_interval",
    "difference_interval",
    "holm",
    "iqm",
    "iqm_interval",
    "mean_difference_mde",
    "minimum_detectable_difference",
    "pooled_sd",
    "probability_of_improvement",
    "probability_of_improvement_interval",
    "simulate_coverage",
    "simulate_rejection_rate",
    "stratified_bootstrap_interval",
    "t_test_power",
    "welch_interval",
]

#: Confidence level of every interval.
CONFIDENCE = 0.95
#: Level of the tests behind the smallest detectable difference and the Holm-adjusted verdicts.
ALPHA = 0.05
#: Power at which the smallest detectable difference is stated.
POWER = 0.8
#: Methods of :func:`difference_interval`.
DIFFERENCE_METHODS = ("welch", "bootstrap")
#: Welch's interval: near-nominal coverage at 3-5 seeds per arm, where the bootstrap's is not.
DEFAULT_DIFFERENCE_METHOD = "welch"


@dataclass(frozen=True)
class Interval:
    """A point estimate and its confidence interval."""

    estimate: float
    low: float
    high: float

    def excludes(self, value: float = 0.0) -> bool:
        """Whether ``value`` lies outside the closed interval."""
        return bool(value < self.low or value > self.high)


@dataclass(frozen=True)
class Difference(Interval):
    """``mean(x) - mean(y)`` with its interval, Welch's two-sided p-value and the design behind it."""

    method: str  # "welch" or "bootstrap": how the interval was computed
    df: float  # Welch–Satterthwaite degrees of freedom (NaN when both spreads are 0)
    p_value: float  # Welch's two-sided p-value of "no difference", whatever the interval's method
    n_x: int
    n_y: int


def _sample(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64).ravel()
    if array.size < 2:
        raise ValueError(f"{name} has {array.size} value(s); an interval over seeds needs at least 2 per arm.")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} holds NaN or infinite values: {array.tolist()}.")
    return array


def _welch(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Difference of means, its standard error and the Welch–Satterthwaite df."""
    vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size  # squared standard errors of each mean
    se = math.sqrt(vx + vy)
    denominator = vx**2 / (x.size - 1) + vy**2 / (y.size - 1)
    df = (vx + vy) ** 2 / denominator if denominator > 0 else math.nan
    return float(x.mean() - y.mean()), se, df


def welch_interval(
    x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray, confidence: float = CONFIDENCE
) -> Difference:
    """Welch's t interval for ``mean(x) - mean(y)``: ``d ± t((1+confidence)/2, df) * se`` (module docstring).

    Where both samples are constant (``se = 0``) the interval is the point and the p-value is 1 if the means
    are equal and 0 otherwise.
    """
    x, y = _sample(x, "x"), _sample(y, "y")
    difference, se, df = _welch(x, y)
    if se == 0:
        return Difference(difference, difference, difference, "welch", df, float(difference == 0), x.size, y.size)
    half = scipy_stats.t.ppf(0.5 + confidence / 2, df) * se
    p_value = 2 * scipy_stats.t.sf(abs(difference) / se, df)
    return Difference(difference, difference - half, difference + half, "welch", df, float(p_value), x.size, y.size)


def bootstrap_difference_interval(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    confidence: float = CONFIDENCE,
    reps: int = 10_000,
    seed: int = 0,
) -> Difference:
    """Percentile bootstrap interval for ``mean(x) - mean(y)``: both arms resampled with replacement, each on
    its own, ``reps`` times from ``numpy.random.default_rng(seed)``. Too narrow at 3 seeds per arm (module
    docstring); the p-value is still Welch's."""
    x, y = _sample(x, "x"), _sample(y, "y")
    rng = np.random.default_rng(seed)
    means_x = x[rng.integers(0, x.size, size=(reps, x.size))].mean(axis=1)
    means_y = y[rng.integers(0, y.size, size=(reps, y.size))].mean(axis=1)
    low, high = np.percentile(means_x - means_y, [50 * (1 - confidence), 50 * (1 + confidence)])
    welch = welch_interval(x, y, confidence)
    return Difference(welch.estimate, float(low), float(high), "bootstrap", welch.df, welch.p_value, x.size, y.size)


def difference_interval(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    method: str = DEFAULT_DIFFERENCE_METHOD,
    confidence: float = CONFIDENCE,
    reps: int = 10_000,
    seed: int = 0,
) -> Difference:
    """``mean(x) - mean(y)`` with its interval by ``method`` (one of :data:`DIFFERENCE_METHODS`)."""
    if method == "welch":
        return welch_interval(x, y, confidence)
    if method == "bootstrap":
        return bootstrap_difference_interval(x, y, confidence, reps=reps, seed=seed)
    raise ValueError(f"Unknown interval method {method!r}: use one of {DIFFERENCE_METHODS}.")


# ------------------------------------------------------------------------------------------- across tasks
def _matrix(scores: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(scores, dtype=np.float64)
    if array.ndim != 2 or 0 in array.shape:
        raise ValueError(f"{name} must be a non-empty (num_runs, num_tasks) matrix, got shape {array.shape}.")
    return array


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of all runs and tasks of a ``(num_runs, num_tasks)`` matrix: the mean of the values
    left after cutting ``floor(0.25 N)`` of the ``N`` values at each end (rliable's ``aggregate_iqm``)."""
    return float(scipy_stats.trim_mean(_matrix(scores, "scores"), 0.25, axis=None))


def _iqm_batch(scores: np.ndarray) -> np.ndarray:
    """IQM of each resample of a ``(batch, runs, tasks)`` array: ``(batch,)``."""
    return scipy_stats.trim_mean(scores.reshape(scores.shape[0], -1), 0.25, axis=1)


def _poi_batch(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Probability of improvement of each resample: x ``(batch, n_x, tasks)``, y ``(batch, n_y, tasks)``."""
    left, right = x[:, :, None, :], y[:, None, :, :]  # (batch, n_x, 1, tasks), (batch, 1, n_y, tasks)
    wins = (left > right) + 0.5 * (left == right)  # (batch, n_x, n_y, tasks): the Mann-Whitney kernel
    return wins.mean(axis=(1, 2)).mean(axis=1)  # per task U / (n_x n_y), then the mean over tasks


def probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """rliable's probability of improvement of X over Y: per task ``P(X > Y) = U / (n_x n_y)`` with the
    Mann-Whitney ``U`` (pairs of runs where X's is higher, ties counted 1/2), averaged over tasks.

    :param scores_x: ``(n_x, num_tasks)`` scores of X
    :param scores_y: ``(n_y, num_tasks)`` scores of Y, the same tasks in the same columns
    """
    x, y = _matrix(scores_x, "scores_x"), _matrix(scores_y, "scores_y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"scores_x has {x.shape[1]} tasks and scores_y {y.shape[1]}: give both the same tasks.")
    return float(_poi_batch(x[None], y[None])[0])


def stratified_bootstrap_interval(
    statistic: Callable[..., np.ndarray],
    score_sets: Sequence[np.ndarray],
    reps: int = 50_000,
    seed: int = 0,
    confidence: float = CONFIDENCE,
    chunk: int = 5_000,
) -> tuple[float, float]:
    """Percentile interval of ``statistic`` under rliable's stratified bootstrap.

    Each resample draws, for every cell of every ``(num_runs, num_tasks)`` matrix in ``score_sets`` and
    independently, one of that matrix's runs of the same task. Resamples are drawn ``chunk`` at a time from
    ``numpy.random.default_rng(seed)``, matrix after matrix: run indices of shape ``(chunk, num_runs,
    num_tasks)``. ``statistic`` takes one ``(chunk, num_runs, num_tasks)`` array per matrix and returns the
    ``(chunk,)`` statistics.
    """
    matrices = [_matrix(scores, f"score_sets[{i}]") for i, scores in enumerate(score_sets)]
    rng = np.random.default_rng(seed)
    estimates = []
    for start in range(0, reps, chunk):
        size = min(chunk, reps - start)
        resampled = []
        for scores in matrices:
            n_runs, n_tasks = scores.shape
            rows = rng.integers(0, n_runs, size=(size, n_runs, n_tasks))
            resampled.append(scores[rows, np.arange(n_tasks)[None, None, :]])
        estimates.append(statistic(*resampled))
    low, high = np.percentile(np.concatenate(estimates), [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(low), float(high)


def iqm_interval(scores: np.ndarray, reps: int = 50_000, seed: int = 0, confidence: float = CONFIDENCE) -> Interval:
    """IQM of ``scores`` ``(num_runs, num_tasks)`` with its stratified-bootstrap percentile interval."""
    low, high = stratified_bootstrap_interval(_iqm_batch, [scores], reps=reps, seed=seed, confidence=confidence)
    return Interval(iqm(scores), low, high)


def probability_of_improvement_interval(
    scores_x: np.ndarray, scores_y: np.ndarray, reps: int = 50_000, seed: int = 0, confidence: float = CONFIDENCE
) -> Interval:
    """:func:`probability_of_improvement` with its stratified-bootstrap percentile interval, X's and Y's runs
    resampled independently (rliable's ``StratifiedIndependentBootstrap``)."""
    point = probability_of_improvement(scores_x, scores_y)
    low, high = stratified_bootstrap_interval(
        _poi_batch, [scores_x, scores_y], reps=reps, seed=seed, confidence=confidence
    )
    return Interval(point, low, high)


# ------------------------------------------------------------------------------------------ multiplicity
def holm(p_values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values, in the input's order: for the ascending p-values ``p_(1) <= ... <=
    p_(m)``, ``adjusted_(i) = min(1, max_{j <= i} (m - j + 1) p_(j))``. Rejecting where the adjusted value is
    below ``alpha`` controls the family-wise error rate at ``alpha``."""
    p = np.asarray(p_values, dtype=np.float64).ravel()
    m = p.size
    order = np.argsort(p, kind="stable")
    stepped = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    adjusted = np.empty(m)
    adjusted[order] = stepped
    return adjusted


# ----------------------------------------------------------------------------------------------- power
def pooled_sd(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> float:
    """The pooled standard deviation ``sqrt(((n_x-1) s_x² + (n_y-1) s_y²) / (n_x + n_y - 2))``."""
    x, y = _sample(x, "x"), _sample(y, "y")
    pooled = ((x.size - 1) * x.var(ddof=1) + (y.size - 1) * y.var(ddof=1)) / (x.size + y.size - 2)
    return float(math.sqrt(pooled))


def _power(noncentrality: float, df: float, alpha: float) -> float:
    """``P(|T| > t(1-alpha/2, df))`` for ``T`` noncentral t with ``df`` and ``noncentrality >= 0``."""
    critical = scipy_stats.t.ppf(1 - alpha / 2, df)
    upper = scipy_stats.nct.sf(critical, df, noncentrality)
    # The far tail on the other side is below 1e-12 where scipy's nct.cdf returns NaN (e.g. df 4, ncp 8.75).
    lower = float(np.nan_to_num(scipy_stats.nct.cdf(-critical, df, noncentrality), nan=0.0))
    return float(upper + lower)


def t_test_power(difference: float, sd: float, n_x: int, n_y: int | None = None, alpha: float = ALPHA) -> float:
    """Power of the two-sided two-sample pooled t-test at level ``alpha`` against a true ``difference``, with
    spread ``sd`` in both arms: ``P(|T| > t(1-alpha/2, df))`` under the noncentral t (module docstring)."""
    n_y = n_x if n_y is None else n_y
    return _power(difference / (sd * math.sqrt(1 / n_x + 1 / n_y)), n_x + n_y - 2, alpha)


def _detectable(scale: float, df: float, power: float, alpha: float, method: str) -> float:
    """The smallest ``delta`` whose test statistic ``delta / scale`` (df degrees of freedom) reaches ``power``."""
    if not math.isfinite(scale):
        return math.nan
    if method == "normal":
        return float((scipy_stats.t.ppf(1 - alpha / 2, df) + scipy_stats.t.ppf(power, df)) * scale)
    if method != "noncentral_t":
        raise ValueError(f"Unknown method {method!r}: use 'noncentral_t' (exact) or 'normal'.")
    # The root lies below twice the normal approximation's; scipy's nct gives NaN far out in the tail.
    upper = 2 * (scipy_stats.t.ppf(1 - alpha / 2, df) + scipy_stats.t.ppf(power, df)) + 1
    noncentrality = optimize.brentq(lambda nc: _power(nc, df, alpha) - power, 0.0, upper, xtol=1e-10)
    return float(noncentrality * scale)


def minimum_detectable_difference(
    sd: float,
    n_x: int,
    n_y: int | None = None,
    power: float = POWER,
    alpha: float = ALPHA,
    method: str = "noncentral_t",
) -> float:
    """The smallest true difference of means that the two-sided two-sample t-test at level ``alpha`` detects
    with probability ``power``, with ``n_x`` and ``n_y`` (default ``n_x``) seeds per arm and standard deviation
    ``sd`` in each (e.g. :func:`pooled_sd` of the observed runs). ``method``: ``"noncentral_t"`` (exact) or
    ``"normal"`` (t quantiles, module docstring). NaN for a NaN ``sd``."""
    n_y = n_x if n_y is None else n_y
    if n_x < 2 or n_y < 2:
        raise ValueError(f"{n_x} and {n_y} seeds: a two-sample t-test needs at least 2 per arm.")
    return _detectable(sd * math.sqrt(1 / n_x + 1 / n_y), n_x + n_y - 2, power, alpha, method)


def mean_difference_mde(
    sds: Sequence[float],
    n_x: int,
    n_y: int | None = None,
    power: float = POWER,
    alpha: float = ALPHA,
    method: str = "noncentral_t",
) -> float:
    """The smallest true difference of the mean over ``T`` tasks of the per-task means that a stratified
    two-sample t-test detects: per-task spreads ``sds``, ``n_x``/``n_y`` seeds per arm and task; the
    estimate's standard error is ``sqrt(sum_t sd_t²) / T * sqrt(1/n_x + 1/n_y)`` on ``T (n_x + n_y - 2)``
    degrees of freedom. The nearest closed form to a difference of IQMs, which has none."""
    n_y = n_x if n_y is None else n_y
    spreads = np.asarray(sds, dtype=np.float64)
    if spreads.size == 0:
        raise ValueError("no task: give one standard deviation per task.")
    scale = math.sqrt(float(np.sum(spreads**2))) / spreads.size * math.sqrt(1 / n_x + 1 / n_y)
    return _detectable(scale, spreads.size * (n_x + n_y - 2), power, alpha, method)


# ------------------------------------------------------------------------------------------ simulation
def simulate_coverage(
    method: str,
    n_x: int,
    n_y: int,
    sd_x: float = 1.0,
    sd_y: float = 1.0,
    difference: float = 1.0,
    designs: int = 1_000,
    seed: int = 0,
    confidence: float = CONFIDENCE,
    reps: int = 2_000,
) -> float:
    """Share of ``designs`` simulated experiments (normal seeds, true ``difference``) whose interval by
    ``method`` covers the true difference. Vectorised over designs: Welch's formula, or ``reps`` bootstrap
    resamples per design."""
    rng = np.random.default_rng(seed)
    x = rng.normal(difference, sd_x, size=(designs, n_x))
    y = rng.normal(0.0, sd_y, size=(designs, n_y))
    estimate = x.mean(axis=1) - y.mean(axis=1)
    if method == "welch":
        vx, vy = x.var(axis=1, ddof=1) / n_x, y.var(axis=1, ddof=1) / n_y
        df = (vx + vy) ** 2 / (vx**2 / (n_x - 1) + vy**2 / (n_y - 1))
        half = scipy_stats.t.ppf(0.5 + confidence / 2, df) * np.sqrt(vx + vy)
        low, high = estimate - half, estimate + half
    elif method == "bootstrap":
        low, high = np.empty(designs), np.empty(designs)
        for start in range(0, designs, 200):  # 200 designs at a time: (200, reps, n) resample indices
            part = slice(start, start + 200)
            rows = np.arange(x[part].shape[0])[:, None, None]
            means_x = x[part][rows, rng.integers(0, n_x, size=(rows.shape[0], reps, n_x))].mean(axis=2)
            means_y = y[part][rows, rng.integers(0, n_y, size=(rows.shape[0], reps, n_y))].mean(axis=2)
            low[part], high[part] = np.percentile(
                means_x - means_y, [50 * (1 - confidence), 50 * (1 + confidence)], axis=1
            )
    else:
        raise ValueError(f"Unknown interval method {method!r}: use one of {DIFFERENCE_METHODS}.")
    return float(np.mean((low <= difference) & (difference <= high)))


def simulate_rejection_rate(
    difference: float, sd: float, n: int, test: str = "pooled", designs: int = 1_000, seed: int = 0,
    alpha: float = ALPHA,
) -> float:  # fmt: skip
    """Share of ``designs`` simulated experiments (``n`` normal seeds per arm, spread ``sd``, true
    ``difference``) in which the two-sided ``test`` (``"pooled"`` t-test or ``"welch"``) rejects at ``alpha``."""
    if test not in ("pooled", "welch"):
        raise ValueError(f"Unknown test {test!r}: use 'pooled' or 'welch'.")
    rng = np.random.default_rng(seed)
    x = rng.normal(difference, sd, size=(designs, n))
    y = rng.normal(0.0, sd, size=(designs, n))
    result = scipy_stats.ttest_ind(x, y, axis=1, equal_var=test == "pooled")
    return float(np.mean(result.pvalue < alpha))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sb3_dsr.experiments.stats``: coverage of both difference intervals and the smallest
    detectable difference per seed count, by simulation (normal seeds)."""
    parser = argparse.ArgumentParser(prog="python -m sb3_dsr.experiments.stats", description=main.__doc__)
    parser.add_argument("--designs", type=int, default=20_000, help="simulated experiments per cell")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(
        "| seeds per arm | spreads (x, y) | Welch coverage | bootstrap coverage | MDE / sd (exact) | "
        "MDE / sd (normal approx.) | pooled t power at MDE | Welch power at MDE |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for n in (3, 5, 10):
        mde = minimum_detectable_difference(1.0, n)
        for sd_y in (1.0, 2.0):
            bootstrap_designs = min(args.designs, 4_000)  # each design resampled 2,000 times
            cells = [
                f"{simulate_coverage('welch', n, n, 1.0, sd_y, designs=args.designs, seed=args.seed):.3f}",
                f"{simulate_coverage('bootstrap', n, n, 1.0, sd_y, designs=bootstrap_designs, seed=args.seed):.3f}",
            ]
            if sd_y == 1.0:
                cells += [
                    f"{mde:.2f}",
                    f"{minimum_detectable_difference(1.0, n, method='normal'):.2f}",
                    f"{simulate_rejection_rate(mde, 1.0, n, 'pooled', args.designs, args.seed):.3f}",
                    f"{simulate_rejection_rate(mde, 1.0, n, 'welch', args.designs, args.seed):.3f}",
                ]
            else:
                cells += [""] * 4
            print(f"| {n} | 1, {sd_y:g} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
