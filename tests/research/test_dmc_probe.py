"""The DistractingDMC evidence tools: re-rendering a state behind another video, the state probe, the
background-invariance score, t-SNE, and the probe's command line on a real (tiny) rl-zoo3 run.

Everything renders with MuJoCo at 48x48 on reacher-easy (action repeat 8); the encoders of the invariance and
probe tests are built by hand so that the right answer is known by construction:

* a *body-only* encoder multiplies each observation by the body mask of its state, from MuJoCo's segmentation
  rendering (every geom but the floor), so it cannot see the background at all: invariance share exactly 0;
* a *background-only* encoder keeps the complementary pixels: share near 1;
* a *state-lookup* encoder returns a linear map of the recorded true ``qpos`` target of the observation (plus
  noise dimensions): the probe must recover ``qpos`` almost exactly, and from pure noise not at all.

The hand-built encoders look their observation up by its bytes, which is how a module that "knows" the
segmentation of the frame it is given can be written without changing the environment.
"""

from __future__ import annotations

import json
import os
from contextlib import closing
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_dsr.analysis.dmc_states import qpos_features, state_targets, target_names
from sb3_dsr.analysis.invariance import background_set, invariance_score
from sb3_dsr.analysis.linear_probe import cross_fit_predictions, episode_folds, normalised_mse_per_dim, select_alpha
from sb3_dsr.analysis.probe import METRICS, probe_encoder, run_probe
from sb3_dsr.analysis.probe import main as probe_main
from sb3_dsr.analysis.reread import replay_targets, reread, shared_states
from sb3_dsr.analysis.rollouts import Background, collect, concatenate, rerender
from sb3_dsr.analysis.runs import ProbeInputError, fresh_model, load_model, make_dmc_env, resolve_model
from sb3_dsr.analysis.state_matched import (
    encode_state_set,
    load_state_matched_latents,
    measures_from_latents,
    retrieval_rate,
    shift_score,
)
from sb3_dsr.analysis.state_set import (
    STATE_SETS,
    StateSetSpec,
    build_state_set,
    clean_env_kwargs,
    fingerprint,
    state_set_seed,
    state_set_spec,
)
from sb3_dsr.analysis.tsne import (
    load_latents,
    pair_distance_ratio,
    paired_observations,
    run_latents,
    save_latents,
    tsne_from_latents,
)
from sb3_dsr.analysis.tsne import main as tsne_main
from sb3_dsr.drq.policies import resolve_autocast_dtype
from tests.subprocesses import TINY_NET, finish, start

th.set_num_threads(1)
ENV_ID = "DistractingDMC-reacher-easy-v0"
TINY_ENV = {"size": 48, "action_repeat": 8}


@pytest.fixture(autouse=True)
def _offline_videos(monkeypatch):
    monkeypatch.delenv("DAVIS_DIR", raising=False)


@pytest.fixture(scope="module")
def envs_by_split():
    pair = {split: make_dmc_env(ENV_ID, TINY_ENV, split) for split in ("train", "test")}
    yield pair
    for env in pair.values():
        env.close()


@pytest.fixture(scope="module")
def rollouts(envs_by_split):
    """Random-action samples: 3 short episodes on each split (disjoint reset seeds)."""
    return {
        split: collect(envs_by_split[split], 3, seed=1000 * (i + 1), max_steps=20)
        for i, split in enumerate(("train", "test"))
    }


def _floor_geoms(env) -> np.ndarray:
    model = env.physics.model.ptr
    grid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "grid")
    return np.flatnonzero(model.geom_matid == grid)


def _body_mask(env, qpos: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels of any geom but the floor (which the video shows through), by segmentation."""
    ids = env.segmentation(qpos)
    return (ids != -1) & ~np.isin(ids, _floor_geoms(env))


# ------------------------------------------------------------------------------ rendering a state again
def test_render_state_is_the_observation_and_changes_only_the_background(envs_by_split):
    env = envs_by_split["train"]  # two videos on any machine (the test split may have one: tests/footage.py)
    obs, _ = env.reset(seed=3)
    for _ in range(2):
        obs, *_ = env.step(env.action_space.sample())
    qpos, qvel = env.physics.data.qpos.copy(), env.physics.data.qvel.copy()
    newest = obs[-3:].transpose(1, 2, 0)
    bg = env.background
    np.testing.assert_array_equal(env.render_state(qpos, qvel), newest)  # the current video frame: the obs
    np.testing.assert_array_equal(env.render_state(qpos, qvel, bg.video_index, bg.frame_index), newest)
    body = _body_mask(env, qpos)
    assert 20 < body.sum() < body.size // 2  # the arm and target are in view, the video fills the rest
    a, b = env.render_state(qpos, qvel, 0, 5), env.render_state(qpos, qvel, 1, 30)
    np.testing.assert_array_equal(a[body], newest[body])
    np.testing.assert_array_equal(b[body], newest[body])
    # Reacher's floor is fully transparent: every other pixel is exactly the chosen video frame.
    for frame, (index, number) in ((a, (0, 5)), (b, (1, 30))):
        video = bg.current_frame((env.size, env.size), index, number)
        np.testing.assert_array_equal(frame[~body], video[~body])
    assert (a[~body] != b[~body]).any(axis=-1).mean() > 0.9


def test_render_state_leaves_the_episode_alone():
    """Two envs, same seed and actions; one renders other states and segmentations between steps."""
    with (
        closing(make_dmc_env(ENV_ID, TINY_ENV, "train")) as plain,
        closing(make_dmc_env(ENV_ID, TINY_ENV, "train")) as busy,
    ):
        obs_plain, _ = plain.reset(seed=5)
        obs_busy, _ = busy.reset(seed=5)
        other_qpos = busy.physics.data.qpos + 0.7
        rng = np.random.default_rng(0)
        for step in range(6):
            busy.render_state(other_qpos, None, step % 2, step)
            busy.segmentation(other_qpos)
            action = rng.uniform(-1, 1, size=plain.action_space.shape).astype(np.float32)
            obs_plain, reward_plain, *_ = plain.step(action)
            obs_busy, reward_busy, *_ = busy.step(action)
            np.testing.assert_array_equal(obs_busy, obs_plain)
            assert reward_busy == reward_plain
        np.testing.assert_array_equal(busy.physics.data.qpos, plain.physics.data.qpos)
        assert busy.background.frame_index == plain.background.frame_index


def test_render_state_under_camera_distraction_and_tracking_camera():
    """The walker's camera tracks the torso and the camera distraction moves it: a state rendered again is
    still the observation's frame (the camera pose is computed from the rendered state's data)."""
    with closing(make_dmc_env("DistractingDMC-walker-walk-v0", {"size": 48, "camera": True}, "test")) as env:
        obs, _ = env.reset(seed=2)
        for _ in range(3):
            obs, *_ = env.step(env.action_space.sample())
        qpos = env.physics.data.qpos.copy()
        np.testing.assert_array_equal(
            env.render_state(qpos.copy(), env.physics.data.qvel.copy()), obs[-3:].transpose(1, 2, 0)
        )
        moved = qpos.copy()
        moved[1] += 0.5  # rootx: the tracking camera follows, so the body stays in view
        assert _body_mask(env, moved).sum() > 20


def test_render_state_refuses_bad_input(envs_by_split):
    env = envs_by_split["train"]
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"qpos must be a finite vector of shape \(2,\)"):
        env.render_state(np.zeros(3))
    with pytest.raises(ValueError, match=r"video_index=2 is out of range"):  # the paper's 2 training videos
        env.render_state(video_index=2)
    with pytest.raises(ValueError, match="video_frame=100000 is out of range"):
        env.render_state(video_index=0, video_frame=100_000)
    with closing(make_dmc_env(ENV_ID, {**TINY_ENV, "distraction": None}, "train")) as clean:
        clean.reset(seed=0)
        with pytest.raises(ValueError, match="needs the background distraction"):
            clean.render_state(video_index=0)
        with pytest.raises(ValueError, match="video"):
            rerender(clean, collect(clean, 1, 0, max_steps=1), [Background(0, 0)])


def test_same_seed_is_the_same_task_draw_on_both_splits(envs_by_split):
    """The reset seed fixes reacher's target and the arm's start whatever the video split: what lets a state
    of one split be drawn behind the other split's videos."""
    target = {}
    for split, env in envs_by_split.items():
        env.reset(seed=11)
        target[split] = (env.physics.named.model.geom_pos["target"].copy(), env.physics.data.qpos.copy())
    np.testing.assert_array_equal(target["train"][0], target["test"][0])
    np.testing.assert_array_equal(target["train"][1], target["test"][1])


# -------------------------------------------------------------------------------------- the true state
def test_recorded_states_match_dm_control(rollouts, envs_by_split):
    env = envs_by_split["test"]
    test = rollouts["test"]
    assert len(test) == 3 * 21 and test.observations.shape == (63, 9, 48, 48)
    names = target_names(env)
    assert names["qpos"] == ["cos(shoulder)", "sin(shoulder)", "wrist"]  # unlimited shoulder, limited wrist
    assert names["task"] == ["finger_to_target[0]", "finger_to_target[1]", "finger_to_target_dist"]
    for group in ("qpos", "qvel", "task", "reward"):
        assert test.targets[group].shape == (63, len(names[group]))
    # Replay the first episode: every sample's targets are dm_control's at its newest frame.
    env.reset(seed=int(test.episode_seeds[0]))
    for i in np.flatnonzero(test.episode_seeds == test.episode_seeds[0])[:5]:
        physics = env.physics
        physics.data.qpos[:] = test.frame_qpos[i, -1]
        physics.data.qvel[:] = test.frame_qvel[i, -1]
        physics.forward()
        expected = state_targets(env)
        for group, value in expected.items():
            np.testing.assert_allclose(test.targets[group][i], value, atol=1e-12)
        shoulder = test.frame_qpos[i, -1, 0]
        np.testing.assert_allclose(test.targets["qpos"][i, :2], [np.cos(shoulder), np.sin(shoulder)])
        dist = np.linalg.norm(physics.named.data.geom_xpos["target", :2] - physics.named.data.geom_xpos["finger", :2])
        assert test.targets["task"][i, 2] == pytest.approx(dist)
    raw = qpos_features(env.physics.model.ptr, np.array([7.0, 0.5]), angles="raw")
    np.testing.assert_array_equal(raw, [7.0, 0.5])
    # Stacked frames: a step later, the oldest frame is the previous sample's middle one.
    np.testing.assert_array_equal(test.frame_qpos[2, 0], test.frame_qpos[1, 1])
    np.testing.assert_array_equal(test.frame_steps[1], [0, 0, 8])


# --------------------------------------------------------------------------- per-dimension scores, folds
def _ridge_by_lstsq(z_fit: np.ndarray, y_fit: np.ndarray, z: np.ndarray, alpha: float) -> np.ndarray:
    """Independent ridge on standardised latents: least squares on the augmented system, intercept apart."""
    mean, scale = z_fit.mean(0), np.where(z_fit.std(0) > 1e-12, z_fit.std(0), 1.0)
    zs = (z_fit - mean) / scale
    zc, yc = zs - zs.mean(0), y_fit - y_fit.mean(0)
    stacked = np.vstack([zc, np.sqrt(alpha * len(zs)) * np.eye(zs.shape[1])])
    weights = np.linalg.lstsq(stacked, np.vstack([yc, np.zeros((zs.shape[1], y_fit.shape[1]))]), rcond=None)[0]
    return ((z - mean) / scale - zs.mean(0)) @ weights + y_fit.mean(0)


def test_grouped_cross_fit_and_per_dimension_scores_against_direct_computation():
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(6), 20)
    z = rng.normal(size=(120, 5))
    y = np.column_stack([z @ rng.normal(size=5) + 0.1 * rng.normal(size=120), 100.0 * rng.normal(size=120)])
    prediction = cross_fit_predictions(z, y, folds=3, alpha=0.01, groups=groups)
    for held_out_groups in ([0, 1], [2, 3], [4, 5]):  # whole groups per fold, in order
        rows = np.isin(groups, held_out_groups)
        expected = _ridge_by_lstsq(z[~rows], y[~rows], z[rows], 0.01)
        np.testing.assert_allclose(prediction[rows], expected, rtol=1e-8, atol=1e-10)
    per_dim = normalised_mse_per_dim(prediction, y)
    np.testing.assert_allclose(per_dim, ((prediction - y) ** 2).mean(0) / y.var(0))
    assert per_dim[0] < 0.05 and per_dim[1] > 0.9  # each dimension on its own scale (the second is 100x larger)
    assert np.isnan(normalised_mse_per_dim(np.zeros((4, 1)), np.ones((4, 1))))[0]  # a constant has nothing to explain
    with pytest.raises(ValueError, match="at least 2 groups"):
        cross_fit_predictions(z, y, groups=np.zeros(120))


def test_select_alpha_prefers_little_penalty_for_signal_and_much_for_noise():
    rng = np.random.default_rng(1)
    groups = np.repeat(np.arange(8), 25)
    z = rng.normal(size=(200, 40))
    signal = z[:, :3] @ np.array([[1.0], [-2.0], [0.5]])
    alphas = (1e-4, 1e-2, 1.0, 100.0)
    assert select_alpha(z, signal, alphas, groups) == 1e-4
    assert select_alpha(z, rng.normal(size=(200, 1)), alphas, groups) >= 1.0
    # Nested: with penalties to choose from, each fold's choice is made without its held-out samples.
    nested = cross_fit_predictions(z, signal, folds=4, alpha=alphas, groups=groups)
    assert normalised_mse_per_dim(nested, signal)[0] < 0.01


# ------------------------------------------------------------------------------- hand-built encoders
class LookupEncoder(nn.Module):
    """Maps each observation, looked up by its bytes, to a fixed latent (tests only)."""

    def __init__(self, latents: dict[bytes, np.ndarray]) -> None:
        super().__init__()
        self.latents = latents

    def forward(self, observations: th.Tensor) -> th.Tensor:
        rows = [self.latents[obs.tobytes()] for obs in observations.cpu().numpy()]
        return th.as_tensor(np.stack(rows), dtype=th.float32)


class MaskedEncoder(nn.Module):
    """A fixed random projection (+ tanh) of the observation times a per-observation pixel mask."""

    def __init__(self, masks: dict[bytes, np.ndarray], shape: tuple[int, ...], features: int = 16) -> None:
        super().__init__()
        self.masks = masks
        generator = th.Generator().manual_seed(0)
        self.projection = nn.Parameter(th.randn(int(np.prod(shape)), features, generator=generator) / 100.0)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        mask = th.as_tensor(np.stack([self.masks[obs.tobytes()] for obs in observations.cpu().numpy()]))
        x = observations.float() / 255.0 * mask
        return th.tanh(x.flatten(1) @ self.projection)


def _frame_masks(env, states, keep_body: bool) -> np.ndarray:
    """(N, 3k, H, W) float32 masks of each stacked frame's body (or background) pixels, by segmentation."""
    masks = np.empty((len(states), *states.observations.shape[1:]), np.float32)
    for seed in np.unique(states.episode_seeds):
        env.reset(seed=int(seed))
        for i in np.flatnonzero(states.episode_seeds == seed):
            for j in range(states.frame_qpos.shape[1]):
                body = _body_mask(env, states.frame_qpos[i, j])
                masks[i, 3 * j : 3 * j + 3] = (body if keep_body else ~body)[None]
    return masks


def test_invariance_score_is_zero_for_a_body_only_encoder_and_high_for_a_background_only_one(rollouts, envs_by_split):
    env = envs_by_split["train"]  # its two videos, each at two frames: four backgrounds on any machine
    states = rollouts["test"].subset(np.arange(0, 63, 4))  # 16 states over the 3 episodes
    backgrounds = [Background(v, f) for v, f in ((0, 0), (1, 10), (0, 20), (1, 5))]
    observations = rerender(env, states, backgrounds)
    assert observations.shape == (16, 4, 9, 48, 48)
    body, background = _frame_masks(env, states, True), _frame_masks(env, states, False)
    # The body's pixels are identical behind every video; the rest is not.
    for b in range(1, 4):
        np.testing.assert_array_equal(observations[:, b] * body, observations[:, 0] * body)
    assert (observations[:, 1] * background != observations[:, 0] * background).mean() > 0.5
    shape = observations.shape[2:]
    keys = [(obs.tobytes(), i) for i in range(16) for obs in observations[i]]
    body_only = MaskedEncoder({key: body[i] for key, i in keys}, shape)
    background_only = MaskedEncoder({key: background[i] for key, i in keys}, shape)
    assert invariance_score(body_only, observations) == pytest.approx(0.0, abs=1e-12)
    assert invariance_score(background_only, observations) > 0.7


def test_background_set_draws_the_chosen_split_deterministically(rollouts, envs_by_split):
    first = background_set(envs_by_split["train"], rollouts["test"], n_states=5, n_backgrounds=3, seed=4)
    again = background_set(envs_by_split["train"], rollouts["test"], n_states=5, n_backgrounds=3, seed=4)
    assert first.shape == (5, 3, 9, 48, 48)
    np.testing.assert_array_equal(first, again)
    with pytest.raises(ValueError, match="needs >= 2"):
        background_set(envs_by_split["train"], rollouts["test"], n_backgrounds=1)


def test_probe_recovers_a_linearly_encoded_state_and_not_noise(rollouts, envs_by_split):
    names = target_names(envs_by_split["test"])
    rng = np.random.default_rng(0)
    mixing = rng.normal(size=(3, 6))
    lookup, noise = {}, {}
    for split in ("train", "test"):
        part = rollouts[split]
        for obs, y in zip(part.observations, part.targets["qpos"], strict=True):
            lookup[obs.tobytes()] = np.concatenate([y @ mixing, 0.01 * rng.normal(size=4)])
            noise[obs.tobytes()] = rng.normal(size=10)
    encoded = probe_encoder(LookupEncoder(lookup), rollouts["train"], rollouts["test"], names, folds=3)
    floor = probe_encoder(LookupEncoder(noise), rollouts["train"], rollouts["test"], names, folds=3)
    for metric in METRICS:
        assert encoded["targets"]["qpos"][metric] < 0.01, encoded["targets"]["qpos"]
        assert floor["targets"]["qpos"][metric] > 0.8, floor["targets"]["qpos"]
    assert set(encoded["targets"]["qpos"]["per_dim"]) == set(names["qpos"])
    assert set(encoded["targets"]["qpos"]["test_transfer_by_source"]) == {"random"}


# --------------------------------------------------------------------------------------------- t-SNE
def test_pair_distance_ratio_against_direct_computation():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(50, 4))
    assert pair_distance_ratio(z, z) == 0.0
    noisy = z + 0.1 * rng.normal(size=z.shape)
    shift = np.random.default_rng(0).integers(1, 50)
    other = np.roll(np.arange(50), -shift)
    expected = np.median(np.linalg.norm(z - noisy, axis=1)) / np.median(np.linalg.norm(z - noisy[other], axis=1))
    assert pair_distance_ratio(z, noisy) == pytest.approx(expected)
    assert 0.8 < pair_distance_ratio(z, rng.normal(size=(50, 4))) < 1.25  # unrelated pairs


def test_paired_observations_differ_only_in_the_background(rollouts, envs_by_split):
    states = rollouts["test"].subset(np.array([0, 10, 30, 50]))
    train_obs, test_obs = paired_observations(envs_by_split, states, seed=1)
    body = _frame_masks(envs_by_split["test"], states, True)
    np.testing.assert_array_equal(train_obs * body, test_obs * body)
    assert (train_obs != test_obs).mean() > 0.5


# ------------------------------------------------------------------------------- a real run, end to end
@pytest.fixture(scope="module")
def zoo_run(tmp_path_factory) -> Path:
    """DrQ trained for 150 steps through rl-zoo3 on 48x48 reacher-easy with tiny networks."""
    root = tmp_path_factory.mktemp("zoo")
    command = [
        "--algo", "drq", "--env", ENV_ID, "-n", "150", "--seed", "0",
        "-f", "logs", "--env-kwargs", "action_repeat:8", "size:48",
        "-params", "batch_size:16", "buffer_size:1000", "learning_starts:100",
        TINY_NET, "--eval-freq", "-1", "--num-threads", "1",
    ]  # fmt: skip
    finish(start("rl_zoo3.train", *command, cwd=root), timeout=300)
    return root / "logs" / "drq" / f"{ENV_ID}_1"


PROBE_ARGS = ["--episodes", "2", "--max-steps", "15", "--states", "12", "--backgrounds", "3"]
SET_ARGS = ["--set-episodes", "3", "--set-states", "4"]


@pytest.mark.slow  # trains a run (the zoo_run fixture)
def test_probe_cli_on_a_trained_run(zoo_run, tmp_path, capsys):
    assert probe_main([str(zoo_run), "--env", ENV_ID, *PROBE_ARGS, *SET_ARGS, "--out", str(tmp_path / "probe")]) == 0
    printed = capsys.readouterr().out
    assert "| trained | qpos |" in printed and "| init | reward |" in printed and "State-matched" in printed
    result = json.loads((tmp_path / "probe.json").read_text())
    assert (tmp_path / "probe.md").read_text() in printed
    assert result["model"]["class"] == "DrQ" and result["model"]["num_timesteps"] == 150
    assert result["env_kwargs"] == TINY_ENV and result["samples"] == {"train": 64, "test": 64}
    for encoder in ("trained", "init"):
        targets = result["probe"][encoder]["targets"]
        assert set(targets) == {"qpos", "qvel", "task", "reward"}
        for scores in targets.values():
            assert set(METRICS) <= set(scores) and set(scores["test_transfer_by_source"]) == {"policy", "random"}
        shares = result["invariance"][encoder]
        assert set(shares) == {"test_videos", "train_videos"} and all(0.0 <= s <= 1.0 for s in shares.values())
    assert result["videos"]["train"] != result["videos"]["test"]
    # The state-matched section beside the policy-episode measures, and the latents to recompute it from.
    matched = result["state_matched"]
    assert matched["set"]["states"] == 12 and matched["set"]["fixed"] is False and matched["set"]["max_steps"] == 15
    assert [item["measure"] for item in matched["primary"]] == [
        "transfer.qpos.train_to_test", "transfer.qvel.train_to_test", "transfer.task.train_to_test",
        "shift.train_test", "retrieval.test_to_train",
    ]  # fmt: skip
    saved = load_state_matched_latents(tmp_path / "probe_state_matched_latents.npz")
    assert matched["latents_file"] == "probe_state_matched_latents.npz"
    assert saved["meta"]["set"] == matched["set"] and saved["latents"]["trained"]["train"].shape == (12, 16)
    for encoder in ("trained", "init"):
        assert set(matched[encoder]["transfer"]) == {"qpos", "qvel", "task", "reward"}
        assert set(matched[encoder]["shift"]) == {"train_test", "train_clean", "test_clean"}
        again = measures_from_latents(
            saved["latents"][encoder], saved["targets"], saved["episode_seeds"], saved["meta"]["target_names"]
        )
        # The reported scores were computed from the saved float32 latents themselves: the same numbers, on any CPU.
        assert again["shift"] == matched[encoder]["shift"]
        assert again["retrieval"] == matched[encoder]["retrieval"]
        for group, scores in matched[encoder]["transfer"].items():
            assert again["transfer"][group] == scores
    expected_dtype = str(resolve_autocast_dtype("auto", th.device("cpu")) or th.float32).removeprefix("torch.")
    assert result["machine"]["encoder_dtype"] == expected_dtype and result["machine"]["device"] == "cpu"


@pytest.mark.slow  # trains a run (the zoo_run fixture)
def test_tsne_cli_on_a_trained_run(zoo_run, tmp_path, capsys):
    pytest.importorskip("sklearn")
    out = tmp_path / "tsne.png"
    args = [str(zoo_run), str(zoo_run / f"{ENV_ID}.zip"), "--env", ENV_ID, "--labels", "final", "zip"]
    code = tsne_main([*args, "--out", str(out), "--json", str(tmp_path / "tsne.json"), "--states", "40",
                      "--episodes", "1", "--max-steps", "15", "--colour", "finger_to_target_dist"])  # fmt: skip
    assert code == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stats = json.loads((tmp_path / "tsne.json").read_text())
    assert set(stats["panels"]) == {"final", "zip"} and stats["states"] == 40
    # The same model twice: the same latents, so the same pair statistic.
    assert stats["panels"]["final"]["pair_distance_ratio"] == stats["panels"]["zip"]["pair_distance_ratio"]
    assert "pair distance ratio" in capsys.readouterr().out


def test_saved_latents_make_the_figure_without_the_models(envs_by_split, tmp_path):
    """Each run's latents are saved alone (as a grid's runs finish on different machines); the figure is drawn
    from the files, one panel per run in the given order, with the pair statistic of the saved latents."""
    pytest.importorskip("sklearn")
    from sb3_dsr import DrQ, DrQDSR

    tiny = dict(buffer_size=100, learning_starts=10, batch_size=8, policy_kwargs=dict(net_arch=[8], features_dim=8))
    entries = []
    for cls, label in ((DrQ, "drq"), (DrQDSR, "drq_dsr")):
        cls("CnnPolicy", envs_by_split["train"], seed=3, device="cpu", **tiny).save(tmp_path / f"{label}.zip")
        kwargs = dict(n_states=16, episodes=1, max_steps=10, env_kwargs=TINY_ENV, colour="reward", device="cpu")
        entry = run_latents(tmp_path / f"{label}.zip", ENV_ID, label=label, **kwargs)
        assert entry["z_train"].shape == entry["z_test"].shape == (16, 8) and entry["colours"].shape == (32,)
        assert entry["class"] == cls.__name__ and sum(entry["sources"].values()) == 16
        expected_dtype = str(resolve_autocast_dtype("auto", th.device("cpu")) or th.float32).removeprefix("torch.")
        assert entry["machine"]["encoder_dtype"] == expected_dtype  # the latents say how they were computed
        loaded = load_latents(save_latents(entry, tmp_path / f"{label}_latents.npz"))
        assert {k: v for k, v in loaded.items() if not isinstance(v, np.ndarray)} == {
            k: v for k, v in entry.items() if not isinstance(v, np.ndarray)
        }
        for key in ("z_train", "z_test", "colours", "state_sources", "episode_seeds", "state_steps"):
            np.testing.assert_array_equal(loaded[key], entry[key])
        entries.append(loaded)

    def random_states(entry):
        is_random = entry["state_sources"] == "random"
        return set(zip(entry["episode_seeds"][is_random], entry["state_steps"][is_random], strict=True))

    # The random-action states are the same for every run of the task and seed; the policy ones are each run's.
    assert random_states(entries[0]) == random_states(entries[1]) and len(random_states(entries[0])) > 0
    assert set(entries[0]["state_sources"]) == {"policy", "random"}
    panels, stats = tsne_from_latents(entries[::-1], seed=0)
    assert [p["label"] for p in panels] == ["drq_dsr", "drq"] and stats["states"] == 16
    for entry in entries:
        ratio = pair_distance_ratio(entry["z_train"], entry["z_test"], 0)
        assert stats["panels"][entry["label"]]["pair_distance_ratio"] == pytest.approx(ratio)
        assert panels[[p["label"] for p in panels].index(entry["label"])]["points"].shape == (32, 2)
    with pytest.raises(ProbeInputError, match="of one task"):
        tsne_from_latents([entries[0], {**entries[1], "env": "DistractingDMC-walker-stand-v0"}])
    with pytest.raises(ProbeInputError, match="coloured differently"):
        tsne_from_latents([entries[0], {**entries[1], "colour": "value"}])

    # Re-read from the files alone: the shared random-action states, their targets replayed.
    results = tmp_path / "results"
    probe = {"env_kwargs": TINY_ENV, "probe": {"trained": {"targets": {"qpos": {"test_transfer_by_source": {}}}}}}
    for label in ("drq", "drq_dsr"):
        folder = results / label / ENV_ID / "seed_3"
        folder.mkdir(parents=True)
        (tmp_path / f"{label}_latents.npz").rename(folder / "tsne_latents.npz")
        (folder / "probe.json").write_text(json.dumps(probe))
    result = reread(results, max_steps=10)
    (rows_drq, rows_dsr) = shared_states(entries)
    n = len(rows_drq)
    assert result["states"][ENV_ID]["states"] == n and [run["algo"] for run in result["runs"]] == ["drq", "drq_dsr"]
    keys = list(zip(entries[0]["episode_seeds"][rows_drq], entries[0]["state_steps"][rows_drq], strict=True))
    played = collect(envs_by_split["test"], 1, 0, max_steps=10)  # the t-SNE's random-action episode, again
    steps = played.frame_steps[:, -1].tolist()
    targets, _ = replay_targets(envs_by_split["train"], 0, keys, max_steps=10)
    np.testing.assert_array_equal(targets["qpos"], played.targets["qpos"][[steps.index(t) for _, t in keys]])
    for run, entry, rows in zip(result["runs"], entries, (rows_drq, rows_dsr), strict=True):
        assert run["measures"]["shift"]["train_test"] == pytest.approx(
            shift_score(entry["z_train"][rows].astype(float), entry["z_test"][rows].astype(float))
        )
        assert "transfer" not in run["measures"]  # one random-action episode: nothing to hold out
    dsr = result["summary"][ENV_ID]["drq_dsr"]["retrieval.test_to_train"]
    drq = result["summary"][ENV_ID]["drq"]["retrieval.test_to_train"]
    assert dsr["minus_baseline"]["3"] == pytest.approx(dsr["per_seed"]["3"] - drq["per_seed"]["3"])
    with pytest.raises(ProbeInputError, match="not in the replayed episodes"):
        replay_targets(envs_by_split["train"], 0, [*keys, (0, 10_000)], max_steps=10)  # past the episode's end
    with pytest.raises(ProbeInputError, match="other random-action states"):
        shared_states([entries[0], {**entries[1], "state_steps": entries[1]["state_steps"] + 8}])
    (results / "drq" / ENV_ID / "seed_3" / "probe.json").unlink()
    with pytest.raises(ProbeInputError, match="no probe.json"):
        reread(results)


@pytest.mark.parametrize("algo", ["drq", "drq_dsr"])
def test_bare_zip_is_loaded_with_its_own_class_and_init_is_the_seeded_start(algo, tmp_path, envs_by_split):
    from sb3_dsr import DrQ, DrQDSR

    cls = {"drq": DrQ, "drq_dsr": DrQDSR}[algo]
    tiny = dict(buffer_size=100, learning_starts=10, batch_size=8, policy_kwargs=dict(net_arch=[8], features_dim=8))
    model = cls("CnnPolicy", envs_by_split["train"], seed=7, device="cpu", **tiny)
    start = {k: v.clone() for k, v in model.policy.encoder.state_dict().items()}
    with th.no_grad():  # stands for training: the saved encoder is no longer the initial one
        for parameter in model.policy.encoder.parameters():
            parameter.add_(1.0)
    model.save(tmp_path / "model.zip")
    spec = resolve_model(tmp_path / "model.zip")
    assert spec.algo == algo and spec.run_dir is None and spec.env_kwargs == {}
    loaded = load_model(spec, device="cpu")
    assert type(loaded) is cls
    init = fresh_model(spec, device="cpu")
    assert type(init) is cls and init.observation_space == model.observation_space
    for key, value in init.policy.encoder.state_dict().items():
        th.testing.assert_close(value, start[key])  # the run's own seed rebuilds its initial encoder
    other = fresh_model(spec, seed=8, device="cpu").policy.encoder.state_dict()
    assert any(not th.equal(other[key], start[key]) for key in start if start[key].is_floating_point())


# --------------------------------------------------------------------------------------------- bad input
@pytest.mark.slow  # trains a run (the zoo_run fixture)
def test_run_folder_without_a_model(tmp_path, zoo_run):
    with pytest.raises(ProbeInputError, match="holds no final model .* train it to the end first"):
        resolve_model(tmp_path)
    with pytest.raises(ProbeInputError, match="folder of runs: pass one run folder"):
        resolve_model(zoo_run.parent)
    with pytest.raises(ProbeInputError, match="holds no best model .* pass --model final"):
        resolve_model(zoo_run, which="best")
    not_a_model = tmp_path / "model.zip"
    not_a_model.write_bytes(b"not a zip")
    with pytest.raises(ProbeInputError, match="not a Stable-Baselines3 model zip"):
        resolve_model(not_a_model)
    assert probe_main([str(tmp_path / "missing"), "--env", ENV_ID]) == 2


@pytest.mark.slow  # trains a run (the zoo_run fixture)
def test_model_of_another_observation_shape(zoo_run):
    with pytest.raises(ProbeInputError, match=r"shape \(9, 48, 48\), but this env gives \(9, 64, 64\).*size:48"):
        run_probe(zoo_run, ENV_ID, episodes=2, env_kwargs={"size": 64}, max_steps=2)


@pytest.mark.slow  # trains a run (the zoo_run fixture)
def test_env_that_is_not_distracting_dmc(zoo_run):
    with pytest.raises(ProbeInputError, match="DrivingDistracted-v0 is not a DistractingDMC environment"):
        make_dmc_env("DrivingDistracted-v0", {}, "test")
    with pytest.raises(ProbeInputError, match="is not a registered environment"):
        make_dmc_env("NoSuchEnv-v0", {}, "test")
    with pytest.raises(ProbeInputError, match="is a run of DistractingDMC-reacher-easy-v0, not of .*walker"):
        run_probe(zoo_run, "DistractingDMC-walker-walk-v0", episodes=2)
    with pytest.raises(ProbeInputError, match="at least 2"):
        run_probe(zoo_run, ENV_ID, episodes=1)


@pytest.mark.slow  # trains a run (the zoo_run fixture)
def test_probe_of_a_task_without_a_fixed_set(zoo_run, monkeypatch, capsys):
    monkeypatch.delitem(STATE_SETS, ("reacher", "easy"))
    assert probe_main([str(zoo_run), "--env", ENV_ID, *PROBE_ARGS]) == 2
    assert "reacher-easy has no fixed state set" in capsys.readouterr().err
    result = run_probe(zoo_run, ENV_ID, episodes=2, max_steps=3, n_states=4, n_backgrounds=2, state_matched=False)
    assert "state_matched" not in result and set(result["probe"]) == {"trained", "init"}


# ------------------------------------------------------------------------- the fixed state set, matched measures
TINY_SET = StateSetSpec(episodes=3, states_per_episode=4)


@pytest.fixture(scope="module")
def set_envs(envs_by_split):
    clean = make_dmc_env(ENV_ID, clean_env_kwargs(TINY_ENV), "train")
    yield {**envs_by_split, "clean": clean}
    clean.close()


@pytest.fixture(scope="module")
def fixed_set(set_envs):
    return build_state_set(set_envs, TINY_SET, max_steps=12)


def test_fixed_set_depends_on_the_task_alone(fixed_set, set_envs):
    """Seeds from the task's name; the same states from another build, whatever the env played before and
    whichever video split plays the episodes; each state drawn behind a training video, a test video and clean."""
    import hashlib

    digest = hashlib.sha256(b"sb3-dsr state set v1: reacher-easy").digest()
    seed = int.from_bytes(digest[:4], "little") % (2**31 - 2**16)
    assert state_set_seed("reacher", "easy") == seed != state_set_seed("walker", "stand")
    states = fixed_set.rollouts
    assert len(fixed_set) == 12 and fixed_set.description["states"] == 12
    np.testing.assert_array_equal(np.unique(states.episode_seeds), [seed, seed + 1, seed + 2])
    np.testing.assert_array_equal(states.frame_steps[:4, -1], [24, 48, 72, 96])  # evenly spaced, not the reset
    assert set(states.sources) == {"random"} and fixed_set.description["fixed"] is False  # sizes overridden here
    assert fixed_set.description["fingerprint"] == fingerprint(states)
    for env in set_envs.values():  # other episodes in between
        env.reset(seed=3)
        env.step(env.action_space.sample())
    swapped = {"train": set_envs["test"], "test": set_envs["train"], "clean": set_envs["clean"]}
    again = build_state_set(swapped, TINY_SET, max_steps=12)
    assert again.description["fingerprint"] == fixed_set.description["fingerprint"]
    for key in ("frame_qpos", "frame_qvel", "frame_steps", "episode_seeds"):
        np.testing.assert_array_equal(getattr(again.rollouts, key), getattr(states, key))
    for group, values in states.targets.items():
        np.testing.assert_array_equal(again.rollouts.targets[group], values)
    # The three renders: the recorded state, only the background differs between the two videos.
    body = _frame_masks(set_envs["test"], states, True)
    train, test, clean = (fixed_set.observations[render] for render in ("train", "test", "clean"))
    np.testing.assert_array_equal(train * body, test * body)
    assert (train != test).mean() > 0.5 and (clean != train).mean() > 0.5
    assert {b.video_index for b in fixed_set.backgrounds["train"]} == {0, 1}  # the training videos in turn
    np.testing.assert_array_equal(again.observations["clean"], clean)  # deterministic renders


def _state_encoders(fixed_set, set_envs):
    """Encoders of the set's renders: body-only and background-only (masked pixels, by segmentation) and one
    that returns a linear map of the render's true qpos, each looking its observation up by its bytes."""
    states = fixed_set.rollouts
    body = _frame_masks(set_envs["test"], states, True)
    renders = [fixed_set.observations[render] for render in ("train", "test", "clean")]
    keys = [(obs.tobytes(), i) for observations in renders for i, obs in enumerate(observations)]
    shape = renders[0].shape[1:]
    mixing = np.random.default_rng(0).normal(size=(states.targets["qpos"].shape[1], 6))
    return {
        "body": MaskedEncoder({key: body[i] for key, i in keys}, shape),
        "background": MaskedEncoder({key: 1.0 - body[i] for key, i in keys}, shape),
        "state": LookupEncoder({key: states.targets["qpos"][i] @ mixing for key, i in keys}),
    }


def test_shift_is_zero_and_retrieval_one_for_background_blind_encoders(fixed_set, set_envs):
    states = fixed_set.rollouts
    names = target_names(set_envs["test"])
    measured = {}
    for label, encoder in _state_encoders(fixed_set, set_envs).items():
        latents = encode_state_set(encoder, fixed_set)
        measured[label] = measures_from_latents(latents, states.targets, states.episode_seeds, names, folds=3)
    for label in ("body", "state"):
        assert measured[label]["shift"]["train_test"] == pytest.approx(0.0, abs=1e-12)
        assert measured[label]["retrieval"]["test_to_train"] == 1.0
    assert measured["background"]["shift"]["train_test"] > 0.5
    assert measured["background"]["retrieval"]["test_to_train"] < 0.5
    assert measured["state"]["shift"]["train_clean"] == pytest.approx(0.0, abs=1e-12)  # the state alone
    qpos = measured["state"]["transfer"]["qpos"]
    assert qpos["train_to_test"] < 1e-3 and qpos["train_to_train"] < 1e-3 and qpos["train_to_clean"] < 1e-3
    assert measured["background"]["transfer"]["qpos"]["train_to_test"] > 0.5
    assert measured["body"]["retrieval"]["chance"] == pytest.approx(1 / 12)


def test_shift_and_retrieval_against_direct_computation():
    rng = np.random.default_rng(0)
    z = rng.normal(size=(30, 4)) * np.array([1.0, 10.0, 0.1, 3.0])
    moved = z + 0.3 * rng.normal(size=z.shape) * np.array([1.0, 10.0, 0.1, 3.0])
    pooled = np.concatenate([z, moved])
    a, b = (x / pooled.std(0) for x in (z - pooled.mean(0), moved - pooled.mean(0)))
    same = np.mean([np.linalg.norm(a[i] - b[i]) for i in range(30)])
    other = np.mean([np.linalg.norm(a[i] - b[j]) for i in range(30) for j in range(30) if i != j])
    assert shift_score(z, moved) == pytest.approx(same / other)
    scale = np.array([7.0, 0.01, 3.0, 100.0])  # per dimension, the same for both renders
    assert shift_score(z * scale + 2.0, moved * scale + 2.0) == pytest.approx(shift_score(z, moved))
    assert shift_score(z, z) == 0.0
    assert 0.85 < shift_score(z, rng.normal(size=z.shape)) < 1.15  # pairing lost
    nearest = [int(np.argmin([np.linalg.norm(b[i] - a[j]) for j in range(30)])) for i in range(30)]
    assert retrieval_rate(moved, z) == pytest.approx(np.mean(np.array(nearest) == np.arange(30)))
    assert retrieval_rate(np.ones((30, 4)), np.ones((30, 4))) == pytest.approx(1 / 30)  # all tied: chance
    doubled = np.repeat(rng.normal(size=(15, 4)), 2, axis=0)  # two states with identical latents each
    assert retrieval_rate(doubled, doubled) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="same states"):
        shift_score(z, z[:10])


def test_folds_are_stratified_by_action_source():
    """Sorted seeds put one source's episodes first: contiguous chunks would split the sources across folds."""
    groups = np.repeat(np.arange(8), 5)
    strata = np.where(groups < 4, "policy", "random")
    plain = episode_folds(len(groups), 4, groups)
    assert [set(strata[rows]) for rows in plain] == [{"policy"}, {"policy"}, {"random"}, {"random"}]
    folds = episode_folds(len(groups), 4, groups, strata)
    assert len(folds) == 4
    for rows in folds:
        assert sorted(np.unique(strata[rows], return_counts=True)[1]) == [5, 5]  # one episode of each
    np.testing.assert_array_equal(np.sort(np.concatenate(folds)), np.arange(40))
    assert len(episode_folds(len(groups), 5, groups, np.where(groups < 2, "policy", "random"))) == 2
    with pytest.raises(ValueError, match="spans strata"):
        episode_folds(len(groups), 4, groups, np.where(np.arange(40) % 2 == 0, "policy", "random"))
    z, y = np.random.default_rng(0).normal(size=(40, 3)), np.random.default_rng(1).normal(size=(40, 1))
    stratified = cross_fit_predictions(z, y, 4, 0.01, groups, strata)
    for rows in folds:
        kept = np.setdiff1d(np.arange(40), rows)
        np.testing.assert_allclose(stratified[rows], _ridge_by_lstsq(z[kept], y[kept], z[rows], 0.01), atol=1e-10)


def test_a_task_without_a_fixed_set_names_the_fix(monkeypatch, set_envs):
    assert set(STATE_SETS) >= {("reacher", "easy"), ("walker", "stand")}
    with pytest.raises(ProbeInputError, match=r"cheetah-run has no fixed state set.*STATE_SETS.*--no-state-matched"):
        state_set_spec("cheetah", "run")
    monkeypatch.delitem(STATE_SETS, ("reacher", "easy"))
    with pytest.raises(ProbeInputError, match="reacher-easy has no fixed state set"):
        build_state_set(set_envs, TINY_SET)


def test_rollouts_refuse_overlapping_seeds(rollouts):
    with pytest.raises(ValueError, match="share episode seeds"):
        concatenate([rollouts["test"], rollouts["test"]])
