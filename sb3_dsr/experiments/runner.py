"""Run an experiment grid through rl-zoo3: skip finished runs, resume interrupted ones, locally or on Ray.

    python -m sb3_dsr.experiments.runner mini                # the grids of sb3_dsr.experiments.grids
    python -m sb3_dsr.experiments.runner mini --jobs 2       # two runs side by side (one thread each)
    python -m sb3_dsr.experiments.runner dmc --ray auto      # on the Ray cluster of $RAY_ADDRESS / `ray start`
    python -m sb3_dsr.experiments.runner dmc --jobs 4 --threads 3 --device cuda  # Table 1, 4 runs sharing a GPU
    python -m sb3_dsr.experiments.runner dmc --ray auto --gpus-per-run 0.25 --threads 3  # on a Ray GPU cluster
    python -m sb3_dsr.experiments.runner dmc --dry-run       # what would run, and the state of each run
    python -m sb3_dsr.experiments.runner mini --collect-only # copy finished runs' results, run nothing

Each run is ``python -m sb3_dsr.zoo train`` (rl-zoo3's train with sb3-dsr's experiment manager) in its own
log folder ``ROOT/seed_<seed>`` (so its rl-zoo3 run directory is ``ROOT/seed_<seed>/<algo>/<env>_1``), with
``--save-freq``: every checkpoint holds model, replay buffer and evaluation history and is committed
atomically (``checkpoint.json``). Before starting a run the runner looks at it:

* its results are in the results tree (``RESULTS/<algo>/<env>/seed_<seed>/runner.json``, see
  :func:`collect_run`): skipped, even when its logs are gone (another machine ran it);
* ``runner.json`` in its run directory says done (written only after the final model was saved with the
  planned number of timesteps): its results are collected, nothing is trained;
* a committed checkpoint: resumed from it (``python -m sb3_dsr.zoo resume``), to the same total number of
  timesteps; at most one checkpoint interval of work is lost;
* otherwise: (re)started from scratch.

So a grid interrupted in any way (SIGKILL, a lost Ray node, a reboot, a new machine with the repository's
``results/``) is finished by running the same command again. With ``--ray`` (or ``$RAY_ADDRESS`` set) every
run is one Ray task of ``--threads`` CPUs, retried by Ray if its worker dies (the retry resumes); ROOT must
then be on a file system that every node sees. Ray is an optional extra: ``pip install "sb3-dsr[ray]"``.

The results tree (``results/<grid>/`` by default) holds what the report needs and nothing that is large:
evaluations (of every evaluation condition), monitor files, the run file and rl-zoo3's configuration, never
checkpoints or replay buffers (:data:`RESULT_FILES`), so it can be committed to the repository.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_dsr.common.atomic import copy_atomic, write_json_atomic
from sb3_dsr.experiments.evidence import evidence_after_run
from sb3_dsr.experiments.grids import GRID_PRECISION, GRIDS, RunSpec, grid, select
from sb3_dsr.experiments.layout import (
    DONE_FILE,
    RunFailed,
    finished_record,
    log_folder,
    results_dir,
    run_dir,
    run_status,
)

__all__ = [
    "DONE_FILE",
    "RESULT_FILES",
    "RunFailed",
    "RunResult",
    "collect_run",
    "command_for",
    "execute_run",
    "final_timesteps",
    "results_dir",
    "run_dir",
    "run_grid",
    "run_status",
]

#: What :func:`collect_run` copies (glob patterns relative to the run directory; ``{env}`` is the env ID).
RESULT_FILES = (
    "evaluations.npz",
    "evaluations_*.npz",  # the further evaluation conditions (sb3_dsr.zoo.conditions), when the run has them
    "*monitor.csv",
    "sb3_dsr_run.json",
    "{env}/config.yml",
    "{env}/args.yml",
    "{env}/command.txt",
)


@dataclass
class RunResult:
    """What the runner did with one run.

    :param spec: the run
    :param action: ``"skipped"`` (results there already), ``"collected"`` (finished before, results copied
        now), ``"started"``, ``"resumed from <n>"`` or ``"failed"``
    :param num_timesteps: the timesteps of its final model
    :param seconds: wall time spent on it now
    :param error: why it failed
    :param evidence: what the evidence step after the run did (``None``: it was not asked for)
    """

    spec: RunSpec
    action: str
    num_timesteps: int | None
    seconds: float
    error: str | None = None
    evidence: str | None = None


def final_timesteps(model_zip: str | os.PathLike) -> int | None:
    """``num_timesteps`` stored in an SB3 model zip (read from its JSON ``data``), or None if unreadable."""
    try:
        with zipfile.ZipFile(model_zip) as archive:
            return int(json.loads(archive.read("data"))["num_timesteps"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def collect_run(root: str | os.PathLike, spec: RunSpec, results: str | os.PathLike) -> Path:
    """Copy a finished run's :data:`RESULT_FILES` into ``results_dir(results, spec)``; return that folder.

    Every file is copied atomically and ``runner.json`` last, so a folder without it is not a result (a
    collection killed half-way is simply done again).
    """
    source = run_dir(root, spec)
    done = finished_record(source, spec)
    if done is None:
        raise RunFailed(f"{spec.name} is not finished ({source / DONE_FILE} is missing): run it first.")
    target = results_dir(results, spec)
    for pattern in RESULT_FILES:
        for path in sorted(source.glob(pattern.format(env=spec.env))):
            if path.is_file():
                copy_atomic(path, target / path.relative_to(source))
    write_json_atomic(target / DONE_FILE, {**done, "collected": time.time()})
    return target


def command_for(
    root: str | os.PathLike, spec: RunSpec, threads: int = 1, device: str | None = None
) -> tuple[list[str], str]:
    """The command that brings ``spec`` forward now, and what it does (``"started"`` / ``"resumed from <n>"``).

    For a new run, a directory left by an attempt that died before its first checkpoint is removed. ``device``
    (``"cuda"``, ``"cuda:1"``, ``"cpu"``; ``None``: rl-zoo3's ``auto``) goes into a new run's command, so a
    resumed run keeps the device it was started with; ``threads`` is the runner's own, for a resumed run too
    (a run started beside another on one core each can be finished alone on two).
    """
    status, steps = run_status(root, spec)
    directory = run_dir(root, spec)
    if status == "done":
        raise RunFailed(f"{spec.name} is finished already ({directory / DONE_FILE}).")
    if status == "resumable":
        command = [sys.executable, "-m", "sb3_dsr.zoo", "resume", str(directory), "--num-threads", str(threads)]
        return command, f"resumed from {steps}"
    algo_dir = directory.parent
    others = sorted(p.name for p in algo_dir.glob(f"{spec.env}_*") if p.is_dir() and p != directory)
    if others:
        raise RunFailed(
            f"{algo_dir} holds other runs of {spec.env} ({', '.join(others)}), so rl-zoo3 would not write "
            f"{directory.name}: give the grid its own --root."
        )
    if directory.exists():
        shutil.rmtree(directory)  # an attempt that never reached its first checkpoint
    command = [
        sys.executable, "-m", "sb3_dsr.zoo", "train", "--no-summary",
        "--algo", spec.algo, "--env", spec.env, "--seed", str(spec.seed),
        "-f", str(log_folder(root, spec)),
        "--save-freq", str(spec.save_freq), "--num-threads", str(threads), "--log-interval", "10",
    ]  # fmt: skip
    if spec.n_timesteps is not None:
        command += ["-n", str(spec.n_timesteps)]
    if device is not None:
        command += ["--device", device]
    return command + list(spec.args), "started"


def child_environment(threads: int) -> dict[str, str]:
    """The environment of a run's process: ``threads`` OpenMP/MKL threads, headless MuJoCo rendering."""
    env = dict(os.environ)
    for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[name] = str(threads)
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _log_tail(path: Path, lines: int = 25) -> str:
    try:
        return "".join(path.read_text(errors="replace").splitlines(keepends=True)[-lines:])
    except OSError:
        return ""


def execute_run(
    root: str | os.PathLike,
    spec: RunSpec,
    threads: int = 1,
    keep_replay_buffer: bool = False,
    results: str | os.PathLike | None = None,
    device: str | None = None,
) -> RunResult:
    """Bring one run to its end: skip, resume or start it, then collect its results; raise :class:`RunFailed`
    if it does not finish.

    Once the run is done its checkpointed replay buffer (needed only to resume; about 2 GiB at the paper's
    size) is deleted unless ``keep_replay_buffer``. A lock file beside the run directory (``<env>_1.lock``,
    ``flock``) keeps two runners from working on the same run at once; the lock goes with the process that
    holds it, so a killed runner leaves none.

    :param root: the grid's log root
    :param spec: the run
    :param threads: torch/OpenMP threads of the run's process
    :param keep_replay_buffer: keep the finished run's buffer checkpoint
    :param results: the grid's results tree (``None``: do not collect, skip only what the logs say is done)
    :param device: torch device of a new run (``None``: rl-zoo3's ``auto``, a GPU if there is one)
    """
    import fcntl

    directory = run_dir(root, spec)
    directory.parent.mkdir(parents=True, exist_ok=True)
    with open(directory.parent / f"{directory.name}.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunFailed(f"{spec.name} is being run by another process (it holds {lock.name}).") from None
        return _execute_locked(root, spec, threads, keep_replay_buffer, results, device)


def _execute_locked(
    root: str | os.PathLike,
    spec: RunSpec,
    threads: int,
    keep_replay_buffer: bool,
    results: str | os.PathLike | None,
    device: str | None = None,
) -> RunResult:
    start = time.perf_counter()
    status, steps = run_status(root, spec, results)
    if status == "collected" or (status == "done" and results is None):
        return RunResult(spec, "skipped", steps, 0.0)
    if status == "done":
        collect_run(root, spec, results)
        return RunResult(spec, "collected", steps, time.perf_counter() - start)
    command, action = command_for(root, spec, threads, device)
    directory = run_dir(root, spec)
    log_path = directory.parent / f"{directory.name}.log"
    with open(log_path, "a") as log:
        log.write(f"\n===== {time.strftime('%Y-%m-%d %H:%M:%S')} {action}: {' '.join(command)}\n")
        log.flush()
        returncode = subprocess.call(command, stdout=log, stderr=subprocess.STDOUT, env=child_environment(threads))
    if returncode != 0:
        raise RunFailed(f"{spec.name} exited with code {returncode}; end of {log_path}:\n{_log_tail(log_path)}")
    from sb3_dsr.zoo.runs import read_run_file

    planned = spec.n_timesteps if spec.n_timesteps is not None else int(read_run_file(directory)["n_timesteps"])
    reached = final_timesteps(directory / f"{spec.env}.zip")
    if reached != planned:
        raise RunFailed(
            f"{spec.name} stopped at {reached} of {planned} timesteps (interrupted?): run the grid again to "
            f"resume it. End of {log_path}:\n{_log_tail(log_path)}"
        )
    write_json_atomic(
        directory / DONE_FILE,
        {"status": "done", "spec": spec.to_dict(), "num_timesteps": reached, "finished": time.time()},
    )
    if not keep_replay_buffer:
        for path in directory.glob("*_replay_buffer_*_steps.pkl"):
            path.unlink()
    if results is not None:
        collect_run(root, spec, results)
    return RunResult(spec, action, reached, time.perf_counter() - start)


def _safe_execute(
    root: str,
    spec: RunSpec,
    threads: int,
    keep_replay_buffer: bool = False,
    results: str | None = None,
    device: str | None = None,
    evidence: tuple[tuple[RunSpec, ...], dict[str, Any]] | None = None,
) -> RunResult:
    start = time.perf_counter()
    try:
        outcome = execute_run(root, spec, threads, keep_replay_buffer, results, device)
    except RunFailed as error:
        return RunResult(spec, "failed", None, time.perf_counter() - start, str(error))
    if evidence is not None and results is not None:
        grid_specs, kwargs = evidence
        outcome.evidence = evidence_after_run(grid_specs, spec, root, results, kwargs)
    return outcome


def _check_unique(specs: Sequence[RunSpec], root: str | os.PathLike) -> None:
    directories = [run_dir(root, spec) for spec in specs]
    if len(set(directories)) != len(directories):
        raise ValueError("Two runs of the grid share one directory (same algo, env and seed): make them unique.")


def run_grid(
    specs: Iterable[RunSpec],
    root: str | os.PathLike,
    jobs: int = 1,
    threads: int = 1,
    ray_address: str | None = None,
    keep_replay_buffers: bool = False,
    results: str | os.PathLike | None = None,
    device: str | None = None,
    gpus_per_run: float = 0.0,
    evidence: dict[str, dict[str, Any]] | None = None,
    evidence_specs: Iterable[RunSpec] | None = None,
) -> list[RunResult]:
    """Run every spec (skipping finished ones, resuming interrupted ones); failures are returned, not raised.

    :param specs: the runs
    :param root: the grid's log root
    :param jobs: runs side by side when local
    :param threads: torch/OpenMP threads per run (and CPUs per Ray task)
    :param ray_address: ``None`` runs locally; ``"local"`` starts a private Ray instance of ``jobs * threads``
        CPUs; anything else (``"auto"``, ``"ray://host:10001"``) is passed to ``ray.init(address=...)``
    :param keep_replay_buffers: keep each finished run's checkpointed replay buffer (deleted by default)
    :param results: the results tree: runs found there are skipped, finished runs are copied there
    :param device: torch device of new runs (``None``: rl-zoo3's ``auto``: a GPU where there is one; locally,
        ``jobs`` runs then share it)
    :param gpus_per_run: on Ray, the GPUs each run's task asks for (e.g. 0.25: four runs per GPU); Ray gives a
        task without GPUs none (it hides them), so set this on a GPU cluster
    :param evidence: after each finished DistractingDMC run, its state probe and (once the runs of its task and
        seed are all in) their t-SNE, into the results tree (:mod:`sb3_dsr.experiments.evidence`):
        ``{"probe": {...}, "tsne": {...}}`` are the tools' arguments (``{}``: their defaults); ``None``: no
        evidence step
    :param evidence_specs: the runs a finished run's t-SNE may pair it with (default: ``specs``); give the whole
        grid when ``specs`` is part of it (one runner per algorithm), so that whichever runner brings in the last
        latents of a task and seed draws their figure
    """
    specs = list(specs)
    root = str(Path(root).resolve())
    results = None if results is None else str(Path(results).resolve())
    _check_unique(specs, root)
    after = None if evidence is None else (tuple(specs if evidence_specs is None else evidence_specs), evidence)
    if ray_address is None:

        def one(spec: RunSpec) -> RunResult:
            return _safe_execute(root, spec, threads, keep_replay_buffers, results, device, after)

        if jobs <= 1:
            return [one(spec) for spec in specs]
        with ThreadPoolExecutor(max_workers=jobs) as pool:  # each thread only waits on its run's process
            return list(pool.map(one, specs))
    return _run_on_ray(
        specs, root, jobs, threads, ray_address, keep_replay_buffers, results, device, gpus_per_run, after
    )


def _run_on_ray(
    specs: list[RunSpec],
    root: str,
    jobs: int,
    threads: int,
    address: str,
    keep_replay_buffers: bool,
    results: str | None,
    device: str | None = None,
    gpus_per_run: float = 0.0,
    evidence: tuple[tuple[RunSpec, ...], dict[str, Any]] | None = None,
) -> list[RunResult]:
    try:
        import ray
    except ImportError:
        raise RunFailed('Ray is not installed: pip install "sb3-dsr[ray]" (or drop --ray).') from None
    started_here = not ray.is_initialized()
    if started_here:
        if address == "local":
            ray.init(num_cpus=max(jobs, 1) * threads, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        # The workers get this module's functions by value, so a checkout's runner is the one that runs.
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
        ray.cloudpickle.register_pickle_by_value(sys.modules[RunSpec.__module__])
        task = ray.remote(num_cpus=threads, num_gpus=gpus_per_run, max_retries=2)(_safe_execute)
        return ray.get(
            [task.remote(root, spec, threads, keep_replay_buffers, results, device, evidence) for spec in specs]
        )
    finally:
        if started_here:
            ray.shutdown()


def _table(rows: list[list[str]], header: list[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def precision_mismatch(grid_name: str, device: str | None) -> str | None:
    """Why this machine may not run grid ``grid_name`` (its :data:`~sb3_dsr.experiments.grids.GRID_PRECISION`
    needs native bf16 and neither the CPU nor the CUDA device has it), or None."""
    if GRID_PRECISION.get(grid_name) != "bf16":
        return None
    import torch as th

    from sb3_dsr.drq.policies import cpu_has_native_bf16
    from sb3_dsr.zoo.provenance import cpu_model

    on_cuda = th.cuda.is_available() and (device is None or device.startswith("cuda"))
    if (on_cuda and th.cuda.is_bf16_supported()) or cpu_has_native_bf16():
        return None
    return (
        f"grid {grid_name!r} computes in bf16 on every run (its protocol), and this machine has no native bf16 "
        f"({cpu_model()}: no AMX or AVX512-BF16, no CUDA GPU with bf16): run it on a machine that has, or run "
        "another grid here."
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sb3_dsr.experiments.runner GRID ...`` (see the module documentation)."""
    parser = argparse.ArgumentParser(prog="python -m sb3_dsr.experiments.runner", description=__doc__.split("\n\n")[0])
    parser.add_argument("grid", choices=sorted(GRIDS), help="which grid of sb3_dsr.experiments.grids")
    parser.add_argument("--root", default=None, help="log root of the grid (default: logs/<grid>)")
    parser.add_argument("--results", default=None, help="results tree of the grid (default: results/<grid>)")
    parser.add_argument("--no-results", action="store_true", help="neither read nor write a results tree")
    parser.add_argument("--collect-only", action="store_true", help="copy finished runs' results, run nothing")
    parser.add_argument("--jobs", type=int, default=1, help="runs side by side (local), CPUs of a local Ray")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run")
    parser.add_argument("--ray", default=os.environ.get("RAY_ADDRESS"), metavar="ADDRESS",
                        help="run on Ray: 'auto', 'local' (a private instance) or an address (default: $RAY_ADDRESS)")  # fmt: skip
    parser.add_argument("--local", action="store_true", help="run locally even if $RAY_ADDRESS is set")
    parser.add_argument("--algos", nargs="+", default=None, help="only these algorithms")
    parser.add_argument("--envs", nargs="+", default=None, help="only these envs (IDs or tasks: walker-stand)")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="only these seeds")
    parser.add_argument("--n-timesteps", type=int, default=None, help="override every run's agent steps")
    parser.add_argument("--dry-run", action="store_true", help="print the runs and their state, run nothing")
    parser.add_argument("--keep-replay-buffers", action="store_true", help="keep finished runs' buffer checkpoints")
    parser.add_argument("--device", default=None, help="torch device of new runs, e.g. cuda (default: rl-zoo3's auto)")
    parser.add_argument("--gpus-per-run", type=float, default=0.0, help="on Ray: GPUs per run, e.g. 0.25")
    parser.add_argument("--no-evidence", action="store_true",
                        help="no state probe / t-SNE after each finished DistractingDMC run (make evidence does it later)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.gpus_per_run < 0:
        parser.error(f"--gpus-per-run {args.gpus_per_run}: give a share of a GPU (0.25) or a count (1), not < 0")

    root = args.root or os.path.join("logs", args.grid)
    results = None if args.no_results else (args.results or os.path.join("results", args.grid))
    whole_grid = grid(args.grid, results)
    if args.n_timesteps is not None:
        whole_grid = [
            RunSpec(s.algo, s.env, s.seed, args.n_timesteps, min(s.save_freq, args.n_timesteps), s.args, s.variant)
            for s in whole_grid
        ]
    try:
        specs = select(whole_grid, args.algos, args.envs, args.seeds)
    except ValueError as error:
        parser.error(str(error))
    if args.dry_run or args.collect_only:
        rows = []
        for spec in specs:
            state, steps = run_status(root, spec, results)
            if args.collect_only and state == "done" and results is not None:
                collect_run(root, spec, results)
                state = "collected now"
            rows.append([spec.name, str(spec.n_timesteps or "yaml"), state, "" if steps is None else str(steps)])
        print(_table(rows, ["run", "agent steps", "state", "steps done"]))
        return 0
    address = None if args.local else args.ray
    unsuitable = precision_mismatch(args.grid, args.device)
    if unsuitable:
        parser.error(unsuitable)
    where = f"Ray: {address}" if address else "local"
    print(f"{len(specs)} runs of grid {args.grid!r} under {root}, results in {results or '(none)'} ({where})")
    outcomes = run_grid(
        specs, root, jobs=args.jobs, threads=args.threads, ray_address=address,
        keep_replay_buffers=args.keep_replay_buffers, results=results, device=args.device,
        gpus_per_run=args.gpus_per_run, evidence=None if args.no_evidence else {}, evidence_specs=whole_grid,
    )  # fmt: skip
    rows = [
        [r.spec.name, r.action, "" if r.num_timesteps is None else str(r.num_timesteps), f"{r.seconds / 60:.1f}"]
        for r in outcomes
    ]
    print(_table(rows, ["run", "action", "timesteps", "minutes"]))
    for outcome in outcomes:
        if outcome.evidence:
            print(f"{outcome.spec.name}: {outcome.evidence}")
    failed = [r for r in outcomes if r.error]
    for outcome in failed:
        print(f"\n{outcome.spec.name} FAILED:\n{outcome.error}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
