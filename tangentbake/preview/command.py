"""``tangentbake preview``: the click command (thin: parse, build PreviewOptions, call, print)."""

from __future__ import annotations

import json
import sys

import click

from ..errors import TangentbakeError
from ..options import METHODS, default
from .options import CULL_MODES, ENCODINGS, GREEN, MODES, TANGENT_SOURCES, PreviewOptions

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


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


def _default_text(name: str) -> str:
    value = default(PreviewOptions, name)
    return ",".join(f"{v:g}" for v in value)


@click.command(context_settings=CONTEXT)
@click.argument("input", type=click.Path(dir_okay=False, path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=str), help="Output PNG.")
@click.option(
    "--normal-map",
    type=click.Path(dir_okay=False, path_type=str),
    help="Normal map image replacing every material's normalTexture.",
)
@click.option(
    "--green",
    type=click.Choice(GREEN),
    default=default(PreviewOptions, "green"),
    show_default=True,
    help="Normal-map green channel convention (glTF is opengl, +Y up).",
)
@click.option(
    "--size",
    default="x".join(map(str, default(PreviewOptions, "size"))),
    show_default=True,
    help="Image size: N (square) or WxH.",
)
@click.option(
    "--fov", type=float, default=default(PreviewOptions, "fov"), show_default=True, help="Vertical field of view, degrees."
)
@click.option("--view", default=_default_text("view"), show_default=True, help="Direction from the model's centre to the eye.")
@click.option("--light", default=_default_text("light"), show_default=True, help="Direction towards the light.")
@click.option("--ka", type=float, default=default(PreviewOptions, "ka"), show_default=True, help="Ambient weight.")
@click.option("--kd", type=float, default=default(PreviewOptions, "kd"), show_default=True, help="Diffuse (Lambert) weight.")
@click.option("--ks", type=float, default=default(PreviewOptions, "ks"), show_default=True, help="Specular (Blinn-Phong) weight.")
@click.option(
    "--shininess", type=float, default=default(PreviewOptions, "shininess"), show_default=True, help="Blinn-Phong exponent."
)
@click.option(
    "--mode",
    type=click.Choice(MODES),
    default=default(PreviewOptions, "mode"),
    show_default=True,
    help="Shaded, or a debug view.",
)
@click.option(
    "--cull", type=click.Choice(CULL_MODES), default=default(PreviewOptions, "cull"), show_default=True, help="Back-face culling."
)
@click.option(
    "--encode",
    type=click.Choice(ENCODINGS),
    default=default(PreviewOptions, "encode"),
    show_default=True,
    help="8-bit encoding of the shaded image: the sRGB curve or none.",
)
@click.option("--exr", is_flag=True, help="Also write the linear float image as OUT.exr.")
@click.option("--shadows", is_flag=True, help="Cast shadows from the light (one shadow map).")
@click.option(
    "--shadow-size",
    type=int,
    default=default(PreviewOptions, "shadow_size"),
    show_default=True,
    help="Shadow map width and height, pixels.",
)
@click.option(
    "--tangents",
    type=click.Choice(TANGENT_SOURCES),
    default=default(PreviewOptions, "tangents"),
    show_default=True,
    help="file: the file's TANGENT (baked where missing); bake: always bake with --method.",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default=default(PreviewOptions, "method"),
    show_default=True,
    help="Tangent method used when baking.",
)
@click.option("--verify", is_flag=True, help="Compare with reference tangents; exit 1 above --tolerance.")
@click.option(
    "--tolerance",
    type=float,
    default=default(PreviewOptions, "tolerance"),
    show_default=True,
    help="--verify fails when the 99th-percentile shading-normal angle exceeds this (degrees).",
)
@click.option(
    "--lose-device",
    "lose_device",
    metavar="at:N|every:K|random:P:SEED",
    help="Inject device losses at fallible call N, every K calls, or with probability P.",
)
@click.option(
    "--max-losses",
    type=int,
    default=default(PreviewOptions, "max_losses"),
    show_default=True,
    help="Give up after this many device losses without a completed frame.",
)
@click.option(
    "--tile", type=int, default=default(PreviewOptions, "tile"), show_default=True, help="Screen tile of one draw call, pixels."
)
@click.option(
    "--json", "as_json", is_flag=True, help="Print the summary (device losses, recoveries, draw calls, timings) as JSON."
)
@click.option("-q", "--quiet", is_flag=True, help="No summary on stderr.")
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
    baked. --verify renders again with reference tangents (MikkTSpace when available), writes
    OUT-heat.png and exits 1 when they disagree by more than --tolerance degrees.

    \b
    Example:
      tangentbake preview model.glb -o model.png
      tangentbake preview model.glb -o model.png --verify --json
      tangentbake preview model.obj --normal-map bumps.png --mode tangents --size 1024x768 -o t.png
      tangentbake preview model.glb -o model.png --lose-device every:7
    """
    from . import render_preview

    try:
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
        summary = render_preview(input, output, options, normal_map=normal_map, lose_device=lose_device, verify=verify)
    except TangentbakeError as error:
        click.echo(f"tangentbake: error: {error}", err=True)
        sys.exit(error.exit_code)
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    if not quiet:
        d = summary["device"]
        click.echo(
            f"{summary['output']}: {summary['triangles']} triangles in {summary['draw_items']} draw item(s), "
            f"{d['draw_calls']} draw calls, {len(d['losses'])} device loss(es), {d['recoveries']} recoveries; "
            f"{summary['timings']['total']:.3f} s",
            err=True,
        )
        if "verify" in summary:
            v = summary["verify"]
            verdict = "passed" if v["passed"] else "FAILED"
            click.echo(
                f"verify {verdict}: shading-normal angle vs {v['reference_method']} tangents mean {v['mean']:.3f}°, "
                f"p99 {v['p99']:.3f}°, max {v['max']:.3f}° (tolerance {v['tolerance']:g}°); heat map {v['heat_map']}",
                err=True,
            )
    if "verify" in summary and not summary["verify"]["passed"]:
        sys.exit(1)
