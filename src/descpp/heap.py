"""Keeping freed memory in the process heap (glibc), so that large per-call tensors reuse pages.

glibc serves an allocation above its mmap threshold (128 KiB, rising with use to at most 32 MiB)
with fresh pages from ``mmap`` and unmaps them again when it is freed. A forward pass at
N = 8000 keypoints makes tensors of 8-33 MB, so every call faults tens of thousands of zeroed pages
in again: about 24,000 minor page faults a call for the int8 ORB network on AMD EPYC, 2,400 at
N = 1000. Raising the mmap and trim thresholds keeps those pages in the heap for the next call
(about a tenth of the faults remain). In one set of alternating processes the N = 8000 pass took
0.83-0.92x the time; in a second the spread between processes (±25 %) hid any difference
(docs/runtime.md, ``benchmarks/heap_ab.py``). The price is that the process keeps its peak heap (for the ORB network at
N = 8000 a few hundred MB) instead of returning it to the system between calls.

The thresholds are process-wide: :class:`descpp.Enhancer` raises them on CPU unless told not to
(``retain_memory=False``). Elsewhere than glibc (musl, macOS, Windows) nothing changes.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import platform

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 256 << 20  # allocations below this come from the heap (the ORB network's largest: 33 MB)
TRIM_THRESHOLD = 1 << 30    # free memory at the heap's top is returned to the system only above this

_retained: bool | None = None


def retain_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (once). Returns whether they are
    raised: False where the C library is not glibc or refuses the values."""
    global _retained
    if _retained is None:
        _retained = _set_thresholds()
    return _retained


def _set_thresholds() -> bool:
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
