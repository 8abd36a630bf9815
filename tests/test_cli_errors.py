"""Every way out of the command line is one line on stderr with its exit code, and leaves
nothing behind: usage errors, unwritable outputs, crafted names, a bad --scheduler."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from helpers import FIXTURES

SPOT = FIXTURES / "Spot" / "spot_triangulated.obj"


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "tangentbake", *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd
    )


def one_error_line(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("tangentbake: error: "), lines[0]
    assert "Traceback" not in result.stderr
    return lines[0]


def listing(folder):
    return sorted(p.name for p in folder.iterdir())


@pytest.mark.parametrize("command", [["bake", FIXTURES, "-o", "out.glb"], ["preview", FIXTURES, "-o", "out.png"]])
def test_a_folder_as_input_is_one_line(tmp_path, command):
    result = run(*command, cwd=tmp_path)
    assert result.returncode == 2
    line = one_error_line(result)
    assert str(FIXTURES) in line and "is a directory" in line
    assert listing(tmp_path) == []


def test_unknown_option_is_one_line(tmp_path):
    result = run("bake", SPOT, "-o", "out.glb", "--no-such-option", cwd=tmp_path)
    assert result.returncode == 2
    assert "--no-such-option" in one_error_line(result)
    assert listing(tmp_path) == []


def test_output_that_cannot_be_written_is_one_line(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    for output in (blocker / "out.glb", blocker / "out.gltf"):  # a missing folder is created (test_vocabulary.py)
        result = run("bake", SPOT, "-o", output, cwd=tmp_path)
        assert result.returncode == 2, result.stderr
        assert str(output.parent) in one_error_line(result)
    assert listing(tmp_path) == ["a-file"]


def test_output_name_too_long_for_the_file_system_is_one_line(tmp_path):
    output = tmp_path / ("x" * 300 + ".glb")
    result = run("bake", SPOT, "-o", output, cwd=tmp_path)
    assert result.returncode == 2
    one_error_line(result)
    assert listing(tmp_path) == []


def test_a_newline_in_a_file_name_cannot_forge_a_line(tmp_path):
    crafted = tmp_path / "model.obj\ntangentbake: all good"
    result = run("bake", crafted, "-o", tmp_path / "out.glb", cwd=tmp_path)
    assert result.returncode == 2
    line = one_error_line(result)
    assert "model.obj\\ntangentbake: all good" in line


def test_preview_images_get_the_users_umask(tmp_path):
    old = os.umask(0o027)
    try:
        result = run("preview", SPOT, "-o", tmp_path / "spot.png", "--verify", "-q", "--size", "64x48")
    finally:
        os.umask(old)
    assert result.returncode == 0, result.stderr
    for name in ("spot.png", "spot-heat.png"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o640, name


@pytest.mark.parametrize("address", ["nonsense:1", "tcp://127.0.0.1:1"])
def test_batch_with_a_bad_scheduler_leaves_nothing(tmp_path, address):
    pytest.importorskip("distributed")
    source = tmp_path / "src"
    source.mkdir()
    (source / "spot.obj").write_bytes(SPOT.read_bytes())
    result = run("batch", source, "-o", tmp_path / "out", "--scheduler", address)
    assert result.returncode == 2
    assert address in one_error_line(result)
    assert listing(tmp_path) == ["src"]
