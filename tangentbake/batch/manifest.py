"""The batch manifest in OUT: what each output was made from, trusted after kill -9 at any moment.

Layout (all in OUT, hidden so the walk and users' globs never see them)::

    .tangentbake-manifest.json      the compacted state, replaced atomically
    .tangentbake-manifest.journal   changes since then, one checksummed line per change
    .tangentbake-manifest.lock      flock()ed while a batch runs

Why a journal. The manifest changes once per finished file. Rewriting a JSON of thousands of
entries after every file is quadratic (1,000 files: about 1,000 rewrites of up to 400 kB);
appending one line is constant. A line is written with a single ``write()`` on an O_APPEND
descriptor, after the output it describes has been renamed into place, so a process killed at
any moment leaves at worst a missing last line (then that file is redone) and never an entry
for an output that is not there. Each line carries a checksum of its JSON; lines that do not
check out (a torn tail after a power loss) are ignored, which again only causes redoing.

Compaction writes the state to a temporary file, fsyncs it, renames it over the manifest, and
only then empties the journal. It happens when a run opens the manifest and when it closes it,
each time only when there is something to fold in (a journal with lines, a manifest that does
not exist yet or could not be read, changes made by this run): a run that changes nothing
writes nothing. Replaying a journal over a manifest that already contains it
gives the same state (every line is an assignment or a deletion of one entry), so a kill between
the rename and the truncation is harmless.

Sharded runs (``--shard K/N``) keep their own manifest, ``.tangentbake-manifest.shard-K-of-N.*``,
so CI jobs writing one OUT concurrently never share a file; each locks only its own.
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
from pathlib import Path

from ..errors import OutputError
from .hashing import blake2b

FORMAT = "tangentbake-batch-manifest"
FORMAT_VERSION = 1
PREFIX = ".tangentbake-manifest"


def manifest_stem(shard: tuple[int, int] | None) -> str:
    return PREFIX if shard is None else f"{PREFIX}.shard-{shard[0]}-of-{shard[1]}"


def _checksum(text: str) -> str:
    return blake2b(text.encode("utf-8"), digest_size=8).hexdigest()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a fsynced temporary file and a rename, the folder
    fsynced after (files.AtomicFiles); a failure is an OutputError naming ``path``."""
    from ..io.files import AtomicFiles, sync_folder

    with AtomicFiles(durable=True) as outputs:
        outputs.stage(path, lambda handle: handle.write(data))
        outputs.commit()
    sync_folder(path)


def sync_filesystem(folder: Path) -> None:
    """Flush every written file of the file system holding ``folder`` to disk (Linux syncfs;
    elsewhere sync). One call after a batch replaces an fsync per output: on a tree of small
    files those fsyncs were 40 % of a worker's time and serialize between workers."""
    try:
        descriptor = os.open(folder, os.O_RDONLY)
    except OSError:
        os.sync()
        return
    try:
        if sys.platform.startswith("linux"):
            import ctypes

            if ctypes.CDLL(None, use_errno=True).syncfs(descriptor) == 0:
                return
        os.sync()
    except (OSError, AttributeError):
        os.sync()
    finally:
        os.close(descriptor)


class Manifest:
    """Entries keyed by input path relative to SRC; see the module docstring for the files."""

    def __init__(self, out_dir: Path, shard: tuple[int, int] | None = None):
        self.out_dir = Path(out_dir)
        stem = manifest_stem(shard)
        self.path = self.out_dir / f"{stem}.json"
        self.journal_path = self.out_dir / f"{stem}.journal"
        self.lock_path = self.out_dir / f"{stem}.lock"
        self.entries: dict[str, dict] = {}
        self.warnings: list[str] = []
        self._lock_fd: int | None = None
        self._journal_fd: int | None = None
        # Whether the files on disk hold exactly ``entries`` (a loaded manifest, an empty journal,
        # nothing set since): then compact() has nothing to write.
        self._clean = False

    # ------------------------------------------------------------------ open / close

    def open(self) -> "Manifest":
        """Lock, load (manifest + journal), compact, and start a fresh journal."""
        self._lock_fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._lock_fd)
            self._lock_fd = None
            raise OutputError(
                f"{self.out_dir}: another tangentbake batch is writing this folder "
                f"(it holds {self.lock_path.name}); wait for it or use another output folder"
            ) from None
        self._load()
        if not self._clean:
            self.compact()
        return self

    @property
    def lock_fd(self) -> int | None:
        """The descriptor of the lock file while the manifest is open (a file the run may touch)."""
        return self._lock_fd

    def close(self) -> None:
        if self._journal_fd is not None:
            os.close(self._journal_fd)
            self._journal_fd = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing releases the flock
            self._lock_fd = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    def _load(self) -> None:
        self.entries = {}
        loaded = False
        if self.path.exists():
            try:
                tree = json.loads(self.path.read_bytes().decode("utf-8"))
                if not isinstance(tree, dict) or tree.get("format") != FORMAT:
                    raise ValueError("not a tangentbake manifest")
                if tree.get("format_version") != FORMAT_VERSION:
                    raise ValueError(f"format version {tree.get('format_version')} (this tool writes {FORMAT_VERSION})")
                entries = tree.get("entries")
                if not isinstance(entries, dict):
                    raise ValueError("no entries")
                self.entries = entries
                loaded = True
            except (OSError, ValueError, UnicodeDecodeError) as error:
                # Never trust what we cannot read: start empty, which redoes every file.
                self.warnings.append(f"{self.path}: unreadable manifest ({error}); every file will be redone")
                self.entries = {}
        data = b""
        try:
            data = self.journal_path.read_bytes()
        except FileNotFoundError:
            pass
        except OSError as error:
            self.warnings.append(f"{self.journal_path}: unreadable journal ({error.strerror}); files it recorded will be redone")
            loaded = False
        for line in data.split(b"\n"):
            self._replay(line)
        self._clean = loaded and not data

    def _replay(self, line: bytes) -> None:
        try:
            text = line.decode("utf-8")
            check, _, body = text.partition(" ")
            if not body or _checksum(body) != check:
                return
            change = json.loads(body)
            if change.get("op") == "set" and isinstance(change.get("entry"), dict):
                self.entries[change["path"]] = change["entry"]
            elif change.get("op") == "delete":
                self.entries.pop(change["path"], None)
        except (UnicodeDecodeError, ValueError, KeyError, AttributeError):
            return

    # ------------------------------------------------------------------ changes

    def _append(self, change: dict) -> None:
        self._clean = False
        if self._journal_fd is None:
            self._journal_fd = os.open(self.journal_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        body = json.dumps(change, separators=(",", ":"), ensure_ascii=False)
        # One write() per line: a kill can lose the line, not leave half of it followed by more.
        os.write(self._journal_fd, f"{_checksum(body)} {body}\n".encode("utf-8"))

    def set(self, path: str, entry: dict) -> None:
        self.entries[path] = entry
        self._append({"op": "set", "path": path, "entry": entry})

    def delete(self, path: str) -> None:
        if path in self.entries:
            del self.entries[path]
            self._append({"op": "delete", "path": path})

    def compact(self, force: bool = True) -> None:
        """Fold the journal into the manifest file; with ``force=False`` only when there is
        something to fold in (see the module docstring)."""
        if not force and self._clean:
            return
        tree = {"format": FORMAT, "format_version": FORMAT_VERSION, "entries": dict(sorted(self.entries.items()))}
        # One line: json.dumps with an indent runs the pure-Python encoder, 10x slower on big trees.
        write_atomic(self.path, json.dumps(tree, separators=(",", ":"), ensure_ascii=False).encode("utf-8"))
        if self._journal_fd is None:
            self._journal_fd = os.open(self.journal_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        os.ftruncate(self._journal_fd, 0)
        self._clean = True


def other_manifest_outputs(out_dir: Path, own: Path) -> set[str]:
    """Outputs listed by the other manifests in OUT (other shards), so pruning never deletes a
    file another manifest still claims (two .gltf in one folder can share a copied image)."""
    claimed: set[str] = set()
    for path in Path(out_dir).glob(f"{PREFIX}*.json"):
        if path == own:
            continue
        try:
            tree = json.loads(path.read_bytes().decode("utf-8"))
            for entry in tree.get("entries", {}).values():
                claimed.update(entry.get("outputs", {}))
        except (OSError, ValueError, UnicodeDecodeError, AttributeError):
            continue
    return claimed
