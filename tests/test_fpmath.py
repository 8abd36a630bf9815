"""tangentbake.fpmath: within its documented bounds of the correctly rounded result, special values
as numpy's, the C twins bit-identical, and the bits themselves independent of the CPU (a digest
that numpy's dispatching kernels could not keep).

The accuracy tests compare against mpmath at 160 bits, rounded once to the nearest double, on a
fixed set of points (no random seed): uniform and logarithmic spreads whose significands come
from an integer Weyl sequence, the points around every switch of a reduction, and the edge cases
(signed zeros, subnormals, 1 - 2**-k, the ends of each domain). ``python tests/test_fpmath.py``
prints the table docs/reproducibility.md records.
"""

from __future__ import annotations

import functools
import hashlib
from fractions import Fraction

import mpmath
import numpy as np
import pytest

from tangentbake import fpmath

RNG_SEED = 20261217

# ----------------------------------------------------------------------------- the fixed points

_WEYL = (0x9E3779B97F4A7C15, 0xD1B54A32D192ED03, 0xABC98388FB8FAC03, 0xE7037ED1A0B428DB, 0xC13FA9A902A6328F)


def _fractions(n: int, stream: int) -> np.ndarray:
    """n values in [0, 1) with full 53-bit significands: i * (an odd 64-bit constant) mod 2**64 for
    i = 1..n, top 53 bits. Integer arithmetic: the same points everywhere, no seed."""
    i = np.arange(1, n + 1, dtype=np.uint64)
    return ((i * np.uint64(_WEYL[stream])) >> np.uint64(11)).astype(np.float64) * 2.0**-53


def _spread(n: int, low: float, high: float, stream: int = 0) -> np.ndarray:
    return low + (high - low) * _fractions(n, stream)


def _log_spread(n: int, low_exponent: int, high_exponent: int, stream: int = 0) -> np.ndarray:
    """Magnitudes 2**e * (1 + f) for e spread over [low_exponent, high_exponent], signs alternating;
    below 2**-1022 they are subnormal (ldexp rounds them)."""
    e = low_exponent + np.floor((high_exponent - low_exponent + 1) * _fractions(n, stream + 1)).astype(np.int64)
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    return sign * np.ldexp(1.0 + _fractions(n, stream), e)


def _around(points, width: float, n: int = 400) -> np.ndarray:
    """n points within +-width of each point, and the point's two neighbours."""
    points = np.asarray(points, dtype=np.float64)
    near = points[:, None] + width * (2.0 * _fractions(n, 2)[None, :] - 1.0)
    return np.concatenate([near.ravel(), points, np.nextafter(points, -np.inf), np.nextafter(points, np.inf)])


SUBNORMAL = [5e-324, 1e-320, 2.225073858507201e-308]  # the smallest, one inside, the largest
SMALLEST_NORMAL = 2.2250738585072014e-308
ASIN_WORST_BEFORE = 0.12410325907598119  # 3.75 ulp from asin before its rewrite (docs/reproducibility.md)


def _unit_interval() -> np.ndarray:
    """[-1, 1]: uniform, logarithmic down to the smallest subnormal, 1 - 2**-k (1 - (1 + f) 2**-k),
    the points where the atan2 reduction under acos and asin switches (t = s/c at 1/8, 3/8, 5/8,
    7/8, 1, and |s| = 1/2 where asin switches), and the edges."""
    ratios = np.array([0.125, 0.375, 0.625, 0.875, 1.0])
    switch = np.concatenate([ratios / np.sqrt(1.0 + ratios * ratios), 1.0 / np.sqrt(1.0 + ratios * ratios), [0.5]])
    k = np.floor(1.0 + 53.0 * _fractions(2000, 3))
    near_one = 1.0 - np.ldexp(1.0 + _fractions(2000, 4), -k.astype(np.int64)) * 0.5
    edges = np.array([0.0, 1.0, *SUBNORMAL, SMALLEST_NORMAL, 1e-300, 2**-27, 2**-26, ASIN_WORST_BEFORE])
    edges = np.concatenate([edges, 1.0 - np.ldexp(1.0, -np.arange(1, 54)), [np.nextafter(0.5, 0.0)]])
    positive = np.concatenate([near_one, _around(switch, 1e-3), edges])
    return np.concatenate([_spread(8000, -1.0, 1.0), _log_spread(3000, -1074, -1), positive, -positive])


def _atan2_plane():
    """(y, x) over the whole plane: ratios 2**-60..2**60 at scales 2**-900..2**900 in all four
    quadrants, uniform in the square, the reduction's switches (y/x at 1/8, 3/8, 5/8, 7/8, 1, both
    ways round), and pairs of extremes (subnormal, largest, 1)."""
    n = 8000
    ratio = np.abs(_log_spread(n, -60, 60, 0))
    scale = np.abs(_log_spread(n, -900, 900, 2))
    quadrant = np.arange(n) % 4
    y = np.where(quadrant < 2, 1.0, -1.0) * ratio * scale
    x = np.where(quadrant % 2 == 0, 1.0, -1.0) * scale
    square_y, square_x = _spread(4000, -1.0, 1.0, 1), _spread(4000, -1.0, 1.0, 3)
    # just above 1/8, atan(1/4) + atan(u) cancels most (atan2's 3 ulp are there)
    t = np.concatenate([_around([0.125, 0.375, 0.625, 0.875, 1.0], 1e-3, 200), _spread(20000, 0.125, 0.1275, 4)])
    ends = np.array([*SUBNORMAL, SMALLEST_NORMAL, 1e-300, 1.0, 1e300, 1.7976931348623157e308])
    ends = np.concatenate([ends, -ends])
    end_y, end_x = np.meshgrid(ends, ends)
    return (
        np.concatenate([y, square_y, t, np.ones_like(t), -t, end_y.ravel()]),
        np.concatenate([x, square_x, np.ones_like(t), t, np.ones_like(t), end_x.ravel()]),
    )


QUARTER_PI = 0.7853981633974483
SIN_COS_RANGE = 2.0**21 * fpmath.HALF_PI  # the documented domain: |x| < 3.29e6


def _angles(high: float) -> np.ndarray:
    return np.concatenate([_spread(5000, -high, high), _log_spread(2000, -1074, int(np.floor(np.log2(high))))])


def _near_multiples_of_half_pi(k: np.ndarray) -> np.ndarray:
    """The doubles nearest k pi / 2 and their neighbours: where sin or cos is nearly zero."""
    x = np.array([_to_double(mpmath.mpf(int(i)) * mpmath.pi / 2) for i in k])
    return np.concatenate([x, np.nextafter(x, 0.0), np.nextafter(x, np.inf), -x])


# ------------------------------------------------------------------------------ the references

mpmath.mp.prec = 160

_MP = {
    "atan2": mpmath.atan2,
    "acos": mpmath.acos,
    "asin": mpmath.asin,
    "sin": mpmath.sin,
    "cos": mpmath.cos,
    "exp": mpmath.exp,
    "log": mpmath.log,
    "power": mpmath.power,
}


def _to_double(v) -> float:
    """An mpf rounded once to the nearest double (ties to even, subnormals included): exactly, as a
    fraction (mpmath's own float() rounds twice below the normal range)."""
    if not mpmath.isfinite(v):
        return float(v)
    sign, man, exponent, _ = v._mpf_
    q = Fraction(int(man)) * Fraction(2) ** int(exponent)
    return -float(q) if sign else float(q)


def _exact(name: str, *args) -> list:
    with mpmath.workprec(160):
        return [_MP[name](*(mpmath.mpf(float(a)) for a in point)) for point in zip(*args)]


def _ordinal(x) -> np.ndarray:
    """Doubles as integers in their order (the distance between two is the number of doubles
    between them; -0 and +0 are the same point)."""
    bits = np.asarray(x, dtype=np.float64).view(np.int64)
    return np.where(bits < 0, np.int64(-(2**63)) - bits, bits)


def _ulps(got, want) -> np.ndarray:
    return np.abs(_ordinal(got) - _ordinal(want))


@functools.cache
def _case(name: str, domain: str):
    """(arguments, the exact values, the correctly rounded doubles) of one sampled domain."""
    args = CASES[name, domain][1]()
    args = tuple(np.asarray(a, dtype=np.float64) for a in args)
    exact = _exact(name, *args)
    return args, exact, np.array([_to_double(v) for v in exact])


def _error_in_ulps(got, exact) -> float:
    """max |got - exact| in units in the last place of the exact value (the fractional measure)."""
    worst = 0.0
    for g, v in zip(got, exact):
        if v == 0:
            if g != 0:
                return np.inf
            continue
        ulp = mpmath.ldexp(1, max(int(mpmath.frexp(v)[1]) - 53, -1074))
        worst = max(worst, float(abs(mpmath.mpf(float(g)) - v) / ulp))
    return worst


def _power_points():
    """Bases over (0, 1] (where the project's sRGB curves and specular powers take them) and
    10**-60..10**60, each with the exponents 1/2.4, 2.4 and 32; base 10 with exponents over
    [-16, 16] (the benchmark's decades). Only where the result is in the normal range."""
    base = np.concatenate([_spread(3000, 0.0, 1.0), np.abs(_log_spread(2000, -200, 200)), [1.0, 0.5, 0.0031308, 0.04045]])
    b = np.concatenate([np.tile(base, 3), np.full(3000, 10.0)])
    e = np.concatenate([np.repeat([1 / 2.4, 2.4, 32.0], len(base)), _spread(3000, -16.0, 16.0)])
    y = np.abs(e * fpmath.log(np.where(b > 0.0, b, 1.0)))
    keep = (b > 0.0) & (y < 705.0)
    return b[keep], e[keep]


def _power_bound(b, e) -> np.ndarray:
    """exp(e log b) carries log's error times |e log b|: 1 + 3 |e ln b| ulps."""
    return 1.0 + 3.0 * np.abs(e * np.array([float(mpmath.log(v)) for v in b]))


# (function, domain) -> (the domain as the docs write it, the points, the documented bound in ulps of
# the correctly rounded result: a number, or a function of the arguments, the bound at each point).
# The bounds are the ones docs/reproducibility.md and the docstrings state.
CASES = {
    ("atan2", "plane"): ("all (y, x)", _atan2_plane, 3),
    ("acos", "[-1, 1]"): ("[-1, 1]", lambda: (_unit_interval(),), 3),
    ("asin", "[-1, 1]"): ("[-1, 1]", lambda: (_unit_interval(),), 1),
    ("sin", "pi/4"): ("[-pi/4, pi/4]", lambda: (_angles(QUARTER_PI),), 1),
    ("cos", "pi/4"): ("[-pi/4, pi/4]", lambda: (_angles(QUARTER_PI),), 1),
    ("sin", "1e6"): ("[-1e6, 1e6], spread points", lambda: (np.concatenate([_angles(1e6), _angles(100.0)]),), 1),
    ("cos", "1e6"): ("[-1e6, 1e6], spread points", lambda: (np.concatenate([_angles(1e6), _angles(100.0)]),), 1),
    ("exp", "normal"): (
        "[-708, 709.78]",
        lambda: (np.concatenate([_spread(6000, -708.0, 709.78), _log_spread(3000, -1074, 9), [-708.0, 709.78, 0.0]]),),
        1,
    ),
    ("log", "positive"): (
        "(0, max], subnormals too",
        lambda: (
            np.abs(
                np.concatenate(
                    [_log_spread(6000, -1074, 1023), _spread(3000, 0.5, 2.0), 1.0 + _log_spread(2000, -52, -1), SUBNORMAL]
                )
            ),
        ),
        2,
    ),
    ("power", "normal"): ("b > 0, b**e in the normal range", _power_points, _power_bound),
}


def _bound(name, domain, args):
    bound = CASES[name, domain][2]
    return bound(*args) if callable(bound) else np.full(len(args[0]), float(bound))


@pytest.mark.parametrize("name, domain", list(CASES))
def test_within_the_documented_ulps_of_the_correctly_rounded_result(name, domain):
    args, _, want = _case(name, domain)
    got = getattr(fpmath, name)(*args)
    ulps = _ulps(got, want)
    over = ulps - _bound(name, domain, args)
    worst = int(np.argmax(over))
    assert over.max() <= 0, (name, domain, [float(a[worst]) for a in args], got[worst], want[worst])


def test_asin_at_the_point_that_was_3_75_ulp_off_is_correctly_rounded():
    want = _to_double(mpmath.asin(mpmath.mpf(ASIN_WORST_BEFORE)))
    assert float(fpmath.asin(ASIN_WORST_BEFORE)) == want
    assert float(fpmath.asin(-ASIN_WORST_BEFORE)) == -want


# sin and cos reduce x by k pi/2 with pi/2 in two doubles (fpmath.HALF_PI_HIGH + HALF_PI_LOW): the
# reduced argument carries an absolute error up to |k| (|pi/2 - HIGH - LOW| + half an ulp of
# k LOW), below 7e-27 |x| in all. Where sin x or cos x is far from zero that is under an ulp; near a
# zero (x close to a multiple of pi/2) it is what the result is off by.
SIN_COS_ABSOLUTE = 7e-27


@pytest.mark.parametrize("name", ["sin", "cos"])
def test_sin_cos_error_is_one_ulp_plus_the_reduction_error_up_to_the_end_of_the_range(name):
    near_zeros = _near_multiples_of_half_pi(np.unique(np.round(np.geomspace(1, 2**21 - 1, 400))))
    x = np.concatenate([_angles(SIN_COS_RANGE), near_zeros, _spread(2000, -SIN_COS_RANGE, SIN_COS_RANGE, 4)])
    x = x[np.abs(x) < SIN_COS_RANGE]
    exact = _exact(name, x)
    got = getattr(fpmath, name)(x)
    for g, v, a in zip(got, exact, x):
        ulp = mpmath.ldexp(1, max(int(mpmath.frexp(v)[1]) - 53, -1074))
        assert abs(mpmath.mpf(float(g)) - v) <= 1.5 * ulp + SIN_COS_ABSOLUTE * abs(a), (name, a)


def test_sin_near_pi_shows_the_reduction_error():
    """The bound in ulps does not hold near a zero: sin(double nearest pi) is 1.2246467991473532e-16,
    fpmath's is off by about 3e-27 absolute, some 285,000 of its ulps (docs/reproducibility.md)."""
    x = np.array([np.pi])
    exact = mpmath.sin(mpmath.mpf(np.pi))
    off = abs(mpmath.mpf(float(fpmath.sin(x)[0])) - exact)
    assert 1e-27 < off < SIN_COS_ABSOLUTE * np.pi
    assert 200_000 < _ulps(fpmath.sin(x), [_to_double(exact)])[0] < 400_000


SPECIAL = [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324, 1e308]


def test_special_values_as_numpy():
    y, x = np.meshgrid(SPECIAL, SPECIAL)
    for atan2 in (fpmath.atan2, fpmath.atan2_numpy):
        np.testing.assert_array_equal(atan2(y, x), np.arctan2(y, x))
        number = ~np.isnan(np.arctan2(y, x))  # the signs of the zeros and infinities; not a NaN's
        np.testing.assert_array_equal(np.signbit(atan2(y, x))[number], np.signbit(np.arctan2(y, x))[number])
    c = np.array([-1.0, 1.0, 0.0, -0.0, np.nan, 2.0, -2.0, np.inf, -np.inf, 5e-324])
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(fpmath.acos(c), np.arccos(c))
        np.testing.assert_array_equal(fpmath.asin(c), np.arcsin(c))
        # the sign of zero as numpy keeps it; a NaN's sign bit is not (numpy's arcsin gives -NaN
        # or +NaN outside [-1, 1] depending on the CPU's kernel), so it is left out
        number = ~np.isnan(np.arcsin(c))
        assert number.sum() == 5  # -1, 1, 0, -0 and 5e-324; 2, -2, inf, -inf and nan are NaN
        np.testing.assert_array_equal(np.signbit(fpmath.asin(c))[number], np.signbit(np.arcsin(c))[number])
    np.testing.assert_array_equal(fpmath.exp([0.0, 800.0, -800.0, np.nan, -np.inf]), [1.0, np.inf, 0.0, np.nan, 0.0])
    np.testing.assert_array_equal(fpmath.log([0.0, 1.0, -1.0, np.inf, np.nan]), [-np.inf, 0.0, np.nan, np.inf, np.nan])
    np.testing.assert_array_equal(fpmath.cos([np.inf, np.nan, 0.0]), [np.nan, np.nan, 1.0])
    assert float(fpmath.power(0.0, 2.4)) == 0.0 and np.isnan(fpmath.power(-1.0, 2.4))
    assert float(fpmath.atan2(1.0, 1.0)) == float(np.arctan2(1.0, 1.0))  # scalars work too
    assert float(fpmath.asin(1.0)) == fpmath.HALF_PI and float(fpmath.asin(0.5)) == float(np.arcsin(0.5))


# ------------------------------------------------------------------- C twins and machine-independence


def _uniform(n, low, high, seed=RNG_SEED):
    # uniform() is integer arithmetic and one exact scaling: the same values on every machine
    return np.random.default_rng(seed).uniform(low, high, n)


def _atan2_inputs():
    scale = np.ldexp(1.0, np.round(_uniform(200_000, -60, 60, 1)).astype(int))
    return _uniform(200_000, -1, 1, 2) * scale, _uniform(200_000, -1, 1, 3) * scale[::-1]


@pytest.mark.native  # the compiled twins (CI's pass without the extension deselects it)
def test_c_twins_give_the_same_bits():
    y, x = _atan2_inputs()
    y = np.concatenate([y, np.repeat(SPECIAL, len(SPECIAL)), _atan2_plane()[0]])
    x = np.concatenate([x, np.tile(SPECIAL, len(SPECIAL)), _atan2_plane()[1]])
    assert fpmath.atan2.compiled(y, x).tobytes() == fpmath.atan2_numpy(y, x).tobytes()
    c = np.concatenate([_uniform(100_000, -1, 1), [-1.0, 1.0, 0.0, -0.0, np.nan], _unit_interval()])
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
OUTPUT_DIGEST = "2e5961762fd8a705b9d22cf96d60cbe856a2769ea6e2a1c741d0431cdd48ea9f"  # asin rewritten (1 ulp)


def _table() -> str:
    """The measured table of docs/reproducibility.md."""
    rows = ["| function | domain | points | bound (ulp) | measured max (ulp) | max error against the exact value (ulp) |"]
    rows.append("|---|---|---|---|---|---|")
    for (name, domain), (description, _, bound) in CASES.items():
        args, exact, want = _case(name, domain)
        got = getattr(fpmath, name)(*args)
        ulps = _ulps(got, want)
        shown, measured = str(bound), str(int(ulps.max()))
        if callable(bound):
            y = (_bound(name, domain, args) - 1.0) / 3.0  # abs(e ln b)
            slope = float(np.max((ulps - 1.0) / np.maximum(y, 1e-300)))
            shown, measured = "1 + 3 abs(e ln b)", f"{int(ulps.max())}; at most 1 + {slope:.2f} abs(e ln b)"
        rows.append(f"| {name} | {description} | {len(want)} | {shown} | {measured} | {_error_in_ulps(got, exact):.2f} |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(_table())


def test_the_asin_coefficients_are_the_exact_fractions_rounded_once():
    # fpmath computes them as int / int (no fractions import at start-up): the same doubles
    from math import comb

    exact = [float(Fraction(comb(2 * n, n), 4**n * (2 * n + 1))) for n in range(28, 0, -1)]
    assert [c.hex() for c in fpmath._ASIN_POLY] == [c.hex() for c in exact]
    assert len(set(exact)) == 28 and exact[-1] == 1 / 6
