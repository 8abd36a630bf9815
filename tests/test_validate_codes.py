"""validate/normalmap.py's _CodeTable: the code histogram counted band by band reads back exactly
the keys any band counted, ascending, with their summed counts, whatever the table's size and
however the keys fall on its pages."""

from __future__ import annotations

import numpy as np
import pytest

from tangentbake.validate import normalmap as N


@pytest.mark.parametrize("limit", [1 << 24, 1 << 16, 1000, 1])
@pytest.mark.parametrize("memory", ["fresh", "used"])
def test_code_table_reads_back_every_counted_key(limit, memory):
    """memory "used": the table's memory held other values before (a heap block reused): a page is
    zeroed when a key first lands on it, so no value it held shows, neither as a count nor as a
    key, in the last page's padding either."""
    rng = np.random.default_rng(limit)
    table, expected = N._CodeTable(limit), np.zeros(limit, dtype=np.int64)
    if memory == "used":
        table.table.fill(-7)
    edges = [0, limit - 1] + [k for k in (511, 512, 513, 1023) if k < limit]
    for band in range(7):
        keys = np.unique(np.concatenate([rng.integers(0, limit, size=rng.integers(0, 300)), edges if band == 3 else []]))
        keys = keys.astype(np.int64)
        counts = rng.integers(1, 50, size=keys.size)
        table.add(keys, counts)
        expected[keys] += counts
    keys, counts = table.found()
    assert keys.dtype == counts.dtype == np.int64
    np.testing.assert_array_equal(keys, np.flatnonzero(expected))
    np.testing.assert_array_equal(counts, expected[np.flatnonzero(expected)])
    assert set(edges) <= set(keys.tolist())


def test_an_empty_code_table_finds_nothing():
    keys, counts = N._CodeTable(1 << 16).found()
    assert keys.size == counts.size == 0 and keys.dtype == np.int64
