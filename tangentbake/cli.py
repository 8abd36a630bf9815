"""The command line: a thin click group over the pipeline.

Each command builds its options, calls the library, prints. Library errors become one line on
stderr and their exit code (2 for input and usage errors); JSON goes to stdout, progress and
summaries to stderr.
"""

from __future__ import annotations

import json
import sys

import click

from . import __version__
from .errors import TangentbakeError
from .options import METHODS, UNWRAP_MODES, WEIGHTS, BakeOptions, IngestOptions, TangentOptions, default

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


def _fail(error: TangentbakeError):
    click.echo(f"tangentbake: error: {error}", err=True)
    sys.exit(error.exit_code)


@click.group(context_settings=CONTEXT)
@click.version_option(__version__, "--version", prog_name="tangentbake")
def main():
    """Bake tangent frames into meshes (MikkTSpace/glTF conventions), validate them, preview them.

    \b
    Example:
      tangentbake bake model.obj -o model.glb
    """


@main.command(context_settings=CONTEXT)
@click.argument("input", type=click.Path(dir_okay=False, path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False, path_type=str),
              help="Output file: .glb, or .gltf (writes a .bin beside it).")
@click.option("--method", type=click.Choice(METHODS), default=default(TangentOptions, "method"), show_default=True,
              help="Tangent method: exact edge/UV-determinant, or the original tutorial's seed variant.")
@click.option("--weight", type=click.Choice(WEIGHTS), default=default(TangentOptions, "weight"), show_default=True,
              help="Per-vertex accumulation weight of each incident triangle.")
@click.option("--crease", type=click.FloatRange(0, 180), default=default(IngestOptions, "crease"), show_default=True,
              help="When normals are computed: faces meeting at more than this angle (degrees) keep hard edges.")
@click.option("--unwrap", type=click.Choice(UNWRAP_MODES), default=default(IngestOptions, "unwrap"), show_default=True,
              help="UV unwrapping with xatlas: auto (only primitives without UVs), always, never.")
@click.option("--overwrite", is_flag=True, default=default(BakeOptions, "overwrite"),
              help="Replace TANGENT data already in the input (kept by default).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("-q", "--quiet", is_flag=True, help="No summary on stderr.")
def bake(input, output, method, weight, crease, unwrap, overwrite, as_json, quiet):
    """Bake tangents into INPUT and write a glTF 2.0 file with TANGENT.

    INPUT is any mesh: glTF/GLB (everything else in the asset is kept), OBJ, PLY, STL, OFF, or
    a format pymeshlab reads (COLLADA, 3DS, X3D/VRML, ...). Missing normals are computed,
    missing UVs unwrapped.

    \b
    Example:
      tangentbake bake fixtures/Spot/spot_triangulated.obj -o spot.glb
      tangentbake bake scene.gltf -o baked/scene.gltf --overwrite --json
    """
    from .pipeline import bake_file

    try:
        options = BakeOptions(
            ingest=IngestOptions(crease=crease, unwrap=unwrap),
            tangents=TangentOptions(method=method, weight=weight),
            overwrite=overwrite,
        )
        summary = bake_file(input, output, options)
    except TangentbakeError as error:
        _fail(error)
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    if not quiet:
        t = summary["totals"]
        click.echo(
            f"{summary['output']}: {t['baked_primitives']} primitive(s) baked, {t['kept_primitives']} kept; "
            f"{t['vertices_in']} -> {t['vertices_out']} vertices ({t['split_vertices']} split), "
            f"{t['degenerate_triangles']} degenerate triangles, {t['fallback_frames']} fallback frames, "
            f"{t['repaired_normals']} repaired normals, {t['unwrapped_primitives']} unwrapped; "
            f"{summary['timings']['total']:.3f} s",
            err=True,
        )
        for report in summary["primitives"]:
            if report["status"] == "kept":
                click.echo(f"  kept existing TANGENT: {report['name']} (use --overwrite to replace)", err=True)


if __name__ == "__main__":  # pragma: no cover
    main()
