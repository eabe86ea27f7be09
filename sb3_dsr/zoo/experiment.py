"""rl-zoo3's ``ExperimentManager`` with sb3-dsr's defaults, resumable checkpoints and end-of-run summary.

:class:`DSRExperimentManager` subclasses ``rl_zoo3.exp_manager.ExperimentManager`` and overrides only public
methods (``__init__``, ``read_hyperparameters``, ``create_callbacks``, ``create_envs``, ``setup_experiment``,
``learn``, ``save_trained_model``, ``objective``), each of which calls rl-zoo3's own (except ``learn`` of a resumed run, which is
rl-zoo3's ``learn`` with the step count continued). For an algorithm that is not in
:data:`~sb3_dsr.zoo.registration.ALGORITHMS` every override is a plain call of the parent, so the class
can stand in for rl-zoo3's everywhere. For ours:

* hyperparameters default to this project's ``hyperparams/<algo>.yml`` (``--conf-file`` still wins);
* the YAML may also set :data:`YAML_EXTRAS`: ``eval_freq``, ``n_eval_episodes``, ``eval_env_kwargs``
  (layered over the training env's kwargs: the eval env is the training env with the test videos) and
  ``eval_metrics`` (a ``module:function`` that turns one evaluation episode's step infos into metrics, stored
  in ``evaluations.npz``) and, for PAD, ``eval_adaptation`` (evaluate with policy adaptation during deployment,
  the protocol of the paper's PAD row; default true), ``eval_conditions`` (further evaluation conditions at
  every evaluation point, each into ``evaluations_<name>.npz``: :mod:`sb3_dsr.zoo.conditions`) and
  ``eval_seed`` (the base of the paired reset seeds); ``--eval-freq``, ``--eval-episodes`` and
  ``--eval-env-kwargs`` win over them, ``-params eval_conditions:...`` over the YAML's;
* ``--save-freq`` checkpoints carry the replay buffer, the evaluation history and the best model and are
  committed atomically (:mod:`sb3_dsr.zoo.callbacks`); ``evaluations.npz`` is replaced atomically;
* ``-i rl_model_<n>_steps.zip`` of such a checkpoint also loads that checkpoint's replay buffer;
* the run file (:mod:`sb3_dsr.zoo.runs`) records how to resume the run; a :class:`Launch` with a
  ``resume`` point continues a killed run to the same total number of timesteps (:func:`resume` builds it
  from the run file);
* a :class:`Launch` with ``summary=True`` ends the run with :func:`sb3_dsr.zoo.summary.summarize_run`, and
  one with ``time_limit_s`` stops training once that many seconds have passed since the launch, after a
  checkpoint (:class:`~sb3_dsr.zoo.callbacks.TimeLimitCallback`), so that :func:`resume` can finish it;
* ``-optimize``: each trial's sampler (:mod:`sb3_dsr.zoo.samplers`) learns the training env's episode length
  (recorded as the trial's ``episode_steps`` attribute) and the YAML's ``dsr_kwargs``.

How a run was launched is explicit: :meth:`DSRExperimentManager.with_launch` makes a subclass that carries a
:class:`Launch` (the command line, the resume point, the summary switch), and :func:`run_rl_zoo3` runs
rl-zoo3's own ``train()`` with it. rl-zoo3's ``train()`` takes no manager class and no argument list, so
:func:`run_rl_zoo3` sets ``rl_zoo3.train.ExperimentManager`` and ``sys.argv`` for the length of the call
and restores both afterwards. Under plain ``python -m rl_zoo3.train`` (the start-up hook makes
``rl_zoo3.exp_manager.ExperimentManager`` this class), the launch is read from the process's command line,
as rl-zoo3 itself does for its ``command.txt``.
"""

from __future__ import annotations

import importlib
import inspect
import json
import os
import re
import sys
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from sb3_dsr.extras import require_extra

try:
    import rl_zoo3.exp_manager as zoo_exp_manager
    from rl_zoo3.exp_manager import ExperimentManager
except ImportError:
    require_extra("zoo", "sb3_dsr.zoo (rl-zoo3 runs of the sb3-dsr algorithms)")  # names the extra if missing
    raise

from sb3_dsr.common.cpu_fast import reuse_freed_memory
from sb3_dsr.zoo.conditions import DEFAULT_EVAL_SEED, EvalCondition, layered_kwargs, parse_eval_conditions
from sb3_dsr.zoo.provenance import machine_record
from sb3_dsr.zoo.registration import (
    ALGORITHMS,
    algorithm_class,
    hyperparams_file,
    register_algorithms,
    register_deployment_adaptation,
    register_envs,
)
from sb3_dsr.zoo.runs import ResumeError, ResumePoint, prepare_for_resume, read_run_file, write_run_file

if TYPE_CHECKING:
    from sb3_dsr.zoo.callbacks import TimeLimitCallback

__all__ = ["ENTRY_POINTS", "YAML_EXTRAS", "DSRExperimentManager", "Launch", "resume", "run_rl_zoo3"]

#: Keys of this project's YAML that configure the experiment rather than the algorithm.
YAML_EXTRAS = (
    "eval_freq",
    "n_eval_episodes",
    "eval_env_kwargs",
    "eval_metrics",
    "eval_adaptation",
    "eval_conditions",
    "eval_seed",
)
#: rl-zoo3's commands that :func:`run_rl_zoo3` runs: ``"module:function"``.
ENTRY_POINTS = {
    "train": "rl_zoo3.train:train",
    "enjoy": "rl_zoo3.enjoy:enjoy",
    "record_video": "rl_zoo3.record_video:record_video",
}
# The YAML settings that rl-zoo3's command line also has: its flag and the command line's default.
_COMMAND_LINE = {"eval_freq": ("--eval-freq", 25000), "n_eval_episodes": ("--eval-episodes", 5)}
_CHECKPOINT_FILE = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip$")
_INIT_SIGNATURE = inspect.signature(ExperimentManager.__init__)
_NOT_RESUMED = ("-i", "--trained-agent")  # the run file's command line continues from checkpoints instead


def _has_flag(argv: Sequence[str], flag: str) -> bool:
    return any(arg == flag or arg.startswith(flag + "=") for arg in argv)


def _without_trained_agent(argv: Sequence[str]) -> tuple[str, ...]:
    cleaned: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg in _NOT_RESUMED:
            skip = True
        elif not any(arg.startswith(flag + "=") for flag in _NOT_RESUMED):
            cleaned.append(arg)
    return tuple(cleaned)


@dataclass(frozen=True)
class Launch:
    """How a run of :class:`DSRExperimentManager` was started.

    :param argv: rl-zoo3's ``train`` arguments (``None``: not started from a command line, e.g. a manager
        built in Python); recorded in the run file (without ``-i``) so the run can be resumed, and used to tell
        an explicit ``--eval-freq`` / ``--eval-episodes`` from rl-zoo3's defaults
    :param resume: continue this checkpoint instead of starting a new run
    :param summary: end with :func:`sb3_dsr.zoo.summary.summarize_run` (evaluation, curve, video, commands)
    :param time_limit_s: stop training once this many seconds have passed since the launch (``None``: train
        all the planned steps)
    """

    argv: tuple[str, ...] | None = None
    resume: ResumePoint | None = None
    summary: bool = False
    time_limit_s: float | None = None

    @classmethod
    def from_command_line(cls, args: Any, algo: str, argv: Sequence[str] | None = None) -> Launch:
        """The launch of a run started by plain ``python -m rl_zoo3.train`` (the start-up hook's path).

        :param args: the ``argparse.Namespace`` rl-zoo3 gave the manager
        :param algo: the manager's algorithm
        :param argv: the command line (default: ``sys.argv[1:]``); used only when it is the train command of
            this run (its ``--algo`` is ``algo``), otherwise the launch has no command line
        """
        argv = list(sys.argv[1:] if argv is None else argv)
        if getattr(args, "algo", None) != algo or (algo not in argv and f"--algo={algo}" not in argv):
            return cls()
        return cls(argv=tuple(argv))


@dataclass
class RunSettings:
    """What :class:`DSRExperimentManager` keeps for a run of one of our algorithms."""

    launch: Launch
    given: frozenset[str]  # the ExperimentManager arguments that were passed
    cli_eval_env_kwargs: dict[str, Any] | None
    yaml_extras: dict[str, Any] = field(default_factory=dict)
    eval_conditions: tuple[EvalCondition, ...] = ()
    eval_seed: int | None = None  # base of the evaluation reset seeds; None: rl-zoo3's unseeded evaluations
    episode_steps: int | None = None  # of the training env, for -optimize's samplers (None: not known)
    started: float = field(default_factory=time.time)
    time_limit: TimeLimitCallback | None = None  # the run's, if the launch has a time limit


class DSRExperimentManager(ExperimentManager):
    """rl-zoo3's ``ExperimentManager`` with sb3-dsr's defaults for the algorithms of
    :data:`~sb3_dsr.zoo.registration.ALGORITHMS`; rl-zoo3's own behaviour for every other algorithm.

    Takes rl-zoo3's arguments unchanged. See the module documentation for what differs.
    """

    #: The launch of runs made by this class (:meth:`with_launch`); ``None``: read from the command line.
    launch: ClassVar[Launch | None] = None

    @classmethod
    def with_launch(cls, launch: Launch) -> type[DSRExperimentManager]:
        """A subclass whose runs have ``launch`` (what :func:`run_rl_zoo3` gives rl-zoo3's ``train()``)."""
        return type(cls.__name__, (cls,), {"launch": launch, "__module__": cls.__module__})

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: Our settings of this run; ``None`` for algorithms that are not sb3-dsr's.
        self.sb3_dsr: RunSettings | None = None
        if self.algo not in ALGORITHMS:
            return
        given = _INIT_SIGNATURE.bind(self, *args, **kwargs).arguments
        launch = type(self).launch or Launch.from_command_line(self.args, self.algo)
        self.sb3_dsr = RunSettings(launch, frozenset(given), given.get("eval_env_kwargs"))
        if not given.get("config"):
            self.config = str(hyperparams_file(self.algo))
        if launch.resume is not None:
            self._continue_in(launch.resume)

    def _continue_in(self, point: ResumePoint) -> None:
        run = read_run_file(point.run_dir)
        if (run["algo"], run["env"]) != (self.algo, str(self.env_name.gym_id)):
            raise ResumeError(
                f"{point.run_dir} holds a {run['algo']} run on {run['env']}, not {self.algo} on {self.env_name.gym_id}."
            )
        self.save_path = str(point.run_dir)
        self.params_path = f"{self.save_path}/{self.env_name}"
        self.trained_agent = str(point.checkpoint.model_path)
        self.continue_training = True

    def _explicitly_set(self, key: str) -> bool:
        """Whether ``--eval-freq`` / ``--eval-episodes`` (or that ExperimentManager argument) was given."""
        assert self.sb3_dsr is not None
        flag, command_line_default = _COMMAND_LINE[key]
        if key not in self.sb3_dsr.given:
            return False
        if self.sb3_dsr.launch.argv is not None:
            return _has_flag(self.sb3_dsr.launch.argv, flag)
        return getattr(self, key) != command_line_default

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """rl-zoo3's, then the experiment settings (:data:`YAML_EXTRAS`) are taken out of the model's."""
        hyperparams, saved = super().read_hyperparameters()
        if self.sb3_dsr is None:
            return hyperparams, saved
        extras = {key: hyperparams.pop(key) for key in YAML_EXTRAS if key in hyperparams}
        self.sb3_dsr.yaml_extras = extras
        for key in ("eval_freq", "n_eval_episodes"):
            if key in extras and not self._explicitly_set(key):
                setattr(self, key, int(extras[key]))
        conditions = parse_eval_conditions(
            extras.get("eval_conditions"), str(self.env_name.gym_id), int(self.n_eval_episodes)
        )
        seed = extras.get("eval_seed")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            raise ValueError(f"eval_seed={seed!r}: give a non-negative int (the reset seed of evaluation episode 0).")
        self.sb3_dsr.eval_conditions = conditions
        self.sb3_dsr.eval_seed = seed if seed is not None else (DEFAULT_EVAL_SEED if conditions else None)
        return hyperparams, saved

    def create_callbacks(self) -> None:
        """rl-zoo3's callbacks, with the eval env kwargs layered and the resumable, atomic callbacks in place."""
        if self.sb3_dsr is None:
            return super().create_callbacks()
        extras = self.sb3_dsr.yaml_extras
        # The eval env is the training env with the YAML's eval_env_kwargs, then the command line's, on top.
        self.eval_env_kwargs = {
            **self.env_kwargs,
            **(extras.get("eval_env_kwargs") or {}),
            **(self.sb3_dsr.cli_eval_env_kwargs or {}),
        }
        if self.verbose > 0 and self.eval_freq > 0:
            print(f"Evaluation env: eval_env_kwargs={self.eval_env_kwargs}")
        if self.sb3_dsr.eval_seed is not None:
            # A seeded evaluation runs its episodes side by side, one per env (episode i: seed eval_seed + i).
            if self.n_eval_envs not in (1, self.n_eval_episodes):
                print(f"--n-eval-envs {self.n_eval_envs} ignored: seeded evaluations run one env per episode")
            self.n_eval_envs = int(self.n_eval_episodes)
        if self.sb3_dsr.eval_conditions and self.eval_freq <= 0:
            print("eval_conditions: no evaluation (eval_freq <= 0), so no condition is evaluated either")
        super().create_callbacks()
        self._replace_callbacks()

    def _condition_evaluations(self, directory: str | None) -> list[Any]:
        """One :class:`~sb3_dsr.zoo.callbacks.ConditionEvaluation` per condition, its VecEnv made by rl-zoo3's
        ``create_envs`` (the evaluation env's wrappers) from the evaluation env's kwargs with the condition's on top.
        """
        from sb3_dsr.zoo.callbacks import ConditionEvaluation

        assert self.sb3_dsr is not None
        evaluations = []
        test_kwargs = self.eval_env_kwargs
        try:
            for condition in self.sb3_dsr.eval_conditions:
                self.eval_env_kwargs = layered_kwargs(test_kwargs, condition)
                if self.verbose > 0:
                    print(
                        f"Evaluation condition {condition.name!r}: {condition.n_eval_episodes} episodes, "
                        f"env kwargs {self.eval_env_kwargs}"
                    )
                env = self.create_envs(condition.n_eval_episodes, eval_env=True)
                path = None if directory is None else os.path.join(directory, condition.file_name)
                evaluations.append(ConditionEvaluation(condition.name, env, condition.n_eval_episodes, path))
        finally:
            self.eval_env_kwargs = test_kwargs
        return evaluations

    def _replace_callbacks(self) -> None:
        """Swap rl-zoo3's EvalCallback and CheckpointCallback for the atomic, resumable ones."""
        from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback

        from sb3_dsr.zoo.callbacks import (
            AtomicEvalCallback,
            ResumableCheckpointCallback,
            TimeLimitCallback,
            load_metrics_function,
        )

        assert self.sb3_dsr is not None
        metrics = self.sb3_dsr.yaml_extras.get("eval_metrics")
        callbacks = self.callbacks
        eval_callback: AtomicEvalCallback | None = None
        eval_class: type[AtomicEvalCallback] = AtomicEvalCallback
        # An algorithm that adapts during deployment (PAD) names the mixin its evaluations take.
        mixin = getattr(algorithm_class(self.algo), "deployment_eval_mixin", None)
        if mixin is not None and bool(self.sb3_dsr.yaml_extras.get("eval_adaptation", True)):
            eval_class = type("AdaptingAtomicEvalCallback", (mixin, AtomicEvalCallback), {"__module__": __name__})
            print(
                f"{self.algo}: evaluations adapt the encoder on the evaluation env (policy adaptation during "
                "deployment)"
            )
        for index, callback in enumerate(callbacks):
            if type(callback) is EvalCallback:  # subclasses (hyperparameter search's TrialEvalCallback) are kept
                directory = os.path.dirname(callback.log_path) if callback.log_path else None
                eval_callback = eval_class(
                    callback.eval_env,
                    callback_on_new_best=callback.callback_on_new_best,
                    n_eval_episodes=callback.n_eval_episodes,
                    eval_freq=callback.eval_freq,
                    log_path=directory,
                    best_model_save_path=callback.best_model_save_path,
                    deterministic=callback.deterministic,
                    render=callback.render,
                    verbose=callback.verbose,
                    metrics_fn=load_metrics_function(metrics) if metrics else None,
                    reset_seed=self.sb3_dsr.eval_seed,
                    conditions=self._condition_evaluations(directory),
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
        limit = self.sb3_dsr.launch.time_limit_s
        if limit is not None:
            checkpoint = next((c for c in callbacks if isinstance(c, ResumableCheckpointCallback)), None)
            self.sb3_dsr.time_limit = TimeLimitCallback(limit, self.sb3_dsr.started, checkpoint)
            callbacks.append(self.sb3_dsr.time_limit)
        resume = self.sb3_dsr.launch.resume
        if resume is not None:
            for callback in callbacks:
                callback.n_calls = resume.checkpoint.n_calls
            if eval_callback is not None:
                empty = {"timesteps": [], "results": [], "ep_lengths": []}
                eval_callback.load_state_dict(resume.checkpoint.eval_state or empty)

    def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> Any:
        """rl-zoo3's; under ``-optimize`` the first training env also tells the samplers its episode length."""
        env = super().create_envs(n_envs, eval_env=eval_env, no_log=no_log)
        if self.sb3_dsr is not None and self.optimize_hyperparameters and not eval_env:
            if self.sb3_dsr.episode_steps is None:
                from sb3_dsr.common.persistence import episode_step_limit

                limit = episode_step_limit(env)  # the env's max_episode_steps or its TimeLimit
                self.sb3_dsr.episode_steps = None if limit is None else limit[0]
        return env

    def objective(self, trial: Any) -> float:
        """rl-zoo3's trial, its sampler given the episode length and the YAML's ``dsr_kwargs``
        (:func:`sb3_dsr.zoo.samplers.search_context`)."""
        if self.sb3_dsr is None:
            return super().objective(trial)
        from sb3_dsr.zoo.samplers import search_context

        steps = self.sb3_dsr.episode_steps
        if steps is not None:
            trial.set_user_attr("episode_steps", steps)
        with search_context(episode_steps=steps, dsr_kwargs=self._hyperparams.get("dsr_kwargs")):
            return super().objective(trial)

    def setup_experiment(self) -> Any:
        """rl-zoo3's; a resumed run first gets its directory back to the checkpoint, and a continued run
        (``-i`` or resume) also loads the replay buffer of its checkpoint. Writes the run file."""
        if self.sb3_dsr is None:
            return super().setup_experiment()
        resume = self.sb3_dsr.launch.resume
        run: dict[str, Any] | None = None
        if resume is not None:
            run = prepare_for_resume(resume)
            print(f"Resuming {resume.run_dir} from its checkpoint at {resume.checkpoint.num_timesteps} timesteps")
        result = super().setup_experiment()
        self._record_run(run, None if result is None else result[0])
        if result is not None and self.continue_training:
            model = result[0]
            if resume is not None:
                if resume.checkpoint.replay_buffer_path is not None:
                    model.load_replay_buffer(resume.checkpoint.replay_buffer_path)
            else:
                _load_sibling_buffer(model, Path(self.trained_agent))
        return result

    def learn(self, model: Any) -> None:
        """rl-zoo3's; a resumed run continues its step count (SB3's ``reset_num_timesteps=False``), so it ends
        at the same total as an uninterrupted run and its checkpoints and evaluations keep their step numbers.

        A run of an sb3-dsr algorithm on CPU owns its process, so it opts in to glibc's malloc keeping freed
        memory (:func:`sb3_dsr.common.cpu_fast.reuse_freed_memory`; ``SB3_DSR_MALLOC_TUNING=0`` opts out)."""
        if self.sb3_dsr is not None and model.device.type == "cpu":
            reuse_freed_memory()
        if self.sb3_dsr is None or self.sb3_dsr.launch.resume is None:
            return super().learn(model)
        # rl-zoo3's learn() (2.8, 2.9) with the step count continued: it cannot pass reset_num_timesteps, and the
        # model must not be changed for the call (its checkpoints pickle its attributes).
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
                self.callbacks[0].on_training_end()  # as rl-zoo3: closes a progress bar
            try:
                model.env.close()
            except EOFError:
                pass

    def save_trained_model(self, model: Any) -> None:
        """rl-zoo3's; then the end-of-run summary when the launch asks for it."""
        super().save_trained_model(model)
        if self.sb3_dsr is None:
            return
        limit = self.sb3_dsr.time_limit
        limit_note = None
        if limit is not None and limit.stopped_at is not None:
            limit_note = f"training stopped at the time limit ({limit.limit_s / 60:.3g} min); " + (
                f"to train all {int(self.n_timesteps):,} steps: python -m sb3_dsr.zoo resume {self.save_path} "
                f"(from its checkpoint at {limit.stopped_at:,} steps)"
                if limit.checkpoint is not None
                else "without --save-freq there is no checkpoint to resume from"
            )
            if not self.sb3_dsr.launch.summary:
                print(f"sb3-dsr: {limit_note}")
        if self.sb3_dsr.launch.summary:
            from sb3_dsr.zoo.summary import summarize_run

            summarize_run(
                Path(self.save_path),
                model=model,
                log_folder=self.log_folder,
                seconds=time.time() - self.sb3_dsr.started,
                notes=[limit_note] if limit_note else (),
            )

    def _record_run(self, run: dict[str, Any] | None, model: Any = None) -> None:
        """Write the run file: the command (to resume), the env kwargs actually used, the segments, and for the
        segment starting now the machine, versions, code revision and encoder precision it runs with."""
        assert self.sb3_dsr is not None
        launch = self.sb3_dsr.launch
        if run is None:
            run = {
                "algo": self.algo,
                "env": str(self.env_name.gym_id),
                "argv": None if launch.argv is None else list(_without_trained_agent(launch.argv)),
                "cwd": os.getcwd(),
                "summary": launch.summary,
                "segments": [{"start": 0}],
            }
        run.update(
            seed=int(self.seed),
            n_timesteps=int(self.n_timesteps),
            n_envs=int(self.n_envs),
            save_freq=int(self.save_freq),
            eval_freq=int(self.eval_freq),
            n_eval_episodes=int(self.n_eval_episodes),
            env_kwargs=_plain(self.env_kwargs),
            eval_env_kwargs=_plain(self.eval_env_kwargs),
            eval_seed=self.sb3_dsr.eval_seed,
            eval_conditions=[
                {**c.to_dict(), "env_kwargs": _plain(layered_kwargs(self.eval_env_kwargs, c))}
                for c in self.sb3_dsr.eval_conditions
            ],
            config=str(self.config),
        )
        run["segments"][-1]["machine"] = machine_record(model)
        run.pop("format", None)
        write_run_file(self.save_path, run)


def _load_sibling_buffer(model: Any, trained_agent: Path) -> None:
    """Stock ``-i`` reads only ``replay_buffer.pkl``; for ``rl_model_<n>_steps.zip`` also read its own buffer."""
    match = _CHECKPOINT_FILE.match(trained_agent.name)
    if match is None or (trained_agent.parent / "replay_buffer.pkl").exists():
        return
    sibling = trained_agent.parent / f"{match['prefix']}_replay_buffer_{match['steps']}_steps.pkl"
    if sibling.is_file():
        print(f"Loading replay buffer {sibling}")
        model.load_replay_buffer(sibling)


def _plain(value: Any) -> Any:
    """JSON-safe copy of env kwargs (tuples become lists, other objects their repr)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def run_rl_zoo3(command: str, argv: Sequence[str], launch: Launch | None = None) -> None:
    """Run rl-zoo3's ``train``, ``enjoy`` or ``record_video`` in this process with sb3-dsr's algorithms.

    Needs no start-up hook: the algorithms and environments are registered here, and ``train`` runs with
    :class:`DSRExperimentManager` carrying ``launch`` (default: ``Launch(argv)``).

    :param command: a key of :data:`ENTRY_POINTS`
    :param argv: the command's arguments, as typed after ``python -m rl_zoo3.<command>``
    :param launch: how the run is launched (``train`` only)
    """
    if command not in ENTRY_POINTS:
        raise ValueError(f"{command!r} is not an rl-zoo3 command sb3-dsr runs: use one of {sorted(ENTRY_POINTS)}.")
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    from sb3_dsr.zoo.samplers import register_samplers

    register_algorithms(rl_zoo3.utils.ALGOS)
    register_samplers(rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER, rl_zoo3.hyperparams_opt.HYPERPARAMS_CONVERTER)
    saved_algos = dict(rl_zoo3.utils.ALGOS)
    if command != "train":  # an evaluation: PAD adapts during deployment, as the paper evaluates it
        register_deployment_adaptation(rl_zoo3.utils.ALGOS)
    register_envs()
    module_name, function_name = ENTRY_POINTS[command].split(":")
    module = importlib.import_module(module_name)
    saved_argv = sys.argv
    saved_manager = getattr(module, "ExperimentManager", None)
    sys.argv = [f"python -m {module_name}", *argv]  # rl-zoo3's commands parse sys.argv
    if command == "train":
        module.ExperimentManager = DSRExperimentManager.with_launch(launch or Launch(argv=tuple(argv)))
    try:
        getattr(module, function_name)()
    finally:
        sys.argv = saved_argv
        rl_zoo3.utils.ALGOS.update(saved_algos)
        if command == "train":
            module.ExperimentManager = saved_manager


def resume(
    run_dir: str | os.PathLike, extra_args: list[str] | tuple[str, ...] = (), time_limit_s: float | None = None
) -> None:
    """Continue the rl-zoo3 run in ``run_dir`` from its last committed checkpoint, in the same directory.

    The run is started again with the command line it was started with (from the run file,
    :data:`~sb3_dsr.zoo.runs.RUN_FILE`), its seed and its total number of timesteps; the model, replay buffer,
    evaluation history, best model and monitor files are those of the checkpoint, and training stops at the same
    total as an uninterrupted run.

    :param run_dir: the rl-zoo3 run directory
    :param extra_args: appended to the command line (e.g. ``["--device", "cpu"]``)
    :param time_limit_s: stop again once this many seconds have passed (``None``: train to the total)
    """
    from sb3_dsr.zoo.callbacks import latest_checkpoint

    run_dir = Path(run_dir).resolve()
    run = read_run_file(run_dir)
    checkpoint = latest_checkpoint(run_dir)
    done = _finished_steps(run_dir, run, checkpoint)
    if done is not None:
        print(
            f"sb3-dsr: {run_dir} is complete ({done:,} of {int(run['n_timesteps']):,} steps): nothing to resume, "
            f"nothing changed. Its results: python -m sb3_dsr.zoo summary {run_dir}"
        )
        return
    if checkpoint is None:
        raise ResumeError(
            f"{run_dir} has no complete checkpoint (checkpoint.json and the files it names): start the run "
            "again, with --save-freq so that it can be resumed."
        )
    if not run.get("argv"):
        raise ResumeError(
            f"{run_dir} was not started from rl-zoo3's command line, so there is no command to resume it with."
        )
    if not os.path.isdir(run["cwd"]):
        raise ResumeError(
            f"The run was started in {run['cwd']}, which is gone: its relative paths (-f, --conf-file) are "
            "resolved there. Recreate that folder (or start the run again)."
        )
    argv = [*run["argv"], "--seed", str(run["seed"]), "-n", str(run["n_timesteps"]), *extra_args]
    launch = Launch(
        argv=tuple(argv),
        resume=ResumePoint(run_dir, checkpoint),
        summary=bool(run.get("summary")),
        time_limit_s=time_limit_s,
    )
    os.chdir(run["cwd"])
    run_rl_zoo3("train", argv, launch)


def _finished_steps(run_dir: Path, run: dict[str, Any], checkpoint: Any) -> int | None:
    """The steps of a run that reached its total (its last checkpoint, or its final model, saved at the end),
    else ``None``."""
    total = int(run.get("n_timesteps") or 0)
    if total <= 0:
        return None
    if checkpoint is not None and checkpoint.num_timesteps >= total:
        return int(checkpoint.num_timesteps)
    final = run_dir / f"{run.get('env')}.zip"
    try:
        with zipfile.ZipFile(final) as archive:
            steps = int(json.loads(archive.read("data")).get("num_timesteps", 0))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    return steps if steps >= total else None


# When this module is the one that imported rl_zoo3.exp_manager, the start-up hook's patch
# (sb3_dsr.zoo.patches.patch_rl_zoo3_exp_manager) found the class undefined and left the name to us.
from sb3_dsr.zoo import hook as _hook  # noqa: E402

if _hook.is_installed():
    zoo_exp_manager.ExperimentManager = DSRExperimentManager
