"""A replay buffer for stacked pixel observations that stores every frame once (docs/buffer.md).

SB3's ``ReplayBuffer`` keeps ``obs`` and ``next_obs`` as full stacks (``2 * stack`` frames per transition);
:class:`SequenceReplayBuffer` keeps a ring of single frames and, per transition, the ids of its frames, and also
samples windows of consecutive transitions of one episode for DSR's losses. It is built in layers, each a base
class of the next: :mod:`~sb3_dsr.buffers.arrays` (constructor, allocation, memory, pickling),
:mod:`~sb3_dsr.buffers.storage` (the ring: ``add``), :mod:`~sb3_dsr.buffers.transitions` (SB3's ``sample``) and
:mod:`~sb3_dsr.buffers.windows` (``sample_windows``, ``sample_transition_windows``; tuples in ``samples``).
"""

from __future__ import annotations

from sb3_dsr.buffers.samples import TransitionWindows, WindowSamples
from sb3_dsr.buffers.windows import WindowSampling

__all__ = ["SequenceReplayBuffer", "TransitionWindows", "WindowSamples"]


# Defined here, not in a submodule, so that pickles (save_replay_buffer, checkpoints) name the class
# sb3_dsr.buffers.SequenceReplayBuffer, as they did when the buffer was one module: old pickles load, and new
# ones load in older checkouts.
class SequenceReplayBuffer(WindowSampling):
    """SB3's ``ReplayBuffer`` for channel-first uint8 frame stacks ``(frame_stack * c, H, W)``, newest frame last,
    that stores every frame once (each reuse verified against the pixels given to :meth:`add`, so any observation
    is stored exactly) and also samples windows of consecutive transitions of one episode. The arrays are
    allocated on the first :meth:`add`; a transition whose frames were overwritten is never sampled.

    :param buffer_size: Max number of transitions in the buffer (all envs together, as in SB3)
    :param observation_space: uint8 ``Box`` of shape ``(frame_stack * c, H, W)``
    :param action_space: Action space
    :param device: PyTorch device of the sampled tensors
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Must be False: this buffer already stores frames once
    :param handle_timeout_termination: Treat time-limit truncations as not terminal, as SB3 does
    :param frame_stack: Number of frames stacked along the channel axis
    :param frame_margin: Extra frame capacity, as a fraction of ``buffer_size``, for the additional frames of each
        episode's first observation: the ring holds ``ceil((1 + frame_margin) * buffer_size) + frame_stack * n_envs``
    """
