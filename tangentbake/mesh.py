"""The data model that flows through the pipeline.

A :class:`Primitive` is one indexed triangle mesh with per-vertex attributes, always float64 /
int64 inside. UVs follow the glTF convention everywhere in the package: (0, 0) is the image's
upper-left corner and v grows downwards. Loaders of formats with v up (OBJ, PLY, ...) flip v on
the way in; the writer stores UVs unchanged.

``source_vertex`` maps each vertex to the vertex of the *original* primitive it was made from
(vertices are split by crease normals, UV unwrapping and mirrored-UV handedness). The glTF writer
uses it to carry every other attribute (colours, joints, morph targets, ...) to the new layout.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class PrimitiveStats:
    """What the stages found out about one primitive, for the bake summary (docs/bake.md): each
    stage returns its primitive with ``stats.with_(...)`` of its own fields.

    From the reader: ``lost`` (what it could not keep), ``quantized_normals`` (NORMAL stored as
    integers), ``quantized_tangents`` (TANGENT stored as normalized integers), ``uvs_ignored`` (``"identical"``: one UV at every vertex, dropped).
    From ingest.prepare: ``normals_computed``, ``normals_repaired`` (rows replaced),
    ``unwrapped``, ``unwrap_reason`` (``"no-uvs"``, ``"uvs-identical"``, ``"unwrap-always"``),
    ``atlas`` (the unwrap's quality report).
    From bake_tangents: ``split_vertices``, ``degenerate_triangles``, ``inherited_vertices``,
    ``fallback_vertices``, ``mikktspace_repaired_corners``.
    From bake.run.framed_primitives: ``tangent_source`` (``"file"`` or the method baked).
    """

    lost: tuple[str, ...] = ()
    quantized_normals: bool = False
    quantized_tangents: bool = False
    uvs_ignored: str | None = None
    normals_computed: bool = False
    normals_repaired: int = 0
    unwrapped: bool = False
    unwrap_reason: str | None = None
    atlas: dict | None = None
    split_vertices: int = 0
    degenerate_triangles: int = 0
    inherited_vertices: int = 0
    fallback_vertices: int = 0
    mikktspace_repaired_corners: int = 0
    tangent_source: str | None = None

    def with_(self, **changes) -> "PrimitiveStats":
        """A copy with some fields replaced (unknown names are a TypeError)."""
        return replace(self, **changes)


@dataclass(frozen=True)
class Primitive:
    """One triangle primitive.

    positions : (n, 3) float64
    faces : (m, 3) int64, counter-clockwise about the front face
    normals : (n, 3) float64 or None, unit length
    uvs : (n, 2) float64 or None, glTF convention (v down)
    tangents : (n, 4) float64 or None, xyz unit, w = ±1 (glTF convention)
    source_vertex : (n,) int64, index into the primitive as loaded
    name : label used in messages and reports, e.g. ``"mesh 0 'Body' primitive 1"``
    key : (mesh index, primitive index) in the source glTF, or None for other formats
    texcoord : which TEXCOORD_n set ``uvs`` came from (glTF), or None
    indexed : False for a glTF primitive without indices (vertices are never shared)
    stats : PrimitiveStats, what the stages found (for the summary)
    weld_normals : (n, 3) float64 or None, the supplied normals before ingest normalized them
        (repaired rows take the repaired normal); MikkTSpace mode welds on these, as the
        reference welds on the values it is given. None where normals were computed.
    morph_targets : glTF morph targets, one dict per target of float64 deltas over the vertices
        as loaded ({"POSITION": (n0, 3), "NORMAL": (n0, 3), "TEXCOORD": (n0, 2)} for the UV set
        ``uvs`` came from, only the ones the target has; index them through ``source_vertex``)
    morph_tangents : after a bake, one (n, 3) float64 TANGENT delta per morph target in this
        primitive's vertex layout, or None for a target that gets none
    """

    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    uvs: np.ndarray | None = None
    tangents: np.ndarray | None = None
    source_vertex: np.ndarray | None = None
    name: str = "mesh"
    key: tuple[int, int] | None = None
    texcoord: int | None = None
    indexed: bool = True
    stats: PrimitiveStats = field(default_factory=PrimitiveStats)
    weld_normals: np.ndarray | None = None
    morph_targets: tuple = ()
    morph_tangents: tuple = ()

    def __post_init__(self):
        if self.source_vertex is None:
            object.__setattr__(self, "source_vertex", np.arange(len(self.positions), dtype=np.int64))

    @property
    def vertex_count(self) -> int:
        return int(len(self.positions))

    @property
    def face_count(self) -> int:
        return int(len(self.faces))

    def with_(self, **changes) -> "Primitive":
        """A copy with some fields replaced (the model is immutable)."""
        return replace(self, **changes)

    def remap(self, vertex_map: np.ndarray, faces: np.ndarray, **changes) -> "Primitive":
        """A copy whose vertices are ``vertex_map`` (indices into this primitive's vertices).

        Attributes not given in ``changes`` are gathered through ``vertex_map``.
        """
        vertex_map = np.asarray(vertex_map, dtype=np.int64)
        # An identity map (no vertex moved) shares the arrays: the model is immutable, so a
        # gather would only copy them.
        identity = len(vertex_map) == self.vertex_count and bool((vertex_map == np.arange(len(vertex_map))).all())
        gathered = {}
        for name in ("positions", "normals", "uvs", "tangents", "weld_normals"):
            if name in changes:
                continue
            value = getattr(self, name)
            gathered[name] = None if value is None else (value if identity else value[vertex_map])
        gathered["source_vertex"] = self.source_vertex if identity else self.source_vertex[vertex_map]
        gathered.update(changes)
        return replace(self, faces=faces, **gathered)


@dataclass(frozen=True)
class SceneMaterial:
    """A material of a non-glTF file: its name and the normal-map image it names, if that image
    lies inside the input's folder (``normal_texture``: its path relative to that folder, '/'
    separated; ``normal_texcoord``: the TEXCOORD_n set the map samples)."""

    name: str
    normal_texture: str | None = None
    normal_texcoord: int = 0
    normal_image: bytes | None = None  # the map's bytes where it lives inside the file (a .usdz)
    # where the file says its normal map is, inside the input's folder, when no file is there (so
    # a batch redoes the asset once one appears): relative paths, '/' separated
    missing_textures: tuple[str, ...] = ()


@dataclass(frozen=True)
class SceneNode:
    """A node of a non-glTF scene: ``matrix`` is its 4x4 transform to the glTF scene's space
    (column vectors, metres, +Y up; None for identity); ``mesh`` indexes ``Scene.meshes``."""

    name: str
    matrix: np.ndarray | None
    mesh: int


@dataclass
class Scene:
    """Where the primitives of a non-glTF file (FBX, USD) sit: meshes (name, primitive indices),
    the nodes that place them, the materials, each primitive's material (or None), and each
    primitive's further attributes as loaded (``{"TEXCOORD_1": (n, 2) array}``), which the writer
    gathers through ``Primitive.source_vertex``."""

    meshes: list[tuple[str, list[int]]]
    nodes: list[SceneNode]
    materials: list[SceneMaterial]
    primitive_material: list[int | None]
    attributes: list[dict]


@dataclass
class Asset:
    """What ingest returns: the primitives of one file, and the source glTF document if any."""

    path: str
    primitives: list[Primitive]
    gltf: object | None = None  # tangentbake.gltf.document.GltfDocument for glTF/GLB input
    format: str = ""
    scene: Scene | None = None  # nodes, meshes and materials of an FBX or USD input


def triangle_arrays(positions, faces, caller: str) -> tuple[np.ndarray, np.ndarray]:
    """``positions`` as contiguous (n, 3) float64 and ``faces`` as contiguous (m, 3) int64 indices
    into them, or a ValueError starting with ``caller``: the arguments every kernel over a
    triangle mesh checks before it indexes anything (a caller's bug, not bad input: loaders
    refuse bad files with InputErrors of their own first)."""
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"{caller}: positions must be (n, 3), got {positions.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"{caller}: faces must be (m, 3), got {faces.shape}")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(positions)):
        raise ValueError(f"{caller}: a face refers to a vertex outside 0..{len(positions) - 1}")
    return positions, faces
