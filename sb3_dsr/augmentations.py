"""DrQ's random-shift augmentation, done batch-wide on the training device."""

from __future__ import annotations

import torch as th


def random_shift(images: th.Tensor, pad: int = 4, generator: th.Generator | None = None) -> th.Tensor:
    """Replicate-pad every image by ``pad`` pixels, then crop it back at an independent random offset.

    Replicate padding followed by a crop at offset ``s`` in ``[0, 2 * pad]`` equals reading the source
    pixel ``clamp(i + s - pad, 0, size - 1)``, so the shift is two ``gather`` calls on index tensors:
    no padded copy is made and any dtype works (uint8 included, which keeps the memory traffic 4x
    smaller than shifting floats).

    :param images: (B, C, H, W) batch, any dtype, on any device.
    :param pad: the largest shift in pixels (DrQ: 4).
    :param generator: optional torch generator on the images' device, for reproducible shifts.
    :return: the shifted batch, same shape, dtype and device.
    """
    if images.dim() != 4:
        raise ValueError(f"random_shift expects a (B, C, H, W) batch, got shape {tuple(images.shape)}")
    if pad == 0:
        return images
    batch, channels, height, width = images.shape
    device = images.device
    shifts = th.randint(0, 2 * pad + 1, (batch, 2), device=device, generator=generator) - pad  # (B, 2)
    rows = (th.arange(height, device=device)[None, :] + shifts[:, :1]).clamp_(0, height - 1)  # (B, H)
    cols = (th.arange(width, device=device)[None, :] + shifts[:, 1:]).clamp_(0, width - 1)  # (B, W)
    out = th.gather(images, 2, rows[:, None, :, None].expand(batch, channels, height, width))
    return th.gather(out, 3, cols[:, None, None, :].expand(batch, channels, height, width))
