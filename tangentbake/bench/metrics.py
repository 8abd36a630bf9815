"""Angle errors and the output-contract checks every measurement uses.

The contract is docs/conventions.md's "Output TANGENT" (tangentbake/tangents/contract.py): xyz finite and unit (|1 - |t|| < 1e-6 before the
cast), orthogonal to N, w exactly +1 or -1 and the same on the three corners of a triangle.
Orthogonality uses the same 1e-6 (as a cosine): that is the tolerance the writer's checks
imply for a unit vector stored in float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import fpmath
from ..arrays import cross as _cross
from ..arrays import dot as _dot
from ..arrays import norm as _norm
from ..bake.options import METHODS, WEIGHTS, TangentOptions
from ..tangents.contract import measure as contract  # noqa: F401 (re-exported: suite.py and agreement.py check through it)


@dataclass(frozen=True)
class Configuration:
    """One way of baking: a method and, for exact and seed, an accumulation weight."""

    method: str
    weight: str = "angle"

    @property
    def label(self) -> str:
        # mikktspace always uses its own projected corner angles: the weight is not part of it
        return self.method if self.method == "mikktspace" else f"{self.method}/{self.weight}"

    @property
    def options(self) -> TangentOptions:
        return TangentOptions(method=self.method, weight=self.weight)


CONFIGURATIONS = tuple(
    [Configuration(m, w) for m in METHODS if m != "mikktspace" for w in WEIGHTS] + [Configuration("mikktspace")]
)


def configurations(methods=METHODS, weights=WEIGHTS) -> list[Configuration]:
    """The configurations of the given methods and weights (mikktspace once, whatever the weights)."""
    chosen = []
    for method in methods:
        if method == "mikktspace":
            chosen.append(Configuration("mikktspace"))
        else:
            chosen.extend(Configuration(method, weight) for weight in weights)
    return chosen


def angle_degrees(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) angle between rows of a and b in degrees; NaN where either row is zero or not finite.

    atan2(|a x b|, a . b) stays accurate near 0 and 180 degrees, where arccos loses half the digits.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        normal = _cross(a, b)
        sine = np.sqrt(_dot(normal, normal))
        cosine = _dot(a, b)
        angle = fpmath.degrees(fpmath.atan2(sine, cosine))
        bad = ~(np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1))
        bad |= ~(_dot(a, a) > 0.0) | ~(_dot(b, b) > 0.0)
    angle[bad] = np.nan
    return angle


def project_unit(vectors: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Rows of vectors with their component along the (unit) normals removed, normalized."""
    with np.errstate(invalid="ignore", divide="ignore"):
        projected = vectors - normals * _dot(vectors, normals)[:, None]
        return projected / _norm(projected)[:, None]


def summarize(errors: np.ndarray) -> dict:
    """mean / p99 / max of an error array in degrees; NaN entries count as failures, not as 0.

    ``nonfinite`` says how many entries could not be measured (a NaN or zero output); max is then
    reported as inf, so a broken output can never look accurate.
    """
    errors = np.asarray(errors, dtype=np.float64)
    finite = errors[np.isfinite(errors)]
    nonfinite = int(len(errors) - len(finite))
    if len(finite) == 0:
        return {"count": int(len(errors)), "nonfinite": nonfinite, "mean": float("inf"), "p99": float("inf"), "max": float("inf")}
    return {
        "count": int(len(errors)),
        "nonfinite": nonfinite,
        "mean": float(finite.mean()),
        "p99": float(np.percentile(finite, 99)),
        "max": float("inf") if nonfinite else float(finite.max()),
    }
