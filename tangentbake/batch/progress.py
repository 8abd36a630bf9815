"""The progress line on stderr: done/total, failures, rate, ETA.

On a terminal it is one line redrawn in place (at most 10 times a second, so drawing never costs
more than a few hundred microseconds per second). In a build log (stderr not a terminal) a
redrawn line would be a mess of carriage returns, so a plain line is printed every 10 s instead.
Messages (failures as they happen) are printed above the bar.
"""

from __future__ import annotations

import sys
import time


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, seconds = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{seconds:02d}" if hours else f"{minutes}:{seconds:02d}"


class Progress:
    def __init__(self, total: int, stream=None, enabled: bool = True, label: str = "batch"):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.total = total
        self.label = label
        self.done = 0
        self.failed = 0
        self.started = time.monotonic()
        self._drawn = 0.0
        self._width = 0
        self._period = 0.1 if self.tty else 10.0

    def line(self) -> str:
        elapsed = max(time.monotonic() - self.started, 1e-9)
        rate = self.done / elapsed
        left = self.total - self.done
        eta = _clock(left / rate) if rate > 0 and left else "--:--" if left else "0:00"
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        return f"{self.label} [{bar}] {self.done}/{self.total}  {self.failed} failed  {rate:.1f} files/s  ETA {eta}"

    def advance(self, failed: bool = False) -> None:
        self.done += 1
        self.failed += int(failed)
        self.tick()

    def tick(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._drawn < self._period:
            return
        self._drawn = now
        text = self.line()
        if self.tty:
            self.stream.write("\r" + text.ljust(self._width))
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """Print a line above the bar (always, even when the bar is disabled)."""
        if self.tty and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self._width = 0
        self.stream.write(text + "\n")
        self.stream.flush()
        if self.tty:
            self._drawn = 0.0
            self.tick()

    def close(self) -> None:
        if not self.enabled:
            return
        if self.tty:
            self.tick(force=True)
            self.stream.write("\n")
            self.stream.flush()
        elif self.done:
            self.tick(force=True)
