"""The PNG writer of bake-map's maps (tangentbake/io/png.py): a valid file whose pixels read back
exactly, whose zlib stream (cut into blocks compressed apart) is one stream with the right
Adler-32, and whose bytes do not depend on how the blocks are spread over threads."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from tangentbake.io import png
from tangentbake.io.images import oiio


def _chunks(data: bytes):
    assert data[:8] == png.SIGNATURE
    at = 8
    while at < len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind, body = data[at + 4 : at + 8], data[at + 8 : at + 8 + length]
        (crc,) = struct.unpack(">I", data[at + 8 + length : at + 12 + length])
        assert crc == zlib.crc32(kind + body)
        yield kind, body
        at += 12 + length


def _decode(data: bytes) -> np.ndarray:
    """The pixels of a file png.encode wrote, decoded here (zlib checks the Adler-32)."""
    chunks = list(_chunks(data))
    assert [kind for kind, _ in chunks][0] == b"IHDR" and chunks[-1] == (b"IEND", b"")
    width, height, depth, color, *_ = struct.unpack(">IIBBBBB", chunks[0][1])
    channels = {0: 1, 4: 2, 2: 3, 6: 4}[color]
    rows = np.frombuffer(zlib.decompress(b"".join(body for kind, body in chunks if kind == b"IDAT")), np.uint8)
    rows = rows.reshape(height, -1)
    assert (rows[:, 0] == png.UP).all()
    raw = np.cumsum(rows[:, 1:], axis=0, dtype=np.uint8)  # Up undone: each row plus the one above, modulo 256
    dtype = ">u2" if depth == 16 else np.uint8
    return raw.view(dtype).reshape(height, width, channels).astype(np.uint16 if depth == 16 else np.uint8)


SHAPES = [
    ((300, 257, 3), np.uint8),
    ((129, 5, 3), np.uint16),
    ((1, 1, 3), np.uint8),
    ((128, 7, 1), np.uint8),
    ((257, 3, 4), np.uint16),
    ((256, 9, 2), np.uint8),
]


@pytest.mark.parametrize("shape,dtype", SHAPES)
def test_the_pixels_read_back_exactly(shape, dtype, tmp_path):
    rng = np.random.default_rng(3)
    pixels = rng.integers(0, np.iinfo(dtype).max + 1, size=shape).astype(dtype)
    data = png.encode(pixels, 2)
    np.testing.assert_array_equal(_decode(data), pixels)
    if shape[2] in (1, 3):  # and as OpenImageIO reads them (it would associate an alpha)
        path = tmp_path / "map.png"
        png.write(path, pixels if shape[2] == 3 else pixels[:, :, 0], 2)
        image = oiio().ImageInput.open(str(path))
        back = np.asarray(image.read_image(format="uint16" if dtype == np.uint16 else "uint8"))
        image.close()
        np.testing.assert_array_equal(back.reshape(shape), pixels)


def test_the_bytes_do_not_depend_on_the_threads_and_the_stream_is_split_into_blocks(monkeypatch):
    y, x = np.mgrid[0:700, 0:300]
    pixels = np.stack([(x * 3 + y) % 256, (y * 5) % 256, (x * y) % 256], axis=2).astype(np.uint8)
    threaded = png.encode(pixels, 2)
    monkeypatch.setattr(png, "parallel_map", lambda function, items: [function(item) for item in reversed(list(items))][::-1])
    assert png.encode(pixels, 2) == threaded
    # more than one block (700 rows), one zlib stream, one Adler-32 of all the filtered rows
    stream = b"".join(body for kind, body in _chunks(threaded) if kind == b"IDAT")
    decompressor = zlib.decompressobj()
    rows = decompressor.decompress(stream)
    assert decompressor.eof and decompressor.unused_data == b"" and len(rows) == 700 * (1 + 900)
    assert struct.unpack(">I", stream[-4:])[0] == zlib.adler32(rows)
    assert 700 > png.BLOCK_ROWS


def test_adler32_of_joined_blocks():
    rng = np.random.default_rng(1)
    a, b = rng.bytes(5000), rng.bytes(70001)
    assert png._adler32_combine(zlib.adler32(a), zlib.adler32(b), len(b)) == zlib.adler32(a + b)
    assert png._adler32_combine(zlib.adler32(a), 1, 0) == zlib.adler32(a)


@pytest.mark.parametrize(
    "pixels", [np.zeros((4, 4, 3), np.float32), np.zeros((4, 4, 5), np.uint8), np.zeros((0, 4, 3), np.uint8)]
)
def test_what_it_cannot_write_is_refused(pixels):
    with pytest.raises(ValueError, match="png:"):
        png.encode(pixels)
