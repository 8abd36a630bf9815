"""Non-glTF ingest against damaged and hostile files: pymeshlab isolated in a child process,
UVs that are no UVs, PLY triangle strips, garbage in OBJ/PLY/STL/OFF, xatlas on bad geometry.

Every user-facing case goes through `tangentbake bake` and checks the exit code, the one error
line naming the file, nothing at the output path on failure, and a valid glTF on success.
"""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import ROOT, assert_valid_gltf

from tangentbake.bake.options import IngestOptions
from tangentbake.bench import generate
from tangentbake.cli import main
from tangentbake.errors import InputError
from tangentbake.gltf.reader import read_gltf
from tangentbake.ingest import load, prepare
from tangentbake.ingest.unwrap import unwrap
from tangentbake.mesh import PrimitiveStats


def run(*args, env=None):
    return CliRunner().invoke(main, ["bake", *map(str, args)], catch_exceptions=False, env=env)


def assert_fails(tmp_path, source, problem, *args, env=None):
    """`bake SOURCE` exits 2 with exactly one line naming SOURCE and PROBLEM, and writes nothing."""
    out = tmp_path / "out" / "model.glb"
    out.parent.mkdir(exist_ok=True)
    result = run(source, "-o", out, *args, env=env)
    if isinstance(problem, re.Pattern):
        assert result.exit_code == 2 and problem.fullmatch(result.stderr.removeprefix(f"tangentbake: error: {source}: "))
    else:
        assert (result.exit_code, result.stderr) == (2, f"tangentbake: error: {source}: {problem}\n")
    assert result.stdout == ""
    assert list(out.parent.iterdir()) == []


def bake_json(tmp_path, source, *args, env=None):
    """`bake SOURCE --json` succeeds; returns the summary (stdout must be nothing but JSON)."""
    out = tmp_path / "baked.glb"
    result = run(source, "-o", out, "--json", "-q", *args, env=env)
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    assert_valid_gltf(out)
    for primitive in read_gltf(out).primitives:
        assert np.isfinite(primitive.uvs).all() and primitive.uvs.min() >= 0 and primitive.uvs.max() <= 1
    return summary


def _torus():
    primitive = generate.torus(16, 8)[0]
    return primitive.positions, primitive.faces


# --- 1. pymeshlab in a child process ------------------------------------------------------------


def _collada(path: Path, positions, faces, uv_zero: bool) -> Path:
    """A minimal valid COLLADA 1.4.1 file; with ``uv_zero`` every corner gets the texcoord (0, 0),
    as exporters write for a mesh without UVs."""
    position_text = " ".join(repr(float(x)) for x in np.asarray(positions).ravel())
    corners = np.asarray(faces).ravel()
    if uv_zero:
        p = " ".join(f"{int(i)} 0" for i in corners)
        texcoord_source = (
            '<source id="map"><float_array id="map-array" count="2">0 0</float_array>'
            '<technique_common><accessor source="#map-array" count="1" stride="2">'
            '<param name="S" type="float"/><param name="T" type="float"/></accessor>'
            "</technique_common></source>"
        )
        texcoord_input = '<input semantic="TEXCOORD" source="#map" offset="1" set="0"/>'
    else:
        p = " ".join(str(int(i)) for i in corners)
        texcoord_source = texcoord_input = ""
    path.write_text(f"""<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="meter" meter="1"/><up_axis>Y_UP</up_axis></asset>
  <library_geometries><geometry id="shape" name="shape"><mesh>
    <source id="positions"><float_array id="positions-array" count="{np.size(positions)}">{position_text}</float_array>
      <technique_common><accessor source="#positions-array" count="{len(positions)}" stride="3">
        <param name="X" type="float"/><param name="Y" type="float"/><param name="Z" type="float"/>
      </accessor></technique_common></source>
    {texcoord_source}
    <vertices id="vertices"><input semantic="POSITION" source="#positions"/></vertices>
    <triangles count="{len(faces)}"><input semantic="VERTEX" source="#vertices" offset="0"/>{texcoord_input}<p>{p}</p></triangles>
  </mesh></geometry></library_geometries>
  <library_visual_scenes><visual_scene id="scene"><node id="node"><instance_geometry url="#shape"/></node></visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#scene"/></scene>
</COLLADA>
""")
    return path


def _crashing_3ds(path: Path) -> Path:
    """A 3DS whose face list claims 1,000 faces but holds 2: MeshLab's importer reads past its
    buffer and the process gets SIGSEGV."""
    pymeshlab = pytest.importorskip("pymeshlab")
    meshset = pymeshlab.MeshSet()
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    meshset.add_mesh(pymeshlab.Mesh(vertex_matrix=square, face_matrix=np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)))
    meshset.save_current_mesh(str(path))
    data = bytearray(path.read_bytes())
    at = data.find(b"\x20\x41")  # chunk 0x4120, the face list: id, uint32 length, uint16 count
    assert at > 0 and struct.unpack_from("<H", data, at + 6)[0] == 2
    struct.pack_into("<H", data, at + 6, 1000)
    path.write_bytes(bytes(data))
    return path


def test_a_3ds_that_crashes_pymeshlab_is_one_line_and_no_output(tmp_path):
    source = _crashing_3ds(tmp_path / "damaged.3ds")
    assert_fails(tmp_path, source, "pymeshlab crashed reading this file (signal 11, SIGSEGV)")


def test_pymeshlab_time_limit_comes_from_the_environment(tmp_path):
    positions, faces = _torus()
    source = _collada(tmp_path / "torus.dae", positions, faces, uv_zero=False)
    # No interpreter starts in a millisecond: the limit is always hit.
    assert_fails(
        tmp_path,
        source,
        "pymeshlab timed out after 0.001 s reading this file (the limit is TANGENTBAKE_PYMESHLAB_TIMEOUT)",
        env={"TANGENTBAKE_PYMESHLAB_TIMEOUT": "0.001"},
    )
    out = tmp_path / "x.glb"
    result = run(source, "-o", out, env={"TANGENTBAKE_PYMESHLAB_TIMEOUT": "soon"})
    assert (result.exit_code, result.stderr) == (
        2,
        "tangentbake: error: TANGENTBAKE_PYMESHLAB_TIMEOUT must be a positive number of seconds, got 'soon'\n",
    )
    assert not out.exists()


_NOISY_PYMESHLAB = """
import os, signal, sys
import numpy as np

MODE = os.environ["FAKE_PYMESHLAB_MODE"]


class Mesh:
    def vertex_matrix(self):
        return np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [9, 9, 9]], dtype=np.float64)

    def face_matrix(self):
        return np.array([[0, 1, 2]], dtype=np.int32)

    def has_wedge_tex_coord(self):
        return False

    def has_vertex_tex_coord(self):
        return False

    def label(self):
        return "fake"


class MeshSet:
    def load_new_mesh(self, path):
        os.write(1, b"importer says hello on standard output\\n")  # as native code does
        print("and from Python too")
        os.write(2, b"and on standard error\\n")
        if MODE == "crash":
            os.kill(os.getpid(), signal.SIGABRT)
        if MODE == "exit":
            sys.stderr.write("MemoryError: out of memory\\n")
            os._exit(1)
        if MODE == "raise":
            raise RuntimeError("File is corrupted\\nsecond line")

    def mesh_number(self):
        return 1

    def mesh(self, index):
        return Mesh()
"""


@pytest.mark.parametrize(
    "mode, problem",
    [
        ("ok", None),
        ("crash", "pymeshlab crashed reading this file (signal 6, SIGABRT)"),
        ("exit", "pymeshlab's reader failed (exit 1): MemoryError: out of memory"),
        ("raise", "cannot parse DAE: RuntimeError: File is corrupted"),
    ],
)
def test_what_the_reader_prints_never_reaches_our_stdout(tmp_path, mode, problem):
    # A stand-in pymeshlab, found first on PYTHONPATH by the child only (the parent never
    # imports pymeshlab), prints on both streams the way MeshLab's importers do.
    fake = tmp_path / "fake"
    fake.mkdir()
    (fake / "pymeshlab.py").write_text(_NOISY_PYMESHLAB)
    source = tmp_path / "scene.dae"
    source.write_text("<COLLADA/>")
    env = {"PYTHONPATH": str(fake), "FAKE_PYMESHLAB_MODE": mode}
    if problem is not None:
        assert_fails(tmp_path, source, problem, env=env)
        return
    summary = bake_json(tmp_path, source, env=env)
    # The unreferenced fourth vertex (a damaged count's overreach) is dropped.
    assert summary["primitives"][0]["name"] == "mesh 0 'fake'"
    assert summary["totals"]["vertices_in"] == 3 and summary["totals"]["triangles"] == 1


def test_json_stdout_is_clean_for_a_real_collada_file_and_pymeshlab_stays_out_of_the_process(tmp_path):
    positions, faces = _torus()
    source = _collada(tmp_path / "torus.dae", positions, faces, uv_zero=False)
    summary = bake_json(tmp_path, source)
    assert summary["totals"]["triangles"] == len(faces) and summary["totals"]["vertices_in"] == len(positions)
    assert summary["primitives"][0]["unwrap_reason"] == "no-uvs"
    # pymeshlab is never imported here; nor is trimesh for PLY and OFF, which have their own readers
    ply = tmp_path / "torus.ply"
    ply.write_bytes(_ply("binary_little_endian", positions, [("face", "uchar", "int", faces.tolist())]))
    script = (
        "import sys; from tangentbake.ingest import load; asset = load(sys.argv[1]); ply = load(sys.argv[2]); "
        "print(asset.primitives[0].face_count, ply.primitives[0].face_count, 'pymeshlab' in sys.modules, "
        "'trimesh' in sys.modules)"
    )
    child = subprocess.run(
        [sys.executable, "-c", script, str(source), str(ply)], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert child.stdout == f"{len(faces)} {len(faces)} False False\n"


# --- 2. UVs that are no UVs -----------------------------------------------------------------------


def test_collada_with_one_uv_everywhere_is_unwrapped_and_says_why(tmp_path):
    positions, faces = _torus()
    source = _collada(tmp_path / "torus.dae", positions, faces, uv_zero=True)
    summary = bake_json(tmp_path, source)
    (report,) = summary["primitives"]
    assert report["unwrapped"] is True and report["unwrap_reason"] == "uvs-identical"
    assert report["degenerate_triangles"] == 0 and report["fallback_frames"] == 0
    assert_fails(
        tmp_path,
        source,
        "mesh 0 'torus.dae' has no usable UVs (the same UV at every vertex); run with --unwrap auto",
        "--unwrap",
        "never",
    )


@pytest.mark.parametrize("value", ["0 0", "0.5 0.5", "0.25 0.75"])
def test_obj_whose_uvs_are_all_one_point_counts_as_without_uvs(tmp_path, value):
    path = tmp_path / "flat.obj"
    path.write_text(f"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt {value}\nf 1/1 2/1 3/1\nf 1/1 3/1 4/1\n")
    (primitive,) = load(path).primitives
    assert primitive.uvs is None and primitive.stats == PrimitiveStats(uvs_ignored="identical")
    prepared = prepare(primitive, IngestOptions())
    assert prepared.stats.unwrap_reason == "uvs-identical" and prepared.stats.uvs_ignored is None
    assert np.isfinite(prepared.uvs).all()
    # Two distinct UVs are UVs (kept, even if every triangle is degenerate in them).
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 1\nf 1/1 2/1 3/2\n")
    assert load(path).primitives[0].uvs is not None


def test_prepare_refuses_non_finite_uvs_it_would_keep():
    from tangentbake.mesh import Primitive

    square = Primitive(
        positions=np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.0]]),
        faces=np.array([[0, 1, 2]]),
        uvs=np.array([[0, 0], [np.nan, 0], [1, 1.0]]),
        name="mesh 0",
    )
    with pytest.raises(InputError) as info:
        prepare(square, IngestOptions())
    assert str(info.value) == "mesh 0: non-finite UVs in 1 vertices; run with --unwrap always to replace them"
    assert np.isfinite(prepare(square, IngestOptions(unwrap="always")).uvs).all()


# --- 5. xatlas on bad geometry --------------------------------------------------------------------


def _assert_contract(positions, faces):
    uvs, new_faces, vertex_map = unwrap(positions, faces)
    np.testing.assert_array_equal(vertex_map[new_faces], faces)
    assert np.isfinite(uvs).all() and uvs.min() >= 0.0 and uvs.max() <= 1.0
    assert uvs.shape == (len(vertex_map), 2)
    again = unwrap(positions, faces)
    for a, b in zip((uvs, new_faces, vertex_map), again):
        np.testing.assert_array_equal(a, b)
    return uvs, new_faces, vertex_map


def test_unwrap_leaves_zero_area_triangles_out_and_keeps_their_place():
    positions, faces = _torus()
    n = len(positions)
    # a coincident copy of vertex 0, a repeated index, three collinear points on the x axis and
    # an isolated triangle of coincident corners that nothing else uses (all inside the torus's
    # bounding box, so the normalization xatlas sees is the same)
    line = [[0.0, 0, 0], [0.25, 0, 0], [0.5, 0, 0]]
    extra_positions = np.vstack([positions, positions[:1], line, np.full((3, 3), 0.2)])
    extra_faces = np.vstack([faces, [[0, n, 1], [2, 2, 3], [n + 1, n + 2, n + 3], [n + 4, n + 5, n + 6]]])
    uvs, new_faces, vertex_map = _assert_contract(extra_positions, extra_faces)
    alone = unwrap(positions, faces)
    # the good triangles get exactly the atlas they get alone; the left-out ones reuse its vertices
    np.testing.assert_array_equal(uvs[new_faces[: len(faces)]], alone[0][alone[1]])

    def first_made_from(vertex):
        return np.flatnonzero(alone[2] == vertex)[0]

    np.testing.assert_array_equal(
        uvs[new_faces[len(faces) + 1]], alone[0][[first_made_from(2), first_made_from(2), first_made_from(3)]]
    )
    np.testing.assert_array_equal(uvs[new_faces[len(faces)]][[0, 2]], alone[0][[first_made_from(0), first_made_from(1)]])
    # corners xatlas made nothing for (the copy of vertex 0, the line, the isolated triangle)
    # are new vertices at (0, 0), after the atlas's
    np.testing.assert_array_equal(uvs[new_faces[len(faces)]][1], [0.0, 0.0])
    np.testing.assert_array_equal(uvs[new_faces[-2:]], np.zeros((2, 3, 2)))
    np.testing.assert_array_equal(vertex_map, np.concatenate([alone[2], np.arange(n, n + 7)]))


@pytest.mark.parametrize(
    "positions, faces, problem",
    [
        (
            np.zeros((3, 3)),
            [[0, 1, 2]],
            "unwrap: all 1 triangles have zero area (coincident or collinear corners); there is nothing to unwrap",
        ),
        (
            [[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0]],
            [[0, 1, 2], [0, 3, 1]],
            "unwrap: all 2 triangles have zero area (coincident or collinear corners); there is nothing to unwrap",
        ),
        ([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]], [[0, 1, 2]], "unwrap: non-finite positions"),
    ],
)
def test_unwrap_refuses_what_it_cannot_lay_out(positions, faces, problem):
    with pytest.raises(InputError) as info:
        unwrap(np.asarray(positions, dtype=np.float64), np.asarray(faces))
    assert str(info.value) == problem


def test_unwrap_of_a_mesh_whose_scale_collapses_in_float32_fails_instead_of_nan(tmp_path):
    # One vertex 1e9 away from a unit torus: normalized to float32, the torus's vertices merge and
    # xatlas answers NaN for every UV; the bake refuses instead of writing them.
    positions, faces = _torus()
    positions = positions.copy()
    positions[5] = [1e9, 0, 0]
    source = tmp_path / "outlier.obj"
    source.write_text(
        "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in positions.tolist())
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
    )
    assert_fails(
        tmp_path,
        source,
        re.compile(
            r"unwrap: xatlas returned non-finite UVs for (\d+) of \1 vertices "
            r"\(the mesh's triangles differ too much in size for float32\?\)\n"
        ),
    )


def test_bake_of_an_obj_of_only_coincident_corners_is_refused(tmp_path):
    source = tmp_path / "point.obj"
    source.write_text("v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n")
    assert_fails(
        tmp_path, source, "unwrap: all 1 triangles have zero area (coincident or collinear corners); there is nothing to unwrap"
    )


# --- 3. PLY triangle strips, and the PLY reader's other cases --------------------------------------


def _ply(fmt: str, vertices, elements) -> bytes:
    """A PLY file: float x y z vertices and list elements given as (name, count type, index type,
    rows); each row a list of ints."""
    header = [
        f"ply\nformat {fmt} 1.0\ncomment made by the test\nelement vertex {len(vertices)}\n",
        "property float x\nproperty float y\nproperty float z\n",
    ]
    for name, count_type, index_type, rows in elements:
        header.append(f"element {name} {len(rows)}\nproperty list {count_type} {index_type} vertex_indices\n")
    header.append("end_header\n")
    codes = {"uchar": "B", "int": "i", "uint": "I", "ushort": "H"}
    if fmt == "ascii":
        body = "".join(" ".join(repr(float(x)) for x in v) + "\n" for v in np.asarray(vertices).tolist())
        for _, _, _, rows in elements:
            body += "".join(f"{len(row)} " + " ".join(map(str, row)) + "\n" for row in rows)
        return ("".join(header) + body).encode()
    body = np.asarray(vertices, dtype="<f4").tobytes()
    for _, count_type, index_type, rows in elements:
        body += b"".join(struct.pack(f"<{codes[count_type]}{len(row)}{codes[index_type]}", len(row), *row) for row in rows)
    return "".join(header).encode() + body


def _grid(nx: int, ny: int):
    """(nx + 1) x (ny + 1) grid vertices in z = 0, vertex (i, j) at index j * (nx + 1) + i."""
    i, j = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1))
    return np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]).astype(np.float64)


def _bands(nx: int, ny: int):
    """One strip per band of cells: (i, j + 1), (i, j) for i = 0..nx; every triangle faces +z."""
    return [[k for i in range(nx + 1) for k in ((j + 1) * (nx + 1) + i, j * (nx + 1) + i)] for j in range(ny)]


def _grid_triangles(nx: int, ny: int) -> set:
    v = lambda i, j: j * (nx + 1) + i  # noqa: E731
    cells = [(i, j) for i in range(nx) for j in range(ny)]
    return {tuple(sorted((v(i, j + 1), v(i, j), v(i + 1, j + 1)))) for i, j in cells} | {
        tuple(sorted((v(i + 1, j + 1), v(i, j), v(i + 1, j)))) for i, j in cells
    }


def _assert_grid(primitive, nx, ny):
    faces, positions = primitive.faces, primitive.positions
    assert {tuple(sorted(t)) for t in faces.tolist()} == _grid_triangles(nx, ny)
    assert len(faces) == 2 * nx * ny
    e1 = positions[faces[:, 1]] - positions[faces[:, 0]]
    e2 = positions[faces[:, 2]] - positions[faces[:, 0]]
    np.testing.assert_array_equal(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0], 1.0)  # all wound +z


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
@pytest.mark.parametrize("layout", ["restarts", "rows", "degenerate joins"])
def test_ply_triangle_strips_are_read(tmp_path, fmt, layout):
    nx, ny = 5, 3
    bands = _bands(nx, ny)
    if layout == "restarts":  # one strip, -1 between bands (Stanford's scanned meshes)
        rows = [sum((band + [-1] for band in bands), [])[:-1]]
    elif layout == "rows":  # one row per band
        rows = bands
    else:  # one strip, bands joined by repeating the last and the next first vertex
        rows = [sum((band + [band[-1], bands[k + 1][0]] if k + 1 < len(bands) else band for k, band in enumerate(bands)), [])]
    path = tmp_path / "strips.ply"
    path.write_bytes(_ply(fmt, _grid(nx, ny), [("tristrips", "int", "int", rows)]))
    (primitive,) = load(path).primitives
    _assert_grid(primitive, nx, ny)


def test_ply_strips_bake_through_the_cli(tmp_path):
    nx, ny = 6, 4
    path = tmp_path / "scan.ply"
    rows = [sum((band + [-1] for band in _bands(nx, ny)), [])[:-1]]
    path.write_bytes(_ply("binary_little_endian", _grid(nx, ny) * [1, 1, 0] + [0, 0, 1], [("tristrips", "int", "int", rows)]))
    summary = bake_json(tmp_path, path)
    assert summary["totals"]["triangles"] == 2 * nx * ny and summary["totals"]["degenerate_triangles"] == 0


def test_binary_ply_mixing_triangles_and_quads(tmp_path):
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], dtype=np.float64)
    rows = [[0, 1, 2, 3], [1, 4, 2], [0, 1, 2, 3]]
    path = tmp_path / "mixed.ply"
    path.write_bytes(_ply("binary_little_endian", vertices, [("face", "uchar", "int", rows)]))
    (primitive,) = load(path).primitives
    # no UVs: quads fan from their first corner, polygons stay in file order
    assert primitive.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2], [0, 1, 2], [0, 2, 3]]


def test_ply_uvs_per_face_corner_split_the_vertices_they_differ_at(tmp_path):
    # MeshLab writes UVs per corner as a texcoord list on each face: vertex 0 and 2 of the square
    # have a different UV in each triangle (a seam), so they are split, 1 and 3 are not.
    path = tmp_path / "wedge.ply"
    path.write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
        "element face 2\nproperty list uchar int vertex_indices\nproperty list uchar float texcoord\nend_header\n"
        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n"
        "3 0 1 2 6 0 0 0.5 0 0.5 0.5\n3 0 2 3 6 0.6 0 1 0.5 0.6 0.5\n"
    )
    (primitive,) = load(path).primitives
    assert primitive.vertex_count == 6
    corner_uv = primitive.uvs[primitive.faces]
    expected = np.array([[[0, 0], [0.5, 0], [0.5, 0.5]], [[0.6, 0], [1, 0.5], [0.6, 0.5]]])
    expected[..., 1] = 1.0 - expected[..., 1]
    np.testing.assert_allclose(corner_uv, expected, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(
        primitive.positions[primitive.faces],
        np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, 0], [1, 1, 0], [0, 1, 0.0]]).reshape(2, 3, 3),
    )


_SQUARE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
_TWO = [("face", "uchar", "int", [[0, 1, 2], [0, 2, 3]])]


def _bad_plys():
    binary = _ply("binary_little_endian", _SQUARE, _TWO)
    ascii_ = _ply("ascii", _SQUARE, _TWO)
    header_end = binary.index(b"end_header\n") + len(b"end_header\n")
    return {
        "truncated binary": (binary[:-3], "truncated binary PLY in element 'face'"),
        "trailing bytes": (binary + b"\x00\x01", "binary PLY has 2 bytes after the elements its header declares"),
        "list past the end": (binary[:-13] + struct.pack("<B3i", 200, 0, 2, 3), "truncated binary PLY in element 'face'"),
        "ascii missing a face": (ascii_[: ascii_.rindex(b"3 0 2 3")], "the ASCII PLY body has 5 rows but its header declares 6"),
        "ascii short row": (
            ascii_.replace(b"3 0 2 3", b"3 0 2"),
            "an ASCII PLY row of element 'face' is shorter than its list count says",
        ),
        "ascii long row": (
            ascii_.replace(b"3 0 2 3", b"3 0 2 3 1"),
            "an ASCII PLY row of element 'face' has more values than its properties",
        ),
        "ascii word": (ascii_.replace(b"3 0 2 3", b"3 0 two 3"), "an ASCII PLY row holds something that is not a number"),
        "ascii fraction": (ascii_.replace(b"3 0 2 3", b"3 0 2.5 3"), "a vertex index of element 'face' is not an integer"),
        "no end_header": (binary[: binary.index(b"end_header")], "the PLY header has no end_header line"),
        "unknown type": (binary.replace(b"property float y", b"property flaot y"), "unknown PLY property type 'flaot'"),
        "property first": (
            b"ply\nformat ascii 1.0\nproperty float x\n" + ascii_[len(b"ply\nformat ascii 1.0\n") :],
            "the PLY header has a property before any element",
        ),
        "unknown format": (
            binary.replace(b"binary_little_endian", b"binary_middle_endian"),
            "unknown PLY format 'binary_middle_endian 1.0'",
        ),
        "no vertex": (
            b"ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n0\n",
            "the PLY file has no vertex element with x, y and z",
        ),
        "index out of range": (
            _ply("binary_little_endian", _SQUARE, [("face", "uchar", "int", [[0, 1, 9]])]),
            "face indices out of range",
        ),
        "negative index": (
            _ply("binary_little_endian", _SQUARE, [("face", "uchar", "int", [[0, -1, 2]])]),
            "face indices out of range",
        ),
        "two-corner face": (
            _ply("ascii", _SQUARE, [("face", "uchar", "int", [[0, 1]])]),
            "faces with fewer than 3 corners cannot be triangulated",
        ),
        "2^40 vertices": (
            binary.replace(b"element vertex 4", b"element vertex 1099511627776"),
            f"header claims 1099511627776 vertex elements but the file has only {len(binary) + 12} bytes",
        ),
        "face count past the data": (
            binary.replace(b"element face 2", b"element face 9"),
            "truncated binary PLY in element 'face'",
        ),
        "header is the whole file": (
            binary[:header_end],
            "truncated binary PLY: element 'vertex' needs at least 48 bytes, 0 are left",
        ),
    }


@pytest.mark.parametrize("case", list(_bad_plys()))
def test_bad_ply_is_one_line_and_no_output(tmp_path, case):
    content, problem = _bad_plys()[case]
    source = tmp_path / "bad.ply"
    source.write_bytes(content)
    assert_fails(tmp_path, source, problem)


# --- 4. garbage in OBJ, STL and OFF ----------------------------------------------------------------

_QUAD_OBJ = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


@pytest.mark.parametrize(
    "name, content, problem",
    [
        ("zero.obj", _QUAD_OBJ + "f 1 2 3\nf 0 1 2\n", "face index 0 on line 6 (OBJ indices start at 1)"),
        ("zero_vt.obj", _QUAD_OBJ + "vt 0 0\nvt 1 1\nf 1/1 2/0 3/2\n", "face index 0 on line 7 (OBJ indices start at 1)"),
        ("minus_zero.obj", _QUAD_OBJ + "f\t-0 1 2\r\n", "face index 0 on line 5 (OBJ indices start at 1)"),
        ("behind.obj", _QUAD_OBJ + "f -5 -3 -2\n", "face indices out of range"),
        (
            "behind_interleaved.obj",
            _QUAD_OBJ + "f -4 -3 -2\nv 2 0 0\nf -6 -2 -1\n",
            "face index -6 on line 7 points before the first v line",
        ),
        ("huge.obj", _QUAD_OBJ + "f 1 2 99999999999999999999\n", "face indices out of range"),
        ("word.obj", _QUAD_OBJ + "f 1 two 3\n", "cannot parse OBJ: a v, vt, vn or f line holds something that is not a number"),
        (
            "far.obj",
            "v 1e39 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
            "mesh 0: positions beyond float32's range (|x| > 3.4e38) in 1 vertices",
        ),
        (
            "far_uv.obj",
            _QUAD_OBJ + "vt 0 0\nvt 1e300 0\nvt 1 1\nf 1/1 2/2 3/3\n",
            "mesh 0: UVs beyond float32's range (|x| > 3.4e38) in 1 vertices",
        ),
    ],
)
def test_bad_obj_is_one_line_and_no_output(tmp_path, name, content, problem):
    source = tmp_path / name
    source.write_bytes(content.encode())
    assert_fails(tmp_path, source, problem)


def test_obj_negative_indices_count_back_from_the_vertices_before_the_face(tmp_path):
    # Two objects written one after the other, each with relative faces (as exporters do): -1 is
    # the last v line *above* the face, not the file's last one.
    source = tmp_path / "objects.obj"
    source.write_text(
        "o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf -3/-3 -2/-2 -1/-1\n"
        "o b\nv 5 0 0\nv 6 0 0\nv 5 1 0\nvt 0.5 0.5\nvt 1 0.5\nvt 0.5 1\nf -3/-3 -2/-2 -1/-1\n"
    )
    first, second = load(source).primitives
    np.testing.assert_array_equal(first.positions[first.faces[0]], [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(second.positions[second.faces[0]], [[5, 0, 0], [6, 0, 0], [5, 1, 0]])
    np.testing.assert_array_equal(second.uvs[second.faces[0]], [[0.5, 0.5], [1, 0.5], [0.5, 0]])
    summary = bake_json(tmp_path, source)
    assert summary["totals"]["degenerate_triangles"] == 0


def test_obj_negative_indices_are_relative_and_n_gons_are_fanned(tmp_path):
    source = tmp_path / "relative.obj"
    source.write_text(_QUAD_OBJ + "f -4 -3 -2\nf -4 -2 -1\nv 0.5 1.5 0\nf 1 2 3 5 4\n# a comment\nfrobnicate 1 2\n")
    # (before the fix, -4 after the fifth v line was read as the file's fourth-from-last vertex)
    (primitive,) = load(source).primitives
    corners = primitive.positions[primitive.faces][..., :2].tolist()
    assert corners == [
        [[0, 0], [1, 0], [1, 1]],
        [[0, 0], [1, 1], [0, 1]],
        [[0, 0], [1, 0], [1, 1]],
        [[0, 0], [1, 1], [0.5, 1.5]],
        [[0, 0], [0.5, 1.5], [0, 1]],
    ]
    bake_json(tmp_path, source)


def _binary_stl(triangles: int, records: int) -> bytes:
    record = struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0)
    return b"\0" * 80 + struct.pack("<I", triangles) + record * records


@pytest.mark.parametrize(
    "content, problem",
    [
        (_binary_stl(2**31, 1), "truncated binary STL (header says 2147483648 triangles, 107374182484 bytes; file has 134)"),
        (_binary_stl(0, 3), "binary STL header says 0 triangles (84 bytes) but the file has 234 bytes"),
        (_binary_stl(1, 3), "binary STL header says 1 triangles (134 bytes) but the file has 234 bytes"),
        (_binary_stl(3, 3)[:-7], "truncated binary STL (header says 3 triangles, 234 bytes; file has 227)"),
        (b"solid empty\nendsolid empty\n", "no triangles"),
    ],
)
def test_bad_stl_is_one_line_and_no_output(tmp_path, content, problem):
    source = tmp_path / "bad.stl"
    source.write_bytes(content)
    assert_fails(tmp_path, source, problem)


def test_binary_stl_whose_header_begins_with_solid_is_binary(tmp_path):
    source = tmp_path / "solid.stl"
    source.write_bytes(b"solid facet" + _binary_stl(2, 2)[11:])
    (primitive,) = load(source).primitives
    assert primitive.face_count == 2 and primitive.vertex_count == 3


_QUAD_OFF = "OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n"


@pytest.mark.parametrize(
    "content, problem",
    [
        (_QUAD_OFF.replace("4 2 0", "4 3 0"), "the OFF file has 6 rows after its counts but they declare 4 vertices and 3 faces"),
        (_QUAD_OFF + "3 0 1 3\n", "the OFF file has 7 rows after its counts but they declare 4 vertices and 2 faces"),
        (_QUAD_OFF.replace("3 0 2 3", "9 0 2 3"), "an OFF face row has fewer corners than its count says"),
        (_QUAD_OFF.replace("3 0 2 3", "3 0 2 3 1 1 1 1 1"), "an OFF face row has more values than its corner count and a colour"),
        (_QUAD_OFF.replace("1 1 0", "1 one 0"), "an OFF row holds something that is not a number"),
        (_QUAD_OFF.replace("1 1 0", "1 1"), "an OFF vertex row has fewer than 3 coordinates"),
        (_QUAD_OFF.replace("3 0 2 3", "3 0 2 -1"), "face indices out of range"),
        (_QUAD_OFF.replace("3 0 2 3", "3 0 2 1.5"), "an OFF vertex index is not an integer"),
        (_QUAD_OFF.replace("3 0 2 3", "2 0 2"), "faces with fewer than 3 corners cannot be triangulated"),
        ("OFF BINARY\n" + "\0" * 40, "binary OFF files are not supported"),
        ("OFF\n999999 1 0\n", f"header claims 999999 vertex elements but the file has only {len('OFF 999999 1 0 ')} bytes"),
        ("OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "no triangles"),
        ("PLY\n", "not an OFF file (it does not start with OFF)"),
    ],
)
def test_bad_off_is_one_line_and_no_output(tmp_path, content, problem):
    source = tmp_path / "bad.off"
    source.write_bytes(content.encode())
    assert_fails(tmp_path, source, problem)


def test_off_with_comments_colours_and_n_gons(tmp_path):
    source = tmp_path / "ngon.off"
    source.write_text(
        "# made by hand\nCOFF 5 2 0\n0 0 0 255 0 0 255\n1 0 0 255 0 0 255\n1 1 0 0 255 0 255\n"
        "0 1 0 0 0 255 255 # top left\n0.5 1.5 0 9 9 9 9\n5 0 1 2 4 3 0.5 0.5 0.5\n3 0 1 2\n"
    )
    (primitive,) = load(source).primitives
    assert primitive.faces.tolist() == [[0, 1, 2], [0, 2, 4], [0, 4, 3], [0, 1, 2]]
    np.testing.assert_array_equal(primitive.positions[4], [0.5, 1.5, 0])


def test_what_trimesh_logs_on_a_damaged_stl_stays_off_stderr(tmp_path):
    # An ASCII STL whose facet normal is not a number: trimesh tries it as binary, falls back to
    # ASCII, and logs a traceback for the normals it drops; the bake (which never uses facet
    # normals) succeeds with nothing on stderr.
    source = tmp_path / "normal.stl"
    facets = (
        "facet normal 0 0 x\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\n"
        "facet normal 0 0 1\nouter loop\nvertex 1 0 0\nvertex 1 1 0\nvertex 0 1 0\nendloop\nendfacet\n"
    )
    source.write_text("solid damaged\n" + facets + "endsolid damaged\n")
    out = tmp_path / "out.glb"
    result = run(source, "-o", out, "-q")
    assert (result.exit_code, result.stderr, result.stdout) == (0, "", "")
    assert_valid_gltf(out)
