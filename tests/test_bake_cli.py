"""`tangentbake bake` end to end: every fixture, the summary, kept tangents, bad input."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from gltf_factory import kitchen_sink
from helpers import FIXTURES, angle_degrees, assert_valid_gltf

from tangentbake import __version__
from tangentbake.bench import generate
from tangentbake.cli import main
from tangentbake.gltf.document import read_accessor, read_document
from tangentbake.gltf.reader import read_gltf

MODELS = {
    "NormalTangentTest": "NormalTangentTest/NormalTangentTest.glb",
    "AnisotropyRotationTest": "AnisotropyRotationTest/AnisotropyRotationTest.glb",
    "Avocado": "Avocado/Avocado.gltf",
    "BoxWithSpaces": "BoxWithSpaces/Box With Spaces.gltf",
    "Cube": "Cube/Cube.gltf",
    "Spot": "Spot/spot_triangulated.obj",
}


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)
    return result


def bake(*args):
    result = run("bake", *args)
    assert result.exit_code == 0, result.stderr
    return result


def _folder_listing(folder: Path):
    return sorted(p.name for p in folder.iterdir())


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
def test_every_fixture_model_bakes_to_valid_gltf(tmp_path, method):
    outputs = []
    for name, relative in MODELS.items():
        for suffix in (".glb", ".gltf"):
            out = tmp_path / f"{name}-{suffix[1:]}" / f"{name}{suffix}"
            out.parent.mkdir()
            bake(FIXTURES / relative, "-o", out, "--method", method, "--replace-tangents", "-q")
            outputs.append(out)
    assert_valid_gltf(*outputs)
    for out in outputs:
        for primitive in read_gltf(out).primitives:
            t = primitive.tangents
            assert t is not None and np.isfinite(t).all()
            np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-6)
            assert set(np.unique(t[:, 3])) <= {-1.0, 1.0}
            w = t[primitive.faces, 3]
            assert (w == w[:, :1]).all()


def test_seed_method_bakes_valid_gltf(tmp_path):
    out = tmp_path / "spot.glb"
    bake(FIXTURES / MODELS["Spot"], "-o", out, "--method", "seed", "-q")
    assert_valid_gltf(out)


def test_bunny_without_uvs_or_normals_is_unwrapped(tmp_path):
    out = tmp_path / "bunny.glb"
    result = bake(FIXTURES / "StanfordBunny" / "stanford-bunny.obj", "-o", out, "--json", "-q")
    summary = json.loads(result.stdout)
    totals = summary["totals"]
    assert totals["unwrapped_primitives"] == 1 and totals["computed_normals_primitives"] == 1
    assert summary["primitives"][0]["normals"] == "computed"
    assert totals["triangles"] == 69451
    assert_valid_gltf(out)


def test_unwrapped_output_is_byte_identical_run_to_run(tmp_path):
    first, second = tmp_path / "a.glb", tmp_path / "b.glb"
    for out in (first, second):
        bake(FIXTURES / MODELS["Spot"], "-o", out, "--unwrap", "always", "-q")
    assert first.read_bytes() == second.read_bytes()


def _obj(path: Path, primitive, with_normals=False):
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in primitive.positions]
    lines += [f"vt {u:.17g} {1.0 - v:.17g}" for u, v in primitive.uvs]  # OBJ texture v points up
    if with_normals:
        lines += [f"vn {x:.17g} {y:.17g} {z:.17g}" for x, y, z in primitive.normals]
    for a, b, c in primitive.faces + 1:
        lines.append(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" if with_normals else f"f {a}/{a} {b}/{b} {c}/{c}")
    path.write_text("\n".join(lines) + "\n")


def test_analytic_torus_from_obj_matches_its_analytic_tangents(tmp_path):
    primitive, truth = generate.torus(64, 32)
    source = tmp_path / "torus.obj"
    _obj(source, primitive, with_normals=True)
    out = tmp_path / "torus.glb"
    bake(source, "-o", out, "-q")
    assert_valid_gltf(out)
    baked = read_gltf(out).primitives[0]
    # OBJ loading may reorder vertices: match them back by position and UV.
    from scipy.spatial import cKDTree

    distance, source_index = cKDTree(np.concatenate([primitive.positions, primitive.uvs], axis=1)).query(
        np.concatenate([baked.positions, baked.uvs], axis=1)
    )
    assert distance.max() < 1e-6
    expected = truth["dpdu"][source_index]
    error = angle_degrees(
        baked.tangents[:, :3],
        expected - truth["normal"][source_index] * np.einsum("ij,ij->i", expected, truth["normal"][source_index])[:, None],
    )
    assert error.mean() < 0.06 and error.max() < 3.0
    np.testing.assert_array_equal(baked.tangents[:, 3], truth["w"][source_index])


def test_json_summary_counts_and_timings(tmp_path):
    result = bake(FIXTURES / MODELS["Spot"], "-o", tmp_path / "spot.glb", "--json")
    summary = json.loads(result.stdout)
    assert summary["files"] == [str(tmp_path / "spot.glb")]
    totals = summary["totals"]
    assert totals["vertices_in"] == 3225
    assert totals["vertices_out"] == read_gltf(tmp_path / "spot.glb").primitives[0].vertex_count
    assert totals["computed_normals_primitives"] == 1 and totals["unwrapped_primitives"] == 0
    # Spot has 177 triangles with flipped UV winding: their seam vertices must split.
    assert totals["split_vertices"] > 0
    assert totals["degenerate_triangles"] == 0 and totals["fallback_frames"] == 0
    assert set(summary["timings"]) == {"load", "prepare", "tangents", "write", "total"}
    assert all(v >= 0 for v in summary["timings"].values())
    assert "1 primitive(s) baked" in result.stderr


def test_existing_tangents_are_kept_unless_overwrite(tmp_path):
    source = FIXTURES / MODELS["AnisotropyRotationTest"]
    kept = json.loads(bake(source, "-o", tmp_path / "kept.glb", "--json", "-q").stdout)
    statuses = [p["status"] for p in kept["primitives"]]
    assert statuses.count("kept") == 6 and kept["totals"]["kept_primitives"] == 6
    before, after = read_gltf(source), read_gltf(tmp_path / "kept.glb")
    for a, b in zip(before.primitives, after.primitives):
        np.testing.assert_array_equal(a.tangents, b.tangents)
    stderr = run("bake", source, "-o", tmp_path / "kept2.glb").stderr
    assert "kept existing TANGENT: mesh 0 'Aniso Mesh Tangents Only' primitive 0 (use --replace-tangents to replace)" in stderr
    replaced = json.loads(bake(source, "-o", tmp_path / "new.glb", "--json", "--replace-tangents", "-q").stdout)
    assert replaced["totals"]["baked_primitives"] == 6


def test_tangents_follow_the_uv_set_the_normal_texture_names(tmp_path):
    source = kitchen_sink(tmp_path / "in")
    tree = json.loads(source.read_text())
    primitive = tree["meshes"][0]["primitives"][0]
    # TEXCOORD_1: u1 = v0 = 1/n - y and v1 = x, not mirrored: dP/du = -y everywhere and
    # dP/dv = +x, so w = -sign((N x T) . dP/dv) = -1, while TEXCOORD_0 is mirrored in u.
    document = read_document(source)
    uv0 = read_accessor(document, primitive["attributes"]["TEXCOORD_0"])
    x = read_accessor(document, primitive["attributes"]["POSITION"])[:, 0]
    uv1 = np.stack([uv0[:, 1], x + 1.0], axis=1).astype("<f4")
    data = base64.b64encode(uv1.tobytes()).decode()
    tree["buffers"].append({"uri": f"data:application/octet-stream;base64,{data}", "byteLength": uv1.nbytes})
    tree["bufferViews"].append({"buffer": 1, "byteLength": uv1.nbytes, "target": 34962})
    tree["accessors"].append(
        {"bufferView": len(tree["bufferViews"]) - 1, "componentType": 5126, "count": len(uv1), "type": "VEC2"}
    )
    primitive["attributes"]["TEXCOORD_1"] = len(tree["accessors"]) - 1
    tree["materials"][0]["normalTexture"]["texCoord"] = 1
    source.write_text(json.dumps(tree))
    out = tmp_path / "out.glb"
    bake(source, "-o", out, "-q")
    assert_valid_gltf(out)
    baked = read_gltf(out).primitives[0]
    assert baked.texcoord == 1
    # dP/du of TEXCOORD_1 is -y on the left half (u1 = v0 = 1/n - y) and stays -y on the right;
    # nothing is mirrored in this set, so nothing splits.
    np.testing.assert_allclose(baked.tangents, np.tile([0.0, -1.0, 0.0, -1.0], (len(baked.tangents), 1)), atol=1e-6)
    assert baked.vertex_count == read_gltf(source).primitives[0].vertex_count


def test_gltf_with_embedded_buffers(tmp_path):
    source = kitchen_sink(tmp_path / "in")
    tree = json.loads(source.read_text())
    binary = (source.parent / tree["buffers"][0]["uri"]).read_bytes()
    tree["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    embedded = tmp_path / "in" / "embedded.gltf"
    embedded.write_text(json.dumps(tree))
    out = tmp_path / "embedded.glb"
    bake(embedded, "-o", out, "-q")
    assert_valid_gltf(out)


def test_help_and_version():
    assert run("--version").stdout.strip() == f"tangentbake, version {__version__}"
    for args in (["--help"], ["bake", "--help"], ["-h"]):
        result = run(*args)
        assert result.exit_code == 0 and "Example:" in result.stdout


# --- bad input: one line naming the file and the problem, exit 2, nothing written ---------------


def _bad(tmp_path, name: str, content: bytes | str | None):
    path = tmp_path / "in" / name
    path.parent.mkdir(exist_ok=True)
    if content is not None:
        path.write_bytes(content.encode() if isinstance(content, str) else content)
    return path


def _glb_with(tree: dict, binary: bytes = b"") -> bytes:
    from gltf_factory import glb_from_gltf_json

    return glb_from_gltf_json(tree, binary)


def _triangle_gltf(index_values=(0, 1, 2), position_values=None, uri=None) -> dict:
    positions = np.array(position_values if position_values is not None else [[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype="<f4")
    indices = np.array(index_values, dtype="<u2")
    blob = positions.tobytes() + indices.tobytes() + b"\0" * ((-indices.nbytes) % 4)
    buffer = {"byteLength": len(blob), "uri": uri or "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}
    return {
        "asset": {"version": "2.0"},
        "buffers": [buffer],
        "bufferViews": [
            {"buffer": 0, "byteLength": positions.nbytes},
            {"buffer": 0, "byteOffset": positions.nbytes, "byteLength": indices.nbytes},
        ],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": 5126,
                "count": len(positions),
                "type": "VEC3",
                "min": np.nan_to_num(positions.min(0)).tolist(),
                "max": np.nan_to_num(positions.max(0)).tolist(),
            },
            {"bufferView": 1, "componentType": 5123, "count": len(indices), "type": "SCALAR"},
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
    }


BAD_INPUTS = {
    "missing file": ("nothing.obj", None, "file not found"),
    "unknown extension": ("model.xyz", "v 0 0 0\n", "unsupported format '.xyz'"),
    "empty file": ("empty.obj", "", "file is empty"),
    "truncated glb": (
        "cut.glb",
        lambda: (FIXTURES / MODELS["NormalTangentTest"]).read_bytes()[:5000],
        "truncated GLB (header says {glb_length} bytes, file has 5000)",
    ),
    "corrupt glb magic": ("bad.glb", b"glTX" + b"\0" * 40, "not a GLB file (bad magic bytes)"),
    "corrupt gltf json": (
        "bad.gltf",
        '{"asset": {"version": "2.0"',
        "corrupt glTF JSON (Expecting ',' delimiter: line 1 column 28 (char 27))",
    ),
    "empty mesh": ("empty.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no triangles"),
    "nan positions": (
        "nan.obj",
        "v 0 0 0\nv nan 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n",
        "mesh 0: non-finite positions in 1 vertices",
    ),
    "nan uvs": (
        "nanuv.obj",
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt inf 0\nvt 0 1\nf 1/1 2/2 3/3\n",
        "mesh 0: non-finite UVs in 1 vertices",
    ),
    "indices out of range (obj)": ("range.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n", "face indices out of range"),
    "indices out of range (gltf)": (
        "range.glb",
        lambda: _glb_with(_triangle_gltf(index_values=(0, 1, 9))),
        "mesh 0 primitive 0: 1 indices out of range (the primitive has 3 vertices)",
    ),
    "partial triangle (gltf)": (
        "partial.glb",
        lambda: _glb_with(_triangle_gltf(index_values=(0, 1, 2, 0))),
        "mesh 0 primitive 0: 4 indices is not a multiple of 3 for a triangle list",
    ),
    "nan positions (gltf)": (
        "nan.glb",
        lambda: _glb_with(_triangle_gltf(position_values=[[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]])),
        "mesh 0 primitive 0: non-finite positions in 1 vertices",
    ),
    "uri outside folder": (
        "escape.gltf",
        lambda: json.dumps(_triangle_gltf(uri="../secret.bin")),
        "buffer 0 URI '../secret.bin' points outside the asset's folder",
    ),
    "absolute uri": (
        "absolute.gltf",
        lambda: json.dumps(_triangle_gltf(uri="file:///etc/passwd")),
        "buffer 0 URI 'file:///etc/passwd' is not a relative path (only data: and relative URIs are allowed)",
    ),
    "missing buffer file": (
        "lost.gltf",
        lambda: json.dumps(_triangle_gltf(uri="lost.bin")),
        "buffer 0 file 'lost.bin' not found",
    ),
    "not gltf 2": ("old.gltf", '{"asset": {"version": "1.0"}}', "not a glTF 2.0 asset (asset.version is 1.0)"),
    "truncated binary stl": (
        "cut.stl",
        b"\0" * 80 + (10).to_bytes(4, "little") + b"\0" * 100,
        "truncated binary STL (header says 10 triangles, 584 bytes; file has 184)",
    ),
    "huge ply header": (
        "huge.ply",
        "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        "header claims 1000000000000 vertex elements but the file has only 127 bytes",
    ),
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_line_exit_2_and_no_output(tmp_path, case):
    name, content, problem = BAD_INPUTS[case]
    content = content() if callable(content) else content
    source = _bad(tmp_path, name, content)
    out_folder = tmp_path / "out"
    out_folder.mkdir()
    result = run("bake", source, "-o", out_folder / "model.glb")
    glb_length = struct.unpack_from("<I", (FIXTURES / MODELS["NormalTangentTest"]).read_bytes(), 8)[0]
    assert result.exit_code == 2
    assert result.stderr == f"tangentbake: error: {source}: {problem.format(glb_length=glb_length)}\n"
    assert result.stdout == ""
    assert _folder_listing(out_folder) == []


def test_unwrap_never_on_a_mesh_without_uvs(tmp_path):
    source = _bad(tmp_path, "nouv.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    result = run("bake", source, "-o", tmp_path / "out.glb", "--unwrap", "never")
    assert result.exit_code == 2
    assert result.stderr == f"tangentbake: error: {source}: mesh 0 has no UVs; run with --unwrap auto\n"
    assert not (tmp_path / "out.glb").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--crease", "200"], "Invalid value for '--crease'"),
        (["--method", "lengyel"], "Invalid value for '--method'"),
    ],
)
def test_bad_options_are_usage_errors(tmp_path, args, message):
    result = run("bake", FIXTURES / MODELS["Cube"], "-o", tmp_path / "out.glb", *args)
    assert result.exit_code == 2 and message in result.stderr
    assert not (tmp_path / "out.glb").exists()


def test_bad_output_extension(tmp_path):
    result = run("bake", FIXTURES / MODELS["Cube"], "-o", tmp_path / "out.fbx")
    assert result.exit_code == 2
    assert result.stderr == f"tangentbake: error: {tmp_path / 'out.fbx'}: the output must end in .glb or .gltf\n"
    assert _folder_listing(tmp_path) == []


def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    from tangentbake.gltf import writer

    def explode(handle, *args):
        handle.write(b"glTF partial")
        raise OSError("disk full")

    monkeypatch.setattr(writer, "_write_glb", explode)
    result = CliRunner().invoke(main, ["bake", str(FIXTURES / MODELS["Cube"]), "-o", str(tmp_path / "out.glb")])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tangentbake: error:") and "disk full" in lines[0]
    assert _folder_listing(tmp_path) == []


def test_gltf_output_in_another_folder_copies_images(tmp_path):
    out = tmp_path / "deep" / "box.gltf"
    out.parent.mkdir()
    bake(FIXTURES / MODELS["BoxWithSpaces"], "-o", out, "-q")
    assert_valid_gltf(out)
    for image in ("Normal Map.png", "glTF Logo With Spaces.png", "Roughness Metallic.png"):
        assert (out.parent / image).read_bytes() == (FIXTURES / "BoxWithSpaces" / image).read_bytes()
    assert _folder_listing(out.parent) == sorted(
        ["box.gltf", "box.bin", "Normal Map.png", "glTF Logo With Spaces.png", "Roughness Metallic.png"]
    )


@pytest.mark.parametrize("extension", ["dae", "3ds", "x3d", "wrl"])
def test_formats_read_through_pymeshlab_bake_to_valid_gltf(tmp_path, extension):
    import pymeshlab

    meshes = pymeshlab.MeshSet()
    meshes.load_new_mesh(str(FIXTURES / MODELS["Spot"]))
    source = tmp_path / f"spot.{extension}"
    meshes.save_current_mesh(str(source))
    out = tmp_path / "spot.glb"
    summary = json.loads(bake(source, "-o", out, "--json", "-q").stdout)
    assert summary["totals"]["triangles"] == 5856
    assert_valid_gltf(out)


def _shallow_pyramid():
    positions = np.array([[0, 0, 0.1], [1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]], dtype="<f4")
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]], dtype="<u2")
    uvs = (positions[:, :2] * 0.5 + 0.5).astype("<f4")
    return positions, faces, uvs


def test_gltf_without_normals_gets_flat_normals_as_its_spec_says(tmp_path):
    positions, faces, uvs = _shallow_pyramid()
    blob = positions.tobytes() + uvs.tobytes() + faces.tobytes()
    tree = {
        "asset": {"version": "2.0"},
        "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": [
            {"buffer": 0, "byteLength": positions.nbytes},
            {"buffer": 0, "byteOffset": positions.nbytes, "byteLength": uvs.nbytes},
            {"buffer": 0, "byteOffset": positions.nbytes + uvs.nbytes, "byteLength": faces.nbytes},
        ],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": 5126,
                "count": 5,
                "type": "VEC3",
                "min": positions.min(0).tolist(),
                "max": positions.max(0).tolist(),
            },
            {"bufferView": 1, "componentType": 5126, "count": 5, "type": "VEC2"},
            {"bufferView": 2, "componentType": 5123, "count": 12, "type": "SCALAR"},
        ],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2}]}],
    }
    source = tmp_path / "pyramid.gltf"
    source.write_text(json.dumps(tree))
    bake(source, "-o", tmp_path / "flat.glb", "-q")
    flat = read_gltf(tmp_path / "flat.glb").primitives[0]
    face_normals = np.cross(
        flat.positions[flat.faces[:, 1]] - flat.positions[flat.faces[:, 0]],
        flat.positions[flat.faces[:, 2]] - flat.positions[flat.faces[:, 0]],
    )
    face_normals /= np.linalg.norm(face_normals, axis=1, keepdims=True)
    np.testing.assert_allclose(flat.normals[flat.faces], np.repeat(face_normals[:, None], 3, axis=1), atol=1e-6)
    assert flat.vertex_count == 12
    # The same mesh as OBJ (no flat-shading rule) is smoothed below the 60 degree crease.
    obj = tmp_path / "pyramid.obj"
    obj.write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in positions)
        + "".join(f"vt {u} {1 - v}\n" for u, v in uvs)
        + "".join(f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}\n" for a, b, c in faces)
    )
    bake(obj, "-o", tmp_path / "smooth.glb", "-q")
    assert read_gltf(tmp_path / "smooth.glb").primitives[0].vertex_count == 5
    # An explicit --crease applies to glTF too.
    bake(source, "-o", tmp_path / "smooth2.glb", "--crease", "60", "-q")
    assert read_gltf(tmp_path / "smooth2.glb").primitives[0].vertex_count == 5


@pytest.mark.parametrize(
    "mode, indices, expected",
    [
        (5, (0, 1, 2, 3), [[0, 1, 2], [2, 1, 3]]),  # strip: odd triangles swap to keep the winding
        (6, (0, 1, 3, 2), [[0, 1, 3], [0, 3, 2]]),  # fan around the first index
    ],
)
def test_strips_and_fans_become_triangle_lists(tmp_path, mode, indices, expected):
    tree = _triangle_gltf(index_values=indices, position_values=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    tree["meshes"][0]["primitives"][0]["mode"] = mode
    source = tmp_path / "strip.glb"
    source.write_bytes(_glb_with(tree))
    out = tmp_path / "out.glb"
    bake(source, "-o", out, "--unwrap", "auto", "--crease", "180", "-q")
    assert_valid_gltf(out)
    written = read_document(out).json["meshes"][0]["primitives"][0]
    assert "mode" not in written  # a plain triangle list now
    baked = read_gltf(out).primitives[0]
    np.testing.assert_allclose(
        baked.positions[baked.faces], np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)[np.array(expected)], atol=0
    )
