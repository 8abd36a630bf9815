"""MikkTSpace-compatible tangents, whole-array.

Reproduces Morten Mikkelsen's reference (``mikktspace.c``, as described in the anchors report
section 1.2) for triangle meshes, with glTF's w convention: the reference is defined on v-up
texture coordinates, so it runs on (u, -v) (the same as (u, 1 - v): only UV differences and
equality enter) and its sign is the glTF w (DESIGN.md).

The reference walks triangles one by one; here every step is an array operation:

1. weld: corners with bitwise-equal position, normal and UV (after folding -0 into +0, as float
   ``==`` does) share one welded index;
2. a triangle with two exactly equal positions is *degenerate*; one whose UV determinant or
   tangent magnitudes are not above FLT_MIN "groups with anything" (contributes nothing and
   takes the orientation of the first group that reaches it);
3. adjacency: directed edges between welded indices matched with their reverse (non-manifold
   edges pair the k-th occurrence of (a, b) with the k-th occurrence of (b, a), in face order);
4. groups: corners around one welded vertex connected through adjacent triangles of the same
   orientation, found as connected components of a corner graph (scipy.sparse.csgraph) instead
   of the reference's recursive flood fill. "Group with anything" triangles get their orientation
   from the earliest-created adjacent group (the one with the smallest seed corner), iterated to
   a fixed point; the reference's visiting order inside chains of such triangles at mirror seams
   is not reproduced exactly (its own "only existing order dependency");
5. per group: sum over member corners of the triangle's unit tangent direction projected on the
   vertex normal's plane, weighted by the corner angle between the projected edges;
6. degenerate triangles copy the frame of the first good corner with the same welded index.

The reference's default 180 degree angular threshold only separates exactly opposite projected
tangents inside a group; that sub-grouping is not reproduced.

Where the reference emits something invalid glTF cannot carry: a zero tangent (the end corners of
collinear slivers, a normal parallel to the tangent), its never-assigned default frame (1, 0, 0)
with w = -1, or mixed w inside one triangle; we write a valid frame instead and report those
corners (``repaired``): the triangle takes the w of its valid corners (or their vertices'
majority), an invalid corner takes the frame of a valid corner with the same welded index and w
(else one of its own triangle), projected on its normal, else the deterministic fallback of
vertex.py.

Output is per corner, then re-indexed: corners of one input vertex that got bit-identical frames
share one output vertex; the first such frame keeps the input vertex's index and the others are
appended, so triangle order and, without splits, the vertex layout are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import dot as _dot
from .vertex import fallback_tangents

FLT_MIN = float(np.finfo(np.float32).tiny)


@dataclass(frozen=True)
class MikkResult:
    """Per-corner and re-indexed results.

    corner_tangents : (m, 3, 4) float64, the per-corner frames written (after repairs)
    reference_valid : (m, 3) bool, corners where the output equals the reference's algorithm
        (False where we repaired its invalid output)
    tangents : (k, 4), faces : (m, 3), vertex_map : (k,) the re-indexed result
    counts : dict of repaired corners by reason, degenerate / group-with-any triangles, splits
    """

    corner_tangents: np.ndarray
    reference_valid: np.ndarray
    tangents: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    counts: dict


_MIX = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9, 0xD6E8FEB86659FD93,
                 0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53, 0x94D049BB133111EB, 0xBF58476D1CE4E5B9], dtype=np.uint64)


def _row_classes(rows: np.ndarray):
    """(first, inverse) over bitwise-equal rows of a (k, c) 8-byte array, c <= 8.

    Hashing the rows to one uint64 and sorting that is about 5x faster than np.unique over
    (k, c) void rows; the classes are then verified against the rows, and the rare collision
    falls back to the exact row sort.
    """
    bits = np.ascontiguousarray(rows).view(np.uint64)
    digest = np.zeros(len(bits), dtype=np.uint64)
    for column in range(bits.shape[1]):
        digest ^= bits[:, column] * _MIX[column]
        digest ^= digest >> np.uint64(31)
    digest *= _MIX[0]
    digest ^= digest >> np.uint64(29)
    _, first, inverse = np.unique(digest, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    if not np.array_equal(bits, bits[first[inverse]]):
        void = bits.view(np.dtype((np.void, 8 * bits.shape[1])))[:, 0]
        _, first, inverse = np.unique(void, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
    return first, inverse


def _weld(positions, normals, uvs) -> np.ndarray:
    """Welded index per vertex: equal for vertices whose position, normal and UV compare equal."""
    data = np.concatenate([positions, normals, uvs], axis=1) + 0.0  # -0.0 + 0.0 == +0.0
    first, inverse = _row_classes(data)
    welded = first[inverse].astype(np.int64)  # the lowest vertex index of each class
    # NaN never compares equal: such vertices stay alone.
    finite = np.isfinite(data).all(axis=1)
    welded[~finite] = np.flatnonzero(~finite)
    return welded


def _adjacency(wv: np.ndarray, active: np.ndarray, n_keys: int) -> np.ndarray:
    """(m, 3) neighbour across edge k (corner k -> k+1), -1 where none; only active triangles.

    Directed edge (a, b) pairs with a reversed (b, a) of another triangle. One stable sort by
    (undirected edge, direction) puts each edge's forward copies, then its backward copies, in
    face order; the k-th forward pairs with the k-th backward (non-manifold edges included).
    """
    m = len(wv)
    neighbour = np.full((m, 3), -1, dtype=np.int64)
    faces = np.flatnonzero(active)
    if len(faces) == 0:
        return neighbour
    a = wv[faces].ravel()
    b = wv[faces][:, [1, 2, 0]].ravel()
    backward = a > b
    key = (np.minimum(a, b) * n_keys + np.maximum(a, b)) * 2 + backward
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    canonical = sorted_key >> 1
    starts_here = np.ones(len(order), dtype=bool)
    starts_here[1:] = canonical[1:] != canonical[:-1]
    group = np.cumsum(starts_here) - 1
    group_start = np.flatnonzero(starts_here)
    forward_count = np.bincount(group, weights=(sorted_key & 1) == 0, minlength=len(group_start)).astype(np.int64)
    group_size = np.diff(np.append(group_start, len(order)))
    rank = np.arange(len(order)) - group_start[group]
    is_forward = rank < forward_count[group]
    # partner of a forward entry of rank r: backward entry of rank r, and vice versa
    partner_rank = np.where(is_forward, forward_count[group] + rank, rank - forward_count[group])
    has_partner = np.where(is_forward, partner_rank < group_size[group], partner_rank < forward_count[group])
    partner = order[np.where(has_partner, group_start[group] + partner_rank, 0)]
    source = order[has_partner]
    partner = partner[has_partner]
    edge_face = np.repeat(faces, 3)
    edge_slot = np.tile(np.arange(3), len(faces))
    neighbour[edge_face[source], edge_slot[source]] = edge_face[partner]
    return neighbour


def _unit_if_nonzero(v: np.ndarray) -> np.ndarray:
    """The reference's ``if (VNotZero(v)) v = Normalize(v)``: tiny vectors stay as they are."""
    length = np.sqrt(_dot(v, v))
    return v / np.where(length > FLT_MIN, length, 1.0)[..., None]


def mikktspace_frames(positions, normals, uvs, faces) -> MikkResult:
    """MikkTSpace tangents for a triangle mesh (see the module notes).

    positions : (n, 3) float64; normals : (n, 3) float64 unit; uvs : (n, 2) float64 glTF
    convention; faces : (m, 3) int64.
    """
    from scipy import sparse
    from scipy.sparse import csgraph

    n = len(positions)
    m = len(faces)
    corners = 3 * m
    # The reference wants v up. -v instead of 1 - v: the same orientation (only UV differences
    # and equality matter), but exact, where 1 - v loses the low digits of small v values
    # (the uv-det sweep passed 1 deg at relative determinant 3e-14 with 1 - v).
    mikk_uv = np.stack([uvs[:, 0], -uvs[:, 1]], axis=1)
    welded_vertex = _weld(positions, normals, mikk_uv)
    wv = welded_vertex[faces]  # (m, 3)

    p = positions[faces]
    t = mikk_uv[faces]
    degenerate = (
        (p[:, 0] == p[:, 1]).all(axis=1) | (p[:, 0] == p[:, 2]).all(axis=1) | (p[:, 1] == p[:, 2]).all(axis=1)
    ) | ~np.isfinite(p).all(axis=(1, 2))
    good = ~degenerate

    d1 = p[:, 1] - p[:, 0]
    d2 = p[:, 2] - p[:, 0]
    t21 = t[:, 1] - t[:, 0]
    t31 = t[:, 2] - t[:, 0]
    det = t21[:, 0] * t31[:, 1] - t21[:, 1] * t31[:, 0]
    v_os = t31[:, 1, None] * d1 - t21[:, 1, None] * d2
    v_ot = -t31[:, 0, None] * d1 + t21[:, 0, None] * d2
    orient_preserving = det > 0.0
    sign = np.where(orient_preserving, 1.0, -1.0)
    area = np.abs(det)
    len_os = np.sqrt(_dot(v_os, v_os))
    len_ot = np.sqrt(_dot(v_ot, v_ot))
    nonzero_area = area > FLT_MIN
    with np.errstate(divide="ignore", invalid="ignore"):
        tangent_dir = np.where((len_os > FLT_MIN)[:, None], v_os * (sign / np.where(len_os > 0, len_os, 1.0))[:, None], v_os)
        mag_s = np.where(nonzero_area, len_os / np.where(nonzero_area, area, 1.0), 0.0)
        mag_t = np.where(nonzero_area, len_ot / np.where(nonzero_area, area, 1.0), 0.0)
    group_with_any = ~(nonzero_area & (mag_s > FLT_MIN) & (mag_t > FLT_MIN)) | ~np.isfinite(tangent_dir).all(axis=1)
    tangent_dir = np.where(np.isfinite(tangent_dir), tangent_dir, 0.0)

    neighbour = _adjacency(wv, good, n)

    # Corner links: corner (f, i) reaches the neighbours across the two edges that touch it,
    # edge i (i -> i+1) and edge i-1 (i-1 -> i), at the corner with the same welded vertex.
    f_idx = np.repeat(np.arange(m), 3)
    i_idx = np.tile(np.arange(3), m)
    link_from = []
    link_to = []
    for edge_of_corner in (i_idx, (i_idx + 2) % 3):
        g = neighbour[f_idx, edge_of_corner]
        has = g >= 0
        src = np.flatnonzero(has)
        gg = g[has]
        vertex = wv[f_idx[has], i_idx[has]]
        match = wv[gg] == vertex[:, None]
        j = np.argmax(match, axis=1)
        ok = match[np.arange(len(gg)), j]
        link_from.append(src[ok])
        link_to.append(3 * gg[ok] + j[ok])
    link_from = np.concatenate(link_from)
    link_to = np.concatenate(link_to)

    orientation = np.where(group_with_any, 0, np.where(orient_preserving, 1, -1)).astype(np.int8)
    orientation[degenerate] = 0
    seeds = ~group_with_any & good  # triangles whose corners can start a group
    corner_seed = np.repeat(seeds, 3)
    corner_index = np.arange(corners)
    group = np.full(corners, -1, dtype=np.int64)
    for _ in range(64):
        face_from = link_from // 3
        face_to = link_to // 3
        active = (orientation[face_from] != 0) & (orientation[face_from] == orientation[face_to])
        graph = sparse.coo_matrix((np.ones(int(active.sum()), dtype=np.int8), (link_from[active], link_to[active])), shape=(corners, corners))
        _, labels = csgraph.connected_components(graph, directed=False)
        # A component is a group only if one of its corners can seed; its creation order in the
        # reference is its smallest seeding corner.
        big = np.iinfo(np.int64).max
        seed_of = np.full(corners, big, dtype=np.int64)
        seeding = corner_index[corner_seed]
        seeded_labels, first = np.unique(labels[seeding], return_index=True)
        seed_of[seeded_labels] = seeding[first]  # corners ascend, so the first is the smallest
        corner_group_seed = seed_of[labels]
        in_group = (corner_group_seed != big) & (orientation[f_idx] != 0)
        group = np.where(in_group, corner_group_seed, -1)
        # Unoriented group-with-anything triangles adopt the orientation of the earliest group
        # that reaches any of their corners.
        pending = (orientation[face_from] == 0) & group_with_any[face_from] & good[face_from] & (group[link_to] >= 0)
        if not pending.any():
            break
        faces_pending = face_from[pending]
        seed_pending = group[link_to[pending]]
        order = np.lexsort((seed_pending, faces_pending))
        first = np.ones(len(order), dtype=bool)
        first[1:] = faces_pending[order][1:] != faces_pending[order][:-1]
        chosen = order[first]
        orientation[faces_pending[chosen]] = orientation[link_to[pending][chosen] // 3]

    # Evaluate each group: projected unit tangent directions weighted by projected corner angles.
    # Computed on the (m, 3) corner layout with a zero weight where a corner does not contribute:
    # cheaper than compressing to the contributing corners with fancy indexing.
    n_corner = normals[faces]  # (m, 3, 3)
    contributes = ((group >= 0) & ~group_with_any[f_idx] & good[f_idx]).reshape(m, 3)
    vos = np.broadcast_to(tangent_dir[:, None, :], (m, 3, 3))
    vos = _unit_if_nonzero(vos - n_corner * _dot(n_corner, vos)[..., None])
    v1 = p[:, [2, 0, 1]] - p  # to the previous corner
    v2 = p[:, [1, 2, 0]] - p  # to the next corner
    v1 = _unit_if_nonzero(v1 - n_corner * _dot(n_corner, v1)[..., None])
    v2 = _unit_if_nonzero(v2 - n_corner * _dot(n_corner, v2)[..., None])
    weight = np.where(contributes, np.arccos(np.clip(_dot(v1, v2), -1.0, 1.0)), 0.0).ravel()
    # Group labels are their seed corner's index, so they index a corners-long table directly.
    target = np.where(contributes.ravel(), group, 0)
    vos = vos.reshape(-1, 3)
    summed = np.zeros((corners, 3))
    for axis in range(3):
        summed[:, axis] = np.bincount(target, weights=weight * vos[:, axis], minlength=corners)
    summed = _unit_if_nonzero(summed)
    n_corner = n_corner.reshape(-1, 3)

    corner_t = np.zeros((corners, 3))
    corner_t[:, 0] = 1.0  # the reference's initial value, kept where no group reaches
    corner_w = np.full(corners, -1.0)
    assigned = group >= 0
    idx_assigned = np.flatnonzero(assigned)
    # groups without any contributing corner keep a zero sum, as in the reference
    corner_t[idx_assigned] = summed[group[idx_assigned]]
    corner_w[idx_assigned] = orientation[f_idx[idx_assigned]].astype(np.float64)

    # Degenerate epilogue: copy the first good corner with the same welded index.
    flat_wv = wv.ravel()
    good_corners = np.flatnonzero(np.repeat(good, 3))
    bad_corners = np.flatnonzero(np.repeat(degenerate, 3))
    copied = np.zeros(corners, dtype=bool)
    if len(bad_corners) and len(good_corners):
        keys, first = np.unique(flat_wv[good_corners], return_index=True)
        source_of = good_corners[first]
        pos = np.searchsorted(keys, flat_wv[bad_corners])
        hit = pos < len(keys)
        hit[hit] = keys[pos[hit]] == flat_wv[bad_corners][hit]
        dst = bad_corners[hit]
        src = source_of[pos[hit]]
        corner_t[dst] = corner_t[src]
        corner_w[dst] = corner_w[src]
        assigned_src = assigned[src]
        assigned[dst] = assigned_src
        copied[dst] = True

    # --- repairs: what glTF cannot carry ---
    length = np.sqrt(_dot(corner_t, corner_t))
    zero = length <= 1e-12
    default = ~assigned
    # orthogonal-to-N check catches default (1,0,0) frames parallel or oblique to N
    valid = ~zero & ~default & np.isfinite(corner_t).all(axis=1)

    w_tri = corner_w.reshape(m, 3)
    valid_tri = valid.reshape(m, 3)
    plus = (valid_tri & (w_tri > 0)).sum(axis=1)
    minus = (valid_tri & (w_tri < 0)).sum(axis=1)
    face_w = np.where(plus >= minus, 1.0, -1.0)
    none_valid = (plus + minus) == 0
    if none_valid.any():
        votes = np.bincount(flat_wv[valid], weights=corner_w[valid], minlength=n)
        score = votes[wv[none_valid]].sum(axis=1)
        fw = np.where(score < 0.0, -1.0, 1.0)
        # a triangle nobody votes on keeps the reference's own orientation where it has one
        own = np.where(orient_preserving[none_valid], 1.0, -1.0)
        fw = np.where(score == 0.0, np.where(nonzero_area[none_valid], own, 1.0), fw)
        face_w[none_valid] = fw
    corner_face_w = np.repeat(face_w, 3)
    mixed = corner_w != corner_face_w
    corner_w = corner_face_w.copy()
    # a valid corner whose w had to change keeps its direction (it came from a neighbour)
    needs = ~valid
    if needs.any():
        # same welded vertex, same w, valid: the first such corner
        key_valid = flat_wv[valid] * 2 + (corner_w[valid] > 0)
        keys, first = np.unique(key_valid, return_index=True)
        src_pool = np.flatnonzero(valid)[first]
        want = np.flatnonzero(needs)
        k = flat_wv[want] * 2 + (corner_w[want] > 0)
        pos = np.searchsorted(keys, k)
        hit = pos < len(keys)
        hit[hit] = keys[pos[hit]] == k[hit]
        replacement = np.zeros((len(want), 3))
        replacement[hit] = corner_t[src_pool[pos[hit]]]
        # else: a valid corner of the same triangle
        rest = ~hit
        if rest.any():
            tri = want[rest] // 3
            vt = valid_tri[tri]
            has = vt.any(axis=1)
            pick = 3 * tri + np.argmax(vt, axis=1)
            replacement[np.flatnonzero(rest)[has]] = corner_t[pick[has]]
            hit[np.flatnonzero(rest)[has]] = True
        nn = n_corner[want]
        projected = replacement - nn * np.einsum("ij,ij->i", nn, replacement)[:, None]
        plen = np.sqrt(np.einsum("ij,ij->i", projected, projected))
        ok = hit & (plen > 1e-6)
        out = fallback_tangents(nn)
        out[ok] = projected[ok] / plen[ok, None]
        corner_t[want] = out
    # One last Gram-Schmidt against N, then renormalize exactly: a group sum is orthogonal to N
    # only up to rounding relative to its length, which is large when N is within ~1e-11 rad of
    # dP/du (normal-parallel sweep: |T.N| reached 1e-5); this moves no corner by more than that.
    # In place, one component at a time: a (corners, 3) temporary costs more here (first-touch
    # page faults in the CLI process) than the projection itself. Every corner is unit and
    # orthogonal to its own normal up to rounding at this point, so nothing can collapse.
    along = _dot(n_corner, corner_t)
    for axis in range(3):
        corner_t[:, axis] -= n_corner[:, axis] * along
    corner_t /= np.sqrt(_dot(corner_t, corner_t))[:, None]
    repaired = ~valid | mixed
    corner_tangents = np.concatenate([corner_t, corner_w[:, None]], axis=1).reshape(m, 3, 4)

    tangents, out_faces, vertex_map = _reindex(faces, corner_tangents, normals)
    counts = {
        "degenerate_triangles": int(np.count_nonzero(degenerate)),
        "group_with_any_triangles": int(np.count_nonzero(group_with_any & good)),
        "repaired_zero_corners": int(np.count_nonzero(zero & assigned)),
        "repaired_default_corners": int(np.count_nonzero(default)),
        "repaired_mixed_w_corners": int(np.count_nonzero(mixed & valid)),
        "repaired_corners": int(np.count_nonzero(repaired)),
        "split_vertices": int(len(vertex_map) - n),
    }
    return MikkResult(
        corner_tangents=corner_tangents,
        reference_valid=(~repaired).reshape(m, 3),
        tangents=tangents,
        faces=out_faces,
        vertex_map=vertex_map,
        counts=counts,
    )


def _reindex(faces: np.ndarray, corner_tangents: np.ndarray, normals: np.ndarray):
    """Share output vertices between corners of one input vertex with bit-identical frames."""
    n = len(normals)
    flat = faces.ravel()
    frames = corner_tangents.reshape(-1, 4) + 0.0
    rows = np.concatenate([flat[:, None].view(np.float64), frames], axis=1)  # index bits as a column
    first, inverse = _row_classes(rows)
    class_vertex = flat[first]
    # Of the classes of one vertex, the one met first in corner order keeps the vertex's index;
    # the others are appended in the order they are first met.
    order = np.argsort(first, kind="stable")
    _, first_of_vertex = np.unique(class_vertex[order], return_index=True)
    is_primary = np.zeros(len(first), dtype=bool)
    is_primary[order[first_of_vertex]] = True
    out_index = np.where(is_primary, class_vertex, 0)
    extra = order[~is_primary[order]]
    out_index[extra] = n + np.arange(len(extra))
    new_faces = out_index[inverse].reshape(-1, 3)
    vertex_map = np.concatenate([np.arange(n, dtype=np.int64), class_vertex[extra]])
    tangents = np.zeros((len(vertex_map), 4))
    referenced = np.zeros(len(vertex_map), dtype=bool)
    referenced[new_faces.ravel()] = True
    tangents[new_faces.ravel()] = frames
    # vertices no triangle uses still need a valid frame in the file
    tangents[~referenced, :3] = fallback_tangents(normals[vertex_map[~referenced]])
    tangents[~referenced, 3] = 1.0
    return tangents, new_faces, vertex_map
