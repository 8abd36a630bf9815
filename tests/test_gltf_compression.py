"""Draco (KHR_draco_mesh_compression) and meshopt (EXT_meshopt_compression) glTF, read and written.

The compressed inputs are made at test time from two fixtures (Avocado, Cube) with glTF-Transform
(`gltf-transform draco|meshopt`), and glTF-Transform's own decode of each (`gltf-transform copy`,
which writes it uncompressed) is the reference tangentbake's decode is held to.
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner
from gltf_factory import morph_glb
from helpers import FIXTURES, assert_valid_gltf, gltf_transform
from scipy.spatial import cKDTree

from tangentbake import ingest
from tangentbake.bake.options import BakeOptions, TangentOptions
from tangentbake.bake.run import bake_asset, bake_file
from tangentbake.bench import generate
from tangentbake.cli import main
from tangentbake.errors import InputError
from tangentbake.gltf.document import read_accessor, read_document
from tangentbake.gltf.reader import read_gltf

SOURCES = {"Avocado": FIXTURES / "Avocado" / "Avocado.gltf", "Cube": FIXTURES / "Cube" / "Cube.gltf"}
EXTENSION = {"draco": "KHR_draco_mesh_compression", "meshopt": "EXT_meshopt_compression"}
CASES = [(name, kind) for name in SOURCES for kind in ("draco", "meshopt")]
IDS = [f"{name}-{kind}" for name, kind in CASES]


@pytest.fixture(scope="module")
def compressed(tmp_path_factory):
    """{(fixture, kind): (compressed GLB, glTF-Transform's uncompressed copy of it)}."""
    folder = tmp_path_factory.mktemp("compressed")
    made = {}
    for name, kind in CASES:
        packed, copy = folder / f"{name}_{kind}.glb", folder / f"{name}_{kind}_copy.glb"
        gltf_transform(kind, SOURCES[name], packed)
        gltf_transform("copy", packed, copy)
        made[(name, kind)] = (packed, copy)
    return made


def _with_json(source, tree: dict, path):
    """``source`` (a GLB) with its JSON chunk replaced by ``tree``, written to ``path``."""
    data = source.read_bytes()
    body = data[20 + struct.unpack_from("<I", data, 12)[0] :]
    text = json.dumps(tree).encode()
    text += b" " * ((-len(text)) % 4)
    header = struct.pack("<III", 0x46546C67, 2, 20 + len(text) + len(body)) + struct.pack("<II", len(text), 0x4E4F534A)
    path.write_bytes(header + text + body)
    return path


def _json(path) -> dict:
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20 : 20 + length])


def _primitive_accessors(document):
    primitive = document.json["meshes"][0]["primitives"][0]
    return {"indices": primitive["indices"], **primitive["attributes"]}


def _bake(source, out, method="exact", compress="none"):
    bake_file(source, out, BakeOptions(tangents=TangentOptions(method=method), overwrite=True, compress=compress))
    return read_gltf(out).primitives[0]


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_decode_equals_gltf_transform(compressed, case):
    packed, copy = compressed[case]
    ours, theirs = read_document(packed), read_document(copy)
    assert EXTENSION[case[1]] in ours.json["extensionsRequired"]
    assert EXTENSION[case[1]] not in theirs.json.get("extensionsUsed", [])
    mine, reference = _primitive_accessors(ours), _primitive_accessors(theirs)
    assert set(mine) == set(reference) >= {"indices", "POSITION", "NORMAL", "TEXCOORD_0", "TANGENT"}
    for semantic in mine:
        a = read_accessor(ours, mine[semantic], normalize=False)
        b = read_accessor(theirs, reference[semantic], normalize=False)
        assert a.shape == b.shape and a.dtype == b.dtype, semantic
        if case[1] == "meshopt" and semantic in ("NORMAL", "TANGENT"):
            # OCTAHEDRAL-filtered int8: this meshoptimizer build and glTF-Transform's (1.2) round
            # a few values differently, by exactly one step (Avocado: 5 of 406 normals, 3 of 406
            # tangents; Cube: none).
            assert int(np.abs(a - b).max()) <= 1, semantic
            assert np.count_nonzero((a != b).any(axis=1)) <= 0.02 * len(a), semantic
        else:
            assert np.array_equal(a, b), semantic


def _baked(path, method):
    asset = ingest.load(path)
    primitives, _, _ = bake_asset(asset, BakeOptions(tangents=TangentOptions(method=method), overwrite=True))
    return asset, primitives[0]


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_bake_equals_bake_of_decoded_copy(compressed, case, method):
    packed, copy = compressed[case]
    asset, ours = _baked(packed, method)
    reference_asset, reference = _baked(copy, method)
    assert np.array_equal(ours.faces, reference.faces)
    assert np.array_equal(ours.source_vertex, reference.source_vertex)
    differ = (ours.tangents != reference.tangents).any(axis=1)
    if case[1] == "draco":
        assert not differ.any()
    else:
        # Only at vertices whose normal the two decoders rounded one int8 step apart.
        moved = (asset.primitives[0].normals != reference_asset.primitives[0].normals).any(axis=1)
        assert not (differ & ~moved[ours.source_vertex]).any()
        assert np.count_nonzero(differ) <= np.count_nonzero(moved)


# The largest angle between a unit vector and its meshopt OCTAHEDRAL-filtered copy, in degrees,
# with margin: measured 1.18 (8 bits) and 0.0046 (16 bits) over 20,000 random directions
# (test_octahedral_filter_round_trips_through_meshoptimizer).
OCTAHEDRAL_ERROR = {8: 1.5, 16: 0.01}


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Degrees between the xyz of rows of a and b."""
    a, b = a[:, :3] / np.linalg.norm(a[:, :3], axis=1, keepdims=True), b[:, :3] / np.linalg.norm(b[:, :3], axis=1, keepdims=True)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(axis=1)))


def _stream_bytes(path, semantic: str) -> bytes:
    """The compressed meshopt stream of the view of the first primitive's ``semantic``."""
    data = path.read_bytes()
    tree = _json(path)
    accessor = tree["accessors"][tree["meshes"][0]["primitives"][0]["attributes"][semantic]]
    stream = tree["bufferViews"][accessor["bufferView"]]["extensions"]["EXT_meshopt_compression"]
    binary = 20 + struct.unpack_from("<I", data, 12)[0] + 8
    start = binary + stream.get("byteOffset", 0)
    return data[start : start + stream["byteLength"]]


@pytest.mark.parametrize("bits", [8, 16])
def test_octahedral_filter_round_trips_through_meshoptimizer(bits):
    """tangentbake's OCTAHEDRAL encoder, decoded by meshoptimizer's own filter decoder."""
    import meshoptimizer

    from tangentbake.gltf.compressed_writer import octahedral

    rng = np.random.default_rng(7)
    directions = rng.normal(size=(20000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    # The axes and the octahedron's folds are where the map is most distorted.
    directions[:6] = np.concatenate([np.eye(3), -np.eye(3)])
    w = np.where(rng.random(len(directions)) < 0.5, -1.0, 1.0)
    stored = octahedral(np.concatenate([directions, w[:, None]], axis=1), bits)
    raw = stored.view(np.uint8).reshape(len(stored), -1)
    dtype, one = (np.int8, 127) if bits == 8 else (np.int16, 32767)
    decoded = np.ascontiguousarray(meshoptimizer.decode_filter_oct(raw, len(raw), raw.shape[1])).view(dtype)
    decoded = decoded.reshape(-1, 4).astype(np.float64) / one
    assert _angles(decoded, directions).max() <= OCTAHEDRAL_ERROR[bits]
    assert np.array_equal(decoded[:6, :3], np.concatenate([np.eye(3), -np.eye(3)]))
    assert np.array_equal(decoded[:, 3], w)


def _same_decode(ours: np.ndarray, theirs: np.ndarray, tree: dict, semantic: str) -> None:
    """tangentbake's and glTF-Transform's decode of one attribute of the same file: identical,
    but for an OCTAHEDRAL-filtered int8 one, where the two decoder versions round a few values
    one step apart (see test_decode_equals_gltf_transform)."""
    accessor = tree["accessors"][tree["meshes"][0]["primitives"][0]["attributes"][semantic]]
    extension = tree["bufferViews"][accessor.get("bufferView", 0)].get("extensions", {}).get("EXT_meshopt_compression", {})
    if extension.get("filter") == "OCTAHEDRAL" and accessor["componentType"] == 5120:
        assert np.abs(ours - theirs).max() <= 1 / 127 + 1e-12
        assert np.count_nonzero((ours != theirs).any(axis=1)) <= 0.02 * len(ours)
    else:
        assert np.array_equal(ours, theirs)


def _match_tangents(compressed_primitive, plain_primitive, step: float):
    """Every vertex of ``compressed_primitive`` has a vertex of ``plain_primitive`` within the
    position quantization ``step`` whose TANGENT is the same float32 value."""
    tree = cKDTree(plain_primitive.positions)
    near = tree.query_ball_point(compressed_primitive.positions, r=step)
    for row, candidates in enumerate(near):
        assert candidates, row
        best = min(np.abs(plain_primitive.tangents[c] - compressed_primitive.tangents[row]).max() for c in candidates)
        assert best <= 1e-7, (row, best)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_keep_writes_the_same_compression(compressed, case, tmp_path):
    packed, _ = compressed[case]
    out = tmp_path / "kept.glb"
    kept = _bake(packed, out, compress="keep")
    assert_valid_gltf(out)
    tree = _json(out)
    extension = EXTENSION[case[1]]
    assert extension in tree["extensionsRequired"] and extension in tree["extensionsUsed"]
    plain = _bake(packed, tmp_path / "plain.glb", compress="none")
    if case[1] == "meshopt":
        assert np.array_equal(kept.positions, read_gltf(packed).primitives[0].positions)
        # NORMAL is int8 (OCTAHEDRAL): the new TANGENT has NORMAL's type through the same filter,
        # so it is the float bake within int8 octahedral precision (OCTAHEDRAL_ERROR), w exact.
        attributes = tree["meshes"][0]["primitives"][0]["attributes"]
        normal, tangent = (tree["accessors"][attributes[s]] for s in ("NORMAL", "TANGENT"))
        assert tangent["componentType"] == normal["componentType"] == 5120 and tangent["normalized"]
        assert tree["bufferViews"][tangent["bufferView"]]["extensions"][extension]["filter"] == "OCTAHEDRAL"
        assert _angles(kept.tangents, plain.tangents).max() <= OCTAHEDRAL_ERROR[8]
        assert np.array_equal(kept.tangents[:, 3], plain.tangents[:, 3])
        # The streams of the views the bake did not touch (POSITION, NORMAL, TEXCOORD_0) are the
        # input's compressed bytes, copied.
        for semantic in ("POSITION", "NORMAL", "TEXCOORD_0"):
            assert _stream_bytes(out, semantic) == _stream_bytes(packed, semantic), semantic
        assert tree["buffers"][1]["extensions"][extension] == {"fallback": True}
    else:
        extent = np.ptp(plain.positions, axis=0).max()
        _match_tangents(kept, plain, step=extent / (1 << 14))
    # glTF-Transform decodes the written file to the geometry tangentbake reads from it.
    copy = tmp_path / "kept_copy.glb"
    gltf_transform("copy", out, copy)
    reference = read_gltf(copy).primitives[0]
    assert np.array_equal(kept.faces, reference.faces)
    assert np.array_equal(kept.positions, reference.positions)
    _same_decode(kept.tangents, reference.tangents, tree, "TANGENT")


@pytest.mark.parametrize("target", ["none", "draco", "meshopt"])
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_compress_conversions(compressed, case, target, tmp_path):
    packed, _ = compressed[case]
    out = tmp_path / f"{target}.glb"
    baked = _bake(packed, out, compress=target)
    assert_valid_gltf(out)
    tree = _json(out)
    for kind, extension in EXTENSION.items():
        present = kind == target
        assert (extension in tree.get("extensionsUsed", [])) is present
        assert (extension in tree.get("extensionsRequired", [])) is present
    primitive = tree["meshes"][0]["primitives"][0]
    if target == "none":
        # Plain float accessors: quantized attributes dequantized, the same geometry.
        assert all("bufferView" in accessor for accessor in tree["accessors"])
        assert len(tree["buffers"]) == 1 and "extensionsUsed" not in tree
        assert all(tree["accessors"][i]["componentType"] == 5126 for i in primitive["attributes"].values())
        assert tree["nodes"] == _json(packed)["nodes"]
        source = read_gltf(packed).primitives[0]
        assert np.abs(baked.positions - source.positions).max() <= 1e-7 * np.abs(source.positions).max()
        assert np.abs(baked.uvs - source.uvs).max() <= 1e-7
    elif target == "draco":
        assert "KHR_draco_mesh_compression" in primitive["extensions"]
        assert set(primitive["extensions"]["KHR_draco_mesh_compression"]["attributes"]) == set(primitive["attributes"])
    else:
        views = {tree["accessors"][i]["bufferView"] for i in [primitive["indices"], *primitive["attributes"].values()]}
        assert all("EXT_meshopt_compression" in tree["bufferViews"][v]["extensions"] for v in views)
    plain = _bake(packed, tmp_path / "plain.glb", compress="none")
    tangent = tree["accessors"][primitive["attributes"]["TANGENT"]]
    if target == "draco":
        _match_tangents(baked, plain, step=np.ptp(plain.positions, axis=0).max() / (1 << 14))
    elif tangent["componentType"] != 5126:
        # meshopt beside a quantized NORMAL: TANGENT in NORMAL's type, OCTAHEDRAL-filtered.
        assert (
            target == "meshopt"
            and tangent["componentType"] == tree["accessors"][primitive["attributes"]["NORMAL"]]["componentType"]
        )
        assert _angles(baked.tangents, plain.tangents).max() <= OCTAHEDRAL_ERROR[8 if tangent["componentType"] == 5120 else 16]
        assert np.array_equal(baked.tangents[:, 3], plain.tangents[:, 3])
    else:
        assert np.array_equal(baked.tangents, plain.tangents)
    copy = tmp_path / "copy.glb"
    gltf_transform("copy", out, copy)
    reference = read_gltf(copy).primitives[0]
    assert np.array_equal(baked.faces, reference.faces)
    _same_decode(baked.tangents, reference.tangents, tree, "TANGENT")


def test_plain_input_to_draco_and_meshopt_and_back(tmp_path):
    """A plain glTF written compressed, then the compressed output baked back to plain."""
    for target in ("draco", "meshopt"):
        out = tmp_path / f"{target}.glb"
        bake_file(SOURCES["Cube"], out, BakeOptions(compress=target, overwrite=True))
        assert_valid_gltf(out)
        assert EXTENSION[target] in _json(out)["extensionsRequired"]
        back = tmp_path / f"{target}_plain.glb"
        bake_file(out, back, BakeOptions(compress="none"))
        assert_valid_gltf(back)
        assert "extensionsRequired" not in _json(back)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_validate_preview_and_batch_read_compressed_files(compressed, case, tmp_path):
    packed, _ = compressed[case]
    runner = CliRunner()
    result = runner.invoke(main, ["validate", str(packed), "--json"])
    assert result.exit_code in (0, 1), result.output
    report = json.loads(result.stdout)
    assert "error: " not in result.output.split("\n")[0]
    assert report
    result = runner.invoke(main, ["preview", str(packed), "-o", str(tmp_path / "p.png"), "--size", "64"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "p.png").stat().st_size > 0
    source = tmp_path / "src"
    source.mkdir()
    shutil.copy(packed, source / packed.name)
    result = runner.invoke(main, ["batch", str(source), "-o", str(tmp_path / "out"), "--jobs", "1", "-q"])
    assert result.exit_code == 0, result.output
    written = tmp_path / "out" / packed.name
    assert_valid_gltf(written)
    assert EXTENSION[case[1]] in _json(written)["extensionsRequired"]


def _compressed_span(tree: dict, kind: str) -> tuple[int, int, dict]:
    """(offset in the BIN chunk, length, JSON object holding byteLength) of the largest
    compressed stream: the Draco view, or the meshopt stream of the index buffer."""
    if kind == "draco":
        view = tree["bufferViews"][tree["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]["bufferView"]]
        return view.get("byteOffset", 0), view["byteLength"], view
    primitive = tree["meshes"][0]["primitives"][0]
    view = tree["bufferViews"][tree["accessors"][primitive["attributes"]["POSITION"]]["bufferView"]]
    stream = view["extensions"]["EXT_meshopt_compression"]
    return stream.get("byteOffset", 0), stream["byteLength"], stream


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "tangentbake", *map(str, args)], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("damage", ["truncated", "flipped"])
@pytest.mark.parametrize("case", [c for c in CASES if c[0] == "Cube"], ids=[i for i in IDS if i.startswith("Cube")])
def test_corrupt_compressed_data_is_one_line(compressed, case, damage, tmp_path):
    packed, _ = compressed[case]
    data = bytearray(packed.read_bytes())
    json_length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + json_length])
    start, length, holder = _compressed_span(tree, case[1])
    binary = 20 + json_length + 8
    bad = tmp_path / f"bad {damage}.glb"
    if damage == "truncated":
        holder["byteLength"] = length // 2
        _with_json(packed, tree, bad)
    else:
        for offset in range(binary + start, binary + start + length):
            data[offset] ^= 0xFF
        bad.write_bytes(bytes(data))
    out = tmp_path / "out.glb"
    done = _run_cli("bake", bad, "-o", out)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"tangentbake: error: {bad}: "), done.stderr
    assert "Traceback" not in done.stderr and not out.exists()
    done = _run_cli("validate", bad)
    errors = [line for line in done.stderr.splitlines() if "error" in line]
    assert done.returncode == 2 and errors == [lines[0]], done.stderr


def test_missing_meshoptimizer_names_the_extra(compressed, tmp_path):
    packed, _ = compressed[("Cube", "meshopt")]
    code = "import sys; sys.modules['meshoptimizer'] = None; from tangentbake.cli import main; main()"
    done = subprocess.run(
        [sys.executable, "-c", code, "bake", str(packed), "-o", str(tmp_path / "o.glb")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        "tangentbake: error: reading or writing EXT_meshopt_compression needs the package 'meshoptimizer' — "
        "pip install 'tangentbake[meshopt]'"
    ]
    assert not (tmp_path / "o.glb").exists()


@pytest.mark.slow
@pytest.mark.parametrize("case", [("Avocado", "draco"), ("Avocado", "meshopt")], ids=["draco", "meshopt"])
def test_compressed_bakes_are_the_same_bytes_everywhere(compressed, case, tmp_path):
    from test_reproducibility import SETTINGS, _digest, _run

    packed, _ = compressed[case]
    digests = set()
    for name, env in SETTINGS.items():
        for run in range(2 if name == "installed" else 1):
            out = tmp_path / f"{name}{run}.glb"
            _run(["bake", packed, "-o", out, "--replace-tangents", "--method", "mikktspace"], env, tmp_path)
            digests.add(_digest(out))
    assert len(digests) == 1


def test_compress_option_on_bake_and_batch(compressed, tmp_path):
    packed, _ = compressed[("Cube", "draco")]
    runner = CliRunner()
    result = runner.invoke(main, ["bake", str(packed), "-o", str(tmp_path / "m.glb"), "--compress", "meshopt", "-q"])
    assert result.exit_code == 0, result.output
    assert _json(tmp_path / "m.glb")["extensionsRequired"] == ["EXT_meshopt_compression"]
    result = runner.invoke(main, ["bake", str(packed), "-o", str(tmp_path / "k.glb"), "-q"])
    assert result.exit_code == 0, result.output
    assert _json(tmp_path / "k.glb")["extensionsRequired"] == ["KHR_draco_mesh_compression"]
    source = tmp_path / "src"
    source.mkdir()
    shutil.copy(packed, source / "cube.glb")
    result = runner.invoke(main, ["batch", str(source), "-o", str(tmp_path / "out"), "--compress", "none", "-q"])
    assert result.exit_code == 0, result.output
    assert "extensionsRequired" not in _json(tmp_path / "out" / "cube.glb")
    result = runner.invoke(main, ["bake", str(packed), "-o", str(tmp_path / "x.glb"), "--compress", "zstd"])
    assert result.exit_code == 2 and not (tmp_path / "x.glb").exists()


def test_draco_attributes_are_read_by_unique_id(tmp_path):
    """TEXCOORD_1 and TANGENT are generic Draco attributes: read by the ids the extension names."""
    primitive, _ = generate.uv_sphere(12, 8)
    n = primitive.vertex_count
    second = np.stack([primitive.uvs[:, 1], primitive.uvs[:, 0]], axis=1) * 0.5 + 0.25
    tangents = np.zeros((n, 4))
    tangents[:, 0], tangents[:, 3] = 1.0, -1.0
    source = morph_glb(
        tmp_path / "two_uvs.glb",
        primitive.positions,
        primitive.normals,
        primitive.uvs,
        primitive.faces,
        extra={"TEXCOORD_1": second, "TANGENT": tangents},
    )
    packed, copy = tmp_path / "draco.glb", tmp_path / "copy.glb"
    gltf_transform("draco", source, packed)
    gltf_transform("copy", packed, copy)
    ours, theirs = read_document(packed), read_document(copy)
    mapping = ours.json["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]["attributes"]
    assert {"TEXCOORD_1", "TANGENT"} <= set(mapping)
    mine, reference = _primitive_accessors(ours), _primitive_accessors(theirs)
    for semantic in ("indices", "POSITION", "NORMAL", "TEXCOORD_0", "TEXCOORD_1", "TANGENT"):
        a = read_accessor(ours, mine[semantic], normalize=False)
        assert np.array_equal(a, read_accessor(theirs, reference[semantic], normalize=False)), semantic
    # The bake samples the set the normal map names: re-encoded, TEXCOORD_1 survives.
    out = tmp_path / "out.glb"
    bake_file(packed, out, BakeOptions(overwrite=True))
    assert_valid_gltf(out)
    written = read_document(out)
    attributes = _primitive_accessors(written)
    assert "TEXCOORD_1" in written.json["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]["attributes"]
    # Draco reorders the vertices; TEXCOORD_1 is stored unquantized, so the same values.
    rows = np.unique(read_accessor(written, attributes["TEXCOORD_1"]), axis=0)
    assert np.array_equal(rows, np.unique(read_accessor(theirs, reference["TEXCOORD_1"]), axis=0))


def _canonical(faces: np.ndarray) -> np.ndarray:
    """Each triangle rotated to start at its smallest index (its winding kept)."""
    start = np.argmin(faces, axis=1)
    order = (start[:, None] + np.arange(3)) % 3
    return np.take_along_axis(faces, order, axis=1)


def test_quantized_plain_input_keeps_its_node_transform(tmp_path):
    """KHR_mesh_quantization without compression: integer POSITION/NORMAL/TANGENT/TEXCOORD read
    through the accessor rules, baked in the quantized space, the node's dequantizing transform
    kept; the same tangents as from glTF-Transform's dequantized copy."""
    quantized, dequantized = tmp_path / "q.glb", tmp_path / "dq.glb"
    gltf_transform("quantize", SOURCES["Avocado"], quantized)
    gltf_transform("dequantize", quantized, dequantized)
    tree = _json(quantized)
    position = tree["accessors"][tree["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    assert position["componentType"] != 5126 and "KHR_mesh_quantization" in tree["extensionsRequired"]
    for compress in ("keep", "meshopt"):
        out = tmp_path / f"{compress}.glb"
        baked = _bake(quantized, out, compress=compress)
        assert_valid_gltf(out)
        written = _json(out)
        assert written["nodes"] == tree["nodes"]
        assert "KHR_mesh_quantization" in written["extensionsRequired"]
        reference = _bake(dequantized, tmp_path / "reference.glb")
        # meshopt's TRIANGLES codec may start a triangle at another corner (same winding).
        assert np.array_equal(_canonical(baked.faces), _canonical(reference.faces))
        assert np.allclose(baked.positions, reference.positions, atol=1e-6)
        assert np.abs(baked.tangents - reference.tangents).max() < 1e-4


@pytest.mark.parametrize("target", ["draco", "meshopt"])
def test_compressed_gltf_output_with_a_bin(compressed, target, tmp_path):
    packed, _ = compressed[("Cube", "draco")]
    out = tmp_path / "cube.gltf"
    bake_file(packed, out, BakeOptions(compress=target, overwrite=True))
    assert_valid_gltf(out)
    tree = json.loads(out.read_text())
    assert tree["buffers"][0]["uri"] == "cube.bin" and EXTENSION[target] in tree["extensionsRequired"]
    if target == "meshopt":
        assert "uri" not in tree["buffers"][1]


MESHOPT_DAMAGE = [
    ("mode", "SPIRAL", "'SPIRAL' is not one of"),
    ("byteStride", 6, "is not a multiple of 4"),
    ("count", 7, "do not fill the view's"),
    ("filter", "OCTAHEDRAL", "is only allowed in mode ATTRIBUTES"),
    ("buffer", 1, "is a fallback buffer and holds no data"),
    ("byteLength", 10**9, "run past the end of buffer 0"),
]


@pytest.mark.parametrize("key,value,message", MESHOPT_DAMAGE, ids=[d[0] for d in MESHOPT_DAMAGE])
def test_meshopt_parameters_are_checked(compressed, key, value, message, tmp_path):
    packed, _ = compressed[("Cube", "meshopt")]
    data = packed.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + length])
    primitive = tree["meshes"][0]["primitives"][0]
    accessor = primitive["indices"] if key == "filter" else primitive["attributes"]["TEXCOORD_0"]
    view = tree["bufferViews"][tree["accessors"][accessor]["bufferView"]]
    view["extensions"]["EXT_meshopt_compression"][key] = value
    bad = _with_json(packed, tree, tmp_path / "bad.glb")
    with pytest.raises(InputError) as error:
        read_document(bad)
    assert message in str(error.value) and str(bad) in str(error.value)


def _draco_view_bytes(path) -> bytes:
    data = path.read_bytes()
    tree = _json(path)
    start, length, _ = _compressed_span(tree, "draco")
    binary = 20 + struct.unpack_from("<I", data, 12)[0] + 8
    return data[binary + start : binary + start + length]


def test_an_untouched_draco_primitive_keeps_its_bytes(tmp_path):
    # tangentbake's own Draco output stores TANGENT unquantized, so it meets the contract and is kept.
    packed = tmp_path / "packed.glb"
    bake_file(SOURCES["Cube"], packed, BakeOptions(compress="draco", overwrite=True))
    out = tmp_path / "out.glb"
    summary = bake_file(packed, out, BakeOptions())
    assert summary["primitives"][0]["status"] == "kept"
    assert_valid_gltf(out)
    assert _draco_view_bytes(out) == _draco_view_bytes(packed)
    assert _json(out)["extensionsRequired"] == ["KHR_draco_mesh_compression"]


def test_a_meshopt_claim_no_stream_can_hold_is_refused_before_decoding(compressed, tmp_path):
    packed, _ = compressed[("Cube", "meshopt")]
    data = packed.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + length])
    primitive = tree["meshes"][0]["primitives"][0]
    view = tree["bufferViews"][tree["accessors"][primitive["attributes"]["TEXCOORD_0"]]["bufferView"]]
    stream = view["extensions"]["EXT_meshopt_compression"]
    stream["count"] = 1 << 27  # 1 GiB of 8-byte UVs from a few hundred bytes
    view["byteLength"] = stream["count"] * stream["byteStride"]
    tree["buffers"][1]["byteLength"] = view.get("byteOffset", 0) + view["byteLength"]
    bad = _with_json(packed, tree, tmp_path / "bad.glb")
    with pytest.raises(InputError, match=f"{1 << 30} bytes claimed from a stream of {stream['byteLength']} bytes"):
        read_document(bad)


def _draco_json_damage(tree: dict, kind: str) -> None:
    primitive = tree["meshes"][0]["primitives"][0]
    extension = primitive["extensions"]["KHR_draco_mesh_compression"]
    if kind == "unique-id":
        extension["attributes"]["NORMAL"] = 99
    elif kind == "count":
        tree["accessors"][primitive["attributes"]["NORMAL"]]["count"] += 1
    elif kind == "indices":
        tree["accessors"][primitive["indices"]]["count"] -= 3
    elif kind == "unknown-semantic":
        extension["attributes"]["TEXCOORD_5"] = 0


DRACO_DAMAGE = {
    "unique-id": "the KHR_draco_mesh_compression data has no attribute with unique id 99 (NORMAL)",
    "count": "NORMAL decodes to",
    "indices": "the KHR_draco_mesh_compression data decodes to",
    "unknown-semantic": "names TEXCOORD_5, which the primitive's attributes do not",
}


@pytest.mark.parametrize("kind", DRACO_DAMAGE)
def test_draco_json_is_checked_against_the_decoded_data(compressed, kind, tmp_path):
    packed, _ = compressed[("Cube", "draco")]
    data = packed.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + length])
    _draco_json_damage(tree, kind)
    bad = _with_json(packed, tree, tmp_path / "bad.glb")
    with pytest.raises(InputError) as error:
        read_document(bad)
    assert DRACO_DAMAGE[kind] in str(error.value) and str(bad) in str(error.value)


@pytest.mark.parametrize("name", list(SOURCES))
def test_khr_meshopt_input_is_read_and_kept(compressed, name, tmp_path):
    """KHR_meshopt_compression (the ratified name of EXT_meshopt_compression; its decoders take
    the same v0 streams) is read like EXT, and with --compress keep written back under its own
    name with every stream copied: the same geometry and tangents as the EXT file's bake,
    validator-clean."""
    packed, _ = compressed[(name, "meshopt")]
    text = json.dumps(_json(packed)).replace("EXT_meshopt_compression", "KHR_meshopt_compression")
    khr = _with_json(packed, json.loads(text), tmp_path / "khr.glb")
    outputs = {}
    for label, source in (("ext", packed), ("khr", khr)):
        out = tmp_path / f"{label}_out.glb"
        bake_file(source, out, BakeOptions(overwrite=True, compress="keep"))
        outputs[label] = out
    tree = _json(outputs["khr"])
    assert "KHR_meshopt_compression" in tree["extensionsUsed"] and "EXT_meshopt_compression" not in json.dumps(tree)
    assert "KHR_meshopt_compression" in tree.get("extensionsRequired", [])
    ext_views = [v.get("extensions", {}).get("EXT_meshopt_compression") for v in _json(outputs["ext"])["bufferViews"]]
    khr_views = [v.get("extensions", {}).get("KHR_meshopt_compression") for v in tree["bufferViews"]]
    assert khr_views == ext_views and any(khr_views)
    a, b = read_gltf(outputs["ext"]).primitives[0], read_gltf(outputs["khr"]).primitives[0]
    for field in ("positions", "normals", "uvs", "tangents", "faces"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert_valid_gltf(outputs["khr"])


def test_a_quantized_input_tangent_is_kept_when_it_meets_the_contract_at_8_bits(tmp_path):
    """KHR_mesh_quantization TANGENT (glTF-Transform's quantize: 10 bits in int16, up to 0.0013 off
    unit): kept as stored without --overwrite, judged at the 8-bit unit bound; the same TANGENT
    with broken w is re-baked, and --overwrite re-bakes it at full float precision."""
    baked, quantized = tmp_path / "baked.glb", tmp_path / "q.glb"
    bake_file(SOURCES["Avocado"], baked, BakeOptions())
    gltf_transform("quantize", baked, quantized)
    tree = _json(quantized)
    index = tree["meshes"][0]["primitives"][0]["attributes"]["TANGENT"]
    assert tree["accessors"][index]["componentType"] == 5122
    stored = read_accessor(read_document(quantized), index)
    assert np.abs(np.linalg.norm(stored[:, :3], axis=1) - 1.0).max() > 1e-4  # not float-unit
    out = tmp_path / "kept.glb"
    summary = bake_file(quantized, out, BakeOptions())
    assert summary["primitives"][0]["status"] == "kept"
    assert_valid_gltf(out)
    written = read_document(out)
    kept = written.json["meshes"][0]["primitives"][0]["attributes"]["TANGENT"]
    assert written.json["accessors"][kept]["componentType"] == 5122
    np.testing.assert_array_equal(read_accessor(written, kept), stored)

    broken = json.loads(json.dumps(tree))
    broken["accessors"][index]["normalized"] = False  # raw int16: nowhere near unit, w = 32767
    summary = bake_file(_with_json(quantized, broken, tmp_path / "broken.glb"), tmp_path / "b.glb", BakeOptions())
    assert summary["primitives"][0]["status"] == "baked" and "non-unit" in summary["primitives"][0]["rebaked"]
    summary = bake_file(quantized, tmp_path / "over.glb", BakeOptions(overwrite=True))
    assert summary["primitives"][0]["status"] == "baked"
    tangents = read_gltf(tmp_path / "over.glb").primitives[0].tangents
    assert np.abs(np.linalg.norm(tangents[:, :3], axis=1) - 1.0).max() < 1e-6
