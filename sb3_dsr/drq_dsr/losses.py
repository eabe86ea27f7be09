"""The DSR auxiliary loss (paper section III, eq. 7-17) as small pure functions, and the heads behind it.

Notation (SPEC section 3): one window of one episode holds observations ``o_t .. o_{t+T}``, actions
``a_t .. a_{t+T-1}`` and rewards ``r_t .. r_{t+T-1}`` (``r_t`` is the reward received for ``a_t``, the paper's
``r_{t+1}``); ``z_k = phi(aug(o_k))`` are the online encoder's latents. Shapes use B = batch, T = ``seq_len``,
Tr = the reward model's sequence length, L = latent dim, A = action dim, k = number of frequencies.

The algorithm (``DrQDSR.train()``) calls, once per minibatch::

    delta = adaptive_factor(pi_new, pi_old, c, eps, clip)               # eq. 16-17, detached
    loss, terms = compute_loss(heads, config, z_window, z_last_target, actions, rewards, delta)
    check_finite(terms, step)

and adds ``loss`` to the encoder's objective (eq. 8). ``terms`` holds every term for ``train/dsr_<key>``.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sb3_dsr.drq_dsr.config import CHOICES, DSRConfig

__all__ = [
    "DISTANCES",
    "SIGMA_MIN",
    "SIGMA_MAX",
    "RHO_DENOMINATOR_EPS",
    "dtft",
    "sequence_dtft",
    "dtft_frequencies",
    "distance",
    "fourier_loss",
    "FourierHead",
    "InverseFourierModel",
    "RewardFourierModel",
    "GaussianTransition",
    "GaussianStateModel",
    "gaussian_kl",
    "overshooting_kl",
    "reconstruction_loss",
    "adaptive_factor",
    "dsr_total",
    "DSRHeads",
    "compute_loss",
    "check_finite",
]

DISTANCES: tuple[str, ...] = CHOICES["distance"]
#: Bounds of the Gaussian models' standard deviations: std = SIGMA_MIN + (SIGMA_MAX - SIGMA_MIN) * sigmoid(.)
SIGMA_MIN: float = 1e-4
SIGMA_MAX: float = 10.0
#: |pi_new - pi_old| is clamped to at least this before dividing (eq. 17): rho stays finite when the policy
#: did not move (then rho is huge and the clip of eq. 16 takes over).
RHO_DENOMINATOR_EPS: float = 1e-8


# =====================================================================================================
# DTFT targets (eq. 9-10)
# =====================================================================================================
def dtft_frequencies(n_freqs: int = 20) -> Tensor:
    """The frequencies ``w_j = linspace(-pi, pi, n_freqs)`` (both ends included) in float64, shape (k,)."""
    return torch.linspace(-math.pi, math.pi, n_freqs, dtype=torch.float64)


@functools.lru_cache(maxsize=64)
def _dtft_basis(seq_len: int, n_freqs: int, device: torch.device, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """The real DTFT tables ``cos(w_j n)`` and ``-sin(w_j n)``, each (T, k), cached per device and dtype.

    ``w_j n = pi * n (2j - (k-1)) / (k-1)``: the integer numerator is reduced modulo 2(k-1) before the
    float64 cos/sin, and values within 1e-12 of 0 are set to +0.0. At ``w = +-pi`` the sine is then exactly
    zero, so ``Im F(+-pi)`` is exactly 0, as it is mathematically for a real sequence.
    """
    if n_freqs < 2:
        raise ValueError(f"n_freqs must be >= 2 (linspace(-pi, pi, n_freqs) with both ends), got {n_freqs}")
    n = torch.arange(seq_len, dtype=torch.int64)[:, None]  # (T, 1)
    j = torch.arange(n_freqs, dtype=torch.int64)[None, :]  # (1, k)
    numerator = torch.remainder(n * (2 * j - (n_freqs - 1)), 2 * (n_freqs - 1))  # (T, k) integers
    angle = math.pi * numerator.to(torch.float64) / (n_freqs - 1)  # w_j * n mod 2 pi
    cos, neg_sin = torch.cos(angle), -torch.sin(angle)
    cos = torch.where(cos.abs() < 1e-12, 0.0, cos)
    neg_sin = torch.where(neg_sin.abs() < 1e-12, 0.0, neg_sin)
    return cos.to(device=device, dtype=dtype), neg_sin.to(device=device, dtype=dtype)


def _dtft_last_dim(x: Tensor, n_freqs: int) -> tuple[Tensor, Tensor]:
    """DTFT over the last dimension: x (..., T) -> amplitude, phase (..., k)."""
    if x.is_complex():
        raise TypeError("The DTFT targets are defined for real sequences; got a complex tensor")
    if x.dtype not in (torch.float32, torch.float64):
        x = x.to(torch.float32)  # ints, bools, half precision: computed (and returned) in float32
    cos, neg_sin = _dtft_basis(x.shape[-1], n_freqs, x.device, x.dtype)  # (T, k) each
    re = x @ cos  # (..., k)   Re F(w) = sum_n x_n cos(w n)
    im = x @ neg_sin  # (..., k)   Im F(w) = -sum_n x_n sin(w n)
    # Canonical zeros: -0.0 -> +0.0, so that atan2(+0, Re < 0) = +pi and the phase lies in (-pi, pi].
    re = torch.where(re == 0, 0.0, re)
    im = torch.where(im == 0, 0.0, im)
    # F = 0 has amplitude 0 and, by convention, phase 0; the double `where` keeps the gradient there at 0
    # instead of NaN (d|F| and d atan2 are undefined at the origin).
    nonzero = (re != 0) | (im != 0)
    re_safe = torch.where(nonzero, re, 1.0)
    im_safe = torch.where(nonzero, im, 0.0)
    amplitude = torch.where(nonzero, torch.hypot(re_safe, im_safe), 0.0)  # |F(w)|
    phase = torch.where(nonzero, torch.atan2(im_safe, re_safe), 0.0)  # atan2(Im F, Re F)
    return amplitude, phase


def dtft(x: Tensor, n_freqs: int = 20) -> tuple[Tensor, Tensor]:
    """Amplitude and phase of the DTFT of real sequences (eq. 9-10).

    ``F(w_j) = sum_{n=0}^{T-1} x_n exp(-i w_j n)`` at ``w_j = linspace(-pi, pi, n_freqs)`` (both ends
    included), computed with real cos/sin matrix products (no complex autograd), differentiable.

    Phase convention: ``atan2(Im F, Re F)`` in ``(-pi, pi]``: a negative real ``F`` has phase ``+pi``
    (never ``-pi``), and ``F = 0`` has phase 0 (with zero gradient there). The phase targets are not
    unwrapped: a plain distance to them sees the jump between ``pi`` and ``-pi``, as in the paper's code.

    Args:
        x: (B, T) real sequences, one per row. Float32 and float64 are kept; other dtypes become float32.
        n_freqs: k, the number of frequencies (>= 2).

    Returns:
        ``(amplitude, phase)``, each (B, k), on ``x``'s device.
    """
    if x.ndim != 2:
        raise ValueError(f"dtft expects x of shape (batch, T), got {tuple(x.shape)}; use sequence_dtft for (B, T, D)")
    return _dtft_last_dim(x, n_freqs)


def sequence_dtft(seq: Tensor, n_freqs: int = 20) -> tuple[Tensor, Tensor]:
    """One DTFT per feature dimension of a batch of sequences (eq. 9-10).

    Args:
        seq: (B, T, D) real sequences; actions: D = action dim, rewards: D = 1.
        n_freqs: k.

    Returns:
        ``(amplitude, phase)``, each (B, D, k): ``amplitude[b, d]`` is ``dtft(seq[b, :, d])``.
    """
    if seq.ndim != 3:
        raise ValueError(f"sequence_dtft expects seq of shape (batch, T, dims), got {tuple(seq.shape)}")
    return _dtft_last_dim(seq.transpose(1, 2), n_freqs)  # (B, D, T) -> (B, D, k)


# =====================================================================================================
# Distances and the Fourier losses (eq. 12-13)
# =====================================================================================================
def distance(pred: Tensor, target: Tensor, kind: str = "mse") -> Tensor:
    """The distance ``d`` of eq. 8: ``"mse"`` (the paper) or ``"smooth_l1"`` (beta 1, the authors' code).

    Mean over all elements. ``pred`` and ``target`` must have the same shape (no silent broadcasting).
    """
    if pred.shape != target.shape:
        raise ValueError(f"distance: pred {tuple(pred.shape)} and target {tuple(target.shape)} differ in shape")
    if kind == "mse":
        return F.mse_loss(pred, target, reduction="mean")
    if kind == "smooth_l1":
        return F.smooth_l1_loss(pred, target, reduction="mean", beta=1.0)
    raise ValueError(f"Unknown distance {kind!r}; choose one of {list(DISTANCES)}")


def fourier_loss(
    pred_amp: Tensor, pred_phase: Tensor, target_amp: Tensor, target_phase: Tensor, kind: str = "mse"
) -> tuple[Tensor, Tensor, Tensor]:
    """Amplitude plus phase distance of a Fourier prediction (eq. 12 for actions, eq. 13 for rewards).

    ``loss = d(pred_amp, target_amp) + d(pred_phase, target_phase)``; all inputs (B, D, k).

    Returns:
        ``(loss, amp_err, phase_err)``: the loss with gradient, and its two parts detached (for logging).
    """
    amp_err = distance(pred_amp, target_amp, kind)  # scalar
    phase_err = distance(pred_phase, target_phase, kind)  # scalar
    return amp_err + phase_err, amp_err.detach(), phase_err.detach()


# =====================================================================================================
# Fourier heads (eq. 11, 13)
# =====================================================================================================
class FourierHead(nn.Module):
    """MLP predicting the amplitude and phase of ``out_dims`` DTFTs.

    ``in_dim -> Linear(hidden_dim) -> LayerNorm -> ReLU -> Linear(out_dims * 2 * n_freqs)``. The output is
    laid out per output dimension as ``[k amplitudes, k phases]`` (as the authors' ``reshape(-1, 2k).chunk(2)``).
    """

    def __init__(self, in_dim: int, out_dims: int, n_freqs: int = 20, hidden_dim: int = 512) -> None:
        super().__init__()
        for name, value in (
            ("in_dim", in_dim),
            ("out_dims", out_dims),
            ("n_freqs", n_freqs),
            ("hidden_dim", hidden_dim),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"FourierHead: {name} must be an int >= 1, got {value!r}")
        self.in_dim, self.out_dims, self.n_freqs = in_dim, out_dims, n_freqs
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden_dim),
            nn.LayerNorm(hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, out_dims * 2 * n_freqs),
        )

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, in_dim) -> ``(amplitude, phase)``, each (B, out_dims, k)."""
        if x.ndim != 2 or x.shape[1] != self.in_dim:
            raise ValueError(f"FourierHead expects input (batch, {self.in_dim}), got {tuple(x.shape)}")
        out = self.net(x).view(x.shape[0], self.out_dims, 2, self.n_freqs)  # (B, D, 2, k)
        return out[:, :, 0], out[:, :, 1]


class InverseFourierModel(nn.Module):
    """F_im of eq. 11: predicts the DTFT of a_t .. a_{t+T-1} (one per action dim) from the latent window.

    ``inverse_input="pairs"``: agg(z_{t:t+T-1}, z_{t+1:t+T}) = the concatenation of both sequences (2T latents,
    the paper); ``"window"``: the concatenation of z_t .. z_{t+T} (T+1 latents, the authors' code).
    """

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
        if inverse_input not in CHOICES["inverse_input"]:
            raise ValueError(f"inverse_input must be one of {list(CHOICES['inverse_input'])}, got {inverse_input!r}")
        self.latent_dim, self.seq_len, self.inverse_input = latent_dim, seq_len, inverse_input
        n_inputs = 2 * seq_len if inverse_input == "pairs" else seq_len + 1
        self.head = FourierHead(n_inputs * latent_dim, action_dim, n_freqs, hidden_dim)

    def forward(self, z_window: Tensor) -> tuple[Tensor, Tensor]:
        """z_window (B, T+1, L) = z_t .. z_{t+T} -> ``(amplitude, phase)``, each (B, A, k)."""
        expected = (self.seq_len + 1, self.latent_dim)
        if z_window.ndim != 3 or tuple(z_window.shape[1:]) != expected:
            raise ValueError(
                f"InverseFourierModel expects z_window (batch, T+1={expected[0]}, L={expected[1]}), "
                f"got {tuple(z_window.shape)}"
            )
        batch, T = z_window.shape[0], self.seq_len
        if self.inverse_input == "pairs":
            x = torch.cat([z_window[:, :T].reshape(batch, -1), z_window[:, 1:].reshape(batch, -1)], dim=1)  # (B, 2TL)
        else:
            x = z_window.reshape(batch, -1)  # (B, (T+1) L)
        return self.head(x)


class RewardFourierModel(nn.Module):
    """F_rm of eq. 13: predicts the DTFT of the reward sequence from z_{t:t+Tr-1} and a_{t:t+Tr-1}.

    Input: the concatenation of the Tr latents and then the Tr actions (Tr = T in the paper, T+1 in the code).
    """

    def __init__(
        self, latent_dim: int, action_dim: int, seq_len: int, n_freqs: int = 20, hidden_dim: int = 512
    ) -> None:
        super().__init__()
        self.latent_dim, self.action_dim, self.seq_len = latent_dim, action_dim, seq_len
        self.head = FourierHead(seq_len * (latent_dim + action_dim), 1, n_freqs, hidden_dim)

    def forward(self, z: Tensor, a: Tensor) -> tuple[Tensor, Tensor]:
        """z (B, Tr, L), a (B, Tr, A) -> ``(amplitude, phase)``, each (B, 1, k)."""
        if z.ndim != 3 or tuple(z.shape[1:]) != (self.seq_len, self.latent_dim):
            raise ValueError(
                f"RewardFourierModel expects z (batch, Tr={self.seq_len}, L={self.latent_dim}), got {tuple(z.shape)}"
            )
        if a.ndim != 3 or tuple(a.shape) != (z.shape[0], self.seq_len, self.action_dim):
            raise ValueError(
                f"RewardFourierModel expects a (batch={z.shape[0]}, Tr={self.seq_len}, A={self.action_dim}), "
                f"got {tuple(a.shape)}"
            )
        batch = z.shape[0]
        x = torch.cat([z.reshape(batch, -1), a.reshape(batch, -1).to(z.dtype)], dim=1)  # (B, Tr (L + A))
        return self.head(x)


# =====================================================================================================
# Gaussian forward model (eq. 14-15)
# =====================================================================================================
class _GaussianModel(nn.Module):
    """``Linear(hidden) -> LayerNorm -> ReLU`` then a mean head and a bounded std head."""

    def __init__(self, in_dim: int, latent_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.trunk = nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.LayerNorm(hidden_dim), nn.ReLU())
        self.mean_head = nn.Linear(hidden_dim, latent_dim)
        self.std_head = nn.Linear(hidden_dim, latent_dim)

    def _gaussian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        h = self.trunk(x)  # (..., H)
        mean = self.mean_head(h)  # (..., L)
        std = SIGMA_MIN + (SIGMA_MAX - SIGMA_MIN) * torch.sigmoid(self.std_head(h))  # (..., L) in (1e-4, 10)
        return mean, std


class GaussianTransition(_GaussianModel):
    """The latent transition p(z' | z, a) = N(mean, diag(std^2)) of eq. 14-15."""

    def __init__(self, latent_dim: int, action_dim: int, hidden_dim: int = 1024) -> None:
        super().__init__(latent_dim + action_dim, latent_dim, hidden_dim)
        self.action_dim = action_dim

    def forward(self, z: Tensor, a: Tensor) -> tuple[Tensor, Tensor]:
        """z (..., L), a (..., A) -> ``(mean, std)``, each (..., L)."""
        if z.shape[-1] != self.latent_dim or a.shape[-1] != self.action_dim or z.shape[:-1] != a.shape[:-1]:
            raise ValueError(
                f"GaussianTransition expects z (..., {self.latent_dim}) and a (..., {self.action_dim}) with the "
                f"same leading shape, got {tuple(z.shape)} and {tuple(a.shape)}"
            )
        return self._gaussian(torch.cat([z, a.to(z.dtype)], dim=-1))


class GaussianStateModel(_GaussianModel):
    """The state model q(z) = N(mean(z), diag(std(z)^2)) of the encoded true state (eq. 14-15)."""

    def __init__(self, latent_dim: int, hidden_dim: int = 1024) -> None:
        super().__init__(latent_dim, latent_dim, hidden_dim)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """z (..., L) -> ``(mean, std)``, each (..., L)."""
        if z.shape[-1] != self.latent_dim:
            raise ValueError(f"GaussianStateModel expects z (..., {self.latent_dim}), got {tuple(z.shape)}")
        return self._gaussian(z)


def _rsample(mean: Tensor, std: Tensor) -> Tensor:
    """Reparameterised sample of N(mean, std^2): mean + std * noise (gradient flows to mean and std)."""
    return mean + std * torch.randn_like(std)


def gaussian_kl(mean_p: Tensor, std_p: Tensor, mean_q: Tensor, std_q: Tensor, reduction: str = "sum") -> Tensor:
    """KL(N_p || N_q) of diagonal Gaussians, reduced over the last (latent) dimension.

    Per dimension: ``log(std_q / std_p) + (std_p^2 + (mean_p - mean_q)^2) / (2 std_q^2) - 1/2``.

    Args:
        mean_p, std_p, mean_q, std_q: (..., L), std > 0.
        reduction: ``"sum"`` (the KL of the L-dimensional Gaussians) or ``"mean"`` (divided by L).

    Returns:
        (...,), e.g. (B,) for (B, L) inputs.
    """
    shapes = {tuple(t.shape) for t in (mean_p, std_p, mean_q, std_q)}
    if len(shapes) != 1:
        raise ValueError(f"gaussian_kl: means and stds must share one shape, got {sorted(shapes)}")
    var_ratio = (std_p / std_q) ** 2  # (..., L)
    mahalanobis = ((mean_p - mean_q) / std_q) ** 2  # (..., L)
    kl = 0.5 * (var_ratio + mahalanobis - 1.0) - torch.log(std_p / std_q)  # (..., L)
    if reduction == "sum":
        return kl.sum(-1)
    if reduction == "mean":
        return kl.mean(-1)
    raise ValueError(f"gaussian_kl: unknown reduction {reduction!r}; choose one of {list(CHOICES['kl_reduction'])}")


def overshooting_kl(
    transition: GaussianTransition,
    state_model: GaussianStateModel,
    z_window: Tensor,
    actions: Tensor,
    z_last_target: Tensor | None = None,
    mode: str = "open_loop",
    objective: str = "seq",
    kl_reduction: str = "sum",
    reduce: bool = True,
) -> tuple[Tensor, Tensor | None]:
    """The KL terms of the forward model (eq. 7-8, 14-15): one-step and latent overshooting.

    Inputs of q (precisely):

    - one-step term ``KL(p(z_{t+1} | z_t, a_t) || q(z_{t+1}))``: q's input is the online ``z_window[:, 1]``,
      except for ``objective="one"`` with a ``z_last_target`` given (J^one, eq. 6, with the frozen label
      ``z_bar_{t+1}``): then q's input is ``z_last_target`` (the target encoding of o_{t+1});
    - overshooting term (``objective="seq"``) ``KL(p(z_{t+T} | ...) || q(z_{t+T}))``: q's input is
      ``z_last_target`` (the target encoding of o_{t+T}) when given, else the online ``z_window[:, T]``.

    The multi-step prediction p(z_{t+T} | ...):

    - ``mode="open_loop"`` (the paper): start from z_t, sample z_{t+1}, ..., z_{t+T-1} with ``rsample``
      (gradients flow through the samples), and take the transition's distribution at t+T;
    - ``mode="reference"`` (the authors' code): the same, but starting from the encoded z_{t+1}, i.e. a
      (T-1)-step rollout (T=3: sample z_{t+2} ~ p(. | z_{t+1}, a_{t+1}), then p(z_{t+3} | z_{t+2}, a_{t+2})).

    Args:
        transition: p(z' | z, a).
        state_model: q(z).
        z_window: (B, T+1, L) online latents z_t .. z_{t+T}.
        actions: (B, T, A), a_t .. a_{t+T-1}.
        z_last_target: (B, L) or None, see above; it is detached here (a target gets no gradient).
        mode: ``"open_loop"`` | ``"reference"``.
        objective: ``"seq"`` | ``"one"``; with ``"one"`` the overshooting term is not computed.
        kl_reduction: over the latent dims, ``"sum"`` | ``"mean"`` (see ``gaussian_kl``).
        reduce: True: batch means (scalars); False: per-sample values (B,).

    Returns:
        ``(one_step_kl, overshoot_kl)``; ``overshoot_kl`` is None for ``objective="one"``.
    """
    if mode not in CHOICES["overshooting"]:
        raise ValueError(f"overshooting mode must be one of {list(CHOICES['overshooting'])}, got {mode!r}")
    if objective not in CHOICES["forward_objective"]:
        raise ValueError(f"objective must be one of {list(CHOICES['forward_objective'])}, got {objective!r}")
    if actions.ndim != 3 or z_window.ndim != 3:
        raise ValueError(
            f"overshooting_kl expects z_window (B, T+1, L) and actions (B, T, A), "
            f"got {tuple(z_window.shape)} and {tuple(actions.shape)}"
        )
    batch, T = actions.shape[:2]
    if z_window.shape[:2] != (batch, T + 1):
        raise ValueError(
            f"overshooting_kl: actions {tuple(actions.shape)} give T={T}, so z_window must be (B={batch}, T+1={T + 1}, L), "
            f"got {tuple(z_window.shape)}"
        )
    if objective == "seq" and T < 2:
        raise ValueError("overshooting_kl: objective='seq' needs T >= 2 actions; use objective='one' for T=1")
    if z_last_target is not None:
        if tuple(z_last_target.shape) != (batch, z_window.shape[2]):
            raise ValueError(
                f"overshooting_kl: z_last_target must be (B={batch}, L={z_window.shape[2]}), got {tuple(z_last_target.shape)}"
            )
        z_last_target = z_last_target.detach()

    # One-step term: KL(p(z_{t+1} | z_t, a_t) || q(z_{t+1})).
    mean_1, std_1 = transition(z_window[:, 0], actions[:, 0])  # (B, L) each
    q1_input = z_last_target if (objective == "one" and z_last_target is not None) else z_window[:, 1]
    q1_mean, q1_std = state_model(q1_input)  # (B, L) each
    one_step = gaussian_kl(mean_1, std_1, q1_mean, q1_std, kl_reduction)  # (B,)
    if objective == "one":
        return (one_step.mean() if reduce else one_step), None

    # Latent overshooting to t+T.
    # open_loop: continue from a sample of p(z_{t+1} | z_t, a_t); reference: restart from the encoded z_{t+1}.
    z = _rsample(mean_1, std_1) if mode == "open_loop" else z_window[:, 1]  # (B, L)
    mean, std = mean_1, std_1
    for step in range(1, T):
        mean, std = transition(z, actions[:, step])  # p(z_{t+step+1} | z_{t+step}, a_{t+step}), (B, L) each
        if step < T - 1:
            z = _rsample(mean, std)  # sampled z_{t+step+1}
    q_input = z_last_target if z_last_target is not None else z_window[:, T]
    qT_mean, qT_std = state_model(q_input)  # (B, L) each
    overshoot = gaussian_kl(mean, std, qT_mean, qT_std, kl_reduction)  # (B,)
    if reduce:
        return one_step.mean(), overshoot.mean()
    return one_step, overshoot


def reconstruction_loss(state_model: GaussianStateModel, z: Tensor, kind: str = "mse") -> Tensor:
    """The reconstruction term of eq. 15, as the authors' code reads it: ``d(z_sample, z)``, z_sample ~ q(z).

    ``log q_theta(o_{t:t+T-1}, a_{t:t+T-1})`` is not written out in the paper; the code samples (rsample)
    from the state model q(z_t) and takes the distance to z_t itself, so that q's mean tracks z and its std
    shrinks. Gradients flow to q and to z on both sides, as in the code.

    Args:
        state_model: q(z).
        z: (..., L) latents (z_t: (B, L); z_t .. z_{t+T-1}: (B, T, L)).
        kind: the distance, ``"mse"`` | ``"smooth_l1"``.

    Returns:
        scalar (mean over all elements).
    """
    mean, std = state_model(z)  # (..., L)
    return distance(_rsample(mean, std), z, kind)


# =====================================================================================================
# Adaptive factor (eq. 16-17)
# =====================================================================================================
def adaptive_factor(
    pi_new: Tensor,
    pi_old: Tensor,
    c: float = 0.6,
    eps: float = 0.2,
    clip: str = "paper",
    per_sample: bool = False,
) -> Tensor:
    """The factor delta of eq. 16-17 that weights the forward KL term; detached, >= 0.

    ``ratio_bi = |c / (pi_new_bi - pi_old_bi)|`` with ``|pi_new - pi_old|`` clamped to at least
    ``RHO_DENOMINATOR_EPS`` = 1e-8 (a policy that did not move gives a huge, finite ratio).

    - ``clip="paper"``: ``rho`` = mean of the ratios (eq. 17), ``delta = min(rho, clip(rho, 1-eps, 1+eps))``
      (eq. 16), which equals ``min(rho, 1+eps)``: the lower clip never binds.
    - ``clip="reference"``: every ratio is clamped to [0, 1.5] first, then averaged (the authors' code).

    Args:
        pi_new: (B, A) actions of the current policy at z_t (deterministic, after its update).
        pi_old: (B, A) actions of the old policy at z_t (the actor before its update, or the buffer action).
        c: the scaling hyperparameter (> 0).
        eps: epsilon of eq. 16 (``"paper"`` only).
        clip: ``"paper"`` | ``"reference"``.
        per_sample: False: a scalar (mean over batch and action dims); True: (B,), mean over action dims.
    """
    if pi_new.shape != pi_old.shape or pi_new.ndim != 2:
        raise ValueError(
            f"adaptive_factor expects pi_new and pi_old of one shape (batch, action_dim), "
            f"got {tuple(pi_new.shape)} and {tuple(pi_old.shape)}"
        )
    if not c > 0:
        raise ValueError(f"adaptive_factor: c must be > 0, got {c}")
    if clip not in CHOICES["adaptive_clip"]:
        raise ValueError(f"adaptive_factor: clip must be one of {list(CHOICES['adaptive_clip'])}, got {clip!r}")
    with torch.no_grad():
        change = (pi_new.detach() - pi_old.detach()).abs().clamp_min(RHO_DENOMINATOR_EPS)  # (B, A)
        ratio = c / change  # (B, A)
        dims = -1 if per_sample else (0, 1)
        if clip == "paper":
            rho = ratio.mean(dim=dims)  # eq. 17: () or (B,)
            return torch.minimum(rho, rho.clamp(1.0 - eps, 1.0 + eps))  # eq. 16
        return ratio.clamp(0.0, 1.5).mean(dim=dims)


# =====================================================================================================
# Total (eq. 8)
# =====================================================================================================
def dsr_total(
    reward: Tensor | None,
    inverse: Tensor | None,
    forward_kl: Tensor | None,
    reconstruction: Tensor | None,
    delta: Tensor | float = 1.0,
    *,
    reward_weight: float = 1.0,
    inverse_weight: float = 1.0,
    forward_weight: float = 1.0,
    reconstruction_weight: float = 1.0,
) -> Tensor:
    """The DSR loss of eq. 8 with per-term weights and the adaptive factor of the final f_dm objective.

    ``L = w_rm d_rm + w_im d_im + w_fm (mean_b[delta_b KL_b] + w_rec rec)``.

    As in the paper's final objective (after eq. 15) and the authors' code, delta multiplies the KL part of
    f_dm only, not the reconstruction term. A term given as None (switched off) contributes nothing.

    Args:
        reward, inverse, reconstruction: scalars or None.
        forward_kl: the summed KL terms, scalar or per-sample (B,), or None.
        delta: scalar, or (B,) to weight a per-sample ``forward_kl``; detached here.
    """
    parts: list[Tensor] = []
    if reward is not None:
        parts.append(reward_weight * reward)
    if inverse is not None:
        parts.append(inverse_weight * inverse)
    if forward_kl is not None:
        delta_t = torch.as_tensor(delta, dtype=forward_kl.dtype, device=forward_kl.device).detach()
        if delta_t.ndim == 0:
            weighted_kl = delta_t * forward_kl.mean()
        elif forward_kl.ndim == 1 and delta_t.shape == forward_kl.shape:
            weighted_kl = (delta_t * forward_kl).mean()
        else:
            raise ValueError(
                f"dsr_total: delta of shape {tuple(delta_t.shape)} cannot weight forward_kl of shape "
                f"{tuple(forward_kl.shape)}: give a scalar delta, or per-sample delta and forward_kl of shape (B,)"
            )
        parts.append(forward_weight * weighted_kl)
    if reconstruction is not None:
        parts.append((forward_weight * reconstruction_weight) * reconstruction)
    if not parts:
        raise ValueError("dsr_total: every term is None; enable at least one DSR term")
    return torch.stack(parts).sum()


# =====================================================================================================
# The heads and the loss the algorithm calls
# =====================================================================================================
_STRUCTURE_FIELDS = (
    "seq_len",
    "n_freqs",
    "use_reward",
    "use_inverse",
    "use_forward",
    "inverse_input",
    "reward_seq_len",
    "hidden_dim",
    "dynamics_hidden_dim",
)


class DSRHeads(nn.Module):
    """The DSR prediction models for one configuration; a disabled term's model is not built (None).

    - ``inverse``: ``InverseFourierModel`` (eq. 11), if ``config.use_inverse``;
    - ``reward``: ``RewardFourierModel`` (eq. 13), if ``config.use_reward``;
    - ``transition``, ``state_model``: ``GaussianTransition`` p(z'|z,a) and ``GaussianStateModel`` q(z)
      (eq. 14-15), if ``config.use_forward``.
    """

    def __init__(self, config: DSRConfig, latent_dim: int, action_dim: int) -> None:
        super().__init__()
        if not isinstance(config, DSRConfig):
            raise TypeError(f"DSRHeads needs a DSRConfig (see DSRConfig.coerce), got {type(config).__name__}")
        for name, value in (("latent_dim", latent_dim), ("action_dim", action_dim)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DSRHeads: {name} must be an int >= 1, got {value!r}")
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
            self.transition = GaussianTransition(latent_dim, action_dim, config.dynamics_hidden_dim)
            self.state_model = GaussianStateModel(latent_dim, config.dynamics_hidden_dim)


def _check_inputs(
    heads: DSRHeads,
    config: DSRConfig,
    z_window: Tensor,
    z_last_target: Tensor | None,
    actions: Tensor,
    rewards: Tensor,
) -> Tensor:
    """Validate ``compute_loss``'s inputs (clear messages) and return rewards as (B, Tw)."""
    mismatch = {
        name: (getattr(config, name), getattr(heads.config, name))
        for name in _STRUCTURE_FIELDS
        if getattr(config, name) != getattr(heads.config, name)
    }
    if mismatch:
        raise ValueError(
            f"compute_loss: config and heads.config differ in fields that shape the heads ({mismatch}, as "
            "(config, heads.config)); build the heads from this config"
        )
    L, A, Tw, n = heads.latent_dim, heads.action_dim, config.window_length, config.n_latents
    if z_window.ndim != 3 or tuple(z_window.shape[1:]) != (n, L):
        raise ValueError(
            f"compute_loss: z_window must be (batch, n_latents={n}, L={L}) online latents z_t .. z_{{t+{n - 1}}} "
            f"(config.n_latents = max(T+1, Tr)), got {tuple(z_window.shape)}"
        )
    batch = z_window.shape[0]
    if tuple(actions.shape) != (batch, Tw, A):
        raise ValueError(
            f"compute_loss: actions must be (batch={batch}, window_length={Tw}, A={A}), got {tuple(actions.shape)}"
        )
    if rewards.ndim == 3 and rewards.shape[2] == 1:
        rewards = rewards[:, :, 0]
    if tuple(rewards.shape) != (batch, Tw):
        raise ValueError(
            f"compute_loss: rewards must be (batch={batch}, window_length={Tw}) (or with a trailing 1), "
            f"got {tuple(rewards.shape)}"
        )
    needs_target = config.use_forward and config.forward_target == "target_encoder"
    if needs_target and z_last_target is None:
        which = "o_{t+1}" if config.forward_objective == "one" else f"o_{{t+T}} = o_{{t+{config.seq_len}}}"
        raise ValueError(
            f"compute_loss: forward_target='target_encoder' needs z_last_target, the target encoder's encoding "
            f"of {which}, shape (batch, {L})"
        )
    if not needs_target and z_last_target is not None:
        raise ValueError(
            "compute_loss: z_last_target is only used with use_forward=True and forward_target='target_encoder'; "
            f"this config (use_forward={config.use_forward}, forward_target={config.forward_target!r}) takes "
            "the latents from z_window: pass z_last_target=None (and skip the target-encoder pass)"
        )
    return rewards


def compute_loss(
    heads: DSRHeads,
    config: DSRConfig,
    z_window: Tensor,
    z_last_target: Tensor | None,
    actions: Tensor,
    rewards: Tensor,
    delta: Tensor | float = 1.0,
) -> tuple[Tensor, dict[str, Tensor]]:
    """The DSR loss of eq. 8 for one minibatch of windows, and every term for logging.

    Args:
        heads: the models, built from ``config`` (fields that shape them must match).
        config: the options (weights, distances, modes).
        z_window: (B, config.n_latents, L) online latents z_t, z_{t+1}, ... WITH gradient to the encoder;
            ``n_latents = max(T+1, Tr)`` (4 for both presets). The inverse and forward terms use
            z_t .. z_{t+T}, the reward term z_t .. z_{t+Tr-1}.
        z_last_target: (B, L) the target encoder's encoding of o_{t+T} (``forward_objective="seq"``) or of
            o_{t+1} (``"one"``) when ``forward_target="target_encoder"`` and ``use_forward``; else None.
        actions: (B, config.window_length, A) a_t, a_{t+1}, ...: the inverse and forward terms use the first
            T, the reward model's input the first Tr.
        rewards: (B, config.window_length) (or (B, Tw, 1)) r_t, r_{t+1}, ...: the reward target is the DTFT
            of ``r_{t+n} * reward_discount**n``, n = 0 .. T-1.
        delta: the adaptive factor (``adaptive_factor``): scalar, or (B,) with ``config.adaptive_per_sample``.

    Returns:
        ``(total, terms)``. ``terms`` has scalar tensors: ``"total"`` and, for the enabled terms,
        ``"reward"``, ``"reward_amp_err"``, ``"reward_phase_err"``, ``"inverse"``, ``"inverse_amp_err"``,
        ``"inverse_phase_err"``, ``"forward_kl_one"``, ``"forward_kl_seq"`` (objective "seq" only),
        ``"forward_kl"`` (their sum), ``"reconstruction"`` (if its weight > 0), ``"delta"`` (batch mean).
        The loss terms are still attached to the graph: log them with ``.item()``.
    """
    rewards = _check_inputs(heads, config, z_window, z_last_target, actions, rewards)
    T, Tr, k = config.seq_len, config.effective_reward_seq_len, config.n_freqs
    terms: dict[str, Tensor] = {}
    reward_loss = inverse_loss = forward_kl = reconstruction = None

    if heads.inverse is not None:  # eq. 11-12
        with torch.no_grad():
            target_amp, target_phase = sequence_dtft(actions[:, :T].to(z_window.dtype), k)  # (B, A, k) each
        pred_amp, pred_phase = heads.inverse(z_window[:, : T + 1])  # (B, A, k) each
        inverse_loss, amp_err, phase_err = fourier_loss(pred_amp, pred_phase, target_amp, target_phase, config.distance)
        terms.update(inverse=inverse_loss, inverse_amp_err=amp_err, inverse_phase_err=phase_err)

    if heads.reward is not None:  # eq. 13
        with torch.no_grad():
            discount = config.reward_discount ** torch.arange(T, device=rewards.device, dtype=z_window.dtype)  # (T,)
            reward_seq = rewards[:, :T].to(z_window.dtype) * discount  # (B, T)
            target_amp, target_phase = dtft(reward_seq, k)  # (B, k) each
        pred_amp, pred_phase = heads.reward(z_window[:, :Tr], actions[:, :Tr])  # (B, 1, k) each
        reward_loss, amp_err, phase_err = fourier_loss(
            pred_amp, pred_phase, target_amp[:, None], target_phase[:, None], config.distance
        )
        terms.update(reward=reward_loss, reward_amp_err=amp_err, reward_phase_err=phase_err)

    if heads.transition is not None and heads.state_model is not None:  # eq. 14-16
        one_step, overshoot = overshooting_kl(
            heads.transition,
            heads.state_model,
            z_window[:, : T + 1],
            actions[:, :T],
            z_last_target,
            mode=config.overshooting,
            objective=config.forward_objective,
            kl_reduction=config.kl_reduction,
            reduce=False,
        )  # (B,) each
        forward_kl = one_step if overshoot is None else one_step + overshoot  # (B,)
        terms["forward_kl_one"] = one_step.mean()
        if overshoot is not None:
            terms["forward_kl_seq"] = overshoot.mean()
        terms["forward_kl"] = forward_kl.mean()
        if config.reconstruction_weight > 0:
            rec_z = z_window[:, :T] if config.reconstruction_latents == "window" else z_window[:, 0]
            reconstruction = reconstruction_loss(heads.state_model, rec_z, config.distance)
            terms["reconstruction"] = reconstruction
        delta_t = torch.as_tensor(delta, dtype=z_window.dtype, device=z_window.device).detach()
        if delta_t.ndim == 1 and delta_t.shape[0] != z_window.shape[0]:
            raise ValueError(
                f"compute_loss: per-sample delta has {delta_t.shape[0]} values for a batch of {z_window.shape[0]}"
            )
        terms["delta"] = delta_t.mean()

    total = dsr_total(
        reward_loss,
        inverse_loss,
        forward_kl,
        reconstruction,
        delta,
        reward_weight=config.reward_weight,
        inverse_weight=config.inverse_weight,
        forward_weight=config.forward_weight,
        reconstruction_weight=config.reconstruction_weight,
    )
    terms["total"] = total
    return total, terms


def check_finite(terms: dict[str, Tensor], step: int) -> None:
    """Raise ``FloatingPointError`` naming the first non-finite term and the step (one device sync)."""
    if not terms:
        return
    values = [torch.as_tensor(v).detach().float().reshape(-1) for v in terms.values()]
    if bool(torch.isfinite(torch.cat([v.to(values[0].device) for v in values])).all()):
        return
    for key, value in zip(terms, values, strict=True):
        if not bool(torch.isfinite(value).all()):
            raise FloatingPointError(
                f"DSR loss term {key!r} is not finite ({value.tolist()[:4]}) at step {step}; "
                "lower the learning rate or the term's weight, or check the inputs (rewards, actions) for NaN/inf"
            )
