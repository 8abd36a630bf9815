"""The one reader and writer of image files, through OpenImageIO (imported here only, lazily, so
``tangentbake --help`` stays fast): validate, preview, convert and bake-map all read through it,
and write through :class:`AtomicOutputs` (every image of a run to a temporary file beside it,
all renamed into place only when every one is complete: an error never leaves a partial PNG
behind, nor a new PNG beside a stale heat map).

What every command gets from it:

* the size a file declares checked against a pixel limit (``--max-pixels`` in validate, 16384^2
  elsewhere) before any pixel is decoded: PNG and DDS sizes from their first bytes, every other
  format's from OpenImageIO's header read, KTX2's from its header and level index;
* the stored values, never a colour conversion (a PNG always reports an sRGB colour space, but a
  normal map is linear data): 8- and 16-bit codes as uint8/uint16, half and float data as
  float32 (both exactly), other integer widths as uint16; alpha kept unassociated unless the
  caller asks for OpenImageIO's default (premultiplied colour);
* with a ``memory`` estimate (validate's), the memory the whole run will need checked against what
  the process can still have (its address-space limit, the memory the system has available)
  before any pixel is decoded: a map that cannot fit is one line naming both, not a crash
  halfway; big levels are decoded in chunks of scanlines into one array (the decoder's own
  whole-image buffer would double the peak);
* every failure as one ``InputError`` line naming the file and the problem, with what the
  decoders print themselves (libpng's "libpng error: ...") captured (tangentbake/io/quiet.py) and
  used as the detail when OpenImageIO has none; OpenImageIO missing is a ``MissingDependency``;
* embedded images (GLB buffer views, data: URIs) through a private temporary file, removed
  before returning (the Python binding reads files only).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError, MissingDependency, OutputError

DEFAULT_MAX_PIXELS = 1 << 28  # 268,435,456 = 16384 x 16384, the largest texture GPUs take


@dataclass
class StoredImage:
    """An image file's pixels as stored.

    levels : (h, w, k) arrays, level 0 first (every stored mip level when asked for): uint8,
        uint16 or float32
    kind : "uint8", "uint16", "half" or "float" (the stored component type; other integer widths
        are read as uint16, double as float)
    bits : stored bits per channel (8, 16, 16, 32)
    channels : channels read (the file's, or its first ``max_channels``)
    file_format : OpenImageIO's format name ("png", "dds", "jpeg", ...)
    compression : OpenImageIO's "compression" attribute ("BC5", "DXT1", "zip", ...) or ""
    """

    levels: list[np.ndarray]
    kind: str
    bits: int
    channels: int
    channel_names: tuple[str, ...] = field(default_factory=tuple)
    file_format: str = ""
    compression: str = ""
    icc_profile: bool = False
    stored_type: str = ""
    srgb: bool = False  # the file declares the sRGB transfer function (KTX2's data format descriptor)
    early: object = None  # what read_stored's ``consume`` returned while level 0 was decoded (None: not run)


def oiio():
    """The OpenImageIO module (MissingDependency when it is not installed)."""
    try:
        import OpenImageIO
    except ImportError:  # pragma: no cover - a dependency of the package
        raise MissingDependency("OpenImageIO", "reading images") from None
    return OpenImageIO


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


HEADER_BYTES = 32  # enough for a PNG's IHDR and a DDS header's height and width
KTX2_MAGIC = b"\xabKTX 20\xbb\r\n\x1a\n"


def image_mime(data: bytes) -> str | None:
    """The MIME type of image bytes whose header is complete, by signature; None for anything else
    (the Khronos validator parses the same headers: a PNG's IHDR, a JPEG's frame marker)."""
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return "image/png" if len(data) >= 33 and data[12:16] == b"IHDR" else None
    if data.startswith(b"\xff\xd8"):
        return "image/jpeg" if _jpeg_has_frame(data) else None
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "image/webp" if data[12:16] in (b"VP8 ", b"VP8L", b"VP8X") else None
    if data.startswith(b"\xabKTX 20\xbb\r\n\x1a\n"):
        return "image/ktx2" if len(data) >= 80 else None
    if data[4:8] == b"ftyp" and data[8:12] in (b"avif", b"avis"):
        return "image/avif"
    if data.startswith(b"DDS ") and len(data) >= 128:
        return "image/vnd-ms.dds"
    return None


def _jpeg_has_frame(data: bytes) -> bool:
    """A JPEG's markers, walked from SOI, reach a start-of-frame (SOF0..SOF15 but DHT/JPG/DAC)."""
    offset = 2
    while offset + 4 <= len(data):
        if data[offset] != 0xFF:
            return False
        marker = data[offset + 1]
        if marker == 0xFF:  # fill byte
            offset += 1
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return offset + 9 < len(data)
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            offset += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, start of scan: no frame header before them
            return False
        offset += 2 + int.from_bytes(data[offset + 2 : offset + 4], "big")
    return False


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


def _check_declared_size(header: bytes, report_path, max_pixels: int, prefix: str) -> None:
    size = declared_size(header)
    if size is not None and _too_large(size[0], size[1], 1, max_pixels):
        raise InputError(report_path, f"{prefix}{_size_problem(size[0], size[1], max_pixels)}")


MAX_LEVELS = 32  # more mip levels than any image up to 2^31 texels a side can have
CHUNK_BYTES = 32 << 20  # a level larger than this is decoded this many bytes of scanlines at a time
STREAM_BYTES = 1 << 20  # a streamed level 0 (read_stored's ``consume``) lands this many bytes of scanlines at a time
STREAMED_FORMATS = ("png",)  # formats whose level 0 is streamed to a ``consume`` (decoded row by row anyway)
ITEM_BYTES = {"uint8": 1, "uint16": 2, "float": 4}  # bytes per stored value, by the type read


def _meminfo() -> dict[str, int]:
    """/proc/meminfo's fields in bytes (empty where there is none)."""
    try:
        text = Path("/proc/meminfo").read_text()
    except OSError:
        return {}
    fields = {}
    for line in text.splitlines():
        name, _, value = line.partition(":")
        parts = value.split()
        if parts and parts[0].isdigit():
            fields[name] = int(parts[0]) * (1024 if parts[1:] == ["kB"] else 1)
    return fields


def _address_space_in_use() -> int | None:
    """Bytes of address space this process has mapped (VmSize), or None where unknown."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cgroup_room() -> int | None:
    """Bytes left under this process's cgroup (v2) memory limit, or None without one."""
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit == "max":
            return None
        return int(limit) - int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
    except (OSError, ValueError):
        return None


def memory_room() -> list[tuple[int, str]]:
    """[(bytes this process can still have, what bounds it)], one entry per bound that exists:
    its address-space limit (RLIMIT_AS, less the address space it has mapped), its cgroup's
    memory limit, and the memory the system has available (MemAvailable plus free swap, or the
    free pages where /proc/meminfo is missing). The smallest is what a decode may count on."""
    import resource

    room = []
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        used = _address_space_in_use() or 0
        room.append((soft - used, f"the address-space limit of {_gib(soft)} ({_gib(used)} already mapped)"))
    cgroup = _cgroup_room()
    if cgroup is not None:
        room.append((cgroup, "the memory left under this process's cgroup limit"))
    info = _meminfo()
    if "MemAvailable" in info:
        room.append((info["MemAvailable"] + info.get("SwapFree", 0), "the memory this system has available (with free swap)"))
    else:
        try:
            room.append((os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "the free memory of this system"))
        except (ValueError, OSError, AttributeError):
            pass
    return room


def _gib(size: int) -> str:
    return f"{size / 2**30:.2f} GiB"


def _check_memory(memory, width: int, height: int, channels: int, request: str, mips: bool) -> None:
    """_Refused when the run ``memory(width, height, channels, bytes per value, mips)`` says it
    needs (bytes) is more than the tightest bound of memory_room."""
    need = int(memory(width, height, channels, ITEM_BYTES[request], mips))
    room = memory_room()
    if not room:
        return
    have, bound = min(room)
    if need > have:
        raise _Refused(
            f"a {width} x {height} map with {channels} channels needs about {_gib(need)} of memory to check "
            f"and {bound} leaves {_gib(max(0, have))}; nothing was decoded (raise the limit or check it on a bigger machine)"
        )


def _read_pixels(image, level: int, width: int, height: int, channels: int, request: str, arrival=None):
    """Mip ``level`` as a (height, width, channels) array of ``request``, or None when the
    decoder fails; levels larger than CHUNK_BYTES are decoded CHUNK_BYTES of scanlines at a
    time straight into the one array (read_image would hold a whole copy of its own). With an
    ``arrival`` (a streamed level 0, _Arrival) the rows go into its array STREAM_BYTES at a
    time, each chunk announced as it lands."""
    row_bytes = width * channels * ITEM_BYTES[request]
    if arrival is None and height * row_bytes <= CHUNK_BYTES:
        pixels = image.read_image(0, level, 0, channels, request)
        return None if pixels is None else np.asarray(pixels)
    if arrival is not None:
        pixels, step = arrival.pixels, max(1, STREAM_BYTES // row_bytes)
    else:
        pixels = np.zeros((height, width, channels), dtype=np.float32 if request == "float" else np.dtype(request))
        step = max(1, CHUNK_BYTES // row_bytes)
    for y0 in range(0, height, step):
        if arrival is not None and arrival.cancelled:
            return None
        y1 = min(height, y0 + step)
        rows = image.read_scanlines(0, level, y0, y1, 0, 0, channels, request)
        if rows is None:
            return None
        rows = np.asarray(rows)
        if rows.size != (y1 - y0) * width * channels:
            raise _Refused(
                f"cannot decode mip level {level} (got {rows.size} values for rows {y0}..{y1} of {width} x {height} x {channels})"
            )
        pixels[y0:y1] = rows.reshape(y1 - y0, width, channels)
        if arrival is not None:
            arrival.landed(y1)
    return pixels


# --- KTX2 (KHR_texture_basisu) through opengl_basisu -----------------------------------------


class Undecodable(InputError):
    """A sound file this installation cannot decode (``reason`` says why): KTX2 without the
    Basis Universal transcoder, or a KTX2 whose payload is not a Basis Universal codec. validate
    reports such a map as not checked; commands that need its pixels fail with this line."""

    def __init__(self, path, problem: str, reason: str, facts: dict):
        super().__init__(path, problem)
        self.reason, self.facts = reason, facts


KTX2_EXTRA = "the ktx2 extra (opengl_basisu, x86_64 only) is not installed"
LOSSY_KTX2 = {"ETC1S"}  # Basis Universal codecs that break normal maps (UASTC is near lossless)


def ktx2_decoder():
    """The opengl_basisu module, or None where the ktx2 extra is not installed."""
    try:
        import opengl_basisu
    except ImportError:
        return None
    return opengl_basisu


def ktx2_available() -> bool:
    """Whether KTX2 images can be decoded here (without importing the decoder)."""
    import importlib.util

    return importlib.util.find_spec("opengl_basisu") is not None


def _read_ktx2(
    path: Path, name: str, report_path, max_pixels: int, mips: bool, min_channels: int, max_channels: int, memory=None
):
    """A KTX2 file's Basis Universal payload transcoded to RGBA8 (RGB when it has no alpha),
    every level with ``mips``; the header and level index are checked (and the size against
    ``max_pixels``) before anything is decoded."""
    prefix = "" if name == str(report_path) else f"{name}: "
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(report_path, f"{prefix}cannot read the file ({error.strerror or error})") from None
    facts = check_ktx2(data, len(data), name, report_path, max_pixels)
    decoder = ktx2_decoder()
    if decoder is None:
        raise Undecodable(report_path, f"{prefix}cannot decode KTX2: {KTX2_EXTRA}", KTX2_EXTRA, facts)
    try:
        texture = decoder.open(data)
        if texture.faces != 1 or texture.layers != 1 or texture.is_video:
            raise _Refused(f"a KTX2 {'cube map' if texture.faces != 1 else 'array or video'}, not a normal map")
        codec = decoder.Codec(texture.codec).name
        channels = 4 if texture.has_alpha else 3
        if channels < min_channels:
            raise _Refused("single-channel image: a height or mask map, not a normal map")
        channels = min(channels, max_channels)
        if memory is not None:
            _check_memory(memory, facts["width"], facts["height"], channels, "uint8", bool(mips) and texture.levels > 1)
        levels = []
        for level in range(texture.levels if mips else 1):
            pixels = np.asarray(texture.transcode("rgba8", level=level).data)
            levels.append(np.ascontiguousarray(pixels[..., :channels]))
    except decoder.UnsupportedError as error:
        reason = f"its payload is not one this decoder reads ({first_line(str(error))})"
        raise Undecodable(report_path, f"{prefix}cannot decode KTX2: {reason}", reason, facts) from None
    except _Refused as refused:
        raise InputError(report_path, f"{prefix}{refused}") from None
    except (decoder.BasisuError, RuntimeError, ValueError, MemoryError) as error:
        raise InputError(report_path, f"{prefix}cannot decode it ({first_line(str(error)) or type(error).__name__})") from None
    names = ("R", "G", "B", "A")[:channels]
    return StoredImage(levels, "uint8", 8, channels, names, "ktx2", codec.split("_")[0], False, "uint8", bool(texture.srgb))


def read_stored(
    path,
    name: str | None = None,
    report_path=None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    *,
    mips: bool = False,
    min_channels: int = 2,
    max_channels: int = 4,
    accept=None,
    unassociated_alpha: bool = True,
    memory=None,
    consume=None,
) -> StoredImage:
    """The pixels of the image at ``path`` (every mip level with ``mips``, else level 0).

    Errors are InputErrors against ``report_path`` (default: the path), worded
    "<name>: <problem>" when ``name`` is not the report path itself (an image of a glTF).
    min_channels : fewer channels is an error (2: "a height or mask map, not a normal map")
    max_channels : more channels are cut to the first ``max_channels`` (R, G, B, A in
        OpenImageIO's order)
    accept : called with (channels, stored type) before any pixel is decoded; returns a problem
        (the file is refused with it) or None
    memory : called with (width, height, channels, bytes per stored value, mips) before any
        pixel is decoded; returns the bytes the caller's whole use of the image needs, which must
        fit in memory_room (else the file is refused, naming both), or None: no check
    consume : called as ``consume(stored, wait)`` while level 0 of a PNG is decoded on another
        thread: ``stored`` is a StoredImage whose only level is the array being filled and
        ``wait(rows)`` returns once rows [0, rows) have landed (raising StreamInterrupted when
        the decoder failed before them; the file's error line is then raised by read_stored as
        without ``consume``). What it returns is the result's ``early``; it must not keep
        ``stored``. Any other format is read first, and ``consume`` is not called (early None).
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
    _check_declared_size(header, report_path, max_pixels, prefix)
    if header[:12] == KTX2_MAGIC:
        return _read_ktx2(path, name, report_path, max_pixels, mips, min_channels, max_channels, memory)
    module = oiio()
    from .quiet import native_output

    problem = None
    policy = (mips, min_channels, max_channels, accept, unassociated_alpha, memory, consume)
    with native_output() as printed:
        try:
            stored = _read_levels(module, path, max_pixels, *policy)
        except _ConsumerFailed as failed:
            raise failed.error from None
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
            detail = first_line(printed.text)
            if detail:
                problem = problem[: problem.rindex("(")] + f"({detail})"
        raise InputError(report_path, f"{prefix}{first_line(problem)}")
    return stored


def read_stored_bytes(
    data: bytes, name: str, report_path, mime: str | None = None, max_pixels: int = DEFAULT_MAX_PIXELS, **policy
):
    """read_stored for an embedded image; ``report_path`` is the file errors are attributed to
    (the glTF)."""
    suffix = sniff_suffix(data)
    if suffix is None:
        raise InputError(
            report_path, f"{name}: not a PNG, JPEG, WebP or DDS image (unrecognized bytes{', declared ' + mime if mime else ''})"
        )
    _check_declared_size(data[:HEADER_BYTES], report_path, max_pixels, "")
    folder = tempfile.mkdtemp(prefix="tangentbake-image-")
    temp = Path(folder) / f"image{suffix}"
    try:
        temp.write_bytes(data)
        return read_stored(temp, name=name, report_path=report_path, max_pixels=max_pixels, **policy)
    finally:
        try:
            temp.unlink()
        except FileNotFoundError:
            pass
        os.rmdir(folder)


class _Refused(Exception):
    """A problem with the file found while reading it (the message, without the file's name)."""


def first_line(text: str) -> str:
    lines = [line.strip() for line in str(text or "").strip().splitlines() if line.strip()]
    return lines[0] if lines else ""


def _oiio_problem(oiio, image=None, default: str = "unknown format") -> str:
    text = (image.geterror() if image is not None else "") or oiio.geterror()
    return first_line(text) or default


def _read_levels(
    oiio, path: Path, max_pixels: int, mips, min_channels, max_channels, accept, unassociated_alpha, memory, consume
):
    """The stored pixel levels and facts of the file; raises _Refused with the problem."""
    config = oiio.ImageSpec()
    if unassociated_alpha:
        # Unassociated alpha must stay unassociated: by default OpenImageIO premultiplies colour
        # by alpha on read, which would scale a grey+alpha two-channel map's X by its Y.
        config.attribute("oiio:UnassociatedAlpha", 1)
    image = oiio.ImageInput.open(str(path), config)
    if image is None:
        raise _Refused(f"cannot read image ({_oiio_problem(oiio)})")
    try:
        spec = image.spec()
        file_format = image.format_name()
        channels = int(spec.nchannels)
        width, height = int(spec.width), int(spec.height)
        basetype = str(spec.format)
        _check_spec(spec, max_pixels, min_channels, accept)
        # A 2-channel PNG is stored grey+alpha (OpenImageIO names it Y, A) but a two-channel
        # normal map written that way holds X, Y: read both as data, never as alpha. More than
        # max_channels (EXR layers): the first ones, R, G, B, A in OpenImageIO's order.
        channels = min(channels, max_channels)
        names = tuple(spec.channelnames)[:channels]
        kind, bits, request = _sample_kind(basetype)
        compression = str(spec.getattribute("compression") or "")
        icc = spec.getattribute("ICCProfile") is not None
        if memory is not None:
            more = bool(mips) and image.seek_subimage(0, 1)
            if more and not image.seek_subimage(0, 0):
                raise _Refused(f"cannot read image ({_oiio_problem(oiio, image)})")
            _check_memory(memory, width, height, channels, request, more)
        facts = (kind, bits, channels, names, file_format, compression, icc, basetype)
        most = MAX_LEVELS if mips else 1
        if consume is not None and file_format in STREAMED_FORMATS:
            levels, early = _streamed_levels(oiio, image, facts, (width, height, request, most), consume)
        else:
            levels, early = _read_mip_chain(oiio, image, width, height, channels, request, most), None
    finally:
        image.close()
    return StoredImage(levels, *facts, early=early)


class _ConsumerFailed(Exception):
    """A streamed read's consumer raised ``error`` (never taken for the file's problem)."""

    def __init__(self, error: BaseException):
        super().__init__(str(error))
        self.error = error


class StreamInterrupted(Exception):
    """Raised by a streamed read's ``wait`` when the decoder failed before the rows asked for."""


class _Arrival:
    """Level 0 of a streamed read: the array the decoder thread fills in row order, how many rows
    have landed, and the ``wait`` the consumer blocks on."""

    def __init__(self, pixels: np.ndarray):
        import threading

        self.pixels = pixels
        self.rows = 0
        self.done = self.cancelled = False
        self._changed = threading.Condition()

    def landed(self, rows: int) -> None:
        with self._changed:
            self.rows = rows
            self._changed.notify_all()

    def finish(self) -> None:
        with self._changed:
            self.done = True
            self._changed.notify_all()

    def wait(self, rows: int) -> None:
        with self._changed:
            while self.rows < rows and not self.done:
                self._changed.wait()
            if self.rows < rows:
                raise StreamInterrupted(f"the decoder stopped at row {self.rows}")


def _streamed_levels(oiio, image, facts, shape, consume):
    """(levels, what ``consume`` returned): the mip chain decoded on a thread of its own
    (OpenImageIO's read_scanlines releases the GIL) while ``consume`` works on the rows of level 0
    that have landed. The decoder's failure is raised here as without streaming (the consumer's
    StreamInterrupted is dropped); the consumer's own exception stops the decoder and is raised."""
    import threading

    kind, bits, channels, names, file_format, compression, icc, basetype = facts
    width, height, request, most = shape
    arrival = _Arrival(np.zeros((height, width, channels), dtype=np.float32 if request == "float" else np.dtype(request)))
    outcome = {}

    def decode():
        try:
            outcome["levels"] = _read_mip_chain(oiio, image, width, height, channels, request, most, arrival)
        except BaseException as error:  # raised on the calling thread below
            outcome["error"] = error
        finally:
            arrival.finish()

    thread = threading.Thread(target=decode, name="tangentbake-decode", daemon=True)
    try:
        thread.start()
    except RuntimeError:  # "can't start new thread": decode first, nothing overlaps
        return _read_mip_chain(oiio, image, width, height, channels, request, most), None
    early = None
    try:
        early = consume(StoredImage([arrival.pixels], *facts), arrival.wait)
    except StreamInterrupted:
        pass
    except BaseException as error:
        arrival.cancelled = True
        thread.join()
        raise _ConsumerFailed(error) from error
    finally:
        thread.join()
    if "error" in outcome:
        raise outcome["error"]
    return outcome["levels"], early


def _check_spec(spec, max_pixels: int, min_channels: int, accept) -> None:
    """Refuse, from the header alone, an image with no pixels, too many, a volume, too few
    channels, or a type ``accept`` (channels, base type) names a problem with."""
    channels = int(spec.nchannels)
    width, height, depth = int(spec.width), int(spec.height), int(spec.depth)
    if width < 1 or height < 1:
        raise _Refused(f"image declares {width} x {height} pixels: nothing to check")
    if _too_large(width, height, depth, max_pixels):
        raise _Refused(_size_problem(width, height * max(1, depth), max_pixels))
    if depth > 1:
        raise _Refused(f"a volume (3-D) image of depth {depth}, not a normal map")
    if channels < min_channels:
        raise _Refused("single-channel image: a height or mask map, not a normal map")
    if accept is not None:
        problem = accept(channels, str(spec.format))
        if problem:
            raise _Refused(problem)


def _sample_kind(basetype: str) -> tuple[str, int, str]:
    """(the kind of sample kept, its bits, the type asked of OpenImageIO) for a stored base type."""
    if basetype in ("uint8",):
        return "uint8", 8, "uint8"
    if basetype == "half":
        return "half", 16, "float"
    if basetype in ("float", "double"):
        return "float", 32, "float"
    return "uint16", 16, "uint16"


def _read_mip_chain(oiio, image, width: int, height: int, channels: int, request: str, most: int, arrival=None) -> list:
    """Up to ``most`` levels from level 0 down; a corrupt mip chain ends where it stops making
    sense (the levels read so far are checked), a level 0 without pixels is refused. Level 0
    lands in ``arrival``'s array when given (_streamed_levels)."""
    levels = []
    level = 0
    while level < most:
        if level and not image.seek_subimage(0, level):
            break
        level_spec = image.spec()
        lw, lh = int(level_spec.width), int(level_spec.height)
        if lw < 1 or lh < 1 or lw > width or lh > height or int(level_spec.nchannels) < channels:
            if level == 0:
                raise _Refused(f"image declares {lw} x {lh} pixels at mip level 0: nothing to check")
            break  # a corrupt mip chain ends here; the levels read so far are checked
        pixels = _read_pixels(image, level, lw, lh, channels, request, arrival if level == 0 else None)
        if pixels is None:
            raise _Refused(f"cannot decode mip level {level} ({_oiio_problem(oiio, image, 'corrupt data')})")
        if pixels.size != lh * lw * channels:
            raise _Refused(f"cannot decode mip level {level} (got {pixels.size} values for {lw} x {lh} x {channels})")
        levels.append(pixels.reshape(lh, lw, channels))
        level += 1
        if lw <= 1 and lh <= 1:
            break
    return levels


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
        from .files import AtomicFiles

        library = oiio()
        with AtomicFiles(durable=False) as outputs:
            for number, (path, pixels) in enumerate(self._pending):
                if not path.parent.is_dir():
                    raise OutputError(f"{path}: cannot write: folder '{path.parent}' does not exist")
                attributes = self._attributes.get(number, {})
                outputs.stage(
                    path,
                    lambda temporary, p=path, x=pixels, a=attributes: _write_image(library, p, temporary, x, a),
                    keep_suffix=True,
                )
            outputs.commit()
        return [str(path) for path, _ in self._pending]


def _write_image(library, path, temporary: str, pixels: np.ndarray, attributes: dict) -> None:
    """``pixels`` into the file ``temporary`` with OpenImageIO; an error names ``path``."""
    height, width = pixels.shape[:2]
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    kind = {np.dtype(np.uint8): "uint8", np.dtype(np.uint16): "uint16"}.get(pixels.dtype, "float")
    out = library.ImageOutput.create(temporary)
    spec = library.ImageSpec(width, height, channels, kind)
    if channels in (2, 4):
        # the last channel is data (alpha, or Y of a two-channel normal map): written as
        # given, never used to un-premultiply the others
        spec.attribute("oiio:UnassociatedAlpha", 1)
    # OpenImageIO stamps EXR headers with the current time; an empty DateTime writes
    # none, so the same render gives the same bytes (docs/reproducibility.md)
    spec.attribute("DateTime", "")
    for name, value in attributes.items():
        spec.attribute(name, value)
    from .quiet import native_output

    with native_output():
        if out is None or not out.open(temporary, spec):
            raise OutputError(f"{path}: cannot write ({_hidden(first_line(library.geterror()), temporary, path)})")
        ok = out.write_image(np.ascontiguousarray(pixels if kind != "float" else pixels.astype(np.float32)))
        out.close()
    if not ok:
        raise OutputError(f"{path}: cannot write ({_hidden(first_line(out.geterror()), temporary, path)})")
