"""The DTFT targets (sb3_dsr/drq_dsr/dtft.py) against a direct complex sum in numpy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch as th

from sb3_dsr.drq_dsr.dtft import dtft, sequence_dtft

th.set_num_threads(1)


# ------------------------------------------------------------------------------------------------------
# Independent reference computation (numpy, complex arithmetic)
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


def assert_dtft_close(amp: th.Tensor, phase: th.Tensor, ref: np.ndarray, atol: float) -> None:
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
    gen = th.Generator().manual_seed(seq_len)
    if kind == "random":
        x = th.randn(64, seq_len, generator=gen)
    elif kind == "zero":
        x = th.zeros(4, seq_len)
    else:
        x = th.full((4, seq_len), -0.7)
    amp, phase = dtft(x, n_freqs=20)
    assert amp.shape == phase.shape == (x.shape[0], 20)
    assert amp.dtype == th.float32
    assert_dtft_close(amp, phase, numpy_dtft(x.numpy()), atol=1e-5)
    if kind == "zero":  # convention: F = 0 has phase 0
        assert th.equal(phase, th.zeros_like(phase)) and th.equal(amp, th.zeros_like(amp))


def test_dtft_float64_and_other_frequency_counts() -> None:
    x = th.randn(16, 4, dtype=th.float64, generator=th.Generator().manual_seed(1))
    for k in (2, 7, 33):
        amp, phase = dtft(x, n_freqs=k)
        assert amp.dtype == th.float64 and amp.shape == (16, k)
        assert_dtft_close(amp, phase, numpy_dtft(x.numpy(), k), atol=1e-10)
    amp_int, _ = dtft(th.tensor([[1, 2, 3]]))
    assert amp_int.dtype == th.float32
    np.testing.assert_allclose(amp_int.numpy(), np.abs(numpy_dtft(np.array([[1.0, 2.0, 3.0]]))), atol=1e-5)


@pytest.mark.parametrize("action_dim", [1, 2, 6])
def test_sequence_dtft_one_dtft_per_dimension(action_dim: int) -> None:
    seq = th.rand(8, 3, action_dim, generator=th.Generator().manual_seed(action_dim)) * 2 - 1
    amp, phase = sequence_dtft(seq, n_freqs=20)
    assert amp.shape == phase.shape == (8, action_dim, 20)
    ref = numpy_dtft(seq.numpy().transpose(0, 2, 1))  # (B, A, k)
    assert_dtft_close(amp, phase, ref, atol=1e-5)


def test_dtft_phase_convention_at_known_values() -> None:
    w = np.linspace(-np.pi, np.pi, 20)
    # x = delta at n=1: F(w) = exp(-i w), phase -w wrapped into (-pi, pi]: +pi at both ends, never -pi.
    amp, phase = dtft(th.tensor([[0.0, 1.0, 0.0]]))
    np.testing.assert_allclose(amp[0].numpy(), np.ones(20), atol=1e-6)
    np.testing.assert_allclose(phase[0, 1:-1].numpy(), -w[1:-1], atol=1e-6)
    assert phase[0, 0].item() == pytest.approx(math.pi) and phase[0, -1].item() == pytest.approx(math.pi)
    # A negative real F has phase +pi (atan2(+0, negative)); a positive one phase 0.
    _, phase_neg = dtft(th.tensor([[-2.0, 0.0, 0.0]]))
    _, phase_pos = dtft(th.tensor([[2.0, 0.0, 0.0]]))
    np.testing.assert_allclose(phase_neg.numpy(), np.full((1, 20), np.pi), atol=1e-6)
    assert th.equal(phase_pos, th.zeros(1, 20))
    # F(+-pi) = sum_n x_n (-1)^n is real: [1, 3, 0] gives -2, phase +pi.
    amp, phase = dtft(th.tensor([[1.0, 3.0, 0.0]]))
    assert amp[0, 0].item() == pytest.approx(2.0) and phase[0, 0].item() == pytest.approx(math.pi)
    assert phase[0, -1].item() == pytest.approx(math.pi)


def test_dtft_is_differentiable() -> None:
    x = th.randn(3, 3, dtype=th.float64, generator=th.Generator().manual_seed(2), requires_grad=True)
    assert th.autograd.gradcheck(lambda t: dtft(t, 6), (x,))
    zero = th.zeros(2, 3, requires_grad=True)
    amp, phase = dtft(zero)
    (amp.sum() + phase.sum()).backward()
    assert th.isfinite(zero.grad).all()
