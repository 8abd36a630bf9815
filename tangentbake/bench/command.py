"""``tangentbake bench``: the click command (thin: parse, check, run suite, print, chart)."""

from __future__ import annotations

import json
import os
import sys

import click

from ..bake.options import METHODS, WEIGHTS
from ..cli_options import CONTEXT, choices_option, json_option, method_option, quiet_option
from ..errors import InputError, OptionsError, OutputError

CHART_FORMATS = (".png", ".svg", ".pdf")


def _choices(text: str, allowed, option: str) -> list[str]:
    chosen = [part.strip() for part in text.split(",") if part.strip()]
    unknown = [part for part in chosen if part not in allowed]
    if unknown or not chosen:
        raise OptionsError(f"{option}: unknown {', '.join(map(repr, unknown)) or 'empty list'}; choose from {','.join(allowed)}")
    return list(dict.fromkeys(chosen))


def _format(value, digits=4):
    if value is None:
        return "-"
    if value == float("inf"):
        return "inf"
    if value == 0:
        return "0"
    return f"{value:.{digits}g}"


def _json_safe(value):
    """inf/NaN become null: JSON has no infinity (``nonfinite`` in the row says what happened)."""
    if isinstance(value, float) and not (value == value and abs(value) != float("inf")):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def table(rows: list[dict]) -> str:
    head = f"{'mesh':28s} {'triangles':>9s} {'configuration':15s} {'ms':>9s} {'Mtri/s':>7s} {'mean°':>9s} {'p99°':>9s} {'max°':>9s} {'w≠':>5s} {'valid':>5s}  vs"
    lines = [head, "-" * len(head)]
    for r in rows:
        mesh = r["mesh"] if len(r["mesh"]) <= 28 else "…" + r["mesh"][-27:]
        lines.append(
            f"{mesh:28s} {r['triangles']:9,d} {r['configuration']:15s} {r['seconds'] * 1e3:9.1f} {r['mtri_per_s']:7.2f} "
            f"{_format(r['mean']):>9s} {_format(r['p99']):>9s} {_format(r['max']):>9s} {r['w_mismatch']:5d} "
            f"{'yes' if r['valid'] else 'NO':>5s}  {r['reference']}"
        )
    return "\n".join(lines)


@click.command(context_settings=CONTEXT)
@click.argument("meshes", nargs=-1, type=click.Path(dir_okay=False, path_type=str))
@method_option(
    f"Method to measure (repeatable, or a comma list) [default: all: {','.join(METHODS)}].",
    multiple=True,
    lists=True,
    deprecated=("--methods",),
)
@choices_option(
    "--weight",
    WEIGHTS,
    f"Weight to measure exact and seed with (repeatable, or a comma list; mikktspace has its own) [default: all: {','.join(WEIGHTS)}].",
    multiple=True,
    lists=True,
    deprecated=("--weights",),
)
@click.option(
    "--sizes",
    default="10k,100k",
    show_default=True,
    help="Generated mesh sizes in triangles when no MESH is given; add 1M for the large set (about a minute more on 2 cores).",
)
@click.option(
    "--families",
    default=None,
    help="Generated families to use (default all): sphere,torus,plane-aniso,plane-shear,cylinder-stretch.",
)
@click.option(
    "--repeats",
    type=click.IntRange(1, 100),
    default=3,
    show_default=True,
    help="Timed runs per mesh and method, fastest reported (1M-triangle meshes run once).",
)
@click.option(
    "--chart",
    type=click.Path(dir_okay=False, path_type=str),
    help="Write a speed-against-accuracy chart (.png, .svg, .pdf; needs matplotlib).",
)
@json_option("Print the rows as JSON on stdout (the table goes to stderr).")
@quiet_option("No progress or table on stderr.")
def bench(meshes, method, weight, sizes, families, repeats, chart, as_json, quiet):
    """Time every tangent method and measure its accuracy, to pick one for your assets.

    Without MESH, bakes generated meshes (UV sphere, torus, planes with anisotropic and sheared
    UVs, a cylinder with stretched UVs) at each --sizes and compares with their analytic
    tangents. With MESH files (any format bake reads), compares every method per corner with
    --method mikktspace, the basis MikkTSpace bakers (Substance, Marmoset, xNormal, Blender) use.
    Times are of the tangent stage alone, in this process.

    \b
    Example:
      tangentbake bench --chart speed-accuracy.png
      tangentbake bench --sizes 10k,100k,1M --method exact,mikktspace --json > bench.json
      tangentbake bench model.glb other.obj --weight angle
    """
    from .metrics import configurations
    from .suite import FAMILIES, parse_size, run_generated, run_meshes

    # every option and file is checked before any work starts
    chosen = configurations(list(method or METHODS), list(weight or WEIGHTS))
    size_list = [parse_size(part) for part in sizes.split(",") if part.strip()]
    if not size_list:
        raise OptionsError("--sizes: give at least one size, e.g. 10k")
    family_list = _choices(families, tuple(FAMILIES), "--families") if families else None
    if meshes and (families or sizes != "10k,100k"):
        raise OptionsError("--sizes and --families apply to generated meshes; leave them out when MESH files are given")
    for path in meshes:
        if not os.path.exists(path):
            raise InputError(path, "file not found")
        if os.path.isdir(path):
            raise InputError(path, "is a directory, not a mesh file")
    if chart:
        if os.path.splitext(chart)[1].lower() not in CHART_FORMATS:
            raise OutputError(f"{chart}: chart format must be one of {', '.join(CHART_FORMATS)}")
        folder = os.path.dirname(os.path.abspath(chart))
        if not os.path.isdir(folder):
            raise OutputError(f"{chart}: folder {folder} does not exist")
        from .chart import require_matplotlib

        require_matplotlib()

    terminal = sys.stderr.isatty()  # a row's line as it is measured: for a person watching, never in a log

    def progress(row):
        if not quiet and terminal:
            click.echo(
                f"  {row['mesh']} {row['triangles']:,} {row['configuration']}: {row['seconds'] * 1e3:.1f} ms, "
                f"p99 {_format(row['p99'])}°",
                err=True,
            )

    if meshes:
        rows = run_meshes(meshes, chosen, repeats, progress)
    else:
        rows = run_generated(chosen, size_list, family_list, repeats, progress)
    if chart:
        from .chart import speed_accuracy

        try:
            speed_accuracy(rows, chart)
        except OSError as error:
            raise OutputError(f"{chart}: cannot write the chart: {error.strerror or error}") from None

    if as_json:
        click.echo(json.dumps({"rows": _json_safe(rows), "chart": chart}, indent=2))
        if not quiet:
            click.echo(table(rows), err=True)
    else:
        click.echo(table(rows))
    if chart and not quiet:
        click.echo(f"wrote {chart}", err=True)
