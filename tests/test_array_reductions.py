"""arrays' row and column reductions: column_bounds (glTF accessor bounds that match numpy's
values and decide a zero's sign by value alone, never by loop order, which numpy's SIMD levels
do not share) and finite_rows (which rows are finite)."""

from __future__ import annotations

import numpy as np
import pytest

from tangentbake.arrays import column_bounds, finite_rows


def _bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint32 if a.dtype == np.float32 else np.uint64)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_bounds_equal_numpys_values_on_every_column(dtype):
    rng = np.random.default_rng(7)
    for n, k in [(1, 1), (2, 3), (1000, 3), (4097, 4), (100_003, 2)]:
        values = (rng.standard_normal((n, k)) * 10).astype(dtype)
        low, high = column_bounds(values)
        assert low.dtype == values.dtype and high.dtype == values.dtype
        assert np.array_equal(_bits(low), _bits(np.array([values[:, c].min() for c in range(k)], dtype=dtype)))
        assert np.array_equal(_bits(high), _bits(np.array([values[:, c].max() for c in range(k)], dtype=dtype)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_a_zero_bound_takes_its_sign_from_the_values_not_their_order(dtype):
    rng = np.random.default_rng(11)
    for _ in range(200):
        n = int(rng.integers(1, 300))
        column = rng.choice(np.array([0.0, -0.0, 1.0, -1.0], dtype=dtype), size=n)
        zeros = column[column == 0]
        low, high = column_bounds(column[:, None])
        # the same column in any order gives the same bits
        shuffled = column_bounds(rng.permutation(column)[:, None])
        assert _bits(low) == _bits(shuffled[0]) and _bits(high) == _bits(shuffled[1])
        if column.min() == 0:  # total order: -0 below +0
            assert np.signbit(low[0]) == bool(np.signbit(zeros).any())
        else:
            assert low[0] == column.min()
        if column.max() == 0:
            assert np.signbit(high[0]) == bool(np.signbit(zeros).all())
        else:
            assert high[0] == column.max()


def test_integer_bounds_are_exact_and_keep_their_type():
    values = np.array([[3, 65535], [0, 7], [9, 1]], dtype=np.uint16)
    low, high = column_bounds(values)
    assert low.dtype == np.uint16 and low.tolist() == [0, 1] and high.tolist() == [9, 65535]


def test_a_one_dimensional_accessor_is_one_column():
    low, high = column_bounds(np.array([2.5, -1.0, 4.0], dtype=np.float32))
    assert low.tolist() == [-1.0] and high.tolist() == [4.0]


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_finite_rows_is_isfinite_all_along_the_row(k):
    rng = np.random.default_rng(k)
    values = rng.standard_normal((5000, k))
    assert finite_rows(values).all() and finite_rows(values).shape == (5000,)
    for bad in (np.nan, np.inf, -np.inf):
        broken = values.copy()
        where = rng.random(broken.shape) < 0.01
        broken[where] = bad
        expected = np.isfinite(broken).all(axis=1)
        assert not expected.all()
        assert np.array_equal(finite_rows(broken), expected)
    assert np.array_equal(finite_rows(values[:, 0].copy()), np.ones(5000, dtype=bool))  # one column as (n,)
