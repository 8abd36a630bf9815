"""The glTF writer keeps everything in the asset and re-indexes every attribute after splits."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from gltf_factory import kitchen_sink
from helpers import FIXTURES, assert_valid_gltf

from tangentbake.gltf.document import read_accessor, read_document
from tangentbake.gltf.reader import read_gltf
from tangentbake.gltf.writer import write_asset
from tangentbake.tangents import bake_tangents


def _bake_all(path, out):
    asset = read_gltf(path)
    baked = [
        bake_tangents(p.with_(normals=p.normals / np.linalg.norm(p.normals, axis=1, keepdims=True))) for p in asset.primitives
    ]
    files = write_asset(asset, baked, out, [{"tangents": True}] * len(baked))
    return asset, baked, files


def _attributes(document, mesh=0, primitive=0):
    entry = document.json["meshes"][mesh]["primitives"][primitive]
    values = {k: read_accessor(document, i, normalize=False) for k, i in entry["attributes"].items()}
    targets = [{k: read_accessor(document, i, normalize=False) for k, i in t.items()} for t in entry.get("targets", [])]
    return values, targets, read_accessor(document, entry["indices"]) if "indices" in entry else None


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_split_primitive_carries_every_attribute_and_target(tmp_path, suffix):
    source = kitchen_sink(tmp_path / "in")
    out = tmp_path / "out" / f"sink{suffix}"
    out.parent.mkdir()
    asset, baked, files = _bake_all(source, out)
    assert baked[0].stats.split_vertices == 2
    assert_valid_gltf(out)

    before = read_document(source)
    after = read_document(out)
    old, old_targets, _ = _attributes(before)
    new, new_targets, new_indices = _attributes(after)
    order = baked[0].source_vertex
    assert set(new) == set(old) | {"TANGENT"}
    for semantic, values in old.items():
        np.testing.assert_array_equal(new[semantic], values[order], err_msg=semantic)
        # Same encoding: the normalized ushort UVs stay normalized ushort, and so on.
        old_accessor = before.json["accessors"][before.json["meshes"][0]["primitives"][0]["attributes"][semantic]]
        new_accessor = after.json["accessors"][after.json["meshes"][0]["primitives"][0]["attributes"][semantic]]
        for key in ("componentType", "type", "normalized"):
            assert new_accessor.get(key) == old_accessor.get(key), (semantic, key)
    np.testing.assert_array_equal(new_targets[0]["POSITION"], old_targets[0]["POSITION"][order])
    np.testing.assert_array_equal(new_indices.reshape(-1, 3), baked[0].faces)
    np.testing.assert_array_equal(new["TANGENT"], baked[0].tangents.astype(np.float32))


def _without(tree, *keys):
    tree = copy.deepcopy(tree)
    for key in keys:
        tree.pop(key, None)
    return tree


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_everything_but_geometry_survives_unchanged(tmp_path, suffix):
    source = kitchen_sink(tmp_path / "in")
    out = tmp_path / "out" / f"sink{suffix}"
    out.parent.mkdir()
    _bake_all(source, out)
    before = json.loads(source.read_text())
    after = read_document(out).json
    geometry = ("accessors", "bufferViews", "buffers", "meshes", "images", "skins", "animations")
    assert _without(after, *geometry) == _without(before, *geometry)

    # Meshes, skins and animations differ only in accessor numbers.
    def strip(m):
        return {k: v for k, v in m.items() if k not in ("attributes", "indices", "targets")}

    assert [strip(p) for p in after["meshes"][0]["primitives"]] == [strip(p) for p in before["meshes"][0]["primitives"]]
    assert after["meshes"][0]["weights"] == before["meshes"][0]["weights"]
    assert after["animations"][0]["channels"] == before["animations"][0]["channels"]
    document = read_document(out)
    for old, new in [
        (before["skins"][0]["inverseBindMatrices"], after["skins"][0]["inverseBindMatrices"]),
        (before["animations"][0]["samplers"][0]["output"], after["animations"][0]["samplers"][0]["output"]),
    ]:
        np.testing.assert_array_equal(read_accessor(document, new), read_accessor(read_document(source), old))
    if suffix == ".glb":
        image = after["images"][0]
        assert image["mimeType"] == "image/png" and "uri" not in image
    else:
        assert after["images"] == before["images"]
        assert (out.parent / "flat normal.png").read_bytes() == (source.parent / "flat normal.png").read_bytes()
    # No accessor or view is left without a user.
    assert len(after["accessors"]) == len(before["accessors"]) + 1


@pytest.mark.parametrize(
    "path",
    [
        "NormalTangentTest/NormalTangentTest.glb",
        "AnisotropyRotationTest/AnisotropyRotationTest.glb",
        "Avocado/Avocado.gltf",
        "BoxWithSpaces/Box With Spaces.gltf",
        "Cube/Cube.gltf",
    ],
)
def test_fixture_outputs_pass_the_validator(tmp_path, path):
    outputs = []
    for suffix in (".glb", ".gltf"):
        out = tmp_path / suffix[1:] / f"out{suffix}"
        out.parent.mkdir()
        _bake_all(FIXTURES / path, out)
        outputs.append(out)
    assert_valid_gltf(*outputs)
