"""The CPU fast path (sb3_dsr/common/cpu_fast.py) beside the plain path: same function, same gradients, one switch."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_dsr.common import cpu_fast
from sb3_dsr.drq.policies import PixelEncoder, resolve_autocast_dtype

SPACE = spaces.Box(0, 255, (6, 20, 20), np.uint8)


@pytest.fixture
def fast_path_off():
    previous = cpu_fast.set_enabled(False)
    yield
    cpu_fast.set_enabled(previous)


def _forward_backward(encoder: PixelEncoder, observations: th.Tensor) -> tuple[th.Tensor, list[th.Tensor]]:
    encoder.zero_grad(set_to_none=True)
    out = encoder(observations)
    (out * th.linspace(-1, 1, out.numel()).view_as(out)).sum().backward()
    return out.detach(), [p.grad.clone() for p in encoder.parameters()]


@pytest.mark.skipif(not cpu_fast.fused_conv_relu_available(), reason="this torch build has no oneDNN fused op")
def test_fused_and_plain_paths_compute_the_same_function_and_gradients():
    """fp32 on CPU: the fused conv+ReLU (on by default) and the plain ``F.conv2d().relu_()`` give the same latents
    and parameter gradients; the fused op is what runs while the switch is on."""
    th.manual_seed(0)
    observations = th.randint(0, 256, (5, *SPACE.shape), dtype=th.uint8)
    encoder = PixelEncoder(SPACE, features_dim=16, precision="fp32")
    probe = encoder.scale_input(observations, th.float32)
    assert cpu_fast.enabled() and cpu_fast.can_fuse(probe)
    fast_out, fast_grads = _forward_backward(encoder, observations)
    previous = cpu_fast.set_enabled(False)
    try:
        assert not cpu_fast.can_fuse(probe)
        plain_out, plain_grads = _forward_backward(encoder, observations)
    finally:
        cpu_fast.set_enabled(previous)
    th.testing.assert_close(fast_out, plain_out, rtol=1e-5, atol=1e-5)
    for fast, plain in zip(fast_grads, plain_grads, strict=True):
        th.testing.assert_close(fast, plain, rtol=1e-4, atol=1e-5)


def test_conv_relu_plain_path_is_relu_of_conv(fast_path_off):
    """With the switch off, nothing fuses and :func:`conv_relu` is exactly the public ops."""
    x = th.randn(2, 3, 9, 9).to(memory_format=th.channels_last)
    weight, bias = th.randn(4, 3, 3, 3), th.randn(4)
    expected = th.nn.functional.conv2d(x, weight, bias, 2).clamp_min(0)
    assert not cpu_fast.can_fuse(x)
    assert th.equal(cpu_fast.conv_relu(x, weight, bias, 2, cpu_fast.can_fuse(x)), expected)


def test_the_switch_sends_auto_precision_to_fp32_on_cpu(fast_path_off):
    """Off, ``precision="auto"`` is fp32 on CPU whatever the CPU has; an explicit ``"bf16"`` is still bf16."""
    assert resolve_autocast_dtype("auto", th.device("cpu")) is None
    assert resolve_autocast_dtype("bf16", th.device("cpu")) is th.bfloat16


def test_on_by_default_only_where_bf16_is_native():
    """On (the default), ``"auto"`` picks bf16 exactly where the CPU runs it natively (where it measured faster)."""
    expected = th.bfloat16 if cpu_fast.cpu_has_native_bf16() else None
    assert cpu_fast.enabled() and resolve_autocast_dtype("auto", th.device("cpu")) is expected


def test_the_environment_variable_is_the_switch():
    """``SB3_DSR_CPU_FAST_PATH=0`` at start-up turns the path off (unset, it is on: the tests above)."""
    code = "from sb3_dsr.common import cpu_fast; print(cpu_fast.enabled())"
    env = {**os.environ, "SB3_DSR_CPU_FAST_PATH": "0"}
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "False"
