"""A short seeded fuzz run (tests/fuzz/cases.py, judged by tests/fuzz/harness.py): every case ends
with exit 0, 1 or 2 — no traceback, internal error, signal or hang — with one-line errors naming
the file, nothing left behind after a failure, no file read, listed or written outside the folders
the case allows (tests/fuzz/site/sitecustomize.py's audit), and every output of every command
checked: glTF files by the Khronos validator (only findings the command named as carried, at the
same pointer, excused) and the TANGENT contract, images through the project's reader.

The long run is `python tests/fuzz/run.py`; its counts are in docs/reliability.md. The tests
below the short run show that the judge fails what it must.
"""

from __future__ import annotations

import json
import struct
import subprocess
import zlib

import pytest
from cases import FAMILIES, SECRET, Bases, Case, make_cases
from harness import Outputs, Worker, _lay_out, check_gltf, check_image, collect_outputs, judge_access, run_cases

pytestmark = pytest.mark.slow  # about a minute: `pytest -m "not slow"` leaves it out of a quick loop

CASES = 360  # 40 per family


def test_short_fuzz_run_finds_nothing(tmp_path):
    bases = Bases(tmp_path / "bases")
    cases = make_cases(bases, CASES, seed=1000)
    result = run_cases(cases, tmp_path / "cases", timeout=60.0)
    assert {family: result["counts"][family]["cases"] for family in FAMILIES} == {f: CASES // len(FAMILIES) for f in FAMILIES}
    failures = [
        f"{r['family']} seed {r['seed']}: {', '.join(r['failures'])}: {r['what']} | "
        f"{' '.join(map(str, r['args']))} | {(r['escaped'] or r['stderr']).strip()[-200:]} | {r.get('detail')}"
        for r in result["failures"]
    ]
    assert failures == []
    # the run exercised both sides: refusals and successful commands whose outputs were checked
    assert sum(c["exit 2"] for c in result["counts"].values()) > 0
    for family in ("payload", "convert", "bake-map", "batch"):
        assert result["counts"][family]["exit 0"] > 0, family


def _run_one(tmp_path, case: Case):
    worker = Worker(6 << 30, tmp_path / "env")
    try:
        work = _lay_out(case, tmp_path / "case")
        result = worker.run(work, case.args, 60.0)
        return work, result, judge_access(case, work, worker.take_audit(), worker)
    finally:
        worker.close()


def test_the_audit_sees_a_read_of_a_file_outside_the_case(tmp_path):
    # validate opens what it is given, here a link to the secret beside the case folder: the audit
    # names the read by the file's real path
    case = Case("options", 0, "reads the secret", links={"n.png": "../secret.bin"}, args=["validate", "n.png", "--json"])
    _, result, bad = _run_one(tmp_path, case)
    assert result["exit"] == 2
    assert bad == [f"read {(tmp_path / 'case' / 'secret.bin').resolve()}"]


def test_the_audit_passes_a_bake_inside_its_folders(tmp_path):
    bases = Bases(tmp_path / "bases")
    case = Case("payload", 0, "as-is", files={"m.glb": bases.torus_glb}, args=["bake", "m.glb", "-o", "out/r.gltf", "-q"])
    work, result, bad = _run_one(tmp_path, case)
    assert (result["exit"], bad) == (0, [])
    assert sorted(p.name for p in (work / "out").iterdir()) == ["r.bin", "r.gltf"]


def test_access_rules(tmp_path):
    worker = Worker(6 << 30, tmp_path / "env")
    work = tmp_path / "case" / "work"
    (work / "out").mkdir(parents=True)
    case = Case("batch", 0, "", args=["batch", "src", "-o", "out/tree", "--scheduler", "tcp://127.0.0.1:8786"])
    allowed = [
        ["read", str(work / "src" / "a.obj")],
        ["write", str(work / "out" / "tree" / "a.glb")],
        ["write", str(worker.tmp / "tangentbake-image-x" / "image.png")],
        ["list", str(work / "src")],
        ["connect", "('127.0.0.1', 8786)"],
    ]
    assert judge_access(case, work, allowed, worker) == []
    refused = [
        ["write", str(work / "a.glb")],  # beside the inputs, not in the output folder
        ["read", "/etc/hostname"],
        ["list", str(tmp_path)],
        ["read", str(work / "secret.bin")],
        ["exec", "/bin/sh"],
        ["connect", "('10.0.0.1', 80)"],
    ]
    assert len(judge_access(case, work, refused, worker)) == len(refused)
    (worker.home / ".cache").mkdir()
    assert judge_access(case, work, [], worker) == ["left in the worker's home/.cache"]
    assert not any(worker.home.iterdir())  # removed, so the next case starts clean


def _png(width: int, height: int, channels: int) -> bytes:
    rows = b"".join(b"\0" + bytes([128, 128, 255, 255][:channels]) * width for _ in range(height))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, {3: 2, 4: 6}[channels], 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def test_image_checks(tmp_path):
    path = tmp_path / "p.png"
    path.write_bytes(_png(48, 32, 3))
    assert check_image(path, size=(48, 32), channels={3}, kinds={"uint8"}) is None
    assert check_image(path, size=(32, 48)) == "p.png: 48x32, not 32x48"
    assert check_image(path, channels={4}) == "p.png: 3 channels, not [4]"
    assert check_image(path, kinds={"uint16"}) == "p.png: stored as uint8, not ['uint16']"
    assert check_image(path, size=(48, 20), taller=True) is None
    path.write_bytes(_png(48, 32, 3)[:60])
    assert check_image(path).startswith("p.png: unreadable")


def test_an_uncarried_validator_finding_fails_and_a_carried_one_is_excused(tmp_path):
    bases = Bases(tmp_path / "bases")
    case = Case("payload", 0, "", files={"m.glb": bases.torus_glb}, args=["bake", "m.glb", "-o", "out/r.gltf", "-q"])
    case.output = "out/r.gltf"
    work, result, _ = _run_one(tmp_path, case)
    output = work / "out" / "r.gltf"
    tree = json.loads(output.read_text())
    tree["nodes"][0]["name"] = 5  # TYPE_MISMATCH at /nodes/0/name
    output.write_text(json.dumps(tree))
    records = []
    for stderr in ("", "tangentbake: carried error: out/r.gltf: TYPE_MISMATCH at /nodes/0/name: planted\n"):
        record = {"failures": []}
        outputs = collect_outputs(case, work, dict(result, stderr=stderr), record)
        assert isinstance(outputs, Outputs) and not outputs.problems
        check_gltf(outputs.gltf)
        records.append(record)
    assert records[0] == {"failures": ["invalid-output"], "detail": ["r.gltf: TYPE_MISMATCH at /nodes/0/name"]}
    assert records[1] == {"failures": []}


def test_a_stray_file_in_the_output_folder_fails(tmp_path):
    bases = Bases(tmp_path / "bases")
    case = Case("payload", 0, "", files={"m.glb": bases.torus_glb}, args=["bake", "m.glb", "-o", "out/r.glb", "-q"])
    case.output = "out/r.glb"
    work, result, _ = _run_one(tmp_path, case)
    (work / "out" / "left.tmp").write_bytes(SECRET[:4])
    outputs = collect_outputs(case, work, result, {"failures": []})
    assert dict(outputs.problems) == {"stray-output": ["out/left.tmp"]}


def test_an_output_that_stops_the_validator_is_judged_through_a_copy_that_does_not(tmp_path):
    # The validator's own bug (batch:909): a PNG reaching IDAT before any IHDR stops it. The judge
    # validates a copy whose image starts with an empty IHDR instead, so the validator reports
    # what it means to (IMAGE_DATA_INVALID at the image) and the rest of the file is judged.
    from harness import crashes_validator, without_validator_crash
    from helpers import validate_gltf

    bases = Bases(tmp_path / "bases")
    case = Case("payload", 0, "", files={"m.glb": bases.torus_glb}, args=["bake", "m.glb", "-o", "out/r.glb", "-q"])
    case.output = "out/r.glb"
    work, result, _ = _run_one(tmp_path, case)
    output = work / "out" / "r.glb"
    png = _png(4, 4, 3)
    broken = png[:12] + b"IH<R" + png[16:]
    assert crashes_validator(broken) and not crashes_validator(png)
    assert not crashes_validator(png[:8] + struct.pack(">I4s", 3, b"IHDR") + png[16:])  # reported, no crash
    data = output.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + length])
    binary = bytearray(data[20 + length + 8 :])
    binary += b"\0" * ((-len(binary)) % 4)
    tree.setdefault("bufferViews", []).append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(broken)})
    binary += broken + b"\0" * ((-len(broken)) % 4)
    tree["buffers"][0]["byteLength"] = len(binary)
    tree["images"] = [{"bufferView": len(tree["bufferViews"]) - 1, "mimeType": "image/png"}]
    text = json.dumps(tree).encode()
    text += b" " * ((-len(text)) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + bytes(binary)
    output.write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body)
    with pytest.raises(subprocess.CalledProcessError) as stopped:  # the validator stops on the file itself
        validate_gltf(output)
    assert "Future already completed" in stopped.value.stderr
    substitute = without_validator_crash(output, tmp_path / "scratch")
    assert substitute.stat().st_size == output.stat().st_size
    (report,) = validate_gltf(substitute)
    assert {(m["code"], m["pointer"]) for m in report["messages"] if m["severity"] in (0, 1)} == {
        ("IMAGE_DATA_INVALID", "/images/0")
    }
    records = []
    for stderr in ("", "tangentbake: carried error: out/r.glb: IMAGE_DATA_INVALID at /images/0: planted\n"):
        record = {"failures": []}
        outputs = collect_outputs(case, work, dict(result, stderr=stderr), record)
        check_gltf(outputs.gltf, tmp_path)
        records.append(record)
    assert records[0] == {
        "failures": ["invalid-output"],
        "detail": ["r.glb: IMAGE_DATA_INVALID at /images/0"],
        "validator_substituted": 1,
    }
    assert records[1] == {"failures": [], "validator_substituted": 1}
    # any other stop is a class of its own
    output.write_bytes(output.read_bytes().replace(b"IH<R", b"IHDR"))
    assert without_validator_crash(output, tmp_path / "scratch2") is None


# Every case docs/reliability.md names as found by the stricter judge, fixed since.
REPRODUCERS = [
    "gltf-json:700", "batch:70", "gltf-json:653", "gltf-json:1001", "gltf-json:163", "gltf-json:438", "gltf-json:446",
    "gltf-json:582", "gltf-json:1071", "gltf-json:1093", "gltf-json:947", "batch:122", "gltf-json:833", "batch:433",
    "payload:841", "batch:686", "batch:738", "gltf-json:14", "gltf-json:120", "batch:909", "batch:14", "batch:23",
    "batch:72", "batch:834", "batch:704",
]  # fmt: skip


def test_the_reproducing_cases_of_the_long_runs_pass(tmp_path):
    from cases import MAKERS

    bases = Bases(tmp_path / "bases")
    cases = [MAKERS[family](bases, int(seed)) for family, seed in (name.split(":") for name in REPRODUCERS)]
    result = run_cases(cases, tmp_path / "cases", timeout=60.0)
    assert [f"{r['family']}:{r['seed']} {r['failures']} {r.get('detail')}" for r in result["failures"]] == []
    assert sum(c["cases"] for c in result["counts"].values()) == len(REPRODUCERS)
