"""The report: run discovery in rl-zoo3's layout (action repeat included), budgets in frames and agent steps,
the per-task statistics, the comparison with DrQ and the aggregate against independent computations, the
learning-curve PNGs and report.md."""

from __future__ import annotations

import json
import math
from collections import OrderedDict
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import yaml
from rliable import metrics as rliable_metrics
from scipy import stats as scipy_stats
from scipy.stats import trim_mean

from sb3_dsr.experiments import report, stats

REACHER, WALKER = "DistractingDMC-reacher-easy-v0", "DistractingDMC-walker-walk-v0"


def write_run(
    root: Path,
    algo: str,
    env: str,
    run_id: int,
    seed: int,
    timesteps: list[int],
    results: np.ndarray,
    action_repeat: int | None = None,
    via_args_yml: bool = False,
    metrics: dict[str, np.ndarray] | None = None,
) -> Path:
    """A run directory as rl-zoo3 + sb3-dsr write it (evaluations.npz, sb3_dsr_run.json or <env>/args.yml)."""
    directory = root / algo / f"{env}_{run_id}"
    (directory / env).mkdir(parents=True)
    arrays = {f"metric_{k}": v for k, v in (metrics or {}).items()}
    np.savez(
        directory / "evaluations.npz", timesteps=timesteps, results=results, ep_lengths=np.ones_like(results), **arrays
    )
    env_kwargs = {} if action_repeat is None else {"action_repeat": action_repeat}
    if via_args_yml:  # rl-zoo3's own dump: an OrderedDict with Python tags
        args = OrderedDict([("algo", algo), ("env", env), ("env_kwargs", env_kwargs or None), ("seed", seed)])
        (directory / env / "args.yml").write_text(yaml.dump(args))
    else:
        (directory / "sb3_dsr_run.json").write_text(json.dumps({"seed": seed, "env_kwargs": env_kwargs}))
    return directory


@pytest.fixture()
def logs(tmp_path: Path) -> tuple[Path, dict]:
    """Two tasks x two algorithms x three seeds of made-up evaluations, 4 evaluations of 3 episodes each."""
    rng = np.random.default_rng(0)
    truth: dict = {}
    for env, repeat in ((REACHER, 4), (WALKER, 2)):
        steps = [2500, 5000, 7500, 10000] if repeat == 4 else [5000, 10000, 15000, 20000]
        for algo, offset in (("drq", 0.0), ("drq_dsr", 150.0)):
            for seed in range(3):
                results = rng.uniform(0, 500, size=(4, 3)) + offset
                write_run(
                    tmp_path / "grid" / f"seed_{seed}", algo, env, 1, seed, steps, results,
                    action_repeat=repeat if seed != 2 else None,  # seed 2: the task's default repeat
                    via_args_yml=seed == 1,
                )  # fmt: skip
                truth[(env, algo, seed)] = results
    return tmp_path / "grid", truth


def test_runs_in_rl_zoo3_log_folders_are_found_with_seed_and_action_repeat(logs):
    root, truth = logs
    runs = report.find_runs([root])
    assert {(r.env, r.algo, r.seed) for r in runs} == set(truth)
    for run in runs:
        expected_repeat = 4 if run.env == REACHER else 2
        assert run.action_repeat == expected_repeat
        np.testing.assert_array_equal(run.returns, truth[(run.env, run.algo, run.seed)])
        np.testing.assert_array_equal(run.frames, run.timesteps * expected_repeat)
    assert report.find_runs([root / "nothing-here"]) == []


def test_runs_in_a_results_tree_are_identified_by_their_run_file(tmp_path):
    results = np.array([[100.0, 300.0], [500.0, 700.0]])
    for seed in (0, 1):  # the runner's layout: results/<grid>/<algo>/<env>/seed_<n>/
        folder = tmp_path / "mini" / "drq_dsr" / REACHER / f"seed_{seed}"
        folder.mkdir(parents=True)
        np.savez(folder / "evaluations.npz", timesteps=[2500, 5000], results=results + seed, ep_lengths=results)
        run = {"algo": "drq_dsr", "env": REACHER, "seed": seed, "env_kwargs": {"action_repeat": 4}}
        (folder / "sb3_dsr_run.json").write_text(json.dumps(run))
    (tmp_path / "mini" / "stray").mkdir()  # evaluations without a run file in a folder rl-zoo3 did not name
    np.savez(tmp_path / "mini" / "stray" / "evaluations.npz", timesteps=[1], results=[[1.0]], ep_lengths=[[1]])
    runs = report.find_runs([tmp_path / "mini"])
    assert [(r.algo, r.env, r.seed) for r in runs] == [("drq_dsr", REACHER, 0), ("drq_dsr", REACHER, 1)]
    np.testing.assert_array_equal(runs[1].frames, [10_000, 20_000])
    assert runs[1].final == 601.0 and runs[1].best == 601.0


def test_machines_table_counts_runs_and_segments_per_machine_and_precision(tmp_path):
    amx = {"cpu": "Xeon", "torch_cpu_capability": "AVX512", "cpu_native_bf16": True, "device": "cpu",
           "encoder_dtype": "bfloat16", "torch": "2.13.0", "code_revision": "a" * 40}  # fmt: skip
    avx2 = {**amx, "cpu": "EPYC", "torch_cpu_capability": "AVX2", "cpu_native_bf16": False, "encoder_dtype": "float32"}
    segments = {0: [{"start": 0, "machine": avx2}], 1: [{"start": 0, "machine": amx}, {"start": 500, "machine": avx2}]}
    for seed in (0, 1, 2):  # seed 2: a run file from before the machine record
        folder = tmp_path / "drq" / REACHER / f"seed_{seed}"
        folder.mkdir(parents=True)
        np.savez(folder / "evaluations.npz", timesteps=[2500], results=[[1.0]], ep_lengths=[[1]])
        run = {"algo": "drq", "env": REACHER, "seed": seed, "segments": segments.get(seed, [{"start": 0}])}
        (folder / "sb3_dsr_run.json").write_text(json.dumps(run))
    runs = report.find_runs([tmp_path])
    assert runs[1].machines == [amx, avx2]
    rows = report.machines_table(runs).splitlines()[2:]
    assert sorted(rows) == sorted([
        "| EPYC | AVX2 | cpu | float32 | 2.13.0 | aaaaaaaaaaaa | 2 | 2 |",  # seed 0, and seed 1's second segment
        "| Xeon | AVX512, native bf16 | cpu | bfloat16 | 2.13.0 | aaaaaaaaaaaa | 1 | 1 |",
        "| not recorded | not recorded | not recorded | not recorded | not recorded | not recorded | 1 | 1 |",
    ])  # fmt: skip


def test_comparison_gives_welch_intervals_holm_and_the_detectable_difference_against_scipy(logs, tmp_path):
    root, truth = logs
    rows = report.comparison_table(report.find_runs([root])).splitlines()[2:]
    assert len(rows) == 4  # two tasks x {final, best}, drq_dsr against drq
    for which, pick in (("final", lambda r: r[-1].mean()), ("best", lambda r: r.mean(axis=1).max())):
        expected = {}
        for env in (REACHER, WALKER):
            values = {a: np.array([pick(truth[(env, a, s)]) for s in range(3)]) for a in ("drq", "drq_dsr")}
            welch = scipy_stats.ttest_ind(values["drq_dsr"], values["drq"], equal_var=False)
            low, high = welch.confidence_interval(0.95)
            pooled = math.sqrt((values["drq_dsr"].var(ddof=1) + values["drq"].var(ddof=1)) / 2)
            # The smallest difference with 80% power: solve the noncentral-t power for its noncentrality.
            critical = scipy_stats.t.ppf(0.975, 4)
            grid = np.arange(0, 10, 1e-4)  # the other tail is below 1e-5 here
            ncp = grid[np.argmax(scipy_stats.nct.sf(critical, 4, grid) >= 0.8)]
            detectable = ncp * pooled * math.sqrt(2 / 3)
            expected[env] = (values["drq_dsr"].mean() - values["drq"].mean(), low, high, welch.pvalue, detectable)
        p_values = sorted(v[3] for v in expected.values())  # Holm over the two tasks: 2 p_(1), max(that, p_(2))
        holm = {p_values[0]: min(1, 2 * p_values[0]), p_values[1]: min(1, max(2 * p_values[0], p_values[1]))}
        for env, (difference, low, high, p_value, detectable) in expected.items():
            row = next(r for r in rows if r.startswith(f"| {env} | drq_dsr | 3 vs 3 |") and f"| {which} |" in r)
            budget = "40K frames (10K agent steps)" if env == REACHER else "40K frames (20K agent steps)"
            verdict = "no detected difference" if holm[p_value] >= 0.05 else (
                "drq_dsr better" if difference > 0 else "drq better")  # fmt: skip
            assert row == (
                f"| {env} | drq_dsr | 3 vs 3 | {budget} | {which} | {difference:+.1f} [{low:+.1f}, {high:+.1f}] | "
                f"{p_value:.3f} | {holm[p_value]:.3f} | {detectable:.1f} | {verdict} |"
            )
    # A difference far beyond the spread is called, in the right direction, after Holm.
    clear = tmp_path / "clear"
    for seed, noise in enumerate((0.0, 5.0, -3.0)):
        for algo, level in (("drq", 100.0), ("drq_dsr", 600.0)):
            write_run(clear / f"seed_{seed}", algo, REACHER, 1, seed, [2500], np.full((1, 2), level + noise))
    verdicts = [
        row.rsplit("|", 2)[1].strip() for row in report.comparison_table(report.find_runs([clear])).splitlines()[2:]
    ]
    assert verdicts == ["drq_dsr better", "drq_dsr better"]
    # One seed on a side: no comparison is made.
    folder = tmp_path / "one" / "drq_dsr" / REACHER / "seed_0"
    folder.mkdir(parents=True)
    np.savez(folder / "evaluations.npz", timesteps=[2500], results=[[900.0]], ep_lengths=[[1]])
    (folder / "sb3_dsr_run.json").write_text(json.dumps({"algo": "drq_dsr", "env": REACHER, "seed": 0}))
    single = report.find_runs([tmp_path / "one"]) + [r for r in report.find_runs([root]) if r.algo == "drq"]
    assert report.comparison_table(single) is None


def test_the_bootstrap_interval_can_replace_welchs(logs):
    root, truth = logs
    rows = report.comparison_table(report.find_runs([root]), method="bootstrap", seed=5).splitlines()[2:]
    values = {a: [truth[(REACHER, a, s)][-1].mean() for s in range(3)] for a in ("drq", "drq_dsr")}
    interval = stats.bootstrap_difference_interval(values["drq_dsr"], values["drq"], seed=5)
    row = next(r for r in rows if r.startswith(f"| {REACHER} |") and "| final |" in r)
    assert f"| {interval.estimate:+.1f} [{interval.low:+.1f}, {interval.high:+.1f}] |" in row


def test_budgets_state_frames_and_agent_steps_and_the_action_repeat_comes_from_the_runs_config(tmp_path):
    assert [report._count_label(v) for v in (50_000, 12_500, 2_000_000, 1_250_000, 999, 12_345)] == [
        "50K", "12.5K", "2M", "1.25M", "999", "12,345"
    ]  # fmt: skip
    # A plain rl-zoo3 run (no sb3-dsr run file): the YAML's env kwargs are in config.yml, args.yml has none.
    directory = write_run(tmp_path, "drq", WALKER, 1, 0, [5000, 10000], np.ones((2, 1)), via_args_yml=True)
    config = OrderedDict([("env_kwargs", {"action_repeat": 8, "distraction": "hard"}), ("n_timesteps", 10000)])
    (directory / WALKER / "config.yml").write_text(yaml.dump(config))
    (run,) = report.find_runs([tmp_path])
    assert run.action_repeat == 8  # not walker-walk's default of 2
    assert report.budget([run]) == "80K frames (10K agent steps)"
    (directory / WALKER / "config.yml").unlink()
    (run,) = report.find_runs([tmp_path])
    assert run.action_repeat == 2 and report.budget([run]) == "20K frames (10K agent steps)"


def test_task_table_best_and_final_against_numpy(logs):
    root, truth = logs
    table = report.task_table(report.find_runs([root]))
    for env in (REACHER, WALKER):
        for algo in ("drq", "drq_dsr"):
            means = np.stack([truth[(env, algo, seed)].mean(axis=1) for seed in range(3)])  # (seeds, evals)
            best, final = means.max(axis=1), means[:, -1]
            se = lambda x: np.std(x, ddof=1) / math.sqrt(len(x))  # noqa: E731
            row = next(line for line in table.splitlines() if line.startswith(f"| {env} | {algo} |"))
            assert f"{best.mean():.1f} ± {se(best):.1f}" in row
            assert f"{final.mean():.1f} ± {se(final):.1f}" in row
            detectable = [stats.minimum_detectable_difference(np.std(v, ddof=1), 3) for v in (best, final)]
            assert row.endswith(f"| {detectable[0]:.1f} / {detectable[1]:.1f} |")
            assert ("| 40K frames (10K agent steps) |" if env == REACHER else "| 40K frames (20K agent steps) |") in row
    assert report.mean_and_se([3.0])[0] == 3.0 and math.isnan(report.mean_and_se([3.0])[1])


def test_aggregate_gives_iqm_and_probability_of_improvement_with_their_intervals(logs):
    root, truth = logs
    runs = report.find_runs([root])
    scores, envs = report.score_matrix([r for r in runs if r.algo == "drq_dsr"], "best")
    expected = np.array(
        [
            [truth[(env, "drq_dsr", seed)].mean(axis=1).max() / 1000 for env in sorted((REACHER, WALKER))]
            for seed in range(3)
        ]
    )
    np.testing.assert_allclose(scores, expected)
    assert envs == sorted((REACHER, WALKER))
    table = report.aggregate_table(runs, reps=2_000, seed=1)
    row = next(line for line in table.splitlines() if line.startswith("| DistractingDMC | drq_dsr |"))
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    finals = {
        algo: np.array([[truth[(env, algo, s)][-1].mean() / 1000 for env in envs] for s in range(3)])
        for algo in ("drq", "drq_dsr")
    }
    iqm, poi = (
        stats.iqm_interval(expected, reps=2_000, seed=1),
        stats.probability_of_improvement_interval(finals["drq_dsr"], finals["drq"], reps=2_000, seed=1),
    )
    assert cells[2:5] == ["2 x 3", "40K frames (10K-20K agent steps)", f"{trim_mean(expected.ravel(), 0.25):.3f} "
                          f"[{iqm.low:.3f}, {iqm.high:.3f}]"]  # fmt: skip
    point = rliable_metrics.probability_of_improvement(finals["drq_dsr"], finals["drq"])
    assert cells[7] == f"{point:.2f} [{poi.low:.2f}, {poi.high:.2f}]"
    sds = [math.sqrt((finals["drq_dsr"][:, t].var(ddof=1) + finals["drq"][:, t].var(ddof=1)) / 2) for t in range(2)]
    assert cells[8].endswith(f" / {stats.mean_difference_mde(sds, 3):.3f}")
    baseline = next(line for line in table.splitlines() if line.startswith("| DistractingDMC | drq |"))
    assert baseline.endswith("| — | — | — |")


def test_the_aggregate_counts_every_algorithm_on_the_same_tasks_and_seeds_of_a_grid_in_progress(logs):
    root, truth = logs
    runs = report.find_runs([root])

    def keep(drop):  # the runs of the fixture less those (algo, env, seed) in drop
        return [r for r in runs if (r.algo, r.env, r.seed) not in drop]

    def by_algo(subset):
        return {algo: [r for r in subset if r.algo == algo] for algo in sorted({r.algo for r in subset})}

    # DrQDSR has one walker seed: reacher x 3 (3 task-runs) beats both tasks x 1 (2).
    one_walker = keep({("drq_dsr", WALKER, 1), ("drq_dsr", WALKER, 2)})
    assert report.common_tasks(by_algo(one_walker)) == ([REACHER], 3)
    table = report.aggregate_table(one_walker, reps=2_000)
    final = np.array([truth[(REACHER, "drq", seed)].mean(axis=1)[-1] / 1000 for seed in range(3)])
    row = next(line for line in table.splitlines() if line.startswith("| DistractingDMC | drq |"))
    assert "| 1 x 3 |" in row and f"| {trim_mean(final, 0.25):.3f} [" in row  # DrQ's walker runs do not count
    assert f"{WALKER} (drq: 3 runs)" in table and f"{WALKER} (drq_dsr: 1 run)" in table
    # Two walker seeds: both tasks x 2 (4) beats reacher x 3; DrQ's seed 2 on both tasks is left out.
    two_walker = keep({("drq_dsr", WALKER, 2)})
    assert report.common_tasks(by_algo(two_walker)) == (sorted([REACHER, WALKER]), 2)
    table = report.aggregate_table(two_walker, reps=2_000)
    assert table.count("| 2 x 2 |") == 2
    assert "2 more runs of drq on these tasks" in table and "1 more run of drq_dsr on these tasks" in table
    # An algorithm alone is aggregated over what it has; algorithms with no task in common are not compared.
    assert report.common_tasks(by_algo(keep({(a, e, s) for a, e, s in truth if a == "drq_dsr"}))) == (
        sorted([REACHER, WALKER]),
        3,
    )
    apart = keep({("drq", WALKER, s) for s in range(3)} | {("drq_dsr", REACHER, s) for s in range(3)})
    assert report.common_tasks(by_algo(apart)) == ([], 0)
    assert "no task with runs of every algorithm" in report.aggregate_table(apart, reps=100)


def test_report_command_writes_tables_with_metrics_and_learning_curve_pngs(logs, tmp_path):
    root, _ = logs
    driving = np.array([[10.0, 12.0], [20.0, 22.0]])
    write_run(
        root / "seed_0", "drq", "DrivingDistracted-v0", 1, 0, [10000, 20000], driving, action_repeat=1,
        metrics={"distance": np.array([[100.0, 110.0], [200.0, 220.0]])},
    )  # fmt: skip
    out = tmp_path / "report"
    assert report.main([str(root), "--out", str(out), "--reps", "500"]) == 0
    text = (out / "report.md").read_text()
    assert "| DistractingDMC | drq_dsr | 2 x 3 |" in text
    budget = "20K frames (20K agent steps)"
    assert f"| DrivingDistracted-v0 | drq | 1 | {budget} | 21.0 | 21.0 | n/a / n/a |" in text  # one seed: no ±
    assert f"| DrivingDistracted-v0 | drq | 1 | {budget} | 21.0 | n/a | 210.00 |" in text  # distance, final eval
    assert "## Where the runs ran" in text and "| not recorded |" in text  # these made-up runs have no record
    for name in ("learning_curves.png", f"curve_{REACHER}.png", f"curve_{WALKER}.png"):
        image = matplotlib.image.imread(out / name)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
        assert f"({name})" in text


# ------------------------------------------------------------------------------------- state-matched measures
PRIMARY = [
    {"measure": "transfer.qpos.train_to_test", "better": "lower"},
    {"measure": "transfer.qvel.train_to_test", "better": "lower"},
    {"measure": "transfer.task.train_to_test", "better": "lower"},
    {"measure": "shift.train_test", "better": "lower"},
    {"measure": "retrieval.test_to_train", "better": "higher"},
]


def encoder_entry(values: dict[str, float], states: int) -> dict:
    """An encoder's entry of a ``state_matched`` section (as sb3_dsr.analysis.state_matched writes it) holding
    ``values`` ({"transfer.qpos.train_to_test": x, "shift.train_test": y, ...}) and a per-dimension score."""
    entry: dict = {"retrieval": {"chance": 1 / states}, "latent_std": {"train": 0.3, "test": 0.2}}
    for path, value in values.items():
        *parents, leaf = path.split(".")
        node = entry
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    for group in entry.get("transfer", {}).values():
        group["per_dim"] = {"x": {"train_to_test": 99.0}}  # per-dimension scores are not a measure of the table
    return entry


def write_probe(folder: Path, algo: str, env: str, seed: int, values: dict[str, float] | None) -> None:
    """A run's results folder with its run file and a probe.json: with a state_matched section of ``values``
    for the trained encoder (256 states), or without one (a probe from before the measures) for ``None``."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sb3_dsr_run.json").write_text(json.dumps({"algo": algo, "env": env, "seed": seed}))
    probe = {
        "env": env,
        "model": {"algo": algo, "num_timesteps": 2500, "seed": seed},
        "env_kwargs": {"action_repeat": 4},
    }
    if values is not None:
        probe["state_matched"] = {
            "set": {"states": 256, "episodes": 16, "fixed": True, "fingerprint": f"set-{env}"},
            "primary": PRIMARY,
            "trained": encoder_entry(values, 256),
            "init": encoder_entry({k: 0.0 for k in values}, 256),  # the floor: secondary, not in the tables
        }
    (folder / "probe.json").write_text(json.dumps(probe))


def mean_se(values: np.ndarray) -> str:
    return f"{values.mean():.3f} ± {values.std(ddof=1) / math.sqrt(len(values)):.3f}"


def detectable_by_search(x: np.ndarray, y: np.ndarray) -> float:
    """The smallest difference the pooled t-test detects with 80% power: the noncentrality at which the upper
    tail alone reaches 0.8 (the other tail is negligible there), by bisection."""
    df = len(x) + len(y) - 2
    pooled = math.sqrt(((len(x) - 1) * x.var(ddof=1) + (len(y) - 1) * y.var(ddof=1)) / df)
    critical = scipy_stats.t.ppf(0.975, df)
    low, high = 0.0, 30.0
    for _ in range(60):
        middle = (low + high) / 2
        low, high = (middle, high) if scipy_stats.nct.sf(critical, df, middle) < 0.8 else (low, middle)
    ncp = (low + high) / 2
    return ncp * pooled * math.sqrt(1 / len(x) + 1 / len(y))


def test_state_matched_tables_against_a_hand_computation_with_holm_over_each_tasks_primary_family(tmp_path):
    rng = np.random.default_rng(3)
    measures = [item["measure"] for item in PRIMARY]
    secondary = ["transfer.qpos.train_to_train", "shift.train_clean", "shift.test_clean", "retrieval.clean_to_train"]
    # drq_dsr: shift far higher (worse), retrieval far higher (better), transfer about the same.
    offsets = {"drq": np.zeros(5), "drq_dsr": np.array([0.02, -0.01, 0.0, 0.4, 0.5])}
    truth: dict = {}
    grid = tmp_path / "grid"
    for env, seeds in ((REACHER, 3), (WALKER, 2)):
        for algo in ("drq", "drq_dsr"):
            values = 0.3 + offsets[algo] + rng.normal(0, 0.01, size=(seeds, 5))  # (seeds, primary measures)
            extra = rng.uniform(0, 1, size=(seeds, len(secondary)))
            truth[(env, algo)] = (values, extra)
            for seed in range(seeds):
                flat = dict(zip(measures, values[seed], strict=True)) | dict(zip(secondary, extra[seed], strict=True))
                write_probe(grid / algo / env / f"seed_{seed}", algo, env, seed, flat)
    write_probe(grid / "drq" / REACHER / "seed_3", "drq", REACHER, 3, None)  # a probe from before the measures

    text = report.state_matched_tables([grid])
    lines = text.splitlines()
    assert lines[0].startswith("Primary family: `transfer.qpos.train_to_test` (lower is better), ")
    for env, seeds in ((REACHER, 3), (WALKER, 2)):
        for algo in ("drq", "drq_dsr"):
            values, extra = truth[(env, algo)]
            row = next(
                line for line in lines if line.startswith(f"| {env} | {algo} | {seeds} | 10K frames (2.5K agent")
            )
            shift, retrieval = values[:, 3], values[:, 4]
            train_clean, test_clean, clean_to_train = extra[:, 1], extra[:, 2], extra[:, 3]
            assert row == (
                f"| {env} | {algo} | {seeds} | 10K frames (2.5K agent steps) | 256 (probe) | {mean_se(shift)} | "
                f"{mean_se(train_clean)} | {mean_se(test_clean)} | {mean_se(retrieval)} | {mean_se(clean_to_train)} "
                "| 1/256 |"
            )
            transfer = next(line for line in lines if line.startswith(f"| {env} | {algo} | {seeds} | ") and line != row)
            assert (
                transfer
                == f"| {env} | {algo} | {seeds} | " + " | ".join(mean_se(values[:, i]) for i in range(3)) + " |"
            )
        # Against drq: Welch per primary measure, Holm over the task's 5 (not over both tasks' 10).
        (x, _), (y, _) = truth[(env, "drq_dsr")], truth[(env, "drq")]
        welch = [scipy_stats.ttest_ind(x[:, i], y[:, i], equal_var=False) for i in range(5)]
        p_values = np.array([w.pvalue for w in welch])
        order = np.argsort(p_values)
        holm = np.empty(5)
        holm[order] = np.minimum(1, np.maximum.accumulate(p_values[order] * (5 - np.arange(5))))
        rows = [line for line in lines if line.startswith(f"| {env} | drq_dsr | drq | {seeds} vs {seeds} |")]
        assert len(rows) == 5  # the primary measures only: no row of a secondary one
        for i, item in enumerate(PRIMARY):
            low, high = welch[i].confidence_interval(0.95)
            difference = x[:, i].mean() - y[:, i].mean()
            if holm[i] >= 0.05:
                verdict = "no detected difference"
            else:
                verdict = "drq_dsr better" if (difference < 0) == (item["better"] == "lower") else "drq better"
            assert rows[i] == (
                f"| {env} | drq_dsr | drq | {seeds} vs {seeds} | 10K frames (2.5K agent steps) | {item['measure']} | "
                f"{item['better']} | {difference:+.3f} [{low:+.3f}, {high:+.3f}] | {p_values[i]:.3f} | {holm[i]:.3f} | "
                f"{detectable_by_search(x[:, i], y[:, i]):.3f} | {verdict} |"
            )
    reacher = [line for line in lines if line.startswith(f"| {REACHER} | drq_dsr | drq | 3 vs 3 |")]
    assert reacher[3].endswith("| drq better |") and reacher[4].endswith("| drq_dsr better |")  # from the JSON
    assert (
        lines[-1]
        == f"- no state-matched measures: probe predates them: drq {REACHER} seed 3 ({grid}/drq/{REACHER}/seed_3)"
    )


def test_a_grids_reread_covers_its_runs_without_transfer_and_the_runs_it_misses_are_listed(tmp_path):
    grid = tmp_path / "mini"
    values = {("drq", 0): (0.5, 0.6), ("drq", 1): (0.52, 0.7), ("drq_dsr", 0): (0.6, 0.3), ("drq_dsr", 1): (0.62, 0.4)}
    runs = []
    for (algo, seed), (shift, retrieval) in values.items():
        write_probe(grid / algo / REACHER / f"seed_{seed}", algo, REACHER, seed, None)  # predates the measures
        measures = encoder_entry(
            {"transfer.qpos.train_to_test": 4.7, "shift.train_test": shift, "retrieval.test_to_train": retrieval}, 158
        ) | {"pair_distance_ratio": 0.8}
        runs.append({"env": REACHER, "algo": algo, "seed": seed, "file": f"{algo}/{REACHER}/seed_{seed}/tsne_latents.npz",
                     "measures": measures})  # fmt: skip
    write_probe(grid / "drq_dsr" / REACHER / "seed_2", "drq_dsr", REACHER, 2, None)  # not in the re-read
    reread = {
        "primary": PRIMARY,
        "states": {REACHER: {"states": 158, "episodes": [0, 1]}},
        "not_recomputable": {"clean": "no clean renders"},
        "runs": runs,
    }
    (grid / "reread.json").write_text(json.dumps(reread))
    lines = report.state_matched_tables([grid]).splitlines()
    row = next(line for line in lines if line.startswith(f"| {REACHER} | drq_dsr | 2 |"))
    assert row == f"| {REACHER} | drq_dsr | 2 | 10K frames (2.5K agent steps) | 158 (re-read) | 0.610 ± 0.010 | n/a | n/a | 0.350 ± 0.050 | n/a | 1/158 |"  # fmt: skip
    assert not any("transfer qpos" in line or "transfer.qpos.train_to_test |" in line for line in lines)
    compared = [line for line in lines if line.startswith(f"| {REACHER} | drq_dsr | drq | 2 vs 2 |")]
    assert [line.split(" | ")[5] for line in compared] == ["shift.train_test", "retrieval.test_to_train"]
    p_values = [
        scipy_stats.ttest_ind([0.6, 0.62], [0.5, 0.52], equal_var=False).pvalue,
        scipy_stats.ttest_ind([0.3, 0.4], [0.6, 0.7], equal_var=False).pvalue,
    ]
    low = min(p_values)
    holm = [min(1, 2 * p) if p == low else min(1, max(2 * low, p)) for p in p_values]
    assert [line.split(" | ")[9] for line in compared] == [f"{p:.3f}" for p in holm]  # Holm over the 2 compared
    text = "\n".join(lines)
    assert "Holm over the 2 primary measures compared; not compared" in text and "a re-read has no transfer" in text
    assert (
        f"{grid}/reread.json: a re-read" in text
        and "158 states of 2 episodes" in text
        and "clean: no clean renders" in text
    )
    predating = [line for line in lines if "probe predates them" in line]
    assert predating == [f"- no state-matched measures: probe predates them: drq_dsr {REACHER} seed 2 ({grid}/drq_dsr/{REACHER}/seed_2)"]  # fmt: skip
    # A run's own state_matched section takes the place of its re-read entry.
    write_probe(grid / "drq" / REACHER / "seed_1", "drq", REACHER, 1, {"shift.train_test": 0.1, "retrieval.test_to_train": 0.9})  # fmt: skip
    row = next(line for line in report.state_matched_tables([grid]).splitlines() if line.startswith(f"| {REACHER} | drq | 2 |"))  # fmt: skip
    assert "| 158 (re-read), 256 (probe) | 0.300 ± 0.200 |" in row and row.endswith("| 1/158, 1/256 |")
    assert report.state_matched_tables([tmp_path / "nothing"]) is None


def test_a_named_variant_is_its_own_row_and_is_compared_with_its_algorithm_as_well_as_the_baseline(tmp_path):
    rng = np.random.default_rng(5)
    measures = [item["measure"] for item in PRIMARY]
    grid = tmp_path / "update_order"
    values = {}
    for label, algo, variant, offset in (
        ("drq", "drq", None, 0.0),
        ("drq_dsr", "drq_dsr", None, 0.1),
        ("drq_dsr-joint", "drq_dsr", "joint", 0.3),
    ):
        values[label] = 0.3 + offset + rng.normal(0, 0.01, size=(3, 5))
        for seed in range(3):
            folder = grid / label / REACHER / f"seed_{seed}"
            write_probe(folder, algo, REACHER, seed, dict(zip(measures, values[label][seed], strict=True)))
            spec = {"algo": algo, "env": REACHER, "seed": seed} | ({"variant": variant} if variant else {})
            (folder / "runner.json").write_text(json.dumps({"status": "done", "spec": spec}))
    lines = report.state_matched_tables([grid]).splitlines()
    shift = values["drq_dsr-joint"][:, 3]
    assert f"| {REACHER} | drq_dsr-joint | 3 | 10K frames (2.5K agent steps) | 256 (probe) | {mean_se(shift)} |" in (
        "\n".join(lines)
    )
    pairs = {tuple(line.split(" | ")[1:3]) for line in lines if " | 3 vs 3 | " in line}
    assert pairs == {("drq_dsr", "drq"), ("drq_dsr-joint", "drq"), ("drq_dsr-joint", "drq_dsr")}
    row = next(line for line in lines if "| drq_dsr-joint | drq_dsr | 3 vs 3 |" in line and "shift.train_test" in line)
    difference = shift.mean() - values["drq_dsr"][:, 3].mean()
    assert f"| {difference:+.3f} [" in row and row.endswith("| drq_dsr better |")  # joint's shift is 0.2 higher
