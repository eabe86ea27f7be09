"""The CPU fast path, in one module with one switch: bf16 where the CPU has it, oneDNN's fused convolution + ReLU,
and (opt-in) glibc's malloc keeping freed memory.

Each is an optimisation of the plain path, the same function in public torch ops (``F.conv2d(...).relu_()`` in
fp32); ``tests/library/test_cpu_fast.py`` runs both side by side, docs/speed.md has the measurements.

**The switch.** ``SB3_DSR_CPU_FAST_PATH=0`` in the environment (read at import), or :func:`set_enabled`
``(False)``, turns the first two off (``precision="auto"`` is then fp32 on CPU) for encoders that have not run
on a device yet (each caches its compute dtype). On CUDA it changes nothing.

**Malloc.** glibc serves a step's tensors of tens of megabytes with fresh ``mmap`` pages and returns them on
``free``, so every step faults in and zeroes the same memory again. :func:`reuse_freed_memory` keeps freed memory
in the heap (``M_MMAP_MAX = 0``, a 2 GiB trim threshold), as CUDA's caching allocator does; the algorithms never
call it (it is process-wide), the ``sb3_dsr.zoo`` and ``rl_zoo3.train`` runs do on CPU unless
``SB3_DSR_MALLOC_TUNING=0`` (jemalloc or tcmalloc through ``LD_PRELOAD`` do the same job).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
from functools import cache
from typing import Any

import torch as th
from torch.nn import functional as F

__all__ = [
    "ConvReLU",
    "conv_relu",
    "cpu_has_native_bf16",
    "enabled",
    "fused_conv_relu_available",
    "reuse_freed_memory",
    "set_enabled",
    "set_malloc_reuse",
]

_OFF = ("0", "false", "no", "off")
_enabled = os.environ.get("SB3_DSR_CPU_FAST_PATH", "1").strip().lower() not in _OFF


def enabled() -> bool:
    """Whether the CPU fast path (native bf16 for ``precision="auto"``, fused convolution + ReLU) is on."""
    return _enabled


def set_enabled(flag: bool) -> bool:
    """Switch the CPU fast path on or off for encoders that have not run yet; returns the previous setting."""
    global _enabled
    previous, _enabled = _enabled, bool(flag)
    return previous


@cache
def cpu_has_native_bf16() -> bool:
    """True where oneDNN runs bf16 convolutions natively (AMX or AVX512-BF16). A property of the machine, not of
    the switch (provenance records it as such)."""
    try:
        return bool(th.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


@cache
def fused_conv_relu_available() -> bool:
    """Whether this torch build has oneDNN's fused convolution + ReLU (the op torch.compile uses on CPU)."""
    return hasattr(th.ops.mkldnn, "_convolution_pointwise") and th.backends.mkldnn.is_available()


class ConvReLU(th.autograd.Function):
    """ReLU(conv(x)) fused into oneDNN's convolution (CPU; no padding, no dilation, one group); the backward is
    the standard one: the ReLU mask from the saved output, then the convolution's backward."""

    @staticmethod
    def forward(ctx: Any, x: th.Tensor, weight: th.Tensor, bias: th.Tensor, stride: int) -> th.Tensor:
        out = th.ops.mkldnn._convolution_pointwise(
            x, weight, bias, [0, 0], [stride, stride], [1, 1], 1, "relu", [None], ""
        )
        ctx.stride = stride
        ctx.save_for_backward(x, weight, out)
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: th.Tensor) -> tuple[th.Tensor | None, ...]:
        x, weight, out = ctx.saved_tensors
        grad_pre = th.ops.aten.threshold_backward(grad_out, out, 0)
        stride = [ctx.stride, ctx.stride]
        # (grad, input, weight, bias sizes, stride, padding, dilation, transposed, output padding, groups, mask)
        grad_x, grad_w, grad_b = th.ops.aten.convolution_backward(
            grad_pre, x, weight, [weight.shape[0]], stride, [0, 0], [1, 1], False, [0, 0], 1, ctx.needs_input_grad[:3]
        )
        return grad_x, grad_w, grad_b, None


def can_fuse(x: th.Tensor) -> bool:
    """Whether an encoder's convolutions on (channels_last) input ``x`` may run fused, decided once per forward:
    the switch is on, ``x`` is on the CPU, the op exists, and for bf16 the CPU runs it natively (without
    AVX-512 oneDNN's fused op has no bf16 kernel and raises; plain convolutions emulate bf16 there)."""
    return (
        _enabled
        and x.device.type == "cpu"
        and fused_conv_relu_available()
        and (x.dtype != th.bfloat16 or cpu_has_native_bf16())
    )


def conv_relu(x: th.Tensor, weight: th.Tensor, bias: th.Tensor, stride: int, fused: bool) -> th.Tensor:
    """``ReLU(conv2d(x, weight, bias, stride))`` (no padding): :class:`ConvReLU` if ``fused`` (see
    :func:`can_fuse`), else the plain path, public torch ops."""
    if fused:
        return ConvReLU.apply(x, weight, bias, stride)
    return F.conv2d(x, weight, bias, stride).relu_()


# --- malloc (opt-in) ---

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
#: glibc's documented defaults (set explicitly, they also fix the thresholds that glibc would otherwise adapt).
_GLIBC_DEFAULT_MMAP_MAX = 65536
_GLIBC_DEFAULT_TRIM_THRESHOLD = 128 * 1024
_applied: bool | None = None


def _mallopt():  # noqa: ANN202
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return None
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return libc


def set_malloc_reuse(enabled: bool) -> bool:
    """Switch glibc's malloc between keeping freed memory (``True``) and its default behaviour (``False``, which
    also returns free heap memory with ``malloc_trim``). For side-by-side benchmarks; returns whether it applied."""
    libc = _mallopt()
    if libc is None:
        return False
    if enabled:
        return bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    applied = bool(libc.mallopt(_M_MMAP_MAX, _GLIBC_DEFAULT_MMAP_MAX))
    applied = bool(libc.mallopt(_M_TRIM_THRESHOLD, _GLIBC_DEFAULT_TRIM_THRESHOLD)) and applied
    libc.malloc_trim(0)
    return applied


def reuse_freed_memory() -> bool:
    """Tune glibc's malloc to keep freed memory, process-wide (idempotent; see the module's docstring). Returns
    whether it is in effect: False off Linux/glibc, with ``SB3_DSR_MALLOC_TUNING=0``, or if ``mallopt`` refuses."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get("SB3_DSR_MALLOC_TUNING", "1").strip().lower() in _OFF:
        return False
    _applied = set_malloc_reuse(True)
    return _applied
