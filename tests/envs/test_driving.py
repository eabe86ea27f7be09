"""DrivingDistracted-v0 (envs/driving.py) and its distractions (envs/driving_distractions.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import cv2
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
    MAX_COLLISION_STEPS,
    STEER_COEF,
    TABLE2_COLUMNS,
    DrivingDistractedEnv,
    episode_metrics,
)
from envs.driving_camera import LABELS, Box, RoadLayout, RoofCameras
from envs.driving_distractions import (
    TEST_SPEC,
    TRAIN_SPEC,
    blit_tiled,
    check_disjoint,
    periodic_lines,
    periodic_noise,
)
from envs.driving_reference import IDMMobilDriver, constant_throttle, idle
from tests.footage import clips
from tests.subprocesses import finish, start, zoo_train_here

ROOT = Path(__file__).resolve().parents[2]
SETTINGS = [None, "train", "test"]


def num_videos(distractions: str | None) -> int:
    """Two videos keep the first decode short on a fresh machine; its test split may have one (tests/footage.py)."""
    return clips(distractions or "train", 2)


def make(distractions: str | None = "train", **kwargs) -> DrivingDistractedEnv:
    return DrivingDistractedEnv(distractions=distractions, num_videos=num_videos(distractions), **kwargs)


def empty_road(**kwargs) -> DrivingDistractedEnv:
    """No traffic, no obstacles, a fixed start speed, no resistance: the dynamics are known in closed form."""
    kw = {"vehicles_count": 0, "obstacles_count": 0, "start_speed": 20.0, "rolling_resistance": 0.0, "drag": 0.0}
    return make(None, **{**kw, **kwargs})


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
        kwargs={"distractions": distractions, "num_videos": num_videos(distractions)},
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
    env = gym.make("envs:DrivingDistracted-v0", distractions=distractions, num_videos=num_videos(distractions))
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
    env = make("train", frame_height=64, frame_width=192, frame_stack=4)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (12, 64, 192)


# ---------------------------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("distractions", SETTINGS)
def test_observation_is_not_blank_and_shows_sky_over_the_road(distractions):
    env = make(distractions)
    obs, _ = env.reset(seed=3)
    frame = newest(obs)
    assert frame.reshape(-1, 3).std(axis=0).min() > 10.0
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) >= 6
    labels = env.labels
    # Level cameras: above the horizon only sky and what stands taller than the camera (trucks); below, no sky.
    assert np.all(np.isin(labels[:42], [LABELS["sky"], LABELS["vehicle"]])) and np.mean(labels[:42] == 0) > 0.9
    assert not np.any(labels[42:] == LABELS["sky"])
    assert labels[83, 84 + 42] == LABELS["road"]  # straight ahead, just in front of the car: road


def test_cameras_are_pinholes_at_the_papers_angles():
    """Independent pinhole projection: a box 30 m ahead and one 60 degrees to the left land where
    u = c + f * right / forward, f = (84 / 2) / tan(30 deg), puts them, in the centre and left cameras."""
    cams = RoofCameras(84, 252, count=3, fov=60.0, mount_height=1.7, mount_forward=1.6)
    assert cams.yaws == pytest.approx((-np.pi / 3, 0.0, np.pi / 3))
    f = 42.0 / np.tan(np.deg2rad(30.0))
    layout = RoadLayout(edges=(-2.0, 10.0), separators=(2.0, 6.0), rails=(-3.0, 11.0))
    pose = (100.0, 0.0, 0.0)
    ahead = Box(100.0 + 1.6 + 30.0, 1.0, 0.0, 4.0, 2.0, 1.5, (255, 0, 0), LABELS["vehicle"])
    # 60 degrees to the left of the heading: world y = -d sin(60), x = d cos(60) from the camera.
    d = 20.0
    left = Box(100.0 + 1.6 + d * 0.5, -d * np.sin(np.pi / 3), 0.0, 2.0, 2.0, 3.0, (0, 0, 255), LABELS["obstacle"])
    frame = cams.render(pose, layout, [ahead, left])
    u_ahead = 84 + 42 + f * 1.0 / 30.0  # centre camera, 1 m to the right
    v_box = 42 + f * (1.7 - 0.75) / 30.0  # mid-height of the box
    assert cams.labels[int(v_box), int(u_ahead)] == LABELS["vehicle"]
    assert tuple(frame[int(v_box), int(u_ahead)]) != (0, 0, 0)
    v_left = 42 + f * (1.7 - 1.5) / d
    assert cams.labels[int(v_left), 42] == LABELS["obstacle"]  # the centre column of the left camera
    # Ground: a pixel's ray meets the road plane at distance h * f / (v - c) straight ahead.
    points = cams.pixel_ground_points(pose)
    row = 70
    index = np.flatnonzero(cams.ground_pixels == row * 252 + 126)[0]  # centre column
    assert points[index, 0] - (100.0 + 1.6) == pytest.approx(1.7 * f / (row + 0.5 - 42), rel=1e-6)
    # ... and half a pixel right of the optical axis: lateral = depth * 0.5 / f = 1.7 * 0.5 / (v - c).
    assert points[index, 1] == pytest.approx(1.7 * 0.5 / (row + 0.5 - 42), abs=1e-9)
    with pytest.raises(ValueError, match="multiple of the 3 cameras"):
        RoofCameras(84, 250)


def test_view_is_heading_up():
    """The cameras turn with the car: the same scene seen from a rotated car is the rotated scene."""
    cams = RoofCameras(84, 252)
    layout = RoadLayout(edges=(-2.0, 10.0), separators=(2.0, 6.0), rails=(-3.0, 11.0))
    box_ahead = Box(130.0, 0.0, 0.0, 4.5, 2.0, 1.5, (200, 40, 40), LABELS["vehicle"])
    cams.render((100.0, 0.0, 0.0), layout, [box_ahead])
    straight = cams.labels.copy()
    heading = 0.2
    turned = Box(100.0 + 30.0 * np.cos(heading), 30.0 * np.sin(heading), heading, 4.5, 2.0, 1.5, (200, 40, 40), 6)
    cams.render((100.0, 0.0, heading), layout, [turned])
    # The box keeps its pixels in the car's view; the road (fixed in the world) moves.
    np.testing.assert_array_equal(cams.labels == LABELS["vehicle"], straight == LABELS["vehicle"])
    assert np.mean(cams.labels != straight) > 0.05


def test_size_sets_square_cameras_as_dmc_size_does():
    env = gym.make("DrivingDistracted-v0", size=48, distractions=None)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9, 48, 144) and env.unwrapped.camera.panel == 48  # 3 square 48x48 cameras
    assert DrivingDistractedEnv(distractions=None, size=40, cameras=2).observation_space.shape == (9, 40, 80)


@pytest.mark.parametrize("distractions", [None, "train"])
def test_render_draws_the_same_scene_at_a_watchable_size_and_leaves_observations_alone(distractions):
    """render() draws the pose, traffic and distractions of the newest frame again, 256 pixels high by default
    (the frame's aspect); the observations are those of an env that never renders."""
    env = make(distractions, size=48, render_mode="rgb_array")
    plain = make(distractions, size=48)
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, plain.reset(seed=3)[0])
    frames = [env.render()]
    for t in range(6):
        action = np.array([0.6, 0.02 * (-1) ** t], dtype=np.float32)
        obs, *_ = env.step(action)
        np.testing.assert_array_equal(obs, plain.step(action)[0])  # the render view draws nothing the agent sees
        frames.append(env.render())
    assert all(frame.shape == (256, 768, 3) and frame.dtype == np.uint8 for frame in frames)
    # Shrunk to the observation's size, it is the observation's newest frame up to resampling (the weather's
    # noise and rain are resized patterns, so a distracted frame differs a little more).
    small = cv2.resize(frames[-1], (144, 48), interpolation=cv2.INTER_AREA).astype(int)
    assert np.abs(small - newest(obs)).mean() < (3.0 if distractions is None else 12.0)
    env.reset(seed=4)
    plain.reset(seed=4)
    next_episode = env.render()  # the new episode's draws (weather, video) at the render size too
    small = cv2.resize(next_episode, (144, 48), interpolation=cv2.INTER_AREA).astype(int)
    assert np.abs(small - newest(plain._observation())).mean() < (3.0 if distractions is None else 12.0)


def test_frame_stack_holds_the_last_frames_oldest_first():
    env = make("train", render_mode="rgb_array", render_size=84)  # render() at the observation's size
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(obs[0:3], obs[3:6])
    np.testing.assert_array_equal(obs[3:6], obs[6:9])
    previous = env.render()
    obs, *_ = env.step(np.array([0.5, 0.0], dtype=np.float32))
    np.testing.assert_array_equal(newest(obs), env.render())
    np.testing.assert_array_equal(obs[3:6].transpose(1, 2, 0), previous)
    assert not np.array_equal(obs[3:6], obs[6:9])  # the scenery video moved


def test_distractions_never_change_geometry_or_dynamics_but_recolour_road_and_vehicles():
    envs = {d: make(d, render_mode="rgb_array", render_size=84) for d in SETTINGS}  # render(): the observation
    for e in envs.values():
        e.reset(seed=11)
    rng = np.random.default_rng(0)
    first_train = None
    for t in range(12):
        action = np.array([rng.uniform(0.2, 1.0), rng.uniform(-0.05, 0.05)], dtype=np.float32)
        out = {d: e.step(action) for d, e in envs.items()}
        for d in ("train", "test"):
            np.testing.assert_array_equal(envs[d].vehicle.position, envs[None].vehicle.position)
            np.testing.assert_array_equal(envs[d].labels, envs[None].labels)  # the same geometry, pixel for pixel
            np.testing.assert_array_equal(envs[d].camera.depth, envs[None].camera.depth)
        assert out["train"][1] == out["test"][1] == out[None][1]

        clean, train, test = (envs[d].render() for d in SETTINGS)
        labels = envs[None].labels
        scenery = envs[None].scenery_mask
        assert 0.3 < scenery.mean() < 0.8
        task = np.isin(labels, [LABELS["road"], LABELS["marking"], LABELS["vehicle"], LABELS["rail"]])
        assert task.mean() > 0.1
        # Weather and lighting recolour the road and the vehicles too ...
        for frame in (train, test):
            assert np.abs(frame[task].astype(int) - clean[task]).mean() > 4.0
        # ... and the scenery differs between the disjoint splits.
        assert np.abs(train[scenery].astype(int) - test[scenery].astype(int)).mean() > 20.0
        if t == 0:
            first_train = train.copy()
    assert np.abs(first_train[scenery].astype(int) - train[scenery].astype(int)).mean() > 5.0  # animated
    vehicles = envs[None].labels == LABELS["vehicle"]
    assert vehicles.sum() > 0 and np.abs(test[vehicles].astype(int) - clean[vehicles]).mean() > 4.0
    # The next (unseeded) episode has the same traffic too: distractions never consume the simulation's RNG.
    for e in envs.values():
        e.reset()
    layouts = {d: np.array([v.position for v in e.road.vehicles]) for d, e in envs.items()}
    np.testing.assert_array_equal(layouts["train"], layouts[None])
    np.testing.assert_array_equal(layouts["test"], layouts[None])


def test_without_road_overlays_the_task_pixels_are_the_clean_ones():
    clean, scenery_only = (
        make(None, render_mode="rgb_array", render_size=84),
        make("test", render_mode="rgb_array", road_overlays=False, render_size=84),
    )
    clean.reset(seed=4)
    scenery_only.reset(seed=4)
    for _ in range(3):
        clean.step(np.array([0.3, 0.0], dtype=np.float32))
        scenery_only.step(np.array([0.3, 0.0], dtype=np.float32))
    a, b = clean.render(), scenery_only.render()
    task = ~clean.scenery_mask
    np.testing.assert_array_equal(a[task], b[task])
    assert np.abs(a[~task].astype(int) - b[~task]).mean() > 20.0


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


@pytest.mark.slow  # two fresh interpreters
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
    assert float(lines["std"]) > 10.0  # our renderer draws under any driver (it needs no display)
    if driver is None:
        assert lines["driver"] == "offscreen"  # set by the env, so highway-env's own viewer works too
        assert int(lines["highway_max"]) > 0
    else:
        assert lines["driver"] == "dummy"  # a user's choice is kept


# ---------------------------------------------------------------------------------------------------------------
# Reward, impulse, distance
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("action_repeat", [1, 2])
def test_reward_components_add_up_to_the_reward_every_step(action_repeat):
    env = make("train", action_repeat=action_repeat, max_episode_steps=150, start_speed=20.0)
    rng = np.random.default_rng(1)
    crashes = 0
    env.reset(seed=2)
    for _ in range(160):
        action = rng.uniform(-1.3, 1.3, size=2).astype(np.float32) + np.array([0.6, 0.0], dtype=np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        terms = info["reward_terms"]
        assert reward == pytest.approx(terms["progress"] + terms["collision"] + terms["steer"], abs=1e-12)
        clipped = np.clip(action.astype(np.float64), -1, 1)
        assert terms["steer"] == pytest.approx(-STEER_COEF * abs(clipped[1]) * action_repeat)
        assert terms["collision"] == pytest.approx(-COLLISION_COEF * info["impulse"])
        assert terms["progress"] == pytest.approx(info["distance"])
        assert info["steer"] == pytest.approx(abs(clipped[1]))
        assert info["brake"] == pytest.approx(max(0.0, -clipped[0]))
        assert info["throttle"] == pytest.approx(max(0.0, clipped[0]))
        assert info["colliding"] == (info["impulse"] > 0.0)
        crashes += info["colliding"]
        if terminated or truncated:
            env.reset()
    assert crashes >= 1  # the rollout covered collision steps too


@pytest.mark.parametrize(("sim_substeps", "action_repeat"), [(1, 1), (4, 2)])
def test_straight_drive_at_constant_speed_covers_speed_times_time(sim_substeps, action_repeat):
    """Without resistance and without input the speed holds: distance = v t."""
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


def test_speed_decays_without_throttle_as_the_resistance_model_says():
    """Coasting: v' = -(c_r + k v^2), integrated independently (explicit Euler at the same step)."""
    env = empty_road(rolling_resistance=0.3, drag=4e-4)
    env.reset(seed=0)
    v, distance = 20.0, 0.0
    for _ in range(200):
        _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        a = -(0.3 + 4e-4 * v * v)
        a = max(a, -v / env.dt)
        distance += v * env.dt + 0.0  # highway-env moves with the speed before the update
        v += a * env.dt
        assert info["speed"] == pytest.approx(v, rel=1e-9, abs=1e-9)
    assert info["total_distance"] == pytest.approx(distance, rel=1e-6)
    assert v < 20.0 - 200 * env.dt * 0.3  # it slowed down by more than the rolling resistance alone


@pytest.mark.slow
def test_idle_barely_moves():
    env = make(None, max_episode_steps=150)
    distances = []
    for seed in range(2):
        _, info = env.reset(seed=seed)
        assert info["speed"] <= 2.0  # at or near standstill
        while True:
            _, _, terminated, truncated, info = env.step(idle(env, np.random.default_rng(0)))
            if terminated or truncated:
                break
        distances.append(info["total_distance"])
        assert info["speed"] == 0.0  # rolled to a stop
    assert max(distances) < 2.0 * 2.0 / (2 * 0.3) + 1e-6  # at most v0^2 / (2 c_r) with v0 <= 2 m/s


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


def _drive_until_contact(env: DrivingDistractedEnv, action, limit: int = 200) -> tuple[dict, float]:
    for _ in range(limit):
        _, reward, terminated, _, info = env.step(np.asarray(action, dtype=np.float32))
        assert not terminated
        if info["colliding"]:
            return info, reward
    raise AssertionError(f"no contact within {limit} steps")


def test_hitting_an_obstacle_is_penalised_through_the_impulse_every_step_of_contact():
    env = empty_road()
    env.reset(seed=0)
    ego = env.vehicle
    obstacle = Obstacle(env.road, ego.position + np.array([30.0, 0.0]), 0.0)
    obstacle.check_collisions = False
    env.road.objects.append(obstacle)
    for _ in range(200):
        speed_before = ego.speed
        _, reward, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        if info["colliding"]:
            break
    assert info["crash_with"] == "obstacle" and info["collision_steps"] == 1
    # Perfectly inelastic contact with a static object: J = m |v| at the moment of contact; the car stops.
    speed_at_contact = min(speed_before + env.max_acceleration * env.dt, env.max_speed)
    assert info["impulse"] == pytest.approx(env.vehicle_mass * speed_at_contact, rel=1e-9)
    assert info["speed"] == pytest.approx(0.0, abs=1e-9)
    assert info["reward_terms"]["collision"] == pytest.approx(-COLLISION_COEF * info["impulse"])
    assert reward == pytest.approx(info["distance"] - COLLISION_COEF * info["impulse"])
    # Pressing on: every step the throttle's speed gain is taken away again (J = m a dt), and after
    # MAX_COLLISION_STEPS colliding steps in a row the episode ends.
    for k in range(2, MAX_COLLISION_STEPS + 1):
        _, reward, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        assert info["colliding"] and info["collision_steps"] == k
        assert info["impulse"] == pytest.approx(env.vehicle_mass * env.max_acceleration * env.dt, rel=1e-6)
        assert reward == pytest.approx(info["distance"] - COLLISION_COEF * info["impulse"])
        assert terminated == (k == MAX_COLLISION_STEPS)
    # Releasing the throttle ends the contact: no impulse.
    env.reset(seed=0)
    env.road.objects.append(Obstacle(env.road, env.vehicle.position + np.array([30.0, 0.0]), 0.0))
    _drive_until_contact(env, [1.0, 0.0])
    _, _, terminated, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["impulse"] == 0.0 and not info["colliding"] and info["collision_steps"] == 0 and not terminated


def test_rear_ending_a_slower_car_gives_reduced_mass_times_closing_speed():
    env = empty_road()
    env.reset(seed=0)
    ego = env.vehicle
    slow = Vehicle(env.road, ego.position + np.array([25.0, 0.0]), 0.0, 8.0)  # no controller: constant speed
    slow.check_collisions = False
    env.road.vehicles.append(slow)
    before = None
    for _ in range(200):
        before = (ego.speed, slow.speed)
        _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        if info["colliding"]:
            break
    assert info["crash_with"] == "vehicle"
    # Two equal masses m: reduced mass m/2, relative speed v_ego - 8 m/s (same heading); both end at the mean.
    closing = before[0] - before[1]
    assert info["impulse"] == pytest.approx(env.vehicle_mass / 2 * closing, rel=1e-9)
    assert ego.speed == pytest.approx(slow.speed) and ego.speed == pytest.approx(sum(before) / 2)


def test_touching_the_guard_rail_is_a_contact_with_normal_impulse():
    env = empty_road()
    env.reset(seed=0)
    for _ in range(200):
        _, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
        if info["colliding"]:
            break
    assert info["crash_with"] == "rail" and info["impulse"] > 0.0
    assert env.vehicle.polygon()[:, 1].max() <= env.rails[1] + env.CONTACT_SKIN + 1e-9
    # One contact, by hand: a car at angle theta into the rail loses its normal velocity v sin(theta):
    # J = m v sin(theta), and (keeping its heading) its speed becomes v cos^2(theta).
    ego = env.vehicle
    theta, v = 0.2, 15.0
    ego.heading, ego.speed = theta, v
    half = 0.5 * (ego.LENGTH * np.sin(theta) + ego.WIDTH * np.cos(theta))
    ego.position = np.array([ego.position[0], env.rails[1] - half + 0.05])
    impulse, what = env._resolve_contacts()
    assert what == "rail"
    assert impulse == pytest.approx(env.vehicle_mass * v * np.sin(theta), rel=1e-9)
    assert ego.speed == pytest.approx(v * np.cos(theta) ** 2, rel=1e-9)


@pytest.mark.slow
def test_holding_one_lane_at_full_throttle_ends_in_collisions():
    for seed in (0, 1):
        env = make(None)
        env.reset(seed=seed)
        while True:
            _, _, terminated, truncated, info = env.step(constant_throttle(env, np.random.default_rng(0)))
            if terminated or truncated:
                break
        assert terminated and info["collision_steps"] == MAX_COLLISION_STEPS, f"seed {seed}"


def test_idm_mobil_driver_uses_highway_envs_model_and_keeps_the_env_intact():
    env = make(None, max_episode_steps=120)
    env.reset(seed=2)
    driver = IDMMobilDriver()
    vehicles = list(env.road.vehicles)
    for _ in range(120):
        action = driver(env, np.random.default_rng(0))
        assert env.action_space.contains(action)
        assert env.road.vehicles == vehicles  # the shadow only borrows the ego's slot
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert info["total_distance"] > 40.0 and info["speed"] > 15.0 and info["collision_steps"] == 0
    # Its acceleration is reproduced: the inverse of our longitudinal model is exact.
    speed = 12.0
    for want in (-3.0, 0.0, 2.5):
        need = want + env.rolling_resistance + env.drag * speed**2
        longitudinal = need / env.max_acceleration if need >= 0 else need / env.max_deceleration
        got = env.longitudinal_acceleration(max(longitudinal, 0.0), max(-longitudinal, 0.0), speed)
        assert got == pytest.approx(want)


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
    assert m["crashed"] == float(any(i["colliding"] for i in infos))
    assert m["collision_steps"] == sum(i["colliding"] for i in infos)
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
        ({"frame_width": 250}, ValueError, "multiple of the 3 cameras"),
        ({"camera_fov": 175.0}, ValueError, "camera_fov"),
        ({"max_collision_steps": 0}, ValueError, "max_collision_steps"),
        ({"truck_fraction": 1.5}, ValueError, "truck_fraction"),
        ({"max_steering": 2.0}, ValueError, "pi/2"),
        ({"size": 48, "frame_height": 48}, ValueError, "either size or frame_height / frame_width"),
        ({"size": 0}, ValueError, "size"),
        ({"render_size": 0}, ValueError, "render_size"),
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
            assert spec.fog_visibility[0] <= p["fog_visibility"] <= spec.fog_visibility[1]
            assert spec.glare[0] <= p["glare"] <= spec.glare[1]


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


# ---------------------------------------------------------------------------------------------------------------
# rl-zoo3: DrQ and DrQDSR train on it through the command a user types
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_every_algorithm_trains_through_rl_zoo3(tmp_path, monkeypatch):
    """``python -m rl_zoo3.train`` for DrQ, DrQDSR, CURL and PAD at a tiny budget (small frames and nets): DrQDSR's
    as typed, in a child process, and meanwhile the other three through rl-zoo3's ``train()`` in this one."""
    tiny = [
        "--env", "DrivingDistracted-v0", "-n", "48", "--seed", "0", "-f", "logs",
        "--env-kwargs", "frame_height:24", "frame_width:72", "max_episode_steps:24", f"num_videos:{num_videos('test')}",
        "-params", "batch_size:8", "buffer_size:200", "learning_starts:24",
        "policy_kwargs:dict(net_arch=[16], features_dim=8)",
        "--eval-freq", "48", "--eval-episodes", "1", "--num-threads", "1",
    ]  # fmt: skip
    pythonpath = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
    process = start("rl_zoo3.train", "--algo", "drq_dsr", *tiny, cwd=tmp_path, PYTHONPATH=pythonpath)
    for algo in ("drq", "curl", "pad"):
        zoo_train_here("--algo", algo, *tiny, cwd=tmp_path, monkeypatch=monkeypatch)
    finish(process, timeout=600)
    for algo in ("drq", "drq_dsr", "curl", "pad"):
        run = tmp_path / "logs" / algo / "DrivingDistracted-v0_1"
        with np.load(run / "evaluations.npz") as logged:
            assert list(logged["timesteps"]) == [48]
            assert logged["metric_distance"].shape == (1, 1)  # Table 2's columns, from episode_metrics
            assert np.isfinite(logged["metric_reward"]).all()
        assert (run / "DrivingDistracted-v0.zip").is_file()
