"""Write glTF 2.0 (GLB, or .gltf + .bin) with TANGENT, keeping everything else in the asset.

Two entry points share one assembler:

* :func:`write_asset` patches a source glTF document: baked primitives get new accessors (every
  attribute and morph target gathered through ``source_vertex`` when vertices were split, plus
  TANGENT), everything else (nodes, materials, textures, samplers, animations, skins, extensions,
  extras) is carried over untouched. Accessors that no longer have a user are dropped and the
  rest renumbered, but only when every extension in use is one whose accessor references we know;
  otherwise they are kept (the validator reports them as information, not as a problem).
* the same function builds a fresh document for meshes from other formats (one node and one
  mesh per primitive; FBX and USD scenes keep their nodes, meshes and materials,
  ``gltf/scene.py``).

All buffer data ends up in one buffer: the GLB's BIN chunk, or ``<name>.bin`` beside a .gltf.
For GLB, external and data: URI images are embedded as buffer views; for .gltf they are copied
beside the output when it is written to another folder, under their relative path as
:func:`~tangentbake.gltf.document.uri_relative_path` normalizes it, and only if every folder on
the way (symlinks resolved) stays inside the output folder. Every file is written to a
temporary name in the destination folder and renamed into place, so a failure never leaves a
partial file; a file system refusal (read-only folder, name too long, disk full) is one
:class:`OutputError`. Floats that do not fit float32 are refused rather than written as inf.

Damage the input already had (tangentbake/gltf/repair.py): what can be recomputed without loss
is written right (accessor bounds, buffer view targets, image media types); what cannot is
returned as *carried* findings, and ``strict`` refuses to write an output that would carry a
validator error. Images the input names but that are missing are one error naming them all, or
with ``allow_missing`` are dropped from the output and reported as carried.
"""

from __future__ import annotations

import copy
import errno
import json
import os
import shutil
import struct
import urllib.parse
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from .. import __version__
from ..arrays import column_bounds
from ..errors import InputError, InternalError, OutputError, one_line
from ..formats import GLTF_SUFFIXES
from ..io.files import AtomicFiles, write_failure
from ..io.images import image_mime
from ..mesh import Asset, Primitive
from . import compressed_writer, compression, repair
from . import material as material_view
from .document import (
    COMPONENT_DTYPES,
    GltfDocument,
    buffer_view_bytes,
    check_unchanged,
    mapped_source,
    quantize,
    read_accessor,
    resolve_uri,
    uri_relative_path,
)
from .scene import add_materials, add_nodes, add_primitive_extras, copy_destination

FLOAT, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
TYPE_OF_WIDTH = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4"}
# Extensions that hold no accessor indices of their own (or whose references we rewrite).
ACCESSOR_SAFE_EXTENSIONS = {
    "KHR_materials_anisotropy",
    "KHR_materials_clearcoat",
    "KHR_materials_dispersion",
    "KHR_materials_emissive_strength",
    "KHR_materials_ior",
    "KHR_materials_iridescence",
    "KHR_materials_sheen",
    "KHR_materials_specular",
    "KHR_materials_transmission",
    "KHR_materials_unlit",
    "KHR_materials_variants",
    "KHR_materials_volume",
    "KHR_materials_pbrSpecularGlossiness",
    "KHR_materials_diffuse_transmission",
    "KHR_texture_transform",
    "KHR_texture_basisu",
    "EXT_texture_webp",
    "EXT_texture_avif",
    "KHR_lights_punctual",
    "KHR_mesh_quantization",
    "EXT_mesh_gpu_instancing",
    "KHR_xmp_json_ld",
    "KHR_animation_pointer",
    "KHR_node_visibility",
    "EXT_lights_image_based",
    compression.DRACO,
    *compression.MESHOPT_EXTENSIONS,
}
# Extensions whose buffer view references we know (the accessor-safe ones hold none but Draco's,
# which _view_references follows; meshopt's reference buffers, which the layout rewrites).
VIEW_SAFE_EXTENSIONS = ACCESSOR_SAFE_EXTENSIONS
COMPRESSION_EXTENSIONS = (compression.DRACO, *compression.MESHOPT_EXTENSIONS)


class _Builder:
    """Collects the output JSON and the byte blobs of its buffer views."""

    def __init__(self, tree: dict, views: list[bytes], source_path):
        self.json = tree
        self.views = views  # bytes of bufferViews[i], same order as json['bufferViews']
        self.source_path = source_path  # the input, named by errors about its values
        # Per view: (meshopt extension name, its object, compressed bytes) of an input view kept
        # unchanged, else None; and the stream a view is written as (its extension object, bytes).
        self.origins: list = [None] * len(views)
        self.compressed: list = [None] * len(views)

    def add_view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        view = {"buffer": 0, "byteLength": len(data)}
        if stride:
            view["byteStride"] = stride
        if target:
            view["target"] = target
        self.json.setdefault("bufferViews", []).append(view)
        self.views.append(data)
        self.origins.append(None)
        self.compressed.append(None)
        return len(self.views) - 1

    def add_accessor(
        self,
        values: np.ndarray,
        component_type: int,
        *,
        normalized: bool = False,
        target: int | None = ARRAY_BUFFER,
        minmax: bool = False,
        type_name: str | None = None,
        what: str = "an accessor",
    ) -> int:
        """Store values (count, k) or (count,) as a new tightly packed accessor.

        Finite floats that overflow float32 are an InputError naming ``what``, never an inf."""
        values = np.asarray(values)
        width = 1 if values.ndim == 1 else values.shape[1]
        dtype = COMPONENT_DTYPES[component_type]
        if dtype.kind == "f":
            with np.errstate(over="ignore", invalid="ignore"):
                stored = values.astype(dtype)
            overflow = ~np.isfinite(stored) & np.isfinite(values)
            if overflow.any():
                largest = float(np.max(np.abs(values[overflow])))
                raise InputError(
                    self.source_path,
                    f"{what} holds {int(np.count_nonzero(overflow))} values beyond the float32 "
                    f"range (largest magnitude {largest:.6g}); glTF stores them as float32",
                )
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
        accessor = {
            "bufferView": view,
            "componentType": component_type,
            "count": int(len(stored)),
            "type": type_name or TYPE_OF_WIDTH[width],
        }
        if normalized:
            accessor["normalized"] = True
        if minmax:
            kind = float if dtype.kind == "f" else int
            low, high = column_bounds(stored) if len(stored) else ([0] * width, [0] * width)
            accessor["min"] = [kind(x) for x in low]
            accessor["max"] = [kind(x) for x in high]
        self.json.setdefault("accessors", []).append(accessor)
        return len(self.json["accessors"]) - 1


def _indices_type(vertex_count: int) -> int:
    return UNSIGNED_SHORT if vertex_count <= 65535 else UNSIGNED_INT


def _regather(builder: _Builder, document: GltfDocument, accessor_index: int, source_vertex: np.ndarray, what: str) -> int:
    """A new accessor holding accessor ``accessor_index`` gathered through source_vertex, same encoding."""
    original = document.json["accessors"][accessor_index]
    values = read_accessor(document, accessor_index, normalize=False)
    gathered = values[source_vertex]
    return builder.add_accessor(
        gathered,
        original["componentType"],
        normalized=bool(original.get("normalized")),
        minmax="min" in original or "max" in original,
        type_name=original["type"],
        what=what,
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
            attributes[semantic] = builder.add_accessor(
                value, FLOAT, minmax=semantic == "POSITION", what=f"{primitive.name} {semantic}"
            )
    if not identity and document is not None:
        for semantic, index in source.items():
            if attributes[semantic] == index:
                attributes[semantic] = _regather(
                    builder, document, index, primitive.source_vertex, f"{primitive.name} {semantic}"
                )
        for k, morph in enumerate(target.get("targets", []) or []):
            for semantic, index in list(morph.items()):
                morph[semantic] = _regather(
                    builder, document, index, primitive.source_vertex, f"{primitive.name} morph target {k} {semantic}"
                )
    if document is not None and changed.get("tangents"):
        # New base tangents: each target's TANGENT delta is the bake's, or none (an old delta
        # would be relative to tangents that are gone).
        for k, morph in enumerate(target.get("targets", []) or []):
            delta = primitive.morph_tangents[k] if k < len(primitive.morph_tangents) else None
            if delta is not None:
                morph["TANGENT"] = builder.add_accessor(delta, FLOAT, what=f"{primitive.name} morph target {k} TANGENT")
            else:
                morph.pop("TANGENT", None)
    if not identity and document is not None:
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


def _view_references(tree: dict):
    """Yield (container, key) for every buffer view reference of the core and the known extensions
    (the structure check in document.py made each an index of an existing view)."""
    for accessor in tree.get("accessors", []):
        if "bufferView" in accessor:
            yield accessor, "bufferView"
        sparse = accessor.get("sparse")
        if sparse:
            yield sparse["indices"], "bufferView"
            yield sparse["values"], "bufferView"
    for image in material_view.images_of(tree):
        if "bufferView" in image:
            yield image, "bufferView"
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            draco = primitive.get("extensions", {}).get("KHR_draco_mesh_compression")
            if draco is not None:
                yield draco, "bufferView"


def _collect_garbage(builder: _Builder) -> None:
    """Drop accessors and buffer views nothing uses and renumber the rest, but only when every
    extension in use is one whose references we know (else an unknown one could lose its data)."""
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
    if views and used <= VIEW_SAFE_EXTENSIONS:
        refs = list(_view_references(tree))
        keep = sorted({container[key] for container, key in refs})
        renumber = {old: new for new, old in enumerate(keep)}
        tree["bufferViews"] = [views[i] for i in keep]
        builder.views = [builder.views[i] for i in keep]
        builder.origins = [builder.origins[i] for i in keep]
        builder.compressed = [builder.compressed[i] for i in keep]
        for container, key in refs:
            container[key] = renumber[container[key]]
    for key in ("accessors", "bufferViews"):
        if key in tree and not tree[key]:
            del tree[key]


def _layout(builder: _Builder) -> tuple[list, int, int]:
    """Lay every buffer view into one buffer, 4-byte aligned, and point the views at it; a
    meshopt-compressed view gets its stream in that buffer and its uncompressed address in the
    fallback buffer (buffer 1, which holds no data).

    Returns the pieces in order (views are not copied: the file is written piece by piece), the
    buffer's length and the fallback buffer's.
    """
    parts = []
    offset = 0
    fallback = 0
    for view, data, stream in zip(builder.json.get("bufferViews", []), builder.views, builder.compressed):
        pad = (-offset) % 4
        if pad:
            parts.append(b"\0" * pad)
            offset += pad
        if stream is None:
            view["buffer"] = 0
            view["byteOffset"] = offset
            view["byteLength"] = len(data)
            parts.append(data)
            offset += len(data)
        else:
            name, extension, encoded = stream
            fallback += (-fallback) % 4
            view["buffer"] = 1
            view["byteOffset"] = fallback
            view["byteLength"] = len(data)
            fallback += len(data)
            extension = {"buffer": 0, "byteOffset": offset, "byteLength": len(encoded), **extension}
            view.setdefault("extensions", {})[name] = extension
            parts.append(encoded)
            offset += len(encoded)
        if view["byteOffset"] == 0:
            view.pop("byteOffset")
    return parts, offset, fallback


def _write_parts(handle, parts) -> None:
    """Write the parts in order. A part that is the input's own bytes, mapped (document.py's
    _file_bytes), is copied from the input file by the kernel (sendfile), without mapping its
    pages into this process again (release_mapped_pages' reason: the input does not count
    twice beside the output's arrays) or copying them through it; where the kernel cannot, it
    is written as any other part. A mapped input rewritten in place meanwhile is an InputError
    (document.check_unchanged), checked before and after its bytes are copied."""
    for part in parts:
        source = mapped_source(part)
        if source is not None:
            check_unchanged(part.obj)
        if source is None or not len(part) or not _sent(handle, part, *source):
            handle.write(part)
        if source is not None:
            check_unchanged(part.obj)


def _sent(handle, part, descriptor: int, offset: int) -> bool:
    """Whether sendfile copied the part's bytes from the input file into ``handle`` at its
    position (False if it copied nothing: not a file sendfile writes to)."""
    try:
        out = handle.fileno()
    except (OSError, ValueError):  # an in-memory handle
        return False
    handle.flush()
    position, done = handle.tell(), 0
    while done < len(part):
        try:
            sent = os.sendfile(out, descriptor, offset + done, len(part) - done)
        except OSError:
            if done:  # part of it copied: a real failure of the output
                raise
            return False  # a kernel that cannot copy between these two (macOS copies only to sockets)
        if sent == 0:
            if done:
                check_unchanged(part.obj)  # the input made shorter meanwhile: named as such
                raise OSError(errno.EIO, "the input ended before its mapped length")
            return False
        done += sent
    handle.seek(position + done)
    return True


def _fresh_tree() -> dict:
    return {"asset": {"version": "2.0", "generator": f"tangentbake {__version__}"}}


def _name_fits(path: Path) -> None:
    """Refuse a name the output folder's file system cannot hold, before anything is written."""
    try:
        limit = os.pathconf(path.parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        return
    if limit and len(os.fsencode(path.name)) > limit:
        raise OutputError(
            one_line(
                f"{path}: cannot write (the file name is {len(os.fsencode(path.name))} bytes; the file system allows {limit})"
            )
        )


def _place_images(
    builder: _Builder, document: GltfDocument | None, kind: str, out_path: Path, finals: set, inputs: int, found: list
) -> list[tuple[Path, Path, list[Path]]]:
    """Embed (GLB) or plan the copies (.gltf) of the document's images (the first ``inputs`` of
    the output's: those of the input): (source, destination, folders). In a .gltf, a data: URI
    gets the media type of its bytes and bytes that are no image are added to ``found``."""
    copies: list[tuple[Path, Path, list[Path]]] = []
    if document is None:
        return copies
    out_dir = os.path.realpath(out_path.parent)
    planned: set[str] = set()
    for index, image in enumerate(material_view.images_of(builder.json)[:inputs]):
        uri = image.get("uri")
        if uri is None:
            continue
        what = f"image {index}"
        if uri.startswith("data:") and kind != ".glb":
            repair.repair_data_uri(image, index, image_mime, found)
            continue
        entry = material_view.entry_source(document, image, index, what)  # its URI resolves against the input
        if entry.kind == "data":  # a data: URI inside a GLB is legal but the validator warns: embed it
            _embed(builder, document, image, entry.data, f"{what} (a data: URI)")
            found.extend(repair.image_findings(entry.data, f"/images/{index}", f"{what} (a data: URI)"))
            continue
        source = entry.path
        if not source.is_file():  # only with allow_missing where images could not be dropped
            continue
        if kind == ".glb":
            data = entry.read(document, what)
            _embed(builder, document, image, data, f"{what} file '{source.name}'")
            found.extend(repair.image_findings(data, f"/images/{index}", f"{what} file '{source.name}'"))
            continue
        data = entry.read(document, what)
        repair.repair_declared_mime(image, image_mime(data))
        found.extend(repair.image_findings(data, f"/images/{index}", f"image {index} file '{source.name}'"))
        destination, folders = copy_destination(out_dir, uri_relative_path(document, uri, what), uri, out_path)
        if str(destination) in finals:
            raise OutputError(one_line(f"{out_path}: image URI '{uri}' names a file the output itself writes"))
        if str(destination) in planned:
            continue  # the same file again
        if destination.exists() and os.path.samefile(destination, source):
            continue
        planned.add(str(destination))
        copies.append((source, destination, folders))
    return copies


def _embed(builder: _Builder, document: GltfDocument, image: dict, data: bytes, what: str) -> None:
    """Move an image's bytes into a buffer view of the GLB, refusing bytes that are no image."""
    mime = image_mime(data)
    if mime is None:
        raise InputError(
            document.path,
            f"{what} holds no complete PNG, JPEG, WebP, KTX2, AVIF or DDS header ({len(data)} bytes); cannot embed it in the GLB",
        )
    del image["uri"]
    image["bufferView"] = builder.add_view(data)
    image["mimeType"] = mime  # required for a buffer view image; a declared one may be wrong


def _link_normal_map(builder: _Builder, kind: str, out_path: Path, map_path, primitives: list[Primitive]) -> None:
    """Make the PNG at ``map_path`` the normalTexture of every primitive written: embedded in a
    GLB, named by a URI relative to a .gltf (the caller checked it lies inside the output's
    folder). A material that had a normal map keeps its textureInfo's texCoord and
    KHR_texture_transform (the map was baked through them) and loses its scale (a baked map is
    meant at full strength); a primitive without a material gets a new one."""
    tree = builder.json
    data = Path(map_path).read_bytes()
    mime = image_mime(data)
    if mime != "image/png":
        raise OutputError(one_line(f"{map_path}: a glTF normal map must be a PNG"))
    image: dict = {"name": Path(map_path).stem}
    if kind == ".glb":
        image.update(bufferView=builder.add_view(data), mimeType=mime)
    else:
        relative = os.path.relpath(os.path.realpath(map_path), os.path.realpath(out_path.parent))
        image["uri"] = urllib.parse.quote(relative.replace(os.sep, "/"))
    texture = material_view.add_image_texture(tree, image)
    texcoords = {}
    for primitive in primitives:
        if primitive.key is not None and primitive.texcoord:
            texcoords[primitive.key] = primitive.texcoord
    created = None
    for mesh_index, mesh in enumerate(tree.get("meshes", [])):
        for index, target in enumerate(mesh.get("primitives", [])):
            material = material_view.material_of(tree, target)
            if material is not None:
                info = dict(material_view.texture_info(material, material_view.NORMAL_SLOT) or {})
                info.pop("scale", None)
                info["index"] = texture
                material["normalTexture"] = info
                continue
            if created is None:
                reference = {"index": texture}
                texcoord = texcoords.get((mesh_index, index), 0)
                if texcoord:
                    reference["texCoord"] = texcoord
                created = material_view.add_material(tree, {"name": "bake-map", "normalTexture": reference})
            target["material"] = created


def _missing_images(builder: _Builder, document: GltfDocument, kind: str, allow_missing: bool, found: list) -> None:
    """Every image the input names whose file is missing: one InputError naming them all, or with
    ``allow_missing`` dropped from the output (carried GLTF_RESOURCE_MISSING warnings; where an
    extension could hold image indices they are kept instead in a .gltf, carried as IO_ERROR).
    An image with neither a uri nor a bufferView holds nothing: dropped the same way (a carried
    ONE_OF_MISMATCH warning), or kept and carried as the error it is where images cannot be
    dropped. Pointers of dropped images are the input's."""
    tree = builder.json
    images = material_view.images_of(tree)
    missing = repair.missing_images(document, images, resolve_uri)
    views = tree.get("bufferViews", [])
    empty = [
        index
        for index, image in enumerate(images)
        if "uri" not in image and ("bufferView" not in image or views[image["bufferView"]]["byteLength"] == 0)
    ]
    droppable = repair.can_drop_images(tree)
    if missing:
        named = ", ".join(f"image {index} '{urllib.parse.unquote(uri)}'" for index, uri in missing)
        if not allow_missing or (kind == ".glb" and not droppable):
            hint = " (--allow-missing writes the output without them)" if droppable else ""
            raise InputError(document.path, f"{len(missing)} image file(s) it names not found: {named}{hint}")
    for index, uri in missing:
        shown = urllib.parse.unquote(uri)
        if droppable:
            found.append(
                repair.carried(
                    "GLTF_RESOURCE_MISSING",
                    repair.WARNING,
                    f"/images/{index}/uri",
                    f"the input's image {index} file '{shown}' is missing: dropped (the textures that showed it have no source)",
                )
            )
        else:
            found.append(
                repair.carried("IO_ERROR", repair.ERROR, f"/images/{index}/uri", f"image {index} file '{shown}' is missing")
            )
    for index in empty:
        view = images[index].get("bufferView")
        if view is None:
            code, pointer, what = "ONE_OF_MISMATCH", f"/images/{index}", "has neither a uri nor a bufferView"
        else:
            code, pointer, what = "VALUE_NOT_IN_RANGE", f"/bufferViews/{view}/byteLength", f"is an empty buffer view ({view})"
        if droppable:
            message = f"the input's image {index} {what}: dropped (the textures that showed it have no source)"
            found.append(repair.carried(code, repair.WARNING, pointer, message))
        else:
            found.append(repair.carried(code, repair.ERROR, pointer, f"image {index} {what}"))
    if droppable and (missing or empty):
        repair.drop_images(tree, {index for index, _ in missing} | set(empty))


def _refuse_carried_errors(path, found: list) -> None:
    """``strict``: an output that would carry a validator error is not written."""
    errors = [f for f in found if f["severity"] == repair.ERROR]
    if errors:
        listed = "; ".join(f"{f['code']} at {f['pointer']}" for f in errors)
        raise InputError(path, f"the output would carry {len(errors)} validator error(s) from the input (--strict): {listed}")


def write_asset(
    asset: Asset,
    primitives: list[Primitive],
    out_path,
    changed: list[dict],
    durable: bool = True,
    compress: str = "keep",
    normal_map=None,
    *,
    allow_missing: bool = False,
    strict: bool = False,
    carried: list | None = None,
) -> list[Path]:
    """Write ``primitives`` (the processed primitives of ``asset``) to ``out_path``.

    Every file is written to a temporary name and renamed into place (atomic whatever
    happens); with ``durable`` each is also fsynced before its rename (on disk across a power
    loss when this returns).

    changed[i] says which fields of primitives[i] differ from the source and must be written
    ('normals', 'uvs', 'tangents', 'faces'); a primitive with nothing changed is left as it was.
    compress: ``keep`` (the input's geometry compression), ``none``, ``draco`` or ``meshopt``
    (tangentbake/gltf/compressed_writer.py). normal_map: the path of a PNG to make every
    primitive's normalTexture (bake-map's --mesh-out). Returns the files written.

    Damage from the input (tangentbake/gltf/repair.py): what cannot be repaired is appended to
    ``carried`` (dicts: code, severity, pointer, message); ``strict`` refuses (InputError, nothing
    written) when any of them is an error. Images the input names that are missing are one
    InputError naming all of them, or with ``allow_missing`` dropped and carried.
    """
    found: list = [] if carried is None else carried
    out_path = Path(out_path)
    kind = out_path.suffix.lower()
    if kind not in GLTF_SUFFIXES:
        raise OutputError(one_line(f"{out_path}: the output must end in .glb or .gltf"))
    try:
        folder_ok = out_path.parent.is_dir()
    except (OSError, ValueError):
        folder_ok = False
    if not folder_ok:
        raise OutputError(one_line(f"{out_path}: the output folder does not exist"))
    bin_path = out_path.with_suffix(".bin")
    for path in (out_path, bin_path):
        _name_fits(path)
    document: GltfDocument | None = asset.gltf
    mode, meshopt_name = compressed_writer.output_compression(document, compress)
    if document is not None:
        builder = _patched_input(asset, primitives, changed, kind, mode, allow_missing, found)
        scene_copies: list = []
    else:
        builder, scene_copies = _fresh_output(asset, primitives, kind, out_path)
    tree = builder.json
    input_images = len(material_view.images_of(tree))
    if normal_map is not None:
        _link_normal_map(builder, kind, out_path, normal_map, primitives)
    if compress == "none":
        compressed_writer.dequantize(builder)
    if mode == "draco":
        compressed_writer.encode_draco_primitives(builder)
    compressed_writer.update_extensions(builder, mode, meshopt_name)
    _collect_garbage(builder)
    if document is not None:
        _repair_output(builder, found)
    if mode == "meshopt":
        compressed_writer.encode_meshopt_views(builder, meshopt_name)
    out_real = os.path.join(os.path.realpath(out_path.parent), out_path.name)
    finals = {out_real, os.path.join(os.path.dirname(out_real), bin_path.name)}
    copies = _place_images(builder, document, kind, out_path, finals, input_images, found) + scene_copies
    if strict:
        _refuse_carried_errors(asset.path, found)
    parts, binary_length = _buffers(builder, kind, bin_path)
    return _commit(asset, tree, parts, binary_length, copies, kind, out_path, bin_path, durable)


def _patched_input(asset: Asset, primitives, changed, kind: str, mode: str, allow_missing: bool, found: list) -> _Builder:
    """The input's document copied, its damage repaired where it can be, missing images handled,
    its geometry decompressed where needed and the changed primitives patched in."""
    document = asset.gltf
    tree = copy.deepcopy(document.json)
    views = [buffer_view_bytes(document, i) for i in range(len(document.list("bufferViews")))]
    builder = _Builder(tree, views, asset.path)
    repair.repair_asset_strings(tree, found)
    repair.repair_names(tree, found)
    repair.drop_empty_lists(tree)
    _missing_images(builder, document, kind, allow_missing, found)
    touched = {primitive.key for primitive, change in zip(primitives, changed) if any(change.values())}
    compressed_writer.decompress(builder, document, keep_draco=mode == "draco", touched=touched)
    for primitive, change in zip(primitives, changed):
        if not any(change.values()):
            continue
        mesh, index = primitive.key
        _patch_primitive(builder, document, tree["meshes"][mesh]["primitives"][index], primitive, change)
    return builder


EVERYTHING = {"faces": True, "normals": True, "uvs": True, "tangents": True}


def _fresh_output(asset: Asset, primitives, kind: str, out_path: Path) -> tuple[_Builder, list]:
    """A new document for an input without one: an FBX/USD scene's nodes, meshes and materials
    (gltf/scene.py), else one node and one mesh per primitive; and the scene's image copies."""
    builder = _Builder(_fresh_tree(), [], asset.path)
    tree = builder.json
    if asset.scene is None:
        tree["scene"] = 0
        tree["scenes"] = [{"nodes": list(range(len(primitives)))}]
        tree["nodes"] = []
        tree["meshes"] = []
        for i, primitive in enumerate(primitives):
            label = primitive.name
            target: dict = {"attributes": {}}
            tree["meshes"].append({"name": label, "primitives": [target]})
            tree["nodes"].append({"name": label, "mesh": i})
            _patch_primitive(builder, None, target, primitive, EVERYTHING)
        return builder, []
    scene = asset.scene
    material_index, copies = add_materials(builder, asset, kind, out_path)
    tree["meshes"] = []
    for name, indices in scene.meshes:
        targets = []
        for i in indices:
            target = {"attributes": {}}
            _patch_primitive(builder, None, target, primitives[i], EVERYTHING)
            add_primitive_extras(builder, scene, i, primitives[i], target, material_index)
            targets.append(target)
        tree["meshes"].append({"name": name, "primitives": targets} if name else {"primitives": targets})
    add_nodes(tree, scene)
    return builder, copies


def _repair_output(builder: _Builder, found: list) -> None:
    """The repairs and checks of an output made from an input document (gltf/repair.py)."""
    tree = builder.json
    repair.split_accessor_usages(tree)
    repair.split_view_purposes(builder)
    repair.repair_accessors(builder, found)
    repair.check_attribute_formats(tree, found)
    repair.check_attribute_values(builder, found)
    repair.check_attribute_alignment(tree, found)
    repair.check_unknown_properties(tree, found)
    repair.check_material_values(tree, found)
    repair.check_attribute_sets(tree, found)
    repair.check_tangents_have_normals(tree, found)
    repair.check_view_images(builder, image_mime, found)


def _buffers(builder: _Builder, kind: str, bin_path: Path) -> tuple[list, int]:
    """The binary parts and their length, with the output's buffers entries (the .bin's URI in a
    .gltf, a meshopt fallback buffer where the streams need one)."""
    tree = builder.json
    parts, binary_length, fallback_length = _layout(builder)
    tree.pop("buffers", None)
    if binary_length or fallback_length:
        buffer = {"byteLength": binary_length}
        if kind == ".gltf" and binary_length:
            buffer["uri"] = urllib.parse.quote(bin_path.name)
        tree["buffers"] = [buffer]
        if fallback_length:
            name = next(stream[0] for stream in builder.compressed if stream is not None)
            tree["buffers"].append({"byteLength": fallback_length, "extensions": {name: {"fallback": True}}})
    return parts, binary_length


def _commit(
    asset: Asset, tree: dict, parts, binary_length: int, copies, kind: str, out_path: Path, bin_path: Path, durable
) -> list:
    """Every output file staged and renamed into place (the main file last); folders made for
    image copies removed again when anything failed."""
    created: list[Path] = []
    committed = False

    def remove_created_folders():
        # Folders made for image copies go again if anything failed (last made, first removed).
        if not committed:
            for folder in reversed(created):
                if _is_empty(folder):
                    folder.rmdir()

    with ExitStack() as stack:
        stack.callback(remove_created_folders)
        # The main file is staged, so renamed, last: until it appears, nothing points at the new sidecars.
        outputs = stack.enter_context(AtomicFiles(durable=durable))
        if kind == ".glb":
            outputs.stage(out_path, lambda h: _write_glb(h, tree, parts, binary_length))
        else:
            text = _json_bytes(tree, indent=2)
            if binary_length:
                outputs.stage(bin_path, lambda h: _write_parts(h, parts))
            for source, destination, folders in copies:
                for folder in folders:
                    if not folder.is_dir():
                        try:
                            folder.mkdir()
                        except OSError as error:
                            raise write_failure(folder, error) from None
                        created.append(folder)
                outputs.stage(destination, lambda h, s=source: _copy_from(asset.path, s, h))
            outputs.stage(out_path, lambda h: h.write(text))
        written = outputs.commit()
        committed = True
    return written


def _is_empty(folder: Path) -> bool:
    try:
        return folder.is_dir() and not any(folder.iterdir())
    except OSError:
        return False


def _copy_from(source_path, source: Path, handle) -> None:
    try:
        reader = open(source, "rb")
    except OSError as error:
        raise InputError(source_path, f"image file '{source.name}' cannot be read ({error.strerror or error})") from None
    with reader:
        shutil.copyfileobj(reader, handle)


def _json_bytes(tree: dict, **options) -> bytes:
    try:
        text = json.dumps(tree, ensure_ascii=False, allow_nan=False, **options)
    except ValueError:  # the reader refuses non-finite numbers and add_accessor overflow: a bug
        raise InternalError("glTF writer: a non-finite number reached the JSON — this is a bug, please report it") from None
    try:
        return text.encode("utf-8")
    except UnicodeEncodeError:
        # A string held an escaped lone surrogate ("\\ud800"), legal JSON but not UTF-8: keep
        # the escapes as the input had them.
        return json.dumps(tree, ensure_ascii=True, allow_nan=False, **options).encode("ascii")


def _write_glb(handle, tree: dict, parts: list, binary_length: int) -> None:
    """GLB 2.0: header, JSON chunk padded with spaces, BIN chunk padded with zeros."""
    text = _json_bytes(tree, separators=(",", ":"))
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
