"""Where SVEA's overlay gets natural video from: a source that a package above the library registers.

``import envs`` registers its offline footage and DAVIS 2017 loader (:func:`envs.videos.resized_videos`); any
callable with that signature can be registered, or given to ``FootageOverlay(source=...)``. Imports nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["FootageSource", "footage_source", "register_footage_source"]

#: ``source(split, (height, width), davis_dir, num_videos, video_set)`` -> the videos of the split, each an
#: (frames, height, width, 3) uint8 array.
FootageSource = Callable[[str, tuple[int, int], Any, "int | None", str], Sequence[Any]]

_source: FootageSource | None = None


def register_footage_source(source: FootageSource | None) -> FootageSource | None:
    """Make ``source`` the footage of the overlays that name none (None unregisters); returns the previous one."""
    global _source
    if source is not None and not callable(source):
        raise TypeError(
            f"a footage source is a callable (split, size, davis_dir, num_videos, video_set), not {source!r}"
        )
    previous, _source = _source, source
    return previous


def footage_source() -> FootageSource:
    """The registered source, or an error that says how to get one."""
    if _source is None:
        raise LookupError(
            "SVEA's strong_augmentation='overlay' needs natural video and no footage source is registered: "
            "import envs (sb3-dsr's 'envs' extra: pip install \"sb3-dsr[envs]\") to use its footage, or pass "
            "strong_augmentation_kwargs=dict(source=<callable>) / register_footage_source(<callable>) "
            "(see sb3_dsr.svea.footage)."
        )
    return _source
