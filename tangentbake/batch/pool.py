"""Worker processes: per-file timeout, crash and memory isolation, recycling.

Why not multiprocessing.Pool or concurrent.futures. Pool hangs forever on a task whose worker was
killed; ProcessPoolExecutor breaks the whole pool (BrokenProcessPool) when one worker dies; neither
has a per-task timeout, and neither may start children inside a daemonic process, which a Dask
worker is. Here a zygote (``python -m tangentbake.batch.worker``, a plain subprocess) imports the
stages once and forks one worker per request; each worker talks pickles over its own socketpair
and the parent multiplexes them with ``multiprocessing.connection.wait``. A worker that dies
shows up as EOF on its socket (that file fails with code ``crash``, with the signal the zygote
reports and the last line of the worker's own stderr), one that runs past its deadline is
stopped (``timeout``), and either way a fresh fork takes its place. After
``max_tasks_per_child`` files a worker is replaced, so a leak in a parser cannot grow for the
whole batch.

Measured on the 2-core CI machine, 1,000 small files: starting a fresh interpreter per worker
cost 0.49 s of CPU (numpy and trimesh imports) — with recycling every 250 files, more than half
of all worker CPU; a fork from the zygote is ready in about 5 ms. The parent hands a worker its
next file before recording the last result, so its bookkeeping never leaves a worker idle.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import deque
from multiprocessing.connection import Connection, wait
from pathlib import Path

from ..errors import InternalError
from ..io.children import signal_name
from .worker import error_record


class ZygoteGone(InternalError):
    """The zygote died (killed, out of memory) while we asked it for a worker."""


START_TIMEOUT = 120.0  # seconds a new worker may take to import everything
STOP_GRACE = 2.0  # seconds between SIGTERM (clean up temporary files) and SIGKILL
MAX_START_FAILURES = 3
# Files queued on a worker. For small files (under SHORT_TASK s) the next few are already in its
# socket when it finishes one, so it never waits for the parent, whose per-file bookkeeping is
# of the order of a small bake and who may itself wait for a CPU on a loaded machine. Long files
# are sent one at a time: the parent's latency is then negligible, and a queue would leave other
# workers idle at the end of the batch while one still has files lined up.
PREFETCH_SHORT = 4
SHORT_TASK = 0.05
# One BLAS/OpenMP thread per worker: we parallelize across files, and a fixed thread count keeps
# floating-point reductions (hence the output bytes) the same whatever --jobs is. A fixed hash
# seed keeps any set/dict-of-str iteration order the same in every worker.
WORKER_ENVIRONMENT = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "PYTHONHASHSEED": "0",
}


def worker_environment() -> dict:
    env = dict(os.environ)
    env.update(WORKER_ENVIRONMENT)
    # The worker imports the same tangentbake as we do, installed or not.
    package_root = str(Path(__file__).resolve().parent.parent.parent)
    env["PYTHONPATH"] = package_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


class Zygote:
    """The process that forks workers (worker.zygote); one per pool."""

    def __init__(self, max_memory: int = 0, env: dict | None = None):
        self.control, child = socket.socketpair()
        self.stderr = tempfile.TemporaryFile()
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "tangentbake.batch.worker", str(child.fileno()), str(os.getpid()), str(max_memory)],
                pass_fds=(child.fileno(),),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=self.stderr,
                env=env or worker_environment(),
            )
        finally:
            child.close()
        self.connection = Connection(os.dup(self.control.fileno()))
        self.exits: dict[int, int] = {}  # pid -> wait status, as reported
        self.ready = False

    def wait_ready(self) -> None:
        """Block until the zygote has imported everything (it starts in the background)."""
        if self.ready:
            return
        if not self.connection.poll(START_TIMEOUT):
            self.close()
            raise InternalError(f"batch: the worker process did not start within {START_TIMEOUT:g} s: {self.stderr_tail()}")
        message = self._receive()
        if message is None or message[0] != "ready":
            code = self.process.wait()
            tail = self.stderr_tail()
            self.close()
            raise InternalError(f"batch: the worker process failed to start (status {code}){': ' + tail if tail else ''}")
        self.ready = True

    def fileno(self) -> int:
        return self.connection.fileno()

    def _receive(self):
        try:
            message = self.connection.recv()
        except (EOFError, OSError):
            return None
        if message[0] == "exit":
            self.exits[message[1]] = message[2]
        return message

    def pump(self) -> bool:
        """Read every pending message (exit reports); False when the zygote is gone."""
        while self.connection.poll(0):
            if self._receive() is None:
                return False
        return True

    def spawn(self) -> "ForkedWorker":
        self.wait_ready()
        ours, theirs = socket.socketpair()
        stderr = tempfile.TemporaryFile()
        try:
            self.connection.send("spawn")
            socket.send_fds(self.control, [b"s"], [theirs.fileno(), stderr.fileno()])
        except OSError:
            ours.close()
            stderr.close()
            raise ZygoteGone(f"batch: the worker process died: {self.stderr_tail()}") from None
        finally:
            theirs.close()
        while True:
            message = self._receive()
            if message is None:
                ours.close()
                stderr.close()
                raise ZygoteGone(f"batch: the worker process died: {self.stderr_tail()}")
            if message[0] == "spawned":
                return ForkedWorker(message[1], Connection(ours.detach()), stderr, self)

    def exit_status(self, pid: int, timeout: float) -> int | None:
        """The wait status the zygote reported for ``pid`` (None if it did not within timeout)."""
        deadline = time.monotonic() + timeout
        try:
            while pid not in self.exits:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self.connection.poll(remaining) or self._receive() is None:
                    break
        except OSError:
            pass  # the zygote is gone (and closed): nobody can tell any more
        return self.exits.pop(pid, None)

    def stderr_tail(self) -> str:
        return _tail(self.stderr)

    def close(self) -> None:
        try:
            self.connection.close()
            self.control.close()
        except OSError:
            pass
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(STOP_GRACE)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.stderr.close()


def _tail(handle) -> str:
    try:
        handle.seek(0)
        lines = [line.strip() for line in handle.read().decode("utf-8", "replace").splitlines() if line.strip()]
    except (OSError, ValueError):
        return ""
    return lines[-1][:300] if lines else ""


class ForkedWorker:
    """One worker process (a child of the zygote) and the tasks sent to it, oldest (running) first.

    ``state``: starting, idle (nothing queued), busy, dead. ``since``: when the running task
    started, as far as the parent can tell (when it was sent to an idle worker, or when the
    task before it came back) — never later than the truth, so --timeout is never shortened.
    """

    def __init__(self, pid: int, connection: Connection, stderr, zygote: Zygote):
        self.pid = pid
        self.connection = connection
        self.stderr = stderr
        self.zygote = zygote
        self.max_memory = 0
        self.state = "starting"
        self.since = time.monotonic()
        self.queue: deque[dict] = deque()
        self.sent = 0
        self.tasks_done = 0
        self.retiring = False
        self.last_seconds: float | None = None  # how long its last file took

    @property
    def task(self) -> dict | None:
        return self.queue[0] if self.queue else None

    def fileno(self) -> int:
        return self.connection.fileno()

    def send(self, task: dict) -> None:
        if not self.queue:
            self.since = time.monotonic()
        self.queue.append(task)
        self.sent += 1
        self.state = "busy"
        try:
            self.connection.send(task)
        except (BrokenPipeError, ConnectionResetError):
            pass  # it died (with its zygote, say): the EOF we read next reports it, queue included

    def receive(self):
        """The next message, or None when the worker has died (EOF)."""
        try:
            return self.connection.recv()
        except (EOFError, OSError):
            return None

    def death_message(self) -> str:
        status = self.zygote.exit_status(self.pid, 5.0)
        zygote_code = self.zygote.process.poll()
        if status is None and zygote_code is not None:
            how = "died with the zygote process that forked it, which " + (
                f"was killed by {signal_name(-zygote_code)}" if zygote_code < 0 else f"exited with status {zygote_code}"
            )
        elif status is None:
            how = "ended (exit status unknown)"
        else:
            code = os.waitstatus_to_exitcode(status)
            if code < 0:
                how = f"was killed by {signal_name(-code)}"
                if self.max_memory and -code in (signal.SIGKILL, signal.SIGSEGV, signal.SIGABRT, signal.SIGBUS):
                    how += " (possibly out of memory under --max-memory)"
            else:
                how = f"exited with status {code}"
        tail = _tail(self.stderr)
        return how + (f": {tail}" if tail else "")

    def _signal(self, number: int) -> None:
        try:
            os.kill(self.pid, number)
        except ProcessLookupError:
            pass

    def stop(self, force: bool = False) -> None:
        """Stop the worker: an idle one is told to exit (no waiting); a busy one gets SIGTERM,
        SIGKILL after STOP_GRACE s if it is still there."""
        if not force and self.state == "idle":
            try:
                self.connection.send(None)
            except OSError:
                pass
        elif self.state != "dead":
            self._signal(signal.SIGTERM)
            if self.zygote.exit_status(self.pid, STOP_GRACE) is None:
                self._signal(signal.SIGKILL)
                self.zygote.exit_status(self.pid, STOP_GRACE)
        self.state = "dead"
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
        self._start_failures = 0
        self.zygote: Zygote | None = None
        self._zygote_deaths = 0

    def prestart(self) -> None:
        """Start the zygote now, so its imports overlap with the caller's planning."""
        if self.zygote is None:
            self.zygote = Zygote(self.max_memory)

    def _spawn(self) -> ForkedWorker:
        while True:
            if self.zygote is None:
                self.zygote = Zygote(self.max_memory)
            try:
                worker = self.zygote.spawn()
            except ZygoteGone:
                # Its death may reach us through a worker's EOF before the zygote's own socket
                # says so: count it (a zygote that keeps dying is an error) and start a new one.
                self._zygote_died()
                continue
            self.workers_started += 1
            worker.max_memory = self.max_memory
            return worker

    def _zygote_died(self) -> None:
        """The zygote was killed (OOM killer, a stray signal): its workers die with it and show
        up as crashes of their files; the next spawn starts a new zygote."""
        tail = self.zygote.stderr_tail()
        self.zygote.close()
        self.zygote = None
        self._zygote_deaths += 1
        if self._zygote_deaths >= MAX_START_FAILURES:
            raise InternalError(f"batch: the worker process keeps dying{': ' + tail if tail else ''}")

    def close(self) -> None:
        if self.zygote is not None:
            self.zygote.close()
            self.zygote = None

    def _refill(self, worker: ForkedWorker, pending: list, should_stop) -> None:
        """Keep tasks queued on a worker (see PREFETCH_SHORT), within its max_tasks_per_child."""
        depth = PREFETCH_SHORT if worker.last_seconds is not None and worker.last_seconds < SHORT_TASK else 1
        while (
            pending
            and not should_stop()
            and not worker.retiring
            and len(worker.queue) < depth
            and worker.sent < self.max_tasks_per_child
        ):
            worker.send(pending.pop())

    def run(self, tasks, on_result, should_stop=lambda: False, on_tick=lambda: None) -> int:
        """Run every task; ``on_result(task, result)`` for each, in completion order.

        Returns the number of tasks not finished because ``should_stop()`` became true.
        """
        pending = list(reversed(tasks))  # pop() from the end keeps the given order
        workers = []
        try:
            workers = [self._spawn() for _ in range(min(self.jobs, len(pending)))]
            while (pending or any(w.queue for w in workers)) and not should_stop():
                for worker in workers:
                    if worker.state == "idle":
                        self._refill(worker, pending, should_stop)
                timeout = 0.2  # also the progress refresh period
                now = time.monotonic()
                for worker in workers:
                    if worker.queue and self.timeout:
                        timeout = min(timeout, max(0.0, worker.since + self.timeout - now))
                zygote = self.zygote
                ready = wait([*workers] + ([zygote] if zygote is not None else []), timeout)
                if zygote is not None and zygote in ready and not zygote.pump():
                    self._zygote_died()
                gone = [w for w in ready if w is not zygote and self._handle(w, on_result, pending, should_stop)]
                now = time.monotonic()
                for worker in workers:
                    if worker in gone:
                        continue
                    if worker.queue and self.timeout and now - worker.since > self.timeout:
                        task, seconds = worker.queue.popleft(), now - worker.since
                        pending.extend(reversed(worker.queue))  # sent but not started: they go back
                        worker.queue.clear()
                        worker.stop(force=True)
                        gone.append(worker)
                        on_result(
                            task,
                            _failure(
                                "timeout",
                                f"{task['source']}: took longer than --timeout {self.timeout:g} s; its worker was stopped",
                                seconds,
                            ),
                        )
                    elif worker.state == "starting" and now - worker.since > START_TIMEOUT:
                        raise InternalError(f"batch: a worker process did not start within {START_TIMEOUT:g} s")
                    elif (
                        not worker.queue
                        and worker.state != "starting"
                        and (worker.retiring or worker.sent >= self.max_tasks_per_child)
                    ):
                        worker.stop()  # recycled: a fresh fork takes its place
                        gone.append(worker)
                    elif worker.state in ("idle", "starting") and not pending:
                        worker.stop()  # nothing left for it: its memory is returned now
                        gone.append(worker)
                for worker in gone:
                    index = workers.index(worker)
                    if pending and not should_stop():
                        workers[index] = self._spawn()
                    else:
                        del workers[index]
                on_tick()
            return len(pending) + sum(len(w.queue) for w in workers)
        finally:
            for worker in workers:
                worker.stop(force=worker.state != "idle")
            self.close()

    def _handle(self, worker: ForkedWorker, on_result, pending: list, should_stop=lambda: False) -> bool:
        """React to a readable worker socket; True when the worker died.

        A finished worker is given more work *before* the result is recorded, so the parent's
        bookkeeping never leaves a worker waiting.
        """
        message = worker.receive()
        if message is None:
            task = worker.queue.popleft() if worker.queue else None
            pending.extend(reversed(worker.queue))  # sent but never started: they go back
            worker.queue.clear()
            reason = worker.death_message()
            worker.state = "dead"
            worker.close()
            if task is None:
                self._start_failures += 1
                if self._start_failures >= MAX_START_FAILURES:
                    raise InternalError(f"batch: worker processes die before they start (the last {reason})")
            else:
                on_result(
                    task, _failure("crash", f"{task['source']}: the worker process {reason}", time.monotonic() - worker.since)
                )
            return True
        kind, payload = message
        if kind == "ready":
            worker.state = "idle"
            self._start_failures = 0
            return False
        task = worker.queue.popleft()
        worker.tasks_done += 1
        worker.since = time.monotonic()  # the next queued task starts now
        worker.last_seconds = payload.get("seconds")
        if payload.get("recycle"):
            worker.retiring = True
        self._refill(worker, pending, should_stop)
        if not worker.queue:
            worker.state = "idle"
        on_result(task, payload)
        return False


def _failure(code: str, message: str, seconds: float) -> dict:
    return {
        "status": "failed",
        "error": error_record(code, message),
        "summary": None,
        "files": [],
        "validation": None,
        "seconds": round(seconds, 6),
        "peak_rss_mb": None,
        "recycle": False,
    }


class IsolatedRunner:
    """One worker process used synchronously: ``run(task)`` with the same isolation as LocalPool.

    Used inside Dask tasks, so a cluster run gets the same timeout, crash and memory handling
    (a Dask worker is a daemonic process and runs tasks in threads; neither can be killed per task).
    """

    def __init__(self, timeout: float | None, max_memory: int, max_tasks_per_child: int):
        self.pool = LocalPool(1, timeout, max_memory, max_tasks_per_child)
        self.worker: ForkedWorker | None = None

    def run(self, task: dict) -> dict:
        pool = self.pool
        if pool.zygote is not None:
            pool.zygote.pump()  # collect exit reports, so its socket never fills up
        results = []

        def collect(_task, result):
            results.append(result)

        worker = self.worker
        if worker is not None and (worker.retiring or worker.sent >= pool.max_tasks_per_child):
            worker.stop()
            worker = self.worker = None
        while worker is None or worker.state == "starting":
            if worker is None:
                worker = self.worker = pool._spawn()
            if not wait([worker], START_TIMEOUT):
                worker.stop(force=True)
                self.worker = None
                raise InternalError(f"batch: a worker process did not start within {START_TIMEOUT:g} s")
            if pool._handle(worker, collect, []):
                worker = self.worker = None
        worker.send(task)
        while not results:
            remaining = None if not pool.timeout else max(0.0, worker.since + pool.timeout - time.monotonic())
            if wait([worker], remaining):
                if pool._handle(worker, collect, []):
                    self.worker = None
            else:
                seconds = time.monotonic() - worker.since
                worker.queue.clear()
                worker.stop(force=True)
                self.worker = None
                return _failure(
                    "timeout", f"{task['source']}: took longer than --timeout {pool.timeout:g} s; its worker was stopped", seconds
                )
        return results[0]

    def close(self) -> None:
        if self.worker is not None:
            self.worker.stop(force=self.worker.state != "idle")
            self.worker = None
        self.pool.close()
