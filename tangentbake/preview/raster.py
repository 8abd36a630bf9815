"""Whole-array numpy rasterizer: perspective, depth test "less", perspective-correct barycentrics.

The device (device.py) calls these kernels; they know nothing of devices, files or meshes.

Pipeline per draw call (one primitive × one screen tile):

1. ``transform_vertices`` (once per primitive and frame; the device caches the result): clip
   space with a D3D-style projection (z in [0, 1]), screen x right, y down, 1/w kept for
   perspective correction.
2. ``setup_triangles``: per triangle the three edge functions, already divided by the signed
   area, so that evaluating them at a pixel centre *is* its screen-space barycentric (b0, b1, b2),
   and the bounding box in pixel indices (pixels whose centre lies in the box).
3. ``bin_triangles``: bounding-box binning of triangles into tiles (a triangle goes to every tile
   its box touches; most touch one).
4. ``rasterize_tile``: every (triangle, pixel) candidate in each triangle's box clipped to the tile
   becomes a row of a fragment list (np.repeat over box sizes: no Python loop over triangles or
   pixels); inside-tests on the three barycentrics; then visibility. Visibility is resolved with
   two scatter-minimum passes (``np.minimum.at``): depth first, then triangle index among the
   fragments that reached the minimum depth. That gives exactly what a sequential "less" z-test
   gives (the first triangle drawn wins a depth tie, and an equal depth never replaces what is
   already in the buffer), with no sort.

Alternatives measured (3 M fragments into a 128² tile, this machine): ``np.lexsort`` by
(pixel, depth) 0.90 s, a stable ``argsort`` of a packed key 0.49 s, ``np.minimum.at`` on float64
depth 0.007 s. Dense evaluation of every triangle of a tile at every pixel of the tile was not
considered past a back-of-envelope estimate: 16 k triangles × 16 k pixels per tile is 250 M edge
evaluations, against ~60 k candidates from the boxes.

Pixel rule: one sample at the pixel centre (x + ½, y + ½); a centre exactly on an edge counts as
inside for both triangles sharing it (no top-left rule): with the strict depth test the first
triangle keeps such a pixel, so the image is still deterministic, and it differs from a GPU's
fill convention only on pixels whose centre is exactly on an edge.

Near-plane clipping is not implemented because the preview camera never needs it: the camera is
placed so the bounding sphere lies between the near and far planes (scene.py); the kernel
nevertheless drops any triangle with a vertex at w <= 0 and counts it, so a caller that breaks
that promise gets a count, not a wrong image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ScreenVertices:
    """Post-transform vertices. x, y : (n,) float64 pixels (y down); z : (n,) depth in [0, 1];
    inv_w : (n,) float64 (1 / clip w, used for perspective correction)."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    inv_w: np.ndarray


@dataclass(frozen=True)
class TriangleSetup:
    """Per-triangle rasterization data for the triangles kept (``index`` into the draw's faces).

    edges : (k, 3, 3) float64, rows (a, b, c) of b_i(px, py) = a·px + b·py + c
    box : (k, 4) int64, inclusive pixel bounds x0, x1, y0, y1
    front : (m,) bool per face of the draw, True where the triangle faces the camera
    """

    index: np.ndarray
    front: np.ndarray
    edges: np.ndarray
    box: np.ndarray
    culled: int
    behind_eye: int


def transform_vertices(positions: np.ndarray, view_projection: np.ndarray, width: int, height: int) -> ScreenVertices:
    """positions : (n, 3) float64 world space; view_projection : (4, 4) (column vectors)."""
    # Column by column: a (n, 3) @ (3, 4) matmul measured slower than these fused axpy's.
    px, py, pz = positions[:, 0], positions[:, 1], positions[:, 2]
    rows = [view_projection[r, 0] * px + view_projection[r, 1] * py + view_projection[r, 2] * pz + view_projection[r, 3] for r in range(4)]
    clip = np.stack(rows[:3], axis=1)
    w = rows[3]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = np.where(w > 0.0, 1.0 / w, 0.0)
    x = (clip[:, 0] * inv_w + 1.0) * (0.5 * width)
    y = (1.0 - clip[:, 1] * inv_w) * (0.5 * height)
    z = clip[:, 2] * inv_w
    return ScreenVertices(x=x, y=y, z=z, inv_w=inv_w)


def setup_triangles(vertices: ScreenVertices, faces: np.ndarray, width: int, height: int, cull_back: bool = False) -> TriangleSetup:
    """Edge functions and pixel boxes of every triangle that can produce a fragment.

    Dropped: triangles with a vertex behind the eye (counted), zero-area triangles, triangles
    whose box misses the screen, and with ``cull_back`` triangles wound clockwise on screen
    (counter-clockwise in world space, seen from the front, stays counter-clockwise in NDC; the
    screen's y axis points down, which flips the sign of the area computed below).
    """
    # Per-corner 1-D gathers and element-wise min/max: reductions along a length-3 axis of an
    # (m, 3) array measured several times slower on a million triangles.
    i0, i1, i2 = faces[:, 0], faces[:, 1], faces[:, 2]
    x0, x1, x2 = vertices.x[i0], vertices.x[i1], vertices.x[i2]
    y0, y1, y2 = vertices.y[i0], vertices.y[i1], vertices.y[i2]
    inv_w = vertices.inv_w
    behind = (inv_w[i0] <= 0.0) | (inv_w[i1] <= 0.0) | (inv_w[i2] <= 0.0)
    # Twice the signed screen area; negative for triangles facing the camera (y down).
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    keep = ~behind & (area != 0.0) & np.isfinite(area)
    front = area < 0.0
    culled = 0
    if cull_back:
        back = keep & (area > 0.0)
        culled = int(np.count_nonzero(back))
        keep &= area < 0.0
    box_x0 = np.ceil(np.minimum(np.minimum(x0, x1), x2) - 0.5)
    box_x1 = np.floor(np.maximum(np.maximum(x0, x1), x2) - 0.5)
    box_y0 = np.ceil(np.minimum(np.minimum(y0, y1), y2) - 0.5)
    box_y1 = np.floor(np.maximum(np.maximum(y0, y1), y2) - 0.5)
    box = np.stack([np.clip(box_x0, 0, width), np.clip(box_x1, -1, width - 1),
                    np.clip(box_y0, 0, height), np.clip(box_y1, -1, height - 1)], axis=1)
    box = np.where(np.isfinite(box), box, -1).astype(np.int64)
    keep &= (box[:, 1] >= box[:, 0]) & (box[:, 3] >= box[:, 2])
    index = np.flatnonzero(keep)
    x0, x1, x2, y0, y1, y2, area = (v[index] for v in (x0, x1, x2, y0, y1, y2, area))
    inv_area = 1.0 / area
    # b0 is the edge function of edge (1, 2) over the area, and so on around the triangle.
    edges = np.zeros((len(index), 3, 3))
    for row, (xa, ya, xb, yb) in enumerate(((x1, y1, x2, y2), (x2, y2, x0, y0), (x0, y0, x1, y1))):
        edges[:, row, 0] = (ya - yb) * inv_area
        edges[:, row, 1] = (xb - xa) * inv_area
        edges[:, row, 2] = (xa * yb - xb * ya) * inv_area
    return TriangleSetup(index=index, front=front, edges=edges, box=box[index], culled=culled,
                         behind_eye=int(np.count_nonzero(behind)))


@dataclass(frozen=True)
class TileBins:
    """Triangles (positions in a TriangleSetup) per tile: ``order[start[t]:start[t + 1]]``."""

    tile_size: int
    tiles_x: int
    tiles_y: int
    order: np.ndarray
    start: np.ndarray

    def triangles(self, tile: int) -> np.ndarray:
        return self.order[self.start[tile]:self.start[tile + 1]]


def tile_grid(width: int, height: int, tile_size: int) -> tuple[int, int]:
    return -(-width // tile_size), -(-height // tile_size)


def bin_triangles(setup: TriangleSetup, width: int, height: int, tile_size: int) -> TileBins:
    """Bounding-box binning; within a tile, triangles stay in draw order (needed for ties)."""
    tiles_x, tiles_y = tile_grid(width, height, tile_size)
    box = setup.box
    tx0, tx1 = box[:, 0] // tile_size, box[:, 1] // tile_size
    ty0, ty1 = box[:, 2] // tile_size, box[:, 3] // tile_size
    span_x = tx1 - tx0 + 1
    counts = span_x * (ty1 - ty0 + 1)
    triangle = np.repeat(np.arange(len(box), dtype=np.int64), counts)
    local = np.arange(len(triangle), dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
    tile = (ty0[triangle] + local // span_x[triangle]) * tiles_x + tx0[triangle] + local % span_x[triangle]
    # A stable sort keeps draw order inside each tile.
    order = np.argsort(tile, kind="stable")
    start = np.searchsorted(tile[order], np.arange(tiles_x * tiles_y + 1))
    return TileBins(tile_size=tile_size, tiles_x=tiles_x, tiles_y=tiles_y, order=triangle[order], start=start)


@dataclass(frozen=True)
class Fragments:
    """The fragments of one draw call that passed the depth test, one per pixel.

    row, col : (k,) int64 pixel indices inside the tile; triangle : (k,) int64 index into the
    draw's faces; weights : (k, 3) float64 perspective-correct barycentrics; depth : (k,) float64.
    """

    row: np.ndarray
    col: np.ndarray
    triangle: np.ndarray
    weights: np.ndarray
    depth: np.ndarray
    candidates: int


def rasterize_tile(vertices: ScreenVertices, faces: np.ndarray, setup: TriangleSetup, triangles: np.ndarray,
                   rect: tuple[int, int, int, int], depth: np.ndarray) -> Fragments:
    """Rasterize ``triangles`` (positions in ``setup``) into the tile ``rect`` = (x0, y0, x1, y1).

    ``depth`` : (y1 − y0, x1 − x0) float64, the tile's depth buffer, updated in place.
    """
    tx0, ty0, tx1, ty1 = rect
    box = setup.box[triangles]
    bx0 = np.maximum(box[:, 0], tx0)
    bx1 = np.minimum(box[:, 1], tx1 - 1)
    by0 = np.maximum(box[:, 2], ty0)
    by1 = np.minimum(box[:, 3], ty1 - 1)
    bw = np.maximum(bx1 - bx0 + 1, 0)
    counts = bw * np.maximum(by1 - by0 + 1, 0)
    total = int(counts.sum())
    tile_width = tx1 - tx0
    if total == 0:
        return _no_fragments()
    which = np.repeat(np.arange(len(triangles), dtype=np.int64), counts)
    local = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
    width_f = bw[which]
    px = bx0[which] + local % width_f
    py = by0[which] + local // width_f
    edges = setup.edges[triangles][which]
    cx = px + 0.5
    cy = py + 0.5
    b = edges[:, :, 0] * cx[:, None] + edges[:, :, 1] * cy[:, None] + edges[:, :, 2]
    inside = (b >= 0.0).all(axis=1)
    which, px, py, b = which[inside], px[inside], py[inside], b[inside]
    if len(which) == 0:
        return _no_fragments(total)
    corners = faces[setup.index[triangles[which]]]
    z = np.einsum("ij,ij->i", b, vertices.z[corners])
    pixel = (py - ty0) * tile_width + (px - tx0)

    # The tile is a strided view into the full depth surface: work on a contiguous copy and
    # write it back (reshape of a strided view would silently copy and lose the update).
    flat = np.ascontiguousarray(depth).reshape(-1)
    before = flat[pixel]
    np.minimum.at(flat, pixel, z)
    depth[...] = flat.reshape(depth.shape)
    # Strictly less than what was there; among equal depths, the earliest triangle.
    reached = (z == flat[pixel]) & (z < before)
    pixel, which, b, corners, z = pixel[reached], which[reached], b[reached], corners[reached], z[reached]
    first = np.full(flat.shape, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(first, pixel, which)
    win = which == first[pixel]
    pixel, which, b, corners, z = pixel[win], which[win], b[win], corners[win], z[win]

    # Perspective correction: attributes are affine in screen space only after division by w.
    weighted = b * vertices.inv_w[corners]
    weighted /= weighted.sum(axis=1, keepdims=True)
    return Fragments(row=pixel // tile_width, col=pixel % tile_width, triangle=setup.index[triangles[which]],
                     weights=weighted, depth=z, candidates=total)


def _no_fragments(candidates: int = 0) -> Fragments:
    empty = np.zeros(0, dtype=np.int64)
    return Fragments(row=empty, col=empty, triangle=empty, weights=np.zeros((0, 3)), depth=np.zeros(0), candidates=candidates)


def interpolate(values: np.ndarray, faces: np.ndarray, fragments: Fragments) -> np.ndarray:
    """Per-fragment attribute: values (n, c) at the triangle's corners, weighted."""
    corners = faces[fragments.triangle]
    return np.einsum("ij,ijk->ik", fragments.weights, values[corners])
