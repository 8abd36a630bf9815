"""Per-texel tangent frames and the change of basis between tangent and object space.

The frame at a texel is what a renderer following MikkTSpace's pixel rule builds there: the
vertex normal N and tangent T interpolated **unnormalized** with the texel centre's barycentric
weights, B = w · cross(N, T) with the triangle's w (one value per triangle, the output contract),
and

    tangent -> object:  n = normalize(x·T + y·B + z·N)
    object -> tangent:  (x, y, z) = normalize([T B N]^-1 · n)

The interpolated frame is not orthonormal, so the inverse is the true inverse (rows
cross(B, N), cross(N, T), cross(T, B) over det = T · cross(B, N)), not the transpose: reading the
result back through the same frame gives n again. Everything is component-wise + − × ÷ and sqrt,
the same bits on every CPU (docs/reproducibility.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import Primitive

# A frame whose |det| is below this fraction of |T| |B| |N| has no usable inverse.
SINGULAR = 1e-9


@dataclass
class CornerFrames:
    """Corner normals and tangents of triangles, component-major for whole-array gathers.

    normal[c][k], tangent[c][k] : (m,) float64, component c of corner k of each triangle
    w : (m,) float64, ±1 per triangle
    """

    normal: list[list[np.ndarray]]
    tangent: list[list[np.ndarray]]
    w: np.ndarray

    @classmethod
    def of(cls, primitives: list[Primitive]) -> "CornerFrames":
        """The frames of ``primitives``' triangles, in order (triangle indices run on across them)."""
        faces = [p.faces for p in primitives]
        normal = [[np.concatenate([p.normals[f[:, k], c] for p, f in zip(primitives, faces)]) for k in range(3)] for c in range(3)]
        tangent = [[np.concatenate([p.tangents[f[:, k], c] for p, f in zip(primitives, faces)]) for k in range(3)] for c in range(3)]
        w = np.concatenate([p.tangents[f[:, 0], 3] for p, f in zip(primitives, faces)])
        return cls(normal, tangent, np.where(w < 0.0, -1.0, 1.0))

    def at(self, triangles: np.ndarray, weights: np.ndarray):
        """(T, B, N) at texels: each a tuple of three (k,) arrays."""
        w0, w1, w2 = weights[0], weights[1], weights[2]

        def interpolate(corners):
            return tuple(corners[c][0][triangles] * w0 + corners[c][1][triangles] * w1 + corners[c][2][triangles] * w2
                         for c in range(3))

        n = interpolate(self.normal)
        t = interpolate(self.tangent)
        sign = self.w[triangles]
        b = tuple(sign * x for x in _cross(n, t))
        return t, b, n


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def to_object(frames: CornerFrames, triangles, weights, v: np.ndarray) -> np.ndarray:
    """Tangent-space vectors v (3, k) to (unnormalized) object space: x·T + y·B + z·N."""
    t, b, n = frames.at(triangles, weights)
    out = np.empty_like(v)
    for c in range(3):
        out[c] = v[0] * t[c] + v[1] * b[c] + v[2] * n[c]
    return out


def to_tangent(frames: CornerFrames, triangles, weights, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Object-space vectors v (3, k) to tangent space through the inverse of [T B N];
    (unnormalized result, singular (k,) bool: frames with no usable inverse)."""
    t, b, n = frames.at(triangles, weights)
    r0, r1, r2 = _cross(b, n), _cross(n, t), _cross(t, b)
    det = _dot(t, r0)
    scale = np.sqrt(_dot(t, t) * _dot(b, b) * _dot(n, n))
    singular = ~(np.abs(det) > SINGULAR * scale)
    safe = np.where(singular, 1.0, det)
    out = np.empty_like(v)
    out[0] = _dot(r0, v) / safe
    out[1] = _dot(r1, v) / safe
    out[2] = _dot(r2, v) / safe
    return out, singular


def normalize(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3, k) vectors scaled to unit length; (result, zero (k,) bool: rows of length 0, left 0)."""
    length = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    zero = ~(length > 0.0)
    return v / np.where(zero, 1.0, length), zero
