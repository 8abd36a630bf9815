"""Reports for CI: the output formats validate and batch share (formats.py), finding control
(control.py: select, ignore, per-path ignores, severity overrides, a per-file cap, and the
configuration files they are read from) and the JSON Schemas of the project's own JSON reports
(tangentbake/schemas/, :func:`schema`)."""

from __future__ import annotations

import json

SCHEMAS = (
    "validate-report",
    "validate-jsonl",
    "batch-record",
    "batch-summary",
    "batch-report",
    "bake-summary",
    "convert-summary",
)


def schema(name: str) -> dict:
    """The JSON Schema ``tangentbake/schemas/NAME.json`` shipped with the package."""
    if name not in SCHEMAS:
        raise KeyError(f"no schema {name!r} (known: {', '.join(SCHEMAS)})")
    from importlib import resources  # lazy: 20 ms of start-up every command paid

    return json.loads(resources.files("tangentbake").joinpath("schemas", f"{name}.json").read_text("utf-8"))
