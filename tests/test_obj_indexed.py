"""The fast OBJ reader of v, vt, vn and f lines (tangentbake/ingest/obj_plain.py, read_indexed_obj)
against trimesh's path through the loader: the same primitives bit for bit (positions, normals,
UVs, faces, names) or the same one-line error, on hand-written files, on the fixtures and on
generated meshes of every corner form; and files outside its subset are left to trimesh."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

from tangentbake.errors import InputError
from tangentbake.ingest import load_mesh
from tangentbake.ingest.obj_plain import read_indexed_obj

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
OBJ_FIXTURES = sorted(FIXTURES.rglob("*.obj"))
_LOAD = importlib.import_module("tangentbake.ingest.load")  # the module, not ingest.load

_TRI = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
_UV = "vt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n"
_VN = "vn 0 0 1\nvn 0 1 0\nvn 1 0 0\n"

TAKEN = {
    "v/vt": _TRI + _UV + "f 1/1 2/2 3/3\nf 2/2 4/4 3/3\n",
    "v//vn": _TRI + _VN + "f 1//1 2//1 3//1\nf 2//2 4//3 3//1\n",
    "v/vt/vn": _TRI + _UV + _VN + "f 1/1/1 2/2/1 3/3/1\nf 2/2/2 4/4/3 3/3/1\n",
    "bare v with unused vn": _TRI + _VN + "f 1 2 3\nf 2 4 3\n",
    "v/vt with unused vn": _TRI + _UV + _VN + "f 1/1 2/2 3/3\nf 2/2 4/4 3/3\n",
    "quads v/vt": _TRI + "v 2 0 0\nv 2 1 0\n" + _UV + "f 1/1 2/2 4/4 3/3\nf 2/2 5/1 6/3 4/4\n",
    "quads bare": _TRI + "v 2 0 0\nv 2 1 0\nf 1 2 4 3\nf 2 5 6 4\n",
    "quads v//vn": _TRI + "v 2 0 0\nv 2 1 0\n" + _VN + "f 1//1 2//2 4//3 3//1\nf 2//1 5//1 6//2 4//3\n",
    "pentagons": _TRI + "v 2 0 0\nv 2 1 0\nv 3 3 0\n" + _UV + "f 1/1 2/2 5/3 4/4 3/1\nf 2/2 5/1 7/3 6/4 4/4\n",
    "seams: one v, two vt": _TRI + _UV + "f 1/1 2/2 3/3\nf 2/4 4/4 3/1\n",
    "equal positions in use order": "v 0 0 0\nv 1 0 0\nv 1 0 0\nv 0 1 0\n" + _UV + "f 1/1 3/2 4/3\nf 1/4 2/2 4/3\n",
    "negative indices": _TRI + _UV + _VN + "f -4/-4/-3 -3/-3/-3 -2/-2/-3\nf -3/-3/-2 -1/-1/-1 -2/-2/-3\n",
    "negative and positive to one vertex": _TRI + _UV + "f -4/1 2/2 -2/3\nf 2/2 4/4 3/3\n",
    "bare negative and positive": _TRI + "f -4 2 -2\nf 2 4 3\n",
    "negative indices with later vertices": _TRI + _UV + "f -4/-4 -3/-3 -2/-2\nv 5 5 5\nvt 0.5 0.5\nf -2/-1 -1/-2 -3/-3\n",
    "faces before their vertices": "f 1/1 2/2 3/3\n" + _TRI + _UV,
    "CRLF, tabs and comments": ("# made by hand\r\n" + _TRI + _UV + "\r\n# faces\r\nf 1/1\t2/2 3/3\r\nf 2/2 4/4  3/3")
    .replace("\n", "\r\n")
    .replace("\r\r\n", "\r\n"),
    "numbers in every spelling": "v 1e-3 -2.5E+2 +0.5\nv .5 5. -0\nv 1.000000000000000111 3 -7e30\nvt 0.25 1e-7\nvt -0 .5\n"
    "vt 3 4\nvn 1 2 3\nf 1/1/1 2/2/1 3/3/1\n",
    "utf-8 comment": "# Ünïcode ✓\n" + _TRI + _UV + "f 1/1 2/2 3/3\n",
    "unused vertices and uvs": "v 9 9 9\n" + _TRI + "vt 7 7\n" + _UV + "f 2/2 3/3 4/4\n",
}

LEFT = {
    "mixed sizes": _TRI + _UV + "f 1/1 2/2 3/3\nf 1/1 2/2 4/4 3/3\n",
    "mixed forms": _TRI + _UV + _VN + "f 1/1 2/2 3/3\nf 2/2/1 4/4/1 3/3/1\n",
    "mixed forms within a face": _TRI + _UV + _VN + "f 1/1 2/2/1 3//1\n",
    "object": "o thing\n" + _TRI + _UV + "f 1/1 2/2 3/3\n",
    "group": _TRI + _UV + "g part\nf 1/1 2/2 3/3\n",
    "usemtl": _TRI + _UV + "usemtl stone\nf 1/1 2/2 3/3\n",
    "mtllib": "mtllib x.mtl\n" + _TRI + _UV + "f 1/1 2/2 3/3\n",
    "smoothing": _TRI + _UV + "s 1\nf 1/1 2/2 3/3\n",
    "uvw": _TRI + "vt 0 0 0\nvt 1 0 0\nvt 0 1 0\nf 1/1 2/2 3/3\n",
    "index 0": _TRI + _UV + "f 1/1 2/0 3/3\n",
    "v out of range": _TRI + _UV + "f 1/1 2/2 9/3\n",
    "vt out of range": _TRI + _UV + "f 1/1 2/2 3/9\n",
    "vn out of range": _TRI + _VN + "f 1//1 2//1 3//9\n",
    "negative before the first": _TRI + _UV + "f -4/-4 -3/-3 -2/-2\nv 5 5 5\nf -9/-1 -1/-2 -3/-3\n",
    "vt unused": _TRI + _UV + "f 1 2 3\n",
    "vt named, none given": _TRI + "f 1/1 2/2 3/3\n",
    "vn named, none given": _TRI + "f 1//1 2//1 3//1\n",
    "empty field": _TRI + _UV + "f 1/1/ 2/2/ 3/3/\n",
    "float index": _TRI + _UV + "f 1/1 2/2.0 3/3\n",
    "plus index": _TRI + _UV + "f 1/1 +2/2 3/3\n",
    "vertex colour": "v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\n" + _UV + "f 1/1 2/2 3/3\n",
    "comment after data": _TRI + "vt 0 0 # x\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
    "line": _TRI + _UV + "l 1 2\nf 1/1 2/2 3/3\n",
    "points only": _TRI + _UV,
}


def _trimesh_outcome(path):
    """The loader's result with the fast readers off (trimesh's path)."""
    original = _LOAD._read_plain_obj
    _LOAD._read_plain_obj = lambda path: None
    try:
        return load_mesh(path)
    except InputError as error:
        return error
    finally:
        _LOAD._read_plain_obj = original


def _outcome(path):
    try:
        return load_mesh(path)
    except InputError as error:
        return error


def _same(a, b):
    if isinstance(a, InputError) or isinstance(b, InputError):
        assert type(a) is type(b) and str(a) == str(b)
        return
    assert len(a.primitives) == len(b.primitives)
    for p, q in zip(a.primitives, b.primitives):
        assert p.name == q.name and p.stats == q.stats
        for x, y in ((p.positions, q.positions), (p.normals, q.normals), (p.uvs, q.uvs)):
            assert (x is None) == (y is None)
            if x is not None:
                assert x.dtype == y.dtype == np.float64 and x.shape == y.shape
                np.testing.assert_array_equal(x.view(np.uint64), y.view(np.uint64))  # bit for bit
        assert p.faces.dtype == q.faces.dtype
        np.testing.assert_array_equal(p.faces, q.faces)


def _write(tmp_path, text) -> Path:
    path = tmp_path / "mesh.obj"
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


@pytest.mark.parametrize("case", sorted(TAKEN))
def test_taken_files_read_as_trimesh_reads_them(tmp_path, case):
    path = _write(tmp_path, TAKEN[case])
    assert read_indexed_obj(path.read_bytes()) is not None  # the fast reader takes it
    fast = _outcome(path)
    assert not isinstance(fast, InputError)
    _same(fast, _trimesh_outcome(path))


@pytest.mark.parametrize("case", sorted(LEFT))
def test_other_files_are_left_to_trimesh(tmp_path, case):
    path = _write(tmp_path, LEFT[case])
    assert read_indexed_obj(path.read_bytes()) is None
    _same(_outcome(path), _trimesh_outcome(path))


def test_seams_split_and_shared_corners_merge(tmp_path):
    """What the split means: one vertex per distinct (v, vt) corner, in the order of v, and
    within one v in the order of first use."""
    path = _write(tmp_path, TAKEN["seams: one v, two vt"])
    (primitive,) = load_mesh(path).primitives
    # corners: (1,1) (2,2) (3,3) (2,4) (4,4) (3,1): v 2 and v 3 each have two UVs
    assert len(primitive.positions) == 6
    assert primitive.positions.tolist() == [[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0], [1, 1, 0]]
    assert primitive.uvs.tolist() == [[0, 1], [1, 1], [1, 0], [0, 0], [0, 1], [1, 0]]  # (u, 1 - v)
    assert primitive.faces.tolist() == [[0, 1, 3], [2, 5, 4]]


@pytest.mark.parametrize("fixture", OBJ_FIXTURES, ids=lambda p: p.name)
def test_fixtures_read_as_trimesh_reads_them(fixture):
    _same(_outcome(fixture), _trimesh_outcome(fixture))


def test_the_bake_map_benchmark_files_are_taken(tmp_path):
    """The OBJ files tests/bench/bench_bake_map.py writes (LOW with vt and vn, HIGH with vn): the
    fast reader takes both, with trimesh's result."""
    sys.path.insert(0, str(Path(__file__).resolve().parent / "tools"))
    from make_bake_map_references import write_obj

    from tangentbake.bench import generate

    low, _ = generate.uv_sphere(16, 8)
    high, _ = generate.bumpy_sphere(1280)
    for name, mesh, uvs in (("low.obj", low, low.uvs), ("high.obj", high, None)):
        path = tmp_path / name
        write_obj(path, mesh.positions, mesh.faces, mesh.normals, uvs)
        assert read_indexed_obj(path.read_bytes()) is not None
        _same(_outcome(path), _trimesh_outcome(path))


def _generated(rng, form: str, k: int, interleave: bool = False) -> str:
    """A random mesh of k-gons in one corner form: shuffled, duplicated and unused elements,
    shared and split corners, some negative indices."""
    n_v, n_vt, n_vn, faces = (
        int(rng.integers(k, 40)),
        int(rng.integers(1, 30)),
        int(rng.integers(1, 20)),
        int(rng.integers(1, 60)),
    )
    positions = np.round(rng.normal(size=(n_v, 3)), int(rng.integers(1, 6)))
    positions[rng.random(n_v) < 0.2] = positions[0]  # equal positions on several v lines
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in positions.tolist()]
    if "vt" in form:
        lines += [f"vt {u!r} {v!r}" for u, v in np.round(rng.random((n_vt, 2)), 4).tolist()]
    if "vn" in form:
        lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in np.round(rng.normal(size=(n_vn, 3)), 5).tolist()]
    rng.shuffle(lines)  # elements in any order: face indices count over the whole file
    counts = {"v": n_v, "vt": n_vt, "vn": n_vn}
    negative = rng.random() < 0.5

    def index(kind):
        i = int(rng.integers(1, counts[kind] + 1))
        return str(i - counts[kind] - 1) if negative and rng.random() < 0.3 else str(i)

    for _ in range(faces):
        corners = []
        for _ in range(k):
            if form == "v":
                corners.append(index("v"))
            elif form == "v/vt":
                corners.append(f"{index('v')}/{index('vt')}")
            elif form == "v//vn":
                corners.append(f"{index('v')}//{index('vn')}")
            else:
                corners.append(f"{index('v')}/{index('vt')}/{index('vn')}")
        lines.append("f " + " ".join(corners))
    if interleave:  # faces among the elements: a minus counts back from its own line (or before the first)
        rng.shuffle(lines)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("form", ["v", "v/vt", "v//vn", "v/vt/vn"])
@pytest.mark.parametrize("k", [3, 4, 6])
def test_generated_meshes_read_as_trimesh_reads_them(tmp_path, form, k):
    rng = np.random.default_rng(20 + 7 * k + len(form))
    taken = 0
    for _ in range(12):
        path = _write(tmp_path, _generated(rng, form, k))
        taken += read_indexed_obj(path.read_bytes()) is not None
        _same(_outcome(path), _trimesh_outcome(path))
    assert taken == 12  # (triangles of bare v corners are the plain reader's first, and this one's too)


@pytest.mark.parametrize("form", ["v", "v/vt", "v//vn", "v/vt/vn"])
def test_generated_meshes_with_faces_among_the_elements(tmp_path, form):
    rng = np.random.default_rng(90 + len(form))
    taken = 0
    for _ in range(30):
        path = _write(tmp_path, _generated(rng, form, 3, interleave=True))
        taken += read_indexed_obj(path.read_bytes()) is not None
        _same(_outcome(path), _trimesh_outcome(path))
    assert taken >= 5  # the others index before a first line or past a last: trimesh's messages
