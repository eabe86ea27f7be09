"""Transition sampling as SB3's ``ReplayBuffer.sample``, over the transitions whose frames are still stored."""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_dsr.buffers.storage import FrameStorage

__all__ = ["TransitionSampling", "draw_integers"]


def draw_integers(high: int, size: int) -> np.ndarray:
    """Uniform integers in ``[0, high)`` from NumPy's global generator, which SB3's ``set_random_seed`` seeds."""
    return np.random.randint(0, high, size=size)  # noqa: NPY002


class TransitionSampling(FrameStorage):
    """SB3's ``sample`` and ``_get_samples`` on the frame ring: uniform over the valid transitions of all envs
    (those whose frames are all alive), stacks rebuilt from the frame ids."""

    def _oldest_position(self) -> int:
        """Physical index of the oldest stored transition (the same for every env)."""
        return self.pos if self.full else 0

    def _first_valid(self) -> np.ndarray:
        """Per env ``(n_envs,)``, the logical index (0 = oldest stored) of the first transition whose frames are all
        alive: frame ids of one env never decrease over time, so the valid transitions are a suffix."""
        size = self.size()
        lo = np.zeros(self.n_envs, dtype=np.int64)
        hi = np.full(self.n_envs, size, dtype=np.int64)
        threshold = self._oldest_alive_frame_id()
        if size == 0 or threshold <= 0:
            return lo
        envs = np.arange(self.n_envs)
        start = self._oldest_position()
        while np.any(lo < hi):
            mid = (lo + hi) // 2
            alive = self.obs_frame_ids[(start + mid) % self.buffer_size, envs, 0] >= threshold
            active = lo < hi
            hi = np.where(active & alive, mid, hi)
            lo = np.where(active & ~alive, mid + 1, lo)
        return lo

    def num_valid_transitions(self) -> int:
        """Number of transitions (all envs) that :meth:`sample` can return."""
        return int(np.sum(self.size() - self._first_valid()))

    @staticmethod
    def _draw(first: np.ndarray, counts: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Draw ``n`` (logical index, env) pairs uniformly over ``first[e] .. first[e] + counts[e] - 1``."""
        cumulative = np.cumsum(counts)
        flat = draw_integers(int(cumulative[-1]), n)
        env_indices = np.searchsorted(cumulative, flat, side="right")
        logical = first[env_indices] + flat - (cumulative[env_indices] - counts[env_indices])
        return logical, env_indices

    def _draw_transitions(self, batch_size: int, method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``first_valid`` and ``batch_size`` (logical index, env) pairs uniform over the valid transitions."""
        first = self._first_valid()
        counts = self.size() - first
        if int(counts.sum()) == 0:
            raise ValueError(
                f"SequenceReplayBuffer.{method}: the buffer holds no transition yet; add transitions "
                "(learning_starts > 0) before sampling."
            )
        return first, *self._draw(first, counts, batch_size)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """SB3's ``sample``, uniform over the valid transitions of all envs (uint8 observations ``(B, C, H, W)``)."""
        _, logical, env_indices = self._draw_transitions(batch_size, "sample")
        batch_inds = (self._oldest_position() + logical) % self.buffer_size
        return self._get_samples(batch_inds, env=env, env_indices=env_indices)

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None, env_indices: np.ndarray | None = None
    ) -> ReplayBufferSamples:
        """The transitions at physical indices ``batch_inds`` of ``env_indices`` (drawn as SB3 does when None)."""
        if env_indices is None:
            env_indices = draw_integers(self.n_envs, len(batch_inds))
        obs = self._gather_stacks(self.obs_frame_ids[batch_inds, env_indices])
        next_obs = self._gather_stacks(self.next_obs_frame_ids[batch_inds, env_indices])
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        data = (
            self._normalize_obs(obs, env),
            self.actions[batch_inds, env_indices],  # the stored dtype, as SB3 returns it (int64 for Discrete)
            self._normalize_obs(next_obs, env),
            dones.reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
        )
        # Every array is a fresh copy already: no second copy.
        return ReplayBufferSamples(*(th.as_tensor(array, device=self.device) for array in data))
