"""Normal-map files for ``convert``: the stored codes and their bit depth in, codes out.

Reading goes through tangentbake/io/images.py (the one reader: size checks before decoding,
one-line errors) and keeps what :func:`tangentbake.preview.images.read_image` throws away: the
component type (8-bit, 16-bit, float) and the codes themselves, so an image-only conversion of
integer data is exact (a green flip of code c gives max − c, bit for bit), and the output keeps
the input's depth by default. The raw code values are read (never a colour conversion: a normal
map is linear data) with alpha unassociated, so a two-channel map stored grey + alpha keeps its X.

Writing goes through :class:`tangentbake.io.images.AtomicOutputs` (temporary file beside
the target, renamed when complete): an error never leaves a partial or half-converted file.
Integer codes are c = rint(clip(value, 0, 1) · (2^bits − 1)), rint rounding half to even, the
same bits on every CPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, OptionsError, OutputError
from ..io.images import DEFAULT_MAX_PIXELS, read_stored

MAX_PIXELS = DEFAULT_MAX_PIXELS  # 16384 x 16384, the largest texture GPUs take; larger is refused before decoding
MAX_CODE = {"8": 255, "16": 65535}
DTYPE = {"8": np.uint8, "16": np.uint16, "float": np.float32}
# Output formats by extension, and the depths each can hold (the first is the default for input
# of a depth the format cannot hold).
OUTPUT_FORMATS = {".png": ("8", "16"), ".exr": ("float",), ".tif": ("8", "16", "float"), ".tiff": ("8", "16", "float")}


@dataclass
class SourceMap:
    """A normal-map image as stored.

    codes : (h·w, k) uint8, uint16 or float32, k = 2 (R, G), 3 (RGB) or 4 (RGBA), rows from the
        image top
    depth : "8", "16" or "float" (half and float files are read as float32, losslessly)
    signed : float data with values below 0: stored as the vector n = c, not c = (n + 1) / 2
    """

    path: str
    width: int
    height: int
    channels: int
    depth: str
    codes: np.ndarray
    file_format: str
    signed: bool = False

    @property
    def layout(self) -> str:
        return {2: "rg", 3: "rgb", 4: "rgba"}[self.channels]

    def describe(self) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "channels": self.layout,
            "depth": self.depth,
            "format": self.file_format,
            "encoding": "signed" if self.signed else "unorm",
        }


def _convertible(channels: int, stored_type: str) -> str | None:
    """What convert refuses before decoding (images.read_stored's ``accept``)."""
    if channels > 4:
        return f"{channels}-channel image: convert reads RG, RGB and RGBA normal maps"
    if stored_type not in ("uint8", "uint16", "half", "float"):
        return f"{stored_type} pixels: convert reads 8- and 16-bit unsigned integer and float images"
    return None


def read_source(path) -> SourceMap:
    """The normal map at ``path`` (InputError, one line, for anything convert cannot take)."""
    name = os.fspath(path)
    return _source(read_stored(name, name, name, MAX_PIXELS, accept=_convertible), name)


def _source(stored, name: str) -> SourceMap:
    pixels = stored.levels[0]
    height, width, channels = pixels.shape
    depth = {"uint8": "8", "uint16": "16"}.get(stored.kind, "float")
    codes = np.ascontiguousarray(pixels.reshape(height * width, channels))
    signed = False
    if depth == "float":
        codes = codes.astype(np.float32, copy=False)
        if not np.isfinite(codes).all():
            raise InputError(name, "image holds NaN or infinite values")
        signed = bool(float(codes[:, : min(3, channels)].min()) < -1e-3)
    return SourceMap(name, width, height, channels, depth, codes, stored.file_format, signed)


def read_source_bytes(data: bytes, name: str, report_path, mime: str | None = None) -> SourceMap:
    """An embedded normal map (a glTF image's bytes); errors name ``report_path`` and ``name``."""
    from ..io.images import read_stored_bytes

    stored = read_stored_bytes(data, name, report_path, mime, MAX_PIXELS, accept=_convertible)
    return _source(stored, name)


def check_output_path(path) -> None:
    """Refuse an output format convert cannot write (OutputError), before any work."""
    suffix = Path(os.fspath(path)).suffix.lower()
    if suffix not in OUTPUT_FORMATS:
        raise OutputError(
            f"{os.fspath(path)}: cannot write '{suffix or 'no extension'}' files: the output must be {', '.join(OUTPUT_FORMATS)}"
        )


def output_depth(path, source: SourceMap, depth: str | None) -> str:
    """The depth the output at ``path`` gets: ``depth`` when given, else the input's; refused
    (before any work) where the format cannot hold it."""
    check_output_path(path)
    suffix = Path(os.fspath(path)).suffix.lower()
    allowed = OUTPUT_FORMATS[suffix]
    if depth is not None:
        if depth not in allowed:
            raise OptionsError(
                f"--depth {depth}: {suffix} files hold {' or '.join(d + '-bit' if d != 'float' else d for d in allowed)} data"
            )
        return depth
    if source.depth in allowed:
        return source.depth
    if suffix == ".exr":
        return "float"
    raise OptionsError(
        f"the input is {source.depth} data, which {suffix} files cannot hold: pass --depth {' or --depth '.join(allowed)}"
    )


def encode(vectors: np.ndarray, depth: str, signed: bool = False) -> np.ndarray:
    """Codes of (k, j) vector components in [-1, 1]: (v + 1) / 2 quantized to ``depth`` (integer
    depths), as float32 (float), or the vector itself (float, ``signed``)."""
    if depth == "float":
        return (vectors if signed else (vectors + 1.0) * 0.5).astype(np.float32)
    top = float(MAX_CODE[depth])
    c = (vectors + 1.0) * 0.5
    np.clip(c, 0.0, 1.0, out=c)
    c *= top
    return np.rint(c, out=c).astype(DTYPE[depth])


def convert_alpha(alpha: np.ndarray, source_depth: str, depth: str) -> np.ndarray:
    """The alpha channel carried to another depth (unchanged when the depth is the same)."""
    if source_depth == depth:
        return alpha
    value = alpha.astype(np.float64)
    if source_depth != "float":
        value /= float(MAX_CODE[source_depth])
    if depth == "float":
        return value.astype(np.float32)
    top = float(MAX_CODE[depth])
    np.clip(value, 0.0, 1.0, out=value)
    value *= top
    return np.rint(value, out=value).astype(DTYPE[depth])


def write_output(path, pixels: np.ndarray) -> list[str]:
    """Write (h, w, k) uint8 / uint16 / float32 pixels atomically; returns the files written."""
    from ..io.images import AtomicOutputs

    outputs = AtomicOutputs()
    outputs.add(path, pixels)
    return outputs.commit()
