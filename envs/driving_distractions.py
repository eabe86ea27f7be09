"""Task-irrelevant visual distractions for :class:`envs.driving.DrivingDistractedEnv`.

Every distraction is pixel work on an already rendered frame (:mod:`envs.driving_camera`): nothing here
reads or changes the simulation, so the dynamics and the geometry (which pixel shows road, which a vehicle)
are the same with ``distractions=None``, ``"train"`` or ``"test"``.

Layers, in this order:

1. **Scenery video** (sky and off-road ground only): a sequence from :func:`envs.videos.load_videos` (the
   DistractingDMC sets: real footage by default, or DAVIS 2017), one frame per agent step, bouncing at the
   ends. In the sky it is a panorama anchored to the compass (it turns with the car's heading); on the
   ground beyond the rails it is laid on the ground plane and scrolls past with a parallax factor.
2. **Billboards** standing beyond the rails (discs, squares, triangles, diamonds), moving on their own;
   drawn into scenery pixels only, so they never cover the road.
3. **Clouds** drifting across the sky.
4. **Weather and lighting over the whole frame** (road and vehicles included, as CARLA's weather): a
   brightness and colour-tint lookup table (day, dusk, night, glare with a per-channel cast), fog that
   fades each pixel towards the fog colour with its depth, a sun glare (a bright blob anchored to the
   compass and a veil over the frame), rain streaks and sensor noise. ``road_overlays=False`` keeps them on
   the scenery only.

``"train"`` and ``"test"`` draw from disjoint video sources (the video module guarantees it) and from
disjoint parameter ranges (:data:`TRAIN_SPEC`, :data:`TEST_SPEC`; :func:`check_disjoint` proves it).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields
from typing import Any

import cv2
import numpy as np

__all__ = [
    "SPLITS",
    "TEST_SPEC",
    "TRAIN_SPEC",
    "DistractionSpec",
    "SceneryDistractor",
    "check_disjoint",
    "spec_for",
]

SPLITS = ("train", "test")

Range = tuple[float, float]


@dataclass(frozen=True)
class DistractionSpec:
    """Parameter ranges of one distraction split. Each episode draws its parameters uniformly from them.

    :param parallax: ground-video scroll speed as a fraction of the car's (1 = glued to the ground).
    :param video_speed: video frames advanced per agent step.
    :param shape_kinds: which billboard shapes may appear.
    :param shape_count: number of billboards (integers, both ends included).
    :param shape_radius: billboard radius [m].
    :param shape_speed: billboard speed of their own, m/s (random direction, mostly along the road).
    :param shape_hue: hue range of the shapes' colours, degrees on the HSV wheel.
    :param cloud_strength: brightness added by the densest cloud, 0..255.
    :param cloud_drift: cloud drift, panorama texels per step.
    :param lighting: named lighting modes, one drawn per episode.
    :param gain: overall brightness gain, per lighting mode (same keys as ``lighting``).
    :param colour_cast: largest per-channel deviation of the colour gains (a random cast up to this).
    :param noise_sigma: standard deviation of the Gaussian sensor noise, 0..255 units.
    :param rain_probability: chance that an episode has rain.
    :param rain_density: streaks per pixel of frame area.
    :param rain_length: streak length, pixels.
    :param rain_angle: streak angle from the vertical, degrees.
    :param fog_visibility: distance at which fog hides 63% of a pixel's colour (1 - 1/e) [m].
    :param glare: brightness of the sun glare at its centre, 0..255.
    """

    parallax: Range
    video_speed: tuple[int, int]
    shape_kinds: tuple[str, ...]
    shape_count: tuple[int, int]
    shape_radius: Range
    shape_speed: Range
    shape_hue: Range
    cloud_strength: Range
    cloud_drift: Range
    lighting: tuple[str, ...]
    gain: dict[str, Range]
    colour_cast: Range
    noise_sigma: Range
    rain_probability: float
    rain_density: Range
    rain_length: Range
    rain_angle: Range
    fog_visibility: Range
    glare: Range


#: Training distractions: day and dusk, light haze and drizzle, weak glare, warm discs and squares, slow textures.
TRAIN_SPEC = DistractionSpec(
    parallax=(0.25, 0.6),
    video_speed=(1, 1),
    shape_kinds=("disc", "square"),
    shape_count=(3, 6),
    shape_radius=(0.6, 1.25),
    shape_speed=(0.0, 3.0),
    shape_hue=(0.0, 60.0),
    cloud_strength=(20.0, 60.0),
    cloud_drift=(0.2, 0.8),
    lighting=("day", "dusk"),
    gain={"day": (0.9, 1.1), "dusk": (0.6, 0.8)},
    colour_cast=(0.0, 0.1),
    noise_sigma=(2.0, 6.0),
    rain_probability=0.4,
    rain_density=(0.002, 0.005),
    rain_length=(3.0, 6.0),
    rain_angle=(-10.0, 10.0),
    fog_visibility=(400.0, 900.0),
    glare=(0.0, 40.0),
)

#: Test distractions: night and glare, dense fog, strong sun glare, heavy slanted rain, cool triangles and
#: diamonds, fast textures.
TEST_SPEC = DistractionSpec(
    parallax=(0.75, 1.25),
    video_speed=(2, 2),
    shape_kinds=("triangle", "diamond"),
    shape_count=(7, 11),
    shape_radius=(1.4, 2.25),
    shape_speed=(4.0, 8.0),
    shape_hue=(150.0, 270.0),
    cloud_strength=(70.0, 120.0),
    cloud_drift=(1.0, 2.5),
    lighting=("night", "glare"),
    gain={"night": (0.35, 0.5), "glare": (1.25, 1.45)},
    colour_cast=(0.15, 0.3),
    noise_sigma=(9.0, 15.0),
    rain_probability=0.8,
    rain_density=(0.008, 0.015),
    rain_length=(8.0, 14.0),
    rain_angle=(15.0, 35.0),
    fog_visibility=(60.0, 150.0),
    glare=(90.0, 170.0),
)

#: Colour tint (R, G, B gains) of each lighting mode, on top of its brightness gain.
LIGHTING_TINT: dict[str, tuple[float, float, float]] = {
    "day": (1.0, 1.0, 1.0),
    "dusk": (1.15, 0.85, 0.65),
    "night": (0.7, 0.85, 1.3),
    "glare": (1.05, 1.05, 0.9),
}


def spec_for(split: str) -> DistractionSpec:
    """The parameter ranges of ``split`` (``"train"`` or ``"test"``)."""
    if split == "train":
        return TRAIN_SPEC
    if split == "test":
        return TEST_SPEC
    raise ValueError(
        f"Unknown distraction split {split!r}: use 'train', 'test' (disjoint), or None for no distractions."
    )


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return max(a[0], b[0]) <= min(a[1], b[1])


def check_disjoint(a: DistractionSpec = TRAIN_SPEC, b: DistractionSpec = TEST_SPEC) -> None:
    """Raise ``ValueError`` naming the first parameter whose ranges (or sets) of ``a`` and ``b`` overlap.

    ``rain_probability`` is a probability, not a range, and is not compared.
    """
    for f in fields(DistractionSpec):
        name = f.name
        va, vb = getattr(a, name), getattr(b, name)
        if name == "rain_probability":
            continue
        if name == "gain":
            for ka, ra in va.items():
                for kb, rb in vb.items():
                    if _overlap(ra, rb):
                        raise ValueError(f"gain ranges overlap: {ka} {ra} and {kb} {rb}")
            continue
        if isinstance(va[0], str):
            common = set(va) & set(vb)
            if common:
                raise ValueError(f"{name} shares {sorted(common)}")
        elif _overlap(va, vb):
            raise ValueError(f"{name} ranges overlap: {va} and {vb}")


# --------------------------------------------------------------------------------------------------------------
# Tiling helpers: copy a window of an infinitely (mirror-)tiled texture with at most a few slice copies.
# --------------------------------------------------------------------------------------------------------------


def _segments(offset: int, length: int, size: int, mirror: bool) -> list[tuple[int, int, slice]]:
    """Cover ``[offset, offset + length)`` of the infinite tiling of an axis of ``size`` texels.

    :return: ``(dst_start, dst_stop, src_slice)`` triples; with ``mirror`` every other tile is reversed, so the
        tiling has no seams.
    """
    out: list[tuple[int, int, slice]] = []
    period = 2 * size if mirror else size
    pos, g = 0, offset
    while pos < length:
        m = g % period
        if m < size:
            n = min(size - m, length - pos)
            src = slice(m, m + n)
        else:  # reversed tile: texel index 2*size-1-m, decreasing
            k = 2 * size - 1 - m
            n = min(k + 1, length - pos)
            stop = k - n
            src = slice(k, stop if stop >= 0 else None, -1)
        out.append((pos, pos + n, src))
        pos += n
        g += n
    return out


def blit_tiled(dst: np.ndarray, tex: np.ndarray, oy: int, ox: int, mirror: bool = True) -> None:
    """Fill ``dst`` (h, w, ...) with the window at (``oy``, ``ox``) of the infinite tiling of ``tex``.

    :param mirror: mirror every other tile (seamless for any image); ``False`` repeats the texture (for
        textures that are periodic already).
    """
    h, w = dst.shape[:2]
    rows = _segments(int(oy), h, tex.shape[0], mirror)
    cols = _segments(int(ox), w, tex.shape[1], mirror)
    for r0, r1, rs in rows:
        for c0, c1, cs in cols:
            dst[r0:r1, c0:c1] = tex[rs, cs]


def periodic_noise(rng: np.random.Generator, shape: tuple[int, int], cutoff: float) -> np.ndarray:
    """Smooth periodic noise in [0, 1]: white noise low-passed in Fourier space (so it tiles seamlessly).

    :param cutoff: Gaussian low-pass width, in cycles per texture (larger: finer detail).
    """
    h, w = shape
    fy = np.fft.fftfreq(h)[:, None] * h
    fx = np.fft.rfftfreq(w)[None, :] * w
    spectrum = np.fft.rfft2(rng.standard_normal((h, w)))
    spectrum *= np.exp(-(fx**2 + fy**2) / (2.0 * cutoff**2))
    field = np.fft.irfft2(spectrum, s=(h, w))
    field -= field.min()
    peak = field.max()
    return (field / peak if peak > 0 else field).astype(np.float32)


def _hsv_to_rgb(hue_deg: float, sat: float, val: float) -> tuple[int, int, int]:
    hsv = np.array([[[hue_deg / 2.0, sat * 255.0, val * 255.0]]], dtype=np.float32).astype(np.uint8)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0]
    return int(rgb[0]), int(rgb[1]), int(rgb[2])


def periodic_lines(
    shape: tuple[int, int], starts: np.ndarray, direction: np.ndarray, length: float, values: np.ndarray
) -> np.ndarray:
    """Draw straight streaks on a periodic (seamlessly tiling) uint8 image.

    The streaks are drawn once on a canvas padded by their length, and the pads are folded back onto the
    opposite sides (maximum), which is what drawing them on a torus gives.

    :param shape: (height, width) of the image; the streak length must not exceed either.
    :param starts: (n, 2) start points (x, y) in pixels, inside the image.
    :param direction: unit (dx, dy) of every streak.
    :param length: streak length in pixels.
    :param values: (n,) brightness of each streak.
    """
    h, w = shape
    pad = int(np.ceil(length)) + 2
    if pad > min(h, w):
        raise ValueError(f"streak length {length} is too long for a {h}x{w} periodic image")
    canvas = np.zeros((h + 2 * pad, w + 2 * pad), dtype=np.uint8)
    p0 = np.rint(starts + pad).astype(np.int64)
    p1 = np.rint(starts + pad + direction * length).astype(np.int64)
    for a, b, v in zip(p0, p1, values, strict=True):
        cv2.line(canvas, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), int(v), 1, lineType=cv2.LINE_8)
    rows = canvas[pad : pad + h].copy()
    np.maximum(rows[h - pad : h], canvas[:pad], out=rows[h - pad : h])
    np.maximum(rows[:pad], canvas[pad + h :], out=rows[:pad])
    out = rows[:, pad : pad + w].copy()
    np.maximum(out[:, w - pad : w], rows[:, :pad], out=out[:, w - pad : w])
    np.maximum(out[:, :pad], rows[:, pad + w :], out=out[:, :pad])
    return out


@dataclass
class _Shape:
    kind: str
    colour: tuple[int, int, int]
    radius: float  # [m]
    x: float  # world x [m]
    y: float  # world y [m]
    z: float  # height of the centre [m]
    vx: float  # own velocity [m/s]
    vy: float
    angle: float  # orientation [rad]
    spin: float  # [rad/step]


class SceneryDistractor:
    """Composes the distractions of one split into rendered frames, in place.

    :param split: ``"train"`` or ``"test"``.
    :param camera: the environment's :class:`envs.driving_camera.RoofCameras` (frame size, rays, projection).
    :param dt: seconds per agent step (billboard motion).
    :param davis_dir: DAVIS 2017 root, or ``None`` for ``$DAVIS_DIR`` / the offline videos.
    :param num_videos: use the first ``num_videos`` sequences of the split (``None``: all).
    :param video_set: the offline set without DAVIS (``"footage"`` or ``"photos"``).
    :param road_overlays: lighting and weather over the whole frame (default) or the scenery only.
    :param spec: override the split's parameter ranges (default :func:`spec_for`).
    """

    #: Texels of the ground texture per metre, and of the sky panorama per radian.
    GROUND_TEXELS_PER_M = 6.0
    SKY_TEXELS_PER_RAD = 160.0
    #: Fog depth given to the sky and anything farther [m] (the sky keeps its video under light haze).
    SKY_HAZE_M = 60.0

    def __init__(
        self,
        split: str,
        camera,
        dt: float,
        davis_dir: str | os.PathLike | None = None,
        num_videos: int | None = None,
        video_set: str = "footage",
        road_overlays: bool = True,
        spec: DistractionSpec | None = None,
    ) -> None:
        self.split = split
        self.spec = spec if spec is not None else spec_for(split)
        self.camera = camera
        self.height, self.width = int(camera.height), int(camera.width)
        self.dt = float(dt)
        self.road_overlays = bool(road_overlays)
        from envs.videos import load_videos  # deferred: decoding the videos is only needed with distractions

        self.videos = load_videos(split, davis_dir=davis_dir, num_videos=num_videos, video_set=video_set)
        if not self.videos:
            raise ValueError(f"No {split!r} videos were found: check davis_dir / num_videos.")
        h, w = self.height, self.width
        self._horizon = int(math.ceil(camera.cy))
        self._canvas = np.empty((h, w, 3), dtype=np.uint8)
        self._cloud_tex = np.zeros((max(32, self._horizon), 512, 3), dtype=np.uint8)
        self._rain_win = np.empty((h, w, 3), dtype=np.uint8)
        self._rain_tex = np.zeros((h, w, 3), dtype=np.uint8)
        self._fog_mix = np.empty((h, w), np.float32)
        self._work = np.empty((h, w, 3), np.float32)
        self._glare_base = np.empty((h, w), np.float32)
        rows = np.arange(h)[:, None] + 0.5
        self._elevation = np.arctan((camera.cy - rows) / camera.focal) * np.ones((1, w))
        # Sensor noise: a fixed pool of unit Gaussian frames, rescaled per episode (cycled through per step).
        self._unit_noise = np.random.default_rng(0).standard_normal((4, h, w, 3), dtype=np.float32)
        self._noise_pos = np.empty(self._unit_noise.shape, dtype=np.uint8)
        self._noise_neg = np.empty(self._unit_noise.shape, dtype=np.uint8)
        self._noise_phase = 0
        self._lut = np.arange(256, dtype=np.uint8).reshape(256, 1, 1).repeat(3, axis=2)
        self._shapes: list[_Shape] = []
        self.params: dict[str, Any] = {}
        self._t = 0

    # ----------------------------------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, rails: tuple[float, float]) -> None:
        """Draw this episode's distraction parameters.

        :param rng: the distraction random generator (never the simulation's).
        :param rails: world y of the road's outer limits: billboards stand beyond them.
        """
        s = self.spec
        u = rng.uniform
        self._t = 0
        self._video = int(rng.integers(len(self.videos)))
        n_frames = self.videos[self._video].shape[0]
        self._frame0 = int(rng.integers(n_frames))
        self._video_speed = int(rng.integers(s.video_speed[0], s.video_speed[1] + 1))
        self._parallax = float(u(*s.parallax))
        self._tex_offset = (int(rng.integers(0, 4096)), int(rng.integers(0, 4096)))
        self._rail_lo, self._rail_hi = rails
        self._origin_x: float | None = None

        count = int(rng.integers(s.shape_count[0], s.shape_count[1] + 1))
        self._shape_count = count
        self._shapes = []

        mode = str(rng.choice(np.array(s.lighting)))
        strength = float(u(*s.cloud_strength))
        field = periodic_noise(rng, self._cloud_tex.shape[:2], cutoff=float(u(3.0, 6.0)))
        threshold = float(u(0.35, 0.55))
        patches = np.clip((field - threshold) / (1.0 - threshold), 0.0, 1.0)
        tint = np.array(LIGHTING_TINT[mode], dtype=np.float32)
        self._cloud_tex[:] = np.clip(patches[..., None] * strength * tint, 0, 255).astype(np.uint8)
        self._cloud_drift = float(u(*s.cloud_drift)) * (1.0 if rng.random() < 0.5 else -1.0)

        # Lighting LUT: gain x tint x random colour cast, and a gamma that darkens dusk/night shadows.
        gain = float(u(*s.gain[mode]))
        cast = rng.uniform(-1.0, 1.0, size=3)
        cast *= float(u(*s.colour_cast)) / max(np.abs(cast).max(), 1e-6)
        channel_gain = gain * tint * (1.0 + cast)
        gamma = 1.0 / gain**0.5 if gain < 1.0 else 1.0
        x = np.arange(256, dtype=np.float64) / 255.0
        lut = 255.0 * (x[:, None] ** gamma) * channel_gain[None, :]
        self._lut = np.clip(np.rint(lut), 0, 255).astype(np.uint8).reshape(256, 1, 3)

        # Fog (colour follows the lighting) and sun glare (a compass direction low over the horizon).
        self._visibility = float(u(*s.fog_visibility))
        self._fog_colour = np.clip(np.array([200.0, 205.0, 212.0]) * tint * min(gain, 1.0), 0, 255).astype(np.float32)
        self._glare = float(u(*s.glare))
        self._sun_azimuth = float(u(-np.pi, np.pi))
        self._sun_elevation = float(u(0.05, 0.35))

        # Weather.
        sigma = float(u(*s.noise_sigma))
        scaled = self._unit_noise * sigma
        self._noise_pos[:] = np.clip(scaled, 0, 255)
        self._noise_neg[:] = np.clip(-scaled, 0, 255)
        self._noise_phase = int(rng.integers(self._unit_noise.shape[0]))
        self._rain = bool(rng.random() < s.rain_probability)
        self._rain_tex[:] = 0
        rain_angle = float(u(*s.rain_angle))
        rain_length = float(u(*s.rain_length))
        if self._rain:
            h, w = self._rain_tex.shape[:2]
            n = int(round(float(u(*s.rain_density)) * h * w))
            direction = np.array([np.sin(np.deg2rad(rain_angle)), np.cos(np.deg2rad(rain_angle))])
            starts = rng.uniform((0.0, 0.0), (w, h), size=(n, 2))
            layer = periodic_lines((h, w), starts, direction, rain_length, rng.integers(60, 140, size=n))
            self._rain_tex[:] = layer[..., None]
        fall = rain_length * 1.5  # pixels per step
        self._rain_velocity = (fall * np.cos(np.deg2rad(rain_angle)), fall * np.sin(np.deg2rad(rain_angle)))

        self.params = {
            "split": self.split,
            "video": self._video,
            "parallax": self._parallax,
            "video_speed": self._video_speed,
            "shapes": count,
            "lighting": mode,
            "gain": gain,
            "colour_gain": tuple(float(g) for g in channel_gain),
            "cloud_strength": strength,
            "noise_sigma": sigma,
            "rain": self._rain,
            "rain_angle": rain_angle,
            "fog_visibility": self._visibility,
            "glare": self._glare,
        }

    #: What :meth:`reset` draws that does not depend on the frame size (copied as is by :meth:`follow`).
    _EPISODE_STATE = (
        "_video", "_frame0", "_video_speed", "_parallax", "_tex_offset", "_rail_lo", "_rail_hi", "_shape_count", "_cloud_drift", "_lut", "_visibility", "_fog_colour", "_glare", "_sun_azimuth",
        "_sun_elevation", "_noise_phase", "_rain", "params",
    )  # fmt: skip

    def follow(self, other: SceneryDistractor) -> None:
        """Take ``other``'s episode (what its :meth:`reset` drew) at this distractor's frame size: the same video,
        lighting, fog, glare and billboards; the cloud texture shared; the rain and sensor-noise patterns resized
        from ``other``'s (nearest neighbour). A larger view of the scene the agent sees (``render_size``)."""
        for name in self._EPISODE_STATE:
            setattr(self, name, getattr(other, name))
        self._cloud_tex = other._cloud_tex  # sampled by row fraction above the horizon: any frame size
        size = (self.width, self.height)
        self._rain_tex[:] = cv2.resize(other._rain_tex, size, interpolation=cv2.INTER_NEAREST)
        scale = (self.width / other.width, self.height / other.height)
        self._rain_velocity = (other._rain_velocity[0] * scale[0], other._rain_velocity[1] * scale[1])
        for k in range(self._noise_pos.shape[0]):
            self._noise_pos[k] = cv2.resize(other._noise_pos[k], size, interpolation=cv2.INTER_NEAREST)
            self._noise_neg[k] = cv2.resize(other._noise_neg[k], size, interpolation=cv2.INTER_NEAREST)

    def step_state(self) -> tuple[int, float | None, list[_Shape]]:
        """What :meth:`apply` changes (time, the first pose's x, the billboards), to give a follower the same."""
        return self._t, self._origin_x, [_Shape(**vars(shape)) for shape in self._shapes]

    def set_step_state(self, state: tuple[int, float | None, list[_Shape]]) -> None:
        """Set what :meth:`step_state` returned (the billboards copied, so the follower never moves the leader's)."""
        self._t, self._origin_x = state[0], state[1]
        self._shapes = [_Shape(**vars(shape)) for shape in state[2]]

    def _new_shape(self, rng: np.random.Generator, car_x: float, anywhere: bool) -> _Shape:
        s = self.spec
        radius = float(rng.uniform(*s.shape_radius))
        band = float(rng.uniform(radius + 1.0, radius + 25.0))
        y = self._rail_lo - band if rng.random() < 0.5 else self._rail_hi + band
        x = car_x + (rng.uniform(5.0, 150.0) if anywhere else rng.uniform(120.0, 220.0))
        speed = float(rng.uniform(*s.shape_speed))
        heading = rng.uniform(0.0, 2 * np.pi)
        hue = float(rng.uniform(*s.shape_hue)) % 360.0
        colour = _hsv_to_rgb(hue, float(rng.uniform(0.6, 1.0)), float(rng.uniform(0.6, 1.0)))
        return _Shape(
            kind=str(rng.choice(np.array(s.shape_kinds))),
            colour=colour,
            radius=radius,
            x=x,
            y=y,
            z=float(rng.uniform(radius, radius + 4.0)),
            vx=speed * np.cos(heading),
            vy=speed * np.sin(heading) * 0.3,
            angle=float(rng.uniform(0.0, 2 * np.pi)),
            spin=float(rng.uniform(-0.1, 0.1)),
        )

    # ----------------------------------------------------------------------------------------------------------
    def apply(
        self,
        frame: np.ndarray,
        labels: np.ndarray,
        depth: np.ndarray,
        pose: tuple[float, float, float],
        rng: np.random.Generator,
    ) -> None:
        """Compose this step's distractions into ``frame`` (H, W, 3) uint8, in place, and advance time.

        :param frame: the clean render (changed in place).
        :param labels: what each pixel shows (:data:`envs.driving_camera.LABELS`); only sky and ground
            pixels receive the scenery layers.
        :param depth: distance of each pixel's surface [m] (infinite for the sky), for the fog.
        :param pose: the car's (x, y, heading).
        :param rng: the distraction random generator (billboards that fall behind respawn ahead).
        """
        from envs.driving_camera import LABELS

        cam = self.camera
        canvas = self._canvas
        heading = pose[2]
        if self._origin_x is None:
            self._origin_x = pose[0]
            self._shapes = [self._new_shape(rng, pose[0], anywhere=True) for _ in range(self._shape_count)]

        # 1. Video frame (one or more frames per step, bouncing).
        video = self.videos[self._video]
        n = video.shape[0]
        i = self._frame0 + self._t * self._video_speed
        period = max(2 * (n - 1), 1)
        i %= period
        if i >= n:
            i = period - i
        tex = video[i]
        th, tw = tex.shape[:2]
        # Sky: a compass-anchored panorama, mirror-tiled; rows stretched over the part above the horizon.
        horizon = self._horizon
        columns = (cam.azimuth + heading) * self.SKY_TEXELS_PER_RAD + self._tex_offset[1]
        cols = _mirror(np.floor(columns).astype(np.int64), tw)
        rows = np.minimum((np.arange(horizon) * th) // max(horizon, 1), th - 1)
        canvas[:horizon] = tex[rows[:, None], cols[None, :]]
        # Ground beyond the road: the texture laid on the ground plane, scrolling with the parallax factor.
        points = cam.pixel_ground_points(pose)
        k = self.GROUND_TEXELS_PER_M
        gx = _mirror(
            np.floor((points[:, 0] - self._origin_x) * k * self._parallax).astype(np.int64) + self._tex_offset[1], tw
        )
        gy = _mirror(np.floor(points[:, 1] * k).astype(np.int64) + self._tex_offset[0], th)
        canvas.reshape(-1, 3)[cam.ground_pixels] = tex[gy, gx]

        # 2. Billboards beyond the rails, projected into the cameras.
        for idx, shape in enumerate(self._shapes):
            shape.x += shape.vx * self.dt
            shape.y += shape.vy * self.dt
            shape.angle += shape.spin
            if self._rail_lo - shape.radius - 0.5 < shape.y < self._rail_hi + shape.radius + 0.5:
                shape.vy = -shape.vy  # keep off the road
                shape.y += 2 * shape.vy * self.dt
            if shape.x < pose[0] - 5.0 or shape.x > pose[0] + 400.0:
                shape = self._shapes[idx] = self._new_shape(rng, pose[0], anywhere=False)
            for _, u, v, dist in cam.project(pose, (shape.x, shape.y, shape.z)):
                self._draw_shape(canvas, shape, u, v, cam.focal * shape.radius / dist)

        # 3. Clouds drifting across the sky.
        cloud_cols = _wrap(
            np.floor(columns * 0.5 + self._t * self._cloud_drift).astype(np.int64), self._cloud_tex.shape[1]
        )
        cloud_rows = np.minimum(
            (np.arange(horizon) * self._cloud_tex.shape[0]) // max(horizon, 1), self._cloud_tex.shape[0] - 1
        )
        cv2.add(canvas[:horizon], self._cloud_tex[cloud_rows[:, None], cloud_cols[None, :]], dst=canvas[:horizon])

        scenery = (labels == LABELS["sky"]) | (labels == LABELS["ground"])
        np.copyto(frame, canvas, where=scenery[:, :, None])
        # 4. Weather and lighting.
        if self.road_overlays:
            self._photometric(frame, depth, heading, None)
        else:
            self._photometric(frame, depth, heading, scenery)
        self._t += 1

    def _photometric(self, img: np.ndarray, depth: np.ndarray, heading: float, only: np.ndarray | None) -> None:
        """Lighting LUT, fog by depth, sun glare, rain and sensor noise, in place (``only``: a pixel mask)."""
        target = img if only is None else img.copy()
        cv2.LUT(target, self._lut, dst=target)
        # Fog: mix = 1 - exp(-depth / visibility); the sky (infinite depth) gets the haze of SKY_HAZE_M metres.
        np.minimum(depth, self.SKY_HAZE_M, out=self._fog_mix)
        np.multiply(self._fog_mix, -1.0 / self._visibility, out=self._fog_mix)
        np.exp(self._fog_mix, out=self._fog_mix)
        mix = 1.0 - self._fog_mix
        work = self._work
        work[:] = target
        work += mix[..., None] * (self._fog_colour[None, None, :] - work)
        if self._glare > 0.0:
            # A blob around the sun's direction (it turns with the heading) plus a veil over the frame.
            d_az = np.angle(np.exp(1j * (self.camera.azimuth + heading - self._sun_azimuth)))
            dist2 = d_az[None, :] ** 2 + (self._elevation - self._sun_elevation) ** 2
            work += (self._glare * (np.exp(-dist2 / 0.02) + 0.25))[..., None]
        np.clip(work, 0, 255, out=work)
        target[:] = work
        t = self._t
        if self._rain:
            blit_tiled(
                self._rain_win,
                self._rain_tex,
                int(-t * self._rain_velocity[0]),
                int(-t * self._rain_velocity[1]),
                mirror=False,
            )
            cv2.add(target, self._rain_win, dst=target)
        k = (t + self._noise_phase) % self._noise_pos.shape[0]
        cv2.add(target, self._noise_pos[k], dst=target)
        cv2.subtract(target, self._noise_neg[k], dst=target)
        if only is not None:
            np.copyto(img, target, where=only[:, :, None])

    @staticmethod
    def _draw_shape(canvas: np.ndarray, shape: _Shape, cx: float, cy: float, r: float) -> None:
        if r < 0.5 or cx < -2 * r or cy < -2 * r or cx > canvas.shape[1] + 2 * r or cy > canvas.shape[0] + 2 * r:
            return
        if shape.kind == "disc":
            cv2.circle(canvas, (int(round(cx)), int(round(cy))), max(1, int(round(r))), shape.colour, -1)
            return
        corners = {"square": 4, "diamond": 4, "triangle": 3}[shape.kind]
        start = shape.angle + (np.pi / 4 if shape.kind == "square" else 0.0)
        theta = start + np.arange(corners) * (2 * np.pi / corners)
        stretch = np.array([1.0, 1.6]) if shape.kind == "diamond" else np.array([1.0, 1.0])
        pts = np.stack([cx + r * np.cos(theta) * stretch[0], cy + r * np.sin(theta) * stretch[1]], axis=1)
        cv2.fillConvexPoly(canvas, np.rint(pts).astype(np.int32), shape.colour)


def _mirror(index: np.ndarray, size: int) -> np.ndarray:
    """Mirror-tiled texel index (seamless for any image)."""
    m = np.mod(index, 2 * size)
    return np.where(m < size, m, 2 * size - 1 - m)


def _wrap(index: np.ndarray, size: int) -> np.ndarray:
    return np.mod(index, size)
