"""Read non-glTF mesh files into an :class:`~tangentbake.mesh.Asset`.

OBJ, PLY, STL and OFF go through trimesh's format parsers directly
(``trimesh.exchange.<format>.load_<format>``), which return the raw constructor arguments. That
is deliberate: a ``trimesh.Trimesh`` computes normals lazily, so after ``trimesh.load`` one
cannot tell file normals from invented ones, and its setters silently drop attributes of the
wrong shape. From the raw arguments we see exactly what the file supplied. Other choices:

- OBJ: ``maintain_order=False``. trimesh's "maintain order" keeps one UV per position (the
  median ``vt`` index), which welds UV seams shut; the default splits every distinct
  (v, vt, vn) corner triple, which is what the file means. Materials are skipped, so textures
  are never decoded and Pillow is not needed. Objects and groups become separate primitives,
  in file order. Unreferenced ``v`` lines are dropped (trimesh does; nothing refers to them).
- STL stores a triangle soup; exact duplicate positions are welded so normals can be smoothed
  across triangles (there is nothing else to weld by).
- Formats trimesh lacks (COLLADA, 3DS, FBX, VRML/X3D, CTM, PTX, ...) go through pymeshlab,
  imported lazily. MeshLab fills in vertex normals itself on load, so file normals cannot be
  told from computed ones: these primitives always report ``normals=None`` and get normals
  computed by tangentbake, the same way every time.
- UVs are converted to the glTF convention on the way in: (u, 1 − v).
- Anything a parser throws is caught here and becomes a one-line :class:`InputError`.
"""

from __future__ import annotations

import os
import re

import numpy as np

from ..errors import InputError
from ..mesh import Asset, Primitive

TRIMESH_FORMATS = ("obj", "ply", "stl", "off")
# pymeshlab's mesh readers (its point-cloud-only readers are left out: no triangles to bake).
PYMESHLAB_FORMATS = ("3ds", "bre", "ctm", "dae", "fbx", "ptx", "tri", "vmi", "wrl", "x3d", "x3dv")
FORMATS = TRIMESH_FORMATS + PYMESHLAB_FORMATS

# Bytes of a PLY/OFF file read to check the header's element counts before parsing.
_HEADER_BYTES = 65536


def load_mesh(path) -> Asset:
    """Load an OBJ, PLY, STL, OFF or pymeshlab-readable mesh file.

    Returns an Asset with one Primitive per mesh (OBJ object/group, pymeshlab layer), named
    ``"mesh <i>"`` or ``"mesh <i> '<name>'"``. ``Primitive.normals`` is None when the file has
    none; ``uvs`` is None when it has none, and otherwise in the glTF convention.
    """
    path = os.fspath(path)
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

    if fmt in TRIMESH_FORMATS:
        _check_header_counts(path, fmt, size)
        try:
            meshes = _read_trimesh(path, fmt)
        except InputError:
            raise
        except IndexError:
            raise InputError(path, "face indices out of range") from None
        except Exception as error:  # any parser failure on corrupt bytes: report, never a traceback
            if "outside the range" in str(error):  # trimesh's OFF reader checks indices itself
                raise InputError(path, "face indices out of range") from None
            raise InputError(path, f"cannot parse {fmt.upper()}: {_one_line(error)}") from None
    else:
        meshes = _read_pymeshlab(path, fmt)

    several = len(meshes) > 1
    primitives = [_primitive(path, index, several, *mesh) for index, mesh in enumerate(meshes)]
    if not primitives:
        raise InputError(path, "no triangles")
    return Asset(path=path, primitives=primitives, gltf=None, format=fmt)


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


def _read_trimesh(path: str, fmt: str):
    """[(name or None, vertices, faces, normals or None, uv or None)] from trimesh's parsers."""
    from trimesh.exchange import obj, off, ply, stl

    with open(path, "rb") as handle:
        if fmt == "obj":
            result = obj.load_obj(
                handle, skip_materials=True, maintain_order=False, split_objects=True, split_groups=True
            )
        elif fmt == "ply":
            result = ply.load_ply(handle, fix_texture=False)
        elif fmt == "stl":
            result = stl.load_stl(handle)
        else:
            result = off.load_off(handle)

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
            meshes.append((label, kwargs.get("vertices"), kwargs.get("faces"), kwargs.get("vertex_normals"), uv))
        return meshes

    if "vertices" not in result or "faces" not in result or result.get("faces") is None:
        return []
    vertices = np.asarray(result["vertices"], dtype=np.float64)
    faces = result["faces"]
    if fmt == "stl":
        vertices, inverse = np.unique(vertices, axis=0, return_inverse=True)
        faces = inverse.reshape(-1, 3)
    return [(None, vertices, faces, result.get("vertex_normals"), _uv_of(result))]


def _obj_declares_uvs(path: str) -> bool:
    with open(path, "rb") as handle:
        return re.search(rb"(?m)^vt\s", handle.read()) is not None


def _uv_of(kwargs: dict):
    visual = kwargs.get("visual")
    uv = getattr(visual, "uv", None)
    return None if uv is None else np.asarray(uv, dtype=np.float64)


def _read_pymeshlab(path: str, fmt: str):
    try:
        import pymeshlab
    except ImportError as error:
        from ..errors import MissingDependency

        raise MissingDependency("pymeshlab", f"reading .{fmt} files") from error
    meshset = pymeshlab.MeshSet()
    try:
        meshset.load_new_mesh(path)
    except Exception as error:  # MeshLab raises PyMeshLabException with multi-line text
        raise InputError(path, f"cannot parse {fmt.upper()}: {_one_line(error)}") from None
    meshes = []
    for layer in range(meshset.mesh_number()):
        mesh = meshset.mesh(layer)
        vertices = np.asarray(mesh.vertex_matrix(), dtype=np.float64)
        faces = np.asarray(mesh.face_matrix(), dtype=np.int64)
        uv = None
        if len(faces) and mesh.has_wedge_tex_coord():
            # MeshLab keeps UVs per corner; split positions into one vertex per (vertex, uv).
            corner_uv = np.asarray(mesh.wedge_tex_coord_matrix(), dtype=np.float64).reshape(-1, 2)
            keys = np.column_stack([faces.reshape(-1).astype(np.float64), corner_uv])
            unique, inverse = np.unique(keys, axis=0, return_inverse=True)
            vertices = vertices[unique[:, 0].astype(np.int64)]
            uv = unique[:, 1:]
            faces = inverse.reshape(-1, 3)
        elif len(faces) and mesh.has_vertex_tex_coord():
            uv = np.asarray(mesh.vertex_tex_coord_matrix(), dtype=np.float64)
        label = getattr(mesh, "label", None)
        name = label() if callable(label) else None
        meshes.append((name or None, vertices, faces, None, uv))
    return meshes


def _triangulate(path: str, faces) -> np.ndarray:
    """(m, 3) int64 faces; polygons are fanned from their first corner."""
    try:
        faces = np.asarray(faces, dtype=np.int64)
    except (ValueError, TypeError):
        # Ragged polygon lists (mixed sizes): fan each size class, keep polygon order.
        rows = list(faces)
        sizes = np.array([len(row) for row in rows])
        if sizes.min() < 3:
            raise InputError(path, "faces with fewer than 3 corners cannot be triangulated") from None
        flat = np.concatenate([np.asarray(row, dtype=np.int64) for row in rows])
        starts = np.cumsum(sizes) - sizes
        polygon = np.repeat(np.arange(len(rows)), sizes - 2)
        step = np.arange(len(polygon)) - np.repeat(np.cumsum(sizes - 2) - (sizes - 2), sizes - 2)
        first = flat[starts[polygon]]
        return np.column_stack([first, flat[starts[polygon] + step + 1], flat[starts[polygon] + step + 2]])
    if faces.ndim != 2 or faces.shape[1] < 3:
        raise InputError(path, "faces with fewer than 3 corners cannot be triangulated")
    if faces.shape[1] == 3:
        return faces
    fan = [faces[:, [0, j, j + 1]] for j in range(1, faces.shape[1] - 1)]
    # Interleave so each polygon's triangles stay together, in polygon order.
    return np.stack(fan, axis=1).reshape(-1, 3)


def _primitive(path, index, several, name, vertices, faces, normals, uv) -> Primitive:
    label = f"mesh {index}" if not name else f"mesh {index} '{name}'"
    if vertices is None or faces is None or len(faces) == 0:
        # Name the mesh only where the file has several.
        raise InputError(path, f"{label}: no triangles" if several else "no triangles")
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = _triangulate(path, faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(path, f"{label}: positions are not 3D")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(path, f"{label}: face indices out of range")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise InputError(path, f"{label}: non-finite positions in {int(bad.sum())} vertices")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != vertices.shape:
            raise InputError(path, f"{label}: {len(normals)} normals for {len(vertices)} vertices")
    uvs = None
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        if uv.shape != (len(vertices), 2):
            raise InputError(path, f"{label}: {len(uv)} UVs for {len(vertices)} vertices")
        bad = ~np.isfinite(uv).all(axis=1)
        if bad.any():
            raise InputError(path, f"{label}: non-finite UVs in {int(bad.sum())} vertices")
        # OBJ, PLY and MeshLab put v = 0 at the image bottom; glTF at the top.
        uvs = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
    return Primitive(positions=vertices, faces=faces, normals=normals, uvs=uvs, name=label)
