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


# --------------------------------------------------------------------------- the typed view


def _quad_gltf(tmp_path, material: dict):
    """The fixture quad (TEXCOORD_0 and a TEXCOORD_1 copy) with ``material`` as its material 0."""
    import normalmap_fixtures as F

    positions = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    uvs = positions[:, :2].copy()
    image = F.write_image(tmp_path / "normal.png", F.encode(F.normals_from_height(F.bumps(64, count=4))))
    path = F.write_gltf(tmp_path, "quad", positions, uvs, [[0, 1, 2], [0, 2, 3]], image)
    tree = json.loads(path.read_text())
    attributes = tree["meshes"][0]["primitives"][0]["attributes"]
    attributes["TEXCOORD_1"] = attributes["TEXCOORD_0"]
    tree["materials"] = [material]
    tree["extensionsUsed"] = ["KHR_texture_transform", "KHR_materials_clearcoat", "KHR_materials_anisotropy"]
    path.write_text(json.dumps(tree))
    return path


def _conflicts(path):
    from tangentbake.validate.run import validate_file

    report = validate_file(path)
    assert not report.input_errors
    return [f for f in report.findings if f.code == "TEXCOORD_SET_CONFLICT"]


def test_texcoord_set_conflict_reads_each_slot_through_the_texture_transform(tmp_path):
    # the clearcoat normal map's texCoord 1 is overridden back to 0 by its transform, the
    # anisotropy texture's texCoord 0 moved to 1 by its own: only the anisotropy texture conflicts
    to = lambda n: {"KHR_texture_transform": {"texCoord": n}}  # noqa: E731
    material = {
        "normalTexture": {"index": 0},
        "extensions": {
            "KHR_materials_clearcoat": {"clearcoatNormalTexture": {"index": 0, "texCoord": 1, "extensions": to(0)}},
            "KHR_materials_anisotropy": {"anisotropyTexture": {"index": 0, "texCoord": 0, "extensions": to(1)}},
        },
    }
    found = _conflicts(_quad_gltf(tmp_path, material))
    assert [f.message for f in found] == [
        "KHR_materials_anisotropy.anisotropyTexture samples TEXCOORD_1 but normalTexture samples TEXCOORD_0; "
        "one TANGENT can follow only one of them"
    ]
    # the normal map moved to set 1 by its transform: now the clearcoat one (set 0) conflicts
    material["normalTexture"] = {"index": 0, "extensions": to(1)}
    found = _conflicts(_quad_gltf(tmp_path, material))
    assert [f.message.split(" samples ")[0] for f in found] == ["KHR_materials_clearcoat.clearcoatNormalTexture"]
    assert "TEXCOORD_0 but normalTexture samples TEXCOORD_1" in found[0].message


def test_slots_and_material_lookup():
    from tangentbake.gltf import material as view

    tree = {
        "materials": [
            {
                "normalTexture": {"index": 0},
                "pbrMetallicRoughness": {"baseColorTexture": {"index": 1}},
                "extensions": {"KHR_materials_clearcoat": {"clearcoatNormalTexture": {"index": 2}}},
            },
            "not a material",
        ],
        "textures": [{"source": 0, "sampler": 0}, {"source": 0, "sampler": 5}, {"source": 0}],
        "samplers": [{"wrapS": 33071}],
        "images": [{"uri": "a.png"}],
    }
    document = _Tree(tree)
    material = view.material_of(document, {"material": 0})
    assert material is tree["materials"][0]
    assert view.material_of(document, {"material": 1}) is None and view.material_of(document, {"material": 2}) is None
    assert view.material_of(document, {"material": True}) is None and view.material_of(document, {}) is None
    assert view.texture_info(material, view.NORMAL_SLOT) == {"index": 0}
    assert view.texture_info(material, "pbrMetallicRoughness.baseColorTexture") == {"index": 1}
    assert view.texture_info(material, view.CLEARCOAT_NORMAL_SLOT) == {"index": 2}
    assert view.texture_info(material, view.ANISOTROPY_SLOT) is None and view.texture_info(None, view.NORMAL_SLOT) is None
    assert view.sampler_of(document, view.texture_of(document, 0)) == (0, {"wrapS": 33071})
    assert view.sampler_of(document, view.texture_of(document, 1)) == (None, None)
    assert view.normal_map_images(document) == [0]


def test_image_source_bytes_path_and_mime(tmp_path):
    """bufferView, data URI or file inside the folder; the MIME type from the bytes, the declared
    one only where the bytes say nothing."""
    import base64

    from tangentbake.gltf.document import read_document
    from tangentbake.gltf.material import image_source

    png = (FIXTURES / "TextureTransformTest" / "UV.png").read_bytes()
    (tmp_path / "map.png").write_bytes(png)
    (tmp_path / "odd.bin").write_bytes(b"neither")
    data_uri = "data:image/png;base64," + base64.b64encode(png).decode()
    tree = {
        "asset": {"version": "2.0"},
        "images": [
            {"uri": "map.png", "mimeType": "image/jpeg"},
            {"uri": data_uri, "name": "inline"},
            {"uri": "odd.bin", "mimeType": "image/webp"},
            {"uri": "data:image/avif;base64,AAAA"},
        ],
    }
    path = tmp_path / "a.gltf"
    path.write_text(json.dumps(tree))
    document = read_document(path)
    file_image = image_source(document, 0)
    assert file_image.kind == "file" and file_image.path == (tmp_path / "map.png").resolve() and file_image.data is None
    assert file_image.mime() == "image/png"  # the bytes win over the declared image/jpeg
    assert file_image.read(document) == png
    inline = image_source(document, 1)
    assert (inline.kind, inline.name, inline.data, inline.mime()) == ("data", "inline", png, "image/png")
    assert image_source(document, 2).mime() == "image/webp"  # the bytes say nothing: the declared type
    assert image_source(document, 3).mime() == "image/avif"  # a data URI's media type is its declaration
    with pytest.raises(Exception, match=r"images\[4\] does not exist"):
        image_source(document, 4)


def test_image_source_takes_a_glb_buffer_view():
    from tangentbake.gltf.material import image_count, image_source, normal_map_images

    asset = ingest.load(FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb")
    document = asset.gltf
    assert normal_map_images(document) == [2] and image_count(document) == 3
    source = image_source(document, 2)
    assert (source.kind, source.view, source.path, source.mime()) == ("view", 5, None, "image/png")
    assert source.data[:8] == b"\x89PNG\r\n\x1a\n" and source.read(document) is source.data


def test_dependencies_follow_the_uri_rule():
    from tangentbake.gltf.material import dependencies, external_uris

    tree = {
        "buffers": [{"uri": "geo%20metry.bin"}, {"uri": "data:application/octet-stream;base64,AA=="}, {"byteLength": 4}],
        "images": [{"uri": "tex/n.png"}, {"uri": "../outside.png"}, {"bufferView": 0}, {"uri": "tex/n.png"}],
    }
    assert external_uris(tree) == [
        ("buffers", 0, "geo%20metry.bin"),
        ("images", 0, "tex/n.png"),
        ("images", 1, "../outside.png"),
        ("images", 3, "tex/n.png"),
    ]
    assert dependencies(tree) == ["geo metry.bin", "tex/n.png"]
    assert dependencies(None) == [] and dependencies({"images": "x"}) == []


def test_normal_textures_are_opengl_green():
    from tangentbake import green_names
    from tangentbake.gltf.material import NORMAL_TEXTURE_GREEN

    assert NORMAL_TEXTURE_GREEN in green_names.OPTION_SPELLINGS and green_names.code(NORMAL_TEXTURE_GREEN) == "gl"
