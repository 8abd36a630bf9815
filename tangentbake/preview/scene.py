"""The preview scene: options, camera, and the draw list (world-space primitives with materials).

Every default below is an option so renders are reproducible and comparable between runs and
machines. World space is the glTF scene with node transforms applied
(object space for other formats). The camera is placed so the bounding sphere (centre = the
bounding-box centre c, radius R = max |p − c|) fills the vertical field of view and lies
entirely between the near and far planes; the rasterizer relies on that (no near clipping).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import arrays, fpmath
from ..errors import InputError
from ..gltf import material as view
from ..gltf.material import apply_uv_transform, texture_sources, uv_transform
from ..gltf.material import texcoord as texcoord_of
from ..mesh import Asset, Primitive
from .options import PreviewOptions
from .shading import CLAMP_TO_EDGE, MIRRORED_REPEAT, REPEAT

# --------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class Camera:
    eye: np.ndarray
    view_projection: np.ndarray  # (4, 4), column vectors: clip = VP @ (p, 1)
    near: float
    far: float
    distance: float


# Every product below goes through tangentbake.arrays and every sine through tangentbake.fpmath:
# numpy's ``@`` and np.linalg call BLAS/LAPACK, and np.sin or glibc's math.sin pick kernels by
# processor, so the camera (and with it every pixel edge) would otherwise move in its last bits
# from one machine to the next.


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / arrays.norm(v)


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    forward = _unit(target - eye)
    side = _unit(arrays.cross(forward, up))
    true_up = arrays.cross(side, forward)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = side, true_up, -forward
    view[:3, 3] = -arrays.apply(view[:3, :3], eye)
    return view


def _up_for(direction: np.ndarray) -> np.ndarray:
    # +Y up, except when looking along Y, where +Y would be parallel to the view.
    return np.array([0.0, 0.0, 1.0]) if abs(direction[1]) > 0.999 else np.array([0.0, 1.0, 0.0])


def bounding_sphere(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre of the bounding box and R = max |p − c|."""
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    return centre, float(np.sqrt(((points - centre) ** 2).sum(axis=1).max()))


def make_camera(centre: np.ndarray, radius: float, options: PreviewOptions) -> Camera:
    """Perspective camera framing the bounding sphere: distance R / sin(fov/2), near =
    max(dist − 1.01R, 1e-4R), far = dist + 1.01R, D3D-style depth in [0, 1]."""
    half = float(fpmath.radians(options.fov)) / 2.0
    sin_half, cos_half = float(fpmath.sin(half)), float(fpmath.cos(half))
    distance = radius / sin_half
    direction = _unit(options.view)
    eye = centre + distance * direction
    near = max(distance - 1.01 * radius, 1e-4 * radius)
    far = distance + 1.01 * radius
    width, height = options.size
    f = cos_half / sin_half  # 1 / tan(fov / 2)
    projection = np.zeros((4, 4))
    projection[0, 0] = f * height / width
    projection[1, 1] = f
    projection[2, 2] = far / (near - far)
    projection[2, 3] = near * far / (near - far)
    projection[3, 2] = -1.0
    return Camera(
        eye=eye,
        view_projection=arrays.matmul(projection, _look_at(eye, centre, _up_for(direction))),
        near=near,
        far=far,
        distance=distance,
    )


def light_camera(centre: np.ndarray, radius: float, light) -> np.ndarray:
    """Orthographic view-projection of the shadow map: looks along −L at the bounding sphere."""
    direction = _unit(light)
    eye = centre + 2.0 * radius * direction
    near, far = 0.99 * radius, 3.01 * radius
    extent = 1.01 * radius
    projection = np.zeros((4, 4))
    projection[0, 0] = projection[1, 1] = 1.0 / extent
    projection[2, 2] = -1.0 / (far - near)
    projection[2, 3] = -near / (far - near)
    projection[3, 3] = 1.0
    return arrays.matmul(projection, _look_at(eye, centre, _up_for(direction)))


# --------------------------------------------------------------------------- scene graph


@dataclass
class Material:
    base_factor: tuple = (1.0, 1.0, 1.0)
    base_image: object = None  # key into Scene.images
    base_wrap: tuple = (REPEAT, REPEAT)
    base_uv: str = "uv"
    normal_image: object = None
    normal_wrap: tuple = (REPEAT, REPEAT)
    normal_scale: float = 1.0
    double_sided: bool = False


@dataclass
class DrawItem:
    """One primitive instance in world space. attributes: position, normal (n, 3); tangent (n, 4),
    uv, uv_base (n, 2) where present. faces (m, 3) int64, counter-clockwise front."""

    name: str
    attributes: dict
    faces: np.ndarray
    material: Material
    source: Primitive
    file_tangents: bool = False  # the input gave this primitive a TANGENT (--verify judges it even without a normal map)


@dataclass
class Scene:
    items: list[DrawItem]
    images: dict = field(default_factory=dict)  # key -> (h, w, c) float64; base colour already linear
    centre: np.ndarray = None
    radius: float = 0.0

    @property
    def triangles(self) -> int:
        return sum(len(item.faces) for item in self.items)


def node_matrix(document, index: int) -> np.ndarray:
    """A glTF node's local matrix: ``matrix`` (column-major) or T·R·S."""
    node = document.list("nodes")[index]
    if "matrix" in node:
        values = np.asarray(node["matrix"], dtype=np.float64)
        if values.shape != (16,) or not np.isfinite(values).all():
            raise document.fail(f"nodes[{index}].matrix is not 16 finite numbers")
        return values.reshape(4, 4).T
    t = np.asarray(node.get("translation", [0, 0, 0]), dtype=np.float64)
    x, y, z, w = np.asarray(node.get("rotation", [0, 0, 0, 1]), dtype=np.float64)
    s = np.asarray(node.get("scale", [1, 1, 1]), dtype=np.float64)
    if t.shape != (3,) or s.shape != (3,) or not np.isfinite(np.r_[t, s, x, y, z, w]).all():
        raise document.fail(f"nodes[{index}] has an invalid translation, rotation or scale")
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm == 0.0:
        raise document.fail(f"nodes[{index}].rotation is a zero quaternion")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    matrix = np.eye(4)
    matrix[:3, :3] = rotation * s[None, :]
    matrix[:3, 3] = t
    return matrix


def mesh_instances(document) -> list[tuple[int, np.ndarray]]:
    """(mesh index, world matrix) for every node of the default scene that draws a mesh.

    The default scene is ``scene`` (else scene 0); without scenes, every root node; without
    nodes, every mesh once at the origin.
    """
    nodes = document.list("nodes")
    scenes = document.list("scenes")
    if scenes:
        chosen = document.json.get("scene", 0)
        if not (isinstance(chosen, int) and 0 <= chosen < len(scenes)):
            raise document.fail(f"scene {chosen} does not exist")
        roots = scenes[chosen].get("nodes", [])
    elif nodes:
        children = {c for node in nodes for c in node.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    else:
        return [(i, np.eye(4)) for i in range(len(document.list("meshes")))]
    instances = []
    stack = [(root, np.eye(4), ()) for root in reversed(roots)]
    while stack:
        index, parent, path = stack.pop()
        if not (isinstance(index, int) and 0 <= index < len(nodes)):
            raise document.fail(f"node {index} does not exist")
        if index in path:
            raise document.fail(f"the node hierarchy has a cycle through node {index}")
        world = arrays.matmul(parent, node_matrix(document, index))
        node = nodes[index]
        if isinstance(node.get("mesh"), int):
            instances.append((node["mesh"], world))
        for child in reversed(node.get("children", [])):
            stack.append((child, world, path + (index,)))
    return instances


def transform_item(primitive: Primitive, matrix: np.ndarray) -> tuple[dict, bool]:
    """(world-space attributes, whether the matrix mirrors). Normals go through the inverse transpose; tangents through the
    matrix; w flips when the matrix mirrors (det < 0): cross(M a, M b) = det(M)·M⁻ᵀ(a × b), so
    the bitangent the file meant, M·B, is w·sign(det)·cross(N', T')."""
    if np.array_equal(matrix, np.eye(4)):
        # No node transform (most files): the attributes are already world space. Skipping the
        # products and renormalization saved 0.6 s on a million-vertex sphere.
        attributes = {"position": primitive.positions}
        for key, name in (("normal", "normals"), ("tangent", "tangents"), ("uv", "uvs")):
            if getattr(primitive, name) is not None:
                attributes[key] = getattr(primitive, name)
        return attributes, False
    linear = matrix[:3, :3]
    attributes = {"position": arrays.apply(linear, primitive.positions) + matrix[:3, 3]}
    det = arrays.det3(linear)
    if det == 0.0 or not math.isfinite(det):
        raise InputError(None, f"{primitive.name}: its node transform is singular")
    if primitive.normals is not None:
        # n' = n · M⁻¹, i.e. the rows of n through M⁻ᵀ.
        normal = arrays.apply(arrays.inverse3(linear).T, primitive.normals)
        attributes["normal"] = normal / np.maximum(arrays.norm(normal), 1e-300)[:, None]
    if primitive.tangents is not None:
        tangent = arrays.apply(linear, primitive.tangents[:, :3])
        tangent /= np.maximum(arrays.norm(tangent), 1e-300)[:, None]
        attributes["tangent"] = np.concatenate([tangent, primitive.tangents[:, 3:4] * math.copysign(1.0, det)], axis=1)
    if primitive.uvs is not None:
        attributes["uv"] = primitive.uvs
    return attributes, det < 0.0


# --------------------------------------------------------------------------- building the draw list

WRAPS = (REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT)
# Texels are stored in float32, the one exception to "float64 inside" (docs/conventions.md, Precision): a 2048² RGB
# map is 50 MB instead of 100 MB, and sampling widens to float64 before any arithmetic. The
# rounding (relative 6e-8) is far below one 8-bit step (4e-3); docs/preview.md (Rasterizer)
# has the renders that came out byte-identical either way.
TEXTURE_DTYPE = np.float32


class _TextureLoader:
    """Reads each glTF image once (file, data: URI or GLB buffer view) into Scene.images."""

    def __init__(self, document, images: dict):
        self.document = document
        self.images = images

    def texture(self, info, srgb: bool, what: str):
        """(image key, (wrapS, wrapT), texCoord, uv transform) of a textureInfo, or None."""
        document = self.document
        if not isinstance(info, dict) or not isinstance(info.get("index"), int):
            return None
        texture = view.texture_of(document, info["index"])
        if texture is None:
            raise document.fail(f"{what} names texture {info['index']}, which does not exist")
        sources = texture_sources(document, info["index"])  # core source first, then extensions'
        if not sources:
            raise document.fail(f"{what}: texture {info['index']} has no image")
        source = sources[0][0]
        wrap = (REPEAT, REPEAT)
        sampler_index, sampler = view.sampler_of(document, texture)
        if sampler is not None:
            wrap = (sampler.get("wrapS", REPEAT), sampler.get("wrapT", REPEAT))
            if wrap[0] not in WRAPS or wrap[1] not in WRAPS:
                raise document.fail(f"samplers[{sampler_index}] has an unknown wrap mode {wrap}")
        key = (source, srgb)
        if key not in self.images:
            self.images[key] = self._read(source, srgb)
        return key, wrap, texcoord_of(info), uv_transform(info)

    def _read(self, index: int, srgb: bool) -> np.ndarray:
        from . import images as io

        document = self.document
        label = f"{document.path} (images[{index}])"
        source = view.image_source(document, index)  # bufferView, data URI or a file in the folder
        if source.kind == "file":
            if not source.path.is_file():
                raise document.fail(f"images[{index}] file '{source.path.name}' not found")
            pixels = io.read_image(source.path, None, TEXTURE_DTYPE, srgb)
        else:
            pixels = io.read_image_bytes(source.data, source.mime(), label, TEXTURE_DTYPE, srgb)
        return _texture_pixels(pixels, srgb, label)


def _texture_pixels(pixels: np.ndarray, srgb: bool, label: str) -> np.ndarray:
    """RGB of a decoded image (already linear for a base colour: images.read_image(srgb=True))."""
    channels = pixels.shape[2]
    if channels < 3:
        if srgb:  # grey (+alpha) base colour
            pixels = np.repeat(pixels[:, :, :1], 3, axis=2)
        else:
            raise InputError(label, f"normal map has {channels} channel(s); it needs 3 (RGB) or 4")
    return np.ascontiguousarray(pixels[:, :, :3], dtype=TEXTURE_DTYPE)


def _extra_uvs(document, primitive_json: dict, texcoord: int, source_vertex: np.ndarray, name: str) -> np.ndarray:
    from ..gltf.document import read_accessor

    key = f"TEXCOORD_{texcoord}"
    attributes = primitive_json.get("attributes", {})
    if key not in attributes:
        raise document.fail(f"{name}: the material samples {key}, which the primitive does not have")
    return read_accessor(document, attributes[key])[source_vertex]


def _prepare(primitive: Primitive, needs_tangents: bool, tangent_source: str, method: str, path) -> Primitive:
    """Normals (computed where missing) and, when needed, tangents (baked where missing or asked),
    through the pipeline, as bake would make them."""
    from ..bake import run as bake_run
    from ..bake.options import BakeOptions, TangentOptions

    if needs_tangents and (tangent_source == "bake" or primitive.tangents is None):
        baked, _, _ = bake_run.bake_primitive(
            primitive.with_(tangents=None), BakeOptions(tangents=TangentOptions(method=method)), path
        )
        return baked
    return bake_run.with_normals(primitive, path)


def _instances(asset: Asset, document) -> list:
    """(primitive, its JSON, world matrix) of every draw: each node of a glTF's default scene that
    draws a read primitive, or each primitive once at the origin for other formats."""
    if document is None:
        return [(primitive, {}, np.eye(4)) for primitive in asset.primitives]
    by_key = {primitive.key: primitive for primitive in asset.primitives}
    instances = []
    meshes = document.list("meshes")
    for mesh_index, matrix in mesh_instances(document):
        if not 0 <= mesh_index < len(meshes):
            raise document.fail(f"a node names mesh {mesh_index}, which does not exist")
        for primitive_index, primitive_json in enumerate(meshes[mesh_index].get("primitives", [])):
            primitive = by_key.get((mesh_index, primitive_index))
            if primitive is not None:
                instances.append((primitive, primitive_json, matrix))
    return instances


def _material(primitive: Primitive, material_json: dict, loader, own_normal: bool):
    """(Material with factors, base colour texture, normal texture) of a primitive's material; a
    texture is :meth:`_TextureLoader.texture`'s tuple or None (no normal texture unless
    ``own_normal``: a --normal-map replaces it)."""
    material = Material()
    pbr = material_json.get("pbrMetallicRoughness", {})
    factor = pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])
    material.base_factor = tuple(float(c) for c in factor[:3])
    material.double_sided = bool(material_json.get("doubleSided", False))
    if loader is None:
        return material, None, None
    base_info = view.texture_info(material_json, "pbrMetallicRoughness.baseColorTexture")
    base = loader.texture(base_info, True, f"{primitive.name} baseColorTexture")
    normal_info = view.texture_info(material_json, view.NORMAL_SLOT)
    normal = loader.texture(normal_info, False, f"{primitive.name} normalTexture") if own_normal else None
    return material, base, normal


def _bind_base(material: Material, attributes: dict, base, normal, prepared: Primitive, document, primitive_json, name) -> None:
    """The base colour texture on ``material``, with its own UVs (``uv_base``) when its UV set or
    transform differs from the normal map's."""
    key, wrap, texcoord, uv_matrix = base
    material.base_image, material.base_wrap = key, wrap
    if texcoord != (prepared.texcoord or 0) or (normal is not None and normal[3] is not None):
        uvs = _extra_uvs(document, primitive_json, texcoord, prepared.source_vertex, name)
        attributes["uv_base"] = apply_uv_transform(uvs, uv_matrix)
        material.base_uv = "uv_base"
    elif uv_matrix is not None and "uv" in attributes:
        attributes["uv_base"] = apply_uv_transform(attributes["uv"], uv_matrix)
        material.base_uv = "uv_base"


def build_scene(
    asset: Asset,
    options: PreviewOptions,
    normal_map=None,
    tangent_source: str | None = None,
    method: str | None = None,
    force_tangents: bool = False,
    images: dict | None = None,
    fallback_normal_map=None,
) -> Scene:
    """World-space draw list of ``asset``.

    normal_map : (h, w, 3) float64 in [0, 1], replacing every material's normal texture.
    tangent_source / method : override ``options.tangents`` / ``options.method`` (--verify renders
    the reference with ``"bake"`` and the reference method).
    force_tangents : give every primitive tangents even without a normal map (--verify).
    images : a cache shared between the two renders of --verify.
    fallback_normal_map : like ``normal_map`` but only for materials without a normal texture.
    """
    tangent_source = tangent_source or options.tangents
    method = method or options.method
    images = {} if images is None else images
    document = asset.gltf
    loader = _TextureLoader(document, images) if document is not None else None
    if normal_map is not None:
        images["override-normal"] = np.asarray(normal_map, dtype=TEXTURE_DTYPE)
    if fallback_normal_map is not None:
        images["fallback-normal"] = np.asarray(fallback_normal_map, dtype=TEXTURE_DTYPE)
    tangent_modes = options.mode in ("tangents", "bitangents", "handedness")
    items = []
    prepared_cache = {}
    for primitive, primitive_json, matrix in _instances(asset, document):
        material_json = view.material_of(document, primitive_json) or {}
        material, base, normal = _material(primitive, material_json, loader, normal_map is None)
        has_normal_map = normal is not None or normal_map is not None or fallback_normal_map is not None
        needs_tangents = has_normal_map or tangent_modes or force_tangents
        cache_key = id(primitive)
        if cache_key not in prepared_cache:
            prepared_cache[cache_key] = _prepare(primitive, needs_tangents, tangent_source, method, asset.path)
        prepared = prepared_cache[cache_key]
        attributes, mirrored = transform_item(prepared, matrix)
        faces = prepared.faces[:, ::-1].copy() if mirrored else prepared.faces  # keep CCW = front
        if normal is not None:
            key, wrap, texcoord, uv_matrix = normal
            material.normal_image, material.normal_wrap = key, wrap
            material.normal_scale = float(view.texture_info(material_json, view.NORMAL_SLOT).get("scale", 1.0))
            if "uv" in attributes:
                attributes["uv"] = apply_uv_transform(attributes["uv"], uv_matrix)
        elif normal_map is not None:
            material.normal_image = "override-normal"
        elif fallback_normal_map is not None:
            material.normal_image = "fallback-normal"
        if base is not None:
            _bind_base(material, attributes, base, normal, prepared, document, primitive_json, primitive.name)
        if has_normal_map and "uv" not in attributes:
            raise InputError(asset.path, f"{primitive.name} has a normal map but no UVs")
        items.append(
            DrawItem(
                name=primitive.name,
                attributes=attributes,
                faces=faces,
                material=material,
                source=prepared,
                file_tangents=primitive.tangents is not None,
            )
        )
    if not items:
        raise InputError(asset.path, "nothing to draw (no node of the default scene draws a triangle primitive)")
    points = np.concatenate([item.attributes["position"] for item in items])
    centre, radius = bounding_sphere(points)
    if not (radius > 0.0 and math.isfinite(radius)):
        raise InputError(asset.path, "the scene has zero extent (all positions are the same point)")
    return Scene(items=items, images=images, centre=centre, radius=radius)
