"""What rl-zoo3 needs to know about this project's algorithms, and how runs are resumed.

After ``pip install`` of sb3-dsr, ``python -m rl_zoo3.train --algo drq_dsr --env DistractingDMC-reacher-easy-v0``
works with no other flag, and so do ``rl_zoo3.enjoy`` and ``rl_zoo3.record_video``. The mechanism:

* ``sb3_dsr_zoo.pth`` (installed into site-packages) runs :func:`sb3_dsr.zoo_hook.install` at interpreter
  start, which only puts a finder on ``sys.meta_path`` (measured: about a millisecond or less per start,
  ``benchmarks/bench_zoo_hook.py``);
* when rl-zoo3 imports ``rl_zoo3.utils``, :func:`patch_utils` adds ``drq`` and ``drq_dsr`` to its ``ALGOS``
  (before the ``--algo`` choices are built) and imports :mod:`envs`, which registers the environment IDs;
* when it imports ``rl_zoo3.exp_manager``, :func:`patch_exp_manager` changes ``ExperimentManager`` for
  these two algorithms only (every other algorithm runs stock rl-zoo3 code):

  - hyperparameters default to this project's ``hyperparams/<algo>.yml`` (``--conf-file`` still wins);
  - the YAML may also set ``eval_freq``, ``n_eval_episodes``, ``eval_env_kwargs`` (layered over the training
    env's kwargs: the eval env is the training env with the test videos) and ``eval_metrics`` (a
    ``module:function`` that turns one evaluation episode's step infos into metrics, stored in
    ``evaluations.npz``); ``--eval-freq``, ``--eval-episodes`` and ``--eval-env-kwargs`` win over them;
  - ``--save-freq`` checkpoints carry the replay buffer, the evaluation history and the best model and are
    committed atomically (:mod:`sb3_dsr.zoo_callbacks`); ``evaluations.npz`` is replaced atomically;
  - ``-i rl_model_<n>_steps.zip`` of such a checkpoint also loads that checkpoint's replay buffer;
  - :func:`resume` (``python -m sb3_dsr.zoo resume RUN_DIR``) continues a killed run in its own directory
    from its last checkpoint to the same total number of timesteps, with its evaluation history.

Loading a model for inference (``enjoy``, ``record_video``) reserves no replay memory whatever
``buffer_size`` says, because :class:`~sb3_dsr.buffers.SequenceReplayBuffer` allocates on its first ``add``.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import json
import os
import re
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "ALGORITHMS",
    "RUN_FILE",
    "YAML_EXTRAS",
    "ResumeError",
    "hyperparams_dir",
    "hyperparams_file",
    "main",
    "patch_exp_manager",
    "patch_utils",
    "read_run_file",
    "resume",
]

#: rl-zoo3 algorithm name -> (module, class).
ALGORITHMS: dict[str, tuple[str, str]] = {
    "drq": ("sb3_dsr.drq.drq", "DrQ"),
    "drq_dsr": ("sb3_dsr.drq_dsr.drq_dsr", "DrQDSR"),
}
#: Keys of this project's YAML that configure the experiment rather than the algorithm.
YAML_EXTRAS = ("eval_freq", "n_eval_episodes", "eval_env_kwargs", "eval_metrics")
#: Written into each run directory: how the run was started (to resume it) and its segments.
RUN_FILE = "sb3_dsr_run.json"
RUN_FILE_FORMAT = 1
# rl-zoo3's command-line defaults of the settings that the YAML may also give.
_CLI_DEFAULTS = {"eval_freq": (("--eval-freq",), 25000), "n_eval_episodes": (("--eval-episodes",), 5)}
_MONITOR = re.compile(r"^(\d+)\.monitor\.csv$")
_CHECKPOINT_FILE = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip$")


class ResumeError(RuntimeError):
    """A run directory cannot be resumed (the message says why and what to do)."""


# ------------------------------------------------------------------------------------------ hyperparameters
def hyperparams_dir() -> Path:
    """The folder of this project's rl-zoo3 YAML files.

    A wheel ships them as ``sb3_dsr/hyperparams/`` (copied there by ``setup.py``'s ``build_py``); an editable
    install or a source checkout reads the repository's top-level ``hyperparams/`` folder.
    """
    here = Path(__file__).resolve().parent
    for candidate in (here / "hyperparams", here.parent / "hyperparams"):
        if (candidate / "drq_dsr.yml").is_file():
            return candidate
    raise FileNotFoundError(
        f"sb3-dsr's hyperparameter files are missing (looked in {here / 'hyperparams'} and "
        f"{here.parent / 'hyperparams'}): reinstall sb3-dsr (pip install .), or pass --conf-file."
    )


def hyperparams_file(algo: str) -> Path:
    """This project's YAML of ``algo`` (``"drq"`` or ``"drq_dsr"``)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"{algo!r} is not an sb3-dsr algorithm: use one of {sorted(ALGORITHMS)}.")
    return hyperparams_dir() / f"{algo}.yml"


def _explicitly_set(key: str, value: Any, manager_default: Any) -> bool:
    """Whether ``--eval-freq`` / ``--eval-episodes`` (or the ExperimentManager argument) was set by the user.

    A value other than rl-zoo3's command-line default and the ExperimentManager default counts as set;
    the default value counts as set only if its flag is on the command line.
    """
    flags, cli_default = _CLI_DEFAULTS[key]
    if value not in (cli_default, manager_default):
        return True
    return any(arg == flag or arg.startswith(flag + "=") for arg in sys.argv[1:] for flag in flags)


# --------------------------------------------------------------------------------------------- run files
def read_run_file(run_dir: str | os.PathLike) -> dict[str, Any]:
    """The run's :data:`RUN_FILE` (raises :class:`ResumeError` if it is missing or unreadable)."""
    path = Path(run_dir) / RUN_FILE
    try:
        with open(path) as file:
            return json.load(file)
    except FileNotFoundError:
        raise ResumeError(
            f"{run_dir} is not an sb3-dsr run directory ({RUN_FILE} is missing): give the folder that "
            "rl-zoo3 created for the run, e.g. logs/drq_dsr/DistractingDMC-reacher-easy-v0_1."
        ) from None
    except json.JSONDecodeError as error:
        raise ResumeError(f"{path} is damaged ({error}): the run cannot be resumed, start it again.") from None


def _write_run_file(run_dir: Path, payload: dict[str, Any]) -> None:
    from sb3_dsr.zoo_callbacks import write_json_atomic

    write_json_atomic(run_dir / RUN_FILE, payload)


@dataclass
class _Resume:
    run_dir: Path
    checkpoint: Any  # sb3_dsr.zoo_callbacks.Checkpoint


@dataclass
class _RunState:
    """What the patched ExperimentManager keeps for one of our runs."""

    resume: _Resume | None = None
    yaml_extras: dict[str, Any] | None = None


_pending_resume: _Resume | None = None


def _split_monitor_files(run_dir: Path, segment_start: int, resume_steps: int, n_envs: int) -> None:
    """Keep the episodes of the current ``<rank>.monitor.csv`` files that ended by ``resume_steps``.

    The kept rows move to ``<rank>.from-<segment_start>.monitor.csv`` (SB3's ``load_results`` reads every
    ``*monitor.csv``), because the resumed process starts a new ``<rank>.monitor.csv``.
    """
    limit = max(resume_steps - segment_start, 0) // max(n_envs, 1)
    for path in sorted(run_dir.iterdir()):
        match = _MONITOR.match(path.name)
        if match is None:
            continue
        lines = path.read_text().splitlines(keepends=True)
        kept = lines[:2]  # the JSON header and the CSV header
        steps = 0
        for line in lines[2:]:
            fields = line.strip().split(",")
            if len(fields) < 3:
                continue  # a row torn by the kill
            try:
                steps += int(float(fields[1]))
            except ValueError:
                continue
            if steps > limit:
                break
            kept.append(line)
        if len(kept) > 2:
            target = run_dir / f"{match.group(1)}.from-{segment_start}.monitor.csv"
            tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
            tmp.write_text("".join(kept))
            os.replace(tmp, target)
        path.unlink()


def _prepare_run_dir_for_resume(run_dir: Path, checkpoint: Any) -> dict[str, Any]:
    """Bring the directory back to the state of ``checkpoint``; return the updated run file."""
    from sb3_dsr.zoo_callbacks import checkpoint_steps

    run = read_run_file(run_dir)
    steps = checkpoint.num_timesteps
    segment_start = int(run["segments"][-1]["start"]) if run.get("segments") else 0
    _split_monitor_files(run_dir, segment_start, steps, int(run.get("n_envs", 1)))
    for path in run_dir.iterdir():
        if ".tmp-" in path.name and path.is_file():  # a write that the kill interrupted
            path.unlink()
        elif path.suffix in (".zip", ".pkl") and (checkpoint_steps(path.name) or 0) > steps:
            path.unlink()  # checkpoint files after the committed checkpoint (not in its history)
    best = run_dir / "best_model.zip"
    if checkpoint.best_model_path is not None:
        if not (best.exists() and os.path.samefile(best, checkpoint.best_model_path)):
            os.replace(_copy_for_restore(checkpoint.best_model_path), best)
    elif best.exists():
        best.unlink()  # saved after the checkpoint: not part of the history being resumed
    run.setdefault("segments", []).append({"start": steps})
    _write_run_file(run_dir, run)
    return run


def _copy_for_restore(path: Path) -> Path:
    """A hard link (or copy) of ``path`` under a temporary name, so the snapshot itself survives."""
    from sb3_dsr.zoo_callbacks import link_or_copy

    tmp = path.with_name(f"{path.name}.restore-{os.getpid()}")
    link_or_copy(path, tmp)
    return tmp


# ------------------------------------------------------------------------------------------------ patches
def patch_utils(module: Any) -> None:
    """Add ``drq`` / ``drq_dsr`` to ``rl_zoo3.utils.ALGOS`` and register the environments (idempotent)."""
    for name, (module_name, class_name) in ALGORITHMS.items():
        module.ALGOS.setdefault(name, getattr(importlib.import_module(module_name), class_name))
    try:
        importlib.import_module("envs")  # registers DistractingDMC-*-v0 and DrivingDistracted-v0 (cheap)
    except ImportError as error:
        warnings.warn(
            f"sb3-dsr: the environment package 'envs' could not be imported ({error}); DistractingDMC and "
            "DrivingDistracted IDs are not registered. Reinstall sb3-dsr (pip install -e .).",
            RuntimeWarning,
            stacklevel=2,
        )


def patch_exp_manager(module: Any) -> None:
    """Change ``rl_zoo3.exp_manager.ExperimentManager`` for this project's algorithms (idempotent)."""
    manager = module.ExperimentManager
    if getattr(manager, "_sb3_dsr_patched", False):
        return
    algos = module.ALGOS
    init_signature = inspect.signature(manager.__init__)
    defaults = {key: init_signature.parameters[key].default for key in ("eval_freq", "n_eval_episodes")}

    def ours(self: Any) -> _RunState | None:
        return getattr(self, "_sb3_dsr", None)

    original_init = manager.__init__

    @functools.wraps(original_init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        original_init(self, *args, **kwargs)
        if self.algo not in ALGORITHMS:
            return
        global _pending_resume
        state = _RunState()
        self._sb3_dsr = state
        if not init_signature.bind(self, *args, **kwargs).arguments.get("config"):
            self.config = str(hyperparams_file(self.algo))
        if _pending_resume is not None:
            state.resume, _pending_resume = _pending_resume, None
            run = read_run_file(state.resume.run_dir)
            if (run["algo"], run["env"]) != (self.algo, str(self.env_name.gym_id)):
                raise ResumeError(
                    f"{state.resume.run_dir} holds a {run['algo']} run on {run['env']}, not {self.algo} on "
                    f"{self.env_name.gym_id}."
                )
            self.save_path = str(state.resume.run_dir)
            self.params_path = f"{self.save_path}/{self.env_name}"
            self.trained_agent = str(state.resume.checkpoint.model_path)
            self.continue_training = True

    original_read = manager.read_hyperparameters

    @functools.wraps(original_read)
    def read_hyperparameters(self: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        hyperparams, saved = original_read(self)
        state = ours(self)
        if state is None:
            return hyperparams, saved
        extras = {key: hyperparams.pop(key) for key in YAML_EXTRAS if key in hyperparams}
        state.yaml_extras = extras
        for key in ("eval_freq", "n_eval_episodes"):
            if key in extras and not _explicitly_set(key, getattr(self, key), defaults[key]):
                setattr(self, key, int(extras[key]))
        return hyperparams, saved

    original_create_callbacks = manager.create_callbacks

    @functools.wraps(original_create_callbacks)
    def create_callbacks(self: Any) -> None:
        state = ours(self)
        if state is None:
            return original_create_callbacks(self)
        extras = state.yaml_extras or {}
        # The eval env is the training env with the YAML's eval_env_kwargs, then the command line's, on top.
        self.eval_env_kwargs = {
            **self.env_kwargs,
            **(extras.get("eval_env_kwargs") or {}),
            **(self._eval_env_kwargs_args or {}),
        }
        original_create_callbacks(self)
        _replace_callbacks(self, state, extras)

    original_setup = manager.setup_experiment

    @functools.wraps(original_setup)
    def setup_experiment(self: Any) -> Any:
        state = ours(self)
        if state is None:
            return original_setup(self)
        run: dict[str, Any] | None = None
        if state.resume is not None:
            run = _prepare_run_dir_for_resume(state.resume.run_dir, state.resume.checkpoint)
        result = original_setup(self)
        _record_run(self, run)
        return result

    original_load = manager._load_pretrained_agent

    @functools.wraps(original_load)
    def _load_pretrained_agent(self: Any, hyperparams: dict[str, Any], env: Any) -> Any:
        state = ours(self)
        if state is None:
            return original_load(self, hyperparams, env)
        if state.resume is None:
            model = original_load(self, hyperparams, env)
            _load_sibling_buffer(model, Path(self.trained_agent))
            return model
        checkpoint = state.resume.checkpoint
        print(f"Resuming {state.resume.run_dir} from its checkpoint at {checkpoint.num_timesteps} timesteps")
        kwargs = {k: v for k, v in hyperparams.items() if k not in ("policy", "policy_kwargs")}
        model = algos[self.algo].load(
            checkpoint.model_path,
            env=env,
            seed=self.seed,
            tensorboard_log=self.tensorboard_log,
            verbose=self.verbose,
            device=self.device,
            **kwargs,
        )
        if checkpoint.replay_buffer_path is not None:
            model.load_replay_buffer(checkpoint.replay_buffer_path)
        return model

    original_learn = manager.learn

    @functools.wraps(original_learn)
    def learn(self: Any, model: Any) -> None:
        state = ours(self)
        if state is None or state.resume is None:
            return original_learn(self, model)
        # rl-zoo3's learn() with the step count continued (reset_num_timesteps=False), so that the run ends
        # at the same total as an uninterrupted one.
        kwargs: dict[str, Any] = {}
        if self.log_interval > -1:
            kwargs["log_interval"] = self.log_interval
        elif self.log_interval < -1:
            kwargs["log_interval"] = None
        if self.callbacks:
            kwargs["callback"] = self.callbacks
        remaining = max(int(self.n_timesteps) - int(model.num_timesteps), 0)
        try:
            model.learn(remaining, reset_num_timesteps=False, **kwargs)
        except KeyboardInterrupt:
            pass  # as rl-zoo3: the model is saved on Ctrl-C
        finally:
            if self.callbacks:
                self.callbacks[0].on_training_end()
            try:
                model.env.close()
            except EOFError:
                pass

    manager.__init__ = __init__
    manager.read_hyperparameters = read_hyperparameters
    manager.create_callbacks = create_callbacks
    manager.setup_experiment = setup_experiment
    manager._load_pretrained_agent = _load_pretrained_agent
    manager.learn = learn
    manager._sb3_dsr_patched = True


def _replace_callbacks(manager: Any, state: _RunState, extras: dict[str, Any]) -> None:
    """Swap rl-zoo3's EvalCallback and CheckpointCallback for the atomic, resumable ones."""
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

    from sb3_dsr.zoo_callbacks import AtomicEvalCallback, ResumableCheckpointCallback, load_metrics_function

    callbacks = manager.callbacks
    eval_callback: AtomicEvalCallback | None = None
    for index, callback in enumerate(callbacks):
        if type(callback) is EvalCallback:  # subclasses (hyperparameter search's TrialEvalCallback) are kept
            metrics = extras.get("eval_metrics")
            eval_callback = AtomicEvalCallback(
                callback.eval_env,
                callback_on_new_best=callback.callback_on_new_best,
                n_eval_episodes=callback.n_eval_episodes,
                eval_freq=callback.eval_freq,
                log_path=os.path.dirname(callback.log_path) if callback.log_path else None,
                best_model_save_path=callback.best_model_save_path,
                deterministic=callback.deterministic,
                render=callback.render,
                verbose=callback.verbose,
                metrics_fn=load_metrics_function(metrics) if metrics else None,
            )
            callbacks[index] = eval_callback
    for index, callback in enumerate(callbacks):
        if type(callback) is CheckpointCallback:
            callbacks[index] = ResumableCheckpointCallback(
                save_freq=callback.save_freq,
                save_path=callback.save_path,
                name_prefix=callback.name_prefix,
                save_replay_buffer=True,
                eval_callback=eval_callback,
                verbose=callback.verbose,
            )
    if state.resume is not None:
        checkpoint = state.resume.checkpoint
        for callback in callbacks:
            callback.n_calls = checkpoint.n_calls
        if eval_callback is not None:
            eval_callback.load_state_dict(checkpoint.eval_state or {"timesteps": [], "results": [], "ep_lengths": []})


def _load_sibling_buffer(model: Any, trained_agent: Path) -> None:
    """Stock ``-i`` reads only ``replay_buffer.pkl``; for ``rl_model_<n>_steps.zip`` also read its own buffer."""
    match = _CHECKPOINT_FILE.match(trained_agent.name)
    if match is None or (trained_agent.parent / "replay_buffer.pkl").exists():
        return
    sibling = trained_agent.parent / f"{match['prefix']}_replay_buffer_{match['steps']}_steps.pkl"
    if sibling.is_file():
        print(f"Loading replay buffer {sibling}")
        model.load_replay_buffer(sibling)


def _argv_of_this_run(manager: Any) -> list[str] | None:
    """``sys.argv[1:]`` when this process is rl-zoo3's train command for this run, else None."""
    argv = sys.argv[1:]
    args = getattr(manager, "args", None)
    if args is None or getattr(args, "algo", None) != manager.algo or manager.algo not in argv:
        return None
    drop = {"-i", "--trained-agent"}
    cleaned: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg in drop:
            skip = True
            continue
        if any(arg.startswith(flag + "=") for flag in drop):
            continue
        cleaned.append(arg)
    return cleaned


def _record_run(manager: Any, run: dict[str, Any] | None) -> None:
    """Write the run file: the command (to resume), the env kwargs actually used, the segments."""
    run_dir = Path(manager.save_path)
    if run is None:
        run = {
            "format": RUN_FILE_FORMAT,
            "algo": manager.algo,
            "env": str(manager.env_name.gym_id),
            "argv": _argv_of_this_run(manager),
            "cwd": os.getcwd(),
            "segments": [{"start": 0}],
        }
    run.update(
        seed=int(manager.seed),
        n_timesteps=int(manager.n_timesteps),
        n_envs=int(manager.n_envs),
        save_freq=int(manager.save_freq),
        eval_freq=int(manager.eval_freq),
        n_eval_episodes=int(manager.n_eval_episodes),
        env_kwargs=_plain(manager.env_kwargs),
        eval_env_kwargs=_plain(manager.eval_env_kwargs),
        config=str(manager.config),
    )
    _write_run_file(run_dir, run)


def _plain(value: Any) -> Any:
    """JSON-safe copy of env kwargs (tuples become lists, other objects their repr)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


# ------------------------------------------------------------------------------------------------- resume
def resume(run_dir: str | os.PathLike, extra_args: list[str] | tuple[str, ...] = ()) -> None:
    """Continue the rl-zoo3 run in ``run_dir`` from its last committed checkpoint, in the same directory.

    The run is started again with the command line it was started with (from :data:`RUN_FILE`), its seed
    and its total number of timesteps; the model, replay buffer, evaluation history, best model and
    monitor files are those of the checkpoint, and training stops at the same total as an uninterrupted
    run. ``extra_args`` are appended to the command line (e.g. ``["--device", "cpu"]``).
    """
    global _pending_resume
    from sb3_dsr.zoo_callbacks import latest_checkpoint

    run_dir = Path(run_dir).resolve()
    run = read_run_file(run_dir)
    checkpoint = latest_checkpoint(run_dir)
    if checkpoint is None:
        raise ResumeError(
            f"{run_dir} has no complete checkpoint (checkpoint.json and the files it names): start the run "
            "again, with --save-freq so that it can be resumed."
        )
    if not run.get("argv"):
        raise ResumeError(
            f"{run_dir} was not started from rl-zoo3's command line, so there is no command to resume it with."
        )
    argv = [*run["argv"], "--seed", str(run["seed"]), "-n", str(run["n_timesteps"]), *extra_args]
    if not os.path.isdir(run["cwd"]):
        raise ResumeError(
            f"The run was started in {run['cwd']}, which is gone: its relative paths (-f, --conf-file) are "
            "resolved there. Recreate that folder (or start the run again)."
        )
    _pending_resume = _Resume(run_dir, checkpoint)
    os.chdir(run["cwd"])
    _run_rl_zoo("train", argv)


def _run_rl_zoo(command: str, argv: list[str]) -> None:
    from sb3_dsr import zoo_hook

    zoo_hook.install(force=True)
    entry_points = {"train": "rl_zoo3.train:train", "enjoy": "rl_zoo3.enjoy:enjoy"}
    entry_points["record_video"] = "rl_zoo3.record_video:record_video"
    module_name, function_name = entry_points[command].split(":")
    sys.argv = [f"python -m rl_zoo3.{command}", *argv]
    function = getattr(importlib.import_module(module_name), function_name)
    function()


def _status() -> int:
    import site

    from sb3_dsr import zoo_hook

    directories = [*site.getsitepackages(), site.getusersitepackages()]
    pth_files = [str(Path(d) / "sb3_dsr_zoo.pth") for d in directories if (Path(d) / "sb3_dsr_zoo.pth").is_file()]
    print(f"hook on sys.meta_path at start-up: {zoo_hook.is_installed()}")
    print(f"sb3_dsr_zoo.pth: {', '.join(pth_files) or 'not found in ' + ', '.join(directories)}")
    try:
        print(f"hyperparameters: {hyperparams_dir()}")
    except FileNotFoundError as error:
        print(f"hyperparameters: {error}")
    print(f"algorithms: {', '.join(sorted(ALGORITHMS))}")
    return 0 if zoo_hook.is_installed() and pth_files else 1


def main(argv: list[str] | None = None) -> int:
    """``python -m sb3_dsr.zoo {train,enjoy,record_video,resume,status} ...``"""
    import argparse

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="python -m sb3_dsr.zoo",
        description="rl-zoo3 with sb3-dsr's algorithms. 'train', 'enjoy' and 'record_video' take rl-zoo3's own "
        "arguments and work without the start-up hook; 'resume RUN_DIR' continues a killed run; 'status' says "
        "whether the hook is installed.",
    )
    parser.add_argument("command", choices=["train", "enjoy", "record_video", "resume", "status"])
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command not in ("train", "enjoy", "record_video", "resume", "status"):
        parser.parse_args(argv[:1])  # prints the usage error
    if command == "status":
        return _status()
    if command == "resume":
        if not rest or rest[0].startswith("-"):
            parser.error("resume needs the run directory: python -m sb3_dsr.zoo resume RUN_DIR [rl-zoo3 args]")
        try:
            resume(rest[0], rest[1:])
        except ResumeError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        return 0
    _run_rl_zoo(command, rest)
    return 0


if __name__ == "__main__":
    # Run the imported module's main, so that the patches and the CLI share one copy of this module's state.
    from sb3_dsr import zoo as _zoo

    raise SystemExit(_zoo.main())
