"""Window sampling: consecutive transitions of one env and one episode, which DSR's auxiliary losses read."""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecNormalize

from sb3_dsr.buffers.samples import TransitionWindows, WindowSamples
from sb3_dsr.buffers.transitions import TransitionSampling, draw_integers

__all__ = ["WindowSampling"]

# Rejection sampling of window starts: rounds of candidates before the exact (enumerating) fallback.
_MAX_REJECTION_ROUNDS = 4


class WindowSampling(TransitionSampling):
    """Windows of consecutive transitions of one env and one episode, and the sampler's transitions in windows."""

    def _window_candidates(self, length: int) -> tuple[np.ndarray, np.ndarray]:
        """Per env, the first logical start of a window whose frames are alive and the number of starts that keep
        the window inside the stored data (episode boundaries not yet checked)."""
        first = self._first_valid()
        counts = np.maximum(self.size() - length + 1 - first, 0)
        return first, counts

    def _starts_in_one_episode(self, logical: np.ndarray, env_indices: np.ndarray, length: int) -> np.ndarray:
        """Whether the windows starting at these logical indices stay inside one episode."""
        start = self._oldest_position()
        first = (start + logical) % self.buffer_size
        last = (start + logical + length - 1) % self.buffer_size
        return self.episode_ids[first, env_indices] == self.episode_ids[last, env_indices]

    def num_valid_windows(self, length: int) -> int:
        """Number of distinct windows of ``length`` transitions that :meth:`sample_windows` can return."""
        self._check_request(length)
        logical, env_indices = self._all_window_candidates(length)
        return int(np.count_nonzero(self._starts_in_one_episode(logical, env_indices, length)))

    def _all_window_candidates(self, length: int) -> tuple[np.ndarray, np.ndarray]:
        first, counts = self._window_candidates(length)
        env_indices = np.repeat(np.arange(self.n_envs), counts)
        offsets = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        return first[env_indices] + offsets, env_indices

    @staticmethod
    def _check_request(length: int, batch_size: int = 1) -> None:
        if int(length) != length or length < 1:
            raise ValueError(f"Window length must be a positive integer (number of transitions), got {length!r}.")
        if batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}.")

    def _no_window_error(self, length: int) -> ValueError:
        return ValueError(
            f"SequenceReplayBuffer.sample_windows: no window of {length} consecutive transitions of one "
            f"episode exists yet (the buffer holds {self.size()} transitions per env, "
            f"{self.num_valid_transitions()} valid in all). Collect more steps first (learning_starts "
            f"larger than the window length and the typical episode), or use a shorter window."
        )

    def sample_windows(
        self, batch_size: int, length: int, env: VecNormalize | None = None, contiguous: bool = True
    ) -> WindowSamples:
        """
        Windows of ``length`` consecutive transitions (``length + 1`` observations) of one env and one episode,
        uniformly over all such windows (rejection sampling of starts, enumerated exactly when few are valid).

        :param env: as for :meth:`sample`, the VecNormalize that normalizes the observations and rewards.
        :param contiguous: With False, ``observations`` may be an overlapping view on the ``length + frame_stack``
            distinct frames of each window (about half the copying): never modify it in place (``.reshape``
            copies it, ``.float()`` and ``.to(device)`` read it normally).
        """
        self._check_request(length, batch_size)
        first, counts = self._window_candidates(length)
        if int(counts.sum()) == 0:
            raise self._no_window_error(length)

        logical_parts, env_parts = [], []
        n_accepted, n_drawn, n_draw = 0, 0, batch_size
        for _ in range(_MAX_REJECTION_ROUNDS):
            logical, env_indices = self._draw(first, counts, n_draw)
            ok = self._starts_in_one_episode(logical, env_indices, length)
            logical_parts.append(logical[ok])
            env_parts.append(env_indices[ok])
            n_accepted += int(np.count_nonzero(ok))
            n_drawn += n_draw
            if n_accepted >= batch_size or n_accepted == 0:
                break
            # Draw what the acceptance rate seen so far needs, with some slack.
            n_draw = int(1.2 * (batch_size - n_accepted) * n_drawn / n_accepted) + 16
        if n_accepted >= batch_size:
            logical = np.concatenate(logical_parts)[:batch_size]
            env_indices = np.concatenate(env_parts)[:batch_size]
        else:
            # Few windows are valid (episodes about as short as the window): enumerate them exactly.
            all_logical, all_envs = self._all_window_candidates(length)
            valid = np.flatnonzero(self._starts_in_one_episode(all_logical, all_envs, length))
            if len(valid) == 0:
                raise self._no_window_error(length)
            chosen = valid[draw_integers(len(valid), batch_size)]
            logical, env_indices = all_logical[chosen], all_envs[chosen]
        steps = (self._oldest_position() + logical[:, None] + np.arange(length)) % self.buffer_size  # (B, L)
        return WindowSamples(**self._window_fields(steps, env_indices, None, env, contiguous))

    def sample_transition_windows(
        self, batch_size: int, length: int, env: VecNormalize | None = None, contiguous: bool = True
    ) -> TransitionWindows:
        """
        The transitions :meth:`sample` draws (the same random numbers), each inside a window of ``length``
        consecutive transitions of its episode: the window starting at t, or else the last one of t's episode (or
        of the stored data) that contains t. No window crosses an episode end; a transition of an episode
        shorter than ``length`` gets ``valid=False``. Arguments as for :meth:`sample_windows`.
        """
        self._check_request(length, batch_size)
        first, logical, env_indices = self._draw_transitions(batch_size, "sample_transition_windows")  # (B,)
        size = self.size()
        oldest = self._oldest_position()
        envs = env_indices[:, None]

        def physical(logical_index: np.ndarray) -> np.ndarray:
            return (oldest + logical_index) % self.buffer_size

        ahead = logical[:, None] + np.arange(length)  # (B, length) logical
        episode = self.episode_ids[physical(np.minimum(ahead, size - 1)), envs]  # (B, length)
        # Episode ids never decrease along an env's time, so "same episode and stored" is a prefix of the window.
        run = np.count_nonzero((ahead <= size - 1) & (episode == episode[:, :1]), axis=1)  # (B,) >= 1
        start = np.where(run == length, logical, logical + run - length)
        valid = start >= first[env_indices]
        start = np.where(valid, start, logical)
        valid &= self.episode_ids[physical(start), env_indices] == episode[:, 0]
        start = np.where(valid, start, logical)
        offsets = logical - start

        # Window steps; a row without a window repeats its own transition at every position.
        steps = physical(np.where(valid[:, None], start[:, None] + np.arange(length), logical[:, None]))
        return TransitionWindows(
            **self._window_fields(steps, env_indices, valid, env, contiguous),
            offsets=th.as_tensor(offsets, dtype=th.int64, device=self.device),
            valid=th.as_tensor(valid, device=self.device),
        )

    def _window_fields(
        self,
        steps: np.ndarray,
        env_indices: np.ndarray,
        valid: np.ndarray | None,
        env: VecNormalize | None,
        contiguous: bool,
    ) -> dict[str, th.Tensor]:
        """:class:`WindowSamples`' fields of the windows at physical steps ``steps`` (B, L) of envs ``env_indices``;
        a row with ``valid=False`` shows its transition's next observation at every later position."""
        envs = env_indices[:, None]
        ids = np.concatenate(
            (self.obs_frame_ids[steps, envs], self.next_obs_frame_ids[steps[:, -1], env_indices][:, None]), axis=1
        )  # (B, L + 1, stack)
        if valid is not None:
            ids[~valid, 1:] = self.next_obs_frame_ids[steps[~valid, 0], env_indices[~valid]][:, None]
        dones = self.dones[steps, envs]
        return dict(
            observations=self._window_observations(ids, valid, env, contiguous),
            actions=th.as_tensor(self.actions[steps, envs], device=self.device),
            rewards=th.as_tensor(self._normalize_reward(self.rewards[steps, envs], env), device=self.device),
            dones=th.as_tensor(dones * (1 - self.timeouts[steps, envs]), device=self.device),
            episode_ends=th.as_tensor(dones, device=self.device),
        )

    def _window_observations(
        self, ids: np.ndarray, valid: np.ndarray | None, env: VecNormalize | None, contiguous: bool
    ) -> th.Tensor:
        """
        The observations of windows from their frame ids ``(B, L + 1, stack)``: with ``contiguous=False`` (and no
        observation normalization), when every stack is the previous one shifted by one frame, an overlapping
        view on the ``L + stack`` distinct frames of each window. Rows with ``valid=False`` only need their first
        two positions: their later positions may then show other frames of the same episode.
        """
        batch, n_obs = ids.shape[:2]
        if not contiguous and env is None:
            sequence = np.concatenate((ids[:, 0], ids[:, 1:, -1]), axis=1)  # (B, L + stack)
            if valid is not None and not valid.all():
                sequence[~valid, self.frame_stack + 1 :] = sequence[~valid, self.frame_stack : self.frame_stack + 1]
            slices = np.lib.stride_tricks.sliding_window_view(sequence, self.frame_stack, axis=1)
            real = slices == ids
            if valid is not None and not valid.all():
                real[~valid, 2:] = True
            if real.all():
                frames = th.as_tensor(self._gather_frames(sequence), device=self.device)
                c, height, width = self.frame_shape
                return frames.as_strided(
                    (batch, n_obs, *self.obs_shape),
                    (frames.stride(0), c * height * width, height * width, width, 1),
                )
        obs = self._gather_stacks(ids)
        if env is not None:
            obs = self._normalize_obs(obs.reshape(-1, *self.obs_shape), env).reshape(obs.shape)
        return th.as_tensor(obs, device=self.device)
