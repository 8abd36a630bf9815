"""A process that runs xatlas tasks for :mod:`tangentbake.ingest.unwrap_workers`.

``serve(PARENT_PID)``, started by unwrap_workers (``python -c``, with the folder holding this
package first on the path unless it is there already): reads jobs from standard input and
answers each on the descriptor that was standard output when it started (standard output itself
is pointed at standard error first, so nothing a library prints can corrupt an answer). Each
message is an 8-byte little-endian length and a pickle (unwrap_workers.read_message,
write_message): a job is ``(kind, payload)`` for unwrap.run_task (``"unwrap"`` (positions,
faces), ``"chart"`` a chunk, ``"pack"`` the joint pack's arguments), an answer run_task's
``("ok", result)`` or ``("input", problem)`` for an InputError, or ``("internal", text)`` for
anything else. End of input ends the process (``os._exit``: nothing of xatlas is torn down
twice). It dies with its parent (Linux), so a stopped bake leaves none behind.

``TANGENTBAKE_CHILD_FAULTS``, when set, names a file holding a count: while it is above zero,
each job takes one from it and the child (or unwrap_workers' forked copy) stops itself with
SIGSEGV instead of answering (the tests' stand-in for a crash inside xatlas, which the parent
must survive).
"""

from __future__ import annotations

import os
import sys

from ..io.children import die_with_parent


def fault() -> bool:
    """True when this job is to crash (TANGENTBAKE_CHILD_FAULTS's count taken down by one)."""
    path = os.environ.get("TANGENTBAKE_CHILD_FAULTS")
    if not path:
        return False
    import fcntl

    with open(path, "r+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        left = int(handle.read().strip() or 0)
        if left <= 0:
            return False
        handle.seek(0)
        handle.truncate()
        handle.write(str(left - 1))
        handle.flush()
    return True


def serve(parent: int) -> None:
    die_with_parent(parent)
    answers = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    from . import unwrap_workers
    from .unwrap import run_task

    unwrap_workers.IN_CHILD = True
    jobs = sys.stdin.buffer
    while True:
        job = unwrap_workers.read_message(jobs)
        if job is None:
            answers.close()
            os._exit(0)
        if fault():
            import faulthandler
            import signal

            faulthandler.disable()  # a crash planned by a test need not print a traceback
            os.kill(os.getpid(), signal.SIGSEGV)
        try:
            answer = run_task(*job)
        except Exception as error:  # handed to the parent, which raises it as an InternalError
            answer = ("internal", f"{type(error).__name__}: {error}")
        unwrap_workers.write_message(answers, answer)
