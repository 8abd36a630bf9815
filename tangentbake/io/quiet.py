"""Keep what C libraries print off our stdout and stderr.

libpng (inside OpenImageIO) prints "libpng error: ..." on stderr before it reports the error we
turn into one line, and other native code writes to stdout, where it would break ``--json``.
Python's sys.stdout/sys.stderr redirections cannot catch them: the file descriptors themselves
are pointed at a temporary file for the duration, and what was caught is returned.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading

_lock = threading.Lock()


class Captured:
    text = ""


@contextlib.contextmanager
def native_output():
    """``with native_output() as captured:`` ... ``captured.text`` holds what fds 1 and 2 got.

    Reentrant calls from several threads are serialised; where the descriptors cannot be
    duplicated (no fd 1 or 2 at all), nothing is redirected."""
    captured = Captured()
    with _lock:
        try:
            saved = os.dup(1), os.dup(2)
        except OSError:
            yield captured
            return
        sink = tempfile.TemporaryFile()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield captured
        finally:
            for stream in (sys.stdout, sys.stderr):
                with contextlib.suppress(Exception):
                    stream.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            sink.seek(0)
            captured.text = sink.read().decode("utf-8", "replace")
            sink.close()
