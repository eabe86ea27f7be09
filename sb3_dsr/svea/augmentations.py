"""SVEA's strong augmentations of stacked frames: random convolution, and overlay with frames of natural video.

Both map uint8 pixels (B, 3k, H, W) (k stacked RGB frames, frame-major) to uint8 pixels of the same shape, rounded
from the float result, batch-wide on the training device.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from torch.nn import functional as F

from sb3_dsr.svea.footage import FootageSource, footage_source

__all__ = [
    "OVERLAY_ALPHA",
    "OVERLAY_OPTIONS",
    "STRONG_AUGMENTATIONS",
    "FootageOverlay",
    "RandomConvolution",
    "frame_channels_of",
    "make_strong_augmentation",
    "overlay",
    "random_conv",
]

#: Names of the built-in strong augmentations (``SVEA(strong_augmentation=...)``).
STRONG_AUGMENTATIONS = ("conv", "overlay")
#: Weight of the overlaid image (DMC-GB's ``random_overlay``: 0.5).
OVERLAY_ALPHA = 0.5
#: The ``strong_augmentation_kwargs`` of "overlay" (:class:`FootageOverlay`'s arguments).
OVERLAY_OPTIONS = "alpha, split, davis_dir, num_videos, video_set, source"

StrongAugmentation = Callable[[th.Tensor], th.Tensor]


def _check_rgb_frames(images: th.Tensor, name: str) -> tuple[int, int, int, int]:
    """(B, k, H, W) of a batch of k stacked RGB frames, or an error that names the alternatives."""
    if images.dim() != 4 or images.shape[1] % 3 != 0:
        raise ValueError(
            f"{name} expects (B, 3k, H, W) stacked RGB frames, got shape {tuple(images.shape)}: it blends RGB "
            "images; use strong_augmentation='conv' (any channels) or a callable for other observations."
        )
    batch, channels, height, width = images.shape
    return batch, channels // 3, height, width


def _to_pixels(values: th.Tensor) -> th.Tensor:
    """Float pixel values in [0, 255] -> uint8 (rounded), the encoder's input dtype."""
    return values.round_().clamp_(0, 255).to(th.uint8)


def frame_channels_of(images: th.Tensor, frame_channels: int | None = None) -> int:
    """Channels of one frame of a (B, C, H, W) stack: ``frame_channels`` if given, else 3 (RGB frames) when C is
    a multiple of 3, else C (the image is one frame)."""
    channels = images.shape[1]
    if frame_channels is None:
        frame_channels = 3 if channels % 3 == 0 else channels
    if frame_channels < 1 or channels % frame_channels != 0:
        raise ValueError(f"{channels} channels do not split into frames of frame_channels={frame_channels}")
    return frame_channels


def random_conv(
    images: th.Tensor,
    weights: th.Tensor | None = None,
    generator: th.Generator | None = None,
    frame_channels: int | None = None,
) -> th.Tensor:
    """Random convolution (DMC-GB's ``random_conv``, after Lee et al. 2020, https://arxiv.org/abs/1910.05396).

    Each image of the batch draws one 3x3 kernel from RGB to RGB (standard-normal, no bias), applied to every frame
    of its stack: ``255 * sigmoid(conv(x / 255, W_b))``, replicate-padded by 1, all images in one grouped convolution.

    :param images: (B, C, H, W) uint8 stacks of frames of ``c`` channels (3: RGB).
    :param weights: optional (B, c, c, 3, 3) kernels (out, in, rows, columns per image); drawn when None.
    :param generator: optional torch generator on the images' device, for reproducible kernels.
    :param frame_channels: ``c``, the channels of one frame (None: :func:`frame_channels_of`).
    """
    if images.dim() != 4:
        raise ValueError(f"random_conv expects a (B, C, H, W) batch, got shape {tuple(images.shape)}")
    batch, channels, height, width = images.shape
    c = frame_channels_of(images, frame_channels)
    frames = channels // c
    if weights is None:
        weights = th.randn((batch, c, c, 3, 3), device=images.device, generator=generator)
    elif tuple(weights.shape) != (batch, c, c, 3, 3):
        raise ValueError(f"weights must have shape ({batch}, {c}, {c}, 3, 3), got {tuple(weights.shape)}")
    # (B, k*c, H, W) -> (k, B*c, H, W): the frames are the convolution's batch, image b's channels its group b.
    x = images.float().div_(255.0).reshape(batch, frames, c, height, width).transpose(0, 1)
    x = F.pad(x.reshape(frames, batch * c, height, width), (1, 1, 1, 1), mode="replicate")
    out = F.conv2d(x, weights.reshape(batch * c, c, 3, 3).to(x.dtype), groups=batch)  # (k, B*c, H, W)
    out = th.sigmoid(out).mul_(255.0).reshape(frames, batch, c, height, width).transpose(0, 1)
    return _to_pixels(out.reshape(batch, channels, height, width))


def overlay(images: th.Tensor, backgrounds: th.Tensor, alpha: float = OVERLAY_ALPHA) -> th.Tensor:
    """Overlay (DMC-GB's ``random_overlay``): ``(1 - alpha) * x + alpha * background``, one (B, 3, H, W) uint8
    background per image of the batch, over every frame of its stack."""
    batch, frames, height, width = _check_rgb_frames(images, "overlay")
    if tuple(backgrounds.shape) != (batch, 3, height, width):
        raise ValueError(f"backgrounds must have shape ({batch}, 3, {height}, {width}), got {tuple(backgrounds.shape)}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"overlay alpha must be in [0, 1], got {alpha}")
    mixed = (1.0 - alpha) * images.float() + alpha * backgrounds.float().repeat(1, frames, 1, 1)
    return _to_pixels(mixed)


class RandomConvolution:
    """:func:`random_conv` as a strong augmentation (SVEA's default in DMC-GB's code), its kernels drawn from
    torch's global generator (so a seeded model draws the same ones)."""

    def __init__(self, frame_channels: int | None = None) -> None:
        self.frame_channels = frame_channels

    def __call__(self, images: th.Tensor) -> th.Tensor:
        return random_conv(images, frame_channels=self.frame_channels)

    def __repr__(self) -> str:
        return f"RandomConvolution(frame_channels={self.frame_channels})"


class FootageOverlay:
    """Overlay with frames of natural video (:func:`overlay`), the stand-in for DMC-GB's Places365 images.

    Each image gets a frame drawn uniformly from all frames of the videos of ``split``, resized to its size; they
    are loaded on the first call for each image size and device and kept there (a few MB at 84x84).

    :param alpha: weight of the overlaid frame (DMC-GB: 0.5).
    :param split: ``"train"`` (default: the evaluation's test videos stay unseen) or ``"test"``.
    :param davis_dir: DAVIS 2017 root; None reads ``$DAVIS_DIR``, else the offline footage.
    :param num_videos: the first ``num_videos`` videos of the split (None: all).
    :param video_set: the offline set without DAVIS: ``"footage"`` or ``"photos"``.
    :param source: where the videos come from (:data:`~sb3_dsr.svea.footage.FootageSource`); None: the registered
        one (``import envs`` registers its footage).
    """

    def __init__(
        self,
        alpha: float = OVERLAY_ALPHA,
        split: str = "train",
        davis_dir: str | os.PathLike | None = None,
        num_videos: int | None = None,
        video_set: str = "footage",
        source: FootageSource | None = None,
    ) -> None:
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"overlay alpha must be in [0, 1], got {alpha}")
        if split not in ("train", "test"):
            raise ValueError(f"overlay split={split!r} is not a video split: use 'train' or 'test'")
        self.alpha, self.split, self.davis_dir = alpha, split, davis_dir
        self.num_videos, self.video_set = num_videos, video_set
        if source is None:
            footage_source()  # refused now, not at the first overlay, when no source is registered
        self.source = source
        self._frames: dict[tuple[int, int, str], th.Tensor] = {}

    def frames(self, height: int, width: int, device: th.device) -> th.Tensor:
        """All frames of the split at (height, width) on ``device``: (N, 3, height, width) uint8."""
        key = (height, width, str(device))
        if key not in self._frames:
            source = self.source if self.source is not None else footage_source()
            videos = source(self.split, (height, width), self.davis_dir, self.num_videos, self.video_set)
            stacked = np.concatenate([np.asarray(video) for video in videos])  # (N, H, W, 3)
            self._frames[key] = th.as_tensor(stacked, device=device).permute(0, 3, 1, 2).contiguous()
        return self._frames[key]

    def __call__(self, images: th.Tensor) -> th.Tensor:
        batch, _, height, width = _check_rgb_frames(images, "FootageOverlay")
        frames = self.frames(height, width, images.device)
        chosen = th.randint(0, frames.shape[0], (batch,), device=images.device)
        return overlay(images, frames[chosen], self.alpha)

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_frames": {}}  # the frames are reloaded, not pickled

    def __repr__(self) -> str:
        return f"FootageOverlay(alpha={self.alpha}, split={self.split!r}, video_set={self.video_set!r})"


def make_strong_augmentation(
    augmentation: str | StrongAugmentation, kwargs: dict[str, Any] | None = None
) -> StrongAugmentation:
    """The strong augmentation named ``augmentation`` (:data:`STRONG_AUGMENTATIONS`) built with ``kwargs``, or a
    user's callable as it is (mapping a (B, C, H, W) uint8 batch to one of the same shape and dtype)."""
    kwargs = dict(kwargs or {})
    if callable(augmentation):
        if kwargs:
            raise ValueError(
                f"strong_augmentation_kwargs {sorted(kwargs)} configure the built-in augmentations; a callable "
                "strong_augmentation takes none (build it with its arguments instead)"
            )
        return augmentation
    builders = {"conv": (RandomConvolution, "frame_channels"), "overlay": (FootageOverlay, OVERLAY_OPTIONS)}
    if augmentation in builders:
        builder, options = builders[augmentation]
        try:
            return builder(**kwargs)
        except TypeError as error:
            raise ValueError(
                f"strong_augmentation={augmentation!r}: {error}; its strong_augmentation_kwargs are {options}"
            ) from None
    raise ValueError(
        f"unknown strong_augmentation {augmentation!r}: choose one of {STRONG_AUGMENTATIONS} or pass a callable "
        "that maps a (B, C, H, W) uint8 batch to one of the same shape"
    )
