"""The DTFT targets of DSR (paper eq. 9-10): amplitude and phase of short real sequences.

``F(w) = sum_n x_n exp(-i w n)`` at ``k`` frequencies ``w_j = linspace(-pi, pi, k)`` (both ends included),
computed with real cos/sin tables and matrix products: differentiable, no complex autograd, any device.
"""

from __future__ import annotations

import functools
import math

import torch as th
from torch import Tensor

__all__ = ["dtft", "sequence_dtft"]


@functools.lru_cache(maxsize=64)
def _dtft_basis(seq_len: int, n_freqs: int, device: th.device, dtype: th.dtype) -> tuple[Tensor, Tensor]:
    """The real DTFT tables ``cos(w_j n)`` and ``-sin(w_j n)``, each (T, k), cached per device and dtype.

    ``w_j n = pi * n (2j - (k-1)) / (k-1)``, its integer numerator reduced modulo 2(k-1) before the float64
    cos/sin, values within 1e-12 of 0 set to +0.0: ``Im F(+-pi)`` is exactly 0, as for any real sequence."""
    n = th.arange(seq_len, dtype=th.int64)[:, None]  # (T, 1)
    j = th.arange(n_freqs, dtype=th.int64)[None, :]  # (1, k)
    numerator = th.remainder(n * (2 * j - (n_freqs - 1)), 2 * (n_freqs - 1))  # (T, k) integers
    angle = math.pi * numerator.to(th.float64) / (n_freqs - 1)  # w_j * n mod 2 pi
    cos, neg_sin = th.cos(angle), -th.sin(angle)
    cos = th.where(cos.abs() < 1e-12, 0.0, cos)
    neg_sin = th.where(neg_sin.abs() < 1e-12, 0.0, neg_sin)
    return cos.to(device=device, dtype=dtype), neg_sin.to(device=device, dtype=dtype)


def dtft(x: Tensor, n_freqs: int = 20) -> tuple[Tensor, Tensor]:
    """Amplitude and phase, each (..., k), of the DTFT of (..., T) real sequences over the last dimension, e.g.
    (B, T) -> (B, k) (eq. 9-10), k = ``n_freqs`` >= 2.

    Float32 and float64 are kept, other dtypes become float32. The phase is ``atan2(Im F, Re F)`` in
    ``(-pi, pi]``: a negative real ``F`` has phase ``+pi`` (never ``-pi``), ``F = 0`` has phase 0 (with zero
    gradient there). The phases are angles: compare them with a wrap-aware distance (``DSRConfig.phase_distance``).
    """
    if x.dtype not in (th.float32, th.float64):
        x = x.to(th.float32)  # ints, bools, half precision: computed (and returned) in float32
    cos, neg_sin = _dtft_basis(x.shape[-1], n_freqs, x.device, x.dtype)  # (T, k) each
    re = x @ cos  # (..., k)   Re F(w) = sum_n x_n cos(w n)
    im = x @ neg_sin  # (..., k)   Im F(w) = -sum_n x_n sin(w n)
    # Canonical zeros: -0.0 -> +0.0, so that atan2(+0, Re < 0) = +pi and the phase lies in (-pi, pi].
    re = th.where(re == 0, 0.0, re)
    im = th.where(im == 0, 0.0, im)
    # F = 0 has amplitude 0 and, by convention, phase 0; the double `where` keeps the gradient there at 0
    # instead of NaN (d|F| and d atan2 are undefined at the origin).
    nonzero = (re != 0) | (im != 0)
    re_safe = th.where(nonzero, re, 1.0)
    im_safe = th.where(nonzero, im, 0.0)
    amplitude = th.where(nonzero, th.hypot(re_safe, im_safe), 0.0)  # |F(w)|
    phase = th.where(nonzero, th.atan2(im_safe, re_safe), 0.0)  # atan2(Im F, Re F)
    return amplitude, phase


def sequence_dtft(seq: Tensor, n_freqs: int = 20) -> tuple[Tensor, Tensor]:
    """One DTFT per feature of (B, T, D) sequences (eq. 9-10): ``(amplitude, phase)``, each (B, D, k), row
    ``[b, d]`` being ``dtft(seq[b, :, d])``."""
    return dtft(seq.transpose(1, 2), n_freqs)  # (B, D, T) -> (B, D, k)
