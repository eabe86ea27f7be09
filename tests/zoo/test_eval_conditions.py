"""Evaluation conditions: parsing ``eval_conditions``, the built-in DistractingDMC conditions (same reset seed: same
physics, different frames), seeded evaluations whose columns are the episodes of their reset seeds, the condition
files and their round trip through a checkpoint's state, and the experiment manager's reading of the YAML extra."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env

import envs  # noqa: F401  (registers the environment IDs)
from sb3_dsr.zoo.callbacks import AtomicEvalCallback, ConditionEvaluation
from sb3_dsr.zoo.conditions import (
    DEFAULT_EVAL_SEED,
    DMC_CONDITIONS,
    EvalCondition,
    layered_kwargs,
    parse_eval_conditions,
    reset_seeds,
)
from sb3_dsr.zoo.experiment import DSRExperimentManager

th.set_num_threads(1)
WALKER = "DistractingDMC-walker-walk-v0"
#: The evaluation env of the gen grid's runs (the test videos), at a small frame size.
EVAL_KWARGS = dict(action_repeat=2, size=32, distraction="hard", protocol="paper", videos="test")


# ------------------------------------------------------------------------------------------------- parsing
def test_conditions_parse_from_shorthand_and_full_form_in_order():
    shorthand = parse_eval_conditions({"train": 10, "clean": 5, "dcs_hard": 5}, WALKER, 10)
    assert [(c.name, c.n_eval_episodes) for c in shorthand] == [("train", 10), ("clean", 5), ("dcs_hard", 5)]
    assert [c.env_kwargs for c in shorthand] == [DMC_CONDITIONS[n] for n in ("train", "clean", "dcs_hard")]
    assert shorthand[1].file_name == "evaluations_clean.npz"
    full = parse_eval_conditions(
        {"dark": {"kwargs": {"distraction": None, "shadows": False}}, "train": {"n_eval_episodes": 3}}, WALKER, 7
    )
    assert full == (
        EvalCondition("dark", {"distraction": None, "shadows": False}, 7),  # the run's episodes by default
        EvalCondition("train", {"videos": "train"}, 3),  # a built-in's kwargs when none are given
    )
    assert parse_eval_conditions(None, WALKER, 10) == () == parse_eval_conditions({}, WALKER, 10)
    assert layered_kwargs(EVAL_KWARGS, shorthand[0]) == {**EVAL_KWARGS, "videos": "train"}
    assert reset_seeds(100, 3) == [100, 101, 102]


@pytest.mark.parametrize(
    "value, env_id, message",
    [
        ({"test": 10}, WALKER, "'test' is rl-zoo3's own evaluation"),
        ({"Train": 10}, WALKER, "not a condition name"),
        ({"train": 0}, WALKER, "positive int"),
        ({"train": {"episodes": 3}}, WALKER, "has only 'kwargs'"),
        ({"foggy": 5}, WALKER, "no 'foggy'"),
        ({"foggy": {"n_eval_episodes": 5}}, WALKER, "no built-in condition"),
        ({"train": 10}, "DrivingDistracted-v0", "they are DistractingDMC's"),
        ("train", WALKER, "not a mapping"),
    ],
)
def test_a_badly_written_condition_is_refused_with_the_fix(value, env_id, message):
    with pytest.raises(ValueError, match=message):
        parse_eval_conditions(value, env_id, 10)


def test_the_manager_reads_eval_conditions_from_params_and_keeps_them_from_the_model(tmp_path):
    def manager(**hyperparams: Any) -> DSRExperimentManager:
        return DSRExperimentManager(
            argparse.Namespace(algo="drq"), "drq", WALKER, str(tmp_path), hyperparams=hyperparams
        )  # as -params key:value

    given = manager(eval_conditions={"train": 10, "clean": 5})
    model_kwargs, saved = given.read_hyperparameters()
    assert "eval_conditions" not in model_kwargs and "eval_seed" not in model_kwargs
    assert saved["eval_conditions"] == {"train": 10, "clean": 5}  # config.yml records it
    assert [c.name for c in given.sb3_dsr.eval_conditions] == ["train", "clean"]
    assert given.sb3_dsr.eval_seed == DEFAULT_EVAL_SEED  # conditions pair their episodes
    seeded = manager(eval_seed=7)  # paired seeds for the test env alone
    seeded.read_hyperparameters()
    assert (seeded.sb3_dsr.eval_conditions, seeded.sb3_dsr.eval_seed) == ((), 7)
    plain = manager()
    plain.read_hyperparameters()
    assert (plain.sb3_dsr.eval_conditions, plain.sb3_dsr.eval_seed) == ((), None)  # rl-zoo3's evaluation
    with pytest.raises(ValueError, match="eval_seed"):
        manager(eval_seed=-1).read_hyperparameters()


# ---------------------------------------------------------------------------------- DistractingDMC conditions
def _episode(env: gym.Env, seed: int, actions: np.ndarray) -> tuple[list[np.ndarray], list[float], np.ndarray]:
    obs, _ = env.reset(seed=seed)
    frames, rewards, states = [obs], [], []
    physics = env.unwrapped.physics
    states.append(np.concatenate([physics.data.qpos, physics.data.qvel]))
    for action in actions:
        obs, reward, *_ = env.step(action)
        frames.append(obs)
        rewards.append(reward)
        states.append(np.concatenate([physics.data.qpos, physics.data.qvel]))
    return frames, rewards, np.array(states)


def test_the_same_reset_seed_gives_the_same_physics_and_different_frames_under_every_condition():
    conditions = {"test": {}, **{name: kwargs for name, kwargs in DMC_CONDITIONS.items()}}
    made = {name: gym.make(WALKER, **{**EVAL_KWARGS, **kwargs}) for name, kwargs in conditions.items()}
    actions = np.random.default_rng(0).uniform(-1, 1, size=(12, *made["test"].action_space.shape))
    try:
        episodes = {name: _episode(env, 11, actions) for name, env in made.items()}
        _, reference_rewards, reference_states = episodes["test"]
        for name, (_, rewards, states) in episodes.items():
            np.testing.assert_array_equal(states, reference_states, err_msg=name)  # qpos, qvel at every step
            assert rewards == reference_rewards, name
        for first in conditions:
            for second in conditions:
                if first < second:
                    a, b = episodes[first][0], episodes[second][0]
                    changed = np.mean([np.mean(x != y) for x, y in zip(a, b, strict=True)])
                    assert changed > 0.2, f"{first} and {second} show the same frames ({changed:.1%} differ)"
        # The frames follow the seed too (so a condition is the same episode in every run), and another seed is
        # another episode: the checks above compare like with like.
        again, _, _ = _episode(made["dcs_hard"], 11, actions)
        assert all(np.array_equal(x, y) for x, y in zip(again, episodes["dcs_hard"][0], strict=True))
        _, _, other_states = _episode(made["test"], 12, actions)
        assert not np.allclose(other_states[0], reference_states[0])
    finally:
        for env in made.values():
            env.close()


# ------------------------------------------------------------------------------------ seeded evaluations
class SeedLengthEnv(gym.Env):
    """Episodes whose length (2 to 6 steps) is drawn from the reset seed; reward ``1 + bonus`` per step, so an
    episode's return says which seed started it, and episodes of one evaluation end at different steps."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def __init__(self, bonus: float = 0.0) -> None:
        self.bonus = bonus
        self._left = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._left = int(self.np_random.integers(2, 7))
        return np.zeros(2, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._left -= 1
        return np.zeros(2, np.float32), 1.0 + self.bonus, False, self._left == 0, {}


def expected_episode(seed: int, bonus: float = 0.0) -> tuple[float, int]:
    """Return and length of the episode ``reset(seed=seed)`` starts, by running it alone."""
    env = SeedLengthEnv(bonus)
    env.reset(seed=seed)
    total, steps, done = 0.0, 0, False
    while not done:
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        total, steps, done = total + reward, steps + 1, terminated or truncated
    return total, steps


def seeded_callback(log_dir: Path, seed: int = 40) -> AtomicEvalCallback:
    test_env = make_vec_env(SeedLengthEnv, n_envs=4, seed=0)
    shifted = make_vec_env(SeedLengthEnv, n_envs=3, seed=0, env_kwargs={"bonus": 1.0})
    condition = ConditionEvaluation("shifted", shifted, 3, str(log_dir / "evaluations_shifted.npz"))
    return AtomicEvalCallback(
        test_env, n_eval_episodes=4, eval_freq=5, log_path=str(log_dir), reset_seed=seed, conditions=[condition]
    )


def test_seeded_evaluations_put_episode_i_of_every_condition_in_column_i_and_round_trip(tmp_path):
    callback = seeded_callback(tmp_path)
    model = SAC("MlpPolicy", SeedLengthEnv(), learning_starts=100, policy_kwargs=dict(net_arch=[8]), seed=0)
    model.learn(10, callback=callback)
    lengths = [expected_episode(40 + i)[1] for i in range(4)]
    assert len(set(lengths)) > 1  # the episodes end at different steps, so completion order is not env order
    with np.load(tmp_path / "evaluations.npz") as test, np.load(tmp_path / "evaluations_shifted.npz") as shifted:
        assert list(test["timesteps"]) == list(shifted["timesteps"]) == [5, 10]
        for row in range(2):  # the same episodes at every evaluation point
            np.testing.assert_array_equal(test["reset_seeds"][row], [40, 41, 42, 43])
            np.testing.assert_array_equal(shifted["reset_seeds"][row], [40, 41, 42])
            np.testing.assert_array_equal(test["ep_lengths"][row], lengths)
            np.testing.assert_allclose(test["results"][row], [expected_episode(40 + i)[0] for i in range(4)])
            np.testing.assert_allclose(shifted["results"][row], [expected_episode(40 + i, 1.0)[0] for i in range(3)])
            np.testing.assert_array_equal(shifted["ep_lengths"][row], lengths[:3])  # same seed, same episode
    files = {}
    for path in tmp_path.glob("*.npz"):
        with np.load(path) as logged:
            files[path.name] = {key: logged[key].copy() for key in logged.files}
    assert not [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name]  # atomic writes leave nothing behind
    # A checkpoint's state (plain JSON) restores both histories and rewrites both files.
    state = json.loads(json.dumps(callback.state_dict()))
    restored = seeded_callback(tmp_path / "restored")
    restored.load_state_dict(state)
    for name, arrays in files.items():
        with np.load(tmp_path / "restored" / name) as logged:
            assert sorted(logged.files) == sorted(arrays)
            for key, value in arrays.items():
                np.testing.assert_array_equal(logged[key], value)
    # A history from before the conditions existed starts them empty (and removes a stale file).
    restored.load_state_dict({key: value for key, value in state.items() if key != "conditions"})
    assert not (tmp_path / "restored" / "evaluations_shifted.npz").exists()
    assert (tmp_path / "restored" / "evaluations.npz").exists()


def test_a_seeded_evaluation_needs_one_env_per_episode_and_conditions_need_seeds(tmp_path):
    env = make_vec_env(SeedLengthEnv, n_envs=2, seed=0)
    with pytest.raises(ValueError, match="--n-eval-envs 5"):
        AtomicEvalCallback(env, n_eval_episodes=5, reset_seed=0)
    with pytest.raises(ValueError, match="n_envs=3"):
        ConditionEvaluation("train", env, 3)
    condition = ConditionEvaluation("train", env, 2)
    with pytest.raises(ValueError, match="needs reset_seed"):
        AtomicEvalCallback(make_vec_env(SeedLengthEnv, n_envs=2), n_eval_episodes=2, conditions=[condition])


# ---------------------------------------------------------------------------------------------------- report
def _write_conditions(
    folder: Path, seed: int, algo: str, returns: dict[str, np.ndarray], seeds_offset: int = 0
) -> None:
    """A results folder with ``evaluations.npz`` (test) and ``evaluations_<name>.npz`` for the other conditions."""
    folder.mkdir(parents=True)
    timesteps = [5000, 10000, 15000, 20000]
    for name, values in returns.items():
        file = folder / ("evaluations.npz" if name == "test" else f"evaluations_{name}.npz")
        seeds = np.tile(DEFAULT_EVAL_SEED + seeds_offset * (name == "clean") + np.arange(values.shape[1]), (4, 1))
        np.savez(file, timesteps=timesteps, results=values, ep_lengths=np.full(values.shape, 500), reset_seeds=seeds)
    run = {"algo": algo, "env": WALKER, "seed": seed, "env_kwargs": {"action_repeat": 2}}
    run["eval_conditions"] = [{"name": n} for n in ("train", "clean", "dcs_hard")]
    (folder / "sb3_dsr_run.json").write_text(json.dumps(run))


def test_report_shows_each_condition_the_ratio_and_the_cost_paired_by_seed_and_flags_what_is_missing(tmp_path):
    from sb3_dsr.experiments import report

    rng = np.random.default_rng(3)
    episodes = {"train": 4, "test": 4, "clean": 2, "dcs_hard": 2}
    truth = {}
    for seed in range(3):
        returns = {name: rng.uniform(100, 900, size=(4, n)) for name, n in episodes.items()}
        truth[seed] = returns
        _write_conditions(tmp_path / "drq" / WALKER / f"seed_{seed}", seed, "drq", returns)
    # drq_dsr seed 0 lacks its clean file; seed 1 was reset with other seeds under clean.
    for seed in range(2):
        returns = {name: rng.uniform(100, 900, size=(4, n)) for name, n in episodes.items()}
        if seed == 0:
            returns.pop("clean")
        _write_conditions(tmp_path / "drq_dsr" / WALKER / f"seed_{seed}", seed, "drq_dsr", returns, seeds_offset=seed)
    text = report.conditions_tables(report.find_runs([tmp_path]))  # as write_report does

    def se(values: list[float]) -> float:
        return float(np.std(values, ddof=1) / np.sqrt(len(values)))

    lines = text.splitlines()
    for name in episodes:
        final = [truth[s][name][-1].mean() for s in range(3)]
        last = [truth[s][name][-3:].mean() for s in range(3)]
        row = f"| {WALKER} | drq | {name} | 3 | {np.mean(final):.1f} ± {se(final):.1f} | {np.mean(last):.1f} ± {se(last):.1f} |"
        assert row in lines, row
    # Paired per seed: test / train over all 4 episodes; clean − train over the 2 episodes both ran.
    ratio_final = [truth[s]["test"][-1].mean() / truth[s]["train"][-1].mean() for s in range(3)]
    ratio_last = [truth[s]["test"][-3:].mean() / truth[s]["train"][-3:].mean() for s in range(3)]
    cost_final = [truth[s]["clean"][-1].mean() - truth[s]["train"][-1, :2].mean() for s in range(3)]
    cost_last = [truth[s]["clean"][-3:].mean() - truth[s]["train"][-3:, :2].mean() for s in range(3)]
    cells = [f"{np.mean(v):.3f} ± {se(v):.3f}" for v in (ratio_final, ratio_last)]
    cells += [f"{np.mean(v):.1f} ± {se(v):.1f}" for v in (cost_final, cost_last)]
    assert f"| {WALKER} | drq | 3 | " + " | ".join(cells) + " |" in lines
    # What is missing or unpaired is said, not dropped in silence.
    assert f"| {WALKER} | drq_dsr | clean | 1 |" in text
    missing = [line for line in lines if line.startswith("- missing: ")]
    assert len(missing) == 1 and "drq_dsr" in missing[0] and "seed 0" in missing[0]
    assert missing[0].endswith(": evaluations_clean.npz")
    unpaired = [line for line in lines if line.startswith("- not paired by reset seed: ")]
    assert len(unpaired) == 1 and "seed 1" in unpaired[0] and "clean (reset seeds differ from train's)" in unpaired[0]
    # Runs without any condition (the mini grid's) get no section.
    plain = tmp_path / "plain" / "drq" / WALKER / "seed_0"
    plain.mkdir(parents=True)
    np.savez(plain / "evaluations.npz", timesteps=[5000], results=[[1.0]], ep_lengths=[[500]])
    (plain / "sb3_dsr_run.json").write_text(json.dumps({"algo": "drq", "env": WALKER, "seed": 0}))
    assert report.conditions_tables(report.find_runs([tmp_path / "plain"])) is None


def test_the_end_of_run_summary_gives_each_conditions_last_evaluation(tmp_path):
    import io

    from sb3_dsr.zoo.summary import summarize_run

    rng = np.random.default_rng(0)
    run = {"algo": "drq", "env": "DistractingDMC-reacher-easy-v0", "n_timesteps": 400, "env_kwargs": {}}
    (tmp_path / "sb3_dsr_run.json").write_text(json.dumps(run | {"eval_env_kwargs": {"videos": "test"}}))
    expected = {}
    for name, episodes in (("", 4), ("_train", 4), ("_dcs_hard", 2)):
        results = rng.uniform(0, 500, size=(2, episodes))
        np.savez(tmp_path / f"evaluations{name}.npz", timesteps=np.array([200, 400]), results=results)
        expected[name] = results[-1]
    out = io.StringIO()
    summary = summarize_run(tmp_path, video_steps=0, out=out)
    lines = out.getvalue().splitlines()
    assert set(summary.conditions) == {"train", "dcs_hard"}  # evaluations.npz is the test env's own line
    for name, last in expected.items():
        if name:
            condition = name.removeprefix("_")
            line = f"  {condition}: {last.mean():.1f} ± {last.std():.1f} over {len(last)} episodes (step 400; "
            assert any(text.startswith(line) for text in lines), (line, lines)
    test = expected[""]
    assert f"  last evaluation (step 400): {test.mean():.1f} ± {test.std():.1f} (std over episodes)" in lines
