"""The compiled versions of the green check's block kernels (tangentbake/_validate.c): they move
arrays into and out of the C functions and do nothing else.

Each has exactly the signature and results of its numpy twin in validate/green.py (named in its
docstring), which is decorated with ``kernels.twin``: tangentbake/kernels.py alone decides which
one runs, and tests/test_native.py holds every pair to bit equality. The C functions release the
GIL, so the row bands of bands.map_bands run on every core.
"""

from __future__ import annotations

import numpy as np

from .. import kernels

_native = kernels.native()  # None where the extension is not built


def _c(array: np.ndarray, dtype) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=dtype)


def _bytes(mask: np.ndarray) -> np.ndarray:
    return _c(mask, np.bool_).view(np.uint8)


def _writable(target: np.ndarray, dtype):
    """(a C-contiguous buffer of ``target``'s shape to write into, then a function that puts it in
    ``target``): the target itself when it already is one."""
    if target.dtype == dtype and target.flags.c_contiguous and target.flags.writeable:
        return target, lambda: None
    buffer = np.zeros(target.shape, dtype=dtype)
    return buffer, lambda: target.__setitem__(Ellipsis, buffer)


def block_terms(nx, ny, nz, valid, min_z, a, b, block_ok, top=None):
    """green.block_terms compiled."""
    rows, width = valid.shape
    outs = [_writable(a, np.float64), _writable(b, np.float64), _writable(block_ok, np.bool_)]
    counts = [_writable(t, np.int64) for t in top] if top is not None else []
    _native.green_blocks(
        _c(nx, np.float64), _c(ny, np.float64), _c(nz, np.float64), _bytes(valid), rows, width, float(min_z),
        outs[0][0], outs[1][0], outs[2][0].view(np.uint8), *(c[0] for c in counts),
    )  # fmt: skip
    for _, finish in outs + counts:
        finish()


def box_down(nx, ny, nz, valid, out_x, out_y, out_z, out_ok):
    """green.box_down compiled."""
    rows, width = valid.shape
    rows -= rows % 2
    planes = [_c(c[:rows], np.float64) for c in (nx, ny, nz)]
    outs = [_writable(target, np.float64) for target in (out_x, out_y, out_z)] + [_writable(out_ok, np.bool_)]
    _native.green_down(*planes, _bytes(valid[:rows]), rows, width, *(o[0] for o in outs[:3]), outs[3][0].view(np.uint8))
    for _, finish in outs:
        finish()


# texel_codes' arithmetic four texels at a time where the CPU has AVX2 (the same bits; the tests
# run both paths). (green_codes' slope rows the same way were slower: 16.8 against 11.0 ms on a
# 513-row band of an 8-bit 4096² map, its per-code lookups being the work, not the square root.)
WIDE = True


def code_blocks(raw, tables, valid, min_z, a, b, block_ok, down, top):
    """green.code_blocks compiled (uint8 or uint16 codes; the twin decides, see its ``when``)."""
    rows, width, stride = raw.shape
    bits = 8 * raw.dtype.itemsize
    empty_f, empty_b = np.zeros(0), np.zeros(0, np.uint8)
    outs = [_writable(a, np.float64), _writable(b, np.float64), _writable(block_ok, np.bool_)]
    down_rows = 2 * down[0].shape[0] if down is not None else 0
    if down is not None:
        outs += [_writable(target, np.float64) for target in down[:3]] + [_writable(down[3], np.bool_)]
    targets = [o[0] for o in outs]
    counts = [_writable(t, np.int64) for t in top] if top is not None else []
    _native.green_codes(
        _c(raw, raw.dtype), bits, rows, width, stride, _c(tables, np.float64), _bytes(valid) if valid is not None else empty_b,
        float(min_z), targets[0], targets[1], targets[2].view(np.uint8), down_rows,
        *(targets[3:6] if down is not None else [empty_f] * 3), targets[6].view(np.uint8) if down is not None else empty_b,
        *([c[0] for c in counts] if counts else [np.zeros(0, np.int64)] * 2),
    )  # fmt: skip
    for _, finish in outs + counts:
        finish()


def kth_magnitude(values, ok, k):
    """green.kth_magnitude compiled."""
    return _native.kth_magnitude(_c(values, np.float64).reshape(-1), _bytes(ok).reshape(-1), int(k))


def clip_limits(a, b, ok, k, top):
    """green.clip_limits compiled: the two selections at once, the second on a thread of its own
    (the kernel releases the GIL; it reads the arrays in place), or one after the other where no
    thread can be started."""
    import threading

    mask = _bytes(ok).reshape(-1)
    calls = [
        (_c(values, np.float64).reshape(-1), mask, int(k)) + (() if top is None else (_c(top[i], np.int64),))
        for i, values in enumerate((a, b))
    ]
    found: list = [None, None]

    def second():
        try:
            found[1] = _native.kth_magnitude(*calls[1])
        except BaseException as error:  # raised on the calling thread below
            found[1] = error

    helper = threading.Thread(target=second, daemon=True)
    try:
        helper.start()
    except RuntimeError:  # "can't start new thread"
        helper = None
    found[0] = _native.kth_magnitude(*calls[0])
    if helper is None:
        second()
    else:
        helper.join()
    if isinstance(found[1], BaseException):
        raise found[1]
    return found[0], found[1]


def clipped_sums(a, b, block_ok, limit_a, limit_b, exponent, tile, y0, labels, keys):
    """green.clipped_sums compiled."""
    from .bands import PART, part_scale

    rows, width = block_ok.shape
    tw, first = (-(-width // tile), y0 // tile) if tile else (1, 0)
    th = (y0 + rows - 1) // tile - first + 1 if tile and rows else 1
    tiles = np.zeros((th, tw, 7), dtype=np.int64)
    islands = np.zeros((keys if labels is not None else 0, 7), dtype=np.int64)
    _native.green_sums(
        _c(a, np.float64), _c(b, np.float64), _bytes(block_ok), rows, width, float(limit_a), float(limit_b),
        part_scale(exponent), PART, int(tile or 0), int(y0),
        _c(labels, np.int64) if labels is not None else np.zeros(0, np.int64), int(keys) if labels is not None else -1,
        tiles, islands,
    )  # fmt: skip
    return tiles, (islands if labels is not None else None)


def decode_planes(raw, tables, channels):
    """normalmap.decode_planes compiled (uint8 codes; the twin decides, see its ``when``)."""
    rows, width, stride = raw.shape
    planes = [np.zeros((rows, width)) for _ in range(channels)]
    empty = np.zeros(0)
    _native.decode_codes(
        _c(raw, np.uint8), rows, width, stride, int(channels), _c(tables, np.float64), *(planes + [empty] * (3 - channels))
    )
    return planes


def pack_codes(raw, channels, keys):
    """normalmap.pack_codes compiled (uint8 codes; the twin decides, see its ``when``)."""
    rows, width, stride = raw.shape
    target, finish = _writable(keys, np.int32)
    _native.pack_codes(_c(raw, np.uint8), rows, width, stride, int(channels), target)
    finish()


def code_histogram(keys, mask, limit):
    """normalmap.code_histogram compiled."""
    mask = _bytes(mask).reshape(-1) if mask is not None else np.zeros(0, np.uint8)
    pairs = _native.code_histogram(_c(keys, np.int32).reshape(-1), mask, int(limit))
    pairs = np.frombuffer(pairs, dtype=np.int64).reshape(-1, 2)
    return pairs[:, 0].copy(), pairs[:, 1].copy()


def hypothesis_counts(codes, weights, tables, tol, spread, lengths):
    """normalmap.hypothesis_counts compiled."""
    counts = np.zeros(5, dtype=np.int64)
    target, finish = _writable(lengths, np.float64)
    _native.hypothesis_counts(
        _c(codes, np.int32).reshape(-1), len(codes), _c(weights, np.int64) if weights is not None else np.zeros(0, np.int64),
        _c(tables, np.float64), tables.shape[1], float(tol), float(spread), target, counts,
    )  # fmt: skip
    finish()
    return [int(v) for v in counts]


def unit_sums(n, safe, mask, plausible, exponent):
    """normalmap.unit_sums compiled; a band with a value outside the parts' bound (or not finite)
    is left to the numpy twin, which decides what it gives."""
    from .bands import PART, part_scale

    out = np.zeros(8, dtype=np.int64)
    count = safe.size
    empty = np.zeros(0, np.uint8)
    done = _native.unit_sums(
        _c(n, np.float64).reshape(-1), _c(safe, np.float64).reshape(-1), _bytes(mask).reshape(-1),
        _bytes(plausible).reshape(-1) if plausible is not None else empty, count, part_scale(exponent), PART, out,
    )  # fmt: skip
    if not done:  # the twin, found through the registry (normalmap imports this module)
        return kernels.TWINS["tangentbake.validate.normalmap.unit_sums"].numpy(n, safe, mask, plausible, exponent)
    return tuple(int(v) for v in out)


_CODE_TABLES: dict = {}  # eps -> (normal component of every 16-bit code, its clipped flag)


def _code_tables(eps: float):
    """The standard decoding of every 16-bit code (to_unit, then decode: 2 c - 1) and whether it
    is clipped (normalmap._clipped's comparisons), made by the same expressions as for a texel."""
    if eps not in _CODE_TABLES:
        c = np.arange(65536, dtype=np.uint16).astype(np.float64) / 65535.0
        clip = c <= eps
        clip |= c >= 1.0 - eps
        _CODE_TABLES[eps] = (2.0 * c - 1.0, clip.view(np.uint8))
    return _CODE_TABLES[eps]


def _box(y0, rows_hit, columns_hit):
    """BBox.partial's (first row, last row, columns) from the rows and columns a kernel marked."""
    rows = np.flatnonzero(rows_hit)
    if not len(rows):
        return None
    return y0 + int(rows[0]), y0 + int(rows[-1]), columns_hit.view(np.bool_)


def texel_codes(raw, y0, mask, eps, tol, limits, with_clipping, exponent, deviation, tilt):
    """normalmap.texel_codes compiled; a band with a part outside the parts' bound is left to the
    numpy twin, which decides what it gives."""
    from .bands import PART, part_scale

    rows, width, stride = raw.shape
    table, clip = _code_tables(float(eps))
    rows_hit, columns_hit = np.zeros((4, rows), np.uint8), np.zeros((4, width), np.uint8)
    counts, sums = np.zeros(7, np.int64), np.zeros(8, np.int64)
    out = [_writable(deviation, np.float64), _writable(tilt, np.float64)]
    done = _native.texel_codes(
        _c(raw, np.uint16).reshape(-1), rows, width, stride, table, clip if with_clipping else np.zeros(0, np.uint8),
        _bytes(mask).reshape(-1) if mask is not None else np.zeros(0, np.uint8), float(tol),
        float(limits[0]) if limits is not None else -1.0, -float(limits[1]) if limits is not None else 0.0,
        float(limits[2]) if limits is not None else 0.0,
        part_scale(exponent), PART, out[0][0].reshape(-1), out[1][0].reshape(-1), rows_hit, columns_hit, counts, sums,
        WIDE,
    )  # fmt: skip
    if not done or int(counts[6]) != deviation.size:
        return kernels.TWINS["tangentbake.validate.normalmap.texel_codes"].numpy(
            raw, y0, mask, eps, tol, limits, with_clipping, exponent, deviation, tilt
        )
    for _, finish in out:
        finish()
    sums = tuple(int(v) for v in sums)
    space = None
    if limits is not None:
        space = (
            int(counts[3]),
            int(counts[4]),
            int(counts[5]),
            _box(y0, rows_hit[3], columns_hit[3]),
            [sums[2:4], sums[4:6], sums[6:]],
        )
    boxes = [_box(y0, rows_hit[k], columns_hit[k]) for k in range(3)]
    clipped = (int(counts[2]), boxes[2]) if with_clipping else (0, None)
    return (int(counts[0]), boxes[0], int(counts[1]), boxes[1], *clipped, space, sums[:2])
