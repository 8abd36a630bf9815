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
from tangentbake.ingest import load_mesh, obj_plain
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


# The compiled text pass (tangentbake/_objparse.c) against its numpy twin: scan_indexed's two
# versions give the same result, arrays bit for bit, on every file (None where the numpy version
# says None), and read every number as float() does.


def _same_scan(a, b):
    """Two scan_indexed results equal: None alike, arrays of one dtype, shape and bits."""
    if a is None or b is None:
        assert a is None and b is None
        return
    assert isinstance(a, tuple) and isinstance(b, tuple) and len(a) == len(b)
    for x, y in zip(a, b):
        if isinstance(x, tuple):
            _same_scan(x, y)
        elif isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape
            assert x.tobytes() == y.tobytes()
        else:
            assert type(x) is type(y) and x == y


def _scan_both(data: bytes, decided: bool = False):
    """scan_indexed's numpy result, after checking the compiled one is the same (and, if
    ``decided``, that the compiled passes read the file themselves, not handing it to numpy)."""
    plain = obj_plain.scan_indexed.numpy(data)
    with pytest.MonkeyPatch.context() as patch:
        if decided:
            patch.setattr(obj_plain.scan_indexed, "numpy", None)  # a call would raise
        _same_scan(plain, obj_plain.scan_indexed.compiled(data))
    return plain


EDGE = {
    "no final newline": _TRI + _UV + "f 1/1 2/2 3/3",
    "empty lines and CRLF empty lines": "\n\n" + _TRI + "\r\n\n" + _UV + "\r\n\r\nf 1/1 2/2 3/3\n\n",
    "tabs between numbers": _TRI.replace(" ", "\t").replace("v\t", "v ") + "f 1\t2\t3\n",
    "trailing blanks": _TRI.replace("\n", " \t\n") + "f 1 2 3  \n",
    "bare CR": _TRI + "f 1 2 3\rf 1 2 4\n",
    "CR inside a line": "v 0 0\r 0\n" + _TRI + "f 1 2 3\n",
    "CR before a blank": _TRI.replace("\n", "\r \n") + "f 1 2 3\n",
    "tab after the letter": "v\t0 0 0\n" + _TRI + "f 1 2 3\n",
    "tab after f": _TRI + "f\t1 2 3\n",
    "letter alone": _TRI + "v\nf 1 2 3\n",
    "blank line": _TRI + "   \nf 1 2 3\n",
    "indented line": _TRI + " f 1 2 3\n",
    "comment mid-line": _TRI + "f 1 2 3 # x\n",
    "comment with usemtl": "# usemtl x\n" + _TRI + "f 1 2 3\n",
    "comment with backslash": "# a\\b\n" + _TRI + "f 1 2 3\n",
    "comment not UTF-8": b"# \xff\xfe\n" + (_TRI + "f 1 2 3\n").encode(),
    "comment CRLF": "# a\r\n#\r\n" + _TRI + "f 1/1 2/2 3/3\n" + _UV,
    "indented comment": "  # a\n" + _TRI + "f 1 2 3\n",
    "many comments": "#\n" * 10_000 + _TRI + _UV + "f 1/1 2/2 3/3\n",
    "too many comments": "#\n" * 10_001 + _TRI + _UV + "f 1/1 2/2 3/3\n",
    "two numbers on a v line": "v 0 0\n" + _TRI + "f 1 2 3\n",
    "four numbers on a later v line": _TRI + "v 1 2 3 4\nf 1 2 3\n",
    "a short and a long v line": _TRI + "v 1 2\nv 1 2 3 4\nf 1 2 3\n",
    "three numbers on a vt line": _TRI + "vt 0 0\nvt 1 0 1\nvt 0\nf 1/1 2/2 3/1\n",
    "unused vn line of two numbers": _TRI + _UV + "vn 0 1\nvn 1 0 0 0\nf 1/1 2/2 3/3\n",
    "unused vn line with a bad number": _TRI + _UV + "vn 1.2.3 0 0\nf 1/1 2/2 3/3\n",
    "number 1-2": "v 1-2 3\n" + _TRI + "f 1 2 3\n",
    "number 1.2.3": "v 1.2.3 0 0\n" + _TRI + "f 1 2 3\n",
    "number 1e": "v 1e 0 0\n" + _TRI + "f 1 2 3\n",
    "number e1": "v e1 0 0\n" + _TRI + "f 1 2 3\n",
    "number .": "v . 0 0\n" + _TRI + "f 1 2 3\n",
    "number --1": "v --1 0 0\n" + _TRI + "f 1 2 3\n",
    "number +-1": "v +-1 0 0\n" + _TRI + "f 1 2 3\n",
    "number 1e+": "v 1e+ 0 0\n" + _TRI + "f 1 2 3\n",
    "number -e1": "v -e1 0 0\n" + _TRI + "f 1 2 3\n",
    "number 1ee1": "v 1ee1 0 0\n" + _TRI + "f 1 2 3\n",
    "number 1.e5 and .5e-3": "v 1.e5 .5e-3 -.0\n" + _TRI + "f 1 2 3\n",
    "inf": "v inf 0 0\n" + _TRI + "f 1 2 3\n",
    "nan": "v nan 0 0\n" + _TRI + "f 1 2 3\n",
    "overflow and underflow": "v 1e309 -1e400 4.9e-325\nv 2.4703282292062328e-324 1e-400 -0e999\n" + _TRI + "f 1 2 3\n",
    "long numbers": "v " + "1" * 300 + " 0." + "0" * 200 + "1 -" + "9" * 40 + "e-30\n" + _TRI + "f 1 2 3\n",
    "a fraction of 100,000 digits": "v 0." + "0" * 100_000 + "5e99999 1e-99999 0\n" + _TRI + "f 1 2 3\n",
    "index of 18 digits": _TRI + "f 1 2 " + "9" * 18 + "\n",
    "index of 19 digits": _TRI + "f 1 2 " + "9" * 19 + "\n",
    "index with leading zeros": _TRI + "f 001 02 0003\n",
    "index -0": _TRI + "f 1 2 -0\n",
    "four fields": _TRI + _UV + _VN + "f 1/1/1/1 2/2/1/1 3/3/1/1\n",
    "empty last field": _TRI + _UV + "f 1/ 2/ 3/\n",
    "empty first field": _TRI + _UV + "f /1 /2 /3\n",
    "minus alone": _TRI + "f 1 2 -\n",
    "minus before a slash": _TRI + _UV + "f 1/1 2/2 -/3\n",
    "two faces of other sizes": _TRI + "f 1 2 3\nf 1 2 3 4\n",
    "two corners": _TRI + "f 1 2\n",
    "forms change within the file": _TRI + _UV + "f 1/1 2/2 3/3\nf 1 2 3\n",
    "v//vn then v/vt/vn": _TRI + _UV + _VN + "f 1//1 2//1 3//1\nf 1/1/1 2/2/1 3/3/1\n",
    "faces, elements, faces with minus": _TRI + "f 1 2 3\nv 5 5 5\nf -1 -2 -3\nv 6 6 6\nf -1 -2 -3\n",
    "minus before the first line": "f -1 -2 -3\n" + _TRI + "f 1 2 3\n",
    "only faces": "f 1 2 3\n",
    "only vertices": _TRI,
    "empty": "",
    "NUL byte": _TRI + "f 1 2 3\n\0",
}


@pytest.mark.native
@pytest.mark.parametrize("case", sorted(set(TAKEN) | set(LEFT) | set(EDGE)))
def test_compiled_scan_gives_the_numpy_result(case, tmp_path):
    text = {**TAKEN, **LEFT, **EDGE}[case]
    data = text.encode() if isinstance(text, str) else text
    _scan_both(data)
    # and the whole reader, with the switch on and off, agrees with itself
    path = _write(tmp_path, data)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("TANGENTBAKE_NATIVE", "0")
        plain = _outcome(path)
        patch.setenv("TANGENTBAKE_NATIVE", "1")
        _same(plain, _outcome(path))


def test_edge_cases_take_and_leave_what_they_should():
    """What the numpy version (the reader's rule) says on some of them: the numbers are read as
    float() reads them, and text outside the subset is None."""
    taken = obj_plain.scan_indexed.numpy
    positions = taken(EDGE["overflow and underflow"].encode())[0]
    expected = [1e309, -1e400, 4.9e-325, 2.4703282292062328e-324, 1e-400, -0.0]
    assert positions[:2].reshape(-1).view(np.uint64).tolist() == np.array(expected).view(np.uint64).tolist()
    long = taken(EDGE["long numbers"].encode())[0][0]
    assert long.tolist() == [float("1" * 300), float("0." + "0" * 200 + "1"), float("-" + "9" * 40 + "e-30")]
    huge = taken(EDGE["a fraction of 100,000 digits"].encode())[0][0]
    assert huge.tolist() == [0.05, 0.0, 0.0]
    for case in ("bare CR", "comment with usemtl", "too many comments", "number 1-2", "inf", "empty"):
        assert taken(EDGE[case].encode()) is None, case
    assert taken(EDGE["many comments"].encode()) is not None
    assert taken(EDGE["unused vn line with a bad number"].encode()) is not None  # vn lines unread where no face names them
    assert read_indexed_obj(EDGE["index -0"].encode()) is None  # an index of 0
    assert read_indexed_obj(EDGE["index of 19 digits"].encode()) is None  # out of range (numpy clamps it)


def _random_numbers(rng, count: int) -> list:
    """Decimal spellings of every kind: short and long mantissas (beyond 2^53 and 19 digits),
    leading and trailing zeros, a point anywhere or none, signs, exponents up to overflow and
    into the subnormals, -0, the repr of random doubles and float32 values, halfway cases."""
    out = []
    kinds = rng.integers(0, 6, count)
    for kind in kinds.tolist():
        if kind == 0:  # repr of a double of any exponent
            value = float(np.frombuffer(rng.integers(0, 2**63, dtype=np.uint64).tobytes(), dtype=np.float64)[0])
            text = repr(value) if np.isfinite(value) else "0"
        elif kind == 1:  # a float32 as exporters write it
            text = f"{float(np.float32(rng.normal() * 10.0 ** rng.integers(-8, 8))):.9g}"
        elif kind == 2:  # fixed decimals
            text = f"{rng.normal() * 10.0 ** rng.integers(-3, 6):.{int(rng.integers(0, 12))}f}"
        elif kind == 3:  # near 2^53 and halfway between doubles
            text = str(int(2**53 + rng.integers(-3, 4)) * int(rng.choice([1, 2, 4, 10])))
        else:  # digit strings with a point and an exponent anywhere
            digits = "".join(rng.choice(list("0123456789"), int(rng.integers(1, 30))).tolist())
            point = int(rng.integers(0, len(digits) + 1))
            mantissa = digits[:point] + ("." if rng.random() < 0.8 else "") + digits[point:]
            if mantissa == ".":
                mantissa = "0."
            exponent = ""
            if rng.random() < 0.6:
                e = int(rng.integers(-345, 330)) if kind == 4 else int(rng.integers(-25, 25))
                exponent = str(rng.choice(["e", "E"])) + ("+" if e >= 0 and rng.random() < 0.3 else "") + str(e)
            text = mantissa + exponent
        sign = rng.random()
        if sign < 0.3 and not text.startswith("-"):
            text = "-" + text
        elif sign < 0.4 and not text.startswith("-"):
            text = "+" + text
        out.append(text)
    return out


@pytest.mark.native
def test_numbers_read_as_float_reads_them():
    rng = np.random.default_rng(23)
    numbers = _random_numbers(rng, 300_000) + ["-0", "0", "-0.0", "0e999", "-0e-999", "4.9e-324", "2.5e-324", "1e-324"]
    numbers += ["1.7976931348623157e308", "1.7976931348623158e308", "1.7976931348623159e308", "9007199254740993"]
    numbers += ["0.1", "1e22", "1e23", "9007199254740992e22", "9007199254740993e-22", "123456789012345678901234567890"]
    while len(numbers) % 6:
        numbers.append("1")
    half = len(numbers) // 2
    v_lines = [" ".join(numbers[i : i + 3]) for i in range(0, half - half % 3, 3)]
    rest = numbers[len(v_lines) * 3 :]
    vn_lines = [" ".join(rest[i : i + 3]) for i in range(0, len(rest) - len(rest) % 3, 3)]
    tail = rest[len(vn_lines) * 3 :]
    text = "".join(f"v {line}\n" for line in v_lines) + "".join(f"vn {line}\n" for line in vn_lines)
    text += "".join(f"vt {tail[i]} {tail[i + 1] if i + 1 < len(tail) else '0'}\n" for i in range(0, len(tail), 2)) or "vt 0 0\n"
    text += "f 1/1/1 2/1/2 3/1/1\n"
    scanned = _scan_both(text.encode(), decided=True)
    positions, uv, normals = scanned[:3]
    expected = np.array([float(x) for x in numbers[: 3 * len(v_lines)]])
    assert positions.reshape(-1).view(np.uint64).tolist() == expected.view(np.uint64).tolist()
    expected = np.array([float(x) for x in rest[: 3 * len(vn_lines)]])
    assert normals.reshape(-1).view(np.uint64).tolist() == expected.view(np.uint64).tolist()
    assert uv is not None


@pytest.mark.native
@pytest.mark.parametrize("form", ["v", "v/vt", "v//vn", "v/vt/vn"])
def test_compiled_scan_does_not_depend_on_the_ranges(monkeypatch, form):
    """Many small ranges (cut anywhere between lines: inside runs of faces, of comments, of
    elements) give the numpy result, for generated meshes and for files with faces among the
    elements, with room for one slow number and one run of faces or for plenty."""
    import os

    rng = np.random.default_rng(50 + len(form))
    monkeypatch.setattr(obj_plain, "_RANGE_BYTES", 40)
    for parts in (1, 2, 3, 7):
        monkeypatch.setattr(os, "cpu_count", lambda parts=parts: parts)
        monkeypatch.setattr(obj_plain, "_ROOM", 1 if parts % 2 else 4096)  # too little room: asked again with more
        for interleave in (False, True):
            for _ in range(6):
                text = _generated(rng, form, int(rng.integers(3, 6)), interleave=interleave)
                lines = text.splitlines(keepends=True)
                for _ in range(int(rng.integers(0, 4))):  # comments and empty lines anywhere
                    lines.insert(int(rng.integers(0, len(lines) + 1)), str(rng.choice(["# c\n", "\n", "\r\n"])))
                _scan_both("".join(lines).encode())


@pytest.mark.native
def test_the_bench_file_forms_read_the_same_across_ranges(monkeypatch, tmp_path):
    """A large file of the bake-map benchmark's form on several threads: the same arrays as
    the numpy version, and read_indexed_obj's result the same with the switch on and off."""
    sys.path.insert(0, str(Path(__file__).resolve().parent / "tools"))
    from make_bake_map_references import write_obj

    from tangentbake.bench import generate

    high, _ = generate.bumpy_sphere(20_480)
    low, _ = generate.uv_sphere(64, 32)
    for name, mesh, uvs in (("high.obj", high, None), ("low.obj", low, low.uvs)):
        path = tmp_path / name
        write_obj(path, mesh.positions, mesh.faces, mesh.normals, uvs)
        data = path.read_bytes()
        monkeypatch.setattr(obj_plain, "_RANGE_BYTES", len(data) // 5)
        assert _scan_both(data, decided=True) is not None
        monkeypatch.setenv("TANGENTBAKE_NATIVE", "0")
        plain = read_indexed_obj(data)
        monkeypatch.setenv("TANGENTBAKE_NATIVE", "1")
        _same_scan(plain, read_indexed_obj(data))


@pytest.mark.native
def test_the_kernels_check_their_arguments():
    from tangentbake import kernels

    native = kernels.native()
    data = (_TRI + "f 1 2 3\n").encode()
    counts = np.zeros(7, dtype=np.int64)
    assert native.obj_count(data, 0, len(data), counts) == 1
    assert counts.tolist() == [4, 0, 0, 1, 0, 3, 0]
    with pytest.raises(ValueError, match="obj_count: byte range out of bounds"):
        native.obj_count(data, 0, len(data) + 1, counts)
    with pytest.raises(ValueError, match="obj_count: counts has 48 bytes, expected 56"):
        native.obj_count(data, 0, len(data), counts[:6])
    totals, before = np.array([4, 0, 0, 1]), np.zeros(4, dtype=np.int64)
    floats, indices = np.zeros(12), np.zeros((3, 1), dtype=np.int64)
    slow, runs, done = np.zeros((12, 2), dtype=np.int64), np.zeros((2, 4), dtype=np.int64), np.zeros(13, dtype=np.int64)
    args = [data, 0, len(data), 3, 0, totals, before, floats, indices, slow, runs, done]
    assert native.obj_fill(*args) == 1
    assert indices.reshape(-1).tolist() == [1, 2, 3] and floats.tolist() == [0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0]
    assert done[:7].tolist() == [4, 0, 0, 1, 0, 1, 0] and done[7] == 1 and done[10] == 3
    with pytest.raises(ValueError, match="obj_fill: indices has 16 bytes, expected 24"):
        native.obj_fill(*args[:8], indices[:2], *args[9:])
    with pytest.raises(ValueError, match="obj_fill: floats has 88 bytes, expected 96"):
        native.obj_fill(*args[:7], floats[:11], *args[8:])
    with pytest.raises(ValueError, match="obj_fill: before range out of bounds"):
        native.obj_fill(*args[:6], np.array([5, 0, 0, 0]), *args[7:])
    with pytest.raises(ValueError, match="obj_fill: corner form out of range"):
        native.obj_fill(*args[:4], 4, *args[5:])
    # more lines of a kind than totals says: undecided, never a write past the arrays
    assert native.obj_fill(data, 0, len(data), 3, 0, np.array([3, 0, 0, 1]), before, floats[:9], *args[8:]) == 0
    # a face of another form than the one given: undecided before its fields are written
    assert native.obj_fill(data, 0, len(data), 3, 3, totals, before, floats, np.zeros((1, 9), np.int64), *args[9:]) == 0
    with pytest.raises(ValueError, match="obj_slow: offset out of bounds"):
        native.obj_slow(data, np.array([[len(data), 0]]), 1, floats)
    with pytest.raises(ValueError, match="obj_slow: count out of bounds"):
        native.obj_slow(data, np.array([[0, 0]]), 2, floats)


@pytest.mark.native
def test_indices_of_every_length_read_as_numpy_reads_them():
    """Face fields of 1 to 18 digits (the compiled pass reads up to eight at a time), leading
    zeros, minus signs, at the end of the file without a newline: the numpy version's integers."""
    rng = np.random.default_rng(31)
    fields = []
    for _ in range(60_000):
        digits = int(rng.integers(1, 19))
        value = int(rng.integers(1, 10**digits)) if digits < 18 else int(rng.integers(1, 10**18))
        text = "0" * int(rng.integers(0, 3)) * (rng.random() < 0.1) + str(value)
        text = text[-18:] if int(text[-18:]) else str(value)  # never more than 18 digits, never zero
        fields.append(("-" if rng.random() < 0.2 else "") + text)
    for form, width in (("{}", 1), ("{}/{}", 2), ("{}//{}", 2), ("{}/{}/{}", 3)):
        count = len(fields) // (3 * width) * 3 * width
        corners = [form.format(*fields[i : i + width]) for i in range(0, count, width)]
        faces = "\n".join("f " + " ".join(corners[i : i + 3]) for i in range(0, len(corners), 3))
        text = _TRI + (_UV if "/" in form and "//" not in form else "") + (_VN if form.count("/") == 2 else "") + faces
        scanned = _scan_both(text.encode(), decided=True)
        expected = np.array([int(x) for x in fields[:count]], dtype=np.int64).reshape(-1, width)
        np.testing.assert_array_equal(scanned[3], expected)
