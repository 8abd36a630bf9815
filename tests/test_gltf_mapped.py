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
