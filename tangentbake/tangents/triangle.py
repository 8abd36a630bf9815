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
    bitangent : (m, 3) float64, unit direction of dP/dv (zero on degenerate triangles)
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
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of v scaled to unit length; zero rows stay zero."""
    length = _norm(v)
    safe = np.where(length > 0.0, length, 1.0)
    return v / safe[..., None]


def triangle_frames(positions, uvs, normals, faces, method: str = "exact") -> TriangleFrames:
    """Unit tangent and bitangent directions, handedness and degeneracy of every triangle.

    positions : (n, 3) float64
    uvs : (n, 2) float64, glTF convention
    normals : (n, 3) float64, unit
    faces : (m, 3) int64
    method : "exact" or "seed"
    """
    p = positions[faces]  # (m, 3, 3)
    t = uvs[faces]  # (m, 3, 2)
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    d1 = t[:, 1] - t[:, 0]
    d2 = t[:, 2] - t[:, 0]
    finite = np.isfinite(p).all(axis=(1, 2)) & np.isfinite(t).all(axis=(1, 2))

    cross = np.cross(e1, e2)
    position_degenerate = ~(_norm(cross) > POSITION_EPSILON * _norm(e1) * _norm(e2))

    if method == "seed":
        # The tutorial's variant: normalize the edges first. Kept faithfully for comparison.
        e1 = _unit(e1)
        e2 = _unit(e2)
        d1 = _unit(d1)
        d2 = _unit(d2)
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        uv_degenerate = ~(np.abs(det) >= SEED_DET_EPSILON)
    elif method == "exact":
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        uv_degenerate = ~(np.abs(det) > UV_EPSILON * _norm(d1) * _norm(d2))
    else:
        raise ValueError(f"triangle_frames: unknown method {method!r}")

    uv_degenerate |= ~finite
    position_degenerate |= ~finite
    safe_det = np.where(uv_degenerate, 1.0, det)
    tangent = (d2[:, 1, None] * e1 - d1[:, 1, None] * e2) / safe_det[:, None]
    bitangent = (d1[:, 0, None] * e2 - d2[:, 0, None] * e1) / safe_det[:, None]
    tangent = _unit(tangent)
    bitangent = _unit(bitangent)

    face_normal = normals[faces].sum(axis=1)
    orientation = np.einsum("ij,ij->i", face_normal, cross)
    handedness = -np.sign(det) * np.sign(orientation)
    if method == "seed":
        # Degenerate seed triangles still contribute the tutorial's fixed frame; its handedness
        # is then decided from that frame exactly as the tutorial does (B against N x T).
        tangent[uv_degenerate] = (1.0, 0.0, 0.0)
        bitangent[uv_degenerate] = (0.0, 0.0, 1.0)
        n_unit = _unit(face_normal[uv_degenerate])
        seed_sign = np.sign(np.einsum("ij,ij->i", np.cross(n_unit, tangent[uv_degenerate]), bitangent[uv_degenerate]))
        handedness[uv_degenerate] = -seed_sign
        degenerate = position_degenerate | ~finite
    else:
        degenerate = uv_degenerate | position_degenerate
        tangent[degenerate] = 0.0
        bitangent[degenerate] = 0.0
    handedness = np.where(handedness == 0.0, 1.0, handedness)
    return TriangleFrames(
        tangent=tangent,
        bitangent=bitangent,
        handedness=handedness,
        degenerate=degenerate,
        uv_degenerate=uv_degenerate,
        position_degenerate=position_degenerate,
    )


def corner_angles(positions, faces) -> np.ndarray:
    """(m, 3) float64 interior angle of each triangle corner, in radians (0 on zero edges)."""
    p = positions[faces]
    a = _unit(p[:, [1, 2, 0]] - p)  # edge to the next corner
    b = _unit(p[:, [2, 0, 1]] - p)  # edge to the previous corner
    # atan2 of |a x b| and a.b is accurate for tiny and near-pi angles, unlike acos.
    sin = _norm(np.cross(a, b))
    cos = np.einsum("...i,...i->...", a, b)
    return np.arctan2(sin, cos)


def triangle_areas(positions, faces) -> np.ndarray:
    """(m,) float64 area of each triangle."""
    p = positions[faces]
    return 0.5 * _norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
