"""Per-texel tangent frames and the change of basis between tangent and object space.

The frame at a texel is what a renderer following MikkTSpace's pixel rule builds there: the
vertex normal N and tangent T interpolated **unnormalized** with the texel centre's barycentric
weights, B = w · cross(N, T) with the triangle's w (one value per triangle, the output contract),
and

    tangent -> object:  n = normalize(x·T + y·B + z·N)
    object -> tangent:  (x, y, z) = normalize([T B N]^-1 · n)

The interpolated frame is not orthonormal, so the inverse is the true inverse (rows
cross(B, N), cross(N, T), cross(T, B) over det = T · cross(B, N), in the closed form
:func:`to_tangent` gives), not the transpose: reading the result back through the same frame
gives n again. Everything is component-wise + − × ÷ and sqrt,
the same bits on every CPU (docs/reproducibility.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import Primitive

# A frame whose |N x T|^2 is below this fraction of |N|^2 |T|^2 (sin of the angle between N and T
# below 1e-6) has no usable inverse.
SINGULAR = 1e-12


@dataclass
class Basis:
    """The corner normals and tangents of triangles: what a texel's frame is interpolated from.

    normals, tangents : (m, 3, 3) float64, [triangle, corner, xyz]
    w : (m,) float64, ±1 per triangle
    """

    normals: np.ndarray
    tangents: np.ndarray
    w: np.ndarray

    @classmethod
    def of(cls, primitives: list[Primitive]) -> "Basis":
        """The frames of ``primitives``' triangles, in order (triangle indices run on across them)."""
        normals = np.concatenate([p.normals[p.faces] for p in primitives])
        tangents = np.concatenate([p.tangents[p.faces, :3] for p in primitives])
        w = np.concatenate([p.tangents[p.faces[:, 0], 3] for p in primitives])
        return cls(normals, tangents, np.where(w < 0.0, -1.0, 1.0))


def corner_attributes(bases: list[Basis]) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """The corner values of several bases stacked for one interpolation, (m, 3, j), and per basis
    the rows (normal, tangent) its N and T start at; bases with equal normals share theirs."""
    columns, slots = [], []
    for basis in bases:
        normal = next((slot[0] for other, slot in zip(bases, slots) if np.array_equal(other.normals, basis.normals)), None)
        if normal is None:
            normal = 3 * len(columns)
            columns.append(basis.normals)
        tangent = 3 * len(columns)
        columns.append(basis.tangents)
        slots.append((normal, tangent))
    return np.concatenate(columns, axis=2), slots


def frame(values: np.ndarray, slot: tuple[int, int]):
    """(T, N) at texels from interpolated corner values (j, k): each a tuple of three (k,) arrays."""
    n = (values[slot[0]], values[slot[0] + 1], values[slot[0] + 2])
    t = (values[slot[1]], values[slot[1] + 1], values[slot[1] + 2])
    return t, n


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def to_object(t, n, w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Tangent-space vectors v (3, k) to (unnormalized) object space: x·T + y·B + z·N with
    B = w · cross(N, T), w per texel."""
    c = _cross(n, t)
    y = w * v[1]
    out = np.empty_like(v)
    for i in range(3):
        out[i] = v[0] * t[i] + y * c[i] + v[2] * n[i]
    return out


def to_tangent(t, n, w: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object-space vectors v (3, k) to tangent space through the inverse of [T B N]; (result
    up to a positive scale, singular (k,) bool: frames with no usable inverse).

    With B = w · cross(N, T) = w · C the inverse has a closed form: its rows are cross(B, N) =
    w (|N|² T − (N·T) N), cross(N, T) = C and cross(T, B) = w (|T|² N − (N·T) T), over
    det = w |C|². w² = 1, so up to the positive factor 1 / |C|² the result is

        (|N|² (T·v) − (N·T)(N·v),  w (C·v),  |T|² (N·v) − (N·T)(T·v)),

    the exact inverse's direction (the interpolated frame is not orthonormal: the transpose would
    not invert it) with about half the operations. Singular: N and T (nearly) parallel,
    |C|² ≤ 1e-12 |N|² |T|², or either zero.
    """
    c = _cross(n, t)
    nn, tt, nt = _dot(n, n), _dot(t, t), _dot(n, t)
    tv, nv = _dot(t, v), _dot(n, v)
    singular = ~(_dot(c, c) > SINGULAR * nn * tt)
    out = np.empty_like(v)
    out[0] = nn * tv - nt * nv
    out[1] = w * _dot(c, v)
    out[2] = tt * nv - nt * tv
    return out, singular


def normalize(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3, k) vectors scaled to unit length; (result, zero (k,) bool: rows of length 0, left 0)."""
    length = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    zero = ~(length > 0.0)
    return v / np.where(zero, 1.0, length), zero
