"""Where a run ran: the machine, the library versions, the code revision and the precision its encoder used.

A result depends on more than its command line. ``precision="auto"`` runs the encoder in bf16 on a CPU with AMX
or AVX512-BF16 and in fp32 elsewhere, so two runs of one specification on two machines compute differently;
:func:`machine_record` writes down what a reader needs to tell such runs apart. The run file of every rl-zoo3
run keeps one record per segment (a resumed run may continue on another machine), and the report's table of
where the runs ran is built from them.
"""

from __future__ import annotations

import os
import platform
import subprocess
import time
from functools import cache
from pathlib import Path
from typing import Any

import torch as th

from sb3_dsr.common.cpu_fast import cpu_has_native_bf16


@cache
def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, the platform's answer elsewhere)."""
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


@cache
def code_revision() -> str | None:
    """The git commit of the sb3-dsr checkout this code was imported from, with ``+dirty`` when tracked files
    differ from it; None for an installed copy outside a git checkout (or without git)."""
    package_dir = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(
            ["git", "-C", str(package_dir), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if commit.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", str(package_dir), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    dirty = status.returncode == 0 and bool(status.stdout.strip())
    return commit.stdout.strip() + ("+dirty" if dirty else "")


def encoder_dtype(model: Any) -> str | None:
    """The dtype the model's encoder computes in on its device (``"bfloat16"`` / ``"float32"``), or None for a
    model whose policy has no sb3-dsr encoder (stock SB3 policies run fp32)."""
    policy = getattr(model, "policy", None)
    encoder = getattr(policy, "encoder", None)
    if encoder is None or not hasattr(encoder, "compute_dtype"):
        return None
    return str(encoder.compute_dtype(th.device(model.device))).removeprefix("torch.")


def machine_record(model: Any = None) -> dict[str, Any]:
    """A JSON-safe description of this process's machine and software, and of ``model``'s device and encoder
    precision when a model is given."""
    import gymnasium
    import stable_baselines3

    from sb3_dsr import __version__

    record: dict[str, Any] = {
        "recorded": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "torch_cpu_capability": th.backends.cpu.get_cpu_capability(),
        "cpu_native_bf16": cpu_has_native_bf16(),
        "torch_threads": th.get_num_threads(),
        "cuda": th.cuda.get_device_name() if th.cuda.is_available() else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": th.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gymnasium.__version__,
        "sb3_dsr": __version__,
        "code_revision": code_revision(),
    }
    if model is not None:
        record["device"] = str(model.device)
        record["encoder_dtype"] = encoder_dtype(model)
    return record
