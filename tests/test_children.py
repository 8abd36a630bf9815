"""tangentbake/io/children.py: a child process dies with the process that started it (Linux's
PR_SET_PDEATHSIG; the CI machines are Linux)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap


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
