"""CURL: InfoNCE against NumPy, the momentum key encoder, the update schedule, the crop option, persistence,
determinism, logging, refusals, learning on the small pixel task and tiny runs on the project's environments."""

from __future__ import annotations

import copy
import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import NatureCNN

from sb3_dsr import CURL
from sb3_dsr.augmentations import center_crop, cropped_copies
from sb3_dsr.common.baseline import CenterCropEncoder
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.curl.contrastive import BilinearSimilarity, info_nce_loss
from sb3_dsr.drq.policies import PixelEncoder
from sb3_dsr.extras import MissingExtraError
from tests.toy_env import PixelPointMassEnv

try:
    import envs  # noqa: F401  (registers the IDs and the footage; the envs extra: tests marked extra("envs"))
except MissingExtraError:
    pass

th.set_num_threads(1)

SMALL = dict(buffer_size=2000, batch_size=16, learning_starts=30, policy_kwargs=dict(net_arch=[32], features_dim=16))


def small_curl(env: gym.Env | None = None, **kwargs) -> CURL:
    return CURL("CnnPolicy", env or PixelPointMassEnv(size=24), **{**SMALL, **kwargs})


def state_equal(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)


def numpy_info_nce(queries: np.ndarray, keys: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """CURL's logits and loss written out in float64: q_i^T W k_j minus the row max, cross-entropy with label i."""
    logits = np.einsum("il,lm,jm->ij", queries, w, keys)
    logits = logits - logits.max(axis=1, keepdims=True)
    log_softmax = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    return logits, float(-np.mean(np.diag(log_softmax)))


def test_info_nce_logits_and_loss_match_numpy():
    rng = np.random.default_rng(0)
    queries, keys = rng.normal(size=(12, 7)), rng.normal(size=(12, 7))
    similarity = BilinearSimilarity(7)
    with th.no_grad():
        similarity.W.copy_(th.as_tensor(rng.normal(size=(7, 7))))
    logits = similarity(th.as_tensor(queries, dtype=th.float32), th.as_tensor(keys, dtype=th.float32))
    expected_logits, expected_loss = numpy_info_nce(queries, keys, similarity.W.detach().double().numpy())
    np.testing.assert_allclose(logits.detach().numpy(), expected_logits, rtol=1e-5, atol=1e-5)
    assert (logits.detach().max(dim=1).values == 0).all()  # the row max is subtracted
    np.testing.assert_allclose(info_nce_loss(logits).item(), expected_loss, rtol=1e-5)
    # W starts uniform in [0, 1), as torch.rand in CURL's code
    fresh = BilinearSimilarity(50).W.detach()
    assert fresh.min() >= 0 and fresh.max() < 1 and 0.4 < fresh.mean() < 0.6


def test_model_logits_are_queries_of_the_critic_encoder_against_keys_of_the_target_encoder():
    model = small_curl(seed=0)
    images = th.randint(0, 256, (6, 9, 24, 24), dtype=th.uint8)
    positives = th.randint(0, 256, (6, 9, 24, 24), dtype=th.uint8)
    logits = model.contrastive_logits(images, positives)
    with th.no_grad():
        queries = model.policy.encoder(images).double().numpy()
        keys = model.critic_target.encoder(positives).double().numpy()
    expected, _ = numpy_info_nce(queries, keys, model.similarity.W.detach().double().numpy())
    np.testing.assert_allclose(logits.detach().numpy(), expected, rtol=1e-4, atol=1e-4)
    assert model.query_encoder is model.critic.encoder and model.key_encoder is model.critic_target.encoder
    logits.sum().backward()  # the gradient reaches the query encoder and W, never the key encoder
    assert model.similarity.W.grad is not None
    assert all(p.grad is not None for p in model.query_encoder.parameters() if p.requires_grad)
    assert all(p.grad is None for p in model.key_encoder.parameters())


def test_key_encoder_is_the_ema_of_the_query_encoder_at_encoder_tau():
    model = small_curl(seed=0, learning_starts=20)
    model.learn(40)  # the critic and the target have moved apart
    query, key = model.query_encoder.state_dict(), copy.deepcopy(model.key_encoder.state_dict())
    heads, target_heads = (
        model.critic.q_networks.state_dict(),
        copy.deepcopy(model.critic_target.q_networks.state_dict()),
    )
    model._n_updates = 0  # a target-update step
    model._update_target_if_due()
    for name, value in model.key_encoder.state_dict().items():
        th.testing.assert_close(value, 0.95 * key[name] + 0.05 * query[name])  # CURL's encoder_tau = 0.05
    for name, value in model.critic_target.q_networks.state_dict().items():
        th.testing.assert_close(value, 0.99 * target_heads[name] + 0.01 * heads[name])  # Q heads: tau = 0.01
    before = copy.deepcopy(model.key_encoder.state_dict())
    model._n_updates = 1  # not a target-update step (interval 2)
    model._update_target_if_due()
    assert state_equal(before, model.key_encoder.state_dict())


def test_update_schedule_and_the_anchor_is_the_critics_augmented_observation():
    """CURL's order per gradient step: critic (and actor/target when due), then the contrastive update every
    ``contrastive_update_interval`` steps, whose anchors are the critic's augmented observations."""
    model = small_curl(seed=0, learning_starts=20, contrastive_update_interval=3)
    events: list[tuple[str, int]] = []
    critic_images: list[th.Tensor] = []
    sac_update, contrastive_step, update_target = (
        model._sac_update,
        model._contrastive_step,
        model._update_target_if_due,
    )

    def recording_sac_update(obs_aug, *args):
        critic_images.append(obs_aug.clone())
        events.append(("sac", model._n_updates))
        sac_update(obs_aug, *args)

    def recording_contrastive_step(anchors, positives, stats):
        events.append(("contrastive", model._n_updates))
        assert th.equal(anchors, critic_images[-1][: anchors.shape[0]])
        assert not th.equal(anchors, positives)  # a second, independent augmentation
        contrastive_step(anchors, positives, stats)

    def recording_update_target():
        events.append(("target", model._n_updates))
        update_target()

    model._sac_update, model._contrastive_step = recording_sac_update, recording_contrastive_step
    model._update_target_if_due = recording_update_target
    model.learn(27)  # 7 gradient steps
    assert [step for name, step in events if name == "contrastive"] == [0, 3, 6]
    assert [step for name, step in events if name == "target"] == list(range(7))  # due at the even ones
    for step in (0, 3, 6):
        assert events.index(("sac", step)) < events.index(("target", step)) < events.index(("contrastive", step))


@pytest.mark.parametrize("encoder_steps", [1, 2])
def test_contrastive_step_trains_w_and_query_encoder_and_steps_the_encoder_once_or_twice(encoder_steps):
    """One contrastive update moves W and the query encoder, not the key encoder, the Q heads or the actor; with
    CURL's two optimisers on the encoder (contrastive_encoder_steps=2) its first Adam step is twice the single one."""
    model = small_curl(seed=0, contrastive_encoder_steps=encoder_steps)
    reference = small_curl(seed=0, contrastive_encoder_steps=1)
    assert state_equal(model.policy.state_dict(), reference.policy.state_dict())
    th.manual_seed(1)
    anchors = th.randint(0, 256, (16, 9, 24, 24), dtype=th.uint8)
    positives = th.randint(0, 256, (16, 9, 24, 24), dtype=th.uint8)
    frozen = {name: copy.deepcopy(getattr(model, name).state_dict()) for name in ("actor", "critic_target")} | {
        "q": copy.deepcopy(model.critic.q_networks.state_dict())
    }
    deltas = []
    for algo in (model, reference):
        before = {k: v.clone() for k, v in algo.query_encoder.state_dict().items()}
        w_before = algo.similarity.W.detach().clone()
        algo._contrastive_step(anchors, positives, TrainStats("CURL"))
        assert not th.equal(w_before, algo.similarity.W)
        deltas.append({k: algo.query_encoder.state_dict()[k] - before[k] for k in before})
    assert state_equal(frozen["actor"], model.actor.state_dict())
    assert state_equal(frozen["critic_target"], model.critic_target.state_dict())
    assert state_equal(frozen["q"], model.critic.q_networks.state_dict())
    weight = "convs.0.weight"
    assert deltas[0][weight].abs().sum() > 0
    th.testing.assert_close(deltas[0][weight], encoder_steps * deltas[1][weight], rtol=1e-3, atol=1e-7)


def test_cropped_copies_and_center_crop_against_numpy():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (3, 6, 20, 22), dtype=np.uint8)
    offsets = th.as_tensor([[0, 0], [3, 5], [4, 1], [1, 7], [2, 2], [0, 6]])  # 2 copies of 3 images
    crops = cropped_copies(th.as_tensor(images), (16, 15), n_copies=2, offsets=offsets)
    assert crops.shape == (6, 6, 16, 15) and crops.is_contiguous(memory_format=th.channels_last)
    for row, (top, left) in enumerate(offsets.tolist()):
        np.testing.assert_array_equal(crops[row].numpy(), images[row % 3, :, top : top + 16, left : left + 15])
    drawn = cropped_copies(th.as_tensor(images), 16, n_copies=400).numpy()
    # corners drawn in [0, H - h) x [0, W - w), the references' range: every crop is one of those windows
    windows = {(t, lf): images[:, :, t : t + 16, lf : lf + 16] for t in range(4) for lf in range(6)}
    used = set()
    for row, crop in enumerate(drawn):
        match = [k for k, w in windows.items() if np.array_equal(w[row % 3], crop)]
        assert match, "a crop outside [0, H - size) x [0, W - size)"
        used.update(match)
    assert len(used) == len(windows)
    np.testing.assert_array_equal(center_crop(th.as_tensor(images), 16).numpy(), images[:, :, 2:18, 3:19])
    with pytest.raises(ValueError, match="render the frames"):
        cropped_copies(th.as_tensor(images), 21)


def test_crop_option_trains_on_random_crops_and_acts_on_the_centre_crop():
    """augmentation="crop": CURL's random 84-of-100 crop, here 24 of 28: the encoder is built for the crop and
    the policy acts on the centre window of the rendered frames."""
    env = PixelPointMassEnv(size=28)
    model = small_curl(env, augmentation="crop", crop_size=24, seed=0)
    assert isinstance(model.policy.encoder, CenterCropEncoder)
    assert model.augment(th.zeros((5, 9, 28, 28), dtype=th.uint8), 2).shape == (10, 9, 24, 24)
    model.learn(60)
    assert np.isfinite(model.logger.name_to_value["train/curl_loss"])
    obs, _ = env.reset(seed=0)
    plain = PixelEncoder(spaces.Box(0, 255, (9, 24, 24), np.uint8), 16)
    plain.load_state_dict(model.policy.encoder.state_dict())
    with th.no_grad():
        latent = model.policy.encoder(th.as_tensor(obs[None]))
        expected = plain(th.as_tensor(obs[None, :, 2:26, 2:26]))
    th.testing.assert_close(latent, expected)
    action, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        expected_action = th.tanh(model.actor.distribution_params(expected)[0])[0].numpy()
    np.testing.assert_allclose(action, expected_action, atol=1e-5)

    with pytest.raises(ValueError, match=r"frames are 20x20\. Render them larger"):
        small_curl(PixelPointMassEnv(size=20), augmentation="crop", crop_size=24)
    with pytest.raises(ValueError, match="needs a PixelEncoder"):
        small_curl(env, augmentation="crop", crop_size=24, policy_kwargs=dict(encoder_class=NatureCNN))


def test_temperature_has_its_own_fixed_learning_rate():
    model = small_curl(seed=0, learning_rate=lambda progress: 1e-3 * progress, learning_starts=20)
    model.learn(40)
    assert model.ent_coef_optimizer.param_groups[0]["lr"] == 1e-4  # CURL's alpha_lr, not scheduled
    assert model.ent_coef_optimizer.param_groups[0]["betas"] == (0.5, 0.999)
    assert model.actor.optimizer.param_groups[0]["lr"] < 1e-3  # the schedule moves actor and critic
    assert model.contrastive_optimizer.param_groups[0]["lr"] == 1e-3  # CURL's encoder_lr, fixed
    follows = small_curl(ent_coef_lr=None, learning_rate=lambda progress: 1e-3 * progress, learning_starts=20)
    follows.learn(40)
    assert follows.ent_coef_optimizer.param_groups[0]["lr"] == follows.actor.optimizer.param_groups[0]["lr"]


def test_save_load_round_trips_w_and_both_contrastive_optimizers_and_resumes(tmp_path):
    model = small_curl(seed=3)
    model.learn(70)
    obs = model.replay_buffer.sample(4).observations.cpu().numpy()
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "curl")
    model.save_replay_buffer(tmp_path / "buffer")
    assert not [p for p in os.listdir(tmp_path) if "tmp" in p]
    loaded = CURL.load(tmp_path / "curl.zip", env=PixelPointMassEnv(size=24))
    assert state_equal(model.policy.state_dict(), loaded.policy.state_dict())
    assert th.equal(model.similarity.W, loaded.similarity.W)
    for name in ("contrastive_optimizer", "contrastive_encoder_optimizer", "ent_coef_optimizer"):
        saved, restored = getattr(model, name).state_dict(), getattr(loaded, name).state_dict()
        assert saved["state"].keys() == restored["state"].keys() and saved["state"]
        assert all(th.equal(saved["state"][k]["exp_avg"], restored["state"][k]["exp_avg"]) for k in saved["state"])
        assert saved["param_groups"][0]["lr"] == restored["param_groups"][0]["lr"]
    # the optimisers hold the loaded model's own parameters
    assert loaded.contrastive_optimizer.param_groups[0]["params"][0] is loaded.similarity.W
    assert loaded.contrastive_encoder_optimizer.param_groups[0]["params"][0] is loaded.policy.encoder.convs[0].weight
    assert (loaded.encoder_tau, loaded.ent_coef_lr, loaded.contrastive_encoder_steps) == (0.05, 1e-4, 2)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], actions, atol=1e-6)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    n_updates = loaded._n_updates
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded._n_updates == n_updates + 20 and loaded.num_timesteps == model.num_timesteps + 20
    single = small_curl(contrastive_encoder_steps=1)
    single.save(tmp_path / "single")
    assert CURL.load(tmp_path / "single.zip").contrastive_encoder_optimizer is None


def test_determinism_same_seed_same_actions_and_w():
    def run() -> tuple[np.ndarray, th.Tensor]:
        model = small_curl(seed=7)
        model.learn(60)
        obs, _ = PixelPointMassEnv(size=24).reset(seed=1)
        return model.predict(obs, deterministic=False)[0], model.similarity.W.detach().clone()

    (actions_a, w_a), (actions_b, w_b) = run(), run()
    np.testing.assert_array_equal(actions_a, actions_b)
    assert th.equal(w_a, w_b)


def test_logs_every_loss_to_tensorboard(tmp_path):
    pytest.importorskip("tensorboard", reason="TensorBoard logs need tensorboard (the zoo extra)")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = small_curl(learning_starts=20, tensorboard_log=str(tmp_path))
    model.learn(100, log_interval=1)
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert run_dir.name.startswith("CURL")
    tags = EventAccumulator(str(run_dir)).Reload().Tags()["scalars"]
    for tag in ("critic_loss", "actor_loss", "ent_coef", "ent_coef_loss", "entropy", "curl_loss", "curl_accuracy"):
        assert f"train/{tag}" in tags, f"{tag} missing from {tags}"


class VectorEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (4,), dtype=np.float32)
    action_space = spaces.Box(-1, 1, (1,), dtype=np.float32)


def test_bad_input_is_refused_with_the_fix():
    with pytest.raises(ValueError, match="learns from images"):
        CURL("CnnPolicy", VectorEnv())
    env = PixelPointMassEnv(size=24)
    env.action_space = spaces.Discrete(3)
    with pytest.raises(AssertionError, match="action space"):
        CURL("CnnPolicy", env)
    with pytest.raises(ValueError, match="contrastive_encoder_steps must be 1 .* or 2"):
        small_curl(contrastive_encoder_steps=3)
    with pytest.raises(ValueError, match="contrastive_update_interval must be >= 1"):
        small_curl(contrastive_update_interval=0)
    with pytest.raises(ValueError, match="unknown augmentation 'flip'"):
        small_curl(augmentation="flip")
    with pytest.raises(ValueError, match="encoder_tau must be in"):
        small_curl(encoder_tau=1.5)


@pytest.mark.slow
def test_curl_learns_point_mass():
    """Return clearly above a random policy after a short run, as DrQ's test (same task and budget)."""
    from tests.library.test_drq import learn_point_mass

    learn_point_mass(CURL)


TINY = dict(
    buffer_size=1000,
    batch_size=8,
    learning_starts=100,
    policy_kwargs=dict(net_arch=[64, 64], encoder_kwargs=dict(n_filters=8)),
)


@pytest.mark.slow
@pytest.mark.extra("envs")
def test_curl_trains_and_predicts_on_distracting_dmc_reacher():
    env = gym.make("DistractingDMC-reacher-easy-v0")
    model = CURL("CnnPolicy", env, seed=0, **TINY)
    model.learn(150)
    assert model._n_updates == 50 and model.observation_space.shape == (9, 84, 84)
    assert np.isfinite(model.logger.name_to_value["train/curl_loss"])
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(model.predict(obs, deterministic=True)[0])


@pytest.mark.slow  # about 20 s, most of it highway-env
@pytest.mark.extra("envs")
def test_curl_trains_and_predicts_on_driving_distracted():
    env = gym.make("DrivingDistracted-v0", distractions="train", max_episode_steps=60)
    model = CURL("CnnPolicy", env, seed=0, **{**TINY, "learning_starts": 60})
    model.learn(100)
    assert model._n_updates == 40 and model.observation_space.shape == (9, 84, 252)
    assert np.isfinite(model.logger.name_to_value["train/curl_loss"])
    obs, _ = env.reset(seed=1)
    assert env.action_space.contains(model.predict(obs)[0])
