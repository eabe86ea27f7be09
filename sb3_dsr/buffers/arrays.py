"""The arrays of :class:`~sb3_dsr.buffers.SequenceReplayBuffer`: the spaces and sizes it accepts, their
allocation on the first ``add``, their memory (projected and actual) and the pickling of what was written."""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.preprocessing import get_action_dim

try:  # SB3 uses psutil the same way to warn about buffers larger than the free memory
    import psutil
except ImportError:  # pragma: no cover
    psutil = None

__all__ = ["FrameArrays", "validate_observation_space"]


def validate_observation_space(observation_space: spaces.Space, frame_stack: int) -> tuple[int, int, int]:
    """``(c, H, W)`` of one frame of the space's channel-first uint8 frame stacks, or an error naming the fix."""
    if isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"SequenceReplayBuffer does not support Dict observation spaces (got {observation_space}). "
            "Give the algorithm a single channel-first uint8 image observation, or use SB3's "
            "DictReplayBuffer (replay_buffer_class=DictReplayBuffer)."
        )
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(
            f"SequenceReplayBuffer needs a Box observation space of stacked uint8 images, got "
            f"{observation_space}. Use SB3's ReplayBuffer (replay_buffer_class=ReplayBuffer) for "
            "non-image observations."
        )
    if observation_space.dtype != np.uint8:
        raise ValueError(
            f"SequenceReplayBuffer stores uint8 pixels, but the observation space {observation_space} has "
            f"dtype {observation_space.dtype}. Emit uint8 frames (scale to [0, 1] in the policy, not in "
            "an env wrapper) or use SB3's ReplayBuffer."
        )
    shape = observation_space.shape
    if len(shape) != 3:
        raise ValueError(
            f"SequenceReplayBuffer expects channel-first image stacks of shape (frame_stack * c, H, W), but "
            f"the observation space {observation_space} has shape {shape}. Use SB3's ReplayBuffer for "
            "observations that are not images."
        )
    if shape[0] % frame_stack != 0:
        raise ValueError(
            f"The observation space {observation_space} has {shape[0]} channels, which is not divisible by "
            f"frame_stack={frame_stack}. Set frame_stack (replay_buffer_kwargs=dict(frame_stack=...)) to "
            "the number of frames the env stacks along the first (channel) axis; channel-last images "
            "must be transposed first (SB3 does this with VecTransposeImage)."
        )
    return shape[0] // frame_stack, shape[1], shape[2]


class FrameArrays(ReplayBuffer):
    """One ring of single ``c x H x W`` frames and, per transition, the global ids of the frames of ``obs`` and
    ``next_obs``, the action, reward, done, timeout and episode id (the constructor of the buffer)."""

    frames: np.ndarray
    obs_frame_ids: np.ndarray
    next_obs_frame_ids: np.ndarray
    episode_ids: np.ndarray

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        frame_stack: int = 3,
        frame_margin: float = 0.05,
    ):
        if optimize_memory_usage:
            raise ValueError(
                "optimize_memory_usage=True is unnecessary with SequenceReplayBuffer: it already stores each "
                "frame once (about one frame per transition instead of 2 * frame_stack). Leave "
                "optimize_memory_usage=False."
            )
        self._check_sizes(buffer_size, n_envs, frame_stack, frame_margin)
        self.frame_shape = validate_observation_space(observation_space, frame_stack)
        # ReplayBuffer.__init__ would allocate the full observation arrays: only BaseBuffer's is run.
        BaseBuffer.__init__(self, buffer_size, observation_space, action_space, device, n_envs=n_envs)
        self.buffer_size = max(buffer_size // n_envs, 1)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self.frame_stack = frame_stack
        self.frame_margin = float(frame_margin)
        self.frame_capacity = self._frame_capacity(self.buffer_size, n_envs, frame_stack, self.frame_margin)
        self._allocate(empty=True)
        self._reset_state()

        if psutil is not None:
            needed = self.projected_nbytes(
                buffer_size, observation_space, action_space, n_envs, frame_stack, frame_margin
            )
            available = psutil.virtual_memory().available
            if needed > available:
                warnings.warn(
                    "This system does not have apparently enough memory to store the complete replay "
                    f"buffer {needed / 1e9:.2f}GB > {available / 1e9:.2f}GB",
                    stacklevel=2,
                )

    # ------------------------------------------------------------------ sizes and memory
    @staticmethod
    def _check_sizes(buffer_size: int, n_envs: int, frame_stack: int, frame_margin: float) -> None:
        """Raise a clear error for sizes that cannot work."""
        if int(buffer_size) != buffer_size or buffer_size < 1:
            raise ValueError(f"buffer_size must be a positive integer, got {buffer_size!r}.")
        if int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}.")
        if int(frame_stack) != frame_stack or frame_stack < 1:
            raise ValueError(
                f"frame_stack must be a positive integer (the number of stacked frames), got {frame_stack!r}."
            )
        if not math.isfinite(frame_margin) or frame_margin < 0:
            raise ValueError(
                f"frame_margin must be a finite number >= 0 (e.g. 0.05 for 5% extra frames), got {frame_margin!r}."
            )

    @staticmethod
    def _frame_capacity(buffer_size_per_env: int, n_envs: int, frame_stack: int, frame_margin: float) -> int:
        """``ceil((1 + margin) * transitions) + stack * n_envs``, and at least one ``add``'s frames plus one."""
        capacity = math.ceil((1.0 + frame_margin) * buffer_size_per_env * n_envs) + frame_stack * n_envs
        return max(capacity, 2 * frame_stack * n_envs + 1)

    @classmethod
    def _array_specs(
        cls,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        n_envs: int,
        frame_stack: int,
        frame_margin: float,
    ) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """Attribute name -> (shape, dtype) of every array the buffer allocates (to allocate and to project)."""
        cls._check_sizes(buffer_size, n_envs, frame_stack, frame_margin)
        frame_shape = validate_observation_space(observation_space, frame_stack)
        per_env = max(buffer_size // n_envs, 1)
        capacity = cls._frame_capacity(per_env, n_envs, frame_stack, frame_margin)
        action_dtype = np.dtype(cls._maybe_cast_dtype(action_space.dtype))
        action_dim = get_action_dim(action_space)
        return {
            "frames": ((capacity, *frame_shape), np.dtype(np.uint8)),
            "obs_frame_ids": ((per_env, n_envs, frame_stack), np.dtype(np.int64)),
            "next_obs_frame_ids": ((per_env, n_envs, frame_stack), np.dtype(np.int64)),
            "actions": ((per_env, n_envs, action_dim), action_dtype),
            "rewards": ((per_env, n_envs), np.dtype(np.float32)),
            "dones": ((per_env, n_envs), np.dtype(np.float32)),
            "timeouts": ((per_env, n_envs), np.dtype(np.float32)),
            "episode_ids": ((per_env, n_envs), np.dtype(np.int64)),
        }

    @classmethod
    def projected_nbytes(
        cls,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        n_envs: int = 1,
        frame_stack: int = 3,
        frame_margin: float = 0.05,
    ) -> int:
        """Bytes a buffer built with these arguments allocates on its first ``add`` (its :attr:`nbytes` then),
        computed without allocating anything."""
        specs = cls._array_specs(buffer_size, observation_space, action_space, n_envs, frame_stack, frame_margin)
        total = sum(int(np.prod(shape)) * dtype.itemsize for shape, dtype in specs.values())
        # Per-env bookkeeping (last next_obs frame ids, episode counters, continuity flags).
        return total + n_envs * (frame_stack * 8 + 8 + 1)

    @property
    def nbytes(self) -> int:
        """Bytes of all arrays the buffer has actually allocated (0 before the first :meth:`add`)."""
        if not self._allocated:
            return 0
        arrays = [getattr(self, name) for name in self._specs()]
        arrays += [self._prev_next_ids, self._episode_counter, self._has_prev]
        return int(sum(array.nbytes for array in arrays))

    @property
    def frames_stored(self) -> int:
        """Number of frames written to the frame ring since construction or the last :meth:`reset`."""
        return int(self._next_frame_id)

    def _specs(self) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        specs = self._array_specs(
            self.buffer_size * self.n_envs,
            self.observation_space,
            self.action_space,
            self.n_envs,
            self.frame_stack,
            self.frame_margin,
        )
        if getattr(self, "frame_capacity", None) is not None:  # the ring may have grown (_maybe_warn_fallback)
            specs["frames"] = ((self.frame_capacity, *self.frame_shape), specs["frames"][1])
        return specs

    def _allocate(self, empty: bool = False) -> None:
        """Create the arrays (the first :meth:`add`), or with ``empty`` zero-row placeholders of their dtypes."""
        for name, (shape, dtype) in self._specs().items():
            setattr(self, name, np.zeros((0, *shape[1:]) if empty else shape, dtype=dtype))
        rows = 0 if empty else self.n_envs
        self._prev_next_ids = np.zeros((rows, self.frame_stack), dtype=np.int64)
        self._episode_counter = np.zeros(rows, dtype=np.int64)
        self._has_prev = np.zeros(rows, dtype=bool)
        self._allocated = not empty

    def _reset_state(self) -> None:
        """Forget all contents (the allocated arrays are kept)."""
        self.pos = 0
        self.full = False
        self._next_frame_id = 0
        self._n_next_checked = 0
        self._n_next_fallback = 0
        self._warned_fallback = False
        self._lost_below = 0
        if self._allocated:
            self._has_prev[:] = False
            self._episode_counter[:] = 0

    def __getstate__(self) -> dict[str, Any]:
        """Pickle only what was written: a checkpoint of a partly filled buffer is as small as its contents."""
        state = self.__dict__.copy()
        if self._allocated:
            n_frames = min(int(self._next_frame_id), self.frame_capacity)
            n_rows = self.buffer_size if self.full else self.pos
            specs = self._specs()
            for name in specs:
                state[name] = state[name][: n_frames if name == "frames" else n_rows]
            state["_pickled_full_shapes"] = specs
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        full_shapes = state.pop("_pickled_full_shapes", None)
        state.setdefault("_lost_below", 0)  # pickles written before the ring could grow
        self.__dict__.update(state)
        if full_shapes is None:
            return
        for name, (shape, dtype) in full_shapes.items():
            stored = getattr(self, name)
            array = np.zeros(shape, dtype=dtype)  # lazily backed by the OS: untouched pages cost nothing
            array[: len(stored)] = stored
            setattr(self, name, array)

    def reset(self) -> None:
        """Empty the buffer (allocated arrays are kept and reused)."""
        super().reset()
        self._reset_state()
