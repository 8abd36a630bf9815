"""``batch --html``: a small preview, its --verify heat map and the normal map of every asset.

The parent plans one task per asset (``kind: "preview"``), the pool's workers run
``preview_task`` (preview_worker.py: render_preview of tangentbake.preview with ``verify=True``, and the first
normal map of the glTF cut down to a thumbnail), and the report links the files. What is
previewed is the baked output where there is one (ok and unchanged files), else the input (a
failed file: what was refused is what the lead wants to see).

Files go into the report's folder (``REPORT_files/``) under a name that holds a digest of what
decides their bytes (the input's hash, the bake options, which file is drawn, the size and the
tool version), beside a ``.json`` sidecar written last: a later report of an unchanged tree
renders nothing again, and files of an earlier state of an asset are removed. Renders are
deterministic, so the same tree gives the same image bytes on every machine.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from .. import __version__
from .hashing import blake2b

PREVIEW_FORMAT = 1  # bumped when what a preview task draws changes
SUFFIXES = (".preview.png", ".preview-heat.png", ".normal.png", ".json")
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def folder_of(report: Path) -> Path:
    """The folder the report's images are written into, beside the report."""
    return report.with_name(report.stem + "_files")


def _drawn(record: dict, source: Path, output: Path) -> Path | None:
    """The file a record's preview draws, or None (nothing to draw: orphans, unpaired, no path)."""
    status = record.get("status")
    if status in ("ok", "skipped") and record.get("output"):
        candidate = output / record["output"]
        if candidate.is_file():
            return candidate
    if status in ("ok", "skipped", "failed") and record.get("path"):
        candidate = source / record["path"]
        if candidate.is_file():
            return candidate
    return None


def stem_of(record: dict, drawn: Path, size: int, source: Path) -> str:
    """File stem of a record's preview files: its path made safe, and a digest of what decides the bytes."""
    where = "input" if drawn.is_relative_to(source) else "output"
    key = {
        "path": record["path"],
        "drawn": where,
        "input_hash": record.get("input_hash"),
        "options": record.get("options"),
        "size": size,
        "tool": __version__,
        "task": PREVIEW_FORMAT,
    }
    if record.get("input_hash") is None:
        stat = drawn.stat()
        key["stat"] = [stat.st_size, stat.st_mtime_ns]
    digest = blake2b(json.dumps(key, sort_keys=True).encode("utf-8"), digest_size=8).hexdigest()
    safe = _UNSAFE.sub("_", record["path"]).strip("._")[-60:] or "asset"
    return f"{safe}-{digest}"


def plan(records: list, source, output, report: Path, size: int) -> tuple[list, dict]:
    """(tasks still to render, {record path: stem}) for the records that have something to draw."""
    source, output = Path(source).resolve(), Path(output).resolve()
    folder = folder_of(report)
    tasks, stems = [], {}
    for record in records:
        if record.get("type") not in ("file", "pair"):
            continue
        drawn = _drawn(record, source, output)
        if drawn is None:
            continue
        stem = stem_of(record, drawn, size, source)
        stems[record["path"]] = stem
        if not (folder / f"{stem}.json").is_file():
            tasks.append(
                {
                    "kind": "preview",
                    "relative": record["path"],
                    "source": str(drawn),
                    "folder": str(folder),
                    "stem": stem,
                    "size": size,
                }
            )
    return tasks, stems


def collect(stems: dict, report: Path) -> dict:
    """{record path: the report's view of its images} from the sidecars; removes the folder's
    preview files no record names any more (only files of this module's naming)."""
    folder = folder_of(report)
    assets = {}
    keep = set()
    for path, stem in stems.items():
        sidecar = folder / f"{stem}.json"
        try:
            info = json.loads(sidecar.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        keep.add(sidecar.name)
        entry = {"error": info.get("error"), "verify": info.get("verify"), "sizes": info.get("sizes", {})}
        for role in ("preview", "heat", "normal"):
            name = info.get(role)
            if name:
                keep.add(name)
                entry[role] = f"{folder.name}/{name}"
        assets[path] = entry
    if folder.is_dir():
        for item in folder.iterdir():
            if item.is_file() and item.name.endswith(SUFFIXES) and item.name not in keep:
                item.unlink(missing_ok=True)
    return assets


def render_all(records: list, source, output, report: Path, size: int, jobs: int, timeout=None, max_memory: int = 0) -> dict:
    """Render what is missing on a local pool of ``jobs`` workers; returns collect()'s dict."""
    tasks, stems = plan(records, source, output, report, size)
    if tasks:
        from .pool import LocalPool

        folder_of(report).mkdir(exist_ok=True)
        failures = {}

        def on_result(task, result):
            if result.get("status") != "ok":  # a crash or timeout of the worker: said in the report
                failures[task["relative"]] = (result.get("error") or {}).get("message", "preview failed")

        LocalPool(jobs, timeout, max_memory).run(tasks, on_result)
        assets = collect(stems, report)
        for path, message in failures.items():
            assets.setdefault(path, {"error": message, "verify": None})
        return assets
    return collect(stems, report)


def write_batch_html(html_path, result, source, output, options, size: int, message=lambda text: None) -> Path:
    """``batch --html``: render the previews still missing (none when the batch was interrupted),
    then write the page (tangentbake.report.html) with the records, the summary and the images."""
    try:
        return _write_batch_html(html_path, result, source, output, options, size, message)
    except OSError as error:
        from ..errors import OutputError

        raise OutputError(f"{error.filename or html_path}: cannot write the HTML report: {error.strerror or error}") from None


def _write_batch_html(html_path, result, source, output, options, size: int, message) -> Path:
    from ..report.html import write_html

    report = Path(html_path).resolve()
    if size > 0:
        if result.summary.get("interrupted"):
            _, stems = plan(result.records, source, output, report, size)
            assets = collect(stems, report)
        else:
            tasks, _ = plan(result.records, source, output, report, size)
            if tasks:
                message(f"batch: rendering {len(tasks)} preview{'s' if len(tasks) != 1 else ''} for {report.name}")
            assets = render_all(result.records, source, output, report, size, options.jobs, options.timeout, options.max_memory)
    else:
        assets = {}
    return write_html(report, result.records, result.summary, assets=assets)
