"""Find the input files of a batch: walk SRC, filter with globs, shard, map to output paths.

Globs match the path relative to SRC, with forward slashes, case-sensitively:

* ``*`` matches within one path component, ``?`` one character of a component, ``[abc]`` one
  of a set; ``**`` as a whole component matches any number of components, zero included
  (``characters/**`` is everything under characters/, ``**/*.obj`` every OBJ at any depth).
* A pattern without a ``/`` matches the file *name* at any depth (``*.obj``), as in .gitignore:
  the common case stays short.

We translate globs to regular expressions ourselves instead of using fnmatch (whose ``*``
crosses ``/``) or PurePath.match (no ``**`` before Python 3.13), so matching is the same on
every supported Python.

The walk visits directories in sorted order and returns sorted relative paths, so the order of
the work, the report and the shards never depends on the file system's directory order.
Hidden directories and files (names starting with '.') are skipped: they hold VCS metadata and
our own manifest and temporary files.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from ..errors import OptionsError

# Every format ingest reads (ingest.load dispatches glTF itself and the rest to load_mesh).
from ..formats import FORMATS as _MESH_FORMATS
from ..formats import GLTF_FORMATS
from .hashing import blake2b

INPUT_FORMATS = GLTF_FORMATS + tuple(_MESH_FORMATS)
DEFAULT_INCLUDE = tuple(f"*.{extension}" for extension in INPUT_FORMATS)
OUTPUT_FORMATS = ("glb", "gltf")


def _glob_to_regex(pattern: str) -> str:
    parts = pattern.split("/")
    out = []
    for index, part in enumerate(parts):
        last = index == len(parts) - 1
        if part == "**":
            # Zero or more whole components; at the end it also matches the files below.
            out.append(".*" if last else "(?:[^/]+/)*")
            continue
        regex = []
        i = 0
        while i < len(part):
            char = part[i]
            if char == "*":
                regex.append("[^/]*")
            elif char == "?":
                regex.append("[^/]")
            elif char == "[":
                end = part.find("]", i + 2 if part[i + 1 : i + 2] in ("!", "^") else i + 1)
                if end == -1:
                    regex.append(re.escape(char))
                else:
                    body = part[i + 1 : end]
                    negate = body[:1] in ("!", "^")
                    body = body[1:] if negate else body
                    body = body.replace("\\", "\\\\")
                    regex.append(f"[{'^/' if negate else ''}{body}]")
                    i = end
            else:
                regex.append(re.escape(char))
            i += 1
        out.append("".join(regex) + ("" if last else "/"))
    return "".join(out)


class GlobSet:
    """A list of globs; ``match(relative_path)`` is true when any matches."""

    def __init__(self, patterns, what: str = "glob", ignore_case: bool = False):
        self.patterns = tuple(patterns)
        regexes = []
        for pattern in self.patterns:
            if not isinstance(pattern, str) or not pattern or pattern.startswith("/"):
                raise OptionsError(f"{what} {pattern!r} must be a non-empty path relative to the source folder")
            body = pattern.rstrip("/")
            if "/" not in body:
                body = "**/" + body
            regexes.append(_glob_to_regex(body))
        flags = re.IGNORECASE if ignore_case else 0
        self._regex = re.compile("(?:" + "|".join(f"(?:{r})" for r in regexes) + ")$" if regexes else r"(?!)", flags)

    def match(self, relative: str) -> bool:
        return self._regex.match(relative) is not None


def walk(source: Path, include: GlobSet, exclude: GlobSet, skip_dir: Path | None = None) -> list[str]:
    """Relative POSIX paths of the files under ``source`` that ``include`` and not ``exclude`` match.

    skip_dir: a folder never entered (the output folder when it lies inside the source).
    """
    found = []
    skip = None if skip_dir is None else os.path.realpath(skip_dir)

    def visit(folder: str, prefix: str):
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError as error:
            raise OptionsError(f"{folder}: cannot list the folder ({error.strerror or error})") from None
        for entry in entries:
            if entry.name.startswith("."):
                continue
            relative = prefix + entry.name
            # Directory symlinks are not followed: a link back up the tree would never end.
            if entry.is_dir(follow_symlinks=False):
                if skip is not None and os.path.realpath(entry.path) == skip:
                    continue
                if exclude.match(relative) or exclude.match(relative + "/"):
                    continue
                visit(entry.path, relative + "/")
            elif entry.is_file():
                if include.match(relative) and not exclude.match(relative):
                    found.append(relative)

    visit(os.fspath(source), "")
    return found


class Presence:
    """Whether an input is still in the tree: ``present(relative)`` is true when an unfiltered walk
    of ``source`` would find ``relative`` (whatever the globs and the shard): a file (or a link to
    one) reached through real folders, no component hidden, not inside ``skip_dir``.

    This, not the walk's filtered result, decides what is orphaned: a file the globs leave out
    has not vanished. Each folder is listed once, as the walk lists it (a filtered run over a
    large manifest asks about many files in few folders; one listing is cheaper than a stat per
    file, and judges links and hidden names exactly as the walk does).
    """

    def __init__(self, source: Path, skip_dir: Path | None = None):
        self.source = os.fspath(source)
        self.skip = None if skip_dir is None else os.path.realpath(skip_dir)
        self._listings: dict[str, tuple[frozenset, frozenset] | None] = {}

    def _listing(self, prefix: str) -> tuple[frozenset, frozenset] | None:
        """(file names, folder names) of the folder ``prefix`` ("" is the source), None when the
        walk would not enter it."""
        if prefix in self._listings:
            return self._listings[prefix]
        listing = None
        if prefix:
            parent, _, name = prefix.rpartition("/")
            up = self._listing(parent)
            walkable = up is not None and name in up[1]
        else:
            walkable = True
        path = os.path.join(self.source, prefix) if prefix else self.source
        if walkable and (self.skip is None or os.path.realpath(path) != self.skip):
            try:
                with os.scandir(path) as entries:
                    files, folders = set(), set()
                    for entry in entries:
                        if entry.name.startswith("."):
                            continue
                        if entry.is_dir(follow_symlinks=False):  # folder links are not followed
                            folders.add(entry.name)
                        elif entry.is_file():
                            files.add(entry.name)
                listing = (frozenset(files), frozenset(folders))
            except OSError:
                listing = None
        self._listings[prefix] = listing
        return listing

    def __call__(self, relative: str) -> bool:
        parent, _, name = relative.rpartition("/")
        listing = self._listing(parent)
        return listing is not None and name in listing[0]


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``"K/N"`` (1 ≤ K ≤ N) to (K, N)."""
    if text is None:
        return None
    match = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not match:
        raise OptionsError(f"--shard must look like K/N (e.g. 2/8), got {text!r}")
    k, n = int(match.group(1)), int(match.group(2))
    if n < 1 or not (1 <= k <= n):
        raise OptionsError(f"--shard {text}: K must be between 1 and N (shards are numbered from 1)")
    return k, n


def shard_of(relative: str, count: int) -> int:
    """The shard (1..count) a path belongs to: a hash of the path, so it never moves when other
    files are added or removed and is the same on every machine."""
    digest = blake2b(relative.encode("utf-8"), digest_size=8).digest()
    return int.from_bytes(digest, "big") % count + 1


def output_path(relative: str, fmt: str) -> str:
    """The output's path relative to OUT: the input's, with the output extension (what
    ``PurePosixPath(relative).with_suffix("." + fmt)`` gives for the walk's paths, in string
    operations: pathlib was a fifth of a no-change run's planning)."""
    folder, slash, name = relative.rpartition("/")
    dot = name.rfind(".")
    stem = name[:dot] if 0 < dot < len(name) - 1 else name
    if not stem:
        raise ValueError(f"{relative!r} has an empty name")
    return f"{folder}{slash}{stem}.{fmt}"
