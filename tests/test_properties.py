"""Property tests (hypothesis) of all three tangent methods, and the tangent anchors report (docs/research/tangent-anchors.md)'s section 7.

Every property runs for exact, seed and mikktspace. Meshes are drawn from five families (torus,
UV sphere, plane with a random affine UV map, random convex hull with random UVs, u-mirrored
strip), optionally with injected degeneracies (zero-UV-area triangles, coincident corners,
collinear corners). Settings: derandomize=True so CI sees the same examples every run,
deadline=None (timing on a shared 2-core machine is noise), example counts sized to keep the
file under a minute.

Section 7 cases of docs/research/tangent-anchors.md and where each is tested:

| #  | case                                             | tests                                                                                        |
|----|--------------------------------------------------|----------------------------------------------------------------------------------------------|
| 1  | canonical quad, identity UV, glTF w              | test_tangents::test_plane_uv_equals_xy_gives_plus_x_and_gltf_w, test_mikktspace::test_unit_triangle_identity_uv, test_canonical_quad_every_method |
| 2  | CW winding: w from N (exact) vs det (mikktspace) | test_tangents::test_w_follows_the_normal_not_only_the_determinant, test_cw_winding_w_rule_per_method |
| 3  | u-mirrored strip, (a)symmetric, split, no zero   | test_tangents::test_mirrored_strip_splits_seam_and_is_right_on_both_sides, test_mirrored_strip_every_method_matches_mikktspace_per_corner, golden u_mirrored_sphere |
| 4  | zero-UV, coincident, collinear triangles         | test_tangents::test_zero_uv_area_coincident_and_sliver_triangles, test_mikktspace::test_sliver_and_zero_uv_corners_are_repaired_and_counted, test_output_contract_holds_on_broken_meshes |
| 5  | near-zero det next to healthy triangles (D4)     | test_near_zero_det_neighbour_cannot_dominate                                                 |
| 6  | scale invariance (UV x1e-3, positions x1e3)      | test_tangents::test_uniform_scaling_changes_nothing, test_uniform_scaling_changes_nothing_any_method, test_mikktspace_keeps_its_digits_when_the_v_extent_is_tiny |
| 7  | anisotropic and sheared UVs, oblique edges       | test_tangents::test_affine_uv_planes_are_exact, test_tangents::test_seed_variant_reproduces_the_tutorial_error_and_exact_does_not, test_affine_uv_planes_exact_for_exact_and_mikktspace |
| 8  | NaN / inf in position, UV, normal                | test_bake_cli::test_bad_input_is_one_line_exit_2_and_no_output (CLI rejects), test_nonfinite_input_never_crashes_a_kernel |
| 9  | N parallel to dP/du, zero normal, N vs 3N        | test_tangents::test_normal_parallel_to_dpdu_falls_back_cleanly, test_mikktspace_output_stays_orthogonal_as_n_turns_parallel_to_dpdu, test_mikktspace::test_isolated_degenerate_triangle_never_gets_a_frame_parallel_to_n, test_zero_and_scaled_normals_through_prepare |
| 10 | face permutation, corner rotation                | test_mikktspace::test_face_permutation_changes_nothing, test_face_permutation_changes_nothing_any_method, test_corner_rotation_changes_nothing (exact, mikktspace), test_seed_depends_on_corner_order_where_uvs_are_not_a_similarity |
| 11 | signed zero on a mirror plane                    | test_mikktspace::test_signed_zero_welds, test_signed_zero_changes_nothing                     |
| 12 | quads: shortest-UV-diagonal split                | test_obj_quads_are_split_along_the_shorter_uv_diagonal (xfail: ingest fans from corner 0)     |
| 13 | fan split by a UV seam (D7), non-manifold edges  | test_mikktspace::test_fan_split_by_a_uv_seam_at_the_other_endpoint_stays_separate, test_non_manifold_edge |
| 14 | two-triangle fan weighting, 13.28 deg            | test_tangents::test_two_triangle_fan_averages_unit_directions, test_mikktspace::test_two_triangle_fan_is_13_28_degrees |
| 15 | glTF validity: unit, w = +-1, no mixed w, morph  | test_output_contract_holds_on_broken_meshes, test_gltf_writer::test_split_primitive_carries_every_attribute_and_target (morph targets VEC3), test_bake_cli::test_every_fixture_model_bakes_to_valid_gltf |
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tangentbake.bake.options import METHODS, TangentOptions
from tangentbake.bench import generate
from tangentbake.bench.metrics import Configuration, angle_degrees, contract
from tangentbake.bench.sweeps import SWEEPS, nonfinite_table
from tangentbake.mesh import Primitive
from tangentbake.tangents import bake_tangents

PROPERTY = settings(
    deadline=None, derandomize=True, max_examples=300, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much]
)
FLOAT_NOISE = 1e-9  # on unit vectors; every kernel is float64 throughout


def _unit(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _hull(rng, count):
    from scipy.spatial import ConvexHull

    points = _unit(rng.normal(size=(count, 3)))
    faces = ConvexHull(points).simplices.astype(np.int64)
    normal = np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
    outward = np.einsum("ij,ij->i", normal, points[faces].mean(axis=1)) > 0
    faces[~outward] = faces[~outward][:, ::-1]
    return Primitive(positions=points, faces=faces, normals=points.copy(), uvs=rng.uniform(size=(count, 2)))


@st.composite
def meshes(draw, broken=False):
    """A small mesh from one of five families; with ``broken`` some triangles are made degenerate."""
    kind = draw(st.sampled_from(["torus", "sphere", "plane", "hull", "strip"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    if kind == "torus":
        primitive, _ = generate.torus(draw(st.integers(3, 12)), draw(st.integers(3, 8)))
    elif kind == "sphere":
        primitive, _ = generate.uv_sphere(draw(st.integers(3, 12)), draw(st.integers(2, 8)))
    elif kind == "plane":
        matrix = rng.normal(size=(2, 2))
        assume(abs(np.linalg.det(matrix)) > 0.05 * np.abs(matrix).max() ** 2)
        primitive, _ = generate.plane(draw(st.integers(1, 6)), draw(st.integers(1, 6)), uv_matrix=matrix)
    elif kind == "hull":
        primitive = _hull(rng, draw(st.integers(8, 60)))
    else:
        primitive, _ = generate.mirrored_strip(draw(st.integers(1, 4)), symmetric=draw(st.booleans()))
    if broken:
        positions, uvs = primitive.positions.copy(), primitive.uvs.copy()
        faces = primitive.faces
        for _ in range(draw(st.integers(1, 4))):
            face = faces[rng.integers(len(faces))]
            how = draw(st.sampled_from(["zero_uv", "coincident", "collinear"]))
            if how == "zero_uv":
                uvs[face] = uvs[face[0]]
            elif how == "coincident":
                positions[face[1]] = positions[face[0]]
            else:
                positions[face[2]] = 0.5 * (positions[face[0]] + positions[face[1]])
        primitive = primitive.with_(positions=positions, uvs=uvs)
    return primitive


def _bake(primitive, method):
    with np.errstate(all="ignore"):
        return bake_tangents(primitive, TangentOptions(method=method))


def _corners(baked):
    return baked.tangents[baked.faces]  # (m, 3, 4): every method keeps triangle order


def _no_fallback(baked):
    # Fallback frames are built from world axes (N x least aligned axis): by design they do not
    # rotate with the mesh, so equivariance is only asked of meshes that need none.
    return baked.stats.fallback_vertices == 0 and baked.stats.mikktspace_repaired_corners == 0


def _assert_same_corners(a, b, atol=FLOAT_NOISE):
    np.testing.assert_allclose(a[..., :3], b[..., :3], atol=atol)
    np.testing.assert_array_equal(a[..., 3], b[..., 3])


methods = pytest.mark.parametrize("method", METHODS)


# --------------------------------------------------------------------------- properties


@st.composite
def rotations(draw):
    q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
    assume(np.linalg.norm(q) > 0.1)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@methods
@PROPERTY
@given(primitive=meshes(), rotation=rotations())
def test_rotating_the_mesh_rotates_the_tangents(method, primitive, rotation):
    base = _bake(primitive, method)
    assume(_no_fallback(base))
    turned = _bake(primitive.with_(positions=primitive.positions @ rotation.T, normals=primitive.normals @ rotation.T), method)
    expected = _corners(base).copy()
    expected[..., :3] = expected[..., :3] @ rotation.T
    _assert_same_corners(_corners(turned), expected, atol=1e-8)


@methods
@PROPERTY
@given(primitive=meshes(), seed=st.integers(0, 2**31 - 1))
def test_face_permutation_changes_nothing_any_method(method, primitive, seed):
    order = np.random.default_rng(seed).permutation(primitive.face_count)
    base = _corners(_bake(primitive, method))
    permuted = _corners(_bake(primitive.with_(faces=primitive.faces[order]), method))
    _assert_same_corners(permuted, base[order])


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
@PROPERTY
@given(primitive=meshes(), shift=st.integers(1, 2))
def test_corner_rotation_changes_nothing(method, primitive, shift):
    turn = np.roll(np.arange(3), -shift)  # corner k of the new face is corner k + shift of the old
    base = _corners(_bake(primitive, method))
    rotated = _corners(_bake(primitive.with_(faces=primitive.faces[:, turn]), method))
    _assert_same_corners(rotated, base[:, turn])


def test_seed_depends_on_corner_order_where_uvs_are_not_a_similarity():
    # The seed variant normalizes the two edges leaving corner 0, so which corner comes first
    # changes its answer wherever its normalization is wrong (anisotropic UVs, anchors section
    # 6); on a similarity UV map (the mirrored strip) it is exact and order-free.
    primitive, _ = generate.torus(12, 6)
    base = _corners(_bake(primitive, "seed"))
    rotated = _corners(_bake(primitive.with_(faces=primitive.faces[:, [1, 2, 0]]), "seed"))[:, [2, 0, 1]]
    assert angle_degrees(rotated.reshape(-1, 4)[:, :3], base.reshape(-1, 4)[:, :3]).max() > 5.0
    strip, _ = generate.mirrored_strip(3)
    base = _corners(_bake(strip, "seed"))
    rotated = _corners(_bake(strip.with_(faces=strip.faces[:, [1, 2, 0]]), "seed"))[:, [2, 0, 1]]
    _assert_same_corners(rotated, base)


@methods
@PROPERTY
@given(primitive=meshes(), offset=st.tuples(st.floats(-8, 8), st.floats(-8, 8)), log_scale=st.floats(-3, 3))
def test_translating_and_scaling_uvs_changes_nothing(method, primitive, offset, log_scale):
    base = _corners(_bake(primitive, method))
    moved = _corners(_bake(primitive.with_(uvs=primitive.uvs * 10.0**log_scale + np.array(offset)), method))
    # translation costs up to log2(8 / uv edge) bits of the UV differences: float noise, larger
    _assert_same_corners(moved, base, atol=1e-7)


@methods
@PROPERTY
@given(primitive=meshes(broken=True))
def test_output_contract_holds_on_broken_meshes(method, primitive):
    baked = _bake(primitive, method)
    checks = contract(baked.tangents, baked.normals, baked.faces)
    assert checks["valid"], checks
    # every vertex any triangle uses is present, triangle order kept
    assert baked.face_count == primitive.face_count
    np.testing.assert_array_equal(baked.positions[baked.faces], primitive.positions[primitive.faces])


# --------------------------------------------------------------------------- section 7 cases


def _flat(positions, faces, uvs, normal=(0.0, 0.0, 1.0)):
    positions = np.asarray(positions, dtype=np.float64)
    return Primitive(
        positions=positions,
        faces=np.asarray(faces, dtype=np.int64),
        normals=np.tile(np.asarray(normal, float), (len(positions), 1)),
        uvs=np.asarray(uvs, dtype=np.float64),
    )


QUAD = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]


@methods
def test_canonical_quad_every_method(method):
    # Case 1: uv = xy stored in glTF (v down the image = +y): T = +x, w = -1 for every method.
    baked = _bake(_flat(QUAD, [[0, 1, 2], [0, 2, 3]], [p[:2] for p in QUAD]), method)
    assert baked.tangents.tolist() == [[1.0, 0.0, 0.0, -1.0]] * 4


def test_cw_winding_w_rule_per_method():
    # Case 2: winding reversed against the normal. exact follows N (w unchanged, B = w N x T
    # still points to decreasing v); mikktspace follows the UV determinant alone, as the
    # reference does (anchors D1), so its w flips.
    uvs = [p[:2] for p in QUAD]
    ccw, cw = [[0, 1, 2], [0, 2, 3]], [[0, 2, 1], [0, 3, 2]]
    for method, flips in (("exact", False), ("seed", False), ("mikktspace", True)):
        a = _bake(_flat(QUAD, ccw, uvs), method).tangents
        b = _bake(_flat(QUAD, cw, uvs), method).tangents
        np.testing.assert_array_equal(a[:, :3], b[:, :3])
        assert (b[:, 3] == (-a[:, 3] if flips else a[:, 3])).all(), method


@methods
@pytest.mark.parametrize("symmetric", [False, True])
def test_mirrored_strip_every_method_matches_mikktspace_per_corner(method, symmetric):
    # Case 3: seams split, never a zero or NaN tangent, every corner on its own half's frame,
    # and the same per-corner result as mikktspace mode.
    primitive, truth = generate.mirrored_strip(4, symmetric=symmetric)
    baked = _bake(primitive, method)
    assert contract(baked.tangents, baked.normals, baked.faces)["valid"]
    assert baked.vertex_count == primitive.vertex_count + 2
    expected = np.concatenate([truth["face_dpdu"], truth["face_w"][:, None]], axis=1)
    _assert_same_corners(_corners(baked), np.repeat(expected[:, None, :], 3, axis=1), atol=1e-12)
    _assert_same_corners(_corners(baked), _corners(_bake(primitive, "mikktspace")), atol=1e-12)


@methods
def test_near_zero_det_neighbour_cannot_dominate(method):
    # Case 5 (anchors D4): one fan triangle's relative UV determinant falls 1e-4 .. 1e-8. Every
    # method averages unit directions, so the squashed triangle's say is its corner-angle share
    # whatever its |dP/du| (~1/det): the swing at the shared vertices stays below the 45 deg an
    # equal share of two perpendicular directions gives (a raw dP/du sum, Lengyel's, tends to
    # 90 deg), and for exact and mikktspace it converges (its direction has a limit) instead of
    # growing. seed jumps once, from 15 to 30 deg, where its fixed (1, 0, 0) frame takes over
    # (normalized determinant < 1e-6). exact drops the triangle below 1e-9 relative: swing 0.
    sweep = SWEEPS["uv-det-neighbour"]
    swings = []
    for s in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        case = sweep.case(s)
        baked = _bake(Primitive(positions=case.positions, faces=case.faces, normals=case.normals, uvs=case.uvs), method)
        keep = case.measured[case.faces].ravel()
        angle = angle_degrees(_corners(baked).reshape(-1, 4)[keep, :3], case.expected[case.faces].reshape(-1, 3)[keep])
        swings.append(angle.max())
    assert max(swings) < 45.0, swings
    if method == "mikktspace":
        assert max(swings) - min(swings) < 0.01, swings
    if method == "exact":
        # its weight falls with its UV conditioning (triangle.FULL_WEIGHT_RATIO): the pull fades
        assert max(swings) < 0.05, swings
        assert all(a > b for a, b in zip(swings, swings[1:]) if a > 1e-9), swings


@pytest.mark.parametrize("s", [1e-2, 1e-3, 1e-6, 1e-12])
def test_exact_near_degenerate_fan_triangle_moves_its_neighbours_at_most_5_degrees(s):
    case = SWEEPS["uv-det-neighbour"].case(s)
    baked = _bake(Primitive(positions=case.positions, faces=case.faces, normals=case.normals, uvs=case.uvs), "exact")
    keep = case.measured[case.faces].ravel()
    angle = angle_degrees(_corners(baked).reshape(-1, 4)[keep, :3], case.expected[case.faces].reshape(-1, 3)[keep])
    assert angle.max() <= 5.0


@methods
@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_uniform_scaling_changes_nothing_any_method(method, scale):
    # Case 6 for every method: UVs x scale and positions x 1/scale (the report's 1e-3 / 1e3).
    primitive, _ = generate.torus(12, 6)
    uvs = primitive.uvs.copy()
    uvs[primitive.faces[5]] = uvs[primitive.faces[5, 0]]  # one zero-UV triangle: a decision to keep
    primitive = primitive.with_(uvs=uvs)
    base = _bake(primitive, method)
    scaled = _bake(primitive.with_(uvs=uvs * scale, positions=primitive.positions / scale), method)
    _assert_same_corners(_corners(scaled), _corners(base))
    assert scaled.vertex_count == base.vertex_count


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
@pytest.mark.parametrize("matrix", [((2.0, 0.0), (0.0, 1.0)), ((1.0, 1.0), (0.0, 1.0)), ((0.3, -1.7), (2.2, 0.4))])
def test_affine_uv_planes_exact_for_exact_and_mikktspace(method, matrix):
    # Case 7 for mikktspace too (test_tangents covers exact and the seed error).
    primitive, truth = generate.plane(5, 4, uv_matrix=matrix)
    baked = _bake(primitive, method)
    angle = angle_degrees(baked.tangents[:, :3], truth["dpdu"][baked.source_vertex])
    assert angle.max() < 1e-9
    assert (baked.tangents[:, 3] == truth["w"][baked.source_vertex]).all()


def test_nonfinite_input_never_crashes_a_kernel():
    # Case 8: the kernels get NaN / inf directly (the CLI rejects NaN positions and UVs before;
    # ingest.prepare repairs bad normals). What each kernel does, pinned:
    # * NaN or inf in a position or UV: no exception, and the whole output is still valid (the
    #   affected triangles count as degenerate and inherit);
    # * NaN or inf in a normal: no exception; non-finite tangents appear, but only on the
    #   triangles that use that vertex (bake_tangents documents unit normals as a precondition).
    rows = nonfinite_table([Configuration(m) for m in METHODS])
    assert len(rows) == len(METHODS) * 6
    for row in rows:
        assert row["raised"] is None, row
        if row["attribute"] in ("positions", "uvs"):
            assert row["finite"] and row["unit"] and row["orthogonal"] and row["w_valid"], row
        else:
            assert row["nonfinite_corners"] > 0 and row["nonfinite_corners"] <= 18, row


@methods
def test_zero_and_scaled_normals_through_prepare(method):
    # Case 9: what the pipeline gives the kernels. N and 3N bake the same; a zero normal is
    # repaired by ingest.prepare to the smooth normal, never passed on.
    from tangentbake.bake.options import IngestOptions
    from tangentbake.ingest import prepare

    primitive, _ = generate.torus(12, 6)
    normals3 = primitive.normals * 3.0
    zero = primitive.normals.copy()
    zero[20] = 0.0
    base = _bake(prepare(primitive, IngestOptions()), method)
    tripled = _bake(prepare(primitive.with_(normals=normals3), IngestOptions()), method)
    _assert_same_corners(_corners(tripled), _corners(base), atol=1e-12)
    repaired = _bake(prepare(primitive.with_(normals=zero), IngestOptions()), method)
    assert repaired.stats.normals_repaired == 1
    assert contract(repaired.tangents, repaired.normals, repaired.faces)["valid"]


@methods
def test_signed_zero_changes_nothing(method):
    # Case 11: a strip mirrored about x = 0 whose seam vertices carry -0.0 in x and in u on one
    # side's copies: float == welds them (mikktspace), and index-based methods never look.
    primitive, _ = generate.mirrored_strip(2)
    base = _corners(_bake(primitive, method))
    positions, uvs = primitive.positions.copy(), primitive.uvs.copy()
    seam = positions[:, 0] == 0.0
    positions[seam, 0] = -0.0
    uvs[:, 1] = np.where(uvs[:, 1] == 0.0, -0.0, uvs[:, 1])
    signed = _corners(_bake(primitive.with_(positions=positions, uvs=uvs), method))
    np.testing.assert_array_equal(signed, base)


def test_obj_quads_are_split_along_the_shorter_uv_diagonal(tmp_path):
    # Case 12: the quad's UV diagonal 1-3 is the shorter one (0-2 is 4x longer in u).
    from tangentbake.ingest import load

    path = tmp_path / "quad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 0.2 0\nvt 4 1\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1 4/4/1\n")
    faces = load(path).primitives[0].faces
    diagonal = {tuple(sorted(set(faces[0]) & set(faces[1])))}
    assert diagonal == {(1, 3)}


@methods
def test_non_manifold_edge(method):
    # Case 13: three triangles on one edge (a fin). Valid output everywhere, and the fin's
    # corners on the shared edge get frames orthogonal to their own normals.
    positions = [[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]]
    faces = [[0, 1, 2], [1, 0, 3], [0, 1, 4]]
    uvs = [[0, 0], [1, 0], [0.5, 1], [0.5, -1], [0.5, 0.7]]
    normals = _unit(np.array([[0, -0.3, 1], [0, -0.3, 1], [0, 0, 1], [0, 0, 1], [0, -1, 0.2]], float))
    primitive = Primitive(positions=np.array(positions, float), faces=np.array(faces), normals=normals, uvs=np.array(uvs, float))
    baked = _bake(primitive, method)
    assert contract(baked.tangents, baked.normals, baked.faces)["valid"]


def _sweep_corners(name, value, method):
    case = SWEEPS[name].case(value)
    baked = _bake(Primitive(positions=case.positions, faces=case.faces, normals=case.normals, uvs=case.uvs), method)
    angle = angle_degrees(_corners(baked).reshape(-1, 4)[:, :3], case.expected[case.faces].reshape(-1, 3))
    return baked, angle


@pytest.mark.parametrize("delta", [1e-9, 1e-11, 1e-13])
def test_mikktspace_output_stays_orthogonal_as_n_turns_parallel_to_dpdu(delta):
    # Regression (normal-parallel sweep): the group sums were orthogonal to N only up to rounding
    # relative to their length, |T.N| = 1e-5 at 1e-11 rad; a final Gram-Schmidt fixed it.
    baked, angle = _sweep_corners("normal-parallel", delta, "mikktspace")
    assert contract(baked.tangents, baked.normals, baked.faces)["valid"]
    assert angle.max() < 1.0


@pytest.mark.parametrize("squash", [1e-12, 1e-14, 1e-16])
def test_mikktspace_keeps_its_digits_when_the_v_extent_is_tiny(squash):
    # Regression (uv-det sweep): computing on 1 - v cancelled the low digits of tiny v values and
    # passed 1 deg at relative determinant 3e-14; -v is exact (same orientation, same welds).
    baked, angle = _sweep_corners("uv-det", squash, "mikktspace")
    assert angle.max() < 1e-9
