"""Ingest stage: read a file, then give every primitive normals and UVs.

``load(path)`` returns an :class:`~tangentbake.mesh.Asset`; ``prepare(primitive, options)``
returns a new primitive with normals (computed or repaired) and UVs (kept or unwrapped). Vertex
splits from crease normals and from unwrapping go through :meth:`Primitive.remap`, so
``source_vertex`` always points at the vertex as loaded.
"""

from __future__ import annotations

import os

import numpy as np

from ..arrays import finite_rows
from ..bake.options import IngestOptions
from ..errors import InputError
from ..formats import FBX_FORMATS, GLTF_FORMATS, USD_FORMATS
from ..mesh import Asset, Primitive
from .load import check_mesh_file, load_mesh
from .normals import repair_normals, vertex_normals
from .unwrap import unwrap

__all__ = ["load", "load_mesh", "prepare", "repair_normals", "unwrap", "unwrap_source", "vertex_normals"]


def load(path) -> Asset:
    """Read any supported file: glTF/GLB through the glTF reader, FBX through ``fbx.py`` (ufbx),
    USD through ``usd.py`` (usd-core), the rest through load_mesh."""
    extension = os.path.splitext(os.fspath(path))[1].lower()
    if extension[1:] in GLTF_FORMATS:
        # Imported here so the glTF package loads only for glTF input.
        from ..gltf.reader import read_gltf

        return read_gltf(path)
    if extension[1:] in FBX_FORMATS + USD_FORMATS:
        path = os.fspath(path)
        check_mesh_file(path)
        if extension[1:] in FBX_FORMATS:
            from .fbx import read_fbx

            return read_fbx(path)
        from .usd import read_usd

        return read_usd(path)
    return load_mesh(path)


def prepare(primitive: Primitive, options: IngestOptions = IngestOptions(), unwrapped=None) -> Primitive:
    """Normals and UVs for one primitive; the input is not modified.

    Normals: computed with ``vertex_normals(crease)`` when missing (flat for glTF by default) (``stats['normals_computed']``),
    otherwise repaired (``stats['normals_repaired']`` = how many were replaced). UVs: kept;
    unwrapped with xatlas when missing and ``unwrap='auto'``, or always with ``'always'``
    (``stats['unwrapped']``, and ``stats['unwrap_reason']``: ``'no-uvs'``, ``'uvs-identical'``
    where the loader found one UV at every vertex and dropped them (``stats['uvs_ignored']``),
    or ``'unwrap-always'``); missing with ``'never'`` is an :class:`InputError` (path None:
    the caller knows the file), and so are non-finite UVs that would be kept.

    ``unwrapped``: what :func:`unwrap_source` and :func:`unwrap.unwrap_many` made for this
    primitive ahead of time, ``(positions, faces, result)``; used when the positions and faces
    to unwrap are those, else the unwrap runs here.
    """
    current, stats, reason = _with_normals(primitive, options)
    if reason is not None:
        result = None
        if unwrapped is not None:
            positions, faces, result = unwrapped
            if not (np.array_equal(positions, current.positions) and np.array_equal(faces, current.faces)):
                result = None
        if result is None:
            atlas = {}
            result = unwrap(current.positions, current.faces, report=atlas) + (atlas,)
        elif isinstance(result, InputError):
            raise result
        uvs, faces, vertex_map, atlas = result
        stats["atlas"] = atlas
        # Discard old UVs (if any) instead of gathering them, so 'always' really replaces them.
        current = current.remap(vertex_map, faces, uvs=uvs)
        stats["unwrapped"] = True
        stats["unwrap_reason"] = reason
    else:
        stats["unwrapped"] = False
    return current.with_(stats=primitive.stats.with_(uvs_ignored=None, **stats))


def unwrap_source(primitive: Primitive, options: IngestOptions = IngestOptions()):
    """(positions, faces) :func:`prepare` would unwrap, or None where it keeps the UVs (decided
    before any normal is made)."""
    if primitive.uvs is not None and options.unwrap != "always":
        return None
    current, _, reason = _with_normals(primitive, options)
    return None if reason is None else (current.positions, current.faces)


def _with_normals(primitive: Primitive, options: IngestOptions):
    """prepare's first steps: (the primitive with normals, their stats, why it is to be unwrapped
    or None: "unwrap-always", else only where it has no UVs)."""
    stats = {}
    current = primitive
    ignored = primitive.stats.uvs_ignored
    if current.uvs is None and options.unwrap == "never":
        if ignored == "identical":
            raise InputError(None, f"{current.name} has no usable UVs (the same UV at every vertex); run with --unwrap auto")
        raise InputError(None, f"{current.name} has no UVs; run with --unwrap auto")
    if options.unwrap == "always":
        reason = "unwrap-always"
    elif current.uvs is None:
        reason = "uvs-identical" if ignored == "identical" else "no-uvs"
    else:
        reason = None
        _check_uvs(current)

    if current.normals is None:
        normals, faces, vertex_map = vertex_normals(current.positions, current.faces, options.crease_for(current.key is not None))
        current = current.remap(vertex_map, faces, normals=normals)
        stats["normals_computed"] = True
        stats["normals_repaired"] = 0
    else:
        given = np.asarray(current.normals, dtype=np.float64)
        normals, count = repair_normals(given, current.positions, current.faces)
        usable = finite_rows(given) & _nonzero_rows(given)
        weld = given if bool(usable.all()) else np.where(usable[:, None], given, normals)
        current = current.with_(normals=normals, weld_normals=weld)
        stats["normals_computed"] = False
        stats["normals_repaired"] = count

    return current, stats, reason


def _nonzero_rows(values: np.ndarray) -> np.ndarray:
    """Rows with a component other than zero, by columns (an axis-1 reduce walks them one at a
    time); a NaN component counts as nonzero here, finite_rows excludes those rows."""
    rows = values[:, 0] != 0.0
    for column in range(1, values.shape[1]):
        rows |= values[:, column] != 0.0
    return rows


def _check_uvs(primitive: Primitive) -> None:
    """UVs kept for baking must be finite (every loader checks; this guards the stage itself)."""
    bad = ~finite_rows(primitive.uvs)
    if bad.any():
        raise InputError(
            None, f"{primitive.name}: non-finite UVs in {int(bad.sum())} vertices; run with --unwrap always to replace them"
        )
