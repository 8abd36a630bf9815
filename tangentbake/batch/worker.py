"""One file's work (``run_task``) and the worker process that runs it (``python -m ...worker``).

A task is a plain dict (picklable, so it travels the same way to a local worker process and to a
Dask worker): ``relative``, ``source`` and ``output`` (absolute paths), ``out_root``,
``options`` (BakeOptions) and ``validate`` (None or the validate settings). The result is a dict
with ``status`` ("ok" or "failed"), ``error`` (None or {"code", "message", "exit_code"}),
``summary`` (bake_file's), ``files`` (outputs, relative to out_root), ``validation``,
``seconds``, ``peak_rss_mb`` and ``recycle`` (the worker should be replaced).

Atomic outputs. The writer renames each file it writes into place, the main file last, so
nothing points at new sidecars before they exist; a file that fails to bake never appears.
With --validate the file is baked into a private hidden folder beside its final place,
validated there, and only renamed into place when it passes, so an output that fails
validation never appears in OUT either. (Staging is not used without --validate: creating
and removing the folder cost 2.7 ms per file on the CI disk, as much as the bake of a small
mesh.) A .gltf being redone has its old main file removed first: otherwise, between the rename
of the new .bin and of the new .gltf, the old .gltf would describe the new .bin.

The worker process runs tasks read from a socket until told to stop. It limits its address space
(RLIMIT_AS) when the batch has ``--max-memory``, so a runaway allocation is a MemoryError in that
file, not the machine's OOM killer choosing a victim; dies with its parent (PR_SET_PDEATHSIG);
ignores SIGINT (the parent decides what an interrupt means) and turns SIGTERM into SystemExit, so
temporary files are removed on the way out. BLAS thread pools are pinned to one thread by the
parent (the environment), which also keeps floating-point reductions identical whatever --jobs.
"""

from __future__ import annotations

import os
import resource
import signal
import sys
import time
from pathlib import Path

from ..io.children import die_with_parent

STAGE_PREFIX = ".tangentbake-stage."

# Exception class name -> error code in the report (anything else TangentbakeError: its snake name).
_CODES = {
    "InputError": "input",
    "OptionsError": "options",
    "OutputError": "output",
    "MissingDependency": "missing-dependency",
    "InternalError": "internal",
}


def error_record(code: str, message: str, exit_code: int = 1) -> dict:
    return {"code": code, "message": message, "exit_code": exit_code}


def _code_of(error) -> str:
    name = type(error).__name__
    if name in _CODES:
        return _CODES[name]
    return "".join("-" + c.lower() if c.isupper() else c for c in name).lstrip("-").removesuffix("-error")


def peak_rss_mb() -> float:
    # Linux reports ru_maxrss in KiB (macOS in bytes).
    scale = 1.0 if sys.platform == "darwin" else 1024.0
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale / (1 << 20), 1)


def _move_into_place(stage: Path, final_main: Path, staged: list[Path]) -> list[Path]:
    """Rename staged files to their place beside final_main (same relative layout), main last."""
    placed = []
    main = stage / final_main.name
    for path in sorted(staged, key=lambda p: p == main):
        destination = final_main.parent / path.relative_to(stage)
        destination.parent.mkdir(parents=True, exist_ok=True)
        os.replace(path, destination)
        placed.append(destination)
    return placed


def _fsync(paths) -> None:
    for path in paths:
        descriptor = os.open(path, os.O_RDONLY)
        try:
            os.fsync(descriptor)
        finally:
            os.close(descriptor)


STALL_VARIABLE = "TANGENTBAKE_WORKER_STALL"


def _stall_if_asked(task: dict) -> None:
    """Block until stopped when ``TANGENTBAKE_WORKER_STALL`` names this task: the tests' stand-in
    for a file that takes longer than any --timeout, whatever the machine's speed. The value is
    the task's relative path, optionally followed by ``=`` and a file this worker creates, holding
    its pid, once it is stalled (so a test knows, without guessing a delay, that the worker is
    busy with that file)."""
    wanted = os.environ.get(STALL_VARIABLE)
    if not wanted:
        return
    relative, _, marker = wanted.partition("=")
    if task.get("relative") != relative:
        return
    if marker:
        with open(marker + ".part", "w") as handle:
            handle.write(str(os.getpid()))
        os.replace(marker + ".part", marker)
    while True:  # SIGTERM (SystemExit) or SIGKILL ends it
        signal.pause()


def _bake_pair(task: dict, folder: Path) -> tuple[dict, list[Path]]:
    """The pair's ``bake_map`` into ``folder`` (the final one, or a stage): the map, and LOW with
    the map as its normalTexture, under their final names (the .glb embeds the map's name)."""
    import dataclasses

    from ..bakemap import bake_map

    map_path = folder / Path(task["map_output"]).name
    mesh = task.get("mesh_output")
    options = dataclasses.replace(task["map_options"], mesh_out=str(folder / Path(mesh).name) if mesh else None)
    summary = bake_map(task["source"], task["high"], map_path, options)
    written = [Path(p).resolve() for p in summary["files"]]
    if task.get("durable", True):
        _fsync(written)
    return summary, written


def run_task(task: dict) -> dict:
    """Bake (and optionally validate) one file, or one --bake-maps pair (``task["kind"] ==
    "pair"``: ``high``, ``map_output``, ``mesh_output`` and ``map_options``, a BakeMapOptions
    whose ``mesh_out`` is set here); never raises for a problem with the file."""
    if task.get("kind") == "preview":  # batch --html: one asset's preview files (previews.py)
        from .preview_worker import preview_task

        return {**preview_task(task), "peak_rss_mb": peak_rss_mb()}
    # shutil and tempfile here, not at the top: the batch process imports this module for
    # STAGE_PREFIX and error_record alone, and a no-change re-run never stages a file.
    import shutil
    import tempfile

    from ..bake.run import bake_file
    from ..errors import TangentbakeError

    pair = task.get("kind") == "pair"
    started = time.perf_counter()
    result = {"status": "failed", "error": None, "summary": None, "files": [], "validation": None, "recycle": False}
    output = Path(task["output"])
    out_root = Path(task["out_root"])
    stage = None
    try:
        _stall_if_asked(task)
        output.parent.mkdir(parents=True, exist_ok=True)
        if output.suffix.lower() == ".gltf":
            output.unlink(missing_ok=True)
        if pair and task.get("validate") is None:
            # bake_map writes the map, then the mesh, each renamed into place (the map removed
            # again when the mesh fails), so nothing of a failed pair appears.
            summary, placed = _bake_pair(task, output.parent.resolve())
        elif pair:
            stage = Path(tempfile.mkdtemp(prefix=STAGE_PREFIX, dir=output.parent)).resolve()
            summary, staged = _bake_pair(task, stage)
            from .validation import validate_output

            checked = stage / output.name
            result["validation"] = validate_output(task, checked, staged)
            if result["validation"]["errors"]:
                first = result["validation"]["first_error"]
                raise _ValidationFailed(f"{task['source']}: validation found {result['validation']['errors']} error(s): {first}")
            placed = _move_into_place(stage, output.resolve(), staged)
        elif task.get("validate") is None:
            # The writer renames each file into place itself (main file last).
            summary = bake_file(task["source"], output, task["options"], durable=task.get("durable", True))
            placed = [Path(p).resolve() for p in summary["files"]]
        else:
            # Resolved, because the writer resolves the paths of the images it copies.
            stage = Path(tempfile.mkdtemp(prefix=STAGE_PREFIX, dir=output.parent)).resolve()
            summary = bake_file(task["source"], stage / output.name, task["options"], durable=task.get("durable", True))
            staged = [Path(p).resolve() for p in summary["files"]]
            from .validation import validate_output

            result["validation"] = validate_output(task, stage / output.name, staged)
            if result["validation"]["errors"]:
                first = result["validation"]["first_error"]
                raise _ValidationFailed(f"{task['source']}: validation found {result['validation']['errors']} error(s): {first}")
            placed = _move_into_place(stage, output.resolve(), staged)
            summary["output"] = str(output)
            summary["files"] = [str(p) for p in placed]
        result["summary"] = summary
        result["files"] = [p.relative_to(out_root.resolve()).as_posix() for p in placed]
        result["status"] = "ok"
    except MemoryError:
        # The heap may be fragmented or half-freed: replace this process before the next file.
        result["recycle"] = True
        result["error"] = error_record(
            "memory", f"{task['source']}: out of memory (the worker's --max-memory limit or the machine's)"
        )
    except _ValidationFailed as error:
        result["error"] = error_record("validation", str(error), 1)
    except TangentbakeError as error:
        message = str(error)
        if task["source"] not in message and task["relative"] not in message:
            message = f"{task['source']}: {message}"
        result["error"] = error_record(_code_of(error), message, getattr(error, "exit_code", 1))
    except Exception as error:  # noqa: BLE001 - one file's bug must not end the batch; reported as internal
        result["error"] = error_record(
            "internal",
            f"{task['source']}: internal error {type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
            " — this is a bug, please report it",
            3,
        )
    finally:
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
    result["seconds"] = round(time.perf_counter() - started, 6)
    result["peak_rss_mb"] = peak_rss_mb()
    return result


class _ValidationFailed(Exception):
    pass


# ---------------------------------------------------------------------------- worker processes
#
# A zygote process imports everything once and forks a worker for each request: a fork is ready
# in milliseconds where a fresh interpreter needs about 0.5 s of CPU to import numpy and trimesh
# (on a tree of small files that was more than half of all worker CPU time), so recycling
# workers and replacing crashed ones is nearly free, and the workers share the zygote's pages.


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def _preload() -> None:
    # Import the stages before the first file, so a file's time (and --timeout) never includes
    # start-up and the memory limit never hits an import.
    from .._malloc import keep_freed_memory
    from ..bake import run as _bake_run  # noqa: F401
    from ..ingest import load as _load  # noqa: F401
    from ..ingest.unwrap import set_many_workers

    set_many_workers(1)  # a file's primitives are unwrapped here: the batch's workers fill the cores

    try:
        from trimesh.exchange import obj, off, ply, stl  # noqa: F401  (ingest imports them lazily)
    except ImportError:
        pass
    # The same malloc tuning as the bake command: freed arrays stay in the heap for the next
    # file instead of being unmapped and page-faulted in again. Recycling bounds the heap.
    keep_freed_memory()


def _worker_main(fd: int, zygote_pid: int, max_memory: int) -> int:
    """A forked worker: bake the files it is sent until told to stop; returns the exit status."""
    from multiprocessing.connection import Connection

    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the batch decides what an interrupt means
    signal.signal(signal.SIGTERM, _terminate)  # SystemExit: temporary files are removed on the way out
    die_with_parent(zygote_pid, signal.SIGTERM, 0)  # elsewhere the socket's EOF ends a worker after its file
    import faulthandler

    faulthandler.enable()  # a segfault leaves its traceback in this worker's stderr file
    if max_memory > 0:
        _soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = max_memory if hard == resource.RLIM_INFINITY else min(max_memory, hard)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    connection = Connection(fd)
    try:
        connection.send(("ready", os.getpid()))
        while True:
            try:
                task = connection.recv()
            except EOFError:
                return 0
            if task is None:
                return 0
            connection.send(("done", run_task(task)))
    except SystemExit as stop:
        return stop.code if isinstance(stop.code, int) else 1
    except OSError:
        return 0  # the batch went away


def zygote(fd: int, parent_pid: int, max_memory: int) -> None:
    """Fork a worker for every request on the control socket; report each worker's exit status.

    Protocol on the control socket (multiprocessing Connection messages): the batch sends
    "spawn" followed by two descriptors (the worker's socket and its stderr file) passed with
    SCM_RIGHTS; we answer ("spawned", pid). Whenever a worker ends we send ("exit", pid, status).
    """
    import socket
    from multiprocessing.connection import Connection, wait

    die_with_parent(parent_pid, signal.SIGTERM, 0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _preload()
    control = socket.socket(fileno=fd)
    connection = Connection(os.dup(fd))
    wake_read, wake_write = os.pipe()
    os.set_blocking(wake_write, False)
    signal.set_wakeup_fd(wake_write)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # only to wake the wait below
    connection.send(("ready", os.getpid()))
    me = os.getpid()
    while True:
        ready = wait([connection, wake_read])
        if wake_read in ready:
            os.read(wake_read, 4096)
            while True:
                try:
                    pid, status = os.waitpid(-1, os.WNOHANG)
                except ChildProcessError:
                    break
                if pid == 0:
                    break
                connection.send(("exit", pid, status))
        if connection in ready:
            try:
                message = connection.recv()
            except (EOFError, OSError):
                return
            if message != "spawn":
                return
            _, fds, _, _ = socket.recv_fds(control, 1, 2)
            worker_fd, stderr_fd = fds
            pid = os.fork()
            if pid == 0:
                code = 1
                try:
                    signal.set_wakeup_fd(-1)
                    for descriptor in (wake_read, wake_write):
                        os.close(descriptor)
                    connection.close()
                    control.close()
                    os.dup2(stderr_fd, 2)
                    os.close(stderr_fd)
                    code = _worker_main(worker_fd, me, max_memory)
                except Exception:  # noqa: BLE001 - a bug here must still end in _exit, with its traceback
                    import traceback

                    traceback.print_exc()
                finally:
                    os._exit(code)  # never return into the zygote's loop
            os.close(worker_fd)
            os.close(stderr_fd)
            connection.send(("spawned", pid))


if __name__ == "__main__":
    zygote(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))
