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
from .options import DEFAULT_MAX_PIXELS  # 268,435,456 = 16384 x 16384 (validate --max-pixels)

IMAGE_SUFFIXES = (
    ".png",
    ".tga",
    ".tif",
    ".tiff",
    ".exr",
    ".jpg",
    ".jpeg",
    ".webp",
    ".dds",
    ".bmp",
    ".psd",
    ".hdr",
    ".jxl",
    ".jp2",
    ".ktx2",
)
# Formats OpenImageIO cannot read; a glTF that uses one gets NORMALMAP_UNSUPPORTED_FORMAT.
UNREADABLE_MIME = {"image/ktx2": "KTX2 (KHR_texture_basisu)"}
LOSSY_FORMATS = {"jpeg", "jpeg2000"}
LOSSY_COMPRESSION = {"DXT1", "DXT2", "DXT3", "DXT4", "DXT5", "BC1", "BC2", "BC3"}


@dataclass
class MapImage:
    """One normal-map image, every stored mip level.

    raw : list of (h, w, k) arrays as stored, k = 2..4 channels (R, G[, B][, A]): uint8 or
        uint16 codes, float32 for half and float data (exact for both)
    levels : the same as float64 (computed on each access; the checks take row bands with
        ``band`` instead): unsigned integer data as c in [0, 1], float data as stored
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

    raw: list[np.ndarray]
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
        return int(self.raw[0].shape[1])

    @property
    def height(self) -> int:
        return int(self.raw[0].shape[0])

    @property
    def levels(self) -> list[np.ndarray]:
        return [self.level(i) for i in range(len(self.raw))]

    def level(self, index: int) -> np.ndarray:
        """Mip ``index`` as float64 (h, w, k)."""
        return _to_unit(self.raw[index], self.kind, self.widened)

    def band(self, y0: int, y1: int, level: int = 0) -> np.ndarray:
        """Rows y0..y1 of a mip as float64: the same values as ``level(level)[y0:y1]``."""
        return _to_unit(self.raw[level][y0:y1], self.kind, self.widened)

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
            "mip_levels": len(self.raw),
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


def read_map_bytes(
    data: bytes, name: str, report_path, mime: str | None = None, max_pixels: int = DEFAULT_MAX_PIXELS
) -> MapImage:
    """Read an embedded image. ``report_path`` is the file errors are attributed to (the glTF)."""
    suffix = sniff_suffix(data)
    if suffix is None:
        raise InputError(
            report_path, f"{name}: not a PNG, JPEG, WebP or DDS image (unrecognized bytes{', declared ' + mime if mime else ''})"
        )
    _check_declared_size(data[:HEADER_BYTES], name, report_path, max_pixels, "")
    folder = tempfile.mkdtemp(prefix="tangentbake-validate-")
    temp = Path(folder) / f"image{suffix}"
    try:
        temp.write_bytes(data)
        return read_map(temp, name=name, report_path=report_path, max_pixels=max_pixels)
    finally:
        try:
            temp.unlink()
        except FileNotFoundError:
            pass
        os.rmdir(folder)


HEADER_BYTES = 32  # enough for a PNG's IHDR and a DDS header's height and width
KTX2_MAGIC = b"\xabKTX 20\xbb\r\n\x1a\n"
KTX2_HEADER = 80  # identifier, 9 UInt32 fields, then the index (4 UInt32, 2 UInt64)
KTX2_LEVEL = 24  # byteOffset, byteLength, uncompressedByteLength (UInt64 each)


def ktx2_facts(data: bytes, file_size: int) -> dict:
    """Width, height and levels of a KTX2 file from its header and level index (KTX 2.0
    specification, section 3); raises ValueError with the problem when they are inconsistent.
    ``data`` must hold at least the header and the level index; ``file_size`` is the whole size."""
    if data[:12] != KTX2_MAGIC:
        raise ValueError("not a KTX2 file (its identifier is missing)")
    if len(data) < KTX2_HEADER:
        raise ValueError(f"truncated KTX2 header ({len(data)} of {KTX2_HEADER} bytes)")
    fields = [int.from_bytes(data[o : o + 4], "little") for o in range(12, 48, 4)]
    _, _, width, height, depth, _, faces, levels, _ = fields
    dfd_offset, dfd_length = int.from_bytes(data[48:52], "little"), int.from_bytes(data[52:56], "little")
    if width < 1:
        raise ValueError(f"KTX2 header declares width {width}")
    if faces not in (1, 6):
        raise ValueError(f"KTX2 header declares {faces} faces (1 or 6 allowed)")
    levels = max(1, levels)
    if levels > MAX_LEVELS:
        raise ValueError(f"KTX2 header declares {levels} mip levels")
    end = KTX2_HEADER + KTX2_LEVEL * levels
    if len(data) < end or file_size < end:
        raise ValueError(f"truncated KTX2 level index ({min(len(data), file_size)} of {end} bytes)")
    if dfd_offset + dfd_length > file_size:
        raise ValueError("its data format descriptor lies past the end of the file")
    for level in range(levels):
        at = KTX2_HEADER + KTX2_LEVEL * level
        offset, length = int.from_bytes(data[at : at + 8], "little"), int.from_bytes(data[at + 8 : at + 16], "little")
        if offset + length > file_size:
            raise ValueError(f"mip level {level} lies past the end of the file (truncated?)")
    return {"width": width, "height": max(1, height), "depth": max(1, depth), "mip_levels": levels, "format": "ktx2"}


def check_ktx2(data: bytes, file_size: int, name: str, report_path, max_pixels: int) -> dict:
    """ktx2_facts as InputErrors (one line naming the file), the size against ``max_pixels``."""
    prefix = "" if name == str(report_path) else f"{name}: "
    try:
        facts = ktx2_facts(data, file_size)
    except ValueError as error:
        raise InputError(report_path, f"{prefix}{error}") from None
    if _too_large(facts["width"], facts["height"], facts["depth"], max_pixels):
        raise InputError(report_path, f"{prefix}{_size_problem(facts['width'], facts['height'], max_pixels)}")
    return facts


def read_ktx2_head(path: Path, name: str, report_path) -> tuple[bytes, int]:
    """The header and level index of a KTX2 file (never its pixel data), and its size."""
    prefix = "" if name == str(report_path) else f"{name}: "
    try:
        with open(path, "rb") as handle:
            return handle.read(KTX2_HEADER + KTX2_LEVEL * MAX_LEVELS), os.fstat(handle.fileno()).st_size
    except OSError as error:
        raise InputError(report_path, f"{prefix}cannot read the file ({error.strerror or error})") from None


def declared_size(header: bytes) -> tuple[int, int] | None:
    """(width, height) a PNG or DDS header declares, read from its bytes before any decoder runs
    (OpenImageIO's own checks come later and word their errors differently), else None."""
    if header[:8] == b"\x89PNG\r\n\x1a\n" and header[12:16] == b"IHDR" and len(header) >= 24:
        return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")
    if header[:4] == b"DDS " and len(header) >= 20:
        return int.from_bytes(header[16:20], "little"), int.from_bytes(header[12:16], "little")
    return None


def _too_large(width: int, height: int, depth: int, max_pixels: int) -> bool:
    return width * height * max(1, depth) > max_pixels


def _size_problem(width: int, height: int, max_pixels: int, what: str = "declares") -> str:
    return (
        f"image {what} {width} x {height} = {width * height:,} pixels, more than --max-pixels {max_pixels:,} "
        "(a corrupt or malicious header, or a map far larger than any renderer samples); nothing was decoded"
    )


def _check_declared_size(header: bytes, name: str, report_path, max_pixels: int, prefix: str) -> None:
    size = declared_size(header)
    if size is not None and _too_large(size[0], size[1], 1, max_pixels):
        raise InputError(report_path, f"{prefix}{_size_problem(size[0], size[1], max_pixels)}")


MAX_LEVELS = 32  # more mip levels than any image up to 2^31 texels a side can have


def read_map(path, name: str | None = None, report_path=None, max_pixels: int = DEFAULT_MAX_PIXELS) -> MapImage:
    """Every mip level of the normal-map image at ``path``.

    The size the file declares is checked against ``max_pixels`` before any pixel is decoded
    (PNG and DDS from their header bytes, every format from OpenImageIO's header read). What the
    decoders print on the process's stdout/stderr (libpng's "libpng error: ...") is captured, and
    every failure becomes one InputError line naming the file and the problem.
    """
    path = Path(path)
    report_path = path if report_path is None else report_path
    name = name or str(path)
    prefix = "" if name == str(report_path) else f"{name}: "
    if not path.exists():
        raise InputError(report_path, f"{prefix}image file not found")
    if path.is_dir():
        raise InputError(report_path, f"{prefix}is a directory, not an image")
    try:
        with open(path, "rb") as handle:
            header = handle.read(HEADER_BYTES)
    except OSError as error:
        raise InputError(report_path, f"{prefix}cannot read the file ({error.strerror or error})") from None
    if not header:
        raise InputError(report_path, f"{prefix}file is empty")
    _check_declared_size(header, name, report_path, max_pixels, prefix)
    oiio = _oiio()
    from ..quiet import native_output

    problem = None
    with native_output() as printed:
        try:
            raw = _read_levels(oiio, path, max_pixels)
        except _Refused as refused:
            problem = str(refused)
        except MemoryError:
            problem = "not enough memory to decode it"
        except (RuntimeError, ValueError, TypeError, OverflowError, SystemError) as error:
            # The binding's own failures on bytes it could not make sense of.
            problem = f"cannot decode it ({type(error).__name__}: {str(error).strip() or 'no detail'})"
    if problem is not None:
        if problem.endswith(("(unknown format)", "(corrupt data)")):
            # OpenImageIO had no words for it: what the decoder printed, if anything, says more.
            detail = _first_line(printed.text)
            if detail:
                problem = problem[: problem.rindex("(")] + f"({detail})"
        raise InputError(report_path, f"{prefix}{_first_line(problem)}")
    levels, kind, bits, channels, names, file_format, compression, icc = raw

    widened = None
    effective = bits
    if kind == "uint16":
        widened = _widened_8bit(levels[0])
        if widened:
            effective = 8
    return MapImage(
        raw=levels,
        kind=kind,
        bits=bits,
        effective_bits=effective,
        widened=widened,
        alpha=channels >= 4,
        two_channel=channels == 2,
        file_format=file_format,
        compression=compression,
        icc_profile=icc,
        name=name,
        channel_names=names,
    )


class _Refused(Exception):
    """A problem with the file found while reading it (the message, without the file's name)."""


def _first_line(text: str) -> str:
    lines = [line.strip() for line in str(text).strip().splitlines() if line.strip()]
    return lines[0] if lines else ""


def _oiio_problem(oiio, image=None, default: str = "unknown format") -> str:
    text = (image.geterror() if image is not None else "") or oiio.geterror()
    return _first_line(text) or default


def _read_levels(oiio, path: Path, max_pixels: int):
    """The raw pixel levels and facts of the file; raises _Refused with the problem."""
    # Unassociated alpha must stay unassociated: by default OpenImageIO premultiplies colour by
    # alpha on read, which would scale a grey+alpha two-channel map's X by its Y.
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    image = oiio.ImageInput.open(str(path), config)
    if image is None:
        raise _Refused(f"cannot read image ({_oiio_problem(oiio)})")
    try:
        spec = image.spec()
        file_format = image.format_name()
        channels = int(spec.nchannels)
        names = tuple(spec.channelnames)[:4]
        width, height, depth = int(spec.width), int(spec.height), int(spec.depth)
        if width < 1 or height < 1:
            raise _Refused(f"image declares {width} x {height} pixels: nothing to check")
        if _too_large(width, height, depth, max_pixels):
            raise _Refused(_size_problem(width, height * max(1, depth), max_pixels))
        if depth > 1:
            raise _Refused(f"a volume (3-D) image of depth {depth}, not a normal map")
        if channels < 2:
            raise _Refused("single-channel image: a height or mask map, not a normal map")
        # A 2-channel PNG is stored grey+alpha (OpenImageIO names it Y, A) but a two-channel
        # normal map written that way holds X, Y: read both as data, never as alpha. More than
        # four channels (EXR layers): the first four, R, G, B, A in OpenImageIO's order.
        channels = min(channels, 4)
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
        while level < MAX_LEVELS:
            if level and not image.seek_subimage(0, level):
                break
            level_spec = image.spec()
            lw, lh = int(level_spec.width), int(level_spec.height)
            if lw < 1 or lh < 1 or lw > width or lh > height or int(level_spec.nchannels) < channels:
                if level == 0:
                    raise _Refused(f"image declares {lw} x {lh} pixels at mip level 0: nothing to check")
                break  # a corrupt mip chain ends here; the levels read so far are checked
            pixels = image.read_image(0, level, 0, channels, request)
            if pixels is None:
                raise _Refused(f"cannot decode mip level {level} ({_oiio_problem(oiio, image, 'corrupt data')})")
            pixels = np.asarray(pixels)
            if pixels.size != lh * lw * channels:
                raise _Refused(f"cannot decode mip level {level} (got {pixels.size} values for {lw} x {lh} x {channels})")
            levels.append(pixels.reshape(lh, lw, channels))
            level += 1
            if lw <= 1 and lh <= 1:
                break
    finally:
        image.close()
    return levels, kind, bits, channels, names, file_format, compression, icc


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
