"""Stability sweeps: drive one mesh towards a degeneracy and find where each method breaks.

Every sweep is a family of small meshes indexed by one parameter, ordered from healthy to
degenerate. For each configuration and parameter value the kernels get the arrays directly
(no ingest, so nothing is repaired or rejected first) and we record:

* ``error``: the largest angle, over the measured corners, between the output tangent and the
  expected one. Expected is the analytic tangent (projected off N) for the geometric sweeps;
  for the scale and offset sweeps, whose meshes have no closed-form truth at every vertex, it is
  the same configuration's own output on the clean mesh (what "changes nothing" means);
* the output contract (metrics.contract): finite, unit, orthogonal to N, w = +-1 and constant
  per triangle; an exception counts as non-finite output and its message is kept.

Breaking points, per configuration: the first value where the error passes 1 degree, and the
first where the output stops being finite, unit, orthogonal or w-valid (None: never, within the
swept range).

Why these meshes:

* ``uv-det``: a plane whose UV map is squashed, uv = diag(1, s) R(30) xy: every triangle's
  relative UV determinant |det| / (|uv_e1| |uv_e2|) is about s; dP/du stays (cos 30, -sin 30, 0)
  exactly, so any error is numerical or a threshold firing. The 30 degree rotation keeps the
  truth away from the axes, where fallback frames would be right by accident.
* ``uv-det-neighbour``: a six-triangle fan with healthy UVs in which one triangle's UV corner is
  squashed to relative determinant s (docs/research/tangent-anchors.md, D4 and section 7 case 5):
  how far the shared vertices swing. Its private corner has no meaningful truth and is only contract-checked.
* ``sliver``: a 4x4 plane (uv = R(30) xy) with one extra triangle on its border whose apex
  approaches the border edge: aspect ratio (edge / height) s. Its UVs follow the same affine
  map, so its dP/du is the plane's: error is pure numerical cancellation or thresholds.
* ``normal-parallel``: the same plane with every normal tilted towards dP/du, the angle between
  N and dP/du being s radians; the truth, dP/du projected off N, is computed in closed form
  (t sin s - z cos s) because the numerical projection itself loses digits as s -> 0.
* ``position-scale`` / ``uv-scale``: a torus with five zero-UV-area triangles, positions or UVs
  multiplied by s (1e-30 .. 1e30; the required 1e-6 .. 1e6 is inside): nothing may change.
* ``float32-offset``: the torus moved to (s, s, s) and stored in float32 (as a glTF file would
  store it), then given to the kernels in float64 as ingest does; compared with the float64 mesh
  at the origin.

NaN and inf are not a sweep but a table: ``nonfinite_table`` puts one NaN or inf into one
vertex's position, normal or UV and records what each kernel does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import fpmath
from ..arrays import apply, matmul
from ..mesh import Primitive
from ..tangents import bake_tangents
from .generate import torus
from .metrics import Configuration, angle_degrees, contract

ERROR_LIMIT_DEGREES = 1.0
ALPHA = math.radians(30.0)
_ROT = np.array([[float(fpmath.cos(ALPHA)), -float(fpmath.sin(ALPHA))], [float(fpmath.sin(ALPHA)), float(fpmath.cos(ALPHA))]])
# dP/du of uv = D R(alpha) xy for any diagonal D with D[0, 0] = 1: first column of R(-alpha) D^-1
_PLANE_TANGENT = np.array([float(fpmath.cos(ALPHA)), -float(fpmath.sin(ALPHA)), 0.0])


@dataclass(frozen=True)
class Case:
    """One mesh of a sweep, as the kernels take it.

    expected : (n, 3) unit expected tangent per input vertex, or None for "the configuration's
        own output on the sweep's clean case"
    measured : (n,) bool, vertices whose corners enter the error
    """

    positions: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    faces: np.ndarray
    expected: np.ndarray | None
    measured: np.ndarray


@dataclass(frozen=True)
class Sweep:
    name: str
    parameter: str
    values: tuple
    build: object  # value -> Case
    clean: float | None = None  # the value whose output is the reference, for relative sweeps
    required_range: tuple | None = None  # the range the specification asks about, for the report

    def case(self, value) -> Case:
        return self.build(value)


def _grid(nx: int, ny: int):
    xx, yy = np.meshgrid(np.linspace(0.0, 1.0, nx + 1), np.linspace(0.0, 1.0, ny + 1))
    xy = np.stack([xx.ravel(), yy.ravel()], axis=1)
    stride = nx + 1
    a = (np.arange(ny)[:, None] * stride + np.arange(nx)[None, :]).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + stride + 1], axis=1), np.stack([a, a + stride + 1, a + stride], axis=1)])
    return xy, faces.astype(np.int64)


def _flat(xy, uvs, faces, expected, normal=(0.0, 0.0, 1.0), measured=None):
    n = len(xy)
    positions = np.concatenate([xy, np.zeros((n, 1))], axis=1)
    normals = np.tile(np.asarray(normal, dtype=np.float64), (n, 1))
    if measured is None:
        measured = np.ones(n, dtype=bool)
    return Case(positions, normals, uvs, faces, np.tile(expected, (n, 1)), measured)


def _uv_det(s):
    xy, faces = _grid(8, 8)
    uvs = apply(matmul(np.diag([1.0, s]), _ROT), xy)
    return _flat(xy, uvs, faces, _PLANE_TANGENT)


def _uv_det_neighbour(s):
    angles = fpmath.radians(60.0 * np.arange(6))
    ring = np.stack([fpmath.cos(angles), fpmath.sin(angles)], axis=1)
    xy = np.concatenate([[[0.0, 0.0]], ring, ring[1:2]])  # vertex 7 = vertex 2's position, own UV
    uvs = apply(_ROT, xy)
    d1 = uvs[1] - uvs[0]
    theta = float(fpmath.asin(s))  # relative determinant |d1 x d2| / (|d1| |d2|) = sin(theta) = s
    c, si = float(fpmath.cos(theta)), float(fpmath.sin(theta))
    uvs[7] = uvs[0] + 0.5 * apply(np.array([[c, -si], [si, c]]), d1[None])[0]
    faces = np.array([[0, 1, 7], [0, 2, 3], [0, 3, 4], [0, 4, 5], [0, 5, 6], [0, 6, 1]], dtype=np.int64)
    measured = np.ones(8, dtype=bool)
    measured[7] = False
    return _flat(xy, uvs, faces, _PLANE_TANGENT, measured=measured)


def _sliver(aspect):
    xy, faces = _grid(4, 4)
    a, b = 1, 2  # border edge from (0.25, 0) to (0.5, 0)
    apex = np.array([[0.375, -0.25 / aspect]])
    xy = np.concatenate([xy, apex])
    faces = np.concatenate([faces, [[a, len(xy) - 1, b]]])
    return _flat(xy, apply(_ROT, xy), faces, _PLANE_TANGENT)


def _normal_parallel(s):
    xy, faces = _grid(4, 4)
    uvs = apply(_ROT, xy)
    z = np.array([0.0, 0.0, 1.0])
    normal = _PLANE_TANGENT * float(fpmath.cos(s)) + z * float(fpmath.sin(s))
    expected = _PLANE_TANGENT * float(fpmath.sin(s)) - z * float(fpmath.cos(s))  # dP/du projected off N, normalized
    case = _flat(xy, uvs, faces, expected, normal=normal)
    return case


def _torus_case():
    primitive, _ = torus(24, 12)
    uvs = primitive.uvs.copy()
    rng = np.random.default_rng(11)
    for face in primitive.faces[rng.choice(len(primitive.faces), 5, replace=False)]:
        uvs[face] = uvs[face[0]]  # zero UV area: the inherit/degenerate decisions get exercised
    return primitive, uvs


def _position_scale(s):
    primitive, uvs = _torus_case()
    return Case(primitive.positions * s, primitive.normals, uvs, primitive.faces, None, np.ones(primitive.vertex_count, bool))


def _uv_scale(s):
    primitive, uvs = _torus_case()
    return Case(primitive.positions, primitive.normals, uvs * s, primitive.faces, None, np.ones(primitive.vertex_count, bool))


def _float32_offset(offset):
    primitive, _ = torus(48, 24)
    f32 = lambda a: a.astype(np.float32).astype(np.float64)  # noqa: E731 - what a float32 file holds
    positions = f32(primitive.positions + offset) if offset else primitive.positions
    normals = f32(primitive.normals) if offset else primitive.normals
    uvs = f32(primitive.uvs) if offset else primitive.uvs
    return Case(positions, normals, uvs, primitive.faces, None, np.ones(primitive.vertex_count, bool))


def _decades(first: float, last: float, per_decade: int = 1) -> tuple:
    """first .. last (powers of ten) in per_decade steps per decade: exact powers of ten where the
    exponent is whole, fpmath.power between them (np.logspace's power is CPU-dependent)."""
    lo, hi = (int(f"{v:e}".split("e")[1]) for v in (first, last))
    steps = abs(hi - lo) * per_decade
    direction = 1 if hi >= lo else -1
    values = []
    for i in range(steps + 1):
        whole, part = divmod(i, per_decade)
        exponent = lo + direction * whole
        if part == 0:
            values.append(float(f"1e{exponent}"))
        else:
            values.append(float(fpmath.power(10.0, exponent + direction * part / per_decade)))
    return tuple(values)


SWEEPS = {
    "uv-det": Sweep("uv-det", "relative UV determinant", _decades(1e-2, 1e-16, 2), _uv_det, required_range=(1e-2, 1e-12)),
    "uv-det-neighbour": Sweep(
        "uv-det-neighbour",
        "relative UV determinant of one fan triangle",
        _decades(1e-1, 1e-16, 1),
        _uv_det_neighbour,
        required_range=(1e-2, 1e-12),
    ),
    "sliver": Sweep("sliver", "sliver aspect ratio (edge / height)", _decades(1e1, 1e17, 2), _sliver),
    "normal-parallel": Sweep(
        "normal-parallel", "angle between N and dP/du (radians)", (math.pi / 2,) + _decades(1.0, 1e-15, 1), _normal_parallel
    ),
    "position-scale": Sweep(
        "position-scale",
        "position scale factor",
        (1.0,) + tuple(v for e in range(3, 40, 3) for v in (10.0**-e, 10.0**e)),
        _position_scale,
        clean=1.0,
        required_range=(1e-6, 1e6),
    ),
    "uv-scale": Sweep(
        "uv-scale",
        "UV scale factor",
        (1.0,) + tuple(v for e in range(3, 40, 3) for v in (10.0**-e, 10.0**e)),
        _uv_scale,
        clean=1.0,
        required_range=(1e-6, 1e6),
    ),
    "float32-offset": Sweep(
        "float32-offset", "offset of a 1.4 m torus stored in float32", (0.0,) + _decades(1.0, 1e7, 2), _float32_offset, clean=0.0
    ),
}


def _bake(case: Case, configuration: Configuration):
    primitive = Primitive(positions=case.positions, faces=case.faces, normals=case.normals, uvs=case.uvs)
    with np.errstate(all="ignore"):
        return bake_tangents(primitive, configuration.options)


def _measure(case: Case, configuration: Configuration, reference_corners):
    """(error in degrees, contract dict, error message or None, corner tangents or None)."""
    try:
        baked = _bake(case, configuration)
    except Exception as error:  # noqa: BLE001 - a sweep records what a kernel does, crash included
        failed = {k: False for k in ("finite", "unit", "orthogonal", "w_sign", "w_constant", "valid")}
        return float("inf"), failed, f"{type(error).__name__}: {error}", None
    corners = baked.tangents[baked.faces]  # (m, 3, 4), triangle order is kept by every method
    with np.errstate(all="ignore"):
        checks = contract(baked.tangents, baked.normals, baked.faces)
    if reference_corners is None:
        expected = case.expected[case.faces]
    else:
        expected = reference_corners[..., :3]
    keep = case.measured[case.faces].ravel()
    angle = angle_degrees(corners.reshape(-1, 4)[keep, :3], expected.reshape(-1, 3)[keep])
    error = float("inf") if np.isnan(angle).any() else float(angle.max(initial=0.0))
    return error, checks, None, corners


def _first(values, flags):
    for value, flag in zip(values, flags):
        if flag:
            return value
    return None


def run_sweep(sweep: Sweep, configurations) -> dict:
    """Errors and contract per configuration and value, with the breaking points."""
    result = {
        "sweep": sweep.name,
        "parameter": sweep.parameter,
        "values": list(sweep.values),
        "required_range": list(sweep.required_range) if sweep.required_range else None,
        "configurations": {},
    }
    cases = [sweep.case(v) for v in sweep.values]
    for configuration in configurations:
        reference = None
        if sweep.clean is not None:
            clean = _bake(sweep.case(sweep.clean), configuration)
            reference = clean.tangents[clean.faces]
        errors, checks, messages = [], [], []
        for case in cases:
            error, check, message, _ = _measure(case, configuration, reference)
            errors.append(error)
            checks.append(check)
            messages.append(message)
        values = sweep.values
        breaking = {
            "error_over_1deg": _first(values, [not (e <= ERROR_LIMIT_DEGREES) for e in errors]),
            "not_finite": _first(values, [not c["finite"] for c in checks]),
            "not_unit": _first(values, [not c["unit"] for c in checks]),
            "not_orthogonal": _first(values, [not c["orthogonal"] for c in checks]),
            "w_invalid": _first(values, [not (c["w_sign"] and c["w_constant"]) for c in checks]),
        }
        result["configurations"][configuration.label] = {
            "errors": errors,
            "valid": [c["valid"] for c in checks],
            "finite": [c["finite"] for c in checks],
            "unit": [c["unit"] for c in checks],
            "orthogonal": [c["orthogonal"] for c in checks],
            "w_valid": [c["w_sign"] and c["w_constant"] for c in checks],
            "exceptions": sorted({m for m in messages if m}),
            "breaking": breaking,
        }
    return result


def run_sweeps(configurations, names=None) -> list[dict]:
    return [run_sweep(SWEEPS[name], configurations) for name in (names or SWEEPS)]


# --------------------------------------------------------------------------- NaN and inf

NONFINITE_VALUES = {"nan": float("nan"), "+inf": float("inf")}


def nonfinite_table(configurations) -> list[dict]:
    """What each kernel does with one NaN or inf in one vertex's position, normal or UV.

    The value goes into the first component of one interior vertex of a 24x12 torus. Recorded:
    whether the kernel raised, whether its output is finite / unit / orthogonal / w-valid, how
    many corners came out non-finite, and how many corners away from that vertex changed by more
    than 1 degree compared with the clean mesh (how far the bad value spreads).
    """
    primitive, _ = torus(24, 12)
    vertex = 25 * 6 + 7  # a vertex in the middle of the grid, away from both seams
    rows = []
    for configuration in configurations:
        clean = _bake(Case(primitive.positions, primitive.normals, primitive.uvs, primitive.faces, None, None), configuration)
        clean_corners = clean.tangents[clean.faces]
        touches = (primitive.faces == vertex).any(axis=1)
        for attribute in ("positions", "normals", "uvs"):
            for label, value in NONFINITE_VALUES.items():
                arrays = {
                    "positions": primitive.positions.copy(),
                    "normals": primitive.normals.copy(),
                    "uvs": primitive.uvs.copy(),
                }
                arrays[attribute][vertex, 0] = value
                case = Case(arrays["positions"], arrays["normals"], arrays["uvs"], primitive.faces, None, None)
                row = {"configuration": configuration.label, "attribute": attribute, "value": label}
                try:
                    baked = _bake(case, configuration)
                except Exception as error:  # noqa: BLE001 - recorded, as the sweep asks
                    row.update(
                        raised=f"{type(error).__name__}: {error}",
                        finite=False,
                        unit=False,
                        orthogonal=False,
                        w_valid=False,
                        nonfinite_corners=None,
                        spread_corners=None,
                    )
                    rows.append(row)
                    continue
                corners = baked.tangents[baked.faces]
                with np.errstate(all="ignore"):
                    checks = contract(baked.tangents, baked.normals, baked.faces)
                    # orthogonality is only meaningful where the normal itself is finite
                    finite_n = np.isfinite(baked.normals).all(axis=1)
                    ortho = contract(baked.tangents[finite_n], baked.normals[finite_n], np.zeros((0, 3), np.int64))["orthogonal"]
                bad = ~np.isfinite(corners).all(axis=2)
                angle = angle_degrees(corners.reshape(-1, 4)[:, :3], clean_corners.reshape(-1, 4)[:, :3]).reshape(-1, 3)
                changed = ~(angle <= ERROR_LIMIT_DEGREES) | (corners[..., 3] != clean_corners[..., 3])
                row.update(
                    raised=None,
                    finite=checks["finite"],
                    unit=checks["unit"],
                    orthogonal=ortho,
                    w_valid=checks["w_sign"] and checks["w_constant"],
                    nonfinite_corners=int(bad.sum()),
                    spread_corners=int(changed[~touches].sum()),
                    touching_corners_changed=int(changed[touches].sum()),
                )
                rows.append(row)
    return rows
