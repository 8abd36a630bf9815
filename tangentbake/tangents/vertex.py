"""Per-vertex tangent frames from per-triangle frames.

Order of work, all whole-array:

1. Every triangle gets one handedness w. Good triangles have theirs from the UV determinant;
   degenerate ones take the majority of their good neighbours (so w is constant per triangle and
   a zero-area triangle never forces a split).
2. Vertices used by triangles of both handednesses (mirrored-UV seams) are split: the original
   vertex keeps its index and serves the w = +1 triangles, a copy appended after all original
   vertices serves the w = -1 ones. Vertices and triangle order are otherwise kept, so an output
   without seams has exactly the input's vertex layout.
3. Each corner contributes the triangle's unit tangent direction times its weight (corner angle
   by default). Unit directions, not dP/du itself: a triangle with a nearly collapsed UV has a
   huge |dP/du| and would dominate the sum (docs/research/tangent-anchors.md, D4); with unit
   directions its say is bounded by its corner angle.
4. The sum is orthogonalized against N (Gram-Schmidt) and normalized.
5. A vertex with no usable contribution (only degenerate triangles, or contributions that cancel)
   inherits from neighbouring vertices across mesh edges, breadth-first, projected onto its own
   normal plane; a vertex that no good frame reaches gets a deterministic fallback frame
   orthogonal to N: N x (the world axis least aligned with N).

The scatter-add of corners into vertices is one np.bincount per component (see arrays.py). The
sum is projected once per vertex (the order docs/conventions.md gives), not corner by corner
before summing as MikkTSpace does: four times faster, and closer to shipped tangents where the
two differ (docs/accuracy.md, "Sum, then project"). Matching a MikkTSpace baker is the
mikktspace method's job.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import kernels
from ..arrays import cross, dot, parallel_map
from . import native
from .triangle import TriangleFrames, corner_angles, triangle_areas

CANCEL_EPSILON = 1e-6  # |sum| below this fraction of the summed weights counts as cancelled
MAX_INHERIT_STEPS = 64


@dataclass(frozen=True)
class VertexFrames:
    """Per-vertex result, in the output (possibly split) vertex layout.

    tangents : (k, 4) float64, xyz unit and orthogonal to the normal, w = +1 or -1
    faces : (m, 3) int64, the input faces re-indexed to output vertices, same order
    vertex_map : (k,) int64, input vertex of each output vertex (identity on the first n)
    split_vertices : vertices that got a copy for the opposite handedness
    inherited_vertices : vertices whose frame came from neighbours (no usable triangle of their own)
    fallback_vertices : referenced vertices that got the deterministic fallback frame
    """

    tangents: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    split_vertices: int
    inherited_vertices: int
    fallback_vertices: int


def _project_unit(vectors: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gram-Schmidt rows of vectors against unit normals, then normalize; returns (unit, length)."""
    projected = vectors - normals * dot(vectors, normals)[:, None]
    length = np.sqrt(dot(projected, projected))
    unit = projected / np.where(length > 0.0, length, 1.0)[:, None]
    return unit, length


def fallback_tangents(normals: np.ndarray) -> np.ndarray:
    """Deterministic unit tangents orthogonal to unit normals: N x (least aligned world axis)."""
    axis = np.zeros_like(normals)
    axis[np.arange(len(normals)), np.argmin(np.abs(normals), axis=1)] = 1.0
    tangent = cross(normals, axis)
    # The axis least aligned with a unit N is at least 54.7 deg away from it, so |N x axis| >= 0.577.
    length = np.sqrt(dot(tangent, tangent))
    return tangent / np.where(length > 0.0, length, 1.0)[:, None]


def _triangle_handedness(frames: TriangleFrames, faces: np.ndarray, n: int) -> np.ndarray:
    """One w per triangle: its own where good, the vote of its vertices' good triangles otherwise
    (frames.handedness itself where every triangle is good: the caller only reads it)."""
    good = ~frames.degenerate
    if good.all():
        return frames.handedness
    w = frames.handedness.copy()
    votes = np.bincount(faces[good].ravel(), weights=np.repeat(w[good], 3), minlength=n)
    bad = ~good
    score = votes[faces[bad]].sum(axis=1)
    w[bad] = np.where(score < 0.0, -1.0, 1.0)
    return w


def _split_by_handedness(faces: np.ndarray, w: np.ndarray, n: int):
    """Give vertices used with both handednesses one copy for the w = -1 triangles."""
    if (w > 0).all() or (w < 0).all():
        return faces, np.arange(n, dtype=np.int64), 0  # one handedness: nothing to split
    corner_w = np.repeat(w, 3)
    flat = faces.ravel()
    positive = np.bincount(flat[corner_w > 0], minlength=n) > 0
    negative = np.bincount(flat[corner_w < 0], minlength=n) > 0
    both = np.flatnonzero(positive & negative)
    if len(both) == 0:
        return faces, np.arange(n, dtype=np.int64), 0
    copy_of = np.full(n, -1, dtype=np.int64)
    copy_of[both] = n + np.arange(len(both), dtype=np.int64)
    moved = (corner_w < 0) & (copy_of[flat] >= 0)
    new_flat = flat.copy()
    new_flat[moved] = copy_of[flat[moved]]
    vertex_map = np.concatenate([np.arange(n, dtype=np.int64), both])
    return new_flat.reshape(-1, 3), vertex_map, len(both)


@kernels.twin(native.accumulate_and_project)
def accumulate_and_project(faces, tangent, corner_weight, degenerate, normals, cancel_epsilon):
    """Per-vertex unit tangents: the weighted corner sum, orthogonalized against N and normalized
    (numpy version; native.accumulate_and_project is its twin).

    faces (m, 3) into k = len(normals) vertices; tangent (m, 3) unit directions; corner_weight
    (m, 3); degenerate (m,) bool (those triangles add nothing). Returns (tangents (k, 4) with
    w = 1, valid (k,) bool: a positive summed weight and a projected length above cancel_epsilon
    times it).
    """
    k = len(normals)
    flat = faces.ravel()
    if degenerate.any():
        corner_weight = np.where(degenerate[:, None], 0.0, corner_weight)

    def accumulate(axis):
        # One scatter-add per component; np.bincount releases the GIL, so they run in threads.
        values = corner_weight if axis == 3 else tangent[:, axis, None] * corner_weight
        return np.bincount(flat, weights=values.ravel(), minlength=k)

    columns = parallel_map(accumulate, range(4), workers=2 if len(flat) > 3 * (1 << 16) else 1)
    unit, length = _project_unit(np.stack(columns[:3], axis=1), normals)
    total_weight = columns[3]
    tangents = np.ones((k, 4), dtype=np.float64)
    tangents[:, :3] = unit
    return tangents, (total_weight > 0.0) & (length > cancel_epsilon * total_weight)


def _inherit(tangent: np.ndarray, valid: np.ndarray, normals: np.ndarray, faces: np.ndarray, referenced: np.ndarray):
    """Fill invalid referenced vertices from valid neighbours across edges; returns count filled."""
    todo = referenced & ~valid
    if not todo.any() or not valid.any():
        return 0
    from scipy import sparse  # lazy: only meshes with degenerate regions pay for the import

    k = len(tangent)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    adjacency = sparse.csr_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(k, k))
    filled = 0
    for _ in range(MAX_INHERIT_STEPS):
        source = np.where(valid[:, None], tangent, 0.0)
        gathered = adjacency @ source
        candidates = np.flatnonzero(todo)
        unit, length = _project_unit(gathered[candidates], normals[candidates])
        weight = (adjacency @ valid.astype(np.float64))[candidates]
        ok = length > CANCEL_EPSILON * np.maximum(weight, 1.0)
        if not ok.any():
            break
        chosen = candidates[ok]
        tangent[chosen] = unit[ok]
        valid[chosen] = True
        todo[chosen] = False
        filled += len(chosen)
        if not todo.any():
            break
    return filled


def vertex_frames(positions, normals, faces, frames: TriangleFrames, weight: str = "angle") -> VertexFrames:
    """Accumulate per-triangle frames into per-vertex glTF tangents (see the module notes).

    positions : (n, 3) float64
    normals : (n, 3) float64, unit
    faces : (m, 3) int64
    frames : per-triangle frames of these faces
    weight : "angle", "area" or "uniform"
    """
    n = len(positions)
    w = _triangle_handedness(frames, faces, n)
    out_faces, vertex_map, split = _split_by_handedness(faces, w, n)
    k = len(vertex_map)
    out_normals = normals if k == n else normals[vertex_map]  # no split: the same vertices

    if weight == "angle":
        corner_weight = frames.corner_angle if frames.corner_angle is not None else corner_angles(positions, faces)
    elif weight == "area":
        area = frames.area if frames.area is not None else triangle_areas(positions, faces)
        corner_weight = np.repeat(area[:, None], 3, axis=1)
    elif weight == "uniform":
        corner_weight = np.ones(faces.shape, dtype=np.float64)
    else:
        raise ValueError(f"vertex_frames: unknown weight {weight!r}")
    if frames.conditioning is not None:
        # triangles whose UV map is ill-conditioned count for less (triangle.FULL_WEIGHT_RATIO)
        corner_weight = corner_weight * frames.conditioning[:, None]

    # Sum the weighted unit directions, then orthogonalize once per vertex (docs/conventions.md: accumulate,
    # Gram-Schmidt, normalize). A triangle whose tangent is parallel to a vertex normal adds
    # only along N there, which the projection removes.
    tangents, valid = accumulate_and_project(
        out_faces, frames.tangent, corner_weight, frames.degenerate, out_normals, CANCEL_EPSILON
    )
    tangent = tangents[:, :3]  # filled in place below where invalid
    flat = out_faces.ravel()
    inherited = fallback = 0
    if not valid.all():
        referenced = np.bincount(flat, minlength=k) > 0
        inherited = _inherit(tangent, valid, out_normals, out_faces, referenced)
        missing = ~valid
        tangent[missing] = fallback_tangents(out_normals[missing])
        fallback = int(np.count_nonzero(missing & referenced))

    if not (w > 0).all():
        handedness = tangents[:, 3]
        for column in range(3):  # a vertex's triangles all have its w (vertices were split by w)
            handedness[out_faces[:, column]] = w
    return VertexFrames(
        tangents=tangents,
        faces=out_faces,
        vertex_map=vertex_map,
        split_vertices=int(split),
        inherited_vertices=int(inherited),
        fallback_vertices=fallback,
    )
