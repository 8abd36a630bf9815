"""Bake benchmark: whole-process `tangentbake bake` against `gltf-transform tangents`.

Run on demand (pytest does not collect it):

    python tests/bench/bench_bake.py --json bake.json

Both peers get the same GLB in (a UV sphere from tangentbake.bench.generate with NORMAL and
TEXCOORD_0, no TANGENT) and write a GLB out; each run is a whole process, start-up included,
because that is what a build script pays per asset. Every run happens inside its own fresh
measuring child, so getrusage(RUSAGE_CHILDREN) in that child sees exactly one command and the
peak-memory numbers of the two peers never mix. Runs alternate between the peers so that drift
on the machine (thermal, other load) hits both alike; the median of the repeats is reported.

The input file is written with trimesh rather than tangentbake's own writer, so a bug in the
code under test cannot shape its own benchmark input. Its radius is not 1 because on a unit
sphere positions and normals are bit-identical and trimesh's exporter then stores them in one
shared buffer view, which real assets do not do.

gltf-transform is run through tests/bench/node_modules/.bin (or the project root's) directly instead of `npx`, which
would add npm's own start-up (about 0.3 s) to the peer's time and flatter tangentbake.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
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

from measure import MEASURE_CHILD as _MEASURE  # noqa: E402 (the bench folder is on sys.path when run as a script)


def _glb_json(path: Path) -> dict:
    """The JSON chunk of a GLB (header: magic, version, length; then chunk length and type)."""
    with open(path, "rb") as handle:
        head = handle.read(20)
        magic, _, _, chunk_length, chunk_type = struct.unpack("<4sIIII", head)
        if magic != b"glTF" or chunk_type != 0x4E4F534A:
            raise SystemExit(f"bench: {path.name} is not a GLB with a JSON chunk")
        return json.loads(handle.read(chunk_length))


def _attributes(path: Path) -> list[dict]:
    doc = _glb_json(path)
    return [prim["attributes"] for mesh in doc.get("meshes", []) for prim in mesh["primitives"]]


def write_input(path: Path, target_triangles: int) -> dict:
    """A UV-sphere GLB with NORMAL and TEXCOORD_0 and no TANGENT; returns its counts."""
    sys.path.insert(0, str(REPO))
    import numpy as np
    import trimesh

    from tangentbake.bench.generate import sphere_mesh

    prim, _ = sphere_mesh(target_triangles, radius=1.5)
    # trimesh keeps UVs v-up (OpenGL) and flips v when it writes glTF; ours are already glTF.
    uv_v_up = np.column_stack([prim.uvs[:, 0], 1.0 - prim.uvs[:, 1]])
    mesh = trimesh.Trimesh(
        prim.positions,
        prim.faces,
        vertex_normals=prim.normals,
        visual=trimesh.visual.TextureVisuals(uv=uv_v_up),
        process=False,
        validate=False,
    )
    path.write_bytes(mesh.export(file_type="glb", include_normals=True))
    attributes = _attributes(path)
    if len(attributes) != 1 or not {"POSITION", "NORMAL", "TEXCOORD_0"} <= set(attributes[0]) or "TANGENT" in attributes[0]:
        raise SystemExit(f"bench: the input GLB has the wrong attributes: {attributes}")
    return {"triangles": prim.face_count, "vertices": prim.vertex_count, "bytes": path.stat().st_size}


def tangentbake_command(override: str | None) -> list[str]:
    if override:
        return override.split()
    script = Path(sys.executable).parent / "tangentbake"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "tangentbake"]


def gltf_transform_command() -> list[str]:
    """tests/bench/node_modules' gltf-transform, else the project root's (as bench_mikk.py)."""
    for root in (HERE, REPO):
        binary = root / "node_modules" / ".bin" / "gltf-transform"
        if binary.exists():
            return [str(binary)]
    raise SystemExit("bench: gltf-transform is not installed — run `npm ci` in tests/bench")


def measure(command: list[str], log_dir: Path, label: str, env: dict) -> dict:
    out, err = log_dir / f"{label}.stdout", log_dir / f"{label}.stderr"
    result = subprocess.run(
        [sys.executable, "-c", _MEASURE, str(out), str(err), *command],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    sample = json.loads(result.stdout)
    if sample["code"] != 0:
        tail = err.read_text(errors="replace").strip().splitlines()[-5:]
        raise SystemExit(f"bench: {label} exited {sample['code']}:\n  " + "\n  ".join(tail))
    return sample


def check_output(path: Path, label: str, vertices_in: int) -> int:
    """The run must have written a GLB with TANGENT on the primitive; returns its vertex count."""
    if not path.exists():
        raise SystemExit(f"bench: {label} wrote no output file")
    doc = _glb_json(path)
    attributes = _attributes(path)
    if len(attributes) != 1 or "TANGENT" not in attributes[0]:
        raise SystemExit(f"bench: {label} output has no TANGENT: {attributes}")
    accessor = doc["accessors"][attributes[0]["TANGENT"]]
    if accessor["type"] != "VEC4" or accessor["count"] < vertices_in:
        raise SystemExit(f"bench: {label} TANGENT accessor looks wrong: {accessor}")
    return int(accessor["count"])


def _read(path: str, key: str) -> str:
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith(key):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def _version(command: list[str]) -> str:
    try:
        return subprocess.run(command, capture_output=True, text=True, timeout=60).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def code_state() -> dict:
    """Which tangentbake code was measured: the commit, and whether the package had local edits."""
    commit = _version(["git", "-C", str(REPO), "rev-parse", "HEAD"])
    status = _version(["git", "-C", str(REPO), "status", "--porcelain", "--", "tangentbake"])
    return {"commit": commit, "tangentbake_modified": status not in ("", "unknown")}


def _load_average() -> float | None:
    try:
        return os.getloadavg()[0]
    except OSError:
        return None


def machine() -> dict:
    import numpy

    mem_kib = _read("/proc/meminfo", "MemTotal").split()[0]
    return {
        "nproc": os.cpu_count(),
        "cpu": _read("/proc/cpuinfo", "model name") if sys.platform.startswith("linux") else platform.processor(),
        "ram_gib": round(int(mem_kib) / 2**20, 1) if mem_kib.isdigit() else None,
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "node": _version(["node", "--version"]),
        "gltf_transform": _version(gltf_transform_command() + ["--version"]).splitlines()[-1],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--triangles", type=int, default=1_000_000, help="sphere size (default 1,000,000)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per peer; the median is reported")
    parser.add_argument("--warmup", type=int, default=1, help="untimed runs per peer first (page cache, JIT)")
    parser.add_argument("--json", type=Path, help="write the numbers here as JSON")
    parser.add_argument("--tangentbake", help="command to run instead of the venv's tangentbake, e.g. 'tangentbake'")
    parser.add_argument("--only", choices=["tangentbake", "gltf-transform"], help="measure one peer only")
    parser.add_argument("--keep", type=Path, help="keep the input and output files in this folder")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0:
        parser.error("--repeats must be >= 1 and --warmup >= 0")

    work = Path(tempfile.mkdtemp(prefix="tangentbake-bench-"))
    try:
        source = work / "sphere.glb"
        start = time.perf_counter()
        counts = write_input(source, args.triangles)
        print(
            f"input: {counts['triangles']:,} triangles, {counts['vertices']:,} vertices, "
            f"{counts['bytes'] / 1e6:.1f} MB ({time.perf_counter() - start:.1f} s to generate)",
            file=sys.stderr,
        )

        # The checkout under test wins over any installed copy.
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
        peers = {
            "tangentbake": lambda inp, out: (
                tangentbake_command(args.tangentbake) + ["bake", str(inp), "-o", str(out), "--method", "exact"]
            ),
            "gltf-transform": lambda inp, out: gltf_transform_command() + ["tangents", str(inp), str(out)],
        }
        if args.only:
            peers = {args.only: peers[args.only]}

        code_before = code_state()
        load_before = _load_average()
        samples = {name: [] for name in peers}
        output_vertices = {}
        for round_index in range(args.warmup + args.repeats):
            timed = round_index >= args.warmup
            for name, build in peers.items():
                out = work / f"{name}.glb"
                out.unlink(missing_ok=True)
                sample = measure(build(source, out), work, name, env)
                output_vertices[name] = check_output(out, name, counts["vertices"])
                tag = "run" if timed else "warm-up"
                print(
                    f"  {tag} {name:15s} {sample['wall_s']:7.2f} s  {sample['max_rss_bytes'] / 2**20:7.0f} MiB", file=sys.stderr
                )
                if timed:
                    samples[name].append(sample)
        if args.keep:
            args.keep.mkdir(parents=True, exist_ok=True)
            for path in work.glob("*.glb"):
                shutil.copy2(path, args.keep / path.name)

        code_after = code_state()
        if code_after != code_before:
            # A benchmark of code that changed under it is not one measurement: say so loudly.
            print(
                f"bench: WARNING the tangentbake code changed during the run "
                f"({code_before} -> {code_after}); rerun for clean numbers",
                file=sys.stderr,
            )
        summary = {}
        for name, runs in samples.items():
            walls = [run["wall_s"] for run in runs]
            summary[name] = {
                "median_s": statistics.median(walls),
                "min_s": min(walls),
                "max_s": max(walls),
                # user and system CPU apart: system time (page faults on fresh temporaries)
                # is what varies most between runs on a busy machine
                "median_user_s": statistics.median(run["user_s"] for run in runs),
                "median_sys_s": statistics.median(run["sys_s"] for run in runs),
                "median_cpu_s": statistics.median(run["user_s"] + run["sys_s"] for run in runs),
                "peak_rss_mib": max(run["max_rss_bytes"] for run in runs) / 2**20,
                "output_vertices": output_vertices[name],
                "runs_s": walls,
            }
        ratios = {}
        if len(summary) == 2:
            tb, gt = summary["tangentbake"], summary["gltf-transform"]
            ratios = {
                "time_gltf_transform_over_tangentbake": gt["median_s"] / tb["median_s"],
                "memory_gltf_transform_over_tangentbake": gt["peak_rss_mib"] / tb["peak_rss_mib"],
                # CPU seconds are far less sensitive than wall time to other load on the machine
                "cpu_gltf_transform_over_tangentbake": gt["median_cpu_s"] / tb["median_cpu_s"],
            }

        print()
        print(
            f"Bake: {counts['triangles']:,}-triangle UV sphere GLB, whole process, "
            f"median of {args.repeats} (peak RSS = max over runs)"
        )
        print(
            f"{'peer':16s} {'median s':>9s} {'min s':>7s} {'max s':>7s} {'user s':>7s} {'sys s':>7s} "
            f"{'peak MiB':>9s} {'verts out':>10s}"
        )
        for name, row in summary.items():
            print(
                f"{name:16s} {row['median_s']:9.2f} {row['min_s']:7.2f} {row['max_s']:7.2f} "
                f"{row['median_user_s']:7.2f} {row['median_sys_s']:7.2f} {row['peak_rss_mib']:9.0f} {row['output_vertices']:10,d}"
            )
        if ratios:
            time_ratio = ratios["time_gltf_transform_over_tangentbake"]
            memory_ratio = ratios["memory_gltf_transform_over_tangentbake"]
            print(
                f"ratio gltf-transform / tangentbake: time {time_ratio:.2f}x, peak memory {memory_ratio:.2f}x, "
                f"CPU time {ratios['cpu_gltf_transform_over_tangentbake']:.2f}x"
            )
            print(f"target (time >= 8x, memory > 1x): {'met' if time_ratio >= 8 and memory_ratio > 1 else 'NOT met'}")

        if args.json:
            report = {
                "benchmark": "bake",
                "input": counts,
                "repeats": args.repeats,
                "warmup": args.warmup,
                # basenames only: the report is meant to be shareable, without this machine's paths
                "commands": {
                    name: " ".join(Path(part).name for part in build(Path("IN.glb"), Path("OUT.glb")))
                    for name, build in peers.items()
                },
                "code": code_after,
                "code_before": code_before,
                "code_changed_during_run": code_after != code_before,
                "machine": machine(),
                # 1-minute load average before and after: wall times are only comparable between
                # runs made on an otherwise idle machine
                "load_average": [load_before, _load_average()],
                "results": summary,
                "ratios": ratios,
            }
            args.json.write_text(json.dumps(report, indent=2) + "\n")
            print(f"wrote {args.json}", file=sys.stderr)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
