"""The repository's pre-commit hook (.pre-commit-hooks.yaml), run by pre-commit itself on a temporary
git repository: a commit adding a flipped normal map fails, a good one passes.

pre-commit installs a `language: python` hook by pip-installing this package and its dependencies
into a new virtualenv, which needs the package index; the test has no network. So the temporary
repository's configuration is a `repo: local` hook made from this repository's hook definition
(the same id, files pattern, types, arguments), with `language: system` and its entry pointed at
the tangentbake installed in this environment: pre-commit selects the files and runs the command
exactly as it would the installed hook."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import normalmap_fixtures as F
import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
HOOKS = ROOT / ".pre-commit-hooks.yaml"


def the_hook() -> dict:
    (hook,) = yaml.safe_load(HOOKS.read_text(encoding="utf-8"))
    return hook


def tangentbake_command() -> str:
    script = Path(sys.executable).parent / "tangentbake"
    return str(script) if script.exists() else f"{sys.executable} -m tangentbake"


@pytest.fixture
def repo(tmp_path):
    folder = tmp_path / "assets"
    folder.mkdir()
    env = {
        **{k: v for k, v in os.environ.items() if not k.startswith("GIT_")},
        "PRE_COMMIT_HOME": str(tmp_path / "cache"),
        "HOME": str(tmp_path),
        "NO_COLOR": "1",
    }

    def run(*args, check=True):
        result = subprocess.run(args, cwd=folder, env=env, capture_output=True, text=True)
        if check:
            assert result.returncode == 0, (args, result.stdout, result.stderr)
        return result

    run("git", "init", "-q", "-b", "main")
    run("git", "config", "user.email", "artist@example.com")
    run("git", "config", "user.name", "Artist")
    hook = the_hook()
    assert hook["entry"].startswith("tangentbake ")
    local = {**hook, "language": "system", "entry": tangentbake_command() + hook["entry"][len("tangentbake") :]}
    config = {"repos": [{"repo": "local", "hooks": [local]}]}
    (folder / ".pre-commit-config.yaml").write_text(yaml.safe_dump(config, sort_keys=False), encoding="utf-8")
    run("git", "add", ".pre-commit-config.yaml")
    run("git", "commit", "-q", "-m", "pre-commit configuration")
    run(sys.executable, "-m", "pre_commit", "install")
    return folder, run


def test_the_hook_manifest_is_valid():
    done = subprocess.run([sys.executable, "-m", "pre_commit", "validate-manifest", str(HOOKS)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    hook = the_hook()
    assert hook["id"] == "tangentbake-validate" and hook["language"] == "python" and hook["pass_filenames"] is True
    files = re.compile(hook["files"])
    chosen = ["model.glb", "scene/Scene.GLTF", "rock_normal.png", "textures/Brick_Normal_DX.tga", "wall_n.png", "crate_nrm.tif"]
    left = ["albedo.png", "rock_basecolor.png", "notes.md", "model.bin", "normals.txt", "main.png"]
    assert [p for p in chosen if files.search(p)] == chosen
    assert [p for p in left if files.search(p)] == []


def test_a_flipped_map_fails_the_commit_and_a_good_one_passes(repo):
    folder, run = repo
    good = F.encode(F.normals_from_height(F.bumps(128), "gl"))
    F.write_image(folder / "rock_normal.png", F.damage(good, "green_flipped"))
    run("git", "add", "rock_normal.png")
    refused = run("git", "commit", "-m", "add rock", check=False)
    assert refused.returncode != 0
    output = refused.stdout + refused.stderr
    assert "tangentbake validate" in output and "Failed" in output and "NORMALMAP_GREEN_FLIPPED" in output
    assert run("git", "rev-list", "--count", "HEAD").stdout.strip() == "1"  # nothing committed

    # the fix the finding names, then the commit passes; an albedo beside it is not a normal map
    # (a grey image validate would refuse), and the hook leaves it alone
    F.write_image(folder / "rock_normal.png", good)
    F.write_image(folder / "rock_albedo.png", (good[..., 0] // 2).astype(good.dtype))
    run("git", "add", "rock_normal.png", "rock_albedo.png")
    passed = run("git", "commit", "-m", "add rock")
    output = passed.stdout + passed.stderr
    assert re.search(r"tangentbake validate\.+Passed", output), output
    assert run("git", "rev-list", "--count", "HEAD").stdout.strip() == "2"


def test_a_commit_without_assets_skips_the_hook(repo):
    folder, run = repo
    (folder / "notes.md").write_text("no assets here\n")
    run("git", "add", "notes.md")
    done = run("git", "commit", "-m", "notes")
    assert re.search(r"tangentbake validate\.+\(no files to check\)Skipped", done.stdout + done.stderr)


def test_git_and_pre_commit_are_there():
    # the tests above need both; their absence is a failure of the environment, never a pass
    assert shutil.which("git") is not None
    import pre_commit  # noqa: F401
