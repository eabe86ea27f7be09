"""DrivingDistracted-v0: the paper's CARLA driving task (section IV.B) rebuilt on highway-env.

The ego car drives on a straight multi-lane highway in highway-env's traffic (IDM/MOBIL vehicles and
optional static obstacles), with continuous throttle/brake and steering, and sees a wide top-down RGB view
ahead of itself (``frame_height`` x ``frame_width``, 84x252 by default, 3 stacked frames, channel-first
uint8: 9x84x252). Task-irrelevant visual distractions (:mod:`envs.driving_distractions`) are composited
into the off-road scenery pixels only, never into the simulation.

Reward (the paper's, from the CARLA setup of Zhang et al. 2021):

    r = (v . u_hat) * dt - C_i * impulse - C_s * |steer|

* ``v . u_hat`` is the ego velocity projected on the lane direction, and ``(v . u_hat) * dt`` is
  integrated exactly as the distance the car advanced along the road in the control period ``dt``
  (0.05 s); this is also ``info["distance"]``.
* ``impulse`` [N s] is the magnitude of the ego's change of momentum at a contact, for a perfectly inelastic
  collision: ``mu * |v_ego - v_other|`` with the reduced mass ``mu = m1 m2 / (m1 + m2)`` (``m/2`` between two
  cars of mass ``m``; ``m`` against a static obstacle, or against a guard rail for the velocity component
  normal to it). highway-env itself only moves crashed cars apart and stops them, so the impulse is computed
  from the velocities at the step of first contact. A crash ends the episode (a crashed highway-env car
  cannot move again).
* ``steer`` is the normalised steering command in [-1, 1]; C_i = 1e-4, C_s = 1.0.

Use :func:`episode_metrics` to turn one episode's infos into the paper's Table 2 columns.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "COLLISION_COEF",
    "DT",
    "SCENERY_COLOUR",
    "STEER_COEF",
    "TABLE2_COLUMNS",
    "DrivingDistractedEnv",
    "ensure_headless_sdl",
    "episode_metrics",
]

#: Control period of the paper's driving task [s].
DT = 0.05
#: C_i of the paper's reward (per N s of collision impulse).
COLLISION_COEF = 1e-4
#: C_s of the paper's reward (per unit of |steer|).
STEER_COEF = 1.0

#: Colour of the scenery in the clean render; distractions replace exactly the pixels of this colour.
SCENERY_COLOUR = (48, 96, 40)
ROAD_COLOUR = (100, 100, 100)  # highway-env's road grey
SHOULDER_COLOUR = (78, 78, 82)
RAIL_COLOUR = (205, 205, 215)
MARKING_COLOUR = (255, 255, 255)
EGO_COLOUR = (50, 200, 0)  # highway-env's ego green

#: The paper's Table 2 columns and the :func:`episode_metrics` keys that fill them.
TABLE2_COLUMNS: dict[str, str] = {
    "Distance": "distance",
    "Eval-Reward": "reward",  # episode_metrics of evaluation episodes (distractions="test")
    "Train-Reward": "reward",  # episode_metrics of training episodes
    "Mean Crash": "mean_crash",
    "Mean Steer (%)": "mean_steer_pct",
    "Mean Brake (%)": "mean_brake_pct",
}

_DISTRACTIONS = (None, "train", "test")


def ensure_headless_sdl() -> str:
    """Make pygame render off screen on a machine without a display, before pygame's display starts.

    highway-env's own viewer draws nothing under ``SDL_VIDEODRIVER=dummy`` (black frames), while
    ``offscreen`` works. If the user set no driver and no display is available, set ``offscreen``. A driver
    the user chose is kept (this module's renderer draws on software surfaces and works with any driver).

    :return: the value of ``SDL_VIDEODRIVER`` now in effect (``""`` when unset, i.e. a display is used).
    """
    if not os.environ.get("SDL_VIDEODRIVER") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
    return os.environ.get("SDL_VIDEODRIVER", "")


ensure_headless_sdl()

import pygame  # noqa: E402  (after the SDL driver is chosen)
from highway_env.road.graphics import RoadObjectGraphics, WorldSurface  # noqa: E402
from highway_env.road.lane import StraightLane  # noqa: E402
from highway_env.road.road import Road, RoadNetwork  # noqa: E402
from highway_env.utils import are_polygons_intersecting  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.graphics import VehicleGraphics  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402
from highway_env.vehicle.objects import Obstacle, RoadObject  # noqa: E402

from envs.driving_distractions import SceneryDistractor  # noqa: E402

IntRange = int | tuple[int, int]
FloatRange = float | tuple[float, float]


def _as_range(value: Any, name: str, integer: bool, low: float, high: float = math.inf) -> tuple[Any, Any]:
    """Validate a number or a (low, high) pair and return it as a pair."""
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ValueError(f"{name} must be a number or a (low, high) pair, got {value!r}.")
        lo, hi = value
    else:
        lo = hi = value
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, kinds):
            what = "an integer" if integer else "a number"
            raise TypeError(f"{name} must be {what} or a pair of them, got {value!r}.")
        if not (low <= v <= high) or (not integer and not math.isfinite(float(v))):
            raise ValueError(f"{name}={value!r} is out of range: each value must lie in [{low}, {high}].")
    if lo > hi:
        raise ValueError(f"{name}={value!r}: low must not exceed high; pass (low, high) in increasing order.")
    return (int(lo), int(hi)) if integer else (float(lo), float(hi))


def _positive(value: Any, name: str, integer: bool = False, allow_zero: bool = False) -> Any:
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, kinds):
        raise TypeError(f"{name} must be {'an integer' if integer else 'a number'}, got {value!r}.")
    if not math.isfinite(float(value)) or value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}.")
    return int(value) if integer else float(value)


class DrivingDistractedEnv(gym.Env[np.ndarray, np.ndarray]):
    """Highway driving from wide RGB views with task-irrelevant visual distractions (``DrivingDistracted-v0``).

    Observation: ``Box(0, 255, (3 * frame_stack, frame_height, frame_width), uint8)``, the last
    ``frame_stack`` RGB frames, oldest first, channel-first. Action: ``Box(-1, 1, (2,), float32)``:
    ``action[0]`` > 0 is throttle (``max_acceleration`` at 1), < 0 is brake (``max_deceleration`` at -1);
    ``action[1]`` is steering (``max_steering`` rad at +-1). Each episode draws a start lane, position and
    speed, a traffic count and density, and obstacles; it ends on a crash (``terminated``) or after
    ``max_episode_steps`` agent steps (``truncated``).

    :param distractions: ``None`` (clean task), ``"train"`` or ``"test"`` (disjoint sources and ranges).
    :param render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the newest frame, H x W x 3).
    :param frame_height: frame height in pixels.
    :param frame_width: frame width in pixels.
    :param frame_stack: frames stacked in an observation.
    :param scaling: pixels per metre of the top-down view.
    :param view_centering: where the ego car sits in the frame, as fractions of (width, height); 0.25 puts
        it a quarter from the left, so three quarters of the view lie ahead.
    :param max_episode_steps: agent steps before truncation.
    :param dt: control period [s] (the paper's 0.05).
    :param sim_substeps: simulation steps per control period (the traffic model's time step is dt/sim_substeps).
    :param action_repeat: control periods per agent step with the same action; the reward and distance are
        summed over them, and one frame is rendered per agent step.
    :param lanes_count: number of lanes.
    :param vehicles_count: other vehicles per episode, or a (low, high) range drawn per episode.
    :param traffic_density: spacing factor of the traffic (higher: denser), or a (low, high) range.
    :param obstacles_count: static obstacles on the lanes ahead per episode, or a (low, high) range.
    :param start_speed: ego start speed [m/s], or a (low, high) range.
    :param start_position: ego start position along the road [m], or a (low, high) range.
    :param max_speed: ego top speed [m/s] (the ego never reverses).
    :param max_acceleration: acceleration at full throttle [m/s^2].
    :param max_deceleration: deceleration at full brake [m/s^2].
    :param max_steering: front-wheel angle at full steering [rad].
    :param vehicle_mass: mass of every car [kg], for the collision impulse.
    :param collision_coef: C_i of the reward.
    :param steer_coef: C_s of the reward.
    :param offroad_terminal: guard rails beside the shoulders: touching one is a crash (impulse from the
        velocity normal to the rail) and ends the episode; ``False`` lets the car leave the road.
    :param shoulder_width: width of the shoulder between the outer lane edge and the rail [m].
    :param davis_dir: DAVIS 2017 root for the video textures (``None``: ``$DAVIS_DIR`` or the offline set).
    :param num_videos: use only the first ``num_videos`` videos of the split (the paper trains on 2).
    :param road_overlays: let lighting, rain and noise cover the road too (harder; still dynamics-free).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / DT))}

    def __init__(
        self,
        distractions: str | None = "train",
        render_mode: str | None = None,
        frame_height: int = 84,
        frame_width: int = 252,
        frame_stack: int = 3,
        scaling: float = 3.0,
        view_centering: tuple[float, float] = (0.25, 0.5),
        max_episode_steps: int = 1000,
        dt: float = DT,
        sim_substeps: int = 1,
        action_repeat: int = 1,
        lanes_count: int = 3,
        vehicles_count: IntRange = (8, 20),
        traffic_density: FloatRange = (0.7, 1.5),
        obstacles_count: IntRange = (0, 2),
        start_speed: FloatRange = (15.0, 25.0),
        start_position: FloatRange = (0.0, 2000.0),
        max_speed: float = 30.0,
        max_acceleration: float = 4.0,
        max_deceleration: float = 8.0,
        max_steering: float = float(np.deg2rad(10.0)),
        vehicle_mass: float = 1500.0,
        collision_coef: float = COLLISION_COEF,
        steer_coef: float = STEER_COEF,
        offroad_terminal: bool = True,
        shoulder_width: float = 1.0,
        davis_dir: str | os.PathLike | None = None,
        num_videos: int | None = None,
        road_overlays: bool = False,
    ) -> None:
        super().__init__()
        if distractions not in _DISTRACTIONS:
            raise ValueError(f"distractions={distractions!r} is not supported: use None (clean), 'train' or 'test'.")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not supported: use None or 'rgb_array'.")
        self.distractions = distractions
        self.render_mode = render_mode
        self.frame_height = _positive(frame_height, "frame_height", integer=True)
        self.frame_width = _positive(frame_width, "frame_width", integer=True)
        self.frame_stack = _positive(frame_stack, "frame_stack", integer=True)
        self.scaling = _positive(scaling, "scaling")
        if not (isinstance(view_centering, (tuple, list)) and len(view_centering) == 2) or not all(
            0.0 <= float(c) <= 1.0 for c in view_centering
        ):
            raise ValueError(f"view_centering must be a pair of fractions in [0, 1], got {view_centering!r}.")
        self.view_centering = (float(view_centering[0]), float(view_centering[1]))
        self.max_episode_steps = _positive(max_episode_steps, "max_episode_steps", integer=True)
        self.dt = _positive(dt, "dt")
        self.sim_substeps = _positive(sim_substeps, "sim_substeps", integer=True)
        self.action_repeat = _positive(action_repeat, "action_repeat", integer=True)
        self.lanes_count = _positive(lanes_count, "lanes_count", integer=True)
        self.vehicles_count = _as_range(vehicles_count, "vehicles_count", True, 0, 200)
        self.traffic_density = _as_range(traffic_density, "traffic_density", False, 1e-3)
        self.obstacles_count = _as_range(obstacles_count, "obstacles_count", True, 0, 50)
        self.start_speed = _as_range(start_speed, "start_speed", False, 0.0)
        self.start_position = _as_range(start_position, "start_position", False, 0.0)
        self.max_speed = _positive(max_speed, "max_speed")
        if self.start_speed[1] > self.max_speed:
            raise ValueError(f"start_speed={start_speed!r} exceeds max_speed={max_speed}: lower it or raise max_speed.")
        self.max_acceleration = _positive(max_acceleration, "max_acceleration", allow_zero=True)
        self.max_deceleration = _positive(max_deceleration, "max_deceleration", allow_zero=True)
        self.max_steering = _positive(max_steering, "max_steering", allow_zero=True)
        if self.max_steering >= np.pi / 2:
            raise ValueError(f"max_steering={max_steering} rad must be below pi/2.")
        self.vehicle_mass = _positive(vehicle_mass, "vehicle_mass")
        self.collision_coef = _positive(collision_coef, "collision_coef", allow_zero=True)
        self.steer_coef = _positive(steer_coef, "steer_coef", allow_zero=True)
        self.offroad_terminal = bool(offroad_terminal)
        self.shoulder_width = _positive(shoulder_width, "shoulder_width", allow_zero=True)
        self.road_overlays = bool(road_overlays)

        h, w = self.frame_height, self.frame_width
        self.observation_space = spaces.Box(0, 255, (3 * self.frame_stack, h, w), dtype=np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / (self.dt * self.action_repeat)))}

        # Road geometry (straight lanes along +x, lane i centred at y = i * lane width).
        lane_w = StraightLane.DEFAULT_WIDTH
        self.road_edges = (-lane_w / 2, (self.lanes_count - 0.5) * lane_w)
        self.rails = (self.road_edges[0] - self.shoulder_width, self.road_edges[1] + self.shoulder_width)
        steps = self.max_episode_steps * self.action_repeat
        self.road_length = self.start_position[1] + self.max_speed * self.dt * steps + 1500.0

        # Rendering state, allocated once.
        self._surface = WorldSurface((w, h), 0, pygame.Surface((w, h)))
        self._surface.scaling = self.scaling
        self._surface.centering_position = list(self.view_centering)
        self._key = self._surface.map_rgb(SCENERY_COLOUR)
        self._frame = np.zeros((h, w, 3), dtype=np.uint8)
        self._scenery = np.zeros((h, w), dtype=bool)
        self._stack = np.zeros((self.frame_stack, 3, h, w), dtype=np.uint8)
        self._newest = 0
        self._checked_blank = False

        self._distractor: SceneryDistractor | None = None
        if distractions is not None:
            self._distractor = SceneryDistractor(
                distractions,
                h,
                w,
                scaling=self.scaling,
                dt=self.dt * self.action_repeat,
                davis_dir=davis_dir,
                num_videos=num_videos,
                road_overlays=self.road_overlays,
            )
        self._dist_rng = np.random.default_rng()

        self.road: Road | None = None
        self.vehicle: Vehicle | None = None
        self._steps = 0
        self._total_distance = 0.0

    # ------------------------------------------------------------------------------------------------------------
    # Episode set-up.
    # ------------------------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode: new road, ego start state, traffic and distraction parameters.

        The simulation uses ``self.np_random``; the distractions use a separate generator seeded from
        ``seed`` too, so that the same seed gives the same traffic whatever the distraction setting.
        ``options={"distraction_seed": k}`` reseeds only the distractions (same traffic, other distractions).
        """
        super().reset(seed=seed, options=options)
        options = dict(options or {})
        unknown = set(options) - {"distraction_seed"}
        if unknown:
            raise ValueError(f"Unknown reset options {sorted(unknown)}: the only option is 'distraction_seed'.")
        if "distraction_seed" in options:
            ds = options["distraction_seed"]
            if isinstance(ds, bool) or not isinstance(ds, (int, np.integer)) or ds < 0:
                raise ValueError(f"options['distraction_seed'] must be a non-negative int, got {ds!r}.")
            self._dist_rng = np.random.default_rng([int(ds), 0xD157])
        elif seed is not None:
            self._dist_rng = np.random.default_rng([int(seed), 0xD157])
        rng = self.np_random
        network = RoadNetwork.straight_road_network(self.lanes_count, length=self.road_length, speed_limit=30.0)
        self.road = road = Road(network=network, np_random=rng, record_history=False)

        lane_id = int(rng.integers(self.lanes_count))
        lane = network.get_lane(("0", "1", lane_id))
        x0 = float(rng.uniform(*self.start_position))
        speed = float(rng.uniform(*self.start_speed))
        ego = Vehicle(road, lane.position(x0, 0.0), lane.heading_at(x0), speed)
        ego.color = EGO_COLOUR
        ego.MAX_SPEED = self.max_speed
        ego.MIN_SPEED = 0.0
        road.vehicles.append(ego)
        self.vehicle = ego

        count = int(rng.integers(self.vehicles_count[0], self.vehicles_count[1] + 1))
        density = float(rng.uniform(*self.traffic_density))
        for _ in range(count):
            other = IDMVehicle.create_random(road, spacing=1.0 / density)
            other.randomize_behavior()
            other.check_collisions = False  # as highway-fast-v0: only the ego checks its collisions
            road.vehicles.append(other)
        n_obstacles = int(rng.integers(self.obstacles_count[0], self.obstacles_count[1] + 1))
        for _ in range(n_obstacles):
            o_lane = network.get_lane(("0", "1", int(rng.integers(self.lanes_count))))
            ox = x0 + float(rng.uniform(60.0, 800.0))
            road.objects.append(Obstacle(road, o_lane.position(ox, 0.0), o_lane.heading_at(ox)))

        self._steps = 0
        self._total_distance = 0.0
        self._episode_info = {"vehicles": count, "density": density, "obstacles": n_obstacles, "lane": lane_id}
        if self._distractor is not None:
            origin = self._view_origin()
            self._distractor.reset(self._dist_rng, self.rails, camera_x=float(origin[0]))
        frame = self._render_frame()
        for k in range(self.frame_stack):
            self._stack[k] = frame.transpose(2, 0, 1)
        self._newest = self.frame_stack - 1
        info = {
            "speed": float(ego.speed),
            "total_distance": 0.0,
            **self._episode_info,
            "distraction_params": dict(self._distractor.params) if self._distractor is not None else None,
        }
        return self._observation(), info

    # ------------------------------------------------------------------------------------------------------------
    # Dynamics.
    # ------------------------------------------------------------------------------------------------------------
    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict]:
        """Apply ``[throttle_brake, steering]`` for ``action_repeat`` control periods.

        :return: observation, reward, terminated (crash), truncated (step limit or end of road), info with
            ``distance`` (m along the road this step), ``total_distance``, ``impulse`` (N s), ``crashed``,
            ``crash_with`` (``"vehicle"``, ``"obstacle"``, ``"rail"`` or ``None``), ``speed``,
            ``forward_speed`` (v . u_hat, m/s), ``steer`` (|steer| in [0, 1]), ``brake`` and ``throttle``
            (in [0, 1]) and ``reward_terms`` (``progress``, ``collision``, ``steer``, summing to the reward).
        """
        if self.road is None or self.vehicle is None:
            raise RuntimeError("Call reset() before step().")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(
                f"action must have shape (2,) = [throttle_brake, steering], got shape {a.shape} ({action!r})."
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {action!r}.")
        a = np.clip(a, -1.0, 1.0)
        throttle, brake, steer = max(a[0], 0.0), max(-a[0], 0.0), float(a[1])
        command = throttle * self.max_acceleration - brake * self.max_deceleration
        ego = self.vehicle
        sub_dt = self.dt / self.sim_substeps

        distance = impulse = 0.0
        progress_term = collision_term = steer_term = 0.0
        crash_with: str | None = None
        for _ in range(self.action_repeat):
            period_distance = period_impulse = 0.0
            for _ in range(self.sim_substeps):
                d, j, hit = self._substep(command, steer * self.max_steering, sub_dt)
                period_distance += d
                period_impulse += j
                if hit is not None:
                    crash_with = hit
                    break
            distance += period_distance
            impulse += period_impulse
            progress_term += period_distance
            collision_term -= self.collision_coef * period_impulse
            steer_term -= self.steer_coef * abs(steer)
            if ego.crashed:
                break
        reward = progress_term + collision_term + steer_term
        self._steps += 1
        self._total_distance += distance

        frame = self._render_frame()
        self._newest = (self._newest + 1) % self.frame_stack
        self._stack[self._newest] = frame.transpose(2, 0, 1)

        terminated = bool(ego.crashed)
        truncated = bool(self._steps >= self.max_episode_steps or ego.position[0] > self.road_length - 200.0)
        info = {
            "distance": distance,
            "total_distance": self._total_distance,
            "impulse": impulse,
            "crashed": terminated,
            "crash_with": crash_with,
            "speed": float(ego.speed),
            "forward_speed": float(ego.speed * math.cos(ego.heading + self._slip(ego) - self._lane_heading(ego))),
            "steer": abs(steer),
            "brake": float(brake),
            "throttle": float(throttle),
            "reward_terms": {"progress": progress_term, "collision": collision_term, "steer": steer_term},
        }
        return self._observation(), float(reward), terminated, truncated, info

    @staticmethod
    def _slip(vehicle: Vehicle) -> float:
        return float(np.arctan(0.5 * np.tan(vehicle.action["steering"])))

    @staticmethod
    def _lane_heading(vehicle: Vehicle) -> float:
        lane = vehicle.lane
        return float(lane.heading_at(lane.local_coordinates(vehicle.position)[0]))

    def _substep(self, acceleration: float, steering: float, dt: float) -> tuple[float, float, str | None]:
        """One simulation step; returns (distance along the road [m], impulse [N s], what was hit or None)."""
        road, ego = self.road, self.vehicle
        assert road is not None and ego is not None
        if not ego.crashed:
            # Never reverse, never exceed the top speed (clamped so that the speed lands exactly on the bound).
            acc = min(max(acceleration, -ego.speed / dt), (self.max_speed - ego.speed) / dt)
            ego.act({"acceleration": acc, "steering": steering})
        lane = ego.lane
        u_hat = lane.direction if isinstance(lane, StraightLane) else None
        if u_hat is None:
            heading = lane.heading_at(lane.local_coordinates(ego.position)[0])
            u_hat = np.array([math.cos(heading), math.sin(heading)])
        was_crashed = ego.crashed  # only the step of first contact carries the impulse
        before = ego.position.copy()
        pending = ego.impact  # a contact displacement highway-env adds in this step (not driving)
        road.act()
        road.step(dt)
        moved = ego.position - before
        if pending is not None:
            moved = moved - pending
        distance = float(moved @ u_hat)

        if was_crashed:
            return distance, 0.0, None
        if ego.crashed:
            other = self._contact_partner(dt)
            if other is None:
                return distance, 0.0, "vehicle"
            reduced_mass = self.vehicle_mass if isinstance(other, Obstacle) else self.vehicle_mass / 2.0
            impulse = reduced_mass * float(np.linalg.norm(ego.velocity - other.velocity))
            return distance, impulse, "obstacle" if isinstance(other, Obstacle) else "vehicle"
        if self.offroad_terminal:
            half = 0.5 * (ego.LENGTH * abs(math.sin(ego.heading)) + ego.WIDTH * abs(math.cos(ego.heading)))
            y = ego.position[1]
            if y - half < self.rails[0] or y + half > self.rails[1]:
                ego.crashed = True
                return distance, self.vehicle_mass * abs(float(ego.velocity[1])), "rail"
        return distance, 0.0, None

    def _contact_partner(self, dt: float) -> RoadObject | None:
        """The object the ego touched: among those whose rectangle intersects the ego's (now or within
        ``dt``, highway-env's own contact test), the nearest; else the nearest object (``None`` if none)."""
        road, ego = self.road, self.vehicle
        assert road is not None and ego is not None
        touching, nearest = [], []
        ego_poly = ego.polygon()
        for other in [*road.vehicles, *road.objects]:
            if other is ego:
                continue
            d = float(np.linalg.norm(other.position - ego.position))
            nearest.append((d, id(other), other))
            if d <= (ego.diagonal + other.diagonal) / 2 + (ego.speed + other.speed) * dt + 0.5:
                hit, will_hit, _ = are_polygons_intersecting(
                    ego_poly, other.polygon(), ego.velocity * dt, other.velocity * dt
                )
                if hit or will_hit:
                    touching.append((d, id(other), other))
        pool = touching or nearest
        return min(pool)[2] if pool else None

    # ------------------------------------------------------------------------------------------------------------
    # Rendering.
    # ------------------------------------------------------------------------------------------------------------
    def _view_origin(self) -> np.ndarray:
        assert self.vehicle is not None
        h, w = self.frame_height, self.frame_width
        cx, cy = self.view_centering
        return self.vehicle.position - np.array([cx * w / self.scaling, cy * h / self.scaling])

    def _row(self, y: float, oy: float) -> int:
        return int(math.floor((y - oy) * self.scaling))

    def _render_frame(self) -> np.ndarray:
        """Draw the clean scene, find its scenery pixels, compose the distractions; returns the frame buffer."""
        surf = self._surface
        assert self.road is not None and self.vehicle is not None
        surf.move_display_window_to(self.vehicle.position)
        ox, oy = float(surf.origin[0]), float(surf.origin[1])
        w = self.frame_width
        sc = self.scaling
        surf.fill(SCENERY_COLOUR)
        if self.offroad_terminal or self.shoulder_width > 0:
            top, bottom = self._row(self.rails[0], oy), self._row(self.rails[1], oy)
            surf.fill(SHOULDER_COLOUR, (0, top, w, bottom - top + 1))
        top, bottom = self._row(self.road_edges[0], oy), self._row(self.road_edges[1], oy)
        surf.fill(ROAD_COLOUR, (0, top, w, bottom - top + 1))
        if self.offroad_terminal:
            for y in self.rails:
                r = self._row(y, oy)
                surf.fill(RAIL_COLOUR, (0, r - 1, w, 2))
        for y in self.road_edges:  # continuous outer edge lines
            surf.fill(MARKING_COLOUR, (0, self._row(y, oy), w, 1))
        # Dashed lane separators: 3 m dashes every 4.33 m (highway-env's markings), only the visible ones.
        period, length = 4.33, 3.0
        first = math.floor(ox / period) * period
        starts = np.arange(first, ox + w / sc + period, period)
        xs0 = np.floor((starts - ox) * sc).astype(int)
        xs1 = np.floor((starts + length - ox) * sc).astype(int)
        for k in range(1, self.lanes_count):
            r = self._row(self.road_edges[0] + k * StraightLane.DEFAULT_WIDTH, oy)
            for x0, x1 in zip(xs0, xs1, strict=True):
                surf.fill(MARKING_COLOUR, (int(x0), r, int(x1 - x0), 1))
        for obj in self.road.objects:
            RoadObjectGraphics.display(obj, surf, offscreen=True)
        for v in self.road.vehicles:
            if v is not self.vehicle:
                VehicleGraphics.display(v, surf, offscreen=True)
        VehicleGraphics.display(self.vehicle, surf, offscreen=True)

        frame = self._frame
        frame[:] = np.frombuffer(pygame.image.tobytes(surf, "RGB"), dtype=np.uint8).reshape(frame.shape)
        if not self._checked_blank:
            self._check_not_blank(frame)
        if self._distractor is not None:
            np.equal(pygame.surfarray.pixels2d(surf).T, self._key, out=self._scenery)
            self._distractor.apply(frame, self._scenery, (ox, oy), self._dist_rng)
        return frame

    def _check_not_blank(self, frame: np.ndarray) -> None:
        flat = frame.reshape(-1, 3)
        if int(flat.max()) == int(flat.min()) or len(np.unique(flat[:: max(1, flat.shape[0] // 4096)], axis=0)) < 3:
            raise RuntimeError(
                "DrivingDistracted-v0 rendered a blank frame (one colour everywhere): pygame drew nothing. "
                f"SDL_VIDEODRIVER={os.environ.get('SDL_VIDEODRIVER')!r}. Unset SDL_VIDEODRIVER or set it to "
                "'offscreen' before the first import of pygame, and check that pygame-ce is installed "
                "(pip install pygame-ce)."
            )
        self._checked_blank = True

    def _observation(self) -> np.ndarray:
        order = [(self._newest + 1 + k) % self.frame_stack for k in range(self.frame_stack)]
        return self._stack[order].reshape(self.observation_space.shape)

    def render(self) -> np.ndarray | None:
        """The newest observed frame (H x W x 3 uint8) with ``render_mode="rgb_array"``, else ``None``."""
        if self.render_mode is None:
            gym.logger.warn('render() was called without render_mode: pass render_mode="rgb_array".')
            return None
        if self.road is None:
            raise RuntimeError("Call reset() before render().")
        return self._stack[self._newest].transpose(1, 2, 0).copy()

    def close(self) -> None:
        """Release the scene (rendering uses plain software surfaces; nothing else to close)."""
        self.road = None
        self.vehicle = None


def episode_metrics(infos: Sequence[dict[str, Any]]) -> dict[str, float]:
    """The paper's Table 2 columns from the infos of one episode's steps (``reset``'s info excluded).

    :param infos: the ``info`` dicts returned by ``step``, in order, for one episode.
    :return: ``distance`` (m driven along the road), ``reward`` (episode return), ``mean_crash`` (collision
        impulse per step, N s), ``mean_steer_pct`` (100 x mean |steer|), ``mean_brake_pct`` (100 x mean
        brake), ``crashed`` (1.0 if the episode ended in a crash) and ``steps``. See :data:`TABLE2_COLUMNS`.
    """
    steps = [i for i in infos if "reward_terms" in i]
    if not steps:
        raise ValueError(
            "episode_metrics needs the info dicts returned by DrivingDistractedEnv.step for one episode "
            "(they carry 'reward_terms'); got none."
        )
    n = len(steps)
    return {
        "distance": float(sum(i["distance"] for i in steps)),
        "reward": float(sum(sum(i["reward_terms"].values()) for i in steps)),
        "mean_crash": float(sum(i["impulse"] for i in steps) / n),
        "mean_steer_pct": 100.0 * float(sum(i["steer"] for i in steps) / n),
        "mean_brake_pct": 100.0 * float(sum(i["brake"] for i in steps) / n),
        "crashed": float(any(i["crashed"] for i in steps)),
        "steps": float(n),
    }
