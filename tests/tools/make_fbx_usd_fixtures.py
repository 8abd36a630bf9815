"""Make the FBX and USD fixtures (fixtures/FbxUsd/) from the glTF fixtures, with Blender.

Run with a Python that has Blender's ``bpy`` module (``pip install bpy``; Blender 5.3 made the
committed files), from anywhere:

    python tests/tools/make_fbx_usd_fixtures.py [FILE NAME ...]   (default: all of them)

They get a folder of their own (a batch over fixtures/Avocado must not find three inputs with
one output name), with Avocado's normal map scaled to 256 x 256 beside them so the files name
an image inside their folder. It writes, in fixtures/FbxUsd/:

* ``Avocado_normal.png``: fixtures/Avocado/Avocado_normal.png scaled to 256 x 256.
* ``Avocado.fbx``: Avocado as Blender imports it, no tangents stored.
* ``Avocado_tangents.fbx``: the same with Blender's MikkTSpace tangents and bitangents stored
  (``use_tspace``), for the keep-bit-exact test.
* ``Avocado.usdc``: Avocado as binary USD (face-varying normals, indexed st, Z up).
* ``Cube.fbx``, ``Cube.usda``: the Khronos Cube (hard edges, mirrored UVs).
* ``Avocado_embedded.fbx``: Avocado with its (small) normal map embedded in the FBX
  (``embed_textures``; the other images are dropped first).
* ``Prism.fbx``: a pentagonal prism of our own (n-gon caps, hard edges) without UVs.
* ``AvocadoScene.fbx`` and ``.usdc``: two meshes under transformed nodes: a quad cube of our own
  (two materials on alternate faces, rotated and moved) and, as its child, Avocado moved and
  given a second UV set ("UVSwapped", u and v swapped).

Texture paths are stored as bare file names (FBX ``path_mode='STRIP'``) or relative to the file
(USD), and the path Blender stores of the FBX itself is overwritten with a relative spelling, so
nothing of the machine that made them is stored: the script checks the bytes.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import bpy

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures"
OUT = FIXTURES / "FbxUsd"
NORMAL_MAP = "Avocado_normal.png"


def small_normal_map() -> None:
    """Avocado's normal map at 256 x 256 (the original is 2048 x 2048, 3.4 MB)."""
    reset()
    image = bpy.data.images.load(str(FIXTURES / "Avocado" / NORMAL_MAP))
    image.scale(256, 256)
    image.filepath_raw = str(OUT / NORMAL_MAP)
    image.file_format = "PNG"
    image.save()


def reset() -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)


def import_gltf(path: Path) -> list:
    """The glTF's mesh objects; its images point at their files beside it (the importer packs
    them into the .blend, and the USD exporter would then write copies)."""
    before = set(bpy.context.scene.objects)
    bpy.ops.import_scene.gltf(filepath=str(path))
    for image in bpy.data.images:
        if image.packed_file is not None:
            image.unpack(method="REMOVE")
        if image.name == NORMAL_MAP:
            image.filepath = str(OUT / NORMAL_MAP)
    return [o for o in bpy.context.scene.objects if o.type == "MESH" and o not in before]


def export_fbx(path: Path, tangents: bool, embed: bool = False) -> None:
    """Blender stores the path it exports to (DocumentUrl): export into a scratch folder and
    overwrite that path, in place and at the same length, with a relative spelling of the name."""
    scratch = Path(tempfile.mkdtemp())
    exported = scratch / path.name
    _export_fbx(exported, tangents, embed)
    folder = (str(scratch) + "/").encode()  # the file's own path and every texture's absolute one
    relative = b"./" * (len(folder) // 2) + b"/" * (len(folder) % 2)
    data = exported.read_bytes().replace(folder, relative)
    path.write_bytes(data)
    exported.unlink()
    scratch.rmdir()


def _export_fbx(path: Path, tangents: bool, embed: bool) -> None:
    bpy.ops.export_scene.fbx(
        filepath=str(path),
        use_tspace=tangents,
        mesh_smooth_type="OFF",
        path_mode="COPY" if embed else "STRIP",
        embed_textures=embed,
        axis_forward="-Z",
        axis_up="Y",
        bake_anim=False,
        add_leaf_bones=False,
    )


def export_usd(path: Path) -> None:
    bpy.ops.wm.usd_export(
        filepath=str(path),
        root_prim_path="/Scene",  # Blender's default is "/root", which reads like a home folder
        export_textures_mode="PRESERVE",
        relative_paths=True,
        export_mesh_colors=False,
        convert_world_material=False,
    )


def scene_with_two_meshes() -> None:
    """A two-material quad cube (ours) parented over Avocado, both transformed; Avocado gets a
    second UV set."""
    reset()
    bpy.ops.mesh.primitive_cube_add(size=0.04, location=(0, 0, 0))
    cube = bpy.context.active_object
    cube.name = "QuadCube"
    cube.data.name = "QuadCube"
    for name in ("Red", "Blue"):
        cube.data.materials.append(bpy.data.materials.new(name))
    for i, polygon in enumerate(cube.data.polygons):
        polygon.material_index = i % 2
    avocado = import_gltf(FIXTURES / "Avocado" / "Avocado.gltf")[0]
    swapped = avocado.data.uv_layers.new(name="UVSwapped")
    for i, loop in enumerate(avocado.data.uv_layers[0].data):
        swapped.data[i].uv = (loop.uv[1], loop.uv[0])
    avocado.parent = cube
    avocado.location = (0.0, 0.0, 0.08)
    cube.location = (0.1, 0.0, 0.0)
    cube.rotation_euler = (0.0, 0.0, 0.5)


def only_the_normal_map() -> None:
    """Drop every image but the normal map (the embedded fixture must stay small)."""
    for image in list(bpy.data.images):
        if image.name != NORMAL_MAP:
            bpy.data.images.remove(image)


def prism_without_uvs() -> None:
    """A pentagonal prism of our own (two five-sided n-gon caps, five quads, hard edges), its UV
    layer removed."""
    reset()
    bpy.ops.mesh.primitive_cylinder_add(vertices=5, radius=0.05, depth=0.1)
    prism = bpy.context.active_object
    prism.name = prism.data.name = "Prism"
    while prism.data.uv_layers:
        prism.data.uv_layers.remove(prism.data.uv_layers[0])


def clean(path: Path, folders: list[str]) -> None:
    """Fail if a path of this machine ended up in the file."""
    data = path.read_bytes()
    for folder in folders:
        if folder.encode() in data:
            sys.exit(f"{path.name} stores the path {folder!r}; refusing to keep it")


def main() -> None:
    OUT.mkdir(exist_ok=True)
    made = []
    if len(sys.argv) == 1 or NORMAL_MAP in sys.argv[1:]:
        small_normal_map()
        made.append(OUT / NORMAL_MAP)
    with tempfile.TemporaryDirectory() as scratch:
        jobs = [
            ("Avocado.fbx", lambda p: (reset(), import_gltf(FIXTURES / "Avocado" / "Avocado.gltf"), export_fbx(p, False))),
            (
                "Avocado_tangents.fbx",
                lambda p: (reset(), import_gltf(FIXTURES / "Avocado" / "Avocado.gltf"), export_fbx(p, True)),
            ),
            ("Avocado.usdc", lambda p: (reset(), import_gltf(FIXTURES / "Avocado" / "Avocado.gltf"), export_usd(p))),
            ("Cube.fbx", lambda p: (reset(), import_gltf(FIXTURES / "Cube" / "Cube.gltf"), export_fbx(p, False))),
            ("Cube.usda", lambda p: (reset(), import_gltf(FIXTURES / "Cube" / "Cube.gltf"), export_usd(p))),
            ("AvocadoScene.fbx", lambda p: (scene_with_two_meshes(), export_fbx(p, False))),
            ("AvocadoScene.usdc", lambda p: (scene_with_two_meshes(), export_usd(p))),
            ("Prism.fbx", lambda p: (prism_without_uvs(), export_fbx(p, False))),
            (
                "Avocado_embedded.fbx",
                lambda p: (
                    reset(),
                    import_gltf(FIXTURES / "Avocado" / "Avocado.gltf"),
                    only_the_normal_map(),
                    export_fbx(p, False, embed=True),
                ),
            ),
        ]
        wanted = set(sys.argv[1:])  # file names to remake (default: all)
        jobs = [job for job in jobs if not wanted or job[0] in wanted]
        for name, job in jobs:
            target = OUT / name
            job(target)
            clean(target, [str(FIXTURES.parent), scratch, tempfile.gettempdir() + "/"])
            made.append(target)
    for target in made:
        print(f"{target.relative_to(FIXTURES.parent)}: {target.stat().st_size} bytes")


if __name__ == "__main__":
    main()
