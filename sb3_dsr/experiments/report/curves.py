"""Learning curves against environment frames and agent steps."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_dsr.common.atomic import atomic_path
from sb3_dsr.experiments.report.runs import Run, _groups, mean_and_se


def curve(group: Sequence[Run]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Frames, mean, s.e. and count over the group's runs of the mean evaluation return at each frame count."""
    by_frame: dict[int, list[float]] = defaultdict(list)
    for run in group:
        for frame, value in zip(run.frames, run.mean_returns, strict=True):
            by_frame[int(frame)].append(float(value))
    frames = np.array(sorted(by_frame))
    stats = [mean_and_se(by_frame[f]) for f in frames]
    mean = np.array([m for m, _ in stats])
    se = np.array([0.0 if math.isnan(s) else s for _, s in stats])
    count = np.array([len(by_frame[f]) for f in frames])
    return frames, mean, se, count


def _frames_label(value: float, _position: int) -> str:
    """Tick labels of a frame axis: 50K, 1.5M (full numbers overlap at the paper's 500K)."""
    if abs(value) >= 1e6:
        return f"{value / 1e6:g}M"
    return f"{value / 1e3:g}K" if abs(value) >= 1e3 else f"{value:g}"


def plot_curves(runs: Sequence[Run], out_dir: Path) -> list[Path]:
    """``learning_curves.png`` (all tasks) and ``curve_<env>.png`` per task; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    groups = _groups(runs)
    envs = sorted({env for env, _ in groups})
    algos = sorted({algo for _, algo in groups})
    colours = {algo: plt.get_cmap("tab10")(i) for i, algo in enumerate(algos)}
    written: list[Path] = []

    def draw(axis: Any, env: str) -> None:
        for algo in algos:
            group = groups.get((env, algo))
            if not group:
                continue
            frames, mean, se, _ = curve(group)
            for run in group:  # each seed, faint: with 3 seeds the spread is part of the answer
                axis.plot(run.frames, run.mean_returns, color=colours[algo], alpha=0.25, linewidth=0.8)
            label = f"{algo} ({len(group)} seed{'s' if len(group) > 1 else ''})"
            axis.plot(frames, mean, color=colours[algo], label=label, marker="o", markersize=3)
            axis.fill_between(frames, mean - se, mean + se, color=colours[algo], alpha=0.2)
        axis.set_title(env.replace("DistractingDMC-", "").replace("-v0", ""))
        axis.xaxis.set_major_formatter(FuncFormatter(_frames_label))
        repeats = sorted({run.action_repeat for algo in algos for run in groups.get((env, algo), [])})
        if len(repeats) == 1:  # both units: agent steps on a second axis on top
            repeat = repeats[0]
            steps = axis.secondary_xaxis("top", functions=(lambda f: f / repeat, lambda s: s * repeat))
            steps.xaxis.set_major_formatter(FuncFormatter(_frames_label))
            steps.set_xlabel(f"agent steps (action repeat {repeat})", fontsize=8)
            steps.tick_params(labelsize=8)
            axis.set_xlabel("environment frames")
        else:
            axis.set_xlabel(f"environment frames (agent steps x action repeat, {'/'.join(map(str, repeats))})")
        axis.set_ylabel("evaluation return")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)

    for env in envs:
        figure, axis = plt.subplots(figsize=(5, 3.5), dpi=110)
        draw(axis, env)
        figure.tight_layout()
        path = out_dir / f"curve_{env}.png"
        with atomic_path(path, ".png") as tmp:
            figure.savefig(tmp, format="png")
        plt.close(figure)
        written.append(path)
    columns = min(3, len(envs))
    rows = math.ceil(len(envs) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(5 * columns, 3.5 * rows), dpi=110, squeeze=False)
    for axis, env in zip(axes.flat, envs, strict=False):
        draw(axis, env)
    for axis in list(axes.flat)[len(envs) :]:
        axis.set_visible(False)
    figure.suptitle("Evaluation on unseen distractions\nmean ± s.e. over seeds; faint lines: each seed", fontsize=10)
    figure.tight_layout()
    path = out_dir / "learning_curves.png"
    with atomic_path(path, ".png") as tmp:
        figure.savefig(tmp, format="png")
    plt.close(figure)
    return [path, *written]


# --------------------------------------------------------------------------------------------------- report
