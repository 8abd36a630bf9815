"""Vertex normals: angle-weighted, with crease splitting, and repair of supplied normals.

Design notes (alternatives and why this one):

- Weighting. Each face adds its unit normal times its corner angle at the vertex (Thürmer &
  Wüthrich 1998). Area weighting lets long thin triangles dominate and uniform weighting depends
  on how a face is triangulated; the corner angle does neither, and MikkTSpace and Blender both
  weight by angle. The angle is ``atan2(|e1 × e2|, e1 · e2)``, which stays accurate for angles
  near 0 and π where ``arccos`` of a normalized dot product loses all digits.
- Scatter-add goes through :func:`tangentbake.arrays.scatter_add` only (one ``np.bincount`` per component; about
  as fast as ``np.add.at`` on numpy 2 and smaller than one bincount over 3·m entries).
- Creases. A corner's normal sums the incident faces at its vertex whose face normal is within
  the crease angle of *this corner's* face normal. The test is not transitive, so it is done per
  pair of corners at a vertex (sorted by vertex, pairs generated in chunks of at most
  ``_PAIR_CHUNK`` so memory stays bounded; the cost is the sum of squared vertex valences, about
  36 pairs per corner on a typical closed mesh). Clustering the fan into connected smooth
  groups (as Blender's "auto smooth" does along edges) was not chosen because it needs the edge
  topology and gives order-dependent results on non-manifold fans.
- Splitting. Corners at one vertex that include the same set of faces add the same values in
  the same order, so their sums are bit-identical and exact comparison groups them without a
  tolerance. The group that holds the vertex's first corner (in face order) keeps the vertex's
  index; the others are appended, ordered by source vertex and then first use.
- Fallbacks, all deterministic: a degenerate (zero-area) face contributes nothing and its
  corners take the normal of the first usable corner at the same vertex; a corner or vertex
  whose sum cancels to zero takes the normal of its (first usable) face; a vertex with no usable
  face at all (only degenerate faces, or unreferenced) gets +Z.
"""

from __future__ import annotations

import numpy as np

from .. import fpmath
from ..arrays import dot as _dot
from ..arrays import scatter_add as _scatter_add
from ..mesh import triangle_arrays

# Upper bound on corner pairs held in memory at once by the crease pass (~100 MB of temporaries).
_PAIR_CHUNK = 2_000_000

# A face is degenerate when |e1 × e2| is this small relative to |e1|·|e2| (sine of its corner
# angle): scale-invariant, so uniform scaling never changes the decision.
_DEGENERATE_SINE = 1e-12

_FALLBACK = np.array([0.0, 0.0, 1.0])


def _face_geometry(positions: np.ndarray, faces: np.ndarray):
    """Unit face normals (m, 3), usable mask (m,) and corner angles (m, 3).

    Works on one contiguous (m,) array per coordinate: on 1M faces this is about 4x faster
    than (m, 3) gathers and ``np.cross``, which stride across rows.
    """
    coords = [np.ascontiguousarray(positions[:, c]) for c in range(3)]
    corners = [np.ascontiguousarray(faces[:, k]) for k in range(3)]
    # e01, e02, e12 as lists of three (m,) components.
    p = [[coords[c][corners[k]] for c in range(3)] for k in range(3)]
    e01 = [p[1][c] - p[0][c] for c in range(3)]
    e02 = [p[2][c] - p[0][c] for c in range(3)]
    e12 = [p[2][c] - p[1][c] for c in range(3)]
    del p
    cross = np.stack(
        [
            e01[1] * e02[2] - e01[2] * e02[1],
            e01[2] * e02[0] - e01[0] * e02[2],
            e01[0] * e02[1] - e01[1] * e02[0],
        ],
        axis=1,
    )
    double_area = np.sqrt(_dot(cross, cross))

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    l01 = np.sqrt(dot(e01, e01))
    l02 = np.sqrt(dot(e02, e02))
    usable = (double_area > _DEGENERATE_SINE * l01 * l02) & np.isfinite(double_area)
    face_normals = np.zeros_like(cross)
    face_normals[usable] = cross[usable] / double_area[usable, None]
    # |cross| is twice the area whichever corner the two edges start from, so one norm serves
    # all three angles; only the dot products differ.
    angles = np.zeros((len(faces), 3), dtype=np.float64)
    angles[:, 0] = fpmath.atan2(double_area, dot(e01, e02))
    angles[:, 1] = fpmath.atan2(double_area, -dot(e01, e12))
    angles[:, 2] = fpmath.atan2(double_area, dot(e02, e12))
    angles[~usable] = 0.0
    return face_normals, usable, angles


def _normalize_rows(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit rows and a mask of rows that could not be normalized (zero or non-finite)."""
    length2 = _dot(vectors, vectors)
    # Most rows are near unit: one division. Rows whose squared length under- or overflows
    # take the careful path (divide by the largest component first).
    easy = (length2 > 1e-200) & (length2 < 1e200)
    out = vectors / np.sqrt(np.where(easy, length2, 1.0))[:, None]
    bad = np.zeros(len(vectors), dtype=bool)
    hard = np.flatnonzero(~easy)
    if len(hard):
        rows = vectors[hard]
        scale = np.max(np.abs(rows), axis=1)
        unusable = ~(np.isfinite(scale) & (scale > 0.0))
        scaled = rows / np.where(unusable, 1.0, scale)[:, None]
        length = np.sqrt(_dot(scaled, scaled))
        length[unusable] = 1.0
        fixed = scaled / length[:, None]
        fixed[unusable] = 0.0
        out[hard] = fixed
        bad[hard] = unusable
    return out, bad


def _smooth_parts(positions: np.ndarray, faces: np.ndarray):
    """Face geometry plus the unnormalized smooth sum at every vertex."""
    face_normals, usable, angles = _face_geometry(positions, faces)
    corner_vertex = faces.reshape(-1)
    weighted = np.repeat(face_normals, 3, axis=0)
    weighted *= angles.reshape(-1, 1)
    sums = _scatter_add(corner_vertex, weighted, len(positions))
    return face_normals, usable, weighted, sums


def _smooth(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit angle-weighted smooth normals (n, 3), one per input vertex, fallbacks applied."""
    face_normals, usable, _, sums = _smooth_parts(positions, faces)
    normals, bad = _normalize_rows(sums)
    if bad.any():
        _fallback_vertices(normals, bad, faces, face_normals, usable)
    return normals


def _fallback_vertices(normals, bad, faces, face_normals, usable):
    """In place: ``bad`` vertices take their first usable face's normal (face order), else +Z."""
    m = len(faces)
    corner_vertex = faces.reshape(-1)
    corner_face = np.repeat(np.arange(m, dtype=np.int64), 3)
    take = usable[corner_face] & bad[corner_vertex]
    first = np.full(len(normals), m, dtype=np.int64)
    np.minimum.at(first, corner_vertex[take], corner_face[take])
    fix = bad & (first < m)
    normals[fix] = face_normals[first[fix]]
    normals[bad & ~fix] = _FALLBACK


def _pair_sums(s_normal, s_weighted, s_usable, corner_start, corner_degree, cos_crease):
    """Per sorted corner, the sum of weighted normals of the corners at its vertex within the crease.

    Pairs are generated per chunk of whole corners so at most about ``_PAIR_CHUNK`` are alive.
    """
    count_all = len(s_normal)
    sums = np.zeros((count_all, 3), dtype=np.float64)
    cumulative = np.cumsum(corner_degree)
    begin = 0
    while begin < count_all:
        # At least one corner per chunk, so a huge fan still progresses.
        limit = (cumulative[begin - 1] if begin else 0) + _PAIR_CHUNK
        end = max(begin + 1, int(np.searchsorted(cumulative, limit, side="right")))
        count = corner_degree[begin:end]
        local = np.repeat(np.arange(begin, end, dtype=np.int64), count)
        # Offset of each pair inside its corner's run: 0 .. degree-1.
        run_start = np.repeat(np.cumsum(count) - count, count)
        other = corner_start[local] + (np.arange(len(local), dtype=np.int64) - run_start)
        dots = _dot(s_normal[local], s_normal[other])
        # A corner always includes its own face, even where rounding puts dot(n, n) below cos(0).
        keep = ((dots >= cos_crease) | (other == local)) & s_usable[other]
        # bincount adds pairs in order, so corners with the same face set get identical bits.
        sums[begin:end] = _scatter_add(local[keep] - begin, s_weighted[other[keep]], end - begin)
        begin = end
    return sums


def vertex_normals(positions, faces, crease_degrees: float = 60.0):
    """Angle-weighted vertex normals, splitting vertices along creases.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int, counter-clockwise about the front face
    crease_degrees : faces whose normals differ by more than this do not smooth into each
        other's corners; 180 or more smooths everything and never splits.

    Returns
    -------
    normals : (k, 3) float64, unit length, finite
    faces : (m, 3) int64, same triangle order, indices into the k output vertices
    vertex_map : (k,) int64, source vertex of each output vertex; ``vertex_map[:n]`` is
        ``arange(n)`` (every input vertex keeps its index, split copies are appended)
    """
    positions, faces = triangle_arrays(positions, faces, "normals")
    n = len(positions)
    m = len(faces)
    identity = np.arange(n, dtype=np.int64)
    if crease_degrees >= 180.0 or m == 0:
        return _smooth(positions, faces), faces.copy(), identity

    # 1. the smooth normals, and the vertices where some pair of faces may exceed the crease
    face_normals, usable, weighted, vertex_sums = _smooth_parts(positions, faces)
    normals, complex_vertex = _smooth_or_complex(faces, face_normals, usable, vertex_sums, crease_degrees)
    out_faces = faces.copy()
    corner_vertex = faces.reshape(-1)
    complex_corners = np.flatnonzero(complex_vertex[corner_vertex])
    if len(complex_corners) == 0:
        return normals, out_faces, identity
    # 2. per corner of those vertices, the sum of the faces within the crease of its own
    order, s_vertex, c_normals = _crease_corner_normals(
        complex_corners, corner_vertex, face_normals, weighted, np.repeat(usable, 3), crease_degrees
    )
    # 3. one output vertex per (vertex, distinct normal)
    return _split_by_normal(normals, out_faces, order, s_vertex, c_normals)


def _smooth_or_complex(faces, face_normals, usable, vertex_sums, crease_degrees):
    """(smooth unit normals (n, 3), complex (n,) bool): the vertices whose fan may hold a pair of
    faces beyond the crease; vertices without a usable face get their fallback normal here."""
    n = len(vertex_sums)
    normals, bad = _normalize_rows(vertex_sums)
    corner_vertex = faces.reshape(-1)
    corner_usable = np.repeat(usable, 3)
    # Fast path: if every face normal at a vertex lies within crease/2 of the smooth normal,
    # every pair lies within the crease (triangle inequality on the sphere), so all corners
    # there get the plain smooth sum and the vertex is not split. On smooth or mildly curved
    # meshes this is nearly every vertex; only the others pay for pairwise comparisons.
    half = float(fpmath.cos(fpmath.radians(float(crease_degrees)) / 2.0))
    corner_dot = _dot(np.repeat(face_normals, 3, axis=0), normals[corner_vertex])
    failing = corner_usable & (corner_dot < half)
    complex_vertex = bad | (np.bincount(corner_vertex[failing], minlength=n) > 0)
    # Vertices without any usable face are handled by the fallback, never split.
    has_usable = np.bincount(corner_vertex[corner_usable], minlength=n) > 0
    complex_vertex &= has_usable
    _fallback_vertices(normals, bad & ~has_usable, faces, face_normals, usable)
    return normals, complex_vertex


def _crease_corner_normals(complex_corners, corner_vertex, face_normals, weighted, corner_usable, crease_degrees):
    """(order, vertex, normal): the complex corners sorted by vertex (stable: by face within a
    vertex), and each one's unit normal from the faces at its vertex within the crease of its
    own face."""
    order = complex_corners[np.argsort(corner_vertex[complex_corners], kind="stable")]
    s_vertex = corner_vertex[order]
    s_normal = face_normals[order // 3]
    s_weighted = weighted[order]
    s_usable = corner_usable[order]
    count = len(order)
    starts_mask = np.ones(count, dtype=bool)
    starts_mask[1:] = s_vertex[1:] != s_vertex[:-1]
    group_starts = np.flatnonzero(starts_mask)
    group_of = np.cumsum(starts_mask) - 1
    corner_start = group_starts[group_of]
    corner_degree = np.diff(np.append(group_starts, count))[group_of]

    c_normals, c_bad = _normalize_rows(
        _pair_sums(
            s_normal, s_weighted, s_usable, corner_start, corner_degree, float(fpmath.cos(fpmath.radians(float(crease_degrees))))
        )
    )
    # A usable corner whose sum cancelled takes its own face normal.
    own = c_bad & s_usable
    c_normals[own] = s_normal[own]
    # Degenerate corners take the first usable corner of their vertex (no extra split for them);
    # every complex vertex has one.
    usable_index = np.where(s_usable, np.arange(count), count)
    first_usable = np.minimum.reduceat(usable_index, group_starts)[group_of]
    c_normals[~s_usable] = c_normals[first_usable[~s_usable]]
    return order, s_vertex, c_normals


def _split_by_normal(normals, out_faces, order, s_vertex, c_normals):
    """(normals (k, 3), faces, vertex_map): one output vertex per (vertex, distinct corner
    normal); per vertex the class used first keeps the vertex index, the rest are appended.
    ``out_faces`` is re-indexed in place."""
    n = len(normals)
    count = len(order)
    # Exact comparison is intended: equal face sets add the same values in the same order.
    key_order = np.lexsort((c_normals[:, 2], c_normals[:, 1], c_normals[:, 0], s_vertex))
    k_vertex = s_vertex[key_order]
    k_normal = c_normals[key_order]
    new_class = np.ones(count, dtype=bool)
    new_class[1:] = (k_vertex[1:] != k_vertex[:-1]) | np.any(k_normal[1:] != k_normal[:-1], axis=1)
    class_of_sorted = np.cumsum(new_class) - 1
    class_starts = np.flatnonzero(new_class)
    class_vertex = k_vertex[class_starts]
    class_normal = k_normal[class_starts]
    corner_id = order[key_order]  # original corner index (3 * face + k)
    class_first_corner = np.minimum.reduceat(corner_id, class_starts)

    by_use = np.lexsort((class_first_corner, class_vertex))
    primary = np.ones(len(by_use), dtype=bool)
    primary[1:] = class_vertex[by_use][1:] != class_vertex[by_use][:-1]
    class_index = np.zeros(len(class_starts), dtype=np.int64)
    class_index[by_use[primary]] = class_vertex[by_use[primary]]
    extras = by_use[~primary]
    class_index[extras] = n + np.arange(len(extras), dtype=np.int64)

    out_normals = np.zeros((n + len(extras), 3), dtype=np.float64)
    out_normals[:n] = normals
    out_normals[class_index] = class_normal
    vertex_map = np.concatenate([np.arange(n, dtype=np.int64), class_vertex[extras]])
    out_faces.reshape(-1)[corner_id] = class_index[class_of_sorted]
    return out_normals, out_faces, vertex_map


def repair_normals(normals, positions, faces):
    """Normalize supplied normals, replacing unusable ones by the computed smooth normal.

    Parameters
    ----------
    normals : (n, 3) float
    positions : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    normals : (n, 3) float64, unit length (a new array; the input is not modified)
    repaired_count : int, how many were zero-length, NaN or infinite and were replaced by the
        angle-weighted smooth normal (crease 180) at that vertex
    """
    positions, faces = triangle_arrays(positions, faces, "normals")
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != positions.shape:
        raise ValueError(f"normals must be {positions.shape}, got {normals.shape}")
    with np.errstate(invalid="ignore", over="ignore"):
        out, bad = _normalize_rows(normals)
    count = int(bad.sum())
    if count:
        out[bad] = _smooth(positions, faces)[bad]
    return out, count
