"""One file's work (``run_task``) and the worker process that runs it (``python -m ...worker``).

A task is a plain dict (picklable, so it travels the same way to a local worker process and to a
Dask worker): ``relative``, ``source`` and ``output`` (absolute paths), ``out_root``,
``options`` (BakeOptions) and ``validate`` (None or the validate settings). The result is a dict
with ``status`` ("ok" or "failed"), ``error`` (None or {"code", "message", "exit_code"}),
``summary`` (bake_file's), ``files`` (outputs, relative to out_root), ``validation``,
``seconds``, ``peak_rss_mb`` and ``recycle`` (the worker should be replaced).

Staging. The file is baked into a private hidden folder beside its final place, validated there
when asked, and only then renamed into place — the main file last, so nothing points at new
sidecars before they exist. A file that fails (bake or validation) never appears in OUT.
A .gltf being redone has its old main file removed first: otherwise, between the rename of the
new .bin and of the new .gltf, the old .gltf would describe the new .bin.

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
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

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


def run_task(task: dict) -> dict:
    """Bake (and optionally validate) one file; never raises for a problem with the file."""
    from ..errors import TangentbakeError
    from ..pipeline import bake_file

    started = time.perf_counter()
    result = {"status": "failed", "error": None, "summary": None, "files": [], "validation": None, "recycle": False}
    output = Path(task["output"])
    out_root = Path(task["out_root"])
    stage = None
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        # Resolved, because the writer resolves the paths of the images it copies.
        stage = Path(tempfile.mkdtemp(prefix=STAGE_PREFIX, dir=output.parent)).resolve()
        summary = bake_file(task["source"], stage / output.name, task["options"])
        staged = [Path(p).resolve() for p in summary["files"]]
        if task.get("validate") is not None:
            from .validation import validate_output

            result["validation"] = validate_output(task, stage / output.name, staged)
            if result["validation"]["errors"]:
                first = result["validation"]["first_error"]
                raise _ValidationFailed(f"{task['source']}: validation found {result['validation']['errors']} error(s): {first}")
        if output.suffix.lower() == ".gltf":
            output.unlink(missing_ok=True)
        placed = _move_into_place(stage, output, staged)
        summary["output"] = str(output)
        summary["files"] = [str(p) for p in placed]
        result["summary"] = summary
        result["files"] = [p.relative_to(out_root).as_posix() for p in placed]
        result["status"] = "ok"
    except MemoryError:
        # The heap may be fragmented or half-freed: replace this process before the next file.
        result["recycle"] = True
        result["error"] = error_record("memory", f"{task['source']}: out of memory (the worker's --max-memory limit or the machine's)")
    except _ValidationFailed as error:
        result["error"] = error_record("validation", str(error), 1)
    except TangentbakeError as error:
        message = str(error)
        if task["source"] not in message and task["relative"] not in message:
            message = f"{task['source']}: {message}"
        result["error"] = error_record(_code_of(error), message, getattr(error, "exit_code", 1))
    except Exception as error:  # noqa: BLE001 - one file's bug must not end the batch; reported as internal
        result["error"] = error_record(
            "internal", f"{task['source']}: internal error {type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
            " — this is a bug, please report it", 3)
    finally:
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
    result["seconds"] = round(time.perf_counter() - started, 6)
    result["peak_rss_mb"] = peak_rss_mb()
    return result


class _ValidationFailed(Exception):
    pass


# ---------------------------------------------------------------------------- worker process


def _die_with_parent(parent_pid: int) -> None:
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass  # the socket's EOF still ends us once the current file is done
    if os.getppid() != parent_pid:
        os._exit(0)  # the parent died before the death signal was armed


def _terminate(signum, frame):
    raise SystemExit(128 + signum)


def serve(fd: int, parent_pid: int, max_memory: int) -> None:
    from multiprocessing.connection import Connection

    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _terminate)
    import faulthandler

    faulthandler.enable()  # a segfault leaves its Python traceback in our stderr for the report
    connection = Connection(fd)
    # Import the stages before the first file so its timing (and the per-file timeout) does not
    # include start-up, and before the memory limit so imports never hit it.
    from .. import pipeline  # noqa: F401
    from ..ingest import load as _load  # noqa: F401

    try:
        import trimesh.exchange.obj  # noqa: F401  (ingest imports it lazily on the first OBJ)
    except ImportError:
        pass
    if max_memory > 0:
        _soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = max_memory if hard == resource.RLIM_INFINITY else min(max_memory, hard)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
    connection.send(("ready", os.getpid()))
    while True:
        try:
            task = connection.recv()
        except EOFError:
            return
        if task is None:
            return
        result = run_task(task)
        connection.send(("done", result))


if __name__ == "__main__":
    serve(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))
