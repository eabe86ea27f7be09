"""PAD: the inverse-dynamics head on the shared convolutions, its update, policy adaptation during deployment
(what changes, the loss on a shifted environment, nothing saved is touched, resets, the switch and the
evaluators), persistence, determinism, logging, refusals, learning and tiny runs on the project's environments."""

from __future__ import annotations

import copy
import hashlib

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv
from torch.nn import functional as F

from sb3_dsr import CURL, PAD, AdaptingEvalCallback, DrQ, PolicyAdapter, evaluate_with_adaptation
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.extras import MissingExtraError
from tests.toy_env import PixelPointMassEnv

try:
    import envs  # noqa: F401  (registers the IDs and the footage; the envs extra: tests marked extra("envs"))
except MissingExtraError:
    pass

th.set_num_threads(1)

SMALL = dict(
    buffer_size=2000,
    batch_size=16,
    learning_starts=30,
    policy_kwargs=dict(net_arch=[32], features_dim=16),
    ss_net_arch=[32],
)


def small_pad(env: gym.Env | None = None, **kwargs) -> PAD:
    return PAD("CnnPolicy", env or PixelPointMassEnv(size=24), **{**SMALL, **kwargs})


class FlatEncoder(BaseFeaturesExtractor):
    """An encoder that is not a PixelEncoder: one strided convolution and a projection."""

    def __init__(self, observation_space: spaces.Box, features_dim: int = 16) -> None:
        super().__init__(observation_space, features_dim)
        self.conv = th.nn.Conv2d(observation_space.shape[0], 8, 3, stride=2)
        n_flat = self.conv(th.zeros(1, *observation_space.shape)).numel()
        self.projection = th.nn.Linear(n_flat, features_dim)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.projection(th.relu(self.conv(observations.float() / 255.0)).flatten(1))


def state_equal(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)


def changed_keys(before: dict[str, th.Tensor], after: dict[str, th.Tensor]) -> set[str]:
    return {k for k in before if not th.equal(before[k], after[k])}


def random_transitions(env: PixelPointMassEnv, n: int, seed: int) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """(o_t, a_t, o_{t+1}) under uniform random actions, episodes restarted as they end."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations, actions, next_observations = [], [], []
    for _ in range(n):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        next_obs, _, terminated, truncated, _ = env.step(action)
        observations.append(obs), actions.append(action), next_observations.append(next_obs)
        obs = env.reset()[0] if terminated or truncated else next_obs
    return tuple(th.as_tensor(np.stack(x)) for x in (observations, actions, next_observations))


#: The point moves up to STEP_SIZE * 24 = 7 pixels per step, clearly more than the 4-pixel shifts.
STEP_SIZE = 0.3


@pytest.fixture(scope="module")
def ss_trained_pad() -> PAD:
    """PAD whose inverse-dynamics branch was trained on 1500 random-action transitions of the clean point-mass
    task (SS updates only, 600 minibatches of 64; PAD's learning rates and DrQ's 4-pixel shifts). fp32 and a fixed
    seed, so that the outcome does not depend on the CPU's bf16 support; the actor's log-std is bounded around 0
    so that its sampled actions vary (a varied test episode)."""
    model = PAD(
        "CnnPolicy",
        PixelPointMassEnv(size=24, step_size=STEP_SIZE),
        buffer_size=2000,
        learning_starts=1500,
        seed=2,
        policy_kwargs=dict(
            net_arch=[32], features_dim=32, log_std_bounds=(-1.0, 1.0), encoder_kwargs=dict(precision="fp32")
        ),
        ss_net_arch=[64, 64],
    )
    model.learn(1500)  # random actions only: fills the buffer
    th.manual_seed(2)
    for _ in range(600):
        batch = model.replay_buffer.sample(64)
        loss = model.self_supervised_loss(
            model.augment(batch.observations, 1), model.augment(batch.next_observations, 1), batch.actions
        )
        model.ss_optimizer.zero_grad()
        loss.backward()
        model.ss_optimizer.step()
    return model


# ------------------------------------------------------------------------------ the self-supervised branch


@pytest.mark.slow  # the fixture's training, about 20 s
def test_inverse_head_predicts_the_actions_of_held_out_transitions(ss_trained_pad):
    observations, actions, next_observations = random_transitions(
        PixelPointMassEnv(size=24, step_size=STEP_SIZE), 300, seed=5
    )
    untrained = small_pad(policy_kwargs=dict(net_arch=[32], features_dim=32), ss_net_arch=[64, 64], seed=1)
    with th.no_grad():
        trained_mse = F.mse_loss(ss_trained_pad.predict_actions(observations, next_observations), actions).item()
        untrained_mse = F.mse_loss(untrained.predict_actions(observations, next_observations), actions).item()
    variance = actions.var().item()  # about 1/3: the error of always predicting the mean
    assert trained_mse < 0.5 * variance < untrained_mse, (trained_mse, variance, untrained_mse)


@pytest.mark.parametrize("shared", [None, 2])
def test_head_reads_the_encoders_first_convolutions_and_owns_the_rest(shared):
    model = small_pad(
        ss_shared_layers=shared, seed=0, policy_kwargs=dict(net_arch=[32], encoder_kwargs=dict(precision="fp32"))
    )
    encoder = model.policy.encoder
    n_shared = 4 if shared is None else shared
    images = th.randint(0, 256, (3, 9, 24, 24), dtype=th.uint8)
    x = images.float() / 255.0
    for conv in encoder.conv_layers[:n_shared]:  # the shared trunk, written out
        x = F.relu(F.conv2d(x, conv.weight, conv.bias, stride=conv.stride))
    th.testing.assert_close(model.ss_trunk(images).float(), x, rtol=1e-5, atol=1e-5)
    assert len(model.ss_head.convs) == 4 - n_shared and model.ss_head.features_dim == model.policy.features_dim
    shared_ids = {id(p) for p in model.shared_parameters(encoder)}
    assert shared_ids == {id(p) for conv in encoder.conv_layers[:n_shared] for p in conv.parameters()}
    groups = model.ss_optimizer.param_groups
    assert [g["lr"] for g in groups] == [1e-3, 1e-3]  # PAD's encoder_lr and ss_lr
    assert shared_ids <= {id(p) for p in groups[0]["params"]}
    assert {id(p) for p in model.ss_head.inverse.parameters()} == {id(p) for p in groups[1]["params"]}


def test_ss_update_schedule_reads_the_critics_images_and_trains_shared_convs_branch_and_head():
    """Every ss_update_interval (2) steps, after the SAC updates, the SS loss on the critic's augmented o_t and
    o_{t+1} moves the shared convolutions and the SS branch; not the actor, the Q heads or the projection."""
    model = small_pad(seed=0, learning_starts=20, ss_shared_layers=3)
    events: list[tuple[str, int]] = []
    critic_images: list[tuple[th.Tensor, th.Tensor]] = []
    sac_update, ss_loss = model._sac_update, model.self_supervised_loss

    def recording_sac_update(obs_aug, next_obs_aug, *args):
        critic_images.append((obs_aug.clone(), next_obs_aug.clone()))
        events.append(("sac", model._n_updates))
        sac_update(obs_aug, next_obs_aug, *args)

    def recording_ss_loss(observations, next_observations, actions, **kwargs):
        events.append(("ss", model._n_updates))
        assert th.equal(observations, critic_images[-1][0]) and th.equal(next_observations, critic_images[-1][1])
        return ss_loss(observations, next_observations, actions, **kwargs)

    model._sac_update, model.self_supervised_loss = recording_sac_update, recording_ss_loss
    model.learn(25)  # 5 gradient steps
    assert [step for name, step in events if name == "ss"] == [0, 2, 4]
    assert all(events.index(("sac", s)) < events.index(("ss", s)) for s in (0, 2, 4))

    model.self_supervised_loss = ss_loss
    before = copy.deepcopy(model.policy.state_dict())
    head_before = copy.deepcopy(model.ss_head.state_dict())
    batch = model.replay_buffer.sample(16)
    loss = model.self_supervised_loss(batch.observations, batch.next_observations, batch.actions)
    model.ss_optimizer.zero_grad()
    loss.backward()
    model.ss_optimizer.step()
    changed = changed_keys(before, model.policy.state_dict())
    assert changed == {f"critic.encoder.convs.{2 * i}.{p}" for i in range(3) for p in ("weight", "bias")}
    assert changed_keys(head_before, model.ss_head.state_dict()) == set(head_before)  # own conv, projection, MLP


# ------------------------------------------------------------------------ policy adaptation during deployment


@pytest.mark.parametrize(
    ("shared", "adapt_ss_head"), [(None, False), (2, False), (None, True)], ids=["all-shared", "two-shared", "+head"]
)
def test_adaptation_changes_only_the_shared_conv_layers(shared, adapt_ss_head):
    model = small_pad(seed=0, ss_shared_layers=shared)
    policy_before = copy.deepcopy(model.policy.state_dict())
    head_before = copy.deepcopy(model.ss_head.state_dict())
    adapter = model.adapter(adapt_ss_head=adapt_ss_head)
    evaluate_policy(adapter, Monitor(PixelPointMassEnv(size=24, episode_steps=8, background="test")), 1)
    assert adapter.n_updates == 7  # one per transition; the last one's update would only serve a next step
    n_shared = 4 if shared is None else shared
    expected = {f"critic.encoder.convs.{2 * i}.{p}" for i in range(n_shared) for p in ("weight", "bias")}
    assert changed_keys(policy_before, adapter.adapted_policy(0).state_dict()) == expected
    head_changed = changed_keys(head_before, adapter.adapted_head(0).state_dict())
    assert head_changed == (set(head_before) if adapt_ss_head else set())
    # the model itself is untouched
    assert state_equal(policy_before, model.policy.state_dict())
    assert state_equal(head_before, model.ss_head.state_dict())


@pytest.mark.slow  # with the fixture's training, about 30 s
def test_self_supervised_loss_on_a_shifted_environment_falls(ss_trained_pad):
    """On the point-mass task with test-palette backgrounds (never seen in training), the loss of each new
    transition before the update on it (a prequential loss: that transition was never trained on) is below the
    unadapted model's loss on the same transitions: over three test episodes by a clear margin, and in the second
    half of every episode."""
    model = ss_trained_pad
    adapted_means, unadapted_means = [], []
    for seed in (0, 1, 2):
        adapter = model.adapter(reset="never")
        transitions = []
        update = adapter.update

        def recording_update(index, obs, action, next_obs, update=update, transitions=transitions):
            transitions.append((obs, action, next_obs))
            update(index, obs, action, next_obs)

        adapter.update = recording_update
        th.manual_seed(seed)
        env = PixelPointMassEnv(size=24, background="test", episode_steps=100, step_size=STEP_SIZE)
        env.reset(seed=seed)
        evaluate_policy(adapter, Monitor(env), n_eval_episodes=1, deterministic=False)
        adapted = adapter.loss_history()
        with th.no_grad():
            unadapted = np.array(
                [
                    model.self_supervised_loss(model.augment(o, 32), model.augment(n, 32), a.expand(32, -1)).item()
                    for o, a, n in transitions
                ]
            )
        assert len(adapted) == len(unadapted) == 99
        half = len(adapted) // 2
        assert adapted[half:].mean() < unadapted[half:].mean(), (seed, adapted[half:].mean(), unadapted[half:].mean())
        adapted_means.append(adapted.mean())
        unadapted_means.append(unadapted.mean())
    assert np.mean(adapted_means) < 0.85 * np.mean(unadapted_means), (adapted_means, unadapted_means)


def test_adaptation_leaves_the_saved_model_and_the_replay_buffer_unchanged(tmp_path):
    model = small_pad(seed=0)
    model.learn(60)
    model.save(tmp_path / "pad")
    model.save_replay_buffer(tmp_path / "buffer")
    digests = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp_path.iterdir()}
    states = {name: copy.deepcopy(getattr(model, name).state_dict()) for name in ("policy", "ss_head", "ss_optimizer")}
    buffer = model.replay_buffer
    buffer_before = {
        "frames": buffer.frames.copy(),
        "actions": buffer.actions.copy(),
        "rewards": buffer.rewards.copy(),
        "obs_frame_ids": buffer.obs_frame_ids.copy(),
        "pos": buffer.pos,
        "size": buffer.size(),
    }
    steps, n_updates = model.num_timesteps, model._n_updates
    rewards, _ = evaluate_with_adaptation(
        model, Monitor(PixelPointMassEnv(size=24, background="test", episode_steps=15)), n_eval_episodes=2,
        return_episode_rewards=True,
    )  # fmt: skip
    assert len(rewards) == 2
    assert {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp_path.iterdir()} == digests
    assert state_equal(states["policy"], model.policy.state_dict())
    assert state_equal(states["ss_head"], model.ss_head.state_dict())
    saved_opt, now_opt = states["ss_optimizer"]["state"], model.ss_optimizer.state_dict()["state"]
    assert all(th.equal(saved_opt[k]["exp_avg"], now_opt[k]["exp_avg"]) for k in saved_opt)
    for name in ("frames", "actions", "rewards", "obs_frame_ids"):
        np.testing.assert_array_equal(buffer_before[name], getattr(buffer, name))
    assert (buffer.pos, buffer.size()) == (buffer_before["pos"], buffer_before["size"])
    assert (model.num_timesteps, model._n_updates) == (steps, n_updates)
    loaded = PAD.load(tmp_path / "pad.zip")
    assert state_equal(states["policy"], loaded.policy.state_dict())


def test_episode_reset_and_one_adapted_copy_per_environment():
    model = small_pad(seed=0)
    venv = DummyVecEnv([lambda: PixelPointMassEnv(size=24, episode_steps=6, background="test")] * 2)
    venv.seed(0)
    adapter = model.adapter()  # reset="episode": PAD's eval.py deep-copies the agent per episode
    obs = venv.reset()
    starts = np.ones(2, dtype=bool)
    for step in range(6):
        actions, _ = adapter.predict(obs, episode_start=starts, deterministic=True)
        obs, _, dones, _ = venv.step(actions)
        starts = dones
        if step == 4:
            copies = [adapter.adapted_policy(i) for i in range(2)]
            assert all(c is not model.policy for c in copies) and copies[0] is not copies[1]
            conv0 = [c.encoder.convs[0].weight for c in copies]
            assert not th.equal(conv0[0], conv0[1])  # each env adapts on its own transitions
    assert dones.all()
    adapter.predict(obs, episode_start=starts, deterministic=True)  # first step of the next episodes
    assert all(adapter.adapted_policy(i) is model.policy for i in range(2))  # back to the trained weights
    assert adapter.n_updates == 2 * 5

    carrying = model.adapter(reset="never")
    single = PixelPointMassEnv(size=24, episode_steps=4)
    evaluate_policy(carrying, Monitor(single), n_eval_episodes=2)
    assert carrying.adapted_policy(0) is not model.policy and carrying.n_updates == 2 * 3


def test_the_adaptation_switch_and_the_evaluators(capsys):
    model = small_pad(seed=0, learning_starts=20, verbose=1)

    def eval_env() -> Monitor:
        env = Monitor(PixelPointMassEnv(size=24, episode_steps=10, background="test"))
        env.reset(seed=3)
        return env

    plain = evaluate_policy(model, eval_env(), n_eval_episodes=2, return_episode_rewards=True)
    assert evaluate_with_adaptation(model, eval_env(), 2, return_episode_rewards=True, adapt=False) == plain
    with model.adapting(enabled=False) as adapter:
        assert adapter is None
    with model.adapting(batch_size=4) as adapter:
        assert isinstance(adapter, PolicyAdapter) and adapter.batch_size == 4
        evaluate_policy(model, eval_env(), n_eval_episodes=1)  # model.predict adapts inside the context
        assert adapter.n_updates == 9
    assert model._active_adapter is None
    before = copy.deepcopy(model.policy.state_dict())
    assert evaluate_policy(model, eval_env(), 1)  # outside: plain predict, nothing adapts
    assert state_equal(before, model.policy.state_dict())

    callback = AdaptingEvalCallback(eval_env(), eval_freq=30, n_eval_episodes=1, warn=False, verbose=1)
    model.learn(60, callback=callback)
    out = capsys.readouterr().out
    assert "Eval num_timesteps=60" in out and np.isfinite(callback.last_mean_reward)
    assert out.count("policy adaptation during deployment (PAD): 9 self-supervised updates") == 2
    assert model._active_adapter is None
    off = AdaptingEvalCallback(eval_env(), eval_freq=30, n_eval_episodes=1, warn=False, adapt=False, verbose=1)
    model.learn(30, callback=off)
    assert "policy adaptation" not in capsys.readouterr().out

    # what a patched rl_zoo3.enjoy would do: switch adaptation on after load, off at the end
    adapter = model.start_adapting()
    evaluate_policy(model, eval_env(), n_eval_episodes=1)
    assert model.stop_adapting() is adapter and adapter.n_updates == 9 and model._active_adapter is None


def test_the_mixin_composes_with_the_projects_atomic_eval_callback(tmp_path, capsys):
    """``AdaptationEvalMixin`` on sb3_dsr.zoo.callbacks.AtomicEvalCallback (what rl-zoo3 runs for this package):
    evaluations adapt, and the atomic evaluations.npz is written."""
    from sb3_dsr.pad.adaptation import AdaptationEvalMixin
    from sb3_dsr.zoo.callbacks import AtomicEvalCallback

    class AdaptingAtomicEvalCallback(AdaptationEvalMixin, AtomicEvalCallback):
        pass

    model = small_pad(seed=0, learning_starts=20)
    env = Monitor(PixelPointMassEnv(size=24, episode_steps=10, background="test"))
    callback = AdaptingAtomicEvalCallback(
        env, eval_freq=20, n_eval_episodes=1, log_path=str(tmp_path), warn=False, verbose=1
    )
    model.learn(40, callback=callback)
    with np.load(tmp_path / "evaluations.npz") as evaluations:
        assert evaluations["results"].shape == (2, 1)
    assert capsys.readouterr().out.count("self-supervised updates") == 2


def test_adaptation_is_refused_where_it_does_not_apply():
    for other in (DrQ, CURL):
        model = other("CnnPolicy", PixelPointMassEnv(size=24), buffer_size=100, policy_kwargs=dict(net_arch=[16]))
        with pytest.raises(TypeError, match=rf"{other.__name__} has none\. Train sb3_dsr\.PAD.*evaluate_policy"):
            evaluate_with_adaptation(model, PixelPointMassEnv(size=24))
        with pytest.raises(TypeError, match="self-supervised head"):
            PolicyAdapter(model)
        with pytest.raises(TypeError, match=rf"adapt=True.*{other.__name__} has none"):
            model.learn(2, callback=AdaptingEvalCallback(PixelPointMassEnv(size=24), eval_freq=1, warn=False))
    model = small_pad()
    obs, _ = PixelPointMassEnv(size=24).reset(seed=0)
    with pytest.raises(ValueError, match="needs episode_start"):
        model.adapter().predict(obs)
    with pytest.raises(ValueError, match=r"unknown adaptation option\(s\) \['steps'\]"):
        model.adapter(steps=3)
    with pytest.raises(ValueError, match="reset must be one of"):
        PAD("CnnPolicy", PixelPointMassEnv(size=24), adaptation_kwargs=dict(reset="sometimes"))
    adapter = model.adapter()
    adapter.predict(obs, episode_start=np.ones(1, dtype=bool))
    with pytest.raises(ValueError, match="one adapter per evaluation env"):
        adapter.predict(np.stack([obs, obs]), episode_start=np.ones(2, dtype=bool))
    with pytest.raises(RuntimeError, match="cannot be nested"), model.adapting(), model.adapting():
        pass
    assert model._active_adapter is None


# ----------------------------------------------------------------------------------------- the algorithm


def test_save_load_round_trips_the_head_its_optimizer_and_the_options_and_resumes(tmp_path):
    model = small_pad(seed=3, ss_shared_layers=3, adaptation_kwargs=dict(batch_size=8))
    model.learn(70)
    obs = model.replay_buffer.sample(4).observations.cpu().numpy()
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "pad")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = PAD.load(tmp_path / "pad.zip", env=PixelPointMassEnv(size=24))
    assert state_equal(model.policy.state_dict(), loaded.policy.state_dict())
    assert state_equal(model.ss_head.state_dict(), loaded.ss_head.state_dict())
    saved, restored = model.ss_optimizer.state_dict(), loaded.ss_optimizer.state_dict()
    assert saved["state"] and saved["state"].keys() == restored["state"].keys()
    assert all(th.equal(saved["state"][k]["exp_avg_sq"], restored["state"][k]["exp_avg_sq"]) for k in saved["state"])
    assert loaded.ss_optimizer.param_groups[0]["params"][0] is loaded.policy.encoder.convs[0].weight
    assert (loaded.ss_shared_layers, len(loaded.ss_head.convs), loaded.adaptation_kwargs) == (3, 1, dict(batch_size=8))
    assert loaded.adapter().batch_size == 8
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], actions, atol=1e-6)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    n_updates = loaded._n_updates
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded._n_updates == n_updates + 20 and loaded.num_timesteps == model.num_timesteps + 20


def test_determinism_same_seed_same_actions_and_adaptation():
    def run() -> tuple[np.ndarray, np.ndarray]:
        model = small_pad(seed=7)
        model.learn(60)
        th.manual_seed(0)
        env = Monitor(PixelPointMassEnv(size=24, episode_steps=6, background="test"))
        env.reset(seed=1)
        rewards, _ = evaluate_with_adaptation(model, env, 1, deterministic=False, return_episode_rewards=True)
        return np.asarray(rewards), model.ss_head.inverse[0].weight.detach().numpy().copy()

    (rewards_a, head_a), (rewards_b, head_b) = run(), run()
    np.testing.assert_array_equal(rewards_a, rewards_b)
    np.testing.assert_array_equal(head_a, head_b)


def test_logs_every_loss_to_tensorboard(tmp_path):
    pytest.importorskip("tensorboard", reason="TensorBoard logs need tensorboard (the zoo extra)")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = small_pad(learning_starts=20, tensorboard_log=str(tmp_path))
    model.learn(100, log_interval=1)
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert run_dir.name.startswith("PAD")
    tags = EventAccumulator(str(run_dir)).Reload().Tags()["scalars"]
    for tag in ("critic_loss", "actor_loss", "ent_coef", "ent_coef_loss", "entropy", "inverse_dynamics_loss"):
        assert f"train/{tag}" in tags, f"{tag} missing from {tags}"


class VectorEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (4,), dtype=np.float32)
    action_space = spaces.Box(-1, 1, (1,), dtype=np.float32)


def test_bad_input_is_refused_with_the_fix():
    with pytest.raises(ValueError, match="learns from images"):
        PAD("CnnPolicy", VectorEnv())
    env = PixelPointMassEnv(size=24)
    env.action_space = spaces.Discrete(3)
    with pytest.raises(AssertionError, match="action space"):
        PAD("CnnPolicy", env)
    with pytest.raises(ValueError, match="ss_shared_layers=5, but the encoder has 4 convolutions"):
        small_pad(ss_shared_layers=5)
    with pytest.raises(ValueError, match="shared whole: leave ss_shared_layers=None"):
        small_pad(ss_shared_layers=2, policy_kwargs=dict(net_arch=[16], encoder_class=FlatEncoder))
    with pytest.raises(ValueError, match="ss_update_interval must be >= 1"):
        small_pad(ss_update_interval=0)


def test_an_encoder_without_a_convolutional_trunk_is_shared_whole():
    model = small_pad(policy_kwargs=dict(net_arch=[16], features_dim=16, encoder_class=FlatEncoder), seed=0)
    assert not model.ss_head.convolutional and model.ss_head.features_dim == 16
    assert {id(p) for p in model.shared_parameters(model.policy.encoder)} == {
        id(p) for p in model.policy.encoder.parameters()
    }
    model.learn(40)
    assert np.isfinite(model.logger.name_to_value["train/critic_loss"])
    stats = TrainStats("PAD")
    batch = model.replay_buffer.sample(8)
    model._update(batch, stats)
    assert "inverse_dynamics_loss" in stats.finalize()


@pytest.mark.slow
def test_pad_learns_point_mass():
    """Return clearly above a random policy after a short run, as DrQ's test (same task and budget)."""
    from tests.library.test_drq import learn_point_mass

    model, eval_env, random_return = learn_point_mass(PAD, ss_net_arch=[128, 128])
    adapted_return, _ = evaluate_with_adaptation(model, eval_env, n_eval_episodes=10)
    assert adapted_return > random_return + 4.0, (adapted_return, random_return)


TINY = dict(
    buffer_size=1000,
    batch_size=8,
    learning_starts=100,
    policy_kwargs=dict(net_arch=[64, 64], encoder_kwargs=dict(n_filters=8)),
    ss_net_arch=[64],
)


@pytest.mark.slow
@pytest.mark.extra("envs")
def test_pad_trains_on_distracting_dmc_and_adapts_on_its_test_videos():
    env = gym.make("DistractingDMC-reacher-easy-v0")
    model = PAD("CnnPolicy", env, seed=0, **TINY)
    model.learn(150)
    assert model._n_updates == 50 and model.observation_space.shape == (9, 84, 84)
    assert np.isfinite(model.logger.name_to_value["train/inverse_dynamics_loss"])
    test_env = Monitor(gym.make("DistractingDMC-reacher-easy-v0", videos="test", max_episode_steps=8))
    adapter = model.adapter(batch_size=8)
    evaluate_policy(adapter, test_env, n_eval_episodes=1)
    assert adapter.n_updates == 7 and np.isfinite(adapter.loss_history()).all()


@pytest.mark.slow  # about 20 s, most of it highway-env
@pytest.mark.extra("envs")
def test_pad_trains_and_predicts_on_driving_distracted():
    env = gym.make("DrivingDistracted-v0", distractions="train", max_episode_steps=60)
    model = PAD("CnnPolicy", env, seed=0, **{**TINY, "learning_starts": 60})
    model.learn(100)
    assert model._n_updates == 40 and model.observation_space.shape == (9, 84, 252)
    assert np.isfinite(model.logger.name_to_value["train/inverse_dynamics_loss"])
    obs, _ = env.reset(seed=1)
    assert env.action_space.contains(model.predict(obs)[0])
