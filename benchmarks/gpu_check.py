"""GPU readiness check: device tests, DrQ / DrQDSR step timings at batch 256, and a DrQDSR training smoke run.

    python benchmarks/gpu_check.py --out gpu_check.json            # on a CUDA machine, about 5-8 minutes
    python benchmarks/gpu_check.py --device cpu --quick --out x.json  # the same code path on a CPU, in a minute

1. the test subset that touches devices (model placement, predict, save/load across devices, precision), run
   with ``pytest`` on the default device (CUDA when present);
2. DrQ, DrQDSR "paper" and "reference" training steps at ``--batch-size`` (bf16 autocast on CUDA), median and
   min-max of interleaved rounds after a warm-up, synchronising the device around each round;
3. a DrQDSR "paper" training run on DistractingDMC (rendering on the CPU side, the networks on the device) for
   ``--smoke-seconds``, reporting agent steps and gradient steps per second (``--smoke-seconds 0`` leaves it out:
   it needs the envs extra, which ``benchmarks/gpu_check.sh`` cannot install on a machine without a registry).

Everything is written to ``--out`` (JSON) and printed as a Markdown summary. ``benchmarks/gpu_check.sh`` wraps it
with a hard time limit.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch as th

ROOT = Path(__file__).resolve().parents[1]
DEVICE_TESTS = [
    "tests/library/test_drq.py::test_predict_single_and_batch",
    "tests/library/test_drq.py::test_save_load_round_trip_and_resume",
    "tests/library/test_drq.py::test_bf16_fast_path_matches_fp32_on_same_batch",
    "tests/library/test_drq.py::test_precision_option_resolution",
    "tests/library/test_sb3_conformance.py",
]


def device_info(device: th.device) -> dict[str, Any]:
    info: dict[str, Any] = {"device": str(device), "torch": th.__version__, "host": platform.node()}
    if device.type == "cuda":
        info.update(
            name=th.cuda.get_device_name(device),
            capability=".".join(map(str, th.cuda.get_device_capability(device))),
            memory_gib=round(th.cuda.get_device_properties(device).total_memory / 2**30, 1),
            bf16=th.cuda.is_bf16_supported(),
        )
    else:
        info.update(cpus=os.cpu_count(), threads=th.get_num_threads(), load=os.getloadavg()[0])
    return info


def run_device_tests(timeout: float) -> dict[str, Any]:
    """The device-touching test subset; returns the exit code and pytest's summary line."""
    start = time.perf_counter()
    try:
        result = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-x", "-m", "not slow", *DEVICE_TESTS],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
        lines = [line for line in result.stdout.splitlines() if line.strip()]
        summary, code = (lines[-1] if lines else ""), result.returncode
    except subprocess.TimeoutExpired:
        summary, code = f"timed out after {timeout:.0f} s", -1
    return {"returncode": code, "summary": summary, "seconds": round(time.perf_counter() - start, 1)}


def synchronize(device: th.device) -> None:
    if device.type == "cuda":
        th.cuda.synchronize(device)


def time_steps(device: th.device, batch_size: int, rounds: int, steps: int) -> dict[str, dict[str, float]]:
    """Median and min-max seconds per gradient step of DrQ and the DrQDSR presets, interleaved rounds."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_speed import SyntheticPixelEnv, fill_buffer
    from stable_baselines3.common.logger import configure

    from sb3_dsr import DrQ, DrQDSR

    builders = {
        "drq": lambda: DrQ("CnnPolicy", SyntheticPixelEnv(), buffer_size=3000, device=device),
        "drq_dsr_paper": lambda: DrQDSR("CnnPolicy", SyntheticPixelEnv(), buffer_size=3000, device=device),
        "drq_dsr_reference": lambda: DrQDSR(
            "CnnPolicy", SyntheticPixelEnv(), buffer_size=3000, device=device, dsr_kwargs="reference"
        ),
    }
    models = {}
    for name, build in builders.items():
        model = build()
        model.set_logger(configure(folder=None, format_strings=[]))
        fill_buffer(model, 1000)
        model.train(gradient_steps=2, batch_size=batch_size)  # warm-up
        models[name] = model
    seconds: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(rounds):
        for name, model in models.items():
            synchronize(device)
            start = time.perf_counter()
            model.train(gradient_steps=steps, batch_size=batch_size)
            synchronize(device)
            seconds[name].append((time.perf_counter() - start) / steps)
    return {
        name: {
            "median_s": statistics.median(values),
            "min_s": min(values),
            "max_s": max(values),
            "steps_per_s": 1 / statistics.median(values),
        }
        for name, values in seconds.items()
    }


def smoke_run(device: th.device, seconds: float, batch_size: int, size: int) -> dict[str, Any]:
    """DrQDSR "paper" on DistractingDMC-reacher-easy-v0 for about ``seconds`` of wall time."""
    import gymnasium as gym
    from stable_baselines3.common.callbacks import BaseCallback

    import envs  # noqa: F401  (registers the IDs)
    from sb3_dsr import DrQDSR

    class StopAfter(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.start = time.perf_counter()

        def _on_step(self) -> bool:
            return time.perf_counter() - self.start < seconds

    env = gym.make("DistractingDMC-reacher-easy-v0", size=size)
    model = DrQDSR("CnnPolicy", env, batch_size=batch_size, buffer_size=20_000, learning_starts=200, device=device)
    callback = StopAfter()
    model.learn(10**7, callback=callback)
    elapsed = time.perf_counter() - callback.start
    return {
        "seconds": round(elapsed, 1),
        "agent_steps": int(model.num_timesteps),
        "gradient_steps": int(model._n_updates),
        "agent_steps_per_s": model.num_timesteps / elapsed,
        "dsr_total": float(model.logger.name_to_value.get("train/dsr_total", float("nan"))),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda" if th.cuda.is_available() else "cpu")
    parser.add_argument("--out", default="gpu_check.json")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=3, help="gradient steps per variant and round")
    parser.add_argument("--smoke-seconds", type=float, default=120.0, help="0: no DMC smoke run")
    parser.add_argument("--tests-timeout", type=float, default=180.0)
    parser.add_argument("--quick", action="store_true", help="tiny sizes and no test subset: checks the code path")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch_size, args.rounds, args.steps, args.smoke_seconds = 8, 2, 1, min(args.smoke_seconds, 20.0)
    device = th.device(args.device)
    if device.type == "cuda" and not th.cuda.is_available():
        parser.error("--device cuda, but torch sees no CUDA device (torch.cuda.is_available() is False)")
    report: dict[str, Any] = {"info": device_info(device), "settings": vars(args)}
    start = time.perf_counter()
    if not args.quick:
        report["tests"] = run_device_tests(args.tests_timeout)
    report["step_timings"] = time_steps(device, args.batch_size, args.rounds, args.steps)
    if args.smoke_seconds > 0:
        size = 84 if not args.quick else 48
        report["smoke_run"] = smoke_run(device, args.smoke_seconds, min(args.batch_size, 256), size)
    report["total_seconds"] = round(time.perf_counter() - start, 1)
    Path(args.out).write_text(json.dumps(report, indent=2))

    print(f"# {report['info']}")
    if "tests" in report:
        print(f"device tests: {report['tests']['summary']} (exit {report['tests']['returncode']})")
    print(f"| variant | s/step median | min-max | steps/s |  (batch {args.batch_size}, {args.rounds} rounds)")
    print("|---|---:|---:|---:|")
    for name, row in report["step_timings"].items():
        print(f"| {name} | {row['median_s']:.4f} | {row['min_s']:.4f}-{row['max_s']:.4f} | {row['steps_per_s']:.2f} |")
    smoke = report.get("smoke_run")
    if smoke is None:
        print(f"smoke run: left out (--smoke-seconds 0); total {report['total_seconds']} s; wrote {args.out}")
    else:
        print(f"smoke run: {smoke['agent_steps']} agent steps, {smoke['gradient_steps']} updates in {smoke['seconds']} s "
              f"({smoke['agent_steps_per_s']:.1f} agent steps/s); total {report['total_seconds']} s; wrote {args.out}")  # fmt: skip
    tests_ok = report.get("tests", {"returncode": 0})["returncode"] == 0
    return 0 if tests_ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
