"""Task-irrelevant visual distractions for :class:`envs.driving.DrivingDistractedEnv`.

Every distraction is pixel compositing on an already rendered frame: nothing here reads or changes the
simulation, so the dynamics are the same with ``distractions=None``, ``"train"`` or ``"test"``. By default
the distractions replace only the *scenery* pixels (everything that is neither road, shoulder, rail,
marking, vehicle nor obstacle); the road and every vehicle keep exactly the pixels of the clean render.

Layers, composed in this order into a scenery canvas (one per environment, allocated once):

1. **Natural texture**: a sequence from :func:`envs.videos.load_videos` (the DistractingDMC sets: offline
   videos and panned photographs, or DAVIS 2017), one frame per agent step, bouncing at the ends. The
   texture is mirror-tiled and anchored to the world with a parallax factor, so it scrolls past as the car
   drives.
2. **Decorative shapes** off the road (discs, squares, triangles, diamonds) that move on their own.
3. **Clouds**: a periodic smooth-noise layer drifting across the frame (added light).
4. **Lighting and colour shift**: a per-episode lookup table (day, dusk, night, glare, with a per-channel
   colour cast).
5. **Weather**: rain streaks falling across the frame and per-pixel sensor noise.

``"train"`` and ``"test"`` draw from disjoint video sources (the video module guarantees it) and from
disjoint parameter ranges (:data:`TRAIN_SPEC`, :data:`TEST_SPEC`; :func:`check_disjoint` proves it).
With ``road_overlays=True`` layers 4 and 5 cover the whole frame (road included) instead of the scenery
only: harder, still dynamics-free.
"""

from __future__ import annotations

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

    :param parallax: texture scroll speed as a fraction of the world speed (1 = glued to the ground).
    :param video_speed: texture frames advanced per agent step.
    :param shape_kinds: which decorative shapes may appear.
    :param shape_count: number of shapes (integers, both ends included).
    :param shape_radius: shape size, pixels.
    :param shape_speed: shape speed of their own, m/s (random direction).
    :param shape_hue: hue range of the shapes' colours, degrees on the HSV wheel.
    :param cloud_strength: brightness added by the densest cloud, 0..255.
    :param cloud_drift: cloud drift, pixels per step.
    :param lighting: named lighting modes, one drawn per episode.
    :param gain: overall brightness gain, per lighting mode (same keys as ``lighting``).
    :param colour_cast: largest per-channel deviation of the colour gains (a random cast up to this).
    :param noise_sigma: standard deviation of the Gaussian sensor noise, 0..255 units.
    :param rain_probability: chance that an episode has rain.
    :param rain_density: streaks per pixel of frame area.
    :param rain_length: streak length, pixels.
    :param rain_angle: streak angle from the vertical, degrees.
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


#: Training distractions: day and dusk, light drizzle, warm discs and squares, slow textures.
TRAIN_SPEC = DistractionSpec(
    parallax=(0.25, 0.6),
    video_speed=(1, 1),
    shape_kinds=("disc", "square"),
    shape_count=(3, 6),
    shape_radius=(2.5, 5.0),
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
)

#: Test distractions: night and glare, heavy slanted rain, cool triangles and diamonds, fast textures.
TEST_SPEC = DistractionSpec(
    parallax=(0.75, 1.25),
    video_speed=(2, 2),
    shape_kinds=("triangle", "diamond"),
    shape_count=(7, 11),
    shape_radius=(5.5, 9.0),
    shape_speed=(4.0, 8.0),
    shape_hue=(150.0, 270.0),
    cloud_strength=(70.0, 120.0),
    cloud_drift=(1.0, 2.5),
    lighting=("night", "glare"),
    gain={"night": (0.25, 0.45), "glare": (1.25, 1.45)},
    colour_cast=(0.15, 0.3),
    noise_sigma=(9.0, 15.0),
    rain_probability=0.8,
    rain_density=(0.008, 0.015),
    rain_length=(8.0, 14.0),
    rain_angle=(15.0, 35.0),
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
    radius: float
    x: float  # world x [m]
    y: float  # world y [m]
    vx: float  # own velocity [m/s]
    vy: float
    angle: float  # orientation [rad]
    spin: float  # [rad/step]


class SceneryDistractor:
    """Composes the distractions of one split into rendered frames, in place.

    :param split: ``"train"`` or ``"test"``.
    :param height: frame height in pixels.
    :param width: frame width in pixels.
    :param scaling: pixels per metre of the top-down view (the world anchoring of textures and shapes).
    :param dt: seconds per agent step (shape motion).
    :param davis_dir: DAVIS 2017 root, or ``None`` for ``$DAVIS_DIR`` / the offline default videos.
    :param num_videos: use the first ``num_videos`` sequences of the split (``None``: all).
    :param road_overlays: apply lighting and weather to the whole frame, not only the scenery.
    :param spec: override the split's parameter ranges (default :func:`spec_for`).
    """

    def __init__(
        self,
        split: str,
        height: int,
        width: int,
        scaling: float,
        dt: float,
        davis_dir: str | os.PathLike | None = None,
        num_videos: int | None = None,
        road_overlays: bool = False,
        spec: DistractionSpec | None = None,
    ) -> None:
        self.split = split
        self.spec = spec if spec is not None else spec_for(split)
        self.height, self.width = int(height), int(width)
        self.scaling = float(scaling)
        self.dt = float(dt)
        self.road_overlays = bool(road_overlays)
        from envs.videos import load_videos  # deferred: decoding the videos is only needed with distractions

        self.videos = load_videos(split, davis_dir=davis_dir, num_videos=num_videos)
        if not self.videos:
            raise ValueError(f"No {split!r} videos were found: check davis_dir / num_videos.")
        h, w = self.height, self.width
        # Buffers allocated once.
        self._canvas = np.empty((h, w, 3), dtype=np.uint8)
        self._cloud_win = np.empty((h, w, 3), dtype=np.uint8)
        self._rain_win = np.empty((h, w, 3), dtype=np.uint8)
        self._cloud_tex = np.zeros((max(64, 2 * h), max(128, 2 * w), 3), dtype=np.uint8)
        self._rain_tex = np.zeros((h, w, 3), dtype=np.uint8)
        # Sensor noise: a fixed pool of unit Gaussian frames, rescaled per episode (cycled through per step).
        self._unit_noise = np.random.default_rng(0).standard_normal((4, h, w, 3), dtype=np.float32)
        self._noise_scaled = np.empty_like(self._unit_noise)
        self._noise_tmp = np.empty_like(self._unit_noise)
        self._noise_pos = np.empty(self._unit_noise.shape, dtype=np.uint8)
        self._noise_neg = np.empty(self._unit_noise.shape, dtype=np.uint8)
        self._noise_phase = 0
        self._lut = np.arange(256, dtype=np.uint8).reshape(256, 1, 1).repeat(3, axis=2)
        self._shapes: list[_Shape] = []
        self.params: dict[str, Any] = {}
        self._t = 0

    # ----------------------------------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, scenery_bands: tuple[float, float], camera_x: float) -> None:
        """Draw this episode's distraction parameters.

        :param rng: the distraction random generator (never the simulation's).
        :param scenery_bands: world y of the road's outer limits (the rails): shapes live beyond them.
        :param camera_x: world x of the left edge of the view at reset [m] (shapes spawn in view).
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
        self._rail_lo, self._rail_hi = scenery_bands

        # Shapes.
        count = int(rng.integers(s.shape_count[0], s.shape_count[1] + 1))
        self._shapes = [self._new_shape(rng, camera_x, anywhere=True) for _ in range(count)]

        # Clouds: periodic smooth noise, thresholded into patches, premultiplied by strength and tint.
        mode = str(rng.choice(np.array(s.lighting)))
        strength = float(u(*s.cloud_strength))
        field = periodic_noise(rng, self._cloud_tex.shape[:2], cutoff=float(u(3.0, 6.0)))
        threshold = float(u(0.35, 0.55))
        patches = np.clip((field - threshold) / (1.0 - threshold), 0.0, 1.0)
        tint = np.array(LIGHTING_TINT[mode], dtype=np.float32)
        self._cloud_tex[:] = np.clip(patches[..., None] * strength * tint, 0, 255).astype(np.uint8)
        angle = u(0.0, 2 * np.pi)
        drift = float(u(*s.cloud_drift))
        self._cloud_velocity = (drift * np.sin(angle), drift * np.cos(angle))

        # Lighting LUT: gain x tint x random colour cast, and a gamma that darkens dusk/night shadows.
        gain = float(u(*s.gain[mode]))
        cast = rng.uniform(-1.0, 1.0, size=3)
        cast *= float(u(*s.colour_cast)) / max(np.abs(cast).max(), 1e-6)
        channel_gain = gain * tint * (1.0 + cast)
        gamma = 1.0 / gain**0.5 if gain < 1.0 else 1.0
        x = np.arange(256, dtype=np.float64) / 255.0
        lut = 255.0 * (x[:, None] ** gamma) * channel_gain[None, :]
        self._lut = np.clip(np.rint(lut), 0, 255).astype(np.uint8).reshape(256, 1, 3)

        # Weather.
        sigma = float(u(*s.noise_sigma))
        np.multiply(self._unit_noise, sigma, out=self._noise_scaled)
        np.clip(self._noise_scaled, 0, 255, out=self._noise_tmp)
        self._noise_pos[:] = self._noise_tmp
        np.negative(self._noise_scaled, out=self._noise_scaled)
        np.clip(self._noise_scaled, 0, 255, out=self._noise_tmp)
        self._noise_neg[:] = self._noise_tmp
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
        }

    def _new_shape(self, rng: np.random.Generator, camera_x: float, anywhere: bool) -> _Shape:
        s = self.spec
        view_w = self.width / self.scaling
        radius = float(rng.uniform(*s.shape_radius))
        margin = radius / self.scaling + 0.5
        band = float(rng.uniform(margin, margin + 12.0))
        y = self._rail_lo - band if rng.random() < 0.5 else self._rail_hi + band
        x = camera_x + (rng.uniform(0.0, view_w) if anywhere else view_w + rng.uniform(1.0, 20.0))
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
            vx=speed * np.cos(heading),
            vy=speed * np.sin(heading) * 0.3,
            angle=float(rng.uniform(0.0, 2 * np.pi)),
            spin=float(rng.uniform(-0.1, 0.1)),
        )

    # ----------------------------------------------------------------------------------------------------------
    def apply(
        self, frame: np.ndarray, scenery: np.ndarray, origin: tuple[float, float], rng: np.random.Generator
    ) -> None:
        """Compose this step's distractions into ``frame`` (H, W, 3) uint8, in place, and advance time.

        :param frame: the clean render (changed in place).
        :param scenery: (H, W) bool, True where the clean render shows scenery (the only pixels replaced,
            unless ``road_overlays``).
        :param origin: world (x, y) of the view's top-left corner [m].
        :param rng: the distraction random generator (shapes that leave the view respawn ahead).
        """
        canvas = self._canvas
        sc = self.scaling
        ox_px, oy_px = origin[0] * sc, origin[1] * sc

        # 1. Natural texture, world-anchored with parallax, one (or more) frames per step, bouncing.
        video = self.videos[self._video]
        n = video.shape[0]
        i = self._frame0 + self._t * self._video_speed
        period = max(2 * (n - 1), 1)
        i %= period
        if i >= n:
            i = period - i
        blit_tiled(
            canvas,
            video[i],
            int(np.floor(oy_px * self._parallax)) + self._tex_offset[0],
            int(np.floor(ox_px * self._parallax)) + self._tex_offset[1],
            mirror=True,
        )

        # 2. Decorative shapes (world-anchored plus their own motion).
        view_w = self.width / sc
        for k, shape in enumerate(self._shapes):
            shape.x += shape.vx * self.dt
            shape.y += shape.vy * self.dt
            shape.angle += shape.spin
            margin = shape.radius / sc + 0.5
            if shape.y > self._rail_lo - margin and shape.y < self._rail_hi + margin:
                shape.vy = -shape.vy  # keep off the road
                shape.y += 2 * shape.vy * self.dt
            if shape.x < origin[0] - 20.0 or shape.x > origin[0] + view_w + 40.0:
                shape = self._shapes[k] = self._new_shape(rng, origin[0], anywhere=False)
            self._draw_shape(canvas, shape, (shape.x - origin[0]) * sc, (shape.y - origin[1]) * sc)

        # 3. Clouds drifting over the ground.
        t = self._t
        blit_tiled(
            self._cloud_win,
            self._cloud_tex,
            int(oy_px + t * self._cloud_velocity[0]),
            int(ox_px + t * self._cloud_velocity[1]),
            mirror=False,
        )
        cv2.add(canvas, self._cloud_win, dst=canvas)

        where = scenery[:, :, None]  # a broadcast view, no copy
        if self.road_overlays:
            np.copyto(frame, canvas, where=where)
            self._photometric(frame)
        else:
            self._photometric(canvas)
            np.copyto(frame, canvas, where=where)
        self._t += 1

    def _photometric(self, img: np.ndarray) -> None:
        """Lighting LUT, then rain and sensor noise, in place."""
        cv2.LUT(img, self._lut, dst=img)
        t = self._t
        if self._rain:
            blit_tiled(
                self._rain_win,
                self._rain_tex,
                int(-t * self._rain_velocity[0]),
                int(-t * self._rain_velocity[1]),
                mirror=False,
            )
            cv2.add(img, self._rain_win, dst=img)
        k = (t + self._noise_phase) % self._noise_pos.shape[0]
        cv2.add(img, self._noise_pos[k], dst=img)
        cv2.subtract(img, self._noise_neg[k], dst=img)

    @staticmethod
    def _draw_shape(canvas: np.ndarray, shape: _Shape, cx: float, cy: float) -> None:
        r = shape.radius
        if cx < -2 * r or cy < -2 * r or cx > canvas.shape[1] + 2 * r or cy > canvas.shape[0] + 2 * r:
            return
        if shape.kind == "disc":
            cv2.circle(canvas, (int(round(cx)), int(round(cy))), int(round(r)), shape.colour, -1)
            return
        corners = {"square": 4, "diamond": 4, "triangle": 3}[shape.kind]
        start = shape.angle + (np.pi / 4 if shape.kind == "square" else 0.0)
        theta = start + np.arange(corners) * (2 * np.pi / corners)
        stretch = np.array([1.0, 1.6]) if shape.kind == "diamond" else np.array([1.0, 1.0])
        pts = np.stack([cx + r * np.cos(theta) * stretch[0], cy + r * np.sin(theta) * stretch[1]], axis=1)
        cv2.fillConvexPoly(canvas, np.rint(pts).astype(np.int32), shape.colour)
