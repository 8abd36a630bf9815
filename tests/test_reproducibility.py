"""Same input, same bytes: bake and validate give identical outputs whatever SIMD kernels numpy
dispatches on this CPU and with or without the compiled kernels (docs/reproducibility.md).

Each case runs the command line in subprocesses under three settings: as installed; with numpy's
AVX2/AVX-512 kernels turned off (NPY_DISABLE_CPU_FEATURES); and with the numpy versions of the
compiled kernels (TANGENTBAKE_NATIVE=0). CI runs the whole suite a second time with numpy's
kernels off, so golden tests meet both settings too.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import FIXTURES, simd_off_value

from tangentbake.bench import generate

pytestmark = pytest.mark.slow  # end-to-end runs in subprocesses; `pytest -m "not slow"` leaves them out of a quick loop


SETTINGS = {
    "installed": {},
    "simd-off": {"NPY_DISABLE_CPU_FEATURES": simd_off_value()},
    "numpy-kernels": {"TANGENTBAKE_NATIVE": "0"},
}


def _run(args, extra_env, cwd):
    env = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "TANGENTBAKE_NATIVE")}
    env.update(extra_env)
    done = subprocess.run(
        [sys.executable, "-m", "tangentbake", *map(str, args)], env=env, cwd=cwd, capture_output=True, text=True, timeout=600
    )
    assert done.returncode in (0, 1), done.stderr
    return done.stdout


def _without_timings(text: str):
    report = json.loads(text)

    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in ("timings", "seconds", "elapsed")}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    return strip(report)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _bake_everywhere(tmp_path, source, *options):
    digests, reports = {}, {}
    for name, env in SETTINGS.items():
        out = tmp_path / f"{name}.glb"
        reports[name] = _without_timings(_run(["bake", source, "-o", out, "--json", *options], env, tmp_path))
        digests[name] = _digest(out)
        for report in (reports[name],):
            report.pop("output", None)
            report.pop("files", None)
    return digests, reports


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
def test_bake_with_computed_normals_is_the_same_everywhere(tmp_path, method):
    digests, reports = _bake_everywhere(tmp_path, FIXTURES / "Spot" / "spot_triangulated.obj", "--method", method)
    assert len(set(digests.values())) == 1, digests
    assert reports["installed"] == reports["simd-off"] == reports["numpy-kernels"]
    assert reports["installed"]["totals"]["computed_normals_primitives"] == 1


def _obj_without_uvs(path):
    """A 1,536-triangle torus as an OBJ with positions and faces only (so bake computes normals
    and unwraps). repr() round-trips every float exactly."""
    torus, _ = generate.torus(48, 16)
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in torus.positions.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in torus.faces.tolist()]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_bake_with_unwrap_is_the_same_everywhere(tmp_path):
    source = _obj_without_uvs(tmp_path / "torus.obj")
    digests, reports = _bake_everywhere(tmp_path, source, "--method", "mikktspace")
    assert len(set(digests.values())) == 1, digests
    assert reports["installed"]["totals"]["unwrapped_primitives"] == 1
    assert reports["installed"] == reports["simd-off"] == reports["numpy-kernels"]


def test_bake_map_is_the_same_everywhere(tmp_path):
    """A map and its --mesh-out through the ray caster, at 4 samples per texel, with a cage-free
    distance: the same bytes and report as installed, with SIMD off and with the numpy kernels."""
    from tangentbake.gltf.writer import write_asset
    from tangentbake.mesh import Asset

    high, _ = generate.bumpy_sphere(5_000)
    high = high.with_(uvs=None, tangents=None)
    write_asset(Asset(path="high", primitives=[high]), [high], tmp_path / "high.glb", [{"faces": True, "normals": True}])
    low = FIXTURES / "BakeMap" / "sphere_low.obj"
    digests, reports = {}, {}
    for name, env in SETTINGS.items():
        out = tmp_path / name
        out.mkdir()
        args = ["bake-map", low, "--high", tmp_path / "high.glb", "-o", out / "n.png", "--mesh-out", out / "low.glb"]
        report = _without_timings(_run([*args, "--size", "128", "--samples", "4", "--distance", "0.1", "--json"], env, tmp_path))
        for key in ("output", "files", "mesh_out", "high"):
            report.pop(key)
        reports[name] = report
        digests[name] = (_digest(out / "n.png"), _digest(out / "low.glb"))
    assert len(set(digests.values())) == 1, digests
    assert reports["installed"] == reports["simd-off"] == reports["numpy-kernels"]
    assert reports["installed"]["texels"]["covered"] > 10_000


def test_validate_report_is_the_same_everywhere(tmp_path):
    args = ["validate", FIXTURES / "Avocado" / "Avocado.gltf", "--json"]
    reports = {name: _without_timings(_run(args, env, tmp_path)) for name, env in SETTINGS.items()}
    assert reports["installed"] == reports["simd-off"] == reports["numpy-kernels"]
    # the report carries measured numbers (not only verdicts), so equality says something
    assert any(isinstance(v, float) for v in _leaves(reports["installed"]))


def test_validate_map_report_is_the_same_everywhere(tmp_path):
    args = ["validate", FIXTURES / "BoxWithSpaces" / "Normal Map.png", "--json"]
    reports = {name: _without_timings(_run(args, env, tmp_path)) for name, env in SETTINGS.items()}
    assert reports["installed"] == reports["simd-off"] == reports["numpy-kernels"]


def _leaves(value):
    if isinstance(value, dict):
        for v in value.values():
            yield from _leaves(v)
    elif isinstance(value, list):
        for v in value:
            yield from _leaves(v)
    else:
        yield value


def test_the_simd_setting_reaches_numpy():
    """The variable is spelled so this numpy honours it: with it set, no dispatched level above
    the baseline is active in a child process."""
    env = dict(os.environ, **SETTINGS["simd-off"])
    code = (
        "from numpy._core._multiarray_umath import __cpu_dispatch__ as d, __cpu_features__ as f;"
        "print(sum(bool(f.get(x)) for x in d))"
    )
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "0"
    assert np.__version__  # numpy imported in this process too
