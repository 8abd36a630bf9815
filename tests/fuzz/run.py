"""The long fuzz run: python tests/fuzz/run.py [--cases 10000] [--seed 0] [--markdown docs/reliability.md]

Runs the seeded cases of tests/fuzz/cases.py through the harness (tests/fuzz/harness.py), prints
the counts per family and every failure (family, seed, what, the command's last stderr), and with
--markdown rewrites the counts table in that file between its marker comments. Exit 1 if any case
failed. About 0.1-0.5 s a case on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent), str(HERE.parents[1])]

from cases import FAMILIES, MAKERS, Bases, make_cases  # noqa: E402
from harness import run_cases  # noqa: E402

BEGIN = "<!-- begin: fuzz counts (python tests/fuzz/run.py --markdown docs/reliability.md) -->"
END = "<!-- end: fuzz counts -->"
CLASSES = [
    "traceback",
    "internal",
    "memory",
    "signal",
    "timeout",
    "error-format",
    "partial-output",
    "json-stdout",
    "escape",
    "invalid-output",
    "validator-crash",
    "invalid-image",
    "stray-output",
    "contract",
]


def table(result: dict, cases: int, seed: int, seconds: float) -> str:
    rows = ["| family | cases | exit 0 | exit 1 | exit 2 | " + " | ".join(CLASSES) + " |", "|---" * (5 + len(CLASSES)) + "|"]
    total = {}
    for family in FAMILIES:
        c = result["counts"].get(family, {})
        values = [c.get("cases", 0), c.get("exit 0", 0), c.get("exit 1", 0), c.get("exit 2", 0)] + [c.get(k, 0) for k in CLASSES]
        total = {i: total.get(i, 0) + v for i, v in enumerate(values)}
        rows.append(f"| {family} | " + " | ".join(f"{v:,}" for v in values) + " |")
    rows.append("| **all** | " + " | ".join(f"**{total[i]:,}**" for i in range(len(total))) + " |")
    substituted = sum(c.get("validator-substituted", 0) for c in result["counts"].values())
    return (
        "\n".join(rows)
        + f"\n\n{cases:,} cases, seed {seed}, {seconds:.0f} s, {result['workers']} worker process(es) started; "
        + f"{substituted:,} case(s) with an output judged through the validator's PNG crash (harness.without_validator_crash).\n"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=30.0)
    parser.add_argument("--families", help="comma-separated families (default: all)")
    parser.add_argument(
        "--case", action="append", metavar="FAMILY:SEED", help="run only this case (repeatable), e.g. gltf-json:163"
    )
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--keep", type=Path, help="run in this folder and keep every case")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="tangentbake-fuzz-") as scratch:
        root = args.keep or Path(scratch)
        bases = Bases(root / "bases")
        families = tuple(args.families.split(",")) if args.families else FAMILIES
        if args.case:
            cases = [MAKERS[family](bases, int(seed)) for family, seed in (c.rsplit(":", 1) for c in args.case)]
            args.cases = len(cases)
        else:
            cases = make_cases(bases, args.cases, args.seed, families)

        def progress(done, total):
            if done % 250 == 0 or done == total:
                print(f"{done}/{total} cases, {time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)

        result = run_cases(cases, root / "cases", timeout=args.timeout, keep=bool(args.keep), progress=progress)
    text = table(result, args.cases, args.seed, time.perf_counter() - started)
    print(text)
    for record in result["failures"]:
        print(
            f"FAIL {record['family']} seed {record['seed']}: {', '.join(record['failures'])}: {record['what']}\n"
            f"     {' '.join(map(str, record['args']))}\n     {(record['escaped'] or record['stderr']).strip()[-300:]}"
            + "".join(f"\n     | {line}" for line in record.get("detail", [])[:8])
        )
    if args.markdown:
        page = args.markdown.read_text()
        if BEGIN in page and END in page:
            head, rest = page.split(BEGIN, 1)
            page = head + BEGIN + "\n" + text + END + rest.split(END, 1)[1]
            args.markdown.write_text(page)
    return 1 if result["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
