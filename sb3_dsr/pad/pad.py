"""PAD: SAC from pixels with a self-supervised inverse-dynamics head on the encoder's shared convolutions, and
policy adaptation during deployment, on DrQ's backbone."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import GymEnv, ReplayBufferSamples
from torch import nn
from torch.nn import functional as F

from sb3_dsr.common.baseline import BaselineDrQ
from sb3_dsr.common.checks import TrainStats
from sb3_dsr.drq.drq import step
from sb3_dsr.drq.policies import DrQPolicy, PixelEncoder
from sb3_dsr.pad.adaptation import AdaptationEvalMixin, PolicyAdapter, check_adaptation_kwargs
from sb3_dsr.pad.heads import InverseDynamicsHead

__all__ = ["PAD"]


class PAD(BaselineDrQ):
    """
    PAD: Self-Supervised Policy Adaptation during Deployment (Hansen et al., ICLR 2021), its inverse-dynamics
    variant and the "PAD" baseline of DSR's Tables 1 and 2. Paper: https://arxiv.org/abs/2007.04309 ; code:
    https://github.com/nicklashansen/policy-adaptation-during-deployment (docs/baselines.md maps it here).

    SAC from pixels on DrQ's backbone plus PAD's self-supervised (SS) branch: an inverse-dynamics head
    (:class:`~sb3_dsr.pad.heads.InverseDynamicsHead`) on the critic encoder's first ``ss_shared_layers``
    convolutions (a custom encoder is shared whole) predicts a_t from o_t and o_{t+1}; every ``ss_update_interval``
    gradient steps, after the SAC updates, its MSE trains them. :meth:`adapting` and :meth:`adapter` adapt copies of
    the shared layers during deployment (:mod:`sb3_dsr.pad.adaptation`); a plain ``predict`` does not.

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`).
    :param env: the environment (stacked uint8 frames, channel-first) or its Gymnasium ID.
    :param ss_update_interval: gradient steps between SS updates (PAD's ss_update_freq: 2).
    :param ss_lr: Adam learning rate of the inverse-dynamics MLP (PAD: 1e-3).
    :param ss_encoder_lr: Adam learning rate of the shared convolutions and the SS branch's own layers (PAD: 1e-3).
    :param ss_shared_layers: how many of the encoder's convolutions the SS branch shares, from the first; the
        branch has its own copies of the others. None: all of them (PAD's default; PAD's scripts share 8 of 11).
    :param ss_net_arch: hidden layers of the inverse-dynamics MLP (PAD: two of 1024).
    :param adaptation_kwargs: the default options of :class:`~sb3_dsr.pad.adaptation.PolicyAdapter`; None: PAD's.
    :param _init_setup_model: build the networks at construction.
    :param kwargs: the backbone's arguments (:class:`~sb3_dsr.common.baseline.BaselineDrQ`,
        :class:`~sb3_dsr.drq.drq.DrQ`), at PAD's values (docs/baselines.md), ``features_dim=100``.
    """

    #: What an evaluation callback mixes in to adapt during deployment (the rl-zoo3 integration reads it).
    deployment_eval_mixin: ClassVar[type] = AdaptationEvalMixin
    default_policy_kwargs: ClassVar[dict[str, Any]] = {"log_std_bounds": (-10.0, 2.0), "features_dim": 100}
    ss_head: InverseDynamicsHead
    ss_optimizer: th.optim.Optimizer

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        *,
        ss_update_interval: int = 2,
        ss_lr: float = 1e-3,
        ss_encoder_lr: float = 1e-3,
        ss_shared_layers: int | None = None,
        ss_net_arch: list[int] | None = None,
        adaptation_kwargs: dict[str, Any] | None = None,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(policy, env, **kwargs, _init_setup_model=False)
        if ss_update_interval < 1:
            raise ValueError(f"PAD: ss_update_interval must be >= 1, got {ss_update_interval}")
        if ss_lr <= 0 or ss_encoder_lr <= 0:
            raise ValueError(f"PAD: ss_lr and ss_encoder_lr must be > 0, got {ss_lr} and {ss_encoder_lr}")
        if ss_shared_layers is not None and ss_shared_layers < 1:
            raise ValueError(f"PAD: ss_shared_layers must be >= 1 (or None for all), got {ss_shared_layers}")
        self.ss_update_interval, self.ss_shared_layers = ss_update_interval, ss_shared_layers
        self.ss_lr, self.ss_encoder_lr = ss_lr, ss_encoder_lr
        self.ss_net_arch = [1024, 1024] if ss_net_arch is None else list(ss_net_arch)
        check_adaptation_kwargs(dict(adaptation_kwargs or {}))
        self.adaptation_kwargs = dict(adaptation_kwargs or {})
        self._active_adapter: PolicyAdapter | None = None
        if _init_setup_model:
            self._setup_model()

    # --- the self-supervised branch ---
    def _setup_model(self) -> None:
        super()._setup_model()
        self._active_adapter = None
        encoder = self.policy.encoder
        action_dim = int(np.prod(self.action_space.shape))
        features_dim = self.policy.features_dim  # PAD: one encoder_feature_dim (100) for all its encoders
        if isinstance(encoder, PixelEncoder):
            n_convs = len(encoder.conv_layers)
            shared = n_convs if self.ss_shared_layers is None else self.ss_shared_layers
            if shared > n_convs:
                raise ValueError(
                    f"PAD: ss_shared_layers={shared}, but the encoder has {n_convs} convolutions: share at most "
                    f"{n_convs} (None shares all of them)"
                )
            self._n_shared = shared
            with th.no_grad():
                probe = th.zeros((1, *self.observation_space.shape), dtype=th.uint8, device=self.device)
                trunk_shape = tuple(encoder.feature_map(probe, shared).shape[1:])
            n_filters = encoder.conv_layers[-1].out_channels
            self.ss_head = InverseDynamicsHead(
                trunk_shape, action_dim, features_dim, self.ss_net_arch, n_convs - shared, n_filters
            )
        else:
            if self.ss_shared_layers is not None:
                raise ValueError(
                    f"PAD: ss_shared_layers={self.ss_shared_layers} names convolutions of a PixelEncoder, but the "
                    f"encoder is {type(encoder).__name__}, which is shared whole: leave ss_shared_layers=None"
                )
            self._n_shared = None
            self.ss_head = InverseDynamicsHead((self.policy.features_dim,), action_dim, features_dim, self.ss_net_arch)
        self.ss_head.to(self.device)
        self.ss_optimizer = self.policy.optimizer_class(
            self.ss_param_groups(encoder, self.ss_head), **self.policy.optimizer_kwargs
        )

    def shared_parameters(self, encoder: nn.Module) -> list[nn.Parameter]:
        """The parameters of ``encoder`` (the policy's, or an adapted copy's) that the SS branch shares."""
        if self._n_shared is None:
            return list(encoder.parameters())
        return [p for conv in encoder.conv_layers[: self._n_shared] for p in conv.parameters()]

    def ss_param_groups(self, encoder: nn.Module, head: InverseDynamicsHead) -> list[dict[str, Any]]:
        """The SS optimiser's parameter groups, in a fixed order (so an adapted copy's optimiser can load the
        trained one's state)."""
        return [
            {"params": [*self.shared_parameters(encoder), *head.branch_parameters()], "lr": self.ss_encoder_lr},
            {"params": list(head.inverse.parameters()), "lr": self.ss_lr},
        ]

    def ss_trunk(self, images: th.Tensor, encoder: nn.Module | None = None) -> th.Tensor:
        """The shared layers' activations of ``images``: (N, C', H', W'), or (N, L) for an encoder shared whole."""
        encoder = self.policy.encoder if encoder is None else encoder
        if self._n_shared is None:
            return encoder(images)
        return encoder.feature_map(images, self._n_shared)

    def predict_actions(
        self,
        observations: th.Tensor,
        next_observations: th.Tensor,
        encoder: nn.Module | None = None,
        head: InverseDynamicsHead | None = None,
    ) -> th.Tensor:
        """The inverse-dynamics head's actions (B, A) for (B, C, h, w) pairs (o_t, o_{t+1}), in one encoder pass."""
        head = self.ss_head if head is None else head
        return head(self.ss_trunk(th.cat([observations, next_observations]), encoder))

    def self_supervised_loss(
        self,
        observations: th.Tensor,
        next_observations: th.Tensor,
        actions: th.Tensor,
        encoder: nn.Module | None = None,
        head: InverseDynamicsHead | None = None,
    ) -> th.Tensor:
        """PAD's inverse-dynamics loss: the mean squared error of the predicted actions to ``actions`` (B, A),
        through ``encoder`` and ``head`` (the model's own by default, an adapted copy's in deployment)."""
        return F.mse_loss(self.predict_actions(observations, next_observations, encoder, head), actions)

    def _update(self, data: ReplayBufferSamples, stats: TrainStats) -> None:
        """One PAD gradient step (PAD's ``update``): DrQ's SAC update, then the self-supervised update when due."""
        obs_aug = self.augment(data.observations, self.n_q_augs)  # (M*B, C, h, w)
        next_obs_aug = self.augment(data.next_observations, self.n_target_augs)
        self._sac_update(obs_aug, next_obs_aug, data, stats)
        if self._is_due(self.ss_update_interval):
            batch = data.actions.shape[0]
            # The critic's augmented images, as PAD's update_inv reads the critic's crops.
            loss = self.self_supervised_loss(obs_aug[:batch], next_obs_aug[:batch], data.actions)
            step(loss, self.ss_optimizer)
            stats.add(self._n_updates, inverse_dynamics_loss=loss)
        self._copy_batch_norm_stats_if_due()

    # --- policy adaptation during deployment ---
    def adapter(self, **adaptation_kwargs: Any) -> PolicyAdapter:
        """A :class:`~sb3_dsr.pad.adaptation.PolicyAdapter` of this model (``adaptation_kwargs`` over the model's)."""
        return PolicyAdapter(self, **check_adaptation_kwargs({**self.adaptation_kwargs, **adaptation_kwargs}))

    def start_adapting(self, **adaptation_kwargs: Any) -> PolicyAdapter:
        """:meth:`adapting` without a ``with`` block (e.g. for a patched ``rl_zoo3.enjoy``): :meth:`predict` adapts
        through a new :meth:`adapter` until :meth:`stop_adapting`. Returns the adapter."""
        if self._active_adapter is not None:
            raise RuntimeError("PAD is already adapting: call stop_adapting() first (adaptations cannot be nested)")
        self._active_adapter = self.adapter(**adaptation_kwargs)
        return self._active_adapter

    def stop_adapting(self) -> PolicyAdapter | None:
        """:meth:`predict` no longer adapts; returns the adapter that did (None if none was active)."""
        adapter, self._active_adapter = self._active_adapter, None
        return adapter

    @contextlib.contextmanager
    def adapting(self, enabled: bool = True, **adaptation_kwargs: Any) -> Iterator[PolicyAdapter | None]:
        """Within the context, :meth:`predict` adapts (an :meth:`adapter`'s ``predict``), so that evaluators that
        call ``model.predict`` with ``episode_start`` run PAD's protocol. Yields the adapter (None if not enabled)."""
        if not enabled:
            yield None
            return
        adapter = self.start_adapting(**adaptation_kwargs)
        try:
            yield adapter
        finally:
            self.stop_adapting()

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """SB3's ``predict``; inside :meth:`adapting` it adapts the shared layers (see there)."""
        if self._active_adapter is not None:
            return self._active_adapter.predict(observation, state, episode_start, deterministic)
        return super().predict(observation, state, episode_start, deterministic)

    def _sample_action(self, *args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
        if self._active_adapter is not None:
            raise RuntimeError(
                "PAD: collecting training experience inside model.adapting(): the adaptation is for evaluation; "
                "leave the context before learn()"
            )
        return super()._sample_action(*args, **kwargs)

    # --- persistence ---
    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "ss_head", "ss_optimizer", "_active_adapter", "_n_shared"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "ss_head", "ss_optimizer"], variables
