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
  depend on the order they were gathered in, or, where gathering them would not fit
  (WHOLE_BYTES), by radix selection on their bits over passes that compute them again (select):
  the same k-th value, in bounded memory.
"""

from __future__ import annotations

import math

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
        self.merge(self.partial(y0, mask))

    @staticmethod
    def partial(y0: int, mask: np.ndarray):
        """(first row, last row, columns) of the true texels of a band of rows from y0 (None
        when there are none), to ``merge`` later in band order: bands boxed on threads."""
        rows = np.flatnonzero(mask.any(axis=1))
        if not len(rows):
            return None
        return y0 + int(rows[0]), y0 + int(rows[-1]), mask.any(axis=0)

    def merge(self, partial) -> None:
        if partial is not None:
            first, last, columns = partial
            self.columns |= columns
            if self.first is None:
                self.first = first
            self.last = last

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
        """np.percentile(values, q, overwrite_input=True) of values >= +0 (validate gathers
        magnitudes): the same bits (percentile below), without np.percentile's numpy.ma import."""
        view = self.values[: self.size]
        ranks = percentile_ranks(self.size, q)
        view.partition(ranks)
        return percentile(lambda k: float(view[k]), self.size, q)


WHOLE_BYTES = 320 << 20  # whole-level arrays the green check may hold per level (bytes); beyond it, it streams
REDUCE_BANDS = 16  # bands whose results are held at once by reduce_bands


def reduce_bands(function, combine, height: int, width: int) -> None:
    """combine(function(y0, y1)) for every band, in band order; ``function`` runs on threads
    (like map_bands) but only REDUCE_BANDS results are held at once, so a pass over a map of any
    size keeps a bounded amount of them."""
    from ..arrays import parallel_map

    every = list(bands(height, width))
    for start in range(0, len(every), REDUCE_BANDS):
        for result in parallel_map(lambda band: function(*band), every[start : start + REDUCE_BANDS]):
            combine(result)


GATHER = 1 << 22  # values a selection pass gathers at most (32 MiB); more are narrowed by their bits first
DIGIT = 16  # bits of a value's pattern each narrowing pass resolves


def _bits(values: np.ndarray) -> np.ndarray:
    """The bit patterns of non-negative float64 values, which order like the values."""
    return np.ascontiguousarray(values, dtype=np.float64).reshape(-1).view(np.uint64)


def top_counts(values: np.ndarray) -> np.ndarray:
    """Counts of the top DIGIT bits of non-negative float64 values: the first narrowing of select
    (a pass that computes the values anyway makes it and hands it over)."""
    return np.bincount((_bits(values) >> np.uint64(64 - DIGIT)).astype(np.intp), minlength=1 << DIGIT)


def select(walk, ranks, first=None) -> dict:
    """{(stream, k): the k-th smallest (0-based) value of that stream} for ``ranks``, a list of
    (stream, k), over streams of non-negative float64 values that ``walk`` produces band by
    band: ``walk(consume, combine)`` calls ``combine(consume(values))`` for every band, where
    ``values`` holds each stream's values of that band (a tuple indexed by stream); ``consume``
    may run on threads, ``combine`` must not. ``walk`` may be called several times and must
    produce the same multisets.

    Radix selection on the values' bit patterns (they order like the values): each pass narrows
    a rank to the values sharing DIGIT more leading bits, until those few (at most GATHER) are
    gathered and partitioned, or all 64 bits are known. ``first`` holds each stream's
    top_counts, when a pass already made them. Exactly np.partition's k-th, in any band order;
    memory is bounded by GATHER, not by the number of values."""
    targets = {(int(stream), int(k)): {"k": int(k), "known": 0, "prefix": 0, "size": None} for stream, k in ranks}
    found: dict = {}

    def narrow(target, counts):
        k, cumulative = target["k"], np.cumsum(counts)
        digit = int(np.searchsorted(cumulative, k, side="right"))
        target["k"] = k - (int(cumulative[digit - 1]) if digit else 0)
        target["size"] = int(counts[digit])
        target["prefix"] = (target["prefix"] << DIGIT) | digit
        target["known"] += DIGIT

    if first is not None:
        for (stream, _), target in targets.items():
            narrow(target, first[stream])
    while True:
        for rank, target in list(targets.items()):
            if target["known"] == 64:  # every value left has this pattern
                found[rank] = float(np.array([target["prefix"]], dtype=np.uint64).view(np.float64)[0])
                del targets[rank]
        if not targets:
            return found
        jobs = [(rank, t["known"], t["prefix"], t["size"] is not None and t["size"] <= GATHER) for rank, t in targets.items()]
        results: dict = {rank: None for rank, *_ in jobs}

        def consume(values, jobs=jobs):
            bits = [_bits(v) for v in values]
            local = []
            for rank, known, prefix, gather in jobs:
                stream = bits[rank[0]]
                chosen = stream if not known else stream[(stream >> np.uint64(64 - known)) == np.uint64(prefix)]
                if gather:
                    local.append((rank, chosen.copy()))
                else:
                    digits = (chosen >> np.uint64(64 - known - DIGIT)) & np.uint64((1 << DIGIT) - 1)
                    local.append((rank, np.bincount(digits.astype(np.intp), minlength=1 << DIGIT)))
            return local

        def combine(local, jobs=jobs, results=results):
            gathering = {rank: gather for rank, _, _, gather in jobs}
            for rank, part in local:
                if gathering[rank]:
                    results[rank] = [part] if results[rank] is None else results[rank] + [part]
                else:  # a histogram: one running sum
                    results[rank] = part if results[rank] is None else results[rank] + part

        walk(consume, combine)
        for rank, _, _, gather in jobs:
            target = targets[rank]
            if gather:
                chosen = np.concatenate(results[rank]) if results[rank] else np.zeros(0, np.uint64)
                chosen.partition(target["k"])
                found[rank] = float(chosen[target["k"] : target["k"] + 1].view(np.float64)[0])
                del targets[rank]
            else:
                narrow(target, results[rank])


def percentile(kth, n: int, q: float) -> float:
    """np.percentile(values, q) (its default 'linear' method) of n values, from kth(k), the k-th
    smallest: the same index arithmetic and interpolation, so the same bits, without the values."""
    virtual = (n - 1) * (q / 100)  # numpy's virtual index for 'linear'
    if virtual >= n - 1:
        return kth(n - 1)
    below = math.floor(virtual)
    a, b = np.float64(kth(below)), np.float64(kth(below + 1))
    gamma = np.float64(virtual - below)
    difference = b - a
    return float(b - difference * (1 - gamma) if gamma >= 0.5 else a + difference * gamma)


def median(values) -> float:
    """np.median of a 1-D sequence of floats, the same bits: the same selection (np.partition
    at the middle rank or ranks and the last one), the middle value or the mean of the two
    middle ones ((0 + a + b) / 2, as np.mean computes it), NaN when any value is NaN. np.median's
    first call imports numpy.ma, about 10 ms of start-up."""
    chosen = np.array(values, dtype=np.float64).reshape(-1)
    n = chosen.size
    if n == 0:
        return float("nan")
    middle = n // 2
    chosen.partition([middle - 1, middle, -1] if n % 2 == 0 else [middle, -1])
    if np.isnan(chosen[-1]):
        return float("nan")
    zero = np.float64(0.0)  # np.mean's sum starts from +0.0 (the median of -0.0 is 0.0)
    if n % 2:
        return float(zero + chosen[middle])
    return float((zero + chosen[middle - 1] + chosen[middle]) / np.float64(2.0))


def percentile_ranks(n: int, q: float) -> list[int]:
    """The ranks percentile(kth, n, q) asks kth for."""
    virtual = (n - 1) * (q / 100)
    if virtual >= n - 1:
        return [n - 1]
    return [math.floor(virtual), math.floor(virtual) + 1]


class Streamed:
    """Order statistics of values computed band by band without keeping them (Gathered's
    replacement for maps whose values do not fit): ``produce(y0, y1)`` gives a band's values
    again whenever a selection pass needs them (the same values in any band); the pass that
    computes them first adds each band's top_counts."""

    def __init__(self, produce, height: int, width: int):
        self.produce, self.height, self.width = produce, height, width
        self.first = np.zeros(1 << DIGIT, dtype=np.int64)
        self.size = 0

    def add(self, values: np.ndarray) -> None:
        self.first += top_counts(values)
        self.size += values.size

    def _walk(self, consume, combine):
        reduce_bands(lambda y0, y1: consume((self.produce(y0, y1),)), combine, self.height, self.width)

    def kth(self, k: int) -> float:
        return select(self._walk, [(0, k)], [self.first])[0, k]

    def percentile(self, q: float) -> float:
        found = select(self._walk, [(0, k) for k in percentile_ranks(self.size, q)], [self.first])
        return percentile(lambda k: found[0, k], self.size, q)
