"""Whole-array numpy rasterizer: perspective, depth test "less", perspective-correct barycentrics.

The device (device.py) calls these kernels; they know nothing of devices, files or meshes.

Pipeline per draw call (one primitive × one screen tile):

1. ``transform_vertices`` (once per primitive and frame; the device caches the result): clip
   space with a D3D-style projection (z in [0, 1]), screen x right, y down, 1/w kept for
   perspective correction.
2. ``setup_triangles``: per triangle the three edge functions, oriented to be >= 0 inside and
   not divided by the area (the inside test needs only signs, and the perspective-correct
   weights only ratios), the depth plane, 1/w at the corners, and the bounding box in pixel
   indices (pixels whose centre lies in the box). Stored one contiguous row per coefficient.
3. ``bin_triangles``: bounding-box binning of triangles into tiles (a triangle goes to every tile
   its box touches; most touch one).
4. ``rasterize_tile``: every (triangle, pixel) candidate in each triangle's box clipped to the tile
   becomes a row of a fragment list (np.repeat over box sizes: no Python loop over triangles or
   pixels); inside-tests on the three edge functions; then visibility, with two scatter-minimum
   passes (``np.minimum.at``): depth first, then triangle index among the fragments that reached
   the minimum depth. That gives exactly what a sequential "less" z-test gives (the first
   triangle drawn wins a depth tie, and an equal depth never replaces what is already in the
   buffer), with no sort (docs/preview.md, Rasterizer, has the alternatives measured).

Pixel rule: one sample at the pixel centre (x + ½, y + ½); a centre exactly on an edge counts as
inside for both triangles sharing it (no top-left rule; exact, because the two triangles' edge
functions there are exact negations of each other): with the strict depth test the first
triangle keeps such a pixel, so the image is still deterministic, and it differs from a GPU's
fill convention only on pixels whose centre is exactly on an edge.

No near-plane clipping: the camera is placed so the bounding sphere lies between the near and
far planes (scene.py); a triangle with a vertex at w <= 0 is dropped, never drawn wrongly.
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

    edges : (3, 3, k) float64; ``edges[i]`` holds (a, b, c) of edge function i,
        e_i(px, py) = a·px + b·py + c, oriented so that e_i >= 0 inside whatever the winding.
        e_i is *not* divided by the area: the barycentric is b_i = e_i / (e0 + e1 + e2), and
        the perspective-correct weights need only ratios, so the division is never done. One
        contiguous row per coefficient, because the tile kernel gathers each coefficient on
        its own (a (k, 3, 3) layout would make every write and gather strided).
    depth : (3, k) float64, the triangle's depth plane z(px, py) = d0·px + d1·py + d2.
    inv_w : (3, k) float64, 1 / w at the three corners (perspective correction of the winners).
    box : (4, k) int64, inclusive pixel bounds x0, x1, y0, y1 (one row each, as ``edges``).
    front : (m,) bool per face of the draw, True where the triangle faces the camera.
    """

    index: np.ndarray
    front: np.ndarray
    edges: np.ndarray
    depth: np.ndarray
    inv_w: np.ndarray
    box: np.ndarray


def transform_vertices(positions: np.ndarray, view_projection: np.ndarray, width: int, height: int) -> ScreenVertices:
    """positions : (n, 3) float64 world space; view_projection : (4, 4) (column vectors)."""
    # Column by column: a (n, 3) @ (3, 4) matmul measured slower than these fused axpy's.
    px, py, pz = positions[:, 0], positions[:, 1], positions[:, 2]
    rows = [
        view_projection[r, 0] * px + view_projection[r, 1] * py + view_projection[r, 2] * pz + view_projection[r, 3]
        for r in range(4)
    ]
    clip = np.stack(rows[:3], axis=1)
    w = rows[3]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = np.where(w > 0.0, 1.0 / w, 0.0)
    x = (clip[:, 0] * inv_w + 1.0) * (0.5 * width)
    y = (1.0 - clip[:, 1] * inv_w) * (0.5 * height)
    z = clip[:, 2] * inv_w
    return ScreenVertices(x=x, y=y, z=z, inv_w=inv_w)


def setup_triangles(
    vertices: ScreenVertices, faces: np.ndarray, width: int, height: int, cull_back: bool = False
) -> TriangleSetup:
    """Edge functions, depth planes and pixel boxes of every triangle that can produce a fragment.

    Dropped: triangles with a vertex behind the eye, zero-area triangles, triangles
    whose box misses the screen or holds no pixel centre, and with ``cull_back`` triangles
    wound clockwise on screen (counter-clockwise in world space, seen from the front, stays
    counter-clockwise in NDC; the screen's y axis points down, which flips the sign of the area
    computed below).
    """
    # Per-corner 1-D gathers and element-wise min/max: reductions along a length-3 axis of an
    # (m, 3) array measured several times slower on a million triangles.
    i0, i1, i2 = faces[:, 0], faces[:, 1], faces[:, 2]
    x0, x1, x2 = vertices.x[i0], vertices.x[i1], vertices.x[i2]
    y0, y1, y2 = vertices.y[i0], vertices.y[i1], vertices.y[i2]
    behind_vertex = vertices.inv_w <= 0.0
    behind = behind_vertex[i0] | behind_vertex[i1] | behind_vertex[i2]
    # Twice the signed screen area; negative for triangles facing the camera (y down).
    area = (x1 - x0) * (y2 - y0)
    area -= (x2 - x0) * (y1 - y0)
    front = area < 0.0
    # A finite area implies finite corners (an infinite coordinate makes it ±inf or NaN), so
    # the boxes below need no finiteness test of their own.
    keep = np.isfinite(area)
    keep &= area != 0.0
    keep &= ~behind
    if cull_back:
        keep &= front
    # Pixels whose centre lies in the box: ceil(min − ½) .. floor(max − ½), clipped to the
    # screen. In place, because at a million triangles every temporary is 8 MB of fresh pages.
    bounds = []
    for a, b, c, pick, to_pixel, limit in (
        (x0, x1, x2, np.minimum, np.ceil, 0.0),
        (x0, x1, x2, np.maximum, np.floor, width - 1.0),
        (y0, y1, y2, np.minimum, np.ceil, 0.0),
        (y0, y1, y2, np.maximum, np.floor, height - 1.0),
    ):
        bound = pick(a, b)
        pick(bound, c, out=bound)
        bound -= 0.5
        to_pixel(bound, out=bound)
        (np.maximum if limit == 0.0 else np.minimum)(bound, limit, out=bound)
        bounds.append(bound)
    keep &= bounds[1] >= bounds[0]
    keep &= bounds[3] >= bounds[2]
    index = np.flatnonzero(keep)
    box = np.zeros((4, len(index)), dtype=np.int64)
    for row, bound in enumerate(bounds):
        box[row] = bound[index]
    del bounds, bound
    x0, x1, x2 = x0[index], x1[index], x2[index]
    y0, y1, y2 = y0[index], y1[index], y2[index]
    # Orient every edge function to be >= 0 inside. Multiplying by ±1 is exact, so two
    # triangles that share an edge (and a winding) get exactly opposite functions there: a
    # pixel centre exactly on the edge evaluates to ±0 for both and is drawn by both, never
    # by neither (no cracks).
    area = area[index]
    sign = np.where(area > 0.0, 1.0, -1.0)
    edges = np.zeros((3, 3, len(index)))
    for row, (xa, ya, xb, yb) in enumerate(((x1, y1, x2, y2), (x2, y2, x0, y0), (x0, y0, x1, y1))):
        # e_i is the edge function of the edge opposite corner i, so e_i / Σe is b_i.
        np.subtract(ya, yb, out=edges[row, 0])
        edges[row, 0] *= sign
        np.subtract(xb, xa, out=edges[row, 1])
        edges[row, 1] *= sign
        np.multiply(xa, yb, out=edges[row, 2])
        edges[row, 2] -= xb * ya
        edges[row, 2] *= sign
    del x0, x1, x2, y0, y1, y2, xa, ya, xb, yb
    corners = faces[index].T
    z = vertices.z[corners]  # (3, k)
    inv_w = vertices.inv_w[corners]
    del corners
    # The depth plane: z = Σ b_i z_i with b_i = e_i / |area|, collected per coefficient.
    np.abs(area, out=area)
    inv_area = np.divide(1.0, area, out=area)
    depth = np.zeros((3, len(index)))
    for coefficient in range(3):
        plane = depth[coefficient]
        np.multiply(edges[0, coefficient], z[0], out=plane)
        plane += edges[1, coefficient] * z[1]
        plane += edges[2, coefficient] * z[2]
        plane *= inv_area
    return TriangleSetup(
        index=index,
        front=front,
        edges=edges,
        depth=depth,
        inv_w=inv_w,
        box=box,
    )


@dataclass(frozen=True)
class TileBins:
    """Triangles (positions in a TriangleSetup) per tile: ``order[start[t]:start[t + 1]]``."""

    tile_size: int
    tiles_x: int
    tiles_y: int
    order: np.ndarray
    start: np.ndarray

    def triangles(self, tile: int) -> np.ndarray:
        return self.order[self.start[tile] : self.start[tile + 1]]


def tile_grid(width: int, height: int, tile_size: int) -> tuple[int, int]:
    return -(-width // tile_size), -(-height // tile_size)


def bin_triangles(setup: TriangleSetup, width: int, height: int, tile_size: int) -> TileBins:
    """Bounding-box binning; within a tile, triangles stay in draw order (needed for ties)."""
    tiles_x, tiles_y = tile_grid(width, height, tile_size)
    box = setup.box
    tx0, tx1 = box[0] // tile_size, box[1] // tile_size
    ty0, ty1 = box[2] // tile_size, box[3] // tile_size
    span_x = tx1 - tx0 + 1
    counts = span_x * (ty1 - ty0 + 1)
    triangle = np.repeat(np.arange(box.shape[1], dtype=np.int64), counts)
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


def rasterize_tile(setup: TriangleSetup, triangles: np.ndarray, rect: tuple[int, int, int, int], depth: np.ndarray) -> Fragments:
    """Rasterize ``triangles`` (positions in ``setup``) into the tile ``rect`` = (x0, y0, x1, y1).

    ``depth`` : (y1 − y0, x1 − x0) float64, the tile's depth buffer, updated in place.
    """
    tx0, ty0, tx1, ty1 = rect
    box = setup.box
    bx0 = np.maximum(box[0][triangles], tx0)
    by0 = np.maximum(box[2][triangles], ty0)
    bw = np.maximum(np.minimum(box[1][triangles], tx1 - 1) - bx0 + 1, 0)
    counts = bw * np.maximum(np.minimum(box[3][triangles], ty1 - 1) - by0 + 1, 0)
    total = int(counts.sum())
    tile_width = tx1 - tx0
    if total == 0:
        return _no_fragments()
    # One candidate per (triangle, pixel of its clipped box). Row and column inside the box
    # come from a float division: integer // and % measured 2.4× slower than divide + floor,
    # and the quotient (local + ½) / width is never within rounding of an integer.
    which = np.repeat(np.arange(len(triangles), dtype=np.int64), counts)
    local = np.arange(total, dtype=np.float64)
    local -= (np.cumsum(counts) - counts).astype(np.float64)[which]
    width = bw.astype(np.float64)[which]
    row = np.floor((local + 0.5) / width)
    local -= row * width  # now the column
    cx = (bx0 + 0.5)[which] + local
    cy = (by0 + 0.5)[which] + row
    # Inside test on the unscaled, oriented edge functions. The tile's coefficients are first
    # gathered into small contiguous arrays, so the per-candidate gathers stay in cache
    # (gathering straight from the million-triangle rows measured about 1.2× slower).
    edges = setup.edges[:, :, triangles]
    inside = None
    values = []
    for i in range(3):
        e = edges[i, 0][which] * cx
        e += edges[i, 1][which] * cy
        e += edges[i, 2][which]
        values.append(e)
        inside = e >= 0.0 if inside is None else inside & (e >= 0.0)
    hit = np.flatnonzero(inside)
    if len(hit) == 0:
        return _no_fragments()
    which, cx, cy = which[hit], cx[hit], cy[hit]
    e0, e1, e2 = (e[hit] for e in values)
    plane = setup.depth[:, triangles]
    z = plane[0][which] * cx
    z += plane[1][which] * cy
    z += plane[2][which]
    pixel = ((cy - (ty0 + 0.5)) * tile_width + (cx - (tx0 + 0.5))).astype(np.int64)

    # The tile is a strided view into the full depth surface: work on a contiguous copy and
    # write it back (reshape of a strided view would silently copy and lose the update).
    flat = np.ascontiguousarray(depth).reshape(-1)
    before = flat[pixel]
    np.minimum.at(flat, pixel, z)
    depth[...] = flat.reshape(depth.shape)
    # Strictly less than what was there; among equal depths, the earliest triangle.
    reached = np.flatnonzero((z == flat[pixel]) & (z < before))
    pixel, which = pixel[reached], which[reached]
    first = np.full(flat.shape, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(first, pixel, which)
    earliest = which == first[pixel]
    win = reached[earliest]  # positions in the inside-candidate arrays
    pixel, positions, z = pixel[earliest], triangles[which[earliest]], z[win]

    # Perspective correction: attributes are affine in screen space only after division by
    # w, so the weights are e_i / w_i normalized (the area cancels in the ratio).
    inv_w = setup.inv_w
    weights = np.stack([e0[win] * inv_w[0][positions], e1[win] * inv_w[1][positions], e2[win] * inv_w[2][positions]], axis=1)
    weights /= (weights[:, 0] + weights[:, 1] + weights[:, 2])[:, None]
    return Fragments(
        row=pixel // tile_width,
        col=pixel % tile_width,
        triangle=setup.index[positions],
        weights=weights,
        depth=z,
    )


def _no_fragments() -> Fragments:
    empty = np.zeros(0, dtype=np.int64)
    return Fragments(row=empty, col=empty, triangle=empty, weights=np.zeros((0, 3)), depth=np.zeros(0))
