"""Per-triangle tangent frames: the edge / UV-determinant method.

For a triangle with corners p0, p1, p2 and UVs (u, v):

    e1 = p1 - p0, e2 = p2 - p0, (du1, dv1) = uv1 - uv0, (du2, dv2) = uv2 - uv0
    det = du1*dv2 - du2*dv1                  (twice the signed UV area)
    T   = (dv2*e1 - dv1*e2) / det            (= dP/du)
    B   = (du1*e2 - du2*e1) / det            (= dP/dv)

Degeneracy is decided by scale-relative tests so that uniformly scaling positions or UVs never
changes a decision (DirectXMesh's absolute |det| <= 1e-4 makes a 200x200 grid reverse its frames;
see the anchors report, D5):

* UV-degenerate: |det| <= UV_EPSILON * |uv_e1| * |uv_e2| (the sine of the UV corner angle is ~0,
  including zero-length UV edges);
* position-degenerate: |e1 x e2| <= POSITION_EPSILON * |e1| * |e2| (coincident or collinear).

A degenerate triangle gets no say in any vertex frame (its weight is 0); see vertex.py.

Handedness uses the glTF rule (DESIGN.md): with stored glTF UVs (v down) the bitangent
B = w * cross(N, T) must point toward decreasing v, so w = -sign(N . (T x B)). Since
T x B = (e1 x e2) / det, that is w = -sign(det) * sign(N . (e1 x e2)), where N is the sum of the
triangle's corner normals, so w is one value per triangle by construction.

The ``seed`` variant reproduces the 2011 tutorial this project started from: it normalizes both
position edges and both UV edges before solving (wrong for anisotropic or sheared UVs: 20.18 deg
on the anchors report's section 6 triangle) and falls back to T = (1, 0, 0), B = (0, 0, 1) when
|det| < 1e-6 of the normalized edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UV_EPSILON = 1e-9
POSITION_EPSILON = 1e-9
SEED_DET_EPSILON = 1e-6


@dataclass(frozen=True)
class TriangleFrames:
    """Per-triangle results.

    tangent : (m, 3) float64, unit direction of dP/du (zero on degenerate triangles)
    bitangent : (m, 3) float64 unit direction of dP/dv for ``seed`` (its handedness test needs
        it), None for ``exact``
    handedness : (m,) float64, the glTF w of the triangle, +1 or -1 (+1 where undecidable)
    degenerate : (m,) bool, True where the triangle gets no weight
    uv_degenerate, position_degenerate : (m,) bool, the two reasons, for reporting
    """

    tangent: np.ndarray
    bitangent: np.ndarray
    handedness: np.ndarray
    degenerate: np.ndarray
    uv_degenerate: np.ndarray
    position_degenerate: np.ndarray


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(v, v))


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Component-wise sums beat einsum and np.sum(axis=-1) on (m, 3) arrays by about 2x.
    total = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    if a.shape[-1] == 3:
        total += a[..., 2] * b[..., 2]
    return total


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross handles general shapes and broadcasting; this is about 3x faster for (m, 3).
    out = np.zeros(a.shape, dtype=np.float64)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of v scaled to unit length; zero rows stay zero."""
    length = _norm(v)
    safe = np.where(length > 0.0, length, 1.0)
    return v / safe[..., None]


def triangle_frames(positions, uvs, normals, faces, method: str = "exact") -> TriangleFrames:
    """Unit tangent (and for ``seed`` bitangent) directions, handedness and degeneracy per triangle.

    positions : (n, 3) float64
    uvs : (n, 2) float64, glTF convention
    normals : (n, 3) float64, unit
    faces : (m, 3) int64
    method : "exact" or "seed"
    """
    if method not in ("exact", "seed"):
        raise ValueError(f"triangle_frames: unknown method {method!r}")
    p0, p1, p2 = (positions[faces[:, k]] for k in range(3))
    t0, t1, t2 = (uvs[faces[:, k]] for k in range(3))
    e1 = p1 - p0
    e2 = p2 - p0
    d1 = t1 - t0
    d2 = t2 - t0
    finite = np.isfinite(e1).all(axis=1) & np.isfinite(e2).all(axis=1) & np.isfinite(d1).all(axis=1) & np.isfinite(d2).all(axis=1)

    cross = _cross(e1, e2)
    # Squared form of |e1 x e2| > eps |e1| |e2|: no square roots on the hot path.
    position_degenerate = ~(_dot(cross, cross) > POSITION_EPSILON**2 * _dot(e1, e1) * _dot(e2, e2))

    if method == "seed":
        # The tutorial's variant: normalize the edges first. Kept faithfully for comparison.
        e1, e2, d1, d2 = _unit(e1), _unit(e2), _unit(d1), _unit(d2)
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        uv_degenerate = ~(np.abs(det) >= SEED_DET_EPSILON)
    else:
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        uv_length2 = (d1[:, 0] ** 2 + d1[:, 1] ** 2) * (d2[:, 0] ** 2 + d2[:, 1] ** 2)
        uv_degenerate = ~(det * det > UV_EPSILON**2 * uv_length2)
    uv_degenerate |= ~finite
    position_degenerate |= ~finite

    # T = (dv2 e1 - dv1 e2) / det; only its direction is kept, so multiply by sign(det) instead
    # of dividing (and the division by a tiny det can no longer overflow).
    det_sign = np.sign(det)
    tangent = _unit((d2[:, 1, None] * e1 - d1[:, 1, None] * e2) * det_sign[:, None])
    bitangent = None
    face_normal = normals[faces[:, 0]] + normals[faces[:, 1]] + normals[faces[:, 2]]
    handedness = -det_sign * np.sign(_dot(face_normal, cross))
    if method == "seed":
        bitangent = _unit((d1[:, 0, None] * e2 - d2[:, 0, None] * e1) * det_sign[:, None])
        # Degenerate seed triangles still contribute the tutorial's fixed frame; its handedness
        # is then decided from that frame exactly as the tutorial does (B against N x T).
        tangent[uv_degenerate] = (1.0, 0.0, 0.0)
        bitangent[uv_degenerate] = (0.0, 0.0, 1.0)
        n_unit = _unit(face_normal[uv_degenerate])
        seed_sign = np.sign(_dot(_cross(n_unit, tangent[uv_degenerate]), bitangent[uv_degenerate]))
        handedness[uv_degenerate] = -seed_sign
        degenerate = position_degenerate
    else:
        degenerate = uv_degenerate | position_degenerate
        tangent[degenerate] = 0.0
    handedness[handedness == 0.0] = 1.0
    return TriangleFrames(
        tangent=tangent,
        bitangent=bitangent,
        handedness=handedness,
        degenerate=degenerate,
        uv_degenerate=uv_degenerate,
        position_degenerate=position_degenerate,
    )


def corner_angles(positions, faces) -> np.ndarray:
    """(m, 3) float64 interior angle of each triangle corner, in radians (0 at zero-length edges).

    arccos of the dot of unit edges: its error near 0 and pi (about 1e-8 rad) is irrelevant for
    a weight, and it is several times cheaper than atan2(|a x b|, a.b) on every corner.
    """
    p0, p1, p2 = (positions[faces[:, k]] for k in range(3))
    a = _unit(p1 - p0)
    b = _unit(p2 - p1)
    c = _unit(p0 - p2)
    cosines = np.stack([-_dot(c, a), -_dot(a, b), -_dot(b, c)], axis=1)
    angles = np.arccos(np.clip(cosines, -1.0, 1.0))
    zero_edge = np.stack([~a.any(axis=1) | ~c.any(axis=1), ~a.any(axis=1) | ~b.any(axis=1), ~b.any(axis=1) | ~c.any(axis=1)], axis=1)
    angles[zero_edge] = 0.0
    return angles


def triangle_areas(positions, faces) -> np.ndarray:
    """(m,) float64 area of each triangle."""
    p = positions[faces]
    return 0.5 * _norm(_cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
