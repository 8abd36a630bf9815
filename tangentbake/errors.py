"""One error hierarchy for the whole package.

Every error that reaches the command line is a :class:`TangentbakeError`; the CLI prints its
message on one line and exits with its ``exit_code``. Messages name the file and the problem,
and where there is one, end with the fix.
"""

from __future__ import annotations

import os

# Characters that would break the one-line message (str.splitlines splits on several besides
# \n), terminal controls, and lone surrogates (undecodable file names), which stderr cannot
# encode: written as repr-like escapes instead.
_ESCAPES = {code: f"\\x{code:02x}" for code in (*range(0x20), *range(0x7F, 0xA0))}
_ESCAPES.update({ord("\n"): "\\n", ord("\r"): "\\r", ord("\t"): "\\t", 0x2028: "\\u2028", 0x2029: "\\u2029"})
_ESCAPES.update({code: f"\\u{code:04x}" for code in range(0xD800, 0xE000)})


def one_line(text: object) -> str:
    """``str(text)`` with control characters, line separators and lone surrogates escaped: a
    newline in a crafted file name or URI is shown escaped, so no input can split an error
    message or forge another line on stderr."""
    return str(text).translate(_ESCAPES)


def warn(text: str) -> None:
    """One warning line on stderr, the way every command prints one."""
    import sys

    sys.stderr.write(f"tangentbake: warning: {one_line(text)}\n")
    sys.stderr.flush()


class TangentbakeError(Exception):
    """Base class of every error tangentbake raises on purpose."""

    exit_code = 2


class InputError(TangentbakeError):
    """An input file is missing, unreadable, corrupt or holds data we refuse to process.

    ``str(error)`` is ``"<path>: <problem>"``, always one line: control characters in either
    part (a file name or URI holding a newline) are escaped by :func:`one_line`.
    """

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(one_line(problem if self.path is None else f"{self.path}: {problem}"))


class OptionsError(TangentbakeError):
    """Options that contradict each other or are out of range."""


class OutputError(TangentbakeError):
    """The output cannot be written (bad extension, unwritable folder)."""


class InternalError(TangentbakeError):
    """A check of our own output failed, or a worker died: a bug; nothing is written."""

    exit_code = 3


class MissingDependency(TangentbakeError):
    """An optional dependency needed for the requested feature is not installed."""

    def __init__(self, package: str, feature: str, extra: str | None = None):
        hint = f"pip install 'tangentbake[{extra}]'" if extra else f"pip install {package}"
        super().__init__(f"{feature} needs the package '{package}' — {hint}")
        self.package = package


class DeviceError(TangentbakeError):
    """The emulated preview device refused to recover (a leaked DEFAULT resource, endless loss)."""
