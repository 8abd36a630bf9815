"""One vocabulary across the commands (issue #24): the same option name and values for the same
concept everywhere, the old spellings kept as hidden aliases that say what replaced them,
case-insensitive choices, a "did you mean" for a mistyped command or choice, one error prefix,
no temporary name in a message, paths as the command line gave them, output folders created,
and mikktspace as the default method."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import click
import pytest
from click.testing import CliRunner
from helpers import FIXTURES

from tangentbake import cli_options
from tangentbake.bake.options import METHODS, UNWRAP_MODES
from tangentbake.cli import main

SPOT = FIXTURES / "Spot" / "spot_triangulated.obj"
AVOCADO_MAP = FIXTURES / "Avocado" / "Avocado_normal.png"
COMMANDS = sorted(main.list_commands(None))


def command(name):
    return main.get_command(None, name)


def invoke(*args, **kwargs):
    return CliRunner().invoke(main, [str(a) for a in args], **kwargs)


def options_of(name):
    return [p for p in command(name).params if isinstance(p, click.Option)]


def parsed(name, *args):
    """The parameters ``tangentbake NAME ARGS`` hands its command (parsing only, nothing runs)."""
    with command(name).make_context(name, [str(a) for a in args]) as ctx:
        return dict(ctx.params)


def one_line(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


# --- one name per concept ---------------------------------------------------------------------

# concept -> the one flag every command that has the concept spells it with
CONCEPTS = {
    "green": "--green",
    "method": "--method",
    "unwrap": "--unwrap",
    "jobs": "--jobs",
    "replace tangents": "--replace-tangents",
}
RETIRED = ("--convention", "--compare", "--methods", "--weights", "--overwrite")


def test_retired_spellings_are_hidden_aliases_only():
    for name in COMMANDS:
        for option in options_of(name):
            shown = [flag for flag in option.opts if flag in RETIRED]
            if shown:
                assert option.hidden and not option.expose_value, (name, option.opts)
        help_text = invoke(name, "--help").stdout
        assert not [flag for flag in RETIRED if f"{flag} " in help_text or f"{flag}," in help_text], name


def test_the_unwrap_option_is_the_same_everywhere():
    having = {}
    for name in COMMANDS:
        for option in options_of(name):
            if "--unwrap" in option.opts:
                having[name] = (tuple(option.type.choices), option.default)
    assert sorted(having) == ["bake", "bake-map", "batch", "convert"]
    assert set(having.values()) == {(UNWRAP_MODES, "auto")} and UNWRAP_MODES == ("auto", "always", "never")


def test_method_is_one_option_with_the_same_choices_everywhere():
    having = {}
    for name in COMMANDS:
        for option in options_of(name):
            if "--method" in option.opts:
                choices = option.type.choice.choices if isinstance(option.type, cli_options.ChoiceList) else option.type.choices
                having[name] = (tuple(choices), option.multiple)
    assert sorted(having) == ["bake", "bake-map", "batch", "bench", "convert", "preview", "validate"]
    assert {choices for choices, _ in having.values()} == {METHODS}
    # repeatable where several are measured
    assert {name for name, (_, multiple) in having.items() if multiple} == {"bench", "validate"}


def test_green_is_one_option_wherever_a_map_has_a_convention():
    for name in ("validate", "convert", "preview", "bake-map", "batch"):
        option = next(o for o in options_of(name) if "--green" in o.opts and not o.hidden)
        assert isinstance(option.type, cli_options.GreenChoice) and option.type.choices[:2] == ("opengl", "directx")


def test_jobs_is_the_same_option_where_several_files_run():
    option = next(o for o in options_of("batch") if "--jobs" in o.opts)
    assert option.opts == ["-j", "--jobs"] and isinstance(option.type, click.IntRange)


# --- deprecated spellings -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, old, new",
    [
        ("validate", ["--convention", "dx", "x.png"], ["--green", "dx", "x.png"]),
        (
            "validate",
            ["--compare", "exact", "--compare", "mikktspace", "x.png"],
            ["--method", "exact", "--method", "mikktspace", "x.png"],
        ),
        ("bench", ["--methods", "exact,mikktspace"], ["--method", "exact", "--method", "mikktspace"]),
        ("bench", ["--weights", "area"], ["--weight", "area"]),
        ("bake", ["in.obj", "-o", "o.glb", "--overwrite"], ["in.obj", "-o", "o.glb", "--replace-tangents"]),
        ("batch", ["src", "-o", "out", "--overwrite"], ["src", "-o", "out", "--replace-tangents"]),
    ],
)
def test_a_deprecated_spelling_gives_the_same_parameters_and_one_warning(name, old, new, capsys):
    assert parsed(name, *old) == parsed(name, *new)
    warned = capsys.readouterr().err.splitlines()
    flag = next(arg for arg in old if arg in RETIRED)
    assert warned == [f"tangentbake: warning: {flag} is deprecated; use {new[old.index(flag)]}"]


def test_a_deprecated_spelling_adds_to_the_repeatable_option():
    assert parsed("validate", "--method", "exact", "--compare", "mikktspace", "x.png")["method"] == ("exact", "mikktspace")
    assert parsed("bench", "--method", "seed", "--methods", "exact")["method"] == ("seed", "exact")


def test_a_single_value_under_both_spellings_must_agree(tmp_path):
    result = invoke("validate", "--green", "opengl", "--convention", "dx", tmp_path / "x.png")
    assert result.exit_code == 2
    assert result.stderr.splitlines()[-1].startswith(
        "tangentbake: error: Invalid value for '--green': given as --green and as --convention"
    )


def test_bench_takes_a_comma_list_and_repeats_alike():
    assert parsed("bench", "--method", "mikktspace,exact")["method"] == ("mikktspace", "exact")
    assert parsed("bench", "--method", "mikktspace", "--method", "EXACT,mikktspace")["method"] == ("mikktspace", "exact")
    assert parsed("bench")["method"] == ()  # every method


def test_an_alias_runs_the_same_bake(tmp_path):
    source = FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb"
    new = invoke("bake", source, "-o", tmp_path / "new.glb", "--replace-tangents", "-q")
    old = invoke("bake", source, "-o", tmp_path / "old.glb", "--overwrite", "-q")
    assert new.exit_code == old.exit_code == 0, (new.stderr, old.stderr)
    assert (tmp_path / "new.glb").read_bytes() == (tmp_path / "old.glb").read_bytes()
    assert new.stderr == "" and old.stderr == "tangentbake: warning: --overwrite is deprecated; use --replace-tangents\n"


# --- choices: case-insensitive, aliases, did you mean ------------------------------------------


def _choice_params():
    for name in COMMANDS:
        for option in options_of(name):
            kind = option.type.choice if isinstance(option.type, cli_options.ChoiceList) else option.type
            if isinstance(kind, click.Choice) and not option.hidden:
                yield name, option, kind


CHOICES = [(name, option.opts[-1], kind) for name, option, kind in _choice_params()]


def test_every_choice_is_read_the_one_way():
    assert len(CHOICES) > 20
    plain = [(name, flag) for name, flag, kind in CHOICES if not isinstance(kind, cli_options.Choice)]
    assert plain == []


@pytest.mark.parametrize("name, flag, kind", CHOICES, ids=[f"{n} {f}" for n, f, _ in CHOICES])
def test_every_choice_is_case_insensitive_and_suggests_the_closest(name, flag, kind):
    for choice in kind.choices:
        assert kind.convert(str(choice).upper(), None, None) == choice
        assert kind.convert(str(choice).title(), None, None) == choice
    for choice in kind.choices:
        typo = str(choice)[:-1]
        if len(typo) < 3 or any(str(other).startswith(typo) for other in kind.choices if other != choice):
            continue
        with pytest.raises(click.BadParameter) as raised:
            kind.convert(typo, None, None)
        assert raised.value.message.endswith(f"(did you mean {choice}?)"), raised.value.message


def test_a_mistyped_choice_on_the_command_line_is_one_line_with_the_suggestion(tmp_path):
    result = invoke("bake", SPOT, "-o", tmp_path / "x.glb", "--method", "mikkspace")
    assert result.exit_code == 2 and not (tmp_path / "x.glb").exists()
    assert one_line(result) == (
        "tangentbake: error: Invalid value for '--method': 'mikkspace' is not one of exact, seed, mikktspace "
        "(did you mean mikktspace?) (see 'main bake --help')"
    )


def test_a_mistyped_option_is_answered_with_the_current_spelling(tmp_path):
    result = invoke("bake", SPOT, "-o", tmp_path / "x.glb", "--overwrit")
    assert result.exit_code == 2 and not (tmp_path / "x.glb").exists()
    assert one_line(result) == (
        "tangentbake: error: No such option '--overwrit'. Did you mean '--replace-tangents'? (see 'main bake --help')"
    )
    assert "'--method'" in one_line(invoke("bench", "--metods", "exact"))


def test_green_takes_gl_dx_in_any_case():
    for spelling, canonical in (("DX", "directx"), ("Gl", "opengl"), ("DirectX", "directx"), ("OPENGL", "opengl")):
        assert parsed("validate", "--green", spelling, "x.png")["green"] == canonical
        assert parsed("convert", "in.png", "-o", "o.png", "--green", spelling)["green"] == canonical
        assert parsed("preview", "in.obj", "-o", "o.png", "--green", spelling)["green"] == canonical


def test_a_mistyped_command_names_the_closest():
    result = invoke("bak", "x")
    assert result.exit_code == 2
    line = one_line(result)
    assert line.startswith("tangentbake: error: no such command 'bak'; the commands are bake, bake-map, batch")
    assert "(did you mean bake?)" in line
    assert "did you mean" not in one_line(invoke("zzzz"))  # nothing close: no guess
    assert invoke("VALIDATE", "--help").exit_code == 0


# --- messages and paths -------------------------------------------------------------------------


def _failing_replace(monkeypatch):
    from tangentbake.preview import images

    def replace(source, target):
        raise OSError(errno.ENOSPC, "No space left on device", str(source))

    monkeypatch.setattr(images.os, "replace", replace)


def test_a_write_error_names_the_output_not_the_temporary_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shutil.copy(AVOCADO_MAP, "map.png")
    _failing_replace(monkeypatch)
    for args, output in (
        (["convert", "map.png", "-o", "out.png", "--green", "directx"], "out.png"),
        (["preview", SPOT, "-o", "shot.png", "--size", "32"], "shot.png"),
    ):
        result = invoke(*args)
        assert result.exit_code == 2, result.stderr
        assert one_line(result) == f"tangentbake: error: {output}: cannot write (No space left on device)"
        assert sorted(os.listdir(".")) == ["map.png"]  # the temporary file is gone too


def test_a_report_write_error_names_the_report(tmp_path, monkeypatch):
    from tangentbake.batch import manifest

    monkeypatch.chdir(tmp_path)
    shutil.copy(AVOCADO_MAP, "map.png")

    def replace(source, target):
        raise OSError(errno.ENOSPC, "No space left on device", str(source))

    monkeypatch.setattr(manifest.os, "replace", replace)
    result = invoke("validate", "map.png", "--report", "logs/report.json", "--output-format", "json")
    assert result.exit_code == 2
    assert one_line(result) == "tangentbake: error: logs/report.json: cannot write the report: No space left on device"
    assert sorted(os.listdir(".")) == ["map.png"]  # the folder made for it is gone again


def test_bake_names_the_files_it_wrote_as_the_command_line_named_the_output(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for item in (FIXTURES / "Cube").iterdir():
        shutil.copy(item, tmp_path / item.name)
    result = invoke("bake", "Cube.gltf", "-o", "out/scene.gltf", "--json", "-q")
    assert result.exit_code == 0, result.stderr
    files = json.loads(result.stdout)["files"]
    assert sorted(files) == ["out/Cube_BaseColor.png", "out/Cube_MetallicRoughness.png", "out/scene.bin", "out/scene.gltf"]
    absolute = json.loads(invoke("bake", "Cube.gltf", "-o", tmp_path / "abs" / "scene.gltf", "--json", "-q").stdout)["files"]
    assert all(Path(path).is_absolute() and Path(path).is_file() for path in absolute)


def test_progress_lines_stay_off_a_stderr_that_is_not_a_terminal(tmp_path):
    shutil.copy(AVOCADO_MAP, tmp_path / "map.png")
    result = invoke("validate", tmp_path / "map.png")
    assert result.exit_code == 0 and "validating" not in result.stderr


def test_batch_failure_lines_carry_the_one_error_prefix(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(SPOT, src / "good.obj")
    (src / "broken.obj").write_text("v 0 0 0\nf 1 2 3\n")
    result = invoke("batch", src, "-o", tmp_path / "out", "-j", "1")
    assert result.exit_code == 1
    failures = [line for line in result.stderr.splitlines() if "broken.obj" in line]
    assert failures and all(line.startswith("tangentbake: error: ") for line in failures), result.stderr
    prefixes = {line.split(":")[1].strip() for line in result.stderr.splitlines() if line.startswith("tangentbake: ")}
    assert prefixes <= {"error", "warning"}, result.stderr


def test_a_bug_and_an_interruption_end_with_the_one_prefix_too(tmp_path, monkeypatch):
    import tangentbake.bake.run as pipeline

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(pipeline, "bake_file", broken)
    result = invoke("bake", SPOT, "-o", tmp_path / "x.glb")
    assert result.exit_code == 3
    assert one_line(result) == "tangentbake: error: internal error (a bug; please report it): RuntimeError: boom"

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "bake_file", interrupted)
    result = invoke("bake", SPOT, "-o", tmp_path / "x.glb")
    assert result.exit_code == 130 and one_line(result) == "tangentbake: error: aborted"  # click reads Ctrl-C as an abort
    assert os.listdir(tmp_path) == []


# --- output folders -----------------------------------------------------------------------------


def test_bake_creates_the_output_folder_and_removes_it_when_it_fails(tmp_path):
    result = invoke("bake", SPOT, "-o", tmp_path / "baked" / "deep" / "spot.glb", "-q")
    assert result.exit_code == 0 and (tmp_path / "baked" / "deep" / "spot.glb").stat().st_size > 0
    broken = tmp_path / "broken.obj"
    broken.write_text("v 0 0 0\nf 1 2 3\n")
    result = invoke("bake", broken, "-o", tmp_path / "new" / "deeper" / "x.glb")
    assert result.exit_code == 2 and one_line(result).startswith("tangentbake: error: ")
    assert not (tmp_path / "new").exists()  # nothing left behind


def test_convert_creates_the_output_folder_and_removes_it_when_it_fails(tmp_path):
    result = invoke("convert", AVOCADO_MAP, "-o", tmp_path / "fixed" / "deep" / "map.png", "--green", "directx", "-q")
    assert result.exit_code == 0, result.stderr
    assert (tmp_path / "fixed" / "deep" / "map.png").stat().st_size > 0
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\n not a png")
    result = invoke("convert", broken, "-o", tmp_path / "new" / "deeper" / "x.png")
    assert result.exit_code == 2 and one_line(result).startswith("tangentbake: error: ")
    assert not (tmp_path / "new").exists()  # nothing left behind


def test_batch_creates_the_reports_folder(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(SPOT, src / "spot.obj")
    result = invoke(
        "batch", src, "-o", tmp_path / "build" / "assets", "--report", tmp_path / "build" / "logs" / "bake.json", "-q"
    )
    assert result.exit_code == 0, result.stderr
    records = [json.loads(line) for line in (tmp_path / "build" / "logs" / "bake.json").read_text().splitlines()]
    assert records[0]["status"] == "ok" and records[-1]["ok"] == 1
    # validate's --report too
    shutil.copy(AVOCADO_MAP, tmp_path / "map.png")
    result = invoke(
        "validate", tmp_path / "map.png", "--report", tmp_path / "ci" / "validate.json", "--output-format", "json", "-q"
    )
    assert result.exit_code == 0 and json.loads((tmp_path / "ci" / "validate.json").read_text())["summary"]["exit_code"] == 0
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    result = invoke("validate", tmp_path / "map.png", "--report", blocker / "r.json")
    assert result.exit_code == 2 and one_line(result) == f"tangentbake: error: {blocker / 'r.json'}: {blocker} is not a folder"


# --- the default method -------------------------------------------------------------------------


def test_the_default_method_is_mikktspace(tmp_path):
    default = json.loads(invoke("bake", SPOT, "-o", tmp_path / "default.glb", "--json", "-q").stdout)
    explicit = json.loads(invoke("bake", SPOT, "-o", tmp_path / "mikk.glb", "--method", "mikktspace", "--json", "-q").stdout)
    assert default["method"] == explicit["method"] == "mikktspace"
    assert (tmp_path / "default.glb").read_bytes() == (tmp_path / "mikk.glb").read_bytes()
    invoke("bake", SPOT, "-o", tmp_path / "exact.glb", "--method", "exact", "-q")
    assert (tmp_path / "exact.glb").read_bytes() != (tmp_path / "default.glb").read_bytes()  # exact: one option away
    assert parsed("batch", "src", "-o", "out")["method"] == "mikktspace"
    assert parsed("preview", "in.obj", "-o", "o.png")["method"] == "mikktspace"
    # validate compares supplied tangents with what glTF asks a renderer to compute: MikkTSpace
    report = json.loads(invoke("validate", tmp_path / "default.glb", "--json").stdout)
    assert report["options"]["compare"] == ["mikktspace"]


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in ("seconds", "timings", "elapsed")}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def test_validate_takes_jobs_as_batch_does_and_the_report_does_not_depend_on_them(tmp_path):
    import normalmap_fixtures as F

    tree = tmp_path / "tree"
    shutil.copytree(FIXTURES / "Cube", tree / "cube")
    shutil.copytree(FIXTURES / "Avocado", tree / "avocado")
    codes = F.encode(F.normals_from_height(F.bumps(64)))
    (tree / "maps").mkdir()
    F.write_image(tree / "maps" / "flipped_normal.png", F.damage(codes, "green_flipped"))
    (tree / "maps" / "broken_normal.png").write_bytes(b"\x89PNG\r\n\x1a\nnot a png")
    args = ["validate", tree, "--include", "**/*.gltf", "--include", "maps/*.png", "--output-format", "json", "-q"]
    one = invoke(*args)
    statuses = [(Path(f["path"]).name, f["status"]) for f in json.loads(one.stdout)["files"]]
    assert statuses == [
        ("Avocado.gltf", "checked"),
        ("Cube.gltf", "checked"),
        ("broken_normal.png", "unreadable"),
        ("flipped_normal.png", "checked"),
    ]
    assert one.exit_code == 2 and one.stderr.count("\n") == 1  # the unreadable map's one line
    for jobs in ("2", "0"):
        many = invoke(*args, "-j", jobs)
        assert many.exit_code == one.exit_code and many.stderr == one.stderr
        assert _without_timings(json.loads(many.stdout)) == _without_timings(json.loads(one.stdout))
    assert invoke(*args, "--jobs", "-1").exit_code == 2
