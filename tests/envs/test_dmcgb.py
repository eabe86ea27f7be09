"""Tests of the DMControl Generalization Benchmark modes of DistractingDMC (protocol="color_easy" etc.)."""

from __future__ import annotations

import os
import pickle
import shutil
import warnings
from contextlib import closing
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering

import cv2
import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

from envs import DMC_TASKS, dmc_env_id, dmcgb
from envs.distractions import SceneColours, TextureRecolour, VideoBackground
from envs.dmc import DistractingDMCEnv

WALKER = "DistractingDMC-walker-walk-v0"


@pytest.fixture(autouse=True)
def _no_user_data(monkeypatch):
    monkeypatch.delenv("DAVIS_DIR", raising=False)
    monkeypatch.delenv("DMCGB_DIR", raising=False)
    warnings.filterwarnings("ignore", message=".*footage sequences are not installed")  # one test clip here


def _make(protocol: str, **kwargs) -> DistractingDMCEnv:
    return gym.make(WALKER, protocol=protocol, **kwargs)


def _write_video(path: Path, colours: list[tuple[int, int, int]], size: int = 32) -> None:
    """A tiny MPEG-4 video, one flat colour per frame."""
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("mpeg4", rate=25)
        stream.width = stream.height = size
        stream.pix_fmt = "yuv420p"
        for rgb in colours:
            image = np.full((size, size, 3), rgb, np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _fake_colours() -> list[dict[str, np.ndarray]]:
    return [
        {"skybox_rgb": np.array([0.9, 0.1, 0.1]), "grid_rgb1": np.array([0.0, 0.5, 0.0]),
         "grid_rgb2": np.array([0.1, 0.6, 0.1]), "self_rgb": np.array([0.1, 0.1, 0.9])},
        {"skybox_rgb": np.array([0.1, 0.9, 0.1]), "grid_rgb1": np.array([0.5, 0.0, 0.5]),
         "grid_rgb2": np.array([0.6, 0.1, 0.6]), "self_rgb": np.array([0.9, 0.9, 0.1])},
        {"skybox_rgb": np.array([0.2, 0.2, 0.2]), "grid_rgb1": np.array([0.7, 0.7, 0.0]),
         "grid_rgb2": np.array([0.8, 0.8, 0.1]), "self_rgb": np.array([0.0, 0.9, 0.9])},
    ]  # fmt: skip


def make_fake_dmcgb(root: Path, videos: bool = True) -> Path:
    """A miniature DMC-GB data folder in its layout: color_hard.pt in torch.save's legacy format (DMC-GB's),
    and video_hard/video0..99.mp4 made of two distinct tiny videos."""
    import torch

    root.mkdir(parents=True, exist_ok=True)
    torch.save(_fake_colours(), root / "color_hard.pt", _use_new_zipfile_serialization=False)
    if videos:
        (root / "video_hard").mkdir()
        _write_video(root / "video_hard" / "video0.mp4", [(200, 40 * i, 0) for i in range(6)])
        _write_video(root / "video_hard" / "video1.mp4", [(0, 40 * i, 200) for i in range(5)])
        for i in range(2, dmcgb.DMCGB_NUM_VIDEOS["video_hard"]):
            shutil.copyfile(root / "video_hard" / f"video{i % 2}.mp4", root / "video_hard" / f"video{i}.mp4")
    return root


def _compiled_texels(name: str, **colours: np.ndarray) -> np.ndarray:
    """The texels MuJoCo compiles for dm_control's texture ``name`` with some of its colours replaced."""
    attrs = dict(dmcgb.dm_control_scene()[name])
    attrs.update({key: " ".join(map(str, np.asarray(value, dtype=float))) for key, value in colours.items()})
    xml = "<mujoco><asset><texture " + " ".join(f'{k}="{v}"' for k, v in attrs.items()) + "/></asset></mujoco>"
    return mujoco.MjModel.from_xml_string(xml).tex_data.astype(int)


def _texels(env: DistractingDMCEnv, name: str) -> np.ndarray:
    model = env.physics.model.ptr
    t = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, name)
    size = model.tex_height[t] * model.tex_width[t] * model.tex_nchannel[t]
    return model.tex_data[model.tex_adr[t] : model.tex_adr[t] + size].astype(int)


def _self_rgba(env: DistractingDMCEnv) -> np.ndarray:
    model = env.physics.model.ptr
    return np.array(model.mat_rgba[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "self")])


def _decode_with_opencv(path: Path, size: int) -> np.ndarray:
    """An independent decoder: OpenCV's, resized bilinearly as DMC-GB does."""
    capture, frames = cv2.VideoCapture(str(path)), []
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        frames.append(cv2.resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), (size, size), interpolation=cv2.INTER_LINEAR))
    capture.release()
    return np.stack(frames)


# ------------------------------------------------------------------------------------------ the modes
def test_modes_keep_the_clean_physics_and_change_only_pixels():
    """Same seed and actions: rewards and physics state of every mode are the clean env's, step by step; the
    pictures differ; protocol="clean" is distraction=None."""
    protocols = ["clean", "color_hard", "video_hard", "video_easy"]
    made = {p: _make(p) for p in protocols}
    with closing(gym.make(WALKER, distraction=None)) as none:
        try:
            obs = {p: env.reset(seed=7)[0] for p, env in made.items()}
            np.testing.assert_array_equal(obs["clean"], none.reset(seed=7)[0])
            rng = np.random.default_rng(0)
            for _ in range(12):
                action = rng.uniform(-1, 1, size=6).astype(np.float32)
                steps = {p: env.step(action) for p, env in made.items()}
                clean = made["clean"].unwrapped.physics
                for p in protocols[1:]:
                    assert steps[p][1] == steps["clean"][1]  # reward, exactly
                    physics = made[p].unwrapped.physics
                    np.testing.assert_array_equal(physics.data.qpos, clean.data.qpos)
                    np.testing.assert_array_equal(physics.data.qvel, clean.data.qvel)
                    assert not np.array_equal(steps[p][0], steps["clean"][0])
            assert steps["color_hard"][4]["dmcgb_source"] == "stand-in"
            assert "video" in steps["video_hard"][4] and "video" not in steps["clean"][4]
        finally:
            for env in made.values():
                env.close()


def test_video_easy_replaces_the_sky_and_video_hard_the_floor_too():
    """Pixel classes from MuJoCo's segmentation of the clean scene: video_easy shows the video where only sky
    is, and the clean floor and body; video_hard the video on sky and floor, and the clean body."""
    made = {p: _make(p).unwrapped for p in ("clean", "video_easy", "video_hard")}
    try:
        for env in made.values():
            env.reset(seed=3)
        clean = made["clean"]
        qpos = clean.physics.data.qpos.copy()
        qpos[2] += 0.4  # tilt the torso: a pose of its own
        frames = {p: env.render_state(qpos) for p, env in made.items()}
        seg = clean.segmentation(qpos)
        model = clean.physics.model.ptr
        grid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "grid")
        floor = np.isin(seg, np.flatnonzero(model.geom_matid == grid))
        sky, body = seg == -1, (seg >= 0) & ~floor
        assert floor.sum() > 500 and sky.sum() > 500 and body.sum() > 100
        for mode, video_where, clean_where in (("video_easy", sky, floor | body), ("video_hard", sky | floor, body)):
            video = made[mode].background_frame
            np.testing.assert_array_equal(frames[mode][video_where], video[video_where])
            np.testing.assert_array_equal(frames[mode][clean_where], frames["clean"][clean_where])
    finally:
        for env in made.values():
            env.close()


def test_two_seeds_give_different_colours_and_videos_one_seed_the_same():
    with closing(_make("color_hard")) as env:
        u = env.unwrapped
        obs0, first = env.reset(seed=0)
        sky0, floor0, self0 = _texels(u, "skybox"), _texels(u, "grid"), _self_rgba(u)
        obs1, second = env.reset(seed=1)
        assert first["colour_index"] != second["colour_index"] and not np.array_equal(obs0, obs1)
        assert not np.array_equal(_texels(u, "skybox"), sky0) and not np.array_equal(_texels(u, "grid"), floor0)
        assert not np.array_equal(_self_rgba(u), self0)
        entry = u.scene_colours.colour_set[second["colour_index"]]
        np.testing.assert_allclose(_self_rgba(u), [*entry["self_rgb"], 1.0])  # the agent's colour
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            warnings.simplefilter("ignore", dmcgb.DMCGBStandInWarning)  # expected here (no DMCGB_DIR), tested above
            gym_check_env(u)  # includes: the same seed gives the same observations
    with closing(_make("video_hard")) as env:
        env.reset(seed=0)
        background0 = env.unwrapped.background_frame.copy()
        env.reset(seed=1)
        assert not np.array_equal(env.unwrapped.background_frame, background0)  # another video or frame
        env.reset(seed=0)
        np.testing.assert_array_equal(env.unwrapped.background_frame, background0)


# --------------------------------------------------------------------------------------- DMC-GB's folder
@pytest.mark.parametrize("protocol", ["video_hard", "color_hard"])
def test_stand_ins_warn_at_construction_that_scores_are_not_dmcgbs_and_name_dmcgb_dir(protocol, tmp_path):
    with pytest.warns(dmcgb.DMCGBStandInWarning) as caught:
        env = _make(protocol, size=48)
    env.close()
    (message,) = [str(w.message) for w in caught if w.category is dmcgb.DMCGBStandInWarning]
    assert f"protocol={protocol!r}" in message and "not comparable with DMC-GB's" in message
    assert "DMCGB_DIR" in message and "dmcgb_dir=" in message  # the fix
    with warnings.catch_warnings(record=True) as caught:  # DMC-GB's own data: no warning
        warnings.simplefilter("always")
        _make(protocol, size=48, dmcgb_dir=make_fake_dmcgb(tmp_path / "data")).close()
    assert not [w for w in caught if w.category is dmcgb.DMCGBStandInWarning]


def test_dmcgb_dir_colours_and_videos_in_its_layout(tmp_path, monkeypatch):
    root = make_fake_dmcgb(tmp_path / "data")
    with closing(_make("color_hard", dmcgb_dir=root)) as env:
        u = env.unwrapped
        indices = set()
        for seed in range(2):
            _, info = env.reset(seed=seed)
            indices.add(info["colour_index"])
            assert info["dmcgb_source"] == "dmcgb" and u.metadata["dmcgb"]["source"] == "dmcgb"
            entry = _fake_colours()[info["colour_index"]]
            np.testing.assert_allclose(_self_rgba(u), [*entry["self_rgb"], 1.0])
            sky = _compiled_texels("skybox", rgb1=entry["skybox_rgb"])
            floor = _compiled_texels("grid", rgb1=entry["grid_rgb1"], rgb2=entry["grid_rgb2"])
            assert np.abs(_texels(u, "skybox") - sky).max() <= 1 and np.array_equal(_texels(u, "grid"), floor)
        assert len(indices) == 2
    monkeypatch.setenv("DMCGB_DIR", str(root))  # the variable works as the argument does
    with closing(_make("video_hard", video_order="cycle")) as env:
        u = env.unwrapped
        _, info = env.reset(seed=0)
        assert info["dmcgb_source"] == "dmcgb" and info["video"] == "video1"  # DMC-GB's order: video1 first
        expected = _decode_with_opencv(root / "video_hard" / "video1.mp4", 84)
        for frame in range(7):  # one video frame per agent step, looping
            assert np.abs(u.background_frame.astype(int) - expected[frame % 5]).max() <= 2
            env.step(env.action_space.sample())
        _, info = env.reset(seed=0)
        assert info["video"] == "video2" and u.background.frame_index == 0
    with closing(_make("video_hard")) as env:  # video_order="random": the seed draws video and frame
        names = {env.reset(seed=seed)[1]["video"] for seed in range(6)}
        assert len(names) > 1 and names <= {f"video{i}" for i in range(100)}


def test_missing_dmcgb_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"lacks color_hard\.pt.*color_easy\.pt, color_hard\.pt, video_easy"):
        _make("color_hard", dmcgb_dir=tmp_path)
    root = make_fake_dmcgb(tmp_path / "partial", videos=False)
    (root / "video_hard").mkdir()
    _write_video(root / "video_hard" / "video0.mp4", [(0, 0, 0)] * 2)
    with pytest.raises(FileNotFoundError, match=r"lacks video_hard/video1\.mp4 and 98 more of its 100 files"):
        _make("video_hard", dmcgb_dir=root)
    with pytest.raises(FileNotFoundError, match=r"lacks video_easy/video0\.mp4 and 9 more.*video_hard/video0\.mp4"):
        _make("video_easy", dmcgb_dir=root)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        _make("color_easy", dmcgb_dir=tmp_path / "nowhere")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(protocol="color_hard", distraction="easy"), "has no meaning under protocol='color_hard'"),
        (dict(protocol="video_hard", camera=True), "camera=True is a Distracting Control Suite distraction"),
        (dict(protocol="clean", background=True), "background=True is a Distracting Control Suite"),
        (dict(protocol="paper", dmcgb_dir="."), "dmcgb_dir is read by the DMC-GB protocols only"),
        (dict(protocol="video_easy", video_order="shuffle"), "video_order='shuffle' is unknown"),
        (dict(protocol="color_medium"), "protocol='color_medium' is unknown"),
    ],
)
def test_bad_dmcgb_options_raise_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DistractingDMCEnv("walker", "walk", **kwargs)


# ------------------------------------------------------------------------------------------ colour files
def test_colour_files_are_read_in_every_format_and_never_run_code(tmp_path):
    import torch

    entries = _fake_colours()
    torch.save(entries, tmp_path / "legacy.pt", _use_new_zipfile_serialization=False)
    torch.save(entries, tmp_path / "zip.pt")
    with open(tmp_path / "plain.pkl", "wb") as f:
        pickle.dump(entries, f)
    for name in ("legacy.pt", "zip.pt", "plain.pkl"):
        loaded = dmcgb.load_colour_file(tmp_path / name)
        assert [sorted(e) for e in loaded] == [sorted(e) for e in entries]
        for got, want in zip(loaded, entries, strict=True):
            for key in want:
                np.testing.assert_array_equal(got[key], want[key])

    class Payload:
        def __reduce__(self):
            return (os.system, ("touch " + str(tmp_path / "ran"),))

    with open(tmp_path / "evil.pt", "wb") as f:
        pickle.dump([{"self_rgb": Payload()}], f)
    with pytest.raises(ValueError, match=r"refusing to load .*system"):
        dmcgb.load_colour_file(tmp_path / "evil.pt")
    assert not (tmp_path / "ran").exists()
    for bad, match in (
        ([{"grid_texrepeat": np.array([1.0, 1.0])}], r"keys \['grid_texrepeat'\] that are not supported"),
        ([{"self_rgb": np.array([1.5, 0.0, 0.0])}], r"self_rgb=\[1.5, 0.0, 0.0\] is not an RGB triple"),
        ({"self_rgb": np.zeros(3)}, "holds dict, not a non-empty list"),
    ):
        torch.save(bad, tmp_path / "bad.pt")
        with pytest.raises(ValueError, match=match):
            dmcgb.load_colour_file(tmp_path / "bad.pt")


def test_recoloured_textures_match_what_mujoco_compiles():
    """Our in-place rewrite against MuJoCo compiling the same texture from the new colours: the checker floor
    exactly, the gradient skybox within one grey level, the marks exactly."""
    scene = dmcgb.dm_control_scene()
    env = DistractingDMCEnv("walker", "walk", distraction=None)
    try:
        rng = np.random.default_rng(5)
        for name in ("skybox", "grid"):
            recolour = TextureRecolour(env.physics.model.ptr, name, scene[name])
            for _ in range(2):
                rgb1, rgb2, mark = rng.uniform(0, 1, size=(3, 3))
                recolour.apply(rgb1, rgb2, mark)
                ours, theirs = _texels(env, name), _compiled_texels(name, rgb1=rgb1, rgb2=rgb2, markrgb=mark)
                assert np.abs(ours - theirs).max() <= (0 if name == "grid" else 1)
                assert np.mean(ours != theirs) < 0.2
    finally:
        env.close()


def test_scene_colours_keep_what_an_entry_leaves_out():
    env = DistractingDMCEnv("walker", "walk", distraction=None)
    try:
        model = env.physics.model.ptr
        before = model.tex_data.copy()
        colours = SceneColours(model, [{"self_rgb": np.array([0.2, 0.4, 0.6])}], dmcgb.dm_control_scene())
        colours.reset(np.random.default_rng(0))
        np.testing.assert_allclose(_self_rgba(env), [0.2, 0.4, 0.6, 1.0])
        # No texture key: both textures are rewritten from dm_control's own colours, i.e. unchanged.
        assert np.abs(model.tex_data.astype(int) - before).max() <= 1
        with pytest.raises(ValueError, match="Unknown colour keys"):
            colours.apply({"floor_rgb": np.zeros(3)})
    finally:
        env.close()


def test_stand_in_colour_set_follows_its_stated_procedure():
    scene = dmcgb.dm_control_scene()
    defaults = {
        "skybox_rgb": [float(v) for v in scene["skybox"]["rgb1"].split()],
        "grid_rgb1": [float(v) for v in scene["grid"]["rgb1"].split()],
        "self_rgb": [float(v) for v in scene["self"]["rgba"].split()[:3]],
    }
    assert defaults == {"skybox_rgb": [0.4, 0.6, 0.8], "grid_rgb1": [0.1, 0.2, 0.3], "self_rgb": [0.7, 0.5, 0.3]}
    for mode, std in (("color_easy", 0.1), ("color_hard", 0.2)):
        entries = dmcgb.stand_in_colour_set(mode)
        again = dmcgb.stand_in_colour_set(mode)
        assert len(entries) == 100 and all(
            np.array_equal(a["self_rgb"], b["self_rgb"]) for a, b in zip(entries, again, strict=True)
        )
        for key, centre in defaults.items():
            values = np.array([e[key] for e in entries])
            assert values.min() >= 0.0 and values.max() <= 1.0
            for channel in np.flatnonzero(np.abs(np.array(centre) - 0.5) <= 0.5 - 2.5 * std):  # rarely clipped
                deviations = values[:, channel] - centre[channel]
                assert abs(deviations.std() - std) < 0.25 * std and abs(deviations.mean()) < 0.3 * std
        np.testing.assert_allclose(
            [e["grid_rgb2"] for e in entries], [np.clip(e["grid_rgb1"] + 0.1, 0, 1) for e in entries]
        )
    easy, hard = dmcgb.stand_in_colour_set("color_easy"), dmcgb.stand_in_colour_set("color_hard")
    assert not np.array_equal(easy[0]["self_rgb"], hard[0]["self_rgb"])


def test_video_loops_from_a_given_frame():
    video = np.arange(4, dtype=np.uint8).reshape(4, 1, 1, 1).repeat(3, axis=3)
    bg = VideoBackground({(1, 1): [video]}, ["v"], floor_alpha=0.0, dynamic=True, playback="loop")
    bg.reset(np.random.default_rng(0), video_index=0, frame_index=2)
    seen = []
    for _ in range(5):
        bg.step(1)
        seen.append(int(bg.current_frame((1, 1))[0, 0, 0]))
    assert seen == [3, 0, 1, 2, 3]
    with pytest.raises(ValueError, match="playback='reverse'"):
        VideoBackground({(1, 1): [video]}, ["v"], 0.0, True, playback="reverse")


@pytest.mark.slow  # an env per task and mode
@pytest.mark.parametrize("protocol", ["color_hard", "video_hard"])
def test_every_task_resets_and_steps_in_the_dmcgb_modes(protocol):
    for domain, task in DMC_TASKS:
        with closing(gym.make(dmc_env_id(domain, task), protocol=protocol)) as env:
            obs, info = env.reset(seed=0)
            assert obs.shape == (9, 84, 84) and info["dmcgb_source"] == "stand-in"
            obs, *_ = env.step(env.action_space.sample())
            assert obs.std() > 0
