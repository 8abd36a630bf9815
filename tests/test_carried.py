"""Damaged glTF inputs (docs/bake.md#damaged-inputs): every exit-0 output of `bake` is clean under
the Khronos validator, or its summary names exactly what it carried (code and JSON pointer), and
`--strict` refuses those that carry an error. Missing images are one error naming them all, or
with --allow-missing dropped and named. Each case is a small crafted glTF whose input the
validator is first shown to reject for the reason the case is about."""

from __future__ import annotations

import base64
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from gltf_factory import glb_from_gltf_json, write_flat_normal_png
from helpers import validate_gltf

from tangentbake.cli import main

# A unit quad in z = 0: 4 vertices, 2 triangles, UVs on the unit square.
POSITIONS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype="<f4")
NORMALS = np.tile(np.array([0, 0, 1], dtype="<f4"), (4, 1))
UVS = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype="<f4")
INDICES = np.array([0, 1, 2, 0, 2, 3], dtype="<u2")


def quad(extra: dict | None = None) -> tuple[dict, bytearray]:
    """(tree, binary) of the quad with POSITION (bounded), NORMAL, TEXCOORD_0, indices, a material
    whose normalTexture is images[0] ('normal.png') and whose base colour is images[1] ('color.png');
    ``extra`` {semantic: (values, componentType, normalized)} adds attributes."""
    blob = bytearray()
    views, accessors = [], []

    def add(values, component, kind, target, normalized=False, bounds=False):
        data = np.ascontiguousarray(values).tobytes()
        blob.extend(b"\0" * ((-len(blob)) % 4))
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data), "target": target})
        blob.extend(data)
        accessor = {"bufferView": len(views) - 1, "componentType": component, "count": len(values), "type": kind}
        if normalized:
            accessor["normalized"] = True
        if bounds:
            accessor.update(min=values.min(axis=0).tolist(), max=values.max(axis=0).tolist())
        accessors.append(accessor)
        return len(accessors) - 1

    attributes = {
        "POSITION": add(POSITIONS, 5126, "VEC3", 34962, bounds=True),
        "NORMAL": add(NORMALS, 5126, "VEC3", 34962),
        "TEXCOORD_0": add(UVS, 5126, "VEC2", 34962),
    }
    for semantic, (values, component, normalized) in (extra or {}).items():
        attributes[semantic] = add(values, component, f"VEC{values.shape[1]}", 34962, normalized)
    indices = add(INDICES, 5123, "SCALAR", 34963)
    tree = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": indices, "material": 0}]}],
        "materials": [{"normalTexture": {"index": 0}, "pbrMetallicRoughness": {"baseColorTexture": {"index": 1}}}],
        "textures": [{"source": 0}, {"source": 1}],
        "images": [{"uri": "normal.png"}, {"uri": "color.png"}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob), "uri": "quad.bin"}],
    }
    return tree, blob


def write(folder: Path, tree: dict, blob: bytearray, images=("normal.png", "color.png"), glb: bool = False) -> Path:
    """The asset in ``folder`` (.gltf + .bin, or a GLB whose images stay external files), with
    ``images`` written as flat 4x4 PNGs."""
    folder.mkdir(parents=True, exist_ok=True)
    for name in images:
        write_flat_normal_png(folder / name)
    if glb:
        tree = json.loads(json.dumps(tree))
        tree["buffers"][0].pop("uri")
        path = folder / "quad.glb"
        path.write_bytes(glb_from_gltf_json(tree, bytes(blob)))
        return path
    (folder / "quad.bin").write_bytes(bytes(blob))
    path = folder / "quad.gltf"
    path.write_text(json.dumps(tree))
    return path


def bake(*args):
    return CliRunner().invoke(main, ["bake", *map(str, args)])


def serious(path: Path) -> set:
    """(code, pointer) of every error and warning the Khronos validator reports."""
    (report,) = validate_gltf(path)
    return {(m["code"], m["pointer"]) for m in report["messages"] if m["severity"] in (0, 1)}


def baked(source: Path, out: Path, *options) -> dict:
    """Bake ``source`` to ``out`` (exit 0) and return the JSON summary."""
    out.parent.mkdir(parents=True, exist_ok=True)
    result = bake(source, "-o", out, "--json", "-q", *options)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def assert_clean_or_carried(out: Path, summary: dict) -> set:
    """The rule: the validator's errors and warnings on the output are exactly the carried
    findings (code and pointer); returns them."""
    carried = {(f["code"], f["pointer"]) for f in summary["carried"]}
    assert serious(out) == carried
    return carried


# --- repaired: the output is clean -------------------------------------------------------------


def _no_bounds(tree):
    accessor = tree["accessors"][0]
    del accessor["min"], accessor["max"]


def _wrong_bounds(tree):
    tree["accessors"][0]["max"] = [2.0, 1.0, 0.5]  # larger than every element: a mismatch


def _violated_bounds(tree):
    tree["accessors"][0]["max"] = [0.5, 1.0, 0.0]  # x = 1 lies beyond it
    tree["accessors"][0]["min"] = [0.0, 0.25, 0.0]  # y = 0 lies below it


def _shared_view(tree):
    # TEXCOORD_0 becomes sparse: its indices read from POSITION's vertex view and its values
    # from the index view, so two views serve two purposes each.
    tree["accessors"][2]["sparse"] = {
        "count": 1,
        "indices": {"bufferView": 0, "componentType": 5123, "byteOffset": 4},
        "values": {"bufferView": 3},
    }


def _wrong_targets(tree):
    tree["bufferViews"][0]["target"] = 34963  # POSITION's view declared as indices


REPAIRED = {
    "position without bounds": (_no_bounds, {"MESH_PRIMITIVE_POSITION_ACCESSOR_WITHOUT_BOUNDS"}),
    "wrong bounds": (_wrong_bounds, {"ACCESSOR_MAX_MISMATCH"}),
    "violated bounds": (_violated_bounds, {"ACCESSOR_ELEMENT_OUT_OF_MAX_BOUND", "ACCESSOR_ELEMENT_OUT_OF_MIN_BOUND"}),
    "view with two purposes": (_shared_view, {"BUFFER_VIEW_TARGET_OVERRIDE"}),
    "target contradicting its use": (_wrong_targets, {"BUFFER_VIEW_TARGET_OVERRIDE"}),
}


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
@pytest.mark.parametrize("case", list(REPAIRED))
def test_what_can_be_recomputed_is_written_right(tmp_path, case, suffix):
    mutate, codes = REPAIRED[case]
    tree, blob = quad()
    mutate(tree)
    source = write(tmp_path / "in", tree, blob)
    assert codes <= {code for code, _ in serious(source)}  # the input has the fault
    out = tmp_path / "out" / f"quad{suffix}"
    summary = baked(source, out)
    assert summary["carried"] == [] and summary["totals"]["carried_errors"] == 0
    assert serious(out) == set()


def test_kept_accessors_get_their_bounds_recomputed_too(tmp_path):
    # --overwrite-free bake of a quad whose POSITION the bake does not rewrite: the kept
    # accessor's wrong bounds are corrected to the float32 extremes, nothing else changes.
    tree, blob = quad()
    tree["accessors"][0]["max"] = [7.0, 7.0, 7.0]
    source = write(tmp_path / "in", tree, blob)
    out = tmp_path / "out" / "quad.gltf"
    baked(source, out)
    written = json.loads(out.read_text())
    position = written["accessors"][written["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    assert (position["min"], position["max"]) == ([0.0, 0.0, 0.0], [1.0, 1.0, 0.0])


def test_a_nan_normal_the_bake_replaced_is_written(tmp_path):
    tree, blob = quad()
    offset = tree["bufferViews"][1]["byteOffset"]
    blob[offset : offset + 4] = np.array([np.nan], dtype="<f4").tobytes()
    source = write(tmp_path / "in", tree, blob)
    assert ("ACCESSOR_INVALID_FLOAT", "/accessors/1") in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert summary["primitives"][0]["repaired_normals"] == 1
    assert summary["carried"] == [] and serious(out) == set()


# --- images: repaired or carried -----------------------------------------------------------------


def _png_bytes(tmp_path: Path) -> bytes:
    write_flat_normal_png(tmp_path / "flat.png")
    return (tmp_path / "flat.png").read_bytes()


def test_a_data_uri_gets_the_media_type_of_its_bytes(tmp_path):
    tree, blob = quad()
    png = base64.b64encode(_png_bytes(tmp_path)).decode()
    tree["images"][0] = {"uri": "data:;base64," + png}
    tree["images"][1] = {"uri": "data:image/jpeg;base64," + png}
    source = write(tmp_path / "in", tree, blob, images=())
    assert {("INVALID_URI", "/images/0/uri"), ("INVALID_URI", "/images/1/uri")} <= serious(source)
    out = tmp_path / "out" / "quad.gltf"
    summary = baked(source, out)
    assert summary["carried"] == [] and serious(out) == set()
    images = json.loads(out.read_text())["images"]
    assert [image["uri"] for image in images] == ["data:image/png;base64," + png] * 2


def test_a_buffer_view_image_gets_the_mime_type_of_its_bytes(tmp_path):
    tree, blob = quad()
    source = write(tmp_path / "in", tree, blob, glb=True)
    out = tmp_path / "mid" / "quad.glb"
    baked(source, out)  # images embedded as buffer views
    tree, binary = _split(out)
    tree["images"][0]["mimeType"] = "image/jpeg"
    (tmp_path / "in2").mkdir()
    damaged = tmp_path / "in2" / "quad.glb"
    damaged.write_bytes(glb_from_gltf_json(tree, binary))
    assert ("IMAGE_MIME_TYPE_INVALID", "/images/0/bufferView") in serious(damaged)
    again = tmp_path / "out" / "quad.glb"
    summary = baked(damaged, again)
    assert summary["carried"] == [] and serious(again) == set()


def _split(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    length = int.from_bytes(data[12:16], "little")
    tree = json.loads(data[20 : 20 + length])
    binary = data[20 + length + 8 :]
    return tree, binary


CARRIED_IMAGES = {
    # (image entry, files written beside, carried (code, severity, pointer))
    "data uri of no image": (
        {"uri": "data:image/png;base64," + base64.b64encode(b"not an image at all").decode()},
        {},
        ("INVALID_URI", "error", "/images/1/uri"),
    ),
    "data uri not base64": ({"uri": "data:image/png;base64,!!!!"}, {}, ("INVALID_URI", "error", "/images/1/uri")),
    "file of no image": (
        {"uri": "color.png"},
        {"color.png": b"plain text, no image"},
        ("IMAGE_UNRECOGNIZED_FORMAT", "warning", "/images/1"),
    ),
    "truncated png": (
        {"uri": "color.png"},
        {"color.png": b"\x89PNG\r\n\x1a\n" + b"x" * 40},
        ("IMAGE_UNEXPECTED_EOS", "error", "/images/1"),
    ),
}


@pytest.mark.parametrize("case", list(CARRIED_IMAGES))
def test_images_that_cannot_be_repaired_are_carried_with_their_pointer(tmp_path, case):
    image, files, expected = CARRIED_IMAGES[case]
    tree, blob = quad()
    tree["images"][1] = image
    source = write(tmp_path / "in", tree, blob, images=("normal.png",))
    for name, data in files.items():
        (source.parent / name).write_bytes(data)
    code, severity, pointer = expected
    assert (code, pointer) in serious(source)
    out = tmp_path / "out" / "quad.gltf"
    summary = baked(source, out)
    assert [(f["code"], f["severity"], f["pointer"]) for f in summary["carried"]] == [expected]
    assert assert_clean_or_carried(out, summary) == {(code, pointer)}
    totals = summary["totals"]
    assert (totals["carried_errors"], totals["carried_warnings"]) == ((1, 0) if severity == "error" else (0, 1))
    # stderr names it even with -q
    result = bake(source, "-o", tmp_path / "out2.gltf", "-q")
    assert result.exit_code == 0
    assert (
        result.stderr
        == f"tangentbake: carried {severity}: {tmp_path / 'out2.gltf'}: {code} at {pointer}: {summary['carried'][0]['message']}\n"
    )
    # --strict: a carried error is exit 2 with one line and nothing written; a warning is not
    strict_out = tmp_path / "strict"
    strict_out.mkdir()
    result = bake(source, "-o", strict_out / "quad.gltf", "--strict")
    if severity == "error":
        assert result.exit_code == 2
        assert result.stderr == (
            f"tangentbake: error: {source}: the output would carry 1 validator error(s) from the input (--strict): {code} at {pointer}\n"
        )
        assert list(strict_out.iterdir()) == []
    else:
        assert result.exit_code == 0 and (strict_out / "quad.gltf").is_file()


# --- accessors: carried ------------------------------------------------------------------------


def test_nan_in_a_kept_attribute_is_carried(tmp_path):
    color = np.ones((4, 4), dtype="<f4")
    color[2, 1] = np.nan
    tree, blob = quad({"COLOR_0": (color, 5126, False)})
    source = write(tmp_path / "in", tree, blob)
    assert ("ACCESSOR_INVALID_FLOAT", "/accessors/3") in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    (item,) = summary["carried"]
    assert item["code"] == "ACCESSOR_INVALID_FLOAT" and item["severity"] == "error"
    written_index = _attribute_index(out, "COLOR_0")
    assert item["pointer"] == f"/accessors/{written_index}"
    assert_clean_or_carried(out, summary)


def test_an_attribute_format_glTF_forbids_is_carried(tmp_path):
    tree, blob = quad({"COLOR_0": (np.full((4, 4), 255, dtype="u1"), 5121, False)})  # not normalized
    source = write(tmp_path / "in", tree, blob)
    pointer = "/meshes/0/primitives/0/attributes/COLOR_0"
    assert ("MESH_PRIMITIVE_ATTRIBUTES_ACCESSOR_INVALID_FORMAT", pointer) in serious(source)
    out = tmp_path / "out" / "quad.gltf"
    summary = baked(source, out)
    assert [(f["code"], f["pointer"]) for f in summary["carried"]] == [
        ("MESH_PRIMITIVE_ATTRIBUTES_ACCESSOR_INVALID_FORMAT", pointer)
    ]
    assert_clean_or_carried(out, summary)


def _attribute_index(path: Path, semantic: str) -> int:
    tree = _split(path)[0] if path.suffix == ".glb" else json.loads(path.read_text())
    return tree["meshes"][0]["primitives"][0]["attributes"][semantic]


# --- missing images ------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_every_missing_image_is_named_in_one_error_and_nothing_is_written(tmp_path, suffix):
    tree, blob = quad()
    tree["images"].append({"uri": "sub/rough%20map.png"})
    tree["textures"].append({"source": 2})
    tree["materials"][0]["pbrMetallicRoughness"]["metallicRoughnessTexture"] = {"index": 2}
    source = write(tmp_path / "in", tree, blob, images=("normal.png",))
    out = tmp_path / "out"
    out.mkdir()
    result = bake(source, "-o", out / f"quad{suffix}")
    assert result.exit_code == 2
    assert result.stderr == (
        f"tangentbake: error: {source}: 2 image file(s) it names not found: image 1 'color.png', "
        "image 2 'sub/rough map.png' (--allow-missing writes the output without them)\n"
    )
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_allow_missing_drops_them_names_them_and_the_output_is_clean(tmp_path, suffix):
    tree, blob = quad()
    tree["images"].append({"uri": "rough.png"})
    tree["textures"].append({"source": 2})
    tree["materials"][0]["pbrMetallicRoughness"]["metallicRoughnessTexture"] = {"index": 2}
    source = write(tmp_path / "in", tree, blob, images=("normal.png", "rough.png"))
    out = tmp_path / "out" / f"quad{suffix}"
    summary = baked(source, out, "--allow-missing")
    assert [(f["code"], f["severity"], f["pointer"]) for f in summary["carried"]] == [
        ("GLTF_RESOURCE_MISSING", "warning", "/images/1/uri")  # the input's pointer: it is gone
    ]
    assert serious(out) == set()
    written = _split(out)[0] if suffix == ".glb" else json.loads(out.read_text())
    # the missing image is gone, the others renumbered; its texture has no source
    assert written["textures"] == [{"source": 0}, {}, {"source": 1}]
    assert len(written["images"]) == 2
    if suffix == ".gltf":
        assert [image["uri"] for image in written["images"]] == ["normal.png", "rough.png"]
        assert (out.parent / "rough.png").is_file() and not (out.parent / "color.png").exists()


def test_validate_names_every_missing_image_of_a_bake_output(tmp_path):
    # The case of the issue: the missing file is not the normal map.
    tree, blob = quad()
    source = write(tmp_path / "in", tree, blob)
    out = tmp_path / "out" / "quad.gltf"
    baked(source, out)
    (out.parent / "color.png").unlink()
    assert ("IO_ERROR", "/images/1/uri") in serious(out)
    result = CliRunner().invoke(main, ["validate", "--json", str(out)])
    assert result.exit_code == 1
    findings = json.loads(result.stdout)["files"][0]["findings"]
    missing = [(f["code"], f["severity"], f["location"]["pointer"]) for f in findings if f["code"] == "GLTF_RESOURCE_MISSING"]
    assert missing == [("GLTF_RESOURCE_MISSING", "error", "/images/1/uri")]


def test_validate_reports_a_missing_buffer_as_a_finding(tmp_path):
    tree, blob = quad()
    source = write(tmp_path / "in", tree, blob)
    (source.parent / "quad.bin").unlink()
    result = CliRunner().invoke(main, ["validate", "--json", str(source)])
    assert result.exit_code == 1
    (file,) = json.loads(result.stdout)["files"]
    assert [(f["code"], f["location"]["pointer"]) for f in file["findings"]] == [("GLTF_RESOURCE_MISSING", "/buffers/0/uri")]
    assert file["status"] == "checked"


def test_batch_config_strict_fails_the_file(tmp_path):
    tree, blob = quad()
    tree["images"][1] = {"uri": "data:image/png;base64,!!!!"}
    src = tmp_path / "src"
    write(src, tree, blob, images=("normal.png",))
    (src / "tangentbake.toml").write_text("[bake]\nstrict = true\n")
    result = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "out"), "-q", "--format", "gltf", "-j", "1"])
    assert result.exit_code == 1
    (record,) = [json.loads(line) for line in result.stdout.splitlines() if '"path"' in line]
    assert record["status"] == "failed" and "INVALID_URI at /images/1/uri" in json.dumps(record)
    assert record["options"]["strict"] is True


# --- kept input faults of the stricter fuzz judge (docs/reliability.md) --------------------------
# Each mirrors a reproducing fuzz case (named as FAMILY:SEED) on the quad.


def _add_view(tree: dict, blob: bytearray, payload: bytes, **extra) -> int:
    blob.extend(b"\0" * ((-len(blob)) % 4))
    tree["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(payload), **extra})
    blob.extend(payload)
    tree["buffers"][0]["byteLength"] = len(blob)
    return len(tree["bufferViews"]) - 1


def _strict_refuses(source: Path, tmp_path: Path, listed: str) -> None:
    folder = tmp_path / "strict"
    folder.mkdir()
    result = bake(source, "-o", folder / "quad.glb", "--strict")
    assert result.exit_code == 2 and listed in result.stderr
    assert list(folder.iterdir()) == []


def test_a_name_that_is_no_string_is_dropped_and_named(tmp_path):
    # gltf-json:700 (images/1/name = -2147483649), gltf-json:653 (meshes/0/name = null)
    tree, blob = quad()
    tree["images"][1]["name"] = -2147483649
    tree["meshes"][0]["name"] = None
    tree["nodes"][0]["name"] = "kept"
    source = write(tmp_path / "in", tree, blob)
    assert {("TYPE_MISMATCH", "/images/1/name"), ("TYPE_MISMATCH", "/meshes/0/name")} <= serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out, "--strict")  # warnings only: --strict writes it
    assert sorted((f["code"], f["severity"], f["pointer"]) for f in summary["carried"]) == [
        ("TYPE_MISMATCH", "warning", "/images/1/name"),
        ("TYPE_MISMATCH", "warning", "/meshes/0/name"),
    ]
    assert serious(out) == set()
    written = _split(out)[0]
    assert "name" not in written["images"][1] and "name" not in written["meshes"][0]
    assert written["nodes"][0]["name"] == "kept"


def test_colours_outside_0_1_are_carried_at_the_attribute(tmp_path):
    # gltf-json:163 (COLOR_0 pointed at POSITION, whose values leave [0, 1])
    color = np.full((4, 4), 0.5, dtype="<f4")
    color[1, 0] = 1.5
    color[3, 2] = -0.25
    tree, blob = quad({"COLOR_0": (color, 5126, False)})
    source = write(tmp_path / "in", tree, blob)
    pointer = "/meshes/0/primitives/0/attributes/COLOR_0"
    assert ("ACCESSOR_NON_CLAMPED", pointer) in serious(source)
    out = tmp_path / "out" / "quad.gltf"
    summary = baked(source, out)
    assert [(f["code"], f["severity"], f["pointer"]) for f in summary["carried"]] == [("ACCESSOR_NON_CLAMPED", "error", pointer)]
    assert "2 colours" in summary["carried"][0]["message"]
    assert_clean_or_carried(out, summary)
    _strict_refuses(source, tmp_path, f"ACCESSOR_NON_CLAMPED at {pointer}")


def _kept_with_tangents() -> tuple[dict, bytearray]:
    """The quad with a valid TANGENT: the bake keeps the primitive (and its NORMAL) as it is."""
    tangents = np.tile(np.array([1, 0, 0, 1], dtype="<f4"), (4, 1))
    return quad({"TANGENT": (tangents, 5126, False)})


def test_non_unit_normals_a_sparse_accessor_substitutes_are_carried(tmp_path):
    # gltf-json:1093 (a sparse accessor substituting a tiny vector into NORMAL of a kept primitive)
    tree, blob = _kept_with_tangents()
    indices = _add_view(tree, blob, np.array([2], dtype="<u2").tobytes())
    values = _add_view(tree, blob, np.array([0, 0, 2], dtype="<f4").tobytes())
    tree["accessors"][1]["sparse"] = {
        "count": 1,
        "indices": {"bufferView": indices, "componentType": 5123},
        "values": {"bufferView": values},
    }
    source = write(tmp_path / "in", tree, blob)
    pointer = "/meshes/0/primitives/0/attributes/NORMAL"
    assert ("ACCESSOR_VECTOR3_NON_UNIT", pointer) in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert summary["primitives"][0]["status"] == "kept"
    assert [(f["code"], f["pointer"]) for f in summary["carried"]] == [("ACCESSOR_VECTOR3_NON_UNIT", pointer)]
    assert_clean_or_carried(out, summary)
    _strict_refuses(source, tmp_path, f"ACCESSOR_VECTOR3_NON_UNIT at {pointer}")


def test_an_accessor_used_as_indices_and_as_an_attribute_gets_a_copy(tmp_path):
    # gltf-json:947 (COLOR_0 -> the index accessor): the copy ends ACCESSOR_USAGE_OVERRIDE and
    # BUFFER_VIEW_TARGET_OVERRIDE; what only a change of data could mend stays carried.
    tree, blob = _kept_with_tangents()  # kept: its indices are not rewritten
    fan = _add_view(tree, blob, np.array([0, 1, 2, 3], dtype="<u2").tobytes(), target=34963)
    tree["accessors"].append({"bufferView": fan, "componentType": 5123, "count": 4, "type": "SCALAR"})
    primitive = tree["meshes"][0]["primitives"][0]
    primitive.update(indices=len(tree["accessors"]) - 1, mode=6)  # a fan of the quad's 4 corners
    primitive["attributes"]["COLOR_0"] = primitive["indices"]
    source = write(tmp_path / "in", tree, blob)
    attribute = "/meshes/0/primitives/0/attributes/COLOR_0"
    assert {("ACCESSOR_USAGE_OVERRIDE", "/meshes/0/primitives/0/indices"), ("BUFFER_VIEW_TARGET_OVERRIDE", attribute)} <= serious(
        source
    )
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert summary["primitives"][0]["status"] == "kept"
    assert assert_clean_or_carried(out, summary) == {
        ("MESH_PRIMITIVE_ATTRIBUTES_ACCESSOR_INVALID_FORMAT", attribute),
        ("MESH_PRIMITIVE_ACCESSOR_UNALIGNED", attribute),
    }
    written = _split(out)[0]
    primitive = written["meshes"][0]["primitives"][0]
    assert primitive["attributes"]["COLOR_0"] != primitive["indices"]


def _embedded(tree: dict, blob: bytearray, index: int, data: bytes, **view) -> None:
    """images[index] stored in a buffer view of the GLB."""
    tree["images"][index] = {"bufferView": _add_view(tree, blob, data, **view), "mimeType": "image/png"}


def test_an_image_buffer_view_loses_its_byte_stride(tmp_path):
    # batch:122 (bufferView byteStride 4 on an image's view)
    tree, blob = quad()
    _embedded(tree, blob, 1, _png_bytes(tmp_path), byteStride=4)
    source = write(tmp_path / "in", tree, blob, images=("normal.png",), glb=True)
    assert ("IMAGE_BUFFER_VIEW_WITH_BYTESTRIDE", "/images/1/bufferView") in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert summary["carried"] == [] and serious(out) == set()
    written = _split(out)[0]
    assert "byteStride" not in written["bufferViews"][written["images"][1]["bufferView"]]


def test_an_image_view_a_sparse_accessor_reads_too_is_split(tmp_path):
    # batch:738 (a sparse accessor's values in the view of an embedded image)
    tree, blob = quad()
    png = _png_bytes(tmp_path)
    _embedded(tree, blob, 1, png)
    view = tree["images"][1]["bufferView"]
    indices = _add_view(tree, blob, np.array([0], dtype="<u2").tobytes())
    tree["accessors"][2]["sparse"] = {
        "count": 1,
        "indices": {"bufferView": indices, "componentType": 5123},
        "values": {"bufferView": view},
    }
    source = write(tmp_path / "in", tree, blob, images=("normal.png",), glb=True)
    assert ("BUFFER_VIEW_TARGET_OVERRIDE", "/images/1/bufferView") in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out, "--replace-tangents")
    assert summary["carried"] == [] and serious(out) == set()


def test_an_image_with_neither_uri_nor_buffer_view_is_dropped_and_named(tmp_path):
    # gltf-json:833 (delete images/0/uri), batch:433 (delete images/1/bufferView)
    tree, blob = quad()
    tree["images"][1] = {"mimeType": "image/png", "name": "lost"}
    source = write(tmp_path / "in", tree, blob, images=("normal.png",))
    assert ("ONE_OF_MISMATCH", "/images/1") in serious(source)
    for suffix in (".gltf", ".glb"):
        out = tmp_path / f"out{suffix}" / f"quad{suffix}"
        summary = baked(source, out)
        assert [(f["code"], f["severity"], f["pointer"]) for f in summary["carried"]] == [
            ("ONE_OF_MISMATCH", "warning", "/images/1")
        ]
        assert serious(out) == set()
        written = _split(out)[0] if suffix == ".glb" else json.loads(out.read_text())
        assert len(written["images"]) == 1 and written["textures"] == [{"source": 0}, {}]


def _chunk(kind: bytes, data: bytes) -> bytes:
    import zlib

    return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")


def _png(*chunks: bytes) -> bytes:
    import zlib

    header = _chunk(b"IHDR", (4).to_bytes(4, "big") * 2 + bytes([8, 2, 0, 0, 0]))
    body = _chunk(b"IDAT", zlib.compress(bytes([0] + [128, 128, 255] * 4) * 4))
    return b"\x89PNG\r\n\x1a\n" + header + b"".join(chunks) + body + _chunk(b"IEND", b"")


BROKEN_IMAGES = {
    # name: (bytes, the validator's code), e.g. payload:841 (random bytes in an embedded PNG)
    "chunk of the wrong length": (_png(_chunk(b"gAMA", b"\0\0\xb1")), "IMAGE_DATA_INVALID"),
    "ihdr of the wrong length": (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", b"\0" * 12) + _chunk(b"IEND", b""), "IMAGE_DATA_INVALID"),
    "no idat": (
        b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", (4).to_bytes(4, "big") * 2 + bytes(5)) + _chunk(b"IEND", b""),
        "IMAGE_UNEXPECTED_EOS",
    ),
    "non-square pixels": (
        _png(_chunk(b"pHYs", (2835).to_bytes(4, "big") + (1417).to_bytes(4, "big") + b"\x01")),
        "IMAGE_FEATURES_UNSUPPORTED",
    ),
    "custom gamma": (_png(_chunk(b"gAMA", (50000).to_bytes(4, "big"))), "IMAGE_FEATURES_UNSUPPORTED"),
    "cmyk jpeg": (bytes.fromhex("ffd8ffc0001108000400040401110002110003110004110000ffd9"), "IMAGE_DATA_INVALID"),
    # (a GLB output refuses to embed it: tangentbake finds no frame header either)
    "jpeg without a frame": (bytes.fromhex("ffd8ffe000104a46494600010100000100010000ffd9"), "IMAGE_UNEXPECTED_EOS"),
}


@pytest.mark.parametrize(
    "case, suffix",
    [
        (case, suffix)
        for case in BROKEN_IMAGES
        for suffix in (".glb", ".gltf")
        if (case, suffix) != ("jpeg without a frame", ".glb")
    ],
)
def test_an_image_whose_header_the_validator_rejects_is_carried_with_its_code(tmp_path, case, suffix):
    data, code = BROKEN_IMAGES[case]
    tree, blob = quad()
    tree["images"][1] = {"uri": "color.png"}
    source = write(tmp_path / "in", tree, blob, images=("normal.png",))
    (source.parent / "color.png").write_bytes(data)
    assert (code, "/images/1") in serious(source)
    out = tmp_path / "out" / f"quad{suffix}"
    summary = baked(source, out)
    severity = "warning" if code == "IMAGE_FEATURES_UNSUPPORTED" else "error"
    assert [(f["code"], f["severity"], f["pointer"]) for f in summary["carried"]] == [(code, severity, "/images/1")]
    assert_clean_or_carried(out, summary)


def test_a_png_that_stops_the_validator_is_carried_as_invalid_data(tmp_path):
    # batch:909: an embedded PNG whose first chunk is no IHDR ("IH<R"), so an IDAT comes first;
    # the validator's decoder completes twice and stops. The writer names what it means to say.
    png = bytearray(_png_bytes(tmp_path))
    png[12:16] = b"IH<R"
    tree, blob = quad()
    _embedded(tree, blob, 1, bytes(png))
    source = write(tmp_path / "in", tree, blob, images=("normal.png",), glb=True)
    with pytest.raises(subprocess.CalledProcessError) as stopped:
        validate_gltf(source)
    assert "Future already completed" in stopped.value.stderr
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert [(f["code"], f["severity"], f["pointer"]) for f in summary["carried"]] == [
        ("IMAGE_DATA_INVALID", "error", "/images/1")
    ]
    assert "IDAT chunk comes before any IHDR" in summary["carried"][0]["message"]
    _strict_refuses(source, tmp_path, "IMAGE_DATA_INVALID at /images/1")


def test_an_empty_scene_node_list_is_dropped(tmp_path):
    # gltf-json:14 (delete scenes/0/nodes/0)
    tree, blob = quad()
    tree["scenes"][0]["nodes"] = []
    tree["nodes"][0]["children"] = []
    source = write(tmp_path / "in", tree, blob)
    assert ("EMPTY_ENTITY", "/scenes/0/nodes") in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert summary["carried"] == [] and serious(out) == set()
    written = _split(out)[0]
    assert written["scenes"] == [{}] and "children" not in written["nodes"][0]


def test_a_property_no_schema_defines_is_kept_and_named(tmp_path):
    # gltf-json:120 (textures/2 = {"a": 1})
    tree, blob = quad()
    tree["textures"][1]["a"] = 1
    tree["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["b~/c"] = True
    source = write(tmp_path / "in", tree, blob)
    expected = {
        ("UNEXPECTED_PROPERTY", "/textures/1/a"),
        ("UNEXPECTED_PROPERTY", "/materials/0/pbrMetallicRoughness/baseColorTexture/b~0~1c"),
    }
    assert expected <= serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out, "--strict")
    assert {(f["code"], f["severity"], f["pointer"]) for f in summary["carried"]} == {(c, "warning", p) for c, p in expected}
    assert assert_clean_or_carried(out, summary) == expected
    assert _split(out)[0]["textures"][1]["a"] == 1


def test_a_material_factor_outside_its_range_is_carried_at_the_value(tmp_path):
    tree, blob = quad()
    tree["materials"][0]["emissiveFactor"] = [1.5, 0, -1]
    tree["materials"][0]["pbrMetallicRoughness"]["roughnessFactor"] = 2
    source = write(tmp_path / "in", tree, blob)
    expected = {
        ("VALUE_NOT_IN_RANGE", "/materials/0/emissiveFactor/0"),
        ("VALUE_NOT_IN_RANGE", "/materials/0/emissiveFactor/2"),
        ("VALUE_NOT_IN_RANGE", "/materials/0/pbrMetallicRoughness/roughnessFactor"),
    }
    assert expected <= serious(source)
    out = tmp_path / "out" / "quad.gltf"
    summary = baked(source, out)
    assert assert_clean_or_carried(out, summary) == expected
    assert {f["severity"] for f in summary["carried"]} == {"error"}
    _strict_refuses(source, tmp_path, "VALUE_NOT_IN_RANGE at /materials/0/emissiveFactor/0")


def test_a_texture_set_the_primitive_lacks_is_carried(tmp_path):
    # materials/0/.../texCoord = 2147483648 (a value of the fuzzer's wrong ones)
    tree, blob = quad()
    tree["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"] = 2147483648
    source = write(tmp_path / "in", tree, blob)
    pointer = "/meshes/0/primitives/0/material"
    assert ("MESH_PRIMITIVE_TOO_FEW_TEXCOORDS", pointer) in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert assert_clean_or_carried(out, summary) == {("MESH_PRIMITIVE_TOO_FEW_TEXCOORDS", pointer)}


def test_a_normal_map_on_a_set_past_a_gap_names_the_gap_it_leaves(tmp_path):
    # normalTexture.texCoord = 2 on a primitive with only TEXCOORD_0: the bake unwraps into
    # TEXCOORD_2, so the sets skip 1 (a reader ignores them) and the base colour's set is gone.
    tree, blob = quad()
    tree["materials"][0]["normalTexture"]["texCoord"] = 2
    source = write(tmp_path / "in", tree, blob)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert "TEXCOORD_2" in _split(out)[0]["meshes"][0]["primitives"][0]["attributes"]
    assert assert_clean_or_carried(out, summary) == {
        ("MESH_PRIMITIVE_INDEXED_SEMANTIC_CONTINUITY", "/meshes/0/primitives/0/attributes"),
        ("MESH_PRIMITIVE_TOO_FEW_TEXCOORDS", "/meshes/0/primitives/0/material"),
    }


def test_a_byte_offset_without_a_buffer_view_is_dropped(tmp_path):
    # accessors/N/bufferView deleted: the accessor is zeros, its byteOffset 0 depends on nothing
    tree, blob = quad({"COLOR_0": (np.ones((4, 4), dtype="<f4"), 5126, False)})
    color = tree["accessors"][3]
    del color["bufferView"]
    color["byteOffset"] = 0
    source = write(tmp_path / "in", tree, blob)
    assert ("UNSATISFIED_DEPENDENCY", "/accessors/3/byteOffset") in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert summary["carried"] == [] and serious(out) == set()


def test_a_kept_tangent_without_normal_is_carried(tmp_path):
    # meshes/0/primitives/0/attributes/NORMAL deleted from a primitive the bake keeps
    tree, blob = _kept_with_tangents()
    del tree["meshes"][0]["primitives"][0]["attributes"]["NORMAL"]
    source = write(tmp_path / "in", tree, blob)
    pointer = "/meshes/0/primitives/0/attributes/TANGENT"
    assert ("MESH_PRIMITIVE_TANGENT_WITHOUT_NORMAL", pointer) in serious(source)
    out = tmp_path / "out" / "quad.gltf"
    summary = baked(source, out)
    assert summary["primitives"][0]["status"] == "kept"
    assert assert_clean_or_carried(out, summary) == {
        ("MESH_PRIMITIVE_TANGENT_WITHOUT_NORMAL", pointer),
        ("MESH_PRIMITIVE_GENERATED_TANGENT_SPACE", "/meshes/0/primitives/0/material"),  # its normal map
    }
    assert {f["severity"] for f in summary["carried"]} == {"warning"}


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_a_wrong_declared_image_type_is_set_from_the_bytes(tmp_path, suffix):
    # images/0/mimeType = "x" (and "") on images named by a uri
    tree, blob = quad()
    tree["images"][0]["mimeType"] = "x"
    tree["images"][1]["mimeType"] = ""
    source = write(tmp_path / "in", tree, blob)
    assert {("VALUE_NOT_IN_LIST", "/images/0/mimeType"), ("TEXTURE_INVALID_IMAGE_MIME_TYPE", "/textures/1/source")} <= serious(
        source
    )
    out = tmp_path / "out" / f"quad{suffix}"
    summary = baked(source, out)
    assert summary["carried"] == [] and serious(out) == set()
    written = _split(out)[0] if suffix == ".glb" else json.loads(out.read_text())
    assert [image["mimeType"] for image in written["images"][:2]] == ["image/png", "image/png"]


def test_an_image_in_an_empty_buffer_view_is_dropped_and_named(tmp_path):
    # bufferViews/N/byteLength = 0 on an embedded image's view
    tree, blob = quad()
    _embedded(tree, blob, 1, b"")
    source = write(tmp_path / "in", tree, blob, images=("normal.png",), glb=True)
    view = tree["images"][1]["bufferView"]
    assert ("VALUE_NOT_IN_RANGE", f"/bufferViews/{view}/byteLength") in serious(source)
    out = tmp_path / "out" / "quad.glb"
    summary = baked(source, out)
    assert [(f["code"], f["severity"], f["pointer"]) for f in summary["carried"]] == [
        ("VALUE_NOT_IN_RANGE", "warning", f"/bufferViews/{view}/byteLength")
    ]
    assert serious(out) == set()
    assert len(_split(out)[0]["images"]) == 1
