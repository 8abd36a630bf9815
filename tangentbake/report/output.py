"""The command-line side of reports: --output-format / --json / --report and the finding-control
options, defined once for every command that takes them, and where a report goes."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import OptionsError


def output_format_option(formats=None, default=None, help: str | None = None):
    """--output-format FORMAT (``output_format``; None when not given, so --json can stand in);
    ``formats`` defaults to every report format (report.formats, imported only then: bake's and
    bake-map's summaries never need the report writers)."""
    if formats is None:
        from .formats import FORMATS as formats
    shown = f" [default: {default}]" if default else ""
    return click.option(
        "--output-format",
        "output_format",
        type=click.Choice(formats),
        default=None,
        help=help or f"Report format: {', '.join(formats)}{shown}.",
    )


def resolve_format(output_format, as_json: bool, default: str) -> str:
    """--json is --output-format json; the two may be given together only when they agree."""
    if as_json:
        if output_format not in (None, "json"):
            raise OptionsError(
                f"--json and --output-format {output_format} contradict each other (--json is --output-format json)"
            )
        return "json"
    return output_format or default


def report_option(help: str, metavar: str = "FILE"):
    return click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=str), metavar=metavar, help=help)


def check_report_path(report_path) -> None:
    """Refuse, before any work, a --report that cannot be a file: one inside a file, or a folder.
    A missing folder is no error: write_report creates it, as batch creates OUT_DIR."""
    if not report_path:
        return
    path = Path(report_path).resolve()
    if path.is_dir():
        raise OptionsError(f"{report_path}: is a folder, not a report file")
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise OptionsError(f"{report_path}: {folder} is not a folder")


def write_report(report_path, text: str) -> None:
    """``text`` into ``report_path`` atomically (a temporary file renamed into place), its
    missing folders created; an error names ``report_path``, never the temporary file."""
    from ..batch.manifest import write_atomic
    from ..cli_options import output_folders
    from ..errors import OutputError

    try:
        with output_folders(report_path):  # the report's folder, made as batch makes OUT_DIR (gone again on failure)
            write_atomic(Path(report_path), text.encode("utf-8"))
    except OutputError as error:  # named as given, never the temporary file's name
        raise OutputError(f"{report_path}: cannot write the report: {getattr(error, 'reason', error)}") from None


def control_options(command):
    """--select, --ignore (code prefixes, comma-separated or repeated), --severity CODE=LEVEL,
    --max-findings N."""
    options = (
        click.option(
            "--select",
            multiple=True,
            metavar="CODES",
            help="Report only finding codes starting with these prefixes (comma-separated, repeatable; "
            "replaces the configuration's select).",
        ),
        click.option(
            "--ignore",
            multiple=True,
            metavar="CODES",
            help="Drop finding codes starting with these prefixes, e.g. --ignore NORMALMAP_GREEN (comma-separated, "
            "repeatable; added to the configuration's ignore).",
        ),
        click.option(
            "--severity",
            "severity_overrides",
            multiple=True,
            metavar="CODE=LEVEL",
            help="Report codes starting with CODE at LEVEL (error, warning, info); repeatable. Decides the exit code.",
        ),
        click.option(
            "--max-findings",
            type=click.IntRange(min=0),
            default=None,
            metavar="N",
            help="At most N findings per file in the report, the most severe first (all still counted; 0: no cap).",
        ),
    )
    for option in reversed(options):
        command = option(command)
    return command


def parse_severities(pairs) -> list[tuple[str, str]]:
    out = []
    for pair in pairs:
        code, sep, level = pair.partition("=")
        if not sep or not code.strip():
            raise OptionsError(f"--severity expects CODE=LEVEL, got {pair!r}")
        out.append((code.strip(), level.strip().lower()))
    return out


SUMMARY_FORMATS = ("text", "json", "jsonl")


def summary_format_option(schema: str):
    """--output-format text|json|jsonl for a command that prints one summary (bake, bake-map,
    convert): text on stderr (the default), json indented on stdout, jsonl one line on stdout.
    ``schema``: the JSON Schema of the summary, named in --help."""
    return click.option(
        "--output-format",
        "output_format",
        type=click.Choice(SUMMARY_FORMATS),
        default=None,
        help=f"The summary: text (on stderr, the default), json (indented, on stdout; schema {schema}) or jsonl (one line on stdout).",
    )


def emit_summary(summary: dict, output_format, as_json: bool, quiet: bool, lines) -> None:
    """Print a command's summary in the format asked (--json is --output-format json)."""
    import json

    from ..cli_options import print_summary

    fmt = resolve_format(output_format, as_json, "text")
    if fmt == "jsonl":
        click.echo(json.dumps(summary, separators=(",", ":"), ensure_ascii=False))
    print_summary(summary, fmt == "json", quiet, lines)
