"""Read FBX (binary and ASCII) with the ``ufbx`` bindings, keeping what the file holds.

Kept: per-corner positions, the file's normals (hard edges stay hard), every UV set
(TEXCOORD_0..n), the tangents and bitangents stored for the UV set the normal map samples (w from
the bitangent by glTF's rule), one primitive per material with the material's normal-map image,
and every node that draws a mesh with its geometry-to-world transform. A mesh drawn by several
nodes with the same materials is read once. ufbx converts the scene to glTF's axes (+Y up,
right-handed) and to metres in the root transform only (``SpaceConversion.TRANSFORM_ROOT``), so
vertex data stays as stored and each node's matrix carries the conversion.

Reported as lost (the summary's ``lost``): vertex colours, skin weights, blend shapes, tangents of
UV sets other than the normal map's, and normal maps outside the input's folder (a normal map
the FBX embeds is used where no file is found beside it). Animation is not read.

ufbx's Python wrappers point into the scene's memory and crash the process when touched after
the scene is freed, and when the garbage collector traverses them. So the file is read in a
child process (``_reader_child.py``, with the garbage collector off, ending with ``os._exit``)
that copies everything into numpy arrays and plain values; a crash or a read longer than
``TANGENTBAKE_FBX_TIMEOUT`` seconds (default 60) is an :class:`InputError` for this file.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np

from ..errors import InputError, MissingDependency
from ..io.images import image_mime
from ..mesh import Asset
from .scene import CornerMesh, build_scene, tangent_sign, texture_inside


def read_fbx(path) -> Asset:
    """An FBX file as an Asset with a :class:`~tangentbake.mesh.Scene`; every failure is one
    :class:`InputError`."""
    from .load import FBX_TIMEOUT_VARIABLE, run_reader

    path = os.fspath(path)
    if importlib.util.find_spec("ufbx") is None:
        raise MissingDependency("ufbx", "reading .fbx files")
    payload = run_reader(path, "ufbx", FBX_TIMEOUT_VARIABLE)
    if payload[0] == "error":
        _, kind, text = payload
        raise InputError(path, f"cannot parse FBX: {text}" if text else f"cannot parse FBX: {kind}")
    return _asset(path, payload[1])


def _asset(path: str, data: dict) -> Asset:
    material_keys = list(data["materials"])
    material_index = {key: i for i, key in enumerate(material_keys)}
    corner_meshes = {}
    for key, raw in data["meshes"].items():
        order = raw["order"]

        def corners(attribute):
            """An attribute's value at each corner, corners in face order."""
            values, indices = attribute
            return values[indices[order]]

        if raw["positions"] is None:
            raise InputError(path, f"mesh '{raw['name']}' has no vertex positions")
        normals = None if raw["normals"] is None else corners(raw["normals"])
        # the UV set the normal map samples (by name), else the first
        names = [name for name, _ in raw["uv_sets"]]
        bake_set = 0
        for slot in raw["slots"]:
            normal = data["materials"][slot]["normal"]
            if normal is not None and normal[3] in names:
                bake_set = names.index(normal[3])
                break
        uv_sets = []
        for name, attribute in raw["uv_sets"]:
            uv = corners(attribute)
            uv_sets.append((name, np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])))
        lost = []
        if raw["colour_sets"]:
            lost.append(f"vertex colours ({raw['colour_sets']} sets)")
        if raw["skinned"]:
            lost.append("skin weights")
        if raw["blend_shapes"]:
            lost.append("blend shapes")
        tangents = None
        for k, (tangent, bitangent) in enumerate(raw["frames"]):
            if tangent is None:
                continue
            name = raw["uv_sets"][k][0]
            if k != bake_set:
                lost.append(f"tangents of UV set '{name}' (glTF holds one TANGENT, for the normal map's set)")
            elif bitangent is None or normals is None:
                lost.append(
                    f"tangents of UV set '{name}' (no {'bitangents' if normals is not None else 'normals'} to give their handedness)"
                )
            else:
                tangent, bitangent = corners(tangent), corners(bitangent)
                tangents = np.column_stack([tangent, tangent_sign(normals, tangent, bitangent)])
        corner_meshes[key] = CornerMesh(
            name=raw["name"],
            positions=corners(raw["positions"]),
            normals=normals,
            uv_sets=uv_sets,
            bake_set=bake_set,
            tangents=tangents,
            face_sizes=raw["sizes"],
            face_material=raw["face_material"],
            materials=[material_index[slot] for slot in raw["slots"]],
            lost=lost,
        )
    materials = []
    for key in material_keys:
        entry = data["materials"][key]
        relative, absolute, resolved, _, content = entry["normal"] or (None, None, None, None, b"")
        if content and texture_inside(path, relative, (absolute, resolved))[0] is None and image_mime(content):
            # no such file beside the FBX, but the FBX embeds the image: use its bytes
            materials.append((entry["name"], None, (), None, content))
        else:
            materials.append((entry["name"], relative, (absolute, resolved)))
    nodes = [(node["name"], node["matrix"], node["mesh"]) for node in data["nodes"]]
    return build_scene(path, "fbx", corner_meshes, nodes, materials)
