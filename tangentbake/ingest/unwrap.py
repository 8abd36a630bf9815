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
- Speed: charts per partition, one joint pack. xatlas's charting grows faster than the mesh
  (13k triangles 1.8 s, 70k 27 s, 100k 60 s as one mesh) and no chart option (``max_cost``,
  ``max_iterations``) changed that. So the triangles are cut into compact spatial partitions of
  at most :data:`PART_TRIANGLES` (recursive median splits of the face centroids along the longest
  axis) and each partition is given to the same atlas as a mesh of its own: xatlas charts the
  meshes independently, on all cores, and packs every chart together. Partition borders become
  chart borders (more seams); measured on the bunny: one mesh 48 charts, utilization 0.54,
  stretch 1.08; partitions of 1,000 triangles 289 charts, 0.47 and 1.03, about 18× faster.
- Atlas size grows with the mesh (:func:`atlas_resolution`), so the 4-texel gaps between many
  charts do not eat the atlas: 1024 texels up to 150k triangles, then 2048, 4096 above 600k.
- Quality is measured on every unwrap (``report``): chart count, utilization (the fraction of
  the unit square covered by UV triangles) and area stretch, exp of the area-weighted mean of
  |log(UV-area share / 3D-area share)| over the triangles (1 is no stretch); ``bake --json``
  shows them per primitive.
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
# Triangles per partition charted on its own (see the module note).
PART_TRIANGLES = 1000


def atlas_resolution(triangles: int) -> int:
    """The atlas size in texels the charts are packed into: larger meshes make more charts."""
    if triangles <= 150_000:
        return _RESOLUTION
    return 2 * _RESOLUTION if triangles <= 600_000 else 4 * _RESOLUTION


def partition(points: np.ndarray, faces: np.ndarray, limit: int | None = None) -> np.ndarray:
    """(m,) int64 partition number of each triangle: recursive median splits of the centroids
    along the longest axis of each part's bounding box, until a part has at most ``limit``
    triangles (default :data:`PART_TRIANGLES`). Deterministic (stable sorts), and the parts are
    numbered in a fixed order."""
    limit = PART_TRIANGLES if limit is None else limit
    m = len(faces)
    part = np.zeros(m, dtype=np.int64)
    if m <= limit:
        return part
    centroids = (points[faces[:, 0]].astype(np.float64) + points[faces[:, 1]] + points[faces[:, 2]]) / 3.0
    pending = [np.arange(m, dtype=np.int64)]
    finished = []
    while pending:
        members = pending.pop()
        if len(members) <= limit:
            finished.append(members)
            continue
        c = centroids[members]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        order = members[np.argsort(c[:, axis], kind="stable")]
        half = len(order) // 2
        pending += [order[half:], order[:half]]
    finished.sort(key=lambda members: int(members.min()))
    for number, members in enumerate(finished):
        part[members] = number
    return part


# How far outside [0, 1] a UV may come back before it counts as a broken atlas (float32 rounding).
_UV_SLACK = 1e-6


def unwrap(positions, faces, report: dict | None = None):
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

    report, when given, receives the atlas quality: charts, partitions, resolution,
    utilization, stretch (see the module note).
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
        raise InputError(
            None,
            f"unwrap: all {len(faces)} triangles have zero area (coincident or collinear corners); there is nothing to unwrap",
        )
    good = faces[~flat]

    part = partition(scaled, good)
    parts = int(part.max()) + 1
    # Faces grouped by partition (stable: face order inside each), and each partition's vertices
    # numbered locally in one pass: key = partition * n + vertex.
    by_part = np.argsort(part, kind="stable")
    counts = np.bincount(part, minlength=parts)
    n = len(positions)
    keys = part[by_part, None] * n + good[by_part]
    unique_keys, local = np.unique(keys, return_inverse=True)
    local = local.reshape(-1, 3)
    vertex_part = unique_keys // n
    vertex_start = np.searchsorted(vertex_part, np.arange(parts + 1))
    face_start = np.concatenate([[0], np.cumsum(counts)])
    atlas = xatlas.Atlas()
    for k in range(parts):
        vertices = unique_keys[vertex_start[k] : vertex_start[k + 1]] - k * n
        atlas.add_mesh(scaled[vertices], (local[face_start[k] : face_start[k + 1]] - vertex_start[k]).astype(np.uint32))
    chart_options = xatlas.ChartOptions()
    pack_options = xatlas.PackOptions()
    pack_options.resolution = atlas_resolution(len(good))
    pack_options.padding = _PADDING
    atlas.generate(chart_options, pack_options)

    maps, part_faces, part_uvs = [], [], []
    offset = 0
    for k in range(parts):
        mesh_map, mesh_faces, mesh_uvs = atlas[k]
        mesh_map = np.asarray(mesh_map, dtype=np.int64)
        maps.append(unique_keys[vertex_start[k] + mesh_map] - k * n if len(mesh_map) else mesh_map)
        part_faces.append(np.asarray(mesh_faces, dtype=np.int64).reshape(-1, 3) + offset)
        part_uvs.append(np.asarray(mesh_uvs, dtype=np.float64).reshape(-1, 2))
        offset += len(mesh_map)
    vertex_map = np.concatenate(maps)
    uvs = np.concatenate(part_uvs)
    good_faces = np.zeros_like(good)
    good_faces[by_part] = np.concatenate(part_faces) if part_faces else good_faces
    if report is not None:
        report.update(charts=int(atlas.chart_count), partitions=parts, resolution=int(pack_options.resolution))
    if (
        len(good_faces) != len(good)
        or len(uvs) != len(vertex_map)
        or good_faces.size == 0
        or good_faces.min() < 0
        or good_faces.max() >= len(vertex_map)
        or not np.array_equal(vertex_map[good_faces], good)
    ):
        # The contract (same triangle order, vertex_map into the input) is what every later
        # stage relies on; refuse rather than hand on a reordered mesh.
        raise InputError(None, "unwrap: xatlas returned the triangles in a different order; please report this mesh")
    bad = ~np.isfinite(uvs).all(axis=1)
    if bad.any():
        raise InputError(
            None,
            f"unwrap: xatlas returned non-finite UVs for {int(bad.sum())} of {len(uvs)} vertices "
            "(the mesh's triangles differ too much in size for float32?)",
        )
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
    if report is not None:
        report.update(atlas_quality(positions[vertex_map], uvs, new_faces))
    return uvs, new_faces, vertex_map


def atlas_quality(points: np.ndarray, uvs: np.ndarray, faces: np.ndarray) -> dict:
    """utilization (UV area covered, of the unit square) and area stretch (1 = none) of an atlas."""
    from ..arrays import cross, dot

    p0, p1, p2 = points[faces[:, 0]], points[faces[:, 1]], points[faces[:, 2]]
    normal = cross(p1 - p0, p2 - p0)
    world = 0.5 * np.sqrt(dot(normal, normal))
    d1, d2 = uvs[faces[:, 1]] - uvs[faces[:, 0]], uvs[faces[:, 2]] - uvs[faces[:, 0]]
    texture = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    utilization = float(np.sum(texture))
    usable = (world > 0.0) & (texture > 0.0)
    if not usable.any():
        return {"utilization": round(utilization, 4), "stretch": None}
    world_share = world[usable] / np.sum(world[usable])
    texture_share = texture[usable] / np.sum(texture[usable])
    from .. import fpmath

    mean = float(np.sum(world_share * np.abs(fpmath.log(texture_share / world_share))))
    return {"utilization": round(utilization, 4), "stretch": round(float(fpmath.exp(mean)), 4)}


def _zero_area(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) bool: triangles whose float32 corners span no area (a repeated or coincident corner,
    or three collinear ones), computed exactly in float64 from the float32 values."""
    p = points.astype(np.float64)
    a, b, c = p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]
    e1, e2 = b - a, c - a
    cross = np.stack(
        [
            e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1],
            e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2],
            e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0],
        ],
        axis=1,
    )
    return ~(cross != 0.0).any(axis=1)
