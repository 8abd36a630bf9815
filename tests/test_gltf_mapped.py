"""A large GLB is mapped instead of read (gltf/document.py: _file_bytes): the same document, the
same arrays and the same baked bytes as the read."""

from __future__ import annotations

import hashlib
import mmap
from pathlib import Path

import numpy as np
import pytest

from tangentbake.gltf import document as D
from tangentbake.gltf.reader import read_gltf

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
GLBS = ["NormalTangentTest/NormalTangentTest.glb", "AnisotropyRotationTest/AnisotropyRotationTest.glb", "BakeMap/bunny_low.glb"]


def _read(path, monkeypatch, mapped: bool):
    monkeypatch.setattr(D, "MAP_AT_LEAST", 0 if mapped else 1 << 62)
    return D.read_document(path)


@pytest.mark.parametrize("name", GLBS)
def test_a_mapped_glb_reads_as_the_read_one(name, monkeypatch):
    path = FIXTURES / name
    read, mapped = _read(path, monkeypatch, False), _read(path, monkeypatch, True)
    assert read.json == mapped.json
    assert [bytes(b) for b in read.buffers] == [bytes(b) for b in mapped.buffers]
    assert isinstance(mapped.buffers[0].obj, mmap.mmap) and isinstance(read.buffers[0].obj, bytes)
    for index in range(len(read.list("accessors"))):
        a, b = D.read_accessor(read, index), D.read_accessor(mapped, index)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()


def test_the_bake_of_a_mapped_glb_is_the_bake_of_the_read_one(tmp_path, monkeypatch):
    from tangentbake.bake.run import bake_file

    digests = []
    for mapped in (False, True):
        monkeypatch.setattr(D, "MAP_AT_LEAST", 0 if mapped else 1 << 62)
        out = tmp_path / f"out{mapped}.glb"
        bake_file(FIXTURES / GLBS[0], out)
        digests.append(hashlib.sha256(out.read_bytes()).hexdigest())
    assert digests[0] == digests[1]


def test_small_and_non_glb_files_are_read_and_an_empty_glb_is_refused(tmp_path, monkeypatch):
    gltf = FIXTURES / "Cube" / "Cube.gltf"
    monkeypatch.setattr(D, "MAP_AT_LEAST", 0)
    assert isinstance(D._file_bytes(gltf), bytes)
    empty = tmp_path / "empty.glb"
    empty.write_bytes(b"")
    assert D._file_bytes(empty) == b""  # mmap refuses an empty file: read instead
    with pytest.raises(D.InputError, match="empty file"):
        D.read_document(empty)
    assert len(read_gltf(FIXTURES / GLBS[0]).primitives) >= 1
    assert np.frombuffer(D._file_bytes(FIXTURES / GLBS[0])[:4], np.uint8).tobytes() == b"glTF"


def test_the_writer_copies_mapped_parts_from_the_file_and_writes_them_where_it_cannot(tmp_path, monkeypatch):
    import io

    from tangentbake.gltf import writer as W

    monkeypatch.setattr(D, "MAP_AT_LEAST", 0)
    document = D.read_document(FIXTURES / GLBS[0])
    chunk = document.buffers[0]
    parts = [b"head", chunk[5:1000], b"", chunk[:0], chunk[3:], b"tail"]
    expected = b"".join(bytes(p) for p in parts)
    assert D.mapped_source(chunk[5:1000])[1] == D.mapped_source(chunk)[1] + 5
    sent = []
    real = W._sent
    monkeypatch.setattr(W, "_sent", lambda *a: sent.append(real(*a)) or sent[-1])
    with open(tmp_path / "out.bin", "wb") as handle:  # a file: sendfile, then the handle's position after it
        W._write_parts(handle, parts)
        assert handle.tell() == len(expected)
    assert (tmp_path / "out.bin").read_bytes() == expected and sent == [True, True]
    memory = io.BytesIO()  # no descriptor: written
    W._write_parts(memory, parts)
    assert memory.getvalue() == expected and sent[2:] == [False, False]


def test_a_kernel_that_cannot_sendfile_gets_the_mapped_parts_written(tmp_path, monkeypatch):
    import errno

    from tangentbake.gltf import writer as W

    monkeypatch.setattr(D, "MAP_AT_LEAST", 0)
    chunk = D.read_document(FIXTURES / GLBS[0]).buffers[0]

    def refuse(*args):
        raise OSError(errno.ENOTSOCK, "Socket operation on non-socket")  # macOS: sendfile only to sockets

    monkeypatch.setattr(W.os, "sendfile", refuse)
    with open(tmp_path / "out.bin", "wb") as handle:
        W._write_parts(handle, [b"x", chunk[7:], b"y"])
    assert (tmp_path / "out.bin").read_bytes() == b"x" + bytes(chunk[7:]) + b"y"


def _touched(path: Path) -> None:
    """The file's modification time moved on, its size kept: what an in-place rewrite leaves."""
    status = path.stat()
    import os

    os.utime(path, ns=(status.st_atime_ns, status.st_mtime_ns + 1_000_000_000))


def test_a_mapped_input_rewritten_in_place_while_read_is_refused(tmp_path, monkeypatch):
    source = tmp_path / "in.glb"
    source.write_bytes((FIXTURES / GLBS[0]).read_bytes())
    monkeypatch.setattr(D, "MAP_AT_LEAST", 0)
    document = D.read_document(source)
    D.check_document_unchanged(document)  # untouched: nothing to say
    _touched(source)
    with pytest.raises(D.InputError) as caught:
        D.check_document_unchanged(document)
    assert str(source) in str(caught.value) and "changed while it was being read" in str(caught.value)
    monkeypatch.setattr(D, "MAP_AT_LEAST", 1 << 62)  # a read file is the bytes read: nothing to check
    D.check_document_unchanged(D.read_document(source))


def test_a_mapped_input_rewritten_in_place_before_the_write_leaves_no_output(tmp_path, monkeypatch):
    from tangentbake.bake.run import bake_file
    from tangentbake.gltf import reader

    source, out = tmp_path / "in.glb", tmp_path / "out.glb"
    source.write_bytes((FIXTURES / GLBS[0]).read_bytes())
    monkeypatch.setattr(D, "MAP_AT_LEAST", 0)
    real = reader.read_gltf

    def read_then_rewritten(path):
        asset = real(path)
        _touched(source)  # after the reader's own check: the writer's must find it
        return asset

    monkeypatch.setattr(reader, "read_gltf", read_then_rewritten)
    with pytest.raises(D.InputError, match="changed while it was being read"):
        bake_file(source, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.glb"]  # no output, no temporary left
