"""A progress line on stderr for long single-file work (unwrap, validate of big maps, preview of
big meshes): stage, fraction and estimated time left, redrawn in place.

Shown only when stderr is a terminal and the command was not asked to be quiet: a build log or a
pipe gets nothing, so logs stay clean and ``--json`` output is untouched (it is on stdout anyway).
The command line turns it on (:func:`enable`); the library never prints unless told to.

    with progress.task("unwrap", total=len(parts)) as bar:
        for part in parts:
            ...
            bar.advance()
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time

_state = {"enabled": False, "stream": None}
_lock = threading.Lock()
MIN_INTERVAL = 0.1  # seconds between redraws
SHOW_AFTER = 0.5  # work shorter than this never draws a line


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
    return _state["enabled"]


def disable() -> None:
    _state["enabled"] = False


def _eta(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}" if seconds >= 60 else f"{seconds}s"


class Task:
    def __init__(self, stage: str, total: float, enabled: bool, stream, clock=time.monotonic):
        self.stage, self.total, self.done = stage, float(total), 0.0
        self.enabled, self.stream, self.clock = enabled, stream, clock
        self.started = clock()
        self.last_draw = None
        self.drawn = False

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
        text = f"tangentbake: {self.stage}: {100.0 * fraction:5.1f}%"
        if 0.0 < fraction < 1.0:
            text += f", about {_eta(elapsed * (1.0 - fraction) / fraction)} left"
        return text

    def _maybe_draw(self) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if now - self.started < SHOW_AFTER or (self.last_draw is not None and now - self.last_draw < MIN_INTERVAL):
            return
        self.last_draw = now
        self.stream.write("\r\x1b[K" + self.line())
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        with _lock:
            if self.drawn:
                self.stream.write("\r\x1b[K")
                self.stream.flush()
                self.drawn = False


@contextlib.contextmanager
def task(stage: str, total: float):
    """A progress line for ``total`` units of work named ``stage``; erased when done."""
    bar = Task(stage, total, _state["enabled"], _state["stream"] or sys.stderr)
    try:
        yield bar
    finally:
        bar.close()
