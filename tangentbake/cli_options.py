"""The command line's shared layer: the click context, the options several commands take, and
the one way a command ends on an error.

Every command uses these definitions (-o/--output, --json, -q/--quiet, the green convention, the
context settings), so one spelling and one behaviour hold across bake, validate, preview,
convert, batch and bench. ``bake`` and ``batch`` take the same bake options; defining them once
here (defaults read from the option dataclasses) means the two commands, and the library,
cannot drift apart. Importing this module costs click only (``tangentbake --help`` stays light).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path
from typing import NoReturn

import click
from click.core import ParameterSource

from . import green_names
from .bake.options import COMPRESS_MODES, METHODS, UNWRAP_MODES, WEIGHTS, BakeOptions, IngestOptions, TangentOptions, default
from .errors import TangentbakeError, one_line, warn

# --- shared by every command -------------------------------------------------------------------

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}

# The green convention of a normal map. opengl/directx is the spelling every command prints and
# documents (docs/conventions.md says why); gl/dx, validate's earlier spelling, stay accepted.
GREEN_CONVENTIONS = green_names.OPTION_SPELLINGS
GREEN_ALIASES = green_names.ALIASES


def error_line(message) -> None:
    """``tangentbake: error: <message>`` as one line on stderr (a newline in a crafted name is
    shown escaped): the one way every command prints an error, also validate's for each input
    it could not check while it goes on with the others."""
    click.echo(f"tangentbake: error: {one_line(message)}", err=True)


def fail(error: TangentbakeError) -> NoReturn:
    """End the command on a library error: :func:`error_line` and the error's exit code. The
    click group (cli.py) calls it for every TangentbakeError a command lets through; a command
    calls it itself only where it must clean up first."""
    error_line(error)
    sys.exit(error.exit_code)


def print_summary(summary: dict, as_json: bool, quiet: bool, lines) -> None:
    """What a command prints once it has run: with --json the summary as JSON on stdout (and
    nothing else there), unless -q each line of ``lines(summary)`` on stderr."""
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    if not quiet:
        for line in lines(summary):
            click.echo(line, err=True)


def suggestion(value: str, choices) -> str:
    """`` (did you mean X?)`` for the choice closest to a mistyped ``value`` (difflib), or ""."""
    import difflib

    close = difflib.get_close_matches(str(value).lower(), [str(c).lower() for c in choices], n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


class Choice(click.Choice):
    """A choice read case-insensitively (``DX``, ``MikkTSpace``), with ``aliases`` (other
    spellings of a choice, such as gl for opengl) and, for a mistyped value, the closest choice
    in the one-line error. The command receives the canonical spelling."""

    def __init__(self, choices, aliases: dict | None = None):
        super().__init__(tuple(choices), case_sensitive=False)
        self.aliases = {str(k).casefold(): v for k, v in (aliases or {}).items()}

    def convert(self, value, param, ctx):
        if isinstance(value, str):
            value = self.aliases.get(value.casefold(), value)
        return super().convert(value, param, ctx)

    def get_invalid_choice_message(self, value, ctx) -> str:
        known = [*map(str, self.choices), *self.aliases]
        return f"{value!r} is not one of {', '.join(map(str, self.choices))}" + suggestion(value, known)


class GreenChoice(Choice):
    """opengl or directx (plus ``extra`` choices such as auto); gl and dx are read as aliases and
    the canonical spelling is what the command receives, so both spellings run the same code."""

    def __init__(self, extra: tuple[str, ...] = ()):
        super().__init__((*GREEN_CONVENTIONS, *extra), aliases=GREEN_ALIASES)


class Option(click.Option):
    """An option with deprecated spellings: ``aliases`` are (flag, hidden option name) pairs of
    hidden options (see ``alias``) whose value this option takes, with one warning line naming
    the new spelling. A repeatable option adds the alias's values to its own; a single value
    given under both spellings must agree."""

    def __init__(self, *args, aliases=(), **kwargs):
        super().__init__(*args, **kwargs)
        self.aliases = tuple(aliases)

    def consume_value(self, ctx, opts):
        value, source = super().consume_value(ctx, opts)
        given = source == ParameterSource.COMMANDLINE
        for flag, name in self.aliases:
            if name not in opts:
                continue
            old = opts[name]
            if not ctx.resilient_parsing:
                warn(f"{flag} is deprecated; use {self.opts[-1]}")
            if self.multiple:
                value = (*(value if given else ()), *old)
            elif given and value != old:
                raise click.BadParameter(f"given as {self.opts[-1]} and as {flag} with different values", ctx=ctx, param=self)
            else:
                value = old
            source, given = ParameterSource.COMMANDLINE, True
        return value, source


def alias(flag: str, of: str, *, is_flag: bool = False, multiple: bool = False):
    """The hidden option of a deprecated spelling ``flag`` of option ``of`` (whose Option lists
    ``(flag, alias_name(flag))`` in its ``aliases``)."""
    kind = {"is_flag": True} if is_flag else {"multiple": multiple, "metavar": "VALUE"}
    return click.option(flag, alias_name(flag), hidden=True, expose_value=False, help=f"Deprecated: {of}.", **kind)


def alias_name(flag: str) -> str:
    return "deprecated_" + flag.lstrip("-").replace("-", "_")


def with_aliases(flags, of: str, *, is_flag: bool = False, multiple: bool = False):
    """(aliases for Option, decorators adding the hidden options) for deprecated ``flags`` of ``of``."""
    return tuple((f, alias_name(f)) for f in flags), [alias(f, of, is_flag=is_flag, multiple=multiple) for f in flags]


def _stack(decorators, command):
    for decorator in reversed(decorators):
        command = decorator(command)
    return command


@contextlib.contextmanager
def output_folders(*paths):
    """Create the missing folders of each output path (None skipped), as batch creates OUT_DIR;
    when the command then fails, the folders it created and left empty are removed again, so a
    refused input leaves nothing behind."""
    from .errors import OutputError

    created = []
    for path in paths:
        if path is None:
            continue
        parent = Path(os.path.abspath(path)).parent
        missing = []
        while not parent.exists() and parent != parent.parent:
            missing.append(parent)
            parent = parent.parent
        for folder in reversed(missing):
            try:
                folder.mkdir()
            except FileExistsError:
                continue
            except OSError as error:
                _remove_empty(created)
                raise OutputError(f"{path}: cannot create the folder {folder}: {error.strerror or error}") from None
            created.append(folder)
    try:
        yield
    except BaseException:
        _remove_empty(created)
        raise


def _remove_empty(folders) -> None:
    for folder in reversed(folders):
        try:
            folder.rmdir()
        except OSError:  # something was written into it: not ours to remove
            pass


def as_given(written, output) -> str:
    """``written`` (a file an output wrote: the output itself or a file beside it) spelled as
    the command line spelled ``output``: relative where the output was given relative."""
    written, given = Path(written), Path(output)
    if os.path.abspath(written.parent) == os.path.abspath(given.parent):
        return str(given.parent / written.name)
    return str(written)


def output_option(help: str, *, folder: bool = False, dest: str = "output"):
    """The required -o/--output: a file, or with ``folder`` a folder."""
    kind = click.Path(file_okay=not folder, dir_okay=folder, path_type=str)
    return click.option("-o", "--output", dest, required=True, type=kind, help=help)


def json_option(help: str = "Print the summary as JSON on stdout."):
    """--json, passed to the command as ``as_json``."""
    return click.option("--json", "as_json", is_flag=True, help=help)


def quiet_option(help: str = "No summary on stderr."):
    """-q/--quiet."""
    return click.option("-q", "--quiet", is_flag=True, help=help)


def file_option(name: str, help: str, *, dest: str | None = None):
    """An optional input file given by path (not a folder)."""
    names = (name,) if dest is None else (name, dest)
    return click.option(*names, type=click.Path(dir_okay=False, path_type=str), default=None, help=help)


def choice_option(name: str, choices, default, help: str, *, dest: str | None = None, aliases: dict | None = None):
    """One of ``choices`` (case-insensitive, ``aliases`` for other spellings), its default shown in --help."""
    names = (name,) if dest is None else (name, dest)
    return click.option(*names, type=Choice(choices, aliases), default=default, show_default=True, help=help)


def green_option(
    name: str, help: str, *, default=None, extra: tuple[str, ...] = (), dest: str | None = None, deprecated: tuple[str, ...] = ()
):
    """A green-convention option (GreenChoice); its default shown when there is one; ``deprecated``:
    older spellings of the flag, hidden, each warned about."""
    names = (name,) if dest is None else (name, dest)
    aliases, hidden = with_aliases(deprecated, name)
    option = click.option(
        *names, cls=Option, aliases=aliases, type=GreenChoice(extra), default=default, show_default=default is not None, help=help
    )
    return lambda command: _stack([option, *hidden], command)


def method_option(help: str, *, default=None, multiple: bool = False, deprecated: tuple[str, ...] = (), lists: bool = False):
    """--method: a tangent method (tangentbake.bake.options.METHODS). ``multiple``: repeatable (the
    parameter is a tuple, () when not given); ``lists``: each value may also be a comma list
    (bench's earlier --methods). ``deprecated``: older spellings, hidden, each warned about."""
    return choices_option("--method", METHODS, help, default=default, multiple=multiple, deprecated=deprecated, lists=lists)


def choices_option(
    name: str, choices, help: str, *, default=None, multiple: bool = False, deprecated: tuple[str, ...] = (), lists: bool = False
):
    """An option of ``choices`` (Choice), optionally repeatable, each value optionally a comma
    list (ChoiceList), with deprecated spellings."""
    aliases, hidden = with_aliases(deprecated, name, multiple=multiple)
    kind = ChoiceList(choices) if lists else Choice(choices)
    extra = {"callback": _flatten} if lists else {}
    option = click.option(
        name,
        cls=Option,
        aliases=aliases,
        type=kind,
        multiple=multiple,
        default=() if multiple else default,
        show_default=default is not None and not multiple,
        help=help,
        **extra,
    )
    return lambda command: _stack([option, *hidden], command)


class ChoiceList(click.ParamType):
    """One of ``choices`` or a comma list of them (each read as Choice reads one)."""

    name = "choice"

    def __init__(self, choices):
        self.choice = Choice(choices)

    def get_metavar(self, param, ctx):
        return "[" + "|".join(map(str, self.choice.choices)) + "][,...]"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        parts = [part.strip() for part in str(value).split(",") if part.strip()]
        if not parts:
            self.fail("an empty list", param, ctx)
        return tuple(self.choice.convert(part, param, ctx) for part in parts)


def _flatten(ctx, param, value):
    """The values of a repeatable ChoiceList option, in order, each once."""
    return tuple(dict.fromkeys(item for group in value for item in (group if isinstance(group, tuple) else (group,))))


def unwrap_option(help: str = "", value=None):
    """--unwrap auto|always|never (UV unwrapping of a mesh without UVs with xatlas), default auto."""
    return choice_option(
        "--unwrap",
        UNWRAP_MODES,
        default(IngestOptions, "unwrap") if value is None else value,
        help
        or "UV unwrapping with xatlas: auto (only meshes without UVs), always (every mesh), never (a mesh without UVs is an error).",
    )


def jobs_option(help: str = "Worker processes [default: one per CPU].", value=0):
    """-j/--jobs N: how many files run at once (0: one per CPU)."""
    return click.option("-j", "--jobs", type=click.IntRange(0), default=value, metavar="N", help=help)


# --- the bake options (bake and batch) ----------------------------------------------------------

# Parameter names the decorator adds, in the order they appear in --help.
BAKE_OPTION_NAMES = ("method", "weight", "crease", "unwrap", "overwrite", "compress", "morph_tangents")

_BAKE_OPTIONS = (
    method_option(
        "Tangent method: mikktspace (what glTF asks for when tangents are absent, and what Blender and "
        "MikkTSpace bakers use), exact (edge/UV-determinant), or the original tutorial's seed variant.",
        default=default(TangentOptions, "method"),
    ),
    choice_option(
        "--weight",
        WEIGHTS,
        default(TangentOptions, "weight"),
        "Per-vertex accumulation weight of each incident triangle (exact, seed).",
    ),
    click.option(
        "--crease",
        type=click.FloatRange(0, 180),
        default=default(IngestOptions, "crease"),
        help="When normals are computed: faces meeting at more than this angle (degrees) keep hard "
        "edges. Default: 60, and 0 (flat) for glTF, whose spec shades primitives without normals flat.",
    ),
    unwrap_option(),
    lambda command: _stack(
        [
            click.option(
                "--replace-tangents",
                "overwrite",
                cls=Option,
                aliases=(("--overwrite", alias_name("--overwrite")),),
                is_flag=True,
                default=default(BakeOptions, "overwrite"),
                help="Replace TANGENT data already in the input (kept by default).",
            ),
            alias("--overwrite", "--replace-tangents", is_flag=True),
        ],
        command,
    ),
    choice_option(
        "--compress",
        COMPRESS_MODES,
        default(BakeOptions, "compress"),
        "Geometry compression of the output: keep the input's (Draco or meshopt), none, draco "
        "(KHR_draco_mesh_compression) or meshopt (EXT_meshopt_compression).",
    ),
    click.option(
        "--morph-tangents/--no-morph-tangents",
        default=default(BakeOptions, "morph_tangents"),
        show_default=True,
        help="Give morph targets that move positions or normals TANGENT deltas.",
    ),
)


def bake_options(command):
    """Add the bake options (BAKE_OPTION_NAMES, as parameters of the same names) to a click
    command."""
    # click lists options in the order their decorators appear top to bottom, i.e. the reverse
    # of the order they are applied in.
    for option in reversed(_BAKE_OPTIONS):
        command = option(command)
    return command


# --- options several commands take with the same logic ------------------------------------------


def filter_options(include_help: str, exclude_help: str):
    """--include/--exclude GLOB, repeatable: the folder walk's filters (batch's, and validate's
    for a folder INPUT), read by the same globbing."""
    return lambda command: _stack(
        [
            click.option("--include", multiple=True, metavar="GLOB", help=include_help),
            click.option("--exclude", multiple=True, metavar="GLOB", help=exclude_help),
        ],
        command,
    )


# Parameter names map_options adds, in the order they appear in --help: the fields of
# BakeMapOptions the command line sets the same way for bake-map and batch --bake-maps.
MAP_OPTION_NAMES = ("size", "distance", "samples", "space", "green", "depth", "dilate")


def map_options(prefix: str = "", depths=None):
    """The normal-map options of bake-map (MAP_OPTION_NAMES), defaults from BakeMapOptions; batch
    gives them with ``prefix`` ("--bake-maps: ") in each help and only the ``depths`` its PNG maps hold."""
    from .bakemap.options import DEFAULT_DISTANCE, DEPTHS, SAMPLES, SPACES, BakeMapOptions

    defaults = BakeMapOptions()
    depths = tuple(depths or DEPTHS)
    depth_help = "Default: 8 (PNG, TIFF), float (EXR)." if "float" in depths else "Default: 8."

    def said(text: str) -> str:  # "--bake-maps: map size, ..." under a prefix
        return prefix + text[0].lower() + text[1:] if prefix else text

    return lambda command: _stack(
        [
            click.option(
                "--size",
                default="x".join(map(str, defaults.size)),
                show_default=True,
                help=said("Map size, WIDTHxHEIGHT or one number."),
            ),
            click.option(
                "--distance",
                default=DEFAULT_DISTANCE,
                show_default=True,
                help=said(
                    "How far from LOW the rays look for HIGH: absolute (0.05, LOW's units) or a share of LOW's "
                    "bounding-box diagonal (2%). Rays start that far outside LOW and look twice as far inward."
                ),
            ),
            choice_option(
                "--samples", [str(n) for n in SAMPLES], str(defaults.samples), said("Samples per texel (an s x s grid).")
            ),
            choice_option("--space", SPACES, defaults.space, said("tangent (in LOW's tangent frames) or object space normals.")),
            green_option(
                "--green", said("Green convention of the map: opengl (+Y up, glTF) or directx."), default=defaults.green
            ),
            click.option(
                "--depth",
                type=Choice(depths),
                default=None,
                help=said(f"Bit depth: {', '.join(depths[:-1])} or {depths[-1]}. {depth_help}"),
            ),
            click.option(
                "--dilate",
                type=click.IntRange(0, 4096),
                default=defaults.dilate,
                show_default=True,
                help=said("Texels filled beyond the UV islands."),
            ),
        ],
        command,
    )
