"""Dilation: fill texels beyond the UV islands' borders from the texels inside them.

Each pass, every texel not yet covered that has a covered neighbour (4: left, right, up, down;
8: the diagonals too; no wrap at the image border) takes the mean of its covered neighbours'
vectors, renormalized (a normal map's texel is a unit vector; where the mean is zero, the first
covered neighbour in the fixed order below), and counts as covered for the next pass. N passes
fill N texels beyond a border (a diamond with 4 neighbours, a square with 8). Only + − × ÷ and
sqrt, in a fixed neighbour order: deterministic, the same bits on every CPU.

Each pass works on the frontier only (the first found with a boolean dilation of the covered
mask, the next ones among the neighbours of the texels just filled), so after the first pass the
cost follows the islands' perimeter, not the image's area.
"""

from __future__ import annotations

import numpy as np

OFFSETS = {
    4: ((0, -1), (0, 1), (-1, 0), (1, 0)),
    8: ((0, -1), (0, 1), (-1, 0), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1)),
}


def dilate(vectors: np.ndarray, covered: np.ndarray, passes: int, neighbours: int = 8) -> np.ndarray:
    """Dilate in place. vectors : (3, h·w) float64; covered : (h, w) bool (updated).
    Returns (h, w) bool: the texels filled."""
    height, width = covered.shape
    offsets = OFFSETS[neighbours]
    filled = np.zeros_like(covered)
    flat_covered = covered.reshape(-1)
    flat_filled = filled.reshape(-1)
    index = np.flatnonzero(_grown(covered, offsets) & ~covered)
    for done in range(passes):
        if len(index) == 0:
            break
        row, column = index // width, index % width
        total = np.zeros((3, len(index)), dtype=np.float64)
        count = np.zeros(len(index), dtype=np.int64)
        first = np.full(len(index), -1, dtype=np.int64)
        near = []
        for dy, dx in offsets:
            r, c = row + dy, column + dx
            inside = (r >= 0) & (r < height) & (c >= 0) & (c < width)
            neighbour = np.where(inside, r * width + c, 0)
            use = inside & flat_covered[neighbour]
            for k in range(3):
                total[k] += np.where(use, vectors[k, neighbour], 0.0)
            count += use
            first = np.where((first < 0) & use, neighbour, first)
            near.append(neighbour[inside & ~use])
        mean = total / count
        length = np.sqrt(mean[0] * mean[0] + mean[1] * mean[1] + mean[2] * mean[2])
        zero = ~(length > 0.0)
        mean /= np.where(zero, 1.0, length)
        if zero.any():
            mean[:, zero] = vectors[:, first[zero]]
        vectors[:, index] = mean
        flat_covered[index] = True
        flat_filled[index] = True
        if done + 1 < passes:
            # The next frontier: the uncovered neighbours of what was just filled (every other
            # uncovered texel next to the covered ones was in this frontier and is now filled).
            # uncovered neighbours of what was just filled (in ascending order, as np.unique
            # gives them, from a mask: a tenth of its time)
            mark = np.zeros(len(flat_covered), dtype=bool)
            for part in near:
                mark[part] = True
            mark &= ~flat_covered
            index = np.flatnonzero(mark)
    return filled


def _grown(mask: np.ndarray, offsets) -> np.ndarray:
    """The mask with every texel that has a set neighbour at one of ``offsets`` set too (no wrap):
    a binary dilation by shifted ORs (scipy.ndimage's import alone cost a 2048² bake 0.4 s)."""
    grown = mask.copy()
    height, width = mask.shape
    for dy, dx in offsets:
        # grown[r, c] |= mask[r + dy, c + dx] where that neighbour is inside the image.
        rows = slice(max(0, -dy), height - max(0, dy))
        columns = slice(max(0, -dx), width - max(0, dx))
        source_rows = slice(max(0, dy), height - max(0, -dy))
        source_columns = slice(max(0, dx), width - max(0, -dx))
        grown[rows, columns] |= mask[source_rows, source_columns]
    return grown
