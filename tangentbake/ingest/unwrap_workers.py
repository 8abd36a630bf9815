"""The child processes xatlas runs in, and what happens when one dies.

xatlas charts and packs on threads of its own whose shared state is not synchronized (a race
detector reports reads and writes of the task scheduler's and the packer's arrays from two
threads with no lock between them), and about once in a few thousand atlases a process running
it was seen to die of a segmentation fault. So no xatlas call runs in the caller's process:

* :func:`call` runs one task in a **forked copy** of the caller (Linux, when the caller runs no
  other thread: the copy has the task's input already and starts in about a millisecond), or
  else in the **atlas child**, a process started once (at the first unwrap, or earlier by
  :func:`prestart`, so that its start-up overlaps the caller's own work) and kept for the calls
  after it;
* :func:`in_children` runs a list of tasks on several such processes at once (unwrap_many, and
  ``unwrap(workers=k)``), each fed by a thread of the caller.

A task is a pure function of its message (xatlas gives the same bytes for the same input), so a
child that a **signal** stops (a segmentation fault, an abort) is replaced and the task sent
again, up to :data:`ATTEMPTS` times in all; the answer is the one an undisturbed run gives. A
child that exits otherwise, or dies :data:`ATTEMPTS` times on one task, is an InternalError
naming what it printed last or the signal. Where no child can be started at all (out of memory
or processes) the task runs in this process, as before.

The child is ``tangentbake.ingest._unwrap_child`` (:data:`CHILD`); inside it :data:`IN_CHILD`
is true and the tasks run in place. Messages are an 8-byte little-endian length and a pickle
(:func:`read_message`, :func:`write_message`). Only the standard library is imported here."""

from __future__ import annotations

import os
import pickle
import struct
import sys
import threading

from ..errors import InternalError
from ..io.children import last_line, signal_name

CHILD = "tangentbake.ingest._unwrap_child"  # the module child processes run

HEADER = struct.Struct("<Q")  # the length before each message to or from a child

# Runs of one task, the first included, before a child's death by a signal is reported.
ATTEMPTS = 3

# True in a child process (set by _unwrap_child.serve): tasks run in place there.
IN_CHILD = False


def read_message(stream):
    """The next pickled message of ``stream``, or None at its end."""
    header = stream.read(HEADER.size)
    if len(header) < HEADER.size:
        return None
    (size,) = HEADER.unpack(header)
    data = stream.read(size)
    if len(data) < size:
        return None
    return pickle.loads(data)


def write_message(stream, message) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(HEADER.pack(len(data)) + data)
    stream.flush()


def fault() -> bool:
    """True when this job is to crash: TANGENTBAKE_CHILD_FAULTS names a file holding a count,
    and while it is above zero each job of a child takes one from it (the tests' stand-in for a
    crash inside xatlas, which the parent must survive)."""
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


def crash() -> None:
    """Stop this process with SIGSEGV, as a crash inside xatlas would (after :func:`fault`)."""
    import faulthandler
    import signal

    faulthandler.disable()  # a crash planned by a test need not print a traceback
    os.kill(os.getpid(), signal.SIGSEGV)


def _command() -> list[str]:
    # The child imports this very package: its folder goes first on the child's path unless the
    # child finds it there anyway (an installed package: site-packages must not go before the
    # standard library).
    from pathlib import Path

    package_root = str(Path(__file__).resolve().parents[2])
    start = (
        "import sys\n"
        "if sys.argv[1] not in sys.path: sys.path.insert(0, sys.argv[1])\n"
        f"from {CHILD} import serve\n"
        "serve(int(sys.argv[2]))\n"
    )
    return [sys.executable, "-c", start, package_root, str(os.getpid())]


class _Child:
    """One child process and the file its standard error goes to."""

    def __init__(self):
        import subprocess
        import tempfile

        self.errors = tempfile.TemporaryFile()
        try:
            self.process = subprocess.Popen(_command(), stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.errors)
        except OSError:
            self.errors.close()
            raise

    def ask(self, message):
        """The child's answer to ``message``, or None when it died first."""
        try:
            write_message(self.process.stdin, message)
            return read_message(self.process.stdout)
        except OSError:  # a broken pipe: the child is gone
            return None

    def end(self) -> int:
        """Close the pipes and wait: the exit status (negative: the signal that stopped it)."""
        for stream in (self.process.stdin, self.process.stdout):
            try:
                stream.close()
            except OSError:
                pass
        return self.process.wait()

    def stop(self) -> None:
        """End it and let go of its captured standard error."""
        self.end()
        self.errors.close()

    def death(self, code: int) -> str:
        """What a message says of this child's death with exit status ``code``."""
        said = last_line(self.errors)
        self.errors.close()
        if code < 0:
            return f"{said}; {signal_name(-code)}" if said else signal_name(-code)
        return said or f"exit status {code}"


def _ask_until_answered(message, child: _Child | None, start) -> tuple[object, _Child | None]:
    """(answer, the child left running) for ``message``: sent to ``child`` (None: one is
    started with ``start()``), and again to a new child each time a signal stops the one it was
    sent to, :data:`ATTEMPTS` runs in all. Raises InternalError for any other death, or the last
    one. OSError from ``start`` (no process to be had) is the caller's."""
    for attempt in range(ATTEMPTS):
        if child is None:
            child = start()
        answer = child.ask(message)
        if answer is not None:
            return answer, child
        code = child.end()
        said = child.death(code)
        child = None
        if code >= 0 or attempt == ATTEMPTS - 1:
            times = f" ({ATTEMPTS} times in a row)" if code < 0 else ""
            raise InternalError(f"unwrap: a worker process died{times} ({said})")
    raise AssertionError("unreachable")


def _answer(answer):
    """A child's answer as run_task gives it; ("internal", text) raised as an InternalError."""
    status, value = answer
    if status == "internal":
        raise InternalError(f"unwrap: {value}")
    return status, value


class _AtlasChild:
    """The process :func:`call` sends its tasks to, one at a time (a lock: threads of a batch
    or a Dask worker share it)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.child: _Child | None = None

    def _alive(self) -> _Child | None:
        if self.child is not None and self.child.process.poll() is not None:
            self.child.stop()  # stopped between calls (its starting thread ended, say): not a task's failure
            self.child = None
        return self.child

    def prestart(self) -> None:
        with self.lock:
            if self._alive() is None:
                try:
                    self.child = _Child()
                except OSError:
                    pass

    def call(self, kind: str, payload, run):
        with self.lock:
            try:
                answer, self.child = _ask_until_answered((kind, payload), self._alive(), _Child)
            except OSError:
                self.child = None
                return run(kind, payload)  # no process to be had: in this process
            except InternalError:
                self.child = None
                raise
        return _answer(answer)

    def close(self) -> None:
        with self.lock:
            if self.child is not None:
                self.child.stop()
                self.child = None


_ATLAS_CHILD = _AtlasChild()


def _can_fork() -> bool:
    """True where :func:`call` forks: Linux, and no thread but this one (a fork copies only the
    calling thread, and a lock another thread holds stays held in the copy)."""
    return sys.platform.startswith("linux") and threading.active_count() == 1


def _forked(tasks: list, start: int, run):
    """run(kind, payload) of each (kind, payload) of ``tasks[start:]``, in order, yielded as each is
    answered, from a forked copy of this process: the payloads are already there (nothing to
    send), the answers come back pickled in a spool (:func:`_spool`: an anonymous in-memory file,
    so the copy never waits for the caller to read, as it would once a pipe's 64 KiB are full
    while the caller works beside it) with each one's length on a pipe once it is whole, and the
    copy ends with ``os._exit`` (nothing of xatlas is torn down). One copy for all the tasks: each fork costs the caller a page fault
    on every page it writes afterwards. A copy that a signal stops is made again for the tasks
    it had not answered, :data:`ATTEMPTS` runs of a task in all. The first item yielded is None,
    once the first copy is made. OSError when no process can be made (the caller goes on from
    the tasks answered)."""
    global IN_CHILD
    parent = os.getpid()
    done, attempts, first = start, 0, True
    while done < len(tasks):
        spool = _spool()
        try:
            read_end, write_end = os.pipe()
        except OSError:
            os.close(spool)
            raise
        try:
            pid = os.fork()
        except OSError:
            for descriptor in (read_end, write_end, spool):
                os.close(descriptor)
            raise
        if pid == 0:  # the copy: answer, then leave without running anything of the caller's
            try:
                os.close(read_end)
                IN_CHILD = True
                from ..io.children import die_with_parent

                die_with_parent(parent)
                with os.fdopen(write_end, "wb") as stream:
                    spooler = _Spooler(spool, stream)
                    for kind, payload in tasks[done:]:
                        if fault():
                            crash()
                        try:
                            answer = run(kind, payload)
                        except Exception as error:
                            answer = ("internal", f"{type(error).__name__}: {error}")
                        spooler.send(answer)
            finally:
                os._exit(0)
        os.close(write_end)
        try:
            with os.fdopen(read_end, "rb") as stream, os.fdopen(spool, "rb", buffering=0):
                if first:
                    first = False
                    yield None  # the first copy is at work (call_many's caller goes on meanwhile)
                unspooler = _Unspooler(spool, stream)
                while done < len(tasks):
                    try:
                        answer = unspooler.next()
                    except Exception:  # cut short: the copy died while writing
                        answer = None
                    if answer is None:
                        break
                    done, attempts = done + 1, 0
                    if done == len(tasks):
                        break  # the last answer is given once the copy is gone
                    yield _answer(answer)
        except BaseException:  # an internal error, or the caller stopped: the copy too
            os.kill(pid, 9)
            os.waitpid(pid, 0)
            raise
        _, status = os.waitpid(pid, 0)
        if done == len(tasks):
            yield _answer(answer)
            return
        attempts += 1
        if not os.WIFSIGNALED(status) or attempts == ATTEMPTS:
            if os.WIFSIGNALED(status):
                times = f" ({ATTEMPTS} times in a row)" if attempts == ATTEMPTS else ""
                raise InternalError(f"unwrap: a worker process died{times} ({signal_name(os.WTERMSIG(status))})")
            raise InternalError(f"unwrap: a worker process died (exit status {os.waitstatus_to_exitcode(status)})")


SPOOLED = 1 << 63  # set in a length on the pipe: that message is in the spool, not on the pipe


def _spool() -> int:
    """A descriptor of an empty anonymous file for a forked copy's answers (memory-backed where
    the kernel offers it, else an unlinked temporary file). The copy and the caller share its
    file offset, so both read and write it only at offsets of their own (pwrite, pread)."""
    if hasattr(os, "memfd_create"):
        try:
            return os.memfd_create("tangentbake-answers", getattr(os, "MFD_CLOEXEC", 0))
        except OSError:
            pass
    import tempfile

    with tempfile.TemporaryFile() as handle:
        return os.dup(handle.fileno())


class _Spooler:
    """The copy's side: each answer pickled onto the end of the spool, then its length (with
    SPOOLED) on the pipe; once the spool takes no more (no memory or disk), every answer after
    on the pipe itself."""

    def __init__(self, spool: int, stream):
        self.spool, self.stream, self.end = spool, stream, 0

    def send(self, message) -> None:
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        if self.spool is not None:
            try:
                written = 0
                while written < len(data):
                    written += os.pwrite(self.spool, memoryview(data)[written:], self.end + written)
            except OSError:
                self.spool = None
            else:
                self.end += len(data)
                self.stream.write(HEADER.pack(len(data) | SPOOLED))
                self.stream.flush()
                return
        self.stream.write(HEADER.pack(len(data)) + data)
        self.stream.flush()


class _Unspooler:
    """The caller's side: the next message a _Spooler sent, or None at the pipe's end."""

    def __init__(self, spool: int, stream):
        self.spool, self.stream, self.start = spool, stream, 0

    def next(self):
        header = self.stream.read(HEADER.size)
        if len(header) < HEADER.size:
            return None
        (size,) = HEADER.unpack(header)
        if not size & SPOOLED:
            data = self.stream.read(size)
            return pickle.loads(data) if len(data) == size else None
        size &= SPOOLED - 1
        pieces, got = [], 0
        while got < size:
            piece = os.pread(self.spool, size - got, self.start + got)
            if not piece:
                return None
            pieces.append(piece)
            got += len(piece)
        self.start += size
        return pickle.loads(b"".join(pieces))


def prestart() -> None:
    """Start the atlas child now, where :func:`call` will need it and it is not running, so
    that its start-up (an interpreter, numpy and xatlas) overlaps the caller's work."""
    if not IN_CHILD and not _can_fork():
        _ATLAS_CHILD.prestart()


def call_many(tasks: list, run):
    """An iterator over run(kind, payload) (unwrap.run_task: ("ok", result) or ("input",
    problem)) of each (kind, payload) of ``tasks``, in order, each as it is answered, away from
    this process: in one forked copy of it where that is safe (Linux, one thread), which starts
    at once, so the caller's own work before its first ``next`` runs beside it; else in the
    atlas child, each task when its answer is asked for; in place inside a child process."""
    if IN_CHILD or not tasks:
        return iter([run(kind, payload) for kind, payload in tasks])
    if _can_fork():
        reading = _forked(tasks, 0, run)
        try:
            next(reading)  # forked
        except OSError:
            pass  # no process to be had by fork: the atlas child, or here
        else:
            return _rest_in_atlas_child(reading, tasks, run)
    return (_ATLAS_CHILD.call(kind, payload, run) for kind, payload in tasks)


def _rest_in_atlas_child(reading, tasks: list, run):
    """The answers of ``reading`` (_forked), then, should a later fork fail, the rest's from the
    atlas child."""
    done = 0
    try:
        for answer in reading:
            done += 1
            yield answer
        return
    except OSError:
        pass
    for kind, payload in tasks[done:]:
        yield _ATLAS_CHILD.call(kind, payload, run)


def call(kind: str, payload, run):
    """call_many of one task: its answer."""
    return next(iter(call_many([(kind, payload)], run)))


def close() -> None:
    """End the atlas child (the next call starts another). At exit it ends with its pipe."""
    _ATLAS_CHILD.close()


def in_children(tasks: list, workers: int, advance, run) -> list:
    """The answers to ``tasks`` ([(kind, payload, weight)], for ``run``: unwrap.run_task) from
    ``workers`` child processes, in
    task order, the heaviest handed out first: run_task's ("ok", value) as the value and
    ("input", problem) as the InputError. Each child is fed by a thread of this process, which
    waits on pipes without the GIL. ``advance(weight)`` after each task. A child that a signal
    stops is replaced and its task sent again (:func:`_ask_until_answered`); one that dies or
    fails otherwise is an InternalError; where no child can be started at all, the tasks left
    run in this process."""
    import queue

    from ..errors import InputError

    pending: queue.SimpleQueue = queue.SimpleQueue()
    for k in sorted(range(len(tasks)), key=lambda k: -tasks[k][2]):
        pending.put(k)
    results: list = [None] * len(tasks)
    failures: list = []
    lock = threading.Lock()

    def record(k: int, answer) -> None:
        status, value = _answer(answer)
        results[k] = InputError(None, value) if status == "input" else value
        with lock:
            advance(tasks[k][2])

    def serve():
        child = None
        try:
            while not failures:
                try:
                    k = pending.get_nowait()
                except queue.Empty:
                    break
                try:
                    answer, child = _ask_until_answered(tasks[k][:2], child, _Child)
                except OSError:
                    pending.put(k)  # no process to be had: the tasks left run in this process
                    return
                record(k, answer)
        except Exception as error:  # raised by the caller's thread, below
            failures.append(
                error if isinstance(error, InternalError) else InternalError(f"unwrap: a worker process failed ({error!r})")
            )
        finally:
            if child is not None:
                child.stop()

    threads = [threading.Thread(target=serve, daemon=True) for _ in range(min(workers, len(tasks)))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    if failures:
        raise failures[0]
    while True:
        try:
            k = pending.get_nowait()
        except queue.Empty:
            return results
        record(k, run(*tasks[k][:2]))
