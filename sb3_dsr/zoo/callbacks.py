"""The callbacks that rl-zoo3 runs for sb3-dsr's algorithms: resumable checkpoints and an atomic evaluation log.

:class:`~sb3_dsr.zoo.experiment.DSRExperimentManager` puts them in place of rl-zoo3's own
``CheckpointCallback`` and ``EvalCallback``.

* :class:`ResumableCheckpointCallback` writes, every ``save_freq`` steps, the model, the replay buffer and
  a copy of the best model, each through an atomic rename, and then ``checkpoint.json`` (atomic too),
  the commit point that names them: a process killed at any moment leaves the previous checkpoint whole.
  Only the newest replay buffer is kept (at the paper's size each is about 2 GiB).
* :class:`AtomicEvalCallback` is SB3's ``EvalCallback`` whose ``evaluations.npz`` is replaced atomically,
  that can record per-episode metrics (e.g. the driving task's Table 2 columns) as ``metric_<name>``
  arrays of the same file, and whose history can be saved and restored, so a resumed run continues it.
  With ``reset_seed`` it resets episode ``i`` of every evaluation with ``reset_seed + i``, and with
  ``conditions`` (:class:`ConditionEvaluation`) it evaluates the policy under further conditions at the same
  timesteps, each into its own ``evaluations_<name>.npz`` (:mod:`sb3_dsr.zoo.conditions`).
* :class:`TimeLimitCallback` ends training once a wall-clock limit has passed, after a checkpoint, so that
  ``python -m sb3_dsr.zoo resume`` finishes the run.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv, sync_envs_normalization

from sb3_dsr.common.atomic import atomic_path, link_or_copy_atomic, temporary_path, write_json_atomic
from sb3_dsr.zoo.conditions import reset_seeds

__all__ = [
    "CHECKPOINT_MANIFEST",
    "AtomicEvalCallback",
    "Checkpoint",
    "ConditionEvaluation",
    "ResumableCheckpointCallback",
    "TimeLimitCallback",
    "checkpoint_steps",
    "latest_checkpoint",
    "load_metrics_function",
]

#: The file whose atomic replacement commits a checkpoint.
CHECKPOINT_MANIFEST = "checkpoint.json"
MANIFEST_FORMAT = 1
_STEPS = re.compile(r"_(\d+)_steps\.(zip|pkl)$")


def checkpoint_steps(name: str) -> int | None:
    """The step count in a checkpoint file name (``rl_model_1200_steps.zip`` -> 1200), else None."""
    match = _STEPS.search(name)
    return int(match.group(1)) if match else None


class Checkpoint:
    """A committed checkpoint of a run directory, as named by its ``checkpoint.json``."""

    def __init__(self, run_dir: str | os.PathLike, manifest: dict[str, Any]) -> None:
        self.run_dir = Path(run_dir)
        self.manifest = manifest
        self.num_timesteps = int(manifest["num_timesteps"])
        self.n_calls = int(manifest.get("n_calls", self.num_timesteps))
        self.model_path = self.run_dir / manifest["model"]
        self.replay_buffer_path = self.run_dir / manifest["replay_buffer"] if manifest.get("replay_buffer") else None
        self.best_model_path = self.run_dir / manifest["best_model"] if manifest.get("best_model") else None
        self.eval_state: dict[str, Any] | None = manifest.get("eval_state")

    def missing_files(self) -> list[Path]:
        """Files the manifest names that are not on disk (empty for a usable checkpoint)."""
        paths = [self.model_path, self.replay_buffer_path, self.best_model_path]
        return [path for path in paths if path is not None and not path.is_file()]

    def __repr__(self) -> str:
        return f"Checkpoint({str(self.run_dir)!r}, num_timesteps={self.num_timesteps})"


def latest_checkpoint(run_dir: str | os.PathLike) -> Checkpoint | None:
    """The run's committed checkpoint, or None when there is none (or it is damaged: files missing)."""
    path = Path(run_dir) / CHECKPOINT_MANIFEST
    try:
        with open(path) as file:
            manifest = json.load(file)
    except (FileNotFoundError, json.JSONDecodeError):
        return None
    if not isinstance(manifest, dict) or "num_timesteps" not in manifest or "model" not in manifest:
        return None
    checkpoint = Checkpoint(run_dir, manifest)
    return None if checkpoint.missing_files() else checkpoint


def load_metrics_function(ref: str) -> Callable[[Sequence[dict[str, Any]]], dict[str, float]]:
    """``"package.module:function"`` -> the function (per-episode metrics from the step infos of one episode)."""
    module_name, sep, attribute = ref.partition(":")
    if not sep or not module_name or not attribute:
        raise ValueError(
            f"eval_metrics={ref!r} is not a function reference: write 'module:function', e.g. "
            "'envs.driving:episode_metrics'."
        )
    function = getattr(importlib.import_module(module_name), attribute, None)
    if not callable(function):
        raise ValueError(f"eval_metrics={ref!r}: {module_name} has no function {attribute!r}.")
    return function


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _counted(locals_: dict[str, Any]) -> bool:
    """Whether ``evaluate_policy`` counts the episode that ends at this call of its callback: at ``done``, with
    Monitor's ``"episode"`` key when the env is Monitor-wrapped (as ``evaluate_policy`` decides)."""
    return bool(locals_["done"]) and ("episode" in locals_["info"] or not locals_.get("is_monitor_wrapped", True))


def _in_env_order(order: Sequence[int], values: Sequence[Any]) -> list[Any]:
    """Values listed in the order their episodes ended (env ``order[k]`` ended ``k``-th), by env index."""
    if sorted(order) != list(range(len(values))):
        raise RuntimeError(
            f"An evaluation with reset seeds counted the episodes of envs {list(order)}, not one episode of each of "
            f"its {len(values)} envs: give its VecEnv as many envs as the evaluation has episodes."
        )
    ordered: list[Any] = [None] * len(values)
    for position, env_index in enumerate(order):
        ordered[env_index] = values[position]
    return ordered


def _check_one_env_per_episode(env: VecEnv, n_eval_episodes: int, what: str) -> None:
    if env.num_envs != n_eval_episodes:
        raise ValueError(
            f"{what}: a seeded evaluation runs one episode in each env of its VecEnv (episode i is reset with seed "
            f"reset_seed + i), but the VecEnv has {env.num_envs} envs for {n_eval_episodes} episodes: make it with "
            f"n_envs={n_eval_episodes} (rl-zoo3: --n-eval-envs {n_eval_episodes})."
        )


class ConditionEvaluation:
    """One extra evaluation condition of :class:`AtomicEvalCallback`: its env, episodes and history, written
    atomically to its own file with the keys of ``evaluations.npz`` (``timesteps``, ``results``, ``ep_lengths``)
    and ``reset_seeds`` (n_evaluations, n_episodes).

    :param name: the condition's name (``evaluations_<name>.npz``)
    :param eval_env: its env, a VecEnv of ``n_eval_episodes`` envs: an evaluation runs one episode in each, all
        side by side (the policy acts on all of them in one batch), env ``i`` reset with ``reset_seed + i``
    :param n_eval_episodes: episodes per evaluation
    :param log_path: the file to write (``None``: kept in memory only)
    """

    def __init__(self, name: str, eval_env: VecEnv, n_eval_episodes: int, log_path: str | None = None) -> None:
        _check_one_env_per_episode(eval_env, n_eval_episodes, f"Evaluation condition {name!r}")
        self.name = name
        self.eval_env = eval_env
        self.n_eval_episodes = int(n_eval_episodes)
        self.log_path = log_path
        self.timesteps: list[int] = []
        self.results: list[list[float]] = []
        self.ep_lengths: list[list[int]] = []
        self.reset_seeds: list[list[int]] = []
        #: The last evaluation's (returns, lengths, reset seeds) by episode, until :meth:`record` takes it.
        self.pending: tuple[list[float], list[int], list[int]] | None = None

    def evaluate(
        self, model: Any, reset_seed: int, deterministic: bool = True, warn: bool = True
    ) -> tuple[list[float], list[int], list[int]]:
        """Run one evaluation of ``model``: episode ``i`` reset with ``reset_seed + i``. Returns (and keeps in
        :attr:`pending` for :meth:`record`) the returns, lengths and reset seeds, in episode order."""
        self.eval_env.seed(reset_seed)  # used by the reset that starts evaluate_policy
        order: list[int] = []

        def on_step(locals_: dict[str, Any], _globals: dict[str, Any]) -> None:
            if _counted(locals_):
                order.append(int(locals_["i"]))

        rewards, lengths = evaluate_policy(
            model,
            self.eval_env,
            n_eval_episodes=self.n_eval_episodes,
            deterministic=deterministic,
            return_episode_rewards=True,
            warn=warn,
            callback=on_step,
        )
        self.pending = (
            [float(r) for r in _in_env_order(order, rewards)],
            [int(n) for n in _in_env_order(order, lengths)],
            reset_seeds(reset_seed, self.n_eval_episodes),
        )
        return self.pending

    def record(self, timesteps: int) -> None:
        """Append the pending evaluation to the history at ``timesteps``."""
        if self.pending is None:
            raise RuntimeError(f"Evaluation condition {self.name!r}: record() before evaluate().")
        results, lengths, seeds = self.pending
        self.pending = None
        self.timesteps.append(int(timesteps))
        self.results.append(results)
        self.ep_lengths.append(lengths)
        self.reset_seeds.append(seeds)

    def write(self) -> None:
        """Replace the condition's file with the history (atomically); remove it when the history is empty."""
        if self.log_path is None:
            return
        if not self.timesteps:
            Path(self.log_path).unlink(missing_ok=True)
            return
        arrays = dict(
            timesteps=self.timesteps, results=self.results, ep_lengths=self.ep_lengths, reset_seeds=self.reset_seeds
        )
        with atomic_path(self.log_path, ".npz") as tmp, open(tmp, "wb") as file:
            np.savez(file, **arrays)

    def state_dict(self) -> dict[str, Any]:
        """The history as plain JSON values."""
        return {
            "timesteps": [int(t) for t in self.timesteps],
            "results": [[float(r) for r in rs] for rs in self.results],
            "ep_lengths": [[int(n) for n in ns] for ns in self.ep_lengths],
            "reset_seeds": [[int(s) for s in ss] for ss in self.reset_seeds],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue the history saved by :meth:`state_dict` (and rewrite the file to it)."""
        self.timesteps = [int(t) for t in state.get("timesteps", [])]
        self.results = [list(r) for r in state.get("results", [])]
        self.ep_lengths = [list(n) for n in state.get("ep_lengths", [])]
        self.reset_seeds = [list(s) for s in state.get("reset_seeds", [])]
        if self.log_path is not None:
            os.makedirs(os.path.dirname(self.log_path) or ".", exist_ok=True)
        self.write()


class AtomicEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` with an atomically replaced ``evaluations.npz``, optional per-episode metrics,
    paired reset seeds, further evaluation conditions, and a history that :meth:`state_dict` /
    :meth:`load_state_dict` save and restore.

    :param args: the arguments of ``EvalCallback``
    :param metrics_fn: called with the step infos of each evaluation episode; its dict of floats is stored
        as ``metric_<name>`` arrays, shape (n_evaluations, n_eval_episodes), beside ``results``
    :param reset_seed: ``None``: the eval env's episodes follow its own random state (SB3's way). An int: every
        evaluation resets episode ``i`` with ``reset_seed + i`` (the eval env must then have ``n_eval_episodes``
        envs, one episode each), recorded as ``reset_seeds`` in ``evaluations.npz``, and results are in episode
        order
    :param conditions: further conditions evaluated at the same timesteps with the same reset seeds and policy
        (needs ``reset_seed``); logged as ``eval_<name>/mean_reward``
    :param kwargs: the keyword arguments of ``EvalCallback``
    """

    def __init__(
        self,
        *args: Any,
        metrics_fn: Callable[[Sequence[dict[str, Any]]], dict[str, float]] | None = None,
        reset_seed: int | None = None,
        conditions: Sequence[ConditionEvaluation] = (),
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.metrics_fn = metrics_fn
        self.reset_seed = None if reset_seed is None else int(reset_seed)
        self.conditions = list(conditions)
        if self.conditions and self.reset_seed is None:
            raise ValueError(
                "AtomicEvalCallback(conditions=...) needs reset_seed: the conditions are compared episode by episode, "
                "so every condition must reset its episode i with the same seed (reset_seed + i)."
            )
        if self.reset_seed is not None:
            _check_one_env_per_episode(self.eval_env, self.n_eval_episodes, "AtomicEvalCallback")
        names = [condition.name for condition in self.conditions]
        if len(set(names)) != len(names):
            raise ValueError(f"AtomicEvalCallback: two conditions share a name ({names}).")
        self.evaluations_metrics: dict[str, list[list[float]]] = {}
        self.evaluations_reset_seeds: list[list[int]] = []
        self._episode_infos: dict[int, list[dict[str, Any]]] = {}
        self._current_metrics: list[dict[str, float]] = []
        self._completion_order: list[int] = []
        self.final_path = None if self.log_path is None else self.log_path + ".npz"
        if self.final_path is not None:
            # EvalCallback's own np.savez goes to the temporary file that _write then completes and renames.
            self.log_path = str(temporary_path(self.final_path, ".npz"))

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        index = int(locals_["i"])
        if _counted(locals_):
            self._completion_order.append(index)
        if self.metrics_fn is None:
            return
        info = locals_["info"]
        self._episode_infos.setdefault(index, []).append(info)
        # evaluate_policy counts an episode when Monitor's "episode" key is there (or, unwrapped, at done).
        if _counted(locals_):
            self._current_metrics.append(dict(self.metrics_fn(self._episode_infos.pop(index))))
            if len(self._current_metrics) == self.n_eval_episodes:  # before EvalCallback dumps the logger
                for name in sorted({key for metrics in self._current_metrics for key in metrics}):
                    values = [float(metrics.get(name, np.nan)) for metrics in self._current_metrics]
                    self.logger.record(f"eval/{name}", float(np.nanmean(values)))
        elif locals_["done"]:
            self._episode_infos.pop(index, None)

    def _evaluate_conditions(self) -> None:
        """Evaluate every condition now and log it (before the test env's evaluation, whose dump writes it)."""
        assert self.reset_seed is not None
        for condition in self.conditions:
            if self.model.get_vec_normalize_env() is not None:
                sync_envs_normalization(self.training_env, condition.eval_env)
            results, lengths, _ = condition.evaluate(self.model, self.reset_seed, self.deterministic, self.warn)
            mean, std = float(np.mean(results)), float(np.std(results))
            self.logger.record(f"eval_{condition.name}/mean_reward", mean)
            self.logger.record(f"eval_{condition.name}/mean_ep_length", float(np.mean(lengths)))
            if self.verbose >= 1:
                print(
                    f"Eval {condition.name} num_timesteps={self.num_timesteps}, episode_reward={mean:.2f} +/- {std:.2f}"
                )

    def _on_step(self) -> bool:
        n_before = len(self.evaluations_timesteps)
        self._episode_infos, self._current_metrics, self._completion_order = {}, [], []
        due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0  # as EvalCallback decides
        if due and self.reset_seed is not None:
            self.eval_env.seed(self.reset_seed)  # used by the reset that starts EvalCallback's evaluate_policy
            self._evaluate_conditions()
        continue_training = super()._on_step()
        if len(self.evaluations_timesteps) > n_before:
            if self.reset_seed is not None:
                self._put_in_episode_order()
                self.evaluations_reset_seeds.append(reset_seeds(self.reset_seed, self.n_eval_episodes))
            if self.metrics_fn is not None:
                for name in sorted({key for metrics in self._current_metrics for key in metrics}):
                    values = [float(metrics.get(name, np.nan)) for metrics in self._current_metrics]
                    self.evaluations_metrics.setdefault(name, []).append(values)
            self._write()
            for condition in self.conditions:
                condition.record(self.num_timesteps)
                condition.write()
        return continue_training

    def _put_in_episode_order(self) -> None:
        """Reorder the last evaluation's per-episode values from the order the episodes ended to env order, so
        that column ``i`` is the episode reset with ``reset_seed + i`` (episodes of unequal length end apart)."""
        order = self._completion_order
        self.evaluations_results[-1] = _in_env_order(order, self.evaluations_results[-1])
        self.evaluations_length[-1] = _in_env_order(order, self.evaluations_length[-1])
        if self.evaluations_successes and len(self.evaluations_successes[-1]) == len(order):
            self.evaluations_successes[-1] = _in_env_order(order, self.evaluations_successes[-1])
        if len(self._current_metrics) == len(order):
            self._current_metrics = _in_env_order(order, self._current_metrics)

    def _write(self) -> None:
        if self.final_path is None or self.log_path is None:
            return
        arrays: dict[str, Any] = dict(
            timesteps=self.evaluations_timesteps, results=self.evaluations_results, ep_lengths=self.evaluations_length
        )
        if self.evaluations_successes:
            arrays["successes"] = self.evaluations_successes
        if self.evaluations_reset_seeds and len(self.evaluations_reset_seeds) == len(self.evaluations_timesteps):
            arrays["reset_seeds"] = self.evaluations_reset_seeds
        for name, values in self.evaluations_metrics.items():
            arrays[f"metric_{name}"] = values
        with atomic_path(self.final_path, ".npz") as tmp, open(tmp, "wb") as file:
            np.savez(file, **arrays)

    def state_dict(self) -> dict[str, Any]:
        """The evaluation history (of the conditions too) as plain JSON values."""
        return {
            "timesteps": [int(t) for t in self.evaluations_timesteps],
            "results": [[float(r) for r in rs] for rs in self.evaluations_results],
            "ep_lengths": [[int(n) for n in ns] for ns in self.evaluations_length],
            "successes": [[bool(s) for s in ss] for ss in self.evaluations_successes],
            "metrics": {k: [[float(x) for x in xs] for xs in v] for k, v in self.evaluations_metrics.items()},
            "reset_seeds": [[int(s) for s in ss] for ss in self.evaluations_reset_seeds],
            "conditions": {condition.name: condition.state_dict() for condition in self.conditions},
            "best_mean_reward": _finite_or_none(self.best_mean_reward),
            "last_mean_reward": _finite_or_none(self.last_mean_reward),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue the history saved by :meth:`state_dict` (and rewrite ``evaluations.npz`` and the conditions'
        files to it; a condition the saved history lacks starts empty)."""
        self.evaluations_timesteps = list(state["timesteps"])
        self.evaluations_results = [list(r) for r in state["results"]]
        self.evaluations_length = [list(n) for n in state["ep_lengths"]]
        self.evaluations_successes = [list(s) for s in state.get("successes", [])]
        self.evaluations_metrics = {k: [list(x) for x in v] for k, v in state.get("metrics", {}).items()}
        self.evaluations_reset_seeds = [list(s) for s in state.get("reset_seeds", [])]
        best, last = state.get("best_mean_reward"), state.get("last_mean_reward")
        self.best_mean_reward = -np.inf if best is None else float(best)
        self.last_mean_reward = -np.inf if last is None else float(last)
        if self.final_path is not None:
            os.makedirs(os.path.dirname(self.final_path), exist_ok=True)
            if self.evaluations_timesteps:
                self._write()
            elif os.path.exists(self.final_path):
                os.remove(self.final_path)
        saved = state.get("conditions") or {}
        for condition in self.conditions:
            condition.load_state_dict(saved.get(condition.name, {}))


class ResumableCheckpointCallback(CheckpointCallback):
    """Saves model, replay buffer and best model every ``save_freq`` steps (per env), then commits
    ``checkpoint.json``.

    The model and buffer files are named as SB3's ``CheckpointCallback`` names them
    (``rl_model_<steps>_steps.zip``, ``rl_model_replay_buffer_<steps>_steps.pkl``); every model checkpoint
    is kept (rl-zoo3's ``enjoy --load-checkpoint`` reads them), the replay buffers and best-model copies of
    older checkpoints are deleted once a newer checkpoint is committed.

    :param save_freq: calls (environment steps per env) between checkpoints
    :param save_path: the run directory
    :param name_prefix: prefix of the file names
    :param save_replay_buffer: include the replay buffer (needed to resume an off-policy run exactly)
    :param eval_callback: the run's evaluation callback, whose history and best model are checkpointed too
    :param verbose: 2 prints every checkpoint
    """

    def __init__(
        self,
        save_freq: int,
        save_path: str,
        name_prefix: str = "rl_model",
        save_replay_buffer: bool = True,
        eval_callback: AtomicEvalCallback | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(save_freq, save_path, name_prefix, save_replay_buffer=save_replay_buffer, verbose=verbose)
        self.eval_callback = eval_callback
        self._last_checkpoint = 0

    def _on_training_start(self) -> None:
        self._last_checkpoint = int(self.num_timesteps)  # a resumed run continues from its checkpoint

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        # At the end of a rollout, not in on_step: SB3 stores a step's transition after the step's callbacks,
        # so a checkpoint taken in on_step would miss it. Evaluations due at this step have run already.
        interval = self.save_freq * self.model.n_envs
        if self.num_timesteps // interval > self._last_checkpoint // interval:
            self.save_checkpoint()

    def checkpoint_now(self) -> None:
        """Commit a checkpoint at the current step, unless one was committed there already (a rollout end)."""
        if int(self.num_timesteps) != self._last_checkpoint:
            self.save_checkpoint()

    def save_checkpoint(self) -> Checkpoint:
        """Write one checkpoint now and commit it (the step it was committed at is the last checkpoint's)."""
        run_dir = Path(self.save_path)
        steps = int(self.num_timesteps)
        model_path = Path(self._checkpoint_path(extension="zip"))
        self.model.save(model_path)
        buffer_name = None
        if self.save_replay_buffer and getattr(self.model, "replay_buffer", None) is not None:
            buffer_path = Path(self._checkpoint_path("replay_buffer_", extension="pkl"))
            self.model.save_replay_buffer(buffer_path)
            buffer_name = buffer_path.name
        best_name = None
        eval_state = None
        if self.eval_callback is not None:
            eval_state = self.eval_callback.state_dict()
            best_dir = self.eval_callback.best_model_save_path
            best = Path(best_dir) / "best_model.zip" if best_dir is not None else None
            if best is not None and best.is_file():
                best_name = f".{self.name_prefix}_best_model_{steps}_steps.zip"
                link_or_copy_atomic(best, run_dir / best_name)  # the best model is replaced, never rewritten
        manifest = {
            "format": MANIFEST_FORMAT,
            "num_timesteps": steps,
            "n_calls": int(self.n_calls),
            "model": model_path.name,
            "replay_buffer": buffer_name,
            "best_model": best_name,
            "eval_state": eval_state,
        }
        write_json_atomic(run_dir / CHECKPOINT_MANIFEST, manifest)
        self._last_checkpoint = steps
        self._prune(run_dir, steps)
        if self.verbose >= 2:
            print(f"Checkpoint at {steps} steps committed in {run_dir / CHECKPOINT_MANIFEST}")
        return Checkpoint(run_dir, manifest)

    def _prune(self, run_dir: Path, keep_steps: int) -> None:
        patterns = (f"{self.name_prefix}_replay_buffer_*_steps.pkl", f".{self.name_prefix}_best_model_*_steps.zip")
        for pattern in patterns:
            for path in run_dir.glob(pattern):
                steps = checkpoint_steps(path.name)
                if steps is not None and steps < keep_steps:
                    path.unlink(missing_ok=True)


class TimeLimitCallback(BaseCallback):
    """Ends training at the first rollout end after ``limit_s`` seconds since ``started`` (a ``time.time()``).

    The stop comes at a rollout end, where the checkpoint callback's checkpoints come, so ``checkpoint`` (the
    run's :class:`ResumableCheckpointCallback`, if any) saves one there first and ``resume`` continues from it
    to the planned total; the next ``on_step`` returns False, which ends SB3's ``learn`` (the step it belongs to
    is not stored). rl-zoo3 then saves the model as after a finished run.

    :param limit_s: seconds since ``started`` after which training stops
    :param started: the wall-clock time the limit counts from (the command's start)
    :param checkpoint: the run's checkpoint callback, or None (the run then cannot be resumed)
    """

    def __init__(self, limit_s: float, started: float, checkpoint: ResumableCheckpointCallback | None) -> None:
        super().__init__()
        self.limit_s = float(limit_s)
        self.started = float(started)
        self.checkpoint = checkpoint
        #: The steps at which the limit stopped training, or None while it has not.
        self.stopped_at: int | None = None

    def _on_step(self) -> bool:
        return self.stopped_at is None

    def _on_rollout_end(self) -> None:
        if self.stopped_at is not None or time.time() - self.started < self.limit_s:
            return
        self.stopped_at = int(self.num_timesteps)
        if self.checkpoint is not None:
            self.checkpoint.checkpoint_now()
        steps = f"{self.stopped_at:,} step{'s' if self.stopped_at != 1 else ''}"
        saved = "checkpoint saved, " if self.checkpoint is not None else ""
        print(f"sb3-dsr: the time limit ({self.limit_s / 60:.3g} min) has passed at {steps}: {saved}training stops")
