"""Small file-system facts every writer needs, in one place."""

from __future__ import annotations

import os


def umask() -> int:
    """The process umask. Read from /proc where it is there (setting and restoring it, the only
    portable way, races with threads that create files meanwhile)."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0)
    os.umask(mask)
    return mask


def plain_file_mode() -> int:
    """The mode open() would give a new file: 0666 less the umask. Temporary files (mkstemp,
    NamedTemporaryFile) are created 0600; outputs renamed from them get this mode instead."""
    return 0o666 & ~umask()


# Characters of an output's name kept in its temporary file's name, so any name the file system
# allows for the output still leaves room for the prefix and the random part.
MAX_TEMP_STEM = 64


def write_failure(path, error: OSError):
    """The OutputError of a failed write: one line naming ``path`` (the output, never the
    temporary file beside it) and the reason."""
    import errno

    from ..errors import OutputError, one_line

    reason = error.strerror or str(error) or type(error).__name__
    if error.errno == errno.ENAMETOOLONG:
        reason = "the file name is longer than the file system allows"
    failure = OutputError(one_line(f"{path}: cannot write ({reason})"))
    failure.reason = reason  # for a caller that words the message its own way
    return failure


class AtomicFiles:
    """Outputs that appear whole or not at all, the one way every command writes files.

    Each output is written to a temporary file beside it (:meth:`stage`); :meth:`commit` gives
    them a plain file's mode (mkstemp makes 0600), fsyncs them when ``durable``, and renames them
    into place in the order staged (so the file that points at the others goes last); leaving
    the ``with`` block without a commit removes every temporary. Any OSError is an OutputError
    naming the output. The umask is read, never set (:func:`umask`)."""

    def __init__(self, durable: bool = True):
        self.durable = durable
        self._staged: list[tuple[str, object]] = []  # (temporary, output path)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.discard()

    def stage(self, path, write, *, keep_suffix: bool = False) -> str:
        """Write output ``path`` through ``write``: called with the open binary handle, or with
        ``keep_suffix`` the temporary's name (which then ends in ``path``'s suffix, for libraries
        that pick the format from the name; ``write`` opens and closes it). Returns the
        temporary's name."""
        import tempfile
        from pathlib import Path

        path = Path(path)
        name = path.name[:MAX_TEMP_STEM]
        try:
            if keep_suffix:
                handle, temporary = tempfile.mkstemp(prefix=f".{path.stem[:MAX_TEMP_STEM]}-", suffix=path.suffix, dir=path.parent)
            else:
                handle, temporary = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=path.parent)
        except OSError as error:
            raise write_failure(path, error) from None
        self._staged.append((temporary, path))
        try:
            if keep_suffix:
                os.close(handle)
                write(temporary)
                handle = os.open(temporary, os.O_RDONLY)
                try:
                    self._settle(handle)
                finally:
                    os.close(handle)
            else:
                with os.fdopen(handle, "wb") as out:
                    write(out)
                    out.flush()
                    self._settle(out.fileno())
        except OSError as error:
            raise write_failure(path, error) from None
        return temporary

    def _settle(self, descriptor: int) -> None:
        os.fchmod(descriptor, plain_file_mode())  # mkstemp made it 0600
        if self.durable:
            os.fsync(descriptor)

    def commit(self) -> list:
        """Rename every staged output into place; returns their paths. An output whose name is a
        folder is refused before the first rename, so a refusal leaves nothing."""
        for _, path in self._staged:
            if path.is_dir():
                raise write_failure(path, IsADirectoryError(21, "a folder of that name exists"))
        written = []
        for temporary, path in self._staged:
            try:
                os.replace(temporary, path)
            except OSError as error:
                raise write_failure(path, error) from None
            written.append(path)
        self._staged = [(temporary, path) for temporary, path in self._staged if path not in written]
        return written

    def discard(self) -> None:
        """Remove every temporary not renamed into place."""
        for temporary, _ in self._staged:
            try:
                os.unlink(temporary)
            except FileNotFoundError:
                pass
            except OSError:
                pass  # a temporary that cannot be removed is left, named .NAME.XXXX.tmp
        self._staged = []


def sync_folder(path) -> None:
    """Make renames in ``path``'s folder durable (POSIX needs the folder fsynced); file systems
    that refuse to fsync a folder still renamed atomically."""
    try:
        folder = os.open(os.path.dirname(os.path.abspath(os.fspath(path))), os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)
    except OSError:
        pass
