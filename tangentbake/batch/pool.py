"""Worker processes: per-file timeout, crash and memory isolation, recycling.

Why not multiprocessing.Pool or concurrent.futures. Pool hangs forever on a task whose worker was
killed; ProcessPoolExecutor breaks the whole pool (BrokenProcessPool) when one worker dies; neither
has a per-task timeout, and both refuse to start children inside a daemonic process, which a Dask
worker is. Here each worker is a plain ``subprocess`` (``python -m tangentbake.batch.worker``)
talking pickles over a socketpair, and the parent multiplexes them with
``multiprocessing.connection.wait``: a worker that dies shows up as EOF on its socket (that file
fails with code ``crash``), one that runs past its deadline is stopped (``timeout``), and either
way a fresh worker takes its place. After ``max_tasks_per_child`` files a worker is replaced, so
a leak in a parser cannot grow for the whole batch.

Cost, measured on the 2-core CI machine: a worker is ready about 0.4 s after it is started
(importing numpy and trimesh); a round trip of a small task is well under a millisecond. With
the default of 250 files per worker, recycling costs under 1 % of a batch of small files.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from multiprocessing.connection import Connection, wait
from pathlib import Path

from ..pipeline import InternalError
from .worker import error_record

START_TIMEOUT = 120.0  # seconds a new worker may take to import everything
STOP_GRACE = 2.0  # seconds between SIGTERM (clean up temporary files) and SIGKILL
MAX_START_FAILURES = 3
# One BLAS/OpenMP thread per worker: we parallelize across files, and a fixed thread count keeps
# floating-point reductions (hence the output bytes) the same whatever --jobs is. A fixed hash
# seed keeps any set/dict-of-str iteration order the same in every worker.
WORKER_ENVIRONMENT = {
    "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1", "PYTHONHASHSEED": "0",
}


def worker_environment() -> dict:
    env = dict(os.environ)
    env.update(WORKER_ENVIRONMENT)
    # The worker imports the same tangentbake as we do, installed or not.
    package_root = str(Path(__file__).resolve().parent.parent.parent)
    env["PYTHONPATH"] = package_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


class WorkerProcess:
    """One worker subprocess and the task it is running."""

    def __init__(self, max_memory: int = 0, env: dict | None = None):
        parent_socket, child_socket = socket.socketpair()
        self.stderr = tempfile.TemporaryFile()
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "tangentbake.batch.worker", str(child_socket.fileno()), str(os.getpid()), str(max_memory)],
                pass_fds=(child_socket.fileno(),), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=self.stderr, env=env or worker_environment(),
            )
        finally:
            child_socket.close()
        self.connection = Connection(parent_socket.detach())
        self.max_memory = max_memory
        self.state = "starting"
        self.since = time.monotonic()
        self.task: dict | None = None
        self.tasks_done = 0

    def fileno(self) -> int:
        return self.connection.fileno()

    def send(self, task: dict) -> None:
        self.task = task
        self.state = "busy"
        self.since = time.monotonic()
        self.connection.send(task)

    def receive(self):
        """The next message, or None when the worker has died (EOF)."""
        try:
            return self.connection.recv()
        except (EOFError, OSError):
            return None

    def stderr_tail(self) -> str:
        try:
            self.stderr.seek(0)
            lines = [line.strip() for line in self.stderr.read().decode("utf-8", "replace").splitlines() if line.strip()]
        except OSError:
            return ""
        return lines[-1][:300] if lines else ""

    def death_message(self) -> str:
        code = self.process.wait()
        if code < 0:
            how = f"was killed by {_signal_name(-code)}"
            if self.max_memory and -code in (signal.SIGKILL, signal.SIGSEGV, signal.SIGABRT, signal.SIGBUS):
                how += " (possibly out of memory under --max-memory)"
        else:
            how = f"exited with status {code}"
        tail = self.stderr_tail()
        return how + (f": {tail}" if tail else "")

    def stop(self, force: bool = False) -> None:
        """Stop the worker: ask nicely when idle, else SIGTERM then SIGKILL; always reaps it."""
        if self.process.poll() is None:
            if not force and self.state == "idle":
                try:
                    self.connection.send(None)
                except OSError:
                    pass
            else:
                self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(STOP_GRACE)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.close()

    def close(self) -> None:
        self.connection.close()
        self.stderr.close()


class LocalPool:
    """Runs tasks on ``jobs`` worker processes; see the module docstring."""

    def __init__(self, jobs: int, timeout: float | None = None, max_memory: int = 0, max_tasks_per_child: int = 250):
        self.jobs = max(1, int(jobs))
        self.timeout = timeout
        self.max_memory = max_memory
        self.max_tasks_per_child = max(1, int(max_tasks_per_child))
        self.workers_started = 0
        self._env = worker_environment()
        self._start_failures = 0

    def _spawn(self) -> WorkerProcess:
        self.workers_started += 1
        return WorkerProcess(self.max_memory, self._env)

    def run(self, tasks, on_result, should_stop=lambda: False, on_tick=lambda: None) -> int:
        """Run every task; ``on_result(task, result)`` for each, in completion order.

        Returns the number of tasks not finished because ``should_stop()`` became true.
        """
        pending = list(reversed(tasks))  # pop() from the end keeps the given order
        workers = [self._spawn() for _ in range(min(self.jobs, len(pending)))]
        try:
            while (pending or any(w.state == "busy" for w in workers)) and not should_stop():
                for worker in workers:
                    if worker.state == "idle" and pending:
                        worker.send(pending.pop())
                timeout = 0.2  # also the progress refresh period
                now = time.monotonic()
                for worker in workers:
                    if worker.state == "busy" and self.timeout:
                        timeout = min(timeout, max(0.0, worker.since + self.timeout - now))
                gone = [w for w in wait(workers, timeout) if self._handle(w, on_result)]
                now = time.monotonic()
                for worker in workers:
                    if worker in gone:
                        continue
                    if worker.state == "busy" and self.timeout and now - worker.since > self.timeout:
                        task, seconds = worker.task, now - worker.since
                        worker.stop(force=True)
                        gone.append(worker)
                        on_result(task, _failure("timeout", f"{task['source']}: took longer than --timeout "
                                                 f"{self.timeout:g} s; its worker was stopped", seconds))
                    elif worker.state == "starting" and now - worker.since > START_TIMEOUT:
                        raise InternalError(f"batch: a worker process did not start within {START_TIMEOUT:g} s: {worker.stderr_tail()}")
                    elif worker.state in ("idle", "starting") and not pending:
                        # Nothing left for it: let it go now so its memory is returned early.
                        worker.stop()
                        gone.append(worker)
                for worker in gone:
                    index = workers.index(worker)
                    if pending:
                        workers[index] = self._spawn()
                    else:
                        del workers[index]
                on_tick()
            return len(pending) + sum(1 for w in workers if w.state == "busy")
        finally:
            for worker in workers:
                worker.stop(force=worker.state != "idle")

    def _handle(self, worker: WorkerProcess, on_result) -> bool:
        """React to a readable worker socket; True when the worker is gone (died or recycled)."""
        message = worker.receive()
        if message is None:
            task = worker.task if worker.state == "busy" else None
            reason = worker.death_message()
            worker.close()
            if task is None:
                self._start_failures += 1
                if self._start_failures >= MAX_START_FAILURES:
                    raise InternalError(f"batch: worker processes die before they start (the last {reason})")
            else:
                on_result(task, _failure("crash", f"{task['source']}: the worker process {reason}", time.monotonic() - worker.since))
            return True
        kind, payload = message
        if kind == "ready":
            worker.state = "idle"
            self._start_failures = 0
            return False
        task = worker.task
        worker.state = "idle"
        worker.task = None
        worker.tasks_done += 1
        on_result(task, payload)
        if worker.tasks_done >= self.max_tasks_per_child or payload.get("recycle"):
            worker.stop()
            return True
        return False


def _failure(code: str, message: str, seconds: float) -> dict:
    return {"status": "failed", "error": error_record(code, message), "summary": None, "files": [], "validation": None,
            "seconds": round(seconds, 6), "peak_rss_mb": None, "recycle": False}


class IsolatedRunner:
    """One worker process used synchronously: ``run(task)`` with the same isolation as LocalPool.

    Used inside Dask tasks, so a cluster run gets the same timeout, crash and memory handling
    (a Dask worker is a daemonic process and runs tasks in threads; neither can be killed per task).
    """

    def __init__(self, timeout: float | None, max_memory: int, max_tasks_per_child: int):
        self.pool = LocalPool(1, timeout, max_memory, max_tasks_per_child)
        self.worker: WorkerProcess | None = None

    def run(self, task: dict) -> dict:
        pool = self.pool
        results = []

        def collect(_task, result):
            results.append(result)

        while self.worker is None or self.worker.state == "starting":
            if self.worker is None:
                self.worker = pool._spawn()
            if not wait([self.worker], START_TIMEOUT):
                self.worker.stop(force=True)
                self.worker = None
                raise InternalError(f"batch: a worker process did not start within {START_TIMEOUT:g} s")
            if pool._handle(self.worker, collect):
                self.worker = None
        worker = self.worker
        worker.send(task)
        while not results:
            remaining = None if not pool.timeout else max(0.0, worker.since + pool.timeout - time.monotonic())
            if wait([worker], remaining):
                if pool._handle(worker, collect):
                    self.worker = None
            else:
                seconds = time.monotonic() - worker.since
                worker.stop(force=True)
                self.worker = None
                return _failure("timeout", f"{task['source']}: took longer than --timeout {pool.timeout:g} s; "
                                "its worker was stopped", seconds)
        return results[0]

    def close(self) -> None:
        if self.worker is not None:
            self.worker.stop(force=self.worker.state != "idle")
            self.worker = None
