"""The fresh glTF document of a scene file (FBX, USD): nodes, meshes, materials, normal maps.

Called by :func:`tangentbake.gltf.writer.write_asset` for an Asset with a
:class:`~tangentbake.mesh.Scene`. Each scene node becomes a glTF node (a flat list under the
scene, each with its world matrix, the conversion to metres and +Y up included); each scene mesh
a glTF mesh whose primitives are the baked ones; each material a glTF material named as in the
file, with ``normalTexture`` where the reader found the normal map inside the input's folder.
The image is embedded in a GLB, or copied beside a .gltf under the same relative path (only
into the output's folder, as images of a glTF input are) and referenced by a relative URI.
"""

from __future__ import annotations

import os
import urllib.parse
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError, one_line
from ..mesh import Asset, Primitive

FLOAT = 5126


def add_scene(
    builder,
    asset: Asset,
    primitives: list[Primitive],
    kind: str,
    out_path: Path,
    *,
    patch_primitive,
    copy_destination,
    image_mime,
) -> list:
    """Fill ``builder.json`` with the asset's scene; returns the image copies to make, as
    ``(source, destination, folders)`` (empty for GLB, where images are embedded).

    The writer passes its own primitive patcher, image-copy planner and image sniffer (this
    module is the writer's helper and does not import it back)."""
    scene = asset.scene
    tree = builder.json
    folder = os.path.dirname(os.path.abspath(asset.path))
    images: dict[str, int] = {}
    copies = []
    out_dir = os.path.realpath(out_path.parent)
    out_real = os.path.join(out_dir, out_path.name)
    finals = {out_real, os.path.join(out_dir, out_path.with_suffix(".bin").name)}

    def image_of(relative: str) -> int:
        if relative in images:
            return images[relative]
        source = Path(folder, *relative.split("/"))
        image: dict = {}
        if kind == ".glb":
            try:
                data = source.read_bytes()
            except OSError as error:
                raise InputError(asset.path, f"image file '{relative}' cannot be read ({error.strerror or error})") from None
            mime = image_mime(data)
            if mime is None:
                raise InputError(asset.path, f"image file '{relative}' holds no complete image header; cannot embed it")
            image["bufferView"] = builder.add_view(data)
            image["mimeType"] = mime
        else:
            uri = urllib.parse.quote(relative)
            destination, folders = copy_destination(out_dir, relative, uri, out_path)
            if str(destination) in finals:
                raise OutputError(one_line(f"{out_path}: image '{relative}' names a file the output itself writes"))
            image["uri"] = uri
            if not (destination.exists() and os.path.samefile(destination, source)):
                copies.append((source, destination, folders))
        tree.setdefault("images", []).append(image)
        tree.setdefault("textures", []).append({"source": len(tree["images"]) - 1})
        images[relative] = len(tree["textures"]) - 1
        return images[relative]

    def embedded(data: bytes) -> int:
        """An image the input file itself held (a .usdz's): a buffer view of a GLB, a data: URI
        of a .gltf (there is no file to copy)."""
        import base64

        mime = image_mime(data)
        if mime is None:
            raise InputError(asset.path, "an image inside the file holds no complete image header")
        if kind == ".glb":
            image = {"bufferView": builder.add_view(data), "mimeType": mime}
        else:
            image = {"uri": f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"}
        tree.setdefault("images", []).append(image)
        tree.setdefault("textures", []).append({"source": len(tree["images"]) - 1})
        return len(tree["textures"]) - 1

    used = sorted({m for m in scene.primitive_material if m is not None})
    material_index = {}
    for m in used:
        material = scene.materials[m]
        entry: dict = {"name": material.name} if material.name else {}
        if material.normal_texture is not None or material.normal_image is not None:
            if material.normal_image is not None:
                reference = {"index": embedded(material.normal_image)}
            else:
                reference = {"index": image_of(material.normal_texture)}
            if material.normal_texcoord:
                reference["texCoord"] = material.normal_texcoord
            entry["normalTexture"] = reference
        material_index[m] = len(tree.setdefault("materials", []))
        tree["materials"].append(entry)

    tree["meshes"] = []
    for name, indices in scene.meshes:
        targets = []
        for i in indices:
            primitive = primitives[i]
            target: dict = {"attributes": {}}
            patch_primitive(builder, None, target, primitive, {"faces": True, "normals": True, "uvs": True, "tangents": True})
            for semantic, values in scene.attributes[i].items():
                target["attributes"][semantic] = builder.add_accessor(
                    np.asarray(values)[primitive.source_vertex], FLOAT, what=f"{primitive.name} {semantic}"
                )
            if scene.primitive_material[i] is not None:
                target["material"] = material_index[scene.primitive_material[i]]
            targets.append(target)
        tree["meshes"].append({"name": name, "primitives": targets} if name else {"primitives": targets})

    tree["nodes"] = []
    for node in scene.nodes:
        entry = {"mesh": node.mesh}
        if node.name:
            entry["name"] = node.name
        if node.matrix is not None and not np.array_equal(node.matrix, np.eye(4)):
            entry["matrix"] = [float(x) for x in np.asarray(node.matrix, dtype=np.float64).T.reshape(-1)]
        tree["nodes"].append(entry)
    tree["scene"] = 0
    tree["scenes"] = [{"nodes": list(range(len(tree["nodes"])))}]
    return copies
