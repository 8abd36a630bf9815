"""Morph targets get TANGENT deltas: the tangents of the morphed shape, baked with the same method
and the same seam splitting, minus the base tangents (xyz, as Blender's glTF exporter writes them)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from gltf_factory import morph_glb
from helpers import assert_valid_gltf

from tangentbake.bake.options import BakeOptions, TangentOptions
from tangentbake.bake.run import bake_file
from tangentbake.bench import generate
from tangentbake.gltf.document import read_accessor, read_document
from tangentbake.gltf.reader import read_gltf


def _strip():
    """A mirrored strip (its seam vertices must split) bent out of its plane, and two morphs:
    a rotation about x with its normals rotated too, and a bend with its own normals."""
    primitive, _ = generate.mirrored_strip(4)
    p = primitive.positions.copy()
    p[:, 2] = 0.2 * p[:, 0] ** 2
    normals = np.stack([-0.4 * p[:, 0], np.zeros(len(p)), np.ones(len(p))], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    angle = np.radians(30.0)
    rotation = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    rotated = (p, normals)
    rotated = (rotated[0] @ rotation.T, rotated[1] @ rotation.T)
    bent = p.copy()
    bent[:, 2] += 0.3 * p[:, 1] * p[:, 0]
    bent_normals = np.stack([-0.4 * p[:, 0] - 0.3 * p[:, 1], -0.3 * p[:, 0], np.ones(len(p))], axis=1)
    bent_normals /= np.linalg.norm(bent_normals, axis=1, keepdims=True)
    # float32, as the file stores them, so the independent bakes read the same numbers.
    p, normals = p.astype(np.float32).astype(np.float64), normals.astype(np.float32).astype(np.float64)
    shapes = [tuple(a.astype(np.float32).astype(np.float64) for a in s) for s in (rotated, (bent, bent_normals))]
    targets = [{"POSITION": s[0] - p, "NORMAL": s[1] - normals} for s in shapes]
    return p, normals, primitive.uvs, primitive.faces, shapes, targets


def _json(path) -> dict:
    data = path.read_bytes()
    return json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
def test_tangent_delta_is_the_bake_of_the_morphed_shape_minus_the_base(tmp_path, method):
    p, normals, uvs, faces, shapes, targets = _strip()
    source = morph_glb(tmp_path / "morph.glb", p, normals, uvs, faces, targets)
    out = tmp_path / "baked.glb"
    summary = bake_file(source, out, BakeOptions(tangents=TangentOptions(method=method)))
    assert_valid_gltf(out)
    assert summary["primitives"][0]["morph_tangents"] == 2
    assert summary["totals"]["split_vertices"] > 0  # the seam was split: targets follow the split
    document = read_document(out)
    primitive = document.json["meshes"][0]["primitives"][0]
    base = read_gltf(out).primitives[0]
    for k, shape in enumerate(shapes):
        target = primitive["targets"][k]
        assert set(target) == {"POSITION", "NORMAL", "TANGENT"}
        delta = read_accessor(document, target["TANGENT"])
        assert delta.shape == (base.vertex_count, 3)
        moved = read_accessor(document, target["POSITION"])
        # Independently: the morphed shape as a file of its own, baked the same way.
        alone = morph_glb(tmp_path / f"shape{k}.glb", shape[0], shape[1], uvs, faces)
        bake_file(alone, tmp_path / f"shape{k}_baked.glb", BakeOptions(tangents=TangentOptions(method=method)))
        reference = read_gltf(tmp_path / f"shape{k}_baked.glb").primitives[0]
        assert np.array_equal(reference.faces, base.faces)  # the same split
        assert np.allclose(base.positions + moved, reference.positions, atol=1e-6)
        assert np.abs(base.tangents[:, :3] + delta - reference.tangents[:, :3]).max() < 1e-6
        assert np.array_equal(np.sign(base.tangents[:, 3]), np.sign(reference.tangents[:, 3]))
    # The rotation's tangents are the base's rotated: the delta is not trivially zero.
    assert np.abs(read_accessor(document, primitive["targets"][0]["TANGENT"])).max() > 0.1


def test_targets_without_normals_and_the_switch(tmp_path):
    p, normals, uvs, faces, _, targets = _strip()
    only_positions = [{"POSITION": targets[1]["POSITION"]}, targets[0]]
    source = morph_glb(tmp_path / "morph.glb", p, normals, uvs, faces, only_positions)
    out = tmp_path / "baked.glb"
    summary = bake_file(source, out, BakeOptions())
    assert_valid_gltf(out)
    assert summary["primitives"][0]["morph_tangents"] == 1
    tree = _json(out)
    targets_out = tree["meshes"][0]["primitives"][0]["targets"]
    assert "TANGENT" not in targets_out[0] and "TANGENT" in targets_out[1]
    count = tree["accessors"][tree["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]["count"]
    assert all(tree["accessors"][i]["count"] == count for t in targets_out for i in t.values())
    off = tmp_path / "off.glb"
    summary = bake_file(source, off, BakeOptions(morph_tangents=False))
    assert_valid_gltf(off)
    assert summary["primitives"][0]["morph_tangents"] == 0
    assert all("TANGENT" not in t for t in _json(off)["meshes"][0]["primitives"][0]["targets"])


@pytest.mark.parametrize("compress", ["draco", "meshopt"])
def test_morph_tangents_with_compression(tmp_path, compress):
    p, normals, uvs, faces, _, targets = _strip()
    source = morph_glb(tmp_path / "morph.glb", p, normals, uvs, faces, targets)
    plain, packed = tmp_path / "plain.glb", tmp_path / "packed.glb"
    bake_file(source, plain, BakeOptions())
    bake_file(source, packed, BakeOptions(compress=compress))
    assert_valid_gltf(packed)
    a, b = read_document(plain), read_document(packed)
    for k in range(2):
        ta = a.json["meshes"][0]["primitives"][0]["targets"][k]["TANGENT"]
        tb = b.json["meshes"][0]["primitives"][0]["targets"][k]["TANGENT"]
        # Draco keeps the vertex order of a primitive with morph targets (they stay plain).
        assert np.array_equal(read_accessor(a, ta), read_accessor(b, tb))


@pytest.mark.parametrize("kind", ["draco", "meshopt"])
def test_compressed_input_with_morph_targets(tmp_path, kind):
    """glTF-Transform's Draco/meshopt copy of a morphing mesh (quantized targets for meshopt)."""
    from helpers import gltf_transform

    p, normals, uvs, faces, _, targets = _strip()
    source = morph_glb(tmp_path / "morph.glb", p, normals, uvs, faces, targets)
    packed = tmp_path / f"{kind}.glb"
    gltf_transform(kind, source, packed)
    for compress in ("keep", "none"):
        out = tmp_path / f"{compress}.glb"
        summary = bake_file(packed, out, BakeOptions(compress=compress))
        assert_valid_gltf(out)
        assert summary["primitives"][0]["morph_tangents"] == 2
        document = read_document(out)
        primitive = document.json["meshes"][0]["primitives"][0]
        count = document.json["accessors"][primitive["attributes"]["POSITION"]]["count"]
        for target in primitive["targets"]:
            assert read_accessor(document, target["TANGENT"]).shape == (count, 3)


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
def test_a_uv_delta_is_part_of_the_morphed_shape(tmp_path, method):
    """A target that also moves TEXCOORD_0 (a shear of v along u, which keeps each side's
    handedness and turns the tangent, the direction of increasing u): its tangents are those of the shape with the moved UVs, and a target that moves
    only the UVs gets a delta too."""
    p, normals, uvs, faces, shapes, _ = _strip()
    sheared = (uvs + np.stack([np.zeros(len(uvs)), 0.3 * uvs[:, 0]], axis=1)).astype(np.float32).astype(np.float64)
    uvs = uvs.astype(np.float32).astype(np.float64)
    targets = [
        {"POSITION": shapes[1][0] - p, "NORMAL": shapes[1][1] - normals, "TEXCOORD_0": sheared - uvs},
        {"POSITION": np.zeros_like(p), "NORMAL": np.zeros_like(normals), "TEXCOORD_0": sheared - uvs},
    ]
    source = morph_glb(tmp_path / "morph.glb", p, normals, uvs, faces, targets)
    out = tmp_path / "baked.glb"
    summary = bake_file(source, out, BakeOptions(tangents=TangentOptions(method=method)))
    assert_valid_gltf(out)
    assert summary["primitives"][0]["morph_tangents"] == 2
    document = read_document(out)
    primitive = document.json["meshes"][0]["primitives"][0]
    base = read_gltf(out).primitives[0]
    for k, shape in enumerate([(shapes[1][0], shapes[1][1]), (p, normals)]):
        target = primitive["targets"][k]
        assert set(target) == {"POSITION", "NORMAL", "TEXCOORD_0", "TANGENT"}
        delta = read_accessor(document, target["TANGENT"])
        alone = morph_glb(tmp_path / f"shape{k}.glb", shape[0], shape[1], sheared, faces)
        bake_file(alone, tmp_path / f"shape{k}_baked.glb", BakeOptions(tangents=TangentOptions(method=method)))
        reference = read_gltf(tmp_path / f"shape{k}_baked.glb").primitives[0]
        assert np.array_equal(reference.faces, base.faces)
        assert np.abs(base.tangents[:, :3] + delta - reference.tangents[:, :3]).max() < 1e-6
        assert np.abs(delta).max() > 0.05  # the shear turns the tangents: not trivially zero
