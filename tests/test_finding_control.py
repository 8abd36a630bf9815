"""Finding control: --select / --ignore by code prefix, per-path ignores, severity overrides, the
per-file cap, thresholds; from the command line, --config, and a tangentbake.toml or a
pyproject.toml's [tool.tangentbake] found upward; the same for validate and batch; explain."""

from __future__ import annotations

import json
import os
import shutil

import normalmap_fixtures as F
import pytest
from click.testing import CliRunner
from helpers import FIXTURES

from tangentbake.cli import main
from tangentbake.errors import OptionsError
from tangentbake.report.control import FindingControl, find_config
from tangentbake.report.formats import FORMATS
from tangentbake.validate.explain import EXPLANATIONS
from tangentbake.validate.findings import CODES, Finding


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("control")
    codes = F.encode(F.normals_from_height(F.bumps(256)))
    (root / "maps" / "legacy").mkdir(parents=True)
    F.write_image(root / "maps" / "flipped.png", F.damage(codes, "green_flipped"))
    F.write_image(root / "maps" / "legacy" / "flipped.png", F.damage(codes, "green_flipped"))
    F.write_image(root / "maps" / "good.png", codes)
    shutil.copytree(FIXTURES / "Cube", root / "Cube")
    return root


def validate(cwd, *args):
    before = os.getcwd()
    os.chdir(cwd)
    try:
        return CliRunner().invoke(main, ["validate", *map(str, args)])
    finally:
        os.chdir(before)


def codes_of(result) -> dict:
    report = json.loads(result.stdout)
    return {f["path"]: sorted((x["code"], x["severity"]) for x in f["findings"]) for f in report["files"]}


MAPS = ("maps", "--include", "*.png")


def test_an_ignored_code_disappears_from_every_format(tree):
    for fmt in FORMATS:
        plain = validate(tree, *MAPS, "--output-format", fmt, "-q")
        ignored = validate(tree, *MAPS, "--output-format", fmt, "-q", "--ignore", "NORMALMAP_GREEN")
        assert "NORMALMAP_GREEN_FLIPPED" in plain.stdout and plain.exit_code == 1, fmt
        assert "NORMALMAP_GREEN_CONVENTION" in plain.stdout or fmt == "text", fmt  # -q: the text leaves infos out
        for code in ("NORMALMAP_GREEN_FLIPPED", "NORMALMAP_GREEN_CONVENTION", "NORMALMAP_GREEN_INCONCLUSIVE"):
            assert code not in ignored.stdout, (fmt, code)
        assert ignored.exit_code == 0, fmt  # the only errors were ignored


def test_prefix_and_specificity(tree):
    # select a family, ignore one member; the longer prefix decides
    kept = codes_of(validate(tree, *MAPS, "--json", "--select", "NORMALMAP_GREEN", "--ignore", "NORMALMAP_GREEN_CONVENTION"))
    assert kept == {
        "maps/flipped.png": [("NORMALMAP_GREEN_FLIPPED", "error")],
        "maps/good.png": [],
        "maps/legacy/flipped.png": [("NORMALMAP_GREEN_FLIPPED", "error")],
    }
    control = FindingControl(select=("NORMALMAP_GREEN_FLIPPED",), ignore=("NORMALMAP_GREEN",))
    assert control.keeps("NORMALMAP_GREEN_FLIPPED") and not control.keeps("NORMALMAP_GREEN_CONVENTION")
    assert not control.keeps("TANGENT_MISSING")  # not selected
    assert not FindingControl(select=("NORMALMAP",), ignore=("NORMALMAP",)).keeps("NORMALMAP_FLAT")  # a tie: ignored
    with pytest.raises(OptionsError, match="matches no finding code"):
        FindingControl(ignore=("NORMALMAP_GREN",))


def test_a_severity_override_changes_the_exit_code(tree):
    assert validate(tree, *MAPS, "-q").exit_code == 1
    lowered = validate(tree, *MAPS, "--json", "--severity", "NORMALMAP_GREEN_FLIPPED=warning")
    assert lowered.exit_code == 0
    assert json.loads(lowered.stdout)["summary"]["warnings"] == 2
    assert validate(tree, *MAPS, "-q", "--severity", "NORMALMAP_GREEN_FLIPPED=warning", "--strict").exit_code == 1
    # raising an info to an error fails a clean map
    assert validate(tree, "maps/good.png", "-q").exit_code == 0
    assert validate(tree, "maps/good.png", "-q", "--severity", "NORMALMAP_GREEN_CONVENTION=error").exit_code == 1
    bad = validate(tree, "maps/good.png", "--severity", "NORMALMAP=fatal")
    assert bad.exit_code == 2 and "not a severity" in bad.stderr


def test_the_cap_keeps_the_most_severe_and_still_counts(tree):
    result = validate(tree, "Cube/Cube.gltf", "--json", "--max-findings", "1", "--method", "exact", "--method", "mikktspace")
    assert result.exit_code == 1
    file = json.loads(result.stdout)["files"][0]
    assert [f["code"] for f in file["findings"]] == ["TANGENT_SIGN_MISMATCH"]
    assert file["counts"] == {"error": 1, "warning": 0, "info": 3} and file["omitted"] == {"error": 0, "warning": 0, "info": 3}
    text = validate(tree, "Cube/Cube.gltf", "--max-findings", "1", "--method", "exact", "--method", "mikktspace")
    assert "3 more finding(s) not shown (max_findings)" in text.stdout


def test_config_file_per_path_ignores_thresholds_and_pyproject_discovery(tree, tmp_path):
    project = tmp_path / "project"
    shutil.copytree(tree / "maps", project / "maps")
    (project / "pyproject.toml").write_text(
        '[project]\nname = "x"\n\n[tool.tangentbake.validate]\nignore = ["NORMALMAP_NPOT"]\nmax_findings = 5\n'
        '[tool.tangentbake.validate.per_path_ignores]\n"maps/legacy/**" = ["NORMALMAP_GREEN_FLIPPED"]\n',
        encoding="utf-8",
    )
    deep = project / "maps" / "legacy"
    assert find_config(deep) == project / "pyproject.toml"  # found upward, as ruff and pytest do
    deep_run = validate(deep, ".", "--include", "*.png", "--json")
    assert deep_run.exit_code == 0  # its one error is ignored under maps/legacy/ (the glob is relative to the pyproject's folder)
    assert "NORMALMAP_GREEN_FLIPPED" not in json.dumps(codes_of(deep_run))
    from_root = codes_of(validate(project, *MAPS, "--json"))
    assert ("NORMALMAP_GREEN_FLIPPED", "error") in from_root["maps/flipped.png"]
    assert ("NORMALMAP_GREEN_FLIPPED", "error") not in from_root["maps/legacy/flipped.png"]
    # a tangentbake.toml in a folder on the way up wins over the pyproject.toml above it
    (project / "maps" / "tangentbake.toml").write_text("[validate]\nstrict = true\nthresholds = { green_min_score = 0.99 }\n")
    assert find_config(deep) == project / "maps" / "tangentbake.toml"
    strict = validate(deep, "../good.png", "--json")
    report = json.loads(strict.stdout)
    assert report["options"]["strict"] is True and report["options"]["thresholds"]["green_min_score"] == 0.99
    # --config names a file explicitly; a bad key is a usage error naming it
    bad = tmp_path / "bad.toml"
    bad.write_text('[validate]\nignor = ["X"]\n')
    result = validate(project, *MAPS, "--config", bad)
    assert result.exit_code == 2 and "unknown key 'validate.ignor'" in result.stderr and str(bad) in result.stderr


def test_the_config_names_the_green_convention_green_and_still_reads_convention(tree, tmp_path):
    flipped = tree / "maps" / "flipped.png"
    plain = validate(tree, flipped, "--json")
    assert plain.exit_code == 1 and ("NORMALMAP_GREEN_FLIPPED", "error") in codes_of(plain)[str(flipped)]
    config = tmp_path / "green.toml"
    config.write_text('[validate]\ngreen = "directx"\n')
    as_directx = validate(tree, flipped, "--config", config, "--json")
    assert as_directx.exit_code == 0 and json.loads(as_directx.stdout)["options"]["convention"] == "dx"
    assert as_directx.stderr == ""
    config.write_text('[validate]\nconvention = "dx"\n')
    old = validate(tree, flipped, "--config", config, "--json")
    old_report, new_report = json.loads(old.stdout), json.loads(as_directx.stdout)
    assert (
        old_report["options"] == new_report["options"]
        and old_report["files"][0]["findings"] == new_report["files"][0]["findings"]
    )
    assert old.stderr == f"tangentbake: warning: {config}: 'validate.convention' is deprecated; use 'validate.green'\n"
    config.write_text('[validate]\nconvention = "dx"\ngreen = "gl"\n')
    both = validate(tree, flipped, "--config", config)
    assert both.exit_code == 2 and "give one of them" in both.stderr and both.stderr.count("\n") == 1
    # the command line still wins over the file
    config.write_text('[validate]\ngreen = "directx"\n')
    assert validate(tree, flipped, "--config", config, "--green", "opengl", "-q").exit_code == 1


def test_batch_takes_the_same_control(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(FIXTURES / "Cube", src / "cube")

    def run(out, *args):
        return CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / out), "--validate", "-q", "-j", "1", *args])

    assert run("a").exit_code == 1
    ignored = run("b", "--ignore", "TANGENT_SIGN")
    assert ignored.exit_code == 0 and "TANGENT_SIGN_MISMATCH" not in ignored.stdout
    (src / "tangentbake.toml").write_text('[validate]\nseverity = { TANGENT_SIGN_MISMATCH = "warning" }\n')
    lowered = run("c")
    assert lowered.exit_code == 0
    record = json.loads(lowered.stdout.splitlines()[0])
    assert record["validation"]["findings"][0]["code"] == "TANGENT_SIGN_MISMATCH"
    assert record["validation"]["findings"][0]["severity"] == "warning"
    (src / "tangentbake.toml").write_text('[validate]\nseverity = { TANGENT_SIGN_MISMATCH = "error" }\n')
    assert run("c").exit_code == 1  # the control is part of the options hash: redone, and failing
    without = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "d"), "--ignore", "TANGENT"])
    assert without.exit_code == 2 and "need --validate" in without.stderr


def test_apply_keeps_order_and_overrides():
    findings = [
        Finding("NORMALMAP_NPOT", "info", "a"),
        Finding("TANGENT_MISSING", "warning", "b"),
        Finding("MESH_NO_UVS", "error", "c"),
    ]
    kept, omitted = FindingControl(severity=(("TANGENT", "error"),), max_findings=2).apply(findings)
    assert [(f.code, f.severity) for f in kept] == [("TANGENT_MISSING", "error"), ("MESH_NO_UVS", "error")]
    assert omitted == {"error": 0, "warning": 0, "info": 1}


@pytest.mark.parametrize("code", sorted(CODES))
def test_explain_every_code(code):
    result = CliRunner().invoke(main, ["explain", code.lower()])
    assert result.exit_code == 0
    severity, meaning = CODES[code]
    evidence, fix = EXPLANATIONS[code]
    assert result.stdout.splitlines()[:5] == [
        f"{code} ({severity} by default)",
        "",
        f"Meaning:  {meaning}",
        f"Evidence: {evidence}",
        f"Fix:      {fix}",
    ]


def test_explain_covers_exactly_the_codes():
    assert set(EXPLANATIONS) == set(CODES)
    assert all(evidence.strip() and fix.strip() for evidence, fix in EXPLANATIONS.values())
    listed = CliRunner().invoke(main, ["explain", "--list"]).stdout.splitlines()
    assert [line.split()[0] for line in listed] == sorted(CODES)
    prefix = CliRunner().invoke(main, ["explain", "NORMALMAP_GREEN"]).stdout
    assert [line.split()[0] for line in prefix.splitlines() if line.startswith("NORMALMAP_GREEN")] == [
        "NORMALMAP_GREEN_CONVENTION",
        "NORMALMAP_GREEN_FLIPPED",
        "NORMALMAP_GREEN_INCONCLUSIVE",
    ]
    unknown = CliRunner().invoke(main, ["explain", "NOPE"])
    assert unknown.exit_code == 2 and unknown.stderr.count("\n") == 1


def test_no_message_points_at_the_docs():
    import tangentbake.validate.command as command

    for option in command.validate.params:
        assert "docs/" not in (option.help or "")
    result = CliRunner().invoke(main, ["validate", "x.png", "-t", "nope=1"])
    assert result.exit_code == 2 and "tangentbake explain --thresholds" in result.stderr and "docs/" not in result.stderr
