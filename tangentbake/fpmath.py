"""Elementary functions from correctly rounded operations only, so their bits never depend on the CPU.

numpy's ``arctan2``, ``arccos``, ``sin``, ``exp``, ``power`` and the rest run vectorized kernels
chosen at run time for the processor (SSE, AVX2, AVX-512), and glibc's scalar ``libm`` picks
FMA variants the same way; their last bits differ between those kernels. tangentbake promises the
same output bytes on every machine (docs/reproducibility.md), so every value that reaches an
output is computed here instead, from + - * / and sqrt (which IEEE 754 rounds correctly
everywhere), ``floor``/``rint``/``frexp``/``ldexp`` (exact), comparisons and selections, in a fixed
order. The compiled kernels (tangentbake/_native.h) hold a C twin of ``atan2`` and ``acos`` with
the same operations in the same order, compiled without contraction into fused multiply-adds, so
both give the same bits (tests/test_fpmath.py); the C code gets its constants from ATAN_TABLE
here, and tangentbake/kernels.py chooses which version runs.

Accuracy, in ulps of the correctly rounded result (docs/reproducibility.md holds the measured
table; tests/test_fpmath.py checks it against mpmath on a fixed set of points): atan2 and acos 3,
asin 1, exp 1, log 2, sin and cos 1 away from the zeros of the result plus an absolute error below
7e-27 |x| (so not in ulps near a multiple of pi/2), power 1 + 3 |e ln b|. The functions are
written for clarity of their reduction steps, not for speed, except ``atan2`` and ``acos``, which
run in the tangent kernels.
"""

from __future__ import annotations

from math import comb

import numpy as np

from . import kernels

PI = 3.141592653589793
HALF_PI = 1.5707963267948966
DEGREES = 57.29577951308232  # 180 / pi, rounded
RADIANS = 0.017453292519943295  # pi / 180, rounded

# atan(k / 4) for k = 0..4, rounded: the reduction of atan2 subtracts the nearest of these points.
ATAN_QUARTERS = np.array([0.0, 0.24497866312686414, 0.4636476090008061, 0.6435011087932844, 0.7853981633974483])
# Taylor coefficients of (atan(u) - u) / u**3 in z = u**2, highest first; |u| <= 1/8 after the
# reduction, so the first omitted term (z**9 / 19) is below 3e-18 relative.
ATAN_POLY = (1.0 / 17.0, -1.0 / 15.0, 1.0 / 13.0, -1.0 / 11.0, 1.0 / 9.0, -1.0 / 7.0, 1.0 / 5.0, -1.0 / 3.0)
# What the C twins of atan2 and acos are given (the layout _native.h reads): the five reduction
# points, pi, pi / 2, then the polynomial; nothing of it is written again in C.
ATAN_TABLE = np.array([*ATAN_QUARTERS, PI, HALF_PI, *ATAN_POLY])
ATAN_TABLE.flags.writeable = False

# Cody-Waite splits: the high parts carry 32 significant bits, so k * HIGH is exact for |k| < 2**21.
HALF_PI_HIGH, HALF_PI_LOW = 1.5707963267341256, 6.077100506506192e-11
TWO_OVER_PI = 0.6366197723675814
LN2_HIGH, LN2_LOW = 0.6931471803691238, 1.9082149292705877e-10
INV_LN2 = 1.4426950408889634
SQRT_HALF = 0.7071067811865476


def _array(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _quiet(function):
    """Special values (0/0 in a reduction, NaN through a polynomial) are handled by explicit
    selections, so numpy's floating-point warnings along the way say nothing."""
    import functools

    @functools.wraps(function)
    def wrapped(*args):
        with np.errstate(all="ignore"):
            return function(*args)

    return wrapped


_C_MIN = 1024  # elements below which the numpy version is as fast


def _large(*arrays) -> bool:
    return np.broadcast(*arrays).size >= _C_MIN


def _atan2_compiled(y, x) -> np.ndarray:
    """atan2 through det_atan2 (_native.h) over the array in _fpmath.c."""
    y, x = np.broadcast_arrays(_array(y), _array(x))
    out = np.zeros(y.shape)
    kernels.native().atan2_array(np.ascontiguousarray(y), np.ascontiguousarray(x), out, ATAN_TABLE)
    return out


def _acos_compiled(c) -> np.ndarray:
    """acos through det_acos (_native.h) over the array in _fpmath.c."""
    c = _array(c)
    out = np.zeros(c.shape)
    kernels.native().acos_array(np.ascontiguousarray(c), out, ATAN_TABLE)
    return out


@kernels.twin(_atan2_compiled, when=_large)
@_quiet
def atan2(y, x) -> np.ndarray:
    """The angle of (x, y) in [-pi, pi], as np.arctan2 defines it (signed zeros, infinities and
    NaN included), from basic operations only; on large arrays det_atan2 in _native.h, its twin.
    Within 3 ulp for every (y, x) (the 3 just above y/x = 1/8, where atan(1/4) + atan(u) cancels)."""
    y, x = np.broadcast_arrays(_array(y), _array(x))
    ax, ay = np.abs(x), np.abs(y)
    swap = ay > ax
    hi = np.where(swap, ay, ax)
    lo = np.where(swap, ax, ay)
    t = lo / hi
    t = np.where(hi == 0.0, 0.0, t)  # both zero
    t = np.where(np.isinf(lo), 1.0, t)  # both infinite
    k = (t >= 0.125).astype(np.intp) + (t >= 0.375) + (t >= 0.625) + (t >= 0.875)
    c = k * 0.25
    u = (t - c) / (1.0 + t * c)
    z = u * u
    p = np.full_like(z, ATAN_POLY[0])
    for coefficient in ATAN_POLY[1:]:
        p = p * z + coefficient
    r = ATAN_QUARTERS[k] + (u + u * (z * p))
    r = np.where(swap, HALF_PI - r, r)
    r = np.where(np.signbit(x), PI - r, r)
    r = np.where(np.signbit(y), -r, r)
    return np.where(np.isnan(x) | np.isnan(y), np.nan, r)


@kernels.twin(_acos_compiled, when=_large)
@_quiet
def acos(c) -> np.ndarray:
    """arccos on [-1, 1] (NaN outside), as atan2(sqrt((1 - c)(1 + c)), c); on large arrays
    det_acos in _native.h, its twin. Within atan2's 3 ulp."""
    c = _array(c)
    s = np.sqrt((1.0 - c) * (1.0 + c))
    return atan2.numpy(s, c)


atan2_numpy = atan2.numpy  # the numpy versions, whatever the environment
acos_numpy = acos.numpy


# Taylor coefficients of (asin(w) - w) / w**3 in z = w**2, highest first: (2n)! / (4**n (n!)**2 (2n + 1))
# for n = 28..1, each rounded once from its exact fraction. |w| <= 1/2, so z <= 1/4 and the first
# omitted term (below z**28 / 500) is under 3e-20 relative. Python's int / int is the exact quotient
# rounded once (as float(Fraction(a, b)) is, without importing fractions and decimal at start-up).
_ASIN_POLY = tuple(comb(2 * n, n) / (4**n * (2 * n + 1)) for n in range(28, 0, -1))
# pi / 2 - HALF_PI, rounded: pi / 2 as the sum of two doubles
HALF_PI_TAIL = 6.123233995736766e-17


def _asin_series(w: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(asin(w) - w) / w for |w| <= 1/2, z = w * w: z * P(z)."""
    p = np.full_like(z, _ASIN_POLY[0])
    for coefficient in _ASIN_POLY[1:]:
        p = p * z + coefficient
    return z * p


@_quiet
def asin(s) -> np.ndarray:
    """arcsin on [-1, 1] (NaN outside; the sign of zero kept). |s| <= 1/2: s + s z P(z), z = s*s.
    Above: pi/2 - 2 asin(w), w = sqrt((1 - |s|) / 2) (1 - |s| and the halving are exact there), with
    w split into a 26-bit head h (h * h exact) and the tail (q - h*h) / (w + h) that sqrt rounded
    away, and pi/2 as two doubles, so the subtraction near |s| = 1/2 does not magnify the
    rounding of the square root. Within 1 ulp of the correctly rounded result (tests/test_fpmath.py)."""
    s = _array(s)
    a = np.abs(s)
    small = s + s * _asin_series(s, s * s)  # |s| <= 1/2
    q = (1.0 - np.minimum(a, 1.0)) * 0.5  # exact for |s| in [1/2, 1]
    w = np.sqrt(q)
    head = (w.view(np.int64) & np.int64(-(1 << 27))).view(np.float64)  # 26 significant bits
    tail = np.where(q == 0.0, 0.0, (q - head * head) / (w + head))  # q - head**2 is exact (Sterbenz)
    # pi/2 - 2 (head + tail + w z P(z)), with z = q exactly
    large = (HALF_PI - 2.0 * head) + (HALF_PI_TAIL - 2.0 * (tail + w * _asin_series(w, q)))
    out = np.where(a <= 0.5, small, np.copysign(large, s))
    return np.where(a > 1.0, np.nan, out)  # NaN stays NaN through both branches


# Taylor coefficients 1/(2n+1)! and 1/(2n)!, highest first, for |r| <= pi/4.
_SIN_POLY = tuple((-1.0) ** n / float(np.prod(np.arange(1, 2 * n + 2, dtype=np.float64))) for n in range(9, 0, -1))
_COS_POLY = tuple((-1.0) ** n / float(np.prod(np.arange(1, 2 * n + 1, dtype=np.float64))) for n in range(9, 0, -1))


def _quadrant(x: np.ndarray):
    """(r, q): x = r + q * pi/2 with |r| <= pi/4 (for |x| < 2**21 * pi/2), q in 0..3."""
    k = np.rint(np.where(np.isfinite(x), x, 0.0) * TWO_OVER_PI)
    r = (x - k * HALF_PI_HIGH) - k * HALF_PI_LOW
    q = np.mod(k, 4.0).astype(np.intp)
    return r, q


def _sin_cos_reduced(r: np.ndarray):
    z = r * r
    s = np.full_like(z, _SIN_POLY[0])
    c = np.full_like(z, _COS_POLY[0])
    for a, b in zip(_SIN_POLY[1:], _COS_POLY[1:]):
        s = s * z + a
        c = c * z + b
    return r + r * (z * s), 1.0 + z * c


@_quiet
def sin(x) -> np.ndarray:
    """sine for |x| < 2**21 pi/2 (3.29e6; the reduction is exact to twice that); NaN for inf and NaN.
    Error at most 1.5 ulp + 7e-27 |x| (pi/2 is two doubles): 1 ulp where sin x is not small, but
    near a multiple of pi the absolute term rules (sin(np.pi) is 3e-27, 285,000 ulp, off). Beyond
    2**22 pi/2 the error grows with |x| (7e-10 absolute at 1e7)."""
    x = _array(x)
    r, q = _quadrant(x)
    s, c = _sin_cos_reduced(r)
    out = np.choose(q, [s, c, -s, -c])
    return np.where(np.isfinite(x), out, np.nan)


@_quiet
def cos(x) -> np.ndarray:
    """cosine for |x| < 2**21 pi/2; NaN for inf and NaN. The same error as sin: at most 1.5 ulp +
    7e-27 |x|, so near an odd multiple of pi/2 the absolute term rules."""
    x = _array(x)
    r, q = _quadrant(x)
    s, c = _sin_cos_reduced(r)
    out = np.choose(q, [c, -s, -c, s])
    return np.where(np.isfinite(x), out, np.nan)


# 1/n! for n = 14..1, highest first: |r| <= ln2/2 after the reduction.
_EXP_POLY = tuple(1.0 / float(np.prod(np.arange(1, n + 1, dtype=np.float64))) for n in range(14, 0, -1))
# 1/(2n+1) for n = 11..1: log(m) = 2 s (1 + z/3 + z**2/5 + ...), s = (m-1)/(m+1), |s| <= 0.172.
_LOG_POLY = tuple(1.0 / (2 * n + 1) for n in range(11, 0, -1))


@_quiet
def exp(x) -> np.ndarray:
    """e**x, within 1 ulp on [-708, 709.78]; inf above, 0 below -708 (results at the end of the
    normal range and subnormal ones are flushed)."""
    x = _array(x)
    with np.errstate(over="ignore", invalid="ignore"):
        k = np.rint(np.clip(x, -1100.0, 1100.0) * INV_LN2)
        r = (x - k * LN2_HIGH) - k * LN2_LOW
        p = np.full_like(r, _EXP_POLY[0])
        for coefficient in _EXP_POLY[1:]:
            p = p * r + coefficient
        out = np.ldexp(1.0 + r * p, k.astype(np.int64).clip(-2000, 2000))
    out = np.where(x > 709.782712893384, np.inf, out)
    out = np.where(x < -708.0, 0.0, out)
    return np.where(np.isnan(x), np.nan, out)


@_quiet
def log(x) -> np.ndarray:
    """natural logarithm for positive finite x (subnormals too), within 2 ulp; -inf at 0, NaN below
    0 and for NaN, inf at inf."""
    x = _array(x)
    m, e = np.frexp(x)
    small = m < SQRT_HALF
    m = np.where(small, m * 2.0, m)
    e = (e - small).astype(np.float64)
    s = (m - 1.0) / (m + 1.0)
    z = s * s
    p = np.full_like(z, _LOG_POLY[0])
    for coefficient in _LOG_POLY[1:]:
        p = p * z + coefficient
    log_m = 2.0 * s + 2.0 * s * (z * p)
    out = e * LN2_HIGH + (e * LN2_LOW + log_m)
    out = np.where(x == 0.0, -np.inf, out)
    out = np.where(x == np.inf, np.inf, out)
    return np.where((x < 0.0) | np.isnan(x), np.nan, out)


@_quiet
def power(base, exponent) -> np.ndarray:
    """base**exponent for base >= 0 (0**e = 0 for e > 0), as exp(e * log(base)): log's error
    grows by |e ln base|, so within 1 + 3 |e ln base| ulp where the result is in the normal range."""
    base = _array(base)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = exp(np.float64(exponent) * log(np.where(base > 0.0, base, 1.0)))
    return np.where(base > 0.0, out, np.where(base == 0.0, 0.0, np.nan))


def degrees(x) -> np.ndarray:
    return _array(x) * DEGREES


def radians(x) -> np.ndarray:
    return _array(x) * RADIANS
