"""The toy-task linear probe (sb3_dsr.analysis.toy_probe) over seeds and DSR variants, and the gradient shares.

Every row trains under one toy condition (``--condition``, envs.toy.TOY_CONDITIONS; B0, the default, is
``PixelPointMassEnv(size=24, background="train")`` with a fresh noise image every step) for the same number of
environment steps and gradient updates, then fits a ridge probe from the frozen, standardised latent to the true
state on latents of the training distribution and reports its normalised MSE (MSE / state variance: 0 perfect,
1 no information):

* ``unseen``: backgrounds of the training distribution that training never saw (B0: fresh images of its palette);
* ``other dist.``: the other distribution (B0: the disjoint "test" palette); ``refit``: a probe cross-fit on it;
* ``z std``: mean per-dimension std of the latent on ``unseen`` (near 0: collapsed);
* ``bg share``: share of the latent's variance that the background explains at a fixed state history;
* ``inverse`` / ``const.``: the inverse head's loss on replay windows and the best constant prediction's loss
  under the same distances (below ``const.`` = the head predicts the actions' spectra);
* ``return``: mean training return of the last 20 episodes (a random policy gets about 8.7).

Cells are mean +- standard deviation over the seeds; ``wins`` counts the seeds where ``unseen`` is below DrQ's.
``--gradients`` prints instead the L2 norm of each loss term's gradient in the encoder (weighted as in eq. 8),
averaged over phases of training, and its ratio to the critic's. Run::

    python benchmarks/probe.py --seeds 0 1 2 3 4 --workers 2
    python benchmarks/probe.py --seeds 0 1 2 3 4 --variants drq paper joint --workers 2 --results probe.jsonl
    python benchmarks/probe.py --gradients --seeds 0 --variants paper reference

The pre-registered toy grids (toy_bridge, toy_terms) run the same measurement through
``python -m sb3_dsr.experiments.toy_grids``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from envs.toy import TOY_CONDITIONS
from sb3_dsr.analysis import toy_probe

VARIANTS = toy_probe.VARIANTS
DEFAULT_VARIANTS = ("drq", "paper", "reference")
COLUMNS = (
    ("seen", "seen"),
    ("unseen", "unseen"),
    ("other", "other dist."),
    ("other_refit", "refit"),
    ("unseen_latent_std", "z std"),
    ("bg_share", "bg share"),
    ("inverse", "inverse"),
    ("inverse_constant", "const."),
    ("return", "return"),
    ("ms_per_update", "ms/upd"),
)


def run_one(job: tuple[str, int, int, str]) -> dict[str, Any]:
    """Train one variant from one seed under one toy condition and measure it (runs in a worker process)."""
    th.set_num_threads(1)
    name, seed, steps, condition = job
    return {"name": name, "seed": seed, **toy_probe.run_toy(name, condition, seed, steps)}


def gradient_job(job: tuple[str, int, int, str, int]) -> list[dict[str, float]]:
    th.set_num_threads(1)
    name, seed, steps, condition, every = job
    train_env = toy_probe.condition_envs(condition)["train"]
    return toy_probe.encoder_gradient_norms(VARIANTS[name][1], seed=seed, steps=steps, train_env=train_env, every=every)


GRADIENT_PHASES = ((0, 1), (1, 200), (200, 700), (700, 10**9))


def print_gradient_table(per_variant: dict[str, list[list[dict[str, float]]]]) -> None:
    header = ["variant", "updates", *toy_probe.GRADIENT_TERMS, "dsr / critic"]
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for name, runs in per_variant.items():
        for low, high in GRADIENT_PHASES:
            chosen = [r for records in runs for r in records if low <= r["update"] < high]
            if not chosen:
                continue
            cells = []
            for key in toy_probe.GRADIENT_TERMS:
                values = [r[key] for r in chosen if key in r]
                cells.append(f"{np.mean(values):.3g}" if values else "-")
            ratio = np.mean([r["dsr_total"] / r["critic"] for r in chosen if r.get("critic", 0) > 0] or [np.nan])
            span = f"{low}" if high == low + 1 else f"{low}-{high - 1}" if high < 10**9 else f">= {low}"
            print(f"| {VARIANTS[name][0]} | {span} | " + " | ".join(cells) + f" | {ratio:.2f} |")


def mean_std(values: Sequence[float], digits: int = 3) -> str:
    values = [v for v in values if np.isfinite(v)]
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.{digits}f}"
    return f"{statistics.mean(values):.{digits}f} +- {statistics.stdev(values):.{digits}f}"


def print_table(results: list[dict[str, Any]], variants: Sequence[str], seeds: Sequence[int]) -> None:
    drq = {r["seed"]: r["unseen"] for r in results if r["name"] == "drq"}
    columns = [(key, label) for key, label in COLUMNS if any(key in r for r in results)]
    print("| variant | " + " | ".join(label for _, label in columns) + " | wins vs DrQ |")
    print("|---|" + "---:|" * (len(columns) + 1))
    floor = [r["init"] for r in results if "init" in r]
    if floor:
        cells = [mean_std([f.get(key, np.nan) for f in floor]) if key in floor[0] else "" for key, _ in columns]
        print("| random-init encoder | " + " | ".join(cells) + " | |")
    for name in variants:
        rows = [r for r in results if r["name"] == name]
        cells = [mean_std([r.get(key, np.nan) for r in rows], 1 if key in ("return", "ms_per_update") else 3)
                 for key, _ in columns]  # fmt: skip
        wins = sum(r["unseen"] < drq[r["seed"]] for r in rows if r["seed"] in drq) if name != "drq" else ""
        total = len([r for r in rows if r["seed"] in drq]) if name != "drq" else ""
        print(f"| {VARIANTS[name][0]} | " + " | ".join(cells) + f" | {wins}/{total} |".replace("/ |", " |"))
    print(f"\nseeds {list(seeds)}")


def run_all(jobs: list[tuple[str, int, int, str]], workers: int, results_file: Path | None) -> list[dict[str, Any]]:
    """Every job's result, in the jobs' order. With ``results_file`` (JSON lines), each run is appended to it as it
    finishes, and runs already there are read back instead of trained again: an interrupted sweep resumes."""
    done: dict[tuple[str, int, int, str], dict[str, Any]] = {}
    if results_file is not None and results_file.is_file():
        for line in results_file.read_text().splitlines():
            record = json.loads(line)
            done[tuple(record["job"])] = record["result"]
    todo = [job for job in jobs if job not in done]
    with ProcessPoolExecutor(workers) as pool:
        futures = {pool.submit(run_one, job): job for job in todo}
        for future in as_completed(futures):
            done[futures[future]] = result = future.result()
            if results_file is not None:
                with results_file.open("a") as out:
                    out.write(json.dumps({"job": list(futures[future]), "result": result}) + "\n")
    return [done[job] for job in jobs]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=sorted(VARIANTS))
    parser.add_argument("--steps", type=int, default=toy_probe.STEPS)
    parser.add_argument(
        "--condition", default="B0", choices=sorted(TOY_CONDITIONS), help="the toy condition (envs.toy.TOY_CONDITIONS)"
    )
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--gradients", action="store_true", help="print the encoder-gradient norms per term")
    parser.add_argument("--every", type=int, default=25, help="updates between gradient measurements")
    parser.add_argument(
        "--results",
        type=Path,
        default=None,
        help="JSON-lines file: each finished run is appended, finished runs reused",
    )
    args = parser.parse_args(argv)
    print(f"# {platform.node()} {os.cpu_count()} cpus, load {os.getloadavg()[0]:.1f}, torch {th.__version__}")
    print(f"# {args.steps} env steps = {args.steps - toy_probe.AGENT_KWARGS['learning_starts']} updates per run")
    start = time.perf_counter()
    if args.gradients:
        jobs = [(name, seed, args.steps, args.condition, args.every) for name in args.variants for seed in args.seeds]
        with ProcessPoolExecutor(args.workers) as pool:
            records = list(pool.map(gradient_job, jobs))
        per_variant: dict[str, list[list[dict[str, float]]]] = {}
        for (name, *_), runs in zip(jobs, records, strict=True):
            per_variant.setdefault(name, []).append(runs)
        print_gradient_table(per_variant)
    else:
        jobs = [(name, seed, args.steps, args.condition) for name in args.variants for seed in args.seeds]
        results = run_all(jobs, args.workers, args.results)
        print_table(results, args.variants, args.seeds)
    print(f"# {time.perf_counter() - start:.0f} s, load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
