"""validate --overlay: the texels behind the findings drawn over the map, in the documented colours;
a clean map's overlay is the map itself."""

from __future__ import annotations

import json
import re
from pathlib import Path

import normalmap_fixtures as F
import numpy as np
from click.testing import CliRunner

from tangentbake.cli import main
from tangentbake.validate import MeshUV, Thresholds, build_islands
from tangentbake.validate.overlay import LEGEND

DOCS = Path(__file__).resolve().parent.parent / "docs" / "validate.md"


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def read_rgb(path: Path) -> np.ndarray:
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    spec = image.spec()
    assert spec.nchannels == 3 and spec.format == oiio.UINT8
    pixels = np.asarray(image.read_image(0, 0, 0, 3, "uint8"))
    image.close()
    return pixels


def tint(rgb: np.ndarray, colour) -> np.ndarray:
    return ((rgb.astype(np.uint16) + np.asarray(colour, np.uint16) + 1) // 2).astype(np.uint8)


def test_planted_faults_are_marked_and_nothing_else(tmp_path):
    good = F.encode(F.normals_from_height(F.bumps(256), "gl"))
    faulty = good.copy()
    blocks = {
        "NORMALMAP_NOT_UNIT": (slice(20, 60), slice(20, 60)),
        "NORMALMAP_NEGATIVE_Z": (slice(100, 110), slice(100, 110)),
        "NORMALMAP_CLIPPED": (slice(200, 220), slice(150, 170)),
    }
    faulty[blocks["NORMALMAP_NOT_UNIT"]] = (128, 128, 128)  # |n| = 0.0039: not unit
    faulty[blocks["NORMALMAP_NEGATIVE_Z"]] = (128, 128, 0)  # (0, 0, -1): unit, into the surface
    clipped = faulty[blocks["NORMALMAP_CLIPPED"]]
    clipped[..., 0] = 0  # red at 0: a clipped slope (and no longer unit)
    path = F.write_image(tmp_path / "faulty.png", faulty)
    out = tmp_path / "overlay.png"
    result = cli("validate", path, "--overlay", out, "--json")
    findings = {f["code"]: f for f in json.loads(result.stdout)["files"][0]["findings"]}
    assert set(blocks) <= set(findings), sorted(findings)
    assert result.exit_code == 0 and out.is_file()
    overlay = read_rgb(out)
    expected = faulty.copy()
    for code in ("NORMALMAP_NOT_UNIT", "NORMALMAP_CLIPPED", "NORMALMAP_NEGATIVE_Z"):  # LEGEND's order
        rows, cols = blocks[code]
        expected[rows, cols] = tint(faulty[rows, cols], LEGEND[code][1])
    # the clipped block is not unit length either: orange first, then yellow over it
    rows, cols = blocks["NORMALMAP_CLIPPED"]
    expected[rows, cols] = tint(tint(faulty[rows, cols], LEGEND["NORMALMAP_NOT_UNIT"][1]), LEGEND["NORMALMAP_CLIPPED"][1])
    assert np.array_equal(overlay, expected)
    # each finding's region is the bounding box of its marked texels
    x0, y0, x1, y1 = findings["NORMALMAP_NEGATIVE_Z"]["location"]["region"]
    assert (x0, y0, x1, y1) == (100, 100, 110, 110)


def test_a_clean_map_overlay_is_the_map(tmp_path):
    good = F.encode(F.normals_from_height(F.bumps(128), "gl"))
    path = F.write_image(tmp_path / "good.png", good)
    result = cli("validate", path, "--overlay", tmp_path / "o.png", "--strict")
    assert result.exit_code == 0
    assert np.array_equal(read_rgb(tmp_path / "o.png"), good)
    # 16 bits: the map rounded to 8 bits
    deep = F.encode(F.normals_from_height(F.bumps(128), "gl"), bits=16)
    path16 = F.write_image(tmp_path / "good16.png", deep)
    assert cli("validate", path16, "--overlay", tmp_path / "o16.png").exit_code == 0
    assert np.array_equal(read_rgb(tmp_path / "o16.png"), np.rint(deep / 257.0).astype(np.uint8))


def test_island_findings_outline_and_tint_their_islands(tmp_path):
    size = 256
    rects = [(0.04, 0.04, 0.46, 0.46), (0.54, 0.04, 0.96, 0.46), (0.04, 0.54, 0.46, 0.96), (0.54, 0.54, 0.96, 0.96)]
    codes = F.island_map(size, rects, ["gl", "gl", "gl", "dx"], padding=0)
    F.write_image(tmp_path / "map.png", codes)
    positions, uvs, faces = F.island_quads(rects)
    asset = F.write_gltf(tmp_path, "quads", positions, uvs, faces, tmp_path / "map.png")
    out = tmp_path / "islands.png"
    result = cli("validate", asset, "--overlay", out, "--json", "--no-compare")
    assert result.exit_code == 1  # mixed green is an error
    findings = {f["code"]: f for f in json.loads(result.stdout)["files"][0]["findings"]}
    mixed, padding = findings["NORMALMAP_ISLANDS_MIXED_GREEN"], findings["NORMALMAP_PADDING_SHORT"]
    islands = build_islands([MeshUV("quads", positions, uvs, faces)], size, size, Thresholds())
    overlay = read_rgb(out)
    expected = codes.copy()
    minority = np.isin(islands.labels, mixed["location"]["islands"])
    expected[minority] = tint(codes[minority], LEGEND["NORMALMAP_ISLANDS_MIXED_GREEN"][1])
    short = np.isin(islands.labels, padding["location"]["islands"])
    padded = np.pad(short, 1)
    border = short & ~(padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:])
    expected[border] = LEGEND["NORMALMAP_PADDING_SHORT"][1]
    assert border.sum() > 4 * 100 and minority.sum() > 0
    assert np.array_equal(overlay, expected)


def test_overlay_refusals(tmp_path):
    good = F.write_image(tmp_path / "good.png", F.encode(F.normals_from_height(F.bumps(64), "gl")))
    for args, message in (
        ((good, good, "--overlay", tmp_path / "o.png"), "--overlay draws one map"),
        ((good, "--overlay", tmp_path / "o.jpg"), "--overlay writes a .png"),
        ((good, "--overlay", tmp_path / "no" / "o.png"), "the overlay's folder does not exist"),
    ):
        result = cli("validate", *args)
        assert result.exit_code == 2 and message in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.png"]


def test_the_legend_is_documented():
    text = DOCS.read_text(encoding="utf-8")
    section = text.split("### The overlay", 1)[1].split("\n## ", 1)[0]
    for code, (_, colour, meaning) in LEGEND.items():
        row = next((line for line in section.splitlines() if f"`{code}`" in line), None)
        assert row is not None, code
        assert f"({colour[0]}, {colour[1]}, {colour[2]})" in row and meaning.split(":")[0] in row, row
    assert re.search(r"white.*\(255, 255, 255\)", section)
