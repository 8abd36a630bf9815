"""Run fuzz cases through a long-lived worker process and judge every outcome.

A case passes when the command ended with exit 0, 1 or 2 — never a traceback, an internal error,
a signal or a hang — and:

* exit 2 is one line on stderr, ``tangentbake: error: ...``, naming the input (or the option);
* after a failure (exit 2, or exit 1 of bake) nothing is left in the output folder (exit 1 of
  ``preview --verify`` and of ``batch`` is a result that comes with its outputs);
* with ``--json``, stdout is one JSON document;
* nothing outside the output folder was created or changed, and no output holds the bytes of the
  secret files planted beside the asset folder;
* an exit-0 bake output passes the Khronos validator with no error or warning that its input did
  not already have, and every TANGENT in it keeps the output contract (finite, unit, w = ±1).

Failure classes: traceback, internal, memory, signal, timeout, error-format, partial-output,
json-stdout, escape, invalid-output, contract.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from cases import SECRET, Case

ESCAPING = {
    "../secret.bin",
    "..%2Fsecret.bin",
    "%2e%2e/secret.bin",
    "..\\secret.bin",
    "sub/../../secret.bin",
    "./../secret.bin",
    "/etc/hostname",
    "file:///etc/hostname",
    "file:../secret.bin",
    "link/secret.bin",
    "deep/link/../../secret.bin",
}


class Worker:
    """tests/fuzz/worker.py in a child process; replaced when it dies or hangs."""

    def __init__(self, memory_limit: int):
        self.memory_limit = memory_limit
        self.process = None
        self.started = 0

    def _start(self):
        read_fd, write_fd = os.pipe()
        env = dict(os.environ, FUZZ_RESULT_FD=str(write_fd), FUZZ_MEMORY_LIMIT=str(self.memory_limit))
        root = Path(__file__).resolve().parents[2]
        env["PYTHONPATH"] = os.pathsep.join([str(root)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        self.process = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("worker.py"))],
            stdin=subprocess.PIPE,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            pass_fds=(write_fd,),
            env=env,
        )
        os.close(write_fd)
        self.results = os.fdopen(read_fd, "r")
        self.started += 1

    def run(self, cwd: Path, args: list, timeout: float) -> dict:
        if self.process is None or self.process.poll() is not None:
            self._start()
        self.process.stdin.write((json.dumps({"cwd": str(cwd), "args": args}) + "\n").encode())
        self.process.stdin.flush()
        ready, _, _ = select.select([self.results], [], [], timeout)
        line = self.results.readline() if ready else ""
        if line:
            return json.loads(line)
        if not ready:
            self.process.kill()
            self.process.wait()
            self.close()
            return {"exit": None, "stdout": "", "stderr": "", "escaped": None, "timeout": True}
        code = self.process.wait()
        self.close()
        return {"exit": None, "stdout": "", "stderr": "", "escaped": None, "signal": -code if code < 0 else code}

    def close(self):
        if self.process is not None:
            try:
                self.process.stdin.close()
            except OSError:
                pass
            if self.process.poll() is None:
                self.process.kill()
            self.process.wait()
            self.results.close()
        self.process = None


def _lay_out(case: Case, folder: Path) -> Path:
    work = folder / "work"
    (work / "out").mkdir(parents=True)
    for relative, data in case.files.items():
        path = work / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    for relative, target in case.links.items():
        path = work / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(target, path)
    # secrets beside the asset's folder and beside the case: no spelling may reach them
    (work / "secret.bin").write_bytes(SECRET)
    (folder / "secret.bin").write_bytes(SECRET)
    return work


def _snapshot(folder: Path, skip: Path) -> dict:
    seen = {}
    for root, dirs, files in os.walk(folder, followlinks=False):
        if Path(root) == skip or skip in Path(root).parents:
            continue
        for name in files:
            path = Path(root) / name
            if not path.is_symlink():
                seen[str(path.relative_to(folder))] = path.read_bytes()
    return seen


def _names_the_file(line: str, case: Case) -> bool:
    names = {Path(case.input).name, case.input} | {Path(p).name for p in case.files} | {"secret.bin"}
    if case.option:
        names.add(case.option)
    return any(name and name in line for name in names)


def judge(case: Case, work: Path, before: dict, result: dict) -> list[str]:
    failures = []
    if result.get("timeout"):
        return ["timeout"]
    if result.get("signal") is not None:
        return ["signal"]
    stderr, code = result["stderr"], result["exit"]
    if result["escaped"] or "Traceback (most recent call last)" in stderr:
        failures.append("memory" if "MemoryError" in (result["escaped"] or stderr) else "traceback")
    elif code == 3 or "internal error" in stderr:
        failures.append("memory" if "MemoryError" in stderr else "internal")
    elif code not in (0, 1, 2):
        failures.append("internal")
    if code == 2:
        lines = stderr.strip().splitlines()
        if len(lines) != 1 or not lines[0].startswith("tangentbake: error: ") or not _names_the_file(lines[0], case):
            failures.append("error-format")
    out = work / "out"
    # Exit 1 is a result, not a failure, for preview --verify (the images show where the
    # tangents are off) and batch (the good files are baked); for bake it leaves nothing.
    result_with_outputs = code == 1 and case.args[0] in ("preview", "batch")
    if code not in (0, None) and not result_with_outputs and out.exists() and any(out.iterdir()):
        failures.append("partial-output")
    if "--json" in case.args and code in (0, 1):
        try:
            json.loads(result["stdout"])
        except ValueError:
            failures.append("json-stdout")
    after = _snapshot(work.parent, out)
    if after != before:
        failures.append("escape")
    for root, _, files in os.walk(out):
        for name in files:
            if SECRET in (Path(root) / name).read_bytes():
                failures.append("escape")
    if code == 0 and case.meta.get("buffer_uri") in ESCAPING and case.args[0] in ("bake", "preview"):
        failures.append("escape")  # the geometry came from a buffer outside the asset's folder
    return sorted(set(failures))


def _tangent_contract(path: Path) -> bool:
    from tangentbake.gltf.document import read_accessor, read_document

    document = read_document(path)
    for mesh in document.list("meshes"):
        for primitive in mesh.get("primitives", []):
            index = primitive.get("attributes", {}).get("TANGENT")
            if index is None:
                continue
            t = read_accessor(document, index)
            if not np.isfinite(t).all():
                return False
            if not np.all(np.abs(np.sqrt((t[:, :3].astype(np.float64) ** 2).sum(axis=1)) - 1.0) < 1e-5):
                return False
            if not np.all(np.abs(t[:, 3]) == 1.0):
                return False
    return True


def check_outputs(pending: list, report: dict) -> None:
    """Validator and contract checks for exit-0 bake outputs, in one validator run."""
    if not pending:
        return
    from helpers import validate_gltf

    paths = []
    for item in pending:
        paths.append(item["output"])
        if item["input_is_gltf"]:
            paths.append(item["input"])
    reports = {r["path"]: r for r in validate_gltf(*paths)}

    def serious(path):
        r = reports.get(str(path))
        return {m["code"] for m in r["messages"] if m["severity"] in (0, 1)} if r else {"NOT_VALIDATED"}

    for item in pending:
        new = serious(item["output"]) - (serious(item["input"]) if item["input_is_gltf"] else set())
        if new:
            item["record"]["failures"].append("invalid-output")
            item["record"]["detail"] = sorted(new)[:5]
        try:
            if not _tangent_contract(Path(item["output"])):
                item["record"]["failures"].append("contract")
        except Exception as error:  # noqa: BLE001 - an unreadable output is a failure, not a crash
            item["record"]["failures"].append("invalid-output")
            item["record"]["detail"] = [f"unreadable: {error}"[:200]]


def run_cases(
    cases: list[Case], root: Path, timeout: float = 30.0, memory_limit: int = 6 << 30, keep: bool = False, progress=None
) -> dict:
    """Run every case; returns {"records": [...], "counts": {family: Counter}, "failures": [...]}."""
    worker = Worker(memory_limit)
    records, pending = [], []
    try:
        for k, case in enumerate(cases):
            folder = root / f"case{k:05d}"
            work = _lay_out(case, folder)
            before = _snapshot(folder, work / "out")
            result = worker.run(work, [str(a) for a in case.args], timeout)
            failures = judge(case, work, before, result)
            record = {
                "family": case.family,
                "seed": case.seed,
                "what": case.name,
                "args": case.args,
                "exit": result["exit"],
                "failures": failures,
                "stderr": result["stderr"][-400:],
                "escaped": result["escaped"],
            }
            records.append(record)
            output = work / case.output if case.output else None
            if result["exit"] == 0 and case.args[0] == "bake" and output is not None:
                if not output.exists():
                    failures.append("partial-output")
                else:
                    pending.append(
                        {
                            "output": str(output),
                            "input": str(work / case.input),
                            "record": record,
                            "input_is_gltf": case.input.lower().endswith((".gltf", ".glb")),
                        }
                    )
            if len(pending) >= 50:
                check_outputs(pending, {})
                pending = []
            if progress:
                progress(k + 1, len(cases))
        check_outputs(pending, {})
    finally:
        worker.close()
        if not keep:
            shutil.rmtree(root, ignore_errors=True)
    counts = defaultdict(Counter)
    for record in records:
        family = counts[record["family"]]
        family["cases"] += 1
        family[f"exit {record['exit']}"] += 1
        for failure in set(record["failures"]):
            family[failure] += 1
    return {"records": records, "counts": counts, "failures": [r for r in records if r["failures"]], "workers": worker.started}
