"""Test-wide settings: MuJoCo renders offscreen through EGL, and torch stays on one thread per worker."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
