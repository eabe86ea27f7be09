"""CURL: SAC from pixels with a contrastive auxiliary loss on the critic's encoder, on DrQ's backbone."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_dsr.common.baseline import BaselineDrQ
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.curl.contrastive import BilinearSimilarity, info_nce_loss
from sb3_dsr.drq.drq import step
from sb3_dsr.drq.policies import CnnPolicy, DrQPolicy

__all__ = ["CURL"]


class CURL(BaselineDrQ):
    """
    CURL: Contrastive Unsupervised Representations for Reinforcement Learning (Srinivas, Laskin and Abbeel, 2020).
    Paper: https://arxiv.org/abs/2004.04136 ; code: https://github.com/MishaLaskin/curl (``curl_sac.py``).
    It is the "CURL" baseline of DSR's Tables 1 and 2 (https://arxiv.org/abs/2405.19736).

    SAC from pixels on DrQ's backbone (:class:`~sb3_dsr.drq.drq.DrQ`: the critic owns the encoder, the actor reads
    its latent with gradients stopped, an EMA target critic) plus CURL's contrastive loss: the critic's encoder is
    the query encoder, the target critic's encoder (an EMA of it at rate ``encoder_tau``) is the key encoder, a
    learned bilinear ``W`` scores every query against every key of the minibatch, and InfoNCE pulls together two
    augmentations of the same observation (the anchor, which is the critic's augmented observation, and a fresh
    one, the positive) and pushes apart the others. The encoder is trained by the critic loss and the contrastive
    loss, the actor never trains it.

    Each gradient step runs CURL's schedule: the critic update, the actor and temperature update every
    ``actor_update_interval`` steps, the target update every ``target_update_interval`` steps (Q heads by
    ``tau``, encoder by ``encoder_tau``), then the contrastive update every ``contrastive_update_interval`` steps
    on freshly encoded anchors. The defaults are CURL's DMControl settings (docs/baselines.md lists them with
    their sources).

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`).
    :param env: the environment (stacked uint8 frames, channel-first) or its Gymnasium ID.
    :param learning_rate: Adam learning rate of actor and critic (with encoder) (CURL: 1e-3; 2e-4 on cheetah-run).
    :param buffer_size: replay capacity in transitions (CURL: 100,000).
    :param learning_starts: random-action steps before learning (CURL: 1000).
    :param batch_size: minibatch size, also the number of keys each query is contrasted with (CURL's run
        script and README: 128).
    :param tau: EMA rate of the target Q heads (CURL: 0.01).
    :param gamma: discount factor (CURL: 0.99).
    :param train_freq: update the model every ``train_freq`` steps.
    :param gradient_steps: gradient steps per rollout (-1: as many as environment steps).
    :param action_noise: optional action noise (SAC does not need it).
    :param replay_buffer_class: defaults to :class:`~sb3_dsr.buffers.SequenceReplayBuffer` (each frame stored once).
    :param replay_buffer_kwargs: keyword arguments of the replay buffer.
    :param ent_coef: entropy coefficient; "auto_0.1" learns it from the initial temperature 0.1 (CURL).
    :param target_update_interval: gradient steps between target updates (CURL: 2).
    :param actor_update_interval: gradient steps between actor and temperature updates (CURL: 2).
    :param target_entropy: target entropy of the temperature loss ("auto": -dim(A), CURL's).
    :param n_target_augs: augmented copies of the next observation in the critic target (CURL: 1).
    :param n_q_augs: augmented copies of the observation in the critic loss (CURL: 1); the first is the anchor.
    :param augmentation_pad: random-shift padding in pixels with ``augmentation="shift"``.
    :param ent_coef_betas: Adam betas of the temperature optimiser (CURL: (0.5, 0.999)).
    :param encoder_tau: EMA rate of the key (target) encoder (CURL: 0.05); None uses ``tau``.
    :param ent_coef_lr: learning rate of the temperature (CURL: 1e-4); None follows ``learning_rate``.
    :param augmentation: "shift" (default: DrQ's random shift of the 84x84 frames, the augmentation of every
        algorithm of this package) or "crop" (CURL's random ``crop_size`` window of frames rendered larger,
        100x100 in CURL; the policy acts on the centre window).
    :param crop_size: the window of ``augmentation="crop"`` (CURL: 84).
    :param contrastive_update_interval: gradient steps between contrastive updates (CURL's cpc_update_freq: 1).
    :param contrastive_lr: Adam learning rate of ``W`` and of the encoder in the contrastive update (CURL's
        encoder_lr: 1e-3); fixed, not scheduled.
    :param contrastive_encoder_steps: how many Adam optimisers step the encoder on the contrastive gradient:
        2 as in CURL's code (its ``cpc_optimizer`` holds ``W`` and the encoder, its ``encoder_optimizer`` the
        encoder again, and both step after one backward), 1 for a single optimiser over ``W`` and the encoder.
    :param optimize_memory_usage: SAC's argument, accepted at its default (see :class:`~sb3_dsr.drq.drq.DrQ`).
    :param n_steps: SAC's n-step returns: only 1.
    :param use_sde: SAC's gSDE switch: only False.
    :param sde_sample_freq: a gSDE option: only -1.
    :param use_sde_at_warmup: a gSDE option: only False.
    :param stats_window_size: window for the rollout statistics.
    :param tensorboard_log: TensorBoard log directory.
    :param policy_kwargs: policy arguments (see :class:`~sb3_dsr.drq.drq.DrQ`); CURL's defaults here:
        ``log_std_bounds=(-10, 2)``, ``features_dim=50``, ``net_arch=[1024, 1024]``.
    :param verbose: verbosity level.
    :param seed: random seed.
    :param device: "auto", "cpu" or "cuda".
    :param _init_setup_model: build the networks at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy, "DrQPolicy": DrQPolicy}
    default_policy_kwargs: ClassVar[dict[str, Any]] = {"log_std_bounds": (-10.0, 2.0)}
    similarity: BilinearSimilarity
    contrastive_optimizer: th.optim.Optimizer
    contrastive_encoder_optimizer: th.optim.Optimizer | None

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 100_000,
        learning_starts: int = 1000,
        batch_size: int = 128,
        tau: float = 0.01,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        ent_coef: str | float = "auto_0.1",
        target_update_interval: int = 2,
        actor_update_interval: int = 2,
        target_entropy: str | float = "auto",
        n_target_augs: int = 1,
        n_q_augs: int = 1,
        augmentation_pad: int = 4,
        ent_coef_betas: tuple[float, float] = (0.5, 0.999),
        encoder_tau: float | None = 0.05,
        ent_coef_lr: float | None = 1e-4,
        augmentation: str = "shift",
        crop_size: int | tuple[int, int] = 84,
        contrastive_update_interval: int = 1,
        contrastive_lr: float = 1e-3,
        contrastive_encoder_steps: int = 2,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            actor_update_interval=actor_update_interval,
            target_entropy=target_entropy,
            n_target_augs=n_target_augs,
            n_q_augs=n_q_augs,
            augmentation_pad=augmentation_pad,
            ent_coef_betas=ent_coef_betas,
            encoder_tau=encoder_tau,
            ent_coef_lr=ent_coef_lr,
            augmentation=augmentation,
            crop_size=crop_size,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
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
        self.contrastive_lr = contrastive_lr
        self.contrastive_encoder_steps = contrastive_encoder_steps
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self.similarity = BilinearSimilarity(self.policy.features_dim).to(self.device)
        encoder_parameters = list(self.policy.encoder.parameters())
        make_optimizer = self.policy.optimizer_class
        self.contrastive_optimizer = make_optimizer(
            [*self.similarity.parameters(), *encoder_parameters],
            lr=self.contrastive_lr,
            **self.policy.optimizer_kwargs,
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

    def _update(
        self,
        observations: th.Tensor,
        actions: th.Tensor,
        next_observations: th.Tensor,
        rewards: th.Tensor,
        dones: th.Tensor,
        stats: TrainStats,
    ) -> None:
        """One CURL gradient step (CURL's ``update``): DrQ's SAC update, then the contrastive update when due on the
        critic's augmented observations (anchors) and fresh augmentations of them (positives)."""
        obs_aug = self.augment(observations, self.n_q_augs)  # (M*B, C, h, w); the first copy is the anchor
        next_obs_aug = self.augment(next_observations, self.n_target_augs)
        self._sac_update(obs_aug, actions, next_obs_aug, rewards, dones, stats)
        if self._is_due(self.contrastive_update_interval):
            batch = actions.shape[0]
            self._contrastive_step(obs_aug[:batch], self.augment(observations, 1), stats)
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
        return [
            *super()._excluded_save_params(),
            "similarity",
            "contrastive_optimizer",
            "contrastive_encoder_optimizer",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        state_dicts = [*state_dicts, "similarity", "contrastive_optimizer"]
        if self.contrastive_encoder_steps == 2:
            state_dicts.append("contrastive_encoder_optimizer")
        return state_dicts, variables
