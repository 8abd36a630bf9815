"""``convert`` on a glTF/GLB: the chosen images converted as convert converts a map file, written
back into a copy of the asset that keeps everything else byte for byte.

What changes, and nothing else:

* GLB, an image in the binary chunk: the image's bytes inside the chunk (the new PNG, then zero
  bytes up to a multiple of 16, so every later byte keeps its alignment), the image's
  ``bufferView.byteLength``, the ``byteOffset`` of every view (and meshopt extension) of that
  buffer that lies after it (written where it was absent), ``buffers[0].byteLength``, the chunk
  and file lengths, and the JSON chunk's trailing padding.
* An image in a data URI: that URI string (a new ``data:image/png;base64,`` URI).
* An image file (.gltf, or a GLB naming files): a new file beside the output, named
  ``<output stem>_<image file name>`` (``.png``), and the image's ``uri`` names it; the input's
  image file is never touched. A .gltf is written into its own folder when it names other files
  (its other URIs are kept as they are, so they must resolve from the output too).
* A JPEG becomes a PNG (and its ``mimeType``, where given, ``image/png``): convert writes no
  lossy format.

The JSON is edited as text (the numbers and strings above, at their places), never re-serialized,
so its key order, spacing and number spellings stay the input's. Images in a .gltf's external
buffer file, KTX2 and WebP images are refused (one line, nothing written).

With a mesh option (``--dilate``, ``--from object``, ``--from-tangents``, ``--method``), the
asset is its own mesh: the primitives whose normalTexture shows the image, through their
texture transform (tangentbake/convert/run.py's ``load_mesh_side``).
"""

from __future__ import annotations

import base64
import dataclasses
import json
import os
import re
import struct
import tempfile
import time
import urllib.parse
from pathlib import Path

from ..errors import InputError, OptionsError, OutputError
from . import image as io
from .options import ConvertOptions

ALL_NORMAL_MAPS = "all-normal-maps"
CHUNK_JSON, CHUNK_BIN = 0x4E4F534A, 0x004E4942
ALIGN = 16  # a rewritten image moves the bytes after it by a multiple of this
REWRITABLE = {".png": "image/png", ".jpg": "image/jpeg"}
MESHOPT = ("EXT_meshopt_compression", "KHR_meshopt_compression")


# --------------------------------------------------------------------------- which images


def normal_map_images(document) -> list[int]:
    """Every image a material shows as its normalTexture, in index order (gltf/material.py)."""
    from ..gltf.material import normal_map_images as shown

    return shown(document)


def parse_images(value: str) -> str | list[int]:
    """``--image``'s value: ``all-normal-maps`` or comma-separated image indices."""
    text = str(value).strip().lower()
    if text == ALL_NORMAL_MAPS:
        return ALL_NORMAL_MAPS
    try:
        indices = [int(part) for part in text.split(",")]
    except ValueError:
        raise OptionsError(
            f"--image {value!r}: an image index (images[N]), comma-separated indices, or {ALL_NORMAL_MAPS}"
        ) from None
    if any(i < 0 for i in indices):
        raise OptionsError(f"--image {value!r}: image indices are 0 or more")
    return sorted(set(indices))


# --------------------------------------------------------------------------- JSON as text


class _Spans:
    """Where the values of a JSON text are: ``values[pointer] = (start, end)`` (character
    offsets, end exclusive) for every value down to ``depth`` levels inside the top-level members
    of :attr:`WANTED`, and ``objects[pointer] = start`` (the offset of its ``{``). The text is
    known-good JSON (the reader parsed it)."""

    _NUMBER = re.compile(r"-?(?:0|[1-9]\d*)(?:\.\d+)?(?:[eE][-+]?\d+)?")
    _WS = re.compile(r"[ \t\n\r]*")

    # top-level members whose insides are looked at; the others are skipped by the C decoder
    WANTED = ("bufferViews", "buffers", "images")

    def __init__(self, text: str, depth: int = 6):
        self.text, self.depth = text, depth
        self._skip = json.JSONDecoder().raw_decode
        self.values: dict[tuple, tuple[int, int]] = {}
        self.objects: dict[tuple, int] = {}
        end = self._value(self._ws(0), ())
        self.end = end  # the end of the top-level value (trailing padding follows)

    def _ws(self, i: int) -> int:
        return self._WS.match(self.text, i).end()

    def _value(self, i: int, path: tuple) -> int:
        text = self.text
        begin, c = i, text[i]
        if len(path) == 1 and path[0] not in self.WANTED:
            return self._skip(text, i)[1]
        if c == "{":
            if len(path) <= self.depth:
                self.objects[path] = i
            i = self._ws(i + 1)
            if text[i] == "}":
                end = i + 1
            else:
                while True:
                    key, i = json.decoder.scanstring(text, i + 1)
                    i = self._ws(self._ws(i) + 1)  # past ':'
                    i = self._ws(self._value(i, path + (key,)))
                    if text[i] == "}":
                        end = i + 1
                        break
                    i = self._ws(i + 1)  # past ','
        elif c == "[":
            i = self._ws(i + 1)
            if text[i] == "]":
                end = i + 1
            else:
                index = 0
                while True:
                    i = self._ws(self._value(i, path + (index,)))
                    index += 1
                    if text[i] == "]":
                        end = i + 1
                        break
                    i = self._ws(i + 1)
        elif c == '"':
            _, end = json.decoder.scanstring(text, i + 1)
        elif text.startswith("true", i):
            end = i + 4
        elif text.startswith("false", i):
            end = i + 5
        elif text.startswith("null", i):
            end = i + 4
        else:
            end = self._NUMBER.match(text, i).end()
        if len(path) <= self.depth:
            self.values[path] = (begin, end)
        return end


class _Edits:
    """Replacements of spans of a text, applied at once (offsets are the original text's)."""

    def __init__(self, text: str):
        self.text = text
        self.items: list[tuple[int, int, str]] = []

    def replace(self, span: tuple[int, int], new: str) -> None:
        self.items.append((span[0], span[1], new))

    def insert(self, at: int, new: str) -> None:
        self.items.append((at, at, new))

    def apply(self) -> str:
        out, last = [], 0
        for start, end, new in sorted(self.items, key=lambda item: (item[0], item[1])):
            out.append(self.text[last:start])
            out.append(new)
            last = end
        out.append(self.text[last:])
        return "".join(out)


# --------------------------------------------------------------------------- the conversion


@dataclasses.dataclass
class _Image:
    index: int
    label: str
    kind: str  # "view" | "data" | "file"
    data: bytes
    mime: str | None  # from the bytes, else the declared one (gltf/material.py)
    declared: str | None  # the image's mimeType (or its data URI's media type)
    view: int | None = None
    target: Path | None = None  # the image file (kind "file")
    new: bytes = b""
    summary: dict = dataclasses.field(default_factory=dict)


def _read_image(document, index: int) -> _Image:
    from ..gltf.material import image_count, image_name, image_source

    count = image_count(document)
    if not 0 <= index < count:
        raise OptionsError(f"--image {index}: {document.path} has {count} image(s) (images[0..{count - 1}])")
    name = image_name(document, index)
    label = f"images[{index}]" + (f" '{name}'" if name else "")
    source = image_source(document, index, label)  # bufferView, data URI or a file inside the folder
    if source.kind == "view":
        buffer = document.list("bufferViews")[source.view]["buffer"]
        if not (document.is_glb and buffer == 0 and "uri" not in document.list("buffers")[0]):
            raise InputError(
                document.path,
                f"{label} is stored in buffer {buffer}'s file: only images in a GLB's binary chunk, in data URIs "
                "or in image files can be rewritten",
            )
    elif source.kind == "file" and not source.path.is_file():
        raise InputError(document.path, f"{label}: image file '{urllib.parse.unquote(source.uri)}' not found")
    data = source.read(document, label)
    return _Image(index, label, source.kind, data, source.mime(), source.declared_mime, view=source.view, target=source.path)


def _check_kind(document, entry: _Image) -> None:
    from ..io.images import sniff_suffix

    suffix = sniff_suffix(entry.data)
    if suffix not in REWRITABLE:
        what = {".ktx2": "a KTX2", ".webp": "a WebP", ".dds": "a DDS"}.get(suffix or "", "not a PNG or JPEG")
        raise InputError(document.path, f"{entry.label} is {what} image: convert rewrites PNG and JPEG images in a glTF")


def encode_png(pixels) -> bytes:
    """The PNG file convert writes for ``pixels`` (the same writer, so the same bytes)."""
    folder = tempfile.mkdtemp(prefix="tangentbake-png-")
    path = Path(folder) / "map.png"
    try:
        io.write_output(path, pixels)
        return path.read_bytes()
    finally:
        path.unlink(missing_ok=True)
        os.rmdir(folder)


def convert_gltf_maps(input_path, output_path, options: ConvertOptions = ConvertOptions(), images=ALL_NORMAL_MAPS) -> dict:
    """Convert images of the glTF/GLB ``input_path`` as ``options`` say and write the asset to
    ``output_path`` (same kind: .glb to .glb, .gltf to .gltf), everything else kept.

    ``images``: ``all-normal-maps``, an index, a list of indices, or ``{index: ConvertOptions}``
    (each image its own conversion: what ``validate --fix`` applies). A mesh option converts
    through the asset's own primitives (``options.mesh`` is the input or None). Returns the
    summary; InputError / OptionsError / OutputError (one line) before anything is written.
    """
    from ..gltf.document import read_document
    from .run import convert_source, load_mesh_side

    started = time.perf_counter()
    input_path, output_path = os.fspath(input_path), os.fspath(output_path)
    out_suffix = Path(output_path).suffix.lower()
    document = read_document(input_path)
    kind = ".glb" if document.is_glb else ".gltf"
    if out_suffix != kind:
        raise OptionsError(f"{output_path}: the output of a {kind} input is a {kind} file (got '{out_suffix or 'no extension'}')")
    if not Path(output_path).absolute().parent.is_dir():
        raise OutputError(f"{output_path}: cannot write: folder '{Path(output_path).parent}' does not exist")

    if isinstance(images, dict):
        plan = {int(i): o for i, o in images.items()}
    else:
        chosen = parse_images(images) if isinstance(images, str) else ([images] if isinstance(images, int) else list(images))
        if chosen == ALL_NORMAL_MAPS:
            chosen = normal_map_images(document)
            if not chosen:
                raise InputError(input_path, "no material has a normalTexture: nothing to convert (name images with --image N)")
        plan = {int(i): options for i in chosen}
    for opts in plan.values():
        if opts.mesh is not None and not _same_file(opts.mesh, input_path):
            raise OptionsError(
                f"--mesh {opts.mesh}: a glTF's maps are converted through the asset's own primitives (leave --mesh out)"
            )
        if opts.channels == "rg":
            raise OptionsError("--channels rg: a glTF normalTexture must be RGB")
        if opts.depth == "float":
            raise OptionsError("--depth float: a glTF image is a PNG (8 or 16 bits)")

    entries = []
    for index in sorted(plan):
        entry = _read_image(document, index)
        _check_kind(document, entry)
        entries.append(entry)
    for entry in entries:
        opts = plan[entry.index]
        mesh_opts = dataclasses.replace(opts, mesh=input_path) if opts.mesh is not None else opts
        source = io.read_source_bytes(entry.data, entry.label, input_path, entry.mime)
        timings = {}
        depth = opts.depth or (source.depth if source.depth in ("8", "16") else "16")
        pixels, summary = convert_source(
            source, mesh_opts, depth, lambda o=mesh_opts, e=entry: load_mesh_side(o, None, e.index), timings
        )
        entry.new = encode_png(pixels)
        entry.summary = {
            "image": entry.index,
            "label": entry.label,
            "pointer": f"/images/{entry.index}",
            "stored": entry.kind,
            "bytes_before": len(entry.data),
            "bytes_after": len(entry.new),
            **summary,
            "output_format": {**summary["output_format"], "format": "png"},
            "timings": {k: round(v, 6) for k, v in timings.items()},
        }

    raw = Path(input_path).read_bytes()
    files = _rewrite(document, raw, entries, Path(output_path))
    written = _commit(files)
    return {
        "input": input_path,
        "output": output_path,
        "files": written,
        "images": [e.summary for e in entries],
        "operations": sorted({op for e in entries for op in e.summary["operations"]}),
        "timings": {"total": round(time.perf_counter() - started, 6)},
    }


def _same_file(a, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


# --------------------------------------------------------------------------- writing


def _rewrite(document, raw: bytes, entries: list[_Image], output: Path) -> list[tuple[Path, bytes]]:
    """The files to write: the asset with the new images in place, and new image files."""
    if document.is_glb:
        text, chunks = _glb_chunks(raw)
    else:
        text, chunks = raw.decode("utf-8"), None
    spans = _Spans(text)
    edits = _Edits(text)
    files: list[tuple[Path, bytes]] = []
    for entry in entries:
        if entry.declared not in (None, "image/png") and ("images", entry.index, "mimeType") in spans.values:
            edits.replace(spans.values[("images", entry.index, "mimeType")], '"image/png"')
        if entry.kind == "data":
            uri = "data:image/png;base64," + base64.b64encode(entry.new).decode("ascii")
            edits.replace(spans.values[("images", entry.index, "uri")], json.dumps(uri))
        elif entry.kind == "file":
            name = f"{output.stem}_{Path(entry.target).stem}.png"
            target = output.absolute().parent / name
            if _same_file(target, entry.target):
                raise OutputError(f"{target}: would overwrite the input's image file; write the output elsewhere")
            files.append((target, entry.new))
            edits.replace(spans.values[("images", entry.index, "uri")], json.dumps(urllib.parse.quote(name)))
    if not document.is_glb and not _same_dir(output.absolute().parent, Path(document.path).absolute().parent):
        others = _other_files(document, {e.index for e in entries if e.kind == "file"})
        if others:
            raise OptionsError(
                f"{output}: the asset names other files by relative URI ({others[0]}...): write the output .gltf into "
                f"the input's folder ({Path(document.path).parent})"
            )
    views = [e for e in entries if e.kind == "view"]
    if views:
        binary = _move_views(document, spans, edits, chunks, views)
        chunks = [
            (kind, binary if kind == CHUNK_BIN and i == _bin_index(chunks) else data) for i, (kind, data) in enumerate(chunks)
        ]
    new_text = edits.apply()
    if document.is_glb:
        files.insert(0, (output, _glb_bytes(new_text, chunks)))
    else:
        files.insert(0, (output, new_text.encode("utf-8")))
    return files


def _same_dir(a: Path, b: Path) -> bool:
    return _same_file(a, b) or os.path.realpath(a) == os.path.realpath(b)


def _other_files(document, rewritten: set) -> list[str]:
    from ..gltf.material import external_uris

    return [
        urllib.parse.unquote(uri)
        for key, index, uri in external_uris(document.json)
        if not (key == "images" and index in rewritten)
    ]


def _glb_chunks(raw: bytes) -> tuple[str, list[tuple[int, bytes]]]:
    """(JSON text, every chunk as (type, bytes)) of a GLB the reader accepted."""
    length = struct.unpack_from("<I", raw, 8)[0]
    offset, chunks = 12, []
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", raw, offset)
        chunks.append((kind, raw[offset + 8 : offset + 8 + size]))
        offset += 8 + size
    return chunks[0][1].decode("utf-8"), chunks


def _bin_index(chunks) -> int:
    return next(i for i, (kind, _) in enumerate(chunks) if kind == CHUNK_BIN and i > 0)


def _glb_bytes(text: str, chunks) -> bytes:
    """The GLB of the edited JSON (its value, padded with spaces) and the chunks after it."""
    data = text.rstrip(" \t\r\n\0").encode("utf-8")
    data += b" " * ((-len(data)) % 4)
    body = struct.pack("<II", len(data), CHUNK_JSON) + data
    for kind, chunk in chunks[1:]:
        body += struct.pack("<II", len(chunk), kind) + chunk
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def _move_views(document, spans: _Spans, edits: _Edits, chunks, entries: list[_Image]) -> bytes:
    """The binary chunk with each image's bytes replaced, and the JSON edits that follow."""
    from ..gltf.material import images_in_view

    old = chunks[_bin_index(chunks)][1]
    views = document.list("bufferViews")
    # Every region of buffer 0 something points into: (start, end, pointer of its byteOffset owner).
    regions = []
    for index, view in enumerate(views):
        if view.get("buffer") == 0:
            regions.append((view.get("byteOffset", 0), view.get("byteOffset", 0) + view["byteLength"], ("bufferViews", index)))
        for name in MESHOPT:
            extension = (view.get("extensions") or {}).get(name)
            if isinstance(extension, dict) and extension.get("buffer") == 0:
                start = extension.get("byteOffset", 0)
                regions.append((start, start + extension["byteLength"], ("bufferViews", index, "extensions", name)))
    moved = sorted(entries, key=lambda e: views[e.view].get("byteOffset", 0))
    for entry in moved:
        users = [f"/images/{i}" for i in images_in_view(document, entry.view)]
        users += [
            f"/accessors/{i}" for i, accessor in enumerate(document.list("accessors")) if accessor.get("bufferView") == entry.view
        ]
        others = [u for u in users if u != f"/images/{entry.index}"]
        if others:
            raise InputError(
                document.path,
                f"{entry.label}'s buffer view {entry.view} is shared with {others[0]}: it cannot be rewritten alone",
            )
    spans_of = {}
    for entry in moved:
        start = views[entry.view].get("byteOffset", 0)
        end = start + views[entry.view]["byteLength"]
        for r_start, r_end, owner in regions:
            if owner == ("bufferViews", entry.view):
                continue
            if r_start < end and r_end > start or (r_start == r_end == start and start < end):
                raise InputError(
                    document.path,
                    f"{entry.label}'s bytes are shared with /{'/'.join(map(str, owner))}: it cannot be rewritten alone",
                )
        spans_of[entry.index] = (start, end)
    # the new buffer and the shift of every byte after each image
    parts, shifts, last, delta = [], [], 0, 0
    for entry in moved:
        start, end = spans_of[entry.index]
        parts.append(old[last:start])
        grow = len(entry.new) - (end - start)
        pad = (-grow) % ALIGN
        parts.append(entry.new + b"\0" * pad)
        delta += grow + pad
        shifts.append((end, delta))
        last = end
    parts.append(old[last:])
    binary = b"".join(parts)

    def shifted(offset: int) -> int:
        moved_by = 0
        for end, d in shifts:
            if offset >= end:
                moved_by = d
        return offset + moved_by

    rewritten = {e.view: e for e in moved}
    for r_start, _, owner in regions:
        if len(owner) == 2 and owner[1] in rewritten:
            new_length = len(rewritten[owner[1]].new)
            edits.replace(spans.values[owner + ("byteLength",)], str(new_length))
        new_start = shifted(r_start)
        if new_start != r_start:
            if owner + ("byteOffset",) in spans.values:
                edits.replace(spans.values[owner + ("byteOffset",)], str(new_start))
            else:
                edits.insert(spans.objects[owner] + 1, f'"byteOffset":{new_start},')
    buffer = document.list("buffers")[0]
    edits.replace(spans.values[("buffers", 0, "byteLength")], str(buffer["byteLength"] + delta))
    return binary + b"\0" * ((-len(binary)) % 4)


def _commit(files: list[tuple[Path, bytes]]) -> list[str]:
    """Write every file through a temporary beside it, renamed only when all are written
    (files.AtomicFiles: an error names the output, never the temporary)."""
    from ..io.files import AtomicFiles

    with AtomicFiles(durable=False) as outputs:
        for path, data in files:
            outputs.stage(path, lambda handle, data=data: handle.write(data))
        outputs.commit()
    return [str(path) for path, _ in files]
