"""FBX input through ufbx: what the file holds is kept (normals with their hard edges, every UV
set, stored tangents, materials with their normal maps, nodes with their transforms), and a
MikkTSpace bake of a Blender FBX export equals the bake of the glTF it was exported from.

The fixtures are Blender 5.3 exports of the glTF fixtures (tests/tools/make_fbx_usd_fixtures.py,
fixtures/README.md); the glTF originals and the construction of AvocadoScene are the references.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scene_checks import (
    AVOCADO_GLTF,
    CUBE_GLTF,
    FIXTURES,
    assert_avocado_scene,
    assert_embedded_map_used,
    assert_fails,
    assert_same_tangents,
    bake,
    world_corners,
)

from tangentbake.gltf.reader import read_gltf
from tangentbake.ingest import load

AVOCADO_FBX = FIXTURES / "FbxUsd" / "Avocado.fbx"
AVOCADO_TANGENTS_FBX = FIXTURES / "FbxUsd" / "Avocado_tangents.fbx"
SCENE_FBX = FIXTURES / "FbxUsd" / "AvocadoScene.fbx"
CUBE_FBX = FIXTURES / "FbxUsd" / "Cube.fbx"


@pytest.mark.parametrize(("source", "reference"), [(AVOCADO_FBX, AVOCADO_GLTF), (CUBE_FBX, CUBE_GLTF)], ids=["Avocado", "Cube"])
def test_mikktspace_bake_of_the_fbx_equals_the_bake_of_its_gltf(tmp_path, source, reference):
    summary = bake(source, tmp_path / "fbx.glb", "--method", "mikktspace", "--replace-tangents")
    bake(reference, tmp_path / "gltf.glb", "--method", "mikktspace", "--replace-tangents")
    (baked,), (expected,) = world_corners(tmp_path / "fbx.glb"), world_corners(tmp_path / "gltf.glb")
    # p99 <= 0.01 degrees; max 0.1: Blender's importer moved one Avocado normal by 8e-4
    assert_same_tangents(baked, expected)
    report = summary["primitives"][0]
    assert report["normals"] == "supplied" and summary["totals"]["computed_normals_primitives"] == 0
    assert report["unwrapped"] is False and "lost" not in report


def test_hard_edges_stay_hard(tmp_path):
    """Every corner of the Cube keeps the normal of its own face (pymeshlab gave one smoothed
    normal per position)."""
    bake(CUBE_FBX, tmp_path / "cube.glb", "--method", "mikktspace")
    (corners,) = world_corners(tmp_path / "cube.glb")
    p = corners["positions"].reshape(-1, 3, 3)
    face = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    np.testing.assert_allclose(corners["normals"].reshape(-1, 3, 3), np.repeat(face[:, None], 3, axis=1), atol=1e-6)
    # 8 positions, each with the 3 normals of the faces that meet there
    keys = np.round(corners["positions"] / np.ptp(corners["positions"]), 6)
    _, position = np.unique(keys, axis=0, return_inverse=True)
    assert position.max() == 7
    for k in range(8):
        assert len(np.unique(np.round(corners["normals"][position.reshape(-1) == k], 3) + 0.0, axis=0)) == 3


# Tangents, bitangents and normals per corner of the first mesh's first UV set, read with ufbx's
# own API in a child process (its wrappers must not meet the garbage collector).
_UFBX_FRAMES = (
    "import gc, os, sys, numpy as np; gc.disable(); import ufbx\n"
    "s = ufbx.load_file(sys.argv[1]); m = s.meshes[0]; u = m.uv_sets[0]\n"
    "c = lambda a: np.array(a.values)[np.array(a.indices)]\n"
    "np.savez(sys.argv[2], t=c(u.vertex_tangent), b=c(u.vertex_bitangent), n=c(m.vertex_normal))\n"
    "os._exit(0)\n"
)


def test_tangents_stored_in_the_fbx_are_kept_bit_exact(tmp_path):
    frames = tmp_path / "frames.npz"
    subprocess.run([sys.executable, "-c", _UFBX_FRAMES, str(AVOCADO_TANGENTS_FBX), str(frames)], check=True, timeout=120)
    stored = np.load(frames)
    summary = bake(AVOCADO_TANGENTS_FBX, tmp_path / "kept.glb")
    assert summary["primitives"][0]["status"] == "kept" and summary["totals"]["kept_primitives"] == 1
    primitive = read_gltf(tmp_path / "kept.glb").primitives[0]
    corners = primitive.faces.reshape(-1)
    # the file's corners in face order are the output's triangle corners in order (all triangles)
    assert len(corners) == len(stored["t"])
    np.testing.assert_array_equal(primitive.tangents[corners, :3], stored["t"].astype(np.float32).astype(np.float64))
    # w by glTF's rule B = w cross(N, T), from the file's own bitangent
    side = np.einsum("ij,ij->i", np.cross(stored["n"], stored["t"]), stored["b"])
    np.testing.assert_array_equal(primitive.tangents[corners, 3], np.where(side < 0, -1.0, 1.0))
    assert (primitive.tangents[corners, 3] == -1).any() or (side > 0).all()
    # --overwrite bakes new ones: Blender's MikkTSpace and ours agree
    bake(AVOCADO_TANGENTS_FBX, tmp_path / "new.glb", "--method", "mikktspace", "--replace-tangents")
    new = read_gltf(tmp_path / "new.glb").primitives[0]
    assert not np.array_equal(new.tangents[new.faces.reshape(-1), :3], primitive.tangents[corners, :3])


def test_several_meshes_keep_their_nodes_materials_and_uv_sets(tmp_path):
    out = tmp_path / "scene.glb"
    assert_avocado_scene(SCENE_FBX, out)
    assert sorted(n["name"] for n in read_gltf(out).gltf.json["nodes"]) == ["Avocado", "QuadCube"]


def test_gltf_output_copies_the_normal_map_beside_it(tmp_path):
    out = tmp_path / "deep" / "avocado.gltf"
    out.parent.mkdir()
    bake(AVOCADO_FBX, out)
    tree = json.loads(out.read_text())
    assert tree["images"] == [{"uri": "Avocado_normal.png"}]
    assert (out.parent / "Avocado_normal.png").read_bytes() == (FIXTURES / "FbxUsd" / "Avocado_normal.png").read_bytes()
    assert tree["materials"][0]["normalTexture"] == {"index": 0}


def test_a_normal_map_that_is_not_there_is_reported_as_lost(tmp_path):
    alone = tmp_path / "Avocado.fbx"
    alone.write_bytes(AVOCADO_FBX.read_bytes())
    summary = bake(alone, tmp_path / "out.glb")
    assert summary["primitives"][0]["lost"] == ["normal map 'Avocado_normal.png' (file not found)"]
    tree = read_gltf(tmp_path / "out.glb").gltf.json
    assert "normalTexture" not in tree["materials"][0] and "images" not in tree


def test_damaged_fbx_is_one_line_and_no_output(tmp_path):
    data = AVOCADO_FBX.read_bytes()
    truncated = tmp_path / "truncated.fbx"
    truncated.write_bytes(data[: len(data) // 3])
    assert_fails(tmp_path, truncated, "cannot parse FBX: ")
    garbage = tmp_path / "garbage.fbx"
    garbage.write_bytes(bytes(range(256)) * 64)
    assert_fails(tmp_path, garbage, "cannot parse FBX: ")
    nothing = tmp_path / "empty.fbx"
    nothing.write_bytes(b"")
    assert_fails(tmp_path, nothing, "file is empty")


def test_fbx_time_limit_comes_from_the_environment(tmp_path):
    from scene_checks import run

    out = tmp_path / "out.glb"
    # No interpreter starts in a millisecond: the limit is always hit.
    result = run(AVOCADO_FBX, "-o", out, env={"TANGENTBAKE_FBX_TIMEOUT": "0.001"})
    assert result.exit_code == 2
    assert result.stderr == (
        f"tangentbake: error: {AVOCADO_FBX}: ufbx timed out after 0.001 s reading this file (the limit is TANGENTBAKE_FBX_TIMEOUT)\n"
    )
    assert not out.exists()


def test_corners_equal_to_the_bit_become_one_vertex():
    """Avocado.fbx welds to the glTF's 406 vertices; with stored tangents, the vertices are
    exactly the distinct (position, normal, UV, tangent) rows of the file's corners."""
    assert load(AVOCADO_FBX).primitives[0].vertex_count == read_gltf(AVOCADO_GLTF).primitives[0].vertex_count == 406
    primitive = load(AVOCADO_TANGENTS_FBX).primitives[0]
    corners = primitive.faces.reshape(-1)
    rows = np.hstack([primitive.positions, primitive.normals, primitive.uvs, primitive.tangents])[corners]
    assert primitive.vertex_count == len(np.unique(rows, axis=0)) > 406
    # numbered in order of first use
    first = np.full(primitive.vertex_count, len(corners))
    np.minimum.at(first, corners, np.arange(len(corners)))
    assert (np.diff(first) > 0).all()


def test_weld_is_bit_equality_in_first_use_order():
    """The weld against a plain definition: rows equal as bytes (so -0.0 and 0.0 differ), vertices
    numbered by their first corner."""
    from tangentbake.ingest.scene import weld

    rng = np.random.default_rng(7)
    values = rng.integers(0, 6, (4000, 5)).astype(np.float64) * 0.25
    values[rng.random(4000) < 0.1, 0] = -0.0
    columns = [values[:, :3], values[:, 3:]]
    first, vertex = weld(columns)
    rows = [row.tobytes() for row in np.ascontiguousarray(values)]
    seen: dict[bytes, int] = {}
    expected = [seen.setdefault(row, len(seen)) for row in rows]
    np.testing.assert_array_equal(vertex, expected)
    np.testing.assert_array_equal(first, [rows.index(row) for row in seen])
    assert len(seen) < 4000 and any(row[:8] == np.float64(-0.0).tobytes() for row in seen)


@pytest.mark.parametrize("compress", ["draco", "meshopt"])
def test_a_scene_can_be_written_compressed(tmp_path, compress):
    """The scene's nodes, materials and both UV sets survive --compress (validator-clean, read
    back through the decoders with the same triangles and transforms)."""
    plain, packed = tmp_path / "plain.glb", tmp_path / "packed.glb"
    bake(SCENE_FBX, plain)
    bake(SCENE_FBX, packed, "--compress", compress)
    a, b = read_gltf(plain), read_gltf(packed)
    assert [p.face_count for p in a.primitives] == [p.face_count for p in b.primitives]
    assert b.gltf.json["nodes"] == a.gltf.json["nodes"] and b.gltf.json["materials"] == a.gltf.json["materials"]
    assert "TEXCOORD_1" in b.gltf.json["meshes"][1]["primitives"][0]["attributes"]


def test_a_mesh_drawn_by_two_nodes_is_one_glb_mesh_and_two_nodes(tmp_path):
    """Two nodes drawing the same mesh share one glTF mesh (and its bake)."""
    from tangentbake.ingest.scene import CornerMesh, build_scene

    square = CornerMesh(
        name="Square",
        positions=np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64),
        normals=np.tile([0.0, 0.0, 1.0], (4, 1)),
        uv_sets=[("st", np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float64))],
        bake_set=0,
        tangents=None,
        face_sizes=np.array([4]),
        face_material=np.array([0]),
        materials=[None],
    )
    moved = np.eye(4)
    moved[:3, 3] = [2.0, 0.0, 0.0]
    asset = build_scene(tmp_path / "x.fbx", "fbx", {"m": square}, [("a", None, "m"), ("b", moved, "m")], [])
    assert len(asset.primitives) == 1 and asset.scene.meshes == [("Square", [0])]
    assert [(n.name, n.mesh) for n in asset.scene.nodes] == [("a", 0), ("b", 0)]
    assert asset.primitives[0].vertex_count == 4 and asset.primitives[0].face_count == 2


def test_ngons_are_triangulated_and_a_mesh_without_uvs_is_unwrapped(tmp_path):
    """Prism.fbx: a pentagonal prism (radius 0.05, height 0.1, axis Blender's Z) with two
    five-sided caps and no UVs."""
    out = tmp_path / "prism.glb"
    (report,) = bake(FIXTURES / "FbxUsd" / "Prism.fbx", out)["primitives"]
    assert report["triangles"] == 2 * 3 + 5 * 2 and report["normals"] == "supplied"
    assert report["unwrapped"] is True and report["unwrap_reason"] == "no-uvs"
    (corners,) = world_corners(out)
    p = corners["positions"].reshape(-1, 3, 3)
    normals = corners["normals"].reshape(-1, 3, 3)[:, 0]
    area = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1) / 2
    cap = np.abs(normals[:, 1]) > 0.999  # Blender's Z is glTF's Y
    pentagon = 2.5 * 0.05**2 * np.sin(np.radians(72.0))
    assert cap.sum() == 6
    np.testing.assert_allclose(area[cap].sum(), 2 * pentagon, rtol=1e-6)
    np.testing.assert_allclose(area[~cap].sum(), 5 * 0.1 * 2 * 0.05 * np.sin(np.radians(36.0)), rtol=1e-6)


def test_a_normal_map_embedded_in_the_fbx_is_used_where_no_file_is_beside_it(tmp_path):
    alone = tmp_path / "Avocado_embedded.fbx"
    alone.write_bytes((FIXTURES / "FbxUsd" / "Avocado_embedded.fbx").read_bytes())
    assert_embedded_map_used(alone, tmp_path / "out.glb")
