"""Validate benchmark: time `tangentbake validate` on 2048^2 and 4096^2 normal maps.

Run on demand (pytest does not collect it; see conftest.py):

    python tests/bench/bench_validate.py [--sizes 2048 4096] [--repeats 3] [--json out.json]

For each size it generates an 8-bit PNG of a fractal height field (tests/normalmap_fixtures.py)
and a glTF of four quads whose UV islands cover the map with 16 px dilation padding, then times

* ``image``: the whole image check in-process (read + checks), median of the repeats;
* ``image+mesh``: the glTF with the map as its normalTexture (island rasterization, padding,
  per-island votes on top), median of the repeats;
* ``process``: one whole ``python -m tangentbake validate MAP.png`` process (start-up included,
  what a build script pays per file).

Every run's verdict is checked (GL, no errors), so a broken run can never be timed as a fast one.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

import normalmap_fixtures as F  # noqa: E402

from tangentbake.validate import ValidateOptions, validate_file  # noqa: E402

RECTS = [(0.02, 0.02, 0.48, 0.48), (0.52, 0.02, 0.98, 0.48), (0.02, 0.52, 0.48, 0.98), (0.52, 0.52, 0.98, 0.98)]


def _machine() -> dict:
    from tangentbake.bench.machine import cpu_model

    return {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()}


def _timed(function, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return times


def bench(size: int, repeats: int, folder: Path) -> dict:
    n = F.normals_from_height(F.fractal(size, seed=7))
    image = F.write_image(folder / f"map{size}.png", F.encode(n))
    positions, uvs, faces = F.island_quads(RECTS)
    island_image = F.write_image(folder / f"islands{size}.png", F.island_map(size, RECTS, ["gl"] * 4, padding=16))
    asset = F.write_gltf(folder, f"quads{size}", positions, uvs, faces, island_image)
    options = ValidateOptions(compare=())

    def image_only():
        report = validate_file(image, options)
        assert report.counts()["error"] == 0 and report.images[0]["green"]["verdict"] == "gl", report.findings

    def with_mesh():
        report = validate_file(asset, options)
        assert report.counts()["error"] == 0 and report.images[0]["green"]["verdict"] == "gl", report.findings

    image_only()  # warm-up: imports, allocator
    result = {"size": size, "image_s": _timed(image_only, repeats), "image_mesh_s": _timed(with_mesh, repeats)}
    command = [sys.executable, "-m", "tangentbake", "validate", "-q", str(image)]
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    process = []
    for _ in range(repeats):
        start = time.perf_counter()
        code = subprocess.call(command, stdout=subprocess.DEVNULL, env=env)
        process.append(time.perf_counter() - start)
        assert code == 0, code
    result["process_s"] = process
    result["command"] = "python -m tangentbake validate -q MAP.png"
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2048, 4096])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory(prefix="tangentbake-bench-validate-") as folder:
        for size in args.sizes:
            results.append(bench(size, args.repeats, Path(folder)))
    print(f"{'size':>6} {'image (s)':>10} {'image+mesh (s)':>15} {'process (s)':>12}   median of {args.repeats}")
    for r in results:
        print(
            f"{r['size']:>6} {statistics.median(r['image_s']):>10.2f} {statistics.median(r['image_mesh_s']):>15.2f} "
            f"{statistics.median(r['process_s']):>12.2f}"
        )
    if args.json:
        args.json.write_text(json.dumps({"machine": _machine(), "results": results}, indent=2))
    print(json.dumps(_machine()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
