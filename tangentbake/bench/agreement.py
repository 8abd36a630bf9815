"""Per-corner agreement of a method with --method mikktspace on any mesh (no analytic truth).

A user's asset has no analytic tangent; what matters for it is whether the tangents match the
ones its normal maps were baked with, and bakers use MikkTSpace. Both stages keep triangle order,
so corner (f, k) of one result is corner (f, k) of the other, whatever vertices were split.
"""

from __future__ import annotations

import numpy as np

from ..bake.options import TangentOptions
from ..mesh import Primitive
from ..tangents import bake_tangents
from .metrics import Configuration, angle_degrees, contract, summarize


def corner_tangents(baked: Primitive) -> np.ndarray:
    """(m, 3, 4) the tangent at every triangle corner of a baked primitive."""
    return baked.tangents[baked.faces]


def mikktspace_corners(primitive: Primitive) -> np.ndarray:
    """The --method mikktspace result per corner: the reference every method is compared with."""
    return corner_tangents(bake_tangents(primitive, TangentOptions(method="mikktspace")))


def agreement(primitive: Primitive, configuration: Configuration, reference: np.ndarray | None = None) -> dict:
    """Angle and w agreement of one configuration with mikktspace, per corner."""
    if reference is None:
        reference = mikktspace_corners(primitive)
    return agreement_of(bake_tangents(primitive, configuration.options), reference)


def agreement_of(baked: Primitive, reference: np.ndarray) -> dict:
    """Agreement of an already baked primitive with mikktspace corners (m, 3, 4)."""
    ours = corner_tangents(baked).reshape(-1, 4)
    ref = reference.reshape(-1, 4)
    result = summarize(angle_degrees(ours[:, :3], ref[:, :3]))
    result["w_mismatch"] = int(np.count_nonzero(ours[:, 3] != ref[:, 3]))
    result["contract"] = contract(baked.tangents, baked.normals, baked.faces)
    result["vertices_out"] = baked.vertex_count
    return result
