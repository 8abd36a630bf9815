"""A glTF 2.0 document in memory: the JSON tree and its buffers, read safely.

We keep the JSON as plain dicts and lists rather than a typed object model (pygltflib and
similar) because the writer's promise is to keep *everything* in the asset, including
extensions and extras no model knows about; a dict round-trips them untouched.

Reading rules (every refusal is one :class:`InputError` naming the file and, for the JSON, the
JSON pointer of the offending value):

* .glb: header magic/version/length checked, JSON chunk then optional BIN chunk.
* JSON: at most ``MAX_JSON_DEPTH`` levels of nesting; no integer longer than ``MAX_INT_DIGITS``
  digits, no number that is not finite as a double, no NaN/Infinity tokens.
* structure (:func:`check_structure`): every property of the core schema the package or the
  writer follows has its JSON type (an object where an object belongs, an integer — not a float
  like 1.0, not a boolean — where an integer belongs), required properties are present, and
  every index names an existing object: scene, scenes, nodes (children form trees, no cycles),
  meshes and primitives (attributes, indices, material, morph targets), accessors (sparse),
  buffer views, buffers, images, textures, samplers, materials (every ``*Texture`` textureInfo,
  in the core and in KHR_materials_* extensions, and its KHR_texture_transform), skins,
  animations, EXT_mesh_gpu_instancing, KHR_lights_punctual, KHR_materials_variants,
  KHR_draco_mesh_compression (bufferView, attributes), EXT_meshopt_compression (each view's
  stream parameters, the fallback buffer flag).
* compressed geometry (tangentbake/gltf/compression.py): meshopt views are decoded after the
  layouts of the views are checked and before any accessor is read; Draco primitives after the
  accessor layouts, into values that :func:`read_accessor` returns for their accessors.
* buffer and image URIs (:func:`uri_relative_path`, :func:`resolve_uri`): data: URIs (base64) or
  relative paths. The path is percent-decoded, backslashes read as separators and dot segments
  removed as a URI resolver does (so ``link/../..`` is ``..`` whatever ``link`` is); what is
  left must not start with ``..``, be absolute or hold a NUL byte, and the real path of the
  file it names (symlinks resolved) must lie inside the real path of the asset's folder. Any
  scheme but data:, a host, control characters and symlink loops are refused. An asset must
  not make the tool read arbitrary files (nor the writer write outside its output folder).
* buffers: a file or data URI shorter than byteLength is refused; only byteLength bytes are kept.
* layouts (:func:`check_layouts`), before any accessor is read: buffer views lie inside their
  buffer's byteLength; byteStride is 4..252, a multiple of the component size and at least the
  element size; each accessor's byteOffset + stride * (count - 1) + element size fits its buffer
  view, and starts (buffer view offset plus its own) on a multiple of its component size; an
  accessor without a buffer view (zeros plus sparse values) holds at most
  ``MAX_SYNTHETIC_BYTES``, all of them together ``MAX_SYNTHETIC_TOTAL``; sparse counts are at
  most the accessor's count, their index and value views hold them, and sparse indices strictly
  increase below the count (glTF 2.0 3.6.2.3).
"""

from __future__ import annotations

import base64
import errno
import json
import math
import mmap
import os
import re
import struct
import urllib.parse
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import compression
from .uris import MAX_URI_IN_MESSAGE, UriRefused, describe, relative_uri_path  # noqa: F401 (re-exported)
from .uris import shown as _shown

GLB_MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
MAX_JSON_BYTES = 512 * 1024 * 1024
MAX_JSON_DEPTH = 64  # real assets nest about 8 levels; extras a few more
MAX_INT_DIGITS = 309  # anything longer is beyond every double, and Python refuses 4300+ digits
MAX_SYNTHETIC_BYTES = 256 * 1024 * 1024  # one accessor without a buffer view, as stored
MAX_SYNTHETIC_TOTAL = 1024 * 1024 * 1024  # all of them

COMPONENT_DTYPES = {
    5120: np.dtype("i1"),
    5121: np.dtype("u1"),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
SPARSE_INDEX_TYPES = (5121, 5123, 5125)
PRIMITIVE_MODES = range(7)
VIEW_TARGETS = (34962, 34963)
TOP_LEVEL_ARRAYS = {
    "accessors": "accessor",
    "animations": "animation",
    "buffers": "buffer",
    "bufferViews": "buffer view",
    "cameras": "camera",
    "images": "image",
    "materials": "material",
    "meshes": "mesh",
    "nodes": "node",
    "samplers": "sampler",
    "scenes": "scene",
    "skins": "skin",
    "textures": "texture",
}
# Control characters are not allowed in a URI (a resolver would silently drop tabs and newlines).


@dataclass
class GltfDocument:
    """The JSON tree plus the bytes of every buffer (index-aligned with json['buffers'])."""

    path: Path
    json: dict
    buffers: list[bytes] = field(default_factory=list)
    is_glb: bool = False
    # Compressed data, decoded once on reading (tangentbake/gltf/compression.py): the bytes of
    # meshopt views and the values of accessors a Draco primitive names.
    decoded_views: dict = field(default_factory=dict)
    decoded_accessors: dict = field(default_factory=dict)

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def fail(self, problem: str) -> InputError:
        return InputError(self.path, problem)

    def list(self, name: str) -> list:
        value = self.json.get(name, [])
        if not isinstance(value, list):
            raise self.fail(f"/{name}: expected an array, got {describe(value)}")
        return value


def read_document(path) -> GltfDocument:
    """Read a .gltf or .glb file and every buffer it references; check it before any use."""
    path = Path(path)
    try:
        exists, is_dir = path.exists(), path.is_dir()
    except (OSError, ValueError) as error:  # a NUL byte, a name too long
        raise InputError(path, f"cannot read: {_os_reason(error)}") from None
    if not exists:
        raise InputError(path, "file not found")
    if is_dir:
        raise InputError(path, "is a directory, not a file")
    try:
        data = _file_bytes(path)
    except OSError as error:
        raise InputError(path, f"cannot read: {_os_reason(error)}") from None
    if len(data) == 0:
        raise InputError(path, "empty file")
    binary_chunk = None
    is_glb = data[:4] == b"glTF"
    if is_glb:
        text, binary_chunk = _split_glb(path, data)
    else:
        if path.suffix.lower() == ".glb":
            raise InputError(path, "not a GLB file (bad magic bytes)")
        if len(data) > MAX_JSON_BYTES:
            raise InputError(path, "glTF JSON is absurdly large")
        text = data
    tree = parse_json(path, text)
    if not isinstance(tree, dict):
        raise InputError(path, "corrupt glTF JSON (the top level is not an object)")
    version = str(tree.get("asset", {}).get("version", "")) if isinstance(tree.get("asset"), dict) else ""
    if not version.startswith("2."):
        raise InputError(path, f"not a glTF 2.0 asset (asset.version is {version or 'missing'})")
    document = GltfDocument(path=path, json=tree, is_glb=is_glb)
    check_structure(document)
    for index, image in enumerate(document.list("images")):
        # Refused here (no file is touched yet) rather than when an image is first used.
        if "uri" in image and not image["uri"].startswith("data:"):
            uri_relative_path(document, image["uri"], f"image {index}")
    for index, buffer in enumerate(document.list("buffers")):
        document.buffers.append(_read_buffer(document, index, buffer, binary_chunk))
    for index in range(len(document.list("bufferViews"))):
        _view_span(document, index)
    document.decoded_views = compression.decode_meshopt_views(document)
    check_layouts(document)
    document.decoded_accessors = compression.decode_draco_primitives(
        document, buffer_view_bytes, lambda accessor: (COMPONENT_DTYPES[accessor["componentType"]], TYPE_SIZES[accessor["type"]])
    )
    return document


def _os_reason(error: BaseException) -> str:
    return getattr(error, "strerror", None) or str(error)


def _short(error: Exception) -> str:
    return str(error).splitlines()[0][:120]


MAP_AT_LEAST = 1 << 20  # a GLB at least this large is mapped instead of read


class MappedFile(mmap.mmap):
    """A file mapped read-only, with a descriptor of its own (``descriptor``, closed with the
    mapping) for the writer to copy the views it keeps straight from the file (mapped_source),
    its ``path``, and ``stamp``, the file's size and modification time when it was mapped
    (check_unchanged)."""


def _file_bytes(path: Path):
    """The file's bytes: a large GLB mapped read-only with its pages mapped at once (MAP_POPULATE:
    the page cache's pages themselves, where reading copies all of them into a new buffer that is
    faulted in page by page; 28 MB: about 17 ms less), anything else read. Mapping is POSIX only;
    where it fails the file is read."""
    with open(path, "rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        if size >= MAP_AT_LEAST and path.suffix.lower() == ".glb" and os.name == "posix":
            try:
                mapped = MappedFile(
                    handle.fileno(), 0, flags=mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0), prot=mmap.PROT_READ
                )
            except (OSError, ValueError):
                pass
            else:
                mapped.descriptor = os.dup(handle.fileno())
                weakref.finalize(mapped, os.close, mapped.descriptor)
                mapped.path, mapped.stamp = path, _stamp(os.fstat(mapped.descriptor))
                return mapped
        return handle.read()


def _stamp(status: os.stat_result) -> tuple[int, int]:
    return status.st_size, status.st_mtime_ns


def check_unchanged(mapped) -> None:
    """InputError when the mapped file was rewritten in place since it was mapped (its size or
    modification time differ): its pages then hold other bytes than those read, and an output
    made from both would be wrong without a sign. Checked when the reader is done and before and
    after the writer uses the mapping, so a rewrite is reported instead of baked. (A file
    replaced by a rename, the usual way to write one, leaves the mapped one as it was.)"""
    if not isinstance(mapped, MappedFile) or mapped.closed:
        return
    try:
        now = _stamp(os.fstat(mapped.descriptor))
    except OSError as error:
        raise InputError(mapped.path, f"cannot read: {_os_reason(error)}") from None
    if now != mapped.stamp:
        raise InputError(mapped.path, "changed while it was being read (rewritten in place during the bake); nothing written")


def check_document_unchanged(document: GltfDocument) -> None:
    """check_unchanged for every buffer of ``document`` that is a view of a mapped file."""
    for buffer in document.buffers:
        if isinstance(buffer, memoryview):
            check_unchanged(buffer.obj)


def release_mapped_pages(document: GltfDocument) -> None:
    """Unmap the pages of a mapped GLB (_file_bytes) from this process once its accessors are
    read: the bytes stay valid (the file's pages stay in the page cache and are mapped again where
    they are read: the writer's checks release them again, release_mapped, and its copy does not
    map them, mapped_source), but the process no longer holds the input's size beside the arrays
    made from it (28 MB of the 1M-triangle bake's peak)."""
    for buffer in document.buffers:
        release_mapped(buffer)


def release_mapped(view) -> None:
    """Unmap the pages under ``view`` if it is a view of a mapped file (else nothing)."""
    source = mapped_source(view)
    if source is None or not len(view):
        return
    first = source[1] // mmap.PAGESIZE * mmap.PAGESIZE
    view.obj.madvise(mmap.MADV_DONTNEED, first, source[1] + len(view) - first)


def mapped_source(view) -> tuple[int, int] | None:
    """(descriptor, offset in the file) of a view of a mapped file (_file_bytes), else None."""
    mapped = view.obj if isinstance(view, memoryview) else None
    if not isinstance(mapped, MappedFile) or mapped.closed:
        return None
    return mapped.descriptor, _address(view) - _address(mapped)


def _address(buffer) -> int:
    """Where a buffer's bytes begin in memory (to place a view inside its mapping)."""
    return np.frombuffer(buffer, dtype=np.uint8).__array_interface__["data"][0]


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


# --- JSON ---------------------------------------------------------------------------------------


class _Refused:
    """Stands in for a JSON number we refuse, so the check below can name its JSON pointer."""

    __slots__ = ("problem",)

    def __init__(self, problem: str):
        self.problem = problem


def _parse_int(text: str):
    digits = len(text) - text.startswith("-")
    return int(text) if digits <= MAX_INT_DIGITS else _Refused(f"an integer with {digits} digits is out of range")


def _parse_float(text: str):
    value = float(text)
    return value if math.isfinite(value) else _Refused(f"the number {text[:24]}{'...' if len(text) > 24 else ''} is out of range")


def _parse_constant(text: str):
    return _Refused(f"{text} is not a JSON number")


def pointer_token(key) -> str:
    """One JSON pointer reference token (RFC 6901: '~' is '~0', '/' is '~1')."""
    return str(key).replace("~", "~0").replace("/", "~1")


def parse_json(path, text: bytes):
    """The JSON tree of ``text``; refuses deep nesting and numbers outside double range."""
    try:
        decoded = text.decode("utf-8")
        tree = json.loads(decoded, parse_int=_parse_int, parse_float=_parse_float, parse_constant=_parse_constant)
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(path, f"corrupt glTF JSON ({_short(error)})") from None
    except RecursionError:
        raise InputError(path, f"{_deep_pointer(decoded)}: nested more than {MAX_JSON_DEPTH} levels deep") from None
    if type(tree) is _Refused:
        raise InputError(path, f"the top level: {tree.problem}")
    if type(tree) not in (dict, list):
        return tree
    # One iterative pass over the containers: depth and refused numbers, with their pointers.
    stack = [(tree, None, "", 0)]
    while stack:
        value, parent, token, depth = stack.pop()
        entry = (parent, token)
        if depth > MAX_JSON_DEPTH:
            raise InputError(path, f"{_pointer_of(entry)}: nested more than {MAX_JSON_DEPTH} levels deep")
        items = value.items() if type(value) is dict else enumerate(value)
        for key, item in items:
            kind = type(item)
            if kind is dict or kind is list:
                stack.append((item, entry, key, depth + 1))
            elif kind is _Refused:
                raise InputError(path, f"{_pointer_of((entry, key))}: {item.problem}")
    return tree


def _pointer_of(entry) -> str:
    tokens = []
    while entry is not None and entry[0] is not None:
        entry, token = entry
        tokens.append(pointer_token(token))
    return "".join("/" + token for token in reversed(tokens))


_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{},]')


def _deep_pointer(text: str) -> str:
    """The JSON pointer of the first container nested deeper than MAX_JSON_DEPTH (text is JSON
    that parsed far enough to recurse, so a plain token scan finds it)."""
    frames: list[list] = []  # [is_object, current key or index, expecting a key]
    for match in _TOKENS.finditer(text):
        token = match.group()
        if token in "[{":
            if len(frames) > MAX_JSON_DEPTH:
                break
            frames.append([token == "{", None if token == "{" else 0, token == "{"])
        elif token in "]}":
            if frames:
                frames.pop()
        elif token == ",":
            if frames:
                if frames[-1][0]:
                    frames[-1][2] = True
                else:
                    frames[-1][1] += 1
        elif frames and frames[-1][0] and frames[-1][2]:
            try:
                frames[-1][1] = json.loads(token)
            except ValueError:
                frames[-1][1] = token[1:-1]
            frames[-1][2] = False
    return "".join("/" + pointer_token(frame[1]) for frame in frames)


# --- structure ----------------------------------------------------------------------------------


class _Structure:
    """The core schema checks, each naming the JSON pointer of what it refuses."""

    def __init__(self, document: GltfDocument):
        self.document = document
        self.sizes: dict[str, int] = {}

    def fail(self, pointer: str, problem: str) -> InputError:
        return self.document.fail(f"{pointer or 'the top level'}: {problem}")

    def get(self, owner: dict, pointer: str, key: str, check, *args, required: bool = False):
        """owner[key] checked by ``check(value, pointer, *args)``, or None when absent."""
        if key not in owner:
            if required:
                raise self.fail(pointer, f"the required property '{key}' is missing")
            return None
        return check(owner[key], f"{pointer}/{pointer_token(key)}", *args)

    def object(self, value, pointer: str) -> dict:
        if type(value) is not dict:
            raise self.fail(pointer, f"expected an object, got {describe(value)}")
        return value

    def array(self, value, pointer: str, length: int | None = None, minimum: int = 0) -> list:
        if type(value) is not list:
            raise self.fail(pointer, f"expected an array, got {describe(value)}")
        if length is not None and len(value) != length:
            raise self.fail(pointer, f"expected {length} items, got {len(value)}")
        if len(value) < minimum:
            raise self.fail(pointer, f"expected at least {minimum} item(s), got {len(value)}")
        return value

    def integer(self, value, pointer: str, low: int | None = 0, high: int | None = None) -> int:
        if type(value) is not int:
            raise self.fail(pointer, f"expected an integer, got {describe(value)}")
        if (low is not None and value < low) or (high is not None and value > high):
            bounds = f"at least {low}" if high is None else f"between {low} and {high}"
            raise self.fail(pointer, f"{value} is out of range (must be {bounds})")
        return value

    def number(self, value, pointer: str):
        if type(value) not in (int, float):
            raise self.fail(pointer, f"expected a number, got {describe(value)}")
        return value

    def numbers(self, value, pointer: str, length: int | None = None) -> list:
        for i, item in enumerate(self.array(value, pointer, length)):
            self.number(item, f"{pointer}/{i}")
        return value

    def string(self, value, pointer: str) -> str:
        if type(value) is not str:
            raise self.fail(pointer, f"expected a string, got {describe(value)}")
        return value

    def boolean(self, value, pointer: str) -> bool:
        if type(value) is not bool:
            raise self.fail(pointer, f"expected true or false, got {describe(value)}")
        return value

    def choice(self, value, pointer: str, options) -> object:
        if type(value) not in (int, str) or value not in options:
            shown = repr(value) if type(value) in (int, str) else describe(value)
            raise self.fail(pointer, f"{shown} is not one of {', '.join(map(repr, options))}")
        return value

    def ref(self, value, pointer: str, what: str, size: int | None = None) -> int:
        """An index into the top-level array ``what`` (or a list of ``size`` items named ``what``)."""
        if type(value) is not int:
            raise self.fail(pointer, f"expected an index, got {describe(value)}")
        count = self.sizes.get(what, 0) if size is None else size
        if not 0 <= value < count:
            noun = TOP_LEVEL_ARRAYS.get(what, what)
            raise self.fail(pointer, f"{noun} {value} does not exist (the asset has {count})")
        return value

    def refs(self, value, pointer: str, what: str, size: int | None = None, minimum: int = 0) -> list:
        for i, item in enumerate(self.array(value, pointer, minimum=minimum)):
            self.ref(item, f"{pointer}/{i}", what, size)
        return value

    def attribute_map(self, value, pointer: str) -> dict:
        """{semantic: accessor index}."""
        for key, item in self.object(value, pointer).items():
            self.ref(item, f"{pointer}/{pointer_token(key)}", "accessors")
        return value

    def extensions(self, owner: dict, pointer: str) -> dict:
        """owner.extensions: an object whose every value is an object (glTF 3.12)."""
        found = self.get(owner, pointer, "extensions", self.object) or {}
        for name, value in found.items():
            self.object(value, f"{pointer}/extensions/{pointer_token(name)}")
        return found

    def extension(self, owner: dict, pointer: str, name: str) -> dict | None:
        """owner.extensions[name], checked to be an object."""
        found = self.extensions(owner, pointer)
        return self.get(found, f"{pointer}/extensions", name, self.object)

    # -- the walk --

    def check(self) -> None:
        tree = self.document.json
        self._top_level(tree)
        self.get(tree, "", "scene", self.ref, "scenes")
        for i, scene in enumerate(tree.get("scenes", [])):
            self.get(scene, f"/scenes/{i}", "nodes", self.refs, "nodes")
        for i, node in enumerate(tree.get("nodes", [])):
            self._node(node, f"/nodes/{i}")
        self._hierarchy(tree.get("nodes", []))
        for i, mesh in enumerate(tree.get("meshes", [])):
            self._mesh(mesh, f"/meshes/{i}")
        for i, accessor in enumerate(tree.get("accessors", [])):
            self._accessor(accessor, f"/accessors/{i}")
        for i, view in enumerate(tree.get("bufferViews", [])):
            self._buffer_view(view, f"/bufferViews/{i}")
        for i, buffer in enumerate(tree.get("buffers", [])):
            self._buffer(buffer, f"/buffers/{i}")
        for i, image in enumerate(tree.get("images", [])):
            self._image(image, f"/images/{i}")
        for i, texture in enumerate(tree.get("textures", [])):
            self._texture(texture, f"/textures/{i}")
        for i, sampler in enumerate(tree.get("samplers", [])):
            for key in ("magFilter", "minFilter", "wrapS", "wrapT"):
                self.get(sampler, f"/samplers/{i}", key, self.integer)
        for i, material in enumerate(tree.get("materials", [])):
            self._material(material, f"/materials/{i}")
        for i, skin in enumerate(tree.get("skins", [])):
            pointer = f"/skins/{i}"
            self.get(skin, pointer, "joints", self.refs, "nodes", None, 1, required=True)
            self.get(skin, pointer, "inverseBindMatrices", self.ref, "accessors")
            self.get(skin, pointer, "skeleton", self.ref, "nodes")
        for i, animation in enumerate(tree.get("animations", [])):
            self._animation(animation, f"/animations/{i}")

    def _top_level(self, tree: dict) -> None:
        """The asset, the extension lists, every top-level array (and the lights and variants
        extensions' arrays) as arrays of objects, and their sizes, which every reference is checked against."""
        asset = self.get(tree, "", "asset", self.object, required=True)
        self.get(asset, "/asset", "version", self.string, required=True)
        for key in ("extensionsUsed", "extensionsRequired"):
            for i, name in enumerate(self.get(tree, "", key, self.array) or []):
                self.string(name, f"/{key}/{i}")
        for name in TOP_LEVEL_ARRAYS:
            for i, item in enumerate(self.get(tree, "", name, self.array) or []):
                self.object(item, f"/{name}/{i}")
            self.sizes[name] = len(tree.get(name, []))
        lights = self.extension(tree, "", "KHR_lights_punctual") or {}
        for i, light in enumerate(self.get(lights, "/extensions/KHR_lights_punctual", "lights", self.array) or []):
            self.object(light, f"/extensions/KHR_lights_punctual/lights/{i}")
        self.sizes["light"] = len(lights.get("lights", []))
        variants = self.extension(tree, "", "KHR_materials_variants") or {}
        for i, variant in enumerate(self.get(variants, "/extensions/KHR_materials_variants", "variants", self.array) or []):
            self.object(variant, f"/extensions/KHR_materials_variants/variants/{i}")
        self.sizes["variant"] = len(variants.get("variants", []))

    def _buffer_view(self, view: dict, pointer: str) -> None:
        self.get(view, pointer, "buffer", self.ref, "buffers", required=True)
        self.get(view, pointer, "byteOffset", self.integer)
        self.get(view, pointer, "byteLength", self.integer, required=True)
        self.get(view, pointer, "byteStride", self.integer, 4, 252)
        self.get(view, pointer, "target", self.choice, VIEW_TARGETS)
        for name in compression.MESHOPT_EXTENSIONS:
            meshopt = self.extension(view, pointer, name)
            if meshopt is not None:
                where = f"{pointer}/extensions/{name}"
                self.get(meshopt, where, "buffer", self.ref, "buffers", required=True)
                self.get(meshopt, where, "byteOffset", self.integer)
                self.get(meshopt, where, "byteLength", self.integer, required=True)
                self.get(meshopt, where, "byteStride", self.integer, 1, required=True)
                self.get(meshopt, where, "count", self.integer, required=True)
                self.get(meshopt, where, "mode", self.choice, compression.MESHOPT_MODES, required=True)
                self.get(meshopt, where, "filter", self.choice, compression.MESHOPT_FILTERS)

    def _buffer(self, buffer: dict, pointer: str) -> None:
        self.get(buffer, pointer, "byteLength", self.integer, required=True)
        self.get(buffer, pointer, "uri", self.string)
        for name in compression.MESHOPT_EXTENSIONS:
            meshopt = self.extension(buffer, pointer, name)
            if meshopt is not None:
                self.get(meshopt, f"{pointer}/extensions/{name}", "fallback", self.boolean)

    def _image(self, image: dict, pointer: str) -> None:
        self.get(image, pointer, "uri", self.string)
        self.get(image, pointer, "mimeType", self.string)
        self.get(image, pointer, "bufferView", self.ref, "bufferViews")
        if "uri" in image and "bufferView" in image:
            raise self.fail(pointer, "has both a uri and a bufferView")

    def _texture(self, texture: dict, pointer: str) -> None:
        self.get(texture, pointer, "sampler", self.ref, "samplers")
        self.get(texture, pointer, "source", self.ref, "images")
        for name, extension in self.extensions(texture, pointer).items():
            # KHR_texture_basisu, EXT_texture_webp, EXT_texture_avif, ...: another image.
            self.get(extension, f"{pointer}/extensions/{pointer_token(name)}", "source", self.ref, "images")

    def _node(self, node: dict, pointer: str) -> None:
        self.get(node, pointer, "camera", self.ref, "cameras")
        self.get(node, pointer, "children", self.refs, "nodes")
        self.get(node, pointer, "skin", self.ref, "skins")
        self.get(node, pointer, "mesh", self.ref, "meshes")
        for key, length in (("matrix", 16), ("rotation", 4), ("scale", 3), ("translation", 3), ("weights", None)):
            self.get(node, pointer, key, self.numbers, length)
        instancing = self.extension(node, pointer, "EXT_mesh_gpu_instancing")
        if instancing is not None:
            self.get(instancing, f"{pointer}/extensions/EXT_mesh_gpu_instancing", "attributes", self.attribute_map, required=True)
        light = self.extension(node, pointer, "KHR_lights_punctual")
        if light is not None:
            self.get(light, f"{pointer}/extensions/KHR_lights_punctual", "light", self.ref, "light", required=True)

    def _hierarchy(self, nodes: list) -> None:
        """Every node has at most one parent and no node is its own ancestor (glTF 3.5.3)."""
        parent = [-1] * len(nodes)
        for i, node in enumerate(nodes):
            for j, child in enumerate(node.get("children", [])):
                if child == i:
                    raise self.fail(f"/nodes/{i}/children/{j}", f"node {i} is its own child")
                if parent[child] != -1:
                    raise self.fail(f"/nodes/{i}/children/{j}", f"node {child} already is a child of node {parent[child]}")
                parent[child] = i
        state = [0] * len(nodes)  # 0 unseen, 1 on the current chain, 2 done
        for start in range(len(nodes)):
            chain, node = [], start
            while node != -1 and state[node] == 0:
                state[node] = 1
                chain.append(node)
                node = parent[node]
            if node != -1 and state[node] == 1:
                raise self.fail(f"/nodes/{node}/children", f"the node hierarchy has a cycle through node {node}")
            for visited in chain:
                state[visited] = 2

    def _mesh(self, mesh: dict, pointer: str) -> None:
        primitives = self.get(mesh, pointer, "primitives", self.array, None, 1, required=True)
        self.get(mesh, pointer, "weights", self.numbers)
        for j, primitive in enumerate(primitives):
            where = f"{pointer}/primitives/{j}"
            self.object(primitive, where)
            self.get(primitive, where, "attributes", self.attribute_map, required=True)
            self.get(primitive, where, "indices", self.ref, "accessors")
            self.get(primitive, where, "material", self.ref, "materials")
            self.get(primitive, where, "mode", self.choice, PRIMITIVE_MODES)
            for k, target in enumerate(self.get(primitive, where, "targets", self.array) or []):
                self.attribute_map(target, f"{where}/targets/{k}")
            draco = self.extension(primitive, where, "KHR_draco_mesh_compression")
            if draco is not None:
                base = f"{where}/extensions/KHR_draco_mesh_compression"
                self.get(draco, base, "bufferView", self.ref, "bufferViews", required=True)
                for key, uid in self.get(draco, base, "attributes", self.object, required=True).items():
                    self.integer(uid, f"{base}/attributes/{pointer_token(key)}")
            mapping = self.extension(primitive, where, "KHR_materials_variants")
            if mapping is not None:
                base = f"{where}/extensions/KHR_materials_variants"
                for k, entry in enumerate(self.get(mapping, base, "mappings", self.array, required=True)):
                    self.object(entry, f"{base}/mappings/{k}")
                    self.get(entry, f"{base}/mappings/{k}", "material", self.ref, "materials", required=True)
                    self.get(
                        entry, f"{base}/mappings/{k}", "variants", self.refs, "variant", self.sizes["variant"], required=True
                    )

    def _accessor(self, accessor: dict, pointer: str) -> None:
        self.get(accessor, pointer, "bufferView", self.ref, "bufferViews")
        self.get(accessor, pointer, "byteOffset", self.integer)
        self.get(accessor, pointer, "componentType", self.choice, tuple(COMPONENT_DTYPES), required=True)
        self.get(accessor, pointer, "normalized", self.boolean)
        self.get(accessor, pointer, "count", self.integer, required=True)
        self.get(accessor, pointer, "type", self.choice, tuple(TYPE_SIZES), required=True)
        width = TYPE_SIZES[accessor["type"]]
        for key in ("min", "max"):
            self.get(accessor, pointer, key, self.numbers, width)
        sparse = self.get(accessor, pointer, "sparse", self.object)
        if sparse is not None:
            where = f"{pointer}/sparse"
            self.get(sparse, where, "count", self.integer, 1, required=True)
            indices = self.get(sparse, where, "indices", self.object, required=True)
            self.get(indices, f"{where}/indices", "bufferView", self.ref, "bufferViews", required=True)
            self.get(indices, f"{where}/indices", "byteOffset", self.integer)
            self.get(indices, f"{where}/indices", "componentType", self.choice, SPARSE_INDEX_TYPES, required=True)
            values = self.get(sparse, where, "values", self.object, required=True)
            self.get(values, f"{where}/values", "bufferView", self.ref, "bufferViews", required=True)
            self.get(values, f"{where}/values", "byteOffset", self.integer)

    def _texture_info(self, info, pointer: str) -> None:
        self.object(info, pointer)
        self.get(info, pointer, "index", self.ref, "textures", required=True)
        self.get(info, pointer, "texCoord", self.integer)
        for key in ("scale", "strength"):
            self.get(info, pointer, key, self.number)
        transform = self.extension(info, pointer, "KHR_texture_transform")
        if transform is not None:
            where = f"{pointer}/extensions/KHR_texture_transform"
            self.get(transform, where, "offset", self.numbers, 2)
            self.get(transform, where, "scale", self.numbers, 2)
            self.get(transform, where, "rotation", self.number)
            self.get(transform, where, "texCoord", self.integer)

    def _material(self, material: dict, pointer: str) -> None:
        pbr = self.get(material, pointer, "pbrMetallicRoughness", self.object)
        if pbr is not None:
            for key in ("baseColorTexture", "metallicRoughnessTexture"):
                self.get(pbr, f"{pointer}/pbrMetallicRoughness", key, self._texture_info)
            self.get(pbr, f"{pointer}/pbrMetallicRoughness", "baseColorFactor", self.numbers, 4)
        for key in ("normalTexture", "occlusionTexture", "emissiveTexture"):
            self.get(material, pointer, key, self._texture_info)
        self.get(material, pointer, "emissiveFactor", self.numbers, 3)
        # Every KHR_materials_* (and pbrSpecularGlossiness) names its textureInfos '*Texture'.
        for name, extension in self.extensions(material, pointer).items():
            for key, value in extension.items():
                if key.endswith("Texture"):
                    self._texture_info(value, f"{pointer}/extensions/{pointer_token(name)}/{pointer_token(key)}")

    def _animation(self, animation: dict, pointer: str) -> None:
        samplers = self.get(animation, pointer, "samplers", self.array, required=True)
        for k, sampler in enumerate(samplers):
            where = f"{pointer}/samplers/{k}"
            self.object(sampler, where)
            self.get(sampler, where, "input", self.ref, "accessors", required=True)
            self.get(sampler, where, "output", self.ref, "accessors", required=True)
            self.get(sampler, where, "interpolation", self.string)
        for k, channel in enumerate(self.get(animation, pointer, "channels", self.array, required=True)):
            where = f"{pointer}/channels/{k}"
            self.object(channel, where)
            self.get(channel, where, "sampler", self.ref, "sampler", len(samplers), required=True)
            target = self.get(channel, where, "target", self.object, required=True)
            self.get(target, f"{where}/target", "node", self.ref, "nodes")
            self.get(target, f"{where}/target", "path", self.string, required=True)


def check_structure(document: GltfDocument) -> None:
    """Refuse a document whose JSON the reader, the writer, validate or preview would trip on."""
    _Structure(document).check()


# --- URIs ---------------------------------------------------------------------------------------


def uri_relative_path(document: GltfDocument, uri, what: str) -> str:
    """:func:`relative_uri_path`, refusals as the document's InputError naming ``what``."""
    try:
        return relative_uri_path(uri)
    except UriRefused as refused:
        raise document.fail(f"{what} {refused}") from None


def real_path(path: str, on_loop) -> str:
    """The real path (symlinks resolved) of ``path``, which need not exist; a symlink loop (or a
    path the system cannot resolve) raises ``on_loop(error)``."""
    try:
        return os.path.realpath(path, strict=True)
    except (FileNotFoundError, NotADirectoryError):
        return os.path.realpath(path)
    except OSError as error:
        raise on_loop(error) from None


def inside(path: str, folder: str) -> bool:
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def resolve_uri(document: GltfDocument, uri: str, what: str) -> Path:
    """The real path of the file a relative URI names, refusing anything outside the asset's
    folder (the file need not exist: callers report a missing one)."""
    relative = uri_relative_path(document, uri, what)

    def loop(error: OSError) -> InputError:
        if error.errno == errno.ELOOP:
            return document.fail(f"{what} URI '{_shown(uri)}' goes through a symlink loop")
        return document.fail(f"{what} URI '{_shown(uri)}' cannot be resolved ({_os_reason(error)})")

    base = real_path(os.fspath(document.base_dir.absolute()), loop)
    target = real_path(os.path.join(base, *relative.split("/")), loop)
    if not inside(target, base):
        raise document.fail(f"{what} URI '{_shown(uri)}' points outside the asset's folder")
    return Path(target)


def read_file_bytes(document: GltfDocument, target: Path, what: str) -> bytes:
    """The bytes of a file a URI resolved to, as an InputError if unreadable."""
    try:
        with open(target, "rb") as handle:
            return handle.read()
    except OSError as error:
        raise document.fail(f"{what} file '{target.name}' cannot be read ({_os_reason(error)})") from None


def decode_data_uri(document: GltfDocument, uri: str, what: str) -> bytes:
    header, _, payload = uri.partition(",")
    if ";base64" not in header:
        raise document.fail(f"{what} data URI is not base64-encoded")
    try:
        return base64.b64decode(payload, validate=True)
    except ValueError:
        raise document.fail(f"{what} data URI holds corrupt base64") from None


def _read_buffer(document: GltfDocument, index: int, buffer: dict, binary_chunk) -> bytes:
    what = f"buffer {index}"
    length = buffer["byteLength"]
    uri = buffer.get("uri")
    if compression.is_fallback_buffer(buffer):
        return b""  # never read: its views are served from their decoded meshopt data
    if uri is None:
        if not document.is_glb or index != 0 or binary_chunk is None:
            raise document.fail(f"{what} has no uri and there is no GLB binary chunk")
        data = binary_chunk
    elif uri.startswith("data:"):
        data = decode_data_uri(document, uri, what)
    else:
        target = resolve_uri(document, uri, what)
        if not target.is_file():
            raise document.fail(f"{what} file '{_shown(urllib.parse.unquote(uri))}' not found")
        try:
            with open(target, "rb") as handle:
                size = os.fstat(handle.fileno()).st_size
                if size < length:  # before reading: byteLength may be absurd
                    raise document.fail(f"{what} is truncated ({size} of {length} bytes)")
                data = handle.read(length)
        except OSError as error:
            raise document.fail(f"{what} file '{target.name}' cannot be read ({_os_reason(error)})") from None
    if len(data) < length:
        raise document.fail(f"{what} is truncated ({len(data)} of {length} bytes)")
    return data[:length] if len(data) > length else data


# --- layouts ------------------------------------------------------------------------------------


def element_size(component_type: int, type_name: str) -> int:
    """Bytes of one element; matrix columns of 1- and 2-byte components are padded to 4 bytes."""
    size = COMPONENT_DTYPES[component_type].itemsize
    columns = {"MAT2": 2, "MAT3": 3, "MAT4": 4}.get(type_name)
    if columns is None:
        return size * TYPE_SIZES[type_name]
    column = size * columns
    return columns * (column + (-column) % 4)


def _view_span(document: GltfDocument, index: int) -> tuple[int, int, int]:
    """(buffer index, byteOffset, byteLength) of buffer view ``index``, inside its buffer."""
    views = document.list("bufferViews")
    if not (type(index) is int and 0 <= index < len(views)):
        raise document.fail(f"buffer view {index} does not exist")
    view = views[index]
    buffer_index, start, length = view["buffer"], view.get("byteOffset", 0), view["byteLength"]
    buffer = document.json["buffers"][buffer_index]
    fallback = compression.is_fallback_buffer(buffer)
    size = buffer["byteLength"] if fallback else len(document.buffers[buffer_index])
    if start + length > size:
        raise document.fail(
            f"/bufferViews/{index}: bytes {start}..{start + length} run past the end of buffer {buffer_index} ({size} bytes)"
        )
    if compression.meshopt_extension(view)[0]:
        compression.check_meshopt_view(document, index, view)
    elif fallback:
        raise document.fail(f"/bufferViews/{index}: lies in fallback buffer {buffer_index} but is not meshopt-compressed")
    return buffer_index, start, length


def buffer_view_bytes(document: GltfDocument, index: int) -> memoryview:
    """The bytes of buffer view ``index`` (bounds-checked)."""
    buffer_index, start, length = _view_span(document, index)
    decoded = document.decoded_views.get(index)
    if decoded is not None:
        return memoryview(decoded)
    if compression.meshopt_extension(document.list("bufferViews")[index])[0]:
        raise document.fail(f"buffer view {index} is read before its meshopt data is decoded")
    return memoryview(document.buffers[buffer_index])[start : start + length]


@dataclass(frozen=True)
class _Layout:
    dtype: np.dtype
    width: int
    element: int
    count: int
    view: int | None
    offset: int
    stride: int


def _accessor_layout(document: GltfDocument, index: int) -> _Layout:
    """Where accessor ``index`` lives, checked against its buffer view (no byte is read)."""
    accessors = document.list("accessors")
    if not (type(index) is int and 0 <= index < len(accessors)):
        raise document.fail(f"accessor {index} does not exist")
    accessor = accessors[index]
    pointer = f"/accessors/{index}"
    dtype = COMPONENT_DTYPES[accessor["componentType"]]
    width = TYPE_SIZES[accessor["type"]]
    element = element_size(accessor["componentType"], accessor["type"])
    count = accessor["count"]
    offset = accessor.get("byteOffset", 0)
    if "bufferView" not in accessor:
        if offset:
            raise document.fail(f"{pointer}: byteOffset without a bufferView")
        if count * element > MAX_SYNTHETIC_BYTES:
            raise document.fail(
                f"{pointer}: {count} {accessor['type']} elements without a bufferView ({_size(count * element)} "
                f"of zeros) is more than tangentbake accepts ({_size(MAX_SYNTHETIC_BYTES)})"
            )
        return _Layout(dtype, width, element, count, None, 0, element)
    view_index = accessor["bufferView"]
    _, view_start, view_length = _view_span(document, view_index)
    if offset % dtype.itemsize or (view_start + offset) % dtype.itemsize:
        raise document.fail(
            f"{pointer}: starts at byte {view_start + offset} of its buffer, not a multiple of its "
            f"{dtype.itemsize}-byte components (glTF 3.6.2.4)"
        )
    stride = document.list("bufferViews")[view_index].get("byteStride")
    if stride is None:
        stride = element
    elif stride < element or stride % dtype.itemsize:
        raise document.fail(
            f"{pointer}: byteStride {stride} of buffer view {view_index} does not fit its "
            f"{element}-byte elements (it must be at least that and a multiple of {dtype.itemsize})"
        )
    end = offset + stride * (count - 1) + element if count else offset
    if end > view_length:
        raise document.fail(
            f"{pointer}: {count} elements from byte {offset} with stride {stride} need {end} bytes; "
            f"buffer view {view_index} has {view_length}"
        )
    return _Layout(dtype, width, element, count, view_index, offset, stride)


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.4g} {unit}"
    return f"{n} bytes"


def _packed(
    document: GltfDocument, view_index: int, offset: int, count: int, dtype: np.dtype, width: int, pointer: str
) -> np.ndarray:
    """``count`` tightly packed elements of ``width`` ``dtype`` values from a buffer view."""
    _, view_start, _ = _view_span(document, view_index)
    if (view_start + offset) % dtype.itemsize:
        raise document.fail(
            f"{pointer}: starts at byte {view_start + offset} of its buffer, not a multiple of its "
            f"{dtype.itemsize}-byte components (glTF 3.6.2.4)"
        )
    raw = buffer_view_bytes(document, view_index)
    if offset + count * width * dtype.itemsize > len(raw):
        raise document.fail(f"{pointer}: {count} elements from byte {offset} run past the end of buffer view {view_index}")
    return np.frombuffer(raw, dtype=dtype, count=count * width, offset=offset).reshape(count, width)


def _sparse(document: GltfDocument, index: int, layout: _Layout) -> tuple[np.ndarray, np.ndarray] | None:
    """(indices int64, replacement values) of accessor ``index``'s sparse substitution, checked."""
    sparse = document.list("accessors")[index].get("sparse")
    if sparse is None:
        return None
    pointer = f"/accessors/{index}/sparse"
    count = sparse["count"]
    if count > layout.count:
        raise document.fail(f"{pointer}/count: {count} sparse values for an accessor of {layout.count}")
    info = sparse["indices"]
    positions = _packed(
        document,
        info["bufferView"],
        info.get("byteOffset", 0),
        count,
        COMPONENT_DTYPES[info["componentType"]],
        1,
        f"{pointer}/indices",
    )[:, 0].astype(np.int64)
    if int(positions[-1]) >= layout.count or (count > 1 and not bool((positions[1:] > positions[:-1]).all())):
        bad = "out of range" if int(positions.max()) >= layout.count else "not strictly increasing"
        raise document.fail(f"{pointer}/indices: sparse indices are {bad} (the accessor has {layout.count} elements)")
    if layout.width * layout.dtype.itemsize != layout.element:
        raise document.fail(f"/accessors/{index}: sparse small-component matrices are not supported")
    values = sparse["values"]
    replacement = _packed(
        document, values["bufferView"], values.get("byteOffset", 0), count, layout.dtype, layout.width, f"{pointer}/values"
    )
    return positions, replacement


def check_layouts(document: GltfDocument) -> None:
    """Every buffer view inside its buffer, every accessor inside its view, sparse indices valid."""
    for index in range(len(document.list("bufferViews"))):
        _view_span(document, index)
    synthetic = 0
    for index, accessor in enumerate(document.list("accessors")):
        layout = _accessor_layout(document, index)
        if layout.view is None:
            synthetic += layout.count * layout.element
            if synthetic > MAX_SYNTHETIC_TOTAL:
                raise document.fail(
                    f"/accessors/{index}: accessors without a bufferView add up to more than "
                    f"tangentbake accepts ({_size(MAX_SYNTHETIC_TOTAL)})"
                )
        _sparse(document, index, layout)


def read_accessor(document: GltfDocument, index: int, *, normalize: bool = True) -> np.ndarray:
    """Accessor ``index`` as an array of shape (count, components) (or (count,) for SCALAR).

    Floats come out float64; normalized integers are mapped to [0, 1] / [-1, 1] as float64 when
    ``normalize``; other integers keep an integer dtype (int64).
    """
    layout = _accessor_layout(document, index)
    accessor = document.list("accessors")[index]
    dtype, width, count = layout.dtype, layout.width, layout.count
    if layout.width * dtype.itemsize != layout.element:
        raise document.fail(f"/accessors/{index}: small-component matrices are not supported")
    # Every branch below ends in astype, which always copies: the values are copied before it only
    # where the sparse substitution writes into them (a buffer's frombuffer view is read-only).
    sparse = _sparse(document, index, layout)
    decoded = document.decoded_accessors.get(index)
    if decoded is not None:
        values = decoded.reshape(count, width)
        if sparse is not None:
            values = values.copy()
    elif layout.view is None:
        values = np.zeros((count, width), dtype=dtype)
    elif count == 0:
        values = np.zeros((0, width), dtype=dtype)
    else:
        raw = buffer_view_bytes(document, layout.view)
        if layout.stride == layout.element:
            values = np.frombuffer(raw, dtype=dtype, count=count * width, offset=layout.offset).reshape(count, width)
            if sparse is not None:
                values = values.copy()
        else:
            span = layout.stride * (count - 1) + layout.element
            rows = np.frombuffer(raw, dtype=np.uint8, count=span, offset=layout.offset)
            rows = np.lib.stride_tricks.as_strided(
                rows, shape=(count, layout.element), strides=(layout.stride, 1), writeable=False
            )
            values = np.ascontiguousarray(rows).view(dtype).reshape(count, width)
    if sparse is not None:
        positions, replacement = sparse
        values[positions] = replacement
    with np.errstate(invalid="ignore"):  # a signalling NaN in the file: the caller judges values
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
