"""The compiled kernels against their numpy twins: bit-identical results, the same signatures, and
every constant the C code uses given to it from Python."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_properties import meshes

from tangentbake import fpmath, kernels, uvraster
from tangentbake.arrays import unit
from tangentbake.bake.options import TangentOptions
from tangentbake.bakemap import raycast, shade
from tangentbake.bench import generate
from tangentbake.gltf import repair
from tangentbake.ingest import obj_plain
from tangentbake.ingest.unwrap import (
    _axis_orders,
    _chart_vertices,
    _edge_components,
    _has_opposite,
    _split_parts,
    _triangle_areas,
    _union_planarity,
    _vertex_keys,
)
from tangentbake.tangents import bake_tangents, contract, mikktspace, native, triangle, triangle_frames, vertex, vertex_frames
from tangentbake.tangents.mikktspace import adjacency, weld
from tangentbake.validate import bands as B
from tangentbake.validate import green as G
from tangentbake.validate import normalmap as N

pytestmark = pytest.mark.native  # every test here runs the compiled kernels (CI's pass without them deselects it)

EPSILONS = (triangle.UV_EPSILON, triangle.POSITION_EPSILON, triangle.FULL_WEIGHT_RATIO)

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
        native.exact_triangles(positions, uvs, positions, np.array([[0, 1, 2], [0, 1, 3]]), *EPSILONS)
    with pytest.raises(IndexError, match="outside"):
        native.exact_triangles(positions, uvs, positions, np.array([[0, -1, 2]]), *EPSILONS)
    with pytest.raises(IndexError, match="triangle 0 has a vertex index outside"):
        native.accumulate_and_project(
            np.array([[0, 1, 3]]), np.zeros((1, 3)), np.ones((1, 3)), np.zeros(1, dtype=bool), positions, 1e-6
        )
    with pytest.raises(ValueError, match="uvs has 32 bytes, expected 48"):
        native.exact_triangles(positions, uvs[:2], positions, np.array([[0, 1, 2]]), *EPSILONS)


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
    rng = np.random.default_rng(3)
    for _ in range(30):
        n = int(rng.integers(1, 300))
        # few distinct values, so many rows repeat; signed zeros, NaN and inf mixed in
        values = np.array([0.0, -0.0, 1.0, -1.0, 0.5, np.nan, np.inf])

        def pick(k):
            return values[rng.choice(len(values), size=(n, k), p=[0.3, 0.3, 0.15, 0.1, 0.13, 0.01, 0.01])]

        positions, normals, uvs = pick(3), pick(3), pick(2)
        _assert_identical(weld.numpy(positions, normals, uvs), native.mikk_weld(positions, normals, uvs))
    # 200k distinct rows and their copies: the hash table's probing at scale
    positions = rng.normal(size=(100_000, 3))
    positions = np.concatenate([positions, positions])
    normals = np.tile([0.0, 0.0, 1.0], (200_000, 1))
    uvs = np.zeros((200_000, 2))
    welded = native.mikk_weld(positions, normals, uvs)
    np.testing.assert_array_equal(welded, np.concatenate([np.arange(100_000)] * 2))


def test_the_contract_terms_equal_the_numpy_terms():
    # unit rows, rows a little off unit on both sides of the tolerance, non-finite values in xyz
    # and in w, w other than +-1, triangles whose corners differ in w, negative indices
    rng = np.random.default_rng(12)
    seen = []
    for _ in range(40):
        k = int(rng.integers(1, 400))
        t = rng.normal(size=(k, 4))
        t[:, :3] = unit(t[:, :3]) * (1.0 + rng.choice([0.0, 0.0, 1e-6, -1e-6, 5e-7, 2e-6], size=k))[:, None]
        t[:, 3] = rng.choice([1.0, -1.0], size=k)
        spoil = rng.random(k)
        t[spoil < 0.02, int(rng.integers(0, 4))] = rng.choice([np.nan, np.inf, -np.inf, 1e200])
        t[(spoil > 0.98), 3] = rng.choice([0.0, -0.0, 0.5, np.nan])
        faces = rng.integers(-k, k, size=(int(rng.integers(0, 300)), 3))
        if rng.random() < 0.5:  # the usual case: every triangle's corners share w
            t[:, 3] = 1.0
        for tolerance in (contract.UNIT_TOLERANCE, contract.QUANTIZED_UNIT_TOLERANCE):
            numpy_terms = contract.contract_terms.numpy(t, faces, tolerance)
            assert native.tangent_contract(t, faces, tolerance) == numpy_terms
            seen.append(numpy_terms)
    # every term took both its values in the cases above
    assert all(len({terms[i] > 0 for terms in seen}) == 2 for i in range(4))
    t = np.tile([1.0, 0.0, 0.0, 1.0], (3, 1))
    t[1, 3] = -1.0
    assert native.tangent_contract(t, np.array([[0, 2, -1]]), 1e-6) == (False, 0, False, False)
    assert native.tangent_contract(t, np.array([[0, 1, 2]]), 1e-6) == (False, 0, False, True)
    with pytest.raises(IndexError, match="out of bounds"):
        native.tangent_contract(t, np.array([[0, 1, 3]]), 1e-6)
    with pytest.raises(IndexError, match="out of bounds"):
        contract.contract_terms.numpy(t, np.array([[0, 1, -4]]), 1e-6)


def test_the_writers_vector_checks_equal_the_numpy_checks():
    # float32 NORMALs and TANGENTs: unit rows, rows just inside and just outside the validator's
    # bound, NaN and inf in xyz and in w, w other than +-1
    rng = np.random.default_rng(13)
    seen = []
    for _ in range(40):
        k = int(rng.integers(1, 500))
        width = int(rng.choice([3, 4]))
        values = rng.normal(size=(k, width))
        bound = repair.UNIT_LENGTH_THRESHOLD
        scale = 1.0 + rng.choice([0.0, 0.0, 0.9 * bound, -0.9 * bound, 1.1 * bound, -1.1 * bound], size=k)
        if rng.random() < 0.3:  # every row within the bound (the written files' case)
            scale = 1.0 + rng.choice([0.0, 0.9 * bound, -0.9 * bound], size=k)
        values[:, :3] = unit(values[:, :3]) * scale[:, None]
        if width == 4:
            values[:, 3] = rng.choice([1.0, -1.0], size=k)
        spoil = rng.random(k) * rng.choice([1.0, 100.0])  # none spoiled in about half the cases
        values[spoil < 0.02, int(rng.integers(0, width))] = rng.choice([np.nan, np.inf, -np.inf, 0.5, -0.0])
        values = values.astype(np.float32)
        checks = repair.vector_checks.numpy(values, bound)
        assert native.vector_checks(values, bound) == checks
        seen.append(checks)
    assert len({checks[0] > 0 for checks in seen}) == 2 and len({checks[1] > 0 for checks in seen}) == 2
    # a strided view (a column slice) is the same as its copy
    values = np.tile(np.float32([0.0, 0.0, 1.0, 1.0, 7.0]), (10, 1))
    assert native.vector_checks(values[:, :4], 0.001) == repair.vector_checks.numpy(values[:, :4], 0.001) == (0, 0)


def test_adjacency_equals_the_numpy_adjacency_on_non_manifold_input():
    rng = np.random.default_rng(4)
    for _ in range(60):
        keys = int(rng.integers(2, 12))  # few vertices: repeated and non-manifold edges abound
        m = int(rng.integers(1, 80))
        wv = rng.integers(0, keys, size=(m, 3))
        active = rng.random(m) < 0.8
        _assert_identical(adjacency.numpy(wv, active, keys), native.mikk_adjacency(wv, active, keys))
    # a fan of 300 triangles around vertex 0 (a bucket far above the insertion-sort size),
    # closed, with one edge repeated to make it non-manifold
    ring = np.arange(1, 301)
    wv = np.stack([np.zeros(300, dtype=np.int64), ring, np.roll(ring, -1)], axis=1)
    wv = np.concatenate([wv, wv[:2, ::-1], wv[5:6]])
    active = np.ones(len(wv), dtype=bool)
    expected = adjacency.numpy(wv, active, 301)
    assert (expected >= 0).sum() > 600
    _assert_identical(expected, native.mikk_adjacency(wv, active, 301))
    with pytest.raises(IndexError, match="welded index outside"):
        native.mikk_adjacency(np.array([[0, 1, 5]]), np.ones(1, dtype=bool), 3)


def _fan_inputs(positions, normals, uvs, faces):
    """fan_frames' arguments for a mesh, as mikktspace_frames computes them."""
    mikk_uv = np.stack([uvs[:, 0], -uvs[:, 1]], axis=1)
    welded = weld(positions, normals, mikk_uv)
    tangent_dir, degenerate, preserving, _, _ = mikktspace.triangle_terms(positions, mikk_uv, faces, mikktspace.FLT_MIN)
    orientation = np.where(preserving, 1, -1).astype(np.int8)
    orientation[degenerate] = 0
    return positions, normals, faces, welded, tangent_dir, orientation, mikktspace.FLT_MIN, mikktspace.VANISHED


def _assert_fans_identical(args):
    """fan_frames' two versions: the same six results, bit for bit; returns the compiled ones."""
    with np.errstate(all="ignore"):
        plain = mikktspace.fan_frames.numpy(*args)
    compiled = mikktspace.fan_frames.compiled(*args)
    for a, b in zip(plain[:3] + plain[4:5], compiled[:3] + compiled[4:5]):
        _assert_identical(a, b)
    assert plain[3] == compiled[3] and plain[5] is compiled[5]
    return compiled


@pytest.mark.parametrize("name", ["sphere", "u_mirrored_sphere", "random_hull_1", "NormalTangentTest", "Avocado", "Spot"])
def test_fan_frames_identical_on_the_reference_cases(name):
    from mikk_cases import CASES, build

    assert name in CASES
    group, frames, zero, groups, vertex_group, uniform = _assert_fans_identical(_fan_inputs(*build(name)))
    assert groups == len(frames) and (group >= 0).all() and (vertex_group >= 0).all()
    # the sphere and NormalTangentTest have one orientation and no vertex on a seam of groups;
    # the others (mirrored or random UVs, real models' seams) have both orientations and seams
    simple = name in ("sphere", "NormalTangentTest")
    assert bool((frames[:, 3] < 0).any()) is not simple and bool((frames[:, 3] > 0).all()) is simple
    assert uniform is simple


def test_fan_frames_identical_on_random_non_manifold_degenerate_and_nan_meshes():
    rng = np.random.default_rng(5)
    kinds = set()
    for trial in range(200):
        n, m = int(rng.integers(3, 40)), int(rng.integers(1, 300))
        positions = rng.integers(-2, 3, (n, 3)) * 0.5  # few values: repeated positions, degenerate triangles
        uvs = rng.integers(0, 4, (n, 2)) * 0.25
        normals = unit(rng.normal(size=(n, 3)))
        normals[rng.integers(0, n, 3)] = (0.0, 0.0, 1.0)  # equal normals: more vertices weld
        if trial % 5 == 1:
            positions[rng.integers(0, n)] = np.nan
            normals[rng.integers(0, n)] = np.nan
        faces = rng.integers(0, n, (m, 3))
        args = _fan_inputs(positions, normals, uvs, faces)
        group, _, zero, _, _, uniform = _assert_fans_identical(args)
        kinds |= {("degenerate", bool((args[5] == 0).any())), ("zero", bool(zero.any())), ("uniform", uniform)}
        kinds.add(("large fan", int(np.bincount(args[3][faces].ravel()).max()) > 32))
    # every branch was taken: degenerate and good triangles, vanished sums, split and unsplit
    # vertices, fans paired by direct search and by sorting
    assert {(k, v) for k in ("degenerate", "zero", "uniform", "large fan") for v in (True, False)} <= kinds


def test_fan_frames_pair_large_non_manifold_fans_as_the_adjacency_does():
    # a cone of 200 triangles around one apex (a 200-corner fan), with a third of them doubled
    # and a seventh doubled reversed: edges with several forward and backward copies
    k = 200
    angle = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
    ring = np.stack([np.cos(angle), np.sin(angle), np.zeros(k)], axis=1)
    positions = np.concatenate([[[0.0, 0.0, 1.0]], ring])
    uvs = np.concatenate([[[0.5, 0.5]], 0.5 + 0.5 * ring[:, :2]])
    normals = unit(positions + (0.0, 0.0, 0.5))
    faces = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    faces = np.concatenate([faces, faces[::3], faces[::7, ::-1]])
    args = _fan_inputs(positions, normals, uvs, faces)
    assert np.bincount(args[3][faces].ravel()).max() > 250
    group, _, _, groups, _, _ = _assert_fans_identical(args)
    assert len(np.unique(group[faces.ravel() == 0])) > 1  # the apex's corners fall into several groups


def test_fan_frames_do_not_depend_on_the_thread_ranges(monkeypatch):
    primitive, _ = generate.sphere_mesh(20_000)
    args = _fan_inputs(primitive.positions, primitive.normals, primitive.uvs, primitive.faces)
    monkeypatch.setattr(native, "MIN_BLOCK", 1 << 30)
    single = mikktspace.fan_frames.compiled(*args)
    monkeypatch.setattr(native, "MIN_BLOCK", 1000)
    monkeypatch.setattr(native.os, "cpu_count", lambda: 7)
    several = mikktspace.fan_frames.compiled(*args)
    for a, b in zip(single[:3] + single[4:5], several[:3] + several[4:5]):
        _assert_identical(a, b)
    assert single[3] == several[3] and single[5] is several[5] is True


def _assert_vertex_frames_identical(args):
    """fan_vertex_frames' two versions: both None, or the same tangents bit for bit and the same
    answer to whether every vertex is used; returns the compiled result."""
    with np.errstate(all="ignore"):
        plain = mikktspace.fan_vertex_frames.numpy(*args)
    compiled = mikktspace.fan_vertex_frames.compiled(*args)
    assert (plain is None) is (compiled is None)
    if plain is not None:
        _assert_identical(plain[0], compiled[0])
        assert plain[1] is compiled[1]
    return compiled


@pytest.mark.parametrize("name", ["sphere", "u_mirrored_sphere", "random_hull_1", "NormalTangentTest", "Avocado", "Spot"])
def test_fan_vertex_frames_identical_and_the_frames_of_fan_frames(name):
    from mikk_cases import CASES, build

    assert name in CASES
    args = _fan_inputs(*build(name))
    result = _assert_vertex_frames_identical(args)
    _, frames, _, _, vertex_group, uniform = mikktspace.fan_frames.compiled(*args)
    # the simple meshes get each vertex's group frame; the seamed ones (a vertex in two groups) None
    assert (result is not None) is uniform is (name in ("sphere", "NormalTangentTest"))
    if result is not None:
        _assert_identical(result[0], frames[vertex_group])
        assert result[1] is True


def test_fan_vertex_frames_identical_on_random_meshes_and_unused_vertices():
    rng = np.random.default_rng(9)
    kinds = set()
    for trial in range(300):
        n, m = int(rng.integers(3, 40)), int(rng.integers(1, 120))
        positions = rng.normal(size=(n, 3))
        if trial % 3 == 0:
            positions = rng.integers(-2, 3, (n, 3)) * 0.5  # repeated positions: welds, degenerate triangles
        uvs = rng.normal(size=(n, 2)) if trial % 2 else positions[:, :2] * 0.3  # one orientation where UVs follow xy
        normals = unit(rng.normal(size=(n, 3))) if trial % 4 else unit(np.tile([0.1, 0.2, 1.0], (n, 1)))
        if trial % 7 == 3:
            normals[rng.integers(0, n)] = np.nan
        faces = rng.integers(0, n - 1, (m, 3))  # the last vertex never used
        faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
        if not len(faces):
            continue
        result = _assert_vertex_frames_identical(_fan_inputs(positions, normals, uvs, faces))
        kinds.add("none" if result is None else ("all used" if result[1] else "unused"))
    assert kinds == {"none", "unused"}  # the reference cases' sphere is the "all used" one
    # a lone triangle leaves vertex 3 unused: its row is 0, the others their frame
    positions = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]])
    args = _fan_inputs(positions, np.tile([0.0, 0, 1], (4, 1)), positions[:, :2].copy(), np.array([[0, 1, 2]]))
    tangents, every_used = _assert_vertex_frames_identical(args)
    assert every_used is False and (tangents[3] == 0).all() and (tangents[:3] == [1.0, 0, 0, -1]).all()  # glTF v runs down y


def test_fan_vertex_frames_do_not_depend_on_the_thread_ranges(monkeypatch):
    primitive, _ = generate.sphere_mesh(20_000)
    args = _fan_inputs(primitive.positions, primitive.normals, primitive.uvs, primitive.faces)
    monkeypatch.setattr(native, "MIN_BLOCK", 1 << 30)
    single = mikktspace.fan_vertex_frames.compiled(*args)
    monkeypatch.setattr(native, "MIN_BLOCK", 1000)
    monkeypatch.setattr(native.os, "cpu_count", lambda: 7)
    several = mikktspace.fan_vertex_frames.compiled(*args)
    _assert_identical(single[0], several[0])
    assert single[1] is several[1] is True


def test_fans_above_32_bit_corner_numbers_run_the_numpy_version():
    # the compiled fans number corners in 32 bits: from 2^31 corners on, fan_frames' twin decides
    # for the numpy version (a range stands in for faces: only its length is read)
    below, above = range((2**31 - 1) // 3), range((2**31 - 1) // 3 + 1)
    assert 3 * len(below) < 2**31 <= 3 * len(above)
    assert mikktspace._corners_fit_32_bits(None, None, below) and not mikktspace._corners_fit_32_bits(None, None, above)


def test_corner_weights_wide_and_scalar_identical_to_numpy():
    # the AVX2 lanes (where the CPU has them) and the scalar loop against numpy's projections and
    # fpmath.acos, on random triangles with repeated, NaN and infinite positions and NaN normals
    rng = np.random.default_rng(8)
    n, m = 50, 1001  # 3003 corners: the wide loop's last group of four is cut short
    positions = rng.normal(size=(n, 3))
    positions[:3] = positions[3]
    positions[4] = np.inf
    normals = unit(rng.normal(size=(n, 3)))
    normals[5] = np.nan
    faces = rng.integers(0, n, (m, 3))
    corner = mikktspace._columns(faces)
    p = mikktspace._corner_positions(positions, corner)
    expected = np.zeros((m, 3))
    with np.errstate(all="ignore"):
        for k in range(3):
            n_k = [c.take(corner[k]) for c in mikktspace._columns(normals)]
            here, after, before = p[k], p[(k + 1) % 3], p[(k + 2) % 3]
            v1 = mikktspace._project_unit_columns([before[a] - here[a] for a in range(3)], n_k, mikktspace.FLT_MIN)
            v2 = mikktspace._project_unit_columns([after[a] - here[a] for a in range(3)], n_k, mikktspace.FLT_MIN)
            expected[:, k] = fpmath.acos(np.clip(v1[0] * v2[0] + v1[1] * v2[1] + v1[2] * v2[2], -1.0, 1.0))
    assert np.isnan(expected).any() and np.isfinite(expected).any()
    for wide in (True, False):
        weights = np.zeros(3 * m)
        native._native.mikk_corner_weights(positions, normals, faces, 0, m, weights, mikktspace.FLT_MIN, wide, fpmath.ATAN_TABLE)
        _assert_identical(expected.ravel(), weights)


def test_fan_kernels_reject_out_of_range_indices():
    positions = np.zeros((3, 3))
    start, order = np.zeros(4, np.int64), np.zeros(3, np.int32)
    with pytest.raises(IndexError, match="triangle 0 has a vertex or welded index outside"):
        native._native.mikk_fan_index(np.array([0, 1, 3]), np.array([0, 1, 2]), start, order)
    with pytest.raises(IndexError, match="triangle 0 has a vertex or welded index outside"):
        native._native.mikk_fan_index(np.array([0, 1, 2]), np.array([0, 1, 5]), start, order)
    weights = np.zeros(3)
    with pytest.raises(IndexError, match="triangle 0 has a vertex index outside"):
        native._native.mikk_corner_weights(
            positions, positions, np.array([[0, 1, 3]]), 0, 1, weights, 1e-38, True, fpmath.ATAN_TABLE
        )
    with pytest.raises(ValueError, match="root after it"):
        native._native.mikk_fan_labels(np.array([0, 2, 2], dtype=np.int32))
    args = _fan_inputs(positions + np.eye(3), np.tile([0.0, 0.0, 1.0], (3, 1)), np.eye(3)[:, :2], np.array([[0, 1, 2]]))
    with pytest.raises(IndexError, match="triangle 0 has a vertex or welded index outside"):
        mikktspace.fan_frames.compiled(*args[:2], np.array([[0, 1, 7]]), *args[3:])
    # the later passes check the indices they read too (the faces changed after the index)
    largest = native._native.mikk_fan_index(np.array([0, 1, 2]), np.arange(3), start, order)
    root = np.zeros(3, np.int32)
    with pytest.raises(IndexError, match="outside the welded indices"):
        native._native.mikk_fan_roots(np.array([0, 1, 7]), np.arange(3), np.ones(1, np.int8), start, order, 0, 3, largest, root)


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


TWINS = {
    "tangentbake.fpmath.atan2": fpmath.atan2,
    "tangentbake.fpmath.acos": fpmath.acos,
    "tangentbake.tangents.triangle.exact_triangles": triangle.exact_triangles,
    "tangentbake.tangents.vertex.accumulate_and_project": vertex.accumulate_and_project,
    "tangentbake.tangents.mikktspace.weld": mikktspace.weld,
    "tangentbake.tangents.mikktspace.adjacency": mikktspace.adjacency,
    "tangentbake.tangents.mikktspace.triangle_terms": mikktspace.triangle_terms,
    "tangentbake.tangents.mikktspace.group_sums": mikktspace.group_sums,
    "tangentbake.tangents.mikktspace.components": mikktspace.components,
    "tangentbake.tangents.mikktspace.fan_frames": mikktspace.fan_frames,
    "tangentbake.tangents.mikktspace.fan_vertex_frames": mikktspace.fan_vertex_frames,
    "tangentbake.tangents.contract.contract_terms": contract.contract_terms,
    "tangentbake.gltf.repair.vector_checks": repair.vector_checks,
    "tangentbake.validate.green.block_terms": G.block_terms,
    "tangentbake.validate.green.box_down": G.box_down,
    "tangentbake.validate.green.code_blocks": G.code_blocks,
    "tangentbake.validate.green.kth_magnitude": G.kth_magnitude,
    "tangentbake.validate.green.clip_limits": G.clip_limits,
    "tangentbake.validate.green.clipped_sums": G.clipped_sums,
    "tangentbake.validate.normalmap.decode_planes": N.decode_planes,
    "tangentbake.validate.normalmap.pack_codes": N.pack_codes,
    "tangentbake.validate.normalmap.code_histogram": N.code_histogram,
    "tangentbake.validate.normalmap.unit_sums": N.unit_sums,
    "tangentbake.validate.normalmap.texel_codes": N.texel_codes,
    "tangentbake.validate.normalmap.hypothesis_counts": N.hypothesis_counts,
    "tangentbake.bakemap.raycast.cast": raycast.cast,  # these two have their bit-equality tests in tests/test_raycast.py
    "tangentbake.bakemap.raycast.partition": raycast.partition,
    "tangentbake.bakemap.shade.shade": shade.shade,
    "tangentbake.bakemap.shade.shade_into": shade.shade_into,
    "tangentbake.uvraster._texels": uvraster._texels,  # its bit-equality test is in tests/test_uvraster.py
    "tangentbake.ingest.obj_plain.scan_indexed": obj_plain.scan_indexed,  # its bit-equality tests in tests/test_obj_indexed.py
    "tangentbake.ingest.unwrap._axis_orders": _axis_orders,  # these eight have their bit-equality tests in tests/test_unwrap.py
    "tangentbake.ingest.unwrap._split_parts": _split_parts,
    "tangentbake.ingest.unwrap._union_planarity": _union_planarity,
    "tangentbake.ingest.unwrap._edge_components": _edge_components,
    "tangentbake.ingest.unwrap._vertex_keys": _vertex_keys,
    "tangentbake.ingest.unwrap._has_opposite": _has_opposite,
    "tangentbake.ingest.unwrap._chart_vertices": _chart_vertices,
    "tangentbake.ingest.unwrap._triangle_areas": _triangle_areas,
}


def test_the_c_code_holds_no_epsilon_of_its_own():
    import re
    from pathlib import Path

    folder = Path(kernels.__file__).parent

    def code(name):  # the file without its comments
        return re.sub(r"/\*.*?\*/", "", (folder / name).read_text(encoding="utf-8"), flags=re.S)

    def floats(name):  # 1e-9, FLT_MIN, ... (not hex)
        return re.findall(r"(?<![\w.])\d+(?:\.\d*)?[eE][-+]?\d+", code(name))

    # the tangent epsilons, FLT_MIN, the green check's limits, the vanishing length, atan's table
    angles = ("_native.c", "_tangents.c", "_validate.c", "_fpmath.c", "_mikk.c", "_native.h")
    bake_map = ("_raycast.c", "_bakemap.c")  # the paddings and SINGULAR come from Python too
    raster = ("_uvraster.c",)  # integers and the attributes only
    text = ("_objparse.c",)  # powers of ten built by multiplying, none written out
    charts = ("_unwrap.c",)  # the planarity bounds come from Python
    assert sorted(path.name for path in folder.glob("_*.[ch]")) == sorted(
        angles + bake_map + text + raster + charts
    )  # no file escapes
    assert "0.25" not in code("_unwrap.c") and "0.06" not in code("_unwrap.c")
    for name in text + raster + charts:
        assert floats(name) == [], name
    for name in angles:
        assert floats(name) == [] and "0.7853981633974483" not in code(name) and "1.0 / 17.0" not in code(name), name
    assert "0x9e3779b97f4a7c15ULL" in code("_tangents.c")  # the comments are gone, the code is not
    for name in bake_map:
        assert floats(name) == [] and "SINGULAR" not in code(name) and "PAD" not in code(name), name


def test_setup_compiles_every_c_file_with_the_same_flags():
    # A file left out of setup.py would leave the extension unbuilt (it is optional), every kernel
    # on its numpy twin; one Extension means one list of flags for every file.
    import re
    from pathlib import Path

    root = Path(kernels.__file__).parent.parent
    setup = (root / "setup.py").read_text(encoding="utf-8")
    listed = re.findall(r'"tangentbake/(_\w+\.c)"', setup)
    assert sorted(listed) == sorted(path.name for path in (root / "tangentbake").glob("*.c"))
    assert setup.count("Extension(") == 1 and '"-ffp-contract=off"' in setup


def test_the_epsilons_the_python_caller_passes_rule_both_versions():
    # A coarse UV epsilon makes sheared-UV triangles degenerate: both versions see the same
    # argument and agree bit for bit, and the argument really changes the result.
    primitive, _ = generate.sphere_mesh(2_000)
    rng = np.random.default_rng(11)
    uvs = primitive.uvs + rng.normal(scale=0.02, size=primitive.uvs.shape)
    args = (primitive.positions, uvs, primitive.normals, primitive.faces)
    coarse = (0.3, 0.2, 0.5)
    plain = triangle.exact_triangles.numpy(*args, *coarse)
    compiled = triangle.exact_triangles.compiled(*args, *coarse)
    for a, b in zip(plain, compiled):
        _assert_identical(a, b)
    default = triangle.exact_triangles.compiled(*args, *EPSILONS)
    assert plain[2].sum() > default[2].sum() and plain[3].sum() > default[3].sum()
    assert not np.array_equal(plain[6], default[6])
    # mikktspace's FLT_MIN likewise: a large one makes every triangle "group with anything"
    mikk_uv = np.stack([uvs[:, 0], -uvs[:, 1]], axis=1)
    large = 1e3
    a = mikktspace.triangle_terms.numpy(primitive.positions, mikk_uv, primitive.faces, large)
    b = mikktspace.triangle_terms.compiled(primitive.positions, mikk_uv, primitive.faces, large)
    for x, y in zip(a, b):
        _assert_identical(x, y)
    assert (
        a[4].all()
        and not mikktspace.triangle_terms.compiled(primitive.positions, mikk_uv, primitive.faces, mikktspace.FLT_MIN)[4].all()
    )


def test_the_compiled_atan2_reads_its_table_from_python():
    y = np.linspace(-2.0, 2.0, 4001)
    x = np.full_like(y, -0.5)
    out = np.zeros_like(y)
    kernels.native().atan2_array(y, x, out, fpmath.ATAN_TABLE)
    assert out.tobytes() == fpmath.atan2_numpy(y, x).tobytes()
    table = fpmath.ATAN_TABLE.copy()
    table[5] = 3.0  # another "pi": every angle with x < 0 moves by the difference
    kernels.native().atan2_array(y, x, out, table)
    np.testing.assert_allclose(np.abs(out - fpmath.atan2_numpy(y, x)), fpmath.PI - 3.0, rtol=1e-9)
    with pytest.raises(ValueError, match="atan table"):
        kernels.native().atan2_array(y, x, out, table[:7])


def _planes(rng, rows, width):
    """Texel planes with what a decoded map can hold: tilted, flat, z <= 0, NaN, and a mask."""
    n = rng.normal(size=(3, rows, width))
    n[2] = np.abs(n[2]) * rng.choice([1.0, -1.0, 0.0], size=(rows, width), p=[0.8, 0.1, 0.1])
    n[0][rng.random((rows, width)) < 0.05] = np.nan
    return n, rng.random((rows, width)) < 0.9


@pytest.mark.parametrize("rows, width", [(2, 2), (3, 5), (17, 33), (64, 129), (1, 7), (0, 4), (9, 1)])
def test_green_block_kernels_identical(rows, width):
    rng = np.random.default_rng(rows * 1000 + width)
    n, valid = _planes(rng, rows, width)
    blocks, down = [], []
    for version in ("numpy", "compiled"):
        a = np.zeros((max(0, rows - 1), max(0, width - 1)))
        b, ok = np.zeros_like(a), np.zeros(a.shape, dtype=bool)
        getattr(G.block_terms, version)(*n, valid, 0.3, a, b, ok)
        counted = [np.zeros_like(a), np.zeros_like(b), np.zeros_like(ok), [np.ones(1 << B.DIGIT, np.int64) for _ in range(2)]]
        getattr(G.block_terms, version)(*n, valid, 0.3, *counted)  # and the top counts added
        for x, y in zip((a, b, ok), counted):
            _assert_identical(x, y)
        np.testing.assert_array_equal(counted[3][0], 1 + B.top_counts(np.abs(a[ok])))
        np.testing.assert_array_equal(counted[3][1], 1 + B.top_counts(np.abs(b[ok])))
        blocks.append((a, b, ok, *counted[3]))
        out = [np.zeros((rows // 2, width // 2)) for _ in range(3)] + [np.zeros((rows // 2, width // 2), dtype=bool)]
        getattr(G.box_down, version)(*n, valid, *out)
        down.append(out)
    for x, y in zip(*blocks):
        _assert_identical(x, y)
    for x, y in zip(*down):
        _assert_identical(x, y)
    if rows > 8 and width > 8:  # and the blocks are the slopes' cross derivatives
        assert blocks[0][2].any() and not blocks[0][2].all()
        gx, gr, ok = G.slopes(tuple(n), valid, 0.3)
        np.testing.assert_array_equal(blocks[0][2], G.cross_derivatives(gx, gr, ok)[2])


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("rows, width", [(2, 2), (3, 5), (17, 33), (64, 129), (1, 7), (0, 4), (9, 1), (8, 2)])
def test_green_code_blocks_identical_to_the_planes_kernels(rows, width, bits):
    """code_blocks (8- or 16-bit codes through tables) gives the bits of decode_planes, then
    block_terms and box_down on the planes, in both versions; its top counts are top_counts' of
    |A| and |B|."""
    rng = np.random.default_rng(rows * 100 + width + bits)
    codes = 1 << bits
    raw = rng.integers(0, codes, size=(rows, width, 4)).astype(np.uint8 if bits == 8 else np.uint16)
    raw[: rows // 2, : width // 2] = raw[0, 0] if rows and width else 0  # a run of one code
    tables = rng.normal(size=(codes, 3))
    tables[:, 2] = np.abs(tables[:, 2]) * rng.choice([1.0, -1.0, 0.0], size=codes, p=[0.8, 0.1, 0.1])
    if bits == 16:
        raw[-1:, :, 2] = np.flatnonzero(tables[:, 2] == 0.0)[0]  # z = 0 on the last row
    for valid in (None, rng.random((rows, width)) < 0.9):
        for down_rows in sorted({0, rows // 2 * 2, max(0, rows // 2 * 2 - 2)}):
            results = []
            for version in ("numpy", "compiled"):
                a = np.zeros((max(0, rows - 1), max(0, width - 1)))
                b, ok = np.zeros_like(a), np.zeros(a.shape, dtype=bool)
                down = [np.zeros((down_rows // 2, width // 2)) for _ in range(3)] + [np.zeros((down_rows // 2, width // 2), bool)]
                top = [np.ones(1 << B.DIGIT, dtype=np.int64) for _ in range(2)]  # added to
                getattr(G.code_blocks, version)(raw, tables, valid, 0.3, a, b, ok, down if down_rows else None, top)
                results.append((a, b, ok, *down, *top))
            for x, y in zip(*results):
                _assert_identical(x, y)
            planes = [tables[raw[..., k], k] for k in range(3)]
            v = (planes[2] != 0.0) & (True if valid is None else valid)
            a = np.zeros((max(0, rows - 1), max(0, width - 1)))
            b, ok = np.zeros_like(a), np.zeros(a.shape, dtype=bool)
            if rows > 1:
                G.block_terms.compiled(*planes, v, 0.3, a, b, ok)
            for x, y in zip(results[1][:3], (a, b, ok)):
                _assert_identical(x, y)
            np.testing.assert_array_equal(results[1][-2], 1 + B.top_counts(np.abs(a[ok])))
            np.testing.assert_array_equal(results[1][-1], 1 + B.top_counts(np.abs(b[ok])))
            if down_rows:
                down = [np.zeros((down_rows // 2, width // 2)) for _ in range(3)] + [np.zeros((down_rows // 2, width // 2), bool)]
                G.box_down.compiled(*(c[:down_rows] for c in planes), v[:down_rows], *down)
                for x, y in zip(results[1][3:7], down):
                    _assert_identical(x, y)
            if rows > 8 and width > 8:
                assert ok.any() and not ok.all()
    out = np.zeros((rows // 2 + 1, width // 2))  # one row more than the codes give
    with pytest.raises(ValueError, match="down_rows"):
        G.code_blocks.compiled(raw, tables, None, 0.3, a, b, ok, [out, out, out, np.zeros(out.shape, bool)], None)


@pytest.mark.parametrize("tile", [0, 4, 8])
@pytest.mark.parametrize("y0", [0, 3, 8])
def test_green_clipped_sums_identical(tile, y0):
    rng = np.random.default_rng(tile * 10 + y0)
    for rows, width in [(1, 1), (5, 9), (17, 33), (0, 4)]:
        a, b = rng.normal(size=(2, rows, width)) * 2.0
        ok = rng.random((rows, width)) < 0.8
        labels = rng.integers(-1, 5, size=(rows, width))
        exponent = B.bound_exponent(1.5**2)
        for with_labels in (None, labels):
            plain = G.clipped_sums.numpy(a, b, ok, 1.5, 1.2, exponent, tile, y0, with_labels, 5)
            compiled = G.clipped_sums.compiled(a, b, ok, 1.5, 1.2, exponent, tile, y0, with_labels, 5)
            _assert_identical(plain[0], compiled[0])
            if with_labels is None:
                assert plain[1] is None and compiled[1] is None
            else:
                _assert_identical(plain[1], compiled[1])
        for version in ("numpy", "compiled"):
            if rows:
                outside = labels.copy()
                outside.flat[-1] = 4
                with pytest.raises(IndexError):
                    getattr(G.clipped_sums, version)(a, b, np.ones_like(ok), 1.5, 1.2, exponent, tile, y0, outside, 4)


def test_kth_magnitude_identical():
    rng = np.random.default_rng(5)
    for n in (1, 2, 10, 1000, 100_000):
        for kind in ("spread", "rounded", "zeros"):
            v = rng.normal(size=n) * 10.0 ** rng.integers(-5, 5, size=n)
            if kind == "rounded":  # many equal magnitudes, of both signs
                v = np.round(v, 1)
            if kind == "zeros":
                v[:] = 0.0
                v[::2] = -0.0
            ok = rng.random(n) < 0.7
            ok[0] = True
            count = int(ok.sum())
            for k in {0, count - 1, int(0.99 * (count - 1)), count // 2}:
                plain, compiled = G.kth_magnitude.numpy(v, ok, k), G.kth_magnitude.compiled(v, ok, k)
                assert np.float64(plain).tobytes() == np.float64(compiled).tobytes()
                assert plain == np.sort(np.abs(v[ok]))[k]
            with pytest.raises(IndexError):
                G.kth_magnitude.compiled(v, ok, count)


def test_clip_limits_identical_with_and_without_the_top_counts():
    """clip_limits: the k-th magnitude of A and of B in both versions, the compiled one given the
    top counts or not (k's bin copied once, or narrowed over the values when over 2^23 of them
    share it); counts that are not the values' are refused."""
    rng = np.random.default_rng(8)
    for n, kind in [(10, "spread"), (5000, "spread"), (5000, "rounded"), (300_000, "rounded"), ((1 << 23) + 5, "equal")]:
        a, b = rng.normal(size=(2, n)) * 10.0 ** rng.integers(-3, 3, size=(2, n))
        if kind == "rounded":
            a, b = np.round(a, 1), np.round(b, 2)
        if kind == "equal":  # more than 2^23 values in k's bin
            a[:], b[:] = 0.5, -0.25
            a[::3], b[::5] = -1.5, 3.0
        ok = rng.random(n) < 0.9
        count = int(ok.sum())
        top = [B.top_counts(np.abs(v[ok])) for v in (a, b)]
        for k in {0, count - 1, int(0.99 * (count - 1))}:
            plain = G.clip_limits.numpy(a, b, ok, k, None)
            assert plain == (np.sort(np.abs(a[ok]))[k], np.sort(np.abs(b[ok]))[k])
            for counts in (None, top):
                compiled = G.clip_limits.compiled(a, b, ok, k, counts)
                assert np.array(plain).tobytes() == np.array(compiled).tobytes()
        k = int(0.99 * (count - 1))
        bin_of_k = int(np.searchsorted(np.cumsum(top[1]), k, side="right"))
        if n < 1 << 23:  # k's bin counted one value too many
            wrong = [top[0], top[1].copy()]
            wrong[1][bin_of_k] += 1
            with pytest.raises(ValueError, match="top counts"):
                G.clip_limits.compiled(a, b, ok, k, wrong)
        with pytest.raises(IndexError):
            G.clip_limits.compiled(a, b, ok, count, top)


def test_code_kernels_identical():
    rng = np.random.default_rng(6)
    raw = rng.integers(0, 256, size=(37, 23, 4), dtype=np.uint8)
    raw[5:9] = raw[0, 0]  # runs of one code
    tables = rng.normal(size=(256, 3))
    for channels in (2, 3):
        planes = N.decode_planes.numpy(raw, tables, channels), N.decode_planes.compiled(raw, tables, channels)
        assert len(planes[0]) == len(planes[1]) == channels
        for x, y in zip(*planes):
            _assert_identical(x, y)
        np.testing.assert_array_equal(planes[1][channels - 1], tables[raw[..., channels - 1], channels - 1])
        keys = [np.zeros((37, 23), dtype=np.int32) for _ in range(2)]
        N.pack_codes.numpy(raw, channels, keys[0])
        N.pack_codes.compiled(raw, channels, keys[1])
        _assert_identical(*keys)
        expected = raw[..., 0].astype(np.int32) << 8 | raw[..., 1]
        if channels == 3:
            expected = expected << 8 | raw[..., 2]
        np.testing.assert_array_equal(keys[0], expected)
        limit = 1 << (8 * channels)
        for mask in (None, rng.random((37, 23)) < 0.5):
            plain = N.code_histogram.numpy(keys[0], mask, limit)
            compiled = N.code_histogram.compiled(keys[0], mask, limit)
            for x, y in zip(plain, compiled):
                _assert_identical(x, y)
            selected = keys[0] if mask is None else keys[0][mask]
            assert plain[1].sum() == selected.size and set(plain[0].tolist()) == set(selected.reshape(-1).tolist())
        for version in ("numpy", "compiled"):
            with pytest.raises(IndexError):
                getattr(N.code_histogram, version)(keys[0], None, int(keys[0].max()))


def test_hypothesis_counts_identical_and_equal_to_the_float_decodings():
    rng = np.random.default_rng(23)
    for scale in (255, 65535):
        squares, _ = N._code_tables(scale)
        codes = rng.integers(0, scale + 1, size=(5001, 3)).astype(np.int32)
        codes[:40] = [scale // 2, scale // 2, scale]  # the flat normal, and near it
        codes[40:80, 2] = rng.integers(0, scale // 2, size=40)  # blue below half: z_zero fits better
        for weights in (None, rng.integers(1, 9, size=len(codes)).astype(np.int64)):
            lengths = [np.zeros(len(codes)) for _ in range(2)]
            plain = N.hypothesis_counts.numpy(
                codes, weights, squares, N.HYPOTHESIS_TOLERANCE, 2 * N.HYPOTHESIS_TOLERANCE, lengths[0]
            )
            compiled = N.hypothesis_counts.compiled(
                codes, weights, squares, N.HYPOTHESIS_TOLERANCE, 2 * N.HYPOTHESIS_TOLERANCE, lengths[1]
            )
            assert plain == compiled and plain[0] > 0 and all(0 <= k <= plain[0] for k in plain[1:])
            _assert_identical(*lengths)
            # the same numbers as the hypotheses on the decoded values c = k / scale
            c = codes.astype(np.float64) / float(scale)
            devs = N._hypotheses(c)
            stack = np.stack([devs[name] for name in N.HYPOTHESES])
            informative = (stack.max(axis=0) - stack.min(axis=0)) > 2 * N.HYPOTHESIS_TOLERANCE
            expected = [N._count(informative, weights)]
            expected += [N._count(informative & (devs[name] <= N.HYPOTHESIS_TOLERANCE), weights) for name in N.HYPOTHESES]
            assert plain == expected
            _assert_identical(lengths[0], N._lengths(2.0 * c - 1.0))
    wrong = codes.copy()
    wrong[7, 1] = squares.shape[1]
    for version in ("numpy", "compiled"):
        with pytest.raises(IndexError):
            getattr(N.hypothesis_counts, version)(wrong, None, squares, 0.01, 0.02, np.zeros(len(wrong)))


def _same_stats(plain, compiled):
    """texel_codes' tuples equal, the boxes' column flags bit for bit."""
    assert len(plain) == len(compiled)
    for x, y in zip(plain, compiled):
        if isinstance(x, (tuple, list)):
            assert type(x) is type(y)
            _same_stats(x, y)
        elif isinstance(x, np.ndarray):
            _assert_identical(x, y)
        else:
            assert x == y and type(x) is type(y)


@pytest.mark.parametrize("wide", [True, False], ids=["wide", "scalar"])
def test_texel_codes_identical(wide, monkeypatch):
    """texel_codes: the same counts, boxes, part sums and gathered deviations and tilts from both
    versions, on bands of near-unit, random and edge codes (0, 32767, 32768, 65535), with and
    without a mask, the space statistics and the clipping test; z <= 0 and clipped counted as
    the codes say (code <= 32767; R or G at 0 or 65535). Both ways the kernel can go: four texels
    at a time (where the CPU has AVX2; the widths 13 and 33 leave a remainder) and one by one."""
    from tangentbake.validate import native as validate_native

    monkeypatch.setattr(validate_native, "WIDE", wide)
    rng = np.random.default_rng(23)
    for rows, width, stride in [(1, 1, 3), (7, 13, 3), (6, 40, 4), (64, 33, 3)]:
        v = rng.normal(size=(rows, width, 3))
        v /= np.sqrt((v * v).sum(axis=-1, keepdims=True))
        raw = np.rint((v * 0.5 + 0.5) * 65535.0).astype(np.uint16)
        pick = rng.random((rows, width)) < 0.3
        raw[pick] = rng.integers(0, 65536, size=(int(pick.sum()), 3), dtype=np.uint16)
        edge = rng.random((rows, width, 3)) < 0.1
        raw[edge] = rng.choice(np.array([0, 32767, 32768, 65535], dtype=np.uint16), size=int(edge.sum()))
        if stride == 4:
            raw = np.concatenate([raw, rng.integers(0, 65536, size=(rows, width, 1), dtype=np.uint16)], axis=-1)
        eps, tol = 0.5 / 65535, 3 * np.sqrt(3.0) / 65535
        for mask in (None, rng.random((rows, width)) < 0.6):
            size = rows * width if mask is None else int(mask.sum())
            selected = np.ones((rows, width), bool) if mask is None else mask
            for limits in (None, (N.PLAUSIBLE_LENGTH, 0.5, N.FACING_AWAY_Z)):
                for with_clipping in (False, True):
                    args = (raw, 10, mask, eps, tol, limits, with_clipping, 1)
                    outs = [(np.zeros(size), np.zeros(size)) for _ in range(2)]
                    plain = N.texel_codes.numpy(*args, *outs[0])
                    compiled = N.texel_codes.compiled(*args, *outs[1])
                    _same_stats(plain, compiled)
                    for x, y in zip(*outs):
                        _assert_identical(x, y)
                    assert plain[2] == int(((raw[..., 2] <= 32767) & selected).sum())
                    rg = raw[..., :2]
                    clipped = ((rg == 0) | (rg == 65535)).any(axis=-1) & selected
                    assert plain[4] == (int(clipped.sum()) if with_clipping else 0)
                    assert (plain[6] is None) == (limits is None)


def test_unit_sums_identical():
    """unit_sums: the same 8 integers from both versions, equal to the ExactSum part sums of the
    unit components they stand for (zero lengths as 1, empty selections, components near +-1);
    a NaN or a value past the parts' bound among the selected texels gives what the numpy twin
    gives (the compiled one hands such a band to it), a NaN outside them changes nothing."""
    rng = np.random.default_rng(11)
    for shape in [(0, 5), (1, 1), (7, 13), (64, 257)]:
        n = rng.uniform(-1.0, 1.0, size=shape + (3,))
        n.reshape(-1, 3)[::17] = 0.0
        n.reshape(-1, 3)[1::19] = (0.0, 0.0, -1.0)
        length = np.sqrt(n[..., 0] * n[..., 0] + n[..., 1] * n[..., 1] + n[..., 2] * n[..., 2])
        safe = np.where(length > 0, length, 1.0)
        mask = rng.random(shape) < 0.9
        for plausible in (None, mask & (rng.random(shape) < 0.7), np.zeros(shape, bool)):
            plain = N.unit_sums.numpy(n, safe, mask, plausible, 1)
            compiled = N.unit_sums.compiled(n, safe, mask, plausible, 1)
            assert plain == compiled and all(type(v) is int for v in compiled) and len(compiled) == 8
            assert plain[:2] == B.ExactSum().partial((n[..., 2] / safe)[mask])
            if plausible is not None:
                for k in range(3):
                    assert plain[2 + 2 * k : 4 + 2 * k] == B.ExactSum().partial((n[..., k] / safe)[plausible])
            else:
                assert plain[2:] == (0,) * 6
    shape = (9, 11)
    n = rng.uniform(-1.0, 1.0, size=shape + (3,))
    safe = np.ones(shape)
    mask = np.ones(shape, bool)
    mask[0, 0] = False
    n[0, 0, 2] = np.nan  # outside the mask: ignored by both
    assert N.unit_sums.numpy(n, safe, mask, None, 1) == N.unit_sums.compiled(n, safe, mask, None, 1)
    n[4, 4, 2] = np.nan
    for version in ("numpy", "compiled"):
        with pytest.raises(ValueError):
            getattr(N.unit_sums, version)(n, safe, mask, None, 1)
    n[4, 4, 2] = 3.0e9  # past 2^26 once scaled: both give the numpy parts
    assert N.unit_sums.numpy(n, safe, mask, mask, 1) == N.unit_sums.compiled(n, safe, mask, mask, 1)


def _shade_case(rng, k=70_000, m=400):
    """HIGH: a displaced sphere (a few of its vertex normals zero or NaN); LOW: m small random
    triangles around the unit sphere with corner positions, normals, tangents and a cage's points,
    some normals zero, NaN, huge or tiny, some tangents along the normal (singular frames), zero
    or NaN; k samples on them (the first half in runs of one triangle, the rest in random order),
    their weights inside, on edges and corners, outside, NaN or inf.
    k spans several of the compiled version's blocks."""
    high, _ = generate.bumpy_sphere(20_000)
    normals = high.normals.copy()
    normals[rng.random(len(normals)) < 0.02] = 0.0
    normals[rng.random(len(normals)) < 0.01, 1] = np.nan
    bvh = raycast.build(high.positions, high.faces)
    centre = rng.normal(size=(m, 1, 3))
    centre /= np.linalg.norm(centre, axis=2, keepdims=True)
    position = centre * (1.0 + rng.uniform(-0.05, 0.05, size=(m, 3, 1))) + rng.normal(scale=0.03, size=(m, 3, 3))
    normal = centre + rng.normal(scale=0.2, size=(m, 3, 3))
    tangent = np.cross(normal, rng.normal(size=(m, 3, 3))) + rng.normal(scale=0.05, size=(m, 3, 3))
    pick = rng.random(m)
    normal[pick < 0.03] = 0.0
    normal[(pick >= 0.03) & (pick < 0.05), 0] = np.nan
    normal[(pick >= 0.05) & (pick < 0.07)] *= 1e200
    normal[(pick >= 0.07) & (pick < 0.09)] *= 1e-200
    tangent[(pick >= 0.09) & (pick < 0.15)] = normal[(pick >= 0.09) & (pick < 0.15)] * 3.0  # singular
    tangent[(pick >= 0.15) & (pick < 0.18)] = 0.0
    tangent[(pick >= 0.18) & (pick < 0.2), 2] = np.nan
    with np.errstate(over="ignore"):  # the huge normals' cage points are inf or far away: rays that are misses
        cage = position + 0.1 * normal / np.maximum(np.linalg.norm(normal, axis=2, keepdims=True), 1e-300)
    cage[(pick >= 0.2) & (pick < 0.22)] = position[(pick >= 0.2) & (pick < 0.22)]  # a zero direction
    cage[(pick >= 0.22) & (pick < 0.24)] = np.inf
    corners = np.concatenate([position, normal, tangent, cage], axis=2)
    w = np.where(rng.random(m) < 0.5, -1.0, 1.0)
    triangle = rng.integers(0, m, size=k)
    triangle[: k // 2].sort()  # runs of one triangle, as a raster gives them (four samples of one triangle read it once)
    weights = rng.random((3, k))
    weights /= weights.sum(axis=0)
    kind = rng.random(k)
    weights[:, kind < 0.05] = np.array([[1.0], [0.0], [0.0]])  # a corner
    weights[0, (kind >= 0.05) & (kind < 0.1)] = 0.0  # an edge (weights not summing to 1)
    weights[:, (kind >= 0.1) & (kind < 0.13)] *= 1.6  # outside
    weights[1, (kind >= 0.13) & (kind < 0.14)] = np.nan
    weights[2, (kind >= 0.14) & (kind < 0.15)] = np.inf
    return bvh, high.faces, normals, triangle, weights, corners, w


def test_shade_compiled_gives_the_numpy_bits(monkeypatch):
    rng = np.random.default_rng(12)
    bvh, faces, normals, triangle, weights, corners, w = _shade_case(rng)
    for cage in (False, True):
        for tangent_space in (True, False):
            args = (bvh, faces, normals, triangle, weights, corners if cage else corners[:, :, :9], w, 0.1, cage, tangent_space)
            plain = shade.shade.numpy(*args)
            compiled = shade.shade.compiled(*args)
            for a, b in zip(plain, compiled):
                _assert_identical(a, b)
            monkeypatch.setattr(raycast, "WIDE", not raycast.WIDE)  # the traversal's other version (AVX2 or baseline)
            for a, b in zip(plain, shade.shade.compiled(*args)):
                _assert_identical(a, b)
            monkeypatch.setattr(raycast, "WIDE", not raycast.WIDE)
            out, hit, singular = plain
            assert 0.5 < hit.mean() < 0.99, (cage, tangent_space)
            assert np.isfinite(out).all(axis=0).mean() > 0.95
            if tangent_space:
                assert 0.02 < singular.mean() < 0.2 and not singular[~hit].any()
                flat = (out[0] == 0.0) & (out[1] == 0.0) & (out[2] == 1.0)
                assert flat[~hit].all() and flat[singular].all() and not flat[hit & ~singular].all()
            else:  # HIGH's unit normal on a hit, LOW's on a miss
                assert not singular.any()
                length = np.sqrt((out * out).sum(axis=0))
                assert (np.abs(length[hit] - 1.0) < 1e-12).mean() > 0.9
                n = np.einsum("ik,kia->ak", weights, corners[triangle, :, 3:6])
                with np.errstate(all="ignore"):
                    unit = n / np.sqrt((n * n).sum(axis=0))
                fine = ~hit & np.isfinite(unit).all(axis=0)
                assert fine.sum() > 1000 and np.allclose(out[:, fine], unit[:, fine], rtol=0.0, atol=1e-12)
    # any thread count, and more corner attributes than shade reads (not contiguous once sliced)
    wide = np.concatenate([corners, corners[:, :, 9:]], axis=2)[:, :, :13]
    args = (bvh, faces, normals, triangle, weights, wide, w, 0.1, True, True)
    expected = shade.shade.numpy(*args)
    _assert_identical(expected[0], shade.shade.numpy(bvh, faces, normals, triangle, weights, corners, w, 0.1, True, True)[0])
    for cores in (1, 3):
        monkeypatch.setattr(shade.os, "cpu_count", lambda: cores)
        for a, b in zip(expected, shade.shade.compiled(*args)):
            _assert_identical(a, b)


@pytest.mark.parametrize("cage,tangent_space", [(False, True), (True, True), (False, False)])
def test_shade_into_stores_what_shade_gives_into_each_texel_in_both_versions(monkeypatch, cage, tangent_space):
    rng = np.random.default_rng(14)
    bvh, faces, normals, triangle, weights, corners, w = _shade_case(rng, k=40_000)
    corners = corners if cage else corners[:, :, :9]
    texels = 70_000
    texel = rng.permutation(texels)[: len(triangle)]  # one sample per texel, in no order
    args = (bvh, faces, normals, triangle, weights, corners, w, 0.1, cage, tangent_space)
    out, hit, singular = shade.shade.numpy(*args)
    results = []
    for version in (shade.shade_into.numpy, shade.shade_into.compiled):
        sums = np.full((3, texels), 7.0)  # texels no sample reaches keep what they held
        hits, samples = np.full(texels, 9, np.uint8), np.zeros(texels, np.uint8)
        count = version(*args, texel, sums, hits, samples)
        results.append((count, sums, hits, samples))
    for count, sums, hits, samples in results:
        assert count == int(singular.sum()) > (0 if tangent_space else -1)
        _assert_identical(sums[:, texel], out)
        np.testing.assert_array_equal(hits[texel], hit.astype(np.uint8))
        assert (samples[texel] == 1).all() and samples.sum() == len(texel)
        rest = np.ones(texels, bool)
        rest[texel] = False
        assert (sums[:, rest] == 7.0).all() and (hits[rest] == 9).all()
    for a, b in zip(results[0][1:], results[1][1:]):
        _assert_identical(a, b)
    for cores in (1, 3):  # any thread count
        monkeypatch.setattr(shade.os, "cpu_count", lambda: cores)
        sums, hits, samples = np.full((3, texels), 7.0), np.zeros(texels, np.uint8), np.zeros(texels, np.uint8)
        assert shade.shade_into.compiled(*args, texel, sums, hits, samples) == results[0][0]
        _assert_identical(sums, results[1][1])
    for bad in (-1, texels):  # a texel outside the map, also from the end
        wrong = texel.copy()
        wrong[-1] = bad
        for version in (shade.shade_into.numpy, shade.shade_into.compiled):
            with pytest.raises(IndexError, match="texel"):
                version(*args, wrong, np.zeros((3, texels)), np.zeros(texels, np.uint8), np.zeros(texels, np.uint8))
    with pytest.raises(ValueError, match="sums must be"):
        shade.shade_into(*args, texel, np.zeros((3, texels), np.float32), np.zeros(texels, np.uint8), np.zeros(texels, np.uint8))


def test_shade_reads_singular_from_python_and_refuses_a_triangle_outside_low(monkeypatch):
    rng = np.random.default_rng(13)
    bvh, faces, normals, triangle, weights, corners, w = _shade_case(rng, k=5_000, m=50)
    args = [bvh, faces, normals, triangle, weights, corners[:, :, :9], w, 0.1, False, True]
    default = shade.shade.compiled(*args)[2].sum()
    monkeypatch.setattr(shade, "SINGULAR", 0.5)  # a frame whose N and T are less than 45 degrees apart
    plain, compiled = shade.shade.numpy(*args), shade.shade.compiled(*args)
    for a, b in zip(plain, compiled):
        _assert_identical(a, b)
    assert plain[2].sum() > default > 0
    args[3] = triangle.copy()
    args[3][-1] = len(corners)
    for version in (shade.shade.numpy, shade.shade.compiled):
        with pytest.raises(IndexError):
            version(*args)
