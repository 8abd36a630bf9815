"""The fresh glTF document of a scene file (FBX, USD): nodes, meshes, materials, normal maps.

Used by :func:`tangentbake.gltf.writer.write_asset` for an Asset with a
:class:`~tangentbake.mesh.Scene` (the writer patches each primitive between
:func:`add_materials` and :func:`add_nodes`; this module never imports the writer). Each scene node becomes a glTF node (a flat list under the
scene, each with its world matrix, the conversion to metres and +Y up included); each scene mesh
a glTF mesh whose primitives are the baked ones; each material a glTF material named as in the
file, with ``normalTexture`` where the reader found the normal map inside the input's folder.
The image is embedded in a GLB, or copied beside a .gltf under the same relative path (only
into the output's folder, as images of a glTF input are) and referenced by a relative URI.
"""

from __future__ import annotations

import base64
import errno
import os
import urllib.parse
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError, one_line
from ..io.images import image_mime
from ..mesh import Asset, Primitive, Scene
from .document import inside
from .material import add_image_texture, add_material

FLOAT = 5126


def copy_destination(out_dir: str, relative: str, uri: str, out_path: Path) -> tuple[Path, list[Path]]:
    """Where a .gltf output's copy of the image at ``relative`` goes, and the folders to create.

    Every folder on the way that exists is resolved (symlinks followed) and must lie inside the
    output folder; the rest are created under the resolved one."""
    target = os.path.join(out_dir, *relative.split("/"))
    missing: list[str] = []
    probe = os.path.dirname(target)
    while True:
        try:
            real = os.path.realpath(probe, strict=True)
            break
        except FileNotFoundError:
            missing.append(os.path.basename(probe))
            probe = os.path.dirname(probe)
        except OSError as error:
            loop = " (a symlink loop)" if error.errno == errno.ELOOP else ""
            raise OutputError(
                one_line(f"{out_path}: cannot copy image '{uri}': a folder on its way cannot be resolved{loop}")
            ) from None
    if not os.path.isdir(real) or not inside(real, out_dir):
        raise OutputError(
            one_line(f"{out_path}: image URI '{uri}' would be copied outside the output folder (through a symlink)")
        )
    folders = []
    for name in reversed(missing):
        real = os.path.join(real, name)
        folders.append(Path(real))
    return Path(real) / os.path.basename(target), folders


class _Images:
    """The textures of a scene's normal maps, each file once: embedded in a GLB, or copied beside
    a .gltf (``copies``: (source, destination, folders) to make)."""

    def __init__(self, builder, asset: Asset, kind: str, out_path: Path):
        self.builder, self.asset, self.kind, self.out_path = builder, asset, kind, out_path
        self.folder = os.path.dirname(os.path.abspath(asset.path))
        self.textures: dict[str, int] = {}
        self.copies: list = []
        self.out_dir = os.path.realpath(out_path.parent)
        self.finals = {os.path.join(self.out_dir, out_path.name), os.path.join(self.out_dir, out_path.with_suffix(".bin").name)}

    def of_file(self, relative: str) -> int:
        if relative in self.textures:
            return self.textures[relative]
        source = Path(self.folder, *relative.split("/"))
        image: dict = {}
        if self.kind == ".glb":
            try:
                data = source.read_bytes()
            except OSError as error:
                raise InputError(self.asset.path, f"image file '{relative}' cannot be read ({error.strerror or error})") from None
            mime = image_mime(data)
            if mime is None:
                raise InputError(self.asset.path, f"image file '{relative}' holds no complete image header; cannot embed it")
            image["bufferView"] = self.builder.add_view(data)
            image["mimeType"] = mime
        else:
            uri = urllib.parse.quote(relative)
            destination, folders = copy_destination(self.out_dir, relative, uri, self.out_path)
            if str(destination) in self.finals:
                raise OutputError(one_line(f"{self.out_path}: image '{relative}' names a file the output itself writes"))
            image["uri"] = uri
            if not (destination.exists() and os.path.samefile(destination, source)):
                self.copies.append((source, destination, folders))
        self.textures[relative] = add_image_texture(self.builder.json, image)
        return self.textures[relative]

    def embedded(self, data: bytes) -> int:
        """An image the input file itself held (a .usdz's): a buffer view of a GLB, a data: URI
        of a .gltf (there is no file to copy)."""
        mime = image_mime(data)
        if mime is None:
            raise InputError(self.asset.path, "an image inside the file holds no complete image header")
        if self.kind == ".glb":
            image = {"bufferView": self.builder.add_view(data), "mimeType": mime}
        else:
            image = {"uri": f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"}
        return add_image_texture(self.builder.json, image)


def add_materials(builder, asset: Asset, kind: str, out_path: Path) -> tuple[dict, list]:
    """The materials the scene's primitives use, with their normal maps, into ``builder.json``:
    (scene material index -> glTF material index, the image copies to make as ``(source,
    destination, folders)``; empty for GLB, where images are embedded)."""
    scene = asset.scene
    images = _Images(builder, asset, kind, out_path)
    material_index = {}
    for m in sorted({m for m in scene.primitive_material if m is not None}):
        material = scene.materials[m]
        entry: dict = {"name": material.name} if material.name else {}
        if material.normal_texture is not None or material.normal_image is not None:
            if material.normal_image is not None:
                reference = {"index": images.embedded(material.normal_image)}
            else:
                reference = {"index": images.of_file(material.normal_texture)}
            if material.normal_texcoord:
                reference["texCoord"] = material.normal_texcoord
            entry["normalTexture"] = reference
        material_index[m] = add_material(builder.json, entry)
    return material_index, images.copies


def add_primitive_extras(builder, scene: Scene, i: int, primitive: Primitive, target: dict, material_index: dict) -> None:
    """The further attributes (UV sets, colours) and the material of scene primitive ``i`` on its
    glTF primitive ``target`` (after the writer wrote its geometry)."""
    for semantic, values in scene.attributes[i].items():
        target["attributes"][semantic] = builder.add_accessor(
            np.asarray(values)[primitive.source_vertex], FLOAT, what=f"{primitive.name} {semantic}"
        )
    if scene.primitive_material[i] is not None:
        target["material"] = material_index[scene.primitive_material[i]]


def add_nodes(tree: dict, scene: Scene) -> None:
    """The scene's nodes (each with its world matrix) under the one glTF scene."""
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
