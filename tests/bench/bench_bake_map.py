"""bake-map benchmark: whole-process `tangentbake bake-map` against Blender's Cycles bake, same inputs.

Run on demand (pytest does not collect it), from the project root:

    python tests/bench/bench_bake_map.py --blender-python PATH/TO/venv-with-bpy/bin/python --json bake_map.json
    python tests/bench/bench_bake_map.py --only blender ...     # Blender's side alone

Cases (LOW is always ``tangentbake.bench.generate.uv_sphere(64, 32)``, 3,968 triangles):

* ``1.31M``: HIGH = ``generate.bumpy_sphere(1_310_720)`` (1,310,720 triangles), map 4096 × 4096;
* ``82k``: HIGH = ``generate.bumpy_sphere(81_920)``, map 2048 × 2048.

Both peers read the same two OBJ files, written once into a temporary folder by the writer of
tests/tools/make_bake_map_references.py (positions welded, float32 values; LOW with ``vt`` and
``vn``, HIGH with ``vn``), and write a PNG:

* ``tangentbake bake-map LOW.obj --high HIGH.obj -o MAP.png --size WxH --distance 0.1
  --method mikktspace`` (the interpreter's console script, or ``python -m tangentbake``);
* Blender (``--blender-python`` or $TANGENTBAKE_BPY_PYTHON, an interpreter with PyPI ``bpy``): the
  script BLENDER_BAKE of make_bake_map_references.py, which imports both OBJs, bakes (Cycles, CPU,
  1 sample, NORMAL in TANGENT space, selected to active, cage extrusion 0.1, max ray distance
  0.2, margin 0) into an 8-bit image and saves it as PNG; it also reports its own stage times.

tangentbake runs from compiled bytecode (written into the work folder by one untimed 64² run
first), as an installed package would, also where the environment sets PYTHONDONTWRITEBYTECODE.
Every run is a whole process (interpreter start and imports included) inside its own fresh
measuring child (tests/bench/measure.py), so the peak RSS belongs to exactly one run. Runs
alternate between the peers; the median of ``--repeats`` is reported. A run longer than
``--timeout`` is stopped and its row says so. Each output is checked to be a PNG of the asked size
(IHDR), so a failed run is never timed as a fast one.

Targets (docs/benchmarks.md): 1.31M at 4096²: tangentbake at least 4× faster than Blender's whole
process and at most a quarter of its peak memory; 82k at 2048²: at least 4× faster.

Options: ``--cases``, ``--repeats`` (default 3), ``--warmup`` (0), ``--timeout`` (1800 s),
``--only blender|tangentbake``, ``--tangentbake "CMD"``, ``--keep DIR``, ``--json PATH``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(REPO / "tests" / "tools"))

from make_bake_map_references import BLENDER_BAKE, write_obj  # noqa: E402
from measure import MEASURE_CHILD as _MEASURE  # noqa: E402 (the bench folder is on sys.path when run as a script)

CASES = {"82k": (81_920, 2048), "1.31M": (1_310_720, 4096)}  # HIGH triangles, map side
EXTRUSION = 0.1
PEERS = ("tangentbake", "blender")


def make_inputs(work: Path, names) -> dict:
    sys.path.insert(0, str(REPO))
    from tangentbake.bench import generate

    low, _ = generate.uv_sphere(64, 32)
    low_obj = work / "low.obj"
    write_obj(low_obj, low.positions, low.faces, low.normals, low.uvs)
    inputs = {}
    for name in names:
        start = time.perf_counter()
        triangles, size = CASES[name]
        high, _ = generate.bumpy_sphere(triangles)
        high_obj = work / f"high-{name}.obj"
        write_obj(high_obj, high.positions, high.faces, high.normals)
        inputs[name] = {"low": low_obj, "high": high_obj, "size": size, "triangles": high.face_count,
                        "low_triangles": low.face_count, "high_obj_bytes": high_obj.stat().st_size}  # fmt: skip
        print(f"input {name}: HIGH {high.face_count:,} triangles, map {size}² ({time.perf_counter() - start:.1f} s to write)",
              file=sys.stderr)  # fmt: skip
    return inputs


def tangentbake_command(override: str | None) -> list[str]:
    if override:
        return override.split()
    script = Path(sys.executable).with_name("tangentbake")
    return [str(script)] if script.exists() else [sys.executable, "-m", "tangentbake"]


def png_size(path: Path) -> tuple[int, int] | None:
    try:
        head = path.read_bytes()[:24]
    except OSError:
        return None
    if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", head[16:24])


def measure(command, log_dir: Path, label: str, env: dict, timeout: float | None) -> dict:
    if timeout and shutil.which("timeout"):
        command = ["timeout", "--kill-after=10", f"{timeout:g}", *command]
    out, err = log_dir / f"{label}.stdout", log_dir / f"{label}.stderr"
    result = subprocess.run([sys.executable, "-c", _MEASURE, str(out), str(err), *command],
                            capture_output=True, text=True, env=env, check=True)  # fmt: skip
    sample = json.loads(result.stdout)
    sample["stdout"] = out.read_text(errors="replace")
    sample["stderr_tail"] = err.read_text(errors="replace").strip().splitlines()[-5:]
    sample["timed_out"] = sample["code"] in (124, 137) and bool(timeout)
    return sample


def _version(command) -> str:
    try:
        lines = subprocess.run(command, capture_output=True, text=True, timeout=120).stdout.strip().splitlines()
        return lines[-1] if lines else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def code_state() -> dict:
    commit = _version(["git", "-C", str(REPO), "rev-parse", "HEAD"])
    status = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--", "tangentbake"],
                            capture_output=True, text=True).stdout.strip()  # fmt: skip
    return {"commit": commit, "tangentbake_modified": status != ""}


def machine() -> dict:
    sys.path.insert(0, str(REPO))
    from tangentbake.bench.machine import facts

    report = dict(facts())
    try:
        kib = next(line.split()[1] for line in Path("/proc/meminfo").read_text().splitlines() if line.startswith("MemTotal"))
        report["ram_gib"] = round(int(kib) / 2**20, 1)
    except (OSError, StopIteration):
        pass
    return report


def _load() -> float:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return float("nan")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=1800.0)
    parser.add_argument("--only", choices=PEERS)
    parser.add_argument("--blender-python", default=os.environ.get("TANGENTBAKE_BPY_PYTHON"))
    parser.add_argument("--tangentbake", help="command to run instead of this interpreter's tangentbake")
    parser.add_argument("--keep", type=Path, help="copy the inputs and the last output of each peer here")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)

    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    work = Path(tempfile.mkdtemp(prefix="bench-bake-map-"))
    peers, skipped = {}, {}
    if args.only in (None, "tangentbake"):
        ours = tangentbake_command(args.tangentbake)
        probe = subprocess.run([*ours, "bake-map", "--help"], capture_output=True, text=True, env=env)
        if probe.returncode == 0:
            peers["tangentbake"] = lambda spec, out: [*ours, "bake-map", str(spec["low"]), "--high", str(spec["high"]), "-o",
                                                      str(out), "--size", f"{spec['size']}x{spec['size']}",
                                                      "--distance", repr(EXTRUSION), "--method", "mikktspace"]  # fmt: skip
        else:
            skipped["tangentbake"] = "`tangentbake bake-map` does not run here yet"
    if args.only in (None, "blender"):
        if args.blender_python:
            script = work / "blender_bake.py"
            script.write_text(BLENDER_BAKE)
            peers["blender"] = lambda spec, out: [args.blender_python, str(script), str(spec["low"]), str(spec["high"]), str(out),
                                                  str(spec["size"]), repr(EXTRUSION), repr(2 * EXTRUSION), ""]  # fmt: skip
        else:
            skipped["blender"] = "no --blender-python or TANGENTBAKE_BPY_PYTHON"
    for name, why in skipped.items():
        print(f"bench: {name} left out: {why}", file=sys.stderr)

    # tangentbake from compiled bytecode, as an installed package has it: where the environment
    # sets PYTHONDONTWRITEBYTECODE, every run would compile its modules again (bpy's wheel ships
    # its bytecode). The bytecode is written by one untimed run at 64² before the cases.
    envs = {peer: env for peer in PEERS}
    envs["tangentbake"] = {k: v for k, v in env.items() if k != "PYTHONDONTWRITEBYTECODE"} | {
        "PYTHONPYCACHEPREFIX": str(work / "pycache")
    }
    report = {"benchmark": "bake-map", "machine": machine(), "code": code_state(), "repeats": args.repeats,
              "warmup": args.warmup, "skipped": skipped, "cases": {}, "load_average": {"start": _load()}}  # fmt: skip
    try:
        inputs = make_inputs(work, args.cases)
        if "tangentbake" in peers:
            prime = dict(inputs[args.cases[0]], size=64)
            subprocess.run(peers["tangentbake"](prime, work / "prime.png"), env=envs["tangentbake"], capture_output=True)
        for name in args.cases:
            spec = inputs[name]
            row = {k: spec[k] for k in ("triangles", "low_triangles", "size")} | {"load_start": _load(), "peers": {}}
            samples = {peer: [] for peer in peers}
            print(f"\n{name}: HIGH {spec['triangles']:,} triangles, {spec['size']}² (load {row['load_start']})", file=sys.stderr)
            for round_index in range(args.warmup + args.repeats):
                for peer in list(samples):
                    out = work / f"out-{name}-{peer}.png"
                    out.unlink(missing_ok=True)
                    sample = measure(peers[peer](spec, out), work, f"{name}-{peer}", envs[peer], args.timeout)
                    size = png_size(out)
                    if sample["code"] != 0 or size != (spec["size"], spec["size"]):
                        what = (f"timed out (> {args.timeout:g} s)" if sample["timed_out"] else
                                f"exited {sample['code']}, output {size}: " + " | ".join(sample["stderr_tail"]))  # fmt: skip
                        print(f"  {peer:12s} {what}", file=sys.stderr)
                        row["peers"][peer] = {"failed": what, "wall_s_at_stop": sample["wall_s"]}
                        del samples[peer]
                        continue
                    timed = round_index >= args.warmup
                    print(f"  {'run' if timed else 'warm-up':7s} {peer:12s} {sample['wall_s']:8.2f} s "
                          f"{sample['max_rss_bytes'] / 2**20:7.0f} MiB  (load {_load()})", file=sys.stderr)  # fmt: skip
                    if args.keep:
                        args.keep.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(out, args.keep / out.name)
                    if timed:
                        samples[peer].append(sample)
            for peer, runs in samples.items():
                walls = [r["wall_s"] for r in runs]
                entry = {"median_s": statistics.median(walls), "runs_s": walls,
                         "median_user_s": statistics.median(r["user_s"] for r in runs),
                         "median_sys_s": statistics.median(r["sys_s"] for r in runs),
                         "peak_rss_mib": max(r["max_rss_bytes"] for r in runs) / 2**20}  # fmt: skip
                if peer == "blender":
                    inner = [json.loads(r["stdout"].strip().splitlines()[-1]) for r in runs]
                    entry["inner_s"] = {k: statistics.median(i[k] for i in inner) for k in inner[0] if k.endswith("_s")}
                    report["machine"]["bpy"] = inner[0]["version"]
                row["peers"][peer] = entry
            mine, theirs = row["peers"].get("tangentbake", {}), row["peers"].get("blender", {})  # not `ours`: the command
            if "median_s" in mine and "median_s" in theirs:
                row["ratios"] = {"blender_over_tangentbake_time": theirs["median_s"] / mine["median_s"],
                                 "tangentbake_over_blender_memory": mine["peak_rss_mib"] / theirs["peak_rss_mib"]}  # fmt: skip
            row["load_end"] = _load()
            report["cases"][name] = row
    finally:
        report["load_average"]["end"] = _load()
        report["code_after"] = code_state()
        if args.keep:
            args.keep.mkdir(parents=True, exist_ok=True)
            for path in work.glob("*.obj"):
                shutil.copy2(path, args.keep / path.name)
        shutil.rmtree(work, ignore_errors=True)

    print_report(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


def print_report(report: dict) -> None:
    m = report["machine"]
    print(f"\nMachine: {m.get('nproc')} cores, {m.get('cpu')}, {m.get('ram_gib', '?')} GiB, {m.get('os')}, "
          f"Python {m.get('python')}, numpy {m.get('numpy')}, bpy {m.get('bpy', '-')}")  # fmt: skip
    print(f"Code: {report['code']['commit'][:10]}; median of {report['repeats']}; "
          f"load average {report['load_average']['start']} -> {report['load_average']['end']}")  # fmt: skip
    for name, why in report["skipped"].items():
        print(f"left out: {name} ({why})")
    for name, row in report["cases"].items():
        print(f"\n{name}: HIGH {row['triangles']:,} triangles onto LOW {row['low_triangles']:,}, map {row['size']}²")
        print(f"  {'peer':12s} {'median s':>9s} {'user s':>8s} {'sys s':>7s} {'peak MiB':>9s}")
        for peer, entry in row["peers"].items():
            if "median_s" not in entry:
                print(f"  {peer:12s} {entry['failed']}")
                continue
            print(f"  {peer:12s} {entry['median_s']:9.2f} {entry['median_user_s']:8.2f} {entry['median_sys_s']:7.2f} "
                  f"{entry['peak_rss_mib']:9.0f}")  # fmt: skip
            if "inner_s" in entry:
                print(
                    "  " + " " * 12 + " (inside: " + ", ".join(f"{k[:-2]} {v:.2f} s" for k, v in entry["inner_s"].items()) + ")"
                )
        ratios = row.get("ratios")
        if ratios:
            speed, memory = ratios["blender_over_tangentbake_time"], ratios["tangentbake_over_blender_memory"]
            verdict = f"time Blender / tangentbake {speed:.2f}x (target >= 4: {'met' if speed >= 4 else 'NOT met'})"
            if row["triangles"] > 1_000_000:
                verdict += (
                    f"; memory tangentbake / Blender {memory:.2f} (target <= 0.25: {'met' if memory <= 0.25 else 'NOT met'})"
                )
            print("  " + verdict)


if __name__ == "__main__":
    sys.exit(main())
