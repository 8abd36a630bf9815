"""Checks shared by the FBX and USD ingest tests: bake through the command line, read the output
back per corner in world space, and match corners between two bakes of the same model.

The FBX and USD fixtures were exported by Blender from the glTF fixtures
(tests/tools/make_fbx_usd_fixtures.py), so the glTF original is the independent reference: the
same triangles, placed in the world by different node transforms, in another vertex order.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner
from helpers import ROOT, angle_degrees, assert_valid_gltf
from scipy.spatial import cKDTree

from tangentbake.cli import main
from tangentbake.gltf.reader import read_gltf
from tangentbake.ingest import load

FIXTURES = ROOT / "fixtures"
AVOCADO_GLTF = FIXTURES / "Avocado" / "Avocado.gltf"
CUBE_GLTF = FIXTURES / "Cube" / "Cube.gltf"


def run(*args, env=None):
    return CliRunner().invoke(main, ["bake", *map(str, args)], catch_exceptions=False, env=env)


def bake(source, out: Path, *args, env=None) -> dict:
    """`bake SOURCE -o OUT --json -q ARGS`: exit 0, stdout nothing but the JSON summary, the
    output valid for the Khronos validator; returns the summary."""
    result = run(source, "-o", out, "--json", "-q", *args, env=env)
    assert result.exit_code == 0, result.stderr
    assert result.stderr == ""
    summary = json.loads(result.stdout)
    assert_valid_gltf(out)
    return summary


def assert_embedded_map_used(source, out: Path) -> None:
    """A bake of ``source`` (whose normal map is only inside the file) loses nothing and writes
    exactly the fixture's Avocado_normal.png into the GLB ``out`` as the material's normal map."""
    from tangentbake.gltf.document import buffer_view_bytes

    png = (ROOT / "fixtures" / "FbxUsd" / "Avocado_normal.png").read_bytes()
    summary = bake(source, out)
    assert "lost" not in summary["primitives"][0]
    document = read_gltf(out).gltf
    (image,) = document.json["images"]
    assert buffer_view_bytes(document, image["bufferView"]) == png
    assert document.json["materials"][0]["normalTexture"] == {"index": 0}


def assert_fails(tmp_path, source, problem_start: str):
    """`bake SOURCE` exits 2 with one line naming SOURCE and starting with PROBLEM_START; no
    output, nothing on stdout."""
    out = tmp_path / "out" / "model.glb"
    out.parent.mkdir(exist_ok=True)
    result = run(source, "-o", out)
    prefix = f"tangentbake: error: {source}: {problem_start}"
    assert result.exit_code == 2, result.stderr
    assert result.stderr.startswith(prefix) and result.stderr.count("\n") == 1, result.stderr
    assert result.stdout == ""
    assert list(out.parent.iterdir()) == []


def _quaternion(x, y, z, w) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def node_matrix(node: dict) -> np.ndarray:
    """A glTF node's local 4x4 matrix (column vectors), from ``matrix`` or TRS."""
    if "matrix" in node:
        return np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    matrix = np.eye(4)
    matrix[:3, :3] = _quaternion(*node.get("rotation", [0, 0, 0, 1])) * np.array(node.get("scale", [1, 1, 1]))
    matrix[:3, 3] = node.get("translation", [0, 0, 0])
    return matrix


def mesh_worlds(tree: dict) -> dict[int, list[np.ndarray]]:
    """Every mesh's world matrices (one per node that draws it)."""
    worlds: dict[int, list[np.ndarray]] = {}

    def walk(index, parent):
        node = tree["nodes"][index]
        world = parent @ node_matrix(node)
        if "mesh" in node:
            worlds.setdefault(node["mesh"], []).append(world)
        for child in node.get("children", []):
            walk(child, world)

    for index in tree["scenes"][tree.get("scene", 0)]["nodes"]:
        walk(index, np.eye(4))
    return worlds


def world_corners(path) -> list[dict]:
    """Per primitive drawn by a node: per-corner world positions, unit normals, UVs, unit
    tangents and w (flipped where the node mirrors), and the primitive's name."""
    asset = read_gltf(path)
    worlds = mesh_worlds(asset.gltf.json)
    result = []
    for primitive in asset.primitives:
        for world in worlds[primitive.key[0]]:
            corners = primitive.faces.reshape(-1)
            linear = world[:3, :3]
            normals = primitive.normals[corners] @ np.linalg.inv(linear)
            tangents = primitive.tangents[corners, :3] @ linear.T
            result.append(
                {
                    "name": primitive.name,
                    "positions": primitive.positions[corners] @ linear.T + world[:3, 3],
                    "normals": normals / np.linalg.norm(normals, axis=1, keepdims=True),
                    "uvs": primitive.uvs[corners],
                    "tangents": tangents / np.linalg.norm(tangents, axis=1, keepdims=True),
                    "w": primitive.tangents[corners, 3] * np.sign(np.linalg.det(linear)),
                }
            )
    return result


def match_corners(a: dict, b: dict) -> tuple[np.ndarray, np.ndarray]:
    """For each corner of ``a`` the corner of ``b`` nearest in position, normal and UV, its
    triangle's other two positions included (a vertex that MikkTSpace splits between triangles of
    both UV orientations has several corners with one position, normal and UV). Positions count
    relative to the model's size. Returns (distance, index into b)."""
    scale = float(np.ptp(b["positions"], axis=0).max())

    def keys(x):
        positions = x["positions"].reshape(-1, 3, 3) / scale
        normals, uvs = x["normals"].reshape(-1, 3, 3), x["uvs"].reshape(-1, 3, 2)
        rows = [
            np.hstack([positions[:, r], normals[:, r], uvs[:, r], positions[:, (r + 1) % 3], positions[:, (r + 2) % 3]])
            for r in range(3)
        ]
        return np.stack(rows, axis=1).reshape(-1, rows[0].shape[1])

    distance, index = cKDTree(keys(b)).query(keys(a))
    return distance, index


def assert_same_tangents(baked: dict, reference: dict, p99_degrees: float = 0.01, max_degrees: float = 0.1) -> dict:
    """Every corner of ``baked`` has one corner of ``reference`` (a bijection, keys within 2e-3:
    Blender's importer moves one Avocado normal by 8e-4) whose tangent is within the tolerances
    and whose w is equal. Returns the measured numbers."""
    assert len(baked["positions"]) == len(reference["positions"])
    distance, index = match_corners(baked, reference)
    assert distance.max() < 2e-3
    assert len(np.unique(index)) == len(index)
    angles = angle_degrees(baked["tangents"], reference["tangents"][index])
    measured = {"p99": float(np.percentile(angles, 99)), "max": float(angles.max())}
    assert measured["p99"] <= p99_degrees and measured["max"] <= max_degrees, measured
    np.testing.assert_array_equal(baked["w"], reference["w"][index])
    return measured


def assert_avocado_scene(source, out) -> None:
    """AvocadoScene: a quad cube (0.04 wide, two materials on alternate faces) at (0.1, 0, 0)
    turned 0.5 rad about Blender's Z, and as its child Avocado 0.08 up with a second UV set
    (u and v swapped) -- as tests/tools/make_fbx_usd_fixtures.py built it."""
    summary = bake(source, out)
    tree = read_gltf(out).gltf.json
    assert [m["name"] for m in tree["meshes"]] == ["QuadCube", "Avocado"]
    cube, avocado = tree["meshes"]
    assert [tree["materials"][p["material"]]["name"] for p in cube["primitives"]] == ["Red", "Blue"]
    assert [p["triangles"] for p in summary["primitives"][:2]] == [6, 6]  # 3 quads each
    assert set(avocado["primitives"][0]["attributes"]) == {"POSITION", "NORMAL", "TANGENT", "TEXCOORD_0", "TEXCOORD_1"}
    material = tree["materials"][avocado["primitives"][0]["material"]]
    image = tree["images"][tree["textures"][material["normalTexture"]["index"]]["source"]]
    view = tree["bufferViews"][image["bufferView"]]
    assert image["mimeType"] == "image/png" and view["byteLength"] == (FIXTURES / "FbxUsd" / "Avocado_normal.png").stat().st_size

    worlds = mesh_worlds(tree)
    blender_to_gltf = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
    turn = np.eye(4)
    turn[:2, :2] = [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]]
    turn[:3, 3] = [0.1, 0.0, 0.0]
    up = np.eye(4)
    up[2, 3] = 0.08
    # the cube's corners are (+-0.02, +-0.02, +-0.02) in Blender, then turned and moved
    expected_cube = (
        blender_to_gltf @ turn @ np.array([[x, y, z, 1] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02)]).T
    )
    for primitive in read_gltf(out).primitives[:2]:
        world = (worlds[0][0] @ np.column_stack([primitive.positions, np.ones(primitive.vertex_count)]).T).T[:, :3]
        distance = np.abs(world[:, None, :] - expected_cube.T[None, :, :3]).max(axis=2).min(axis=1)
        assert distance.max() < 1e-7
    # Avocado: its glTF node (180 degrees about Y), under the cube's transform and the lift
    original = read_gltf(AVOCADO_GLTF)
    local = np.eye(4)
    local[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    expected = blender_to_gltf @ turn @ up @ np.linalg.inv(blender_to_gltf) @ local
    baked = read_gltf(out).primitives[2]
    got = baked.positions[baked.faces.reshape(-1)] @ worlds[1][0][:3, :3].T + worlds[1][0][:3, 3]
    want = original.primitives[0].positions[original.primitives[0].faces.reshape(-1)] @ expected[:3, :3].T + expected[:3, 3]
    np.testing.assert_allclose(got, want, atol=1e-8)
    # TEXCOORD_1 is TEXCOORD_0 with u and v swapped (in Blender's v-up convention)
    asset = load(source)
    uv0, uv1 = asset.primitives[2].uvs, asset.scene.attributes[2]["TEXCOORD_1"]
    np.testing.assert_allclose(uv1, np.column_stack([1.0 - uv0[:, 1], 1.0 - uv0[:, 0]]), atol=1e-6)
