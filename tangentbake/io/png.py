"""PNG writing on every core: the rows' deflate stream cut into fixed blocks compressed side by side.

A PNG's image data is one zlib stream of its filtered rows (each row a filter byte and its
samples, 16-bit samples big-endian). Deflate streams concatenate: each block of ``BLOCK_ROWS``
rows is compressed on its own (a raw deflate stream, ended by a sync flush that closes it on a
byte boundary without marking it the last), the last one finished, and the zlib header and the
Adler-32 of all the rows put around them. The blocks are fixed by the image's size alone, never
by the number of threads, so the file's bytes are the same on any machine with the same zlib and
whatever the thread count; zlib releases the GIL while it compresses, so the blocks run on all
cores. Each row is filtered with Up (its bytes minus the row above, modulo 256), which suits the
smooth maps bake-map writes; the compression level is zlib's.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from ..arrays import parallel_map

SIGNATURE = b"\x89PNG\r\n\x1a\n"
BLOCK_ROWS = 128  # rows per independently compressed block
UP = 2  # the PNG row filter "Up"
IDAT_BYTES = 1 << 24  # the zlib stream in chunks of at most this many bytes
COLOR_TYPES = {1: 0, 2: 4, 3: 2, 4: 6}  # channels -> grey, grey + alpha, RGB, RGBA


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def filtered_rows(raw: np.ndarray, start: int, stop: int) -> np.ndarray:
    """(stop - start, 1 + row bytes) uint8: rows [start, stop) of the (h, row bytes) image
    ``raw``, each its filter byte (Up) and its bytes minus the row above's (modulo 256)."""
    rows = np.zeros((stop - start, raw.shape[1] + 1), dtype=np.uint8)
    rows[:, 0] = UP
    above = raw[start - 1 : stop - 1] if start else np.concatenate([np.zeros_like(raw[:1]), raw[: stop - 1]])
    np.subtract(raw[start:stop], above, out=rows[:, 1:])  # uint8 arithmetic wraps modulo 256
    return rows


def _adler32_combine(first: int, second: int, length: int) -> int:
    """The Adler-32 of two byte strings one after the other, from each one's and the second's length."""
    modulus = 65521
    a1, b1 = first & 0xFFFF, first >> 16
    a2, b2 = second & 0xFFFF, second >> 16
    a = (a1 + a2 - 1) % modulus
    b = (b1 + b2 + length * (a1 - 1)) % modulus
    return (b << 16) | a


def encode(pixels: np.ndarray, level: int = 6) -> bytes:
    """The PNG file of ``pixels``: (h, w) or (h, w, c) with c in 1-4, uint8 or uint16."""
    if pixels.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"png: samples must be uint8 or uint16, not {pixels.dtype}")
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    height, width = pixels.shape[:2]
    if channels not in COLOR_TYPES or height < 1 or width < 1:
        raise ValueError(f"png: cannot write an image of shape {pixels.shape}")
    raw = pixels.astype(">u2") if pixels.dtype == np.uint16 else pixels
    raw = np.ascontiguousarray(raw).view(np.uint8).reshape(height, -1)

    def block(start):
        stop = min(start + BLOCK_ROWS, height)
        rows = filtered_rows(raw, start, stop)
        compressor = zlib.compressobj(level, zlib.DEFLATED, -15)  # raw deflate: the header is written once
        data = compressor.compress(rows) + compressor.flush(zlib.Z_FINISH if stop == height else zlib.Z_SYNC_FLUSH)
        return data, zlib.adler32(rows), rows.size

    blocks = parallel_map(block, range(0, height, BLOCK_ROWS))
    adler = 1
    for _, checksum, length in blocks:
        adler = _adler32_combine(adler, checksum, length)
    depth = 16 if pixels.dtype == np.uint16 else 8
    header = struct.pack(">IIBBBBB", width, height, depth, COLOR_TYPES[channels], 0, 0, 0)
    stream = b"".join([b"\x78\x5e"] + [data for data, _, _ in blocks] + [struct.pack(">I", adler)])  # zlib: deflate, 32K window
    idat = [_chunk(b"IDAT", stream[i : i + IDAT_BYTES]) for i in range(0, len(stream), IDAT_BYTES)]
    return b"".join([SIGNATURE, _chunk(b"IHDR", header), *idat, _chunk(b"IEND", b"")])


def write(path, pixels: np.ndarray, level: int = 6) -> None:
    """Write ``pixels`` as a PNG file at ``path`` (see :func:`encode`)."""
    data = encode(pixels, level)
    with open(path, "wb") as f:
        f.write(data)
