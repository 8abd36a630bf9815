"""tangentbake/io/children.py: a child process dies with the process that started it (Linux's
PR_SET_PDEATHSIG; the CI machines are Linux), and a parent runs one to completion with its
output captured and a time limit."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from tangentbake.io import children


def test_a_child_whose_parent_is_already_gone_exits_at_once():
    code = (
        "import sys; from tangentbake.io.children import die_with_parent; die_with_parent(1, exit_code=7); print('kept running')"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 7 and done.stdout == ""


def test_a_living_parent_keeps_its_child():
    code = "import os; from tangentbake.io.children import die_with_parent; die_with_parent(os.getppid()); print('alive')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout == "alive\n"


def test_the_child_gets_the_signal_when_its_parent_is_killed(tmp_path):
    # parent: starts the child, tells us its pid, then waits to be killed; the child waits for a
    # signal that only its parent's death sends (nothing it reads ends when the parent goes).
    parent = textwrap.dedent(
        """
        import os, subprocess, sys
        child = subprocess.Popen([sys.executable, "-c",
            "import os, signal, sys; from tangentbake.io.children import die_with_parent; "
            "die_with_parent(int(sys.argv[1])); os.write(1, b'ready'); os.close(1); signal.pause()", str(os.getpid())],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE)
        assert child.stdout.read(5) == b"ready"
        print(child.pid, flush=True)
        sys.stdin.read()
        """
    )
    process = subprocess.Popen([sys.executable, "-c", parent], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    child = int(process.stdout.readline())
    os.kill(process.pid, signal.SIGKILL)
    process.wait(timeout=60)
    # The child was SIGKILLed by the kernel when its parent died; once reaped by init it is gone.
    # Waiting for that needs no sleep: pidfd_open + poll blocks until it exits.
    try:
        descriptor = os.pidfd_open(child)
    except ProcessLookupError:
        return  # already gone and reaped
    import select

    try:
        ready, _, _ = select.select([descriptor], [], [], 60)
        if not ready:
            os.kill(child, signal.SIGKILL)
        assert ready, "the child outlived its killed parent by a minute"
    finally:
        os.close(descriptor)


# --- running a child to completion: io.children.run_captured, last_line, signal_name ------------


def test_run_captured_returns_the_exit_code_the_output_and_the_last_line_of_standard_error():
    script = "import sys; sys.stdout.buffer.write(b'payload\\x00'); print('first', file=sys.stderr); print('last words', file=sys.stderr); sys.exit(4)"
    code, output, tail = children.run_captured([sys.executable, "-c", script], timeout=60)
    assert (code, output, tail) == (4, b"payload\x00", "last words")


def test_run_captured_reports_a_signal_as_a_negative_code_and_names_it():
    code, output, tail = children.run_captured(
        [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGABRT)"], 60
    )
    assert code == -signal.SIGABRT and output == b"" and tail == ""
    assert children.signal_name(-code) == "SIGABRT" and children.signal_name(99) == "signal 99"


def test_run_captured_stops_a_child_past_its_time_limit():
    with pytest.raises(subprocess.TimeoutExpired):
        # the child blocks reading a pipe of its own that nobody writes: only the limit ends it
        children.run_captured([sys.executable, "-c", "import os; r, w = os.pipe(); os.read(r, 1)"], timeout=0.5)


def test_last_line_reads_only_the_end_of_a_long_capture(tmp_path):
    with open(tmp_path / "err", "w+b") as captured:
        captured.write(b"x" * 100_000 + b"\nthe end\n\n")
        assert children.last_line(captured) == "the end"
        captured.seek(0)
        captured.truncate()
        assert children.last_line(captured) == ""
