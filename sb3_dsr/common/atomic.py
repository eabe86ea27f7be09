"""Atomic file writes: every file sb3-dsr writes is either the old one or the complete new one, never half.

All writers go through :func:`atomic_path`: the payload is streamed to a temporary file beside the target, flushed
to disk, then renamed over the target with ``os.replace`` (atomic on POSIX and Windows within one file system). A
killed process leaves at most a temporary file, which :func:`is_temporary` recognises.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "TEMPORARY_MARKER",
    "atomic_path",
    "copy_atomic",
    "is_temporary",
    "link_or_copy",
    "link_or_copy_atomic",
    "temporary_path",
    "write_json_atomic",
    "write_text_atomic",
]

#: Part of every temporary file name that :func:`atomic_path` creates.
TEMPORARY_MARKER = ".tmp-"


def _target(path: str | os.PathLike, suffix: str) -> Path:
    target = Path(path)
    return target.with_suffix(suffix) if suffix and target.suffix == "" else target


def temporary_path(path: str | os.PathLike, suffix: str = "") -> Path:
    """The temporary file that :func:`atomic_path` writes for ``path`` in this process: ``.<name>.tmp-<pid><suffix>``
    beside it, hidden, unique per process and ending in ``suffix`` (also added to a target without one), so that
    writers that append a suffix themselves (SB3's ``save`` adds ``.zip``, NumPy's ``savez`` ``.npz``) keep it."""
    target = _target(path, suffix)
    return target.with_name(f".{target.name}{TEMPORARY_MARKER}{os.getpid()}{suffix}")


def is_temporary(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a temporary file of :func:`atomic_path` (left behind only by a killed process)."""
    name = Path(path).name
    return name.startswith(".") and TEMPORARY_MARKER in name


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (:func:`temporary_path`; the folder is created if needed); when the
    block ends without an error, flush that file and rename it over the target in one atomic step. On an error
    the temporary file is deleted and the target is left as it was."""
    target = _target(path, suffix)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(target, suffix)
    try:
        yield tmp
        with open(tmp, "rb") as file:
            os.fsync(file.fileno())
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json_atomic(path: str | os.PathLike, payload: Any) -> None:
    """Replace ``path`` with ``payload`` as indented JSON atomically."""
    write_text_atomic(path, json.dumps(payload, indent=1))


def copy_atomic(source: str | os.PathLike, destination: str | os.PathLike) -> None:
    """Copy the contents of ``source`` over ``destination`` atomically."""
    with atomic_path(destination) as tmp:
        shutil.copyfile(source, tmp)


def link_or_copy(source: str | os.PathLike, destination: str | os.PathLike) -> None:
    """Hard-link ``source`` as ``destination`` where the file system allows it, else copy it (not atomic:
    ``destination`` is expected to be a fresh name, e.g. a temporary one)."""
    destination = Path(destination)
    destination.unlink(missing_ok=True)
    try:
        os.link(source, destination)
    except OSError:  # another file system, or one without hard links
        shutil.copyfile(source, destination)


def link_or_copy_atomic(source: str | os.PathLike, destination: str | os.PathLike) -> None:
    """Make ``destination`` a hard link to (or else a copy of) ``source``, replacing it atomically; nothing is done
    when the two already are the same file. (A link stays valid when ``source`` is later replaced by a rename.)"""
    destination = Path(destination)
    if destination.exists() and os.path.samefile(source, destination):
        return
    with atomic_path(destination) as tmp:
        link_or_copy(source, tmp)
