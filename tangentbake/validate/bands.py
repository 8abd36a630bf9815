"""Row bands, and statistics over them that do not depend on how the rows were cut.

The image checks walk a map in bands of rows (a few hundred thousand texels each), so their
temporaries stay in cache and are reused instead of being full-size arrays faulted in afresh; a
16384^2 map would otherwise need tens of GB. Everything they report must still be the same
whatever the band height (and the same as a whole-array run), so:

* element-wise work is the same arithmetic on the same texel in any band;
* counts, minima, maxima and bounding boxes combine exactly;
* sums are exact: each value is split into two integer-valued parts of 26 bits (after scaling
  by a power of two that bounds it), whose sums are exact in float64 in any order within a band
  and are carried across bands as integers; the total is rebuilt from the part sums in a fixed
  order. It is the sum of the values rounded to 2^-52 of the bound, the same bits for
  every cut of the rows;
* order statistics (percentiles, the clip limits) select from the gathered values, which do not
  depend on the order they were gathered in.
"""

from __future__ import annotations

import numpy as np

BAND_TEXELS = 1 << 18  # texels per band: a float64 channel of it is 2 MiB
BAND_ROWS: int | None = None  # force a band height (even, >= 2): the tests cut maps into tiny bands
PART_BITS = 26
PART = float(1 << PART_BITS)


def band_rows(width: int) -> int:
    """Rows per band for a map ``width`` texels wide: even, at least 2."""
    rows = BAND_ROWS if BAND_ROWS else BAND_TEXELS // max(1, width)
    return max(2, int(rows) // 2 * 2)


def bands(height: int, width: int):
    """(y0, y1) row ranges covering ``height`` rows, each starting on an even row."""
    rows = band_rows(width)
    for y0 in range(0, height, rows):
        yield y0, min(height, y0 + rows)


def map_bands(function, height: int, width: int) -> list:
    """[function(y0, y1) for every band], on threads (arrays.parallel_map: numpy releases the
    GIL inside its kernels); the results in band order."""
    from ..arrays import parallel_map

    return parallel_map(lambda band: function(*band), list(bands(height, width)))


def bound_exponent(bound: float) -> int:
    """The smallest e with |v| < 2^e for every |v| <= bound (finite, >= 0)."""
    _, exponent = np.frexp(np.float64(bound))
    return int(exponent) + 1


def part_scale(exponent: int) -> float:
    """The power of two that maps |v| < 2^exponent into (-2^26, 2^26)."""
    return float(2.0 ** (PART_BITS - exponent))


def parts(values: np.ndarray, exponent: int):
    """Two integer-valued parts p0 + p1 / 2^26 = values * 2^(26 - exponent), to the nearest
    2^-26 (rounded, not truncated: a sum of many values near 0 must not drift one way)."""
    x = values * part_scale(exponent)  # exact: a power of two, |x| < 2^26
    p0 = np.floor(x)
    x -= p0
    x *= PART
    return p0, np.rint(x, out=x)


def parts_total(s0, s1, exponent: int):
    """The sum rebuilt from the sums s0, s1 of the two parts (floats or float arrays)."""
    return (s0 + s1 / PART) * float(2.0 ** (exponent - PART_BITS))


class ExactSum:
    """Sum of float64 values with |v| < 2^exponent, independent of how they are fed in."""

    def __init__(self, exponent: int = 1):
        self.exponent = exponent
        self.parts = [0, 0]  # Python ints: exact however many bands are added

    def partial(self, values: np.ndarray, weights: np.ndarray | None = None) -> tuple[int, int]:
        """The integer part sums of ``values`` (each ``weights`` times: integer counts, when
        given), to ``merge`` later: bands summed on several threads combine exactly."""
        if not values.size:
            return 0, 0
        if weights is None:
            return tuple(int(np.sum(part)) for part in parts(values, self.exponent))  # exact: < 2^53 below 2^27 values
        return tuple(int(np.sum(part.astype(np.int64) * weights)) for part in parts(values, self.exponent))

    def merge(self, partial: tuple[int, int]) -> None:
        self.parts[0] += partial[0]
        self.parts[1] += partial[1]

    def add(self, values: np.ndarray, weights: np.ndarray | None = None) -> None:
        """Add ``values`` (each ``weights`` times, when given)."""
        self.merge(self.partial(values, weights))

    @property
    def value(self) -> float:
        return float(parts_total(float(self.parts[0]), float(self.parts[1]), self.exponent))


class BBox:
    """Bounding box [x0, y0, x1, y1] (end exclusive) of the true texels of bands of a mask."""

    def __init__(self, width: int):
        self.columns = np.zeros(width, dtype=bool)
        self.first = self.last = None

    def add(self, y0: int, mask: np.ndarray) -> None:
        rows = np.flatnonzero(mask.any(axis=1))
        if len(rows):
            self.columns |= mask.any(axis=0)
            if self.first is None:
                self.first = y0 + int(rows[0])
            self.last = y0 + int(rows[-1])

    @property
    def value(self) -> list[int] | None:
        if self.first is None:
            return None
        cols = np.flatnonzero(self.columns)
        return [int(cols[0]), self.first, int(cols[-1]) + 1, self.last + 1]


class Gathered:
    """Values gathered band by band into one preallocated array (for order statistics)."""

    def __init__(self, capacity: int, dtype=np.float64):
        self.values = np.zeros(capacity, dtype=dtype)
        self.size = 0

    def add(self, values: np.ndarray) -> None:
        self.values[self.size : self.size + values.size] = values.reshape(-1)
        self.size += values.size

    def kth(self, k: int) -> float:
        """The k-th smallest value (0-based), selecting in place."""
        view = self.values[: self.size]
        view.partition(k)
        return float(view[k])

    def percentile(self, q: float) -> float:
        return float(np.percentile(self.values[: self.size], q, overwrite_input=True))
