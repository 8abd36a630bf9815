"""Texel centres inside UV triangles, with barycentric weights: the one UV rasterizer
(``convert``, ``validate``'s island masks, ``bake-map``).

Texel (i, j) of a W x H map has its centre at u = (i + 0.5) / W, v = (j + 0.5) / H (glTF UVs, v
down, row 0 at the image top). In texel units, x = u·W − 0.5 and y = v·H − 0.5, texel centres sit
on the integers.

**The edge rule** (top-left, as Direct3D's and most GPUs' rasterizers): a texel centre strictly
inside a triangle is covered; a centre exactly on an edge belongs to the triangle on the edge's
right (larger x), and on a horizontal edge to the triangle below it (larger y, larger v); a
centre on a corner follows the same rule, so it goes to the triangle that holds the centres just
to its right. The rule is applied exactly, with no tolerance: along a texel row each edge is
crossed at one point, computed from the edge alone (its two corners in a canonical order, the
upper one first, interpolated from the nearer corner so that a row through a corner crosses it
exactly there), and the triangles on either side of a shared edge use that same value, one
taking the centres at or right of it and the other those left of it. So triangles that meet
edge to edge (a closed atlas) cover every centre of their union exactly **once**, whatever the
rounding, and an island's mask holds the centres of its half-open area. The tie is decided
exactly at corners and wherever the crossing is exact (axis-aligned edges, dyadic slopes); a
centre within rounding (~1e-16 of the coordinates) of another edge goes to one of the two
triangles sharing it, still once. Centres are claimed more
than once only where UVs overlap (mirrored halves laid on the same texels, folds), or at
T-junctions, where the edges are not the same edge.

Whole-array, no loop over texels or triangles (only over chunks):

1. Each triangle is assigned the [0, 1) tile of its centroid (the floor of the centroid), and the
   texels it covers wrap as a REPEAT sampler does. A triangle wider or taller than one tile would
   reach the same texel twice from different surface points; it is left out and counted
   (:attr:`Rasterization.tiled`), its texels left to the other triangles. The crossings are
   computed in untiled texel coordinates (so two triangles in different tiles sharing an edge
   see the same crossings), the weights in the triangle's tile.
2. Every (triangle, texel row) pair gets its exact span of texel centres: each edge bounds x from
   one side at its crossing (``ceil(x*)`` from the left, ``ceil(x*) − 1`` from the right). Only
   covered texels are ever generated. Barycentric weights, and so any corner attribute
   interpolated with them, are linear along the row: each attribute is evaluated once per pair
   (at the span's first texel) and stepped per texel, which replaces three gathers per attribute
   and texel by two sequential repeats.
3. Where several triangles claim a texel, the **lowest triangle index wins** (``np.minimum.at``
   on an owner array, whatever order numpy scatters in); the claims lost to a lower triangle are
   counted (:attr:`Rasterization.contested`), so on a closed atlas the count is 0 and otherwise
   it counts true overlaps. :func:`claims` yields every claim, before this rule.
4. Triangles are processed in order, in chunks of at most ``PAIRS`` (triangle, row) pairs and
   ``TEXELS`` texels (small enough for a chunk's temporaries to stay in cache), so memory stays
   bounded whatever the mesh; a texel claimed by an earlier chunk is final (later chunks hold
   higher triangle indices), so each chunk's texels can be used at once and are never revisited.

Only + − × ÷, floor and ceil touch the coordinates, so the texels and weights are the same bits
on every CPU (docs/reproducibility.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
from .arrays import finite_rows

PAIRS = 1 << 16  # (triangle, row) pairs per chunk (about 14 MiB of temporaries; 1 << 18 took 55 MiB and was no faster)
TEXELS = 1 << 15  # covered texels per chunk (measured: the per-texel math runs ~1.7x faster than at 1 << 16)


@dataclass
class TexelChunk:
    """Texels of one chunk, each owned by one triangle (the lowest index covering its centre).

    texels : (k,) int64 flat index y * width + x, unique across every chunk of a rasterization
    triangles : (k,) int64 index into the triangles given
    values : (j, k) float64 the corner attributes interpolated at the texel centres, or (3, k)
        barycentric weights (one row per corner; they sum to 1 and lie in [0, 1] up to rounding)
        when no attributes were given
    """

    texels: np.ndarray
    triangles: np.ndarray
    values: np.ndarray


@dataclass
class Rasterization:
    """Counts of one :func:`rasterize` run, filled in as its chunks are consumed."""

    width: int
    height: int
    triangles: int = 0
    degenerate: int = 0  # zero UV area (or non-finite UVs): no texel
    tiled: int = 0  # wider or taller than one UV tile: left out
    contested: int = 0  # claims lost to a lower triangle (a texel k triangles reach counts k - 1)
    texels: int = 0  # texels covered


def texel_coordinates(uv_triangles: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, y), each (m, 3): triangle corners in texel units (centres on integers), each triangle
    moved into the [0, 1) UV tile by the floor of its centroid."""
    t = np.asarray(uv_triangles, dtype=np.float64)
    centroid = (t[:, 0] + t[:, 1] + t[:, 2]) / 3.0
    with np.errstate(invalid="ignore"):
        shift = np.floor(centroid)
    x = (t[..., 0] - shift[:, 0:1]) * float(width) - 0.5
    y = (t[..., 1] - shift[:, 1:2]) * float(height) - 0.5
    return x, y


_IDENTITY = np.eye(3)


@dataclass
class _Pairs:
    """(triangle, row) pairs: owning triangle, first column (in the triangle's tile), texel count,
    flat index of the row's first texel, and the attributes (j, pairs) at the first texel with
    their step per texel (None when only the texels are wanted)."""

    triangle: np.ndarray
    lo: np.ndarray
    count: np.ndarray
    row_base: np.ndarray
    first: np.ndarray | None
    step: np.ndarray | None


def _spans(uv_triangles, width, height, stats, attributes, pairs, values):
    """Yield :class:`_Pairs` chunks: every (triangle, row) span the edge rule (module notes) gives."""
    t = np.asarray(uv_triangles, dtype=np.float64)
    x, y = texel_coordinates(t, width, height)
    m = len(x)
    stats.triangles += m
    with np.errstate(invalid="ignore", over="ignore"):
        # Untiled texel coordinates: where the crossings are computed, the same for every triangle
        # sharing an edge whatever tile each is in.
        gx = t[..., 0] * float(width) - 0.5
        gy = t[..., 1] * float(height) - 0.5
        area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
        finite = np.isfinite(area) & finite_rows(x) & finite_rows(y)
        finite &= finite_rows(gx) & finite_rows(gy)
        tiled = finite & (area != 0.0) & ((x.max(axis=1) - x.min(axis=1) > width) | (y.max(axis=1) - y.min(axis=1) > height))
    usable = finite & (area != 0.0) & ~tiled
    stats.degenerate += int(np.count_nonzero(~finite | (area == 0.0)))
    stats.tiled += int(np.count_nonzero(tiled))
    keep = np.flatnonzero(usable)
    if len(keep) == 0:
        return
    kx, ky, karea = x[keep], y[keep], area[keep]
    gx, gy = gx[keep], gy[keep]
    sign = np.where(karea < 0.0, -1.0, 1.0)
    # The tile offset of each triangle, in texels: untiled column or row minus it is the tiled one.
    shift_x = np.floor((t[keep, 0, 0] + t[keep, 1, 0] + t[keep, 2, 0]) / 3.0) * float(width)
    shift_y = np.floor((t[keep, 0, 1] + t[keep, 1, 1] + t[keep, 2, 1]) / 3.0) * float(height)
    row_lo = np.ceil(gy.min(axis=1))
    row_hi = np.floor(gy.max(axis=1))
    col_lo = np.ceil(gx.min(axis=1)) - 1.0  # guards only: the edges bound every span
    col_hi = np.floor(gx.max(axis=1)) + 1.0
    # Per edge, canonical corners P (upper: smaller y, then smaller x) and Q, the slope dx/dy, and
    # which side of it the triangle lies on: +1 right (bounds x from the left, a centre on the
    # edge included), -1 left (bounds x from the right, excluded), 0 horizontal.
    edges = np.zeros((3, 6, len(keep)))
    for e, (a, b) in enumerate(((0, 1), (1, 2), (2, 0))):
        xa, ya, xb, yb = gx[:, a], gy[:, a], gx[:, b], gy[:, b]
        upper = (ya < yb) | ((ya == yb) & (xa < xb))
        px, py = np.where(upper, xa, xb), np.where(upper, ya, yb)
        qx, qy = np.where(upper, xb, xa), np.where(upper, yb, ya)
        flat = py == qy
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.where(flat, 0.0, (qx - px) / np.where(flat, 1.0, qy - py))
        right = sign * (yb - ya) < 0.0
        edges[e] = px, qx, py, qy, slope, np.where(flat, 0.0, np.where(right, 1.0, -1.0))
        # A horizontal edge with the triangle above it (its bottom edge): the row on it is not the
        # triangle's (a horizontal top edge's row is).
        bottom = flat & (sign * (xb - xa) < 0.0)
        row_hi = np.where(bottom, np.minimum(row_hi, np.ceil(ya) - 1.0), row_hi)
    # At most one period of rows and of columns per triangle, so no triangle reaches a texel twice.
    row_hi = np.minimum(row_hi, row_lo + float(height - 1))
    rows = np.maximum(row_hi - row_lo + 1.0, 0.0).astype(np.int64)
    if values:
        # Barycentric weights w1 = (px - x0) w1_x + (py - y0) w1_y, w2 likewise, w0 = 1 - w1 - w2
        # (tiled coordinates); an attribute is a0 + w1 (a1 - a0) + w2 (a2 - a0), so it steps by
        # w1_x (a1 - a0) + w2_x (a2 - a0) per texel along a row.
        x0, y0 = kx[:, 0], ky[:, 0]
        w1_x, w1_y = (ky[:, 2] - y0) / karea, -(kx[:, 2] - x0) / karea
        w2_x, w2_y = -(ky[:, 1] - y0) / karea, (kx[:, 1] - x0) / karea
        if attributes is None:
            corners = np.broadcast_to(_IDENTITY, (len(keep), 3, 3))
        else:
            corners = np.asarray(attributes, dtype=np.float64)[keep]
        a0 = np.ascontiguousarray(corners[:, 0, :].T)  # (j, kept triangles)
        d1 = np.ascontiguousarray((corners[:, 1, :] - corners[:, 0, :]).T)
        d2 = np.ascontiguousarray((corners[:, 2, :] - corners[:, 0, :]).T)
        slope_a = d1 * w1_x + d2 * w2_x

    ends = np.cumsum(rows)
    start = 0
    while start < len(keep):
        base = int(ends[start - 1]) if start else 0
        stop = max(int(np.searchsorted(ends, base + pairs, side="right")), start + 1)
        r = rows[start:stop]
        total = int(r.sum())
        if total:

            def spread(per_triangle):  # per-triangle values, one per (triangle, row) pair
                return np.repeat(per_triangle[..., start:stop], r, axis=-1)

            gq = spread(row_lo) + (np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(r) - r, r)).astype(np.float64)
            lo, hi = spread(col_lo), spread(col_hi)
            for edge in edges:  # one edge's pairs at a time (all three at once: 18 arrays of pairs)
                px, qx, py, qy, slope, side = spread(edge)
                # The crossing of the row, from the nearer corner (exact on a corner's row).
                above, below = gq - py, qy - gq
                crossing = np.ceil(np.where(above <= below, px + slope * above, qx - slope * below))
                lo = np.where(side > 0.0, np.maximum(lo, crossing), lo)
                hi = np.where(side < 0.0, np.minimum(hi, crossing - 1.0), hi)
            hi = np.minimum(hi, lo + float(width - 1))
            count = np.maximum(hi - lo + 1.0, 0.0).astype(np.int64)
            # Into the triangle's tile (integers, exact).
            lo -= spread(shift_x)
            qy = gq - spread(shift_y)
            first = step = None
            if values:
                # Per pair: the attributes at the first texel and their step along x.
                dy0 = qy - spread(y0)
                dx0 = lo - spread(x0)
                w1 = dx0 * spread(w1_x) + dy0 * spread(w1_y)
                w2 = dx0 * spread(w2_x) + dy0 * spread(w2_y)
                first = spread(a0) + spread(d1) * w1 + spread(d2) * w2
                step = spread(slope_a)
            yield _Pairs(
                triangle=spread(keep),
                lo=lo.astype(np.int64),
                count=count,
                row_base=(qy.astype(np.int64) % height) * width,
                first=first,
                step=step,
            )
        start = stop


def _chunks(pair: _Pairs, width, chunk):
    """Split a :class:`_Pairs` into pieces of about ``chunk`` texels: yield (start, stop, counts,
    offset of each texel in its span, flat texel index)."""
    ends = np.cumsum(pair.count)
    start = 0
    while start < len(pair.count):
        base = int(ends[start - 1]) if start else 0
        stop = max(int(np.searchsorted(ends, base + chunk, side="right")), start + 1)
        c = pair.count[start:stop]
        total = int(c.sum())
        if total:
            offset = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(c) - c, c)
            lo = pair.lo[start:stop]
            column = np.repeat(lo, c) + offset
            if bool(((lo < 0) | (lo + c > width)).any()):  # spans that wrap around the tile
                column %= width
            yield start, stop, c, offset, np.repeat(pair.row_base[start:stop], c) + column
        start = stop


def rasterize(
    uv_triangles: np.ndarray,
    width: int,
    height: int,
    stats: Rasterization | None = None,
    attributes: np.ndarray | None = None,
    pairs: int = PAIRS,
    texels: int = TEXELS,
):
    """Yield :class:`TexelChunk` s covering every texel centre inside some triangle, once each
    (the edge rule and the lowest-index rule of the module notes).

    uv_triangles : (m, 3, 2) float64 glTF UVs (already through any KHR_texture_transform)
    stats : a :class:`Rasterization` to count into, or None
    attributes : (m, 3, j) float64 corner values to interpolate (attribute a of corner c of
        triangle t at [t, c, a]), or None for the barycentric weights
    """
    if stats is None:
        stats = Rasterization(width, height)
    unclaimed = len(uv_triangles)
    if unclaimed >= 2**31 - 1:
        raise ValueError(f"rasterize: {unclaimed} triangles, more than the owner array numbers (2^31 - 2)")
    owner = np.full(width * height, unclaimed, dtype=np.int32)  # the claiming triangle, or unclaimed
    for pair in _spans(uv_triangles, width, height, stats, attributes, pairs, True):
        yield from _texels(pair, owner, unclaimed, width, texels, stats)


def claims(
    uv_triangles: np.ndarray,
    width: int,
    height: int,
    stats: Rasterization | None = None,
    pairs: int = PAIRS,
    texels: int = TEXELS,
):
    """Yield (texels, triangles) int64 arrays: every claim of a triangle on a texel centre by the
    edge rule, before the lowest-index rule, in triangle order. A texel appears once per triangle
    that covers it (once on a closed atlas, more where UVs overlap). ``stats`` counts triangles,
    degenerate and tiled ones (not contested nor texels, which need the owners)."""
    if stats is None:
        stats = Rasterization(width, height)
    for pair in _spans(uv_triangles, width, height, stats, None, pairs, False):
        for start, stop, c, _, flat in _chunks(pair, width, texels):
            yield flat, np.repeat(pair.triangle[start:stop], c)


def _texels_compiled(pair: _Pairs, owner, unclaimed, width, chunk, stats):
    """_texels compiled (tangentbake/_uvraster.c): the same chunks, each span's texels claimed,
    indexed and interpolated in one pass."""
    native = kernels.native()
    lo, count = np.ascontiguousarray(pair.lo, dtype=np.int64), np.ascontiguousarray(pair.count, dtype=np.int64)
    row_base = np.ascontiguousarray(pair.row_base, dtype=np.int64)
    triangle = np.ascontiguousarray(pair.triangle, dtype=np.int64)
    first = np.ascontiguousarray(pair.first, dtype=np.float64)
    step = np.ascontiguousarray(pair.step, dtype=np.float64)
    ends = np.cumsum(count)
    start = 0
    while start < len(count):
        base = int(ends[start - 1]) if start else 0
        stop = max(int(np.searchsorted(ends, base + chunk, side="right")), start + 1)
        total = int(ends[stop - 1]) - base
        if total:
            flat = np.zeros(total, dtype=np.int64)
            triangles = np.zeros(total, dtype=np.int64)
            values = np.zeros((len(first), total))
            args = (lo, count, row_base, triangle, first, step, owner, unclaimed, width, start, stop)
            written, contested = native.uvraster_texels(*args, flat, triangles, values)
            stats.contested += contested
            if written:
                if written < total:
                    flat, triangles, values = flat[:written], triangles[:written], values[:, :written]
                stats.texels += written
                yield TexelChunk(flat, triangles, values)
        start = stop


@kernels.twin(_texels_compiled)
def _texels(pair: _Pairs, owner, unclaimed, width, chunk, stats):
    for start, stop, c, offset, flat in _chunks(pair, width, chunk):
        triangle = np.repeat(pair.triangle[start:stop], c)
        fresh = owner[flat] == unclaimed  # texels an earlier chunk (lower triangles) owns are final
        keep = None
        if not fresh.all():
            stats.contested += int(np.count_nonzero(~fresh))
            keep = fresh
            flat, triangle = flat[fresh], triangle[fresh]
        np.minimum.at(owner, flat, triangle)
        won = owner[flat] == triangle
        if not won.all():
            stats.contested += int(np.count_nonzero(~won))
            if keep is None:
                keep = won
            else:
                keep[keep] = won
            flat, triangle = flat[won], triangle[won]
        if len(flat):
            values = np.repeat(pair.step[:, start:stop], c, axis=-1)
            values *= offset.astype(np.float64)
            values += np.repeat(pair.first[:, start:stop], c, axis=-1)
            if keep is not None:
                values = values[:, keep]
            stats.texels += len(flat)
            yield TexelChunk(flat, triangle, values)


def coverage(uv_triangles: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height, width) int64: the owning triangle of each texel, -1 where none covers it."""
    owner = np.full(width * height, -1, dtype=np.int64)
    for part in rasterize(uv_triangles, width, height):
        owner[part.texels] = part.triangles
    return owner.reshape(height, width)
