"""CURL's contrastive objective: a learned bilinear similarity and InfoNCE over the batch."""

from __future__ import annotations

import torch as th
from torch import nn
from torch.nn import functional as F

__all__ = ["BilinearSimilarity", "info_nce_loss"]


class BilinearSimilarity(nn.Module):
    """CURL's similarity ``sim(q, k) = q^T W k`` with a learned (L, L) matrix ``W``, initially uniform in [0, 1)
    (``torch.rand``, as the authors' code)."""

    def __init__(self, latent_dim: int) -> None:
        super().__init__()
        self.W = nn.Parameter(th.rand(latent_dim, latent_dim))

    def forward(self, queries: th.Tensor, keys: th.Tensor) -> th.Tensor:
        """Logits (B, B): ``logits[i, j] = q_i^T W k_j`` of (B, L) queries and keys, minus the row maximum (which
        leaves the softmax unchanged and keeps ``exp`` in range). The positive of query ``i`` is key ``i``."""
        logits = queries.float() @ (self.W @ keys.float().T)  # (B, B)
        return logits - logits.max(dim=1, keepdim=True).values


def info_nce_loss(logits: th.Tensor) -> th.Tensor:
    """InfoNCE of (B, B) logits whose diagonal holds the positive pairs: the mean over rows of the cross-entropy
    with labels ``0..B-1`` (CURL's loss)."""
    labels = th.arange(logits.shape[0], device=logits.device)
    return F.cross_entropy(logits, labels)
