"""What one step of ``make train`` costs, and so how long the main job takes: measured in one process.

    python benchmarks/bench_train_budget.py [--rounds 6] [--batch-size 32] [--threads 1 2]

On DistractingDMC-reacher-easy-v0 with ``make train``'s settings (84x84 frames, action repeat 4, the hard
training videos, Table A1's networks, batch 32): an environment step, a gradient step of DrQDSR and of
DrQ, and acting on one observation (``predict``, what every training step and every evaluation step does),
for each torch thread count. The variants are interleaved round by round after a warm-up, so a busy phase
of a shared machine hits all of them alike; the table gives the median and [min - max] wall time, and the
process CPU time of the one-thread gradient step, which waiting for a busy CPU does not inflate. The last
line projects ``make train``'s wall time from the medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium as gym
import torch as th

import envs  # noqa: F401  (registers the environment IDs)
from sb3_dsr import DrQ, DrQDSR

ENV_ID = "DistractingDMC-reacher-easy-v0"
ENV_KWARGS = dict(action_repeat=4, distraction="hard", protocol="paper", videos="train")
POLICY_KWARGS = dict(net_arch=[1024, 1024], features_dim=50)


def _load() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


def _spread(values: list[float], scale: float = 1e3) -> str:
    return f"{statistics.median(values) * scale:.1f} [{min(values) * scale:.1f} - {max(values) * scale:.1f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=6, help="interleaved rounds after the warm-up")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--size", type=int, default=84, help="frame size (the mini grid uses 64)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to compare")
    parser.add_argument("--steps", type=int, default=2250, help="make train's STEPS, for the projection")
    parser.add_argument("--eval-freq", type=int, default=450, help="make train's EVAL_FREQ")
    parser.add_argument("--eval-episodes", type=int, default=5, help="make train's EVAL_EPISODES")
    args = parser.parse_args()
    print(f"machine load before (uptime): {_load()}")

    env = gym.make(ENV_ID, **ENV_KWARGS, size=args.size)
    obs, _ = env.reset(seed=0)
    models = {}
    for cls in (DrQDSR, DrQ):
        model = cls("CnnPolicy", env, batch_size=args.batch_size, buffer_size=5000, learning_starts=300,
                    policy_kwargs=POLICY_KWARGS, verbose=0, seed=0)  # fmt: skip
        model.learn(300)  # random steps fill the buffer
        model.train(gradient_steps=2, batch_size=args.batch_size)  # warm-up
        model.predict(obs, deterministic=True)
        models[cls.__name__] = model

    env_wall: list[float] = []
    gradient = {(name, n): [] for name in models for n in args.threads}
    gradient_cpu = {name: [] for name in models}
    acting = {n: [] for n in args.threads}
    for _ in range(args.rounds):
        start = time.perf_counter()
        for _ in range(20):
            env.step(env.action_space.sample())
        env_wall.append((time.perf_counter() - start) / 20)
        for n in args.threads:
            th.set_num_threads(n)
            for name, model in models.items():
                start, cpu = time.perf_counter(), time.process_time()
                model.train(gradient_steps=3, batch_size=args.batch_size)
                gradient[(name, n)].append((time.perf_counter() - start) / 3)
                if n == 1:
                    gradient_cpu[name].append((time.process_time() - cpu) / 3)
            start = time.perf_counter()
            for _ in range(10):
                models["DrQDSR"].predict(obs, deterministic=True)
            acting[n].append((time.perf_counter() - start) / 10)
    env.close()

    print(
        f"\n{args.rounds} interleaved rounds, {args.size}x{args.size}, batch {args.batch_size}, median [min - max] ms:\n"
    )
    print("| torch threads | DrQDSR gradient step | DrQ gradient step | acting (DrQDSR predict) |")
    print("|---|---|---|---|")
    for n in args.threads:
        print(f"| {n} | {_spread(gradient[('DrQDSR', n)])} | {_spread(gradient[('DrQ', n)])} | {_spread(acting[n])} |")
    print(f"\nenvironment step (render + 4 physics steps): {_spread(env_wall)} ms")
    for name, values in gradient_cpu.items():
        print(f"{name} gradient step, CPU time of the process with one thread: {_spread(values)} ms")

    n = min(args.threads, key=lambda k: statistics.median(gradient[("DrQDSR", k)]))
    step = statistics.median(gradient[("DrQDSR", n)]) + statistics.median(acting[n]) + statistics.median(env_wall)
    learning = max(args.steps - 1000, 0) * step
    evaluations = (
        (args.steps // args.eval_freq)
        * args.eval_episodes
        * 250
        * (statistics.median(acting[n]) + statistics.median(env_wall))
    )
    random_phase = min(args.steps, 1000) * statistics.median(env_wall)
    total = learning + evaluations + random_phase + 15.0  # start-up and summary, measured at about 15 s
    print(
        f"\nmake train STEPS={args.steps} EVAL_FREQ={args.eval_freq} EVAL_EPISODES={args.eval_episodes} THREADS={n}: "
        f"about {total / 60:.1f} min ({learning / 60:.1f} learning, {evaluations / 60:.1f} evaluating)"
    )
    print(f"machine load after (uptime): {_load()}")


if __name__ == "__main__":
    main()
