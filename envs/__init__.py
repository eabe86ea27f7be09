"""Gymnasium environments of sb3-dsr, registered on import.

``import envs`` (or rl-zoo3's ``--gym-packages envs``, or ``gym.make("envs:<ID>")``) registers

* ``DistractingDMC-<domain>-<task>-v0``: DeepMind Control from pixels with natural-video backgrounds and
  camera and colour distractions (:class:`envs.dmc.DistractingDMCEnv`), for every task in :data:`DMC_TASKS`;
* ``DrivingDistracted-v0``: highway-env driving with task-irrelevant visual noise (``envs.driving``).

Registration is lazy: nothing heavy (dm_control, MuJoCo, highway-env) is imported until an environment is
made. The packages come with sb3-dsr's ``envs`` extra (``pip install "sb3-dsr[envs]"``); without them
``import envs`` raises :class:`sb3_dsr.extras.MissingExtraError`, naming the extra.
"""

from __future__ import annotations

from typing import Any

from gymnasium.envs.registration import register, registry

from sb3_dsr.extras import require_extra
from sb3_dsr.svea.footage import register_footage_source

require_extra("envs", "import envs (the DistractingDMC-* and DrivingDistracted-v0 environments)")

__all__ = ["DMC_TASKS", "dmc_env_id"]

#: (domain, task) -> default action repeat (physics steps per agent step): the DSR authors' run scripts' values
#: (the paper's Table A1 gives none); neither gives one for pendulum-swingup, 4 is our choice (that of reacher and
#: most tasks). docs/environments-dmc.md lists them.
DMC_TASKS: dict[tuple[str, str], int] = {
    ("reacher", "easy"): 4,
    ("finger", "spin"): 2,
    ("pendulum", "swingup"): 4,
    ("hopper", "stand"): 4,
    ("walker", "walk"): 2,
    ("walker", "stand"): 4,
    ("cartpole", "swingup"): 8,
    ("cheetah", "run"): 4,
    ("ball_in_cup", "catch"): 4,
}


def dmc_env_id(domain: str, task: str) -> str:
    """Gymnasium ID of a DistractingDMC task, e.g. ``dmc_env_id("cheetah", "run")``."""
    return f"DistractingDMC-{domain}-{task}-v0"


for (_domain, _task), _repeat in DMC_TASKS.items():
    _id = dmc_env_id(_domain, _task)
    if _id not in registry:
        register(
            id=_id,
            entry_point="envs.dmc:DistractingDMCEnv",
            kwargs={"domain": _domain, "task": _task, "registered_as": _id},
        )

if "DrivingDistracted-v0" not in registry:
    register(id="DrivingDistracted-v0", entry_point="envs.driving:DrivingDistractedEnv")


def _resized_videos(*args: Any, **kwargs: Any) -> Any:
    """:func:`envs.videos.resized_videos`, imported when SVEA first draws an overlay."""
    from envs.videos import resized_videos

    return resized_videos(*args, **kwargs)


register_footage_source(_resized_videos)  # SVEA's "overlay" blends with this footage (sb3_dsr/svea/footage.py)
