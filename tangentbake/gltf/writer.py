"""Write glTF 2.0 (GLB, or .gltf + .bin) with TANGENT, keeping everything else in the asset.

Two entry points share one assembler:

* :func:`write_asset` patches a source glTF document: baked primitives get new accessors (every
  attribute and morph target gathered through ``source_vertex`` when vertices were split, plus
  TANGENT), everything else (nodes, materials, textures, samplers, animations, skins, extensions,
  extras) is carried over untouched. Accessors that no longer have a user are dropped and the
  rest renumbered, but only when every extension in use is one whose accessor references we know;
  otherwise they are kept (the validator reports them as information, not as a problem).
* the same function builds a fresh document for meshes from other formats (one node and one
  mesh per primitive).

All buffer data ends up in one buffer: the GLB's BIN chunk, or ``<name>.bin`` beside a .gltf.
For GLB, external images are embedded as buffer views; for .gltf they are copied beside the
output when it is written to another folder. Every file is written to a temporary name in the
destination folder and renamed into place, so a failure never leaves a partial file.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import struct
import tempfile
import urllib.parse
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import OutputError
from ..mesh import Asset, Primitive
from .document import COMPONENT_DTYPES, GltfDocument, buffer_view_bytes, quantize, read_accessor, resolve_uri

FLOAT, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TYPE_OF_WIDTH = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}
# Extensions that hold no accessor indices of their own (or whose references we rewrite).
ACCESSOR_SAFE_EXTENSIONS = {
    "KHR_materials_anisotropy", "KHR_materials_clearcoat", "KHR_materials_dispersion",
    "KHR_materials_emissive_strength", "KHR_materials_ior", "KHR_materials_iridescence",
    "KHR_materials_sheen", "KHR_materials_specular", "KHR_materials_transmission",
    "KHR_materials_unlit", "KHR_materials_variants", "KHR_materials_volume",
    "KHR_materials_pbrSpecularGlossiness", "KHR_materials_diffuse_transmission",
    "KHR_texture_transform", "KHR_texture_basisu", "EXT_texture_webp", "EXT_texture_avif",
    "KHR_lights_punctual", "KHR_mesh_quantization", "EXT_mesh_gpu_instancing", "KHR_xmp_json_ld",
    "KHR_animation_pointer", "KHR_node_visibility", "EXT_lights_image_based",
}
MIME_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".webp": "image/webp", ".ktx2": "image/ktx2", ".avif": "image/avif"}


class _Builder:
    """Collects the output JSON and the byte blobs of its buffer views."""

    def __init__(self, tree: dict, views: list[bytes]):
        self.json = tree
        self.views = views  # bytes of bufferViews[i], same order as json['bufferViews']

    def add_view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        view = {"buffer": 0, "byteLength": len(data)}
        if stride:
            view["byteStride"] = stride
        if target:
            view["target"] = target
        self.json.setdefault("bufferViews", []).append(view)
        self.views.append(data)
        return len(self.views) - 1

    def add_accessor(self, values: np.ndarray, component_type: int, *, normalized: bool = False,
                     target: int | None = ARRAY_BUFFER, minmax: bool = False, type_name: str | None = None) -> int:
        """Store values (count, k) or (count,) as a new tightly packed accessor."""
        values = np.asarray(values)
        width = 1 if values.ndim == 1 else values.shape[1]
        dtype = COMPONENT_DTYPES[component_type]
        if dtype.kind == "f":
            stored = values.astype(dtype)
        elif normalized and values.dtype.kind == "f":
            stored = quantize(values, dtype)
        else:
            stored = values.astype(dtype)
        stored = stored.reshape(len(stored), width)
        element = dtype.itemsize * width
        stride = None
        if target == ARRAY_BUFFER and element % 4:
            # glTF 3.6.2.4: vertex attribute elements start on 4-byte boundaries.
            stride = element + (-element) % 4
            padded = np.zeros((len(stored), stride), dtype=np.uint8)
            padded[:, :element] = stored.view(np.uint8).reshape(len(stored), element)
            data = padded.tobytes()
        else:
            data = np.ascontiguousarray(stored).tobytes()
        view = self.add_view(data, target, stride)
        accessor = {"bufferView": view, "componentType": component_type, "count": int(len(stored)),
                    "type": type_name or TYPE_OF_WIDTH[width]}
        if normalized:
            accessor["normalized"] = True
        if minmax:
            kind = float if dtype.kind == "f" else int
            accessor["min"] = [kind(x) for x in stored.min(axis=0)] if len(stored) else [0] * width
            accessor["max"] = [kind(x) for x in stored.max(axis=0)] if len(stored) else [0] * width
        self.json.setdefault("accessors", []).append(accessor)
        return len(self.json["accessors"]) - 1


def _indices_type(vertex_count: int) -> int:
    return UNSIGNED_SHORT if vertex_count <= 65535 else UNSIGNED_INT


def _regather(builder: _Builder, document: GltfDocument, accessor_index: int, source_vertex: np.ndarray) -> int:
    """A new accessor holding accessor ``accessor_index`` gathered through source_vertex, same encoding."""
    original = document.json["accessors"][accessor_index]
    values = read_accessor(document, accessor_index, normalize=False)
    gathered = values[source_vertex]
    return builder.add_accessor(
        gathered, original["componentType"], normalized=bool(original.get("normalized")),
        minmax="min" in original or "max" in original, type_name=original["type"],
    )


def _patch_primitive(builder: _Builder, document: GltfDocument | None, target: dict, primitive: Primitive, changed: dict) -> None:
    """Point ``target`` (a primitive's JSON) at new accessors for ``primitive``.

    changed: which of 'normals', 'uvs', 'tangents', 'faces' must be written from the Primitive.
    Attributes the tangent stage did not compute (and morph targets) are gathered from their
    source accessors through ``source_vertex``, in their original encoding, when vertices moved.
    """
    attributes = target.setdefault("attributes", {})
    source = dict(attributes)
    if document is None:
        identity = False
    else:
        n_source = document.json["accessors"][source["POSITION"]]["count"]
        identity = primitive.vertex_count == n_source and np.array_equal(primitive.source_vertex, np.arange(n_source))
    computed = {
        "POSITION": "positions",
        "NORMAL": "normals",
        f"TEXCOORD_{primitive.texcoord or 0}": "uvs",
        "TANGENT": "tangents",
    }
    for semantic, field in computed.items():
        value = getattr(primitive, field)
        if value is None:
            continue
        if document is None or changed.get(field) or semantic not in source:
            attributes[semantic] = builder.add_accessor(value, FLOAT, minmax=semantic == "POSITION")
    if not identity and document is not None:
        for semantic, index in source.items():
            if attributes[semantic] == index:
                attributes[semantic] = _regather(builder, document, index, primitive.source_vertex)
        for morph in target.get("targets", []) or []:
            for semantic, index in list(morph.items()):
                morph[semantic] = _regather(builder, document, index, primitive.source_vertex)
        # A compressed copy of the old vertex layout would now disagree with the accessors.
        extensions = target.get("extensions", {})
        extensions.pop("KHR_draco_mesh_compression", None)
        if not extensions:
            target.pop("extensions", None)
    if document is None or not identity or changed.get("faces") or target.get("mode", 4) != 4:
        plain_list = identity and not primitive.indexed and target.get("mode", 4) == 4
        if not plain_list:
            target["indices"] = builder.add_accessor(
                primitive.faces.ravel(), _indices_type(primitive.vertex_count), target=ELEMENT_ARRAY_BUFFER
            )
        target.pop("mode", None)  # strips and fans were expanded to a triangle list (mode 4)


def _accessor_references(tree: dict):
    """Yield (container, key) for every accessor reference we know how to find."""
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            for key in primitive.get("attributes", {}):
                yield primitive["attributes"], key
            if "indices" in primitive:
                yield primitive, "indices"
            for morph in primitive.get("targets", []) or []:
                for key in morph:
                    yield morph, key
    for skin in tree.get("skins", []):
        if "inverseBindMatrices" in skin:
            yield skin, "inverseBindMatrices"
    for animation in tree.get("animations", []):
        for sampler in animation.get("samplers", []):
            for key in ("input", "output"):
                if key in sampler:
                    yield sampler, key
    for node in tree.get("nodes", []):
        instancing = node.get("extensions", {}).get("EXT_mesh_gpu_instancing", {})
        for key in instancing.get("attributes", {}):
            yield instancing["attributes"], key


def _view_references(node, path=()):
    """Yield (container, key) for every 'bufferView' index anywhere in the JSON tree."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "bufferView" and isinstance(value, int):
                yield node, key
            else:
                yield from _view_references(value)
    elif isinstance(node, list):
        for value in node:
            yield from _view_references(value)


def _collect_garbage(builder: _Builder) -> None:
    tree = builder.json
    used = set(tree.get("extensionsUsed", []) or [])
    accessors = tree.get("accessors", [])
    if accessors and used <= ACCESSOR_SAFE_EXTENSIONS:
        refs = list(_accessor_references(tree))
        keep = sorted({container[key] for container, key in refs})
        renumber = {old: new for new, old in enumerate(keep)}
        tree["accessors"] = [accessors[i] for i in keep]
        for container, key in refs:
            container[key] = renumber[container[key]]
    views = tree.get("bufferViews", [])
    if views:
        refs = list(_view_references({k: v for k, v in tree.items() if k != "bufferViews"}))
        keep = sorted({container[key] for container, key in refs})
        renumber = {old: new for new, old in enumerate(keep)}
        tree["bufferViews"] = [views[i] for i in keep]
        builder.views = [builder.views[i] for i in keep]
        for container, key in refs:
            container[key] = renumber[container[key]]
    for key in ("accessors", "bufferViews"):
        if key in tree and not tree[key]:
            del tree[key]


def _layout(builder: _Builder) -> tuple[list, int]:
    """Lay every buffer view into one buffer, 4-byte aligned, and point the views at it.

    Returns the pieces in order (views are not copied: the file is written piece by piece) and
    the buffer's length.
    """
    parts = []
    offset = 0
    for view, data in zip(builder.json.get("bufferViews", []), builder.views):
        pad = (-offset) % 4
        if pad:
            parts.append(b"\0" * pad)
            offset += pad
        view["buffer"] = 0
        view["byteOffset"] = offset
        view["byteLength"] = len(data)
        if view["byteOffset"] == 0:
            view.pop("byteOffset")
        parts.append(data)
        offset += len(data)
    return parts, offset


def _write_parts(handle, parts) -> None:
    for part in parts:
        handle.write(part)


def _atomic_write(path: Path, write, stack: ExitStack, durable: bool = True) -> Path:
    """Write a file through ``write(handle)`` to a temporary name beside ``path``; return it.

    ``durable``: fsync before it is renamed into place. The batch runner turns this off and
    flushes the whole output folder once instead (batch/manifest.py, sync_filesystem)."""
    handle = tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp", delete=False)
    temporary = Path(handle.name)
    stack.callback(lambda: temporary.unlink(missing_ok=True))
    with handle:
        write(handle)
        handle.flush()
        # NamedTemporaryFile creates 0600; give the output the mode a plain open() would.
        os.fchmod(handle.fileno(), 0o666 & ~_umask())
        if durable:
            os.fsync(handle.fileno())
    return temporary


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fresh_tree() -> dict:
    return {"asset": {"version": "2.0", "generator": f"tangentbake {__version__}"}}


def write_asset(asset: Asset, primitives: list[Primitive], out_path, changed: list[dict], durable: bool = True) -> list[Path]:
    """Write ``primitives`` (the processed primitives of ``asset``) to ``out_path``.

    Every file is written to a temporary name and renamed into place (atomic whatever
    happens); with ``durable`` each is also fsynced before its rename (on disk across a power
    loss when this returns).

    changed[i] says which fields of primitives[i] differ from the source and must be written
    ('normals', 'uvs', 'tangents', 'faces'); a primitive with nothing changed is left as it was.
    Returns the files written.
    """
    out_path = Path(out_path)
    kind = out_path.suffix.lower()
    if kind not in (".glb", ".gltf"):
        raise OutputError(f"{out_path}: the output must end in .glb or .gltf")
    if not out_path.parent.is_dir():
        raise OutputError(f"{out_path}: the output folder does not exist")
    document: GltfDocument | None = asset.gltf
    if document is not None:
        tree = copy.deepcopy(document.json)
        views = [buffer_view_bytes(document, i) for i in range(len(document.list("bufferViews")))]
        builder = _Builder(tree, views)
        for primitive, change in zip(primitives, changed):
            if not any(change.values()):
                continue
            mesh, index = primitive.key
            _patch_primitive(builder, document, tree["meshes"][mesh]["primitives"][index], primitive, change)
    else:
        builder = _Builder(_fresh_tree(), [])
        tree = builder.json
        tree["scene"] = 0
        tree["scenes"] = [{"nodes": list(range(len(primitives)))}]
        tree["nodes"] = []
        tree["meshes"] = []
        for i, primitive in enumerate(primitives):
            label = primitive.name
            target: dict = {"attributes": {}}
            tree["meshes"].append({"name": label, "primitives": [target]})
            tree["nodes"].append({"name": label, "mesh": i})
            _patch_primitive(builder, None, target, primitive, {"faces": True, "normals": True, "uvs": True, "tangents": True})
    _collect_garbage(builder)

    copies: list[tuple[Path, Path]] = []
    images = tree.get("images", [])
    for image in images:
        uri = image.get("uri")
        if document is None or uri is None or uri.startswith("data:"):
            continue
        source = resolve_uri(document, uri, "image")
        if kind == ".glb":
            if not source.is_file():
                raise OutputError(f"{source}: image file not found, cannot embed it in the GLB")
            del image["uri"]
            image["bufferView"] = builder.add_view(source.read_bytes())
            image.setdefault("mimeType", MIME_TYPES.get(source.suffix.lower(), "image/png"))
        else:
            relative = urllib.parse.unquote(urllib.parse.urlsplit(uri).path)
            destination = (out_path.parent / relative).resolve()
            if destination != source.resolve() and source.is_file():
                copies.append((source, destination))

    parts, binary_length = _layout(builder)
    tree.pop("buffers", None)
    bin_path = out_path.with_suffix(".bin")
    if binary_length:
        buffer = {"byteLength": binary_length}
        if kind == ".gltf":
            buffer["uri"] = urllib.parse.quote(bin_path.name)
        tree["buffers"] = [buffer]

    written = []
    with ExitStack() as stack:
        staged: list[tuple[Path, Path]] = []
        if kind == ".glb":
            staged.append((_atomic_write(out_path, lambda h: _write_glb(h, tree, parts, binary_length), stack, durable), out_path))
        else:
            text = json.dumps(tree, indent=2, ensure_ascii=False).encode("utf-8")
            if binary_length:
                staged.append((_atomic_write(bin_path, lambda h: _write_parts(h, parts), stack, durable), bin_path))
            for source, destination in copies:
                destination.parent.mkdir(parents=True, exist_ok=True)
                staged.append((_atomic_write(destination, lambda h, s=source: shutil.copyfileobj(open(s, "rb"), h), stack, durable), destination))
            staged.append((_atomic_write(out_path, lambda h: h.write(text), stack, durable), out_path))
        # The main file is renamed last: until it appears, nothing points at the new sidecars.
        for temporary, final in staged:
            os.replace(temporary, final)
            written.append(final)
    return written


def _write_glb(handle, tree: dict, parts: list, binary_length: int) -> None:
    """GLB 2.0: header, JSON chunk padded with spaces, BIN chunk padded with zeros."""
    text = json.dumps(tree, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    text += b" " * ((-len(text)) % 4)
    padding = (-binary_length) % 4
    total = 12 + 8 + len(text) + (8 + binary_length + padding if binary_length else 0)
    handle.write(struct.pack("<III", 0x46546C67, 2, total))
    handle.write(struct.pack("<II", len(text), 0x4E4F534A))
    handle.write(text)
    if binary_length:
        handle.write(struct.pack("<II", binary_length + padding, 0x004E4942))
        _write_parts(handle, parts)
        handle.write(b"\0" * padding)
