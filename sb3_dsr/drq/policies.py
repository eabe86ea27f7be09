"""DrQ's policy: a pixel encoder owned by the critic, an actor that reads it with gradients stopped.

SB3's own SAC does the opposite when it shares a features extractor (the actor trains it and the
critic detaches), so this policy is built by hand rather than from ``SACPolicy``.
"""

from __future__ import annotations

import copy
import io
import pathlib
from itertools import pairwise
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, get_actor_critic_arch
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.nn import functional as F

from sb3_dsr.common import cpu_fast
from sb3_dsr.common.atomic import atomic_path
from sb3_dsr.common.cpu_fast import conv_relu, cpu_has_native_bf16

PRECISIONS = ("auto", "fp32", "bf16")


def resolve_autocast_dtype(precision: str, device: th.device) -> th.dtype | None:
    """The autocast dtype for ``precision`` on ``device``, or None for plain fp32. ``"auto"`` picks bf16 where
    the hardware runs it natively (where it measured faster, ``make bench-speed``): on CUDA with bf16 support, on
    CPU with AMX/AVX512-BF16 while the fast path (:mod:`sb3_dsr.common.cpu_fast`) is on."""
    if precision not in PRECISIONS:
        raise ValueError(f"Unknown precision {precision!r}: choose one of {PRECISIONS}")
    if precision != "auto":
        return th.bfloat16 if precision == "bf16" else None
    if device.type == "cuda":
        return th.bfloat16 if th.cuda.is_bf16_supported() else None
    if device.type == "cpu":
        return th.bfloat16 if cpu_fast.enabled() and cpu_has_native_bf16() else None
    return None


def orthogonal_init(module: nn.Module) -> None:
    """DrQ's initialisation: orthogonal weights (ReLU gain for convolutions), zero biases."""
    if isinstance(module, nn.Linear | nn.Conv2d):
        gain = nn.init.calculate_gain("relu") if isinstance(module, nn.Conv2d) else 1.0
        nn.init.orthogonal_(module.weight.data, gain)
        if module.bias is not None:
            module.bias.data.zero_()


class PixelEncoder(BaseFeaturesExtractor):
    """DrQ's encoder: Conv(C->32, 3x3, stride 2), 3x Conv(32->32, 3x3), ReLU after each, then
    Linear -> ``features_dim``, LayerNorm and (optionally) tanh.

    uint8 pixels are scaled to [0, 1] by folding 1/255 into the first convolution's weights; float inputs are
    taken as already scaled (as SB3's policies pass them, so it also plugs into stock SAC). The feature map is
    flattened in (H, W, C) order, a view of channels_last activations.

    :param features_dim: latent size (Table A1: 50).
    :param use_tanh: DrQ squashes the latent with tanh; the authors' DSR code does not.
    :param precision: "auto" (:func:`resolve_autocast_dtype`), "fp32" or "bf16": the convolutions and the
        projection; LayerNorm and the output are fp32.
    :param channels_last: keep convolution weights and activations in NHWC layout (faster with oneDNN and cuDNN).
    :param fused_conv_relu: on CPU with channels_last, fuse each ReLU into its convolution
        (:func:`sb3_dsr.common.cpu_fast.conv_relu`, the same function) while the CPU fast path is on.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        features_dim: int = 50,
        n_filters: int = 32,
        n_conv_layers: int = 4,
        use_tanh: bool = True,
        precision: str = "auto",
        channels_last: bool = True,
        fused_conv_relu: bool = True,
    ) -> None:
        super().__init__(observation_space, features_dim)
        if precision not in PRECISIONS:
            raise ValueError(f"Unknown precision {precision!r}: choose one of {PRECISIONS}")
        n_channels, height, width = observation_space.shape
        layers: list[nn.Module] = [nn.Conv2d(n_channels, n_filters, 3, stride=2), nn.ReLU(inplace=True)]
        for _ in range(n_conv_layers - 1):
            layers += [nn.Conv2d(n_filters, n_filters, 3, stride=1), nn.ReLU(inplace=True)]
        self.convs = nn.Sequential(*layers)
        with th.no_grad():
            self.feature_map_shape = tuple(self.convs(th.zeros(1, n_channels, height, width)).shape[1:])
        self.projection = nn.Linear(int(np.prod(self.feature_map_shape)), features_dim)
        self.layer_norm = nn.LayerNorm(features_dim)
        self.use_tanh, self.precision = use_tanh, precision
        self.channels_last, self.fused_conv_relu = channels_last, fused_conv_relu
        self._autocast_dtypes: dict[str, th.dtype | None] = {}  # resolved once per device type
        self.apply(orthogonal_init)
        if channels_last:
            self.convs.to(memory_format=th.channels_last)

    @property
    def conv_layers(self) -> list[nn.Conv2d]:
        return [module for module in self.convs if isinstance(module, nn.Conv2d)]

    def compute_dtype(self, device: th.device) -> th.dtype:
        """The dtype the convolutions and the projection run in on ``device`` (bf16 or fp32)."""
        if device.type not in self._autocast_dtypes:
            self._autocast_dtypes[device.type] = resolve_autocast_dtype(self.precision, device)
        return self._autocast_dtypes[device.type] or th.float32

    def scale_input(self, observations: th.Tensor, dtype: th.dtype) -> th.Tensor:
        """Cast to ``dtype`` in the convolutions' layout, in one pass (pixel values stay in [0, 255] for uint8)."""
        memory_format = th.channels_last if self.channels_last else th.contiguous_format
        return observations.to(dtype=dtype, memory_format=memory_format)

    def feature_map(self, observations: th.Tensor, n_layers: int | None = None) -> th.Tensor:
        """The last convolution's activations (B, C', H', W') in the compute dtype, of the first ``n_layers``
        convolutions (the trunk that PAD's self-supervised head shares) or of all of them."""
        dtype = self.compute_dtype(observations.device)
        x = self.scale_input(observations, dtype)
        fused = self.fused_conv_relu and self.channels_last and cpu_fast.can_fuse(x)
        for i, conv in enumerate(self.conv_layers[:n_layers]):
            weight = conv.weight.to(dtype)
            if i == 0 and observations.dtype == th.uint8:
                weight = weight * (1.0 / 255.0)
            x = conv_relu(x, weight, conv.bias.to(dtype), conv.stride[0], fused)
        return x

    def forward(self, observations: th.Tensor) -> th.Tensor:
        h = self.feature_map(observations)
        h = h.permute(0, 2, 3, 1).flatten(1)  # (B, H'W'C'): a view of channels_last activations
        h = F.linear(h, self.projection.weight.to(h.dtype), self.projection.bias.to(h.dtype))
        h = self.layer_norm(h.float())
        return th.tanh(h) if self.use_tanh else h


def mlp(input_dim: int, output_dim: int, net_arch: list[int], activation_fn: type[nn.Module]) -> nn.Sequential:
    widths = [input_dim, *net_arch]
    hidden = [layer for i, o in pairwise(widths) for layer in (nn.Linear(i, o), activation_fn())]
    return nn.Sequential(*hidden, nn.Linear(widths[-1], output_dim))


def save_policy_atomically(policy: BasePolicy, path: str | pathlib.Path | io.BufferedIOBase) -> None:
    """SB3's ``BaseModel.save`` (state dict and constructor arguments), through a temporary file and an atomic
    rename so that a crash never leaves half a file; file objects are written directly."""
    if not isinstance(path, (str, pathlib.Path)):
        BasePolicy.save(policy, path)  # type: ignore[arg-type]
        return
    with atomic_path(path, "") as tmp:
        BasePolicy.save(policy, str(tmp))


class DrQActor(BasePolicy):
    """Squashed Gaussian policy on the latent: MLP -> (mean, log_std), log_std squashed into ``log_std_bounds``.

    An SB3 policy on the latent space ``Box(-inf, inf, (features_dim,))`` (the encoder belongs to the critic):
    ``predict``, ``save`` and ``load`` work as for SAC's actor with latents for observations, and ``predict``
    rescales to ``action_space`` (default ``[-1, 1]^action_dim``). To act from pixels use :class:`DrQPolicy`;
    ``policy.actor.predict(policy.encode(obs))`` gives the same actions.
    """

    def __init__(
        self,
        features_dim: int,
        action_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        log_std_bounds: tuple[float, float] = (-5.0, 2.0),
        action_space: spaces.Box | None = None,
    ) -> None:
        if action_space is None:
            action_space = spaces.Box(-1.0, 1.0, (action_dim,), dtype=np.float32)
        latent_space = spaces.Box(-np.inf, np.inf, (features_dim,), dtype=np.float32)
        super().__init__(latent_space, action_space, squash_output=True)
        self.features_dim, self.action_dim, self.net_arch = features_dim, action_dim, list(net_arch)
        self.activation_fn, self.log_std_bounds = activation_fn, tuple(log_std_bounds)
        self.trunk = mlp(features_dim, 2 * action_dim, net_arch, activation_fn)
        self.log_std_min, self.log_std_max = log_std_bounds
        self.action_dist = SquashedDiagGaussianDistribution(action_dim)
        self.apply(orthogonal_init)

    def distribution_params(self, latent: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        mean, log_std = self.trunk(latent).chunk(2, dim=-1)
        # DrQ squashes log_std smoothly into [min, max] instead of clipping it.
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (th.tanh(log_std) + 1.0)
        return mean, log_std

    def forward(self, latent: th.Tensor, deterministic: bool = False) -> th.Tensor:
        mean, log_std = self.distribution_params(latent)
        return self.action_dist.actions_from_params(mean, log_std, deterministic=deterministic)

    def action_log_prob(self, latent: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """A reparameterised sample in [-1, 1] and its log-probability, shape (B, 1)."""
        mean, log_std = self.distribution_params(latent)
        actions, log_prob = self.action_dist.log_prob_from_params(mean, log_std)
        return actions, log_prob.reshape(-1, 1)

    def mean_action(self, latent: th.Tensor) -> th.Tensor:
        """tanh of the Gaussian mean: the policy's deterministic action."""
        return th.tanh(self.distribution_params(latent)[0])

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        assert isinstance(observation, th.Tensor)
        return self(observation, deterministic=deterministic)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return dict(
            features_dim=self.features_dim,
            action_dim=self.action_dim,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            log_std_bounds=self.log_std_bounds,
            action_space=self.action_space,
        )

    save = save_policy_atomically


class DrQCritic(nn.Module):
    """The encoder plus ``n_critics`` Q heads on (latent, action)."""

    def __init__(
        self,
        encoder: PixelEncoder,
        action_dim: int,
        net_arch: list[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        n_critics: int = 2,
    ) -> None:
        super().__init__()
        self.encoder = encoder
        self.q_networks = nn.ModuleList(
            mlp(encoder.features_dim + action_dim, 1, net_arch, activation_fn) for _ in range(n_critics)
        )
        self.q_networks.apply(orthogonal_init)

    def q_values(self, latent: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        latent_action = th.cat([latent, actions], dim=1)
        return tuple(q_net(latent_action) for q_net in self.q_networks)

    def forward(self, observations: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        return self.q_values(self.encoder(observations), actions)


def check_image_observation_space(observation_space: spaces.Space, algorithm: str) -> None:
    """Refuse what the pixel encoder cannot read, with the fix in the message."""
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
        raise ValueError(
            f"{algorithm} learns from images: it needs a Box observation space of shape (C, H, W), "
            f"got {observation_space}. Use a pixel environment (e.g. DistractingDMC-*-v0) or wrap yours "
            "so that it returns stacked uint8 frames."
        )
    if not is_image_space(observation_space, check_channels=False, normalized_image=False):
        raise ValueError(
            f"{algorithm} needs uint8 image observations with values in [0, 255], got {observation_space}. "
            "Return raw frames (dtype uint8); the encoder scales them. With VecNormalize, pass "
            "VecNormalize(venv, norm_obs=False): normalised pixels are no longer images (reward "
            "normalisation, norm_reward=True, works)."
        )
    if observation_space.shape[0] > observation_space.shape[-1]:
        raise ValueError(
            f"{algorithm} expects channel-first images (C, H, W), got shape {observation_space.shape}. "
            "Transpose the frames (e.g. VecTransposeImage) or use an env that emits channel-first stacks."
        )


# SAC policy arguments with no counterpart here, each with what to do instead (docs/coming-from-sac.md).
SAC_ONLY_POLICY_KWARGS: dict[str, str] = {
    "features_extractor_class": "pass encoder_class=<a BaseFeaturesExtractor subclass> instead: the critic owns "
    "the encoder and trains it, the actor reads its latent with gradients stopped",
    "features_extractor_kwargs": "pass encoder_kwargs=dict(...) for the encoder's own arguments and "
    "features_dim=... for the latent size instead",
    "share_features_extractor": "remove it: the actor always reads the critic's encoder with gradients stopped "
    "(SAC's share_features_extractor=True does the opposite, the actor trains the shared extractor)",
    "log_std_init": "remove it: in SAC it only sets gSDE's initial log-std; here the log-std is squashed into "
    "log_std_bounds=(min, max)",
    "use_expln": "remove it: it is a gSDE option in SAC, and gSDE is not supported here (use_sde=False)",
    "clip_mean": "remove it: it is a gSDE option in SAC; here the mean is squashed by tanh and the log-std by "
    "log_std_bounds",
}


def refuse_sac_only_policy_kwargs(kwargs: dict[str, Any], owner: str) -> None:
    """Raise for the SAC policy arguments in ``kwargs`` (naming each and the alternative), TypeError for others."""
    for name in kwargs:
        if name in SAC_ONLY_POLICY_KWARGS:
            raise ValueError(f"{owner} does not take SAC's policy argument {name}: {SAC_ONLY_POLICY_KWARGS[name]}.")
        raise TypeError(f"{owner}.__init__() got an unexpected keyword argument {name!r}")


def _with_fused_adam(optimizer_class: type[th.optim.Optimizer], kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """Adam's fused step by default (same update, fewer kernel launches); any explicit choice is kept."""
    kwargs = dict(kwargs or {})
    if optimizer_class is th.optim.Adam and not {"fused", "foreach"} & kwargs.keys():
        kwargs["fused"] = True
    return kwargs


class DrQPolicy(BasePolicy):
    """Actor, critic (owning the encoder) and the EMA target critic of DrQ.

    :param net_arch: hidden layers of the actor and of each Q head (default: two layers of 1024), or, as in
        SAC, ``dict(pi=[...], qf=[...])``.
    :param features_dim: latent size of the encoder.
    :param encoder_kwargs: extra :class:`PixelEncoder` arguments (``use_tanh``, ``precision``, ``channels_last`` ...).
    :param optimizer_kwargs: with Adam and neither ``fused`` nor ``foreach`` given, the fused Adam is used.
    :param use_sde: must be False; ``normalize_images`` must be True (SB3 passes and saves both).
    :param encoder_class: :class:`PixelEncoder` by default; any ``BaseFeaturesExtractor`` subclass built as
        ``encoder_class(observation_space, features_dim, **encoder_kwargs)`` that maps the uint8 batch
        (B, C, H, W) to (B, features_dim) (BatchNorm statistics are copied to the target, as SAC does).
    :param sac_only_kwargs: SAC policy arguments without a counterpart here, refused naming the alternative.
    """

    actor: DrQActor
    critic: DrQCritic
    critic_target: DrQCritic

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_dim: int = 50,
        encoder_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        log_std_bounds: tuple[float, float] = (-5.0, 2.0),
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        use_sde: bool = False,
        normalize_images: bool = True,
        encoder_class: type[BaseFeaturesExtractor] = PixelEncoder,
        **sac_only_kwargs: Any,
    ) -> None:
        refuse_sac_only_policy_kwargs(sac_only_kwargs, "DrQPolicy")
        check_image_observation_space(observation_space, "DrQPolicy")
        if use_sde:
            raise ValueError("DrQPolicy does not support gSDE: pass use_sde=False.")
        if not normalize_images:
            raise ValueError(
                "DrQPolicy does not support normalize_images=False: the encoder receives the raw uint8 pixels "
                "and scales them to [0, 1] itself. Leave normalize_images=True (the default)."
            )
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=_with_fused_adam(optimizer_class, optimizer_kwargs),
            squash_output=True,
            normalize_images=True,
        )
        net_arch = [1024, 1024] if net_arch is None else net_arch
        self.net_arch = dict(net_arch) if isinstance(net_arch, dict) else list(net_arch)
        self.actor_arch, self.critic_arch = get_actor_critic_arch(self.net_arch)
        self.encoder_class, self.encoder_kwargs = encoder_class, dict(encoder_kwargs or {})
        self.features_dim, self.n_critics = features_dim, n_critics
        self.activation_fn, self.log_std_bounds = activation_fn, tuple(log_std_bounds)
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        action_dim = int(np.prod(self.action_space.shape))
        self.actor = DrQActor(
            self.features_dim, action_dim, self.actor_arch, self.activation_fn, self.log_std_bounds, self.action_space
        )
        encoder = self.encoder_class(self.observation_space, self.features_dim, **self.encoder_kwargs)
        if encoder.features_dim != self.features_dim:
            raise ValueError(
                f"{self.encoder_class.__name__} has features_dim={encoder.features_dim}, but the policy was given "
                f"features_dim={self.features_dim}: build the encoder with the features_dim it is passed."
            )
        self.critic = DrQCritic(encoder, action_dim, self.critic_arch, self.activation_fn, self.n_critics)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False).train(False)
        for module in (self.actor, self.critic):
            module.optimizer = self.optimizer_class(module.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    @property
    def encoder(self) -> PixelEncoder:
        """The critic's encoder, which the actor and the auxiliary losses read."""
        return self.critic.encoder

    def encode(self, observation: np.ndarray) -> np.ndarray:
        """Latents of pixel observations (one or a batch) in evaluation mode: what ``policy.actor.predict`` reads."""
        self.set_training_mode(False)
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        with th.no_grad():
            latent = self.encoder(obs_tensor).cpu().numpy()
        return latent if vectorized else latent[0]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return dict(
            super()._get_constructor_parameters(),
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            features_dim=self.features_dim,
            encoder_kwargs=self.encoder_kwargs,
            encoder_class=self.encoder_class,
            n_critics=self.n_critics,
            log_std_bounds=self.log_std_bounds,
            lr_schedule=self._dummy_schedule,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        assert isinstance(observation, th.Tensor)
        return self.actor(self.encoder(observation), deterministic=deterministic)

    def set_training_mode(self, mode: bool) -> None:
        self.actor.train(mode)
        self.critic.train(mode)
        self.training = mode

    save = save_policy_atomically  # DrQPolicy.load reads it


CnnPolicy = DrQPolicy
