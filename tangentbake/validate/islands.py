"""UV islands rasterized into a normal map, and the checks that need them (docs/research/normalmap-validation.md,
sections 3.2, 3.4 and 3.5).

The texels are the UV rasterizer's (``tangentbake/uvraster.py``, the one ``convert`` and
``bake-map`` use): a texel belongs to an island when its centre lies in one of the island's
triangles by that module's edge rule (inside, or on an edge the triangle owns: top-left). Texel
centres, not conservative coverage: a texel a triangle only grazes is reached by the bilinear
footprint anyway, and the padding check covers it. Where islands overlap (primitives stacked on
the same UVs, mirrored halves), the texel goes to the island of the **highest** triangle index
(primitives in order, then faces), as it always has in validate's reports; ``convert`` and
``bake-map`` give such a texel to the lowest index instead (``uvraster.rasterize``). UVs are
glTF's (v down), so texel (x, y) has its centre at u = (x + 0.5) / W, v = (y + 0.5) / H. Each
triangle is assigned the [0, 1) tile of its centroid and its texels wrap, as a REPEAT sampler
does; a primitive whose UVs span more than one tile (a tiling texture) gets no island checks
(UV_TILED).

Islands are the connected components of triangles sharing an edge whose two ends have the same
UV coordinates (welded by value, so vertices split for normals or tangents do not cut islands
apart, and UV seams do).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import fpmath
from ..arrays import cross as _cross
from ..arrays import dot as _dot
from ..arrays import norm as _norm
from ..uvraster import claims

TILE_SLACK = 1e-3  # UV spans up to 1 + this still count as one tile (atlases overhang slightly)
MIN_ISLAND_TEXELS = 16  # islands smaller than this get no padding verdict
MIN_AREA_SHARE = 1e-3  # islands with less of the surface than this are left out of the density spread


@dataclass
class MeshUV:
    """One primitive's part in a normal map: name, positions (n, 3), uvs (n, 2), faces (m, 3)."""

    name: str
    positions: np.ndarray
    uvs: np.ndarray
    faces: np.ndarray
    pointer: str | None = None


@dataclass
class IslandMap:
    """Islands of one or more primitives in a width x height map.

    labels : (h, w) int64, island id per texel (-1 outside every island; where islands overlap,
        the island of the highest triangle index)
    interior : (h, w) bool, texels whose (2e+1)^2 neighbourhood lies in one island (e = erosion)
    islands : per island: id, primitive index, triangles, texels, density, stretched fraction
    """

    width: int
    height: int
    labels: np.ndarray
    interior: np.ndarray
    islands: list[dict] = field(default_factory=list)
    overlap_texels: int = 0
    tiled: list[str] = field(default_factory=list)
    primitives: list[str] = field(default_factory=list)
    stretched_fraction: float = 0.0
    stretch_ratio_p95: float = 1.0
    density_spread: float = 1.0
    degenerate_triangles: int = 0

    @property
    def usable(self) -> bool:
        return bool(self.islands)


def _components(uvs: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) island id per triangle: components over edges with identical UVs at both ends."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    m = len(faces)
    _, welded = np.unique(uvs, axis=0, return_inverse=True)
    welded = welded.reshape(-1)
    corners = welded[faces]
    edges = np.concatenate([corners[:, [0, 1]], corners[:, [1, 2]], corners[:, [2, 0]]])
    edges.sort(axis=1)
    _, edge_id = np.unique(edges, axis=0, return_inverse=True)
    edge_id = edge_id.reshape(-1)
    face_of = np.tile(np.arange(m), 3)
    n_edges = int(edge_id.max()) + 1 if len(edge_id) else 0
    graph = sparse.csr_matrix((np.ones(len(face_of)), (face_of, m + edge_id)), shape=(m + n_edges, m + n_edges))
    _, labels = connected_components(graph, directed=False)
    face_labels = labels[:m]
    _, dense = np.unique(face_labels, return_inverse=True)
    return dense.reshape(-1).astype(np.int64)


def _triangle_metrics(positions, uvs, faces, width, height):
    """World area, UV area in texels^2 and the UV-Jacobian singular-value ratio per triangle."""
    p = positions[faces]
    t = uvs[faces] * np.array([width, height], dtype=np.float64)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    cross = _cross(e1, e2)
    world = 0.5 * _norm(cross)
    uv_area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1])
    # Local 2-D frame of the triangle: e1 along x; then J = D E^-1 maps surface to texels.
    l1 = _norm(e1)
    safe_l1 = np.where(l1 > 0, l1, 1.0)
    x2 = _dot(e2, e1) / safe_l1
    y2 = 2.0 * world / safe_l1
    good = (world > 0) & (uv_area > 0) & (y2 > 0)
    det = np.where(good, l1 * y2, 1.0)
    a = (d1[:, 0] * y2) / det
    b = (d2[:, 0] * l1 - d1[:, 0] * x2) / det
    c = (d1[:, 1] * y2) / det
    d = (d2[:, 1] * l1 - d1[:, 1] * x2) / det
    s = a * a + b * b + c * c + d * d
    delta = np.abs(a * d - b * c)
    root = np.sqrt(np.maximum(s * s - 4.0 * delta * delta, 0.0))
    big = np.sqrt(0.5 * (s + root))
    small = np.sqrt(np.maximum(0.5 * (s - root), 0.0))
    ratio = np.where(good & (small > 0), big / np.where(small > 0, small, 1.0), np.inf)
    return world, uv_area, ratio, good


def build_islands(meshes: list[MeshUV], width: int, height: int, thresholds) -> IslandMap:
    """Rasterize the UV islands of ``meshes`` into a width x height map (see the module notes)."""
    labels = np.full(height * width, -1, dtype=np.int64)
    result = IslandMap(width, height, labels.reshape(height, width), np.zeros((height, width), dtype=bool))
    # Per texel: the highest claiming triangle (numbered across the primitives) and the lowest and
    # highest claiming island; islands differ where they overlap.
    owner = np.full(height * width, -1, dtype=np.int64)
    low = np.full(height * width, np.iinfo(np.int64).max, dtype=np.int64)
    high = np.full(height * width, -1, dtype=np.int64)
    island_of_triangle = []
    first_triangle = 0
    next_id = 0
    areas, uv_areas, stretched_area, ratios = [], [], 0.0, []
    for index, mesh in enumerate(meshes):
        result.primitives.append(mesh.name)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        uvs = np.asarray(mesh.uvs, dtype=np.float64)
        if len(faces) == 0:
            continue
        span = uvs[np.unique(faces)].max(axis=0) - uvs[np.unique(faces)].min(axis=0)
        if (span > 1.0 + TILE_SLACK).any():
            result.tiled.append(mesh.name)
            continue
        island_of_face = _components(uvs, faces)
        k = int(island_of_face.max()) + 1
        for texels, triangles in claims(uvs[faces], width, height):
            island = island_of_face[triangles] + next_id
            np.maximum.at(owner, texels, triangles + first_triangle)
            np.minimum.at(low, texels, island)
            np.maximum.at(high, texels, island)
        island_of_triangle.append(island_of_face + next_id)
        first_triangle += len(faces)
        world, uv_area, ratio, good = _triangle_metrics(mesh.positions, uvs, faces, width, height)
        result.degenerate_triangles += int(np.count_nonzero(~good))
        island_world = np.bincount(island_of_face, weights=world, minlength=k)
        island_uv = np.bincount(island_of_face, weights=uv_area, minlength=k)
        stretched = good & (ratio > thresholds.stretch_ratio)
        island_stretched = np.bincount(island_of_face, weights=np.where(stretched, world, 0.0), minlength=k)
        island_triangles = np.bincount(island_of_face, minlength=k)
        stretched_area += float(np.sum(world[stretched]))
        areas.append(island_world)
        uv_areas.append(island_uv)
        ratios.append((ratio[good], world[good]))
        for local in range(k):
            density = math.sqrt(island_uv[local] / island_world[local]) if island_world[local] > 0 else 0.0
            result.islands.append(
                {
                    "id": next_id + local,
                    "primitive": index,
                    "triangles": int(island_triangles[local]),
                    "density": density,
                    "stretched_fraction": float(island_stretched[local] / island_world[local])
                    if island_world[local] > 0
                    else 0.0,
                    "world_area": float(island_world[local]),
                }
            )
        next_id += k
    if not result.islands:
        return result
    covered = np.flatnonzero(high >= 0)
    labels[covered] = np.concatenate(island_of_triangle)[owner[covered]]
    result.overlap_texels = int(np.count_nonzero(low[covered] != high[covered]))
    counts = np.bincount(labels[labels >= 0], minlength=next_id)
    for entry in result.islands:
        entry["texels"] = int(counts[entry["id"]])
    result.labels = labels.reshape(height, width)
    result.interior = _interior(result.labels, int(thresholds.island_erosion))

    total_world = float(np.sum(np.concatenate(areas)))
    result.stretched_fraction = stretched_area / total_world if total_world > 0 else 0.0
    r = np.concatenate([x for x, _ in ratios])
    wgt = np.concatenate([y for _, y in ratios])
    if len(r):
        order = np.argsort(r, kind="stable")  # ties in face order, whatever sort numpy dispatches
        cumulative = np.cumsum(wgt[order])
        result.stretch_ratio_p95 = float(r[order][min(len(r) - 1, int(np.searchsorted(cumulative, 0.95 * cumulative[-1])))])
    big = [
        e["density"]
        for e in result.islands
        if total_world > 0 and e["world_area"] >= MIN_AREA_SHARE * total_world and e["density"] > 0
    ]
    result.density_spread = max(big) / min(big) if big else 1.0
    return result


def _interior(labels: np.ndarray, erosion: int) -> np.ndarray:
    """Texels whose (2e+1)^2 neighbourhood holds one island only (seams and borders eroded)."""
    if erosion <= 0:
        return labels >= 0
    from scipy import ndimage

    size = 2 * erosion + 1
    low = ndimage.minimum_filter(labels, size=size, mode="nearest")
    high = ndimage.maximum_filter(labels, size=size, mode="nearest")
    return (labels >= 0) & (low == high)


def required_padding(width: int, height: int, thresholds) -> int:
    """Polycount's table (2 px up to 256, 4 at 512, 8 at 1024, 16 at 2048): max(2, size / 128)."""
    if thresholds.padding_px:
        return int(thresholds.padding_px)
    return max(2, max(width, height) // 128)


def _padding(n: np.ndarray, finite: np.ndarray, islands: IslandMap, thresholds):
    """Achieved padding per island (texels), and the mip level from which background bleeds in."""
    from scipy import ndimage

    labels = islands.labels
    inside = labels >= 0
    need = required_padding(islands.width, islands.height, thresholds)
    if inside.all() or not inside.any():
        # No gutter to judge, or islands too small to cover a texel centre.
        return np.full(len(islands.islands), need), None, need, 0
    distance, (iy, ix) = ndimage.distance_transform_edt(~inside, return_indices=True)
    background = ~inside
    length = np.sqrt(_dot(n, n))
    unit = n / np.where(length > 0, length, 1.0)[..., None]
    nearest = unit[iy[background], ix[background]]
    cosine = _dot(unit[background], nearest)
    padded = (cosine >= float(fpmath.cos(fpmath.radians(thresholds.padding_degrees)))) & finite[background]
    owner = labels[iy[background], ix[background]]
    band = np.rint(distance[background]).astype(np.int64)
    near = (band >= 1) & (band <= need)
    k = len(islands.islands)
    key = owner[near] * (need + 1) + band[near]
    total = np.bincount(key, minlength=k * (need + 1)).reshape(k, need + 1)
    good = np.bincount(key, weights=padded[near], minlength=k * (need + 1)).reshape(k, need + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        short = (total > 0) & (good < thresholds.padding_min_fraction * total)
    short[:, 0] = False
    # Achieved padding: the last distance before the first band that fails.
    first_bad = np.where(short.any(axis=1), short.argmax(axis=1), need + 1)
    achieved = first_bad - 1

    # Mip bleed: at level m a 2^m block mixing island texels with unpadded background texels.
    bad = np.zeros(labels.shape, dtype=bool)
    bad[background] = ~padded
    bleed_from = None
    level = 1
    a, b = inside, bad
    while min(a.shape) >= 2:
        h2, w2 = a.shape[0] // 2 * 2, a.shape[1] // 2 * 2
        a = a[:h2:2, :w2:2] | a[1:h2:2, :w2:2] | a[:h2:2, 1:w2:2] | a[1:h2:2, 1:w2:2]
        b = b[:h2:2, :w2:2] | b[1:h2:2, :w2:2] | b[:h2:2, 1:w2:2] | b[1:h2:2, 1:w2:2]
        mixed = np.count_nonzero(a & b)
        if mixed > 0.01 * max(1, np.count_nonzero(a)):
            bleed_from = level
            break
        level += 1
    return achieved, bleed_from, need, int(np.count_nonzero(bad))


def island_findings(out, n: np.ndarray, finite: np.ndarray, islands: IslandMap, verdict, options) -> dict:
    """Findings that need the mesh: coverage, overlap, green vote per island, padding, density,
    stretch. Adds the findings to ``out`` and returns the islands' statistics; ``islands`` is left
    as it was (the per-island entries reported are copies with the vote and padding added)."""
    t = options.thresholds
    stats = {
        "count": len(islands.islands),
        "primitives": list(islands.primitives),
        "tiled_primitives": list(islands.tiled),
        "degenerate_triangles": islands.degenerate_triangles,
    }
    for name in islands.tiled:
        out.add(
            "UV_TILED",
            f"{name}: UVs span more than one tile (the texture repeats), so its island checks were skipped",
            primitive=name,
        )
    if not islands.usable:
        return stats
    stats.update(_coverage_findings(out, islands, t))
    entries = [dict(entry) for entry in islands.islands]
    if verdict is not None and verdict.islands:
        stats["green_votes"] = _green_vote_findings(out, entries, verdict.islands)
    stats["padding"] = _padding_findings(out, entries, n, finite, islands, t)
    stats.update(_density_and_stretch_findings(out, entries, islands, t))
    stats["islands"] = [_rounded(entry) for entry in entries]
    return stats


def _coverage_findings(out, islands: IslandMap, t) -> dict:
    """How much of the map the islands use and how much of it more than one island covers."""
    texels = islands.labels.size
    used = int(np.count_nonzero(islands.labels >= 0))
    if used / texels < t.used_min_fraction:
        out.add(
            "NORMALMAP_UNUSED_TEXELS",
            f"islands cover {used / texels:.1%} of the map (info below {t.used_min_fraction:.0%}); "
            f"{texels - used} texels lie outside every island",
        )
    if used and islands.overlap_texels > 0.01 * used:
        out.add(
            "NORMALMAP_ISLANDS_OVERLAP",
            f"{islands.overlap_texels} texels ({islands.overlap_texels / used:.1%} of island texels) are covered by more than one island "
            "(fine for mirrored or stacked parts that share texture, a bug otherwise)",
        )
    return {"used_fraction": round(used / texels, 6), "overlap_texels": islands.overlap_texels}


def _green_vote_findings(out, entries: list, votes: dict) -> dict:
    """Each island's green score into its entry; a finding when decisive islands disagree."""
    scores = votes["scores"]
    gl, dx = list(votes["gl"]), list(votes["dx"])
    for entry in entries:
        i = entry["id"]
        if i < len(scores):
            entry["green_score"] = round(float(scores[i]), 4)
            entry["green_blocks"] = int(votes["blocks"][i])
    if gl and dx:
        minority, majority = (gl, dx) if len(gl) < len(dx) else (dx, gl)
        minority_name = "OpenGL" if minority is gl else "DirectX"
        majority_name = "DirectX" if minority is gl else "OpenGL"
        if len(gl) == len(dx):
            minority_name, majority_name = "OpenGL", "DirectX"
        out.add(
            "NORMALMAP_ISLANDS_MIXED_GREEN",
            f"{len(majority)} decisive island(s) vote {majority_name} but {len(minority)} vote {minority_name} "
            f"(scores {', '.join(f'{scores[i]:+.2f}' for i in minority[:5])}): mixed handedness, or those islands were baked without the tangent sign",
            islands=[int(i) for i in minority],
        )
    return {"gl": len(gl), "dx": len(dx)}


def _padding_findings(out, entries: list, n: np.ndarray, finite: np.ndarray, islands: IslandMap, t) -> dict:
    """Each island's edge padding into its entry; a finding for the islands with less than needed."""
    achieved, bleed_from, need, unpadded = _padding(n, finite, islands, t)
    short = []
    for entry in entries:
        entry["padding_px"] = int(min(achieved[entry["id"]], need))
        if entry["texels"] >= MIN_ISLAND_TEXELS and achieved[entry["id"]] < need:
            short.append(entry)
    if short:
        worst = min(e["padding_px"] for e in short)
        bleed = f"; background bleeds into islands from mip {bleed_from}" if bleed_from else ""
        out.add(
            "NORMALMAP_PADDING_SHORT",
            f"{len(short)} of {len(entries)} islands have less than {need} px of edge padding "
            f"(Polycount table for {max(islands.width, islands.height)} px; worst {worst} px){bleed}",
            islands=[e["id"] for e in short],
            fix={"lead": "dilate the islands", "padding": need},
        )
    return {"required_px": need, "short_islands": len(short), "unpadded_texels": unpadded, "bleed_from_mip": bleed_from}


def _density_and_stretch_findings(out, entries: list, islands: IslandMap, t) -> dict:
    """Texel density spread between islands and the share of the surface whose UVs stretch."""
    if islands.density_spread > t.density_max_spread:
        dens = [e for e in entries if e["density"] > 0]
        hi = max(dens, key=lambda e: e["density"])
        lo = min(
            (e for e in dens if e["world_area"] >= MIN_AREA_SHARE * sum(x["world_area"] for x in dens)),
            key=lambda e: e["density"],
            default=hi,
        )
        out.add(
            "UV_TEXEL_DENSITY_SPREAD",
            f"texel density spans {islands.density_spread:.1f}x between islands (info above {t.density_max_spread}x): "
            f"island {hi['id']} {hi['density']:.3g} px/unit, island {lo['id']} {lo['density']:.3g} px/unit",
            islands=[hi["id"], lo["id"]],
        )
    if islands.stretched_fraction > t.stretch_max_fraction:
        worst = sorted(entries, key=lambda e: -e["stretched_fraction"] * e["world_area"])[:10]
        out.add(
            "UV_STRETCH",
            f"{islands.stretched_fraction:.1%} of the surface area has UV stretch above {t.stretch_ratio}:1 (limit {t.stretch_max_fraction:.0%}; "
            f"95th percentile {islands.stretch_ratio_p95:.1f}:1)",
            islands=[e["id"] for e in worst if e["stretched_fraction"] > 0],
        )
    p95 = islands.stretch_ratio_p95
    return {
        "density_spread": round(islands.density_spread, 4),
        "stretched_fraction": round(islands.stretched_fraction, 6),
        "stretch_ratio_p95": round(p95, 4) if math.isfinite(p95) else None,
    }


def _rounded(entry: dict) -> dict:
    """An island's entry as reported: its measures rounded (in place of the full values)."""
    entry["density"] = round(entry["density"], 6)
    entry["stretched_fraction"] = round(entry["stretched_fraction"], 6)
    entry["world_area"] = float(f"{entry['world_area']:.6g}")
    return entry
