"""Training-step cost of every algorithm variant, side by side in one process, as medians of interleaved rounds.

    python benchmarks/bench_speed.py [--rounds 5] [--steps 2] [--batch-size 256] [--only drq,sac] [--no-flops]
    python benchmarks/bench_speed.py --batch-size 32 --size 64 --only drq,drq_dsr_paper,drq_dsr_joint \
        --precision fp32 --threads 1 --no-flops

Each variant trains on the same kind of synthetic replay data (9x84x84 frame stacks, or 9 x size x size with
``--size``, 6-dim actions; ``--precision`` sets the encoder precision of DrQ and DrQDSR variants). After a
warm-up, ``--rounds`` rounds run every variant in turn (interleaved, so that a slow phase of a shared machine
hits all of them alike); a round times ``--steps`` gradient steps (``train(gradient_steps)``; DrQDSR "reference"
does two minibatches per step, as the authors' code does per agent step; CURL and PAD appear at their own
defaults and on DrQ's K=M=2 step, and PAD's SS update runs every second step, so keep ``--steps`` even). The
table gives per variant the
median seconds per step and the min-max over rounds, the ratio of medians to stock ``SAC("CnnPolicy")``, the
FLOPs of one step (counted by torch's FlopCounterMode from the layer shapes of the step's own operations) and
the achieved GFLOP/s; then the encoder alone, as a share of the measured bf16 and fp32 GEMM peak, and the
ratios the project's targets are about. The CPU load is printed before and after.

Our algorithms switch glibc's malloc to keep freed memory when they train on a CPU (sb3_dsr/common/cpu_fast.py);
stock SAC and the authors' pattern run with glibc's default, as they would in their own processes: the setting
is switched before each variant's round (with one untimed step after each switch).

The authors' per-agent-step pattern is re-expressed in ``../shared/anchors/reference_step_cost.py`` beside a
checkout of this repository; when that file is present it is a row ("authors_reference"), else the row is
skipped with a note.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure
from torch.utils import flop_counter
from torch.utils.flop_counter import FlopCounterMode

import sb3_dsr
from sb3_dsr import DrQ, DrQDSR
from sb3_dsr.drq.policies import PixelEncoder, resolve_autocast_dtype

try:
    from sb3_dsr.common.cpu_fast import set_malloc_reuse
except ImportError:  # an older checkout of this repository (for "before" figures)
    try:
        from sb3_dsr.common.memory import set_malloc_reuse
    except ImportError:  # older still: malloc is left as it is

        def set_malloc_reuse(enabled: bool) -> bool:
            return False


def _encoder_kwargs(**kwargs: object) -> dict[str, object]:
    """The PixelEncoder options this checkout has (an older one lacks some)."""
    parameters = inspect.signature(PixelEncoder.__init__).parameters
    return {key: value for key, value in kwargs.items() if key in parameters}


REFERENCE_STEP_COST = Path(__file__).resolve().parents[2] / "shared" / "anchors" / "reference_step_cost.py"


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


def fill_buffer(model, n_transitions: int, episode_length: int = 100, seed: int = 0) -> None:
    """Synthetic episodes of real frame stacks (newest frame last), as an env would emit them."""
    rng = np.random.default_rng(seed)
    channels, height, width = model.observation_space.shape
    frame_channels = channels // 3
    action_dim = model.action_space.shape[0]

    def frame() -> np.ndarray:
        return rng.integers(0, 256, (frame_channels, height, width), dtype=np.uint8)

    frames = [frame()] * 3
    for step in range(n_transitions):
        obs = np.concatenate(frames)[None]
        frames = [*frames[1:], frame()]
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
            frames = [frame()] * 3


@dataclass
class Variant:
    name: str
    note: str
    build: Callable[[int, tuple[int, int, int]], Callable[[], None]]  # (batch size, obs shape) -> one timed step
    ours: bool = True  # ours train with the freed-memory reuse that DrQ switches on; the others with glibc's default


def _model_step(model, batch_size: int) -> Callable[[], None]:
    model.set_logger(configure(folder=None, format_strings=[]))
    fill_buffer(model, 1000)
    return lambda: model.train(gradient_steps=1, batch_size=batch_size)


Builder = Callable[[int, tuple[int, int, int]], Callable[[], None]]


def _sac(batch: int, shape: tuple[int, int, int]) -> Callable[[], None]:
    return _model_step(SAC("CnnPolicy", SyntheticPixelEnv(shape), buffer_size=4000), batch)


def _drq(**encoder: object) -> Builder:
    def build(batch: int, shape: tuple[int, int, int]) -> Callable[[], None]:
        kwargs = dict(policy_kwargs=dict(encoder_kwargs=_encoder_kwargs(**encoder))) if encoder else {}
        return _model_step(DrQ("CnnPolicy", SyntheticPixelEnv(shape), buffer_size=4000, **kwargs), batch)

    return build


def _drq_dsr(dsr_kwargs: str | dict[str, object], **encoder: object) -> Builder:
    def build(batch: int, shape: tuple[int, int, int]) -> Callable[[], None]:
        kwargs = dict(policy_kwargs=dict(encoder_kwargs=_encoder_kwargs(**encoder))) if encoder else {}
        env = SyntheticPixelEnv(shape)
        return _model_step(DrQDSR("CnnPolicy", env, buffer_size=4000, dsr_kwargs=dsr_kwargs, **kwargs), batch)

    return build


def _baseline(name: str, **kwargs: object) -> Builder:
    def build(batch: int, shape: tuple[int, int, int]) -> Callable[[], None]:
        cls = getattr(sb3_dsr, name)
        return _model_step(cls("CnnPolicy", SyntheticPixelEnv(shape), buffer_size=4000, **kwargs), batch)

    return build


def _authors_reference(batch: int, shape: tuple[int, int, int]) -> Callable[[], None]:
    if shape != (9, 84, 84):
        raise ValueError("the authors' pattern is written for 9x84x84 observations: leave --size at 84")
    spec = importlib.util.spec_from_file_location("reference_step_cost", REFERENCE_STEP_COST)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.make_reference(batch)


def variants(precision: str | None = None) -> list[Variant]:
    """Every row; ``precision`` (None: each variant's default, "auto") sets the DrQ / DrQDSR encoders'."""
    encoder = {} if precision is None else dict(precision=precision)
    shown = precision or "auto"
    rows = [
        Variant("sac", "stock SAC('CnnPolicy'): NatureCNN, separate actor/critic extractors", _sac, ours=False),
        Variant("drq", f"DrQ K=M=2 defaults (precision {shown}, channels_last, fused conv+ReLU)", _drq(**encoder)),
        Variant(
            "drq_fp32",
            "DrQ K=M=2, fp32, NCHW, unfused",
            _drq(precision="fp32", channels_last=False, fused_conv_relu=False),
        ),
        Variant(
            "drq_dsr_paper",
            f'DrQDSR "paper" K=M=2 defaults (1 minibatch/step, encoder_update="separate", precision {shown})',
            _drq_dsr("paper", **encoder),
        ),
        Variant(
            "drq_dsr_joint",
            f'DrQDSR "paper" with encoder_update="joint" (one backward of critic + DSR loss, precision {shown})',
            _drq_dsr({"encoder_update": "joint"}, **encoder),
        ),
        Variant(
            "drq_dsr_reference",
            f'DrQDSR "reference" (2 minibatches/step, separate updates, precision {shown})',
            _drq_dsr("reference", **encoder),
        ),
    ]
    if hasattr(sb3_dsr, "__all__") and "CURL" in sb3_dsr.__all__:  # an older checkout has no baselines
        rows += [
            Variant(
                "curl", "CURL defaults (K=M=1, contrastive update every step, 2 encoder optimisers)", _baseline("CURL")
            ),
            Variant(
                "curl_drq_backbone",
                "CURL with DrQ's K=M=2 and features 50 (the auxiliary loss's cost on DrQ's step)",
                _baseline("CURL", n_target_augs=2, n_q_augs=2),
            ),
            Variant("pad", "PAD defaults (K=M=1, features 100, SS update every 2nd step)", _baseline("PAD")),
            Variant(
                "pad_drq_backbone",
                "PAD with DrQ's K=M=2 and features 50",
                _baseline("PAD", n_target_augs=2, n_q_augs=2, policy_kwargs=dict(features_dim=50)),
            ),
        ]
    if REFERENCE_STEP_COST.is_file():
        rows.append(
            Variant(
                "authors_reference",
                "the authors' pattern per agent step (2 minibatches, fp32)",
                _authors_reference,
                ours=False,
            )
        )
    else:
        print(f"note: {REFERENCE_STEP_COST} not found: the authors_reference row is skipped")
    return rows


def _register_fused_convolution_flops() -> None:
    """Teach torch's FlopCounterMode oneDNN's fused convolution + ReLU (the encoder's CPU fast path), which it does
    not know: the convolution's FLOPs from its shapes, as for ``aten.convolution``."""
    op = getattr(th.ops.mkldnn, "_convolution_pointwise", None)
    if op is None or op in flop_counter.flop_registry or op.default in flop_counter.flop_registry:
        return

    @flop_counter.register_flop_formula(op)
    def _fused_convolution_flop(
        x_shape, w_shape, bias_shape, padding, stride, dilation, groups, *args, out_shape=None, **kwargs
    ):  # noqa: E501
        return flop_counter.conv_flop_count(x_shape, w_shape, out_shape, transposed=False)


def count_flops(step: Callable[[], None]) -> float:
    """FLOPs of one call of ``step`` (matmuls and convolutions, forward and backward), by torch's counter."""
    _register_fused_convolution_flops()
    counter = FlopCounterMode(display=False)
    with counter:
        step()
    return float(counter.get_total_flops())


def gemm_peak(dtype: th.dtype, n: int = 2048, rounds: int = 5) -> float:
    """Measured matmul throughput (FLOP/s) of n x n by n x n in ``dtype``, the median of ``rounds``."""
    a, b = th.randn(n, n).to(dtype), th.randn(n, n).to(dtype)
    a @ b
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * n**3 / statistics.median(times)


def encoder_throughput(batch: int, rounds: int, **kwargs: object) -> tuple[float, float]:
    """(FLOPs, median seconds) of the DrQ encoder's forward + backward on ``batch`` 9x84x84 images."""
    encoder = PixelEncoder(spaces.Box(0, 255, (9, 84, 84), np.uint8), **_encoder_kwargs(**kwargs))
    images = th.randint(0, 256, (batch, 9, 84, 84), dtype=th.uint8).contiguous(memory_format=th.channels_last)

    def step() -> None:
        encoder(images).sum().backward()

    step()
    flops = count_flops(step)
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return flops, statistics.median(times)


def cpu_model() -> str:
    """The CPU's model name (Linux), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (>= 5 for a reported figure)")
    parser.add_argument("--steps", type=int, default=2, help="timed gradient steps per variant and round")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--size", type=int, default=84, help="observation height and width (9 x size x size)")
    parser.add_argument(
        "--precision",
        choices=("fp32", "bf16", "auto"),
        default=None,
        help="encoder precision of the DrQ and DrQDSR variants (default: each variant's own, 'auto')",
    )
    parser.add_argument("--only", default="", help="comma-separated variant names")
    parser.add_argument("--no-flops", action="store_true", help="skip the FLOP counts and the GEMM peaks")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads:
        th.set_num_threads(args.threads)
    th.manual_seed(0)
    auto_dtype = resolve_autocast_dtype("auto", th.device("cpu"))
    auto_precision = "bf16" if auto_dtype == th.bfloat16 else "fp32"
    # The CPU decides which precision "auto" runs and so every ratio below: say which one gave them.
    print(f"# {cpu_model()}, {os.cpu_count()} cpus, torch {th.__version__} ({th.backends.cpu.get_cpu_capability()}), "
          f"{th.get_num_threads()} threads; native bf16: {'yes' if auto_dtype else 'no'} "
          f"(precision 'auto' runs {auto_precision}); load before: {os.getloadavg()}")  # fmt: skip
    shape = (9, args.size, args.size)
    chosen = [v for v in variants(args.precision) if not args.only or v.name in args.only.split(",")]
    if shape != (9, 84, 84) and any(v.name == "authors_reference" for v in chosen):
        print("note: the authors' pattern is written for 9x84x84: the authors_reference row is skipped")
        chosen = [v for v in chosen if v.name != "authors_reference"]
    ours = {v.name: v.ours for v in chosen}
    steps = {}
    for variant in chosen:
        set_malloc_reuse(variant.ours)
        step = variant.build(args.batch_size, shape)
        step()
        step()  # warm-up: allocations, oneDNN primitive caches
        steps[variant.name] = step
    flops = {} if args.no_flops else {name: count_flops(step) for name, step in steps.items()}
    seconds: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(args.rounds):
        for name, step in steps.items():
            set_malloc_reuse(ours[name])  # sb3-dsr's zoo runs switch it on; stock SAC and the authors' code do not
            step()  # one untimed step after the switch, so that neither setting inherits the other's heap
            start = time.perf_counter()
            for _ in range(args.steps):
                step()
            seconds[name].append((time.perf_counter() - start) / args.steps)
    load_after = os.getloadavg()

    median = {name: statistics.median(values) for name, values in seconds.items()}
    print(f"\nbatch {args.batch_size}, {'x'.join(map(str, shape))}, {args.rounds} interleaved rounds of {args.steps} "
          "steps after a warm-up")  # fmt: skip
    print("| variant | what | s/step median | min-max | x stock SAC | GFLOP/step | GFLOP/s |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for variant in chosen:
        name = variant.name
        values = seconds[name]
        vs_sac = f"{median['sac'] / median[name]:.2f}" if "sac" in median else "-"
        gflop = f"{flops[name] / 1e9:.0f}" if name in flops else "-"
        rate = f"{flops[name] / median[name] / 1e9:.0f}" if name in flops else "-"
        print(f"| {name} | {variant.note} | {median[name]:.3f} | {min(values):.3f}-{max(values):.3f} | {vs_sac} | "
              f"{gflop} | {rate} |")  # fmt: skip

    def ratio(slow: str, fast: str, label: str) -> None:
        if slow in seconds and fast in seconds:
            per_round = [s / f for s, f in zip(seconds[slow], seconds[fast], strict=True)]
            print(f"- {label}: {median[slow] / median[fast]:.2f}x (ratio of medians; per round "
                  f"{min(per_round):.2f}-{max(per_round):.2f})")  # fmt: skip

    print("\nratios (targets: DrQ >= 1.0x SAC, DrQDSR paper <= 2.0x DrQ, ours >= 8x / 12x the authors' step):")
    ratio("sac", "drq", "DrQ speed / stock SAC speed")
    ratio("drq_dsr_paper", "drq", 'DrQDSR "paper" (separate) step / DrQ step')
    ratio("drq_dsr_joint", "drq", 'DrQDSR "paper" with joint update step / DrQ step')
    ratio("drq_dsr_paper", "drq_dsr_joint", "DrQDSR separate step / joint step")
    ratio("drq_fp32", "drq", "DrQ fp32 NCHW step / DrQ default step")
    ratio("curl", "drq", "CURL step / DrQ step")
    ratio("curl_drq_backbone", "drq", "CURL (K=M=2) step / DrQ step")
    ratio("pad", "drq", "PAD step / DrQ step (PAD's SS update runs every 2nd step)")
    ratio("pad_drq_backbone", "drq", "PAD (K=M=2, features 50) step / DrQ step")
    ratio("authors_reference", "drq_dsr_reference", 'authors\' step / DrQDSR "reference" step')
    ratio("authors_reference", "drq_dsr_paper", 'authors\' step / DrQDSR "paper" step')

    if not args.no_flops:
        peaks = {"fp32": gemm_peak(th.float32)}
        bf16_peak = "not native on this CPU, not measured"  # emulated bf16 takes minutes and means nothing
        if auto_dtype == th.bfloat16:
            peaks["bf16"] = gemm_peak(th.bfloat16)
            bf16_peak = f"{peaks['bf16'] / 1e9:.0f} GFLOP/s"
        print(f"\nGEMM peak (2048^3 matmul, median of 5): bf16 {bf16_peak}, fp32 {peaks['fp32'] / 1e9:.0f} GFLOP/s")
        batch = 2 * args.batch_size  # the M = 2 augmented copies of a minibatch
        print(f"encoder forward + backward on {batch} images (median of {args.rounds}):")
        # Each path as a share of the peak of the precision it runs in (emulated bf16 has no meaningful peak).
        for label, kwargs, dtype in (
            (f"default ({auto_precision} here, channels_last, fused)", {}, auto_precision),
            ("fp32 NCHW unfused", dict(precision="fp32", channels_last=False, fused_conv_relu=False), "fp32"),
        ):
            enc_flops, enc_seconds = encoder_throughput(batch, args.rounds, **kwargs)
            rate = enc_flops / enc_seconds
            print(f"- {label}: {enc_seconds * 1000:.0f} ms, {enc_flops / 1e9:.0f} GFLOP, {rate / 1e9:.0f} GFLOP/s = "
                  f"{100 * rate / peaks[dtype]:.0f}% of the {dtype} peak")  # fmt: skip
    print(f"\n# load after: {load_after}")


if __name__ == "__main__":
    main()
