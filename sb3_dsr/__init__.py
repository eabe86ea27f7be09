"""sb3-dsr: DrQ and DSR for Stable-Baselines3.

The public names are imported lazily (PEP 562) so that ``import sb3_dsr`` stays cheap: torch and SB3
load only when a name is first used.
"""

from __future__ import annotations

import importlib

# Not ``typing.TYPE_CHECKING``: importing typing would cost every interpreter start through the rl-zoo3 hook.
TYPE_CHECKING = False

__version__ = "0.1.0"

_PUBLIC_NAMES = {
    "CURL": "sb3_dsr.curl.curl",
    "PAD": "sb3_dsr.pad.pad",
    "SVEA": "sb3_dsr.svea.svea",
    "PolicyAdapter": "sb3_dsr.pad.adaptation",
    "AdaptingEvalCallback": "sb3_dsr.pad.adaptation",
    "evaluate_with_adaptation": "sb3_dsr.pad.adaptation",
    "DrQ": "sb3_dsr.drq.drq",
    "DrQPolicy": "sb3_dsr.drq.policies",
    "PixelEncoder": "sb3_dsr.drq.policies",
    "DrQDSR": "sb3_dsr.drq_dsr.drq_dsr",
    "DSRConfig": "sb3_dsr.drq_dsr.config",
    "dtft": "sb3_dsr.drq_dsr.dtft",
    "TransitionWindows": "sb3_dsr.buffers",
    "SequenceReplayBuffer": "sb3_dsr.buffers",
    "WindowSamples": "sb3_dsr.buffers",
    "random_shift": "sb3_dsr.augmentations",
}

__all__ = sorted([*_PUBLIC_NAMES, "__version__"])

if TYPE_CHECKING:
    from typing import Any

    from sb3_dsr.augmentations import random_shift
    from sb3_dsr.buffers import SequenceReplayBuffer, TransitionWindows, WindowSamples
    from sb3_dsr.curl.curl import CURL
    from sb3_dsr.drq.drq import DrQ
    from sb3_dsr.drq.policies import DrQPolicy, PixelEncoder
    from sb3_dsr.drq_dsr.config import DSRConfig
    from sb3_dsr.drq_dsr.drq_dsr import DrQDSR
    from sb3_dsr.drq_dsr.dtft import dtft
    from sb3_dsr.pad.adaptation import AdaptingEvalCallback, PolicyAdapter, evaluate_with_adaptation
    from sb3_dsr.pad.pad import PAD
    from sb3_dsr.svea.svea import SVEA


def __getattr__(name: str) -> Any:
    module = _PUBLIC_NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'sb3_dsr' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
