"""MikkTSpace-compatible tangents, whole-array.

Reproduces Morten Mikkelsen's reference (``mikktspace.c``, as described in the tangent anchors report (docs/research/tangent-anchors.md)
section 1.2) for triangle meshes, with glTF's w convention: the reference is defined on v-up
texture coordinates, so it runs on (u, -v) (the same as (u, 1 - v): only UV differences and
equality enter) and its sign is the glTF w (docs/conventions.md).

The reference walks triangles one by one; here every step is an array operation:

1. weld: corners with bitwise-equal position, normal and UV (after folding -0 into +0, as float
   ``==`` does) share one welded index; the normals compared are the file's own, before
   tangentbake normalizes them (``Primitive.weld_normals``), as the reference sees them;
2. a triangle with two exactly equal positions is *degenerate*; one whose UV determinant or
   tangent magnitudes are not above FLT_MIN "groups with anything" (contributes nothing and
   takes the orientation of the first group that reaches it);
3. adjacency: directed edges between welded indices matched with their reverse (non-manifold
   edges pair the k-th occurrence of (a, b) with the k-th occurrence of (b, a), in face order);
4. groups: corners around one welded vertex connected through adjacent triangles of the same
   orientation, found as connected components of a corner graph (a compiled union-find, or
   scipy.sparse.csgraph where the extension is not built) instead of the reference's recursive
   flood fill. A "group with anything" triangle takes the orientation of the first group that
   enters it, in the reference's order: groups are created in the order of their seed corner and
   each is filled completely before the next exists. Triangles only one orientation can reach
   are settled on the small graph of their links; those both can reach (zero-UV-area slivers on
   mirror seams) in that order, one group after the other (``_first_come``), so the same corners
   are assigned, with the same w, as in the reference (its "only existing order dependency");
5. per group: sum over member corners of the triangle's unit tangent direction projected on the
   vertex normal's plane, weighted by the corner angle between the projected edges;
6. degenerate triangles copy the frame of the first good corner with the same welded index.

Where no triangle groups with anything (the usual mesh), every group lies in the fan of one
welded vertex (its corners) and depends on that fan alone: steps 3 to 5 then run fan by fan
(``fan_frames``: compiled, on ranges of fans in threads, with the result of the same steps over
the whole mesh), and where no corner needs a repair or a split either, each vertex takes its
group's frame directly (``_unsplit``).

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

from .. import fpmath, kernels
from ..arrays import classes, finite_rows
from ..arrays import dot as _dot
from . import native
from .vertex import fallback_tangents

FLT_MIN = float(np.finfo(np.float32).tiny)
VANISHED = 1e-12  # a group's sum shorter than this after its Gram-Schmidt step is zero (a repaired corner)


@dataclass(frozen=True)
class MikkResult:
    """Per-corner and re-indexed results.

    reference_valid : (m, 3) bool, corners where the output equals the reference's algorithm
        (False where we repaired its invalid output)
    reference_assigned : (m, 3) bool, corners the reference gives a group's frame (False where it
        keeps its initial (1, 0, 0), -1: no group reached the corner)
    reference_w : (m, 3) int8, the w the reference writes at each corner (its group's
        orientation, -1 where unassigned), before one w per triangle is chosen
    tangents : (k, 4), faces : (m, 3), vertex_map : (k,) the re-indexed result
    counts : dict of repaired corners by reason, degenerate / group-with-any triangles, splits
    """

    reference_valid: np.ndarray
    reference_assigned: np.ndarray
    reference_w: np.ndarray
    tangents: np.ndarray
    faces: np.ndarray
    vertex_map: np.ndarray
    counts: dict

    @property
    def corner_tangents(self) -> np.ndarray:
        """(m, 3, 4) float64, the per-corner frames written (after repairs): each corner's output
        vertex's frame, since corners share an output vertex only where their frames are equal."""
        return self.tangents[self.faces]


_MIX = np.array(
    [
        0x9E3779B97F4A7C15,
        0xC2B2AE3D27D4EB4F,
        0x165667B19E3779F9,
        0xD6E8FEB86659FD93,
        0xFF51AFD7ED558CCD,
        0xC4CEB9FE1A85EC53,
        0x94D049BB133111EB,
        0xBF58476D1CE4E5B9,
    ],
    dtype=np.uint64,
)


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
    first, inverse = classes(digest)
    if not np.array_equal(bits, bits[first[inverse]]):
        void = bits.view(np.dtype((np.void, 8 * bits.shape[1])))[:, 0]
        _, first, inverse = np.unique(void, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
    return first, inverse


@kernels.twin(native.mikk_weld)
def weld(positions, normals, uvs) -> np.ndarray:
    """Welded index per vertex: equal for vertices whose position, normal and UV compare equal
    (the lowest vertex index of each class; numpy version of native.mikk_weld)."""
    data = np.concatenate([positions, normals, uvs], axis=1) + 0.0  # -0.0 + 0.0 == +0.0
    first, inverse = _row_classes(data)
    welded = first[inverse].astype(np.int64)  # the lowest vertex index of each class
    # NaN never compares equal: such vertices stay alone.
    finite = finite_rows(data)
    welded[~finite] = np.flatnonzero(~finite)
    return welded


@kernels.twin(native.mikk_adjacency)
def adjacency(wv: np.ndarray, active: np.ndarray, n_keys: int) -> np.ndarray:
    """The partner of every directed edge: (3m,) int64 entry 3g + k of the edge of triangle g
    that edge 3f + i (corner i -> i+1 of f) is glued to, -1 where none (numpy version of
    native.mikk_adjacency).

    Directed edge (a, b) pairs with a reversed (b, a) of another active triangle. Sorting by
    (undirected edge, direction) puts each edge's forward copies, then its backward copies, in
    face order; the k-th forward pairs with the k-th backward (non-manifold edges included).
    """
    m = len(wv)
    partner_of = np.full(3 * m, -1, dtype=np.int64)
    faces = np.flatnonzero(active)
    if len(faces) == 0:
        return partner_of
    every = len(faces) == m
    a = (wv if every else wv[faces]).ravel()
    b = (wv if every else wv[faces])[:, [1, 2, 0]].ravel()
    key = np.minimum(a, b) * n_keys + np.maximum(a, b)
    key *= 2
    key += a > b
    del a, b
    # Keys are unique on manifold meshes (each directed edge once), so an unstable sort gives
    # the same order as a stable one at a third of the cost; only a mesh with a repeated
    # directed edge needs the stable sort that keeps its copies in face order.
    order = np.argsort(key)
    sorted_key = key[order]
    repeated = (sorted_key[1:] == sorted_key[:-1]).any()
    if repeated:
        order = np.argsort(key, kind="stable")
        sorted_key = key[order]
    del key
    canonical = sorted_key >> 1
    same = canonical[1:] == canonical[:-1]
    if not repeated and not (same[1:] & same[:-1]).any():
        # Every undirected edge has at most one forward and one backward copy (a manifold or
        # boundary edge): partners are neighbours in the sorted order.
        pair = np.flatnonzero(same)
        source = np.concatenate([order[pair], order[pair + 1]])
        partner = np.concatenate([order[pair + 1], order[pair]])
    else:
        starts_here = np.ones(len(order), dtype=bool)
        starts_here[1:] = ~same
        group = np.cumsum(starts_here) - 1
        group_start = np.flatnonzero(starts_here)
        forward_count = np.bincount(group, weights=(sorted_key & 1) == 0, minlength=len(group_start)).astype(np.int64)
        group_size = np.diff(np.append(group_start, len(order)))
        rank = np.arange(len(order)) - group_start[group]
        forward = forward_count[group]
        is_forward = rank < forward
        # partner of a forward entry of rank r: backward entry of rank r, and vice versa
        partner_rank = np.where(is_forward, forward + rank, rank - forward)
        has_partner = np.where(is_forward, partner_rank < group_size[group], partner_rank < forward)
        partner = order[np.where(has_partner, group_start[group] + partner_rank, 0)][has_partner]
        source = order[has_partner]
    del order, sorted_key, canonical, same
    if every:
        partner_of[source] = partner
    else:
        # entries index the active faces: entry e is face faces[e // 3], slot e % 3
        partner_of[3 * faces[source // 3] + source % 3] = 3 * faces[partner // 3] + partner % 3
    return partner_of


def _unit_if_nonzero(v: np.ndarray, flt_min: float = FLT_MIN) -> np.ndarray:
    """The reference's ``if (VNotZero(v)) v = Normalize(v)``: tiny vectors stay as they are."""
    length = np.sqrt(_dot(v, v))
    return v / np.where(length > flt_min, length, 1.0)[..., None]


def _columns(values: np.ndarray) -> list[np.ndarray]:
    return [np.ascontiguousarray(values[:, k]) for k in range(values.shape[1])]


def _project_unit_columns(v, n, flt_min):
    """Component lists: v projected off unit n, then the reference's normalize-if-nonzero."""
    along = v[0] * n[0] + v[1] * n[1] + v[2] * n[2]
    out = [v[k] - n[k] * along for k in range(3)]
    length = np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    scale = 1.0 / np.where(length > flt_min, length, 1.0)
    return [c * scale for c in out]


def _corner_positions(positions, corner):
    """p[corner][axis], (m,) each."""
    pc = _columns(positions)
    return [[c.take(corner[k]) for c in pc] for k in range(3)]


@kernels.twin(native.mikk_triangles)
def triangle_terms(positions, mikk_uv, faces, flt_min):
    """Per triangle: the unit tangent direction ((m, 3), 0 where not finite), degenerate (two
    equal positions or a non-finite one), orientation-preserving (UV determinant > 0), nonzero
    UV area (> flt_min) and "groups with anything" ((m,) bool each; numpy version of
    native.mikk_triangles, the same bits)."""
    corner = _columns(faces)
    tc = _columns(mikk_uv)
    p = _corner_positions(positions, corner)
    same01 = (p[0][0] == p[1][0]) & (p[0][1] == p[1][1]) & (p[0][2] == p[1][2])
    same02 = (p[0][0] == p[2][0]) & (p[0][1] == p[2][1]) & (p[0][2] == p[2][2])
    same12 = (p[1][0] == p[2][0]) & (p[1][1] == p[2][1]) & (p[1][2] == p[2][2])
    finite_p = np.isfinite(p[0][0] + p[0][1] + p[0][2] + p[1][0] + p[1][1] + p[1][2] + p[2][0] + p[2][1] + p[2][2])
    degenerate = same01 | same02 | same12 | ~finite_p
    del same01, same02, same12, finite_p
    d1 = [p[1][k] - p[0][k] for k in range(3)]
    d2 = [p[2][k] - p[0][k] for k in range(3)]
    t0 = [c.take(corner[0]) for c in tc]
    t21 = [c.take(corner[1]) - t0[k] for k, c in enumerate(tc)]
    t31 = [c.take(corner[2]) - t0[k] for k, c in enumerate(tc)]
    del t0
    det = t21[0] * t31[1] - t21[1] * t31[0]
    v_os = [t31[1] * d1[k] - t21[1] * d2[k] for k in range(3)]
    v_ot = [-t31[0] * d1[k] + t21[0] * d2[k] for k in range(3)]
    del d1, d2, t21, t31
    orient_preserving = det > 0.0
    area = np.abs(det)
    nonzero_area = area > flt_min
    len_os = np.sqrt(v_os[0] * v_os[0] + v_os[1] * v_os[1] + v_os[2] * v_os[2])
    len_ot = np.sqrt(v_ot[0] * v_ot[0] + v_ot[1] * v_ot[1] + v_ot[2] * v_ot[2])
    del v_ot
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(len_os > flt_min, np.where(orient_preserving, 1.0, -1.0) / np.where(len_os > 0, len_os, 1.0), 1.0)
        tangent_dir = [c * scale for c in v_os]
        safe_area = np.where(nonzero_area, area, 1.0)
        mag_s = np.where(nonzero_area, len_os / safe_area, 0.0)
        mag_t = np.where(nonzero_area, len_ot / safe_area, 0.0)
    del v_os, scale, len_os, len_ot, safe_area, area
    finite_t = np.isfinite(tangent_dir[0] + tangent_dir[1] + tangent_dir[2])
    group_with_any = ~(nonzero_area & (mag_s > flt_min) & (mag_t > flt_min)) | ~finite_t
    del mag_s, mag_t
    for c in tangent_dir:
        c[~finite_t] = 0.0
    del finite_t, det
    return np.stack(tangent_dir, axis=1), degenerate, orient_preserving, nonzero_area, group_with_any


@kernels.twin(native.mikk_group_sums)
def group_sums(positions, normals, faces, tangent_dir, group, contributes_face, groups, flt_min) -> np.ndarray:
    """(groups, 3): per group, the sum over its corners of the triangle's unit tangent
    direction projected on the corner normal's plane, weighted by the angle between the corner's
    projected edges (numpy version of native.mikk_group_sums; the same bits). tangent_dir (m, 3);
    group (3m,) per corner, < 0 for none; contributes_face (m,) bool, the triangles that add to
    their groups."""
    corner = _columns(faces)
    p = _corner_positions(positions, corner)
    tangent_dir = _columns(tangent_dir)
    nc = _columns(normals)
    summed = np.zeros((groups, 3))
    for k in range(3):
        g = group[k::3]
        n_k = [c.take(corner[k]) for c in nc]
        vos = _project_unit_columns(tangent_dir, n_k, flt_min)
        here, nxt, prv = p[k], p[(k + 1) % 3], p[(k + 2) % 3]
        v1 = _project_unit_columns([prv[a] - here[a] for a in range(3)], n_k, flt_min)
        v2 = _project_unit_columns([nxt[a] - here[a] for a in range(3)], n_k, flt_min)
        weight = fpmath.acos(np.clip(v1[0] * v2[0] + v1[1] * v2[1] + v1[2] * v2[2], -1.0, 1.0))
        del v1, v2
        # only used corners: another corner's direction may not be finite (a NaN normal through
        # the API), and weight 0 times NaN would still reach a group
        use = contributes_face & (g >= 0)
        target, weight = g[use], weight[use]
        for a in range(3):
            summed[:, a] += np.bincount(target, weights=weight * vos[a][use], minlength=groups)
        del vos, weight, target, use, n_k, g
    return summed


@kernels.twin(native.components)
def components(nodes: int, rows: np.ndarray, cols: np.ndarray):
    """(count, labels) of the undirected corner graph: scipy's csgraph (imported only here: 0.2 s
    of every run), or its compiled twin, a union-find (native.components). Both number the
    components by their smallest corner, so the results are the same."""
    from scipy import sparse
    from scipy.sparse import csgraph

    graph = sparse.csr_array(
        (np.ones(len(rows), dtype=np.int8), (rows.astype(np.int32), cols.astype(np.int32))), shape=(nodes, nodes)
    )
    count, labels = csgraph.connected_components(graph, directed=False)
    return count, labels.astype(np.int64)


def _corners_fit_32_bits(positions, normals, faces, *rest, **named) -> bool:
    """Whether the compiled fans can number the corners (in 32 bits)."""
    return 3 * len(faces) < 2**31


@kernels.twin(native.mikk_fan_frames, when=_corners_fit_32_bits)
def fan_frames(positions, normals, faces, welded, tangent_dir, orientation, flt_min, vanished):
    """Steps 3 to 5 where no triangle groups with anything: (group (3m,) per corner, -1 on
    triangles without orientation; frames (groups, 4): per group label the unit frame of
    ``_group_frames`` and the group's orientation as w (0 for a label no corner holds); zero
    (groups,) bool as ``_group_frames`` gives it; the number of labels; vertex_group (n,) int64,
    the group of each vertex's last corner (-2 where no corner uses the vertex); uniform, whether
    every vertex has all its corners in one group). orientation (m,) int8: +1 or -1 for every good
    triangle, 0 for the others (their corners are labels of their own, reached by nothing). group is
    int32 where the corners fit in 32 bits (the compiled version's), else int64.

    Every group then lies in the fan of one welded vertex and depends on that fan alone, which
    the compiled version (native.mikk_fan_frames) uses to work fan by fan, in threads; this is
    the numpy version, the same steps as with group-with-anything triangles, the same bits."""
    m = len(faces)
    good = orientation != 0
    link_from, link_to = _corner_links(welded[faces], good, len(positions))
    o_from = orientation[link_from // 3]
    same = o_from == orientation[link_to // 3]
    groups, labels = components(3 * m, link_from[same], link_to[same])
    del link_from, link_to, o_from, same
    seeded = np.repeat(good, 3)
    group = np.where(seeded, labels, -1).astype(np.int32 if 3 * m < 2**31 else np.int64)
    del labels
    summed, zero = _group_frames(positions, normals, faces, tangent_dir, group, good, groups, flt_min, vanished)
    frames = np.zeros((groups, 4))
    frames[:, :3] = summed
    frames[group[seeded], 3] = np.repeat(orientation, 3)[seeded]
    flat = faces.ravel()
    vertex_group = np.full(len(positions), -2, dtype=np.int64)
    vertex_group[flat] = group
    return group, frames, zero, groups, vertex_group, bool(np.array_equal(vertex_group[flat], group))


@kernels.twin(native.mikk_fan_vertex_frames, when=_corners_fit_32_bits)
def fan_vertex_frames(positions, normals, faces, welded, tangent_dir, orientation, flt_min, vanished):
    """fan_frames for the usual mesh, where nothing is copied, repaired or split: (tangents (n, 4),
    every vertex used), each vertex used by a triangle taking its group's frame and w (the rows
    of the others 0), or None where a triangle has no orientation, a vertex has corners in two
    groups or a group's sum vanished. The compiled version (native.mikk_fan_vertex_frames) finds
    each fan's groups and their frames in one pass over the fan, with no group numbering over the
    mesh; this numpy version is fan_frames' and the same bits."""
    if not orientation.all():
        return None
    _, frames, zero, _, vertex_group, uniform = fan_frames.numpy(
        positions, normals, faces, welded, tangent_dir, orientation, flt_min, vanished
    )
    if not uniform or zero.any():
        return None
    used = vertex_group >= 0
    tangents = np.zeros((len(positions), 4))
    tangents[used] = frames[vertex_group[used]]
    return tangents, bool(used.all())


def mikktspace_frames(positions, normals, uvs, faces, weld_normals=None) -> MikkResult:
    """MikkTSpace tangents for a triangle mesh (see the module notes; each numbered step there
    is one function below).

    positions : (n, 3) float64; normals : (n, 3) float64 unit; uvs : (n, 2) float64 glTF
    convention; faces : (m, 3) int64; weld_normals : (n, 3) float64 or None, the normals as the
    file gave them, before they were normalized. The reference welds on the values it is handed,
    so normals that differ only in their last bits (0.99999994 and 1.0) stay apart there and
    here; None welds on ``normals``.

    Memory: one corner-sized float array per component at a time and per-group (not per-corner)
    sums; on 1M triangles the first version kept about 35 arrays of 72 MB alive and spent more
    time faulting them in than computing.
    """
    n = len(positions)
    m = len(faces)
    # The reference wants v up. -v instead of 1 - v: the same orientation (only UV differences
    # and equality matter), but exact, where 1 - v loses the low digits of small v values
    # (the uv-det sweep passed 1 deg at relative determinant 3e-14 with 1 - v).
    mikk_uv = np.stack([uvs[:, 0], -uvs[:, 1]], axis=1)
    # 1. weld
    weld_by = normals if weld_normals is None else weld_normals
    welded = weld(positions, weld_by, mikk_uv)
    # 2. per-triangle: degeneracy, orientation, unit tangent direction, group-with-any
    tangent_dir, degenerate, orient_preserving, nonzero_area, group_with_any = triangle_terms(positions, mikk_uv, faces, FLT_MIN)
    del mikk_uv  # 8 MB of the 1M-triangle peak, which the group stage reaches
    good = ~degenerate
    counts = {
        "degenerate_triangles": int(np.count_nonzero(degenerate)),
        "group_with_any_triangles": int(np.count_nonzero(group_with_any & good)),
    }
    if not counts["group_with_any_triangles"]:
        # 3-5 fan by fan: without group-with-anything triangles no orientation is decided by
        # the order in which groups reach a triangle
        orientation = np.where(orient_preserving, 1, -1).astype(np.int8)
        orientation[degenerate] = 0
        one_orientation = m > 0 and bool((orientation == orientation[0]).all())
        if not counts["degenerate_triangles"] and one_orientation:
            # the usual mesh first: each fan's groups and frames at once, each vertex its group's.
            # The same frames as below (fan_vertex_frames' numpy version is fan_frames' and the
            # take), tried only where no UV mirroring puts the two orientations side by side
            # (their vertices are split, and the fans' index would be made twice). Where it
            # answers None (a vertex in two groups) fan_frames runs after it: the numpy twins
            # then find the groups twice, a cost of installs without the compiled kernels only.
            simple = fan_vertex_frames(positions, normals, faces, welded, tangent_dir, orientation, FLT_MIN, VANISHED)
            if simple is not None:
                del tangent_dir
                tangents, every_used = simple
                if not every_used:
                    _fallback_unused(tangents, normals, faces)
                return _unrepaired(tangents, faces, np.arange(n, dtype=np.int64), orientation, counts, n)
        group, frames, group_zero, groups, vertex_group, uniform = fan_frames(
            positions, normals, faces, welded, tangent_dir, orientation, FLT_MIN, VANISHED
        )
        del tangent_dir
        if uniform and not counts["degenerate_triangles"] and not group_zero.any():
            # The usual mesh: every corner has a group (no triangle is degenerate), every group
            # a frame, each vertex one group; nothing is copied, repaired or split, and each
            # vertex takes its group's frame and w.
            return _unsplit(frames, vertex_group, normals, faces, orientation, counts)
        summed = frames[:, :3]
    else:
        # 3. adjacency, as links between corners around one welded vertex
        link_from, link_to = _corner_links(welded[faces], good, n)
        # 4. groups: connected components of same-orientation links
        group, orientation, groups = _orientation_groups(link_from, link_to, degenerate, orient_preserving, group_with_any)
        del link_from, link_to
        # 5. evaluate each group: unit directions projected on N, weighted by projected angles
        summed, group_zero = _group_frames(positions, normals, faces, tangent_dir, group, ~group_with_any & good, groups)
        del tangent_dir
    if not degenerate.any() and (group >= 0).all() and not group_zero[group].any():
        # every corner has a group and every group a frame: nothing is copied or repaired,
        # every triangle's corners share its w, each corner's frame is its group's
        group_w = np.zeros(groups)
        group_w[group] = np.repeat(orientation, 3)

        def frames_of(corners):
            chosen = group[corners]
            return np.concatenate([summed[chosen], group_w[chosen][:, None]], axis=1)

        tangents, out_faces, vertex_map = _reindex(faces, group, frames_of, normals)
        return _unrepaired(tangents, out_faces, vertex_map, orientation, counts, n)
    corner_t, corner_w, zero, assigned = _corner_frames(group, orientation, summed, group_zero)
    # 6. degenerate triangles copy the first good corner with the same welded index
    wv = welded[faces]  # (m, 3)
    flat_wv = wv.ravel()
    if degenerate.any():
        _copy_to_degenerate(flat_wv, good, degenerate, corner_t, corner_w, zero, assigned, group)
    reference_w = corner_w.reshape(m, 3).astype(np.int8)
    # repairs: what glTF cannot carry
    default = ~assigned
    valid = ~zero & ~default
    face_w = _triangle_w(wv, corner_w, valid, orient_preserving, nonzero_area, n)
    corner_face_w = np.repeat(face_w, 3)
    mixed = corner_w != corner_face_w
    corner_w = corner_face_w
    _repair_invalid_corners(corner_t, corner_w, valid, flat_wv, normals, faces)
    repaired = ~valid | mixed

    # Output vertices: corners of one input vertex share a vertex when they share a group (and
    # so a frame); a repaired corner is its own class.
    frame_class = np.where(repaired, groups + np.arange(3 * m), group)

    def frames_at(corners):
        return np.concatenate([corner_t[corners], corner_w[corners][:, None]], axis=1)

    tangents, out_faces, vertex_map = _reindex(faces, frame_class, frames_at, normals)
    counts.update(
        repaired_zero_corners=int(np.count_nonzero(zero & assigned)),
        repaired_default_corners=int(np.count_nonzero(default)),
        repaired_mixed_w_corners=int(np.count_nonzero(mixed & valid)),
        repaired_corners=int(np.count_nonzero(repaired)),
        split_vertices=int(len(vertex_map) - n),
    )
    return MikkResult(
        reference_valid=(~repaired).reshape(m, 3),
        reference_assigned=assigned.reshape(m, 3).copy(),
        reference_w=reference_w,
        tangents=tangents,
        faces=out_faces,
        vertex_map=vertex_map,
        counts=counts,
    )


def _unrepaired(tangents, out_faces, vertex_map, orientation, counts, n) -> MikkResult:
    """The result where every corner kept its group's frame: valid, assigned, w its triangle's."""
    m = len(orientation)
    every = np.ones((m, 3), dtype=bool)
    counts.update(repaired_zero_corners=0, repaired_default_corners=0, repaired_mixed_w_corners=0, repaired_corners=0)
    counts["split_vertices"] = int(len(vertex_map) - n)
    return MikkResult(
        reference_valid=every,
        reference_assigned=every.copy(),
        reference_w=np.repeat(orientation, 3).reshape(m, 3),
        tangents=tangents,
        faces=out_faces,
        vertex_map=vertex_map,
        counts=counts,
    )


def _fallback_unused(tangents, normals, faces) -> None:
    """The fallback frame and w = 1 for every vertex no triangle uses (as _unsplit gives them)."""
    used = np.zeros(len(tangents), dtype=bool)
    used[faces.ravel()] = True
    unused = ~used
    tangents[unused, :3] = fallback_tangents(normals[unused])
    tangents[unused, 3] = 1.0


def _unsplit(frames, vertex_group, normals, faces, orientation, counts) -> MikkResult:
    """The result where every corner kept its group's frame and no vertex needs a split: each
    vertex takes the frame and w of its group, a vertex no triangle uses the fallback frame."""
    n = len(normals)
    used = vertex_group >= 0
    if used.all():
        tangents = frames.take(vertex_group, axis=0)
    else:
        tangents = np.zeros((n, 4))
        tangents[used] = frames[vertex_group[used]]
        unused = ~used
        tangents[unused, :3] = fallback_tangents(normals[unused])
        tangents[unused, 3] = 1.0
    return _unrepaired(tangents, faces, np.arange(n, dtype=np.int64), orientation, counts, n)


def _corner_links(wv: np.ndarray, good: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Step 3: (link_from, link_to), pairs of corners 3f + i that share a welded vertex across an
    edge between two good triangles (each link once)."""
    partner = adjacency(wv, good, n)
    # Corner (f, i) and the neighbour g across edge i (i -> i+1) share the vertex at the start
    # of that edge, which is the end of g's matching edge k: corner (k + 1) % 3 of g. The link
    # through edge i - 1 is the same link seen from the other triangle, so edge i covers all.
    link_from = np.flatnonzero(partner >= 0)
    link_to = partner[link_from]
    link_to += np.where(link_to % 3 == 2, -2, 1)  # entry 3g + k -> corner 3g + (k + 1) % 3
    return link_from, link_to


def _orientation_groups(link_from, link_to, degenerate, orient_preserving, group_with_any):
    """Step 4: (group (3m,) per corner, -1 where none; orientation (m,) int8 +1 or -1, 0 where no
    group holds a corner of the triangle; number of group labels, some of them unused).

    The reference scans the corners in order; each corner of a good triangle that no group holds
    yet seeds a group at its welded vertex, which takes every corner around that vertex it can
    reach across adjacent triangles of its orientation before the next seed is looked at. A
    "group with anything" triangle has no orientation of its own: the first group that enters it
    gives it its own, and from then on only groups of that orientation enter it.

    1. Links between good triangles of one orientation: connected components, each one group
       (its smallest corner is its seed).
    2. Group-with-anything triangles, on the small graph of the links that touch them: a triangle
       that groups of only one orientation can reach, even with every other such triangle open
       to both, can only ever get that orientation (or none: then no group reaches it); the rest
       ("ambiguous": reachable from both) are settled in the reference's order by
       ``_first_come``.
    3. The components that such triangles join are merged into one group, labelled by the
       smallest label among them.
    """
    m = len(degenerate)
    good = ~degenerate
    loose = group_with_any & good  # triangles whose orientation the groups decide
    orientation = np.where(orient_preserving, 1, -1).astype(np.int8)
    orientation[group_with_any | degenerate] = 0
    face_from = link_from // 3
    face_to = link_to // 3
    o_from = orientation[face_from]
    same = (o_from != 0) & (o_from == orientation[face_to])
    del o_from
    groups, labels = components(3 * m, link_from[same], link_to[same])
    del same
    seeded_corner = np.repeat(~group_with_any & good, 3)
    touches = loose[face_from] | loose[face_to]
    if not touches.any():
        return np.where(seeded_corner, labels, -1), orientation, groups
    # The reduced graph: one node per component that a link touching a loose triangle meets (a
    # loose corner is a component of its own), one edge per such link.
    a, b = link_from[touches], link_to[touches]
    del touches
    nodes, inverse = np.unique(np.concatenate([labels[a], labels[b]]), return_inverse=True)
    na, nb = inverse[: len(a)], inverse[len(a) :]
    k = len(nodes)
    node_corner = np.zeros(k, dtype=np.int64)
    node_corner[na] = a
    node_corner[nb] = b
    node_face = node_corner // 3
    node_loose = loose[node_face]
    fa, fb = a // 3, b // 3
    loose_a, loose_b = loose[fa], loose[fb]
    reach = {}
    for sign in (1, -1):
        # every loose triangle open to this orientation
        open_a = loose_a | (orientation[fa] == sign)
        open_b = loose_b | (orientation[fb] == sign)
        edge = open_a & open_b
        count, comp = components(k, na[edge], nb[edge])
        has_seed = np.zeros(count, dtype=bool)
        has_seed[comp[~node_loose & (orientation[node_face] == sign)]] = True
        reached = np.zeros(m, dtype=bool)
        reached[node_face[node_loose & has_seed[comp]]] = True
        reach[sign] = reached
    orientation[loose & reach[1] & ~reach[-1]] = 1
    orientation[loose & reach[-1] & ~reach[1]] = -1
    ambiguous = loose & reach[1] & reach[-1]
    del reach
    # merge along the links that now join equal orientations
    o_a, o_b = orientation[fa], orientation[fb]
    edge = (o_a != 0) & (o_a == o_b)
    count, comp = components(k, na[edge], nb[edge])
    del o_a, o_b, edge
    _, comp_first_node = np.unique(comp, return_index=True)  # components numbered by smallest node
    comp_label = nodes[comp_first_node]
    comp_seeded = np.zeros(count, dtype=bool)
    comp_seeded[comp[~node_loose]] = True
    target = np.where(comp_seeded, np.arange(count), -1)  # the component whose group each joins
    if ambiguous.any():
        _first_come(labels, groups, nodes, comp, count, node_face, node_loose, na, nb, ambiguous, orientation, target)
    node_group = np.where(target[comp] >= 0, comp_label[np.maximum(target[comp], 0)], -1)
    group = np.where(seeded_corner, labels, -1)
    held = ~node_loose
    if (node_group[held] != nodes[held]).any():
        remap = np.arange(groups)
        remap[nodes[held]] = node_group[held]
        group = np.where(seeded_corner, remap[labels], -1)
    group[node_corner[node_loose]] = node_group[node_loose]
    # a loose triangle no group entered has no orientation
    entered = np.zeros(m, dtype=bool)
    entered[node_face[node_loose & (node_group >= 0)]] = True
    orientation[loose & ~entered] = 0
    return group, orientation, groups


def _first_come(labels, groups, nodes, comp, count, node_face, node_loose, na, nb, ambiguous, orientation, target) -> None:
    """In place (orientation of the ambiguous triangles, target of the components): the
    reference's own order where groups of both orientations can reach a group-with-anything
    triangle. Groups start in the order of their seeds (smallest corner) and each takes, before
    the next starts, every corner of an ambiguous triangle it reaches that is still free and
    whose triangle is unoriented or of its orientation (orienting it), and every component of
    its orientation it reaches through them.

    A loop over the components and corners next to ambiguous triangles only, each taken at most
    once and each link looked at from both ends at most once: ambiguous triangles lie where
    zero-UV-area slivers meet groups of both orientations (mirror seams), a handful per model
    (a 1M-triangle u-mirrored sphere with the UVs of 2% of its triangles collapsed has 36: 0.07 s
    here, most of it the one pass over the labels that finds the seeds; with 30% collapsed, 1,833:
    0.22 s).
    """
    # the seed of a component: labels are numbered by their smallest corner, so label j first
    # appears at the j-th corner where the running maximum grows
    rising = np.ones(len(labels), dtype=bool)
    rising[1:] = labels[1:] > np.maximum.accumulate(labels)[:-1]
    first_corner = np.flatnonzero(rising)
    assert len(first_corner) == groups
    held = ~node_loose
    comp_seed = np.full(count, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(comp_seed, comp[held], first_corner[nodes[held]])
    comp_orient = np.zeros(count, dtype=np.int8)
    comp_orient[comp] = orientation[node_face]
    comp_face = np.full(count, -1, dtype=np.int64)  # the ambiguous triangle of a loose corner's component
    free = node_loose & ambiguous[node_face]
    comp_face[comp[free]] = node_face[free]
    # links with an ambiguous corner at either end, both directions
    ca, cb = comp[na], comp[nb]
    keep = (comp_face[ca] >= 0) | (comp_face[cb] >= 0)
    src = np.concatenate([ca[keep], cb[keep]])
    dst = np.concatenate([cb[keep], ca[keep]])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    start = np.searchsorted(src, np.arange(count + 1))
    starts = np.unique(src[(comp_face[src] < 0) & (comp_seed[src] < np.iinfo(np.int64).max)])
    starts = starts[np.argsort(comp_seed[starts], kind="stable")].tolist()
    dst, start = dst.tolist(), start.tolist()
    comp_face_l, comp_orient_l = comp_face.tolist(), comp_orient.tolist()
    face_orient: dict[int, int] = {}
    taken = [False] * count
    for seed in starts:
        if taken[seed]:
            continue
        taken[seed] = True
        target[seed] = seed
        sign = comp_orient_l[seed]
        stack = [seed]
        while stack:
            here = stack.pop()
            for there in dst[start[here] : start[here + 1]]:
                if taken[there]:
                    continue
                face = comp_face_l[there]
                if face >= 0:
                    if face_orient.setdefault(face, sign) != sign:
                        continue
                elif comp_orient_l[there] != sign:
                    continue
                taken[there] = True
                target[there] = seed
                stack.append(there)
    faces = np.flatnonzero(ambiguous)
    orientation[faces] = [face_orient.get(int(f), 0) for f in faces]


def _group_frames(positions, normals, faces, tangent_dir, group, contributes_face, groups, flt_min=FLT_MIN, vanished=VANISHED):
    """Step 5: (unit frame (groups, 3) per group, zero (groups,) bool where its sum vanished)."""
    summed = group_sums(positions, normals, faces, tangent_dir, group, contributes_face, groups, flt_min)
    # Every corner of a group has the same welded vertex, so the same normal: any member will
    # do as the group's representative (repeated-index assignment keeps one of them).
    member = np.flatnonzero(group >= 0)
    representative = np.zeros(groups, dtype=np.int64)
    representative[group[member]] = member
    group_normal = normals[faces.ravel()[representative]]
    del member, representative
    summed = _unit_if_nonzero(summed, flt_min)
    # One Gram-Schmidt against N per group: a sum is orthogonal to N only up to rounding
    # relative to its length, large when N is within ~1e-11 rad of dP/du (normal-parallel
    # sweep: |T.N| reached 1e-5 without it).
    along = _dot(group_normal, summed)
    summed -= group_normal * along[:, None]
    group_zero = ~(np.sqrt(_dot(summed, summed)) > vanished)
    return _unit_if_nonzero(summed, flt_min), group_zero


def _corner_frames(group, orientation, summed, group_zero):
    """Each corner's frame from its group: (corner_t (3m, 3), corner_w (3m,), zero (3m,) bool,
    assigned (3m,) bool); a corner no group reaches keeps the reference's initial (1, 0, 0), -1."""
    corners = len(group)
    assigned = group >= 0
    corner_w = np.where(assigned, np.repeat(orientation, 3).astype(np.float64), -1.0)
    if assigned.all():
        return summed.take(group, axis=0), corner_w, group_zero.take(group), assigned
    corner_t = np.zeros((corners, 3))
    corner_t[:, 0] = 1.0  # the reference's initial value, kept where no group reaches
    corner_t[assigned] = summed[group[assigned]]
    zero = np.zeros(corners, dtype=bool)
    zero[assigned] = group_zero[group[assigned]]
    return corner_t, corner_w, zero, assigned


def _copy_to_degenerate(flat_wv, good, degenerate, corner_t, corner_w, zero, assigned, group) -> None:
    """Step 6, in place: each corner of a degenerate triangle copies the first good corner with
    the same welded index (frame, w and the flags that go with it)."""
    good_corners = np.flatnonzero(np.repeat(good, 3))
    bad_corners = np.flatnonzero(np.repeat(degenerate, 3))
    if not len(good_corners):
        return
    keys, first = np.unique(flat_wv[good_corners], return_index=True)
    source_of = good_corners[first]
    pos = np.minimum(np.searchsorted(keys, flat_wv[bad_corners]), len(keys) - 1)
    hit = keys[pos] == flat_wv[bad_corners]
    dst = bad_corners[hit]
    src = source_of[pos[hit]]
    corner_t[dst] = corner_t[src]
    corner_w[dst] = corner_w[src]
    zero[dst] = zero[src]
    assigned[dst] = assigned[src]
    group[dst] = group[src]


def _triangle_w(wv, corner_w, valid, orient_preserving, nonzero_area, n) -> np.ndarray:
    """One w per triangle: the majority of its valid corners; where none is valid, the vote of
    its welded vertices' valid corners, else its own orientation (else +1)."""
    m = len(wv)
    w_tri = corner_w.reshape(m, 3)
    valid_tri = valid.reshape(m, 3)
    plus = (valid_tri & (w_tri > 0)).sum(axis=1)
    minus = (valid_tri & (w_tri < 0)).sum(axis=1)
    face_w = np.where(plus >= minus, 1.0, -1.0)
    none_valid = (plus + minus) == 0
    if none_valid.any():
        flat_wv = wv.ravel()
        votes = np.bincount(flat_wv[valid], weights=corner_w[valid], minlength=n)
        score = votes[wv[none_valid]].sum(axis=1)
        fw = np.where(score < 0.0, -1.0, 1.0)
        # a triangle nobody votes on keeps the reference's own orientation where it has one
        own = np.where(orient_preserving[none_valid], 1.0, -1.0)
        fw = np.where(score == 0.0, np.where(nonzero_area[none_valid], own, 1.0), fw)
        face_w[none_valid] = fw
    return face_w


def _repair_invalid_corners(corner_t, corner_w, valid, flat_wv, normals, faces) -> None:
    """In place: every invalid corner (zero or never assigned) takes the frame of the first valid
    corner with the same welded vertex and w, else of a valid corner of its own triangle,
    projected on its normal; else the deterministic fallback."""
    needs = np.flatnonzero(~valid)
    if not len(needs):
        return
    valid_tri = valid.reshape(-1, 3)
    # same welded vertex, same w, valid: the first such corner
    valid_corners = np.flatnonzero(valid)
    key_valid = flat_wv[valid_corners] * 2 + (corner_w[valid_corners] > 0)
    keys, first = np.unique(key_valid, return_index=True)
    src_pool = valid_corners[first]
    k = flat_wv[needs] * 2 + (corner_w[needs] > 0)
    hit = np.zeros(len(needs), dtype=bool)
    replacement = np.zeros((len(needs), 3))
    if len(keys):
        pos = np.minimum(np.searchsorted(keys, k), len(keys) - 1)
        hit = keys[pos] == k
        replacement[hit] = corner_t[src_pool[pos[hit]]]
    # else: a valid corner of the same triangle
    rest = np.flatnonzero(~hit)
    if len(rest):
        tri = needs[rest] // 3
        vt = valid_tri[tri]
        has_valid = vt.any(axis=1)
        pick = 3 * tri + np.argmax(vt, axis=1)
        replacement[rest[has_valid]] = corner_t[pick[has_valid]]
        hit[rest[has_valid]] = True
    nn = normals[faces.ravel()[needs]]
    projected = replacement - nn * _dot(nn, replacement)[:, None]
    plen = np.sqrt(_dot(projected, projected))
    ok = hit & (plen > 1e-6)
    out = fallback_tangents(nn)
    out[ok] = projected[ok] / plen[ok, None]
    corner_t[needs] = out


def _reindex(faces: np.ndarray, frame_class: np.ndarray, frames_at, normals: np.ndarray):
    """One output vertex per (input vertex, frame class) met; the first keeps the input's index.
    frames_at(corners) gives the (k, 4) frames of flat corner indices (equal within a class)."""
    n = len(normals)
    flat = faces.ravel()
    # Fast path: every vertex's corners in one class (no seam to split): the class each vertex
    # got last is then the class of each of its corners.
    last = np.zeros(n, dtype=frame_class.dtype)
    last[flat] = frame_class
    if np.array_equal(last[flat], frame_class):
        corner_of = np.full(n, -1, dtype=np.int64)
        corner_of[flat] = np.arange(len(flat))
        referenced = corner_of >= 0
        tangents = np.zeros((n, 4))
        tangents[referenced] = frames_at(corner_of[referenced])
        unused = ~referenced
        tangents[unused, :3] = fallback_tangents(normals[unused])
        tangents[unused, 3] = 1.0
        return tangents, faces, np.arange(n, dtype=np.int64)
    key = flat * (int(frame_class.max(initial=0)) + 1) + frame_class
    first, inverse = classes(key)
    del key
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
    referenced[out_index] = True
    tangents[out_index] = frames_at(first)
    # vertices no triangle uses still need a valid frame in the file
    tangents[~referenced, :3] = fallback_tangents(normals[vertex_map[~referenced]])
    tangents[~referenced, 3] = 1.0
    return tangents, new_faces, vertex_map
