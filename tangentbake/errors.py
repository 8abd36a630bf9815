"""One error hierarchy for the whole package.

Every error that reaches the command line is a :class:`TangentbakeError`; the CLI prints its
message on one line and exits with its ``exit_code``. Messages name the file and the problem,
and where there is one, end with the fix.
"""

from __future__ import annotations

import os


class TangentbakeError(Exception):
    """Base class of every error tangentbake raises on purpose."""

    exit_code = 2


class InputError(TangentbakeError):
    """An input file is missing, unreadable, corrupt or holds data we refuse to process.

    ``str(error)`` is ``"<path>: <problem>"``.
    """

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(problem if self.path is None else f"{self.path}: {problem}")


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
