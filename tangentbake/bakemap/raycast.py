"""The ray caster of bake-map: the first triangle of a (high-poly) mesh along each of many rays.

The answer for a ray is a pure function of the ray and the triangle set: among every triangle the
triangle test accepts with 0 <= t <= t_max, the one with the smallest t, then the lowest triangle
index. The bounding volume hierarchy only prunes, and it prunes conservatively, so the order in
which a traversal meets the triangles cannot change the answer: the compiled version
(tangentbake/_raycast.c, depth first, one ray or four neighbouring ones at a time, on every core) and the numpy version here
(breadth first over blocks of rays at once) give the same bits, and so does any thread count.

The triangle test is the watertight test of Woop, Benthin and Wald (JCGT 2013): the ray's largest
direction axis becomes z, the triangle's corners are moved to the ray's origin and sheared so the
ray runs along +z, and the three 2D edge functions of the sheared corners decide. An edge shared
by two triangles gives the same edge function in both, up to an exact sign change (the products
are the same pair of roundings), so a ray through a shared edge or vertex is accepted by at least
one of the triangles around it: no ray slips between the triangles of a closed mesh. A rounded
edge function never has the wrong sign (rounding is monotonic), only sometimes zero, and zero
counts as inside, so the test accepts a superset of the exact test on the sheared corners.
docs/reproducibility.md says why this test and this tie rule.

Conservative pruning: the accepted triangles lie within a few units of rounding of the exact
geometry, measured relative to the size of the coordinates and the ray's origin. Every node box
is padded by ``PAD`` times the largest magnitude of its coordinates (plus ``TINY``), and every
ray by ``PAD`` times its origin's largest magnitude, far more than those few units, so a box
never culls a triangle the test accepts; a node is skipped only when its entry distance is
strictly greater than the best t so far (or t_max), so an equal t with a lower index is still
found. This holds for coordinates between about 1e-100 and 1e100 in magnitude (bake meshes are
many orders of magnitude inside it).

The tree: the kept triangles (finite corners and corner sums, a cross product of the edges that
is finite and not exactly zero) in a complete binary tree laid out implicitly (node n has children
2n + 1 and 2n + 2; the leaves, a power of two of them, are the last level, and leaf j holds the
triangles [j·kept // leaves, (j + 1)·kept // leaves) of the leaf order, ``LEAF`` / 2 to ``LEAF`` of them).
:func:`partition` makes the leaf order: every node gives its left half of leaves the triangles of
smallest corner sum on the axis where its triangles' sums spread widest, ties by triangle index.
Only exact comparisons decide it, so it is the same tree on every machine. The boxes are stored as
float32 rounded outward (half the memory the walk reads), once per node and again side by side for
the compiled walk, which tests a node's two children or four grandchildren at once.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .. import kernels
from ..arrays import parallel_map
from ..mesh import triangle_arrays

LEAF = 8  # triangles per leaf (8 rather than 4: about 5% less time per sample, four rays testing a leaf together)
PAD = 64.0 * 2.0**-53  # relative padding of the boxes and of the rays' origins
TINY = 1e-140  # absolute padding of the boxes
NUMPY_BLOCK = 1 << 14  # rays per block of the breadth-first numpy traversal
COMPILED_BLOCK = 1 << 15  # rays per call of the compiled kernel (handed to the threads in turn)
WIDE = True  # the compiled traversal's AVX2 version where the CPU has one (the same bits; off only to test that)


@dataclass(frozen=True, eq=False)
class Bvh:
    """The tree over one mesh's triangles (see the module docstring); built by :func:`build`."""

    nodes: np.ndarray  # (count, 6) float32: padded box of every node, lo xyz then hi xyz, rounded outward
    pairs: np.ndarray  # (leaves - 1, 12) float32: node n's children's boxes side by side (lo x of both, lo y, ..., hi z)
    quads: np.ndarray  # (leaves // 2 - 1, 24) float32: node n's grandchildren's boxes side by side, likewise
    triangles: np.ndarray  # (kept, 9) float64: the corners of the kept triangles, in leaf order
    index: np.ndarray  # (kept,) int64: each kept triangle's index in the input faces
    leaves: int  # leaves of the complete tree (a power of two): leaf j is node leaves - 1 + j
    triangle_count: int  # triangles of the input, kept or not


@dataclass
class Hits:
    triangle: np.ndarray  # (k,) int64, -1 for a miss
    t: np.ndarray  # (k,) float64 (inf for a miss)
    b1: np.ndarray  # (k,) float64 barycentric weight of corner 1 (0 for a miss)
    b2: np.ndarray  # (k,) float64 barycentric weight of corner 2 (corner 0: 1 - b1 - b2)


def _kept(corner) -> np.ndarray:
    """(m,) bool: the triangles that can be hit, from corner[v][axis] (m,) arrays: finite corners, a
    finite corner sum, and a cross product of the edges that is finite (no overflow) and not exactly
    zero (zero-area triangles, coincident corners, exactly collinear ones)."""
    (x0, y0, z0), (x1, y1, z1), (x2, y2, z2) = corner
    with np.errstate(all="ignore"):
        e1x, e1y, e1z = x1 - x0, y1 - y0, z1 - z0
        e2x, e2y, e2z = x2 - x0, y2 - y0, z2 - z0
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        finite = np.isfinite((x0 + x1) + x2) & np.isfinite((y0 + y1) + y2) & np.isfinite((z0 + z1) + z2)
    finite &= np.isfinite(nx) & np.isfinite(ny) & np.isfinite(nz)
    return finite & ((nx != 0.0) | (ny != 0.0) | (nz != 0.0))


def _leaf_count(kept: int) -> int:
    """The power of two of leaves for ``kept`` triangles: the smallest with at most LEAF each."""
    leaves = 1
    while leaves * LEAF < kept:
        leaves *= 2
    return leaves


def _edges(nodes: int, leaves: int, kept: int) -> np.ndarray:
    """The first triangle of each of ``nodes`` equal runs of leaves, then ``kept``: leaf j holds
    the triangles [j·kept // leaves, (j + 1)·kept // leaves) of the leaf order."""
    return np.arange(nodes + 1, dtype=np.int64) * (leaves // nodes) * kept // leaves


def _partition_compiled(sums: np.ndarray, leaves: int) -> np.ndarray:
    """partition compiled (raycast_partition in tangentbake/_raycast.c: a selection per node): the
    top levels split one node at a time, then one subtree per core in threads (disjoint runs of
    the order, each node's split a set, so the same array for any number of threads)."""
    sums = np.ascontiguousarray(sums, dtype=np.float64)
    order = np.arange(len(sums), dtype=np.int64)
    if not len(sums):
        return order
    native = kernels.native()
    nodes = 1
    while nodes < min(os.cpu_count() or 1, leaves):
        for first in range(0, leaves, leaves // nodes):
            native.raycast_partition(sums, leaves, order, first, leaves // nodes, False)
        nodes *= 2
    size = leaves // nodes
    parallel_map(
        lambda first: native.raycast_partition(sums, leaves, order, first, size, True), range(0, leaves, size), workers=nodes
    )
    return order


@kernels.twin(_partition_compiled)
def partition(sums: np.ndarray, leaves: int) -> np.ndarray:
    """The leaf order of the kept triangles (positions into ``sums``, their (kept, 3) corner sums,
    all finite): every node over a run of leaves puts in its left half's leaves the triangles of
    smallest sum on the axis where its triangles' sums spread widest (the first of equal spreads),
    ties by triangle; each leaf's triangles in ascending order. A median split on the order of
    (value, triangle) pairs, one set for each node, so this numpy version (a sort per level) and the
    compiled one (a selection per node) give the same array."""
    kept = len(sums)
    order = np.arange(kept, dtype=np.int64)
    if not kept:
        return order
    rank = np.zeros((3, kept), dtype=np.int64)  # each triangle's place in the (value, triangle) order
    for axis in range(3):
        rank[axis, np.argsort(sums[:, axis], kind="stable")] = np.arange(kept)
    nodes = 1
    while nodes < leaves:
        edges = _edges(nodes, leaves, kept)
        ordered = sums[order]
        spread = np.maximum.reduceat(ordered, edges[:-1], axis=0) - np.minimum.reduceat(ordered, edges[:-1], axis=0)
        node = np.repeat(np.arange(nodes), np.diff(edges))
        order = order[np.argsort(node * kept + rank[np.argmax(spread, axis=1)[node], order], kind="stable")]
        nodes *= 2
    leaf = np.repeat(np.arange(leaves), np.diff(_edges(leaves, leaves, kept)))
    return order[np.lexsort((order, leaf))]


def _outward32(boxes: np.ndarray) -> np.ndarray:
    """(count, 6) float64 boxes as float32 ones that hold them: lo rounded down, hi up (half the
    memory the traversal reads; an empty box stays empty)."""
    narrow = boxes.astype(np.float32)
    lo, hi = narrow[:, :3], narrow[:, 3:]
    up = lo > boxes[:, :3]  # rounded up (float32 to float64 is exact, so the comparison is too)
    lo[up] = np.nextafter(lo[up], np.float32(-np.inf))
    down = hi < boxes[:, 3:]
    hi[down] = np.nextafter(hi[down], np.float32(np.inf))
    return np.ascontiguousarray(narrow)


def build(positions: np.ndarray, faces: np.ndarray) -> Bvh:
    """positions (n, 3) float64, faces (m, 3) int64. Deterministic (same tree on every machine)."""
    positions, faces = triangle_arrays(positions, faces, "raycast.build")
    m = len(faces)
    columns = positions.T.copy()  # (3, n): every gather below reads and writes contiguous rows
    corner = [[columns[axis].take(faces[:, v]) for axis in range(3)] for v in range(3)]
    kept = np.flatnonzero(_kept(corner))
    corner = [[c.take(kept) for c in row] for row in corner]
    sums = np.stack([(corner[0][axis] + corner[1][axis]) + corner[2][axis] for axis in range(3)], axis=1)
    leaves = _leaf_count(len(kept))
    order = partition(sums, leaves)
    index = kept.take(order)
    corner = [[c.take(order) for c in row] for row in corner]
    lo = np.full((leaves, 3), np.inf)
    hi = np.full((leaves, 3), -np.inf)
    if len(index):
        starts = _edges(leaves, leaves, len(index))[:-1]
        leaf_lo = np.stack(
            [np.minimum.reduceat(np.minimum(np.minimum(corner[0][a], corner[1][a]), corner[2][a]), starts) for a in range(3)],
            axis=1,
        )
        leaf_hi = np.stack(
            [np.maximum.reduceat(np.maximum(np.maximum(corner[0][a], corner[1][a]), corner[2][a]), starts) for a in range(3)],
            axis=1,
        )
        magnitude = np.maximum(np.abs(leaf_lo), np.abs(leaf_hi)).max(axis=1)
        pad = (PAD * magnitude + TINY)[:, None]
        lo, hi = leaf_lo - pad, leaf_hi + pad
    levels = [np.concatenate([lo, hi], axis=1)]
    while len(levels[-1]) > 1:
        below = levels[-1]
        levels.append(
            np.concatenate([np.minimum(below[0::2, :3], below[1::2, :3]), np.maximum(below[0::2, 3:], below[1::2, 3:])], axis=1)
        )
    nodes = _outward32(np.concatenate(levels[::-1]))
    return Bvh(
        nodes=nodes,
        pairs=np.ascontiguousarray(nodes[1:].reshape(leaves - 1, 2, 6).transpose(0, 2, 1).reshape(leaves - 1, 12)),
        quads=np.ascontiguousarray(nodes[3:].reshape(-1, 4, 6).transpose(0, 2, 1).reshape(-1, 24)),
        triangles=np.stack([c for row in corner for c in row], axis=1),
        index=np.ascontiguousarray(index),
        leaves=leaves,
        triangle_count=m,
    )


def _rays(origins, directions, t_max):
    """The three ray arrays as C-contiguous float64, t_max broadcast to (k,)."""
    origins = np.ascontiguousarray(origins, dtype=np.float64)
    directions = np.ascontiguousarray(directions, dtype=np.float64)
    if origins.ndim != 2 or origins.shape[1] != 3 or directions.shape != origins.shape:
        raise ValueError(f"raycast.cast: origins and directions must both be (k, 3), got {origins.shape} and {directions.shape}")
    k = len(origins)
    t_max = np.asarray(t_max, dtype=np.float64)
    if t_max.ndim == 0:
        t_max = np.full(k, float(t_max))
    if t_max.shape != (k,):
        raise ValueError(f"raycast.cast: t_max must be a scalar or ({k},), got {t_max.shape}")
    return origins, directions, np.ascontiguousarray(t_max)


def _empty_hits(k: int) -> Hits:
    return Hits(np.full(k, -1, dtype=np.int64), np.full(k, np.inf), np.zeros(k), np.zeros(k))


class _Setup:
    """The per-ray terms of both tests for a block of rays (the compiled kernel computes the same
    ones with the same operations): valid (finite origin and direction, a direction that is not
    zero, t_max not NaN), the axis permutation (kz the first axis of largest |d|, then kx, ky
    cyclically after it), the origin in that order, the shear sx, sy, sz, and the box test's
    reciprocal direction and padded origins."""

    def __init__(self, origins, directions, t_max):
        o, d = origins, directions
        self.valid = np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1) & (d != 0.0).any(axis=1) & ~np.isnan(t_max)
        k = len(o)
        rows = np.arange(k)
        with np.errstate(all="ignore"):
            kz = np.argmax(np.abs(np.where(self.valid[:, None], d, 1.0)), axis=1)
            kx = (kz + 1) % 3
            ky = (kz + 2) % 3
            self.k = np.stack([kx, ky, kz], axis=1)  # (k, 3)
            self.o = o[rows[:, None], self.k]  # origin in (kx, ky, kz) order
            dz = d[rows, kz]
            self.sx = d[rows, kx] / dz
            self.sy = d[rows, ky] / dz
            self.sz = 1.0 / dz
            self.inv = 1.0 / d
            reach = PAD * np.abs(o).max(axis=1)
            self.negative = self.inv < 0.0
            shift = np.where(self.negative, -reach[:, None], reach[:, None])
            self.near_origin = o + shift
            self.far_origin = o - shift
        self.t_max = t_max


def _visit(bvh: Bvh, setup: _Setup, ray: np.ndarray, node: np.ndarray):
    """(mask of the (ray, node) pairs whose padded box the ray enters within [0, t_max],
    entry distances): the box test of the compiled kernel, without its best-so-far limit."""
    box = bvh.nodes[node].astype(np.float64)
    negative = setup.negative[ray]
    near = np.where(negative, box[:, 3:], box[:, :3])
    far = np.where(negative, box[:, :3], box[:, 3:])
    inv = setup.inv[ray]
    with np.errstate(all="ignore"):
        t_near = (near - setup.near_origin[ray]) * inv
        t_far = (far - setup.far_origin[ray]) * inv
    entry = np.fmax(np.fmax(np.fmax(0.0, t_near[:, 0]), t_near[:, 1]), t_near[:, 2])
    leave = np.fmin(np.fmin(np.fmin(setup.t_max[ray], t_far[:, 0]), t_far[:, 1]), t_far[:, 2])
    return entry <= leave


def _test_pairs(triangles: np.ndarray, setup: _Setup, ray: np.ndarray, slot: np.ndarray):
    """The watertight test for (ray, triangle slot) pairs: (accepted, t, b1, b2). triangles is
    (count, 9) corners; the operations and their order are the compiled kernel's, term by term."""
    flat = triangles.reshape(-1)
    k = setup.k[ray]
    o = setup.o[ray]
    base = slot * 9
    sx, sy, sz = setup.sx[ray], setup.sy[ray], setup.sz[ray]
    with np.errstate(all="ignore"):
        corner = []
        for c in range(3):
            x = flat[base + 3 * c + k[:, 0]] - o[:, 0]
            y = flat[base + 3 * c + k[:, 1]] - o[:, 1]
            z = flat[base + 3 * c + k[:, 2]] - o[:, 2]
            corner.append((x - sx * z, y - sy * z, z))
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = corner
        u = cx * by - cy * bx
        v = ax * cy - ay * cx
        w = bx * ay - by * ax
        inside = ((u >= 0.0) & (v >= 0.0) & (w >= 0.0)) | ((u <= 0.0) & (v <= 0.0) & (w <= 0.0))
        det = (u + v) + w
        big_t = (u * (sz * az) + v * (sz * bz)) + w * (sz * cz)
        t = big_t / det + 0.0
        b1 = v / det + 0.0
        b2 = w / det + 0.0
    accepted = inside & (det != 0.0) & (t >= 0.0) & (t <= setup.t_max[ray]) & (t < np.inf)
    return accepted, t, b1, b2


def _first(ray, triangle, t, b1, b2, hits: Hits, offset: int) -> None:
    """Write, for every ray among the accepted pairs, the pair of smallest (t, triangle)."""
    if not len(ray):
        return
    order = np.lexsort((triangle, t, ray))
    ray = ray[order]
    first = np.ones(len(ray), dtype=bool)
    first[1:] = ray[1:] != ray[:-1]
    pick = order[first]
    rows = ray[first] + offset
    hits.triangle[rows] = triangle[pick]
    hits.t[rows] = t[pick]
    hits.b1[rows] = b1[pick]
    hits.b2[rows] = b2[pick]


def _cast_block(bvh: Bvh, origins, directions, t_max, hits: Hits, start: int, stop: int) -> None:
    """Breadth first over the rays [start, stop) at once: every level's boxes for every
    surviving (ray, node) pair, then every triangle of the leaves reached."""
    setup = _Setup(origins[start:stop], directions[start:stop], t_max[start:stop])
    ray = np.flatnonzero(setup.valid)
    node = np.zeros(len(ray), dtype=np.int64)
    first_leaf = bvh.leaves - 1
    while len(ray):
        keep = _visit(bvh, setup, ray, node)
        ray, node = ray[keep], node[keep]
        if not len(ray) or node[0] >= first_leaf:  # a level is all internal or all leaves
            break
        ray = np.repeat(ray, 2)
        node = (2 * node[:, None] + np.array([1, 2])).reshape(-1)
    if not len(ray):
        return
    kept = len(bvh.index)
    first_slot = (node - first_leaf) * kept // bvh.leaves
    end_slot = (node - first_leaf + 1) * kept // bvh.leaves
    slot = (first_slot[:, None] + np.arange(LEAF)).reshape(-1)
    ray = np.repeat(ray, LEAF)
    inside = slot < np.repeat(end_slot, LEAF)
    ray, slot = ray[inside], slot[inside]
    accepted, t, b1, b2 = _test_pairs(bvh.triangles, setup, ray, slot)
    _first(ray[accepted], bvh.index[slot[accepted]], t[accepted], b1[accepted], b2[accepted], hits, start)


def _blocks(k: int, size: int):
    return [(start, min(start + size, k)) for start in range(0, k, size)]


def _cast_compiled(bvh: Bvh, origins: np.ndarray, directions: np.ndarray, t_max, threads: int | None = None) -> Hits:
    """cast compiled (tangentbake/_raycast.c): blocks of rays handed to the threads, each call
    releasing the GIL; every ray is independent, so any thread count gives the same bits."""
    origins, directions, t_max = _rays(origins, directions, t_max)
    hits = _empty_hits(len(origins))
    native = kernels.native()

    def run(bounds):
        native.raycast(
            bvh.nodes,
            bvh.pairs,
            bvh.quads,
            bvh.triangles,
            bvh.index,
            bvh.leaves,
            origins,
            directions,
            t_max,
            PAD,
            hits.triangle,
            hits.t,
            hits.b1,
            hits.b2,
            *bounds,
            WIDE,
        )

    parallel_map(run, _blocks(len(origins), COMPILED_BLOCK), workers=threads or os.cpu_count())
    return hits


@kernels.twin(_cast_compiled)
def cast(bvh: Bvh, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray, threads: int | None = None) -> Hits:
    """origins, directions (k, 3) float64 (directions need not be unit), t_max (k,) float64 or a scalar.
    For every ray, the first hit with 0 <= t <= t_max (t in units of |direction|), either face side.
    Tie rule: smallest t, then the lowest triangle index. threads None = os.cpu_count().

    A ray with a non-finite origin or direction, a zero direction or a NaN t_max is a miss."""
    origins, directions, t_max = _rays(origins, directions, t_max)
    hits = _empty_hits(len(origins))
    parallel_map(
        lambda bounds: _cast_block(bvh, origins, directions, t_max, hits, *bounds),
        _blocks(len(origins), NUMPY_BLOCK),
        workers=threads or os.cpu_count(),
    )
    return hits
