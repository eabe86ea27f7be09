"""rl-zoo3's other tools with sb3-dsr's algorithms: ``-optimize`` (our Optuna samplers) and the plot scripts.

The tests run the real commands at tiny budgets on DistractingDMC-reacher-easy-v0 at 48x48 without shadows, with
action repeat 8 (125-step episodes): one ``-optimize`` study of two trials per algorithm, whose trials take a few
gradient steps each (``learning_starts`` just under the budget; drq_dsr's as a child process, the other four
through rl-zoo3's ``train()`` in the test's process), and one tiny training run that ``plot_train``
and ``all_plots`` draw. ``make test-zoo-oldest`` runs this file again under the oldest rl-zoo3 setup.cfg allows.
"""

from __future__ import annotations

import inspect
import math
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest

import envs  # noqa: F401  (registers the IDs)
from sb3_dsr import DSRConfig
from sb3_dsr.zoo import ALGORITHMS
from sb3_dsr.zoo.samplers import CONVERTERS, SAMPLERS, SEARCH_SPACE, SEQ_LEN_MAX, SPACES, search_context
from tests.subprocesses import TINY_DMC_ENV, TINY_NET, child_env, finish, start, zoo_train_here

ENV_ID = "DistractingDMC-reacher-easy-v0"
EPISODE_STEPS = 1000 // 8
N_STEPS = 300
TINY_ENV = ["--env-kwargs", *TINY_DMC_ENV, "--eval-episodes", "1", "--num-threads", "1"]


def run(module: str, *args: str, cwd: Path, timeout: float = 300) -> str:
    return finish(start(module, *args, cwd=cwd, MPLBACKEND="Agg"), timeout=timeout)


def params_of(algo: str) -> dict[str, object]:
    return {param.name: param for part in SPACES[algo] for param in SEARCH_SPACE[part]}


# ------------------------------------------------------------------------------------------------ samplers
def test_the_hook_registers_a_sampler_and_a_converter_per_algorithm_beside_rl_zoo3s_own():
    import rl_zoo3.hyperparams_opt as opt

    assert set(SPACES) == set(ALGORITHMS)
    for name in ALGORITHMS:
        assert opt.HYPERPARAMS_SAMPLER[name] is SAMPLERS[name]
        assert opt.HYPERPARAMS_CONVERTER[name] is CONVERTERS[name]
        # rl-zoo3 calls sampler(trial, n_actions, n_envs, additional_args), as it calls sample_sac_params.
        assert list(inspect.signature(SAMPLERS[name]).parameters) == list(
            inspect.signature(opt.sample_sac_params).parameters
        )
    assert opt.HYPERPARAMS_SAMPLER["sac"] is opt.sample_sac_params  # rl-zoo3's own are untouched


@pytest.mark.parametrize("algo", sorted(SPACES))
def test_sampled_values_convert_back_from_the_trial_and_stay_in_the_search_space(algo):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1), direction="maximize")
    space = params_of(algo)
    for _ in range(20):
        trial = study.ask()
        with search_context(episode_steps=4, dsr_kwargs={"preset": "reference", "n_freqs": 20}):
            sampled = SAMPLERS[algo](trial, 6, 1, {"using_her_replay_buffer": False, "her_kwargs": {}})
            # rl-zoo3's --trial-id path: the finished trial's params give the same hyperparameters back.
            assert CONVERTERS[algo](trial.params) == sampled
        study.tell(trial, 0.0)
        assert set(trial.params) == set(space)
        assert sampled["gamma"] == pytest.approx(1 - trial.params["one_minus_gamma"])
        assert sampled["batch_size"] in (32, 64, 128) and sampled["gradient_steps"] == sampled["train_freq"]
        assert float(sampled["ent_coef"].removeprefix("auto_")) == trial.params["init_temperature"]
        for name, value in trial.params.items():
            param = space[name]
            if param.kind == "categorical":
                assert value in param.choices
            else:
                assert param.low <= value <= param.high
        if algo == "drq_dsr":
            dsr = sampled["dsr_kwargs"]
            assert dsr["preset"] == "reference" and 2 <= dsr["seq_len"] <= 4  # the YAML's preset, T within episodes
            assert DSRConfig.coerce(dsr).seq_len == dsr["seq_len"]  # a valid configuration
        else:
            assert "dsr_kwargs" not in sampled


def test_docs_list_the_search_space_as_the_samplers_sample_it():
    text = (Path(__file__).resolve().parents[2] / "docs" / "experiments.md").read_text()
    for part, params in SEARCH_SPACE.items():
        row = "; ".join(f"`{param.name}` {param.describe()}" for param in params)
        assert f" | {row} |" in text, f"docs/experiments.md lacks the {part} row of the search space: {row}"


def test_dsr_sequence_length_is_capped_by_the_table_and_refused_for_one_step_episodes():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    seen = set()
    for _ in range(30):
        trial = study.ask()
        with search_context(episode_steps=None):
            seen.add(SAMPLERS["drq_dsr"](trial, 1, 1, {})["dsr_kwargs"]["seq_len"])
        study.tell(trial, 0.0)
    assert seen == set(range(2, SEQ_LEN_MAX + 1))
    with search_context(episode_steps=1), pytest.raises(ValueError, match="seq_len"):
        SAMPLERS["drq_dsr"](optuna.create_study().ask(), 1, 1, {})


# ------------------------------------------------------------------------------------------------ -optimize
@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(SPACES))
def test_optimize_runs_two_trials_and_writes_rl_zoo3s_study_report(algo, tmp_path, monkeypatch, capsys):
    """``python -m rl_zoo3.train -optimize`` for drq_dsr as typed; the other four run rl-zoo3's ``train()`` in this
    process with the same command line (the same code from the hook's patches on, without a child's imports)."""
    args = ["--algo", algo, "--env", ENV_ID, "-optimize", "--n-trials", "2", "--n-timesteps", str(N_STEPS)]
    args += ["--n-jobs", "1", "--seed", "0", "-f", "logs", "--no-optim-plots", *TINY_ENV]
    args += ["-params", f"learning_starts:{N_STEPS - 10}", TINY_NET]  # ten gradient steps per trial
    if algo == "drq_dsr":
        output = run("rl_zoo3.train", *args, cwd=tmp_path)
    else:
        zoo_train_here(*args, cwd=tmp_path, monkeypatch=monkeypatch)
        output = capsys.readouterr().out
    assert "Number of finished trials:  2" in output
    reports = sorted((tmp_path / "logs" / algo).glob(f"report_{ENV_ID}_2-trials-{N_STEPS}-tpe-median_*"))
    assert [path.suffix for path in reports] == [".csv", ".pkl"], reports
    table = pd.read_csv(reports[0])
    assert list(table["state"]) == ["COMPLETE", "COMPLETE"] and table["value"].notna().all()
    assert {column.removeprefix("params_") for column in table if column.startswith("params_")} == set(params_of(algo))
    assert (table["user_attrs_episode_steps"] == EPISODE_STEPS).all()
    with open(reports[1], "rb") as file:
        study = pickle.load(file)
    assert len(study.trials) == 2 and study.best_value == table["value"].max()
    if algo == "drq_dsr":
        assert (table["params_seq_len"] <= min(SEQ_LEN_MAX, EPISODE_STEPS)).all()


# ------------------------------------------------------------------------------------------------ plots
def test_rl_zoo3_plots_imports_in_a_fresh_interpreter():
    done = subprocess.run(
        [sys.executable, "-c", "import rl_zoo3.plots"], env=child_env(MPLBACKEND="Agg"), capture_output=True
    )
    assert done.returncode == 0, done.stderr.decode()[-3000:]


@pytest.mark.slow
def test_plot_train_and_all_plots_draw_a_tiny_finished_run(tmp_path, monkeypatch):
    """A tiny drq run through ``python -m rl_zoo3.train`` (two episodes, two evaluations of two), then its plots."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    from rl_zoo3.plots import plot_train
    from stable_baselines3.common.monitor import load_results

    args = ["--algo", "drq", "--env", ENV_ID, "-n", str(N_STEPS), "--seed", "1", "-f", "logs", *TINY_ENV]
    # all_plots needs two evaluations, and more than one episode in the last (it averages each run's episodes).
    args += [
        "--eval-freq",
        "150",
        "--eval-episodes",
        "2",
        "-params",
        "batch_size:16",
        f"learning_starts:{N_STEPS - 10}",
        TINY_NET,
    ]
    run("rl_zoo3.train", *args, cwd=tmp_path)
    logs = tmp_path / "logs"
    run_dir = logs / "drq" / f"{ENV_ID}_1"

    # plot_train: the training episodes' returns (the monitor files); -w, the rolling window, at most the episodes.
    rewards = load_results(str(run_dir))["r"].to_numpy()
    assert len(rewards) == N_STEPS // EPISODE_STEPS
    plt.close("all")
    monkeypatch.setattr(sys, "argv", ["plot_train", "-a", "drq", "-e", ENV_ID, "-f", str(logs), "-w", "1"])
    plot_train()
    figure = plt.figure("Training Episodic Reward")
    (line,) = figure.axes[0].get_lines()
    assert line.get_label() == run_dir.name
    np.testing.assert_allclose(line.get_ydata(), rewards)
    figure.savefig(tmp_path / "plot_train.png")
    assert (tmp_path / "plot_train.png").stat().st_size > 10_000
    plt.close("all")

    # all_plots: the evaluations (evaluations.npz) as a curve, a pickle and a Markdown table.
    evaluations = np.load(run_dir / "evaluations.npz")
    out = tmp_path / "all_plots"
    output = run(
        "rl_zoo3.plots.all_plots",
        "-a",
        "drq",
        "-e",
        ENV_ID,
        "-f",
        str(logs),
        "--no-display",
        "-o",
        str(out),
        cwd=tmp_path,
    )
    with open(f"{out}.pkl", "rb") as file:
        curve = pickle.load(file)[ENV_ID][f"DRQ-{logs}"]
    np.testing.assert_array_equal(curve["timesteps"], [150, 300])
    np.testing.assert_allclose(curve["mean"], evaluations["results"].mean(axis=1))
    last = evaluations["results"][-1].mean()
    assert math.isfinite(last) and f"{last:.0f} +/- 0" in output and ENV_ID in output  # the table's row
