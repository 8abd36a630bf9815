"""tangentbake.fpmath: accurate, special values as numpy's, the C twins bit-identical, and the
bits themselves independent of the CPU (a digest that numpy's dispatching kernels could not keep)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from tangentbake import fpmath
from tangentbake.tangents import native

RNG_SEED = 20261217


def _ulps(got, want):
    got, want = np.asarray(got), np.asarray(want)
    return float(np.max(np.abs(got - want) / np.spacing(np.maximum(np.abs(want), 1e-300))))


def _uniform(n, low, high, seed=RNG_SEED):
    # uniform() is integer arithmetic and one exact scaling: the same values on every machine
    return np.random.default_rng(seed).uniform(low, high, n)


def _atan2_inputs():
    scale = np.ldexp(1.0, np.round(_uniform(200_000, -60, 60, 1)).astype(int))
    return _uniform(200_000, -1, 1, 2) * scale, _uniform(200_000, -1, 1, 3) * scale[::-1]


def test_atan2_within_3_ulp_of_numpy():
    y, x = _atan2_inputs()
    assert _ulps(fpmath.atan2(y, x), np.arctan2(y, x)) <= 3
    assert _ulps(fpmath.atan2_numpy(y, x), np.arctan2(y, x)) <= 3


def test_inverse_cosine_and_sine_within_3_ulp():
    c = _uniform(200_000, -1, 1)
    assert _ulps(fpmath.acos(c), np.arccos(c)) <= 3
    assert _ulps(fpmath.asin(c), np.arcsin(c)) <= 3
    near_one = 1.0 - np.ldexp(1.0, -np.round(_uniform(10_000, 1, 52)).astype(int))
    assert _ulps(fpmath.acos(near_one), np.arccos(near_one)) <= 3


@pytest.mark.parametrize(
    "name, low, high, limit",
    [
        ("sin", -1000, 1000, 2),
        ("cos", -1000, 1000, 2),
        ("exp", -700, 700, 2),
    ],
)
def test_periodic_and_exponential_within_2_ulp(name, low, high, limit):
    x = _uniform(200_000, low, high)
    assert _ulps(getattr(fpmath, name)(x), getattr(np, name)(x)) <= limit


def test_log_and_power():
    x = np.ldexp(_uniform(200_000, 0.5, 1.0), np.round(_uniform(200_000, -1000, 1000)).astype(int))
    assert _ulps(fpmath.log(x), np.log(x)) <= 2
    c = _uniform(200_000, 0.0, 1.0)
    # exp(e * log(c)) carries log's relative error times |e log c|: tens of ulps near 0
    assert _ulps(fpmath.power(c, 1 / 2.4), np.power(c, 1 / 2.4)) <= 16
    assert _ulps(fpmath.power(c, 2.4), np.power(c, 2.4)) <= 64


SPECIAL = [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324, 1e308]


def test_special_values_as_numpy():
    y, x = np.meshgrid(SPECIAL, SPECIAL)
    for atan2 in (fpmath.atan2, fpmath.atan2_numpy):
        np.testing.assert_array_equal(atan2(y, x), np.arctan2(y, x))
        np.testing.assert_array_equal(np.signbit(atan2(y, x)), np.signbit(np.arctan2(y, x)))
    c = np.array([-1.0, 1.0, 0.0, np.nan, 2.0])
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(fpmath.acos(c), np.arccos(c))
    np.testing.assert_array_equal(fpmath.exp([0.0, 800.0, -800.0, np.nan, -np.inf]), [1.0, np.inf, 0.0, np.nan, 0.0])
    np.testing.assert_array_equal(fpmath.log([0.0, 1.0, -1.0, np.inf, np.nan]), [-np.inf, 0.0, np.nan, np.inf, np.nan])
    np.testing.assert_array_equal(fpmath.cos([np.inf, np.nan, 0.0]), [np.nan, np.nan, 1.0])
    assert float(fpmath.power(0.0, 2.4)) == 0.0 and np.isnan(fpmath.power(-1.0, 2.4))
    assert float(fpmath.atan2(1.0, 1.0)) == float(np.arctan2(1.0, 1.0))  # scalars work too


@pytest.mark.skipif(native._native is None, reason="the C extension is not built here")
def test_c_twins_give_the_same_bits():
    y, x = _atan2_inputs()
    y = np.concatenate([y, np.repeat(SPECIAL, len(SPECIAL))])
    x = np.concatenate([x, np.tile(SPECIAL, len(SPECIAL))])
    assert fpmath.atan2.compiled(y, x).tobytes() == fpmath.atan2_numpy(y, x).tobytes()
    c = np.concatenate([_uniform(100_000, -1, 1), [-1.0, 1.0, 0.0, -0.0, np.nan]])
    assert fpmath.acos.compiled(c).tobytes() == fpmath.acos_numpy(c).tobytes()


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def test_bits_do_not_depend_on_the_machine():
    """Basic IEEE operations only: these digests hold on every CPU and SIMD level (the suite runs
    again with numpy's AVX2/AVX-512 kernels off). numpy's own arctan2 would not keep them."""
    y, x = _atan2_inputs()
    c = _uniform(50_000, -1, 1)
    t = _uniform(50_000, -10, 10)
    p = _uniform(50_000, 0, 1)
    assert _digest(y, x, c, t, p) == INPUT_DIGEST  # the inputs themselves are exact
    got = _digest(
        fpmath.atan2(y, x),
        fpmath.acos(c),
        fpmath.asin(c),
        fpmath.sin(t),
        fpmath.cos(t),
        fpmath.exp(t),
        fpmath.log(p),
        fpmath.power(p, 1 / 2.4),
    )
    assert got == OUTPUT_DIGEST


INPUT_DIGEST = "bdfe2ebbb3b7d81ba5bb81ba0d901e5c934ca781741499a832778773ac30878d"
OUTPUT_DIGEST = "7047c7c27a25537e6c9f9534ea224e2bb68c3970d7e5baabd1024f3ba62682f2"
