"""Normal-map images for validate: every mip level, read through tangentbake/io/images.py.

The stored values are kept (uint8/uint16 codes, float32 for half and float data) and converted
on demand, a band of rows at a time (MapImage.band): integer data becomes c = code / max in
[0, 1], float data is kept as stored (a float map may hold signed vectors, see normalmap.py).
No colour conversion is ever applied: a PNG always reports ``oiio:ColorSpace =
srgb_rec709_scene`` (docs/research/normalmap-validation.md §2.5), but a normal map's values are linear data, and a
transfer curve applied on read would manufacture exactly the gamma damage the checks look for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.images import (  # noqa: F401 (check_ktx2, read_ktx2_head, sniff_suffix, Undecodable: validate's names for them)
    LOSSY_KTX2,
    Undecodable,
    check_ktx2,
    read_ktx2_head,
    read_stored,
    read_stored_bytes,
    sniff_suffix,
)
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
# Formats OpenImageIO cannot read: KTX2 is decoded through opengl_basisu (images.py) where the
# ktx2 extra is installed, and reported as NORMALMAP_UNSUPPORTED_FORMAT (not checked) elsewhere.
UNREADABLE_MIME = {"image/ktx2": "KTX2 (KHR_texture_basisu)"}
LOSSY_FORMATS = {"jpeg", "jpeg2000"}
LOSSY_COMPRESSION = {"DXT1", "DXT2", "DXT3", "DXT4", "DXT5", "BC1", "BC2", "BC3", *LOSSY_KTX2}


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
    srgb_transfer: bool = False  # a KTX2 declaring the sRGB transfer function
    early: object = None  # work done while it was decoded (read_map's ``early``), for check_normal_map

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
        return to_unit(self.raw[index], self.kind, self.widened)

    def band(self, y0: int, y1: int, level: int = 0) -> np.ndarray:
        """Rows y0..y1 of a mip as float64: the same values as ``level(level)[y0:y1]``."""
        return to_unit(self.raw[level][y0:y1], self.kind, self.widened)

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


BAND_WORK = 96 << 20  # bytes one thread's band temporaries take at most (bands.BAND_TEXELS texels)
THREAD_RESERVE = 72 << 20  # address space a thread maps: its stack and its malloc arena
CODE_TABLE = 8 << 24  # the 8-bit codes' histogram table (int64 per 24-bit code)
MIP_CHECK = 120  # bytes per texel of mip 0 the stored-mips check holds (whole float64 levels)
OVERHEAD = 96 << 20  # the decoder's own buffers and one chunk of scanlines


def memory_needed(width: int, height: int, channels: int, item_bytes: int, mips: bool) -> int:
    """Bytes validate needs to check a map of this size (images.read_stored's ``memory``): the
    stored values (every level: at most 4/3 of mip 0), what the checks hold whole (the green
    check's kept levels, the gathered order statistics, the codes' table, texel masks of float
    data, the stored-mips check), each thread's band temporaries and reserved address space.
    Everything else is walked in bands. An estimate from above, for refusing a map the machine
    cannot check before decoding it; the mesh's island rasters (glTF) are not counted."""
    import os

    from ..io import images
    from . import bands, green
    from .options import Thresholds

    texels = width * height
    stored = texels * channels * item_bytes
    if mips:
        stored = stored * 4 // 3
    need = stored + green.working_bytes(height, width, Thresholds().green_mips)
    if item_bytes > 1:  # 16-bit and float data: the order statistics gather their values (8-bit data: by code)
        need += 16 * texels if 16 * texels <= bands.WHOLE_BYTES else 2 * 8 * bands.GATHER
    if item_bytes <= 2:
        need += CODE_TABLE
    else:
        need += 3 * texels  # non-finite float texels: the finite and texel masks
    if mips:
        need += MIP_CHECK * texels
    threads = os.cpu_count() or 1
    return need + threads * (BAND_WORK + THREAD_RESERVE) + OVERHEAD + images.CHUNK_BYTES


def read_map(path, name: str | None = None, report_path=None, max_pixels: int = DEFAULT_MAX_PIXELS, early=None) -> MapImage:
    """Every mip level of the normal-map image at ``path``.

    The size the file declares is checked against ``max_pixels``, and the memory the checks
    need (memory_needed) against what the process can have, before any pixel is decoded;
    every failure is one InputError line naming the file and the problem (images.read_stored).
    early : called as ``early(image, wait)`` while level 0 is decoded (normalmap.early_checks),
        with a MapImage of the rows being filled (a 16-bit map taken as 16-bit data) and
        images.read_stored's ``wait``; what it returns is the map's ``early``.
    """
    path = Path(path)
    label = name or str(path)
    consume = None
    if early is not None:

        def consume(stored, wait):
            return early(_map_image(stored, label, widened=None), wait)

    return _map_image(read_stored(path, name, report_path, max_pixels, mips=True, memory=memory_needed, consume=consume), label)


def read_map_bytes(
    data: bytes, name: str, report_path, mime: str | None = None, max_pixels: int = DEFAULT_MAX_PIXELS
) -> MapImage:
    """Read an embedded image. ``report_path`` is the file errors are attributed to (the glTF)."""
    return _map_image(read_stored_bytes(data, name, report_path, mime, max_pixels, mips=True, memory=memory_needed), name)


def _map_image(stored, name: str, widened: str | None | bool = True) -> MapImage:
    """The MapImage of ``stored``; ``widened`` True: found from level 0 (else as given)."""
    if widened is True:
        widened = _widened_8bit(stored.levels[0]) if stored.kind == "uint16" else None
    return MapImage(
        raw=stored.levels,
        kind=stored.kind,
        bits=stored.bits,
        effective_bits=8 if widened else stored.bits,
        widened=widened,
        alpha=stored.channels >= 4,
        two_channel=stored.channels == 2,
        file_format=stored.file_format,
        compression=stored.compression,
        icc_profile=stored.icc_profile,
        name=name,
        channel_names=stored.channel_names,
        srgb_transfer=stored.srgb,
        early=stored.early,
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


def to_unit(pixels: np.ndarray, kind: str, widened: str | None) -> np.ndarray:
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
