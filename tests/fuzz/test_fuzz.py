"""A short seeded fuzz run (tests/fuzz/cases.py, judged by tests/fuzz/harness.py): every case ends
with exit 0, 1 or 2 — no traceback, internal error, signal or hang — with one-line errors naming
the file, nothing left behind after a failure, nothing read or written outside the asset and
output folders, and exit-0 outputs that pass the Khronos validator and keep the TANGENT contract.

The long run (10,000 cases) is `python tests/fuzz/run.py`; its counts are in docs/reliability.md.
"""

from __future__ import annotations

import pytest
from cases import FAMILIES, Bases, make_cases
from harness import run_cases

pytestmark = pytest.mark.slow  # about 40 s: `pytest -m "not slow"` leaves it out of a quick loop

CASES = 360  # 60 per family


def test_short_fuzz_run_finds_nothing(tmp_path):
    bases = Bases(tmp_path / "bases")
    cases = make_cases(bases, CASES, seed=1000)
    result = run_cases(cases, tmp_path / "cases", timeout=60.0)
    assert {family: result["counts"][family]["cases"] for family in FAMILIES} == {f: CASES // len(FAMILIES) for f in FAMILIES}
    failures = [
        f"{r['family']} seed {r['seed']}: {', '.join(r['failures'])}: {r['what']} | "
        f"{' '.join(map(str, r['args']))} | {(r['escaped'] or r['stderr']).strip()[-200:]}"
        for r in result["failures"]
    ]
    assert failures == []
    # the run exercised both sides: refusals and successful bakes that were validated
    assert sum(c["exit 2"] for c in result["counts"].values()) > 0
    assert sum(c["exit 0"] for c in result["counts"].values()) > 0
