"""Analytic test meshes that come with their analytic tangent frames.

Every generator returns ``(primitive, truth)``. ``primitive`` is a :class:`~tangentbake.mesh.Primitive`
with float64 positions, analytic unit normals, glTF-convention UVs (v = 0 at the image top, v grows
downward) and int64 faces wound counter-clockwise seen from the side the normal points to.
``truth`` is a dict of per-vertex arrays:

``dpdu`` : (n, 3) float64
    ∂P/∂u, unnormalized (its length is the texel stretch along u).
``dpdv`` : (n, 3) float64
    ∂P/∂v with respect to the *stored* (glTF, v-down) v.
``normal`` : (n, 3) float64
    analytic unit normal (equal to ``primitive.normals``).
``w`` : (n,) float64
    the glTF handedness, w = −sign(dot(cross(N, ∂P/∂u), ∂P/∂v)), exactly ±1.
``undefined`` : (n,) bool
    vertices where ∂P/∂u has no single value (sphere poles, a shared mirror seam); accuracy
    metrics should leave them out.

The glTF sign rule is the one pinned in docs/conventions.md: glTF normal maps are "+Y up" while stored v
grows downward, so the bitangent B = w·cross(N, T) has to point toward *decreasing* v, which is
−∂P/∂v; hence the minus sign. A texture that reads the right way round from the front (u to the
right, v downward on screen) gives w = +1.

The exceptions are :func:`icosphere` and :func:`bumpy_sphere`, closed surfaces without a texture
layout, made as the high-poly side of a normal-map bake (whose UVs nothing reads): their primitive
has ``uvs=None`` and their truth holds ``normal`` and ``undefined`` only.

Everything is whole-array numpy (no Python loop over vertices or faces), so a million-triangle
sphere takes well under a second; benchmarks build their inputs from here.
"""

from __future__ import annotations

import math

import numpy as np

from .. import fpmath
from ..arrays import apply, cross, dot
from ..errors import OptionsError
from ..mesh import Primitive

__all__ = [
    "uv_sphere",
    "torus",
    "plane",
    "cylinder",
    "mirrored_strip",
    "sphere_mesh",
    "icosphere",
    "bumpy_sphere",
    "bumpy_sphere_radius",
    "bumpy_sphere_normal",
]

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------- helpers


def _require_int(name: str, value, minimum: int) -> int:
    if int(value) != value or value < minimum:
        raise OptionsError(f"generate: {name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _require_positive(name: str, value) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise OptionsError(f"generate: {name} must be a positive finite number, got {value!r}")
    return value


def _require_nonzero(name: str, value) -> float:
    value = float(value)
    if not (math.isfinite(value) and value != 0.0):
        raise OptionsError(f"generate: {name} must be a finite non-zero number, got {value!r}")
    return value


def _grid_faces(n_cols: int, n_rows: int, *, offset: int = 0, forward: bool) -> np.ndarray:
    """Two triangles per cell of a (n_rows + 1) × (n_cols + 1) vertex grid, index = row·(n_cols+1) + col.

    With a = (i, j), b = (i+1, j), c = (i, j+1), d = (i+1, j+1) and the diagonal a–d:
    ``forward`` gives (a, b, d), (a, d, c), whose normal is along (step in i) × (step in j);
    otherwise (a, d, b), (a, c, d), the opposite side. Each generator knows analytically which
    side its normal is on, so the choice is made there, not guessed from the mesh.

    Returns (2·n_cols·n_rows, 3) int64, cells row by row, the two triangles of a cell adjacent.
    """
    stride = n_cols + 1
    i = np.arange(n_cols, dtype=np.int64)
    j = np.arange(n_rows, dtype=np.int64)
    a = (offset + j[:, None] * stride + i[None, :]).ravel()
    b = a + 1
    c = a + stride
    d = c + 1
    if forward:
        first, second = (a, b, d), (a, d, c)
    else:
        first, second = (a, d, b), (a, c, d)
    faces = np.zeros((a.size, 2, 3), dtype=np.int64)
    faces[:, 0] = np.stack(first, axis=1)
    faces[:, 1] = np.stack(second, axis=1)
    return faces.reshape(-1, 3)


def _handedness(normal: np.ndarray, dpdu: np.ndarray, dpdv: np.ndarray) -> np.ndarray:
    """glTF w per vertex: −sign(dot(cross(N, ∂P/∂u), ∂P/∂v)) (see the module docstring)."""
    triple = dot(cross(normal, dpdu), dpdv)
    return np.where(triple < 0.0, 1.0, -1.0)


def _result(name, positions, faces, normals, uvs, dpdu, dpdv, undefined=None, **extra):
    n = len(positions)
    if undefined is None:
        undefined = np.zeros(n, dtype=bool)
    truth = {
        "dpdu": dpdu,
        "dpdv": dpdv,
        "normal": normals,
        "w": _handedness(normals, dpdu, dpdv),
        "undefined": undefined,
    }
    truth.update(extra)
    primitive = Primitive(positions=positions, faces=faces, normals=normals, uvs=uvs, name=name)
    return primitive, truth


# --------------------------------------------------------------------------- generators


def uv_sphere(n_lon: int, n_lat: int, radius: float = 1.0):
    """A latitude/longitude sphere, +Y up, with the usual texture layout.

    Parameterization: φ = 2π·u (longitude, eastward), θ = π·v (polar angle from the north pole
    +Y, so v = 0 is the north pole, at the image top),
    P = r·(sin θ sin φ, cos θ, sin θ cos φ). The texture reads the right way round from outside,
    so w = +1 everywhere.

    Layout: ``n_lat − 1`` rings of ``n_lon + 1`` vertices each (the seam column is duplicated:
    u = 0 and u = 1 are separate vertices with the same position), plus at each pole a row of
    ``n_lon`` separate vertices, one per longitude segment, at u = (i + ½)/n_lon; each serves the
    one cap triangle of its segment. Counts: ``2·n_lon + (n_lat − 1)·(n_lon + 1)`` vertices,
    ``2·n_lon·(n_lat − 1)`` triangles.

    Pole vertices: ∂P/∂u is zero there (every u maps to the pole), so its direction is
    undefined. ``truth['dpdu']`` holds, for each pole vertex, the unit *limit direction* of
    ∂P/∂u as θ → pole along that vertex's meridian, (cos φ, 0, −sin φ) with φ = 2π·u of the
    vertex (unit length, not the true zero magnitude), and ``truth['undefined']`` marks them.
    ∂P/∂v stays well defined at the poles and is given exactly.

    Parameters
    ----------
    n_lon : int >= 3, segments around
    n_lat : int >= 2, segments from pole to pole
    radius : float > 0
    """
    n_lon = _require_int("n_lon", n_lon, 3)
    n_lat = _require_int("n_lat", n_lat, 2)
    radius = _require_positive("radius", radius)

    ring_u = np.arange(n_lon + 1, dtype=np.float64) / n_lon
    ring_v = np.arange(1, n_lat, dtype=np.float64) / n_lat
    pole_u = (np.arange(n_lon, dtype=np.float64) + 0.5) / n_lon
    ring_uu, ring_vv = np.meshgrid(ring_u, ring_v)  # rows = latitude
    u = np.concatenate([pole_u, ring_uu.ravel(), pole_u])
    v = np.concatenate([np.zeros(n_lon), ring_vv.ravel(), np.ones(n_lon)])

    phi = TWO_PI * u
    theta = math.pi * v
    sin_phi, cos_phi = fpmath.sin(phi), fpmath.cos(phi)
    sin_theta, cos_theta = fpmath.sin(theta), fpmath.cos(theta)
    # sin(π) is 1.2e-16, not 0: pin the poles exactly so they sit on the axis.
    sin_theta[:n_lon] = 0.0
    sin_theta[-n_lon:] = 0.0
    cos_theta[:n_lon] = 1.0
    cos_theta[-n_lon:] = -1.0

    normals = np.stack([sin_theta * sin_phi, cos_theta, sin_theta * cos_phi], axis=1)
    positions = radius * normals
    meridian = np.stack([cos_phi, np.zeros_like(phi), -sin_phi], axis=1)
    dpdu = (TWO_PI * radius * sin_theta)[:, None] * meridian
    dpdv = math.pi * radius * np.stack([cos_theta * sin_phi, -sin_theta, cos_theta * cos_phi], axis=1)

    undefined = np.zeros(len(u), dtype=bool)
    undefined[:n_lon] = True
    undefined[-n_lon:] = True
    dpdu[undefined] = meridian[undefined]  # the documented limit direction

    # Grid steps: i moves east (∂P/∂u), j moves south (∂P/∂v). east × south points inward, so
    # the outward winding is the "reversed" one; the caps use the same orientation.
    ring0 = n_lon
    south = n_lon + (n_lat - 1) * (n_lon + 1)
    seg = np.arange(n_lon, dtype=np.int64)
    top = np.stack([seg, ring0 + seg, ring0 + seg + 1], axis=1)
    last_ring = ring0 + (n_lat - 2) * (n_lon + 1)
    bottom = np.stack([last_ring + seg, south + seg, last_ring + seg + 1], axis=1)
    bands = _grid_faces(n_lon, n_lat - 2, offset=ring0, forward=False)
    faces = np.concatenate([top, bands, bottom])

    return _result("uv_sphere", positions, faces, normals, np.stack([u, v], axis=1), dpdu, dpdv, undefined)


def torus(n_major: int, n_minor: int, R: float = 1.0, r: float = 0.35):
    """A ring torus around +Y, both seams duplicated.

    Parameterization: α = 2π·u around the major circle (eastward, as on the sphere),
    β = −2π·v around the tube, so that stored v moving down the image moves down the outer wall:
    P = ((R + r cos β) sin α, r sin β, (R + r cos β) cos α), N = (cos β sin α, sin β, cos β cos α).
    The texture reads the right way round from outside: w = +1 everywhere.

    Counts: ``(n_major + 1)·(n_minor + 1)`` vertices, ``2·n_major·n_minor`` triangles.

    Parameters
    ----------
    n_major : int >= 3, segments around the major circle
    n_minor : int >= 3, segments around the tube
    R, r : float, major and tube radius, 0 < r < R (a ring torus: no self-intersection)
    """
    n_major = _require_int("n_major", n_major, 3)
    n_minor = _require_int("n_minor", n_minor, 3)
    R = _require_positive("R", R)
    r = _require_positive("r", r)
    if not r < R:
        raise OptionsError(f"generate: torus needs r < R (a ring torus), got R={R}, r={r}")

    uu, vv = np.meshgrid(np.arange(n_major + 1) / n_major, np.arange(n_minor + 1) / n_minor)
    u, v = uu.ravel(), vv.ravel()
    alpha = TWO_PI * u
    beta = -TWO_PI * v
    sa, ca, sb, cb = fpmath.sin(alpha), fpmath.cos(alpha), fpmath.sin(beta), fpmath.cos(beta)
    ring = R + r * cb

    positions = np.stack([ring * sa, r * sb, ring * ca], axis=1)
    normals = np.stack([cb * sa, sb, cb * ca], axis=1)
    dpdu = TWO_PI * np.stack([ring * ca, np.zeros_like(u), -ring * sa], axis=1)
    # d/dv = (dβ/dv)·d/dβ with dβ/dv = −2π
    dpdv = -TWO_PI * r * np.stack([-sb * sa, cb, -sb * ca], axis=1)

    # i moves east, j moves down the outer wall: east × down points inward -> reversed winding.
    faces = _grid_faces(n_major, n_minor, forward=False)
    return _result("torus", positions, faces, normals, np.stack([u, v], axis=1), dpdu, dpdv)


def plane(nx: int, ny: int, uv_matrix=((1.0, 0.0), (0.0, 1.0)), size: float = 1.0):
    """A square grid in z = 0, normal +Z, with an affine UV map uv = uv_matrix @ (x, y).

    Positions cover [0, size]²; ``nx`` × ``ny`` cells. Since (x, y) = M⁻¹·uv, ∂P/∂u and ∂P/∂v
    are the columns of M⁻¹ (constant), and w = −sign(det M). Note the identity map gives
    T = +X exactly and w = −1: v growing with +Y is "v up" on screen, a vertical mirror of the
    glTF v-down image. A non-diagonal or unequal-diagonal M covers shear and anisotropic texel
    stretch, where methods that normalize UV edges first go wrong.

    Counts: ``(nx + 1)·(ny + 1)`` vertices, ``2·nx·ny`` triangles.

    Parameters
    ----------
    nx, ny : int >= 1, cells along x and y
    uv_matrix : 2×2, non-singular
    size : float > 0, side length
    """
    nx = _require_int("nx", nx, 1)
    ny = _require_int("ny", ny, 1)
    size = _require_positive("size", size)
    matrix = np.asarray(uv_matrix, dtype=np.float64)
    if matrix.shape != (2, 2) or not np.all(np.isfinite(matrix)):
        raise OptionsError(f"generate: uv_matrix must be a finite 2×2 matrix, got {uv_matrix!r}")
    # Scale-relative singularity test, so tiny-but-fine UV scales are accepted.
    det = float(matrix[0, 0] * matrix[1, 1] - matrix[0, 1] * matrix[1, 0])
    if abs(det) <= 1e-12 * float(np.abs(matrix).max()) ** 2:
        raise OptionsError(f"generate: uv_matrix is singular (det {det:g}); UVs would be degenerate")

    xx, yy = np.meshgrid(np.linspace(0.0, size, nx + 1), np.linspace(0.0, size, ny + 1))
    xy = np.stack([xx.ravel(), yy.ravel()], axis=1)
    n = len(xy)
    positions = np.concatenate([xy, np.zeros((n, 1))], axis=1)
    normals = np.zeros((n, 3))
    normals[:, 2] = 1.0
    uvs = apply(matrix, xy)
    inverse = np.array([[matrix[1, 1], -matrix[0, 1]], [-matrix[1, 0], matrix[0, 0]]]) / det
    dpdu = np.zeros((n, 3))
    dpdu[:, :2] = inverse[:, 0]
    dpdv = np.zeros((n, 3))
    dpdv[:, :2] = inverse[:, 1]

    # The grid steps are +X then +Y, and X × Y = +Z is the normal: forward winding.
    faces = _grid_faces(nx, ny, forward=True)
    return _result("plane", positions, faces, normals, uvs, dpdu, dpdv)


def cylinder(n_around: int, n_height: int, radius: float = 1.0, height: float = 2.0, u_scale: float = 1.0, v_scale: float = 1.0):
    """An open cylinder around +Y (no caps), seam duplicated, with stretched UVs.

    Parameterization: φ = 2π·u/u_scale, y = height/2 − height·v/v_scale, so u runs over
    [0, u_scale] once around and v over [0, v_scale] from top to bottom:
    P = (radius sin φ, y, radius cos φ). Unequal scales give anisotropic texel stretch;
    a negative scale mirrors the texture (the geometry and winding stay the same, w flips):
    w = sign(u_scale·v_scale).

    Counts: ``(n_around + 1)·(n_height + 1)`` vertices, ``2·n_around·n_height`` triangles.

    Parameters
    ----------
    n_around : int >= 3
    n_height : int >= 1
    radius, height : float > 0
    u_scale, v_scale : float, non-zero
    """
    n_around = _require_int("n_around", n_around, 3)
    n_height = _require_int("n_height", n_height, 1)
    radius = _require_positive("radius", radius)
    height = _require_positive("height", height)
    u_scale = _require_nonzero("u_scale", u_scale)
    v_scale = _require_nonzero("v_scale", v_scale)

    ii, jj = np.meshgrid(np.arange(n_around + 1) / n_around, np.arange(n_height + 1) / n_height)
    s, t = ii.ravel(), jj.ravel()  # grid fractions: around, top to bottom
    phi = TWO_PI * s
    sp, cp = fpmath.sin(phi), fpmath.cos(phi)
    zeros = np.zeros_like(s)

    positions = np.stack([radius * sp, height * (0.5 - t), radius * cp], axis=1)
    normals = np.stack([sp, zeros, cp], axis=1)
    uvs = np.stack([u_scale * s, v_scale * t], axis=1)
    dpdu = (TWO_PI * radius / u_scale) * np.stack([cp, zeros, -sp], axis=1)
    dpdv = np.stack([zeros, np.full_like(s, -height / v_scale), zeros], axis=1)

    # Grid steps are around (east) and down, whatever the UV scales: east × down is inward.
    faces = _grid_faces(n_around, n_height, forward=False)
    return _result("cylinder", positions, faces, normals, uvs, dpdu, dpdv)


def mirrored_strip(n: int = 4, symmetric: bool = False):
    """A strip in z = 0 whose texture is mirrored in u about its middle column, seam shared.

    Vertices: two rows (y = 0 and y = 1/n) of ``2n + 1`` columns at x = (k − n)/n, k = 0..2n,
    so x ∈ [−1, 1] with the seam at x = 0. UVs: u = 1 − |x|, v = 1/n − y (v down the image as
    y goes down the strip). The seam column is ONE vertex used by both halves, as exported by
    tools that mirror UV islands; correct tangents therefore need the seam vertices split:
    the left half (x < 0) has ∂P/∂u = +X, w = +1; the right half ∂P/∂u = −X, w = −1.

    ``symmetric=False``: every cell is cut along the same diagonal. ``symmetric=True``: the right
    half uses the mirror image of the left's triangulation, so any per-vertex sum of per-triangle
    tangents with mirror-invariant weights (angle, area, uniform) cancels to zero at the seam —
    exactly in float64 when n is a power of two (all coordinates are then dyadic). With
    ``symmetric=False``, area- or count-weighted sums leave a residual at the seam (angle-weighted
    sums still cancel: each half subtends 90° at a seam vertex of a straight planar seam).

    Truth, besides the per-vertex arrays (seam vertices are ``undefined`` and hold the left-half
    values): ``face_dpdu`` (m, 3) and ``face_w`` (m,), the per-triangle truth to compare each
    face corner of a split result with.

    Counts: ``2·(2n + 1)`` vertices, ``4n`` triangles.
    """
    n = _require_int("n", n, 1)
    columns = 2 * n + 1
    k = np.arange(columns, dtype=np.float64)
    x = np.concatenate([(k - n) / n, (k - n) / n])
    y = np.concatenate([np.zeros(columns), np.full(columns, 1.0 / n)])
    count = len(x)

    positions = np.stack([x, y, np.zeros(count)], axis=1)
    normals = np.zeros((count, 3))
    normals[:, 2] = 1.0
    uvs = np.stack([1.0 - np.abs(x), 1.0 / n - y], axis=1)
    # u = 1 − |x|: ∂u/∂x = +1 left, −1 right; v = 1/n − y: ∂P/∂v = −Y on both halves.
    side = np.where(x > 0.0, -1.0, 1.0)
    dpdu = np.zeros((count, 3))
    dpdu[:, 0] = side
    dpdv = np.zeros((count, 3))
    dpdv[:, 1] = -1.0
    undefined = x == 0.0

    # Grid steps +X then +Y, X × Y = +Z = normal: forward winding on the left half; the
    # symmetric right half cuts along the other diagonal (b–c), still counter-clockwise.
    faces = _grid_faces(2 * n, 1, forward=True).reshape(2 * n, 2, 3)
    if symmetric:
        a = np.arange(n, 2 * n, dtype=np.int64)
        b, c = a + 1, a + columns
        d = c + 1
        faces[n:, 0] = np.stack([a, b, c], axis=1)
        faces[n:, 1] = np.stack([b, d, c], axis=1)
    faces = faces.reshape(-1, 3)
    face_side = np.repeat(np.where(np.arange(2 * n) < n, 1.0, -1.0), 2)
    face_dpdu = np.zeros((len(faces), 3))
    face_dpdu[:, 0] = face_side

    return _result(
        "mirrored_strip", positions, faces, normals, uvs, dpdu, dpdv, undefined, face_dpdu=face_dpdu, face_w=face_side.copy()
    )


def sphere_mesh(target_triangles: int, radius: float = 1.0):
    """A :func:`uv_sphere` with about ``target_triangles`` triangles and near-square cells.

    Picks n_lon ≈ 2·n_lat (equal angular steps in longitude and latitude) and then the n_lon
    that brings 2·n_lon·(n_lat − 1) closest to the target; 1,000,000 gives exactly
    1,000,000 (n_lon = 1000, n_lat = 501).
    """
    target = _require_int("target_triangles", target_triangles, 12)
    n_lat = max(2, round(math.sqrt(target / 4.0)) + 1)
    n_lon = max(3, round(target / (2.0 * (n_lat - 1))))
    return uv_sphere(n_lon, n_lat, radius)


# --------------------------------------------------------------------------- high-poly spheres


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length with the squares summed x, y, z in that order (same bits on every CPU)."""
    return v / np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])[:, None]


def icosphere(level: int):
    """Unit directions and faces of an icosahedron subdivided ``level`` times.

    Each level cuts every triangle into four at its edge midpoints, pushed out to the unit sphere
    (midpoint of the two unit endpoints, then normalized). Counts: ``20·4^level`` triangles and
    ``10·4^level + 2`` vertices (level 6: 81,920 triangles; level 8: 1,310,720), every vertex
    shared by all its triangles (a closed surface, no seam). Faces are counter-clockwise seen from
    outside.

    Returns ``(directions (n, 3) float64 unit rows, faces (m, 3) int64)``. Vertex order: the 12
    icosahedron corners, then each level's new midpoints in ascending order of their edge
    (smaller vertex index first); the faces of a parent triangle stay adjacent.
    """
    level = _require_int("level", level, 0)
    phi = (1.0 + math.sqrt(5.0)) / 2.0
    corners = np.array(
        [
            [-1, phi, 0],
            [1, phi, 0],
            [-1, -phi, 0],
            [1, -phi, 0],
            [0, -1, phi],
            [0, 1, phi],
            [0, -1, -phi],
            [0, 1, -phi],
            [phi, 0, -1],
            [phi, 0, 1],
            [-phi, 0, -1],
            [-phi, 0, 1],
        ],
        dtype=np.float64,
    )
    faces = np.array(
        [
            [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
            [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
            [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
            [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
        ],
        dtype=np.int64,
    )  # fmt: skip
    points = _unit_rows(corners)
    for _ in range(level):
        n = len(points)
        a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
        edges = np.stack([np.stack([a, b], 1), np.stack([b, c], 1), np.stack([c, a], 1)], axis=1).reshape(-1, 2)
        low, high = np.minimum(edges[:, 0], edges[:, 1]), np.maximum(edges[:, 0], edges[:, 1])
        unique, inverse = np.unique(low * n + high, return_inverse=True)
        lo, hi = unique // n, unique % n
        points = np.concatenate([points, _unit_rows(points[lo] + points[hi])])
        mid = (n + inverse.reshape(-1, 3)).astype(np.int64)  # midpoints of ab, bc, ca
        ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
        children = np.stack(
            [np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)], axis=1
        )
        faces = children.reshape(-1, 3)
    return points, faces


def _bump(directions: np.ndarray, frequency: float):
    """f(d) = sin(k·x)·sin(k·y)·sin(k·z) and its gradient ∇f in R³, at the rows d = (x, y, z)."""
    kd = frequency * directions
    s, c = fpmath.sin(kd), fpmath.cos(kd)
    value = s[:, 0] * s[:, 1] * s[:, 2]
    gradient = frequency * np.stack(
        [c[:, 0] * s[:, 1] * s[:, 2], s[:, 0] * c[:, 1] * s[:, 2], s[:, 0] * s[:, 1] * c[:, 2]], axis=1
    )
    return value, gradient


def _bumpy_parameters(amplitude, frequency) -> tuple[float, float]:
    amplitude = float(amplitude)
    if not (math.isfinite(amplitude) and 0.0 <= amplitude < 0.5):
        raise OptionsError(f"generate: amplitude must be in [0, 0.5), got {amplitude!r}")
    return amplitude, _require_positive("frequency", frequency)


def bumpy_sphere_radius(points, amplitude: float = 0.03, frequency: float = 10.0) -> np.ndarray:
    """r(d) = 1 + a·f(d) of :func:`bumpy_sphere` in the direction d = p/|p| of each row of ``points``."""
    amplitude, frequency = _bumpy_parameters(amplitude, frequency)
    d = _unit_rows(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    value, _ = _bump(d, frequency)
    return 1.0 + amplitude * value


def bumpy_sphere_normal(points, amplitude: float = 0.03, frequency: float = 10.0) -> np.ndarray:
    """The analytic outward unit normal of :func:`bumpy_sphere`'s surface at the surface point in the
    direction d = p/|p| of each row of ``points`` (so a point on the tessellation, e.g. a ray's hit
    on a triangle, is answered for the surface point radially above or below it).

    For P(d) = r(d)·d over unit d, with r = 1 + a·f and g = ∇f − (∇f·d)·d the gradient of f along
    the sphere, N = normalize(r·d − a·g): a step t ⊥ d moves P by (a·g·t)·d + r·t, and
    (r·d − a·g)·((a·g·t)·d + r·t) = r·a·(g·t) − a·r·(g·t) = 0.
    """
    amplitude, frequency = _bumpy_parameters(amplitude, frequency)
    d = _unit_rows(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    value, gradient = _bump(d, frequency)
    radial = dot(gradient, d)
    tangential = gradient - radial[:, None] * d
    r = 1.0 + amplitude * value
    return _unit_rows(r[:, None] * d - amplitude * tangential)


def bumpy_sphere(target_triangles: int, amplitude: float = 0.03, frequency: float = 10.0):
    """A finely tessellated, radially displaced unit sphere with exact normals, for bake tests.

    Surface: P(d) = r(d)·d over the unit directions d = (x, y, z), with
    r(d) = 1 + a·f(d) and f(d) = sin(k·x)·sin(k·y)·sin(k·z) (a = ``amplitude``, k = ``frequency``),
    so the surface lies between radius 1 − a and 1 + a (the default 0.03 keeps it well inside a
    cage of 0.1 around a unit sphere). The analytic normal is :func:`bumpy_sphere_normal`.

    Tessellation: the :func:`icosphere` of the level whose ``20·4^level`` triangles is closest to
    ``target_triangles`` (in ratio): 80,000 gives 81,920 and 1,310,720 exactly that. Each vertex
    is its direction pushed to radius r(d); vertex normals are the analytic ones.

    Returns ``(primitive, truth)``: ``primitive.uvs`` is None (the surface is the high-poly side
    of a bake); ``truth`` has ``normal`` (equal to ``primitive.normals``), ``undefined`` (all
    False), ``direction`` (the unit d of each vertex) and ``radius`` (r(d)).
    """
    target = _require_int("target_triangles", target_triangles, 20)
    amplitude, frequency = _bumpy_parameters(amplitude, frequency)
    level = max(0, round(math.log(target / 20.0) / math.log(4.0)))
    directions, faces = icosphere(level)
    value, gradient = _bump(directions, frequency)
    radius = 1.0 + amplitude * value
    positions = radius[:, None] * directions
    normals = bumpy_sphere_normal(directions, amplitude, frequency)
    truth = {
        "normal": normals,
        "undefined": np.zeros(len(directions), dtype=bool),
        "direction": directions,
        "radius": radius,
    }
    primitive = Primitive(positions=positions, faces=faces, normals=normals, uvs=None, name="bumpy_sphere")
    return primitive, truth
