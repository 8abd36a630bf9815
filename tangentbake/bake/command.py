"""The `bake` command: options in, the bake stage (run.py) called, the summary printed."""

from __future__ import annotations

import click

from ..cli_options import (
    CONTEXT,
    as_given,
    bake_options,
    json_option,
    output_folders,
    output_option,
    quiet_option,
)
from ..errors import one_line
from ..report.output import summary_format_option
from .options import build_bake_options


@click.command(context_settings=CONTEXT)
@click.argument("input", type=click.Path(dir_okay=False, path_type=str))
@output_option("Output file: .glb, or .gltf (writes a .bin beside it).")
@bake_options
@click.option(
    "--strict",
    is_flag=True,
    help="Exit 2 and write nothing when the output would carry a validator error the input already had "
    "(without it, each is named on stderr and in the summary as carried).",
)
@click.option(
    "--allow-missing",
    is_flag=True,
    help="Write the output without the images the input names that are missing (named as carried) instead of exit 2 naming them.",
)
@json_option("Print the summary as JSON on stdout: --output-format json.")
@summary_format_option("tangentbake/schemas/bake-summary.json")
@quiet_option("No summary on stderr (carried findings are still named).")
def bake(
    input,
    output,
    method,
    weight,
    crease,
    unwrap,
    overwrite,
    compress,
    morph_tangents,
    strict,
    allow_missing,
    as_json,
    output_format,
    quiet,
):
    """Bake tangents into INPUT and write a glTF 2.0 file with TANGENT.

    INPUT is any mesh: glTF/GLB (everything else in the asset is kept, Draco and meshopt
    included), FBX and USD (.usd/.usda/.usdc/.usdz: normals, UV sets, stored tangents,
    materials and nodes kept), OBJ, PLY, STL, OFF, or a format pymeshlab reads (COLLADA, 3DS,
    X3D/VRML, ...; what it drops is listed as lost). Missing normals are computed, missing UVs
    unwrapped.

    \b
    Example:
      tangentbake bake fixtures/Spot/spot_triangulated.obj -o spot.glb
      tangentbake bake scene.gltf -o baked/scene.gltf --replace-tangents --json
    """
    from ..io import progress
    from ..report.output import emit_summary
    from .run import bake_file

    options = build_bake_options(method, weight, crease, unwrap, overwrite, compress, morph_tangents, strict, allow_missing)
    progress.enable(quiet=quiet)  # a line on a terminal's stderr only
    with output_folders(output):
        summary = bake_file(input, output, options)
    summary["files"] = [as_given(path, output) for path in summary["files"]]  # as the command line named them
    emit_summary(summary, output_format, as_json, quiet, _bake_lines)
    for line in _carried_lines(summary):  # even with -q: the output is not what the validator accepts
        click.echo(line, err=True)


def _carried_lines(summary: dict):
    for item in summary.get("carried") or ():
        yield (
            f"tangentbake: carried {item['severity']}: {one_line(summary['output'])}: "
            f"{item['code']} at {one_line(item['pointer'])}: {one_line(item['message'])}"
        )


def _bake_lines(summary: dict):
    t = summary["totals"]
    yield (
        f"{summary['output']}: {t['baked_primitives']} primitive(s) baked, {t['kept_primitives']} kept; "
        f"{t['vertices_in']} -> {t['vertices_out']} vertices ({t['split_vertices']} split), "
        f"{t['degenerate_triangles']} degenerate triangles, {t['fallback_frames']} fallback frames, "
        f"{t['repaired_normals']} repaired normals, {t['unwrapped_primitives']} unwrapped; "
        f"{summary['timings']['total']:.3f} s"
    )
    for report in summary["primitives"]:
        if report["status"] == "kept":
            yield f"  kept existing TANGENT: {report['name']} (use --replace-tangents to replace)"
        elif report.get("rebaked"):
            yield f"  re-baked TANGENT: {one_line(report['name'])} ({one_line(report['rebaked'])})"
        for item in report.get("lost") or ():  # what the reader could not keep (docs/bake.md, Input)
            yield f"  lost: {one_line(report['name'])}: {one_line(item)}"
