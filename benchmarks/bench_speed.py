"""Gradient steps per second at batch 256 on synthetic 9x84x84 data, every variant in one process.

    python benchmarks/bench_speed.py [--steps 6] [--batch-size 256] [--only drq_fast,...]

Prints a Markdown table: steps/s, ms/step and the ratio to stock ``SAC("CnnPolicy")``. Each variant
trains on the same synthetic replay data; variants are timed in an interleaved order (round robin),
so that a slow phase of a shared machine hits all of them alike.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import configure

from sb3_dsr import DrQ
from sb3_dsr.drq.policies import PixelEncoder


class SyntheticPixelEnv(gym.Env):
    """Only the spaces matter: the replay buffer is filled directly."""

    def __init__(self, shape: tuple[int, int, int] = (9, 84, 84), action_dim: int = 6) -> None:
        self.observation_space = spaces.Box(0, 255, shape, dtype=np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def fill_buffer(model: BaseAlgorithm, n_transitions: int, episode_length: int = 100, seed: int = 0) -> None:
    """Synthetic episodes of real frame stacks (newest frame last), as an env would emit them."""
    rng = np.random.default_rng(seed)
    space = model.observation_space
    channels, height, width = space.shape
    frame_channels = channels // 3
    action_dim = model.action_space.shape[0]
    frames = [rng.integers(0, 256, (frame_channels, height, width), dtype=np.uint8)] * 3
    for step in range(n_transitions):
        obs = np.concatenate(frames)[None]
        frames = [*frames[1:], rng.integers(0, 256, (frame_channels, height, width), dtype=np.uint8)]
        next_obs = np.concatenate(frames)[None]
        end = (step + 1) % episode_length == 0
        info = {"TimeLimit.truncated": True, "terminal_observation": next_obs[0]} if end else {}
        model.replay_buffer.add(
            obs,
            next_obs,
            rng.uniform(-1, 1, (1, action_dim)).astype(np.float32),
            rng.normal(size=1).astype(np.float32),
            np.array([end]),
            [info],
        )
        if end:
            frames = [rng.integers(0, 256, (frame_channels, height, width), dtype=np.uint8)] * 3


@dataclass
class Variant:
    name: str
    build: Callable[[gym.Env], BaseAlgorithm]
    note: str
    compile_encoder: bool = False


def drq(n_augs: int, precision: str, channels_last: bool, **kwargs) -> Callable[[gym.Env], BaseAlgorithm]:
    def build(env: gym.Env) -> BaseAlgorithm:
        return DrQ(
            "CnnPolicy",
            env,
            buffer_size=4000,
            n_q_augs=n_augs,
            n_target_augs=n_augs,
            policy_kwargs=dict(encoder_kwargs=dict(precision=precision, channels_last=channels_last)),
            **kwargs,
        )

    return build


def variants() -> list[Variant]:
    drq_encoder_fp32 = dict(
        features_extractor_class=PixelEncoder,
        features_extractor_kwargs=dict(features_dim=50, precision="fp32", channels_last=False),
        net_arch=[1024, 1024],
    )
    result = [
        Variant("sac_naturecnn", lambda env: SAC("CnnPolicy", env, buffer_size=4000), "stock SAC('CnnPolicy')"),
        Variant(
            "sac_drq_encoder",
            lambda env: SAC("CnnPolicy", env, buffer_size=4000, policy_kwargs=drq_encoder_fp32),
            "stock SAC, DrQ encoder as separate actor/critic extractors, fp32",
        ),
        Variant("drq_k1_fp32", drq(1, "fp32", False), "DrQ K=M=1, fp32 NCHW"),
        Variant("drq_k1_fast", drq(1, "bf16", True), "DrQ K=M=1, bf16 autocast + channels_last"),
        Variant("drq_k2_fp32", drq(2, "fp32", False), "DrQ K=M=2, fp32 NCHW"),
        Variant("drq_k2_fp32_cl", drq(2, "fp32", True), "DrQ K=M=2, fp32 + channels_last"),
        Variant("drq_k2_bf16", drq(2, "bf16", False), "DrQ K=M=2, bf16 autocast NCHW"),
        Variant("drq_k2_default", drq(2, "auto", True), "DrQ K=M=2 defaults (auto: bf16 here + channels_last)"),
        Variant(
            "drq_k2_compiled", drq(2, "auto", True), "DrQ K=M=2 defaults + torch.compile(encoder)", compile_encoder=True
        ),
    ]
    try:
        from sb3_dsr import DrQDSR

        result.append(
            Variant(
                "drq_dsr_k2_default",
                lambda env: DrQDSR("CnnPolicy", env, buffer_size=4000),
                "DrQDSR K=M=2 defaults (paper preset)",
            )
        )
    except (ImportError, AttributeError):
        pass
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=6, help="timed gradient steps per round")
    parser.add_argument("--rounds", type=int, default=2, help="round-robin rounds (the best round counts)")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--only", default="", help="comma-separated variant names")
    args = parser.parse_args()

    th.manual_seed(0)
    chosen = [v for v in variants() if not args.only or v.name in args.only.split(",")]
    models: dict[str, BaseAlgorithm] = {}
    for variant in chosen:
        model = variant.build(SyntheticPixelEnv())
        model.set_logger(configure(folder=None, format_strings=[]))
        fill_buffer(model, 1000)
        if variant.compile_encoder:
            encoder = model.policy.encoder
            encoder.forward = th.compile(encoder.forward, dynamic=False)
        model.train(gradient_steps=2, batch_size=args.batch_size)  # warm-up (and compilation)
        models[variant.name] = model

    best: dict[str, float] = {name: float("inf") for name in models}
    for _ in range(args.rounds):
        for name, model in models.items():
            start = time.perf_counter()
            model.train(gradient_steps=args.steps, batch_size=args.batch_size)
            best[name] = min(best[name], (time.perf_counter() - start) / args.steps)

    print(f"\nbatch {args.batch_size}, 9x84x84, torch {th.__version__}, {th.get_num_threads()} threads")
    print("| variant | what | steps/s | ms/step | x stock SAC | x SAC+DrQ encoder |")
    print("|---|---|---:|---:|---:|---:|")
    base = best.get("sac_naturecnn")
    equal_work = best.get("sac_drq_encoder")
    for variant in chosen:
        seconds = best[variant.name]
        ratio = f"{base / seconds:.2f}" if base else "-"
        ratio_eq = f"{equal_work / seconds:.2f}" if equal_work else "-"
        print(f"| {variant.name} | {variant.note} | {1 / seconds:.2f} | {1000 * seconds:.0f} | {ratio} | {ratio_eq} |")
    if "drq_dsr_k2_default" in best and "drq_k2_default" in best:
        print(
            f"\nDrQDSR step / DrQ step at the same settings: {best['drq_dsr_k2_default'] / best['drq_k2_default']:.2f}x"
        )


if __name__ == "__main__":
    main()
