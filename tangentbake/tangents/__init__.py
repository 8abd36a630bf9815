"""The tangent stage: per-triangle frames, then per-vertex frames with seam splitting."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..bake.options import TangentOptions
from ..mesh import Primitive
from .mikktspace import MikkResult, mikktspace_frames
from .triangle import TriangleFrames, triangle_frames
from .vertex import VertexFrames, vertex_frames

__all__ = [
    "bake_tangents",
    "triangle_frames",
    "vertex_frames",
    "mikktspace_frames",
    "TriangleFrames",
    "VertexFrames",
    "MikkResult",
]


def bake_tangents(primitive: Primitive, options: TangentOptions = TangentOptions()) -> Primitive:
    """A copy of ``primitive`` with glTF tangents, vertices split where mirrored UVs meet.

    The primitive must have unit normals and UVs (ingest.prepare guarantees both). Counts go into
    the returned primitive's ``stats``: split_vertices, degenerate_triangles, inherited_vertices,
    fallback_vertices.
    """
    if primitive.normals is None or primitive.uvs is None:
        raise ValueError("bake_tangents: the primitive needs normals and UVs (run ingest.prepare first)")
    if options.method == "mikktspace":
        mikk = mikktspace_frames(
            primitive.positions, primitive.normals, primitive.uvs, primitive.faces, weld_normals=primitive.weld_normals
        )
        counts = mikk.counts
        stats = primitive.stats.with_(
            split_vertices=counts["split_vertices"],
            degenerate_triangles=counts["degenerate_triangles"] + counts["group_with_any_triangles"],
            inherited_vertices=0,
            fallback_vertices=0,
            mikktspace_repaired_corners=counts["repaired_corners"],
        )
        return primitive.remap(mikk.vertex_map, mikk.faces, tangents=mikk.tangents, stats=stats)
    frames = triangle_frames(primitive.positions, primitive.uvs, primitive.normals, primitive.faces, options.method)
    if options.weight == "angle" and frames.corner_angle is not None and frames.conditioning is not None:
        # The frames are this function's own: their conditioning is folded into the corner angles
        # in place, the products vertex_frames would otherwise make in a new (m, 3) array, and the
        # areas the angle weights do not read are let go (40 MB of the 1M-triangle peak).
        np.multiply(frames.corner_angle, frames.conditioning[:, None], out=frames.corner_angle)
        frames = replace(frames, conditioning=None, area=None)
    result = vertex_frames(primitive.positions, primitive.normals, primitive.faces, frames, options.weight)
    stats = primitive.stats.with_(
        split_vertices=result.split_vertices,
        degenerate_triangles=int(np.count_nonzero(frames.degenerate)),
        inherited_vertices=result.inherited_vertices,
        fallback_vertices=result.fallback_vertices,
    )
    return primitive.remap(result.vertex_map, result.faces, tangents=result.tangents, stats=stats)
