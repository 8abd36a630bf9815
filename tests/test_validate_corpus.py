"""validate on every correct real asset the project has, and on the known-bad maps made from them.

* Every real normal map (Avocado, Box With Spaces, and the maps embedded in NormalTangentTest and
  AnisotropyRotationTest, extracted here) alone, and every glTF that uses one as a whole: no
  error-level finding.
* The damaged copies users ship, made here from each real map (reduced to 512 px so the module
  stays fast; the reduced map itself must pass too): green flipped (1 - G), the sRGB curve
  applied to the linear map (and its inverse), and the map converted to object space by
  decoding every texel through its mesh's tangent frames: each caught with its code.
* The tool's own output: every mesh fixture (glTF, GLB, OBJ) baked with both methods and
  validated: no error-level finding (a fresh MikkTSpace bake once failed TANGENT_SIGN_MISMATCH).
"""

from __future__ import annotations

import copy
import hashlib
import json
import pickle
import shutil
import struct
from dataclasses import replace
from pathlib import Path

import normalmap_fixtures as F
import numpy as np
import pytest
from helpers import FIXTURES

from tangentbake.bake.options import BakeOptions, TangentOptions
from tangentbake.bake.run import bake_file
from tangentbake.gltf.reader import read_gltf
from tangentbake.tangents import bake_tangents
from tangentbake.uvraster import claims
from tangentbake.validate import run as validate_run
from tangentbake.validate import validate_file

REDUCED = 512
GLTFS = {
    "Avocado": FIXTURES / "Avocado" / "Avocado.gltf",
    "BoxWithSpaces": FIXTURES / "BoxWithSpaces" / "Box With Spaces.gltf",
    "NormalTangentTest": FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb",
    "AnisotropyRotationTest": FIXTURES / "AnisotropyRotationTest" / "AnisotropyRotationTest.glb",
}
# Real maps whose relief is two-dimensional: their green convention is decidable (OpenGL, as
# glTF requires). AnisotropyRotationTest's map is 2048 x 1, a 1-D height profile: undecidable.
TWO_D = ("Avocado", "BoxWithSpaces", "NormalTangentTest")


# --- reading the assets ourselves (not through the code under test) ------------------------------


def gltf_parts(path: Path):
    """(JSON tree, BIN chunk or None) of a .gltf or .glb."""
    data = path.read_bytes()
    if path.suffix.lower() != ".glb":
        return json.loads(data), None
    offset, tree, binary = 12, None, None
    while offset < len(data):
        length, kind = struct.unpack_from("<II", data, offset)
        chunk = data[offset + 8 : offset + 8 + length]
        if kind == 0x4E4F534A:
            tree = json.loads(chunk)
        elif kind == 0x004E4942:
            binary = chunk
        offset += 8 + length
    return tree, binary


def normal_image(path: Path) -> tuple[int, bytes, str | None]:
    """(image index, PNG bytes, file name if external) of the one image the materials use as
    normalTexture."""
    tree, binary = gltf_parts(path)
    sources = {tree["textures"][m["normalTexture"]["index"]]["source"] for m in tree["materials"] if "normalTexture" in m}
    assert len(sources) == 1, sources
    index = sources.pop()
    image = tree["images"][index]
    if "uri" in image:
        from urllib.parse import unquote

        name = unquote(image["uri"])
        return index, (path.parent / name).read_bytes(), name
    view = tree["bufferViews"][image["bufferView"]]
    start = view.get("byteOffset", 0)
    return index, binary[start : start + view["byteLength"]], None


def glb_with_image(source: Path, index: int, png: bytes, target: Path) -> Path:
    """A copy of a GLB whose images[index] holds ``png`` (appended to the BIN chunk)."""
    tree, binary = gltf_parts(source)
    binary = bytearray(binary) + b"\0" * ((-len(binary)) % 4)
    tree["bufferViews"].append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(png)})
    tree["images"][index] = {"bufferView": len(tree["bufferViews"]) - 1, "mimeType": "image/png"}
    binary += png + b"\0" * ((-len(png)) % 4)
    tree["buffers"][0]["byteLength"] = len(binary)
    text = json.dumps(tree).encode()
    text += b" " * ((-len(text)) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + bytes(binary)
    target.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
    return target


def gltf_with_image(source: Path, name: str, png: bytes, folder: Path) -> Path:
    """A copy of a .gltf (its .bin and other images too: a missing one is an error finding) whose
    normal-map file ``name`` holds ``png``."""
    from urllib.parse import unquote

    tree, _ = gltf_parts(source)
    for item in tree["buffers"] + tree.get("images", []):
        uri = item.get("uri")
        if uri and not uri.startswith("data:") and unquote(uri) != name:
            (folder / unquote(uri)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(source.parent / unquote(uri), folder / unquote(uri))
    shutil.copy(source, folder / source.name)
    (folder / name).write_bytes(png)
    return folder / source.name


def read_codes(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    spec = image.spec()
    pixels = np.asarray(image.read_image(0, 0, 0, 3, "uint8")).reshape(spec.height, spec.width, 3)
    image.close()
    return pixels


def png_bytes(codes: np.ndarray, folder: Path, name: str) -> bytes:
    return F.write_image(folder / name, codes).read_bytes()


def reduce(codes: np.ndarray, size: int) -> np.ndarray:
    """Box-filtered, renormalized and re-encoded to size x size (a smaller map, still correct)."""
    factor = codes.shape[0] // size
    if factor <= 1:
        return codes
    n = 2.0 * codes.astype(np.float64) / 255.0 - 1.0
    h, w = size * factor, codes.shape[1] // factor * factor
    n = n[:h, :w].reshape(size, factor, w // factor, factor, 3).mean(axis=(1, 3))
    return F.encode(n / np.linalg.norm(n, axis=-1, keepdims=True))


def object_space(codes: np.ndarray, path: Path) -> np.ndarray:
    """The map decoded through its mesh's frames: N, T, w interpolated at each covered texel
    centre (barycentrics in UV), n_object = T x + (w N x T) y + N z. MikkTSpace tangents where
    the file has none, as renderers generate them. Texels no triangle covers are left as they
    are (the glTF-level check only looks at island texels)."""
    h, w = codes.shape[:2]
    n = 2.0 * codes.astype(np.float64) / 255.0 - 1.0
    out = n.reshape(-1, 3).copy()
    for primitive in read_gltf(path).primitives:
        if primitive.tangents is None:
            primitive = bake_tangents(primitive, TangentOptions(method="mikktspace"))
        corners = primitive.uvs[primitive.faces]
        parts = list(claims(corners, w, h))  # every claim: where faces are stacked, the last written wins
        texel = np.concatenate([np.zeros(0, np.int64)] + [t for t, _ in parts])
        owner = np.concatenate([np.zeros(0, np.int64)] + [o for _, o in parts])
        corners = corners - np.floor(corners.mean(axis=1, keepdims=True))
        y, x = np.divmod(texel, w)
        a, b, c = corners[owner, 0], corners[owner, 1], corners[owner, 2]
        q = np.stack([(x + 0.5) / w, (y + 0.5) / h], axis=1)
        q -= np.round(q - (a + b + c) / 3.0)  # the tile the triangle was rasterized in
        e1, e2, e = b - a, c - a, q - a
        det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
        l1 = (e[:, 0] * e2[:, 1] - e2[:, 0] * e[:, 1]) / det
        l2 = (e1[:, 0] * e[:, 1] - e[:, 0] * e1[:, 1]) / det
        weights = np.stack([1.0 - l1 - l2, l1, l2], axis=1)[:, :, None]
        face = primitive.faces[owner]
        normal = (weights * primitive.normals[face]).sum(axis=1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        tangent = (weights * primitive.tangents[face, :3]).sum(axis=1)
        tangent -= normal * np.sum(tangent * normal, axis=1, keepdims=True)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        bitangent = primitive.tangents[face[:, 0], 3:4] * np.cross(normal, tangent)
        t = n.reshape(-1, 3)[texel]
        o = tangent * t[:, :1] + bitangent * t[:, 1:2] + normal * t[:, 2:3]
        out[texel] = o / np.linalg.norm(o, axis=1, keepdims=True)
    return F.encode(out.reshape(h, w, 3))


def errors(report) -> list[str]:
    assert report.input_errors == [], report.input_errors
    return sorted(f.code for f in report.findings if f.severity == "error")


def green_verdicts(report) -> list[str]:
    return [image["green"]["verdict"] for image in report.images if "green" in image]


# --- the real maps ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_maps(tmp_path_factory):
    """{asset: (path of the map as a file, its 8-bit codes)}; embedded maps written out."""
    folder = tmp_path_factory.mktemp("real")
    maps = {}
    for name, asset in GLTFS.items():
        _, data, file_name = normal_image(asset)
        path = asset.parent / file_name if file_name else folder / f"{name}_normal.png"
        if not file_name:
            path.write_bytes(data)
        maps[name] = (path, read_codes(path))
    return maps


@pytest.mark.parametrize("name", sorted(GLTFS))
def test_real_map_alone_has_no_error(real_maps, name):
    path, _ = real_maps[name]
    report = validate_file(path)
    assert errors(report) == [], [f.message for f in report.findings if f.severity == "error"]
    assert green_verdicts(report) == (["gl"] if name in TWO_D else ["inconclusive"])
    assert report.images[0]["z"]["into_surface_fraction"] == 0.0 and report.images[0]["decoding"] == "standard"


@pytest.mark.parametrize("name", sorted(GLTFS))
def test_real_gltf_as_a_whole_has_no_error(name):
    report = validate_file(GLTFS[name])
    assert errors(report) == [], [f.message for f in report.findings if f.severity == "error"]
    assert len(report.images) == 1 and report.images[0]["texels_checked"] > 0
    assert green_verdicts(report) == (["gl"] if name in TWO_D else ["inconclusive"])


# --- known-bad maps made from each real one ----------------------------------------------------


@pytest.fixture(scope="module")
def reduced_maps(real_maps):
    return {name: reduce(codes, REDUCED) for name, (_, codes) in real_maps.items()}


@pytest.mark.parametrize("name", sorted(GLTFS))
@pytest.mark.parametrize(
    "damage, code",
    [
        (None, None),
        ("green_flipped", "NORMALMAP_GREEN_FLIPPED"),
        ("srgb_encoded", "NORMALMAP_GAMMA_ENCODED"),
        ("srgb_decoded", "NORMALMAP_GAMMA_DECODED"),
    ],
)
def test_damaged_copies_are_caught(tmp_path, reduced_maps, name, damage, code):
    codes = reduced_maps[name] if damage is None else F.damage(reduced_maps[name], damage)
    report = validate_file(F.write_image(tmp_path / f"{name}-{damage}.png", codes))
    if damage == "green_flipped" and name not in TWO_D:
        # A 1-D profile has no cross derivative (and this one's green is 127/128 throughout):
        # flipping it changes nothing the pixels can show, so there is nothing to catch.
        assert errors(report) == [] and green_verdicts(report) == ["inconclusive"]
        return
    assert errors(report) == ([] if code is None else [code])
    if damage is None or damage.startswith("srgb"):
        assert green_verdicts(report) == (["gl"] if name in TWO_D else ["inconclusive"])


@pytest.mark.parametrize("name", TWO_D)
def test_map_converted_to_object_space_is_caught(tmp_path, reduced_maps, name):
    asset = GLTFS[name]
    index, _, file_name = normal_image(asset)
    tangent = reduced_maps[name]
    converted = object_space(tangent, asset)
    for kind, codes in (("tangent", tangent), ("object", converted)):
        folder = tmp_path / kind
        folder.mkdir()
        png = png_bytes(codes, folder, "map.png")
        copy_ = (
            glb_with_image(asset, index, png, folder / asset.name)
            if file_name is None
            else gltf_with_image(asset, file_name, png, folder)
        )
        report = validate_file(copy_)
        if kind == "tangent":
            # The reduced map in the asset's place: still correct, so what follows is the conversion's doing.
            assert errors(report) == [] and green_verdicts(report) == ["gl"]
        else:
            assert errors(report) == ["NORMALMAP_OBJECT_SPACE"]
            assert report.images[0]["z"]["into_surface_fraction"] > 0.05
        # The map alone (background texels left tangent-flat) gives the same answer.
        alone = validate_file(folder / "map.png")
        assert errors(alone) == ([] if kind == "tangent" else ["NORMALMAP_OBJECT_SPACE"])


def test_synthetic_sphere_object_space_map_is_caught(tmp_path):
    report = validate_file(F.write_image(tmp_path / "sphere.png", F.encode(F.object_space_map(256))))
    assert errors(report) == ["NORMALMAP_OBJECT_SPACE"]


# --- the tool's own fresh output ---------------------------------------------------------------


def bunny_obj(folder: Path) -> Path:
    """The Stanford bunny with the UVs of its stored xatlas unwrap (golden/mikktspace), as an
    OBJ: the fixture itself has no UVs, and unwrapping it twice here would cost more than the
    rest of this test (the unwrap has its own tests)."""
    stored = np.load(FIXTURES / "golden" / "mikktspace" / "StanfordBunny.npz")
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in stored["positions"].tolist()]
    lines += [f"vt {u:.9g} {1.0 - v:.9g}" for u, v in stored["uvs"].tolist()]
    lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in stored["normals"].tolist()]
    lines += ["f " + " ".join(f"{i}/{i}/{i}" for i in face) for face in (stored["faces"].astype(np.int64) + 1)]
    path = folder / "stanford-bunny-unwrapped.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


MESH_FIXTURES = sorted(p for pattern in ("*/*.gltf", "*/*.glb", "*/*.obj") for p in FIXTURES.glob(pattern))


def test_every_mesh_fixture_is_in_the_bake_list():
    names = {p.name for p in MESH_FIXTURES}
    assert {
        "Avocado.gltf",
        "Box With Spaces.gltf",
        "Cube.gltf",
        "NormalTangentTest.glb",
        "AnisotropyRotationTest.glb",
        "TextureTransformTest.gltf",
        "spot_triangulated.obj",
        "stanford-bunny.obj",
    } <= names


@pytest.fixture(scope="module", autouse=True)
def shared_image_checks():
    """check_normal_map memoized on all of its inputs but the names (the image's and the location
    fields every finding carries, which are put back): a fresh bake embeds the asset's image bytes
    and keeps its UVs, so its map check is the asset's, already made above, instead of another
    pass over a 2048^2 map. Inputs that differ in anything else are checked for real."""
    from tangentbake.validate.findings import Finding

    cache = {}
    real = validate_run.check_normal_map

    def check(image, options, *, in_gltf=False, islands=None, where=None, progress=None):
        key = hashlib.sha256(pickle.dumps((replace(image, name=""), options, in_gltf, islands))).digest()
        if key not in cache:
            cache[key] = (
                dict(where or {}),
                real(image, options, in_gltf=in_gltf, islands=islands, where=where, progress=progress),
            )
        first, (findings, stats) = cache[key]
        moved = []
        for f in findings:
            location = {k: v for k, v in f.location.items() if k not in first}
            moved.append(Finding(f.code, f.severity, f.message, {**(where or {}), **location}))
        return moved, copy.deepcopy(stats)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(validate_run, "check_normal_map", check)
        yield cache


@pytest.mark.parametrize("fixture", [p.name for p in MESH_FIXTURES])
def test_fresh_bake_of_every_fixture_validates(tmp_path, fixture):
    source = next(p for p in MESH_FIXTURES if p.name == fixture)
    if fixture == "stanford-bunny.obj":
        source = bunny_obj(tmp_path)
    for method in ("exact", "mikktspace"):
        output = tmp_path / f"{source.stem}-{method}.glb"
        bake_file(source, output, BakeOptions(tangents=TangentOptions(method=method), overwrite=True), durable=False)
        report = validate_file(output)
        assert errors(report) == [], (method, [f.message for f in report.findings if f.severity == "error"])
        rules = {p["sign_rule"] for p in report.primitives if "sign_rule" in p}
        assert rules and rules <= {method, "either"}, rules
        assert all(p["sign_agreement"] == 1.0 for p in report.primitives if "sign_agreement" in p)
