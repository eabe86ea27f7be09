"""DrivingDistracted-v0 (envs/driving.py) and its distractions (envs/driving_distractions.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env as gym_check_env
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from envs.driving import (
    COLLISION_COEF,
    EGO_COLOUR,
    SCENERY_COLOUR,
    STEER_COEF,
    TABLE2_COLUMNS,
    DrivingDistractedEnv,
    episode_metrics,
)
from envs.driving_distractions import (
    TEST_SPEC,
    TRAIN_SPEC,
    blit_tiled,
    check_disjoint,
    periodic_lines,
    periodic_noise,
)

ROOT = Path(__file__).resolve().parents[1]
NUM_VIDEOS = 2  # keep the first video decode short on a fresh machine
SETTINGS = [None, "train", "test"]


def make(distractions: str | None = "train", **kwargs) -> DrivingDistractedEnv:
    return DrivingDistractedEnv(distractions=distractions, num_videos=NUM_VIDEOS, **kwargs)


def empty_road(**kwargs) -> DrivingDistractedEnv:
    """No traffic, no obstacles, a fixed start speed: the dynamics are known in closed form."""
    kw = {"vehicles_count": 0, "obstacles_count": 0, "start_speed": 20.0, **kwargs}
    return make(None, **kw)


def newest(obs: np.ndarray) -> np.ndarray:
    return obs[-3:].transpose(1, 2, 0)


# ---------------------------------------------------------------------------------------------------------------
# API and checkers
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("distractions", SETTINGS)
def test_gymnasium_and_sb3_env_checkers_pass(distractions):
    spec = EnvSpec(
        "DrivingDistractedCheck-v0",
        entry_point="envs.driving:DrivingDistractedEnv",
        kwargs={"distractions": distractions, "num_videos": NUM_VIDEOS},
    )
    env = gym.make(spec, render_mode="rgb_array")
    gym_check_env(env.unwrapped)  # raises on any failure (seeding, spaces, determinism, render)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(make(distractions), warn=True)
    sb3_warnings = [str(w.message) for w in caught if "stable_baselines3" in w.filename]
    assert sb3_warnings == []


@pytest.mark.parametrize("distractions", SETTINGS)
def test_registered_id_makes_the_env_with_its_kwargs(distractions):
    env = gym.make("envs:DrivingDistracted-v0", distractions=distractions, num_videos=NUM_VIDEOS)
    assert isinstance(env.unwrapped, DrivingDistractedEnv)
    assert env.unwrapped.distractions == distractions
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9, 84, 252) and obs.dtype == np.uint8
    _, _, _, _, info = env.step(env.action_space.sample())
    assert "reward_terms" in info
    env.close()


def test_spaces_and_step_contract():
    env = make("test", max_episode_steps=5)
    assert env.observation_space.shape == (9, 84, 252)
    assert env.observation_space.dtype == np.uint8
    assert env.action_space.shape == (2,)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for k in range(5):
        obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        assert isinstance(reward, float)
        assert not terminated
        assert truncated == (k == 4)
    for key in ("distance", "total_distance", "impulse", "crashed", "speed", "steer", "brake", "reward_terms"):
        assert key in info


def test_frame_size_and_stack_are_configurable():
    env = make("train", frame_height=64, frame_width=128, frame_stack=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (12, 64, 128)


# ---------------------------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("distractions", SETTINGS)
def test_observation_is_not_blank_and_shows_the_ego_car_where_the_view_puts_it(distractions):
    env = make(distractions)
    obs, _ = env.reset(seed=3)
    frame = newest(obs)
    assert frame.reshape(-1, 3).std(axis=0).min() > 15.0
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) >= 6
    ego = np.all(frame == np.array(EGO_COLOUR, dtype=np.uint8), axis=-1)
    assert ego.sum() >= 20  # 5 m x 2 m at 3 px/m, minus outline and headlights
    rows, cols = np.nonzero(ego)
    assert abs(cols.mean() - 0.25 * 252) < 4 and abs(rows.mean() - 0.5 * 84) < 4


def test_frame_stack_holds_the_last_frames_oldest_first():
    env = make("train", render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(obs[0:3], obs[3:6])
    np.testing.assert_array_equal(obs[3:6], obs[6:9])
    previous = env.render()
    obs, *_ = env.step(np.array([0.5, 0.0], dtype=np.float32))
    np.testing.assert_array_equal(newest(obs), env.render())
    np.testing.assert_array_equal(obs[3:6].transpose(1, 2, 0), previous)
    assert not np.array_equal(obs[3:6], obs[6:9])  # the video texture moved


def test_distractions_change_only_scenery_pixels_and_never_the_dynamics():
    envs = {d: make(d, render_mode="rgb_array") for d in SETTINGS}
    for e in envs.values():
        e.reset(seed=11)
    rng = np.random.default_rng(0)
    first_train = None
    for t in range(12):
        action = np.array([rng.uniform(-0.2, 1.0), rng.uniform(-0.05, 0.05)], dtype=np.float32)
        out = {d: e.step(action) for d, e in envs.items()}
        positions = {d: e.vehicle.position.copy() for d, e in envs.items()}
        np.testing.assert_array_equal(positions["train"], positions[None])
        np.testing.assert_array_equal(positions["test"], positions[None])
        assert out["train"][1] == out["test"][1] == out[None][1]

        clean, train, test = (envs[d].render() for d in SETTINGS)
        scenery = np.all(clean == np.array(SCENERY_COLOUR, dtype=np.uint8), axis=-1)
        assert 0.2 < scenery.mean() < 0.8
        task = ~scenery
        np.testing.assert_array_equal(train[task], clean[task])
        np.testing.assert_array_equal(test[task], clean[task])
        diff = np.abs(train[scenery].astype(int) - test[scenery].astype(int)).mean()
        assert diff > 20.0
        assert np.abs(train[scenery].astype(int) - np.array(SCENERY_COLOUR)).mean() > 20.0
        if t == 0:
            first_train = train.copy()
    moved = np.abs(first_train[scenery].astype(int) - train[scenery].astype(int)).mean()
    assert moved > 5.0  # the scenery is animated
    # The next (unseeded) episode has the same traffic too: distractions never consume the simulation's RNG.
    for e in envs.values():
        e.reset()
    layouts = {d: np.array([v.position for v in e.road.vehicles]) for d, e in envs.items()}
    np.testing.assert_array_equal(layouts["train"], layouts[None])
    np.testing.assert_array_equal(layouts["test"], layouts[None])


def test_road_overlays_cover_the_road_but_still_not_the_dynamics():
    clean, over = make(None, render_mode="rgb_array"), make("test", render_mode="rgb_array", road_overlays=True)
    clean.reset(seed=4)
    over.reset(seed=4)
    for _ in range(3):
        clean.step(np.array([0.3, 0.0], dtype=np.float32))
        over.step(np.array([0.3, 0.0], dtype=np.float32))
    np.testing.assert_array_equal(clean.vehicle.position, over.vehicle.position)
    a, b = clean.render(), over.render()
    road = np.all(a == np.array((100, 100, 100), dtype=np.uint8), axis=-1)
    assert road.mean() > 0.2
    assert np.abs(a[road].astype(int) - b[road].astype(int)).mean() > 3.0


def test_same_seed_same_episode_and_distraction_seed_changes_only_the_distractions():
    env = make("test")
    a, _ = env.reset(seed=5)
    pos_a = env.vehicle.position.copy()
    b, _ = env.reset(seed=5)
    np.testing.assert_array_equal(a, b)
    c, info = env.reset(seed=5, options={"distraction_seed": 99})
    np.testing.assert_array_equal(env.vehicle.position, pos_a)
    assert not np.array_equal(a, c)
    assert info["distraction_params"]["split"] == "test"


def test_blank_frame_raises_a_clear_error():
    env = make(None)
    with pytest.raises(RuntimeError, match="SDL_VIDEODRIVER"):
        env._check_not_blank(np.zeros((84, 252, 3), dtype=np.uint8))


_HEADLESS_SCRIPT = """
import os, numpy as np
from envs.driving import DrivingDistractedEnv
print("driver", os.environ.get("SDL_VIDEODRIVER"))
env = DrivingDistractedEnv(distractions=None)
obs, _ = env.reset(seed=0)
print("std", float(obs.std()))
import gymnasium as gym, highway_env
hw = gym.make("highway-fast-v0", render_mode="rgb_array")
hw.reset(seed=0)
print("highway_max", int(hw.render().max()))
"""


@pytest.mark.parametrize("driver", [None, "dummy"])
def test_renders_headless_on_a_machine_without_display(driver):
    env = {k: v for k, v in os.environ.items() if k not in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY")}
    if driver is not None:
        env["SDL_VIDEODRIVER"] = driver
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(
        [sys.executable, "-c", _HEADLESS_SCRIPT], env=env, capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr
    lines = dict(line.split(" ", 1) for line in out.stdout.strip().splitlines())
    assert float(lines["std"]) > 15.0  # our renderer draws under any driver
    if driver is None:
        assert lines["driver"] == "offscreen"  # set by the env, so highway-env's own viewer works too
        assert int(lines["highway_max"]) > 0
    else:
        assert lines["driver"] == "dummy"  # a user's choice is kept


# ---------------------------------------------------------------------------------------------------------------
# Reward, impulse, distance
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("action_repeat", [1, 2])
def test_reward_components_add_up_to_the_reward_every_step(action_repeat):
    env = make("train", action_repeat=action_repeat, max_episode_steps=150)
    rng = np.random.default_rng(1)
    crashes = 0
    env.reset(seed=2)
    for _ in range(300):
        action = rng.uniform(-1.3, 1.3, size=2).astype(np.float32)  # also out of range: clipped
        _, reward, terminated, truncated, info = env.step(action)
        terms = info["reward_terms"]
        assert reward == pytest.approx(terms["progress"] + terms["collision"] + terms["steer"], abs=1e-12)
        clipped = np.clip(action.astype(np.float64), -1, 1)
        periods = action_repeat if not terminated else None
        if periods is not None:
            assert terms["steer"] == pytest.approx(-STEER_COEF * abs(clipped[1]) * periods)
        assert terms["collision"] == pytest.approx(-COLLISION_COEF * info["impulse"])
        assert terms["progress"] == pytest.approx(info["distance"])
        assert info["steer"] == pytest.approx(abs(clipped[1]))
        assert info["brake"] == pytest.approx(max(0.0, -clipped[0]))
        assert info["throttle"] == pytest.approx(max(0.0, clipped[0]))
        if terminated:
            crashes += 1
            assert info["crashed"] and info["impulse"] > 0.0
        if terminated or truncated:
            env.reset()
    assert crashes >= 1  # the rollout covered crash steps too


@pytest.mark.parametrize(("sim_substeps", "action_repeat"), [(1, 1), (4, 2)])
def test_straight_drive_at_constant_speed_covers_speed_times_time(sim_substeps, action_repeat):
    env = empty_road(sim_substeps=sim_substeps, action_repeat=action_repeat, max_episode_steps=500)
    env.reset(seed=0)
    steps = 120
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
        assert not (terminated or truncated)
        assert info["forward_speed"] == pytest.approx(20.0)
    expected = 20.0 * steps * action_repeat * env.dt
    assert info["total_distance"] == pytest.approx(expected, rel=0.01)
    assert info["speed"] == pytest.approx(20.0)


def test_brake_never_reverses_and_throttle_stops_at_top_speed():
    env = empty_road(max_speed=24.0)
    env.reset(seed=0)
    for _ in range(80):
        _, _, _, _, info = env.step(np.array([-1.0, 0.0], dtype=np.float32))
        assert info["speed"] >= 0.0 and info["distance"] >= 0.0
    assert info["speed"] == 0.0 and info["distance"] == 0.0 and info["brake"] == 1.0
    for _ in range(200):
        _, _, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        assert info["speed"] <= 24.0
    assert info["speed"] == pytest.approx(24.0)


def _drive_until_crash(env: DrivingDistractedEnv, action, limit: int = 200) -> tuple[dict, float]:
    last_speed = env.vehicle.speed
    for _ in range(limit):
        _, reward, terminated, _, info = env.step(np.asarray(action, dtype=np.float32))
        if terminated:
            return info, reward
        last_speed = info["speed"]
    raise AssertionError(f"no crash within {limit} steps (last speed {last_speed})")


def test_hitting_an_obstacle_gives_mass_times_speed_impulse():
    env = empty_road()
    env.reset(seed=0)
    ego = env.vehicle
    env.road.objects.append(Obstacle(env.road, ego.position + np.array([30.0, 0.0]), 0.0))
    info, reward = _drive_until_crash(env, [1.0, 0.0])
    assert info["crash_with"] == "obstacle"
    assert info["impulse"] > 0.0
    # Perfectly inelastic contact with a static object: J = m |v|.
    assert info["impulse"] == pytest.approx(env.vehicle_mass * info["speed"], rel=1e-9)
    assert info["reward_terms"]["collision"] == pytest.approx(-COLLISION_COEF * info["impulse"])
    assert reward < info["distance"]
    _, _, _, _, after = env.step(np.array([1.0, 0.0], dtype=np.float32))  # stepping on: no second impulse
    assert after["impulse"] == 0.0 and after["crashed"]


def test_rear_ending_a_slower_car_gives_reduced_mass_times_closing_speed():
    env = empty_road()
    env.reset(seed=0)
    ego = env.vehicle
    slow = Vehicle(env.road, ego.position + np.array([25.0, 0.0]), 0.0, 8.0)  # no controller: constant speed
    env.road.vehicles.append(slow)
    info, _ = _drive_until_crash(env, [1.0, 0.0])
    assert info["crash_with"] == "vehicle"
    # Two equal masses m: reduced mass m/2, relative speed v_ego - 8 m/s (same heading).
    assert info["impulse"] == pytest.approx(env.vehicle_mass / 2 * (info["speed"] - 8.0), rel=1e-9)
    assert info["impulse"] > 0.0


def test_touching_the_guard_rail_is_a_crash_with_normal_impulse():
    env = empty_road()
    env.reset(seed=0)
    info, _ = _drive_until_crash(env, [0.0, 1.0])
    assert info["crash_with"] == "rail"
    v_normal = abs(float(env.vehicle.velocity[1]))
    assert v_normal > 0.5
    assert info["impulse"] == pytest.approx(env.vehicle_mass * v_normal, rel=1e-9)


def test_off_road_is_allowed_without_rails():
    env = empty_road(offroad_terminal=False, max_episode_steps=60)
    env.reset(seed=0)
    for _ in range(60):
        _, _, terminated, truncated, _ = env.step(np.array([0.0, 0.3], dtype=np.float32))
        assert not terminated
    assert not env.vehicle.on_road and truncated


def test_episode_metrics_are_the_table2_columns_of_an_episode():
    env = make("train", max_episode_steps=80)
    env.reset(seed=7)
    rng = np.random.default_rng(3)
    infos, rewards, actions = [], [], []
    while True:
        action = rng.uniform(-1, 1, size=2).astype(np.float32) * np.array([1.0, 0.3], dtype=np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        infos.append(info)
        rewards.append(reward)
        actions.append(action.astype(np.float64))
        if terminated or truncated:
            break
    m = episode_metrics(infos)
    acts = np.array(actions)
    assert m["steps"] == len(infos)
    assert m["reward"] == pytest.approx(sum(rewards))
    assert m["distance"] == pytest.approx(infos[-1]["total_distance"])
    assert m["mean_steer_pct"] == pytest.approx(100 * np.abs(acts[:, 1]).mean())
    assert m["mean_brake_pct"] == pytest.approx(100 * np.clip(-acts[:, 0], 0, None).mean())
    assert m["mean_crash"] == pytest.approx(sum(i["impulse"] for i in infos) / len(infos))
    assert m["crashed"] == float(terminated)
    assert set(TABLE2_COLUMNS.values()) <= set(m)
    with pytest.raises(ValueError, match="info dicts"):
        episode_metrics([])


# ---------------------------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"distractions": "val"}, ValueError, "distractions='val'"),
        ({"render_mode": "human"}, ValueError, "render_mode"),
        ({"frame_stack": 0}, ValueError, "frame_stack"),
        ({"vehicles_count": (5, 2)}, ValueError, "low must not exceed high"),
        ({"vehicles_count": 2.5}, TypeError, "vehicles_count"),
        ({"start_speed": 35.0}, ValueError, "max_speed"),
        ({"view_centering": (1.5, 0.5)}, ValueError, "view_centering"),
        ({"max_steering": 2.0}, ValueError, "pi/2"),
    ],
)
def test_bad_configuration_is_named(kwargs, error, match):
    with pytest.raises(error, match=match):
        DrivingDistractedEnv(**{"distractions": None, **kwargs})


def test_bad_actions_and_calls_are_named():
    env = make(None)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="distraction_seed"):
        env.reset(options={"weather": "rain"})


# ---------------------------------------------------------------------------------------------------------------
# Distraction building blocks
# ---------------------------------------------------------------------------------------------------------------


def test_train_and_test_ranges_are_disjoint_and_episodes_draw_from_their_own():
    check_disjoint(TRAIN_SPEC, TEST_SPEC)
    with pytest.raises(ValueError, match="parallax"):
        check_disjoint(TRAIN_SPEC, TRAIN_SPEC)
    for split, spec in (("train", TRAIN_SPEC), ("test", TEST_SPEC)):
        env = make(split)
        env.reset(seed=0)
        for k in range(15):
            _, info = env.reset(options={"distraction_seed": k})
            p = info["distraction_params"]
            assert p["lighting"] in spec.lighting
            lo, hi = spec.gain[p["lighting"]]
            assert lo <= p["gain"] <= hi
            assert spec.parallax[0] <= p["parallax"] <= spec.parallax[1]
            assert spec.noise_sigma[0] <= p["noise_sigma"] <= spec.noise_sigma[1]
            assert spec.shape_count[0] <= p["shapes"] <= spec.shape_count[1]


@pytest.mark.parametrize("mirror", [True, False])
def test_blit_tiled_matches_index_arithmetic(mirror):
    rng = np.random.default_rng(0)
    tex = rng.integers(0, 255, size=(5, 7, 3), dtype=np.uint8)
    dst = np.zeros((13, 17, 3), dtype=np.uint8)

    def index(i: np.ndarray, n: int) -> np.ndarray:
        if not mirror:
            return i % n
        m = i % (2 * n)
        return np.where(m < n, m, 2 * n - 1 - m)

    for oy, ox in [(0, 0), (3, 9), (-4, -11), (1001, -333)]:
        blit_tiled(dst, tex, oy, ox, mirror=mirror)
        rows = index(oy + np.arange(13), 5)
        cols = index(ox + np.arange(17), 7)
        np.testing.assert_array_equal(dst, tex[rows][:, cols])


def test_periodic_lines_wrap_like_a_torus():
    direction = np.array([0.3, 0.954])
    direction /= np.linalg.norm(direction)
    inside = periodic_lines((40, 60), np.array([[20.0, 10.0]]), direction, 12.0, np.array([200]))
    assert inside.max() == 200
    # The same streak moved across the bottom-right corner equals the inside one rolled (torus translation).
    shift = (35, 50)  # rows, columns
    start = np.array([[20.0 + shift[1], 10.0 + shift[0]]]) % np.array([60.0, 40.0])
    wrapped = periodic_lines((40, 60), start, direction, 12.0, np.array([200]))
    np.testing.assert_array_equal(wrapped, np.roll(inside, shift, axis=(0, 1)))


def test_periodic_noise_is_smooth_across_its_wrap():
    field = periodic_noise(np.random.default_rng(0), (64, 128), cutoff=4.0)
    assert field.min() == 0.0 and field.max() == pytest.approx(1.0)
    interior = np.abs(np.diff(field, axis=1)).mean()
    seam = np.abs(field[:, 0] - field[:, -1]).mean()
    assert seam < 3 * interior
