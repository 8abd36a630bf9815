"""UV unwrapping for meshes that arrive without UVs: near-planar parts projected onto their
plane, the rest charted by xatlas, all packed by xatlas.

xatlas alone charts large meshes slowly (so the near-planar parts of the partitions are charted
by projection instead), leaves a few charts that overlap themselves and returns
NaN on zero-area input, so around it: positions are centred and scaled first (xatlas's float32
keeps their digits, and scaling or moving the mesh changes nothing); the mesh is cut into compact
partitions charted in fixed groups (in one child process or several: the same bytes either way) and
packed once for baking (4 texels between charts, an atlas that grows with the mesh); charts that
are not one-to-one in UV are repaired; zero-area triangles are kept out of xatlas's input and
non-finite output is refused. docs/unwrap.md has each choice and what was measured to make it.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..arrays import classes, cross, dot, finite_rows
from ..errors import InputError, MissingDependency
from ..kernels import native, twin
from . import unwrap_workers

# Packing target in texels and the gap kept between charts (docs/unwrap.md, "Packing for baking").
_RESOLUTION = 1024
_PADDING = 4
# Triangles per partition charted on its own (docs/unwrap.md, "Speed").
PART_TRIANGLES = 1000
# Partitions charted together in one xatlas atlas: one task of the process pool. Fixed, so the
# work is cut the same way whatever the number of workers (and the output with it).
CHUNK_PARTS = 4
# Texels per partition in a chunk's own layout: enough that xatlas's packer never rounds a chart
# (at 64 texels per partition it grew small charts and merged some, raising the stretch).
_CHUNK_TEXELS = 4096
# xatlas's own estimate of the texels per unit for a given atlas size assumes 75 % coverage.
_FILL = 0.75


def atlas_resolution(charts: int) -> int:
    """The atlas size in texels the charts are packed into: more charts, more texels, so the
    gaps between them do not eat the atlas (docs/unwrap.md, "Atlas size")."""
    if charts <= 1_000:
        return _RESOLUTION
    return 2 * _RESOLUTION if charts <= 4_000 else 4 * _RESOLUTION


def partition(
    points: np.ndarray,
    faces: np.ndarray,
    limit: int | None = None,
    planar: bool = False,
    group_limit: int | None = None,
    weighted: np.ndarray | None = None,
):
    """(m,) int64 partition number of each triangle: recursive median splits of the centroids
    along the longest axis of each part's bounding box, until a part has at most ``limit``
    triangles (default :data:`PART_TRIANGLES`); a part of n triangles splits into the n // 2 with
    the lowest centroid coordinates and the rest (equal coordinates in face order). Parts are
    numbered by their first triangle.

    All parts of one depth split at once: every triangle's rank along each axis comes from one
    stable sort per axis, and a stable sort of the part numbers (small integers) then lists each
    part's triangles in axis order. The ranks are unique, so the result is the same on every
    machine whatever sort numpy dispatches.

    With ``planar``, a part of at most :data:`PLANAR_MAX_TRIANGLES` also stops splitting where its projection onto the plane
    of its mean normal is a chart good enough (:func:`_near_planar`), and the answer is (part,
    planar: (parts,) bool, whether each part is such a chart); with ``group_limit`` too, (part,
    planar, group): the part of at most ``group_limit`` triangles each triangle was in on the way
    (the partition of ``partition(points, faces, group_limit)``), or the near-planar part it
    stopped in above that size, numbered by first triangle. ``weighted``: the triangles'
    :func:`cross_rows` of ``points`` as float64, where the caller has them already."""
    limit = PART_TRIANGLES if limit is None else limit
    m = len(faces)
    p = np.asarray(points, dtype=np.float64)
    if planar:
        weighted = cross_rows(p, faces) if weighted is None else weighted
        normals, areas = _unit_normals(weighted)
    if m <= limit and not planar:
        return np.zeros(m, dtype=np.int64)
    if m <= limit:
        zero = np.zeros(m, dtype=np.int64)
        flat = _near_planar(normals, areas, weighted, zero, 1)
        return (zero, flat) if group_limit is None else (zero, flat, zero.copy())
    centroids = (p[faces[:, 0]] + p[faces[:, 1]] + p[faces[:, 2]]) / 3.0
    columns = np.ascontiguousarray(centroids.T)
    grouped = _axis_orders(columns)  # one part: all triangles, in axis order
    if not planar:
        normals = weighted = np.zeros((m, 3))
        areas = np.zeros(m)
    final, finished, flat_made, group, group_count = _split_parts(
        columns, grouped, normals, areas, weighted, limit, planar, -1 if group_limit is None else group_limit
    )
    first = np.full(finished, m, dtype=np.int64)
    np.minimum.at(first, final, np.arange(m, dtype=np.int64))
    number = np.zeros(finished, dtype=np.int64)
    number[np.argsort(first)] = np.arange(finished, dtype=np.int64)
    if not planar:
        return number[final]
    flat = np.zeros(finished, dtype=bool)
    flat[number] = flat_made
    if group_limit is None:
        return number[final], flat
    first = np.full(group_count, m, dtype=np.int64)
    np.minimum.at(first, group, np.arange(m, dtype=np.int64))
    rank = np.zeros(group_count, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(group_count, dtype=np.int64)  # the groups used first: no two first triangles equal
    return number[final], flat, rank[group]


def _axis_orders_compiled(columns: np.ndarray) -> np.ndarray:
    """_axis_orders compiled (tangentbake/_unwrap.c: a radix sort, stable, in numpy's order of doubles)."""
    columns = np.ascontiguousarray(columns, dtype=np.float64)
    orders = np.zeros(columns.shape, dtype=np.int64)
    native().unwrap_orders(columns, len(columns), orders)
    return orders


@twin(_axis_orders_compiled)
def _axis_orders(columns: np.ndarray) -> np.ndarray:
    """(k, m) int64: the stable argsort of each row of the (k, m) float64 ``columns``."""
    return (
        np.stack([np.argsort(column, kind="stable") for column in columns]) if len(columns) else np.zeros((0, 0), dtype=np.int64)
    )


def _split_parts_compiled(columns, grouped, normals, areas, weighted, limit: int, planar: bool, group_limit: int):
    """_split_parts compiled (tangentbake/_unwrap.c): the parts made one by one, not depth by
    depth, so their numbers differ, but the parts and the groups, numbered by first triangle
    afterwards, are the same."""
    m = len(columns[0])
    orders = np.zeros((4, m), dtype=np.int64)
    for axis in range(3):
        orders[axis] = grouped[axis]
    orders[3] = np.arange(m, dtype=np.int64)
    leaf = np.zeros(m, dtype=np.int64)
    flat = np.zeros(m, dtype=np.uint8)
    group = np.zeros(m, dtype=np.int64)
    leaves, groups = native().unwrap_partition(
        np.ascontiguousarray(np.stack(columns), dtype=np.float64),
        orders,
        np.ascontiguousarray(normals, dtype=np.float64),
        np.ascontiguousarray(areas, dtype=np.float64),
        np.ascontiguousarray(weighted, dtype=np.float64),
        int(limit),
        bool(planar),
        int(PLANAR_MAX_TRIANGLES),
        int(group_limit),
        float(PLANAR_COS),
        float(PLANAR_LOG_STRETCH),
        leaf,
        flat,
        group,
    )
    return leaf, int(leaves), flat[:leaves].astype(bool), group, int(groups)


@twin(_split_parts_compiled)
def _split_parts(columns, grouped, normals, areas, weighted, limit: int, planar: bool, group_limit: int):
    """The splits of :func:`partition`, depth by depth, for a mesh of more than ``limit``
    triangles: (part of each triangle, parts, flat: whether each part stopped as near-planar,
    group of each triangle (the part of at most ``group_limit`` it was in on the way; -1: none
    asked for), a bound on the group numbers), parts and groups numbered in the order they were
    made (group numbers need not all be used). ``columns``: the
    centroids' x, y, z; ``grouped``: their stable argsorts."""
    m = len(columns[0])
    grouped = list(grouped)
    label = np.zeros(m, dtype=np.int64)  # the part of each triangle still to be split (read where alive)
    done = np.zeros(m, dtype=bool)  # in a part of at most `limit` triangles
    alive = np.arange(m, dtype=np.int64)  # the triangles not done, ascending: each depth works on these only
    final = np.zeros(m, dtype=np.int64)
    finished, parts = 0, 1
    flags = []
    group = np.zeros(m, dtype=np.int64)
    group_count = 0
    if group_limit >= 0:
        in_group = np.zeros(m, dtype=bool)
    while True:
        alive_label = label[alive]
        size = np.bincount(alive_label, minlength=parts)
        small = size <= limit
        if planar:
            live = alive[(size <= PLANAR_MAX_TRIANGLES)[alive_label]]
            flat = _near_planar(normals[live], areas[live], weighted[live], label[live], parts)
            small |= flat
            flags.append(flat[small])
        stops = small[alive_label]
        newly = alive[stops]
        if group_limit >= 0:
            reach = alive[~in_group[alive] & (small | (size <= group_limit))[alive_label]]
            group[reach] = group_count + label[reach]
            in_group[reach] = True
            group_count += parts
        final[newly] = (np.cumsum(small) - 1 + finished)[label[newly]]
        finished += int(small.sum())
        done[newly] = True
        alive = alive[~stops]
        if len(alive) == 0:
            break
        active = ~small
        label[alive] = (np.cumsum(active) - 1)[alive_label[~stops]]
        size = size[active]
        parts = len(size)
        end = np.cumsum(size)
        start = end - size
        # Each open part's triangles in the order of each axis (grouped[axis]: the parts one after
        # another, each in axis order), the triangles done left out (the renumbering keeps the
        # parts' order).
        grouped = [members[~done[members]] for members in grouped]
        extent = np.stack([columns[axis][grouped[axis][end - 1]] - columns[axis][grouped[axis][start]] for axis in range(3)], 1)
        axis_of = np.argmax(extent, axis=1)  # the longest axis of each part (the first of equal ones)
        upper = np.zeros(m, dtype=bool)
        owners = []
        for axis in range(3):
            members = grouped[axis]
            part_of = label[members]
            owners.append(part_of)
            position = np.arange(len(members)) - start[part_of]
            chosen = axis_of[part_of] == axis
            upper[members[chosen]] = position[chosen] >= size[part_of[chosen]] // 2
        # The next depth's order of each axis without a sort: in each part its lower half (the
        # size // 2 triangles of part 2k) then its upper half (part 2k + 1), each in the order it
        # had, which is the stable sort of the new part numbers.
        for axis in range(3):
            members, part_of = grouped[axis], owners[axis]
            up = upper[members]
            uppers_before = np.cumsum(up) - up  # in all parts before this one and in this one
            before_part = uppers_before[start][part_of]
            place = np.where(
                up,
                uppers_before - before_part + (start + size // 2)[part_of],  # after the lower half
                np.arange(len(members)) - uppers_before + before_part,  # in place but for the uppers before
            )
            regrouped = np.empty_like(members)
            regrouped[place] = members
            grouped[axis] = regrouped
        label[alive] = 2 * label[alive] + upper[alive]
        parts *= 2
    return final, finished, np.concatenate(flags) if flags else np.zeros(finished, dtype=bool), group, group_count


def cross_rows(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) float64 cross product of each triangle's edges (twice its area, along its normal)."""
    a, b, c = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    return cross(b - a, c - a)


def _unit_normals(weighted: np.ndarray):
    """(m, 3) unit normals (zero where a triangle has no area) and (m,) areas, float64, from
    :func:`cross_rows`."""
    length = np.sqrt(dot(weighted, weighted))
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(length[:, None] > 0.0, weighted / length[:, None], 0.0)
    return unit, 0.5 * length


def _mean_normals(weighted: np.ndarray, label: np.ndarray, parts: int) -> np.ndarray:
    """(parts, 3) unit area-weighted mean normal of each part (zero where it has none): sums in
    index order (np.bincount), so the same bits on every machine."""
    mean = np.stack([np.bincount(label, weights=weighted[:, k], minlength=parts) for k in range(3)], axis=1)
    length = np.sqrt(dot(mean, mean))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(length[:, None] > 0.0, mean / length[:, None], 0.0)


# A part is charted by projection onto the plane of its mean normal where every triangle keeps
# at least PLANAR_COS of its area there (its winding, with a margin) and the chart's own area
# stretch (the area-weighted mean of |log(projected share / 3D share)|) is at most
# PLANAR_LOG_STRETCH (exp: 1.062; the atlas, mixed with xatlas charts, stays under 1.05) (docs/unwrap.md, "Projected charts").
PLANAR_COS = 0.25
PLANAR_LOG_STRETCH = 0.06
# Parts larger than this are not tried (split further): on curved meshes they are never
# near-planar, and testing every depth cost half the partition's time at 1M triangles.
PLANAR_MAX_TRIANGLES = 16_000


def _planarity(normals: np.ndarray, areas: np.ndarray, weighted: np.ndarray, label: np.ndarray, parts: int):
    """(parts,) bool of :func:`_near_planar` and (parts,) float64 bound on each part's area
    stretch (the mean of |r - 1/r| / 2, see there)."""
    mean = _mean_normals(weighted, label, parts)
    cosine = dot(normals, mean[label])
    lowest = np.full(parts, np.inf)
    np.minimum.at(lowest, label, cosine)
    total = np.bincount(label, weights=areas, minlength=parts)
    projected = np.bincount(label, weights=areas * cosine, minlength=parts)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.maximum(cosine, PLANAR_COS) * (total / projected)[label]
        # |r - 1/r| / 2 = |sinh(log r)| >= |log r|: a bound on the stretch without a logarithm
        # (a tenth of the partition's time at 1M triangles), tight near r = 1.
        spread = np.bincount(label, weights=areas * np.abs(ratio - 1.0 / ratio), minlength=parts) / (2.0 * total)
    return (lowest >= PLANAR_COS) & (spread <= PLANAR_LOG_STRETCH) & (total > 0.0), spread


def _near_planar(normals: np.ndarray, areas: np.ndarray, weighted: np.ndarray, label: np.ndarray, parts: int) -> np.ndarray:
    """(parts,) bool: the part's projection onto the plane of its mean normal is a chart within
    :data:`PLANAR_COS` and :data:`PLANAR_LOG_STRETCH` (a part with no triangle given is not)."""
    return _planarity(normals, areas, weighted, label, parts)[0]


# Triangles of the smallest part tried as a projected chart (docs/unwrap.md, "Projected charts"):
# on a rough scan the small parts of a partition are near-planar where its large ones are not
# (the bunny: 145 of 203 pieces projected at 32, 61 of 129 at 250; utilization 0.508 -> 0.523).
PLANAR_TRIANGLES = 32


# Rounds of merging neighbouring near-planar parts into one projected chart (_merge_planar), the
# stretch bound of a merged piece (the mean of |r - 1/r| / 2, as PLANAR_LOG_STRETCH; at 0.06 the
# bunny's atlas stretch went past 1.05) and its largest size (docs/unwrap.md, "Projected charts").
MERGE_ROUNDS = 12
MERGE_LOG_STRETCH = 0.05
MERGE_MAX_TRIANGLES = PLANAR_MAX_TRIANGLES
# The share of a mesh's triangles in partitions not made only of near-planar parts above which
# those parts are merged and projected, xatlas charting only what they leave (_pieces): on the
# bunny 0.45 (utilization 0.509 -> 0.518 for 0.9 s less CPU); on the 1.1M-triangle bunny 0.10,
# where the parts are large already and merging them cost more than it saved.
LEFTOVER_SHARE = 0.25


def _triangle_pairs(faces: np.ndarray):
    """(rows, cols) int64: the pairs of triangles that share an edge (each edge's triangles in
    face order, one pair per consecutive two)."""
    a = faces.ravel()
    b = np.roll(faces, -1, axis=1).ravel()
    key = np.minimum(a, b) * (int(faces.max()) + 1) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    same = np.flatnonzero(ordered[1:] == ordered[:-1])
    return order[same] // 3, order[same + 1] // 3


def _union_planarity_compiled(normals, areas, weighted, piece, pieces, a, b, order, start, count):
    """_union_planarity compiled (tangentbake/_unwrap.c): the same sums in the same order."""
    passed = np.zeros(len(a), dtype=np.uint8)
    native().unwrap_unions(
        np.ascontiguousarray(normals, dtype=np.float64),
        np.ascontiguousarray(areas, dtype=np.float64),
        np.ascontiguousarray(weighted, dtype=np.float64),
        np.ascontiguousarray(piece, dtype=np.int64),
        int(pieces),
        np.ascontiguousarray(a, dtype=np.int64),
        np.ascontiguousarray(b, dtype=np.int64),
        np.ascontiguousarray(order, dtype=np.int64),
        np.ascontiguousarray(start, dtype=np.int64),
        np.ascontiguousarray(count, dtype=np.int64),
        float(PLANAR_COS),
        float(MERGE_LOG_STRETCH),
        passed,
    )
    return passed.astype(bool)


@twin(_union_planarity_compiled)
def _union_planarity(normals, areas, weighted, piece, pieces, a, b, order, start, count):
    """(k,) bool: the union of pieces a[k] and b[k] is near-planar as :func:`_near_planar` tests a
    part, with :data:`MERGE_LOG_STRETCH` for the stretch bound; the union's mean normal and its
    projected area from the pieces' sums (the projected area of triangles onto a unit m is
    (sum of their cross products) . m / 2)."""
    summed = np.stack([np.bincount(piece, weights=weighted[:, k], minlength=pieces) for k in range(3)], axis=1)
    total = np.bincount(piece, weights=areas, minlength=pieces)
    union = summed[a] + summed[b]
    length = np.sqrt(dot(union, union))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(length[:, None] > 0.0, union / length[:, None], 0.0)
    whole = total[a] + total[b]
    projected = 0.5 * length
    sizes = count[a] + count[b]
    pair_of = np.repeat(np.arange(len(a), dtype=np.int64), sizes)
    bounds = np.cumsum(sizes) - sizes
    # Each union's triangles: a's then b's, each run of `order` placed by one repeat.
    runs = np.stack([count[a], count[b]], axis=1).ravel()
    run_start = np.stack([start[a], start[b]], axis=1).ravel()
    members = order[np.repeat(run_start - (np.cumsum(runs) - runs), runs) + np.arange(len(pair_of), dtype=np.int64)]
    cosine = dot(normals[members], np.repeat(mean, sizes, axis=0))
    lowest = np.minimum.reduceat(cosine, bounds) if len(a) else np.zeros(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.maximum(cosine, PLANAR_COS) * (whole / projected)[pair_of]
        spread = np.bincount(pair_of, weights=areas[members] * np.abs(ratio - 1.0 / ratio), minlength=len(a)) / (2.0 * whole)
    return (lowest >= PLANAR_COS) & (spread <= MERGE_LOG_STRETCH) & (whole > 0.0) & (projected > 0.0)


def _merge_planar(faces: np.ndarray, weighted: np.ndarray, piece: np.ndarray, pieces: int):
    """(piece of each triangle, pieces): neighbouring near-planar pieces merged while their union
    stays near-planar (:func:`_union_planarity`) and within :data:`MERGE_MAX_TRIANGLES`. Each
    round every piece proposes the neighbour it shares the most edges with (the lower number of
    equal ones) of those whose union with it has not failed (while both stay as they are); the
    proposed unions are tested, and of those that pass, two pieces merge where each is the
    other's first (most shared edges, then the lower number), then the same among the pairs of
    pieces not merged, until none is left. Pieces are numbered by their first
    triangle. Integers and index-order sums only: the same answer on every machine."""
    if pieces < 2:
        return piece, pieces
    normals, areas = _unit_normals(weighted)
    rows, cols = _triangle_pairs(faces)
    p, q = piece[rows], piece[cols]
    lo, hi = np.minimum(p, q), np.maximum(p, q)
    pair, edges = np.unique((lo * pieces + hi)[lo != hi], return_counts=True)
    side_a, side_b = pair // pieces, pair % pieces  # neighbouring pieces and the edges they share
    # Unions tested, named first * len(faces) + second by the pieces' first triangles: those that
    # failed and those that passed, until one of the two pieces changes.
    refused = np.zeros(0, dtype=np.int64)
    passed = np.zeros(0, dtype=np.int64)
    m = len(piece)
    for _ in range(MERGE_ROUNDS):
        count = np.bincount(piece, minlength=pieces)
        start = np.cumsum(count) - count
        # The stable sort of the piece numbers is one answer whatever their type; as 16-bit ones
        # numpy sorts them by radix (a fifth of the time of int64's on the bunny).
        order = np.argsort(piece.astype(np.uint16) if pieces <= 1 << 16 else piece, kind="stable")
        head = order[start]  # each piece's first triangle: a name that survives renumbering
        a, b, shared = side_a, side_b, edges
        name = head[a] * m + head[b]
        keep = (count[a] + count[b] <= MERGE_MAX_TRIANGLES) & ~np.isin(name, refused)
        a, b, shared, name = a[keep], b[keep], shared[keep], name[keep]
        if not len(a):
            break
        every = np.arange(pieces, dtype=np.int64)
        chosen = np.zeros(len(a), dtype=bool)
        chosen[_first_of_each(a, b, shared) % len(a)] = True  # the pairs some piece proposes
        chosen &= ~np.isin(name, passed)
        test = np.flatnonzero(chosen)
        fine = _union_planarity(normals, areas, weighted, piece, pieces, a[test], b[test], order, start, count)
        refused = np.union1d(refused, name[test[~fine]])
        passed = np.union1d(passed, name[test[fine]])
        good = np.isin(name, passed)
        a, b, shared = a[good], b[good], shared[good]
        if not len(a):
            continue
        # A matching of the passing unions: pairs that are each other's first merge, the pairs of
        # pieces not yet matched tried again until none is left.
        matched_a, matched_b = [], []
        while len(a):
            best = every.copy()
            first = _first_of_each(a, b, shared)
            best[np.concatenate([a, b])[first]] = np.concatenate([b, a])[first]
            mutual = (best[a] == b) & (best[b] == a)
            matched_a.append(a[mutual])
            matched_b.append(b[mutual])
            taken = np.zeros(pieces, dtype=bool)
            taken[a[mutual]] = taken[b[mutual]] = True
            free = ~(taken[a] | taken[b])
            a, b, shared = a[free], b[free], shared[free]
        a, b = np.concatenate(matched_a), np.concatenate(matched_b)
        target = every.copy()
        target[b] = a
        changed = np.concatenate([head[a], head[b]])
        refused = refused[~(np.isin(refused // m, changed) | np.isin(refused % m, changed))]
        passed = passed[~(np.isin(passed // m, changed) | np.isin(passed % m, changed))]
        # b > a: the merged piece's first triangle is a's, so the order of the first triangles stays.
        used = np.ones(pieces, dtype=bool)
        used[b] = False
        number = np.cumsum(used) - 1
        piece = number[target[piece]]
        pieces = int(used.sum())
        # The neighbours of the merged pieces: each pair renamed, those now one piece dropped, the
        # shared edges of pairs now the same summed.
        p, q = number[target[side_a]], number[target[side_b]]
        lo, hi = np.minimum(p, q), np.maximum(p, q)
        apart = lo != hi
        pair, inverse = np.unique(lo[apart] * pieces + hi[apart], return_inverse=True)
        edges = np.bincount(inverse, weights=edges[apart], minlength=len(pair)).astype(np.int64)
        side_a, side_b = pair // pieces, pair % pieces
    return piece, pieces


def _first_of_each(a: np.ndarray, b: np.ndarray, shared: np.ndarray) -> np.ndarray:
    """Indices into concatenate([a, b]) (pair k as seen from a[k], and k + len(a) from b[k]) of each
    piece's first pair: the most shared edges, then the lower other piece."""
    x, y, w = np.concatenate([a, b]), np.concatenate([b, a]), np.concatenate([shared, shared])
    ranked = np.lexsort((y, -w, x))
    lead = np.ones(len(ranked), dtype=bool)
    lead[1:] = x[ranked][1:] != x[ranked][:-1]
    return ranked[lead]


def _pieces(points: np.ndarray, faces: np.ndarray, weighted: np.ndarray | None = None):
    """(piece of each triangle, projected). :func:`partition` with ``planar`` finds the
    near-planar parts (down to :data:`PLANAR_TRIANGLES` triangles). Where the partitions of
    :data:`PART_TRIANGLES` that are not made only of such parts hold more than
    :data:`LEFTOVER_SHARE` of the triangles (a rough scan), every near-planar part is projected,
    merged with its neighbours while the union stays near-planar (:func:`_merge_planar`), and what
    they leave of each partition is a piece for xatlas. Otherwise a partition made only of
    near-planar parts is projected, each part a piece, and every other partition goes to xatlas
    whole. xatlas's pieces come first (in partition order), then the ``projected`` ones (by first
    triangle)."""
    rest, xatlas_pieces, finish = _pieces_in_two(points, faces, weighted)
    inside, part, projected = finish()
    piece = rest.copy()
    piece[inside] = xatlas_pieces + part
    return piece, projected


def _pieces_in_two(points: np.ndarray, faces: np.ndarray, weighted: np.ndarray | None = None):
    """:func:`_pieces` in two steps, so that xatlas can chart its pieces while the near-planar
    ones are merged: (rest, xatlas_pieces, finish). ``rest`` is the piece of each triangle left
    to xatlas (read where a triangle is not projected), ``xatlas_pieces`` their number, and
    ``finish()`` gives (inside: the projected triangles, ascending; their pieces numbered from 0;
    projected), the merge made there. The merge never moves a triangle between xatlas and the
    projection, so xatlas's pieces are known before it."""
    if weighted is None:
        weighted = cross_rows(np.asarray(points, dtype=np.float64), faces)
    leaf, flat, group = partition(points, faces, PLANAR_TRIANGLES, planar=True, group_limit=PART_TRIANGLES, weighted=weighted)
    on_plane = flat[leaf]
    rest = np.zeros(len(faces), dtype=np.int64)
    merge = False
    if not on_plane.all():
        mixed = np.zeros(int(group.max()) + 1, dtype=bool)
        mixed[group[~on_plane]] = True
        in_mixed = mixed[group]
        merge = int(in_mixed.sum()) > LEFTOVER_SHARE * len(faces)
        if not merge:
            on_plane &= ~in_mixed
        rest = (np.cumsum(mixed) - 1)[group]
    xatlas_pieces = int(rest[~on_plane].max()) + 1 if not on_plane.all() else 0
    inside = np.flatnonzero(on_plane)

    def finish():
        used = np.zeros(len(flat), dtype=bool)
        used[leaf[inside]] = True
        part = (np.cumsum(used) - 1)[leaf[inside]]
        projected = int(used.sum())
        if merge:
            part, projected = _merge_planar(faces[inside], weighted[inside], part, projected)
        return inside, part, projected

    rest[inside] = -1  # not xatlas's
    return rest, xatlas_pieces, finish


def _plane_basis(normal: np.ndarray):
    """(k, 3) t and (k, 3) b with (t, b, normal) a right-handed orthonormal basis for each unit
    normal, continuous except where the normal's z changes sign (Duff et al.'s branchless
    construction)."""
    x, y, z = normal[:, 0], normal[:, 1], normal[:, 2]
    sign = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    t = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=1)
    u = np.stack([b, sign + y * y * a, -y], axis=1)
    return t, u


def project_charts(points: np.ndarray, keys: np.ndarray, faces: np.ndarray, n: int):
    """Chart pieces by projection onto the plane of each piece's mean normal.

    keys: the pieces' vertices as piece * n + input vertex, ascending; faces: (f, 3) into keys,
    grouped by piece. Returns (vertex_map into the input, faces, uvs) as chart_chunk does: each
    chart scaled to the 3D area of its triangles, laid out apart from the others, and a
    triangle that overlaps others of its chart (a projection folding over itself) cut out as a
    piece of its own (docs/unwrap.md, "Overlaps")."""
    vertex = keys % n
    vertex_piece = keys // n
    first = int(vertex_piece[0])
    vertex_piece = vertex_piece - first
    pieces = int(vertex_piece[-1]) + 1
    p = np.asarray(points, dtype=np.float64)
    face_piece = vertex_piece[faces[:, 0]]
    weighted = cross_rows(p[vertex], faces)
    mean = _mean_normals(weighted, face_piece, pieces)
    t, b = _plane_basis(mean)
    corner = p[vertex]
    uvs = np.stack([dot(corner, t[vertex_piece]), dot(corner, b[vertex_piece])], axis=1)
    # Each chart at the scale of its 3D surface: the same UV area as 3D area.
    _, areas = _unit_normals(weighted)
    d1, d2 = uvs[faces[:, 1]] - uvs[faces[:, 0]], uvs[faces[:, 2]] - uvs[faces[:, 0]]
    flat = 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    total = np.bincount(face_piece, weights=areas, minlength=pieces)
    covered = np.bincount(face_piece, weights=flat, minlength=pieces)
    scale = np.sqrt(np.where(covered > 0.0, total / np.where(covered > 0.0, covered, 1.0), 1.0))
    uvs *= scale[vertex_piece, None]
    # Each edge-connected component of a piece its own chart, with vertices of its own: xatlas's
    # pack finds charts by shared edges, and a vertex shared by two components (a median split
    # leaves triangles touching by a corner) went with one of them, tearing the other's triangle
    # across the atlas (1.1M-triangle bunny: 4 triangles, 254 texel centres covered twice).
    chart = _edge_components(faces)
    first_vertex, corner_vertex = _chart_vertices(chart, faces, len(vertex))
    old = faces.ravel()[first_vertex]
    faces = corner_vertex.reshape(-1, 3)
    vertex, vertex_piece, uvs = vertex[old], vertex_piece[old], uvs[old]
    vertex_chart = chart[first_vertex // 3]
    # Laid out and screened in batches of whole pieces (about _SCREEN_TRIANGLES triangles): the
    # screen's temporaries stay those of a batch (charts lie apart either way, so the same cuts).
    piece_faces = np.bincount(face_piece, minlength=pieces)
    batch = (np.cumsum(piece_faces) - piece_faces) // _SCREEN_TRIANGLES
    bounds = np.concatenate([np.flatnonzero(np.diff(batch)) + 1, [pieces]])
    vertex_start = np.searchsorted(vertex_piece, np.concatenate([[0], bounds]))
    face_start = np.searchsorted(face_piece, np.concatenate([[0], bounds]))
    maps, all_faces, all_uvs = [], [], []
    offset = 0
    for k in range(len(bounds)):
        v0, v1, f0, f1 = vertex_start[k], vertex_start[k + 1], face_start[k], face_start[k + 1]
        chart0 = vertex_chart[v0]
        batch_uvs, batch_faces, copied = _lay_out_and_repair(
            uvs[v0:v1], faces[f0:f1] - v0, chart[f0:f1] - chart0, vertex_chart[v0:v1] - chart0
        )
        batch_vertex = vertex[v0:v1]
        maps.append(np.concatenate([batch_vertex, batch_vertex[copied]]))
        all_faces.append(batch_faces + offset)
        all_uvs.append(batch_uvs)
        offset += len(batch_uvs)
    return np.concatenate(maps), np.concatenate(all_faces), np.concatenate(all_uvs)


def _chart_vertices_compiled(chart: np.ndarray, faces: np.ndarray, n: int):
    """_chart_vertices compiled (tangentbake/_unwrap.c: the triangles grouped by chart, each chart's
    vertices marked, collected and sorted), the same arrays."""
    corners = np.zeros(faces.size, dtype=np.int64)
    inverse = np.zeros(faces.size, dtype=np.int64)
    if len(faces) == 0:
        return corners, inverse
    count = native().unwrap_classes(
        np.ascontiguousarray(chart, dtype=np.int64), np.ascontiguousarray(faces, dtype=np.int64), int(n), corners, inverse
    )
    return corners[:count].copy(), inverse


@twin(_chart_vertices_compiled)
def _chart_vertices(chart: np.ndarray, faces: np.ndarray, n: int):
    """(first, inverse): the classes of the corners' keys chart * n + vertex (chart numbers below
    the number of triangles, vertices below n) in ascending order, as arrays.classes gives them:
    each chart's vertices of its own."""
    return classes((chart[:, None] * n + faces).ravel())


def _edge_components_compiled(faces: np.ndarray) -> np.ndarray:
    """_edge_components compiled (tangentbake/_unwrap.c: union-find over the triangles of each
    edge, found by grouping the edges by lower vertex instead of sorting them, each set's root
    its smallest triangle), the same numbers."""
    component = np.zeros(len(faces), dtype=np.int64)
    if len(faces):
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        native().unwrap_components(faces, int(faces.max()) + 1, component)
    return component


@twin(_edge_components_compiled)
def _edge_components(faces: np.ndarray) -> np.ndarray:
    """(f,) component of each triangle, triangles joined by a shared edge (both corners the same
    vertices), numbered by their first triangle.

    Whole-array label hooking with pointer jumping: every triangle points to a smaller one of
    its component until each points to the component's first triangle (integers only, so the
    same answer on every machine; scipy's connected components cost its import, 0.3 s of a
    bunny's bake)."""
    f = len(faces)
    rows, cols = _triangle_pairs(faces)
    parent = np.arange(f, dtype=np.int64)
    while len(rows):
        lo = np.minimum(parent[rows], parent[cols])
        hi = np.maximum(parent[rows], parent[cols])
        apart = lo != hi
        if not apart.any():
            break
        # Each root met by a smaller one points to the smallest it meets (every label points to a
        # smaller or equal one, so no cycle), then every triangle jumps to its root.
        np.minimum.at(parent, hi[apart], lo[apart])
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
        keep = apart
        rows, cols = rows[keep], cols[keep]
    # The roots are the components' first triangles: numbered in that order.
    root = np.zeros(f, dtype=bool)
    root[parent] = True
    return (np.cumsum(root) - 1)[parent]


# Triangles of projected charts screened for overlaps together (project_charts).
_SCREEN_TRIANGLES = 65_536


def _lay_out_and_repair(uvs: np.ndarray, faces: np.ndarray, face_piece: np.ndarray, vertex_piece: np.ndarray):
    """Projected charts (pieces numbered from 0) laid out apart in shelves (rows of charts side
    by side), rounded to a grid and repaired where they overlap themselves: (uvs, faces, copied)
    as :func:`separate_overlaps` gives them."""
    pieces = int(vertex_piece[-1]) + 1
    low = np.full((pieces, 2), np.inf)
    high = np.full((pieces, 2), -np.inf)
    for axis in range(2):
        np.minimum.at(low[:, axis], vertex_piece, uvs[:, axis])
        np.maximum.at(high[:, axis], vertex_piece, uvs[:, axis])
    size = high - low
    gap = float(np.max(size)) * 0.01 + 1e-9
    width = size[:, 0] + gap
    row_length = math.sqrt(float(np.cumsum(width * (size[:, 1] + gap))[-1]))
    start = np.cumsum(width) - width
    row = np.floor(start / row_length).astype(np.int64)
    rows = int(row[-1]) + 1
    row_first = np.searchsorted(row, np.arange(rows))
    row_height = np.maximum.reduceat(size[:, 1] + gap, row_first)
    row_y = np.cumsum(row_height) - row_height
    shift = np.stack([start - start[row_first][row], row_y[row]], axis=1) - low
    uvs = uvs + shift[vertex_piece]
    # Rounded to a grid of 2^24 steps over the layout (finer than the float32 the pack takes), on
    # which the overlap screen's orientations are exact in float64 (_orientation_on_grid).
    step = float(np.ldexp(1.0, int(np.frexp(float(np.max(uvs)) + 1e-300)[1]) - 24))
    uvs = np.round(uvs / step) * step
    uvs, faces, copied, _ = separate_overlaps(uvs, faces, face_piece)
    return uvs, faces, copied


# How far outside [0, 1] a UV may come back before it counts as a broken atlas (float32 rounding).
_UV_SLACK = 1e-6
# The mean UV triangle area the charts are scaled to for the pack (a power of two near it).
_GROW_AREA = 1e-5


def _surface_area(points: np.ndarray, faces: np.ndarray) -> float:
    """Total area of the triangles, summed in index order (a cumulative sum is sequential on
    every processor, where the order of numpy's sum depends on its SIMD kernels)."""
    p = points.astype(np.float64)
    a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    e1, e2 = b - a, c - a
    x = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    y = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    z = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    area = np.cumsum(0.5 * np.sqrt(x * x + y * y + z * z))
    return float(area[-1]) if len(area) else 0.0


def _longest_edge(points: np.ndarray, faces: np.ndarray) -> float:
    """The longest edge of the triangles (any dimension: 2D UVs or 3D positions)."""
    corners = np.asarray(points, dtype=np.float64)[faces]
    edges = corners - np.roll(corners, 1, axis=1)
    return float(np.sqrt(np.max(np.sum(edges * edges, axis=2), initial=0.0)))


def chart_chunk(meshes: list) -> tuple[list, int]:
    """Chart partitions with xatlas, each as a mesh of its own in one atlas.

    meshes: [(positions (v, 3) float32, faces (f, 3) uint32)]. Returns ([(vertex_map (k,)
    int64 into that mesh's positions, faces (f, 3) int64 into the k chart vertices, uvs (k, 2)
    float64)], charts): the UVs of each chart at the scale of its 3D surface (a UV area of 1 is
    a 3D area of 1), its place in this atlas irrelevant, for the joint pack. Runs in a worker
    process; a function of its argument only."""
    import xatlas

    area = 0.0
    for points, faces in meshes:
        area += _surface_area(points, faces.astype(np.int64))
    atlas = xatlas.Atlas()
    for points, faces in meshes:
        atlas.add_mesh(points, faces)
    chart_options = xatlas.ChartOptions()
    # One pass of chart growing, no re-seeding iterations: 40 % less charting time, same
    # stretch, more charts on scans (docs/unwrap.md, "Charting on all cores").
    chart_options.max_iterations = 0
    pack_options = xatlas.PackOptions()
    pack_options.resolution = 0
    # At most _RESOLUTION texels along the longest 3D edge (charts keep their 3D lengths): it
    # never binds on a real surface, but a surface collapsed in float32 beside long slivers has
    # next to no area, and the density from the area alone made xatlas pack for minutes.
    longest = max(_longest_edge(points, faces.astype(np.int64)) for points, faces in meshes)
    density = math.sqrt(_CHUNK_TEXELS * len(meshes) / area) if area > 0 else 1.0
    pack_options.texels_per_unit = min(density, _RESOLUTION / max(longest, 1e-30))
    pack_options.padding = 1
    pack_options.bilinear = False
    pack_options.rotate_charts = False
    pack_options.rotate_charts_to_axis = False
    atlas.generate(chart_options, pack_options)
    # xatlas returns UVs divided by the atlas size; times the size over texels per unit is the
    # chart at its 3D scale (xatlas scales every chart to its surface area before packing).
    with np.errstate(invalid="ignore", divide="ignore"):  # an atlas of nothing: NaN, refused later
        scale = np.array([atlas.width, atlas.height], dtype=np.float64) / float(atlas.texels_per_unit)
    result = []
    for index in range(len(meshes)):
        mesh_map, mesh_faces, mesh_uvs = atlas[index]
        mesh_faces = np.asarray(mesh_faces, dtype=np.int64).reshape(-1, 3)
        chart = np.asarray(atlas.get_mesh_vertex_assignment(index)[1], dtype=np.int64)
        result.append(
            (
                np.asarray(mesh_map, dtype=np.int64),
                mesh_faces,
                np.asarray(mesh_uvs, dtype=np.float64).reshape(-1, 2) * scale,
                chart[mesh_faces[:, 0]] if len(mesh_faces) else np.zeros(0, dtype=np.int64),
            )
        )
    # Triangles that fold over their chart or overlap it elsewhere become charts of their own
    # (docs/unwrap.md, "Overlaps"), tested on the chunk's meshes together (one xatlas atlas: its charts
    # lie apart) in their layout here; the joint pack then lays the pieces apart.
    vertex_base = np.cumsum([0] + [len(item[2]) for item in result])
    all_uvs = np.concatenate([item[2] for item in result])
    all_faces = np.concatenate([item[1] + vertex_base[k] for k, item in enumerate(result)])
    if len(all_faces) and np.isfinite(all_uvs).all():
        chart = classes(np.concatenate([item[3] for item in result]))[1]  # numbered from 0
        all_uvs, all_faces, copied, _ = separate_overlaps(all_uvs, all_faces, chart)
        if len(copied):
            # Each copy joins the mesh of the vertex it copies.
            owner = np.searchsorted(vertex_base, copied, side="right") - 1
            face_start = np.cumsum([0] + [len(item[1]) for item in result])
            rebuilt = []
            for k, (mesh_map, _, _, _) in enumerate(result):
                mine = np.flatnonzero(owner == k)
                number = np.full(len(all_uvs), -1, dtype=np.int64)
                own = np.arange(vertex_base[k], vertex_base[k + 1])
                number[own] = own - vertex_base[k]
                number[len(all_uvs) - len(copied) + mine] = len(own) + np.arange(len(mine))
                faces_k = number[all_faces[face_start[k] : face_start[k + 1]]]
                uvs_k = np.concatenate([all_uvs[own], all_uvs[len(all_uvs) - len(copied) + mine]])
                rebuilt.append((np.concatenate([mesh_map, mesh_map[copied[mine] - vertex_base[k]]]), faces_k, uvs_k))
            return rebuilt, int(atlas.chart_count)
    return [item[:3] for item in result], int(atlas.chart_count)


def _pack_here(uvs: np.ndarray, faces: np.ndarray, resolution: int, area: float, create_image: bool = False):
    """The xatlas atlas (as a :class:`Packed`) of charts given as one UV mesh (chart_chunk's UVs, charts sharing no
    vertex), packed with 4 texels between charts at the texels per unit xatlas itself estimates
    for ``resolution`` from the 3D ``area`` (so the layout is the one packing the 3D meshes
    would give); the atlas grows past ``resolution`` where the charts need it."""
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_uv_mesh(np.ascontiguousarray(uvs, dtype=np.float32), np.ascontiguousarray(faces, dtype=np.uint32))
    pack_options = xatlas.PackOptions()
    pack_options.resolution = 0
    # No triangle longer than the atlas: where the 3D area says nothing about the charts' size
    # (a surface collapsed in float32 beside long slivers), the density from the area alone made
    # a chart millions of texels long and xatlas's packer crashed. It never binds otherwise.
    longest = max(_longest_edge(uvs, np.asarray(faces, dtype=np.int64)), 1e-30)
    pack_options.texels_per_unit = min(math.sqrt(resolution * resolution * _FILL / area), resolution / longest)
    pack_options.padding = _PADDING
    # Neither the texel bilinear filtering reads around a chart (the 4 texels of padding are
    # wider) nor 90° turns of charts (rotate_charts_to_axis already lays each along its hull):
    # together they were half of the pack's time (1.1M triangles: 6.2 s -> 3.4 s) and cost no
    # utilization (0.468 -> 0.474).
    pack_options.bilinear = False
    pack_options.rotate_charts = False
    pack_options.create_image = create_image
    atlas.generate(xatlas.ChartOptions(), pack_options)
    return Packed(atlas, create_image)


class Packed:
    """What :func:`pack` keeps of an xatlas atlas (it is made in the atlas child and pickled):
    ``atlas_count``, ``chart_count``, ``width``, ``height``, ``packed[0]`` (vertex map, faces,
    UVs of the one UV mesh) and, when asked for, ``chart_image``."""

    def __init__(self, atlas, create_image: bool):
        self.atlas_count = int(atlas.atlas_count)
        self.chart_count = int(atlas.chart_count)
        self.width, self.height = int(atlas.width), int(atlas.height)
        self.mesh = tuple(np.asarray(a).copy() for a in atlas[0])
        self.chart_image = np.asarray(atlas.chart_image).copy() if create_image else None

    def __getitem__(self, index: int):
        if index != 0:
            raise IndexError(index)
        return self.mesh


def pack(uvs: np.ndarray, faces: np.ndarray, resolution: int, area: float, create_image: bool = False) -> Packed:
    """_pack_here's :class:`Packed` atlas, made in the atlas child (unwrap_workers.call): the
    xatlas atlas of charts given as one UV mesh, packed with 4 texels between charts."""
    status, value = unwrap_workers.call("pack", (uvs, faces, resolution, area, create_image), run_task)
    if status == "input":
        raise InputError(None, value)
    return value


def _chart_all(chunks: list, workers: int, advance):
    """A function giving chart_chunk of every chunk, in chunk order: from one forked copy or
    the atlas child (a copy is at work from this call on, beside whatever the caller does before
    calling the function), or on ``workers`` child processes (unwrap_workers), when called.
    ``advance(triangles)`` after each chunk is done."""
    workers = min(workers, len(chunks))
    weights = [sum(len(faces) for _, faces in chunk) for chunk in chunks]
    if workers <= 1:
        answers = unwrap_workers.call_many([("chart", chunk) for chunk in chunks], run_task)

        def collect() -> list:
            results = []
            for (status, value), weight in zip(answers, weights):
                if status == "input":
                    raise InputError(None, value)
                results.append(value)
                advance(weight)
            return results

        return collect

    def in_children() -> list:
        results = unwrap_workers.in_children(
            [("chart", chunk, weight) for chunk, weight in zip(chunks, weights)], workers, advance, run_task
        )
        for result in results:
            if isinstance(result, InputError):
                raise result
        return results

    return in_children


def _vertex_keys_compiled(piece: np.ndarray, faces: np.ndarray, n: int):
    """_vertex_keys compiled (tangentbake/_unwrap.c: one piece at a time, its vertices marked and
    sorted), the same arrays."""
    piece = np.ascontiguousarray(piece, dtype=np.int64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    keys = np.zeros(3 * len(faces), dtype=np.int64)
    local = np.zeros((len(faces), 3), dtype=np.int64)
    count = native().unwrap_local(piece, faces, int(n), keys, local) if len(faces) else 0
    return keys[:count], local


@twin(_vertex_keys_compiled)
def _vertex_keys(piece: np.ndarray, faces: np.ndarray, n: int):
    """(keys piece * n + vertex of the pieces' vertices, ascending; (f, 3) each corner's place
    among them) for faces grouped by ``piece`` (ascending), vertices below ``n``."""
    keys = piece[:, None] * n + faces
    first, local = classes(keys.ravel())  # np.unique's answer, 3-6x faster (arrays.classes)
    return keys.ravel()[first], local.reshape(-1, 3)


def _local_vertices(piece: np.ndarray, faces: np.ndarray, pieces: int, n: int):
    """Faces grouped by piece (``piece`` ascending) with each piece's vertices numbered locally,
    in one pass over key = piece * n + vertex: (keys of the vertices, ascending; faces (f, 3)
    into them; each piece's first vertex and first face, for ``pieces`` pieces from 0)."""
    unique_keys, local = _vertex_keys(piece, faces, n)
    vertex_start = np.searchsorted(unique_keys // n, np.arange(pieces + 1))
    face_start = np.searchsorted(piece, np.arange(pieces + 1))
    return unique_keys, local, vertex_start, face_start


def unwrap(positions, faces, report: dict | None = None, workers: int | None = None):
    """Generate a UV atlas.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int
    workers : processes that chart partitions at the same time (default 1: the atlas child,
        where xatlas runs its own threads); the atlas is the same for any number. More worker
        processes (as for :func:`unwrap_many`) are opt-in: they measured no faster than
        xatlas's own threads on 2 cores. xatlas never runs in the caller's process
        (unwrap_workers: a crash inside it is survived).

    Returns
    -------
    uvs : (k, 2) float64 in [0, 1], glTF convention (v = 0 at the image top)
    faces : (m, 3) int64, same triangle order, indices into the k output vertices
    vertex_map : (k,) int64, the input vertex each output vertex was made from

    report, when given, receives the atlas quality: charts, partitions, resolution,
    utilization, stretch (docs/unwrap.md, "Quality report").
    """
    try:
        import xatlas  # noqa: F401 (fail here, before any worker starts)
    except ImportError as error:
        raise MissingDependency("xatlas", "UV unwrapping") from error
    from ..io import progress

    positions = np.asarray(positions, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if positions.ndim != 2 or positions.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"unwrap needs (n, 3) positions and (m, 3) faces, got {positions.shape} and {faces.shape}")
    if len(faces) == 0:
        raise InputError(None, "unwrap: mesh has no triangles")
    if faces.min() < 0 or faces.max() >= len(positions):
        raise InputError(None, "unwrap: face indices out of range")
    if not np.isfinite(positions).all():
        raise InputError(None, "unwrap: non-finite positions")
    unwrap_workers.prestart()  # xatlas's process starts while the partition is made

    referenced = np.zeros(len(positions), dtype=bool)
    referenced[faces] = True
    used = positions[referenced]
    low, high = used.min(axis=0), used.max(axis=0)
    extent = float(np.max(high - low))
    scaled = ((positions - (low + high) / 2.0) / (extent if extent > 0 else 1.0)).astype(np.float32)

    # xatlas divides by its atlas size: a mesh whose triangles all have zero area (as xatlas sees
    # them, in float32) gets NaN UVs. Such triangles are left out of what xatlas is given and
    # get UVs afterwards; a mesh with nothing else is refused.
    weighted = cross_rows(scaled.astype(np.float64), faces)  # the partition's too, for the triangles kept
    flat = _zero_area(weighted)
    if flat.all():
        raise InputError(
            None,
            f"unwrap: all {len(faces)} triangles have zero area (coincident or collinear corners); there is nothing to unwrap",
        )
    good = faces[~flat]

    # Charting is most of the time; the joint pack, which cannot report progress, about a fifth.
    with progress.task("unwrap", total=1.25 * len(good)) as bar:
        rest, xatlas_pieces, finish = _pieces_in_two(scaled, good, weighted[~flat])
        del weighted
        n = len(positions)
        # xatlas's faces grouped by piece (stable: face order inside each), and each piece's
        # vertices numbered locally in one pass: key = piece * n + vertex.
        to_xatlas = np.flatnonzero(rest >= 0)
        x_order = to_xatlas[np.argsort(rest[to_xatlas], kind="stable")]
        x_unique, x_local, x_vertex_start, x_face_start = _local_vertices(rest[x_order], good[x_order], xatlas_pieces, n)
        meshes = []
        for k in range(xatlas_pieces):
            vertices = x_unique[x_vertex_start[k] : x_vertex_start[k + 1]] - k * n
            meshes.append(
                (
                    np.ascontiguousarray(scaled[vertices]),
                    (x_local[x_face_start[k] : x_face_start[k + 1]] - x_vertex_start[k]).astype(np.uint32),
                )
            )
        chunks = [meshes[k : k + CHUNK_PARTS] for k in range(0, len(meshes), CHUNK_PARTS)]
        charted = _chart_all(chunks, 1 if workers is None else int(workers), bar.advance)
        # While xatlas charts its pieces (in a forked copy, on the other core): the near-planar
        # pieces merged and projected.
        inside, part, projected = finish()
        p_sorted = np.argsort(part, kind="stable")
        p_order = inside[p_sorted]
        by_part = np.concatenate([x_order, p_order])
        parts = xatlas_pieces + projected
        if projected:
            p_unique, p_local, _, _ = _local_vertices(xatlas_pieces + part[p_sorted], good[p_order], 0, n)
            flat_vertex, flat_faces, flat_uvs = project_charts(scaled, p_unique, p_local, n)
            bar.advance(len(p_order))
        charted = charted()

        # One UV mesh of every chart at its 3D scale, packed once: the atlas xatlas would have
        # made of all partitions together, with the charting spread over processes.
        maps, chart_faces, chart_uvs = [], [], []
        offset = 0
        for k, (mesh_map, mesh_faces, mesh_uvs) in enumerate(item for result, _ in charted for item in result):
            maps.append(x_unique[x_vertex_start[k] + mesh_map] - k * n if len(mesh_map) else mesh_map)
            chart_faces.append(mesh_faces + offset)
            chart_uvs.append(mesh_uvs)
            offset += len(mesh_map)
        if projected:
            maps.append(flat_vertex)
            chart_faces.append(flat_faces + offset)
            chart_uvs.append(flat_uvs)
        chart_vertex = np.concatenate(maps)
        joined_faces = np.concatenate(chart_faces)
        chart_uvs = np.concatenate(chart_uvs)
        _check_finite(chart_uvs)
        resolution = atlas_resolution(projected + sum(count for _, count in charted))
        # xatlas's pack takes a UV triangle of area below float32's epsilon (1.2e-7) for a
        # degenerate one and leaves its vertices out of every chart (at the atlas corner): the
        # 1.1M-triangle bunny's projected charts at their 3D scale had such triangles, whose
        # corners then tore across the atlas (254 texel centres covered twice at 1024²). So the
        # charts are scaled up by a power of two (exact; the texels per unit scale with it) to a
        # mean triangle area of about _GROW_AREA. (To a mean of 1, xatlas returned UVs up to 2.8.)
        area = _surface_area(scaled, good)
        grow = max(1.0, float(np.ldexp(1.0, int(np.frexp(math.sqrt(_GROW_AREA * len(good) / area))[1])))) if area > 0 else 1.0
        atlas = pack(chart_uvs * grow, joined_faces, resolution, area * grow * grow)
        bar.advance(0.25 * len(good))
    mesh_map, mesh_faces, mesh_uvs = atlas[0]
    vertex_map = chart_vertex[np.asarray(mesh_map, dtype=np.int64)]
    uvs = np.asarray(mesh_uvs, dtype=np.float64).reshape(-1, 2)
    good_faces = np.zeros_like(good)
    packed_faces = np.asarray(mesh_faces, dtype=np.int64).reshape(-1, 3)
    if len(packed_faces) == len(good):
        good_faces[by_part] = packed_faces
    if report is not None:
        report.update(charts=int(atlas.chart_count), partitions=parts, projected=projected, resolution=resolution)
    if int(atlas.atlas_count) != 1:
        raise InputError(None, f"unwrap: xatlas packed the charts into {int(atlas.atlas_count)} atlases instead of one")
    if (
        len(packed_faces) != len(good)
        or len(uvs) != len(vertex_map)
        or good_faces.size == 0
        or good_faces.min() < 0
        or good_faces.max() >= len(vertex_map)
        or not np.array_equal(vertex_map[good_faces], good)
    ):
        # The contract (same triangle order, vertex_map into the input) is what every later
        # stage relies on; refuse rather than hand on a reordered mesh.
        raise InputError(None, "unwrap: xatlas returned the triangles in a different order; please report this mesh")
    _check_finite(uvs)
    # float32 normalization can land a hair outside [0, 1]; more than that is a broken atlas.
    if uvs.min() < -_UV_SLACK or uvs.max() > 1.0 + _UV_SLACK:
        raise InputError(None, f"unwrap: xatlas returned UVs outside [0, 1] (from {uvs.min():.6g} to {uvs.max():.6g})")
    uvs = np.clip(uvs, 0.0, 1.0)

    new_faces = np.zeros(faces.shape, dtype=np.int64)
    new_faces[~flat] = good_faces
    if flat.any():
        # Each corner of a left-out triangle takes the first atlas vertex made from its vertex,
        # or a new vertex at UV (0, 0) where xatlas made none (a zero-area triangle shows no
        # texture, and the tangent stage gives it no weight).
        n = len(positions)
        first = np.full(n, len(vertex_map), dtype=np.int64)
        np.minimum.at(first, vertex_map, np.arange(len(vertex_map), dtype=np.int64))
        corners = faces[flat]
        orphans = np.unique(corners[first[corners] == len(vertex_map)])
        first[orphans] = len(vertex_map) + np.arange(len(orphans), dtype=np.int64)
        new_faces[flat] = first[corners]
        vertex_map = np.concatenate([vertex_map, orphans])
        uvs = np.concatenate([uvs, np.zeros((len(orphans), 2))])
    if report is not None:
        report.update(atlas_quality(positions[vertex_map], uvs, new_faces))
    return uvs, new_faces, vertex_map


# The primitives of one asset are unwrapped at the same time, in child processes, when they hold
# at least this many triangles in all: a child's start-up (an interpreter, numpy and xatlas:
# about 0.3 s) is not worth it for less.
MANY_MIN_TRIANGLES = 20_000
# Processes for unwrap_many: None is one per core. A batch worker sets 1 (set_many_workers): its
# files already keep every core busy.
MANY_WORKERS: int | None = None


def set_many_workers(workers: int | None) -> None:
    """The number of processes :func:`unwrap_many` uses from now on (None: one per core)."""
    global MANY_WORKERS
    MANY_WORKERS = workers


def unwrap_many(meshes: list, advance=None) -> list:
    """[unwrap(positions, faces) of each (positions, faces) of ``meshes``], in order, each as
    (uvs, faces, vertex_map, report) or the :class:`InputError` it raised (the caller raises it
    where the serial bake would have).

    With at least two meshes and :data:`MANY_MIN_TRIANGLES` triangles in all, the meshes are
    unwrapped at the same time in child processes (``_unwrap_child.py``), one per core
    (:data:`MANY_WORKERS`) and at most one per mesh, the largest first; otherwise one after
    another here. Not threads: xatlas holds the GIL. Not multiprocessing: a forked child was
    seen to hang in xatlas's thread-pool teardown, and a spawned one re-runs the caller's main
    script. A mesh gives the same bytes in a child as here. ``advance(triangles)`` after each."""
    advance = advance or (lambda triangles: None)
    workers = min(MANY_WORKERS or os.cpu_count() or 1, len(meshes))
    if workers <= 1 or sum(len(faces) for _, faces in meshes) < MANY_MIN_TRIANGLES:
        results = []
        for mesh in meshes:
            status, value = run_task("unwrap", mesh)
            results.append(InputError(None, value) if status == "input" else value)
            advance(len(mesh[1]))
        return results
    return unwrap_workers.in_children([("unwrap", mesh, len(mesh[1])) for mesh in meshes], workers, advance, run_task)


def run_task(kind: str, payload):
    """One task of unwrap_workers ("unwrap", "chart" or "pack"), here: ("ok", the result), or
    ("input", problem) for an InputError (the form a child answers in; InputError itself does
    not pickle)."""
    try:
        if kind == "chart":
            return "ok", chart_chunk(payload)
        if kind == "pack":
            return "ok", _pack_here(*payload)
        report: dict = {}
        return "ok", unwrap(*payload, report=report) + (report,)
    except InputError as error:
        return "input", error.problem


def _check_finite(uvs: np.ndarray) -> None:
    """xatlas answers NaN where float32 cannot tell the corners of a triangle apart: refused."""
    bad = ~finite_rows(uvs)
    if bad.any():
        raise InputError(
            None,
            f"unwrap: xatlas returned non-finite UVs for {int(bad.sum())} of {len(uvs)} vertices "
            "(the mesh's triangles differ too much in size for float32?)",
        )


# Triangles whose areas atlas_quality computes together.
_QUALITY_BLOCK = 1 << 15


def _triangle_areas_compiled(points: np.ndarray, uvs: np.ndarray, faces: np.ndarray):
    """_triangle_areas compiled (tangentbake/_unwrap.c: a triangle at a time, the same
    expressions), the same bits."""
    world, texture = np.zeros(len(faces)), np.zeros(len(faces))
    if len(faces):
        native().unwrap_areas(
            np.ascontiguousarray(points, dtype=np.float64),
            np.ascontiguousarray(uvs, dtype=np.float64),
            np.ascontiguousarray(faces, dtype=np.int64),
            world,
            texture,
        )
    return world, texture


@twin(_triangle_areas_compiled)
def _triangle_areas(points: np.ndarray, uvs: np.ndarray, faces: np.ndarray):
    """(world, texture): each triangle's 3D area (of (k, 3) float64 points) and UV area (of (k, 2)
    float64 uvs), a block of triangles at a time (the temporaries stay in cache: the same values,
    a third less time at 1.1M triangles)."""
    from ..arrays import cross, dot

    m = len(faces)
    world, texture = np.zeros(m), np.zeros(m)
    for s in range(0, m, _QUALITY_BLOCK):
        block = faces[s : s + _QUALITY_BLOCK]
        p0, p1, p2 = points[block[:, 0]], points[block[:, 1]], points[block[:, 2]]
        normal = cross(p1 - p0, p2 - p0)
        world[s : s + _QUALITY_BLOCK] = 0.5 * np.sqrt(dot(normal, normal))
        d1, d2 = uvs[block[:, 1]] - uvs[block[:, 0]], uvs[block[:, 2]] - uvs[block[:, 0]]
        texture[s : s + _QUALITY_BLOCK] = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    return world, texture


def atlas_quality(points: np.ndarray, uvs: np.ndarray, faces: np.ndarray) -> dict:
    """utilization (UV area covered, of the unit square) and area stretch (1 = none) of an atlas
    (each triangle's areas from :func:`_triangle_areas`; the sums over all of them at once)."""
    world, texture = _triangle_areas(np.asarray(points, dtype=np.float64), np.asarray(uvs, dtype=np.float64), faces)
    utilization = float(np.sum(texture))
    usable = (world > 0.0) & (texture > 0.0)
    if not usable.any():
        return {"utilization": round(utilization, 4), "stretch": None}
    world_share = world[usable] / np.sum(world[usable])
    texture_share = texture[usable] / np.sum(texture[usable])
    from .. import fpmath

    mean = float(np.sum(world_share * np.abs(fpmath.log(texture_share / world_share))))
    return {"utilization": round(utilization, 4), "stretch": round(float(fpmath.exp(mean)), 4)}


def _zero_area(weighted: np.ndarray) -> np.ndarray:
    """(m,) bool: triangles whose float32 corners span no area (a repeated or coincident corner,
    or three collinear ones): their :func:`cross_rows`, computed exactly in float64 from the
    float32 values, is zero."""
    return ~((weighted[:, 0] != 0.0) | (weighted[:, 1] != 0.0) | (weighted[:, 2] != 0.0))


# ----------------------------------------------------------------------------- folds and overlaps

# Shewchuk's orient2d error bound (ccwerrboundA): where |det| exceeds it times the sum of the two
# products' magnitudes, the float64 sign of the determinant is the exact one.
_ORIENT_BOUND = (3.0 + 16.0 * 2.0**-53) * 2.0**-53
# Rounds of cutting before every triangle still overlapping another becomes a chart of its own.
_CUT_ROUNDS = 8


def _orientation(px, py, qx, qy, rx, ry) -> np.ndarray:
    """The exact sign (-1, 0 or 1, float64) of the orientation of the points p, q, r: the float64
    determinant where the error bound proves its sign, rational arithmetic for the few too close
    to call (r on p or q is 0 exactly)."""
    left = (qx - px) * (ry - py)
    right = (qy - py) * (rx - px)
    det = left - right
    sign = np.sign(det)
    unsure = np.abs(det) <= _ORIENT_BOUND * (np.abs(left) + np.abs(right))
    if unsure.any():
        unsure &= ~(((rx == px) & (ry == py)) | ((rx == qx) & (ry == qy)))
        if unsure.any():
            unsure = _orientation_on_grid(sign, unsure, (px, py, qx, qy, rx, ry))
        if unsure.any():
            from fractions import Fraction

            for k in np.flatnonzero(unsure).tolist():
                a, b, c, d, e, f = (Fraction(float(v[k])) for v in (px, py, qx, qy, rx, ry))
                exact = (c - a) * (f - b) - (d - b) * (e - a)
                sign[k] = float((exact > 0) - (exact < 0))
    return sign


# Bits a coordinate may span above its row's lowest set bit for the float64 determinant to be exact.
_GRID_BITS = 25


def _orientation_on_grid(sign: np.ndarray, unsure: np.ndarray, coordinates) -> np.ndarray:
    """Settle the ``unsure`` orientations whose six coordinates are integers below 2^25 times
    one power of two (the lowest set bit of any of them): there the differences (below 2^26),
    the products (below 2^52) and their difference are exact in float64, so is its sign.
    Projected charts are rounded to such a grid (:func:`project_charts`), and on a mesh of
    subdivided triangles (exactly collinear midpoints) these were the orientations the
    rational fallback took one by one. Writes ``sign``; returns those still unsure."""
    rows = np.flatnonzero(unsure)
    values = np.stack([np.asarray(c, dtype=np.float64)[rows] for c in coordinates])  # (6, k)
    mantissa, exponent = np.frexp(values)  # value = mantissa * 2^exponent, 0.5 <= |mantissa| < 1
    whole = np.abs(mantissa * 2.0**53).astype(np.int64)
    lowest = whole & -whole  # the lowest set bit of each mantissa (0 for a zero)
    nonzero = whole != 0
    low_bit = np.where(nonzero, exponent - 53 + np.frexp(lowest.astype(np.float64))[1] - 1, np.iinfo(np.int32).max)
    high_bit = np.where(nonzero, exponent, np.iinfo(np.int32).min)
    low, high = low_bit.min(axis=0), high_bit.max(axis=0)
    fits = (high - low <= _GRID_BITS) | ~nonzero.any(axis=0)
    low = np.where(nonzero.any(axis=0), low, 0)
    scaled = np.ldexp(values, -low[None, :])
    px, py, qx, qy, rx, ry = scaled
    det = (qx - px) * (ry - py) - (qy - py) * (rx - px)
    sign[rows[fits]] = np.sign(det[fits])
    still = np.zeros_like(unsure)
    still[rows[~fits]] = True
    return still


def _box_pairs(x: np.ndarray, y: np.ndarray, closed: bool):
    """(i, j) index arrays, i != j, of the shapes (rows of corner coordinates x, y) whose bounding
    boxes meet (with positive area, or touching too where ``closed``), each pair once: collected
    per cell of a uniform grid about the size of a shape and kept only in the cell that holds the
    lower corner of the two boxes' intersection."""
    lx, hx = x.min(axis=1), x.max(axis=1)
    ly, hy = y.min(axis=1), y.max(axis=1)
    m = len(x)
    if m < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    cell = float(np.mean(np.maximum(hx - lx, hy - ly)))
    if not cell > 0.0:
        cell = 1.0
    ox, oy = float(lx.min()), float(ly.min())
    fx = ((lx - ox) / cell).astype(np.int64)
    fy = ((ly - oy) / cell).astype(np.int64)
    sx = ((hx - ox) / cell).astype(np.int64) - fx + 1
    sy = ((hy - oy) / cell).astype(np.int64) - fy + 1
    columns = int((fx + sx).max()) + 1
    count = sx * sy
    shape = np.repeat(np.arange(m, dtype=np.int64), count)
    offset = np.arange(int(count.sum()), dtype=np.int64) - np.repeat(np.cumsum(count) - count, count)
    width = sx[shape]
    key = (fy[shape] + offset // width) * columns + fx[shape] + offset % width
    order = np.argsort(key, kind="stable")
    key, shape = key[order], shape[order]
    starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    sizes = np.diff(np.concatenate([starts, [len(key)]]))
    after = np.repeat(starts + sizes, sizes) - np.arange(len(key)) - 1  # later entries of the same cell
    a = np.repeat(np.arange(len(key)), after)
    b = a + 1 + (np.arange(len(a)) - np.repeat(np.cumsum(after) - after, after))
    i, j = shape[a], shape[b]
    mx, my = np.maximum(lx[i], lx[j]), np.maximum(ly[i], ly[j])
    ux, uy = np.minimum(hx[i], hx[j]), np.minimum(hy[i], hy[j])
    meet = (mx <= ux) & (my <= uy) if closed else (mx < ux) & (my < uy)
    home_x = np.maximum(((mx - ox) / cell).astype(np.int64), np.maximum(fx[i], fx[j]))
    home_y = np.maximum(((my - oy) / cell).astype(np.int64), np.maximum(fy[i], fy[j]))
    keep = meet & (home_y * columns + home_x == key[a])
    return i[keep], j[keep]


def _triangles_meet(x, y, sign, i, j) -> np.ndarray:
    """(k,) bool: the interiors of triangles i and j meet (separating-axis test: apart when an
    edge of one leaves the other wholly on its closed outer side; exact signs)."""
    apart = np.zeros(len(i), dtype=bool)
    for p, q in ((i, j), (j, i)):
        px, py, qx, qy, sp = x[p], y[p], x[q], y[q], sign[p]
        for e in range(3):
            f = (e + 1) % 3
            outside = np.ones(len(p), dtype=bool)
            for v in range(3):
                outside &= _orientation(px[:, e], py[:, e], px[:, f], py[:, f], qx[:, v], qy[:, v]) * sp <= 0.0
            apart |= outside
    return ~apart


def overlapping_pairs(uvs: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k, 2) int64 pairs i < j of triangles (``faces`` into ``uvs``) whose UV interiors meet, in
    ascending order, decided exactly. Triangles of zero UV area cover nothing and are left out;
    a triangle folded over its chart (reversed winding) meets the neighbour across the fold."""
    t = np.asarray(uvs, dtype=np.float64)[faces]
    x, y = np.ascontiguousarray(t[..., 0]), np.ascontiguousarray(t[..., 1])
    sign = _orientation(x[:, 0], y[:, 0], x[:, 1], y[:, 1], x[:, 2], y[:, 2])
    real = np.flatnonzero(sign != 0.0)
    i, j = _box_pairs(x[real], y[real], closed=False)
    i, j = real[i], real[j]
    # Two triangles of the same winding on either side of an edge they share (run in opposite
    # directions) are apart.
    fi, fj = faces[i], faces[j]
    across = np.zeros(len(i), dtype=bool)
    for e in range(3):
        for g in range(3):
            across |= (fj[:, g] == fi[:, (e + 1) % 3]) & (fj[:, (g + 1) % 3] == fi[:, e])
    test = ~(across & (sign[i] == sign[j]))
    i, j = i[test], j[test]
    meet = _triangles_meet(x, y, sign, i, j)
    pairs = np.stack([np.minimum(i[meet], j[meet]), np.maximum(i[meet], j[meet])], axis=1)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))] if len(pairs) else pairs.reshape(0, 2)


def _has_opposite_compiled(a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    """_has_opposite compiled (tangentbake/_unwrap.c: the half-edges grouped by first vertex, each
    looked for among those leaving its end), the same flags."""
    inner = np.zeros(len(a), dtype=bool)
    if len(a):
        native().unwrap_opposite(np.ascontiguousarray(a, dtype=np.int64), np.ascontiguousarray(b, dtype=np.int64), int(k), inner)
    return inner


@twin(_has_opposite_compiled)
def _has_opposite(a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    """(h,) bool: some half-edge runs b[h] -> a[h] (vertices below k); true where a[h] == b[h].
    One sort of the edges, each as its two ends then its direction: a half-edge of direction 0
    has an opposite where its edge's last entry has direction 1, one of direction 1 where its
    first has direction 0 (the order of equal keys does not matter)."""
    h = len(a)
    if h == 0:
        return np.zeros(0, dtype=bool)
    key = (np.minimum(a, b) * k + np.maximum(a, b)) * 2 + (a > b)
    order = np.argsort(key)
    ordered = key[order]
    edge = ordered >> 1
    index = np.arange(h, dtype=np.int64)
    new = np.ones(h, dtype=bool)
    new[1:] = edge[1:] != edge[:-1]
    last = np.ones(h, dtype=bool)
    last[:-1] = new[1:]
    first_of = np.maximum.accumulate(np.where(new, index, 0))
    last_of = np.minimum.accumulate(np.where(last, index, h)[::-1])[::-1]
    direction = ordered & 1
    found = np.where(direction == 0, (ordered[last_of] & 1) == 1, (ordered[first_of] & 1) == 0)
    inner = np.zeros(h, dtype=bool)
    inner[order] = found
    return inner | (a == b)


def suspect_charts(uvs: np.ndarray, faces: np.ndarray, chart: np.ndarray) -> np.ndarray:
    """Sorted chart numbers (``chart`` of each triangle) that may not be one-to-one in UV: a
    cheap exact screen, whole-array. A chart passes when its triangles all wind one way, no two
    of its boundary edges meet (except at a corner they share), and every vertex's fan of
    corners covers the direction of its first edge once (a fan that wraps past a full turn
    covers it twice) with at most one fan start on a boundary. Such a chart is an immersed
    surface whose boundary image is simple: an embedding, so it overlaps nothing of itself.
    (Charts are apart from one another where they come from: one xatlas atlas.)"""
    t = np.asarray(uvs, dtype=np.float64)[faces]
    x, y = np.ascontiguousarray(t[..., 0]), np.ascontiguousarray(t[..., 1])
    sign = _orientation(x[:, 0], y[:, 0], x[:, 1], y[:, 1], x[:, 2], y[:, 2])
    charts = int(chart.max()) + 1 if len(chart) else 0
    bad = np.zeros(charts, dtype=bool)
    # Winding: every triangle of area as its chart's total.
    total = np.bincount(chart, weights=sign, minlength=charts)
    bad[chart[(sign != 0.0) & (sign != np.sign(total)[chart])]] = True
    # Half-edges (a -> b) and whether the opposite one exists (an inner edge).
    a, b = faces.ravel(), np.roll(faces, -1, axis=1).ravel()
    inner = _has_opposite(a, b, max(len(uvs), 1))
    face_of = np.repeat(np.arange(len(faces)), 3)
    # Boundary edges that meet (a shared endpoint index aside): a crossing, a touch or collinear.
    border = np.flatnonzero(~inner & (sign[face_of] != 0.0))
    ex = np.stack([x.ravel()[border], x[:, [1, 2, 0]].ravel()[border]], axis=1)
    ey = np.stack([y.ravel()[border], y[:, [1, 2, 0]].ravel()[border]], axis=1)
    i, j = _box_pairs(ex, ey, closed=True)
    ends_i, ends_j = np.stack([a[border][i], b[border][i]], 1), np.stack([a[border][j], b[border][j]], 1)
    apart_ends = (ends_i[:, :, None] != ends_j[:, None, :]).all(axis=(1, 2))
    i, j = i[apart_ends], j[apart_ends]
    o1 = _orientation(ex[i, 0], ey[i, 0], ex[i, 1], ey[i, 1], ex[j, 0], ey[j, 0])
    o2 = _orientation(ex[i, 0], ey[i, 0], ex[i, 1], ey[i, 1], ex[j, 1], ey[j, 1])
    o3 = _orientation(ex[j, 0], ey[j, 0], ex[j, 1], ey[j, 1], ex[i, 0], ey[i, 0])
    o4 = _orientation(ex[j, 0], ey[j, 0], ex[j, 1], ey[j, 1], ex[i, 1], ey[i, 1])
    cross = (o1 * o2 <= 0.0) & (o3 * o4 <= 0.0)
    bad[chart[face_of[border[i[cross]]]]] = True
    bad[chart[face_of[border[j[cross]]]]] = True
    # Fans. Corner c of face f at vertex v covers, turning counter-clockwise, the directions from
    # its start edge to its end edge, start included (for a triangle winding clockwise the two
    # swap). A fan starts on a boundary where the start edge has no opposite half-edge.
    corner_sign = sign[face_of]
    use = corner_sign != 0.0
    nxt = np.roll(faces, -1, axis=1).ravel()
    prv = np.roll(faces, 1, axis=1).ravel()
    positive = corner_sign > 0.0
    start = np.where(positive, nxt, prv)
    end = np.where(positive, prv, nxt)
    # The start edge: v -> next (its half-edge is this corner's own) or prev -> v (the half-edge
    # before it in the face) for clockwise triangles.
    before = (np.arange(3 * len(faces)) // 3) * 3 + (np.arange(3 * len(faces)) + 2) % 3
    opens = np.where(positive, ~inner, ~inner[before]) & use
    vertex = a
    starts_here = np.bincount(vertex[opens], minlength=len(uvs))
    bad[chart[face_of[opens & (starts_here[vertex] > 1)]]] = True
    # Each vertex's reference: its first boundary-starting corner, else its first corner.
    rank = np.where(opens, 0, 3 * len(faces)) + np.arange(3 * len(faces))
    rank = np.where(use, rank, 6 * len(faces))
    first = np.full(len(uvs), 6 * len(faces), dtype=np.int64)
    np.minimum.at(first, vertex, rank)
    has = first[vertex] < 6 * len(faces)
    reference = start[first[vertex] % (3 * len(faces))]
    u = np.asarray(uvs, dtype=np.float64)
    vx, vy = u[vertex, 0], u[vertex, 1]
    rx, ry = u[reference, 0], u[reference, 1]
    sx, sy, tx, ty = u[start, 0], u[start, 1], u[end, 0], u[end, 1]
    o_start = _orientation(vx, vy, sx, sy, rx, ry)
    o_end = _orientation(vx, vy, tx, ty, rx, ry)
    ahead = (sx - vx) * (rx - vx) + (sy - vy) * (ry - vy) > 0.0  # only where collinear with the start edge
    inside = use & has & (((o_start > 0.0) | ((o_start == 0.0) & ahead)) & (o_end < 0.0))
    covered = np.bincount(vertex[inside], minlength=len(uvs))
    bad[chart[face_of[use & (covered[vertex] > 1)]]] = True
    return np.flatnonzero(bad)


def separate_overlaps(uvs: np.ndarray, faces: np.ndarray, chart: np.ndarray):
    """Cut the triangles that overlap others of their chart out as charts of their own.

    Only charts :func:`suspect_charts` names are tested triangle by triangle
    (:func:`overlapping_pairs`). Of each overlapping pair the triangle in more pairs is cut (the
    later one of a tie); the cut triangles get copies of their vertices (shared among them, so
    neighbours cut together stay one piece, placed by the packer away from the rest) and are
    tested again among themselves, up to :data:`_CUT_ROUNDS` times, after which any still
    overlapping becomes a chart of one triangle. Returns (uvs, faces, copied: the vertex each
    new vertex copies, cut triangles); unchanged arrays where nothing overlaps."""
    suspects = suspect_charts(uvs, faces, chart)
    copied = np.zeros(0, dtype=np.int64)
    if len(suspects) == 0:
        return uvs, faces, copied, 0
    candidates = np.flatnonzero(np.isin(chart, suspects))
    faces = faces.copy()
    cut_total = 0
    away = 2.0 * (float(np.max(np.abs(uvs))) + 1.0)
    for round_index in range(_CUT_ROUNDS + 1):
        pairs = candidates[overlapping_pairs(uvs, faces[candidates])] if len(candidates) > 1 else np.zeros((0, 2), np.int64)
        if len(pairs) == 0:
            break
        count = np.bincount(pairs.ravel(), minlength=len(faces))
        first_cut = count[pairs[:, 0]] > count[pairs[:, 1]]
        cut = np.unique(np.where(first_cut, pairs[:, 0], pairs[:, 1]))
        if round_index == _CUT_ROUNDS:
            cut = np.unique(pairs)
        # New vertices for the cut triangles: one per (old vertex) among them, or one per corner
        # in the last round.
        corners = faces[cut].ravel()
        if round_index == _CUT_ROUNDS:
            old = corners
            new = len(uvs) + np.arange(len(corners), dtype=np.int64)
        else:
            old, inverse = np.unique(corners, return_inverse=True)
            new = len(uvs) + inverse
        faces[cut] = new.reshape(-1, 3)
        source = old
        # Moved away together, each round's pieces past the last: xatlas's pack keeps pieces that
        # touch as one chart, so a piece left in place would be packed where it was.
        uvs = np.concatenate([uvs, uvs[source] + [(round_index + 1) * away, 0.0]])
        copied = np.concatenate([copied, source])
        cut_total += len(cut)
        candidates = cut
    # Copies of copies point to the original vertex.
    base = len(uvs) - len(copied)
    for _ in range(_CUT_ROUNDS + 1):
        deep = copied >= base
        if not deep.any():
            break
        copied = np.where(deep, copied[np.maximum(copied - base, 0)], copied)
    return uvs, faces, copied, cut_total
