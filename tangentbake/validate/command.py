"""The ``tangentbake validate`` command: options in, report out, exit code by severity.

Kept apart from cli.py (registered there with one line) so the validate stage owns its options.
Heavy modules (numpy kernels, scipy, OpenImageIO) are imported inside the command, so
``tangentbake --help`` does not pay for them.
"""

from __future__ import annotations

import sys

import click
from click.core import ParameterSource

from ..cli_options import (
    CONTEXT,
    error_line,
    file_option,
    filter_options,
    green_option,
    jobs_option,
    json_option,
    method_option,
    quiet_option,
)
from ..errors import OptionsError, one_line
from ..formats import is_gltf
from ..report.formats import FORMATS
from ..report.output import (
    check_report_path,
    control_options,
    output_format_option,
    parse_severities,
    report_option,
    resolve_format,
    write_report,
)
from .options import COMPARE_METHODS, Thresholds, ValidateOptions
from .options import DEFAULT_MAX_PIXELS as _DEFAULT_MAX_PIXELS

VALIDATE_FORMATS = (*FORMATS, "html")  # html: one self-contained page (tangentbake/report/html.py)


def _parse_thresholds(pairs: tuple[str, ...]) -> dict:
    values = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name.strip():
            raise OptionsError(f"--threshold expects NAME=VALUE, got {pair!r}")
        values[name.strip()] = value.strip()
    return values


@click.command(context_settings=CONTEXT)
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=str))
@green_option(
    "--green",
    "Green convention maps must follow: opengl (+Y up, required by glTF) or directx (Y down); gl and dx are accepted too.",
    default="opengl",
    deprecated=("--convention",),
)
@file_option("--normal-map", "A normal map to check against a non-glTF mesh's UVs (a glTF names its own).")
@method_option(
    f"Tangent method to compare supplied tangents with (repeatable; default: {', '.join(COMPARE_METHODS)}, "
    "what glTF asks clients to compute when tangents are absent).",
    multiple=True,
    deprecated=("--compare",),
)
@click.option("--no-compare", is_flag=True, help="Skip the comparison with freshly computed tangents.")
@click.option("--no-mesh-checks", is_flag=True, help="Skip the island checks (padding, per-island votes, density, stretch).")
@click.option(
    "-t",
    "--threshold",
    "thresholds",
    multiple=True,
    metavar="NAME=VALUE",
    help="Set a threshold (repeatable), e.g. -t unit_min_fraction=0.995; `tangentbake explain --thresholds` lists them.",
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
@click.option("--strict", is_flag=True, default=None, help="Warnings fail the run too (exit 1).")
@filter_options(
    "In a folder INPUT, only files matching (repeatable; default: every mesh format batch bakes). Batch's globs.",
    "In a folder INPUT, skip files matching (repeatable).",
)
@jobs_option(
    "Files validated at once, in worker processes (0: one per CPU) [default: 1; a large map already uses every core]. "
    "The report is the same for any number.",
    value=1,
)
@control_options
@click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=str),
    help="Configuration file ([validate] table) [default: the first tangentbake.toml, or pyproject.toml with "
    "[tool.tangentbake], in the current folder or above].",
)
@click.option(
    "--fix",
    is_flag=True,
    help="Repair what the findings name and the tool can undo from the pixels alone (green flipped, sRGB "
    "encoded or decoded maps, in map files and in a glTF/GLB's images), write it to --fix-output (or the input with "
    "--in-place) and report on the fixed file.",
)
@click.option(
    "-o",
    "--fix-output",
    type=click.Path(dir_okay=False, path_type=str),
    metavar="OUT",
    help="Where --fix writes the fixed file (one input; the same format; a glTF keeps every other byte). Never the input.",
)
@click.option("--in-place", is_flag=True, help="With --fix: overwrite each fixed input (atomically) instead of writing -o OUT.")
@click.option(
    "--overlay",
    "overlay_path",
    type=click.Path(dir_okay=False, path_type=str),
    metavar="OUT.png",
    help="Draw the texel regions of the findings over the map (one input; a glTF with several normal maps gets "
    "OUT.imageN.png for each). Colours: red texels pointing into the surface, orange not unit, yellow clipped, "
    "magenta not finite, blue the islands voting for the other green, cyan outlines islands short of padding, "
    "white boxes other findings' regions.",
)
@output_format_option(VALIDATE_FORMATS, default="text")
@json_option("Print the report as JSON (schema tangentbake.validate/1) on stdout: --output-format json.")
@report_option("Write the report (in --output-format) to FILE instead of stdout.")
@quiet_option("No progress on stderr; the text report leaves out info findings.")
@click.pass_context
def validate(
    ctx,
    inputs,
    green,
    normal_map,
    method,
    no_compare,
    no_mesh_checks,
    thresholds,
    max_pixels,
    strict,
    include,
    exclude,
    jobs,
    select,
    ignore,
    severity_overrides,
    max_findings,
    config_path,
    fix,
    fix_output,
    in_place,
    overlay_path,
    output_format,
    as_json,
    report_path,
    quiet,
):
    """Validate normal maps and tangent data in INPUTS (images, glTF/GLB assets, meshes, folders).

    Images are checked alone; a glTF is checked as a whole (each material's normalTexture with
    the primitives that use it, on its texCoord set); other meshes get their tangent data
    checked, and with --normal-map the map is checked on their UVs. A folder is walked as batch
    walks one (--include, --exclude). Exit code: 0 no errors, 1 errors (with --strict, warnings
    too), 2 an input could not be read or a usage error. `tangentbake explain CODE` says what a
    finding means and how to fix it.

    \b
    Example:
      tangentbake validate model.glb
      tangentbake validate textures/*_normal.png --green directx --json > report.json
      tangentbake validate assets/ --output-format sarif --report validate.sarif --ignore NORMALMAP_NPOT
      tangentbake validate body.obj --normal-map body_normal.png -t padding_px=8 --strict
      tangentbake validate model.glb --fix -o model_fixed.glb
      tangentbake validate wall_normal.png --overlay wall_findings.png
    """
    from ..report.control import FindingControl, split_codes, validate_config
    from .options import CONVENTION_CODES

    # every option is checked before any file is read
    fmt = resolve_format(output_format, as_json, "text")
    check_report_path(report_path)
    if fix:
        from .fix import check_targets

        check_targets(list(inputs), fix_output, in_place)
    elif fix_output is not None or in_place:
        raise OptionsError(f"{'--fix-output' if fix_output is not None else '--in-place'} applies to --fix")
    if overlay_path is not None:
        from .overlay import check_overlay_target

        check_overlay_target(list(inputs), overlay_path)
    if method and no_compare:
        raise OptionsError("--method and --no-compare contradict each other")
    if normal_map and any(is_gltf(p) for p in inputs):
        raise OptionsError("--normal-map applies to meshes without materials (OBJ, PLY, ...); a glTF names its own normal maps")
    config, table = validate_config(config_path)
    given = ctx.get_parameter_source("green") not in (ParameterSource.DEFAULT, ParameterSource.DEFAULT_MAP, None)
    if not given and "green" in table:
        green = table["green"]
    convention = CONVENTION_CODES.get(green, green)
    control = FindingControl.from_table(table, root=None if config is None else config.parent).merged(
        select=split_codes(select),
        ignore=split_codes(ignore),
        severity=parse_severities(severity_overrides),
        max_findings=max_findings,
    )
    options = ValidateOptions(
        convention=convention,
        strict=bool(table.get("strict", False) if strict is None else strict),
        compare=() if no_compare else (tuple(method) or COMPARE_METHODS),
        mesh_checks=not no_mesh_checks,
        thresholds=Thresholds().with_values({**table.get("thresholds", {}), **_parse_thresholds(thresholds)}),
        max_pixels=max_pixels,
    )
    from .run import expand_inputs, validate_paths

    to_stdout = report_path is None
    chatty = not quiet and not (to_stdout and fmt != "text")
    # "validating X" lines are for a person watching: only on a terminal's stderr, never in a log
    terminal = sys.stderr.isatty()
    include = tuple(include) or tuple(table.get("include", ()))
    exclude = tuple(exclude) or tuple(table.get("exclude", ()))
    expand_inputs(inputs, include, exclude)  # an empty folder or a bad glob is a usage error before any work

    def progress(path):
        if chatty and terminal:
            click.echo(f"validating {path}", err=True)

    from ..io import progress as progress_line

    progress_line.enable(quiet=not chatty)  # a line for big maps, on a terminal's stderr only
    report = validate_paths(
        inputs,
        options,
        normal_map=normal_map,
        progress=progress,
        control=control,
        include=include,
        exclude=exclude,
        jobs=jobs,
    )
    for file in report.files:
        for problem in file.input_errors:
            error_line(problem)
    if overlay_path is not None and report.files and not report.files[0].input_errors:
        from .overlay import write_overlays

        for written in write_overlays(report.files[0], options, overlay_path, normal_map=normal_map):
            if not quiet:
                click.echo(f"overlay: {written}", err=True)
    if fix:
        _apply_fixes(report, options, fix_output, in_place, quiet, normal_map, control)
    text = render_report(report, fmt, show_info=not quiet)
    from ..report.formats import colour_enabled, colourize

    if to_stdout:
        # colour for a person at a terminal only (NO_COLOR off, FORCE_COLOR on; report/formats.py)
        coloured = fmt == "text" and colour_enabled(sys.stdout)
        click.echo(colourize(text) if coloured else text, nl=False, color=coloured or None)
    else:
        write_report(report_path, text)
        if not quiet:
            line, coloured = report.text(show_info=False).splitlines()[-1], colour_enabled(sys.stderr)
            click.echo(colourize(line) if coloured else line, err=True, color=coloured or None)
    sys.exit(report.exit_code)


def _apply_fixes(report, options, fix_output, in_place: bool, quiet: bool, normal_map, control) -> None:
    """--fix: each readable input with fixable findings fixed (into -o OUT, or in place), validated
    again, and the report's entry for it replaced by the fixed file's."""
    from .fix import fix_file, planned_fixes
    from .run import validate_paths

    for i, file in enumerate(report.files):
        if file.input_errors:
            continue
        if in_place and not planned_fixes(file, options.convention):
            continue
        target = file.path if in_place else fix_output
        done = fix_file(file, options.convention, target)
        for entry in done["fixed"]:
            if not quiet:
                click.echo(f"fixed {file.path} -> {target}: {entry['image']}: {'; '.join(entry['operations'])}", err=True)
        if not done["fixed"] and not quiet:
            click.echo(f"nothing to fix in {file.path}: {target} is a copy", err=True)
        again = validate_paths([target], options, normal_map=normal_map, control=control)
        report.files[i] = again.files[0]


def render_report(report, fmt: str, show_info: bool = True) -> str:
    """The report in one of report.formats.FORMATS, ending with a newline where it has lines."""
    import json

    from ..report import cases, formats

    if fmt == "text":
        return report.text(show_info=show_info) + "\n"
    if fmt == "json":
        return json.dumps(report.as_dict(), indent=2) + "\n"
    if fmt == "jsonl":
        return cases.validate_jsonl(report)
    if fmt == "html":
        from ..report.html import render_html, validate_records

        records, summary = validate_records(report.as_dict())
        return render_html(records, summary, None, "tangentbake validate report")
    return formats.render(fmt, cases.validate_run(report))


@click.command(context_settings=CONTEXT)
@click.argument("codes", nargs=-1, metavar="CODE...")
@click.option("--list", "list_codes", is_flag=True, help="List every finding code with its severity and meaning.")
@click.option("--thresholds", "list_thresholds", is_flag=True, help="List every threshold (-t NAME=VALUE) with its default.")
def explain(codes, list_codes, list_thresholds):
    """Explain validate's finding CODEs: meaning, default severity, evidence and fix.

    A CODE may be a prefix (NORMALMAP_GREEN explains every code starting with it), as --select
    and --ignore read it. Exit 2 for a code that matches none.

    \b
    Example:
      tangentbake explain NORMALMAP_GREEN_FLIPPED
      tangentbake explain --list
    """
    from .explain import explain as text_of
    from .findings import CODES

    if list_thresholds:
        from dataclasses import fields

        from .options import Thresholds

        defaults = Thresholds()
        for f in fields(defaults):
            click.echo(f"{f.name} = {getattr(defaults, f.name)}")
    if list_codes:
        for code in sorted(CODES):
            severity, meaning = CODES[code]
            click.echo(f"{code:<32} {severity:<8} {meaning}")
    if not codes and not (list_codes or list_thresholds):
        raise OptionsError("explain needs a finding CODE (or --list); e.g. tangentbake explain NORMALMAP_GREEN_FLIPPED")
    chosen = []
    for code in codes:
        wanted = code.strip().upper()
        matched = [wanted] if wanted in CODES else sorted(c for c in CODES if c.startswith(wanted))
        if not wanted or not matched:
            raise OptionsError(f"{one_line(code)!r} is not a finding code or a prefix of one (tangentbake explain --list)")
        chosen.extend(c for c in matched if c not in chosen)
    if chosen:
        click.echo("\n\n".join(text_of(code) for code in chosen))
