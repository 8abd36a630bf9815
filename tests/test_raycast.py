"""The ray caster of bake-map (tangentbake/bakemap/raycast.py and its compiled twin in
tangentbake/_raycast.c): the BVH traversal finds exactly what a loop over every triangle finds,
no ray slips between the triangles of a closed mesh, ties go to the lowest triangle index, and
the result does not depend on the thread count or on which version runs."""

from __future__ import annotations

import numpy as np
import pytest

from tangentbake import kernels
from tangentbake.bakemap import raycast as R
from tangentbake.bench import generate

FIELDS = ("triangle", "t", "b1", "b2")


def _bits(hits: R.Hits):
    return tuple(np.ascontiguousarray(getattr(hits, name)).tobytes() for name in FIELDS)


def _assert_same(a: R.Hits, b: R.Hits):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name


def _brute(positions, faces, origins, directions, t_max) -> R.Hits:
    """Every (ray, triangle) pair through the same triangle test, no tree: the smallest
    (t, triangle index) per ray among the pairs accepted, zero-area and non-finite triangles
    left out (and those whose edge products overflow)."""
    origins, directions, t_max = R._rays(origins, directions, t_max)
    k, m = len(origins), len(faces)
    corners = positions[faces]
    with np.errstate(all="ignore"):
        normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    usable = np.isfinite(corners).all(axis=(1, 2)) & np.isfinite(normal).all(axis=1) & (normal != 0.0).any(axis=1)
    setup = R._Setup(origins, directions, t_max)
    ray, triangle = np.repeat(np.arange(k), m), np.tile(np.arange(m), k)
    accepted, t, b1, b2 = R._test_pairs(corners.reshape(m, 9), setup, ray, triangle)
    accepted &= setup.valid[ray] & usable[triangle]
    hits = R._empty_hits(k)
    for r in range(k):  # the plain loop: first by t, then by index
        mine = np.flatnonzero(accepted & (ray == r))
        if len(mine):
            best = mine[np.lexsort((triangle[mine], t[mine]))[0]]
            hits.triangle[r], hits.t[r], hits.b1[r], hits.b2[r] = triangle[best], t[best], b1[best], b2[best]
    return hits


def _versions():
    """The numpy version, and the compiled one where it is built."""
    versions = [("numpy", R.cast.numpy)]
    if kernels.native() is not None:
        versions.append(("compiled", R.cast.compiled))
    return versions


def _soup(rng, m, scale=1.0, offset=0.0):
    """m random triangles (some tiny, some large, some sharing corners) and rays aimed at them."""
    positions = rng.normal(size=(3 * m, 3)) * scale + offset
    faces = rng.integers(0, 3 * m, size=(m, 3))
    faces[: m // 4] = rng.permutation(3 * m)[: 3 * (m // 4)].reshape(-1, 3)
    return positions, faces


def _aimed_rays(rng, positions, faces, k, spread=3.0):
    """k rays: most aimed at random points of random triangles (their edges and corners too), the
    rest random."""
    corners = positions[faces[rng.integers(0, len(faces), size=k)]]
    w = rng.random((k, 3))
    w[rng.random(k) < 0.2, 0] = 0.0  # on an edge
    w[rng.random(k) < 0.1] = (1.0, 0.0, 0.0)  # on a corner
    w /= w.sum(axis=1, keepdims=True)
    target = (w[:, :, None] * corners).sum(axis=1)
    center, size = positions.mean(axis=0), positions.std() * spread
    origins = center + rng.normal(size=(k, 3)) * size
    directions = target - origins
    stray = rng.random(k) < 0.2
    directions[stray] = rng.normal(size=(int(stray.sum()), 3))
    return origins, directions


@pytest.mark.parametrize("seed", range(8))
def test_hits_equal_a_loop_over_every_triangle(seed):
    rng = np.random.default_rng(seed)
    scale, offset = [(1.0, 0.0), (1e-3, 0.0), (1.0, 1e6), (1e4, -3.0)][seed % 4]
    m = int(rng.integers(1, 300))
    positions, faces = _soup(rng, m, scale, offset)
    pinched = rng.random(m) < 0.05
    faces[pinched, 1] = faces[pinched, 0]  # coincident corners
    dup = rng.integers(0, m, size=max(1, m // 10))
    faces = np.concatenate([faces, faces[dup]])  # the same triangles again: ties
    origins, directions = _aimed_rays(rng, positions, faces, 400)
    directions *= rng.choice([1.0, 1e-3, 1e3], size=(len(directions), 1))  # not unit
    t_max = np.where(rng.random(len(origins)) < 0.3, rng.random(len(origins)) * 2.0, np.inf)
    expected = _brute(positions, faces, origins, directions, t_max)
    assert (expected.triangle >= 0).mean() > 0.3  # most rays hit: the comparison means something
    assert (expected.triangle >= len(faces) - len(dup)).sum() == 0  # each tie went to the lower index
    bvh = R.build(positions, faces)
    for name, version in _versions():
        _assert_same(version(bvh, origins, directions, t_max, threads=2), expected)


def test_hits_lie_on_their_triangle_at_their_barycentrics():
    rng = np.random.default_rng(20)
    positions, faces = _soup(rng, 200)
    origins, directions = _aimed_rays(rng, positions, faces, 2000)
    hits = R.cast(R.build(positions, faces), origins, directions, np.inf)
    hit = hits.triangle >= 0
    assert hit.mean() > 0.5
    corners = positions[faces[hits.triangle[hit]]]
    b1, b2 = hits.b1[hit], hits.b2[hit]
    assert (b1 >= 0).all() and (b2 >= 0).all() and (b1 + b2 <= 1.0 + 1e-12).all() and (hits.t[hit] >= 0).all()
    on_triangle = (1.0 - b1 - b2)[:, None] * corners[:, 0] + b1[:, None] * corners[:, 1] + b2[:, None] * corners[:, 2]
    on_ray = origins[hit] + hits.t[hit][:, None] * directions[hit]
    np.testing.assert_allclose(on_ray, on_triangle, atol=1e-9 * np.abs(positions).max())
    # and the first one: no triangle hit closer, by an independent test (Moller-Trumbore) away
    # from the edges, where both must agree
    o, d = origins[hit], directions[hit]
    all_corners = positions[faces]
    e1, e2 = all_corners[:, 1] - all_corners[:, 0], all_corners[:, 2] - all_corners[:, 0]
    p = np.cross(d[:, None], e2[None])
    det = (e1[None] * p).sum(axis=2)
    s = o[:, None] - all_corners[None, :, 0]
    with np.errstate(all="ignore"):
        u = (s * p).sum(axis=2) / det
        q = np.cross(s, e1[None])
        v = (d[:, None] * q).sum(axis=2) / det
        t = (e2[None] * q).sum(axis=2) / det
    margin = 1e-6
    clear = (u > margin) & (v > margin) & (u + v < 1 - margin) & (t > 0) & (np.abs(det) > 1e-9)
    closer = clear & (t < hits.t[hit][:, None] * (1 - 1e-9))
    assert not closer.any()


def _closed_mesh(rng, level=3):
    """A closed icosphere with every vertex pushed to a random radius in [0.7, 1.3]."""
    directions, faces = generate.icosphere(level)
    return directions * rng.uniform(0.7, 1.3, size=(len(directions), 1)), faces


def test_no_ray_slips_between_the_triangles_of_a_closed_mesh():
    rng = np.random.default_rng(1)
    positions, faces = _closed_mesh(rng)
    bvh = R.build(positions, faces)
    a, b = positions[faces[:, 0]], positions[faces[:, 1]]
    targets = [positions, 0.5 * (a + b), a + rng.random((len(a), 1)) * (b - a)]  # corners, edge midpoints, edge points
    for origin in ([0.0, 0.0, 0.0], [0.1, -0.2, 0.15], [0.3, 0.3, 0.3]):
        for target in targets:
            directions = target - np.array(origin)
            origins = np.broadcast_to(origin, directions.shape)
            for name, version in _versions():
                hits = version(bvh, origins, directions, np.inf)
                assert (hits.triangle >= 0).all(), (name, origin)
                # and from outside, aimed back through the same points
                far = np.array(origin) + 3.0 * directions
                assert (version(bvh, far, -directions, np.inf).triangle >= 0).all(), (name, origin)


def test_rays_along_the_axes_through_grid_corners_of_a_cube_never_miss():
    # a cube of integer grid points, split into triangles both ways: from integer points inside,
    # rays to every grid corner and edge midpoint run exactly along shared edges and corners (for
    # most of them the sheared coordinates are exact and the edge functions exactly zero)
    n = 4
    g = np.arange(n + 1, dtype=np.float64) - n / 2
    quads, points = [], {}

    def vertex(p):
        return points.setdefault(tuple(p), len(points))

    for axis in range(3):
        for side in (g[0], g[-1]):
            for i in range(n):
                for j in range(n):
                    corner = []
                    for di, dj in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        p = [0.0, 0.0, 0.0]
                        p[axis], p[(axis + 1) % 3], p[(axis + 2) % 3] = side, g[i + di], g[j + dj]
                        corner.append(vertex(p))
                    quads.append(corner)
    quads = np.array(quads)
    flip = (np.arange(len(quads)) % 3) == 0
    faces = np.concatenate(
        [
            np.where(flip[:, None], quads[:, [0, 1, 3]], quads[:, [0, 1, 2]]),
            np.where(flip[:, None], quads[:, [1, 2, 3]], quads[:, [0, 2, 3]]),
        ]
    )
    positions = np.array(list(points), dtype=np.float64)
    bvh = R.build(positions, faces)
    targets = np.concatenate([positions, 0.5 * (positions[faces[:, 0]] + positions[faces[:, 1]])])
    for origin in ([0.0, 0.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 1.0], [0.5, 0.25, -1.0]):
        directions = targets - np.array(origin)
        origins = np.broadcast_to(origin, directions.shape)
        for name, version in _versions():
            hits = version(bvh, origins, directions, np.inf)
            assert (hits.triangle >= 0).all(), (name, origin)
            np.testing.assert_allclose(hits.t, 1.0, rtol=1e-14, atol=0)  # at the target, on the cube


def _grid(n, rng):
    """An n x n grid of unit squares in the plane z = 0 (two triangles each), faces shuffled."""
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    positions = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = (i * (n + 1) + j).ravel()
    faces = np.concatenate([np.stack([v, v + n + 1, v + n + 2], 1), np.stack([v, v + n + 2, v + 1], 1)])
    return positions, faces[rng.permutation(len(faces))]


def test_a_ray_through_a_shared_corner_or_edge_hits_the_lowest_index_around_it():
    rng = np.random.default_rng(2)
    positions, faces = _grid(6, rng)
    bvh = R.build(positions, faces)
    # every interior grid corner and edge midpoint, approached along exact slanted directions
    tilt = np.array([[0.0, 0.0], [0.25, -0.5], [-0.75, 0.125]])
    edge_a, edge_b = positions[faces[:, [0, 1, 2]]], positions[faces[:, [1, 2, 0]]]
    points = np.concatenate([positions, (0.5 * (edge_a + edge_b)).reshape(-1, 3)])
    points = np.unique(points, axis=0)
    inner = (points[:, :2] > 0).all(axis=1) & (points[:, :2] < 6).all(axis=1)
    points = points[inner]
    for a, b in tilt:
        d = np.array([a, b, -1.0])
        origins = points - 4.0 * d
        directions = np.broadcast_to(d, origins.shape)
        # the triangles whose closed area holds the point: corner, or both ends of an edge
        corners = positions[faces][:, :, :2]
        expected = []
        for p in points[:, :2]:
            e = np.roll(corners, -1, axis=1) - corners
            r = p - corners
            cross = e[:, :, 0] * r[:, :, 1] - e[:, :, 1] * r[:, :, 0]
            holds = (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)
            assert holds.sum() in (2, 6)  # an edge's two triangles or a corner's six
            expected.append(np.flatnonzero(holds).min())
        for name, version in _versions():
            hits = version(bvh, origins, directions, np.inf)
            np.testing.assert_array_equal(hits.triangle, expected)
            np.testing.assert_array_equal(hits.t, 4.0)


def test_the_tie_rule_smallest_t_then_lowest_index():
    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]])
    # triangles 0 and 3 at z = 0, 1 and 2 at z = 1 (2 the same as 1, wound the other way)
    faces = np.array([[0, 1, 2], [3, 4, 5], [5, 4, 3], [2, 1, 0]])
    bvh = R.build(positions, faces)
    origins = np.array([[0.25, 0.25, 5.0], [0.25, 0.25, -5.0], [0.25, 0.25, 0.5]])
    directions = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -2.0]])
    for name, version in _versions():
        hits = version(bvh, origins, directions, np.inf)
        assert hits.triangle.tolist() == [1, 0, 0]
        assert hits.t.tolist() == [4.0, 5.0, 0.25]
        assert hits.b1.tolist() == [0.25, 0.25, 0.25] and hits.b2.tolist() == [0.25, 0.25, 0.25]


def test_t_max_bounds_the_hit_inclusively_in_units_of_the_direction():
    positions = np.array([[-1.0, -1, -2], [3, -1, -2], [-1, 3, -2]])
    bvh = R.build(positions, np.array([[0, 1, 2]]))
    origins = np.zeros((5, 3))
    directions = np.array([[0.0, 0.0, -1.0]] * 4 + [[0.0, 0.0, -4.0]])
    t_max = np.array([2.0, np.nextafter(2.0, 0.0), np.inf, -1.0, 0.5])
    for name, version in _versions():
        hits = version(bvh, origins, directions, t_max)
        assert hits.triangle.tolist() == [0, -1, 0, -1, 0]
        assert hits.t.tolist() == [2.0, np.inf, 2.0, np.inf, 0.5]
        scalar = version(bvh, origins, directions, 2.0)
        assert scalar.triangle.tolist() == [0, 0, 0, 0, 0]
        # behind the origin: t < 0 is never a hit
        assert version(bvh, origins, -directions, np.inf).triangle.tolist() == [-1] * 5


def test_misses_and_rays_that_cannot_be_cast():
    positions = np.array([[-1.0, -1, -2], [3, -1, -2], [-1, 3, -2]])
    bvh = R.build(positions, np.array([[0, 1, 2]]))
    nan, inf = np.nan, np.inf
    origins = np.array([[0.0, 0, 0], [nan, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [inf, 0, 0], [5.0, 5, 0], [0, 0, 0]])
    directions = np.array([[0.0, 0, -1], [0, 0, -1], [0, nan, -1], [0, 0, -inf], [0, 0, 0], [0, 0, -1], [0, 0, -1], [0, 0, -1]])
    t_max = np.array([inf, inf, inf, inf, inf, inf, inf, nan])
    for name, version in _versions():
        hits = version(bvh, origins, directions, t_max)
        assert hits.triangle.tolist() == [0, -1, -1, -1, -1, -1, -1, -1]
        assert hits.t.tolist() == [2.0] + [inf] * 7
        assert hits.b1[1:].tolist() == [0.0] * 7 and hits.b2[1:].tolist() == [0.0] * 7
    empty = R.build(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    for name, version in _versions():
        hits = version(empty, origins, directions, inf)
        assert hits.triangle.tolist() == [-1] * 8
        none = version(bvh, np.zeros((0, 3)), np.zeros((0, 3)), inf)
        assert none.triangle.shape == (0,) and none.t.dtype == np.float64


def test_zero_area_and_non_finite_triangles_are_never_hit():
    nan = np.nan
    positions = np.array(
        [[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 2, 0], [0.5, 0.5, 0], [nan, 0, 0], [1, 1, 1e308], [1, 1, -1e308]]
    )
    # coincident corners, a repeated index, exactly collinear corners, a NaN corner, and one big
    # enough for its edge products to overflow; the last triangle is the only real one, below
    faces = np.array([[0, 1, 1], [2, 2, 2], [0, 4, 3], [0, 1, 5], [0, 6, 7], [0, 1, 2]])
    positions = np.concatenate([positions, [[0.0, 0, -1], [1, 0, -1], [0, 1, -1]]])
    faces[-1] = [8, 9, 10]
    bvh = R.build(positions, faces)
    assert bvh.index.tolist() == [5]
    origins = np.array([[0.25, 0.25, 1.0], [0.5, 0.5, 1.0], [0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [1.0, 1.0, 1.0]])
    directions = np.tile([0.0, 0.0, -1.0], (5, 1))
    for name, version in _versions():
        hits = version(bvh, origins, directions, np.inf)
        assert hits.triangle.tolist() == [5, 5, 5, 5, -1]
        assert hits.t.tolist() == [2.0] * 4 + [np.inf]
        assert np.isfinite(hits.b1).all() and np.isfinite(hits.b2).all()


def test_the_tree_is_a_function_of_the_mesh_and_bad_faces_are_refused():
    rng = np.random.default_rng(3)
    positions, faces = _closed_mesh(rng, 4)
    a, b = R.build(positions, faces), R.build(positions.copy(), faces.copy())
    for name in ("nodes", "triangles", "index"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes()
    assert (a.leaves, a.triangle_count) == (b.leaves, b.triangle_count)
    assert sorted(a.index.tolist()) == list(range(len(faces)))
    # every node's box holds its children's and every leaf's its triangles'
    first_leaf = a.leaves - 1
    for node in range(first_leaf):
        for child in (2 * node + 1, 2 * node + 2):
            if child < len(a.nodes) and a.nodes[child, 0] <= a.nodes[child, 3]:
                assert (a.nodes[node, :3] <= a.nodes[child, :3]).all() and (a.nodes[node, 3:] >= a.nodes[child, 3:]).all()
    corners = a.triangles.reshape(-1, 3, 3)
    leaf = np.repeat(np.arange(a.leaves), np.diff(np.arange(a.leaves + 1) * len(corners) // a.leaves)) + first_leaf
    assert np.isin(np.diff(np.arange(a.leaves + 1) * len(corners) // a.leaves), np.arange(R.LEAF // 2, R.LEAF + 1)).all()
    assert (a.nodes[leaf, :3] < corners.min(axis=1)).all() and (a.nodes[leaf, 3:] > corners.max(axis=1)).all()
    with pytest.raises(ValueError, match="vertex outside"):
        R.build(positions, np.array([[0, 1, len(positions)]]))
    with pytest.raises(ValueError, match="must be"):
        R.build(positions[:, :2], faces)
    with pytest.raises(ValueError, match="t_max"):
        R.cast(a, np.zeros((2, 3)), np.ones((2, 3)), np.ones(3))


def _bumpy_rays(rng, k, positions):
    """k bake-like rays: from a cage at radius 1.1 toward the centre (some tilted), t_max 0.3,
    plus some from inside outward and some with no t_max."""
    d = rng.normal(size=(k, 3))
    d /= np.sqrt((d * d).sum(axis=1, keepdims=True))
    origins = 1.1 * d
    directions = -d + rng.normal(scale=0.05, size=(k, 3))
    t_max = np.full(k, 0.3)
    out = rng.random(k) < 0.1
    origins[out] = 0.0
    directions[out] = d[out]
    t_max[rng.random(k) < 0.1] = np.inf
    return origins, directions, t_max


def test_the_thread_count_changes_no_bit():
    rng = np.random.default_rng(4)
    primitive, _ = generate.bumpy_sphere(20_000)
    bvh = R.build(primitive.positions, primitive.faces)
    origins, directions, t_max = _bumpy_rays(rng, 70_000, primitive.positions)
    for (name, version), k in zip(_versions(), (20_000, 70_000)):  # the numpy one on fewer
        runs = [_bits(version(bvh, origins[:k], directions[:k], t_max[:k], threads=threads)) for threads in (1, 2, 7)]
        assert runs[0] == runs[1] == runs[2], name
    hits = R.cast(bvh, origins, directions, t_max)
    assert (hits.triangle >= 0).mean() > 0.9


@pytest.mark.native
def test_compiled_and_numpy_give_the_same_bits(monkeypatch):
    # the registered twin (tests/test_native.py lists it) on a displaced sphere with bake-like
    # rays, and on a random soup at an offset with rays from everywhere
    rng = np.random.default_rng(5)
    primitive, _ = generate.bumpy_sphere(80_000)
    cases = [(primitive.positions, primitive.faces, *_bumpy_rays(rng, 50_000, primitive.positions))]
    centres = rng.random((3000, 1, 3))  # small triangles in a cube far from the origin
    positions = (1e3 + centres + rng.normal(scale=0.03, size=(3000, 3, 3))).reshape(-1, 3)
    faces = np.arange(9000).reshape(3000, 3)
    origins, directions = _aimed_rays(rng, positions, faces, 20_000)
    cases.append((positions, faces, origins, directions, np.inf))
    for positions, faces, origins, directions, t_max in cases:
        bvh = R.build(positions, faces)
        monkeypatch.setenv("TANGENTBAKE_NATIVE", "0")
        plain = R.cast(bvh, origins, directions, t_max)
        monkeypatch.setenv("TANGENTBAKE_NATIVE", "1")
        compiled = R.cast(bvh, origins, directions, t_max)
        _assert_same(plain, compiled)
        assert (plain.triangle >= 0).mean() > 0.5
        monkeypatch.setattr(R, "WIDE", False)  # the baseline traversal where the AVX2 one ran (the same one elsewhere)
        _assert_same(plain, R.cast(bvh, origins, directions, t_max))
        monkeypatch.setattr(R, "WIDE", True)


def _texel_rays(rng, k, scale):
    """k bake-like rays four by four as neighbouring texels cast them: each group of four from
    points a texel (``scale``) apart on a sphere of radius 1.1, toward the centre, nearly
    parallel; some groups with a lane that differs (another octant, a NaN origin, a zero
    direction, its own t_max)."""
    base = rng.normal(size=(k // 4, 1, 3))
    base /= np.sqrt((base * base).sum(axis=2, keepdims=True))
    points = base + rng.normal(scale=scale, size=(k // 4, 4, 3))
    points /= np.sqrt((points * points).sum(axis=2, keepdims=True))
    origins = (1.1 * points).reshape(-1, 3)
    directions = -points.reshape(-1, 3) + rng.normal(scale=scale, size=(len(origins), 3))
    t_max = np.full(len(origins), 0.3)
    odd = rng.integers(0, 4, size=k // 4) + 4 * np.arange(k // 4)
    kind = rng.integers(0, 8, size=k // 4)
    directions[odd[kind == 0]] *= -1.0
    origins[odd[kind == 1]] = np.nan
    directions[odd[kind == 2]] = 0.0
    t_max[odd[kind == 3]] = rng.uniform(0.0, 0.2, size=int((kind == 3).sum()))
    return origins, directions, t_max


@pytest.mark.native
@pytest.mark.parametrize("scale", [1e-4, 3e-3])
def test_neighbouring_rays_cast_together_give_each_rays_own_bits(monkeypatch, scale):
    # four neighbouring rays that share their dominant axis and signs walk the tree together
    # (raycast_four in tangentbake/_raycast.c): each must still get exactly its own answer, the
    # numpy version's and the one-ray walk's, bit for bit, also on shared edges and corners
    rng = np.random.default_rng(9)
    primitive, _ = generate.bumpy_sphere(20_000)
    bvh = R.build(primitive.positions, primitive.faces)
    origins, directions, t_max = _texel_rays(rng, 40_000, scale)
    monkeypatch.setenv("TANGENTBAKE_NATIVE", "0")
    plain = R.cast(bvh, origins, directions, t_max)
    monkeypatch.setenv("TANGENTBAKE_NATIVE", "1")
    _assert_same(plain, R.cast(bvh, origins, directions, t_max))
    monkeypatch.setattr(R, "WIDE", False)
    _assert_same(plain, R.cast(bvh, origins, directions, t_max))
    monkeypatch.setattr(R, "WIDE", True)
    assert (plain.triangle >= 0).mean() > 0.8
    # a grid's shared corners and edges, four parallel rays at a time, with every starting offset
    positions, faces = _grid(6, rng)
    grid = R.build(positions, faces)
    points = np.unique(np.concatenate([positions, 0.5 * (positions[faces[:, 0]] + positions[faces[:, 1]])]), axis=0)
    d = np.array([0.25, -0.5, -1.0])
    for shift in range(4):
        o = (points - 4.0 * d)[shift:]
        monkeypatch.setenv("TANGENTBAKE_NATIVE", "0")
        plain = R.cast(grid, o, np.broadcast_to(d, o.shape), np.inf)
        monkeypatch.setenv("TANGENTBAKE_NATIVE", "1")
        _assert_same(plain, R.cast(grid, o, np.broadcast_to(d, o.shape), np.inf))


@pytest.mark.native
def test_the_compiled_partition_gives_the_numpy_leaf_order(monkeypatch):
    # the build's one compiled step: ties in every axis (a grid of equal sums, repeated rows),
    # leaves of 2, 3 and 4 triangles, and one leaf
    rng = np.random.default_rng(6)
    for kept in (1, 3, 4, 5, 9, 17, 100, 1000, 12_345):
        for kind in ("spread", "ties"):
            sums = rng.normal(size=(kept, 3))
            if kind == "ties":
                sums = np.round(sums * 2.0) / 2.0
                sums[::3] = sums[0]
            leaves = R._leaf_count(kept)
            plain, compiled = R.partition.numpy(sums, leaves), R.partition.compiled(sums, leaves)
            assert plain.tobytes() == compiled.tobytes(), (kept, kind)
            assert sorted(plain.tolist()) == list(range(kept))
            edges = np.arange(leaves + 1) * kept // leaves
            for j in range(leaves):  # each leaf in ascending order
                assert (np.diff(plain[edges[j] : edges[j + 1]]) > 0).all()
            if leaves > 1:  # the root's split: the left half on the widest axis is the smaller
                axis = int(np.argmax(sums.max(axis=0) - sums.min(axis=0)))
                half = edges[leaves // 2]
                left, right = sums[plain[:half], axis], sums[plain[half:], axis]
                assert left.max() <= right.min()
    # the compiled one splits the top levels alone and then one subtree per core: any core count
    primitive, _ = generate.bumpy_sphere(20_000)
    corners = primitive.positions[primitive.faces]
    sums = (corners[:, 0] + corners[:, 1]) + corners[:, 2]
    leaves = R._leaf_count(len(sums))
    expected = R.partition.numpy(sums, leaves)
    for cores in (1, 2, 3, 8):
        monkeypatch.setattr(R.os, "cpu_count", lambda: cores)
        assert R.partition.compiled(sums, leaves).tobytes() == expected.tobytes(), cores
    with pytest.raises(ValueError, match="power of two"):
        R.partition.compiled(np.zeros((5, 3)), 3)
    with pytest.raises(ValueError, match="not a node"):
        kernels.native().raycast_partition(np.zeros((8, 3)), 2, np.arange(8), 1, 2, True)
    with pytest.raises(IndexError, match="outside the sums"):
        kernels.native().raycast_partition(np.zeros((8, 3)), 2, np.arange(8) + 1, 0, 2, True)
