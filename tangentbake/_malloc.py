"""Keep freed memory in the process heap for the command-line process.

The pipeline allocates many short-lived arrays of tens of megabytes. glibc serves each one with a
fresh mmap and unmaps it on free, so every temporary is page-faulted and zero-filled again by the
kernel: on a 1M-triangle bake that was half the wall time (1.27 s of system time out of 2.4 s).
With mmap disabled and trimming raised, freed blocks are reused from the heap and the system
time drops to 0.15 s. Only the CLI calls this; importing the library changes nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4


def keep_freed_memory() -> bool:
    """Tune glibc malloc for this process; returns False where that is not possible."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and other C libraries have no mallopt
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(M_MMAP_MAX, 0) == 1
    ok &= mallopt(M_TRIM_THRESHOLD, 2**31 - 1) == 1
    return bool(ok)
