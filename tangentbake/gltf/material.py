"""A material's textures, resolved one way for every stage (validate, preview, batch, convert).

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
"""

from __future__ import annotations

import numpy as np

from .. import arrays, fpmath
from ..errors import TangentbakeError

TRANSFORM = "KHR_texture_transform"


def _extensions(node) -> dict:
    extensions = node.get("extensions") if isinstance(node, dict) else None
    return extensions if isinstance(extensions, dict) else {}


def texture_sources(document, texture_index) -> list[tuple[int, str | None, str | None]]:
    """[(image index, mime type the extension implies or None, extension name or None)] of
    textures[texture_index], core source first; out-of-range or malformed entries are left out
    (the caller reports a texture with no image)."""
    textures = document.list("textures")
    if not isinstance(texture_index, int) or isinstance(texture_index, bool) or not 0 <= texture_index < len(textures):
        return []
    texture = textures[texture_index]
    if not isinstance(texture, dict):
        return []
    count = len(document.list("images"))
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
    if not all(np.isfinite([ox, oy, sx, sy, r])):
        return None
    c, s = float(fpmath.cos(r)), float(fpmath.sin(r))
    translation = np.array([[1.0, 0.0, ox], [0.0, 1.0, oy], [0.0, 0.0, 1.0]])
    rotate = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return arrays.matmul(arrays.matmul(translation, rotate), np.diag([sx, sy, 1.0]))


def apply_uv_transform(uv: np.ndarray, matrix: np.ndarray | None) -> np.ndarray:
    """(n, 2) UVs through a :func:`uv_transform` matrix (unchanged for None)."""
    return uv if matrix is None else arrays.apply(matrix[:2, :2], uv) + matrix[:2, 2]


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Encode linear values in [0, 1] with the sRGB curve (values outside are clipped)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * fpmath.power(c, 1.0 / 2.4) - 0.055)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """Decode sRGB-encoded values in [0, 1] to linear (values outside are clipped)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, fpmath.power((c + 0.055) / 1.055, 2.4))


def primitive_material(asset, primitive):
    """The material (a dict) of a glTF primitive, or None: no glTF, no material, or a bad index."""
    document = getattr(asset, "gltf", None)
    if document is None or primitive.key is None:
        return None
    mesh_index, primitive_index = primitive.key
    try:
        entry = document.list("meshes")[mesh_index]["primitives"][primitive_index]
        material = entry.get("material")
        materials = document.list("materials")
    except (TangentbakeError, LookupError, AttributeError, TypeError, ValueError):
        return None
    if isinstance(material, int) and not isinstance(material, bool) and 0 <= material < len(materials):
        found = materials[material]
        return found if isinstance(found, dict) else None
    return None


def normal_texture_info(asset, primitive):
    """The normalTexture textureInfo of a glTF primitive's material, or None."""
    material = primitive_material(asset, primitive)
    info = material.get("normalTexture") if material is not None else None
    return info if isinstance(info, dict) else None
