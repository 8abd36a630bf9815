"""Conventions of the analytic test meshes, checked against independent computations.

The parameterizations below are written out again here from the docstrings of
tangentbake.bench.generate, and the derivatives are taken by central finite differences, so a sign
slip in the generator's analytic ∂P/∂u, ∂P/∂v or w cannot be copied into the check.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tangentbake.bench import generate
from tangentbake.errors import OptionsError

STEP = 1e-6  # central differences: truncation ~h², rounding ~eps/h, both far under 1e-6


# --------------------------------------------------------------------------- independent models


def sphere_param(uv, radius=1.0):
    phi, theta = 2 * math.pi * uv[:, 0], math.pi * uv[:, 1]
    return radius * np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], 1)


def torus_param(uv, R=1.0, r=0.35):
    alpha, beta = 2 * math.pi * uv[:, 0], -2 * math.pi * uv[:, 1]
    ring = R + r * np.cos(beta)
    return np.stack([ring * np.sin(alpha), r * np.sin(beta), ring * np.cos(alpha)], 1)


def plane_param(matrix):
    inverse = np.linalg.inv(np.asarray(matrix, dtype=np.float64))

    def param(uv):
        xy = uv @ inverse.T
        return np.concatenate([xy, np.zeros((len(uv), 1))], 1)

    return param


def cylinder_param(radius=1.0, height=2.0, u_scale=1.0, v_scale=1.0):
    def param(uv):
        phi = 2 * math.pi * uv[:, 0] / u_scale
        y = height / 2 - height * uv[:, 1] / v_scale
        return np.stack([radius * np.sin(phi), y, radius * np.cos(phi)], 1)

    return param


def strip_param(side):
    """Left half (side=+1): u = 1 + x; right half (side=−1): u = 1 − x; v = 1/n − y."""

    def param(uv, n):
        x = side * (uv[:, 0] - 1.0)
        y = 1.0 / n - uv[:, 1]
        return np.stack([x, y, np.zeros_like(x)], 1)

    return param


def finite_differences(param, uv):
    du = np.array([STEP, 0.0])
    dv = np.array([0.0, STEP])
    dpdu = (param(uv + du) - param(uv - du)) / (2 * STEP)
    dpdv = (param(uv + dv) - param(uv - dv)) / (2 * STEP)
    return dpdu, dpdv


def gltf_w(normal, dpdu, dpdv):
    """docs/conventions.md: w = −sign(dot(cross(N, ∂P/∂u), ∂P/∂v)), ∂P/∂v w.r.t. stored (v-down) v."""
    return -np.sign(np.einsum("ij,ij->i", np.cross(normal, dpdu), dpdv))


def rows_dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def unit(a):
    return a / np.linalg.norm(a, axis=1, keepdims=True)


# Each case: (label, callable, independent parameterization taking uv)
SMOOTH_CASES = [
    ("sphere", lambda: generate.uv_sphere(16, 9), sphere_param),
    ("sphere r=2.5", lambda: generate.uv_sphere(7, 4, radius=2.5), lambda uv: sphere_param(uv, 2.5)),
    ("torus", lambda: generate.torus(12, 8), torus_param),
    ("torus R3 r1", lambda: generate.torus(5, 3, R=3.0, r=1.0), lambda uv: torus_param(uv, 3.0, 1.0)),
    ("plane identity", lambda: generate.plane(3, 2), plane_param(((1, 0), (0, 1)))),
    ("plane anisotropic", lambda: generate.plane(4, 4, ((4, 0), (0, 0.5)), size=2.0), plane_param(((4, 0), (0, 0.5)))),
    ("plane shear", lambda: generate.plane(3, 5, ((1, 0.7), (0, 1))), plane_param(((1, 0.7), (0, 1)))),
    ("plane mirrored", lambda: generate.plane(2, 2, ((-1, 0), (0, -2))), plane_param(((-1, 0), (0, -2)))),
    ("plane rotated", lambda: generate.plane(2, 3, ((0, 1), (-1, 0))), plane_param(((0, 1), (-1, 0)))),
    ("cylinder", lambda: generate.cylinder(10, 3), cylinder_param()),
    ("cylinder stretched", lambda: generate.cylinder(6, 4, 0.5, 3.0, 4.0, 0.25), cylinder_param(0.5, 3.0, 4.0, 0.25)),
    ("cylinder u-mirrored", lambda: generate.cylinder(6, 2, u_scale=-1.0), cylinder_param(u_scale=-1.0)),
    ("cylinder v-mirrored", lambda: generate.cylinder(6, 2, v_scale=-2.0), cylinder_param(v_scale=-2.0)),
]
ALL_CASES = [(label, make) for label, make, _ in SMOOTH_CASES] + [
    ("strip", lambda: generate.mirrored_strip()),
    ("strip symmetric", lambda: generate.mirrored_strip(4, symmetric=True)),
    ("strip n=3", lambda: generate.mirrored_strip(3)),
    ("sphere_mesh", lambda: generate.sphere_mesh(2000)),
]


def ids(cases):
    return [case[0] for case in cases]


# --------------------------------------------------------------------------- every generator


@pytest.mark.parametrize("label, make", ALL_CASES, ids=ids(ALL_CASES))
def test_arrays_have_the_documented_shapes_and_dtypes(label, make):
    prim, truth = make()
    n, m = prim.vertex_count, prim.face_count
    assert prim.positions.shape == (n, 3) and prim.positions.dtype == np.float64
    assert prim.normals.shape == (n, 3) and prim.normals.dtype == np.float64
    assert prim.uvs.shape == (n, 2) and prim.uvs.dtype == np.float64
    assert prim.faces.shape == (m, 3) and prim.faces.dtype == np.int64
    assert prim.tangents is None
    for key in ("dpdu", "dpdv", "normal"):
        assert truth[key].shape == (n, 3) and truth[key].dtype == np.float64, key
    assert truth["w"].shape == (n,) and truth["w"].dtype == np.float64
    assert truth["undefined"].shape == (n,) and truth["undefined"].dtype == np.bool_
    assert set(np.unique(truth["w"])) <= {-1.0, 1.0}
    for value in (prim.positions, prim.normals, prim.uvs, truth["dpdu"], truth["dpdv"]):
        assert np.all(np.isfinite(value))
    # every vertex is used, every index is valid, no triangle repeats a vertex
    assert prim.faces.min() == 0 and prim.faces.max() == n - 1
    assert np.unique(prim.faces).size == n
    f = prim.faces
    assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]))


@pytest.mark.parametrize("label, make", ALL_CASES, ids=ids(ALL_CASES))
def test_normals_are_unit_and_orthogonal_to_dpdu(label, make):
    prim, truth = make()
    np.testing.assert_array_equal(truth["normal"], prim.normals)
    np.testing.assert_allclose(np.linalg.norm(prim.normals, axis=1), 1.0, atol=1e-14)
    scale = np.linalg.norm(truth["dpdu"], axis=1)
    assert np.all(scale > 0)  # no zero vectors, not even at the poles
    np.testing.assert_allclose(rows_dot(truth["dpdu"], prim.normals) / scale, 0.0, atol=1e-14)


@pytest.mark.parametrize("label, make", ALL_CASES, ids=ids(ALL_CASES))
def test_faces_are_counter_clockwise_about_the_normal(label, make):
    prim, _ = make()
    p = prim.positions[prim.faces]
    face_normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area2 = np.linalg.norm(face_normal, axis=1)
    assert np.all(area2 > 1e-12 * np.abs(prim.positions).max() ** 2)  # no degenerate triangles
    for corner in range(3):
        assert np.all(rows_dot(face_normal, prim.normals[prim.faces[:, corner]]) > 0), corner


@pytest.mark.parametrize("label, make", ALL_CASES, ids=ids(ALL_CASES))
def test_per_triangle_uv_orientation_agrees_with_vertex_w(label, make):
    # The edge/determinant frame of docs/conventions.md, computed here from the mesh alone.
    prim, truth = make()
    p, t = prim.positions[prim.faces], prim.uvs[prim.faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    (du1, dv1), (du2, dv2) = (t[:, 1] - t[:, 0]).T, (t[:, 2] - t[:, 0]).T
    det = du1 * dv2 - du2 * dv1
    tangent = (dv2[:, None] * e1 - dv1[:, None] * e2) / det[:, None]
    bitangent = (du1[:, None] * e2 - du2[:, None] * e1) / det[:, None]
    face_normal = unit(np.cross(e1, e2))
    face_w = gltf_w(face_normal, tangent, bitangent)
    if "face_w" in truth:
        np.testing.assert_array_equal(face_w, truth["face_w"])
        np.testing.assert_allclose(tangent, truth["face_dpdu"], atol=1e-12)
    for corner in range(3):
        vertex = prim.faces[:, corner]
        defined = ~truth["undefined"][vertex]
        np.testing.assert_array_equal(face_w[defined], truth["w"][vertex][defined])


# --------------------------------------------------------------------------- smooth parameterizations


@pytest.mark.parametrize("label, make, param", SMOOTH_CASES, ids=ids(SMOOTH_CASES))
def test_positions_follow_the_documented_parameterization(label, make, param):
    prim, _ = make()
    np.testing.assert_allclose(prim.positions, param(prim.uvs), atol=1e-12)


@pytest.mark.parametrize("label, make, param", SMOOTH_CASES, ids=ids(SMOOTH_CASES))
def test_derivatives_and_sign_match_finite_differences(label, make, param):
    prim, truth = make()
    defined = ~truth["undefined"]
    dpdu, dpdv = finite_differences(param, prim.uvs)
    scale = np.abs(prim.positions).max()
    np.testing.assert_allclose(truth["dpdu"][defined], dpdu[defined], atol=1e-6 * scale)
    np.testing.assert_allclose(truth["dpdv"], dpdv, atol=1e-6 * scale)
    np.testing.assert_array_equal(truth["w"][defined], gltf_w(prim.normals, dpdu, dpdv)[defined])
    # the analytic normal is the (outward) unit normal of the parameterized surface
    surface_normal = unit(np.cross(dpdu[defined], dpdv[defined]))
    np.testing.assert_allclose(np.abs(rows_dot(surface_normal, prim.normals[defined])), 1.0, atol=1e-8)


# --------------------------------------------------------------------------- sphere


@pytest.mark.parametrize("n_lon, n_lat", [(3, 2), (8, 4), (33, 17), (1000, 501)])
def test_uv_sphere_counts(n_lon, n_lat):
    prim, truth = generate.uv_sphere(n_lon, n_lat)
    assert prim.vertex_count == 2 * n_lon + (n_lat - 1) * (n_lon + 1)
    assert prim.face_count == 2 * n_lon * (n_lat - 1)
    assert truth["undefined"].sum() == 2 * n_lon


def test_uv_sphere_is_outward_and_textured_the_right_way_round():
    prim, truth = generate.uv_sphere(24, 12, radius=3.0)
    np.testing.assert_allclose(prim.normals, prim.positions / 3.0, atol=1e-15)
    assert np.all(truth["w"] == 1.0)
    # at the front (+Z) of the equator, +u is east = +X and +v is south = −Y
    front = np.flatnonzero(np.isclose(prim.uvs[:, 0], 0.0) & np.isclose(prim.uvs[:, 1], 0.5))
    np.testing.assert_allclose(unit(truth["dpdu"][front]), [[1, 0, 0]], atol=1e-15)
    np.testing.assert_allclose(unit(truth["dpdv"][front]), [[0, -1, 0]], atol=1e-15)


def test_uv_sphere_seam_is_duplicated():
    prim, _ = generate.uv_sphere(16, 8)
    u = prim.uvs[:, 0]
    left, right = np.flatnonzero(u == 0.0), np.flatnonzero(u == 1.0)
    assert left.size == right.size == 8 - 1
    order_l, order_r = np.argsort(prim.uvs[left, 1]), np.argsort(prim.uvs[right, 1])
    np.testing.assert_allclose(prim.positions[left[order_l]], prim.positions[right[order_r]], atol=1e-15)
    np.testing.assert_array_equal(prim.uvs[left[order_l], 1], prim.uvs[right[order_r], 1])


def test_uv_sphere_poles_are_a_row_of_vertices_with_the_limit_direction():
    n_lon = 12
    prim, truth = generate.uv_sphere(n_lon, 6)
    poles = np.flatnonzero(truth["undefined"])
    assert poles.size == 2 * n_lon
    # all pole vertices sit exactly on the axis, one per longitude segment
    assert np.all(prim.positions[poles, 0] == 0.0) and np.all(prim.positions[poles, 2] == 0.0)
    np.testing.assert_array_equal(np.sort(np.abs(prim.positions[poles, 1])), 1.0)
    for v_pole in (0.0, 1.0):
        row = poles[prim.uvs[poles, 1] == v_pole]
        np.testing.assert_allclose(np.sort(prim.uvs[row, 0]), (np.arange(n_lon) + 0.5) / n_lon)
    # the limit of ∂P/∂u approaching the pole along the vertex's meridian
    epsilon = 1e-4
    near = prim.uvs[poles].copy()
    near[:, 1] = np.where(near[:, 1] == 0.0, epsilon, 1.0 - epsilon)
    dpdu_near, _ = finite_differences(sphere_param, near)
    np.testing.assert_allclose(truth["dpdu"][poles], unit(dpdu_near), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(truth["dpdu"][poles], axis=1), 1.0)
    # and ∂P/∂v is still well defined and exact at the pole itself
    _, dpdv = finite_differences(sphere_param, prim.uvs[poles])
    np.testing.assert_allclose(truth["dpdv"][poles], dpdv, atol=1e-6)
    assert np.all(truth["w"][poles] == 1.0)


@pytest.mark.parametrize("target", [12, 100, 5000, 123_457])
def test_sphere_mesh_is_close_to_the_target(target):
    prim, _ = generate.sphere_mesh(target)
    assert abs(prim.face_count - target) <= 0.02 * target + 4 * math.sqrt(target)


def test_sphere_mesh_million_is_exact_and_has_square_cells():
    prim, _ = generate.sphere_mesh(1_000_000)
    assert prim.face_count == 1_000_000
    assert prim.vertex_count == 2 * 1000 + 500 * 1001


# --------------------------------------------------------------------------- torus, plane, cylinder


@pytest.mark.parametrize("n_major, n_minor", [(3, 3), (12, 8), (40, 7)])
def test_torus_counts(n_major, n_minor):
    prim, truth = generate.torus(n_major, n_minor)
    assert prim.vertex_count == (n_major + 1) * (n_minor + 1)
    assert prim.face_count == 2 * n_major * n_minor
    assert np.all(truth["w"] == 1.0) and not truth["undefined"].any()


def test_torus_normals_point_away_from_the_tube_centre():
    prim, _ = generate.torus(16, 12, R=2.0, r=0.5)
    radial = prim.positions * np.array([1.0, 0.0, 1.0])
    centre = 2.0 * unit(radial)
    np.testing.assert_allclose(prim.normals, (prim.positions - centre) / 0.5, atol=1e-12)


@pytest.mark.parametrize("nx, ny", [(1, 1), (3, 2), (10, 7)])
def test_plane_counts(nx, ny):
    prim, _ = generate.plane(nx, ny)
    assert prim.vertex_count == (nx + 1) * (ny + 1)
    assert prim.face_count == 2 * nx * ny


def test_plane_identity_gives_plus_x_and_w_minus_one():
    # uv = xy in z = 0 seen from +Z: v grows upward on screen, a vertical mirror of glTF's v-down.
    prim, truth = generate.plane(4, 4)
    np.testing.assert_array_equal(truth["dpdu"], np.tile([1.0, 0.0, 0.0], (prim.vertex_count, 1)))
    np.testing.assert_array_equal(truth["dpdv"], np.tile([0.0, 1.0, 0.0], (prim.vertex_count, 1)))
    assert np.all(truth["w"] == -1.0)
    np.testing.assert_array_equal(prim.uvs, prim.positions[:, :2])


@pytest.mark.parametrize("matrix", [((2, 0), (0, 1)), ((1, 0.5), (0, 1)), ((0.3, -1), (2, 0.1)), ((1, 0), (0, -1))])
def test_plane_w_is_minus_sign_of_uv_determinant(matrix):
    _, truth = generate.plane(2, 2, matrix)
    assert np.all(truth["w"] == -np.sign(np.linalg.det(matrix)))


@pytest.mark.parametrize("n_around, n_height", [(3, 1), (10, 3), (64, 20)])
def test_cylinder_counts(n_around, n_height):
    prim, _ = generate.cylinder(n_around, n_height)
    assert prim.vertex_count == (n_around + 1) * (n_height + 1)
    assert prim.face_count == 2 * n_around * n_height


@pytest.mark.parametrize("u_scale, v_scale", [(1, 1), (3, 0.5), (-1, 1), (1, -1), (-2, -3)])
def test_cylinder_scales_stretch_uvs_and_mirrors_flip_w(u_scale, v_scale):
    prim, truth = generate.cylinder(8, 2, radius=0.5, height=4.0, u_scale=u_scale, v_scale=v_scale)
    assert np.all(truth["w"] == np.sign(u_scale * v_scale))
    np.testing.assert_allclose(prim.uvs.min(0), np.minimum(0, [u_scale, v_scale]))
    np.testing.assert_allclose(prim.uvs.max(0), np.maximum(0, [u_scale, v_scale]))
    np.testing.assert_allclose(np.linalg.norm(truth["dpdu"], axis=1), 2 * math.pi * 0.5 / abs(u_scale))
    np.testing.assert_allclose(np.linalg.norm(truth["dpdv"], axis=1), 4.0 / abs(v_scale))


# --------------------------------------------------------------------------- mirrored strip


@pytest.mark.parametrize("n", [1, 3, 4, 8])
@pytest.mark.parametrize("symmetric", [False, True])
def test_mirrored_strip_counts_and_shared_seam(n, symmetric):
    prim, truth = generate.mirrored_strip(n, symmetric=symmetric)
    assert prim.vertex_count == 2 * (2 * n + 1)
    assert prim.face_count == 4 * n
    seam = np.flatnonzero(truth["undefined"])
    assert seam.size == 2 and np.all(prim.positions[seam, 0] == 0.0)
    # each seam vertex is referenced by triangles of both halves: a naive bake cannot get it right
    for vertex in seam:
        sides = truth["face_w"][np.any(prim.faces == vertex, axis=1)]
        assert set(sides) == {-1.0, 1.0}
    # positions are unique: the seam is shared, not duplicated
    assert np.unique(prim.positions, axis=0).shape[0] == prim.vertex_count


@pytest.mark.parametrize("symmetric", [False, True])
def test_mirrored_strip_halves(symmetric):
    prim, truth = generate.mirrored_strip(4, symmetric=symmetric)
    left = ~truth["undefined"] & (prim.positions[:, 0] < 0)
    right = ~truth["undefined"] & (prim.positions[:, 0] > 0)
    np.testing.assert_array_equal(truth["dpdu"][left], np.tile([1.0, 0, 0], (left.sum(), 1)))
    np.testing.assert_array_equal(truth["dpdu"][right], np.tile([-1.0, 0, 0], (right.sum(), 1)))
    assert np.all(truth["w"][left] == 1.0) and np.all(truth["w"][right] == -1.0)
    for side, param in ((1.0, strip_param(1.0)), (-1.0, strip_param(-1.0))):
        corners = prim.faces[truth["face_w"] == side].ravel()
        np.testing.assert_allclose(prim.positions[corners], param(prim.uvs[corners], 4), atol=1e-15)
        dpdu, dpdv = finite_differences(lambda uv: param(uv, 4), prim.uvs[corners])
        np.testing.assert_allclose(truth["face_dpdu"][truth["face_w"] == side][0], dpdu[0], atol=1e-9)
        np.testing.assert_array_equal(gltf_w(prim.normals[corners], dpdu, dpdv), side)


def _naive_seam_sums(prim, truth, weight):
    """Per-vertex sum of per-triangle ∂P/∂u with a mirror-invariant weight, at the seam."""
    p = prim.positions[prim.faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    sums = np.zeros((prim.vertex_count, 3))
    for corner in range(3):
        if weight == "angle":
            a = p[:, (corner + 1) % 3] - p[:, corner]
            b = p[:, (corner + 2) % 3] - p[:, corner]
            w = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), rows_dot(a, b))
        else:
            w = area if weight == "area" else np.ones(len(area))
        for k in range(3):
            sums[:, k] += np.bincount(prim.faces[:, corner], w * truth["face_dpdu"][:, k], prim.vertex_count)
    return sums[truth["undefined"]]


@pytest.mark.parametrize("weight", ["angle", "area", "uniform"])
@pytest.mark.parametrize("n", [1, 4, 8])
def test_symmetric_strip_cancels_exactly_at_the_seam(weight, n):
    prim, truth = generate.mirrored_strip(n, symmetric=True)
    np.testing.assert_array_equal(_naive_seam_sums(prim, truth, weight), 0.0)


@pytest.mark.parametrize("weight", ["area", "uniform"])
def test_asymmetric_strip_leaves_a_residual_at_the_seam(weight):
    prim, truth = generate.mirrored_strip(4, symmetric=False)
    assert np.all(np.linalg.norm(_naive_seam_sums(prim, truth, weight), axis=1) > 1e-3)


def test_symmetric_strip_is_a_mirror_image():
    prim, _ = generate.mirrored_strip(4, symmetric=True)
    mirrored = prim.positions * np.array([-1.0, 1.0, 1.0])
    # map each vertex to its mirror partner, then compare triangle sets (as unordered corner sets)
    lookup = {tuple(p): i for i, p in enumerate(prim.positions)}
    partner = np.array([lookup[tuple(p)] for p in mirrored])
    original = {frozenset(f) for f in prim.faces.tolist()}
    reflected = {frozenset(f) for f in partner[prim.faces].tolist()}
    assert original == reflected


# --------------------------------------------------------------------------- arguments


@pytest.mark.parametrize(
    "call",
    [
        lambda: generate.uv_sphere(2, 4),
        lambda: generate.uv_sphere(8, 1),
        lambda: generate.uv_sphere(8, 4, radius=0.0),
        lambda: generate.uv_sphere(8.5, 4),
        lambda: generate.torus(8, 8, R=1.0, r=1.0),
        lambda: generate.plane(0, 3),
        lambda: generate.plane(2, 2, ((1, 2), (2, 4))),
        lambda: generate.plane(2, 2, ((1, 0, 0), (0, 1, 0))),
        lambda: generate.cylinder(8, 2, u_scale=0.0),
        lambda: generate.cylinder(8, 0),
        lambda: generate.mirrored_strip(0),
        lambda: generate.sphere_mesh(5),
    ],
)
def test_bad_arguments_raise_options_error(call):
    with pytest.raises(OptionsError, match="^generate: "):
        call()


def test_tiny_but_valid_uv_scale_is_not_called_singular():
    # scale-relative tolerance (docs/conventions.md): a uniformly tiny UV map is still a fine map
    _, truth = generate.plane(1, 1, ((1e-9, 0), (0, 1e-9)))
    np.testing.assert_allclose(truth["dpdu"][0], [1e9, 0, 0])


# --------------------------------------------------------------------------- icosphere, bumpy sphere


def bumpy_param(angles, amplitude=0.03, frequency=10.0):
    """P(θ, φ) = r(d)·d with d = (sin θ sin φ, cos θ, sin θ cos φ), r = 1 + a·sin(kx)·sin(ky)·sin(kz)."""
    theta, phi = angles[:, 0], angles[:, 1]
    d = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], 1)
    r = 1.0 + amplitude * np.prod(np.sin(frequency * d), axis=1)
    return r[:, None] * d


def numeric_bumpy_normal(directions, amplitude=0.03, frequency=10.0):
    """Outward unit normal from central differences of the angle parameterization (no pole nearby)."""
    angles = np.stack([np.arccos(np.clip(directions[:, 1], -1, 1)), np.arctan2(directions[:, 0], directions[:, 2])], 1)
    dt, dp = np.array([STEP, 0.0]), np.array([0.0, STEP])

    def param(a):
        return bumpy_param(a, amplitude, frequency)

    d_theta = (param(angles + dt) - param(angles - dt)) / (2 * STEP)
    d_phi = (param(angles + dp) - param(angles - dp)) / (2 * STEP)
    normal = unit(np.cross(d_phi, d_theta))
    return normal * np.sign(rows_dot(normal, directions))[:, None]  # the outward one of the two


@pytest.mark.parametrize("level", [0, 1, 3])
def test_icosphere_is_a_closed_outward_sphere(level):
    directions, faces = generate.icosphere(level)
    assert directions.shape == (10 * 4**level + 2, 3) and faces.shape == (20 * 4**level, 3)
    assert faces.dtype == np.int64 and np.unique(faces).size == len(directions)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-15)
    # closed two-manifold: every undirected edge twice, every directed edge once
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    assert np.unique(directed, axis=0).shape[0] == len(directed)
    _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert np.all(counts == 2)
    p = directions[faces]
    face_normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert np.all(rows_dot(face_normal, p.mean(axis=1)) > 0)
    # near-uniform: edge lengths within a factor 2 of each other
    lengths = np.linalg.norm(directions[directed[:, 0]] - directions[directed[:, 1]], axis=1)
    assert lengths.max() < 2 * lengths.min()


@pytest.mark.parametrize("target, triangles", [(20, 20), (100, 80), (80_000, 81_920), (82_000, 81_920), (1_310_720, 1_310_720)])
def test_bumpy_sphere_picks_the_closest_level(target, triangles):
    if triangles > 100_000:
        _, faces = generate.icosphere(8)
        assert len(faces) == triangles
        return
    prim, _ = generate.bumpy_sphere(target)
    assert prim.face_count == triangles


def test_bumpy_sphere_vertices_lie_on_the_displaced_surface():
    prim, truth = generate.bumpy_sphere(5000, amplitude=0.05, frequency=7.0)
    d = prim.positions / np.linalg.norm(prim.positions, axis=1, keepdims=True)
    np.testing.assert_allclose(d, truth["direction"], atol=1e-15)
    expected = 1.0 + 0.05 * np.prod(np.sin(7.0 * d), axis=1)
    np.testing.assert_allclose(np.linalg.norm(prim.positions, axis=1), expected, atol=1e-14)
    np.testing.assert_allclose(truth["radius"], expected, atol=1e-14)
    np.testing.assert_allclose(generate.bumpy_sphere_radius(prim.positions, 0.05, 7.0), expected, atol=1e-14)
    assert prim.uvs is None and not truth["undefined"].any()
    # the displacement is real: radii spread over most of [1 − a, 1 + a]
    assert expected.min() < 1 - 0.04 and expected.max() > 1 + 0.04


@pytest.mark.parametrize("amplitude, frequency", [(0.03, 10.0), (0.08, 4.0), (0.0, 10.0)])
def test_bumpy_sphere_normal_equals_the_differentiated_surface_normal(amplitude, frequency):
    prim, truth = generate.bumpy_sphere(5000, amplitude=amplitude, frequency=frequency)
    np.testing.assert_array_equal(truth["normal"], prim.normals)
    np.testing.assert_allclose(np.linalg.norm(prim.normals, axis=1), 1.0, atol=1e-15)
    away = np.abs(truth["direction"][:, 1]) < 0.95  # the angle parameterization is singular at ±Y
    numeric = numeric_bumpy_normal(truth["direction"][away], amplitude, frequency)
    np.testing.assert_allclose(prim.normals[away], numeric, atol=1e-7)
    # at arbitrary points (not vertices), through the public function, scaled off the surface
    rng = np.random.default_rng(7)
    points = unit(rng.normal(size=(2000, 3)))
    points = points[np.abs(points[:, 1]) < 0.95]
    numeric = numeric_bumpy_normal(points, amplitude, frequency)
    scaled = points * rng.uniform(0.5, 2.0, size=(len(points), 1))
    np.testing.assert_allclose(generate.bumpy_sphere_normal(scaled, amplitude, frequency), numeric, atol=1e-7)
    if amplitude == 0.0:
        np.testing.assert_allclose(prim.normals, truth["direction"], atol=1e-15)
    else:
        tilt = np.degrees(np.arccos(np.clip(rows_dot(prim.normals, truth["direction"]), -1, 1)))
        assert tilt.max() > 10.0  # bumps a normal map can see


def test_bumpy_sphere_normals_agree_with_its_faces():
    prim, _ = generate.bumpy_sphere(80_000)
    p = prim.positions[prim.faces]
    face_normal = unit(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
    for corner in range(3):
        cosine = rows_dot(face_normal, prim.normals[prim.faces[:, corner]])
        assert cosine.min() > math.cos(math.radians(3.0)), corner


@pytest.mark.parametrize("kwargs", [{"amplitude": -0.1}, {"amplitude": 0.5}, {"frequency": 0.0}, {"amplitude": float("nan")}])
def test_bumpy_sphere_rejects_bad_parameters(kwargs):
    with pytest.raises(OptionsError):
        generate.bumpy_sphere(1000, **kwargs)
    with pytest.raises(OptionsError):
        generate.bumpy_sphere_normal(np.ones((1, 3)), **kwargs)


def test_bake_map_fixtures_are_what_the_generators_make(tmp_path):
    # fixtures/BakeMap's Blender references were baked from these exact meshes: a generator change
    # must fail here, not show up as a mysterious mismatch against Blender.
    import hashlib
    import json
    import sys
    from pathlib import Path

    tools = Path(__file__).resolve().parent / "tools"
    sys.path.insert(0, str(tools))
    try:
        import make_bake_map_references as tool
    finally:
        sys.path.remove(str(tools))
    record = json.loads((tool.OUT / "references.json").read_text())["sphere"]
    spec = record["high"]
    high, _ = generate.bumpy_sphere(spec["target_triangles"], amplitude=spec["amplitude"], frequency=spec["frequency"])
    assert high.face_count == spec["triangles"] == 81_920
    assert tool.digest(high.positions, high.normals, high.faces) == spec["sha256_arrays"]
    tool.write_obj(tmp_path / "high.obj", high.positions, high.faces, high.normals)
    assert hashlib.sha256((tmp_path / "high.obj").read_bytes()).hexdigest() == spec["sha256_obj"]
    low, _ = generate.uv_sphere(record["low"]["n_lon"], record["low"]["n_lat"])
    assert tool.digest(low.positions, low.normals, low.uvs, low.faces) == record["low"]["sha256_arrays"]
    tool.write_obj(tmp_path / "low.obj", low.positions, low.faces, low.normals, low.uvs)
    assert (tmp_path / "low.obj").read_bytes() == (tool.OUT / record["low"]["file"]).read_bytes()
