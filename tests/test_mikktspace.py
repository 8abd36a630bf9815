"""--method mikktspace against the MikkTSpace reference's stored outputs and its documented cases."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import angle_degrees
from mikk_cases import CASES, GROUPING, build
from mikk_reference import reference_corner_tangents

from tangentbake.arrays import unit
from tangentbake.bake.options import TangentOptions
from tangentbake.mesh import Primitive
from tangentbake.tangents import bake_tangents
from tangentbake.tangents.mikktspace import mikktspace_frames, weld

sys.path.insert(0, str(Path(__file__).resolve().parent / "tools"))
from make_mikk_goldens import GOLDEN, digest  # noqa: E402


def reference_edge_defect_corners(positions, normals, uvs, faces):
    """Corners at the ends of the edges the reference may fail to pair.

    The reference sorts edges by their lower welded index and then sub-sorts each run by the
    higher index, but its loop never sub-sorts the last run (tangent anchors report (docs/research/tangent-anchors.md) 1.2, known defects;
    mmikk/MikkTSpace issue #5), so it can miss the adjacency across those edges. We pair them;
    corners touching them are excluded from the comparison.
    """
    welded = weld.numpy(positions, normals, np.stack([uvs[:, 0], 1.0 - uvs[:, 1]], axis=1))[faces]
    representative = np.full(len(positions), np.iinfo(np.int64).max)
    np.minimum.at(representative, welded.ravel(), np.arange(welded.size))
    rep = representative[welded]
    low = np.minimum(rep, rep[:, [1, 2, 0]])
    f, k = np.nonzero(low == low.max())
    ends = np.union1d(welded[f, k], welded[f, (k + 1) % 3])
    return np.isin(welded, ends)


def _golden(name, positions, normals, uvs, faces):
    golden = np.load(GOLDEN / f"{name.replace(':', '_')}.npz")
    assert str(golden["digest"]) == digest(positions, normals, uvs, faces), "input changed: rerun make_mikk_goldens.py"
    return golden["corner_tangents"].astype(np.float64)


def _assert_same_groups(result, reference, outside):
    """The reference's w at every corner (its group's orientation, or its initial -1 where no
    group reached the corner), and every corner it assigns assigned here: a corner left
    unassigned here holds the reference's initial frame (1, 0, 0), -1 there. (The converse
    cannot be read off the reference's output: a real frame can be (1, 0, 0), -1 too.)"""
    np.testing.assert_array_equal(result.reference_w[outside], reference[..., 3][outside])
    initial = (reference[..., :3] == [1.0, 0.0, 0.0]).all(axis=-1) & (reference[..., 3] == -1.0)
    assert (result.reference_assigned | initial)[outside].all()


@pytest.mark.parametrize("name", CASES)
def test_agrees_with_the_reference(name):
    positions, normals, uvs, faces = build(name)
    reference = _golden(name, positions, normals, uvs, faces)
    # as the pipeline hands them over: unit normals to compute with, the given ones to weld on
    result = mikktspace_frames(positions, unit(normals), uvs, faces, weld_normals=normals)
    defect = reference_edge_defect_corners(positions, normals, uvs, faces)
    _assert_same_groups(result, reference, ~defect)
    compared = result.reference_valid & ~defect
    assert np.count_nonzero(~compared) <= max(0.05 * compared.size, 6)
    angle = angle_degrees(result.corner_tangents[compared][:, :3], reference[compared][:, :3])
    assert np.percentile(angle, 99) <= 0.01
    assert angle.max() <= 0.1
    np.testing.assert_array_equal(result.corner_tangents[compared][:, 3], reference[compared][:, 3])
    # The same output vertices: corners of one input vertex share a vertex exactly when the
    # reference gave them the same frame.
    rows = np.concatenate([faces.reshape(-1, 1).astype(np.float64), reference.reshape(-1, 4)], axis=1)
    reference_count = len(np.unique(rows, axis=0)) + (len(positions) - len(np.unique(faces)))
    if result.counts["repaired_corners"] == 0:
        assert len(result.vertex_map) == reference_count
    # Output contract everywhere, repaired corners included.
    t = result.tangents
    assert np.isfinite(t).all()
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-12)
    w = t[result.faces, 3]
    assert (w == w[:, :1]).all()


@pytest.mark.parametrize("name", GROUPING)
def test_orientation_groups_follow_the_reference_order(name):
    """Zero-UV-area triangles take the orientation of the first group that enters them, in the
    reference's order (groups created seed by seed, each filled before the next). Only groups
    and w are compared: the soup's normals are not its surfaces' (the reference's zero frames
    and its 180-degree sub-groups, which tangentbake does not reproduce, are common there)."""
    positions, normals, uvs, faces = build(name)
    reference = _golden(name, positions, normals, uvs, faces)
    result = mikktspace_frames(positions, unit(normals), uvs, faces, weld_normals=normals)
    outside = ~reference_edge_defect_corners(positions, normals, uvs, faces)
    _assert_same_groups(result, reference, outside)
    compared = result.reference_valid & outside
    assert compared.any() and (~result.reference_assigned).any()  # both kinds of corner are there
    np.testing.assert_array_equal(result.corner_tangents[..., 3][compared], reference[..., 3][compared])
    w = result.tangents[result.faces, 3]
    assert (w == w[:, :1]).all()


def test_seam_sliver_keeps_the_left_groups_w():
    """The sliver and the zero-UV-area triangle before it get w = -1, as the reference writes at
    every one of their corners; the right group, created after the left one filled the sliver's
    first corner, assigns none of the sliver's corners."""
    positions, normals, uvs, faces = build("seam_sliver")
    reference = _golden("seam_sliver", positions, normals, uvs, faces)
    np.testing.assert_array_equal(reference[..., 3], [[-1, -1, -1], [-1, -1, -1], [-1, -1, -1], [1, 1, 1]])
    result = mikktspace_frames(positions, normals, uvs, faces)
    np.testing.assert_array_equal(result.corner_tangents[..., 3], reference[..., 3])
    np.testing.assert_array_equal(result.reference_assigned, [[1, 1, 1], [1, 0, 1], [1, 0, 0], [1, 1, 1]])
    assigned = result.reference_assigned
    assert angle_degrees(result.corner_tangents[assigned][:, :3], reference[assigned][:, :3]).max() < 1e-4


def _tri(positions, faces, uvs, normal=(0.0, 0.0, 1.0)):
    positions = np.asarray(positions, dtype=np.float64)
    return (
        positions,
        np.tile(np.asarray(normal, float), (len(positions), 1)),
        np.asarray(uvs, float),
        np.asarray(faces, np.int64),
    )


def test_unit_triangle_identity_uv():
    # Reference: T = (1,0,0), w = +1 with v-up identity UVs, i.e. stored glTF v = 1 - y.
    result = mikktspace_frames(*_tri([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], [[0, 1], [1, 1], [0, 0]]))
    assert result.corner_tangents.reshape(-1, 4).tolist() == [[1.0, 0.0, 0.0, 1.0]] * 3


def test_two_triangle_fan_is_13_28_degrees():
    positions = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]]
    uvs = np.array([[0, 0], [1, 0], [0, 1], [-0.1, 0.5]])
    uvs[:, 1] = 1.0 - uvs[:, 1]
    result = mikktspace_frames(*_tri(positions, [[0, 1, 2], [0, 2, 3]], uvs))
    t = result.corner_tangents[0, 0]
    assert np.degrees(np.arctan2(t[1], t[0])) == pytest.approx(13.28, abs=0.005)


def test_fan_split_by_a_uv_seam_at_the_other_endpoint_stays_separate():
    # Anchors report D7: two triangles touching vertex 0 whose shared edge has different UVs at
    # its other end are not welded neighbours, so the corners at vertex 0 keep their own frames.
    positions = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0], [-1, 0, 0]]
    uvs = [[0, 0], [1, 0], [0, 1], [0, 10], [-1, 5]]
    result = mikktspace_frames(*_tri(positions, [[0, 1, 2], [0, 3, 4]], np.array(uvs, float)))
    a, b = result.corner_tangents[0, 0, :3], result.corner_tangents[1, 0, :3]
    np.testing.assert_allclose(a, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(b, np.array([1.0, 0.5, 0.0]) / np.sqrt(1.25), atol=1e-12)
    assert result.counts["split_vertices"] == 1


def test_signed_zero_welds():
    # Anchors report 7.11: -0.0 and +0.0 on a mirror plane weld like float ==.
    positions, normals, uvs, faces = _tri(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [-0.0, 0, 0], [0, -1, 0]],
        [[0, 1, 2], [3, 4, 1]],
        [[0, 0], [1, 0], [0, 1], [0, 0], [0, -1]],
    )
    welded = weld.numpy(positions, normals, uvs)
    assert welded[3] == welded[0]


def test_sliver_and_zero_uv_corners_are_repaired_and_counted():
    # A collinear sliver next to a good quad: the reference writes zero or default frames at
    # some of its corners; we write valid frames and count them.
    positions = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]]
    uvs = [[0, 1], [1, 1], [1, 0], [0, 0], [2, 1]]
    primitive = Primitive(
        *(np.asarray(a, float) for a in (positions,)),
        faces=np.array([[0, 1, 2], [0, 2, 3], [0, 4, 1]]),
        normals=np.tile([0.0, 0.0, 1.0], (5, 1)),
        uvs=np.asarray(uvs, float),
    )
    baked = bake_tangents(primitive, TangentOptions(method="mikktspace"))
    assert baked.stats.mikktspace_repaired_corners >= 1
    t = baked.tangents
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(t[:, :3], np.tile([1.0, 0, 0], (len(t), 1)), atol=1e-12)
    assert (t[:, 3] == 1.0).all()


def test_isolated_degenerate_triangle_never_gets_a_frame_parallel_to_n():
    # The reference leaves (1,0,0), w = -1 here, parallel to this normal.
    result = mikktspace_frames(*_tri([[0, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 1, 2]], [[0.5, 0.5]] * 3, normal=(1.0, 0.0, 0.0)))
    t = result.corner_tangents.reshape(-1, 4)
    np.testing.assert_allclose(t[:, :3] @ np.array([1.0, 0.0, 0.0]), 0.0, atol=1e-15)
    assert result.counts["repaired_default_corners"] == 3


def test_face_permutation_changes_nothing():
    positions, normals, uvs, faces = build("u_mirrored_sphere")
    base = mikktspace_frames(positions, normals, uvs, faces)
    order = np.random.default_rng(3).permutation(len(faces))
    permuted = mikktspace_frames(positions, normals, uvs, faces[order])
    np.testing.assert_allclose(permuted.corner_tangents, base.corner_tangents[order], atol=1e-12)


def _fan_with_near_equal_normals():
    """Four triangles around the origin whose centre vertex is stored twice, with the same
    position and UV and normals (0, 0, 1) and (0, 0, 0.99999994): equal once normalized,
    different as given. UVs bend, so every triangle has its own tangent direction."""
    xy = np.array([[0, 0], [0, 0], [1, -1], [1, 1], [-1, 1], [-1, -1]], dtype=np.float64)
    positions = np.concatenate([xy, np.zeros((6, 1))], axis=1)
    normals = np.tile([0.0, 0.0, 1.0], (6, 1))
    normals[1, 2] = float(np.nextafter(np.float32(1.0), np.float32(0.0)))
    uvs = np.stack([0.5 + 0.3 * xy[:, 0] + 0.1 * xy[:, 1] ** 2, 0.5 - 0.3 * xy[:, 1] + 0.12 * xy[:, 0] ** 2], axis=1)
    faces = np.array([[0, 2, 3], [0, 3, 4], [1, 4, 5], [1, 5, 2]], dtype=np.int64)
    return _f32_all(positions, normals, uvs) + (faces,)


def _f32_all(*arrays):
    return tuple(np.asarray(a, dtype=np.float32).astype(np.float64) for a in arrays)


def test_weld_uses_the_normals_as_given():
    """The reference welds on the values it is handed: the two centre copies stay apart (two
    groups, two frames), and so they do in a bake, which normalizes normals only after welding."""
    from tangentbake import ingest
    from tangentbake.bake.options import IngestOptions

    positions, normals, uvs, faces = _fan_with_near_equal_normals()
    reference = reference_corner_tangents(positions, normals, uvs, faces)
    prepared = ingest.prepare(Primitive(positions=positions, faces=faces, normals=normals, uvs=uvs), IngestOptions())
    np.testing.assert_array_equal(prepared.normals[1], [0.0, 0.0, 1.0])  # equal once normalized
    baked = bake_tangents(prepared, TangentOptions(method="mikktspace"))
    ours = baked.tangents[baked.faces]  # (m, 3, 4) per corner
    angle = angle_degrees(ours.reshape(-1, 4)[:, :3], reference.reshape(-1, 4)[:, :3])
    assert angle.max() <= 0.01
    # the two centre copies really differ in the reference (else this test could not fail)
    assert angle_degrees(reference[0, 0:1, :3], reference[2, 0:1, :3])[0] > 1.0
    # welding on the normalized values would merge them into one frame
    merged = mikktspace_frames(positions, prepared.normals, uvs, faces)
    assert angle_degrees(merged.corner_tangents[0, 0:1, :3], merged.corner_tangents[2, 0:1, :3])[0] < 1e-9
