"""Read a normal-map image (every mip level) through OpenImageIO.

The one module that imports OpenImageIO, lazily, so ``tangentbake --help`` stays fast.

We read raw code values and never ask OpenImageIO for a colour conversion: a PNG always
reports ``oiio:ColorSpace = srgb_rec709_scene`` (research notes §2.5), but a normal map's values
are linear data, and a transfer curve applied on read would manufacture exactly the gamma
damage the checks look for. Integer data becomes c = code / max in [0, 1]; float data is kept as
stored (a float map may hold signed vectors, see normalmap.py).

Embedded glTF images (buffer views, data: URIs) arrive as bytes. The OpenImageIO Python binding
has no in-memory reader, so they are written to a private temporary file, read, and deleted.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingDependency

IMAGE_SUFFIXES = (".png", ".tga", ".tif", ".tiff", ".exr", ".jpg", ".jpeg", ".webp", ".dds", ".bmp", ".psd", ".hdr", ".jxl", ".jp2")
# Formats OpenImageIO cannot read; a glTF that uses one gets NORMALMAP_UNSUPPORTED_FORMAT.
UNREADABLE_MIME = {"image/ktx2": "KTX2 (KHR_texture_basisu)"}
LOSSY_FORMATS = {"jpeg", "jpeg2000"}
LOSSY_COMPRESSION = {"DXT1", "DXT2", "DXT3", "DXT4", "DXT5", "BC1", "BC2", "BC3"}
MAX_TEXELS = 1 << 28  # 16384 x 16384; larger is an absurd normal map and would exhaust memory


@dataclass
class MapImage:
    """One normal-map image, every stored mip level.

    levels : list of (h, w, k) float64, k = 2..4 channels (R, G[, B][, A]); unsigned integer
        data as c in [0, 1], float data as stored
    kind : "uint8", "uint16", "half", "float" (the stored component type; other integer widths
        are converted to uint16)
    bits : stored bits per channel (8, 16, 16, 32)
    effective_bits : 8 when a 16-bit file holds only 8-bit data, else ``bits``
    widened : how 8-bit data was widened to 16 bits: "x257" (v * 257), "x256" (v << 8) or None
    alpha : True when the last channel is alpha (it is kept out of the normal)
    two_channel : True for (R, G) data without blue (BC5 / RG / grey+alpha)
    file_format : OpenImageIO's format name ("png", "dds", "jpeg", ...)
    compression : OpenImageIO's "compression" attribute ("BC5", "DXT1", "zip", ...) or ""
    icc_profile : the file embeds an ICC profile
    name : how messages name the image (a path, or "images[2] (embedded PNG)")
    """

    levels: list[np.ndarray]
    kind: str
    bits: int
    effective_bits: int
    widened: str | None
    alpha: bool
    two_channel: bool
    file_format: str
    compression: str = ""
    icc_profile: bool = False
    name: str = ""
    channel_names: tuple[str, ...] = field(default_factory=tuple)

    @property
    def width(self) -> int:
        return int(self.levels[0].shape[1])

    @property
    def height(self) -> int:
        return int(self.levels[0].shape[0])

    @property
    def is_float(self) -> bool:
        return self.kind in ("half", "float")

    @property
    def lossy(self) -> bool:
        return self.file_format in LOSSY_FORMATS or self.compression.upper() in LOSSY_COMPRESSION

    def describe(self) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "channels": list(self.channel_names),
            "kind": self.kind,
            "bits": self.bits,
            "effective_bits": self.effective_bits,
            "format": self.file_format,
            "compression": self.compression,
            "mip_levels": len(self.levels),
        }


def _oiio():
    try:
        import OpenImageIO as oiio
    except ImportError:  # pragma: no cover - a dependency of the package
        raise MissingDependency("OpenImageIO", "reading normal maps") from None
    return oiio


def sniff_suffix(data: bytes) -> str | None:
    """The file suffix for image bytes, from their magic numbers (None when unknown)."""
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return ".png"
    if data[:3] == b"\xff\xd8\xff":
        return ".jpg"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return ".webp"
    if data[:4] == b"DDS ":
        return ".dds"
    if data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n":
        return ".ktx2"
    return None


def read_map_bytes(data: bytes, name: str, report_path, mime: str | None = None) -> MapImage:
    """Read an embedded image. ``report_path`` is the file errors are attributed to (the glTF)."""
    suffix = sniff_suffix(data)
    if suffix is None:
        raise InputError(report_path, f"{name}: not a PNG, JPEG, WebP or DDS image (unrecognized bytes{', declared ' + mime if mime else ''})")
    folder = tempfile.mkdtemp(prefix="tangentbake-validate-")
    temp = Path(folder) / f"image{suffix}"
    try:
        temp.write_bytes(data)
        return read_map(temp, name=name, report_path=report_path)
    finally:
        try:
            temp.unlink()
        except FileNotFoundError:
            pass
        os.rmdir(folder)


def read_map(path, name: str | None = None, report_path=None) -> MapImage:
    """Every mip level of the normal-map image at ``path``."""
    path = Path(path)
    report_path = path if report_path is None else report_path
    name = name or str(path)
    prefix = "" if name == str(report_path) else f"{name}: "
    if not path.exists():
        raise InputError(report_path, f"{prefix}image file not found")
    if path.is_dir():
        raise InputError(report_path, f"{prefix}is a directory, not an image")
    oiio = _oiio()
    # Unassociated alpha must stay unassociated: by default OpenImageIO premultiplies colour by
    # alpha on read, which would scale a grey+alpha two-channel map's X by its Y.
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    image = oiio.ImageInput.open(str(path), config)
    if image is None:
        problem = oiio.geterror().strip().splitlines()
        raise InputError(report_path, f"{prefix}cannot read image ({problem[0] if problem else 'unknown format'})")
    try:
        spec = image.spec()
        file_format = image.format_name()
        channels = int(spec.nchannels)
        names = tuple(spec.channelnames)
        if spec.width * spec.height > MAX_TEXELS:
            raise InputError(report_path, f"{prefix}image is {spec.width}x{spec.height}, larger than tangentbake checks (16384 x 16384)")
        if channels < 2:
            raise InputError(report_path, f"{prefix}single-channel image: a height or mask map, not a normal map")
        # A 2-channel PNG is stored grey+alpha (OpenImageIO names it Y, A) but a two-channel
        # normal map written that way holds X, Y: read both as data, never as alpha.
        two_channel = channels == 2
        basetype = str(spec.format)
        if basetype in ("uint8",):
            kind, bits, request = "uint8", 8, "uint8"
        elif basetype == "half":
            kind, bits, request = "half", 16, "float"
        elif basetype in ("float", "double"):
            kind, bits, request = "float", 32, "float"
        else:
            kind, bits, request = "uint16", 16, "uint16"
        compression = str(spec.getattribute("compression") or "")
        icc = spec.getattribute("ICCProfile") is not None
        levels = []
        level = 0
        while True:
            if level and not image.seek_subimage(0, level):
                break
            level_spec = image.spec()
            pixels = image.read_image(0, level, 0, channels, request)
            if pixels is None:
                problem = oiio.geterror().strip().splitlines()
                raise InputError(report_path, f"{prefix}cannot decode mip level {level} ({problem[0] if problem else 'corrupt data'})")
            pixels = np.asarray(pixels).reshape(level_spec.height, level_spec.width, channels)
            levels.append(pixels)
            level += 1
            if level_spec.width <= 1 and level_spec.height <= 1:
                break
    finally:
        image.close()

    widened = None
    effective = bits
    if kind == "uint16":
        widened = _widened_8bit(levels[0])
        if widened:
            effective = 8
    decoded = [_to_unit(p, kind, widened) for p in levels]
    return MapImage(
        levels=decoded,
        kind=kind,
        bits=bits,
        effective_bits=effective,
        widened=widened,
        alpha=channels >= 4,
        two_channel=two_channel,
        file_format=file_format,
        compression=compression,
        icc_profile=icc,
        name=name,
        channel_names=names,
    )


def _widened_8bit(pixels: np.ndarray) -> str | None:
    """How a 16-bit image holds 8-bit data: "x257" (exact widening), "x256" (a shift), or None."""
    values = pixels.reshape(-1)
    if values.size == 0:
        return None
    # A sample first: most real 16-bit maps fail on the first few thousand texels.
    sample = values[:: max(1, values.size // 65536)]
    if not (sample % 257 == 0).all() and not (sample % 256 == 0).all():
        return None
    if (values % 257 == 0).all():
        return "x257"
    if (values % 256 == 0).all():
        return "x256"
    return None


def _to_unit(pixels: np.ndarray, kind: str, widened: str | None) -> np.ndarray:
    """Code values as float64: integers to c in [0, 1] (8-bit data in 16 bits to its 8-bit c)."""
    if kind == "uint8":
        return pixels.astype(np.float64) / 255.0
    if kind == "uint16":
        if widened == "x256":
            # v << 8 is not v * 257: 255 << 8 = 65280 would decode to 0.99611, a full 8-bit level
            # off. Undo the shift so the data is judged as the 8-bit data it is.
            return (pixels >> 8).astype(np.float64) / 255.0
        return pixels.astype(np.float64) / 65535.0
    return pixels.astype(np.float64)
