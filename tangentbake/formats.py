"""The file formats tangentbake reads, by extension (no heavy imports: the CLI and the batch
walker use these lists before any mesh library is loaded)."""

GLTF_FORMATS = ("gltf", "glb")
GLTF_SUFFIXES = tuple(f".{name}" for name in GLTF_FORMATS)
# Read in this process (OBJ and STL through trimesh's parsers, PLY and OFF by tangentbake.ingest).
IN_PROCESS_FORMATS = ("obj", "ply", "stl", "off")
# Scene formats read with their nodes, materials and every attribute (FBX through ufbx, USD through usd-core).
FBX_FORMATS = ("fbx",)
USD_FORMATS = ("usd", "usda", "usdc", "usdz")
SCENE_FORMATS = FBX_FORMATS + USD_FORMATS
# pymeshlab's mesh readers, run in a child process (its point-cloud-only readers are left out: no triangles to bake).
PYMESHLAB_FORMATS = ("3ds", "bre", "ctm", "dae", "ptx", "tri", "vmi", "wrl", "x3d", "x3dv")
FORMATS = IN_PROCESS_FORMATS + SCENE_FORMATS + PYMESHLAB_FORMATS


def is_gltf(path) -> bool:
    """Whether ``path`` names a glTF asset (.gltf or .glb, any case)."""
    import os

    return os.fspath(path).lower().endswith(GLTF_SUFFIXES)
