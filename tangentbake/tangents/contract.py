"""The output contract of a TANGENT, in one place (docs/conventions.md, "Output TANGENT").

Every written tangent is finite, unit length (|1 − |t|| < UNIT_TOLERANCE in float64 before the
float32 cast), has w exactly ±1, and the same w at the three corners of a triangle.
:func:`problems` is what the pipeline checks before writing (and what decides whether a TANGENT
from the input may be kept); :func:`measure` adds the orthogonality to N that the benchmarks and
sweeps report, with the worst deviations.
"""

from __future__ import annotations

import numpy as np

from .. import kernels
from ..arrays import dot as _dot
from ..arrays import finite_rows
from ..arrays import norm as _norm
from . import native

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
    non_finite, off_unit, w_not_unit, w_differs = contract_terms(tangents, faces, unit_tolerance)
    found = []
    if non_finite:
        found.append("non-finite values")
    if off_unit:
        found.append(f"{off_unit} non-unit tangents")
    if w_not_unit:
        found.append("w not +-1")
    if w_differs:
        found.append("w differs inside a triangle")
    return found


@kernels.twin(native.tangent_contract)
def contract_terms(tangents: np.ndarray, faces: np.ndarray, unit_tolerance: float) -> tuple[bool, int, bool, bool]:
    """What :func:`problems` reports: (non_finite, off_unit, w_not_unit, w_differs): whether some
    value is not finite; how many rows have a non-finite xyz or a length off 1 by
    ``unit_tolerance`` or more; whether some w is neither 1 nor -1; whether some triangle's
    corners differ in w. faces index the rows as numpy's take does (negative from the end)."""
    t = np.asarray(tangents, dtype=np.float64)
    non_finite = not np.isfinite(t).all()
    with np.errstate(invalid="ignore", over="ignore"):
        off_unit = np.abs(np.sqrt(_dot(t[:, :3], t[:, :3])) - 1.0) >= unit_tolerance
    off_unit |= ~finite_rows(t[:, :3])
    w = np.ascontiguousarray(t[:, 3])
    w_not_unit = not ((w == 1.0) | (w == -1.0)).all()
    faces = np.asarray(faces)
    w0 = w.take(faces[:, 0])
    w_differs = not ((w0 == w.take(faces[:, 1])) & (w0 == w.take(faces[:, 2]))).all()
    return non_finite, int(np.count_nonzero(off_unit)), w_not_unit, w_differs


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
