"""Run the per-file tasks on a Dask distributed cluster (``--scheduler tcp://HOST:PORT``).

The parent does exactly what it does for a local run (walk, hash, manifest, report, progress);
only the executor differs. Each Dask task runs ``worker.run_task`` in a worker *subprocess* owned
by the Dask worker thread (pool.IsolatedRunner), not in the Dask worker itself, because:

* a file that hangs or crashes must cost that file only: a Dask worker thread cannot be
  interrupted, and a segfault in a parser would take the whole Dask worker (and its other
  tasks) down;
* --timeout, --max-memory and --max-tasks-per-child then mean the same as locally, and the
  environment of the subprocess (one BLAS thread, fixed hash seed) is the same, so outputs are
  byte-identical to a local run.

SRC and OUT must be visible at the same paths on every Dask worker (a shared file system); the
task carries absolute paths, not file contents. ``distributed`` is an optional extra
(``pip install 'tangentbake[cluster]'``) imported only here.
"""

from __future__ import annotations

import socket
import threading
import time
import uuid

from ..errors import MissingDependency, OptionsError
from .worker import error_record

_local = threading.local()


def _cluster_task(task: dict, timeout, max_memory: int, max_tasks_per_child: int) -> dict:
    """Runs on a Dask worker: the file in this thread's isolated worker subprocess."""
    from .pool import IsolatedRunner

    settings = (timeout, max_memory, max_tasks_per_child)
    runner = getattr(_local, "runner", None)
    if runner is None or getattr(_local, "settings", None) != settings:
        if runner is not None:
            runner.close()
        runner = _local.runner = IsolatedRunner(timeout, max_memory, max_tasks_per_child)
        _local.settings = settings
    started = runner.pool.workers_started
    result = runner.run(task)
    result["workers_started"] = runner.pool.workers_started - started
    return result


def import_distributed():
    """The ``distributed`` module, or MissingDependency naming the ``cluster`` extra (the batch
    command calls this before any work, so a missing extra is a usage error)."""
    try:
        import distributed
    except ImportError:
        raise MissingDependency("distributed", "batch --scheduler", extra="cluster") from None
    return distributed


def check_scheduler(address: str):
    """The distributed module, once ``address`` is well-formed and (for tcp://) accepts a
    connection; an OptionsError or MissingDependency otherwise. Called before the batch creates
    anything in its output folder, so a bad --scheduler leaves nothing behind."""
    distributed = import_distributed()
    if not address.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://", "ucx://")):
        raise OptionsError(f"--scheduler {address}: expected an address like tcp://HOST:PORT")
    if address.startswith("tcp://"):
        # A refused connection is known at once; distributed would keep retrying for its timeout.
        host, _, port = address[len("tcp://") :].rpartition(":")
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
        except (OSError, ValueError) as error:
            raise OptionsError(f"--scheduler {address}: cannot connect to the Dask scheduler ({error})") from None
    return distributed


def run_on_cluster(address: str, tasks: list[dict], options, on_result, should_stop, on_tick) -> tuple[int, int]:
    """Submit every task to the scheduler at ``address``; returns (tasks not finished, workers started)."""
    distributed = check_scheduler(address)
    try:
        client = distributed.Client(address, timeout="20s", set_as_default=False)
    except (OSError, TimeoutError) as error:
        raise OptionsError(f"--scheduler {address}: cannot connect to the Dask scheduler ({error})") from None
    workers_started = 0
    try:
        token = uuid.uuid4().hex[:8]
        futures = {}
        for index, task in enumerate(tasks):
            future = client.submit(
                _cluster_task,
                task,
                options.timeout,
                options.max_memory,
                options.max_tasks_per_child,
                key=f"tangentbake-batch-{token}-{index}",
                pure=False,
                # A task is one file: retrying a file whose worker died would only kill another.
                retries=0,
            )
            futures[future] = task
        pending = set(futures)
        with client.as_current():  # as_completed looks for a current client; we never set a global one
            completed = distributed.as_completed(list(futures))
        while pending and not should_stop():
            # Polling (not a blocking iterator) so progress and interrupts are handled meanwhile.
            done = completed.next_batch(block=False) if completed.has_ready() else []
            if not done:
                time.sleep(0.05)
            for future in sorted(done, key=lambda f: f.key):
                pending.discard(future)
                task = futures[future]
                try:
                    result = future.result()
                    workers_started += result.pop("workers_started", 0)
                except Exception as error:  # noqa: BLE001 - a Dask-side failure is this file's failure
                    result = {
                        "status": "failed",
                        "summary": None,
                        "files": [],
                        "validation": None,
                        "seconds": None,
                        "peak_rss_mb": None,
                        "recycle": False,
                        "error": error_record(
                            "crash",
                            f"{task['source']}: the Dask task failed: "
                            f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}",
                        ),
                    }
                on_result(task, result)
            on_tick()
        if pending:
            client.cancel(list(pending))
        return len(pending), workers_started
    finally:
        client.close()
