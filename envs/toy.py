"""PixelPointMass: a small pixel task whose true state is known, for fast tests and probes.

A point (a bright square) moves in the unit square under a velocity action and is rewarded for
approaching a goal (a ring at the centre). Optionally the background is random texture noise drawn
from disjoint "train" and "test" palettes, so a representation can be checked for what it keeps
(the state) and what it ignores (the background) on backgrounds it never saw. With ``background_pool=K``
the backgrounds are a fixed set of K images per split (like the few fixed training videos of the
Distracting Control Suite), so that fresh images of the same palette are backgrounds training never saw.
With ``background_kind="video"`` the backgrounds are instead frames of the offline footage clips of a split
(:mod:`envs.videos`), resized to the frame and played forward one frame per background change, so the
background moves coherently as a video does in DistractingDMC.

:data:`TOY_CONDITIONS` names the four steps of a walk from the noise toy toward DistractingDMC (B0-B3), each a
training environment with two sets of backgrounds it never trained on; :func:`toy_condition` resolves one.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

BACKGROUNDS = (None, "train", "test")
BACKGROUND_KINDS = ("noise", "video")
DYNAMICS = ("velocity", "acceleration")
#: The part of every clip's frames that ``video_span`` plays: (first, last) as shares of the clip's length.
VIDEO_SPANS = {"all": (0.0, 1.0), "first_half": (0.0, 0.5), "second_half": (0.5, 1.0)}
GOAL_COLOUR = np.array([0, 90, 255], dtype=np.uint8)[:, None, None]


class PixelPointMassEnv(gym.Env):
    """Point mass from pixels: observations are ``frame_stack`` stacked RGB frames, channel-first uint8.

    :param size: frame side in pixels.
    :param frame_stack: frames per observation (newest last; at reset the first frame repeated).
    :param episode_steps: steps before truncation.
    :param background: None (black), "train" or "test": random-noise backgrounds from disjoint palettes,
        redrawn every ``background_period`` steps, so they carry no information about the state.
    :param background_period: steps between background changes.
    :param step_size: distance moved per unit action ("velocity") or velocity gained per unit action
        ("acceleration").
    :param dynamics: "velocity" (the action sets the velocity; the state is the position) or "acceleration"
        (the action is a force; the state is position and velocity, and the point bounces off the walls).
    :param background_pool: None (default): every background is a fresh random image. An int K: the split's
        backgrounds are K fixed images, made once from ``background_pool_seed`` and the split alone (the same
        in every env instance, whatever the reset seeds), and every redraw picks one of them at random.
    :param background_pool_seed: seed of the pool's images; different seeds give different (unseen) pools.
    :param background_kind: "noise" (the random texture above) or "video": frames of the offline footage clips of
        the split ``background`` ("train" or "test", disjoint recordings), resized to ``size`` x ``size``. An
        episode starts at a random frame of a random clip and every background change shows the next frame,
        playing forward and then backward at the span's ends (as the Distracting Control Suite loops its videos),
        so consecutive backgrounds are consecutive frames of one clip.
    :param video_clips: with "video", the first K clips of the split (None: every installed clip).
    :param video_span: with "video", the frames of each clip that are played: "all", "first_half" or
        "second_half" (disjoint halves of the same recordings: unseen frames of the training footage).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        size: int = 32,
        frame_stack: int = 3,
        episode_steps: int = 20,
        background: str | None = None,
        background_period: int = 1,
        step_size: float = 0.15,
        dynamics: str = "velocity",
        render_mode: str | None = None,
        background_pool: int | None = None,
        background_pool_seed: int = 0,
        background_kind: str = "noise",
        video_clips: int | None = None,
        video_span: str = "all",
    ) -> None:
        if dynamics not in DYNAMICS:
            raise ValueError(f"Unknown dynamics {dynamics!r}: choose one of {DYNAMICS}")
        if background not in BACKGROUNDS:
            raise ValueError(f"Unknown background {background!r}: choose one of {BACKGROUNDS}")
        if size < 16:
            raise ValueError(f"size must be >= 16 pixels, got {size}")
        if background_pool is not None:
            if isinstance(background_pool, bool) or not isinstance(background_pool, int) or background_pool < 1:
                raise ValueError(
                    f"background_pool must be None or an int >= 1 (images per split), got {background_pool!r}"
                )
            if background is None:
                raise ValueError("background_pool needs a noise background: pass background='train' or 'test'")
        if background_kind not in BACKGROUND_KINDS:
            raise ValueError(f"Unknown background_kind {background_kind!r}: choose one of {BACKGROUND_KINDS}")
        if video_span not in VIDEO_SPANS:
            raise ValueError(f"Unknown video_span {video_span!r}: choose one of {tuple(VIDEO_SPANS)}")
        if background_kind == "video":
            if background is None:
                raise ValueError("background_kind='video' needs a split: pass background='train' or 'test'")
            if background_pool is not None:
                raise ValueError("background_pool makes noise images; it does not apply to background_kind='video'")
        elif video_clips is not None or video_span != "all":
            raise ValueError("video_clips and video_span apply to background_kind='video' only")
        self.size = size
        self.frame_stack = frame_stack
        self.episode_steps = episode_steps
        self.background = background
        self.background_period = background_period
        self.step_size = step_size
        self.dynamics = dynamics
        self.velocity = np.zeros(2)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, (3 * frame_stack, size, size), dtype=np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.goal = np.array([0.5, 0.5])
        self.position = np.zeros(2)
        self._frames: list[np.ndarray] = []
        self._steps = 0
        self._background = np.zeros((3, size, size), dtype=np.uint8)
        self.background_pool = background_pool
        self.background_pool_seed = background_pool_seed
        self._pool: list[np.ndarray] = []
        if background_pool is not None:
            pool_rng = np.random.default_rng((background_pool_seed, BACKGROUNDS.index(background)))
            self._pool = [self._noise_image(pool_rng) for _ in range(background_pool)]
        self.background_kind = background_kind
        self.video_clips = video_clips
        self.video_span = video_span
        self._clips: list[np.ndarray] = []  # per clip (frames, 3, size, size), the span only
        self._clip, self._clip_frame, self._clip_direction = 0, 0, 1
        if background_kind == "video":
            self._clips = _video_clips(background, size, video_clips, video_span)

    @property
    def state(self) -> np.ndarray:
        """The true state: the position in [0, 1]^2, and the velocity with "acceleration" dynamics."""
        if self.dynamics == "velocity":
            return self.position.copy()
        return np.concatenate([self.position, self.velocity])

    def _noise_image(self, rng: np.random.Generator) -> np.ndarray:
        """One random background of this split's palette, (3, size, size) in 4x4-pixel blocks."""
        # Train and test palettes are disjoint: train noise is reddish-green, test noise bluish-purple.
        coarse = rng.integers(0, 160, size=(3, self.size // 4, self.size // 4))
        if self.background == "train":
            coarse[2] //= 4
        else:
            coarse[1] //= 4
        return np.kron(coarse, np.ones((1, 4, 4), dtype=np.int64))[:, : self.size, : self.size]

    def _start_clip(self, rng: np.random.Generator) -> None:
        self._clip = int(rng.integers(len(self._clips)))
        self._clip_frame = int(rng.integers(len(self._clips[self._clip])))
        self._clip_direction = 1

    def _next_clip_frame(self) -> None:
        last = len(self._clips[self._clip]) - 1
        if last == 0:
            return
        if not 0 <= self._clip_frame + self._clip_direction <= last:
            self._clip_direction *= -1  # play back the other way at either end of the span
        self._clip_frame += self._clip_direction

    def _draw_background(self, new_episode: bool = False) -> None:
        if self.background is None:
            self._background[:] = 0
        elif self._clips:
            if new_episode:
                self._start_clip(self.np_random)
            else:
                self._next_clip_frame()
            self._background[:] = self._clips[self._clip][self._clip_frame]
        elif self._pool:
            self._background[:] = self._pool[int(self.np_random.integers(len(self._pool)))]
        else:
            self._background[:] = self._noise_image(self.np_random)

    def background_sequence(self, n: int, rng: np.random.Generator) -> list[np.ndarray]:
        """``n`` backgrounds (each (3, size, size) uint8) as one episode of this env shows them with
        ``background_period=1``, drawn from ``rng`` (the env's own state is left as it was): consecutive frames
        of one clip for "video", independent images (fresh or from the pool) for "noise"."""
        if self.background is None:
            return [np.zeros_like(self._background) for _ in range(n)]
        if self._clips:
            saved = self._clip, self._clip_frame, self._clip_direction
            self._start_clip(rng)
            sequence = [self._clips[self._clip][self._clip_frame]]
            for _ in range(n - 1):
                self._next_clip_frame()
                sequence.append(self._clips[self._clip][self._clip_frame])
            self._clip, self._clip_frame, self._clip_direction = saved
            return [frame.copy() for frame in sequence]
        if self._pool:
            return [self._pool[int(rng.integers(len(self._pool)))].copy() for _ in range(n)]
        return [self._noise_image(rng).astype(np.uint8) for _ in range(n)]

    def render_observation(self, positions: np.ndarray, backgrounds: list[np.ndarray]) -> np.ndarray:
        """The observation of a history of ``frame_stack`` point positions ((frame_stack, 2), oldest first)
        drawn on the given backgrounds (one per frame), as :meth:`step` would stack it."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        if len(positions) != self.frame_stack or len(backgrounds) != self.frame_stack:
            raise ValueError(
                f"render_observation needs {self.frame_stack} positions and backgrounds (frame_stack), "
                f"got {len(positions)} and {len(backgrounds)}"
            )
        return np.concatenate([self._draw(b, p) for b, p in zip(backgrounds, positions, strict=True)], axis=0)

    def _draw(self, background: np.ndarray, position: np.ndarray) -> np.ndarray:
        frame = background.copy()
        cx, cy = (self.goal * (self.size - 1)).round().astype(int)
        goal = (slice(None), slice(max(cy - 3, 0), cy + 4), slice(max(cx - 3, 0), cx + 4))
        inner = (slice(None), slice(max(cy - 1, 0), cy + 2), slice(max(cx - 1, 0), cx + 2))
        frame[goal] = GOAL_COLOUR
        frame[inner] = background[inner]  # a ring: the point stays visible on the goal
        px, py = (position * (self.size - 1)).round().astype(int)
        frame[:, max(py - 1, 0) : py + 2, max(px - 1, 0) : px + 2] = 255
        return frame

    def _frame(self) -> np.ndarray:
        return self._draw(self._background, self.position)

    def _observation(self) -> np.ndarray:
        return np.concatenate(self._frames, axis=0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.position = self.np_random.uniform(0.05, 0.95, size=2)
        self.velocity = np.zeros(2)
        self._steps = 0
        self._draw_background(new_episode=True)
        frame = self._frame()
        self._frames = [frame] * self.frame_stack
        return self._observation(), {"state": self.state}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if self.dynamics == "velocity":
            self.position = np.clip(self.position + self.step_size * action, 0.0, 1.0)
        else:
            self.velocity = np.clip(self.velocity + self.step_size * action, -0.2, 0.2)
            position = self.position + self.velocity
            bounced = (position < 0.0) | (position > 1.0)
            self.velocity[bounced] *= -1.0
            self.position = np.clip(position, 0.0, 1.0)
        self._steps += 1
        if self._steps % self.background_period == 0:
            self._draw_background()
        self._frames = [*self._frames[1:], self._frame()]
        reward = float(1.0 - np.linalg.norm(self.position - self.goal) / np.sqrt(0.5))
        truncated = self._steps >= self.episode_steps
        return self._observation(), reward, False, truncated, {"state": self.state}

    def render(self) -> np.ndarray:
        return self._frames[-1].transpose(1, 2, 0)


def _video_clips(split: str, size: int, video_clips: int | None, video_span: str) -> list[np.ndarray]:
    """The played frames of each clip, channel-first: (frames, 3, size, size) uint8."""
    from envs import videos  # decoding needs OpenCV and PyAV; the noise toy does not

    try:
        clips = videos.resized_videos(split, (size, size), davis_dir=None, num_videos=video_clips)
    except FileNotFoundError as error:
        raise FileNotFoundError(
            f"background_kind='video' needs at least one installed {split!r} footage clip: {error}"
        ) from error
    first, last = VIDEO_SPANS[video_span]
    spans = []
    for clip in clips:
        start, stop = int(round(first * len(clip))), int(round(last * len(clip)))
        spans.append(np.ascontiguousarray(clip[start : max(stop, start + 1)].transpose(0, 3, 1, 2)))
    return spans


_VIDEO_TRAIN = dict(background="train", background_kind="video", video_clips=2)
#: The walk from the noise toy toward DistractingDMC, one factor at a time. Each condition: ``train`` (the
#: training env), ``unseen`` (backgrounds of the training distribution that no training step showed) and
#: ``other`` (the other distribution), as PixelPointMassEnv keyword arguments added to the probe's base ones.
#:
#: * B0: a fresh noise image of the training palette at every step; unseen: fresh images of that palette;
#:   other: the disjoint test palette.
#: * B1: a fixed pool of 2 training images (as the Distracting Control Suite trains on 2 videos); unseen and
#:   other as B0.
#: * B2: temporally coherent video: the first half of the frames of the first 2 training clips of the offline
#:   footage; unseen: the second half of the same clips; other: every installed test clip (other recordings).
#: * B3: B2 with "acceleration" dynamics: the state holds the velocity, as DistractingDMC's does.
TOY_CONDITIONS: dict[str, dict[str, dict[str, Any]]] = {
    "B0": dict(train=dict(background="train"), unseen=dict(background="train"), other=dict(background="test")),
    "B1": dict(
        train=dict(background="train", background_pool=2),
        unseen=dict(background="train"),
        other=dict(background="test"),
    ),
    "B2": dict(
        train=dict(_VIDEO_TRAIN, video_span="first_half"),
        unseen=dict(_VIDEO_TRAIN, video_span="second_half"),
        other=dict(background="test", background_kind="video"),
    ),
}
TOY_CONDITIONS["B3"] = {key: dict(kwargs, dynamics="acceleration") for key, kwargs in TOY_CONDITIONS["B2"].items()}


def toy_condition(name: str, **base: Any) -> dict[str, dict[str, Any]]:
    """The ``train``, ``unseen`` and ``other`` env keyword arguments of condition ``name`` of
    :data:`TOY_CONDITIONS`, each on top of ``base`` (e.g. ``size=24``)."""
    if name not in TOY_CONDITIONS:
        raise ValueError(f"Unknown toy condition {name!r}: choose one of {tuple(TOY_CONDITIONS)}")
    return {key: {**base, **kwargs} for key, kwargs in TOY_CONDITIONS[name].items()}
