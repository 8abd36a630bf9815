"""Child processes: what every child does first, and how a parent runs one and reads its end.

* :func:`die_with_parent`: the mesh reader child, the unwrap children and batch's workers each
  call it on start, so a bake or batch that is stopped (a time-out, Ctrl-C, a killed parent)
  leaves no process behind.
* :func:`run_captured`: one child to completion with a time limit, its standard output returned
  and its standard error captured (native readers print on both, which would break ``--json``).
* :func:`last_line` and :func:`signal_name`: what a failed child's message quotes, the last line
  it printed on its captured standard error and the name of the signal that stopped it.

Only the standard library is imported, and only what a child needs at module level: a child
must start fast."""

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


def signal_name(number: int) -> str:
    """``SIGSEGV`` for 11; ``signal 99`` for a number the platform does not name."""
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def last_line(captured, limit: int = 4096) -> str:
    """The last non-empty line of a child's captured output (a binary file object), read from its
    last ``limit`` bytes; "" when it printed nothing."""
    end = captured.seek(0, 2)
    captured.seek(max(0, end - limit))
    lines = captured.read().decode("utf-8", "replace").strip().splitlines()
    return lines[-1].strip() if lines else ""


def run_captured(command: list[str], timeout: float):
    """Run ``command`` to completion, standard input closed: (exit code, its standard output as
    bytes, the last line of its standard error). A negative exit code is the signal that stopped
    it. Raises subprocess.TimeoutExpired after ``timeout`` seconds (the child is killed) and
    OSError when it cannot start."""
    import subprocess
    import tempfile

    with tempfile.TemporaryFile() as stderr:
        child = subprocess.run(
            command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=stderr, timeout=timeout, check=False
        )
        return child.returncode, child.stdout, last_line(stderr)
