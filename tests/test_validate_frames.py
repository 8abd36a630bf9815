"""Tangent-data checks: each mutation of good tangents gives exactly its code and severity."""

from __future__ import annotations

import numpy as np
import pytest

from tangentbake.bake.options import METHODS, TangentOptions
from tangentbake.bench import generate
from tangentbake.tangents import bake_tangents
from tangentbake.validate import ValidateOptions, check_tangent_data, frames
from tangentbake.validate.options import COMPARE_METHODS


def codes(findings, severity=None):
    return sorted(f.code for f in findings if severity is None or f.severity == severity)


@pytest.fixture(scope="module")
def torus():
    primitive, _ = generate.torus(24, 12)
    return bake_tangents(primitive, TangentOptions())


def with_tangents(primitive, tangents):
    return primitive.with_(tangents=tangents)


def test_compare_methods_come_from_the_tangent_stage():
    # by default, what glTF asks a client to compute where tangents are absent (README, the default method)
    assert COMPARE_METHODS == ("mikktspace",) and set(COMPARE_METHODS) <= set(METHODS)


def test_good_tangents_have_no_problems(torus):
    findings, stats = check_tangent_data(torus, ValidateOptions(compare=("exact", "mikktspace")))
    assert codes(findings) == ["TANGENT_METHOD_AGREES"] * 2
    assert stats["sign_agreement"] == 1.0
    assert stats["agreement"]["exact"]["over_1_degree"] == 0.0


def test_negated_w_is_a_sign_mismatch(torus):
    t = torus.tangents.copy()
    t[:, 3] *= -1
    findings, stats = check_tangent_data(with_tangents(torus, t), ValidateOptions(compare=()))
    assert codes(findings) == ["TANGENT_SIGN_MISMATCH"]
    assert findings[0].severity == "error" and stats["sign_agreement"] == 0.0
    assert "100%" in findings[0].message


def test_invalid_sign_and_varying_sign(torus):
    t = torus.tangents.copy()
    t[0, 3] = 0.999
    findings, _ = check_tangent_data(with_tangents(torus, t), ValidateOptions(compare=()))
    assert codes(findings) == ["TANGENT_INVALID_SIGN", "TANGENT_SIGN_VARIES_IN_TRIANGLE"]
    assert findings[0].location["vertices"] == [0]
    t = torus.tangents.copy()
    t[torus.faces[5, 0], 3] *= -1
    findings, _ = check_tangent_data(with_tangents(torus, t), ValidateOptions(compare=()))
    assert "TANGENT_SIGN_VARIES_IN_TRIANGLE" in codes(findings, "error")


@pytest.mark.parametrize(
    "scale, expected",
    [
        (1.0 + 5e-5, []),
        (1.0 + 5e-4, ["TANGENT_UNIT_IMPRECISE"]),
        (1.01, ["TANGENT_NOT_UNIT"]),
        (0.0, ["TANGENT_NOT_UNIT"]),
    ],
)
def test_unit_length_levels(torus, scale, expected):
    t = torus.tangents.copy()
    t[7, :3] *= scale
    findings, _ = check_tangent_data(with_tangents(torus, t), ValidateOptions(compare=()))
    assert [c for c in codes(findings) if c.startswith("TANGENT_") and "UNIT" in c] == expected
    if scale == 0.0:
        assert "1 zero vectors" in findings[0].message


def test_byte_quantized_tangents_get_their_own_tolerance(torus):
    quantized = np.round(torus.tangents * 127) / 127
    findings, _ = check_tangent_data(with_tangents(torus, quantized), ValidateOptions(compare=()), tangent_component="BYTE")
    assert codes(findings) == []
    findings, _ = check_tangent_data(with_tangents(torus, quantized), ValidateOptions(compare=()))
    assert "TANGENT_UNIT_IMPRECISE" in codes(findings)


def _short_grid(values: np.ndarray, bits: int) -> np.ndarray:
    """``values`` quantized to ``bits`` bits and stored as normalized SHORT, as glTF-Transform's
    quantize does (10 bits by default): the decoded q / 32767 of q = round(round(v s) 32767 / s)."""
    scale = 2 ** (bits - 1) - 1
    return np.round(np.round(values * scale) * 32767 / scale) / 32767


def test_short_data_on_a_coarser_grid_gets_that_grid_s_tolerance(torus):
    coarse = torus.tangents.copy()
    coarse[:, :3] = _short_grid(torus.tangents[:, :3], 10)
    primitive = with_tangents(torus, coarse)
    primitive = primitive.with_(normals=_short_grid(torus.normals, 10))
    options = ValidateOptions(compare=())
    # judged as float, the 10-bit rounding is off unit and off perpendicular ...
    as_float = codes(check_tangent_data(primitive, options)[0])
    assert {"TANGENT_UNIT_IMPRECISE", "NORMAL_UNIT_IMPRECISE", "TANGENT_NOT_ORTHOGONAL"} <= set(as_float)
    # ... but as SHORT data on that grid it is what the grid allows
    findings, _ = check_tangent_data(primitive, options, tangent_component="SHORT", normal_component="SHORT")
    assert codes(findings) == []
    # a real defect on full 16-bit data is still found
    fine = torus.tangents.copy()
    fine[:, :3] = _short_grid(torus.tangents[:, :3] * (1.0 + 5e-4), 16)
    findings, _ = check_tangent_data(with_tangents(torus, fine), options, tangent_component="SHORT")
    assert codes(findings) == ["TANGENT_UNIT_IMPRECISE"]
    # and no grid is taken coarser than 8 bits: 4-bit data is judged as BYTE data would be
    assert frames.quantization_error(_short_grid(torus.tangents[:, :3], 4), "SHORT") == frames.BYTE_UNIT_ERROR
    assert frames.quantization_error(_short_grid(torus.tangents[:, :3], 10), "SHORT") == pytest.approx(
        np.sqrt(3) / 2 / 511, rel=0.02
    )


def test_non_finite_and_non_orthogonal(torus):
    t = torus.tangents.copy()
    t[3, 0] = np.nan
    findings, _ = check_tangent_data(with_tangents(torus, t), ValidateOptions(compare=()))
    assert "TANGENT_NOT_FINITE" in codes(findings, "error")
    t = torus.tangents.copy()
    skewed = t[:, :3] + 0.05 * torus.normals
    t[:, :3] = skewed / np.linalg.norm(skewed, axis=1, keepdims=True)
    findings, _ = check_tangent_data(with_tangents(torus, t), ValidateOptions(compare=()))
    assert codes(findings) == ["TANGENT_NOT_ORTHOGONAL"]
    assert findings[0].severity == "warning"


def test_rotated_tangents_disagree_with_fresh_ones(torus):
    t = torus.tangents.copy()
    # Rotate every tangent 20 degrees about its normal: still unit, orthogonal, right sign.
    n = torus.normals
    b = np.cross(n, t[:, :3])
    angle = np.radians(20.0)
    t[:, :3] = np.cos(angle) * t[:, :3] + np.sin(angle) * b
    findings, stats = check_tangent_data(with_tangents(torus, t), ValidateOptions(compare=("exact",)))
    assert codes(findings) == ["TANGENT_METHOD_DISAGREES"]
    assert stats["agreement"]["exact"]["over_10_degrees"] == 1.0
    assert abs(stats["agreement"]["exact"]["median_degrees"] - 20.0) < 0.01


def test_tangents_without_normals(torus):
    findings, _ = check_tangent_data(torus.with_(normals=None), ValidateOptions())
    assert codes(findings) == ["TANGENT_WITHOUT_NORMAL"]


def test_normals_are_checked_too(torus):
    n = torus.normals.copy()
    n[2] *= 1.02
    findings, _ = check_tangent_data(torus.with_(normals=n), ValidateOptions(compare=()))
    assert "NORMAL_NOT_UNIT" in codes(findings, "error")


def test_mirrored_strip_split_vertices_are_matched_to_their_copy():
    primitive, truth = generate.mirrored_strip(4)
    # Supplied tangents as a tool that never splits would write them: the analytic frame with
    # its per-vertex w, on the unsplit layout.
    dpdu = truth["dpdu"] / np.linalg.norm(truth["dpdu"], axis=1, keepdims=True)
    supplied = primitive.with_(tangents=np.concatenate([dpdu, truth["w"][:, None]], axis=1))
    findings, stats = check_tangent_data(supplied, ValidateOptions(compare=("exact",)))
    assert "TANGENT_SIGN_MISMATCH" not in codes(findings)


@pytest.fixture(scope="module")
def partly_clockwise():
    """The torus with every 20th triangle wound the other way about its (unchanged) normals:
    29 of 576 triangles (5 %), where the glTF rule and MikkTSpace's rule give opposite w."""
    primitive, _ = generate.torus(24, 12)
    faces = primitive.faces.copy()
    flipped = np.arange(0, len(faces), 20)
    faces[flipped] = faces[flipped][:, [0, 2, 1]]
    return primitive.with_(faces=faces), flipped


@pytest.mark.parametrize("method, rule, other", [("exact", "exact", "mikktspace"), ("mikktspace", "mikktspace", "exact")])
def test_fresh_bake_passes_under_the_rule_it_follows(partly_clockwise, method, rule, other):
    # Regression: a fresh `bake --method mikktspace` failed TANGENT_SIGN_MISMATCH when more than
    # 1 % of its triangles wound clockwise about their normals (the check knew only the glTF rule).
    primitive, flipped = partly_clockwise
    baked = bake_tangents(primitive, TangentOptions(method=method))
    findings, stats = check_tangent_data(baked, ValidateOptions(compare=()))
    assert codes(findings) == ["TANGENT_SIGN_RULE"]
    assert findings[0].severity == "info" and f"{len(flipped)} triangles wound clockwise" in findings[0].message
    assert stats["sign_rule"] == rule and stats["clockwise_triangles"] == len(flipped)
    assert stats["sign_agreement"] == stats[f"sign_agreement_{rule}"] == 1.0
    assert stats[f"sign_agreement_{other}"] == round(1 - len(flipped) / len(primitive.faces), 6)


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
def test_negated_w_fails_under_both_rules(partly_clockwise, method):
    primitive, flipped = partly_clockwise
    baked = bake_tangents(primitive, TangentOptions(method=method))
    t = baked.tangents.copy()
    t[:, 3] *= -1
    findings, stats = check_tangent_data(with_tangents(baked, t), ValidateOptions(compare=()))
    assert codes(findings) == ["TANGENT_SIGN_MISMATCH"]
    # The negation agrees with the other rule exactly on the clockwise triangles: 5 %, far from 99 %.
    assert max(stats["sign_agreement_exact"], stats["sign_agreement_mikktspace"]) == round(len(flipped) / len(primitive.faces), 6)
    assert stats["sign_agreement"] < 0.99


def test_w_mixing_the_rules_is_judged_against_the_closer_one(partly_clockwise):
    # A file following neither rule consistently (exact on two thirds of the clockwise triangles,
    # MikkTSpace on a third of them) is not accepted triangle by triangle.
    primitive, flipped = partly_clockwise
    corners = primitive.faces.ravel()
    # Every triangle on its own three vertices, so w can change per triangle.
    unwelded = primitive.with_(
        positions=primitive.positions[corners],
        normals=primitive.normals[corners],
        uvs=primitive.uvs[corners],
        faces=np.arange(len(corners)).reshape(-1, 3),
    )
    baked = bake_tangents(unwelded, TangentOptions(method="exact"))
    t = baked.tangents.copy()
    t[baked.faces[flipped[:10]].ravel(), 3] *= -1
    findings, stats = check_tangent_data(with_tangents(baked, t), ValidateOptions(compare=()))
    assert codes(findings) == ["TANGENT_SIGN_MISMATCH"]
    assert stats["sign_rule"] == "exact" and stats["sign_agreement"] == round(1 - len(flipped[:10]) / len(primitive.faces), 6)
