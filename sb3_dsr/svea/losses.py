"""SVEA's critic loss as a pure function of Q-values and targets."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch as th

from sb3_dsr.drq.drq import q_regression_loss

__all__ = ["SVEACriticLoss", "svea_critic_loss"]


class SVEACriticLoss(NamedTuple):
    """The weighted objective and its two unweighted terms (what ``train/`` logs)."""

    total: th.Tensor
    shifted: th.Tensor
    strong: th.Tensor


def svea_critic_loss(
    q_shifted: Sequence[th.Tensor], q_strong: Sequence[th.Tensor], target_q: th.Tensor, alpha: float, beta: float
) -> SVEACriticLoss:
    """SVEA's objective (the paper's L_Q^SVEA): ``alpha * L_Q(s, q_tgt) + beta * L_Q(s_aug, q_tgt)``, one (B, 1)
    target from the shifted next observations for both terms; ``q_shifted`` and ``q_strong`` hold one (M*B, 1)
    tensor per Q head. When ``alpha == beta`` DMC-GB computes ``(alpha + beta) * L_Q`` over both streams
    concatenated, which is equal (the mean over 2B rows is half the sum of the two means).
    """
    shifted = q_regression_loss(q_shifted, target_q)
    strong = q_regression_loss(q_strong, target_q)
    return SVEACriticLoss(alpha * shifted + beta * strong, shifted, strong)
