"""The shared command-line layer (tangentbake/cli_options.py): one context, one -o/--json/-q, one
spelling of the green convention with the old one as an alias, one error exit."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from helpers import FIXTURES
from normalmap_fixtures import bumps, encode, normals_from_height, write_image

from tangentbake import cli_options
from tangentbake.cli import main
from tangentbake.convert.options import GREEN as CONVERT_GREEN
from tangentbake.preview.options import GREEN as PREVIEW_GREEN
from tangentbake.validate.options import ValidateOptions

PACKAGE = Path(__file__).resolve().parent.parent / "tangentbake"
COMMANDS = ("bake", "batch", "bench", "convert", "preview", "validate")


def command(name):
    return main.get_command(None, name)


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_every_command_uses_the_one_context_and_no_module_defines_its_own():
    assert main.context_settings is cli_options.CONTEXT
    for name in COMMANDS:
        assert command(name).context_settings is cli_options.CONTEXT, name
        result = invoke(name, "-h")
        assert result.exit_code == 0 and "Usage: " in result.stdout
    defined = [
        str(path.relative_to(PACKAGE))
        for path in PACKAGE.rglob("*.py")
        if path.name != "cli_options.py" and "CONTEXT = " in path.read_text(encoding="utf-8")
    ]
    assert defined == []


def _option(cmd, name):
    return next(p for p in cmd.params if name in p.opts)


def test_output_json_and_quiet_are_the_same_options_everywhere():
    for name in COMMANDS:
        cmd = command(name)
        json_flag, quiet = _option(cmd, "--json") if name != "batch" else None, _option(cmd, "--quiet")
        assert quiet.opts == ["-q", "--quiet"] and quiet.is_flag and quiet.name == "quiet"
        if json_flag is not None:
            assert json_flag.opts == ["--json"] and json_flag.is_flag and json_flag.name == "as_json"
        if name != "bench" and name != "validate":
            output = _option(cmd, "--output")
            assert output.opts == ["-o", "--output"] and output.required
    # batch's -o is a folder, every other a file
    assert not _option(command("batch"), "--output").type.file_okay
    assert not _option(command("bake"), "--output").type.dir_okay


def test_command_modules_import_no_private_names():
    # a private name is a module's own business; what commands share has a public home
    offenders = []
    for path in [PACKAGE / "cli.py", *PACKAGE.glob("*/command.py")]:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.level:
                private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                offenders += [f"{path.name}: {name}" for name in private]
    assert offenders == []


def test_the_library_spells_the_green_convention_as_the_command_line_does():
    assert CONVERT_GREEN == PREVIEW_GREEN == cli_options.GREEN_CONVENTIONS == ("opengl", "directx")
    assert set(cli_options.GREEN_ALIASES.values()) == set(cli_options.GREEN_CONVENTIONS)
    # ValidateOptions keeps the report's short codes and takes either spelling
    assert ValidateOptions(convention="directx") == ValidateOptions(convention="dx")
    assert ValidateOptions(convention="opengl") == ValidateOptions()


@pytest.mark.parametrize("name, option", [("validate", "--green"), ("preview", "--green"), ("convert", "--green")])
def test_green_options_show_the_canonical_choices_and_take_the_aliases(name, option):
    help_text = " ".join(invoke(name, "--help").stdout.split())
    assert "[opengl|directx" in help_text and "gl and dx are accepted too" in help_text
    result = invoke(name, option, "neither", "x")
    assert result.exit_code == 2 and "'neither' is not one of opengl, directx" in result.stderr


@pytest.fixture(scope="module")
def dx_map(tmp_path_factory):
    """A DirectX-convention map with relief both ways, so the green verdict is decisive."""
    n = normals_from_height(bumps(96, count=12, seed=4), "dx")
    return write_image(tmp_path_factory.mktemp("maps") / "bumps_dx.png", encode(n))


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in ("seconds", "timings")}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def test_both_green_spellings_give_identical_results(tmp_path, dx_map):
    # validate: the same report, bit for bit, and the option matters (opengl flags the map)
    reports = {}
    for spelling in ("dx", "directx", "gl", "opengl"):
        result = invoke("validate", "--json", "--green", spelling, dx_map)
        reports[spelling] = _without_timings(json.loads(result.stdout))
        assert result.exit_code == (0 if spelling in ("dx", "directx") else 1), result.stderr
    assert reports["dx"] == reports["directx"] and reports["gl"] == reports["opengl"]
    assert reports["directx"]["options"]["convention"] == "dx"
    assert reports["dx"] != reports["gl"]

    # convert: the same bytes with either spelling of --green and --from-green
    outputs = {}
    for green, source in (("gl", "dx"), ("opengl", "directx")):
        out = tmp_path / f"{green}.png"
        result = invoke("convert", dx_map, "-o", out, "--green", green, "--from-green", source, "-q")
        assert result.exit_code == 0, result.stderr
        outputs[green] = out.read_bytes()
    assert outputs["gl"] == outputs["opengl"] != dx_map.read_bytes()

    # preview: the same image with either spelling, a different one with the other convention
    images = {}
    for green in ("dx", "directx", "opengl"):
        out = tmp_path / f"preview-{green}.png"
        args = ("--size", "48", "--tile", "48", "--normal-map", dx_map, "-q")
        result = invoke("preview", FIXTURES / "Spot" / "spot_triangulated.obj", "-o", out, "--green", green, *args)
        assert result.exit_code == 0, result.stderr
        images[green] = out.read_bytes()
    assert images["dx"] == images["directx"] != images["opengl"]


@pytest.mark.parametrize(
    "args, message",
    [
        (("bake", "missing.obj", "-o", "out.glb"), "missing.obj: file not found"),
        (("validate", "--method", "exact", "--no-compare", "x.png"), "--method and --no-compare contradict each other"),
        (("preview", "missing.obj", "-o", "out.png"), "missing.obj: file not found"),
        (("convert", "missing.png", "-o", "out.png"), "missing.png"),
        (("batch", ".", "-o", "out", "--shard", "3"), "--shard must look like K/N"),
        (("bench", "--method", "nope"), "'nope' is not one of exact, seed, mikktspace"),
    ],
)
def test_every_command_ends_a_library_error_the_same_way(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    result = invoke(*args)
    assert result.exit_code == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tangentbake: error: ") and message in lines[0], result.stderr
    assert result.stdout == "" and sorted(p.name for p in tmp_path.iterdir()) == []
