"""Write a PNG grid of what the agent sees: one row per task; columns clean, training videos, test videos
and test videos with the hard camera and colour distractions.

``make obs-grid`` runs ``python benchmarks/obs_grid.py --out docs/observations.png``. Each cell is the
newest 84x84 frame of an observation after a few random steps, enlarged without smoothing.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

import cv2
import gymnasium as gym
import numpy as np

import envs  # noqa: F401 - registers the IDs
from envs import DMC_TASKS, dmc_env_id

#: column title -> gym.make kwargs
COLUMNS: dict[str, dict] = {
    "clean": dict(distraction=None),
    "train videos": dict(videos="train"),
    "test videos": dict(videos="test"),
    "test, hard camera+colour": dict(videos="test", distraction="hard", camera=True, colour=True),
}
PAPER_TASKS = ["reacher-easy", "finger-spin", "pendulum-swingup", "hopper-stand", "walker-walk", "walker-stand"]


def observe(env_id: str, kwargs: dict, seed: int, steps: int) -> np.ndarray:
    """The newest RGB frame (H, W, 3) of the observation after ``steps`` random steps."""
    env = gym.make(env_id, **kwargs)
    try:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        for _ in range(steps):
            obs, *_ = env.step(env.action_space.sample())
        return np.ascontiguousarray(obs[-3:].transpose(1, 2, 0))
    finally:
        env.close()


def _label(width: int, text: str, height: int = 22) -> np.ndarray:
    strip = np.full((height, width, 3), 255, np.uint8)
    cv2.putText(strip, text, (4, height - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return strip


def build_grid(tasks: list[str], seed: int, steps: int, scale: int, pad: int = 4) -> np.ndarray:
    """The grid image, RGB uint8; row ``i`` uses seed ``seed + i``."""
    rows = []
    for row, name in enumerate(tasks):
        domain, _, task = name.partition("-")
        cells = []
        for kwargs in COLUMNS.values():
            frame = observe(dmc_env_id(domain, task), kwargs, seed + row, steps)  # rows show other videos
            frame = cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            cells.append(frame)
            cells.append(np.full((frame.shape[0], pad, 3), 255, np.uint8))
        row = np.concatenate(cells[:-1], axis=1)
        rows.append(np.concatenate([_label(row.shape[1], name), row], axis=0))
    cell_w = rows[0].shape[1] // len(COLUMNS)
    header = np.concatenate([_label(cell_w, title) for title in COLUMNS], axis=1)
    header = cv2.resize(header, (rows[0].shape[1], header.shape[0]), interpolation=cv2.INTER_NEAREST)
    return np.concatenate([header, *rows], axis=0)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="docs/observations.png", help="PNG file to write")
    parser.add_argument("--tasks", nargs="*", default=PAPER_TASKS, help="domain-task names (default: the paper's six)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--steps", type=int, default=10, help="random steps before the frame is taken")
    parser.add_argument("--scale", type=int, default=2, help="enlargement of each 84x84 frame")
    args = parser.parse_args(argv)
    known = {f"{d}-{t}" for d, t in DMC_TASKS}
    unknown = [t for t in args.tasks if t not in known]
    if unknown:
        raise SystemExit(f"Unknown tasks {unknown}: use some of {sorted(known)}.")
    grid = build_grid(args.tasks, args.seed, args.steps, args.scale)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)):
        raise SystemExit(f"Could not write {out}: check the folder is writable.")
    print(f"wrote {out} ({grid.shape[1]}x{grid.shape[0]})")


if __name__ == "__main__":
    main()
