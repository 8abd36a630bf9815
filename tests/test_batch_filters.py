"""Batch filters select files; they never make an output orphaned, and a refused run touches nothing.

A file that --include / --exclude (on the command line or in tangentbake.toml) or --shard leave
out is not part of the run: its output and its manifest entry stay as they are, --prune never
deletes it, and a later run without the filter still finds it up to date. Only an output whose
input is gone from SRC is orphaned. And a run refused for a bad option (exit 2) leaves OUT
exactly as it was, or absent if it was.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from batch_cli import batch
from batch_tree import write_good
from click.testing import CliRunner

from tangentbake.batch import BatchOptions, run_batch
from tangentbake.batch.config import BatchConfig
from tangentbake.batch.walk import GlobSet, Presence, shard_of, walk
from tangentbake.cli import main
from tangentbake.errors import OptionsError

GOOD = [
    "heavy/deep/f.obj",
    "heavy/d.obj",
    "heavy/e.ply",
    "props/g.glb",
    "props/h.ply",
    "raw/a.obj",
    "raw/c.glb",
    "raw/sub/b.ply",
]
BROKEN = "heavy/broken.obj"  # an input error: remembered in the manifest as a failure
ALL = sorted(GOOD + [BROKEN])
HEAVY = sorted(p for p in ALL if p.startswith("heavy/"))
RAW = sorted(p for p in ALL if p.startswith("raw/"))
MANIFEST = ".tangentbake-manifest.json"


def _cli(*args):
    return CliRunner().invoke(main, ["batch", *map(str, args)])


def _glb(relative: str) -> str:
    return os.path.splitext(relative)[0] + ".glb"


def snapshot(folder: Path) -> dict:
    """Every file and folder under ``folder``, hidden ones included: {relative: (bytes, mtime_ns)}
    for files, None for folders; {} when the folder does not exist."""
    found = {}
    for path in sorted(folder.rglob("*")):
        relative = path.relative_to(folder).as_posix()
        found[relative] = (path.read_bytes(), path.stat().st_mtime_ns) if path.is_file() else None
    return found


def entries(out: Path, name: str = MANIFEST) -> dict:
    tree = json.loads((out / name).read_text(encoding="utf-8"))
    return tree["entries"]


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """A tree (8 good files, one broken) and its first, unfiltered batch."""
    root = tmp_path_factory.mktemp("filters")
    src = root / "src"
    for index, relative in enumerate(GOOD):
        write_good(src / relative, index)
    (src / BROKEN).write_bytes(bytes(range(256)) * 8)
    out = root / "out"
    first = batch(src, "-o", out, "--jobs", 2, "-q")
    assert first.exit_code == 1
    assert first.with_status("ok") == sorted(GOOD) and first.with_status("failed") == [BROKEN]
    assert sorted(entries(out)) == ALL and entries(out)[BROKEN]["status"] == "failed"
    return root


@pytest.fixture
def tree(baked, tmp_path):
    """A private copy of the baked tree: SRC and OUT (manifest included, output mtimes kept)."""
    shutil.copytree(baked / "src", tmp_path / "src")
    shutil.copytree(baked / "out", tmp_path / "out")
    return tmp_path


def _without_stats(manifest_entries: dict) -> dict:
    """The entries with the file statuses kept beside the input hashes left out."""
    return {
        path: {**entry, "inputs": {name: value["hash"] for name, value in entry["inputs"].items()}}
        for path, entry in manifest_entries.items()
    }


def _visible(snap: dict) -> dict:
    return {k: v for k, v in snap.items() if not any(part.startswith(".") for part in k.split("/"))}


# Each filter and the files it selects (written out by hand, not computed by the code under test).
# "config": [batch] keys written to SRC/tangentbake.toml for the filtered run only;
# "config_file": the same, given with --config from outside SRC.
FILTERS = {
    "exclude": ({"args": ["--exclude", "heavy/**"]}, sorted(set(ALL) - set(HEAVY))),
    "include": ({"args": ["--include", "raw/**"]}, RAW),
    "config-exclude": ({"config": 'exclude = ["heavy/**"]'}, sorted(set(ALL) - set(HEAVY))),
    "config-include": ({"config": 'include = ["raw/**"]'}, RAW),
    "config-file-exclude": ({"config_file": 'exclude = ["heavy/**", "props/*.ply"]'}, ["props/g.glb"] + RAW),
    "include-and-exclude": ({"args": ["--include", "raw/**", "--exclude", "*.ply"]}, ["raw/a.obj", "raw/c.glb"]),
    "exclude-a-name-at-any-depth": ({"args": ["--exclude", "*.obj"]}, ["heavy/e.ply", "props/g.glb", "props/h.ply"] + RAW[1:]),
    "cli-include-and-config-exclude": (
        {"args": ["--include", "*.obj"], "config": 'exclude = ["heavy/**"]'},
        ["raw/a.obj"],
    ),
    "excluded-folder": ({"args": ["--exclude", "heavy/deep/"]}, sorted(set(ALL) - {"heavy/deep/f.obj"})),
}


def _filtered_run(root: Path, spec: dict, *extra):
    src, out = root / "src", root / "out"
    args = list(spec.get("args", []))
    if "config" in spec:
        (src / "tangentbake.toml").write_text("[batch]\n" + spec["config"] + "\n")
    if "config_file" in spec:
        (root / "filters.toml").write_text("[batch]\n" + spec["config_file"] + "\n")
        args += ["--config", root / "filters.toml"]
    try:
        return batch(src, "-o", out, *args, *extra)
    finally:
        (src / "tangentbake.toml").unlink(missing_ok=True)


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_a_filtered_prune_run_deletes_nothing_whose_input_exists(tree, name):
    spec, selected = FILTERS[name]
    out = tree / "out"
    before, manifest_before = snapshot(out), entries(out)
    run = _filtered_run(tree, spec, "--prune")
    unselected = sorted(set(ALL) - set(selected))
    assert unselected, "a filter that leaves nothing out tests nothing"
    # Only the selected files are reported: no orphaned or pruned records, nothing redone.
    assert sorted(r["path"] for r in run.records) == selected
    assert run.with_status("orphaned") == [] and run.with_status("pruned") == []
    assert run.with_status("skipped") == [p for p in selected if p != BROKEN]
    assert run.with_status("failed") == ([BROKEN] if BROKEN in selected else [])
    # Honest counts: the files of the run, and the earlier ones it left alone.
    s = run.summary
    assert (s["files"], s["skipped"], s["orphaned"], s["pruned"], s["unselected"], s["tasks"]) == (
        len(selected),
        len([p for p in selected if p != BROKEN]),
        0,
        0,
        len(unselected),
        0,
    )
    assert s["ok"] + s["failed"] + s["skipped"] == s["files"]
    assert s["exit_code"] == (1 if BROKEN in selected else 0)
    # Every output (every byte and mtime) is still there, and the manifest entries of the
    # files left out are exactly what they were (a remembered failure too).
    assert _visible(snapshot(out)) == _visible(before)
    after = entries(out)
    assert sorted(after) == ALL
    assert {p: after[p] for p in unselected} == {p: manifest_before[p] for p in unselected}
    # A later run without the filter finds every file up to date: no mesh work at all.
    again = batch(tree / "src", "-o", out, "-q")
    assert again.summary["tasks"] == 0 and again.with_status("skipped") == sorted(GOOD)
    assert again.with_status("failed") == [BROKEN] and again.by_path()[BROKEN]["cached"] is True
    assert again.summary["unselected"] == 0 and again.summary["orphaned"] == 0
    assert _visible(snapshot(out)) == _visible(before)


def test_the_reported_scenario_config_exclude_then_prune_keeps_heavy(tree):
    # tangentbake.toml: exclude = ["heavy/**"]; `batch SRC -o OUT --prune` kept deleting
    # OUT/heavy/ while SRC/heavy/*.obj still existed.
    src, out = tree / "src", tree / "out"
    (src / "tangentbake.toml").write_text('[batch]\nexclude = ["heavy/**"]\n')
    run = batch(src, "-o", out, "--prune")
    assert run.exit_code == 0
    assert all(r["status"] == "skipped" for r in run.records) and not any(r["path"].startswith("heavy/") for r in run.records)
    for relative in HEAVY:
        if relative != BROKEN:
            assert (out / _glb(relative)).is_file(), relative
    assert run.summary["unselected"] == len(HEAVY)
    assert f"{len(HEAVY)} not selected (left as they were)" in run.stderr
    assert "orphaned" not in run.stderr and "pruned" not in run.stderr
    (src / "tangentbake.toml").unlink()
    assert batch(src, "-o", out, "-q").summary["tasks"] == 0


def test_only_inputs_gone_from_the_tree_are_orphaned_and_pruned_even_under_a_filter(tree):
    src, out = tree / "src", tree / "out"
    # One input gone inside the selection, one gone inside the excluded part, and the broken
    # file (a remembered failure) gone too.
    for relative in ("raw/a.obj", "heavy/d.obj", BROKEN):
        (src / relative).unlink()
    run = batch(src, "-o", out, "--exclude", "heavy/**", "-q")
    assert run.with_status("orphaned") == ["heavy/d.obj", "raw/a.obj"]
    assert run.by_path()["heavy/d.obj"]["reason"] == "input vanished"
    assert run.by_path()["raw/a.obj"]["files"] == ["raw/a.glb"]
    assert (out / "raw/a.glb").is_file() and (out / "heavy/d.glb").is_file()
    # unselected: the heavy files that still exist (the vanished failure is dropped, not counted)
    assert run.summary["unselected"] == 2 and run.summary["orphaned"] == 2
    assert BROKEN not in entries(out)

    pruned = batch(src, "-o", out, "--exclude", "heavy/**", "--prune", "-q")
    assert pruned.with_status("pruned") == ["heavy/d.obj", "raw/a.obj"]
    assert not (out / "raw/a.glb").exists() and not (out / "heavy/d.glb").exists()
    assert (out / "heavy/e.glb").is_file() and (out / "heavy/deep/f.glb").is_file()
    assert sorted(entries(out)) == sorted(set(GOOD) - {"raw/a.obj", "heavy/d.obj"})
    again = batch(src, "-o", out, "-q", "--prune")
    assert again.summary["tasks"] == 0 and again.with_status("pruned") == [] and again.exit_code == 0


def test_an_input_behind_a_folder_link_or_in_a_hidden_folder_is_gone(tree):
    src, out = tree / "src", tree / "out"
    # A folder moved away and linked back: the walk does not follow folder links,
    # so its files are gone from the tree even though the path still opens.
    shutil.move(src / "raw/sub", tree / "elsewhere")
    (src / "raw/sub").symlink_to(tree / "elsewhere", target_is_directory=True)
    # A folder renamed hidden: never walked, so gone.
    (src / "props").rename(src / ".props")
    run = batch(src, "-o", out, "--include", "heavy/**", "--prune", "-q")
    assert run.with_status("pruned") == ["props/g.glb", "props/h.ply", "raw/sub/b.ply"]
    assert run.summary["unselected"] == 2  # raw/a.obj and raw/c.glb
    assert (out / "raw/a.glb").is_file() and not (out / "raw/sub").exists() and not (out / "props").exists()


def test_a_shard_never_orphans_the_files_of_other_shards(tree):
    src, out = tree / "src", tree / "out"
    first = [p for p in ALL if shard_of(p, 2) == 1]
    second = [p for p in ALL if shard_of(p, 2) == 2]
    assert first and second
    before = _visible(snapshot(out))
    # A sharded run after an unsharded one: its own (new) manifest, so its files are redone
    # once, identically; the other shard's outputs are neither reported nor deleted.
    run = batch(src, "-o", out, "--shard", "1/2", "--prune", "-q")
    assert sorted(r["path"] for r in run.records) == first
    assert run.with_status("pruned") == [] and run.with_status("orphaned") == []
    assert run.summary["unselected"] == 0 and run.summary["files"] == len(first)
    after = _visible(snapshot(out))
    assert sorted(after) == sorted(before)
    assert {k: v and v[0] for k, v in after.items()} == {k: v and v[0] for k, v in before.items()}  # same bytes
    untouched = {_glb(p) for p in second if p != BROKEN}
    assert {k: after[k] for k in untouched} == {k: before[k] for k in untouched}
    # The unsharded manifest still finds the other shard's files up to date.
    again = batch(src, "-o", out, "-q")
    redone = {r["path"] for r in again.records if r["status"] == "ok"}
    assert redone <= set(first)  # rewritten by the shard run (new mtimes), identical bytes
    assert {p for p in second if p != BROKEN} <= set(again.with_status("skipped"))


def test_a_filter_inside_a_shard_keeps_the_shards_other_files(tree):
    src, out = tree / "src", tree / "out"
    mine = [p for p in ALL if shard_of(p, 2) == 1]
    heavy_mine = [p for p in mine if p.startswith("heavy/")]
    assert heavy_mine and len(heavy_mine) < len(mine)
    batch(src, "-o", out, "--shard", "1/2", "-q")
    shard_manifest = ".tangentbake-manifest.shard-1-of-2.json"
    before, manifest_before = _visible(snapshot(out)), entries(out, shard_manifest)
    run = batch(src, "-o", out, "--shard", "1/2", "--exclude", "heavy/**", "--prune", "-q")
    assert sorted(r["path"] for r in run.records) == sorted(set(mine) - set(heavy_mine))
    assert run.with_status("pruned") == [] and run.summary["unselected"] == len(heavy_mine)
    assert _visible(snapshot(out)) == before
    # The files left out keep their entries exactly; the selected ones were checked, so only the
    # statuses recorded beside their hashes may have been settled since (hashing.py).
    after = entries(out, shard_manifest)
    assert {p: after[p] for p in heavy_mine} == {p: manifest_before[p] for p in heavy_mine}
    assert _without_stats(after) == _without_stats(manifest_before)
    again = batch(src, "-o", out, "--shard", "1/2", "-q")
    assert again.summary["tasks"] == 0 and sorted(r["path"] for r in again.records) == mine


def test_the_library_applies_the_same_rule(tree):
    src, out = tree / "src", tree / "out"
    result = run_batch(src, out, BatchOptions(exclude=("heavy/**",), prune=True, jobs=1))
    assert result.exit_code == 0 and result.summary["unselected"] == len(HEAVY) and result.summary["pruned"] == 0
    assert all((out / _glb(p)).is_file() for p in HEAVY if p != BROKEN)


# --- presence: what an unfiltered walk would find -------------------------------------------


def test_presence_agrees_with_an_unfiltered_walk(tmp_path):
    src = tmp_path / "src"
    for relative in ("a.obj", "x/b.obj", "x/y/c.ply", ".hidden/d.obj", "x/.e.obj", "out/f.obj", "real/g.obj"):
        (src / relative).parent.mkdir(parents=True, exist_ok=True)
        (src / relative).write_text("v 0 0 0\n")
    (src / "link").symlink_to(src / "real", target_is_directory=True)  # a folder link: not walked
    (src / "h.obj").symlink_to(src / "a.obj")  # a file link: walked
    (src / "folder.obj").mkdir()  # a folder, not a file
    walked = set(walk(src, GlobSet(["*"]), GlobSet([]), skip_dir=src / "out"))
    present = Presence(src, skip_dir=src / "out")
    candidates = [
        "a.obj",
        "x/b.obj",
        "x/y/c.ply",
        ".hidden/d.obj",
        "x/.e.obj",
        "out/f.obj",
        "real/g.obj",
        "link/g.obj",
        "h.obj",
        "folder.obj",
        "missing.obj",
        "x/missing/z.obj",
        "a.obj/z.obj",
    ]
    assert {c for c in candidates if present(c)} == walked & set(candidates)
    assert walked & set(candidates) == {"a.obj", "x/b.obj", "x/y/c.ply", "real/g.obj", "h.obj"}


# --- refused options leave OUT as it was ------------------------------------------------------

BAD_OPTIONS = {
    "crease-nan": ["--crease", "nan"],
    "crease-range": ["--crease", "200"],
    "absolute-include": ["--include", "/abs/**"],
    "empty-exclude": ["--exclude", ""],
    "shard": ["--shard", "3/2"],
    "max-memory": ["--max-memory", "lots"],
    "jobs": ["--jobs", "-1"],
    "format": ["--format", "obj"],
    "weight": ["--weight", "heavy"],
    "timeout": ["--timeout", "0"],
    "unknown-option": ["--frobnicate"],
    "missing-config": ["--config", "{root}/missing.toml"],
    "bad-config-key": ["--config", "{root}/bad.toml"],
    "config-bad-glob": ["--config", "{root}/badglob.toml"],
    "report-folder": ["--report", "{root}/bad.toml/report.json"],  # a missing folder is created; a file is no folder
    "scheduler": ["--scheduler", "http://localhost:1"],
}


def _bad_args(root: Path, name: str) -> list[str]:
    (root / "bad.toml").write_text("[batch]\njobz = 3\n")
    (root / "badglob.toml").write_text('[batch]\nexclude = ["/abs"]\n')
    return [arg.replace("{root}", str(root)) for arg in BAD_OPTIONS[name]]


@pytest.mark.parametrize("name", sorted(BAD_OPTIONS))
def test_a_refused_option_leaves_an_existing_output_exactly_as_it_was(tree, name):
    out = tree / "out"
    before = snapshot(out)
    assert MANIFEST in before
    result = _cli(tree / "src", "-o", out, *_bad_args(tree, name))
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert snapshot(out) == before


@pytest.mark.parametrize("name", sorted(BAD_OPTIONS))
def test_a_refused_option_creates_no_output_folder(tree, name):
    out = tree / "new" / "out"
    result = _cli(tree / "src", "-o", out, *_bad_args(tree, name))
    assert result.exit_code == 2, result.output
    assert not (tree / "new").exists()


def test_option_errors_are_one_line_naming_the_option(tree):
    result = _cli(tree / "src", "-o", tree / "new", "--crease", "nan")
    assert result.stderr == "tangentbake: error: --crease must be between 0 and 180 degrees, got nan\n"
    result = _cli(tree / "src", "-o", tree / "new", "--include", "/abs/**")
    assert (
        result.stderr == "tangentbake: error: --include glob '/abs/**' must be a non-empty path relative to the source folder\n"
    )
    assert not (tree / "new").exists()


def test_a_per_file_option_out_of_range_is_refused_before_out_is_touched(tree):
    # A configuration built in code is not checked like a file: the override's value is only
    # seen when the files it matches are resolved, which happens before OUT is created.
    config = BatchConfig(overrides=(("raw/**", GlobSet(["raw/**"]), {"crease": 500.0}),))
    out = tree / "new"
    with pytest.raises(OptionsError, match="--crease must be between 0 and 180 degrees, got 500"):
        run_batch(tree / "src", out, BatchOptions(jobs=1), config=config)
    assert not out.exists()
    # The same run where the override matches nothing selected goes ahead.
    result = run_batch(tree / "src", out, BatchOptions(jobs=1, exclude=("raw/**",)), config=config)
    assert result.summary["ok"] == len(set(GOOD) - set(RAW))


def test_library_bad_options_touch_nothing(tree):
    out = tree / "new"
    with pytest.raises(OptionsError, match="--crease must be between 0 and 180"):
        run_batch(tree / "src", out, BatchOptions(jobs=1), bake={"crease": float("nan")})
    with pytest.raises(OptionsError, match="unknown bake option 'creese'"):
        run_batch(tree / "src", out, BatchOptions(jobs=1), bake={"creese": 30})
    with pytest.raises(OptionsError, match="--exclude glob"):
        run_batch(tree / "src", out, BatchOptions(jobs=1, exclude=("/x",)))
    assert not out.exists()


def test_an_output_folder_that_cannot_be_prepared_leaves_no_folders_behind(tree, monkeypatch):
    from tangentbake.batch import runner as runner_module

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(runner_module, "_probe", refuse)
    result = _cli(tree / "src", "-o", tree / "new" / "deeper" / "out")
    assert result.exit_code == 2
    assert result.stderr.startswith(f"tangentbake: error: {tree / 'new' / 'deeper' / 'out'}: cannot write to the output folder (")
    assert not (tree / "new").exists()
