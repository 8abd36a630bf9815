"""The ``tangentbake validate`` command: options in, report out, exit code by severity.

Kept apart from cli.py (registered there with one line) so the validate stage owns its options.
Heavy modules (numpy kernels, scipy, OpenImageIO) are imported inside the command, so
``tangentbake --help`` does not pay for them.
"""

from __future__ import annotations

import json
import sys

import click

from ..cli_options import CONTEXT, file_option, green_option, json_option, quiet_option
from ..errors import OptionsError
from ..options import METHODS
from .options import COMPARE_METHODS, Thresholds, ValidateOptions
from .options import DEFAULT_MAX_PIXELS as _DEFAULT_MAX_PIXELS


def _parse_thresholds(pairs: tuple[str, ...]) -> dict:
    values = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name.strip():
            raise OptionsError(f"--threshold expects NAME=VALUE, got {pair!r}")
        values[name.strip()] = value.strip()
    return values


@click.command(context_settings=CONTEXT)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=str))
@green_option(
    "--convention",
    "Green convention maps must follow: opengl (+Y up, required by glTF) or directx (Y down); gl and dx are accepted too.",
    default="opengl",
)
@file_option("--normal-map", "A normal map to check against a non-glTF mesh's UVs (a glTF names its own).")
@click.option(
    "--compare",
    "compare",
    multiple=True,
    type=click.Choice(METHODS),
    help=f"Tangent method to compare supplied tangents with (repeatable; default: {', '.join(COMPARE_METHODS)}).",
)
@click.option("--no-compare", is_flag=True, help="Skip the comparison with freshly computed tangents.")
@click.option("--no-mesh-checks", is_flag=True, help="Skip the island checks (padding, per-island votes, density, stretch).")
@click.option(
    "-t",
    "--threshold",
    "thresholds",
    multiple=True,
    metavar="NAME=VALUE",
    help="Set a threshold (repeatable), e.g. -t unit_min_fraction=0.995; docs/validate.md lists them.",
)
@click.option(
    "--max-pixels",
    type=click.IntRange(min=1),
    default=_DEFAULT_MAX_PIXELS,
    show_default=True,
    metavar="N",
    help="Images declaring more pixels (width x height) are refused from their header, before any decoding "
    "(default 16384 x 16384).",
)
@click.option("--strict", is_flag=True, default=ValidateOptions().strict, help="Warnings fail the run too (exit 1).")
@json_option("Print the report as JSON (schema tangentbake.validate/1) on stdout.")
@quiet_option("No progress on stderr; the text report leaves out info findings.")
def validate(inputs, convention, normal_map, compare, no_compare, no_mesh_checks, thresholds, max_pixels, strict, as_json, quiet):
    """Validate normal maps and tangent data in INPUTS (images, glTF/GLB assets, meshes).

    Images are checked alone; a glTF is checked as a whole (each material's normalTexture with
    the primitives that use it, on its texCoord set); other meshes get their tangent data
    checked, and with --normal-map the map is checked on their UVs. Exit code: 0 no errors,
    1 errors (with --strict, warnings too), 2 an input could not be read or a usage error.

    \b
    Example:
      tangentbake validate model.glb
      tangentbake validate textures/*_normal.png --convention directx --json > report.json
      tangentbake validate body.obj --normal-map body_normal.png -t padding_px=8 --strict
    """
    from .run import validate_paths

    # every option is checked before any file is read
    if compare and no_compare:
        raise OptionsError("--compare and --no-compare contradict each other")
    if normal_map and any(p.lower().endswith((".gltf", ".glb")) for p in inputs):
        raise OptionsError("--normal-map applies to meshes without materials (OBJ, PLY, ...); a glTF names its own normal maps")
    options = ValidateOptions(
        convention=convention,
        strict=strict,
        compare=() if no_compare else (tuple(compare) or COMPARE_METHODS),
        mesh_checks=not no_mesh_checks,
        thresholds=Thresholds().with_values(_parse_thresholds(thresholds)),
        max_pixels=max_pixels,
    )

    def progress(path):
        if not quiet and not as_json:
            click.echo(f"validating {path}", err=True)

    from .. import progress as progress_line

    progress_line.enable(quiet=quiet or as_json)  # a line for big maps, on a terminal's stderr only
    report = validate_paths(inputs, options, normal_map=normal_map, progress=progress)
    for file in report.files:
        for problem in file.input_errors:
            click.echo(f"tangentbake: error: {problem}", err=True)
    if as_json:
        click.echo(json.dumps(report.as_dict(), indent=2))
    else:
        click.echo(report.text(show_info=not quiet))
    sys.exit(report.exit_code)
