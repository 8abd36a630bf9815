"""What every child process of the tool does first: die with the process that started it.

The mesh reader child, the unwrap children and batch's workers each call :func:`die_with_parent`
on start, so a bake or batch that is stopped (a time-out, Ctrl-C, a killed parent) leaves no
process behind. Only the standard library is imported: a child must start fast."""

from __future__ import annotations

import os
import signal
import sys


def die_with_parent(parent: int, sig: int = signal.SIGKILL, exit_code: int = 1) -> None:
    """Get ``sig`` when the process ``parent`` dies (Linux's PR_SET_PDEATHSIG; elsewhere nothing
    is set and the caller relies on its pipe's end of file); exit with ``exit_code`` at once
    when ``parent`` is already gone (the death signal would never come)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, sig, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:
        os._exit(exit_code)
