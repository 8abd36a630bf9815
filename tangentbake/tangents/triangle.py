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

from ..arrays import cross, dot, norm, unit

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
    corner_angle : (m, 3) float64 interior corner angles in radians (0 where not finite)
    area : (m,) float64 triangle areas
    """

    tangent: np.ndarray
    bitangent: np.ndarray
    handedness: np.ndarray
    degenerate: np.ndarray
    uv_degenerate: np.ndarray
    position_degenerate: np.ndarray
    corner_angle: np.ndarray | None = None
    area: np.ndarray | None = None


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
    p0 = positions[faces[:, 0]]
    e1 = positions[faces[:, 1]] - p0
    e2 = positions[faces[:, 2]] - p0
    del p0
    t0 = uvs[faces[:, 0]]
    d1 = uvs[faces[:, 1]] - t0
    d2 = uvs[faces[:, 2]] - t0
    del t0

    normal = cross(e1, e2)
    normal_length2 = dot(normal, normal)
    e1_length2 = dot(e1, e1)
    e2_length2 = dot(e2, e2)
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    # A NaN or inf anywhere in a triangle's positions or UVs reaches its cross product or its
    # determinant (inf * 0 and inf - inf are NaN), so two checks cover all twelve inputs.
    finite = np.isfinite(normal_length2) & np.isfinite(det)
    # Squared form of |e1 x e2| > eps |e1| |e2|: no square roots on the hot path.
    position_degenerate = ~(normal_length2 > POSITION_EPSILON**2 * e1_length2 * e2_length2)

    # Corner angles from the shared |e1 x e2| and each corner's edge dot product (atan2 is
    # accurate near 0 and pi, and needs no normalized edges).
    twice_area = np.sqrt(normal_length2)
    e1_dot_e2 = dot(e1, e2)
    angle = np.zeros(faces.shape, dtype=np.float64)
    angle[:, 0] = np.arctan2(twice_area, e1_dot_e2)
    angle[:, 1] = np.arctan2(twice_area, e1_length2 - e1_dot_e2)  # (p0 - p1).(p2 - p1)
    angle[:, 2] = np.arctan2(twice_area, e2_length2 - e1_dot_e2)  # (p0 - p2).(p1 - p2)

    if method == "seed":
        # The tutorial's variant: normalize the edges first. Kept faithfully for comparison.
        e1, e2, d1, d2 = unit(e1), unit(e2), unit(d1), unit(d2)
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        uv_degenerate = ~(np.abs(det) >= SEED_DET_EPSILON)
    else:
        uv_length2 = (d1[:, 0] ** 2 + d1[:, 1] ** 2) * (d2[:, 0] ** 2 + d2[:, 1] ** 2)
        uv_degenerate = ~(det * det > UV_EPSILON**2 * uv_length2)
    uv_degenerate |= ~finite
    position_degenerate |= ~finite

    # T = (dv2 e1 - dv1 e2) / det; only its direction is kept, so multiply by sign(det) instead
    # of dividing (and a tiny det can no longer overflow).
    det_sign = np.sign(det)
    tangent = e1 * (d2[:, 1] * det_sign)[:, None]
    tangent -= e2 * (d1[:, 1] * det_sign)[:, None]
    tangent = unit(tangent)
    bitangent = None
    face_normal = normals[faces[:, 0]] + normals[faces[:, 1]]
    face_normal += normals[faces[:, 2]]
    handedness = -det_sign * np.sign(dot(face_normal, normal))
    if method == "seed":
        bitangent = unit((d1[:, 0, None] * e2 - d2[:, 0, None] * e1) * det_sign[:, None])
        # Degenerate seed triangles still contribute the tutorial's fixed frame; its handedness
        # is then decided from that frame exactly as the tutorial does (B against N x T).
        tangent[uv_degenerate] = (1.0, 0.0, 0.0)
        bitangent[uv_degenerate] = (0.0, 0.0, 1.0)
        n_unit = unit(face_normal[uv_degenerate])
        seed_sign = np.sign(dot(cross(n_unit, tangent[uv_degenerate]), bitangent[uv_degenerate]))
        handedness[uv_degenerate] = -seed_sign
        degenerate = position_degenerate
    else:
        degenerate = uv_degenerate | position_degenerate
        tangent[degenerate] = 0.0
    handedness[handedness == 0.0] = 1.0
    angle[~finite] = 0.0
    return TriangleFrames(
        tangent=tangent,
        bitangent=bitangent,
        handedness=handedness,
        degenerate=degenerate,
        uv_degenerate=uv_degenerate,
        position_degenerate=position_degenerate,
        corner_angle=angle,
        area=0.5 * np.where(finite, twice_area, 0.0),
    )


def corner_angles(positions, faces) -> np.ndarray:
    """(m, 3) float64 interior angle of each triangle corner, in radians."""
    p0 = positions[faces[:, 0]]
    e1 = positions[faces[:, 1]] - p0
    e2 = positions[faces[:, 2]] - p0
    twice_area = norm(cross(e1, e2))
    e1_dot_e2 = dot(e1, e2)
    return np.stack([np.arctan2(twice_area, e1_dot_e2), np.arctan2(twice_area, dot(e1, e1) - e1_dot_e2),
                     np.arctan2(twice_area, dot(e2, e2) - e1_dot_e2)], axis=1)


def triangle_areas(positions, faces) -> np.ndarray:
    """(m,) float64 area of each triangle."""
    p = positions[faces]
    return 0.5 * norm(cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
