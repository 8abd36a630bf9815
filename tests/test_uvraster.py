"""The one UV rasterizer (tangentbake/uvraster.py): its edge rule (top-left, exact), watertight
coverage of closed atlases, overlaps, REPEAT wrapping, degenerate and tiled triangles, the
lowest-index rule, the interpolated attributes, and validate's island masks being its texels."""

from __future__ import annotations

from fractions import Fraction

import normalmap_fixtures as F
import numpy as np
import pytest
from scipy.spatial import Delaunay

from tangentbake.uvraster import Rasterization, claims, coverage, rasterize
from tangentbake.validate import MeshUV, Thresholds, build_islands


def claim_counts(triangles, w, h, stats=None):
    """(h, w) int: how many triangles claim each texel centre."""
    counts = np.zeros(w * h, dtype=np.int64)
    for texels, _ in claims(triangles, w, h, stats):
        np.add.at(counts, texels, 1)
    return counts.reshape(h, w)


def run(triangles, w, h):
    """(owner per texel or -1, the run's counts), checking that every texel comes once."""
    stats = Rasterization(w, h)
    owner = np.full(w * h, -1)
    for part in rasterize(triangles, w, h, stats):
        assert (owner[part.texels] == -1).all()
        owner[part.texels] = part.triangles
    assert stats.texels == np.count_nonzero(owner >= 0)
    return owner.reshape(h, w), stats


def tiling(w, h, seed, on_centres=30, inner=60):
    """Triangles tiling [0, 1]² exactly (a Delaunay triangulation: shared edges, shared corners),
    with corners on the square's border, at random, and exactly on texel centres; also the
    lines u = k/8, v = k/8 of corners, which at some sizes run through texel centres."""
    rng = np.random.default_rng(seed)
    g = np.arange(9) / 8.0
    border = [(a, b) for a in g for b in g if a in (0.0, 1.0) or b in (0.0, 1.0)]
    grid = [(a, b) for a in g[1:-1] for b in g[1:-1]]
    random = rng.uniform(0.01, 0.99, (inner, 2))
    centres = np.stack([(rng.integers(0, w, on_centres) + 0.5) / w, (rng.integers(0, h, on_centres) + 0.5) / h], axis=1)
    points = np.unique(np.concatenate([np.array(border), np.array(grid), random, centres]), axis=0)
    return points[Delaunay(points).simplices]


# --- the edge rule: watertight -----------------------------------------------------------------


@pytest.mark.parametrize("w,h", [(16, 16), (64, 64), (37, 23), (300, 77), (128, 96)])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_closed_atlas_covers_every_texel_centre_exactly_once(w, h, seed):
    triangles = tiling(w, h, seed)
    stats = Rasterization(w, h)
    counts = claim_counts(triangles, w, h, stats)
    assert (counts == 1).all()  # no centre claimed twice, none missed (shared edges and corners)
    owner, run_stats = run(triangles, w, h)
    assert (owner >= 0).all() and run_stats.contested == 0 and run_stats.texels == w * h
    assert stats.degenerate == run_stats.degenerate == 0


def test_corners_and_edges_exactly_on_centres_in_a_structured_grid():
    # Quads on a texel-aligned lattice: every corner is a texel centre and every edge runs through
    # centres (the diagonals too). Its corners span centres 0..24 x 0..16: the last column and
    # row lie on its right and bottom edges, which the rule gives to the triangles beyond.
    w, h = 25, 17
    counts = claim_counts(lattice_atlas(24, 16) * np.array([24 / 25, 16 / 17]), w, h)
    inside = np.zeros((h, w), dtype=bool)
    inside[:16, :24] = True
    assert (counts[inside] == 1).all() and counts.sum() == inside.sum()


def test_the_ownership_rule_right_of_an_edge_below_a_horizontal_one():
    # The unit square's two halves at 8 x 8: centres on the diagonal (x = y) go to the triangle to
    # the diagonal's right (larger x), triangle 0, whatever the order.
    square = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=np.float64)
    for order in ([0, 1], [1, 0]):
        owner = coverage(square[order], 8, 8)
        right = order.index(0)
        i = np.arange(8)
        assert (owner[i, i] == right).all()
        assert (owner[np.triu_indices(8, 1)] == right).all() and (owner[np.tril_indices(8, -1)] == 1 - right).all()
    # A horizontal edge through a row of centres (v = 4.5 / 8): the row goes to the rectangle below.
    c = 4.5 / 8
    top = [[(0, 0), (1, 0), (1, c)], [(0, 0), (1, c), (0, c)]]
    bottom = [[(0, c), (1, c), (1, 1)], [(0, c), (1, 1), (0, 1)]]
    for stack in (top + bottom, bottom + top):
        owner = coverage(np.array(stack, dtype=np.float64), 8, 8)
        below = 2 if stack[0] == top[0] else 0
        assert np.isin(owner[4:], [below, below + 1]).all() and not np.isin(owner[:4], [below, below + 1]).any()
    # A vertical edge through a column of centres (u = 3.5 / 8): the column goes to the right.
    c = 3.5 / 8
    left = [[(0, 0), (c, 0), (c, 1)], [(0, 0), (c, 1), (0, 1)]]
    right = [[(c, 0), (1, 0), (1, 1)], [(c, 0), (1, 1), (c, 1)]]
    owner = coverage(np.array(left + right, dtype=np.float64), 8, 8)
    assert np.isin(owner[:, 3:], [2, 3]).all() and np.isin(owner[:, :3], [0, 1]).all()


def test_a_fan_around_a_corner_on_a_centre_gives_it_to_one_triangle():
    # Eight triangles around the centre of texel (5, 5), a ring of corners on centres too.
    w = h = 11
    centre = np.array([5.5, 5.5]) / w
    ring = [(2, 5), (2, 2), (5, 2), (8, 2), (8, 5), (8, 8), (5, 8), (2, 8)]
    ring = [(np.array(p) + 0.5) / w for p in ring]
    triangles = np.array([(centre, ring[k], ring[(k + 1) % 8]) for k in range(8)])
    counts = claim_counts(triangles, w, h)
    assert counts[5, 5] == 1
    assert counts.max() == 1 and counts[2:8, 2:8].min() == 1  # the half-open square [2, 8)²
    owner = coverage(triangles, w, h)
    # The corner goes to the triangle holding the centres just to its right: (centre, (8,5), (8,8)).
    assert owner[5, 5] == 4 and owner[5, 6] == 4


# --- overlaps and the lowest-index rule --------------------------------------------------------


def test_mirrored_halves_on_the_same_texels_are_contested_and_the_lowest_index_wins():
    w, h = 40, 24
    atlas = tiling(w, h, 5)
    mirrored = atlas[:, ::-1].copy()  # the same UV triangles wound the other way (a mirrored half)
    both = np.concatenate([atlas, mirrored])
    assert (claim_counts(both, w, h) == 2).all()
    owner, stats = run(both, w, h)
    assert stats.contested == w * h  # one lost claim per texel: only the true overlaps
    assert np.array_equal(owner, coverage(atlas, w, h))  # the lower copy wins everywhere
    owner, stats = run(np.concatenate([mirrored, atlas]), w, h)
    assert stats.contested == w * h and np.array_equal(owner, coverage(mirrored, w, h))
    # A partial overlap: a triangle laid over part of the atlas loses where it overlaps.
    patch = np.array([[[0.1, 0.1], [0.6, 0.15], [0.3, 0.7]]])
    owner, stats = run(np.concatenate([atlas, patch]), w, h)
    assert stats.contested == np.count_nonzero(coverage(patch, w, h) >= 0) > 0
    assert (owner < len(atlas)).all()


def exact_claims(triangles, w, h):
    """(texel, triangle) pairs by the edge rule in exact rational arithmetic: a centre strictly
    inside, or on an edge with the triangle on its right (larger x) or, for a horizontal edge,
    below it (larger y); each triangle in the tile of its centroid, its texels wrapped."""
    out = set()
    for t, corners in enumerate(triangles):
        uv = [(Fraction(float(u)), Fraction(float(v))) for u, v in corners]
        su = (uv[0][0] + uv[1][0] + uv[2][0]) // 3
        sv = (uv[0][1] + uv[1][1] + uv[2][1]) // 3
        p = [((u - su) * w - Fraction(1, 2), (v - sv) * h - Fraction(1, 2)) for u, v in uv]
        area = (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[2][0] - p[0][0]) * (p[1][1] - p[0][1])
        if area == 0:
            continue
        s = 1 if area > 0 else -1
        x0, x1 = int(min(q[0] for q in p)) - 1, int(max(q[0] for q in p)) + 1
        y0, y1 = int(min(q[1] for q in p)) - 1, int(max(q[1] for q in p)) + 1
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                inside = True
                for a, b in ((0, 1), (1, 2), (2, 0)):
                    (xa, ya), (xb, yb) = p[a], p[b]
                    e = s * ((xb - xa) * (y - ya) - (yb - ya) * (x - xa))
                    owned = s * (yb - ya) < 0 if ya != yb else s * (xb - xa) > 0
                    inside &= e > 0 or (e == 0 and owned)
                if inside:
                    out.add(((y % h) * w + x % w, t))
    return out


def exact_edges(corners):
    """Whether every edge of each triangle (texel units) is horizontal or rises by a power of two
    (0.5, 1, 2, ...), so that its crossings of the rows are computed without rounding."""
    dy = np.abs(corners[:, [1, 2, 0], 1] - corners[:, :, 1])
    return ((dy == 0) | (np.exp2(np.round(np.log2(np.where(dy > 0, dy, 1.0)))) == dy)).all(axis=1)


@pytest.mark.parametrize("case", ["random", "ties"])
def test_claims_and_owners_match_the_exact_rule_including_wrap(case):
    rng = np.random.default_rng(11)
    if case == "random":
        # Dyadic UVs (the texel coordinates are exact), some across the tile border, some in
        # other tiles (they wrap back).
        w, h = 29, 17
        triangles = rng.integers(-200, 1224, (200, 3, 2)) / 1024.0
        triangles[::7] += [2.0, -1.0]
    else:
        # Corners on texel centres and half-texels, edges whose crossings are exact: many centres
        # exactly on edges and corners, where only the tie rule decides.
        w, h = 32, 16
        texel = rng.integers(-4, 36, (4000, 1, 2)) + rng.integers(-20, 21, (4000, 3, 2)) / 2.0
        texel = texel[exact_edges(texel)][:200]
        triangles = (texel + 0.5) / np.array([w, h], dtype=np.float64)
    triangles = triangles[np.ptp(triangles, axis=1).max(axis=1) < 0.9]
    assert len(triangles) > 60
    got = set()
    for texels, owners in claims(triangles, w, h):
        got |= set(zip(texels.tolist(), owners.tolist()))
    expected = exact_claims(triangles, w, h)
    assert got == expected
    lowest = np.full(w * h, -1)
    for texel, t in sorted(expected, key=lambda pair: -pair[1]):
        lowest[texel] = t
    owner, stats = run(triangles, w, h)
    assert np.array_equal(owner.ravel(), lowest)
    assert stats.contested == len(expected) - np.count_nonzero(lowest >= 0) > 0


def test_the_weights_reproduce_the_texel_centres_and_the_attributes_are_interpolated():
    rng = np.random.default_rng(7)
    w, h = 61, 47
    triangles = rng.uniform(0.0, 1.0, (40, 1, 2)) + rng.uniform(-0.3, 0.3, (40, 3, 2))
    triangles[::5] += 2.0
    for part in rasterize(triangles, w, h, attributes=triangles):
        x, y = part.texels % w, part.texels // w
        du = part.values[0] - (x + 0.5) / w
        dv = part.values[1] - (y + 0.5) / h
        assert np.abs(du - np.rint(du)).max() < 1e-9 and np.abs(dv - np.rint(dv)).max() < 1e-9
    for part in rasterize(triangles, w, h):
        assert np.abs(part.values.sum(axis=0) - 1.0).max() < 1e-12
        assert part.values.min() > -1e-9 and part.values.max() < 1.0 + 1e-9


# --- REPEAT wrapping ---------------------------------------------------------------------------


def lattice_atlas(w, h, step=4):
    """[0, 1]² less its last texel rows, tiled by quads of step x step texels with corners on
    texel centres, split along alternating diagonals (crossings exact when w / h is 1)."""
    xs = (np.arange(0, w + 1, step) + 0.5) / w
    ys = (np.arange(0, h + 1, step) + 0.5) / h
    triangles = []
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            a, b, c, d = (xs[i], ys[j]), (xs[i + 1], ys[j]), (xs[i + 1], ys[j + 1]), (xs[i], ys[j + 1])
            triangles += [(a, b, c), (a, c, d)] if (i + j) % 2 else [(a, b, d), (b, c, d)]
    return np.array(triangles)


def test_an_atlas_moved_by_whole_tiles_covers_the_same_texels():
    # Moved by whole tiles, an exactly computed atlas (dyadic corners, exact crossings) covers the
    # same texels with the same owners; any closed atlas still covers each texel once.
    w = h = 32
    atlas = lattice_atlas(w, h)
    reference = coverage(atlas, w, h)
    assert np.count_nonzero(reference >= 0) == 32 * 32
    for shift in ([1.0, 0.0], [-2.0, 3.0], [5.0, -1.0]):
        assert np.array_equal(coverage(atlas + shift, w, h), reference)
    rounded = tiling(37, 23, 7, on_centres=10)
    for shift in ([1.0, 0.0], [-2.0, 3.0], [5.0, -1.0]):
        assert (claim_counts(rounded + shift, 37, 23) == 1).all()


def test_a_closed_atlas_across_the_tile_border_wraps_and_covers_once():
    # The square [0.5, 1.5] x [0.25, 1.25]: its triangles fall in four tiles, those sharing an edge
    # across a tile border included; wrapped, it covers the map exactly once.
    w, h = 32, 20
    atlas = tiling(w, h, 9) + [0.5, 0.25]
    centroids = np.floor(atlas.mean(axis=1))
    assert len(np.unique(centroids, axis=0)) == 4
    assert (claim_counts(atlas, w, h) == 1).all()
    owner, stats = run(atlas, w, h)
    assert (owner >= 0).all() and stats.contested == 0


# --- degenerate and tiled triangles ------------------------------------------------------------


def test_degenerate_and_tiled_triangles_claim_nothing_and_are_counted():
    w, h = 16, 16
    good = np.array([[[0.1, 0.1], [0.9, 0.1], [0.5, 0.9]]])
    bad = np.array(
        [
            [[0.2, 0.2], [0.2, 0.2], [0.2, 0.2]],  # one point
            [[0.1, 0.1], [0.5, 0.5], [0.9, 0.9]],  # collinear
            [[0.0, 0.5], [1.0, 0.5], [0.5, 0.5]],  # collinear, along a row
            [[np.nan, 0.1], [0.5, 0.5], [0.9, 0.1]],  # not finite
            [[0.0, 0.0], [1.5, 0.0], [0.0, 0.5]],  # wider than a tile
        ]
    )
    stats = Rasterization(w, h)
    both = np.concatenate([bad, good])
    got = [(texels, owners) for texels, owners in claims(both, w, h, stats)]
    assert all((owners == len(bad)).all() for _, owners in got)
    assert stats.triangles == 6 and stats.degenerate == 4 and stats.tiled == 1
    assert np.array_equal(coverage(both, w, h) >= 0, coverage(good, w, h) >= 0)
    assert list(rasterize(bad, w, h)) == []


# --- validate's islands are the rasterizer's texels --------------------------------------------


def test_island_masks_are_the_rasterizers_coverage():
    # Quads whose edges fall on texel centres at this size (u = k/8 at 300 x 77 wide: x integer for
    # odd k), touching: the first two share an edge (welded by value, one island), the third only
    # a corner (an island of its own). The masks are coverage() >= 0, no texel twice.
    rects = [(0.125, 0.125, 0.375, 0.5), (0.375, 0.125, 0.625, 0.5), (0.625, 0.5, 0.875, 0.875)]
    positions, uvs, faces = F.island_quads(rects)
    islands = build_islands([MeshUV("quads", positions, uvs, faces)], 300, 77, Thresholds())
    owner = coverage(uvs[faces], 300, 77)
    assert len(islands.islands) == 2
    assert np.array_equal(islands.labels >= 0, owner >= 0)
    island_of_triangle = np.array([0, 0, 0, 0, 1, 1])
    assert np.array_equal(islands.labels[owner >= 0], island_of_triangle[owner[owner >= 0]])
    assert islands.overlap_texels == 0


# --- the compiled per-texel step --------------------------------------------------------------


@pytest.mark.native
@pytest.mark.parametrize("attributes", [False, True])
def test_the_compiled_texels_are_the_numpy_twins_chunk_for_chunk(monkeypatch, attributes):
    from tangentbake import kernels

    rng = np.random.default_rng(23)
    w, h = 97, 61
    # overlapping random triangles (contested texels), some across the tile border and in other
    # tiles (spans that wrap), some degenerate or wider than a tile, and a closed atlas
    random = rng.uniform(0.0, 1.0, (300, 1, 2)) + rng.uniform(-0.25, 0.25, (300, 3, 2))
    random[::9] += [3.0, -2.0]
    random[::31, 2] = random[::31, 1]
    random[::37, 0] += [1.5, 0.0]
    triangles = np.concatenate([tiling(w, h, 4), random])
    values = rng.normal(size=(len(triangles), 3, 5)) if attributes else None

    def chunks():
        stats = Rasterization(w, h)
        parts = list(rasterize(triangles, w, h, stats, attributes=values, pairs=700, texels=300))
        return parts, stats

    monkeypatch.setenv("TANGENTBAKE_NATIVE", "0")
    assert not kernels.available()
    plain, plain_stats = chunks()
    monkeypatch.setenv("TANGENTBAKE_NATIVE", "1")
    assert kernels.available()
    compiled, compiled_stats = chunks()
    assert plain_stats == compiled_stats and plain_stats.contested > 0 and plain_stats.tiled > 0
    assert len(plain) == len(compiled) > 10
    for a, b in zip(plain, compiled):
        assert a.texels.dtype == b.texels.dtype and np.array_equal(a.texels, b.texels)
        assert np.array_equal(a.triangles, b.triangles)
        assert a.values.shape == b.values.shape
        assert np.ascontiguousarray(a.values).tobytes() == np.ascontiguousarray(b.values).tobytes()


@pytest.mark.native
def test_the_compiled_texels_refuse_spans_outside_the_map():
    from tangentbake import kernels

    native = kernels.native()
    one = np.zeros(1, dtype=np.int64)
    owner = np.full(16, 5, dtype=np.int32)
    out = np.zeros(8, dtype=np.int64)
    values = np.zeros((1, 8))
    first = np.zeros((1, 1))
    for count, base in ((5, 0), (3, 14), (-1, 0)):  # wider than the map, past its last row, negative
        with pytest.raises(ValueError, match="do not fit"):
            native.uvraster_texels(
                one, np.array([count]), np.array([base]), one, first, first, owner, 5, 4, 0, 1, out, out.copy(), values
            )
    for triangle in (-1, 5):  # a span's triangle outside the ones the owner array numbers
        with pytest.raises(ValueError, match="do not fit"):
            native.uvraster_texels(
                one, np.array([2]), one, np.array([triangle]), first, first, owner, 5, 4, 0, 1, out, out.copy(), values
            )
    with pytest.raises(ValueError, match="more than the int32 owner array numbers"):
        native.uvraster_texels(one, np.array([2]), one, one, first, first, owner, 2**31, 4, 0, 1, out, out.copy(), values)
    assert (owner == 5).all()  # nothing claimed by a refused call
    with pytest.raises(ValueError, match="do not fit"):  # more texels than the output holds
        native.uvraster_texels(
            one, np.array([4]), one, one, first, first, owner, 5, 4, 0, 1, out[:3], out[:3].copy(), values[:, :3]
        )
