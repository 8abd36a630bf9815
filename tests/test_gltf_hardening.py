"""Hostile glTF input and hostile output places: every refusal is one line naming the file (and,
for the JSON, the JSON pointer), exit 2, nothing written; every success passes the Khronos
validator with no error or warning its input did not already have.

The base asset is a unit quad (POSITION, NORMAL, TEXCOORD_0, indices) with a material whose
normal map, KHR_texture_transform and KHR_materials_clearcoat normal texture point at one
external PNG, a GPU-instanced node, a joint node with a skin and an animation, so every index
field the reader and writer follow has something to point at.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from gltf_factory import write_flat_normal_png
from helpers import ROOT, validate_gltf

from tangentbake.cli import main
from tangentbake.errors import InputError
from tangentbake.gltf.document import read_accessor, read_document
from tangentbake.gltf.reader import read_gltf

QUAD_POSITIONS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype="<f4")
QUAD_NORMALS = np.tile(np.array([0, 0, 1], dtype="<f4"), (4, 1))
QUAD_UVS = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype="<f4")
QUAD_INDICES = np.array([0, 1, 2, 0, 2, 3], dtype="<u2")
# +x is dP/du on this quad; w = +1 (glTF UVs, v down: dP/dv = -y, and N x T = +y).
QUAD_TANGENTS = np.tile(np.array([1, 0, 0, 1], dtype="<f4"), (4, 1))


# --- building assets ----------------------------------------------------------------------------


def _blob(tangents=None, positions=QUAD_POSITIONS):
    """The quad's buffer and its buffer views/accessors (accessor numbers: 0 POSITION, 1 NORMAL,
    2 TEXCOORD_0, 3 indices, 4 instance translations, 5 animation times, 6 animation values,
    7 inverse bind matrices, 8 TANGENT if given)."""
    pieces = [
        positions,
        QUAD_NORMALS,
        QUAD_UVS,
        QUAD_INDICES,
        np.array([[0, 0, 0], [2, 0, 0]], dtype="<f4"),
        np.array([0.0, 1.0], dtype="<f4"),
        np.array([[0, 0, 0], [0, 1, 0]], dtype="<f4"),
        np.eye(4, dtype="<f4"),
    ]
    if tangents is not None:
        pieces.append(np.asarray(tangents, dtype="<f4"))
    data, views = bytearray(), []
    for piece in pieces:
        data += b"\0" * ((-len(data)) % 4)
        views.append({"buffer": 0, "byteOffset": len(data), "byteLength": piece.nbytes})
        data += piece.tobytes()
    views[3]["target"] = 34963
    for i in (0, 1, 2):
        views[i]["target"] = 34962
    accessors = [
        {
            "bufferView": 0,
            "componentType": 5126,
            "count": 4,
            "type": "VEC3",
            "min": positions.min(0).tolist(),
            "max": positions.max(0).tolist(),
        },
        {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"},
        {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"},
        {"bufferView": 3, "componentType": 5123, "count": 6, "type": "SCALAR"},
        {"bufferView": 4, "componentType": 5126, "count": 2, "type": "VEC3"},
        {"bufferView": 5, "componentType": 5126, "count": 2, "type": "SCALAR", "min": [0.0], "max": [1.0]},
        {"bufferView": 6, "componentType": 5126, "count": 2, "type": "VEC3"},
        {"bufferView": 7, "componentType": 5126, "count": 1, "type": "MAT4"},
    ]
    if tangents is not None:
        views[8]["target"] = 34962
        accessors.append({"bufferView": 8, "componentType": 5126, "count": 4, "type": "VEC4"})
    return bytes(data), views, accessors


def quad_tree(buffer_uri: str, byte_length: int, views, accessors, image_uri: str = "normal.png", tangents: bool = False) -> dict:
    attributes = {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}
    if tangents:
        attributes["TANGENT"] = 8
    return {
        "asset": {"version": "2.0", "generator": "tangentbake hardening tests"},
        "extensionsUsed": ["EXT_mesh_gpu_instancing", "KHR_texture_transform", "KHR_materials_clearcoat"],
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [
            {"mesh": 0, "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": 4}}}},
            {"name": "joint", "translation": [0.0, 0.0, 0.0]},
        ],
        "meshes": [{"name": "quad", "primitives": [{"attributes": attributes, "indices": 3, "material": 0}]}],
        "materials": [
            {
                "normalTexture": {"index": 0, "extensions": {"KHR_texture_transform": {"offset": [0.0, 0.0], "texCoord": 0}}},
                "extensions": {"KHR_materials_clearcoat": {"clearcoatFactor": 1.0, "clearcoatNormalTexture": {"index": 0}}},
            }
        ],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9729}],
        "images": [{"uri": image_uri}],
        "skins": [{"joints": [1], "inverseBindMatrices": 7}],
        "animations": [
            {"samplers": [{"input": 5, "output": 6}], "channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}}]}
        ],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"uri": buffer_uri, "byteLength": byte_length}],
    }


def make_asset(
    folder: Path,
    name: str = "model.gltf",
    *,
    buffer_uri: str = "quad.bin",
    image_uri: str = "normal.png",
    tangents=None,
    positions=QUAD_POSITIONS,
    edit=None,
) -> Path:
    """Write the quad asset (its .bin and PNG too) into ``folder``; ``edit(tree)`` may change it."""
    folder.mkdir(parents=True, exist_ok=True)
    data, views, accessors = _blob(tangents, positions)
    (folder / "quad.bin").write_bytes(data)
    if not (folder / "normal.png").exists():
        write_flat_normal_png(folder / "normal.png")
    tree = quad_tree(buffer_uri, len(data), views, accessors, image_uri, tangents is not None)
    if edit is not None:
        edit(tree)
    path = folder / name
    path.write_text(json.dumps(tree))
    return path


def data_uri(data: bytes, mime: str = "application/octet-stream") -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode()


def embedded_tree(**options) -> dict:
    """The quad with its buffer as a data: URI (no file beside it needed but the PNG)."""
    tangents = options.pop("tangents", None)
    data, views, accessors = _blob(tangents, options.pop("positions", QUAD_POSITIONS))
    return quad_tree(data_uri(data), len(data), views, accessors, tangents=tangents is not None, **options)


def write_json(path: Path, tree: dict | str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not (path.parent / "normal.png").exists():
        write_flat_normal_png(path.parent / "normal.png")
    path.write_text(tree if isinstance(tree, str) else json.dumps(tree))
    return path


# --- running and judging ------------------------------------------------------------------------


def bake(*args):
    return CliRunner().invoke(main, ["bake", *map(str, args)])


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def assert_refused(result, source: Path, out_folder: Path, problem: str, before: list[str] | None = None) -> str:
    """Exit 2, exactly one stderr line '<source>: <...problem...>', nothing in out_folder."""
    assert result.exit_code == 2, (result.exit_code, result.stderr, result.exception)
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and result.stderr.endswith("\n"), result.stderr
    prefix = f"tangentbake: error: {source}: "
    assert lines[0].startswith(prefix), (lines[0], prefix)
    assert problem in lines[0][len(prefix) :], (lines[0], problem)
    assert listing(out_folder) == (before or []), listing(out_folder)
    return lines[0][len(prefix) :]


def issues(report: dict) -> set[str]:
    return {m["code"] for m in report["messages"] if m["severity"] in (0, 1)}


def assert_no_new_issues(pairs) -> None:
    """Each (input, output): the output has no validator error or warning code its input lacks."""
    pairs = list(pairs)
    reports = validate_gltf(*[p for pair in pairs for p in pair])
    for i, (source, out) in enumerate(pairs):
        before, after = reports[2 * i], reports[2 * i + 1]
        new = issues(after) - issues(before)
        assert not new, (str(out), [m for m in after["messages"] if m["code"] in new][:5])


@pytest.fixture
def out(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    return folder


# --- 1. URIs: nothing outside the asset's folder is read, nothing outside OUT is written ---------


@pytest.fixture
def planted(tmp_path):
    """tmp/secret.bin (a valid quad buffer: reading it would succeed) and tmp/secret.png beside
    the asset folder tmp/asset, which holds deep/inner, link -> deep/inner, outlink -> tmp and
    the loop loop -> loop2 -> loop."""
    asset = tmp_path / "asset"
    make_asset(asset)
    shutil.copy(asset / "quad.bin", tmp_path / "secret.bin")
    shutil.copy(asset / "normal.png", tmp_path / "secret.png")
    (asset / "deep" / "inner").mkdir(parents=True)
    os.symlink(asset / "deep" / "inner", asset / "link")
    os.symlink(tmp_path, asset / "outlink")
    os.symlink(asset / "loop2", asset / "loop")
    os.symlink(asset / "loop", asset / "loop2")
    return tmp_path


def _escapes(root: Path, name: str) -> dict[str, str]:
    """Spellings of a URI for tmp/<name>, from tmp/asset, and the problem each must be refused with."""
    absolute = str(root / name)
    outside, not_relative = "points outside the asset's folder", "is not a relative path"
    return {
        f"../{name}": outside,
        f"%2e%2e/{name}": outside,
        f"%2E%2E%2F{name}": outside,
        f"..%2f{name}": outside,
        f"..\\{name}": outside,
        f"..%5C{name}": outside,
        f"deep/../../{name}": outside,
        f"deep/inner/../../../{name}": outside,
        # The OS would resolve link/.. to deep, inside the asset, and read tmp/asset/../<name>
        # from there; as a URI (dot segments first) it is ../<name>.
        f"link/../../{name}": outside,
        f"./link/../../../{name}": outside,
        f"outlink/{name}": outside,
        f"outlink%2F{name}": outside,
        absolute: outside,
        urllib_quote(absolute): outside,
        "\\" + absolute.lstrip("/").replace("/", "\\"): outside,
        "file://" + absolute: not_relative,
        "file:" + absolute: not_relative,
        f"http://localhost/{name}": not_relative,
        f"//localhost/{name}": not_relative,
        f"C:/{name}": not_relative,
        f"C%3A/{name}": outside,
        f"{name}%00.png": "holds a NUL byte",
        f"../{name}\n": "holds control characters",
    }


def urllib_quote(text: str) -> str:
    import urllib.parse

    return urllib.parse.quote(text, safe="")


@pytest.mark.parametrize("role", ["buffer", "image"])
def test_no_uri_spelling_reaches_a_file_beside_the_asset(planted, out, role):
    asset = planted / "asset"
    before = listing(planted)
    name = "secret.bin" if role == "buffer" else "secret.png"
    for uri, problem in _escapes(planted, name).items():
        key = "buffer_uri" if role == "buffer" else "image_uri"
        source = make_asset(asset, "escape.gltf", **{key: uri})
        # GLB output: the writer would embed the image it read; .gltf: it would copy it.
        for suffix in (".glb", ".gltf"):
            result = bake(source, "-o", out / f"model{suffix}")
            shown = assert_refused(result, source, out, problem)
            assert "\n" not in shown and f"{role} 0 URI" in shown, shown
        source.unlink()
    assert listing(planted) == before


def test_the_same_spellings_inside_the_asset_are_read(planted, out):
    """Dot segments, backslashes, percent-encoding and symlinks that stay inside are fine."""
    asset = planted / "asset"
    shutil.copy(asset / "quad.bin", asset / "deep" / "inner" / "q.bin")
    pairs = []
    for i, uri in enumerate(["deep/../quad.bin", "deep%2F..%2Fquad.bin", "deep\\inner\\q.bin", "link/q.bin", "./quad.bin"]):
        source = make_asset(asset, f"inside{i}.gltf", buffer_uri=uri)
        result = bake(source, "-o", out / f"inside{i}.glb", "-q")
        assert result.exit_code == 0, result.stderr
        np.testing.assert_array_equal(read_gltf(out / f"inside{i}.glb").primitives[0].positions, QUAD_POSITIONS)
        pairs.append((source, out / f"inside{i}.glb"))
    # The validator reads external files itself, and takes a backslash for part of a name.
    assert_no_new_issues(pairs[:2] + pairs[3:])


def test_symlink_then_dot_dots_cannot_place_a_gltf_copy_outside_out(planted, out):
    """An image URI through a symlinked folder and back up resolved inside the asset when read,
    while its copy went to OUT/link/../../<name>: outside OUT. Refused, nothing written anywhere."""
    asset = planted / "asset"
    uri = "link/../../" * 1 + "normal.png"
    assert (asset / "link" / ".." / ".." / "normal.png").resolve() == (asset / "normal.png").resolve()
    before = listing(planted)
    source = make_asset(asset, "image.gltf", image_uri=uri)
    result = bake(source, "-o", out / "model.gltf")
    assert_refused(result, source, out, f"image 0 URI '{uri}' points outside the asset's folder")
    deeper = "link/" + "../" * 12 + "tmp/normal.png"
    source = make_asset(asset, "image.gltf", image_uri=deeper)
    assert_refused(bake(source, "-o", out / "model.gltf"), source, out, "points outside the asset's folder")
    source.unlink()
    assert listing(planted) == before


@pytest.mark.parametrize("role", ["buffer", "image"])
def test_a_symlink_loop_is_one_line(planted, out, role):
    key = "buffer_uri" if role == "buffer" else "image_uri"
    source = make_asset(planted / "asset", "loop.gltf", **{key: "loop/quad.bin"})
    assert_refused(
        bake(source, "-o", out / "model.gltf"), source, out, f"{role} 0 URI 'loop/quad.bin' goes through a symlink loop"
    )


def test_a_symlink_in_out_that_leaves_it_is_not_written_through(tmp_path, out):
    asset = tmp_path / "asset"
    source = make_asset(asset, image_uri="tex/normal.png")
    (asset / "tex").mkdir()
    shutil.move(asset / "normal.png", asset / "tex" / "normal.png")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.symlink(elsewhere, out / "tex")
    result = bake(source, "-o", out / "model.gltf")
    assert result.exit_code == 2, result.stderr
    assert result.stderr == (
        f"tangentbake: error: {out / 'model.gltf'}: image URI 'tex/normal.png' would be copied "
        f"outside the output folder (through a symlink)\n"
    )
    assert listing(elsewhere) == [] and listing(out) == ["tex"]
    # A loop there is one line too, and a folder the copy needs is made (and kept) only on success.
    (out / "tex").unlink()
    os.symlink(out / "tex", out / "tex")
    result = bake(source, "-o", out / "model.gltf")
    assert result.exit_code == 2 and len(result.stderr.splitlines()) == 1 and "symlink loop" in result.stderr
    assert listing(out) == ["tex"]
    (out / "tex").unlink()
    assert bake(source, "-o", out / "model.gltf", "-q").exit_code == 0
    assert listing(out) == ["model.bin", "model.gltf", "tex", "tex/normal.png"]
    assert_no_new_issues([(source, out / "model.gltf")])


def test_an_image_uri_naming_the_outputs_own_file_is_refused(tmp_path, out):
    asset = tmp_path / "asset"
    source = make_asset(asset, image_uri="model.bin")
    shutil.copy(asset / "normal.png", asset / "model.bin")
    assert_refused(
        bake(source, "-o", out / "model.gltf"),
        out / "model.gltf",
        out,
        "image URI 'model.bin' names a file the output itself writes",
    )


def test_folders_made_for_image_copies_go_again_when_the_write_fails(tmp_path, out, monkeypatch):
    from tangentbake.gltf import writer

    asset = tmp_path / "asset"
    source = make_asset(asset, image_uri="a/b/normal.png")
    (asset / "a" / "b").mkdir(parents=True)
    shutil.copy(asset / "normal.png", asset / "a" / "b" / "normal.png")
    real = writer._copy_from

    def full(document, source, handle):
        real(document, source, handle)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(writer, "_copy_from", full)
    result = bake(source, "-o", out / "model.gltf")
    assert result.exit_code == 2 and len(result.stderr.splitlines()) == 1, result.stderr
    assert "No space left on device" in result.stderr and str(out / "a" / "b" / "normal.png") in result.stderr
    assert listing(out) == []


# --- 2./3. byteStride, offsets, counts and declared sizes ----------------------------------------


@pytest.mark.parametrize(
    "stride, problem",
    [
        (-65536, "/bufferViews/0/byteStride: -65536 is out of range (must be between 4 and 252)"),
        (-16777216, "/bufferViews/0/byteStride: -16777216 is out of range (must be between 4 and 252)"),
        (0, "/bufferViews/0/byteStride: 0 is out of range (must be between 4 and 252)"),
        (2, "/bufferViews/0/byteStride: 2 is out of range"),
        (256, "/bufferViews/0/byteStride: 256 is out of range"),
        (8, "/accessors/0: byteStride 8 of buffer view 0 does not fit its 12-byte elements"),
        (
            14,
            "/accessors/0: byteStride 14 of buffer view 0 does not fit its 12-byte elements (it must be at least that and a multiple of 4)",
        ),
        (12.0, "/bufferViews/0/byteStride: expected an integer, got the number 12.0"),
        ("12", "/bufferViews/0/byteStride: expected an integer, got a string"),
        (True, "/bufferViews/0/byteStride: expected an integer, got true"),
    ],
)
def test_bad_byte_stride_is_refused_before_any_read(tmp_path, out, stride, problem):
    tree = embedded_tree()
    tree["bufferViews"][0]["byteStride"] = stride
    source = write_json(tmp_path / "in" / "stride.gltf", tree)
    assert_refused(bake(source, "-o", out / "model.glb"), source, out, problem)


def test_a_padded_stride_is_read_element_by_element(tmp_path, out):
    padded = np.zeros((4, 4), dtype="<f4")
    padded[:, :3] = QUAD_POSITIONS
    padded[:, 3] = 1e30  # junk in the padding must not be read as coordinates

    def edit(tree):
        data = base64.b64decode(tree["buffers"][0]["uri"].split(",")[1])
        data = padded.tobytes() + data
        tree["buffers"][0] = {"uri": data_uri(data), "byteLength": len(data)}
        for view in tree["bufferViews"]:
            view["byteOffset"] = view.get("byteOffset", 0) + padded.nbytes
        tree["bufferViews"].append({"buffer": 0, "byteLength": padded.nbytes, "byteStride": 16, "target": 34962})
        tree["accessors"][0]["bufferView"] = len(tree["bufferViews"]) - 1

    tree = embedded_tree()
    edit(tree)
    source = write_json(tmp_path / "in" / "padded.gltf", tree)
    result = bake(source, "-o", out / "model.glb", "-q")
    assert result.exit_code == 0, result.stderr
    np.testing.assert_array_equal(read_gltf(out / "model.glb").primitives[0].positions, QUAD_POSITIONS)
    assert_no_new_issues([(source, out / "model.glb")])


def _set(tree, pointer: str, value):
    *parents, last = pointer.strip("/").split("/")
    node = tree
    for token in parents:
        node = node[int(token)] if isinstance(node, list) else node[token]
    node[int(last) if isinstance(node, list) else last] = value


LAYOUTS = {
    "offset past the view": (
        [("/accessors/0/byteOffset", 4)],
        "/accessors/0: 4 elements from byte 4 with stride 12 need 52 bytes; buffer view 0 has 48",
    ),
    "count past the view": (
        [("/accessors/0/count", 5)],
        "/accessors/0: 5 elements from byte 0 with stride 12 need 60 bytes; buffer view 0 has 48",
    ),
    "2^31 elements in a view": (
        [("/accessors/0/count", 2**31)],
        "/accessors/0: 2147483648 elements from byte 0 with stride 12 need 25769803776 bytes",
    ),
    "view past the buffer": (
        [("/bufferViews/0/byteLength", 10**12)],
        "/bufferViews/0: bytes 0..1000000000000 run past the end of buffer 0",
    ),
    "view offset past the buffer": (
        [("/bufferViews/3/byteOffset", 2**40)],
        "/bufferViews/3: bytes 1099511627776..1099511627788 run past the end of buffer 0",
    ),
    "negative offset": ([("/accessors/0/byteOffset", -12)], "/accessors/0/byteOffset: -12 is out of range (must be at least 0)"),
    "buffer longer than its data": ([("/buffers/0/byteLength", 10**9)], "buffer 0 is truncated"),
    # The validator cannot check misaligned data (its min/max); the writer lays views out
    # aligned, which would show a mismatch the input's report never had.
    "misaligned accessor": (
        [("/accessors/1/byteOffset", 2), ("/accessors/1/count", 3)],
        "/accessors/1: starts at byte 50 of its buffer, not a multiple of its 4-byte components (glTF 3.6.2.4)",
    ),
    "misaligned view": (
        [("/bufferViews/1/byteOffset", 49), ("/bufferViews/1/byteLength", 44)],
        "/accessors/1: starts at byte 49 of its buffer, not a multiple of its 4-byte components",
    ),
}


@pytest.mark.parametrize("case", list(LAYOUTS))
def test_accessors_and_views_must_fit_what_holds_them(tmp_path, out, case):
    edits, problem = LAYOUTS[case]
    tree = embedded_tree()
    for pointer, value in edits:
        _set(tree, pointer, value)
    source = write_json(tmp_path / "in" / "layout.gltf", tree)
    assert_refused(bake(source, "-o", out / "model.glb"), source, out, problem)


def _sparse_positions(tree, count: int, indices, values, index_type: int = 5125, accessor_count: int = 4):
    """POSITION as a sparse accessor (no bufferView) with the given substitutions."""
    indices = np.asarray(indices, dtype={5121: "u1", 5123: "<u2", 5125: "<u4"}[index_type])
    values = np.asarray(values, dtype="<f4").reshape(-1, 3)
    data = base64.b64decode(tree["buffers"][0]["uri"].split(",")[1])
    start = len(data) + (-len(data)) % 4
    data = data + b"\0" * (start - len(data)) + indices.tobytes()
    data += b"\0" * ((-len(data)) % 4)
    values_at = len(data)
    data += values.tobytes()
    tree["buffers"][0] = {"uri": data_uri(data), "byteLength": len(data)}
    tree["bufferViews"] += [
        {"buffer": 0, "byteOffset": start, "byteLength": indices.nbytes},
        {"buffer": 0, "byteOffset": values_at, "byteLength": values.nbytes},
    ]
    n = len(tree["bufferViews"])
    tree["accessors"][0] = {
        "componentType": 5126,
        "count": accessor_count,
        "type": "VEC3",
        "min": [0, 0, 0],
        "max": [1, 1, 0],
        "sparse": {
            "count": count,
            "indices": {"bufferView": n - 2, "componentType": index_type},
            "values": {"bufferView": n - 1},
        },
    }


def test_a_sparse_accessor_without_a_view_is_read(tmp_path, out):
    tree = embedded_tree()
    _sparse_positions(tree, 3, [1, 2, 3], QUAD_POSITIONS[1:])
    source = write_json(tmp_path / "in" / "sparse.gltf", tree)
    result = bake(source, "-o", out / "model.glb", "-q")
    assert result.exit_code == 0, result.stderr
    np.testing.assert_array_equal(read_gltf(out / "model.glb").primitives[0].positions, QUAD_POSITIONS)
    assert_no_new_issues([(source, out / "model.glb")])


def _zeros(tree, index: int, count: int) -> None:
    """Accessor ``index`` without its buffer view (all zeros), ``count`` elements."""
    del tree["accessors"][index]["bufferView"]
    tree["accessors"][index]["count"] = count


SIZES = {
    "2^31 elements of zeros": (
        lambda t: _zeros(t, 0, 2**31),
        "/accessors/0: 2147483648 VEC3 elements without a bufferView (24 GiB of zeros) is more than tangentbake accepts (256 MiB)",
    ),
    "2^31 MAT4 of zeros": (
        lambda t: _zeros(t, 7, 2**31),
        "/accessors/7: 2147483648 MAT4 elements without a bufferView (128 GiB of zeros)",
    ),
    "many accessors of zeros": (
        lambda t: t["accessors"].extend({"componentType": 5126, "count": 2**24, "type": "VEC3"} for _ in range(6)),
        "/accessors/13: accessors without a bufferView add up to more than tangentbake accepts (1 GiB)",
    ),
    "sparse count of 2^31": (
        lambda t: _sparse_positions(t, 2**31, [1], [[1, 0, 0]], accessor_count=2**31),
        "/accessors/0: 2147483648 VEC3 elements without a bufferView",
    ),
    "sparse count above the accessor's": (
        lambda t: _sparse_positions(t, 5, [0, 1, 2, 3, 4], np.zeros((5, 3))),
        "/accessors/0/sparse/count: 5 sparse values for an accessor of 4",
    ),
    "sparse values past their view": (
        lambda t: _sparse_positions(t, 3, [1, 2, 3], np.zeros((2, 3))),
        "/accessors/0/sparse/values: 3 elements from byte 0 run past the end of buffer view",
    ),
    "sparse indices past their view": (
        lambda t: _sparse_positions(t, 3, [1, 2], np.zeros((3, 3))),
        "/accessors/0/sparse/indices: 3 elements from byte 0 run past the end of buffer view",
    ),
    "sparse index out of range": (
        lambda t: _sparse_positions(t, 2, [1, 4], np.zeros((2, 3))),
        "/accessors/0/sparse/indices: sparse indices are out of range (the accessor has 4 elements)",
    ),
    "sparse index far out of range": (
        lambda t: _sparse_positions(t, 2, [1, 2**32 - 1], np.zeros((2, 3))),
        "/accessors/0/sparse/indices: sparse indices are out of range",
    ),
    "sparse indices decreasing": (
        lambda t: _sparse_positions(t, 2, [2, 1], np.zeros((2, 3))),
        "/accessors/0/sparse/indices: sparse indices are not strictly increasing",
    ),
    "sparse indices repeated": (
        lambda t: _sparse_positions(t, 2, [1, 1], np.zeros((2, 3))),
        "/accessors/0/sparse/indices: sparse indices are not strictly increasing",
    ),
    "sparse values misaligned": (
        lambda t: _sparse_positions(t, 1, [1], np.zeros((1, 3))) or _set(t, "/accessors/0/sparse/values/byteOffset", 2),
        "/accessors/0/sparse/values: starts at byte",
    ),
    "sparse signed indices": (
        lambda t: _sparse_positions(t, 1, [1], np.zeros((1, 3))) or _set(t, "/accessors/0/sparse/indices/componentType", 5122),
        "/accessors/0/sparse/indices/componentType: 5122 is not one of 5121, 5123, 5125",
    ),
}


@pytest.mark.parametrize("case", list(SIZES))
def test_declared_sizes_are_checked_before_allocating(tmp_path, out, case):
    edit, problem = SIZES[case]
    tree = embedded_tree()
    edit(tree)
    source = write_json(tmp_path / "in" / "sizes.gltf", tree)
    assert_refused(bake(source, "-o", out / "model.glb"), source, out, problem)


# --- 4. JSON hostility --------------------------------------------------------------------------


def _json_text(extras: str) -> str:
    """The embedded quad's JSON with '"extras": <extras>' spliced in as raw text."""
    text = json.dumps(embedded_tree())
    return text[:-1] + f', "extras": {extras}}}'


JSON_TEXTS = {
    "5000-digit integer": (_json_text('{"id": ' + "7" * 5000 + "}"), "/extras/id: an integer with 5000 digits is out of range"),
    "5000-digit negative integer": (
        _json_text("[-" + "7" * 5000 + "]"),
        "/extras/0: an integer with 5000 digits is out of range",
    ),
    "5000-digit count": (
        json.dumps(embedded_tree()).replace('"count": 6', '"count": ' + "6" * 5000),
        "/accessors/3/count: an integer with 5000 digits is out of range",
    ),
    "1e999": (_json_text('{"x": [1.0, 1e999]}'), "/extras/x/1: the number 1e999 is out of range"),
    "NaN": (_json_text('{"x": NaN}'), "/extras/x: NaN is not a JSON number"),
    "-Infinity": (_json_text('[{"x": -Infinity}]'), "/extras/0/x: -Infinity is not a JSON number"),
    "1500-deep arrays": (
        _json_text('{"deep": ' + "[" * 1500 + "]" * 1500 + "}"),
        "/extras/deep" + "/0" * 63 + ": nested more than 64 levels deep",
    ),
    "1500-deep objects": (
        _json_text('{"a~b/c": ' + '{"k": ' * 1500 + "1" + "}" * 1500 + "}"),
        "/extras/a~0b~1c" + "/k" * 63 + ": nested more than 64 levels deep",
    ),
    "100-deep arrays": (_json_text("[" * 100 + "]" * 100), "/extras" + "/0" * 64 + ": nested more than 64 levels deep"),
    "top level not an object": ("[1, 2]", "corrupt glTF JSON (the top level is not an object)"),
}


@pytest.mark.parametrize("case", list(JSON_TEXTS))
def test_hostile_json_text(tmp_path, out, case):
    text, problem = JSON_TEXTS[case]
    source = write_json(tmp_path / "in" / "hostile.gltf", text)
    assert_refused(bake(source, "-o", out / "model.glb"), source, out, problem)
    # The same JSON text as a GLB's JSON chunk.
    glb = tmp_path / "in" / "hostile.glb"
    blob = text.encode() + b" " * ((-len(text.encode())) % 4)
    chunks = len(blob).to_bytes(4, "little") + b"JSON" + blob
    glb.write_bytes(b"glTF" + (2).to_bytes(4, "little") + (12 + len(chunks)).to_bytes(4, "little") + chunks)
    assert_refused(bake(glb, "-o", out / "model.glb"), glb, out, problem)


def test_deep_but_allowed_extras_survive(tmp_path, out):
    tree = embedded_tree()
    deep = 1
    for _ in range(60):
        deep = [deep]
    big = int("9" * 300)
    tree["extras"] = {"deep": deep, "big": big, "small": 1e-300}
    source = write_json(tmp_path / "in" / "deep.gltf", tree)
    result = bake(source, "-o", out / "model.glb", "-q")
    assert result.exit_code == 0, result.stderr
    assert read_document(out / "model.glb").json["extras"] == {"deep": deep, "big": big, "small": 1e-300}
    assert_no_new_issues([(source, out / "model.glb")])


# (pointer, value, problem). Values of the wrong JSON type, out-of-range indices, in the core and
# in every extension the reader or writer follows.
MUTATIONS = [
    ("/meshes/0/primitives/0/attributes/POSITION", "0", "expected an index, got a string"),
    ("/meshes/0/primitives/0/attributes/POSITION", 0.0, "expected an index, got the number 0.0"),
    ("/meshes/0/primitives/0/attributes/POSITION", 1.5, "expected an index, got the number 1.5"),
    ("/meshes/0/primitives/0/attributes/POSITION", True, "expected an index, got true"),
    ("/meshes/0/primitives/0/attributes/POSITION", [0], "expected an index, got an array"),
    ("/meshes/0/primitives/0/attributes/POSITION", None, "expected an index, got null"),
    ("/meshes/0/primitives/0/attributes/POSITION", 99, "accessor 99 does not exist (the asset has 8)"),
    ("/meshes/0/primitives/0/attributes/POSITION", -1, "accessor -1 does not exist"),
    ("/meshes/0/primitives/0/attributes/COLOR_0", 2**70, "accessor 1180591620717411303424 does not exist"),
    ("/meshes/0/primitives/0/attributes", [0, 1], "expected an object, got an array"),
    ("/meshes/0/primitives/0/indices", 1.0, "expected an index, got the number 1.0"),
    ("/meshes/0/primitives/0/material", 1, "material 1 does not exist (the asset has 1)"),
    ("/meshes/0/primitives/0/mode", "4", "'4' is not one of 0, 1, 2, 3, 4, 5, 6"),
    ("/meshes/0/primitives/0/mode", 7, "7 is not one of"),
    ("/meshes/0/primitives/0/targets", {"POSITION": 0}, "expected an array, got an object"),
    ("/meshes/0/primitives/0/targets", [{"POSITION": 12}], "accessor 12 does not exist"),
    ("/meshes/0/primitives/0", "quad", "expected an object, got a string"),
    ("/meshes/0/primitives", {}, "expected an array, got an object"),
    ("/meshes/0/primitives", [], "expected at least 1 item(s), got 0"),
    ("/meshes/0", [], "expected an object, got an array"),
    ("/meshes", {"0": {}}, "expected an array, got an object"),
    ("/accessors/0/count", "4", "expected an integer, got a string"),
    ("/accessors/0/count", 4.0, "expected an integer, got the number 4.0"),
    ("/accessors/0/count", False, "expected an integer, got false"),
    ("/accessors/0/count", -1, "-1 is out of range (must be at least 0)"),
    ("/accessors/0/componentType", 5124, "5124 is not one of 5120, 5121, 5122, 5123, 5125, 5126"),
    ("/accessors/0/type", "VEC5", "'VEC5' is not one of"),
    ("/accessors/0/type", ["VEC3"], "an array is not one of"),
    ("/accessors/0/normalized", 1, "expected true or false, got the integer 1"),
    ("/accessors/0/min", [0, 0], "expected 3 items, got 2"),
    ("/accessors/0/max", [1, "1", 0], "expected a number, got a string"),
    ("/accessors/0/bufferView", 1.0, "expected an index, got the number 1.0"),
    ("/accessors/0/sparse", [], "expected an object, got an array"),
    ("/bufferViews/0/buffer", 7, "buffer 7 does not exist (the asset has 1)"),
    ("/bufferViews/0/byteOffset", -4, "-4 is out of range (must be at least 0)"),
    ("/bufferViews/0/target", 1, "1 is not one of 34962, 34963"),
    ("/buffers/0/byteLength", "120", "expected an integer, got a string"),
    ("/buffers/0/uri", 5, "expected a string, got the integer 5"),
    ("/buffers/0", None, "expected an object, got null"),
    ("/images/0/uri", {"path": "normal.png"}, "expected a string, got an object"),
    ("/images/0/bufferView", 0, "has both a uri and a bufferView"),
    ("/textures/0/source", 4, "image 4 does not exist (the asset has 1)"),
    ("/textures/0/sampler", 1.0, "expected an index, got the number 1.0"),
    ("/textures/0/extensions", {"EXT_texture_webp": {"source": 3}}, "image 3 does not exist"),
    ("/textures/0/extensions", {"KHR_texture_basisu": "normal.ktx2"}, "expected an object, got a string"),
    ("/samplers/0/wrapS", "REPEAT", "expected an integer, got a string"),
    ("/materials/0/normalTexture", 0, "expected an object, got the integer 0"),
    ("/materials/0/normalTexture/index", 5, "texture 5 does not exist (the asset has 1)"),
    ("/materials/0/normalTexture/index", "0", "expected an index, got a string"),
    ("/materials/0/normalTexture/texCoord", 1.0, "expected an integer, got the number 1.0"),
    ("/materials/0/normalTexture/texCoord", -1, "-1 is out of range"),
    ("/materials/0/normalTexture/extensions", [], "expected an object, got an array"),
    ("/materials/0/normalTexture/extensions/KHR_texture_transform", [1], "expected an object, got an array"),
    ("/materials/0/normalTexture/extensions/KHR_texture_transform/texCoord", "1", "expected an integer, got a string"),
    ("/materials/0/normalTexture/extensions/KHR_texture_transform/texCoord", True, "expected an integer, got true"),
    ("/materials/0/normalTexture/extensions/KHR_texture_transform/offset", [0, None], "expected a number, got null"),
    ("/materials/0/normalTexture/extensions/KHR_texture_transform/rotation", "0.5", "expected a number, got a string"),
    ("/materials/0/extensions/KHR_materials_clearcoat", "on", "expected an object, got a string"),
    ("/materials/0/extensions/KHR_materials_clearcoat/clearcoatNormalTexture/index", 9, "texture 9 does not exist"),
    ("/materials/0/extensions/KHR_materials_clearcoat/clearcoatTexture", {"index": 0.5}, "expected an index, got the number 0.5"),
    ("/materials/0/extensions/KHR_materials_anisotropy", {"anisotropyTexture": {"index": 3}}, "texture 3 does not exist"),
    ("/materials/0/extensions/KHR_materials_sheen", {"sheenColorTexture": {}}, "the required property 'index' is missing"),
    (
        "/materials/0/pbrMetallicRoughness",
        {"baseColorTexture": {"index": 0, "texCoord": "0"}},
        "expected an integer, got a string",
    ),
    ("/nodes/0/extensions/EXT_mesh_gpu_instancing/attributes/TRANSLATION", 42, "accessor 42 does not exist"),
    ("/nodes/0/extensions/EXT_mesh_gpu_instancing/attributes/TRANSLATION", "4", "expected an index, got a string"),
    ("/nodes/0/extensions/EXT_mesh_gpu_instancing/attributes", [4], "expected an object, got an array"),
    ("/nodes/0/extensions/EXT_mesh_gpu_instancing", {}, "the required property 'attributes' is missing"),
    ("/nodes/0/extensions/KHR_lights_punctual", {"light": 0}, "light 0 does not exist (the asset has 0)"),
    ("/nodes/0/mesh", 1, "mesh 1 does not exist (the asset has 1)"),
    ("/nodes/0/children", [0], "node 0 is its own child"),
    ("/nodes/0/children", [1, 1], "node 1 already is a child of node 0"),
    ("/nodes/0/children", [2], "node 2 does not exist (the asset has 2)"),
    ("/nodes/0/matrix", [1, 0, 0], "expected 16 items, got 3"),
    ("/nodes/0/translation", "0 0 0", "expected an array, got a string"),
    ("/nodes/1/skin", 0.0, "expected an index, got the number 0.0"),
    ("/scene", 3, "scene 3 does not exist (the asset has 1)"),
    ("/scenes/0/nodes", [0, "1"], "expected an index, got a string"),
    ("/extensionsUsed", [1], "expected a string, got the integer 1"),
    ("/extensionsRequired", "KHR_materials_clearcoat", "expected an array, got a string"),
    ("/extensionsRequired", [["KHR_draco_mesh_compression"]], "expected a string, got an array"),
    ("/skins/0/joints", [9], "node 9 does not exist"),
    ("/skins/0/joints", [], "expected at least 1 item(s), got 0"),
    ("/skins/0/inverseBindMatrices", 8, "accessor 8 does not exist"),
    ("/animations/0/channels/0/sampler", 3, "sampler 3 does not exist (the asset has 1)"),
    ("/animations/0/channels/0/target/node", 5, "node 5 does not exist"),
    ("/animations/0/samplers/0/input", 99, "accessor 99 does not exist"),
    ("/animations/0/samplers/0/output", "6", "expected an index, got a string"),
    ("/animations/0/samplers", {}, "expected an array, got an object"),
    ("/asset/version", 2.0, "expected a string, got the number 2.0"),
    ("/asset", "2.0", "not a glTF 2.0 asset (asset.version is missing)"),
]


@pytest.mark.parametrize("pointer, value, problem", MUTATIONS, ids=[f"{p}={v!r}"[:60] for p, v, _ in MUTATIONS])
def test_wrong_json_types_and_references(tmp_path, out, pointer, value, problem):
    tree = embedded_tree()
    _set(tree, pointer, value)
    source = write_json(tmp_path / "in" / "mutated.gltf", tree)
    shown = assert_refused(bake(source, "-o", out / "model.glb"), source, out, problem)
    if pointer != "/asset":  # that one is named by the version check, which reads first
        # The JSON pointer named is the value changed, one inside it, or the object holding it.
        named = shown.split(": ", 1)[0]
        assert named.startswith("/") and (named.startswith(pointer) or pointer.startswith(named + "/")), shown


def test_the_node_hierarchy_must_be_a_forest(tmp_path, out):
    tree = embedded_tree()
    tree["nodes"][0]["children"] = [1]
    tree["nodes"][1]["children"] = [0]
    source = write_json(tmp_path / "in" / "cycle.gltf", tree)
    assert_refused(bake(source, "-o", out / "model.glb"), source, out, "the node hierarchy has a cycle through node")


REQUIRED = [
    ("/accessors/0", "count"),
    ("/accessors/0", "componentType"),
    ("/accessors/0", "type"),
    ("/bufferViews/0", "buffer"),
    ("/bufferViews/0", "byteLength"),
    ("/buffers/0", "byteLength"),
    ("/meshes/0", "primitives"),
    ("/meshes/0/primitives/0", "attributes"),
    ("/materials/0/normalTexture", "index"),
    ("/skins/0", "joints"),
    ("/animations/0", "samplers"),
    ("/animations/0", "channels"),
    ("/animations/0/channels/0", "target"),
    ("/animations/0/channels/0/target", "path"),
    ("/animations/0/samplers/0", "input"),
    ("", "asset"),
]


@pytest.mark.parametrize("owner, key", REQUIRED, ids=[f"{o}/{k}" for o, k in REQUIRED])
def test_missing_required_properties(tmp_path, out, owner, key):
    tree = embedded_tree()
    node = tree
    for token in owner.strip("/").split("/") if owner else []:
        node = node[int(token)] if isinstance(node, list) else node[token]
    del node[key]
    source = write_json(tmp_path / "in" / "missing.gltf", tree)
    problem = f"{owner or 'the top level'}: the required property '{key}' is missing"
    if key == "asset":
        problem = "not a glTF 2.0 asset (asset.version is missing)"
    assert_refused(bake(source, "-o", out / "model.glb"), source, out, problem)


def test_reader_refuses_attributes_the_writer_could_not_regather(tmp_path, out):
    # A COLOR_0 with fewer values than vertices: the writer gathers it through the new vertex
    # order when vertices are split, and indexed past its end.
    tree = embedded_tree()
    tree["accessors"].append({"bufferView": 4, "componentType": 5126, "count": 2, "type": "VEC3"})
    tree["meshes"][0]["primitives"][0]["attributes"]["COLOR_0"] = 8
    source = write_json(tmp_path / "in" / "short.gltf", tree)
    assert_refused(
        bake(source, "-o", out / "model.glb"), source, out, "mesh 0 'quad' primitive 0: COLOR_0 has 2 values for 4 vertices"
    )
    tree = embedded_tree()
    tree["meshes"][0]["primitives"][0]["targets"] = [{"POSITION": 4}]
    source = write_json(tmp_path / "in" / "short.gltf", tree)
    assert_refused(bake(source, "-o", out / "model.glb"), source, out, "morph target 0 POSITION has 2 values for 4 vertices")
    # Float indices would be truncated to integers silently.
    tree = embedded_tree()
    tree["meshes"][0]["primitives"][0]["indices"] = 5
    source = write_json(tmp_path / "in" / "float.gltf", tree)
    assert_refused(
        bake(source, "-o", out / "model.glb"), source, out, "the indices accessor must hold unsigned byte, short or int scalars"
    )


def test_the_writer_survives_what_the_reader_accepts(tmp_path, out):
    """'bufferView' keys in extras and in an unknown extension are not buffer view references
    the writer renumbers (it used to follow every such key, and crash on an out-of-range one)."""
    tree = embedded_tree()
    tree["extras"] = {"bufferView": 99, "nested": [{"bufferView": "x"}]}
    tree["meshes"][0]["extras"] = {"bufferView": 2}
    source = write_json(tmp_path / "in" / "extras.gltf", tree)
    unknown = embedded_tree()
    unknown["extensionsUsed"].append("VENDOR_payload")
    unknown["nodes"][1]["extensions"] = {"VENDOR_payload": {"bufferView": 4, "accessor": 5}}
    unknown_source = write_json(tmp_path / "in" / "unknown.gltf", unknown)
    for path, name in ((source, "extras"), (unknown_source, "unknown")):
        for suffix in (".glb", ".gltf"):
            result = bake(path, "-o", out / f"{name}{suffix}", "--replace-tangents", "-q")
            assert result.exit_code == 0, result.stderr
    assert read_document(out / "extras.glb").json["extras"] == tree["extras"]
    assert read_document(out / "extras.gltf").json["meshes"][0]["extras"] == {"bufferView": 2}
    written = read_document(out / "unknown.glb")
    # With an extension whose references are unknown, views and accessors keep their numbers.
    assert written.json["nodes"][1]["extensions"] == unknown["nodes"][1]["extensions"]
    assert bytes(read_accessor(written, 4).astype("<f4").tobytes()) == np.array([[0, 0, 0], [2, 0, 0]], "<f4").tobytes()
    assert_no_new_issues(
        [
            (source, out / "extras.glb"),
            (source, out / "extras.gltf"),
            (unknown_source, out / "unknown.glb"),
            (unknown_source, out / "unknown.gltf"),
        ]
    )


# --- 5. no silent junk on write ------------------------------------------------------------------


def _obj(path: Path, x: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"v 0 0 0\nv {x} 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\n")
    return path


def test_coordinates_beyond_float32_are_refused_not_written_as_inf(tmp_path, out):
    source = _obj(tmp_path / "in" / "huge.obj", "1e39")
    problem = assert_refused(bake(source, "-o", out / "model.glb"), source, out, "mesh 0")
    assert "float32" in problem
    # The largest float32 itself is still written, exactly.
    source = _obj(tmp_path / "in" / "largest.obj", "3.4028234663852886e38")
    result = bake(source, "-o", out / "model.glb", "-q")
    assert result.exit_code == 0, result.stderr
    assert read_gltf(out / "model.glb").primitives[0].positions.max() == float(np.finfo(np.float32).max)


def test_the_writer_refuses_floats_that_overflow_float32_whoever_calls_it(tmp_path, out):
    """The loaders refuse such input too; the writer is the last line for any caller."""
    from tangentbake.gltf.writer import write_asset
    from tangentbake.mesh import Asset, Primitive

    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float64)
    tangents = np.tile([1.0, 0, 0, 1], (3, 1))
    for field, value, semantic in (
        ("positions", positions * [[1e39, 1, 1]], "POSITION"),
        ("uvs", np.array([[0, 0], [-4e38, 0], [0, 1]]), "TEXCOORD_0"),
    ):
        primitive = Primitive(
            positions=positions,
            faces=np.array([[0, 1, 2]]),
            normals=np.tile([0.0, 0, 1], (3, 1)),
            uvs=positions[:, :2],
            tangents=tangents,
            name="mesh 0",
        ).with_(**{field: value})
        with pytest.raises(InputError) as caught:
            write_asset(Asset(path="in.obj", primitives=[primitive]), [primitive], out / "model.glb", [{}])
        largest = "1e+39" if semantic == "POSITION" else "4e+38"
        assert str(caught.value) == (
            f"in.obj: mesh 0 {semantic} holds 1 values beyond the float32 range (largest magnitude "
            f"{largest}); glTF stores them as float32"
        )
        assert listing(out) == []


def test_data_uri_images_move_into_the_glb_binary_chunk(tmp_path, out):
    png = tmp_path / "normal.png"
    write_flat_normal_png(png)
    tree = embedded_tree(image_uri=data_uri(png.read_bytes(), "image/png"))
    source = write_json(tmp_path / "in" / "embedded.gltf", tree)
    for suffix in (".glb", ".gltf"):
        result = bake(source, "-o", out / f"model{suffix}", "-q")
        assert result.exit_code == 0, result.stderr
    glb = read_document(out / "model.glb")
    image = glb.json["images"][0]
    assert "uri" not in image and image["mimeType"] == "image/png"
    from tangentbake.gltf.document import buffer_view_bytes

    assert bytes(buffer_view_bytes(glb, image["bufferView"])) == png.read_bytes()
    assert read_document(out / "model.gltf").json["images"] == tree["images"]  # a .gltf may keep it
    # A GLB that kept the data: URI gets DATA_URI_GLB (a warning); the input's one warning is
    # the TANGENT it lacks.
    reports = validate_gltf(out / "model.glb", out / "model.gltf")
    assert all(report["errors"] == 0 and report["warnings"] == 0 for report in reports), [r["messages"][:3] for r in reports]


def _jpeg() -> bytes:
    import OpenImageIO as oiio

    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"tangentbake-hardening-{os.getpid()}.jpg"
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(4, 4, 3, "uint8"))
    out.write_image(np.full((4, 4, 3), (128, 128, 255), dtype=np.uint8))
    out.close()
    data = path.read_bytes()
    path.unlink()
    return data


def test_embedded_images_get_the_mime_type_of_their_bytes(tmp_path, out):
    """A data: URI's header (or a file's suffix) may lie; the GLB names what the bytes are."""
    tree = embedded_tree(image_uri=data_uri(_jpeg(), "image/png"))
    source = write_json(tmp_path / "in" / "jpeg.gltf", tree)
    result = bake(source, "-o", out / "model.glb", "-q")
    assert result.exit_code == 0, result.stderr
    assert read_document(out / "model.glb").json["images"][0]["mimeType"] == "image/jpeg"
    assert_no_new_issues([(source, out / "model.glb")])


@pytest.mark.parametrize("payload", [b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff\xe0\x00\x10JFIF", b"not an image at all"])
def test_bytes_that_are_no_image_are_not_embedded_in_a_glb(tmp_path, out, payload):
    tree = embedded_tree(image_uri=data_uri(payload, "image/png"))
    source = write_json(tmp_path / "in" / "junk.gltf", tree)
    assert_refused(
        bake(source, "-o", out / "model.glb"),
        source,
        out,
        f"image 0 (a data: URI) holds no complete PNG, JPEG, WebP, KTX2, AVIF or DDS header ({len(payload)} bytes); cannot embed it in the GLB",
    )
    (source.parent / "junk.png").write_bytes(payload)
    source = write_json(tmp_path / "in" / "junkfile.gltf", embedded_tree(image_uri="junk.png"))
    assert_refused(bake(source, "-o", out / "model.glb"), source, out, "image 0 file 'junk.png' holds no complete PNG")
    # A .gltf output keeps the image as the input had it.
    result = bake(source, "-o", out / "model.gltf", "-q")
    assert result.exit_code == 0, result.stderr
    assert (out / "junk.png").read_bytes() == payload


@pytest.mark.parametrize(
    "case, tangents, reason",
    [
        ("non-unit", np.tile([2.0, 0, 0, 1], (4, 1)), "4 non-unit tangents"),
        ("slightly off unit", np.tile([1.0 + 1e-4, 0, 0, 1], (4, 1)), "4 non-unit tangents"),
        ("zero", np.tile([0.0, 0, 0, 1], (4, 1)), "4 non-unit tangents"),
        ("nan", np.array([[1, 0, 0, 1], [np.nan, 0, 0, 1], [1, 0, 0, 1], [1, 0, 0, 1]]), "non-finite values"),
        ("w not +-1", np.tile([1.0, 0, 0, 0.5], (4, 1)), "w not +-1"),
        (
            "w differs inside a triangle",
            np.array([[1, 0, 0, 1], [1, 0, 0, -1], [1, 0, 0, 1], [1, 0, 0, 1]]),
            "w differs inside a triangle",
        ),
    ],
)
def test_a_kept_tangent_that_breaks_the_output_contract_is_rebaked(tmp_path, out, case, tangents, reason):
    tree = embedded_tree(tangents=tangents)
    source = write_json(tmp_path / "in" / "tangents.gltf", tree)
    result = bake(source, "-o", out / "model.glb", "--json", "-q")
    assert result.exit_code == 0, result.stderr
    summary = json.loads(result.stdout)
    report = summary["primitives"][0]
    assert report["status"] == "baked" and reason in report["rebaked"], report
    assert summary["totals"]["kept_primitives"] == 0
    baked = read_gltf(out / "model.glb").primitives[0]
    np.testing.assert_allclose(baked.tangents, np.tile([1.0, 0, 0, 1], (len(baked.tangents), 1)), atol=1e-6)
    assert_no_new_issues([(source, out / "model.glb")])


def test_a_tangent_that_meets_the_contract_is_kept_byte_for_byte(tmp_path, out):
    tree = embedded_tree(tangents=QUAD_TANGENTS)
    source = write_json(tmp_path / "in" / "tangents.gltf", tree)
    result = bake(source, "-o", out / "model.glb", "--json", "-q")
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)["primitives"][0]
    assert report["status"] == "kept" and "rebaked" not in report
    written = read_document(out / "model.glb")
    index = written.json["meshes"][0]["primitives"][0]["attributes"]["TANGENT"]
    assert read_accessor(written, index).astype("<f4").tobytes() == QUAD_TANGENTS.tobytes()


# --- 6. output names and folders ----------------------------------------------------------------


def test_an_output_name_too_long_for_the_file_system(tmp_path, out):
    source = make_asset(tmp_path / "asset")
    limit = os.pathconf(out, "PC_NAME_MAX")
    for suffix in (".glb", ".gltf"):
        target = out / ("n" * (limit + 1 - len(suffix)) + suffix)
        result = bake(source, "-o", target)
        assert result.exit_code == 2, result.stderr
        assert result.stderr == (
            f"tangentbake: error: {target}: cannot write (the file name is {limit + 1} bytes; the file system allows {limit})\n"
        )
        assert listing(out) == []


def test_an_output_name_at_the_limit_is_written_and_no_temporary_is_left(tmp_path, out):
    """The temporary name carries a prefix of the output's name: never longer than the system allows."""
    source = make_asset(tmp_path / "asset")
    limit = os.pathconf(out, "PC_NAME_MAX")
    name = "n" * (limit - len(".gltf"))
    result = bake(source, "-o", out / f"{name}.gltf", "-q")
    assert result.exit_code == 0, result.stderr
    assert listing(out) == sorted([f"{name}.bin", f"{name}.gltf", "normal.png"])


def test_a_folder_where_a_sidecar_goes_leaves_nothing_behind(tmp_path, out):
    source = make_asset(tmp_path / "asset")
    (out / "model.bin").mkdir()
    result = bake(source, "-o", out / "model.gltf")
    assert (
        result.exit_code == 2
        and result.stderr == f"tangentbake: error: {out / 'model.bin'}: cannot write (a folder of that name exists)\n"
    )
    assert listing(out) == ["model.bin"]


def _bake_without_privileges(args):
    """`tangentbake bake` in a process that folder permissions bind: as root, one whose
    capabilities (the right to write anywhere) are dropped by setpriv."""
    command = [sys.executable, "-m", "tangentbake", "bake", *map(str, args)]
    if os.geteuid() == 0:
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root without setpriv: folder permissions cannot bind")
        command = [setpriv, "--bounding-set=-all", "--inh-caps=-all", "--", *command]
    return subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_an_output_folder_that_cannot_be_written(tmp_path):
    source = make_asset(tmp_path / "asset")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    for suffix in (".glb", ".gltf"):
        result = _bake_without_privileges([source, "-o", locked / f"model{suffix}"])
        assert result.returncode == 2, result.stderr
        target = locked / (f"model{suffix}" if suffix == ".glb" else "model.bin")
        assert result.stderr == f"tangentbake: error: {target}: cannot write (Permission denied)\n"
        assert result.stdout == "" and listing(locked) == []


def test_outputs_get_the_users_umask(tmp_path, out):
    source = make_asset(tmp_path / "asset")
    previous = os.umask(0o027)
    try:
        result = bake(source, "-o", out / "model.gltf", "-q")
    finally:
        os.umask(previous)
    assert result.exit_code == 0, result.stderr
    assert {p.name: p.stat().st_mode & 0o777 for p in out.iterdir()} == {
        "model.gltf": 0o640,
        "model.bin": 0o640,
        "normal.png": 0o640,
    }


# --- 7. control characters never split the one-line error ----------------------------------------


def test_control_characters_in_file_names_and_uris_stay_on_one_line(tmp_path, out):
    folder = tmp_path / "in\nside"
    source = make_asset(folder, "evil\r\nname\u2028.gltf", buffer_uri="lost%0A%0Dfile%E2%80%A8.bin")
    result = bake(source, "-o", out / "model.glb")
    assert result.exit_code == 2
    shown_source = str(source).replace("\n", "\\n").replace("\r", "\\r").replace("\u2028", "\\u2028")
    assert result.stderr == f"tangentbake: error: {shown_source}: buffer 0 file 'lost\\n\\rfile\\u2028.bin' not found\n"
    assert listing(out) == []
    error = InputError("a\nb\x1b[31m", "c\td\x85\udcff")
    assert str(error) == "a\\nb\\x1b[31m: c\\td\\x85\\udcff" and error.path == "a\nb\x1b[31m"


def test_mesh_names_with_newlines_stay_on_one_line_in_reports(tmp_path, out):
    tree = embedded_tree()
    tree["meshes"][0]["name"] = "evil\nname"
    source = write_json(tmp_path / "in" / "named.gltf", tree)
    result = bake(source, "-o", out / "model.glb", "--json")
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["primitives"][0]["name"] == "mesh 0 'evil\\nname' primitive 0"
    assert len(result.stderr.splitlines()) == 1


def test_a_rebaked_tangent_is_said_on_stderr(tmp_path, out):
    source = write_json(tmp_path / "in" / "tangents.gltf", embedded_tree(tangents=np.tile([2.0, 0, 0, 1], (4, 1))))
    result = bake(source, "-o", out / "model.glb")
    assert result.exit_code == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if "re-baked TANGENT" in line]
    assert len(lines) == 1 and "4 non-unit tangents" in lines[0]
