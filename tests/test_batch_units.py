"""Batch pieces and command-line surface: globs, shards, config, manifest journal, formats, errors."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import pytest
from batch_cli import batch, output_files
from batch_tree import make_tree, write_glb, write_obj
from click.testing import CliRunner
from helpers import FIXTURES, assert_valid_gltf

from tangentbake.batch.config import (
    BatchConfig,
    OptionsResolver,
    config_file,
    library_defaults,
    merge_options,
    parse_size,
)
from tangentbake.batch.hashing import dependencies, fingerprint
from tangentbake.batch.manifest import Manifest
from tangentbake.batch.progress import Progress
from tangentbake.batch.walk import DEFAULT_INCLUDE, GlobSet, parse_shard, shard_of
from tangentbake.bench import generate
from tangentbake.cli import main
from tangentbake.errors import OptionsError, OutputError

DOCS = Path(__file__).resolve().parent.parent / "docs"


def _cli(*args):
    return CliRunner().invoke(main, ["batch", *map(str, args)])


# --- globs and shards -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "pattern, path, expected",
    [
        ("characters/**", "characters/hero/body.obj", True),
        ("characters/**", "props/characters/x.obj", False),
        ("*.obj", "a/b/c.obj", True),
        ("*.obj", "a/b/c.objx", False),
        ("**/wip/**", "x/wip/y.glb", True),
        ("**/wip/**", "x/wipe/y.glb", False),
        ("props/*.obj", "props/a.obj", True),
        ("props/*.obj", "props/sub/a.obj", False),
        ("[!x]*.ply", "y.ply", True),
        ("[!x]*.ply", "x.ply", False),
        ("a?.glb", "ab.glb", True),
    ],
)
def test_globs(pattern, path, expected):
    assert GlobSet([pattern]).match(path) is expected


def test_default_include_matches_every_input_format_in_any_case_and_nothing_else():
    from tangentbake.batch.walk import DEFAULT_INCLUDE

    default = GlobSet(DEFAULT_INCLUDE, ignore_case=True)
    for path in ("a.obj", "b/C.OBJ", "x/y.gltf", "z.glb", "m.ply", "n.stl", "o.off", "p.dae"):
        assert default.match(path), path
    for path in ("a.obj.bak", "a.bin", "tex.png", "a.gltf~", "notes.txt", "tangentbake.toml"):
        assert not default.match(path), path
    assert not GlobSet(["*.obj"]).match("C.OBJ")  # user globs are case-sensitive


def test_shards_partition_the_files_stably():
    paths = [f"set{i % 7}/asset{i}.obj" for i in range(500)]
    shards = [[p for p in paths if shard_of(p, 4) == k] for k in (1, 2, 3, 4)]
    assert sorted(sum(shards, [])) == sorted(paths)
    assert all(60 < len(s) < 190 for s in shards)  # roughly even
    # A file's shard depends on its path only: pinned, so it never moves between versions.
    # (blake2b-64 of the UTF-8 path, big-endian, mod N, plus 1)
    assert [shard_of("characters/hero.glb", n) for n in (2, 3, 8)] == [2, 2, 2]
    assert [shard_of(f"props/p{i}.obj", 5) for i in range(6)] == [2, 4, 2, 5, 5, 2]
    assert shard_of("characters/hero.glb", 1) == 1


def test_shard_runs_cover_the_tree_exactly_once(tmp_path):
    src = tmp_path / "src"
    info = make_tree(src, 40, bad=False)
    seen = []
    for k in (1, 2, 3):
        run = batch(src, "-o", tmp_path / "out", "--shard", f"{k}/3", "-q")
        assert run.exit_code == 0 and run.summary["shard"] == f"{k}/3"
        seen += run.with_status("ok")
    assert sorted(seen) == info["good"]
    # Each shard keeps its own manifest; rerunning a shard skips its files only.
    again = batch(src, "-o", tmp_path / "out", "--shard", "2/3", "-q")
    assert again.summary["tasks"] == 0 and again.with_status("skipped")


@pytest.mark.parametrize(
    "text, message",
    [
        ("3", "--shard must look like K/N (e.g. 2/8), got '3'"),
        ("0/4", "--shard 0/4: K must be between 1 and N (shards are numbered from 1)"),
        ("5/4", "--shard 5/4: K must be between 1 and N (shards are numbered from 1)"),
    ],
)
def test_bad_shard_is_a_usage_error(tmp_path, text, message):
    (tmp_path / "src").mkdir()
    result = _cli(tmp_path / "src", "-o", tmp_path / "out", "--shard", text)
    assert result.exit_code == 2 and result.stderr == f"tangentbake: error: {message}\n"
    with pytest.raises(OptionsError):
        parse_shard(text)


# --- configuration ----------------------------------------------------------------------------


def _config_tree(tmp_path, config: str):
    src = tmp_path / "src"
    for folder in ("characters/hero", "props"):
        (src / folder).mkdir(parents=True)
    sphere, _ = generate.uv_sphere(8, 6)
    write_obj(src / "characters/hero/body.obj", sphere)
    write_obj(src / "props/crate.obj", sphere)
    (src / "tangentbake.toml").write_text(config)
    return src


def test_config_defaults_and_per_glob_overrides(tmp_path):
    src = _config_tree(tmp_path, '[bake]\ncrease = 30\n\n[overrides]\n"characters/**" = { weight = "area" }\n')
    run = batch(src, "-o", tmp_path / "out", "-q", "--method", "exact")
    options = {r["path"]: r["options"] for r in run.records}
    assert options["characters/hero/body.obj"] == {
        "method": "exact",
        "weight": "area",
        "crease": 30.0,
        "unwrap": "auto",
        "overwrite": False,
        "compress": "keep",
        "morph_tangents": True,
    }
    assert options["props/crate.obj"]["weight"] == "angle" and options["props/crate.obj"]["crease"] == 30.0
    # The command line beats [bake]; the per-glob override still beats the command line.
    cli = batch(src, "-o", tmp_path / "out2", "-q", "--weight", "uniform", "--crease", 45, "--method", "exact")
    options = {r["path"]: r["options"] for r in cli.records}
    assert options["props/crate.obj"]["weight"] == "uniform" and options["props/crate.obj"]["crease"] == 45.0
    assert options["characters/hero/body.obj"]["weight"] == "area"
    # The same mesh with other weights gives another output (the override really applies).
    assert (tmp_path / "out/characters/hero/body.glb").read_bytes() != (tmp_path / "out/props/crate.glb").read_bytes()


def test_config_batch_table_and_explicit_config_file(tmp_path):
    src = _config_tree(tmp_path, '[batch]\ninclude = ["props/**"]\nformat = "gltf"\njobs = 1\n')
    run = batch(src, "-o", tmp_path / "out", "-q")
    assert run.with_status("ok") == ["props/crate.obj"] and run.summary["jobs"] == 1
    assert (tmp_path / "out/props/crate.gltf").is_file() and (tmp_path / "out/props/crate.bin").is_file()
    other = tmp_path / "other.toml"
    other.write_text('[batch]\nexclude = ["props/**"]\n')
    run = batch(src, "-o", tmp_path / "out2", "-q", "--config", other)
    assert run.with_status("ok") == ["characters/hero/body.obj"]


@pytest.mark.parametrize(
    "config, problem",
    [
        (
            "[bake]\nwieght = 'area'\n",
            "unknown key 'bake.wieght' (known: compress, crease, method, morph_tangents, overwrite, strict, unwrap, weight)",
        ),
        ("[bake]\ncrease = 'sharp'\n", "'bake.crease' must be int or float, got 'sharp'"),
        ("[bake]\ncrease = 200\n", "[bake]: --crease must be between 0 and 180 degrees, got 200"),
        ('[overrides]\n"a/**" = { method = "magic" }\n', 'overrides."a/**": unknown tangent method'),
        ("[bach]\n", "unknown table 'bach' (known: batch, bake, overrides, validate)"),
        ("[batch\n", "invalid TOML"),
        ("[batch]\njobs = true\n", "'batch.jobs' must be int, got True"),
    ],
)
def test_bad_config_is_a_usage_error_naming_the_file_and_key(tmp_path, config, problem):
    src = _config_tree(tmp_path, config)
    result = _cli(src, "-o", tmp_path / "out")
    assert result.exit_code == 2
    assert result.stderr.startswith(f"tangentbake: error: {src / 'tangentbake.toml'}: ") and problem in result.stderr
    assert not (tmp_path / "out").exists()  # nothing was done


def _cli_values(**given):
    """Every [batch] key and bake option with the command line's defaults, some replaced."""
    values = {
        "include": (),
        "exclude": (),
        "format": "glb",
        "validate": False,
        "jobs": 0,
        "timeout": None,
        "max_memory": None,
        "max_tasks_per_child": 250,
        "method": "exact",
        "weight": "angle",
        "crease": None,
        "unwrap": "auto",
        "overwrite": False,
    }
    values.update(given)
    return values


def test_merge_options_precedence_without_a_file():
    merged = merge_options(_cli_values(weight="area", max_memory="2G"), {"weight", "max_memory"}, None)
    assert merged.config == BatchConfig()
    assert merged.bake == {**library_defaults(), "weight": "area"}
    assert merged.batch == {
        "include": DEFAULT_INCLUDE,  # nothing given: every format ingest reads
        "exclude": (),
        "format": "glb",
        "validate": False,
        "jobs": 0,
        "timeout": None,
        "max_memory": 2 << 30,
        "max_tasks_per_child": 250,
    }


def test_merge_options_file_beats_defaults_and_the_command_line_beats_the_file(tmp_path):
    path = tmp_path / "tangentbake.toml"
    path.write_text(
        '[batch]\ninclude = ["a/**"]\njobs = 3\nmax_memory = "1G"\nvalidate = true\n'
        '[bake]\nweight = "uniform"\ncrease = 30\n[overrides]\n"b/**" = { crease = 10 }\n'
    )
    # not given on the command line: the file's values
    merged = merge_options(_cli_values(), set(), path)
    assert merged.batch["include"] == ("a/**",) and merged.batch["jobs"] == 3
    assert merged.batch["max_memory"] == 1 << 30 and merged.batch["validate"] is True
    assert merged.bake == {**library_defaults(), "weight": "uniform", "crease": 30}
    assert merged.config.path == path and [glob for glob, _, _ in merged.config.overrides] == ["b/**"]
    # given: the command line's, even where it equals a default
    merged = merge_options(_cli_values(jobs=0, weight="angle", crease=45.0), {"jobs", "weight", "crease"}, path)
    assert merged.batch["jobs"] == 0 and merged.batch["include"] == ("a/**",)
    assert merged.bake["weight"] == "angle" and merged.bake["crease"] == 45.0
    # the [overrides] still beat the command line per file
    resolver = OptionsResolver(merged.config, merged.bake)
    assert resolver.options_for("b/x.obj").ingest.crease == 10 and resolver.options_for("c/x.obj").ingest.crease == 45


def test_merge_options_refuses_bad_values_and_missing_keys(tmp_path):
    with pytest.raises(OptionsError, match="--max-memory must be a size"):
        merge_options(_cli_values(max_memory="lots"), {"max_memory"}, None)
    with pytest.raises(OptionsError, match="configuration file not found"):
        merge_options(_cli_values(), set(), tmp_path / "missing.toml")
    values = _cli_values()
    del values["timeout"]
    with pytest.raises(ValueError, match="no command-line value for timeout"):
        merge_options(values, set(), None)


def test_config_file_is_the_given_one_else_the_trees_own(tmp_path):
    assert config_file(tmp_path, None) is None
    (tmp_path / "tangentbake.toml").write_text("")
    assert config_file(tmp_path, None) == tmp_path / "tangentbake.toml"
    assert config_file(tmp_path, str(tmp_path / "other.toml")) == tmp_path / "other.toml"


# --- hashing and the manifest -----------------------------------------------------------------


def test_gltf_dependencies_include_buffers_and_images_with_percent_escapes(tmp_path):
    shutil.copytree(FIXTURES / "BoxWithSpaces", tmp_path / "box")
    assert dependencies(str(tmp_path), "box/Box With Spaces.gltf") == [
        "box/Box With Spaces.bin",
        "box/Normal Map.png",
        "box/Roughness Metallic.png",
        "box/glTF Logo With Spaces.png",
    ]
    first, inputs = fingerprint(str(tmp_path), "box/Box With Spaces.gltf", None)
    assert list(inputs)[0] == "box/Box With Spaces.gltf" and len(inputs) == 5
    (tmp_path / "box/Normal Map.png").write_bytes(b"changed")
    assert fingerprint(str(tmp_path), "box/Box With Spaces.gltf", inputs)[0] != first


def test_editing_the_normal_map_of_an_fbx_redoes_it(tmp_path):
    # No parser finds an FBX's texture references before the bake; the bake names them
    # (depends_on) and the manifest fingerprints them from then on.
    src = tmp_path / "src" / "food"
    src.mkdir(parents=True)
    for name in ("Avocado.fbx", "Avocado_normal.png"):
        shutil.copy(FIXTURES / "FbxUsd" / name, src / name)
    out = tmp_path / "out"
    first = batch(tmp_path / "src", "-o", out, "-q")
    assert first.with_status("ok") == ["food/Avocado.fbx"]
    entry = json.loads((out / ".tangentbake-manifest.json").read_text())
    entries = entry.get("entries", entry)
    assert sorted(entries["food/Avocado.fbx"]["inputs"]) == ["food/Avocado.fbx", "food/Avocado_normal.png"]
    assert batch(tmp_path / "src", "-o", out, "-q").with_status("skipped") == ["food/Avocado.fbx"]
    texture = src / "Avocado_normal.png"
    texture.write_bytes(texture.read_bytes() + b"\0")  # trailing bytes after IEND: still a PNG
    again = batch(tmp_path / "src", "-o", out, "-q")
    assert again.with_status("ok") == ["food/Avocado.fbx"]
    assert again.by_path()["food/Avocado.fbx"]["reason"] == "input changed"
    assert batch(tmp_path / "src", "-o", out, "-q").with_status("skipped") == ["food/Avocado.fbx"]


def _has_normal_map(out: Path) -> bool:
    from tangentbake.gltf.reader import read_gltf

    (output,) = [p for p in out.rglob("*") if p.suffix in (".glb", ".gltf")]
    return any("normalTexture" in m for m in read_gltf(output).gltf.json.get("materials", []))


def test_adding_the_missing_normal_map_of_an_fbx_redoes_it(tmp_path):
    # The FBX names Avocado_normal.png, which is not there at the first bake: the bake says it
    # lost the map, the manifest fingerprints the missing file, and its arrival redoes the asset
    # and the rebake no longer loses it.
    src = tmp_path / "src" / "food"
    src.mkdir(parents=True)
    shutil.copy(FIXTURES / "FbxUsd" / "Avocado.fbx", src / "Avocado.fbx")
    out = tmp_path / "out"
    first = batch(tmp_path / "src", "-o", out, "-q")
    assert first.with_status("ok") == ["food/Avocado.fbx"]
    normal_maps = [_has_normal_map(out)]
    entry = json.loads((out / ".tangentbake-manifest.json").read_text())
    inputs = entry.get("entries", entry)["food/Avocado.fbx"]["inputs"]
    assert sorted(inputs) == ["food/Avocado.fbx", "food/Avocado_normal.png"]
    assert inputs["food/Avocado_normal.png"]["hash"] == "missing"
    assert batch(tmp_path / "src", "-o", out, "-q").with_status("skipped") == ["food/Avocado.fbx"]
    shutil.copy(FIXTURES / "FbxUsd" / "Avocado_normal.png", src / "Avocado_normal.png")
    again = batch(tmp_path / "src", "-o", out, "-q")
    assert again.with_status("ok") == ["food/Avocado.fbx"]
    assert again.by_path()["food/Avocado.fbx"]["reason"] == "input changed"
    assert normal_maps + [_has_normal_map(out)] == [False, True]
    assert batch(tmp_path / "src", "-o", out, "-q").with_status("skipped") == ["food/Avocado.fbx"]


def test_journal_survives_a_torn_or_corrupt_tail(tmp_path):
    with Manifest(tmp_path) as manifest:
        manifest.set("a.obj", {"input_hash": "1"})
        manifest.set("b.obj", {"input_hash": "2"})
        manifest.delete("a.obj")
        manifest.set("c.obj", {"input_hash": "3"})
    # close() without compact(): the state is in the journal only (as after kill -9).
    journal = tmp_path / ".tangentbake-manifest.journal"
    lines = journal.read_bytes().splitlines(keepends=True)
    assert len(lines) == 4
    torn = b"".join(lines[:3]) + lines[3][: len(lines[3]) // 2]
    journal.write_bytes(torn)
    with Manifest(tmp_path) as manifest:
        assert manifest.entries == {"b.obj": {"input_hash": "2"}}
    # A line whose checksum does not match is ignored as well.
    journal.write_bytes(lines[1].replace(b'"2"', b'"9"'))
    with Manifest(tmp_path) as manifest:
        assert manifest.entries == {"b.obj": {"input_hash": "2"}}  # from the compacted manifest
    assert journal.read_bytes() == b""  # compacted on open


def test_replaying_a_journal_over_its_own_compaction_changes_nothing(tmp_path):
    with Manifest(tmp_path) as manifest:
        manifest.set("a.obj", {"v": 1})
        manifest.delete("a.obj")
        manifest.set("b.obj", {"v": 2})
        saved = (tmp_path / ".tangentbake-manifest.journal").read_bytes()
        manifest.compact()
    # A kill between the manifest's rename and the journal's truncation leaves both.
    (tmp_path / ".tangentbake-manifest.journal").write_bytes(saved)
    with Manifest(tmp_path) as manifest:
        assert manifest.entries == {"b.obj": {"v": 2}}


def test_a_corrupt_manifest_is_not_trusted(tmp_path):
    src = tmp_path / "src"
    info = make_tree(src, 5, bad=False)
    batch(src, "-o", tmp_path / "out", "-q")
    (tmp_path / "out/.tangentbake-manifest.json").write_text("{ not json")
    run = batch(src, "-o", tmp_path / "out")
    assert run.with_status("ok") == info["good"]  # redone, not skipped
    assert "unreadable manifest" in run.stderr and "every file will be redone" in run.stderr


def test_a_second_batch_on_the_same_output_is_refused(tmp_path):
    (tmp_path / "src").mkdir()
    (tmp_path / "out").mkdir()
    with Manifest(tmp_path / "out"):
        result = _cli(tmp_path / "src", "-o", tmp_path / "out")
        assert result.exit_code == 2 and "another tangentbake batch is writing this folder" in result.stderr
        with pytest.raises(OutputError):
            Manifest(tmp_path / "out").open()


# --- formats, validation, collisions, errors ------------------------------------------------------


def test_gltf_output_copies_textures_and_passes_the_validator(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(FIXTURES / "Avocado", src / "food/Avocado")
    shutil.copytree(FIXTURES / "BoxWithSpaces", src / "box")
    run = batch(src, "-o", tmp_path / "out", "--format", "gltf", "--replace-tangents", "-q")
    assert run.exit_code == 0
    files = run.by_path()["food/Avocado/Avocado.gltf"]["files"]
    assert sorted(files) == [
        "food/Avocado/Avocado.bin",
        "food/Avocado/Avocado.gltf",
        "food/Avocado/Avocado_baseColor.png",
        "food/Avocado/Avocado_normal.png",
        "food/Avocado/Avocado_roughnessMetallic.png",
    ]
    assert (tmp_path / "out/food/Avocado/Avocado_normal.png").read_bytes() == (
        src / "food/Avocado/Avocado_normal.png"
    ).read_bytes()
    assert_valid_gltf(tmp_path / "out/food/Avocado/Avocado.gltf", tmp_path / "out/box/Box With Spaces.gltf")


def test_validate_fails_a_file_with_bad_tangents_and_writes_nothing_for_it(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(FIXTURES / "Cube", src / "Cube")  # its supplied tangents have the wrong sign for glTF
    torus, _ = generate.torus(10, 6)
    write_glb(src / "torus.glb", torus)
    run = batch(src, "-o", tmp_path / "out", "--validate", "-q")
    cube = run.by_path()["Cube/Cube.gltf"]
    assert cube["status"] == "failed" and cube["error"]["code"] == "validation"
    assert "TANGENT_SIGN_MISMATCH" in cube["error"]["message"] and cube["validation"]["errors"] >= 1
    assert run.by_path()["torus.glb"]["status"] == "ok" and run.by_path()["torus.glb"]["validation"]["errors"] == 0
    assert sorted(output_files(tmp_path / "out")) == ["torus.glb"]
    assert run.exit_code == 1
    # Re-baked tangents (--overwrite) pass.
    fixed = batch(src, "-o", tmp_path / "out", "--validate", "--replace-tangents", "-q")
    assert fixed.exit_code == 0 and fixed.by_path()["Cube/Cube.gltf"]["validation"]["errors"] == 0


def test_two_inputs_with_one_output_both_fail(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    sphere, _ = generate.uv_sphere(8, 6)
    write_obj(src / "rock.obj", sphere)
    shutil.copy(FIXTURES / "NormalTangentTest/NormalTangentTest.glb", src / "rock.glb")
    run = batch(src, "-o", tmp_path / "out", "-q")
    assert run.with_status("failed") == ["rock.glb", "rock.obj"]
    assert run.by_path()["rock.obj"]["error"]["message"] == (
        f"{src / 'rock.obj'}: its output rock.glb is also the output of rock.glb; rename one of them or --exclude it"
    )
    assert output_files(tmp_path / "out") == {}


def test_missing_source_is_a_usage_error(tmp_path):
    result = _cli(tmp_path / "src", "-o", tmp_path / "out")
    assert result.exit_code == 2 and result.stderr == f"tangentbake: error: {tmp_path / 'src'}: source folder not found\n"


def test_a_file_as_source_is_a_usage_error(tmp_path):
    (tmp_path / "src").write_text("x")
    result = _cli(tmp_path / "src", "-o", tmp_path / "out")
    assert result.exit_code == 2 and "is a file" in result.stderr  # click's own check of SRC_DIR


def test_output_equal_to_source_is_refused(tmp_path):
    (tmp_path / "src").mkdir()
    result = _cli(tmp_path / "src", "-o", tmp_path / "src")
    assert result.exit_code == 2 and "the output folder must differ from the source folder" in result.stderr


def test_output_inside_source_is_not_walked(tmp_path):
    src = tmp_path / "src"
    info = make_tree(src, 6, bad=False)
    run = batch(src, "-o", src / "baked", "-q")
    assert run.with_status("ok") == info["good"]
    assert batch(src, "-o", src / "baked", "-q").with_status("skipped") == info["good"]


def test_report_file_is_sorted_ndjson_with_the_summary_last(tmp_path):
    src = tmp_path / "src"
    info = make_tree(src, 12)
    report = tmp_path / "report.json"
    result = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "out"), "--report", str(report)])
    assert result.exit_code == 1 and result.stdout == ""
    lines = [json.loads(line) for line in report.read_text().splitlines()]
    paths = [r["path"] for r in lines[:-1]]
    assert paths == sorted(info["good"] + list(info["bad"]))
    assert lines[-1]["type"] == "summary" and lines[-1]["failed"] == 20
    assert {"path", "status", "error", "counts", "timings"} <= set(lines[0])


def test_help_has_an_example_and_the_command_is_documented():
    result = CliRunner().invoke(main, ["batch", "--help"])
    assert result.exit_code == 0 and "Example:" in result.output and "tangentbake batch assets/" in result.output
    for option in (
        "--include",
        "--exclude",
        "--jobs",
        "--timeout",
        "--max-memory",
        "--shard",
        "--scheduler",
        "--report",
        "--prune",
        "--force",
        "--validate",
        "--weight",
        "--config",
    ):
        assert option in result.output
    text = (DOCS / "batch.md").read_text()
    for option in ("--include", "--max-memory", "--shard", "--scheduler", "--report", "tangentbake.toml", "manifest"):
        assert option in text


def test_bake_and_batch_share_the_bake_options():
    bake = CliRunner().invoke(main, ["bake", "--help"]).output
    batch_help = CliRunner().invoke(main, ["batch", "--help"]).output
    for option in ("--method", "--weight", "--crease", "--unwrap", "--replace-tangents"):
        line = next(line for line in bake.splitlines() if line.strip().startswith(option))
        assert line in batch_help


# --- small helpers ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, value", [("512M", 512 << 20), ("2G", 2 << 30), ("1.5GiB", 3 << 29), ("1000", 1000), ("64k", 64 << 10)]
)
def test_parse_size(text, value):
    assert parse_size(text) == value


def test_parse_size_rejects_nonsense():
    with pytest.raises(OptionsError, match="--max-memory must be a size such as 512M or 4G, got 'lots'"):
        parse_size("lots")


class _Terminal(io.StringIO):
    def isatty(self):
        return True


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_progress_line_on_a_terminal_and_in_a_log():
    terminal, clock = _Terminal(), _Clock()
    progress = Progress(10, terminal, clock=clock)
    clock.now += 1.0
    progress.advance()
    clock.now += 1.0
    progress.advance(failed=True)  # 2 of 10 in 2 s: 8 s left
    progress.message("tangentbake: input: x.obj: broken")
    progress.close()
    line = "batch [####....................] 2/10  1 failed  1.0 files/s, about 8s left"
    assert terminal.getvalue() == (
        "\r\x1b[Kbatch [##......................] 1/10  0 failed  1.0 files/s, about 9s left"
        "\r\x1b[K" + line + "\r\x1b[Ktangentbake: input: x.obj: broken\n\r\x1b[K" + line + "\r\x1b[K" + line + "\n"
    )
    log, clock = io.StringIO(), _Clock()
    progress = Progress(3, log, clock=clock)
    for _ in range(3):
        clock.now += 4.0  # a line every 10 s, then the last one
        progress.advance()
    progress.close()
    assert log.getvalue() == (
        "batch [########................] 1/3  0 failed  0.2 files/s, about 8s left\n"
        "batch [########################] 3/3  0 failed  0.2 files/s\n"
    )


def test_every_batch_option_is_read_by_the_command_or_merged_with_the_config():
    """An option the command neither takes by name nor hands to merge_options would be accepted
    and ignored: none is."""
    import inspect

    from tangentbake.batch.command import _PARAMETER
    from tangentbake.batch.command import batch as command
    from tangentbake.batch.config import BATCH_TYPES, MAP_TYPES
    from tangentbake.cli_options import BAKE_OPTION_NAMES

    named = {name for name, p in inspect.signature(command.callback).parameters.items() if p.kind is p.POSITIONAL_OR_KEYWORD}
    merged = {_PARAMETER.get(key, key) for key in (*BATCH_TYPES, *BAKE_OPTION_NAMES, *MAP_TYPES, "bake_maps")}
    exposed = {param.name for param in command.params if param.expose_value}
    assert not named & merged
    assert exposed == (named | merged) - {"ctx"}


def test_bake_and_batch_lines_say_the_time_left_the_same_way():
    from tangentbake.io import progress as line_io

    for elapsed, expected in [(3.0, "about 9s left"), (100.0, "about 5:00 left"), (1500.0, "about 1:15:00 left")]:
        clock = _Clock()
        bake = line_io.Task("bake", 4, True, _Terminal(), clock)
        batch = Progress(4, _Terminal(), clock=clock)
        clock.now += elapsed
        bake.set(1)
        batch.done = 1
        assert bake.line().endswith(", " + expected) and batch.line().endswith(", " + expected), (bake.line(), batch.line())
    assert line_io.eta(59.4) == "59s" and line_io.eta(59.6) == "1:00" and line_io.eta(3599.6) == "1:00:00"


def test_prune_keeps_a_texture_another_gltf_output_still_uses(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(FIXTURES / "Avocado", src / "food", ignore=shutil.ignore_patterns("*.md"))
    shutil.copy(src / "food/Avocado.gltf", src / "food/Avocado2.gltf")  # same .bin and textures
    out = tmp_path / "out"
    assert batch(src, "-o", out, "--format", "gltf", "-q").exit_code == 0
    texture = out / "food/Avocado_normal.png"
    assert texture.is_file()
    # Both copy the shared textures; neither may then look modified to the next runs.
    for _ in range(2):
        assert batch(src, "-o", out, "--format", "gltf", "-q").with_status("skipped") == [
            "food/Avocado.gltf",
            "food/Avocado2.gltf",
        ]
    (src / "food/Avocado2.gltf").write_text((src / "food/Avocado2.gltf").read_text() + " ")
    assert batch(src, "-o", out, "--format", "gltf", "-q").with_status("ok") == ["food/Avocado2.gltf"]
    assert batch(src, "-o", out, "--format", "gltf", "-q").summary["tasks"] == 0
    (src / "food/Avocado2.gltf").unlink()
    pruned = batch(src, "-o", out, "--format", "gltf", "--prune", "-q")
    assert pruned.with_status("pruned") == ["food/Avocado2.gltf"]
    assert sorted(pruned.by_path()["food/Avocado2.gltf"]["files"]) == ["food/Avocado2.bin", "food/Avocado2.gltf"]
    assert texture.is_file() and (out / "food/Avocado.gltf").is_file()
    (src / "food/Avocado.gltf").unlink()
    batch(src, "-o", out, "--format", "gltf", "--prune", "-q")
    assert not (out / "food").exists()  # the last user gone: textures and the empty folder too


def test_unwritable_output_folder_is_a_usage_error(tmp_path):
    import os

    if os.geteuid() == 0:
        # root writes anywhere; a path under a regular file can never be a folder
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "out"
    else:  # pragma: no cover - CI runs as root
        (tmp_path / "locked").mkdir(mode=0o500)
        out = tmp_path / "locked" / "out"
    (tmp_path / "src").mkdir()
    result = _cli(tmp_path / "src", "-o", out)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"tangentbake: error: {out}: cannot write to the output folder (")


# --- durability: one flush per batch instead of an fsync per output ----------------------------


def _count_fsyncs(monkeypatch):
    import os as os_module

    calls = []
    real = os_module.fsync

    def counting(fd):
        calls.append(fd)
        real(fd)

    monkeypatch.setattr(os_module, "fsync", counting)
    return calls


def test_bake_fsyncs_every_file_it_writes(tmp_path, monkeypatch):
    from tangentbake.bake.run import bake_file

    primitive, _ = generate.torus(12, 8)
    write_obj(tmp_path / "t.obj", primitive)
    calls = _count_fsyncs(monkeypatch)
    summary = bake_file(tmp_path / "t.obj", tmp_path / "t.gltf")
    assert len(summary["files"]) == 2 and len(calls) == 2  # .gltf and .bin
    calls.clear()
    summary = bake_file(tmp_path / "t.obj", tmp_path / "u.gltf", durable=False)
    assert len(summary["files"]) == 2 and calls == []
    assert_valid_gltf(tmp_path / "u.gltf")


def test_a_local_batch_flushes_the_output_once_before_compacting(tmp_path, monkeypatch):
    import tangentbake.batch.runner as runner

    src = tmp_path / "src"
    src.mkdir()
    for index in range(3):
        write_obj(src / f"m{index}.obj", generate.torus(8 + index, 6)[0])
    events = []
    monkeypatch.setattr(runner, "sync_filesystem", lambda folder: events.append(("sync", Path(folder))))
    compact = Manifest.compact

    def recorded_compact(self, force=True):
        if force or not self._clean:  # the calls that write the manifest
            events.append(("compact", None))
        compact(self, force)

    monkeypatch.setattr(Manifest, "compact", recorded_compact)
    import tangentbake.batch.pool as pool

    sent = []
    real_run = pool.LocalPool.run
    monkeypatch.setattr(
        pool.LocalPool, "run", lambda self, tasks, *a, **k: (sent.extend(tasks), real_run(self, tasks, *a, **k))[1]
    )
    run = batch(src, "-o", tmp_path / "out", "-q", "--jobs", 1)
    assert run.exit_code == 0 and run.summary["ok"] == 3
    assert len(sent) == 3 and not any(task["durable"] for task in sent)  # workers skip the per-file fsync
    # opening compacts the old state; after the work: one flush of OUT, then the compaction
    assert events == [("compact", None), ("sync", (tmp_path / "out").resolve()), ("compact", None)]
    events.clear()
    assert batch(src, "-o", tmp_path / "out", "-q").summary["tasks"] == 0
    # nothing baked, nothing to flush; the stats this run settled (the sources are seconds old)
    # are written once, at the end
    assert events in ([], [("compact", None)])


def test_an_atomic_write_that_fails_names_the_file_never_its_temporary_file(tmp_path, monkeypatch):
    import errno

    from tangentbake.batch import manifest
    from tangentbake.errors import OutputError
    from tangentbake.io.files import umask

    target = tmp_path / "report.json"
    target.write_bytes(b"before")

    def failing(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(manifest.os, "fsync", failing)
    with pytest.raises(OutputError) as caught:
        manifest.write_atomic(target, b"after")
    assert str(caught.value) == f"{target}: cannot write (Input/output error)" and caught.value.reason == "Input/output error"
    assert target.read_bytes() == b"before" and sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]
    monkeypatch.undo()
    manifest.write_atomic(target, b"after")
    assert target.read_bytes() == b"after" and target.stat().st_mode & 0o777 == 0o666 & ~umask()
