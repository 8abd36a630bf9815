"""Batch's progress line on stderr: files done/total, failures, files per second and the time left.

What is batch's own here is what the line counts (files, failures, the rate) and where it goes in a
build log; drawing in place and the time left are io/progress.py's, so bake's and batch's lines
say the time left the same way. On a terminal the line is redrawn in place at most 10 times a
second (drawing never costs more than a few hundred microseconds per second). In a build log
(stderr not a terminal) a redrawn line would be a mess of carriage returns, so a plain line is
printed every 10 s instead. Messages (failures as they happen) are printed above the line.
"""

from __future__ import annotations

import sys
import time

from ..io import progress as line_io

BAR_WIDTH = 24


class Progress:
    def __init__(self, total: int, stream=None, enabled: bool = True, label: str = "batch", clock=time.monotonic):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.total = total
        self.label = label
        self.done = 0
        self.failed = 0
        self.clock = clock
        self.started = clock()
        self._drawn = 0.0
        self._shown = False  # a line is on the terminal
        self._period = 0.1 if self.tty else 10.0

    def line(self) -> str:
        elapsed = max(self.clock() - self.started, 1e-9)
        rate = self.done / elapsed
        fraction = self.done / self.total if self.total else 1.0
        filled = int(BAR_WIDTH * fraction)
        bar = "#" * filled + "." * (BAR_WIDTH - filled)
        counts = f"{self.done}/{self.total}  {self.failed} failed  {rate:.1f} files/s"
        return f"{self.label} [{bar}] {counts}" + line_io.time_left(elapsed, fraction)

    def advance(self, failed: bool = False) -> None:
        self.done += 1
        self.failed += int(failed)
        self.tick()

    def tick(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if not force and now - self._drawn < self._period:
            return
        self._drawn = now
        if self.tty:
            line_io.draw(self.stream, self.line())
            self._shown = True
        else:
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def message(self, text: str) -> None:
        """Print a line above the bar (always, even when the bar is disabled)."""
        if self.tty and self._shown:
            line_io.erase(self.stream)
            self._shown = False
        self.stream.write(text + "\n")
        self.stream.flush()
        if self.tty:
            self._drawn = 0.0
            self.tick()

    def close(self) -> None:
        """Leave the final count on the terminal (or print it once in a log) above the summary."""
        if not self.enabled:
            return
        if self.tty:
            self.tick(force=True)
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False
        elif self.done:
            self.tick(force=True)
