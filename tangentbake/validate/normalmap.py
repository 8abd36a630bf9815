"""Checks on a tangent-space normal-map image (research notes §3.1-§3.3, §7 items 7-14).

Order of work, all whole-array over the texels (a mesh, when given, restricts the statistics to
texels inside its UV islands):

1. Layout: alpha, two channels (Z reconstructed), signed float data, non-finite values,
   16-bit files holding 8-bit data, lossy sources, ICC profiles.
2. Encoding family and gamma damage, as competing hypotheses: the standard decoding n = 2c - 1,
   blue as z = b ("Z-zero"), and the map after undoing an sRGB decode or encode. Each is scored
   by the fraction of sampled texels it makes unit length, counted only on texels where the
   hypotheses disagree (near-flat texels fit all of them and say nothing). A hypothesis other
   than the standard one is reported only when it explains markedly more texels. This reads the
   numbers of §2.5 (median |n| 1.28 and flat colour ~54 after an sRGB decode, 1.20 and ~187
   after an encode) off the pixels instead of hard-coding them, and they go into the message.
3. Unit length within the quantization of the effective bit depth, z <= 0, object space, clipping.
4. Green convention (green.py), then the with-mesh island checks (islands.py).
5. Stored mip levels: renormalized, consistent with the level above, not flipped.

Hypotheses run on a deterministic subsample of at most 2**20 texels (they are global
statistics); the unit-length fraction and everything reported per texel use every texel.
"""

from __future__ import annotations

import math

import numpy as np

from .. import fpmath
from ..arrays import dot as _dot
from ..gltf.material import linear_to_srgb, srgb_to_linear
from .findings import ERROR, Finding, finding
from .green import DX, GL, INCONCLUSIVE, downsample, green_convention
from .image import MapImage
from .options import CONVENTION_NAMES, ValidateOptions

SAMPLE = 1 << 20
HYPOTHESIS_TOLERANCE = 0.03  # |1 - |n|| a hypothesis must reach; loose because undoing a gamma curve amplifies quantization
MIN_INFORMATIVE = 0.01  # fewer disagreeing texels than this fraction of the sample: the map cannot tell the hypotheses apart


def unit_tolerance(image: MapImage, levels: float) -> float:
    """Largest | |n| - 1 | that quantization alone explains, times ``levels``.

    Per channel the rounding error of c is half a step, 2c - 1 doubles it, three channels add
    up to sqrt(3) of it: sqrt(3) / (2**bits - 1) (8-bit: 0.0068, the validator's vertex limit too).
    """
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
    """The integer c = code / scale was divided by (read_map's _to_unit), or None for float data."""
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

    Two-channel data gets z = sqrt(max(0, 1 - x^2 - y^2)) (BC5 / RG maps, §2.4).
    """
    if two_channel:
        xy = pixels[..., :2] if signed else 2.0 * pixels[..., :2] - 1.0
        z = np.sqrt(np.maximum(0.0, 1.0 - xy[..., 0] ** 2 - xy[..., 1] ** 2))
        return np.concatenate([xy, z[..., None]], axis=-1)
    rgb = pixels[..., :3]
    return rgb.copy() if signed else 2.0 * rgb - 1.0


def _lengths(n: np.ndarray) -> np.ndarray:
    return np.sqrt(_dot(n, n))


def _percent(x: float) -> str:
    if x == 0:
        return "0%"
    if x < 0.001:
        return f"{100 * x:.3f}%"
    return f"{100 * x:.1f}%" if x < 0.995 or x == 1 else f"{100 * x:.2f}%"


def _sample(flat_index: np.ndarray) -> np.ndarray:
    step = max(1, len(flat_index) // SAMPLE)
    return flat_index[::step]


def _hypotheses(c: np.ndarray, tol_standard: float, scale: int | None = None) -> dict[str, np.ndarray]:
    """| |n| - 1 | per sampled texel under each decoding hypothesis; c is (k, 3) codes in [0, 1]
    (integer codes / ``scale``, see transfer)."""

    def dev(n):
        return np.abs(_lengths(n) - 1.0)

    return {
        "standard": dev(2.0 * c - 1.0),
        "z_zero": dev(np.stack([2.0 * c[:, 0] - 1.0, 2.0 * c[:, 1] - 1.0, c[:, 2]], axis=1)),
        # The stored map was decoded (linearized) as if sRGB: re-encode to recover it.
        "gamma_decoded": dev(2.0 * transfer(c, srgb_encode, scale) - 1.0),
        # The stored map was encoded with the sRGB curve: decode to recover it.
        "gamma_encoded": dev(2.0 * transfer(c, srgb_decode, scale) - 1.0),
    }


def _rg_mode(c: np.ndarray) -> tuple[int, int, int]:
    """The most common 8-bit (R, G) pair and the median 8-bit blue of the texels that have it."""
    codes = np.clip(np.rint(c * 255.0), 0, 255).astype(np.int64)
    key = codes[:, 0] * 256 + codes[:, 1]
    mode = int(np.bincount(key, minlength=65536).argmax())
    blue = int(np.median(codes[key == mode, 2])) if c.shape[1] > 2 else 0
    return mode // 256, mode % 256, blue


def _bbox(mask: np.ndarray) -> list[int] | None:
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return None
    return [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1]


class _Collector:
    def __init__(self, where: dict):
        self.where = where
        self.findings: list[Finding] = []

    def add(self, code: str, message: str, severity: str | None = None, **location):
        merged = dict(self.where)
        merged.update(location)
        self.findings.append(finding(code, message, severity, **merged))


def check_normal_map(
    image: MapImage,
    options: ValidateOptions = ValidateOptions(),
    *,
    in_gltf: bool = False,
    islands=None,
    where: dict | None = None,
) -> tuple[list[Finding], dict]:
    """Every image check on one normal map; returns (findings, statistics for the report).

    in_gltf : the map is a glTF normalTexture (glTF's rules apply: RGB, no alpha)
    islands : an islands.IslandMap rasterized at this image's size, or None
    where : location fields every finding carries (image name, JSON pointer)
    """
    t = options.thresholds
    out = _Collector(dict(where or {"image": image.name}))
    stats: dict = dict(image.describe())
    pixels = image.levels[0]
    h, w = pixels.shape[:2]
    declared = CONVENTION_NAMES[options.convention]

    # --- 1. layout -------------------------------------------------------------------------
    data = pixels
    finite = np.isfinite(data).all(axis=-1)
    if not finite.all():
        bad = int(np.count_nonzero(~finite))
        out.add(
            "NORMALMAP_NOT_FINITE", f"{bad} texels ({_percent(bad / finite.size)}) hold NaN or infinity", region=_bbox(~finite)
        )
        data = np.where(finite[..., None], data, 0.0)
    signed = image.is_float and float(np.min(data[..., : min(3, data.shape[-1])])) < -1e-3
    if signed:
        out.add("NORMALMAP_SIGNED_FLOAT", f"{image.kind} data with values below 0: decoded as signed vectors n = c (not 2c - 1)")
    two_channel = image.two_channel
    if image.alpha:
        a = data[..., 3]
        alpha_note = (
            f"constant {a.flat[0]:.3g}"
            if float(a.max() - a.min()) == 0.0
            else f"varying {float(a.min()):.3g}..{float(a.max()):.3g}"
        )
        out.add(
            "NORMALMAP_HAS_ALPHA",
            f"{image.channel_names and ''.join(image.channel_names) or 'RGBA'} image with an alpha channel ({alpha_note}); glTF normal maps SHOULD be RGB",
        )
    blue_constant = None
    if not two_channel and not signed:
        b = data[..., 2]
        if float(b.max() - b.min()) < 0.5 / 255.0:
            blue_constant = float(b.flat[0])
            if blue_constant <= 0.5 + 0.5 / 255.0:
                out.add(
                    "NORMALMAP_XY_ONLY",
                    f"blue is {round(blue_constant * 255)} on every texel (z = {2 * blue_constant - 1:+.3f}): X and Y only; "
                    "store z = sqrt(1 - x^2 - y^2) in blue (glTF needs RGB)",
                )
                two_channel = True
    if image.two_channel:
        out.add(
            "NORMALMAP_TWO_CHANNEL",
            f"two-channel ({''.join(image.channel_names)}) {image.file_format.upper()} map: Z reconstructed as sqrt(1 - x^2 - y^2)"
            + ("; a glTF normalTexture must be RGB: expand it before export" if in_gltf else ""),
            severity=ERROR if in_gltf else None,
        )
    if image.widened:
        out.add(
            "NORMALMAP_EFFECTIVELY_8BIT",
            f"16-bit file holds 8-bit data (every value {'a multiple of 257' if image.widened == 'x257' else 'shifted left by 8 bits'}): "
            "judged with the 8-bit tolerance; re-export from the 16-bit source or save as 8-bit",
        )
    if image.lossy:
        what = (
            image.compression
            if image.compression.upper() in ("DXT1", "DXT3", "DXT5", "BC1", "BC2", "BC3")
            else image.file_format.upper()
        )
        out.add(
            "NORMALMAP_LOSSY",
            f"{what} compression is lossy for normal maps (unit length and fine relief suffer); use PNG, or BC5 on the GPU",
        )
    if image.icc_profile:
        out.add(
            "NORMALMAP_ICC_PROFILE",
            "the file embeds an ICC profile: normal maps are linear data; strip it (glTF-Validator warns, readers must ignore it)",
        )
    if (w & (w - 1)) or (h & (h - 1)):
        out.add("NORMALMAP_NPOT", f"{w} x {h} is not a power of two")

    # --- texel mask: island texels with a mesh --------------------------------------------
    mask = finite.copy()
    green_mask = finite.copy()
    if islands is not None and islands.usable:
        inside = islands.labels >= 0
        if np.count_nonzero(inside) >= 64:
            mask &= inside
            green_mask &= islands.interior
    texels = int(np.count_nonzero(mask))
    stats["texels_checked"] = texels
    if texels == 0:
        stats["decoding"] = "none"
        return out.findings, stats

    # --- 2. encoding family and gamma ------------------------------------------------------
    tol = unit_tolerance(image, t.unit_levels)
    decoding = "standard"
    if not signed and not two_channel:
        flat_index = np.flatnonzero(mask.ravel())
        sampled = data.reshape(-1, data.shape[-1])[_sample(flat_index), :3]
        devs = _hypotheses(sampled, tol, code_scale(image))
        stack = np.stack(list(devs.values()))
        informative = (stack.max(axis=0) - stack.min(axis=0)) > 2.0 * HYPOTHESIS_TOLERANCE
        fits = {}
        if np.count_nonzero(informative) >= MIN_INFORMATIVE * len(sampled):
            fits = {name: float(np.mean(d[informative] <= HYPOTHESIS_TOLERANCE)) for name, d in devs.items()}
            best = max(fits, key=fits.get)
            if best != "standard" and fits[best] >= t.gamma_min_fit and fits[best] - fits["standard"] >= t.gamma_min_gain:
                decoding = best
        standard_length = _lengths(2.0 * sampled - 1.0)
        r, g, b = _rg_mode(sampled)
        stats["hypotheses"] = {name: round(v, 4) for name, v in fits.items()}
        stats["informative_fraction"] = round(float(np.mean(informative)), 4)
        stats["median_length"] = round(float(np.median(standard_length)), 4)
        stats["mode_rgb8"] = [r, g, b]
        evidence = (
            f"median |n| {np.median(standard_length):.3f}, most common (R, G) = ({r}, {g}) with B = {b}; "
            f"undoing it makes {_percent(fits.get(decoding, 0))} of the disagreeing texels unit length vs {_percent(fits.get('standard', 0))} as stored"
        )
        if decoding == "gamma_decoded":
            out.add(
                "NORMALMAP_GAMMA_DECODED",
                f"the map was decoded from sRGB to linear (read as a colour image): {evidence}; "
                "re-export it as linear/non-colour data",
            )
        elif decoding == "gamma_encoded":
            out.add(
                "NORMALMAP_GAMMA_ENCODED",
                f"the map was encoded with the sRGB curve (saved gamma-corrected): {evidence}; "
                "re-export it as linear/non-colour data",
            )
        elif decoding == "z_zero":
            out.add(
                "NORMALMAP_Z_ZERO_ENCODING",
                f"blue stores z = b (0..1) instead of z = 2b - 1: {_percent(fits['z_zero'])} of the disagreeing texels are unit "
                f"length as z = b vs {_percent(fits['standard'])} as glTF decodes them; re-encode blue as (z + 1) / 2",
            )
    stats["decoding"] = decoding

    if decoding == "standard":
        n = decode(data, signed=signed, two_channel=two_channel)
    elif decoding == "z_zero":
        n = np.concatenate([2.0 * data[..., :2] - 1.0, data[..., 2:3]], axis=-1)
    elif decoding == "gamma_decoded":
        n = 2.0 * transfer(data[..., :3], srgb_encode, code_scale(image)) - 1.0
    else:
        n = 2.0 * transfer(data[..., :3], srgb_decode, code_scale(image)) - 1.0

    # --- 3. unit length, z, object space, clipping ---------------------------------------
    length = _lengths(n)
    deviation = np.abs(length - 1.0)
    unit_ok = deviation <= tol
    unit_fraction = float(np.count_nonzero(unit_ok & mask)) / texels
    stats["unit"] = {
        "tolerance": tol,
        "fraction": round(unit_fraction, 6),
        "p95_deviation": float(np.percentile(deviation[mask], 95)),
        "decoding": decoding,
    }
    if decoding == "standard" and unit_fraction < t.unit_min_fraction:
        scope = "island texels" if texels < mask.size else "texels"
        note = ""
        if blue_constant is not None and blue_constant >= 1.0 - 0.5 / 255.0:
            note = " (blue is full scale on every texel: (x, y) were stored without a renormalized z; renderers normalize, but the tilt is not what a unit-length bake gives)"
        elif two_channel:
            note = " ((x, y) outside the unit disc)"
        elif image.lossy:
            note = " (expected after lossy compression)"
        out.add(
            "NORMALMAP_NOT_UNIT",
            f"{_percent(unit_fraction)} of {scope} are unit length within {tol:.2g} "
            f"({image.effective_bits if not image.is_float else image.kind}-bit quantization; need {_percent(t.unit_min_fraction)}); "
            f"95th percentile | |n| - 1 | = {stats['unit']['p95_deviation']:.3g}{note}",
            region=_bbox(mask & ~unit_ok),
        )

    nz = n[..., 2]
    nonpositive = (nz <= 0.0) & mask
    z_fraction = float(np.count_nonzero(nonpositive)) / texels
    safe_length = np.where(length > 0, length, 1.0)
    mean_z = float(np.mean((nz / safe_length)[mask]))
    stats["z"] = {"nonpositive_fraction": round(z_fraction, 6), "mean": round(mean_z, 4)}
    object_space = False
    if not two_channel and decoding in ("standard", "gamma_decoded", "gamma_encoded"):
        space = _space_evidence(n, safe_length, mask, deviation, t)
        stats["z"].update({k: v for k, v in space.items() if k not in ("into", "into_degrees")})
        into, lean = space["into_surface_fraction"], space["mean_tilt_degrees"]
        facts = (
            f"{_percent(into)} of texels point more than {space['into_degrees']:.0f} deg into the surface (z < -{t.object_space_depth:g}; "
            f"limit {_percent(t.object_space_z_fraction)}), the mean normal has z {space['mean_normal_z']:.2f} and leans {lean:.0f} deg from +Z"
        )
        if into > t.object_space_z_fraction or (
            space["mean_normal_z"] < t.object_space_mean_z and lean > t.object_space_mean_tilt
        ):
            object_space = True
            out.add(
                "NORMALMAP_OBJECT_SPACE",
                f"not a tangent-space map: {facts} (a tangent-space map points out of its surface, "
                f"its mean normal along +Z); an object/world-space map, or a broken decode",
                region=_bbox(space["into"]),
            )
        elif z_fraction > t.negative_z_max_fraction:
            out.add(
                "NORMALMAP_NEGATIVE_Z",
                f"{_percent(z_fraction)} of texels have z <= 0 (blue <= 127; limit {_percent(t.negative_z_max_fraction)}): "
                f"they point into the surface or lie on its horizon ({_percent(into)} more than {space['into_degrees']:.0f} deg into it)",
                region=_bbox(nonpositive),
            )
    if not image.is_float and not signed and not object_space:
        eps = 0.5 / (2**image.effective_bits - 1)
        rg = data[..., :2]
        clipped = ((rg <= eps) | (rg >= 1.0 - eps)).any(axis=-1) & mask
        clipped_fraction = float(np.count_nonzero(clipped)) / texels
        stats["clipped_fraction"] = round(clipped_fraction, 6)
        if clipped_fraction > t.clipped_max_fraction:
            out.add(
                "NORMALMAP_CLIPPED",
                f"{_percent(clipped_fraction)} of texels have R or G at 0 or full scale (limit {_percent(t.clipped_max_fraction)}): "
                "slopes were clipped",
                region=_bbox(clipped),
            )

    # --- 4. flat maps, green convention, islands ------------------------------------------
    safe = np.where(length > 0, length, 1.0)
    tilt_sine = np.sqrt(n[..., 0] ** 2 + n[..., 1] ** 2) / safe
    k = int(0.99 * (texels - 1))
    p99_tilt = float(fpmath.degrees(fpmath.asin(min(1.0, float(np.partition(tilt_sine[mask], k)[k])))))
    stats["p99_tilt_degrees"] = round(p99_tilt, 3)
    verdict = None
    if p99_tilt < t.flat_max_degrees:
        out.add(
            "NORMALMAP_FLAT",
            f"99% of texels tilt less than {p99_tilt:.2f} deg from +Z: a flat (placeholder) map; the green convention cannot be checked",
        )
    elif not object_space:
        labels = islands.labels if islands is not None and islands.usable else None
        verdict = green_convention(n, green_mask, t, labels=np.where(green_mask, labels, -1) if labels is not None else None)
        stats["green"] = verdict.as_dict()
        _green_findings(out, verdict, options, declared)

    if islands is not None:
        from .islands import island_findings

        island_stats = island_findings(out, n, finite, islands, verdict, image, options)
        stats["islands"] = island_stats

    # --- 5. stored mips ---------------------------------------------------------------------
    if len(image.levels) > 1:
        stats["mips"] = _check_mips(out, image, signed, two_channel, decoding, tol, t)
    return out.findings, stats


PLAUSIBLE_LENGTH = 0.25  # | |n| - 1 | up to this is a normal at all (black or white backgrounds are not)


def _space_evidence(n: np.ndarray, length: np.ndarray, mask: np.ndarray, deviation: np.ndarray, t) -> dict:
    """Tangent or object space, from the texels that decode to roughly unit vectors.

    A tangent-space map describes a surface seen from outside: its normals point out of the
    surface (z > 0; steep bevels reach the horizon, z ~ 0, but not far below it) and their mean
    is along +Z (slopes average out). An object-space map has the object's directions: a closed
    object points a large share of its texels down (z < -object_space_depth), and a one-sided
    object facing elsewhere has a mean normal leaning far from +Z. Texels far from unit length
    (black or white backgrounds, fill colours) say nothing about either and are left out.
    """
    plausible = mask & (deviation <= PLAUSIBLE_LENGTH)
    if np.count_nonzero(plausible) < 64:
        plausible = mask
    count = int(np.count_nonzero(plausible))
    unit_z = n[..., 2] / length
    into = (unit_z < -t.object_space_depth) & plausible
    mean = [float(np.sum((n[..., k] / length)[plausible])) / count for k in range(3)]
    horizontal = math.sqrt(mean[0] * mean[0] + mean[1] * mean[1])
    lean = float(fpmath.degrees(fpmath.atan2(np.array([horizontal]), np.array([mean[2]])))[0])
    into_degrees = 90.0 + float(fpmath.degrees(fpmath.asin(np.array([min(1.0, t.object_space_depth)])))[0])
    return {
        "into": into,
        "into_degrees": into_degrees,
        "into_surface_fraction": round(float(np.count_nonzero(into)) / count, 6),
        "mean_normal_z": round(mean[2], 4),
        "mean_tilt_degrees": round(lean, 3),
        "plausible_fraction": round(count / max(1, int(np.count_nonzero(mask))), 6),
    }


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
            "NORMALMAP_GREEN_FLIPPED", f"green channel is {found} but {declared} is required: {evidence}; flip green (g -> 1 - g)"
        )
    else:
        out.add("NORMALMAP_GREEN_CONVENTION", f"green channel is {found}, as required: {evidence}")


def _check_mips(out: _Collector, image: MapImage, signed: bool, two_channel: bool, decoding: str, tol: float, t) -> list[dict]:
    """Stored mip levels: unit length, agreement with the renormalized box filter of the level above."""

    def normals(level):
        n = decode(image.levels[level], signed=signed, two_channel=two_channel)
        if decoding == "z_zero":
            n[..., 2] = image.levels[level][..., 2]
        return np.where(np.isfinite(n), n, 0.0)

    reports = []
    previous = normals(0)
    mean_lengths = [float(np.mean(_lengths(previous)))]
    not_normalized, shortened = [], True
    for level in range(1, len(image.levels)):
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
        median_angle = float(np.median(angle)) if angle.size else 0.0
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
