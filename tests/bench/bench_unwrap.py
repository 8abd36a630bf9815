"""Unwrap benchmark: `tangentbake bake` on meshes without UVs against Blender's Smart UV Project
and `gltf-transform unwrap`, whole process, with the atlas quality of every peer side by side.

Run on demand (pytest does not collect it), from the project root:

    python tests/bench/bench_unwrap.py --blender-python PATH/TO/venv-with-bpy/bin/python --json unwrap.json

Inputs (positions and faces only, no UVs, no normals), written once into a temporary folder so
that every peer reads the same file:

* ``bunny``: fixtures/StanfordBunny/stanford-bunny.obj as trimesh reads it (69,451 triangles);
* ``torus``: a ring torus from ``tangentbake.bench.generate.torus(250, 200)`` with its duplicated seam
  vertices welded, a closed genus-1 surface of exactly 100,000 triangles;
* ``torus-noisy``: the same torus with every vertex moved by seeded normal noise of 0.003 units
  (about a third of an edge; ``numpy.random.default_rng(1)``), a scan-like 100,000 triangles on
  which xatlas left charts overlapping themselves (tests/test_unwrap.py makes the same mesh);
* ``bunny4``: the bunny subdivided once with trimesh (every triangle into four at its edge
  midpoints: 277,804 triangles, the same surface);
* ``bunny16``: the bunny subdivided twice (1,111,216 triangles).

Each input is an OBJ (``v`` and ``f`` lines only) and, for gltf-transform, a GLB of the same
arrays written by trimesh (POSITION and indices only). The peers:

* ``tangentbake bake IN.obj -o OUT.glb --json`` (it unwraps because the mesh has no UVs; its
  JSON summary gives its own atlas numbers and stage timings);
* Blender (``--blender-python``, an interpreter with PyPI ``bpy``, which pins its own numpy and so
  lives in its own venv): a child that imports the OBJ with ``bpy.ops.wm.obj_import``, selects
  every face in edit mode, runs ``bpy.ops.uv.smart_project`` (angle limit 66°, Blender's
  default; margin method FRACTION with ``--blender-margin``, default 4/1024, the same 4 texels at
  1024 that tangentbake pads with) and writes the loop UVs, loop vertex indices and vertex
  positions to an .npz. The whole child is timed and the child reports the smart_project call
  alone;
* ``gltf-transform unwrap IN.glb OUT.glb`` (@gltf-transform/cli from tests/bench/node_modules,
  `npm ci` there; xatlas in WebAssembly, one mesh);
* optionally ``--baseline DIR``: another tangentbake source tree (e.g. an earlier commit
  unpacked with ``git archive``), run as ``python -m tangentbake`` with DIR first on
  PYTHONPATH, to measure a speed-up against it.

Options: ``--inputs``, ``--repeats`` (default 3), ``--warmup`` (default 0: the median of three
runs already leaves out a cold first one, and a warm-up of the slow peers would cost minutes),
``--timeout``, ``--blender-margin``, ``--raster N [N ...]``, ``--skip PEER``, ``--keep DIR``,
``--json PATH``.

Every run is a whole process in its own fresh measuring child (tests/bench/measure.py), so peak
RSS belongs to one run. Runs alternate between the peers; the median of ``--repeats`` is reported.
A run longer than ``--timeout`` seconds is stopped (coreutils ``timeout``); that peer is then not
run again on that input or on the larger ones, and its row says so.

Quality is computed here, the same way for every peer, from the per-corner UVs and positions it
wrote (the output's own triangles, so a peer that splits or reorders vertices is measured as it
is):

* utilization: the sum of the UV triangle areas (the unit square has area 1);
* area stretch: exp of the 3D-area-weighted mean of |log(UV-area share / 3D-area share)| over
  the triangles with both areas non-zero (1 is none); triangles with 3D area but no UV area are
  counted apart (``collapsed``, with their share of the 3D area);
* charts: connected components of UV triangles that share a UV vertex (a corner's position and
  UV, both bit for bit); a packer's own chart count can differ a little (a chart whose pieces
  touch only through split vertices counts more than once);
* UV range, and whether every UV is in [0, 1];
* overlapping texels: texel centres of a ``--raster``² grid claimed by more than one UV triangle
  under tangentbake/uvraster.py's edge rule (the rasterizer bake-map refuses overlaps with), those
  strictly inside more than one UV triangle, and how many of those lie inside triangles of two
  different charts (the rest are a chart folding over itself); the table shows them as
  ``claimed twice/strictly inside twice/in two charts``;
* determinism: whether every run of a peer on an input wrote the same UVs (a hash of the
  per-corner float32 UVs).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
BUNNY = REPO / "fixtures" / "StanfordBunny" / "stanford-bunny.obj"
INPUTS = ("bunny", "torus", "torus-noisy", "bunny4", "bunny16")

from measure import MEASURE_CHILD as _MEASURE  # noqa: E402 (the bench folder is on sys.path when run as a script)

# Runs inside the bpy interpreter: argv = OBJ in, .npz out, island margin (fraction of UV space).
_BLENDER = r"""
import json, math, sys, time
start = time.perf_counter()
import numpy as np
import bpy
imported = time.perf_counter()
source, target, margin = sys.argv[1], sys.argv[2], float(sys.argv[3])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.obj_import(filepath=source)
obj = [o for o in bpy.context.scene.objects if o.type == "MESH"][0]
bpy.context.view_layer.objects.active = obj
obj.select_set(True)
read = time.perf_counter()
bpy.ops.object.mode_set(mode="EDIT")
bpy.ops.mesh.select_all(action="SELECT")
edit = time.perf_counter()
bpy.ops.uv.smart_project(angle_limit=math.radians(66.0), margin_method="FRACTION", island_margin=margin)
projected = time.perf_counter()
bpy.ops.object.mode_set(mode="OBJECT")
mesh = obj.data
loops = len(mesh.loops)
uv = np.zeros(2 * loops, dtype=np.float32)
mesh.uv_layers.active.data.foreach_get("uv", uv)
vertex = np.zeros(loops, dtype=np.int32)
mesh.loops.foreach_get("vertex_index", vertex)
co = np.zeros(3 * len(mesh.vertices), dtype=np.float32)
mesh.vertices.foreach_get("co", co)
sizes = np.zeros(len(mesh.polygons), dtype=np.int32)
mesh.polygons.foreach_get("loop_total", sizes)
np.savez(target, uv=uv.reshape(-1, 2), vertex=vertex, co=co.reshape(-1, 3), sizes=sizes)
done = time.perf_counter()
print(json.dumps({"import_bpy_s": imported - start, "read_s": read - imported, "edit_mode_s": edit - read,
                  "smart_project_s": projected - edit, "fetch_write_s": done - projected,
                  "version": bpy.app.version_string}))
"""


# ---------------------------------------------------------------------------------------- inputs


def _weld(positions: np.ndarray, faces: np.ndarray, digits: int = 9):
    """Merge vertices whose positions agree to ``digits`` decimals (a generator's seam copies)."""
    _, first, inverse = np.unique(np.round(positions, digits), axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # keep the vertices in their first-seen order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return positions[first[order]], rank[inverse.ravel()][faces]


def make_mesh(name: str):
    """(positions float64 (n, 3), faces int64 (m, 3), how it was made) of one named input."""
    import trimesh

    if name in ("torus", "torus-noisy"):
        from tangentbake.bench.generate import torus

        primitive, _ = torus(250, 200)
        positions, faces = _weld(np.asarray(primitive.positions, dtype=np.float64), np.asarray(primitive.faces, dtype=np.int64))
        if name == "torus-noisy":
            positions = positions + 0.003 * np.random.default_rng(1).standard_normal(positions.shape)
            return positions, faces, "tangentbake.bench.generate.torus(250, 200), seam welded, noise 0.003 (default_rng(1))"
        return positions, faces, "tangentbake.bench.generate.torus(250, 200), seam vertices welded"
    bunny = trimesh.load(BUNNY, process=False, force="mesh")
    mesh = trimesh.Trimesh(
        np.asarray(bunny.vertices, dtype=np.float64), np.asarray(bunny.faces, dtype=np.int64), process=False, validate=False
    )
    how = "fixtures/StanfordBunny/stanford-bunny.obj"
    for _ in range({"bunny": 0, "bunny4": 1, "bunny16": 2}[name]):
        mesh = mesh.subdivide()
        how += ", trimesh subdivide()"
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), how


def write_obj(path: Path, positions: np.ndarray, faces: np.ndarray) -> None:
    with open(path, "w") as handle:
        handle.write("# positions and faces only\n")
        np.savetxt(handle, positions, fmt="v %.9g %.9g %.9g")
        np.savetxt(handle, faces + 1, fmt="f %d %d %d")


def write_glb(path: Path, positions: np.ndarray, faces: np.ndarray) -> None:
    """The same arrays as a GLB written by trimesh: POSITION and indices, no NORMAL, no UVs."""
    import trimesh

    mesh = trimesh.Trimesh(positions, faces, process=False, validate=False)
    path.write_bytes(mesh.export(file_type="glb", include_normals=False))
    attributes = _glb(path)[0]["meshes"][0]["primitives"][0]["attributes"]
    if set(attributes) != {"POSITION"}:
        raise SystemExit(f"bench: the input GLB has attributes {sorted(attributes)}, expected POSITION only")


def make_inputs(work: Path, names) -> dict:
    inputs = {}
    for name in names:
        start = time.perf_counter()
        positions, faces, how = make_mesh(name)
        obj, glb = work / f"{name}.obj", work / f"{name}.glb"
        write_obj(obj, positions, faces)
        write_glb(glb, positions, faces)
        inputs[name] = {
            "obj": obj,
            "glb": glb,
            "triangles": len(faces),
            "vertices": len(positions),
            "made": how,
            "obj_bytes": obj.stat().st_size,
        }
        print(
            f"input {name}: {len(faces):,} triangles, {len(positions):,} vertices ({how}; "
            f"{time.perf_counter() - start:.1f} s to write)",
            file=sys.stderr,
        )
    return inputs


# ------------------------------------------------------------------------------- reading outputs

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def _glb(path: Path):
    data = path.read_bytes()
    magic, _, _ = struct.unpack_from("<4sII", data, 0)
    length, kind = struct.unpack_from("<II", data, 12)
    if magic != b"glTF" or kind != 0x4E4F534A:
        raise SystemExit(f"bench: {path.name} is not a GLB")
    doc = json.loads(data[20 : 20 + length])
    binary = b""
    if len(data) > 20 + length:
        binary_length, _ = struct.unpack_from("<II", data, 20 + length)
        binary = data[28 + length : 28 + length + binary_length]
    return doc, binary


def _accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """One accessor as float64 (normalized integers scaled) or int64, shape (count, width)."""
    accessor = doc["accessors"][index]
    view = doc["bufferViews"][accessor["bufferView"]]
    dtype = np.dtype(_COMPONENTS[accessor["componentType"]])
    width, count = _WIDTH[accessor["type"]], accessor["count"]
    offset = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    stride = view.get("byteStride") or width * dtype.itemsize
    raw = np.frombuffer(binary, dtype=np.uint8, count=(count - 1) * stride + width * dtype.itemsize, offset=offset)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, width * dtype.itemsize), strides=(stride, 1))
    values = np.ascontiguousarray(rows).view(dtype).reshape(count, width)
    if dtype == np.float32:
        return values
    if accessor.get("normalized"):
        return (values.astype(np.float64) / np.iinfo(dtype).max).astype(np.float32)
    return values.astype(np.int64)


def corners_from_glb(path: Path):
    """Per-corner float32 positions (m, 3, 3) and UVs (m, 3, 2) of every triangle in the GLB."""
    doc, binary = _glb(path)
    positions, uvs = [], []
    for mesh in doc.get("meshes", []):
        for primitive in mesh["primitives"]:
            attributes = primitive["attributes"]
            if "TEXCOORD_0" not in attributes:
                raise SystemExit(f"bench: {path.name} has a primitive without TEXCOORD_0")
            p = _accessor(doc, binary, attributes["POSITION"])
            t = _accessor(doc, binary, attributes["TEXCOORD_0"])
            index = _accessor(doc, binary, primitive["indices"]).ravel() if "indices" in primitive else np.arange(len(p))
            positions.append(p[index].reshape(-1, 3, 3))
            uvs.append(t[index].reshape(-1, 3, 2))
    return np.concatenate(positions), np.concatenate(uvs)


def corners_from_npz(path: Path):
    """The same from Blender's loops (polygons fanned into triangles if any are not triangles)."""
    data = np.load(path)
    uv, vertex, co, sizes = data["uv"], data["vertex"], data["co"], data["sizes"]
    if (sizes == 3).all():
        loops = np.arange(len(vertex)).reshape(-1, 3)
    else:
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        loops = np.concatenate(
            [
                np.stack([np.full(k - 2, s), s + np.arange(1, k - 1), s + np.arange(2, k)], axis=1)
                for s, k in zip(starts, sizes)
                if k >= 3
            ]
        )
    return co[vertex[loops]], uv[loops]


def read_corners(path: Path):
    if not path.exists():
        raise SystemExit(f"bench: {path.name} was not written")
    return corners_from_npz(path) if path.suffix == ".npz" else corners_from_glb(path)


def uv_hash(uvs: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(uvs, dtype=np.float32).tobytes()).hexdigest()[:16]


# --------------------------------------------------------------------------------------- quality


def charts(positions: np.ndarray, uvs: np.ndarray):
    """(count, (m,) chart of each triangle): connected components of triangles joined where they
    share a UV vertex (position and UV equal bit for bit; -0.0 taken as 0.0)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(positions)
    key = np.concatenate(
        [
            (positions.reshape(-1, 3).astype(np.float32) + np.float32(0)).view(np.uint32),
            (uvs.reshape(-1, 2).astype(np.float32) + np.float32(0)).view(np.uint32),
        ],
        axis=1,
    )
    key = np.ascontiguousarray(key).view(np.dtype((np.void, key.shape[1] * 4))).ravel()
    _, inverse = np.unique(key, return_inverse=True)
    corner = inverse.reshape(m, 3)
    count = int(corner.max()) + 1
    rows = np.concatenate([corner[:, 0], corner[:, 1]])
    cols = np.concatenate([corner[:, 1], corner[:, 2]])
    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(count, count))
    count, labels = connected_components(graph, directed=False)
    return int(count), labels[corner[:, 0]]


def covered_twice(uvs: np.ndarray, size: int, chart: np.ndarray, chunk_texels: int = 1 << 21) -> dict:
    """Texel centres of a size² grid strictly inside more than one UV triangle, those of them
    inside triangles of two different charts, and the texel centres inside at least one triangle;
    triangles are taken in chunks so the candidate lists stay bounded."""
    hits = np.zeros(size * size, dtype=np.int64)
    pairs = []  # texel * charts + chart of every (texel centre, triangle) hit
    t_all = uvs.astype(np.float64) * size
    lo_all = np.floor(t_all.min(axis=1) - 0.5).astype(np.int64).clip(0, size - 1)
    hi_all = np.ceil(t_all.max(axis=1) - 0.5).astype(np.int64).clip(0, size - 1)
    boxes = (hi_all[:, 0] - lo_all[:, 0] + 1) * (hi_all[:, 1] - lo_all[:, 1] + 1)
    edges = np.searchsorted(np.cumsum(boxes), np.arange(chunk_texels, int(boxes.sum()) + chunk_texels, chunk_texels))
    start = 0
    for stop in np.unique(np.concatenate([edges + 1, [len(uvs)]]).clip(1, len(uvs))):
        if stop <= start:
            continue
        t, lo, hi = t_all[start:stop], lo_all[start:stop], hi_all[start:stop]
        w, h = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
        count = w * h
        tri = np.repeat(np.arange(len(t)), count)
        offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        x = lo[tri, 0] + offset % w[tri]
        y = lo[tri, 1] + offset // w[tri]
        px, py = x + 0.5, y + 0.5
        a, b, c = t[tri, 0], t[tri, 1], t[tri, 2]

        def edge(p, q):
            return (q[:, 0] - p[:, 0]) * (py - p[:, 1]) - (q[:, 1] - p[:, 1]) * (px - p[:, 0])

        e0, e1, e2 = edge(a, b), edge(b, c), edge(c, a)
        inside = ((e0 > 0) & (e1 > 0) & (e2 > 0)) | ((e0 < 0) & (e1 < 0) & (e2 < 0))
        texel = (y * size + x)[inside]
        hits += np.bincount(texel, minlength=size * size)
        pairs.append(texel * (int(chart.max()) + 1) + chart[start:stop][tri[inside]])
        start = stop
    distinct = np.unique(np.concatenate(pairs)) // (int(chart.max()) + 1) if pairs else np.zeros(0, dtype=np.int64)
    from tangentbake import uvraster

    claimed = np.zeros(size * size, dtype=np.int64)
    for texels, _ in uvraster.claims(uvs, size, size):
        claimed += np.bincount(texels, minlength=size * size)
    return {
        # uvraster's edge rule (the rasterizer of bake-map and validate): texel centres claimed by
        # more than one triangle, 0 on an atlas whose triangles only meet edge to edge.
        "texels_claimed_twice": int(np.count_nonzero(claimed > 1)),
        "texels_covered_twice": int(np.count_nonzero(hits > 1)),
        "texels_in_two_charts": int(np.count_nonzero(np.bincount(distinct, minlength=size * size) > 1)),
        "texels_covered": int(np.count_nonzero(hits)),
    }


def quality(positions: np.ndarray, uvs: np.ndarray, rasters) -> dict:
    p = positions.astype(np.float64)
    t = uvs.astype(np.float64)
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    world = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    texture = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    usable = (world > 0) & (texture > 0)
    if not usable.any():
        raise SystemExit("bench: an output has no triangle with both a 3D and a UV area")
    world_share = world[usable] / world[usable].sum()
    texture_share = texture[usable] / texture[usable].sum()
    stretch = float(np.exp(np.sum(world_share * np.abs(np.log(texture_share / world_share)))))
    count, chart = charts(positions, uvs)
    result = {
        "triangles": len(p),
        "utilization": float(texture.sum()),
        "stretch": stretch,
        "collapsed_triangles": int(np.count_nonzero((world > 0) & (texture == 0))),
        "collapsed_area_share": float(world[(world > 0) & (texture == 0)].sum() / world.sum()),
        "charts": count,
        "uv_min": float(t.min()),
        "uv_max": float(t.max()),
        "uv_in_unit_square": bool(t.min() >= 0.0 and t.max() <= 1.0),
        "overlap": {},
    }
    for size in rasters:
        result["overlap"][str(size)] = covered_twice(t, size, chart)
    return result


# ------------------------------------------------------------------------------------ measuring


def measure(command, log_dir: Path, label: str, env: dict, timeout: float | None, cwd: Path | None = None) -> dict:
    if timeout and shutil.which("timeout"):
        command = ["timeout", "--kill-after=10", f"{timeout:g}", *command]
    out, err = log_dir / f"{label}.stdout", log_dir / f"{label}.stderr"
    result = subprocess.run(
        [sys.executable, "-c", _MEASURE, str(out), str(err), *command],
        capture_output=True,
        text=True,
        env=env,
        check=True,
        cwd=cwd,
    )
    sample = json.loads(result.stdout)
    sample["stdout"] = out.read_text(errors="replace")
    sample["stderr_tail"] = err.read_text(errors="replace").strip().splitlines()[-5:]
    sample["timed_out"] = sample["code"] in (124, 137) and bool(timeout)
    return sample


def _version(command) -> str:
    try:
        lines = subprocess.run(command, capture_output=True, text=True, timeout=120).stdout.strip().splitlines()
        return lines[-1] if lines else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def code_state() -> dict:
    """The commit measured, and whether the tangentbake package had local edits."""
    commit = _version(["git", "-C", str(REPO), "rev-parse", "HEAD"])
    try:
        status = subprocess.run(
            ["git", "-C", str(REPO), "status", "--porcelain", "--", "tangentbake"], capture_output=True, text=True, timeout=60
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        status = "unknown"
    return {"commit": commit, "tangentbake_modified": status != ""}


def machine(gltf_transform: Path | None) -> dict:
    from tangentbake.bench.machine import facts

    report = dict(facts())
    try:
        kib = next(line.split()[1] for line in Path("/proc/meminfo").read_text().splitlines() if line.startswith("MemTotal"))
        report["ram_gib"] = round(int(kib) / 2**20, 1)
    except (OSError, StopIteration):
        pass
    try:
        from importlib.metadata import version

        report["xatlas"] = version("xatlas")
        report["trimesh"] = version("trimesh")
    except Exception:  # noqa: BLE001 (facts only)
        pass
    report["node"] = _version(["node", "--version"])
    if gltf_transform is not None:
        report["gltf_transform"] = _version([str(gltf_transform), "--version"])
    return report


def _load() -> float:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return float("nan")


# ------------------------------------------------------------------------------------------ main


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--inputs", nargs="+", choices=INPUTS, default=list(INPUTS), help="meshes to measure, smallest first (default: all)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per peer and input; the median is reported")
    parser.add_argument("--warmup", type=int, default=0, help="untimed runs per peer and input first")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds after which a run is stopped")
    parser.add_argument("--blender-python", help="an interpreter with bpy (PyPI `bpy`); Blender is skipped without it")
    parser.add_argument(
        "--blender-margin",
        type=float,
        default=4 / 1024,
        help="smart_project island_margin, margin method FRACTION (default 4/1024)",
    )
    parser.add_argument("--baseline", type=Path, help="another tangentbake source tree to time as a peer")
    parser.add_argument("--skip", action="append", default=[], choices=["tangentbake", "blender", "gltf-transform"])
    parser.add_argument("--raster", type=int, nargs="+", default=[1024], help="overlap grid sizes (default 1024)")
    parser.add_argument("--keep", type=Path, help="keep the inputs and the last outputs in this folder")
    parser.add_argument("--json", type=Path, help="write the numbers here as JSON")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0:
        parser.error("--repeats must be >= 1 and --warmup >= 0")
    sys.path.insert(0, str(REPO))
    order = [name for name in INPUTS if name in args.inputs]

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    script = Path(sys.executable).parent / "tangentbake"
    tangentbake = [str(script)] if script.exists() else [sys.executable, "-m", "tangentbake"]
    work = Path(tempfile.mkdtemp(prefix="tangentbake-bench-unwrap-"))
    # name -> (command builder from (obj, glb, out), output suffix, environment, working directory)
    peers = {}
    skipped = {}
    if "tangentbake" not in args.skip:
        peers["tangentbake"] = (
            lambda obj, glb, out: tangentbake + ["bake", str(obj), "-o", str(out), "--json", "--method", "exact"],
            ".glb",
            env,
            None,
        )
    if args.baseline:
        baseline_env = dict(os.environ)
        baseline_env["PYTHONPATH"] = os.pathsep.join(
            [str(args.baseline.resolve()), *filter(None, [os.environ.get("PYTHONPATH")])]
        )
        peers["tangentbake baseline"] = (
            lambda obj, glb, out: [
                sys.executable,
                "-m",
                "tangentbake",
                "bake",
                str(obj),
                "-o",
                str(out),
                "--json",
                "--method",
                "exact",
            ],
            ".glb",
            baseline_env,
            args.baseline.resolve(),
        )  # cwd: `-m` puts it first on sys.path
    if "blender" not in args.skip:
        if args.blender_python:
            blender_script = work / "blender_unwrap.py"
            blender_script.write_text(_BLENDER)
            peers["blender"] = (
                lambda obj, glb, out: [args.blender_python, str(blender_script), str(obj), str(out), repr(args.blender_margin)],
                ".npz",
                env,
                None,
            )
        else:
            skipped["blender"] = "no --blender-python given"
    gltf_transform = HERE / "node_modules" / ".bin" / "gltf-transform"
    if "gltf-transform" not in args.skip:
        if not gltf_transform.exists():
            skipped["gltf-transform"] = "not installed: run `npm ci` in tests/bench"
        else:
            probe = subprocess.run([str(gltf_transform), "unwrap", "--help"], capture_output=True, text=True)
            if probe.returncode != 0:
                skipped["gltf-transform"] = (
                    "`gltf-transform unwrap` does not run here: " + (probe.stderr.strip().splitlines() or ["?"])[-1]
                )
            else:
                peers["gltf-transform"] = (
                    lambda obj, glb, out: [str(gltf_transform), "unwrap", str(glb), str(out)],
                    ".glb",
                    env,
                    None,
                )
    for name, reason in skipped.items():
        print(f"bench: {name} left out: {reason}", file=sys.stderr)

    report = {
        "benchmark": "unwrap",
        "machine": machine(gltf_transform if gltf_transform.exists() else None),
        "code": code_state(),
        "repeats": args.repeats,
        "warmup": args.warmup,
        "timeout_s": args.timeout,
        "blender_margin": args.blender_margin,
        "raster": args.raster,
        "skipped": skipped,
        "commands": {
            name: " ".join(Path(part).name for part in build(Path("IN.obj"), Path("IN.glb"), Path("OUT" + suffix)))
            for name, (build, suffix, _, _) in peers.items()
        },
        "inputs": {},
        "load_average": {"start": _load()},
    }
    dropped = {}  # peer -> reason it is not run on this input and larger ones
    try:
        inputs = make_inputs(work, order)
        for name in order:
            spec = inputs[name]
            m = spec["triangles"]
            row = {"triangles": m, "vertices": spec["vertices"], "made": spec["made"], "load_start": _load(), "peers": {}}
            active = [peer for peer in peers if peer not in dropped]
            for peer in peers:
                if peer in dropped:
                    row["peers"][peer] = {"not_run": dropped[peer]}
            samples = {peer: [] for peer in active}
            hashes = {peer: [] for peer in active}
            print(f"\n{name}: {m:,} triangles (load average {row['load_start']})", file=sys.stderr)
            for round_index in range(args.warmup + args.repeats):
                timed = round_index >= args.warmup
                for peer in list(active):
                    build, suffix, peer_env, cwd = peers[peer]
                    label = f"{name}-{peer.replace(' ', '-')}"
                    out = work / f"out-{label}{suffix}"
                    out.unlink(missing_ok=True)
                    sample = measure(build(spec["obj"], spec["glb"], out), work, label, peer_env, args.timeout, cwd)
                    if sample["code"] != 0:
                        what = (
                            f"timed out (> {args.timeout:g} s)"
                            if sample["timed_out"]
                            else f"exited {sample['code']}: " + " | ".join(sample["stderr_tail"])
                        )
                        print(f"  {peer:22s} {what}", file=sys.stderr)
                        row["peers"][peer] = {"failed": what, "wall_s_at_stop": sample["wall_s"]}
                        dropped[peer] = f"{what} on {name}"
                        active.remove(peer)
                        continue
                    positions, uvs = read_corners(out)
                    hashes[peer].append(uv_hash(uvs))
                    if peer not in row["peers"]:
                        start = time.perf_counter()
                        row["peers"][peer] = {"quality": quality(positions, uvs, args.raster)}
                        row["peers"][peer]["quality"]["seconds_to_measure"] = round(time.perf_counter() - start, 2)
                    if args.keep:
                        args.keep.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(out, args.keep / out.name)
                    print(
                        f"  {'run' if timed else 'warm-up':7s} {peer:22s} {sample['wall_s']:8.2f} s "
                        f"{sample['max_rss_bytes'] / 2**20:7.0f} MiB  (load {_load()})",
                        file=sys.stderr,
                    )
                    if timed:
                        samples[peer].append(sample)
            for peer in active:
                runs = samples[peer]
                walls = [r["wall_s"] for r in runs]
                entry = row["peers"][peer]
                entry.update(
                    median_s=statistics.median(walls),
                    min_s=min(walls),
                    max_s=max(walls),
                    runs_s=walls,
                    median_user_s=statistics.median(r["user_s"] for r in runs),
                    median_sys_s=statistics.median(r["sys_s"] for r in runs),
                    peak_rss_mib=max(r["max_rss_bytes"] for r in runs) / 2**20,
                    deterministic=len(set(hashes[peer])) == 1,
                    uv_hashes=sorted(set(hashes[peer])),
                )
                entry["quality"]["triangles_match_input"] = entry["quality"]["triangles"] == m
                if peer.startswith("tangentbake"):
                    summaries = [json.loads(r["stdout"]) for r in runs]
                    entry["own_atlas"] = summaries[0]["primitives"][0].get("atlas")
                    entry["stage_s"] = {k: statistics.median(s["timings"][k] for s in summaries) for k in summaries[0]["timings"]}
                if peer == "blender":
                    inner = [json.loads(r["stdout"].strip().splitlines()[-1]) for r in runs]
                    entry["inner_s"] = {k: statistics.median(i[k] for i in inner) for k in inner[0] if k != "version"}
                    report["machine"]["bpy"] = inner[0]["version"]
            row["load_end"] = _load()
            ours = row["peers"].get("tangentbake", {})
            if "median_s" in ours:
                ratios = {}
                for peer, entry in row["peers"].items():
                    if peer != "tangentbake" and "median_s" in entry:
                        ratios[f"tangentbake_over_{peer.replace(' ', '_')}"] = ours["median_s"] / entry["median_s"]
                    elif peer != "tangentbake" and "wall_s_at_stop" in entry:
                        ratios[f"tangentbake_over_{peer.replace(' ', '_')}"] = (
                            f"< {ours['median_s'] / entry['wall_s_at_stop']:.3g}"
                        )
                row["ratios"] = ratios
            report["inputs"][name] = row
    finally:
        report["load_average"]["end"] = _load()
        report["code_after"] = code_state()
        if report["code_after"] != report["code"]:
            print(
                f"bench: WARNING the tangentbake code changed during the run ({report['code']} -> "
                f"{report['code_after']}); rerun for clean numbers",
                file=sys.stderr,
            )
        if args.keep:
            args.keep.mkdir(parents=True, exist_ok=True)
            for path in list(work.glob("*.obj")) + list(work.glob("*.glb")):
                if not path.name.startswith("out-"):
                    shutil.copy2(path, args.keep / path.name)
        shutil.rmtree(work, ignore_errors=True)

    print_report(report)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


def _valid(q: dict) -> bool:
    """An atlas is an unwrap only if (nearly) all of the surface has UV area: more than 1 % of
    the 3D area on zero-area UV triangles is a failed unwrap, whatever its other numbers."""
    return q["collapsed_area_share"] <= 0.01


def _overlap(counts: dict) -> str:
    """'texels claimed twice (uvraster) / covered twice strictly inside / of them in two charts'."""
    return f"{counts['texels_claimed_twice']}/{counts['texels_covered_twice']}/{counts['texels_in_two_charts']}"


def print_report(report: dict) -> None:
    m = report["machine"]
    print(
        f"\nMachine: {m.get('nproc')} cores, {m.get('cpu')}, {m.get('ram_gib', '?')} GiB, {m.get('os')}, "
        f"Python {m.get('python')}, numpy {m.get('numpy')}, xatlas {m.get('xatlas', '?')}, node {m.get('node')}, "
        f"gltf-transform {m.get('gltf_transform', '-')}, bpy {m.get('bpy', '-')}"
    )
    code = report["code"]
    print(
        f"Code: {code['commit'][:10]}{' (tangentbake/ modified)' if code['tangentbake_modified'] else ''}; "
        f"median of {report['repeats']}, timeout {report['timeout_s']:g} s, overlap grid {report['raster']}; "
        f"load average {report['load_average']['start']} -> {report['load_average']['end']}"
    )
    for name, why in report["skipped"].items():
        print(f"left out: {name} ({why})")
    size = str(report["raster"][0])
    for name, row in report["inputs"].items():
        print(f"\n{name}: {row['triangles']:,} triangles ({row['made']}), load {row['load_start']} -> {row['load_end']}")
        print(
            f"  {'peer':22s} {'median s':>9s} {'min-max s':>13s} {'user s':>7s} {'peak MiB':>8s} "
            f"{'charts':>7s} {'util':>6s} {'stretch':>7s} {'collapsed':>9s} {'in [0,1]':>8s} "
            f"{'overlap@' + size:>13s} {'determ.':>7s}"
        )
        for peer, entry in row["peers"].items():
            if "median_s" not in entry:
                print(f"  {peer:22s} {entry.get('failed') or 'not run: ' + entry.get('not_run', '?')}")
                continue
            q = entry["quality"]
            print(
                f"  {peer:22s} {entry['median_s']:9.2f} {entry['min_s']:6.2f}-{entry['max_s']:<6.2f} "
                f"{entry['median_user_s']:7.2f} {entry['peak_rss_mib']:8.0f} {q['charts']:7d} {q['utilization']:6.3f} "
                f"{q['stretch']:7.3f} {q['collapsed_triangles']:9d} {'yes' if q['uv_in_unit_square'] else 'NO':>8s} "
                f"{_overlap(q['overlap'][size]):>13s} {'yes' if entry['deterministic'] else 'NO':>7s}"
            )
            if "inner_s" in entry:
                inner = entry["inner_s"]
                print(
                    f"  {'':22s} (inside: import bpy {inner['import_bpy_s']:.2f} s, OBJ import {inner['read_s']:.2f} s, "
                    f"edit mode {inner['edit_mode_s']:.2f} s, smart_project {inner['smart_project_s']:.2f} s, "
                    f"write {inner['fetch_write_s']:.2f} s)"
                )
            if "stage_s" in entry:
                stages = ", ".join(f"{k} {v:.2f} s" for k, v in entry["stage_s"].items())
                print(f"  {'':22s} (inside: {stages}; own report {entry.get('own_atlas')})")
            if not _valid(q):
                print(
                    f"  {'':22s} INVALID: {q['collapsed_area_share']:.1%} of the 3D area has no UV area "
                    f"({q['collapsed_triangles']:,} triangles); its time is not that of an unwrap"
                )
            if not q["triangles_match_input"]:
                print(f"  {'':22s} NOTE: {q['triangles']:,} triangles out, {row['triangles']:,} in")
        for key, value in row.get("ratios", {}).items():
            peer = key.split("_over_", 1)[1].replace("_", " ")
            quality_of = row["peers"][peer].get("quality")
            invalid = "" if quality_of is None or _valid(quality_of) else f"; {peer}'s output is INVALID"
            if isinstance(value, str):
                print(f"  time tangentbake / {peer}: {value}x ({peer} stopped)")
            else:
                print(f"  time tangentbake / {peer}: {value:.2f}x ({peer} / tangentbake: {1 / value:.2f}x{invalid})")
        blender = row["peers"].get("blender", {})
        if "stage_s" in row["peers"].get("tangentbake", {}) and "inner_s" in blender:
            print(
                f"  in process: tangentbake prepare (normals + unwrap) {row['peers']['tangentbake']['stage_s']['prepare']:.2f} s, "
                f"Blender smart_project {blender['inner_s']['smart_project_s']:.2f} s"
            )
        ours = row["peers"].get("tangentbake", {})
        if "median_s" in ours:
            q = ours["quality"]
            apart = all(o["texels_in_two_charts"] == 0 for o in q["overlap"].values())
            twice = ", ".join(f"{o['texels_covered_twice']} at {k}²" for k, o in q["overlap"].items())
            verdicts = [
                f"valid (<= 1 % of the area collapsed): {'met' if _valid(q) else 'NOT met'}",
                f"utilization >= 0.45: {'met' if q['utilization'] >= 0.45 else 'NOT met'}",
                f"stretch <= 1.15: {'met' if q['stretch'] <= 1.15 else 'NOT met'}",
                f"no overlapping charts: {'met' if apart else 'NOT met'} (texels covered twice: {twice})",
                f"UVs in [0, 1]: {'met' if q['uv_in_unit_square'] else 'NOT met'}",
                f"deterministic: {'met' if ours['deterministic'] else 'NOT met'}",
            ]
            ratio = row.get("ratios", {}).get("tangentbake_over_blender")
            if isinstance(ratio, float):
                verdicts.append(f"within 5x of Blender: {'met' if ratio <= 5 else 'NOT met'} ({ratio:.2f}x)")
            base = row["peers"].get("tangentbake baseline", {})
            if "median_s" in base:
                speedup = base["median_s"] / ours["median_s"]
                verdicts.append(f">= 10x faster than the baseline: {'met' if speedup >= 10 else 'NOT met'} ({speedup:.1f}x)")
            elif "wall_s_at_stop" in base:
                speedup = base["wall_s_at_stop"] / ours["median_s"]
                verdicts.append(
                    f">= 10x faster than the baseline: {'met' if speedup >= 10 else 'at least'} "
                    f"(> {speedup:.1f}x, the baseline was stopped)"
                )
            if row["triangles"] >= 1_000_000:
                verdicts.append(f"<= 60 s: {'met' if ours['median_s'] <= 60 else 'NOT met'}")
            print(f"  {row['triangles'] / ours['median_s'] / 1e3:.1f}k triangles/s whole process; " + "; ".join(verdicts))
    rows = [(name, row) for name, row in report["inputs"].items() if "median_s" in row["peers"].get("tangentbake", {})]
    if len(rows) > 1:
        print(
            "\nScaling, tangentbake whole process: "
            + ", ".join(
                f"{name} {row['peers']['tangentbake']['median_s'] / row['triangles'] * 1e6:.1f} µs/triangle" for name, row in rows
            )
        )


if __name__ == "__main__":
    sys.exit(main())
