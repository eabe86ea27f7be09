"""Tests of the frame-once SequenceReplayBuffer against ground truth recorded from a frame-stacking env.

The env's frames carry unique pixels and its rewards are unique transition keys, so every sampled
transition or window can be looked up in what the env emitted and compared pixel by pixel.
"""

from __future__ import annotations

import math
import pickle
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_dsr import buffers
from sb3_dsr.buffers import SequenceReplayBuffer, WindowSamples

th.set_num_threads(1)

C, H, W = 3, 12, 12  # one RGB frame; stacks are (9, 12, 12): channel-first for SB3 (smallest axis first)
STACK = 3
KEY_BASE = 1_000_000  # reward = env_index * KEY_BASE + step index of that env: unique and exact in float32
ACTION_SPACE = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)


def seed_global_rng(seed: int) -> None:
    """The buffer samples from NumPy's global generator (the one SB3's set_random_seed seeds)."""
    np.random.seed(seed)  # noqa: NPY002


def frame_pixels(uid: int) -> np.ndarray:
    """A frame whose pixels are unique to ``uid`` (0 is reserved for the all-zero padding frame)."""
    frame = np.random.default_rng(uid).integers(0, 256, size=(C, H, W), dtype=np.uint8)
    frame.reshape(-1)[:4] = np.frombuffer(np.uint32(uid).tobytes(), dtype=np.uint8)
    return frame


class UniqueFrameStackEnv(gym.Env):
    """
    Emits stacks of ``STACK`` frames (channel-first, newest last) of unique frames. At reset the stack is
    the first frame repeated (``padding="repeat"``, gymnasium's FrameStackObservation default) or zeros
    and the first frame (``padding="zero"``, SB3's VecFrameStack). Episodes terminate with probability
    ``p_terminate`` per step and are truncated after ``max_steps``.
    """

    observation_space = spaces.Box(0, 255, (STACK * C, H, W), dtype=np.uint8)
    action_space = ACTION_SPACE

    def __init__(self, env_index: int, padding: str, p_terminate: float, max_steps: int) -> None:
        self.env_index = env_index
        self.padding = padding
        self.p_terminate = p_terminate
        self.max_steps = max_steps
        self.frame_count = 0
        self.step_count = 0
        self.rng = np.random.default_rng(1000 + env_index)
        self.stack: deque[np.ndarray] = deque(maxlen=STACK)
        self.episode_steps = 0

    def _new_frame(self) -> np.ndarray:
        self.frame_count += 1
        return frame_pixels(self.env_index * KEY_BASE + self.frame_count)

    def _obs(self) -> np.ndarray:
        return np.concatenate(list(self.stack), axis=0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        first = self._new_frame()
        pad = first if self.padding == "repeat" else np.zeros_like(first)
        self.stack.extend([pad] * (STACK - 1) + [first])
        self.episode_steps = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.stack.append(self._new_frame())
        reward = float(self.env_index * KEY_BASE + self.step_count)
        self.step_count += 1
        self.episode_steps += 1
        terminated = bool(self.rng.random() < self.p_terminate)
        truncated = self.episode_steps >= self.max_steps
        return self._obs(), reward, terminated, truncated, {}


@dataclass
class Transition:
    obs: np.ndarray
    next_obs: np.ndarray
    action: np.ndarray
    reward: float
    episode_end: bool
    timeout: bool
    episode: int
    oldest_frame_id: int  # id the buffer's frame ring should give to the oldest frame of obs (test model)


@dataclass
class Recorder:
    """Drives a DummyVecEnv like SB3's OffPolicyAlgorithm._store_transition and records ground truth."""

    n_envs: int
    padding: str = "repeat"
    p_terminate: float = 0.1
    max_steps: int = 12
    seed: int = 0
    timeline: list[list[Transition]] = field(default_factory=list)
    episodes_started: int = 0
    frames_model: int = 0  # frames the buffer should have written

    def __post_init__(self) -> None:
        self.venv = DummyVecEnv(
            [
                (lambda i=i: UniqueFrameStackEnv(i, self.padding, self.p_terminate, self.max_steps))
                for i in range(self.n_envs)
            ]
        )
        self.rng = np.random.default_rng(self.seed)
        self.timeline = [[] for _ in range(self.n_envs)]
        self.episode = [0] * self.n_envs
        self.restart()

    def restart(self) -> None:
        """Reset every env without an episode end in the buffer, as a new ``learn()`` call does."""
        self.obs = self.venv.reset()
        self.at_start = [True] * self.n_envs
        self.stack_ids: list[list[int]] = [[] for _ in range(self.n_envs)]
        if any(self.timeline):
            self.episode = [e + 1 for e in self.episode]

    def run(self, buffer: SequenceReplayBuffer, n_steps: int) -> None:
        for _ in range(n_steps):
            action = self.rng.uniform(-1, 1, size=(self.n_envs, 2)).astype(np.float32)
            new_obs, rewards, dones, infos = self.venv.step(action)
            next_obs = new_obs.copy()
            for i, done in enumerate(dones):
                if done:
                    next_obs[i] = infos[i]["terminal_observation"]
            buffer.add(self.obs, next_obs, action, rewards, dones, infos)
            for i in range(self.n_envs):
                self._model_frame_ids(i)
                self.timeline[i].append(
                    Transition(
                        obs=self.obs[i].copy(),
                        next_obs=next_obs[i].copy(),
                        action=action[i],
                        reward=float(rewards[i]),
                        episode_end=bool(dones[i]),
                        timeout=bool(infos[i]["TimeLimit.truncated"]),
                        episode=self.episode[i],
                        oldest_frame_id=self.oldest_id,
                    )
                )
                if dones[i]:
                    self.episode[i] += 1
                    self.at_start[i] = True
            self.obs = new_obs

    def _model_frame_ids(self, i: int) -> None:
        """Frame ids in the order the buffer assigns them: env by env, a new episode's distinct stack frames, then one."""
        if self.at_start[i]:
            self.episodes_started += 1
            distinct = 1 if self.padding == "repeat" else 2
            first = self.frames_model
            self.frames_model += distinct
            self.stack_ids[i] = [first] * (STACK - 1) + [first + distinct - 1]
            self.at_start[i] = False
        self.oldest_id = self.stack_ids[i][0]
        self.stack_ids[i] = [*self.stack_ids[i][1:], self.frames_model]
        self.frames_model += 1

    def lookup(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Env index and step index of each reward key."""
        keys = np.asarray(keys, dtype=np.int64)
        return keys // KEY_BASE, keys % KEY_BASE

    def retained(self, per_env: int) -> list[list[Transition]]:
        return [steps[-per_env:] for steps in self.timeline]


def make_buffer(n_envs: int, per_env: int, **kwargs: Any) -> SequenceReplayBuffer:
    return SequenceReplayBuffer(
        per_env * n_envs,
        UniqueFrameStackEnv.observation_space,
        ACTION_SPACE,
        device="cpu",
        n_envs=n_envs,
        frame_stack=STACK,
        **kwargs,
    )


def check_transitions(recorder: Recorder, samples: Any) -> np.ndarray:
    """Assert that every sampled transition is exactly what the env emitted; return the sampled keys."""
    assert samples.observations.dtype == th.uint8 and samples.next_observations.dtype == th.uint8
    assert samples.actions.dtype == th.float32
    assert samples.dones.shape == samples.rewards.shape == (len(samples.actions), 1)
    keys = np.rint(samples.rewards[:, 0].numpy()).astype(np.int64)
    envs, steps = recorder.lookup(keys)
    truth = [recorder.timeline[e][s] for e, s in zip(envs, steps, strict=True)]
    np.testing.assert_array_equal(samples.observations.numpy(), np.stack([t.obs for t in truth]))
    np.testing.assert_array_equal(samples.next_observations.numpy(), np.stack([t.next_obs for t in truth]))
    np.testing.assert_array_equal(samples.actions.numpy(), np.stack([t.action for t in truth]))
    expected_dones = [float(t.episode_end and not t.timeout) for t in truth]
    np.testing.assert_array_equal(samples.dones[:, 0].numpy(), expected_dones)
    return keys


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("padding", ["repeat", "zero"])
def test_sample_returns_exactly_the_emitted_transitions(n_envs: int, padding: str) -> None:
    per_env = 40
    buffer = make_buffer(n_envs, per_env, frame_margin=2.0)  # ring large enough to keep all
    recorder = Recorder(n_envs, padding=padding, p_terminate=0.08, max_steps=15)
    recorder.run(buffer, 130)  # wraps around three times

    assert buffer.full and buffer.size() == per_env and buffer.pos == 130 % per_env
    assert any(t.timeout for steps in recorder.timeline for t in steps)
    assert any(t.episode_end and not t.timeout for steps in recorder.timeline for t in steps)
    # Each frame once: one per transition plus the distinct frames of each episode's first stack.
    assert buffer.frames_stored == recorder.frames_model

    seed_global_rng(0)
    keys = check_transitions(recorder, buffer.sample(3000))
    retained = {int(t.reward) for steps in recorder.retained(per_env) for t in steps}
    assert set(keys.tolist()) == retained
    assert buffer.num_valid_transitions() == n_envs * per_env


def test_sample_is_uniform_over_envs_and_time() -> None:
    buffer = make_buffer(2, 40, frame_margin=2.0)
    recorder = Recorder(2, p_terminate=0.1)
    recorder.run(buffer, 100)
    seed_global_rng(1)
    keys = buffer.sample(20_000).rewards[:, 0].numpy().astype(np.int64)
    _, counts = np.unique(keys, return_counts=True)
    assert len(counts) == 80
    # 250 expected per transition, binomial sd ~15.7: 6.4 sd either side.
    assert counts.min() > 150 and counts.max() < 350


@pytest.mark.parametrize("padding", ["repeat", "zero"])
def test_overwritten_frames_are_never_sampled(padding: str) -> None:
    """Short episodes need more frames than the ring holds: exactly the transitions whose frames are
    gone (oldest first) must drop out, and the rest must still be exact."""
    n_envs, per_env = 2, 30
    buffer = make_buffer(n_envs, per_env, frame_margin=0.0)
    recorder = Recorder(n_envs, padding=padding, p_terminate=0.5, max_steps=6)
    recorder.run(buffer, 95)
    capacity = math.ceil(n_envs * per_env) + STACK * n_envs  # docs/buffer.md's ring size, margin 0
    assert buffer.frame_capacity == capacity
    assert buffer.frames_stored == recorder.frames_model
    oldest_alive = recorder.frames_model - capacity
    valid = {int(t.reward) for steps in recorder.retained(per_env) for t in steps if t.oldest_frame_id >= oldest_alive}
    assert 0 < len(valid) < n_envs * per_env
    assert buffer.num_valid_transitions() == len(valid)

    seed_global_rng(2)
    keys = check_transitions(recorder, buffer.sample(4000))
    assert set(keys.tolist()) == valid

    windows = buffer.sample_windows(500, 2)
    check_windows(recorder, windows, 2, per_env)
    assert {int(k) for k in windows.rewards.numpy().ravel()} <= valid


def expected_window_starts(recorder: Recorder, per_env: int, length: int, valid_keys: set | None = None) -> set:
    """Start keys of all windows of ``length`` consecutive retained transitions of one episode."""
    starts = set()
    for steps in recorder.retained(per_env):
        for k in range(len(steps) - length + 1):
            window = steps[k : k + length]
            if len({t.episode for t in window}) != 1:
                continue
            if valid_keys is not None and not all(int(t.reward) in valid_keys for t in window):
                continue
            starts.add(int(window[0].reward))
    return starts


def check_windows(recorder: Recorder, windows: WindowSamples, length: int, per_env: int) -> np.ndarray:
    """Assert every window is ``length`` consecutive retained transitions of one episode, exactly as
    emitted; return the start keys."""
    batch = len(windows.actions)
    assert windows.observations.shape == (batch, length + 1, STACK * C, H, W)
    assert windows.observations.dtype == th.uint8
    assert windows.actions.shape == (batch, length, 2) and windows.actions.dtype == th.float32
    for name in ("rewards", "dones", "episode_ends"):
        assert getattr(windows, name).shape == (batch, length)
        assert getattr(windows, name).dtype == th.float32
    keys = np.rint(windows.rewards.numpy()).astype(np.int64)
    envs, steps = recorder.lookup(keys)
    assert np.all(envs == envs[:, :1]), "a window mixes envs"
    assert np.all(np.diff(steps, axis=1) == 1), "a window is not consecutive in time (it crossed the write position)"
    observations = windows.observations.numpy()
    for b in range(batch):
        env_steps = recorder.timeline[envs[b, 0]]
        truth = [env_steps[s] for s in steps[b]]
        assert steps[b, 0] >= len(env_steps) - per_env, "a window uses a transition that was overwritten"
        assert len({t.episode for t in truth}) == 1, "a window crosses an episode boundary"
        expected_obs = np.stack([t.obs for t in truth] + [truth[-1].next_obs])
        np.testing.assert_array_equal(observations[b], expected_obs)
        np.testing.assert_array_equal(windows.actions[b].numpy(), np.stack([t.action for t in truth]))
        np.testing.assert_array_equal(windows.episode_ends[b].numpy(), [float(t.episode_end) for t in truth])
        np.testing.assert_array_equal(windows.dones[b].numpy(), [float(t.episode_end and not t.timeout) for t in truth])
    return keys[:, 0]


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("contiguous", [True, False])
def test_windows_are_consecutive_transitions_of_one_episode(n_envs: int, contiguous: bool) -> None:
    per_env, length = 40, 4
    buffer = make_buffer(n_envs, per_env, frame_margin=2.0)
    recorder = Recorder(n_envs, padding="zero", p_terminate=0.1, max_steps=12)
    recorder.run(buffer, 130)
    seed_global_rng(3)
    windows = buffer.sample_windows(1500, length, contiguous=contiguous)
    starts = check_windows(recorder, windows, length, per_env)
    expected = expected_window_starts(recorder, per_env, length)
    assert set(starts.tolist()) == expected
    assert buffer.num_valid_windows(length) == len(expected)
    if not contiguous:
        # The shared-frame view holds the same pixels as a contiguous gather of the same windows.
        seed_global_rng(3)
        dense = buffer.sample_windows(1500, length, contiguous=True)
        assert th.equal(windows.observations, dense.observations)


@pytest.mark.parametrize("rejection_rounds", [0, buffers.windows._MAX_REJECTION_ROUNDS])
def test_windows_with_episodes_about_as_short_as_the_window(
    rejection_rounds: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Most candidate starts cross an episode end. Both the rejection sampler and the exact enumeration
    it falls back to (forced with 0 rounds) must return every valid window and only those."""
    monkeypatch.setattr(buffers.windows, "_MAX_REJECTION_ROUNDS", rejection_rounds)
    per_env, length = 60, 3
    buffer = make_buffer(2, per_env, frame_margin=2.0)
    recorder = Recorder(2, p_terminate=0.6, max_steps=4)
    recorder.run(buffer, 80)
    expected = expected_window_starts(recorder, per_env, length)
    assert 0 < len(expected) < 2 * per_env // 4
    seed_global_rng(4)
    windows = buffer.sample_windows(600, length)
    starts = check_windows(recorder, windows, length, per_env)
    assert set(starts.tolist()) == expected


def _transition_windows_and_samples(buffer: SequenceReplayBuffer, batch: int, length: int, seed: int, contiguous: bool):
    seed_global_rng(seed)
    windows = buffer.sample_transition_windows(batch, length, contiguous=contiguous)
    seed_global_rng(seed)
    samples = buffer.sample(batch)
    return windows, samples


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("contiguous", [True, False])
def test_transition_windows_sample_exactly_what_sample_does_inside_episode_windows(
    n_envs: int, contiguous: bool
) -> None:
    """The critic's transitions of DrQDSR are sample()'s transitions, terminal ones included; each sits in a
    window of its own episode that starts at it, or ends where its episode (or the stored data) ends."""
    per_env, length, batch = 40, 3, 1200
    buffer = make_buffer(n_envs, per_env, frame_margin=2.0)
    recorder = Recorder(n_envs, padding="zero", p_terminate=0.15, max_steps=12)
    recorder.run(buffer, 130)
    windows, samples = _transition_windows_and_samples(buffer, batch, length, 5, contiguous)
    rows, offsets = th.arange(batch), windows.offsets
    assert windows.observations.shape == (batch, length + 1, STACK * C, H, W)
    assert windows.offsets.dtype == th.int64 and windows.valid.dtype == th.bool
    # The same draw as sample(): the same transitions, observation for observation.
    assert th.equal(windows.observations[rows, offsets], samples.observations)
    assert th.equal(windows.observations[rows, offsets + 1], samples.next_observations)
    assert th.equal(windows.actions[rows, offsets], samples.actions)
    assert th.equal(windows.rewards[rows, offsets], samples.rewards[:, 0])
    assert th.equal(windows.dones[rows, offsets], samples.dones[:, 0])
    keys = np.rint(windows.rewards.numpy()).astype(np.int64)
    envs, steps = recorder.lookup(keys)
    observations = windows.observations.numpy()
    for b in np.flatnonzero(windows.valid.numpy()):
        env_steps = recorder.timeline[envs[b, 0]]
        truth = [env_steps[s] for s in steps[b]]
        assert np.all(envs[b] == envs[b, 0]) and np.all(np.diff(steps[b]) == 1)
        assert len({t.episode for t in truth}) == 1, "a window crosses an episode end"
        assert steps[b, 0] >= len(env_steps) - per_env, "a window uses an overwritten transition"
        np.testing.assert_array_equal(observations[b], np.stack([t.obs for t in truth] + [truth[-1].next_obs]))
        t = steps[b, offsets[b]]
        if offsets[b] > 0:  # shifted back: the window ends at its episode's last stored transition
            last = steps[b, -1]
            assert env_steps[last].episode_end or last == len(env_steps) - 1
            assert last - t <= length - 1
        else:
            assert t + length - 1 < len(env_steps)
    # Terminal transitions reach the critic (most windows holding one were shifted back to end there).
    terminal = windows.dones[rows, offsets] == 1
    assert terminal.any() and (offsets[terminal] > 0).float().mean() > 0.5


def test_transitions_of_episodes_shorter_than_the_window_are_marked_invalid() -> None:
    per_env, length, batch = 60, 4, 600
    buffer = make_buffer(1, per_env, frame_margin=2.0)
    recorder = Recorder(1, p_terminate=0.0, max_steps=2)  # every episode has 2 transitions
    recorder.run(buffer, 40)
    for contiguous in (True, False):
        windows, samples = _transition_windows_and_samples(buffer, batch, length, 6, contiguous)
        assert not windows.valid.any() and th.equal(windows.offsets, th.zeros(batch, dtype=th.int64))
        assert th.equal(windows.observations[:, 0], samples.observations)
        assert th.equal(windows.observations[:, 1], samples.next_observations)
        if contiguous:  # later positions repeat the next observation (the shared-frame view may show others)
            for position in range(2, length + 1):
                assert th.equal(windows.observations[:, position], samples.next_observations)
        assert th.equal(windows.actions[:, 0], samples.actions)
    with pytest.raises(ValueError, match="no transition"):
        make_buffer(1, 10).sample_transition_windows(4, 3)


def test_window_errors() -> None:
    buffer = make_buffer(1, 50)
    with pytest.raises(ValueError, match="no window"):
        buffer.sample_windows(8, 2)  # empty
    recorder = Recorder(1, p_terminate=0.0, max_steps=100)
    recorder.run(buffer, 2)
    with pytest.raises(ValueError, match="no window of 3 consecutive transitions"):
        buffer.sample_windows(8, 3)
    with pytest.raises(ValueError, match="positive integer"):
        buffer.sample_windows(8, 0)
    assert buffer.sample_windows(8, 2).observations.shape[1] == 3

    one_step = make_buffer(1, 50)
    recorder = Recorder(1, p_terminate=1.0)  # every episode lasts one step
    recorder.run(one_step, 20)
    with pytest.raises(ValueError, match="no window of 2"):
        one_step.sample_windows(8, 2)
    check_windows(recorder, one_step.sample_windows(16, 1), 1, 50)


def test_env_restart_without_episode_end_splits_the_episode() -> None:
    """A reset that the buffer never saw as an episode end (a new learn() call) must not be bridged."""
    per_env, length = 80, 3
    buffer = make_buffer(2, per_env, frame_margin=2.0)
    recorder = Recorder(2, p_terminate=0.0, max_steps=1000)
    recorder.run(buffer, 20)
    recorder.restart()
    recorder.run(buffer, 20)
    expected = expected_window_starts(recorder, per_env, length)
    assert buffer.num_valid_windows(length) == len(expected) == 2 * 2 * (20 - length + 1)
    seed_global_rng(5)
    check_windows(recorder, buffer.sample_windows(600, length), length, per_env)
    check_transitions(recorder, buffer.sample(200))


def test_observations_that_are_not_frame_stacks_round_trip_at_the_full_capacity() -> None:
    """Next observations that are not shifted stacks are stored with all their frames; the ring grows once so
    that buffer_size transitions stay usable, and the warning says by how much."""
    rng = np.random.default_rng(6)
    buffer = make_buffer(1, 100, frame_margin=0.0)
    space = UniqueFrameStackEnv.observation_space
    observations = rng.integers(0, 256, size=(181, 1, *space.shape), dtype=np.uint8)
    actions = rng.uniform(-1, 1, size=(180, 1, 2)).astype(np.float32)
    capacity = buffer.frame_capacity
    with pytest.warns(UserWarning, match=r"buffer_size=100 transitions usable the frame ring grew from \d+ to \d+"):
        for t in range(180):
            buffer.add(observations[t], observations[t + 1], actions[t], np.array([t]), np.array([False]), [{}])
    assert buffer.frame_capacity >= STACK * 100 > capacity
    # All frames of the first stack and of every next observation are stored.
    assert buffer.frames_stored == STACK * 181
    assert buffer.num_valid_transitions() == 100  # the capacity asked for
    seed_global_rng(7)
    samples = buffer.sample(500)
    steps = samples.rewards[:, 0].numpy().astype(np.int64)
    assert steps.min() == 80 and steps.max() == 179
    np.testing.assert_array_equal(samples.observations.numpy(), observations[steps, 0])
    np.testing.assert_array_equal(samples.next_observations.numpy(), observations[steps + 1, 0])
    np.testing.assert_array_equal(samples.actions.numpy(), actions[steps, 0])
    for contiguous in (True, False):
        windows = buffer.sample_windows(100, 3, contiguous=contiguous)
        starts = windows.rewards[:, 0].numpy().astype(np.int64)
        expected = observations[starts[:, None] + np.arange(4), 0]
        np.testing.assert_array_equal(windows.observations.numpy(), expected)
    restored = pickle.loads(pickle.dumps(buffer))
    assert restored.frame_capacity == buffer.frame_capacity and restored.num_valid_transitions() == 100


def test_frames_lost_before_the_ring_grew_are_never_sampled() -> None:
    """A small ring overwrites frames before the fallback is detected; after growing, those stay dead."""
    rng = np.random.default_rng(8)
    buffer = make_buffer(1, 30, frame_margin=0.0)
    space = UniqueFrameStackEnv.observation_space
    observations = rng.integers(0, 256, size=(71, 1, *space.shape), dtype=np.uint8)
    with pytest.warns(UserWarning, match="frame ring grew"):
        for t in range(70):
            buffer.add(observations[t], observations[t + 1], np.zeros((1, 2)), np.array([t]), np.array([False]), [{}])
    seed_global_rng(9)
    samples = buffer.sample(300)
    steps = samples.rewards[:, 0].numpy().astype(np.int64)
    np.testing.assert_array_equal(samples.observations.numpy(), observations[steps, 0])
    np.testing.assert_array_equal(samples.next_observations.numpy(), observations[steps + 1, 0])


def test_discrete_actions_come_back_as_sb3_returns_them() -> None:
    from stable_baselines3.common.buffers import ReplayBuffer

    action_space = spaces.Discrete(5)
    ours = SequenceReplayBuffer(
        20, UniqueFrameStackEnv.observation_space, action_space, device="cpu", frame_stack=STACK
    )
    sb3 = ReplayBuffer(20, UniqueFrameStackEnv.observation_space, action_space, device="cpu")
    recorder = Recorder(1, p_terminate=0.0, max_steps=100)
    obs = recorder.venv.reset()
    for t in range(10):
        action = np.array([[t % 5]])
        next_obs, reward, done, infos = recorder.venv.step(np.zeros((1, 2), np.float32))
        for buffer in (ours, sb3):
            buffer.add(obs, next_obs, action, reward, done, infos)
        obs = next_obs
    seed_global_rng(1)
    ours_actions = ours.sample(8).actions
    seed_global_rng(1)
    sb3_actions = sb3.sample(8).actions
    assert ours_actions.dtype == sb3_actions.dtype == th.int64
    assert ours_actions.shape == sb3_actions.shape == (8, 1)
    assert ours.sample_windows(4, 2).actions.dtype == th.int64


def test_frame_stack_one_stores_one_frame_per_transition() -> None:
    space = spaces.Box(0, 255, (C, H, W), dtype=np.uint8)
    buffer = SequenceReplayBuffer(30, space, ACTION_SPACE, device="cpu", frame_stack=1)
    frames = np.stack([frame_pixels(i + 1) for i in range(31)])[:, None]
    for t in range(30):
        buffer.add(frames[t], frames[t + 1], np.zeros((1, 2)), np.array([t]), np.array([False]), [{}])
    assert buffer.frames_stored == 31
    samples = buffer.sample(64)
    steps = samples.rewards[:, 0].numpy().astype(np.int64)
    np.testing.assert_array_equal(samples.next_observations.numpy(), frames[steps + 1, 0])


FRAME_9x84x84 = spaces.Box(0, 255, (9, 84, 84), dtype=np.uint8)


@pytest.mark.parametrize(
    ("observation_space", "action_dim"),
    [(FRAME_9x84x84, 6), (spaces.Box(0, 255, (9, 84, 252), dtype=np.uint8), 2)],
)
def test_bytes_per_transition_at_full_size(observation_space: spaces.Box, action_dim: int) -> None:
    action_space = spaces.Box(-1, 1, (action_dim,), dtype=np.float32)
    frame_bytes = math.prod(observation_space.shape) // 3
    per_transition = SequenceReplayBuffer.projected_nbytes(100_000, observation_space, action_space) / 100_000
    assert per_transition <= 1.1 * frame_bytes


def test_nbytes_matches_projection_and_allocation_is_lazy() -> None:
    action_space = spaces.Box(-1, 1, (6,), dtype=np.float32)
    big = SequenceReplayBuffer(100_000, FRAME_9x84x84, action_space, device="cpu")
    assert big.nbytes == 0
    # A fresh buffer pickles as little more than its observation space (no frame arrays).
    assert len(pickle.dumps(big)) < len(pickle.dumps(FRAME_9x84x84)) + 20_000

    small = SequenceReplayBuffer(64, FRAME_9x84x84, action_space, device="cpu", n_envs=2)
    assert small.nbytes == 0
    obs = np.zeros((2, 9, 84, 84), dtype=np.uint8)
    small.add(obs, obs, np.zeros((2, 6)), np.zeros(2), np.zeros(2), [{}, {}])
    projected = SequenceReplayBuffer.projected_nbytes(64, FRAME_9x84x84, action_space, n_envs=2)
    assert small.nbytes == projected
    frames = math.ceil(1.05 * 64) + 3 * 2
    assert small.frames.shape == (frames, 3, 84, 84)


def test_pickle_round_trip_and_continuation() -> None:
    buffer = make_buffer(2, 30)
    recorder = Recorder(2, p_terminate=0.1)
    recorder.run(buffer, 45)
    restored = pickle.loads(pickle.dumps(buffer))
    for name in ("frames", "obs_frame_ids", "next_obs_frame_ids", "actions", "rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(restored, name), getattr(buffer, name))
    assert (restored.pos, restored.full, restored.size()) == (buffer.pos, buffer.full, buffer.size())
    for a, b in ((buffer, restored), (restored, buffer)):
        seed_global_rng(8)
        first = a.sample_windows(64, 3)
        seed_global_rng(8)
        second = b.sample_windows(64, 3)
        assert all(th.equal(x, y) for x, y in zip(first, second, strict=True))
    # Both continue the same episodes: the frame sharing state survives pickling.
    recorder.run(Tee(buffer, restored), 10)
    assert restored.frames_stored == buffer.frames_stored
    for name in ("frames", "obs_frame_ids", "next_obs_frame_ids", "episode_ids"):
        np.testing.assert_array_equal(getattr(restored, name), getattr(buffer, name))
    check_transitions(recorder, restored.sample(300))


def test_pickle_of_a_partly_filled_buffer_holds_only_its_contents() -> None:
    buffer = make_buffer(2, 2000)
    recorder = Recorder(2, p_terminate=0.1)
    recorder.run(buffer, 40)
    payload = pickle.dumps(buffer)
    written = buffer.frames_stored * buffer.frames[0].nbytes
    assert len(payload) < 2 * written + 100_000 < buffer.nbytes / 10
    restored = pickle.loads(payload)
    assert restored.nbytes == buffer.nbytes
    for name in ("frames", "obs_frame_ids", "next_obs_frame_ids", "actions", "rewards", "episode_ids"):
        np.testing.assert_array_equal(getattr(restored, name), getattr(buffer, name))
    recorder.run(Tee(buffer, restored), 10)
    np.testing.assert_array_equal(restored.frames, buffer.frames)
    check_transitions(recorder, restored.sample(200))


class Tee:
    """Adds every transition to several buffers."""

    def __init__(self, *buffers: SequenceReplayBuffer) -> None:
        self.buffers = buffers

    def add(self, *args: Any) -> None:
        for buffer in self.buffers:
            buffer.add(*args)


def test_reset_empties_and_keeps_working() -> None:
    buffer = make_buffer(2, 25)
    recorder = Recorder(2)
    recorder.run(buffer, 40)
    nbytes = buffer.nbytes
    buffer.reset()
    assert buffer.size() == 0 and not buffer.full and buffer.frames_stored == 0
    assert buffer.nbytes == nbytes
    with pytest.raises(ValueError, match="no transition"):
        buffer.sample(4)
    recorder.restart()
    start = [len(steps) for steps in recorder.timeline]
    recorder.run(buffer, 10)
    keys = check_transitions(recorder, buffer.sample(200))
    envs, steps = recorder.lookup(keys)
    assert np.all(steps >= np.array(start)[envs])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"observation_space": spaces.Discrete(4)}, "Box observation space"),
        ({"observation_space": spaces.Dict({"image": FRAME_9x84x84})}, "Dict observation spaces"),
        ({"observation_space": spaces.Box(0, 1, (9, 84, 84), dtype=np.float32)}, "dtype float32"),
        ({"observation_space": spaces.Box(0, 255, (8, 84, 84), dtype=np.uint8)}, "not divisible by frame_stack=3"),
        ({"observation_space": spaces.Box(0, 255, (84,), dtype=np.uint8)}, "channel-first image stacks"),
        ({"optimize_memory_usage": True}, "unnecessary"),
        ({"frame_stack": 0}, "frame_stack must be a positive integer"),
        ({"frame_margin": -0.1}, "frame_margin must be"),
        ({"buffer_size": 0}, "buffer_size must be"),
    ],
)
def test_bad_arguments_are_refused(kwargs: dict, match: str) -> None:
    arguments = {"buffer_size": 100, "observation_space": FRAME_9x84x84, "action_space": ACTION_SPACE}
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=match):
        SequenceReplayBuffer(**arguments)


def test_bad_observations_in_add_are_refused() -> None:
    buffer = make_buffer(1, 10)
    action, reward, done = np.zeros((1, 2)), np.zeros(1), np.zeros(1)
    floats = np.full((1, STACK * C, H, W), 0.5, dtype=np.float32)
    with pytest.raises(ValueError, match="not uint8 pixels"):
        buffer.add(floats, floats, action, reward, done, [{}])
    wrong = np.zeros((2, STACK * C, H, W), dtype=np.uint8)
    with pytest.raises(ValueError, match=r"expected \(n_envs, \*observation_space.shape\)"):
        buffer.add(wrong, wrong, action, reward, done, [{}])


def test_sac_trains_saves_and_loads_with_the_buffer(tmp_path: Any) -> None:
    env = DummyVecEnv([lambda: UniqueFrameStackEnv(0, "zero", p_terminate=0.05, max_steps=20)])
    kwargs = dict(
        buffer_size=100,
        learning_starts=40,
        batch_size=8,
        policy_kwargs=dict(net_arch=[16, 16]),
        replay_buffer_class=SequenceReplayBuffer,
        device="cpu",
        seed=0,
    )
    model = SAC("MlpPolicy", env, **kwargs)
    model.learn(120)
    buffer = model.replay_buffer
    assert isinstance(buffer, SequenceReplayBuffer)
    assert buffer.full and buffer.size() == 100 and model._n_updates == 80
    # One frame per transition plus two per episode start (zero padding); SB3 stores 6 per transition.
    assert buffer.frames_stored < 2 * 120

    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = SAC("MlpPolicy", env, **kwargs)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    seed_global_rng(9)
    first = buffer.sample(16)
    seed_global_rng(9)
    second = other.replay_buffer.sample(16)
    assert all(th.equal(x, y) for x, y in zip(first[:5], second[:5], strict=True))
    # What SAC stored comes back as frame stacks: next_obs is obs shifted by one frame.
    assert np.array_equal(first.next_observations.numpy()[:, :-C], first.observations.numpy()[:, C:])

    model.save(tmp_path / "model.zip")
    loaded = SAC.load(tmp_path / "model.zip", device="cpu")
    assert isinstance(loaded.replay_buffer, SequenceReplayBuffer) and loaded.replay_buffer.nbytes == 0


def test_vec_normalize_rewards_are_normalized_like_sb3() -> None:
    buffer = make_buffer(1, 40, frame_margin=2.0)
    recorder = Recorder(1, p_terminate=0.1)
    recorder.run(buffer, 30)
    normalizer = VecNormalize(recorder.venv, norm_obs=False, norm_reward=True, clip_reward=1e9)
    normalizer.ret_rms.var = np.array(4.0)
    samples = buffer.sample(64, env=normalizer)
    # Rewards come back divided by sqrt(var + eps) = 2: doubling them recovers the keys.
    check_transitions(recorder, samples._replace(rewards=samples.rewards * 2))
    windows = buffer.sample_windows(16, 3, env=normalizer)
    check_windows(recorder, windows._replace(rewards=windows.rewards * 2), 3, 40)
