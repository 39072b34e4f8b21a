"""Process settings for a control loop that allocates large arrays every tick.

A point cloud of 10,000 points gives (K, M) distance arrays of ~1.2 MB per tick. glibc's
``malloc`` serves such a block with a fresh ``mmap`` and returns it with ``munmap`` when it
is freed, so every tick pays a page fault per 4 KiB page it writes: measured here, two fresh
(15, 10000) float64 arrays filled once cost ~830 µs, the same arrays reused ~65 µs.
:func:`keep_heap` raises glibc's mmap threshold to its maximum and turns heap trimming off,
so freed blocks stay mapped and the next tick reuses them (~90 µs for the same two fresh
arrays). The process's resident size then stays at its high-water mark instead of breathing
with each tick, which is what a real-time loop wants anyway (docs/architecture.md §2).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["keep_heap"]

# glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# glibc caps the mmap threshold at 32 MiB on 64-bit (DEFAULT_MMAP_THRESHOLD_MAX).
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024
# Trim the heap top only when this much is free at its end.
_TRIM_THRESHOLD = 512 * 1024 * 1024

_applied: bool | None = None


def keep_heap() -> bool:
    """Keep large freed blocks in the heap for reuse (glibc only; idempotent).

    Returns:
        True when glibc accepted both settings; False elsewhere (another libc, another
        platform), where nothing is changed.
    """
    global _applied
    if _applied is None:
        _applied = False
        if sys.platform.startswith("linux"):
            name = ctypes.util.find_library("c")
            libc = ctypes.CDLL(name) if name else None
            mallopt = getattr(libc, "mallopt", None)
            if mallopt is not None:
                mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
                mallopt.restype = ctypes.c_int
                ok_mmap = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) == 1
                ok_trim = mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD) == 1
                _applied = ok_mmap and ok_trim
    return _applied
