"""CURL: SAC from pixels with a contrastive auxiliary loss on the critic's encoder, on DrQ's backbone."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.type_aliases import GymEnv, ReplayBufferSamples

from sb3_dsr.common.baseline import BaselineDrQ
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.curl.contrastive import BilinearSimilarity, info_nce_loss
from sb3_dsr.drq.drq import step
from sb3_dsr.drq.policies import DrQPolicy

__all__ = ["CURL"]


class CURL(BaselineDrQ):
    """
    CURL: Contrastive Unsupervised Representations for Reinforcement Learning (Srinivas, Laskin and Abbeel, 2020),
    the "CURL" baseline of DSR's Tables 1 and 2. Paper: https://arxiv.org/abs/2004.04136 ; code:
    https://github.com/MishaLaskin/curl (``curl_sac.py``; docs/baselines.md maps it here).

    SAC from pixels on DrQ's backbone plus CURL's InfoNCE loss, every ``contrastive_update_interval`` gradient steps
    after the SAC updates: a learned bilinear ``W`` scores the critic encoder's queries (of the critic's augmented
    observations, the anchors) against the keys of the target critic's encoder (of fresh augmentations).

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`).
    :param env: the environment (stacked uint8 frames, channel-first) or its Gymnasium ID.
    :param contrastive_update_interval: gradient steps between contrastive updates (CURL's cpc_update_freq: 1).
    :param contrastive_lr: Adam learning rate of ``W`` and of the encoder in the contrastive update (CURL's
        encoder_lr: 1e-3); fixed, not scheduled.
    :param contrastive_encoder_steps: how many Adam optimisers step the encoder on the contrastive gradient: 2 as
        in CURL's code (its ``cpc_optimizer`` holds ``W`` and the encoder, its ``encoder_optimizer`` the encoder
        again, both stepped after one backward), 1 for a single optimiser over ``W`` and the encoder.
    :param _init_setup_model: build the networks at construction.
    :param kwargs: the backbone's arguments (:class:`~sb3_dsr.common.baseline.BaselineDrQ`,
        :class:`~sb3_dsr.drq.drq.DrQ`), at CURL's values (docs/baselines.md); ``batch_size`` is also the number of
        keys each query is contrasted with.
    """

    default_policy_kwargs: ClassVar[dict[str, Any]] = {"log_std_bounds": (-10.0, 2.0)}
    similarity: BilinearSimilarity
    contrastive_optimizer: th.optim.Optimizer
    contrastive_encoder_optimizer: th.optim.Optimizer | None

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        *,
        contrastive_update_interval: int = 1,
        contrastive_lr: float = 1e-3,
        contrastive_encoder_steps: int = 2,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(policy, env, **kwargs, _init_setup_model=False)
        if contrastive_update_interval < 1:
            raise ValueError(f"CURL: contrastive_update_interval must be >= 1, got {contrastive_update_interval}")
        if contrastive_encoder_steps not in (1, 2):
            raise ValueError(
                f"CURL: contrastive_encoder_steps must be 1 (one optimiser over W and the encoder) or 2 (CURL's "
                f"code: a second optimiser steps the encoder again), got {contrastive_encoder_steps}"
            )
        if contrastive_lr <= 0:
            raise ValueError(f"CURL: contrastive_lr must be > 0, got {contrastive_lr}")
        self.contrastive_update_interval = contrastive_update_interval
        self.contrastive_lr, self.contrastive_encoder_steps = contrastive_lr, contrastive_encoder_steps
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self.similarity = BilinearSimilarity(self.policy.features_dim).to(self.device)
        encoder_parameters = list(self.policy.encoder.parameters())
        make_optimizer = self.policy.optimizer_class
        self.contrastive_optimizer = make_optimizer(
            [*self.similarity.parameters(), *encoder_parameters], lr=self.contrastive_lr, **self.policy.optimizer_kwargs
        )
        self.contrastive_encoder_optimizer = None
        if self.contrastive_encoder_steps == 2:
            self.contrastive_encoder_optimizer = make_optimizer(
                encoder_parameters, lr=self.contrastive_lr, **self.policy.optimizer_kwargs
            )

    @property
    def query_encoder(self) -> th.nn.Module:
        """The encoder the contrastive loss trains: the critic's."""
        return self.policy.encoder

    @property
    def key_encoder(self) -> th.nn.Module:
        """The momentum encoder that encodes the keys: the target critic's, an EMA of the query encoder."""
        return self.critic_target.encoder

    def contrastive_logits(self, anchors: th.Tensor, positives: th.Tensor) -> th.Tensor:
        """(B, B) logits of the anchors' queries (with gradient into the encoder) against the positives' keys."""
        queries = self.query_encoder(anchors)
        with th.no_grad():
            keys = self.key_encoder(positives)
        return self.similarity(queries, keys)

    def _update(self, data: ReplayBufferSamples, stats: TrainStats) -> None:
        """One CURL gradient step (CURL's ``update``): DrQ's SAC update, then the contrastive update when due on the
        critic's augmented observations (anchors) and fresh augmentations of them (positives)."""
        obs_aug = self.augment(data.observations, self.n_q_augs)  # (M*B, C, h, w); the first copy is the anchor
        next_obs_aug = self.augment(data.next_observations, self.n_target_augs)
        self._sac_update(obs_aug, next_obs_aug, data, stats)
        if self._is_due(self.contrastive_update_interval):
            batch = data.actions.shape[0]
            self._contrastive_step(obs_aug[:batch], self.augment(data.observations, 1), stats)
        self._copy_batch_norm_stats_if_due()

    def _contrastive_step(self, anchors: th.Tensor, positives: th.Tensor, stats: TrainStats) -> None:
        """One InfoNCE update of ``W`` and the query encoder (CURL's ``update_cpc``)."""
        logits = self.contrastive_logits(anchors, positives)
        loss = info_nce_loss(logits)
        optimizers = [self.contrastive_optimizer]
        if self.contrastive_encoder_optimizer is not None:
            optimizers.append(self.contrastive_encoder_optimizer)
        step(loss, *optimizers)
        accuracy = (logits.detach().argmax(dim=1) == th.arange(logits.shape[0], device=logits.device)).float()
        stats.add(self._n_updates, curl_loss=loss, curl_accuracy=accuracy.mean())

    # --- persistence ---
    def _excluded_save_params(self) -> list[str]:
        excluded = ["similarity", "contrastive_optimizer", "contrastive_encoder_optimizer"]
        return [*super()._excluded_save_params(), *excluded]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        state_dicts = [*state_dicts, "similarity", "contrastive_optimizer"]
        if self.contrastive_encoder_steps == 2:
            state_dicts.append("contrastive_encoder_optimizer")
        return state_dicts, variables
