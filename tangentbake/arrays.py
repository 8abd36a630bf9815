"""Small whole-array kernels shared by the stages (no I/O, no data model).

They exist because the generic numpy spellings are measurably slower on the (m, 3) arrays the
pipeline lives on (numpy 2.4, 1M rows): component-wise dot products beat einsum and
``np.sum(a * b, axis=1)`` by about 2x, a hand-written cross product beats ``np.cross`` by about
3x, and the corner-to-vertex scatter-add is one ``np.bincount`` per component (about as fast as
``np.add.at`` and smaller than one bincount over all components). Keeping each choice in one
place lets it be re-measured once.
"""

from __future__ import annotations

import numpy as np


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (..., 2) or (..., 3) arrays."""
    total = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    if a.shape[-1] == 3:
        total += a[..., 2] * b[..., 2]
    return total


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (..., 3) arrays."""
    out = np.zeros(np.broadcast_shapes(a.shape, b.shape), dtype=np.float64)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def apply(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """points @ matrix.T for (n, k) points and a small (j, k) matrix, summed term by term in
    index order. numpy's ``@`` goes to BLAS, whose kernels (and their use of fused multiply-adds)
    depend on the processor; this gives the same bits everywhere."""
    matrix = np.asarray(matrix, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    out = np.zeros(points.shape[:-1] + (matrix.shape[0],), dtype=np.float64)
    for row in range(matrix.shape[0]):
        total = points[..., 0] * matrix[row, 0]
        for column in range(1, matrix.shape[1]):
            total = total + points[..., column] * matrix[row, column]
        out[..., row] = total
    return out


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b for small matrices, in the fixed order of :func:`apply`."""
    return apply(a, np.asarray(b, dtype=np.float64).T).T


def det3(m: np.ndarray) -> float:
    """Determinant of a 3×3 matrix by cofactors of the first row."""
    m = np.asarray(m, dtype=np.float64)
    return float(
        m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    )


def inverse3(m: np.ndarray) -> np.ndarray:
    """Inverse of a non-singular 3×3 matrix: the adjugate over the determinant."""
    m = np.asarray(m, dtype=np.float64)
    adjugate = np.array(
        [
            [m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1], m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2], m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]],
            [m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2], m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0], m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]],
            [m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0], m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1], m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]],
        ]
    )
    return adjugate / det3(m)


def norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(dot(v, v))


def unit(v: np.ndarray) -> np.ndarray:
    """Rows of v scaled to unit length; zero rows stay zero."""
    length = norm(v)
    return v / np.where(length > 0.0, length, 1.0)[..., None]


def scatter_add(index: np.ndarray, values: np.ndarray, length: int) -> np.ndarray:
    """Sum rows of values (c, k) into (length, k) bins by index (c,)."""
    values = values.reshape(len(index), -1)
    out = np.zeros((length, values.shape[1]), dtype=np.float64)
    for column in range(values.shape[1]):
        out[:, column] = np.bincount(index, weights=values[:, column], minlength=length)
    return out


def finite_rows(values: np.ndarray) -> np.ndarray:
    """``np.isfinite(values).all(axis=1)`` for an (n, k) array: which rows are finite.

    The axis-1 reduce walks k = 2..4 booleans per row one at a time (0.05 s for 1M rows of 3);
    one check of the whole array settles the common all-finite case (0.003 s), and otherwise
    the columns are combined, the same booleans."""
    values = np.asarray(values).reshape(len(values), -1)
    finite = np.isfinite(values)
    if finite.all():
        return np.ones(len(values), dtype=bool)
    rows = finite[:, 0].copy()
    for column in range(1, values.shape[1]):
        rows &= finite[:, column]
    return rows


def column_bounds(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column minimum and maximum of a NaN-free (n, k) array (n > 0), as glTF's accessor
    ``min``/``max`` store them.

    ``values.min(axis=0)`` reduces a strided column one element at a time (0.16 s for 1M float32
    rows of 3 on this project's machine) and, where +0 and -0 tie, returns whichever its loop
    order keeps, which differs between numpy's SIMD levels. Here each column is reduced
    contiguously (0.01 s) and a zero bound is decided by value alone: the minimum is -0 when the
    column holds a -0, the maximum +0 when it holds a +0 (IEEE 754's total order), so the bytes
    of a bound never depend on the CPU."""
    columns = np.ascontiguousarray(np.asarray(values).reshape(len(values), -1).T)
    low, high = columns.min(axis=1), columns.max(axis=1)
    if columns.dtype.kind == "f":
        for k in np.flatnonzero(low == 0):
            low[k] = -0.0 if np.signbit(columns[k][columns[k] == 0]).any() else 0.0
        for k in np.flatnonzero(high == 0):
            high[k] = 0.0 if (~np.signbit(columns[k][columns[k] == 0])).any() else -0.0
    return low, high


def classes(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first, inverse) of equal integer keys, as np.unique(return_index, return_inverse) gives.

    ``first[c]`` is the smallest position holding class c's key (classes in ascending key order)
    and ``keys == keys[first][inverse]``. np.unique asks for a stable sort to find first
    positions; an unstable sort followed by a minimum over each run is 3-6x faster on millions
    of keys (0.12 s instead of 0.7 s for 3M int64).
    """
    keys = np.asarray(keys)
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.argsort(keys)
    ordered = keys[order]
    starts = np.ones(len(keys), dtype=bool)
    starts[1:] = ordered[1:] != ordered[:-1]
    run_start = np.flatnonzero(starts)
    first = np.minimum.reduceat(order, run_start)
    inverse = np.zeros(len(keys), dtype=np.int64)
    inverse[order] = np.cumsum(starts) - 1
    return first, inverse


def parallel_map(function, items, workers: int | None = None) -> list:
    """[function(item) for item in items], on threads where that helps.

    numpy releases the GIL inside large operations, so array kernels on independent blocks run
    on all cores. Where no thread can be started (a process under an address-space limit, for
    one: each thread reserves a stack) the remaining items run on the calling thread.
    """
    import os
    from concurrent.futures import ThreadPoolExecutor

    items = list(items)
    workers = min(workers or os.cpu_count() or 1, len(items))
    if workers <= 1:
        return [function(item) for item in items]
    pool = ThreadPoolExecutor(max_workers=workers)
    futures = []
    try:
        for item in items:
            futures.append(pool.submit(function, item))
    except RuntimeError:  # "can't start new thread"
        pass
    finally:
        pool.shutdown(wait=True)
    results = [future.result() for future in futures]
    results += [function(item) for item in items[len(futures) :]]
    return results


def on_threads(function, items, workers: int | None = None) -> list:
    """parallel_map without concurrent.futures (whose import, with logging's, is about 8 ms of a
    command's start-up): [function(item) for item in items] on ``workers`` threads, the calling
    thread one of them, taking the items in order as each finishes its last; the results in item
    order, and the first item's exception (in item order) raised once every item has run. Where
    no thread can be started, the calling thread runs them all. For kernels that release the GIL
    and write disjoint rows (tangents/native.py)."""
    import os
    import threading

    items = list(items)
    workers = min(workers or os.cpu_count() or 1, len(items))
    if workers <= 1:
        return [function(item) for item in items]
    results: list = [None] * len(items)
    errors: list = [None] * len(items)
    order = iter(range(len(items)))
    lock = threading.Lock()

    def work():
        while True:
            with lock:
                index = next(order, None)
            if index is None:
                return
            try:
                results[index] = function(items[index])
            except BaseException as error:  # raised on the calling thread, in item order
                errors[index] = error

    threads = []
    for _ in range(workers - 1):
        thread = threading.Thread(target=work, daemon=True)
        try:
            thread.start()
        except RuntimeError:  # "can't start new thread"
            break
        threads.append(thread)
    work()
    for thread in threads:
        thread.join()
    for error in errors:
        if error is not None:
            raise error
    return results
