"""Make the bake-map test data (fixtures/BakeMap/): mesh pairs and Blender's Cycles normal bakes of them.

Run from the project root with the project's interpreter (numpy, trimesh, pymeshlab, tangentbake);
Blender runs in a child interpreter that has PyPI ``bpy`` (its own venv: bpy pins its own numpy),
named by ``--blender-python`` or the environment variable TANGENTBAKE_BPY_PYTHON:

    python tests/tools/make_bake_map_references.py meshes             # mesh files and digests only
    python tests/tools/make_bake_map_references.py bake [CASE ...]     # + Blender's reference maps

Cases (fixtures/BakeMap/references.json records every number below):

* ``sphere``: HIGH = ``tangentbake.bench.generate.bumpy_sphere(80_000)`` (81,920 triangles, amplitude 0.03,
  frequency 10, analytic normals), LOW = ``tangentbake.bench.generate.uv_sphere(64, 32)``. HIGH is not
  stored: the test regenerates it, and references.json holds the SHA-256 of its arrays (and of the
  OBJ text Blender read) so a changed generator fails loudly. LOW is stored as ``sphere_low.obj``.
* ``bunny``: HIGH = fixtures/StanfordBunny/stanford-bunny.obj (69,451 triangles), LOW = its pymeshlab
  quadric edge collapse to 4,000 triangles, normals computed and UVs unwrapped by
  ``tangentbake bake LOW_RAW.obj -o bunny_low.glb --method mikktspace --crease 180``; stored as
  ``bunny_low.glb`` (tangentbake's output, with TANGENT) and ``bunny_low.obj`` (the same arrays as
  Blender read them).

Every LOW OBJ has its positions welded (one ``v`` per position, equal to 1e-6, so Blender's own
vertex normals, which aim its rays, are smooth across UV seams), one ``vt`` and one ``vn`` per
vertex of the primitive, and every number printed as the float32 it stands for (``%.9g`` gives that
float32 back exactly), so Blender and tangentbake read the same float32 values. ``vt`` is
``1 − v`` of the glTF UV (OBJ's v is up).

Blender's bake (``bake`` step, BLENDER_BAKE below): OBJ import with the identity axis setting
(``forward_axis='Y', up_axis='Z'``), so no transform; the script then checks that LOW's UV of every
corner equals the file's bit for bit, that the vertex count is the file's (nothing merged or
split) and measures the angle between Blender's corner normals and the file's (custom normals are
stored in Blender's own encoding: the largest angle is recorded, and must stay under 0.1°: about 0.03° is what its encoding loses); every
face of both meshes smooth. Cycles on the CPU, 1 sample, bake type NORMAL, normal space TANGENT,
swizzle +X +Y +Z (OpenGL, green up), selected to active without a cage object, ``cage_extrusion``
and ``max_ray_distance`` per case, margin 0, ``use_clear`` off, into an 8-bit RGB image of
Non-Color data filled with black (0, 0, 0) first: a texel Blender did not bake (outside every UV
triangle, or its ray missed) stays black, which no baked unit normal encodes. The PNG Blender saved
is stored as it is after a lossless re-encode (same pixels, checked). fixtures/BakeMap/README.md
spells out Blender's ray and conversion rule, which bake-map has to match.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
OUT = REPO / "fixtures" / "BakeMap"
BUNNY = REPO / "fixtures" / "StanfordBunny" / "stanford-bunny.obj"
SIZE = 1024

SPHERE = {"high": {"generator": "bumpy_sphere", "target_triangles": 80_000, "amplitude": 0.03, "frequency": 10.0},
          "low": {"generator": "uv_sphere", "n_lon": 64, "n_lat": 32}}  # fmt: skip
BUNNY_DECIMATION = {"targetfacenum": 4000, "preservenormal": True, "preservetopology": True, "preserveboundary": True,
                    "qualitythr": 0.5, "optimalplacement": True, "planarquadric": True}  # fmt: skip
# Cage extrusion e and max_ray_distance 2e: Blender's ray starts e above the low surface and a hit
# counts up to 2e from there, so the search covers e on both sides of the low surface.
CAGE = {"sphere": 0.1, "bunny": 0.005}  # the bunny: 2 % of its 0.25 bounding-box diagonal

# ------------------------------------------------------------------------------------ Blender side

# Runs inside the bpy interpreter: argv = LOW.obj HIGH.obj OUT.png SIZE EXTRUSION MAX_RAY EXPECT.npz
# (EXPECT: per-corner UVs and unit normals of LOW as the file gives them; an empty string skips the
# checks, for the benchmark). Prints one JSON line of timings and checks.
BLENDER_BAKE = r"""
import json, sys, time
start = time.perf_counter()
import numpy as np
import bpy
imported = time.perf_counter()
low_path, high_path, out_path = sys.argv[1], sys.argv[2], sys.argv[3]
size, extrusion, max_ray = int(sys.argv[4]), float(sys.argv[5]), float(sys.argv[6])
expect = sys.argv[7] if len(sys.argv) > 7 else ""
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene

def load(path):
    before = set(bpy.data.objects)
    bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z")
    new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    assert len(new) == 1, f"{path}: {len(new)} meshes"
    obj = new[0]
    mesh = obj.data
    mesh.polygons.foreach_set("use_smooth", np.ones(len(mesh.polygons), dtype=bool))
    for name in ("sharp_edge", "sharp_face"):
        if name in mesh.attributes:
            mesh.attributes.remove(mesh.attributes[name])
    mesh.update()
    return obj

low, high = load(low_path), load(high_path)
read = time.perf_counter()
report = {"version": bpy.app.version_string}
for obj in (low, high):
    m = obj.matrix_world
    assert all(abs(m[i][j] - (1.0 if i == j else 0.0)) == 0.0 for i in range(4) for j in range(4)), "not identity"
mesh = low.data
if expect:
    data = np.load(expect)
    corners = len(mesh.loops)
    uv = np.zeros(2 * corners, dtype=np.float32)
    mesh.uv_layers.active.data.foreach_get("uv", uv)
    assert corners == len(data["uv"]), (corners, len(data["uv"]))
    report["uv_bits_equal"] = bool(np.array_equal(uv.reshape(-1, 2), data["uv"]))
    assert report["uv_bits_equal"], "LOW's UVs changed on import"
    normal = np.zeros(3 * corners, dtype=np.float32)
    mesh.corner_normals.foreach_get("vector", normal)
    cosine = np.clip(np.sum(normal.reshape(-1, 3).astype(np.float64) * data["normal"], axis=1), -1.0, 1.0)
    report["corner_normal_max_deg"] = float(np.degrees(np.arccos(cosine.min())))
    assert report["corner_normal_max_deg"] < 0.1, report
    report["vertices"] = len(mesh.vertices)
    assert len(mesh.vertices) == int(data["vertices"]), "LOW's vertices were merged or split"
    smooth = np.zeros(len(mesh.polygons), dtype=bool)
    mesh.polygons.foreach_get("use_smooth", smooth)
    assert smooth.all()

image = bpy.data.images.new("bake", size, size, alpha=False, float_buffer=False, is_data=True)
image.generated_color = (0.0, 0.0, 0.0, 1.0)
image.colorspace_settings.name = "Non-Color"
material = bpy.data.materials.new("bake")
material.use_nodes = True
node = material.node_tree.nodes.new("ShaderNodeTexImage")
node.image = image
node.select = True
material.node_tree.nodes.active = node
low.data.materials.append(material)

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = 1
scene.render.bake.margin = 0
bpy.ops.object.select_all(action="DESELECT")
high.select_set(True)
low.select_set(True)
bpy.context.view_layer.objects.active = low
setup = time.perf_counter()
result = bpy.ops.object.bake(type="NORMAL", normal_space="TANGENT", normal_r="POS_X", normal_g="POS_Y", normal_b="POS_Z",
                             use_selected_to_active=True, use_cage=False, cage_extrusion=extrusion,
                             max_ray_distance=max_ray, margin=0, use_clear=False, target="IMAGE_TEXTURES",
                             save_mode="INTERNAL")
assert result == {"FINISHED"}, result
baked = time.perf_counter()
image.filepath_raw = out_path
image.file_format = "PNG"
image.save()
done = time.perf_counter()
report.update(import_bpy_s=imported - start, obj_import_s=read - imported, setup_s=setup - read, bake_s=baked - setup,
              save_s=done - baked, low_faces=len(low.data.polygons), high_faces=len(high.data.polygons))
print(json.dumps(report))
"""


def blender_python(given: str | None) -> str:
    path = given or os.environ.get("TANGENTBAKE_BPY_PYTHON")
    if not path:
        raise SystemExit(
            "make_bake_map_references: give --blender-python or set TANGENTBAKE_BPY_PYTHON (an interpreter with bpy)"
        )
    return path


def run_blender(python: str, low: Path, high: Path, out: Path, size: int, extrusion: float, max_ray: float, expect: str = ""):
    """Run BLENDER_BAKE in a child; returns its JSON report."""
    with tempfile.TemporaryDirectory() as work:
        script = Path(work) / "blender_bake.py"
        script.write_text(BLENDER_BAKE)
        command = [python, str(script), str(low), str(high), str(out), str(size), repr(extrusion), repr(max_ray), expect]
        done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"make_bake_map_references: Blender failed on {low.name}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------ mesh files


def f32(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64).astype(np.float32))


def digest(*arrays) -> str:
    """SHA-256 over the arrays' bytes, each as little-endian float64 or int64 (the generator's own dtypes)."""
    h = hashlib.sha256()
    for array in arrays:
        kind = "<i8" if np.issubdtype(np.asarray(array).dtype, np.integer) else "<f8"
        h.update(np.ascontiguousarray(np.asarray(array).astype(kind)).tobytes())
    return h.hexdigest()


def weld(positions32: np.ndarray):
    """(one float32 position per group, index of each input row into them): rows within 1e-6 of each
    other on a 1e-6 grid are one vertex (a generator's seam copies differ in the last bits, as
    sin(2π) is not 0), the first row of a group gives its value, groups in first-seen order."""
    keys = np.rint(positions32.astype(np.float64) * 1e6).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return positions32[first[order]], rank[inverse.ravel()]


def write_obj(path: Path, positions, faces, normals=None, uvs=None) -> dict:
    """An OBJ of one primitive with welded positions; returns what Blender should see per corner."""
    p32 = f32(positions)
    unique, vertex_of = weld(p32)
    faces = np.asarray(faces, dtype=np.int64)
    columns = [vertex_of[faces] + 1]
    expect = {"vertices": len(unique)}
    with open(path, "w", newline="\n") as handle:
        handle.write("# tangentbake bake-map test mesh: positions welded; every value is a float32\n")
        np.savetxt(handle, unique, fmt="v %.9g %.9g %.9g")
        if uvs is not None:
            u32 = f32(uvs)
            vt = np.stack([u32[:, 0], np.float32(1.0) - u32[:, 1]], axis=1)
            np.savetxt(handle, vt, fmt="vt %.9g %.9g")
            columns.append(faces + 1)
            expect["uv"] = vt[faces.ravel()]
        if normals is not None:
            n32 = f32(normals)
            np.savetxt(handle, n32, fmt="vn %.9g %.9g %.9g")
            columns.append(faces + 1)
            n64 = n32[faces.ravel()].astype(np.float64)
            expect["normal"] = n64 / np.linalg.norm(n64, axis=1, keepdims=True)
        corner = {1: "%d", 2: "%d/%d" if uvs is not None else "%d//%d", 3: "%d/%d/%d"}[len(columns)]
        table = np.stack(columns, axis=2).reshape(len(faces), -1)  # per face: corner 0's indices, corner 1's, ...
        np.savetxt(handle, table, fmt="f " + " ".join([corner] * 3))
    return expect


def read_glb(path: Path):
    """(positions, normals, uvs, tangents, faces) of the only primitive of a GLB, float64 / int64."""
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + length])
    blob = data[28 + length :]
    (primitive,) = [p for mesh in doc["meshes"] for p in mesh["primitives"]]
    kinds = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
    widths = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}

    def accessor(index):
        a = doc["accessors"][index]
        view = doc["bufferViews"][a["bufferView"]]
        dtype, width = np.dtype(kinds[a["componentType"]]), widths[a["type"]]
        stride = view.get("byteStride") or dtype.itemsize * width
        offset = view.get("byteOffset", 0) + a.get("byteOffset", 0)
        rows = np.lib.stride_tricks.as_strided(
            np.frombuffer(blob, np.uint8, offset=offset), shape=(a["count"], dtype.itemsize * width), strides=(stride, 1)
        )
        return np.ascontiguousarray(rows).view(dtype).reshape(a["count"], width)

    attributes = primitive["attributes"]
    faces = accessor(primitive["indices"]).reshape(-1, 3).astype(np.int64)
    return tuple(accessor(attributes[k]).astype(np.float64) for k in ("POSITION", "NORMAL", "TEXCOORD_0", "TANGENT")) + (faces,)


def make_meshes(work: Path) -> dict:
    """Write the LOW fixtures and the HIGH files Blender reads (HIGH into ``work``); returns the record."""
    sys.path.insert(0, str(REPO))
    import pymeshlab

    from tangentbake.bench import generate

    OUT.mkdir(parents=True, exist_ok=True)
    record = {}

    spec = SPHERE
    high, _ = generate.bumpy_sphere(**{k: v for k, v in spec["high"].items() if k != "generator"})
    low, _ = generate.uv_sphere(spec["low"]["n_lon"], spec["low"]["n_lat"])
    low_expect = write_obj(OUT / "sphere_low.obj", low.positions, low.faces, low.normals, low.uvs)
    high_obj = work / "sphere_high.obj"
    write_obj(high_obj, high.positions, high.faces, high.normals)
    record["sphere"] = {
        "high": dict(spec["high"], triangles=high.face_count, vertices=high.vertex_count,
                     sha256_arrays=digest(high.positions, high.normals, high.faces),
                     sha256_obj=hashlib.sha256(high_obj.read_bytes()).hexdigest()),
        "low": dict(spec["low"], file="sphere_low.obj", triangles=low.face_count, vertices=low.vertex_count,
                    sha256_arrays=digest(low.positions, low.normals, low.uvs, low.faces),
                    sha256_obj=hashlib.sha256((OUT / "sphere_low.obj").read_bytes()).hexdigest()),
    }  # fmt: skip
    np.savez(work / "sphere_expect.npz", **low_expect)

    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(BUNNY))
    ms.meshing_remove_unreferenced_vertices()
    ms.meshing_decimation_quadric_edge_collapse(**BUNNY_DECIMATION)
    raw = work / "bunny_low_raw.obj"
    ms.save_current_mesh(str(raw), save_vertex_normal=False, save_wedge_texcoord=False, save_vertex_color=False,
                         save_vertex_coord=False, save_face_color=False, save_wedge_normal=False)  # fmt: skip
    command = [sys.executable, "-m", "tangentbake", "bake", str(raw), "-o", str(OUT / "bunny_low.glb"),
               "--method", "mikktspace", "--crease", "180", "--overwrite", "-q"]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run(command, check=True, env=env)
    positions, normals, uvs, tangents, faces = read_glb(OUT / "bunny_low.glb")
    bunny_expect = write_obj(OUT / "bunny_low.obj", positions, faces, normals, uvs)
    np.savez(work / "bunny_expect.npz", **bunny_expect)
    record["bunny"] = {
        "high": {"file": "fixtures/StanfordBunny/stanford-bunny.obj", "triangles": 69_451,
                 "sha256_obj": hashlib.sha256(BUNNY.read_bytes()).hexdigest(),
                 "normals": "none in the file: Blender's own vertex normals, all faces smooth"},
        "low": {"decimation": dict(BUNNY_DECIMATION, filter="meshing_decimation_quadric_edge_collapse",
                                   pymeshlab=importlib.metadata.version("pymeshlab")),
                "made_by": "tangentbake bake LOW_RAW.obj -o bunny_low.glb --method mikktspace --crease 180",
                "file": "bunny_low.obj", "glb": "bunny_low.glb", "triangles": len(faces),
                "vertices": len(positions), "welded_vertices": bunny_expect["vertices"],
                "sha256_obj": hashlib.sha256((OUT / "bunny_low.obj").read_bytes()).hexdigest(),
                "sha256_glb": hashlib.sha256((OUT / "bunny_low.glb").read_bytes()).hexdigest()},
    }  # fmt: skip
    for name, entry in record.items():
        print(f"{name}: LOW {entry['low']['triangles']:,} triangles, HIGH {entry['high']['triangles']:,}", file=sys.stderr)
    return record


# ------------------------------------------------------------------------------------ maps


def read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as image:
        if image.mode != "RGB":
            raise SystemExit(f"make_bake_map_references: {path.name} is {image.mode}, expected 8-bit RGB")
        return np.asarray(image).copy()


def store_map(source: Path, target: Path) -> np.ndarray:
    """Re-encode Blender's PNG losslessly at the strongest compression and check the pixels."""
    from PIL import Image

    pixels = read_png(source)
    Image.fromarray(pixels, "RGB").save(target, optimize=True)
    if not np.array_equal(read_png(target), pixels):
        raise SystemExit(f"make_bake_map_references: re-encoding {target.name} changed its pixels")
    return pixels


def bake(record: dict, python: str, work: Path, cases) -> None:
    highs = {"sphere": work / "sphere_high.obj", "bunny": BUNNY}
    for name in cases:
        entry = record[name]
        extrusion = CAGE[name]
        out = work / f"{name}_blender.png"
        start = time.perf_counter()
        report = run_blender(python, OUT / entry["low"]["file"], highs[name], out, SIZE, extrusion, 2 * extrusion,
                             str(work / f"{name}_expect.npz"))  # fmt: skip
        wall = time.perf_counter() - start
        target = OUT / f"{name}_blender_{SIZE}.png"
        pixels = store_map(out, target)
        covered = np.any(pixels != 0, axis=2)
        entry["blender"] = {
            "map": target.name,
            "sha256_png": hashlib.sha256(target.read_bytes()).hexdigest(),
            "size": [SIZE, SIZE],
            "bpy": report["version"],
            "settings": {"engine": "CYCLES", "device": "CPU", "samples": 1, "type": "NORMAL", "normal_space": "TANGENT",
                         "swizzle": ["POS_X", "POS_Y", "POS_Z"], "use_selected_to_active": True, "use_cage": False,
                         "cage_extrusion": extrusion, "max_ray_distance": 2 * extrusion, "margin": 0, "use_clear": False,
                         "image": "8-bit RGB, Non-Color, filled with (0, 0, 0) before the bake"},
            "baked_texels": int(covered.sum()),
            "import_checks": {k: report[k] for k in ("uv_bits_equal", "corner_normal_max_deg", "vertices")},
            "seconds": round(wall, 1),
        }  # fmt: skip
        print(f"{name}: {covered.sum():,} texels baked ({covered.mean():.1%}), Blender {wall:.1f} s, "
              f"corner normals within {report['corner_normal_max_deg']:.2g} deg", file=sys.stderr)  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("step", choices=["meshes", "bake"])
    parser.add_argument("cases", nargs="*", default=["sphere", "bunny"])
    parser.add_argument("--blender-python", help="an interpreter with bpy (default: $TANGENTBAKE_BPY_PYTHON)")
    args = parser.parse_args(argv)
    python = blender_python(args.blender_python) if args.step == "bake" else None
    references = OUT / "references.json"
    previous = json.loads(references.read_text()) if references.exists() else {}
    work = Path(tempfile.mkdtemp(prefix="bakemap-"))
    try:
        record = make_meshes(work)
        for name in record:
            if "blender" in previous.get(name, {}) and name not in (args.cases if args.step == "bake" else []):
                record[name]["blender"] = previous[name]["blender"]
        if args.step == "bake":
            bake(record, python, work, args.cases)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    references.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {references.relative_to(REPO)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
