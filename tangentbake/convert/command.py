"""``tangentbake convert``: the click command (thin: parse, build ConvertOptions, call, print).

Registered in cli.py with one line; numpy, OpenImageIO and the mesh stages are imported inside
the command only, so ``tangentbake --help`` does not pay for them.
"""

from __future__ import annotations

import click

from .. import cli_options as cli
from ..bake.options import METHODS
from ..errors import OptionsError
from ..formats import is_gltf
from ..report.output import summary_format_option
from .options import CHANNELS, DEPTHS, NEIGHBOURS, SPACES, ConvertOptions

_DEFAULTS = ConvertOptions()


@click.command(context_settings=cli.CONTEXT)
@click.argument("input", type=click.Path(dir_okay=False, path_type=str))
@cli.output_option("Output map: .png (8/16-bit), .exr (float) or .tif; for a glTF/GLB INPUT the asset (.gltf or .glb, as INPUT).")
@click.option(
    "--image",
    "images",
    metavar="N|all-normal-maps",
    default=None,
    help="A glTF/GLB INPUT: the images to convert, by index (images[N], comma-separated) or every material's "
    "normal map; the rest of the asset is kept byte for byte [default: all-normal-maps].",
)
@cli.green_option(
    "--green",
    "Green convention of the output: opengl (+Y up, glTF) or directx (Y down); gl and dx are accepted too. Default: the input's.",
)
@cli.green_option(
    "--from-green",
    "Green convention of the input; auto detects it (and refuses when it cannot tell). "
    "Default: auto when --green is given, else opengl.",
    extra=("auto",),
)
@click.option("--renormalize", is_flag=True, help="Scale every texel to unit length.")
@click.option("--linearize", is_flag=True, help="Undo an sRGB encoding saved into a linear map (then renormalize).")
@click.option("--delinearize", is_flag=True, help="Undo an sRGB decoding applied to a linear map (then renormalize).")
@click.option(
    "--channels",
    type=cli.Choice(CHANNELS),
    default=None,
    help="Output channels: rgb, or rg (two-channel, Z dropped). Default: the input's (RGBA keeps alpha).",
)
@click.option("--depth", type=cli.Choice(DEPTHS), default=None, help="Output bit depth: 8, 16 or float. Default: the input's.")
@cli.file_option(
    "--mesh",
    "Mesh the map is laid out on (any format bake reads); needed by --from/--to object, --from-tangents and --dilate.",
)
@cli.choice_option("--from", SPACES, _DEFAULTS.from_space, "Space of the input map.", dest="from_space")
@cli.choice_option("--to", SPACES, _DEFAULTS.to_space, "Space of the output map.", dest="to_space")
@click.option(
    "--from-tangents",
    metavar="METHOD|MESH",
    default=None,
    help=f"Tangents the input was made for, when not the mesh's: a method ({', '.join(METHODS)}) or a mesh "
    "file with the same triangles and UVs that carries them.",
)
@cli.method_option(
    "Bake the mesh's tangents with this method [default: the file's TANGENT, or mikktspace, bake's default, where it has none]."
)
@cli.unwrap_option(
    "A mesh without UVs: auto unwraps it with xatlas as bake does (right for maps made on tangentbake's own unwrap), "
    "always re-unwraps every mesh, never makes it an error.",
    value=_DEFAULTS.unwrap,
)
@click.option(
    "--dilate",
    type=click.IntRange(0, None),
    default=_DEFAULTS.dilate,
    show_default=True,
    help="Fill this many texels beyond the UV islands' borders.",
)
@cli.choice_option(
    "--dilate-neighbours",
    [str(n) for n in NEIGHBOURS],
    str(_DEFAULTS.dilate_neighbours),
    "Neighbours a dilated texel averages: 4 or 8.",
)
@summary_format_option("tangentbake/schemas/convert-summary.json")
@cli.json_option()
@cli.quiet_option()
def convert(
    input,
    output,
    images,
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
    output_format,
    as_json,
    quiet,
):
    """Convert the normal map INPUT: green convention, sRGB damage, channels, bit depth, and with
    --mesh between tangent and object space or between two tangent bases.

    Nothing is written unless the whole conversion succeeds. Texels no UV triangle covers keep
    their vector (use --dilate to fill them from the islands). A glTF/GLB INPUT has its maps
    (--image) converted in place of the asset's images and is written whole to -o, every other
    byte kept; the asset is its own mesh for --dilate and --from/--to object.

    \b
    Example:
      tangentbake convert bricks_dx.png -o bricks.png --green opengl
      tangentbake convert wall.png -o wall_fixed.png --linearize
      tangentbake convert body_os.png -o body_ts.png --mesh body.glb --from object --dilate 8
      tangentbake convert spot_n.png -o spot_mikk.png --mesh spot.obj --from-tangents seed --method mikktspace
      tangentbake convert model.glb --image all-normal-maps --from-green directx --green opengl -o model_gl.glb
    """
    from ..report.output import emit_summary, resolve_format
    from .run import convert_map

    resolve_format(output_format, as_json, "text")  # --json and --output-format agree, before any work
    in_asset = is_gltf(input)
    if images is not None and not in_asset:
        raise OptionsError(f"--image {images}: names images of a glTF/GLB INPUT; {input} is a map file")
    if in_asset and mesh is None and (from_space == "object" or to_space == "object" or from_tangents or method or dilate):
        mesh = input  # a glTF's maps are converted through the asset's own primitives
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
    if in_asset:
        from .gltf_maps import ALL_NORMAL_MAPS, convert_gltf_maps, parse_images

        chosen = parse_images(images if images is not None else ALL_NORMAL_MAPS)
        with cli.output_folders(output):  # made as bake makes its output's folder (gone again on failure)
            summary = convert_gltf_maps(input, output, options, chosen)
        emit_summary(summary, output_format, as_json, quiet, _asset_lines)
        return
    with cli.output_folders(output):
        summary = convert_map(input, output, options)
    emit_summary(summary, output_format, as_json, quiet, _summary_lines)


def _asset_lines(summary: dict):
    for image in summary["images"]:
        done = "; ".join(image["operations"]) or "no change"
        yield f"{summary['output']}: {image['label']}: {done} ({image['bytes_before']} -> {image['bytes_after']} bytes)"
    extra = [f for f in summary["files"][1:]]
    yield (
        f"{summary['output']}: written"
        + (f" with {', '.join(extra)}" if extra else "")
        + f"; {summary['timings']['total']:.3f} s"
    )


def _summary_lines(summary: dict):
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
    yield f"{line}; {summary['timings']['total']:.3f} s"
