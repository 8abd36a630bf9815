"""validate --fix and convert on a glTF/GLB: the maps rewritten inside the asset, every other byte
kept, the result clean for our validate and for the Khronos validator; the fix hints' commands
run as printed."""

from __future__ import annotations

import json
import re
import shlex
import struct
from pathlib import Path

import jsonschema
import normalmap_fixtures as F
import numpy as np
import pytest
from click.testing import CliRunner
from helpers import FIXTURES, assert_valid_gltf

from tangentbake.cli import main
from tangentbake.report import schema

NTT = FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb"
MAP = 2  # NormalTangentTest's normal map is images[2]


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


# --- a GLB read and written by the test itself (not through the code under test) ---------------


def glb_parts(path: Path) -> tuple[str, bytes]:
    data = Path(path).read_bytes()
    assert data[:4] == b"glTF"
    json_length = struct.unpack_from("<I", data, 12)[0]
    text = data[20 : 20 + json_length].decode("utf-8")
    offset = 20 + json_length
    bin_length, kind = struct.unpack_from("<II", data, offset)
    assert kind == 0x004E4942
    return text, data[offset + 8 : offset + 8 + bin_length]


def glb(text: str, binary: bytes) -> bytes:
    data = text.encode("utf-8")
    data += b" " * ((-len(data)) % 4)
    binary = binary + b"\0" * ((-len(binary)) % 4)
    body = struct.pack("<II", len(data), 0x4E4F534A) + data + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def view_bytes(tree: dict, binary: bytes, index: int) -> bytes:
    view = tree["bufferViews"][index]
    start = view.get("byteOffset", 0)
    return binary[start : start + view["byteLength"]]


def read_png(data: bytes, folder: Path) -> np.ndarray:
    import OpenImageIO as oiio

    path = folder / "read.png"
    path.write_bytes(data)
    image = oiio.ImageInput.open(str(path))
    pixels = np.asarray(image.read_image(0, 0, 0, 3, "uint8"))
    image.close()
    return pixels


def with_image(source: Path, index: int, png: bytes, target: Path) -> Path:
    """``source`` with images[index]'s bytes replaced in place (later views moved by the size
    change, rounded up to 4), JSON re-serialized by json.dumps."""
    text, binary = glb_parts(source)
    tree = json.loads(text)
    view_index = tree["images"][index]["bufferView"]
    view = tree["bufferViews"][view_index]
    start, end = view.get("byteOffset", 0), view.get("byteOffset", 0) + view["byteLength"]
    grow = len(png) - view["byteLength"]
    grow += (-grow) % 4
    for other in tree["bufferViews"]:
        if other is not view and other.get("byteOffset", 0) >= end:
            other["byteOffset"] = other.get("byteOffset", 0) + grow
    view["byteLength"] = len(png)
    new = binary[:start] + png + b"\0" * (grow - (len(png) - (end - start))) + binary[end:]
    tree["buffers"][0]["byteLength"] += grow
    target.write_bytes(glb(json.dumps(tree, indent=1), new))
    return target


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """A clean GLB (NormalTangentTest with baked tangents: its normal map's view has the TANGENT
    view after it) and the same GLB with that map's green flipped."""
    folder = tmp_path_factory.mktemp("fix")
    baked = folder / "baked.glb"
    done = cli("bake", NTT, "-o", baked, "-q")
    assert done.exit_code == 0, done.output
    text, binary = glb_parts(baked)
    tree = json.loads(text)
    original = read_png(view_bytes(tree, binary, tree["images"][MAP]["bufferView"]), folder)
    flipped_png = F.write_image(folder / "flipped.png", F.damage(original, "green_flipped")).read_bytes()
    flipped = with_image(baked, MAP, flipped_png, folder / "flipped.glb")
    later = [
        v
        for v in tree["bufferViews"]
        if v.get("byteOffset", 0) > tree["bufferViews"][tree["images"][MAP]["bufferView"]]["byteOffset"]
    ]
    assert later, "the test needs a view after the map's, to see it move"
    return {"folder": folder, "baked": baked, "flipped": flipped, "original": original}


def test_the_flipped_glb_fails_and_names_the_fix(assets):
    result = cli("validate", assets["flipped"], "--json")
    assert result.exit_code == 1
    (finding,) = [f for f in json.loads(result.stdout)["files"][0]["findings"] if f["severity"] == "error"]
    assert finding["code"] == "NORMALMAP_GREEN_FLIPPED" and finding["location"]["pointer"] == f"/images/{MAP}"
    command = finding["message"].split("flip green (g -> 1 - g): ", 1)[1]
    assert command == f"tangentbake convert ASSET --image {MAP} --from-green directx --green opengl -o FIXED.glb"
    # the command runs as printed, on the asset
    fixed = assets["folder"] / "by_hint.glb"
    words = shlex.split(command)[1:]
    words = [str(assets["flipped"]) if w == "ASSET" else str(fixed) if w == "FIXED.glb" else w for w in words]
    assert cli(*words).exit_code == 0
    assert cli("validate", fixed, "--strict", "-q").exit_code == 0


def test_fix_gives_a_clean_glb_that_differs_only_in_that_image(assets):
    fixed = assets["folder"] / "fixed.glb"
    result = cli("validate", assets["flipped"], "--fix", "-o", fixed, "--json", "--strict")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    (file,) = report["files"]
    assert file["path"] == str(fixed) and file["counts"]["error"] == 0 and file["counts"]["warning"] == 0
    assert f"fixed {assets['flipped']} -> {fixed}: /images/{MAP}: green directx -> opengl" in result.stderr
    assert_valid_gltf(fixed)

    old_text, old_bin = glb_parts(assets["flipped"])
    new_text, new_bin = glb_parts(fixed)
    old, new = json.loads(old_text), json.loads(new_text)
    view_index = old["images"][MAP]["bufferView"]
    start = old["bufferViews"][view_index].get("byteOffset", 0)
    old_end = start + old["bufferViews"][view_index]["byteLength"]
    new_length = new["bufferViews"][view_index]["byteLength"]
    shift = new["buffers"][0]["byteLength"] - old["buffers"][0]["byteLength"]
    assert shift % 16 == 0  # every later byte keeps its alignment
    # the JSON: the same text, but for the numbers that must move
    assert re.sub(r"\d+", "N", new_text.rstrip()) == re.sub(r"\d+", "N", old_text.rstrip())
    for tree in (old, new):
        tree["buffers"][0].pop("byteLength")
        tree["bufferViews"][view_index].pop("byteLength")
        for view in tree["bufferViews"]:
            if view.get("byteOffset", 0) >= start + 1:
                view.pop("byteOffset")
    assert new == old
    for index, view in enumerate(json.loads(old_text)["bufferViews"]):
        if index != view_index:
            moved = json.loads(new_text)["bufferViews"][index]
            assert moved.get("byteOffset", 0) == view.get("byteOffset", 0) + (
                shift if view.get("byteOffset", 0) >= old_end else 0
            )
    # every other buffer byte: the same bytes, before the image and after it (moved by the shift)
    assert new_bin[:start] == old_bin[:start]
    assert new_bin[start + new_length : start + new_length + (shift - (new_length - (old_end - start)))].strip(b"\0") == b""
    assert new_bin[old_end + shift :] == old_bin[old_end:]
    # the image: green flipped back, bit for bit the baked original
    assert np.array_equal(read_png(new_bin[start : start + new_length], assets["folder"]), assets["original"])


def test_fix_never_overwrites_the_input_unasked(assets, tmp_path):
    copy = tmp_path / "copy.glb"
    copy.write_bytes(assets["flipped"].read_bytes())
    before = copy.read_bytes()
    same = cli("validate", copy, "--fix", "-o", copy)
    assert same.exit_code == 2 and same.stderr.strip().splitlines() == [
        f"tangentbake: error: {copy}: --fix-output is the input itself; pass --in-place to overwrite the input"
    ]
    nowhere = cli("validate", copy, "--fix")
    assert nowhere.exit_code == 2 and "--fix needs --fix-output OUT" in nowhere.stderr
    other = cli("validate", copy, "--fix", "-o", tmp_path / "out.gltf")
    assert other.exit_code == 2 and "keeps the input's format" in other.stderr
    assert copy.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["copy.glb"]
    # asked explicitly: fixed in place, and clean
    in_place = cli("validate", copy, "--fix", "--in-place", "--strict", "-q")
    assert in_place.exit_code == 0, in_place.output
    fixed = assets["folder"] / "in_place_reference.glb"
    assert cli("validate", assets["flipped"], "--fix", "-o", fixed, "-q").exit_code == 0
    assert copy.read_bytes() == fixed.read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy.glb"]


def test_fix_of_a_clean_asset_copies_it(assets, tmp_path):
    out = tmp_path / "same.glb"
    result = cli("validate", assets["baked"], "--fix", "-o", out, "--strict")
    assert result.exit_code == 0 and f"nothing to fix in {assets['baked']}" in result.stderr
    assert out.read_bytes() == assets["baked"].read_bytes()


def test_fix_of_an_srgb_encoded_map_file(tmp_path):
    n = F.normals_from_height(F.bumps(256), "gl")
    good = F.encode(n)
    damaged = F.write_image(tmp_path / "wall.png", F.damage(good, "srgb_encoded"))
    before = cli("validate", damaged, "--json")
    codes = {f["code"] for f in json.loads(before.stdout)["files"][0]["findings"]}
    assert before.exit_code == 1 and "NORMALMAP_GAMMA_ENCODED" in codes
    out = tmp_path / "wall_fixed.png"
    after = cli("validate", damaged, "--fix", "-o", out, "--json")
    assert after.exit_code == 0, after.output
    codes = {f["code"] for f in json.loads(after.stdout)["files"][0]["findings"]}
    assert not codes & {"NORMALMAP_GAMMA_ENCODED", "NORMALMAP_NOT_UNIT"}
    fixed = read_png(out.read_bytes(), tmp_path).astype(int)
    assert np.abs(fixed - good.astype(int)).max() <= 3  # undoing the curve on 8-bit codes: a few steps at most


def test_convert_rewrites_a_gltf_image_file_beside_the_output(tmp_path):
    """A .gltf with an external map: the new PNG is written beside the output under a new name, the
    .gltf's text changes only in that URI, the input's image file is untouched."""
    n = F.normals_from_height(F.bumps(128), "dx")
    F.write_image(tmp_path / "normal.png", F.encode(n))
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    uvs = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)
    source = F.write_gltf(tmp_path, "quad", quad, uvs, [[0, 1, 2], [0, 2, 3]], tmp_path / "normal.png")
    before = (tmp_path / "normal.png").read_bytes()
    out = tmp_path / "quad_gl.gltf"
    result = cli("convert", source, "--from-green", "directx", "--green", "opengl", "-o", out, "--output-format", "json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    jsonschema.validate(summary, schema("convert-summary"))
    assert summary["files"] == [str(out), str(tmp_path / "quad_gl_normal.png")]
    assert (tmp_path / "normal.png").read_bytes() == before
    old, new = source.read_text(), out.read_text()
    assert new == old.replace('"uri": "normal.png"', '"uri": "quad_gl_normal.png"') and new != old
    assert np.array_equal(
        read_png((tmp_path / "quad_gl_normal.png").read_bytes(), tmp_path), F.encode(F.normals_from_height(F.bumps(128), "gl"))
    )
    # written elsewhere, its .bin would not resolve: refused, nothing written
    (tmp_path / "elsewhere").mkdir()
    refused = cli("convert", source, "--green", "opengl", "--from-green", "directx", "-o", tmp_path / "elsewhere" / "q.gltf")
    assert refused.exit_code == 2 and "write the output .gltf into the input's folder" in refused.stderr
    assert list((tmp_path / "elsewhere").iterdir()) == []


def test_convert_summary_formats_and_refusals(assets, tmp_path):
    out = tmp_path / "all.glb"
    result = cli(
        "convert",
        assets["flipped"],
        "--image",
        "all-normal-maps",
        "--green",
        "opengl",
        "-o",
        out,
        "--output-format",
        "jsonl",
        "-q",
    )
    assert result.exit_code == 0 and result.stdout.count("\n") == 1
    summary = json.loads(result.stdout)
    jsonschema.validate(summary, schema("convert-summary"))
    (image,) = summary["images"]
    assert (
        image["image"] == MAP
        and image["operations"] == ["green directx -> opengl"]
        and image["green"]["detected"]["verdict"] == "dx"
    )
    # a map file's summary validates too, and --json is --output-format json
    png = tmp_path / "map.png"
    png.write_bytes(F.write_image(tmp_path / "m.png", assets["original"]).read_bytes())
    as_json = cli("convert", png, "--renormalize", "-o", tmp_path / "map2.png", "--json")
    jsonschema.validate(json.loads(as_json.stdout), schema("convert-summary"))
    text = cli("convert", png, "--renormalize", "-o", tmp_path / "map3.png", "--output-format", "text")
    assert text.exit_code == 0 and text.stdout == "" and f"{tmp_path / 'map3.png'}: renormalize" in text.stderr
    for args, message in (
        ((png, "--image", "0", "-o", tmp_path / "x.png"), "--image 0: names images of a glTF/GLB INPUT"),
        ((assets["flipped"], "--image", "7", "-o", tmp_path / "x.glb"), "--image 7: "),
        ((assets["flipped"], "--image", "two", "-o", tmp_path / "x.glb"), "--image 'two'"),
        ((assets["flipped"], "--channels", "rg", "-o", tmp_path / "x.glb"), "a glTF normalTexture must be RGB"),
        ((assets["flipped"], "--renormalize", "-o", tmp_path / "x.gltf"), "the output of a .glb input is a .glb file"),
    ):
        refused = cli("convert", *args)
        assert refused.exit_code == 2 and message in refused.stderr and len(refused.stderr.strip().splitlines()) == 1, (
            refused.stderr
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["all.glb", "m.png", "map.png", "map2.png", "map3.png"]


def test_convert_dilates_a_glb_map_through_its_own_primitives(assets, tmp_path):
    out = tmp_path / "dilated.glb"
    result = cli("convert", assets["baked"], "--image", str(MAP), "--dilate", "4", "-o", out, "--json", "-q")
    assert result.exit_code == 0, result.output
    (image,) = json.loads(result.stdout)["images"]
    assert image["mesh"] == str(assets["baked"]) and image["texels"]["dilated"] > 0
    assert image["operations"] == ["dilate 4 (8 neighbours)"]
    assert_valid_gltf(out)


def test_a_data_uri_map_is_rewritten_in_its_uri(tmp_path):
    import base64

    n = F.normals_from_height(F.bumps(64), "dx")
    png = F.write_image(tmp_path / "normal.png", F.encode(n)).read_bytes()
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    uvs = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)
    source = F.write_gltf(tmp_path, "quad", quad, uvs, [[0, 1, 2], [0, 2, 3]], tmp_path / "normal.png")
    tree = json.loads(source.read_text())
    tree["images"][0] = {"uri": "data:image/png;base64," + base64.b64encode(png).decode()}
    source.write_text(json.dumps(tree, indent=2))
    (tmp_path / "normal.png").unlink()
    out = tmp_path / "fixed.gltf"
    result = cli("convert", source, "--image", "0", "--from-green", "directx", "--green", "opengl", "-o", out, "--json", "-q")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["files"] == [str(out)]
    old, new = source.read_text(), out.read_text()
    uri = json.loads(new)["images"][0]["uri"]
    assert uri.startswith("data:image/png;base64,")
    assert new == old.replace(tree["images"][0]["uri"], uri)
    pixels = read_png(base64.b64decode(uri.split(",", 1)[1]), tmp_path)
    assert np.array_equal(pixels, F.encode(F.normals_from_height(F.bumps(64), "gl")))


def test_an_image_whose_bytes_are_shared_is_refused(assets, tmp_path):
    text, binary = glb_parts(assets["baked"])
    tree = json.loads(text)
    tree["images"][0]["bufferView"] = tree["images"][MAP]["bufferView"]  # two images, one view
    shared = tmp_path / "shared.glb"
    shared.write_bytes(glb(json.dumps(tree), binary))
    result = cli("convert", shared, "--image", str(MAP), "--renormalize", "-o", tmp_path / "out.glb")
    assert result.exit_code == 2 and result.stderr.strip().splitlines() == [
        f"tangentbake: error: {shared}: images[{MAP}]'s buffer view {tree['images'][MAP]['bufferView']} is shared with "
        "/images/0: it cannot be rewritten alone"
    ]
    assert not (tmp_path / "out.glb").exists()


def test_a_jpeg_map_becomes_a_png_and_its_mime_type_follows(assets, tmp_path):
    jpeg = F.write_image(tmp_path / "map.jpg", assets["original"]).read_bytes()
    assert jpeg[:3] == b"\xff\xd8\xff"
    source = with_image(assets["baked"], MAP, jpeg, tmp_path / "jpeg.glb")
    text, binary = glb_parts(source)
    tree = json.loads(text)
    tree["images"][MAP]["mimeType"] = "image/jpeg"
    source.write_bytes(glb(json.dumps(tree, indent=1), binary))
    out = tmp_path / "png.glb"
    result = cli("convert", source, "--image", str(MAP), "--renormalize", "-o", out, "-q")
    assert result.exit_code == 0, result.output
    new_text, new_bin = glb_parts(out)
    new = json.loads(new_text)
    assert new["images"][MAP]["mimeType"] == "image/png"
    assert view_bytes(new, new_bin, new["images"][MAP]["bufferView"])[:8] == b"\x89PNG\r\n\x1a\n"
    old_text = glb_parts(source)[0]
    assert old_text.count('"image/jpeg"') == 1
    assert re.sub(r"\d+", "N", new_text.rstrip()) == re.sub(r"\d+", "N", old_text.replace('"image/jpeg"', '"image/png"').rstrip())
    assert_valid_gltf(out)


def test_a_write_error_names_the_output_and_leaves_nothing(assets, tmp_path):
    from tangentbake.convert.gltf_maps import convert_gltf_maps
    from tangentbake.convert.options import ConvertOptions
    from tangentbake.errors import OutputError

    target = tmp_path / "out.glb"
    target.mkdir()  # the command line refuses a folder; the library's rename onto it fails after the work
    with pytest.raises(OutputError) as raised:
        convert_gltf_maps(assets["flipped"], target, ConvertOptions(renormalize=True), [MAP])
    assert str(raised.value) == f"{target}: cannot write (a folder of that name exists)"
    assert [p.name for p in tmp_path.iterdir()] == ["out.glb"] and list(target.iterdir()) == []
