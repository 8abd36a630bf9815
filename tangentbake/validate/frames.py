"""Checks on supplied tangent data (and the normals it depends on): docs/research/normalmap-validation.md,
sections 1.5 and 7 (items 1-6).

Per primitive, whole-array: finite; unit length (two levels: the Khronos validator's 0.00674,
an error, and float precision 1e-4, a warning; normalized-BYTE data is judged only against its
quantization); w exactly +-1; T perpendicular to N; w constant per triangle; w equal to the UV
handedness on non-degenerate triangles, by the rule the data follows: the glTF rule
w = -sign(dot(cross(N, dP/du), dP/dv)) (tangents.triangle_frames computes exactly that), or
MikkTSpace's sign of the UV determinant alone, which every MikkTSpace baker writes and which
differs from it on triangles wound clockwise about their normals (docs/conventions.md); the rule
with more agreeing triangles among those is the one the data follows, and it is reported; and
agreement with tangents computed fresh by every method in ValidateOptions.compare (from
tangentbake.bake.options.METHODS), as the fraction of vertices whose direction is off by more than 1
and 10 degrees.

A fresh bake may split vertices (mirrored seams); each split copy maps back through
``source_vertex``, and a supplied vertex is compared with its closest copy, so data that was
never split is not blamed for the split.
"""

from __future__ import annotations

import numpy as np

from .. import fpmath
from ..arrays import cross as _cross
from ..arrays import dot as _dot
from ..bake.options import TangentOptions
from ..mesh import Primitive
from ..tangents import bake_tangents, triangle_frames
from ..tangents.contract import QUANTIZED_UNIT_TOLERANCE
from .findings import Finding, finding

BYTE_UNIT_ERROR = QUANTIZED_UNIT_TOLERANCE  # |1 - |v|| of signed 8-bit quantization, the validator's bound
SHORT_ONE = 32767  # a normalized SHORT's value is q / 32767


def quantization_error(values: np.ndarray, component: str) -> float:
    """How far rounding to the stored grid can move a unit vector's length (and its dot product
    with another unit vector): 0 for FLOAT, BYTE_UNIT_ERROR for BYTE, and for SHORT sqrt(3)/2
    steps of the grid the values lie on. Tools quantize to fewer bits than a SHORT holds
    (glTF-Transform's default: 10 bits, every value a multiple of about 64/32767), so the step is
    read from the data, as the smallest gap between the distinct magnitudes stored, and taken
    no coarser than 8 bits' (this never allows more than BYTE data does)."""
    if component == "BYTE":
        return BYTE_UNIT_ERROR
    if component != "SHORT":
        return 0.0
    stored = values[np.isfinite(values).all(axis=1)]
    magnitudes = np.unique(np.rint(np.abs(stored) * SHORT_ONE))
    gaps = np.diff(magnitudes)
    step = float(gaps.min()) if len(gaps) else 1.0
    return min(float(np.sqrt(3.0)) * 0.5 * step / SHORT_ONE, BYTE_UNIT_ERROR)


EXAMPLES = 10


# The two w rules a correct file can follow (docs/conventions.md, "UV origin and the tangent w
# sign"). They agree on triangles wound counter-clockwise about their normals and differ on the
# others, where a MikkTSpace baker (and ``bake --method mikktspace``) writes the sign of the UV
# determinant alone.
RULE_NAMES = {
    "exact": "glTF rule w = -sign(dot(cross(N, dP/du), dP/dv))",
    "mikktspace": "MikkTSpace rule w = sign of the UV determinant",
}


def _other(rule: str) -> str:
    return "mikktspace" if rule == "exact" else "exact"


def sign_rules(uvs: np.ndarray, faces: np.ndarray, exact: np.ndarray) -> dict[str, np.ndarray]:
    """Per triangle the w each rule gives: ``exact`` as given (the tangent stage's handedness),
    ``mikktspace`` +1 where the glTF-UV determinant is negative (positive on MikkTSpace's v-up
    coordinates (u, -v), the same products negated), else -1."""
    corner = uvs[faces]
    d1 = corner[:, 1] - corner[:, 0]
    d2 = corner[:, 2] - corner[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    return {"exact": exact, "mikktspace": np.where(det < 0.0, 1.0, -1.0)}


def _followed_rule(triangle_w: np.ndarray, rules: dict, decidable: np.ndarray):
    """Which w rule the data follows, judged on the decidable triangles where the rules differ.

    Returns (rule: "exact" | "mikktspace" | "either", agreement with it, mismatch mask,
    decidable count, {rule: agreement}, triangles where the rules differ). "either" when no
    decidable triangle tells the rules apart; on a tie the glTF (exact) rule is taken.
    """
    n_decidable = int(decidable.sum())
    matches = {name: decidable & (triangle_w == w) for name, w in rules.items()}
    per_rule = {name: (int(m.sum()) / n_decidable if n_decidable else 1.0) for name, m in matches.items()}
    clockwise = int(np.count_nonzero(decidable & (rules["exact"] != rules["mikktspace"])))
    if not clockwise:
        followed = "either"
        chosen = matches["exact"]
    else:
        followed = "mikktspace" if per_rule["mikktspace"] > per_rule["exact"] else "exact"
        chosen = matches[followed]
    mismatch = decidable & ~chosen
    agreement = per_rule["exact" if followed == "either" else followed]
    return followed, agreement, mismatch, n_decidable, per_rule, clockwise


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(v, v))


def _examples(mask: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(mask)[:EXAMPLES]]


def _pct(x: float) -> str:
    return f"{100 * x:.3g}%"


def _unit_checks(values, kind: str, component: str, rounding: float, t, where: dict, out: list[Finding], pointer: str | None):
    """Finite and unit length of (n, 3) vectors stored as ``component`` on a grid whose rounding
    moves a length by up to ``rounding`` (quantization_error); returns the finite mask."""
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        bad = ~finite
        out.append(
            finding(
                f"{kind}_NOT_FINITE",
                f"{int(bad.sum())} of {len(values)} {kind} values are NaN or infinite",
                vertices=_examples(bad),
                pointer=pointer,
                **where,
            )
        )
    length = _norm(np.where(finite[:, None], values, 0.0))
    deviation = np.where(finite, np.abs(length - 1.0), 0.0)
    error_limit = max(t.vector_unit_error, rounding)
    warn_limit = error_limit if component == "BYTE" else max(t.vector_unit_tolerance, rounding)
    errors = deviation > error_limit
    if errors.any():
        zero = int(np.count_nonzero(finite & (length == 0.0)))
        out.append(
            finding(
                f"{kind}_NOT_UNIT",
                f"{int(errors.sum())} of {len(values)} {kind} vectors are off unit length by more than {error_limit} "
                f"(worst |v| = {length[np.argmax(deviation)]:.4g}{f'; {zero} zero vectors' if zero else ''})",
                vertices=_examples(errors),
                pointer=pointer,
                **where,
            )
        )
    warns = (deviation > warn_limit) & ~errors
    if warns.any():
        out.append(
            finding(
                f"{kind}_UNIT_IMPRECISE",
                f"{int(warns.sum())} of {len(values)} {kind} vectors are off unit length by more than {warn_limit:g} "
                f"(worst {deviation[warns].max():.3g}); renormalize in float64 before writing",
                vertices=_examples(warns),
                pointer=pointer,
                **where,
            )
        )
    return finite


class _Report:
    """Findings of one primitive, each located at the primitive (and its TANGENT accessor)."""

    def __init__(self, primitive: Primitive, pointer: str | None):
        self.findings: list[Finding] = []
        self.where = {"primitive": primitive.name}
        self.tangent_pointer = f"{pointer}/attributes/TANGENT" if pointer else None
        self.normal_pointer = f"{pointer}/attributes/NORMAL" if pointer else None

    def add(self, code: str, message: str, at_tangent: bool = True, **location) -> None:
        if at_tangent:
            location["pointer"] = self.tangent_pointer
        self.findings.append(finding(code, message, **location, **self.where))


def check_tangent_data(
    primitive: Primitive,
    options,
    *,
    tangent_component: str = "FLOAT",
    normal_component: str = "FLOAT",
    pointer: str | None = None,
) -> tuple[list[Finding], dict]:
    """Every tangent-data check on one primitive with TANGENT (and NORMAL, UVs of its normal map).

    tangent_component / normal_component : the accessors' component types ("FLOAT", "SHORT", "BYTE")
    pointer : JSON pointer of the primitive in its glTF, e.g. "/meshes/0/primitives/0"

    Steps: 1. finite, unit length and w of TANGENT; 2. NORMAL's own checks (or the finding that
    there is none); 3. T perpendicular to N; 4. one w per triangle; 5. w against the UV
    handedness (the w rule, degenerate UV triangles); 6. agreement with freshly computed tangents.
    """
    t = options.thresholds
    report = _Report(primitive, pointer)
    stats: dict = {"tangents": True}
    xyz = primitive.tangents[:, :3]
    referenced = np.zeros(len(xyz), dtype=bool)
    referenced[primitive.faces.ravel()] = True

    t_rounding = quantization_error(xyz, tangent_component)
    t_finite = _check_tangent_values(report, primitive, tangent_component, t_rounding, t)
    if primitive.normals is None:
        report.add(
            "TANGENT_WITHOUT_NORMAL", "TANGENT without NORMAL: glTF renderers must use flat normals and ignore these tangents"
        )
        return report.findings, stats
    n_rounding = quantization_error(primitive.normals, normal_component)
    n_finite = _unit_checks(
        primitive.normals, "NORMAL", normal_component, n_rounding, t, report.where, report.findings, report.normal_pointer
    )
    n_length = _norm(np.where(n_finite[:, None], primitive.normals, 0.0))
    unit_normals = np.where((n_length > 0)[:, None], primitive.normals / np.where(n_length > 0, n_length, 1.0)[:, None], 0.0)
    # Rounding both vectors to their grids moves T . N by up to the sum of their errors; BYTE data
    # keeps its rule of twice the 8-bit bound.
    byte = 2 * BYTE_UNIT_ERROR if "BYTE" in (tangent_component, normal_component) else 0.0
    limit = max(t.orthogonal_tolerance, byte, t_rounding + n_rounding)
    _check_orthogonal(report, stats, xyz, t_finite, n_finite, n_length, unit_normals, referenced, limit)
    varies = _check_one_sign_per_triangle(report, stats, primitive)
    if primitive.uvs is None:
        return report.findings, stats
    _check_sign_rule(report, stats, primitive, n_finite, unit_normals, varies, t)
    _check_method_agreement(report, stats, primitive, options, t_finite, n_length, unit_normals, referenced)
    return report.findings, stats


def _check_tangent_values(report: _Report, primitive: Primitive, component: str, rounding: float, t) -> np.ndarray:
    """Step 1: TANGENT xyz finite and unit, w exactly +1 or -1; returns the finite vertices."""
    xyz, w = primitive.tangents[:, :3], primitive.tangents[:, 3]
    t_finite = _unit_checks(xyz, "TANGENT", component, rounding, t, report.where, report.findings, report.tangent_pointer)
    t_finite &= np.isfinite(w)
    sign_ok = (w == 1.0) | (w == -1.0)
    if not sign_ok.all():
        bad = ~sign_ok
        values = np.unique(w[bad & np.isfinite(w)])[:5]
        report.add(
            "TANGENT_INVALID_SIGN",
            f"{int(bad.sum())} of {len(w)} TANGENT w values are not exactly +1 or -1 "
            f"(e.g. {', '.join(f'{v:.6g}' for v in values) or 'NaN'}); store sign(w)",
            vertices=_examples(bad),
        )
    return t_finite


def _check_orthogonal(report: _Report, stats, xyz, t_finite, n_finite, n_length, unit_normals, referenced, limit) -> None:
    """Step 3: T . N with both normalized, so the cosine of their angle, not a length effect;
    TANGENT_NOT_ORTHOGONAL above ``limit``."""
    t_length = _norm(np.where(t_finite[:, None], xyz, 0.0))
    usable = t_finite & n_finite & (t_length > 0) & (n_length > 0) & referenced
    cosine = np.zeros(len(xyz))
    cosine[usable] = _dot(xyz[usable], unit_normals[usable]) / t_length[usable]
    skew = np.abs(cosine) > limit
    stats["max_abs_tangent_dot_normal"] = float(np.abs(cosine).max()) if len(cosine) else 0.0
    if skew.any():
        report.add(
            "TANGENT_NOT_ORTHOGONAL",
            f"{int(skew.sum())} of {int(usable.sum())} tangents are not perpendicular to their normal "
            f"(|T.N| up to {np.abs(cosine).max():.3g}, limit {limit:g}); Gram-Schmidt them against N",
            vertices=_examples(skew),
        )


def _check_one_sign_per_triangle(report: _Report, stats, primitive: Primitive) -> np.ndarray:
    """Step 4: the corners of a triangle share one w; returns the triangles where they do not."""
    faces = primitive.faces
    corner_w = primitive.tangents[:, 3][faces]
    varies = ~((corner_w == corner_w[:, :1]).all(axis=1))
    stats["triangles"] = int(len(faces))
    if varies.any():
        report.add(
            "TANGENT_SIGN_VARIES_IN_TRIANGLE",
            f"{int(varies.sum())} of {len(faces)} triangles have corners with different w: "
            "the tangent space is undefined there; split their vertices",
            triangles=_examples(varies),
        )
    return varies


def _check_sign_rule(report: _Report, stats, primitive: Primitive, n_finite, unit_normals, varies, t) -> None:
    """Step 5: w against the UV handedness under the rule the data follows best (docs/validate.md,
    "The tangent w rule"), and the triangles with zero UV area."""
    faces = primitive.faces
    corner_w = primitive.tangents[:, 3][faces]
    frames = triangle_frames(primitive.positions, primitive.uvs, np.where(n_finite[:, None], unit_normals, 0.0), faces, "exact")
    decidable = ~frames.degenerate & ~varies & np.isfinite(corner_w).all(axis=1)
    triangle_w = np.sign(corner_w[:, 0])
    rules = sign_rules(primitive.uvs, faces, frames.handedness)
    followed, agreement, mismatch, n_decidable, per_rule, clockwise = _followed_rule(triangle_w, rules, decidable)
    stats["sign_rule"] = followed
    stats["sign_agreement"] = round(agreement, 6)
    stats["sign_agreement_exact"] = round(per_rule["exact"], 6)
    stats["sign_agreement_mikktspace"] = round(per_rule["mikktspace"], 6)
    stats["clockwise_triangles"] = clockwise
    stats["degenerate_uv_triangles"] = int(np.count_nonzero(frames.uv_degenerate))
    if n_decidable and agreement < t.sign_min_agreement:
        if followed == "either":
            rule = f"the {RULE_NAMES['exact']} (no triangle here winds clockwise about its normal, so MikkTSpace's rule gives the same w)"
        else:
            other = _other(followed)
            rule = f"the w rule the data follows best, the {RULE_NAMES[followed]} (the {RULE_NAMES[other]} fits {_pct(per_rule[other])})"
        report.add(
            "TANGENT_SIGN_MISMATCH",
            f"w disagrees with the UV handedness on {int(mismatch.sum())} of {n_decidable} triangles "
            f"({_pct(1 - agreement)}; need {_pct(t.sign_min_agreement)} to agree) under {rule}: "
            "the tangents were made for v-up UVs or their sign was dropped; negate w or re-bake",
            triangles=_examples(mismatch),
        )
    elif followed != "either":
        other = _other(followed)
        report.add(
            "TANGENT_SIGN_RULE",
            f"w follows the {RULE_NAMES[followed]} ({_pct(agreement)} of {n_decidable} triangles agree); "
            f"on the {clockwise} triangles wound clockwise about their normals it differs from the {RULE_NAMES[other]} "
            f"({_pct(per_rule[other])} agree)",
        )
    if frames.uv_degenerate.any():
        report.add(
            "UV_DEGENERATE_TRIANGLES",
            f"{int(frames.uv_degenerate.sum())} of {len(faces)} triangles have zero UV area (no tangent direction of their own)",
            at_tangent=False,
            triangles=_examples(frames.uv_degenerate),
        )


def _check_method_agreement(
    report: _Report, stats, primitive: Primitive, options, t_finite, n_length, unit_normals, referenced
) -> None:
    """Step 6: the angle of every supplied tangent to freshly computed ones, per method."""
    t = options.thresholds
    xyz = primitive.tangents[:, :3]
    stats["agreement"] = {}
    base = primitive.with_(
        normals=np.where((n_length > 0)[:, None], unit_normals, np.array([0.0, 0.0, 1.0])),
        tangents=None,
        source_vertex=np.arange(primitive.vertex_count, dtype=np.int64),
    )
    for method in options.compare:
        fresh = bake_tangents(base, TangentOptions(method=method))
        # Angle of every fresh copy to the supplied tangent of its source vertex; keep the closest.
        source = fresh.source_vertex
        a = fresh.tangents[:, :3]
        b = np.where(t_finite[:, None], xyz, 0.0)[source]
        bl = _norm(b)
        cos = _dot(a, b) / np.where(bl > 0, bl, 1.0)
        sin = _norm(_cross(a, b)) / np.where(bl > 0, bl, 1.0)
        angle = fpmath.degrees(fpmath.atan2(sin, cos))
        angle = np.where(bl > 0, angle, 180.0)
        best = np.full(primitive.vertex_count, np.inf)
        np.minimum.at(best, source, angle)
        compared = referenced & np.isfinite(best)
        count = int(compared.sum())
        if not count:
            continue
        over1 = float(np.count_nonzero(best[compared] > 1.0)) / count
        over10 = float(np.count_nonzero(best[compared] > t.agreement_degrees)) / count
        median = float(np.median(best[compared]))
        stats["agreement"][method] = {
            "vertices": count,
            "over_1_degree": round(over1, 6),
            f"over_{t.agreement_degrees:g}_degrees": round(over10, 6),
            "median_degrees": round(median, 4),
        }
        text = (
            f"vs freshly computed '{method}' tangents: {_pct(over1)} of {count} vertices differ by more than 1 deg, "
            f"{_pct(over10)} by more than {t.agreement_degrees:g} deg (median {median:.2f} deg)"
        )
        if over10 > t.agreement_max_fraction:
            worst = compared & (best > t.agreement_degrees)
            report.add(
                "TANGENT_METHOD_DISAGREES",
                f"{text}; limit {_pct(t.agreement_max_fraction)}: a baker using '{method}' tangents will not match these",
                vertices=_examples(worst),
            )
        else:
            report.add("TANGENT_METHOD_AGREES", text)


__all__ = ["check_tangent_data"]
