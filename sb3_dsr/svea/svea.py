"""SVEA: Q-learning on the shifted and on a strongly augmented copy of each observation, the target from the
shifted observations only, on DrQ's backbone."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.type_aliases import GymEnv, ReplayBufferSamples

from sb3_dsr.common.baseline import BaselineDrQ
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.drq.drq import step
from sb3_dsr.drq.policies import DrQPolicy
from sb3_dsr.svea.augmentations import StrongAugmentation, make_strong_augmentation
from sb3_dsr.svea.losses import svea_critic_loss

__all__ = ["SVEA"]


class SVEA(BaselineDrQ):
    """
    SVEA: Stabilized Q-Value Estimation under Augmentation (Hansen, Su and Wang, "Stabilizing Deep Q-Learning
    with ConvNets and Vision Transformers under Data Augmentation", NeurIPS 2021), the strong generalisation
    baseline of the DMControl Generalization Benchmark (not a baseline of the DSR paper). Paper:
    https://arxiv.org/abs/2107.00644 ; code: https://github.com/nicklashansen/dmcontrol-generalization-benchmark
    (``src/algorithms/svea.py``; docs/baselines.md maps it here).

    SAC from pixels on DrQ's backbone whose critic regresses the shifted observation s and a strongly augmented
    copy s_aug = tau(s) onto one target from the shifted next observations only, in one encoder pass
    (:func:`~sb3_dsr.svea.losses.svea_critic_loss`); the actor and the temperature learn on s.

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`).
    :param env: the environment (stacked uint8 RGB frames, channel-first) or its Gymnasium ID.
    :param svea_alpha: alpha, the weight of the shifted stream in the critic loss (DMC-GB: 0.5).
    :param svea_beta: beta, the weight of the strongly augmented stream (DMC-GB: 0.5).
    :param strong_augmentation: "conv" (default: a random 3x3 convolution per image, DMC-GB's SVEA), "overlay"
        (a 50/50 blend with a frame of natural video: :class:`~sb3_dsr.svea.augmentations.FootageOverlay`), or a
        callable mapping a (B, C, H, W) uint8 batch to one of the same shape and dtype.
    :param strong_augmentation_kwargs: options of the named augmentation: for "overlay" ``alpha`` (0.5),
        ``split`` ("train"), ``davis_dir``, ``num_videos``, ``video_set``, ``source``; for "conv" ``frame_channels``.
    :param _init_setup_model: build the networks at construction.
    :param kwargs: the backbone's arguments (:class:`~sb3_dsr.common.baseline.BaselineDrQ`,
        :class:`~sb3_dsr.drq.drq.DrQ`), at DMC-GB's SVEA values (docs/baselines.md), ``features_dim=100``.
    """

    default_policy_kwargs: ClassVar[dict[str, Any]] = {"log_std_bounds": (-10.0, 2.0), "features_dim": 100}

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        *,
        svea_alpha: float = 0.5,
        svea_beta: float = 0.5,
        strong_augmentation: str | StrongAugmentation = "conv",
        strong_augmentation_kwargs: dict[str, Any] | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(policy, env, **kwargs, _init_setup_model=False)
        if svea_alpha < 0 or svea_beta < 0 or svea_alpha + svea_beta == 0:
            raise ValueError(
                f"SVEA: svea_alpha and svea_beta must be >= 0 and not both 0, got {svea_alpha} and {svea_beta} "
                "(DMC-GB: 0.5 and 0.5)"
            )
        self.svea_alpha, self.svea_beta = float(svea_alpha), float(svea_beta)
        self.strong_augmentation = strong_augmentation
        self.strong_augmentation_kwargs = dict(strong_augmentation_kwargs or {})
        self._strong_augment = make_strong_augmentation(strong_augmentation, self.strong_augmentation_kwargs)
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        # Built again here so that a loaded model has the augmentation its saved settings name.
        self._strong_augment = make_strong_augmentation(self.strong_augmentation, self.strong_augmentation_kwargs)

    def strong_augment(self, observations: th.Tensor) -> th.Tensor:
        """s_aug = tau(s): the strong augmentation of (N, C, h, w) uint8 images, without gradient."""
        with th.no_grad():
            augmented = self._strong_augment(observations)
        if augmented.shape != observations.shape or augmented.dtype != observations.dtype:
            raise ValueError(
                f"SVEA: the strong augmentation {self._strong_augment!r} turned a {tuple(observations.shape)} "
                f"{observations.dtype} batch into {tuple(augmented.shape)} {augmented.dtype}: it must keep the "
                "shape and the dtype (uint8 pixels in [0, 255])"
            )
        return augmented

    def _update(self, data: ReplayBufferSamples, stats: TrainStats) -> None:
        """One SVEA gradient step (DMC-GB's ``SVEA.update``): the critic on the shifted and the strongly augmented
        observations against one target from the shifted next observations, then actor and target when due."""
        batch, half = data.actions.shape[0], self.n_q_augs * data.actions.shape[0]
        obs_shifted = self.augment(data.observations, self.n_q_augs)  # (M*B, C, h, w): s, the first copy for the actor
        obs_strong = self.strong_augment(obs_shifted)  # (M*B, C, h, w): s_aug = tau(s)
        # The target reads the shifted next observations only; the strong augmentation never reaches it.
        next_obs_shifted = self.augment(data.next_observations, self.n_target_augs)  # (K*B, C, h, w)
        ent_coef = self._current_ent_coef()
        latent = self.policy.encoder(th.cat([obs_shifted, obs_strong]))  # (2*M*B, L): both streams in one pass
        next_latent, next_target_latent = self._encode_next(next_obs_shifted)
        target_q = self._target_q(next_latent, next_target_latent, data.rewards, data.dones, ent_coef)
        q_values = self.critic.q_values(latent, data.actions.repeat(2 * self.n_q_augs, 1))  # each (2*M*B, 1)
        loss = svea_critic_loss(
            [q[:half] for q in q_values], [q[half:] for q in q_values], target_q, self.svea_alpha, self.svea_beta
        )
        step(loss.total, self.critic.optimizer)
        stats.add(self._n_updates, critic_loss=loss.total, ent_coef=ent_coef)
        if self._is_due(self.actor_update_interval):
            self._actor_and_temperature_step(latent[:batch].detach(), ent_coef, stats)
        self._update_target_if_due()
        stats.add(self._n_updates, critic_loss_shifted=loss.shifted, critic_loss_strong=loss.strong)

    # --- persistence (SVEA adds no network and no optimiser: the backbone's _get_torch_save_params is complete) ---
    def _excluded_save_params(self) -> list[str]:
        # The augmentation is rebuilt from strong_augmentation and its kwargs (which are saved).
        return [*super()._excluded_save_params(), "_strong_augment"]
