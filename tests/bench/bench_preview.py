"""Preview benchmark: whole-process `tangentbake preview` against Mesa llvmpipe (moderngl, EGL).

Run on demand (pytest does not collect it):

    python tests/bench/bench_preview.py --json preview.json

Needs Debian's libegl-mesa0 and libgl1-mesa-dri and PyPI moderngl in the interpreter.

Both peers get the same inputs: a UV-sphere GLB with NORMAL, TANGENT (baked, exact method) and
TEXCOORD_0, and an 8-bit normal map PNG (tangentbake.preview.probe_normal_map, tilted in x and y
everywhere so every tangent error shows). Each run is a whole process (interpreter start,
imports, GLB read, render, PNG write) because that is what a build script pays per preview. The
peer is a small moderngl program (PEER below) written for this benchmark: it parses the GLB with
numpy, renders the same scene on llvmpipe with the same formulas in GLSL (MikkTSpace pixel rule,
Blinn-Phong, sRGB curve) and reads the image back. It takes the camera and light matrices from
tangentbake.preview.scene, so the two renders frame the same view; the rasterization, depth
test, interpolation, texture filtering and shading are the GPU driver's own.

Reported: median wall time of --repeats alternating runs per peer, the ratio
tangentbake / llvmpipe (target: at most 3), and the fraction of pixels whose sRGB values agree
within 2 steps on every channel (target: at least 99%).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

PEER = r'''
import json, struct, sys
import numpy as np
import moderngl
import OpenImageIO as oiio
sys.path.insert(0, sys.argv[5])
from tangentbake.preview.scene import PreviewOptions, bounding_sphere, make_camera

glb, normal_png, out_png, size = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
data = open(glb, "rb").read()
json_length = struct.unpack_from("<I", data, 12)[0]
doc = json.loads(data[20:20 + json_length])
binary = data[20 + json_length + 8:]
types = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}
widths = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
def accessor(i):
    a = doc["accessors"][i]
    view = doc["bufferViews"][a["bufferView"]]
    start = view.get("byteOffset", 0) + a.get("byteOffset", 0)
    dtype = np.dtype(types[a["componentType"]])
    return np.frombuffer(binary, dtype, a["count"] * widths[a["type"]], start).reshape(a["count"], -1)
prim = doc["meshes"][0]["primitives"][0]
attr = prim["attributes"]
pos, nor, tan, uv = (accessor(attr[k]) for k in ("POSITION", "NORMAL", "TANGENT", "TEXCOORD_0"))
idx = accessor(prim["indices"]).astype(np.uint32)
options = PreviewOptions(size=(size, size))
centre, radius = bounding_sphere(pos.astype(np.float64))
camera = make_camera(centre, radius, options)
light = np.asarray(options.light, float) / np.linalg.norm(options.light)

ctx = moderngl.create_standalone_context(backend="egl")
program = ctx.program(vertex_shader="""
#version 330
uniform mat4 vp;
in vec3 p; in vec3 n; in vec4 t; in vec2 uv;
out vec3 wp; out vec3 wn; out vec4 wt; out vec2 tc;
void main() { wp = p; wn = n; wt = t; tc = uv; gl_Position = vp * vec4(p, 1.0); }
""", fragment_shader="""
#version 330
uniform sampler2D normal_map; uniform vec3 eye; uniform vec3 light;
in vec3 wp; in vec3 wn; in vec4 wt; in vec2 tc;
out vec4 color;
float srgb(float c) { return c <= 0.0031308 ? 12.92 * c : 1.055 * pow(c, 1.0 / 2.4) - 0.055; }
void main() {
    vec3 t = 2.0 * texture(normal_map, tc).rgb - 1.0;
    vec3 b = wt.w * cross(wn, wt.xyz);
    vec3 n = normalize(t.x * wt.xyz + t.y * b + t.z * wn);
    vec3 v = normalize(eye - wp); vec3 h = normalize(light + v);
    float nl = dot(n, light);
    float spec = nl > 0.0 ? pow(max(dot(n, h), 0.0), 32.0) : 0.0;
    vec3 c = clamp(vec3(0.1 + 0.6 * max(nl, 0.0) + 0.3 * spec), 0.0, 1.0);
    color = vec4(srgb(c.r), srgb(c.g), srgb(c.b), 1.0);
}
""")
program["vp"].write(camera.view_projection.T.astype("f4").tobytes())
program["eye"].value = tuple(camera.eye)
program["light"].value = tuple(light)
image = oiio.ImageInput.open(normal_png)
pixels = image.read_image(0, 0, 0, 3, "uint8"); image.close()
texture = ctx.texture((pixels.shape[1], pixels.shape[0]), 3, np.ascontiguousarray(pixels).tobytes())
texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
texture.repeat_x = texture.repeat_y = True
texture.use(0)
program["normal_map"].value = 0
vbo = ctx.buffer(np.concatenate([pos, nor, tan, uv], axis=1).astype("f4").tobytes())
ibo = ctx.buffer(idx.tobytes())
vao = ctx.vertex_array(program, [(vbo, "3f 3f 4f 2f", "p", "n", "t", "uv")], ibo)
fbo = ctx.framebuffer(ctx.renderbuffer((size, size)), ctx.depth_renderbuffer((size, size)))
fbo.use(); ctx.enable(moderngl.DEPTH_TEST); ctx.depth_func = "<"
fbo.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
vao.render(moderngl.TRIANGLES)
rgb = np.frombuffer(fbo.read(components=3), np.uint8).reshape(size, size, 3)[::-1]
out = oiio.ImageOutput.create(out_png)
out.open(out_png, oiio.ImageSpec(size, size, 3, "uint8")); out.write_image(np.ascontiguousarray(rgb)); out.close()
'''


def write_inputs(folder: Path, triangles: int) -> tuple[Path, Path]:
    sys.path.insert(0, str(REPO))
    import numpy as np
    import OpenImageIO as oiio

    from tangentbake.bench.generate import sphere_mesh
    from tangentbake.gltf.writer import write_asset
    from tangentbake.mesh import Asset
    from tangentbake.preview import probe_normal_map
    from tangentbake.tangents import bake_tangents

    primitive, _ = sphere_mesh(triangles, radius=1.5)
    baked = bake_tangents(primitive)
    glb = folder / f"sphere-{triangles}.glb"
    write_asset(Asset(path="sphere", primitives=[baked]), [baked], glb, [{"tangents": True, "normals": True, "uvs": True}])
    texels = np.round(255 * probe_normal_map(512)).astype(np.uint8)
    png = folder / "probe-normal.png"
    out = oiio.ImageOutput.create(str(png))
    out.open(str(png), oiio.ImageSpec(512, 512, 3, "uint8"))
    out.write_image(texels)
    out.close()
    return glb, png


def process_environment(folder: Path) -> dict:
    """Both peers run as an installed package does: from compiled bytecode. The warm-up run
    writes it under the bench folder (never into the repository); without this, an
    environment that sets PYTHONDONTWRITEBYTECODE recompiles every tangentbake module in
    every timed process (about 0.07 s of CPU per preview on the benchmark machine)."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONPYCACHEPREFIX": str(folder / "pycache")}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def timed(command: list[str], env: dict) -> float:
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if result.returncode != 0:
        raise SystemExit(f"bench: {' '.join(command[:3])} ... failed: {result.stderr.strip()[-400:]}")
    return wall


def agreement(a: Path, b: Path) -> float:
    import numpy as np

    from tangentbake.preview.images import read_image

    x = np.round(read_image(a) * 255).astype(int)
    y = np.round(read_image(b) * 255).astype(int)
    return float(np.mean(np.abs(x - y).max(axis=2) <= 2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default="100000:512,1000000:1024", help="triangles:size,...")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--keep", type=Path, help="keep inputs and images in this folder")
    args = parser.parse_args()
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench-preview-"))
    folder.mkdir(parents=True, exist_ok=True)
    peer_script = folder / "peer_moderngl.py"
    peer_script.write_text(PEER)
    env = process_environment(folder)
    results = []
    for case in args.cases.split(","):
        triangles, size = (int(x) for x in case.split(":"))
        glb, png = write_inputs(folder, triangles)
        ours_png, peer_png = folder / f"ours-{triangles}.png", folder / f"llvmpipe-{triangles}.png"
        ours = [
            sys.executable,
            "-m",
            "tangentbake",
            "preview",
            str(glb),
            "--normal-map",
            str(png),
            "-o",
            str(ours_png),
            "--size",
            str(size),
            "-q",
        ]
        peer = [sys.executable, str(peer_script), str(glb), str(png), str(peer_png), str(size), str(REPO)]
        timed(ours, env), timed(peer, env)  # warm-up: file cache, shader cache, bytecode
        times = {"tangentbake": [], "llvmpipe": []}
        for _ in range(args.repeats):
            times["tangentbake"].append(timed(ours, env))
            times["llvmpipe"].append(timed(peer, env))
        median = {k: statistics.median(v) for k, v in times.items()}
        row = {
            "triangles": triangles,
            "size": size,
            "median_s": median,
            "runs_s": times,
            "ratio": median["tangentbake"] / median["llvmpipe"],
            "agreement": agreement(ours_png, peer_png),
        }
        results.append(row)
        print(
            f"{triangles:>9} tris {size}²: tangentbake {median['tangentbake']:.2f} s, llvmpipe {median['llvmpipe']:.2f} s, "
            f"ratio {row['ratio']:.2f}x (target <= 3), agreement {100 * row['agreement']:.2f}% within 2 steps (target >= 99%)"
        )
    if args.json:
        machine = {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()}
        args.json.write_text(json.dumps({"machine": machine, "results": results}, indent=2))


if __name__ == "__main__":
    main()
