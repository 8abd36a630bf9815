"""Colour in validate's and batch's text reports: only on a terminal (a real pty here) or with FORCE_COLOR, never
with a non-empty NO_COLOR (https://no-color.org), never in a file; the colours sit on the
report's structure only (stripping them gives the plain text back)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import normalmap_fixtures as F
import pytest

from tangentbake.report.formats import ANSI, RESET, colour_enabled, colourize

ESCAPE = re.compile(r"\x1b\[[0-9;]*m")
RED, YELLOW, GREEN = ANSI["error"], ANSI["warning"], ANSI["ok"]


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    folder = tmp_path_factory.mktemp("colour")
    good = F.encode(F.normals_from_height(F.bumps(128), "gl"))
    bad = F.damage(good, "green_flipped")
    bad[:20, :20] = (128, 128, 128)  # not unit length: a warning beside the flip's error
    return {"good": F.write_image(folder / "good.png", good), "bad": F.write_image(folder / "bad.png", bad), "folder": folder}


def environment(**changes) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NO_COLOR", "FORCE_COLOR")}
    env.update(changes)
    return env


def run_in_pty(args, env) -> str:
    """Run the CLI with stdout and stderr on a pseudo-terminal; everything it wrote."""
    import pty

    master, slave = pty.openpty()
    process = subprocess.Popen(
        [sys.executable, "-m", "tangentbake", *map(str, args)], stdout=slave, stderr=slave, stdin=subprocess.DEVNULL, env=env
    )
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    process.wait()
    os.close(master)
    return b"".join(chunks).decode("utf-8").replace("\r\n", "\n")


def run_piped(args, env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tangentbake", *map(str, args)], capture_output=True, text=True, env=env)


def test_a_terminal_gets_colour(maps):
    out = run_in_pty(["validate", maps["bad"]], environment())
    assert f"  {RED}error{RESET}   {RED}NORMALMAP_GREEN_FLIPPED{RESET}:" in out
    assert f"  {YELLOW}warning{RESET} {YELLOW}NORMALMAP_NOT_UNIT{RESET}:" in out
    assert f"{RED}1 error(s){RESET}, {YELLOW}1 warning(s){RESET}" in out and f"exit {RED}1{RESET}" in out
    clean = run_in_pty(["validate", maps["good"]], environment())
    assert f"-> {GREEN}0 error(s){RESET}, 0 warning(s)" in clean and f"exit {GREEN}0{RESET}" in clean
    # an empty NO_COLOR is unset, as no-color.org says
    assert ESCAPE.search(run_in_pty(["validate", maps["bad"]], environment(NO_COLOR="")))


@pytest.mark.parametrize("value", ["1", "true", "0"])
def test_no_color_turns_it_off_on_a_terminal(maps, value):
    out = run_in_pty(["validate", maps["bad"]], environment(NO_COLOR=value, FORCE_COLOR="1"))
    assert "NORMALMAP_GREEN_FLIPPED" in out and not ESCAPE.search(out)


def test_a_pipe_gets_none_unless_forced(maps):
    plain = run_piped(["validate", maps["bad"]], environment())
    assert plain.returncode == 1 and "NORMALMAP_GREEN_FLIPPED" in plain.stdout and not ESCAPE.search(plain.stdout + plain.stderr)
    forced = run_piped(["validate", maps["bad"]], environment(FORCE_COLOR="1"))
    assert forced.returncode == 1 and f"{RED}NORMALMAP_GREEN_FLIPPED{RESET}" in forced.stdout
    seconds = re.compile(r"\(\d+\.\d+ s\)")
    assert seconds.sub("", ESCAPE.sub("", forced.stdout)) == seconds.sub("", plain.stdout)  # the same report, only painted
    for off in ("0", "false", ""):
        assert not ESCAPE.search(run_piped(["validate", maps["bad"]], environment(FORCE_COLOR=off)).stdout)
    # JSON and every other format stay plain, forced or not
    as_json = run_piped(["validate", maps["bad"], "--json"], environment(FORCE_COLOR="1"))
    assert not ESCAPE.search(as_json.stdout)


def test_a_report_file_stays_plain(maps):
    report = maps["folder"] / "report.txt"
    out = run_in_pty(["validate", maps["bad"], "--report", report], environment())
    assert not ESCAPE.search(report.read_text())
    assert f"exit {RED}1{RESET}" in out  # the summary line on the terminal's stderr


def test_colourize_paints_structure_never_messages():
    text = "\n".join(
        [
            "model.glb",
            "  error   NORMALMAP_GREEN_FLIPPED: the error word and 3 error(s) in a message stay plain",
            "  info    NORMALMAP_NPOT: 100 x 100 is not a power of two",
            "  unreadable  model.glb: truncated",
            "  -> 1 error(s), 0 warning(s), 1 info (0.10 s)",
            "assets/a.glb: failed: input: truncated GLB",
            "assets/b.glb: warning TANGENT_MISSING: failed to find 2 ok tangents",
            "3 file(s): 2 ok, 1 failed, 0 skipped, 0 orphaned, 0 pruned; exit 1",
            "batch: 3 files: 2 ok, 0 failed, 0 skipped; 1.00 s, 2 jobs",
        ]
    )
    painted = colourize(text)
    assert ESCAPE.sub("", painted) == text
    lines = painted.split("\n")
    assert lines[1].endswith(": the error word and 3 error(s) in a message stay plain")
    assert lines[2].startswith(f"  {ANSI['info']}info{RESET}")
    assert lines[3].startswith(f"  {RED}unreadable{RESET}")
    assert lines[5] == f"assets/a.glb: {RED}failed{RESET}: input: truncated GLB"
    assert lines[6].endswith(": failed to find 2 ok tangents") and lines[6].startswith(f"assets/b.glb: {YELLOW}warning")
    assert lines[7] == f"3 file(s): {GREEN}2 ok{RESET}, {RED}1 failed{RESET}, 0 skipped, 0 orphaned, 0 pruned; exit {RED}1{RESET}"
    assert lines[8].startswith(f"batch: 3 files: {GREEN}2 ok{RESET}, 0 failed")


def test_colour_enabled_reads_the_environment():
    class Tty:
        def isatty(self):
            return True

    class Pipe:
        def isatty(self):
            return False

    assert colour_enabled(Tty(), {}) and not colour_enabled(Pipe(), {})
    assert not colour_enabled(Tty(), {"NO_COLOR": "1"}) and colour_enabled(Tty(), {"NO_COLOR": ""})
    assert colour_enabled(Pipe(), {"FORCE_COLOR": "1"}) and not colour_enabled(Pipe(), {"FORCE_COLOR": "0"})
    assert not colour_enabled(Pipe(), {"FORCE_COLOR": "1", "NO_COLOR": "x"})
    assert not colour_enabled(object(), {})


def test_batch_paints_its_report_and_summary_line_the_same_way(maps, tmp_path):
    from helpers import FIXTURES

    src = tmp_path / "src"
    src.mkdir()
    (src / "spot.obj").write_bytes((FIXTURES / "Spot" / "spot_triangulated.obj").read_bytes())
    (src / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
    args = ["batch", src, "-o", tmp_path / "out", "-j", "1", "--output-format", "text"]
    plain = run_piped(args, environment())
    assert plain.returncode == 1 and not ESCAPE.search(plain.stdout + plain.stderr)
    forced = run_piped([*args, "--force"], environment(FORCE_COLOR="1"))
    assert forced.returncode == 1
    assert f"{RED}failed{RESET}" in forced.stdout and f"{GREEN}1 ok{RESET}" in forced.stderr
    seconds = re.compile(r"\d+\.\d+ s")
    assert seconds.sub("", ESCAPE.sub("", forced.stdout)) == seconds.sub("", plain.stdout)
    assert not ESCAPE.search(run_piped([*args, "--force"], environment(FORCE_COLOR="1", NO_COLOR="1")).stdout)
