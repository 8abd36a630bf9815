"""Batch no-change re-run: one whole `tangentbake batch` process over a baked tree of 1,000 small
files against peers that decide the same thing, all measured in the same run.

Run on demand (pytest does not collect it):

    python tests/bench/bench_batch_noop.py --json noop.json
    python tests/bench/bench_batch_noop.py --files 300 --repeats 15

The tree: ``--files`` generated OBJ/PLY/GLB meshes of 8-150 triangles in nested folders
(tests/batch_tree.make_tree, no fixtures and no broken files, so every name is one make accepts).
It is baked once, then re-run twice untimed: the first re-run reads the inputs that were younger
than the settling margin when the bake started and records their status (hashing.py), so the
timed runs are the steady state a build script sees: one stat per input and per output.

Commands, alternating in each repeat so that other load on the machine hits all of them alike:

- ``python -c pass``: the interpreter's start, the floor of any Python tool;
- ``stat floor``: the interpreter, a sorted walk of SRC and one stat per input and per output, in
  plain Python (what a no-change decision cannot do without);
- ``make -q``: GNU make over a Makefile with one rule per file (OUT/x.glb: SRC/x.obj);
- ``ninja -n``: ninja over a build.ninja with the same edges (dry run, which still stats every
  file and reads its log);
- ``batch``: ``python -m tangentbake batch SRC -o OUT`` with its JSONL records to /dev/null;
- ``batch --report``: ``-q --report FILE``, the records written to a file instead.

Every batch run must report ``tasks: 0`` and every file skipped, and the manifest must not be
rewritten by any timed run (its bytes, mtime and inode are compared), so a run that read or
redid anything can never be timed as a fast one. Reported: the median wall time of each command,
and the median over repeats of batch's ratio to each peer in the same repeat; also each command's
median CPU time (user + system, getrusage of the children), which other load on the machine
affects much less than the wall time. Bytecode is
compiled once into a private cache (as an installed package has it), whatever
PYTHONDONTWRITEBYTECODE says.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

STAT_FLOOR = r"""
import os, sys
src, out = sys.argv[1], sys.argv[2]
def walk(folder, prefix, found):
    for entry in sorted(os.scandir(folder), key=lambda e: e.name):
        if entry.name.startswith("."):
            continue
        if entry.is_dir(follow_symlinks=False):
            walk(entry.path, prefix + entry.name + "/", found)
        elif entry.is_file():
            found.append(prefix + entry.name)
    return found
newer = 0
for relative in walk(src, "", []):
    source = os.stat(os.path.join(src, relative))
    target = os.stat(os.path.join(out, os.path.splitext(relative)[0] + ".glb"))
    newer += target.st_mtime_ns >= source.st_mtime_ns
print(newer)
"""


def _environment(bytecode: Path) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = str(bytecode)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


CPU = []  # (user + system seconds) of each _timed command, in order


def _timed(command: list, env: dict, stdout=subprocess.DEVNULL, cwd=None) -> tuple[float, subprocess.CompletedProcess]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, env=env, stdout=stdout, stderr=subprocess.PIPE, cwd=cwd)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return wall, done


def _manifest_state(out: Path) -> tuple:
    path = out / ".tangentbake-manifest.json"
    stat = path.stat()
    return path.read_bytes(), stat.st_mtime_ns, stat.st_ino


def _check_batch(done: subprocess.CompletedProcess, summary: dict, files: int, manifest_before, out: Path) -> None:
    if done.returncode != 0:
        raise RuntimeError(f"batch exited {done.returncode}: {done.stderr.decode()[-500:]}")
    if summary["tasks"] != 0 or summary["skipped"] != files:
        raise RuntimeError(f"not a no-change run: {summary}")
    if _manifest_state(out) != manifest_before:
        raise RuntimeError("a timed run rewrote the manifest (it read or redid something)")


def _write_build_files(root: Path, src: Path, out: Path, relatives: list) -> None:
    rules = []
    edges = ["rule bake\n  command = false\n"]
    for relative in relatives:
        target = out / (os.path.splitext(relative)[0] + ".glb")
        rules.append(f"{target}: {src / relative}\n\tfalse\n")
        edges.append(f"build {target}: bake {src / relative}\n")
    (root / "Makefile").write_text(
        "all: " + " ".join(str(out / (os.path.splitext(r)[0] + ".glb")) for r in relatives) + "\n" + "".join(rules)
    )
    (root / "build.ninja").write_text("".join(edges))


def machine() -> dict:
    from tangentbake.bench.machine import facts

    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "tangentbake"], capture_output=True, text=True)
    return {**facts(), "commit": commit, "tangentbake_changed_since_commit": bool(dirty.stdout.strip())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=11)
    parser.add_argument("--json", type=Path, help="write every number here")
    parser.add_argument("--keep", type=Path, help="build the tree here and keep it")
    args = parser.parse_args(argv)

    from batch_tree import make_tree

    work = args.keep or Path(tempfile.mkdtemp(prefix="tb-bench-noop-"))
    if args.keep and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    python = sys.executable
    try:
        src, out, report = work / "src", work / "out", work / "report.jsonl"
        relatives = make_tree(src, args.files, fixture_copies=0, bad=False)["good"]
        env = _environment(work / "bytecode")
        batch = [python, "-m", "tangentbake", "batch", str(src), "-o", str(out)]
        seconds, done = _timed(batch + ["-q", "--jobs", "2"], env)
        if done.returncode != 0:
            raise RuntimeError(f"the first bake failed: {done.stderr.decode()[-500:]}")
        print(f"tree: {len(relatives)} files, baked in {seconds:.1f} s", file=sys.stderr)
        for _ in range(2):  # settle the statuses, compile the bytecode
            _timed(batch, env)
        _write_build_files(work, src, out, relatives)
        manifest_before = _manifest_state(out)
        commands = {
            "python -c pass": ([python, "-c", "pass"], None),
            "stat floor": ([python, "-c", STAT_FLOOR, str(src), str(out)], None),
            "make -q": (["make", "-q", "-f", str(work / "Makefile"), "all"], work),
            "ninja -n": (["ninja", "-n", "-f", str(work / "build.ninja")], work),
            "batch": (batch, None),
            "batch --report": (batch + ["-q", "--report", str(report)], None),
        }
        runs = {name: [] for name in commands}
        cpu = {name: [] for name in commands}
        loads = [os.getloadavg()[0]]
        for repeat in range(args.repeats):
            for name, (command, cwd) in commands.items():
                if name == "batch":
                    with tempfile.TemporaryFile() as stdout:
                        seconds, done = _timed(command, env, stdout=stdout, cwd=cwd)
                        stdout.seek(0)
                        summary = json.loads(stdout.read().splitlines()[-1])
                    _check_batch(done, summary, len(relatives), manifest_before, out)
                elif name == "batch --report":
                    seconds, done = _timed(command, env, cwd=cwd)
                    _check_batch(done, json.loads(report.read_text().splitlines()[-1]), len(relatives), manifest_before, out)
                else:
                    seconds, done = _timed(command, env, stdout=subprocess.PIPE, cwd=cwd)
                    if name == "make -q" and done.returncode != 0:
                        raise RuntimeError(f"make -q says something is out of date ({done.returncode})")
                    if name == "ninja -n" and done.returncode != 0:
                        raise RuntimeError(f"ninja failed: {done.stderr.decode()[-300:]}")
                    if name == "stat floor" and int(done.stdout) != len(relatives):
                        raise RuntimeError("the stat floor found an output older than its input")
                runs[name].append(seconds)
                cpu[name].append(CPU[-1])
            loads.append(os.getloadavg()[0])
        medians = {name: statistics.median(values) for name, values in runs.items()}
        cpu_medians = {name: statistics.median(values) for name, values in cpu.items()}
        ratios = {
            f"{b} / {peer}": statistics.median(x / y for x, y in zip(runs[b], runs[peer]))
            for b in ("batch", "batch --report")
            for peer in ("python -c pass", "stat floor", "make -q", "ninja -n")
        }
        results = {
            "machine": machine(),
            "files": len(relatives),
            "repeats": args.repeats,
            "load_average_1min": {"min": min(loads), "max": max(loads), "median": statistics.median(loads)},
            "median_s": medians,
            "median_cpu_s": cpu_medians,
            "runs_s": {name: [round(v, 4) for v in values] for name, values in runs.items()},
            "median_ratio": ratios,
        }
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)

    print(f"\n{len(relatives)} files, {args.repeats} repeats, load average {min(loads):.2f}-{max(loads):.2f}")
    print(f"  {'':16} {'wall':>8}    {'cpu':>8}")
    for name, value in medians.items():
        print(f"  {name:16} {value * 1000:8.1f} ms {cpu_medians[name] * 1000:8.1f} ms")
    for name, value in ratios.items():
        print(f"  {name:32} {value:6.2f}x")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
