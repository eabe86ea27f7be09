"""The algorithms on the project's real environments, at tiny budgets: real MuJoCo rendering, real highway-env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import envs  # noqa: F401  (registers the IDs)
from sb3_dsr import DrQ, DrQDSR

th.set_num_threads(1)

TINY = dict(
    buffer_size=1000,
    batch_size=8,
    learning_starts=100,
    policy_kwargs=dict(net_arch=[64, 64], encoder_kwargs=dict(n_filters=8)),
)


@pytest.mark.slow
def test_drq_trains_and_predicts_on_distracting_dmc_reacher():
    env = gym.make("DistractingDMC-reacher-easy-v0")
    model = DrQ("CnnPolicy", env, seed=0, **TINY)
    model.learn(300)
    assert model.num_timesteps == 300 and model._n_updates == 200
    assert model.replay_buffer.observation_space.shape == (9, 84, 84)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])


@pytest.mark.slow
def test_drq_dsr_trains_and_predicts_on_driving_distracted():
    env = gym.make("DrivingDistracted-v0", distractions="train", max_episode_steps=60)
    model = DrQDSR("CnnPolicy", env, seed=0, **{**TINY, "learning_starts": 60})
    model.learn(120)
    assert model.observation_space.shape == (9, 84, 252)
    assert model._n_updates == 60
    assert np.isfinite(model.logger.name_to_value["train/dsr_total"])
    obs, _ = env.reset(seed=1)
    assert env.action_space.contains(model.predict(obs)[0])
