"""The prediction models of DSR: Fourier heads for the inverse and reward terms (eq. 11, 13) and the Gaussian
transition and state models of the forward term (eq. 14-15). Shapes as in :mod:`sb3_dsr.drq_dsr.losses`.
"""

from __future__ import annotations

import torch as th
from torch import Tensor, nn
from torch.nn import functional as F

from sb3_dsr.drq_dsr.config import DSRConfig

__all__ = [
    "SIGMA_MAX",
    "DSRHeads",
    "FourierHead",
    "GaussianStateModel",
    "GaussianTransition",
    "InverseFourierModel",
    "RewardFourierModel",
    "bounded_std",
]

#: Upper bound of the ``"sigmoid"`` standard deviation (the authors' code).
SIGMA_MAX: float = 10.0


def _check_positive_int(owner: str, **values: int) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{owner}: {name} must be an int >= 1, got {value!r}")


class FourierHead(nn.Module):
    """MLP predicting the amplitude and phase of ``out_dims`` DTFTs (the action dimension, or 1 for rewards):
    ``Linear(hidden_dim) -> LayerNorm -> ReLU -> Linear(out_dims * 2 * n_freqs)``, laid out per output
    dimension as ``[k amplitudes, k phases]``."""

    def __init__(self, in_dim: int, out_dims: int, n_freqs: int = 20, hidden_dim: int = 512) -> None:
        super().__init__()
        _check_positive_int("FourierHead", in_dim=in_dim, out_dims=out_dims, n_freqs=n_freqs, hidden_dim=hidden_dim)
        self.in_dim, self.out_dims, self.n_freqs = in_dim, out_dims, n_freqs
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden_dim),
            nn.LayerNorm(hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, out_dims * 2 * n_freqs),
        )

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, in_dim) -> ``(amplitude, phase)``, each (B, out_dims, k)."""
        out = self.net(x).view(x.shape[0], self.out_dims, 2, self.n_freqs)  # (B, D, 2, k)
        return out[:, :, 0], out[:, :, 1]


class InverseFourierModel(nn.Module):
    """F_im of eq. 11: predicts the DTFT of a_t .. a_{t+T-1} (one per action dim) from the latent window, read
    as ``DSRConfig.inverse_input`` says."""

    def __init__(
        self,
        latent_dim: int,
        seq_len: int,
        action_dim: int,
        inverse_input: str = "pairs",
        n_freqs: int = 20,
        hidden_dim: int = 512,
    ) -> None:
        super().__init__()
        self.latent_dim, self.seq_len, self.inverse_input = latent_dim, seq_len, inverse_input
        n_inputs = 2 * seq_len if inverse_input == "pairs" else seq_len + 1
        self.head = FourierHead(n_inputs * latent_dim, action_dim, n_freqs, hidden_dim)

    def forward(self, z_window: Tensor) -> tuple[Tensor, Tensor]:
        """z_window (B, T+1, L) = z_t .. z_{t+T} -> ``(amplitude, phase)``, each (B, A, k)."""
        batch, T = z_window.shape[0], self.seq_len
        if self.inverse_input == "pairs":
            x = th.cat([z_window[:, :T].reshape(batch, -1), z_window[:, 1:].reshape(batch, -1)], dim=1)  # (B, 2TL)
        else:
            x = z_window.reshape(batch, -1)  # (B, (T+1) L)
        return self.head(x)


class RewardFourierModel(nn.Module):
    """F_rm of eq. 13: predicts the DTFT of the reward sequence from z_{t:t+Tr-1} and then a_{t:t+Tr-1},
    concatenated."""

    def __init__(
        self, latent_dim: int, action_dim: int, seq_len: int, n_freqs: int = 20, hidden_dim: int = 512
    ) -> None:
        super().__init__()
        self.latent_dim, self.action_dim, self.seq_len = latent_dim, action_dim, seq_len
        self.head = FourierHead(seq_len * (latent_dim + action_dim), 1, n_freqs, hidden_dim)

    def forward(self, z: Tensor, a: Tensor) -> tuple[Tensor, Tensor]:
        """z (B, Tr, L), a (B, Tr, A) -> ``(amplitude, phase)``, each (B, 1, k)."""
        batch = z.shape[0]
        x = th.cat([z.reshape(batch, -1), a.reshape(batch, -1).to(z.dtype)], dim=1)  # (B, Tr (L + A))
        return self.head(x)


def bounded_std(raw: Tensor, parameterization: str = "softplus", min_std: float = 0.1) -> Tensor:
    """Standard deviation from an unbounded head output (eq. 14-15 leave it open; ``DSRConfig.std_parameterization``
    has the two forms)."""
    if parameterization == "sigmoid":
        return min_std + (SIGMA_MAX - min_std) * th.sigmoid(raw)
    return min_std + F.softplus(raw)


class _GaussianModel(nn.Module):
    """``Linear(hidden) -> LayerNorm -> ReLU`` then a mean head and a bounded std head."""

    def __init__(
        self, in_dim: int, latent_dim: int, hidden_dim: int, std_parameterization: str, min_std: float
    ) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.std_parameterization, self.min_std = std_parameterization, float(min_std)
        self.trunk = nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.LayerNorm(hidden_dim), nn.ReLU())
        self.mean_head = nn.Linear(hidden_dim, latent_dim)
        self.std_head = nn.Linear(hidden_dim, latent_dim)

    def _gaussian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        h = self.trunk(x)  # (..., H)
        return self.mean_head(h), bounded_std(self.std_head(h), self.std_parameterization, self.min_std)  # (..., L)


class GaussianTransition(_GaussianModel):
    """The latent transition p(z' | z, a) = N(mean, diag(std^2)) of eq. 14-15."""

    def __init__(
        self,
        latent_dim: int,
        action_dim: int,
        hidden_dim: int = 1024,
        std_parameterization: str = "softplus",
        min_std: float = 0.1,
    ) -> None:
        super().__init__(latent_dim + action_dim, latent_dim, hidden_dim, std_parameterization, min_std)
        self.action_dim = action_dim

    def forward(self, z: Tensor, a: Tensor) -> tuple[Tensor, Tensor]:
        """z (..., L), a (..., A) -> ``(mean, std)``, each (..., L)."""
        return self._gaussian(th.cat([z, a.to(z.dtype)], dim=-1))


class GaussianStateModel(_GaussianModel):
    """The state model q(z) = N(mean(z), diag(std(z)^2)) of the encoded true state (eq. 14-15)."""

    def __init__(
        self, latent_dim: int, hidden_dim: int = 1024, std_parameterization: str = "softplus", min_std: float = 0.1
    ) -> None:
        super().__init__(latent_dim, latent_dim, hidden_dim, std_parameterization, min_std)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """z (..., L) -> ``(mean, std)``, each (..., L)."""
        return self._gaussian(z)


class DSRHeads(nn.Module):
    """The DSR prediction models of one configuration, latent dim L and action dim A: ``inverse`` (eq. 11),
    ``reward`` (eq. 13), ``transition`` and ``state_model`` (eq. 14-15); a disabled term's model is None."""

    def __init__(self, config: DSRConfig, latent_dim: int, action_dim: int) -> None:
        super().__init__()
        if not isinstance(config, DSRConfig):
            raise TypeError(f"DSRHeads needs a DSRConfig (see DSRConfig.coerce), got {type(config).__name__}")
        _check_positive_int("DSRHeads", latent_dim=latent_dim, action_dim=action_dim)
        self.config, self.latent_dim, self.action_dim = config, latent_dim, action_dim
        self.inverse: InverseFourierModel | None = None
        self.reward: RewardFourierModel | None = None
        self.transition: GaussianTransition | None = None
        self.state_model: GaussianStateModel | None = None
        if config.use_inverse:
            self.inverse = InverseFourierModel(
                latent_dim, config.seq_len, action_dim, config.inverse_input, config.n_freqs, config.hidden_dim
            )
        if config.use_reward:
            self.reward = RewardFourierModel(
                latent_dim, action_dim, config.effective_reward_seq_len, config.n_freqs, config.hidden_dim
            )
        if config.use_forward:
            std = dict(std_parameterization=config.std_parameterization, min_std=config.min_std)
            self.transition = GaussianTransition(latent_dim, action_dim, config.dynamics_hidden_dim, **std)
            self.state_model = GaussianStateModel(latent_dim, config.dynamics_hidden_dim, **std)
