"""Memory settings for the command-line process: reuse freed memory, no huge-page advice.

The pipeline allocates many short-lived arrays of tens of megabytes. glibc serves each one with a
fresh mmap and unmaps it on free, so every temporary is page-faulted and zero-filled again by the
kernel: on a 1M-triangle bake that was half the wall time (1.27 s of system time out of 2.4 s).
With mmap disabled and trimming raised, freed blocks are reused from the heap and the system
time drops to 0.15 s.

numpy also asks the kernel for transparent huge pages on large arrays (madvise). Where THP runs
in "madvise" mode with "madvise" defrag, a first touch may stall in memory compaction: the same
1M-triangle bake took 1.08-1.63 s with the advice and 1.08-1.13 s without it, and a 1M-triangle
preview spent 0.47-1.19 s in the kernel against 0.18-0.24 s. The arrays here are streamed a few
times, so the fewer TLB misses of huge pages buy little.

Only the CLI calls :func:`tune_process_memory`; importing the library changes nothing.
"""

from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4


def keep_freed_memory() -> bool:
    """Tune glibc malloc for this process; returns False where that is not possible."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        # The symbols already loaded into this process (libc is), without find_library's
        # ldconfig subprocess.
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # musl and other C libraries have no mallopt
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(M_MMAP_MAX, 0) == 1
    ok &= mallopt(M_TRIM_THRESHOLD, 2**31 - 1) == 1
    return bool(ok)


def no_huge_page_advice() -> None:
    """Stop numpy from advising transparent huge pages (see the module notes)."""
    if "numpy" not in sys.modules:
        # numpy reads this when it is imported; setting it also reaches worker processes.
        os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
        return
    for module in ("numpy._core.multiarray", "numpy.core.multiarray"):
        try:  # private numpy API, hence the guard
            switch = getattr(__import__(module, fromlist=["_set_madvise_hugepage"]), "_set_madvise_hugepage")
        except (ImportError, AttributeError):
            continue
        switch(False)
        return


def tune_process_memory() -> None:
    """Both settings, for a process that is about to run a pipeline."""
    keep_freed_memory()
    no_huge_page_advice()
