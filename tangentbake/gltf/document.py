"""A glTF 2.0 document in memory: the JSON tree and its buffers, read safely.

We keep the JSON as plain dicts and lists rather than a typed object model (pygltflib and
similar) because the writer's promise is to keep *everything* in the asset, including
extensions and extras no model knows about; a dict round-trips them untouched.

Reading rules:
* .glb: header magic/version/length checked, JSON chunk then optional BIN chunk.
* buffer and image URIs: data: URIs (base64) or relative paths, percent-decoded. A relative path
  that resolves outside the asset's folder (``../``, absolute paths, other schemes) is refused:
  an asset must not make the tool read arbitrary files.
* accessors: any component type, normalized integers, byteStride, sparse substitution; every
  read is bounds-checked against its buffer view and buffer.
"""

from __future__ import annotations

import base64
import json
import os
import struct
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError

GLB_MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
MAX_JSON_BYTES = 512 * 1024 * 1024

COMPONENT_DTYPES = {
    5120: np.dtype("i1"),
    5121: np.dtype("u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
# Decompression extensions whose data we cannot read; their primitives have no plain accessors.
UNSUPPORTED_REQUIRED = {"KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_meshopt_compression"}


@dataclass
class GltfDocument:
    """The JSON tree plus the bytes of every buffer (index-aligned with json['buffers'])."""

    path: Path
    json: dict
    buffers: list[bytes] = field(default_factory=list)
    is_glb: bool = False

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def fail(self, problem: str) -> InputError:
        return InputError(self.path, problem)

    def list(self, name: str) -> list:
        value = self.json.get(name, [])
        if not isinstance(value, list):
            raise self.fail(f"'{name}' is not an array")
        return value


def read_document(path) -> GltfDocument:
    """Read a .gltf or .glb file and every buffer it references."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if path.is_dir():
        raise InputError(path, "is a directory, not a file")
    try:
        data = path.read_bytes()
    except OSError as error:
        raise InputError(path, f"cannot read: {error.strerror or error}") from None
    if len(data) == 0:
        raise InputError(path, "empty file")
    binary_chunk = None
    is_glb = data[:4] == b"glTF"
    if is_glb:
        text, binary_chunk = _split_glb(path, data)
    else:
        if path.suffix.lower() == ".glb":
            raise InputError(path, "not a GLB file (bad magic bytes)")
        text = data
    try:
        tree = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(path, f"corrupt glTF JSON ({_short(error)})") from None
    if not isinstance(tree, dict):
        raise InputError(path, "corrupt glTF JSON (the top level is not an object)")
    version = str(tree.get("asset", {}).get("version", "")) if isinstance(tree.get("asset"), dict) else ""
    if not version.startswith("2."):
        raise InputError(path, f"not a glTF 2.0 asset (asset.version is {version or 'missing'})")
    document = GltfDocument(path=path, json=tree, is_glb=is_glb)
    required = set(tree.get("extensionsRequired", []) or [])
    blocked = sorted(required & UNSUPPORTED_REQUIRED)
    if blocked:
        raise InputError(path, f"requires {blocked[0]}, which tangentbake cannot decode — decompress the asset first")
    for index, buffer in enumerate(document.list("buffers")):
        document.buffers.append(_read_buffer(document, index, buffer, binary_chunk))
    return document


def _short(error: Exception) -> str:
    return str(error).splitlines()[0][:120]


def _split_glb(path: Path, data: bytes) -> tuple[bytes, bytes | None]:
    if len(data) < 20:
        raise InputError(path, "truncated GLB (shorter than its header)")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if version != 2:
        raise InputError(path, f"unsupported GLB version {version}")
    if length > len(data):
        raise InputError(path, f"truncated GLB (header says {length} bytes, file has {len(data)})")
    offset = 12
    chunks = []
    view = memoryview(data)  # chunk slices share the file's bytes instead of copying them
    while offset + 8 <= length:
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        start = offset + 8
        if start + chunk_length > length:
            raise InputError(path, "truncated GLB (a chunk runs past the end of the file)")
        chunks.append((chunk_type, view[start : start + chunk_length]))
        offset = start + chunk_length
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise InputError(path, "corrupt GLB (the first chunk is not JSON)")
    if len(chunks[0][1]) > MAX_JSON_BYTES:
        raise InputError(path, "GLB JSON chunk is absurdly large")
    binary = next((chunk for kind, chunk in chunks[1:] if kind == CHUNK_BIN), None)
    return bytes(chunks[0][1]), binary


def resolve_uri(document: GltfDocument, uri: str, what: str) -> Path:
    """The file a relative URI names, refusing anything outside the asset's folder."""
    parsed = urllib.parse.urlsplit(uri)
    if parsed.scheme or parsed.netloc:
        raise document.fail(f"{what} URI '{uri}' is not a relative path (only data: and relative URIs are allowed)")
    relative = urllib.parse.unquote(parsed.path)
    if not relative or os.path.isabs(relative) or relative.startswith(("/", "\\")):
        raise document.fail(f"{what} URI '{uri}' points outside the asset's folder")
    base = document.base_dir.resolve()
    target = (base / relative).resolve()
    if target != base and base not in target.parents:
        raise document.fail(f"{what} URI '{uri}' points outside the asset's folder")
    return target


def decode_data_uri(document: GltfDocument, uri: str, what: str) -> bytes:
    header, _, payload = uri.partition(",")
    if ";base64" not in header:
        raise document.fail(f"{what} data URI is not base64-encoded")
    try:
        return base64.b64decode(payload, validate=True)
    except ValueError:
        raise document.fail(f"{what} data URI holds corrupt base64") from None


def _read_buffer(document: GltfDocument, index: int, buffer: dict, binary_chunk: bytes | None) -> bytes:
    what = f"buffer {index}"
    if not isinstance(buffer, dict) or not isinstance(buffer.get("byteLength"), int):
        raise document.fail(f"{what} has no valid byteLength")
    uri = buffer.get("uri")
    if uri is None:
        if not document.is_glb or index != 0 or binary_chunk is None:
            raise document.fail(f"{what} has no uri and there is no GLB binary chunk")
        data = binary_chunk
    elif uri.startswith("data:"):
        data = decode_data_uri(document, uri, what)
    else:
        target = resolve_uri(document, uri, what)
        if not target.is_file():
            raise document.fail(f"{what} file '{urllib.parse.unquote(uri)}' not found")
        data = target.read_bytes()
    if len(data) < buffer["byteLength"]:
        raise document.fail(f"{what} is truncated ({len(data)} of {buffer['byteLength']} bytes)")
    return data


def buffer_view_bytes(document: GltfDocument, index: int) -> memoryview:
    """The bytes of buffer view ``index`` (bounds-checked)."""
    views = document.list("bufferViews")
    if not (isinstance(index, int) and 0 <= index < len(views)):
        raise document.fail(f"buffer view {index} does not exist")
    view = views[index]
    buffer_index = view.get("buffer")
    if not (isinstance(buffer_index, int) and 0 <= buffer_index < len(document.buffers)):
        raise document.fail(f"bufferViews[{index}] names buffer {buffer_index}, which does not exist")
    start = view.get("byteOffset", 0)
    length = view.get("byteLength", 0)
    data = document.buffers[buffer_index]
    if start < 0 or length < 0 or start + length > len(data):
        raise document.fail(f"bufferViews[{index}] runs past the end of buffer {buffer_index}")
    return memoryview(data)[start : start + length]


def _strided(document: GltfDocument, view_index: int, byte_offset: int, count: int, dtype: np.dtype, width: int, stride: int | None, what: str) -> np.ndarray:
    raw = buffer_view_bytes(document, view_index)
    element = dtype.itemsize * width
    stride = stride or element
    if count == 0:
        return np.zeros((0, width), dtype=dtype)
    needed = byte_offset + stride * (count - 1) + element
    if byte_offset < 0 or needed > len(raw):
        raise document.fail(f"{what} runs past the end of its buffer view")
    if stride == element:
        flat = np.frombuffer(raw, dtype=dtype, count=count * width, offset=byte_offset)
        return flat.reshape(count, width)
    rows = np.frombuffer(raw, dtype=np.uint8, count=needed - byte_offset, offset=byte_offset)
    rows = np.lib.stride_tricks.as_strided(rows, shape=(count, element), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, width)


def read_accessor(document: GltfDocument, index: int, *, normalize: bool = True) -> np.ndarray:
    """Accessor ``index`` as an array of shape (count, components) (or (count,) for SCALAR).

    Floats come out float64; normalized integers are mapped to [0, 1] / [-1, 1] as float64 when
    ``normalize``; other integers keep an integer dtype (int64).
    """
    accessors = document.list("accessors")
    if not (isinstance(index, int) and 0 <= index < len(accessors)):
        raise document.fail(f"accessor {index} does not exist")
    accessor = accessors[index]
    what = f"accessors[{index}]"
    dtype = COMPONENT_DTYPES.get(accessor.get("componentType"))
    width = TYPE_SIZES.get(accessor.get("type"))
    count = accessor.get("count")
    if dtype is None or width is None or not isinstance(count, int) or count < 0:
        raise document.fail(f"{what} has an invalid componentType, type or count")
    if accessor.get("type", "").startswith("MAT") and dtype.itemsize < 4:
        raise document.fail(f"{what}: small-component matrices are not supported")
    if "bufferView" in accessor:
        view = document.list("bufferViews")[accessor["bufferView"]] if isinstance(accessor["bufferView"], int) and 0 <= accessor["bufferView"] < len(document.list("bufferViews")) else None
        if view is None:
            raise document.fail(f"{what} names a buffer view that does not exist")
        values = _strided(document, accessor["bufferView"], accessor.get("byteOffset", 0), count, dtype, width, view.get("byteStride"), what)
        values = values.copy()
    else:
        values = np.zeros((count, width), dtype=dtype)
    sparse = accessor.get("sparse")
    if sparse:
        values = values.copy()
        sparse_count = sparse.get("count", 0)
        index_info = sparse.get("indices", {})
        index_dtype = COMPONENT_DTYPES.get(index_info.get("componentType"))
        if index_dtype is None or index_dtype.kind != "u":
            raise document.fail(f"{what}.sparse has invalid indices")
        positions = _strided(document, index_info.get("bufferView"), index_info.get("byteOffset", 0), sparse_count, index_dtype, 1, None, f"{what}.sparse.indices")[:, 0]
        value_info = sparse.get("values", {})
        replacement = _strided(document, value_info.get("bufferView"), value_info.get("byteOffset", 0), sparse_count, dtype, width, None, f"{what}.sparse.values")
        if len(positions) and int(positions.max()) >= count:
            raise document.fail(f"{what}.sparse indices are out of range")
        values[positions.astype(np.int64)] = replacement
    if dtype.kind == "f":
        out = values.astype(np.float64)
    elif accessor.get("normalized") and normalize:
        out = _dequantize(values, dtype)
    else:
        out = values.astype(np.int64)
    return out[:, 0] if width == 1 else out


def _dequantize(values: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """glTF normalized-integer decoding (spec 3.11: signed values clamp at -1)."""
    info = np.iinfo(dtype)
    if info.min == 0:
        return values.astype(np.float64) / info.max
    return np.maximum(values.astype(np.float64) / info.max, -1.0)


def quantize(values: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The inverse of normalized decoding, rounding to nearest."""
    info = np.iinfo(dtype)
    low = 0.0 if info.min == 0 else -1.0
    return np.round(np.clip(values, low, 1.0) * info.max).astype(dtype)
