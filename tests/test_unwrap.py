"""xatlas unwrapping: contract, glTF orientation, determinism across processes."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import FIXTURES

from tangentbake.errors import InputError, MissingDependency
from tangentbake.ingest import load
from tangentbake.ingest.unwrap import unwrap

pytest.importorskip("xatlas")

ROOT = Path(__file__).resolve().parent.parent
SPOT = ROOT / "fixtures" / "Spot" / "spot_triangulated.obj"


def _sphere():
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(sphere.vertices, dtype=np.float64), np.asarray(sphere.faces, dtype=np.int64)


def test_contract_on_a_sphere():
    positions, faces = _sphere()
    uvs, new_faces, vertex_map = unwrap(positions, faces)
    assert uvs.dtype == np.float64 and new_faces.dtype == np.int64 and vertex_map.dtype == np.int64
    assert uvs.shape == (len(vertex_map), 2)
    assert uvs.min() >= 0.0 and uvs.max() <= 1.0
    # Same triangles in the same order, each corner mapped back to its input vertex.
    np.testing.assert_array_equal(vertex_map[new_faces], faces)
    # A closed sphere needs seams: some vertices are split.
    assert len(vertex_map) > len(positions)
    # Every triangle gets a non-degenerate UV triangle.
    t = uvs[new_faces]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    assert np.all(np.abs(area) > 0)


def test_orientation_matches_the_xatlas_chart_image(monkeypatch):
    # The glTF convention puts v = 0 at the image top (row 0). xatlas's own chart image must have
    # a chart pixel under every face centroid at row = v·height; this pins "no flip needed".
    import importlib

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")  # the module, not the function
    monkeypatch.setattr(unwrap_module, "PART_TRIANGLES", 10**9)  # one mesh, as charted below
    monkeypatch.setattr(unwrap_module, "PLANAR_TRIANGLES", 10**9)  # tried as one part: not near-planar, so xatlas's
    positions, faces = _sphere()
    uvs, new_faces, _ = unwrap(positions, faces)
    # The same two xatlas steps unwrap takes (chart, then pack the charts as a UV mesh), the
    # pack with xatlas's chart image.
    scaled = positions - (positions.max(axis=0) + positions.min(axis=0)) / 2
    scaled = (scaled / np.max(np.ptp(positions, axis=0))).astype(np.float32)
    [(_, chart_faces, chart_uvs)], _ = unwrap_module.chart_chunk([(scaled, faces.astype(np.uint32))])
    area = unwrap_module._surface_area(scaled, faces)
    atlas = unwrap_module.pack(chart_uvs, chart_faces, 1024, area, create_image=True)
    assert isinstance(atlas, unwrap_module.Packed) and atlas.chart_image is not None
    image = atlas.chart_image
    height, width = image.shape[:2]
    assert np.array_equal(np.asarray(atlas[0][2], dtype=np.float64).clip(0, 1), uvs)
    centroid = uvs[new_faces].mean(axis=1)
    rows = np.minimum((centroid[:, 1] * height).astype(int), height - 1)
    cols = np.minimum((centroid[:, 0] * width).astype(int), width - 1)
    assert np.all(image[rows, cols].reshape(len(rows), -1).sum(axis=1) > 0)


def test_scale_and_translation_do_not_change_the_atlas():
    positions, faces = _sphere()
    a = unwrap(positions, faces)
    b = unwrap(positions * 1000.0 + 5.0e3, faces)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


_SCRIPT = """
import hashlib, sys
import numpy as np
from tangentbake.ingest import load
from tangentbake.ingest.unwrap import unwrap
p = load(sys.argv[1]).primitives[0]
uvs, faces, vertex_map = unwrap(p.positions, p.faces)
h = hashlib.sha256()
for a in (uvs, faces, vertex_map):
    h.update(np.ascontiguousarray(a).tobytes())
sys.stdout.write(h.hexdigest())
"""


def test_spot_is_byte_identical_across_processes():
    runs = [
        subprocess.run([sys.executable, "-c", _SCRIPT, str(SPOT)], cwd=ROOT, capture_output=True, text=True, check=True).stdout
        for _ in range(2)
    ]
    primitive = load(SPOT).primitives[0]
    uvs, faces, vertex_map = unwrap(primitive.positions, primitive.faces)
    here = hashlib.sha256()
    for a in (uvs, faces, vertex_map):
        here.update(np.ascontiguousarray(a).tobytes())
    assert runs[0] == runs[1] == here.hexdigest()
    np.testing.assert_array_equal(vertex_map[faces], primitive.faces)


_MIXED_SCRIPT = """
import hashlib, json, sys
import numpy as np
from tangentbake.bench.generate import torus
from tangentbake.ingest.unwrap import unwrap
primitive, _ = torus(120, 100)
positions = np.asarray(primitive.positions, dtype=np.float64).copy()
rough = positions[:, 0] > 0.0
positions[rough] += 0.005 * np.random.default_rng(3).standard_normal((int(rough.sum()), 3))
report = {}
digest = hashlib.sha256()
for a in unwrap(positions, primitive.faces, report=report):
    digest.update(np.ascontiguousarray(a).tobytes())
print(json.dumps([digest.hexdigest(), report["projected"], report["partitions"]]))
"""


def test_projected_and_xatlas_charts_are_the_same_bytes_with_simd_off_and_without_the_c_kernels():
    """A torus half smooth (projected charts), half rough (xatlas): the same atlas installed,
    with numpy's SIMD dispatch off and with the numpy twins of the compiled kernels."""
    import os

    from helpers import simd_off_value

    answers = []
    for extra in ({}, {"NPY_DISABLE_CPU_FEATURES": simd_off_value()}, {"TANGENTBAKE_NATIVE": "0"}):
        env = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "TANGENTBAKE_NATIVE")}
        env.update(extra)
        done = subprocess.run(
            [sys.executable, "-c", _MIXED_SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True, check=True
        )
        answers.append(json.loads(done.stdout))
    assert answers[0] == answers[1] == answers[2], answers
    assert 1 <= answers[0][1] < answers[0][2] - 8, answers  # projected pieces, and several xatlas partitions


def test_degenerate_triangles_keep_their_place():
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [2, 0, 0]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [1, 3, 2], [0, 1, 4], [1, 1, 3]], dtype=np.int64)  # collinear, repeated
    uvs, new_faces, vertex_map = unwrap(positions, faces)
    np.testing.assert_array_equal(vertex_map[new_faces], faces)
    assert np.isfinite(uvs).all()


def test_missing_xatlas_is_a_missing_dependency(monkeypatch):
    monkeypatch.setitem(sys.modules, "xatlas", None)  # makes `import xatlas` raise ImportError
    positions, faces = _sphere()
    with pytest.raises(MissingDependency) as info:
        unwrap(positions, faces)
    assert info.value.package == "xatlas"
    assert str(info.value) == "UV unwrapping needs the package 'xatlas' — pip install xatlas"


def _covered_twice(uvs, faces, size=1024):
    """Texel centres of a size² grid that lie inside more than one UV triangle (strictly)."""
    t = uvs[faces] * size  # (m, 3, 2) in texels
    lo = np.floor(t.min(axis=1) - 0.5).astype(np.int64).clip(0, size - 1)
    hi = np.ceil(t.max(axis=1) - 0.5).astype(np.int64).clip(0, size - 1)
    w, h = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    count = w * h
    tri = np.repeat(np.arange(len(faces)), count)
    offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    x = lo[tri, 0] + offset % w[tri]
    y = lo[tri, 1] + offset // w[tri]
    px, py = x + 0.5, y + 0.5
    a, b, c = t[tri, 0], t[tri, 1], t[tri, 2]

    def edge(p, q):
        return (q[:, 0] - p[:, 0]) * (py - p[:, 1]) - (q[:, 1] - p[:, 1]) * (px - p[:, 0])

    e0, e1, e2 = edge(a, b), edge(b, c), edge(c, a)
    inside = ((e0 > 0) & (e1 > 0) & (e2 > 0)) | ((e0 < 0) & (e1 < 0) & (e2 < 0))
    hits = np.bincount((y * size + x)[inside], minlength=size * size)
    return int(np.count_nonzero(hits > 1)), int(np.count_nonzero(hits))


def test_bunny_atlas_quality_and_no_overlap():
    """The scan without UVs: partitions charted on their own, packed together — utilization
    >= 0.45, area stretch <= 1.15, no two triangles over one texel, UVs in [0, 1]."""
    from tangentbake import ingest

    primitive = ingest.load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    report = {}
    uvs, new_faces, vertex_map = unwrap(primitive.positions, primitive.faces, report=report)
    assert report["partitions"] > 1 and report["charts"] >= report["partitions"]
    assert report["utilization"] >= 0.45 and report["stretch"] <= 1.15, report
    assert uvs.min() >= 0.0 and uvs.max() <= 1.0
    np.testing.assert_array_equal(vertex_map[new_faces], primitive.faces)
    overlapping, covered = _covered_twice(uvs, new_faces)
    assert covered > 0.4 * 1024 * 1024 and overlapping == 0


def _claimed_twice(uvs, faces, size=4096):
    """Texel centres of a size² map claimed by more than one UV triangle (uvraster's edge rule:
    0 on an atlas whose triangles only meet edge to edge), and the texels covered."""
    from tangentbake import uvraster

    stats = uvraster.Rasterization(size, size)
    for _ in uvraster.rasterize(uvs[faces], size, size, stats=stats):
        pass
    return stats.contested, stats.texels


def _noisy_torus(noise=0.003):
    """A 100,000-triangle scan-like surface: the welded torus of tests/bench/bench_unwrap.py
    with every vertex moved by seeded noise of about a third of its edges (0.003 units); the
    unwrap before the overlap repair covered 156 texel centres of it twice at 4096²."""
    from tangentbake.bench.generate import torus

    primitive, _ = torus(250, 200)
    positions = np.asarray(primitive.positions, dtype=np.float64)
    _, first, inverse = np.unique(np.round(positions, 9), axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    positions, faces = positions[first[order]], rank[inverse.ravel()][primitive.faces]
    return positions + noise * np.random.default_rng(1).standard_normal(positions.shape), faces


@pytest.mark.parametrize("mesh", ["bunny", "noisy torus"])
def test_no_texel_is_covered_twice_at_4096(mesh):
    """The scan and a noisy 100k surface: xatlas leaves a few charts overlapping themselves (the
    bunny: 3 texel centres at 4096², the noisy torus 156, before the repair); the unwrap cuts the
    overlapping triangles out as charts of their own. No texel centre is claimed twice, and the
    atlas keeps its quality."""
    if mesh == "bunny":
        primitive = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
        positions, faces = primitive.positions, primitive.faces
    else:
        positions, faces = _noisy_torus()
        assert len(faces) == 100_000
    report = {}
    uvs, new_faces, vertex_map = unwrap(positions, faces, report=report)
    np.testing.assert_array_equal(vertex_map[new_faces], faces)
    assert uvs.min() >= 0.0 and uvs.max() <= 1.0
    contested, covered = _claimed_twice(uvs, new_faces)
    assert contested == 0 and covered > 0.25 * 4096 * 4096
    if mesh == "bunny":
        assert report["utilization"] >= 0.45 and report["stretch"] <= 1.15, report


def _tri(*points):
    return np.array(points, dtype=np.float64)


def test_orientation_is_exact_on_a_grid_and_off_it():
    """Near-collinear and exactly collinear triples, on a grid of 2^-30 (settled in float64 by
    _orientation_on_grid) and off it (the rational fallback): every sign the exact one."""
    from fractions import Fraction

    from tangentbake.ingest.unwrap import _orientation, _orientation_on_grid

    rng = np.random.default_rng(5)
    k = 3000
    p = rng.integers(-(2**23), 2**23, size=(k, 2))
    d = rng.integers(-(2**11), 2**11, size=(k, 2))
    r = p + rng.integers(-3, 4, size=k)[:, None] * d + rng.integers(-1, 2, size=(k, 2)) * (rng.random(k) < 0.5)[:, None]
    grid = [
        np.ldexp(c.astype(np.float64), -30) for c in (p[:, 0], p[:, 1], p[:, 0] + d[:, 0], p[:, 1] + d[:, 1], r[:, 0], r[:, 1])
    ]
    x = rng.random(k)  # off the grid: r on or beside the line through p and q, in float64
    px, py, qx, qy = rng.random(k), rng.random(k), rng.random(k), rng.random(k)
    off = [px, py, qx, qy, px + x * (qx - px), py + x * (qy - py)]
    for coordinates in (grid, off):
        got = _orientation(*coordinates)
        want = []
        for row in zip(*(c.tolist() for c in coordinates)):
            a, b, c, e, f, g = (Fraction(v) for v in row)
            exact = (c - a) * (g - b) - (e - b) * (f - a)
            want.append(float((exact > 0) - (exact < 0)))
        np.testing.assert_array_equal(got, want)
    assert (got != 0.0).all()  # off the grid, none exactly on the line
    grid_signs = _orientation(*grid)
    assert (grid_signs == 0.0).sum() > k // 10 and (grid_signs != 0.0).sum() > k // 10
    # On the grid every row is settled without the rational fallback.
    sign = np.zeros(k)
    assert not _orientation_on_grid(sign, np.ones(k, dtype=bool), grid).any()
    np.testing.assert_array_equal(sign, grid_signs)


def test_overlapping_pairs_is_exact_on_touching_and_overlapping_triangles():
    from tangentbake.ingest.unwrap import overlapping_pairs

    uvs = _tri([0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5], [0.2, 0.2], [2, 0], [3, 0], [2, 1])
    faces = np.array(
        [
            [0, 1, 2],  # 0
            [1, 3, 2],  # 1: shares the edge 1-2 with 0, across it: apart
            [2, 1, 5],  # 2: across the edge 1-2 but folded back over 0 (reversed winding): meets 0, not 1
            [6, 7, 8],  # 3: far away, meets none
        ]
    )
    np.testing.assert_array_equal(overlapping_pairs(uvs, faces), [[0, 2]])
    # A corner exactly on another's edge is touching, not overlapping; a hair inside overlaps.
    uvs = _tri([0, 0], [1, 0], [0, 1], [0.5, 0.5], [1, 1], [0.5, 0.5 - 2.0**-40])
    assert len(overlapping_pairs(uvs, np.array([[0, 1, 2], [3, 1, 4]]))) == 0
    np.testing.assert_array_equal(overlapping_pairs(uvs, np.array([[0, 1, 2], [5, 1, 4]])), [[0, 1]])


def test_a_fan_wrapping_past_a_full_turn_is_cut_apart():
    """Eight triangles around one vertex, each turning 60 degrees: the fan overlaps itself (480
    degrees) with every triangle the same winding and no boundary edges crossing at the centre.
    The screen names the chart; the cut leaves no two triangles of one piece overlapping."""
    from tangentbake import fpmath
    from tangentbake.ingest.unwrap import overlapping_pairs, separate_overlaps, suspect_charts

    angles = np.arange(9) * np.pi / 3.0
    ring = np.stack([fpmath.cos(angles) * (1.0 + 0.05 * np.arange(9)), fpmath.sin(angles) * (1.0 + 0.05 * np.arange(9))], 1)
    uvs = np.concatenate([[[0.0, 0.0]], ring]) + 5.0
    faces = np.array([[0, k + 1, k + 2] for k in range(8)])
    chart = np.zeros(8, dtype=np.int64)
    assert list(suspect_charts(uvs, faces, chart)) == [0]
    assert len(overlapping_pairs(uvs, faces)) > 0
    new_uvs, new_faces, copied, cut = separate_overlaps(uvs, faces, chart)
    assert cut > 0 and len(new_uvs) == len(uvs) + len(copied)
    np.testing.assert_array_equal(new_uvs[: len(uvs)], uvs)
    # Every new vertex copies an original one (moved away, the same shape).
    assert copied.max() < len(uvs)
    # Pieces: connected through shared vertex indices; no two triangles of one piece overlap.
    piece = np.arange(8)
    for _ in range(8):
        for a in range(8):
            for b in range(8):
                if set(new_faces[a]) & set(new_faces[b]):
                    piece[a] = piece[b] = min(piece[a], piece[b])
    pairs = overlapping_pairs(new_uvs, new_faces)
    assert not any(piece[a] == piece[b] for a, b in pairs)
    # A chart that is one-to-one passes the screen and is left as it is.
    part = faces[:5]  # 300 degrees: one-to-one
    assert list(suspect_charts(uvs, part, chart[:5])) == []
    same_uvs, same_faces, none, zero = separate_overlaps(uvs, part, chart[:5])
    assert same_uvs is uvs and same_faces is part and len(none) == 0 and zero == 0


def _reference_partition(points, faces, limit):
    """The definition, one part at a time: split at the median of the centroids along the
    longest axis (lower n // 2 first, equal coordinates in face order), number by first face."""
    centroids = (points[faces[:, 0]].astype(np.float64) + points[faces[:, 1]] + points[faces[:, 2]]) / 3.0
    pending, finished = [np.arange(len(faces))], []
    while pending:
        members = pending.pop()
        if len(members) <= limit:
            finished.append(members)
            continue
        c = centroids[members]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        order = members[np.lexsort((members, c[:, axis]))]
        pending += [order[: len(order) // 2], order[len(order) // 2 :]]
    part = np.zeros(len(faces), dtype=np.int64)
    for number, members in enumerate(sorted(finished, key=lambda members: members.min())):
        part[members] = number
    return part


@pytest.mark.parametrize("native", ["1", "0"])  # the compiled splits (tangentbake/_unwrap.c) and their numpy twin
@pytest.mark.parametrize("limit", [1, 7, 100, 1000])
def test_partition_is_the_recursive_median_split(limit, native, monkeypatch):
    monkeypatch.setenv("TANGENTBAKE_NATIVE", native)
    from tangentbake.bench.generate import torus
    from tangentbake.ingest.unwrap import partition

    # A grid torus has many equal centroid coordinates (the tie rule matters); a shuffled bunny
    # slice has none and an irregular layout.
    grid, _ = torus(60, 40)
    bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    shuffled = bunny.faces[np.random.default_rng(7).permutation(len(bunny.faces))[:9000]]
    for points, faces in ((grid.positions.astype(np.float32), grid.faces), (bunny.positions.astype(np.float32), shuffled)):
        got = partition(points, faces, limit)
        np.testing.assert_array_equal(got, _reference_partition(points, faces, limit))
        sizes = np.bincount(got)
        assert sizes.max() <= limit and (limit == 1 or sizes.min() > limit // 2)


def test_one_and_two_workers_give_the_same_atlas(monkeypatch):
    """Chunks of partitions are charted in worker processes: the atlas may not depend on how
    many (the work is cut into the same chunks, and packed once)."""
    import importlib

    from tangentbake.bench.generate import torus
    from tangentbake.ingest.unwrap import CHUNK_PARTS, PART_TRIANGLES

    # Near-planar parts of at least 250 triangles only (the partition is made in this process):
    # with the default's smaller ones even the rough half below is mostly projected.
    monkeypatch.setattr(importlib.import_module("tangentbake.ingest.unwrap"), "PLANAR_TRIANGLES", 250)

    primitive, _ = torus(120, 100)  # 24,000 triangles: partitions of 750
    assert len(primitive.faces) > 2 * CHUNK_PARTS * PART_TRIANGLES
    # Half of it rough (seeded noise of about a third of an edge): xatlas charts its partitions in
    # several chunks, the smooth rest is projected.
    positions = np.asarray(primitive.positions, dtype=np.float64).copy()
    rough = positions[:, 0] > 0.0
    positions[rough] += 0.003 * np.random.default_rng(3).standard_normal((int(rough.sum()), 3))
    one, two = {}, {}
    first = unwrap(positions, primitive.faces, report=one, workers=1)
    second = unwrap(positions, primitive.faces, report=two, workers=2)
    for x, y in zip(first, second):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    assert one == two and one["projected"] >= 1 and one["partitions"] - one["projected"] > 2 * CHUNK_PARTS, one
    assert one["utilization"] >= 0.50 and one["stretch"] <= 1.05, one
    _, covered = _covered_twice(first[0], first[1])
    assert _covered_twice(first[0], first[1])[0] == 0 and covered > 0.4 * 1024 * 1024


def _reference_planar_partition(points, faces, limit):
    """partition(planar=True) by its definition, one part at a time: a part stops splitting
    where it has at most ``limit`` triangles or its projection passes _near_planar alone."""
    from tangentbake.ingest.unwrap import PLANAR_MAX_TRIANGLES, _near_planar, _unit_normals, cross_rows

    p = points.astype(np.float64)
    weighted = cross_rows(p, faces)
    normals, areas = _unit_normals(weighted)
    centroids = (p[faces[:, 0]] + p[faces[:, 1]] + p[faces[:, 2]]) / 3.0
    pending, finished = [np.arange(len(faces))], []
    while pending:
        members = np.sort(pending.pop())
        zero = np.zeros(len(members), dtype=np.int64)
        flat = len(members) <= PLANAR_MAX_TRIANGLES and bool(
            _near_planar(normals[members], areas[members], weighted[members], zero, 1)[0]
        )
        if len(members) <= limit or flat:
            finished.append((members, flat))
            continue
        c = centroids[members]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        order = members[np.lexsort((members, c[:, axis]))]
        pending += [order[: len(order) // 2], order[len(order) // 2 :]]
    part = np.zeros(len(faces), dtype=np.int64)
    planar = []
    for number, (members, flat) in enumerate(sorted(finished, key=lambda item: item[0].min())):
        part[members] = number
        planar.append(flat)
    return part, np.array(planar, dtype=bool)


@pytest.mark.parametrize("native", ["1", "0"])
@pytest.mark.parametrize("limit", [50, 250])
def test_planar_partition_is_its_definition(limit, native, monkeypatch):
    monkeypatch.setenv("TANGENTBAKE_NATIVE", native)
    from tangentbake.bench.generate import torus
    from tangentbake.ingest.unwrap import partition

    grid, _ = torus(120, 100)
    bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    seen = []
    for points, faces in ((grid.positions.astype(np.float32), grid.faces), (bunny.positions.astype(np.float32), bunny.faces)):
        got, planar = partition(points, faces, limit, planar=True)
        want, want_planar = _reference_planar_partition(points, faces, limit)
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(planar, want_planar)
        seen.append(planar)
        # The groups of 4 * limit on the way: the plain partition's, except inside a near-planar
        # part that stopped above that size (which is one group).
        again, again_planar, group = partition(points, faces, limit, planar=True, group_limit=4 * limit)
        np.testing.assert_array_equal(again, got)
        np.testing.assert_array_equal(again_planar, planar)
        plain = partition(points, faces, 4 * limit)
        big = np.bincount(got)[got] > 4 * limit
        assert not big.any() or planar[got[big]].all()
        for labels in (group, plain):
            inside = labels[~big]
            first = np.full(int(labels.max()) + 1, len(labels))
            np.minimum.at(first, inside, np.flatnonzero(~big))
            seen_first = np.unique(inside)
            assert np.array_equal(np.argsort(first[seen_first], kind="stable"), np.arange(len(seen_first)))
        np.testing.assert_array_equal(
            np.unique(group[~big], return_inverse=True)[1], np.unique(plain[~big], return_inverse=True)[1]
        )
        for part in np.unique(got[big]):  # each big near-planar part is one group of its own
            assert len(np.unique(group[got == part])) == 1 and not np.isin(group[got == part], group[got != part]).any()
    assert np.concatenate(seen).any() and not np.concatenate(seen).all()


def test_a_smooth_surface_is_projected_with_the_atlas_figures():
    """The 100k-triangle torus of tests/bench/bench_unwrap.py: every partition near-planar, so
    every chart a projection (no partition left to xatlas, so none merged); utilization >= 0.50, area stretch <= 1.05, no texel centre in two
    triangles at 1024² nor claimed twice at 4096², UVs in [0, 1], the same bytes twice."""
    positions, faces = _noisy_torus(noise=0.0)
    report = {}
    uvs, new_faces, vertex_map = unwrap(positions, faces, report=report)
    assert report["projected"] == report["partitions"] > 100, report
    assert report["utilization"] >= 0.50 and report["stretch"] <= 1.05, report
    np.testing.assert_array_equal(vertex_map[new_faces], faces)
    assert uvs.min() >= 0.0 and uvs.max() <= 1.0
    overlapping, covered = _covered_twice(uvs, new_faces)
    assert overlapping == 0 and covered > 0.45 * 1024 * 1024
    contested, _ = _claimed_twice(uvs, new_faces)
    assert contested == 0
    again = unwrap(positions, faces)
    for x, y in zip((uvs, new_faces, vertex_map), again):
        np.testing.assert_array_equal(x, y)


def test_triangles_of_a_piece_touching_by_a_corner_get_vertices_of_their_own():
    """Two squares of one piece that meet at one corner (as a median split can leave them): the
    packer finds charts by shared edges, so each square becomes a chart with its own copy of the
    corner, and the triangles within a square keep sharing theirs."""
    from tangentbake.ingest.unwrap import project_charts

    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 1, 0], [2, 2, 0], [1, 2, 0]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3], [2, 4, 5], [2, 5, 6]], dtype=np.int64)
    keys = np.arange(len(points), dtype=np.int64)
    vertex_map, new_faces, uvs = project_charts(points, keys, faces, len(points))
    np.testing.assert_array_equal(vertex_map[new_faces], faces)
    first, second = set(new_faces[:2].ravel()), set(new_faces[2:].ravel())
    assert not first & second and len(first) == 4 and len(second) == 4 and len(vertex_map) == 8
    d1, d2 = uvs[new_faces[:, 1]] - uvs[new_faces[:, 0]], uvs[new_faces[:, 2]] - uvs[new_faces[:, 0]]
    np.testing.assert_allclose(0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]), 0.5, rtol=1e-6)


def test_a_projection_that_folds_over_itself_is_cut_apart():
    """A ramp winding one and a half times round (every normal near vertical: the projection
    keeps each triangle's winding but covers the plane twice): project_charts cuts it so that no
    two UV triangles meet, keeps every triangle's corners, and keeps the chart's 3D area."""
    from tangentbake.ingest.unwrap import _unit_normals, cross_rows, overlapping_pairs, project_charts

    turns, rings = 90, 6
    angle = np.linspace(0.0, 3.0 * np.pi, turns + 1)
    radius = np.linspace(1.0, 2.0, rings + 1)
    a, r = np.meshgrid(angle, radius, indexing="ij")
    points = np.stack([r * np.cos(a), r * np.sin(a), 0.02 * a], axis=-1).reshape(-1, 3)
    index = np.arange((turns + 1) * (rings + 1)).reshape(turns + 1, rings + 1)
    q0, q1, q2, q3 = index[:-1, :-1].ravel(), index[1:, :-1].ravel(), index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([q0, q1, q2], 1), np.stack([q0, q2, q3], 1)])
    n = len(points)
    keys = np.arange(n, dtype=np.int64) + 5 * n  # all one piece (number 5)
    vertex_map, new_faces, uvs = project_charts(points, keys, faces, n)
    np.testing.assert_array_equal(vertex_map[new_faces], faces)
    assert len(overlapping_pairs(uvs, new_faces)) == 0
    d1, d2 = uvs[new_faces[:, 1]] - uvs[new_faces[:, 0]], uvs[new_faces[:, 2]] - uvs[new_faces[:, 0]]
    flat = 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    assert (flat > 0.0).all()  # every triangle keeps its winding (none mirrored)
    _, areas = _unit_normals(cross_rows(points, faces))
    assert abs(flat.sum() / areas.sum() - 1.0) < 1e-6  # rounded to a grid of 2^-24 of the layout
    assert len(vertex_map) > n  # something was cut


def _meshes():
    """Three meshes to unwrap at once, and one that cannot be (every triangle of zero area)."""
    from tangentbake.bench.generate import sphere_mesh, torus

    meshes = [(p.positions, p.faces) for p in (torus(40, 30)[0], sphere_mesh(3000)[0], torus(24, 20)[0])]
    flat = np.zeros((4, 3))
    flat[:, 0] = np.arange(4)
    meshes.insert(2, (flat, np.array([[0, 1, 2], [1, 2, 3]])))
    return meshes


def test_meshes_unwrapped_at_once_in_child_processes_equal_one_by_one(monkeypatch):
    import importlib

    U = importlib.import_module("tangentbake.ingest.unwrap")
    meshes = _meshes()
    monkeypatch.setattr(U, "MANY_MIN_TRIANGLES", 0)
    done = []
    U.set_many_workers(2)
    try:
        together = U.unwrap_many(meshes, advance=done.append)
    finally:
        U.set_many_workers(None)
    assert sorted(done) == sorted(len(faces) for _, faces in meshes)
    U.set_many_workers(1)
    try:
        alone = U.unwrap_many(meshes)
    finally:
        U.set_many_workers(None)
    for k, (a, b) in enumerate(zip(together, alone)):
        if k == 2:  # the flat mesh: the same InputError either way
            assert isinstance(a, InputError) and isinstance(b, InputError) and str(a) == str(b)
            assert "zero area" in str(a)
            continue
        expected = unwrap(*meshes[k], report=(report := {}))
        for x, y, z in zip(a[:3], b[:3], expected):
            assert x.dtype == y.dtype == z.dtype
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)
        assert a[3] == b[3] == report and report["charts"] > 0


def test_where_no_child_process_can_start_the_meshes_are_unwrapped_here(monkeypatch):
    import importlib
    import subprocess

    U = importlib.import_module("tangentbake.ingest.unwrap")
    meshes = _meshes()
    monkeypatch.setattr(U, "MANY_MIN_TRIANGLES", 0)
    expected = U.unwrap_many(meshes[:2])

    def refuse(*args, **kwargs):
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(subprocess, "Popen", refuse)
    done = []
    here = U.unwrap_many(meshes, advance=done.append)
    assert sorted(done) == sorted(len(faces) for _, faces in meshes)
    assert isinstance(here[2], InputError)
    for a, b in zip(here[:2], expected):
        for x, y in zip(a[:3], b[:3]):
            np.testing.assert_array_equal(x, y)


def test_a_child_process_that_dies_is_an_internal_error(monkeypatch):
    import importlib

    from tangentbake.errors import InternalError

    U = importlib.import_module("tangentbake.ingest.unwrap")
    monkeypatch.setattr(U, "MANY_MIN_TRIANGLES", 0)
    monkeypatch.setattr(importlib.import_module("tangentbake.ingest.unwrap_workers"), "CHILD", "tangentbake.ingest.no_such_child")
    with pytest.raises(InternalError, match="a worker process died .*No module named 'tangentbake.ingest.no_such_child'"):
        U.unwrap_many(_meshes()[:2])


def test_a_surface_collapsed_beside_long_slivers_is_packed(tmp_path):
    """One vertex of a torus a million units away: normalized to float32 the rest of the surface
    has next to no area, but the slivers to the far vertex are as long as the mesh. Texels per
    unit taken from the area alone crashed xatlas's packer (a segfault) and made the charting
    pack for half a minute. A whole bake in a child, so a crash fails the test."""
    from tangentbake.bench.generate import torus

    primitive, _ = torus(12, 6)
    positions = primitive.positions.copy()
    positions[45] = [0.0, -999999.0, -0.65]
    source = tmp_path / "far.off"
    source.write_text(
        f"OFF\n{len(positions)} {len(primitive.faces)} 0\n"
        + "".join(f"{x:.10f} {y:.10f} {z:.10f}\n" for x, y, z in positions.tolist())
        + "".join(f"3 {a} {b} {c}\n" for a, b, c in primitive.faces.tolist())
    )
    command = [sys.executable, "-m", "tangentbake", "bake", str(source), "-o", str(tmp_path / "out.glb"), "--json"]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    atlas = json.loads(done.stdout)["primitives"][0]["atlas"]
    assert atlas["charts"] >= 1 and 0 < atlas["utilization"] <= 1


def test_an_asset_s_primitives_are_unwrapped_at_once_with_the_bytes_of_one_by_one(tmp_path, monkeypatch):
    """bake_asset unwraps every primitive that needs it ahead of the loop (in child processes when
    there are several): the same primitives, reports and written file as one by one; a primitive
    with UVs is not unwrapped, and one that cannot be unwrapped fails the bake as it would alone."""
    import importlib

    from tangentbake.bake.options import BakeOptions
    from tangentbake.bake.run import bake_asset
    from tangentbake.bench.generate import sphere_mesh, torus
    from tangentbake.gltf.writer import write_asset
    from tangentbake.mesh import Asset

    U = importlib.import_module("tangentbake.ingest.unwrap")
    monkeypatch.setattr(U, "MANY_MIN_TRIANGLES", 0)
    with_uvs = sphere_mesh(800)[0]
    primitives = [p.with_(uvs=None) for p in (torus(40, 30)[0], sphere_mesh(3000)[0], torus(24, 20)[0])]
    asset = Asset(path="many.glb", primitives=primitives[:2] + [with_uvs] + primitives[2:])
    outputs = []
    for workers in (2, 1):
        U.set_many_workers(workers)
        try:
            baked, changes, reports = bake_asset(asset, BakeOptions())
        finally:
            U.set_many_workers(None)
        assert [r["unwrapped"] for r in reports] == [True, True, False, True]
        assert all(r["atlas"]["charts"] > 0 for r in reports if r["unwrapped"])
        out = tmp_path / f"many{workers}.glb"
        write_asset(asset, baked, out, changes)
        outputs.append((out.read_bytes(), reports))
    assert outputs[0] == outputs[1]

    flat = primitives[0].with_(positions=np.zeros_like(primitives[0].positions))
    with pytest.raises(InputError, match="many.glb: .*zero area"):
        bake_asset(Asset(path="many.glb", primitives=[primitives[1], flat]), BakeOptions())


def test_primitives_with_uvs_are_not_prepared_twice(monkeypatch):
    """The look-ahead for primitives to unwrap decides from the UVs alone: a primitive that keeps
    its UVs has its normals checked once, by the bake."""
    import tangentbake.ingest as ingest
    from tangentbake.bake.options import BakeOptions
    from tangentbake.bake.run import bake_asset
    from tangentbake.bench.generate import sphere_mesh
    from tangentbake.mesh import Asset

    calls = []
    repair = ingest.repair_normals
    monkeypatch.setattr(ingest, "repair_normals", lambda *args: calls.append(1) or repair(*args))
    primitives = [sphere_mesh(500)[0], sphere_mesh(600)[0]]
    _, _, reports = bake_asset(Asset(path="two.glb", primitives=primitives), BakeOptions())
    assert len(calls) == 2 and not any(r["unwrapped"] for r in reports)


def _components_by_search(faces):
    """Edge-connected components by breadth-first search, numbered by first triangle."""
    by_edge = {}
    for t, face in enumerate(faces.tolist()):
        for k in range(3):
            by_edge.setdefault(frozenset((face[k], face[(k + 1) % 3])), []).append(t)
    label = [-1] * len(faces)
    count = 0
    for start in range(len(faces)):
        if label[start] >= 0:
            continue
        label[start], queue = count, [start]
        while queue:
            t = queue.pop()
            face = faces[t].tolist()
            for k in range(3):
                for other in by_edge[frozenset((face[k], face[(k + 1) % 3]))]:
                    if label[other] < 0:
                        label[other] = count
                        queue.append(other)
        count += 1
    return np.array(label)


@pytest.mark.parametrize("native", ["1", "0"])  # union-find compiled (tangentbake/_unwrap.c) and the numpy hooking
@pytest.mark.parametrize("vertices", [12, 60, 400])
def test_edge_components_are_those_of_a_search(vertices, native, monkeypatch):
    """The whole-array hooking (no scipy) and its compiled twin give the components a
    breadth-first search gives, numbered by first triangle, on random triangle soups from nearly
    all joined to nearly all apart, and on the bunny in shuffled triangle order (one long
    component)."""
    from tangentbake.ingest.unwrap import _edge_components

    monkeypatch.setenv("TANGENTBAKE_NATIVE", native)
    rng = np.random.default_rng(vertices)
    counts = set()
    for _ in range(20):
        faces = rng.integers(0, vertices, size=(int(rng.integers(1, 400)), 3))
        got = _edge_components(faces)
        np.testing.assert_array_equal(got, _components_by_search(faces))
        counts.add(int(got.max()) + 1)
    assert len(counts) > 1
    if vertices == 400:
        bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
        faces = bunny.faces[rng.permutation(len(bunny.faces))]
        np.testing.assert_array_equal(_edge_components(faces), _components_by_search(faces))


def _index_sum(values):
    """The sum in index order, as np.bincount adds."""
    return float(np.bincount(np.zeros(len(values), dtype=np.int64), weights=values)[0])


def _reference_merge(faces, weighted, piece, pieces, rounds, bound, largest):
    """unwrap._merge_planar by its definition, one piece at a time (loops over pieces and edges)."""
    import importlib

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")

    normals, areas = unwrap_module._unit_normals(weighted)
    edges = {}
    for t, face in enumerate(faces.tolist()):
        for k in range(3):
            u, v = face[k], face[(k + 1) % 3]
            edges.setdefault((min(u, v), max(u, v)), []).append(t)
    refused, passed = set(), set()
    piece = piece.copy()
    for _ in range(rounds):
        members = [np.flatnonzero(piece == k) for k in range(pieces)]
        shared = {}
        for triangles in edges.values():
            for s, t in zip(triangles, triangles[1:]):
                a, b = sorted((int(piece[s]), int(piece[t])))
                if a != b:
                    shared[a, b] = shared.get((a, b), 0) + 1
        name = {pair: (int(members[pair[0]][0]), int(members[pair[1]][0])) for pair in shared}
        open_pairs = {
            pair: w
            for pair, w in shared.items()
            if len(members[pair[0]]) + len(members[pair[1]]) <= largest and name[pair] not in refused
        }
        if not open_pairs:
            break

        def best_of(pairs):
            best = {}
            for (a, b), w in sorted(pairs.items()):
                for x, y in ((a, b), (b, a)):
                    if x not in best or (-w, y) < best[x][0]:
                        best[x] = ((-w, y), y)
            return {x: y for x, (_, y) in best.items()}

        best = best_of(open_pairs)
        passing = {}
        for a, b in sorted(set(tuple(sorted(pair)) for pair in best.items())):
            union = np.concatenate([members[a], members[b]])
            mean = np.array([_index_sum(weighted[members[a], k]) for k in range(3)])
            mean = mean + np.array([_index_sum(weighted[members[b], k]) for k in range(3)])
            length = float(np.sqrt(mean @ mean))
            whole = _index_sum(areas[members[a]]) + _index_sum(areas[members[b]])
            cosine = normals[union] @ (mean / length)
            ratio = np.maximum(cosine, 0.25) * (whole / (0.5 * length))
            spread = _index_sum(areas[union] * np.abs(ratio - 1.0 / ratio)) / (2 * whole)
            if cosine.min() >= 0.25 and spread <= bound:
                passed.add(name[a, b])
            else:
                refused.add(name[a, b])
        passing = {pair: w for pair, w in open_pairs.items() if name[pair] in passed}
        target = np.arange(pieces)
        changed = set()
        while passing:
            best = best_of(passing)
            mutual = [pair for pair in sorted(passing) if best[pair[0]] == pair[1] and best[pair[1]] == pair[0]]
            for a, b in mutual:
                target[b] = a
                changed.update(name[a, b])
            done = {k for pair in mutual for k in pair}
            passing = {pair: w for pair, w in passing.items() if pair[0] not in done and pair[1] not in done}
        passed = {pair for pair in passed if pair[0] not in changed and pair[1] not in changed}
        refused = {pair for pair in refused if pair[0] not in changed and pair[1] not in changed}
        merged = target[piece]
        firsts = sorted({int(np.flatnonzero(merged == k)[0]) for k in np.unique(merged)})
        number = {int(merged[f]): i for i, f in enumerate(firsts)}
        piece = np.array([number[int(k)] for k in merged], dtype=np.int64)
        pieces = len(firsts)
    return piece, pieces


@pytest.mark.parametrize("native", ["1", "0"])  # the union tests compiled (tangentbake/_unwrap.c) and their numpy twin
@pytest.mark.parametrize("bound", [0.02, 0.05])
def test_merged_pieces_are_the_merge_s_definition(bound, native, monkeypatch):
    """Neighbouring near-planar parts merged round by round (each piece proposes the neighbour it
    shares most edges with, two that propose each other merged where their union passes): the
    same pieces as a loop over pieces gives, every merged piece near-planar within the bound, and
    fewer pieces than parts."""
    import importlib

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")

    monkeypatch.setattr(unwrap_module, "MERGE_LOG_STRETCH", bound)
    monkeypatch.setenv("TANGENTBAKE_NATIVE", native)
    positions, faces = _sphere()
    positions = positions + 0.01 * np.random.default_rng(3).standard_normal(positions.shape)
    weighted = unwrap_module.cross_rows(positions, faces)
    leaf = unwrap_module.partition(positions, faces, 16)
    parts = int(leaf.max()) + 1
    got, count = unwrap_module._merge_planar(faces, weighted, leaf, parts)
    want, want_count = _reference_merge(
        faces, weighted, leaf, parts, unwrap_module.MERGE_ROUNDS, bound, unwrap_module.MERGE_MAX_TRIANGLES
    )
    assert count == want_count < parts * 3 // 4
    np.testing.assert_array_equal(got, want)
    normals, areas = unwrap_module._unit_normals(weighted)
    good, spread = unwrap_module._planarity(normals, areas, weighted, got, count)
    several = np.array([len(np.unique(leaf[got == k])) > 1 for k in range(count)])
    assert several.any() and good[several].all() and (spread[several] <= bound).all()


def test_the_bunny_s_near_planar_parts_merge_into_fewer_charts_with_the_atlas_figures():
    """The scan: every near-planar part projected (merged with its neighbours), xatlas charting only
    what they leave of each partition; fewer than 800 charts at a 1024-texel atlas, utilization
    >= 0.50, area stretch <= 1.05, no texel centre in two triangles at 1024², UVs in [0, 1]."""
    primitive = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    report = {}
    uvs, new_faces, vertex_map = unwrap(primitive.positions, primitive.faces, report=report)
    assert report["resolution"] == 1024 and report["charts"] < 800, report
    assert report["projected"] > report["partitions"] - report["projected"], report
    assert report["utilization"] >= 0.50 and report["stretch"] <= 1.05, report
    assert uvs.min() >= 0.0 and uvs.max() <= 1.0
    overlapping, _ = _covered_twice(uvs, new_faces)
    assert overlapping == 0


def _both_versions(kernel, *args):
    """kernel's numpy twin and compiled version on the same arguments: equal, dtype and bits."""
    plain, compiled = kernel.numpy(*args), kernel.compiled(*args)
    if not isinstance(plain, tuple):
        plain, compiled = (plain,), (compiled,)
    assert len(plain) == len(compiled)
    for x, y in zip(plain, compiled):
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y and type(x) is type(y)
    return plain


@pytest.mark.native
def test_the_axis_orders_are_numpy_s_stable_argsort():
    """_axis_orders compiled (a radix sort) against np.argsort(kind="stable"): ties in index order,
    -0.0 equal to 0.0, infinities at the ends and every NaN last, in index order."""
    from tangentbake.ingest.unwrap import _axis_orders

    rng = np.random.default_rng(5)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, -np.nan, 1e-310, -1e-310, 5e-324, -5e-324, 1.0, -1.0])
    columns = np.stack(
        [
            rng.standard_normal(5000),
            rng.integers(-3, 4, 5000).astype(np.float64),  # many equal values
            rng.choice(special, 5000),
        ]
    )
    orders = _both_versions(_axis_orders, columns)[0]
    assert [np.array_equal(orders[k], np.argsort(columns[k], kind="stable")) for k in range(3)] == [True] * 3
    _both_versions(_axis_orders, columns[:1, :1])
    _both_versions(_axis_orders, np.zeros((3, 0)))


@pytest.mark.native
def test_the_compiled_splits_give_the_numpy_parts_groups_and_flags(monkeypatch):
    """partition's splits compiled (tangentbake/_unwrap.c, part by part) and their numpy twin
    (depth by depth): the same parts, near-planar flags and groups once numbered by first
    triangle, on a grid torus (equal centroids), a shuffled rough bunny and random triangles with
    repeated and zero-area ones (a NaN-free stand-in for every branch of the planarity test)."""
    import importlib

    from tangentbake.bench.generate import torus

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")
    grid, _ = torus(120, 100)
    bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    rng = np.random.default_rng(9)
    shuffled = bunny.faces[rng.permutation(len(bunny.faces))]
    points = rng.standard_normal((300, 3))
    points[:10] = 0.0  # zero-area triangles among them
    loose = rng.integers(0, 300, size=(5000, 3))
    loose[::7] = loose[0]  # repeated triangles
    cases = [
        (np.asarray(grid.positions), grid.faces),
        (np.asarray(bunny.positions), shuffled),
        (points, loose),
    ]
    flat_parts = 0
    for positions, faces in cases:
        p = np.asarray(positions, dtype=np.float32).astype(np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        weighted = unwrap_module.cross_rows(p, faces)
        normals, areas = unwrap_module._unit_normals(weighted)
        centroids = (p[faces[:, 0]] + p[faces[:, 1]] + p[faces[:, 2]]) / 3.0
        columns = np.ascontiguousarray(centroids.T)
        grouped = unwrap_module._axis_orders(columns)
        for limit, planar, group_limit in ((32, True, 1000), (50, True, -1), (7, False, -1), (1, True, 4)):
            plain = unwrap_module._split_parts.numpy(columns, grouped, normals, areas, weighted, limit, planar, group_limit)
            compiled = unwrap_module._split_parts.compiled(columns, grouped, normals, areas, weighted, limit, planar, group_limit)
            assert plain[1] == compiled[1]  # as many parts (the group numbers' range may differ: numbers, not counts)
            for k in (0, 3):  # the same classes: numbered by first triangle, equal
                a, b = plain[k], compiled[k]
                if k == 3 and group_limit < 0:
                    assert not a.any() and not b.any()
                    continue
                first_a = np.full(int(a.max()) + 1, len(a))
                np.minimum.at(first_a, a, np.arange(len(a)))
                first_b = np.full(int(b.max()) + 1, len(b))
                np.minimum.at(first_b, b, np.arange(len(b)))
                rank_a, rank_b = np.argsort(np.argsort(first_a)), np.argsort(np.argsort(first_b))
                np.testing.assert_array_equal(rank_a[a], rank_b[b])
                if k == 0:
                    flags_a = np.zeros(len(first_a), dtype=bool)
                    flags_a[rank_a] = plain[2]
                    flags_b = np.zeros(len(first_b), dtype=bool)
                    flags_b[rank_b] = compiled[2]
                    np.testing.assert_array_equal(flags_a, flags_b)
                    flat_parts += int(flags_a.sum()) if planar else 0
        answers = []
        for native in ("1", "0"):  # and partition itself through the switch: the same arrays
            monkeypatch.setenv("TANGENTBAKE_NATIVE", native)
            answers.append(unwrap_module.partition(p, faces, 32, planar=True, group_limit=1000))
        for x, y in zip(*answers):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(x, y)
    assert flat_parts > 100  # the planarity test decides many parts


@pytest.mark.native
@pytest.mark.parametrize("bound", [0.0, 0.05, 1.0])
def test_the_compiled_union_tests_give_the_numpy_answers(bound, monkeypatch):
    """_union_planarity compiled and its numpy twin: the same answer for every pair of the
    bunny's near-planar parts that share an edge and for random pairs (most of them far apart,
    so failing), at a bound that passes none, the merge's, and one that passes most."""
    import importlib

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")
    monkeypatch.setattr(unwrap_module, "MERGE_LOG_STRETCH", bound)
    bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    points = np.asarray(bunny.positions, dtype=np.float32).astype(np.float64)
    faces = np.asarray(bunny.faces, dtype=np.int64)
    leaf, flat = unwrap_module.partition(points, faces, 32, planar=True)
    weighted = unwrap_module.cross_rows(points, faces)
    normals, areas = unwrap_module._unit_normals(weighted)
    pieces = int(leaf.max()) + 1
    count = np.bincount(leaf, minlength=pieces)
    start = np.cumsum(count) - count
    order = np.argsort(leaf, kind="stable")
    rows, cols = unwrap_module._triangle_pairs(faces)
    p, q = leaf[rows], leaf[cols]
    touching = np.unique(np.minimum(p, q)[p != q] * pieces + np.maximum(p, q)[p != q])
    rng = np.random.default_rng(4)
    a = np.concatenate([touching // pieces, rng.integers(0, pieces, 500)])
    b = np.concatenate([touching % pieces, rng.integers(0, pieces, 500)])
    args = (normals, areas, weighted, leaf, pieces, a, b, order, start, count)
    plain = unwrap_module._union_planarity.numpy(*args)
    compiled = unwrap_module._union_planarity.compiled(*args)
    assert plain.dtype == compiled.dtype == bool
    np.testing.assert_array_equal(plain, compiled)
    if bound == 0.0:
        assert not plain.any()
    else:
        assert 0 < plain.sum() < len(plain)
    empty = np.zeros(0, dtype=np.int64)
    assert len(unwrap_module._union_planarity.compiled(*args[:5], empty, empty, *args[7:])) == 0


@pytest.mark.parametrize("native", ["1", "0"])  # grouped by first vertex compiled (tangentbake/_unwrap.c) and the numpy sort
def test_a_half_edge_s_opposite_is_found_as_a_search_finds_it(native, monkeypatch):
    """_has_opposite (one sort, no search) and its compiled twin against a set of the half-edges:
    random faces with repeated, reversed and degenerate edges (a corner twice), and the bunny's."""
    from tangentbake.ingest.unwrap import _has_opposite

    monkeypatch.setenv("TANGENTBAKE_NATIVE", native)
    rng = np.random.default_rng(12)
    bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    cases = [rng.integers(0, max(2, n // 3), size=(n, 3)) for n in (1, 2, 5, 40, 300) for _ in range(20)]
    found = set()
    for faces in cases + [np.asarray(bunny.faces, dtype=np.int64)]:
        a, b = faces.ravel(), np.roll(faces, -1, axis=1).ravel()
        edges = set(zip(a.tolist(), b.tolist()))
        want = np.array([(v, u) in edges for u, v in zip(a.tolist(), b.tolist())], dtype=bool)
        got = _has_opposite(a, b, int(faces.max()) + 1)
        np.testing.assert_array_equal(got, want)
        found.update(want.tolist())
    assert found == {True, False}
    assert len(_has_opposite(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), 1)) == 0


def test_the_quality_report_does_not_depend_on_its_blocks(monkeypatch):
    """atlas_quality computes the triangles' areas a block at a time: blocks of 7 triangles, of one
    and of all of them give the same utilization and stretch, which are those of the definition."""
    import importlib

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")
    rng = np.random.default_rng(8)
    points, uvs = rng.random((500, 3)), rng.random((500, 2))
    faces = rng.integers(0, 500, size=(1000, 3))
    answers = []
    for block in (7, 1, 10**6):
        monkeypatch.setattr(unwrap_module, "_QUALITY_BLOCK", block)
        answers.append(unwrap_module.atlas_quality(points, uvs, faces))
    assert answers[0] == answers[1] == answers[2]
    p, t = points[faces], uvs[faces]
    world = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    texture = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    keep = (world > 0) & (texture > 0)
    ws, ts = world[keep] / world[keep].sum(), texture[keep] / texture[keep].sum()
    assert answers[0]["utilization"] == pytest.approx(round(float(texture.sum()), 4), abs=1e-4)
    assert answers[0]["stretch"] == pytest.approx(float(np.exp(np.sum(ws * np.abs(np.log(ts / ws))))), abs=2e-4)


@pytest.mark.native
def test_the_compiled_vertex_numbering_gives_np_unique_s_answer():
    """_vertex_keys compiled (one piece at a time) and its numpy twin (arrays.classes over all
    keys): the same keys and corner numbers, which are np.unique's, on random pieces of the
    bunny, on small soups with repeated corners and on no faces at all."""
    import importlib

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")
    rng = np.random.default_rng(21)
    bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    faces = np.asarray(bunny.faces, dtype=np.int64)
    cases = [(np.sort(rng.integers(0, 80, len(faces))), faces, len(bunny.positions))]
    for _ in range(50):
        m, n = int(rng.integers(1, 60)), int(rng.integers(1, 20))
        cases.append((np.sort(rng.integers(0, 6, m)), rng.integers(0, n, (m, 3)), n))
    cases.append((np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.int64), 5))
    for piece, corners, n in cases:
        plain = unwrap_module._vertex_keys.numpy(piece, corners, n)
        compiled = unwrap_module._vertex_keys.compiled(piece, corners, n)
        for x, y in zip(plain, compiled):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        keys = (piece[:, None] * n + corners).ravel()
        unique, inverse = np.unique(keys, return_inverse=True)
        np.testing.assert_array_equal(compiled[0], unique)
        np.testing.assert_array_equal(compiled[1].ravel(), inverse.ravel())


@pytest.mark.native
def test_the_compiled_chart_vertices_give_the_classes_of_the_keys():
    """_chart_vertices compiled (triangles grouped by chart, a chart at a time) and its numpy twin
    (arrays.classes of chart * n + vertex): the same first corners and classes, which are
    np.unique's, on the bunny's components in shuffled triangle order, on small soups whose
    charts interleave and share vertices, and on no faces at all."""
    import importlib

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")
    rng = np.random.default_rng(33)
    bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    faces = np.asarray(bunny.faces, dtype=np.int64)[rng.permutation(len(bunny.faces))]
    cases = [(unwrap_module._edge_components(faces), faces, len(bunny.positions))]
    for _ in range(50):
        m, n = int(rng.integers(1, 60)), int(rng.integers(1, 20))
        cases.append((rng.integers(0, min(m, 5), m), rng.integers(0, n, (m, 3)), n))
    cases.append((np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.int64), 5))
    shared = 0
    for chart, corners, n in cases:
        plain = unwrap_module._chart_vertices.numpy(chart, corners, n)
        compiled = unwrap_module._chart_vertices.compiled(chart, corners, n)
        for x, y in zip(plain, compiled):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        keys = (chart[:, None] * n + corners).ravel()
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        np.testing.assert_array_equal(compiled[0], first)
        np.testing.assert_array_equal(compiled[1], inverse.ravel())
        shared += len(first) > len(np.unique(corners))
    assert shared > 10  # vertices in two charts, each a class of its own


@pytest.mark.native
def test_the_compiled_triangle_areas_are_the_numpy_twin_s_bits():
    """_triangle_areas compiled (a triangle at a time) and its numpy twin (blocks of whole
    arrays): the same bits for the bunny's triangles under random UVs, for soups of random and
    of huge and tiny coordinates with repeated corners, and for no faces at all."""
    import importlib

    unwrap_module = importlib.import_module("tangentbake.ingest.unwrap")
    rng = np.random.default_rng(44)
    bunny = load(FIXTURES / "StanfordBunny" / "stanford-bunny.obj").primitives[0]
    points = np.asarray(bunny.positions, dtype=np.float64)
    cases = [(points, rng.random((len(points), 2)), np.asarray(bunny.faces, dtype=np.int64))]
    for scale in (1.0, 1e-80, 1e60):
        cases.append((rng.standard_normal((30, 3)) * scale, rng.standard_normal((30, 2)) * scale, rng.integers(0, 30, (200, 3))))
    cases.append((points, rng.random((len(points), 2)), np.zeros((0, 3), dtype=np.int64)))
    for p, u, f in cases:
        plain = unwrap_module._triangle_areas.numpy(p, u, f)
        compiled = unwrap_module._triangle_areas.compiled(p, u, f)
        for x, y in zip(plain, compiled):
            assert x.dtype == y.dtype == np.float64 and x.shape == y.shape == (len(f),)
            assert x.tobytes() == y.tobytes()
    world, texture = unwrap_module._triangle_areas.compiled(*cases[0])
    assert (world > 0).all() and (texture > 0).all()
    tiny = unwrap_module._triangle_areas.compiled(*cases[2])[0]
    assert (tiny > 0).any() and tiny.max() < 1e-150  # squared lengths near and below the subnormal range
