"""rl-zoo3 and sb3-dsr commands run as a user runs them: ``python -m MODULE ...`` in a child process, headless, one
torch thread, its output kept for the assertion message. Shared by the test files that start such commands."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

#: The networks of every tiny rl-zoo3 run of the tests (``-params`` value): what they check (files, resumes,
#: evaluations, shapes) does not depend on the encoder's width, and 8 filters cost a fraction of the default 32.
TINY_NET = "policy_kwargs:dict(net_arch=[32, 32], features_dim=16, encoder_kwargs=dict(n_filters=8))"


def child_env(**extra: str) -> dict[str, str]:
    """The child's environment: this one's, one OpenMP thread, EGL rendering, and ``extra``."""
    return {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", **extra}


def start(module: str, *args: str, cwd: Path, **extra_env: str) -> subprocess.Popen:
    """``python -m module *args`` started in ``cwd``, stdout and stderr together."""
    return subprocess.Popen(
        [sys.executable, "-m", module, *args],
        cwd=cwd,
        env=child_env(**extra_env),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def finish(process: subprocess.Popen, timeout: float = 420) -> str:
    """The process's output, once it has ended with rc 0 (else the assertion shows its last output)."""
    output, _ = process.communicate(timeout=timeout)
    assert process.returncode == 0, f"{' '.join(map(str, process.args))} failed:\n{output[-4000:]}"
    return output
