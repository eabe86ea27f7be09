"""PixelPointMass: a small pixel task whose true state is known, for fast tests and probes.

A point (a bright square) moves in the unit square under a velocity action and is rewarded for
approaching a goal (a ring at the centre). Optionally the background is random texture noise drawn
from disjoint "train" and "test" palettes, so a representation can be checked for what it keeps
(the state) and what it ignores (the background) on backgrounds it never saw. With ``background_pool=K``
the backgrounds are a fixed set of K images per split (like the few fixed training videos of the
Distracting Control Suite), so that fresh images of the same palette are backgrounds training never saw.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

BACKGROUNDS = (None, "train", "test")
DYNAMICS = ("velocity", "acceleration")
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

    def _draw_background(self) -> None:
        if self.background is None:
            self._background[:] = 0
        elif self._pool:
            self._background[:] = self._pool[int(self.np_random.integers(len(self._pool)))]
        else:
            self._background[:] = self._noise_image(self.np_random)

    def _frame(self) -> np.ndarray:
        frame = self._background.copy()
        cx, cy = (self.goal * (self.size - 1)).round().astype(int)
        goal = (slice(None), slice(max(cy - 3, 0), cy + 4), slice(max(cx - 3, 0), cx + 4))
        inner = (slice(None), slice(max(cy - 1, 0), cy + 2), slice(max(cx - 1, 0), cx + 2))
        frame[goal] = GOAL_COLOUR
        frame[inner] = self._background[inner]  # a ring: the point stays visible on the goal
        px, py = (self.position * (self.size - 1)).round().astype(int)
        frame[:, max(py - 1, 0) : py + 2, max(px - 1, 0) : px + 2] = 255
        return frame

    def _observation(self) -> np.ndarray:
        return np.concatenate(self._frames, axis=0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.position = self.np_random.uniform(0.05, 0.95, size=2)
        self.velocity = np.zeros(2)
        self._steps = 0
        self._draw_background()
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
