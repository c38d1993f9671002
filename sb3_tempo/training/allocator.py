"""Keep freed memory in the process instead of handing it back to the OS (glibc's ``mallopt``).

The 2 x 1024 discriminators' largest matrices are ~31 MB (the global net's first layer on a
60-frame window): every update allocates gradients and temporaries of that size and frees them.
glibc returns such blocks to the OS at once (``mmap``/``munmap``, and a thread's arena drops an
emptied heap), so the next update touches fresh pages and pays a page fault per 4 KB page:
on the CPU that is a fifth of a run4 update (``benchmarks/disc_update.py --allocator``).
:func:`keep_freed_memory` makes glibc keep those blocks for reuse. It changes the whole process,
so the library never calls it on import: ``sb3-tempo train``, the experiment runner and the
speed benchmarks call it before building anything; call it at the top of your own script.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

# glibc's <malloc.h> parameter numbers
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_ARENA_MAX = -8
#: The largest mmap threshold glibc accepts on 64-bit (``DEFAULT_MMAP_THRESHOLD_MAX``).
MMAP_THRESHOLD = 32 * 1024 * 1024
#: Free memory at the top of the heap that glibc keeps before trimming.
TRIM_THRESHOLD = 1024**3

_applied = False


def keep_freed_memory() -> bool:
    """Make glibc keep freed blocks for reuse: blocks up to 32 MiB come from the heap, the heap
    is trimmed only past 1 GiB of free top, and all threads share one arena (so a background
    thread's freed heap is not unmapped). Call it before starting threads; calling again does
    nothing. Returns whether the settings are in force (``False`` off glibc, e.g. macOS).
    """
    global _applied
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    settings = ((_M_ARENA_MAX, 1), (_M_MMAP_THRESHOLD, MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
    _applied = all(mallopt(parameter, value) == 1 for parameter, value in settings)
    return _applied


__all__ = ["MMAP_THRESHOLD", "TRIM_THRESHOLD", "keep_freed_memory"]
