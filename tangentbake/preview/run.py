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
from .scene import TEXTURE_DTYPE, PreviewOptions, build_scene, reference_method

__all__ = ["render_preview", "PreviewOptions", "probe_normal_map", "verify_frames", "heat_map"]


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


def verify_frames(test, reference, tolerance: float) -> dict:
    """Per-pixel angle (degrees) between two renders' shading normals, over pixels both cover."""
    covered = test.covered & reference.covered
    a, b = test.normal[covered], reference.normal[covered]
    angle = fpmath.degrees(fpmath.atan2(arrays.norm(arrays.cross(a, b)), arrays.dot(a, b)))
    image = np.zeros(test.covered.shape)
    image[covered] = angle
    if len(angle) == 0:
        stats = {"pixels": 0, "mean": 0.0, "p99": 0.0, "max": 0.0}
    else:
        stats = {
            "pixels": int(len(angle)),
            "mean": float(angle.mean()),
            "p99": float(np.percentile(angle, 99)),
            "max": float(angle.max()),
        }
    stats["coverage_mismatch"] = int(np.count_nonzero(test.covered != reference.covered))
    stats["tolerance"] = float(tolerance)
    stats["passed"] = bool(stats["p99"] <= tolerance)
    return stats, image, covered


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
    fallback = probe_normal_map() if verify else None
    scene = build_scene(asset, options, normal_map=override, force_tangents=verify, images=images, fallback_normal_map=fallback)
    timings["scene"] = time.perf_counter() - mark

    mark = time.perf_counter()
    frame = render_scene(scene, options, faults, normals_target=verify)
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
    outputs = io.AtomicOutputs()
    debug_view = options.mode != "shaded"
    # Debug views are data (0.5 + 0.5·v, uv, w), written without the sRGB curve so a pixel's
    # value can be read back as the vector it shows.
    outputs.add(paths["png"], io.encode_8bit(frame.color, srgb=options.encode == "srgb" and not debug_view))
    if "exr" in paths:
        outputs.add(paths["exr"], frame.color)
    if verify:
        mark = time.perf_counter()
        method = reference_method()
        reference_scene = build_scene(
            asset,
            options,
            normal_map=override,
            tangent_source="bake",
            method=method,
            force_tangents=True,
            images=images,
            fallback_normal_map=fallback,
        )
        reference = render_scene(reference_scene, options, FaultSchedule.parse(lose_device), normals_target=True)
        stats, angle, covered = verify_frames(frame, reference, options.tolerance)
        stats["reference_method"] = method
        stats["heat_map"] = str(paths["heat"])
        stats["probe_map"] = any(item.material.normal_image == "fallback-normal" for item in scene.items)
        summary["verify"] = stats
        outputs.add(paths["heat"], heat_map(angle, covered, options.tolerance))
        timings["verify"] = time.perf_counter() - mark
    mark = time.perf_counter()
    summary["files"] = outputs.commit()
    timings["write"] = time.perf_counter() - mark
    timings["total"] = time.perf_counter() - started
    summary["timings"] = {k: round(v, 6) for k, v in timings.items()}
    return summary
