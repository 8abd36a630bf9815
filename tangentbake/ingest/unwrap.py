"""UV unwrapping with xatlas, for meshes that arrive without UVs.

Choices and what was measured (xatlas 0.0.11, 2-core machine):

- Orientation. xatlas lays charts out in texel coordinates whose y is the image row: with
  ``create_image`` on Spot, 100 % of face centroids land on chart pixels at row = v·height and
  only 76 % (about the background ratio) at row = (1 − v)·height. So its normalized output is
  already the glTF convention (v = 0 at the image top) and is returned unflipped.
- Mirroring. xatlas picks each chart's basis independently: on Spot 40 of 76 charts come out
  mirrored (negative UV area for counter-clockwise faces), ``fix_winding`` does not change that
  (it only makes a chart consistent with itself). Mirrored charts are legitimate; the tangent
  stage gives them w = −1 and splits the seam vertices by handedness. Flipping them afterwards
  was not done: xatlas packs charts by their rasterized footprint, so a mirrored chart may
  overlap its neighbours.
- Packing for baking: a fixed 1024-texel target with 4 texels of padding between charts, so a
  baker's dilation at 1K (and 2 texels at 512) does not bleed one chart into another; bilinear
  (the default) reserves a texel around each chart for filtering.
- Precision and scale. xatlas takes float32; positions are centred and divided by their extent
  first so large world coordinates keep their digits and uniform scaling or translating the
  mesh gives the same UVs.
- Speed. The charting dominates: Spot (5,856 triangles) takes 0.35 s, the Stanford bunny (69,451)
  about 21 s; no chart option tried (``max_cost``, ``max_iterations``) made it faster.
- Determinism. The same input gives byte-identical output across runs and processes (tested in
  two subprocesses).
- Bad geometry. xatlas returns NaN UVs when every triangle it is given has zero area (in the
  float32 it works in: coincident or collinear corners, or a mesh whose scale collapses once
  normalized). Zero-area triangles are left out of its input and take the UVs of their vertices
  afterwards (a new vertex at (0, 0) where none was made); a mesh of nothing else is an
  :class:`InputError`, and so are non-finite positions and any non-finite or out-of-range UV
  xatlas still returns: the unwrap never hands on NaN.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, MissingDependency

# Packing target in texels and the gap kept between charts (see the module note).
_RESOLUTION = 1024
_PADDING = 4
# How far outside [0, 1] a UV may come back before it counts as a broken atlas (float32 rounding).
_UV_SLACK = 1e-6


def unwrap(positions, faces):
    """Generate a UV atlas.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    uvs : (k, 2) float64 in [0, 1], glTF convention (v = 0 at the image top)
    faces : (m, 3) int64, same triangle order, indices into the k output vertices
    vertex_map : (k,) int64, the input vertex each output vertex was made from
    """
    try:
        import xatlas
    except ImportError as error:
        raise MissingDependency("xatlas", "UV unwrapping") from error

    positions = np.asarray(positions, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if positions.ndim != 2 or positions.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"unwrap needs (n, 3) positions and (m, 3) faces, got {positions.shape} and {faces.shape}")
    if len(faces) == 0:
        raise InputError(None, "unwrap: mesh has no triangles")
    if faces.min() < 0 or faces.max() >= len(positions):
        raise InputError(None, "unwrap: face indices out of range")
    if not np.isfinite(positions).all():
        raise InputError(None, "unwrap: non-finite positions")

    used = positions[np.unique(faces)]
    low, high = used.min(axis=0), used.max(axis=0)
    extent = float(np.max(high - low))
    scaled = ((positions - (low + high) / 2.0) / (extent if extent > 0 else 1.0)).astype(np.float32)

    # xatlas divides by its atlas size: a mesh whose triangles all have zero area (as xatlas sees
    # them, in float32) gets NaN UVs. Such triangles are left out of what xatlas is given and
    # get UVs afterwards; a mesh with nothing else is refused.
    flat = _zero_area(scaled, faces)
    if flat.all():
        raise InputError(None, f"unwrap: all {len(faces)} triangles have zero area (coincident or collinear "
                               "corners); there is nothing to unwrap")
    good = faces[~flat]

    atlas = xatlas.Atlas()
    atlas.add_mesh(scaled, good.astype(np.uint32))
    chart_options = xatlas.ChartOptions()
    pack_options = xatlas.PackOptions()
    pack_options.resolution = _RESOLUTION
    pack_options.padding = _PADDING
    atlas.generate(chart_options, pack_options)
    vertex_map, good_faces, uvs = atlas[0]

    good_faces = np.asarray(good_faces, dtype=np.int64).reshape(-1, 3)
    vertex_map = np.asarray(vertex_map, dtype=np.int64)
    uvs = np.asarray(uvs, dtype=np.float64).reshape(-1, 2)
    if (len(good_faces) != len(good) or len(uvs) != len(vertex_map) or good_faces.size == 0
            or good_faces.min() < 0 or good_faces.max() >= len(vertex_map)
            or not np.array_equal(vertex_map[good_faces], good)):
        # The contract (same triangle order, vertex_map into the input) is what every later
        # stage relies on; refuse rather than hand on a reordered mesh.
        raise InputError(None, "unwrap: xatlas returned the triangles in a different order; please report this mesh")
    bad = ~np.isfinite(uvs).all(axis=1)
    if bad.any():
        raise InputError(None, f"unwrap: xatlas returned non-finite UVs for {int(bad.sum())} of {len(uvs)} vertices "
                               "(the mesh's triangles differ too much in size for float32?)")
    # float32 normalization can land a hair outside [0, 1]; more than that is a broken atlas.
    if uvs.min() < -_UV_SLACK or uvs.max() > 1.0 + _UV_SLACK:
        raise InputError(None, f"unwrap: xatlas returned UVs outside [0, 1] (from {uvs.min():.6g} to {uvs.max():.6g})")
    uvs = np.clip(uvs, 0.0, 1.0)

    new_faces = np.zeros(faces.shape, dtype=np.int64)
    new_faces[~flat] = good_faces
    if flat.any():
        # Each corner of a left-out triangle takes the first atlas vertex made from its vertex,
        # or a new vertex at UV (0, 0) where xatlas made none (a zero-area triangle shows no
        # texture, and the tangent stage gives it no weight).
        n = len(positions)
        first = np.full(n, len(vertex_map), dtype=np.int64)
        np.minimum.at(first, vertex_map, np.arange(len(vertex_map), dtype=np.int64))
        corners = faces[flat]
        orphans = np.unique(corners[first[corners] == len(vertex_map)])
        first[orphans] = len(vertex_map) + np.arange(len(orphans), dtype=np.int64)
        new_faces[flat] = first[corners]
        vertex_map = np.concatenate([vertex_map, orphans])
        uvs = np.concatenate([uvs, np.zeros((len(orphans), 2))])
    return uvs, new_faces, vertex_map


def _zero_area(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) bool: triangles whose float32 corners span no area (a repeated or coincident corner,
    or three collinear ones), computed exactly in float64 from the float32 values."""
    p = points.astype(np.float64)
    a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    e1, e2 = b - a, c - a
    cross = np.stack([e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
                      e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
                      e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]], axis=1)
    return ~(cross != 0.0).any(axis=1)
