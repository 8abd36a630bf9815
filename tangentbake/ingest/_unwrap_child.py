"""A process that unwraps meshes for :func:`tangentbake.ingest.unwrap.unwrap_many`.

``serve(PARENT_PID)``, started by unwrap._in_children (``python -c``, with the folder holding
this package first on the path unless it is there already): reads jobs from standard input and
answers each on the descriptor that was standard output when it started (standard output itself
is pointed at standard error first, so nothing a library prints can corrupt an answer). Each
message is an 8-byte little-endian length and a pickle (unwrap.read_message, write_message): a job is ``("unwrap", (positions,
faces))`` or ``("chart", chunk)`` (unwrap.chart_chunk), an answer ``("ok", (uvs, faces,
vertex_map, report))`` or ``("ok", chart_chunk's result)``, ``("input", problem)`` for an
InputError or ``("internal", text)`` for anything else. End of input ends the process (``os._exit``: nothing of
xatlas is torn down twice). It dies with its parent (Linux), so a stopped bake leaves none behind.
"""

from __future__ import annotations

import os
import sys

from ..io.children import die_with_parent


def serve(parent: int) -> None:
    die_with_parent(parent)
    answers = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    from .unwrap import read_message, run_task, write_message

    jobs = sys.stdin.buffer
    while True:
        job = read_message(jobs)
        if job is None:
            answers.close()
            os._exit(0)
        try:
            answer = run_task(*job)
        except Exception as error:  # handed to the parent, which raises it as an InternalError
            answer = ("internal", f"{type(error).__name__}: {error}")
        write_message(answers, answer)
