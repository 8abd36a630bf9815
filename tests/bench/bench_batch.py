"""Batch benchmark: files per second at --jobs 1 and 2, a no-change re-run, peak memory per worker.

Run on demand (pytest does not collect it):

    python tests/bench/bench_batch.py --json batch.json
    python tests/bench/bench_batch.py --without-fsync     # also measure with fsync stubbed out

The tree is the acceptance test's (tests/batch_tree.make_tree): 1,000 good assets (generated
OBJ/PLY/GLB meshes of 8-150 triangles in nested folders and two copies of the fast fixtures)
and 20 corrupt or unsupported files. ``--detail D`` builds the same tree with D² times as many
triangles per generated mesh (D = 8: 500-9,600, most of them 1,500-9,600), closer to game
assets. Each measurement is a whole `python -m tangentbake batch` process into a fresh output
folder, start-up included, because that is what a build script pays.
--jobs 1 and --jobs 2 runs alternate, so drift on the machine (other load) hits both alike; the
median of the repeats is reported. Besides the whole-process rates it prints the steady rates
(first result to last, from the batch summary) and the whole-process speedup a perfect 2× on
everything after the first result would give ("2x bound"): the start-up before the first result
(the workers' imports) is the same whatever --jobs is.

Every run happens in its own fresh measuring child (as in bench_bake.py), so
getrusage(RUSAGE_CHILDREN).ru_maxrss there is the largest single process of that one batch
(parent, zygote or a worker). The per-worker peak is the largest ``peak_rss_mb`` the workers
report in their records (ru_maxrss of the worker process: a fork shares the zygote's pages, so
this counts the shared libraries too).

--without-fsync repeats the local runs with ``os.fsync`` replaced by a no-op (a sitecustomize on
PYTHONPATH, inherited by every worker). It is a diagnostic, not a way to run: the glTF writer
fsyncs every output, and on a disk whose flushes serialize, that latency, not the CPU, bounds the
rate of small files; the stubbed run shows what the second core gives the CPU-bound part.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

_MEASURE = r"""
import json, resource, subprocess, sys, time
start = time.perf_counter()
code = subprocess.call(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=sys.stderr)
wall = time.perf_counter() - start
usage = resource.getrusage(resource.RUSAGE_CHILDREN)
scale = 1 if sys.platform == "darwin" else 1024
print(json.dumps({"code": code, "wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
                  "max_rss_bytes": usage.ru_maxrss * scale}))
"""


def _environment(without_fsync: Path | None, bytecode: Path) -> dict:
    env = dict(os.environ)
    # Compiled bytecode, as an installed package has it: with PYTHONDONTWRITEBYTECODE set (some
    # CI environments do) every process would compile tangentbake's modules again.
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = str(bytecode)
    paths = [str(REPO)] + ([str(without_fsync)] if without_fsync else [])
    env["PYTHONPATH"] = os.pathsep.join(paths + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def run_batch(src: Path, out: Path, jobs: int, env: dict) -> dict:
    report = out.parent / f"{out.name}.report.json"
    command = [
        sys.executable,
        "-m",
        "tangentbake",
        "batch",
        str(src),
        "-o",
        str(out),
        "--jobs",
        str(jobs),
        "-q",
        "--report",
        str(report),
    ]
    measured = subprocess.run([sys.executable, "-c", _MEASURE, *command], env=env, capture_output=True, text=True, check=True)
    result = json.loads(measured.stdout)
    if not report.is_file():
        raise RuntimeError(f"batch exited {result['code']} without a report: {' '.join(command)}")
    lines = [json.loads(line) for line in report.read_text().splitlines()]
    summary, records = lines[-1], lines[:-1]
    if result["code"] != summary["exit_code"]:
        raise RuntimeError(f"exit code {result['code']} but the summary says {summary['exit_code']}")
    result.update(
        tasks=summary["tasks"],
        ok=summary["ok"],
        failed=summary["failed"],
        skipped=summary["skipped"],
        run_s=summary["run_seconds"],
        workers_started=summary["workers_started"],
        first_result_s=summary["first_result_seconds"],
        steady_files_per_s=summary["steady_files_per_second"],
        worker_peak_mb=max((r.get("peak_rss_mb") or 0 for r in records), default=0),
        files_per_s=summary["tasks"] / result["wall_s"] if summary["tasks"] else None,
    )
    return result


def _median(runs: list[dict], key: str):
    values = [r[key] for r in runs if r[key] is not None]
    return statistics.median(values) if values else None


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine() -> dict:
    from tangentbake.bench.machine import facts

    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    return {**facts(), "commit": commit}


def series(src: Path, work: Path, label: str, repeats: int, env: dict) -> dict:
    runs = {1: [], 2: []}
    for repeat in range(repeats):
        for jobs in (1, 2):
            out = work / f"{label}-j{jobs}-{repeat}"
            runs[jobs].append(run_batch(src, out, jobs, env))
            print(f"  {label} jobs={jobs} run {repeat + 1}: {runs[jobs][-1]['wall_s']:.2f} s", file=sys.stderr)
    # Outputs must not depend on --jobs (the acceptance test checks it too; a benchmark of wrong
    # outputs would be worthless).
    from batch_cli import output_files

    if output_files(work / f"{label}-j1-0") != output_files(work / f"{label}-j2-0"):
        raise RuntimeError("--jobs 1 and --jobs 2 outputs differ")
    result = {}
    for jobs in (1, 2):
        result[f"jobs{jobs}"] = {
            "wall_s": _median(runs[jobs], "wall_s"),
            "files_per_s": _median(runs[jobs], "files_per_s"),
            "cpu_s": _median(runs[jobs], "cpu_s"),
            "worker_peak_mb": max(r["worker_peak_mb"] for r in runs[jobs]),
            "first_result_s": _median(runs[jobs], "first_result_s"),
            "steady_files_per_s": _median(runs[jobs], "steady_files_per_s"),
            "max_process_rss_mb": max(r["max_rss_bytes"] for r in runs[jobs]) / 2**20,
            "workers_started": runs[jobs][0]["workers_started"],
            "tasks": runs[jobs][0]["tasks"],
            "runs_wall_s": [round(r["wall_s"], 3) for r in runs[jobs]],
        }
    result["speedup"] = result["jobs2"]["files_per_s"] / result["jobs1"]["files_per_s"]
    result["steady_speedup"] = result["jobs2"]["steady_files_per_s"] / result["jobs1"]["steady_files_per_s"]
    # Amdahl: the start-up before the first result does not shrink with --jobs; even a perfect
    # 2x on the rest would give this whole-process speedup.
    one = result["jobs1"]
    result["perfect_scaling_bound"] = one["wall_s"] / (one["first_result_s"] + (one["wall_s"] - one["first_result_s"]) / 2)
    # No-change re-run on a finished output folder.
    again = [run_batch(src, work / f"{label}-j2-0", 2, env) for _ in range(repeats)]
    if any(r["tasks"] for r in again):
        raise RuntimeError("a no-change re-run did mesh work")
    result["no_change"] = {"wall_s": _median(again, "wall_s"), "runs_wall_s": [round(r["wall_s"], 3) for r in again]}
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=1000, help="good assets in the tree (plus 20 broken)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--without-fsync", action="store_true", help="also measure with os.fsync stubbed out")
    parser.add_argument(
        "--detail", type=int, default=1, help="mesh resolution factor (detail² as many triangles; 1 = the acceptance tree)"
    )
    parser.add_argument("--json", type=Path, help="write every number here")
    parser.add_argument("--keep", type=Path, help="build the tree and outputs here and keep them")
    args = parser.parse_args(argv)

    from batch_tree import make_tree

    work = args.keep or Path(tempfile.mkdtemp(prefix="tb-bench-batch-"))
    if args.keep and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    try:
        src = work / "src"
        info = make_tree(src, args.files - 12, fixture_copies=2, detail=args.detail)
        results = {
            "machine": machine(),
            "files": len(info["good"]),
            "broken": len(info["bad"]),
            "detail": args.detail,
            "loadavg_before": _loadavg(),
        }
        print(f"tree: {len(info['good'])} good + {len(info['bad'])} broken files", file=sys.stderr)
        bytecode = work / "bytecode"
        results["local"] = series(src, work, "local", args.repeats, _environment(None, bytecode))
        if args.without_fsync:
            stub = work / "without-fsync"
            stub.mkdir()
            (stub / "sitecustomize.py").write_text("import os\nos.fsync = lambda fd: None\n")
            results["without_fsync"] = series(src, work, "nofsync", args.repeats, _environment(stub, bytecode))
        results["loadavg_after"] = _loadavg()
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)

    print(
        f"\n{'':16}{'jobs 1':>12}{'jobs 2':>12}{'speedup':>10}{'no-change':>12}{'worker peak':>13}"
        f"{'first result':>14}{'steady j1':>12}{'steady j2':>12}{'speedup':>9}{'2x bound':>10}"
    )
    for label in ("local", "without_fsync"):
        if label not in results:
            continue
        r = results[label]
        print(
            f"{label:16}{r['jobs1']['files_per_s']:>9.1f} f/s{r['jobs2']['files_per_s']:>9.1f} f/s"
            f"{r['speedup']:>9.2f}×{r['no_change']['wall_s']:>10.2f} s{r['jobs2']['worker_peak_mb']:>10.1f} MB"
            f"{r['jobs1']['first_result_s']:>12.2f} s{r['jobs1']['steady_files_per_s']:>8.1f} f/s"
            f"{r['jobs2']['steady_files_per_s']:>8.1f} f/s{r['steady_speedup']:>8.2f}×"
            f"{r['perfect_scaling_bound']:>9.2f}×"
        )
    print(f"load average before {results['loadavg_before']}, after {results['loadavg_after']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
