"""reuse_freed_memory (sb3_dsr/common/cpu_fast.py): once a program opts in, large blocks come from the heap and
stay there once freed; training alone leaves malloc as it is."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

PROBE = r"""
import ctypes, numpy as np
from sb3_dsr.common.cpu_fast import reuse_freed_memory

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
applied = reuse_freed_memory()
block = np.ones(96 << 20, np.uint8)  # 96 MB, above any mmap threshold
mapped_while_allocated = libc.mallinfo2().hblkhd
del block
print(applied, mapped_while_allocated >= 96 << 20, libc.mallinfo2().fordblks >= 96 << 20)
"""


def run_probe(**env: str) -> list[str]:
    result = subprocess.run(
        [sys.executable, "-c", PROBE], env={**os.environ, **env}, capture_output=True, text=True, check=True
    )
    return result.stdout.split()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_large_blocks_come_from_the_heap_and_are_kept_after_free():
    assert run_probe() == ["True", "False", "True"]  # not mmapped while in use, kept (free in the heap) after
    assert run_probe(SB3_DSR_MALLOC_TUNING="0") == ["False", "True", "False"]  # glibc's default: mmapped, returned


TRAIN_PROBE = r"""
import ctypes, sys
import numpy as np
sys.path.insert(0, "tests/library")
from core_only import make_pixel_env
from sb3_dsr import DrQ
from sb3_dsr.common.cpu_fast import reuse_freed_memory

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2

def mapped() -> bool:
    block = np.ones(96 << 20, np.uint8)
    return libc.mallinfo2().hblkhd >= 96 << 20

model = DrQ("CnnPolicy", make_pixel_env(), buffer_size=100, learning_starts=10, batch_size=4, device="cpu")
model.learn(20)
print(model._n_updates > 0, mapped(), reuse_freed_memory(), mapped())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_training_leaves_malloc_alone_until_the_program_opts_in():
    """``learn()`` on CPU does not change the process's allocator (a 96 MB block is still mmapped after it);
    ``reuse_freed_memory()``, the explicit opt-in, does."""
    result = subprocess.run(
        [sys.executable, "-c", TRAIN_PROBE], capture_output=True, text=True, check=True, cwd=Path(__file__).parents[2]
    )
    assert result.stdout.split() == ["True", "True", "True", "False"]
