"""preview --verify: the main image untouched, each primitive judged by its own rule, one verdict with validate.

The model of the report that led here: a baked glTF with three primitives, one normal-mapped (the
Avocado, with its map) and two without a normal map whose file tangents differ a little from
MikkTSpace's (the Avocado's geometry again, its tangents turned a few degrees about the normal).
validate calls such tangents TANGENT_METHOD_AGREES; the probe map --verify used to draw into the
two plain materials turned that into a p99 above 1 deg, failed the run, and leaked into the main
image.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tangentbake import arrays, ingest
from tangentbake.cli import main

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
AVOCADO = FIXTURES / "Avocado"
SIZE = ["--size", "96", "--tile", "48"]


def _turned(primitive, degrees: float):
    """The primitive's tangents rotated by ``degrees`` about its normals (Rodrigues; T stays in the
    tangent plane and unit, w is kept)."""
    n = primitive.normals / arrays.norm(primitive.normals)[:, None]
    t = primitive.tangents[:, :3]
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    turned = c * t + s * arrays.cross(n, t) + (1.0 - c) * arrays.dot(n, t)[:, None] * n
    turned /= arrays.norm(turned)[:, None]
    return primitive.with_(tangents=np.concatenate([turned, primitive.tangents[:, 3:]], axis=1))


def three_primitive_gltf(folder: Path, degrees: float = 3.0, flip_w: bool = False) -> Path:
    """Avocado.gltf plus two meshes of its geometry in a material without a normal map, placed
    beside it, their TANGENT turned by ``degrees`` about N (and w negated with flip_w)."""
    document = json.loads((AVOCADO / "Avocado.gltf").read_text())
    for name in ("Avocado.bin", "Avocado_baseColor.png", "Avocado_roughnessMetallic.png", "Avocado_normal.png"):
        shutil.copy(AVOCADO / name, folder / name)
    avocado = ingest.load(AVOCADO / "Avocado.gltf").primitives[0]
    extra = _turned(avocado, degrees)
    if flip_w:
        extra = extra.with_(tangents=extra.tangents * np.array([1.0, 1.0, 1.0, -1.0]))
    blob = bytearray()

    def accessor(values: np.ndarray, kind: str, target: int) -> int:
        blob.extend(b"\0" * ((-len(blob)) % 4))
        document["bufferViews"].append({"buffer": 1, "byteOffset": len(blob), "byteLength": values.nbytes, "target": target})
        blob.extend(values.tobytes())
        entry = {
            "bufferView": len(document["bufferViews"]) - 1,
            "componentType": 5125 if values.dtype == np.uint32 else 5126,
            "count": len(values),
            "type": kind,
        }
        if kind == "VEC3" and target == 34962:
            entry["min"], entry["max"] = values.min(axis=0).tolist(), values.max(axis=0).tolist()
        document["accessors"].append(entry)
        return len(document["accessors"]) - 1

    document["materials"].append({"name": "painted", "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.7, 0.5, 1.0]}})
    attributes = {
        "POSITION": accessor(extra.positions.astype(np.float32), "VEC3", 34962),
        "NORMAL": accessor(extra.normals.astype(np.float32), "VEC3", 34962),
        "TANGENT": accessor(extra.tangents.astype(np.float32), "VEC4", 34962),
        "TEXCOORD_0": accessor(extra.uvs.astype(np.float32), "VEC2", 34962),
    }
    indices = accessor(extra.faces.astype(np.uint32).ravel(), "SCALAR", 34963)
    for k, x in enumerate((0.045, -0.045)):
        document["meshes"].append(
            {"name": f"plain{k}", "primitives": [{"attributes": attributes, "indices": indices, "material": 1}]}
        )
        document["nodes"].append({"mesh": len(document["meshes"]) - 1, "translation": [x, 0.0, 0.0]})
        document["scenes"][0]["nodes"].append(len(document["nodes"]) - 1)
    document["buffers"].append({"uri": "plain.bin", "byteLength": len(blob)})
    (folder / "plain.bin").write_bytes(bytes(blob))
    path = folder / "window.gltf"
    path.write_text(json.dumps(document))
    return path


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def baked(tmp_path: Path, source: Path) -> Path:
    out = tmp_path / "out.glb"
    result = run("bake", source, "-o", out, "-q")
    assert result.exit_code == 0, result.output
    return out


def preview(path: Path, out: Path, *extra):
    result = run("preview", path, "-o", out, "-q", *SIZE, *extra)
    assert result.exit_code in (0, 1), result.output
    return result


def verify_json(path: Path, out: Path, *extra):
    result = run("preview", path, "-o", out, "--verify", "--json", "-q", *SIZE, *extra)
    assert result.exit_code in (0, 1), result.output
    return result.exit_code, json.loads(result.stdout)["verify"]


def validate_tangent_verdict(path: Path, method: str) -> dict:
    """Per primitive: does validate find the tangents wrong against ``method`` (TANGENT_METHOD_DISAGREES
    with it, or a w that disagrees with the UVs)?"""
    result = run("validate", path, "--json", "-q")
    report = json.loads(result.stdout)
    verdicts = {}
    for f in report["files"][0]["findings"]:
        name = f["location"].get("primitive")
        if name is None or not f["code"].startswith("TANGENT_"):
            continue
        bad = f["code"] == "TANGENT_SIGN_MISMATCH" or (f["code"] == "TANGENT_METHOD_DISAGREES" and f"'{method}'" in f["message"])
        verdicts[name] = verdicts.get(name, False) or bad
    return verdicts


@pytest.fixture(scope="module")
def window(tmp_path_factory):
    folder = tmp_path_factory.mktemp("window")
    return baked(folder, three_primitive_gltf(folder))


def test_the_probe_map_no_longer_reaches_the_main_image_of_the_report_model(window, tmp_path):
    plain, checked = tmp_path / "plain.png", tmp_path / "checked.png"
    preview(window, plain)
    code, verify = verify_json(window, checked)
    assert checked.read_bytes() == plain.read_bytes()
    assert (tmp_path / "checked-heat.png").is_file()
    assert code == 0 and verify["passed"]
    judged = {p["primitive"]: p["judged"] for p in verify["primitives"]}
    assert judged == {
        "mesh 0 'Avocado' primitive 0": "normal_map",
        "mesh 1 'plain0' primitive 0": "probe_map",
        "mesh 2 'plain1' primitive 0": "probe_map",
    }
    for entry in verify["primitives"]:
        assert entry["pixels"] > 300 and entry["passed"]
        if entry["judged"] == "probe_map":
            # The frame probe shows the 3 deg turn itself (the old probe showed it as ~1.2 deg of shading).
            assert 2.8 < entry["mean"] < 3.3 and entry["over_10_degrees"] == 0.0


@pytest.mark.parametrize(
    "source, extra",
    [
        (AVOCADO / "Avocado.gltf", []),
        (FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb", []),
        (FIXTURES / "Cube" / "Cube.gltf", ["--shadows"]),
        (FIXTURES / "Spot" / "spot_triangulated.obj", ["--mode", "tangents"]),
        (FIXTURES / "AnisotropyRotationTest" / "AnisotropyRotationTest.glb", []),
    ],
    ids=lambda v: v.name if isinstance(v, Path) else " ".join(v),
)
def test_main_image_is_byte_identical_with_and_without_verify(tmp_path, source, extra):
    plain, checked = tmp_path / "plain.png", tmp_path / "checked.png"
    preview(source, plain, *extra)
    run("preview", source, "-o", checked, "--verify", "-q", *SIZE, *extra)
    assert checked.read_bytes() == plain.read_bytes()


def test_text_output_names_each_primitives_judgement(window, tmp_path):
    result = run("preview", window, "-o", tmp_path / "m.png", "--verify", *SIZE)
    assert result.exit_code == 0, result.output
    lines = result.stderr.splitlines()
    assert lines[1].startswith("verify passed: vs mikktspace tangents, primitive by primitive")
    assert lines[2].startswith(
        "  mesh 0 'Avocado' primitive 0: normal-mapped, verified through its map: shading-normal angle p99 "
    )
    assert lines[2].endswith(": passed")
    for k, line in enumerate(lines[3:5]):
        assert line.startswith(
            f"  mesh {k + 1} 'plain{k}' primitive 0: no normal map, verified with the probe map: tangent-frame angle over 10° on 0% of "
        )
        assert "validate's TANGENT_METHOD_AGREES rule: at most 5%" in line and line.endswith(": passed")
    assert len(lines) == 5


def test_a_primitive_without_normal_map_or_file_tangents_is_skipped(tmp_path):
    # Spot is an OBJ without TANGENT or a normal map: nothing a renderer uses is under test.
    result = run("preview", FIXTURES / "Spot" / "spot_triangulated.obj", "-o", tmp_path / "s.png", "--verify", *SIZE)
    assert result.exit_code == 0, result.output
    assert result.stderr.splitlines()[2].endswith(
        "no normal map, skipped (no normal map and no TANGENT in the file: nothing a renderer uses)"
    )
    # Asked to bake them (--tangents bake), they are verified with the probe map.
    code, verify = verify_json(FIXTURES / "Spot" / "spot_triangulated.obj", tmp_path / "b.png", "--tangents", "bake")
    assert [p["judged"] for p in verify["primitives"]] == ["probe_map"] and verify["primitives"][0]["pixels"] > 300


@pytest.mark.parametrize(
    "degrees, flip_w, fails",
    [(3.0, False, False), (25.0, False, True), (0.0, True, True)],
    ids=["turned-3", "turned-25", "w-flipped"],
)
def test_failures_name_the_primitive_and_the_fix(tmp_path, degrees, flip_w, fails):
    path = baked(tmp_path, three_primitive_gltf(tmp_path, degrees, flip_w))
    code, verify = verify_json(path, tmp_path / "m.png")
    assert code == (1 if fails else 0) and verify["passed"] is not fails
    by_name = {p["primitive"]: p for p in verify["primitives"]}
    assert by_name["mesh 0 'Avocado' primitive 0"]["passed"]
    for name in ("mesh 1 'plain0' primitive 0", "mesh 2 'plain1' primitive 0"):
        entry = by_name[name]
        assert entry["passed"] is not fails
        if fails:
            assert entry["over_10_degrees"] > 0.5
            assert "TANGENT_METHOD_DISAGREES" in entry["hint"] and "--method mikktspace --replace-tangents" in entry["hint"]
        else:
            assert "hint" not in entry


VERDICT_CASES = {
    "avocado": lambda folder: AVOCADO / "Avocado.gltf",
    "normal-tangent-test": lambda folder: FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb",
    "cube": lambda folder: FIXTURES / "Cube" / "Cube.gltf",
    "box-with-spaces": lambda folder: FIXTURES / "BoxWithSpaces" / "Box With Spaces.gltf",
    "window-3": lambda folder: three_primitive_gltf(folder, 3.0),
    "window-8": lambda folder: three_primitive_gltf(folder, 8.0),
    "window-25": lambda folder: three_primitive_gltf(folder, 25.0),
    "window-w-flipped": lambda folder: three_primitive_gltf(folder, 0.0, flip_w=True),
}


@pytest.mark.parametrize("case", sorted(VERDICT_CASES))
def test_verify_and_validate_give_one_verdict(tmp_path, case):
    path = baked(tmp_path, VERDICT_CASES[case](tmp_path))
    code, verify = verify_json(path, tmp_path / "m.png")
    wrong = validate_tangent_verdict(path, verify["reference_method"])
    judged = [p for p in verify["primitives"] if p["judged"] != "skipped"]
    assert judged
    for entry in judged:
        assert entry["passed"] is not wrong.get(entry["primitive"], False), (case, entry, wrong)
    assert (code == 1) == any(wrong.get(p["primitive"], False) for p in judged)
