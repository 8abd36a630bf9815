"""The output contract of a TANGENT, in one place (docs/conventions.md, "Output TANGENT").

Every written tangent is finite, unit length (|1 − |t|| < UNIT_TOLERANCE in float64 before the
float32 cast), has w exactly ±1, and the same w at the three corners of a triangle.
:func:`problems` is what the pipeline checks before writing (and what decides whether a TANGENT
from the input may be kept); :func:`measure` adds the orthogonality to N that the benchmarks and
sweeps report, with the worst deviations.
"""

from __future__ import annotations

import numpy as np

from ..arrays import dot as _dot
from ..arrays import finite_rows
from ..arrays import norm as _norm

UNIT_TOLERANCE = 1e-6
ORTHOGONAL_TOLERANCE = 1e-6
# A TANGENT a file stores as normalized integers (KHR_mesh_quantization) is judged at the
# coarsest precision the extension allows, signed 8 bits: the Khronos validator's unit-length
# bound for it (rounding each component to a step of 1/127 moves the length by up to about
# sqrt(3)/2 steps). Tools quantize to fewer bits than they store: glTF-Transform's default is
# 10 bits in int16, 0.0013 off unit on Avocado.
QUANTIZED_UNIT_TOLERANCE = 0.00674


def problems(tangents: np.ndarray, faces: np.ndarray, unit_tolerance: float = UNIT_TOLERANCE) -> list[str]:
    """How per-vertex glTF tangents (k, 4) on ``faces`` break the contract; [] when they keep it.
    ``unit_tolerance``: the unit-length bound (QUANTIZED_UNIT_TOLERANCE for a TANGENT read from
    normalized integers)."""
    t = np.asarray(tangents, dtype=np.float64)
    found = []
    if not np.isfinite(t).all():
        found.append("non-finite values")
    with np.errstate(invalid="ignore", over="ignore"):
        off_unit = np.abs(np.sqrt(_dot(t[:, :3], t[:, :3])) - 1.0) >= unit_tolerance
    off_unit |= ~finite_rows(t[:, :3])
    if off_unit.any():
        found.append(f"{int(np.count_nonzero(off_unit))} non-unit tangents")
    w = np.ascontiguousarray(t[:, 3])
    if not ((w == 1.0) | (w == -1.0)).all():
        found.append("w not +-1")
    w0 = w.take(faces[:, 0])
    if not ((w0 == w.take(faces[:, 1])) & (w0 == w.take(faces[:, 2]))).all():
        found.append("w differs inside a triangle")
    return found


def measure(tangents: np.ndarray, normals: np.ndarray, faces: np.ndarray) -> dict:
    """Which parts of the output contract hold for per-vertex glTF tangents (k, 4).

    normals : (k, 3) the normals of the same vertices (normalized here, so a kernel fed
        non-unit normals is judged against the direction it was given)
    Returns booleans ``finite``, ``unit``, ``orthogonal``, ``w_sign``, ``w_constant`` and their
    conjunction ``valid``, plus the worst unit and orthogonality deviations.
    """
    t = np.asarray(tangents, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        xyz = t[:, :3]
        finite = bool(np.isfinite(t).all())
        length = np.sqrt(_dot(xyz, xyz))
        unit_deviation = np.abs(length - 1.0)
        n = normals / _norm(normals)[:, None]
        cosine = np.abs(_dot(xyz, n)) / np.where(length > 0, length, 1.0)
    worst_unit = float(np.nanmax(unit_deviation, initial=0.0)) if np.isfinite(unit_deviation).any() else float("inf")
    worst_cos = float(np.nanmax(cosine, initial=0.0)) if np.isfinite(cosine).any() else float("inf")
    unit = bool(np.all(unit_deviation < UNIT_TOLERANCE))
    orthogonal = bool(np.all(cosine < ORTHOGONAL_TOLERANCE))
    w = t[:, 3]
    w_sign = bool(np.isin(w, (-1.0, 1.0)).all())
    corner_w = w[faces]
    w_constant = bool((corner_w == corner_w[:, :1]).all())
    return {
        "finite": finite,
        "unit": unit,
        "orthogonal": orthogonal,
        "w_sign": w_sign,
        "w_constant": w_constant,
        "valid": finite and unit and orthogonal and w_sign and w_constant,
        "worst_unit_deviation": worst_unit,
        "worst_normal_cosine": worst_cos,
    }
