"""The file formats tangentbake reads, by extension (no heavy imports: the CLI and the batch
walker use these lists before any mesh library is loaded)."""

GLTF_FORMATS = ("gltf", "glb")
TRIMESH_FORMATS = ("obj", "ply", "stl", "off")
# pymeshlab's mesh readers (its point-cloud-only readers are left out: no triangles to bake).
PYMESHLAB_FORMATS = ("3ds", "bre", "ctm", "dae", "fbx", "ptx", "tri", "vmi", "wrl", "x3d", "x3dv")
FORMATS = TRIMESH_FORMATS + PYMESHLAB_FORMATS
