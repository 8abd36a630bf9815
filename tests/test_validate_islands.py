"""With-mesh checks: UV islands rasterized into the map, votes, padding, density, stretch."""

from __future__ import annotations

import normalmap_fixtures as F
import pytest

from tangentbake.validate import MeshUV, Thresholds, ValidateOptions, build_islands, check_normal_map, read_map
from tangentbake.validate.islands import required_padding

SIZE = 256
RECTS = [(0.04, 0.04, 0.46, 0.46), (0.54, 0.04, 0.96, 0.46), (0.04, 0.54, 0.46, 0.96), (0.54, 0.54, 0.96, 0.96)]


def codes(findings, severity=None):
    return sorted(f.code for f in findings if severity is None or f.severity == severity)


def islands_for(rects, world_sizes=None, size=SIZE):
    positions, uvs, faces = F.island_quads(rects, world_sizes)
    return build_islands([MeshUV("quads", positions, uvs, faces)], size, size, Thresholds())


def run(tmp_path, codes8, islands, **options):
    image = read_map(F.write_image(tmp_path / "map.png", codes8))
    return check_normal_map(image, ValidateOptions(**options), islands=islands)


def test_quads_are_islands_with_their_texels():
    islands = islands_for(RECTS)
    assert len(islands.islands) == 4
    for entry, (u0, v0, u1, v1) in zip(islands.islands, RECTS):
        assert abs(entry["texels"] - (u1 - u0) * (v1 - v0) * SIZE * SIZE) < 2 * SIZE
    assert islands.overlap_texels == 0
    assert islands.interior.sum() < (islands.labels >= 0).sum()


def test_padding_table():
    t = Thresholds()
    assert [required_padding(s, s, t) for s in (128, 256, 512, 1024, 2048, 4096)] == [2, 2, 4, 8, 16, 32]
    assert required_padding(512, 512, Thresholds(padding_px=6)) == 6


def test_good_bake_with_padding_is_clean(tmp_path):
    islands = islands_for(RECTS)
    findings, stats = run(tmp_path, F.island_map(SIZE, RECTS, ["gl"] * 4, padding=4), islands)
    assert codes(findings) == ["NORMALMAP_GREEN_CONVENTION"]
    assert stats["islands"]["green_votes"] == {"gl": 4, "dx": 0}
    assert stats["islands"]["padding"]["short_islands"] == 0
    # Unit-length statistics cover island texels only: the black background is not a finding.
    assert stats["texels_checked"] == sum(e["texels"] for e in stats["islands"]["islands"])


def test_missing_padding(tmp_path):
    islands = islands_for(RECTS)
    findings, stats = run(tmp_path, F.island_map(SIZE, RECTS, ["gl"] * 4, padding=0), islands)
    assert codes(findings) == ["NORMALMAP_GREEN_CONVENTION", "NORMALMAP_PADDING_SHORT"]
    padding = next(f for f in findings if f.code == "NORMALMAP_PADDING_SHORT")
    assert padding.severity == "warning" and padding.location["islands"] == [0, 1, 2, 3]
    assert "worst 0 px" in padding.message
    # Island edges fall on even texels here, so 2x2 blocks first mix island and background at mip 1 or 2.
    assert stats["islands"]["padding"]["bleed_from_mip"] in (1, 2)


def test_a_minority_island_with_the_other_convention(tmp_path):
    islands = islands_for(RECTS)
    findings, stats = run(tmp_path, F.island_map(SIZE, RECTS, ["gl", "gl", "dx", "gl"], padding=4), islands)
    mixed = [f for f in findings if f.code == "NORMALMAP_ISLANDS_MIXED_GREEN"]
    assert len(mixed) == 1 and mixed[0].severity == "error"
    assert mixed[0].location["islands"] == [2]
    assert "3 decisive island(s) vote OpenGL but 1 vote DirectX" in mixed[0].message


def test_texel_density_spread_and_stretch(tmp_path):
    rects = [(0.05, 0.05, 0.45, 0.45), (0.55, 0.05, 0.95, 0.45), (0.05, 0.55, 0.95, 0.65)]
    islands = islands_for(rects, world_sizes=[1.0, 3.0, 1.0])
    # The stretched strip is 1 of 11 area units: 9 %, so lower the 10 % default to see it.
    findings, stats = run(
        tmp_path, F.island_map(SIZE, rects, ["gl"] * 3, padding=4), islands, thresholds=Thresholds(stretch_max_fraction=0.05)
    )
    assert "UV_TEXEL_DENSITY_SPREAD" in codes(findings, "info")
    assert "UV_STRETCH" in codes(findings, "warning")
    densities = [e["density"] for e in stats["islands"]["islands"]]
    assert densities[0] == pytest.approx(3 * densities[1], rel=1e-6)
    assert stats["islands"]["islands"][2]["stretched_fraction"] == 1.0


def test_tiled_uvs_skip_island_checks(tmp_path):
    positions, uvs, faces = F.island_quads([(0.0, 0.0, 4.0, 4.0)])
    islands = build_islands([MeshUV("floor", positions, uvs, faces)], SIZE, SIZE, Thresholds())
    findings, stats = run(tmp_path, F.encode(F.normals_from_height(F.bumps(SIZE))), islands)
    assert codes(findings) == ["NORMALMAP_GREEN_CONVENTION", "UV_TILED"]
    assert stats["islands"]["tiled_primitives"] == ["floor"]


def test_overlapping_islands_and_unused_space(tmp_path):
    rects = [(0.1, 0.1, 0.4, 0.4), (0.1, 0.1, 0.4, 0.4)]
    islands = islands_for(rects)
    assert len(islands.islands) == 1  # identical UVs weld into one texture-space island
    positions, uvs, faces = F.island_quads([(0.1, 0.1, 0.4, 0.4), (0.2, 0.2, 0.5, 0.5)])
    islands = build_islands([MeshUV("a", positions, uvs, faces)], SIZE, SIZE, Thresholds())
    findings, _ = run(tmp_path, F.island_map(SIZE, [(0.1, 0.1, 0.5, 0.5)], ["gl"], padding=4), islands)
    assert {"NORMALMAP_ISLANDS_OVERLAP", "NORMALMAP_UNUSED_TEXELS"} <= set(codes(findings, "info"))


def test_checking_a_map_leaves_its_islands_as_they_were(tmp_path):
    import copy

    islands = islands_for(RECTS)
    before = copy.deepcopy(islands.islands)
    codes8 = F.island_map(SIZE, RECTS, ["gl", "gl", "dx", "gl"], padding=0)
    _, first = run(tmp_path, codes8, islands)
    assert islands.islands == before  # no vote, padding or rounding written into the input
    reported = first["islands"]["islands"]
    assert [set(entry) - set(old) for entry, old in zip(reported, before)] == [{"green_score", "green_blocks", "padding_px"}] * 4
    _, second = run(tmp_path, codes8, islands)  # the same islands checked again: the same report
    assert second["islands"] == first["islands"]
