"""Image files for the preview, read through tangentbake/io/images.py (the one reader: size checks
before decoding, one-line errors, embedded images through a temporary file).

Reading: any format OpenImageIO reads; 8- and 16-bit integer images (and other integer widths,
read as 16-bit) are decoded in float64 as value / (2^bits − 1) (exactly what a GPU's UNORM
sampler does), then stored as the caller asks (float64 by default; the preview's textures are
float32, see scene.TEXTURE_DTYPE); half and float images as stored, non-finite values refused.

Writing goes through tangentbake/io/images.py's AtomicOutputs, the one image writer.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from ..gltf.material import linear_to_srgb, srgb_to_linear
from ..io.images import DEFAULT_MAX_PIXELS, read_stored, read_stored_bytes

# Images larger than this are refused before any pixel is decoded (a PNG can declare 100000 x
# 100000 in a few bytes): 16384 x 16384, the largest texture GPUs take.
MAX_PIXELS = DEFAULT_MAX_PIXELS


def _at_most_64_channels(channels: int, _stored_type: str) -> str | None:
    return f"image declares {channels} channels (more than 64): refused before decoding" if channels > 64 else None


# Colour as OpenImageIO decodes it by default (colour premultiplied by alpha), every channel,
# one channel allowed (grey textures).
_POLICY = {"min_channels": 1, "max_channels": 64, "accept": _at_most_64_channels, "unassociated_alpha": False}


def read_image(path, label: str | None = None, dtype=np.float64, srgb: bool = False) -> np.ndarray:
    """(h, w, c) ``dtype`` in [0, 1] (row 0 at the image top). Errors name ``label`` or the path.

    srgb: decode the sRGB curve as well (base colour textures). Integer images are decoded
    through a table of their 2^bits levels, computed in float64 and rounded to ``dtype`` once,
    so a float32 texture holds the float64 decode correctly rounded, and no float64 copy of
    the image is ever made.
    """
    name = label or os.fspath(path)
    return _decoded(read_stored(path, name, name, MAX_PIXELS, **_POLICY), name, dtype, srgb)


def read_image_bytes(data: bytes, mime: str | None, label: str, dtype=np.float64, srgb: bool = False) -> np.ndarray:
    """An embedded image (GLB buffer view or data: URI)."""
    return _decoded(read_stored_bytes(data, label, label, mime, MAX_PIXELS, **_POLICY), label, dtype, srgb)


def _decoded(stored, name: str, dtype, srgb: bool) -> np.ndarray:
    pixels = stored.levels[0]
    top = {"uint8": 255, "uint16": 65535}.get(stored.kind)
    if top is not None:
        levels = np.arange(top + 1, dtype=np.float64) / float(top)
        if srgb:
            levels = srgb_to_linear(levels)
        return levels.astype(dtype)[pixels]
    if not np.isfinite(pixels).all():
        raise InputError(name, "image holds non-finite values")
    if srgb:
        return srgb_to_linear(pixels.astype(np.float64)).astype(dtype)
    return pixels.astype(dtype)


def encode_8bit(c: np.ndarray, srgb: bool) -> np.ndarray:
    """round(255·srgb(clip(c, 0, 1))) as uint8 (or without the curve)."""
    c = np.clip(c, 0.0, 1.0)
    if srgb:
        c = linear_to_srgb(c)
    return np.round(255.0 * c).astype(np.uint8)
