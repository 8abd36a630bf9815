"""Fingerprints of inputs: the file's bytes and every external file its output depends on.

A glTF's output depends on its external buffers (``buffers[].uri``) and images
(``images[].uri``: embedded in a GLB output, copied beside a .gltf one), so they are part of the
fingerprint: editing a texture redoes the asset. data: URIs are inside the file already. Other
formats have no dependencies that can be found before the bake (ingest skips OBJ materials, see
ingest/load.py, so an .mtl file cannot change the output); an FBX's or USD's normal maps are
found by its reader, and the bake's summary names them (``depends_on``): add_dependencies puts
them into the manifest after the bake, so the next run fingerprints them like a glTF's.

Cost, and the status check. Hashing reads every byte (blake2b, about 1 GB/s on one core), which
for a texture-heavy tree of tens of GB would dominate a no-change run. Like git's index, the
manifest keeps each file's status beside its hash: [size, mtime_ns, ctime_ns, inode]. A file
whose status is unchanged is not read again; any difference (a rewrite, a ``touch``, a copy
with its mtime kept, which gets a new inode and ctime, a rename over it, a chmod) reads it. The
ctime matters because no program can set it: a file replaced by one of the same size whose mtime
was set back (``cp -p``, ``tar``, ``rsync -t``) still differs there.

The racy case is a file written again within the file system's timestamp granularity of an
earlier write that we had already hashed: its status then looks unchanged. git calls such index
entries "racily clean" and compares their contents whenever their mtime is not older than the
index file's own. Here a status is *settled* only when both its mtime and its ctime are at least
RACY_NS older than the run's reference time, taken before any file is stat'ed; only a settled
status is recorded, so any younger file is read again by the next run (and from then on trusted
once it has aged). RACY_NS covers the coarsest granularity in use (FAT's 2 s). The reference is
the earlier of this process's clock and, when the runner passes one, the clock of the file system
OUT is on (the mtime it just gave the lock file): as with git's index timestamp, a file system
whose clock lags ours (a network share) cannot make a young file look old. ``--rehash`` ignores
every recorded status.
"""

from __future__ import annotations

import json
import os
import struct
import time

try:  # the very function hashlib.blake2b is, without hashlib loading OpenSSL (5 ms of every batch's start-up)
    from _blake2 import blake2b
except ImportError:  # an interpreter without CPython's built-in module
    from hashlib import blake2b

from ..formats import is_gltf

CHUNK = 1 << 20
RACY_NS = 2_000_000_000  # coarser than any file system's mtime granularity we expect (FAT: 2 s)
MISSING = "missing"


def file_digest(path: str) -> str:
    """blake2b-128 of a file's bytes, hex."""
    digest = blake2b(digest_size=16)
    with open(path, "rb") as handle:
        while chunk := handle.read(CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _gltf_json(path: str) -> dict | None:
    """The JSON of a .gltf/.glb, or None when it cannot be read (the bake reports why)."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(20)
            if head[:4] == b"glTF":
                if len(head) < 20:
                    return None
                length, kind = struct.unpack_from("<II", head, 12)
                if kind != 0x4E4F534A or length > 512 * 1024 * 1024:
                    return None
                text = handle.read(length)
            else:
                text = head + handle.read()
        tree = json.loads(text.decode("utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, struct.error, RecursionError):  # deep nesting: the bake says why
        return None
    return tree if isinstance(tree, dict) else None


def dependencies(source_root: str, relative: str) -> list[str]:
    """External files (relative to the source root, POSIX) a glTF input refers to, sorted."""
    if not is_gltf(relative):
        return []
    tree = _gltf_json(os.path.join(source_root, relative))
    if tree is None:
        return []
    from ..gltf.material import dependencies as named  # the reader's own URI rule (no numpy)

    folder = os.path.dirname(relative)
    found = {f"{folder}/{path}" if folder else path for path in named(tree)}
    found.discard(relative)
    return sorted(found)


def status(path: str) -> os.stat_result:
    """The status of an input file (os.stat; one name, so a test can stand in for a file system)."""
    return os.stat(path)


def _stat_key(stat: os.stat_result) -> list[int]:
    return [stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns, stat.st_ino]


def _settled(stat: os.stat_result, reference_ns: int) -> bool:
    """Whether a later change to the file must change its status: its last write (mtime) and its
    last status change (ctime) are both older than the reference by more than any granularity."""
    return max(stat.st_mtime_ns, stat.st_ctime_ns) + RACY_NS < reference_ns


def reference_time(clock_file_fd: int | None = None) -> int:
    """The run's reference time (ns): now, by this process's clock and, with ``clock_file_fd``
    (a file the run may touch), by the file system's, whichever is earlier. Take it before
    stat'ing any input."""
    now = time.time_ns()
    if clock_file_fd is not None:
        try:
            os.utime(clock_file_fd)  # the file system stamps it with its own clock
            now = min(now, os.fstat(clock_file_fd).st_mtime_ns)
        except OSError:
            pass
    return now


def _hash_one(source_root: str, relative: str, cached: dict | None, rehash: bool, now_ns: int) -> dict:
    path = os.path.join(source_root, relative)
    try:
        stat = status(path)
    except OSError:
        return {"hash": MISSING}
    key = _stat_key(stat)
    if not rehash and cached and cached.get("stat") == key and cached.get("hash") not in (None, MISSING):
        return cached
    try:
        value = file_digest(path)
    except OSError:
        return {"hash": MISSING}
    entry = {"hash": value}
    if _settled(stat, now_ns):
        entry["stat"] = key
    return entry


def unchanged(source_root: str, relative: str, cached_inputs: dict | None) -> tuple[str, dict] | None:
    """(input_hash, inputs) from the status alone, when every recorded file of the input still has
    its recorded settled status (no byte read); None when any must be hashed (fingerprint does).
    Only an input whose main file is unchanged keeps its list of dependencies, so the cached list
    is the one fingerprint would use."""
    if not cached_inputs or relative not in cached_inputs:
        return None
    join, stat_of = os.path.join, status
    for name, cached in cached_inputs.items():
        recorded = cached.get("stat")
        if recorded is None or cached.get("hash") in (None, MISSING):
            return None
        try:
            stat = stat_of(join(source_root, name))
        except OSError:
            return None
        if [stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns, stat.st_ino] != recorded:
            return None
    return input_digest(relative, cached_inputs), cached_inputs


def fingerprint(
    source_root: str, relative: str, cached_inputs: dict | None, rehash: bool = False, reference_ns: int | None = None
) -> tuple[str, dict]:
    """(input_hash, inputs) for one input file.

    inputs maps every file read (the input first, then its dependencies) to
    ``{"hash": ..., "stat": [size, mtime_ns, ctime_ns, inode]}`` (stat only when settled, see
    the module docstring). cached_inputs: the same mapping from the manifest, or None.
    reference_ns: the run's reference_time() (now, when not given).
    """
    cached_inputs = cached_inputs or {}
    now_ns = reference_time() if reference_ns is None else reference_ns
    main = _hash_one(source_root, relative, cached_inputs.get(relative), rehash, now_ns)
    cached_main = cached_inputs.get(relative)
    if cached_main is not None and main.get("hash") == cached_main.get("hash") != MISSING:
        # Unchanged bytes: the dependencies named inside (or found by the last bake) are too.
        names = [name for name in cached_inputs if name != relative]
    else:
        names = dependencies(source_root, relative)
    inputs = {relative: main}
    for name in names:
        inputs[name] = _hash_one(source_root, name, cached_inputs.get(name), rehash, now_ns)
    return input_digest(relative, inputs), inputs


def input_digest(relative: str, inputs: dict) -> str:
    """The input hash over the file and its dependencies (in name order, so the order they were
    found in does not matter)."""
    digest = blake2b(digest_size=16)
    for name in [relative, *sorted(name for name in inputs if name != relative)]:
        digest.update(name.encode("utf-8") + b"\0" + inputs[name]["hash"].encode("ascii") + b"\n")
    return digest.hexdigest()


def add_dependencies(source_root: str, relative: str, inputs: dict, used: list[str]) -> tuple[str, dict]:
    """(input_hash, inputs) with the files a bake reported it read (``used``: relative to the
    input's folder, the summary's ``depends_on``) added to ``inputs``: the dependencies no
    parser of the format finds before the bake (an FBX's or USD's normal maps), so the next run
    redoes the asset when one of them changes."""
    folder = os.path.dirname(relative)
    now_ns = reference_time()
    merged = dict(inputs)
    for name in used:
        path = f"{folder}/{name}" if folder else name
        if path not in merged and path != relative:
            merged[path] = _hash_one(source_root, path, None, False, now_ns)
    return input_digest(relative, merged), merged


def pair_fingerprint(
    source_root: str, members: list[str], cached_inputs: dict | None, rehash: bool = False, reference_ns: int | None = None
) -> tuple[str, dict]:
    """(input_hash, inputs) of a --bake-maps pair: its LOW (``members[0]``), HIGH and cage, each
    with the external files it refers to (a glTF's buffers and images), in one mapping. Editing
    any of them redoes the pair. Each member's references are read from its file on every run
    (a HIGH of another name may have taken its place); the stat cache still spares the bytes."""
    cached_inputs = cached_inputs or {}
    now_ns = reference_time() if reference_ns is None else reference_ns
    inputs: dict = {}
    for member in members:
        for name in [member, *dependencies(source_root, member)]:
            if name not in inputs:
                inputs[name] = _hash_one(source_root, name, cached_inputs.get(name), rehash, now_ns)
    return input_digest(members[0], inputs), inputs
