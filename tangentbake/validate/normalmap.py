"""Checks on a tangent-space normal-map image (docs/research/normalmap-validation.md, sections 3.1-3.3
and 7, items 7-14).

Order of work, all whole-array over the texels (a mesh, when given, restricts the statistics to
texels inside its UV islands):

1. Layout: alpha, two channels (Z reconstructed), signed float data, non-finite values,
   16-bit files holding 8-bit data, lossy sources, ICC profiles.
2. Encoding family and gamma damage, as competing hypotheses: the standard decoding n = 2c - 1,
   blue as z = b ("Z-zero"), and the map after undoing an sRGB decode or encode. Each is scored
   by the fraction of sampled texels it makes unit length, counted only on texels where the
   hypotheses disagree (near-flat texels fit all of them and say nothing). A hypothesis other
   than the standard one is reported only when it explains markedly more texels. This reads the
   numbers of that page's section 2.5 (median |n| 1.28 and flat colour ~54 after an sRGB decode,
   1.20 and ~187 after an encode) off the pixels instead of hard-coding them, and they go into
   the message.
3. Unit length within the quantization of the effective bit depth, z <= 0, object space, clipping.
4. Green convention (green.py), then the with-mesh island checks (islands.py).
5. Stored mip levels: renormalized, consistent with the level above, not flipped.

Hypotheses run on a deterministic subsample of at most 2**20 texels (they are global
statistics); the unit-length fraction and everything reported per texel use every texel.
"""

from __future__ import annotations

import math

import numpy as np

from .. import fpmath, green_names, kernels
from ..arrays import dot as _dot
from ..gltf.material import linear_to_srgb, srgb_to_linear
from . import bands as _bands
from . import native
from .bands import BBox, ExactSum, Gathered, Streamed, bands, percentile, reduce_bands
from .findings import ERROR, Finding, finding
from .green import DX, GL, INCONCLUSIVE, downsample, green_from_source, level0_pass
from .image import MapImage, to_unit
from .options import CONVENTION_NAMES, ValidateOptions

SAMPLE = 1 << 20
UASTC_LEVELS = 3.0  # unit-length tolerance of a UASTC-coded map, in 8-bit steps (unit_tolerance)
HYPOTHESIS_TOLERANCE = 0.03  # |1 - |n|| a hypothesis must reach; loose because undoing a gamma curve amplifies quantization
MIN_INFORMATIVE = 0.01  # fewer disagreeing texels than this fraction of the sample: the map cannot tell the hypotheses apart


def unit_tolerance(image: MapImage, levels: float) -> float:
    """Largest | |n| - 1 | that quantization alone explains, times ``levels``.

    Per channel the rounding error of c is half a step, 2c - 1 doubles it, three channels add
    up to sqrt(3) of it: sqrt(3) / (2**bits - 1) (8-bit: 0.0068, the validator's vertex limit too).
    """
    if image.compression == "UASTC":
        # A KTX2 decoded from UASTC LDR 4x4 blocks: the codec's error, not 8-bit rounding, bounds
        # |n|. Measured on fixtures/KTX2 (tests/tools/make_ktx2_fixture.py, quality 100): 96.4%
        # of texels within one 8-bit step, 99.6% within three.
        levels *= UASTC_LEVELS
    if image.kind == "half":
        step = 2.0**-11
    elif image.kind == "float":
        step = 2.0**-20
    else:
        step = 1.0 / (2**image.effective_bits - 1)
    return levels * math.sqrt(3.0) * step


# The sRGB transfer, one implementation (gltf/material.py): encode linear, decode encoded.
srgb_encode = linear_to_srgb
srgb_decode = srgb_to_linear


def code_scale(image: MapImage) -> int | None:
    """The integer c = code / scale was divided by (read_map's to_unit), or None for float data."""
    if image.kind == "uint8" or image.widened == "x256":
        return 255
    if image.kind == "uint16":
        return 65535
    return None


def transfer(c: np.ndarray, curve, scale: int | None) -> np.ndarray:
    """curve(c), elementwise. Integer data has at most scale + 1 distinct values c = k / scale, so
    the curve is evaluated once per code and looked up: the same bits as evaluating it on every
    texel (k / scale is the same division read_map made), at a fraction of the cost."""
    if scale is None:
        return curve(c)
    table = curve(np.arange(scale + 1, dtype=np.float64) / float(scale))
    codes = np.rint(c * float(scale)).astype(np.int64)
    np.clip(codes, 0, scale, out=codes)
    return table[codes]


def decode(pixels: np.ndarray, *, signed: bool, two_channel: bool) -> np.ndarray:
    """(h, w, 3) float64 normals from stored values (c in [0, 1], or signed vectors).

    Two-channel data gets z = sqrt(max(0, 1 - x^2 - y^2)) (BC5 / RG maps, docs/research/normalmap-validation.md section 2.4).
    """
    if two_channel:
        xy = pixels[..., :2] if signed else 2.0 * pixels[..., :2] - 1.0
        z = np.sqrt(np.maximum(0.0, 1.0 - xy[..., 0] ** 2 - xy[..., 1] ** 2))
        return np.concatenate([xy, z[..., None]], axis=-1)
    rgb = pixels[..., :3]
    return rgb.copy() if signed else 2.0 * rgb - 1.0


def _lengths(n: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(n, n))


def _clipped(data: np.ndarray, eps: float) -> np.ndarray:
    """Texels whose R or G is within ``eps`` of 0 or of full scale (a clipped slope), from the
    stored values (..., >= 2): the four comparisons or-ed in place. The same booleans as
    ``((rg <= eps) | (rg >= 1 - eps)).any(axis=-1)``, whose reduction over a strided axis of
    two was the largest part of a 16-bit band's step 3 (10 of 26 ms per 2^18 texels)."""
    if data.shape[-1] < 2:  # no G: R alone, as the slice of two would give
        return (data[..., 0] <= eps) | (data[..., 0] >= 1.0 - eps)
    r, g = data[..., 0], data[..., 1]
    high = 1.0 - eps
    clipped = r <= eps
    clipped |= r >= high
    clipped |= g <= eps
    clipped |= g >= high
    return clipped


def _percent(x: float) -> str:
    if x == 0:
        return "0%"
    if x < 0.001:
        return f"{100 * x:.3f}%"
    return f"{100 * x:.1f}%" if x < 0.995 or x == 1 else f"{100 * x:.2f}%"


def _hypotheses(c: np.ndarray) -> dict[str, np.ndarray]:
    """| |n| - 1 | per sampled texel under each decoding hypothesis; c is (k, 3) float data
    (integer codes go through hypothesis_counts)."""

    def dev(n):
        return np.abs(_lengths(n) - 1.0)

    return {
        "standard": dev(2.0 * c - 1.0),
        "z_zero": dev(np.stack([2.0 * c[:, 0] - 1.0, 2.0 * c[:, 1] - 1.0, c[:, 2]], axis=1)),
        # The stored map was decoded (linearized) as if sRGB: re-encode to recover it.
        "gamma_decoded": dev(2.0 * srgb_encode(c) - 1.0),
        # The stored map was encoded with the sRGB curve: decode to recover it.
        "gamma_encoded": dev(2.0 * srgb_decode(c) - 1.0),
    }


HYPOTHESES = ("standard", "z_zero", "gamma_decoded", "gamma_encoded")  # step 2's decodings, in this order everywhere
_CODE_TABLES: dict = {}  # scale -> (the squares of every code under each hypothesis, its 8-bit code)


def _code_tables(scale: int) -> tuple[np.ndarray, np.ndarray]:
    """For every integer code k of data read as c = k / scale (to_unit's division, transfer's
    tables): the squared components of its normal under each hypothesis, as (4, scale + 1) f64,
    made by _hypotheses' expressions ((2c - 1)^2; c^2, z_zero's blue; (2 curve(c) - 1)^2 for the
    sRGB encode, then decode), and its 8-bit code (_rg_mode's rounding of c * 255)."""
    if scale not in _CODE_TABLES:
        c = np.arange(scale + 1, dtype=np.float64) / float(scale)
        standard, encoded, decoded = 2.0 * c - 1.0, 2.0 * srgb_encode(c) - 1.0, 2.0 * srgb_decode(c) - 1.0
        squares = np.stack([standard * standard, c * c, encoded * encoded, decoded * decoded])
        _CODE_TABLES[scale] = squares, np.clip(np.rint(c * 255.0), 0, 255).astype(np.int64)
    return _CODE_TABLES[scale]


@kernels.twin(native.hypothesis_counts)
def hypothesis_counts(codes, weights, tables, tol, spread, lengths):
    """Step 2 on a sample of integer codes (k, 3) below tables' width, each row counted
    ``weights`` times (or once): the weighted counts [informative, then of those the ones within
    ``tol`` under each of HYPOTHESES], a texel being informative when its four deviations
    | |n| - 1 | spread by more than ``spread``; ``lengths`` (k,) gets each texel's |2c - 1|.
    The lengths from the squared components of _code_tables, summed as arrays.dot sums."""
    codes = np.asarray(codes)
    if codes.size and (codes.min() < 0 or codes.max() >= tables.shape[1]):
        raise IndexError("hypothesis_counts: a code is outside the tables")
    r, g, b = codes[:, 0], codes[:, 1], codes[:, 2]
    devs = []
    for across, blue in ((0, 0), (0, 1), (2, 2), (3, 3)):
        total = tables[across][r] + tables[across][g]
        total += tables[blue][b]
        length = np.sqrt(total)
        if not devs:
            lengths[...] = length
        devs.append(np.abs(length - 1.0))
    stack = np.stack(devs)
    informative = (stack.max(axis=0) - stack.min(axis=0)) > spread
    return [_count(informative, weights)] + [_count(informative & (d <= tol), weights) for d in devs]


def _rg_mode(codes: np.ndarray, weights=None) -> tuple[int, int, int]:
    """The most common 8-bit (R, G) pair and the median 8-bit blue of the texels that have it,
    from 8-bit codes (k, channels) (rows counted ``weights`` times when given)."""
    key = codes[:, 0] * 256 + codes[:, 1]
    counts = np.bincount(key, minlength=65536) if weights is None else np.bincount(key, weights=weights, minlength=65536)
    mode = int(counts.argmax())
    if codes.shape[1] <= 2:
        return mode // 256, mode % 256, 0
    have = key == mode
    blue = int(_median(codes[have, 2], None if weights is None else weights[have]))
    return mode // 256, mode % 256, blue


class _Collector:
    def __init__(self, where: dict):
        self.where = where
        self.findings: list[Finding] = []

    def add(self, code: str, message: str, severity: str | None = None, fix: dict | None = None, **location):
        """One finding; ``fix`` (values for its template, tangentbake/validate/explain.py) ends the
        message with the command that repairs it."""
        merged = dict(self.where)
        merged.update(location)
        if fix is not None:
            from .explain import fix_hint

            message += fix_hint(code, merged, **fix)
        self.findings.append(finding(code, message, severity, **merged))


class _Map:
    """One map's state while its checks run: the image, the texel masks and what earlier steps
    decided (signed data, two channels, the decoding), and the findings and statistics so far.
    Texel work goes through row bands (bands.py), never a full-size float array of mip 0."""

    def __init__(self, image: MapImage, options: ValidateOptions, in_gltf: bool, islands, where: dict | None, progress):
        self.image, self.options, self.t = image, options, options.thresholds
        self.in_gltf, self.islands = in_gltf, islands
        self.out = _Collector(dict(where or {"image": image.name}))
        self.stats: dict = dict(image.describe())
        self.h, self.w = image.height, image.width
        self.declared = CONVENTION_NAMES[options.convention]
        self.progress = progress or (lambda stage, fraction: None)
        self.any_nonfinite = False
        self.finite = None  # (h, w) bool once a texel is found non-finite; None: every texel is finite
        self.mask = self.green_mask = None  # the texels steps 3 and 4 use (_texel_masks); None: every texel
        self.signed = self.two_channel = False
        self.blue_constant = None
        self.decoding = "standard"
        self.tol = unit_tolerance(image, self.t.unit_levels)
        self.keys = None  # the 8-bit code keys (_code_keys), when step 3 goes by code
        self.early = None  # work done while the map was decoded (early_checks), taken by the steps that use it
        self.wait = None  # early_checks' wait for rows of a map still being decoded (images.read_stored)

    def rows(self, mask: np.ndarray | None, y0: int, y1: int) -> np.ndarray:
        """Rows y0..y1 of a texel mask (``mask`` None: every texel)."""
        return np.ones((y1 - y0, self.w), dtype=bool) if mask is None else mask[y0:y1]

    def bands(self, stage: str):
        """(y0, y1) over mip 0, reporting the fraction done of ``stage``."""
        for y0, y1 in bands(self.h, self.w):
            yield y0, y1
            self.progress(stage, y1 / self.h)

    def data(self, y0: int, y1: int) -> np.ndarray:
        """Stored values of rows y0..y1 (c in [0, 1] or float), non-finite texels as 0."""
        if self.wait is not None:
            self.wait(y1)
        data = self.image.band(y0, y1)
        if self.any_nonfinite:
            data = np.where(self.finite[y0:y1, :, None], data, 0.0)
        return data

    def normals(self, y0: int, y1: int, data: np.ndarray | None = None) -> np.ndarray:
        # ``data`` given: those stored values (any shape (..., k)) instead of rows y0..y1
        """Rows y0..y1 decoded with the decoding step 2 chose."""
        data = self.data(y0, y1) if data is None else data
        if self.decoding == "standard":
            return decode(data, signed=self.signed, two_channel=self.two_channel)
        if self.decoding == "z_zero":
            return np.concatenate([2.0 * data[..., :2] - 1.0, data[..., 2:3]], axis=-1)
        curve = srgb_encode if self.decoding == "gamma_decoded" else srgb_decode
        return 2.0 * transfer(data[..., :3], curve, code_scale(self.image)) - 1.0


def check_normal_map(
    image: MapImage,
    options: ValidateOptions = ValidateOptions(),
    *,
    in_gltf: bool = False,
    islands=None,
    where: dict | None = None,
    progress=None,
) -> tuple[list[Finding], dict]:
    """Every image check on one normal map; returns (findings, statistics for the report).

    in_gltf : the map is a glTF normalTexture (glTF's rules apply: RGB, no alpha)
    islands : an islands.IslandMap rasterized at this image's size, or None
    where : location fields every finding carries (image name, JSON pointer)
    progress : called as progress(stage, fraction) while the texel passes run, or None
    """
    m = _Map(image, options, in_gltf, islands, where, progress)
    m.early, image.early = image.early, None
    _check_layout(m)
    texels = _texel_masks(m)
    m.stats["texels_checked"] = texels
    if texels == 0:
        m.stats["decoding"] = "none"
        return m.out.findings, m.stats
    m.keys = _code_keys(m)
    _check_encoding(m)
    object_space = _check_texels(m)
    m.keys = None  # step 3 was their last user
    _check_relief(m, object_space)
    m.early = None
    if len(image.raw) > 1:
        m.stats["mips"] = _check_mips(m.out, image, m.signed, m.two_channel, m.decoding, m.tol, m.t)
    return m.out.findings, m.stats


def _check_layout(m: _Map) -> None:
    """Step 1: non-finite values, signed float data, alpha, constant blue, two channels, 8-bit data
    in 16 bits, lossy sources, ICC profiles, NPOT: one pass over the stored values."""
    image, out = m.image, m.out
    bad, bad_box, low, alpha, blue = _scan_layout(m)
    if bad:
        m.any_nonfinite = True
        out.add(
            "NORMALMAP_NOT_FINITE", f"{bad} texels ({_percent(bad / (m.h * m.w))}) hold NaN or infinity", region=bad_box.value
        )
    m.signed = image.is_float and low < -1e-3
    if m.signed:
        out.add("NORMALMAP_SIGNED_FLOAT", f"{image.kind} data with values below 0: decoded as signed vectors n = c (not 2c - 1)")
    m.two_channel = image.two_channel
    _channel_findings(m, alpha, blue)
    _storage_findings(m)


def _scan_layout(m: _Map):
    """The one pass over the stored values, band by band: (non-finite texels, their box, the
    lowest X/Y/Z value of float data, [first, min, max] of alpha and of blue or None); marks the
    non-finite texels in ``m.finite``."""
    image = m.image
    channels = image.raw[0].shape[-1]
    bad, bad_box = 0, BBox(m.w)
    low = np.inf
    seen = {3: None, 2: None}  # alpha, blue: [first texel, min, max]
    if not image.is_float:
        return bad, bad_box, low, *_code_extremes(m, channels)
    for y0, y1 in m.bands("layout"):
        data = image.band(y0, y1)
        if image.is_float:
            finite = np.isfinite(data).all(axis=-1)
            if not finite.all():
                if m.finite is None:
                    m.finite = np.ones((m.h, m.w), dtype=bool)
                m.finite[y0:y1] = finite
                bad += int(np.count_nonzero(~finite))
                bad_box.add(y0, ~finite)
                data = np.where(finite[..., None], data, 0.0)
            low = min(low, float(np.min(data[..., : min(3, channels)])))
        for index in (3, 2):
            if channels > index:
                values = data[..., index]
                if seen[index] is None:
                    seen[index] = [float(values.flat[0]), float(values.min()), float(values.max())]
                else:
                    old = seen[index]
                    old[1], old[2] = min(old[1], float(values.min())), max(old[2], float(values.max()))
    return bad, bad_box, low, seen[3], seen[2]


def _code_extremes(m: _Map, channels: int):
    """_scan_layout's [first, min, max] of alpha and of blue (or None) for integer data, from the
    stored codes: to_unit is non-decreasing in the code, so the extremes of the converted values
    are the converted extremes, with the same bits, and no band is converted."""
    image = m.image
    seen = {3: None, 2: None}
    for y0, y1 in m.bands("layout"):
        raw = image.raw[0][y0:y1]
        for index in (3, 2):
            if channels > index:
                values = raw[..., index]
                low, high = values.min(), values.max()
                if seen[index] is None:
                    seen[index] = [values.flat[0], low, high]
                else:
                    old = seen[index]
                    old[1], old[2] = min(old[1], low), max(old[2], high)
    unit = {}
    for index, found in seen.items():
        if found is not None:
            codes = to_unit(np.array(found, dtype=image.raw[0].dtype), image.kind, image.widened)
            unit[index] = [float(v) for v in codes]
    return unit.get(3), unit.get(2)


def _channel_findings(m: _Map, alpha, blue) -> None:
    """Alpha, a constant blue (X and Y only: read as two channels) and two-channel files."""
    image, out = m.image, m.out
    if image.alpha:
        first, a_min, a_max = alpha
        alpha_note = f"constant {first:.3g}" if float(a_max - a_min) == 0.0 else f"varying {a_min:.3g}..{a_max:.3g}"
        out.add(
            "NORMALMAP_HAS_ALPHA",
            f"{image.channel_names and ''.join(image.channel_names) or 'RGBA'} image with an alpha channel ({alpha_note}); glTF normal maps SHOULD be RGB",
            fix={},
        )
    if not m.two_channel and not m.signed:
        first, b_min, b_max = blue
        if float(b_max - b_min) < 0.5 / 255.0:
            m.blue_constant = first
            if m.blue_constant <= 0.5 + 0.5 / 255.0:
                out.add(
                    "NORMALMAP_XY_ONLY",
                    f"blue is {round(m.blue_constant * 255)} on every texel (z = {2 * m.blue_constant - 1:+.3f}): X and Y only; "
                    "store z = sqrt(1 - x^2 - y^2) in blue (glTF needs RGB)",
                )
                m.two_channel = True
    if image.two_channel:
        out.add(
            "NORMALMAP_TWO_CHANNEL",
            f"two-channel ({''.join(image.channel_names)}) {image.file_format.upper()} map: Z reconstructed as sqrt(1 - x^2 - y^2)"
            + ("; a glTF normalTexture must be RGB: expand it before export" if m.in_gltf else ""),
            severity=ERROR if m.in_gltf else None,
            fix={"lead": "or expand it"} if m.in_gltf else None,
        )


def _storage_findings(m: _Map) -> None:
    """What the file's storage says: 8-bit data in 16 bits, lossy compression, the sRGB
    transfer, an ICC profile, a size that is not a power of two."""
    image, out = m.image, m.out
    if image.widened:
        out.add(
            "NORMALMAP_EFFECTIVELY_8BIT",
            f"16-bit file holds 8-bit data (every value {'a multiple of 257' if image.widened == 'x257' else 'shifted left by 8 bits'}): "
            "judged with the 8-bit tolerance; re-export from the 16-bit source or save as 8-bit",
            fix={"lead": "to save as 8-bit"},
        )
    if image.lossy:
        what = (
            image.compression
            if image.compression.upper() in ("DXT1", "DXT3", "DXT5", "BC1", "BC2", "BC3", "ETC1S")
            else image.file_format.upper()
        )
        out.add(
            "NORMALMAP_LOSSY",
            f"{what} compression is lossy for normal maps (unit length and fine relief suffer); "
            + ("use UASTC for KTX2 normal maps" if what == "ETC1S" else "use PNG, or BC5 on the GPU"),
        )
    if image.srgb_transfer:
        out.add(
            "NORMALMAP_SRGB_TRANSFER",
            "the KTX2 file declares the sRGB transfer function: a renderer decodes its texels from sRGB when sampling, "
            "which bends every normal (the damage NORMALMAP_GAMMA_DECODED describes, done by the GPU); "
            "re-encode it as linear data (the texels were checked as stored)",
        )
    if image.icc_profile:
        out.add(
            "NORMALMAP_ICC_PROFILE",
            "the file embeds an ICC profile: normal maps are linear data; strip it (glTF-Validator warns, readers must ignore it)",
        )
    if (m.w & (m.w - 1)) or (m.h & (m.h - 1)):
        out.add("NORMALMAP_NPOT", f"{m.w} x {m.h} is not a power of two")


def _texel_masks(m: _Map) -> int:
    """The texels the statistics use (finite, inside the islands with a mesh) and those the green
    check uses (finite, island interiors); returns how many the statistics use. A mask of every
    texel is held as None (no full-size array for a map checked whole)."""
    m.mask = None if m.finite is None else m.finite.copy()
    m.green_mask = None if m.finite is None else m.finite.copy()
    if m.islands is not None and m.islands.usable:
        inside = m.islands.labels >= 0
        if np.count_nonzero(inside) >= 64:
            m.mask = inside if m.mask is None else m.mask & inside
            m.green_mask = m.islands.interior.copy() if m.green_mask is None else m.green_mask & m.islands.interior
    return m.h * m.w if m.mask is None else int(np.count_nonzero(m.mask))


def _sample_indices(m: _Map, count: int):
    """(y0, y1, flat indices in those rows) of every step-th texel of the mask in row-major
    order, step = count // SAMPLE: the hypotheses' sample."""
    step = max(1, count // SAMPLE)
    seen = 0
    for y0, y1 in m.bands("sampling"):
        first = (-seen) % step
        if m.mask is None:  # every texel: the same indices without a mask of the band
            size = (y1 - y0) * m.w
            if first < size:
                yield y0, y1, np.arange(first, size, step)
            seen += size
            continue
        local = np.flatnonzero(m.mask[y0:y1].ravel())
        if first < len(local):
            yield y0, y1, local[first::step]
        seen += len(local)


def _sampled_texels(m: _Map, count: int):
    """The sample as (values (k, 3), how many sampled texels have each or None when each row is
    one texel, the scale). Integer data: the codes k of c = k / scale (int32; scale 255 for the
    8-bit codes, where each distinct (R, G, B) comes once with its count: the statistics of step 2
    are functions of the codes, the same numbers, decoded once per code; else to_unit's numerators
    and code_scale). Float data: the values to_unit gives, and scale None."""
    if m.keys is not None:
        keys = np.concatenate(
            [m.keys.picked(y0, y1, index) for y0, y1, index in _sample_indices(m, count)] or [np.zeros(0, np.int32)]
        )
        distinct, counts = code_histogram(keys, None, CODE_KEYS)
        return np.stack([(distinct >> shift) & 255 for shift in (16, 8, 0)], axis=-1).astype(np.int32), counts, 255
    scale = code_scale(m.image) if not m.any_nonfinite else None
    integer = scale is not None
    picked = []
    for y0, y1, index in _sample_indices(m, count):
        # only the picked texels are converted: the same values m.data gives them
        raw = m.image.raw[0][y0:y1]
        codes = raw.reshape(-1, raw.shape[-1])[index, :3]
        if integer:
            picked.append((codes >> 8 if m.image.widened == "x256" else codes).astype(np.int32))
            continue
        codes = to_unit(codes, m.image.kind, m.image.widened)
        if m.any_nonfinite:
            codes = np.where(m.finite[y0:y1].reshape(-1)[index, None], codes, 0.0)
        picked.append(codes)
    return (np.concatenate(picked) if picked else np.zeros((0, 3), np.int32 if integer else np.float64)), None, scale


def _count(where: np.ndarray, weights) -> int:
    return int(np.count_nonzero(where)) if weights is None else int(weights[where].sum())


def _median(values: np.ndarray, weights) -> float:
    """np.median of the texel multiset (values repeated ``weights`` times): the middle value, or
    the mean of the two middle ones, as np.median computes it."""
    if weights is None:
        return _bands.median(values)
    order = np.argsort(values, kind="stable")
    values, ends = values[order], np.cumsum(weights[order])
    n = int(ends[-1])

    def rank(k):
        return values[np.searchsorted(ends, k, side="right")]

    if n % 2:
        return float(rank(n // 2))
    return float(np.mean(np.array([rank(n // 2 - 1), rank(n // 2)])))


def _check_encoding(m: _Map) -> None:
    """Step 2: the encoding family and gamma damage, as competing hypotheses on a sample."""
    if m.signed or m.two_channel:
        m.stats["decoding"] = m.decoding
        return
    t, out, stats = m.t, m.out, m.stats
    sampled, weights, scale = _sampled_texels(m, m.stats["texels_checked"])
    total = len(sampled) if weights is None else int(weights.sum())
    spread = 2.0 * HYPOTHESIS_TOLERANCE
    if scale is not None:  # integer codes: every hypothesis from per-code tables, in one pass
        squares, eight_bit = _code_tables(scale)
        lengths = np.zeros(len(sampled))
        informative_count, *fitting = hypothesis_counts(sampled, weights, squares, HYPOTHESIS_TOLERANCE, spread, lengths)
        codes8 = eight_bit[sampled]
    else:
        devs = _hypotheses(sampled)
        stack = np.stack([devs[name] for name in HYPOTHESES])
        informative = (stack.max(axis=0) - stack.min(axis=0)) > spread
        informative_count = _count(informative, weights)
        fitting = [_count(informative & (devs[name] <= HYPOTHESIS_TOLERANCE), weights) for name in HYPOTHESES]
        lengths = _lengths(2.0 * sampled - 1.0)
        codes8 = np.clip(np.rint(sampled * 255.0), 0, 255).astype(np.int64)
    fits = {}
    decoding = "standard"
    if informative_count >= MIN_INFORMATIVE * total:
        fits = {name: float(k) / informative_count for name, k in zip(HYPOTHESES, fitting)}
        best = max(fits, key=fits.get)
        if best != "standard" and fits[best] >= t.gamma_min_fit and fits[best] - fits["standard"] >= t.gamma_min_gain:
            decoding = best
    median_length = _median(lengths, weights)
    r, g, b = _rg_mode(codes8, weights)
    stats["hypotheses"] = {name: round(v, 4) for name, v in fits.items()}
    stats["informative_fraction"] = round(float(informative_count) / total, 4)
    stats["median_length"] = round(median_length, 4)
    stats["mode_rgb8"] = [r, g, b]
    evidence = (
        f"median |n| {median_length:.3f}, most common (R, G) = ({r}, {g}) with B = {b}; "
        f"undoing it makes {_percent(fits.get(decoding, 0))} of the disagreeing texels unit length vs {_percent(fits.get('standard', 0))} as stored"
    )
    if decoding == "gamma_decoded":
        out.add(
            "NORMALMAP_GAMMA_DECODED",
            f"the map was decoded from sRGB to linear (read as a colour image): {evidence}; "
            "re-export it as linear/non-colour data",
            fix={"lead": "or repair it"},
        )
    elif decoding == "gamma_encoded":
        out.add(
            "NORMALMAP_GAMMA_ENCODED",
            f"the map was encoded with the sRGB curve (saved gamma-corrected): {evidence}; "
            "re-export it as linear/non-colour data",
            fix={"lead": "or repair it"},
        )
    elif decoding == "z_zero":
        out.add(
            "NORMALMAP_Z_ZERO_ENCODING",
            f"blue stores z = b (0..1) instead of z = 2b - 1: {_percent(fits['z_zero'])} of the disagreeing texels are unit "
            f"length as z = b vs {_percent(fits['standard'])} as glTF decodes them; re-encode blue as (z + 1) / 2",
        )
    m.decoding = decoding
    stats["decoding"] = decoding


PLAUSIBLE_LENGTH = 0.25  # | |n| - 1 | up to this is a normal at all (black or white backgrounds are not)
# A texel facing away from +Z by more than 135 deg (z < -sqrt(1/2), so |z| > |(x, y)|) is no slope
# at all: a slope a baker clipped has R or G at 0 or full scale, |x| or |y| = 1 before
# normalizing and |z| <= 1, so it stays within 135 deg. Such texels are the back of a closed
# object in an object-space map.
FACING_AWAY_Z = -math.sqrt(0.5)


class _TexelStats:
    """Step 3's accumulators over the bands of mip 0."""

    def __init__(self, m: _Map, texels: int):
        self.unit = self.nonpositive = self.clipped = 0
        self.not_unit_box, self.nonpositive_box, self.clipped_box = BBox(m.w), BBox(m.w), BBox(m.w)
        self.z_sum = ExactSum()
        if 2 * 8 * texels <= _bands.WHOLE_BYTES:
            self.deviation, self.tilt = Gathered(texels), Gathered(texels)
        else:  # the gathered values would not fit: select them in more passes over the bands
            self.deviation = Streamed(lambda y0, y1: _texel_values(m, y0, y1)[0], m.h, m.w)
            self.tilt = Streamed(lambda y0, y1: _texel_values(m, y0, y1)[1], m.h, m.w)


class _SpaceStats:
    """Tangent or object space, from the texels that decode to roughly unit vectors (step 3)."""

    def __init__(self, m: _Map):
        self.count = self.into = self.away = 0
        self.into_box = BBox(m.w)
        self.sums = [ExactSum(), ExactSum(), ExactSum()]

    def add(self, y0, n, length, plausible, depth):
        """A tangent-space map describes a surface seen from outside: its normals point out of the
        surface (z > 0; steep bevels reach the horizon, z ~ 0, but not far below it) and their mean
        is along +Z (slopes average out). An object-space map has the object's directions: a
        closed object points a large share of its texels down (z < -object_space_depth), and a
        one-sided object facing elsewhere has a mean normal leaning far from +Z. Texels far from
        unit length (black or white backgrounds, fill colours) say nothing about either. Texels
        facing away (more than 135 deg from +Z, FACING_AWAY_Z) are counted apart: no clipped slope
        of a tangent-space bake reaches them (see _check_texels)."""
        self.merge(self.partial(y0, n, length, plausible, depth))

    def partial(self, y0, n, length, plausible, depth, z=None, sums=None):
        """add's counts, box and integer part sums of one band, to ``merge`` in band order (the
        part a band's thread computes). ``z`` (n_z / length) and ``sums`` (the three part sums,
        unit_sums') when the caller has them already: the same values."""
        z = n[..., 2] / length if z is None else z
        return _space_partial(
            y0,
            z,
            plausible,
            depth,
            sums if sums is not None else [self.sums[k].partial((n[..., k] / length)[plausible]) for k in range(3)],
        )

    def merge(self, partial) -> None:
        count, into, away, into_box, sums = partial
        self.count += count
        self.into += into
        self.away += away
        self.into_box.merge(into_box)
        for total, part in zip(self.sums, sums):
            total.merge(part)

    def evidence(self, texels: int, t) -> dict:
        mean = [s.value / self.count for s in self.sums]
        horizontal = math.sqrt(mean[0] * mean[0] + mean[1] * mean[1])
        lean = float(fpmath.degrees(fpmath.atan2(np.array([horizontal]), np.array([mean[2]])))[0])
        into_degrees = 90.0 + float(fpmath.degrees(fpmath.asin(np.array([min(1.0, t.object_space_depth)])))[0])
        return {
            "into_box": self.into_box,
            "into_degrees": into_degrees,
            "into_surface_fraction": round(float(self.into) / self.count, 6),
            "facing_away_fraction": round(float(self.away) / self.count, 6),
            "mean_normal_z": round(mean[2], 4) + 0.0,
            "mean_tilt_degrees": round(lean, 3),
            "plausible_fraction": round(self.count / max(1, texels), 6),
        }


def _space_partial(y0, z, plausible, depth, sums, away=FACING_AWAY_Z):
    """_SpaceStats.partial's tuple from a band's n_z / |n| (``z``), plausible texels and part sums."""
    into = (z < -depth) & plausible
    return (
        int(np.count_nonzero(plausible)),
        int(np.count_nonzero(into)),
        int(np.count_nonzero((z < away) & plausible)),
        BBox.partial(y0, into),
        sums,
    )


def _space_pass(m: _Map, everything: bool) -> _SpaceStats:
    """The space statistics over every masked texel (when fewer than 64 are plausible)."""
    space = _SpaceStats(m)
    for y0, y1 in m.bands("texels"):
        n = m.normals(y0, y1)
        length = _lengths(n)
        length = np.where(length > 0, length, 1.0)
        mask = m.rows(m.mask, y0, y1)
        space.add(
            y0, n, length, mask if everything else mask & (np.abs(length - 1.0) <= PLAUSIBLE_LENGTH), m.t.object_space_depth
        )
    return space


def _texels_by_band(m: _Map, texels: int, with_space: bool, with_clipping: bool):
    """Step 3's statistics, band by band over mip 0 (any data): each band's counts, boxes,
    integer part sums and gathered values on the bands' threads (numpy releases the GIL in its
    kernels), merged on the calling thread in band order, so the thread count changes no bit."""
    acc, space, band, combine = _texel_pass(m, texels, with_space, with_clipping)
    reduce_bands(band, combine, m.h, m.w)
    return acc, space


def _texel_pass(m: _Map, texels: int, with_space: bool, with_clipping: bool):
    """_texels_by_band's (acc, space, band(y0, y1), combine(band's result)): combine takes the
    bands' results in band order. Without a mask the bands may be cut anywhere (early_checks
    runs them beside the green check's first pass, on its bands)."""
    t = m.t
    acc = _TexelStats(m, texels)
    space = _SpaceStats(m) if with_space else None
    eps = 0.5 / (2**m.image.effective_bits - 1)
    # Gathered values are written by the bands' threads at their place in band order (the
    # masked texels of the bands above come first): the same array as adding them in turn.
    gathered = isinstance(acc.deviation, Gathered) and isinstance(acc.tilt, Gathered)
    offsets, offset = {}, 0
    if gathered and m.mask is not None:
        for y0, y1 in bands(m.h, m.w):
            offsets[y0] = offset
            offset += int(np.count_nonzero(m.mask[y0:y1]))

    def place(y0):
        """Where the band from y0 writes its gathered values, or None (added in turn instead)."""
        if not gathered:
            return None
        return y0 * m.w if m.mask is None else offsets.get(y0)

    def gather(target, y0, values):
        start = place(y0)
        if start is not None:
            target.values[start : start + values.size] = values
            return values.size
        return values

    codes = _codes16(m)
    limits = None if space is None else (PLAUSIBLE_LENGTH, t.object_space_depth, FACING_AWAY_Z)

    def band(y0, y1):
        mask = None if m.mask is None else m.mask[y0:y1]
        start = place(y0) if codes else None
        if start is not None:  # 16-bit codes, decoded as standard: the whole band in one pass (texel_codes)
            if m.wait is not None:
                m.wait(y1)
            size = (y1 - y0) * m.w if mask is None else int(np.count_nonzero(mask))
            deviation = acc.deviation.values[start : start + size]
            tilt = acc.tilt.values[start : start + size]
            stats = texel_codes(
                m.image.raw[0][y0:y1], y0, mask, eps, m.tol, limits, with_clipping, acc.z_sum.exponent, deviation, tilt
            )
            deviation, tilt = size, size
        else:
            data = m.data(y0, y1)
            n = m.normals(y0, y1, data)
            stats, deviation, tilt = _band_stats(
                y0, data, n, m.rows(mask, 0, y1 - y0), eps, m.tol, limits, with_clipping, acc.z_sum.exponent
            )
            deviation, tilt = gather(acc.deviation, y0, deviation), gather(acc.tilt, y0, tilt)
        unit, not_unit_box, nonpositive, nonpositive_box, clipped, clipped_box, space_found, z_sum = stats
        found = {
            "y1": y1,
            "unit": unit,
            "not_unit_box": not_unit_box,
            "deviation": deviation,
            "nonpositive": nonpositive,
            "nonpositive_box": nonpositive_box,
            "z_sum": z_sum,
            "space": space_found,
            "tilt": tilt,
        }
        if with_clipping:
            found["clipped"] = clipped
            found["clipped_box"] = clipped_box
        return found

    def combine(found):
        acc.unit += found["unit"]
        acc.not_unit_box.merge(found["not_unit_box"])
        for target, values in ((acc.deviation, found["deviation"]), (acc.tilt, found["tilt"])):
            if isinstance(values, int):  # gathered in place
                target.size += values
            else:
                target.add(values)
        acc.nonpositive += found["nonpositive"]
        acc.nonpositive_box.merge(found["nonpositive_box"])
        acc.z_sum.merge(found["z_sum"])
        if space is not None:
            space.merge(found["space"])
        if with_clipping:
            acc.clipped += found["clipped"]
            acc.clipped_box.merge(found["clipped_box"])
        m.progress("texels", found["y1"] / m.h)

    return acc, space, band, combine


def _band_stats(y0, data, n, mask, eps, tol, limits, with_clipping, exponent):
    """Step 3 of one band from its stored values ``data`` and normals ``n``: ((unit, not_unit_box,
    nonpositive, nonpositive_box, clipped, clipped_box, space partial or None, z_sum's parts),
    deviation of the masked texels, their tilt's sine). ``limits``: (PLAUSIBLE_LENGTH, the object
    space depth, FACING_AWAY_Z), or None: no space statistics; without ``with_clipping`` clipped
    is 0 and its box None."""
    # x^2 + y^2 once, for the length (arrays.dot's order: x x + y y, then + z z) and the tilt
    # (x^2 is x x): the same bits as _lengths and the tilt's own expression
    xy = n[..., 0] * n[..., 0]
    xy += n[..., 1] * n[..., 1]
    length = np.sqrt(xy + n[..., 2] * n[..., 2])
    deviation = np.abs(length - 1.0)
    unit_ok = deviation <= tol
    nz = n[..., 2]
    nonpositive = (nz <= 0.0) & mask
    safe = np.where(length > 0, length, 1.0)
    plausible = None if limits is None else mask & (deviation <= limits[0])
    # z_sum's and the space sums' part sums in one pass (every ExactSum here has exponent 1)
    sums = unit_sums(n, safe, mask, plausible, exponent)
    space = None
    if limits is not None:
        space = _space_partial(y0, nz / safe, plausible, limits[1], [sums[2:4], sums[4:6], sums[6:]], limits[2])
    clipped, clipped_box = 0, None
    if with_clipping:
        where = _clipped(data, eps)
        where &= mask
        clipped, clipped_box = int(np.count_nonzero(where)), BBox.partial(y0, where)
    stats = (
        int(np.count_nonzero(unit_ok & mask)),
        BBox.partial(y0, mask & ~unit_ok),
        int(np.count_nonzero(nonpositive)),
        BBox.partial(y0, nonpositive),
        clipped,
        clipped_box,
        space,
        sums[:2],
    )
    return stats, deviation[mask], (np.sqrt(xy, out=xy) / safe)[mask]


def _codes16(m: _Map) -> bool:
    """Whether step 3 of the map can go by its 16-bit codes (texel_codes): uint16 data as stored,
    three channels or more, every texel finite, decoded as standard."""
    image = m.image
    if image.kind != "uint16" or image.widened is not None or image.raw[0].shape[-1] < 3:
        return False
    return m.decoding == "standard" and not m.signed and not m.two_channel and not m.any_nonfinite


@kernels.twin(native.texel_codes)
def texel_codes(raw, y0, mask, eps, tol, limits, with_clipping, exponent, deviation, tilt):
    """Step 3 of a band of 16-bit codes raw (rows, width, >= 3) decoded as standard (to_unit,
    then decode): _band_stats' statistics of the texels of ``mask`` (None: every texel), their
    deviations and tilts written into ``deviation`` and ``tilt`` (room for exactly those)."""
    data = to_unit(raw, "uint16", None)
    n = decode(data, signed=False, two_channel=False)
    mask = np.ones(raw.shape[:2], dtype=bool) if mask is None else mask
    stats, deviation[...], tilt[...] = _band_stats(y0, data, n, mask, eps, tol, limits, with_clipping, exponent)
    return stats


def _texel_values(m: _Map, y0: int, y1: int):
    """(| |n| - 1 |, the tilt's sine) of the masked texels of rows y0..y1, computed as
    _texels_by_band computes them (a Streamed selection's later passes)."""
    n = m.normals(y0, y1)
    mask = m.rows(m.mask, y0, y1)
    length = _lengths(n)
    safe = np.where(length > 0, length, 1.0)
    return np.abs(length - 1.0)[mask], (np.sqrt(n[..., 0] ** 2 + n[..., 1] ** 2) / safe)[mask]


CODE_KEYS = 1 << 24  # 8-bit (R, G, B) codes


class _Codes:
    """The integer keys of a map's 8-bit code values (pack_codes), made band by band from the
    stored codes whenever a pass needs them: never a full-size array of them."""

    def __init__(self, m: _Map):
        self.m = m
        self.channels = 2 if m.two_channel else 3

    def band(self, y0: int, y1: int) -> np.ndarray:
        """The keys of rows y0..y1, (rows, w) int32."""
        image = self.m.image
        codes = image.raw[0][y0:y1]
        if image.kind == "uint16":
            codes = codes >> 8 if image.widened == "x256" else codes // 257
        keys = np.zeros(codes.shape[:2], dtype=np.int32)
        pack_codes(codes, self.channels, keys)
        return keys

    def picked(self, y0: int, y1: int, index: np.ndarray) -> np.ndarray:
        """``band(y0, y1).reshape(-1)[index]``, packing only the texels at ``index``."""
        raw = self.m.image.raw[0][y0:y1]
        codes = raw.reshape(-1, raw.shape[-1])[index][None]
        if self.m.image.kind == "uint16":
            codes = codes >> 8 if self.m.image.widened == "x256" else codes // 257
        keys = np.zeros(codes.shape[:2], dtype=np.int32)
        pack_codes(codes, self.channels, keys)
        return keys[0]

    def histogram(self, mask: np.ndarray | None, limit: int):
        """code_histogram of every key where ``mask`` is set (every texel when None), counted band
        by band into one _CodeTable of ``limit`` counts."""
        m = self.m
        table = _CodeTable(limit)

        def band(y0, y1):
            found = code_histogram(self.band(y0, y1), None if mask is None else mask[y0:y1], limit)
            m.progress("sampling", y1 / m.h)
            return found

        reduce_bands(band, lambda found: table.add(*found), m.h, m.w)
        return table.found()


class _CodeTable:
    """Counts per code key in [0, limit), added band by band (distinct keys within a band), and
    which pages of the table any count went to: the keys found are read back from those pages
    only, never the whole table (2^24 counts, 128 MiB, of which a map touches a few percent; the
    pages it never touched are never faulted in). The table's memory is not zeroed up front: a
    page is zeroed when a key first lands on it, so its first touch is a write. (Zeroed memory
    from calloc is the kernel's zero page until written; adding to it read the zero page in and
    then faulted again on the write, each such fault flushing the other core's TLB: 4.5 % of an
    8-bit 4096² validate's CPU.)"""

    PAGE = 512  # counts per page: 4 KiB

    def __init__(self, limit: int):
        pages = -(-limit // self.PAGE)
        # Not zeroed here (see above): add zeroes a page before anything reads or adds to it, and
        # found reads touched pages only; tests/test_validate_codes.py fills the memory first.
        self.table = np.empty((pages, self.PAGE), dtype=np.int64)  # noqa: TID251
        self.counts = self.table.reshape(-1)[:limit]
        self.touched = np.zeros(pages, dtype=bool)

    def add(self, distinct: np.ndarray, counts: np.ndarray) -> None:
        """Add ``counts`` at the keys ``distinct`` (ascending, no key twice: code_histogram's)."""
        pages = distinct // self.PAGE  # ascending too: each page once is where it changes
        pages = pages[np.flatnonzero(np.diff(pages, prepend=-1))]
        fresh = pages[~self.touched[pages]]
        if fresh.size:
            self.table[fresh] = 0
            self.touched[fresh] = True
        self.counts[distinct] += counts  # distinct: no repeated index

    def found(self):
        """(the keys with a count, ascending; their counts), int64 both."""
        pages = np.flatnonzero(self.touched)
        keys = []
        for start in range(0, len(pages), 256):  # 1 MiB of counts copied at a time
            chosen = pages[start : start + 256]
            where = np.flatnonzero(self.table[chosen])
            keys.append(chosen[where // self.PAGE] * self.PAGE + where % self.PAGE)
        keys = np.concatenate(keys) if keys else np.zeros(0, dtype=np.int64)
        return keys.astype(np.int64), self.counts[keys]


def _code_keys(m: _Map):
    """The 8-bit code keys (R, G, B, or R, G for two-channel maps) as a _Codes, when every
    statistic of step 3 is a function of them: 8-bit data, or 8-bit data widened to 16 bits (its
    c = k / 255 is the same float as v / 65535 for v = 257 k). None otherwise."""
    image = m.image
    if not (image.kind == "uint8" or image.widened) or m.signed:
        return None
    return _Codes(m)


def _uint8_codes(raw, channels, keys) -> bool:
    return raw.dtype == np.uint8


@kernels.twin(native.decode_planes, when=_uint8_codes)
def decode_planes(raw, tables, channels) -> list:
    """The first ``channels`` component planes (rows, w) float64 of raw (rows, w, c) codes decoded
    through ``tables`` (256, 3): plane k is tables[raw[..., k], k]."""
    return [tables[:, k][raw[..., k]] for k in range(channels)]


@kernels.twin(native.pack_codes, when=_uint8_codes)
def pack_codes(raw, channels, keys) -> None:
    """keys (rows, w) int32 = the first ``channels`` 8-bit code values of each texel of raw
    (rows, w, c) as one integer, the first channel highest."""
    keys[...] = 0
    for k in range(channels):
        keys <<= 8
        keys |= raw[..., k].astype(np.int32)


@kernels.twin(native.unit_sums)
def unit_sums(n, safe, mask, plausible, exponent) -> tuple:
    """Step 3's exact sums of a band's unit components (ExactSum.partial's integer part sums):
    n_z / safe over ``mask``, then n_x / safe, n_y / safe, n_z / safe over ``plausible`` (or
    three (0, 0) when it is None): 8 ints. n (..., 3) and safe, mask, plausible (...)."""
    z = ExactSum(exponent).partial((n[..., 2] / safe)[mask])
    if plausible is None:
        return (*z, 0, 0, 0, 0, 0, 0)
    return (*z, *(part for k in range(3) for part in ExactSum(exponent).partial((n[..., k] / safe)[plausible])))


@kernels.twin(native.code_histogram)
def code_histogram(keys, mask, limit):
    """(distinct, counts): the distinct values of ``keys`` (int32, each in [0, limit)) where
    ``mask`` is set (every texel when it is None), ascending, and how many texels have each
    (int64 both)."""
    selected = keys.reshape(-1) if mask is None else keys[mask]
    if selected.size and (int(selected.min()) < 0 or int(selected.max()) >= limit):
        raise IndexError(f"code keys outside [0, {limit})")
    distinct, counts = np.unique(selected, return_counts=True)
    return distinct.astype(np.int64), counts.astype(np.int64)


class _Lazy:
    """A bounding box computed only when a finding asks for it."""

    def __init__(self, compute):
        self.compute = compute

    @property
    def value(self):
        return self.compute()


class _Weighted:
    """Distinct values with how many texels have each: order statistics of the texel multiset."""

    def __init__(self, values: np.ndarray, weights: np.ndarray):
        order = np.argsort(values, kind="stable")
        self.values, self.weights = values[order], weights[order]

    def kth(self, k: int) -> float:
        return float(self.values[np.searchsorted(np.cumsum(self.weights), k, side="right")])

    def percentile(self, q: float) -> float:
        """np.percentile of the texel multiset (bands.percentile: without repeating the values)."""
        return percentile(self.kth, int(self.weights.sum()), q)


def _texels_by_code(m: _Map, keys: _Codes, texels: int, with_space: bool, with_clipping: bool):
    """Step 3's statistics from the histogram of the code values: each distinct code is decoded
    once, with the same arithmetic as a texel of it, and counted as many times as texels have it
    (sums through the same integer parts, so the same bits as the band pass)."""
    t = m.t
    limit = CODE_KEYS if not m.two_channel else 1 << 16
    early = m.early.take_histogram(m, limit) if m.early is not None else None
    distinct, weights = early if early is not None else keys.histogram(m.mask, limit)
    channels = 2 if m.two_channel else 3
    codes = np.stack([(distinct >> (8 * (channels - 1 - k))) & 255 for k in range(channels)], axis=-1)
    data = codes.astype(np.float64) / 255.0
    if channels == 2:
        data = np.concatenate([data, np.zeros((len(data), 1))], axis=-1)
    n = m.normals(0, 0, data)
    length = _lengths(n)
    deviation = np.abs(length - 1.0)
    unit_ok = deviation <= m.tol
    nz = n[..., 2]
    nonpositive = nz <= 0.0
    safe = np.where(length > 0, length, 1.0)

    def box(where):
        def compute():
            table = np.zeros(CODE_KEYS, dtype=bool)
            table[distinct[where]] = True
            found = BBox(m.w)
            for y0, y1 in bands(m.h, m.w):
                found.add(y0, table[keys.band(y0, y1)] & m.rows(m.mask, y0, y1))
            return found.value

        return _Lazy(compute)

    acc = _TexelStats.__new__(_TexelStats)
    acc.unit = int(weights[unit_ok].sum())
    acc.not_unit_box = box(~unit_ok)
    acc.deviation = _Weighted(deviation, weights)
    acc.nonpositive = int(weights[nonpositive].sum())
    acc.nonpositive_box = box(nonpositive)
    acc.z_sum = ExactSum()
    acc.z_sum.add(nz / safe, weights)
    acc.clipped = 0
    if with_clipping:
        eps = 0.5 / (2**m.image.effective_bits - 1)
        clipped = _clipped(data, eps)
        acc.clipped = int(weights[clipped].sum())
        acc.clipped_box = box(clipped)
    acc.tilt = _Weighted(np.sqrt(n[..., 0] ** 2 + n[..., 1] ** 2) / safe, weights)
    space = None
    if with_space:
        plausible = deviation <= PLAUSIBLE_LENGTH
        if int(weights[plausible].sum()) < 64:
            plausible = np.ones(len(distinct), dtype=bool)
        space = _SpaceStats(m)
        into = ((nz / safe) < -t.object_space_depth) & plausible
        space.count = int(weights[plausible].sum())
        space.into = int(weights[into].sum())
        space.away = int(weights[((nz / safe) < FACING_AWAY_Z) & plausible].sum())
        space.into_box = box(into)
        for k in range(3):
            space.sums[k].add((n[..., k] / safe)[plausible], weights[plausible])
    return acc, space


def _order_statistics(acc, k: int) -> tuple[float, float]:
    """(the 95th percentile of | |n| - 1 |, the k-th smallest tilt sine): two selections in
    place over values gathered whole, one per thread (np.partition releases the GIL); the same
    values as one after the other. Streamed selections (bands of their own) run in turn."""
    if isinstance(acc.deviation, Gathered) and isinstance(acc.tilt, Gathered):
        from ..arrays import parallel_map

        return tuple(parallel_map(lambda pick: pick(), [lambda: acc.deviation.percentile(95), lambda: acc.tilt.kth(k)]))
    return acc.deviation.percentile(95), acc.tilt.kth(k)


class _Selection:
    """_order_statistics(acc, k) on a thread of its own, begun as soon as the values were gathered
    (early_checks): the same selections on the same values, so the same two numbers."""

    def __init__(self, acc, k: int):
        import threading

        self.k, self.found = k, None
        self.thread = None
        if isinstance(acc.deviation, Gathered) and isinstance(acc.tilt, Gathered):
            self.thread = threading.Thread(target=self._select, args=(acc,), daemon=True)
            try:
                self.thread.start()
            except RuntimeError:  # "can't start new thread": _check_texels selects them itself
                self.thread = None

    def _select(self, acc) -> None:
        try:
            self.found = _order_statistics(acc, self.k)
        except MemoryError:  # _check_texels selects them itself (in place: the same values)
            self.found = None

    def join(self) -> None:
        if self.thread is not None:
            self.thread.join()
            self.thread = None

    def result(self, k: int):
        """The two numbers for ``k``, or None when they were not selected."""
        self.join()
        return self.found if k == self.k else None


def _check_texels(m: _Map) -> bool:
    """Step 3: unit length, z <= 0, tangent or object space, clipping, the tilt percentile, in one
    pass over mip 0; returns whether the map is object-space."""
    t, out, stats, image = m.t, m.out, m.stats, m.image
    texels = stats["texels_checked"]
    with_space = not m.two_channel and m.decoding in ("standard", "gamma_decoded", "gamma_encoded")
    with_clipping = not image.is_float and not m.signed
    early = m.early.take_texels(m, with_space, with_clipping) if m.early is not None else None
    selection = None
    if m.keys is not None:
        acc, space = _texels_by_code(m, m.keys, texels, with_space, with_clipping)
    elif early is not None:
        acc, space, selection = early
        if space is not None and space.count < 64:
            space = _space_pass(m, everything=True)
    else:
        acc, space = _texels_by_band(m, texels, with_space, with_clipping)
        if space is not None and space.count < 64:
            space = _space_pass(m, everything=True)

    k = int(0.99 * (texels - 1))
    found = selection.result(k) if selection is not None else None
    p95_deviation, tilt_k = found if found is not None else _order_statistics(acc, k)
    unit_fraction = float(acc.unit) / texels
    stats["unit"] = {
        "tolerance": m.tol,
        "fraction": round(unit_fraction, 6),
        "p95_deviation": p95_deviation,
        "decoding": m.decoding,
    }
    del acc.deviation
    if m.decoding == "standard" and unit_fraction < t.unit_min_fraction:
        scope = "island texels" if texels < m.h * m.w else "texels"
        note = ""
        if m.blue_constant is not None and m.blue_constant >= 1.0 - 0.5 / 255.0:
            note = " (blue is full scale on every texel: (x, y) were stored without a renormalized z; renderers normalize, but the tilt is not what a unit-length bake gives)"
        elif m.two_channel:
            note = " ((x, y) outside the unit disc)"
        elif image.lossy:
            note = " (expected after lossy compression)"
        out.add(
            "NORMALMAP_NOT_UNIT",
            f"{_percent(unit_fraction)} of {scope} are unit length within {m.tol:.2g} "
            f"({image.effective_bits if not image.is_float else image.kind}-bit quantization; need {_percent(t.unit_min_fraction)}); "
            f"95th percentile | |n| - 1 | = {stats['unit']['p95_deviation']:.3g}{note}",
            region=acc.not_unit_box.value,
            fix={},
        )

    z_fraction = float(acc.nonpositive) / texels
    # + 0.0: a mean that rounds to zero is reported as 0.0, never -0.0
    stats["z"] = {"nonpositive_fraction": round(z_fraction, 6), "mean": round(acc.z_sum.value / texels, 4) + 0.0}
    object_space = False
    if space is not None:
        evidence = space.evidence(texels, t)
        # facing_away_fraction decides only when texels point into the surface; the report keeps
        # the statistics it always had.
        stats["z"].update({k: v for k, v in evidence.items() if k not in ("into_box", "into_degrees", "facing_away_fraction")})
        into, lean, mean_z = evidence["into_surface_fraction"], evidence["mean_tilt_degrees"], evidence["mean_normal_z"]
        away = evidence["facing_away_fraction"]
        facts = (
            f"{_percent(into)} of texels point more than {evidence['into_degrees']:.0f} deg into the surface (z < -{t.object_space_depth:g}; "
            f"limit {_percent(t.object_space_z_fraction)}), the mean normal has z {mean_z:.2f} and leans {lean:.0f} deg from +Z"
        )
        # The mean normal along +Z says tangent space (slopes average out) unless texels face away
        # from it (more than 135 deg, where no clipped bevel reaches): a closed object's back.
        along_z = mean_z >= t.object_space_mean_z and lean <= t.object_space_mean_tilt
        into_is_object = into > t.object_space_z_fraction and (not along_z or away > t.object_space_z_fraction)
        if into_is_object or (mean_z < t.object_space_mean_z and lean > t.object_space_mean_tilt):
            object_space = True
            out.add(
                "NORMALMAP_OBJECT_SPACE",
                f"not a tangent-space map: {facts} (a tangent-space map points out of its surface, "
                f"its mean normal along +Z); an object/world-space map, or a broken decode",
                region=evidence["into_box"].value,
                fix={"lead": "if it is object space"},
            )
        elif into > t.object_space_z_fraction:
            out.add(
                "NORMALMAP_INTO_SURFACE",
                f"{_percent(into)} of texels point more than {evidence['into_degrees']:.0f} deg into the surface "
                f"(z < -{t.object_space_depth:g}; limit {_percent(t.object_space_z_fraction)}), which no tangent-space "
                f"surface seen from outside has, yet the mean normal has z {mean_z:.2f} and leans {lean:.1f} deg from +Z "
                f"and {_percent(away)} face away by more than 135 deg (limit {_percent(t.object_space_z_fraction)}): "
                "a tangent-space map with impossible texels, typically bevels a baker saturated past the horizon; "
                "renderers shade them dark or black; re-bake with a wider cage or clamp them to the horizon",
                region=evidence["into_box"].value,
            )
        elif z_fraction > t.negative_z_max_fraction:
            out.add(
                "NORMALMAP_NEGATIVE_Z",
                f"{_percent(z_fraction)} of texels have z <= 0 (blue <= 127; limit {_percent(t.negative_z_max_fraction)}): "
                f"they point into the surface or lie on its horizon ({_percent(into)} more than {evidence['into_degrees']:.0f} deg into it)",
                region=acc.nonpositive_box.value,
            )
    if with_clipping and not object_space:
        clipped_fraction = float(acc.clipped) / texels
        stats["clipped_fraction"] = round(clipped_fraction, 6)
        if clipped_fraction > t.clipped_max_fraction:
            out.add(
                "NORMALMAP_CLIPPED",
                f"{_percent(clipped_fraction)} of texels have R or G at 0 or full scale (limit {_percent(t.clipped_max_fraction)}): "
                "slopes were clipped",
                region=acc.clipped_box.value,
            )

    p99_tilt = float(fpmath.degrees(fpmath.asin(min(1.0, tilt_k))))
    stats["p99_tilt_degrees"] = round(p99_tilt, 3)
    return object_space


class _GreenSource:
    """Level 0 of the green check as component planes, band by band (green.green_from_source).

    8-bit data (and 8-bit data widened to 16 bits) is decoded per channel through a table of
    the 256 codes, made by the same decoding as every other texel, so the planes hold the same
    values at a fraction of the cost."""

    def __init__(self, m: _Map):
        self.m = m
        self.shape = (m.h, m.w)
        self.tables = self.wide = None
        image = m.image
        if (image.kind == "uint8" or image.widened) and not m.signed:
            codes = np.arange(256, dtype=np.float64) / 255.0
            self.tables = m.normals(0, 0, np.stack([codes, codes, codes], axis=-1))
        elif image.kind == "uint16" and not m.signed and not m.two_channel:
            # 16-bit data: code_blocks looks its 65536 codes up the same way (to_unit's v / 65535)
            codes = np.arange(1 << 16, dtype=np.float64) / 65535.0
            self.wide = m.normals(0, 0, np.stack([codes, codes, codes], axis=-1))

    def planes(self, y0: int, y1: int):
        m = self.m
        if self.tables is None:
            n = m.normals(y0, y1)
            return n[..., 0], n[..., 1], n[..., 2]
        raw = m.image.raw[0][y0:y1]
        channels = 2 if m.two_channel else 3
        if m.image.kind == "uint16":
            raw = raw >> 8 if m.image.widened == "x256" else raw // 257
        planes = decode_planes(raw, self.tables, channels)
        if m.two_channel:  # decode's z = sqrt(max(0, 1 - x^2 - y^2)), on the planes
            x, y = planes
            planes.append(np.sqrt(np.maximum(0.0, 1.0 - x**2 - y**2)))
        return tuple(planes)

    def __call__(self, y0: int, y1: int):
        n = self.planes(y0, y1)
        self.m.progress("green convention", y1 / self.m.h)
        return n, self.m.rows(self.m.green_mask, y0, y1) & (n[2] != 0.0)

    def codes(self, y0: int, y1: int):
        """(raw uint8 or uint16 codes, their tables, valid mask or None: every texel) of rows
        y0..y1 for the green check's code_blocks, or None where the planes are not a lookup of
        three codes."""
        m = self.m
        if m.two_channel or (self.tables is None and self.wide is None):
            return None
        raw = m.image.raw[0][y0:y1]
        if self.tables is not None and m.image.kind == "uint16":
            raw = (raw >> 8 if m.image.widened == "x256" else raw // 257).astype(np.uint8)
        m.progress("green convention", y1 / m.h)
        return raw, self.tables if self.tables is not None else self.wide, None if m.green_mask is None else m.green_mask[y0:y1]

    def whole(self):
        return self(0, self.m.h)


class _Arriving:
    """A level-0 green source over a map still being decoded: each band waits for its rows."""

    def __init__(self, source: _GreenSource, wait):
        self.source, self.wait, self.shape = source, wait, source.shape

    def __call__(self, y0: int, y1: int):
        self.wait(y1)
        return self.source(y0, y1)

    def codes(self, y0: int, y1: int):
        self.wait(y1)
        return self.source.codes(y0, y1)


class _Early:
    """What early_checks computed while the map was decoded, on the decisions it assumed
    (standard decoding, every texel checked, no mesh): the code histogram of every texel (8-bit
    data), step 3's statistics texel by texel and its two selections (16-bit data) and the green
    check's first pass over level 0. Each step takes its part only when the run decided the same (the same values, so
    the same report), and drops it either way."""

    def __init__(self, histogram, green, texels=None):
        self.histogram, self.green, self.texels = histogram, green, texels

    def take_texels(self, m: _Map, with_space: bool, with_clipping: bool):
        """(acc, space, the order statistics' selection begun early or None), or None."""
        found, self.texels = self.texels, None
        if found is None:
            return None
        selection = found[2] if len(found) > 2 else None
        if selection is not None:
            selection.join()  # its values are the early ones: never left running beside other work
        image = m.image
        if found[0] != (with_space, with_clipping) or m.mask is not None or m.decoding != "standard":
            return None
        if m.signed or m.any_nonfinite or image.widened is not None:
            return None
        return (*found[1], selection)

    def take_histogram(self, m: _Map, limit: int):
        found, self.histogram = self.histogram, None
        if found is None or m.mask is not None or found[0] != limit or found[1] != m.two_channel:
            return None
        return found[2].found()

    def take_green(self, m: _Map):
        found, self.green = self.green, None
        image = m.image
        assumed = not m.signed and m.decoding == "standard" and m.green_mask is None and not m.any_nonfinite
        if found is None or not assumed or (image.kind == "uint16" and image.widened is not None):
            return None
        return found


def early_checks(options: ValidateOptions = ValidateOptions()):
    """The ``consume`` of images.read_stored for check_normal_map(options): while level 0 of an
    8-bit map is decoded, the histogram of its codes and the green check's first pass over it
    run on the bands' threads as its rows land; of a 16-bit map, step 3 (whose two selections
    then begin on a thread of their own), with the green check's first pass on the same bands
    where that pass streams (holding no blocks beside step 3's gathered values); check_normal_map
    takes them from the image's ``early`` when its own decisions match the assumed ones, else
    computes them as without."""

    def consume(image: MapImage, wait):
        try:
            return _early(image, options, wait)
        except MemoryError:  # work ahead is optional: the steps make their own, as without it
            return None

    return consume


def _early(image: MapImage, options: ValidateOptions, wait):
    import threading

    from .green import _level_plan

    m = _Map(image, options, False, None, None, None)
    m.two_channel = image.two_channel
    if image.kind not in ("uint8", "uint16"):
        return None
    texels = None
    if image.kind == "uint16":  # step 3 as the rows land (a widened map drops it)
        m.wait = wait
        with_space = not m.two_channel
        k = int(0.99 * (m.h * m.w - 1))
        if any(_level_plan((m.h, m.w), m.t)):  # blocks held whole would add to step 3's gathered values
            acc, space = _texels_by_band(m, m.h * m.w, with_space, True)
            m.wait = None
            # step 3's two selections begin at once, on a thread beside the steps before it
            return _Early(None, None, ((with_space, True), (acc, space), _Selection(acc, k)))
        # a streamed first pass holds no blocks: step 3 on its bands, beside it
        acc, space, texel_band, combine = _texel_pass(m, m.h * m.w, with_space, True)
        waiting, lock = {"next": 0}, threading.Lock()

        def per_band(y0, y1):  # on the green pass's bands (any cut: no mask here)
            found = texel_band(y0, y1)
            with lock:  # combined in band order as soon as the bands above are
                waiting[y0] = (y1, found)
                while waiting["next"] in waiting:
                    y1, found = waiting.pop(waiting["next"])
                    combine(found)
                    waiting["next"] = y1

        green = level0_pass(_Arriving(_GreenSource(m), wait), m.t, per_band)
        m.wait = None
        if waiting["next"] != m.h:  # not every row was seen (cannot happen): step 3 without it
            return _Early(None, green, None)
        return _Early(None, green, ((with_space, True), (acc, space), _Selection(acc, k)))
    histogram = per_band = None
    if image.kind == "uint8":
        keys, limit, lock = _Codes(m), CODE_KEYS if not m.two_channel else 1 << 16, threading.Lock()
        histogram = (limit, m.two_channel, _CodeTable(limit))

        def per_band(y0, y1):
            found = code_histogram(keys.band(y0, y1), None, limit)
            with lock:
                histogram[2].add(*found)  # integer counts: the same table in any order

    green = level0_pass(_Arriving(_GreenSource(m), wait), m.t, per_band)
    return _Early(histogram, green, texels)


def _check_relief(m: _Map, object_space: bool) -> None:
    """Step 4: a flat map, else the green convention (green.py); then the island checks."""
    t, out, stats = m.t, m.out, m.stats
    p99_tilt = stats["p99_tilt_degrees"]
    verdict = None
    if p99_tilt < t.flat_max_degrees:
        out.add(
            "NORMALMAP_FLAT",
            f"99% of texels tilt less than {p99_tilt:.2f} deg from +Z: a flat (placeholder) map; the green convention cannot be checked",
        )
    elif not object_space:
        islands = m.islands
        labels = islands.labels if islands is not None and islands.usable else None
        level0 = m.early.take_green(m) if m.early is not None else None
        verdict = green_from_source(_GreenSource(m), t, labels=_green_labels(m, labels), level0=level0)
        stats["green"] = verdict.as_dict()
        _green_findings(out, verdict, m.options, m.declared)

    if m.islands is not None:
        from .islands import island_findings

        finite = m.finite if m.finite is not None else np.ones((m.h, m.w), dtype=bool)
        stats["islands"] = island_findings(out, m.normals(0, m.h), finite, m.islands, verdict, m.options)


def _green_labels(m: _Map, labels: np.ndarray | None):
    """The island ids the green check's vote uses: those of its texels, -1 elsewhere."""
    if labels is None or m.green_mask is None:
        return labels
    return np.where(m.green_mask, labels, -1)


_OPTION_NAMES = green_names.ALIASES  # the convention codes as the command line spells them


def _green_findings(out: _Collector, verdict, options: ValidateOptions, declared: str):
    scores = ", ".join("-" if s is None else f"{s:+.2f}" for s in verdict.mip_scores)
    evidence = f"curl score s per mip 0..{len(verdict.mip_scores) - 1}: {scores}"
    if verdict.tiles_voting:
        evidence += f"; {verdict.tiles_agreeing} of {verdict.tiles_voting} voting tiles agree"
    if verdict.residual_gl is not None:
        evidence += f"; integration leaves {_percent(verdict.residual_gl)} (GL) vs {_percent(verdict.residual_dx)} (DX) of the gradient unexplained"
    if verdict.reason.startswith("island vote"):
        evidence += f"; decided by {verdict.reason}"
    if verdict.verdict == INCONCLUSIVE:
        out.add(
            "NORMALMAP_GREEN_INCONCLUSIVE",
            f"green convention undecided ({verdict.reason}): {evidence}; check it by eye against {declared}",
        )
        return
    found = CONVENTION_NAMES[verdict.verdict]
    if verdict.verdict != options.convention:
        out.add(
            "NORMALMAP_GREEN_FLIPPED",
            f"green channel is {found} but {declared} is required: {evidence}",
            fix={
                "lead": "flip green (g -> 1 - g)",
                "found": _OPTION_NAMES[verdict.verdict],
                "declared": _OPTION_NAMES[options.convention],
            },
        )
    else:
        out.add("NORMALMAP_GREEN_CONVENTION", f"green channel is {found}, as required: {evidence}")


def _check_mips(out: _Collector, image: MapImage, signed: bool, two_channel: bool, decoding: str, tol: float, t) -> list[dict]:
    """Stored mip levels: unit length, agreement with the renormalized box filter of the level above."""

    def normals(level):
        n = decode(image.level(level), signed=signed, two_channel=two_channel)
        if decoding == "z_zero":
            n[..., 2] = image.level(level)[..., 2]
        return np.where(np.isfinite(n), n, 0.0)

    reports = []
    previous = normals(0)
    mean_lengths = [float(np.mean(_lengths(previous)))]
    not_normalized, shortened = [], True
    for level in range(1, len(image.raw)):
        current = normals(level)
        h, w = current.shape[:2]
        if min(h, w) < 4:
            break
        length = _lengths(current)
        unit_fraction = float(np.mean(np.abs(length - 1.0) <= tol))
        mean_lengths.append(float(np.mean(length)))
        expected, ok = downsample(previous, np.ones(previous.shape[:2], dtype=bool))
        eh, ew = min(h, expected.shape[0]), min(w, expected.shape[1])
        expected, ok = expected[:eh, :ew], ok[:eh, :ew]
        got = current[:eh, :ew] / np.where(length[:eh, :ew] > 0, length[:eh, :ew], 1.0)[..., None]
        cosine = np.clip(_dot(got, expected), -1.0, 1.0)
        angle = fpmath.degrees(fpmath.acos(cosine[ok]))
        median_angle = _bands.median(angle) if angle.size else 0.0
        report = {
            "level": level,
            "width": w,
            "height": h,
            "unit_fraction": round(unit_fraction, 4),
            "median_degrees": round(median_angle, 3),
        }
        reports.append(report)
        # A flipped channel shows as anti-correlation with the level above, where there is relief.
        for axis, channel in ((1, "green"), (0, "red")):
            a, b = got[..., axis][ok], expected[..., axis][ok]
            energy = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
            if energy > 0 and np.sum(np.abs(b) > 0.05) >= 16:
                correlation = float(np.sum(a * b)) / energy
                report[f"{channel}_correlation"] = round(correlation, 4)
                if correlation < -0.5:
                    out.add(
                        "NORMALMAP_MIP_FLIPPED",
                        f"mip {level} has {channel} flipped relative to mip {level - 1} (correlation {correlation:+.2f}): "
                        "its mips were generated from a different source; regenerate them",
                        mip=level,
                    )
        if median_angle > t.mip_max_degrees:
            out.add(
                "NORMALMAP_MIP_INCONSISTENT",
                f"mip {level} differs from the renormalized box filter of mip {level - 1} by a median {median_angle:.1f} deg "
                f"(limit {t.mip_max_degrees} deg): generated in gamma space, from other data, or not filtered",
                mip=level,
            )
        if unit_fraction < t.unit_min_fraction and not image.lossy:
            not_normalized.append((level, unit_fraction))
            if not (np.max(length) <= 1.0 + tol):
                shortened = False
        previous = current
    if not_normalized:
        monotone = all(b <= a + tol for a, b in zip(mean_lengths, mean_lengths[1:]))
        levels = ", ".join(f"{lv} ({_percent(f)} unit)" for lv, f in not_normalized)
        note = ""
        if shortened and monotone:
            # Averaging unit normals shortens them; a chain that only ever shrinks is what a plain
            # box filter gives, and what Toksvig-style specular anti-aliasing wants on purpose.
            note = (
                " (shortened, never longer than 1 and shrinking with level: mean |n| "
                + " -> ".join(f"{x:.3f}" for x in mean_lengths[: len(reports) + 1])
                + "; fine only if the shader expects Toksvig-style mips)"
            )
        out.add(
            "NORMALMAP_MIP_NOT_NORMALIZED",
            f"mips {levels} are not renormalized (need {_percent(t.unit_min_fraction)} unit within {tol:.2g}){note}; "
            "renormalize each level after filtering",
            mip=not_normalized[0][0],
        )
    return reports


__all__ = ["check_normal_map", "decode", "unit_tolerance", "GL", "DX", "INCONCLUSIVE"]


def texel_masks(image: MapImage, options: ValidateOptions, islands=None, decoding: str = "standard") -> dict:
    """(h, w) bool masks of the texels behind each per-texel finding of :func:`check_normal_map`,
    by the same tests step 3 counts (``validate --overlay`` draws them; tangentbake/validate/overlay.py):
    ``not_finite``, ``not_unit`` (beyond the quantization's tolerance), ``nonpositive`` (z <= 0),
    ``into`` (z below -object_space_depth, on texels near unit length), ``clipped`` (R or G at 0
    or full scale), each within the texels the statistics use (the island texels with a mesh).
    ``decoding``: the decoding the check chose (its statistics' ``decoding``)."""
    m = _Map(image, options, False, islands, None, None)
    _check_layout(m)
    _texel_masks(m)
    m.decoding = decoding if decoding in ("standard", "z_zero", "gamma_decoded", "gamma_encoded") else "standard"
    shape = (m.h, m.w)
    out = {name: np.zeros(shape, dtype=bool) for name in ("not_unit", "nonpositive", "into", "clipped")}
    out["not_finite"] = np.zeros(shape, dtype=bool) if m.finite is None else ~m.finite
    eps = 0.5 / (2**image.effective_bits - 1)
    for y0, y1 in bands(m.h, m.w):
        data = m.data(y0, y1)
        n = m.normals(y0, y1, data)
        mask = m.rows(m.mask, y0, y1)
        length = _lengths(n)
        deviation = np.abs(length - 1.0)
        out["not_unit"][y0:y1] = mask & ~(deviation <= m.tol)
        out["nonpositive"][y0:y1] = (n[..., 2] <= 0.0) & mask
        safe = np.where(length > 0, length, 1.0)
        out["into"][y0:y1] = (n[..., 2] / safe < -options.thresholds.object_space_depth) & mask & (deviation <= PLAUSIBLE_LENGTH)
        if not m.signed and not image.is_float:
            out["clipped"][y0:y1] = _clipped(data, eps) & mask
    return out
