"""Image files for the preview, read through tangentbake/images.py (the one reader: size checks
before decoding, one-line errors, embedded images through a temporary file).

Reading: any format OpenImageIO reads; 8- and 16-bit integer images (and other integer widths,
read as 16-bit) are decoded in float64 as value / (2^bits − 1) (exactly what a GPU's UNORM
sampler does), then stored as the caller asks (float64 by default; the preview's textures are
float32, see scene.TEXTURE_DTYPE); half and float images as stored, non-finite values refused.

Writing is atomic: every output of a run is first written to a temporary file next to its
target, and only when all of them are complete are they renamed into place, so an error never
leaves a partial PNG behind, nor a new PNG beside a stale heat map.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError
from ..gltf.material import linear_to_srgb, srgb_to_linear
from ..images import DEFAULT_MAX_PIXELS, read_stored, read_stored_bytes
from ..images import first_line as _first_line
from ..images import oiio as _oiio
from ..quiet import native_output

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


def _hidden(text: str, temporary: str, path) -> str:
    """``text`` (a library's error) naming ``path`` where it names the temporary file."""
    return text.replace(temporary, str(path)).replace(os.path.basename(temporary), os.path.basename(str(path)))


class AtomicOutputs:
    """Collect (path, pixels) pairs, write each to a temporary file beside it, rename all at the end.

    pixels : (h, w) or (h, w, c); uint8 and uint16 are written as they are, anything else as float32.
    """

    def __init__(self):
        self._pending: list[tuple[Path, np.ndarray]] = []
        self._attributes: dict = {}

    def add(self, path, pixels: np.ndarray, attributes: dict | None = None) -> None:
        """Queue ``pixels`` for ``path``; ``attributes``: OpenImageIO output attributes of that
        file (such as PNG's compression level), none by default."""
        self._pending.append((Path(path), pixels))
        if attributes:
            self._attributes[len(self._pending) - 1] = dict(attributes)

    def commit(self) -> list[str]:
        """Write every queued image (files.AtomicFiles: each to a temporary beside it that keeps
        its suffix, since OpenImageIO picks the format from it; renamed all at the end; errors
        name the output, never the temporary)."""
        from ..files import AtomicFiles

        oiio = _oiio()
        with AtomicFiles(durable=False) as outputs:
            for number, (path, pixels) in enumerate(self._pending):
                if not path.parent.is_dir():
                    raise OutputError(f"{path}: cannot write: folder '{path.parent}' does not exist")
                attributes = self._attributes.get(number, {})
                outputs.stage(
                    path,
                    lambda temporary, p=path, x=pixels, a=attributes: _write_image(oiio, p, temporary, x, a),
                    keep_suffix=True,
                )
            outputs.commit()
        return [str(path) for path, _ in self._pending]


def _write_image(oiio, path, temporary: str, pixels: np.ndarray, attributes: dict) -> None:
    """``pixels`` into the file ``temporary`` with OpenImageIO; an error names ``path``."""
    height, width = pixels.shape[:2]
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    kind = {np.dtype(np.uint8): "uint8", np.dtype(np.uint16): "uint16"}.get(pixels.dtype, "float")
    out = oiio.ImageOutput.create(temporary)
    spec = oiio.ImageSpec(width, height, channels, kind)
    if channels in (2, 4):
        # the last channel is data (alpha, or Y of a two-channel normal map): written as
        # given, never used to un-premultiply the others
        spec.attribute("oiio:UnassociatedAlpha", 1)
    # OpenImageIO stamps EXR headers with the current time; an empty DateTime writes
    # none, so the same render gives the same bytes (docs/reproducibility.md)
    spec.attribute("DateTime", "")
    for name, value in attributes.items():
        spec.attribute(name, value)
    with native_output():
        if out is None or not out.open(temporary, spec):
            raise OutputError(f"{path}: cannot write ({_hidden(_first_line(oiio.geterror()), temporary, path)})")
        ok = out.write_image(np.ascontiguousarray(pixels if kind != "float" else pixels.astype(np.float32)))
        out.close()
    if not ok:
        raise OutputError(f"{path}: cannot write ({_hidden(_first_line(out.geterror()), temporary, path)})")
