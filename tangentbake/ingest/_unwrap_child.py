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

``TANGENTBAKE_CHILD_FAULTS`` (unwrap_workers.fault) makes a job crash on purpose, for the tests.
"""

from __future__ import annotations

import os
import sys

from ..io.children import die_with_parent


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
        if unwrap_workers.fault():
            unwrap_workers.crash()
        try:
            answer = run_task(*job)
        except Exception as error:  # handed to the parent, which raises it as an InternalError
            answer = ("internal", f"{type(error).__name__}: {error}")
        unwrap_workers.write_message(answers, answer)
