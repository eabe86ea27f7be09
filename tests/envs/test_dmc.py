"""Tests of the DistractingDMC environments: registration, checkers, episodes, seeding, distractions."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from contextlib import closing

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering

import cv2
import gymnasium as gym
import mujoco
import numpy as np
import pytest
from dm_control import suite
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs import DMC_TASKS, dmc_env_id
from envs import videos as V
from envs.distractions import (
    CameraDistraction,
    ColourDistraction,
    VideoBackground,
    camera_params,
    colour_params,
    ground_plane_alpha,
)
from envs.dmc import DistractingDMCEnv, FrameRenderer, floor_video_weight
from tests.footage import clips

ALL_IDS = [dmc_env_id(d, t) for d, t in DMC_TASKS]
PAPER_SIX = ["reacher-easy", "finger-spin", "pendulum-swingup", "hopper-stand", "walker-walk", "walker-stand"]


@pytest.fixture(autouse=True)
def _offline_videos(monkeypatch):
    monkeypatch.delenv("DAVIS_DIR", raising=False)


def make(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, **kwargs)


# ------------------------------------------------------------------------------------------ registration
def test_import_is_cheap_and_registers_every_id():
    code = (
        "import sys, envs, gymnasium as gym\n"
        "heavy = [m for m in ('dm_control', 'mujoco', 'highway_env', 'torch') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "ids = [i for i in gym.registry if i.startswith(('DistractingDMC-', 'DrivingDistracted'))]\n"
        "print(len(ids))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=os.getcwd())
    assert int(out.stdout.strip()) == len(DMC_TASKS) + 1
    for name in PAPER_SIX + ["cartpole-swingup", "cheetah-run", "ball_in_cup-catch"]:
        assert f"DistractingDMC-{name}-v0" in gym.registry
    assert gym.registry["DrivingDistracted-v0"].entry_point == "envs.driving:DrivingDistractedEnv"


def test_make_with_module_prefix():
    with closing(gym.make("envs:DistractingDMC-cheetah-run-v0", distraction=None)) as env:
        assert isinstance(env.unwrapped, DistractingDMCEnv)
        assert env.unwrapped.action_repeat == 4


# reacher-easy in `make test-fast`, every registered task in `make test`.
@pytest.mark.parametrize("videos", ["train", "test"])
@pytest.mark.parametrize(
    "env_id", [i if i == "DistractingDMC-reacher-easy-v0" else pytest.param(i, marks=pytest.mark.slow) for i in ALL_IDS]
)
def test_gymnasium_and_sb3_check_env(env_id, videos):
    with closing(make(env_id, videos=videos, render_mode="rgb_array")) as env:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a checker warning is a failure
            gym_check_env(env.unwrapped, skip_render_check=False)
            sb3_check_env(env, warn=True)
        obs, _ = env.reset(seed=1)
        assert obs.shape == (9, 84, 84) and obs.dtype == np.uint8
        assert env.observation_space.shape == (9, 84, 84)
        assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)


# ------------------------------------------------------------------------------------------- episodes
def test_episode_is_1000_physics_steps_and_truncates():
    with closing(make("DistractingDMC-cartpole-swingup-v0", shadows=False)) as env:
        env.reset(seed=0)
        steps, terminated, truncated, info = 0, False, False, {}
        while not (terminated or truncated):
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            steps += 1
        assert steps == 1000 // 8 and truncated and not terminated and info["physics_steps"] == 1000
        assert env.unwrapped.max_episode_steps == steps  # what algorithms check their windows against
        with pytest.raises(RuntimeError, match="call reset"):
            env.step(env.action_space.sample())


def test_action_repeat_not_dividing_the_episode():
    with closing(make("DistractingDMC-reacher-easy-v0", distraction=None, action_repeat=3, shadows=False)) as env:
        env.reset(seed=0)
        steps, done, info = 0, False, {}
        while not done:
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            done = terminated or truncated
            steps += 1
        assert steps == math.ceil(1000 / 3) and info["physics_steps"] == 1000
        assert env.unwrapped.max_episode_steps == steps  # the last agent step is the shorter one


@pytest.mark.parametrize(("domain", "task"), [("finger", "spin"), ("cheetah", "run")])
def test_clean_env_is_the_dm_control_task(domain, task):
    """Same seed and actions: our rewards and physics state are dm_control's, with our action repeat."""
    seed, repeat = 5, DMC_TASKS[(domain, task)]
    with closing(make(dmc_env_id(domain, task), distraction=None)) as env:
        env.reset(seed=seed)
        rng, _ = seeding.np_random(seed)
        task_seed = int(rng.integers(0, 2**31 - 1, size=4)[0])
        reference = suite.load(domain, task, task_kwargs={"random": task_seed})
        reference.reset()
        actions = np.random.default_rng(0).uniform(-1, 1, size=(6, *env.action_space.shape)).astype(np.float32)
        for action in actions:
            _, reward, *_ = env.step(action)
            expected = sum(reference.step(action).reward for _ in range(repeat))
            assert reward == pytest.approx(expected, rel=1e-12, abs=1e-12)
        np.testing.assert_array_equal(env.unwrapped.physics.data.qpos, reference.physics.data.qpos)
        assert env.unwrapped.physics.data.time == pytest.approx(6 * repeat * reference.control_timestep())


def test_frame_stack_newest_last_and_render():
    with closing(make("DistractingDMC-walker-walk-v0", render_mode="rgb_array", render_size=84)) as env:
        obs0, _ = env.reset(seed=0)
        np.testing.assert_array_equal(obs0[0:3], obs0[3:6])
        np.testing.assert_array_equal(obs0[3:6], obs0[6:9])
        obs1, *_ = env.step(env.action_space.sample())
        obs2, *_ = env.step(env.action_space.sample())
        np.testing.assert_array_equal(obs2[0:6], obs1[3:9])
        assert not np.array_equal(obs2[6:9], obs1[6:9])
        frame = env.render()
        assert frame.shape == (84, 84, 3) and frame.dtype == np.uint8
        np.testing.assert_array_equal(frame, obs2[6:9].transpose(1, 2, 0))
    with closing(make("DistractingDMC-walker-walk-v0", frame_stack=2, size=64, render_mode="rgb_array",
                      render_size=128)) as env:  # fmt: skip
        obs, _ = env.reset(seed=0)
        assert obs.shape == (6, 64, 64)
        assert env.render().shape == (128, 128, 3)


ENV_48 = "DistractingDMC-reacher-easy-v0"


def test_render_draws_a_watchable_frame_whatever_the_observation_size_and_leaves_observations_alone():
    """A 48-pixel agent's video: render() draws the same scene at DEFAULT_RENDER_SIZE (256) by default, and the
    observations are those of an env that never renders (the render view shares no state that they read)."""
    kwargs = dict(size=48, action_repeat=8, videos="test")
    with closing(make(ENV_48, render_mode="rgb_array", **kwargs)) as env, closing(make(ENV_48, **kwargs)) as plain:
        assert env.unwrapped.render_size == 256 and plain.unwrapped.render_size is None
        obs, _ = env.reset(seed=2)
        np.testing.assert_array_equal(obs, plain.reset(seed=2)[0])
        for _ in range(3):
            action = env.action_space.sample()
            obs, *_ = env.step(action)
            np.testing.assert_array_equal(obs, plain.step(action)[0])
            frame = env.render()
            assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
        # The same picture: shrunk to 48 pixels it is the observation's newest frame, up to resampling.
        small = cv2.resize(frame, (48, 48), interpolation=cv2.INTER_AREA).astype(int)
        assert np.abs(small - obs[-3:].transpose(1, 2, 0)).mean() < 12.0
        assert frame.std() > 20.0  # the body and the video, not a blank frame
    with closing(make(ENV_48, render_mode="rgb_array", size=300)) as env:
        obs, _ = env.reset(seed=0)
        np.testing.assert_array_equal(env.render(), obs[-3:].transpose(1, 2, 0))  # larger already: its own frame


def test_coarser_slices_look_alike():
    with (
        closing(make("DistractingDMC-cheetah-run-v0", distraction=None)) as fine,
        closing(make("DistractingDMC-cheetah-run-v0", distraction=None, slices=12)) as coarse,
    ):
        assert coarse.unwrapped.physics.model.ptr.vis.quality.numslices == 12
        a, _ = fine.reset(seed=2)
        b, _ = coarse.reset(seed=2)
        diff = np.abs(a.astype(int) - b)
        assert 0 < diff.mean() < 2.0  # a few edge pixels move


def _rollout(env: gym.Env, seed: int, steps: int) -> tuple[list[np.ndarray], list[str]]:
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    frames, names = [obs], [info["video"]]
    for _ in range(steps):
        obs, _, _, _, info = env.step(env.action_space.sample())
        frames.append(obs)
        names.append(info["video"])
    return frames, names


def test_seeding_reproduces_frames_and_backgrounds():
    kwargs = dict(distraction="hard", protocol="dcs", videos="test")
    with (
        closing(make("DistractingDMC-finger-spin-v0", **kwargs)) as a,
        closing(make("DistractingDMC-finger-spin-v0", **kwargs)) as b,
    ):
        frames_a, names_a = _rollout(a, seed=3, steps=5)
        # Interleaved in one thread (as in a DummyVecEnv): each env renders into its own context.
        obs_b, info_b = b.reset(seed=3)
        b.action_space.seed(3)
        frames_c, _ = _rollout(a, seed=4, steps=0)
        np.testing.assert_array_equal(obs_b, frames_a[0])
        assert info_b["video"] == names_a[0]
        for i in range(5):
            obs_b, _, _, _, info_b = b.step(b.action_space.sample())
            np.testing.assert_array_equal(obs_b, frames_a[i + 1])
            assert info_b["video"] == names_a[i + 1]
            a.step(a.action_space.sample())
        assert not np.array_equal(frames_c[0], frames_a[0])
    # Different seeds pick different videos over a few resets (of the 2 training videos any machine has).
    with closing(make("DistractingDMC-finger-spin-v0", **{**kwargs, "videos": "train"})) as c:
        seen = {c.reset(seed=s)[1]["video"] for s in range(8)}
        assert len(seen) > 1


def test_dm_control_rendering_is_unaffected_by_our_renders():
    """dm_control tracks the current OpenGL context per thread: our renders must go through it, or its
    physics.render would draw into our context."""
    reference = suite.load("cartpole", "swingup", task_kwargs={"random": 0})
    reference.reset()
    before = reference.physics.render(64, 64, camera_id=0)
    with closing(make("DistractingDMC-cartpole-swingup-v0")) as env:
        env.reset(seed=0)
        env.step(env.action_space.sample())
        after = reference.physics.render(64, 64, camera_id=0)
        obs, *_ = env.step(env.action_space.sample())
        np.testing.assert_array_equal(after, before)
        # ... and the physics of our env can be rendered by dm_control too (at most its buffer's size).
        frame = env.unwrapped.physics.render(84, 84, camera_id=0)
        assert frame.shape == (84, 84, 3) and frame.std() > 1
        obs_again, *_ = env.step(env.action_space.sample())
        assert obs_again.std() > 1 and not np.array_equal(obs_again[6:9], obs[6:9])


# ----------------------------------------------------------------------------------------- distractions
def _segmentation(env: DistractingDMCEnv) -> np.ndarray:
    """Per pixel of the env's last frame, by MuJoCo's segmentation rendering (flat id colours, as
    ``mujoco.Renderer`` does it, here through the env's own contexts): the geom id, -2 for another object
    (a tendon, a site), -1 for nothing."""
    renderer = FrameRenderer(env.physics, env.size, env.size, env.camera_id, shadows=False)
    try:
        scene = renderer.update_scene(env.physics.data.ptr, skybox=False)
        for ours, theirs in zip(env.scene.camera, scene.camera, strict=True):
            theirs.pos[:], theirs.forward[:], theirs.up[:] = ours.pos, ours.forward, ours.up
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        rgb = renderer.render(with_depth=False).astype(np.int64)
    finally:
        renderer.close()
    segid = rgb[:, :, 0] + 256 * rgb[:, :, 1] + 65536 * rgb[:, :, 2] - 1
    ids = np.full(segid.shape, -1, np.int64)
    for sid in np.unique(segid[segid >= 0]):
        geom = scene.geoms[int(sid)]
        ids[segid == sid] = geom.objid if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM else -2
    return ids


def _frames_over_black_and_white(env: DistractingDMCEnv) -> tuple[np.ndarray, np.ndarray]:
    """The env's current frame rendered by MuJoCo over a black background (skybox off) and over a white
    skybox (haze off), same camera: where the floor shows, the difference is what OpenGL lets through."""
    renderer, model = env._renderer, env.physics.model.ptr
    frames = []
    for white in (False, True):
        if white:
            skybox = int(np.flatnonzero(model.tex_type == mujoco.mjtTexture.mjTEXTURE_SKYBOX)[0])
            start = model.tex_adr[skybox]
            size = model.tex_width[skybox] * model.tex_height[skybox] * model.tex_nchannel[skybox]
            model.tex_data[start : start + size] = 255
            renderer.upload_texture(skybox)
        scene = renderer.update_scene(env.physics.data.ptr, skybox=white)
        scene.flags[mujoco.mjtRndFlag.mjRND_HAZE] = False
        if env.camera_distraction is not None:
            CameraDistraction.apply_pose(scene, *env._camera_pose())
        frames.append(renderer.render(with_depth=False).astype(float))
    return frames[0], frames[1]


@pytest.mark.parametrize("domain_task", ["cartpole-swingup", "walker-walk", "reacher-easy", "ball_in_cup-catch"])
def test_body_is_not_painted_over(domain_task):
    """Over the video and over a black background (same camera, same state), the body's pixels are
    identical; the sky is the video frame exactly and the floor is the floor blended over the video with
    the domain's alpha."""
    env_id = f"DistractingDMC-{domain_task}-v0"
    with closing(make(env_id, background=True, distraction="hard", camera=True, colour=True, videos="test")) as env:
        a = env.unwrapped
        env.action_space.seed(11)
        obs_a, _ = a.reset(seed=11)
        for _ in range(3):
            obs_a, *_ = a.step(env.action_space.sample())
        img_a = obs_a[6:9].transpose(1, 2, 0)
        ids = _segmentation(a)
        model = a.physics.model.ptr
        grid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "grid")
        floor_ids = np.flatnonzero(model.geom_matid == grid)
        floor = np.isin(ids, floor_ids)
        body = (ids != -1) & ~floor  # every other geom (arena walls included), tendons and sites
        assert body.sum() > 20, "the body should be in view"
        video = a.background_frame.copy()
        over_black, over_white = _frames_over_black_and_white(a)
        np.testing.assert_array_equal(img_a[body], over_black[body].astype(np.uint8))

        sky = ids == -1
        np.testing.assert_array_equal(img_a[sky], video[sky])
        # Floor pixels with only sky behind them: exactly what OpenGL blends over a background, measured
        # with a black and a white sky (MuJoCo draws a transparent plane twice: (1 - alpha)^2 shows through).
        alpha = ground_plane_alpha(a.domain)
        if floor.any():
            through = (over_white[floor] - over_black[floor]) / 255.0
            assert np.abs(through - (1 - alpha) ** 2).max() <= 3 / 255  # 8-bit rounding, two passes
            expected = over_black[floor] + through * video[floor]
            assert np.abs(img_a[floor] - expected).max() <= 3.0
        assert sky.any() or (floor.any() and alpha < 1.0), "some background should show"


def test_train_and_test_backgrounds_are_disjoint_on_rendered_frames():
    train_frames = np.concatenate(V.resized_videos("train", (84, 84), num_videos=2))
    test_frames = np.concatenate(V.resized_videos("test", (84, 84)))
    for split, own, other in (("train", train_frames, test_frames), ("test", test_frames, train_frames)):
        with closing(make("DistractingDMC-reacher-easy-v0", videos=split)) as env:
            u = env.unwrapped
            for seed in range(3):
                obs, info = env.reset(seed=seed)
                for _ in range(2):
                    obs, _, _, _, info = env.step(env.action_space.sample())
                ids = _segmentation(u)
                sky = ids == -1
                assert sky.sum() > 1000  # reacher: transparent floor, the video fills the view
                pixels = obs[6:9].transpose(1, 2, 0)[sky]
                assert any(np.array_equal(f[sky], pixels) for f in own), f"{split}: not a frame of its split"
                assert not any(np.array_equal(f[sky], pixels) for f in other), f"{split}: a frame of the other"
                names = {s.name for s in V.list_videos(split, num_videos=2 if split == "train" else None)}
                assert info["video"] in names


def test_static_background_keeps_one_frame_and_dynamic_moves():
    with closing(make("DistractingDMC-reacher-easy-v0", dynamic=False, videos="test")) as env:
        env.reset(seed=0)
        first = env.unwrapped.background_frame.copy()
        for _ in range(3):
            env.step(env.action_space.sample())
        np.testing.assert_array_equal(env.unwrapped.background_frame, first)
    with closing(make("DistractingDMC-reacher-easy-v0", dynamic=True, videos="test")) as env:
        env.reset(seed=0)
        index = env.unwrapped.background.frame_index
        env.step(env.action_space.sample())
        assert abs(env.unwrapped.background.frame_index - index) == 4  # one frame per physics step
        assert env.unwrapped.camera_distraction is None and env.unwrapped.colour_distraction is None


@pytest.mark.slow  # builds an env per protocol and difficulty
def test_protocols_and_difficulty_resolution():
    with closing(make("DistractingDMC-cheetah-run-v0")) as env:
        u = env.unwrapped
        assert u.background is not None and u.camera_distraction is None and u.colour_distraction is None
        assert u.background.names == [s.name for s in V.list_videos("train", num_videos=2)]
    with closing(make("DistractingDMC-cheetah-run-v0", videos="test")) as env:
        assert env.unwrapped.background.names == [s.name for s in V.list_videos("test")]
    with closing(make("DistractingDMC-cheetah-run-v0", protocol="dcs", distraction="easy", videos="test")) as env:
        u = env.unwrapped
        assert len(u.background.names) == clips("test", 4) and u.scale == 0.1  # 4, or all installed (warned)
        assert u.camera_distraction.params.horizontal_delta == pytest.approx(math.pi / 2 * 0.1)
        assert u.colour_distraction.params.max_delta == pytest.approx(0.1)
    with closing(make("DistractingDMC-cheetah-run-v0", protocol="dcs", distraction="medium", videos="test",
                      video_set="photos")) as env:  # fmt: skip
        assert len(env.unwrapped.background.names) == 8
    with (
        pytest.warns(UserWarning, match="fewer than the 8"),
        closing(make("DistractingDMC-cheetah-run-v0", protocol="dcs", distraction="medium", videos="train")) as env,
    ):
        assert len(env.unwrapped.background.names) == len(V.list_videos("train"))
    with closing(make("DistractingDMC-cheetah-run-v0", video_set="photos", videos="test")) as env:
        assert [s.kind for s in V.list_videos("test", video_set="photos")] == ["photo"] * 11
        assert env.unwrapped.background.names == [s.name for s in V.list_videos("test", video_set="photos")]
    with closing(make("DistractingDMC-cheetah-run-v0", distraction=None)) as env:
        u = env.unwrapped
        assert u.background is None and u.camera_distraction is None and u.colour_distraction is None


def test_davis_directory_drives_the_env(tmp_path, monkeypatch):
    from tests.envs.test_videos import make_fake_davis

    monkeypatch.setenv("SB3_DSR_CACHE", str(tmp_path / "cache"))
    davis = make_fake_davis(tmp_path / "davis", train=2, val=30)
    with closing(make("DistractingDMC-reacher-easy-v0", davis_dir=davis)) as env:
        _, info = env.reset(seed=0)
        assert env.unwrapped.background.names == ["bear", "bmx-bumps"] and info["video"] in ("bear", "bmx-bumps")
    monkeypatch.setenv("DAVIS_DIR", str(davis))
    with closing(make("DistractingDMC-reacher-easy-v0", videos="test")) as env:
        _, info = env.reset(seed=0)
        assert len(env.unwrapped.background.names) == 30 and info["video"] in V.DAVIS17_VALIDATION_VIDEOS
    monkeypatch.setenv("DAVIS_DIR", str(tmp_path / "missing"))
    with pytest.raises(FileNotFoundError, match="missing.*does not exist"):
        make("DistractingDMC-reacher-easy-v0")


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (dict(distraction="extreme"), ValueError, "Unknown difficulty 'extreme'"),
        (dict(distraction="easy"), ValueError, "would change nothing under protocol='paper'"),
        (dict(distraction=0.2), ValueError, "would change nothing under protocol='paper'"),
        (dict(distraction=1.5), ValueError, "out of range"),
        (dict(distraction=None, camera=True), ValueError, "distraction=None is the clean task"),
        (dict(videos="val"), ValueError, "videos='val' is not a split"),
        (dict(protocol="stone"), ValueError, "protocol='stone'"),
        (dict(action_repeat=0), ValueError, "action_repeat=0 is out of range"),
        (dict(size=8), ValueError, "size=8 is out of range"),
        (dict(frame_stack=2.5), TypeError, "frame_stack must be an int"),
        (dict(camera_id=7), ValueError, "camera_id=7 is out of range"),
        (dict(num_videos=99), ValueError, "num_videos=99 is out of range"),
        (dict(render_mode="human"), ValueError, "render_mode='human'"),
        (dict(slices=2), ValueError, "slices=2 is out of range"),
    ],
)
def test_bad_options_raise_clear_errors(kwargs, error, match):
    with pytest.raises(error, match=match):
        DistractingDMCEnv("cartpole", "swingup", **kwargs)


def test_difficulty_under_the_paper_protocol():
    """Under protocol='paper' the level sizes only the camera and colour distractions that are asked for."""
    with closing(make("DistractingDMC-cheetah-run-v0", distraction="easy", camera=True)) as env:
        u = env.unwrapped
        assert u.scale == 0.1 and u.colour_distraction is None
        assert u.camera_distraction.params.horizontal_delta == pytest.approx(math.pi / 2 * 0.1)
        assert u.background.names == [s.name for s in V.list_videos("train", num_videos=2)]
    with closing(make("DistractingDMC-cheetah-run-v0", distraction="medium", colour=True)) as env:
        assert env.unwrapped.colour_distraction.params.max_delta == pytest.approx(0.2)
    with closing(make("DistractingDMC-cheetah-run-v0", distraction="medium", protocol="dcs", videos="test")) as env:
        assert env.unwrapped.camera_distraction is not None  # the suite's level: everything scales


def test_task_contradicting_the_id_and_nan_actions_are_named():
    with pytest.raises(ValueError, match=r"contradicts the ID.*DistractingDMC-cheetah-walk-v0"):
        gym.make("DistractingDMC-cheetah-run-v0", task="walk")
    with pytest.raises(ValueError, match=r"contradicts the ID.*DistractingDMC-walker-run-v0"):
        gym.make("DistractingDMC-walker-walk-v0", task="run")  # a real task: it used to be made silently
    with closing(make("DistractingDMC-cartpole-swingup-v0", distraction=None)) as env:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="not finite"):
            env.step(np.array([np.nan], dtype=np.float32))
        with pytest.raises(ValueError, match="not finite"):
            env.step(np.array([np.inf], dtype=np.float32))
        env.step(np.zeros(1, dtype=np.float32))  # still usable


def test_unknown_task_lists_what_exists():
    with pytest.raises(ValueError, match=r"'cheetah'-'fly'.*registered: reacher-easy.*cheetah: run"):
        DistractingDMCEnv("cheetah", "fly")
    with pytest.raises(gym.error.Error):
        gym.make("DistractingDMC-cheetah-fly-v0")


# --------------------------------------------------------------------------------- distraction components
def _suite_sphere(v):
    """The Distracting Control Suite's cart2sphere, written out independently: (r, azimuth, polar)."""
    return np.array([np.sqrt(np.sum(v**2)), np.arctan2(v[1], v[0]), np.arctan2(np.sqrt(np.sum(v[:2] ** 2)), v[2])])


def _suite_cart(s):
    r, h, v = s
    return np.array([r * np.sin(v) * np.cos(h), r * np.sin(v) * np.sin(h), r * np.cos(v)])


def _suite_reference(params, start, seed, steps):
    """The suite's camera state machine (setup_camera + _apply per step) on the same random numbers as ours."""
    rng = np.random.default_rng(seed)
    r0, h0, v0 = _suite_sphere(start)
    scaling = r0 / 4.0
    hi = [r0 + r0 * params.max_zoom_out, h0 + params.horizontal_delta, v0 + params.vertical_delta]
    lo = [max(r0 - r0 * params.max_zoom_in, 0.0), h0 - params.horizontal_delta, v0 - params.vertical_delta]
    if params.limit_to_upper_quadrant:
        hi[2], lo[2] = min(hi[2], np.pi / 2), max(lo[2], 0.0)
        hi[1], lo[1] = min(hi[1], 0.0), max(lo[1], -np.pi)
    h, v, r = rng.uniform(lo[1], hi[1]), rng.uniform(lo[2], hi[2]), rng.uniform(lo[0], hi[0])
    roll = rng.uniform(-params.roll_delta, params.roll_delta)
    vel = rng.standard_normal(3)
    vel = vel / np.sqrt(np.sum(vel**2)) * rng.uniform(0.0, params.max_vel)
    roll_vel = rng.uniform(-params.max_roll_vel, params.max_roll_vel)
    positions, rolls = [], []
    for _ in range(steps + 1):  # reset applies one step, then one per physics step
        vel = vel + rng.standard_normal(3) * params.vel_std * scaling
        roll_vel += rng.standard_normal() * params.roll_std
        norm = np.sqrt(np.sum(vel**2))
        if norm > params.max_vel * scaling:
            vel = vel * (params.max_vel * scaling) / norm
        roll_vel = np.clip(roll_vel, -params.max_roll_vel, params.max_roll_vel)
        cart = _suite_cart([r, h, v])
        new = np.clip(_suite_sphere(cart + vel), lo, hi)
        vel = _suite_cart(new) - cart
        r, h, v = new
        roll2 = np.clip(roll + roll_vel, -params.roll_delta, params.roll_delta)
        roll_vel, roll = roll2 - roll, roll2
        positions.append(_suite_cart(new))
        rolls.append(roll)
    return np.array(positions), np.array(rolls), scaling


@pytest.mark.parametrize("domain", ["reacher", "walker"])
def test_camera_walk_is_the_suites_update(domain):
    params = camera_params(domain, 0.3, dynamic=True)
    start = np.array([0.3, -2.0, 0.7]) if domain == "walker" else np.array([0.0, 0.0, 0.75])
    reference, rolls, scaling = _suite_reference(params, start, seed=4, steps=300)
    cam = CameraDistraction(params)
    rng = np.random.default_rng(4)
    cam.reset(rng, start)
    ours, our_rolls = [cam.position], [cam.roll]
    for _ in range(300):
        cam.step(rng, 1)
        ours.append(cam.position)
        our_rolls.append(cam.roll)
    np.testing.assert_allclose(np.array(ours), reference, atol=1e-9)
    np.testing.assert_allclose(our_rolls, rolls, atol=1e-12)
    steps = np.linalg.norm(np.diff(reference, axis=0), axis=1)
    assert steps.max() <= params.max_vel * scaling + 1e-9  # the speed limit is r0 / 4 times max_vel
    assert steps.max() > 0.5 * params.max_vel * scaling  # and the walk gets near it


@pytest.mark.parametrize(
    ("env_id", "tracking"),
    [
        ("DistractingDMC-reacher-easy-v0", False),
        ("DistractingDMC-ball_in_cup-catch-v0", False),
        ("DistractingDMC-finger-spin-v0", False),
        ("DistractingDMC-walker-walk-v0", True),
    ],
)
def test_camera_speed_is_scaled_by_the_start_radius(env_id, tracking):
    """The suite scales the camera speed by its start radius / 4 (the distance from the world origin for a
    fixed camera, from the first body's centre of mass for a tracking one): every task turns alike."""
    with closing(make(env_id, distraction="hard", camera=True, shadows=False)) as env:
        u = env.unwrapped
        env.reset(seed=0)
        data = u.physics.named.data
        cam_pos = np.array(u.physics.data.cam_xpos[0])
        centre = np.array(data.subtree_com[1]) if tracking else np.zeros(3)
        assert u.camera_distraction.start_radius == pytest.approx(np.linalg.norm(cam_pos - centre), rel=1e-9)
        assert u.camera_distraction.velocity_scale == pytest.approx(np.linalg.norm(cam_pos - centre) / 4.0)
        params = u.camera_distraction.params
        # Angular speed bound (max_vel * (r0 / 4) / r) is the same for every task: at most 0.3 rad/step at r0/4.
        before = u.camera_distraction.position
        moved = []
        for _ in range(25):
            env.step(env.action_space.sample())
            after = u.camera_distraction.position
            moved.append(np.linalg.norm(after - before) / u.action_repeat)
            before = after
        assert max(moved) <= params.max_vel * np.linalg.norm(cam_pos - centre) / 4.0 + 1e-9


@pytest.mark.parametrize("domain_task", ["reacher-easy", "walker-walk", "cartpole-swingup"])
def test_camera_with_zero_ranges_is_the_tasks_own_camera(domain_task):
    env_id = f"DistractingDMC-{domain_task}-v0"
    with (
        closing(make(env_id, distraction=0.0, camera=True, background=False)) as moved,
        closing(make(env_id, distraction=None)) as plain,
    ):
        a, _ = moved.reset(seed=3)
        b, _ = plain.reset(seed=3)
        np.testing.assert_allclose(a.astype(int), b.astype(int), atol=2)  # float rounding of the pose only
        assert np.mean(a != b) < 0.01


def test_camera_stays_in_its_ranges():
    params = camera_params("walker", 0.3, dynamic=True)
    cam = CameraDistraction(params)
    rng = np.random.default_rng(1)
    start = np.array([0.0, -2.0, 0.5])
    cam.reset(rng, start)
    r0, h0, v0 = _suite_sphere(start)
    first = cam.sphere.copy()
    for _ in range(500):
        cam.step(rng, 4)
        r, h, v = cam.sphere
        assert r0 * (1 - params.max_zoom_in) - 1e-9 <= r <= r0 * (1 + params.max_zoom_out) + 1e-9
        assert abs(h - h0) <= params.horizontal_delta + 1e-9 and h <= 1e-12
        assert v <= np.pi / 2 + 1e-12 and abs(v - v0) <= params.vertical_delta + 1e-9
        assert abs(cam.roll) <= params.roll_delta + 1e-12
    assert np.abs(cam.sphere - first).max() > 0.05  # it moved
    static = CameraDistraction(camera_params("walker", 0.3, dynamic=False))
    static.reset(rng, start)
    before = static.sphere.copy()
    static.step(rng, 10)
    np.testing.assert_array_equal(static.sphere, before)


def test_colour_distraction_ranges():
    rgba = np.array([[0.7, 0.5, 0.3, 1.0], [0.05, 0.95, 0.5, 0.3]])
    original = rgba.copy()
    colour = ColourDistraction(rgba, colour_params(0.2, dynamic=True))
    rng = np.random.default_rng(0)
    lo, hi = np.clip(original[:, :3] - 0.2, 0, 1), np.clip(original[:, :3] + 0.2, 0, 1)
    colour.reset(rng)
    first = rgba[:, :3].copy()
    assert np.all(first >= lo) and np.all(first <= hi) and not np.allclose(first, original[:, :3])
    for _ in range(200):
        colour.step(rng, 2)
        assert np.all(rgba[:, :3] >= lo - 1e-12) and np.all(rgba[:, :3] <= hi + 1e-12)
    np.testing.assert_array_equal(rgba[:, 3], original[:, 3])  # alpha kept
    assert not np.allclose(rgba[:, :3], first)
    colour.restore()
    np.testing.assert_array_equal(rgba, original)


def test_video_bounces_at_the_ends():
    video = np.zeros((4, 2, 2, 3), np.uint8)
    bg = VideoBackground({(2, 2): [video]}, ["v"], floor_alpha=0.3, dynamic=True)
    bg.frame_index, bg.direction = 2, 1
    seen = []
    for _ in range(8):
        bg.step(1)
        seen.append(bg.frame_index)
    assert seen == [3, 2, 1, 0, 1, 2, 3, 2]  # ping-pong over 0..3
    bg.frame_index, bg.direction = 1, -1
    bg.step(5)
    assert bg.frame_index == 2  # 0, 1, 2, 3, 2


@pytest.mark.parametrize(("alpha", "weight"), [(0.0, None), (0.3, None), (0.3, 0.49), (1.0, None)])
def test_composite_against_float_formula(alpha, weight):
    rng = np.random.default_rng(0)
    h, w = 6, 7
    opacity = 1.0 - (1.0 - alpha if weight is None else weight)  # of the floor, as drawn over black
    video = rng.integers(0, 256, size=(1, h, w, 3), dtype=np.uint8)
    floor_colour = rng.integers(30, 256, size=(h, w, 3))
    body = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    kind = rng.integers(0, 3, size=(h, w))  # 0 sky, 1 transparent floor over sky, 2 opaque body
    depth = np.where(kind == 2, 0.9, 1.0).astype(np.float32)
    if alpha >= 1.0:
        depth[kind == 1] = 0.95  # an opaque floor writes depth like any opaque geom
    frame = np.zeros((h, w, 3), np.uint8)
    floor_px = kind == 1
    frame[floor_px] = np.round(opacity * floor_colour[floor_px]).astype(np.uint8)  # floor blended over black
    frame[kind == 2] = body[kind == 2]
    bg = VideoBackground({(h, w): [video]}, ["v"], floor_alpha=alpha, dynamic=False, floor_video_weight=weight)
    out = bg.composite(frame, depth)
    assert out is frame
    np.testing.assert_array_equal(frame[kind == 2], body[kind == 2])
    sky = (kind == 0) | (floor_px & (np.round(opacity * floor_colour) == 0).all(axis=2))
    np.testing.assert_array_equal(frame[sky], video[0][sky])
    blended = floor_px & ~sky
    expected = opacity * floor_colour[blended] + (1 - opacity) * video[0][blended].astype(float)
    assert np.all(np.abs(frame[blended] - expected) <= 1.0)


def test_floor_video_weight_matches_mujoco_double_drawing():
    """MuJoCo draws a transparent plane twice: the video shows through with weight (1 - alpha)^2."""
    assert floor_video_weight(0.3) == pytest.approx(0.7**2, abs=0.005)
    assert floor_video_weight(0.5) == pytest.approx(0.5**2, abs=0.005)
    assert floor_video_weight(0.0) == 1.0 and floor_video_weight(1.0) == 0.0


def test_package_exports():
    assert envs.dmc_env_id("walker", "walk") == "DistractingDMC-walker-walk-v0"
    assert set(DMC_TASKS.values()) <= {2, 4, 8} and DMC_TASKS[("cartpole", "swingup")] == 8
