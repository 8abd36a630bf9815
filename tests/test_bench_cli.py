"""`tangentbake bench` through click's CliRunner, and the bench kernels it prints."""

from __future__ import annotations

import builtins
import json

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import FIXTURES

from tangentbake.bench.metrics import CONFIGURATIONS, Configuration, contract, summarize
from tangentbake.bench.suite import FAMILIES, parse_size, run_generated
from tangentbake.bench.sweeps import SWEEPS, run_sweep
from tangentbake.cli import main

SMALL = ["--sizes", "500", "--families", "torus,plane-shear", "--repeats", "1"]


def _run(*args):
    return CliRunner().invoke(main, ["bench", *args])


def test_help_has_an_example_and_the_docs_exist():
    result = _run("--help")
    assert result.exit_code == 0
    assert "Example:" in result.output and "tangentbake bench --chart speed-accuracy.png" in result.output
    assert "tangentbake bench" in (FIXTURES.parent / "docs" / "bench.md").read_text()


def test_generated_json_rows_cover_every_configuration():
    result = _run(*SMALL, "--json", "-q")
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["rows"]
    assert {(r["mesh"], r["configuration"]) for r in rows} == {
        (f, c.label) for f in ("torus", "plane-shear") for c in CONFIGURATIONS
    }
    by = {(r["mesh"], r["configuration"]): r for r in rows}
    # the analytic truth decides: exact is exact on an affine plane, seed is not (anchors section 6)
    assert by["plane-shear", "exact/angle"]["max"] < 1e-9
    assert by["plane-shear", "seed/angle"]["mean"] > 1.0
    assert all(r["valid"] and r["w_mismatch"] == 0 and r["reference"] == "analytic" for r in rows)


def test_user_meshes_are_compared_with_mikktspace(tmp_path):
    chart = tmp_path / "sa.png"
    result = _run(
        str(FIXTURES / "Cube" / "Cube.gltf"),
        "--method",
        "exact,mikktspace",
        "--weight",
        "angle",
        "--repeats",
        "1",
        "--chart",
        str(chart),
        "--json",
        "-q",
    )
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)["rows"]
    assert [r["configuration"] for r in rows] == ["exact/angle", "mikktspace"]
    assert rows[1]["max"] == 0.0 and rows[1]["reference"] == "mikktspace"
    assert chart.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table_on_stdout_without_json():
    result = _run(*SMALL, "--method", "exact", "--weight", "angle", "-q")
    assert result.exit_code == 0
    assert result.stdout.splitlines()[0].startswith("mesh")
    assert "exact/angle" in result.stdout


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--method", "exact,fast"],
            "tangentbake: error: Invalid value for '--method': 'fast' is not one of exact, seed, mikktspace (see 'main bench --help')",
        ),
        (
            ["--weight", "cotan"],
            "tangentbake: error: Invalid value for '--weight': 'cotan' is not one of angle, area, uniform (see 'main bench --help')",
        ),
        (["--sizes", "lots"], "tangentbake: error: bench: a size is a triangle count such as 10k, 100k or 1M, got 'lots'"),
        (["--families", "teapot"], "tangentbake: error: --families: unknown 'teapot'; choose from " + ",".join(FAMILIES)),
        (["missing.glb"], "tangentbake: error: missing.glb: file not found"),
        (["--chart", "out.jpg"], "tangentbake: error: out.jpg: chart format must be one of .png, .svg, .pdf"),
    ],
)
def test_bad_options_are_one_line_exit_2(args, message):
    result = _run(*args)
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [message]
    assert result.stdout == ""


def test_chart_without_matplotlib_is_a_missing_dependency(monkeypatch, tmp_path):
    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    result = _run(*SMALL, "--chart", str(tmp_path / "c.png"))
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        "tangentbake: error: bench --chart needs the package 'matplotlib' — pip install 'tangentbake[chart]'"
    ]
    assert not (tmp_path / "c.png").exists()


def test_a_broken_mesh_file_is_an_input_error(tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    result = _run(str(bad), "--repeats", "1")
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [f"tangentbake: error: {bad}: mesh 0: non-finite positions in 1 vertices"]


def test_sizes_parse():
    assert [parse_size(s) for s in ("10k", "100K", "1M", "2500")] == [10_000, 100_000, 1_000_000, 2500]


def test_summary_never_hides_a_broken_output():
    assert summarize(np.array([0.1, np.nan]))["max"] == float("inf")
    tangents = np.array([[1.0, 0, 0, 1], [0, 0, 1.0, 1], [1.0, 0, 0, 0.5]])
    normals = np.tile([0.0, 0, 1], (3, 1))
    checks = contract(tangents, normals, np.array([[0, 1, 2]]))
    assert not checks["orthogonal"] and not checks["w_sign"] and checks["unit"] and checks["finite"]


def test_generated_accuracy_falls_with_resolution():
    rows = run_generated([Configuration("exact")], sizes=(2_000, 8_000), families=["torus"], repeats=1)
    assert rows[0]["mean"] / rows[1]["mean"] > 3.0  # second order, as test_tangents asserts


def test_sweep_breaking_points_are_the_documented_thresholds():
    # exact drops UV-degenerate triangles at relative determinant 1e-9 (triangle.UV_EPSILON):
    # on a fully squashed plane that is where every vertex falls back and the error jumps.
    result = run_sweep(SWEEPS["uv-det"], [Configuration("exact"), Configuration("mikktspace")])
    exact = result["configurations"]["exact/angle"]
    # (the triangles' relative determinant is s times a grid constant of order 1)
    assert 1e-10 <= exact["breaking"]["error_over_1deg"] <= 1e-9
    assert all(exact["valid"])
    # mikktspace keeps the triangles down to FLT_MIN but computes on (u, 1 - v): the v
    # differences lose digits as the v extent shrinks (see docs/accuracy.md)
    mikk = result["configurations"]["mikktspace"]["errors"]
    assert mikk[0] < 1e-9 and max(mikk[:21]) < 1.0  # within the 1e-2 .. 1e-12 range
