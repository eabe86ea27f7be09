"""DrQ's random shift (sb3_dsr/augmentations.py) against numpy's replicate pad and crop."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_dsr.augmentations import random_shift, random_shifts, shifted_copies


def numpy_shift(image: np.ndarray, shift: tuple[int, int], pad: int) -> np.ndarray:
    """Replicate-pad (C, H, W) by ``pad`` and crop back at offset ``shift + pad``."""
    padded = np.pad(image, ((0, 0), (pad, pad), (pad, pad)), mode="edge")
    dy, dx = shift[0] + pad, shift[1] + pad
    return padded[:, dy : dy + image.shape[1], dx : dx + image.shape[2]]


@pytest.mark.parametrize("dtype", [th.uint8, th.float32])
def test_shifted_copies_equal_pad_and_crop(dtype: th.dtype) -> None:
    gen = th.Generator().manual_seed(0)
    images = th.randint(0, 256, (5, 6, 11, 13), generator=gen).to(dtype)
    source = th.tensor([0, 3, 3, 4, 1, 0, 2])
    shifts = random_shifts(len(source), 4, th.device("cpu"), gen)
    copies = shifted_copies(images, (source,), 4, shifts)
    assert copies.shape == (7, 6, 11, 13) and copies.dtype == dtype
    assert copies.is_contiguous(memory_format=th.channels_last)
    for row, (index, shift) in enumerate(zip(source.tolist(), shifts.tolist(), strict=True)):
        np.testing.assert_array_equal(copies[row].numpy(), numpy_shift(images[index].numpy(), shift, 4))
    assert shifts.abs().max() <= 4 and len({tuple(s) for s in shifts.tolist()}) > 1


def test_copies_read_from_a_window_view_with_two_leading_indices() -> None:
    gen = th.Generator().manual_seed(1)
    frames = th.randint(0, 256, (2, 6, 3, 9, 9), dtype=th.uint8, generator=gen)  # (B, frames, c, H, W)
    # Stacks of 2 frames as an overlapping view: window (B, 5 positions, 6 channels, H, W).
    window = frames.as_strided((2, 5, 6, 9, 9), (frames.stride(0), 3 * 81, 81, 9, 1))
    batch, position = th.tensor([1, 0, 1]), th.tensor([4, 2, 0])
    shifts = th.tensor([[1, -2], [0, 0], [-4, 4]])
    copies = shifted_copies(window, (batch, position), 4, shifts)
    for row in range(3):
        stack = window[batch[row], position[row]].numpy()
        np.testing.assert_array_equal(copies[row].numpy(), numpy_shift(stack, tuple(shifts[row].tolist()), 4))


def test_random_shift_is_per_image_and_zero_pad_copies() -> None:
    th.manual_seed(2)
    images = th.arange(4 * 3 * 16 * 16, dtype=th.float32).view(4, 3, 16, 16)
    shifted = random_shift(images, 2)
    assert shifted.shape == images.shape and not th.equal(shifted, images)
    assert th.equal(random_shift(images, 0), images)
    with pytest.raises(ValueError, match=r"\(B, C, H, W\)"):
        random_shift(images[0])
    with pytest.raises(ValueError, match="shifts must have shape"):
        shifted_copies(images, None, 2, th.zeros(3, 2, dtype=th.int64))
