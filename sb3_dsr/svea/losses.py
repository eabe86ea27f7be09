"""SVEA's critic loss as a pure function of Q-values and targets."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch as th

from sb3_dsr.drq.drq import q_regression_loss

__all__ = ["SVEACriticLoss", "q_regression_loss", "svea_critic_loss"]


class SVEACriticLoss(NamedTuple):
    """The weighted objective and its two unweighted terms (what ``train/`` logs)."""

    total: th.Tensor
    shifted: th.Tensor
    strong: th.Tensor


def svea_critic_loss(
    q_shifted: Sequence[th.Tensor],
    q_strong: Sequence[th.Tensor],
    target_q: th.Tensor,
    alpha: float,
    beta: float,
) -> SVEACriticLoss:
    """SVEA's objective (Hansen, Su and Wang 2021, the paper's L_Q^SVEA):
    ``alpha * L_Q(s, q_tgt) + beta * L_Q(s_aug, q_tgt)``, one target for both terms.

    DMC-GB's code computes it as written when ``alpha != beta`` and, when ``alpha == beta``, as
    ``(alpha + beta) * L_Q`` over the batch of both streams concatenated; the two are equal (the mean over 2B
    rows is half the sum of the two means), so one function serves both.

    :param q_shifted: one (M*B, 1) tensor per Q head, on the (randomly shifted) observations s.
    :param q_strong: the same on the strongly augmented copies s_aug of those observations.
    :param target_q: (B, 1) soft Bellman targets, computed from the shifted next observations only.
    :param alpha: weight of the shifted stream (DMC-GB: 0.5).
    :param beta: weight of the strongly augmented stream (DMC-GB: 0.5).
    """
    shifted = q_regression_loss(q_shifted, target_q)
    strong = q_regression_loss(q_strong, target_q)
    return SVEACriticLoss(alpha * shifted + beta * strong, shifted, strong)
