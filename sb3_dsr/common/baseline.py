"""What the pixel baselines (CURL, PAD, SVEA) share on top of DrQ's backbone (docs/baselines.md): the settings
their references have and DrQ does not, as named options of :class:`~sb3_dsr.drq.drq.DrQ` (whose update pieces
read them: ``augment``, ``_update_target_if_due``); everything else is DrQ's."""

from __future__ import annotations

from typing import Any, ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import polyak_update

from sb3_dsr.augmentations import center_crop, crop_shape
from sb3_dsr.drq.drq import DrQ
from sb3_dsr.drq.policies import DrQPolicy, PixelEncoder

__all__ = ["AUGMENTATIONS", "BaselineDrQ", "CenterCropEncoder"]

#: "shift": DrQ's random shift of the frames as rendered; "crop": CURL's and PAD's random crop of larger frames.
AUGMENTATIONS = ("shift", "crop")


class CenterCropEncoder(PixelEncoder):
    """:class:`~sb3_dsr.drq.policies.PixelEncoder` on ``crop_size`` windows (one side or (height, width)): larger
    frames (what the environment renders, and what ``predict`` receives) are centre-cropped first, frames of the
    crop's size (the random crops of training) pass unchanged. This is how CURL and PAD act on 100x100 renders
    with an 84x84 encoder. ``observation_space`` is the rendered frames'; the rest as for ``PixelEncoder``.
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
    DrQ's backbone with the settings that CURL, PAD and SVEA use and DrQ does not; not an algorithm of its own.

    :param policy: "CnnPolicy" (:class:`~sb3_dsr.drq.policies.DrQPolicy`).
    :param env: the environment (stacked uint8 frames, channel-first) or its Gymnasium ID.
    :param encoder_tau: EMA rate of the target encoder (CURL's key encoder); None: ``tau`` for the whole target
        critic, as DrQ.
    :param ent_coef_lr: learning rate of the temperature; None follows ``learning_rate`` (and its schedule), as DrQ.
    :param augmentation: "shift" (DrQ's random shift by up to ``augmentation_pad`` pixels of the frames as
        rendered) or "crop" (the references' random ``crop_size`` window of frames rendered larger, e.g.
        DistractingDMC ``size=100``; the policy then acts on the centre window, :class:`CenterCropEncoder`).
    :param crop_size: the window of ``augmentation="crop"``, one side or (height, width).
    :param _init_setup_model: build the networks at construction.
    :param kwargs: DrQ's arguments, at the references' values where they differ (:attr:`reference_defaults`).
    """

    #: DrQ's arguments at the references' values (CURL's, PAD's and DMC-GB's code), where they differ from DrQ's:
    #: learning rate 1e-3, minibatch 128, one augmented copy of the observation and of the next one (K = M = 1).
    reference_defaults: ClassVar[dict[str, Any]] = dict(learning_rate=1e-3, batch_size=128, n_target_augs=1, n_q_augs=1)
    #: Policy arguments in which the references differ from DrQ's defaults (the user's policy_kwargs win).
    default_policy_kwargs: ClassVar[dict[str, Any]] = {}

    def __init__(
        self,
        policy: str | type[DrQPolicy],
        env: GymEnv | str,
        *,
        encoder_tau: float | None = 0.05,
        ent_coef_lr: float | None = 1e-4,
        augmentation: str = "shift",
        crop_size: int | tuple[int, int] = 84,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(policy, env, **{**self.reference_defaults, **kwargs}, _init_setup_model=False)
        name = type(self).__name__
        if augmentation not in AUGMENTATIONS:
            raise ValueError(f"{name}: unknown augmentation {augmentation!r}: choose one of {AUGMENTATIONS}")
        if encoder_tau is not None and not 0.0 <= encoder_tau <= 1.0:
            raise ValueError(f"{name}: encoder_tau must be in [0, 1] (or None to use tau), got {encoder_tau}")
        if ent_coef_lr is not None and ent_coef_lr <= 0:
            raise ValueError(f"{name}: ent_coef_lr must be > 0 (or None to follow learning_rate), got {ent_coef_lr}")
        self.encoder_tau, self.ent_coef_lr = encoder_tau, ent_coef_lr
        self.augmentation, self.crop_size = augmentation, crop_shape(crop_size)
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
        """On target-update steps, copy the BatchNorm running statistics again after the auxiliary update (whose
        encoder pass, after the target update in the references' order, moved the critic's), as SAC's target."""
        if self._is_due(self.target_update_interval):
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
