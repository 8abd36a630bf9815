"""A fast reader for the plainest OBJ files: ``v x y z`` and ``f a b c`` lines and nothing else.

Scans and CAD exports that arrive without UVs are mostly this: positions and triangles. Reading
them through trimesh costs its import (0.5 s, most of it scipy, which nothing else in a bake of
an OBJ needs) and a parse of about 3 s per million triangles. This module reads exactly the
subset below and returns what trimesh's reader returns for it (the referenced vertices in file
order, faces renumbered to them); ``tests/test_ingest_load.py`` compares the two on every kind
of plain file and on the fixtures. Anything outside the subset returns None and goes through
trimesh as before, with every check and message of the general path.

The subset: ASCII text; lines that are empty, start with ``#`` (a comment line), ``v `` followed
by exactly three numbers, or ``f `` followed by exactly three positive integers; ``\\r`` only in
``\\r\\n``. Not in it (left to trimesh): vt/vn/o/g/s/usemtl/mtllib/l lines, slashes, polygons of
other sizes, negative or zero indices, indented lines, comments after data, line continuations
(a backslash anywhere), "usemtl" anywhere, comments that are not UTF-8, vertex colours or w, and
anything else trimesh's text handling would rewrite (``+e``/``-e``).
"""

from __future__ import annotations

import warnings

import numpy as np

# Every byte a plain file may hold outside its comment lines.
_DATA_BYTES = b"0123456789.eE+-vf \t\r\n"


def read_plain_obj(data: bytes):
    """(vertices (n, 3) float64, faces (m, 3) int64) of a plain OBJ, or None when ``data`` is
    not one (see the module note). Raises IndexError where a face index passes the last
    vertex, as trimesh's reader does."""
    if b"\\" in data or b"usemtl" in data:
        return None  # trimesh joins continued lines and splits chunks at "usemtl", even in comments
    if not data.isascii():
        try:
            data.decode("utf-8")  # trimesh decodes the whole file, comments too
        except UnicodeDecodeError:
            return None
    if b"#" in data:
        data = _without_comments(data)
        if data is None:
            return None
    if data.translate(None, _DATA_BYTES) or b"-e" in data or b"+e" in data:
        return None
    if b"\r" in data:
        if data.count(b"\r") != data.count(b"\r\n"):
            return None
        data = data.replace(b"\r\n", b"\n")
    text = np.frombuffer(data, dtype=np.uint8)
    if len(text) == 0:
        return None
    newline = np.flatnonzero(text == 10)
    starts = np.concatenate([[0], newline + 1])
    ends = np.concatenate([newline, [len(text)]])
    keep = starts < ends  # empty lines hold nothing
    starts, ends = starts[keep], ends[keep]
    first = text[starts]
    second = text[np.minimum(starts + 1, len(text) - 1)]
    is_v = (first == ord("v")) & (second == 32) & (starts + 1 < ends)
    is_f = (first == ord("f")) & (second == 32) & (starts + 1 < ends)
    if not (is_v | is_f).all() or not is_f.any() or not is_v.any():
        return None
    # 'v' and 'f' only as the first letter of their lines (never inside a number)
    if data.count(b"v") != int(is_v.sum()) or data.count(b"f") != int(is_f.sum()):
        return None
    # every line holds exactly four tokens, its letter and three values: as every line begins
    # with a token, that is four tokens for each line and every fourth one a line's start
    space = (text == 32) | (text == 9) | (text == 10)
    token_start = np.flatnonzero(~space & np.concatenate([[True], space[:-1]]))
    if len(token_start) != 4 * len(starts) or not np.array_equal(token_start[::4], starts):
        return None
    values = data.translate(bytes.maketrans(b"vf", b"  "))
    v_text = _lines_of(values, starts, ends, is_v)
    f_text = _lines_of(values, starts, ends, is_f)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy before 2.3 warns on a partial parse
            vertices = np.fromstring(v_text, dtype=np.float64, sep=" ")
            indices = np.fromstring(f_text, dtype=np.int64, sep=" ")
    except (ValueError, DeprecationWarning):
        return None
    v_count, f_count = int(is_v.sum()), int(is_f.sum())
    if len(vertices) != 3 * v_count or len(indices) != 3 * f_count or indices.min() < 1:
        return None
    vertices = vertices.reshape(-1, 3)
    faces = indices.reshape(-1, 3) - 1
    used = np.zeros(len(vertices), dtype=bool)
    used[faces] = True  # IndexError past the last vertex, as in trimesh
    renumber = np.zeros(len(vertices), dtype=np.int64)
    renumber[used] = np.arange(int(used.sum()), dtype=np.int64)
    return vertices[used], renumber[faces]


def _without_comments(data: bytes, most: int = 10_000):
    """``data`` with its comment lines emptied (their newline kept), or None if a ``#`` is not
    at the start of a line or there are more than ``most`` comments (left to trimesh)."""
    pieces, position = [], 0
    while True:
        at = data.find(b"#", position)
        if at < 0:
            break
        if (at > 0 and data[at - 1] != 10) or len(pieces) >= most:
            return None
        pieces.append(data[position:at])
        end = data.find(b"\n", at)
        position = len(data) if end < 0 else end
    pieces.append(data[position:])
    return b"".join(pieces)


def _lines_of(data: bytes, starts: np.ndarray, ends: np.ndarray, chosen: np.ndarray) -> bytes:
    """The chosen lines of ``data``, joined by spaces: one slice per run of chosen lines."""
    index = np.flatnonzero(chosen)
    breaks = np.flatnonzero(np.diff(index) != 1) + 1
    run_first = index[np.concatenate([[0], breaks])]
    run_last = index[np.concatenate([breaks - 1, [len(index) - 1]])]
    return b" ".join(data[int(a) : int(b)] for a, b in zip(starts[run_first], ends[run_last]))
