"""Memory and speed of SequenceReplayBuffer against SB3's ReplayBuffer.

Prints two tables:

1. bytes per stored transition at ``--size`` transitions: SB3's ReplayBuffer computed from the shapes
   of the arrays it allocates (100,000 x 9x84x84 would take 11.8 GiB, so it is not allocated), and
   SequenceReplayBuffer from ``projected_nbytes`` and from a real filled buffer (``nbytes`` and the
   process's resident memory growth);
2. time per call of ``add``, ``sample(batch)`` and ``sample_windows(batch, length)``, measured side by
   side in one process, interleaved, with a plain copy of the same number of output bytes as the
   memory-bandwidth floor. SB3's buffer is timed at ``--sb3-size`` transitions (it fits in memory);
   ours at both sizes.

Usage: ``python benchmarks/bench_memory.py [--size 100000] [--sb3-size 5000] [--batch 256] [--length 4]``
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_dsr.buffers import SequenceReplayBuffer

try:  # optional (SB3 does not require it): only for the resident-memory row
    import psutil
except ImportError:  # pragma: no cover
    psutil = None

th.set_num_threads(1)


def sb3_nbytes(buffer_size: int, observation_space: spaces.Box, action_dim: int) -> int:
    """Bytes of the arrays SB3's ReplayBuffer allocates (observations, next_observations, actions,
    rewards, dones, timeouts), from their shapes and dtypes as in its constructor."""
    obs = math.prod(observation_space.shape) * np.dtype(observation_space.dtype).itemsize
    return buffer_size * (2 * obs + action_dim * 4 + 3 * 4)


class FrameSource:
    """Frame stacks of a fake episode stream: a pool of distinct random frames cycled in order, the
    first frame repeated at each reset, episodes truncated every ``episode_steps`` steps."""

    def __init__(self, frame_shape: tuple[int, int, int], stack: int, episode_steps: int, action_dim: int):
        rng = np.random.default_rng(0)
        self.pool = rng.integers(0, 256, size=(97, *frame_shape), dtype=np.uint8)
        self.stack = stack
        self.episode_steps = episode_steps
        self.action = rng.uniform(-1, 1, size=(1, action_dim)).astype(np.float32)
        self.frame = 0
        self.step_in_episode = 0
        self.obs = self._reset()

    def _stack(self, frames: list[int]) -> np.ndarray:
        return np.concatenate([self.pool[i % len(self.pool)] for i in frames], axis=0)[None]

    def _reset(self) -> np.ndarray:
        self.frames = [self.frame] * self.stack
        self.frame += 1
        self.step_in_episode = 0
        return self._stack(self.frames)

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """One transition in SB3's add() format; advances the stream."""
        self.frames = [*self.frames[1:], self.frame]
        self.frame += 1
        self.step_in_episode += 1
        next_obs = self._stack(self.frames)
        truncated = self.step_in_episode >= self.episode_steps
        transition = (self.obs, next_obs, self.action, np.ones(1), np.array([truncated]))
        infos = [{"TimeLimit.truncated": truncated}]
        self.obs = self._reset() if truncated else next_obs
        return (*transition, infos)


def fill(buffer: ReplayBuffer, source: FrameSource, n: int) -> None:
    """Add ``n`` transitions of ``source``."""
    for _ in range(n):
        buffer.add(*source.step())


def time_add(buffer: ReplayBuffer, source: FrameSource, n: int) -> float:
    """Median seconds per add() over ``n`` fresh transitions (generation excluded)."""
    transitions = [source.step() for _ in range(n)]
    times = []
    for transition in transitions:
        start = time.perf_counter()
        buffer.add(*transition)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def interleaved(functions: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median seconds per call of each function, calls interleaved round-robin (after one warm-up)."""
    for function in functions.values():
        function()
    times: dict[str, list[float]] = {name: [] for name in functions}
    for _ in range(repeats):
        for name, function in functions.items():
            start = time.perf_counter()
            function()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=int, default=100_000, help="transitions in our buffer")
    parser.add_argument("--sb3-size", type=int, default=5_000, help="transitions in SB3's (allocated) buffer")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--length", type=int, default=4, help="transitions per window")
    parser.add_argument("--shape", default="9x84x84", help="stacked observation shape C x H x W")
    parser.add_argument("--stack", type=int, default=3)
    parser.add_argument("--action-dim", type=int, default=6)
    parser.add_argument("--episode-steps", type=int, default=250, help="DMC: 1000 / action repeat 4")
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()

    shape = tuple(int(x) for x in args.shape.split("x"))
    observation_space = spaces.Box(0, 255, shape, dtype=np.uint8)
    action_space = spaces.Box(-1, 1, (args.action_dim,), dtype=np.float32)
    frame_shape = (shape[0] // args.stack, *shape[1:])
    frame_bytes = math.prod(frame_shape)
    kwargs = dict(frame_stack=args.stack, device="cpu")

    print(
        f"observation {args.shape} uint8 ({args.stack} frames of {frame_bytes} B), action dim {args.action_dim}, "
        f"episodes of {args.episode_steps} steps, torch threads 1, {os.cpu_count()} CPUs"
    )

    # ---- memory
    rss_before = psutil.Process().memory_info().rss if psutil is not None else 0
    ours = SequenceReplayBuffer(args.size, observation_space, action_space, **kwargs)
    source = FrameSource(frame_shape, args.stack, args.episode_steps, args.action_dim)
    fill(ours, source, args.size)
    rss_growth = psutil.Process().memory_info().rss - rss_before if psutil is not None else 0
    projected = SequenceReplayBuffer.projected_nbytes(
        args.size, observation_space, action_space, frame_stack=args.stack
    )
    sb3 = sb3_nbytes(args.size, observation_space, args.action_dim)
    rows = [
        ("SB3 ReplayBuffer (from array shapes)", sb3),
        ("SequenceReplayBuffer, projected_nbytes", projected),
        ("SequenceReplayBuffer, nbytes after filling", ours.nbytes),
    ]
    if psutil is not None:
        rows.append(("SequenceReplayBuffer, RSS growth while filling", rss_growth))
    print(f"\nMemory at {args.size:,} transitions")
    print(
        f"| {'buffer':<48} | {'total GiB':>9} | {'B / transition':>14} | {'frames / transition':>19} | {'vs SB3':>6} |"
    )
    print(f"|{'-' * 50}|{'-' * 11}|{'-' * 16}|{'-' * 21}|{'-' * 8}|")
    for name, total in rows:
        per = total / args.size
        print(
            f"| {name:<48} | {total / 2**30:>9.2f} | {per:>14,.0f} | {per / frame_bytes:>19.3f} | {sb3 / total:>5.1f}x |"
        )
    print(
        f"valid transitions: {ours.num_valid_transitions():,} of {ours.size():,}; frames stored {ours.frames_stored:,} "
        f"in a ring of {ours.frame_capacity:,}"
    )

    # ---- speed
    small = SequenceReplayBuffer(args.sb3_size, observation_space, action_space, **kwargs)
    reference = ReplayBuffer(args.sb3_size, observation_space, action_space, device="cpu")
    for buffer in (small, reference):
        fill(buffer, FrameSource(frame_shape, args.stack, args.episode_steps, args.action_dim), args.sb3_size)
    add_times = {
        f"add(): SB3 ReplayBuffer, {args.sb3_size:,}": time_add(reference, source, 300),
        f"add(): SequenceReplayBuffer, {args.size:,}": time_add(ours, source, 300),
    }
    obs_bytes = math.prod(shape)
    sample_floor = np.empty(2 * args.batch * obs_bytes, dtype=np.uint8)
    window_floor = np.empty(args.batch * (args.length + 1) * obs_bytes, dtype=np.uint8)
    b, n = args.batch, args.length
    functions = {
        f"memcpy of sample()'s {2 * b * obs_bytes / 2**20:.0f} MiB (floor)": lambda: sample_floor.copy(),
        f"sample({b}): SB3 ReplayBuffer, {args.sb3_size:,}": lambda: reference.sample(b),
        f"sample({b}): ours, {args.sb3_size:,}": lambda: small.sample(b),
        f"sample({b}): ours, {args.size:,}": lambda: ours.sample(b),
        f"memcpy of windows' {b * (n + 1) * obs_bytes / 2**20:.0f} MiB (floor)": lambda: window_floor.copy(),
        f"sample_windows({b}, {n}): ours, {args.size:,}": lambda: ours.sample_windows(b, n),
        f"sample_windows({b}, {n}, contiguous=False): ours, {args.size:,}": (
            lambda: ours.sample_windows(b, n, contiguous=False)
        ),
    }
    times = add_times | interleaved(functions, args.repeats)
    print(f"\nTime per call (median; {args.repeats} interleaved repeats for sampling, 300 adds)")
    width = max(len(name) for name in times)
    print(f"| {'call':<{width}} | {'ms':>8} |")
    print(f"|{'-' * (width + 2)}|{'-' * 10}|")
    for name, seconds in times.items():
        print(f"| {name:<{width}} | {seconds * 1e3:>8.3f} |")
    sb3_sample = times[f"sample({b}): SB3 ReplayBuffer, {args.sb3_size:,}"]
    ours_sample = times[f"sample({b}): ours, {args.size:,}"]
    windows = times[f"sample_windows({b}, {n}): ours, {args.size:,}"]
    windows_view = times[f"sample_windows({b}, {n}, contiguous=False): ours, {args.size:,}"]
    window_memcpy = times[next(name for name in times if name.startswith("memcpy of windows"))]
    print(
        f"\nratios: sample() ours/SB3 {ours_sample / sb3_sample:.2f}; sample_windows / its memcpy floor "
        f"{windows / window_memcpy:.2f}; contiguous=False / contiguous {windows_view / windows:.2f}"
    )


if __name__ == "__main__":
    main()
