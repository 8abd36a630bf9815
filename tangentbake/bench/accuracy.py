"""Error of baked tangents against the analytic truth of a generated mesh.

Truth is tangentbake.bench.generate's per-vertex ``dpdu`` projected off the vertex normal (what a
perfect per-vertex tangent is), and its glTF ``w``. Every output vertex is compared with the
truth of the input vertex it came from (``source_vertex``), so vertex splits are measured too;
vertices whose dP/du has no single value (``truth['undefined']``: sphere poles, a shared mirror
seam) are left out of the angle statistics but still count for the output contract.
"""

from __future__ import annotations

import numpy as np

from ..mesh import Primitive
from .metrics import angle_degrees, project_unit


def vertex_errors(baked: Primitive, truth: dict) -> tuple[np.ndarray, np.ndarray]:
    """(angle in degrees, w equal to truth) per measured output vertex of a baked primitive."""
    source = baked.source_vertex
    keep = ~truth["undefined"][source]
    expected = project_unit(truth["dpdu"][source[keep]], baked.normals[keep])
    angle = angle_degrees(baked.tangents[keep, :3], expected)
    w_ok = baked.tangents[keep, 3] == truth["w"][source[keep]]
    return angle, w_ok
