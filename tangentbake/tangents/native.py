"""The compiled kernels of the exact method (tangentbake/_native.c), behind numpy-shaped calls.

The exact method has two implementations of its per-triangle frames and of its per-vertex sum
and projection: whole-array numpy (triangle.py, vertex.py) and one fused C pass each (here).
They make the same decisions with the same arithmetic in the same order, so their results are
bit-identical (tests/test_native.py holds them to that). The C
version is used when the extension was built, which ``pip install`` does wherever a C compiler
is present; TANGENTBAKE_NATIVE=0 in the environment selects the numpy version.
"""

from __future__ import annotations

import os

import numpy as np

from ..arrays import parallel_map

try:
    from .. import _native
except ImportError:  # installed without a C compiler
    _native = None

MIN_BLOCK = 1 << 16  # triangles per thread below which one thread is faster


def available() -> bool:
    """True when the compiled kernels are built and not turned off by TANGENTBAKE_NATIVE=0."""
    return _native is not None and os.environ.get("TANGENTBAKE_NATIVE", "1") != "0"


def _c(array: np.ndarray, dtype) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=dtype)


def _on_ranges(run, m: int) -> None:
    """run(start, stop) over [0, m) cut into one range per core (at least MIN_BLOCK triangles
    each), in threads: the kernels release the GIL and write disjoint rows."""
    workers = max(1, min(os.cpu_count() or 1, m // MIN_BLOCK))
    edges = np.linspace(0, m, workers + 1).astype(np.int64).tolist()
    parallel_map(lambda bounds: run(*bounds), zip(edges[:-1], edges[1:]), workers=workers)


def exact_triangles(positions, uvs, normals, faces, full_weight_ratio: float):
    """The exact method's per-triangle arrays, as triangle.triangle_frames documents them.

    Returns (tangent (m, 3), handedness (m,), uv_degenerate (m,) bool, position_degenerate
    (m,) bool, corner_angle (m, 3), area (m,), conditioning (m,)). Large meshes are cut into one range per core;
    the kernel releases the GIL.
    """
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
        )

    _on_ranges(run, m)
    return (tangent, handedness, uv_degenerate.view(bool), position_degenerate.view(bool), angle, area, conditioning)


def accumulate_and_project(faces, tangent, corner_weight, degenerate, normals, cancel_epsilon):
    """Per-vertex unit tangents: the weighted corner sum, orthogonalized against N and normalized.

    faces (m, 3) into k = len(normals) vertices; corner_weight (m, 3); degenerate (m,) bool
    (those triangles add nothing). Returns (tangents (k, 4) with w = 1, valid (k,) bool).
    """
    k = len(normals)
    summed = np.zeros((k, 4))
    _native.accumulate(
        _c(faces, np.int64), _c(tangent, np.float64), _c(corner_weight, np.float64), _c(degenerate, np.uint8), summed
    )
    tangents = np.zeros((k, 4))
    valid = np.zeros(k, dtype=np.uint8)
    _native.project(summed, _c(normals, np.float64), float(cancel_epsilon), tangents, valid)
    return tangents, valid.view(bool)


def components(nodes: int, rows, cols) -> tuple[int, np.ndarray]:
    """Connected components of the undirected graph with edges rows[e] - cols[e] on ``nodes``
    nodes: (count, labels), numbered as scipy.sparse.csgraph.connected_components numbers them
    (in the order of each component's smallest node)."""
    labels = np.zeros(nodes, dtype=np.int64)
    count = _native.components(int(nodes), _c(rows, np.int64), _c(cols, np.int64), labels)
    return count, labels


def mikk_group_sums(positions, normals, faces, tangent_dir, group, contributes, groups: int) -> np.ndarray:
    """mikktspace._group_sums in two compiled passes (the corner weights by fpmath.acos's C
    twin): (groups, 3) weighted sums of the projected unit tangent directions. tangent_dir
    (m, 3); group (3m,) per corner, < 0 for none; contributes (m,) bool, the triangles that add
    to their groups."""
    positions, normals = _c(positions, np.float64), _c(normals, np.float64)
    faces = _c(faces, np.int64)
    angles = np.zeros((3, len(faces)))
    _native.mikk_angles(positions, normals, faces, angles)
    summed = np.zeros((groups, 3))
    _native.mikk_sums(normals, faces, _c(tangent_dir, np.float64), angles, _c(group, np.int64), _c(contributes, np.uint8), summed)
    return summed


def mikk_triangles(positions, mikk_uv, faces):
    """mikktspace._triangle_terms compiled: (tangent_dir (m, 3), degenerate, orient_preserving,
    nonzero_area, group_with_any), the four (m,) bool. One range per core."""
    positions, mikk_uv, faces = _c(positions, np.float64), _c(mikk_uv, np.float64), _c(faces, np.int64)
    m = len(faces)
    tangent_dir = np.zeros((m, 3))
    flags = np.zeros(m, dtype=np.uint8)

    def run(start, stop):
        _native.mikk_triangles(positions, mikk_uv, faces, start, stop, tangent_dir, flags)

    _on_ranges(run, m)
    return (tangent_dir, (flags & 1).astype(bool), (flags & 2).astype(bool), (flags & 4).astype(bool), (flags & 8).astype(bool))


def mikk_weld(positions, normals, mikk_uv) -> np.ndarray:
    """mikktspace._weld compiled: per vertex the lowest index of its bitwise-equal class."""
    welded = np.zeros(len(positions), dtype=np.int64)
    _native.mikk_weld(_c(positions, np.float64), _c(normals, np.float64), _c(mikk_uv, np.float64), welded)
    return welded


def mikk_adjacency(wv, active, n_keys: int) -> np.ndarray:
    """mikktspace._adjacency compiled: (3m,) partner entry of every directed edge, -1 if none."""
    partner_of = np.full(3 * len(wv), -1, dtype=np.int64)
    # A private copy: the kernel validates the indices in a first pass and uses them in later
    # ones, without the GIL; nobody else may change them in between.
    wv = np.array(wv, dtype=np.int64, order="C", copy=True)
    _native.mikk_adjacency(wv, _c(active, np.uint8), int(n_keys), partner_of)
    return partner_of
