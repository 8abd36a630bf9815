"""Primitives from per-corner mesh data, for the scene formats (FBX, USD).

FBX and USD store attributes per face corner (or per point, per face, once) with polygons of any
size. Their readers expand every attribute to one value per corner and hand a
:class:`CornerMesh` here, which triangulates the polygons as the OBJ/PLY loaders do
(``load._triangulate_polygons``: quads along MikkTSpace's diagonal, larger polygons fanned),
splits the triangles by material into primitives, and welds each primitive's corners into
indexed vertices: corners whose position, normal, every UV set and tangent are bit-equal become
one vertex, numbered in order of first use, so the same file always gives the same layout.

Texture references of materials are resolved here too (:func:`texture_inside`): a normal map is
kept only if its file lies inside the input's folder (symlinks resolved) and holds an image glTF
can reference; otherwise the material loses it and every primitive using it says so in its
``lost`` list.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..mesh import Asset, Primitive, PrimitiveStats, SceneMaterial
from .load import _triangulate_polygons, check_values


@dataclass
class CornerMesh:
    """One mesh of a scene file, every attribute given per face corner.

    positions : (c, 3) float64; normals : (c, 3) float64 or None
    uv_sets : [(name, (c, 2) float64 in the glTF convention, v down)]
    bake_set : which of ``uv_sets`` tangents are baked against (written as its TEXCOORD_n)
    tangents : (c, 4) float64 or None (the file's own, for ``bake_set``, w = ±1 by glTF's rule)
    face_sizes : (f,) corners of each polygon; the corners of polygon i follow polygon i - 1's
    face_material : (f,) int64 slot of each polygon in ``materials`` (-1: none)
    materials : indices into the scene's material list, one per slot
    lost : what the file holds that the reader could not keep (for the summary)
    """

    name: str
    positions: np.ndarray
    normals: np.ndarray | None
    uv_sets: list
    bake_set: int
    tangents: np.ndarray | None
    face_sizes: np.ndarray
    face_material: np.ndarray
    materials: list[int | None]
    lost: list[str] = field(default_factory=list)


def weld(columns: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Corners whose rows are bit-equal in every column become one vertex.

    Returns (first corner of each vertex, vertex of each corner); vertices are numbered in order
    of their first corner, so the result depends only on the data. Rows are grouped by a 64-bit
    hash of their bits (an integer sort, 20x faster than sorting the rows as bytes) and each
    group is checked to hold one row; only if a hash collides are the rows sorted as bytes."""
    table = np.ascontiguousarray(np.column_stack([np.asarray(c, dtype=np.float64) for c in columns]))
    count = len(table)
    if count == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    bits = table.view(np.uint64)
    digest = np.full(count, 0xCBF29CE484222325, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for k in range(bits.shape[1]):
            digest = (digest ^ bits[:, k]) * np.uint64(0x100000001B3)
            digest ^= digest >> np.uint64(29)
    order = np.argsort(digest, kind="stable")
    ordered = bits[order]
    new_digest = np.concatenate([[True], digest[order][1:] != digest[order][:-1]])
    new_row = np.concatenate([[True], (ordered[1:] != ordered[:-1]).any(axis=1)])
    if (new_row & ~new_digest).any():  # two different rows share a digest: sort the rows themselves
        keys = table.view(np.dtype((np.void, table.itemsize * table.shape[1]))).ravel()
        _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    else:
        group = np.cumsum(new_digest) - 1
        first = order[new_digest]  # the stable sort keeps each group's earliest corner first
        inverse = np.zeros(count, dtype=np.int64)
        inverse[order] = group
    by_use = np.argsort(first, kind="stable")
    rank = np.zeros(len(first), dtype=np.int64)
    rank[by_use] = np.arange(len(first), dtype=np.int64)
    return first[by_use], rank[inverse]


def tangent_sign(normals: np.ndarray, tangents: np.ndarray, bitangents: np.ndarray) -> np.ndarray:
    """glTF handedness of stored frames: w = sign(dot(cross(N, T), B)), +1 where it is 0.

    The file's bitangent points up the image (increasing v with v up), which is the direction
    glTF's B = w · cross(N, T) points with v down (docs/conventions.md)."""
    from ..arrays import cross, dot

    side = dot(cross(normals, tangents), bitangents)
    return np.where(side < 0.0, -1.0, 1.0)


def primitives_of(path, mesh_index: int, mesh: CornerMesh, several: bool):
    """The primitives of one mesh: [(Primitive, scene material or None, {"TEXCOORD_k": uv})].

    Polygons with fewer than 3 corners (FBX line and point faces) are left out and counted in
    ``lost``. One primitive per material slot that has triangles, in slot order."""
    label = f"mesh {mesh_index}" if not mesh.name else f"mesh {mesh_index} '{mesh.name}'"
    sizes = np.asarray(mesh.face_sizes, dtype=np.int64)
    corners = int(sizes.sum())
    if corners != len(mesh.positions):
        raise InputError(path, f"{label}: its faces name {corners} corners but it has {len(mesh.positions)}")
    if len(mesh.face_material) != len(sizes):
        raise InputError(path, f"{label}: {len(mesh.face_material)} face materials for {len(sizes)} faces")
    check_values(path, label, "positions", mesh.positions)
    bake_uv = None
    for name, uv in mesh.uv_sets:
        check_values(path, label, f"UVs of set '{name}'", uv)
    if mesh.uv_sets:
        bake_uv = mesh.uv_sets[mesh.bake_set][1]
    lost = list(mesh.lost)
    polygon = sizes >= 3
    if not polygon.all():
        lost.append(f"{int((~polygon).sum())} faces with fewer than 3 corners (lines, points)")
    # the corners of the polygons kept, in order (each polygon's corners follow the previous one's)
    flat = np.flatnonzero(np.repeat(polygon, sizes))
    if polygon.any():
        triangles = _triangulate_polygons(flat, sizes[polygon], bake_uv, mesh.positions)
    else:
        triangles = np.zeros((0, 3), np.int64)
    triangle_slot = np.repeat(np.asarray(mesh.face_material, dtype=np.int64)[polygon], sizes[polygon] - 2)

    columns = [mesh.positions]
    if mesh.normals is not None:
        columns.append(mesh.normals)
    columns += [uv for _, uv in mesh.uv_sets]
    if mesh.tangents is not None:
        columns.append(mesh.tangents)

    slots = np.unique(triangle_slot)
    result = []
    for k, slot in enumerate(slots):
        chosen = triangles[triangle_slot == slot]
        used = chosen.reshape(-1)
        first, vertex = weld([c[used] for c in columns])
        source = used[first]
        name = label if len(slots) == 1 else f"{label} primitive {k}"
        stats = PrimitiveStats(lost=tuple(lost))
        primitive = Primitive(
            positions=mesh.positions[source],
            faces=vertex.reshape(-1, 3),
            normals=None if mesh.normals is None else mesh.normals[source],
            uvs=None if bake_uv is None else bake_uv[source],
            tangents=None if mesh.tangents is None else mesh.tangents[source],
            name=name,
            texcoord=mesh.bake_set if mesh.uv_sets else None,
            stats=stats,
        )
        # every other UV set keeps its number (the baked one is written as TEXCOORD_<bake_set>)
        extra = {f"TEXCOORD_{i}": uv[source] for i, (_, uv) in enumerate(mesh.uv_sets) if i != mesh.bake_set}
        material = mesh.materials[slot] if 0 <= slot < len(mesh.materials) else None
        result.append((primitive, material, extra))
    if not result and not several:
        raise InputError(path, "no triangles")
    return result


def texture_inside(input_path, reference: str | None, candidates=()) -> tuple[str | None, str | None]:
    """Resolve a material's texture file: (path relative to the input's folder, None) when it is
    an image inside that folder, else (None, why it was not kept).

    ``reference`` is the path the file stores (relative to the input's folder, or absolute);
    ``candidates`` are further spellings to try (FBX keeps a relative and an absolute one).
    '\\' separators are read as '/'."""
    from ..io.images import image_mime

    folder = os.path.realpath(os.path.dirname(os.path.abspath(os.fspath(input_path))))
    spellings = [s for s in (reference, *candidates) if s]
    if not spellings:
        return None, None
    shown = spellings[0]
    for spelling in spellings:
        if "\0" in spelling:
            continue
        text = spelling.replace("\\", "/")
        target = text if os.path.isabs(text) else os.path.join(folder, *text.split("/"))
        try:
            real = os.path.realpath(target, strict=True)
        except (OSError, ValueError):
            continue
        if not os.path.isfile(real):
            continue
        if os.path.commonpath([folder, real]) != folder:
            return None, f"normal map '{shown}' (outside the input's folder)"
        try:
            with open(real, "rb") as handle:
                head = handle.read(1 << 20)
        except OSError:
            return None, f"normal map '{shown}' (cannot be read)"
        if image_mime(head) is None:
            return None, f"normal map '{shown}' (not a PNG, JPEG, WebP, KTX2, AVIF or DDS image)"
        return os.path.relpath(real, folder).replace(os.sep, "/"), None
    return None, f"normal map '{shown}' (file not found)"


def missing_inside(input_path, spellings) -> tuple[str, ...]:
    """The spellings of a texture path (relative to the input's folder, or absolute) that point
    inside that folder at nothing, as '/' separated paths relative to it, sorted."""
    folder = os.path.realpath(os.path.dirname(os.path.abspath(os.fspath(input_path))))
    found = set()
    for spelling in spellings:
        if not spelling or "\0" in spelling:
            continue
        text = spelling.replace("\\", "/")
        target = os.path.normpath(text if os.path.isabs(text) else os.path.join(folder, *text.split("/")))
        try:
            inside = os.path.commonpath([folder, target]) == folder and target != folder
        except ValueError:  # another drive
            continue
        if inside and not os.path.lexists(target):
            found.add(os.path.relpath(target, folder).replace(os.sep, "/"))
    return tuple(sorted(found))


def scene_material(input_path, name: str, reference: str | None, candidates=(), texcoord: int = 0):
    """(SceneMaterial, what was lost or None) for a material and its normal-map reference."""
    relative, problem = texture_inside(input_path, reference, candidates)
    missing = missing_inside(input_path, (reference, *candidates)) if relative is None else ()
    return SceneMaterial(name=name, normal_texture=relative, normal_texcoord=texcoord, missing_textures=missing), problem


def is_trs(matrix: np.ndarray) -> bool:
    """Whether a 4x4 matrix is a translation, rotation and scale (what a glTF node's ``matrix``
    must be): last row (0, 0, 0, 1), columns of the linear part orthogonal (relative 1e-6)."""
    from ..arrays import dot

    if not np.array_equal(matrix[3], [0.0, 0.0, 0.0, 1.0]) or not np.isfinite(matrix).all():
        return False
    columns = [matrix[:3, k] for k in range(3)]
    lengths = [float(np.sqrt(dot(c, c))) for c in columns]
    if min(lengths) == 0.0:
        return False
    return all(abs(float(dot(columns[i], columns[j]))) <= 1e-6 * lengths[i] * lengths[j] for i, j in ((0, 1), (0, 2), (1, 2)))


def reversed_corners(sizes: np.ndarray) -> np.ndarray:
    """The corner order that reverses every polygon's winding (its first corner stays first)."""
    sizes = np.asarray(sizes, dtype=np.int64)
    starts = np.repeat(np.cumsum(sizes) - sizes, sizes)
    local = np.arange(int(sizes.sum())) - starts
    return starts + np.where(local == 0, 0, np.repeat(sizes, sizes) - local)


def transformed(mesh: CornerMesh, matrix: np.ndarray) -> CornerMesh:
    """``mesh`` with a node's (sheared) matrix applied to its vertex data: positions by the
    matrix, normals by the inverse transpose, tangent directions by the linear part, w flipped
    where it mirrors; all renormalized."""
    from dataclasses import replace

    from ..arrays import apply, det3, inverse3, unit

    linear = np.asarray(matrix[:3, :3], dtype=np.float64)
    mirrored = det3(linear) < 0.0
    # a mirror turns front faces into back faces: reverse the winding to keep them in front
    order = reversed_corners(mesh.face_sizes) if mirrored else np.arange(len(mesh.positions))
    positions = apply(linear, mesh.positions[order]) + matrix[:3, 3]
    normals = None if mesh.normals is None else unit(apply(inverse3(linear).T, mesh.normals[order]))
    tangents = None
    if mesh.tangents is not None:
        directions = unit(apply(linear, mesh.tangents[order, :3]))
        tangents = np.column_stack([directions, -mesh.tangents[order, 3] if mirrored else mesh.tangents[order, 3]])
    uv_sets = [(name, uv[order]) for name, uv in mesh.uv_sets]
    return replace(mesh, positions=positions, normals=normals, tangents=tangents, uv_sets=uv_sets)


def build_scene(path, fmt: str, meshes: dict, nodes: list, materials: list) -> Asset:
    """The Asset of a scene file.

    meshes : {key: CornerMesh}; nodes : [(name, 4x4 matrix or None, mesh key)], in file order;
    materials : [(name, normal-map reference or None, further spellings of it[, why the reader
    could not keep it[, the image's bytes when the file holds them]])], indexed by
    ``CornerMesh.materials``. Meshes are numbered in the order nodes first draw them; a mesh
    without triangles (and its nodes) is left out, and a file without any is an InputError."""
    from ..mesh import Scene, SceneNode

    texcoords: dict[int, int] = {}
    for mesh in meshes.values():
        for slot in mesh.materials:
            if slot is not None:
                texcoords.setdefault(slot, mesh.bake_set)
    resolved = []
    for k, (name, reference, candidates, *known) in enumerate(materials):
        material, problem = scene_material(path, name, reference, candidates, texcoords.get(k, 0))
        if len(known) > 1 and known[1] is not None:  # the image's bytes, from inside the file
            material = SceneMaterial(name=name, normal_texcoord=texcoords.get(k, 0), normal_image=known[1])
        resolved.append((material, known[0] if known else problem))

    # A node whose matrix glTF cannot hold (shear from a non-uniform scale above a rotation) gets
    # its own copy of the mesh with the matrix applied to the vertices, and no matrix.
    meshes = dict(meshes)
    placed = []
    for k, (name, matrix, key) in enumerate(nodes):
        if matrix is not None and key in meshes and not is_trs(matrix):
            meshes[("baked", k)] = transformed(meshes[key], matrix)
            name, matrix, key = name, None, ("baked", k)
        placed.append((name, matrix, key))
    nodes = placed
    order = []
    for _, _, key in nodes:
        if key in meshes and key not in order:
            order.append(key)
    several = len(order) > 1
    primitives, primitive_material, attributes, scene_meshes, mesh_of = [], [], [], [], {}
    for key in order:
        mesh = meshes[key]
        made = primitives_of(path, len(scene_meshes), mesh, several)
        if not made:
            continue
        indices = []
        for primitive, material, extra in made:
            problem = None if material is None else resolved[material][1]
            if problem is not None:
                primitive = primitive.with_(stats=primitive.stats.with_(lost=(*primitive.stats.lost, problem)))
            indices.append(len(primitives))
            primitives.append(primitive)
            primitive_material.append(material)
            attributes.append(extra)
        mesh_of[key] = len(scene_meshes)
        scene_meshes.append((mesh.name, indices))
    if not primitives:
        raise InputError(path, "no triangles")
    scene_nodes = [SceneNode(name=name, matrix=matrix, mesh=mesh_of[key]) for name, matrix, key in nodes if key in mesh_of]
    scene = Scene(
        meshes=scene_meshes,
        nodes=scene_nodes,
        materials=[material for material, _ in resolved],
        primitive_material=primitive_material,
        attributes=attributes,
    )
    return Asset(path=os.fspath(path), primitives=primitives, gltf=None, format=fmt, scene=scene)
