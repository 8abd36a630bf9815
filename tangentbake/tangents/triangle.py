"""Per-triangle tangent frames: the edge / UV-determinant method.

For a triangle with corners p0, p1, p2 and UVs (u, v):

    e1 = p1 - p0, e2 = p2 - p0, (du1, dv1) = uv1 - uv0, (du2, dv2) = uv2 - uv0
    det = du1*dv2 - du2*dv1                  (twice the signed UV area)
    T   = (dv2*e1 - dv1*e2) / det            (= dP/du)
    B   = (du1*e2 - du2*e1) / det            (= dP/dv)

Degeneracy is decided by scale-relative tests so that uniformly scaling positions or UVs never
changes a decision (DirectXMesh's absolute |det| <= 1e-4 makes a 200x200 grid reverse its frames:
docs/research/tangent-anchors.md, D5):

* UV-degenerate: |det| <= UV_EPSILON * |uv_e1| * |uv_e2| (the sine of the UV corner angle is ~0,
  including zero-length UV edges);
* position-degenerate: |e1 x e2| <= POSITION_EPSILON * |e1| * |e2| (coincident or collinear).

A degenerate triangle gets no say in any vertex frame (its weight is 0); see vertex.py.

Handedness uses the glTF rule (docs/conventions.md): with stored glTF UVs (v down) the bitangent
B = w * cross(N, T) must point toward decreasing v, so w = -sign(N . (T x B)). Since
T x B = (e1 x e2) / det, that is w = -sign(det) * sign(N . (e1 x e2)), where N is the sum of the
triangle's corner normals, so w is one value per triangle by construction.

The ``seed`` variant is the "normalize the edges first" method common in tutorials, kept for
comparison: it normalizes both position edges and both UV edges before solving (wrong for
anisotropic or sheared UVs: 20.18 deg on the worked triangle of docs/research/tangent-anchors.md,
section 6) and falls back to T = (1, 0, 0), B = (0, 0, 1) when |det| < 1e-6 of the normalized
edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import fpmath, kernels
from ..arrays import cross, dot, norm, parallel_map, unit
from . import native

UV_EPSILON = 1e-9
POSITION_EPSILON = 1e-9
SEED_DET_EPSILON = 1e-6
# A triangle's weight is scaled by min(1, q / FULL_WEIGHT_RATIO), q = smaller / larger singular
# value of its UV-to-3D map: a UV triangle squashed much flatter than its 3D triangle has an
# ill-conditioned tangent direction and no longer pulls its neighbours' frames (docs/conventions.md).
FULL_WEIGHT_RATIO = 0.1


@dataclass(frozen=True)
class TriangleFrames:
    """Per-triangle results.

    tangent : (m, 3) float64, unit direction of dP/du (zero on degenerate triangles)
    bitangent : (m, 3) float64 unit direction of dP/dv for ``seed`` (its handedness test needs
        it), None for ``exact``
    handedness : (m,) float64, the glTF w of the triangle, +1 or -1 (+1 where undecidable or not finite)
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
    conditioning: np.ndarray | None = None


def _columns(values: np.ndarray) -> list[np.ndarray]:
    """Contiguous copies of the columns of an (n, k) array.

    Every step below is a 1-D pass over contiguous arrays: on 1M triangles that runs about twice
    as fast as the same arithmetic on (m, 3) rows, whose column slices are strided, and the
    gathers become 1-D takes.
    """
    return [np.ascontiguousarray(values[:, k]) for k in range(values.shape[1])]


CHUNK = 1 << 16  # triangles per block: a block's ~40 temporaries (0.5 MB each) stay in cache


def triangle_frames(positions, uvs, normals, faces, method: str = "exact") -> TriangleFrames:
    """Unit tangent (and for ``seed`` bitangent) directions, handedness and degeneracy per triangle.

    positions : (n, 3) float64
    uvs : (n, 2) float64, glTF convention
    normals : (n, 3) float64, unit
    faces : (m, 3) int64
    method : "exact" or "seed"

    ``exact`` runs exact_triangles (compiled where it is built, see kernels.py). The numpy
    version cuts large meshes into blocks of CHUNK triangles, each block's arithmetic runs on
    cache-sized arrays, and the blocks run on all cores (numpy releases the GIL inside each
    operation). Results do not depend on the block size.
    """
    if method not in ("exact", "seed"):
        raise ValueError(f"triangle_frames: unknown method {method!r}")
    if method == "seed":
        return _blocked_frames(positions, uvs, normals, faces, "seed", UV_EPSILON, POSITION_EPSILON, FULL_WEIGHT_RATIO)
    tangent, handedness, uv_degenerate, position_degenerate, angle, area, conditioning = exact_triangles(
        positions, uvs, normals, faces, UV_EPSILON, POSITION_EPSILON, FULL_WEIGHT_RATIO
    )
    return TriangleFrames(
        tangent=tangent,
        bitangent=None,
        handedness=handedness,
        degenerate=uv_degenerate | position_degenerate,
        uv_degenerate=uv_degenerate,
        position_degenerate=position_degenerate,
        corner_angle=angle,
        area=area,
        conditioning=conditioning,
    )


@kernels.twin(native.exact_triangles)
def exact_triangles(positions, uvs, normals, faces, uv_epsilon, position_epsilon, full_weight_ratio):
    """The exact method's per-triangle arrays: (tangent (m, 3), handedness (m,), uv_degenerate
    (m,) bool, position_degenerate (m,) bool, corner_angle (m, 3), area (m,), conditioning (m,)),
    as TriangleFrames documents them (numpy version; native.exact_triangles is its twin)."""
    frames = _blocked_frames(positions, uvs, normals, faces, "exact", uv_epsilon, position_epsilon, full_weight_ratio)
    return (
        frames.tangent,
        frames.handedness,
        frames.uv_degenerate,
        frames.position_degenerate,
        frames.corner_angle,
        frames.area,
        frames.conditioning,
    )


def _blocked_frames(positions, uvs, normals, faces, method, uv_epsilon, position_epsilon, full_weight_ratio):
    """The numpy frames of either method, in blocks of CHUNK triangles on all cores."""
    p = _columns(positions)
    t = _columns(uvs)
    n = _columns(normals)
    m = len(faces)
    limits = (uv_epsilon, position_epsilon, full_weight_ratio)
    if m <= CHUNK:
        return _block_frames(p, t, n, faces, method, *limits)
    blocks = parallel_map(lambda start: _block_frames(p, t, n, faces[start : start + CHUNK], method, *limits), range(0, m, CHUNK))
    if method == "seed":
        tangent = np.concatenate([b.tangent for b in blocks])
        bitangent = np.concatenate([b.bitangent for b in blocks])
    else:
        # keep the (m, 3) view over a (3, m) array: the vertex stage reads whole columns
        tangent = np.concatenate([b.tangent.T for b in blocks], axis=1).T
        bitangent = None
    return TriangleFrames(
        tangent=tangent,
        bitangent=bitangent,
        **{
            name: np.concatenate([getattr(b, name) for b in blocks])
            for name in ("handedness", "degenerate", "uv_degenerate", "position_degenerate", "corner_angle", "area")
        },
        conditioning=None if method == "seed" else np.concatenate([b.conditioning for b in blocks]),
    )


def _dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _block_frames(p, t, n, faces, method, uv_epsilon, position_epsilon, full_weight_ratio) -> TriangleFrames:
    """triangle_frames for one block of faces; p, t, n are the vertex attribute columns."""
    corner = _columns(faces)
    # 1. edges e1 = p1 - p0, e2 = p2 - p0 and UV edges d1, d2, one component at a time
    e1 = [c.take(corner[1]) - c.take(corner[0]) for c in p]
    e2 = [c.take(corner[2]) - c.take(corner[0]) for c in p]
    d1 = [c.take(corner[1]) - c.take(corner[0]) for c in t]
    d2 = [c.take(corner[2]) - c.take(corner[0]) for c in t]
    det = d1[0] * d2[1] - d2[0] * d1[1]
    # 2. the 3D side: face normal, its length, position degeneracy, corner angles
    normal, twice_area, finite, position_degenerate, angle = _triangle_geometry(e1, e2, det, position_epsilon)
    # 3. UV degeneracy
    if method == "seed":
        # The seed variant: normalize the edges first. Kept faithfully for comparison.
        e1, e2, d1, d2 = (list(unit(np.stack(v, axis=1)).T) for v in (e1, e2, d1, d2))
        det = d1[0] * d2[1] - d2[0] * d1[1]
        uv_degenerate = ~(np.abs(det) >= SEED_DET_EPSILON)
    else:
        uv_length2 = (d1[0] * d1[0] + d1[1] * d1[1]) * (d2[0] * d2[0] + d2[1] * d2[1])
        uv_degenerate = ~(det * det > uv_epsilon**2 * uv_length2)
    uv_degenerate |= ~finite
    position_degenerate |= ~finite
    # 4. the unit tangent direction (and for exact the UV map's conditioning)
    det_sign = np.sign(det)
    tangent, conditioning = _tangent_direction(
        e1, e2, d1, d2, det, det_sign, twice_area, None if method == "seed" else full_weight_ratio
    )
    # 5. handedness by the glTF rule
    face_normal = [c.take(corner[0]) + c.take(corner[1]) + c.take(corner[2]) for c in n]
    handedness = -det_sign * np.sign(_dot3(face_normal, normal))
    bitangent = None
    if method == "seed":
        tangent, bitangent = _seed_frames(tangent, e1, e2, d1, d2, det_sign, face_normal, uv_degenerate, handedness)
        degenerate = position_degenerate
    else:
        degenerate = uv_degenerate | position_degenerate
        tangent[:, degenerate] = 0.0
        conditioning[degenerate] = 0.0
        tangent = tangent.T  # (m, 3) view whose columns stay contiguous for the vertex stage
    handedness[~(np.abs(handedness) > 0.0)] = 1.0  # undecidable (0) or not finite (NaN): +1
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
        conditioning=conditioning,
    )


def _triangle_geometry(e1, e2, det, position_epsilon):
    """(normal e1 x e2 as components, |e1 x e2|, finite, position_degenerate, corner angles (m, 3))."""
    normal = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]]
    normal_length2 = _dot3(normal, normal)
    e1_length2 = _dot3(e1, e1)
    e2_length2 = _dot3(e2, e2)
    # A NaN or inf anywhere in a triangle's positions or UVs reaches its cross product or its
    # determinant (inf * 0 and inf - inf are NaN), so two checks cover all twelve inputs.
    finite = np.isfinite(normal_length2) & np.isfinite(det)
    # Squared form of |e1 x e2| > eps |e1| |e2|: no square roots for the decision.
    position_degenerate = ~(normal_length2 > position_epsilon**2 * e1_length2 * e2_length2)
    # Corner angles from the shared |e1 x e2| and each corner's edge dot product (atan2 is
    # accurate near 0 and pi, and needs no normalized edges).
    twice_area = np.sqrt(normal_length2)
    e1_dot_e2 = _dot3(e1, e2)
    angle = np.stack(
        [
            fpmath.atan2(twice_area, e1_dot_e2),
            fpmath.atan2(twice_area, e1_length2 - e1_dot_e2),  # (p0 - p1).(p2 - p1)
            fpmath.atan2(twice_area, e2_length2 - e1_dot_e2),  # (p0 - p2).(p1 - p2)
        ],
        axis=1,
    )
    return normal, twice_area, finite, position_degenerate, angle


def _tangent_direction(e1, e2, d1, d2, det, det_sign, twice_area, full_weight_ratio):
    """(unit tangent (3, m), conditioning (m,) or None when full_weight_ratio is None)."""
    # T = (dv2 e1 - dv1 e2) / det; only its direction is kept, so multiply by sign(det) instead
    # of dividing (and a tiny det can no longer overflow).
    a = d2[1] * det_sign
    b = d1[1] * det_sign
    tangent = np.stack([e1[k] * a - e2[k] * b for k in range(3)])  # (3, m)
    t2 = _dot3(tangent, tangent)
    length = np.sqrt(t2)
    conditioning = None
    if full_weight_ratio is not None:
        # q = smaller / larger singular value of the UV-to-3D map [dP/du dP/dv]: with T, B its
        # columns times |det|, q / (1 + q^2) = |T x B| / (|T|^2 + |B|^2) = |det| |e1 x e2| / (...)
        bit = [(d1[0] * e2[k] - d2[0] * e1[k]) * det_sign for k in range(3)]
        denominator = t2 + _dot3(bit, bit)
        del bit
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(denominator > 0.0, np.abs(det) * twice_area / np.where(denominator > 0.0, denominator, 1.0), 0.0)
        q = 2.0 * ratio / (1.0 + np.sqrt(np.maximum(0.0, 1.0 - 4.0 * ratio * ratio)))
        conditioning = np.minimum(q / full_weight_ratio, 1.0)
    tangent /= np.where(length > 0.0, length, 1.0)
    return tangent, conditioning


def _seed_frames(tangent, e1, e2, d1, d2, det_sign, face_normal, uv_degenerate, handedness):
    """The seed variant's (m, 3) tangent and bitangent; its degenerate triangles get the
    variant's fixed frame and, in ``handedness`` (in place), the sign the variant gives it."""
    bitangent = np.stack([(d1[0] * e2[k] - d2[0] * e1[k]) * det_sign for k in range(3)])
    bitangent = unit(bitangent.T)
    tangent = tangent.T.copy()
    # Degenerate seed triangles still contribute the fixed frame; its handedness is then
    # decided from that frame as the variant does (B against N x T).
    tangent[uv_degenerate] = (1.0, 0.0, 0.0)
    bitangent[uv_degenerate] = (0.0, 0.0, 1.0)
    n_unit = unit(np.stack(face_normal, axis=1)[uv_degenerate])
    seed_sign = np.sign(dot(cross(n_unit, tangent[uv_degenerate]), bitangent[uv_degenerate]))
    handedness[uv_degenerate] = -seed_sign
    return tangent, bitangent


def corner_angles(positions, faces) -> np.ndarray:
    """(m, 3) float64 interior angle of each triangle corner, in radians."""
    p0 = positions[faces[:, 0]]
    e1 = positions[faces[:, 1]] - p0
    e2 = positions[faces[:, 2]] - p0
    twice_area = norm(cross(e1, e2))
    e1_dot_e2 = dot(e1, e2)
    return np.stack(
        [
            fpmath.atan2(twice_area, e1_dot_e2),
            fpmath.atan2(twice_area, dot(e1, e1) - e1_dot_e2),
            fpmath.atan2(twice_area, dot(e2, e2) - e1_dot_e2),
        ],
        axis=1,
    )


def triangle_areas(positions, faces) -> np.ndarray:
    """(m,) float64 area of each triangle."""
    p = positions[faces]
    return 0.5 * norm(cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
