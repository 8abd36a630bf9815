"""Which way is green? The integrability (curl) test of docs/research/normalmap-validation.md §3.2.

A tangent-space map of a height field h stores slopes: with image rows r growing downward and
the OpenGL (+Y up) convention, dh/dx = -nx/nz and dh/dr = +ny/nz. A gradient field has no curl,
so d(dh/dx)/dr = d(dh/dr)/dx. Flipping green negates the second slope, so under the wrong
hypothesis the two cross derivatives are equal and opposite instead of equal. On every 2x2
texel block we take A = the mean vertical difference of gx = -nx/nz and B = the mean horizontal
difference of gr = +ny/nz, clip both at their 99th percentile (seams, outliers), and score

    s = 2 sum(A B) / (sum(A^2) + sum(B^2))  in [-1, 1]:  s > 0 OpenGL, s < 0 DirectX.

s is exactly antisymmetric under a green flip, so a map and its flip never get the same verdict;
the failure modes are |s| ~ 0 (one-directional or separable relief, h = f(x) + g(y) has no
cross derivative: "inconclusive") and content that is not height-like (baked atlases carry
low-poly shading compensation and seams; their tile votes still decide, docs/research/normalmap-validation.md §3.2 measurements).

Decision rule (docs/research/normalmap-validation.md §3.2, tightened; ``decide``): a verdict only when every piece of evidence points
the same way, clearly: the mips scoring at least 0.1 from 0 are all on one side, the median
score over mips 0..3 (box-filtered and renormalized here, whatever mips the file stores) is at
least 0.15 from 0, at least 80 % of the 128^2 tiles with |s| > 0.2 agree, and a Frankot-Chellappa
least-squares integration under both hypotheses leaves at least 10 % less gradient energy
unexplained on the verdict's side; otherwise "inconclusive", never a guess. With a mesh, when
weakness of the median is the only thing missing, a clear majority of the decisive UV islands on
the evidence's side decides.

Alternatives considered: google/audit-normalmap's per-block least-squares fit a*part_x = b*part_y
gives the same sign with a scale estimate, but needs a per-block solve; the curvature ("bumps
are likelier than saddles") statistic fails on separable patterns and is only heuristic.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from .. import kernels
from . import bands as _bands
from . import native
from .bands import bound_exponent, map_bands, parts, parts_total, reduce_bands, select, top_counts

GL, DX, INCONCLUSIVE = "gl", "dx", "inconclusive"
MIN_BLOCKS = 64  # a mip with fewer usable 2x2 blocks has no score
FFT_MAX_SIZE = 512  # the integration check runs on the first mip no larger than this


@dataclass
class GreenVerdict:
    verdict: str
    reason: str
    mip_scores: list[float | None]
    median_score: float | None
    tiles_voting: int
    tiles_agreeing: int
    residual_gl: float | None = None
    residual_dx: float | None = None
    islands: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {
            "verdict": self.verdict,
            "reason": self.reason,
            "mip_scores": [None if s is None else round(s, 4) for s in self.mip_scores],
            "median_score": None if self.median_score is None else round(self.median_score, 4),
            "tiles_voting": self.tiles_voting,
            "tiles_agreeing": self.tiles_agreeing,
            "residual_gl": None if self.residual_gl is None else round(self.residual_gl, 4),
            "residual_dx": None if self.residual_dx is None else round(self.residual_dx, 4),
        }


def planes(normals) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z) component planes of (h, w, 3) normals (views), or the planes as given."""
    if isinstance(normals, np.ndarray):
        return normals[..., 0], normals[..., 1], normals[..., 2]
    return tuple(normals)


def slopes(normals, valid: np.ndarray, min_z: float):
    """gx = -nx/nz and gr = +ny/nz (OpenGL hypothesis, rows down), zero where unusable.

    normals : (h, w, 3) float64 or its three component planes (each (h, w)); valid : (h, w)
    bool. Returns gx, gr (h, w) and ok (h, w).
    """
    nx, ny, nz = planes(normals)
    length = nx * nx + ny * ny
    length += nz * nz
    np.sqrt(length, out=length)
    # min_z is a cosine (tilt below ~73 deg): compare nz with min_z * |n| so mip 0 needs no normalization.
    ok = valid & (nz > min_z * length)
    inverse = np.divide(1.0, nz, out=np.zeros_like(nz), where=ok)
    gx = nx * inverse
    np.negative(gx, out=gx)
    gr = ny * inverse
    return gx, gr, ok


def cross_derivatives(gx: np.ndarray, gr: np.ndarray, ok: np.ndarray):
    """Per 2x2 block: A = d(gx)/dr, B = d(gr)/dx, and the blocks whose four texels are usable."""
    a = 0.5 * ((gx[1:, :-1] - gx[:-1, :-1]) + (gx[1:, 1:] - gx[:-1, 1:]))
    b = 0.5 * ((gr[:-1, 1:] - gr[:-1, :-1]) + (gr[1:, 1:] - gr[1:, :-1]))
    block_ok = ok[1:, 1:] & ok[:-1, :-1] & ok[1:, :-1] & ok[:-1, 1:]
    return a, b, block_ok


@kernels.twin(native.block_terms)
def block_terms(nx, ny, nz, valid, min_z, a, b, block_ok, top=None) -> None:
    """slopes then cross_derivatives of r texel rows (planes nx, ny, nz and valid, each (r, w)),
    written into a, b and block_ok ((r - 1, w - 1) each); ``top``: None, or two top_counts
    arrays to which the counts of |a| and |b| over the usable blocks are added."""
    gx, gr, ok = slopes((nx, ny, nz), valid, min_z)
    a[...], b[...], block_ok[...] = cross_derivatives(gx, gr, ok)
    if top is not None:
        top[0] += top_counts(np.abs(a[block_ok]))
        top[1] += top_counts(np.abs(b[block_ok]))


@kernels.twin(native.box_down)
def box_down(nx, ny, nz, valid, out_x, out_y, out_z, out_ok) -> None:
    """downsample_planes of (r, w) planes, written into the (r // 2, w // 2) outputs."""
    down, ok = downsample_planes((nx, ny, nz), valid)
    out_x[...], out_y[...], out_z[...] = down
    out_ok[...] = ok


def _integer_codes(raw, tables, *args) -> bool:
    return raw.shape[-1] >= 3 and (
        (raw.dtype == np.uint8 and len(tables) == 1 << 8) or (raw.dtype == np.uint16 and len(tables) == 1 << 16)
    )


@kernels.twin(native.code_blocks, when=_integer_codes)
def code_blocks(raw, tables, valid, min_z, a, b, block_ok, down, top) -> None:
    """block_terms then box_down of the planes of r texel rows of codes, without the planes: raw
    (r, w, c) codes (c >= 3, uint8 or uint16) decoded through ``tables`` (256 or 65536, 3), plane
    k = tables[raw[..., k], k] (normalmap.decode_planes), each texel used where ``valid`` (r, w) is set (every texel when
    None) and z != 0. The blocks go into a, b, block_ok ((r - 1, w - 1) each); ``down``: None, or
    the four (d, w // 2) outputs of box_down of the first 2 d rows; ``top``: None, or two
    top_counts arrays to which the counts of |a| and |b| over the usable blocks are added."""
    n = [tables[:, k][raw[..., k]] for k in range(3)]
    v = n[2] != 0.0
    if valid is not None:
        v &= valid
    if len(raw) > 1:
        block_terms.numpy(*n, v, min_z, a, b, block_ok)
    if down is not None:
        rows = 2 * down[0].shape[0]
        box_down.numpy(*(c[:rows] for c in n), v[:rows], *down)
    if top is not None:
        top[0] += top_counts(np.abs(a[block_ok]))
        top[1] += top_counts(np.abs(b[block_ok]))


SUMS = 7  # per tile and per island: the two integer parts of sum(A B), sum(A^2), sum(B^2), the blocks


def _tile_sums(column: np.ndarray, tile: int, y0: int) -> np.ndarray:
    """Sums of an integer-valued (rows, w) array over each tile x tile square of the band's tile
    rows (the band starts at block row y0; partial tiles at the edges included), as int64: exact,
    every partial sum is an integer below 2^53."""
    rows, w = column.shape
    whole, tw = (w // tile) * tile, -(-w // tile)
    if not rows:
        return np.zeros((1, tw), dtype=np.int64)
    segments = np.zeros((rows, tw))
    segments[:, : w // tile] = column[:, :whole].reshape(rows, -1, tile).sum(axis=2)
    if whole < w:
        segments[:, -1] = column[:, whole:].sum(axis=1)
    starts = np.arange(y0 - y0 % tile, y0 + rows, tile)
    return np.add.reduceat(segments, np.maximum(starts - y0, 0), axis=0).astype(np.int64)


@kernels.twin(native.clipped_sums)
def clipped_sums(a, b, block_ok, limit_a, limit_b, exponent, tile, y0, labels, keys):
    """Pass 2 on a band of blocks starting at block row y0: A and B clipped at +-limit, and the
    SUMS integer sums (bands.parts at ``exponent``) of their products over the usable blocks,
    (tiles, islands): int64 (the band's tile rows, tiles across, SUMS), one cell when ``tile`` is
    0; and per label in [0, keys) of ``labels`` (the blocks' island ids, -1 outside), (keys, SUMS),
    or None without labels."""
    ok = block_ok
    ca = np.where(ok, np.clip(a, -limit_a, limit_a), 0.0)
    cb = np.where(ok, np.clip(b, -limit_b, limit_b), 0.0)
    columns = [part for product in (ca * cb, ca * ca, cb * cb) for part in parts(product, exponent)]
    columns.append(ok.astype(np.float64))
    if tile:
        tiles = np.stack([_tile_sums(column, tile, y0) for column in columns], axis=-1)
    else:
        tiles = np.array([int(np.sum(column)) for column in columns], dtype=np.int64).reshape(1, 1, SUMS)
    if labels is None:
        return tiles, None
    use = ok & (labels >= 0)
    ids = labels[use]
    if ids.size and int(ids.max()) >= keys:
        raise IndexError(f"block labels outside [0, {keys})")
    islands = np.stack([np.bincount(ids, weights=column[use], minlength=keys) for column in columns], axis=-1)
    return tiles, islands.astype(np.int64).reshape(keys, SUMS)


@kernels.twin(native.kth_magnitude)
def kth_magnitude(values, ok, k) -> float:
    """The k-th smallest (0-based) |v| of ``values`` where ``ok`` is set."""
    magnitude = np.abs(values[ok])
    magnitude.partition(k)
    return float(magnitude[k])


@kernels.twin(native.clip_limits)
def clip_limits(a, b, ok, k, top) -> tuple[float, float]:
    """(kth_magnitude of ``a``, of ``b``) where ``ok`` is set, at the same k; ``top``: None, or the
    two top_counts of |a| and |b| over ``ok`` (the block kernels made them), which spare the compiled
    selection a pass (the k-th value is the same either way)."""
    return kth_magnitude.numpy(a, ok, k), kth_magnitude.numpy(b, ok, k)


def _score(ab: float, aa: float, bb: float) -> float | None:
    energy = aa + bb
    if not energy > 0.0:
        return None
    return float(2.0 * ab / energy)


def downsample(normals: np.ndarray, valid: np.ndarray):
    """One mip down: box filter of the valid normals, renormalized; a texel is valid only when
    all four of its sources are (so island borders do not leak into the next level)."""
    down, ok = downsample_planes(planes(normals), valid)
    return np.stack(down, axis=-1), ok


def downsample_planes(normals, valid: np.ndarray):
    """downsample on component planes: ((x, y, z) planes of the next level, valid)."""
    h, w = valid.shape[0] // 2 * 2, valid.shape[1] // 2 * 2
    v = valid[:h, :w]
    summed = []
    for component in normals:
        c = np.where(v, component[:h, :w], 0.0)
        summed.append(c[0::2, 0::2] + c[1::2, 0::2] + c[0::2, 1::2] + c[1::2, 1::2])
    ok = v[0::2, 0::2] & v[1::2, 0::2] & v[0::2, 1::2] & v[1::2, 1::2]
    length = summed[0] * summed[0] + summed[1] * summed[1]
    length += summed[2] * summed[2]
    np.sqrt(length, out=length)
    ok &= length > 0.0
    divisor = np.where(ok, length, 1.0)
    for component in summed:
        component /= divisor
    return tuple(summed), ok


def integration_residuals(normals: np.ndarray, valid: np.ndarray, min_z: float):
    """Unexplained gradient energy of a least-squares (Frankot-Chellappa) height under GL and DX.

    Runs on the first mip no larger than FFT_MAX_SIZE (the answer is a global ratio; full
    resolution adds cost, not information). Returns (residual_gl, residual_dx) in [0, 1] or None.
    """
    n, v = planes(normals), valid
    while max(v.shape) > FFT_MAX_SIZE:
        n, v = downsample_planes(n, v)
    gx, gr, ok = slopes(n, v, min_z)
    if np.count_nonzero(ok) < MIN_BLOCKS:
        return None, None
    h, w = gx.shape
    wx = 2.0 * np.pi * np.fft.fftfreq(w)[None, :]
    wr = 2.0 * np.pi * np.fft.fftfreq(h)[:, None]
    denominator = wx * wx + wr * wr
    denominator[0, 0] = 1.0
    fx = np.fft.fft2(gx)
    results = []
    for sign in (1.0, -1.0):
        q = sign * gr
        fr = np.fft.fft2(q)
        height = (-1j * wx * fx - 1j * wr * fr) / denominator
        height[0, 0] = 0.0
        rx = np.real(np.fft.ifft2(1j * wx * height))
        rr = np.real(np.fft.ifft2(1j * wr * height))
        energy = float(np.sum((gx * gx + q * q)[ok]))
        if not energy > 0.0:
            return None, None
        results.append(float(np.sum(((gx - rx) ** 2 + (q - rr) ** 2)[ok]) / energy))
    return results[0], results[1]


class ArraySource:
    """Bands of a level held as whole arrays: (component planes rows, valid rows)."""

    cost = 1  # texels of mip 0 computed per texel of a band (a source streamed from it: more)

    def __init__(self, normals, valid: np.ndarray):
        self.normals, self.valid = planes(normals), valid
        self.shape = valid.shape

    def __call__(self, y0: int, y1: int):
        return tuple(c[y0:y1] for c in self.normals), self.valid[y0:y1]

    def whole(self):
        return self.normals, self.valid


class DownSource:
    """The next mip of a level source (box-filtered, renormalized: box_down), computed band by
    band from the level's own bands whenever asked for, never held whole: the levels of a map
    too big to keep them. Rows y0..y1 are box_down of the level's rows 2 y0..2 y1, the same
    values as the stored level _level_blocks makes."""

    def __init__(self, parent):
        self.parent = parent
        self.shape = (parent.shape[0] // 2, parent.shape[1] // 2)
        self.cost = 4 * getattr(parent, "cost", 1)

    def __call__(self, y0: int, y1: int):
        n, v = self.parent(2 * y0, 2 * y1)
        rows, width = max(0, y1 - y0), self.shape[1]
        down, ok = tuple(np.zeros((rows, width)) for _ in range(3)), np.zeros((rows, width), dtype=bool)
        if rows:
            box_down(*n, v, *down, ok)
        return down, ok

    def whole(self):
        h, w = self.shape
        down, ok = tuple(np.zeros((h, w)) for _ in range(3)), np.zeros((h, w), dtype=bool)

        def band(y0, y1):
            n, v = self(y0, y1)
            for target, rows in zip(down, n):
                target[y0:y1] = rows
            ok[y0:y1] = v

        map_bands(band, h, w * self.cost)
        return down, ok


def _stored_bytes(shape) -> int:
    """Bytes of a level held whole (three float64 planes and the valid mask)."""
    return shape[0] * shape[1] * (3 * 8 + 1)


def _block_bytes(shape) -> int:
    """Bytes of a level's whole block arrays (A, B float64 and the usable blocks)."""
    return max(0, shape[0] - 1) * max(0, shape[1] - 1) * (2 * 8 + 1)


@dataclass
class _LevelScore:
    score: float | None
    tile_scores: np.ndarray | None = None
    island_sums: tuple | None = None


def _level_blocks(source, min_z: float, want_next: bool, per_band=None):
    """Pass 1 over a level in row bands: A, B and the usable blocks (whole-level arrays, the clip
    limits are order statistics over all of them), and the next mip (box-filtered, renormalized)
    when ``want_next``. Each block row needs the texel row below it: a band reads one row more.
    ``per_band(y0, y1)`` is called on each band's thread once its rows were read (level0_pass)."""
    h, w = source.shape
    a = np.zeros((max(0, h - 1), max(0, w - 1)))
    b = np.zeros(a.shape)  # calloc: its pages faulted on the bands' threads as they are written, not zero-filled here
    block_ok = np.zeros(a.shape, dtype=bool)
    nh, nw = h // 2, w // 2
    following = (tuple(np.zeros((nh, nw)) for _ in range(3)), np.zeros((nh, nw), dtype=bool)) if want_next else None

    # the top_counts of |A| and |B| (the block kernels make them in passing), one pair per
    # thread, added up after: integer counts, the same in any order
    tops, lock = {}, threading.Lock()

    def band(y0, y1):
        rows_of = slice(y0, max(y0, min(y1, h - 1)))
        with lock:
            top = tops.setdefault(threading.get_ident(), [np.zeros(1 << _bands.DIGIT, dtype=np.int64) for _ in range(2)])
        _band_pass(source, min_z, y0, y1, (a[rows_of], b[rows_of], block_ok[rows_of]), following, per_band, top)

    map_bands(band, h, w * getattr(source, "cost", 1))
    top = [sum(t[i] for t in tops.values()) for i in range(2)] if tops else None
    return a, b, block_ok, following, top


def _band_pass(source, min_z: float, y0: int, y1: int, blocks, following=None, per_band=None, top=None) -> None:
    """One band of pass 1 over a level source: A, B and the usable blocks of block rows
    y0..min(y1, h - 1) (texel rows y0..y1 and the one below) into ``blocks`` (those rows' three
    arrays) and, with ``following`` (the next mip's planes and valid, whole), the next mip's rows
    of texel rows y0..y1; ``top``: two top_counts arrays the band's |A| and |B| counts are added
    to; ``per_band`` as in _level_blocks. A source that gives its 8-bit codes (``codes(y0, y1)``:
    raw, tables, valid, or None) goes from them without planes (code_blocks): the same values."""
    h, w = source.shape
    rows = max(0, min(y1, h - 1) - y0)
    down = max(0, min(y1, 2 * (h // 2)) - y0)
    codes = getattr(source, "codes", None)
    coded = codes(y0, min(h, y1 + 1)) if codes is not None else None
    if coded is None:
        n, v = source(y0, min(h, y1 + 1))
    if per_band is not None:
        per_band(y0, y1)
    targets = None
    if following is not None and down > 0:
        rows_down = slice(y0 // 2, (y0 + down) // 2)
        targets = (*(c[rows_down] for c in following[0]), following[1][rows_down])
    a, b, block_ok = blocks
    if coded is not None:
        raw, tables, valid = coded
        if rows > 0 or targets is not None:
            valid = None if valid is None else valid[: rows + 1]
            code_blocks(raw[: rows + 1], tables, valid, min_z, a, b, block_ok, targets, top)
        return
    if rows > 0:
        block_terms(*(c[: rows + 1] for c in n), v[: rows + 1], min_z, a, b, block_ok, top)
    if targets is not None:
        box_down(*(c[:down] for c in n), v[:down], *targets)
    return False


def _level_score(a, b, block_ok, tile: int | None, labels: np.ndarray | None, top=None) -> _LevelScore:
    """Pass 2: clipped products summed exactly (clipped_sums, bands.py) over the level, per tile
    and per island when asked (level 0). ``top``: _level_blocks' counts, or None."""
    count = np.count_nonzero(block_ok)
    if count < MIN_BLOCKS:
        return _LevelScore(None)
    # clip_limits: the compiled version runs the two selections at once; the numpy twin one after
    # the other (at once, its whole-level temporaries were held twice: a 2^26-texel map's peak
    # 994 -> 1,216 MiB without the extension).
    limit_a, limit_b = clip_limits(a, b, block_ok, int(0.99 * (count - 1)), top)
    return _level_sums(lambda y0, y1: (a[y0:y1], b[y0:y1], block_ok[y0:y1]), a.shape, 1, limit_a, limit_b, tile, labels)


def _level_sums(blocks, shape, cost: int, limit_a: float, limit_b: float, tile: int | None, labels) -> _LevelScore:
    """The sums of _level_score over ``blocks(y0, y1)`` (A, B and the usable blocks of those
    block rows) of a level of ``shape`` blocks, its bands sized for ``cost`` (DownSource)."""
    exponent = bound_exponent(max(limit_a, limit_b) ** 2)
    h, w = shape
    tile = tile or 0
    tiles = np.zeros((-(-h // tile), -(-w // tile), SUMS) if tile else (1, 1, SUMS), dtype=np.int64)
    keys = int(labels.max()) + 1 if labels is not None and labels.size else 0
    islands = np.zeros((keys, SUMS), dtype=np.int64) if labels is not None else None

    def band(y0, y1):
        island = labels[y0:y1, :-1] if labels is not None else None
        return y0, clipped_sums(*blocks(y0, y1), limit_a, limit_b, exponent, tile, y0, island, keys)

    def combine(result):
        y0, (band_tiles, band_islands) = result
        first = y0 // tile if tile else 0
        tiles[first : first + len(band_tiles)] += band_tiles
        if islands is not None:
            islands[...] += band_islands

    reduce_bands(band, combine, h, w * cost)
    total = [int(x) for x in tiles.reshape(-1, SUMS).sum(axis=0)]
    result = _LevelScore(_score(*(float(parts_total(float(total[k]), float(total[k + 1]), exponent)) for k in (0, 2, 4))))
    if tile:
        s_ab, s_aa, s_bb = (
            parts_total(tiles[..., k].astype(np.float64), tiles[..., k + 1].astype(np.float64), exponent) for k in (0, 2, 4)
        )
        energy = s_aa + s_bb
        with np.errstate(invalid="ignore", divide="ignore"):
            result.tile_scores = np.where((energy > 0) & (tiles[..., 6] >= 0.25 * tile * tile), 2.0 * s_ab / energy, 0.0)
    if islands is not None:
        sums = [parts_total(islands[:, k].astype(np.float64), islands[:, k + 1].astype(np.float64), exponent) for k in (0, 2, 4)]
        result.island_sums = (*sums, islands[:, 6])
    return result


def _band_blocks(source, min_z: float, y0: int, y1: int, following=None, per_band=None, top=None):
    """A, B and the usable blocks of block rows y0..y1 of a level source (texel rows y0..y1 and
    the one below): one band of _level_blocks in arrays of its own (_band_pass's other
    arguments as there)."""
    h, w = source.shape
    rows = max(0, min(y1, h - 1) - y0)
    a, b = np.zeros((rows, max(0, w - 1))), np.zeros((rows, max(0, w - 1)))
    block_ok = np.zeros(a.shape, dtype=bool)
    _band_pass(source, min_z, y0, y1, (a, b, block_ok), following, per_band, top)
    return a, b, block_ok


def _streamed_first(source, min_z: float, want_next: bool, per_band=None):
    """Pass 1 of _streamed_level: (the usable blocks, the counts of the top bits of |A| and of
    |B|, the next mip when ``want_next``); ``per_band`` as in _level_blocks."""
    h, w = source.shape
    cost = getattr(source, "cost", 1)
    nh, nw = h // 2, w // 2
    following = (tuple(np.zeros((nh, nw)) for _ in range(3)), np.zeros((nh, nw), dtype=bool)) if want_next else None
    state = {"count": 0, "first": [np.zeros(1 << _bands.DIGIT, dtype=np.int64) for _ in range(2)]}

    def first_pass(y0, y1):
        top = [np.zeros(1 << _bands.DIGIT, dtype=np.int64) for _ in range(2)]
        block_ok = _band_blocks(source, min_z, y0, y1, following, per_band, top)[2]
        return int(np.count_nonzero(block_ok)), top[0], top[1]

    def add_first(result):
        count, first_a, first_b = result
        state["count"] += count
        state["first"][0] += first_a
        state["first"][1] += first_b

    reduce_bands(first_pass, add_first, h, w * cost)
    return state["count"], state["first"], following


def _streamed_level(source, min_z: float, want_next: bool, tile: int | None, labels, first=None):
    """_level_blocks then _level_score without the level's whole block arrays: pass 1 counts the
    usable blocks and the top bits of |A| and |B| (and box-filters the next mip when it is
    kept), the clip limits are selected exactly from the bits (bands.select, a pass or two
    more), and the sums pass computes the blocks once more. The same score, tiles and island
    sums as the whole-array passes. ``first``: pass 1's result made already (level0_pass)."""
    h, w = source.shape
    bh, bw = max(0, h - 1), max(0, w - 1)
    cost = getattr(source, "cost", 1)
    count, firsts, following = first if first is not None else _streamed_first(source, min_z, want_next)
    if count < MIN_BLOCKS:
        return _LevelScore(None), following

    def magnitudes(y0, y1):
        a, b, block_ok = _band_blocks(source, min_z, y0, min(y1, bh))
        return np.abs(a[block_ok]), np.abs(b[block_ok])

    def walk(consume, combine):
        reduce_bands(lambda y0, y1: consume(magnitudes(y0, y1)), combine, bh, bw * cost)

    k = int(0.99 * (count - 1))
    limits = select(walk, [(0, k), (1, k)], firsts)

    def blocks(y0, y1):
        return _band_blocks(source, min_z, y0, y1)

    return _level_sums(blocks, (bh, bw), cost, limits[0, k], limits[1, k], tile, labels), following


def green_convention(normals: np.ndarray, valid: np.ndarray, thresholds, labels: np.ndarray | None = None) -> GreenVerdict:
    """Decide the green convention of a decoded tangent-space map.

    normals : (h, w, 3) float64 decoded (not necessarily unit) normals, mip 0
    valid : (h, w) bool, texels to use (island interiors with a mesh)
    thresholds : validate.options.Thresholds
    labels : (h, w) int island id per texel (-1 outside) for the per-island vote, or None
    """
    # The slopes -nx/nz and ny/nz do not depend on |n|, so mip 0 is used as decoded (saves two
    # full-size passes); only the box-filtered mips are renormalized.
    return green_from_source(ArraySource(normals, valid & (normals[..., 2] != 0.0)), thresholds, labels)


def green_from_source(source, thresholds, labels: np.ndarray | None = None, level0=None) -> GreenVerdict:
    """green_convention on a level-0 source: ``source(y0, y1)`` gives ((x, y, z) planes, valid)
    of those rows (valid already excluding nz == 0), ``source.shape`` is (h, w), ``source.whole()``
    both for every row. Levels are walked in row bands (bands.py): the verdict does not depend
    on the band height.

    Steps: 1. the curl score per mip (tiles and islands at mip 0) and the integration check;
    2. the per-island vote; 3. the tile vote on the evidence's side; 4. the decision rule.
    ``level0``: level0_pass of the same source values and thresholds, made while the map was
    read (the same verdict; it is not used when its plan is not this run's)."""
    t = thresholds
    mip_scores, tile_scores, island_sums, residual_gl, residual_dx = _scores(source, t, labels, level0)
    scored = [s for s in mip_scores if s is not None]
    median = _bands.median(scored) if scored else None
    result = GreenVerdict(INCONCLUSIVE, "too few usable texels", mip_scores, median, 0, 0, residual_gl, residual_dx)
    if island_sums is not None:
        result.islands = _island_votes(island_sums, t)
    if median is None:
        return result
    # Tiles are counted on the side of the evidence (for the report, the median's when the mips
    # do not give one).
    side = evidence_side(scored, t.green_mip_conflict) or (1.0 if median > 0 else -1.0)
    if tile_scores is not None:
        strong = np.abs(tile_scores) > t.green_tile_min_score
        result.tiles_voting = int(np.count_nonzero(strong))
        result.tiles_agreeing = int(np.count_nonzero(strong & (np.sign(tile_scores) == side)))
    result.verdict, result.reason = decide(
        scored, median, result.tiles_voting, result.tiles_agreeing, residual_gl, residual_dx, result.islands, t
    )
    return result


def _level_plan(shape, t) -> tuple[bool, bool]:
    """(whether a level of ``shape`` keeps its block arrays whole, whether it keeps the next mip)."""
    h, w = shape
    more = 1 < t.green_mips and min(h, w) >= 4
    return _block_bytes((h, w)) <= _bands.WHOLE_BYTES, more and _stored_bytes((h // 2, w // 2)) <= _bands.WHOLE_BYTES


@dataclass
class Level0:
    """Pass 1 over level 0 made ahead (level0_pass): what it computed and for which plan."""

    plan: tuple
    result: tuple


def level0_pass(source, thresholds, per_band=None) -> Level0:
    """_scores' first pass over level 0 of ``source`` (the whole level's blocks, or the streamed
    level's counts), made ahead of the rest of the green check: while the map is still being
    decoded, ``source`` waiting for its rows. ``per_band(y0, y1)`` runs on each band's thread."""
    t = thresholds
    whole, keep_next = _level_plan(source.shape, t)
    if whole:
        result = _level_blocks(source, t.green_min_z, keep_next, per_band)
    else:
        result = _streamed_first(source, t.green_min_z, keep_next, per_band)
    return Level0((source.shape, whole, keep_next, t.green_min_z, t.green_mips), result)


def _scores(source, t, labels, level0=None):
    """Step 1: (score per mip, tile scores and island sums of mip 0, residual_gl, residual_dx).

    Mips 1.. are box-filtered from the level above while it is walked; the integration check
    runs on the first level no larger than FFT_MAX_SIZE (or filters the last one down to it)."""
    residuals = None
    mip_scores: list[float | None] = []
    tile_scores = island_sums = None
    level_source, last, following = source, None, None
    for level in range(t.green_mips):
        if level:
            if min(level_source.shape) < 4:
                break
            # the next mip as _level_blocks kept it, or streamed from this one when too big to keep
            level_source = ArraySource(*following) if following is not None else DownSource(level_source)
        h, w = level_source.shape
        if residuals is None and max(h, w) <= FFT_MAX_SIZE:
            # Reuse the mip chain for the integration check instead of filtering mip 0 again.
            residuals = integration_residuals(*level_source.whole(), t.green_min_z)
        more = level + 1 < t.green_mips and min(h, w) >= 4
        keep_next = more and _stored_bytes((h // 2, w // 2)) <= _bands.WHOLE_BYTES
        tile, level_labels = (int(t.green_tile_size), labels) if level == 0 else (None, None)
        whole = _block_bytes((h, w)) <= _bands.WHOLE_BYTES
        ahead = None
        if level == 0 and level0 is not None and level0.plan == ((h, w), whole, keep_next, t.green_min_z, t.green_mips):
            ahead, level0.result = level0.result, None  # held here only: freed with the level
        if whole:
            a, b, block_ok, following, top = ahead if ahead is not None else _level_blocks(level_source, t.green_min_z, keep_next)
            del ahead
            scored_level = _level_score(a, b, block_ok, tile, level_labels, top)
            del a, b, block_ok, top
        else:  # the level's block arrays would not fit: its passes recompute them band by band
            scored_level, following = _streamed_level(level_source, t.green_min_z, keep_next, tile, level_labels, ahead)
            del ahead
        last = level_source
        mip_scores.append(scored_level.score)
        if level == 0:
            tile_scores, island_sums = scored_level.tile_scores, scored_level.island_sums
    if residuals is None:
        residuals = integration_residuals(*last.whole(), t.green_min_z)
    return mip_scores, tile_scores, island_sums, residuals[0], residuals[1]


def _island_votes(island_sums, t) -> dict:
    """Step 2: each island's score, and the decisive islands on each side."""
    s_ab, s_aa, s_bb, count = island_sums
    energy = s_aa + s_bb
    with np.errstate(invalid="ignore", divide="ignore"):
        scores = np.where(energy > 0, 2.0 * s_ab / energy, 0.0)
    decisive = (count >= t.island_min_blocks) & (np.abs(scores) > t.green_tile_min_score)
    return {
        "scores": scores,
        "blocks": count,
        "gl": np.flatnonzero(decisive & (scores > 0)),
        "dx": np.flatnonzero(decisive & (scores < 0)),
    }


def _name(side: float) -> str:
    return "OpenGL" if side > 0 else "DirectX"


def evidence_side(scored: list[float], floor: float) -> float:
    """+1 (OpenGL) or -1 (DirectX): the sign of the mips whose score counts (|s| >= floor),
    0.0 when none counts or they count for both sides. Not the median's sign: where most mips
    hold nothing (scores ~0.005 either way), that sign is noise."""
    positive = any(s >= floor for s in scored)
    negative = any(s <= -floor for s in scored)
    return 1.0 if positive and not negative else -1.0 if negative and not positive else 0.0


def decide(
    scored: list[float], median: float, tiles_voting: int, tiles_agreeing: int, residual_gl, residual_dx, islands: dict, t
) -> tuple[str, str]:
    """(verdict, reason) by the decision rule of docs/validate.md: every piece of evidence that
    exists must point the same way, clearly; anything else is INCONCLUSIVE, never a guess.

    1. The mips agree: a mip counts for a side when |s| >= green_mip_conflict; no verdict when
       mips count for both sides, or none counts. The side is the one the counting mips are on.
    2. At least green_tile_agreement of the voting tiles (|s| > green_tile_min_score) on the side
       (``tiles_agreeing`` counted against that side).
    3. The integration, where it ran, must clearly prefer the side: the side's unexplained
       gradient energy at most (1 - green_fit_margin) times the other's.
    4. |median| >= green_min_score; where 1-3 hold and only this fails, a majority of at least
       island_min_agreement of >= 3 decisive islands on the side decides instead.
    """
    floor = t.green_mip_conflict
    side = evidence_side(scored, floor)
    if any(s >= floor for s in scored) and any(s <= -floor for s in scored):
        return INCONCLUSIVE, f"mip levels disagree in sign (a mip counts for a side from |s| >= {floor:g})"
    if side == 0.0:
        return INCONCLUSIVE, f"weak evidence (no mip scores |s| >= {floor:g})"
    if tiles_voting and tiles_agreeing < t.green_tile_agreement * tiles_voting:
        return INCONCLUSIVE, f"tiles disagree ({tiles_agreeing} of {tiles_voting} voting tiles agree)"
    if residual_gl is not None and residual_dx is not None:
        own, other = (residual_gl, residual_dx) if side > 0 else (residual_dx, residual_gl)
        if not own <= (1.0 - t.green_fit_margin) * other:
            prefers = "no clear preference" if own <= other else f"a preference for {_name(-side)}"
            return INCONCLUSIVE, (
                f"the integration shows {prefers} (a verdict needs {100 * t.green_fit_margin:g}% less "
                "unexplained gradient on its side)"
            )
    if abs(median) >= t.green_min_score:
        # |median| >= green_min_score > floor puts the median on the counting mips' side.
        return (GL if side > 0 else DX), "curl score"
    reason = f"weak evidence (|median score| {abs(median):.3f} < {t.green_min_score})"
    # Baked atlases score weakly as a whole but their islands are near-unanimous (normalmap-validation.md §3.2:
    # Lantern 214/214 tiles): when weakness is the only thing missing, a clear island majority on
    # the evidence's side decides.
    if islands:
        n_gl, n_dx = len(islands["gl"]), len(islands["dx"])
        voters = n_gl + n_dx
        own = n_gl if side > 0 else n_dx
        if voters >= 3 and own >= t.island_min_agreement * voters:
            return (GL if side > 0 else DX), f"island vote ({own} of {voters} decisive islands)"
    return INCONCLUSIVE, reason


def working_bytes(height: int, width: int, mips: int) -> int:
    """The most bytes the green check holds in whole-level arrays at once for an (h, w) mip 0
    and ``mips`` levels (_scores' choices: a level's block arrays and the next mip are kept
    whole only within bands.WHOLE_BYTES each), for validate's memory estimate."""
    shape, current, peak = (height, width), 0, 0
    for level in range(mips):
        if level and min(shape) < 4:
            break
        following = (shape[0] // 2, shape[1] // 2)
        keep = level + 1 < mips and min(shape) >= 4 and _stored_bytes(following) <= _bands.WHOLE_BYTES
        blocks = _block_bytes(shape) if _block_bytes(shape) <= _bands.WHOLE_BYTES else 0
        peak = max(peak, current + blocks + (_stored_bytes(following) if keep else 0))
        current, shape = (_stored_bytes(following) if keep else 0), following
    return peak
