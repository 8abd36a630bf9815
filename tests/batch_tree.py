"""Build asset trees for the batch tests: analytic meshes as OBJ/PLY/GLB, fixtures, broken files.

The writers here are deliberately small and independent of tangentbake's writer, so the code
under test never produces its own input.
"""

from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
from helpers import FIXTURES

from tangentbake.bench import generate

# Fixtures that bake in milliseconds (the Stanford bunny needs a 20 s unwrap: left out).
FAST_FIXTURES = {
    "Avocado": "Avocado.gltf",
    "BoxWithSpaces": "Box With Spaces.gltf",
    "Cube": "Cube.gltf",
    "NormalTangentTest": "NormalTangentTest.glb",
    "AnisotropyRotationTest": "AnisotropyRotationTest.glb",
    "Spot": "spot_triangulated.obj",
}


def _mesh(index: int, detail: int = 1):
    """A small analytic mesh, different for every index (so every file has its own bytes).

    detail multiplies the resolution in both directions (detail² as many triangles): 1 gives
    20-150 triangles, for tests; the benchmark also measures larger ones.
    """
    kind = index % 5
    k = index // 5
    d = detail
    if kind == 0:
        primitive, _ = generate.uv_sphere((6 + k % 7) * d, (4 + k % 5) * d, radius=1.0 + 0.01 * k)
    elif kind == 1:
        primitive, _ = generate.torus((6 + k % 6) * d, (4 + k % 4) * d, R=1.0 + 0.01 * k)
    elif kind == 2:
        primitive, _ = generate.plane((2 + k % 5) * d, (2 + k % 4) * d, size=1.0 + 0.01 * k)
    elif kind == 3:
        primitive, _ = generate.cylinder((6 + k % 5) * d, (2 + k % 3) * d, radius=1.0 + 0.01 * k)
    else:
        primitive, _ = generate.mirrored_strip((2 + k % 4) * d)
        primitive = primitive.with_(positions=primitive.positions * (1.0 + 0.01 * k))
    return primitive


def write_obj(path: Path, primitive, *, normals: bool = True, uvs: bool = True) -> None:
    p = primitive.positions
    lines = [f"# generated test mesh {path.name}"]
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in p]
    if uvs:
        # OBJ's v grows upward; the model stores glTF's (v down).
        lines += [f"vt {u:.9g} {1.0 - v:.9g}" for u, v in primitive.uvs]
    if normals:
        lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in primitive.normals]
    f = primitive.faces + 1
    if uvs and normals:
        lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in f]
    elif uvs:
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f]
    elif normals:
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in f]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def write_ply(path: Path, primitive) -> None:
    """Binary little-endian PLY with normals and (s, t) texture coordinates (v up)."""
    n, m = primitive.vertex_count, primitive.face_count
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {n}\n"
        + "".join(f"property float {name}\n" for name in ("x", "y", "z", "nx", "ny", "nz", "s", "t"))
        + f"element face {m}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    uv = primitive.uvs.copy()
    uv[:, 1] = 1.0 - uv[:, 1]
    vertices = np.hstack([primitive.positions, primitive.normals, uv]).astype("<f4")
    faces = np.zeros(m, dtype=[("count", "u1"), ("index", "<i4", (3,))])
    faces["count"] = 3
    faces["index"] = primitive.faces
    path.write_bytes(header.encode("ascii") + vertices.tobytes() + faces.tobytes())


def gltf_tree(primitive, binary_length: int, uri: str | None = None) -> tuple[dict, bytes]:
    """A minimal glTF JSON + binary buffer for one primitive (POSITION, NORMAL, TEXCOORD_0, indices)."""
    positions = primitive.positions.astype("<f4")
    normals = primitive.normals.astype("<f4")
    uvs = primitive.uvs.astype("<f4")
    indices = primitive.faces.astype("<u2" if primitive.vertex_count < 65535 else "<u4").ravel()
    blobs = [positions.tobytes(), normals.tobytes(), uvs.tobytes(), indices.tobytes()]
    views, offset, data = [], 0, b""
    for i, blob in enumerate(blobs):
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(blob), "target": 34963 if i == 3 else 34962})
        padded = blob + b"\0" * ((-len(blob)) % 4)
        data += padded
        offset += len(padded)
    n = primitive.vertex_count
    accessors = [
        {
            "bufferView": 0,
            "componentType": 5126,
            "count": n,
            "type": "VEC3",
            "min": positions.min(axis=0).tolist(),
            "max": positions.max(axis=0).tolist(),
        },
        {"bufferView": 1, "componentType": 5126, "count": n, "type": "VEC3"},
        {"bufferView": 2, "componentType": 5126, "count": n, "type": "VEC2"},
        {
            "bufferView": 3,
            "componentType": 5123 if indices.dtype == np.dtype("<u2") else 5125,
            "count": int(indices.size),
            "type": "SCALAR",
        },
    ]
    buffer = {"byteLength": len(data)}
    if uri is not None:
        buffer["uri"] = uri
    tree = {
        "asset": {"version": "2.0", "generator": "tangentbake tests"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "indices": 3}]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [buffer],
    }
    return tree, data


def glb_bytes(tree: dict, data: bytes) -> bytes:
    text = json.dumps(tree, separators=(",", ":")).encode("utf-8")
    text += b" " * ((-len(text)) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    if data:
        chunks += struct.pack("<II", len(data), 0x004E4942) + data
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks


def write_glb(path: Path, primitive) -> None:
    tree, data = gltf_tree(primitive, 0)
    path.write_bytes(glb_bytes(tree, data))


def write_good(path: Path, index: int, detail: int = 1) -> None:
    """One good generated asset; the format follows the file extension."""
    primitive = _mesh(index, detail)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".obj":
        # Every 7th OBJ has no normals (computed), every 97th no UVs (unwrapped with xatlas).
        write_obj(path, primitive, normals=index % 7 != 0, uvs=index % 97 != 0)
    elif path.suffix == ".ply":
        write_ply(path, primitive)
    else:
        write_glb(path, primitive)


def write_bad(root: Path) -> dict[str, str]:
    """20 corrupt or unsupported files; returns {relative path: expected error code}."""
    good = _mesh(3)
    tree, data = gltf_tree(good, 0)
    glb = glb_bytes(tree, data)
    files: dict[str, bytes | str] = {
        "broken/truncated_a.glb": glb[: len(glb) // 2],
        "broken/truncated_b.glb": glb[:30],
        "broken/deep/truncated_c.glb": glb[:-8],
        "broken/not_a_glb.glb": b"this is not a binary glTF at all\n",
        "broken/garbage.obj": bytes(range(256)) * 8,
        "broken/empty.obj": b"",
        "broken/empty_ply.ply": b"",
        "broken/empty_stl.stl": b"",
        "broken/bad_json.gltf": b'{"asset": {"version": "2.0"}, "meshes": [',
        "broken/missing_bin.gltf": json.dumps({**tree, "buffers": [{"byteLength": len(data), "uri": "nowhere.bin"}]}),
        "broken/draco.gltf": json.dumps(
            {**tree, "extensionsRequired": ["KHR_draco_mesh_compression"], "extensionsUsed": ["KHR_draco_mesh_compression"]}
        ),
        "broken/gltf_1.gltf": json.dumps({"asset": {"version": "1.0"}}),
        "broken/points_only.glb": glb_bytes(
            {**tree, "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "mode": 0}]}]}, data
        ),
        "broken/no_faces.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\n",
        "broken/ply_lies.ply": "ply\nformat ascii 1.0\nelement vertex 1000\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n",
        "broken/garbage_off.off": b"OFF\nnot numbers here\n",
        "broken/truncated.stl": b"\0" * 80 + struct.pack("<I", 500) + b"\0" * 100,
        "broken/outside_uri.gltf": json.dumps({**tree, "buffers": [{"byteLength": len(data), "uri": "../../../etc/passwd"}]}),
        "broken/bad_accessor.glb": glb_bytes(
            {**tree, "accessors": [{**tree["accessors"][0], "count": 10**6}] + tree["accessors"][1:]}, data
        ),
        "broken/bad_index.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 9/1\n",
    }
    for relative, content in files.items():
        path = root / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, str):
            path.write_text(content)
        else:
            path.write_bytes(content)
    return {relative: "input" for relative in files}


def copy_fixtures(root: Path, folder: str) -> list[str]:
    """Copy the fast fixtures (with their .bin and textures) under root/folder; returns the inputs."""
    inputs = []
    for name, main in FAST_FIXTURES.items():
        destination = root / folder / name
        shutil.copytree(FIXTURES / name, destination, ignore=shutil.ignore_patterns("*.md"))
        inputs.append(f"{folder}/{name}/{main}")
    return inputs


def make_tree(root: Path, n_generated: int, fixture_copies: int = 1, bad: bool = True, detail: int = 1) -> dict:
    """A nested tree: generated meshes in folders up to three deep, fixture copies, broken files.

    Returns {"good": [relative inputs], "bad": {relative: code}}.
    """
    good = []
    for copy in range(fixture_copies):
        good += copy_fixtures(root, f"fixtures{copy}")
    extensions = (".obj", ".ply", ".glb")
    for index in range(n_generated):
        folder = f"set{index % 4}/group{index % 10}" + (f"/deep{index % 3}" if index % 2 else "")
        relative = f"{folder}/asset{index:04d}{extensions[index % 3]}"
        write_good(root / relative, index, detail)
        good.append(relative)
    return {"good": sorted(good), "bad": write_bad(root) if bad else {}}
