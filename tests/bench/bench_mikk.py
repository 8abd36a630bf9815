"""MikkTSpace benchmark: whole-process `tangentbake bake --method mikktspace` against `gltf-transform tangents`.

Run on demand (pytest does not collect it), from the project root:

    python tests/bench/bench_mikk.py --json mikk.json

Input: a UV-sphere GLB of --triangles triangles (1,000,000 by default; NORMAL + TEXCOORD_0, no
TANGENT), written with trimesh by bench_tangents.write_input so the code under test does not
make its own input. Peers, each a whole process in a fresh measuring child (tests/bench/measure.py:
wall time, user and system CPU, peak RSS), runs alternating, one untimed warm-up each, then
--repeats timed runs; medians are reported:

* ``tangentbake bake IN.glb -o OUT.glb --method mikktspace --json`` with the compiled kernels
  (the summary's stage timings are kept: load, prepare, tangents, write);
* the same with TANGENTBAKE_NATIVE=0 (the numpy twins; --skip numpy leaves it out), whose output
  must be byte-identical to the compiled run's: the benchmark stops otherwise;
* ``gltf-transform tangents IN.glb OUT.glb`` (@gltf-transform/cli, MikkTSpace in WASM), run from
  node_modules/.bin directly, not through npx: tests/bench/node_modules (``npm ci`` there) or the
  project root's, or --gltf-transform PATH.

Every output must carry a TANGENT. Issue #23's row: tangentbake's median <= 0.40 s, >= 10x
faster than gltf-transform, peak RSS <= 300 MiB; the script prints which hold. The machine
(tangentbake.bench.machine) and the load average before and after go into the JSON: the ratios
only mean something on a machine that was otherwise idle.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

from bench_tangents import check_output, machine, measure, write_input  # noqa: E402 (the bench folder is on sys.path)

TARGET_S = 0.40
TARGET_RATIO = 10.0
TARGET_MIB = 300.0


def gltf_transform(explicit: str | None) -> Path | None:
    if explicit:
        return Path(explicit)
    for root in (HERE, REPO):
        binary = root / "node_modules" / ".bin" / "gltf-transform"
        if binary.exists():
            return binary
    return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--triangles", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--gltf-transform", help="the gltf-transform executable (default: node_modules/.bin)")
    parser.add_argument("--skip", action="append", default=[], choices=["gltf-transform", "numpy"])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    env.pop("TANGENTBAKE_NATIVE", None)
    script = Path(sys.executable).parent / "tangentbake"
    tangentbake = [str(script)] if script.exists() else [sys.executable, "-m", "tangentbake"]
    peers = {"tangentbake": (lambda i, o: tangentbake + ["bake", str(i), "-o", str(o), "--method", "mikktspace", "--json"], env)}
    if "numpy" not in args.skip:
        peers["tangentbake numpy twins"] = (peers["tangentbake"][0], {**env, "TANGENTBAKE_NATIVE": "0"})
    if "gltf-transform" not in args.skip:
        binary = gltf_transform(args.gltf_transform)
        if binary is None or not binary.exists():
            raise SystemExit(
                "bench: gltf-transform not found: `npm ci` in tests/bench, --gltf-transform PATH, or --skip gltf-transform"
            )
        peers["gltf-transform"] = (lambda i, o: [str(binary), "tangents", str(i), str(o)], env)

    report = {"benchmark": "mikktspace", "machine": machine()}
    work = Path(tempfile.mkdtemp(prefix="tangentbake-bench-mikk-"))
    try:
        source = work / "sphere.glb"
        counts = write_input(source, args.triangles)
        report["input"] = counts
        print(f"input: {counts['triangles']:,} triangles, {counts['vertices']:,} vertices", file=sys.stderr)
        samples = {name: [] for name in peers}
        outputs = {}
        for round_index in range(args.warmup + args.repeats):
            for name, (build, peer_env) in peers.items():
                label = name.replace(" ", "-")
                out = work / f"out-{label}.glb"
                out.unlink(missing_ok=True)
                sample = measure(build(source, out), work, label, peer_env)
                check_output(out, name, counts["triangles"])
                outputs[name] = out.read_bytes()
                timed = round_index >= args.warmup
                print(
                    f"  {'run' if timed else 'warm-up'} {name:24s} {sample['wall_s']:6.2f} s {sample['max_rss_bytes'] / 2**20:6.0f} MiB",
                    file=sys.stderr,
                )
                if timed:
                    samples[name].append(sample)
            if "tangentbake numpy twins" in outputs and outputs["tangentbake numpy twins"] != outputs["tangentbake"]:
                raise SystemExit("bench: the compiled and the numpy kernels wrote different files")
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
            if name.startswith("tangentbake"):
                stages = [json.loads(r["stdout"])["timings"] for r in runs]
                row["stages_s"] = {key: statistics.median(s[key] for s in stages) for key in stages[0]}
            results[name] = row
        report["whole_process"] = results
        ours = results["tangentbake"]
        report["identical_outputs"] = "tangentbake numpy twins" in results
        verdicts = {"time": ours["median_s"] <= TARGET_S, "memory": ours["peak_rss_mib"] <= TARGET_MIB}
        if "gltf-transform" in results:
            report["ratio_gltf_transform"] = results["gltf-transform"]["median_s"] / ours["median_s"]
            report["memory_ratio_gltf_transform"] = results["gltf-transform"]["peak_rss_mib"] / ours["peak_rss_mib"]
            verdicts["ratio"] = report["ratio_gltf_transform"] >= TARGET_RATIO
        report["targets_met"] = verdicts
    finally:
        shutil.rmtree(work, ignore_errors=True)
    report["load_average_after"] = os.getloadavg()

    print(f"\nWhole process, {counts['triangles']:,}-triangle sphere, median of {args.repeats}:")
    for name, r in results.items():
        stages = " ".join(f"{k} {v:.3f}" for k, v in r.get("stages_s", {}).items())
        print(
            f"  {name:24s} {r['median_s']:6.3f} s (min {r['min_s']:.3f}; user {r['median_user_s']:.2f} "
            f"sys {r['median_sys_s']:.2f})  peak {r['peak_rss_mib']:6.0f} MiB  {stages}"
        )
    if "ratio_gltf_transform" in report:
        print(
            f"  gltf-transform / tangentbake: {report['ratio_gltf_transform']:.2f}x time, {report['memory_ratio_gltf_transform']:.2f}x memory"
        )
    print(f"  targets (<= {TARGET_S} s, >= {TARGET_RATIO:g}x, <= {TARGET_MIB:g} MiB): {verdicts}")
    print(f"  load average before {report['machine']['load_average']}, after {report['load_average_after']}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
