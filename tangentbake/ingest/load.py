"""Read non-glTF mesh files into an :class:`~tangentbake.mesh.Asset`.

OBJ and STL go through trimesh's format parsers directly
(``trimesh.exchange.<format>.load_<format>``), which return the raw constructor arguments. That
is deliberate: a ``trimesh.Trimesh`` computes normals lazily, so after ``trimesh.load`` one
cannot tell file normals from invented ones, and its setters silently drop attributes of the
wrong shape. From the raw arguments we see exactly what the file supplied. An OBJ of nothing but
``v`` and triangle ``f`` lines (most scans), or of ``v``/``vt``/``vn`` and ``f`` lines of one polygon size and
corner form (most exports without objects or materials), is read by ``obj_plain.py`` instead, with the same
result and without importing trimesh (0.5 s) or its slower parse. PLY and OFF have
strict readers of their own (``ply.py``, ``off.py``: trimesh's took short files for whole ones
and could not read triangle strips, binary PLY mixing polygon sizes, or OFF n-gons). Other choices:

- OBJ: ``maintain_order=False``. trimesh's "maintain order" keeps one UV per position (the
  median ``vt`` index), which welds UV seams shut; the default splits every distinct
  (v, vt, vn) corner triple, which is what the file means. Materials are skipped, so textures
  are never decoded and Pillow is not needed. Objects and groups become separate primitives,
  in file order. Unreferenced ``v`` lines are dropped (trimesh does; nothing refers to them).
  Negative indices count back from the last vertex, as the format says; an index of 0 is
  refused with its line (trimesh would take it for the last vertex).
- STL stores a triangle soup; exact duplicate positions are welded so normals can be smoothed
  across triangles (there is nothing else to weld by). A binary STL must be exactly as long as
  its triangle count says.
- FBX and USD are not read here: ``ingest.load`` sends them to their scene readers (``fbx.py``,
  ``usd.py``, which keep normals, every UV set, stored tangents, materials and node
  transforms, and use this module's triangulation and reader child).
- Formats trimesh lacks (COLLADA, 3DS, VRML/X3D, CTM, PTX, ...) go through pymeshlab, in a
  child process (``_reader_child.py``) with a time limit: ``TANGENTBAKE_PYMESHLAB_TIMEOUT``
  seconds, default 60. MeshLab's importers are native code that a damaged file can crash or
  hang, and some print on standard output; the child's output is captured and dropped, and a
  crash or time-out is an :class:`InputError` for that file. pymeshlab is never imported into
  this process, so other formats pay nothing for it. MeshLab fills in vertex normals itself on
  load, so file normals cannot be told from computed ones: these primitives always report
  ``normals=None`` and get normals computed by tangentbake, the same way every time.
  Unreferenced vertices are dropped (a damaged count can reach past the data).
- UVs are converted to the glTF convention on the way in: (u, 1 − v). One UV at every vertex
  (MeshLab's COLLADA and 3DS readers give all (0, 0) or all (0.5, 0.5) where a file has no
  usable texture coordinates) is no UVs: the primitive is unwrapped, and its stats say why.
- Positions and UVs must be finite and within float32's range (glTF stores float32).
- Anything a parser throws is caught here and becomes a one-line :class:`InputError`; trimesh's
  logged tracebacks and numpy's warnings are kept off stderr.
"""

from __future__ import annotations

import contextlib
import os
import re
import warnings

import numpy as np

from ..arrays import dot as _dot
from ..arrays import finite_rows
from ..errors import InputError
from ..formats import (  # noqa: F401 (re-exported)
    FORMATS,
    IN_PROCESS_FORMATS,
    PYMESHLAB_FORMATS,
    SCENE_FORMATS,
)
from ..mesh import Asset, Primitive, PrimitiveStats

# The largest finite float32: positions and UVs are written as float32.
FLOAT32_MAX = float(np.finfo(np.float32).max)

# Bytes of a PLY/OFF file read to check the header's element counts before parsing.
_HEADER_BYTES = 65536


def load_mesh(path) -> Asset:
    """Load an OBJ, PLY, STL, OFF or pymeshlab-readable mesh file.

    Returns an Asset with one Primitive per mesh (OBJ object/group, pymeshlab layer), named
    ``"mesh <i>"`` or ``"mesh <i> '<name>'"``. ``Primitive.normals`` is None when the file has
    none; ``uvs`` is None when it has none, and otherwise in the glTF convention.
    """
    path = os.fspath(path)
    fmt, size = check_mesh_file(path)
    if fmt in SCENE_FORMATS:  # their readers build on this module: ingest.load dispatches them
        raise InputError(path, f".{fmt} files are read by tangentbake.ingest.load, not load_mesh")
    if fmt in IN_PROCESS_FORMATS:
        _check_header_counts(path, fmt, size)
        try:
            meshes = _read_trimesh(path, fmt)
        except InputError:
            raise
        except IndexError:
            raise InputError(path, "face indices out of range") from None
        except Exception as error:  # any parser failure on corrupt bytes: report, never a traceback
            raise InputError(path, _parse_problem(fmt, error)) from None
    else:
        meshes = _read_pymeshlab(path, fmt)

    several = len(meshes) > 1
    primitives = [_primitive(path, index, several, *mesh) for index, mesh in enumerate(meshes)]
    if not primitives:
        raise InputError(path, "no triangles")
    if fmt in PYMESHLAB_FORMATS:
        lost = meshlab_losses(path, fmt)
        primitives = [p.with_(stats=p.stats.with_(lost=(*p.stats.lost, *lost))) for p in primitives]
    return Asset(path=path, primitives=primitives, gltf=None, format=fmt)


def check_mesh_file(path: str) -> tuple[str, int]:
    """(format, size) of a mesh file that exists, is a file, is not empty and has a readable
    extension; an InputError otherwise."""
    extension = os.path.splitext(path)[1].lower()
    fmt = extension[1:]
    if not os.path.exists(path):
        raise InputError(path, "file not found")
    if os.path.isdir(path):
        raise InputError(path, "is a directory, not a mesh file")
    if fmt not in FORMATS:
        shown = extension if extension else "(no extension)"
        raise InputError(path, f"unsupported format '{shown}'")
    size = os.path.getsize(path)
    if size == 0:
        raise InputError(path, "file is empty")
    return fmt, size


def _parse_problem(fmt: str, error: Exception) -> str:
    """What a parser's exception means for the user's file, on one line."""
    text = str(error)
    if "outside the range" in text:  # trimesh's OFF reader checks indices itself
        return "face indices out of range"
    if isinstance(error, ImportError):  # trimesh's text decoder guessing an encoding
        return f"cannot parse {fmt.upper()}: the file is not text in any encoding trimesh reads"
    if fmt == "obj" and "could not be read to its end" in text:
        return "cannot parse OBJ: a v, vt, vn or f line holds something that is not a number"
    return f"cannot parse {fmt.upper()}: {_one_line(error)}"


def _one_line(error: Exception) -> str:
    text = str(error).strip().splitlines()
    text = text[0] if text else ""
    text = text[:160]
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def _check_header_counts(path: str, fmt: str, size: int) -> None:
    """Refuse PLY/OFF headers that claim more elements than the file could hold.

    Every vertex or face takes at least one byte, so a count above the file size is a lie (or
    an attack); catching it here avoids the parser allocating for it.
    """
    if fmt == "stl":
        _check_binary_stl(path, size)
        return
    if fmt not in ("ply", "off"):
        return
    with open(path, "rb") as handle:
        head = handle.read(_HEADER_BYTES)
    claims = []
    if fmt == "ply" and head.startswith(b"ply"):
        end = head.find(b"end_header")
        for line in head[: end if end >= 0 else len(head)].splitlines():
            parts = line.split()
            if len(parts) >= 3 and parts[0] == b"element":
                claims.append((parts[1].decode("ascii", "replace"), parts[2]))
    elif fmt == "off":
        lines = [line.split(b"#", 1)[0].strip() for line in head.splitlines()]
        lines = [line for line in lines if line]
        if lines and lines[0].endswith(b"OFF"):
            counts = lines[0][3:].split() or (lines[1].split() if len(lines) > 1 else [])
            claims = list(zip(("vertex", "face"), counts[:2]))
    for name, raw in claims:
        try:
            count = int(raw)
        except ValueError:
            raise InputError(path, f"header has a bad {name} count {raw.decode('ascii', 'replace')!r}") from None
        if count < 0 or count > size:
            raise InputError(path, f"header claims {count} {name} elements but the file has only {size} bytes")


def _check_binary_stl(path: str, size: int) -> None:
    """A binary STL is an 80-byte header, a uint32 triangle count and 50 bytes per triangle.

    A file of exactly that size is binary, whatever its header says (many begin with "solid");
    otherwise it must be ASCII text beginning with "solid". A binary file whose count does not
    match its size is refused with both numbers: reading fewer triangles than the file holds,
    or inventing the rest, would both be a silently wrong mesh.
    """
    with open(path, "rb") as handle:
        head = handle.read(512)
    count = int.from_bytes(head[80:84], "little") if size >= 84 else None
    if count is not None and size == 84 + 50 * count:
        return  # binary
    if head.lstrip().lower().startswith(b"solid") and b"\0" not in head:
        return  # ASCII STL
    if count is None:
        raise InputError(path, f"truncated binary STL ({size} bytes, shorter than its 84-byte header)")
    expected = 84 + 50 * count
    if size < expected:
        raise InputError(path, f"truncated binary STL (header says {count} triangles, {expected} bytes; file has {size})")
    raise InputError(path, f"binary STL header says {count} triangles ({expected} bytes) but the file has {size} bytes")


def _read_trimesh(path: str, fmt: str):
    """[(name or None, vertices, faces, normals or None, uv or None)] from trimesh's parsers (OBJ,
    STL) or ours (PLY, OFF)."""
    if fmt == "ply":
        return _read_ply(path)
    if fmt == "off":
        return _read_off(path)
    import io

    if fmt == "obj":
        plain = _read_plain_obj(path)
        if plain is not None:
            return plain
    from trimesh.exchange import obj, stl

    data = _obj_text(path) if fmt == "obj" else None
    with open(path, "rb") if data is None else io.BytesIO(data) as handle, _quiet_trimesh():
        if fmt == "obj":
            result = obj.load_obj(handle, skip_materials=True, maintain_order=False, split_objects=True, split_groups=True)
        else:
            result = stl.load_stl(handle)

    if fmt == "obj":
        if "geometry" not in result:
            return []  # vertices only (a point cloud)
        text_has_vt = _obj_declares_uvs(path)
        meshes = []
        # trimesh fills its dict by popping chunks off the end: reverse for file order.
        for name, kwargs in reversed(list(result["geometry"].items())):
            uv = _uv_of(kwargs)
            if uv is None and text_has_vt:
                raise InputError(path, "UV indices (vt) are out of range or missing on some faces")
            label = None if name in (path, os.path.basename(path), "geometry") else name
            meshes.append(
                _canonical_obj_order(label, kwargs.get("vertices"), kwargs.get("faces"), kwargs.get("vertex_normals"), uv)
            )
        return _resplit_obj_quads(path, meshes)

    if "vertices" not in result or "faces" not in result or result.get("faces") is None:
        return []
    vertices = np.asarray(result["vertices"], dtype=np.float64)
    faces = result["faces"]
    if fmt == "stl":
        # weld on the bits (np.unique on float rows may keep -0.0 or +0.0 of an equal pair,
        # depending on the sort numpy dispatches); the first use of each position is kept
        keys = np.ascontiguousarray(vertices).view(np.dtype((np.void, vertices.itemsize * 3))).ravel()
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        vertices = vertices[first]
        faces = inverse.reshape(-1, 3)
    return [(None, vertices, faces, result.get("vertex_normals"), _uv_of(result))]


def _read_plain_obj(path: str):
    """[(None, vertices, faces, normals, uv)] of an OBJ of only v and triangle f lines, or of v,
    vt, vn and f lines of one polygon size and corner form, as trimesh would give them
    (``obj_plain.py``); None for any other OBJ."""
    from .obj_plain import read_indexed_obj, read_plain_obj

    with open(path, "rb") as handle:
        data = handle.read()
    # a file with slashes, vt or vn is never plain (or only in its comments, and then both
    # readers give trimesh's result): the indexed reader's
    plain = None if b"/" in data or b"vt " in data or b"vn " in data else read_plain_obj(data)
    if plain is not None:
        return [_canonical_obj_order(None, *plain, None, None)]
    indexed = read_indexed_obj(data)
    if indexed is None:
        return None
    vertices, faces, normals, uv = indexed
    return [_canonical_obj_order(None, vertices, faces, normals, uv)]


def _canonical_obj_order(label, vertices, faces, normals, uv):
    """The OBJ mesh with its split vertices in an order that does not depend on the CPU.

    trimesh orders the distinct (v, vt, vn) corners by their ``v`` index with numpy's default
    (unstable) argsort, and which of several corners sharing one ``v`` comes first depends on the
    sort kernel numpy dispatches for the processor (AVX-512, AVX2 or none). Corners of one ``v``
    have bitwise-equal positions and sit next to each other, so within each run of equal positions
    they are put in the order of their first use by a face, which every machine agrees on.
    """
    if vertices is None or faces is None or len(vertices) < 2:
        return label, vertices, faces, normals, uv
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    n = len(vertices)
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        return label, vertices, faces, normals, uv  # refused later with its own message
    bits = np.ascontiguousarray(vertices).view(np.uint64)
    changes = np.any(bits[1:] != bits[:-1], axis=1)
    if changes.all():  # every run one vertex (no corner shares a v): the order is already this one
        return label, vertices, faces, normals, uv
    run = np.concatenate([[0], np.cumsum(changes)])
    first_use = np.full(n, faces.size, dtype=np.int64)
    np.minimum.at(first_use, faces.reshape(-1), np.arange(faces.size, dtype=np.int64))
    order = np.lexsort((first_use, run))
    if np.array_equal(order, np.arange(n)):
        return label, vertices, faces, normals, uv
    remap = np.zeros(n, dtype=np.int64)
    remap[order] = np.arange(n, dtype=np.int64)

    def gathered(values):
        return None if values is None or len(values) != n else np.asarray(values)[order]

    return label, vertices[order], remap[faces], gathered(normals), gathered(uv)


@contextlib.contextmanager
def _quiet_trimesh():
    """trimesh logs tracebacks of what it recovers from (its STL reader's ASCII fallback) and numpy
    warns on bad casts of corrupt data: neither may reach the user's stderr, where an error is
    one line."""
    import logging  # here: trimesh is the one reason to touch it, and 5 ms of every bake's start-up

    names = ["trimesh"] + [name for name in list(logging.Logger.manager.loggerDict) if name.startswith("trimesh.")]
    loggers = [logging.getLogger(name) for name in names]
    disabled = [logger.disabled for logger in loggers]
    for logger in loggers:
        logger.disabled = True
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # numpy before 2.3 warns and returns a partial array where a token is not a number
            # (later versions raise): an error on every version, so the message is the same
            warnings.filterwarnings("error", message=".*could not be read to its end", category=DeprecationWarning)
            with np.errstate(all="ignore"):
                yield
    finally:
        for logger, was in zip(loggers, disabled):
            logger.disabled = was


def _obj_text(path: str) -> bytes:
    """The OBJ file's bytes, checked and with relative indices made absolute where trimesh would
    read them wrong.

    An index of 0 (or -0) in a face line is refused: OBJ counts from 1, and trimesh would take it
    for the last vertex. A negative index counts back from the last v (vt, vn) line *before* the
    face; trimesh counts back from the file's last one, which is the same only when no such line
    follows. Where one does, the face lines are rewritten with absolute indices.

    Whole-array over the bytes: tokens are the runs between whitespace and '/', and a token is
    zero when every character after an optional sign is '0'.
    """
    with open(path, "rb") as handle:
        data = handle.read()
    _check_obj_zero_indices(path, data)
    return _absolute_obj_indices(path, data)


def _face_line_positions(text: np.ndarray, positions: np.ndarray):
    """(positions that lie on face lines, their 0-based line numbers)."""
    newline = np.flatnonzero(text == 10)
    line = np.searchsorted(newline, positions)
    start = np.concatenate([[0], newline + 1])[line]
    second = np.minimum(start + 1, len(text) - 1)
    face = (text[start] == ord("f")) & ((text[second] == 32) | (text[second] == 9)) & (start + 1 < len(text))
    return positions[face], line[face]


def _check_obj_zero_indices(path: str, data: bytes) -> None:
    text = np.frombuffer(data, dtype=np.uint8)
    if len(text) < 3:
        return
    delimiter = (text == 32) | (text == 9) | (text == 13) | (text == 10) | (text == ord("/"))
    sign = (text == ord("-")) | (text == ord("+"))
    # the first zero of a token: after a delimiter, or after a sign that follows one
    zero = np.flatnonzero(text[1:] == ord("0")) + 1
    after_sign = (zero >= 2) & sign[zero - 1] & delimiter[np.maximum(zero - 2, 0)]
    zero = zero[delimiter[zero - 1] | after_sign]
    zero, line = _face_line_positions(text, zero)
    # the token is zero if only zeros follow up to the next delimiter (or the end)
    at = zero + 1
    whole = np.zeros(len(zero), dtype=bool)
    open_ = np.ones(len(zero), dtype=bool)
    while open_.any():
        inside = open_ & (at < len(text))
        ended = open_ & ~inside
        whole |= ended
        open_ &= inside
        char = text[np.minimum(at, len(text) - 1)]
        whole |= open_ & delimiter[np.minimum(at, len(text) - 1)]
        open_ &= char == ord("0")
        at += 1
    if whole.any():
        raise InputError(path, f"face index 0 on line {int(line[whole][0]) + 1} (OBJ indices start at 1)")


_OBJ_ELEMENT = re.compile(rb"(?m)^v[tn]?[ \t]")
_KINDS = {b"v": 0, b"vt": 1, b"vn": 2}


def _absolute_obj_indices(path: str, data: bytes) -> bytes:
    """``data`` with every negative face index made absolute, when some v/vt/vn line follows a
    face that uses one (otherwise trimesh's reading is already right and ``data`` is returned).

    This rewrite runs line by line in Python: it is only needed for files that interleave
    elements and relative faces, and it is linear in the file."""
    text = np.frombuffer(data, dtype=np.uint8)
    minus, _ = _face_line_positions(text, np.flatnonzero(text == ord("-")))
    if not len(minus) or _OBJ_ELEMENT.search(data, int(minus[0])) is None:
        return data
    counts = [0, 0, 0]
    lines = data.split(b"\n")
    for number, line in enumerate(lines):
        words = line.split(None, 1)
        if not words:
            continue
        kind = _KINDS.get(words[0])
        if kind is not None:
            counts[kind] += 1
        elif words[0] == b"f" and b"-" in line:
            corners = []
            for corner in line.split()[1:]:
                parts = corner.split(b"/")
                for k, part in enumerate(parts[:3]):
                    if part[:1] == b"-" and part[1:].isdigit():
                        absolute = counts[k] + 1 + int(part)
                        if absolute < 1:
                            raise InputError(
                                path,
                                f"face index {int(part)} on line {number + 1} points before the first "
                                f"{(b'v', b'vt', b'vn')[k].decode()} line",
                            )
                        parts[k] = b"%d" % absolute
                corners.append(b"/".join(parts))
            lines[number] = b"f " + b" ".join(corners)
    return b"\n".join(lines)


def _obj_declares_uvs(path: str) -> bool:
    with open(path, "rb") as handle:
        return re.search(rb"(?m)^vt\s", handle.read()) is not None


def _uv_of(kwargs: dict):
    visual = kwargs.get("visual")
    uv = getattr(visual, "uv", None)
    return None if uv is None else np.asarray(uv, dtype=np.float64)


# Seconds a pymeshlab (or ufbx) read may take before its process is stopped (see run_reader).
PYMESHLAB_TIMEOUT = 60.0
PYMESHLAB_TIMEOUT_VARIABLE = "TANGENTBAKE_PYMESHLAB_TIMEOUT"
FBX_TIMEOUT_VARIABLE = "TANGENTBAKE_FBX_TIMEOUT"
_CHILD = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_reader_child.py")


def pymeshlab_timeout(variable: str = PYMESHLAB_TIMEOUT_VARIABLE) -> float:
    """The time limit of one read in a child process: ``variable`` (TANGENTBAKE_PYMESHLAB_TIMEOUT,
    or TANGENTBAKE_FBX_TIMEOUT for ufbx) seconds, default 60."""
    raw = os.environ.get(variable, "").strip()
    if not raw:
        return PYMESHLAB_TIMEOUT
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not (0.0 < value < 1e9):
        from ..errors import OptionsError

        raise OptionsError(f"{variable} must be a positive number of seconds, got {raw!r}")
    return value


def run_reader(path: str, reader: str, variable: str):
    """Run ``_reader_child.py READER FILE ...`` (reader: "pymeshlab" or "ufbx") with the time limit
    ``variable`` names; returns the child's pickled payload.

    Both libraries are native code: a damaged file can crash the process or hang it (and ufbx's
    Python wrappers crash when the garbage collector meets them), and MeshLab prints on standard
    output, which would break ``--json``. The child's output is captured and dropped; a crash
    (signal) or time-out is an InputError for this file.
    """
    import pickle
    import subprocess
    import sys

    from ..io.children import run_captured, signal_name

    timeout = pymeshlab_timeout(variable)
    command = [sys.executable, _CHILD, reader, os.path.abspath(path), repr(timeout), str(os.getpid())]
    try:
        code, output, detail = run_captured(command, timeout)
    except subprocess.TimeoutExpired:
        raise InputError(path, f"{reader} timed out after {timeout:g} s reading this file (the limit is {variable})") from None
    except OSError as error:
        raise InputError(path, f"cannot start the {reader} reader: {_one_line(error)}") from None
    if code < 0:
        name = signal_name(-code)
        raise InputError(
            path, f"{reader} crashed reading this file (signal {-code}{'' if name.startswith('signal') else ', ' + name})"
        )
    try:
        return pickle.loads(output)
    except Exception:
        raise InputError(path, f"{reader}'s reader failed (exit {code}): {detail[:160] or 'no output'}") from None


def meshlab_losses(path: str, fmt: str) -> list[str]:
    """What MeshLab's readers drop, for the summary's ``lost``: a file's own normals always
    (MeshLab fills in its own on load, so tangentbake computes them), and UV sets after the first
    and tangents. For COLLADA the file's inputs are counted (``<input semantic=...>``); for the
    other formats the losses are named as possible."""
    if fmt != "dae":
        return [
            "the file's normals, if any (MeshLab's reader replaces them; computed)",
            "UV sets after the first and tangents, if any (MeshLab's reader keeps neither)",
        ]
    with open(path, "rb") as handle:
        text = handle.read()
    inputs = re.findall(rb"<input\b[^>]*\bsemantic\s*=\s*[\"']([A-Z]+)[\"'][^>]*>", text)
    sets = set(re.findall(rb"<input\b[^>]*\bsemantic\s*=\s*[\"']TEXCOORD[\"'][^>]*\bset\s*=\s*[\"'](\d+)", text))
    lost = []
    if b"NORMAL" in inputs:
        lost.append("normals (MeshLab's reader replaces the file's own; computed)")
    if len(sets) > 1:
        lost.append(f"{len(sets) - 1} UV sets after the first (MeshLab's reader keeps one)")
    if b"TEXTANGENT" in inputs or b"TEXBINORMAL" in inputs:
        lost.append("tangents and bitangents (MeshLab's reader drops them)")
    return lost


def _read_pymeshlab(path: str, fmt: str):
    """pymeshlab's reader in a child process (``_reader_child.py``, see :func:`run_reader`)."""
    import importlib.util

    if importlib.util.find_spec("pymeshlab") is None:
        from ..errors import MissingDependency

        raise MissingDependency("pymeshlab", f"reading .{fmt} files")
    payload = run_reader(path, "pymeshlab", PYMESHLAB_TIMEOUT_VARIABLE)
    if payload[0] == "error":
        _, kind, text = payload
        raise InputError(path, f"cannot parse {fmt.upper()}: {kind}: {text}" if text else f"cannot parse {fmt.upper()}: {kind}")
    meshes = []
    for name, vertices, faces, wedge_uv, vertex_uv in payload[1]:
        uv = vertex_uv
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise InputError(path, "face indices out of range")
        if wedge_uv is not None and len(wedge_uv) == faces.size:
            # MeshLab keeps UVs per corner; split positions into one vertex per (vertex, uv).
            source, corners, uv = _split_by_corner_uv(faces.reshape(-1), wedge_uv)
            vertices, faces = vertices[source], corners.reshape(-1, 3)
        elif len(faces):
            # Unreferenced vertices are dropped, as for OBJ: a damaged file's count can reach
            # past its data, and nothing refers to them.
            used = np.unique(faces)
            if len(used) < len(vertices):
                remap = np.zeros(len(vertices), dtype=np.int64)
                remap[used] = np.arange(len(used), dtype=np.int64)
                vertices, faces = vertices[used], remap[faces]
                uv = None if uv is None or len(uv) != len(remap) else uv[used]
        meshes.append((name, vertices, faces, None, uv))
    return meshes


def _quad_uses_13(a, b, c, d, uv, positions) -> np.ndarray:
    """For quads (a, b, c, d): True where MikkTSpace's rule picks the 1-3 diagonal.

    MikkTSpace splits a quad along its shorter UV diagonal, ties going to the shorter position
    diagonal and then to 0-2; baking from the same split keeps tangents equal to a MikkTSpace
    baker's on quad meshes.
    """

    def length2(values, i, j):
        delta = values[i] - values[j]
        return _dot(delta, delta)

    use_13 = np.zeros(len(a), dtype=bool)
    undecided = np.ones(len(a), dtype=bool)
    for values in (uv, positions):
        if values is None:
            continue
        ac, bd = length2(values, a, c), length2(values, b, d)
        use_13 |= undecided & (bd < ac)
        undecided &= bd == ac
    return use_13


def _split_quads(quads: np.ndarray, uv, positions) -> np.ndarray:
    """(q, 4) quads to (2q, 3) triangles, each quad's two triangles together."""
    a, b, c, d = quads.T
    use_13 = _quad_uses_13(a, b, c, d, uv, positions)
    first = np.where(use_13[:, None], np.stack([a, b, d], axis=1), np.stack([a, b, c], axis=1))
    second = np.where(use_13[:, None], np.stack([b, c, d], axis=1), np.stack([a, c, d], axis=1))
    return np.stack([first, second], axis=1).reshape(-1, 3)


def _triangulate(path: str, faces, uv=None, positions=None) -> np.ndarray:
    """(m, 3) int64 faces: quads split along the shorter UV diagonal, larger polygons fanned
    from their first corner."""
    try:
        faces = np.asarray(faces, dtype=np.int64)
    except (ValueError, TypeError):
        # Ragged polygon lists (mixed sizes): fan each size class, keep polygon order.
        rows = list(faces)
        sizes = np.array([len(row) for row in rows])
        if sizes.min() < 3:
            raise InputError(path, "faces with fewer than 3 corners cannot be triangulated") from None
        flat = np.concatenate([np.asarray(row, dtype=np.int64) for row in rows])
        return _triangulate_polygons(flat, sizes, uv, positions)
    if faces.ndim != 2 or faces.shape[1] < 3:
        raise InputError(path, "faces with fewer than 3 corners cannot be triangulated")
    if faces.shape[1] == 3:
        return faces
    if faces.shape[1] == 4:
        return _split_quads(faces, uv, positions)
    fan = [faces[:, [0, j, j + 1]] for j in range(1, faces.shape[1] - 1)]
    # Interleave so each polygon's triangles stay together, in polygon order.
    return np.stack(fan, axis=1).reshape(-1, 3)


def _triangulate_polygons(flat: np.ndarray, sizes: np.ndarray, uv=None, positions=None) -> np.ndarray:
    """Polygons given as one flat index array and their sizes (all >= 3) to (m, 3) triangles, in
    polygon order: quads split by MikkTSpace's diagonal rule where there are UVs, larger
    polygons fanned from their first corner."""
    flat = np.asarray(flat, dtype=np.int64)
    sizes = np.asarray(sizes, dtype=np.int64)
    starts = np.cumsum(sizes) - sizes
    polygon = np.repeat(np.arange(len(sizes)), sizes - 2)
    step = np.arange(len(polygon)) - np.repeat(np.cumsum(sizes - 2) - (sizes - 2), sizes - 2)
    first = flat[starts[polygon]]
    triangles = np.column_stack([first, flat[starts[polygon] + step + 1], flat[starts[polygon] + step + 2]])
    quad = sizes == 4
    if quad.any() and uv is not None:
        rows_of_quads = np.flatnonzero(np.repeat(quad, sizes - 2))
        quads = flat[starts[quad][:, None] + np.arange(4)]
        triangles[rows_of_quads] = _split_quads(quads, uv, positions)
    return triangles


def _split_by_corner_uv(corners: np.ndarray, corner_uv: np.ndarray):
    """UVs given per face corner to one vertex per distinct (vertex, UV): (source vertex of each
    new vertex, corners re-indexed, uv).

    ``+ 0.0`` makes -0.0 and 0.0 one key, so which of them survives never depends on the sort."""
    keys = np.column_stack([corners.astype(np.float64), corner_uv + 0.0])
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    return unique[:, 0].astype(np.int64), inverse.reshape(-1), unique[:, 1:]


def _read_ply(path: str):
    """[(None, vertices, triangles, normals or None, uv or None)] through ``ply.read_ply``."""
    from .ply import PlyError, read_ply

    with open(path, "rb") as handle:
        data = handle.read()
    try:
        vertices, flat, sizes, normals, uv, corner_uv = read_ply(data)
    except PlyError as error:
        raise InputError(path, str(error)) from None
    if len(sizes) == 0:
        return []
    if sizes.min() < 3:
        raise InputError(path, "faces with fewer than 3 corners cannot be triangulated")
    if flat.min() < 0 or flat.max() >= len(vertices):
        raise InputError(path, "face indices out of range")
    if corner_uv is not None:
        source, flat, uv = _split_by_corner_uv(flat, corner_uv)
        vertices = vertices[source]
        normals = None if normals is None else normals[source]
    return [(None, vertices, _triangulate_polygons(flat, sizes, uv, vertices), normals, uv)]


def _read_off(path: str):
    """[(None, vertices, triangles, None, None)] through ``off.read_off``."""
    from .off import OffError, read_off

    with open(path, "rb") as handle:
        data = handle.read()
    try:
        vertices, flat, sizes = read_off(data)
    except OffError as error:
        raise InputError(path, str(error)) from None
    if len(sizes) == 0:
        return []
    if sizes.min() < 3:
        raise InputError(path, "faces with fewer than 3 corners cannot be triangulated")
    if flat.min() < 0 or flat.max() >= len(vertices):
        raise InputError(path, "face indices out of range")
    return [(None, vertices, _triangulate_polygons(flat, sizes), None, None)]


def _obj_face_sizes(data: bytes):
    """Corner count of every face line of an OBJ text, in file order, and the o/g chunk of each.

    Whole-array over the bytes: token starts counted per line with one cumulative sum.
    """
    text = np.frombuffer(data, dtype=np.uint8)
    if len(text) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    newline = np.flatnonzero(text == 10)
    starts = np.concatenate([[0], newline + 1])
    ends = np.concatenate([newline, [len(text)]])
    keep = starts < len(text) - 1
    starts, ends = starts[keep], ends[keep]
    space = (text == 32) | (text == 9) | (text == 13) | (text == 10)
    first, second = text[starts], space[starts + 1]
    is_face = (first == ord("f")) & second
    is_chunk = ((first == ord("o")) | (first == ord("g"))) & second
    token_start = ~space & np.concatenate([[True], space[:-1]])
    count = np.concatenate([[0], np.cumsum(token_start)])
    tokens = count[ends] - count[starts]
    return tokens[is_face] - 1, np.cumsum(is_chunk)[is_face]


def _resplit_obj_quads(path: str, geometries: list) -> list:
    """Re-split the quads trimesh's OBJ parser cut along 0-2 by MikkTSpace's diagonal rule.

    trimesh turns each quad line into (a, b, c), (c, d, a) in file order. The face lines are
    counted from the text and matched to the parsed geometries; where anything does not match
    exactly (continued lines, comments on face lines, chunks merged by name) the file's split
    is kept as trimesh made it.
    """
    with open(path, "rb") as handle:
        sizes, chunks = _obj_face_sizes(handle.read())
    if not (sizes == 4).any():
        return geometries
    if (sizes < 3).any():
        return geometries
    groups = [sizes[chunks == chunk] for chunk in np.unique(chunks)]
    with_faces = [g for g in geometries if g[2] is not None and len(g[2])]
    if len(groups) != len(with_faces):
        return geometries
    out = []
    group_iter = iter(groups)
    for name, vertices, faces, normals, uv in geometries:
        if faces is None or len(faces) == 0:
            out.append((name, vertices, faces, normals, uv))
            continue
        group = next(group_iter)
        faces = np.asarray(faces, dtype=np.int64)
        if int((group - 2).sum()) != len(faces) or uv is None:
            return geometries
        offset = np.cumsum(group - 2) - (group - 2)
        at = offset[group == 4]
        t0, t1 = faces[at], faces[at + 1]
        if not ((t1[:, 0] == t0[:, 2]) & (t1[:, 2] == t0[:, 0])).all():
            return geometries
        quads = np.column_stack([t0, t1[:, 1]])
        faces = faces.copy()
        pairs = _split_quads(quads, np.asarray(uv, dtype=np.float64), np.asarray(vertices, dtype=np.float64)).reshape(-1, 2, 3)
        faces[at], faces[at + 1] = pairs[:, 0], pairs[:, 1]
        out.append((name, vertices, faces, normals, uv))
    return out


def check_values(path, label: str, what: str, values: np.ndarray | None, rows: str = "corners") -> None:
    """Positions and UVs must be finite and fit float32: glTF stores float32, and a larger value
    would be written as infinity. ``rows`` names what a row of ``values`` is in the message."""
    if values is None or not len(values):
        return
    bad = ~finite_rows(values)
    if bad.any():
        raise InputError(path, f"{label}: non-finite {what} in {int(bad.sum())} {rows}")
    big = np.abs(values) > FLOAT32_MAX
    if big.any():
        bad = big.any(axis=1)
        raise InputError(path, f"{label}: {what} beyond float32's range (|x| > 3.4e38) in {int(bad.sum())} {rows}")


def _primitive(path, index, several, name, vertices, faces, normals, uv) -> Primitive:
    label = f"mesh {index}" if not name else f"mesh {index} '{name}'"
    if vertices is None or faces is None or len(faces) == 0:
        # Name the mesh only where the file has several.
        raise InputError(path, f"{label}: no triangles" if several else "no triangles")
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = _triangulate(path, faces, None if uv is None else np.asarray(uv, dtype=np.float64), vertices)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(path, f"{label}: positions are not 3D")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(path, f"{label}: face indices out of range")
    check_values(path, label, "positions", vertices, "vertices")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != vertices.shape:
            raise InputError(path, f"{label}: {len(normals)} normals for {len(vertices)} vertices")
    uvs = None
    stats = PrimitiveStats()
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        if uv.shape != (len(vertices), 2):
            raise InputError(path, f"{label}: {len(uv)} UVs for {len(vertices)} vertices")
        check_values(path, label, "UVs", uv, "vertices")
        if (uv == uv[0]).all():
            # One UV everywhere (COLLADA and 3DS without texture coordinates come out of MeshLab
            # as all (0, 0) or all (0.5, 0.5)): no triangle has a UV area, so these are no UVs.
            stats = stats.with_(uvs_ignored="identical")
        else:
            # OBJ, PLY and MeshLab put v = 0 at the image bottom; glTF at the top.
            uvs = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
    return Primitive(positions=vertices, faces=faces, normals=normals, uvs=uvs, name=label, stats=stats)
