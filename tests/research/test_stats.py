"""The report's statistics against independent computations: Welch's interval against its formula and scipy's
t-test, the bootstrap against the exact resampling distribution, the interval's coverage and the detectable
difference's power by simulation, IQM and probability of improvement against hand-built cases and rliable's
own metrics, the stratified bootstrap against a plain loop, Holm against a hand computation."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from rliable import metrics as rliable_metrics
from scipy import stats as scipy_stats
from scipy.stats import trim_mean

from sb3_dsr.experiments import stats

X, Y = [412.0, 380.5, 455.0], [300.0, 390.0, 351.5, 333.0]


def test_welch_interval_matches_its_formula_and_scipys_welch_t_test():
    x, y = np.array(X), np.array(Y)
    vx, vy = x.var(ddof=1) / 3, y.var(ddof=1) / 4
    df = (vx + vy) ** 2 / (vx**2 / 2 + vy**2 / 3)  # Welch–Satterthwaite
    half = scipy_stats.t.ppf(0.975, df) * math.sqrt(vx + vy)
    difference = x.mean() - y.mean()
    result = stats.welch_interval(X, Y)
    assert (result.estimate, result.low, result.high, result.df) == pytest.approx(
        (difference, difference - half, difference + half, df)
    )
    reference = scipy_stats.ttest_ind(x, y, equal_var=False)
    assert result.p_value == pytest.approx(reference.pvalue)
    assert (result.low, result.high) == pytest.approx(tuple(reference.confidence_interval(0.95)))
    assert (result.n_x, result.n_y, result.method) == (3, 4, "welch")
    narrower = stats.welch_interval(X, Y, confidence=0.8)
    assert result.low < narrower.low < narrower.high < result.high
    assert stats.difference_interval(X, Y) == result  # Welch is the default


def test_welch_interval_edge_cases_and_bad_input():
    same = stats.welch_interval([2.0, 2.0], [1.0, 1.0, 1.0])
    assert (same.low, same.high, same.p_value) == (1.0, 1.0, 0.0) and math.isnan(same.df)
    assert stats.welch_interval([1.0, 1.0], [1.0, 1.0]).p_value == 1.0
    one_spread = stats.welch_interval([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    assert one_spread.df == pytest.approx(2.0)  # only x's variance: n_x - 1 degrees of freedom
    with pytest.raises(ValueError, match="at least 2 per arm"):
        stats.welch_interval([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="NaN"):
        stats.welch_interval([1.0, math.nan], [1.0, 2.0])
    with pytest.raises(ValueError, match="Unknown interval method"):
        stats.difference_interval(X, Y, method="jackknife")


def test_bootstrap_interval_follows_the_exact_resampling_distribution():
    x, y = np.array(X), np.array(Y)
    # Every resample of each arm (3^3 and 4^4 ordered draws, equally likely): the exact bootstrap distribution.
    means_x = np.array([x[list(i)].mean() for i in itertools.product(range(3), repeat=3)])
    means_y = np.array([y[list(i)].mean() for i in itertools.product(range(4), repeat=4)])
    exact = (means_x[:, None] - means_y[None, :]).ravel()
    result = stats.bootstrap_difference_interval(X, Y, reps=40_000, seed=3)
    assert np.quantile(exact, 0.015) <= result.low <= np.quantile(exact, 0.035)
    assert np.quantile(exact, 0.965) <= result.high <= np.quantile(exact, 0.985)
    assert result.method == "bootstrap" and result.estimate == pytest.approx(x.mean() - y.mean())
    assert result.p_value == stats.welch_interval(X, Y).p_value
    assert len(np.unique(means_x.round(9))) == 10  # 3 seeds: a resampled mean takes 10 values (multisets)
    assert stats.difference_interval(X, Y, method="bootstrap", reps=40_000, seed=3) == result


def test_welch_interval_covers_a_known_difference_at_its_nominal_rate():
    rng = np.random.default_rng(20261218)
    for n, sd_y in ((3, 2.0), (5, 1.0), (5, 2.0)):  # 3 vs 3 at equal spreads covers 96.7%: Welch is conservative
        covered = 0
        for _ in range(1_000):
            x, y = rng.normal(1.5, 1.0, size=n), rng.normal(0.0, sd_y, size=n)
            interval = stats.welch_interval(x, y)
            covered += interval.low <= 1.5 <= interval.high
        assert 0.93 <= covered / 1_000 <= 0.97, (n, sd_y, covered)
    # The vectorised simulation agrees, and the bootstrap over 3 seeds per arm falls well short of 95%.
    assert 0.93 <= stats.simulate_coverage("welch", 5, 5, designs=1_000, seed=1) <= 0.97
    assert stats.simulate_coverage("bootstrap", 3, 3, designs=1_000, seed=1) < 0.85


@pytest.mark.parametrize("n", [3, 5])
def test_at_the_detectable_difference_the_t_test_rejects_80_percent_of_simulated_designs(n):
    sd = 37.0
    mde = stats.minimum_detectable_difference(sd, n)
    assert stats.t_test_power(mde, sd, n) == pytest.approx(0.8, abs=1e-6)
    rng = np.random.default_rng(n)
    x, y = rng.normal(mde, sd, size=(4_000, n)), rng.normal(0.0, sd, size=(4_000, n))
    rejected = scipy_stats.ttest_ind(x, y, axis=1).pvalue < 0.05
    assert rejected.mean() == pytest.approx(0.8, abs=0.025)
    # The normal approximation with t quantiles is close; both shrink like 1/sqrt(n).
    approx = stats.minimum_detectable_difference(sd, n, method="normal")
    assert approx == pytest.approx(mde, rel=0.03)
    assert approx == pytest.approx((scipy_stats.t.ppf(0.975, 2 * n - 2) + scipy_stats.t.ppf(0.8, 2 * n - 2)) * sd
                                   * math.sqrt(2 / n))  # fmt: skip
    assert stats.minimum_detectable_difference(sd, 400) == pytest.approx(2.8016 * sd * math.sqrt(2 / 400), rel=2e-3)
    assert stats.minimum_detectable_difference(sd, n, power=0.9) > mde
    with pytest.raises(ValueError, match="at least 2 per arm"):
        stats.minimum_detectable_difference(sd, 1)


def test_the_task_mean_detectable_difference_has_80_percent_power_in_simulation():
    sds, n = np.array([30.0, 80.0, 55.0]), 3
    mde = stats.mean_difference_mde(sds, n)
    assert stats.mean_difference_mde([40.0], n) == pytest.approx(stats.minimum_detectable_difference(40.0, n))
    rng = np.random.default_rng(0)
    x = rng.normal(mde, sds, size=(4_000, n, 3))  # (designs, seeds, tasks), the same shift on every task
    y = rng.normal(0.0, sds, size=(4_000, n, 3))
    estimate = (x.mean(axis=1) - y.mean(axis=1)).mean(axis=1)
    pooled = (x.var(axis=1, ddof=1) + y.var(axis=1, ddof=1)) / 2  # per task and design
    se = np.sqrt(pooled.sum(axis=1)) / 3 * math.sqrt(2 / n)
    rejected = np.abs(estimate / se) > scipy_stats.t.ppf(0.975, 3 * (2 * n - 2))
    assert rejected.mean() == pytest.approx(0.8, abs=0.025)


def test_pooled_sd_against_numpy():
    x, y = np.array(X), np.array(Y)
    expected = math.sqrt((2 * x.var(ddof=1) + 3 * y.var(ddof=1)) / 5)
    assert stats.pooled_sd(X, Y) == pytest.approx(expected)


def test_iqm_is_the_mean_of_the_middle_half_of_all_runs_and_tasks():
    scores = np.array([[0.9, 0.1, 0.5, 0.3], [0.2, 0.8, 0.7, 0.0]])  # 8 values: 2 cut at each end
    assert stats.iqm(scores) == pytest.approx(np.mean([0.3, 0.5, 0.2, 0.7]))
    assert stats.iqm(scores) == pytest.approx(rliable_metrics.aggregate_iqm(scores))
    with pytest.raises(ValueError, match="num_runs, num_tasks"):
        stats.iqm(np.array([1.0, 2.0]))


def test_probability_of_improvement_counts_pairs_with_ties_as_half():
    x = np.array([[1.0, 5.0], [2.0, 6.0], [3.0, 7.0]])
    y = np.array([[2.0, 0.0], [2.0, 9.0], [0.0, 9.0]])
    # Task 0: x=1 beats 0 (1); x=2 ties 2 twice and beats 0 (2); x=3 beats all (3): 6 of 9.
    # Task 1: 5, 6 and 7 each beat 0 only: 3 of 9.
    assert stats.probability_of_improvement(x, y) == pytest.approx((6 / 9 + 3 / 9) / 2)
    assert stats.probability_of_improvement(x, y) == pytest.approx(rliable_metrics.probability_of_improvement(x, y))
    assert stats.probability_of_improvement(x, x) == 0.5
    more_runs = np.vstack([y, [[1.0, 8.0]]])  # the arms may have different numbers of runs
    assert stats.probability_of_improvement(x, more_runs) == pytest.approx(
        rliable_metrics.probability_of_improvement(x, more_runs)
    )
    with pytest.raises(ValueError, match="same tasks"):
        stats.probability_of_improvement(x, y[:, :1])


def test_stratified_bootstrap_resamples_runs_within_tasks_only():
    # Every task constant across runs: each resample is the matrix itself, though tasks differ. IQM of the six
    # values 0, 0, 4, 4, 10, 10: one cut at each end, the mean of 0, 4, 4, 10.
    by_task = np.array([[0.0, 10.0, 4.0], [0.0, 10.0, 4.0]])
    interval = stats.iqm_interval(by_task, reps=200, seed=0)
    assert (interval.low, interval.high) == (interval.estimate, interval.estimate) == (4.5, 4.5)
    better = stats.probability_of_improvement_interval(by_task + 1, by_task, reps=200, seed=0)
    assert (better.estimate, better.low, better.high) == (1.0, 1.0, 1.0)


def test_iqm_and_improvement_intervals_match_a_plain_stratified_bootstrap():
    rng = np.random.default_rng(7)
    x, y = rng.uniform(0, 1, size=(3, 2)), rng.uniform(0.2, 1.2, size=(4, 2))
    iqm = stats.iqm_interval(x, reps=20_000, seed=1)
    poi = stats.probability_of_improvement_interval(x, y, reps=20_000, seed=1)
    assert iqm.estimate == pytest.approx(trim_mean(x.ravel(), 0.25))
    # The same bootstraps written out: each cell draws one of the runs of its task, each arm on its own.
    plain = np.random.default_rng(123)

    def resample(scores):
        return np.stack([scores[plain.integers(0, len(scores), len(scores)), task] for task in range(2)], axis=1)

    def improvement(a, b):  # per task, the share of pairs a run of a wins (ties 1/2), averaged over tasks
        return np.mean([np.mean([(u > v) + 0.5 * (u == v) for u in a[:, t] for v in b[:, t]]) for t in range(2)])

    iqms, pois = [], []
    for _ in range(2_500):
        iqms.append(trim_mean(resample(x).ravel(), 0.25))
        pois.append(improvement(resample(x), resample(y)))
    assert (iqm.low, iqm.high) == pytest.approx(tuple(np.percentile(iqms, [2.5, 97.5])), abs=0.02)
    assert (poi.low, poi.high) == pytest.approx(tuple(np.percentile(pois, [2.5, 97.5])), abs=0.03)
    assert iqm.low <= iqm.estimate <= iqm.high and poi.low <= poi.estimate <= poi.high
    assert stats.Interval(0.5, 0.1, 0.9).excludes(0.0) and not stats.Interval(0.5, 0.1, 0.9).excludes(0.5)


def test_holm_against_a_hand_computation():
    # Ascending: 0.005 x 4 = 0.02; 0.01 x 3 = 0.03; 0.03 x 2 = 0.06; 0.04 x 1 = 0.04, raised to 0.06 (monotone).
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03, 0.005]), [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(stats.holm([0.5, 0.6]), [1.0, 1.0])  # capped at 1
    np.testing.assert_allclose(stats.holm([0.02]), [0.02])  # a family of one is not adjusted
    assert stats.holm([]).size == 0
