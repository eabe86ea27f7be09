"""The gen grid's pre-registered endpoints (results/gen/PROTOCOL.md) in the report, against a hand computation on
made-up runs: the primary's Welch interval, the secondary family's Holm, the detectable difference, the pilot rule."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as scipy_stats

from sb3_dsr.experiments import report
from tests.research.test_report import detectable_by_search, write_probe

WALKER, FINGER = "DistractingDMC-walker-walk-v0", "DistractingDMC-finger-spin-v0"
STEPS = [5000, 10000, 15000, 20000, 25000]  # the grid's five evaluations, agent steps (action repeat 2)


def write_gen_run(grid: Path, algo: str, env: str, seed: int, test: np.ndarray, train: np.ndarray, shift: float,
                  retrieval: float, steps: list[int] = STEPS) -> Path:  # fmt: skip
    """A gen run's results folder: test and train evaluations (10 episodes, the same reset seeds), its probe."""
    folder = grid / algo / env / f"seed_{seed}"
    write_probe(folder, algo, env, seed, {"shift.train_test": shift, "retrieval.test_to_train": retrieval})
    seeds = 1_000_000 + np.tile(np.arange(test.shape[1]), (len(steps), 1))
    for name, returns in (("evaluations.npz", test), ("evaluations_train.npz", train)):
        np.savez(folder / name, timesteps=steps, results=returns, ep_lengths=np.ones_like(returns), reset_seeds=seeds)
    return folder


@pytest.fixture()
def gen_results(tmp_path: Path) -> tuple[Path, dict]:
    """Five seeds of each algorithm on walker-walk, the made-up values of every endpoint per run."""
    rng = np.random.default_rng(3)
    truth: dict = {"drq_dsr": {}, "drq": {}}
    for algo, offset in (("drq_dsr", 120.0), ("drq", 0.0)):
        for seed in range(5):
            test = rng.uniform(100, 400, size=(5, 10)) + offset
            train = test + rng.uniform(50, 150, size=(5, 10))
            shift, retrieval = rng.uniform(0.2, 0.6), rng.uniform(0.05, 0.3)
            write_gen_run(tmp_path / "gen", algo, WALKER, seed, test, train, shift, retrieval)
            values = {
                "primary": test.mean(axis=1)[-3:].mean(),
                "ratio": test.mean(axis=1)[-3:].mean() / train.mean(axis=1)[-3:].mean(),
                "shift": shift,
                "retrieval": retrieval,
                "best": test.mean(axis=1).max(),
            }
            for key, value in values.items():
                truth[algo].setdefault(key, []).append(value)
    return tmp_path / "gen", truth


def cells(text: str, endpoint: str) -> list[str]:
    row = next(line for line in text.splitlines() if line.startswith(f"| {endpoint} |"))
    return [cell.strip() for cell in row.strip("|").split("|")]


def section(grid: Path) -> str:
    runs = report.find_runs([grid])
    matched, _, _ = report.state_matched_runs([grid])
    return report.gen_endpoints_section(runs, matched, str(grid))


def test_primary_endpoint_is_the_welch_interval_of_the_last_three_test_evaluations(gen_results):
    grid, truth = gen_results
    text = section(grid)
    x, y = np.array(truth["drq_dsr"]["primary"]), np.array(truth["drq"]["primary"])
    welch = scipy_stats.ttest_ind(x, y, equal_var=False)
    low, high = welch.confidence_interval(0.95)
    row = cells(text, "test-video return, mean of the last 3 evaluations")
    assert row[2] == "5 vs 5"
    assert row[5] == f"{x.mean() - y.mean():+.1f} [{low:+.1f}, {high:+.1f}]"
    assert row[6] == f"{welch.pvalue:.3f}" and row[7] == "(primary)"
    pooled = math.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2)
    detectable = detectable_by_search(x, y)
    assert row[8] == f"{detectable:.1f} ({detectable / pooled:.2f} sd)"
    assert f"({detectable / pooled:.2f} sd)" == "(2.02 sd)"  # the protocol's 2.02 pooled s.d. at 5 seeds per arm
    assert row[9] == ("DrQDSR higher" if low > 0 else "DrQ higher" if high < 0 else "no difference called")
    assert "30K, 40K, 50K frames (15K, 20K, 25K agent steps)" in text


def test_secondary_family_is_holm_over_its_four_endpoints(gen_results):
    grid, truth = gen_results
    text = section(grid)
    names = {
        "ratio": "test / train return ratio, last 3",
        "shift": "state-matched shift train-test",
        "retrieval": "state-matched retrieval test -> train",
        "best": "best test-video evaluation",
    }
    p_values = {
        key: scipy_stats.ttest_ind(truth["drq_dsr"][key], truth["drq"][key], equal_var=False).pvalue for key in names
    }
    ordered = sorted(p_values, key=p_values.get)
    holm, running = {}, 0.0
    for rank, key in enumerate(ordered):  # Holm by hand: step down, m - rank times, running maximum, capped at 1
        running = max(running, min(1.0, (len(ordered) - rank) * p_values[key]))
        holm[key] = running
    for key, name in names.items():
        row = cells(text, name)
        assert row[6] == f"{p_values[key]:.3f}" and row[7] == f"{holm[key]:.3f}", (key, row)
        digits = 1 if key == "best" else 3
        x, y = np.array(truth["drq_dsr"][key]), np.array(truth["drq"][key])
        assert row[5].startswith(f"{x.mean() - y.mean():+.{digits}f} ["), (key, row)
        better_higher = key != "shift"
        winner = "DrQDSR" if (x.mean() > y.mean()) == better_higher else "DrQ"
        assert row[9] == (f"{winner} better" if holm[key] < 0.05 else "not detected"), (key, row)
    assert cells(text, names["shift"])[1] == "lower"


def test_pilot_rule_is_reported_where_it_stands(gen_results):
    grid, _ = gen_results
    assert "its pilot (DrQ seed 0) has not run, so finger-spin is not part of this report" in section(grid)
    for pilot_return, verdict in ((80.0, "not admitted"), (140.0, "admitted (seeds 0-2 of both join)")):
        returns = np.full((5, 10), pilot_return)
        folder = write_gen_run(grid, "drq", FINGER, 0, returns, returns, 0.5, 0.1)
        (folder / "runner.json").write_text(json.dumps({"status": "done"}))
        text = section(grid)
        assert f"final training-video return {pilot_return:.1f} against the threshold 100: {verdict}." in text
        assert f"**{FINGER}**" not in text  # the pilot alone is no comparison


def test_runs_ending_on_different_evaluations_are_refused_with_the_fix(gen_results):
    grid, _ = gen_results
    unfinished = np.full((4, 10), 200.0)
    write_gen_run(grid, "drq", WALKER, 5, unfinished, unfinished, 0.5, 0.1, steps=STEPS[:4])
    with pytest.raises(ValueError, match="end on different evaluations.*finish the runs"):
        section(grid)


def test_the_report_opens_with_the_endpoints_only_for_the_gen_grid(gen_results, tmp_path):
    grid, _ = gen_results
    for probe in grid.rglob("probe.json"):  # runs without their evidence step: no state-matched measures
        probe.unlink()
    with_endpoints = report.write_report([grid], tmp_path / "gen", reps=200, grid="gen").read_text()
    without = report.write_report([grid], tmp_path / "other", reps=200, grid="mini").read_text()
    assert with_endpoints.index("## Pre-registered endpoints") < with_endpoints.index("## Per task")
    assert "results/gen/PROTOCOL.md" in with_endpoints
    missing = "- not compared (fewer than 2 runs with a value on a side): state-matched shift train-test, "
    assert missing + "state-matched retrieval test -> train" in with_endpoints
    assert "| best test-video evaluation |" in with_endpoints
    assert "## Pre-registered endpoints" not in without
    assert with_endpoints.split("## Per task", 1)[1] == without.split("## Per task", 1)[1]
