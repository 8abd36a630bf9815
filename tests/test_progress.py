"""tangentbake.io.progress: a line on a terminal, nothing in a pipe or when quiet; the bake and preview
commands on a pseudo-terminal."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tangentbake.io import progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_enabled_only_on_a_terminal_and_not_quiet():
    assert progress.enable(stream=Terminal()) is True
    assert progress.enable(quiet=True, stream=Terminal()) is False
    assert progress.enable(stream=io.StringIO()) is False
    progress.disable()


def test_line_has_stage_fraction_and_time_left_and_is_erased():
    stream, clock = Terminal(), Clock()
    bar = progress.Task("unwrap", 4, True, stream, clock)
    bar.advance()  # too early: nothing drawn yet
    assert stream.getvalue() == ""
    clock.now += 2.0
    bar.advance()  # half done in 2 s: about 2 s left
    assert stream.getvalue() == "\r\x1b[Ktangentbake: unwrap:  50.0%, about 2s left"
    clock.now += 0.05
    bar.advance()  # within the redraw interval: not redrawn
    assert stream.getvalue().count("\r\x1b[K") == 1
    clock.now += 120.0
    bar.set(3.5)  # 122.05 s for 87.5%: 17.4 s left
    assert stream.getvalue().endswith("tangentbake: unwrap:  87.5%, about 17s left")
    clock.now += 0.2
    bar.set(1.0)  # set() may go back: 122.25 s for 25%, 366.75 s left
    assert stream.getvalue().endswith("tangentbake: unwrap:  25.0%, about 6:07 left")
    bar.close()
    assert stream.getvalue().endswith("\r\x1b[K")


def test_the_one_time_left_format():
    assert [progress.eta(s) for s in (0.4, 17.4, 59.5, 367.0, 3599.4, 3600.0, 3723.0)] == [
        "0s",
        "17s",
        "1:00",
        "6:07",
        "59:59",
        "1:00:00",
        "1:02:03",
    ]
    assert progress.time_left(30.0, 0.25) == ", about 1:30 left"
    assert progress.time_left(30.0, 0.0) == "" and progress.time_left(30.0, 1.0) == ""  # no rate yet; done


def test_disabled_task_writes_nothing():
    stream, clock = Terminal(), Clock()
    bar = progress.Task("validate", 10, False, stream, clock)
    clock.now += 10
    bar.advance(5)
    bar.close()
    assert stream.getvalue() == ""


def test_context_manager_follows_enable():
    stream = Terminal()
    progress.enable(stream=stream)
    try:
        with progress.task("preview", 2) as bar:
            assert bar.enabled and bar.stream is stream
    finally:
        progress.disable()
    with progress.task("preview", 2) as bar:
        assert not bar.enabled


# --- nesting, update(), the redraw thread, fork -------------------------------------------------


def _nested_setup(monkeypatch):
    stream = Terminal()
    progress.enable(stream=stream)
    monkeypatch.setitem(progress._state, "after", 0.0)
    return stream


def test_an_inner_task_owns_the_line_and_update_names_the_step(monkeypatch):
    monkeypatch.setattr(progress, "_start_ticker", lambda: None)  # only the calls below draw
    stream = _nested_setup(monkeypatch)
    try:
        progress.update("bake", step="load")  # no such task open: nothing
        assert stream.getvalue() == ""
        with progress.task("bake", total=1.0):
            progress.update("bake", step="load", total=10.0, advance=2.0)
            assert stream.getvalue().endswith("tangentbake: bake (load):  20.0%, about 0s left")
            with progress.task("unwrap", total=4) as inner:
                progress.update("bake", step="normals", advance=1.0)  # the outer line waits
                assert "normals" not in stream.getvalue()
                inner.advance(2)
                assert stream.getvalue().endswith("\r\x1b[Ktangentbake: unwrap:  50.0%, about 0s left")
            assert stream.getvalue().endswith("unwrap:  50.0%, about 0s left\r\x1b[K")  # erased when it ends
            progress.update("bake", step="tangents", advance=6.0)
            assert stream.getvalue().endswith("\r\x1b[Ktangentbake: bake (tangents):  90.0%, about 0s left")
        assert stream.getvalue().endswith("\r\x1b[K")
        assert progress._open == []
    finally:
        progress.disable()


def test_the_redraw_thread_shows_work_that_makes_no_calls(monkeypatch):
    import threading

    drawn = threading.Event()

    class Watched(Terminal):
        def write(self, text):
            super().write(text)
            if "tangentbake:" in text:
                drawn.set()

    stream = Watched()
    progress.enable(stream=stream)
    monkeypatch.setitem(progress._state, "after", 0.0)
    try:
        with progress.task("bake", total=1.0) as bar:
            bar.step = "load"
            assert drawn.wait(timeout=60)  # no update(): only the thread can have drawn it
            assert stream.getvalue().startswith("\r\x1b[Ktangentbake: bake (load):   0.0%")
        assert stream.getvalue().endswith("\r\x1b[K")
    finally:
        progress.disable()


def test_a_forked_child_starts_with_progress_off_and_a_free_lock():
    progress.enable(stream=Terminal())
    try:
        with progress._lock:  # held by this thread while it forks
            pid = os.fork()
            if pid == 0:
                ok = not progress._state["enabled"] and progress._lock.acquire(blocking=False) and progress._open == []
                os._exit(0 if ok else 1)
        _, status = os.waitpid(pid, 0)
        assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
    finally:
        progress.disable()


# --- the command line on a terminal, in a pipe, with -q ---------------------------------------

ROOT = Path(__file__).resolve().parent.parent
_LINE = re.compile(
    r"tangentbake: (bake \((load|normals|tangents|write)\)|unwrap|preview): +\d+\.\d%(, about (\d+s|\d+:\d\d) left)?"
)


def _run(args, tmp_path, terminal: bool):
    """(stdout, stderr as the terminal or pipe got it, exit code) of the CLI; with ``terminal``
    stderr is a pseudo-terminal, read until the child closes it."""
    import pty

    env = dict(os.environ, TANGENTBAKE_PROGRESS_AFTER="0")
    command = [sys.executable, "-m", "tangentbake", *map(str, args)]
    if not terminal:
        done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL)
        return done.stdout, done.stderr, done.returncode
    master, slave = pty.openpty()
    child = subprocess.Popen(command, cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    received = b""
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:  # EIO: the child closed its end
            break
        if not chunk:
            break
        received += chunk
    os.close(master)
    stdout = child.stdout.read().decode()
    child.wait()
    return stdout, received.decode().replace("\r\n", "\n"), child.returncode


def _lines_and_rest(stderr: str):
    """The progress lines drawn (each after an erase), and the stderr left once they are cut out."""
    pieces = stderr.split("\r\x1b[K")
    drawn, rest = [], pieces[0]
    for piece in pieces[1:]:
        match = _LINE.match(piece)
        if match:
            drawn.append(match.group(0))
            piece = piece[match.end() :]
        rest += piece
    return drawn, rest


@pytest.fixture
def no_uvs(tmp_path):
    from tangentbake.bench.generate import torus

    mesh, _ = torus(48, 16)  # no UVs in the file: unwrapped
    path = tmp_path / "torus.obj"
    path.write_text(
        "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in mesh.positions.tolist())
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in mesh.faces.tolist())
    )
    return path


def test_bake_on_a_terminal_draws_its_stages_and_erases_them(tmp_path, no_uvs):
    stdout, stderr, code = _run(["bake", no_uvs, "-o", "out.glb"], tmp_path, terminal=True)
    assert code == 0 and stdout == ""
    drawn, rest = _lines_and_rest(stderr)
    stages = [line.split(":")[1].strip() for line in drawn]
    assert "bake (load)" in stages and "unwrap" in stages and "bake (write)" in stages, drawn
    # once the lines are cut out, stderr is the summary line alone, starting at a line's start:
    # every line was erased before it was printed
    assert re.fullmatch(r"out\.glb: 1 primitive\(s\) baked, .* 1 unwrapped; \d+\.\d+ s\n", rest), repr(rest)
    assert stderr.endswith("\r\x1b[K" + rest)


def test_bake_json_keeps_stdout_clean_on_a_terminal(tmp_path, no_uvs):
    import json

    stdout, stderr, code = _run(["bake", no_uvs, "-o", "out.glb", "--json"], tmp_path, terminal=True)
    assert code == 0 and "\x1b" not in stdout and "\r" not in stdout
    assert json.loads(stdout)["totals"]["unwrapped_primitives"] == 1
    assert _lines_and_rest(stderr)[0]


@pytest.mark.parametrize("terminal, args", [(False, []), (True, ["-q"]), (False, ["--json"])])
def test_no_progress_in_a_pipe_or_when_quiet(tmp_path, no_uvs, terminal, args):
    stdout, stderr, code = _run(["bake", no_uvs, "-o", "out.glb", *args], tmp_path, terminal=terminal)
    assert code == 0
    assert "\r" not in stderr and "\x1b" not in stderr and "%" not in stderr
    assert stderr == ("" if "-q" in args else stderr.splitlines()[0] + "\n")


def test_an_error_after_progress_starts_on_a_clean_line(tmp_path):
    source = tmp_path / "point.obj"
    source.write_text("v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n")  # refused by the unwrap
    _, stderr, code = _run(["bake", source, "-o", "out.glb"], tmp_path, terminal=True)
    drawn, rest = _lines_and_rest(stderr)
    assert code == 2 and drawn  # the load and normals lines were drawn first
    assert (
        rest
        == f"tangentbake: error: {source}: unwrap: all 1 triangles have zero area (coincident or collinear corners); there is nothing to unwrap\n"
    )
    assert stderr.endswith("\r\x1b[K" + rest)


def test_preview_on_a_terminal_draws_its_tiles(tmp_path):
    spot = ROOT / "fixtures" / "Spot" / "spot_triangulated.obj"
    _, stderr, code = _run(["preview", spot, "-o", "p.png", "--size", "128x128"], tmp_path, terminal=True)
    drawn, rest = _lines_and_rest(stderr)
    assert code == 0 and any(line.startswith("tangentbake: preview:") for line in drawn), repr(stderr)
    assert rest.startswith("p.png: ") and rest.count("\n") == 1
    _, piped, code = _run(["preview", spot, "-o", "p.png", "--size", "128x128"], tmp_path, terminal=False)
    assert code == 0 and "\x1b" not in piped and "%" not in piped
