"""Fix hints: every finding the tool can repair names the command that does it, the same command in
its message and in `tangentbake explain`, and the command runs as printed and removes the finding."""

from __future__ import annotations

import json
import shlex

import normalmap_fixtures as F
import pytest
from click.testing import CliRunner

from tangentbake.cli import main
from tangentbake.convert.command import convert
from tangentbake.validate.explain import EXPLANATIONS, FIX_OPTIONS, explain, fix_command


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.mark.parametrize("code", sorted(FIX_OPTIONS))
def test_every_fix_is_a_convert_command_and_explain_prints_it(code):
    command = fix_command(code)
    words = shlex.split(command)
    assert words[:3] == ["tangentbake", "convert", "MAP"] and words[-2:] == ["-o", "FIXED.png"]
    convert.make_context("convert", words[2:])  # every option exists, every value is a valid choice
    assert command in EXPLANATIONS[code][1] and command in explain(code)
    in_asset = fix_command(code, "ASSET", image="N")
    assert in_asset.startswith("tangentbake convert ASSET --image N ") and "--mesh" not in in_asset


def run_hint(message: str, lead: str, target, fixed) -> None:
    """Run the command a finding's message ends with, on ``target``, writing ``fixed``."""
    command = message.split(f"; {lead}: ", 1)[1]
    words = shlex.split(command)
    assert words[:2] == ["tangentbake", "convert"]
    words = [str(target) if w in ("ASSET", str(target)) else str(fixed) if w.startswith("FIXED.") else w for w in words[2:]]
    result = cli("convert", *words)
    assert result.exit_code == 0, (command, result.output)


def findings_of(path, *args) -> dict:
    result = cli("validate", path, "--json", *args)
    return {f["code"]: f for f in json.loads(result.stdout)["files"][0]["findings"]}


@pytest.mark.parametrize(
    "damage, code, lead",
    [
        ("green_flipped", "NORMALMAP_GREEN_FLIPPED", "flip green (g -> 1 - g)"),
        ("srgb_encoded", "NORMALMAP_GAMMA_ENCODED", "or repair it"),
        ("srgb_decoded", "NORMALMAP_GAMMA_DECODED", "or repair it"),
    ],
)
def test_a_map_files_hint_runs_and_fixes_it(tmp_path, damage, code, lead):
    good = F.encode(F.normals_from_height(F.bumps(256), "gl"))
    path = F.write_image(tmp_path / "my map.png", F.damage(good, damage))
    found = findings_of(path)
    assert code in found
    message = found[code]["message"]
    assert f"; {lead}: tangentbake convert '{path}' " in message  # the file's own name, quoted for a shell
    fixed = tmp_path / "fixed.png"
    run_hint(message, lead, path, fixed)
    after = findings_of(fixed)
    assert code not in after and not {c for c, f in after.items() if f["severity"] == "error"}


def test_a_gltf_padding_hint_dilates_through_the_asset(tmp_path):
    size = 256
    rects = [(0.04, 0.04, 0.46, 0.46), (0.54, 0.04, 0.96, 0.46), (0.04, 0.54, 0.46, 0.96), (0.54, 0.54, 0.96, 0.96)]
    F.write_image(tmp_path / "map.png", F.island_map(size, rects, ["gl"] * 4, padding=0))
    positions, uvs, faces = F.island_quads(rects)
    asset = F.write_gltf(tmp_path, "quads", positions, uvs, faces, tmp_path / "map.png")
    found = findings_of(asset, "--no-compare")
    message = found["NORMALMAP_PADDING_SHORT"]["message"]
    assert message.endswith("; dilate the islands: tangentbake convert ASSET --image 0 --dilate 2 -o FIXED.gltf")
    fixed = tmp_path / "fixed.gltf"
    run_hint(message, "dilate the islands", asset, fixed)
    after = findings_of(fixed, "--no-compare")
    assert "NORMALMAP_PADDING_SHORT" not in after, after.get("NORMALMAP_PADDING_SHORT")


def test_every_command_explain_names_has_those_options():
    """A command in an explanation is one the tool runs: each --option after `tangentbake CMD` is
    in that command's --help (so a renamed option cannot leave a stale fix behind)."""
    import re

    helps = {}
    mentioned = 0
    for code, (_, fix) in EXPLANATIONS.items():
        for command, rest in re.findall(r"tangentbake (bake-map|bake|convert|validate|preview|batch)\b([^;(),]*)", fix):
            if command not in helps:
                helps[command] = cli(command, "--help").output
            for option in re.findall(r"(?<![\w-])(--[a-z][a-z-]*)", rest):
                mentioned += 1
                assert re.search(rf"(?<![\w-]){option}(?![\w-])", helps[command]), (code, command, option)
    assert mentioned > 20
