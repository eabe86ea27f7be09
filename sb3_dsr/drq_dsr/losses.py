"""The DSR auxiliary loss (paper section III, eq. 6-17) as small pure functions.

The window convention is ``DSRConfig``'s. Shapes: B = batch, T = ``seq_len``, Tr = the reward model's sequence
length, L = latent dim, A = action dim, k = number of frequencies.

Every term is computed per window, shape (B,), so that windows can be weighted (the adaptive factor) or masked
(a window that does not fit inside its episode) before the batch mean. Per minibatch, ``DrQDSR`` calls
``adaptive_factor`` (eq. 16-17), then ``compute_loss`` (eq. 8), and steps the encoder with its loss.
"""

from __future__ import annotations

import math

import torch as th
from torch import Tensor
from torch.nn import functional as F

from sb3_dsr.drq_dsr.config import DSRConfig
from sb3_dsr.drq_dsr.dtft import dtft, sequence_dtft
from sb3_dsr.drq_dsr.heads import DSRHeads, GaussianStateModel, GaussianTransition

__all__ = [
    "RHO_DENOMINATOR_EPS",
    "adaptive_factor",
    "compute_loss",
    "distance",
    "forward_kl",
    "fourier_loss",
    "gaussian_kl",
    "gaussian_nll",
    "masked_mean",
    "reconstruction_loss",
    "reward_target_weights",
    "wrap_angle",
]

#: |pi_new - pi_old| is clamped to at least this before dividing (eq. 17): rho stays finite when the policy
#: did not move (rho is then huge and the clip of eq. 16 takes over).
RHO_DENOMINATOR_EPS: float = 1e-8
_LOG_2PI = math.log(2.0 * math.pi)


# --- Distances (eq. 8, 12, 13) ---
def distance(pred: Tensor, target: Tensor, kind: str = "mse") -> Tensor:
    """``d`` of eq. 8 per sample, (B, ...) -> (B,): the mean over every dimension but the first of ``"mse"``
    (the paper) or ``"smooth_l1"`` (beta 1, the authors' code)."""
    if kind == "smooth_l1":
        elementwise = F.smooth_l1_loss(pred, target, reduction="none", beta=1.0)
    else:
        elementwise = F.mse_loss(pred, target, reduction="none")
    return elementwise.reshape(pred.shape[0], -1).mean(dim=1)


def wrap_angle(angle: Tensor) -> Tensor:
    """``angle`` wrapped into [-pi, pi); its gradient is 1 almost everywhere."""
    return th.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


def fourier_loss(
    pred_amp: Tensor,
    pred_phase: Tensor,
    target_amp: Tensor,
    target_phase: Tensor,
    kind: str = "mse",
    phase_distance: str = "wrapped",
) -> tuple[Tensor, Tensor, Tensor]:
    """Amplitude plus phase distance of a Fourier prediction (eq. 12 for actions, eq. 13 for rewards), inputs
    (B, D, k): ``d(amplitudes) + d(phase difference, wrapped or raw)``. Returns ``(loss, amp_err, phase_err)``,
    each (B,), the two parts detached (for logging)."""
    amp_err = distance(pred_amp, target_amp, kind)  # (B,)
    difference = pred_phase - target_phase  # (B, D, k)
    if phase_distance == "wrapped":
        difference = wrap_angle(difference)
    phase_err = distance(difference, th.zeros_like(difference), kind)  # (B,)
    return amp_err + phase_err, amp_err.detach(), phase_err.detach()


# --- Gaussian forward model (eq. 14-15) ---
def _reduce_latent(values: Tensor, reduction: str) -> Tensor:
    return values.mean(-1) if reduction == "mean" else values.sum(-1)


def gaussian_kl(mean_p: Tensor, std_p: Tensor, mean_q: Tensor, std_q: Tensor, reduction: str = "sum") -> Tensor:
    """KL(N_p || N_q) of diagonal Gaussians, (..., L) inputs -> (...,), summed (the KL of the L-dimensional
    Gaussians) or averaged over L. Per dimension: ``log(std_q / std_p) + (std_p^2 + (mean_p - mean_q)^2) /
    (2 std_q^2) - 1/2``."""
    var_ratio = (std_p / std_q) ** 2  # (..., L)
    mahalanobis = ((mean_p - mean_q) / std_q) ** 2  # (..., L)
    kl = 0.5 * (var_ratio + mahalanobis - 1.0) - th.log(std_p / std_q)  # (..., L)
    return _reduce_latent(kl, reduction)


def gaussian_nll(value: Tensor, mean: Tensor, std: Tensor, reduction: str = "sum") -> Tensor:
    """-log N(value; mean, diag(std^2)), reduced over the last dimension like :func:`gaussian_kl`."""
    nll = th.log(std) + 0.5 * ((value - mean) / std) ** 2 + 0.5 * _LOG_2PI  # (..., L)
    return _reduce_latent(nll, reduction)


def _rsample(mean: Tensor, std: Tensor) -> Tensor:
    """Reparameterised sample of N(mean, std^2) (gradient flows to mean and std)."""
    return mean + std * th.randn_like(std)


def forward_kl(
    transition: GaussianTransition,
    state_model: GaussianStateModel,
    z_window: Tensor,
    actions: Tensor,
    objective: str = "seq",
    mode: str = "open_loop",
    kl_reduction: str = "sum",
    q_inputs: dict[int, Tensor] | None = None,
) -> dict[int, Tensor]:
    """The KL terms of the forward model (eq. 6-8, 14-15), {window position: (B,) KL}.

    - position 1 (``objective="one_and_seq"``): ``KL(p(z_{t+1} | z_t, a_t) || q(z_{t+1}))``;
    - position T (always, T >= 2), latent overshooting: ``KL(p(z_{t+T} | z_t, a_{t:t+T-1}) || q(z_{t+T}))``,
      rolled T steps from z_t through rsampled latents (``mode="open_loop"``) or T-1 from z_{t+1} (``"reference"``).

    z_window (B, T+1, L) = z_t .. z_{t+T}, online; actions (B, T, A). q's input at position k is ``q_inputs[k]``
    when given (a (B, L) target-encoder latent, detached here), else the online ``z_window[:, k]``.
    """
    T = actions.shape[1]
    q_inputs = {position: latent.detach() for position, latent in (q_inputs or {}).items()}

    def q_of(position: int) -> tuple[Tensor, Tensor]:
        return state_model(q_inputs.get(position, z_window[:, position]))

    kls: dict[int, Tensor] = {}
    if objective == "one_and_seq" or mode == "open_loop":
        mean_1, std_1 = transition(z_window[:, 0], actions[:, 0])  # p(z_{t+1} | z_t, a_t), (B, L) each
    if objective == "one_and_seq":
        kls[1] = gaussian_kl(mean_1, std_1, *q_of(1), kl_reduction)  # (B,)
    # open_loop: continue from a sample of p(z_{t+1} | z_t, a_t); reference: restart from the encoded z_{t+1}.
    z = _rsample(mean_1, std_1) if mode == "open_loop" else z_window[:, 1]  # (B, L)
    for step in range(1, T):
        mean, std = transition(z, actions[:, step])  # p(z_{t+step+1} | z_{t+step}, a_{t+step})
        if step < T - 1:
            z = _rsample(mean, std)  # sampled z_{t+step+1}
    kls[T] = gaussian_kl(mean, std, *q_of(T), kl_reduction)  # (B,)
    return kls


def reconstruction_loss(
    state_model: GaussianStateModel,
    z: Tensor,
    form: str = "nll",
    gradient: str = "state_model",
    kind: str = "mse",
    reduction: str = "sum",
) -> Tensor:
    """The reconstruction term of eq. 15, ``log q_theta(o_{t:t+T-1}, a_{t:t+T-1})``, of (B, L) or (B, n, L)
    latents -> (B,), the mean over a window's n latents: ``-log q(z | z)`` (``"nll"``) or ``d(sample of q(z), z)``
    (``"sample_distance"``); ``gradient="state_model"`` detaches z on both sides (``DSRConfig`` has the readings).
    """
    if gradient == "state_model":
        z = z.detach()
    mean, std = state_model(z)  # (..., L)
    if form == "sample_distance":
        return distance(_rsample(mean, std), z, kind)
    per_latent = gaussian_nll(z, mean, std, reduction)  # (B,) or (B, n)
    return per_latent.reshape(z.shape[0], -1).mean(dim=1)


# --- Adaptive factor (eq. 16-17) ---
def adaptive_factor(
    pi_new: Tensor, pi_old: Tensor, c: float = 0.6, eps: float = 0.2, clip: str = "paper"
) -> tuple[Tensor, Tensor]:
    """The factor delta of eq. 16-17 that weights each window's forward KL term, and rho: (B,) each, detached.

    ``rho_b = mean_i c / max(|pi_new_bi - pi_old_bi|, RHO_DENOMINATOR_EPS)`` over the action dimensions i of the
    (B, A) deterministic actions at the window starts z_t (eq. 17); ``clip="paper"``: ``delta = min(rho,
    clip(rho, 1-eps, 1+eps))`` (eq. 16); ``"reference"``: the ratios clamped to [0, 1.5] before the mean.
    """
    with th.no_grad():
        change = (pi_new.detach() - pi_old.detach()).abs().clamp_min(RHO_DENOMINATOR_EPS)  # (B, A)
        ratios = c / change  # (B, A)
        rho = ratios.mean(dim=-1)
        if clip == "reference":
            return ratios.clamp(0.0, 1.5).mean(dim=-1), rho
        return th.minimum(rho, rho.clamp(1.0 - eps, 1.0 + eps)), rho  # eq. 16


# --- The loss the algorithm calls (eq. 8) ---
def masked_mean(values: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of (B,) ``values`` over the windows where ``mask`` is set (all when None; 0 if none is)."""
    if mask is None:
        return values.mean()
    weights = mask.to(values.dtype)
    return (values * weights).sum() / weights.sum().clamp_min(1.0)


def reward_target_weights(config: DSRConfig, gamma: float, device: th.device, dtype: th.dtype) -> Tensor:
    """(T,) factors of r_t .. r_{t+T-1} before the DTFT: ``reward_discount ** n`` (times ``gamma ** n`` with
    ``reward_discount_gamma``)."""
    base = config.reward_discount * (gamma if config.reward_discount_gamma else 1.0)
    return base ** th.arange(config.seq_len, device=device, dtype=dtype)


def compute_loss(
    heads: DSRHeads,
    config: DSRConfig,
    z_window: Tensor,
    actions: Tensor,
    rewards: Tensor,
    delta: Tensor | float = 1.0,
    q_inputs: dict[int, Tensor] | None = None,
    mask: Tensor | None = None,
    gamma: float = 0.99,
    detach_terms: bool = True,
) -> tuple[Tensor, dict[str, Tensor]]:
    """The DSR loss of eq. 8 for one minibatch of windows, ``L_b = w_rm d_rm + w_im d_im + w_fm (delta_b * KL_b +
    w_rec rec_b)`` per window b (delta weights the KL part of f_dm, as in the final objective after eq. 15).

    :param z_window: (B, n >= config.n_latents, L) online latents z_t, z_{t+1}, ... WITH gradient to the encoder.
    :param actions: (B, >= window_length, A) a_t, a_{t+1}, ...
    :param rewards: (B, >= window_length) (or with a trailing 1) r_t, r_{t+1}, ...
    :param delta: the adaptive factor: scalar, or (B,) per window.
    :param q_inputs: {window position: (B, L) target-encoder latent} of ``config.target_positions``, or None.
    :param mask: (B,) which windows count (None: all).
    :param detach_terms: False keeps the terms attached to the graph (to take each term's gradient).
    :return: ``(total, terms)``: the scalar loss and the unweighted scalar terms averaged over ``mask``:
        ``"total"`` and, for the enabled terms, ``"reward"``, ``"reward_amp_err"``, ``"reward_phase_err"``,
        ``"inverse"``, ``"inverse_amp_err"``, ``"inverse_phase_err"``, ``"forward_kl_one"`` (with one_and_seq),
        ``"forward_kl_seq"``, ``"forward_kl"`` (their sum), ``"reconstruction"`` (weight > 0), ``"delta"``.
    """
    if rewards.ndim == 3:
        rewards = rewards[:, :, 0]  # (B, W)
    T, Tr, k = config.seq_len, config.effective_reward_seq_len, config.n_freqs
    per_window: dict[str, Tensor] = {}
    total = z_window.new_zeros(z_window.shape[0])  # (B,)

    if heads.inverse is not None:  # eq. 11-12
        with th.no_grad():
            target_amp, target_phase = sequence_dtft(actions[:, :T].to(z_window.dtype), k)  # (B, A, k) each
        pred_amp, pred_phase = heads.inverse(z_window[:, : T + 1])  # (B, A, k) each
        loss, amp_err, phase_err = fourier_loss(
            pred_amp, pred_phase, target_amp, target_phase, config.distance, config.phase_distance
        )
        per_window.update(inverse=loss, inverse_amp_err=amp_err, inverse_phase_err=phase_err)
        total = total + config.inverse_weight * loss

    if heads.reward is not None:  # eq. 13
        with th.no_grad():
            weights = reward_target_weights(config, gamma, rewards.device, z_window.dtype)  # (T,)
            target_amp, target_phase = dtft(rewards[:, :T].to(z_window.dtype) * weights, k)  # (B, k) each
        pred_amp, pred_phase = heads.reward(z_window[:, :Tr], actions[:, :Tr])  # (B, 1, k) each
        loss, amp_err, phase_err = fourier_loss(
            pred_amp, pred_phase, target_amp[:, None], target_phase[:, None], config.distance, config.phase_distance
        )
        per_window.update(reward=loss, reward_amp_err=amp_err, reward_phase_err=phase_err)
        total = total + config.reward_weight * loss

    if heads.transition is not None and heads.state_model is not None:  # eq. 14-16
        kls = forward_kl(
            heads.transition,
            heads.state_model,
            z_window[:, : T + 1],
            actions[:, :T],
            objective=config.forward_objective,
            mode=config.overshooting,
            kl_reduction=config.kl_reduction,
            q_inputs=q_inputs,
        )
        kl = sum(kls.values())  # (B,)
        if 1 in kls:
            per_window["forward_kl_one"] = kls[1]
        per_window.update(forward_kl_seq=kls[T], forward_kl=kl)
        delta_t = th.as_tensor(delta, dtype=z_window.dtype, device=z_window.device).detach()
        forward = delta_t * kl
        per_window["delta"] = delta_t.expand_as(kl)
        if config.reconstruction_weight > 0:
            rec_z = z_window[:, :T] if config.reconstruction_latents == "window" else z_window[:, 0]
            rec = reconstruction_loss(
                heads.state_model,
                rec_z,
                config.reconstruction,
                config.reconstruction_gradient,
                config.distance,
                config.kl_reduction,
            )
            per_window["reconstruction"] = rec
            forward = forward + config.reconstruction_weight * rec
        total = total + config.forward_weight * forward

    loss = masked_mean(total, mask)
    terms = {key: masked_mean(value.detach() if detach_terms else value, mask) for key, value in per_window.items()}
    terms["total"] = loss.detach()
    return loss, terms
