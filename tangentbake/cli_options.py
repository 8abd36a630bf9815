"""Click option decorators shared by several commands.

``bake`` and ``batch`` take the same bake options; defining them once here (defaults read from
the option dataclasses) means the two commands, and the library, cannot drift apart.
"""

from __future__ import annotations

import click

from .options import METHODS, UNWRAP_MODES, WEIGHTS, BakeOptions, IngestOptions, TangentOptions, default

# Parameter names the decorator adds, in the order they appear in --help.
BAKE_OPTION_NAMES = ("method", "weight", "crease", "unwrap", "overwrite")

_BAKE_OPTIONS = (
    click.option(
        "--method",
        type=click.Choice(METHODS),
        default=default(TangentOptions, "method"),
        show_default=True,
        help="Tangent method: exact edge/UV-determinant, mikktspace (matches MikkTSpace bakers), or the original tutorial's seed variant.",
    ),
    click.option(
        "--weight",
        type=click.Choice(WEIGHTS),
        default=default(TangentOptions, "weight"),
        show_default=True,
        help="Per-vertex accumulation weight of each incident triangle.",
    ),
    click.option(
        "--crease",
        type=click.FloatRange(0, 180),
        default=default(IngestOptions, "crease"),
        help="When normals are computed: faces meeting at more than this angle (degrees) keep hard "
        "edges. Default: 60, and 0 (flat) for glTF, whose spec shades primitives without normals flat.",
    ),
    click.option(
        "--unwrap",
        type=click.Choice(UNWRAP_MODES),
        default=default(IngestOptions, "unwrap"),
        show_default=True,
        help="UV unwrapping with xatlas: auto (only primitives without UVs), always, never.",
    ),
    click.option(
        "--overwrite",
        is_flag=True,
        default=default(BakeOptions, "overwrite"),
        help="Replace TANGENT data already in the input (kept by default).",
    ),
)


def bake_options(command):
    """Add --method, --weight, --crease, --unwrap and --overwrite to a click command."""
    # click lists options in the order their decorators appear top to bottom, i.e. the reverse
    # of the order they are applied in.
    for option in reversed(_BAKE_OPTIONS):
        command = option(command)
    return command


def build_bake_options(method, weight, crease, unwrap, overwrite) -> BakeOptions:
    """The BakeOptions the decorated parameters describe (raises OptionsError when out of range)."""
    return BakeOptions(
        ingest=IngestOptions(crease=crease, unwrap=unwrap),
        tangents=TangentOptions(method=method, weight=weight),
        overwrite=overwrite,
    )
