"""What the writer does with damage the input already had (docs/bake.md, Damaged inputs).

The writer keeps everything of a glTF it did not bake, so a fault in the input would reach the
output unchanged. Before anything is written:

* what can be recomputed without losing anything is written right: accessor ``min``/``max``
  where they are wrong, and where glTF requires them but they are missing (POSITION, a morph
  target's POSITION, an animation sampler's input); buffer views used for two purposes (vertex
  data, indices, other data such as sparse substitutions) are split into one copy per purpose and
  their ``target`` made to match (images are a purpose of their own, and their views lose a
  ``byteStride``); an accessor used for two purposes gets a copy for the second; a bufferView
  image's ``mimeType`` and a data: URI image's media type taken from the bytes; empty arrays
  glTF wants absent rather than empty dropped;
* what carries nothing a reader can use is dropped and named (a warning): a ``name`` or asset
  string that is no string, an image with neither a uri nor a bufferView;
* what cannot is reported as a *carried* finding: the Khronos validator's code, its severity,
  the JSON pointer into the output and one line of explanation (NaN or infinite floats, an
  attribute stored in a format its semantic does not allow or laid out off 4-byte boundaries,
  colours outside [0, 1] and normals or tangents not of unit length in kept attributes, an image
  whose header the validator rejects, read the way it reads them, properties no core schema
  defines);
* images the input names but that are missing are either one error (:func:`missing_images`) or,
  when the caller allows it, dropped (:func:`drop_images`) and reported.

Pointers are into the output, except a dropped image's, which is gone from it and is named by
its place in the input.
"""

from __future__ import annotations

import base64
import binascii
import copy

import numpy as np

from .. import kernels
from ..arrays import column_bounds
from ..io.images import image_mime
from ..tangents import native
from . import compression
from .document import COMPONENT_DTYPES, TYPE_SIZES, element_size, release_mapped

ERROR, WARNING = "error", "warning"
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
VERTEX, INDEX, OTHER, IMAGE = "vertex", "index", "other", "image"
TARGET_OF = {VERTEX: ARRAY_BUFFER, INDEX: ELEMENT_ARRAY_BUFFER}
# Extensions whose textures name an image by "source" (one index each).
TEXTURE_SOURCE_EXTENSIONS = ("KHR_texture_basisu", "EXT_texture_webp", "EXT_texture_avif", "MSFT_texture_dds")
# Extensions that may hold image indices the writer does not know how to renumber.
IMAGE_REFERENCING_EXTENSIONS = ("EXT_lights_image_based",)
# The first bytes of each format image_mime recognizes: bytes that start so but are no complete
# image are a truncated one (the validator: IMAGE_UNEXPECTED_EOS), others no image at all.
SIGNATURES = (b"\x89PNG\r\n\x1a\n", b"\xff\xd8", b"\xabKTX 20\xbb\r\n\x1a\n", b"DDS ")

# glTF 2.0 (3.7.2.1) accessor formats per attribute semantic: (type, componentType, normalized).
_F, _UB, _US, _B, _S = 5126, 5121, 5123, 5120, 5122
CORE_FORMATS = {
    "POSITION": {("VEC3", _F, False)},
    "NORMAL": {("VEC3", _F, False)},
    "TANGENT": {("VEC4", _F, False)},
    "TEXCOORD": {("VEC2", _F, False), ("VEC2", _UB, True), ("VEC2", _US, True)},
    "COLOR": {(t, c, n) for t in ("VEC3", "VEC4") for c, n in ((_F, False), (_UB, True), (_US, True))},
    "JOINTS": {("VEC4", _UB, False), ("VEC4", _US, False)},
    "WEIGHTS": {("VEC4", _F, False), ("VEC4", _UB, True), ("VEC4", _US, True)},
}
# KHR_mesh_quantization adds these.
QUANTIZED_FORMATS = {
    "POSITION": {("VEC3", c, n) for c in (_B, _UB, _S, _US) for n in (False, True)},
    "NORMAL": {("VEC3", _B, True), ("VEC3", _S, True)},
    "TANGENT": {("VEC4", _B, True), ("VEC4", _S, True)},
    "TEXCOORD": {("VEC2", c, n) for c in (_B, _UB, _S, _US) for n in (False, True)},
}


def carried(code: str, severity: str, pointer: str, message: str) -> dict:
    """One carried finding, as the bake summary lists it."""
    return {"code": code, "severity": severity, "pointer": pointer, "message": message}


def repair_asset_strings(tree: dict, found: list) -> None:
    """asset.generator, copyright and minVersion must be strings: one that is not carries nothing
    a reader can use, so it is dropped, and named (a warning: the output is valid without it)."""
    asset = tree.get("asset")
    if not isinstance(asset, dict):
        return
    for key in ("generator", "copyright", "minVersion"):
        if key in asset and not isinstance(asset[key], str):
            del asset[key]
            found.append(carried("TYPE_MISMATCH", WARNING, f"/asset/{key}", f"asset.{key} was not a string; dropped"))


# Core objects that may hold a ``name`` (glTF 2.0 5.x: every top-level array's items), and the
# extension arrays whose items may too.
NAMED_ARRAYS = (
    "accessors", "animations", "buffers", "bufferViews", "cameras", "images", "materials",
    "meshes", "nodes", "samplers", "scenes", "skins", "textures",
)  # fmt: skip


def repair_names(tree: dict, found: list) -> None:
    """A ``name`` must be a string: one that is not names nothing a reader can show, so it is
    dropped and named (a warning, at the input's pointer: the output is valid without it)."""
    lights = ((tree.get("extensions") or {}).get("KHR_lights_punctual") or {}).get("lights")
    variants = ((tree.get("extensions") or {}).get("KHR_materials_variants") or {}).get("variants")
    groups = [(f"/{key}", tree.get(key)) for key in NAMED_ARRAYS]
    groups += [("/extensions/KHR_lights_punctual/lights", lights), ("/extensions/KHR_materials_variants/variants", variants)]
    for base, items in groups:
        for index, item in enumerate(items if isinstance(items, list) else ()):
            if isinstance(item, dict) and "name" in item and not isinstance(item["name"], str):
                del item["name"]
                found.append(
                    carried(
                        "TYPE_MISMATCH", WARNING, f"{base}/{index}/name", f"{base[1:]}[{index}].name was not a string; dropped"
                    )
                )


def drop_empty_lists(tree: dict) -> None:
    """An empty array where glTF wants a non-empty one or none (the validator's EMPTY_ENTITY):
    the property means the same absent, so it is dropped (scene nodes, node children, morph
    weights and targets, extension lists, top-level arrays)."""
    for key in list(tree):
        if key in NAMED_ARRAYS or key in ("extensionsUsed", "extensionsRequired"):
            if tree[key] == []:
                del tree[key]
    owners = [(scene, ("nodes",)) for scene in tree.get("scenes", [])]
    owners += [(node, ("children", "weights")) for node in tree.get("nodes", [])]
    owners += [(mesh, ("weights",)) for mesh in tree.get("meshes", [])]
    owners += [(primitive, ("targets",)) for mesh in tree.get("meshes", []) for primitive in mesh.get("primitives", [])]
    for owner, keys in owners:
        for key in keys:
            if owner.get(key) == []:
                del owner[key]


# --- missing images --------------------------------------------------------------------------


def missing_images(document, images: list, resolve) -> list[tuple[int, str]]:
    """(index, uri) of every image named by a relative URI whose file is not there; ``resolve``
    is document.resolve_uri (it refuses URIs outside the asset's folder)."""
    found = []
    for index, image in enumerate(images):
        uri = image.get("uri") if isinstance(image, dict) else None
        if not isinstance(uri, str) or uri.startswith("data:"):
            continue
        if not resolve(document, uri, f"image {index}").is_file():
            found.append((index, uri))
    return found


def can_drop_images(tree: dict) -> bool:
    """Whether every image reference is one the writer renumbers (textures' sources)."""
    used = set(tree.get("extensionsUsed", []) or [])
    return not used & set(IMAGE_REFERENCING_EXTENSIONS)


def drop_images(tree: dict, dropped: set[int]) -> None:
    """Remove images ``dropped`` and renumber the rest; a texture whose image went loses its
    ``source`` (an extension's source object goes with it), as when a viewer cannot load it."""
    images = tree.get("images", [])
    renumber = {}
    kept = []
    for index, image in enumerate(images):
        if index not in dropped:
            renumber[index] = len(kept)
            kept.append(image)
    if kept:
        tree["images"] = kept
    else:
        tree.pop("images", None)
    for texture in tree.get("textures", []) or []:
        source = texture.get("source")
        if isinstance(source, int):
            if source in renumber:
                texture["source"] = renumber[source]
            else:
                del texture["source"]
        extensions = texture.get("extensions") or {}
        for name in TEXTURE_SOURCE_EXTENSIONS:
            entry = extensions.get(name)
            if isinstance(entry, dict) and isinstance(entry.get("source"), int):
                if entry["source"] in renumber:
                    entry["source"] = renumber[entry["source"]]
                else:
                    del extensions[name]
        if "extensions" in texture and not texture["extensions"]:
            del texture["extensions"]


# --- images ----------------------------------------------------------------------------------


def image_problem(data: bytes, pointer: str, what: str) -> dict:
    """The carried finding for bytes that image_mime does not recognize as an image."""
    if data.startswith(SIGNATURES) or data[:4] == b"RIFF":
        return carried("IMAGE_UNEXPECTED_EOS", ERROR, pointer, f"{what} is a truncated image ({len(data)} bytes)")
    return carried("IMAGE_UNRECOGNIZED_FORMAT", WARNING, pointer, f"{what} holds no PNG, JPEG, WebP, KTX2, AVIF or DDS image")


def repair_data_uri(image: dict, index: int, image_mime, found: list) -> None:
    """A data: URI image of a .gltf output: its media type set from its bytes; undecodable or
    non-image bytes are a carried INVALID_URI (the validator requires the declared type to match)."""
    uri = image["uri"]
    pointer = f"/images/{index}/uri"
    header, comma, payload = uri.partition(",")
    data = None
    if comma and header.endswith(";base64"):
        try:
            data = base64.b64decode(payload, validate=True)
        except (binascii.Error, ValueError):
            data = None
    if data is None:
        found.append(carried("INVALID_URI", ERROR, pointer, f"image {index}'s data: URI is not valid base64 data"))
        return
    mime = image_mime(data)
    if mime is None:
        found.append(carried("INVALID_URI", ERROR, pointer, f"image {index}'s data: URI holds no image ({len(data)} bytes)"))
        return
    if header[5:].split(";")[0] != mime:
        image["uri"] = f"data:{mime};base64,{payload}"
    repair_declared_mime(image, mime)
    found.extend(image_findings(data, f"/images/{index}", f"image {index} (a data: URI)"))


IMAGE_MIME_TYPES = ("image/jpeg", "image/png", "image/webp", "image/ktx2", "image/avif", "image/vnd-ms.dds")


def repair_declared_mime(image: dict, mime: str | None) -> None:
    """A uri image's optional ``mimeType``: set to what its bytes are (``mime``), or, when they
    are no image it knows and the declared type is none glTF allows, dropped (it said nothing)."""
    if "mimeType" not in image:
        return
    if mime is not None:
        image["mimeType"] = mime
    elif image["mimeType"] not in IMAGE_MIME_TYPES:
        del image["mimeType"]


def check_view_images(builder, image_mime, found: list) -> None:
    """Images stored in buffer views: ``mimeType`` set from the bytes, non-images carried."""
    for index, image in enumerate(builder.json.get("images", []) or []):
        view = image.get("bufferView")
        if not isinstance(view, int) or view >= len(builder.views):
            continue
        data = bytes(builder.views[view])
        mime = image_mime(data)
        if mime is not None and image.get("mimeType") != mime:
            image["mimeType"] = mime
        found.extend(image_findings(data, f"/images/{index}", f"image {index} (in buffer view {view})"))


# --- buffer view targets ---------------------------------------------------------------------


def _view_users(tree: dict) -> dict[int, list]:
    """view -> [(purpose, container, key)] for every accessor and image reference to a view."""
    accessors = tree.get("accessors", [])
    users: dict[int, list] = {}
    for index, purpose in _accessors_read(tree):
        if not isinstance(index, int) or not 0 <= index < len(accessors):
            continue
        accessor = accessors[index]
        if "bufferView" in accessor:
            users.setdefault(accessor["bufferView"], []).append((purpose, accessor, "bufferView"))
    for purpose, container in _direct_view_references(tree):
        users.setdefault(container["bufferView"], []).append((purpose, container, "bufferView"))
    return users


def _accessors_read(tree: dict):
    """(accessor index as the file gives it, purpose) for each accessor a primitive (not a Draco
    one: its accessors have no views), a skin or an animation reads."""
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            if compression.DRACO in (primitive.get("extensions") or {}):
                continue  # its accessors have no views; its stream is other data
            for index in primitive.get("attributes", {}).values():
                yield index, VERTEX
            for target in primitive.get("targets", []) or []:
                for index in target.values():
                    yield index, VERTEX
            if "indices" in primitive:
                yield primitive["indices"], INDEX
    for skin in tree.get("skins", []):
        yield skin.get("inverseBindMatrices"), OTHER
    for animation in tree.get("animations", []):
        for sampler in animation.get("samplers", []):
            yield sampler.get("input"), OTHER
            yield sampler.get("output"), OTHER


def _direct_view_references(tree: dict):
    """(purpose, the object holding "bufferView") for the views named by no accessor: sparse
    indices and values, images, Draco streams."""
    for accessor in tree.get("accessors", []):
        sparse = accessor.get("sparse")
        if sparse:
            for key in ("indices", "values"):
                yield OTHER, sparse[key]
    for image in tree.get("images", []) or []:
        if "bufferView" in image:
            yield IMAGE, image
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            draco = (primitive.get("extensions") or {}).get(compression.DRACO)
            if draco is not None:
                yield OTHER, draco


def split_view_purposes(builder) -> None:
    """A view used for vertex data, indices, other data and images at once (the validator's
    BUFFER_VIEW_TARGET_OVERRIDE) is split: vertex use keeps the view, indices, other data then
    images get a copy of its bytes each; a declared ``target`` that contradicts the one use is
    corrected, and an image's view loses its ``byteStride`` (IMAGE_BUFFER_VIEW_WITH_BYTESTRIDE:
    an image is read as plain bytes, so the stride said nothing)."""
    tree = builder.json
    views = tree.get("bufferViews", [])
    for view_index, uses in sorted(_view_users(tree).items()):
        purposes = [p for p in (VERTEX, INDEX, OTHER, IMAGE) if any(use[0] == p for use in uses)]
        for purpose in purposes[1:]:
            dropped = ("target", "extensions", "byteStride") if purpose == IMAGE else ("target", "extensions")
            copy = {k: v for k, v in views[view_index].items() if k not in dropped}
            if purpose in TARGET_OF and "target" in views[view_index]:
                copy["target"] = TARGET_OF[purpose]
            views.append(copy)
            builder.views.append(builder.views[view_index])
            builder.origins.append(None)
            builder.compressed.append(None)
            for use, container, key in uses:
                if use == purpose:
                    container[key] = len(views) - 1
        view = views[view_index]
        wanted = TARGET_OF.get(purposes[0]) if purposes else None
        if "target" in view and view["target"] != wanted:
            if wanted is None:
                del view["target"]
            else:
                view["target"] = wanted
        if purposes and purposes[0] == IMAGE:
            view.pop("byteStride", None)


def _accessor_uses(tree: dict) -> list[tuple[int, str, dict, str]]:
    """(accessor, usage, container, key) of every core accessor reference, in the order the
    validator links them (meshes, skins, animations); usage as the validator's AccessorUsage."""
    uses = []
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            if compression.DRACO in (primitive.get("extensions") or {}):
                continue
            attributes = primitive.get("attributes", {})
            uses += [(attributes[key], VERTEX, attributes, key) for key in attributes]
            if "indices" in primitive:
                uses.append((primitive["indices"], INDEX, primitive, "indices"))
            for target in primitive.get("targets", []) or []:
                uses += [(target[key], VERTEX, target, key) for key in target]
    for skin in tree.get("skins", []):
        if "inverseBindMatrices" in skin:
            uses.append((skin["inverseBindMatrices"], "ibm", skin, "inverseBindMatrices"))
    for animation in tree.get("animations", []):
        for sampler in animation.get("samplers", []):
            for key in ("input", "output"):
                if key in sampler:
                    uses.append((sampler[key], f"animation {key}", sampler, key))
    return uses


def split_accessor_usages(tree: dict) -> None:
    """An accessor used for two purposes (vertex data and indices, say: the validator's
    ACCESSOR_USAGE_OVERRIDE) keeps its first and gets a copy for each other one, pointing at the
    same bytes (split_view_purposes then gives each purpose its own view)."""
    accessors = tree.get("accessors", [])
    first: dict[int, str] = {}
    copies: dict[tuple[int, str], int] = {}
    for index, usage, container, key in _accessor_uses(tree):
        if not isinstance(index, int) or not 0 <= index < len(accessors):
            continue
        if first.setdefault(index, usage) == usage:
            continue
        if (index, usage) not in copies:
            accessors.append(copy.deepcopy(accessors[index]))
            copies[(index, usage)] = len(accessors) - 1
        container[key] = copies[(index, usage)]


# --- accessors -------------------------------------------------------------------------------


def accessor_values(builder, index: int, draco: set) -> np.ndarray | None:
    """Output accessor ``index`` as stored, (count, components), sparse substitution applied;
    None for one of ``draco`` (the accessors of Draco primitives: their values are in the stream)."""
    from .compressed_writer import builder_values

    accessor = builder.json["accessors"][index]
    dtype = COMPONENT_DTYPES[accessor["componentType"]]
    width = TYPE_SIZES[accessor["type"]]
    sparse = accessor.get("sparse")
    if "bufferView" in accessor:
        base = builder_values(builder, index, normalize=False) if sparse is None else _without_sparse(builder, index)
    elif index in draco:
        return None
    else:
        base = np.zeros((accessor["count"], width), dtype=dtype)
    if sparse is None:
        return base
    values = np.array(base, copy=True)
    count = sparse["count"]
    index_dtype = COMPONENT_DTYPES[sparse["indices"]["componentType"]]
    where = _packed(builder, sparse["indices"], index_dtype, count).astype(np.int64)
    values[where] = _packed(builder, sparse["values"], dtype, count * width).reshape(count, width)
    return values


def _without_sparse(builder, index: int) -> np.ndarray:
    from .compressed_writer import builder_values

    accessor = builder.json["accessors"][index]
    sparse = accessor.pop("sparse")
    try:
        return builder_values(builder, index, normalize=False)
    finally:
        accessor["sparse"] = sparse


def _packed(builder, reference: dict, dtype, count: int) -> np.ndarray:
    data = builder.views[reference["bufferView"]]
    offset = reference.get("byteOffset", 0)
    return np.frombuffer(bytes(data[offset : offset + count * dtype.itemsize]), dtype=dtype)


def _draco_accessors(tree: dict) -> set[int]:
    found = set()
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            if compression.DRACO in (primitive.get("extensions") or {}):
                found.update(primitive.get("attributes", {}).values())
                if "indices" in primitive:
                    found.add(primitive["indices"])
    return found


def _bounds_required(tree: dict) -> set[int]:
    """Accessors glTF requires min/max on: POSITION (base and morph targets), animation inputs."""
    required = set()
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            for group in [primitive.get("attributes", {})] + list(primitive.get("targets", []) or []):
                if "POSITION" in group:
                    required.add(group["POSITION"])
    for animation in tree.get("animations", []):
        for sampler in animation.get("samplers", []):
            if "input" in sampler:
                required.add(sampler["input"])
    return required


def _same_bounds(declared, actual: np.ndarray, is_float: bool) -> bool:
    """The validator's comparison: float bounds rounded to float32, integer ones exactly."""
    if not isinstance(declared, list) or len(declared) != len(actual):
        return False
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in declared):
        return False
    if is_float:
        with np.errstate(over="ignore"):
            return bool(np.array_equal(np.array(declared, dtype=np.float64).astype(np.float32), actual))
    return all(float(x) == float(y) for x, y in zip(declared, actual))


def repair_accessors(builder, found: list) -> None:
    """Bounds recomputed where wrong or required and missing; NaN or infinite floats carried; a
    byteOffset (of 0: the reader refuses others) on an accessor without a buffer view dropped."""
    tree = builder.json
    for accessor in tree.get("accessors", []):
        if "bufferView" not in accessor:
            accessor.pop("byteOffset", None)
    required = _bounds_required(tree)
    draco = _draco_accessors(tree)
    for index, accessor in enumerate(tree.get("accessors", [])):
        has_bounds = "min" in accessor or "max" in accessor
        is_float = accessor["componentType"] == 5126
        if not (has_bounds or index in required or is_float):
            continue
        values = accessor_values(builder, index, draco)
        if values is None:
            continue
        try:
            _repair_bounds(accessor, index, values, has_bounds or index in required, is_float, found)
        finally:  # an input's mapped pages, read: unmapped again (document.release_mapped_pages)
            if "bufferView" in accessor:
                release_mapped(builder.views[accessor["bufferView"]])


def _repair_bounds(accessor: dict, index: int, values: np.ndarray, bounded: bool, is_float: bool, found: list) -> None:
    """repair_accessors for one accessor's values: non-finite floats carried, else its bounds
    recomputed where ``bounded`` and wrong or missing."""
    if is_float:
        finite = np.isfinite(values)
        if not finite.all():
            bad = int(np.count_nonzero(~finite.all(axis=1)))
            found.append(
                carried(
                    "ACCESSOR_INVALID_FLOAT",
                    ERROR,
                    f"/accessors/{index}",
                    f"accessor {index} holds NaN or infinite values in {bad} elements",
                )
            )
            return  # no true bounds to write
    if not bounded or not len(values):
        return
    low, high = column_bounds(values)
    if _same_bounds(accessor.get("min"), low, is_float) and _same_bounds(accessor.get("max"), high, is_float):
        return
    kind = float if is_float else int
    accessor["min"] = [kind(x) for x in low]
    accessor["max"] = [kind(x) for x in high]


def check_attribute_formats(tree: dict, found: list) -> None:
    """Mesh attributes in a format their semantic does not allow (the validator's
    MESH_PRIMITIVE_ATTRIBUTES_ACCESSOR_INVALID_FORMAT): carried; converting them would change data."""
    accessors = tree.get("accessors", [])
    quantized = "KHR_mesh_quantization" in (tree.get("extensionsUsed", []) or [])
    for m, mesh in enumerate(tree.get("meshes", [])):
        for p, primitive in enumerate(mesh.get("primitives", [])):
            for semantic, index in primitive.get("attributes", {}).items():
                family = semantic.split("_")[0] if semantic.split("_")[-1].isdigit() else semantic
                allowed = CORE_FORMATS.get(family)
                if allowed is None or semantic.startswith("_"):
                    continue
                if quantized:
                    allowed = allowed | QUANTIZED_FORMATS.get(family, set())
                accessor = accessors[index]
                form = (accessor["type"], accessor["componentType"], bool(accessor.get("normalized")))
                if form not in allowed:
                    found.append(
                        carried(
                            "MESH_PRIMITIVE_ATTRIBUTES_ACCESSOR_INVALID_FORMAT",
                            ERROR,
                            f"/meshes/{m}/primitives/{p}/attributes/{semantic}",
                            f"{semantic} is stored as {'normalized ' if form[2] else ''}{COMPONENT_DTYPES[form[1]].name} "
                            f"{form[0]}, which glTF does not allow for it",
                        )
                    )


# The validator's bound on a unit vector's length (its unitLengthThresholdVec3): normals and
# tangents further from length 1 are ACCESSOR_VECTOR3_NON_UNIT.
UNIT_LENGTH_THRESHOLD = 0.00674


def _valid_format(tree: dict, semantic: str, accessor: dict) -> bool:
    family = semantic.split("_")[0] if semantic.split("_")[-1].isdigit() else semantic
    allowed = CORE_FORMATS.get(family, set())
    if "KHR_mesh_quantization" in (tree.get("extensionsUsed", []) or []):
        allowed = allowed | QUANTIZED_FORMATS.get(family, set())
    return (accessor["type"], accessor["componentType"], bool(accessor.get("normalized"))) in allowed


def _normalized(values: np.ndarray, column: int) -> np.ndarray:
    """One column of an accessor's values as float64, normalized integers decoded (each element
    on its own, so the same numbers as decoding the whole array; a contiguous column is about
    twice as fast to work on as a strided one of the whole array)."""
    values = values[:, column]
    if values.dtype.kind == "f":
        return values.astype(np.float64)
    info = np.iinfo(values.dtype)
    return np.maximum(values.astype(np.float64) / info.max, -1.0)


def check_attribute_values(builder, found: list) -> None:
    """Values a kept attribute holds that its semantic does not allow, which only a change of the
    data could mend: a float COLOR_0 outside [0, 1] (ACCESSOR_NON_CLAMPED), a NORMAL or TANGENT
    whose xyz is not of unit length (ACCESSOR_VECTOR3_NON_UNIT), a TANGENT whose w is not 1 or -1
    (ACCESSOR_INVALID_SIGN). Carried at each attribute that names the accessor, as the
    validator reports them; NaN is ACCESSOR_INVALID_FLOAT's (repair_accessors)."""
    tree = builder.json
    accessors = tree.get("accessors", [])
    draco = _draco_accessors(tree)
    cache: dict[int, np.ndarray | None] = {}
    for m, mesh in enumerate(tree.get("meshes", [])):
        for p, primitive in enumerate(mesh.get("primitives", [])):
            for semantic, index in primitive.get("attributes", {}).items():
                if semantic not in ("COLOR_0", "NORMAL", "TANGENT"):
                    continue
                accessor = accessors[index]
                if not _valid_format(tree, semantic, accessor):
                    continue  # MESH_PRIMITIVE_ATTRIBUTES_ACCESSOR_INVALID_FORMAT's (check_attribute_formats)
                if semantic == "COLOR_0" and accessor["componentType"] != 5126:
                    continue  # normalized integers cannot leave [0, 1]
                if "bufferView" not in accessor and "sparse" not in accessor:
                    continue  # zeros the validator does not read
                if index not in cache:
                    cache[index] = accessor_values(builder, index, draco)
                values = cache[index]
                if values is None or not len(values):
                    continue
                pointer = f"/meshes/{m}/primitives/{p}/attributes/{semantic}"
                with np.errstate(invalid="ignore"):
                    if semantic == "COLOR_0":  # float32 (above): its comparisons with 0 and 1 are float64's
                        bad = int(np.count_nonzero(((values < 0) | (values > 1)).any(axis=1)))
                        if bad:
                            found.append(
                                carried("ACCESSOR_NON_CLAMPED", ERROR, pointer, f"{semantic} holds {bad} colours outside [0, 1]")
                            )
                        continue
                    bad, bad_w = vector_checks(values, UNIT_LENGTH_THRESHOLD)
                    if bad:
                        found.append(
                            carried(
                                "ACCESSOR_VECTOR3_NON_UNIT", ERROR, pointer, f"{semantic} holds {bad} vectors not of unit length"
                            )
                        )
                    if bad_w:
                        found.append(
                            carried(
                                "ACCESSOR_INVALID_SIGN", ERROR, pointer, f"TANGENT holds {bad_w} w values other than 1 and -1"
                            )
                        )


def _float32_values(values, threshold) -> bool:
    return values.dtype == np.float32


@kernels.twin(native.vector_checks, when=_float32_values)
def vector_checks(values: np.ndarray, threshold: float) -> tuple[int, int]:
    """(non_unit, bad_w) of a NORMAL's or TANGENT's values as stored, (k, 3) or (k, 4): how many
    rows have an xyz (normalized integers decoded, in float64) whose length is off 1 by more than
    ``threshold`` (NaN is not), and with a w column how many w are neither 1 nor -1 (NaN is, as the
    validator compares). The compiled version takes float32 values."""
    x, y, z = (_normalized(values, k) for k in range(3))
    with np.errstate(invalid="ignore", over="ignore"):  # NaN and inf: the comparisons decide
        length = np.sqrt(x**2 + y**2 + z**2)  # by columns: ((x^2 + y^2) + z^2) as the row sum adds them
        non_unit = int(np.count_nonzero(np.abs(length - 1.0) > threshold))
    if values.shape[1] < 4:
        return non_unit, 0
    w = _normalized(values, 3)
    return non_unit, int(np.count_nonzero(~((w == 1.0) | (w == -1.0))))


def check_attribute_alignment(tree: dict, found: list) -> None:
    """A vertex attribute that does not start on a 4-byte boundary, or whose elements are not a
    multiple of 4 bytes in a view without a byteStride (MESH_PRIMITIVE_ACCESSOR_UNALIGNED): a
    kept input layout, carried."""
    accessors = tree.get("accessors", [])
    views = tree.get("bufferViews", [])
    for m, mesh in enumerate(tree.get("meshes", [])):
        for p, primitive in enumerate(mesh.get("primitives", [])):
            if compression.DRACO in (primitive.get("extensions") or {}):
                continue
            base = f"/meshes/{m}/primitives/{p}"
            groups = [(f"{base}/attributes", primitive.get("attributes", {}))]
            groups += [(f"{base}/targets/{k}", target) for k, target in enumerate(primitive.get("targets", []) or [])]
            for where, group in groups:
                for semantic, index in group.items():
                    accessor = accessors[index]
                    if "bufferView" not in accessor:
                        continue
                    element = element_size(accessor["componentType"], accessor["type"])
                    strided = "byteStride" in views[accessor["bufferView"]]
                    if accessor.get("byteOffset", 0) % 4 or (element % 4 and not strided):
                        found.append(
                            carried(
                                "MESH_PRIMITIVE_ACCESSOR_UNALIGNED",
                                ERROR,
                                f"{where}/{semantic}",
                                f"{semantic} is not laid out on 4-byte boundaries ({element}-byte elements)",
                            )
                        )


# --- image headers ---------------------------------------------------------------------------
#
# The Khronos validator reads the header of every PNG, JPEG and WebP image (its image info
# decoder) and reports what it finds wrong there; the writer keeps an image's bytes as they are,
# so it reads the same headers the same way to name what the output carries.

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# PNG chunks whose length the validator checks before it reads them.
_PNG_CHUNK_LENGTHS = {b"IHDR": 13, b"cHRM": 32, b"sRGB": 1, b"pHYs": 9, b"gAMA": 4}
_PNG_DEFAULT_CHROMATICITIES = (31270, 32900, 64000, 33000, 30000, 60000, 15000, 6000)


def _png_header(data: bytes) -> tuple[str, str] | None:
    """(code, detail) of what the validator finds in a PNG's chunks up to the first IDAT."""
    offset = 8
    header = trns = False
    primaries = transfer = None  # None, "srgb", "linear" or "custom"
    square = True
    while True:
        if offset + 8 > len(data):
            return "IMAGE_UNEXPECTED_EOS", "the image ends before its first IDAT chunk"
        length = int.from_bytes(data[offset : offset + 4], "big")
        kind = data[offset + 4 : offset + 8]
        if kind in _PNG_CHUNK_LENGTHS and length != _PNG_CHUNK_LENGTHS[kind]:
            return "IMAGE_DATA_INVALID", f"its {kind.decode('latin-1')} chunk has length {length}"
        if kind == b"IDAT":
            break
        if kind == b"IHDR":
            header = True
        elif kind == b"tRNS":
            trns = True
        elif kind == b"iCCP":
            primaries = transfer = "custom"
        start, offset = offset + 8, offset + 12 + length
        if start + length > len(data):
            return "IMAGE_UNEXPECTED_EOS", f"its {kind.decode('latin-1', 'replace')} chunk runs past the end"
        body = data[start : start + length]
        if kind == b"sRGB":
            primaries = transfer = "srgb"
        elif kind == b"gAMA" and transfer is None:
            transfer = {45455: "srgb", 100000: "linear"}.get(int.from_bytes(body, "big"), "custom")
        elif kind == b"cHRM" and primaries is None:
            values = tuple(int.from_bytes(body[i : i + 4], "big") for i in range(0, 32, 4))
            primaries = "srgb" if values == _PNG_DEFAULT_CHROMATICITIES else "custom"
        elif kind == b"pHYs":
            square = body[0:4] == body[4:8]
        if offset > len(data):  # the CRC is missing
            return "IMAGE_UNEXPECTED_EOS", "the image ends inside a chunk's CRC"
    del trns
    if not header:
        # The validator itself stops on this one (its decoder completes twice); it means to say
        # "PNG header not found".
        return "IMAGE_DATA_INVALID", "its first IDAT chunk comes before any IHDR chunk"
    if "custom" in (primaries, transfer) or not square:
        return "IMAGE_FEATURES_UNSUPPORTED", "it has colour space information or non-square pixels"
    return None


def _jpeg_header(data: bytes) -> tuple[str, str] | None:
    """(code, detail) of what the validator finds walking a JPEG's markers to its frame header."""
    if data[0] != 0xFF:
        return "IMAGE_DATA_INVALID", "invalid start of file"
    index, size = 1, len(data)
    while True:
        # A marker byte: fill bytes, SOI, EOI, TEM and RSTn have no segment.
        while index < size and (data[index] in (0xFF, 0xD8, 0xD9, 0x01) or data[index] & 0xF8 == 0xD0):
            index += 1
        if index + 3 > size:
            return "IMAGE_UNEXPECTED_EOS", "the image ends before its frame header"
        marker = data[index]
        length = (data[index + 1] << 8) | data[index + 2]
        if length < 2:
            return "IMAGE_DATA_INVALID", "a marker segment has a length below 2"
        frame = (marker & 0xF0 == 0xC0 and marker not in (0xC4, 0xC8, 0xCC)) or marker == 0xDE
        if frame:
            if length < 8 or index + 1 + length > size:
                return "IMAGE_UNEXPECTED_EOS", "the image ends inside its frame header"
            if data[index + 8] not in (1, 3):
                return "IMAGE_DATA_INVALID", f"its frame has {data[index + 8]} colour channels"
            return None
        index += 1 + length
        if index > size:
            return "IMAGE_UNEXPECTED_EOS", "the image ends inside a marker segment"


def _webp_header(data: bytes) -> tuple[str, str] | None:
    if len(data) < 25 or (len(data) < 30 and data[15] != 0x4C):
        return "IMAGE_UNEXPECTED_EOS", "the image ends inside its header"
    if data[0:4] != b"RIFF" or data[8:12] != b"WEBP" or data[12:16] not in (b"VP8 ", b"VP8L", b"VP8X"):
        return "IMAGE_DATA_INVALID", "wrong WebP header"
    if data[12:16] == b"VP8X" and data[20] & 0x22:
        return "IMAGE_FEATURES_UNSUPPORTED", "it is animated or has colour space information"
    return None


def image_findings(data: bytes, pointer: str, what: str) -> list[dict]:
    """What the validator reports of these image bytes, as carried findings (empty for a clean
    image): the header walk of a PNG, JPEG or WebP; bytes of no format it knows are
    IMAGE_UNRECOGNIZED_FORMAT, or for the formats it does not read (KTX2, AVIF, DDS) nothing when
    image_mime recognizes them and image_problem's finding when it does not."""
    data = bytes(data)
    problem = None
    if len(data) >= 14 and data.startswith(_PNG_SIGNATURE):
        problem = _png_header(data)
    elif len(data) >= 14 and data.startswith(b"\xff\xd8\xff"):
        problem = _jpeg_header(data)
    elif len(data) >= 14 and data[0:4] == b"RIFF" and data[8:14] == b"WEBPVP":
        problem = _webp_header(data)
    elif data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n" or data[4:8] == b"ftyp" or data[:4] == b"DDS ":
        return [] if image_mime(data) else [image_problem(data, pointer, what)]
    else:
        return [
            carried("IMAGE_UNRECOGNIZED_FORMAT", WARNING, pointer, f"{what} holds no PNG, JPEG, WebP, KTX2, AVIF or DDS image")
        ]
    if problem is None:
        return []
    code, detail = problem
    severity = WARNING if code == "IMAGE_FEATURES_UNSUPPORTED" else ERROR
    return [carried(code, severity, pointer, f"{what}: {detail}")]


# --- properties the core schema does not know ------------------------------------------------

_COMMON = ("extensions", "extras")
_NAMED = ("name", *_COMMON)
_INFO = ("index", "texCoord", *_COMMON)
# The properties of each glTF 2.0 core object (its JSON schema); the validator warns of any other.
CORE_PROPERTIES = {
    "root": (
        "extensionsUsed", "extensionsRequired", "accessors", "animations", "asset", "buffers", "bufferViews",
        "cameras", "images", "materials", "meshes", "nodes", "samplers", "scene", "scenes", "skins", "textures",
        *_COMMON,
    ),
    "asset": ("copyright", "generator", "version", "minVersion", *_COMMON),
    "accessor": ("bufferView", "byteOffset", "componentType", "normalized", "count", "type", "max", "min", "sparse", *_NAMED),
    "sparse": ("count", "indices", "values", *_COMMON),
    "sparse indices": ("bufferView", "byteOffset", "componentType", *_COMMON),
    "sparse values": ("bufferView", "byteOffset", *_COMMON),
    "animation": ("channels", "samplers", *_NAMED),
    "channel": ("sampler", "target", *_COMMON),
    "channel target": ("node", "path", *_COMMON),
    "animation sampler": ("input", "interpolation", "output", *_COMMON),
    "buffer": ("uri", "byteLength", *_NAMED),
    "bufferView": ("buffer", "byteOffset", "byteLength", "byteStride", "target", *_NAMED),
    "camera": ("orthographic", "perspective", "type", *_NAMED),
    "orthographic": ("xmag", "ymag", "zfar", "znear", *_COMMON),
    "perspective": ("aspectRatio", "yfov", "zfar", "znear", *_COMMON),
    "image": ("uri", "mimeType", "bufferView", *_NAMED),
    "material": (
        "pbrMetallicRoughness", "normalTexture", "occlusionTexture", "emissiveTexture", "emissiveFactor",
        "alphaMode", "alphaCutoff", "doubleSided", *_NAMED,
    ),
    "pbrMetallicRoughness": (
        "baseColorFactor", "baseColorTexture", "metallicFactor", "roughnessFactor", "metallicRoughnessTexture", *_COMMON,
    ),
    "textureInfo": _INFO,
    "normalTextureInfo": ("scale", *_INFO),
    "occlusionTextureInfo": ("strength", *_INFO),
    "mesh": ("primitives", "weights", *_NAMED),
    "primitive": ("attributes", "indices", "material", "mode", "targets", *_COMMON),
    "node": ("camera", "children", "skin", "matrix", "mesh", "rotation", "scale", "translation", "weights", *_NAMED),
    "sampler": ("magFilter", "minFilter", "wrapS", "wrapT", *_NAMED),
    "scene": ("nodes", *_NAMED),
    "skin": ("inverseBindMatrices", "skeleton", "joints", *_NAMED),
    "texture": ("sampler", "source", *_NAMED),
}  # fmt: skip
_ARRAY_KINDS = {
    "accessors": "accessor", "animations": "animation", "buffers": "buffer", "bufferViews": "bufferView",
    "cameras": "camera", "images": "image", "materials": "material", "meshes": "mesh", "nodes": "node",
    "samplers": "sampler", "scenes": "scene", "skins": "skin", "textures": "texture",
}  # fmt: skip


def _core_objects(tree: dict):
    """(kind, pointer, object) of every core object of the tree (extension and extras content not)."""
    yield "root", "", tree
    if isinstance(tree.get("asset"), dict):
        yield "asset", "/asset", tree["asset"]
    for key, kind in _ARRAY_KINDS.items():
        items = tree.get(key)
        for i, item in enumerate(items if isinstance(items, list) else ()):
            if not isinstance(item, dict):
                continue
            pointer = f"/{key}/{i}"
            yield kind, pointer, item
            children = []
            if kind == "accessor" and isinstance(item.get("sparse"), dict):
                sparse = item["sparse"]
                children = [("sparse", "sparse", sparse)]
                children += [
                    (f"sparse {part}", f"sparse/{part}", sparse[part]) for part in ("indices", "values") if part in sparse
                ]
            elif kind == "animation":
                for j, channel in enumerate(item.get("channels") or ()):
                    children.append(("channel", f"channels/{j}", channel))
                    if isinstance(channel, dict) and "target" in channel:
                        children.append(("channel target", f"channels/{j}/target", channel["target"]))
                children += [("animation sampler", f"samplers/{j}", s) for j, s in enumerate(item.get("samplers") or ())]
            elif kind == "camera":
                children = [(part, part, item[part]) for part in ("orthographic", "perspective") if part in item]
            elif kind == "material":
                pbr = item.get("pbrMetallicRoughness")
                if isinstance(pbr, dict):
                    children = [("pbrMetallicRoughness", "pbrMetallicRoughness", pbr)]
                    children += [
                        ("textureInfo", f"pbrMetallicRoughness/{part}", pbr[part])
                        for part in ("baseColorTexture", "metallicRoughnessTexture")
                        if part in pbr
                    ]
                for part, info in (("normalTexture", "normalTextureInfo"), ("occlusionTexture", "occlusionTextureInfo")):
                    if part in item:
                        children.append((info, part, item[part]))
                if "emissiveTexture" in item:
                    children.append(("textureInfo", "emissiveTexture", item["emissiveTexture"]))
            elif kind == "mesh":
                children = [("primitive", f"primitives/{j}", p) for j, p in enumerate(item.get("primitives") or ())]
            for child_kind, where, child in children:
                if isinstance(child, dict):
                    yield child_kind, f"{pointer}/{where}", child


def check_unknown_properties(tree: dict, found: list) -> None:
    """Properties no core schema defines, kept as they are (the writer keeps everything in the
    asset; a reader ignores them): carried as the validator's UNEXPECTED_PROPERTY warning."""
    from .document import pointer_token

    for kind, pointer, item in _core_objects(tree):
        known = CORE_PROPERTIES[kind]
        for key in item:
            if key not in known:
                found.append(
                    carried(
                        "UNEXPECTED_PROPERTY",
                        WARNING,
                        f"{pointer}/{pointer_token(key)}",
                        f"{kind} property '{key}' is not glTF's; kept",
                    )
                )


# --- materials and the sets of attributes they use ---------------------------------------------

# Material factors glTF bounds (glTF 2.0 5.19-5.22): (owner path, key, low, high); arrays bound
# each element.
_FACTOR_RANGES = (
    ((), "emissiveFactor", 0.0, 1.0),
    ((), "alphaCutoff", 0.0, None),
    (("pbrMetallicRoughness",), "baseColorFactor", 0.0, 1.0),
    (("pbrMetallicRoughness",), "metallicFactor", 0.0, 1.0),
    (("pbrMetallicRoughness",), "roughnessFactor", 0.0, 1.0),
    (("occlusionTexture",), "strength", 0.0, 1.0),
)


def check_material_values(tree: dict, found: list) -> None:
    """Material factors outside the range glTF gives them (VALUE_NOT_IN_RANGE), kept as they are
    (clamping would change the look): carried at each value."""
    for m, material in enumerate(tree.get("materials", []) or []):
        for owner_path, key, low, high in _FACTOR_RANGES:
            owner, pointer = material, f"/materials/{m}"
            for part in owner_path:
                owner = owner.get(part) if isinstance(owner, dict) else None
                pointer += f"/{part}"
            if not isinstance(owner, dict) or key not in owner:
                continue
            value = owner[key]
            items = (
                [(f"{pointer}/{key}/{i}", v) for i, v in enumerate(value)]
                if isinstance(value, list)
                else [(f"{pointer}/{key}", value)]
            )
            for where, number in items:
                if isinstance(number, (int, float)) and not isinstance(number, bool):
                    if number < low or (high is not None and number > high):
                        bounds = f"[{low:g}, {high:g}]" if high is not None else f"at least {low:g}"
                        found.append(
                            carried(
                                "VALUE_NOT_IN_RANGE", ERROR, where, f"{where[1:].replace('/', '.')} = {number:g} is not {bounds}"
                            )
                        )


_INDEXED_SEMANTICS = ("COLOR", "JOINTS", "TEXCOORD", "WEIGHTS")


def _texture_infos(material: dict):
    """texCoord of every textureInfo of a material (core and KHR_materials_*), a
    KHR_texture_transform's texCoord taking its place."""
    infos = [material.get("normalTexture"), material.get("occlusionTexture"), material.get("emissiveTexture")]
    pbr = material.get("pbrMetallicRoughness")
    if isinstance(pbr, dict):
        infos += [pbr.get("baseColorTexture"), pbr.get("metallicRoughnessTexture")]
    for extension in (material.get("extensions") or {}).values():
        if isinstance(extension, dict):
            infos += [value for key, value in extension.items() if key.endswith("Texture")]
    for info in infos:
        if isinstance(info, dict):
            transform = (info.get("extensions") or {}).get("KHR_texture_transform")
            texcoord = (
                transform.get("texCoord") if isinstance(transform, dict) and "texCoord" in transform else info.get("texCoord", 0)
            )
            if isinstance(texcoord, int) and not isinstance(texcoord, bool):
                yield texcoord


def _needs_tangents(material) -> bool:
    """Whether a material samples a tangent-space normal map (core or KHR_materials_*)."""
    if not isinstance(material, dict):
        return False
    if "normalTexture" in material:
        return True
    extensions = material.get("extensions") or {}
    anisotropy = extensions.get("KHR_materials_anisotropy")
    return any(
        isinstance(extension, dict) and any(key.endswith("NormalTexture") for key in extension)
        for extension in extensions.values()
    ) or (isinstance(anisotropy, dict) and "anisotropyTexture" in anisotropy)


def check_tangents_have_normals(tree: dict, found: list) -> None:
    """A kept TANGENT on a primitive without NORMAL (MESH_PRIMITIVE_TANGENT_WITHOUT_NORMAL), and a
    normal-mapped primitive left without NORMAL or TANGENT (MESH_PRIMITIVE_GENERATED_TANGENT_SPACE):
    warnings, carried."""
    materials = tree.get("materials", []) or []
    for m, mesh in enumerate(tree.get("meshes", [])):
        for p, primitive in enumerate(mesh.get("primitives", [])):
            attributes = primitive.get("attributes", {})
            base = f"/meshes/{m}/primitives/{p}"
            if "TANGENT" in attributes and "NORMAL" not in attributes:
                message = "a TANGENT kept without a NORMAL"
                found.append(carried("MESH_PRIMITIVE_TANGENT_WITHOUT_NORMAL", WARNING, f"{base}/attributes/TANGENT", message))
            material = primitive.get("material")
            if isinstance(material, int) and 0 <= material < len(materials) and _needs_tangents(materials[material]):
                if "TANGENT" not in attributes or "NORMAL" not in attributes:
                    message = f"material {material} has a normal map, the primitive no {'NORMAL' if 'TANGENT' in attributes else 'TANGENT'}"
                    found.append(carried("MESH_PRIMITIVE_GENERATED_TANGENT_SPACE", WARNING, f"{base}/material", message))


def check_attribute_sets(tree: dict, found: list) -> None:
    """Indexed attribute sets (TEXCOORD_n, COLOR_n, JOINTS_n, WEIGHTS_n) must start at 0 without
    gaps (MESH_PRIMITIVE_INDEXED_SEMANTIC_CONTINUITY; a reader ignores such a set), and a
    material may only use TEXCOORD sets its primitive has (MESH_PRIMITIVE_TOO_FEW_TEXCOORDS):
    kept input faults, carried."""
    materials = tree.get("materials", []) or []
    for m, mesh in enumerate(tree.get("meshes", [])):
        for p, primitive in enumerate(mesh.get("primitives", [])):
            base = f"/meshes/{m}/primitives/{p}"
            counts = {}
            for family in _INDEXED_SEMANTICS:
                numbers = []
                for semantic in primitive.get("attributes", {}):
                    head, _, tail = semantic.partition("_")
                    if head == family and tail.isdigit() and (tail == "0" or not tail.startswith("0")):
                        numbers.append(int(tail))
                counts[family] = len(numbers)
                if numbers and max(numbers) + 1 != len(numbers):
                    counts[family] = 0
                    found.append(
                        carried(
                            "MESH_PRIMITIVE_INDEXED_SEMANTIC_CONTINUITY",
                            ERROR,
                            f"{base}/attributes",
                            f"its {family}_n sets are not numbered 0 to {len(numbers) - 1}",
                        )
                    )
            material = primitive.get("material")
            if isinstance(material, int) and 0 <= material < len(materials) and isinstance(materials[material], dict):
                wanted = max(_texture_infos(materials[material]), default=-1)
                if wanted + 1 > counts["TEXCOORD"]:
                    found.append(
                        carried(
                            "MESH_PRIMITIVE_TOO_FEW_TEXCOORDS",
                            ERROR,
                            f"{base}/material",
                            f"material {material} uses TEXCOORD_{wanted}, which the primitive does not have",
                        )
                    )
