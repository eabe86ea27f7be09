"""SVEA: the strong augmentations against NumPy, the critic loss against a hand computation (both of DMC-GB's
ways of computing it), the target and the actor never seeing the strong augmentation, persistence, determinism,
logging, refusals, learning on the small pixel task and a tiny rl-zoo3 run on walker-walk."""

from __future__ import annotations

import copy
import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_dsr import SVEA
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.extras import MissingExtraError
from sb3_dsr.svea.augmentations import FootageOverlay, RandomConvolution, overlay, random_conv
from sb3_dsr.svea.losses import svea_critic_loss
from tests.subprocesses import TINY_NET, finish, start
from tests.toy_env import PixelPointMassEnv

try:
    import envs  # noqa: F401  (registers the IDs and the footage; the envs extra: tests marked extra("envs"))
except MissingExtraError:
    pass

th.set_num_threads(1)

SMALL = dict(buffer_size=2000, batch_size=16, learning_starts=30, policy_kwargs=dict(net_arch=[32], features_dim=16))
FP32 = dict(net_arch=[32], features_dim=16, encoder_kwargs=dict(precision="fp32"))


def small_svea(env: gym.Env | None = None, **kwargs) -> SVEA:
    return SVEA("CnnPolicy", env or PixelPointMassEnv(size=24), **{**SMALL, **kwargs})


def invert(images: th.Tensor) -> th.Tensor:
    """A strong augmentation that changes every pixel (so a target computed from it would differ)."""
    return 255 - images


def state_equal(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)


# ------------------------------------------------------------------------------------ strong augmentations


def numpy_random_conv(images: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """DMC-GB's random_conv in float64: per image one (out, in, 3, 3) kernel on every RGB frame of its stack,
    pixels / 255, edge padding 1, cross-correlation, sigmoid, * 255."""
    batch, channels, height, width = images.shape
    x = images.astype(np.float64).reshape(batch, channels // 3, 3, height, width) / 255.0
    padded = np.pad(x, ((0, 0), (0, 0), (0, 0), (1, 1), (1, 1)), mode="edge")
    out = np.zeros_like(x)
    for dr in range(3):
        for dc in range(3):
            window = padded[..., dr : dr + height, dc : dc + width]  # (B, k, in, H, W)
            out += np.einsum("boi,bkihw->bkohw", weights[..., dr, dc], window)
    return (255.0 / (1.0 + np.exp(-out))).reshape(batch, channels, height, width)


def test_random_conv_against_numpy_one_kernel_per_image_shared_by_its_frames():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (4, 9, 11, 13), dtype=np.uint8)
    weights = rng.normal(size=(4, 3, 3, 3, 3))
    out = random_conv(th.as_tensor(images), th.as_tensor(weights, dtype=th.float32))
    assert out.dtype == th.uint8 and out.shape == images.shape
    np.testing.assert_allclose(out.numpy(), numpy_random_conv(images, weights), atol=0.5 + 1e-3)  # rounded
    # drawn kernels: one per image (two copies of an image come out different), the same for all its frames
    frame = rng.integers(0, 256, (1, 3, 11, 13), dtype=np.uint8)
    stack = th.as_tensor(np.tile(frame, (2, 3, 1, 1)))  # 2 images, each 3 identical frames
    drawn = random_conv(stack, generator=th.Generator().manual_seed(1))
    assert not th.equal(drawn[0], drawn[1])
    assert th.equal(drawn[:, 0:3], drawn[:, 3:6]) and th.equal(drawn[:, 0:3], drawn[:, 6:9])
    again = random_conv(stack, generator=th.Generator().manual_seed(1))
    assert th.equal(drawn, again)
    # a stack that is not of RGB frames is one frame of all its channels (2 -> 2 kernels)
    two = th.as_tensor(rng.integers(0, 256, (3, 2, 8, 8), dtype=np.uint8))
    assert RandomConvolution()(two).shape == (3, 2, 8, 8)


@pytest.mark.extra("envs")
def test_overlay_against_numpy_and_footage_frames_from_the_training_videos():
    from envs.videos import resized_videos

    rng = np.random.default_rng(1)
    images = rng.integers(0, 256, (3, 6, 10, 12), dtype=np.uint8)
    backgrounds = rng.integers(0, 256, (3, 3, 10, 12), dtype=np.uint8)
    out = overlay(th.as_tensor(images), th.as_tensor(backgrounds), alpha=0.3)
    expected = 0.7 * images + 0.3 * np.tile(backgrounds, (1, 2, 1, 1))
    np.testing.assert_allclose(out.numpy(), expected, atol=0.5 + 1e-3)
    # FootageOverlay: each image is blended 50/50 with one frame of the training footage at its size
    augmentation = FootageOverlay()
    frames = augmentation.frames(10, 12, th.device("cpu"))
    footage = np.concatenate([np.asarray(v) for v in resized_videos("train", (10, 12))]).transpose(0, 3, 1, 2)
    np.testing.assert_array_equal(frames.numpy(), footage)
    th.manual_seed(0)
    blended = augmentation(th.as_tensor(images)).numpy()
    for image, result in zip(images, blended, strict=True):
        candidates = np.rint(0.5 * image[None] + 0.5 * np.tile(footage, (1, 2, 1, 1)))  # (N, 6, H, W)
        assert (np.abs(candidates - result[None]) <= 1).all(axis=(1, 2, 3)).any(), "not a frame of the footage"
    assert augmentation._frames and augmentation.__getstate__()["_frames"] == {}  # loaded again, not pickled
    with pytest.raises(ValueError, match="stacked RGB frames"):
        augmentation(th.zeros((2, 4, 10, 12), dtype=th.uint8))


# ------------------------------------------------------------------------------------------ the critic loss


def test_svea_loss_matches_a_hand_computation_and_both_of_dmcgbs_forms():
    """alpha * sum_heads sum_copies mean_b (Q - y)^2 on the shifted stream plus beta * the same on the strong
    stream; with alpha == beta, DMC-GB's concatenated form (alpha + beta) * sum_heads mean over 2B is equal."""
    rng = np.random.default_rng(2)
    batch, copies = 5, 2
    q_shifted = [rng.normal(size=(copies * batch, 1)) for _ in range(2)]
    q_strong = [rng.normal(size=(copies * batch, 1)) for _ in range(2)]
    target = rng.normal(size=(batch, 1))

    def term(qs: list[np.ndarray]) -> float:
        return sum(((q.reshape(copies, batch) - target.reshape(1, batch)) ** 2).mean(axis=1).sum() for q in qs)

    as_tensors = [[th.as_tensor(q) for q in qs] for qs in (q_shifted, q_strong)]
    loss = svea_critic_loss(*as_tensors, th.as_tensor(target), alpha=0.3, beta=0.9)
    np.testing.assert_allclose(loss.shifted.item(), term(q_shifted))
    np.testing.assert_allclose(loss.strong.item(), term(q_strong))
    np.testing.assert_allclose(loss.total.item(), 0.3 * term(q_shifted) + 0.9 * term(q_strong))
    # DMC-GB with svea_alpha == svea_beta (one copy): (alpha + beta) * (mse(Q1, y) + mse(Q2, y)) over [s, s_aug]
    one = [[q[:batch] for q in qs] for qs in (q_shifted, q_strong)]
    concatenated = sum(
        np.mean((np.concatenate([a, b]) - np.concatenate([target, target])) ** 2) for a, b in zip(*one, strict=True)
    )
    equal = svea_critic_loss(*[[th.as_tensor(q) for q in qs] for qs in one], th.as_tensor(target), 0.5, 0.5)
    np.testing.assert_allclose(equal.total.item(), (0.5 + 0.5) * concatenated)


def test_a_steps_critic_loss_is_the_hand_computed_objective_on_the_shifted_and_the_strong_images():
    model = small_svea(
        seed=0, augmentation_pad=0, strong_augmentation=invert, svea_alpha=0.3, svea_beta=0.7, policy_kwargs=FP32
    )
    model.learn(40)
    batch = model.replay_buffer.sample(8)
    critic = copy.deepcopy(model.critic)  # the weights the step's loss is computed with
    targets = []
    target_q = model._target_q

    def recording_target_q(*args):
        targets.append(target_q(*args))
        return targets[-1]

    model._target_q = recording_target_q
    stats = TrainStats("SVEA")
    model._update(batch, stats)
    (target,) = targets
    target = target.numpy()
    with th.no_grad():  # a shift of 0 pixels leaves the observation as it is
        q_shifted = [q.numpy() for q in critic(batch.observations, batch.actions)]
        q_strong = [q.numpy() for q in critic(255 - batch.observations, batch.actions)]
    shifted = sum(np.mean((q - target) ** 2) for q in q_shifted)
    strong = sum(np.mean((q - target) ** 2) for q in q_strong)
    logged = stats.finalize()
    np.testing.assert_allclose(logged["critic_loss_shifted"], shifted, rtol=1e-5)
    np.testing.assert_allclose(logged["critic_loss_strong"], strong, rtol=1e-5)
    np.testing.assert_allclose(logged["critic_loss"], 0.3 * shifted + 0.7 * strong, rtol=1e-5)
    assert abs(shifted - strong) > 1e-3  # the two streams differ, so the weights matter


class RecordingInversion:
    """:func:`invert`, recording every batch it is given."""

    def __init__(self) -> None:
        self.inputs: list[th.Tensor] = []

    def __call__(self, images: th.Tensor) -> th.Tensor:
        self.inputs.append(images.clone())
        return invert(images)


def test_the_target_and_the_actor_never_see_the_strong_augmentation():
    """The strong augmentation (here an inversion, which would change the target) is applied to the critic's
    shifted observations only: the target is computed from the shifted next observations, the actor from the
    shifted observations."""
    strong = RecordingInversion()
    model = small_svea(seed=1, augmentation_pad=0, strong_augmentation=strong, learning_starts=20, policy_kwargs=FP32)
    checked = {"target": 0, "critic": 0, "actor": 0}
    raw: dict[str, th.Tensor] = {}
    critic_latents: list[th.Tensor] = []
    update, target_q, q_values, actor_step = (
        model._update,
        model._target_q,
        model.critic.q_values,
        model._actor_and_temperature_step,
    )

    def recording_update(data, *args):
        raw.update(observations=data.observations, next_observations=data.next_observations)
        update(data, *args)
        assert th.equal(strong.inputs[-1], data.observations)  # the strong augmentation of the (shifted) observations

    def recording_target_q(next_latent, next_target_latent, *args):
        with th.no_grad():
            online, target = model.policy.encoder, model.critic_target.encoder
            expected = online(raw["next_observations"]), target(raw["next_observations"])
            if_strong = online(invert(raw["next_observations"]))
        th.testing.assert_close(next_latent, expected[0])
        th.testing.assert_close(next_target_latent, expected[1])
        assert not th.allclose(next_latent, if_strong, atol=1e-3)  # the check would catch a strong target
        checked["target"] += 1
        return target_q(next_latent, next_target_latent, *args)

    def recording_q_values(latent, actions):
        batch = raw["observations"].shape[0]
        if latent.shape[0] == 2 * batch:  # the critic loss's call (the actor's has one row per observation)
            with th.no_grad():
                expected = model.policy.encoder(th.cat([raw["observations"], invert(raw["observations"])]))
            th.testing.assert_close(latent.detach(), expected)  # shifted stream first, then the strong one
            critic_latents.append(latent.detach()[:batch].clone())
            checked["critic"] += 1
        return q_values(latent, actions)

    def recording_actor_step(latent, *args):
        assert th.equal(latent, critic_latents[-1])  # the shifted observations' latent
        checked["actor"] += 1
        return actor_step(latent, *args)

    model._update, model._target_q = recording_update, recording_target_q
    model.critic.q_values, model._actor_and_temperature_step = recording_q_values, recording_actor_step
    model.learn(25)  # 5 gradient steps
    assert checked == {"target": 5, "critic": 5, "actor": 3}
    assert len(strong.inputs) == 5


def test_the_strong_augmentation_is_applied_to_the_critics_shifted_images():
    """With DrQ's 4-pixel shifts: the images of the strong stream are tau of the very shifted copies the
    shifted stream holds (n_q_augs of them)."""
    strong = RecordingInversion()
    model = small_svea(seed=2, strong_augmentation=strong, n_q_augs=2, learning_starts=20)
    critic_inputs: list[th.Tensor] = []

    def record_critic_images(encoder, inputs):  # the critic's encoder pass holds both streams: 2 * M * B images
        if inputs[0].shape[0] == 4 * model.batch_size:
            critic_inputs.append(inputs[0].clone())

    model.policy.encoder.register_forward_pre_hook(record_critic_images)
    model.learn(23)
    for images, shifted in zip(critic_inputs, strong.inputs, strict=True):
        assert images.shape[0] == 2 * shifted.shape[0] == 4 * model.batch_size
        assert th.equal(images[: len(shifted)], shifted) and th.equal(images[len(shifted) :], invert(shifted))


# ------------------------------------------------------------------------- persistence, logging, refusals


@pytest.mark.extra("envs")  # the overlay draws from the footage that import envs registers
def test_save_load_round_trips_the_settings_and_optimisers_and_resumes(tmp_path):
    model = small_svea(
        seed=3, svea_alpha=0.25, strong_augmentation="overlay", strong_augmentation_kwargs=dict(alpha=0.4)
    )
    model.learn(70)
    obs = model.replay_buffer.sample(4).observations.cpu().numpy()
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "svea")
    model.save_replay_buffer(tmp_path / "buffer")
    with zipfile.ZipFile(tmp_path / "svea.zip") as archive:
        data = json.loads(archive.read("data"))
    assert "_strong_augment" not in data  # rebuilt, not stored
    loaded = SVEA.load(tmp_path / "svea.zip", env=PixelPointMassEnv(size=24))
    assert state_equal(model.policy.state_dict(), loaded.policy.state_dict())
    for saved, restored in zip(model._optimizers(), loaded._optimizers(), strict=True):  # actor, critic
        a, b = saved.state_dict()["state"], restored.state_dict()["state"]
        assert a.keys() == b.keys() and a and all(th.equal(a[k]["exp_avg"], b[k]["exp_avg"]) for k in a)
    a, b = model.ent_coef_optimizer.state_dict(), loaded.ent_coef_optimizer.state_dict()
    assert th.equal(a["state"][0]["exp_avg"], b["state"][0]["exp_avg"]) and b["param_groups"][0]["lr"] == 1e-4
    assert (loaded.svea_alpha, loaded.svea_beta, loaded.strong_augmentation) == (0.25, 0.5, "overlay")
    assert isinstance(loaded._strong_augment, FootageOverlay) and loaded._strong_augment.alpha == 0.4
    assert (loaded.encoder_tau, loaded.ent_coef_lr, loaded.policy.features_dim) == (0.05, 1e-4, 16)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], actions, atol=1e-6)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    n_updates = loaded._n_updates
    loaded.learn(20, reset_num_timesteps=False)
    assert loaded._n_updates == n_updates + 20 and loaded.num_timesteps == model.num_timesteps + 20
    assert np.isfinite(loaded.logger.name_to_value["train/critic_loss_strong"])
    custom = small_svea(strong_augmentation=invert)
    custom.save(tmp_path / "custom")
    assert SVEA.load(tmp_path / "custom.zip")._strong_augment is invert


def test_determinism_same_seed_same_actions_and_critic():
    def run() -> tuple[np.ndarray, dict[str, th.Tensor]]:
        model = small_svea(seed=7)
        model.learn(60)
        obs, _ = PixelPointMassEnv(size=24).reset(seed=1)
        return model.predict(obs, deterministic=False)[0], copy.deepcopy(model.critic.state_dict())

    (actions_a, critic_a), (actions_b, critic_b) = run(), run()
    np.testing.assert_array_equal(actions_a, actions_b)
    assert state_equal(critic_a, critic_b)


def test_logs_every_loss_to_tensorboard(tmp_path):
    pytest.importorskip("tensorboard", reason="TensorBoard logs need tensorboard (the zoo extra)")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = small_svea(learning_starts=20, tensorboard_log=str(tmp_path))
    model.learn(100, log_interval=1)
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert run_dir.name.startswith("SVEA")
    tags = EventAccumulator(str(run_dir)).Reload().Tags()["scalars"]
    for tag in (
        "critic_loss",
        "critic_loss_shifted",
        "critic_loss_strong",
        "actor_loss",
        "ent_coef",
        "ent_coef_loss",
        "entropy",
    ):
        assert f"train/{tag}" in tags, f"{tag} missing from {tags}"


class VectorEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (4,), dtype=np.float32)
    action_space = spaces.Box(-1, 1, (1,), dtype=np.float32)


def test_bad_input_is_refused_with_the_fix():
    with pytest.raises(ValueError, match="learns from images"):
        SVEA("CnnPolicy", VectorEnv())
    for alpha, beta in ((-0.1, 0.5), (0.0, 0.0)):
        with pytest.raises(ValueError, match="svea_alpha and svea_beta must be >= 0 and not both 0"):
            small_svea(svea_alpha=alpha, svea_beta=beta)
    with pytest.raises(ValueError, match="unknown strong_augmentation 'cutout'"):
        small_svea(strong_augmentation="cutout")
    with pytest.raises(ValueError, match="strong_augmentation='conv'.*kwargs are frame_channels"):
        small_svea(strong_augmentation_kwargs=dict(alpha=0.5))
    with pytest.raises(ValueError, match="strong_augmentation='overlay'.*kwargs are alpha, split"):
        small_svea(strong_augmentation="overlay", strong_augmentation_kwargs=dict(colour=1))
    with pytest.raises(ValueError, match="not a video split"):
        small_svea(strong_augmentation="overlay", strong_augmentation_kwargs=dict(split="val"))
    with pytest.raises(ValueError, match="a callable strong_augmentation takes none"):
        small_svea(strong_augmentation=invert, strong_augmentation_kwargs=dict(alpha=0.5))
    floats = small_svea(strong_augmentation=lambda images: images.float() / 255, learning_starts=20)
    with pytest.raises(ValueError, match="must keep the shape and the dtype"):
        floats.learn(22)


# ------------------------------------------------------------------------------------- learning and runs


@pytest.mark.slow
def test_svea_learns_point_mass():
    """Return clearly above a random policy after a short run, as DrQ's test (same task and budget)."""
    from tests.library.test_drq import learn_point_mass

    learn_point_mass(SVEA)


@pytest.mark.slow
@pytest.mark.extra("zoo")
@pytest.mark.extra("envs")
def test_rl_zoo3_trains_svea_on_walker_walk(tmp_path):
    """``python -m rl_zoo3.train --algo svea --env DistractingDMC-walker-walk-v0 -n 300`` as typed, on 48x48
    frames without shadows, with a small batch and networks (the task's action repeat 2, the training videos and
    the YAML's SVEA settings otherwise)."""
    env_id = "DistractingDMC-walker-walk-v0"
    command = [
        "--algo", "svea", "--env", env_id, "-n", "300", "--seed", "1",
        "-f", "logs", "--env-kwargs", "size:48", "shadows:False",
        "-params", "batch_size:16", "buffer_size:1000", "learning_starts:100",
        TINY_NET,
        "--eval-freq", "300", "--eval-episodes", "1", "--num-threads", "1",
    ]  # fmt: skip
    finish(start("rl_zoo3.train", *command, cwd=tmp_path), timeout=600)
    run = tmp_path / "logs" / "svea" / f"{env_id}_1"
    with np.load(run / "evaluations.npz") as logged:
        assert list(logged["timesteps"]) == [300]
    model = SVEA.load(run / f"{env_id}.zip", device="cpu")
    assert model.observation_space.shape == (9, 48, 48) and model._n_updates == 200
    assert (model.svea_alpha, model.svea_beta, model.strong_augmentation) == (0.5, 0.5, "conv")
