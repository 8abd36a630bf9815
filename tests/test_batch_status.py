"""batch decides from file status first (tangentbake/batch/hashing.py): a no-change run reads no
input byte and writes nothing, and every change the status can show is seen — a file rewritten
with its size and mtime kept, one replaced by another of the same size, a renamed one — and one it
cannot (a rewrite within the file system's timestamp granularity) is caught because a young status
is never trusted.

The clock: the runs here come seconds or milliseconds after their files were written, so the run's
reference time is moved (``later``) to stand for a run that starts some seconds after; a file system
with coarse timestamps is stood in for by replacing ``hashing.status``.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import PurePosixPath
from types import SimpleNamespace

import pytest
from batch_cli import batch, output_files
from batch_tree import write_obj

from tangentbake.batch import hashing
from tangentbake.batch.manifest import Manifest
from tangentbake.batch.walk import output_path
from tangentbake.bench import generate

MANIFEST = ".tangentbake-manifest.json"
JOURNAL = ".tangentbake-manifest.journal"
NAMES = ["a.obj", "b.obj", "sub/c.obj", "sub/deep/d.obj"]


def _write(path, index: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_obj(path, generate.torus(8, 6, R=1.25 + 0.125 * index)[0])


def _variant(path, into=None) -> None:
    """Other bytes of the same size: the last digit of the first vertex line changed (a slightly
    moved vertex), written over ``into`` (in place when None)."""
    lines = path.read_text().split("\n")
    first = next(i for i, line in enumerate(lines) if line.startswith("v "))
    line = lines[first]
    lines[first] = line[:-1] + str((int(line[-1]) + 1) % 10)
    (into or path).write_text("\n".join(lines))


@pytest.fixture
def later(monkeypatch):
    """The run's reference time moved ``seconds`` into the future (a run that starts that long after
    the files were written); returns the setter."""
    real = hashing.reference_time

    def set_offset(seconds: float) -> None:
        monkeypatch.setattr(hashing, "reference_time", lambda fd=None: real(fd) + int(seconds * 1e9))

    return set_offset


@pytest.fixture
def reads(monkeypatch):
    """The inputs whose bytes were hashed, in order (file_digest calls, relative to SRC)."""
    read = []
    digest = hashing.file_digest

    def counted(path):
        read.append(path)
        return digest(path)

    monkeypatch.setattr(hashing, "file_digest", counted)
    return read


@pytest.fixture
def tree(tmp_path, later):
    """SRC with NAMES (a.obj and b.obj of one size, other bytes), OUT baked once by a run that
    started 3 s after they were written (so their statuses are settled and recorded)."""
    src, out = tmp_path / "src", tmp_path / "out"
    for index, name in enumerate(NAMES):
        _write(src / name, index)
    _variant(src / "a.obj", src / "b.obj")  # a and b: the same size, other bytes
    later(3.0)
    first = batch(src, "-o", out, "-q", "--jobs", 1)
    assert first.with_status("ok") == sorted(NAMES)
    return SimpleNamespace(src=src, out=out)


def _entries(out) -> dict:
    return json.loads((out / MANIFEST).read_text(encoding="utf-8"))["entries"]


def _fresh_bake(tmp_path, source_file, name: str) -> bytes:
    """The output of a batch of one file holding ``source_file``'s bytes, in a folder of its own."""
    alone = tmp_path / "alone" / os.path.dirname(name)
    alone.mkdir(parents=True)
    shutil.copyfile(source_file, alone / os.path.basename(name))
    out = tmp_path / "alone-out"
    batch(tmp_path / "alone", "-o", out, "-q", "--jobs", 1)
    return output_files(out)[output_path(name, "glb")]


def test_a_no_change_run_reads_no_input_and_writes_nothing(tree, reads):
    entries = _entries(tree.out)
    for name in NAMES:  # the statuses were settled at the first run: recorded beside the hashes
        recorded = entries[name]["inputs"][name]["stat"]
        stat = (tree.src / name).stat()
        assert recorded == [stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns, stat.st_ino]
    manifest = tree.out / MANIFEST
    before = (manifest.read_bytes(), manifest.stat().st_mtime_ns, manifest.stat().st_ino)
    outputs = output_files(tree.out)
    run = batch(tree.src, "-o", tree.out, "-q", "--jobs", 1)
    assert run.with_status("skipped") == sorted(NAMES) and run.summary["tasks"] == 0
    assert reads == []  # one stat per input, not a byte read
    assert (manifest.read_bytes(), manifest.stat().st_mtime_ns, manifest.stat().st_ino) == before
    assert (tree.out / JOURNAL).read_bytes() == b""
    assert output_files(tree.out) == outputs


def test_rehash_reads_every_input(tree, reads):
    run = batch(tree.src, "-o", tree.out, "-q", "--jobs", 1, "--rehash")
    assert run.with_status("skipped") == sorted(NAMES)
    assert sorted(os.path.relpath(path, tree.src) for path in reads) == sorted(NAMES)


def test_a_touched_file_is_read_once_and_then_trusted_again(tree, reads):
    path = tree.src / "b.obj"
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 7_000_000_000))
    run = batch(tree.src, "-o", tree.out, "-q", "--jobs", 1)
    assert run.with_status("skipped") == sorted(NAMES)  # same bytes: nothing redone
    assert [os.path.relpath(p, tree.src) for p in reads] == ["b.obj"]
    # The new status is recorded (the reference is 3 s ahead, the mtime 7 s ahead: not settled
    # yet, so it is read again until it is)
    assert "stat" not in _entries(tree.out)["b.obj"]["inputs"]["b.obj"]
    reads.clear()
    batch(tree.src, "-o", tree.out, "-q", "--jobs", 1)
    assert [os.path.relpath(p, tree.src) for p in reads] == ["b.obj"]


def test_a_young_file_is_read_again_until_its_status_has_settled(tmp_path, later, reads):
    src, out = tmp_path / "src", tmp_path / "out"
    _write(src / "a.obj", 0)
    later(0.0)  # the run starts right after the write: the status may not show a rewrite yet
    batch(src, "-o", out, "-q", "--jobs", 1)
    assert "stat" not in _entries(out)["a.obj"]["inputs"]["a.obj"]
    reads.clear()
    later(3.0)  # a run seconds later reads it again, finds the same bytes and records the status
    assert batch(src, "-o", out, "-q", "--jobs", 1).with_status("skipped") == ["a.obj"]
    assert [os.path.relpath(p, src) for p in reads] == ["a.obj"]
    assert "stat" in _entries(out)["a.obj"]["inputs"]["a.obj"]
    reads.clear()
    assert batch(src, "-o", out, "-q", "--jobs", 1).with_status("skipped") == ["a.obj"]
    assert reads == []


def test_a_file_rewritten_within_the_timestamp_granularity_is_redone(tmp_path, later, monkeypatch):
    # A file system with whole-second timestamps: a rewrite of the same size in the same second
    # leaves every field of the status as it was. Stood in for by a status that never changes.
    src, out = tmp_path / "src", tmp_path / "out"
    path = src / "a.obj"
    _write(path, 0)
    real = path.stat()
    second = real.st_mtime_ns // 1_000_000_000 * 1_000_000_000
    frozen = SimpleNamespace(st_size=real.st_size, st_mtime_ns=second, st_ctime_ns=second, st_ino=real.st_ino)
    status, target = hashing.status, os.path.realpath(path)
    monkeypatch.setattr(hashing, "status", lambda p: frozen if os.path.realpath(p) == target else status(p))
    # Both runs within that second by the file system's clock.
    reference = second + 500_000_000
    monkeypatch.setattr(hashing, "reference_time", lambda fd=None: reference)
    first = batch(src, "-o", out, "-q", "--jobs", 1)
    assert first.with_status("ok") == ["a.obj"]
    _variant(path)  # other bytes, same size, same inode
    assert path.stat().st_size == frozen.st_size
    run = batch(src, "-o", out, "-q", "--jobs", 1)
    assert run.with_status("ok") == ["a.obj"] and run.by_path()["a.obj"]["reason"] == "input changed"
    assert output_files(out)["a.glb"] == _fresh_bake(tmp_path, path, "a.obj")


def test_a_rewrite_that_keeps_size_and_mtime_is_seen_by_its_ctime(tree, tmp_path, reads):
    path = tree.src / "a.obj"
    stat = path.stat()
    _variant(path)  # in place: same inode, same size, other bytes
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # the old mtime put back
    new = path.stat()
    assert (new.st_size, new.st_mtime_ns, new.st_ino) == (stat.st_size, stat.st_mtime_ns, stat.st_ino)
    run = batch(tree.src, "-o", tree.out, "-q", "--jobs", 1)
    assert run.with_status("ok") == ["a.obj"] and run.by_path()["a.obj"]["reason"] == "input changed"
    assert [os.path.relpath(p, tree.src) for p in reads] == ["a.obj"]
    assert output_files(tree.out)["a.glb"] == _fresh_bake(tmp_path, path, "a.obj")


def test_a_file_replaced_by_one_of_the_same_size_and_mtime_is_redone(tree, tmp_path):
    # cp -p, tar or rsync -t: another file (a new inode) with the old one's size and mtime
    path = tree.src / "sub/c.obj"
    stat = path.stat()
    staged = tree.src / "sub/.c.obj.new"  # hidden: the walk never sees it
    _variant(path, staged)
    os.utime(staged, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    os.replace(staged, path)
    new = path.stat()
    assert (new.st_size, new.st_mtime_ns) == (stat.st_size, stat.st_mtime_ns) and new.st_ino != stat.st_ino
    run = batch(tree.src, "-o", tree.out, "-q", "--jobs", 1)
    assert run.with_status("ok") == ["sub/c.obj"] and run.by_path()["sub/c.obj"]["reason"] == "input changed"
    assert run.with_status("skipped") == sorted(set(NAMES) - {"sub/c.obj"})
    assert output_files(tree.out)["sub/c.glb"] == _fresh_bake(tmp_path, path, "sub/c.obj")


def test_a_renamed_file_is_baked_under_its_new_name_and_the_old_output_is_orphaned(tree, tmp_path):
    old_output = output_files(tree.out)["b.glb"]
    os.rename(tree.src / "b.obj", tree.src / "renamed.obj")  # same inode, mtime and size
    run = batch(tree.src, "-o", tree.out, "-q", "--jobs", 1, "--prune")
    assert run.with_status("ok") == ["renamed.obj"] and run.by_path()["renamed.obj"]["reason"] == "new"
    assert run.with_status("pruned") == ["b.obj"]
    outputs = output_files(tree.out)
    assert "b.glb" not in outputs and outputs["renamed.glb"] == old_output  # the same bytes, baked again


def test_a_file_renamed_over_another_of_the_same_size_and_mtime_is_redone(tree, tmp_path):
    # mv b.obj a.obj after b was given a's mtime: a's path, size and mtime are what the manifest
    # recorded; the inode (and ctime) are b's.
    a, b = tree.src / "a.obj", tree.src / "b.obj"
    stat = a.stat()
    os.utime(b, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    expected = _fresh_bake(tmp_path, b, "a.obj")
    os.rename(b, a)
    assert (a.stat().st_size, a.stat().st_mtime_ns) == (stat.st_size, stat.st_mtime_ns)
    run = batch(tree.src, "-o", tree.out, "-q", "--jobs", 1)
    assert run.with_status("ok") == ["a.obj"] and run.by_path()["a.obj"]["reason"] == "input changed"
    assert run.with_status("orphaned") == ["b.obj"]
    assert output_files(tree.out)["a.glb"] == expected


def test_a_deleted_and_recreated_file_of_the_same_status_but_a_new_ctime_is_redone(tree, tmp_path):
    path = tree.src / "sub/deep/d.obj"
    stat = path.stat()
    staged = tmp_path / "d.obj"
    _variant(path, staged)
    path.unlink()
    shutil.copyfile(staged, path)  # the inode number may well be reused; the ctime cannot be set back
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    run = batch(tree.src, "-o", tree.out, "-q", "--jobs", 1)
    assert run.with_status("ok") == ["sub/deep/d.obj"]
    assert output_files(tree.out)["sub/deep/d.glb"] == _fresh_bake(tmp_path, path, "sub/deep/d.obj")


def test_the_reference_time_is_the_earlier_of_the_two_clocks(tmp_path, monkeypatch):
    with Manifest(tmp_path) as manifest:
        fd = manifest.lock_fd
        monkeypatch.setattr(hashing.time, "time_ns", lambda: 2**62)  # this process's clock far ahead
        assert hashing.reference_time(fd) == os.fstat(fd).st_mtime_ns  # the file system's
        monkeypatch.setattr(hashing.time, "time_ns", lambda: 1_000)  # this process's clock far behind
        assert hashing.reference_time(fd) == 1_000
        assert hashing.reference_time(None) == 1_000


def test_status_alone_decides_only_with_every_recorded_status():
    root = os.path.dirname(__file__)
    name = os.path.basename(__file__)
    stat = os.stat(__file__)
    settled = {"hash": "0" * 32, "stat": [stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns, stat.st_ino]}
    assert hashing.unchanged(root, name, {name: settled}) == (hashing.input_digest(name, {name: settled}), {name: settled})
    assert hashing.unchanged(root, name, {name: {"hash": "0" * 32}}) is None  # no settled status
    assert hashing.unchanged(root, name, {name: {**settled, "stat": [stat.st_size + 1, *settled["stat"][1:]]}}) is None
    assert hashing.unchanged(root, name, {name: settled, "gone.bin": settled}) is None  # a dependency vanished
    assert hashing.unchanged(root, name, {name: {**settled, "hash": hashing.MISSING}}) is None
    assert hashing.unchanged(root, name, None) is None


@pytest.mark.parametrize("relative", ["a.obj", "x/y.z.glb", "noext", "x/a.", "x.y/z", "a..b", "d/e/f.tar.gz", "x/.a.b"])
def test_output_path_is_the_paths_with_suffix(relative):
    assert output_path(relative, "glb") == str(PurePosixPath(relative).with_suffix(".glb"))
    assert output_path(relative, "gltf") == str(PurePosixPath(relative).with_suffix(".gltf"))
