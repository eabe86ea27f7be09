"""The toy grids: the walk from the noise toy toward DistractingDMC (``toy_bridge``) and its term ablation
(``toy_terms``), run, resumed and reported from one JSON-lines file per grid.

Every run is :func:`sb3_dsr.analysis.toy_probe.run_toy` (one variant, one condition of
:data:`envs.toy.TOY_CONDITIONS`, one seed, the toy budget, fp32, one torch thread). A finished run is appended
to ``results/<grid>/runs.jsonl`` as one line (the run's key, its measures, its seconds and the machine it ran
on), so an interrupted grid resumes where it stopped, and a run that another grid already holds with the same
key (``reuses``) is read from there instead of trained again. The report compares variants on the same
conditions and seeds with Welch intervals, Holm's correction and the detectable difference (80% power) of
:mod:`sb3_dsr.experiments.stats`; each grid's question and endpoints are in ``results/<grid>/PROTOCOL.md``,
committed before its first run. ::

    python -m sb3_dsr.experiments.toy_grids run toy_bridge --workers 2
    python -m sb3_dsr.experiments.toy_grids run toy_terms --dry-run
    python -m sb3_dsr.experiments.toy_grids report toy_bridge --out docs/results/toy_bridge/report.md
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_dsr.experiments import stats

__all__ = [
    "MEASURES",
    "TOY_GRIDS",
    "ablation_primaries",
    "ToyGrid",
    "jobs",
    "load_runs",
    "passing_ablations",
    "report",
    "run_grid",
]

#: Where the committed results live, relative to the repository root.
RESULTS_ROOT = Path("results")


@dataclass(frozen=True)
class ToyGrid:
    """A toy grid: every variant under every condition from every seed, ``steps`` environment steps each.

    ``baseline`` is what every other variant is compared with first; ``reference`` (if set) is the variant the
    ablations are compared with (the primary endpoint of ``toy_terms``); ``reuses`` names grids whose runs of
    the same key count as this grid's.
    """

    name: str
    variants: tuple[str, ...]
    conditions: tuple[str, ...]
    seeds: tuple[int, ...]
    steps: int
    baseline: str = "drq"
    reference: str | None = None
    reuses: tuple[str, ...] = ()


def _learning_starts() -> int:
    from sb3_dsr.analysis.toy_probe import AGENT_KWARGS

    return int(AGENT_KWARGS["learning_starts"])


TOY_GRIDS: dict[str, ToyGrid] = {
    "toy_bridge": ToyGrid(
        name="toy_bridge",
        variants=("drq", "paper"),
        conditions=("B0", "B1", "B2", "B3"),
        seeds=(0, 1, 2, 3, 4),
        steps=1500,
    ),
    "toy_terms": ToyGrid(
        name="toy_terms",
        variants=("drq", "paper", "no_forward", "no_inverse", "no_reward"),
        conditions=("B0", "B2", "B3"),
        seeds=(0, 1, 2, 3, 4),
        steps=1500,
        reference="paper",
        reuses=("toy_bridge",),
    ),
}

#: Every measure a report compares: (key path in a run's result, label, which direction is better).
MEASURES: tuple[tuple[str, str, str], ...] = (
    ("other_per_dim", "probe error, other distribution", "lower"),
    ("unseen_per_dim", "probe error, unseen (training distribution)", "lower"),
    ("state_matched.shift.train_unseen", "shift train-unseen", "lower"),
    ("state_matched.shift.train_other", "shift train-other", "lower"),
    ("state_matched.retrieval.unseen_to_train", "retrieval unseen->train", "higher"),
    ("state_matched.retrieval.other_to_train", "retrieval other->train", "higher"),
)
PRIMARY = MEASURES[0]
SECONDARY = MEASURES[1:]
#: Reported for each variant, compared with nothing (descriptive).
DESCRIPTIVE: tuple[tuple[str, str], ...] = (
    ("bg_share", "background share of latent variance"),
    ("unseen", "probe error unseen, pooled over dims (the earlier toy tables' measure)"),
    ("return", "training return, last 20 episodes"),
    ("ms_per_update", "ms per update"),
)


def get_grid(name: str) -> ToyGrid:
    if name not in TOY_GRIDS:
        raise ValueError(f"Unknown toy grid {name!r}: choose one of {tuple(TOY_GRIDS)}")
    return TOY_GRIDS[name]


def _key(variant: str, condition: str, seed: int, steps: int) -> tuple[str, str, int, int]:
    return (variant, condition, int(seed), int(steps))


def jobs(grid: ToyGrid) -> list[tuple[str, str, int, int]]:
    """The grid's runs in a balanced order: seed by seed, so that a grid stopped early holds whole seeds of
    every variant and condition."""
    return [_key(v, c, s, grid.steps) for s in grid.seeds for c in grid.conditions for v in grid.variants]


def _runs_file(grid_name: str, root: Path) -> Path:
    return Path(root) / grid_name / "runs.jsonl"


def load_runs(grid: ToyGrid, root: Path = RESULTS_ROOT) -> dict[tuple[str, str, int, int], dict[str, Any]]:
    """Every finished run of ``grid``'s keys, from its own file and those of the grids it reuses (its own
    first). A line that does not parse (a run killed while writing) is skipped with a warning."""
    wanted = set(jobs(grid))
    found: dict[tuple[str, str, int, int], dict[str, Any]] = {}
    for name in (grid.name, *grid.reuses):
        path = _runs_file(name, root)
        if not path.is_file():
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                warnings.warn(
                    f"{path}:{number} is not a JSON line (a run stopped while writing?); skipped.", stacklevel=2
                )
                continue
            key = _key(record["variant"], record["condition"], record["seed"], record["steps"])
            if key in wanted and key not in found:
                found[key] = {**record, "grid": name}
    return found


def _run_job(job: tuple[str, str, int, int]) -> dict[str, Any]:
    import torch as th

    from sb3_dsr.analysis.toy_probe import run_toy
    from sb3_dsr.zoo.provenance import machine_record

    th.set_num_threads(1)
    variant, condition, seed, steps = job
    start = time.perf_counter()
    result = run_toy(variant, condition, seed, steps)
    return {
        "variant": variant,
        "condition": condition,
        "seed": seed,
        "steps": steps,
        "seconds": round(time.perf_counter() - start, 1),
        "result": result,
        "machine": machine_record(),
    }


def run_grid(grid: ToyGrid, workers: int = 1, root: Path = RESULTS_ROOT, dry_run: bool = False) -> list[tuple]:
    """Train and measure every run of ``grid`` not yet finished, ``workers`` at a time (one torch thread each),
    appending each to ``results/<grid>/runs.jsonl`` as it finishes. Returns the runs that were left to do."""
    done = load_runs(grid, root)
    todo = [job for job in jobs(grid) if job not in done]
    if dry_run or not todo:
        return todo
    path = _runs_file(grid.name, root)
    path.parent.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(workers) as pool:
        futures = {pool.submit(_run_job, job): job for job in todo}
        for future in as_completed(futures):
            record = future.result()
            with path.open("a") as out:
                out.write(json.dumps(record) + "\n")
                out.flush()
                os.fsync(out.fileno())
            print(f"{grid.name}: {'/'.join(map(str, futures[future]))} done in {record['seconds']:.0f} s", flush=True)
    return todo


# ------------------------------------------------------------------------------------------------ the report
def _value(result: dict[str, Any], path: str) -> float:
    value: Any = result
    for part in path.split("."):
        value = value[part]
    return float(value)


def _values(runs: dict, variant: str, condition: str, path: str, seeds: Sequence[int], steps: int) -> np.ndarray:
    return np.array([_value(runs[_key(variant, condition, s, steps)]["result"], path) for s in seeds])


def _complete_seeds(grid: ToyGrid, runs: dict, condition: str, variants: Sequence[str]) -> list[int]:
    return [s for s in grid.seeds if all(_key(v, condition, s, grid.steps) in runs for v in variants)]


def _mean_sd(values: np.ndarray) -> str:
    if len(values) == 0:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{values.mean():.3f} ± {values.std(ddof=1):.3f}"


def compare(x: np.ndarray, y: np.ndarray, better: str) -> dict[str, Any]:
    """``mean(x) - mean(y)`` with its Welch 95% interval and p-value, the detectable difference at 80% power
    (pooled sd of the two arms) and the verdict in the direction that is ``better``."""
    difference = stats.welch_interval(x, y)
    detectable = stats.minimum_detectable_difference(stats.pooled_sd(x, y), len(x), len(y))
    if difference.low > 0 or difference.high < 0:
        improves = (difference.estimate < 0) == (better == "lower")
        verdict = "better" if improves else "worse"
    else:
        verdict = "no difference detected"
    return {
        "estimate": difference.estimate,
        "low": difference.low,
        "high": difference.high,
        "p": difference.p_value,
        "detectable": detectable,
        "verdict": verdict,
    }


def _signed(value: float) -> str:
    return f"{value:+.3f}"


def _interval(c: dict[str, Any]) -> str:
    return f"{_signed(c['estimate'])} [{_signed(c['low'])}, {_signed(c['high'])}]"


def _with_holm(comparisons: list[dict[str, Any]], better: Sequence[str]) -> None:
    """Holm-adjusted p-values over a family; the verdict is kept only where the adjusted p is below 0.05."""
    adjusted = stats.holm([c["p"] for c in comparisons]) if comparisons else []
    for c, p, direction in zip(comparisons, adjusted, better, strict=True):
        c["p_holm"] = float(p)
        if p >= stats.ALPHA:
            c["verdict_holm"] = "no difference detected"
        else:
            improves = (c["estimate"] < 0) == (direction == "lower")
            c["verdict_holm"] = "better" if improves else "worse"


def condition_comparison(
    grid: ToyGrid, runs: dict, condition: str, variant: str, against: str
) -> dict[str, Any] | None:
    """``variant - against`` on every measure under ``condition``, on the seeds both have: the primary
    measure on its own, the secondary family Holm-corrected together. None with fewer than 2 shared seeds."""
    seeds = _complete_seeds(grid, runs, condition, (variant, against))
    if len(seeds) < 2:
        return None
    out: dict[str, Any] = {"seeds": seeds, "measures": {}}
    for path, _, better in MEASURES:
        x = _values(runs, variant, condition, path, seeds, grid.steps)
        y = _values(runs, against, condition, path, seeds, grid.steps)
        out["measures"][path] = compare(x, y, better)
    _with_holm([out["measures"][p] for p, _, _ in SECONDARY], [b for _, _, b in SECONDARY])
    return out


def ablation_primaries(grid: ToyGrid, runs: dict, condition: str) -> dict[str, dict[str, Any]]:
    """Each ablation's primary comparison with the reference variant under ``condition`` (the ablations with at
    least 2 seeds shared with it), Holm-corrected over those ablations (``p_holm``, ``verdict_holm``)."""
    if grid.reference is None:
        raise ValueError(f"grid {grid.name!r} has no reference variant: ablations are compared with none")
    primaries: dict[str, dict[str, Any]] = {}
    for ablation in (v for v in grid.variants if v not in (grid.baseline, grid.reference)):
        comparison = condition_comparison(grid, runs, condition, ablation, grid.reference)
        if comparison is not None:
            primaries[ablation] = comparison["measures"][PRIMARY[0]]
    _with_holm(list(primaries.values()), [PRIMARY[2]] * len(primaries))
    return primaries


def passing_ablations(grid: ToyGrid, runs: dict, conditions: Sequence[str] = ("B2", "B3")) -> list[str]:
    """The ablations whose primary measure beats the reference variant's (Holm over the ablations, per
    condition, adjusted p < 0.05 and lower error) in at least one of ``conditions``: the rule that decides
    whether an ablation is tested on DistractingDMC (results/toy_terms/PROTOCOL.md)."""
    passing: list[str] = []
    for condition in conditions:
        primaries = ablation_primaries(grid, runs, condition)
        passing += [a for a, c in primaries.items() if c["verdict_holm"] == "better" and a not in passing]
    return passing


def _describe_table(grid: ToyGrid, runs: dict, condition: str) -> list[str]:
    from sb3_dsr.analysis.toy_probe import VARIANTS

    rows = [*((p, label) for p, label, _ in MEASURES), *DESCRIPTIVE]
    header = "| measure | " + " | ".join(VARIANTS[v][0] for v in grid.variants) + " |"
    lines = [header, "|---|" + "---:|" * len(grid.variants)]
    for path, label in rows:
        cells = []
        for variant in grid.variants:
            seeds = [s for s in grid.seeds if _key(variant, condition, s, grid.steps) in runs]
            cells.append(_mean_sd(_values(runs, variant, condition, path, seeds, grid.steps)))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    floor = [
        runs[_key(grid.baseline, condition, s, grid.steps)]["result"]["init"]
        for s in grid.seeds
        if _key(grid.baseline, condition, s, grid.steps) in runs
    ]
    if floor:
        cells = [_mean_sd(np.array([_value(f, path) for f in floor])) for path, _, _ in MEASURES]
        lines.append("")
        lines.append(
            "Random-initialisation floor (DrQ's encoder before training): "
            + ", ".join(f"{label} {cell}" for (_, label, _), cell in zip(MEASURES, cells, strict=True))
            + "."
        )
    return lines


def _comparison_table(comparison: dict[str, Any]) -> list[str]:
    lines = [
        "| measure | difference [95% CI] | p (Holm) | detectable | verdict |",
        "|---|---:|---:|---:|---|",
    ]
    for path, label, better in MEASURES:
        c = comparison["measures"][path]
        role = "primary" if path == PRIMARY[0] else "secondary"
        p = f"{c['p']:.3f}" if role == "primary" else f"{c['p_holm']:.3f}"
        verdict = c["verdict"] if role == "primary" else c["verdict_holm"]
        lines.append(
            f"| {label} ({role}, {better} is better) | {_interval(c)} | {p} | {c['detectable']:.3f} | {verdict} |"
        )
    return lines


def _sentence(name: str, against: str, condition: str, comparison: dict[str, Any]) -> str:
    c = comparison["measures"][PRIMARY[0]]
    n = len(comparison["seeds"])
    if c["verdict"] == "no difference detected":
        return (
            f"{condition}: on the other distribution, {name}'s probe error is not distinguishable from {against}'s "
            f"({_interval(c)}, {n} seeds; the design detects about {c['detectable']:.3f})."
        )
    word = "lower" if c["estimate"] < 0 else "higher"
    return (
        f"{condition}: on the other distribution, {name}'s probe error is {word} than {against}'s "
        f"({_interval(c)}, {n} seeds)."
    )


def report(grid: ToyGrid, root: Path = RESULTS_ROOT) -> str:
    """The grid's report as Markdown: per condition, every variant's measures (mean ± sd over seeds) and the
    comparisons of the protocol with intervals, Holm-adjusted p-values and detectable differences."""
    from sb3_dsr.analysis.toy_probe import VARIANTS

    runs = load_runs(grid, root)
    total = len(jobs(grid))
    lines = [
        f"# Toy grid `{grid.name}`",
        "",
        f"Generated by `python -m sb3_dsr.experiments.toy_grids report {grid.name}` from "
        f"`results/{grid.name}/runs.jsonl`"
        + (f" (and the runs it shares with `{'`, `'.join(grid.reuses)}`)" if grid.reuses else "")
        + f"; protocol: `results/{grid.name}/PROTOCOL.md`. {len(runs)} of {total} runs finished; "
        f"{grid.steps} environment steps ({grid.steps - _learning_starts()} updates) per run, fp32, one torch thread. "
        "Cells: mean ± sd over seeds. Differences: Welch 95% intervals on the seeds both arms have; "
        "detectable: the smallest true difference a two-sided t-test at 5% finds with 80% power at these seeds "
        "and the pooled sd; secondary measures Holm-corrected together per comparison.",
        "",
    ]
    machines = sorted({r["machine"]["cpu"] for r in runs.values()})
    if machines:
        lines += [f"Ran on: {'; '.join(machines)}.", ""]
    for condition in grid.conditions:
        lines += [f"## {condition}", ""]
        lines += _describe_table(grid, runs, condition)
        lines.append("")
        pairs = [(v, grid.baseline) for v in grid.variants if v != grid.baseline]
        if grid.reference is not None:
            pairs = [(v, grid.reference) for v in grid.variants if v not in (grid.baseline, grid.reference)] + pairs
        sentences = []
        for variant, against in pairs:
            comparison = condition_comparison(grid, runs, condition, variant, against)
            if comparison is None:
                continue
            lines += [f"**{VARIANTS[variant][0]} minus {VARIANTS[against][0]}** (seeds {comparison['seeds']}):", ""]
            lines += _comparison_table(comparison)
            lines.append("")
            sentences.append(_sentence(VARIANTS[variant][0], VARIANTS[against][0], condition, comparison))
        primaries = ablation_primaries(grid, runs, condition) if grid.reference is not None else {}
        if primaries:
            adjusted = ", ".join(
                f"{VARIANTS[v][0]} p = {c['p_holm']:.3f} ({c['verdict_holm']})" for v, c in primaries.items()
            )
            lines += [f"Primary endpoint, Holm over the ablations against {grid.reference!r}: {adjusted}.", ""]
        lines += [*sentences, ""]
    if grid.reference is not None and len(runs) == total:
        passing = passing_ablations(grid, runs)
        lines += [
            "## The rule for DistractingDMC",
            "",
            (
                f"Ablations that pass (lower other-distribution probe error than {grid.reference!r}, Holm-adjusted "
                f"p < 0.05, in B2 or B3): {', '.join(passing) if passing else 'none'}."
            ),
            "",
        ]
    return "\n".join(lines).rstrip() + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=("run", "report"))
    parser.add_argument("grid", choices=sorted(TOY_GRIDS))
    parser.add_argument("--workers", type=int, default=1, help="runs side by side, one torch thread each")
    parser.add_argument("--root", type=Path, default=RESULTS_ROOT, help="the results folder (default results/)")
    parser.add_argument("--dry-run", action="store_true", help="list the runs left to do and exit")
    parser.add_argument("--out", type=Path, default=None, help="write the report here instead of printing it")
    args = parser.parse_args(argv)
    grid = get_grid(args.grid)
    if args.command == "run":
        todo = run_grid(grid, workers=args.workers, root=args.root, dry_run=args.dry_run)
        verb = "left" if args.dry_run else "ran"
        print(f"{grid.name}: {len(todo)} of {len(jobs(grid))} runs {verb}")
        for job in todo if args.dry_run else []:
            print("  " + " ".join(map(str, job)))
        return 0
    text = report(grid, args.root)
    if args.out is None:
        print(text, end="")
    else:
        from sb3_dsr.common.atomic import write_text_atomic

        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(args.out, text)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
