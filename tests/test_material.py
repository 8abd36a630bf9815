"""tangentbake.gltf.material: texture sources, UV sets, KHR_texture_transform and the sRGB
transfer, one implementation for every stage."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import FIXTURES

from tangentbake import ingest
from tangentbake.gltf.material import apply_uv_transform, linear_to_srgb, srgb_to_linear, texcoord, texture_sources, uv_transform

TTT = FIXTURES / "TextureTransformTest" / "TextureTransformTest.gltf"


def _quad(asset, mesh_name):
    primitive = next(p for p in asset.primitives if f"'{mesh_name}'" in p.name)
    return primitive.positions[:, :2], primitive.uvs


def _position_of_uv(positions, uvs, uv):
    """The quad is planar and its UVs affine in position: solve position = A uv + b."""
    design = np.concatenate([uvs, np.ones((len(uvs), 1))], axis=1)
    coefficients, *_ = np.linalg.lstsq(design, positions, rcond=None)
    return np.array([uv[0], uv[1], 1.0]) @ coefficients


def _uv_of_position(positions, uvs, position):
    design = np.concatenate([positions, np.ones((len(positions), 1))], axis=1)
    coefficients, *_ = np.linalg.lstsq(design, uvs, rcond=None)
    return np.array([position[0], position[1], 1.0]) @ coefficients


@pytest.mark.parametrize(
    "quad, correct, wrong",
    [
        ("Rotation", "Rotation - Correct", ["Rotation - Error", "Rotation - Not Supported"]),
        ("Scale", "Scale - Correct", ["Scale - Not Supported"]),
        ("All", "All - Correct", []),
    ],
)
def test_texture_transform_points_the_arrow_at_the_green_marker(quad, correct, wrong):
    """Khronos TextureTransformTest: without a transform the arrow's tip sits at the 'not
    supported' marker; with the quad's transform applied correctly it must land on the green
    one (and with the rotation reversed, on the red one)."""
    tree = json.loads(TTT.read_text())
    nodes = {n.get("name"): n for n in tree["nodes"]}
    material = next(m for m in tree["materials"] if m["name"] == quad)
    info = material["pbrMetallicRoughness"]["baseColorTexture"]
    positions, uvs = _quad(ingest.load(TTT), quad)
    # the tip's texture coordinate: where the untransformed arrow points (the marker used for
    # "not supported" by the Rotation quad, which shares the arrow texture and the UVs)
    tip = _uv_of_position(positions, uvs, nodes["Rotation - Not Supported"]["translation"])
    matrix = uv_transform(info)
    assert matrix is not None
    # the rendered tip is at the surface point whose transformed UV is the tip's texel
    landed = _position_of_uv(positions, uvs, np.linalg.solve(matrix, [tip[0], tip[1], 1.0])[:2])
    marker = np.array(nodes[correct]["translation"][:2])
    scale = nodes[correct]["scale"][0]
    assert np.linalg.norm(landed - marker) < 0.25 * scale
    for name in wrong:
        assert np.linalg.norm(landed - np.array(nodes[name]["translation"][:2])) > 2 * scale
    if quad == "Rotation":  # the other direction of rotation lands on the red marker
        r = -info["extensions"]["KHR_texture_transform"]["rotation"]
        reversed_info = {"extensions": {"KHR_texture_transform": {"rotation": r}}}
        back = _position_of_uv(positions, uvs, np.linalg.solve(uv_transform(reversed_info), [tip[0], tip[1], 1.0])[:2])
        assert np.linalg.norm(back - np.array(nodes["Rotation - Error"]["translation"][:2])) < 0.25 * scale


def test_transform_matrix_is_translation_rotation_scale():
    info = {"extensions": {"KHR_texture_transform": {"offset": [0.25, -0.5], "rotation": 0.5, "scale": [2.0, 3.0]}}}
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.3, 0.7]])
    c, s = np.cos(0.5), np.sin(0.5)
    scaled = uv * [2.0, 3.0]
    want = np.stack([c * scaled[:, 0] + s * scaled[:, 1], -s * scaled[:, 0] + c * scaled[:, 1]], axis=1) + [0.25, -0.5]
    np.testing.assert_allclose(apply_uv_transform(uv, uv_transform(info)), want, rtol=1e-15, atol=1e-15)
    assert uv_transform({}) is None and apply_uv_transform(uv, None) is uv
    assert uv_transform({"extensions": {"KHR_texture_transform": {"rotation": "x", "scale": [1, "y"]}}}) is not None
    assert uv_transform({"extensions": {"KHR_texture_transform": {"rotation": float("nan")}}}) is None


def test_texcoord_override_and_bad_values():
    assert texcoord({"texCoord": 1}) == 1
    assert texcoord({"texCoord": 1, "extensions": {"KHR_texture_transform": {"texCoord": 2}}}) == 2
    assert texcoord({"texCoord": -1}) == 0 and texcoord({"texCoord": 1.5}) == 0 and texcoord({"texCoord": True}) == 0
    assert texcoord(None) == 0


class _Tree:
    """Just what texture_sources reads of a document (the reader refuses the bad entries below
    on its own; this checks that the layer stays safe without it)."""

    def __init__(self, tree):
        self.tree = tree

    def list(self, name):
        return self.tree.get(name, [])


def test_texture_sources_core_first_then_extensions(tmp_path, monkeypatch):
    tree = {
        "asset": {"version": "2.0"},
        "images": [{"uri": "a.png"}, {"uri": "b.ktx2"}, {"uri": "c.webp"}],
        "textures": [
            {"source": 0, "extensions": {"KHR_texture_basisu": {"source": 1}, "EXT_texture_webp": {"source": 2}}},
            {"extensions": {"EXT_texture_webp": {"source": 2}}},
            {"source": 7},
            {"source": "0"},
        ],
    }
    document = _Tree(tree)
    # KTX2 decodes here (the ktx2 extra is in the test extra): its image first
    assert texture_sources(document, 0) == [
        (1, "image/ktx2", "KHR_texture_basisu"),
        (0, None, None),
        (2, "image/webp", "EXT_texture_webp"),
    ]
    import tangentbake.io.images

    monkeypatch.setattr(tangentbake.io.images, "ktx2_available", lambda: False)
    assert texture_sources(document, 0) == [
        (0, None, None),
        (1, "image/ktx2", "KHR_texture_basisu"),
        (2, "image/webp", "EXT_texture_webp"),
    ]
    assert texture_sources(document, 1) == [(2, "image/webp", "EXT_texture_webp")]
    assert texture_sources(document, 2) == [] and texture_sources(document, 3) == [] and texture_sources(document, 9) == []


def test_srgb_transfer_round_trips_and_matches_the_standard():
    c = np.linspace(0.0, 1.0, 1001)
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(c)), c, atol=1e-12)
    # IEC 61966-2-1 reference points
    np.testing.assert_allclose(
        srgb_to_linear(np.array([0.0, 0.04045, 0.5, 1.0])), [0.0, 0.04045 / 12.92, 0.21404114048223255, 1.0], rtol=1e-12
    )


def test_validate_maps_uvs_through_the_same_transform():
    from tangentbake.validate.run import _uv_transform

    info = {"extensions": {"KHR_texture_transform": {"offset": [0.1, 0.2], "rotation": 0.39269908169872414, "scale": [1.5, 0.5]}}}
    uv = np.random.default_rng(5).uniform(0, 1, (50, 2))
    np.testing.assert_array_equal(_uv_transform(info)(uv), apply_uv_transform(uv, uv_transform(info)))
    assert _uv_transform({}) is None
