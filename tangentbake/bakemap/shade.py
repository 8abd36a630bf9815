"""One sample of bake-map, from its place on LOW to the vector the map stores (docs/bake-map.md):
LOW's point, normal and tangent at the sample's barycentric weights, the ray, the first hit on
HIGH (raycast.py), HIGH's normal there, and that normal in LOW's per-pixel frame.

Written here in numpy, component by component, in the order the compiled version
(tangentbake/_bakemap.c, one pass per sample) repeats (no fused multiply-adds, sqrt and division
correctly rounded), so both give the same bits:

* interpolation: ``(b0·a0 + b1·a1) + b2·a2`` for each attribute of the triangle's corners;
* without a cage: N̂ = N / |N|, origin O = P + d·N̂, direction −N̂, 0 <= t <= 2d; with a cage:
  O = the cage's point, direction P − O, 0 <= t <= 2;
* HIGH's normal: ``((1 − b1) − b2)·N0 + b1·N1 + b2·N2``, normalized;
* tangent space (``convert/space.py``'s closed form of the inverse of [T B N], B = w·cross(N, T)):
  ``(|N|²(T·n) − (N·T)(N·n), w·(C·n), |T|²(N·n) − (N·T)(T·n))`` with C = cross(N, T), normalized;
  a frame with |C|² <= SINGULAR·|N|²|T|² is singular and, like a miss, stores (0, 0, 1);
* object space: n itself; a miss stores N̂.
"""

from __future__ import annotations

import os

import numpy as np

from .. import kernels
from ..arrays import parallel_map
from ..convert.space import SINGULAR
from . import raycast


def _interpolate(corners: np.ndarray, triangle: np.ndarray, weights: np.ndarray, column: int) -> np.ndarray:
    """(k,) attribute ``column`` of the samples' triangles at their weights (3, k)."""
    a = corners[:, :, column]
    return (weights[0] * a[triangle, 0] + weights[1] * a[triangle, 1]) + weights[2] * a[triangle, 2]


def _length(x, y, z) -> np.ndarray:
    return np.sqrt((x * x + y * y) + z * z)


def _scaled(v, length):
    """v / length where length > 0, else 0 (a zero vector stays zero)."""
    ok = length > 0.0
    safe = np.where(ok, length, 1.0)
    return [np.where(ok, c / safe, 0.0) for c in v]


def _reach(distance: float, cage: bool) -> float:
    """The ray's t_max: 2 in units of P − O with a cage, else 2d along the unit normal."""
    return 2.0 if cage else 2.0 * distance


def _columns(corners: np.ndarray, cage: bool) -> None:
    need = 12 if cage else 9
    if corners.ndim != 3 or corners.shape[1] != 3 or corners.shape[2] < need:
        raise ValueError(f"shade: corners must be (m, 3, >= {need}), got {corners.shape}")


def _compiled_inputs(bvh, high_faces, high_normals, triangle, weights, corners, w, distance, cage, tangent_space) -> tuple:
    """The arguments both compiled kernels of tangentbake/_bakemap.c begin with, as they read them,
    and the number of samples."""
    _columns(corners, cage)
    triangle = np.ascontiguousarray(triangle, dtype=np.int64)
    k = len(triangle)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if weights.shape != (3, k):
        raise ValueError(f"shade: weights must be (3, {k}), got {weights.shape}")
    corners = np.ascontiguousarray(corners, dtype=np.float64)
    w = np.ascontiguousarray(w, dtype=np.float64)
    high_faces = np.ascontiguousarray(high_faces, dtype=np.int64)
    high_normals = np.ascontiguousarray(high_normals, dtype=np.float64)
    distance = 0.0 if cage else float(distance)
    tree = (bvh.nodes, bvh.pairs, bvh.quads, bvh.triangles, bvh.index, bvh.leaves, raycast.PAD)
    rule = (distance, _reach(distance, cage), cage, tangent_space, SINGULAR)
    return (*tree, high_faces, high_normals, triangle, weights, corners, corners.shape[2], w, *rule), k


def _in_blocks(kernel, inputs: tuple, k: int, targets: tuple) -> list:
    """``kernel`` (a function of tangentbake/_bakemap.c) over blocks of the samples, handed to the
    threads as raycast.cast's compiled version hands its rays, each call releasing the GIL; every
    sample is independent, so any thread count gives the same bits. The blocks' results."""

    def run(bounds):
        return kernel(*inputs, *targets, *bounds, raycast.WIDE)

    return parallel_map(run, raycast._blocks(k, raycast.COMPILED_BLOCK), workers=os.cpu_count())


def _shade_compiled(
    bvh: raycast.Bvh,
    high_faces: np.ndarray,
    high_normals: np.ndarray,
    triangle: np.ndarray,
    weights: np.ndarray,
    corners: np.ndarray,
    w: np.ndarray,
    distance: float,
    cage: bool,
    tangent_space: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """shade compiled (tangentbake/_bakemap.c: a sample's whole path in one pass, its ray through
    the traversal raycast.cast runs)."""
    inputs, k = _compiled_inputs(bvh, high_faces, high_normals, triangle, weights, corners, w, distance, cage, tangent_space)
    out = np.zeros((3, k))
    hit = np.zeros(k, dtype=bool)
    singular = np.zeros(k, dtype=bool)
    _in_blocks(kernels.native().bakemap_shade, inputs, k, (out, hit, singular))
    return out, hit, singular


@kernels.twin(_shade_compiled)
@np.errstate(all="ignore")  # zero, NaN and overflowing inputs are the rules' business, not warnings
def shade(
    bvh: raycast.Bvh,
    high_faces: np.ndarray,
    high_normals: np.ndarray,
    triangle: np.ndarray,
    weights: np.ndarray,
    corners: np.ndarray,
    w: np.ndarray,
    distance: float,
    cage: bool,
    tangent_space: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The stored vectors of k samples.

    triangle : (k,) int64 LOW triangle of each sample; weights : (3, k) float64 its barycentric
    weights. corners : (m, 3, j) float64 LOW's corner attributes (position, normal, tangent xyz,
    and with ``cage`` the cage's position); w : (m,) ±1. high_faces (f, 3) int64 and high_normals
    (n, 3) float64 unit vertex normals of the mesh ``bvh`` was built over.
    Returns (vectors (3, k) float64 unit, hit (k,) bool, singular (k,) bool).
    """
    _columns(corners, cage)
    k = len(triangle)
    p = [_interpolate(corners, triangle, weights, c) for c in range(0, 3)]
    n = [_interpolate(corners, triangle, weights, c) for c in range(3, 6)]
    t = [_interpolate(corners, triangle, weights, c) for c in range(6, 9)]
    unit_n = _scaled(n, _length(*n))
    if cage:
        origin = [_interpolate(corners, triangle, weights, c) for c in range(9, 12)]
        direction = [p[i] - origin[i] for i in range(3)]
    else:
        origin = [p[i] + distance * unit_n[i] for i in range(3)]
        direction = [-unit_n[i] for i in range(3)]
    t_max = np.full(k, _reach(distance, cage))
    hits = raycast.cast(bvh, np.stack(origin, axis=1), np.stack(direction, axis=1), t_max)
    hit = hits.triangle >= 0
    face = high_faces[np.where(hit, hits.triangle, 0)]
    b0 = (1.0 - hits.b1) - hits.b2
    high = [
        (b0 * high_normals[face[:, 0], i] + hits.b1 * high_normals[face[:, 1], i]) + hits.b2 * high_normals[face[:, 2], i]
        for i in range(3)
    ]
    high = _scaled(high, _length(*high))
    if not tangent_space:
        out = np.stack([np.where(hit, high[i], unit_n[i]) for i in range(3)])
        return out, hit, np.zeros(k, dtype=bool)
    c = [n[1] * t[2] - n[2] * t[1], n[2] * t[0] - n[0] * t[2], n[0] * t[1] - n[1] * t[0]]
    nn = (n[0] * n[0] + n[1] * n[1]) + n[2] * n[2]
    tt = (t[0] * t[0] + t[1] * t[1]) + t[2] * t[2]
    nt = (n[0] * t[0] + n[1] * t[1]) + n[2] * t[2]
    cc = (c[0] * c[0] + c[1] * c[1]) + c[2] * c[2]
    tv = (t[0] * high[0] + t[1] * high[1]) + t[2] * high[2]
    nv = (n[0] * high[0] + n[1] * high[1]) + n[2] * high[2]
    cv = (c[0] * high[0] + c[1] * high[1]) + c[2] * high[2]
    singular = ~(cc > SINGULAR * nn * tt)
    ws = w[triangle]
    v = [nn * tv - nt * nv, ws * cv, tt * nv - nt * tv]
    length = _length(*v)
    v = _scaled(v, length)
    flat = ~hit | singular | ~(length > 0.0)
    out = np.stack([np.where(flat, 0.0, v[0]), np.where(flat, 0.0, v[1]), np.where(flat, 1.0, v[2])])
    return out, hit, singular & hit


def _shade_into_compiled(
    bvh: raycast.Bvh,
    high_faces: np.ndarray,
    high_normals: np.ndarray,
    triangle: np.ndarray,
    weights: np.ndarray,
    corners: np.ndarray,
    w: np.ndarray,
    distance: float,
    cage: bool,
    tangent_space: bool,
    texel: np.ndarray,
    sums: np.ndarray,
    hits: np.ndarray,
    samples: np.ndarray,
) -> int:
    """shade_into compiled (tangentbake/_bakemap.c): _shade_compiled's samples, each written
    straight into its texel (texels are distinct, so the threads' blocks never meet)."""
    inputs, k = _compiled_inputs(bvh, high_faces, high_normals, triangle, weights, corners, w, distance, cage, tangent_space)
    texel = np.ascontiguousarray(texel, dtype=np.int64)
    if texel.shape != (k,):
        raise ValueError(f"shade: texel must be ({k},), got {texel.shape}")
    _targets(sums, hits, samples)
    return sum(_in_blocks(kernels.native().bakemap_shade_into, inputs, k, (texel, sums, hits, samples)))


def _targets(sums, hits, samples) -> None:
    texels = len(hits)
    if not (
        sums.dtype == np.float64 and sums.shape == (3, texels) and sums.flags.c_contiguous
        and hits.dtype == np.uint8 and hits.flags.c_contiguous
        and samples.dtype == np.uint8 and samples.shape == (texels,) and samples.flags.c_contiguous
    ):  # fmt: skip
        raise ValueError("shade: sums must be (3, texels) float64 and hits, samples (texels,) uint8, C-contiguous")


@kernels.twin(_shade_into_compiled)
def shade_into(
    bvh: raycast.Bvh,
    high_faces: np.ndarray,
    high_normals: np.ndarray,
    triangle: np.ndarray,
    weights: np.ndarray,
    corners: np.ndarray,
    w: np.ndarray,
    distance: float,
    cage: bool,
    tangent_space: bool,
    texel: np.ndarray,
    sums: np.ndarray,
    hits: np.ndarray,
    samples: np.ndarray,
) -> int:
    """:func:`shade`, each sample's vector stored into its texel: ``sums[:, texel]`` (3, texels)
    float64, ``hits[texel]`` 1 where its ray hit HIGH, ``samples[texel]`` 1 (uint8 each), for
    samples whose texels are distinct (one sample per texel). Returns the number of samples whose
    frame has no usable inverse."""
    _targets(sums, hits, samples)
    texel = np.asarray(texel)
    if texel.shape != (len(triangle),):
        raise ValueError(f"shade: texel must be ({len(triangle)},), got {texel.shape}")
    if len(texel) and not (texel.min() >= 0 and texel.max() < len(hits)):  # as the compiled version: no index from the end
        raise IndexError("shade: a sample's texel lies outside the map")
    result, hit, singular = shade(bvh, high_faces, high_normals, triangle, weights, corners, w, distance, cage, tangent_space)
    for i in range(3):  # row by row: a third of the time of one 2D scatter
        sums[i][texel] = result[i]
    hits[texel] = hit
    samples[texel] = 1
    return int(np.count_nonzero(singular))
