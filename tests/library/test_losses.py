"""The DSR loss terms (sb3_dsr/drq_dsr/losses.py) and heads (heads.py) against independent computations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch as th
from torch import nn
from torch.distributions import Normal, kl_divergence

from sb3_dsr.drq_dsr.config import DSRConfig
from sb3_dsr.drq_dsr.heads import (
    SIGMA_MAX,
    DSRHeads,
    FourierHead,
    GaussianStateModel,
    GaussianTransition,
    InverseFourierModel,
    RewardFourierModel,
)
from sb3_dsr.drq_dsr.losses import (
    RHO_DENOMINATOR_EPS,
    adaptive_factor,
    compute_loss,
    distance,
    forward_kl,
    fourier_loss,
    gaussian_kl,
    gaussian_nll,
    masked_mean,
    reconstruction_loss,
    reward_target_weights,
    wrap_angle,
)

th.set_num_threads(1)

SMALL = {"hidden_dim": 32, "dynamics_hidden_dim": 32}


def _grad_norm(output: th.Tensor, wrt: th.Tensor) -> float:
    (grad,) = th.autograd.grad(output, wrt, retain_graph=True, allow_unused=True)
    return 0.0 if grad is None else grad.norm().item()


def numpy_smooth_l1(diff: np.ndarray) -> np.ndarray:
    return np.where(np.abs(diff) < 1.0, 0.5 * diff**2, np.abs(diff) - 0.5)


# ------------------------------------------------------------------------------------------------------
# Distances and Fourier losses (eq. 12-13)
# ------------------------------------------------------------------------------------------------------
def test_distances_are_per_sample_means_as_numpy_computes_them() -> None:
    gen = th.Generator().manual_seed(3)
    pred, target = th.randn(5, 2, 7, generator=gen) * 2, th.randn(5, 2, 7, generator=gen) * 2
    diff = (pred - target).numpy()
    np.testing.assert_allclose(distance(pred, target, "mse").numpy(), (diff**2).mean(axis=(1, 2)), rtol=1e-6)
    np.testing.assert_allclose(
        distance(pred, target, "smooth_l1").numpy(), numpy_smooth_l1(diff).mean(axis=(1, 2)), rtol=1e-6
    )


def test_wrapped_phase_distance_treats_angles_as_angles() -> None:
    angles = th.tensor([-3.5, -math.pi, -0.1, 0.0, 3.0, math.pi, 7.0])
    wrapped = wrap_angle(angles).numpy()
    expected = np.angle(np.exp(1j * angles.double().numpy()))  # in (-pi, pi]
    expected = np.where(np.isclose(expected, np.pi), -np.pi, expected)  # ours: [-pi, pi)
    np.testing.assert_allclose(wrapped, expected, atol=1e-6)
    # A prediction of +3.1 for a target of -3.1 is 0.083 rad off, not 6.2.
    pred, target = th.full((1, 1, 1), 3.1), th.full((1, 1, 1), -3.1)
    amp = th.zeros(1, 1, 1)
    _, _, raw = fourier_loss(amp, pred, amp, target, "mse", "raw")
    _, _, wrapped_err = fourier_loss(amp, pred, amp, target, "mse", "wrapped")
    assert raw.item() == pytest.approx(6.2**2, rel=1e-5)
    assert wrapped_err.item() == pytest.approx((2 * math.pi - 6.2) ** 2, rel=1e-4)


def test_fourier_loss_is_amplitude_plus_phase_distance() -> None:
    gen = th.Generator().manual_seed(4)
    pred_amp, target_amp = th.rand(6, 2, 5, generator=gen), th.rand(6, 2, 5, generator=gen)
    pred_phase, target_phase = (th.rand(6, 2, 5, generator=gen) * 2 - 1) * math.pi, th.zeros(6, 2, 5)
    for kind, numpy_d in (("mse", np.square), ("smooth_l1", numpy_smooth_l1)):
        loss, amp_err, phase_err = fourier_loss(pred_amp, pred_phase, target_amp, target_phase, kind, "wrapped")
        np.testing.assert_allclose(
            amp_err.numpy(), numpy_d((pred_amp - target_amp).numpy()).mean(axis=(1, 2)), rtol=1e-5
        )
        phase_diff = np.angle(np.exp(1j * (pred_phase - target_phase).double().numpy()))
        np.testing.assert_allclose(phase_err.numpy(), numpy_d(phase_diff).mean(axis=(1, 2)), rtol=1e-4)
        th.testing.assert_close(loss, amp_err + phase_err)
        assert loss.shape == (6,) and not amp_err.requires_grad


# ------------------------------------------------------------------------------------------------------
# Heads
# ------------------------------------------------------------------------------------------------------
def test_fourier_heads_shapes_and_layout() -> None:
    head = FourierHead(10, 3, n_freqs=5, hidden_dim=16)
    amp, phase = head(th.randn(4, 10))
    assert amp.shape == phase.shape == (4, 3, 5)
    # Layout per output dimension: [k amplitudes, k phases] of the flat output.
    flat = head.net(th.ones(1, 10)).view(3, 10)
    amp1, phase1 = head(th.ones(1, 10))
    assert th.equal(flat[:, :5], amp1[0]) and th.equal(flat[:, 5:], phase1[0])

    z = th.randn(4, 4, 6)  # (B, T+1, L) with T = 3
    pairs = InverseFourierModel(6, 3, 2, "pairs", n_freqs=5, hidden_dim=16)
    window = InverseFourierModel(6, 3, 2, "window", n_freqs=5, hidden_dim=16)
    assert pairs.head.in_dim == 2 * 3 * 6 and window.head.in_dim == 4 * 6
    assert pairs(z)[0].shape == window(z)[1].shape == (4, 2, 5)
    reward = RewardFourierModel(6, 2, 4, n_freqs=5, hidden_dim=16)
    assert reward(z, th.randn(4, 4, 2))[0].shape == (4, 1, 5)


@pytest.mark.parametrize(("parameterization", "min_std"), [("softplus", 0.1), ("sigmoid", 1e-4)])
def test_gaussian_models_std_parameterizations(parameterization: str, min_std: float) -> None:
    kwargs = dict(std_parameterization=parameterization, min_std=min_std)
    transition, state = GaussianTransition(5, 2, 16, **kwargs), GaussianStateModel(5, 16, **kwargs)
    z, a = th.randn(7, 5), th.randn(7, 2)
    for bias, expected in ((-100.0, min_std), (0.0, None), (30.0, None)):
        for model in (transition, state):
            nn.init.zeros_(model.std_head.weight)
            nn.init.constant_(model.std_head.bias, bias)
        for mean, std in (transition(z, a), state(z)):
            assert mean.shape == std.shape == (7, 5)
            if parameterization == "softplus":
                reference = min_std + math.log1p(math.exp(bias))  # min_std + softplus(bias)
            else:
                reference = min_std + (SIGMA_MAX - min_std) / (1 + math.exp(-bias))
            np.testing.assert_allclose(std.detach().numpy(), reference, rtol=1e-5)
            if expected is not None:
                np.testing.assert_allclose(std.detach().numpy(), expected, rtol=1e-4)


# ------------------------------------------------------------------------------------------------------
# KL, NLL and the forward model (eq. 14-15)
# ------------------------------------------------------------------------------------------------------
def test_gaussian_kl_and_nll_against_closed_forms() -> None:
    gen = th.Generator().manual_seed(4)
    mp, mq = th.randn(6, 9, generator=gen), th.randn(6, 9, generator=gen)
    sp, sq = th.rand(6, 9, generator=gen) + 0.1, th.rand(6, 9, generator=gen) + 0.1
    ours = gaussian_kl(mp, sp, mq, sq)
    assert ours.shape == (6,)
    mp_, sp_, mq_, sq_ = (t.double().numpy() for t in (mp, sp, mq, sq))
    closed_form = (np.log(sq_ / sp_) + (sp_**2 + (mp_ - mq_) ** 2) / (2 * sq_**2) - 0.5).sum(-1)
    np.testing.assert_allclose(ours.numpy(), closed_form, rtol=1e-5)
    np.testing.assert_allclose(ours.numpy(), kl_divergence(Normal(mp, sp), Normal(mq, sq)).sum(-1).numpy(), rtol=1e-5)
    np.testing.assert_allclose(gaussian_kl(mp, sp, mq, sq, "mean").numpy(), closed_form / 9, rtol=1e-5)
    assert th.equal(gaussian_kl(mp, sp, mp, sp), th.zeros(6))
    value = th.randn(6, 9, generator=gen)
    closed_nll = (np.log(sp_) + 0.5 * ((value.double().numpy() - mp_) / sp_) ** 2 + 0.5 * np.log(2 * np.pi)).sum(-1)
    np.testing.assert_allclose(gaussian_nll(value, mp, sp).numpy(), closed_nll, rtol=1e-5)
    np.testing.assert_allclose(gaussian_nll(value, mp, sp, "mean").numpy(), closed_nll / 9, rtol=1e-5)


def _near_deterministic(*models: nn.Module) -> None:
    """std = min_std = 1e-4 everywhere, so that an rsample equals the mean to 1e-4."""
    for model in models:
        model.min_std = 1e-6
        nn.init.constant_(model.std_head.bias, -100.0)


def _kl(p: tuple[th.Tensor, th.Tensor], q: tuple[th.Tensor, th.Tensor]) -> th.Tensor:
    return kl_divergence(Normal(*p), Normal(*q)).sum(-1)


def test_forward_kl_terms_against_a_rollout_by_hand() -> None:
    th.manual_seed(5)
    T, L, A, B = 3, 4, 2, 5
    transition, state = GaussianTransition(L, A, 16), GaussianStateModel(L, 16)
    z, a = th.randn(B, T + 1, L), th.rand(B, T, A) * 2 - 1
    targets = {1: th.randn(B, L), T: th.randn(B, L)}

    both = forward_kl(transition, state, z, a, "one_and_seq", "open_loop", "sum")
    assert set(both) == {1, T}
    th.testing.assert_close(both[1], _kl(transition(z[:, 0], a[:, 0]), state(z[:, 1])))
    # eq. 8 ("seq"): only the overshooting KL at t+T.
    assert set(forward_kl(transition, state, z, a, "seq")) == {T}
    # J^one of eq. 6 at t+1, q's input the target latent when given.
    one = forward_kl(transition, state, z, a, "one_and_seq", q_inputs={1: targets[1]})
    th.testing.assert_close(one[1], _kl(transition(z[:, 0], a[:, 0]), state(targets[1])))
    # "reference" with T=2 is deterministic: p(z_{t+2} | z_{t+1}, a_{t+1}) vs q(z_{t+2}).
    seq2 = forward_kl(transition, state, z[:, :3], a[:, :2], "seq", "reference")
    th.testing.assert_close(seq2[2], _kl(transition(z[:, 1], a[:, 1]), state(z[:, 2])))

    # With near-zero stds the samples are the means: compare with deterministic rollouts by hand.
    _near_deterministic(transition)
    mean = z[:, 0]
    for step in range(T):
        p = transition(mean, a[:, step])
        mean = p[0]
    open_loop = forward_kl(transition, state, z, a, "seq", "open_loop", q_inputs={T: targets[T]})
    th.testing.assert_close(open_loop[T], _kl(p, state(targets[T])), rtol=1e-3, atol=1e-3)
    mean = z[:, 1]
    for step in range(1, T):
        p = transition(mean, a[:, step])
        mean = p[0]
    reference = forward_kl(transition, state, z, a, "seq", "reference")
    th.testing.assert_close(reference[T], _kl(p, state(z[:, T])), rtol=1e-3, atol=1e-3)
    mean_reduced = forward_kl(transition, state, z, a, "seq", "reference", "mean")
    th.testing.assert_close(mean_reduced[T], reference[T] / L, rtol=1e-3, atol=1e-3)


def test_kl_targets_are_detached_and_the_rollout_starts_where_its_mode_says() -> None:
    th.manual_seed(6)
    T, L, A, B = 3, 4, 2, 5
    transition, state = GaussianTransition(L, A, 16), GaussianStateModel(L, 16)
    z = th.randn(B, T + 1, L, requires_grad=True)
    a = th.rand(B, T, A)
    target_1, target_T = th.randn(B, L, requires_grad=True), th.randn(B, L, requires_grad=True)
    kls = forward_kl(transition, state, z, a, "one_and_seq", "open_loop", q_inputs={1: target_1, T: target_T})
    total = kls[1] + kls[T]
    (grad,) = th.autograd.grad(total.sum(), z, retain_graph=True)
    assert grad[:, 0].norm() > 0 and grad[:, 1:].abs().sum() == 0  # only z_t: q reads the target latents
    assert _grad_norm(total.sum(), target_1) == 0.0 and _grad_norm(total.sum(), target_T) == 0.0
    # Online targets (the authors' code): q's inputs carry gradient; "reference" rolls from z_{t+1}.
    online = forward_kl(transition, state, z, a, "seq", "reference")
    (grad,) = th.autograd.grad(online[T].sum(), z)
    assert grad[:, 0].abs().sum() == 0 and grad[:, 1].norm() > 0 and grad[:, T].norm() > 0


@pytest.mark.parametrize("form", ["nll", "sample_distance"])
def test_reconstruction_reaches_the_encoder_only_when_its_option_says_so(form: str) -> None:
    """eq. 15's reconstruction term: with gradient="state_model" it trains q and never the latents."""
    state = GaussianStateModel(4, 16)
    z = th.randn(6, 3, 4, requires_grad=True)
    detached = reconstruction_loss(state, z, form, "state_model")
    assert detached.shape == (6,)
    assert _grad_norm(detached.sum(), z) == 0.0
    assert _grad_norm(detached.sum(), state.mean_head.weight) > 0
    through = reconstruction_loss(state, z, form, "state_model_and_encoder")
    assert _grad_norm(through.sum(), z) > 0 and _grad_norm(through.sum(), state.mean_head.weight) > 0


def test_reconstruction_forms_against_their_definitions() -> None:
    th.manual_seed(7)
    state = GaussianStateModel(4, 16)
    z = th.randn(6, 3, 4)
    mean, std = state(z)
    nll = Normal(mean, std).log_prob(z).neg().sum(-1).mean(-1)  # (B,): summed over L, mean over the window
    th.testing.assert_close(reconstruction_loss(state, z, "nll", reduction="sum"), nll)
    th.testing.assert_close(reconstruction_loss(state, z, "nll", reduction="mean"), nll / 4)
    _near_deterministic(state)
    mean, _ = state(z)
    for kind in ("mse", "smooth_l1"):
        th.testing.assert_close(
            reconstruction_loss(state, z, "sample_distance", kind=kind), distance(mean, z, kind), rtol=1e-3, atol=1e-3
        )


# ------------------------------------------------------------------------------------------------------
# Adaptive factor (eq. 16-17)
# ------------------------------------------------------------------------------------------------------
def numpy_adaptive(pi_new, pi_old, c, eps, clip):
    ratios = c / np.maximum(np.abs(pi_new - pi_old), RHO_DENOMINATOR_EPS)
    if clip == "reference":
        return np.clip(ratios, 0, 1.5).mean(axis=-1)
    rho = ratios.mean(axis=-1)
    return np.minimum(rho, np.clip(rho, 1 - eps, 1 + eps))


@pytest.mark.parametrize("clip", ["paper", "reference"])
def test_adaptive_factor_against_numpy(clip: str) -> None:
    gen = th.Generator().manual_seed(7)
    pi_new = (th.rand(32, 3, generator=gen) * 2 - 1).requires_grad_(True)
    pi_old = th.rand(32, 3, generator=gen) * 2 - 1
    for c in (0.06, 0.6, 3.0):
        delta, rho = adaptive_factor(pi_new, pi_old, c, 0.2, clip)
        assert not delta.requires_grad and not rho.requires_grad
        assert delta.shape == rho.shape == (32,)
        expected = numpy_adaptive(pi_new.detach().numpy(), pi_old.numpy(), c, 0.2, clip)
        np.testing.assert_allclose(delta.numpy(), expected, rtol=1e-5)


def test_per_window_delta_follows_how_far_each_policy_moved() -> None:
    """A constructed spread of policy changes: windows whose action moved more get a smaller delta (eq. 16-17),
    over the whole range; the windows that moved least sit at the clip 1 + eps."""
    change = th.logspace(-4, 0.3, 64)[:, None].expand(64, 2)  # |pi_new - pi_old| from 1e-4 to 2
    pi_old = th.zeros(64, 2)
    per_window, _ = adaptive_factor(change, pi_old, 0.6, 0.2, "paper")
    assert per_window.max().item() == pytest.approx(1.2) and per_window.min().item() < 0.4
    assert th.all(per_window[1:] <= per_window[:-1])  # monotone in the change
    np.testing.assert_allclose(
        per_window[change[:, 0] > 0.6 / 0.8].numpy(), 0.6 / change[change[:, 0] > 0.75, 0].numpy(), rtol=1e-5
    )


# ------------------------------------------------------------------------------------------------------
# compute_loss (eq. 8)
# ------------------------------------------------------------------------------------------------------
def make_batch(config: DSRConfig, batch: int = 6, latent: int = 8, action_dim: int = 2, seed: int = 0):
    gen = th.Generator().manual_seed(seed)
    z = th.randn(batch, config.window_length + 1, latent, generator=gen, requires_grad=True)
    actions = th.rand(batch, config.window_length, action_dim, generator=gen) * 2 - 1
    rewards = th.rand(batch, config.window_length, generator=gen)
    targets = {p: th.randn(batch, latent, generator=gen) for p in config.target_positions}
    return z, actions, rewards, targets


@pytest.mark.parametrize("preset", ["paper", "reference"])
def test_total_is_the_weighted_per_window_sum_of_eq_8(preset: str) -> None:
    config = DSRConfig.from_preset(
        preset, reward_weight=0.5, inverse_weight=2.0, forward_weight=0.7, reconstruction_weight=0.3, **SMALL
    )
    heads = DSRHeads(config, 8, 2)
    z, actions, rewards, targets = make_batch(config)
    delta = th.linspace(0.1, 1.2, 6)
    th.manual_seed(0)
    total, terms = compute_loss(heads, config, z, actions, rewards, delta, targets)
    th.manual_seed(0)  # the same rollout noise: the KL is computed first in compute_loss
    T = config.seq_len
    kls = forward_kl(
        heads.transition,
        heads.state_model,
        z[:, : T + 1],
        actions[:, :T],
        config.forward_objective,
        config.overshooting,
        config.kl_reduction,
        targets,
    )
    # The KL part is weighted per window: the mean of delta_b * KL_b, not mean(delta) * mean(KL).
    expected = (
        0.5 * terms["reward"]
        + 2.0 * terms["inverse"]
        + 0.7 * ((delta * sum(kls.values())).mean() + 0.3 * terms["reconstruction"])
    )
    th.testing.assert_close(total, expected, rtol=1e-5, atol=1e-5)
    assert set(terms) >= {"reward", "inverse", "forward_kl", "reconstruction", "delta", "total"}
    assert ("forward_kl_one" in terms) == (config.forward_objective != "seq")


def test_masked_windows_send_no_gradient_and_do_not_count() -> None:
    # T = 2 rolled from the encoded z_{t+1} ("reference" overshooting) draws no sample: deterministic.
    config = DSRConfig.from_preset("paper", overshooting="reference", **{**SMALL, "seq_len": 2})
    heads = DSRHeads(config, 8, 2)
    z, actions, rewards, targets = make_batch(config)
    mask = th.tensor([True, False, True, True, False, True])
    th.manual_seed(1)
    total, _ = compute_loss(heads, config, z, actions, rewards, 1.0, targets, mask)
    (grad,) = th.autograd.grad(total, z)
    assert grad[~mask].abs().sum() == 0 and grad[mask].abs().sum() > 0
    th.manual_seed(1)
    kept = {p: t[mask] for p, t in targets.items()}
    subset, _ = compute_loss(heads, config, z[mask], actions[mask], rewards[mask], 1.0, kept)
    th.testing.assert_close(total, subset, rtol=1e-5, atol=1e-5)
    assert masked_mean(th.ones(3), th.zeros(3)).item() == 0.0


def test_reward_and_inverse_targets_are_the_dtfts_of_the_window() -> None:
    config = DSRConfig.from_preset("reference", use_forward=False, **SMALL)
    heads = DSRHeads(config, 8, 2)
    z, actions, rewards, _ = make_batch(config)
    _, terms = compute_loss(heads, config, z, actions, rewards, gamma=0.9)
    T, Tr = config.seq_len, config.effective_reward_seq_len
    twiddle = np.exp(-1j * np.outer(np.arange(T), np.linspace(-np.pi, np.pi, 20)))  # (T, k)
    weights = (0.8 * 0.9) ** np.arange(T)  # reward_discount and, with reward_discount_gamma, gamma
    np.testing.assert_allclose(reward_target_weights(config, 0.9, th.device("cpu"), th.float64), weights)
    reward_f = (rewards[:, :T].numpy() * weights) @ twiddle  # (B, k)
    pred_amp, _ = heads.reward(z[:, :Tr], actions[:, :Tr])
    expected = numpy_smooth_l1(pred_amp[:, 0].detach().numpy() - np.abs(reward_f)).mean()
    assert terms["reward_amp_err"].item() == pytest.approx(expected, rel=1e-4)
    action_f = np.einsum("bta,tk->bak", actions[:, :T].numpy(), twiddle)  # (B, A, k)
    pred_amp, _ = heads.inverse(z[:, : T + 1])
    expected = numpy_smooth_l1(pred_amp.detach().numpy() - np.abs(action_f)).mean()
    assert terms["inverse_amp_err"].item() == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("switch", ["use_reward", "use_inverse", "use_forward"])
def test_a_switched_off_term_builds_no_model_and_is_absent(switch: str) -> None:
    config = dataclasses.replace(DSRConfig.from_preset("paper", **SMALL), **{switch: False})
    heads = DSRHeads(config, 8, 2)
    model_of = {"use_reward": heads.reward, "use_inverse": heads.inverse, "use_forward": heads.transition}
    assert model_of[switch] is None
    z, actions, rewards, targets = make_batch(config)
    _, terms = compute_loss(heads, config, z, actions, rewards, 1.0, targets)
    absent = {"use_reward": ("reward",), "use_inverse": ("inverse",)}.get(
        switch, ("forward_kl", "forward_kl_seq", "reconstruction", "delta")
    )
    assert not set(absent) & set(terms)


def test_default_sized_heads_lower_their_loss() -> None:
    """Table A1 sizes (L = 50, heads 512 / 1024) with a 6-dim action: Adam steps on the heads lower the loss."""
    config = DSRConfig.from_preset("reference")
    heads = DSRHeads(config, 50, 6)
    assert heads.inverse.head.net[0].in_features == (config.seq_len + 1) * 50  # "window" input
    assert heads.reward.head.net[0].in_features == config.effective_reward_seq_len * 56
    opt = th.optim.Adam(heads.parameters(), lr=5e-4)
    gen = th.Generator().manual_seed(0)
    z = th.randn(16, config.window_length + 1, 50, generator=gen)
    actions = th.rand(16, config.window_length, 6, generator=gen) * 2 - 1
    rewards = th.rand(16, config.window_length, generator=gen)
    losses = []
    for _ in range(5):
        total, _ = compute_loss(heads, config, z, actions, rewards, 1.0)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < losses[0]
