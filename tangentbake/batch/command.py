"""``tangentbake batch``: the click command over batch.runner."""

from __future__ import annotations

import json
import re
import signal
import sys
from pathlib import Path

import click
from click.core import ParameterSource

from ..bake.options import default
from ..cli_options import (
    BAKE_OPTION_NAMES,
    CONTEXT,
    bake_options,
    choice_option,
    fail,
    filter_options,
    jobs_option,
    map_options,
    output_folders,
    output_option,
    quiet_option,
)
from ..errors import OptionsError, TangentbakeError
from ..report.output import (
    check_report_path,
    control_options,
    output_format_option,
    parse_severities,
    report_option,
    resolve_format,
)
from .config import BATCH_TYPES, CONFIG_NAME, MAP_TYPES, config_file, merge_options
from .runner import BatchOptions, default_jobs, run_batch
from .walk import OUTPUT_FORMATS, parse_shard

# click parameter of each [batch] key, where the names differ
_PARAMETER = {"format": "fmt"}


def _given(ctx: click.Context, name: str) -> bool:
    return ctx.get_parameter_source(name) not in (ParameterSource.DEFAULT, ParameterSource.DEFAULT_MAP, None)


class _Interrupts:
    """SIGINT/SIGTERM: hand out no more files, stop the running ones (their workers get SIGTERM and
    remove their temporary files), record what finished, compact the manifest, exit 128 + signal.
    A second Ctrl-C raises KeyboardInterrupt at once."""

    def __init__(self):
        self.signal = None
        self._previous = {}

    def __enter__(self):
        for number in (signal.SIGINT, signal.SIGTERM):
            self._previous[number] = signal.signal(number, self._handle)
        return self

    def _handle(self, number, frame):
        if self.signal is not None and number == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl-C: stop now
        self.signal = number

    def __exit__(self, *exc):
        for number, handler in self._previous.items():
            signal.signal(number, handler)

    def __call__(self) -> bool:
        return self.signal is not None


@click.command(context_settings=CONTEXT)
@click.argument("src_dir", type=click.Path(file_okay=False, path_type=str))
@output_option("Output folder; mirrors SRC_DIR's tree.", folder=True, dest="out_dir")
@bake_options
@filter_options(
    "Only files matching (repeatable; default: every format bake reads). '**' spans folders.", "Skip files matching (repeatable)."
)
@choice_option(
    "--format",
    OUTPUT_FORMATS,
    default(BatchOptions, "format"),
    "Output format: glb, or gltf (.gltf + .bin, textures copied beside).",
    dest="fmt",
)
@click.option("--validate", is_flag=True, help="Also validate each output and its normal maps; errors fail the file.")
@jobs_option("Worker processes [default: one per CPU].", value=default(BatchOptions, "jobs"))
@click.option(
    "--timeout",
    type=click.FloatRange(0, min_open=True),
    metavar="SECONDS",
    help="Fail a file that takes longer (its worker is stopped) [default: no limit].",
)
@click.option("--max-memory", metavar="SIZE", help="Address-space limit per worker, e.g. 4G; a file over it fails.")
@click.option(
    "--max-tasks-per-child",
    type=click.IntRange(1),
    default=default(BatchOptions, "max_tasks_per_child"),
    show_default=True,
    help="Replace each worker after this many files.",
)
@click.option("--force", is_flag=True, help="Redo unchanged files too.")
@click.option(
    "--prune",
    is_flag=True,
    help="Delete outputs whose input is gone from SRC_DIR (otherwise only reported); files the filters leave out are kept.",
)
@click.option("--rehash", is_flag=True, help="Hash every input, even those whose size and mtime are unchanged.")
@click.option("--shard", metavar="K/N", help="Only shard K of N (1-based, stable by path hash), for CI matrices.")
@click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False, path_type=str),
    help=f"Configuration file [default: SRC_DIR/{CONFIG_NAME} if present].",
)
@click.option("--scheduler", metavar="tcp://HOST:PORT", help="Run the files on this Dask distributed scheduler.")
@click.option(
    "--bake-maps",
    is_flag=True,
    default=None,
    help="Bake the normal map of each NAME_high.* onto NAME_low.* (as bake-map --mesh-out): "
    "NAME_normal.png and NAME.glb; the other meshes are baked as usual.",
)
@map_options(prefix="--bake-maps: ", depths=("8", "16"))
@report_option("Write the report (in --output-format; default the NDJSON records, sorted by path) here instead of to stdout.")
@output_format_option(
    help="Report format: jsonl (one record a line, the summary last; the default), json, text, junit, sarif, github, gitlab."
)
@click.option("--json", "as_json", is_flag=True, help="The report as one JSON document: --output-format json.")
@control_options
@click.option(
    "--html",
    "html_path",
    type=click.Path(dir_okay=False, path_type=str),
    metavar="FILE.html",
    help="Also write a self-contained HTML report (counts, a chart of the findings, a filterable table), "
    "with each asset's preview, --verify heat map and normal map in FILE_files/.",
)
@click.option(
    "--preview-size",
    type=click.IntRange(0, 1024),
    default=128,
    show_default=True,
    help="--html: pixels of each asset's preview and heat map (0: a report without images).",
)
@quiet_option("No progress bar, failure lines or summary on stderr.")
@click.pass_context
def batch(
    ctx,
    src_dir,
    out_dir,
    force,
    prune,
    rehash,
    shard,
    config_path,
    scheduler,
    report_path,
    output_format,
    as_json,
    select,
    ignore,
    severity_overrides,
    max_findings,
    html_path,
    preview_size,
    quiet,
    **merged_with_config,
):
    """Bake every mesh under SRC_DIR into OUT_DIR, in parallel and incrementally.

    Mirrors the tree (same relative paths, .glb or .gltf). Writes one NDJSON record per file
    (stdout, or --report) and a summary line on stderr. Unchanged files are skipped using a
    manifest in OUT_DIR; outputs are written atomically, so an interrupted run is simply run
    again. Exit 0: every file succeeded; 1: some failed; 2: usage error.

    \b
    Example:
      tangentbake batch assets/ -o build/assets --jobs 8 --report build/bake.json
      tangentbake batch assets/ -o out --include 'characters/**' --include 'props/**' --weight area --shard 2/2
      tangentbake batch assets/ -o out --scheduler tcp://10.0.0.5:8786
    """
    # The bake, [batch] and map options are merged with the configuration file (merge_options)
    # before anything reads them: they arrive in merged_with_config, under their parameter names.
    cli = {
        key: merged_with_config[_PARAMETER.get(key, key)] for key in (*BATCH_TYPES, *BAKE_OPTION_NAMES, *MAP_TYPES, "bake_maps")
    }
    given = {key for key in cli if _given(ctx, _PARAMETER.get(key, key))}
    if "samples" in given:
        cli["samples"] = int(cli["samples"])
    report_format = resolve_format(output_format, as_json, "jsonl")
    merged = merge_options(cli, given, config_file(src_dir, config_path))
    stray = [key for key in MAP_TYPES if key in given]
    if stray and not merged.bake_maps:
        raise OptionsError(f"--{stray[0]} is a bake-map option: it needs --bake-maps (or bake_maps = true in [batch])")
    options = BatchOptions(
        **{**merged.batch, "jobs": merged.batch["jobs"] or default_jobs()},
        force=force,
        prune=prune,
        rehash=rehash,
        shard=parse_shard(shard),
        scheduler=scheduler,
        bake_maps=merged.bake_maps,
    )
    validate_settings = None
    if options.validate:
        from .validation import validate_settings as check

        validate_settings = _with_control(check(), merged.config, select, ignore, severity_overrides, max_findings)
    elif select or ignore or severity_overrides or max_findings is not None:
        raise OptionsError("--select, --ignore, --severity and --max-findings act on --validate's findings: they need --validate")
    if scheduler:
        from .cluster import import_distributed

        import_distributed()  # a missing extra is a usage error before any work
    check_report_path(report_path)  # a missing folder is created; one that cannot be is refused before any work
    check_report_path(html_path)
    if html_path is None and _given(ctx, "preview_size"):
        raise OptionsError("--preview-size is an --html option: it needs --html FILE.html")
    with output_folders(report_path, html_path):  # created as OUT_DIR is (removed again if the run cannot start)
        _run(src_dir, out_dir, options, merged, validate_settings, report_path, report_format, html_path, preview_size, quiet)


def _run(src_dir, out_dir, options, merged, validate_settings, report_path, report_format, html_path, preview_size, quiet):
    from .progress import Progress

    progress = Progress(0, sys.stderr, enabled=not quiet)
    if quiet:
        progress.message = lambda text: None
    else:
        progress.message = _one_prefix(progress.message)

    def emit(record):
        if report_path is None and report_format == "jsonl":  # records stream as files finish
            click.echo(json.dumps(record, separators=(",", ":"), ensure_ascii=False))

    with _Interrupts() as interrupts:
        try:
            result = run_batch(
                src_dir,
                out_dir,
                options,
                merged.bake,
                merged.config,
                maps=merged.maps,
                validate_settings=validate_settings,
                emit=emit,
                progress=progress,
                should_stop=interrupts,
            )
        except TangentbakeError as error:
            progress.close()
            fail(error)
    progress.close()
    summary = result.summary
    if interrupts.signal is not None:
        summary["exit_code"] = 128 + interrupts.signal
    if report_path is None:
        if report_format == "jsonl":
            click.echo(json.dumps(summary, separators=(",", ":"), ensure_ascii=False))
        else:
            from ..report.formats import colour_enabled, colourize

            text = render_report(report_format, result.records, summary)
            coloured = report_format == "text" and colour_enabled(sys.stdout)  # a terminal, never with NO_COLOR
            click.echo(colourize(text) if coloured else text, nl=False, color=coloured or None)
    else:
        _write_report(Path(report_path), result.records, summary, report_format)
    if html_path:
        from .previews import write_batch_html

        write_batch_html(html_path, result, src_dir, out_dir, options, preview_size, progress.message)
    if not quiet:
        from ..report.formats import colour_enabled, colourize

        line, coloured = _summary_line(summary), colour_enabled(sys.stderr)
        click.echo(colourize(line) if coloured else line, err=True, color=coloured or None)
    sys.exit(summary["exit_code"])


_FAILURE = re.compile(r"tangentbake: ([a-z_]+): ")


def _one_prefix(message):
    """``message`` with a file's failure line (``tangentbake: CODE: ...`` from the runner) given
    the one error prefix every command prints, ``tangentbake: error: ...``, its code kept at
    the end when it says more than "input"."""

    def write(text: str) -> None:
        found = _FAILURE.match(text)
        if found and found.group(1) not in ("error", "warning", "carried"):
            code = found.group(1)
            text = f"tangentbake: error: {text[found.end() :]}" + ("" if code == "input" else f" [{code}]")
        message(text)

    return write


def _with_control(settings: dict, config, select, ignore, severity_overrides, max_findings) -> dict:
    """--validate's settings with the finding control of [validate] and the command line (and the
    table's convention and thresholds), which the workers apply; only what is set joins them, so
    the manifest's options hash of a run without any is what it was."""
    from ..report.control import FindingControl, split_codes
    from ..validate.options import CONVENTION_CODES, Thresholds

    table = config.validate
    root = None if config.path is None else config.path.parent
    control = FindingControl.from_table(table, root=root).merged(
        select=split_codes(select),
        ignore=split_codes(ignore),
        severity=parse_severities(severity_overrides),
        max_findings=max_findings,
    )
    settings = dict(settings)
    if "green" in table:
        settings["convention"] = CONVENTION_CODES.get(table["green"], table["green"])
    if "thresholds" in table:
        settings["thresholds"] = Thresholds().with_values(table["thresholds"]).as_dict()
    if not control.empty:
        settings["control"] = control.as_dict()
    return settings


def render_report(fmt: str, records: list, summary: dict) -> str:
    """The batch report in one of tangentbake.report.formats.FORMATS."""
    from ..report import cases, formats

    if fmt == "jsonl":
        return cases.batch_jsonl(records, summary)
    if fmt == "json":
        return cases.batch_json(records, summary)
    if fmt == "text":
        return cases.batch_text(records, summary)
    return formats.render(fmt, cases.batch_run(records, summary))


def _write_report(path: Path, records: list, summary: dict, fmt: str = "jsonl") -> None:
    from ..report.output import write_report

    write_report(path, render_report(fmt, records, summary))


def _summary_line(s: dict) -> str:
    parts = [f"{s['ok']} ok", f"{s['failed']} failed", f"{s['skipped']} skipped"]
    if s["orphaned"]:
        parts.append(f"{s['orphaned']} orphaned outputs (use --prune)")
    if s["pruned"]:
        parts.append(f"{s['pruned']} pruned")
    if s["unselected"]:
        # Files of earlier runs the filters leave out: not checked, their outputs left as they are.
        parts.append(f"{s['unselected']} not selected (left as they were)")
    if s.get("unpaired"):
        parts.append(f"{s['unpaired']} unpaired")
    rate = f", {s['files_per_second']:.1f} files/s" if s["tasks"] and s["files_per_second"] else ""
    where = f" on {s['scheduler']}" if s["scheduler"] else f", {s['jobs']} jobs"
    pairs = f" ({s['pairs']} pair{'s' if s['pairs'] != 1 else ''})" if "pairs" in s else ""
    line = f"batch: {s['files']} files{pairs}: {', '.join(parts)}; {s['seconds']:.2f} s{rate}{where}"
    if s["interrupted"]:
        line += f"; interrupted, {s['not_run']} not finished (run again to finish)"
    return line
