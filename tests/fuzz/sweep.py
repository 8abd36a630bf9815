"""Every JSON path of the glTF bases with every wrong value: python tests/fuzz/sweep.py [--bases box,torus,cube,boxg]

Where the gltf-json family (tests/fuzz/cases.py) picks one path and one wrong value at random,
this goes through all of them: for each base asset (the Box With Spaces GLB and .gltf, the
generated torus GLB, the Cube .gltf) and each path of its JSON, each of WRONG_VALUES (but the
5,000-digit integer, refused by the reader) and the deletion of the property, one ``bake`` in
this process (GLB and .gltf outputs by turns). Every exit-0 output goes through the judge's
validator check (harness.check_gltf: only findings bake named as carried, at the same pointer,
are excused; the TANGENT contract). Exit codes other than 0, 1 and 2 are failures too. Prints
each failure and the counts; exit 1 if any. About 20 minutes for the four bases on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

from cases import WRONG_VALUES, Bases, _delete, _glb, _json_paths, _set, _split_glb  # noqa: E402
from harness import carried_on_stderr, check_gltf  # noqa: E402

DELETE = object()


def variants(tree: dict):
    """(description, mutated tree) for every path and every wrong value, and each deletion."""
    for path in (p for p in _json_paths(tree) if p):
        for value in [v for v in WRONG_VALUES if v != "__HUGE__"] + [DELETE]:
            mutated = json.loads(json.dumps(tree))
            if value is DELETE:
                _delete(mutated, path)
            else:
                _set(mutated, path, value)
            shown = "delete" if value is DELETE else f"= {value!r}"
            yield f"{'/'.join(map(str, path))} {shown}"[:100], mutated


def judged(pending: list, root: Path) -> list:
    """The records of ``pending`` outputs that fail the validator check; their folders removed."""
    check_gltf(pending, root)
    for item in pending:
        shutil.rmtree(Path(item["path"]).parent.parent, ignore_errors=True)
    return [item["record"] for item in pending if item["record"]["failures"]]


def main(argv=None) -> int:
    from click.testing import CliRunner

    from tangentbake.cli import main as cli

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bases", default="box,torus,cube,boxg")
    args = parser.parse_args(argv)
    failures, counts = [], {"variants": 0, "exit 0": 0}
    with tempfile.TemporaryDirectory(prefix="tangentbake-sweep-") as scratch:
        root = Path(scratch)
        bases = Bases(root / "bases")
        sources = {
            "box": ("model.glb", _split_glb(bases.box_glb), None),
            "torus": ("model.glb", _split_glb(bases.torus_glb), None),
            "cube": (
                bases.cube_gltf["main"],
                (json.loads(bases.cube_gltf["files"][bases.cube_gltf["main"]]), None),
                bases.cube_gltf,
            ),
            "boxg": (bases.box_gltf["main"], (json.loads(bases.box_gltf["files"][bases.box_gltf["main"]]), None), bases.box_gltf),
        }
        pending = []
        for name in args.bases.split(","):
            main_name, (tree, binary), asset = sources[name]
            for what, mutated in variants(tree):
                counts["variants"] += 1
                folder = root / f"v{counts['variants']:05d}"
                (folder / "out").mkdir(parents=True)
                if asset is None:
                    (folder / main_name).write_bytes(_glb(mutated, binary))
                else:
                    for file_name, data in asset["files"].items():
                        (folder / file_name).write_bytes(data)
                    (folder / main_name).write_text(json.dumps(mutated))
                output = folder / "out" / ("result.glb" if counts["variants"] % 2 else "result.gltf")
                result = CliRunner().invoke(cli, ["bake", str(folder / main_name), "-o", str(output), "-q"])
                record = {"failures": [], "what": f"{name} {what}"}
                if result.exit_code == 0:
                    counts["exit 0"] += 1
                    pending.append({"path": str(output), "carried": carried_on_stderr(result.stderr), "record": record})
                else:
                    if result.exit_code not in (1, 2):
                        record["failures"].append(f"exit {result.exit_code}: {result.output.strip()[-200:]}")
                    shutil.rmtree(folder)
                if record["failures"]:
                    failures.append(record)
                if len(pending) >= 100:
                    failures += judged(pending, root)
                    pending = []
        failures += judged(pending, root)
    for record in failures:
        print(
            f"FAIL {record['what']}: {', '.join(record['failures'])}"
            + "".join(f"\n     | {d}" for d in record.get("detail", [])[:6])
        )
    print(f"{counts['variants']:,} variants, {counts['exit 0']:,} exit 0, {len(failures):,} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
