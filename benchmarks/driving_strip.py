"""Write ``docs/driving.png``: DrivingDistracted-v0 observations of the same traffic, clean / train / test.

Every row is one distraction setting rendered for the *same* simulated states (same seed, same actions),
so the geometry (road, vehicles) is the same in every row and only the appearance changes; the columns are
moments of the episode. Frames are the newest 84x252 frame of each observation (left, centre and right roof
camera side by side), upscaled 2x (nearest) for the page.

Run: ``python benchmarks/driving_strip.py [--out docs/driving.png]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

try:
    import envs.driving  # noqa: F401
except ImportError:  # running from a checkout that is not installed: use the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.driving import DrivingDistractedEnv  # noqa: E402

ROWS: list[tuple[str, dict]] = [
    ("clean (distractions=None)", {"distractions": None}),
    ("train, episode A", {"distractions": "train", "distraction_seed": 1}),
    ("train, episode B", {"distractions": "train", "distraction_seed": 2}),
    ("test, episode A", {"distractions": "test", "distraction_seed": 1}),
    ("test, episode B", {"distractions": "test", "distraction_seed": 4}),
    ("test, scenery only", {"distractions": "test", "distraction_seed": 3, "road_overlays": False}),
]


def strip(seed: int, moments: list[int], scale: int) -> np.ndarray:
    """The grid image (RGB uint8): one row per :data:`ROWS` entry, one column per moment (agent step)."""
    rng = np.random.default_rng(seed)
    actions = [
        np.array([rng.uniform(0.2, 0.8), rng.uniform(-0.03, 0.03)], dtype=np.float32) for _ in range(max(moments))
    ]
    label_w, pad = 170, 4
    tiles: list[np.ndarray] = []
    for label, cfg in ROWS:
        cfg = dict(cfg)
        distraction_seed = cfg.pop("distraction_seed", None)
        env = DrivingDistractedEnv(render_mode="rgb_array", render_size=84, **cfg)  # render(): the 84-px observation
        options = {"distraction_seed": distraction_seed} if distraction_seed is not None else None
        env.reset(seed=seed, options=options)
        frames = {0: env.render()}
        for t, action in enumerate(actions, start=1):
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                raise RuntimeError(f"the episode ended at step {t}: pick another --seed")
            frames[t] = env.render()
        row = []
        for t in moments:
            f = cv2.resize(frames[t], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            row.append(np.pad(f, ((pad // 2, pad // 2), (pad // 2, pad // 2), (0, 0)), constant_values=255))
        panel = np.full((row[0].shape[0], label_w, 3), 255, dtype=np.uint8)
        cv2.putText(
            panel, label, (6, row[0].shape[0] // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
        tiles.append(np.concatenate([panel, *row], axis=1))
    header = np.full((26, tiles[0].shape[1], 3), 255, dtype=np.uint8)
    col_w = (tiles[0].shape[1] - label_w) // len(moments)
    for k, t in enumerate(moments):
        cv2.putText(
            header, f"step {t} ({t * 0.05:.1f} s)", (label_w + k * col_w + 8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
            (0, 0, 0), 1, cv2.LINE_AA,
        )  # fmt: skip
    return np.concatenate([header, *tiles], axis=0)


def main(argv: list[str] | None = None) -> int:
    """Write the strip and print where."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="docs/driving.png")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--moments", type=int, nargs="+", default=[1, 60])
    parser.add_argument("--scale", type=int, default=2)
    args = parser.parse_args(argv)
    if min(args.moments) < 0 or args.scale < 1:
        parser.error("--moments must be >= 0 and --scale >= 1")
    image = strip(args.seed, sorted(args.moments), args.scale)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {out}")
    print(f"wrote {out} ({image.shape[1]}x{image.shape[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
