"""Loading non-glTF meshes, the load/prepare dispatch, and every bad-input message."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from tangentbake.bake.options import IngestOptions
from tangentbake.errors import InputError
from tangentbake.ingest import load, load_mesh, prepare
from tangentbake.mesh import Primitive, PrimitiveStats

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
SPOT = FIXTURES / "Spot" / "spot_triangulated.obj"
BUNNY = FIXTURES / "StanfordBunny" / "stanford-bunny.obj"


def _parse_obj(path):
    """Independent minimal OBJ reader: v, vt and per-corner (v, vt) indices of triangles."""
    v, vt, corners = [], [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            vt.append([float(x) for x in parts[1:3]])
        elif parts[0] == "f":
            corners.append([[int(i) - 1 if i else -1 for i in (c.split("/") + ["", ""])[:2]] for c in parts[1:]])
    return np.array(v), np.array(vt), np.array(corners)


def _error(path) -> InputError:
    with pytest.raises(InputError) as info:
        load(path)
    return info.value


# --- real assets -----------------------------------------------------------------------------


def test_spot_keeps_uv_seams_flips_v_and_has_no_normals():
    asset = load(SPOT)
    assert asset.format == "obj" and asset.gltf is None and asset.path == str(SPOT)
    (primitive,) = asset.primitives
    assert primitive.name == "mesh 0"
    assert primitive.normals is None  # the file has no vn lines
    raw_v, raw_vt, corners = _parse_obj(SPOT)
    assert primitive.face_count == len(corners) == 5856
    # One vertex per distinct (v, vt) pair: every vt is used once here, so 3,225 vertices.
    assert primitive.vertex_count == len({(a, b) for a, b in corners.reshape(-1, 2).tolist()}) == 3225
    assert primitive.uvs.shape == (3225, 2) and primitive.uvs.dtype == np.float64
    # Corner by corner, positions and UVs are what the file says, with v flipped for glTF.
    np.testing.assert_array_equal(primitive.positions[primitive.faces], raw_v[corners[..., 0]])
    expected_uv = raw_vt[corners[..., 1]]
    expected_uv[..., 1] = 1.0 - expected_uv[..., 1]
    np.testing.assert_array_equal(primitive.uvs[primitive.faces], expected_uv)
    np.testing.assert_array_equal(primitive.source_vertex, np.arange(3225))


def test_bunny_has_neither_uvs_nor_normals():
    (primitive,) = load(BUNNY).primitives
    assert primitive.normals is None and primitive.uvs is None
    assert primitive.face_count == 69451
    # 35,947 v lines, 1,113 of them unreferenced and dropped.
    assert primitive.vertex_count == 35947 - 1113
    raw_v, _, corners = _parse_obj(BUNNY)
    np.testing.assert_array_equal(primitive.positions[primitive.faces], raw_v[corners[..., 0]])


def test_prepare_spot_computes_normals_and_keeps_uvs():
    primitive = load(SPOT).primitives[0]
    prepared = prepare(primitive, IngestOptions())
    assert prepared.stats == PrimitiveStats(normals_computed=True, normals_repaired=0, unwrapped=False)
    assert primitive.stats == PrimitiveStats() and primitive.normals is None  # input untouched
    np.testing.assert_allclose(np.linalg.norm(prepared.normals, axis=1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(prepared.positions, primitive.positions[prepared.source_vertex])
    np.testing.assert_array_equal(prepared.uvs, primitive.uvs[prepared.source_vertex])
    np.testing.assert_array_equal(prepared.positions[prepared.faces], primitive.positions[primitive.faces])


# --- small files -------------------------------------------------------------------------------


def test_obj_objects_and_groups_become_named_primitives_in_file_order(tmp_path):
    path = tmp_path / "parts.obj"
    path.write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 2\n"
        "o first\nf 1/1/1 2/2/1 3/3/1\no second\nf 1/1/1 3/3/1 4/4/1 2/2/1\n"
    )
    asset = load(path)
    assert [p.name for p in asset.primitives] == ["mesh 0 'first'", "mesh 1 'second'"]
    first, second = asset.primitives
    assert second.face_count == 2  # the quad, fanned
    np.testing.assert_array_equal(first.normals, np.tile([0.0, 0.0, 2.0], (3, 1)))  # as supplied
    np.testing.assert_array_equal(first.uvs, [[0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    prepared = prepare(first, IngestOptions())
    assert prepared.stats.normals_computed is False and prepared.stats.normals_repaired == 0
    np.testing.assert_array_equal(prepared.normals, np.tile([0.0, 0.0, 1.0], (3, 1)))


def test_ply_with_normals_uvs_and_a_quad(tmp_path):
    path = tmp_path / "quad.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\nproperty float s\nproperty float t\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0 0 0 1 0 0\n1 0 0 0 0 1 1 0\n1 1 0 0 0 1 1 1\n0 1 0 0 0 1 0 1\n4 0 1 2 3\n"
    )
    asset = load(path)
    assert asset.format == "ply"
    (primitive,) = asset.primitives
    np.testing.assert_array_equal(primitive.faces, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_array_equal(primitive.normals, np.tile([0.0, 0.0, 1.0], (4, 1)))
    np.testing.assert_array_equal(primitive.uvs, [[0, 1], [1, 1], [1, 0], [0, 0]])


def test_off_and_ascii_stl_without_normals(tmp_path):
    off = tmp_path / "a.OFF"
    off.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n")
    asset = load(off)
    assert asset.format == "off"
    assert asset.primitives[0].normals is None and asset.primitives[0].uvs is None
    stl = tmp_path / "a.stl"
    facet = "facet normal 0 0 1\nouter loop\n{}endloop\nendfacet\n"
    vertex = "vertex {} {} {}\n"
    stl.write_text(
        "solid x\n"
        + facet.format("".join(vertex.format(*p) for p in ((0, 0, 0), (1, 0, 0), (0, 1, 0))))
        + facet.format("".join(vertex.format(*p) for p in ((1, 0, 0), (1, 1, 0), (0, 1, 0))))
        + "endsolid x\n"
    )
    (primitive,) = load(stl).primitives
    # Facet normals are per face, not per vertex: normals are left to be computed.
    assert primitive.normals is None
    # The soup is welded: the shared edge's two positions are one vertex each.
    assert primitive.vertex_count == 4 and primitive.face_count == 2


def test_pymeshlab_format_round_trip(tmp_path):
    pymeshlab = pytest.importorskip("pymeshlab")
    path = tmp_path / "tri.ctm"
    meshset = pymeshlab.MeshSet()
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    meshset.add_mesh(pymeshlab.Mesh(vertex_matrix=vertices, face_matrix=faces))
    meshset.save_current_mesh(str(path))
    asset = load(path)
    assert asset.format == "ctm"
    (primitive,) = asset.primitives
    assert primitive.normals is None  # MeshLab invents normals; never trusted
    assert primitive.face_count == 2
    np.testing.assert_allclose(primitive.positions[primitive.faces], vertices[faces], rtol=0, atol=1e-6)


def test_gltf_is_dispatched_to_the_gltf_reader(tmp_path, monkeypatch):
    import types

    calls = []
    fake = types.ModuleType("tangentbake.gltf.reader")
    fake.read_gltf = lambda path: calls.append(path) or "asset"
    monkeypatch.setitem(sys.modules, "tangentbake.gltf.reader", fake)
    import tangentbake.gltf as gltf_package

    monkeypatch.setattr(gltf_package, "reader", fake, raising=False)
    assert load(tmp_path / "scene.GLB") == "asset"
    assert calls == [tmp_path / "scene.GLB"]


# --- bad input: exact messages -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "content", "problem"),
    [
        ("empty.obj", "v 0 0 0\nv 1 0 0\n", "no triangles"),
        ("zero.obj", "", "file is empty"),
        ("nan.obj", "v 0 0 0\nv nan 0 0\nv 1 1 0\nv inf 1 0\nf 1 2 3\nf 1 3 4\n", "mesh 0: non-finite positions in 2 vertices"),
        ("range.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n", "face indices out of range"),
        (
            "uvrange.obj",
            "v 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nf 1/1 2/5 3/1\n",
            "UV indices (vt) are out of range or missing on some faces",
        ),
        ("nanuv.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 nan\nvt 0 0\nf 1/1 2/2 3/2\n", "mesh 0: non-finite UVs in 1 vertices"),
        ("line.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2\n", "faces with fewer than 3 corners cannot be triangulated"),
        ("range.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "face indices out of range"),
        (
            "noface.ply",
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n",
            "no triangles",
        ),
        (
            "huge.ply",
            "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\n"
            "property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
            "header claims 1000000000000 vertex elements but the file has only 181 bytes",
        ),
        ("huge.off", "OFF\n999999999 1 0\n0 0 0\n", "header claims 999999999 vertex elements but the file has only 24 bytes"),
        ("scene.xyz", "0 0 0\n", "unsupported format '.xyz'"),
        ("noext", "v 0 0 0\n", "unsupported format '(no extension)'"),
    ],
)
def test_bad_files_give_one_line_input_errors(tmp_path, name, content, problem):
    path = tmp_path / name
    path.write_text(content)
    error = _error(path)
    assert error.problem == problem
    assert str(error) == f"{path}: {problem}"
    assert error.path == str(path)


def test_missing_file_and_directory(tmp_path):
    assert _error(tmp_path / "missing.obj").problem == "file not found"
    folder = tmp_path / "folder.obj"
    folder.mkdir()
    assert _error(folder).problem == "is a directory, not a mesh file"


@pytest.mark.parametrize("name", ["spot.obj", "bin.stl", "bin.ply", "x.dae", "x.3ds"])
def test_corrupt_or_truncated_bytes_never_escape_as_tracebacks(tmp_path, name):
    rng = np.random.default_rng(3)
    path = tmp_path / name
    if name == "spot.obj":
        path.write_bytes(SPOT.read_bytes()[:200_000] + rng.bytes(64))
    elif name == "bin.ply":
        path.write_bytes(
            b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n" + rng.bytes(7)
        )
    else:
        path.write_bytes(b"\x00" * 80 + rng.bytes(40))
    with pytest.raises(InputError) as info:
        load(path)
    assert "\n" not in str(info.value)


def test_truncated_spot_is_an_input_error_or_a_valid_prefix(tmp_path):
    # Cut in the middle of a face line: faces referencing missing vt/v must not pass silently.
    data = SPOT.read_bytes()
    cut = data.index(b"\nf ") + 40
    path = tmp_path / "cut.obj"
    path.write_bytes(data[:cut])
    (primitive,) = load(path).primitives
    raw_v, raw_vt, corners = _parse_obj(path)
    corners = np.array([c for c in corners if len(c) == 3])
    np.testing.assert_array_equal(primitive.positions[primitive.faces], raw_v[corners[..., 0]])


# --- prepare ---------------------------------------------------------------------------------------


def _square(**changes):
    positions = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    return Primitive(positions=positions, faces=faces, name="mesh 0", **changes)


def test_prepare_without_uvs_and_unwrap_never_is_an_input_error():
    with pytest.raises(InputError) as info:
        prepare(_square(), IngestOptions(unwrap="never"))
    assert info.value.path is None
    assert str(info.value) == "mesh 0 has no UVs; run with --unwrap auto"


def test_prepare_repairs_supplied_normals_and_unwraps_when_asked():
    normals = np.array([[0, 0, 5.0], [0, 0, 0], [np.nan, 0, 0], [0, 0, 1.0]])
    loaded = PrimitiveStats(lost=("vertex colours",))  # what the reader said stays
    source = _square(normals=normals, stats=loaded)
    prepared = prepare(source, IngestOptions(unwrap="auto"))
    atlas = prepared.stats.atlas
    assert prepared.stats == loaded.with_(
        normals_computed=False, normals_repaired=2, unwrapped=True, unwrap_reason="no-uvs", atlas=atlas
    )
    assert (atlas["charts"], atlas["partitions"], atlas["stretch"]) == (1, 1, 1.0) and 0 < atlas["utilization"] <= 1
    assert source.stats == loaded
    np.testing.assert_array_equal(prepared.normals, np.tile([0.0, 0.0, 1.0], (prepared.vertex_count, 1)))
    assert prepared.uvs.shape == (prepared.vertex_count, 2)
    np.testing.assert_array_equal(prepared.positions, source.positions[prepared.source_vertex])
    # 'always' replaces UVs that are there; 'auto' keeps them.
    uvs = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
    kept = prepare(_square(uvs=uvs), IngestOptions(unwrap="auto"))
    np.testing.assert_array_equal(kept.uvs, uvs)
    assert kept.stats.unwrapped is False
    redone = prepare(_square(uvs=uvs), IngestOptions(unwrap="always"))
    assert redone.stats.unwrapped is True and redone.stats.unwrap_reason == "unwrap-always"


def test_prepare_crease_splits_compose_source_vertex():
    # Two faces folded 90° about the edge 0-2: crease 60 splits vertices 0 and 2.
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    source = Primitive(positions=positions, faces=faces, uvs=np.zeros((4, 2)), source_vertex=np.array([10, 11, 12, 13]))
    prepared = prepare(source, IngestOptions(crease=60.0))
    np.testing.assert_array_equal(prepared.source_vertex, [10, 11, 12, 13, 10, 12])
    prepared = prepare(source, IngestOptions(crease=180.0))
    np.testing.assert_array_equal(prepared.source_vertex, [10, 11, 12, 13])


def test_quads_split_like_mikktspace_in_obj_and_ply(tmp_path):
    # Two quads: the first has the shorter UV diagonal 1-3, the second ties in UV and in position
    # (a unit square), which goes to 0-2 as in MikkTSpace.
    obj = tmp_path / "quads.obj"
    obj.write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\n"
        "vt 0 0\nvt 0.2 0\nvt 4 1\nvt 0 1\nvt 1 0\nvt 1 1\nvt 0 0\nvt 0 1\n"
        "f 1/1 2/2 3/3 4/4\nf 2/7 5/5 6/6 3/8\nf 1/1 2/2 4/4\n"
    )
    primitive = load_mesh(obj).primitives[0]
    corners = primitive.positions[primitive.faces]
    assert corners[:2, :, :2].tolist() == [[[0, 0], [1, 0], [0, 1]], [[1, 0], [1, 1], [0, 1]]]
    assert corners[2:4, :, :2].tolist() == [[[1, 0], [2, 0], [2, 1]], [[1, 0], [2, 1], [1, 1]]]
    assert corners[4, :, :2].tolist() == [[0, 0], [1, 0], [0, 1]]  # triangles are kept as written
    ply = tmp_path / "quad.ply"
    ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
        "property float s\nproperty float t\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0 0 0\n1 0 0 0.2 0\n1 1 0 4 1\n0 1 0 0 1\n4 0 1 2 3\n"
    )
    assert load_mesh(ply).primitives[0].faces.tolist() == [[0, 1, 3], [1, 2, 3]]


# --- the plain-OBJ reader (v and triangle f lines only) against trimesh's ------------------------

_PLAIN_OBJS = {
    "comments, blank lines, no final newline": "# header\n\nv 0 0 0\nv 1 0 0\n# between\nv 0 1 0\n\nf 1 2 3",
    "CRLF and tabs": "v 0 0 0\r\nv 1\t0 0\r\nv 0\t1\t0\r\nv 1 1 0\r\nf 1 2 3\r\nf 2\t4 3\r\n",
    "numbers in every spelling": "v 1e-3 -2.5E+2 +0.5\nv .5 5. -0\nv 1.000000000000000111 3 -7e30\nf 1 2 3\n",
    "unreferenced and late vertices": "v 9 9 9\nv 0 0 0\nf 2 3 4\nv 1 0 0\nv 0 1 0\nv 8 8 8\nf +2 4 3\n",
    "equal positions split in use order": "v 0 0 0\nv 1 0 0\nv 1 0 0\nv 0 1 0\nf 1 3 4\nf 1 2 4\n",
    "utf-8 comment": "# Ünïcode ✓\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
}

_NOT_PLAIN_OBJS = {
    "quad": "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
    "slashes": "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",
    "normal": "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n",
    "negative index": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n",
    "object": "o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "group": "v 0 0 0\nv 1 0 0\nv 0 1 0\ng b\nf 1 2 3\n",
    "smoothing": "v 0 0 0\nv 1 0 0\nv 0 1 0\ns 1\nf 1 2 3\n",
    "vertex colour": "v 0 0 0 1 0 0\nv 1 0 0 1 0 0\nv 0 1 0 1 0 0\nf 1 2 3\n",
    "tab after the letter": "v 0 0 0\nv\t1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\n",
    "indented": "v 0 0 0\n v 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "comment after data": "v 0 0 0\nv 1 0 0 # x\nv 0 1 0\nf 1 2 3\n",
    "continued line": "v 0 0 0\nv 1 0 \\\n0\nv 0 1 0\nf 1 2 3\n",
    "usemtl in a comment": "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\n# usemtl x\nf 2 4 3\n",
    "lone carriage return": "v 0 0 0\rv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "minus e": "v 0 0 0\nv 1-e2 0 0\nv 0 1 0\nf 1 2 3\n",
    "float index": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2.0 3\n",
    "points only": "v 0 0 0\nv 1 0 0\n",
}


def _through_trimesh(monkeypatch, path):
    import importlib

    load_module = importlib.import_module("tangentbake.ingest.load")  # the module, not ingest.load
    with monkeypatch.context() as patch:
        patch.setattr(load_module, "_read_plain_obj", lambda path: None)
        try:
            return load_mesh(path)
        except InputError as error:
            return error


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
        assert p.name == q.name
        for x, y in ((p.normals, q.normals), (p.uvs, q.uvs)):
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
        assert p.positions.dtype == q.positions.dtype and p.faces.dtype == q.faces.dtype
        np.testing.assert_array_equal(p.positions.view(np.uint64), q.positions.view(np.uint64))  # bit for bit
        np.testing.assert_array_equal(p.faces, q.faces)


@pytest.mark.parametrize("case", sorted(_PLAIN_OBJS))
def test_plain_obj_reads_as_trimesh_does(tmp_path, monkeypatch, case):
    from tangentbake.ingest.obj_plain import read_plain_obj

    path = tmp_path / "plain.obj"
    path.write_bytes(_PLAIN_OBJS[case].encode())
    assert read_plain_obj(path.read_bytes()) is not None  # the fast reader takes it
    _same(load_mesh(path), _through_trimesh(monkeypatch, path))


@pytest.mark.parametrize("case", sorted(_NOT_PLAIN_OBJS))
def test_other_objs_are_left_to_trimesh(tmp_path, monkeypatch, case):
    from tangentbake.ingest.obj_plain import read_plain_obj

    path = tmp_path / "other.obj"
    path.write_bytes(_NOT_PLAIN_OBJS[case].encode())
    assert read_plain_obj(path.read_bytes()) is None
    _same(_outcome(path), _through_trimesh(monkeypatch, path))


def test_plain_obj_fixture_and_errors_match_trimesh(tmp_path, monkeypatch):
    from tangentbake.ingest.obj_plain import read_plain_obj

    assert read_plain_obj(BUNNY.read_bytes()) is not None
    _same(load_mesh(BUNNY), _through_trimesh(monkeypatch, BUNNY))
    assert read_plain_obj(SPOT.read_bytes()) is None  # vt and vn: trimesh's
    for name, text in (("range.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2 9\n"), ("zero.obj", "v 0 0 0\nv 1 0 0\nf 1 2 0\n")):
        path = tmp_path / name
        path.write_text(text)
        _same(_error(path), _through_trimesh(monkeypatch, path))
    non_utf8 = tmp_path / "latin1.obj"
    non_utf8.write_bytes(b"# caf\xe9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    assert read_plain_obj(non_utf8.read_bytes()) is None
