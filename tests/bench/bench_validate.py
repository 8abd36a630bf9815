"""Validate benchmark: `tangentbake validate` of big normal maps against reading them with OpenImageIO.

Run on demand (pytest does not collect it; see conftest.py):

    python tests/bench/bench_validate.py [--sizes 2048 4096 8192 16384] [--bits 8 16] [--repeats 3]
                                         [--json out.json] [--keep DIR] [--against DIR]

For each size (and each --bits: 8, the default, and 16) it writes an RGB PNG of a periodic fractal height field in the OpenGL
convention (tests/normalmap_fixtures.py: fractal, normals_from_height, encode; above 8192^2 the
8192^2 map tiled, seamless since the field is periodic: the field's FFT at 16384^2 would need
over 12 GB), then measures,
each in its own fresh measuring child (measure.py: wall time, user/system CPU, peak RSS of
exactly one process tree), alternating between the peers after one untimed warm-up each:

* ``validate``: ``python -m tangentbake validate -q MAP.png``, the whole process (start-up,
  read, every image check), what a build script pays per map;
* ``oiio read``: ``python -c`` opening the same PNG with OpenImageIO's ImageInput and reading
  all of it as stored (``read_image`` as uint8, or uint16 for a 16-bit map), also a whole process
  with the same interpreter: the floor any tool that looks at every pixel pays;
* ``oiio float``: the same, reading to float (``read_image(..., 'float')``): what a tool that
  works on the values rather than the codes pays (the peer of issue #23's target);
* with ``--against DIR`` (a folder holding another version of the tangentbake package, its
  extension built): ``validate`` run from that code too, in the same rotation, for the ratio of
  the two codes measured side by side.

Every validate run must exit 0 with the OpenGL verdict and no error (checked on a --json run
after the timed ones), so a broken run can never be timed as a fast one. The ratios printed are
validate / oiio read and validate / oiio float for median wall time and CPU time, and validate /
oiio read for peak RSS (targets: time <= 1.5x the float read at 4096^2 and 8192^2, peak under
1 GiB at 4096^2 and at most 1.5 GiB at 16384^2, 2^28 texels: --max-pixels' default).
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
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests"), str(HERE)]

import numpy as np  # noqa: E402
from measure import MEASURE_CHILD  # noqa: E402

TILE = 8192  # the largest map made from its own fractal; bigger ones tile it

OIIO_READ = (
    "import sys, OpenImageIO as oiio\n"
    "image = oiio.ImageInput.open(sys.argv[1])\n"
    "spec = image.spec()\n"
    "pixels = image.read_image(0, 0, 0, spec.nchannels, sys.argv[2])\n"
    "image.close()\n"
    "assert pixels is not None and pixels.size == spec.width * spec.height * spec.nchannels\n"
)


def _machine() -> dict:
    from tangentbake.bench.machine import cpu_model

    return {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()}


def _environment(code: Path = REPO) -> dict:
    env = dict(os.environ, PYTHONPATH=str(code) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # both peers from compiled bytecode
    return env


def _measure(command: list[str], folder: Path, code: Path = REPO) -> dict:
    out, err = folder / "child.out", folder / "child.err"
    result = subprocess.run(
        [sys.executable, "-c", MEASURE_CHILD, str(out), str(err), *command],
        capture_output=True,
        text=True,
        env=_environment(code),
        cwd=folder,  # not the repository: `-m` puts the working folder first on sys.path, before PYTHONPATH
        check=True,
    )
    measured = json.loads(result.stdout)
    if measured["code"] != 0:
        raise SystemExit(f"{' '.join(command)} exited {measured['code']}: {err.read_text()[-2000:]}")
    return measured


def make_map(size: int, folder: Path, bits: int = 8) -> Path:
    import normalmap_fixtures as F

    path = folder / (f"fractal{size}.png" if bits == 8 else f"fractal{size}_{bits}bit.png")
    if not path.exists():
        if size > TILE and size % TILE == 0:
            from tangentbake.io.images import read_stored

            tile = read_stored(make_map(TILE, folder, bits)).levels[0]
            F.write_image(path, np.tile(tile, (size // TILE, size // TILE, 1)))
        else:
            F.write_image(path, F.encode(F.normals_from_height(F.fractal(size, seed=7)), bits=bits))
    return path


def _check(path: Path, folder: Path, code: Path = REPO) -> dict:
    where = subprocess.run(
        [sys.executable, "-c", "import tangentbake; print(tangentbake.__file__)"],
        capture_output=True,
        text=True,
        env=_environment(code),
        cwd=folder,
        check=True,
    ).stdout.strip()
    assert Path(where).resolve().is_relative_to(Path(code).resolve()), f"{code} timed, but {where} imported"
    result = subprocess.run(
        [sys.executable, "-m", "tangentbake", "validate", "--json", str(path)],
        capture_output=True,
        text=True,
        env=_environment(code),
        cwd=folder,
    )
    report = json.loads(result.stdout)
    image = report["files"][0]["images"][0]
    assert result.returncode == 0 and report["summary"]["errors"] == 0, result.stderr
    assert image["green"]["verdict"] == "gl", image["green"]
    return {"verdict": image["green"]["verdict"], "findings": [f["code"] for f in report["files"][0]["findings"]]}


def bench(size: int, repeats: int, folder: Path, bits: int = 8, against: Path | None = None) -> dict:
    path = make_map(size, folder, bits)
    validate = [sys.executable, "-m", "tangentbake", "validate", "-q", str(path)]
    peers = {
        "validate": (validate, REPO),
        "oiio read": ([sys.executable, "-c", OIIO_READ, str(path), "uint8" if bits == 8 else "uint16"], REPO),
        "oiio float": ([sys.executable, "-c", OIIO_READ, str(path), "float"], REPO),
    }
    if against is not None:  # another version of the code, alternating with the others
        peers["validate against"] = (validate, against)
    runs = {name: [] for name in peers}
    for name, (command, code) in peers.items():
        _measure(command, folder, code)  # warm-up: page cache, bytecode
    for _ in range(repeats):
        for name, (command, code) in peers.items():
            runs[name].append(_measure(command, folder, code))
    result = {"size": size, "bits": bits, "file_bytes": path.stat().st_size, "check": _check(path, folder), "runs": runs}
    if against is not None:
        result["check against"] = _check(path, folder, against)
    for name, measured in runs.items():
        result[name] = {
            "wall_s": statistics.median(r["wall_s"] for r in measured),
            "cpu_s": statistics.median(r["user_s"] + r["sys_s"] for r in measured),
            "max_rss_mib": max(r["max_rss_bytes"] for r in measured) / 2**20,
        }
    result["time_ratio"] = result["validate"]["wall_s"] / result["oiio read"]["wall_s"]
    result["cpu_ratio"] = result["validate"]["cpu_s"] / result["oiio read"]["cpu_s"]
    # the ratio of each repeat's two runs (measured next to each other), then the median
    result["float_time_ratio"] = statistics.median(
        v["wall_s"] / f["wall_s"] for v, f in zip(runs["validate"], runs["oiio float"])
    )
    result["float_cpu_ratio"] = statistics.median(
        (v["user_s"] + v["sys_s"]) / (f["user_s"] + f["sys_s"]) for v, f in zip(runs["validate"], runs["oiio float"])
    )
    result["rss_ratio"] = result["validate"]["max_rss_mib"] / result["oiio read"]["max_rss_mib"]
    if against is not None:
        result["against_float_time_ratio"] = statistics.median(
            v["wall_s"] / f["wall_s"] for v, f in zip(runs["validate against"], runs["oiio float"])
        )
        result["against_time_ratio"] = statistics.median(
            v["wall_s"] / o["wall_s"] for v, o in zip(runs["validate"], runs["validate against"])
        )
        result["against_cpu_ratio"] = statistics.median(
            (v["user_s"] + v["sys_s"]) / (o["user_s"] + o["sys_s"]) for v, o in zip(runs["validate"], runs["validate against"])
        )
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[2048, 4096, 8192])
    parser.add_argument("--bits", type=int, nargs="+", default=[8], choices=[8, 16])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--keep", type=Path, default=None, help="write (and reuse) the maps here")
    parser.add_argument(
        "--against",
        type=Path,
        default=None,
        help="a folder holding another version of the tangentbake package (built), timed alternately too",
    )
    args = parser.parse_args(argv)
    load = [os.getloadavg()[0]]
    results = []
    with tempfile.TemporaryDirectory(prefix="tangentbake-bench-validate-") as scratch:
        folder = (args.keep or Path(scratch)).resolve()  # the children run in it
        folder.mkdir(parents=True, exist_ok=True)
        for size in args.sizes:
            for bits in args.bits:
                results.append(bench(size, args.repeats, folder, bits, args.against))
                load.append(os.getloadavg()[0])
    print(f"median of {args.repeats}, whole processes; load average {min(load):.1f}-{max(load):.1f}")
    print(
        f"{'size':>6} {'bits':>4} {'validate s':>11} {'read s':>7} {'float s':>8} {'ratio':>6} {'cpu ratio':>9} "
        f"{'/float':>7} {'cpu /float':>10} {'validate MiB':>13} {'oiio MiB':>9}"
    )
    for r in results:
        v, o, f = r["validate"], r["oiio read"], r["oiio float"]
        print(
            f"{r['size']:>6} {r['bits']:>4} {v['wall_s']:>11.2f} {o['wall_s']:>7.2f} {f['wall_s']:>8.2f} {r['time_ratio']:>5.2f}x "
            f"{r['cpu_ratio']:>8.2f}x {r['float_time_ratio']:>6.2f}x {r['float_cpu_ratio']:>9.2f}x "
            f"{v['max_rss_mib']:>13.0f} {o['max_rss_mib']:>9.0f}"
        )
    for r in results:
        if "validate against" in r:
            v, o = r["validate"], r["validate against"]
            print(
                f"{r['size']:>6} {r['bits']:>4} against: {o['wall_s']:.2f} s, cpu {o['cpu_s']:.2f} s, {o['max_rss_mib']:.0f} MiB, "
                f"/float {r['against_float_time_ratio']:.2f}x; this code / against: time {r['against_time_ratio']:.3f}x, "
                f"cpu {r['against_cpu_ratio']:.3f}x (this code cpu {v['cpu_s']:.2f} s)"
            )
    machine = _machine()
    print(json.dumps(machine))
    if args.json:
        args.json.write_text(json.dumps({"machine": machine, "load_average": load, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
