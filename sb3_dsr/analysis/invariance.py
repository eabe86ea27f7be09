"""Background invariance of a frozen encoder on DistractingDMC: the same physics states behind several videos.

:func:`background_set` takes observations that were played on the task (:mod:`sb3_dsr.analysis.rollouts`),
draws each of them again behind ``n_backgrounds`` video frames of one split (the split's videos in turn, each
at a random start), and :func:`invariance_score` encodes them and returns the share of the latents' variance
that is variance across backgrounds at a fixed state
(:func:`~sb3_dsr.analysis.linear_probe.background_variance_share`): 0 when the latent ignores the background,
1 when it sees nothing else. Only the background pixels differ between the renderings of one state; the
body's pixels are identical (tested in ``tests/research/test_dmc_probe.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_dsr.analysis.encoding import encode
from sb3_dsr.analysis.linear_probe import background_variance_share
from sb3_dsr.analysis.rollouts import Rollouts, rerender, sample_backgrounds

__all__ = ["N_BACKGROUNDS", "N_STATES", "background_set", "invariance_score"]

#: States per invariance set, and backgrounds each state is drawn behind (defaults of the probe).
N_STATES = 128
N_BACKGROUNDS = 8


def background_set(
    env: Any, rollouts: Rollouts, n_states: int = N_STATES, n_backgrounds: int = N_BACKGROUNDS, seed: int = 0
) -> np.ndarray:
    """Observations of ``n_states`` samples of ``rollouts`` (drawn without replacement) behind ``n_backgrounds``
    video frames of ``env``'s split.

    :param env: an unwrapped DistractingDMC env of the rollouts' task and settings, with the split to draw from
    :param rollouts: where the states come from
    :param n_states: states to draw (all of them if there are fewer)
    :param n_backgrounds: backgrounds per state (>= 2)
    :param seed: seeds the choice of states and of video start frames
    :return: (n_states, n_backgrounds, 3k, H, W) uint8
    """
    if n_backgrounds < 2:
        raise ValueError(f"n_backgrounds={n_backgrounds}: the share of variance across backgrounds needs >= 2.")
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(len(rollouts), size=min(n_states, len(rollouts)), replace=False))
    span = int((rollouts.frame_steps[:, -1] - rollouts.frame_steps[:, 0]).max())
    backgrounds = sample_backgrounds(env, n_backgrounds, rng, span)
    return rerender(env, rollouts.subset(chosen), backgrounds)


def invariance_score(encoder: th.nn.Module, observations: np.ndarray) -> float:
    """Share of the latent variance explained by the background at a fixed state (0 = invariant).

    :param encoder: maps uint8 observations (B, C, H, W) to latents (B, L)
    :param observations: (n_states, n_backgrounds, C, H, W), e.g. from :func:`background_set`
    """
    if observations.ndim != 5 or observations.shape[1] < 2:
        raise ValueError(
            f"invariance_score needs observations (n_states, n_backgrounds >= 2, C, H, W), got {observations.shape}"
        )
    n_states, n_backgrounds = observations.shape[:2]
    z = encode(encoder, observations.reshape(-1, *observations.shape[2:]))
    return background_variance_share(z.reshape(n_states, n_backgrounds, -1))
