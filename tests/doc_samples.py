"""The sample outputs shown in docs/, made by running the tool (never typed by hand).

Each sample has a NAME; a docs page shows it in the fenced block after ``<!-- sample: NAME -->``.
``generate(name, folder)`` runs the commands behind it in an example folder
(doc_examples.make_example_folder) and returns the block's text; tests/tools/make_doc_samples.py
writes the results into the pages, and tests/test_doc_examples.py checks that every page still
shows what a fresh run prints, except for the values that change from run to run (times, memory,
file times), which ``comparable`` masks.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

# Keys whose values differ between two runs of the same command: times, memory, file times.
VOLATILE_KEYS = {
    "timings",
    "seconds",
    "plan_seconds",
    "run_seconds",
    "files_per_second",
    "first_result_seconds",
    "steady_files_per_second",
    "peak_rss_mb",
    "peak_worker_rss_mb",
    "workers_started",
    "stat",
    "outputs",
}
# In text samples: a duration, a rate.
VOLATILE_TEXT = re.compile(r"\d+(?:\.\d+)? (s|files/s)\b")


def _run(folder: Path, *args: str, expect: int = 0) -> subprocess.CompletedProcess:
    env = dict(os.environ, TANGENTBAKE_NATIVE=os.environ.get("TANGENTBAKE_NATIVE", "1"))
    result = subprocess.run([sys.executable, "-m", "tangentbake.cli", *args], cwd=folder, capture_output=True, text=True, env=env)
    assert result.returncode == expect, (args, result.returncode, result.stderr[-2000:])
    return result


def pretty_json(value, width: int = 100, indent: int = 0, lead: int = 0) -> str:
    """JSON for reading: a value that fits the line stays on it; a bigger object or list of
    plain values is packed into lines of at most ``width`` characters, one of objects or lists
    gets a line per member. Still valid JSON."""
    flat = json.dumps(value)
    if not isinstance(value, (dict, list)) or indent + lead + len(flat) <= width or not value:
        return flat
    pad = " " * (indent + 2)
    if isinstance(value, dict):
        members = [(f"{json.dumps(key)}: ", item) for key, item in value.items()]
        opening, closing = "{", "}"
    else:
        members = [("", item) for item in value]
        opening, closing = "[", "]"
    plain = all(not isinstance(item, (dict, list)) for _, item in members)
    pieces = []
    for i, (key, item) in enumerate(members):
        comma = "," if i < len(members) - 1 else ""
        pieces.append(key + (json.dumps(item) if plain else pretty_json(item, width, indent + 2, len(key))) + comma)
    lines = []
    if plain:
        current = ""
        for piece in pieces:
            if current and len(pad) + len(current) + 1 + len(piece) > width:
                lines.append(current)
                current = piece
            else:
                current = f"{current} {piece}" if current else piece
        lines.append(current)
    else:
        lines = pieces
    return opening + "\n" + "\n".join(pad + line for line in lines) + "\n" + " " * indent + closing


# --- the samples ----------------------------------------------------------------------------


def _bake_json(folder: Path) -> str:
    result = _run(folder, "bake", "fixtures/Spot/spot_triangulated.obj", "-o", "spot.glb", "--json", "-q")
    return pretty_json(json.loads(result.stdout)) + "\n"


def _bake_errors(folder: Path) -> str:
    errors = folder / "errors"
    if errors.exists():
        shutil.rmtree(errors)
    errors.mkdir()
    glb = (folder / "model.glb").read_bytes()
    (errors / "model.glb").write_bytes(glb[:5000])
    gltf = json.loads((folder / "scene.gltf").read_text(encoding="utf-8"))
    gltf["buffers"][0]["uri"] = "../secret.bin"
    (errors / "scene.gltf").write_text(json.dumps(gltf), encoding="utf-8")
    obj = (folder / "mesh.obj").read_text(encoding="utf-8").splitlines()
    first_vertex = next(i for i, line in enumerate(obj) if line.startswith("v "))
    obj[first_vertex] = "v nan 0 0"
    (errors / "mesh.obj").write_text("\n".join(obj) + "\n", encoding="utf-8")
    lines = []
    for name in ("model.glb", "scene.gltf", "mesh.obj"):
        result = _run(errors, "bake", name, "-o", "out.glb", expect=2)
        assert not (errors / "out.glb").exists()
        lines.append(result.stderr.strip())
    return "\n".join(lines) + "\n"


def _batch_run(folder: Path) -> dict:
    """One batch run over the example tree (cached per folder): its summary line, records and
    manifest."""
    cache = folder / ".batch-sample.json"
    if cache.exists():
        return json.loads(cache.read_text(encoding="utf-8"))
    out = folder / "sample-build"
    if out.exists():
        shutil.rmtree(out)
    out.mkdir()
    result = _run(folder, "batch", "assets", "-o", "sample-build/assets", "--jobs", "2", "--report", "sample-build/bake.json")
    records = [json.loads(line) for line in (out / "bake.json").read_text(encoding="utf-8").splitlines()]
    manifest = json.loads((out / "assets" / ".tangentbake-manifest.json").read_text(encoding="utf-8"))
    data = {"line": result.stderr.strip().splitlines()[-1], "records": records, "manifest": manifest}
    cache.write_text(json.dumps(data), encoding="utf-8")
    return data


def _batch_line(folder: Path) -> str:
    return _batch_run(folder)["line"] + "\n"


def _batch_file_record(folder: Path) -> str:
    record = next(r for r in _batch_run(folder)["records"] if r.get("path") == "props/crate.obj")
    return pretty_json(record) + "\n"


def _batch_summary_record(folder: Path) -> str:
    return pretty_json(next(r for r in _batch_run(folder)["records"] if r.get("type") == "summary")) + "\n"


def _batch_manifest_entry(folder: Path) -> str:
    manifest = _batch_run(folder)["manifest"]
    entries = manifest.get("entries", manifest)
    return pretty_json(entries["food/Avocado.gltf"]) + "\n"


SAMPLES = {
    "bake-json": _bake_json,
    "bake-errors": _bake_errors,
    "batch-line": _batch_line,
    "batch-file-record": _batch_file_record,
    "batch-summary-record": _batch_summary_record,
    "batch-manifest-entry": _batch_manifest_entry,
}


def generate(name: str, folder: Path) -> str:
    return SAMPLES[name](folder)


def _mask(value):
    if isinstance(value, dict):
        # dropped rather than blanked: batch leaves a file's stat out while it is younger than
        # its racy-time window, so even the key's presence varies
        return {key: _mask(item) for key, item in value.items() if key not in VOLATILE_KEYS}
    if isinstance(value, list):
        return [_mask(item) for item in value]
    return value


def comparable(text: str):
    """What must be equal between a page's sample and a fresh run: the JSON with its volatile
    members masked, or the text with its durations and rates masked."""
    try:
        return _mask(json.loads(text))
    except json.JSONDecodeError:
        return VOLATILE_TEXT.sub(lambda m: "<n> " + m.group(1), text)
