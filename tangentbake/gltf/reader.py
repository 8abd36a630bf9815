"""glTF/GLB to an :class:`~tangentbake.mesh.Asset`: one Primitive per triangle primitive.

Triangle strips and fans are expanded to lists (the writer then stores mode 4). Point and line
primitives are not triangle primitives and are left alone. The UV set used for tangents is the
one the material's normalTexture names (texCoord), else TEXCOORD_0: tangents only mean something
relative to the UVs the normal map is sampled with.
"""

from __future__ import annotations

import numpy as np

from ..arrays import finite_rows
from ..errors import InputError, one_line
from ..mesh import Asset, Primitive, PrimitiveStats
from .document import GltfDocument, check_document_unchanged, read_accessor, read_document, release_mapped_pages
from .material import NORMAL_SLOT, material_of, texcoord, texture_info

TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN = 4, 5, 6
INDEX_TYPES = (5121, 5123, 5125)
MAX_VERTICES = 1 << 31
MAX_NAME = 100


def read_gltf(path) -> Asset:
    """Read every triangle primitive of a .gltf/.glb file (the document is kept for the writer)."""
    document = read_document(path)
    primitives = []
    for mesh_index, mesh in enumerate(document.list("meshes")):
        for primitive_index, primitive in enumerate(mesh.get("primitives", [])):
            if primitive.get("mode", TRIANGLES) not in (TRIANGLES, TRIANGLE_STRIP, TRIANGLE_FAN):
                continue
            primitives.append(_read_primitive(document, mesh_index, mesh, primitive_index, primitive))
    if not primitives:
        raise InputError(document.path, "no triangles (the asset has no triangle primitives)")
    check_document_unchanged(document)
    release_mapped_pages(document)
    return Asset(path=str(document.path), primitives=primitives, gltf=document, format="glb" if document.is_glb else "gltf")


def normal_texcoord(document: GltfDocument, primitive: dict) -> int:
    """The TEXCOORD set index a primitive's normal map is sampled with (0 without one)."""
    return texcoord(texture_info(material_of(document, primitive), NORMAL_SLOT))


def primitive_faces(document: GltfDocument, primitive: dict, vertex_count: int, name: str) -> np.ndarray:
    """(m, 3) int64 triangle list of a triangle, strip or fan primitive, range-checked."""
    if "indices" in primitive:
        accessor = document.list("accessors")[primitive["indices"]]
        if accessor["componentType"] not in INDEX_TYPES or accessor["type"] != "SCALAR" or accessor.get("normalized"):
            raise document.fail(f"{name}: the indices accessor must hold unsigned byte, short or int scalars")
        indices = read_accessor(document, primitive["indices"], normalize=False)
        if indices.ndim != 1:
            raise document.fail(f"{name}: indices accessor is not SCALAR")
        # unsigned component types (INDEX_TYPES), so no index is negative: only the top is checked
        if len(indices) and indices.max() >= vertex_count:
            bad = int(np.count_nonzero(indices >= vertex_count))
            raise document.fail(f"{name}: {bad} indices out of range (the primitive has {vertex_count} vertices)")
    else:
        indices = np.arange(vertex_count, dtype=np.int64)
    mode = primitive.get("mode", TRIANGLES)
    if mode == TRIANGLES:
        if len(indices) % 3:
            what = "indices" if "indices" in primitive else "vertices"
            raise document.fail(f"{name}: {len(indices)} {what} is not a multiple of 3 for a triangle list")
        return indices.reshape(-1, 3).astype(np.int64, copy=False)
    count = max(len(indices) - 2, 0)
    k = np.arange(count)
    if mode == TRIANGLE_STRIP:
        # Odd triangles swap their first two corners so every triangle keeps the strip's winding.
        even = (k % 2) == 0
        first = np.where(even, indices[k], indices[k + 1])
        second = np.where(even, indices[k + 1], indices[k])
        return np.stack([first, second, indices[k + 2]], axis=1).astype(np.int64)
    return np.stack([np.full(count, indices[0] if len(indices) else 0), indices[k + 1], indices[k + 2]], axis=1).astype(np.int64)


def _read_primitive(document: GltfDocument, mesh_index: int, mesh: dict, primitive_index: int, primitive: dict) -> Primitive:
    label = f"mesh {mesh_index}"
    if mesh.get("name"):
        # The label reaches reports and summary lines: one line, bounded.
        shown = one_line(str(mesh["name"]))
        label += f" '{shown[:MAX_NAME] + '...' if len(shown) > MAX_NAME else shown}'"
    name = f"{label} primitive {primitive_index}"
    attributes = primitive.get("attributes", {})
    if "POSITION" not in attributes:
        raise document.fail(f"{name} has no POSITION attribute")
    positions = _attribute(document, attributes["POSITION"], name, "POSITION", 3)
    n = len(positions)
    if n > MAX_VERTICES:
        raise document.fail(f"{name}: absurd vertex count {n}")
    bad = ~finite_rows(positions)
    if bad.any():
        raise document.fail(f"{name}: non-finite positions in {int(bad.sum())} vertices")
    _check_counts(document, primitive, n, name)
    faces = primitive_faces(document, primitive, n, name)
    if len(faces) == 0:
        raise document.fail(f"{name}: no triangles")

    normals = None
    if "NORMAL" in attributes:
        normals = _attribute(document, attributes["NORMAL"], name, "NORMAL", 3, n)
    uv_set = normal_texcoord(document, primitive)
    uvs = None
    key = f"TEXCOORD_{uv_set}"
    if key in attributes:
        uvs = _attribute(document, attributes[key], name, key, 2, n)
        bad = ~finite_rows(uvs)
        if bad.any():
            raise document.fail(f"{name}: non-finite {key} in {int(bad.sum())} vertices")
    tangents = None
    if "TANGENT" in attributes:
        tangents = _attribute(document, attributes["TANGENT"], name, "TANGENT", 4, n)
    morph_targets = []
    for k, target in enumerate(primitive.get("targets", []) or []):
        deltas = {}
        # The deltas the tangents of the morphed shape depend on: positions, normals and the UV
        # set the tangents follow (kept as "TEXCOORD").
        for semantic, stored, width in (("POSITION", "POSITION", 3), ("NORMAL", "NORMAL", 3), ("TEXCOORD", key, 2)):
            if stored in target and (semantic != "TEXCOORD" or uvs is not None):
                values = _attribute(document, target[stored], name, f"morph target {k} {stored}", width, n)
                bad = ~finite_rows(values)
                if bad.any():
                    raise document.fail(f"{name}: non-finite morph target {k} {stored} in {int(bad.sum())} vertices")
                deltas[semantic] = values
        morph_targets.append(deltas)
    return Primitive(
        positions=positions,
        faces=faces,
        normals=normals,
        uvs=uvs,
        tangents=tangents,
        name=name,
        key=(mesh_index, primitive_index),
        texcoord=uv_set,
        indexed="indices" in primitive,
        morph_targets=tuple(morph_targets),
        stats=PrimitiveStats(
            quantized_normals=normals is not None and _is_integer(document, attributes["NORMAL"]),
            quantized_tangents=tangents is not None and _is_integer(document, attributes["TANGENT"]),
        ),
    )


def _is_integer(document: GltfDocument, index: int) -> bool:
    return document.list("accessors")[index]["componentType"] != 5126


def _check_counts(document: GltfDocument, primitive: dict, n: int, name: str) -> None:
    """Every attribute and morph target holds one value per vertex (glTF 3.7.2.1); the writer
    gathers each of them through the new vertex order."""
    accessors = document.list("accessors")
    groups = [("", primitive["attributes"])] + [(f"morph target {k} ", t) for k, t in enumerate(primitive.get("targets", []))]
    for prefix, attributes in groups:
        for semantic, index in attributes.items():
            if accessors[index]["count"] != n:
                raise document.fail(f"{name}: {prefix}{semantic} has {accessors[index]['count']} values for {n} vertices")


def _attribute(document: GltfDocument, index, name: str, semantic: str, width: int, count: int | None = None) -> np.ndarray:
    values = read_accessor(document, index)
    if values.ndim != 2 or values.shape[1] != width:
        raise document.fail(f"{name}: {semantic} accessor has the wrong type (expected {width} components)")
    if count is not None and len(values) != count:
        raise document.fail(f"{name}: {semantic} has {len(values)} values for {count} vertices")
    return values.astype(np.float64, copy=False)
