"""Stable-Baselines3's own tests, run against the package's algorithms on a small pixel env.

The tests below are SB3 2.9's ``tests/test_save_load.py``, ``test_run.py``, ``test_predict.py``,
``test_deterministic.py``, ``test_train_eval_mode.py``, ``test_callbacks.py``, the ``truncate_last_traj``
cases of ``test_her.py``, and sb3-contrib's ``set_parameters``/``exact_match`` case of its
``tests/test_save_load.py``. Each keeps SB3's name and assertions and is parametrised over
:data:`ALGORITHMS`, the one list of the package's algorithms (what an algorithm needs that the others do not
lives in its :class:`AlgorithmSpec` row): all of them for the tests of what CURL, PAD and SVEA change
(``every_algorithm``), DrQDSR and DrQ for the others (:data:`FULL_SUITE`). Every test is marked with how it
relates to SB3's:

- ``sb3_adapted``: SB3's steps and assertions as written; the environment is ``PixelPointMassEnv`` at 16x16
  (SB3's ``FakeImageEnv`` where SB3 used it), budgets are tiny, and SB3 names with a counterpart here are
  translated (``features_extractor_kwargs=dict(features_dim=...)`` -> ``features_dim=...``, "MlpPolicy" ->
  "CnnPolicy"). A comment names any other change.
- ``sb3_equivalent``: an SB3 step cannot apply by design (the frame-once ``SequenceReplayBuffer`` has no
  ``.observations`` array and needs no trajectory truncation, the actor reads latents, gSDE is refused): it is
  replaced by the step that checks the same property here, and the docstring says which.
- skipped with the reason in the marker: SB3 cases that cannot apply (vector observations, gSDE).

Not ported, because they test other algorithms' own features: test_save_load_q_net,
test_save_load_no_target_params and test_dqn_epsilon_greedy (DQN), test_deterministic_pg (TD3/DDPG), test_a2c,
test_ppo, test_dqn, test_advantage_normalization, test_warn_dqn_multi_env, test_ppo_warnings, and the DQN, TD3,
A2C and PPO cases of test_train_eval_mode.py; nor test_open_file and test_open_file_str_pathlib, which test
SB3's ``open_path`` and involve no algorithm. Tests written for one SB3 algorithm (PPO, A2C, DQN) that check a
behaviour every algorithm has are ported. SB3 cases that return early for SAC (CartPole) are left out.
The last section tests the five defects of issue 15 and the refusal of SAC arguments that cannot work.
"""

from __future__ import annotations

import base64
import json
import os
import pathlib
import tempfile
import warnings
import zipfile
from collections import OrderedDict
from copy import deepcopy
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    EveryNTimesteps,
    LogEveryNTimesteps,
    StopTrainingOnMaxEpisodes,
    StopTrainingOnNoModelImprovement,
    StopTrainingOnRewardThreshold,
)
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, get_device
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from torch import nn

from sb3_dsr import CURL, PAD, SVEA, DrQ, DrQDSR, DSRConfig
from sb3_dsr.drq.policies import SAC_ONLY_POLICY_KWARGS, DrQActor, PixelEncoder
from tests.toy_env import PixelPointMassEnv

th.set_num_threads(1)

IMAGE_SIZE = 16
EPISODE_STEPS = 20  # so the most a return can be is 20 (per-step reward in [0, 1])
DOCS_PAGE = pathlib.Path(__file__).resolve().parents[2] / "docs" / "coming-from-sac.md"


@dataclass(frozen=True)
class AlgorithmSpec:
    """What the conformance tests need to know about one algorithm of the package.

    :param cls: the algorithm class.
    :param kwargs: constructor arguments it gets in every test, on top of the test's own (tiny networks).
    :param transitions_before_update: transitions per env a gradient step needs (DrQDSR samples windows of
        consecutive transitions and waits for the first full one).
    :param tau_arguments: the EMA rates of the target critic: SAC's ``tau``, and for CURL, PAD and SVEA also
        ``encoder_tau`` (the target encoder's own rate), which is what SAC's ``tau`` means for the encoder.
    """

    cls: type[DrQ]
    kwargs: dict[str, Any] = field(default_factory=dict)
    transitions_before_update: int = 1
    tau_arguments: tuple[str, ...] = ("tau",)

    def taus(self, value: float) -> dict[str, float]:
        """Every EMA rate of the target critic set to ``value`` (SAC's ``tau=value``)."""
        return dict.fromkeys(self.tau_arguments, value)

    def __str__(self) -> str:
        return self.cls.__name__


# The one list of algorithms: a new algorithm is one row here.
ALGORITHMS = [
    AlgorithmSpec(DrQ),
    AlgorithmSpec(
        DrQDSR,
        kwargs=dict(dsr_kwargs=dict(hidden_dim=32, dynamics_hidden_dim=32)),
        transitions_before_update=DSRConfig().window_length,
    ),
    AlgorithmSpec(CURL, tau_arguments=("tau", "encoder_tau")),
    AlgorithmSpec(PAD, kwargs=dict(ss_net_arch=[16]), tau_arguments=("tau", "encoder_tau")),
    AlgorithmSpec(SVEA, tau_arguments=("tau", "encoder_tau")),
]

# A small encoder, MLPs and minibatch for speed (where SB3's test sets net_arch, its value is used).
TINY_POLICY_KWARGS = dict(net_arch=[16], features_dim=16, encoder_kwargs=dict(n_filters=8))
TINY_KWARGS = dict(batch_size=8)


#: The suite runs in full on DrQDSR (which goes through every DrQ code path but DrQ's own update) and on DrQ, the
#: backbone. CURL, PAD and SVEA change DrQ's constructor, networks, update and saved state and nothing else (the
#: env handling, callbacks, buffer and predict are DrQ's): they run the tests marked ``every_algorithm``, of those.
FULL_SUITE = (DrQDSR, DrQ)
every_algorithm = pytest.mark.every_algorithm


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """``algo``: DrQDSR (in ``make test-fast`` too) and, marked slow, the other algorithms the test runs on."""
    if "algo" not in metafunc.fixturenames:
        return
    every = metafunc.definition.get_closest_marker("every_algorithm") is not None
    specs = [spec for spec in ALGORITHMS if every or spec.cls in FULL_SUITE]
    params = [spec if spec.cls is DrQDSR else pytest.param(spec, marks=pytest.mark.slow) for spec in specs]
    metafunc.parametrize("algo", params, ids=str)


def pixel_env(**kwargs: Any) -> PixelPointMassEnv:
    """The small pixel env that replaces Pendulum-v1 / IdentityEnvBox: 9x16x16 uint8, 2-d actions in [-1, 1]."""
    return PixelPointMassEnv(**{"size": IMAGE_SIZE, "episode_steps": EPISODE_STEPS, **kwargs})


def make_model(algo: AlgorithmSpec, env: Any, policy: str = "CnnPolicy", **kwargs: Any) -> DrQ:
    """``algo.cls(policy, env, ...)`` with tiny networks and minibatches, the algorithm's own arguments and
    the test's."""
    policy_kwargs = {**TINY_POLICY_KWARGS, **(kwargs.pop("policy_kwargs", None) or {})}
    if "encoder_class" in policy_kwargs:  # a custom encoder takes its own arguments, not PixelEncoder's
        policy_kwargs.pop("encoder_kwargs")
    return algo.cls(policy, env, **{**TINY_KWARGS, **algo.kwargs, **kwargs}, policy_kwargs=policy_kwargs)


def rand_like(tensor: th.Tensor) -> th.Tensor:
    """sb3-contrib's ``rand_like`` (integer tensors such as BatchNorm's ``num_batches_tracked`` too), with the
    integer draw offset from the current value so that "parameters did change" cannot fail by chance."""
    if th.is_floating_point(tensor):
        return th.rand_like(tensor)
    return tensor + th.randint_like(tensor, low=1, high=10)


class BatchNormDropoutEncoder(BaseFeaturesExtractor):
    """SB3's ``FlattenBatchNormDropoutExtractor`` for pixels: a strided convolution and a projection to
    ``features_dim`` (SB3 flattens vectors), then BatchNorm and Dropout(0.5), so train/eval mode matters.

    :param observation_space: channel-first uint8 images.
    :param features_dim: latent size.
    """

    def __init__(self, observation_space: spaces.Box, features_dim: int = 16) -> None:
        super().__init__(observation_space, features_dim)
        n_channels, height, width = observation_space.shape
        self.conv = nn.Conv2d(n_channels, 8, 3, stride=2)
        with th.no_grad():
            n_flatten = self.conv(th.zeros(1, n_channels, height, width)).numel()
        self.projection = nn.Linear(n_flatten, features_dim)
        self.batch_norm = nn.BatchNorm1d(features_dim)
        self.dropout = nn.Dropout(0.5)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        hidden = th.relu(self.conv(observations.float() / 255.0)).flatten(1)
        return self.dropout(self.batch_norm(self.projection(hidden)))


def rebuilt_observations(replay_buffer: Any, n_transitions: int) -> tuple[np.ndarray, np.ndarray]:
    """All stored (obs, next_obs) of the first ``n_transitions`` rows, per env: (n, n_envs, C, H, W) each.

    The frame-once buffer keeps frames and frame ids instead of SB3's ``.observations``/``.next_observations``
    arrays; these are the stacks it rebuilds from them, as ``sample`` does for training."""
    obs = replay_buffer._gather_stacks(replay_buffer.obs_frame_ids[:n_transitions])
    next_obs = replay_buffer._gather_stacks(replay_buffer.next_obs_frame_ids[:n_transitions])
    return obs, next_obs


def windows_per_segment(segment_lengths: list[int], length: int) -> int:
    """Windows of ``length`` consecutive transitions inside segments that no window may cross."""
    return sum(max(0, n - length + 1) for n in segment_lengths)


sb3_adapted = pytest.mark.sb3_adapted
sb3_equivalent = pytest.mark.sb3_equivalent


# ---------------------------------------------------------------------------------------- test_save_load.py


@sb3_adapted
@pytest.mark.parametrize("encoder", ["pixel_encoder", pytest.param("batch_norm", marks=pytest.mark.slow)])
@every_algorithm
def test_save_load(tmp_path, algo, encoder):
    """SB3's test_save_load; ``encoder="batch_norm"`` is sb3-contrib's case (integer tensors in the state dict,
    hence its ``rand_like``): get/set_parameters with exact_match, save, load on every device, learn again."""
    env = DummyVecEnv([pixel_env])
    kwargs = {"learning_rate": 1e-3}
    policy_kwargs = dict(net_arch=[16])
    if encoder == "batch_norm":
        policy_kwargs["encoder_class"] = BatchNormDropoutEncoder

    # create model (learning_starts and the buffer shrunk for the budget)
    model = make_model(
        algo, env, policy_kwargs=policy_kwargs, verbose=1, learning_starts=100, buffer_size=500, **kwargs
    )
    model.learn(total_timesteps=128)

    env.reset()
    observations = np.concatenate([env.step([env.action_space.sample()])[0] for _ in range(10)], axis=0)

    # Get parameters of different objects
    # deepcopy to avoid referencing to tensors we are about to modify
    original_params = deepcopy(model.get_parameters())

    # Test different error cases of set_parameters.
    # Test that invalid object names throw errors
    invalid_object_params = deepcopy(original_params)
    invalid_object_params["I_should_not_be_a_valid_object"] = "and_I_am_an_invalid_tensor"
    with pytest.raises(ValueError):
        model.set_parameters(invalid_object_params, exact_match=True)
    with pytest.raises(ValueError):
        model.set_parameters(invalid_object_params, exact_match=False)

    # Test that exact_match catches when something was missed.
    missing_object_params = {k: v for k, v in list(original_params.items())[:-1]}
    with pytest.raises(ValueError):
        model.set_parameters(missing_object_params, exact_match=True)

    # Test that exact_match catches when something inside state-dict
    # is missing but we have exact_match.
    missing_state_dict_tensor_params = {}
    for object_name in original_params:
        object_params = {}
        missing_state_dict_tensor_params[object_name] = object_params
        # Skip last item in state-dict
        for k, v in list(original_params[object_name].items())[:-1]:
            object_params[k] = v
    with pytest.raises(RuntimeError):
        # PyTorch load_state_dict throws RuntimeError if strict but
        # invalid state-dict.
        model.set_parameters(missing_state_dict_tensor_params, exact_match=True)

    # Test that parameters do indeed change.
    random_params = {}
    for object_name, params in original_params.items():
        # Do not randomize optimizer parameters (custom layout)
        if "optim" in object_name:
            random_params[object_name] = params
        else:
            # Again, skip the last item in state-dict
            random_params[object_name] = OrderedDict(
                (param_name, rand_like(param)) for param_name, param in list(params.items())[:-1]
            )

    # Update model parameters with the new random values
    model.set_parameters(random_params, exact_match=False)

    new_params = model.get_parameters()
    # Check that all params except the final item in each state-dict are different.
    for object_name in original_params:
        # Skip optimizers (no valid comparison with just th.allclose)
        if "optim" in object_name:
            continue
        # state-dicts use ordered dictionaries, so key order
        # is guaranteed.
        last_key = list(original_params[object_name].keys())[-1]
        for k in original_params[object_name]:
            if k == last_key:
                # Should be same as before
                assert th.allclose(original_params[object_name][k], new_params[object_name][k]), (
                    "Parameter changed despite not included in the loaded parameters."
                )
            else:
                # Should be different
                assert not th.allclose(original_params[object_name][k], new_params[object_name][k]), (
                    "Parameters did not change as expected."
                )

    params = new_params

    # get selected actions
    selected_actions, _ = model.predict(observations, deterministic=True)

    # Check
    model.save(tmp_path / "test_save.zip")
    del model

    # Check if the model loads as expected for every possible choice of device:
    for device in ["auto", "cpu", "cuda"]:
        model = algo.cls.load(str(tmp_path / "test_save.zip"), env=env, device=device)

        # check if the model was loaded to the correct device
        assert model.device.type == get_device(device).type
        assert model.policy.device.type == get_device(device).type

        # check if params are still the same after load
        new_params = model.get_parameters()

        # Check that all params are the same as before save load procedure now
        for object_name in new_params:
            # Skip optimizers (no valid comparison with just th.allclose)
            if "optim" in object_name:
                continue
            for key in params[object_name]:
                assert new_params[object_name][key].device.type == get_device(device).type
                assert th.allclose(params[object_name][key].to("cpu"), new_params[object_name][key].to("cpu")), (
                    "Model parameters not the same after save and load."
                )

        # check if model still selects the same actions
        new_selected_actions, _ = model.predict(observations, deterministic=True)
        assert np.allclose(selected_actions, new_selected_actions, 1e-4)

        # check if learn still works
        model.learn(total_timesteps=128)

        del model

    # Check that loading after compiling works, see GH#2137
    model = algo.cls.load(tmp_path / "test_save.zip")
    model.policy = th.compile(model.policy)
    model.save(tmp_path / "test_save.zip")
    algo.cls.load(tmp_path / "test_save.zip")

    # clear file from os
    os.remove(tmp_path / "test_save.zip")


@sb3_adapted
def test_set_env(tmp_path, algo):
    """SB3's test_set_env: set_env, n_envs checks, keeping or resetting the timestep count across load."""
    env = DummyVecEnv([pixel_env])
    env2 = DummyVecEnv([pixel_env])
    env3 = pixel_env()
    env4 = DummyVecEnv([pixel_env for _ in range(2)])

    kwargs = dict(learning_starts=50, train_freq=4, buffer_size=500)

    # create model
    model = make_model(algo, env, policy_kwargs=dict(net_arch=[16]), **kwargs)
    # learn
    model.learn(total_timesteps=64)

    # change env
    model.set_env(env2, force_reset=True)
    # Check that last obs was discarded
    assert model._last_obs is None
    # learn again
    model.learn(total_timesteps=64, reset_num_timesteps=True)
    assert model.num_timesteps == 64

    # change env test wrapping
    model.set_env(env3)
    # learn again
    model.learn(total_timesteps=64)

    # num_env must be the same
    with pytest.raises(AssertionError):
        model.set_env(env4)

    # Keep the same env, disable reset
    model.set_env(model.get_env(), force_reset=False)
    assert model._last_obs is not None
    # learn again
    model.learn(total_timesteps=64, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * 64

    current_env = model.get_env()
    model.save(tmp_path / "test_save.zip")
    del model
    # Check that we can keep the number of timesteps after loading
    # Here the env kept its state so we don't have to reset
    model = algo.cls.load(tmp_path / "test_save.zip", env=current_env, force_reset=False)
    assert model._last_obs is not None
    model.learn(total_timesteps=64, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * 64

    del model
    # We are changing the env, the env must reset but we should keep the number of timesteps
    model = algo.cls.load(tmp_path / "test_save.zip", env=env3, force_reset=True)
    assert model._last_obs is None
    model.learn(total_timesteps=64, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * 64

    del model
    # Load the model with a different number of environments
    model = algo.cls.load(tmp_path / "test_save.zip", env=env4)
    model.learn(total_timesteps=64)

    # Clear saved file
    os.remove(tmp_path / "test_save.zip")


@sb3_adapted
@every_algorithm
def test_exclude_include_saved_params(tmp_path, algo):
    """SB3's test_exclude_include_saved_params: save(exclude/include) and load(custom_objects)."""
    env = DummyVecEnv([pixel_env])

    # create model, set verbose as 2, which is not standard
    model = make_model(algo, env, policy_kwargs=dict(net_arch=[16]), verbose=2, buffer_size=500)

    # Check if exclude works
    model.save(tmp_path / "test_save", exclude=["verbose"])
    del model
    model = algo.cls.load(str(tmp_path / "test_save.zip"))
    # check if verbose was not saved
    assert model.verbose != 2

    # set verbose as something different then standard settings
    model.verbose = 2
    # Check if include works
    model.save(tmp_path / "test_save", exclude=["verbose"], include=["verbose"])
    del model
    # Load with custom objects
    custom_objects = dict(learning_rate=2e-5, dummy=1.0)
    model = algo.cls.load(
        str(tmp_path / "test_save.zip"),
        custom_objects=custom_objects,
        print_system_info=True,
    )
    assert model.verbose == 2
    # Check that the custom object was taken into account
    assert model.learning_rate == custom_objects["learning_rate"]
    # Check that only parameters that are here already are replaced
    assert not hasattr(model, "dummy")

    # clear file from os
    os.remove(tmp_path / "test_save.zip")


@sb3_adapted
def test_save_load_pytorch_var(tmp_path, algo):
    """SB3's test_save_load_pytorch_var: the learned (log_ent_coef) and fixed (ent_coef_tensor) temperature."""
    small = dict(buffer_size=500)
    model = make_model(
        algo, pixel_env(), learning_starts=10, seed=3, policy_kwargs=dict(net_arch=[64], n_critics=1), **small
    )
    model.learn(60)  # SB3: 110
    save_path = str(tmp_path / "sac_pendulum")
    model.save(save_path)
    env = model.get_env()
    log_ent_coef_before = model.log_ent_coef

    del model

    model = algo.cls.load(save_path, env=env)
    assert th.allclose(log_ent_coef_before, model.log_ent_coef)
    model.learn(50)
    log_ent_coef_after = model.log_ent_coef
    # Check that the entropy coefficient is still optimized
    assert not th.allclose(log_ent_coef_before, log_ent_coef_after)

    # With a fixed entropy coef (learning_starts=10 too: DrQ's default 1000 would never train here)
    model = make_model(
        algo,
        pixel_env(),
        seed=3,
        ent_coef=0.01,
        learning_starts=10,
        policy_kwargs=dict(net_arch=[64], n_critics=1),
        **small,
    )
    model.learn(60)  # SB3: 110
    save_path = str(tmp_path / "sac_pendulum")
    model.save(save_path)
    env = model.get_env()
    assert model.log_ent_coef is None
    ent_coef_before = model.ent_coef_tensor

    del model

    model = algo.cls.load(save_path, env=env)
    assert th.allclose(ent_coef_before, model.ent_coef_tensor)
    model.learn(50)
    ent_coef_after = model.ent_coef_tensor
    assert model.log_ent_coef is None
    # Check that the entropy coefficient is still the same
    assert th.allclose(ent_coef_before, ent_coef_after)


@sb3_adapted
def test_save_load_env_cnn(tmp_path, algo):
    """SB3's test_save_load_env_cnn (its TD3 case): a channel-last image env that SB3 wraps in
    VecTransposeImage, saved, loaded with that env and trained again. Two changes: FakeImageEnv's frames are
    independent random images, not a frame stack, so the buffer is told ``frame_stack=1``; and the policy_kwargs
    are not passed again to ``load`` (SAC-like algorithms store ``use_sde`` in them, so SB3's equality check
    refuses the user's dict; TD3 has no gSDE)."""
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=2, discrete=False)
    kwargs = dict(buffer_size=100, learning_starts=50, train_freq=4, replay_buffer_kwargs=dict(frame_stack=1))
    policy_kwargs = dict(net_arch=[32])

    model = make_model(algo, env, policy_kwargs=policy_kwargs, **kwargs).learn(100)
    model.save(tmp_path / "test_save")
    # Test loading with env and continuing training
    model = algo.cls.load(str(tmp_path / "test_save.zip"), env=env, **kwargs).learn(100)
    # clear file from os
    os.remove(tmp_path / "test_save.zip")


@sb3_equivalent
def test_save_load_replay_buffer(tmp_path, algo):
    """SB3's test_save_load_replay_buffer. Equivalent: SB3 compares ``.observations``; the frame-once buffer
    keeps frames and frame ids instead, so the stored frames and the observations it rebuilds for every stored
    transition (``_get_samples``) are compared, and ``extend`` gets the rebuilt observations."""
    path = pathlib.Path(tmp_path / "logs/replay_buffer.pkl")
    path.parent.mkdir(exist_ok=True, parents=True)  # to not raise a warning
    model = make_model(algo, pixel_env(), buffer_size=1000, policy_kwargs=dict(net_arch=[64]), learning_starts=100)
    model.learn(150)
    old_replay_buffer = deepcopy(model.replay_buffer)
    model.save_replay_buffer(path)
    model.replay_buffer = None
    for device in ["cpu", "cuda"]:
        # Manually force device to check that the replay buffer device
        # is correctly updated
        model.device = th.device(device)
        model.load_replay_buffer(path)
        assert model.replay_buffer.device.type == model.device.type

    n_stored = old_replay_buffer.size()
    assert np.array_equal(old_replay_buffer.frames, model.replay_buffer.frames)
    old_obs, old_next_obs = rebuilt_observations(old_replay_buffer, n_stored)
    new_obs, new_next_obs = rebuilt_observations(model.replay_buffer, n_stored)
    assert np.allclose(old_obs, new_obs)
    assert np.allclose(old_next_obs, new_next_obs)
    assert np.allclose(old_replay_buffer.actions, model.replay_buffer.actions)
    assert np.allclose(old_replay_buffer.rewards, model.replay_buffer.rewards)
    assert np.allclose(old_replay_buffer.dones, model.replay_buffer.dones)
    assert np.allclose(old_replay_buffer.timeouts, model.replay_buffer.timeouts)
    infos = [[{"TimeLimit.truncated": truncated}] for truncated in old_replay_buffer.timeouts[:n_stored]]

    # test extending replay buffer
    model.replay_buffer.extend(
        old_obs,
        old_next_obs,
        old_replay_buffer.actions[:n_stored],
        old_replay_buffer.rewards[:n_stored],
        old_replay_buffer.dones[:n_stored],
        infos,
    )
    assert model.replay_buffer.size() == 2 * n_stored
    extended_obs, extended_next_obs = rebuilt_observations(model.replay_buffer, 2 * n_stored)
    assert np.array_equal(extended_obs[n_stored:], old_obs)
    assert np.array_equal(extended_next_obs[n_stored:], old_next_obs)


@sb3_adapted
def test_warn_buffer(recwarn, algo):
    """SB3's test_warn_buffer with optimize_memory_usage=False: several learn() calls warn about nothing."""
    # remove gym warnings
    warnings.filterwarnings(action="ignore", category=DeprecationWarning)
    warnings.filterwarnings(action="ignore", category=UserWarning, module="gym")

    model = make_model(
        algo,
        pixel_env(),
        buffer_size=100,
        optimize_memory_usage=False,
        replay_buffer_kwargs={"handle_timeout_termination": True},
        policy_kwargs=dict(net_arch=[64]),
        learning_starts=30,  # SB3: 10
    )

    model.learn(50)

    model.learn(50, reset_num_timesteps=False)

    # Check that there is no warning
    assert len(recwarn) == 0

    model.learn(50)

    assert len(recwarn) == 0


@sb3_equivalent
def test_warn_buffer_optimize_memory_usage(recwarn, algo):
    """SB3's test_warn_buffer with optimize_memory_usage=True. Equivalent: the argument is refused with its
    alternative (the buffer already stores each frame once); what SB3's warning is about, a new learn() call
    cutting the last trajectory, is handled without loss: the buffer starts a new episode when the env's
    observation does not continue the stored one, and continues it when it does (reset_num_timesteps=False)."""
    with pytest.raises(ValueError, match=r"optimize_memory_usage=True.*optimize_memory_usage=False"):
        make_model(algo, pixel_env(), buffer_size=100, optimize_memory_usage=True)

    model = make_model(algo, pixel_env(), buffer_size=1000, policy_kwargs=dict(net_arch=[64]), learning_starts=40)
    model.learn(50)  # episodes of 20 steps: transitions 40..59 are one episode
    model.learn(45, reset_num_timesteps=False)  # the env is not reset: the episode goes on
    buffer = model.replay_buffer
    assert buffer.episode_ids[50, 0] == buffer.episode_ids[49, 0]
    model.learn(50)  # reset_num_timesteps=True resets the env in the middle of episode 80..99: it ends here
    assert buffer.dones[94, 0] == 0 and buffer.episode_ids[95, 0] == buffer.episode_ids[94, 0] + 1
    assert len(recwarn) == 0


@pytest.mark.skip(reason="MlpPolicy: the algorithms learn from images only; non-image observations are refused")
@pytest.mark.parametrize("use_sde", [False, True])
def test_save_load_policy_mlp(algo, use_sde):
    """SB3's test_save_load_policy with policy_str="MlpPolicy"."""


@pytest.mark.skip(reason="gSDE (use_sde=True) is not supported: the actor is a squashed Gaussian (refused by design)")
def test_save_load_policy_cnn_sde(algo):
    """SB3's test_save_load_policy with policy_str="CnnPolicy", use_sde=True."""


@sb3_equivalent
@every_algorithm
def test_save_load_policy(tmp_path, algo):
    """SB3's test_save_load_policy with CnnPolicy and use_sde=False: policy and actor saved and loaded alone.
    Equivalent: SAC's actor has its own features extractor and reads pixels; this actor reads the critic's
    encoder's latents, so it is given ``policy.encode(observations)`` where SAC's gets ``observations``."""
    kwargs = dict(
        buffer_size=250,
        learning_starts=100,
        policy_kwargs=dict(features_dim=16),
        train_freq=2,
        replay_buffer_kwargs=dict(frame_stack=1),  # FakeImageEnv's frames are not a stack
    )
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=2, discrete=False)
    env = DummyVecEnv([lambda: env])

    # create model
    model = make_model(algo, env, verbose=1, **kwargs)
    model.learn(total_timesteps=128)

    env.reset()
    observations = np.concatenate([env.step([env.action_space.sample()])[0] for _ in range(10)], axis=0)

    policy = model.policy
    policy_class = policy.__class__
    actor = policy.actor
    actor_class = actor.__class__

    # Get dictionary of current parameters
    params = deepcopy(policy.state_dict())

    # Modify all parameters to be random values
    random_params = {param_name: th.rand_like(param) for param_name, param in params.items()}

    # Update model parameters with the new random values
    policy.load_state_dict(random_params)

    new_params = policy.state_dict()
    # Check that all params are different now
    for k in params:
        assert not th.allclose(params[k], new_params[k]), "Parameters did not change as expected."

    params = new_params

    # get selected actions
    selected_actions, _ = policy.predict(observations, deterministic=True)
    # Should also work with the actor only (on the latents it reads)
    latents = policy.encode(observations)
    selected_actions_actor, _ = actor.predict(latents, deterministic=True)

    # Save and load policy
    policy.save(tmp_path / "policy.pkl")
    # Save and load actor
    actor.save(tmp_path / "actor.pkl")

    del policy, actor

    policy = policy_class.load(tmp_path / "policy.pkl")
    actor = actor_class.load(tmp_path / "actor.pkl")

    # check if params are still the same after load
    new_params = policy.state_dict()

    # Check that all params are the same as before save load procedure now
    for key in params:
        assert th.allclose(params[key], new_params[key]), "Policy parameters not the same after save and load."

    # check if model still selects the same actions
    new_selected_actions, _ = policy.predict(observations, deterministic=True)
    assert np.allclose(selected_actions, new_selected_actions, 1e-4)

    new_selected_actions_actor, _ = actor.predict(policy.encode(observations), deterministic=True)
    assert np.allclose(selected_actions_actor, new_selected_actions_actor, 1e-4)
    assert np.allclose(selected_actions_actor, new_selected_actions, 1e-4)

    # clear file from os
    os.remove(tmp_path / "policy.pkl")
    os.remove(tmp_path / "actor.pkl")


@pytest.mark.skip(reason="SB3 marks it expensive: a policy over 2 GB, far outside a CI budget")
def test_save_load_large_model(algo):
    """SB3's test_save_load_large_model."""


@sb3_adapted
def test_load_invalid_object(tmp_path, algo):
    """SB3's test_load_invalid_object (its PPO case): a corrupt learning-rate schedule warns at load, and loads
    quietly with custom_objects. The archive is rewritten with zipfile instead of the ``zip`` command."""
    path = str(tmp_path / "ppo_pendulum.zip")
    make_model(algo, pixel_env(), learning_rate=lambda _: 1.0, buffer_size=100).save(path)

    with zipfile.ZipFile(path, mode="r") as archive:
        json_data = json.loads(archive.read("data").decode())
        members = {name: archive.read(name) for name in archive.namelist()}

    # Intentionally corrupt the data
    serialization = json_data["learning_rate"][":serialized:"]
    base64_object = base64.b64decode(serialization.encode())
    new_bytes = base64_object.replace(b"CodeType", b"CodeTyps")
    base64_encoded = base64.b64encode(new_bytes).decode()
    json_data["learning_rate"][":serialized:"] = base64_encoded
    serialized_data = json.dumps(json_data, indent=4)

    # Replace with the corrupted file
    members["data"] = serialized_data.encode()
    with zipfile.ZipFile(path, mode="w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    with pytest.warns(UserWarning, match=r"custom_objects"):
        algo.cls.load(path)
    # Load with custom object, no warnings
    with warnings.catch_warnings(record=True) as record:
        algo.cls.load(path, custom_objects=dict(learning_rate=lambda _: 1.0))
    assert len(record) == 0


@sb3_adapted
@every_algorithm
def test_target_update_interval(tmp_path, algo):
    """SB3's test_dqn_target_update_interval: the interval survives a reload (and DrQ's actor interval)."""
    env = make_vec_env(pixel_env, n_envs=2)
    model = make_model(algo, env, verbose=1, target_update_interval=100, actor_update_interval=3, buffer_size=100)
    model.save(tmp_path / "dqn_cartpole")
    del model
    model = algo.cls.load(tmp_path / "dqn_cartpole")
    os.remove(tmp_path / "dqn_cartpole.zip")
    assert model.target_update_interval == 100
    assert model.actor_update_interval == 3


# Turn warnings into errors
@sb3_adapted
@pytest.mark.filterwarnings("error")
def test_no_resource_warning(tmp_path, algo):
    """SB3's test_no_resource_warning: save/load by str, Path and open file close what they open (and only that)."""
    small = dict(buffer_size=200, device="cpu")
    make_model(algo, pixel_env(), **small).save(tmp_path / "dqn_cartpole")
    algo.cls.load(tmp_path / "dqn_cartpole", device="cpu")

    make_model(algo, pixel_env(), **small).save(str(tmp_path / "dqn_cartpole"))
    algo.cls.load(str(tmp_path / "dqn_cartpole"), device="cpu")

    # Do the same but in memory, should not close the file
    with tempfile.TemporaryFile() as fp:
        make_model(algo, pixel_env(), **small).save(fp)
        algo.cls.load(fp, device="cpu")
        assert not fp.closed

    # Same but with replay buffer
    model = make_model(algo, pixel_env(), learning_starts=10, **small)
    model.learn(20)  # a filled buffer: the frame-once buffer pickles only what was written
    model.save_replay_buffer(tmp_path / "replay")
    model.load_replay_buffer(tmp_path / "replay")

    model.save_replay_buffer(str(tmp_path / "replay"))
    model.load_replay_buffer(str(tmp_path / "replay"))

    with tempfile.TemporaryFile() as fp:
        model.save_replay_buffer(fp)
        fp.seek(0)
        model.load_replay_buffer(fp)
        assert not fp.closed


@sb3_adapted
def test_cast_lr_schedule(tmp_path, algo):
    """SB3's test_cast_lr_schedule (GH#1900): the learning-rate schedule returns a Python float, after load too."""
    model = make_model(algo, pixel_env(), learning_rate=lambda t: t * np.sin(1.0), buffer_size=100)
    # Note: for recent version of numpy, np.float64 is a subclass of float
    # so we need to use type here
    # assert isinstance(model.lr_schedule(1.0), float)
    assert type(model.lr_schedule(1.0)) is float
    assert np.allclose(model.lr_schedule(0.5), 0.5 * np.sin(1.0))
    model.save(tmp_path / "ppo.zip")
    model = algo.cls.load(tmp_path / "ppo.zip")
    assert type(model.lr_schedule(1.0)) is float
    assert np.allclose(model.lr_schedule(0.5), 0.5 * np.sin(1.0))


@sb3_adapted
def test_save_load_net_arch_none(tmp_path, algo):
    """SB3's test_save_load_net_arch_none (GH#1928): net_arch=None becomes the default architecture."""
    make_model(algo, pixel_env(), policy_kwargs=dict(net_arch=None), buffer_size=100).save(tmp_path / "ppo.zip")
    model = algo.cls.load(tmp_path / "ppo.zip")
    # None has been replaced by the default net arch
    assert model.policy.net_arch is not None
    os.remove(tmp_path / "ppo.zip")


@sb3_equivalent
def test_save_load_backward_compatible(tmp_path, algo):
    """SB3's test_save_load_backward_compatible (GH#2115): a lambda learning rate survives save/load.
    Equivalent: PPO's clip_range lambda has no counterpart; the learning rate is the one schedule here."""
    env = DummyVecEnv([pixel_env])

    model = make_model(algo, env, learning_rate=lambda _: 0.001, learning_starts=50, buffer_size=200)
    model.learn(total_timesteps=100)

    model.save(tmp_path / "test_schedule_safe.zip")

    model = algo.cls.load(tmp_path / "test_schedule_safe.zip", env=env)

    assert model.learning_rate(0) == 0.001
    assert model.learning_rate.__name__ == "<lambda>"
    assert isinstance(model.lr_schedule, FloatSchedule)
    assert model.lr_schedule(0) == 0.001


@sb3_equivalent
def test_save_load_lr_schedule_portable(tmp_path, algo):
    """SB3's test_save_load_clip_range_portable (GH#2115). Equivalent: PPO's default clip_range becomes
    portable schedule classes, not a lambda; here the default (constant) learning rate is that schedule."""
    env = DummyVecEnv([pixel_env])

    model = make_model(algo, env, learning_starts=50, buffer_size=200)
    model.learn(total_timesteps=100)

    # Make sure that classes are used not lambdas by default
    assert isinstance(model.lr_schedule, FloatSchedule)
    assert isinstance(model.lr_schedule.value_schedule, ConstantSchedule)
    assert model.lr_schedule.value_schedule.val == model.learning_rate

    model.save(tmp_path / "test_schedule_safe.zip")

    model = algo.cls.load(tmp_path / "test_schedule_safe.zip", env=env)

    # Check that the model is loaded correctly
    assert isinstance(model.lr_schedule, FloatSchedule)
    assert isinstance(model.lr_schedule.value_schedule, ConstantSchedule)
    assert model.lr_schedule.value_schedule.val == model.learning_rate


# --------------------------------------------------------------------------------------------- test_run.py


@sb3_adapted
@pytest.mark.parametrize(
    "ent_coef", ["auto", pytest.param(0.01, marks=pytest.mark.slow), pytest.param("auto_0.01", marks=pytest.mark.slow)]
)
@every_algorithm
def test_sac(algo, ent_coef):
    """SB3's test_sac: each entropy-coefficient mode trains, with (zero) action noise."""
    model = make_model(
        algo,
        pixel_env(),
        policy_kwargs=dict(net_arch=[64, 64]),
        learning_starts=100,
        verbose=1,
        buffer_size=250,
        ent_coef=ent_coef,
        action_noise=NormalActionNoise(np.zeros(2), np.zeros(2)),
    )
    model.learn(total_timesteps=150)  # SB3: 200


@sb3_adapted
@pytest.mark.parametrize("n_critics", [pytest.param(1, marks=pytest.mark.slow), 3])
def test_n_critics(algo, n_critics):
    """SB3's test_n_critics."""
    model = make_model(
        algo,
        pixel_env(),
        policy_kwargs=dict(net_arch=[64, 64], n_critics=n_critics),
        learning_starts=100,
        buffer_size=10000,
        verbose=1,
    )
    model.learn(total_timesteps=150)  # SB3: 200
    assert len(model.critic.q_networks) == n_critics  # not in SB3: that the option reached the critic


@sb3_adapted
@pytest.mark.parametrize("train_freq", [4, pytest.param((4, "step"), marks=pytest.mark.slow), (1, "episode")])
def test_train_freq(tmp_path, algo, train_freq):
    """SB3's test_train_freq: step and episode train frequencies, kept across save/load."""
    model = make_model(
        algo,
        pixel_env(),
        policy_kwargs=dict(net_arch=[64, 64], n_critics=1),
        learning_starts=100,
        buffer_size=10000,
        verbose=1,
        train_freq=train_freq,
    )
    model.learn(total_timesteps=150)
    model.save(tmp_path / "test_save.zip")
    env = model.get_env()
    model = algo.cls.load(tmp_path / "test_save.zip", env=env)
    model.learn(total_timesteps=150)
    model = algo.cls.load(tmp_path / "test_save.zip", train_freq=train_freq, env=env)
    model.learn(total_timesteps=150)


@sb3_adapted
@pytest.mark.parametrize("train_freq", ["4", ("1", "episode"), "non_sense", (1, "close")])
def test_train_freq_fail(algo, train_freq):
    """SB3's test_train_freq_fail."""
    with pytest.raises(ValueError):
        model = make_model(
            algo,
            pixel_env(),
            policy_kwargs=dict(net_arch=[64, 64], n_critics=1),
            learning_starts=100,
            buffer_size=10000,
            verbose=1,
            train_freq=train_freq,
        )
        model.learn(total_timesteps=250)


@sb3_adapted
def test_offpolicy_multi_env(algo):
    """SB3's test_offpolicy_multi_env (SAC case) without its ``use_sde=True, sde_sample_freq=4`` (gSDE is refused
    here): two envs with time limits, action noise auto-vectorised, and gradient_steps=-1 doing one gradient step
    per collected transition. train_freq is at least the transitions per env the algorithm's first update needs."""
    policy_kwargs = dict(net_arch=[64], n_critics=1)
    # Check auto-conversion to VectorizedActionNoise
    kwargs = dict(action_noise=NormalActionNoise(np.zeros(2), 0.1 * np.ones(2)))

    def make_env():
        env = pixel_env(episode_steps=200)
        # to check that the code handling timeouts runs
        env = gym.wrappers.TimeLimit(env, 50)
        return env

    env = make_vec_env(make_env, n_envs=2)
    model = make_model(
        algo,
        env,
        policy_kwargs=policy_kwargs,
        learning_starts=100,
        buffer_size=10000,
        verbose=0,
        train_freq=5,
        **kwargs,
    )
    model.learn(total_timesteps=150)

    # Check that gradient_steps=-1 works as expected:
    # perform as many gradient_steps as transitions collected
    train_freq = max(3, algo.transitions_before_update)
    model = make_model(
        algo,
        env,
        policy_kwargs=policy_kwargs,
        learning_starts=0,
        buffer_size=10000,
        verbose=0,
        train_freq=train_freq,
        gradient_steps=-1,
        **kwargs,
    )
    model.learn(total_timesteps=train_freq)
    assert model.logger.name_to_value["train/n_updates"] == train_freq * env.num_envs


# ----------------------------------------------------------------------------------------- test_predict.py


class SubClassedBox(spaces.Box):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)


class CustomSubClassedSpaceEnv(gym.Env):
    """SB3's CustomSubClassedSpaceEnv with image observations (9x16x16 uint8) instead of a 2-vector."""

    def __init__(self):
        super().__init__()
        self.observation_space = SubClassedBox(0, 255, shape=(9, IMAGE_SIZE, IMAGE_SIZE), dtype=np.uint8)
        self.action_space = SubClassedBox(-1, 1, shape=(2,), dtype=np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, np.random.rand() > 0.5, False, {}  # noqa: NPY002


@sb3_adapted
@pytest.mark.parametrize("env_cls", [CustomSubClassedSpaceEnv, PixelPointMassEnv])
def test_env(env_cls):
    """SB3's test_env: the envs used here pass SB3's env checker."""
    # Check the env used for testing
    check_env(env_cls(), skip_render_check=True)


@sb3_adapted
def test_auto_wrap(algo):
    """SB3's test_auto_wrap: a Gymnasium env (not a VecEnv) is wrapped; the algorithm's defaults."""
    env = pixel_env()
    model = algo.cls("CnnPolicy", env, **algo.kwargs)
    model.learn(100)


@sb3_adapted
@pytest.mark.parametrize("device", ["cpu", "cuda", "auto"])
def test_predict(algo, device):
    """SB3's test_predict (continuous-action case): single and vectorised observations, on each device."""
    if device == "cuda" and not th.cuda.is_available():
        pytest.skip("CUDA not available")

    # Test detection of different shapes by the predict method
    model = algo.cls("CnnPolicy", pixel_env(), device=device, **algo.kwargs)
    # Check that the policy is on the right device
    assert get_device(device).type == model.policy.device.type

    env = pixel_env()
    vec_env = DummyVecEnv([pixel_env, pixel_env])

    obs, _ = env.reset()
    action, _ = model.predict(obs)
    assert isinstance(action, np.ndarray)
    assert action.shape == env.action_space.shape
    assert env.action_space.contains(action)

    vec_env_obs = vec_env.reset()
    action, _ = model.predict(vec_env_obs)
    assert isinstance(action, np.ndarray)
    assert action.shape[0] == vec_env_obs.shape[0]


@sb3_adapted
def test_subclassed_space_env(algo):
    """SB3's test_subclassed_space_env: Box subclasses as observation and action spaces. learning_starts=100
    (SAC's default) so that, as with SAC, the 300 steps include training (here learning_starts=200, for the
    budget); the buffer is told that the random
    observations are single images (frame_stack=1)."""
    env = CustomSubClassedSpaceEnv()
    model = make_model(
        algo,
        env,
        policy_kwargs=dict(net_arch=[32]),
        learning_starts=200,
        replay_buffer_kwargs=dict(frame_stack=1),  # independent random images, not a frame stack
    )
    model.learn(300)
    obs, _ = env.reset()
    env.step(model.predict(obs))


@sb3_adapted
def test_mixing_gym_vecenv_api(algo):
    """SB3's test_mixing_gym_vecenv_api (its PPO case): predict((obs, info)) says what went wrong."""
    env = pixel_env()
    model = make_model(algo, env, buffer_size=100)
    # Reset return a tuple (obs, info)
    wrong_obs = env.reset()
    with pytest.raises(ValueError, match=r"mixing Gym API"):
        model.predict(wrong_obs)


# ------------------------------------------------------------------------------------ test_deterministic.py

N_STEPS_TRAINING = 200  # SB3: 500
SEED = 0


@sb3_adapted
@every_algorithm
def test_deterministic_training_common(algo):
    """SB3's test_deterministic_training_common: the same seed gives the same actions and rewards."""
    results = [[], []]
    rewards = [[], []]
    # Smaller network
    kwargs = {"policy_kwargs": dict(net_arch=[64])}
    kwargs.update(
        {
            "action_noise": NormalActionNoise(np.zeros(2), 0.1 * np.ones(2)),
            "learning_starts": 100,
            "train_freq": 4,
            "buffer_size": 500,
        }
    )

    for i in range(2):
        model = make_model(algo, pixel_env(), seed=SEED, **kwargs)
        model.learn(N_STEPS_TRAINING)
        env = model.get_env()
        obs = env.reset()
        for _ in range(100):
            action, _ = model.predict(obs, deterministic=False)
            obs, reward, _, _ = env.step(action)
            results[i].append(action)
            rewards[i].append(reward)
    # .all(): the actions here have two dimensions, Pendulum's one
    assert (sum(results[0]) == sum(results[1])).all(), results
    assert sum(rewards[0]) == sum(rewards[1]), rewards


# ----------------------------------------------------------------------------------- test_train_eval_mode.py


def clone_batch_norm_stats(batch_norm: nn.BatchNorm1d) -> tuple[th.Tensor, th.Tensor]:
    """
    Clone the bias and running mean from the given batch norm layer.

    :param batch_norm:
    :return: the bias and running mean
    """
    return batch_norm.bias.clone(), batch_norm.running_mean.clone()


def clone_drq_batch_norm_stats(model: DrQ) -> tuple[th.Tensor, ...]:
    """SB3's clone_sac_batch_norm_stats: bias and running mean of the actor's, the critic's and the target's
    extractors. SAC's actor has its own extractor; here the actor reads the critic's encoder, so the "actor"
    entries are that encoder's (what the actor's inputs go through)."""
    actor_batch_norm = model.policy.encoder.batch_norm
    actor_bias, actor_running_mean = clone_batch_norm_stats(actor_batch_norm)

    critic_batch_norm = model.critic.encoder.batch_norm
    critic_bias, critic_running_mean = clone_batch_norm_stats(critic_batch_norm)

    critic_target_batch_norm = model.critic_target.encoder.batch_norm
    critic_target_bias, critic_target_running_mean = clone_batch_norm_stats(critic_target_batch_norm)

    return (
        actor_bias,
        actor_running_mean,
        critic_bias,
        critic_running_mean,
        critic_target_bias,
        critic_target_running_mean,
    )


BATCH_NORM_POLICY = dict(net_arch=[16, 16], encoder_class=BatchNormDropoutEncoder)


@sb3_equivalent
@every_algorithm
def test_sac_train_with_batch_norm(algo):
    """SB3's test_sac_train_with_batch_norm: with tau=0 (and the baselines' encoder_tau=0, the same rate for the
    encoder) the target's weights stay, but the BatchNorm running
    statistics are copied to it on every target update. Equivalent: the actor's extractor is the critic's encoder
    (see clone_drq_batch_norm_stats); and target_update_interval=1 is passed, SAC's default, for which SB3's last
    assertion is written (DrQ's default 2 would leave the target one step behind after an odd last step)."""
    model = make_model(
        algo,
        pixel_env(),
        policy_kwargs=BATCH_NORM_POLICY,
        learning_starts=0,
        **algo.taus(0),  # do not copy the target
        seed=1,
        target_update_interval=1,
        buffer_size=500,
    )

    (
        actor_bias_before,
        actor_running_mean_before,
        critic_bias_before,
        critic_running_mean_before,
        critic_target_bias_before,
        critic_target_running_mean_before,
    ) = clone_drq_batch_norm_stats(model)

    model.learn(total_timesteps=100)  # SB3: 200

    (
        actor_bias_after,
        actor_running_mean_after,
        critic_bias_after,
        critic_running_mean_after,
        critic_target_bias_after,
        critic_target_running_mean_after,
    ) = clone_drq_batch_norm_stats(model)

    assert ~th.isclose(actor_bias_before, actor_bias_after).all()
    assert ~th.isclose(actor_running_mean_before, actor_running_mean_after).all()

    assert ~th.isclose(critic_bias_before, critic_bias_after).all()
    # Running stat should be copied even when tau=0
    assert th.isclose(critic_running_mean_before, critic_target_running_mean_before).all()

    assert th.isclose(critic_target_bias_before, critic_target_bias_after).all()
    # Running stat should be copied even when tau=0
    assert th.isclose(critic_running_mean_after, critic_target_running_mean_after).all()


@sb3_equivalent
def test_offpolicy_collect_rollout_batch_norm(algo):
    """SB3's test_offpolicy_collect_rollout_batch_norm: collecting experience (gradient_steps=0) leaves BatchNorm
    untouched. Equivalent: the actor's extractor is the critic's encoder."""
    learning_starts = 10
    model = make_model(
        algo,
        pixel_env(),
        policy_kwargs=BATCH_NORM_POLICY,
        learning_starts=learning_starts,
        seed=1,
        gradient_steps=0,
        train_freq=1,
        buffer_size=500,
    )

    batch_norm_stats_before = clone_drq_batch_norm_stats(model)

    model.learn(total_timesteps=100)

    batch_norm_stats_after = clone_drq_batch_norm_stats(model)

    # No change in batch norm params
    for param_before, param_after in zip(batch_norm_stats_before, batch_norm_stats_after, strict=True):
        assert th.isclose(param_before, param_after).all()


@sb3_equivalent
@every_algorithm
def test_predict_with_dropout_batch_norm(algo):
    """SB3's test_predict_with_dropout_batch_norm: deterministic predictions are repeatable (eval mode: no
    dropout) and leave BatchNorm untouched. Equivalent: the actor's extractor is the critic's encoder."""
    model_kwargs = dict(seed=1, learning_starts=0, buffer_size=500)

    model = make_model(algo, pixel_env(), policy_kwargs=BATCH_NORM_POLICY, verbose=1, **model_kwargs)

    batch_norm_stats_before = clone_drq_batch_norm_stats(model)

    env = model.get_env()
    observation = env.reset()
    first_prediction, _ = model.predict(observation, deterministic=True)
    for _ in range(5):
        prediction, _ = model.predict(observation, deterministic=True)
        np.testing.assert_allclose(first_prediction, prediction)

    batch_norm_stats_after = clone_drq_batch_norm_stats(model)

    # No change in batch norm params
    for param_before, param_after in zip(batch_norm_stats_before, batch_norm_stats_after, strict=True):
        assert th.isclose(param_before, param_after).all()


# ---------------------------------------------------------------------------------------- test_callbacks.py


@sb3_adapted
def test_callbacks(tmp_path, algo):
    """SB3's test_callbacks (SAC case). The reward threshold is one the pixel env's returns (at most 20) do not
    reach, so that training goes on through the callbacks, as SB3's -1200 mostly does on Pendulum."""
    for name in ("tqdm", "rich"):  # SB3's progress bar: stable-baselines3[extra] in SB3's tests, the zoo extra here
        pytest.importorskip(name, reason="SB3's progress bar needs tqdm and rich (the zoo extra)")
    log_folder = tmp_path / "logs/callbacks/"

    # Create RL model
    # Small network for fast test
    kwargs = dict(train_freq=8, learning_starts=80, buffer_size=1000)

    model = make_model(algo, pixel_env(), policy_kwargs=dict(net_arch=[8]), **kwargs)

    checkpoint_callback = CheckpointCallback(save_freq=512, save_path=log_folder)

    eval_env = pixel_env()
    # Stop training if the performance is good enough
    callback_on_best = StopTrainingOnRewardThreshold(reward_threshold=EPISODE_STEPS, verbose=1)

    # Stop training if there is no model improvement after 2 evaluations
    callback_no_model_improvement = StopTrainingOnNoModelImprovement(max_no_improvement_evals=2, min_evals=1, verbose=1)

    eval_callback = EvalCallback(
        eval_env,
        callback_on_new_best=callback_on_best,
        callback_after_eval=callback_no_model_improvement,
        best_model_save_path=log_folder,
        log_path=log_folder,
        eval_freq=32,
        warn=False,
    )
    # Equivalent to the `checkpoint_callback`
    # but here in an event-driven manner
    checkpoint_on_event = CheckpointCallback(save_freq=1, save_path=log_folder, name_prefix="event")

    event_callback = EveryNTimesteps(n_steps=128, callback=checkpoint_on_event)
    log_callback = LogEveryNTimesteps(n_steps=64)

    # Stop training if max number of episodes is reached
    callback_max_episodes = StopTrainingOnMaxEpisodes(max_episodes=100, verbose=1)

    callback = CallbackList([checkpoint_callback, eval_callback, event_callback, log_callback, callback_max_episodes])
    model.learn(128, callback=callback)

    # Check access to local variables
    assert model.env.observation_space.contains(callback.locals["new_obs"][0])
    # Check that the child callback was called
    assert checkpoint_callback.locals["new_obs"] is callback.locals["new_obs"]
    assert event_callback.locals["new_obs"] is callback.locals["new_obs"]
    assert checkpoint_on_event.locals["new_obs"] is callback.locals["new_obs"]
    # Check that internal callback counters match models' counters
    assert event_callback.num_timesteps == model.num_timesteps
    assert event_callback.n_calls == model.num_timesteps

    model.learn(128, callback=None)
    # Transform callback into a callback list automatically and use progress bar
    model.learn(128, callback=[checkpoint_callback, eval_callback], progress_bar=True)
    # Automatic wrapping, old way of doing callbacks
    model.learn(128, callback=lambda _locals, _globals: True)


@sb3_equivalent
def test_eval_callback_vec_env(algo):
    """SB3's test_eval_callback_vec_env (its A2C case): EvalCallback on a VecEnv of 3. Equivalent: SB3 asserts
    IdentityEnv's optimum (100); here each episode's return is in [0, 20], so a mean outside it would mean the
    callback mixed up the envs' episodes."""
    # tests that eval callback does not crash when given a vector
    n_eval_envs = 3
    train_env = pixel_env()
    eval_env = DummyVecEnv([pixel_env] * n_eval_envs)
    model = make_model(algo, train_env, seed=0, learning_starts=100, buffer_size=500)

    eval_callback = EvalCallback(
        eval_env,
        eval_freq=100,
        warn=False,
    )
    model.learn(200, callback=eval_callback)  # SB3: 300
    assert 0.0 < eval_callback.last_mean_reward <= EPISODE_STEPS


class AlwaysFailCallback(BaseCallback):
    def __init__(self, *args, callback_false_value, **kwargs):
        super().__init__(*args, **kwargs)
        self.callback_false_value = callback_false_value

    def _on_step(self) -> bool:
        return self.callback_false_value


@sb3_adapted
@pytest.mark.parametrize("callback_false_value", [False, np.bool_(0), th.tensor(0, dtype=th.bool)])
def test_callbacks_can_cancel_runs(algo, callback_false_value):
    """SB3's test_callbacks_can_cancel_runs (SAC case)."""
    assert not callback_false_value  # Sanity check to ensure parametrized values are valid
    model_kwargs = dict(learning_starts=1, buffer_size=1, batch_size=1)
    model = make_model(algo, pixel_env(), **model_kwargs, policy_kwargs=dict(net_arch=[2]))
    alwaysfailcallback = AlwaysFailCallback(callback_false_value=callback_false_value)
    model.learn(10, callback=alwaysfailcallback)

    assert alwaysfailcallback.n_calls == 1


@pytest.mark.skip(
    reason="needs a goal-conditioned task (HER on BitFlippingEnv, MultiInputPolicy) that a pixel algorithm "
    "solves in 500 steps; the algorithms take image observations only"
)
def test_eval_success_logging(algo):
    """SB3's test_eval_success_logging."""


@sb3_adapted
def test_eval_callback_logs_are_written_with_the_correct_timestep(tmp_path, algo):
    """SB3's test_eval_callback_logs_are_written_with_the_correct_timestep (its DQN case); 250 steps instead of
    500, and the TensorBoard run is named after the algorithm class ("DrQ_1") as SAC's is "SAC_1"."""
    # Skip if no tensorboard installed
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = make_model(
        algo,
        pixel_env(),
        policy_kwargs=dict(net_arch=[32]),
        tensorboard_log=tmp_path,
        verbose=1,
        seed=1,
        learning_starts=200,
        buffer_size=500,
    )

    eval_env = pixel_env()
    eval_freq = 101
    eval_callback = EvalCallback(eval_env, eval_freq=eval_freq, warn=False)
    model.learn(250, callback=eval_callback)

    acc = EventAccumulator(str(tmp_path / f"{algo.cls.__name__}_1"))
    acc.Reload()
    for event in acc.scalars.Items("eval/mean_reward"):
        assert event.step % eval_freq == 0


@sb3_adapted
def test_eval_friendly_error(algo):
    """SB3's test_eval_friendly_error (its A2C case): VecNormalize statistics are synchronised to the eval env,
    and an eval env that is not a VecNormalize is refused. VecNormalize gets ``norm_obs=False``: normalised
    pixels are no longer images (``norm_obs=True`` is refused, see test_vec_normalize_norm_obs_is_refused)."""
    # tests that eval callback does not crash when given a vector
    train_env = VecNormalize(DummyVecEnv([pixel_env]), norm_obs=False)
    eval_env = DummyVecEnv([pixel_env])
    eval_env = VecNormalize(eval_env, training=False, norm_reward=False, norm_obs=False)
    _ = train_env.reset()
    original_obs = train_env.get_original_obs()
    model = make_model(algo, train_env, seed=0, learning_starts=50, buffer_size=200)

    eval_callback = EvalCallback(
        eval_env,
        eval_freq=100,
        warn=False,
    )
    model.learn(100, callback=eval_callback)

    # Check synchronization
    assert np.allclose(train_env.normalize_obs(original_obs), eval_env.normalize_obs(original_obs))

    wrong_eval_env = pixel_env()
    eval_callback = EvalCallback(
        wrong_eval_env,
        eval_freq=100,
        warn=False,
    )

    with pytest.warns(Warning):
        with pytest.raises(AssertionError):
            model.learn(100, callback=eval_callback)


@sb3_adapted
def test_checkpoint_additional_info(tmp_path, algo):
    """SB3's test_checkpoint_additional_info (its DQN case): checkpoints with the replay buffer and the
    VecNormalize statistics, each loadable. VecNormalize gets ``norm_obs=False`` (see test_eval_friendly_error)."""
    # tests if the replay buffer and the VecNormalize stats are saved with every checkpoint
    dummy_vec_env = DummyVecEnv([pixel_env])
    env = VecNormalize(dummy_vec_env, norm_obs=False)

    checkpoint_dir = tmp_path / "checkpoints"
    checkpoint_callback = CheckpointCallback(
        save_freq=200,
        save_path=checkpoint_dir,
        save_replay_buffer=True,
        save_vecnormalize=True,
        verbose=2,
    )

    model = make_model(algo, env, learning_starts=100, buffer_size=500, seed=0)
    model.learn(200, callback=checkpoint_callback)

    assert os.path.exists(checkpoint_dir / "rl_model_200_steps.zip")
    assert os.path.exists(checkpoint_dir / "rl_model_replay_buffer_200_steps.pkl")
    assert os.path.exists(checkpoint_dir / "rl_model_vecnormalize_200_steps.pkl")
    # Check that checkpoints can be properly loaded
    model = algo.cls.load(checkpoint_dir / "rl_model_200_steps.zip")
    model.load_replay_buffer(checkpoint_dir / "rl_model_replay_buffer_200_steps.pkl")
    VecNormalize.load(checkpoint_dir / "rl_model_vecnormalize_200_steps.pkl", dummy_vec_env)


@sb3_adapted
def test_eval_callback_chaining(tmp_path, algo):
    """SB3's test_eval_callback_chaining (its PPO case): callbacks chained under EvalCallback see it as parent."""

    class DummyCallback(BaseCallback):
        def _on_step(self):
            # Check that the parent callback is an EvalCallback
            assert isinstance(self.parent, EvalCallback)
            assert hasattr(self.parent, "best_mean_reward")
            return True

    stop_on_threshold_callback = StopTrainingOnRewardThreshold(reward_threshold=-200, verbose=1)

    eval_callback = EvalCallback(
        pixel_env(),
        best_model_save_path=tmp_path,
        log_path=tmp_path,
        eval_freq=32,
        deterministic=True,
        render=False,
        callback_on_new_best=CallbackList([DummyCallback(), stop_on_threshold_callback]),
        callback_after_eval=CallbackList([DummyCallback()]),
        warn=False,
    )

    model = make_model(algo, pixel_env(), learning_starts=32, buffer_size=200)
    model.learn(64, callback=eval_callback)


# ------------------------------------------------------------------------- test_her.py: truncate_last_traj


@sb3_equivalent
@pytest.mark.parametrize("n_envs", [1, pytest.param(2, marks=pytest.mark.slow)])
@pytest.mark.parametrize("truncate_last_trajectory", [False, True])
def test_save_load_replay_buffer_truncate_last_traj(n_envs, tmp_path, recwarn, algo, truncate_last_trajectory):
    """SB3's test_her.py::test_save_load_replay_buffer. Equivalent: ``truncate_last_traj`` only acts on SB3's
    HerReplayBuffer, which must be told whether the last stored episode goes on. The frame-once buffer sees it
    in the pixels: it never warns, stores nothing differently, and after load an episode that the env continues
    (reset_num_timesteps=False) goes on while one cut by an env reset ends, so no sampled window joins two."""
    # remove gym warnings
    warnings.filterwarnings(action="ignore", category=DeprecationWarning)
    warnings.filterwarnings(action="ignore", category=UserWarning, module="gym")

    path = pathlib.Path(tmp_path / "replay_buffer.pkl")
    path.parent.mkdir(exist_ok=True, parents=True)  # to not raise a warning

    # 30-step episodes: the 200 steps end inside an episode (its continuation is what truncate_last_traj is about)
    env = make_vec_env(lambda: pixel_env(episode_steps=30), n_envs)
    model = make_model(
        algo,
        env,
        gradient_steps=n_envs,
        train_freq=4,
        buffer_size=int(2e4),
        policy_kwargs=dict(net_arch=[64]),
        seed=0,
        learning_starts=100,  # SAC's default, so that the 200 steps train as SB3's do
    )
    model.learn(200)
    old_replay_buffer = deepcopy(model.replay_buffer)

    model.save_replay_buffer(path)
    del model.replay_buffer

    with pytest.raises(AttributeError):
        model.replay_buffer  # noqa: B018

    # Check that there is no warning
    assert len(recwarn) == 0

    model.load_replay_buffer(path, truncate_last_traj=truncate_last_trajectory)

    # Nothing is truncated, so nothing is warned about
    assert len(recwarn) == 0

    replay_buffer = model.replay_buffer
    pos = replay_buffer.pos
    old_obs, old_next_obs = rebuilt_observations(old_replay_buffer, pos)
    new_obs, new_next_obs = rebuilt_observations(replay_buffer, pos)
    assert np.allclose(old_obs, new_obs)
    assert np.allclose(old_next_obs, new_next_obs)
    assert np.allclose(old_replay_buffer.actions[:pos], replay_buffer.actions[:pos])
    assert np.allclose(old_replay_buffer.rewards[:pos], replay_buffer.rewards[:pos])
    # nothing is changed at the last transition either
    assert np.allclose(old_replay_buffer.dones[:pos], replay_buffer.dones[:pos])

    # test if continuing training works properly
    reset_num_timesteps = False if truncate_last_trajectory is False else True
    last_episode = replay_buffer.episode_ids[pos - 1].copy()
    assert (replay_buffer.dones[pos - 1] == 0).all()  # every env's last episode is unfinished
    model.learn(200, reset_num_timesteps=reset_num_timesteps)
    # the env continues the episode (no reset): it goes on; the env restarts: a new episode begins
    expected = last_episode if not reset_num_timesteps else last_episode + 1
    assert np.array_equal(replay_buffer.episode_ids[pos], expected)


@sb3_equivalent
@pytest.mark.parametrize("n_envs", [1, pytest.param(2, marks=pytest.mark.slow)])
@pytest.mark.parametrize("n_steps", [4, 5])
@pytest.mark.parametrize("handle_timeout_termination", [False, True])
def test_truncate_last_trajectory(n_envs, recwarn, algo, n_steps, handle_timeout_termination):
    """SB3's test_her.py::test_truncate_last_trajectory. Equivalent: HerReplayBuffer's truncate_last_trajectory()
    marks the last transitions done; the frame-once buffer needs no call and changes no stored value: when the
    env restarts (what a resumed learn() does) the unfinished episode ends there, a new one starts at ``pos``,
    and no window of consecutive transitions crosses the cut (counted against an independent count)."""
    # remove gym warnings
    warnings.filterwarnings(action="ignore", category=DeprecationWarning)
    warnings.filterwarnings(action="ignore", category=UserWarning, module="gym")

    venv = make_vec_env(pixel_env, n_envs, seed=0)  # start positions away from the corner where the reward is 0

    replay_buffer = make_model(
        algo,
        venv,
        buffer_size=int(1e4),
        replay_buffer_kwargs=dict(handle_timeout_termination=handle_timeout_termination),
    ).replay_buffer

    observations = venv.reset()
    # Actions in [-1, 1], the pixel env's action space (SB3's np.random.rand gives [0, 1), which drives the point
    # mass into a corner where every reward is 0 and the "new rewards differ" check below cannot hold).
    for _ in range(n_steps):
        actions = np.random.uniform(-1, 1, (n_envs, 2))  # noqa: NPY002
        next_observations, rewards, dones, infos = venv.step(actions)
        replay_buffer.add(observations, next_observations, actions, rewards, dones, infos)
        observations = next_observations

    old_replay_buffer = deepcopy(replay_buffer)
    pos = replay_buffer.pos

    # Check that there is no warning
    assert len(recwarn) == 0

    # The equivalent of truncate_last_trajectory(): the env restarts, as at the start of a resumed learn()
    observations = venv.reset()

    # nothing to warn about: no stored value changes
    assert len(recwarn) == 0

    for _ in range(10):
        actions = np.random.uniform(-1, 1, (n_envs, 2))  # noqa: NPY002
        next_observations, rewards, dones, infos = venv.step(actions)
        replay_buffer.add(observations, next_observations, actions, rewards, dones, infos)
        observations = next_observations

    # next episode starts at pos
    assert (replay_buffer.episode_ids[pos] == replay_buffer.episode_ids[pos - 1] + 1).all()
    # no window crosses the cut: windows lie in the n_steps transitions before it or the 10 after it
    length = 3
    assert replay_buffer.num_valid_windows(length) == n_envs * windows_per_segment([n_steps, 10], length)
    # the cut transition is not made terminal (HER marks it done/timeout): its target bootstraps from the real
    # next observation, which the buffer returns
    for env_idx in range(n_envs):
        cut = replay_buffer._get_samples(np.array([pos - 1]), env_indices=np.array([env_idx]))
        assert cut.dones.item() == 0
        assert np.array_equal(
            cut.next_observations[0].cpu().numpy(),
            old_replay_buffer._get_samples(np.array([pos - 1]), env_indices=np.array([env_idx]))
            .next_observations[0]
            .cpu()
            .numpy(),
        )

    # old observations must remain unchanged
    end_pos = replay_buffer.pos
    old_obs, old_next_obs = rebuilt_observations(old_replay_buffer, pos)
    new_obs, new_next_obs = rebuilt_observations(replay_buffer, end_pos)
    assert np.allclose(old_obs, new_obs[:pos])
    assert np.allclose(old_next_obs, new_next_obs[:pos])
    assert np.allclose(old_replay_buffer.actions[:pos], replay_buffer.actions[:pos])
    assert np.allclose(old_replay_buffer.rewards[:pos], replay_buffer.rewards[:pos])
    # nothing is changed at the last transition either (HER sets dones[pos - 1] = 1)
    assert np.allclose(old_replay_buffer.dones[:pos], replay_buffer.dones[:pos])

    # new observations must differ from old observations (the old buffer held nothing there)
    assert not np.allclose(old_replay_buffer.obs_frame_ids[pos:end_pos], replay_buffer.obs_frame_ids[pos:end_pos])
    assert not np.allclose(
        old_replay_buffer.next_obs_frame_ids[pos:end_pos], replay_buffer.next_obs_frame_ids[pos:end_pos]
    )
    assert not np.allclose(old_replay_buffer.actions[pos:end_pos], replay_buffer.actions[pos:end_pos])
    assert not np.allclose(old_replay_buffer.rewards[pos:end_pos], replay_buffer.rewards[pos:end_pos])

    # all entries with index >= replay_buffer.pos must remain unchanged
    assert np.allclose(old_replay_buffer.obs_frame_ids[end_pos:], replay_buffer.obs_frame_ids[end_pos:])
    assert np.allclose(old_replay_buffer.next_obs_frame_ids[end_pos:], replay_buffer.next_obs_frame_ids[end_pos:])
    assert np.allclose(old_replay_buffer.actions[end_pos:], replay_buffer.actions[end_pos:])
    assert np.allclose(old_replay_buffer.rewards[end_pos:], replay_buffer.rewards[end_pos:])
    assert np.allclose(old_replay_buffer.dones[end_pos:], replay_buffer.dones[end_pos:])


# ------------------------------------------------------------------------- issue 15: the five defects


def test_policy_load_takes_saved_normalize_images(tmp_path, algo):
    """Defect 1: ``policy.save`` stores ``normalize_images`` among the constructor arguments and
    ``DrQPolicy.load`` takes it; ``normalize_images=False`` is refused with the alternative."""
    model = make_model(algo, pixel_env(), buffer_size=100)
    model.policy.save(tmp_path / "policy.pkl")
    assert th.load(tmp_path / "policy.pkl", weights_only=False)["data"]["normalize_images"] is True
    loaded = type(model.policy).load(tmp_path / "policy.pkl")
    assert loaded.normalize_images is True
    original, restored = model.policy.state_dict(), loaded.state_dict()
    assert original.keys() == restored.keys() and all(th.equal(original[k], restored[k]) for k in original)
    assert not [p for p in os.listdir(tmp_path) if "tmp" in p], "the policy file is written atomically"
    with pytest.raises(ValueError, match=r"normalize_images=False.*normalize_images=True"):
        make_model(algo, pixel_env(), buffer_size=100, policy_kwargs=dict(normalize_images=False))


@every_algorithm
def test_target_update_copies_batch_norm_running_statistics(algo):
    """Defect 2: each target update averages the weights (tau) and copies the BatchNorm running statistics,
    which the target, always in eval mode, would otherwise never receive."""
    learning_starts = 3 * algo.transitions_before_update + 10
    model = make_model(
        algo,
        pixel_env(),
        policy_kwargs=BATCH_NORM_POLICY,
        learning_starts=learning_starts,
        **algo.taus(0.5),
        target_update_interval=1,
        buffer_size=500,
        seed=0,
    )
    critic_bn, target_bn = model.critic.encoder.batch_norm, model.critic_target.encoder.batch_norm
    target_weight_before = target_bn.weight.detach().clone()
    # The critic's weight the target update averages: CURL's and PAD's auxiliary update comes after the target
    # update (the references' order) and moves the critic's encoder again.
    critic_weight_at_update = []
    update_target = model._update_target_if_due

    def recording_update() -> None:
        critic_weight_at_update.append(critic_bn.weight.detach().clone())
        update_target()

    model._update_target_if_due = recording_update
    model.learn(learning_starts + 1)  # exactly one gradient step, and one target update
    assert model._n_updates == 1 and len(critic_weight_at_update) == 1
    assert not th.equal(critic_bn.running_mean, th.zeros_like(critic_bn.running_mean))
    assert th.equal(target_bn.running_mean, critic_bn.running_mean)
    assert th.equal(target_bn.running_var, critic_bn.running_var)
    th.testing.assert_close(target_bn.weight, 0.5 * target_weight_before + 0.5 * critic_weight_at_update[0])
    if algo.cls in (DrQ, DrQDSR, SVEA):  # nothing moves the critic after the target update
        th.testing.assert_close(critic_weight_at_update[0], critic_bn.weight.detach())


# (argument, value, what the message must offer instead)
REFUSED_SAC_ARGUMENTS = [
    ("optimize_memory_usage", True, "optimize_memory_usage=False"),
    ("n_steps", 3, "n_steps=1"),
    ("use_sde", True, "use_sde=False"),
    ("sde_sample_freq", 4, "sde_sample_freq=-1"),
    ("use_sde_at_warmup", True, "use_sde_at_warmup=False"),
]
REFUSED_SAC_POLICY_KWARGS = [
    ("features_extractor_class", PixelEncoder, "encoder_class="),
    ("features_extractor_kwargs", dict(features_dim=16), "encoder_kwargs="),
    ("share_features_extractor", True, "remove it"),
    ("log_std_init", -3.0, "log_std_bounds"),
    ("use_expln", True, "remove it"),
    ("clip_mean", 2.0, "log_std_bounds"),
    ("normalize_images", False, "normalize_images=True"),
]


@pytest.mark.parametrize(("argument", "value", "alternative"), REFUSED_SAC_ARGUMENTS, ids=lambda x: str(x))
@every_algorithm
def test_refused_sac_argument_names_itself_and_the_alternative(algo, argument, value, alternative):
    """Defect 3: a SAC argument that cannot work here raises a ValueError naming it and what to pass instead."""
    with pytest.raises(ValueError) as error:
        make_model(algo, pixel_env(), buffer_size=100, **{argument: value})
    message = str(error.value)
    assert f"{argument}={value}" in message and alternative in message, message


@pytest.mark.parametrize(("argument", "value", "alternative"), REFUSED_SAC_POLICY_KWARGS, ids=lambda x: str(x))
def test_refused_sac_policy_argument_names_itself_and_the_alternative(algo, argument, value, alternative):
    """Defect 3: SAC's policy arguments without a counterpart here name themselves and the alternative."""
    with pytest.raises(ValueError) as error:
        make_model(algo, pixel_env(), buffer_size=100, policy_kwargs={argument: value})
    message = str(error.value)
    assert argument in message and alternative in message, message


@pytest.mark.parametrize("policy", ["MlpPolicy", "MultiInputPolicy"])
def test_sac_policy_names_are_refused_with_the_alternative(algo, policy):
    with pytest.raises(ValueError, match=rf"{policy}.*'CnnPolicy'"):
        make_model(algo, pixel_env(), policy=policy, buffer_size=100)


@every_algorithm
def test_unknown_policy_argument_is_still_a_type_error(algo):
    with pytest.raises(TypeError, match="unexpected keyword argument 'net_arc'"):
        make_model(algo, pixel_env(), buffer_size=100, policy_kwargs=dict(net_arc=[16]))


@every_algorithm
def test_sac_arguments_at_their_defaults_and_dict_net_arch_are_accepted(algo):
    """SAC code carried over runs: the refused arguments at SAC's defaults, ``net_arch=dict(pi=..., qf=...)`` (the
    actor's and each Q head's layers) and ``normalize_images=True``."""
    model = make_model(
        algo,
        pixel_env(),
        buffer_size=100,
        optimize_memory_usage=False,
        n_steps=1,
        use_sde=False,
        sde_sample_freq=-1,
        use_sde_at_warmup=False,
        policy_kwargs=dict(net_arch=dict(pi=[8], qf=[12, 12]), normalize_images=True),
    )
    actor_widths = [layer.out_features for layer in model.actor.trunk if isinstance(layer, nn.Linear)]
    q_widths = [layer.out_features for layer in model.critic.q_networks[0] if isinstance(layer, nn.Linear)]
    assert actor_widths == [8, 2 * 2] and q_widths == [12, 12, 1]


def test_docs_list_every_refused_sac_argument():
    """docs/coming-from-sac.md names every SAC argument that is refused, so the page and the code agree."""
    page = DOCS_PAGE.read_text()
    names = [name for name, _, _ in REFUSED_SAC_ARGUMENTS] + list(SAC_ONLY_POLICY_KWARGS) + ["normalize_images"]
    missing = [name for name in names if f"`{name}" not in page]
    assert not missing, f"{DOCS_PAGE.name} does not mention {missing}"
    assert set(SAC_ONLY_POLICY_KWARGS) | {"normalize_images"} == {name for name, _, _ in REFUSED_SAC_POLICY_KWARGS}


def test_vec_normalize_norm_obs_is_refused_and_norm_obs_false_resumes(tmp_path, algo):
    """Defect 4: VecNormalize's default norm_obs=True makes float observations, refused with a message naming
    norm_obs=False; with norm_obs=False a checkpoint (model, replay buffer, normaliser) resumes training, and the
    sampled rewards are normalised by the saved statistics (checked against numpy)."""
    with pytest.raises(ValueError, match=r"norm_obs=False"):
        make_model(algo, VecNormalize(DummyVecEnv([pixel_env])), buffer_size=100)

    env = VecNormalize(DummyVecEnv([pixel_env]), norm_obs=False)
    checkpoint_dir = tmp_path / "checkpoints"
    callback = CheckpointCallback(
        save_freq=60, save_path=checkpoint_dir, save_replay_buffer=True, save_vecnormalize=True
    )
    model = make_model(algo, env, learning_starts=40, buffer_size=500, seed=0)
    model.learn(60, callback=callback)
    saved_return_count = env.ret_rms.count

    resumed_env = VecNormalize.load(
        str(checkpoint_dir / "rl_model_vecnormalize_60_steps.pkl"), DummyVecEnv([pixel_env])
    )
    resumed = algo.cls.load(checkpoint_dir / "rl_model_60_steps.zip", env=resumed_env)
    resumed.load_replay_buffer(checkpoint_dir / "rl_model_replay_buffer_60_steps.pkl")
    assert resumed.get_vec_normalize_env() is resumed_env and resumed_env.ret_rms.count == saved_return_count
    n_updates = resumed._n_updates

    th.manual_seed(0)
    np.random.seed(0)  # noqa: NPY002 (the buffer samples with NumPy's global generator, as SB3's)
    batch = resumed.replay_buffer.sample(8, env=resumed_env)
    assert batch.observations.dtype == th.uint8
    np.random.seed(0)  # noqa: NPY002
    raw = resumed.replay_buffer.sample(8)
    expected = np.clip(raw.rewards.numpy() / np.sqrt(resumed_env.ret_rms.var + resumed_env.epsilon), -10.0, 10.0)
    np.testing.assert_allclose(batch.rewards.numpy(), expected, rtol=1e-5)

    resumed.learn(20, reset_num_timesteps=False)
    assert resumed.num_timesteps == 80
    assert resumed._n_updates == n_updates + 20
    assert resumed_env.ret_rms.count == saved_return_count + 20


def test_actor_predicts_saves_and_loads_on_latents(tmp_path, algo):
    """Defect 5: ``policy.actor`` is an SB3 policy on the latent space: predict, save and load as SAC's actor,
    with ``policy.encode(obs)`` as its input; pixels are refused by SB3's shape check, which names the shape."""
    model = make_model(algo, pixel_env(), learning_starts=30, buffer_size=200, seed=0)
    model.learn(40)
    env = DummyVecEnv([pixel_env])
    observations = np.concatenate([env.reset()] + [env.step([env.action_space.sample()])[0] for _ in range(4)])
    policy_actions, _ = model.policy.predict(observations, deterministic=True)
    latents = model.policy.encode(observations)
    assert latents.shape == (5, model.policy.features_dim)
    actor_actions, _ = model.actor.predict(latents, deterministic=True)
    np.testing.assert_allclose(actor_actions, policy_actions, atol=1e-6)
    single_action, _ = model.actor.predict(latents[0], deterministic=True)
    np.testing.assert_allclose(single_action, policy_actions[0], atol=1e-6)

    model.actor.save(tmp_path / "actor.pkl")
    actor = DrQActor.load(tmp_path / "actor.pkl")
    np.testing.assert_allclose(actor.predict(latents, deterministic=True)[0], actor_actions, atol=1e-6)
    with pytest.raises(ValueError, match=rf"\({model.policy.features_dim},\)"):
        actor.predict(observations)
