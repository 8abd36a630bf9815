"""Running `tangentbake batch` from the tests: in-process (CliRunner) or as a real process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from click.testing import CliRunner

from tangentbake.cli import main

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Run:
    exit_code: int
    records: list
    summary: dict
    stderr: str

    def by_path(self) -> dict:
        return {r["path"]: r for r in self.records}

    def with_status(self, status: str) -> list:
        return sorted(r["path"] for r in self.records if r["status"] == status)


def parse(stdout: str) -> tuple[list, dict]:
    lines = [json.loads(line) for line in stdout.splitlines() if line.strip()]
    assert lines and lines[-1]["type"] == "summary", stdout[-500:]
    return lines[:-1], lines[-1]


def batch(*args) -> Run:
    """Run `tangentbake batch ARGS` in-process; the NDJSON records come from stdout."""
    result = CliRunner().invoke(main, ["batch", *map(str, args)], catch_exceptions=False)
    records, summary = parse(result.stdout)
    return Run(result.exit_code, records, summary, result.stderr)


def batch_process(*args, env: dict | None = None, **popen) -> subprocess.Popen:
    """Start `python -m tangentbake batch ARGS` as its own process (for signals and kill -9), in
    ENV (default: this process's environment)."""
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return subprocess.Popen(
        [sys.executable, "-m", "tangentbake", "batch", *map(str, args)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )


def output_files(out: Path) -> dict[str, bytes]:
    """Every visible file under OUT, as {relative: bytes}.

    Hidden names are the batch's own: its manifest, journal and locks, and after a kill the
    temporaries of writes that never finished (removed by the next run). Outputs are never
    hidden (the walk skips hidden inputs).
    """
    found = {}
    for path in sorted(out.rglob("*")):
        relative = path.relative_to(out)
        if path.is_file() and not any(part.startswith(".") for part in relative.parts):
            found[relative.as_posix()] = path.read_bytes()
    return found
