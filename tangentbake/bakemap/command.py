"""``tangentbake bake-map``: the click command (thin: parse, build BakeMapOptions, call, print).

Registered in cli.py with one line; numpy and the mesh stages are imported inside the command
only, so ``tangentbake --help`` does not pay for them.
"""

from __future__ import annotations

import click

from .. import cli_options as cli
from ..report.output import summary_format_option
from .options import MAX_PIXELS, BakeMapOptions, parse_size

_DEFAULTS = BakeMapOptions()


@click.command("bake-map", context_settings=cli.CONTEXT)
@click.argument("low", type=click.Path(dir_okay=False, path_type=str))
@click.option(
    "--high", required=True, type=click.Path(dir_okay=False, path_type=str), help="The high-poly mesh whose normals are baked."
)
@cli.output_option("Output map: .png (8/16-bit), .exr (float) or .tif.")
@cli.map_options()
@cli.file_option("--cage", "A mesh with LOW's triangles and UVs; rays start at its points and run through LOW's.")
@cli.method_option(
    "The tangents the map is baked in (written by --mesh-out) [default: LOW's own TANGENT, else mikktspace, bake's default]."
)
@cli.unwrap_option(
    "LOW without UVs: auto unwraps it with xatlas (needs --mesh-out), always re-unwraps, never makes it an error.",
    value=_DEFAULTS.unwrap,
)
@click.option(
    "--crease", type=click.FloatRange(0, 180), default=None, help="LOW's computed normals: hard edges above this angle."
)
@click.option("--max-pixels", type=click.IntRange(1, None), default=MAX_PIXELS, show_default=True, help="The largest map baked.")
@click.option(
    "--mesh-out",
    type=click.Path(dir_okay=False, path_type=str),
    default=None,
    help="Also write LOW (.glb or .gltf) with the tangents the map was baked in and the map as its normalTexture.",
)
@cli.json_option("Print the summary as JSON on stdout: --output-format json.")
@summary_format_option("tangentbake/schemas/bake-map-summary.json")
@cli.quiet_option()
def bake_map(
    low,
    high,
    output,
    size,
    distance,
    samples,
    space,
    green,
    depth,
    dilate,
    cage,
    method,
    unwrap,
    crease,
    max_pixels,
    mesh_out,
    as_json,
    output_format,
    quiet,
):
    """Bake the normal map of HIGH onto LOW's UVs, in exactly the tangents LOW is written with.

    Every texel LOW's UV triangles cover casts a ray from LOW's surface to HIGH; HIGH's normal
    there is written in LOW's tangent frame as a MikkTSpace renderer rebuilds it per pixel. With
    --mesh-out the map and the tangents it needs are written together. Nothing is written unless
    the whole bake succeeds.

    \b
    Example:
      tangentbake bake-map low.obj --high high.ply -o normal.png --size 2048
      tangentbake bake-map low.glb --high scan.ply -o low_n.png --method mikktspace --mesh-out low_baked.glb
    """
    from ..report.output import emit_summary
    from .run import bake_map as run

    width, height = parse_size(size)
    options = BakeMapOptions(
        size=(width, height),
        distance=distance,
        cage=cage,
        method=method,
        samples=int(samples),
        space=space,
        green=green,
        depth=depth,
        dilate=dilate,
        unwrap=unwrap,
        crease=crease,
        max_pixels=max_pixels,
        mesh_out=mesh_out,
    )
    with cli.output_folders(output, mesh_out):
        summary = run(low, high, output, options)
    emit_summary(summary, output_format, as_json, quiet, _summary_lines)
    for item in summary["carried"]:  # even with -q: the mesh is not what the validator accepts
        click.echo(
            f"tangentbake: carried {item['severity']}: {summary['mesh_out']}: {item['code']} at {item['pointer']}: {item['message']}",
            err=True,
        )


def _summary_lines(summary: dict):
    t = summary["texels"]
    width, height = summary["size"]
    tangents = summary["tangents"] if isinstance(summary["tangents"], str) else ", ".join(summary["tangents"])
    yield (
        f"{summary['output']}: {width}x{height} {summary['space']}-space map of {summary['high_triangles']} triangles, "
        f"{t['covered']} texels covered, {t['missed']} found no HIGH surface, {t['dilated']} dilated; "
        f"{summary['timings']['total']:.3f} s"
    )
    if summary["mesh_out"]:
        yield f"{summary['mesh_out']}: LOW with {tangents} tangents and the map as its normalTexture"
    elif summary["space"] == "tangent":
        yield (
            f"the map is in LOW's {tangents} tangents: render it with those (bake --method {tangents})"
            if tangents != "file"
            else ("the map is in the tangents LOW's file stores")
        )
    for warning in summary["warnings"]:
        yield f"tangentbake: warning: {warning}"
