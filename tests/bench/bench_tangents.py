"""Tangent benchmark: --method mikktspace against gltf-transform and Blender; exact against memory.

Run on demand (pytest does not collect it), from the project root:

    python tests/bench/bench_tangents.py --blender-python PATH/TO/venv-with-bpy/bin/python --json tangents.json

Part 1, whole process, 1M-triangle UV-sphere GLB in (NORMAL + TEXCOORD_0, no TANGENT, written
with trimesh so the code under test does not make its own input):

* ``tangentbake bake IN.glb -o OUT.glb --method mikktspace`` (GLB out);
* ``gltf-transform tangents IN.glb OUT.glb`` (tests/bench/node_modules, `npm ci` there; the
  MikkTSpace WASM build, GLB out);
* Blender's MikkTSpace through ``bpy``: a child interpreter that has bpy reads the GLB's arrays,
  builds the mesh with foreach_set, sets the GLB normals as custom normals, runs
  ``Mesh.calc_tangents()`` and saves the loop tangents (.npy out; Blender's glTF exporter would
  measure the exporter, not MikkTSpace). bpy pins numpy 1.26, so it lives in its own venv
  (``--blender-python``); it is never a dependency of tangentbake or its tests.

Every run happens in a fresh measuring child that reads getrusage(RUSAGE_CHILDREN), so the
peak RSS of one run never mixes with another's. Runs alternate between peers; the median of
``--repeats`` is reported, after one untimed warm-up each.

Part 2, in process: the exact method's compute alone (bake_tangents on the in-memory sphere,
fastest of 5, with the compiled kernels and with the numpy version) against the memory-bandwidth floor of 36 bytes read and written per triangle,
using this machine's copy bandwidth measured in the same run with numpy (a 256 MiB copy: each
byte copied is one byte read and one written, so traffic = 2 x size / time).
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
BYTES_PER_TRIANGLE = 36

from measure import MEASURE_CHILD as _MEASURE  # noqa: E402 (the bench folder is on sys.path when run as a script)

# Runs inside the bpy interpreter. Reads the GLB written by write_input: one primitive,
# POSITION / NORMAL / TEXCOORD_0 float accessors and uint32 indices in one binary chunk.
_BLENDER = r"""
import json, struct, sys, time
import numpy as np
start = time.perf_counter()
import bpy
imported = time.perf_counter()
source, target = sys.argv[1], sys.argv[2]
data = open(source, "rb").read()
length, _ = struct.unpack_from("<II", data, 12)
doc = json.loads(data[20:20 + length])
binary = data[20 + length + 8:]
def accessor(index, components, dtype):
    a = doc["accessors"][index]
    view = doc["bufferViews"][a["bufferView"]]
    offset = view.get("byteOffset", 0) + a.get("byteOffset", 0)
    count = a["count"] * components
    return np.frombuffer(binary, dtype=dtype, count=count, offset=offset).reshape(a["count"], components)
primitive = doc["meshes"][0]["primitives"][0]
positions = accessor(primitive["attributes"]["POSITION"], 3, np.float32)
normals = accessor(primitive["attributes"]["NORMAL"], 3, np.float32)
uvs = accessor(primitive["attributes"]["TEXCOORD_0"], 2, np.float32)
index_type = {5125: np.uint32, 5123: np.uint16}[doc["accessors"][primitive["indices"]]["componentType"]]
faces = accessor(primitive["indices"], 1, index_type).astype(np.int32).ravel()
read = time.perf_counter()
mesh = bpy.data.meshes.new("bench")
mesh.vertices.add(len(positions))
mesh.vertices.foreach_set("co", positions.ravel())
mesh.loops.add(len(faces))
mesh.loops.foreach_set("vertex_index", faces)
mesh.polygons.add(len(faces) // 3)
mesh.polygons.foreach_set("loop_start", np.arange(0, len(faces), 3, dtype=np.int32))
mesh.update()
layer = mesh.uv_layers.new(name="UVMap")
loop_uv = uvs[faces]
loop_uv = np.column_stack([loop_uv[:, 0], 1.0 - loop_uv[:, 1]]).astype(np.float32)  # Blender's v is up
layer.data.foreach_set("uv", loop_uv.ravel())
mesh.normals_split_custom_set_from_vertices(normals)
built = time.perf_counter()
mesh.calc_tangents(uvmap="UVMap")
computed = time.perf_counter()
tangents = np.zeros(len(faces) * 3, dtype=np.float32)
mesh.loops.foreach_get("tangent", tangents)
signs = np.zeros(len(faces), dtype=np.float32)
mesh.loops.foreach_get("bitangent_sign", signs)
np.save(target, np.column_stack([tangents.reshape(-1, 3), signs]))
done = time.perf_counter()
print(json.dumps({"import_bpy_s": imported - start, "read_s": read - imported, "build_s": built - read,
                  "calc_tangents_s": computed - built, "fetch_write_s": done - computed, "version": bpy.app.version_string}))
"""


def _glb_json(path: Path) -> dict:
    with open(path, "rb") as handle:
        magic, _, _, chunk_length, chunk_type = struct.unpack("<4sIIII", handle.read(20))
        if magic != b"glTF" or chunk_type != 0x4E4F534A:
            raise SystemExit(f"bench: {path.name} is not a GLB with a JSON chunk")
        return json.loads(handle.read(chunk_length))


def write_input(path: Path, target_triangles: int) -> dict:
    """A UV-sphere GLB (trimesh's exporter) with NORMAL and TEXCOORD_0, no TANGENT."""
    import numpy as np
    import trimesh

    from tangentbake.bench.generate import sphere_mesh

    prim, _ = sphere_mesh(target_triangles, radius=1.5)  # not 1: positions and normals must differ
    mesh = trimesh.Trimesh(
        prim.positions,
        prim.faces,
        vertex_normals=prim.normals,
        process=False,
        validate=False,
        visual=trimesh.visual.TextureVisuals(uv=np.column_stack([prim.uvs[:, 0], 1.0 - prim.uvs[:, 1]])),
    )
    path.write_bytes(mesh.export(file_type="glb", include_normals=True))
    attributes = _glb_json(path)["meshes"][0]["primitives"][0]["attributes"]
    if not {"POSITION", "NORMAL", "TEXCOORD_0"} <= set(attributes) or "TANGENT" in attributes:
        raise SystemExit(f"bench: the input GLB has the wrong attributes: {attributes}")
    return {"triangles": prim.face_count, "vertices": prim.vertex_count, "bytes": path.stat().st_size}


def measure(command, log_dir: Path, label: str, env: dict) -> dict:
    out, err = log_dir / f"{label}.stdout", log_dir / f"{label}.stderr"
    result = subprocess.run(
        [sys.executable, "-c", _MEASURE, str(out), str(err), *command], capture_output=True, text=True, env=env, check=True
    )
    sample = json.loads(result.stdout)
    if sample["code"] != 0:
        tail = err.read_text(errors="replace").strip().splitlines()[-5:]
        raise SystemExit(f"bench: {label} exited {sample['code']}:\n  " + "\n  ".join(tail))
    sample["stdout"] = out.read_text(errors="replace")
    return sample


def check_output(path: Path, label: str, triangles: int) -> None:
    """A failing run must never be timed as a fast one: the output has to hold the tangents."""
    if not path.exists():
        raise SystemExit(f"bench: {label} wrote no output")
    if path.suffix == ".npy":
        import numpy as np

        tangents = np.load(path)
        if tangents.shape != (3 * triangles, 4) or not np.isfinite(tangents).all():
            raise SystemExit(f"bench: {label} output has shape {tangents.shape} or non-finite values")
        return
    attributes = _glb_json(path)["meshes"][0]["primitives"][0]["attributes"]
    if "TANGENT" not in attributes:
        raise SystemExit(f"bench: {label} output has no TANGENT")


def copy_bandwidth(size_bytes: int = 256 * 2**20, repeats: int = 5) -> float:
    """Read + write traffic of a large numpy copy, bytes/s (best of ``repeats``)."""
    import numpy as np

    source = np.ones(size_bytes // 8)
    target = np.zeros_like(source)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        np.copyto(target, source)
        best = min(best, time.perf_counter() - start)
    return 2.0 * source.nbytes / best


def exact_compute(triangles: int, repeats: int = 5) -> dict:
    """bake_tangents(method='exact') alone on an in-memory sphere, fastest of ``repeats``.

    Measured with the compiled kernels (what an install with a C compiler runs) and with the
    numpy version (TANGENTBAKE_NATIVE=0), alternating; the two outputs must be bit-identical.
    """
    import numpy as np

    from tangentbake._malloc import keep_freed_memory
    from tangentbake.bench.generate import sphere_mesh
    from tangentbake.bake.options import TangentOptions
    from tangentbake.tangents import bake_tangents, native

    keep_freed_memory()  # as the CLI does: freed temporaries stay in the heap between runs
    primitive, _ = sphere_mesh(triangles)
    variants = {"compiled": "1", "numpy": "0"} if native._native is not None else {"numpy": "0"}
    times = {name: [] for name in variants}
    outputs = {}
    saved = os.environ.get("TANGENTBAKE_NATIVE")
    try:
        for _ in range(repeats):
            for name, flag in variants.items():
                os.environ["TANGENTBAKE_NATIVE"] = flag
                start = time.perf_counter()
                outputs[name] = bake_tangents(primitive, TangentOptions(method="exact"))
                times[name].append(time.perf_counter() - start)
    finally:
        os.environ.pop("TANGENTBAKE_NATIVE", None)
        if saved is not None:
            os.environ["TANGENTBAKE_NATIVE"] = saved
    if len(outputs) == 2 and not np.array_equal(outputs["compiled"].tangents, outputs["numpy"].tangents):
        raise SystemExit("bench: the compiled and numpy exact kernels disagree")
    best = next(iter(variants))
    result = {
        "triangles": primitive.face_count,
        "kernel": best,
        "best_s": min(times[best]),
        "median_s": statistics.median(times[best]),
    }
    result["variants"] = {name: {"best_s": min(t), "median_s": statistics.median(t)} for name, t in times.items()}
    return result


def _version(command) -> str:
    try:
        return subprocess.run(command, capture_output=True, text=True, timeout=120).stdout.strip().splitlines()[-1]
    except (OSError, subprocess.SubprocessError, IndexError):
        return "unknown"


def machine() -> dict:
    from tangentbake.bench.machine import facts

    return {**facts(), "load_average": os.getloadavg()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--triangles", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--blender-python", help="an interpreter with bpy (PyPI `bpy`); Blender is skipped without it")
    parser.add_argument("--skip", action="append", default=[], choices=["gltf-transform", "blender", "exact"])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    script = Path(sys.executable).parent / "tangentbake"
    tangentbake = [str(script)] if script.exists() else [sys.executable, "-m", "tangentbake"]
    peers = {"tangentbake mikktspace": lambda i, o: tangentbake + ["bake", str(i), "-o", str(o), "--method", "mikktspace", "-q"]}
    suffix = {"tangentbake mikktspace": ".glb"}
    if "gltf-transform" not in args.skip:
        binary = HERE / "node_modules" / ".bin" / "gltf-transform"
        if not binary.exists():
            raise SystemExit("bench: gltf-transform is not installed — run `npm ci` in tests/bench (or --skip gltf-transform)")
        peers["gltf-transform"] = lambda i, o: [str(binary), "tangents", str(i), str(o)]
        suffix["gltf-transform"] = ".glb"
    work = Path(tempfile.mkdtemp(prefix="tangentbake-bench-"))
    if "blender" not in args.skip and args.blender_python:
        blender_script = work / "blender_tangents.py"
        blender_script.write_text(_BLENDER)
        peers["blender"] = lambda i, o: [args.blender_python, str(blender_script), str(i), str(o)]
        suffix["blender"] = ".npy"

    report = {"benchmark": "tangents", "machine": machine()}
    try:
        source = work / "sphere.glb"
        counts = write_input(source, args.triangles)
        report["input"] = counts
        print(f"input: {counts['triangles']:,} triangles, {counts['vertices']:,} vertices", file=sys.stderr)
        samples = {name: [] for name in peers}
        for round_index in range(args.warmup + args.repeats):
            for name, build in peers.items():
                out = work / f"out-{name.replace(' ', '-')}{suffix[name]}"
                out.unlink(missing_ok=True)
                sample = measure(build(source, out), work, name.replace(" ", "-"), env)
                check_output(out, name, counts["triangles"])
                timed = round_index >= args.warmup
                print(
                    f"  {'run' if timed else 'warm-up'} {name:24s} {sample['wall_s']:6.2f} s "
                    f"{sample['max_rss_bytes'] / 2**20:6.0f} MiB",
                    file=sys.stderr,
                )
                if timed:
                    samples[name].append(sample)
        results = {}
        for name, runs in samples.items():
            row = {
                "median_s": statistics.median(r["wall_s"] for r in runs),
                "min_s": min(r["wall_s"] for r in runs),
                "runs_s": [r["wall_s"] for r in runs],
                "peak_rss_mib": max(r["max_rss_bytes"] for r in runs) / 2**20,
                "median_user_s": statistics.median(r["user_s"] for r in runs),
                "median_sys_s": statistics.median(r["sys_s"] for r in runs),
            }
            if name == "blender":
                inner = [json.loads(r["stdout"].strip().splitlines()[-1]) for r in runs]
                row["inner"] = {k: statistics.median(i[k] for i in inner) for k in inner[0] if k != "version"}
                row["version"] = inner[0]["version"]
            results[name] = row
        report["whole_process"] = results
        ours = results["tangentbake mikktspace"]
        ratios = {
            f"time_{name}_over_tangentbake": r["median_s"] / ours["median_s"]
            for name, r in results.items()
            if name != "tangentbake mikktspace"
        }
        ratios.update(
            {
                f"memory_{name}_over_tangentbake": r["peak_rss_mib"] / ours["peak_rss_mib"]
                for name, r in results.items()
                if name != "tangentbake mikktspace"
            }
        )
        report["ratios"] = ratios

        print(f"\nWhole process, {counts['triangles']:,}-triangle sphere, median of {args.repeats}:")
        for name, r in results.items():
            extra = (
                f"  (calc_tangents alone {r['inner']['calc_tangents_s']:.2f} s, import bpy {r['inner']['import_bpy_s']:.2f} s)"
                if "inner" in r
                else ""
            )
            print(f"  {name:24s} {r['median_s']:6.2f} s  peak {r['peak_rss_mib']:6.0f} MiB{extra}")
        for key, value in ratios.items():
            print(f"  {key}: {value:.2f}x")
        if "time_gltf-transform_over_tangentbake" in ratios:
            print(
                f"  target time >= 3x gltf-transform: {'met' if ratios['time_gltf-transform_over_tangentbake'] >= 3 else 'NOT met'}"
            )
        if "time_blender_over_tangentbake" in ratios:
            print(f"  aim time >= 2x Blender: {'met' if ratios['time_blender_over_tangentbake'] >= 2 else 'NOT met'}")
    finally:
        shutil.rmtree(work, ignore_errors=True)

    if "exact" not in args.skip:
        bandwidth = copy_bandwidth()
        compute = exact_compute(args.triangles)
        floor = BYTES_PER_TRIANGLE * compute["triangles"] / bandwidth
        report["exact_compute"] = dict(
            compute, copy_bandwidth_gb_s=bandwidth / 1e9, floor_s=floor, ratio_to_floor=compute["best_s"] / floor
        )
        for name, variant in compute["variants"].items():
            variant["ratio_to_floor"] = variant["best_s"] / floor
        print(
            f"\nexact compute alone ({compute['kernel']} kernels): {compute['best_s']:.3f} s (median "
            f"{compute['median_s']:.3f}); copy bandwidth {bandwidth / 1e9:.1f} GB/s read+write -> floor "
            f"{floor * 1e3:.1f} ms; ratio {compute['best_s'] / floor:.0f}x "
            f"(target <= 50x: {'met' if compute['best_s'] / floor <= 50 else 'NOT met'})"
        )
        for name, variant in compute["variants"].items():
            print(
                f"  {name}: best {variant['best_s']:.3f} s, median {variant['median_s']:.3f} s, "
                f"{variant['ratio_to_floor']:.0f}x the floor"
            )
    report["load_average_after"] = os.getloadavg()
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
