"""DrQ's random-shift augmentation, done batch-wide on the training device."""

from __future__ import annotations

import torch as th

__all__ = ["center_crop", "crop_shape", "cropped_copies", "random_shift", "random_shifts", "shifted_copies"]


def random_shifts(n: int, pad: int, device: th.device, generator: th.Generator | None = None) -> th.Tensor:
    """``n`` independent (row, column) shifts, uniform integers in ``[-pad, pad]``, shape (n, 2)."""
    return th.randint(0, 2 * pad + 1, (n, 2), device=device, generator=generator) - pad


def shifted_copies(
    images: th.Tensor,
    index: tuple[th.Tensor, ...] | None = None,
    pad: int = 4,
    shifts: th.Tensor | None = None,
    generator: th.Generator | None = None,
) -> th.Tensor:
    """Shifted copies of chosen images: replicate-pad by ``pad`` pixels, crop back at a random offset.

    Pad and crop at offset ``s`` in ``[0, 2 * pad]`` read pixel ``clamp(i + s - pad, 0, size - 1)``: one indexing
    pass, no padded copy, any dtype, written in (H, W, C) order (channels_last, as the encoder reads).

    :param images: (*lead, C, H, W) images, any dtype and strides (e.g. an overlapping view of a window).
    :param index: one (n,) index tensor per leading dimension naming the source of each copy (an image may be
        copied several times); ``None`` copies every image of a (B, C, H, W) batch once.
    :param pad: the largest shift in pixels (DrQ: 4); 0 copies without shifting.
    :param shifts: optional (n, 2) integer (row, column) shifts in ``[-pad, pad]``, drawn when ``None`` (the
        same shift and source twice give two equal copies: one image shown to two encoders).
    :param generator: optional torch generator on the images' device, for reproducible shifts.
    :return: (n, C, H, W), same dtype and device, channels_last memory layout.
    """
    if images.dim() < 4:
        raise ValueError(f"shifted_copies expects images of shape (*lead, C, H, W), got {tuple(images.shape)}")
    lead, (height, width) = images.shape[:-3], images.shape[-2:]
    device = images.device
    if index is None:
        if len(lead) != 1:
            raise ValueError(f"index is required for images with {len(lead)} leading dimensions")
        index = (th.arange(lead[0], device=device),)
    if len(index) != len(lead):
        raise ValueError(f"index has {len(index)} tensors for {len(lead)} leading dimensions of {tuple(images.shape)}")
    n = index[0].numel()
    if shifts is None:
        shifts = random_shifts(n, pad, device, generator)
    elif tuple(shifts.shape) != (n, 2):
        raise ValueError(f"shifts must have shape ({n}, 2), got {tuple(shifts.shape)}")
    rows = (th.arange(height, device=device)[None, :] + shifts[:, :1]).clamp_(0, height - 1)  # (n, H)
    cols = (th.arange(width, device=device)[None, :] + shifts[:, 1:]).clamp_(0, width - 1)  # (n, W)
    pixels_last = images.movedim(-3, -1)  # (*lead, H, W, C), a view
    source = tuple(i.reshape(n, 1, 1) for i in index)
    copies = pixels_last[(*source, rows[:, :, None], cols[:, None, :])]  # (n, H, W, C), contiguous
    return copies.permute(0, 3, 1, 2)  # (n, C, H, W) with channels_last strides


def random_shift(images: th.Tensor, pad: int = 4, generator: th.Generator | None = None) -> th.Tensor:
    """DrQ's random shift of a (B, C, H, W) batch, every image independently by up to ``pad`` pixels (the
    :func:`shifted_copies` of each image once)."""
    if images.dim() != 4:
        raise ValueError(f"random_shift expects a (B, C, H, W) batch, got shape {tuple(images.shape)}")
    return shifted_copies(images, None, pad, generator=generator)


def crop_shape(size: int | tuple[int, int]) -> tuple[int, int]:
    """(height, width) of a crop given as one side or as (height, width)."""
    if isinstance(size, int):
        return size, size
    height, width = size
    return int(height), int(width)


def cropped_copies(
    images: th.Tensor,
    size: int | tuple[int, int],
    n_copies: int = 1,
    offsets: th.Tensor | None = None,
    generator: th.Generator | None = None,
) -> th.Tensor:
    """CURL's and PAD's random crop: ``n_copies`` independent windows of ``size`` (one side or (h, w); the
    references: 84 out of 100) from each image of a (B, C, H, W) batch, copy-major (copy ``k`` of image ``b`` is
    row ``k * B + b``), in one indexing pass like :func:`shifted_copies`: (n_copies * B, C, h, w), channels_last.

    The top-left corner is uniform in ``[0, H - h)`` x ``[0, W - w)``, as both references'
    ``np.random.randint(0, crop_max)`` (0 along a side no larger than the crop), or given as the (n_copies * B, 2)
    integer (top, left) ``offsets``; ``generator`` makes the crops reproducible.
    """
    if images.dim() != 4:
        raise ValueError(f"cropped_copies expects a (B, C, H, W) batch, got shape {tuple(images.shape)}")
    batch, _, height, width = images.shape
    crop_height, crop_width = crop_shape(size)
    if height < crop_height or width < crop_width:
        raise ValueError(
            f"cannot crop {crop_height}x{crop_width} windows from {height}x{width} frames: render the frames at "
            f"least that large (CURL and PAD render 100x100 and crop 84x84)"
        )
    n = n_copies * batch
    device = images.device
    if offsets is None:
        top = th.randint(0, max(height - crop_height, 1), (n, 1), device=device, generator=generator)
        left = th.randint(0, max(width - crop_width, 1), (n, 1), device=device, generator=generator)
        offsets = th.cat([top, left], dim=1)
    elif tuple(offsets.shape) != (n, 2):
        raise ValueError(f"offsets must have shape ({n}, 2), got {tuple(offsets.shape)}")
    rows = offsets[:, :1] + th.arange(crop_height, device=device)[None, :]  # (n, h)
    cols = offsets[:, 1:] + th.arange(crop_width, device=device)[None, :]  # (n, w)
    source = th.arange(batch, device=device).repeat(n_copies).reshape(n, 1, 1)
    copies = images.movedim(1, -1)[source, rows[:, :, None], cols[:, None, :]]  # (n, h, w, C)
    return copies.permute(0, 3, 1, 2)


def center_crop(images: th.Tensor, size: int | tuple[int, int]) -> th.Tensor:
    """The central window of ``size`` (one side or (h, w)) of (..., H, W) images, as a view: what CURL and PAD
    act on. The corner is ``((H - h) // 2, (W - w) // 2)``, the references' centre crop; images of exactly the
    crop's size come back unchanged.
    """
    height, width = images.shape[-2:]
    crop_height, crop_width = crop_shape(size)
    if height < crop_height or width < crop_width:
        raise ValueError(f"cannot centre-crop {crop_height}x{crop_width} from {height}x{width} images")
    top, left = (height - crop_height) // 2, (width - crop_width) // 2
    return images[..., top : top + crop_height, left : left + crop_width]
