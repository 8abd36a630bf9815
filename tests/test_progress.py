"""tangentbake.progress: a line on a terminal, nothing in a pipe or when quiet."""

from __future__ import annotations

import io

from tangentbake import progress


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
