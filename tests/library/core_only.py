"""The library on its own: DrQDSR and DrQ train on a pixel env defined here, and no extra's package is imported.

Run as ``python tests/library/core_only.py [--block]`` in an environment with only ``pip install sb3-dsr`` (no extras):
it prints one line per algorithm and ``core only: ok``, and exits non-zero if training fails or ``sys.modules``
holds a package of the ``envs``, ``zoo`` or ``research`` extras. ``--beyond-sb3`` allows the ones that
stable-baselines3 imports on its own where they are installed (its Atari wrappers import OpenCV): what
``tests/library/test_library.py`` runs in the full development environment, where every extra is installed.
"""

from __future__ import annotations

import sys
import time

#: The import names of the extras' packages (sb3_dsr/extras.py) and of the footage packages.
EXTRA_MODULES = ("dm_control", "mujoco", "highway_env", "rl_zoo3", "cv2", "skvideo", "kivy", "av", "skimage")


def make_pixel_env():  # noqa: ANN201
    """A tiny image env: a bright square moves with the action on a noisy 3x32x32 frame; reward for the centre."""
    import gymnasium as gym
    import numpy as np
    from gymnasium import spaces

    class PixelSquare(gym.Env):
        metadata = {"render_modes": []}

        def __init__(self) -> None:
            self.observation_space = spaces.Box(0, 255, (3, 32, 32), np.uint8)
            self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
            self._position = np.zeros(2)
            self._steps = 0

        def _frame(self) -> np.ndarray:
            frame = self.np_random.integers(0, 64, (3, 32, 32), dtype=np.uint8)
            row, col = (np.clip(self._position, -1, 1) * 12 + 14).astype(int)
            frame[:, row : row + 4, col : col + 4] = 255
            return frame

        def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN202
            super().reset(seed=seed)
            self._position = self.np_random.uniform(-1, 1, 2)
            self._steps = 0
            return self._frame(), {}

        def step(self, action):  # noqa: ANN001, ANN202
            self._position = np.clip(self._position + 0.1 * np.asarray(action, float), -1, 1)
            self._steps += 1
            reward = -float(np.linalg.norm(self._position))
            return self._frame(), reward, False, self._steps >= 20, {}

    return PixelSquare()


def main(argv: list[str]) -> int:
    import torch as th
    from stable_baselines3 import SAC  # noqa: F401 - what SB3 imports by itself is not ours

    by_sb3 = {name for name in EXTRA_MODULES if name in sys.modules}
    if "--beyond-sb3" not in argv:
        assert not by_sb3, f"stable-baselines3 imported {sorted(by_sb3)}: this is not a core-only environment"

    import sb3_dsr
    from sb3_dsr import DrQ, DrQDSR

    th.set_num_threads(1)
    loaded = sorted(name for name in EXTRA_MODULES if name in sys.modules and name not in by_sb3)
    assert not loaded, f"import sb3_dsr imported {loaded}"
    for algorithm in (DrQDSR, DrQ):
        start = time.perf_counter()
        model = algorithm(
            "CnnPolicy", make_pixel_env(), buffer_size=200, learning_starts=20, batch_size=8, seed=0, device="cpu"
        )
        model.learn(50)
        assert model.num_timesteps == 50 and model._n_updates > 0, (model.num_timesteps, model._n_updates)
        action, _ = model.predict(make_pixel_env().reset(seed=1)[0], deterministic=True)
        assert action.shape == (2,)
        print(f"{algorithm.__name__}: 50 steps, {model._n_updates} gradient steps, {time.perf_counter() - start:.1f} s")
    loaded = sorted(name for name in EXTRA_MODULES if name in sys.modules and name not in by_sb3)
    assert not loaded, f"training imported the extras' packages {loaded}"
    print(f"sb3_dsr {sb3_dsr.__version__} from {sb3_dsr.__file__}; torch {th.__version__}")
    print(f"none of {', '.join(EXTRA_MODULES)} in sys.modules" + (f" but SB3's own {sorted(by_sb3)}" if by_sb3 else ""))
    print("core only: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
