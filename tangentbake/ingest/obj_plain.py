"""Fast readers for the plainest OBJ files: ``v x y z`` and ``f a b c`` lines and nothing else
(:func:`read_plain_obj`), and files of ``v``, ``vt``, ``vn`` and ``f`` lines with one polygon size
and one corner form (:func:`read_indexed_obj`, what exporters write for one object without
materials; ``tests/test_obj_indexed.py`` compares it with trimesh's reading).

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

The indexed reader's text pass, :func:`scan_indexed` (the line checks and every number), has a
compiled twin in ``tangentbake/_objparse.c`` with the same result bit for bit; it parses ranges of
lines on every core and hands any text outside its strict grammar to the numpy version.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from .. import kernels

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
    view = memoryview(data)  # slices of it are not copies: the join makes the one copy
    while True:
        at = data.find(b"#", position)
        if at < 0:
            break
        if (at > 0 and data[at - 1] != 10) or len(pieces) >= most:
            return None
        pieces.append(view[position:at])
        end = data.find(b"\n", at)
        position = len(data) if end < 0 else end
    pieces.append(view[position:])
    return b"".join(pieces)


def _lines_of(data: bytes, starts: np.ndarray, ends: np.ndarray, chosen: np.ndarray, between: bytes = b" ") -> bytes:
    """The chosen lines of ``data``, joined by ``between``: one slice per run of chosen lines."""
    index = np.flatnonzero(chosen)
    breaks = np.flatnonzero(np.diff(index) != 1) + 1
    run_first = index[np.concatenate([[0], breaks])]
    run_last = index[np.concatenate([breaks - 1, [len(index) - 1]])]
    return between.join(data[int(a) : int(b)] for a, b in zip(starts[run_first], ends[run_last]))


# Every byte an indexed file may hold outside its comment lines.
_INDEXED_BYTES = b"0123456789.eE+-vtnf/ \t\r\n"
# Every byte of its face lines.
_FACE_BYTES = b"0123456789-/f \t\n"


def read_indexed_obj(data: bytes):
    """(vertices (n, 3) float64, faces (m, k) int64, normals (n, 3) float64 or None, uv (n, 2)
    float64 or None) of an OBJ of v, vt, vn and f lines, as trimesh's reader returns them with
    ``maintain_order=False``; None when ``data`` is outside the subset below (trimesh reads it).

    The subset: what :func:`read_plain_obj` takes, plus ``vt u v`` and ``vn x y z`` lines, faces
    of any one size k >= 3 (trimesh keeps a file of one polygon size as (m, k) faces; the loader
    splits them) whose corners all have one form (``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn``), and
    negative indices. Each distinct (v, vt, vn) corner is one vertex, as trimesh splits them.
    Vertices come sorted by their ``v`` key (the index as written: trimesh keeps ``-1`` and the
    last index apart, except in faces of bare ``v`` corners), and corners of one key in the order
    of their first use; trimesh orders those with an unstable sort, which the loader's canonical
    order settles the same way for both. A negative index counts back from the last line of its
    kind before its face where a later v, vt or vn line follows a face with a minus (the loader
    rewrites such files for trimesh), from the file's last one otherwise. Left to trimesh, where
    its messages or quirks decide: an index of 0, out of range or before the first line; a face
    form naming vt or vn that the file lacks; vt lines that no face uses (a UV error there);
    polygons of mixed sizes; o/g/s/usemtl/mtllib/l lines.
    """
    scanned = scan_indexed(data)
    if scanned is None:
        return None
    positions, uv, normals, indices, k, counts, runs, bounds = scanned
    n_v, n_vt, n_vn, n_f = counts
    with_vt, with_vn = uv is not None, normals is not None
    kinds = [0] + ([1] if with_vt else []) + ([2] if with_vn else [])
    keys = _corner_keys(indices, counts, runs, bounds, kinds, k)
    del indices
    if keys is None:
        return None
    if len(kinds) == 1:
        # trimesh marks the used positions in a boolean mask: -1 and the last index are one
        used_key = keys[:, 0] % n_v
        used = np.zeros(n_v, dtype=bool)
        used[used_key] = True
        renumber = np.zeros(n_v, dtype=np.int64)
        renumber[used] = np.arange(int(used.sum()), dtype=np.int64)
        return positions[used], renumber[used_key].reshape(n_f, k), None, None
    distinct, faces = _split_vertices(keys, [(n_v, n_vt, n_vn)[kind] for kind in kinds])
    faces = faces.reshape(n_f, k)
    uv_out = uv[distinct[:, 1]] if with_vt else None
    normals_out = normals[distinct[:, len(kinds) - 1]] if with_vn else None
    return positions[distinct[:, 0]], faces, normals_out, uv_out


# The least bytes a thread's range of the compiled scan holds (below it one range, on one thread).
_RANGE_BYTES = 1 << 20
# The rows of room the compiled scan first gives each range for numbers left to Python's parser
# and for runs of faces (a range needing more gets all it can need).
_ROOM = 4096
# The corner forms obj_fill numbers 0 to 3: (with vt, with vn).
_FORMS = ((False, False), (True, False), (False, True), (True, True))


def _scan_indexed_compiled(data: bytes):
    """scan_indexed compiled (tangentbake/_objparse.c): obj_count counts the lines of each range
    of whole lines (one range per core for large files), obj_fill then parses every number of a
    range into the rows the counts before it give, both without the GIL, and obj_slow parses
    what obj_fill leaves to Python's own parser. Anything the compiled grammar does not take (see
    _objparse.c) gets the numpy version's verdict."""
    native = kernels.native()
    parts = max(1, min(os.cpu_count() or 1, len(data) // _RANGE_BYTES))
    cuts = [0]
    for part in range(1, parts):
        cut = data.find(b"\n", len(data) * part // parts, len(data)) + 1
        if cut > cuts[-1]:
            cuts.append(cut)
    if cuts[-1] < len(data) or len(cuts) == 1:
        cuts.append(len(data))
    ranges = list(zip(cuts[:-1], cuts[1:]))
    counted = np.zeros((len(ranges), 7), dtype=np.int64)
    if not all(_each(lambda i: native.obj_count(data, *ranges[i], counted[i]), len(ranges))):
        return scan_indexed.numpy(data)
    forms = {(k, form) for k, form in counted[:, 5:].tolist() if k >= 0}
    n_v, n_vt, n_vn, n_f = (int(count) for count in counted[:, :4].sum(axis=0))
    if len(forms) != 1 or int(counted[:, 4].sum()) > 10_000 or not n_v:
        return scan_indexed.numpy(data)
    ((k, form),) = forms
    with_vt, with_vn = _FORMS[form]
    if (with_vt and not n_vt) or (with_vn and not n_vn) or (n_vt and not with_vt):
        return scan_indexed.numpy(data)
    fields = 1 + with_vt + with_vn
    floats = np.zeros(3 * n_v + 2 * n_vt + 3 * n_vn)
    indices = np.zeros((n_f * k, fields), dtype=np.int64)
    totals = np.array([n_v, n_vt, n_vn, n_f], dtype=np.int64)
    before = np.cumsum(counted[:, :4], axis=0) - counted[:, :4]
    # room for the numbers left to obj_slow and the runs of faces: a little first, all a range can
    # need if it asks for more
    slow = [np.zeros((min(_ROOM, 3 * v + 2 * vt + 3 * vn), 2), dtype=np.int64) for v, vt, vn in counted[:, :3].tolist()]
    runs = [np.zeros((min(_ROOM, f + 1), 4), dtype=np.int64) for f in counted[:, 3].tolist()]
    done = np.zeros((len(ranges), 13), dtype=np.int64)

    def fill(i):
        decided = native.obj_fill(data, *ranges[i], k, form, totals, before[i], floats, indices, slow[i], runs[i], done[i])
        if decided == 2:
            v, vt, vn, f = counted[i, :4].tolist()
            slow[i] = np.zeros((3 * v + 2 * vt + 3 * vn, 2), dtype=np.int64)
            runs[i] = np.zeros((f + 1, 4), dtype=np.int64)
            decided = native.obj_fill(data, *ranges[i], k, form, totals, before[i], floats, indices, slow[i], runs[i], done[i])
        return decided == 1

    if not all(_each(fill, len(ranges))) or not np.array_equal(done[:, :4], counted[:, :4]):
        return scan_indexed.numpy(data)
    for i in range(len(ranges)):
        if done[i, 4]:
            native.obj_slow(data, slow[i], int(done[i, 4]), floats)
    if done[:, 6].any():
        return None  # an index of 0 (the numpy version's verdict on these numbers)
    runs = np.concatenate([block[: int(count)] for block, count in zip(runs, done[:, 5].tolist())])
    # a run cut by a range's start continues the one before it (the same lines before both)
    new = np.concatenate([[True], (runs[1:, 1:] != runs[:-1, 1:]).any(axis=1)])
    runs = runs[new] if not new.all() else runs
    positions = floats[: 3 * n_v].reshape(-1, 3)
    uv = floats[3 * n_v : 3 * n_v + 2 * n_vt].reshape(-1, 2) if with_vt else None
    normals = floats[3 * n_v + 2 * n_vt :].reshape(-1, 3) if with_vn else None
    bounds = done[:, 7 : 7 + fields].min(axis=0), done[:, 10 : 10 + fields].max(axis=0)
    return positions, uv, normals, indices, k, (n_v, n_vt, n_vn, n_f), runs, bounds


def _each(function, count: int) -> list:
    """[function(i) for i in range(count)], on threads when there are several."""
    if count == 1:
        return [function(0)]
    from ..arrays import parallel_map

    return parallel_map(function, range(count))


@kernels.twin(_scan_indexed_compiled)
def scan_indexed(data: bytes):
    """The numbers of an OBJ of v, vt, vn and f lines, as read_indexed_obj reads them: None when
    ``data`` is outside its subset, else (positions (n_v, 3), uv (n_vt, 2) or None, normals
    (n_vn, 3) or None, indices (corners, fields) int64 as written, corners per face k, the counts
    (n_v, n_vt, n_vn, n_f), runs (r, 4) int64: each run of face lines with no v, vt or vn line
    between them, its first face and the v, vt and vn lines before it, bounds (each field's least
    and greatest index as written, two (fields,) int64)). uv and normals are None where the
    faces' form does not name them."""
    data = _indexed_text(data)
    if data is None:
        return None
    lines = _indexed_lines(data)
    if lines is None:
        return None
    parsed = _parse_indexed(data, lines)
    if parsed is None:
        return None
    return (*parsed, lines["counts"], _face_runs(lines), _column_bounds(parsed[3]))


def _indexed_text(data: bytes) -> bytes | None:
    """``data`` without its comments and with LF line ends, or None where trimesh must read it
    (continued lines, usemtl, text that is not UTF-8, bytes outside the subset, bare CRs)."""
    if b"\\" in data or b"usemtl" in data:
        return None
    if not data.isascii():
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            return None
    if b"#" in data:
        data = _without_comments(data)
        if data is None:
            return None
    if len(data) < 3:
        return None
    if data.translate(None, _INDEXED_BYTES) or b"-e" in data or b"+e" in data:
        return None
    if b"\r" in data:
        if data.count(b"\r") != data.count(b"\r\n"):
            return None
        data = data.replace(b"\r\n", b"\n")
    return data


def _indexed_lines(data: bytes) -> dict | None:
    """Where each non-empty line starts and ends and which of v, vt, vn, f it is, with the count of
    each; None unless every line is one of them, a letter never stands inside a number, and the
    first v, vt and vn lines hold 3, 2 and 3 numbers."""
    text = np.frombuffer(data, dtype=np.uint8)
    newline = np.flatnonzero(text == 10)
    starts = np.concatenate([[0], newline + 1])
    ends = np.concatenate([newline, [len(text)]])
    del newline
    keep = starts < ends
    starts, ends = starts[keep], ends[keep]
    last = len(text) - 1
    first = text[starts]
    second = text[np.minimum(starts + 1, last)]
    third = text[np.minimum(starts + 2, last)]
    has2, has3 = starts + 1 < ends, starts + 2 < ends
    letter_v = first == ord("v")
    is_v = letter_v & (second == 32) & has2
    is_vt = letter_v & (second == ord("t")) & (third == 32) & has3
    is_vn = letter_v & (second == ord("n")) & (third == 32) & has3
    is_f = (first == ord("f")) & (second == 32) & has2
    del first, second, third, letter_v, has2, has3
    n_v, n_vt, n_vn, n_f = (int(kind.sum()) for kind in (is_v, is_vt, is_vn, is_f))
    if n_v + n_vt + n_vn + n_f != len(starts) or not n_f or not n_v:
        return None
    # the letters only where they name their lines (never inside a number)
    if [data.count(letter) for letter in (b"v", b"t", b"n", b"f")] != [n_v + n_vt + n_vn, n_vt, n_vn, n_f]:
        return None
    # v and vn lines of three numbers, vt lines of two: trimesh takes the first line's count and
    # reads every line of the kind as one flat array of that many columns (so does this reader)
    for kind, width in ((is_v, 3), (is_vt, 2), (is_vn, 3)):
        if kind.any():
            line = int(np.argmax(kind))
            if len(data[starts[line] + 2 : ends[line]].split()) != width:
                return None
    return {"starts": starts, "ends": ends, "v": is_v, "vt": is_vt, "vn": is_vn, "f": is_f, "counts": (n_v, n_vt, n_vn, n_f)}


def _parse_indexed(data: bytes, lines: dict):
    """(positions (n_v, 3), uv (n_vt, 2) or None, normals (n_vn, 3) or None, indices (corners,
    fields), corners per face); None where the faces' form or the numbers are outside the subset."""
    starts, ends = lines["starts"], lines["ends"]
    n_v, n_vt, n_vn, n_f = lines["counts"]
    face_text = _lines_of(data, starts, ends, lines["f"], b"\n")  # with their letters: each face's first token
    shape = _corner_form(face_text, n_f)
    if shape is None:
        return None
    k, with_vt, with_vn = shape
    if (with_vt and not n_vt) or (with_vn and not n_vn) or (n_vt and not with_vt):
        return None  # trimesh's reading of these is a quirk or an error message: its own
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # numpy before 2.3 warns on a partial parse
            positions = np.fromstring(_numbers_of(data, starts, ends, lines["v"]), dtype=np.float64, sep=" ")
            uv = np.fromstring(_numbers_of(data, starts, ends, lines["vt"]), dtype=np.float64, sep=" ") if with_vt else None
            normals = np.fromstring(_numbers_of(data, starts, ends, lines["vn"]), dtype=np.float64, sep=" ") if with_vn else None
            indices = np.fromstring(face_text.translate(bytes.maketrans(b"f/", b"  ")), dtype=np.int64, sep=" ")
    except (ValueError, DeprecationWarning):
        return None
    del face_text
    fields = 1 + with_vt + with_vn
    if len(positions) != 3 * n_v or len(indices) != n_f * k * fields:
        return None
    if (with_vt and len(uv) != 2 * n_vt) or (with_vn and len(normals) != 3 * n_vn):
        return None
    indices = indices.reshape(n_f * k, fields)
    if not indices.all():
        return None  # an index of 0: refused with its line by the loader's trimesh path
    uv = None if uv is None else uv.reshape(-1, 2)
    normals = None if normals is None else normals.reshape(-1, 3)
    return positions.reshape(-1, 3), uv, normals, indices, k


def _corner_keys(indices: np.ndarray, counts: tuple, runs: np.ndarray, bounds: tuple, kinds: list, k: int):
    """Each corner's v, vt and vn keys (0-based as written; a minus counted back as trimesh
    counts it, see read_indexed_obj); None for a key out of range or before the first line.
    ``runs`` and ``bounds``: scan_indexed's runs of face lines and least and greatest indices."""
    totals = counts[:3]
    low, high = bounds
    if low.min() > 0:
        keys = indices - 1
        low, high = low - 1, high - 1
    else:
        negative = indices < 0
        faces = len(indices) // k
        first = int(np.argmax(negative.reshape(faces, -1).any(axis=1)))  # the first face with a minus
        run = int(np.searchsorted(runs[:, 0], first, side="right")) - 1
        if tuple(runs[run, 1:].tolist()) != tuple(totals):
            # a later element line: each minus counts back from its face's own position
            before = np.repeat(runs[:, 1:], np.diff(np.append(runs[:, 0], faces)), axis=0)
            per_corner = np.repeat(before, k, axis=0)[:, kinds]
            indices = np.where(negative, per_corner + 1 + indices, indices)
            if (indices < 1).any():
                return None  # before the first line of its kind: the loader names the line
            keys = indices - 1
        else:
            keys = np.where(indices > 0, indices - 1, indices)
        del negative
        low, high = _column_bounds(keys)
    del indices
    for column, kind in enumerate(kinds):
        if low[column] < -totals[kind] or high[column] >= totals[kind]:
            return None  # out of range: trimesh's IndexError (v) or its dropped attribute (vt, vn)
    return keys


def _split_vertices(keys: np.ndarray, counts: list):
    """(distinct (v, vt, vn) keys, each corner's vertex): one vertex per distinct key, sorted by
    the v key, then by first use. ``counts``: how many lines of each key's kind."""
    single = _one_corner_per_v(keys, counts[0])
    if single is not None:
        return single
    shifted = keys + np.array(counts, dtype=np.int64)
    spans = [2 * count for count in counts]
    if np.prod(np.array(spans, dtype=np.float64)) < 2.0**62:
        combined = shifted[:, 0]
        for column in range(1, len(counts)):
            combined = combined * spans[column] + shifted[:, column]
        _, first_use, inverse = np.unique(combined, return_index=True, return_inverse=True)
    else:
        _, first_use, inverse = np.unique(shifted, axis=0, return_index=True, return_inverse=True)
    del shifted
    inverse = inverse.reshape(-1)
    distinct = keys[first_use]
    order = np.lexsort((first_use, distinct[:, 0]))
    distinct = distinct[order]
    remap = np.zeros(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order), dtype=np.int64)
    return distinct, remap[inverse]


def _numbers_of(data: bytes, starts, ends, chosen) -> bytes:
    """The chosen v, vt or vn lines with their letters turned into spaces: the numbers alone."""
    return _lines_of(data, starts, ends, chosen).translate(_NO_LETTERS)


_NO_LETTERS = bytes.maketrans(b"vtn", b"   ")


def _one_corner_per_v(keys: np.ndarray, n_v: int):
    """(distinct keys in v order, each corner's vertex) where every v key comes with one vt and
    vn key wherever it is used (a mesh without seams: the common case, found without a sort);
    None otherwise."""
    shifted = keys[:, 0] + n_v  # v keys from -n_v to n_v - 1
    tables = []
    for column in range(1, keys.shape[1]):
        table = np.zeros(2 * n_v, dtype=np.int64)
        table[shifted] = keys[:, column]
        if not np.array_equal(table[shifted], keys[:, column]):
            return None
        tables.append(table)
    used = np.zeros(2 * n_v, dtype=bool)
    used[shifted] = True
    present = np.flatnonzero(used)
    distinct = np.column_stack([present - n_v] + [table[present] for table in tables])
    if len(present) == n_v and present[0] == n_v:
        return distinct, keys[:, 0].copy()  # every v used, by its positive index: its own number
    renumber = np.zeros(2 * n_v, dtype=np.int64)
    renumber[present] = np.arange(len(present), dtype=np.int64)
    return distinct, renumber[shifted]


def _corner_form(face_text: bytes, faces: int):
    """(k, with vt, with vn) when every one of the ``faces`` face lines (``face_text``, each line
    with its letter f) has k >= 3 corners and every corner one form (``v``, ``v/vt``, ``v//vn`` or
    ``v/vt/vn``) of digits and leading minus signs; None otherwise."""
    if face_text.translate(None, _FACE_BYTES):
        return None
    text = np.frombuffer(face_text, dtype=np.uint8)
    space = (text == 32) | (text == 9) | (text == 10)
    token_start = np.flatnonzero(~space & np.concatenate([[True], space[:-1]]))
    token_end = np.flatnonzero(~space & np.concatenate([space[1:], [True]]))  # the last byte of each token
    del space
    letter = text[token_start] == ord("f")
    lines = np.flatnonzero(letter)  # the first token of each face line
    if len(lines) != faces or lines[0] != 0:
        return None
    per_line = np.diff(np.concatenate([lines, [len(token_start)]]))
    k = int(per_line[0]) - 1
    if k < 3 or (per_line != k + 1).any():
        return None
    slash = text == ord("/")
    if slash[token_start].any() or slash[token_end].any():
        return None  # an empty first or last field
    minus = np.flatnonzero(text == ord("-"))
    if len(minus):
        before = text[minus - 1] if minus[0] > 0 else None
        after = text[np.minimum(minus + 1, len(text) - 1)]
        if before is None or not (((before == 32) | (before == 9) | (before == 10) | (before == 47)).all()):
            return None
        if not ((after >= ord("0")) & (after <= ord("9")) & (minus + 1 < len(text))).all():
            return None
    at = np.flatnonzero(slash)
    del slash
    # s slashes in every corner: the sorted slashes, s at a time, inside the sorted corner tokens
    corner_start, corner_end = token_start[~letter], token_end[~letter]
    corners = len(corner_start)
    if len(at) % corners:
        return None
    s = len(at) // corners
    if s > 2:
        return None
    if s == 0:
        return k, False, False
    at = at.reshape(corners, s)
    if not ((corner_start < at[:, 0]).all() and (at[:, -1] < corner_end).all()):
        return None
    if s == 1:
        return k, True, False
    gap = at[:, 1] - at[:, 0]
    d = int(gap[0] == 1)
    if not ((gap == 1) == d).all():
        return None
    return k, d == 0, True


def _column_bounds(values: np.ndarray) -> tuple:
    """Each column's least and greatest value, two (columns,) int64 arrays (column by column: a
    reduction along the rows of a narrow array is many times slower)."""
    columns = range(values.shape[1])
    low = np.array([values[:, column].min() for column in columns], dtype=np.int64)
    return low, np.array([values[:, column].max() for column in columns], dtype=np.int64)


def _face_runs(lines: dict) -> np.ndarray:
    """(runs, 4) int64: for each run of face lines (no v, vt or vn line between them), its first
    face and the v, vt and vn lines before it."""
    is_f = lines["f"]
    first = is_f & ~np.concatenate([[False], is_f[:-1]])
    before = [np.cumsum(kind, dtype=np.int64) - kind for kind in (is_f, lines["v"], lines["vt"], lines["vn"])]
    return np.column_stack([column[first] for column in before]).astype(np.int64, copy=False)
