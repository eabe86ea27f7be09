"""DrivingDistracted-v0: the paper's CARLA driving task (section IV.B) rebuilt on highway-env.

The ego car starts at (or near) standstill on a straight multi-lane highway with guard rails, among dense,
varied highway-env traffic (IDM/MOBIL cars and slower trucks, and stopped vehicles), drawn per episode.
It is driven with continuous throttle/brake and steering; without throttle it slows down (rolling resistance
and air drag). It sees what three 60-degree roof cameras see, left / centre / right, side by side
(:mod:`envs.driving_camera`, 84x252 by default, 3 stacked frames, channel-first uint8: 9x84x252).
Task-irrelevant visual distractions (:mod:`envs.driving_distractions`) recolour the rendered frame; they
never touch the simulation.

Reward (the paper's, from the CARLA setup of Zhang et al. 2021):

    r = (v . u_hat) * dt - C_i * impulse - C_s * |steer|

* ``(v . u_hat) * dt``: the distance the car advanced along the road in the control period ``dt`` (0.05 s),
  integrated exactly; also ``info["distance"]``.
* ``impulse`` [N s]: the magnitude of the momentum exchanged at contacts during the period, as CARLA's
  collision sensor reports it (``normal_impulse``, every physics step in contact). Contacts are resolved as
  perfectly inelastic along the contact normal: closing speed ``c``, reduced mass ``mu = m1 m2 / (m1 + m2)``
  (``m/2`` between two cars, ``m`` against a stopped vehicle or a rail), ``J = mu * c``; the velocities are
  changed by ``J`` and the bodies pushed apart. A car that keeps pressing into another (throttle or steering
  into it) closes again every step and keeps paying. The episode ends (``terminated``) after
  ``max_collision_steps`` consecutive colliding agent steps (20, as deep_bisim4control's CARLA env does).
* ``steer`` is the normalised steering command; C_i = 1e-4, C_s = 1.0.

Use :func:`episode_metrics` to turn one episode's infos into the paper's Table 2 columns.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "COLLISION_COEF",
    "DEFAULT_RENDER_SIZE",
    "DT",
    "MAX_COLLISION_STEPS",
    "STEER_COEF",
    "TABLE2_COLUMNS",
    "DrivingDistractedEnv",
    "ensure_headless_sdl",
    "episode_metrics",
]

#: Height of the frames ``render()`` draws by default with ``render_mode="rgb_array"`` (a watchable video).
DEFAULT_RENDER_SIZE = 256
#: Control period of the paper's driving task [s].
DT = 0.05
#: C_i of the paper's reward (per N s of collision impulse).
COLLISION_COEF = 1e-4
#: C_s of the paper's reward (per unit of |steer|).
STEER_COEF = 1.0

#: Consecutive colliding agent steps that end an episode (deep_bisim4control's CARLA env uses 20).
MAX_COLLISION_STEPS = 20
#: Body colours of the traffic (one drawn per vehicle from the simulation's generator).
TRAFFIC_COLOURS = (
    (200, 40, 40), (230, 230, 230), (30, 30, 35), (40, 80, 190), (210, 180, 40), (150, 150, 155), (30, 120, 60),
)  # fmt: skip
TRUCK_COLOURS = ((220, 220, 210), (180, 60, 30), (60, 90, 140))
OBSTACLE_COLOUR = (240, 120, 20)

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

    The environment itself draws with OpenCV and needs no display; this only matters for highway-env's own
    viewer (e.g. ``highway-fast-v0`` in the same process).

    :return: the value of ``SDL_VIDEODRIVER`` now in effect (``""`` when unset, i.e. a display is used).
    """
    if not os.environ.get("SDL_VIDEODRIVER") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ["SDL_VIDEODRIVER"] = "offscreen"
    return os.environ.get("SDL_VIDEODRIVER", "")


ensure_headless_sdl()

from highway_env.road.lane import StraightLane  # noqa: E402
from highway_env.road.road import Road, RoadNetwork  # noqa: E402
from highway_env.utils import are_polygons_intersecting  # noqa: E402
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402
from highway_env.vehicle.objects import Obstacle, RoadObject  # noqa: E402

from envs.driving_camera import LABELS, SCENERY_LABELS, Box, RoadLayout, RoofCameras  # noqa: E402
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
    """Highway driving from three roof cameras with task-irrelevant visual distractions (``DrivingDistracted-v0``).

    Observation: ``Box(0, 255, (3 * frame_stack, frame_height, frame_width), uint8)``, the last
    ``frame_stack`` RGB frames, oldest first, channel-first; each frame is the left, centre and right camera
    side by side. Action: ``Box(-1, 1, (2,), float32)``: ``action[0]`` > 0 is throttle (``max_acceleration``
    at 1), < 0 is brake (``max_deceleration`` at -1); ``action[1]`` is steering (``max_steering`` rad at
    +-1, positive to the right). Each episode draws the start lane, position and speed, the traffic and the
    stopped vehicles; it ends after ``max_collision_steps`` consecutive colliding steps (``terminated``) or
    after ``max_episode_steps`` agent steps (``truncated``).

    :param distractions: ``None`` (clean task), ``"train"`` or ``"test"`` (disjoint sources and ranges).
    :param render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the newest frame, H x W x 3, drawn
        again at ``render_size``).
    :param frame_height: frame height in pixels.
    :param frame_width: frame width in pixels (a multiple of ``cameras``).
    :param size: shorthand of DistractingDMC's ``size``: ``frame_height=size`` and ``frame_width=cameras * size``
        (square cameras, the paper's 84x252 at 84); not together with ``frame_height`` / ``frame_width``.
    :param render_size: height of the frames ``render()`` draws (the width keeps the frame's aspect), the same
        scene and distractions as the observation at a size a person can watch; default
        :data:`DEFAULT_RENDER_SIZE` with ``render_mode="rgb_array"`` (the observation's own frame when it is
        at least as tall).
    :param frame_stack: frames stacked in an observation.
    :param cameras: number of roof cameras side by side (3 in the paper).
    :param camera_fov: horizontal field of view of each camera [degrees] (60 in the paper).
    :param camera_height: camera height above the road [m].
    :param max_episode_steps: agent steps before truncation.
    :param dt: control period [s] (the paper's 0.05).
    :param sim_substeps: simulation steps per control period (the traffic model's time step is dt/sim_substeps).
    :param action_repeat: control periods per agent step with the same action; the reward and distance are
        summed over them, and one frame is rendered per agent step.
    :param lanes_count: number of lanes.
    :param vehicles_count: traffic vehicles per episode, or a (low, high) range drawn per episode.
    :param traffic_span: the traffic is spread over this distance ahead of the ego car [m], or a range.
    :param traffic_speed: desired speeds of the traffic [m/s] (a range; each vehicle draws its own).
    :param truck_fraction: share of the traffic that are trucks (longer, taller, slower).
    :param obstacles_count: stopped vehicles on the lanes ahead per episode, or a (low, high) range (default
        none: highway-env's MOBIL never changes lanes below 1 m/s, so the traffic queueing behind a stopped
        vehicle would stay jammed for good).
    :param start_speed: ego start speed [m/s], or a (low, high) range.
    :param start_position: ego start position along the road [m], or a (low, high) range.
    :param max_speed: ego top speed [m/s] (the ego never reverses).
    :param max_acceleration: acceleration of the engine at full throttle [m/s^2].
    :param max_deceleration: deceleration at full brake [m/s^2].
    :param rolling_resistance: deceleration of a rolling car without throttle [m/s^2].
    :param drag: air-drag deceleration per squared speed [1/m] (``drag * v**2`` m/s^2).
    :param max_steering: front-wheel angle at full steering [rad].
    :param vehicle_mass: mass of every car [kg], for the collision impulse (trucks: ``truck_mass_factor`` x).
    :param truck_mass_factor: truck mass relative to a car.
    :param collision_coef: C_i of the reward.
    :param steer_coef: C_s of the reward.
    :param max_collision_steps: consecutive colliding agent steps that end the episode; ``None`` never ends
        it for collisions (CARLA's own behaviour, where the car simply keeps pushing).
    :param offroad_terminal: guard rails beside the shoulders (contacts like any other); ``False``: no rails,
        the car may leave the road.
    :param shoulder_width: width of the shoulder between the outer lane edge and the rail [m].
    :param davis_dir: DAVIS 2017 root for the scenery videos (``None``: ``$DAVIS_DIR`` or the offline set).
    :param num_videos: use only the first ``num_videos`` videos of the split (the paper trains on 2).
    :param video_set: offline videos without DAVIS: ``"footage"`` (default) or ``"photos"`` (fallback).
    :param road_overlays: weather and lighting recolour the whole frame, road and vehicles included (default,
        as CARLA's weather does); ``False`` keeps them on the scenery only.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / DT))}
    #: Overlap left between two bodies in contact [m], so that continued pressing is seen as contact.
    CONTACT_SKIN = 0.01
    #: Closing speeds below this [m/s] are rounding, not a contact (no impulse, not a colliding step).
    MIN_CLOSING_SPEED = 1e-6

    def __init__(
        self,
        distractions: str | None = "train",
        render_mode: str | None = None,
        frame_height: int | None = None,
        frame_width: int | None = None,
        frame_stack: int = 3,
        cameras: int = 3,
        camera_fov: float = 60.0,
        camera_height: float = 1.7,
        max_episode_steps: int = 1000,
        dt: float = DT,
        sim_substeps: int = 1,
        action_repeat: int = 1,
        lanes_count: int = 3,
        vehicles_count: IntRange = (24, 36),
        traffic_span: FloatRange = (500.0, 700.0),
        traffic_speed: FloatRange = (12.0, 24.0),
        truck_fraction: float = 0.2,
        obstacles_count: IntRange = (0, 0),
        start_speed: FloatRange = (0.0, 2.0),
        start_position: FloatRange = (0.0, 2000.0),
        max_speed: float = 30.0,
        max_acceleration: float = 4.0,
        max_deceleration: float = 8.0,
        rolling_resistance: float = 0.3,
        drag: float = 4e-4,
        max_steering: float = float(np.deg2rad(10.0)),
        vehicle_mass: float = 1500.0,
        truck_mass_factor: float = 6.0,
        collision_coef: float = COLLISION_COEF,
        steer_coef: float = STEER_COEF,
        max_collision_steps: int | None = MAX_COLLISION_STEPS,
        offroad_terminal: bool = True,
        shoulder_width: float = 1.0,
        davis_dir: str | os.PathLike | None = None,
        num_videos: int | None = None,
        video_set: str = "footage",
        road_overlays: bool = True,
        size: int | None = None,
        render_size: int | None = None,
    ) -> None:
        super().__init__()
        if size is not None:
            if frame_height is not None or frame_width is not None:
                raise ValueError(
                    f"size={size!r} sets frame_height=size and frame_width=cameras * size: pass either size or "
                    f"frame_height / frame_width (got frame_height={frame_height!r}, frame_width={frame_width!r})."
                )
            size = _positive(size, "size", integer=True)
            frame_height, frame_width = size, _positive(cameras, "cameras", integer=True) * size
        if distractions not in _DISTRACTIONS:
            raise ValueError(f"distractions={distractions!r} is not supported: use None (clean), 'train' or 'test'.")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not supported: use None or 'rgb_array'.")
        self.distractions = distractions
        self.render_mode = render_mode
        self.frame_height = _positive(84 if frame_height is None else frame_height, "frame_height", integer=True)
        self.frame_width = _positive(252 if frame_width is None else frame_width, "frame_width", integer=True)
        self.frame_stack = _positive(frame_stack, "frame_stack", integer=True)
        self.cameras = _positive(cameras, "cameras", integer=True)
        self.camera_fov = _positive(camera_fov, "camera_fov")
        if self.camera_fov >= 170.0:
            raise ValueError(f"camera_fov={camera_fov} must be below 170 degrees (a pinhole camera).")
        self.camera_height = _positive(camera_height, "camera_height")
        self.max_episode_steps = _positive(max_episode_steps, "max_episode_steps", integer=True)
        self.dt = _positive(dt, "dt")
        self.sim_substeps = _positive(sim_substeps, "sim_substeps", integer=True)
        self.action_repeat = _positive(action_repeat, "action_repeat", integer=True)
        self.lanes_count = _positive(lanes_count, "lanes_count", integer=True)
        self.vehicles_count = _as_range(vehicles_count, "vehicles_count", True, 0, 200)
        self.traffic_span = _as_range(traffic_span, "traffic_span", False, 1.0)
        self.traffic_speed = _as_range(traffic_speed, "traffic_speed", False, 0.0)
        self.truck_fraction = float(truck_fraction)
        if not 0.0 <= self.truck_fraction <= 1.0:
            raise ValueError(f"truck_fraction={truck_fraction!r} must lie in [0, 1].")
        self.obstacles_count = _as_range(obstacles_count, "obstacles_count", True, 0, 50)
        self.start_speed = _as_range(start_speed, "start_speed", False, 0.0)
        self.start_position = _as_range(start_position, "start_position", False, 0.0)
        self.max_speed = _positive(max_speed, "max_speed")
        if self.start_speed[1] > self.max_speed:
            raise ValueError(f"start_speed={start_speed!r} exceeds max_speed={max_speed}: lower it or raise max_speed.")
        self.max_acceleration = _positive(max_acceleration, "max_acceleration", allow_zero=True)
        self.max_deceleration = _positive(max_deceleration, "max_deceleration", allow_zero=True)
        self.rolling_resistance = _positive(rolling_resistance, "rolling_resistance", allow_zero=True)
        self.drag = _positive(drag, "drag", allow_zero=True)
        self.max_steering = _positive(max_steering, "max_steering", allow_zero=True)
        if self.max_steering >= np.pi / 2:
            raise ValueError(f"max_steering={max_steering} rad must be below pi/2.")
        self.vehicle_mass = _positive(vehicle_mass, "vehicle_mass")
        self.truck_mass_factor = _positive(truck_mass_factor, "truck_mass_factor")
        self.collision_coef = _positive(collision_coef, "collision_coef", allow_zero=True)
        self.steer_coef = _positive(steer_coef, "steer_coef", allow_zero=True)
        if max_collision_steps is not None:
            max_collision_steps = _positive(max_collision_steps, "max_collision_steps", integer=True)
        self.max_collision_steps = max_collision_steps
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
        self.road_length = self.start_position[1] + self.max_speed * self.dt * steps + self.traffic_span[1] + 1500.0
        self.layout = RoadLayout(
            edges=self.road_edges,
            separators=tuple(self.road_edges[0] + k * lane_w for k in range(1, self.lanes_count)),
            rails=self.rails if self.offroad_terminal else None,
        )
        self.camera = RoofCameras(h, w, count=self.cameras, fov=self.camera_fov, mount_height=self.camera_height)
        self._stack = np.zeros((self.frame_stack, 3, h, w), dtype=np.uint8)
        self._newest = 0

        self._distractor: SceneryDistractor | None = None
        if distractions is not None:
            self._distractor = SceneryDistractor(
                distractions,
                self.camera,
                dt=self.dt * self.action_repeat,
                davis_dir=davis_dir,
                num_videos=num_videos,
                video_set=video_set,
                road_overlays=self.road_overlays,
            )
        self._dist_rng = np.random.default_rng()
        self._make_render_view(render_size, davis_dir, num_videos, video_set)

        self.road: Road | None = None
        self.vehicle: Vehicle | None = None
        self._episodes = 0
        self._steps = 0
        self._total_distance = 0.0
        self._collision_steps = 0
        self._looks: dict[int, tuple[float, tuple[int, int, int], int]] = {}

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
        ego.MAX_SPEED = self.max_speed
        ego.MIN_SPEED = 0.0
        ego.check_collisions = False  # contacts are resolved by this env (_resolve_contacts), not highway-env
        road.vehicles.append(ego)
        self.vehicle = ego
        self._looks = {}

        count = int(rng.integers(self.vehicles_count[0], self.vehicles_count[1] + 1))
        span = float(rng.uniform(*self.traffic_span))
        # Traffic ahead only (a car spawned behind a car at standstill could not avoid it), spread over the
        # span with a minimum gap per lane; each vehicle has its own desired speed, trucks are slower.
        placed: list[list[float]] = [[] for _ in range(self.lanes_count)]
        for _ in range(count):
            truck = bool(rng.random() < self.truck_fraction)
            length = 10.0 if truck else 4.5
            for _attempt in range(20):
                t_lane = int(rng.integers(self.lanes_count))
                tx = x0 + float(rng.uniform(20.0, 20.0 + span))
                if all(abs(tx - other) > length + 8.0 for other in placed[t_lane]):
                    break
            else:
                continue
            placed[t_lane].append(tx)
            t_lane_obj = network.get_lane(("0", "1", t_lane))
            lo, hi = self.traffic_speed
            target = float(rng.uniform(lo, lo + 0.5 * (hi - lo))) if truck else float(rng.uniform(lo, hi))
            other = IDMVehicle(
                road, t_lane_obj.position(tx, 0.0), t_lane_obj.heading_at(tx), target, target_speed=target
            )
            other.randomize_behavior()
            other.MIN_SPEED = 0.0  # highway-env lets IDM cars creep backwards; real traffic does not
            other.check_collisions = False  # as highway-fast-v0: only the ego's contacts count
            if truck:
                other.LENGTH, other.WIDTH = 10.0, 2.5
                other.diagonal = float(np.hypot(other.LENGTH, other.WIDTH))
            colours = TRUCK_COLOURS if truck else TRAFFIC_COLOURS
            self._looks[id(other)] = (
                3.4 if truck else 1.5,
                colours[int(rng.integers(len(colours)))],
                LABELS["vehicle"],
            )
            other.mass = self.vehicle_mass * (self.truck_mass_factor if truck else 1.0)
            road.vehicles.append(other)
        n_obstacles = int(rng.integers(self.obstacles_count[0], self.obstacles_count[1] + 1))
        for _ in range(n_obstacles):
            o_lane = network.get_lane(("0", "1", int(rng.integers(self.lanes_count))))
            ox = x0 + float(rng.uniform(150.0, 900.0))
            obstacle = Obstacle(road, o_lane.position(ox, 0.0), o_lane.heading_at(ox))
            obstacle.LENGTH, obstacle.WIDTH = 4.5, 2.0  # a stopped car
            obstacle.diagonal = float(np.hypot(obstacle.LENGTH, obstacle.WIDTH))
            obstacle.check_collisions = False
            self._looks[id(obstacle)] = (1.5, OBSTACLE_COLOUR, LABELS["obstacle"])
            road.objects.append(obstacle)

        self._steps = 0
        self._total_distance = 0.0
        self._collision_steps = 0
        self._episode_info = {
            "vehicles": len(road.vehicles) - 1,
            "traffic_span": span,
            "obstacles": n_obstacles,
            "lane": lane_id,
        }
        if self._distractor is not None:
            self._distractor.reset(self._dist_rng, self.rails)
        self._episodes += 1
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

        :return: observation, reward, terminated (``max_collision_steps`` colliding steps in a row),
            truncated (step limit or end of road), info with ``distance`` (m along the road this step),
            ``total_distance``, ``impulse`` (N s, summed over the step's contacts), ``colliding`` (a contact
            this step; ``crashed`` is the same flag), ``crash_with`` (``"vehicle"``, ``"obstacle"``, ``"rail"``
            or ``None``), ``collision_steps`` (consecutive colliding steps), ``speed``, ``forward_speed``
            (v . u_hat, m/s), ``steer`` (|steer| in [0, 1]), ``brake`` and ``throttle`` (in [0, 1]) and
            ``reward_terms`` (``progress``, ``collision``, ``steer``, summing to the reward).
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
        ego = self.vehicle
        sub_dt = self.dt / self.sim_substeps

        distance = impulse = 0.0
        progress_term = collision_term = steer_term = 0.0
        crash_with: str | None = None
        for _ in range(self.action_repeat):
            period_distance = period_impulse = 0.0
            for _ in range(self.sim_substeps):
                d, j, hit = self._substep(throttle, brake, steer * self.max_steering, sub_dt)
                period_distance += d
                period_impulse += j
                crash_with = hit or crash_with
            distance += period_distance
            impulse += period_impulse
            progress_term += period_distance
            collision_term -= self.collision_coef * period_impulse
            steer_term -= self.steer_coef * abs(steer)
        reward = progress_term + collision_term + steer_term
        self._steps += 1
        self._total_distance += distance
        colliding = crash_with is not None
        self._collision_steps = self._collision_steps + 1 if colliding else 0

        frame = self._render_frame()
        self._newest = (self._newest + 1) % self.frame_stack
        self._stack[self._newest] = frame.transpose(2, 0, 1)

        terminated = self.max_collision_steps is not None and self._collision_steps >= self.max_collision_steps
        truncated = bool(self._steps >= self.max_episode_steps or ego.position[0] > self.road_length - 200.0)
        info = {
            "distance": distance,
            "total_distance": self._total_distance,
            "impulse": impulse,
            "colliding": colliding,
            "crashed": colliding,
            "crash_with": crash_with,
            "collision_steps": self._collision_steps,
            "speed": float(ego.speed),
            "forward_speed": float(ego.speed * math.cos(ego.heading + self._slip(ego) - self._lane_heading(ego))),
            "steer": abs(steer),
            "brake": float(brake),
            "throttle": float(throttle),
            "reward_terms": {"progress": progress_term, "collision": collision_term, "steer": steer_term},
        }
        return self._observation(), float(reward), bool(terminated), truncated, info

    @staticmethod
    def _slip(vehicle: Vehicle) -> float:
        return float(np.arctan(0.5 * np.tan(vehicle.action["steering"])))

    @staticmethod
    def _lane_heading(vehicle: Vehicle) -> float:
        lane = vehicle.lane
        return float(lane.heading_at(lane.local_coordinates(vehicle.position)[0]))

    def longitudinal_acceleration(self, throttle: float, brake: float, speed: float) -> float:
        """Acceleration of the ego car [m/s^2] for a throttle and a brake in [0, 1] at ``speed`` (before the
        never-reverse and top-speed clamps): engine minus brake, rolling resistance and air drag."""
        resist = (self.rolling_resistance + self.drag * speed * speed) if speed > 0.0 else 0.0
        return throttle * self.max_acceleration - brake * self.max_deceleration - resist

    def _substep(self, throttle: float, brake: float, steering: float, dt: float) -> tuple[float, float, str | None]:
        """One simulation step; returns (distance along the road [m], impulse [N s], what was touched or None)."""
        road, ego = self.road, self.vehicle
        assert road is not None and ego is not None
        acceleration = self.longitudinal_acceleration(throttle, brake, ego.speed)
        # Never reverse, never exceed the top speed (clamped so that the speed lands exactly on the bound).
        acc = min(max(acceleration, -ego.speed / dt), (self.max_speed - ego.speed) / dt)
        ego.act({"acceleration": acc, "steering": steering})
        lane = ego.lane
        u_hat = lane.direction if isinstance(lane, StraightLane) else None
        if u_hat is None:
            heading = lane.heading_at(lane.local_coordinates(ego.position)[0])
            u_hat = np.array([math.cos(heading), math.sin(heading)])
        before = ego.position.copy()
        road.act()
        road.step(dt)
        # The ego's contacts are this env's (below); undo highway-env's own crash flag and push for it, which
        # objects added with check_collisions=True would otherwise set.
        ego.crashed, ego.impact = False, None
        impulse, hit = self._resolve_contacts()
        # Distance driven: the displacement along the road, including the push-back of a contact (a car
        # stopped by an obstacle has not advanced).
        distance = float((ego.position - before) @ u_hat)
        return distance, impulse, hit

    def _resolve_contacts(self) -> tuple[float, str | None]:
        """Perfectly inelastic contacts of the ego with vehicles, stopped vehicles and rails.

        For every overlap: the contact normal ``n`` is the minimum translation between the two rectangles
        (highway-env's separating-axis test), the closing speed ``c = (v_ego - v_other) . n``; if ``c > 0`` the
        impulse ``J = mu c`` (reduced mass ``mu``) removes it; the bodies are then pushed apart down to a
        contact skin. A kinematic car keeps its heading: its new speed is the new velocity's component along
        it. A step counts as colliding when some impulse was exchanged (as CARLA's sensor reports one).

        :return: total impulse [N s] and the kind of the last thing that exchanged one (``None``: none)
        """
        road, ego = self.road, self.vehicle
        assert road is not None and ego is not None
        m = self.vehicle_mass
        total, hit = 0.0, None
        reach = ego.diagonal / 2 + 6.0
        for other in [*road.vehicles, *road.objects]:
            if other is ego or abs(other.position[0] - ego.position[0]) > reach + other.diagonal / 2:
                continue
            if abs(other.position[1] - ego.position[1]) > 4.0:
                continue
            intersecting, _, translation = are_polygons_intersecting(
                ego.polygon(), other.polygon(), np.zeros(2), np.zeros(2)
            )
            if not intersecting or translation is None:
                continue
            depth = float(np.linalg.norm(translation))
            if depth <= 1e-9:
                continue
            n = -translation / depth  # from the ego towards the other
            static = isinstance(other, Obstacle)
            other_mass = math.inf if static else getattr(other, "mass", m)
            mu = m if static else m * other_mass / (m + other_mass)
            v_other = np.zeros(2) if static else other.velocity
            closing = float((ego.velocity - v_other) @ n)
            if closing > self.MIN_CLOSING_SPEED:
                impulse = mu * closing
                total += impulse
                self._set_velocity(ego, ego.velocity - impulse / m * n)
                if not static:
                    self._set_velocity(other, other.velocity + impulse / other_mass * n)
            # Push the two apart but leave them touching (a contact skin of CONTACT_SKIN m), so that a car that
            # keeps pressing is in contact again next step, as bodies in a physics engine are.
            push = translation * max(0.0, 1.0 - self.CONTACT_SKIN / depth)
            share = 1.0 if static else other_mass / (m + other_mass)
            ego.position = ego.position + push * share
            if not static:
                other.position = other.position - push * (1.0 - share)
            if closing > self.MIN_CLOSING_SPEED:
                hit = "obstacle" if static else "vehicle"
        if self.offroad_terminal:
            poly = ego.polygon()[:-1]
            for rail, sign in ((self.rails[0], -1.0), (self.rails[1], 1.0)):
                depth = float(sign * (poly[:, 1].max() if sign > 0 else poly[:, 1].min()) - sign * rail)
                if depth <= 0.0:
                    continue
                n = np.array([0.0, sign])
                closing = float(ego.velocity @ n)
                if closing > self.MIN_CLOSING_SPEED:
                    total += m * closing
                    self._set_velocity(ego, ego.velocity - closing * n)
                    hit = "rail"
                ego.position = ego.position - max(0.0, depth - self.CONTACT_SKIN) * n
        if hit is not None:
            ego.on_state_update()
        return total, hit

    @staticmethod
    def _set_velocity(vehicle: RoadObject, velocity: np.ndarray) -> None:
        """Give a kinematic vehicle the velocity's component along its heading (it cannot slide sideways)."""
        vehicle.speed = max(0.0, float(velocity @ vehicle.direction))

    # ------------------------------------------------------------------------------------------------------------
    # Rendering.
    # ------------------------------------------------------------------------------------------------------------
    def _boxes(self) -> list[Box]:
        assert self.road is not None and self.vehicle is not None
        ego = self.vehicle
        boxes = []
        for obj in [*self.road.vehicles, *self.road.objects]:
            if obj is ego or abs(obj.position[0] - ego.position[0]) > 320.0:
                continue
            height, colour, label = self._looks.get(id(obj), (1.5, TRAFFIC_COLOURS[0], LABELS["vehicle"]))
            boxes.append(
                Box(float(obj.position[0]), float(obj.position[1]), float(obj.heading), float(obj.LENGTH),
                    float(obj.WIDTH), height, colour, label)
            )  # fmt: skip
        return boxes

    @property
    def pose(self) -> tuple[float, float, float]:
        """The ego car's (x, y, heading)."""
        assert self.vehicle is not None
        return float(self.vehicle.position[0]), float(self.vehicle.position[1]), float(self.vehicle.heading)

    def _render_frame(self) -> np.ndarray:
        """Render the cameras, then compose the distractions; returns the frame buffer (H, W, 3)."""
        frame = self.camera.render(self.pose, self.layout, self._boxes())
        if self._distractor is not None:
            if self._view_distractor is not None:  # what the render view needs to draw this very frame
                self._view_step = (copy.deepcopy(self._dist_rng), self._distractor.step_state())
            self._distractor.apply(frame, self.camera.labels, self.camera.depth, self.pose, self._dist_rng)
        return frame

    def _make_render_view(
        self, render_size: int | None, davis_dir: str | os.PathLike | None, num_videos: int | None, video_set: str
    ) -> None:
        """The cameras (and distractions) of ``render()``, at ``render_size``; none if the frame is as large."""
        if render_size is None:
            render_size = DEFAULT_RENDER_SIZE if self.render_mode == "rgb_array" else self.frame_height
        self.render_size = _positive(render_size, "render_size", integer=True)
        self._view_camera: RoofCameras | None = None
        self._view_distractor: SceneryDistractor | None = None
        self._view_step: Any = None
        self._view_episode = -1
        if self.render_size <= self.frame_height:
            return
        panel = max(1, round(self.render_size * self.frame_width / (self.frame_height * self.cameras)))
        self._view_camera = RoofCameras(
            self.render_size, panel * self.cameras, count=self.cameras, fov=self.camera_fov,
            mount_height=self.camera_height,
        )  # fmt: skip
        if self._distractor is not None:
            self._view_distractor = SceneryDistractor(
                self.distractions, self._view_camera, dt=self.dt * self.action_repeat, davis_dir=davis_dir,
                num_videos=num_videos, video_set=video_set, road_overlays=self.road_overlays,
            )  # fmt: skip

    def _render_view(self) -> np.ndarray:
        """The newest frame drawn again at ``render_size``: the same pose, traffic and distractions."""
        assert self._view_camera is not None
        frame = self._view_camera.render(self.pose, self.layout, self._boxes())
        view, leader = self._view_distractor, self._distractor
        if view is not None and leader is not None and self._view_step is not None:
            if self._view_episode != self._episodes:
                view.follow(leader)
                self._view_episode = self._episodes
            rng, state = self._view_step
            view.set_step_state(state)
            view.apply(frame, self._view_camera.labels, self._view_camera.depth, self.pose, copy.deepcopy(rng))
        return frame.copy()

    @property
    def labels(self) -> np.ndarray:
        """Per pixel of the newest frame, what the simulation put there (:data:`envs.driving_camera.LABELS`):
        the geometry, the same with and without distractions."""
        return self.camera.labels

    @property
    def scenery_mask(self) -> np.ndarray:
        """Pixels of the newest frame that show sky or off-road ground (the only place of the scenery video)."""
        return np.isin(self.camera.labels, SCENERY_LABELS)

    def _observation(self) -> np.ndarray:
        order = [(self._newest + 1 + k) % self.frame_stack for k in range(self.frame_stack)]
        return self._stack[order].reshape(self.observation_space.shape)

    def render(self) -> np.ndarray | None:
        """The newest frame, H x W x 3 uint8 (``render_size`` high, the observation's aspect), with
        ``render_mode="rgb_array"``, else ``None``."""
        if self.render_mode is None:
            gym.logger.warn('render() was called without render_mode: pass render_mode="rgb_array".')
            return None
        if self.road is None:
            raise RuntimeError("Call reset() before render().")
        if self._view_camera is not None:
            return self._render_view()
        return self._stack[self._newest].transpose(1, 2, 0).copy()

    def close(self) -> None:
        """Release the scene (rendering uses plain NumPy/OpenCV buffers; nothing else to close)."""
        self.road = None
        self.vehicle = None


def episode_metrics(infos: Sequence[dict[str, Any]]) -> dict[str, float]:
    """The paper's Table 2 columns from the infos of one episode's steps (``reset``'s info excluded).

    :param infos: the ``info`` dicts returned by ``step``, in order, for one episode.
    :return: ``distance`` (m driven along the road), ``reward`` (episode return), ``mean_crash`` (collision
        impulse per step, N s), ``mean_steer_pct`` (100 x mean |steer|), ``mean_brake_pct`` (100 x mean
        brake), ``crashed`` (1.0 if the episode had any contact), ``collision_steps`` (colliding steps) and
        ``steps``. See :data:`TABLE2_COLUMNS`.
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
        "collision_steps": float(sum(bool(i["crashed"]) for i in steps)),
        "steps": float(n),
    }
