"""What the paper's pixel baselines (CURL, PAD) share on top of DrQ's backbone.

Both references are SAC from pixels with the same settings that DrQ does not have: a target encoder with its
own EMA rate (``encoder_tau``, 0.05, against the Q heads' ``tau``, 0.01), a temperature with its own learning
rate (1e-4), one augmented copy per observation and next observation, and a random crop from frames rendered
larger (100x100 to 84x84) where DrQ shifts 84x84 frames. :class:`BaselineDrQ` adds those as named options to
:class:`~sb3_dsr.drq.drq.DrQ` (whose update pieces read them: ``augment``, ``_update_target_if_due``); everything
else (encoder, policy layout, precision, frame-once buffer, logging, persistence) is DrQ's.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import polyak_update

from sb3_dsr.augmentations import center_crop, crop_shape
from sb3_dsr.drq.drq import DrQ
from sb3_dsr.drq.policies import CnnPolicy, DrQPolicy, PixelEncoder

__all__ = ["AUGMENTATIONS", "BaselineDrQ", "CenterCropEncoder"]

#: "shift": DrQ's random shift of the frames as rendered; "crop": CURL's and PAD's random crop of larger frames.
AUGMENTATIONS = ("shift", "crop")


class CenterCropEncoder(PixelEncoder):
    """:class:`~sb3_dsr.drq.policies.PixelEncoder` on ``crop_size`` windows: larger frames (what the environment
    renders, and what ``predict`` receives) are centre-cropped first, frames of the crop's size (the random
    crops of training) pass unchanged. This is how CURL and PAD act on 100x100 renders with an 84x84 encoder.

    :param observation_space: channel-first image space of the rendered frames (C, H, W).
    :param features_dim: latent size.
    :param crop_size: the side (or (height, width)) of the window the convolutions see.
    :param encoder_kwargs: the other :class:`~sb3_dsr.drq.policies.PixelEncoder` arguments.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        features_dim: int = 50,
        crop_size: int | tuple[int, int] = 84,
        **encoder_kwargs: Any,
    ) -> None:
        n_channels = observation_space.shape[0]
        height, width = crop_shape(crop_size)
        cropped = spaces.Box(0, 255, (n_channels, height, width), dtype=observation_space.dtype)
        super().__init__(cropped, features_dim, **encoder_kwargs)
        self.crop_size = (height, width)

    def feature_map(self, observations: th.Tensor, n_layers: int | None = None) -> th.Tensor:
        return super().feature_map(center_crop(observations, self.crop_size), n_layers)


class BaselineDrQ(DrQ):
    """
    DrQ's backbone with the settings that CURL (https://arxiv.org/abs/2004.04136) and PAD
    (https://arxiv.org/abs/2007.04309) use and DrQ does not; not an algorithm of its own (see
    :class:`~sb3_dsr.curl.curl.CURL` and :class:`~sb3_dsr.pad.pad.PAD`).

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`).
    :param env: the environment (stacked uint8 frames, channel-first) or its Gymnasium ID.
    :param learning_rate: Adam learning rate of actor and critic (with encoder).
    :param buffer_size: replay capacity in transitions.
    :param learning_starts: random-action steps before learning.
    :param batch_size: minibatch size.
    :param tau: EMA rate of the target Q heads.
    :param gamma: discount factor.
    :param train_freq: update the model every ``train_freq`` steps.
    :param gradient_steps: gradient steps per rollout (-1: as many as environment steps).
    :param action_noise: optional action noise.
    :param replay_buffer_class: defaults to :class:`~sb3_dsr.buffers.SequenceReplayBuffer`.
    :param replay_buffer_kwargs: keyword arguments of the replay buffer.
    :param ent_coef: entropy coefficient; "auto_0.1" learns it from the initial temperature 0.1.
    :param target_update_interval: gradient steps between target updates.
    :param actor_update_interval: gradient steps between actor and temperature updates.
    :param target_entropy: target entropy of the temperature loss ("auto": -dim(A)).
    :param n_target_augs: augmented copies of the next observation averaged in the critic target.
    :param n_q_augs: augmented copies of the observation in the critic loss.
    :param augmentation_pad: random-shift padding in pixels (``augmentation="shift"``; 0 disables it).
    :param ent_coef_betas: Adam betas of the temperature optimiser.
    :param encoder_tau: EMA rate of the target encoder (CURL's key encoder); None uses ``tau`` for the whole
        target critic, as DrQ does.
    :param ent_coef_lr: learning rate of the temperature; None follows ``learning_rate`` (and its schedule),
        as DrQ does.
    :param augmentation: "shift" (DrQ's random shift by up to ``augmentation_pad`` pixels of the frames as
        rendered) or "crop" (the references' random ``crop_size`` window of frames rendered larger, e.g.
        DistractingDMC ``size=100``; the policy then acts on the centre window, :class:`CenterCropEncoder`).
    :param crop_size: the window of ``augmentation="crop"``, one side or (height, width).
    :param optimize_memory_usage: SAC's argument, accepted at its default (see :class:`~sb3_dsr.drq.drq.DrQ`).
    :param n_steps: SAC's n-step returns: only 1.
    :param use_sde: SAC's gSDE switch: only False.
    :param sde_sample_freq: a gSDE option: only -1.
    :param use_sde_at_warmup: a gSDE option: only False.
    :param stats_window_size: window for the rollout statistics.
    :param tensorboard_log: TensorBoard log directory.
    :param policy_kwargs: policy arguments (see :class:`~sb3_dsr.drq.drq.DrQ`).
    :param verbose: verbosity level.
    :param seed: random seed.
    :param device: "auto", "cpu" or "cuda".
    :param _init_setup_model: build the networks at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"CnnPolicy": CnnPolicy, "DrQPolicy": DrQPolicy}
    #: Policy arguments in which the references differ from DrQ's defaults (the user's policy_kwargs win).
    default_policy_kwargs: ClassVar[dict[str, Any]] = {}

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
        name = type(self).__name__
        if augmentation not in AUGMENTATIONS:
            raise ValueError(f"{name}: unknown augmentation {augmentation!r}: choose one of {AUGMENTATIONS}")
        if encoder_tau is not None and not 0.0 <= encoder_tau <= 1.0:
            raise ValueError(f"{name}: encoder_tau must be in [0, 1] (or None to use tau), got {encoder_tau}")
        if ent_coef_lr is not None and ent_coef_lr <= 0:
            raise ValueError(f"{name}: ent_coef_lr must be > 0 (or None to follow learning_rate), got {ent_coef_lr}")
        self.encoder_tau = encoder_tau
        self.ent_coef_lr = ent_coef_lr
        self.augmentation = augmentation
        self.crop_size = crop_shape(crop_size)
        self.policy_kwargs = {**self.default_policy_kwargs, **self.policy_kwargs}
        if augmentation == "crop":
            self._use_center_crop_encoder()
        if _init_setup_model:
            self._setup_model()

    def _use_center_crop_encoder(self) -> None:
        """With ``augmentation="crop"`` the encoder sees ``crop_size`` windows: :class:`CenterCropEncoder`."""
        encoder_class = self.policy_kwargs.get("encoder_class", PixelEncoder)
        if not issubclass(encoder_class, PixelEncoder):
            raise ValueError(
                f"{type(self).__name__}: augmentation='crop' needs a PixelEncoder (subclass) to centre-crop the "
                f"frames it acts on, got encoder_class={encoder_class.__name__}. Use augmentation='shift' with a "
                "custom encoder."
            )
        if not issubclass(encoder_class, CenterCropEncoder):
            encoder_class = CenterCropEncoder
        encoder_kwargs = {**(self.policy_kwargs.get("encoder_kwargs") or {}), "crop_size": self.crop_size}
        self.policy_kwargs = {**self.policy_kwargs, "encoder_class": encoder_class, "encoder_kwargs": encoder_kwargs}

    def _setup_model(self) -> None:
        if self.augmentation == "crop":
            height, width = self.observation_space.shape[-2:]
            if height < self.crop_size[0] or width < self.crop_size[1]:
                raise ValueError(
                    f"{type(self).__name__}: augmentation='crop' cuts {self.crop_size[0]}x{self.crop_size[1]} "
                    f"windows, but the frames are {height}x{width}. Render them larger (the references render "
                    "100x100 for 84x84 crops, e.g. DistractingDMC size=100) or use augmentation='shift'."
                )
        super()._setup_model()
        if self.ent_coef_lr is not None and self.ent_coef_optimizer is not None:
            for group in self.ent_coef_optimizer.param_groups:
                group["lr"] = self.ent_coef_lr

    def _optimizers(self) -> list[th.optim.Optimizer]:
        optimizers = super()._optimizers()
        if self.ent_coef_lr is not None and self.ent_coef_optimizer is not None:
            optimizers.remove(self.ent_coef_optimizer)  # a fixed temperature lr is kept out of the schedule
        return optimizers

    def _copy_batch_norm_stats_if_due(self) -> None:
        """On target-update steps, copy the BatchNorm running statistics again after the auxiliary update, whose
        encoder pass (after the target update, in the references' order) moved the critic's: the target then
        holds the statistics of the finished step, as SAC's does."""
        if self._is_due(self.target_update_interval):
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
