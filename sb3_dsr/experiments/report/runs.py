"""The runs a report reads (results trees and rl-zoo3 log folders), their budgets, and where they ran."""

from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_dsr.experiments import stats
from sb3_dsr.experiments.grids import VARIANT_SEPARATOR

_RUN_DIR = re.compile(r"^(?P<env>.+)_(?P<id>\d+)$")
DMC_MAX_RETURN = 1000.0


@dataclass
class Run:
    """One rl-zoo3 run: its evaluations and what identifies it."""

    path: Path
    algo: str
    env: str
    seed: int | None
    action_repeat: int
    timesteps: np.ndarray  # (n_evals,) agent steps
    returns: np.ndarray  # (n_evals, n_episodes)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (n_evals, n_episodes)
    machines: list[dict[str, Any]] = field(default_factory=list)  # per segment of the run: where it ran

    @property
    def frames(self) -> np.ndarray:
        """Environment frames of each evaluation (agent steps x action repeat)."""
        return self.timesteps * self.action_repeat

    @property
    def mean_returns(self) -> np.ndarray:
        """Mean return of each evaluation over its episodes."""
        return self.returns.mean(axis=1)

    @property
    def best(self) -> float:
        """The best mean evaluation return (the paper's Table 1 number; optimistic)."""
        return float(self.mean_returns.max())

    @property
    def final(self) -> float:
        """The mean return of the last evaluation."""
        return float(self.mean_returns[-1])


class _ArgsLoader:
    """Reads rl-zoo3's args.yml (an OrderedDict dump) without constructing arbitrary Python objects."""

    @staticmethod
    def load(path: Path) -> dict[str, Any]:
        import yaml

        class Loader(yaml.SafeLoader):
            pass

        def ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
            (pairs,) = loader.construct_sequence(node, deep=True)
            return dict(pairs)

        Loader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered_dict)
        Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda loader, suffix, node: None)
        with open(path) as file:
            return yaml.load(file, Loader=Loader) or {}


def _default_action_repeat(env: str) -> int:
    try:
        from envs import DMC_TASKS
    except ImportError:
        return 1
    match = re.match(r"^DistractingDMC-(?P<domain>.+)-(?P<task>[^-]+)-v\d+$", env)
    if match is None:
        return 1
    return int(DMC_TASKS.get((match["domain"], match["task"]), 4))


def _variant(path: Path) -> str | None:
    """The variant the runner's done record (``runner.json``, in the results tree) gives the run, if any."""
    record = path / "runner.json"
    if not record.is_file():
        return None
    try:
        return (json.loads(record.read_text()).get("spec") or {}).get("variant")
    except json.JSONDecodeError:
        return None


def _with_variant(algo: str, path: Path) -> str:
    """``algo``, or ``<algo>-<variant>`` for a run of a named variant (``RunSpec.variant``): its own row."""
    variant = _variant(path)
    return algo if variant is None else f"{algo}{VARIANT_SEPARATOR}{variant}"


def load_run(path: Path) -> Run | None:
    """The run in ``path`` (an rl-zoo3 run directory or a results folder), or None if it has no evaluations
    yet or nothing says which algorithm and env it is."""
    evaluations = path / "evaluations.npz"
    if not evaluations.is_file():
        return None
    run_file = path / "sb3_dsr_run.json"
    run = json.loads(run_file.read_text()) if run_file.is_file() else {}
    match = _RUN_DIR.match(path.name)
    env = run.get("env") or (match["env"] if match else None)
    algo = run.get("algo") or (path.parent.name if match else None)
    if env is None or algo is None:
        return None
    algo = _with_variant(algo, path)
    seed: int | None = None
    env_kwargs: dict[str, Any] = {}
    if run:
        seed, env_kwargs = run.get("seed"), run.get("env_kwargs") or {}
    else:
        # rl-zoo3 saves the env kwargs it used (the YAML's, or the command line's in their place) in config.yml;
        # args.yml has the command line's only.
        args = _ArgsLoader.load(path / env / "args.yml") if (path / env / "args.yml").is_file() else {}
        config = _ArgsLoader.load(path / env / "config.yml") if (path / env / "config.yml").is_file() else {}
        seed, env_kwargs = args.get("seed"), config.get("env_kwargs") or args.get("env_kwargs") or {}
    repeat = env_kwargs.get("action_repeat") if isinstance(env_kwargs, dict) else None
    with np.load(evaluations) as data:
        timesteps = np.asarray(data["timesteps"], dtype=np.int64)
        returns = np.asarray(data["results"], dtype=np.float64).reshape(len(timesteps), -1)
        metrics = {
            key[len("metric_") :]: np.asarray(data[key], dtype=np.float64).reshape(len(timesteps), -1)
            for key in data.files
            if key.startswith("metric_")
        }
    if timesteps.size == 0:
        return None
    return Run(
        path=path,
        algo=algo,
        env=env,
        seed=None if seed is None else int(seed),
        action_repeat=int(repeat) if repeat else _default_action_repeat(env),
        timesteps=timesteps,
        returns=returns,
        metrics=metrics,
        machines=[
            segment["machine"] for segment in run.get("segments", []) if isinstance(segment.get("machine"), dict)
        ],
    )


def find_runs(roots: Iterable[str | Path]) -> list[Run]:
    """Every run with evaluations below ``roots``, sorted by env, algo, seed."""
    runs = []
    for root in roots:
        for evaluations in sorted(Path(root).rglob("evaluations.npz")):
            run = load_run(evaluations.parent)
            if run is not None:
                runs.append(run)
    return sorted(runs, key=lambda r: (r.env, r.algo, -1 if r.seed is None else r.seed, str(r.path)))


# ------------------------------------------------------------------------------------------------ statistics
def mean_and_se(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (sample std with ddof=1 over sqrt(n); NaN for one value)."""
    array = np.asarray(values, dtype=np.float64)
    if array.size == 0:
        return math.nan, math.nan
    se = float(array.std(ddof=1) / math.sqrt(array.size)) if array.size > 1 else math.nan
    return float(array.mean()), se


def normalized_score(env: str, value: float | np.ndarray) -> float | np.ndarray:
    """DistractingDMC returns over 1000 (the suite's maximum); other returns as they are."""
    return value / DMC_MAX_RETURN if env.startswith("DistractingDMC-") else value


def suite(env: str) -> str:
    """The benchmark suite an env belongs to (its tasks are aggregated together)."""
    return "DistractingDMC" if env.startswith("DistractingDMC-") else env


def _count_label(value: int) -> str:
    """A count in a budget: 50000 -> 50K, 12500 -> 12.5K, 2000000 -> 2M; others with thousands separators."""
    if value >= 1_000_000 and value % 10_000 == 0:
        return f"{value / 1e6:g}M"
    if value >= 1_000 and value % 10 == 0:
        return f"{value / 1e3:g}K"
    return f"{value:,}"


def _span(values: Iterable[int]) -> str:
    ordered = sorted(set(values))
    low, high = _count_label(ordered[0]), _count_label(ordered[-1])
    return low if low == high else f"{low}-{high}"


def budget(runs: Sequence[Run]) -> str:
    """The runs' budget at their last evaluation in both units, e.g. ``50K frames (12.5K agent steps)``; a range
    where they differ (tasks of other action repeats, a run in progress)."""
    frames = _span(int(run.frames[-1]) for run in runs)
    steps = _span(int(run.timesteps[-1]) for run in runs)
    return f"{frames} frames ({steps} agent steps)"


# --------------------------------------------------------------------------------------------------- tables
def _fmt(mean: float, se: float, digits: int = 1) -> str:
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.{digits}f}" if math.isnan(se) else f"{mean:.{digits}f} ± {se:.{digits}f}"


def _groups(runs: Sequence[Run]) -> dict[tuple[str, str], list[Run]]:
    groups: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for run in runs:
        groups[(run.env, run.algo)].append(run)
    return dict(sorted(groups.items()))


def _detectable(values: Sequence[float], digits: int = 1) -> str:
    """The smallest difference from another arm of as many seeds and the same spread as ``values`` that the
    two-sided two-sample t-test at 5% detects with 80% power (:func:`stats.minimum_detectable_difference`)."""
    if len(values) < 2:
        return "n/a"
    return f"{stats.minimum_detectable_difference(float(np.std(values, ddof=1)), len(values)):.{digits}f}"


def _count(count: int, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def _machine_key(machine: dict[str, Any] | None) -> tuple[str, ...]:
    if machine is None:
        return ("not recorded",) * 6
    capability = str(machine.get("torch_cpu_capability", "?"))
    return (
        str(machine.get("cpu", "?")),
        capability + (", native bf16" if machine.get("cpu_native_bf16") else ""),
        str(machine.get("cuda") or machine.get("device", "?")),
        str(machine.get("encoder_dtype") or "float32 (stock policy)"),
        str(machine.get("torch", "?")),
        str(machine.get("code_revision") or "not a git checkout")[:12],
    )


def machines_table(runs: Sequence[Run]) -> str:
    """Where the runs ran: runs and run segments (a resumed run has several) per machine, software and encoder
    precision; runs from before the record was kept count as not recorded."""
    runs_per_key: dict[tuple[str, ...], set[int]] = defaultdict(set)
    segments_per_key: dict[tuple[str, ...], int] = defaultdict(int)
    for index, run in enumerate(runs):
        for machine in run.machines or [None]:
            key = _machine_key(machine)
            runs_per_key[key].add(index)
            segments_per_key[key] += 1
    lines = [
        "| CPU | torch CPU capability | device | encoder dtype | torch | code | runs | segments |",
        "|---|---|---|---|---|---|---:|---:|",
    ]
    for key in sorted(runs_per_key):
        lines.append("| " + " | ".join(key) + f" | {len(runs_per_key[key])} | {segments_per_key[key]} |")
    return "\n".join(lines)
