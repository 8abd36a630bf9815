"""Vertex normals and normal repair: analytic cases first, then a brute-force reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tangentbake.ingest.normals import repair_normals, vertex_normals


def _cube():
    """Axis-aligned cube [-1, 1]^3, 8 shared vertices, 12 outward counter-clockwise triangles."""
    positions = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)], dtype=np.float64)
    index = {tuple(p): i for i, p in enumerate(positions)}
    faces = []
    for axis in range(3):
        for side in (-1.0, 1.0):
            u, v = [a for a in range(3) if a != axis]
            quad = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = [0.0, 0.0, 0.0]
                p[axis], p[u], p[v] = side, a, b
                quad.append(index[tuple(p)])
            faces += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
    faces = np.array(faces, dtype=np.int64)
    # Orient every triangle outwards.
    p = positions[faces]
    outward = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p.mean(axis=1)) > 0
    faces[~outward] = faces[~outward][:, ::-1]
    return positions, faces


def _grid(n=4):
    """Flat (n+1)^2 grid in the z = 0 plane, counter-clockwise seen from +Z."""
    xs, ys = np.meshgrid(np.arange(n + 1, dtype=np.float64), np.arange(n + 1, dtype=np.float64))
    positions = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    faces = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            faces += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return positions, np.array(faces, dtype=np.int64)


def _reference(positions, faces, crease):
    """Per-corner normals by the definition, with Python loops (small meshes only)."""
    fn, angle = [], []
    for f in faces:
        p = positions[f]
        c = np.cross(p[1] - p[0], p[2] - p[0])
        fn.append(c / np.linalg.norm(c))
        a = []
        for k in range(3):
            e1, e2 = p[(k + 1) % 3] - p[k], p[(k + 2) % 3] - p[k]
            a.append(math.acos(np.dot(e1, e2) / np.linalg.norm(e1) / np.linalg.norm(e2)))
        angle.append(a)
    out = np.zeros((len(faces), 3, 3))
    for fi, f in enumerate(faces):
        for k, v in enumerate(f):
            total = np.zeros(3)
            for gi, g in enumerate(faces):
                for kk, w in enumerate(g):
                    if w == v and (gi == fi or np.dot(fn[fi], fn[gi]) >= math.cos(math.radians(crease))):
                        total += angle[gi][kk] * fn[gi]
            out[fi, k] = total / np.linalg.norm(total)
    return out


def test_cube_crease_60_splits_into_24_axis_aligned_vertices():
    positions, faces = _cube()
    normals, new_faces, vertex_map = vertex_normals(positions, faces, 60.0)
    assert normals.shape == (24, 3) and normals.dtype == np.float64
    assert vertex_map.dtype == np.int64
    np.testing.assert_array_equal(vertex_map[:8], np.arange(8))
    # Each corner's normal is exactly its face's axis normal.
    p = positions[faces]
    face_normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) / 4.0
    np.testing.assert_array_equal(normals[new_faces], np.repeat(face_normal[:, None], 3, axis=1))
    np.testing.assert_array_equal(positions[vertex_map][new_faces], positions[faces])
    # Three copies of every corner of the cube.
    np.testing.assert_array_equal(np.bincount(vertex_map), np.full(8, 3))


def test_cube_crease_180_is_smooth_along_diagonals():
    positions, faces = _cube()
    normals, new_faces, vertex_map = vertex_normals(positions, faces, 180.0)
    np.testing.assert_array_equal(vertex_map, np.arange(8))
    np.testing.assert_array_equal(new_faces, faces)
    np.testing.assert_allclose(normals, positions / math.sqrt(3.0), rtol=0, atol=1e-15)


def test_flat_plane_is_exactly_plus_z_without_splits():
    positions, faces = _grid()
    for crease in (0.0, 60.0, 180.0):
        normals, new_faces, vertex_map = vertex_normals(positions, faces, crease)
        np.testing.assert_array_equal(normals, np.tile([0.0, 0.0, 1.0], (len(positions), 1)))
        np.testing.assert_array_equal(new_faces, faces)
        np.testing.assert_array_equal(vertex_map, np.arange(len(positions)))


def test_corner_angle_weighting_by_hand():
    # Vertex 0 is shared by a triangle in z = 0 with a 90° corner there and a triangle in x = 0
    # with a 45° corner there. Angle weighting gives π/2·(0,0,1) + π/4·(1,0,0), normalized
    # (1, 0, 2)/√5. Both areas are 1/2, so area or uniform weighting would give (1, 0, 1)/√2.
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    # Face 0 normal +Z; face 1 (0,0,0),(0,1,0),(0,1,1): normal +X, corner angle at 0 is 45°.
    normals, _, _ = vertex_normals(positions, faces, 180.0)
    np.testing.assert_allclose(normals[0], np.array([1.0, 0.0, 2.0]) / math.sqrt(5.0), rtol=0, atol=1e-15)
    # With a 60° crease the two faces (90° apart) keep their own normals at vertex 0 and 2.
    normals, new_faces, vertex_map = vertex_normals(positions, faces, 60.0)
    np.testing.assert_array_equal(normals[new_faces[0]], np.tile([0.0, 0.0, 1.0], (3, 1)))
    np.testing.assert_array_equal(normals[new_faces[1]], np.tile([1.0, 0.0, 0.0], (3, 1)))
    # Vertices 0 and 2 were split; face 0 uses them first, so it keeps the original indices.
    np.testing.assert_array_equal(new_faces[0], [0, 1, 2])
    np.testing.assert_array_equal(vertex_map, [0, 1, 2, 3, 4, 0, 2])
    np.testing.assert_array_equal(new_faces[1], [5, 6, 3])


def test_crease_is_per_corner_not_transitive():
    # A fan of three faces at vertex 0 tilted 0°, 40°, 80° about the x axis: with a 50° crease
    # the middle corner sees all three, the outer corners only themselves and the middle one.
    def tilted(deg):
        t = math.radians(deg)
        return [0.0, math.cos(t), math.sin(t)]

    # Three triangles on the shared edge 0-1, each tilted differently.
    positions = np.array([[0, 0, 0], [1, 0, 0]] + [tilted(d) for d in (0, 40, 80)], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]], dtype=np.int64)
    normals, new_faces, _ = vertex_normals(positions, faces, 50.0)
    expected = _reference(positions, faces, 50.0)
    np.testing.assert_allclose(normals[new_faces], expected, rtol=0, atol=1e-14)
    assert len({tuple(normals[new_faces[i, 0]]) for i in range(3)}) == 3


@pytest.mark.parametrize("crease", [0.0, 30.0, 60.0, 100.0, 179.0])
def test_matches_bruteforce_reference_on_a_random_closed_mesh(crease):
    import trimesh

    rng = np.random.default_rng(7)
    # A radially perturbed icosphere: creases at many random angles.

    sphere = trimesh.creation.icosphere(subdivisions=1)
    positions = np.asarray(sphere.vertices) * rng.uniform(0.6, 1.4, size=(len(sphere.vertices), 1))
    faces = np.asarray(sphere.faces, dtype=np.int64)
    normals, new_faces, vertex_map = vertex_normals(positions, faces, crease)
    np.testing.assert_allclose(normals[new_faces], _reference(positions, faces, crease), rtol=0, atol=1e-13)
    np.testing.assert_array_equal(positions[vertex_map][new_faces], positions[faces])
    np.testing.assert_array_equal(vertex_map[: len(positions)], np.arange(len(positions)))
    # Output vertices are exactly the distinct (vertex, normal) pairs: no needless split.
    pairs = {(int(vertex_map[i]), tuple(normals[i])) for i in range(len(normals))}
    assert len(pairs) == len(normals)


def test_degenerate_faces_and_isolated_vertices_get_deterministic_normals():
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [5, 5, 5], [7, 7, 7], [8, 8, 8]], dtype=np.float64)
    # Face 1 is collinear (zero area) and touches vertex 3 only through itself; face 2 repeats
    # a vertex. Vertex 4 is used by no face.
    faces = np.array([[0, 1, 2], [0, 1, 3], [5, 5, 6]], dtype=np.int64)
    for crease in (60.0, 180.0):
        normals, new_faces, vertex_map = vertex_normals(positions, faces, crease)
        assert np.isfinite(normals).all()
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(normals[:3], np.tile([0.0, 0.0, 1.0], (3, 1)))
        # Only-degenerate and unreferenced vertices fall back to +Z.
        np.testing.assert_array_equal(normals[3:], np.tile([0.0, 0.0, 1.0], (len(normals) - 3, 1)))
        # A degenerate corner does not split its vertex.
        assert len(normals) == len(positions)
        np.testing.assert_array_equal(new_faces, faces)


def test_inputs_are_not_mutated_and_scaling_changes_nothing():
    positions, faces = _cube()
    p0, f0 = positions.copy(), faces.copy()
    a = vertex_normals(positions, faces, 60.0)
    np.testing.assert_array_equal(positions, p0)
    np.testing.assert_array_equal(faces, f0)
    b = vertex_normals(positions * 1e-6, faces, 60.0)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_repair_counts_and_replaces_only_bad_normals():
    positions, faces = _cube()
    supplied = positions * 3.0  # not unit, but usable
    supplied[1] = 0.0
    supplied[4] = [np.nan, 0.0, 1.0]
    supplied[6] = [np.inf, 0.0, 0.0]
    supplied[7] = [1e-300, 0.0, 0.0]  # tiny but finite and non-zero: usable
    before = supplied.copy()
    repaired, count = repair_normals(supplied, positions, faces)
    assert count == 3
    np.testing.assert_array_equal(supplied, before)
    expected = positions / math.sqrt(3.0)
    expected[7] = [1.0, 0.0, 0.0]
    np.testing.assert_allclose(repaired, expected, rtol=0, atol=1e-15)


def test_repair_of_good_normals_counts_zero():
    positions, faces = _grid(2)
    repaired, count = repair_normals(np.tile([0.0, 0.0, 2.0], (len(positions), 1)), positions, faces)
    assert count == 0
    np.testing.assert_array_equal(repaired, np.tile([0.0, 0.0, 1.0], (len(positions), 1)))


def test_large_mesh_splits_every_vertex_at_a_tiny_crease():
    # (its speed is measured in tests/bench, never asserted here)
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=6)  # 81,920 triangles
    positions, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64)
    normals, new_faces, vertex_map = vertex_normals(positions, faces, 1e-3)  # every vertex splits
    assert len(normals) == 3 * len(faces)
    assert sorted(new_faces.ravel().tolist()) == list(range(3 * len(faces)))
    np.testing.assert_array_equal(vertex_map[new_faces], faces)
