"""Small golden images per debug view (regenerate with tests/tools/make_preview_goldens.py)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from helpers import ROOT

from tangentbake.preview.images import read_image

sys.path.insert(0, str(ROOT / "tests" / "tools"))
from make_preview_goldens import CASES, golden_path, render  # noqa: E402

# Tolerance: a pixel may differ by 2 8-bit steps (floating-point noise in the shading of a
# different numpy/BLAS build); at most 1% of pixels may differ more (a pixel centre sitting on a
# triangle edge can flip between the two triangles).
STEP_TOLERANCE = 2
OUTLIER_FRACTION = 0.01


@pytest.mark.parametrize("source, name, mode", CASES, ids=[f"{n}-{m}" for _, n, m in CASES])
def test_render_matches_golden(tmp_path, source, name, mode):
    out = tmp_path / "out.png"
    render(source, mode, out)
    got = np.round(read_image(out) * 255).astype(int)
    want = np.round(read_image(golden_path(name, mode)) * 255).astype(int)
    assert got.shape == want.shape
    difference = np.abs(got - want).max(axis=2)
    assert np.mean(difference > STEP_TOLERANCE) <= OUTLIER_FRACTION, (mode, int(difference.max()))
