"""Tests of the DSR loss terms (sb3_dsr/drq_dsr/losses.py) and their configuration (config.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from torch import nn
from torch.distributions import Normal, kl_divergence

from sb3_dsr.drq_dsr.config import CHOICES, PRESETS, DSRConfig
from sb3_dsr.drq_dsr.losses import (
    RHO_DENOMINATOR_EPS,
    SIGMA_MAX,
    SIGMA_MIN,
    DSRHeads,
    FourierHead,
    GaussianStateModel,
    GaussianTransition,
    InverseFourierModel,
    RewardFourierModel,
    adaptive_factor,
    check_finite,
    compute_loss,
    distance,
    dsr_total,
    dtft,
    fourier_loss,
    gaussian_kl,
    overshooting_kl,
    reconstruction_loss,
    sequence_dtft,
)

torch.set_num_threads(1)

SMALL = {"hidden_dim": 32, "dynamics_hidden_dim": 32}


# ------------------------------------------------------------------------------------------------------
# Independent reference computations (numpy, complex arithmetic)
# ------------------------------------------------------------------------------------------------------
def numpy_dtft(x: np.ndarray, n_freqs: int = 20) -> np.ndarray:
    """Direct complex sum F(w) = sum_n x_n exp(-i w n), x (..., T) -> (..., k) complex128."""
    w = np.linspace(-np.pi, np.pi, n_freqs)
    n = np.arange(x.shape[-1])
    return (x[..., :, None].astype(np.float64) * np.exp(-1j * w[None, :] * n[:, None])).sum(-2)


def numpy_phase(f: np.ndarray) -> np.ndarray:
    """atan2(Im F, Re F) in (-pi, pi], with a rounding-level Im snapped to +0 (a real F: phase 0 or +pi)."""
    imag = np.where(np.abs(f.imag) < 1e-12 * np.maximum(1.0, np.abs(f)), 0.0, f.imag)
    return np.arctan2(imag, f.real)


def assert_dtft_close(amp: torch.Tensor, phase: torch.Tensor, ref: np.ndarray, atol: float) -> None:
    np.testing.assert_allclose(amp.detach().numpy(), np.abs(ref), atol=atol, rtol=0)
    well_defined = np.abs(ref) > 1e-2  # the phase of a near-zero F is ill-conditioned in float32
    phase_error = phase.detach().numpy() - numpy_phase(ref)  # no wrapping: the conventions must agree
    assert np.abs(phase_error[well_defined]).max(initial=0.0) < atol
    assert (phase > -math.pi).all() and (phase <= math.pi).all(), "phase must lie in (-pi, pi]"


# ------------------------------------------------------------------------------------------------------
# DTFT
# ------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seq_len", [1, 3, 5])
@pytest.mark.parametrize("kind", ["random", "zero", "constant"])
def test_dtft_matches_numpy_direct_sum(seq_len: int, kind: str) -> None:
    gen = torch.Generator().manual_seed(seq_len)
    if kind == "random":
        x = torch.randn(64, seq_len, generator=gen)
    elif kind == "zero":
        x = torch.zeros(4, seq_len)
    else:
        x = torch.full((4, seq_len), -0.7)
    amp, phase = dtft(x, n_freqs=20)
    assert amp.shape == phase.shape == (x.shape[0], 20)
    assert amp.dtype == torch.float32
    assert_dtft_close(amp, phase, numpy_dtft(x.numpy()), atol=1e-5)
    if kind == "zero":  # convention: F = 0 has phase 0
        assert torch.equal(phase, torch.zeros_like(phase)) and torch.equal(amp, torch.zeros_like(amp))


def test_dtft_float64_and_other_frequency_counts() -> None:
    x = torch.randn(16, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    for k in (2, 7, 33):
        amp, phase = dtft(x, n_freqs=k)
        assert amp.dtype == torch.float64 and amp.shape == (16, k)
        assert_dtft_close(amp, phase, numpy_dtft(x.numpy(), k), atol=1e-10)
    amp_int, _ = dtft(torch.tensor([[1, 2, 3]]))
    assert amp_int.dtype == torch.float32
    np.testing.assert_allclose(amp_int.numpy(), np.abs(numpy_dtft(np.array([[1.0, 2.0, 3.0]]))), atol=1e-5)


@pytest.mark.parametrize("action_dim", [1, 2, 6])
def test_sequence_dtft_one_dtft_per_dimension(action_dim: int) -> None:
    seq = torch.rand(8, 3, action_dim, generator=torch.Generator().manual_seed(action_dim)) * 2 - 1
    amp, phase = sequence_dtft(seq, n_freqs=20)
    assert amp.shape == phase.shape == (8, action_dim, 20)
    ref = numpy_dtft(seq.numpy().transpose(0, 2, 1))  # (B, A, k)
    assert_dtft_close(amp, phase, ref, atol=1e-5)


def test_dtft_phase_convention_at_known_values() -> None:
    w = np.linspace(-np.pi, np.pi, 20)
    # x = delta at n=1: F(w) = exp(-i w), phase -w wrapped into (-pi, pi]: +pi at both ends, never -pi.
    amp, phase = dtft(torch.tensor([[0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(amp[0].numpy(), np.ones(20), atol=1e-6)
    np.testing.assert_allclose(phase[0, 1:-1].numpy(), -w[1:-1], atol=1e-6)
    assert phase[0, 0].item() == pytest.approx(math.pi) and phase[0, -1].item() == pytest.approx(math.pi)
    # A negative real F has phase +pi (atan2(+0, negative)); a positive one phase 0.
    _, phase_neg = dtft(torch.tensor([[-2.0, 0.0, 0.0]]))
    _, phase_pos = dtft(torch.tensor([[2.0, 0.0, 0.0]]))
    np.testing.assert_allclose(phase_neg.numpy(), np.full((1, 20), np.pi), atol=1e-6)
    assert torch.equal(phase_pos, torch.zeros(1, 20))
    # F(+-pi) = sum_n x_n (-1)^n is real: [1, 3, 0] gives -2, phase +pi.
    amp, phase = dtft(torch.tensor([[1.0, 3.0, 0.0]]))
    assert amp[0, 0].item() == pytest.approx(2.0) and phase[0, 0].item() == pytest.approx(math.pi)
    assert phase[0, -1].item() == pytest.approx(math.pi)


def test_dtft_is_differentiable() -> None:
    x = torch.randn(3, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2), requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: dtft(t, 6), (x,))
    zero = torch.zeros(2, 3, requires_grad=True)
    amp, phase = dtft(zero)
    (amp.sum() + phase.sum()).backward()
    assert torch.isfinite(zero.grad).all()


def test_dtft_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="sequence_dtft"):
        dtft(torch.zeros(2, 3, 1))
    with pytest.raises(ValueError, match=r"\(batch, T, dims\)"):
        sequence_dtft(torch.zeros(2, 3))
    with pytest.raises(ValueError, match="n_freqs"):
        dtft(torch.zeros(2, 3), n_freqs=1)
    with pytest.raises(TypeError, match="real"):
        dtft(torch.zeros(2, 3, dtype=torch.complex64))


# ------------------------------------------------------------------------------------------------------
# Distances and Fourier losses
# ------------------------------------------------------------------------------------------------------
def test_distances_against_numpy() -> None:
    gen = torch.Generator().manual_seed(3)
    pred, target = torch.randn(5, 2, 7, generator=gen) * 2, torch.randn(5, 2, 7, generator=gen) * 2
    diff = (pred - target).numpy()
    assert distance(pred, target, "mse").item() == pytest.approx(float((diff**2).mean()), rel=1e-6)
    huber = np.where(np.abs(diff) < 1.0, 0.5 * diff**2, np.abs(diff) - 0.5)
    assert distance(pred, target, "smooth_l1").item() == pytest.approx(float(huber.mean()), rel=1e-6)
    loss, amp_err, phase_err = fourier_loss(pred, pred * 0.5, target, target, "mse")
    expected_phase = float(((pred * 0.5 - target).numpy() ** 2).mean())
    assert amp_err.item() == pytest.approx(float((diff**2).mean()), rel=1e-6)
    assert phase_err.item() == pytest.approx(expected_phase, rel=1e-6)
    assert loss.item() == pytest.approx(amp_err.item() + phase_err.item(), rel=1e-6)
    with pytest.raises(ValueError, match="shape"):
        distance(pred, target[:, :1], "mse")
    with pytest.raises(ValueError, match="smooth_l1"):
        distance(pred, target, "l2")


# ------------------------------------------------------------------------------------------------------
# Heads
# ------------------------------------------------------------------------------------------------------
def test_fourier_heads_shapes_and_inputs() -> None:
    head = FourierHead(10, 3, n_freqs=5, hidden_dim=16)
    amp, phase = head(torch.randn(4, 10))
    assert amp.shape == phase.shape == (4, 3, 5)
    # Layout per output dimension: [k amplitudes, k phases] of the flat output (the authors' chunk(2)).
    flat = head.net(torch.ones(1, 10)).view(3, 10)
    amp1, phase1 = head(torch.ones(1, 10))
    assert torch.equal(flat[:, :5], amp1[0]) and torch.equal(flat[:, 5:], phase1[0])

    z = torch.randn(4, 4, 6)  # (B, T+1, L) with T = 3
    pairs = InverseFourierModel(6, 3, 2, "pairs", n_freqs=5, hidden_dim=16)
    window = InverseFourierModel(6, 3, 2, "window", n_freqs=5, hidden_dim=16)
    assert pairs.head.in_dim == 2 * 3 * 6 and window.head.in_dim == 4 * 6
    assert pairs(z)[0].shape == window(z)[1].shape == (4, 2, 5)
    with pytest.raises(ValueError, match="T\\+1=4"):
        pairs(z[:, :3])
    reward = RewardFourierModel(6, 2, 4, n_freqs=5, hidden_dim=16)
    assert reward(z, torch.randn(4, 4, 2))[0].shape == (4, 1, 5)
    with pytest.raises(ValueError, match="A=2"):
        reward(z, torch.randn(4, 4, 3))
    with pytest.raises(ValueError, match="inverse_input"):
        InverseFourierModel(6, 3, 2, "concat")


def test_gaussian_models_std_bounds() -> None:
    transition, state = GaussianTransition(5, 2, hidden_dim=16), GaussianStateModel(5, hidden_dim=16)
    z, a = torch.randn(7, 5) * 100, torch.randn(7, 2) * 100
    for bias, expected in ((100.0, SIGMA_MAX), (-100.0, SIGMA_MIN)):
        for model in (transition, state):
            nn.init.constant_(model.std_head.bias, bias)
        for mean, std in (transition(z, a), state(z)):
            assert mean.shape == std.shape == (7, 5)
            assert (std >= SIGMA_MIN).all() and (std <= SIGMA_MAX).all()
            np.testing.assert_allclose(std.detach().numpy(), expected, rtol=1e-4)
    nn.init.zeros_(state.std_head.bias)
    _, std = state(torch.randn(3, 4, 5))  # any leading shape
    assert std.shape == (3, 4, 5) and ((std > SIGMA_MIN) & (std < SIGMA_MAX)).all()
    with pytest.raises(ValueError, match="GaussianTransition"):
        transition(z, a[:, :1])


# ------------------------------------------------------------------------------------------------------
# KL
# ------------------------------------------------------------------------------------------------------
def test_gaussian_kl_against_torch_and_numpy() -> None:
    gen = torch.Generator().manual_seed(4)
    mp, mq = torch.randn(6, 9, generator=gen), torch.randn(6, 9, generator=gen)
    sp, sq = torch.rand(6, 9, generator=gen) + 0.1, torch.rand(6, 9, generator=gen) + 0.1
    ours = gaussian_kl(mp, sp, mq, sq)
    assert ours.shape == (6,)
    torch_kl = kl_divergence(Normal(mp, sp), Normal(mq, sq)).sum(-1)
    np.testing.assert_allclose(ours.numpy(), torch_kl.numpy(), rtol=1e-5)
    mp_, sp_, mq_, sq_ = (t.double().numpy() for t in (mp, sp, mq, sq))
    numpy_kl = (np.log(sq_ / sp_) + (sp_**2 + (mp_ - mq_) ** 2) / (2 * sq_**2) - 0.5).sum(-1)
    np.testing.assert_allclose(ours.numpy(), numpy_kl, rtol=1e-5)
    np.testing.assert_allclose(gaussian_kl(mp, sp, mq, sq, "mean").numpy(), numpy_kl / 9, rtol=1e-5)
    assert torch.equal(gaussian_kl(mp, sp, mp, sp), torch.zeros(6))
    with pytest.raises(ValueError, match="one shape"):
        gaussian_kl(mp, sp, mq[:, :3], sq)
    with pytest.raises(ValueError, match="reduction"):
        gaussian_kl(mp, sp, mq, sq, "max")


def _near_deterministic(*models: nn.Module) -> None:
    """std = SIGMA_MIN everywhere, so that an rsample equals the mean to 1e-4."""
    for model in models:
        nn.init.constant_(model.std_head.bias, -100.0)


def test_overshooting_kl_against_a_direct_rollout() -> None:
    torch.manual_seed(5)
    T, L, A, B = 3, 4, 2, 5
    transition, state = GaussianTransition(L, A, 16), GaussianStateModel(L, 16)
    z, a = torch.randn(B, T + 1, L), torch.rand(B, T, A) * 2 - 1
    target = torch.randn(B, L)

    def kl(p, q):
        return kl_divergence(Normal(*p), Normal(*q)).sum(-1)

    # One-step term: KL(p(z_{t+1} | z_t, a_t) || q(z_{t+1})), q's input the online z_{t+1}.
    one, seq = overshooting_kl(transition, state, z, a, None, "open_loop", "seq", reduce=False)
    p1 = transition(z[:, 0], a[:, 0])
    torch.testing.assert_close(one, kl(p1, state(z[:, 1])))
    assert seq.shape == (B,)
    # "reference" with T=2 is deterministic: p(z_{t+2} | z_{t+1}, a_{t+1}) vs q(z_{t+2}).
    _, seq2 = overshooting_kl(transition, state, z[:, :3], a[:, :2], None, "reference", "seq", reduce=False)
    torch.testing.assert_close(seq2, kl(transition(z[:, 1], a[:, 1]), state(z[:, 2])))

    # With near-zero stds the samples are the means: compare with a deterministic rollout by hand.
    _near_deterministic(transition)
    open_loop_mean = z[:, 0]
    for step in range(T):
        p = transition(open_loop_mean, a[:, step])
        open_loop_mean = p[0]
    _, seq_open = overshooting_kl(transition, state, z, a, target, "open_loop", "seq", reduce=False)
    torch.testing.assert_close(seq_open, kl(p, state(target)), rtol=1e-3, atol=1e-3)
    ref_mean = z[:, 1]
    for step in range(1, T):
        p = transition(ref_mean, a[:, step])
        ref_mean = p[0]
    _, seq_ref = overshooting_kl(transition, state, z, a, None, "reference", "seq", reduce=False)
    torch.testing.assert_close(seq_ref, kl(p, state(z[:, T])), rtol=1e-3, atol=1e-3)
    # reduce=True gives the batch means.
    one_mean, _ = overshooting_kl(transition, state, z, a, target, "open_loop", "seq")
    assert one_mean.ndim == 0


def _grad_norm(output: torch.Tensor, wrt: torch.Tensor) -> float:
    (grad,) = torch.autograd.grad(output, wrt, retain_graph=True, allow_unused=True)
    return 0.0 if grad is None else grad.norm().item()


def test_overshooting_inputs_of_q_and_of_the_rollout() -> None:
    torch.manual_seed(6)
    T, L, A, B = 3, 4, 2, 5
    transition, state = GaussianTransition(L, A, 16), GaussianStateModel(L, 16)
    z = torch.randn(B, T + 1, L, requires_grad=True)
    a = torch.rand(B, T, A)
    target = torch.randn(B, L, requires_grad=True)
    # open loop from z_t, q at t+T from the target encoding: no gradient to the online z_{t+T} or the target.
    _, seq = overshooting_kl(transition, state, z, a, target, "open_loop", "seq")
    assert _grad_norm(seq, z) > 0
    (grad,) = torch.autograd.grad(seq, z, retain_graph=True)
    assert grad[:, 0].norm() > 0 and grad[:, 1:].abs().sum() == 0
    assert _grad_norm(seq, target) == 0.0
    # reference mode starts at z_{t+1}: no gradient to z_t; q at t+T from the online z_{t+T}.
    _, seq_ref = overshooting_kl(transition, state, z, a, None, "reference", "seq")
    (grad,) = torch.autograd.grad(seq_ref, z)
    assert grad[:, 0].abs().sum() == 0 and grad[:, 1].norm() > 0 and grad[:, T].norm() > 0


def test_one_step_objective_skips_overshooting() -> None:
    T, L, A, B = 3, 4, 2, 5
    transition, state = GaussianTransition(L, A, 16), GaussianStateModel(L, 16)
    calls: list[int] = []
    transition.register_forward_hook(lambda *_: calls.append(1))
    z, a, target = torch.randn(B, T + 1, L), torch.rand(B, T, A), torch.randn(B, L)
    one, seq = overshooting_kl(transition, state, z, a, target, "open_loop", "one")
    assert seq is None and len(calls) == 1
    # J^one with a target: q's input is the frozen z_bar_{t+1}, not the online z_{t+1}.
    expected = kl_divergence(Normal(*transition(z[:, 0], a[:, 0])), Normal(*state(target))).sum(-1).mean()
    torch.testing.assert_close(one, expected)
    calls.clear()
    overshooting_kl(transition, state, z, a, target, "open_loop", "seq")
    assert len(calls) == T

    config = DSRConfig.from_preset("paper", forward_objective="one", **SMALL)
    heads = DSRHeads(config, L, A)
    _, terms = compute_loss(heads, config, torch.randn(B, 4, L), target, torch.rand(B, 3, A), torch.rand(B, 3))
    assert "forward_kl_seq" not in terms and "forward_kl_one" in terms
    torch.testing.assert_close(terms["forward_kl"], terms["forward_kl_one"])


def test_overshooting_rejects_bad_inputs() -> None:
    transition, state = GaussianTransition(4, 2, 8), GaussianStateModel(4, 8)
    z, a = torch.randn(3, 4, 4), torch.rand(3, 3, 2)
    with pytest.raises(ValueError, match="T\\+1=4"):
        overshooting_kl(transition, state, z[:, :3], a)
    with pytest.raises(ValueError, match="z_last_target"):
        overshooting_kl(transition, state, z, a, torch.randn(3, 5))
    with pytest.raises(ValueError, match="open_loop"):
        overshooting_kl(transition, state, z, a, mode="closed")
    with pytest.raises(ValueError, match="objective='one'"):
        overshooting_kl(transition, state, z[:, :2], a[:, :1])


def test_reconstruction_is_distance_between_a_sample_of_q_and_z() -> None:
    state = GaussianStateModel(4, 16)
    _near_deterministic(state)
    z = torch.randn(6, 3, 4)
    mean, _ = state(z)
    for kind in ("mse", "smooth_l1"):
        torch.testing.assert_close(reconstruction_loss(state, z, kind), distance(mean, z, kind), rtol=1e-3, atol=1e-3)
    nn.init.constant_(state.std_head.bias, 100.0)  # std = 10: the sampled error dominates, mse ~ 100
    assert reconstruction_loss(state, torch.randn(256, 4), "mse").item() > 50


# ------------------------------------------------------------------------------------------------------
# Adaptive factor
# ------------------------------------------------------------------------------------------------------
def numpy_adaptive(pi_new, pi_old, c, eps, clip, per_sample):
    ratio = np.abs(c / np.maximum(np.abs(pi_new - pi_old), RHO_DENOMINATOR_EPS))
    axis = -1 if per_sample else None
    if clip == "paper":
        rho = ratio.mean(axis=axis)
        return np.minimum(rho, np.clip(rho, 1 - eps, 1 + eps))
    return np.clip(ratio, 0, 1.5).mean(axis=axis)


@pytest.mark.parametrize("clip", ["paper", "reference"])
@pytest.mark.parametrize("per_sample", [False, True])
def test_adaptive_factor_against_numpy(clip: str, per_sample: bool) -> None:
    gen = torch.Generator().manual_seed(7)
    pi_new = (torch.rand(32, 3, generator=gen) * 2 - 1).requires_grad_(True)
    pi_old = torch.rand(32, 3, generator=gen) * 2 - 1
    for c in (0.06, 0.6, 3.0):
        delta = adaptive_factor(pi_new, pi_old, c, 0.2, clip, per_sample)
        assert not delta.requires_grad
        assert delta.shape == ((32,) if per_sample else ())
        expected = numpy_adaptive(pi_new.detach().numpy(), pi_old.numpy(), c, 0.2, clip, per_sample)
        np.testing.assert_allclose(delta.numpy(), expected, rtol=1e-5)


def test_adaptive_factor_min_clip_semantics() -> None:
    old = torch.zeros(1, 2)
    # paper: rho = mean |c / change|; c = 0.6, changes 2 and 3 -> rho = 0.25 < 1 - eps: delta = rho (the lower
    # clip never binds because of the min).
    assert adaptive_factor(torch.tensor([[2.0, 3.0]]), old, 0.6, 0.2).item() == pytest.approx(0.25)
    # rho = 1.0 inside [0.8, 1.2]: delta = rho.
    assert adaptive_factor(torch.tensor([[0.6, 0.6]]), old, 0.6, 0.2).item() == pytest.approx(1.0)
    # rho = 3 > 1 + eps: delta = 1 + eps.
    assert adaptive_factor(torch.tensor([[0.2, 0.2]]), old, 0.6, 0.2).item() == pytest.approx(1.2)
    # A policy that did not move: finite, clipped.
    assert adaptive_factor(old, old, 0.6, 0.2).item() == pytest.approx(1.2)
    assert adaptive_factor(old, old, 0.06, clip="reference").item() == pytest.approx(1.5)
    # reference: clamp every ratio to [0, 1.5] and then average: ratios 3 and 0.3 -> (1.5 + 0.3) / 2.
    new = torch.tensor([[0.02, 0.2]])
    assert adaptive_factor(new, old, 0.06, clip="reference").item() == pytest.approx(0.9)
    with pytest.raises(ValueError, match="batch, action_dim"):
        adaptive_factor(torch.zeros(3), torch.zeros(3))
    with pytest.raises(ValueError, match="clip"):
        adaptive_factor(old, old, clip="ppo")


# ------------------------------------------------------------------------------------------------------
# Total and compute_loss with a real encoder
# ------------------------------------------------------------------------------------------------------
class TinyEncoder(nn.Module):
    """A small version of the DrQ encoder: conv, ReLU, flatten, linear, LayerNorm."""

    def __init__(self, latent_dim: int = 8) -> None:
        super().__init__()
        self.conv = nn.Conv2d(9, 4, 3, stride=2)
        self.fc = nn.Linear(4 * 7 * 7, latent_dim)
        self.ln = nn.LayerNorm(latent_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.ln(self.fc(torch.relu(self.conv(obs.float() / 255.0)).flatten(1)))


def encode_window(encoder: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    """obs (B, n, 9, 16, 16) -> (B, n, L), one batched encoder call."""
    batch, n = obs.shape[:2]
    return encoder(obs.flatten(0, 1)).view(batch, n, -1)


def make_batch(config: DSRConfig, batch: int = 6, action_dim: int = 2, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randint(0, 256, (batch, config.window_length + 1, 9, 16, 16), generator=gen, dtype=torch.uint8)
    actions = torch.rand(batch, config.window_length, action_dim, generator=gen) * 2 - 1
    rewards = torch.rand(batch, config.window_length, generator=gen)
    return obs, actions, rewards


def run_loss(config: DSRConfig, encoder: nn.Module, target_encoder: nn.Module | None = None, delta=1.0):
    torch.manual_seed(0)
    obs, actions, rewards = make_batch(config)
    heads = DSRHeads(config, 8, 2)
    z_window = encode_window(encoder, obs[:, : config.n_latents])
    z_last_target = None
    if config.use_forward and config.forward_target == "target_encoder":
        index = 1 if config.forward_objective == "one" else config.seq_len
        z_last_target = (target_encoder or encoder)(obs[:, index])
    total, terms = compute_loss(heads, config, z_window, z_last_target, actions, rewards, delta)
    return heads, total, terms, (obs, actions, rewards, z_window)


LOSS_TERMS = ("reward", "inverse", "forward_kl_one", "forward_kl_seq", "reconstruction")


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_every_enabled_term_trains_the_encoder(preset: str) -> None:
    encoder, target_encoder = TinyEncoder(), TinyEncoder()
    target_encoder.requires_grad_(False)
    config = DSRConfig.from_preset(preset, **SMALL)
    _, total, terms, _ = run_loss(config, encoder, target_encoder)
    for key in LOSS_TERMS:
        assert key in terms, key
        assert _grad_norm(terms[key], encoder.conv.weight) > 0, f"{key} sends no gradient to the encoder"
    assert _grad_norm(total, encoder.conv.weight) > 0
    check_finite(terms, step=0)
    assert set(terms) >= {"reward_amp_err", "reward_phase_err", "inverse_amp_err", "inverse_phase_err", "delta"}
    assert all(v.ndim == 0 for v in terms.values())


@pytest.mark.parametrize("switch", ["use_reward", "use_inverse", "use_forward"])
def test_a_switched_off_term_is_absent_and_sends_no_gradient(switch: str) -> None:
    encoder = TinyEncoder()
    config = DSRConfig.from_preset("paper", reward_weight=0.5, inverse_weight=2.0, forward_weight=0.7, **SMALL)
    config = dataclasses.replace(config, **{switch: False})
    delta = 0.9
    heads, total, terms, _ = run_loss(config, encoder, delta=delta)
    absent = {"use_reward": ("reward",), "use_inverse": ("inverse",)}.get(
        switch, ("forward_kl_one", "forward_kl_seq", "reconstruction")
    )
    for key in absent:
        assert key not in terms
    model_of = {"use_reward": heads.reward, "use_inverse": heads.inverse, "use_forward": heads.transition}
    assert model_of[switch] is None
    # The total is exactly the weighted sum of the enabled terms (eq. 8) ...
    expected = torch.zeros(())
    if "reward" in terms:
        expected = expected + 0.5 * terms["reward"]
    if "inverse" in terms:
        expected = expected + 2.0 * terms["inverse"]
    if "forward_kl" in terms:
        expected = expected + 0.7 * (delta * terms["forward_kl"] + terms["reconstruction"])
    torch.testing.assert_close(total, expected)
    # ... so its gradient to the encoder is theirs alone.
    (grad_total,) = torch.autograd.grad(total, encoder.conv.weight, retain_graph=True)
    (grad_expected,) = torch.autograd.grad(expected, encoder.conv.weight)
    torch.testing.assert_close(grad_total, grad_expected)


def test_target_encoder_gets_no_gradient_and_weights_scale() -> None:
    encoder, target_encoder = TinyEncoder(), TinyEncoder()
    config = DSRConfig.from_preset("paper", **SMALL)
    _, total, terms, _ = run_loss(config, encoder, target_encoder)
    total.backward()
    assert all(p.grad is None for p in target_encoder.parameters())
    assert encoder.conv.weight.grad is not None
    no_rec = dataclasses.replace(config, reconstruction_weight=0.0)
    _, total2, terms2, _ = run_loss(no_rec, encoder, target_encoder)
    assert "reconstruction" not in terms2
    torch.testing.assert_close(total2, terms2["reward"] + terms2["inverse"] + terms2["forward_kl"])


def numpy_distance(pred: np.ndarray, target: np.ndarray, kind: str) -> float:
    diff = pred - target
    if kind == "mse":
        return float((diff**2).mean())
    return float(np.where(np.abs(diff) < 1.0, 0.5 * diff**2, np.abs(diff) - 0.5).mean())


@pytest.mark.parametrize(("preset", "discount"), [("paper", 1.0), ("reference", 0.8), ("paper", 0.5)])
def test_reward_and_inverse_terms_match_a_direct_computation(preset: str, discount: float) -> None:
    config = DSRConfig.from_preset(preset, reward_discount=discount, use_forward=False, **SMALL)
    heads, _, terms, (_, actions, rewards, z_window) = run_loss(config, TinyEncoder())
    T, Tr = config.seq_len, config.effective_reward_seq_len
    twiddle = np.exp(-1j * np.outer(np.arange(T), np.linspace(-np.pi, np.pi, 20)))  # (T, k)
    # Reward: DTFT of r_{t+n} * discount^n, n < T, predicted from Tr latents and Tr actions.
    reward_f = (rewards[:, :T].numpy() * discount ** np.arange(T)) @ twiddle  # (B, k)
    pred_amp, pred_phase = heads.reward(z_window[:, :Tr], actions[:, :Tr])
    expected = numpy_distance(pred_amp[:, 0].detach().numpy(), np.abs(reward_f), config.distance)
    assert terms["reward_amp_err"].item() == pytest.approx(expected, rel=1e-4)
    phase_error = numpy_distance(pred_phase[:, 0].detach().numpy(), numpy_phase(reward_f), config.distance)
    assert terms["reward_phase_err"].item() == pytest.approx(phase_error, rel=1e-4)
    # Inverse: one DTFT per action dimension of a_t .. a_{t+T-1}, from z_t .. z_{t+T}.
    action_f = np.einsum("bta,tk->bak", actions[:, :T].numpy(), twiddle)  # (B, A, k)
    pred_amp, _ = heads.inverse(z_window[:, : T + 1])
    expected = numpy_distance(pred_amp.detach().numpy(), np.abs(action_f), config.distance)
    assert terms["inverse_amp_err"].item() == pytest.approx(expected, rel=1e-4)
    assert terms["reward"].item() == pytest.approx(
        terms["reward_amp_err"].item() + terms["reward_phase_err"].item(), rel=1e-6
    )


def test_per_sample_delta_weights_each_sample() -> None:
    kl = torch.tensor([1.0, 2.0, 3.0])
    total = dsr_total(None, None, kl, None, torch.tensor([1.0, 0.0, 0.5]))
    assert total.item() == pytest.approx((1.0 + 0.0 + 1.5) / 3)
    assert dsr_total(None, None, kl, None, 0.5).item() == pytest.approx(1.0)
    assert dsr_total(torch.tensor(2.0), torch.tensor(3.0), None, None, reward_weight=0.5).item() == pytest.approx(4.0)
    with pytest.raises(ValueError, match="delta"):
        dsr_total(None, None, kl, None, torch.ones(2))
    with pytest.raises(ValueError, match="every term"):
        dsr_total(None, None, None, None)
    config = DSRConfig.from_preset("reference", **SMALL)
    _, _, terms, _ = run_loss(config, TinyEncoder(), delta=torch.linspace(0, 1, 6))
    assert terms["delta"].item() == pytest.approx(0.5)


def test_compute_loss_rejects_bad_inputs() -> None:
    config = DSRConfig.from_preset("paper", **SMALL)
    heads = DSRHeads(config, 8, 2)
    z, a, r, target = torch.randn(3, 4, 8), torch.rand(3, 3, 2), torch.rand(3, 3), torch.randn(3, 8)
    with pytest.raises(ValueError, match="n_latents=4"):
        compute_loss(heads, config, torch.randn(3, 5, 8), target, a, r)
    with pytest.raises(ValueError, match="window_length=3"):
        compute_loss(heads, config, z, target, torch.rand(3, 4, 2), r)
    with pytest.raises(ValueError, match="rewards"):
        compute_loss(heads, config, z, target, a, torch.rand(3, 2))
    with pytest.raises(ValueError, match="needs z_last_target"):
        compute_loss(heads, config, z, None, a, r)
    online = dataclasses.replace(config, forward_target="online")
    with pytest.raises(ValueError, match="z_last_target=None"):
        compute_loss(DSRHeads(online, 8, 2), online, z, target, a, r)
    with pytest.raises(ValueError, match="inverse_input"):
        compute_loss(heads, dataclasses.replace(config, inverse_input="window"), z, target, a, r)
    total, _ = compute_loss(heads, config, z, target, a, r[:, :, None])  # (B, Tw, 1) rewards are fine
    assert total.ndim == 0


def test_check_finite_names_the_term_and_step() -> None:
    check_finite({"reward": torch.tensor(1.0), "total": torch.tensor(2.0)}, step=3)
    with pytest.raises(FloatingPointError, match=r"'inverse'.*step 17"):
        check_finite({"reward": torch.tensor(1.0), "inverse": torch.tensor(float("nan"))}, step=17)
    with pytest.raises(FloatingPointError, match="forward_kl"):
        check_finite({"forward_kl": torch.tensor(float("inf"))}, step=0)


# ------------------------------------------------------------------------------------------------------
# Configuration
# ------------------------------------------------------------------------------------------------------
def test_presets_differ_in_the_listed_fields() -> None:
    paper, reference = DSRConfig.from_preset("paper"), DSRConfig.from_preset("reference")
    assert paper == DSRConfig()
    assert paper.differences(reference) == {
        "distance": ("mse", "smooth_l1"),
        "forward_target": ("target_encoder", "online"),
        "overshooting": ("open_loop", "reference"),
        "kl_reduction": ("sum", "mean"),
        "reconstruction_latents": ("window", "first"),
        "inverse_input": ("pairs", "window"),
        "reward_seq_len": (None, 4),
        "reward_discount": (1.0, 0.8),
        "adaptive_pi_old": ("previous_actor", "buffer_action"),
        "adaptive_c": (0.6, 0.06),
        "adaptive_clip": ("paper", "reference"),
        "adaptive_per_sample": (False, True),
        "minibatches_per_step": (1, 2),
    }
    assert (paper.seq_len, paper.n_freqs, paper.hidden_dim, paper.dynamics_hidden_dim) == (3, 20, 512, 1024)
    assert (paper.window_length, paper.n_latents, paper.effective_reward_seq_len) == (3, 4, 3)
    assert (reference.window_length, reference.n_latents, reference.effective_reward_seq_len) == (4, 4, 4)
    assert DSRConfig.from_preset("paper", seq_len=5).n_latents == 6


def test_config_construction_helpers() -> None:
    assert DSRConfig.coerce(None) == DSRConfig()
    assert DSRConfig.coerce("reference") == DSRConfig.from_preset("reference")
    cfg = DSRConfig.coerce({"preset": "reference", "distance": "mse", "lr": 1})
    assert cfg.distance == "mse" and cfg.overshooting == "reference" and cfg.lr == 1.0 and isinstance(cfg.lr, float)
    assert DSRConfig.coerce(cfg) is cfg
    assert DSRConfig(**cfg.to_dict()) == cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seq_len = 4  # type: ignore[misc]
    with pytest.raises(TypeError, match="preset name"):
        DSRConfig.coerce(3)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("overrides", "error", "match"),
    [
        ({"seq_len": 0}, ValueError, "seq_len must be >= 1"),
        ({"seq_len": 2.0}, TypeError, "seq_len must be an int"),
        ({"seq_len": 1}, ValueError, "seq_len must be >= 2 with forward_objective='seq'"),
        ({"n_freqs": 1}, ValueError, "n_freqs"),
        ({"reward_weight": -1.0}, ValueError, "reward_weight must be >= 0"),
        ({"forward_weight": float("nan")}, ValueError, "forward_weight must be finite"),
        ({"lr": "5e-4"}, TypeError, "lr must be a number.*5.0e-4"),
        ({"lr": 0.0}, ValueError, "lr must be None"),
        ({"use_forward": 1}, TypeError, "use_forward must be True or False"),
        ({"distance": "l2"}, ValueError, r"distance must be one of \['mse', 'smooth_l1'\]"),
        ({"overshooting": "closed"}, ValueError, "overshooting must be one of"),
        ({"forward_target": "ema"}, ValueError, "forward_target must be one of"),
        ({"inverse_input": "sum"}, ValueError, "inverse_input must be one of"),
        ({"adaptive_pi_old": "x"}, ValueError, "adaptive_pi_old must be one of"),
        ({"adaptive_clip": "x"}, ValueError, "adaptive_clip must be one of"),
        ({"adaptive_c": 0.0}, ValueError, "adaptive_c must be > 0"),
        ({"adaptive_eps": 1.0}, ValueError, "adaptive_eps must be in"),
        ({"reward_discount": 0.0}, ValueError, "reward_discount must be in"),
        ({"reward_seq_len": 0}, ValueError, "reward_seq_len must be None"),
        ({"minibatches_per_step": 0}, ValueError, "minibatches_per_step must be >= 1"),
        ({"use_reward": False, "use_inverse": False, "use_forward": False}, ValueError, "at least one"),
        ({"seq_lenn": 3}, ValueError, "unknown DSR option 'seq_lenn'. Did you mean 'seq_len'"),
    ],
)
def test_bad_configs_name_the_field(overrides: dict, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        DSRConfig.from_preset("paper", **overrides)


def test_unknown_preset_lists_the_valid_ones() -> None:
    with pytest.raises(ValueError, match=r"valid presets: \['paper', 'reference'\]"):
        DSRConfig.from_preset("authors")
    assert set(PRESETS) == {"paper", "reference"}
    for name, choices in CHOICES.items():  # every choice of every option builds
        for choice in choices:
            DSRConfig.from_preset("paper", **{name: choice})


def test_default_sized_heads_run_one_update() -> None:
    """Table A1 sizes (L = 50, heads 512 / 1024) with a 6-dim action: Adam steps on the heads lower the loss."""
    config = DSRConfig.from_preset("reference")
    heads = DSRHeads(config, 50, 6)
    L, A, Tr = 50, 6, config.effective_reward_seq_len
    assert (heads.transition.trunk[0].in_features, heads.transition.trunk[0].out_features) == (L + A, 1024)
    assert (heads.state_model.trunk[0].in_features, heads.state_model.mean_head.out_features) == (L, L)
    assert heads.inverse.head.net[0].in_features == (config.seq_len + 1) * L  # "window" input
    assert (heads.inverse.head.net[0].out_features, heads.inverse.head.net[-1].out_features) == (512, A * 2 * 20)
    assert heads.reward.head.net[0].in_features == Tr * (L + A)
    opt = torch.optim.Adam(heads.parameters(), lr=5e-4)
    z = torch.randn(16, config.n_latents, 50)
    actions, rewards = torch.rand(16, config.window_length, 6) * 2 - 1, torch.rand(16, config.window_length)
    losses = []
    for step in range(3):
        total, terms = compute_loss(heads, config, z, None, actions, rewards, 1.0)
        check_finite(terms, step)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < losses[0]
