"""``tangentbake convert``: the click command (thin: parse, build ConvertOptions, call, print).

Registered in cli.py with one line; numpy, OpenImageIO and the mesh stages are imported inside
the command only, so ``tangentbake --help`` does not pay for them.
"""

from __future__ import annotations

import json
import sys

import click

from ..errors import TangentbakeError
from ..options import METHODS
from .options import CHANNELS, DEPTHS, FROM_GREEN, GREEN, NEIGHBOURS, SPACES, UNWRAP, ConvertOptions

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
_DEFAULTS = ConvertOptions()


@click.command(context_settings=CONTEXT)
@click.argument("input", type=click.Path(dir_okay=False, path_type=str))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=str),
    help="Output map: .png (8/16-bit), .exr (float) or .tif.",
)
@click.option(
    "--green",
    type=click.Choice(GREEN),
    default=None,
    help="Green convention of the output: opengl (+Y up, glTF) or directx (Y down). Default: the input's.",
)
@click.option(
    "--from-green",
    type=click.Choice(FROM_GREEN),
    default=None,
    help="Green convention of the input; auto detects it (and refuses when it cannot tell). "
    "Default: auto when --green is given, else opengl.",
)
@click.option("--renormalize", is_flag=True, help="Scale every texel to unit length.")
@click.option("--linearize", is_flag=True, help="Undo an sRGB encoding saved into a linear map (then renormalize).")
@click.option("--delinearize", is_flag=True, help="Undo an sRGB decoding applied to a linear map (then renormalize).")
@click.option(
    "--channels",
    type=click.Choice(CHANNELS),
    default=None,
    help="Output channels: rgb, or rg (two-channel, Z dropped). Default: the input's (RGBA keeps alpha).",
)
@click.option("--depth", type=click.Choice(DEPTHS), default=None, help="Output bit depth: 8, 16 or float. Default: the input's.")
@click.option(
    "--mesh",
    type=click.Path(dir_okay=False, path_type=str),
    default=None,
    help="Mesh the map is laid out on (any format bake reads); needed by --from/--to object, --from-tangents and --dilate.",
)
@click.option(
    "--from",
    "from_space",
    type=click.Choice(SPACES),
    default=_DEFAULTS.from_space,
    show_default=True,
    help="Space of the input map.",
)
@click.option(
    "--to", "to_space", type=click.Choice(SPACES), default=_DEFAULTS.to_space, show_default=True, help="Space of the output map."
)
@click.option(
    "--from-tangents",
    metavar="METHOD|MESH",
    default=None,
    help=f"Tangents the input was made for, when not the mesh's: a method ({', '.join(METHODS)}) or a mesh "
    "file with the same triangles and UVs that carries them.",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default=None,
    help="Bake the mesh's tangents with this method (default: the file's TANGENT, or exact where it has none).",
)
@click.option(
    "--unwrap",
    type=click.Choice(UNWRAP),
    default=_DEFAULTS.unwrap,
    show_default=True,
    help="A mesh without UVs: never (an error) or auto (xatlas, as bake does).",
)
@click.option(
    "--dilate",
    type=click.IntRange(0, None),
    default=_DEFAULTS.dilate,
    show_default=True,
    help="Fill this many texels beyond the UV islands' borders.",
)
@click.option(
    "--dilate-neighbours",
    type=click.Choice([str(n) for n in NEIGHBOURS]),
    default=str(_DEFAULTS.dilate_neighbours),
    show_default=True,
    help="Neighbours a dilated texel averages: 4 or 8.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("-q", "--quiet", is_flag=True, help="No summary on stderr.")
def convert(
    input,
    output,
    green,
    from_green,
    renormalize,
    linearize,
    delinearize,
    channels,
    depth,
    mesh,
    from_space,
    to_space,
    from_tangents,
    method,
    unwrap,
    dilate,
    dilate_neighbours,
    as_json,
    quiet,
):
    """Convert the normal map INPUT: green convention, sRGB damage, channels, bit depth, and with
    --mesh between tangent and object space or between two tangent bases.

    Nothing is written unless the whole conversion succeeds. Texels no UV triangle covers keep
    their vector (use --dilate to fill them from the islands).

    \b
    Example:
      tangentbake convert bricks_dx.png -o bricks.png --green opengl
      tangentbake convert wall.png -o wall_fixed.png --linearize
      tangentbake convert body_os.png -o body_ts.png --mesh body.glb --from object --dilate 8
      tangentbake convert spot_n.png -o spot_mikk.png --mesh spot.obj --from-tangents seed --method mikktspace
    """
    from .run import convert_map

    try:
        options = ConvertOptions(
            green=green,
            from_green=from_green,
            renormalize=renormalize,
            linearize=linearize,
            delinearize=delinearize,
            channels=channels,
            depth=depth,
            mesh=mesh,
            from_space=from_space,
            to_space=to_space,
            from_tangents=from_tangents,
            method=method,
            unwrap=unwrap,
            dilate=dilate,
            dilate_neighbours=int(dilate_neighbours),
        )
        summary = convert_map(input, output, options)
    except TangentbakeError as error:
        from ..cli import one_line

        click.echo(f"tangentbake: error: {one_line(error)}", err=True)
        sys.exit(error.exit_code)
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    if not quiet:
        t = summary["texels"]
        done = "; ".join(summary["operations"]) or "no change"
        line = f"{summary['output']}: {done}"
        if summary["mesh"] is not None:
            line += f"; {t['covered']} texels converted, {t['dilated']} dilated, {t['kept']} kept" + (
                f", {t['singular']} without a usable frame" if t["singular"] else ""
            )
            tiled = summary["raster"]["tiled_triangles"]
            if tiled:
                line += f"; {tiled} triangles larger than one UV tile left out"
        click.echo(f"{line}; {summary['timings']['total']:.3f} s", err=True)
