"""DrQ: construction checks, save/load/predict/resume in the style of sb3-contrib's test_save_load.py,
determinism, logging, the fast path against fp32, and learning on a small pixel task."""

from __future__ import annotations

import copy
import os
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_dsr import DrQ, SequenceReplayBuffer
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.drq.policies import PixelEncoder, resolve_autocast_dtype
from tests.toy_env import PixelPointMassEnv

th.set_num_threads(1)

SMALL = dict(buffer_size=2000, batch_size=16, learning_starts=50, policy_kwargs=dict(net_arch=[64, 64]))


def small_drq(env: gym.Env | None = None, **kwargs) -> DrQ:
    return DrQ("CnnPolicy", env or PixelPointMassEnv(size=24), **{**SMALL, **kwargs})


def params_equal(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)


class VectorEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (4,), dtype=np.float32)
    action_space = spaces.Box(-1, 1, (1,), dtype=np.float32)


def test_refuses_non_image_observations():
    with pytest.raises(ValueError, match="learns from images"):
        DrQ("CnnPolicy", VectorEnv())


def test_refuses_discrete_actions():
    env = PixelPointMassEnv(size=24)
    env.action_space = spaces.Discrete(3)
    with pytest.raises(AssertionError, match="action space"):
        DrQ("CnnPolicy", env)


def test_default_buffer_is_frame_once():
    model = small_drq()
    assert isinstance(model.replay_buffer, SequenceReplayBuffer)


def test_optimize_memory_usage_is_passed_to_an_sb3_buffer():
    """SAC's optimize_memory_usage=True means what it means in SB3 with SB3's ReplayBuffer (refused only with the
    frame-once default buffer, see tests/library/test_sb3_conformance.py), and DrQ trains from that buffer."""
    model = small_drq(
        replay_buffer_class=ReplayBuffer,
        optimize_memory_usage=True,
        replay_buffer_kwargs=dict(handle_timeout_termination=False),
        learning_starts=20,
    )
    assert type(model.replay_buffer) is ReplayBuffer and model.replay_buffer.optimize_memory_usage
    model.learn(30)
    assert model._n_updates == 10


def test_critic_owns_encoder_actor_detached():
    model = small_drq(learning_starts=20, gradient_steps=1)
    model.learn(60)
    encoder_params = {id(p) for p in model.policy.encoder.parameters()}
    assert encoder_params <= {id(p) for group in model.critic.optimizer.param_groups for p in group["params"]}
    assert not encoder_params & {id(p) for group in model.actor.optimizer.param_groups for p in group["params"]}
    # The actor loss must not move the encoder: one actor step leaves it untouched.
    before = copy.deepcopy(model.policy.encoder.state_dict())
    latent = model.policy.encoder(th.as_tensor(model.replay_buffer.sample(8).observations)).detach()
    model._actor_and_temperature_step(latent, model._current_ent_coef(), TrainStats("DrQ"))
    assert params_equal(before, model.policy.encoder.state_dict())


def test_target_is_ema_of_critic():
    model = small_drq(learning_starts=20, tau=0.5, target_update_interval=1)
    critic_before = copy.deepcopy(model.critic.state_dict())
    target_before = copy.deepcopy(model.critic_target.state_dict())
    model.learn(21)  # exactly one gradient step
    assert model._n_updates == 1
    for name, target_now in model.critic_target.state_dict().items():
        if target_now.dtype.is_floating_point:
            expected = 0.5 * target_before[name] + 0.5 * model.critic.state_dict()[name]
            th.testing.assert_close(target_now, expected)
    assert not params_equal(critic_before, model.critic.state_dict())


def test_critic_loss_is_the_sum_over_copies_and_heads_of_each_copys_mse():
    """DrQ's critic loss against a hand computation: copy m of the batch (rows m*B .. (m+1)*B of the latent) is
    paired with the batch's actions, and each head adds the batch-mean squared error of each copy (summed, not
    averaged, over the M copies)."""
    model = small_drq(n_q_augs=3)
    batch, n_copies = 5, 3
    generator = th.Generator().manual_seed(0)
    latent = th.randn(n_copies * batch, model.policy.features_dim, generator=generator)
    actions = th.rand(batch, 2, generator=generator) * 2 - 1
    target_q = th.randn(batch, 1, generator=generator)
    loss = model._critic_loss(latent, actions, target_q)

    expected = 0.0
    with th.no_grad():
        for m in range(n_copies):
            copy_latent = latent[m * batch : (m + 1) * batch]
            for q in model.critic.q_values(copy_latent, actions):
                expected += float(np.mean((q.numpy()[:, 0] - target_q.numpy()[:, 0]) ** 2))
    assert len(model.critic.q_values(latent[:batch], actions)) == 2  # two heads, so 2 * M terms
    np.testing.assert_allclose(loss.item(), expected, rtol=1e-5)


def test_predict_single_and_batch():
    model = small_drq()
    env = PixelPointMassEnv(size=24)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,) and env.action_space.contains(action.astype(np.float32))
    batch = np.stack([obs, env.step(env.action_space.sample())[0]])
    actions, _ = model.predict(batch, deterministic=True)
    assert actions.shape == (2, 2)
    np.testing.assert_allclose(actions[0], action, atol=1e-6)


def test_save_load_round_trip_and_resume(tmp_path):
    model = small_drq(seed=3, learning_starts=30)
    model.learn(80)
    obs = model.replay_buffer.sample(4).observations.cpu().numpy()
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "drq")
    model.save_replay_buffer(tmp_path / "buffer")
    assert not [p for p in os.listdir(tmp_path) if "tmp" in p], "atomic writes leave no temporary file"

    loaded = DrQ.load(tmp_path / "drq.zip", env=PixelPointMassEnv(size=24))
    assert params_equal(model.policy.state_dict(), loaded.policy.state_dict())
    for name in ("actor", "critic"):
        a = getattr(model, name).optimizer.state_dict()
        b = getattr(loaded, name).optimizer.state_dict()
        assert all(th.equal(a["state"][k]["exp_avg"], b["state"][k]["exp_avg"]) for k in a["state"])
    th.testing.assert_close(model.log_ent_coef, loaded.log_ent_coef)
    assert loaded.ent_coef_optimizer.param_groups[0]["betas"] == (0.5, 0.999)
    assert (loaded.n_q_augs, loaded.n_target_augs, loaded.actor_update_interval) == (2, 2, 2)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], actions, atol=1e-6)

    # Inference loading reserves no replay memory; loading the saved buffer restores it exactly.
    assert loaded.replay_buffer.nbytes < 1_000_000
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    n_updates = loaded._n_updates
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded._n_updates == n_updates + 20
    assert loaded.num_timesteps == model.num_timesteps + 20


def test_determinism_same_seed_same_actions():
    def run() -> np.ndarray:
        model = small_drq(seed=7, learning_starts=30)
        model.learn(70)
        env = PixelPointMassEnv(size=24)
        obs, _ = env.reset(seed=1)
        return model.predict(obs, deterministic=False)[0]

    np.testing.assert_array_equal(run(), run())


def test_logs_every_loss_to_tensorboard(tmp_path):
    pytest.importorskip("tensorboard", reason="TensorBoard logs need tensorboard (the zoo extra)")
    for name in ("tqdm", "rich"):  # SB3's progress bar (the zoo extra)
        pytest.importorskip(name, reason="SB3's progress bar needs tqdm and rich (the zoo extra)")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = small_drq(learning_starts=20, tensorboard_log=str(tmp_path))
    model.learn(120, log_interval=1, progress_bar=True)
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    tags = EventAccumulator(str(run_dir)).Reload().Tags()["scalars"]
    for tag in ("train/critic_loss", "train/actor_loss", "train/ent_coef", "train/ent_coef_loss", "train/entropy"):
        assert tag in tags, f"{tag} missing from {tags}"


def test_non_finite_loss_names_term_and_step():
    class NanRewardEnv(PixelPointMassEnv):
        def step(self, action):
            obs, _, terminated, truncated, info = super().step(action)
            return obs, float("nan"), terminated, truncated, info

    model = small_drq(NanRewardEnv(size=24), learning_starts=20)
    with pytest.raises(FloatingPointError, match=r"'critic_loss'.*gradient step 0"):
        model.learn(40)


def test_bf16_fast_path_matches_fp32_on_same_batch():
    space = spaces.Box(0, 255, (9, 84, 84), dtype=np.uint8)
    th.manual_seed(0)
    fp32 = PixelEncoder(space, precision="fp32", channels_last=False)
    fast = PixelEncoder(space, precision="bf16", channels_last=True)
    fast.load_state_dict(fp32.state_dict())
    obs = th.randint(0, 256, (8, 9, 84, 84), dtype=th.uint8)
    reference, latent = fp32(obs), fast(obs)
    assert latent.dtype == th.float32
    # bf16 keeps 8 bits of mantissa: after LayerNorm and tanh the latent agrees to about 0.05.
    assert (latent - reference).abs().max() < 0.1
    assert th.nn.functional.cosine_similarity(latent, reference).min() > 0.99
    loss_ref, loss_fast = reference.square().sum(), latent.square().sum()
    loss_ref.backward()
    loss_fast.backward()
    grad_ref, grad_fast = fp32.convs[0].weight.grad, fast.convs[0].weight.grad
    assert th.nn.functional.cosine_similarity(grad_ref.flatten(), grad_fast.flatten(), dim=0) > 0.98


def test_precision_option_resolution():
    assert resolve_autocast_dtype("fp32", th.device("cpu")) is None
    assert resolve_autocast_dtype("bf16", th.device("cpu")) is th.bfloat16
    with pytest.raises(ValueError, match="precision"):
        resolve_autocast_dtype("fp16x", th.device("cpu"))


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["fp32", "auto"])
def test_drq_learns_point_mass(precision):
    """Return clearly above a random policy after a short run (the goal and the point are visible)."""
    if precision == "auto" and resolve_autocast_dtype("auto", th.device("cpu")) is None:
        pytest.skip("precision 'auto' runs fp32 on this CPU (no native bf16): the same run as the fp32 case")
    learn_point_mass(DrQ, policy_kwargs=dict(net_arch=[128, 128], encoder_kwargs=dict(precision=precision)))


def learn_point_mass(algorithm: type, **kwargs) -> tuple[Any, Monitor, float]:
    """Train ``algorithm`` for 800 steps on the point mass (24x24, 20-step episodes; batch 32, 200 random steps)
    and assert a return clearly above a random policy's (7.6 of a possible 20). At seed 0 every algorithm reached
    17.1-18.4; SVEA, the slowest to learn, 14.7-17.9 over seeds 0-4 (at 600 steps its seed 2 reached only 11.8,
    so 800 it is). ``kwargs`` go to the constructor (``policy_kwargs`` defaults to two 128-unit layers). Returns
    the model, the evaluation env and the random policy's return, for further checks."""
    env = Monitor(PixelPointMassEnv(size=24, episode_steps=20))
    kwargs = {"policy_kwargs": dict(net_arch=[128, 128]), **kwargs}
    model = algorithm("CnnPolicy", env, buffer_size=5000, batch_size=32, learning_starts=200, seed=0, **kwargs)
    eval_env = Monitor(PixelPointMassEnv(size=24, episode_steps=20))
    random_return = float(np.mean([sum(_random_episode(eval_env.unwrapped, seed)) for seed in range(10)]))
    model.learn(800)
    trained_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=10)
    assert trained_return > random_return + 4.0, (trained_return, random_return)
    return model, eval_env, random_return


def _random_episode(env: PixelPointMassEnv, seed: int) -> list[float]:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    rewards, done = [], False
    while not done:
        _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        rewards.append(reward)
        done = terminated or truncated
    return rewards
