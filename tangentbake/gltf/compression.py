"""Compressed glTF geometry read: KHR_draco_mesh_compression and EXT_meshopt_compression.

Decoding happens once, when the document is read (tangentbake/gltf/document.py), and its result
is an overlay every reader of accessors sees through :func:`~tangentbake.gltf.document.read_accessor`:

* meshopt: every bufferView with ``EXT_meshopt_compression`` (or ``KHR_meshopt_compression``,
  the same bitstream) is decoded to the bytes its uncompressed fallback would hold
  (``document.decoded_views``); the views' accessors then read as plain ones (quantized ones too:
  KHR_mesh_quantization is plain glTF data). A fallback buffer (``"fallback": true``) is never
  read: its views are served from the decoded bytes only.
* Draco: each primitive's Draco bufferView is decoded through DracoPy; every attribute the
  extension's ``attributes`` map names is read by its Draco unique id (TEXCOORD_1, TANGENT and
  generic attributes included) and stored for its accessor (``document.decoded_accessors``), the
  faces for the indices accessor.

Every decoder failure is an :class:`~tangentbake.errors.InputError` naming the file and the
view; sizes are checked against the JSON before anything is allocated. meshoptimizer is an
optional extra: without it, a meshopt file is a :class:`~tangentbake.errors.MissingDependency`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, MissingDependency
from ..io.quiet import native_output

MESHOPT_EXTENSIONS = ("EXT_meshopt_compression", "KHR_meshopt_compression")
DRACO = "KHR_draco_mesh_compression"
QUANTIZATION = "KHR_mesh_quantization"
MESHOPT_MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
MESHOPT_FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL")
# All decoded meshopt views of one document together (the fallback buffer's byteLength is only a
# claim until the bytes are decoded).
MAX_DECODED_BYTES = 4 << 30
MAX_RATIO = 256  # decoded bytes per stream byte accepted


def meshopt_extension(view: dict) -> tuple[str, dict] | tuple[None, None]:
    """(extension name, its object) of a meshopt-compressed bufferView, else (None, None)."""
    extensions = view.get("extensions") or {}
    for name in MESHOPT_EXTENSIONS:
        if name in extensions:
            return name, extensions[name]
    return None, None


def is_fallback_buffer(buffer: dict) -> bool:
    """A buffer that only gives meshopt views their uncompressed addresses (no data to read)."""
    extensions = buffer.get("extensions") or {}
    return any(bool((extensions.get(name) or {}).get("fallback")) for name in MESHOPT_EXTENSIONS)


def import_meshoptimizer():
    try:
        import meshoptimizer
    except ImportError:
        raise MissingDependency("meshoptimizer", "reading or writing EXT_meshopt_compression", "meshopt") from None
    return meshoptimizer


def import_draco():
    try:
        import DracoPy
    except ImportError:
        raise MissingDependency("DracoPy", "reading or writing KHR_draco_mesh_compression") from None
    return DracoPy


# --- meshopt ------------------------------------------------------------------------------------


def check_meshopt_view(document, index: int, view: dict) -> None:
    """The parameters of a meshopt view fit its mode, filter and uncompressed size (spec rules)."""
    name, extension = meshopt_extension(view)
    where = f"/bufferViews/{index}/extensions/{name}"
    mode, stride, count = extension["mode"], extension["byteStride"], extension["count"]
    filter_name = extension.get("filter", "NONE")
    if mode == "ATTRIBUTES":
        if stride % 4 or not 4 <= stride <= 256:
            raise document.fail(f"{where}/byteStride: {stride} is not a multiple of 4 between 4 and 256 (mode ATTRIBUTES)")
        allowed = {"NONE": None, "OCTAHEDRAL": (4, 8), "QUATERNION": (8,), "EXPONENTIAL": None}[filter_name]
        if allowed is not None and stride not in allowed:
            raise document.fail(f"{where}/byteStride: {stride} does not fit the {filter_name} filter")
    else:
        if stride not in (2, 4):
            raise document.fail(f"{where}/byteStride: {stride} is not 2 or 4 (mode {mode})")
        if filter_name != "NONE":
            raise document.fail(f"{where}/filter: {filter_name} is only allowed in mode ATTRIBUTES")
        if mode == "TRIANGLES" and count % 3:
            raise document.fail(f"{where}/count: {count} is not a multiple of 3 (mode TRIANGLES)")
    if count * stride != view["byteLength"]:
        raise document.fail(f"{where}: {count} elements of {stride} bytes do not fill the view's {view['byteLength']} bytes")
    source = extension["buffer"]
    start, length = extension.get("byteOffset", 0), extension["byteLength"]
    if count * stride > MAX_RATIO * length + 4096:
        # No meshopt stream expands that much (the vertex codec's densest blocks are 64:1), so
        # the claim is refused before its output is allocated.
        raise document.fail(f"{where}: {count * stride} bytes claimed from a stream of {length} bytes")
    if is_fallback_buffer(document.json["buffers"][source]):
        raise document.fail(f"{where}/buffer: buffer {source} is a fallback buffer and holds no data")
    if start + length > len(document.buffers[source]):
        raise document.fail(
            f"{where}: bytes {start}..{start + length} run past the end of buffer {source} "
            f"({len(document.buffers[source])} bytes)"
        )


def decode_meshopt_views(document) -> dict[int, bytes]:
    """The uncompressed bytes of every meshopt view of ``document`` (checked by check_meshopt_view)."""
    views = document.list("bufferViews")
    compressed = [(i, view) for i, view in enumerate(views) if meshopt_extension(view)[0]]
    if not compressed:
        return {}
    total = sum(view["byteLength"] for _, view in compressed)
    if total > MAX_DECODED_BYTES:
        raise document.fail(f"meshopt views decode to {total} bytes, more than tangentbake accepts ({MAX_DECODED_BYTES})")
    meshopt = import_meshoptimizer()
    decoded = {}
    for index, view in compressed:
        decoded[index] = _decode_meshopt_view(document, meshopt, index, view)
    return decoded


def _decode_meshopt_view(document, meshopt, index: int, view: dict) -> bytes:
    name, extension = meshopt_extension(view)
    start, length = extension.get("byteOffset", 0), extension["byteLength"]
    source = bytes(memoryview(document.buffers[extension["buffer"]])[start : start + length])
    count, stride, mode = extension["count"], extension["byteStride"], extension["mode"]
    filter_name = extension.get("filter", "NONE")
    if count == 0:
        return b""
    try:
        with native_output():
            if mode == "ATTRIBUTES":
                if name == "EXT_meshopt_compression" and meshopt.decode_vertex_version(source) != 0:
                    raise ValueError("not a version 0 vertex stream, which EXT_meshopt_compression requires")
                raw = np.ascontiguousarray(meshopt.decode_vertex_buffer(count, stride, source)).view(np.uint8)
                raw = raw.reshape(count, stride)
                if filter_name != "NONE":
                    unfilter = {
                        "OCTAHEDRAL": meshopt.decode_filter_oct,
                        "QUATERNION": meshopt.decode_filter_quat,
                        "EXPONENTIAL": meshopt.decode_filter_exp,
                    }[filter_name]
                    raw = np.ascontiguousarray(unfilter(raw, count, stride)).view(np.uint8)
            elif mode == "TRIANGLES":
                raw = np.ascontiguousarray(meshopt.decode_index_buffer(count, stride, source)).view(np.uint8)
            else:
                raw = np.ascontiguousarray(meshopt.decode_index_sequence(count, stride, source)).view(np.uint8)
    except (ValueError, RuntimeError, TypeError, OverflowError) as error:
        raise InputError(
            document.path, f"buffer view {index}: corrupt {name} data ({str(error).splitlines()[0][:120] or 'decoding failed'})"
        ) from None
    # The index decoders return uint32 whatever the index size; a 2-byte stream fills the front.
    data = raw.reshape(-1)[: count * stride].tobytes()
    if len(data) != count * stride:
        raise InputError(
            document.path, f"buffer view {index}: corrupt {name} data (decoded {len(data)} of {count * stride} bytes)"
        )
    return data


# --- Draco --------------------------------------------------------------------------------------


def decode_draco_primitives(document, view_bytes, accessor_format) -> dict[int, np.ndarray]:
    """Decoded values (count, components) in each accessor's component type, for every accessor a
    Draco primitive's extension names (attributes by unique id; indices from the faces).

    view_bytes(document, index): a buffer view's bytes; accessor_format(accessor): its (numpy
    component dtype, components per element)."""
    decoded: dict[int, np.ndarray] = {}
    draco = None
    for mesh_index, mesh in enumerate(document.list("meshes")):
        for primitive_index, primitive in enumerate(mesh.get("primitives", [])):
            extension = (primitive.get("extensions") or {}).get(DRACO)
            if extension is None:
                continue
            what = f"mesh {mesh_index} primitive {primitive_index}"
            if primitive.get("mode", 4) != 4:
                raise document.fail(f"{what}: tangentbake reads {DRACO} triangle lists only, not mode {primitive['mode']}")
            if draco is None:
                draco = import_draco()
            faces, values = _decode_draco(document, what, draco, bytes(view_bytes(document, extension["bufferView"])), extension)
            results = _draco_accessors(document, what, primitive, faces, values, accessor_format)
            for index, array in results.items():
                if index in decoded and not np.array_equal(decoded[index], array):
                    raise document.fail(f"accessor {index} is decoded differently by two {DRACO} primitives")
                decoded[index] = array
    return decoded


def _decode_draco(document, what: str, draco, data: bytes, extension: dict):
    """(the faces, flat; each semantic's decoded attribute or None) of one primitive's Draco data."""
    try:
        with native_output():
            mesh_data = draco.decode(data)
            faces = getattr(mesh_data, "faces", None)
            values = {semantic: mesh_data.get_attribute_by_unique_id(uid) for semantic, uid in extension["attributes"].items()}
    except Exception as error:  # DracoPy raises its own classes and ValueError/RuntimeError
        reason = str(error).splitlines()[0][:120] if str(error) else type(error).__name__
        raise document.fail(f"{what}: corrupt {DRACO} data in buffer view {extension['bufferView']} ({reason})") from None
    if faces is None:
        raise document.fail(f"{what}: the {DRACO} data is a point cloud, not a mesh")
    return np.asarray(faces).reshape(-1), values


def _draco_accessors(document, what: str, primitive: dict, faces: np.ndarray, values: dict, accessor_format) -> dict:
    """The values of each accessor of one Draco primitive, checked against what its accessors say."""
    extension = primitive["extensions"][DRACO]
    accessors = document.list("accessors")
    results = {}
    for semantic, attribute in values.items():
        if semantic not in primitive["attributes"]:
            raise document.fail(f"{what}: {DRACO} names {semantic}, which the primitive's attributes do not")
        if attribute is None:
            uid = extension["attributes"][semantic]
            raise document.fail(f"{what}: the {DRACO} data has no attribute with unique id {uid} ({semantic})")
        index = primitive["attributes"][semantic]
        results[index] = _draco_attribute(document, what, semantic, attribute, index, accessors[index], accessor_format)
    counts = {accessors[i]["count"] for i in results}
    if len(counts) > 1:
        raise document.fail(f"{what}: the {DRACO} attributes decode to different vertex counts")
    vertex_count = counts.pop() if counts else 0
    if len(faces) and int(faces.max()) >= vertex_count:
        raise document.fail(f"{what}: the {DRACO} faces name vertices beyond the {vertex_count} decoded")
    if "indices" in primitive:
        index = primitive["indices"]
        results[index] = _draco_indices(document, what, faces, index, accessors[index], accessor_format)
    elif not np.array_equal(faces, np.arange(len(faces))):
        raise document.fail(f"{what}: a {DRACO} primitive without indices decodes to shared vertices")
    return results


def _draco_attribute(document, what: str, semantic: str, attribute: dict, index: int, accessor: dict, accessor_format):
    """One decoded attribute in its accessor's component type, refused if its shape, kind or
    range is not the accessor's."""
    dtype, width = accessor_format(accessor)
    array = np.asarray(attribute["data"])
    array = array.reshape(len(array), -1) if array.ndim else array.reshape(0, 1)
    if array.shape != (accessor["count"], width):
        raise document.fail(
            f"{what}: {semantic} decodes to {array.shape[0]} values of {array.shape[1]} components; "
            f"accessor {index} says {accessor['count']} of {width}"
        )
    if (dtype.kind == "f") != (array.dtype.kind == "f"):
        raise document.fail(f"{what}: {semantic} decodes to {array.dtype.name} values for a {dtype.name} accessor")
    if dtype.kind != "f" and array.size and (array.min() < np.iinfo(dtype).min or array.max() > np.iinfo(dtype).max):
        raise document.fail(f"{what}: {semantic} decodes to values outside its {dtype.name} accessor's range")
    return np.ascontiguousarray(array.astype(dtype))


def _draco_indices(document, what: str, faces: np.ndarray, index: int, accessor: dict, accessor_format) -> np.ndarray:
    """The decoded faces as the indices accessor's values, refused if they do not fit it."""
    dtype, _ = accessor_format(accessor)
    if accessor["count"] != len(faces):
        raise document.fail(
            f"{what}: the {DRACO} data decodes to {len(faces)} indices; accessor {index} says {accessor['count']}"
        )
    if dtype.kind == "f" or (len(faces) and int(faces.max()) > np.iinfo(dtype).max):
        raise document.fail(f"{what}: the {DRACO} indices do not fit accessor {index}")
    return faces.astype(dtype).reshape(-1, 1)


# --- encoding -----------------------------------------------------------------------------------

# Draco quantization of the attributes it quantizes itself (glTF-Transform's defaults); every
# other attribute, TANGENT included, is stored as float32, unquantized, so TANGENT is never
# coarser than NORMAL. docs/bake.md#compression.
DRACO_POSITION_BITS = 14
DRACO_NORMAL_BITS = 10
DRACO_TEXCOORD_BITS = 12
DRACO_COMPRESSION_LEVEL = 7


def encode_meshopt_vertices(meshopt, data: bytes, stride: int) -> bytes:
    """One ATTRIBUTES stream (vertex codec version 0, the one EXT_meshopt_compression allows)."""
    count = len(data) // stride
    meshopt.encode_vertex_version(0)
    rows = np.frombuffer(data, dtype=np.uint8).reshape(count, stride)
    return bytes(meshopt.encode_vertex_buffer(rows, count, stride))


def encode_meshopt_indices(meshopt, data: bytes, stride: int, mode: str) -> bytes:
    """One TRIANGLES or INDICES stream of 2- or 4-byte indices."""
    indices = np.frombuffer(data, dtype="<u2" if stride == 2 else "<u4").astype(np.uint32)
    vertex_count = int(indices.max()) + 1 if len(indices) else 0
    encode = meshopt.encode_index_buffer if mode == "TRIANGLES" else meshopt.encode_index_sequence
    return bytes(encode(indices, len(indices), vertex_count))


def encode_draco(path, positions, faces, normals, texcoord, generic: dict, preserve_order: bool):
    """A Draco mesh of float64 positions (n, 3), int faces (m, 3), optional normals and first UV
    set, and generic float32 attributes {unique id: (n, k)}; returns (bytes, decoded mesh) (the
    decode gives the vertex order and the values a reader will see)."""
    draco = import_draco()
    try:
        with native_output():
            data = draco.encode(
                np.ascontiguousarray(positions, dtype=np.float64),
                np.ascontiguousarray(faces, dtype=np.uint32),
                quantization_bits=DRACO_POSITION_BITS,
                compression_level=DRACO_COMPRESSION_LEVEL,
                preserve_order=preserve_order,
                normals=None if normals is None else np.ascontiguousarray(normals, dtype=np.float64),
                tex_coord=None if texcoord is None else np.ascontiguousarray(texcoord, dtype=np.float64),
                generic_attributes={uid: np.ascontiguousarray(v, dtype=np.float32) for uid, v in generic.items()} or None,
                normal_quantization_bits=DRACO_NORMAL_BITS,
                tex_coord_quantization_bits=DRACO_TEXCOORD_BITS,
            )
            decoded = draco.decode(data)
    except Exception as error:  # noqa: BLE001 - DracoPy's own exception classes
        from ..errors import OutputError

        raise OutputError(
            f"{path}: Draco encoding failed ({str(error).splitlines()[0][:120] if str(error) else type(error).__name__})"
        ) from None
    return bytes(data), decoded
