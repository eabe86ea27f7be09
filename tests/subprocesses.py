"""rl-zoo3 and sb3-dsr commands run as a user runs them: ``python -m MODULE ...`` in a child process, headless, one
torch thread, its output kept for the assertion message; or rl-zoo3's ``train()`` in the test's own process, for
a test that checks what our code does in a run rather than the entry point. Shared by the test files that run
such commands."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

#: The networks of every tiny rl-zoo3 run of the tests (``-params`` value): what they check (files, resumes,
#: evaluations, shapes) does not depend on the encoder's width, and 8 filters cost a fraction of the default 32.
TINY_NET = "policy_kwargs:dict(net_arch=[32, 32], features_dim=16, encoder_kwargs=dict(n_filters=8))"
#: The env kwargs (``--env-kwargs`` values) of the tiny DistractingDMC runs: 48x48 frames, 125-step episodes (action
#: repeat 8) and no shadows, which take about half of a frame's render time on a CPU (no check looks at pixels).
TINY_DMC_ENV = ("action_repeat:8", "size:48", "shadows:False")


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


def zoo_train_here(*args: str, cwd: Path, monkeypatch: Any) -> None:
    """``python -m rl_zoo3.train *args`` in this process: rl-zoo3's own ``train()`` reads the same command line
    (``sys.argv``) in ``cwd``, with the start-up hook's patches as in a child, without the child's start-up (about
    5 s of imports). ``monkeypatch`` (pytest's) puts ``sys.argv`` and the working folder back afterwards."""
    from rl_zoo3.train import train

    monkeypatch.chdir(cwd)
    monkeypatch.setattr(sys, "argv", ["rl_zoo3.train", *args])
    train()
