"""What the window samplers of :class:`~sb3_dsr.buffers.SequenceReplayBuffer` return."""

from __future__ import annotations

from typing import NamedTuple

import torch as th

__all__ = ["TransitionWindows", "WindowSamples"]


class WindowSamples(NamedTuple):
    """
    A batch of windows of ``length`` consecutive transitions of one environment and one episode.

    :param observations: ``o_t .. o_{t+length}``, uint8 ``(B, length + 1, C, H, W)`` (the last may be terminal)
    :param actions: ``a_t .. a_{t+length-1}``, float32 ``(B, length, action_dim)``
    :param rewards: ``r_t .. r_{t+length-1}`` (``r_k`` is received for ``a_k``), float32 ``(B, length)``
    :param dones: terminations (time-limit truncations excluded when ``handle_timeout_termination``), float32
        ``(B, length)``; only the last can be 1
    :param episode_ends: episode ends (termination or truncation), float32 ``(B, length)``; only the last can be 1
    """

    observations: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    dones: th.Tensor
    episode_ends: th.Tensor


class TransitionWindows(NamedTuple):
    """
    A batch of transitions drawn as :meth:`SequenceReplayBuffer.sample` draws them, each inside a window
    ``s .. s+length-1`` of its episode: :class:`WindowSamples`' fields of the windows, and

    :param offsets: int64 ``(B,)``, the position ``t - s`` of the sampled transition in its window: its
        observation is ``observations[b, offsets[b]]``, its next observation ``observations[b, offsets[b] + 1]``,
        its action, reward and done at ``offsets[b]``
    :param valid: bool ``(B,)``, whether the window lies inside the transition's episode. A transition whose
        stored episode has fewer than ``length`` transitions has no such window: its row holds the transition at
        offset 0, with every later position repeating its next observation, action and reward (mask it out of
        window losses)
    """

    observations: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    dones: th.Tensor
    episode_ends: th.Tensor
    offsets: th.Tensor
    valid: th.Tensor
