"""A strict OFF reader (text OFF and its COFF/NOFF/STOFF/... variants).

trimesh's OFF reader was used before: it took the rows there were when a file ended early,
trusted nothing but the first ``n`` of a face row (a row "999 0 1 2" became a triangle) and could
not triangulate faces of more than four corners. Here the header's counts must match the rows,
every face row must hold the corners its count says (and at most a colour after them), and the
whole body is parsed as one array of numbers with its rows found from the line breaks.
"""

from __future__ import annotations

import re

import numpy as np

from .ply import _numbers

_KEYWORD = re.compile(rb"^\s*(ST)?(C)?(N)?(4)?(n)?OFF(?=\s|$)")


class OffError(Exception):
    """An OFF file that cannot be read; one-line message without the path."""


def read_off(data: bytes):
    """(vertices (n, 3) float64, polygon corners flat int64, sizes int64) from an OFF file's bytes."""
    text = re.sub(rb"#[^\n]*", b"", data)
    keyword = _KEYWORD.match(text)
    if keyword is None:
        raise OffError("not an OFF file (it does not start with OFF)")
    if keyword.group(4) or keyword.group(5):
        raise OffError("4D and nD OFF files are not supported")
    rest = text[keyword.end() :]
    if rest.split(b"\n", 1)[0].strip().upper().startswith(b"BINARY"):
        raise OffError("binary OFF files are not supported")
    codes = np.frombuffer(rest, dtype=np.uint8)
    if codes.size and (codes.max() > 127 or (codes == 0).any()):
        raise OffError("the OFF file is not text")
    space = (codes == 32) | (codes == 9) | (codes == 13) | (codes == 10) | (codes == 11) | (codes == 12)
    starts = ~space & np.concatenate([[True], space[:-1]])
    token_line = np.cumsum(codes == 10)[starts]
    try:
        values = _numbers(rest.decode("ascii")) if starts.any() else np.zeros(0)
    except (ValueError, DeprecationWarning):
        raise OffError("an OFF row holds something that is not a number") from None
    if len(values) != int(starts.sum()):
        raise OffError("cannot split the OFF file into numbers")
    # token_line never decreases: a row starts where it changes
    row_start = (
        np.flatnonzero(np.concatenate([[True], token_line[1:] != token_line[:-1]]))
        if len(token_line)
        else np.zeros(0, dtype=np.int64)
    )
    row_end = np.concatenate([row_start[1:], [len(values)]])
    if len(row_start) == 0:
        raise OffError("the OFF file has no vertex and face counts")
    counts = values[row_start[0] : row_end[0]]
    if len(counts) < 2 or not (
        np.isfinite(counts[:2]).all() and (counts[:2] >= 0).all() and (np.floor(counts[:2]) == counts[:2]).all()
    ):
        raise OffError("the OFF counts line is not 'vertices faces [edges]'")
    n_vertices, n_faces = int(counts[0]), int(counts[1])
    rows = len(row_start) - 1
    if rows != n_vertices + n_faces:
        raise OffError(
            f"the OFF file has {rows} rows after its counts but they declare {n_vertices} vertices and {n_faces} faces"
        )
    vertex_start = row_start[1 : 1 + n_vertices]
    vertex_end = row_end[1 : 1 + n_vertices]
    if ((vertex_end - vertex_start) < 3).any():
        raise OffError("an OFF vertex row has fewer than 3 coordinates")
    vertices = values[vertex_start[:, None] + np.arange(3)]
    face_start = row_start[1 + n_vertices :]
    face_end = row_end[1 + n_vertices :]
    sizes = values[face_start]
    if not (np.isfinite(sizes).all() and (sizes >= 0).all() and (np.floor(sizes) == sizes).all()):
        raise OffError("an OFF face row does not start with its corner count")
    sizes = sizes.astype(np.int64)
    extra = face_end - face_start - 1 - sizes
    if (extra < 0).any():
        raise OffError("an OFF face row has fewer corners than its count says")
    if (extra > 4).any():
        raise OffError("an OFF face row has more values than its corner count and a colour")
    index = np.repeat(face_start + 1 - (np.cumsum(sizes) - sizes), sizes) + np.arange(int(sizes.sum()))
    corners = values[index]
    if not (np.floor(corners) == corners).all() or (len(corners) and np.abs(corners).max() > 2**62):
        raise OffError("an OFF vertex index is not an integer")
    return vertices, corners.astype(np.int64), sizes
