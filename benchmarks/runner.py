"""Run an experiment grid through rl-zoo3: skip finished runs, resume interrupted ones, locally or on Ray.

    python benchmarks/runner.py mini                   # the grids of benchmarks/grids.py: dmc, driving, mini, smoke
    python benchmarks/runner.py mini --jobs 2          # two runs side by side (one thread each)
    python benchmarks/runner.py dmc --ray auto         # on the Ray cluster of $RAY_ADDRESS / `ray start`
    python benchmarks/runner.py dmc --dry-run          # what would run, and the state of each run

Each run is ``python -m sb3_dsr.zoo train`` (= ``python -m rl_zoo3.train``) in its own log folder
``ROOT/seed_<seed>`` (so its rl-zoo3 run directory is ``ROOT/seed_<seed>/<algo>/<env>_1``), with
``--save-freq``: every checkpoint holds model, replay buffer and evaluation history and is committed
atomically (``checkpoint.json``). Before starting a run the runner looks at its directory:

* ``runner.json`` says done (written only after the final model was saved with the planned number of
  timesteps): skipped;
* a committed checkpoint: resumed from it (``python -m sb3_dsr.zoo resume``), to the same total number of
  timesteps; at most one checkpoint interval of work is lost;
* otherwise: (re)started from scratch.

So a grid interrupted in any way (SIGKILL, a lost Ray node, a reboot) is finished by running the same
command again. With ``--ray`` (or ``$RAY_ADDRESS`` set) every run is one Ray task of ``--threads`` CPUs,
retried by Ray if its worker dies (the retry resumes); ROOT must then be on a file system that every node
sees. Ray is an optional extra: ``pip install "sb3-dsr[ray]"``.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from grids import GRIDS, RunSpec, grid  # noqa: E402

__all__ = [
    "RunFailed",
    "RunResult",
    "command_for",
    "execute_run",
    "final_timesteps",
    "run_dir",
    "run_grid",
    "run_status",
]

DONE_FILE = "runner.json"


class RunFailed(RuntimeError):
    """A run's process failed or stopped short of its planned number of timesteps."""


@dataclass
class RunResult:
    spec: RunSpec
    action: str  # "skipped", "started", "resumed from <n>", "failed"
    num_timesteps: int | None
    seconds: float
    error: str | None = None


def run_dir(root: str | os.PathLike, spec: RunSpec) -> Path:
    """rl-zoo3's directory of ``spec`` under the grid root."""
    return Path(root) / f"seed_{spec.seed}" / spec.algo / f"{spec.env}_1"


def final_timesteps(model_zip: str | os.PathLike) -> int | None:
    """``num_timesteps`` stored in an SB3 model zip (read from its JSON ``data``), or None if unreadable."""
    try:
        with zipfile.ZipFile(model_zip) as archive:
            return int(json.loads(archive.read("data"))["num_timesteps"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        with open(path) as file:
            return json.load(file)
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def run_status(root: str | os.PathLike, spec: RunSpec) -> tuple[str, int | None]:
    """``("done", steps)``, ``("resumable", checkpoint_steps)`` or ``("new", None)``."""
    from sb3_dsr.zoo import RUN_FILE
    from sb3_dsr.zoo_callbacks import latest_checkpoint

    directory = run_dir(root, spec)
    done = _read_json(directory / DONE_FILE)
    if done is not None and done.get("status") == "done":
        if done.get("spec") != spec.to_dict():
            raise RunFailed(
                f"{directory} holds a finished run of a different specification ({done.get('spec')} vs "
                f"{spec.to_dict()}): use another --root, or delete that directory to run it again."
            )
        return "done", done.get("num_timesteps")
    checkpoint = latest_checkpoint(directory)
    if checkpoint is not None and (directory / RUN_FILE).is_file():
        return "resumable", checkpoint.num_timesteps
    return "new", None


def command_for(root: str | os.PathLike, spec: RunSpec, threads: int = 1) -> tuple[list[str], str]:
    """The command that brings ``spec`` forward now, and what it does (``"started"`` / ``"resumed from <n>"``).

    For a new run, a directory left by an attempt that died before its first checkpoint is removed.
    """
    status, steps = run_status(root, spec)
    directory = run_dir(root, spec)
    if status == "done":
        raise RunFailed(f"{spec.name} is finished already ({directory / DONE_FILE}).")
    if status == "resumable":
        return [sys.executable, "-m", "sb3_dsr.zoo", "resume", str(directory)], f"resumed from {steps}"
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
        sys.executable, "-m", "sb3_dsr.zoo", "train",
        "--algo", spec.algo, "--env", spec.env, "--seed", str(spec.seed),
        "-f", str(Path(root) / f"seed_{spec.seed}"),
        "--save-freq", str(spec.save_freq), "--num-threads", str(threads), "--log-interval", "10",
    ]  # fmt: skip
    if spec.n_timesteps is not None:
        command += ["-n", str(spec.n_timesteps)]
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
    root: str | os.PathLike, spec: RunSpec, threads: int = 1, keep_replay_buffer: bool = False
) -> RunResult:
    """Bring one run to its end: skip, resume or start it; raise :class:`RunFailed` if it does not finish.

    Once the run is done its checkpointed replay buffer (needed only to resume; about 2 GiB at the paper's
    size) is deleted unless ``keep_replay_buffer``. A lock file beside the run directory (``<env>_1.lock``, ``flock``) keeps two runners from working on
    the same run at once; the lock goes with the process that holds it, so a killed runner leaves none.
    """
    import fcntl

    directory = run_dir(root, spec)
    directory.parent.mkdir(parents=True, exist_ok=True)
    with open(directory.parent / f"{directory.name}.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunFailed(f"{spec.name} is being run by another process (it holds {lock.name}).") from None
        return _execute_locked(root, spec, threads, keep_replay_buffer)


def _execute_locked(root: str | os.PathLike, spec: RunSpec, threads: int, keep_replay_buffer: bool) -> RunResult:
    start = time.perf_counter()
    status, steps = run_status(root, spec)
    if status == "done":
        return RunResult(spec, "skipped", steps, 0.0)
    command, action = command_for(root, spec, threads)
    directory = run_dir(root, spec)
    log_path = directory.parent / f"{directory.name}.log"
    with open(log_path, "a") as log:
        log.write(f"\n===== {time.strftime('%Y-%m-%d %H:%M:%S')} {action}: {' '.join(command)}\n")
        log.flush()
        returncode = subprocess.call(command, stdout=log, stderr=subprocess.STDOUT, env=child_environment(threads))
    if returncode != 0:
        raise RunFailed(f"{spec.name} exited with code {returncode}; end of {log_path}:\n{_log_tail(log_path)}")
    from sb3_dsr.zoo import read_run_file

    planned = spec.n_timesteps if spec.n_timesteps is not None else int(read_run_file(directory)["n_timesteps"])
    reached = final_timesteps(directory / f"{spec.env}.zip")
    if reached != planned:
        raise RunFailed(
            f"{spec.name} stopped at {reached} of {planned} timesteps (interrupted?): run the grid again to "
            f"resume it. End of {log_path}:\n{_log_tail(log_path)}"
        )
    from sb3_dsr.zoo_callbacks import write_json_atomic

    write_json_atomic(
        directory / DONE_FILE,
        {"status": "done", "spec": spec.to_dict(), "num_timesteps": reached, "finished": time.time()},
    )
    if not keep_replay_buffer:
        for path in directory.glob("*_replay_buffer_*_steps.pkl"):
            path.unlink()
    return RunResult(spec, action, reached, time.perf_counter() - start)


def _safe_execute(root: str, spec: RunSpec, threads: int, keep_replay_buffer: bool = False) -> RunResult:
    start = time.perf_counter()
    try:
        return execute_run(root, spec, threads, keep_replay_buffer)
    except RunFailed as error:
        return RunResult(spec, "failed", None, time.perf_counter() - start, str(error))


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
) -> list[RunResult]:
    """Run every spec (skipping finished ones, resuming interrupted ones); failures are returned, not raised.

    :param specs: the runs
    :param root: the grid's log root
    :param jobs: runs side by side when local
    :param threads: torch/OpenMP threads per run (and CPUs per Ray task)
    :param ray_address: ``None`` runs locally; ``"local"`` starts a private Ray instance of ``jobs * threads``
        CPUs; anything else (``"auto"``, ``"ray://host:10001"``) is passed to ``ray.init(address=...)``
    :param keep_replay_buffers: keep each finished run's checkpointed replay buffer (deleted by default)
    """
    specs = list(specs)
    root = str(Path(root).resolve())
    _check_unique(specs, root)
    if ray_address is None:
        if jobs <= 1:
            return [_safe_execute(root, spec, threads, keep_replay_buffers) for spec in specs]
        with ThreadPoolExecutor(max_workers=jobs) as pool:  # each thread only waits on its run's process
            return list(pool.map(lambda spec: _safe_execute(root, spec, threads, keep_replay_buffers), specs))
    return _run_on_ray(specs, root, jobs, threads, ray_address, keep_replay_buffers)


def _run_on_ray(
    specs: list[RunSpec], root: str, jobs: int, threads: int, address: str, keep_replay_buffers: bool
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
        # The workers get this module's functions by value: they need sb3-dsr installed, not this checkout.
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
        ray.cloudpickle.register_pickle_by_value(sys.modules[RunSpec.__module__])
        task = ray.remote(num_cpus=threads, max_retries=2)(_safe_execute)
        return ray.get([task.remote(root, spec, threads, keep_replay_buffers) for spec in specs])
    finally:
        if started_here:
            ray.shutdown()


def _table(rows: list[list[str]], header: list[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("grid", choices=sorted(GRIDS), help="which grid of benchmarks/grids.py")
    parser.add_argument("--root", default=None, help="log root of the grid (default: logs/<grid>)")
    parser.add_argument("--jobs", type=int, default=1, help="runs side by side (local), CPUs of a local Ray")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run")
    parser.add_argument("--ray", default=os.environ.get("RAY_ADDRESS"), metavar="ADDRESS",
                        help="run on Ray: 'auto', 'local' (a private instance) or an address (default: $RAY_ADDRESS)")  # fmt: skip
    parser.add_argument("--local", action="store_true", help="run locally even if $RAY_ADDRESS is set")
    parser.add_argument("--algos", nargs="+", default=None, help="only these algorithms")
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="only these seeds")
    parser.add_argument("--n-timesteps", type=int, default=None, help="override every run's agent steps")
    parser.add_argument("--dry-run", action="store_true", help="print the runs and their state, run nothing")
    parser.add_argument("--keep-replay-buffers", action="store_true", help="keep finished runs' buffer checkpoints")
    args = parser.parse_args(argv)

    specs = grid(args.grid)
    if args.algos:
        specs = [s for s in specs if s.algo in args.algos]
    if args.seeds is not None:
        specs = [s for s in specs if s.seed in args.seeds]
    if args.n_timesteps is not None:
        specs = [
            RunSpec(s.algo, s.env, s.seed, args.n_timesteps, min(s.save_freq, args.n_timesteps), s.args) for s in specs
        ]
    root = args.root or os.path.join("logs", args.grid)
    if args.dry_run:
        rows = []
        for spec in specs:
            state, steps = run_status(root, spec)
            rows.append([spec.name, str(spec.n_timesteps or "yaml"), state, "" if steps is None else str(steps)])
        print(_table(rows, ["run", "agent steps", "state", "steps done"]))
        return 0
    address = None if args.local else args.ray
    print(f"{len(specs)} runs of grid {args.grid!r} under {root} ({'Ray: ' + address if address else 'local'})")
    results = run_grid(
        specs, root, jobs=args.jobs, threads=args.threads, ray_address=address,
        keep_replay_buffers=args.keep_replay_buffers,
    )  # fmt: skip
    rows = [
        [r.spec.name, r.action, "" if r.num_timesteps is None else str(r.num_timesteps), f"{r.seconds / 60:.1f}"]
        for r in results
    ]
    print(_table(rows, ["run", "action", "timesteps", "minutes"]))
    failed = [r for r in results if r.error]
    for result in failed:
        print(f"\n{result.spec.name} FAILED:\n{result.error}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
