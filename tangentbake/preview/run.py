"""Preview stage: render a mesh with normal-mapped shading on an emulated D3D9-style device.

``render_preview(input, output, options)`` is the one entry point the CLI calls: load → draw
list → render (surviving injected device losses) → optional --verify against reference tangents
→ encode → write every output atomically. Only this function and images.py touch files.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .. import arrays, fpmath
from ..errors import InputError, OutputError
from .device import FaultSchedule
from .options import reference_method
from .scene import TEXTURE_DTYPE, PreviewOptions, build_scene

__all__ = [
    "render_preview",
    "PreviewOptions",
    "probe_normal_map",
    "frame_probe_map",
    "verify_frames",
    "verify_render",
    "heat_map",
    "heat_legend",
    "with_legend",
]


def probe_normal_map(size: int = 256) -> np.ndarray:
    """The map --verify uses where a material has none: a flat map would hide every tangent
    error (n = N whatever T and B are), so this one tilts every texel in both x and y
    (a constant tilt, so no texel is blind to T or B, plus a gentle ripple).
    Returns (size, size, 3) float64 in [0, 1], unquantized."""
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, u)
    # fpmath and arrays rather than np.sin/np.cos/np.linalg.norm: the map reaches the --verify
    # numbers, which must not depend on the processor's vector kernels.
    t = np.stack(
        [0.35 + 0.15 * fpmath.sin(2 * math.pi * 4 * uu), 0.35 + 0.15 * fpmath.cos(2 * math.pi * 4 * vv), np.ones_like(uu)], axis=2
    )
    t /= arrays.norm(t)[..., None]
    return 0.5 * (t + 1.0)


def frame_probe_map(size: int = 4) -> np.ndarray:
    """The map --verify draws into materials without a normal map: every texel (1, 1, 0)/sqrt(2),
    in the tangent plane halfway between T and B, so the shading normal is normalize(T + B) and the
    angle between two renders' normals is the angle between their tangent frames (a rotation by
    theta about N gives theta, a flipped w 90 deg), the quantity validate compares per vertex.
    Returns (size, size, 3) float64 in [0, 1]."""
    t = np.array([math.sqrt(0.5), math.sqrt(0.5), 0.0])
    return np.ascontiguousarray(np.broadcast_to(0.5 * (t + 1.0), (size, size, 3)))


def verify_frames(test, reference, tolerance: float) -> dict:
    """Per-pixel angle (degrees) between two renders' shading normals, over pixels both cover."""
    covered = test.covered & reference.covered
    angle, image = _angles(test, reference, covered)
    stats = _angle_stats(angle)
    stats["coverage_mismatch"] = int(np.count_nonzero(test.covered != reference.covered))
    stats["tolerance"] = float(tolerance)
    stats["passed"] = bool(stats["p99"] <= tolerance)
    return stats, image, covered


def _angles(test, reference, covered):
    a, b = test.normal[covered], reference.normal[covered]
    angle = fpmath.degrees(fpmath.atan2(arrays.norm(arrays.cross(a, b)), arrays.dot(a, b)))
    image = np.zeros(test.covered.shape)
    image[covered] = angle
    return angle, image


def _angle_stats(angle: np.ndarray) -> dict:
    if len(angle) == 0:
        return {"pixels": 0, "mean": 0.0, "p99": 0.0, "max": 0.0}
    return {
        "pixels": int(len(angle)),
        "mean": float(angle.mean()),
        "p99": float(np.percentile(angle, 99)),
        "max": float(angle.max()),
    }


ID_SCALE = 1024  # item k + 1 written as base colour ((k + 1) % 1024 / 1024, (k + 1) // 1024 / 1024, 0): exact in float64


def _label_items(scene) -> None:
    """Each draw item's base colour becomes its index, so the verify renders (ambient 1, no diffuse,
    specular or shadows: colour = base exactly) say which primitive drew each pixel."""
    for k, item in enumerate(scene.items):
        code = k + 1
        item.material.base_image = None
        item.material.base_factor = ((code % ID_SCALE) / ID_SCALE, (code // ID_SCALE) / ID_SCALE, 0.0)


def _item_ids(frame) -> np.ndarray:
    codes = np.rint(frame.color[..., 0] * ID_SCALE) + ID_SCALE * np.rint(frame.color[..., 1] * ID_SCALE)
    return np.where(frame.covered, codes.astype(np.int64) - 1, -1)


def _judgements(scene, options: PreviewOptions) -> list[dict]:
    """How each primitive (draw items grouped by name, in draw order) is judged: ``normal_map``
    (its own map, or --normal-map), ``probe_map`` (no normal map, but TANGENT in the file or
    --tangents bake: its frames through frame_probe_map) or ``skipped`` (no normal map and no
    TANGENT: tangents this command would bake itself, which no material uses)."""
    groups: dict[str, dict] = {}
    for k, item in enumerate(scene.items):
        group = groups.setdefault(item.name, {"primitive": item.name, "items": []})
        group["items"].append(k)
        if item.material.normal_image != "fallback-normal":
            judged = "normal_map"
        elif item.file_tangents or options.tangents == "bake":
            judged = "probe_map"
        else:
            judged = "skipped"
        group["judged"] = judged if group.get("judged") in (None, judged) else "normal_map"
    return list(groups.values())


def verify_render(asset, options: PreviewOptions, override, lose_device, images: dict) -> tuple[dict, np.ndarray]:
    """--verify: the tangents under test against reference tangents, primitive by primitive, in two
    renders of their own (the main image is never touched). Returns (summary, heat map)."""
    from dataclasses import replace

    from ..validate.options import Thresholds
    from .render import render_scene

    limits = Thresholds()
    method = reference_method()
    probe = frame_probe_map()
    scenes = [
        build_scene(asset, options, normal_map=override, force_tangents=True, images=images, fallback_normal_map=probe),
        build_scene(
            asset,
            options,
            normal_map=override,
            tangent_source="bake",
            method=method,
            force_tangents=True,
            images=images,
            fallback_normal_map=probe,
        ),
    ]
    id_options = replace(options, mode="shaded", ka=1.0, kd=0.0, ks=0.0, shadows=False)
    frames = []
    for scene in scenes:
        _label_items(scene)
        frames.append(render_scene(scene, id_options, FaultSchedule.parse(lose_device), normals_target=True))
    test, reference = frames
    ids = _item_ids(test)
    both = test.covered & reference.covered & (ids == _item_ids(reference))
    _, image = _angles(test, reference, both)
    ratio = np.zeros(image.shape)
    judged_mask = np.zeros(image.shape, dtype=bool)
    primitives = []
    for group in _judgements(scenes[0], options):
        judged = group.pop("judged")
        mask = both & np.isin(ids, group.pop("items"))
        entry = {"primitive": group["primitive"], "judged": judged}
        if judged == "skipped":
            entry.update(passed=True, reason="no normal map and no TANGENT in the file")
            primitives.append(entry)
            continue
        angle = image[mask]
        entry.update(_angle_stats(angle))
        if judged == "normal_map":
            entry["rule"] = f"p99 <= {options.tolerance:g} deg"
            entry["passed"] = bool(entry["p99"] <= options.tolerance)
            ratio[mask] = angle / max(options.tolerance, 1e-6)
        else:
            over = float(np.count_nonzero(angle > limits.agreement_degrees)) / len(angle) if len(angle) else 0.0
            entry[f"over_{limits.agreement_degrees:g}_degrees"] = round(over, 6)
            entry["rule"] = f"at most {100 * limits.agreement_max_fraction:g}% of pixels over {limits.agreement_degrees:g} deg"
            entry["passed"] = bool(over <= limits.agreement_max_fraction)
            ratio[mask] = angle / limits.agreement_degrees
        judged_mask |= mask
        if not entry["passed"]:
            entry["hint"] = _hint(judged, method)
        primitives.append(entry)
    stats = _angle_stats(image[judged_mask])
    stats["coverage_mismatch"] = int(np.count_nonzero(test.covered != reference.covered))
    stats["tolerance"] = float(options.tolerance)
    stats["agreement_degrees"] = float(limits.agreement_degrees)
    stats["agreement_max_fraction"] = float(limits.agreement_max_fraction)
    stats["passed"] = all(entry["passed"] for entry in primitives)
    stats["reference_method"] = method
    stats["probe_map"] = any(entry["judged"] == "probe_map" for entry in primitives)
    stats["primitives"] = primitives
    judged_kinds = {entry["judged"] for entry in primitives}
    rows = [("MAP", options.tolerance)] if "normal_map" in judged_kinds or "probe_map" not in judged_kinds else []
    if "probe_map" in judged_kinds:
        rows.append(("PROBE", limits.agreement_degrees))
    stats["heat_map_scale"] = [{"label": label, "limit_degrees": float(limit)} for label, limit in rows]
    return stats, with_legend(heat_map(ratio, judged_mask, 1.0), rows)


def _hint(judged: str, method: str) -> str:
    rebake = f"re-bake with `tangentbake bake IN -o OUT --method {method} --replace-tangents`"
    if judged == "normal_map":
        return (
            f"the shading through its normal map differs from {method} tangents' by more than the tolerance: the map was "
            f"baked in other tangents than these; {rebake} (or bake the map in these tangents with `tangentbake bake-map`). "
            "validate judges tangent directions alone (TANGENT_METHOD_AGREES while at most 5% of vertices are off by more "
            "than 10 deg), not what this map makes of them, so it can pass a file this fails"
        )
    return (
        f"its tangent frames differ from {method}'s by validate's rule: validate reports TANGENT_METHOD_DISAGREES "
        f"(or TANGENT_SIGN_MISMATCH, for a flipped w) on it; {rebake}"
    )


def heat_map(angle: np.ndarray, covered: np.ndarray, tolerance: float) -> np.ndarray:
    """uint8 RGB: black background; covered pixels ramp blue (0°) → green (tolerance/2) → yellow
    (tolerance) → red (2× tolerance and above), so "over tolerance" reads as warm at a glance."""
    scale = 2.0 * max(tolerance, 1e-6)
    x = np.clip(angle / scale, 0.0, 1.0)
    stops = np.array([0.0, 0.25, 0.5, 1.0])
    colors = np.array([[0.0, 0.0, 0.6], [0.0, 0.8, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    rgb = np.stack([np.interp(x, stops, colors[:, c]) for c in range(3)], axis=-1)
    rgb[~covered] = 0.0
    return np.round(255.0 * rgb).astype(np.uint8)


# A 3x5 bitmap font (one string of 15 bits per glyph, rows top to bottom): the heat map's
# scale is drawn with it, so the PNG's bytes need no font library and are the same everywhere.
_GLYPHS = {
    "0": "111101101101111",
    "1": "010110010010111",
    "2": "111001111100111",
    "3": "111001111001111",
    "4": "101101111001001",
    "5": "111100111001111",
    "6": "111100111101111",
    "7": "111001001010010",
    "8": "111101111101111",
    "9": "111101111001111",
    ".": "000000000000010",
    "-": "000000111000000",
    "°": "111101111000000",
    " ": "000000000000000",
    "A": "010101111101101",
    "B": "110101110101110",
    "E": "111100110100111",
    "M": "101111111101101",
    "O": "111101101101111",
    "P": "110101110100100",
    "R": "110101110101101",
}
_FONT = {c: np.array([int(b) for b in bits], dtype=bool).reshape(5, 3) for c, bits in _GLYPHS.items()}


def _text_mask(text: str) -> np.ndarray:
    """(5, 4·len − 1) bool: ``text`` in the 3x5 font, one blank column between glyphs."""
    if not text:
        return np.zeros((5, 0), dtype=bool)
    columns = []
    for k, char in enumerate(text):
        if k:
            columns.append(np.zeros((5, 1), dtype=bool))
        columns.append(_FONT[char])
    return np.concatenate(columns, axis=1)


def _tick_label(value: float) -> str:
    text = f"{value:.3f}".rstrip("0").rstrip(".")
    return (text or "0") + "°"


def heat_legend(width: int, rows) -> np.ndarray:
    """uint8 RGB strip drawn under the heat map: the colour ramp of heat_map from 0 to twice the
    limit, ticks at 0, ½, 1, 1½ and 2 limits, and under them one row of labels in degrees per
    rule in ``rows`` ((name, limit in degrees): MAP for --tolerance, PROBE for the probe rule).
    Labels that would touch a neighbour are left out (the half steps first). Integer drawing
    with a built-in font: the same bytes on every machine. Scale: 1 for widths under 256, else
    width // 256."""
    s = max(1, width // 256)
    margin = 2 * s
    name_width = max((4 * len(name) - 1) * s + 2 * s for name, _ in rows) if rows else 0
    left, right = margin + name_width + 2 * s, width - margin - 1
    bar_top, bar_height, tick, gap, glyph = 2 * s, 6 * s, 2 * s, 1 * s, 5 * s
    row_height = glyph + 2 * s
    height = bar_top + bar_height + tick + gap + row_height * max(1, len(rows)) + s
    strip = np.zeros((height, width, 3), dtype=np.uint8)
    if right - left < 8:  # too narrow for a scale: a black strip keeps the layout
        return strip
    columns = np.arange(left, right + 1)
    x = (columns - left) / float(right - left)
    ramp = heat_map(2.0 * x[None, :], np.ones((1, len(columns)), dtype=bool), 1.0)
    strip[bar_top : bar_top + bar_height, left : right + 1] = ramp
    fractions = (0.0, 0.5, 1.0, 0.25, 0.75)  # whole limits first: they keep their labels
    ticks = [left + int(round(f * (right - left))) for f in fractions]
    white = np.array([255, 255, 255], dtype=np.uint8)
    for t in ticks:
        strip[bar_top + bar_height : bar_top + bar_height + tick, max(t - (s - 1) // 2, 0) : t + s // 2 + 1] = white
    for r, (name, limit) in enumerate(rows):
        top = bar_top + bar_height + tick + gap + r * row_height
        _blit(strip, _text_mask(name), top, margin, s, white)
        taken = []
        for fraction, t in zip(fractions, ticks):
            mask = _text_mask(_tick_label(2.0 * fraction * limit))
            w = mask.shape[1] * s
            start = min(max(t - w // 2, left - s), width - margin - w)
            if any(start < end + 2 * s and begin < start + w + 2 * s for begin, end in taken):
                continue
            taken.append((start, start + w))
            _blit(strip, mask, top, start, s, white)
    return strip


def _blit(image: np.ndarray, mask: np.ndarray, top: int, left: int, s: int, colour: np.ndarray) -> None:
    big = np.repeat(np.repeat(mask, s, axis=0), s, axis=1)
    h, w = big.shape
    h, w = min(h, image.shape[0] - top), min(w, image.shape[1] - left)
    if h > 0 and w > 0 and left >= 0:
        region = image[top : top + h, left : left + w]
        region[big[:h, :w]] = colour


def with_legend(heat: np.ndarray, rows) -> np.ndarray:
    """The heat map with heat_legend's strip below it (rows: see heat_legend)."""
    return np.concatenate([heat, heat_legend(heat.shape[1], rows)], axis=0)


def _outputs(output: Path, options: PreviewOptions, verify: bool) -> dict:
    if output.suffix.lower() != ".png":
        raise OutputError(f"{output}: the output must be a .png file")
    if not output.parent.is_dir():
        raise OutputError(f"{output}: cannot write: folder '{output.parent}' does not exist")
    paths = {"png": output}
    if options.exr:
        paths["exr"] = output.with_suffix(".exr")
    if verify:
        paths["heat"] = output.with_name(output.stem + "-heat.png")
    return paths


def render_preview(
    input_path,
    output_path,
    options: PreviewOptions = PreviewOptions(),
    normal_map=None,
    lose_device: str | None = None,
    verify: bool = False,
) -> dict:
    """Render ``input_path`` to ``output_path`` (PNG); returns the summary (JSON-ready).

    normal_map: path of an image that replaces every material's normal texture.
    lose_device: a fault schedule (``at:N``, ``every:K``, ``random:P:SEED``).
    verify: also render with reference tangents and compare shading normals.
    """
    from .. import ingest
    from ..io.images import AtomicOutputs
    from . import images as io
    from .render import render_scene

    timings = {}
    started = time.perf_counter()
    faults = FaultSchedule.parse(lose_device)  # options first: a bad flag costs no work
    paths = _outputs(Path(output_path), options, verify)
    asset = ingest.load(input_path)
    override = None
    if normal_map is not None:
        if not Path(normal_map).is_file():
            raise InputError(normal_map, "file not found")
        override = io.read_image(normal_map, dtype=TEXTURE_DTYPE)
        if override.shape[2] < 3:
            raise InputError(normal_map, f"normal map has {override.shape[2]} channel(s); it needs 3 (RGB) or 4")
        override = np.ascontiguousarray(override[:, :, :3])
    timings["load"] = time.perf_counter() - started

    mark = time.perf_counter()
    images: dict = {}
    # The main image is the same render with or without --verify: no probe map, no forced tangents.
    scene = build_scene(asset, options, normal_map=override, images=images)
    timings["scene"] = time.perf_counter() - mark

    mark = time.perf_counter()
    frame = render_scene(scene, options, faults)
    timings["render"] = time.perf_counter() - mark

    summary = {
        "input": str(input_path),
        "output": str(paths["png"]),
        "mode": options.mode,
        "size": list(options.size),
        "draw_items": len(scene.items),
        "triangles": scene.triangles,
        "coverage": float(frame.covered.mean()),
        "lose_device": str(faults),
        "device": frame.stats,
    }
    outputs = AtomicOutputs()
    debug_view = options.mode != "shaded"
    # Debug views are data (0.5 + 0.5·v, uv, w), written without the sRGB curve so a pixel's
    # value can be read back as the vector it shows.
    outputs.add(paths["png"], io.encode_8bit(frame.color, srgb=options.encode == "srgb" and not debug_view))
    if "exr" in paths:
        outputs.add(paths["exr"], frame.color)
    if verify:
        mark = time.perf_counter()
        stats, heat = verify_render(asset, options, override, lose_device, images)
        stats["heat_map"] = str(paths["heat"])
        summary["verify"] = stats
        outputs.add(paths["heat"], heat)
        timings["verify"] = time.perf_counter() - mark
    mark = time.perf_counter()
    summary["files"] = outputs.commit()
    timings["write"] = time.perf_counter() - mark
    timings["total"] = time.perf_counter() - started
    summary["timings"] = {k: round(v, 6) for k, v in timings.items()}
    return summary
