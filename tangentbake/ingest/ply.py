"""A strict PLY reader: ASCII and binary, every element checked against the bytes it takes.

trimesh's PLY reader was used before; it assumes every list of a binary element is as long as
the first one (so binary files that mix triangles and quads, or hold several triangle strips,
could not be read), does not notice an ASCII file that ends early (it returned the rows there
were), keeps one UV per vertex where the file gives them per face corner, and knows no
``tristrips`` element. This reader parses the header itself, checks each declared size against
the file before allocating for it, and reads every element with whole-array operations:

* Rows are located first. ASCII: one row per non-empty line, values as one float array. Binary:
  if every list in a row is as long as in the first row (a checked guess, almost always right)
  the rows are a strided view; otherwise they are walked once in Python, row by row.
* Then each property is gathered for all rows at once from a per-row cursor, lists included
  (a list's items are taken with a mask over the bytes, so memory stays linear in the file).

The result is what the mesh needs: positions, polygons as a flat index array and per-polygon
sizes (``face``'s ``vertex_indices``/``vertex_index`` and the triangles of ``tristrips``), normals
(``nx ny nz``), per-vertex UVs (``s t``, ``u v``, ``texture_u texture_v``, ...) or per-corner
UVs (a ``texcoord`` list on ``face``). Every failure is a :class:`PlyError` with a one-line
message; the caller adds the path.
"""

from __future__ import annotations

import struct

import numpy as np

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
    "int64": "i8",
    "uint64": "u8",
    "float16": "f2",
}
_UV_NAMES = (("s", "t"), ("u", "v"), ("texture_u", "texture_v"), ("texture_s", "texture_t"))
_INDEX_NAMES = ("vertex_indices", "vertex_index")
# A header longer than this is not a header.
MAX_HEADER = 1 << 20


class PlyError(Exception):
    """A PLY file that cannot be read; the message is one line, without the path."""


class _Property:
    __slots__ = ("name", "dtype", "count_dtype")

    def __init__(self, name, dtype, count_dtype=None):
        self.name, self.dtype, self.count_dtype = name, dtype, count_dtype


def _parse_header(data: bytes):
    if not data.startswith(b"ply"):
        raise PlyError("not a PLY file (it does not start with 'ply')")
    end = data.find(b"end_header", 0, MAX_HEADER)
    if end < 0:
        raise PlyError("the PLY header has no end_header line")
    body = data.find(b"\n", end)
    body = len(data) if body < 0 else body + 1
    fmt, elements = None, []
    for number, raw in enumerate(data[:end].splitlines()[1:], start=2):
        words = raw.split()
        if not words or words[0] in (b"comment", b"obj_info"):
            continue
        try:
            words = [w.decode("ascii") for w in words]
        except UnicodeDecodeError:
            raise PlyError(f"the PLY header has non-ASCII bytes on line {number}") from None
        if words[0] == "format":
            if len(words) < 2 or words[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise PlyError(f"unknown PLY format {' '.join(words[1:])!r}")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise PlyError(f"bad element line {' '.join(words)!r} in the PLY header")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                raise PlyError("the PLY header has a property before any element")
            if len(words) == 5 and words[1] == "list":
                for type_name in words[2:4]:
                    if type_name not in _TYPES:
                        raise PlyError(f"unknown PLY property type {type_name!r}")
                if _TYPES[words[2]][0] == "f":
                    raise PlyError(f"PLY list {words[4]!r} has a floating-point count type")
                elements[-1][2].append(_Property(words[4], _TYPES[words[3]], _TYPES[words[2]]))
            elif len(words) == 3:
                if words[1] not in _TYPES:
                    raise PlyError(f"unknown PLY property type {words[1]!r}")
                elements[-1][2].append(_Property(words[2], _TYPES[words[1]]))
            else:
                raise PlyError(f"bad property line {' '.join(words)!r} in the PLY header")
        else:
            raise PlyError(f"unknown line {' '.join(words)[:40]!r} in the PLY header")
    if fmt is None:
        raise PlyError("the PLY header has no format line")
    return fmt, elements, body


# --- rows: ASCII ------------------------------------------------------------------------------------


def _numbers(text: str) -> np.ndarray:
    """The whitespace-separated numbers of ``text``; a token that is not one raises on every numpy
    version (before 2.3 np.fromstring only warns and stops there)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*could not be read to its end", category=DeprecationWarning)
        return np.fromstring(text, sep=" ")


def _ascii_rows(data: bytes, body: int, elements):
    """(values float64, per element: (row token starts, row token ends)) from the text body."""
    text = np.frombuffer(data, dtype=np.uint8, offset=body)
    if text.size and (text.max() > 127 or (text == 0).any()):
        raise PlyError("the body of an ASCII PLY is not text")
    space = (text == 32) | (text == 9) | (text == 13) | (text == 10) | (text == 11) | (text == 12)
    starts = ~space & np.concatenate([[True], space[:-1]])
    token_line = np.cumsum(text == 10)[starts]  # line number of every token
    tokens = int(starts.sum())
    try:
        values = _numbers(data[body:].decode("ascii")) if tokens else np.zeros(0)
    except (ValueError, DeprecationWarning):
        raise PlyError("an ASCII PLY row holds something that is not a number") from None
    if len(values) != tokens:
        raise PlyError("cannot split the ASCII PLY body into numbers")
    # rows are the lines that hold tokens
    # token_line never decreases: a row starts where it changes
    first = np.flatnonzero(np.concatenate([[True], token_line[1:] != token_line[:-1]])) if tokens else np.zeros(0, np.int64)
    line_ids = first
    row_start = first
    row_end = np.concatenate([first[1:], [tokens]])
    declared = sum(count for _, count, _ in elements)
    if len(line_ids) != declared:
        raise PlyError(f"the ASCII PLY body has {len(line_ids)} rows but its header declares {declared}")
    out, at = [], 0
    for _, count, _ in elements:
        out.append((row_start[at : at + count], row_end[at : at + count]))
        at += count
    return values, out


# --- rows: binary -----------------------------------------------------------------------------------


def _binary_rows(data: bytes, body: int, elements, endian: str):
    """Per element: (the byte offset of every row, the length of each list property when every
    row has the same ones, else None)."""
    out, at = [], body
    for name, count, properties in elements:
        if count == 0:
            out.append((np.zeros(0, dtype=np.int64), None))
            continue
        scalar_size = sum(np.dtype(p.dtype).itemsize for p in properties if p.count_dtype is None)
        lists = [p for p in properties if p.count_dtype is not None]
        minimum = scalar_size + sum(np.dtype(p.count_dtype).itemsize for p in lists)
        if count * minimum > len(data) - at:
            raise PlyError(
                f"truncated binary PLY: element '{name}' needs at least {count * minimum} bytes, {len(data) - at} are left"
            )
        if not lists:
            out.append((at + scalar_size * np.arange(count, dtype=np.int64), []))
            at += scalar_size * count
            continue
        # Guess that every row is laid out like the first one, then check every row's counts.
        size, layout, cursor = 0, [], at
        for p in properties:
            item = np.dtype(p.dtype).itemsize
            if p.count_dtype is None:
                size += item
                cursor += item
                continue
            count_size = np.dtype(p.count_dtype).itemsize
            if cursor + count_size > len(data):
                raise PlyError(f"truncated binary PLY in element '{name}'")
            n = int(np.frombuffer(data, dtype=endian + p.count_dtype, count=1, offset=cursor)[0])
            layout.append((size, p.count_dtype, n))
            size += count_size + n * item
            cursor += count_size + n * item
        starts = at + size * np.arange(count, dtype=np.int64)
        uniform = size * count <= len(data) - at
        if uniform:
            buffer = np.frombuffer(data, dtype=np.uint8)
            for offset, count_dtype, n in layout:
                found = _read_at(buffer, starts + offset, endian + count_dtype)
                if not (found == n).all():
                    uniform = False
                    break
        if uniform:
            at += size * count
            out.append((starts, [n for _, _, n in layout]))
        else:
            starts, at = _walk_rows(data, at, name, count, properties, endian)
            out.append((starts, None))
    trailing = data[at:]
    if trailing.strip(b"\r\n"):
        raise PlyError(f"binary PLY has {len(trailing)} bytes after the elements its header declares")
    return out


_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "i8": "q", "u8": "Q"}


def _walk_rows(data: bytes, at: int, name: str, count: int, properties, endian: str) -> np.ndarray:
    """Row offsets of an element whose lists vary in length: one pass over its rows."""
    steps = []  # ("skip", bytes) or ("list", struct format, count size, item size)
    for p in properties:
        item = np.dtype(p.dtype).itemsize
        if p.count_dtype is None:
            if steps and steps[-1][0] == "skip":
                steps[-1] = ("skip", steps[-1][1] + item)
            else:
                steps.append(("skip", item))
        else:
            fmt = ("<" if endian == "<" else ">") + _STRUCT[p.count_dtype]
            steps.append(("list", fmt, np.dtype(p.count_dtype).itemsize, item))
    starts = np.zeros(count, dtype=np.int64)
    cursor, end = at, len(data)
    unpack = struct.unpack_from
    try:
        for row in range(count):
            starts[row] = cursor
            for step in steps:
                if step[0] == "skip":
                    cursor += step[1]
                else:
                    cursor += step[2] + unpack(step[1], data, cursor)[0] * step[3]
            if cursor > end:
                raise struct.error
    except struct.error:
        raise PlyError(f"truncated binary PLY in element '{name}'") from None
    return starts, cursor


def _read_at(buffer: np.ndarray, offsets: np.ndarray, dtype: str) -> np.ndarray:
    """One value of ``dtype`` at each byte offset."""
    size = np.dtype(dtype).itemsize
    return buffer[offsets[:, None] + np.arange(size)].reshape(-1).view(dtype)


def _take_ranges(buffer: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The bytes of every range [start, start + length), in order (ranges may not overlap)."""
    if not len(starts):
        return buffer[:0]
    delta = np.zeros(len(buffer) + 1, dtype=np.int8)
    np.add.at(delta, starts[lengths > 0], 1)
    np.add.at(delta, (starts + lengths)[lengths > 0], -1)
    return buffer[np.cumsum(delta[:-1], dtype=np.int8) > 0]


# --- properties for all rows ------------------------------------------------------------------------


def _columns_ascii(values, starts, ends, properties, name):
    """{property: values} for one element; lists as (flat, counts)."""
    cursor = starts.copy()
    columns = {}
    for p in properties:
        if p.count_dtype is None:
            if (cursor >= ends).any():
                raise PlyError(f"an ASCII PLY row of element '{name}' has too few values")
            columns[p.name] = values[cursor]
            cursor += 1
            continue
        if (cursor >= ends).any():
            raise PlyError(f"an ASCII PLY row of element '{name}' has too few values")
        counts = values[cursor]
        if not (np.isfinite(counts).all() and (counts >= 0).all() and (np.floor(counts) == counts).all()):
            raise PlyError(f"a list count of element '{name}' is not a non-negative integer")
        counts = counts.astype(np.int64)
        if (cursor + 1 + counts > ends).any():
            raise PlyError(f"an ASCII PLY row of element '{name}' is shorter than its list count says")
        flat_index = np.repeat(cursor + 1 - np.cumsum(counts) + counts, counts) + np.arange(int(counts.sum()))
        columns[p.name] = (values[flat_index], counts)
        cursor += 1 + counts
    if (cursor != ends).any():
        raise PlyError(f"an ASCII PLY row of element '{name}' has more values than its properties")
    return columns


def _columns_binary(buffer, starts, lengths, properties, endian):
    names = [p.name for p in properties]
    if len(starts) and lengths is not None and len(set(names)) == len(names):
        # rows all laid out alike: a structured view of the element's bytes
        fields, at = [], iter(lengths)
        for index, p in enumerate(properties):
            if p.count_dtype is None:
                fields.append((p.name, endian + p.dtype))
            else:
                fields.append((f" count {index}", endian + p.count_dtype))
                fields.append((p.name, endian + p.dtype, (next(at),)))
        table = np.frombuffer(buffer, dtype=np.dtype(fields), count=len(starts), offset=int(starts[0]))
        columns = {}
        for p in properties:
            column = table[p.name]
            if p.count_dtype is None:
                columns[p.name] = column
            else:
                columns[p.name] = (column.reshape(-1), np.full(len(starts), column.shape[1], dtype=np.int64))
        return columns
    cursor = starts.copy()
    columns = {}
    for p in properties:
        dtype = endian + p.dtype
        item = np.dtype(dtype).itemsize
        if p.count_dtype is None:
            columns[p.name] = _read_at(buffer, cursor, dtype)
            cursor += item
            continue
        counts = _read_at(buffer, cursor, endian + p.count_dtype).astype(np.int64)
        count_size = np.dtype(p.count_dtype).itemsize
        if (counts < 0).any():
            raise PlyError(f"a list count of property '{p.name}' is negative")
        flat = _take_ranges(buffer, cursor + count_size, counts * item).view(dtype)
        columns[p.name] = (flat, counts)
        cursor += count_size + counts * item
    return columns


# --- mesh -------------------------------------------------------------------------------------------


def _strip_triangles(flat: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(k, 3) triangles of triangle strips: each strip row, and each run between -1 restarts,
    is a strip of its own; triangle j of a run is (a, b, c) = run[j:j + 3] with b and a swapped
    on odd j, so all keep the first one's winding; triangles with a repeated corner (the
    degenerate joins strippers use) are left out."""
    # a -1 after every row makes rows runs of their own
    row_end = np.cumsum(counts)
    marked = np.insert(flat.astype(np.int64), row_end, -1)
    restart = marked < 0
    run_start = np.concatenate([[0], np.flatnonzero(restart) + 1])
    run_id = np.cumsum(np.concatenate([[0], restart[:-1]]))
    position = np.arange(len(marked)) - run_start[run_id]
    last = np.flatnonzero(~restart & (position >= 2))
    last = last[~restart[last - 1] & ~restart[last - 2]]
    j = position[last] - 2
    a, b, c = marked[last - 2], marked[last - 1], marked[last]
    odd = (j % 2) == 1
    triangles = np.column_stack([np.where(odd, b, a), np.where(odd, a, b), c])
    keep = (a != b) & (b != c) & (a != c)
    return triangles[keep]


def read_ply(data: bytes):
    """(vertices (n, 3), polygons flat int64, sizes int64, normals or None, uv or None,
    corner_uv or None) from the bytes of a PLY file."""
    fmt, elements, body = _parse_header(data)
    for name, count, properties in elements:
        if not properties and count:
            raise PlyError(f"PLY element '{name}' has no properties")
    if fmt == "ascii":
        values, rows = _ascii_rows(data, body, elements)
        columns = {
            name: _columns_ascii(values, starts, ends, properties, name)
            for (name, _, properties), (starts, ends) in zip(elements, rows)
        }
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        rows = _binary_rows(data, body, elements, endian)
        buffer = np.frombuffer(data, dtype=np.uint8)
        columns = {
            name: _columns_binary(buffer, starts, lengths, properties, endian)
            for (name, _, properties), (starts, lengths) in zip(elements, rows)
        }

    vertex = columns.get("vertex", {})
    if not all(axis in vertex and not isinstance(vertex[axis], tuple) for axis in "xyz"):
        raise PlyError("the PLY file has no vertex element with x, y and z")
    vertices = np.column_stack([np.asarray(vertex[axis], dtype=np.float64) for axis in "xyz"])
    normals = None
    if all(axis in vertex and not isinstance(vertex[axis], tuple) for axis in ("nx", "ny", "nz")):
        normals = np.column_stack([np.asarray(vertex[axis], dtype=np.float64) for axis in ("nx", "ny", "nz")])
    uv = None
    for u, v in _UV_NAMES:
        if u in vertex and v in vertex and not isinstance(vertex[u], tuple) and not isinstance(vertex[v], tuple):
            uv = np.column_stack([np.asarray(vertex[u], dtype=np.float64), np.asarray(vertex[v], dtype=np.float64)])
            break

    flats, sizes, corner_uv = [], [], None
    face = columns.get("face", {})
    key = next((k for k in _INDEX_NAMES if isinstance(face.get(k), tuple)), None)
    if key is not None:
        flat, counts = face[key]
        flats.append(_integers(flat, "face"))
        sizes.append(counts)
        texcoord = face.get("texcoord")
        if isinstance(texcoord, tuple) and np.array_equal(texcoord[1], 2 * counts):
            corner_uv = np.asarray(texcoord[0], dtype=np.float64).reshape(-1, 2)
    strips = columns.get("tristrips", {})
    key = next((k for k in _INDEX_NAMES if isinstance(strips.get(k), tuple)), None)
    if key is not None:
        flat, counts = strips[key]
        triangles = _strip_triangles(_integers(flat, "tristrips"), counts)
        flats.append(triangles.reshape(-1))
        sizes.append(np.full(len(triangles), 3, dtype=np.int64))
        if corner_uv is not None:
            corner_uv = None if len(triangles) else corner_uv  # per-corner UVs only describe face's corners
    flat = np.concatenate(flats) if flats else np.zeros(0, dtype=np.int64)
    sizes = np.concatenate(sizes) if sizes else np.zeros(0, dtype=np.int64)
    return vertices, flat, sizes, normals, uv, corner_uv


def _integers(values: np.ndarray, name: str) -> np.ndarray:
    if values.dtype.kind == "f":
        if not (np.isfinite(values).all() and (np.floor(values) == values).all()):
            raise PlyError(f"a vertex index of element '{name}' is not an integer")
        if len(values) and np.abs(values).max() > 2**62:
            raise PlyError(f"a vertex index of element '{name}' is out of range")
    return values.astype(np.int64)
