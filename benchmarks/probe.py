"""The linear-probe comparison of ``tests/test_probe.py`` over several seeds and DSR variants.

Every row trains on ``PixelPointMassEnv(size=24, background="train")`` (a fresh noise image every step; with
``--pool K`` a fixed pool of K images instead) for the same number of environment steps and gradient updates,
then fits a ridge probe from the frozen latent to the true state (the position) on latents of the training
distribution and reports its normalised MSE (MSE / state variance: 0 perfect, 1 no information):

* ``seen`` (only with ``--pool``): other episodes on the pool's images;
* ``unseen``: fresh images of the training palette that training never saw (the test's assertion);
* ``test pal.``: fresh images of the disjoint "test" palette (colours never seen in training);
* ``test refit``: a probe cross-fit on the test-palette latents themselves (linear decodability there);
* ``bg share``: the share of the latent's variance that the background explains at a fixed state history
  (unseen train-palette images; lower = more background-invariant);
* ``inverse``: the DSR inverse loss logged at the end (its constant-prediction level is about 3.5 with the
  paper's MSE, 1.27 with smooth L1), ``forward_kl``: the logged forward KL, ``return``: mean training return
  of the last 20 episodes (a random policy gets about 8.7).

Cells are mean +- standard deviation over the seeds; ``wins`` counts the seeds where the row's ``unseen``
error is below DrQ's with the same seed. The protocol (datasets, probe, agent settings) is imported from the
test module, so both measure the same thing. Run (about 10 minutes on 2 cores with the defaults)::

    python benchmarks/probe.py --seeds 0 1 2 3 4 --workers 2
    python benchmarks/probe.py --pool 4 --variants drq dsr    # train on 4 fixed images, score on fresh ones
    python benchmarks/probe.py --variants drq dsr inverse_only reward_only --steps 1000
    python benchmarks/probe.py --gradients --seeds 0 --variants paper reference1 dsr   # why "paper" fails
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root, for envs/ and tests/

import torch as th  # noqa: E402

import sb3_dsr.drq_dsr.drq_dsr as drq_dsr_module  # noqa: E402
from envs.toy import PixelPointMassEnv  # noqa: E402
from sb3_dsr import DrQDSR  # noqa: E402
from tests.test_probe import (  # noqa: E402
    AGENT_KWARGS,
    DSR_KWARGS,
    STEPS,
    TRAIN_ENV,
    encode,
    make_probe_data,
    probe_errors,
    train,
)

#: name -> (label, dsr_kwargs or None for DrQ). "dsr" is the variant the test asserts.
VARIANTS: dict[str, tuple[str, dict[str, Any] | str | None]] = {
    "drq": ("DrQ", None),
    "dsr": ("DrQDSR use_forward=False", DSR_KWARGS),
    "paper": ('DrQDSR "paper"', "paper"),
    "reference1": ('DrQDSR "reference", minibatches_per_step=1', {"preset": "reference", "minibatches_per_step": 1}),
    "reference": ('DrQDSR "reference" (2 minibatches/step)', "reference"),
    "inverse_only": ("DrQDSR inverse only", {"use_forward": False, "use_reward": False}),
    "reward_only": ("DrQDSR reward only", {"use_forward": False, "use_inverse": False}),
    "paper_kl_mean": ('DrQDSR "paper", kl_reduction="mean"', {"kl_reduction": "mean"}),
    "paper_kl_mean_no_rec": (
        'DrQDSR "paper", kl_reduction="mean", reconstruction_weight=0',
        {"kl_reduction": "mean", "reconstruction_weight": 0.0},
    ),
    "paper_forward_0.01": ('DrQDSR "paper", forward_weight=0.01', {"forward_weight": 0.01}),
}
DEFAULT_VARIANTS = ("drq", "dsr", "paper", "reference1")
COLUMNS = (
    "seen",
    "unseen",
    "test_palette",
    "test_palette_refit",
    "bg_share",
    "inverse",
    "forward_kl",
    "return",
    "seconds",
)


def background_share(
    encoder: th.nn.Module, env_kwargs: dict[str, Any], n_states: int = 64, n_backgrounds: int = 8, seed: int = 0
) -> float:
    """Share of the latent's total variance that is within-state variance across backgrounds.

    ``n_states`` random position histories (one per stacked frame) are each drawn on ``n_backgrounds``
    independent sets of background images; 0 = the latent ignores the background, 1 = it only sees it.
    """
    env = PixelPointMassEnv(**env_kwargs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    observations = []
    for _ in range(n_states):
        history = [rng.uniform(0.05, 0.95, size=2)]
        for _ in range(env.frame_stack - 1):
            history.append(np.clip(history[-1] + env.step_size * rng.uniform(-1, 1, size=2), 0.0, 1.0))
        for _ in range(n_backgrounds):
            frames = []
            for position in history:
                env._draw_background()
                env.position = position
                frames.append(env._frame())
            observations.append(np.concatenate(frames, axis=0))
    z = encode(encoder, np.stack(observations)).reshape(n_states, n_backgrounds, -1)
    within = z.var(axis=1).mean(axis=0).sum()
    total = z.reshape(n_states * n_backgrounds, -1).var(axis=0).sum()
    return float(within / total)


def run_one(job: tuple[str, int, int, int]) -> dict[str, Any]:
    """Train one variant from one seed and measure it (runs in a worker process)."""
    th.set_num_threads(1)
    name, seed, steps, pool = job
    train_env = {**TRAIN_ENV, "background_pool": pool or None}
    data = make_probe_data(train_env)
    _, dsr_kwargs = VARIANTS[name]
    model, initial_encoder, seconds = train(
        dsr_kwargs, seed=seed, steps=steps, train_env=train_env, use_dsr=dsr_kwargs is not None
    )
    unseen_env = {**train_env, "background_pool": None}
    result: dict[str, Any] = {"name": name, "seed": seed, **probe_errors(model.policy.encoder, data)}
    result["bg_share"] = background_share(model.policy.encoder, unseen_env)
    logged = model.logger.name_to_value
    result["inverse"] = logged.get("train/dsr_inverse", float("nan"))
    result["forward_kl"] = logged.get("train/dsr_forward_kl", float("nan"))
    returns = [info["r"] for info in model.ep_info_buffer]
    result["return"] = float(np.mean(returns[-20:])) if returns else float("nan")
    result["seconds"] = seconds
    if name == "drq":  # the random-initialisation floor, once per seed
        result["init"] = probe_errors(initial_encoder, data)
        result["init"]["bg_share"] = background_share(initial_encoder, unseen_env)
    return result


GRADIENT_PHASES = ((0, 1), (1, 200), (200, 700), (700, 10**9))
GRADIENT_TERMS = ("critic", "dsr_total", "reward", "inverse", "forward_kl", "reconstruction")


def encoder_gradient_norms(job: tuple[str, int, int, int, int]) -> list[dict[str, float]]:
    """Train one DSR variant and, every ``every`` updates, the L2 norm of each loss term's gradient in the encoder.

    The terms are weighted as in eq. 8 (the forward KL by its batch-mean delta). The hooks wrap the step's own
    ``_critic_loss`` and ``compute_loss`` calls, so the batch, augmentations and latents are the step's.
    """
    th.set_num_threads(1)
    name, seed, steps, pool, every = job
    train_env = {**TRAIN_ENV, "background_pool": pool or None}
    model = DrQDSR("CnnPolicy", PixelPointMassEnv(**train_env), dsr_kwargs=VARIANTS[name][1], seed=seed, **AGENT_KWARGS)
    params = list(model.policy.encoder.parameters())
    records: list[dict[str, float]] = []
    last_critic_loss: list[th.Tensor] = []
    original_critic_loss, original_compute_loss = model._critic_loss, drq_dsr_module.compute_loss

    def critic_loss(*args: Any, **kwargs: Any) -> th.Tensor:
        loss = original_critic_loss(*args, **kwargs)
        last_critic_loss[:] = [loss]
        return loss

    def compute_loss(heads: Any, config: Any, *args: Any, **kwargs: Any) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        total, terms = original_compute_loss(heads, config, *args, **kwargs)
        if model._n_updates % every == 0 or model._n_updates == 0:
            weights = {
                "reward": config.reward_weight,
                "inverse": config.inverse_weight,
                "forward_kl": config.forward_weight * terms["delta"].detach() if "delta" in terms else 0.0,
                "reconstruction": config.forward_weight * config.reconstruction_weight,
            }
            parts = {"critic": last_critic_loss[0], "dsr_total": total}
            parts.update({key: weight * terms[key] for key, weight in weights.items() if key in terms})
            record = {"update": float(model._n_updates)}
            for key, value in parts.items():
                grads = th.autograd.grad(value, params, retain_graph=True, allow_unused=True)
                record[key] = float(th.sqrt(sum((g.double() ** 2).sum() for g in grads if g is not None)))
            records.append(record)
        return total, terms

    model._critic_loss = critic_loss  # type: ignore[method-assign]
    drq_dsr_module.compute_loss = compute_loss
    try:
        model.learn(steps)
    finally:
        drq_dsr_module.compute_loss = original_compute_loss
    return records


def print_gradient_table(per_variant: dict[str, list[list[dict[str, float]]]]) -> None:
    header = ["variant", "updates", *GRADIENT_TERMS, "dsr / critic"]
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for name, runs in per_variant.items():
        for low, high in GRADIENT_PHASES:
            chosen = [r for records in runs for r in records if low <= r["update"] < high]
            if not chosen:
                continue
            cells = []
            for key in GRADIENT_TERMS:
                values = [r[key] for r in chosen if key in r]
                cells.append(f"{np.mean(values):.3g}" if values else "-")
            ratio = np.mean([r["dsr_total"] / r["critic"] for r in chosen])
            span = "first" if high - low == 1 else f"{low}-{min(high, int(max(r['update'] for r in chosen)) + 1)}"
            print("| " + " | ".join([VARIANTS[name][0], span, *cells, f"{ratio:.2f}"]) + " |")


def mean_std(values: Sequence[float], digits: int = 3) -> str:
    values = [v for v in values if np.isfinite(v)]
    if not values:
        return "-"
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.mean(values):.{digits}f} ± {spread:.{digits}f}"


def print_table(results: list[dict[str, Any]], variants: Sequence[str], seeds: Sequence[int]) -> None:
    by_key = {(r["name"], r["seed"]): r for r in results}
    header = ["variant", *COLUMNS, "wins vs DrQ (unseen)"]
    rows = []
    if "drq" in variants:
        inits = [by_key["drq", s]["init"] for s in seeds]
        rows.append(["random-init encoder", *[mean_std([i.get(c, np.nan) for i in inits]) for c in COLUMNS], "-"])
    for name in variants:
        runs = [by_key[name, s] for s in seeds]
        cells = [mean_std([r.get(c, np.nan) for r in runs], 1 if c in ("return", "seconds") else 3) for c in COLUMNS]
        wins = "-"
        if name != "drq" and "drq" in variants:
            wins = f"{sum(by_key[name, s]['unseen'] < by_key['drq', s]['unseen'] for s in seeds)}/{len(seeds)}"
        rows.append([VARIANTS[name][0], *cells, wins])
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print("\nper seed, probe error on unseen backgrounds:")
    for name in variants:
        print(f"  {VARIANTS[name][0]:45s}", " ".join(f"{by_key[name, s]['unseen']:.3f}" for s in seeds))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--steps", type=int, default=STEPS, help="environment steps per run (default: the test's)")
    parser.add_argument(
        "--pool",
        type=int,
        default=TRAIN_ENV.get("background_pool") or 0,
        help="training backgrounds: a fixed pool of this many images (0, the test's setting: a fresh image every step)",
    )
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (one thread each)")
    parser.add_argument(
        "--gradients",
        action="store_true",
        help="instead of the probe: each loss term's gradient norm in the encoder during training (DSR variants)",
    )
    parser.add_argument("--every", type=int, default=10, help="with --gradients: measure every N updates")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    if args.steps <= 100:
        parser.error("--steps must exceed learning_starts=100")
    if args.pool < 0:
        parser.error("--pool must be >= 0")

    context = multiprocessing.get_context("spawn")
    if args.gradients:
        variants = [v for v in args.variants if VARIANTS[v][1] is not None]
        grad_jobs = [(name, seed, args.steps, args.pool, args.every) for name in variants for seed in args.seeds]
        print(f"# encoder gradient norms per loss term, {args.steps} env steps, seeds {args.seeds}", flush=True)
        with ProcessPoolExecutor(args.workers, mp_context=context) as executor:
            records = list(executor.map(encoder_gradient_norms, grad_jobs))
        per_variant: dict[str, list[list[dict[str, float]]]] = {name: [] for name in variants}
        for job, record in zip(grad_jobs, records, strict=True):
            per_variant[job[0]].append(record)
        print_gradient_table(per_variant)
        return

    jobs = [(name, seed, args.steps, args.pool) for seed in args.seeds for name in args.variants]
    print(
        f"# linear probe: {len(args.variants)} variants x {len(args.seeds)} seeds, {args.steps} env steps "
        f"({args.steps - 100} updates), training pool={args.pool or 'fresh images'}; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, {args.workers} workers",
        flush=True,
    )
    start = time.perf_counter()
    results: list[dict[str, Any]] = []
    if args.workers == 1:
        for job in jobs:
            results.append(run_one(job))
            print(f"  done {job[0]} seed {job[1]}: unseen {results[-1]['unseen']:.3f}", flush=True)
    else:
        with ProcessPoolExecutor(args.workers, mp_context=context) as executor:
            for job, result in zip(jobs, executor.map(run_one, jobs), strict=True):
                results.append(result)
                print(f"  done {job[0]} seed {job[1]}: unseen {result['unseen']:.3f}", flush=True)
    print(f"\n({time.perf_counter() - start:.0f} s)\n")
    print_table(results, args.variants, args.seeds)


if __name__ == "__main__":
    main()
