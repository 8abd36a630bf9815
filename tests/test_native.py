"""The compiled kernels of the exact method against its numpy version: bit-identical results."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_properties import meshes

from tangentbake import generate
from tangentbake.options import TangentOptions
from tangentbake.tangents import bake_tangents, native, triangle_frames, vertex_frames

FIELDS = ("tangent", "handedness", "degenerate", "uv_degenerate", "position_degenerate", "corner_angle", "area")


def _both(monkeypatch, function):
    """function() with the numpy version, then with the compiled one."""
    monkeypatch.setenv("TANGENTBAKE_NATIVE", "0")
    assert not native.available()
    plain = function()
    monkeypatch.setenv("TANGENTBAKE_NATIVE", "1")
    assert native.available()
    return plain, function()


def _assert_identical(plain, compiled):
    """Same values bit for bit (NaN where NaN), same shapes and dtypes."""
    plain, compiled = np.asarray(plain), np.asarray(compiled)
    assert plain.shape == compiled.shape and plain.dtype == compiled.dtype
    np.testing.assert_array_equal(np.ascontiguousarray(plain).view(np.uint8), np.ascontiguousarray(compiled).view(np.uint8))


def test_the_extension_is_built():
    # pip install builds it wherever a C compiler exists, as on every supported setup; a silent
    # build failure would otherwise leave the slower version in use unnoticed.
    assert native._native is not None


def _compare(monkeypatch, primitive, weight="angle"):
    args = (primitive.positions, primitive.uvs, primitive.normals, primitive.faces)
    plain, compiled = _both(monkeypatch, lambda: triangle_frames(*args, method="exact"))
    for name in FIELDS:
        _assert_identical(getattr(plain, name), getattr(compiled, name))
    a, b = _both(monkeypatch, lambda: vertex_frames(primitive.positions, primitive.normals, primitive.faces, plain, weight))
    _assert_identical(a.tangents, b.tangents)
    _assert_identical(a.faces, b.faces)
    _assert_identical(a.vertex_map, b.vertex_map)
    assert (a.split_vertices, a.inherited_vertices, a.fallback_vertices) == (
        b.split_vertices,
        b.inherited_vertices,
        b.fallback_vertices,
    )
    return b


@pytest.mark.parametrize("weight", ["angle", "area", "uniform"])
def test_large_sphere_identical_across_threads(monkeypatch, weight):
    # 300k triangles: the compiled kernel runs on several ranges (one per core), the numpy one
    # on 65,536-triangle blocks; neither split may change a bit.
    primitive, _ = generate.sphere_mesh(300_000)
    _compare(monkeypatch, primitive, weight)


def test_mirrored_degenerate_and_nonfinite_triangles_identical(monkeypatch):
    primitive, _ = generate.mirrored_strip(6, symmetric=False)
    positions, uvs = primitive.positions.copy(), primitive.uvs.copy()
    faces = primitive.faces
    uvs[faces[0]] = uvs[faces[0][0]]  # zero UV area
    positions[faces[1][1]] = positions[faces[1][0]]  # coincident corners
    positions[faces[3][0], 2] = np.nan  # NaN position
    uvs[faces[5][2], 0] = np.inf  # inf UV
    broken = primitive.with_(positions=positions, uvs=uvs)
    result = _compare(monkeypatch, broken)
    assert result.split_vertices > 0
    from tangentbake.tangents import mikktspace_frames

    a, b = _both(monkeypatch, lambda: mikktspace_frames(broken.positions, broken.normals, broken.uvs, broken.faces))
    for field in ("corner_tangents", "reference_valid", "tangents", "faces", "vertex_map"):
        _assert_identical(getattr(a, field), getattr(b, field))
    assert a.counts == b.counts and a.counts["degenerate_triangles"] >= 2


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(primitive=meshes(broken=True), weight=st.sampled_from(["angle", "area", "uniform"]))
def test_random_broken_meshes_identical(monkeypatch, primitive, weight):
    _compare(monkeypatch, primitive, weight)


def test_bake_identical_end_to_end(monkeypatch):
    primitive, _ = generate.torus(40, 24)
    a, b = _both(monkeypatch, lambda: bake_tangents(primitive, TangentOptions(method="exact")))
    _assert_identical(a.tangents, b.tangents)
    assert a.stats == b.stats


def test_kernels_reject_out_of_range_indices_and_wrong_lengths():
    positions = np.zeros((3, 3))
    uvs = np.zeros((3, 2))
    with pytest.raises(IndexError, match="triangle 1 has a vertex index outside"):
        native.exact_triangles(positions, uvs, positions, np.array([[0, 1, 2], [0, 1, 3]]), 0.25)
    with pytest.raises(IndexError, match="outside"):
        native.exact_triangles(positions, uvs, positions, np.array([[0, -1, 2]]), 0.25)
    with pytest.raises(IndexError, match="triangle 0 has a vertex index outside"):
        native.accumulate_and_project(
            np.array([[0, 1, 3]]), np.zeros((1, 3)), np.ones((1, 3)), np.zeros(1, dtype=bool), positions, 1e-6
        )
    with pytest.raises(ValueError, match="uvs has 32 bytes, expected 48"):
        native.exact_triangles(positions, uvs[:2], positions, np.array([[0, 1, 2]]), 0.25)


def test_components_number_like_scipy():
    from scipy.sparse import csgraph, csr_array

    rng = np.random.default_rng(7)
    for _ in range(100):
        nodes = int(rng.integers(1, 400))
        edges = int(rng.integers(0, 2 * nodes))
        rows, cols = rng.integers(0, nodes, edges), rng.integers(0, nodes, edges)
        graph = csr_array((np.ones(edges, dtype=np.int8), (rows, cols)), shape=(nodes, nodes))
        count, labels = csgraph.connected_components(graph, directed=False)
        got_count, got_labels = native.components(nodes, rows, cols)
        assert got_count == count
        np.testing.assert_array_equal(got_labels, labels)
    # a long chain given leaf-first (deep trees for the union-find) and no edges at all
    chain = np.arange(100_000)
    assert native.components(100_001, chain[::-1] + 1, chain[::-1])[0] == 1
    count, labels = native.components(5, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    assert count == 5 and labels.tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(IndexError, match="edge 1 joins a node outside"):
        native.components(3, np.array([0, 1]), np.array([1, 3]))


@pytest.mark.parametrize(
    "name", ["sphere", "u_mirrored_sphere", "zero_uv_torus", "random_hull_1", "Avocado", "Spot", "NormalTangentTest"]
)
def test_mikktspace_identical_with_either_components(monkeypatch, name):
    from mikk_cases import CASES, build

    from tangentbake.tangents import mikktspace_frames

    assert name in CASES
    positions, normals, uvs, faces = build(name)
    a, b = _both(monkeypatch, lambda: mikktspace_frames(positions, normals, uvs, faces))
    for field in ("corner_tangents", "reference_valid", "tangents", "faces", "vertex_map"):
        _assert_identical(getattr(a, field), getattr(b, field))
    assert a.counts == b.counts


def test_weld_classes_equal_the_numpy_weld():
    from tangentbake.tangents.mikktspace import _weld

    rng = np.random.default_rng(3)
    for _ in range(30):
        n = int(rng.integers(1, 300))
        # few distinct values, so many rows repeat; signed zeros, NaN and inf mixed in
        values = np.array([0.0, -0.0, 1.0, -1.0, 0.5, np.nan, np.inf])

        def pick(k):
            return values[rng.choice(len(values), size=(n, k), p=[0.3, 0.3, 0.15, 0.1, 0.13, 0.01, 0.01])]

        positions, normals, uvs = pick(3), pick(3), pick(2)
        _assert_identical(_weld(positions, normals, uvs), native.mikk_weld(positions, normals, uvs))
    # 200k distinct rows and their copies: the hash table's probing at scale
    positions = rng.normal(size=(100_000, 3))
    positions = np.concatenate([positions, positions])
    normals = np.tile([0.0, 0.0, 1.0], (200_000, 1))
    uvs = np.zeros((200_000, 2))
    welded = native.mikk_weld(positions, normals, uvs)
    np.testing.assert_array_equal(welded, np.concatenate([np.arange(100_000)] * 2))


def test_adjacency_equals_the_numpy_adjacency_on_non_manifold_input():
    from tangentbake.tangents.mikktspace import _adjacency

    rng = np.random.default_rng(4)
    for _ in range(60):
        keys = int(rng.integers(2, 12))  # few vertices: repeated and non-manifold edges abound
        m = int(rng.integers(1, 80))
        wv = rng.integers(0, keys, size=(m, 3))
        active = rng.random(m) < 0.8
        _assert_identical(_adjacency(wv, active, keys), native.mikk_adjacency(wv, active, keys))
    # a fan of 300 triangles around vertex 0 (a bucket far above the insertion-sort size),
    # closed, with one edge repeated to make it non-manifold
    ring = np.arange(1, 301)
    wv = np.stack([np.zeros(300, dtype=np.int64), ring, np.roll(ring, -1)], axis=1)
    wv = np.concatenate([wv, wv[:2, ::-1], wv[5:6]])
    active = np.ones(len(wv), dtype=bool)
    expected = _adjacency(wv, active, 301)
    assert (expected >= 0).sum() > 600
    _assert_identical(expected, native.mikk_adjacency(wv, active, 301))
    with pytest.raises(IndexError, match="welded index outside"):
        native.mikk_adjacency(np.array([[0, 1, 5]]), np.ones(1, dtype=bool), 3)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(primitive=meshes(broken=True))
def test_mikktspace_identical_on_random_broken_meshes(monkeypatch, primitive):
    from tangentbake.tangents import mikktspace_frames

    args = (primitive.positions, primitive.normals, primitive.uvs, primitive.faces)
    a, b = _both(monkeypatch, lambda: mikktspace_frames(*args))
    for field in ("corner_tangents", "reference_valid", "tangents", "faces", "vertex_map"):
        _assert_identical(getattr(a, field), getattr(b, field))
    assert a.counts == b.counts


def test_an_unused_corner_with_a_non_finite_direction_reaches_no_group(monkeypatch):
    # The second triangle is degenerate (two equal positions) and its corner normal so large
    # that its projected direction overflows to NaN: it must not touch the first group's sum.
    from tangentbake.tangents import mikktspace_frames

    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [5, 0, 0], [5, 1, 0]])
    normals = np.tile([0.0, 0.0, 1.0], (6, 1))
    normals[5] = (0.0, 1e300, 1e300)
    uvs = np.array([[0.0, 0], [1, 0], [0, 1], [0, 0], [1, 1], [0, 1]])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    with np.errstate(all="ignore"):
        a, b = _both(monkeypatch, lambda: mikktspace_frames(positions, normals, uvs, faces))
    for field in ("corner_tangents", "reference_valid", "tangents", "faces", "vertex_map"):
        _assert_identical(getattr(a, field), getattr(b, field))
    assert a.reference_valid[0].all()  # the good triangle keeps the reference's frame
    np.testing.assert_array_equal(a.corner_tangents[0], [[1.0, 0.0, 0.0, -1.0]] * 3)


def test_handedness_is_plus_one_where_it_is_not_finite(monkeypatch):
    # NaN UV and NaN normal: the determinant and N . (e1 x e2) are NaN; 17 copies put one in
    # numpy's SIMD tail, where the sign of a NaN used to differ between the two versions.
    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    uvs = np.array([[0.0, 0], [1, 0], [0, np.nan]])
    normals = np.array([[0.0, 0, 1], [np.nan] * 3, [0, 0, 1]])
    faces = np.tile([0, 1, 2], (17, 1))
    with np.errstate(all="ignore"):
        a, b = _both(monkeypatch, lambda: triangle_frames(positions, uvs, normals, faces))
    assert (a.handedness == 1.0).all() and a.degenerate.all()
    for name in FIELDS:
        _assert_identical(getattr(a, name), getattr(b, name))
    with pytest.raises(ValueError, match="node count out of range"):
        native._native.components(2**61 + 1, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(1, np.int64))
