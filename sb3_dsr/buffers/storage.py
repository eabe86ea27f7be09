"""The frame ring of :class:`~sb3_dsr.buffers.SequenceReplayBuffer`: ``add`` writes only the frames not stored yet
(each reuse verified against the pixels given to it) and records the ids of each stack's frames; reading them back."""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from sb3_dsr.buffers.arrays import FrameArrays

__all__ = ["FrameStorage"]

# Warn once when more than this fraction of next observations are not "previous stack + one frame".
_FALLBACK_WARN_FRACTION = 0.5
_FALLBACK_WARN_MIN_TRANSITIONS = 64


class FrameStorage(FrameArrays):
    """Adding transitions to the frame ring (each frame once, verified) and gathering frames and stacks from it."""

    # ------------------------------------------------------------------ adding
    def _oldest_alive_frame_id(self) -> int:
        """Frames with ids below this have been overwritten in the ring (or were lost when it grew)."""
        return max(self._next_frame_id - self.frame_capacity, self._lost_below)

    def _grow_frame_ring(self, capacity: int) -> None:
        """Re-allocate the frame ring with ``capacity`` frames, keeping every frame still alive."""
        if capacity <= self.frame_capacity:
            return
        alive = np.arange(max(self._oldest_alive_frame_id(), 0), self._next_frame_id)
        frames = np.zeros((capacity, *self.frame_shape), dtype=np.uint8)
        frames[alive % capacity] = self.frames[alive % self.frame_capacity]
        self._lost_below = max(self._oldest_alive_frame_id(), 0)
        self.frames, self.frame_capacity = frames, capacity

    def _write_frames(self, frames: np.ndarray) -> np.ndarray:
        """Append ``(k, c, H, W)`` frames to the ring; returns their ``(k,)`` global ids."""
        ids = np.arange(self._next_frame_id, self._next_frame_id + len(frames), dtype=np.int64)
        self.frames[ids % self.frame_capacity] = frames
        self._next_frame_id += len(frames)
        return ids

    def _write_stack(self, stack: np.ndarray) -> np.ndarray:
        """Store all frames of one ``(frame_stack, c, H, W)`` observation, consecutive identical frames once (the
        padding of a stack at an episode start); returns their non-decreasing ``(frame_stack,)`` ids."""
        if self.frame_stack == 1:
            return self._write_frames(stack)
        same_as_previous = np.all(stack[1:] == stack[:-1], axis=(1, 2, 3))
        new = np.concatenate(([True], ~same_as_previous))
        stored = self._write_frames(stack[new])
        return stored[np.cumsum(new) - 1]

    def _frames_equal(self, ids: np.ndarray, stack: np.ndarray) -> bool:
        """Whether the stored frames ``ids`` are alive and equal to ``stack`` (``(frame_stack, c, H, W)``)."""
        if ids.min() < self._oldest_alive_frame_id():
            return False
        slots = ids % self.frame_capacity
        return all(np.array_equal(self.frames[slot], frame) for slot, frame in zip(slots, stack, strict=True))

    def _as_uint8(self, array: np.ndarray, name: str) -> np.ndarray:
        """Return ``array`` as uint8 of shape ``(n_envs, *obs_shape)``, refusing values that are not pixels."""
        array = np.asarray(array)
        expected = (self.n_envs, *self.obs_shape)
        if array.shape != expected:
            raise ValueError(
                f"{name} has shape {array.shape}, expected (n_envs, *observation_space.shape) = {expected}."
            )
        if array.dtype != np.uint8:
            converted = array.astype(np.uint8)
            if not np.array_equal(converted, array):
                raise ValueError(
                    f"{name} has dtype {array.dtype} with values that are not uint8 pixels; give the buffer "
                    "the raw uint8 observations (SB3 stores the unnormalized ones)."
                )
            array = converted
        return array

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Add one transition per env, as SB3's ``ReplayBuffer.add`` (``done``: termination or truncation; an
        ``obs`` that is not its env's previous ``next_obs`` after no episode end starts a new episode id)."""
        obs = self._as_uint8(obs, "obs")
        next_obs = self._as_uint8(next_obs, "next_obs")
        action = np.asarray(action).reshape((self.n_envs, self.action_dim))
        done = np.asarray(done).reshape(self.n_envs)
        if not self._allocated:
            self._allocate()

        stack_shape = (self.frame_stack, *self.frame_shape)
        c = self.frame_shape[0]
        for env_idx in range(self.n_envs):
            obs_stack = obs[env_idx].reshape(stack_shape)
            next_stack = next_obs[env_idx].reshape(stack_shape)
            # obs: the previous next_obs of this env (verified pixel by pixel), or new frames.
            if self._has_prev[env_idx] and self._frames_equal(self._prev_next_ids[env_idx], obs_stack):
                obs_ids = self._prev_next_ids[env_idx].copy()
            else:
                if self._has_prev[env_idx]:
                    # The env jumped without an episode end (e.g. a new learn() call reset it):
                    # start a new episode so that windows never join the two pieces.
                    self._episode_counter[env_idx] += 1
                obs_ids = self._write_stack(obs_stack)
            # next_obs: obs shifted by one frame plus one new frame, or all its frames.
            self._n_next_checked += 1
            if np.array_equal(next_obs[env_idx, :-c], obs[env_idx, c:]):
                if np.array_equal(next_stack[-1], obs_stack[-1]):
                    newest = obs_ids[-1:]
                else:
                    newest = self._write_frames(next_stack[-1:])
                next_ids = np.concatenate((obs_ids[1:], newest))
            else:
                self._n_next_fallback += 1
                next_ids = self._write_stack(next_stack)

            self.obs_frame_ids[self.pos, env_idx] = obs_ids
            self.next_obs_frame_ids[self.pos, env_idx] = next_ids
            self.episode_ids[self.pos, env_idx] = self._episode_counter[env_idx]
            if done[env_idx]:
                self._has_prev[env_idx] = False
                self._episode_counter[env_idx] += 1
            else:
                self._has_prev[env_idx] = True
                self._prev_next_ids[env_idx] = next_ids

        self.actions[self.pos] = action
        self.rewards[self.pos] = np.asarray(reward).reshape(self.n_envs)
        self.dones[self.pos] = done
        if self.handle_timeout_termination:
            self.timeouts[self.pos] = np.array([info.get("TimeLimit.truncated", False) for info in infos])
        else:
            self.timeouts[self.pos] = 0.0

        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0
        self._maybe_warn_fallback()

    def _maybe_warn_fallback(self) -> None:
        """When most next observations are not frame stacks of the observations, grow the frame ring once so that
        all ``buffer_size`` transitions stay usable (each then stores ``frame_stack`` frames), and say so."""
        if (
            self._warned_fallback
            or self._n_next_checked < _FALLBACK_WARN_MIN_TRANSITIONS
            or self._n_next_fallback <= _FALLBACK_WARN_FRACTION * self._n_next_checked
        ):
            return
        self._warned_fallback = True
        old_capacity = self.frame_capacity
        per_env = self.buffer_size
        needed = math.ceil((1.0 + self.frame_margin) * self.frame_stack * per_env * self.n_envs)
        self._grow_frame_ring(needed + 2 * self.frame_stack * self.n_envs)
        frame_bytes = int(np.prod(self.frame_shape))
        warnings.warn(
            f"SequenceReplayBuffer: {self._n_next_fallback} of {self._n_next_checked} next observations are "
            f"not the observation shifted by one frame, so each is stored with all {self.frame_stack} frames "
            f"(still exact). To keep all buffer_size={per_env * self.n_envs} transitions usable the frame ring grew "
            f"from {old_capacity} to {self.frame_capacity} frames ({old_capacity * frame_bytes / 1e9:.2f} -> "
            f"{self.frame_capacity * frame_bytes / 1e9:.2f} GB). If the observations are not stacks of "
            f"frame_stack={self.frame_stack} frames (channel-first, newest last), pass "
            "replay_buffer_kwargs=dict(frame_stack=1) to store each observation as one frame.",
            stacklevel=3,
        )

    # ------------------------------------------------------------------ reading
    def _gather_frames(self, ids: np.ndarray) -> np.ndarray:
        """The frames of global ids ``ids`` (any shape), copied out of the ring: ``(*ids.shape, c, H, W)`` uint8."""
        if ids.size and ids.min() < self._oldest_alive_frame_id():
            raise RuntimeError("SequenceReplayBuffer: a sampled frame was overwritten (internal error).")
        frames = np.take(self.frames, (ids % self.frame_capacity).ravel(), axis=0)
        return frames.reshape(*ids.shape, *self.frame_shape)

    def _gather_stacks(self, ids: np.ndarray) -> np.ndarray:
        """Stacked observations ``(..., C, H, W)`` uint8 from frame ids ``(..., frame_stack)``."""
        return self._gather_frames(ids).reshape(*ids.shape[:-1], *self.obs_shape)
