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
json-stdout, escape, invalid-output, validator-crash, contract.
"""

from __future__ import annotations

import json
import os
import re
import select
import shutil
import struct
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


SITE = Path(__file__).resolve().with_name("site")  # the audit hook (sitecustomize.py)


class Worker:
    """tests/fuzz/worker.py in a child process; replaced when it dies or hangs.

    Its HOME and temporary folder are empty folders of the run (``env``), so anything a command
    leaves there is seen; its audit logs go to ``env/audit``."""

    def __init__(self, memory_limit: int, env_root: Path):
        self.memory_limit = memory_limit
        self.process = None
        self.started = 0
        self.home, self.tmp, self.audit = env_root / "home", env_root / "tmp", env_root / "audit"
        for folder in (self.home, self.tmp, self.audit):
            folder.mkdir(parents=True, exist_ok=True)

    def _start(self):
        read_fd, write_fd = os.pipe()
        env = dict(os.environ, FUZZ_RESULT_FD=str(write_fd), FUZZ_MEMORY_LIMIT=str(self.memory_limit))
        root = Path(__file__).resolve().parents[2]
        env["PYTHONPATH"] = os.pathsep.join([str(SITE), str(root)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        env.update(
            HOME=str(self.home),
            TMPDIR=str(self.tmp),
            FUZZ_AUDIT_DIR=str(self.audit),
            FUZZ_AUDIT_ROLE="worker",
            TANGENTBAKE_TRACEBACK="0",
        )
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

    def take_audit(self) -> list:
        """Every record the processes of the last case logged; the logs are emptied (truncated, not
        removed: the worker keeps appending to its own)."""
        records = []
        for log in sorted(self.audit.iterdir()):
            if log.stat().st_size == 0:
                continue
            for line in log.read_text(errors="replace").splitlines():
                try:
                    records.append(json.loads(line))
                except ValueError:
                    records.append(["unreadable", line[:200]])
            os.truncate(log, 0)
        return records

    def leftovers(self) -> list:
        """What is left in the worker's HOME and temporary folder (then removed)."""
        found = []
        for folder in (self.home, self.tmp):
            for entry in sorted(folder.iterdir()):
                found.append(f"{folder.name}/{entry.name}")
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    entry.unlink(missing_ok=True)
        return found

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
    names |= {str(a) for a in case.args if str(a).startswith("--")}  # a usage error names its option
    return any(name and name in line for name in names)


# ----------------------------------------------------------------------------- file access

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent


def _resolved(*paths) -> tuple:
    return tuple(sorted({os.path.realpath(str(p)) for p in paths}))


# Read: the package itself (its modules and the metadata importlib.metadata reads for entry
# points) and Python's own installation (the venv and the interpreter it was made from).
READ_ROOTS = _resolved(ROOT / "tangentbake", ROOT / "tangentbake.egg-info", sys.prefix, sys.base_prefix, sys.exec_prefix)
# Listed: sys.path entries themselves (the import system lists each folder it searches).
LIST_ONLY = _resolved(ROOT, HERE, SITE)
# Read and needed, each for a stated reason:
# * /proc/meminfo, /proc/<pid>/status and /sys/fs/cgroup/memory.*: the memory a decode or bake may
#   still have (tangentbake/io/images.py, memory_room), checked before anything big is allocated;
# * /proc/<pid>/stat, /proc/<pid>/cgroup, /proc/stat, /sys/fs/cgroup/cpu*: the CPUs a batch may use
#   (the Dask client's and psutil's probes, batch --scheduler);
# * /dev/null: the standard streams of child processes.
SYSTEM_READS = re.compile(r"^(/dev/null|/proc/meminfo|/proc/stat|/proc/\d+/(status|stat|statm|cgroup|limits)|/sys/fs/cgroup/.*)$")
PYTHON = set(_resolved(sys.executable)) | {sys.executable}


def _under(path: str, roots) -> bool:
    return any(path == root or path.startswith(root + os.sep) for root in roots)


def judge_access(case: Case, work: Path, records: list, worker: Worker) -> list[str]:
    """The records of the file audit that break the rule: reads only of the case's inputs (the
    case folder, never a secret), the package and Python's installation; writes only in the
    output folder and the private temporary folder (which must be empty again afterwards); no
    program but Python started; no connection but to an address the command line gives."""
    work_root = os.path.realpath(work)
    out = os.path.realpath(work / "out")
    private = _resolved(worker.tmp)
    bad = []
    for entry in records:
        op, path = (entry + [None, None])[:2] if isinstance(entry, list) else ("unreadable", repr(entry))
        path = str(path)
        if op == "unreadable":
            bad.append(f"unreadable audit record: {path}")
        elif os.path.basename(path) == "secret.bin":
            bad.append(f"{op} {path}")
        elif op == "read":
            if not (_under(path, (work_root,) + READ_ROOTS + private) or SYSTEM_READS.match(path)):
                bad.append(f"read {path}")
        elif op == "list":
            if not (_under(path, (work_root,) + READ_ROOTS + private) or path in LIST_ONLY):
                bad.append(f"list {path}")
        elif op == "write":
            if not (_under(path, (out,) + private) or path == "/dev/null"):
                bad.append(f"write {path}")
        elif op == "exec":
            if path not in PYTHON:
                bad.append(f"exec {path}")
        elif op == "connect":
            address = re.match(r"^\('([^']*)', (\d+)", path)
            if not address or not any(f"{address[1]}:{address[2]}" in str(a) for a in case.args):
                bad.append(f"connect {path}")
        else:
            bad.append(f"{op} {path}")
    bad += [f"left in the worker's {name}" for name in worker.leftovers()]
    return sorted(set(bad))


# ----------------------------------------------------------------------------- the judge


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


# ----------------------------------------------------------------------------- outputs

CARRIED_LINE = re.compile(r"^tangentbake: carried (error|warning): (.*): ([A-Z0-9_]+) at (\S*): ")
BATCH_BOOKKEEPING = {
    ".tangentbake-batch.lock",
    ".tangentbake-manifest.json",
    ".tangentbake-manifest.lock",
    ".tangentbake-manifest.journal",
}


# batch's error codes (docs/batch.md) that are the fuzzer's failures; the rest (input, validation,
# collision, options, output, missing-dependency) are results
BATCH_ERRORS = {"internal": "internal", "crash": "signal", "memory": "memory", "timeout": "timeout"}


def _option(args: list, name: str, default=None):
    args = [str(a) for a in args]
    return args[args.index(name) + 1] if name in args and args.index(name) + 1 < len(args) else default


def _size(text: str) -> tuple[int, int]:
    """(width, height) of a --size value: WxH or N."""
    width, _, height = text.lower().partition("x")
    return int(width), int(height or width)


def carried_on_stderr(stderr: str) -> set:
    """(code, pointer) of every carried finding a command named on stderr."""
    return {(m[3], m[4]) for m in map(CARRIED_LINE.match, stderr.splitlines()) if m}


def gltf_resources(path: Path) -> set:
    """The files beside a .gltf output that it names (buffers and images by relative URI)."""
    if path.suffix.lower() != ".gltf":
        return set()
    from urllib.parse import unquote

    tree = json.loads(path.read_bytes())
    found = set()
    for key in ("buffers", "images"):
        for item in tree.get(key, []):
            uri = item.get("uri")
            if isinstance(uri, str) and not uri.startswith("data:"):
                found.add(os.path.normpath(path.parent / unquote(uri)))
    return found


def check_image(path: Path, size=None, channels=None, kinds=None, taller: bool = False) -> str | None:
    """None when the image decodes with the project's reader and is what was asked for: its size
    ((width, height); ``taller``: that width and more rows, as preview's heat map with its colour
    scale under it), channel count, stored type; finite, and float values within [-1, 1]."""
    from tangentbake.errors import TangentbakeError
    from tangentbake.io.images import read_stored

    try:
        stored = read_stored(path, min_channels=1)
    except TangentbakeError as error:
        return f"{path.name}: unreadable: {error}"[:200]
    pixels = stored.levels[0]
    height, width, count = pixels.shape
    if size is not None and (width != size[0] or not (height == size[1] or (taller and height > size[1]))):
        return f"{path.name}: {width}x{height}, not {size[0]}x{size[1]}{' or taller' if taller else ''}"
    if channels is not None and count not in channels:
        return f"{path.name}: {count} channels, not {sorted(channels)}"
    if kinds is not None and stored.kind not in kinds:
        return f"{path.name}: stored as {stored.kind}, not {sorted(kinds)}"
    if pixels.dtype.kind == "f":
        if not np.isfinite(pixels).all():
            return f"{path.name}: non-finite values"
        if np.abs(pixels).max(initial=0.0) > 1.0 + 1e-6:
            return f"{path.name}: values beyond [-1, 1] (max |v| {np.abs(pixels).max():.6g})"
    return None


DEPTH_KINDS = {"8": {"uint8"}, "16": {"uint16"}, "float": {"half", "float"}}


class Outputs:
    """What one exit-0 (or result-bearing exit-1) case wrote, checked: images at once, glTF
    files collected (``gltf``: path, the (code, pointer) findings it may carry, its record) for
    one validator run over many cases."""

    def __init__(self, case: Case, work: Path, result: dict, record: dict):
        self.case, self.work, self.result, self.record = case, work, result, record
        self.gltf: list = []
        self.covered: set = set()  # every file of the output folder some check accounts for
        self.problems: dict = defaultdict(list)

    def fail(self, kind: str, detail: str) -> None:
        self.problems[kind].append(detail)

    def add_gltf(self, path: Path, carried: set) -> None:
        if not path.exists():
            self.fail("partial-output", f"{path.name} missing")
            return
        self.covered.add(os.path.normpath(path))
        try:
            resources = gltf_resources(path)
        except ValueError as error:
            self.fail("invalid-output", f"{path.name}: not JSON: {error}"[:200])
            return
        self.covered |= resources
        self.gltf.append({"path": str(path), "carried": carried, "record": self.record})

    def add_image(self, path: Path, **expected) -> None:
        if not path.exists():
            self.fail("partial-output", f"{path.name} missing")
            return
        self.covered.add(os.path.normpath(path))
        problem = check_image(path, **expected)
        if problem:
            self.fail("invalid-image", problem)

    def strays(self, folder: Path, allowed_names=frozenset()) -> None:
        for root, _, files in os.walk(folder):
            for name in files:
                path = os.path.normpath(Path(root) / name)
                if path not in self.covered and name not in allowed_names:
                    self.fail("stray-output", os.path.relpath(path, self.work))


def collect_outputs(case: Case, work: Path, result: dict, record: dict) -> Outputs:
    """Every output of a case's command, by command (docs/reliability.md, The fuzzer)."""
    outputs = Outputs(case, work, result, record)
    args, code, command = case.args, result["exit"], case.args[0]
    out = work / "out"
    if command == "bake" and code == 0:
        carried = carried_on_stderr(result["stderr"])
        outputs.add_gltf(work / case.output, carried)
        outputs.strays(out)
    elif command == "preview" and (code == 0 or (code == 1 and "--verify" in args)):
        target = work / _option(args, "-o")
        size = _size(_option(args, "--size", "512x512"))
        outputs.add_image(target, size=size, channels={3, 4}, kinds={"uint8"})
        if "--verify" in args:
            heat = target.with_name(f"{target.stem}-heat.png")
            outputs.add_image(heat, size=size, channels={3, 4}, kinds={"uint8"}, taller=True)
        outputs.strays(out)
    elif command == "convert" and code == 0:
        _convert_outputs(outputs, case, work)
        outputs.strays(out)
    elif command == "bake-map" and code == 0:
        target = work / _option(args, "-o")
        depth = _option(args, "--depth") or ("float" if target.suffix.lower() == ".exr" else "8")
        outputs.add_image(target, size=_size(_option(args, "--size", "2048")), channels={3}, kinds=DEPTH_KINDS[depth])
        mesh = _option(args, "--mesh-out")
        if mesh:
            outputs.add_gltf(work / mesh, carried_on_stderr(result["stderr"]))
        outputs.strays(out)
    elif command == "batch" and code in (0, 1):
        _batch_outputs(outputs, case, work, result)
    return outputs


def _convert_outputs(outputs: Outputs, case: Case, work: Path) -> None:
    from tangentbake.io.images import read_stored

    args = case.args
    source = read_stored(work / args[1], min_channels=1)
    height, width, count = source.levels[0].shape
    layout = _option(args, "--channels")
    # rgb keeps an RGBA input's alpha (docs/convert.md, --channels); the default is the input's layout
    if layout == "rg":
        channels = {2}
    elif layout == "rgb":
        channels = {4} if count == 4 else {3}
    else:
        channels = {count} if count in (2, 3, 4) else {2, 3}
    depth = _option(args, "--depth")
    target = work / _option(args, "-o")
    if depth:
        kinds = DEPTH_KINDS[depth]
    elif source.kind in ("half", "float") or target.suffix.lower() == ".exr":  # an .exr holds float only
        kinds = DEPTH_KINDS["float"]
    else:
        kinds = {source.kind}
    outputs.add_image(target, size=(width, height), channels=channels, kinds=kinds)


def _batch_outputs(outputs: Outputs, case: Case, work: Path, result: dict) -> None:
    args = case.args
    tree = work / _option(args, "-o")
    report = _option(args, "--report")
    text = (work / report).read_text() if report and (work / report).exists() else result["stdout"]
    if report:
        outputs.covered.add(os.path.normpath(work / report))
    records = []
    for line in text.splitlines():
        try:
            records.append(json.loads(line))
        except ValueError:
            outputs.fail("json-stdout", f"not a JSON record: {line[:80]}")
    if not records or records[-1].get("type") != "summary":
        outputs.fail("json-stdout", "no summary record last")
    size = _size(_option(args, "--size", "2048"))
    depth = _option(args, "--depth", "8")
    for record in records:
        if record.get("type") not in ("file", "pair"):
            continue
        if record.get("status") == "ok":
            carried = {(c.get("code"), c.get("pointer")) for c in record.get("carried") or ()}
            for name in record.get("files") or ():
                path = tree / name
                if name.lower().endswith((".glb", ".gltf")):
                    outputs.add_gltf(path, carried)
                elif record.get("type") == "pair" and name == record.get("map"):
                    outputs.add_image(path, size=size, channels={3}, kinds=DEPTH_KINDS[depth])
                else:
                    outputs.covered.add(os.path.normpath(path))  # a .bin or a copied texture: validated with its glTF
        elif record.get("status") == "failed":
            if record.get("output") and (tree / record["output"]).exists():
                outputs.fail("partial-output", f"{record['output']} of a failed file")
            # a file's bug is the case's failure too, though batch reports it as a failed file
            kind = BATCH_ERRORS.get((record.get("error") or {}).get("code"))
            asked = {"memory": "--max-memory", "timeout": "--timeout"}.get(kind)  # the limit the command line set
            if kind and not (asked and asked in args):
                outputs.fail(kind, f"{record['path']}: {(record.get('error') or {}).get('message', '')}"[:200])
    if tree.exists():
        outputs.strays(tree, BATCH_BOOKKEEPING)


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


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def crashes_validator(data: bytes) -> bool:
    """Whether image bytes hit the Khronos validator's own bug: a PNG whose chunks reach an IDAT
    before any IHDR makes its header decoder report "PNG header not found" and then complete
    a second time ("Bad state: Future already completed"), which stops the whole run."""
    if len(data) < 14 or not data.startswith(PNG_SIGNATURE):
        return False
    offset = 8
    while offset + 8 <= len(data):
        length, kind = struct.unpack_from(">I4s", data, offset)
        if kind == b"IHDR":
            return False  # (a wrong IHDR length is reported, not a crash)
        if kind == b"IDAT":
            return True
        offset += 12 + length
    return False


def _images_of(path: Path):
    """(index, where, bytes) of every image of a glTF output: where is ("view", absolute offset in
    the file or the .bin, path) , ("file", path) or ("data", None)."""
    import base64
    from urllib.parse import unquote

    data = path.read_bytes()
    if data[:4] == b"glTF":
        length = struct.unpack_from("<I", data, 12)[0]
        tree = json.loads(data[20 : 20 + length])
        binary_start, binary_file = 20 + length + 8, path
    else:
        tree = json.loads(data)
        buffer_uri = (tree.get("buffers") or [{}])[0].get("uri")
        binary_file = path.parent / unquote(buffer_uri) if buffer_uri else None
        binary_start = 0
    views = tree.get("bufferViews", [])
    for index, image in enumerate(tree.get("images", [])):
        if "bufferView" in image and binary_file is not None:
            view = views[image["bufferView"]]
            start = binary_start + view.get("byteOffset", 0)
            blob = binary_file.read_bytes()
            yield index, ("view", start, binary_file), blob[start : start + view["byteLength"]]
        elif isinstance(image.get("uri"), str) and image["uri"].startswith("data:"):
            yield index, ("data", None, None), base64.b64decode(image["uri"].partition(",")[2])
        elif isinstance(image.get("uri"), str):
            target = path.parent / unquote(image["uri"])
            if target.is_file():
                yield index, ("file", 0, target), target.read_bytes()


def without_validator_crash(path: Path, scratch: Path) -> Path | None:
    """A copy of glTF output ``path`` in which every image that crashes the validator
    (crashes_validator) has its first chunk header replaced by an IHDR of length 0: the same bytes
    otherwise, and an image the validator then reports as IMAGE_DATA_INVALID at the same pointer,
    the finding its decoder means to report for such a PNG (ISSUES.md: "Image data is invalid").
    None when no image crashes it (the crash is something else)."""
    images = [(index, where) for index, where, data in _images_of(path) if crashes_validator(data)]
    if not images:
        return None
    copy = scratch / path.parent.name
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(path.parent, copy, symlinks=True)
    target = copy / path.name
    header = struct.pack(">I4s", 0, b"IHDR")
    data_uris = {}
    for index, (kind, start, file) in images:
        if kind == "data":
            data_uris[index] = True
            continue
        patched = copy / os.path.relpath(file, path.parent)
        blob = bytearray(patched.read_bytes())
        blob[start + 8 : start + 16] = header
        patched.write_bytes(bytes(blob))
    if data_uris:
        import base64

        tree = json.loads(target.read_bytes())
        for index in data_uris:
            image = tree["images"][index]
            head, _, payload = image["uri"].partition(",")
            blob = bytearray(base64.b64decode(payload))
            blob[8:16] = header
            image["uri"] = head + "," + base64.b64encode(bytes(blob)).decode()
        target.write_text(json.dumps(tree))
    return target


def check_gltf(pending: list, scratch: Path | None = None) -> None:
    """One Khronos validator run over the pending glTF outputs: every error or warning must be a
    finding the command named as carried, at the same JSON pointer; and the TANGENT contract.

    A file that stops the validator is validated on its own; if an image of it hits the
    validator's known PNG bug (crashes_validator), a copy with that image's first chunk header
    made an empty IHDR is validated instead (without_validator_crash), and the item is marked
    ``substituted``; any other stop is the class ``validator-crash``."""
    if not pending:
        return
    import tempfile

    from helpers import validate_gltf

    paths = [item["path"] for item in pending]
    try:
        reports = {r["path"]: r for r in validate_gltf(*paths)}
    except subprocess.CalledProcessError:  # one file stopped the validator: each on its own, to name it
        reports, crashed = {}, {}
        with tempfile.TemporaryDirectory(dir=scratch) as folder:
            for number, path in enumerate(paths):
                try:
                    reports.update((r["path"], r) for r in validate_gltf(path))
                    continue
                except subprocess.CalledProcessError as error:
                    stopped = (error.stderr or "").strip().splitlines()[-1:] or ["no message"]
                substitute = without_validator_crash(Path(path), Path(folder) / str(number))
                if substitute is not None:
                    try:
                        (report,) = validate_gltf(substitute)
                        reports[path] = report
                        next(item for item in pending if item["path"] == path)["substituted"] = True
                        continue
                    except subprocess.CalledProcessError as error:
                        stopped = (error.stderr or "").strip().splitlines()[-1:] or ["no message"]
                crashed[path] = stopped
        for item in pending:
            if item["path"] in crashed:
                item["record"]["failures"].append("validator-crash")
                item["record"].setdefault("detail", []).append(
                    f"{Path(item['path']).name}: the validator stopped: {crashed[item['path']][0]}"[:200]
                )
    for item in pending:
        record = item["record"]
        if item.get("substituted"):
            record["validator_substituted"] = record.get("validator_substituted", 0) + 1
        report = reports.get(item["path"])
        found = {(m["code"], m.get("pointer") or "") for m in report["messages"] if m["severity"] in (0, 1)} if report else None
        if found is None:
            uncarried = set() if "validator-crash" in record["failures"] else {("NOT_VALIDATED", "")}
        else:
            uncarried = {f for f in found if f not in item["carried"]}
        if uncarried:
            record["failures"].append("invalid-output")
            record.setdefault("detail", []).extend(
                f"{Path(item['path']).name}: {c} at {p or '/'}" for c, p in sorted(uncarried)[:5]
            )
        try:
            if not _tangent_contract(Path(item["path"])):
                record["failures"].append("contract")
        except Exception as error:  # noqa: BLE001 - an unreadable output is a failure, not a crash
            record["failures"].append("invalid-output")
            record.setdefault("detail", []).append(f"unreadable: {error}"[:200])


def run_cases(
    cases: list[Case], root: Path, timeout: float = 30.0, memory_limit: int = 6 << 30, keep: bool = False, progress=None
) -> dict:
    """Run every case; returns {"records": [...], "counts": {family: Counter}, "failures": [...]}."""
    root.mkdir(parents=True, exist_ok=True)
    worker = Worker(memory_limit, root / "_env")
    records, pending, judged = [], [], []
    try:
        for k, case in enumerate(cases):
            folder = root / f"case{k:05d}"
            work = _lay_out(case, folder)
            before = _snapshot(folder, work / "out")
            worker.take_audit()  # what a batch's last worker logged after its case was judged
            result = worker.run(work, [str(a) for a in case.args], case.meta.get("timeout", timeout))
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
            access = judge_access(case, work, worker.take_audit(), worker)
            if access:
                failures.append("escape")
                record["detail"] = access[:5]
            records.append(record)
            outputs = collect_outputs(case, work, result, record)
            for kind, details in outputs.problems.items():
                failures.append(kind)
                record.setdefault("detail", []).extend(details[:5])
            pending += outputs.gltf
            judged.append(folder)
            if len(pending) >= 50 or k == len(cases) - 1:
                check_gltf(pending, root)
                pending = []
                for done in judged if not keep else ():
                    shutil.rmtree(done, ignore_errors=True)
                judged = []
            if progress:
                progress(k + 1, len(cases))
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
        if record.get("validator_substituted"):
            family["validator-substituted"] += 1
    return {"records": records, "counts": counts, "failures": [r for r in records if r["failures"]], "workers": worker.started}
