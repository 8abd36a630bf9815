"""Every documented example runs as documented, and every sample output is what the tool prints.

README.md and docs/ are what users copy from; see tests/doc_examples.py for the block kinds. Every
example line of every command's --help runs too, in the same folder (a scheduler address is the
test's own Dask cluster on loopback).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from doc_examples import KINDS, ROOT, RUN_KINDS, SCHEDULER, all_blocks, help_examples, make_example_folder, output_paths
from doc_samples import SAMPLES, comparable, generate

pytestmark = pytest.mark.slow

BLOCKS = all_blocks()
RUN = [block for block in BLOCKS if block.kind in RUN_KINDS]
WITH_SAMPLES = [block for block in BLOCKS if block.sample]


HELP = help_examples()


@pytest.fixture(scope="module")
def example_folder(tmp_path_factory) -> Path:
    return make_example_folder(tmp_path_factory.mktemp("examples") / "base")


def test_every_block_says_what_it_is():
    unknown = [(block.label, block.kind) for block in BLOCKS if block.kind not in KINDS]
    assert not unknown, f"fenced blocks without a known kind (one of {sorted(KINDS)}): {unknown}"


def test_every_sample_is_generated_once():
    names = [block.sample for block in WITH_SAMPLES]
    assert sorted(names) == sorted(SAMPLES), "each generated sample is shown exactly once"
    for block in WITH_SAMPLES:
        assert block.kind in ("json", "text"), block.label


def test_the_setup_commands_are_what_ci_runs():
    ci = [block for block in BLOCKS if block.kind == "sh ci"]
    assert [block.path.name for block in ci] == ["README.md", "README.md"]
    assert ci[0].line < ci[1].line
    script = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    for block in ci:
        command = block.text.strip()
        assert "\n" not in command, block.label
        assert command in script, f"{block.label}: .ci/run does not run {command!r}"


def _run_in(folder: Path, command: list[str], label: str, text: str) -> None:
    env = dict(os.environ)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env.update(CI_NODE_INDEX="1", CI_NODE_TOTAL="4")  # what a CI matrix job has
    result = subprocess.run(command, cwd=folder, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"{label} exited {result.returncode}:\n{result.stderr[-3000:]}"
    assert "Traceback" not in result.stderr
    for path in output_paths(text):
        written = folder / path
        if written.is_dir():  # batch's OUT_DIR
            assert any(written.rglob("*.gl[bt]*")), f"{label}: nothing was written into {path}"
        else:
            assert written.is_file() and written.stat().st_size > 0, f"{label}: {path} was not written"


@pytest.mark.parametrize("block", RUN, ids=[block.label for block in RUN])
def test_example_runs_as_documented(block, example_folder, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(example_folder, folder, symlinks=True)
    if block.kind == "sh":
        command = ["bash", "-c", "set -euo pipefail\n" + block.text]
    else:
        command = [sys.executable, "-c", block.text]
    _run_in(folder, command, block.label, block.text)


def test_every_command_help_has_examples_to_run():
    from tangentbake.cli import main

    assert {name for name, _ in HELP} == {"tangentbake", *main.list_commands(None)}
    assert all(line.startswith(f"tangentbake {'' if name == 'tangentbake' else name}".rstrip()) for name, line in HELP)
    assert len(HELP) >= 2 * len(main.list_commands(None))


@pytest.fixture(scope="module")
def scheduler():
    """A Dask scheduler on loopback for the --scheduler example (started only when one runs)."""
    import distributed

    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as local:
        yield local.scheduler_address


@pytest.mark.parametrize("name, line", HELP, ids=[f"{name}: {line}" for name, line in HELP])
def test_help_example_runs(name, line, example_folder, tmp_path, request):
    folder = tmp_path / "run"
    shutil.copytree(example_folder, folder, symlinks=True)
    if SCHEDULER.search(line):
        line = SCHEDULER.sub(request.getfixturevalue("scheduler"), line)
    _run_in(folder, ["bash", "-c", "set -euo pipefail\n" + line], f"tangentbake {name} --help", line)


@pytest.mark.parametrize("block", WITH_SAMPLES, ids=[block.sample for block in WITH_SAMPLES])
def test_sample_is_what_the_tool_prints(block, example_folder):
    fresh = generate(block.sample, example_folder)
    assert comparable(block.text) == comparable(fresh), (
        f"{block.label}: the sample '{block.sample}' is out of date; run `python tests/tools/make_doc_samples.py`"
    )
