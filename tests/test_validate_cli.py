"""`tangentbake validate` through click's CliRunner: real assets, codes, JSON schema, exit codes."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import normalmap_fixtures as F
import numpy as np
import pytest
from click.testing import CliRunner
from helpers import FIXTURES

from tangentbake.cli import main
from tangentbake.validate import CODES, JSON_SCHEMA, SCHEMA

DOCS = Path(__file__).resolve().parent.parent / "docs" / "validate.md"
GOOD = [
    FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb",
    FIXTURES / "Avocado" / "Avocado.gltf",
    FIXTURES / "BoxWithSpaces" / "Box With Spaces.gltf",
]


def invoke(*args):
    return CliRunner().invoke(main, ["validate", *map(str, args)])


def conforms(value, schema, path="$"):
    """A checker for the subset of JSON Schema that JSON_SCHEMA uses (no extra dependency)."""
    if "const" in schema:
        assert value == schema["const"], path
    if "enum" in schema:
        assert value in schema["enum"], (path, value)
    kind = schema.get("type")
    types = {"object": dict, "array": list, "string": str, "number": (int, float), "integer": int}
    if kind:
        assert isinstance(value, types[kind]) and not isinstance(value, bool), (path, kind, value)
    if kind == "object":
        for key in schema.get("required", []):
            assert key in value, (path, key)
        properties = schema.get("properties", {})
        if schema.get("additionalProperties") is False:
            assert set(value) <= set(properties), (path, set(value) - set(properties))
        for key, sub in properties.items():
            if key in value:
                conforms(value[key], sub, f"{path}.{key}")
    if kind == "array":
        assert len(value) >= schema.get("minItems", 0) and len(value) <= schema.get("maxItems", 1 << 30), path
        for i, item in enumerate(value):
            conforms(item, schema.get("items", {}), f"{path}[{i}]")


@pytest.fixture(scope="module")
def good_report():
    result = invoke("--json", *GOOD)
    return result, json.loads(result.stdout)


def test_good_assets_validate_without_errors(good_report):
    result, report = good_report
    assert result.exit_code == 0, result.stdout
    conforms(report, JSON_SCHEMA)
    assert report["schema"] == SCHEMA
    assert report["summary"]["errors"] == 0 and report["summary"]["unreadable"] == 0
    for file in report["files"]:
        assert file["status"] == "checked" and file["counts"]["error"] == 0, file["findings"]
        assert [i["green"]["verdict"] for i in file["images"]] == ["gl"]


def test_good_assets_details(good_report):
    _, report = good_report
    by_name = {Path(f["path"]).name: f for f in report["files"]}
    ntt = by_name["NormalTangentTest.glb"]
    assert {f["code"] for f in ntt["findings"]} >= {"TANGENT_MISSING", "NORMALMAP_GREEN_CONVENTION"}
    image = ntt["images"][0]
    assert image["pointer"] == "/images/2" and image["islands"]["green_votes"]["dx"] == 0
    avocado = by_name["Avocado.gltf"]
    agreement = [f for f in avocado["findings"] if f["code"] == "TANGENT_METHOD_AGREES"]
    assert agreement and all(f["location"]["pointer"] == "/meshes/0/primitives/0/attributes/TANGENT" for f in agreement)
    assert avocado["primitives"][0]["sign_agreement"] == 1.0


def test_cube_tangents_disagree_with_the_uv_handedness():
    result = invoke("--json", FIXTURES / "Cube" / "Cube.gltf")
    assert result.exit_code == 1
    report = json.loads(result.stdout)
    conforms(report, JSON_SCHEMA)
    findings = report["files"][0]["findings"]
    mismatch = [f for f in findings if f["code"] == "TANGENT_SIGN_MISMATCH"]
    assert len(mismatch) == 1 and mismatch[0]["severity"] == "error"
    assert mismatch[0]["location"]["pointer"] == "/meshes/0/primitives/0/attributes/TANGENT"
    assert "on 12 of 12 triangles" in mismatch[0]["message"]
    assert "TANGENT_UNUSED" in {f["code"] for f in findings}


def test_normaltangenttest_map_with_green_flipped(tmp_path):
    data = F.glb_image_bytes(FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb", 2)
    source = tmp_path / "original.png"
    source.write_bytes(data)
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(str(source))
    pixels = image.read_image("uint8")
    image.close()
    flipped = F.write_image(tmp_path / "flipped.png", F.damage(np.asarray(pixels)[..., :3], "green_flipped"))
    result = invoke("--json", flipped)
    assert result.exit_code == 1
    findings = json.loads(result.stdout)["files"][0]["findings"]
    assert [f["code"] for f in findings if f["severity"] == "error"] == ["NORMALMAP_GREEN_FLIPPED"]
    # Declaring DirectX accepts the flipped copy and rejects the original.
    assert invoke("--convention", "dx", "-q", flipped).exit_code == 0
    assert invoke("--convention", "dx", "-q", source).exit_code == 1


def test_mixed_islands_in_a_gltf(tmp_path):
    rects = [(0.04, 0.04, 0.46, 0.46), (0.54, 0.04, 0.96, 0.46), (0.04, 0.54, 0.46, 0.96), (0.54, 0.54, 0.96, 0.96)]
    positions, uvs, faces = F.island_quads(rects)
    image = F.write_image(tmp_path / "normal.png", F.island_map(256, rects, ["gl", "dx", "gl", "gl"], padding=4))
    asset = F.write_gltf(tmp_path, "quads", positions, uvs, faces, image)
    result = invoke("--json", "--no-compare", asset)
    assert result.exit_code == 1
    report = json.loads(result.stdout)
    conforms(report, JSON_SCHEMA)
    mixed = [f for f in report["files"][0]["findings"] if f["code"] == "NORMALMAP_ISLANDS_MIXED_GREEN"]
    assert len(mixed) == 1 and mixed[0]["location"]["islands"] == [1] and mixed[0]["location"]["pointer"] == "/images/0"


def test_text_report_is_grouped_by_file(tmp_path):
    good = F.write_image(tmp_path / "good.png", F.encode(F.normals_from_height(F.bumps(256))))
    bad = F.write_image(tmp_path / "bad.png", F.damage(F.encode(F.normals_from_height(F.bumps(256))), "srgb_decoded"))
    result = invoke(good, bad)
    assert result.exit_code == 1
    lines = result.stdout.splitlines()
    assert lines[0] == str(good) and lines[1].startswith("  info    NORMALMAP_GREEN_CONVENTION: ")
    assert str(bad) in lines and any(line.startswith("  error   NORMALMAP_GAMMA_DECODED: ") for line in lines)
    assert re.fullmatch(r"2 file\(s\): 1 error\(s\), 0 warning\(s\), \d+ info; exit 1", lines[-1])
    assert "validating" not in result.stderr  # progress lines only on a terminal (test_vocabulary.py)


def test_strict_makes_warnings_fail(tmp_path):
    n = F.normals_from_height(F.bumps(256))
    n[:1, :128, 2] *= -1  # 0.2 % of texels point into the surface: NORMALMAP_NEGATIVE_Z, a warning
    path = F.write_image(tmp_path / "few.png", F.encode(n))
    assert invoke("-q", path).exit_code == 0
    assert invoke("-q", "--strict", path).exit_code == 1


def test_an_undecided_green_convention_does_not_fail_strict(tmp_path):
    # One-directional relief cannot tell green's sign: "inconclusive" is an info, so even
    # --strict passes a map whose only finding it is.
    path = F.write_image(tmp_path / "ridges.png", F.encode(F.normals_from_height(F.ridges(256))))
    result = invoke("--json", "--strict", path)
    assert result.exit_code == 0
    findings = json.loads(result.stdout)["files"][0]["findings"]
    assert [(f["code"], f["severity"]) for f in findings] == [("NORMALMAP_GREEN_INCONCLUSIVE", "info")]


def test_unreadable_inputs_exit_2_and_the_rest_is_still_checked(tmp_path):
    good = F.write_image(tmp_path / "good.png", F.encode(F.normals_from_height(F.bumps(256))))
    missing = tmp_path / "missing.png"
    corrupt = tmp_path / "corrupt.glb"
    corrupt.write_bytes(b"glTF\x02\x00\x00\x00")
    result = invoke("--json", missing, good, corrupt)
    assert result.exit_code == 2
    assert result.stderr.splitlines() == [
        f"tangentbake: error: {missing}: image file not found",
        f"tangentbake: error: {corrupt}: truncated GLB (shorter than its header)",
    ]
    report = json.loads(result.stdout)
    conforms(report, JSON_SCHEMA)
    assert [f["status"] for f in report["files"]] == ["unreadable", "checked", "unreadable"]
    assert report["summary"]["exit_code"] == 2 and report["summary"]["unreadable"] == 2


def test_missing_images_of_a_gltf_are_error_findings(tmp_path):
    # The normal map and the two other images are missing: one GLTF_RESOURCE_MISSING each, at
    # the URI's pointer, and the geometry is still checked.
    for name in ("Box With Spaces.gltf", "Box With Spaces.bin"):
        shutil.copy(FIXTURES / "BoxWithSpaces" / name, tmp_path / name)
    result = invoke("--json", tmp_path / "Box With Spaces.gltf")
    assert result.exit_code == 1, result.stderr
    report = json.loads(result.stdout)
    conforms(report, JSON_SCHEMA)
    (file,) = report["files"]
    missing = [
        (f["code"], f["severity"], f["location"]["pointer"]) for f in file["findings"] if f["code"] == "GLTF_RESOURCE_MISSING"
    ]
    assert missing == [("GLTF_RESOURCE_MISSING", "error", f"/images/{i}/uri") for i in range(3)]
    assert file["status"] == "checked" and file["input_errors"] == [] and file["primitives"]


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["-t", "unit_min_fraction=2"],
            "tangentbake: error: threshold unit_min_fraction is a fraction and must be at most 1, got 2.0",
        ),
        (["-t", "no_such=1"], "tangentbake: error: unknown threshold 'no_such'; `tangentbake explain --thresholds` lists them"),
        (["-t", "padding_px"], "tangentbake: error: --threshold expects NAME=VALUE, got 'padding_px'"),
        (["--method", "exact", "--no-compare"], "tangentbake: error: --method and --no-compare contradict each other"),
    ],
)
def test_usage_errors_exit_2_with_one_line(tmp_path, args, message):
    path = F.write_image(tmp_path / "m.png", F.encode(F.normals_from_height(F.bumps(64))))
    result = invoke(*args, path)
    assert result.exit_code == 2
    assert result.stderr.strip() == message


def test_thresholds_reach_the_checks(tmp_path):
    n = F.normals_from_height(F.bumps(256))
    n[:1, :128, 2] *= -1
    path = F.write_image(tmp_path / "few.png", F.encode(n))
    codes = lambda r: [f["code"] for f in json.loads(r.stdout)["files"][0]["findings"]]  # noqa: E731
    assert "NORMALMAP_NEGATIVE_Z" in codes(invoke("--json", path))
    result = invoke("--json", "-t", "negative_z_max_fraction=0.01", path)
    assert "NORMALMAP_NEGATIVE_Z" not in codes(result)
    assert json.loads(result.stdout)["options"]["thresholds"]["negative_z_max_fraction"] == 0.01


def test_help_has_an_example():
    result = CliRunner().invoke(main, ["validate", "--help"])
    assert result.exit_code == 0
    assert "Example:" in result.output and "tangentbake validate model.glb" in result.output


def test_every_code_is_documented():
    text = DOCS.read_text(encoding="utf-8")
    for code, (severity, _) in CODES.items():
        assert re.search(rf"\| `{code}` \| {severity} \|", text), code


# --- the progress line (tangentbake/io/progress.py) ------------------------------------------------

_PROGRESS = re.compile(
    r"tangentbake: validate \((read|layout|sampling|texels|green convention)\): +\d+\.\d%(, about (\d+s|\d+:\d\d) left)?"
)


def _progress_pieces(stderr: str):
    """(progress lines drawn, each after an erase; stderr with them cut out)."""
    drawn, rest = [], []
    for i, piece in enumerate(stderr.split("\r\x1b[K")):
        match = _PROGRESS.match(piece) if i else None
        if match:
            drawn.append(match.group(0))
            piece = piece[match.end() :]
        rest.append(piece)
    return drawn, "".join(rest)


def test_progress_line_on_a_terminal_only(tmp_path):
    from test_progress import _run  # the CLI on a pseudo-terminal, line drawn from the start

    path = F.write_image(tmp_path / "map.png", F.encode(F.normals_from_height(F.bumps(512, count=30, seed=2))))
    out, err, code = _run(["validate", path], tmp_path, terminal=True)
    drawn, rest = _progress_pieces(err)
    assert code == 0 and drawn and drawn[0] == "tangentbake: validate (read):   0.0%", err
    # the stages appear in order, the fraction never goes back, and the line is erased before the report
    stages = [_PROGRESS.match(line).group(1) for line in drawn]
    order = ["read", "layout", "sampling", "texels", "green convention"]
    assert [order.index(s) for s in stages] == sorted(order.index(s) for s in stages)
    fractions = [float(re.search(r"(\d+\.\d)%", line).group(1)) for line in drawn]
    assert fractions == sorted(fractions)
    assert err.endswith("\r\x1b[K")  # erased: nothing of it left on the terminal
    piped_out, piped_err, piped_code = _run(["validate", path], tmp_path, terminal=False)
    assert "\x1b" not in piped_err and piped_code == 0

    def timeless(text):
        return re.sub(r"\(\d+\.\d+ s\)", "(s)", text)

    # "validating X" is a terminal's line only
    assert rest.replace("\r", "") == f"validating {path}\n" + piped_err and timeless(out) == timeless(piped_out)
    for quiet in (["-q"], ["--json"]):
        out, err, code = _run(["validate", *quiet, path], tmp_path, terminal=True)
        assert code == 0 and "\x1b" not in err and "tangentbake: validate" not in err, (quiet, err)
    assert json.loads(out)["summary"]["exit_code"] == 0
