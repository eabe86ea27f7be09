"""PAD's self-supervised branch: an inverse-dynamics head on the layers it shares with the policy's encoder."""

from __future__ import annotations

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_dsr.drq.policies import mlp, orthogonal_init

__all__ = ["InverseDynamicsHead"]


class InverseDynamicsHead(nn.Module):
    """Predicts the action a_t from the shared features of o_t and o_{t+1} (PAD's inverse dynamics model).

    A convolutional trunk (the shared convolutions' activations) first finishes its own encoder as PAD's
    ``ss_encoder``: ``n_conv_layers`` more 3x3 convolutions (stride 1, ReLU) and a projection to ``features_dim``, in
    the trunk's dtype (the encoder's bf16 autocast where it uses one), then LayerNorm and tanh in fp32; a latent
    trunk (an encoder shared whole) is the features itself. An MLP on ``[h_t, h_{t+1}]`` outputs the action (PAD's
    ``InvFunction``, no output squashing).

    :param trunk_shape: shape of one observation's shared features, (C', H', W') or (L,).
    :param features_dim: size of the head's own features (PAD: its encoder_feature_dim); ignored for a latent trunk.
    :param net_arch: hidden layers of the inverse-dynamics MLP (PAD: two of 1024).
    :param n_conv_layers: the head's own convolutions after the shared ones (PAD's scripts: 11 - 8 = 3).
    :param n_filters: channels of those convolutions.
    """

    def __init__(
        self,
        trunk_shape: tuple[int, ...],
        action_dim: int,
        features_dim: int,
        net_arch: list[int],
        n_conv_layers: int = 0,
        n_filters: int = 32,
        activation_fn: type[nn.Module] = nn.ReLU,
    ) -> None:
        super().__init__()
        self.trunk_shape = tuple(trunk_shape)
        self.convolutional = len(self.trunk_shape) == 3
        if not self.convolutional and n_conv_layers:
            raise ValueError("InverseDynamicsHead: own convolutions need a convolutional trunk (C', H', W')")
        self.convs = nn.ModuleList()
        if self.convolutional:
            channels, height, width = self.trunk_shape
            for _ in range(n_conv_layers):
                self.convs.append(nn.Conv2d(channels, n_filters, 3, stride=1))
                channels, height, width = n_filters, height - 2, width - 2
            if height < 1 or width < 1:
                raise ValueError(f"InverseDynamicsHead: {n_conv_layers} convolutions do not fit {self.trunk_shape}")
            self.projection = nn.Linear(channels * height * width, features_dim)
            self.layer_norm = nn.LayerNorm(features_dim)
            self.features_dim = features_dim
        else:
            self.features_dim = int(np.prod(self.trunk_shape))
        self.inverse = mlp(2 * self.features_dim, action_dim, list(net_arch), activation_fn)
        self.apply(orthogonal_init)

    def features(self, trunk: th.Tensor) -> th.Tensor:
        """(N, *trunk_shape) shared activations -> (N, features_dim) features, fp32."""
        if not self.convolutional:
            return trunk.float()
        h = trunk
        for conv in self.convs:
            h = F.conv2d(h, conv.weight.to(h.dtype), conv.bias.to(h.dtype)).relu_()
        h = h.permute(0, 2, 3, 1).flatten(1)  # (N, H'W'C'): the order the projection's columns follow
        h = F.linear(h, self.projection.weight.to(h.dtype), self.projection.bias.to(h.dtype))
        return th.tanh(self.layer_norm(h.float()))

    def forward(self, trunk_pairs: th.Tensor) -> th.Tensor:
        """Predicted actions (B, A) from (2B, *trunk_shape) shared activations: rows 0..B-1 of o_t, rows B..2B-1
        of o_{t+1} (one encoder pass over both)."""
        features = self.features(trunk_pairs)
        now, after = features.chunk(2, dim=0)
        return self.inverse(th.cat([now, after], dim=1))

    def branch_parameters(self) -> list[nn.Parameter]:
        """The head's own encoder layers (convolutions, projection, LayerNorm), trained at the encoder's rate."""
        if not self.convolutional:
            return []
        return [*self.convs.parameters(), *self.projection.parameters(), *self.layer_norm.parameters()]
