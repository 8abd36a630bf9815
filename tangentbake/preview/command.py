"""``tangentbake preview``: the click command (thin: parse, build PreviewOptions, call, print)."""

from __future__ import annotations

import sys

import click

from ..bake.options import default
from ..cli_options import (
    CONTEXT,
    choice_option,
    file_option,
    green_option,
    json_option,
    method_option,
    output_folders,
    output_option,
    print_summary,
    quiet_option,
)
from .options import CULL_MODES, ENCODINGS, MODES, TANGENT_SOURCES, PreviewOptions


def _vector(text: str, name: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise click.BadParameter(f"expected three comma-separated numbers like 1,0.5,1, got {text!r}", param_hint=name)
    return values


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        values = tuple(int(part) for part in parts)
    except ValueError:
        values = ()
    if len(values) == 1:
        values = values * 2
    if len(values) != 2:
        raise click.BadParameter(f"expected N or WxH, got {text!r}", param_hint="--size")
    return values


def _number(name: str, kind: type, help: str):
    """A number option whose default is PreviewOptions' field of the same name."""
    field = name.lstrip("-").replace("-", "_")
    return click.option(name, type=kind, default=default(PreviewOptions, field), show_default=True, help=help)


def _default_text(name: str) -> str:
    value = default(PreviewOptions, name)
    return ",".join(f"{v:g}" for v in value)


@click.command(context_settings=CONTEXT)
@click.argument("input", type=click.Path(dir_okay=False, path_type=str))
@output_option("Output PNG.")
@file_option("--normal-map", "Normal map image replacing every material's normalTexture.")
@green_option(
    "--green",
    "Normal-map green channel convention: opengl (+Y up, glTF's) or directx (Y down); gl and dx are accepted too.",
    default=default(PreviewOptions, "green"),
)
@click.option(
    "--size",
    default="x".join(map(str, default(PreviewOptions, "size"))),
    show_default=True,
    help="Image size: N (square) or WxH.",
)
@_number("--fov", float, "Vertical field of view, degrees.")
@click.option("--view", default=_default_text("view"), show_default=True, help="Direction from the model's centre to the eye.")
@click.option("--light", default=_default_text("light"), show_default=True, help="Direction towards the light.")
@_number("--ka", float, "Ambient weight.")
@_number("--kd", float, "Diffuse (Lambert) weight.")
@_number("--ks", float, "Specular (Blinn-Phong) weight.")
@_number("--shininess", float, "Blinn-Phong exponent.")
@choice_option("--mode", MODES, default(PreviewOptions, "mode"), "Shaded, or a debug view.")
@choice_option("--cull", CULL_MODES, default(PreviewOptions, "cull"), "Back-face culling.")
@choice_option(
    "--encode", ENCODINGS, default(PreviewOptions, "encode"), "8-bit encoding of the shaded image: the sRGB curve or none."
)
@click.option("--exr", is_flag=True, help="Also write the linear float image as OUT.exr.")
@click.option("--shadows", is_flag=True, help="Cast shadows from the light (one shadow map).")
@_number("--shadow-size", int, "Shadow map width and height, pixels.")
@choice_option(
    "--tangents",
    TANGENT_SOURCES,
    default(PreviewOptions, "tangents"),
    "file: the file's TANGENT (baked where missing); bake: always bake with --method.",
)
@method_option("Tangent method used when baking.", default=default(PreviewOptions, "method"))
@click.option("--verify", is_flag=True, help="Compare with reference tangents; exit 1 above --tolerance.")
@_number(
    "--tolerance",
    float,
    "--verify fails a normal-mapped primitive whose 99th-percentile shading-normal angle exceeds this (degrees).",
)
@click.option(
    "--lose-device",
    "lose_device",
    metavar="at:N|every:K|random:P:SEED",
    help="Inject device losses at fallible call N, every K calls, or with probability P.",
)
@_number("--max-losses", int, "Give up after this many device losses without a completed frame.")
@_number("--tile", int, "Screen tile of one draw call, pixels.")
@json_option("Print the summary (device losses, recoveries, draw calls, timings) as JSON.")
@quiet_option()
def preview(
    input,
    output,
    normal_map,
    green,
    size,
    fov,
    view,
    light,
    ka,
    kd,
    ks,
    shininess,
    mode,
    cull,
    encode,
    exr,
    shadows,
    shadow_size,
    tangents,
    method,
    verify,
    tolerance,
    lose_device,
    max_losses,
    tile,
    as_json,
    quiet,
):
    """Render INPUT with normal-mapped shading to a PNG; --verify checks its tangents by rendering.

    INPUT is any mesh ingest reads; for glTF the default scene is drawn with its node transforms,
    each material's baseColor and normalTexture. Missing normals are computed, missing tangents
    baked. --verify renders again with the tangents under test and reference tangents (MikkTSpace
    when available), judges each primitive (through its normal map against --tolerance; without
    one, its tangent frames by validate's rule), writes OUT-heat.png and exits 1 when one fails;
    OUT.png is the same image as without --verify.

    \b
    Example:
      tangentbake preview model.glb -o model.png
      tangentbake preview model.glb -o model.png --verify --json
      tangentbake preview model.obj --normal-map bumps.png --mode tangents --size 1024x768 -o t.png
      tangentbake preview model.glb -o model.png --lose-device at:5,30
    """
    from . import render_preview

    options = PreviewOptions(
        size=_size(size),
        fov=fov,
        view=_vector(view, "--view"),
        light=_vector(light, "--light"),
        ka=ka,
        kd=kd,
        ks=ks,
        shininess=shininess,
        mode=mode,
        cull=cull,
        encode=encode,
        exr=exr,
        shadows=shadows,
        shadow_size=shadow_size,
        tile=tile,
        green=green,
        tangents=tangents,
        method=method,
        tolerance=tolerance,
        max_losses=max_losses,
    )
    from ..io import progress

    progress.enable(quiet=quiet)  # a line on a terminal's stderr only
    with output_folders(output):
        summary = render_preview(input, output, options, normal_map=normal_map, lose_device=lose_device, verify=verify)
    print_summary(summary, as_json, quiet, _summary_lines)
    if "verify" in summary and not summary["verify"]["passed"]:
        sys.exit(1)


def _summary_lines(summary: dict):
    d = summary["device"]
    yield (
        f"{summary['output']}: {summary['triangles']} triangles in {summary['draw_items']} draw item(s), "
        f"{d['draw_calls']} draw calls, {len(d['losses'])} device loss(es), {d['recoveries']} recoveries; "
        f"{summary['timings']['total']:.3f} s"
    )
    if "verify" in summary:
        v = summary["verify"]
        verdict = "passed" if v["passed"] else "FAILED"
        yield (
            f"verify {verdict}: vs {v['reference_method']} tangents, primitive by primitive; over the {v['pixels']} judged "
            f"pixels mean {v['mean']:.3f}°, p99 {v['p99']:.3f}°, max {v['max']:.3f}°; heat map {v['heat_map']}"
        )
        for entry in v.get("primitives", ()):
            yield "  " + _judgement_line(entry, v)


def _judgement_line(entry: dict, v: dict) -> str:
    """One primitive's judgement: how it was verified, its numbers against its rule, the verdict and a hint."""
    name = entry["primitive"]
    if entry["judged"] == "skipped":
        return f"{name}: no normal map, skipped ({entry['reason']}: nothing a renderer uses)"
    verdict = "passed" if entry["passed"] else "FAILED"
    if entry["judged"] == "normal_map":
        text = (
            f"{name}: normal-mapped, verified through its map: shading-normal angle p99 {entry['p99']:.3f}° "
            f"(tolerance {v['tolerance']:g}°), mean {entry['mean']:.3f}°, max {entry['max']:.3f}° on {entry['pixels']} pixels: {verdict}"
        )
    else:
        over = entry[f"over_{v['agreement_degrees']:g}_degrees"]
        text = (
            f"{name}: no normal map, verified with the probe map: tangent-frame angle over {v['agreement_degrees']:g}° "
            f"on {100 * over:.3g}% of {entry['pixels']} pixels (validate's TANGENT_METHOD_AGREES rule: at most "
            f"{100 * v['agreement_max_fraction']:g}%), mean {entry['mean']:.3f}°, p99 {entry['p99']:.3f}°: {verdict}"
        )
    if entry["pixels"] == 0:
        text += " (not visible in this view)"
    if "hint" in entry:
        text += f"; {entry['hint']}"
    return text
