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
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, MissingDependency

# Packing target in texels and the gap kept between charts (see the module note).
_RESOLUTION = 1024
_PADDING = 4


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
    scaled = (positions - (low + high) / 2.0) / (extent if extent > 0 else 1.0)

    atlas = xatlas.Atlas()
    atlas.add_mesh(scaled.astype(np.float32), faces.astype(np.uint32))
    chart_options = xatlas.ChartOptions()
    pack_options = xatlas.PackOptions()
    pack_options.resolution = _RESOLUTION
    pack_options.padding = _PADDING
    atlas.generate(chart_options, pack_options)
    vertex_map, new_faces, uvs = atlas[0]

    new_faces = np.asarray(new_faces, dtype=np.int64).reshape(-1, 3)
    vertex_map = np.asarray(vertex_map, dtype=np.int64)
    if len(new_faces) != len(faces) or not np.array_equal(vertex_map[new_faces], faces):
        # The contract (same triangle order, vertex_map into the input) is what every later
        # stage relies on; refuse rather than hand on a reordered mesh.
        raise InputError(None, "unwrap: xatlas returned the triangles in a different order; please report this mesh")
    # float32 normalization can land a hair outside [0, 1].
    uvs = np.clip(np.asarray(uvs, dtype=np.float64), 0.0, 1.0)
    return uvs, new_faces, vertex_map
