"""A progress line on stderr for long single-file work (unwrap, validate of big maps, preview of
big meshes): stage, fraction and estimated time left, redrawn in place.

Shown only when stderr is a terminal and the command was not asked to be quiet: a build log or a
pipe gets nothing, so logs stay clean and ``--json`` output is untouched (it is on stdout anyway).
The command line turns it on (:func:`enable`); the library never prints unless told to.

    with progress.task("unwrap", total=len(parts)) as bar:
        for part in parts:
            ...
            bar.advance()

Tasks nest: while a task runs inside another (the unwrap inside a bake), the inner one owns the
line and the outer one draws again once it is closed. Code that does not hold the task object
reports through :func:`update` (``update("bake", step="tangents", advance=...)``), which does
nothing when no task of that name is open. A thread redraws the innermost line every
:data:`REDRAW` seconds, so work inside one long call (reading a file, xatlas's pack) still shows
its line and its elapsed time; it writes under the module lock, which is also held across
``os.fork`` (a forked child never inherits a half-written line or a held stream lock). The
line appears once the outermost open task has run for :data:`SHOW_AFTER` seconds (the
environment variable ``TANGENTBAKE_PROGRESS_AFTER`` overrides it; tests set 0) and is erased
when its task ends, normally or by an exception, before anything else is printed.

This module is the one place progress is drawn and the time left is written: every line (the
single-file tasks here, batch's per-file line in batch/progress.py) says it with
:func:`time_left`, ``about 17s left`` under a minute, ``about 6:07 left`` under an hour and
``about 1:02:03 left`` beyond; nothing while the rate is not known yet or once the work is done.
On a terminal a line is drawn with :func:`draw` (back to the line's start, cleared, the text) and
taken away with :func:`erase`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time

_state = {"enabled": False, "stream": None, "after": None}
_lock = threading.RLock()
_open: list = []  # tasks opened with task(), outermost first
_ticker = {"thread": None}
MIN_INTERVAL = 0.1  # seconds between redraws
SHOW_AFTER = 0.5  # work shorter than this never draws a line
REDRAW = 1.0  # the ticker redraws a line that has not changed for this long
AFTER_VARIABLE = "TANGENTBAKE_PROGRESS_AFTER"
ERASE = "\r\x1b[K"  # back to the start of the line, cleared to its end


def enable(quiet: bool = False, stream=None) -> bool:
    """Turn progress lines on for this process if ``stream`` (stderr by default) is a terminal
    and not ``quiet``; returns whether they are on."""
    stream = stream or sys.stderr
    try:
        terminal = stream.isatty()
    except (AttributeError, ValueError):
        terminal = False
    _state["enabled"] = bool(terminal and not quiet)
    _state["stream"] = stream
    try:
        _state["after"] = max(0.0, float(os.environ[AFTER_VARIABLE]))
    except (KeyError, ValueError):
        _state["after"] = None
    return _state["enabled"]


def disable() -> None:
    _state["enabled"] = False


def eta(seconds: float) -> str:
    """The time left, rounded to the second: ``17s``, ``6:07`` (minutes), ``1:02:03`` (hours)."""
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, seconds = divmod(rest, 60)
    if hours:
        return f"{hours}:{minutes:02d}:{seconds:02d}"
    return f"{minutes}:{seconds:02d}" if minutes else f"{seconds}s"


def time_left(elapsed: float, fraction: float) -> str:
    """``, about ... left`` for work ``fraction`` done in ``elapsed`` seconds, at the rate so far;
    empty before any work is done and once all is."""
    if not 0.0 < fraction < 1.0:
        return ""
    return f", about {eta(elapsed * (1.0 - fraction) / fraction)} left"


def draw(stream, text: str) -> None:
    """Redraw the terminal line in place with ``text``."""
    stream.write(ERASE + text)
    stream.flush()


def erase(stream) -> None:
    """Clear the terminal line, leaving the cursor at its start."""
    stream.write(ERASE)
    stream.flush()


class Task:
    def __init__(self, stage: str, total: float, enabled: bool, stream, clock=time.monotonic):
        self.stage, self.total, self.done = stage, float(total), 0.0
        self.enabled, self.stream, self.clock = enabled, stream, clock
        self.started = clock()
        self.last_draw = None
        self.drawn = False
        self.step = None  # what part of the stage runs now, shown after its name
        self.after = SHOW_AFTER

    def advance(self, amount: float = 1.0) -> None:
        with _lock:
            self.done = min(self.total, self.done + amount)
            self._maybe_draw()

    def set(self, done: float) -> None:
        with _lock:
            self.done = min(self.total, float(done))
            self._maybe_draw()

    def line(self) -> str:
        fraction = self.done / self.total if self.total > 0 else 1.0
        elapsed = self.clock() - self.started
        name = f"{self.stage} ({self.step})" if self.step else self.stage
        return f"tangentbake: {name}: {100.0 * fraction:5.1f}%" + time_left(elapsed, fraction)

    def _maybe_draw(self, interval: float = MIN_INTERVAL) -> None:
        if not self.enabled or (self in _open and _open[-1] is not self):
            return  # an inner task owns the line
        now = self.clock()
        started = _open[0].started if self in _open else self.started
        if now - started < self.after or (self.last_draw is not None and now - self.last_draw < interval):
            return
        self.last_draw = now
        draw(self.stream, self.line())
        self.drawn = True

    def close(self) -> None:
        with _lock:
            if self.drawn:
                erase(self.stream)
                self.drawn = False


@contextlib.contextmanager
def task(stage: str, total: float):
    """A progress line for ``total`` units of work named ``stage``; erased when done."""
    bar = Task(stage, total, _state["enabled"], _state["stream"] or sys.stderr)
    if _state["after"] is not None:
        bar.after = _state["after"]
    with _lock:
        _open.append(bar)
        if bar.enabled and _ticker["thread"] is None:
            _start_ticker()
    try:
        yield bar
    finally:
        with _lock:
            bar.close()  # erases the line if this task drew it (an inner task erases its own)
            if bar in _open:
                _open.remove(bar)


def update(stage: str, step: str | None = None, advance: float = 0.0, total: float | None = None) -> None:
    """For the innermost open task named ``stage``: show ``step`` as what runs now (when given),
    add ``advance`` units done and set the ``total`` (when known only once the work started);
    nothing when no such task is open."""
    with _lock:
        for bar in reversed(_open):
            if bar.stage == stage:
                if step is not None:
                    bar.step = step
                if total is not None:
                    bar.total = float(total)
                bar.done = min(bar.total, bar.done + advance)
                bar._maybe_draw(interval=0.0 if step is not None else MIN_INTERVAL)
                return


def _start_ticker() -> None:
    stop = threading.Event()

    def run():
        while not stop.wait(REDRAW / 4):
            with _lock:
                if not _open:
                    _ticker["thread"] = None
                    return
                _open[-1]._maybe_draw(interval=REDRAW)

    thread = threading.Thread(target=run, name="tangentbake-progress", daemon=True)
    _ticker["thread"] = thread
    thread.start()


def _after_fork_in_child() -> None:
    """A forked worker draws nothing and starts with a free lock."""
    global _lock
    _lock = threading.RLock()
    _open.clear()
    _ticker["thread"] = None
    _state["enabled"] = False


if hasattr(os, "register_at_fork"):
    os.register_at_fork(
        before=lambda: _lock.acquire(), after_in_parent=lambda: _lock.release(), after_in_child=_after_fork_in_child
    )
