"""The command line: a thin click group over the pipeline.

Each command builds its options, calls the library, prints. Library errors become one line on
stderr and their exit code (2 for input and usage errors); JSON goes to stdout, progress and
summaries to stderr.
"""

from __future__ import annotations

import sys

import click

from . import __version__
from .cli_options import (
    CONTEXT,
    as_given,
    bake_options,
    fail,
    json_option,
    output_folders,
    output_option,
    quiet_option,
)
from .errors import TangentbakeError
from .errors import one_line as _one_line
from .options import build_bake_options
from .report.output import summary_format_option


def one_line(text) -> str:
    """str(text) on one line (errors.one_line): a newline in a crafted file name or URI is shown
    escaped, so no input can split an error message or forge another line on stderr."""
    return _one_line(str(text))


class _LazyGroup(click.Group):
    """A group whose other commands are imported only when they run (or when --help lists them).

    Importing every command module up front pulled in numpy, the batch runner and the
    validators for any call: 0.22 s before `tangentbake bake` did any work.
    """

    LAZY = {
        "bake-map": ("tangentbake.bakemap.command", "bake_map"),
        "batch": ("tangentbake.batch.command", "batch"),
        "bench": ("tangentbake.bench.command", "bench"),
        "convert": ("tangentbake.convert.command", "convert"),
        "explain": ("tangentbake.cli", "explain"),
        "preview": ("tangentbake.preview.command", "preview"),
        "validate": ("tangentbake.validate.command", "validate"),
    }

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        """click's main, with every way out on one line: usage errors (a folder given as the
        input, an unknown option) as ``tangentbake: error: ...`` with exit 2 instead of click's
        three-line usage block, and an unexpected exception (a bug) as one line with exit 3
        (TANGENTBAKE_TRACEBACK=1 shows the traceback)."""
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.ClickException as error:
            if type(error).__name__ == "NoArgsIsHelpError":  # a bare `tangentbake`: the help
                click.echo(error.format_message(), err=True)
                sys.exit(error.exit_code)
            ctx = getattr(error, "ctx", None)
            if isinstance(error, click.NoSuchOption) and error.possibilities and ctx is not None:
                error.possibilities = _current_spellings(ctx.command, error.possibilities)
            message = error.format_message()
            if ctx is not None and isinstance(error, click.UsageError):
                message += f" (see '{ctx.command_path} --help')"
            click.echo(f"tangentbake: error: {one_line(message)}", err=True)
            sys.exit(error.exit_code)
        except click.exceptions.Abort:
            click.echo("tangentbake: error: aborted", err=True)
            sys.exit(130)
        except KeyboardInterrupt:
            click.echo("tangentbake: error: interrupted", err=True)
            sys.exit(130)
        except TangentbakeError as error:  # every command's library errors end here
            fail(error)
        except OSError as error:  # the file system refused (disk full, permissions): not a bug
            where = f"{error.filename}: " if error.filename else ""
            click.echo(f"tangentbake: error: {one_line(where)}{one_line(error.strerror or error)}", err=True)
            sys.exit(2)
        except Exception as error:  # a bug: still one line, never a traceback in a build log
            import os

            if os.environ.get("TANGENTBAKE_TRACEBACK") == "1":
                raise
            click.echo(
                f"tangentbake: error: internal error (a bug; please report it): {type(error).__name__}: {one_line(error)}",
                err=True,
            )
            sys.exit(3)
        sys.exit(code if isinstance(code, int) else 0)

    def list_commands(self, ctx):
        return sorted(set(super().list_commands(ctx)) | set(self.LAZY))

    def get_command(self, ctx, name):
        command = super().get_command(ctx, name)
        if command is None and name in self.LAZY:
            import importlib

            module, attribute = self.LAZY[name]
            command = getattr(importlib.import_module(module), attribute)
            _one_vocabulary(command)
            self.add_command(command, name)
        return command

    def resolve_command(self, ctx, args):
        """click's, with the closest command named for a mistyped one (``bak``: did you mean bake?)."""
        name = args[0] if args else ""
        if name and not name.startswith("-") and self.get_command(ctx, name) is None:
            from .cli_options import suggestion

            known = self.list_commands(ctx)
            lowered = name.lower()
            if lowered in known:  # commands are case-insensitive too, as every choice is
                return super().resolve_command(ctx, [lowered, *args[1:]])
            ctx.fail(f"no such command {name!r}; the commands are {', '.join(known)}{suggestion(name, known)}")
        return super().resolve_command(ctx, args)


def _current_spellings(command, flags) -> list[str]:
    """``flags`` (click's guesses for a mistyped option) with each deprecated spelling replaced
    by the option it stands for: --overwrit suggests --replace-tangents, not --overwrite."""
    current = {}
    for param in command.params:
        for flag, _ in getattr(param, "aliases", ()):
            current[flag] = param.opts[-1]
    return list(dict.fromkeys(current.get(flag, flag) for flag in flags))


def _one_vocabulary(command) -> None:
    """Every choice of ``command`` read as cli_options.Choice reads one (case-insensitive, a
    "did you mean" for a mistyped value), whichever module declared it."""
    from .cli_options import Choice

    for param in command.params:
        if type(param.type) is click.Choice:
            param.type = Choice(param.type.choices)


@click.group(cls=_LazyGroup, context_settings=CONTEXT)
@click.version_option(__version__, "--version", prog_name="tangentbake")
def main():
    """Bake tangent frames into meshes (MikkTSpace/glTF conventions), validate them, preview them.

    \b
    Example:
      tangentbake bake model.obj -o model.glb
    """
    from ._malloc import tune_process_memory

    tune_process_memory()


@main.command(context_settings=CONTEXT)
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
    from . import progress
    from .pipeline import bake_file
    from .report.output import emit_summary

    options = build_bake_options(method, weight, crease, unwrap, overwrite, compress, morph_tangents, strict, allow_missing)
    progress.enable(quiet=quiet)  # a line on a terminal's stderr only
    with output_folders(output):
        summary = bake_file(input, output, options)
    summary["files"] = [as_given(path, output) for path in summary["files"]]  # as the command line named them
    emit_summary(summary, output_format, as_json, quiet, _bake_lines)
    for line in _carried_lines(summary):  # even with -q: the output is not what the validator accepts
        click.echo(line, err=True)


_one_vocabulary(bake)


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
    from .errors import OptionsError
    from .validate.explain import explain as text_of
    from .validate.findings import CODES

    if list_thresholds:
        from dataclasses import fields

        from .validate.options import Thresholds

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


if __name__ == "__main__":  # pragma: no cover
    main()
