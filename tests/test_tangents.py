"""The tangent stage against analytic truth, degenerate input and real assets with tangents."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import FIXTURES, angle_degrees, project_unit

from tangentbake.bake.options import TangentOptions
from tangentbake.bench import generate
from tangentbake.gltf.reader import read_gltf
from tangentbake.mesh import Primitive
from tangentbake.tangents import bake_tangents, triangle_frames
from tangentbake.tangents.triangle import FULL_WEIGHT_RATIO
from tangentbake.tangents.vertex import fallback_tangents

EXACT = TangentOptions(method="exact")  # these tests are about the edge/UV-determinant method

Z = (0.0, 0.0, 1.0)


def _flat(positions, faces, uvs, normal=Z):
    positions = np.asarray(positions, dtype=np.float64)
    normals = np.tile(np.asarray(normal, dtype=np.float64), (len(positions), 1))
    return Primitive(
        positions=positions, faces=np.asarray(faces, dtype=np.int64), normals=normals, uvs=np.asarray(uvs, dtype=np.float64)
    )


def _check_contract(baked: Primitive):
    t = baked.tangents
    assert np.isfinite(t).all()
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-12)
    assert set(np.unique(t[:, 3])) <= {-1.0, 1.0}
    w = t[baked.faces, 3]
    assert (w == w[:, :1]).all(), "w must be constant per triangle"
    np.testing.assert_allclose(np.einsum("ij,ij->i", t[:, :3], baked.normals), 0.0, atol=1e-12)


QUAD = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
QUAD_FACES = [[0, 1, 2], [0, 2, 3]]


def test_plane_uv_equals_xy_gives_plus_x_and_gltf_w():
    # Stored glTF v = y: v grows along +y, so "up" in the image (decreasing v) is -y.
    # B = w * cross(N, T) = w * (+y) must point to -y: w = -1.
    baked = bake_tangents(_flat(QUAD, QUAD_FACES, [p[:2] for p in QUAD]), EXACT)
    assert baked.tangents.tolist() == [[1.0, 0.0, 0.0, -1.0]] * 4
    # The image-up layout (v = 1 - y, as a v-up tool exports to glTF) gives w = +1.
    baked = bake_tangents(_flat(QUAD, QUAD_FACES, [[p[0], 1.0 - p[1]] for p in QUAD]), EXACT)
    assert baked.tangents.tolist() == [[1.0, 0.0, 0.0, 1.0]] * 4


def test_w_follows_the_normal_not_only_the_determinant():
    # Winding reversed relative to the normal: the glTF rule uses N, so w stays the same
    # while the UV determinant's sign alone (MikkTSpace) would flip.
    flipped = bake_tangents(_flat(QUAD, [[0, 2, 1], [0, 3, 2]], [p[:2] for p in QUAD]), EXACT)
    assert flipped.tangents.tolist() == [[1.0, 0.0, 0.0, -1.0]] * 4
    # And a normal pointing the other way flips w (B = w N x T must still point to -y).
    down = bake_tangents(_flat(QUAD, QUAD_FACES, [p[:2] for p in QUAD], normal=(0, 0, -1)), EXACT)
    assert down.tangents.tolist() == [[1.0, 0.0, 0.0, 1.0]] * 4


def _accuracy(primitive, truth, options=EXACT):
    baked = bake_tangents(primitive, options)
    keep = ~truth["undefined"][baked.source_vertex]
    expected = project_unit(truth["dpdu"][baked.source_vertex], baked.normals)
    error = angle_degrees(baked.tangents[keep, :3], expected[keep])
    np.testing.assert_array_equal(baked.tangents[keep, 3], truth["w"][baked.source_vertex][keep])
    return error.mean(), error.max()


@pytest.mark.parametrize(
    "make, sizes",
    [
        (generate.uv_sphere, [(16, 8), (32, 16), (64, 32), (128, 64)]),
        (generate.torus, [(16, 8), (32, 16), (64, 32), (128, 64)]),
    ],
)
def test_error_to_analytic_tangent_falls_with_resolution(make, sizes):
    errors = [_accuracy(*make(*size)) for size in sizes]
    means = [e[0] for e in errors]
    maxima = [e[1] for e in errors]
    # Second order in the mean (about 4x per doubling), first order at the worst vertex (2x);
    # the numbers are recorded in docs/accuracy.md.
    assert all(a / b > 3.0 for a, b in zip(means, means[1:])), means
    assert all(a / b > 1.8 for a, b in zip(maxima, maxima[1:])), maxima
    assert means[-1] < 0.015 and maxima[-1] < 1.5


def test_seed_variant_does_not_converge_on_the_torus():
    # Its normalized edges bias every oblique triangle of a non-square UV grid.
    means = [_accuracy(*generate.torus(*size), TangentOptions(method="seed"))[0] for size in [(16, 8), (64, 32)]]
    assert min(means) > 10.0


@pytest.mark.parametrize("matrix", [((2.0, 0.0), (0.0, 1.0)), ((1.0, 1.0), (0.0, 1.0)), ((0.3, -1.7), (2.2, 0.4))])
def test_affine_uv_planes_are_exact(matrix):
    # Any affine UV map on a plane has one constant dP/du: every method but seed must hit it.
    mean, maximum = _accuracy(*generate.plane(6, 5, uv_matrix=matrix))
    assert maximum < 1e-9


@pytest.mark.parametrize("symmetric", [False, True])
def test_mirrored_strip_splits_seam_and_is_right_on_both_sides(symmetric):
    primitive, truth = generate.mirrored_strip(4, symmetric=symmetric)
    baked = bake_tangents(primitive, EXACT)
    _check_contract(baked)
    seam = np.flatnonzero(truth["undefined"])
    assert baked.stats.split_vertices == len(seam) == 2
    assert baked.vertex_count == primitive.vertex_count + 2
    # Every corner carries its own half's tangent exactly: +x, w=+1 left; -x, w=-1 right.
    corners = baked.tangents[baked.faces]  # (m, 3, 4)
    expected = np.concatenate([truth["face_dpdu"], truth["face_w"][:, None]], axis=1)
    np.testing.assert_allclose(corners, np.repeat(expected[:, None, :], 3, axis=1), atol=1e-12)
    # The seam copies are the originals' positions with the opposite frame.
    np.testing.assert_array_equal(baked.source_vertex[-2:], seam)
    assert baked.stats.fallback_vertices == 0


def test_zero_uv_area_coincident_and_sliver_triangles():
    positions = [
        [0, 0, 0],
        [1, 0, 0],
        [1, 1, 0],
        [0, 1, 0],  # good quad
        [2, 0, 0],
        [2, 1, 0],  # zero-UV-area triangle 1-4-5
        [0.5, 0.5, 0],
        [0.5, 0.5, 0],  # coincident pair
        [3, 0, 0],
    ]  # sliver 4-8 collinear with 1
    uvs = [[0, 0], [1, 0], [1, 1], [0, 1], [1, 0], [1, 0], [0.5, 0.5], [0.5, 0.6], [3, 0]]
    faces = [[0, 1, 2], [0, 2, 3], [1, 4, 5], [6, 7, 2], [1, 4, 8]]
    primitive = _flat(positions, faces, uvs)
    frames = triangle_frames(primitive.positions, primitive.uvs, primitive.normals, primitive.faces)
    assert frames.degenerate.tolist() == [False, False, True, True, True]
    assert frames.uv_degenerate.tolist() == [False, False, True, False, True]
    assert frames.position_degenerate.tolist() == [False, False, False, True, True]
    baked = bake_tangents(primitive, EXACT)
    _check_contract(baked)
    assert baked.stats.degenerate_triangles == 3
    # Vertices touched only by degenerate triangles inherit the neighbours' frame (+x, w=-1):
    # nothing falls back, nothing is split.
    assert baked.stats.fallback_vertices == 0 and baked.stats.split_vertices == 0
    assert baked.stats.inherited_vertices == 5
    np.testing.assert_allclose(baked.tangents, np.tile([1.0, 0, 0, -1.0], (9, 1)), atol=1e-12)


def test_isolated_degenerate_triangle_gets_deterministic_fallback_orthogonal_to_n():
    normal = np.array([1.0, 0.0, 0.0])  # (1,0,0) would be parallel to N: must not be used
    primitive = _flat([[0, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 1, 2]], [[0.5, 0.5]] * 3, normal=normal)
    baked = bake_tangents(primitive, EXACT)
    _check_contract(baked)
    assert baked.stats.fallback_vertices == 3
    np.testing.assert_array_equal(baked.tangents[:, :3], fallback_tangents(baked.normals))
    assert abs(baked.tangents[0, :3] @ normal) == 0.0


def test_normal_parallel_to_dpdu_falls_back_cleanly():
    # The triangle's dP/du is +x; the vertex normals are +x too, so dP/du projects to zero.
    primitive = _flat(QUAD, QUAD_FACES, [p[:2] for p in QUAD], normal=(1, 0, 0))
    baked = bake_tangents(primitive, EXACT)
    _check_contract(baked)
    assert baked.stats.fallback_vertices == 4


def test_seed_variant_reproduces_the_tutorial_error_and_exact_does_not():
    # Anchors report section 6: p = (0,0,0), (1,1,0), (0,1,0) with u = 2x, v = y.
    primitive = _flat([[0, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2]], [[0, 0], [2, 1], [0, 1]])
    seed = bake_tangents(primitive, TangentOptions(method="seed")).tangents[0, :3]
    exact = bake_tangents(primitive, TangentOptions(method="exact")).tangents[0, :3]
    assert np.degrees(np.arctan2(seed[1], seed[0])) == pytest.approx(20.18, abs=0.005)
    assert exact.tolist() == [1.0, 0.0, 0.0]


def test_seed_fallback_frame_for_degenerate_uvs():
    primitive = _flat(QUAD, QUAD_FACES, [[0.5, 0.5]] * 4)
    frames = triangle_frames(primitive.positions, primitive.uvs, primitive.normals, primitive.faces, "seed")
    assert frames.tangent.tolist() == [[1.0, 0.0, 0.0]] * 2
    assert frames.bitangent.tolist() == [[0.0, 0.0, 1.0]] * 2


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1e3, 1e6])
def test_uniform_scaling_changes_nothing(scale):
    primitive, _ = generate.torus(12, 6)
    base = bake_tangents(primitive, EXACT)
    scaled_positions = bake_tangents(primitive.with_(positions=primitive.positions * scale), EXACT)
    scaled_uvs = bake_tangents(primitive.with_(uvs=primitive.uvs * scale), EXACT)
    for other in (scaled_positions, scaled_uvs):
        np.testing.assert_allclose(other.tangents, base.tangents, atol=1e-9)
        assert other.stats == base.stats


@pytest.mark.parametrize("weight", ["angle", "area", "uniform"])
def test_two_triangle_fan_averages_unit_directions(weight):
    # Anchors report D3: triangles with dP/du = (1,0,0) and (10,5,0) sharing an edge, both with
    # a 90 degree corner and area 1/2 at the shared vertex. Unit directions give MikkTSpace's
    # 13.28 degrees; summing raw dP/du (Lengyel, DirectXMesh) gives 24.44.
    positions = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]]
    uvs = [[0, 0], [1, 0], [0, 1], [-0.1, 0.5]]
    primitive = _flat(positions, [[0, 1, 2], [0, 2, 3]], uvs)
    frames = triangle_frames(primitive.positions, primitive.uvs, primitive.normals, primitive.faces)
    np.testing.assert_allclose(frames.tangent, [[1, 0, 0], np.array([10, 5, 0]) / np.sqrt(125)], atol=1e-15)
    # The second triangle's UV map is squashed about 10:1 (singular-value ratio q = 0.080, below
    # FULL_WEIGHT_RATIO = 0.1), so its weight is scaled by q / 0.1; with full weight both would
    # give MikkTSpace's 13.28 degrees.
    q = [_singular_value_ratio(primitive, f) for f in range(2)]
    assert q[0] == pytest.approx(1.0) and q[1] == pytest.approx(0.0799, abs=1e-4)
    np.testing.assert_allclose(frames.conditioning, [1.0, q[1] / FULL_WEIGHT_RATIO], rtol=1e-12)
    baked = bake_tangents(primitive, TangentOptions(method="exact", weight=weight))
    angle = np.degrees(np.arctan2(baked.tangents[0, 1], baked.tangents[0, 0]))
    expected = frames.tangent[0] + frames.conditioning[1] * frames.tangent[1]  # equal angle/area shares
    assert angle == pytest.approx(np.degrees(np.arctan2(expected[1], expected[0])), abs=1e-9)
    assert round(angle, 2) == 11.77


def _singular_value_ratio(primitive, f):
    """smaller / larger singular value of triangle f's UV-to-3D map, by SVD."""
    p = primitive.positions[primitive.faces[f]]
    t = primitive.uvs[primitive.faces[f]]
    e = np.stack([p[1] - p[0], p[2] - p[0]], axis=1)  # (3, 2)
    d = np.stack([t[1] - t[0], t[2] - t[0]], axis=1)  # (2, 2)
    s = np.linalg.svd(e @ np.linalg.inv(d), compute_uv=False)
    return s[1] / s[0]


@pytest.mark.parametrize("path", ["AnisotropyRotationTest/AnisotropyRotationTest.glb", "Avocado/Avocado.gltf"])
def test_recomputed_tangents_agree_with_supplied_ones(path):
    asset = read_gltf(FIXTURES / path)
    checked = 0
    for primitive in asset.primitives:
        if primitive.tangents is None:
            continue
        normals = primitive.normals / np.linalg.norm(primitive.normals, axis=1, keepdims=True)
        baked = bake_tangents(primitive.with_(normals=normals), EXACT)
        supplied = primitive.tangents[baked.source_vertex]
        cos = np.einsum(
            "ij,ij->i", baked.tangents[:, :3], supplied[:, :3] / np.linalg.norm(supplied[:, :3], axis=1, keepdims=True)
        )
        agree = (baked.tangents[:, 3] == np.sign(supplied[:, 3])) & (cos > 0.99)
        assert agree.mean() >= 0.99, (primitive.name, agree.mean())
        checked += 1
    assert checked >= 1


def test_cube_supplied_w_disagrees_with_the_uv_handedness():
    # The shared README documents it: Cube's w is the opposite of the glTF rule on all 36 corners.
    primitive = read_gltf(FIXTURES / "Cube" / "Cube.gltf").primitives[0]
    baked = bake_tangents(primitive, EXACT)
    assert (baked.tangents[:, 3] == -primitive.tangents[baked.source_vertex, 3]).all()


def test_inputs_are_not_mutated():
    primitive, _ = generate.mirrored_strip(2)
    copies = {k: getattr(primitive, k).copy() for k in ("positions", "faces", "normals", "uvs")}
    bake_tangents(primitive, EXACT)
    for key, value in copies.items():
        np.testing.assert_array_equal(getattr(primitive, key), value)


def test_on_threads_keeps_item_order_raises_the_first_error_and_runs_without_threads(monkeypatch):
    import threading

    from tangentbake.arrays import on_threads

    seen = set()

    def square(x):
        seen.add(threading.get_ident())
        return x * x

    assert on_threads(square, range(50), workers=3) == [x * x for x in range(50)]
    # two workers: the calling thread and one more, each holding one of the first two items at once
    meet = threading.Barrier(2, timeout=30)
    seen.clear()
    assert on_threads(lambda x: (x < 2 and meet.wait(), square(x))[1], range(6), workers=2) == [x * x for x in range(6)]
    assert threading.get_ident() in seen and len(seen) == 2
    assert on_threads(square, [], workers=4) == [] and on_threads(square, [7], workers=4) == [49]

    def fail(x):
        if x in (3, 9):
            raise ValueError(f"item {x}")
        return x

    with pytest.raises(ValueError, match="item 3"):
        on_threads(fail, range(12), workers=2)

    def refuse(self):
        raise RuntimeError("can't start new thread")

    monkeypatch.setattr(threading.Thread, "start", refuse)
    assert on_threads(square, range(10), workers=4) == [x * x for x in range(10)]
