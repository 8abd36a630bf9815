"""Compressed glTF written: the writer's steps for KHR_draco_mesh_compression and
EXT_meshopt_compression (tangentbake/gltf/writer.py calls them in this order).

1. :func:`decompress` — the output document starts as plain glTF: every Draco primitive's
   decoded accessors get plain buffer views and its extension goes, and every meshopt view holds
   its decoded bytes. Two exceptions keep the input's compressed bytes untouched: a Draco
   primitive the bake did not change when the output is Draco too, and (remembered in
   ``builder.origins``) every meshopt view, whose stream is reused in step 4 when the output is
   meshopt and the view was not rewritten.
2. the writer patches the baked primitives (plain accessors); with ``--compress none``,
   :func:`dequantize` then turns quantized attributes into FLOAT ones.
3. :func:`encode_draco_primitives` — ``draco``: each triangle-list primitive is encoded again
   with DracoPy, POSITION (14 bits), NORMAL (10 bits) and TEXCOORD_0 (12 bits) quantized by
   Draco, TANGENT, other TEXCOORD sets and COLOR as unquantized float32 generic attributes
   (never coarser than NORMAL); the attributes it cannot carry (JOINTS, WEIGHTS, custom ones)
   and morph targets stay plain accessors, which makes the encoder keep the vertex order.
   Accessor counts and POSITION bounds come from a decode of the written stream.
4. :func:`encode_meshopt_views` — ``meshopt``: every buffer view that only vertex attributes use
   is an ATTRIBUTES stream, every view of triangle-list indices a TRIANGLES stream (other index
   views INDICES), losslessly for the attributes the bake did not write; a new TANGENT is float32,
   or, where NORMAL is a normalized int8/int16 (KHR_mesh_quantization), the same type through
   the OCTAHEDRAL filter.
   Views nothing but images, animations or skins use stay plain, unless they were meshopt
   streams in the input: every input stream is copied unchanged.

:func:`update_extensions` keeps extensionsUsed/extensionsRequired true: the compression written
is required (no uncompressed fallback data is written), one not written is dropped, and
KHR_mesh_quantization stays only while an accessor needs it.
"""

from __future__ import annotations

import numpy as np

from ..arrays import column_bounds
from . import compression
from .document import COMPONENT_DTYPES, TYPE_SIZES, GltfDocument, element_size
from .material import images_of

FLOAT = 5126
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
# Attributes core glTF allows only as FLOAT; others as normalized unsigned bytes/shorts too.
FLOAT_ONLY = ("POSITION", "NORMAL", "TANGENT")


def input_compression(document: GltfDocument | None) -> tuple[str, str]:
    """(mode, meshopt extension name) the input uses: 'draco', 'meshopt' or 'none'."""
    if document is None:
        return "none", compression.MESHOPT_EXTENSIONS[0]
    for mesh in document.list("meshes"):
        for primitive in mesh.get("primitives", []):
            if compression.DRACO in (primitive.get("extensions") or {}):
                return "draco", compression.MESHOPT_EXTENSIONS[0]
    for view in document.list("bufferViews"):
        name, _ = compression.meshopt_extension(view)
        if name:
            return "meshopt", name
    return "none", compression.MESHOPT_EXTENSIONS[0]


def output_compression(document: GltfDocument | None, compress: str) -> tuple[str, str]:
    """(mode, meshopt extension name) to write for ``--compress``; the encoders it needs are
    imported here, so a missing optional package is an error before any work."""
    found, name = input_compression(document)
    mode = found if compress == "keep" else compress
    if mode == "meshopt":
        compression.import_meshoptimizer()
    elif mode == "draco":
        compression.import_draco()
    return mode, (name if found == "meshopt" else compression.MESHOPT_EXTENSIONS[0])


# --- step 1 -------------------------------------------------------------------------------------


def decompress(builder, document: GltfDocument, keep_draco: bool, touched: set) -> None:
    tree = builder.json
    done: set[int] = set()
    for m, mesh in enumerate(tree.get("meshes", [])):
        for p, primitive in enumerate(mesh.get("primitives", [])):
            extensions = primitive.get("extensions") or {}
            if compression.DRACO not in extensions:
                continue
            if keep_draco and (m, p) not in touched:
                continue
            named = [primitive["attributes"][semantic] for semantic in extensions[compression.DRACO]["attributes"]]
            for index in named:
                _materialize(builder, document, index, ARRAY_BUFFER, done)
            if "indices" in primitive:
                _materialize(builder, document, primitive["indices"], ELEMENT_ARRAY_BUFFER, done)
            del extensions[compression.DRACO]
            if not extensions:
                primitive.pop("extensions", None)
    for index, view in enumerate(tree.get("bufferViews", [])):
        name, extension = compression.meshopt_extension(view)
        if name is None:
            continue
        start, length = extension.get("byteOffset", 0), extension["byteLength"]
        stream = bytes(memoryview(document.buffers[extension["buffer"]])[start : start + length])
        kept = {k: v for k, v in extension.items() if k not in ("buffer", "byteOffset", "byteLength")}
        builder.origins[index] = (name, kept, stream)
        del view["extensions"][name]
        if not view["extensions"]:
            del view["extensions"]
        view["buffer"] = 0


def _materialize(builder, document: GltfDocument, index: int, target: int, done: set) -> None:
    """Give accessor ``index`` (decoded from Draco) a plain buffer view holding its values."""
    accessor = builder.json["accessors"][index]
    values = document.decoded_accessors.get(index)
    if values is None or index in done:
        return
    done.add(index)
    data = np.ascontiguousarray(values)
    element = data.dtype.itemsize * (data.shape[1] if data.ndim == 2 else 1)
    stride = None
    raw = data.view(np.uint8).reshape(len(data), element)
    if target == ARRAY_BUFFER and element % 4:
        stride = element + (-element) % 4
        padded = np.zeros((len(data), stride), dtype=np.uint8)
        padded[:, :element] = raw
        raw = padded
    accessor["bufferView"] = builder.add_view(raw.tobytes(), target, stride)
    accessor.pop("byteOffset", None)
    accessor.pop("sparse", None)
    if ("min" in accessor or "max" in accessor) and len(data):
        # An encoder's bounds are of the values before quantization; the validator checks the
        # decoded ones.
        kind = float if data.dtype.kind == "f" else int
        rows = data.reshape(len(data), -1)
        low, high = column_bounds(rows)
        accessor["min"] = [kind(x) for x in low]
        accessor["max"] = [kind(x) for x in high]


# --- reading the output's own accessors ----------------------------------------------------------


def builder_values(builder, index: int, normalize: bool) -> np.ndarray | None:
    """Accessor ``index`` of the output as (count, components) (float64 when ``normalize`` and
    it is normalized or float), or None when it has no plain buffer view."""
    accessor = builder.json["accessors"][index]
    if "bufferView" not in accessor or "sparse" in accessor:
        return None
    dtype = COMPONENT_DTYPES[accessor["componentType"]]
    width = TYPE_SIZES[accessor["type"]]
    element = element_size(accessor["componentType"], accessor["type"])
    view = builder.json["bufferViews"][accessor["bufferView"]]
    stride = view.get("byteStride", element)
    count = accessor["count"]
    raw = np.frombuffer(builder.views[accessor["bufferView"]], dtype=np.uint8)
    offset = accessor.get("byteOffset", 0)
    rows = np.lib.stride_tricks.as_strided(raw[offset:], shape=(count, element), strides=(stride, 1), writeable=False)
    values = np.ascontiguousarray(rows).view(dtype).reshape(count, width)
    if not normalize:
        return values
    if dtype.kind == "f":
        return values.astype(np.float64)
    if accessor.get("normalized"):
        info = np.iinfo(dtype)
        return np.maximum(values.astype(np.float64) / info.max, -1.0)
    return values.astype(np.float64)


# --- --compress none: plain float attributes -----------------------------------------------------


def dequantize(builder) -> None:
    """Every integer POSITION, NORMAL, TANGENT, TEXCOORD and morph target accessor becomes FLOAT
    (COLOR, JOINTS and WEIGHTS keep their core types; normalized integers are mapped as the
    accessor rules say, NORMAL and
    TANGENT xyz renormalized, POSITION bounds recomputed); the node transforms stay as they are,
    so the geometry is the same. Sparse accessors are left as stored."""
    tree = builder.json
    accessors = tree.get("accessors", [])
    converted: dict[int, int] = {}
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            if compression.DRACO in (primitive.get("extensions") or {}):
                continue
            groups = [(primitive.get("attributes", {}), False)] + [(t, True) for t in primitive.get("targets", []) or []]
            for attributes, is_target in groups:
                for semantic, index in list(attributes.items()):
                    geometry = is_target or semantic in FLOAT_ONLY or semantic.startswith("TEXCOORD_")
                    if not geometry or accessors[index]["componentType"] == FLOAT:
                        continue
                    if index not in converted:
                        values = builder_values(builder, index, normalize=True)
                        if values is None:
                            continue
                        if semantic in ("NORMAL", "TANGENT") and not is_target:
                            length = np.sqrt(values[:, 0] ** 2 + values[:, 1] ** 2 + values[:, 2] ** 2)
                            values = values.copy()
                            values[:, :3] /= np.where(length > 0.0, length, 1.0)[:, None]
                        converted[index] = builder.add_accessor(
                            values, FLOAT, minmax=semantic == "POSITION", what=f"accessor {index} ({semantic})"
                        )
                    attributes[semantic] = converted[index]


# --- step 3 -------------------------------------------------------------------------------------


def encode_draco_primitives(builder) -> None:
    tree = builder.json
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            if compression.DRACO in (primitive.get("extensions") or {}) or primitive.get("mode", 4) != 4:
                continue
            _encode_draco_primitive(builder, primitive)


def _encode_draco_primitive(builder, primitive: dict) -> None:
    attributes = primitive["attributes"]
    if "POSITION" not in attributes:
        return
    values = {semantic: builder_values(builder, index, normalize=True) for semantic, index in attributes.items()}
    positions = values["POSITION"]
    if positions is None:
        return
    n = len(positions)
    if "indices" in primitive:
        indices = builder_values(builder, primitive["indices"], normalize=False)
        if indices is None:
            return
        faces = indices.reshape(-1, 3).astype(np.int64)
    else:
        faces = np.arange(n, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return
    encoded: dict[str, tuple[str, int | None]] = {}  # semantic -> ('normal'|'texcoord'|'generic', uid)
    generic = {}
    uid = 0
    for semantic in sorted(attributes):
        value = values[semantic]
        if semantic == "POSITION" or value is None:
            continue
        if semantic == "NORMAL":
            encoded[semantic] = ("normal", None)
        elif semantic == "TEXCOORD_0":
            encoded[semantic] = ("texcoord", None)
        elif semantic == "TANGENT" or semantic.startswith(("TEXCOORD_", "COLOR_")):
            generic[uid] = value
            encoded[semantic] = ("generic", uid)
            uid += 1
    plain = [s for s in attributes if s != "POSITION" and s not in encoded]
    preserve_order = bool(plain or primitive.get("targets"))
    data, decoded = compression.encode_draco(
        builder.source_path,
        positions,
        faces,
        values["NORMAL"] if "NORMAL" in encoded else None,
        values["TEXCOORD_0"] if "TEXCOORD_0" in encoded else None,
        generic,
        preserve_order,
    )
    by_type = {}
    for attribute in decoded.attributes:
        by_type.setdefault(attribute["attribute_type"], attribute)
    count = len(np.asarray(decoded.points))
    decoded_faces = np.asarray(decoded.faces).reshape(-1)
    ids = {"POSITION": by_type[0]["unique_id"]}
    for semantic, (kind, chosen) in encoded.items():
        ids[semantic] = {"normal": by_type.get(1, {}).get("unique_id"), "texcoord": by_type.get(3, {}).get("unique_id")}.get(
            kind, chosen
        )
    accessors = builder.json["accessors"]
    for semantic, uid in ids.items():
        old = accessors[attributes[semantic]]
        accessor = {"componentType": FLOAT, "count": count, "type": old["type"]}
        if semantic == "POSITION":
            points = np.asarray(decoded.points, dtype=np.float32).reshape(count, 3)
            low, high = column_bounds(points)
            accessor["min"] = [float(x) for x in low]
            accessor["max"] = [float(x) for x in high]
        accessors.append(accessor)
        attributes[semantic] = len(accessors) - 1
    index_type = 5123 if count <= 65535 else 5125
    accessors.append({"componentType": index_type, "count": int(len(decoded_faces)), "type": "SCALAR"})
    primitive["indices"] = len(accessors) - 1
    view = builder.add_view(data)
    primitive.setdefault("extensions", {})[compression.DRACO] = {"bufferView": view, "attributes": ids}


# --- step 4 -------------------------------------------------------------------------------------


def octahedral(values: np.ndarray, bits: int) -> np.ndarray:
    """Unit xyz + w rows (float) in the meshopt OCTAHEDRAL filter's stored form: x and y of the
    octahedral map and the filter's one K = 2^(bits-1) - 1 as signed ``bits``-bit integers,
    w scaled to the same K (so ±1 stays exactly ±1 after decoding)."""
    one = (1 << (bits - 1)) - 1
    x, y, z = values[:, 0], values[:, 1], values[:, 2]
    l1 = np.abs(x) + np.abs(y) + np.abs(z)
    scale = np.where(l1 > 0.0, 1.0 / np.where(l1 > 0.0, l1, 1.0), 0.0)
    u, v = x * scale, y * scale
    folded = z < 0.0
    u, v = (
        np.where(folded, (1.0 - np.abs(v)) * np.where(u >= 0.0, 1.0, -1.0), u),
        np.where(folded, (1.0 - np.abs(u)) * np.where(v >= 0.0, 1.0, -1.0), v),
    )
    stored = np.zeros((len(values), 4), dtype=np.int8 if bits == 8 else "<i2")
    stored[:, 0] = np.round(u * one)
    stored[:, 1] = np.round(v * one)
    stored[:, 2] = one
    stored[:, 3] = np.round(np.clip(values[:, 3], -1.0, 1.0) * one)
    return stored


def _filtered_tangents(builder) -> set:
    """Where a primitive's NORMAL is stored as normalized int8 or int16 (KHR_mesh_quantization),
    its new float TANGENT gets the same component type through the OCTAHEDRAL filter (never
    coarser than NORMAL); returns the views to encode with that filter."""
    tree = builder.json
    accessors = tree.get("accessors", [])
    filtered = set()
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            attributes = primitive.get("attributes", {})
            if compression.DRACO in (primitive.get("extensions") or {}) or "TANGENT" not in attributes:
                continue
            normal = accessors[attributes["NORMAL"]] if "NORMAL" in attributes else None
            tangent = accessors[attributes["TANGENT"]]
            if normal is None or normal["componentType"] not in (5120, 5122) or not normal.get("normalized"):
                continue
            view = tangent.get("bufferView")
            users = [a for a in accessors if a.get("bufferView") == view]
            if tangent["componentType"] != FLOAT or view is None or builder.origins[view] is not None or len(users) != 1:
                continue
            values = builder_values(builder, attributes["TANGENT"], normalize=True)
            if values is None or "sparse" in tangent:
                continue
            bits = 8 if normal["componentType"] == 5120 else 16
            builder.views[view] = octahedral(values, bits).tobytes()
            tangent["componentType"] = normal["componentType"]
            tangent["normalized"] = True
            tangent.pop("byteOffset", None)
            tree["bufferViews"][view]["byteStride"] = 4 if bits == 8 else 8
            filtered.add(view)
    return filtered


def encode_meshopt_views(builder, name: str) -> None:
    """Compress with EXT_meshopt_compression (``name``) each view that holds one kind of stream
    only (vertex attributes, triangle or other indices); a view shared by kinds, or holding
    anything else, stays plain, and a view the input had compressed is copied as it was."""
    meshopt = compression.import_meshoptimizer()
    filtered = _filtered_tangents(builder)
    roles, users = _view_roles(builder.json)
    for index, view in enumerate(builder.json.get("bufferViews", [])):
        origin = builder.origins[index]
        if origin is not None and origin[0] == name:
            # An input view is never rewritten: its stream (vertex, index, animation or any
            # other data) is copied as it was.
            builder.compressed[index] = (name, dict(origin[1]), origin[2])
            continue
        role = roles.get(index, {"other"})
        data = builder.views[index]
        if len(role) != 1 or "other" in role or not len(data):
            continue
        (role,) = role
        if role == "vertex":
            _encode_vertex_view(builder, name, meshopt, index, view, users[index], index in filtered)
        else:
            _encode_index_view(builder, name, meshopt, index, view, users[index], role)


def _view_roles(tree: dict) -> tuple[dict[int, set], dict[int, list]]:
    """(what each buffer view holds: "vertex", "triangles", "indices" or "other", the accessors
    over each view a primitive reads). Views of Draco primitives, sparse data, images and
    accessors no primitive reads are "other"."""
    accessors = tree.get("accessors", [])
    roles: dict[int, set] = {}
    users: dict[int, list] = {}

    def use(accessor_index: int, role: str) -> None:
        accessor = accessors[accessor_index]
        if "bufferView" not in accessor:
            return
        roles.setdefault(accessor["bufferView"], set()).add("other" if "sparse" in accessor else role)
        users.setdefault(accessor["bufferView"], []).append(accessor)

    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            if compression.DRACO in (primitive.get("extensions") or {}):
                continue
            for index in primitive.get("attributes", {}).values():
                use(index, "vertex")
            for target in primitive.get("targets", []) or []:
                for index in target.values():
                    use(index, "vertex")
            if "indices" in primitive:
                use(primitive["indices"], "triangles" if primitive.get("mode", 4) == 4 else "indices")
    _mark_other_views(tree, roles, users)
    return roles, users


def _mark_other_views(tree: dict, roles: dict[int, set], users: dict[int, list]) -> None:
    """Mark "other" the views of sparse data, images and Draco primitives, and those only
    accessors no primitive reads point at."""
    accessors = tree.get("accessors", [])

    def other(view: int) -> None:
        roles.setdefault(view, set()).add("other")

    for accessor in accessors:  # sparse views and accessors nothing above reached
        for key in ("indices", "values"):
            if "sparse" in accessor:
                other(accessor["sparse"][key]["bufferView"])
    referenced = {a["bufferView"] for a in accessors if "bufferView" in a}
    for index in range(len(tree.get("bufferViews", []))):
        if index in referenced and index not in users:
            other(index)
    for image in images_of(tree):
        if isinstance(image, dict) and "bufferView" in image:
            other(image["bufferView"])
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            draco = (primitive.get("extensions") or {}).get(compression.DRACO)
            if draco is not None:
                other(draco["bufferView"])


def _encode_vertex_view(builder, name: str, meshopt, index: int, view: dict, users: list, filtered: bool) -> None:
    """An ATTRIBUTES stream (OCTAHEDRAL-filtered for quantized tangents), if the view's stride allows one."""
    data = builder.views[index]
    stride = _vertex_stride(view, users, len(data))
    if stride is None:
        return
    extension = {"byteStride": stride, "mode": "ATTRIBUTES", "count": len(data) // stride}
    if filtered:
        extension["filter"] = "OCTAHEDRAL"
    builder.compressed[index] = (name, extension, compression.encode_meshopt_vertices(meshopt, bytes(data), stride))
    if "byteStride" in view or len(users) == 1:
        view["byteStride"] = stride
    view["target"] = ARRAY_BUFFER


def _encode_index_view(builder, name: str, meshopt, index: int, view: dict, users: list, role: str) -> None:
    """A TRIANGLES stream where every accessor over the view reads whole triangles, else INDICES;
    a view of mixed or odd index sizes stays plain."""
    data = builder.views[index]
    sizes = {COMPONENT_DTYPES[a["componentType"]].itemsize for a in users}
    if len(sizes) != 1 or "byteStride" in view:
        return
    (stride,) = sizes
    if stride not in (2, 4) or len(data) % stride:
        return
    count = len(data) // stride
    mode = "TRIANGLES"
    if role != "triangles" or count % 3 or any(a.get("byteOffset", 0) % (3 * stride) for a in users):
        mode = "INDICES"
    builder.compressed[index] = (
        name,
        {"byteStride": stride, "mode": mode, "count": count},
        compression.encode_meshopt_indices(meshopt, bytes(data), stride, mode),
    )
    view["target"] = ELEMENT_ARRAY_BUFFER


def _vertex_stride(view: dict, users: list, length: int) -> int | None:
    """The element stride of an ATTRIBUTES stream over a vertex view (None: leave it plain)."""
    stride = view.get("byteStride")
    if stride is None:
        sizes = {element_size(a["componentType"], a["type"]) for a in users}
        stride = sizes.pop() if len(sizes) == 1 and len(users) == 1 else 4
    if stride % 4 or stride > 256 or length % stride:
        return None
    return stride


# --- extensions ---------------------------------------------------------------------------------


def update_extensions(builder, mode: str, meshopt_name: str) -> None:
    tree = builder.json
    used = [e for e in tree.get("extensionsUsed", []) or [] if e not in compression.MESHOPT_EXTENSIONS]
    required = [e for e in tree.get("extensionsRequired", []) or [] if e not in compression.MESHOPT_EXTENSIONS]
    has_draco = any(
        compression.DRACO in (primitive.get("extensions") or {})
        for mesh in tree.get("meshes", [])
        for primitive in mesh.get("primitives", [])
    )
    if not has_draco:
        used = [e for e in used if e != compression.DRACO]
        required = [e for e in required if e != compression.DRACO]
    else:
        for names in (used, required):
            if compression.DRACO not in names:
                names.append(compression.DRACO)
    if mode == "meshopt":
        for names in (used, required):
            names.append(meshopt_name)
    if compression.QUANTIZATION in used and not needs_quantization(tree):
        used = [e for e in used if e != compression.QUANTIZATION]
        required = [e for e in required if e != compression.QUANTIZATION]
    for key, names in (("extensionsUsed", used), ("extensionsRequired", required)):
        if names:
            tree[key] = names
        else:
            tree.pop(key, None)


def _needs_quantization(accessor: dict, semantic: str, is_target: bool) -> bool:
    """Whether an attribute (or morph target) accessor's type is one only KHR_mesh_quantization allows."""
    kind = accessor["componentType"]
    if kind == FLOAT:
        return False
    if is_target or semantic in FLOAT_ONLY:
        return True
    return semantic.startswith("TEXCOORD_") and (kind in (5120, 5122) or not accessor.get("normalized"))


def needs_quantization(tree: dict) -> bool:
    """Whether a mesh attribute or morph target accessor uses a component type only
    KHR_mesh_quantization allows."""
    accessors = tree.get("accessors", [])
    for mesh in tree.get("meshes", []):
        for primitive in mesh.get("primitives", []):
            groups = [(primitive.get("attributes", {}), False)] + [(t, True) for t in primitive.get("targets", []) or []]
            for attributes, is_target in groups:
                for semantic, index in attributes.items():
                    if _needs_quantization(accessors[index], semantic, is_target):
                        return True
    return False
