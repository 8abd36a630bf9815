"""The compiled versions of the tangent kernels (tangentbake/_tangents.c, _mikk.c): they move arrays into and
out of the C functions and do nothing else.

Each function here has exactly the signature and results of its numpy twin (named in its
docstring), which is decorated with ``kernels.twin`` so callers use one function and
tangentbake/kernels.py alone decides which version runs. The two make the same decisions with
the same arithmetic in the same order, so their results are bit-identical
(tests/test_native.py). Every constant the C code needs arrives as an argument, from its one
definition in Python.
"""

from __future__ import annotations

import os

import numpy as np

from .. import kernels
from ..arrays import on_threads
from ..fpmath import ATAN_TABLE

_native = kernels.native()  # None where the extension is not built
available = kernels.available

MIN_BLOCK = 1 << 16  # triangles per thread below which one thread is faster


def _c(array: np.ndarray, dtype) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=dtype)


def _on_ranges(run, m: int) -> None:
    """run(start, stop) over [0, m) cut into one range per core (at least MIN_BLOCK triangles
    each), in threads: the kernels release the GIL and write disjoint rows."""
    workers = max(1, min(os.cpu_count() or 1, m // MIN_BLOCK))
    edges = np.linspace(0, m, workers + 1).astype(np.int64).tolist()
    on_threads(lambda bounds: run(*bounds), zip(edges[:-1], edges[1:]), workers=workers)


def exact_triangles(positions, uvs, normals, faces, uv_epsilon, position_epsilon, full_weight_ratio):
    """triangle.exact_triangles compiled: (tangent (m, 3), handedness (m,), uv_degenerate (m,)
    bool, position_degenerate (m,) bool, corner_angle (m, 3), area (m,), conditioning (m,)).
    Large meshes are cut into one range per core; the kernel releases the GIL."""
    positions, uvs, normals = _c(positions, np.float64), _c(uvs, np.float64), _c(normals, np.float64)
    faces = _c(faces, np.int64)
    m = len(faces)
    tangent = np.zeros((m, 3))
    handedness = np.zeros(m)
    uv_degenerate = np.zeros(m, dtype=np.uint8)
    position_degenerate = np.zeros(m, dtype=np.uint8)
    angle = np.zeros((m, 3))
    area = np.zeros(m)
    conditioning = np.zeros(m)

    def run(start, stop):
        _native.exact_triangles(
            positions,
            uvs,
            normals,
            faces,
            start,
            stop,
            tangent,
            handedness,
            uv_degenerate,
            position_degenerate,
            angle,
            area,
            conditioning,
            float(full_weight_ratio),
            float(uv_epsilon),
            float(position_epsilon),
            ATAN_TABLE,
        )

    _on_ranges(run, m)
    return (tangent, handedness, uv_degenerate.view(bool), position_degenerate.view(bool), angle, area, conditioning)


def accumulate_and_project(faces, tangent, corner_weight, degenerate, normals, cancel_epsilon):
    """vertex.accumulate_and_project compiled: (tangents (k, 4) with w = 1, valid (k,) bool)."""
    k = len(normals)
    summed = np.zeros((k, 4))
    _native.accumulate(
        _c(faces, np.int64), _c(tangent, np.float64), _c(corner_weight, np.float64), _c(degenerate, np.uint8), summed
    )
    valid = np.zeros(k, dtype=np.uint8)
    _native.project(summed, _c(normals, np.float64), float(cancel_epsilon), summed, valid)  # in place, row by row
    return summed, valid.view(bool)


def tangent_contract(tangents, faces, unit_tolerance):
    """contract.contract_terms compiled (one pass over the tangents, one over the corners):
    (non_finite, off_unit, w_not_unit, w_differs)."""
    return _native.tangent_contract(_c(tangents, np.float64), _c(faces, np.int64), float(unit_tolerance))


def vector_checks(values, threshold):
    """gltf.repair.vector_checks compiled, for float32 values (k, 3) or (k, 4): (non_unit, bad_w)."""
    values = _c(values, np.float32)
    return _native.vector_checks(values, int(values.shape[1]), float(threshold))


def components(nodes: int, rows, cols) -> tuple[int, np.ndarray]:
    """mikktspace.components compiled (a union-find): (count, labels), numbered as
    scipy.sparse.csgraph.connected_components numbers them (by each component's smallest node)."""
    labels = np.zeros(nodes, dtype=np.int64)
    count = _native.components(int(nodes), _c(rows, np.int64), _c(cols, np.int64), labels)
    return count, labels


def mikk_group_sums(positions, normals, faces, tangent_dir, group, contributes_face, groups: int, flt_min) -> np.ndarray:
    """mikktspace.group_sums compiled, in two passes (the corner weights by fpmath.acos's C twin,
    in threads over ranges of triangles): (groups, 3) weighted sums of the projected unit tangent
    directions."""
    positions, normals = _c(positions, np.float64), _c(normals, np.float64)
    faces = _c(faces, np.int64)
    weights = np.zeros(3 * len(faces))

    def weigh(lo, hi):  # four corners at a time where the CPU has AVX2 (the same bits)
        _native.mikk_corner_weights(positions, normals, faces, lo, hi, weights, float(flt_min), True, ATAN_TABLE)

    _on_ranges(weigh, len(faces))
    summed = np.zeros((groups, 3))
    _native.mikk_sums(
        normals,
        faces,
        _c(tangent_dir, np.float64),
        weights,
        _c(group, np.int64),
        _c(contributes_face, np.uint8),
        summed,
        float(flt_min),
    )
    return summed


def mikk_triangles(positions, mikk_uv, faces, flt_min):
    """mikktspace.triangle_terms compiled: (tangent_dir (m, 3), degenerate, orient_preserving,
    nonzero_area, group_with_any), the four (m,) bool. One range per core."""
    positions, mikk_uv, faces = _c(positions, np.float64), _c(mikk_uv, np.float64), _c(faces, np.int64)
    m = len(faces)
    tangent_dir = np.zeros((m, 3))
    flags = np.zeros(m, dtype=np.uint8)

    def run(start, stop):
        _native.mikk_triangles(positions, mikk_uv, faces, start, stop, tangent_dir, flags, float(flt_min))

    _on_ranges(run, m)
    return (tangent_dir, (flags & 1).astype(bool), (flags & 2).astype(bool), (flags & 4).astype(bool), (flags & 8).astype(bool))


def mikk_weld(positions, normals, uvs) -> np.ndarray:
    """mikktspace.weld compiled: per vertex the lowest index of its bitwise-equal class."""
    welded = np.zeros(len(positions), dtype=np.int64)
    _native.mikk_weld(_c(positions, np.float64), _c(normals, np.float64), _c(uvs, np.float64), welded)
    return welded


def mikk_adjacency(wv, active, n_keys: int) -> np.ndarray:
    """mikktspace.adjacency compiled: (3m,) partner entry of every directed edge, -1 if none."""
    partner_of = np.full(3 * len(wv), -1, dtype=np.int64)
    # A private copy: the kernel validates the indices in a first pass and uses them in later
    # ones, without the GIL; nobody else may change them in between.
    wv = np.array(wv, dtype=np.int64, order="C", copy=True)
    _native.mikk_adjacency(wv, _c(active, np.uint8), int(n_keys), partner_of)
    return partner_of


def _fans(positions, normals, faces, welded, tangent_dir, orientation):
    """What both fan kernels start from: their arrays as the C code takes them, the fans' index
    (start (n + 1,), order (3m,): corner numbers in fan order, largest: the longest fan) and the
    threads' ranges of fans, each holding about the same number of corners."""
    positions, normals = _c(positions, np.float64), _c(normals, np.float64)
    faces, welded = _c(faces, np.int64), _c(welded, np.int64)
    orientation = _c(orientation, np.int8)
    tangent_dir = _c(tangent_dir, np.float64)
    n, corners = len(welded), 3 * len(faces)
    start = np.zeros(n + 1, dtype=np.int64)
    order = np.zeros(corners, dtype=np.int32)
    largest = _native.mikk_fan_index(faces, welded, start, order)
    workers = max(1, min(os.cpu_count() or 1, len(faces) // MIN_BLOCK))
    edges = np.searchsorted(start, np.linspace(0, corners, workers + 1).astype(np.int64)).tolist()
    edges[0], edges[-1] = 0, n
    ranges = list(zip(edges[:-1], edges[1:]))
    return positions, normals, faces, welded, tangent_dir, orientation, start, order, largest, workers, ranges


def mikk_fan_frames(positions, normals, faces, welded, tangent_dir, orientation, flt_min, vanished):
    """mikktspace.fan_frames compiled (tangentbake/_mikk.c): (group (3m,) int32, frames (groups, 4), zero
    (groups,) bool, groups, vertex_group (n,), uniform). The corners are sorted into fans by
    welded index; the fans' groups, then their frames with the corner weights, are found in
    threads over ranges of fans holding about the same number of corners (each fan and each
    corner on its own: the result does not depend on the ranges). Fewer than 2^31 corners
    (fan_frames' numpy version runs above that)."""
    positions, normals, faces, welded, tangent_dir, orientation, start, order, largest, workers, ranges = _fans(
        positions, normals, faces, welded, tangent_dir, orientation
    )
    n, corners = len(welded), 3 * len(faces)
    group = np.zeros(corners, dtype=np.int32)  # each corner's set's root, then its set's number

    def roots(bounds):
        _native.mikk_fan_roots(faces, welded, orientation, start, order, bounds[0], bounds[1], largest, group)

    on_threads(roots, ranges, workers)
    groups = _native.mikk_fan_labels(group)
    frames = np.zeros((groups, 4))
    zero = np.zeros(groups, dtype=np.uint8)
    vertex_group = np.full(n, -2, dtype=np.int64)

    def evaluate(bounds):  # the corner weights in there, sixteen at a time where the CPU has AVX2 (the same bits)
        return _native.mikk_fan_frames(
            positions,
            normals,
            faces,
            tangent_dir,
            orientation,
            start,
            order,
            bounds[0],
            bounds[1],
            largest,
            group,
            frames,
            zero,
            vertex_group,
            float(flt_min),
            float(vanished),
            True,
            ATAN_TABLE,
        )

    uniform = all(on_threads(evaluate, ranges, workers))
    return group, frames, zero.view(bool), groups, vertex_group, uniform


def mikk_fan_vertex_frames(positions, normals, faces, welded, tangent_dir, orientation, flt_min, vanished):
    """mikktspace.fan_vertex_frames compiled (tangentbake/_mikk.c): mikk_fan_roots and
    mikk_fan_frames in one pass over each fan, each vertex taking its group's frame, or None where
    a vertex would need a split (or a triangle has no orientation, or a group's sum vanished).
    The same threads over ranges of fans as mikk_fan_frames (each fan on its own: the result does
    not depend on the ranges). Fewer than 2^31 corners."""
    positions, normals, faces, welded, tangent_dir, orientation, start, order, largest, workers, ranges = _fans(
        positions, normals, faces, welded, tangent_dir, orientation
    )
    n = len(welded)
    tangents = np.zeros((n, 4))
    vertex_root = np.full(n, -1, dtype=np.int32)

    def evaluate(bounds):
        return _native.mikk_fan_vertex_frames(
            positions,
            normals,
            faces,
            welded,
            tangent_dir,
            orientation,
            start,
            order,
            bounds[0],
            bounds[1],
            largest,
            tangents,
            vertex_root,
            float(flt_min),
            float(vanished),
            True,
            ATAN_TABLE,
        )

    answers = on_threads(evaluate, ranges, workers)
    if not all(simple for simple, _ in answers):
        return None
    return tangents, sum(met for _, met in answers) == n
