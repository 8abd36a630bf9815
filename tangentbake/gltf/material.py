"""The one typed view over a glTF's materials, textures and images, for every stage (validate,
preview, convert, bake-map, the reader and the writer, bake's and batch's dependency lists).

* :func:`texture_sources`: the images a texture can show — its core ``source`` (PNG/JPEG, which
  every viewer decodes) first, then the images of extensions (KHR_texture_basisu,
  EXT_texture_webp, ...) in the order the texture lists them; where KTX2 can be decoded here
  (the ``ktx2`` extra, tangentbake/io/images.py), the KHR_texture_basisu image first. A stage that
  draws takes the first; a stage that checks maps checks them all.
* :func:`texcoord`: the TEXCOORD set a textureInfo samples (KHR_texture_transform's ``texCoord``
  overrides the textureInfo's).
* :func:`uv_transform` / :func:`apply_uv_transform`: KHR_texture_transform,
  uv' = T · R · S · (u, v, 1) with R = [[cos r, sin r], [−sin r, cos r]] acting on glTF UVs
  (v down): u' = cos r · u + sin r · v, v' = −sin r · u + cos r · v. The extension's GLSL sample
  can be read either way round (its mat3 is column-major); this is the direction the Khronos
  TextureTransformTest model marks as correct and the one viewers apply
  (tests/test_material.py renders that model: the arrow points at the green marker, and the
  opposite direction at the red one).
* :func:`srgb_to_linear` / :func:`linear_to_srgb`: the sRGB transfer (IEC 61966-2-1) from fpmath,
  so its bits do not depend on the CPU.
* Lookups: :func:`material_of` (a primitive's material), :func:`texture_info` (a slot's
  textureInfo: ``normalTexture``, ``pbrMetallicRoughness.baseColorTexture``, an extension slot
  such as ``KHR_materials_clearcoat.clearcoatNormalTexture``; :data:`TANGENT_SLOTS` are the
  slots that need a tangent frame), :func:`texture_of`, :func:`sampler_of`,
  :func:`normal_map_images`.
* :func:`image_source` (:func:`entry_source` for an entry of a tree being written,
  :func:`image_path` for the file alone): an image's bytes or file. The spec allows exactly one of
  ``bufferView`` and ``uri`` (the document checker refuses both); the view takes ``bufferView``
  when present, else a ``data:`` URI, else a file URI resolved inside the asset's folder
  (gltf/document.py's real-path containment). Its MIME type (:meth:`ImageSource.mime`) comes from
  the bytes (io/images.py's ``image_mime``); the declared ``mimeType`` (or the data URI's media
  type) only when the bytes say nothing.
* For the trees the writer builds: :func:`images_of` (the entries it edits in place),
  :func:`add_image_texture`, :func:`add_material`; the lookups above take such a tree too.
* :data:`NORMAL_TEXTURE_GREEN`: the green convention of every glTF normalTexture. A material
  does not name one: the glTF spec fixes tangent-space normal textures to +Y up (OpenGL green).
* :func:`external_uris` / :func:`dependencies`: the files (buffers and images) a glTF's JSON
  names, for validate's missing-file findings and bake's and batch's dependency lists; they run
  without numpy (batch's parent hashes with them).

Every stage reads materials, textures and images through these functions; only the document
checker (gltf/document.py) and the writer's repairs (gltf/repair.py) read that JSON directly,
since they check the JSON itself (and convert/gltf_maps.py edits the images' text spans in
place, having read them here).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import TangentbakeError

if TYPE_CHECKING:  # numpy is imported where it is used: dependency_uris runs without it
    import numpy as np

TRANSFORM = "KHR_texture_transform"


def _extensions(node) -> dict:
    extensions = node.get("extensions") if isinstance(node, dict) else None
    return extensions if isinstance(extensions, dict) else {}


def texture_sources(document, texture_index) -> list[tuple[int, str | None, str | None]]:
    """[(image index, mime type the extension implies or None, extension name or None)] of
    textures[texture_index], core source first; out-of-range or malformed entries are left out
    (the caller reports a texture with no image)."""
    texture = texture_of(document, texture_index)
    if texture is None:
        return []
    count = image_count(document)
    found = []

    def add(index, mime, extension):
        if isinstance(index, int) and not isinstance(index, bool) and 0 <= index < count and index not in [f[0] for f in found]:
            found.append((index, mime, extension))

    add(texture.get("source"), None, None)
    for name, extension in _extensions(texture).items():
        if isinstance(extension, dict):
            add(extension.get("source"), EXTENSION_MIME.get(name), name)
    if len(found) > 1 and _ktx2_decodable():
        # where KTX2 decodes here, the KHR_texture_basisu image comes first: the one a renderer
        # that supports the extension shows
        found.sort(key=lambda entry: entry[2] != "KHR_texture_basisu")
    return found


def _ktx2_decodable() -> bool:
    from ..io.images import ktx2_available

    return ktx2_available()


EXTENSION_MIME = {
    "KHR_texture_basisu": "image/ktx2",
    "EXT_texture_webp": "image/webp",
    "MSFT_texture_dds": "image/vnd-ms.dds",
    "EXT_texture_avif": "image/avif",
}


def texcoord(info) -> int:
    """The TEXCOORD set index a textureInfo samples (0 when it names none or a bad one)."""
    if not isinstance(info, dict):
        return 0
    value = info.get("texCoord", 0)
    transform = _extensions(info).get(TRANSFORM)
    if isinstance(transform, dict) and "texCoord" in transform:
        value = transform["texCoord"]
    return value if isinstance(value, int) and not isinstance(value, bool) and value >= 0 else 0


def _pair(value, default):
    if (
        isinstance(value, (list, tuple))
        and len(value) >= 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value[:2])
    ):
        return float(value[0]), float(value[1])
    return default


def uv_transform(info) -> np.ndarray | None:
    """KHR_texture_transform of a textureInfo as a 3×3 matrix on (u, v, 1), or None without one
    (or with non-finite values, which a renderer cannot apply either)."""
    transform = _extensions(info).get(TRANSFORM)
    if not isinstance(transform, dict):
        return None
    ox, oy = _pair(transform.get("offset"), (0.0, 0.0))
    sx, sy = _pair(transform.get("scale"), (1.0, 1.0))
    rotation = transform.get("rotation", 0.0)
    r = float(rotation) if isinstance(rotation, (int, float)) and not isinstance(rotation, bool) else 0.0
    import numpy as np

    from .. import arrays, fpmath

    if not all(np.isfinite([ox, oy, sx, sy, r])):
        return None
    c, s = float(fpmath.cos(r)), float(fpmath.sin(r))
    translation = np.array([[1.0, 0.0, ox], [0.0, 1.0, oy], [0.0, 0.0, 1.0]])
    rotate = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return arrays.matmul(arrays.matmul(translation, rotate), np.diag([sx, sy, 1.0]))


def apply_uv_transform(uv: np.ndarray, matrix: np.ndarray | None) -> np.ndarray:
    """(n, 2) UVs through a :func:`uv_transform` matrix (unchanged for None)."""
    from .. import arrays

    return uv if matrix is None else arrays.apply(matrix[:2, :2], uv) + matrix[:2, 2]


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Encode linear values in [0, 1] with the sRGB curve (values outside are clipped)."""
    import numpy as np

    from .. import fpmath

    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * fpmath.power(c, 1.0 / 2.4) - 0.055)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """Decode sRGB-encoded values in [0, 1] to linear (values outside are clipped)."""
    import numpy as np

    from .. import fpmath

    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, fpmath.power((c + 0.055) / 1.055, 2.4))


def _is_index(value, count: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < count


def _list(document, key: str) -> list:
    """A top-level array of a GltfDocument or of a JSON tree (the writer's output), [] without it."""
    if isinstance(document, dict):
        entries = document.get(key)
        return entries if isinstance(entries, list) else []
    return document.list(key)


def _entry(document, key: str, index):
    """``document.json[key][index]`` when it exists and is an object, else None."""
    entries = _list(document, key)
    return entries[index] if _is_index(index, len(entries)) and isinstance(entries[index], dict) else None


def material_index(primitive_json) -> int | None:
    """The material index a primitive's JSON names (None without one)."""
    index = primitive_json.get("material") if isinstance(primitive_json, dict) else None
    return index if isinstance(index, int) and not isinstance(index, bool) else None


def material_of(document, primitive_json) -> dict | None:
    """The material (a dict) a primitive's JSON names, or None: no material or a bad index."""
    return None if document is None else _entry(document, "materials", material_index(primitive_json))


def materials(document) -> list[dict]:
    """Every material of the document that is an object, in index order."""
    return [material for material in _list(document, "materials") if isinstance(material, dict)]


def primitive_material(asset, primitive):
    """The material (a dict) of a glTF primitive, or None: no glTF, no material, or a bad index."""
    document = getattr(asset, "gltf", None)
    if document is None or primitive.key is None:
        return None
    mesh_index, primitive_index = primitive.key
    try:
        entry = document.list("meshes")[mesh_index]["primitives"][primitive_index]
        return material_of(document, entry)
    except (TangentbakeError, LookupError, AttributeError, TypeError, ValueError):
        return None


def material_extension(material, name: str) -> dict | None:
    """A material's extension object ``name`` (``KHR_materials_clearcoat``, ...), or None."""
    extension = _extensions(material).get(name)
    return extension if isinstance(extension, dict) else None


def texture_info(material, slot: str) -> dict | None:
    """The textureInfo of a material slot, or None: ``normalTexture``,
    ``pbrMetallicRoughness.baseColorTexture`` or ``EXTENSION.slotTexture``."""
    if not isinstance(material, dict):
        return None
    owner, _, key = slot.rpartition(".")
    if owner == "pbrMetallicRoughness":
        holder = material.get(owner)
    elif owner:
        holder = material_extension(material, owner)
    else:
        holder = material
    info = holder.get(key) if isinstance(holder, dict) else None
    return info if isinstance(info, dict) else None


# The slots whose texture is read in a tangent frame: one TANGENT serves them all, so they must
# sample one UV set (validate's TEXCOORD_SET_CONFLICT).
NORMAL_SLOT = "normalTexture"
CLEARCOAT_NORMAL_SLOT = "KHR_materials_clearcoat.clearcoatNormalTexture"
ANISOTROPY_SLOT = "KHR_materials_anisotropy.anisotropyTexture"
TANGENT_SLOTS = (NORMAL_SLOT, CLEARCOAT_NORMAL_SLOT, ANISOTROPY_SLOT)


# glTF 2.0, material.normalTexture: "The normal vectors use the convention +X is right and +Y is
# up"; the command line's spelling (tangentbake/green_names.py).
NORMAL_TEXTURE_GREEN = "opengl"


def normal_texture_info(asset, primitive):
    """The normalTexture textureInfo of a glTF primitive's material, or None."""
    return texture_info(primitive_material(asset, primitive), NORMAL_SLOT)


def texture_of(document, index) -> dict | None:
    """textures[index] (a dict), or None when it does not exist."""
    return _entry(document, "textures", index)


def sampler_of(document, texture) -> tuple[int | None, dict | None]:
    """(sampler index, sampler) of a texture, (None, None) without a valid one."""
    index = texture.get("sampler") if isinstance(texture, dict) else None
    sampler = _entry(document, "samplers", index)
    return (index, sampler) if sampler is not None else (None, None)


def image_count(document) -> int:
    return len(_list(document, "images"))


def images_of(document) -> list:
    """The images array itself (the writer edits its output's entries in place; every other
    reader goes through :func:`image_source`)."""
    return _list(document, "images")


def add_image_texture(tree: dict, image: dict) -> int:
    """Append ``image`` and a texture showing it to a JSON tree being written; the texture's index."""
    images = tree.setdefault("images", [])
    images.append(image)
    textures = tree.setdefault("textures", [])
    textures.append({"source": len(images) - 1})
    return len(textures) - 1


def add_material(tree: dict, material: dict) -> int:
    """Append ``material`` to a JSON tree being written; its index."""
    materials = tree.setdefault("materials", [])
    materials.append(material)
    return len(materials) - 1


def normal_map_images(document) -> list[int]:
    """Every image a material shows as its normalTexture (each source of the texture: the core
    image and extension images), in index order."""
    found = set()
    for material in materials(document):
        info = texture_info(material, NORMAL_SLOT)
        if info is not None:
            found.update(index for index, _, _ in texture_sources(document, info.get("index")))
    return sorted(found)


@dataclasses.dataclass(frozen=True)
class ImageSource:
    """Where images[index] is: ``kind`` "view" (``data`` from bufferView ``view``), "data" (a data
    URI's decoded ``data``) or "file" (``path``, resolved inside the asset's folder; the file may be
    missing, and its bytes are read only by :meth:`read`)."""

    index: int
    kind: str
    name: str | None
    declared_mime: str | None  # the image's mimeType, else a data URI's media type
    uri: str | None = None
    view: int | None = None
    data: bytes | None = None
    path: Path | None = None

    def mime(self) -> str | None:
        """The MIME type the bytes say (a file's first bytes for a file), else the declared one."""
        from ..io.images import image_mime

        head = self.data
        if head is None and self.path is not None:
            try:
                with open(self.path, "rb") as handle:
                    head = handle.read(SNIFF_BYTES)
            except OSError:
                head = None
        return (image_mime(head) if head else None) or self.declared_mime

    def read(self, document, what: str | None = None) -> bytes:
        """The image's bytes (a file's read in full, every failure one InputError)."""
        if self.data is not None:
            return self.data
        from .document import read_file_bytes

        return read_file_bytes(document, self.path, what or f"images[{self.index}]")


SNIFF_BYTES = 1 << 16  # enough for image_mime to reach a JPEG's frame marker past its metadata


def image_name(document, index: int) -> str | None:
    """images[index]'s name when it has a non-empty one."""
    image = _entry(document, "images", index)
    return _name(image) if image is not None else None


def _name(image: dict) -> str | None:
    name = image.get("name")
    return name if isinstance(name, str) and name else None


def image_source(document, index: int, what: str | None = None) -> ImageSource:
    """images[index] as an :class:`ImageSource` (``what`` names it in errors; default
    ``images[index]``). A missing image or one with neither a bufferView nor a uri is an error."""
    image = _entry(document, "images", index)
    if image is None:
        raise document.fail(f"images[{index}] does not exist")
    return entry_source(document, image, index, what)


def entry_source(document, image: dict, index: int, what: str | None = None) -> ImageSource:
    """:func:`image_source` of an image entry ``image`` (the writer's output entries, whose URIs
    still resolve against the input ``document``)."""
    from .document import buffer_view_bytes, decode_data_uri, resolve_uri

    what = what or f"images[{index}]"
    name = _name(image)
    mime = image.get("mimeType") if isinstance(image.get("mimeType"), str) else None
    if isinstance(image.get("bufferView"), int):
        view = image["bufferView"]
        return ImageSource(index, "view", name, mime, view=view, data=bytes(buffer_view_bytes(document, view)))
    uri = image.get("uri")
    if not isinstance(uri, str):
        raise document.fail(f"images[{index}] has neither a uri nor a bufferView")
    if uri.startswith("data:"):
        declared = mime or uri[5:].split(";")[0].split(",")[0] or None
        return ImageSource(index, "data", name, declared, uri=uri, data=decode_data_uri(document, uri, what))
    return ImageSource(index, "file", name, mime, uri=uri, path=resolve_uri(document, uri, what))


def image_path(document, index: int, what: str | None = None) -> Path | None:
    """The file images[index] names, resolved inside the asset's folder (it may not exist), or
    None for an embedded image (bufferView, data URI) or no image; nothing is decoded."""
    from .document import resolve_uri

    image = _entry(document, "images", index)
    uri = image.get("uri") if image is not None and "bufferView" not in image else None
    if not isinstance(uri, str) or uri.startswith("data:"):
        return None
    return resolve_uri(document, uri, what or f"images[{index}]")


def images_in_view(document, view: int) -> list[int]:
    """The indices of the images stored in bufferViews[view]."""
    return [i for i, image in enumerate(_list(document, "images")) if isinstance(image, dict) and image.get("bufferView") == view]


def external_uris(tree) -> list[tuple[str, int, str]]:
    """(``"buffers"`` or ``"images"``, index, URI as written) of every buffer and image of a glTF
    JSON tree that names a file (not a data URI), buffers first. Needs no numpy."""
    found = []
    if isinstance(tree, dict):
        for key in ("buffers", "images"):
            items = tree.get(key)
            for index, item in enumerate(items if isinstance(items, list) else ()):
                uri = item.get("uri") if isinstance(item, dict) else None
                if isinstance(uri, str) and not uri.startswith("data:"):
                    found.append((key, index, uri))
    return found


def dependencies(tree) -> list[str]:
    """The files beside a glTF that its JSON tree names (buffers and images), as paths relative
    to the glTF's folder ('/' separated) by the reader's URI rule (gltf/uris.py), sorted; URIs
    the rule refuses are left out (the reader reports them). bake's ``depends_on`` and batch's
    dependency walk; needs no numpy."""
    from .uris import UriRefused, relative_uri_path

    found = set()
    for _, _, uri in external_uris(tree):
        try:
            found.add(relative_uri_path(uri))
        except UriRefused:
            continue
    return sorted(found)
