"""The end of a run: its evaluation on the unseen distractions, a learning curve, a short video, what to do next.

:func:`summarize_run` is what ``python -m sb3_dsr.zoo train`` (and so ``make train``) runs after the model is
saved, and what ``python -m sb3_dsr.zoo summary RUN_DIR`` runs on any finished run. Next to the model it writes

* ``learning_curve.png``: the evaluation return (mean and standard deviation over the evaluation episodes, on
  the evaluation env: for sb3-dsr's YAML the unseen test videos) and the return of every training episode,
  against environment frames;
* ``agent.gif``: the trained agent (deterministic actions) for the first ``video_steps`` steps of one episode
  on the evaluation env;
* ``summary.txt``: the text it prints: final and best evaluation return, where the logs and the model are, and
  the commands that replay the agent (``rl_zoo3.record_video`` / ``rl_zoo3.enjoy`` on the evaluation env).

Each picture is optional: without matplotlib (the ``report`` extra) there is no curve, and a failure to render
costs the video, never the run. All files are written atomically.
"""

from __future__ import annotations

import inspect
import math
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from sb3_dsr.common.atomic import atomic_path, write_text_atomic
from sb3_dsr.zoo.runs import read_run_file

__all__ = ["RunSummary", "summarize_run", "watch_commands"]

CURVE_FILE = "learning_curve.png"
VIDEO_FILE = "agent.gif"
SUMMARY_FILE = "summary.txt"


@dataclass
class RunSummary:
    """What :func:`summarize_run` found and wrote.

    :param run_dir: the rl-zoo3 run directory
    :param final: (timestep, mean return, standard deviation, episodes) of the last evaluation, if any
    :param best: (timestep, mean return) of the best evaluation, if any
    :param video_return: the return over the steps the video shows
    :param conditions: per further evaluation condition (``evaluations_<name>.npz``), its last evaluation as
        ``final``
    :param files: the files written, by role (``"curve"``, ``"video"``, ``"summary"``)
    :param notes: why training stopped early, why something was not written
    :param text: the printed summary
    """

    run_dir: Path
    final: tuple[int, float, float, int] | None = None
    best: tuple[int, float] | None = None
    video_return: float | None = None
    conditions: dict[str, tuple[int, float, float, int]] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    text: str = ""


def _kwarg_token(key: str, value: Any) -> str:
    """``key:value`` as rl-zoo3's ``--env-kwargs`` parses it (the value is evaluated as Python), shell-quoted."""
    token = f"{key}:{value!r}"
    if all(c.isalnum() or c in "_:.-+" for c in token):
        return token
    return f'"{token}"' if not any(c in token for c in '"$`\\') else shlex.quote(token)


def watch_commands(run: dict[str, Any], run_dir: Path, log_folder: str | None = None) -> dict[str, str]:
    """The ``rl_zoo3.record_video`` and ``rl_zoo3.enjoy`` commands that replay this run's model on its
    evaluation env (rl-zoo3's own commands re-create the *training* env unless told otherwise).

    :param run: the run file
    :param run_dir: the run directory (``<log folder>/<algo>/<env>_<exp id>``)
    :param log_folder: rl-zoo3's ``-f`` (default: two levels above ``run_dir``)
    """
    folder = log_folder if log_folder is not None else str(run_dir.parent.parent)
    exp_id = run_dir.name.rsplit("_", 1)[-1]
    common = f"--algo {run['algo']} --env {run['env']} -f {shlex.quote(folder)} --exp-id {exp_id}"
    kwargs = run.get("eval_env_kwargs") or {}
    env_kwargs = (" --env-kwargs " + " ".join(_kwarg_token(k, v) for k, v in kwargs.items())) if kwargs else ""
    length = 1000 // int(kwargs.get("action_repeat", 1) or 1) if str(run["env"]).startswith("DistractingDMC-") else 1000
    return {
        "record_video": f"python -m rl_zoo3.record_video {common} -n {length}{env_kwargs}",
        "enjoy": f"python -m rl_zoo3.enjoy {common}{env_kwargs}",
    }


def _evaluations(run_dir: Path, name: str = "evaluations.npz") -> tuple[np.ndarray, np.ndarray] | None:
    path = run_dir / name
    if not path.is_file():
        return None
    with np.load(path) as data:
        timesteps = np.asarray(data["timesteps"], dtype=np.int64)
        results = np.asarray(data["results"], dtype=np.float64).reshape(len(timesteps), -1)
    return (timesteps, results) if timesteps.size else None


def _last_evaluation(timesteps: np.ndarray, results: np.ndarray) -> tuple[int, float, float, int]:
    return int(timesteps[-1]), float(results[-1].mean()), float(results[-1].std()), int(results.shape[1])


def _condition_evaluations(run_dir: Path) -> dict[str, tuple[int, float, float, int]]:
    """The last evaluation under each further condition (``evaluations_<name>.npz``, sb3_dsr.zoo.conditions)."""
    found = {}
    for path in sorted(run_dir.glob("evaluations_*.npz")):
        evaluations = _evaluations(run_dir, path.name)
        if evaluations is not None:
            found[path.stem.removeprefix("evaluations_")] = _last_evaluation(*evaluations)
    return found


def _training_episodes(run_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """(agent steps at the end of each training episode, its return) from the monitor files, in order."""
    from stable_baselines3.common.monitor import load_results

    try:
        frame = load_results(str(run_dir))
    except Exception:  # no monitor file (LoadMonitorResultsError) or an unreadable one
        return None
    if frame.empty:
        return None
    frame = frame.sort_values("t")
    return np.cumsum(frame["l"].to_numpy()), frame["r"].to_numpy(dtype=np.float64)


def _plot(
    path: Path,
    title: str,
    repeat: int,
    evaluations: tuple[np.ndarray, np.ndarray] | None,
    training: tuple[np.ndarray, np.ndarray] | None,
    eval_label: str,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 3.8), dpi=110)
    if training is not None:
        steps, returns = training
        axis.plot(steps * repeat, returns, ".", color="0.6", markersize=4, label="training episodes")
    if evaluations is not None:
        timesteps, results = evaluations
        mean, std = results.mean(axis=1), results.std(axis=1)
        axis.plot(timesteps * repeat, mean, "o-", color="tab:blue", label=eval_label)
        axis.fill_between(timesteps * repeat, mean - std, mean + std, color="tab:blue", alpha=0.2)
    axis.set_xlabel("environment frames" if repeat > 1 else "agent steps")
    axis.set_ylabel("episode return")
    axis.set_title(title, fontsize=10)
    axis.grid(alpha=0.3)
    if training is not None or evaluations is not None:  # a run stopped before its first episode has neither
        axis.legend(fontsize=8)
    figure.tight_layout()
    with atomic_path(path, ".png") as tmp:
        figure.savefig(tmp, format="png")
    plt.close(figure)


def _make_env_for_video(env_id: str, kwargs: dict[str, Any], min_size: int) -> Any:
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    kwargs = dict(kwargs)
    entry_point = gym.spec(env_id).entry_point
    creator = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    try:
        accepts_render_size = "render_size" in inspect.signature(creator).parameters
    except (TypeError, ValueError):
        accepts_render_size = False
    if accepts_render_size and int(kwargs.get("size", 84)) < min_size:
        kwargs["render_size"] = min_size  # a sharper picture than the agent's own frames (same scene)
    return gym.make(env_id, render_mode="rgb_array", **kwargs)


def _record_video(
    model: Any, env_id: str, kwargs: dict[str, Any], path: Path, steps: int, seed: int
) -> tuple[float, int]:
    """Play ``steps`` steps of one episode with deterministic actions, write them as a GIF; (return, steps)."""
    import imageio.v3 as iio

    env = _make_env_for_video(env_id, kwargs, min_size=256)  # a video a person can watch (the envs' default)
    try:
        obs, _ = env.reset(seed=seed)
        frames = [np.asarray(env.render())]
        total, played = 0.0, 0
        for _ in range(steps):
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            frames.append(np.asarray(env.render()))
            total, played = total + float(reward), played + 1
            if terminated or truncated:
                break
        repeat = int(getattr(env.unwrapped, "action_repeat", 1) or 1)
        fps = min(max(env.metadata.get("render_fps", 30) / repeat, 8.0), 30.0)
    finally:
        env.close()
    with atomic_path(path, ".gif") as tmp:
        iio.imwrite(tmp, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    return total, played


def _load_model(run_dir: Path, run: dict[str, Any]) -> Any:
    from sb3_dsr.zoo.registration import algorithm_class

    path = run_dir / f"{run['env']}.zip"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: the run has not finished (resume it first).")
    return algorithm_class(run["algo"]).load(path, device="cpu")


def _differences(run: dict[str, Any]) -> str:
    train, evaluation = run.get("env_kwargs") or {}, run.get("eval_env_kwargs") or {}
    changed = {k: v for k, v in evaluation.items() if train.get(k, object()) != v}
    return ", ".join(f"{k}={v!r}" for k, v in changed.items()) or "the training env's settings"


def summarize_run(
    run_dir: str | Path,
    model: Any = None,
    log_folder: str | None = None,
    seconds: float | None = None,
    video_steps: int = 100,
    out: TextIO | None = None,
    notes: Sequence[str] = (),
) -> RunSummary:
    """Write the learning curve, the video and ``summary.txt`` of a finished run, and print the summary.

    :param run_dir: the rl-zoo3 run directory (with sb3-dsr's run file)
    :param model: the trained model (default: loaded from ``<env>.zip`` in ``run_dir``)
    :param log_folder: rl-zoo3's ``-f`` of the run, as typed (for the printed commands)
    :param seconds: the wall time of the run, if known
    :param video_steps: agent steps in the video (0: no video)
    :param out: where to print (default: standard output)
    :param notes: printed first among the notes (e.g. why training stopped early)
    """
    run_dir = Path(run_dir)
    run = read_run_file(run_dir)
    summary = RunSummary(run_dir, notes=list(notes))
    repeat = int((run.get("env_kwargs") or {}).get("action_repeat", 1) or 1)
    trained = int(model.num_timesteps) if model is not None else _saved_timesteps(run_dir / f"{run['env']}.zip")
    stopped_early = trained is not None and trained < int(run.get("n_timesteps", 0))
    evaluations = _evaluations(run_dir)
    where = _differences(run)
    if evaluations is not None:
        timesteps, results = evaluations
        means = results.mean(axis=1)
        summary.final = _last_evaluation(timesteps, results)
        best = int(np.argmax(means))
        summary.best = (int(timesteps[best]), float(means[best]))
    elif stopped_early:
        summary.notes.append("no evaluation was run before training stopped: no evaluation return to report")
    else:
        summary.notes.append("no evaluation was run (--eval-freq -1?): no evaluation return to report")
    summary.conditions = _condition_evaluations(run_dir)

    try:
        curve = run_dir / CURVE_FILE
        _plot(curve, f"{run['algo']} on {run['env']}", repeat, evaluations, _training_episodes(run_dir),
              f"evaluation ({where})")  # fmt: skip
        summary.files["curve"] = curve
    except ImportError:
        summary.notes.append("no learning curve: matplotlib is missing (pip install 'sb3-dsr[report]')")
    except Exception as error:  # a picture is optional: report it, keep the run
        summary.notes.append(f"no learning curve: {type(error).__name__}: {error}")

    if video_steps > 0:
        try:
            model = model if model is not None else _load_model(run_dir, run)
            video = run_dir / VIDEO_FILE
            summary.video_return, played = _record_video(
                model, run["env"], run.get("eval_env_kwargs") or {}, video, video_steps, seed=int(run.get("seed", 0))
            )
            summary.files["video"] = video
        except Exception as error:  # rendering is optional: report it, keep the run
            summary.notes.append(f"no video: {type(error).__name__}: {error}")

    summary.text = _format(summary, run, log_folder, seconds, repeat, where, trained)
    summary.files["summary"] = run_dir / SUMMARY_FILE
    write_text_atomic(summary.files["summary"], summary.text)
    print(summary.text, file=out or sys.stdout, flush=True)
    return summary


def _saved_timesteps(model_zip: Path) -> int | None:
    """``num_timesteps`` of a saved SB3 model (from its JSON ``data``), or None."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(model_zip) as archive:
            return int(json.loads(archive.read("data"))["num_timesteps"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None


def _format(
    summary: RunSummary,
    run: dict[str, Any],
    log_folder: str | None,
    seconds: float | None,
    repeat: int,
    where: str,
    trained: int | None,
) -> str:
    planned = int(run.get("n_timesteps", 0))
    steps = planned if trained is None else trained
    took = f", {seconds / 60:.1f} min" if seconds is not None and math.isfinite(seconds) else ""
    # The torch threads of the last training segment, from its machine record (rl-zoo3's --num-threads).
    threads = ((run.get("segments") or [{}])[-1].get("machine") or {}).get("torch_threads")
    on_threads = "" if threads is None else f", {threads} torch thread{'s' if threads != 1 else ''}"
    frames = f" ({steps * repeat:,} frames)" if repeat > 1 else ""
    stopped = f" (stopped early: {planned:,} were planned)" if steps < planned else ""
    lines = [
        "",
        "=" * 30 + " sb3-dsr: run finished " + "=" * 30,
        f"{run['algo']} on {run['env']}: {steps:,} agent step{'s' if steps != 1 else ''}{frames}{took}{stopped}"
        f"{on_threads}",
    ]
    if summary.final is not None and summary.best is not None:
        step, mean, std, episodes = summary.final
        lines += [
            f"Evaluation return on the evaluation env ({where}), {episodes} episodes:",
            f"  last evaluation (step {step:,}): {mean:.1f} ± {std:.1f} (std over episodes)",
            f"  best evaluation (step {summary.best[0]:,}): {summary.best[1]:.1f}",
        ]
    if summary.conditions:
        lines.append("Under the further evaluation conditions (the same reset seeds), last evaluation:")
        lines += [
            f"  {name}: {mean:.1f} ± {std:.1f} over {episodes} episodes (step {step:,}; evaluations_{name}.npz)"
            for name, (step, mean, std, episodes) in summary.conditions.items()
        ]
    model = summary.run_dir / f"{run['env']}.zip"
    lines += [f"Run directory: {summary.run_dir}", f"  model:          {model}"]
    if (summary.run_dir / "evaluations.npz").is_file():
        lines.append(f"  evaluations:    {summary.run_dir / 'evaluations.npz'}")
    if "curve" in summary.files:
        lines.append(f"  learning curve: {summary.files['curve']}")
    if "video" in summary.files:
        lines.append(
            f"  agent video:    {summary.files['video']} (evaluation env, first steps of one episode; "
            f"return {summary.video_return:.1f})"
        )
    commands = watch_commands(run, summary.run_dir, log_folder)
    lines += [
        "Watch the agent on the evaluation env:",
        f"  {commands['record_video']}",
        f"  {commands['enjoy']}   (needs a display)",
    ]
    lines += [f"Note: {note}" for note in summary.notes]
    return "\n".join(lines) + "\n"
