"""tangentbake convert: image-only fixes (green, sRGB damage, channels, depth), object <-> tangent
space on an analytic sphere, rebasing between tangent methods on Spot, dilation, the UV
rasterizer, glTF texture transforms, errors, and the same bytes on every CPU.

Maps are small (256² and 512²) and made here from analytic fields; nothing binary is stored.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import FIXTURES, simd_off_value
from normalmap_fixtures import bumps, damage, encode, normals_from_height, ridges, write_image
from scipy import ndimage

from tangentbake.bench import generate
from tangentbake.convert import ConvertOptions, convert_map
from tangentbake.convert.image import read_source
from tangentbake.convert.mesh import bake_asset
from tangentbake.errors import TangentbakeError
from tangentbake.gltf.writer import write_asset
from tangentbake.mesh import Asset
from tangentbake.uvraster import coverage, rasterize
from tangentbake.validate import validate_file

SPOT = FIXTURES / "Spot" / "spot_triangulated.obj"
STEP8 = 2.0 / 255.0  # one 8-bit step of a decoded component


def codes(path) -> np.ndarray:
    source = read_source(path)
    return source.codes.reshape(source.height, source.width, source.channels)


def decoded(path) -> np.ndarray:
    """(h, w, 3) vectors of an RGB map as stored (2c - 1; float data as c)."""
    source = read_source(path)
    c = source.codes.reshape(source.height, source.width, source.channels)[..., :3].astype(np.float64)
    if source.depth != "float":
        c /= 255.0 if source.depth == "8" else 65535.0
    return 2.0 * c - 1.0


def errors_in(path, **kwargs) -> list[str]:
    report = validate_file(path, **kwargs)
    assert not report.input_errors, report.input_errors
    return [f.code for f in report.findings if f.severity == "error"]


def run_cli(*args, env=None, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "tangentbake", *map(str, args)], capture_output=True, text=True, timeout=300, env=env, cwd=cwd
    )


def gl_map(size=256, seed=1) -> np.ndarray:
    return normals_from_height(bumps(size, seed=seed), "gl")


def flip_green(c: np.ndarray, bits: int) -> np.ndarray:
    out = c.copy()
    out[..., 1] = (2**bits - 1) - out[..., 1]
    return out


# --------------------------------------------------------------------------- image only


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("from_green", ["directx", "auto"])
def test_a_flipped_directx_map_converts_back_exactly(tmp_path, bits, from_green):
    original = encode(gl_map(), bits)
    write_image(tmp_path / "dx.png", flip_green(original, bits))
    summary = convert_map(tmp_path / "dx.png", tmp_path / "gl.png", ConvertOptions(green="opengl", from_green=from_green))
    back = codes(tmp_path / "gl.png")
    assert back.dtype == original.dtype  # the input's bit depth is kept
    assert np.array_equal(back, original)
    assert summary["green"]["from"] == "directx" and summary["green"]["to"] == "opengl"
    assert summary["operations"] == ["green directx -> opengl"]
    if from_green == "auto":
        assert summary["green"]["detected"]["verdict"] == "dx"
    assert errors_in(tmp_path / "gl.png") == []
    # and the other way round
    convert_map(tmp_path / "gl.png", tmp_path / "dx2.png", ConvertOptions(green="directx", from_green="opengl"))
    assert np.array_equal(codes(tmp_path / "dx2.png"), flip_green(original, bits))


def test_green_given_alone_detects_the_input_and_leaves_a_map_already_right_unchanged(tmp_path):
    original = encode(gl_map(seed=4), 8)
    write_image(tmp_path / "gl.png", original)
    summary = convert_map(tmp_path / "gl.png", tmp_path / "out.png", ConvertOptions(green="opengl"))
    assert summary["green"]["detected"]["verdict"] == "gl"
    assert summary["operations"] == []
    assert np.array_equal(codes(tmp_path / "out.png"), original)


def test_auto_refuses_a_map_whose_green_cannot_be_told(tmp_path):
    # one-directional relief has no cross derivative: the curl test cannot decide
    write_image(tmp_path / "ridges.png", encode(normals_from_height(ridges(256)), 8))
    result = run_cli("convert", tmp_path / "ridges.png", "-o", tmp_path / "out.png", "--green", "opengl")
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot tell the green convention" in lines[0] and "--from-green" in lines[0], result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ridges.png"]


def test_two_channel_input_gets_z_reconstructed_and_rg_output_round_trips(tmp_path):
    n = gl_map(seed=2)
    rgb = encode(n, 16)
    write_image(tmp_path / "rgb.png", rgb)
    convert_map(tmp_path / "rgb.png", tmp_path / "rg.png", ConvertOptions(channels="rg"))
    rg = codes(tmp_path / "rg.png")
    assert rg.shape[2] == 2 and np.array_equal(rg, rgb[..., :2])  # X and Y stored as they were
    summary = convert_map(tmp_path / "rg.png", tmp_path / "back.png", ConvertOptions(channels="rgb"))
    assert summary["input_format"]["channels"] == "rg" and summary["operations"] == ["channels rg -> rgb"]
    back = codes(tmp_path / "back.png")
    assert np.array_equal(back[..., :2], rgb[..., :2])
    x, y = (2.0 * rg.astype(np.float64) / 65535.0 - 1.0).transpose(2, 0, 1)
    z = np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))
    assert np.array_equal(back[..., 2], np.rint((z + 1.0) * 0.5 * 65535.0).astype(np.uint16))
    # the reconstruction is the map's own z within quantization
    assert np.abs(back[..., 2].astype(np.int64) - rgb[..., 2]).max() <= 2


def test_linearize_undoes_an_srgb_encoding(tmp_path):
    n = gl_map(seed=3)
    original = encode(n, 8)
    write_image(tmp_path / "damaged.png", damage(original, "srgb_encoded"))
    assert "NORMALMAP_GAMMA_ENCODED" in [f.code for f in validate_file(tmp_path / "damaged.png").findings]
    summary = convert_map(tmp_path / "damaged.png", tmp_path / "fixed.png", ConvertOptions(linearize=True))
    assert summary["operations"] == ["linearize", "renormalize"]
    fixed = decoded(tmp_path / "fixed.png")
    error = np.abs(fixed - n).max(axis=-1) / STEP8
    # undoing the curve on 8-bit codes amplifies their rounding (slope up to 2.4 near white)
    assert np.mean(error <= 2.0) >= 0.99, np.mean(error <= 2.0)
    found = [f.code for f in validate_file(tmp_path / "fixed.png").findings]
    assert "NORMALMAP_GAMMA_ENCODED" not in found and errors_in(tmp_path / "fixed.png") == []


def test_renormalize_makes_every_texel_unit_length_and_alpha_is_kept(tmp_path):
    rng = np.random.default_rng(5)
    n = gl_map(seed=5) * rng.uniform(0.8, 1.0, (256, 256, 1))  # shortened vectors
    rgba = np.concatenate([encode(n, 8), rng.integers(0, 256, (256, 256, 1), dtype=np.uint8)], axis=-1)
    write_image(tmp_path / "short.png", rgba)
    convert_map(tmp_path / "short.png", tmp_path / "unit.png", ConvertOptions(renormalize=True))
    out = codes(tmp_path / "unit.png")
    assert out.shape[2] == 4 and np.array_equal(out[..., 3], rgba[..., 3])
    v = 2.0 * out[..., :3].astype(np.float64) / 255.0 - 1.0
    length = np.sqrt((v * v).sum(axis=-1))
    assert np.abs(length - 1.0).max() <= np.sqrt(3.0) / 255.0


def test_16_bit_through_float_exr_and_back_is_exact(tmp_path):
    original = encode(gl_map(seed=6), 16)
    write_image(tmp_path / "in.png", original)
    summary = convert_map(tmp_path / "in.png", tmp_path / "mid.exr", ConvertOptions())
    assert summary["output_format"]["depth"] == "float"
    assert read_source(tmp_path / "mid.exr").depth == "float"
    convert_map(tmp_path / "mid.exr", tmp_path / "back.png", ConvertOptions(depth="16"))
    assert np.array_equal(codes(tmp_path / "back.png"), original)
    convert_map(tmp_path / "in.png", tmp_path / "eight.png", ConvertOptions(depth="8"))
    assert np.array_equal(codes(tmp_path / "eight.png"), np.rint(original / 257.0).astype(np.uint8))


# --------------------------------------------------------------------------- the UV rasterizer


def test_rasterizer_covers_each_texel_centre_once_lowest_triangle_on_shared_edges():
    square = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=np.float64)
    owner = coverage(square, 8, 8)
    assert (owner >= 0).all()
    i = np.arange(8)
    assert (owner[i, i] == 0).all()  # centres on the shared diagonal go to triangle 0
    assert (owner[np.tril_indices(8, -1)] == 1).all() and (owner[np.triu_indices(8, 1)] == 0).all()


def test_rasterizer_matches_a_brute_force_point_in_triangle_test_and_its_weights_reproduce_the_centres():
    rng = np.random.default_rng(7)
    w, h = 61, 47
    # triangles narrower than a tile, some across its border, some in other tiles (they wrap back)
    triangles = rng.uniform(0.0, 1.0, (40, 1, 2)) + rng.uniform(-0.3, 0.3, (40, 3, 2))
    triangles[::5] += 2.0
    seen = np.full(w * h, -1)
    for part in rasterize(triangles, w, h, attributes=triangles.reshape(40, 3, 2)):
        assert (seen[part.texels] == -1).all()  # each texel once
        seen[part.texels] = part.triangles
        # the interpolated UVs are the texel centres (up to the tile shift)
        x, y = part.texels % w, part.texels // w
        du = part.values[0] - (x + 0.5) / w
        dv = part.values[1] - (y + 0.5) / h
        assert np.abs(du - np.rint(du)).max() < 1e-9 and np.abs(dv - np.rint(dv)).max() < 1e-9
    # brute force: the lowest triangle whose (tile-shifted) area holds the centre
    expected = np.full(w * h, -1)
    cx, cy = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    for t in range(len(triangles))[::-1]:
        tri = triangles[t] - np.floor(triangles[t].mean(axis=0))
        for sx in (-1, 0, 1):
            for sy in (-1, 0, 1):
                px, py = cx.ravel() - sx, cy.ravel() - sy
                d = [
                    (tri[(k + 1) % 3, 0] - tri[k, 0]) * (py - tri[k, 1]) - (tri[(k + 1) % 3, 1] - tri[k, 1]) * (px - tri[k, 0])
                    for k in range(3)
                ]
                inside = ((d[0] >= 0) & (d[1] >= 0) & (d[2] >= 0)) | ((d[0] <= 0) & (d[1] <= 0) & (d[2] <= 0))
                expected[inside] = t
    assert np.array_equal(seen, expected)


# --------------------------------------------------------------------------- object <-> tangent (sphere)


def sphere_asset(path, n_lon=64, n_lat=32):
    """uv_sphere with its analytic tangents (unit dP/du, w = +1) as TANGENT, written as GLB."""
    primitive, truth = generate.uv_sphere(n_lon, n_lat)
    t = truth["dpdu"] / np.linalg.norm(truth["dpdu"], axis=1, keepdims=True)
    primitive = primitive.with_(tangents=np.concatenate([t, truth["w"][:, None]], axis=1))
    write_asset(Asset(path="sphere", primitives=[primitive]), [primitive], path, [{"tangents": True}])
    return path


def sphere_maps(size=256):
    """(tangent-space map, object-space map, rows inside the islands) of an analytic pattern on
    the sphere's analytic frame at each texel centre."""
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, u)
    phi, theta = 2.0 * np.pi * uu, np.pi * vv
    normal = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), np.sin(theta) * np.cos(phi)], axis=-1)
    tangent = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], axis=-1)
    bitangent = np.cross(normal, tangent)  # w = +1
    ts = np.stack([0.45 * np.sin(6.0 * np.pi * uu), 0.35 * np.cos(4.0 * np.pi * vv), np.ones_like(uu)], axis=-1)
    ts /= np.linalg.norm(ts, axis=-1, keepdims=True)
    os_ = ts[..., :1] * tangent + ts[..., 1:2] * bitangent + ts[..., 2:] * normal
    rows = (vv[:, 0] > 1.0 / 32) & (vv[:, 0] < 31.0 / 32)  # below the polar caps: inside the islands
    return ts, os_, rows


def test_object_space_sphere_converts_to_its_analytic_tangent_space_map_and_back(tmp_path):
    mesh = sphere_asset(tmp_path / "sphere.glb")
    ts, os_, rows = sphere_maps()
    write_image(tmp_path / "os.png", encode(os_, 8))
    write_image(tmp_path / "ts.png", encode(ts, 8))

    summary = convert_map(tmp_path / "os.png", tmp_path / "out_ts.png", ConvertOptions(mesh=str(mesh), from_space="object"))
    assert summary["primitives"][0]["tangents"] == "file"
    steps = np.abs(codes(tmp_path / "out_ts.png").astype(np.int64) - encode(ts, 8)).max(axis=-1)[rows]
    # measured: every texel within 1 step
    assert np.mean(steps <= 2) >= 0.99, np.mean(steps <= 2)
    assert summary["texels"]["covered"] >= rows.sum() * 256

    summary = convert_map(tmp_path / "ts.png", tmp_path / "out_os.png", ConvertOptions(mesh=str(mesh), to_space="object"))
    steps = np.abs(codes(tmp_path / "out_os.png").astype(np.int64) - encode(os_, 8)).max(axis=-1)[rows]
    assert np.mean(steps <= 2) >= 0.99, np.mean(steps <= 2)
    # the sanity check this can fail on: the object-space map is not the tangent-space one
    assert np.mean(np.abs(encode(os_, 8).astype(np.int64) - encode(ts, 8)).max(axis=-1)[rows] > 2) > 0.9


# --------------------------------------------------------------------------- rebasing (Spot)


def inner_texels(mesh, size, erosion=2):
    p = bake_asset(mesh, "exact")[0]
    covered = coverage(p.uvs[p.faces], size, size) >= 0
    return ndimage.binary_erosion(covered, iterations=erosion) if erosion else covered


def to_object(tmp_path, image, method, name):
    out = tmp_path / f"{name}.exr"
    convert_map(image, out, ConvertOptions(mesh=str(SPOT), method=method, to_space="object"))
    return decoded(out)


def test_a_map_made_for_seed_tangents_rebased_onto_mikktspace_gives_the_same_object_space_normals(tmp_path):
    size = 512
    write_image(tmp_path / "seed.png", encode(normals_from_height(bumps(size, seed=3)), 8))
    summary = convert_map(
        tmp_path / "seed.png", tmp_path / "mikk.png", ConvertOptions(mesh=str(SPOT), from_tangents="seed", method="mikktspace")
    )
    assert summary["operations"] == ["rebase seed tangents -> mikktspace tangents"]
    assert summary["primitives"][0]["tangents"] == "mikktspace" and summary["primitives"][0]["source_tangents"] == "seed"
    inner = inner_texels(SPOT, size)
    original = to_object(tmp_path, tmp_path / "seed.png", "seed", "a")
    rebased = to_object(tmp_path, tmp_path / "mikk.png", "mikktspace", "b")
    steps = np.abs(original - rebased).max(axis=-1)[inner] / STEP8
    # measured: max 0.80 steps, p99 0.59
    assert np.mean(steps <= 2.0) >= 0.99, np.mean(steps <= 2.0)
    # the bases alone disagree: read through mikktspace without rebasing, 30% of the inner texels
    # are off by more than 2 steps (measured 30.1%, median 0.75 steps)
    unconverted = to_object(tmp_path, tmp_path / "seed.png", "mikktspace", "c")
    off = np.abs(original - unconverted).max(axis=-1)[inner] / STEP8
    assert np.mean(off > 2.0) > 0.15, np.mean(off > 2.0)
    assert errors_in(SPOT, normal_map=tmp_path / "mikk.png") == []


def test_object_to_tangent_inverts_the_interpolated_frame_exactly(tmp_path):
    # Interpolated frames are neither unit nor orthogonal; through the true inverse, tangent space
    # read back through the same frame is the object-space input again (float data: to float32).
    size = 256
    rng = np.random.default_rng(12)
    n = rng.normal(size=(size, size, 3))
    n = ndimage.gaussian_filter(n, (4, 4, 0))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    write_image(tmp_path / "os.exr", ((n + 1.0) * 0.5).astype(np.float32))
    options = dict(mesh=str(SPOT), method="exact")
    convert_map(tmp_path / "os.exr", tmp_path / "ts.exr", ConvertOptions(from_space="object", **options))
    convert_map(tmp_path / "ts.exr", tmp_path / "back.exr", ConvertOptions(to_space="object", **options))
    inside = inner_texels(SPOT, size, erosion=0)
    error = np.abs(decoded(tmp_path / "back.exr") - n).max(axis=-1)[inside]
    assert error.max() < 1e-5, error.max()
    # and the frames are far enough from orthonormal for a transposed frame to miss by more
    assert np.mean(np.abs(decoded(tmp_path / "ts.exr") - n).max(axis=-1)[inside] > 0.1) > 0.5


def test_rebasing_from_a_mesh_file_carrying_the_source_tangents_equals_naming_the_method(tmp_path):
    primitives = bake_asset(SPOT, "seed")
    asset = Asset(path=str(SPOT), primitives=primitives)
    write_asset(asset, primitives, tmp_path / "spot_seed.glb", [{"tangents": True, "normals": True, "uvs": True}])
    write_image(tmp_path / "seed.png", encode(normals_from_height(bumps(256, seed=8)), 8))
    convert_map(
        tmp_path / "seed.png", tmp_path / "by_name.png", ConvertOptions(mesh=str(SPOT), from_tangents="seed", method="mikktspace")
    )
    summary = convert_map(
        tmp_path / "seed.png",
        tmp_path / "by_file.png",
        ConvertOptions(mesh=str(SPOT), from_tangents=str(tmp_path / "spot_seed.glb"), method="mikktspace"),
    )
    assert summary["primitives"][0]["source_tangents"] == "file"
    # the file holds the seed tangents in float32: at most a step apart, nearly always equal
    a, b = codes(tmp_path / "by_name.png").astype(np.int64), codes(tmp_path / "by_file.png").astype(np.int64)
    assert np.abs(a - b).max() <= 1 and np.mean(a == b) > 0.99


# --------------------------------------------------------------------------- dilation


def test_dilation_fills_the_border_with_the_renormalized_mean_of_covered_neighbours(tmp_path):
    primitive, _ = generate.plane(2, 2)  # a quad covering the UV square
    uv = 0.25 + 0.5 * primitive.uvs  # shrink it to the middle of the map
    primitive = primitive.with_(uvs=uv)
    write_asset(Asset(path="plane", primitives=[primitive]), [primitive], tmp_path / "plane.glb", [{"uvs": True}])
    size = 32
    os_ = gl_map(size, seed=9)
    write_image(tmp_path / "os.png", encode(os_, 16))
    options = dict(mesh=str(tmp_path / "plane.glb"), from_space="object")
    convert_map(tmp_path / "os.png", tmp_path / "plain.exr", ConvertOptions(**options))
    summary = convert_map(tmp_path / "os.png", tmp_path / "dilated.exr", ConvertOptions(dilate=2, dilate_neighbours=4, **options))
    plain, dilated = decoded(tmp_path / "plain.exr"), decoded(tmp_path / "dilated.exr")
    covered = coverage(uv[primitive.faces], size, size) >= 0
    t = summary["texels"]
    assert t["covered"] == covered.sum() and t["total"] == size * size
    assert t["covered"] + t["dilated"] + t["kept"] == t["total"]
    # independent reference: two passes of the 4-neighbour rule, texel by texel
    expected, done = plain.copy(), covered.copy()
    for _ in range(2):
        new = done.copy()
        for y in range(size):
            for x in range(size):
                if done[y, x]:
                    continue
                near = [
                    (y + dy, x + dx)
                    for dy, dx in ((0, -1), (0, 1), (-1, 0), (1, 0))
                    if 0 <= y + dy < size and 0 <= x + dx < size and done[y + dy, x + dx]
                ]
                if near:
                    mean = np.mean([expected[p] for p in near], axis=0)
                    expected[y, x] = mean / np.linalg.norm(mean)
                    new[y, x] = True
        done = new
    assert t["dilated"] == (done & ~covered).sum() > 0
    assert np.abs(dilated - expected).max() < 1e-6  # float32 storage
    assert np.array_equal(dilated[~done], plain[~done])  # beyond the band the input is kept


# --------------------------------------------------------------------------- glTF materials


def write_plane_gltf(folder, image_name, transform):
    """A unit quad in z = 0 facing +z whose material's normalTexture samples TEXCOORD_1 = (x, y)
    (TEXCOORD_0 is unrelated) through a KHR_texture_transform; TANGENT (0, 1, 0), w = +1."""
    primitive, _ = generate.plane(1, 1)
    positions = primitive.positions.astype("<f4")
    normals = np.tile([0.0, 0.0, 1.0], (4, 1)).astype("<f4")
    uv0 = np.full((4, 2), 0.9, dtype="<f4")
    uv1 = primitive.uvs.astype("<f4")
    tangents = np.tile([0.0, 1.0, 0.0, 1.0], (4, 1)).astype("<f4")  # T = +y, so B = cross(N, T) = -x
    indices = primitive.faces.astype("<u2").reshape(-1)
    blob, views, accessors = b"", [], []
    for array, kind, component in (
        (positions, "VEC3", 5126),
        (normals, "VEC3", 5126),
        (uv0, "VEC2", 5126),
        (uv1, "VEC2", 5126),
        (tangents, "VEC4", 5126),
        (indices, "SCALAR", 5123),
    ):
        data = array.tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        accessor = {"bufferView": len(views) - 1, "componentType": component, "count": int(len(array)), "type": kind}
        if kind == "VEC3" and not accessors:
            accessor.update(min=positions.min(axis=0).tolist(), max=positions.max(axis=0).tolist())
        accessors.append(accessor)
        blob += data + b"\0" * (-len(data) % 4)
    (folder / "plane.bin").write_bytes(blob)
    tree = {
        "asset": {"version": "2.0"},
        "extensionsUsed": ["KHR_texture_transform"],
        "buffers": [{"uri": "plane.bin", "byteLength": len(blob)}],
        "bufferViews": views,
        "accessors": accessors,
        "images": [{"uri": image_name}],
        "textures": [{"source": 0}],
        "materials": [{"normalTexture": {"index": 0, "texCoord": 1, "extensions": {"KHR_texture_transform": transform}}}],
        "meshes": [
            {
                "primitives": [
                    {
                        "attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2, "TEXCOORD_1": 3, "TANGENT": 4},
                        "indices": 5,
                        "material": 0,
                    }
                ]
            }
        ],
        "nodes": [{"mesh": 0}],
        "scenes": [{"nodes": [0]}],
        "scene": 0,
    }
    (folder / "plane.gltf").write_text(json.dumps(tree))
    return folder / "plane.gltf"


def test_a_gltf_map_is_converted_where_its_texture_transform_samples_it_on_its_own_uv_set(tmp_path):
    size = 64
    write_image(tmp_path / "map.png", np.full((size, size, 3), (128, 217, 217), dtype=np.uint8))  # tangent (0, .7, .7)
    mesh = write_plane_gltf(tmp_path, "map.png", {"scale": [0.5, 0.5], "offset": [0.5, 0.0]})
    summary = convert_map(tmp_path / "map.png", tmp_path / "os.png", ConvertOptions(mesh=str(mesh), to_space="object"))
    assert summary["primitives"][0]["texcoord"] == 1 and summary["primitives"][0]["uv_transform"]
    out, original = codes(tmp_path / "os.png"), codes(tmp_path / "map.png")
    changed = (out != original).any(axis=-1)
    # u' = 0.5 + 0.5 u, v' = 0.5 v: the top-right quadrant, all of it, nothing else
    quadrant = np.zeros((size, size), dtype=bool)
    quadrant[: size // 2, size // 2 :] = True
    assert np.array_equal(changed, quadrant)
    assert summary["texels"]["covered"] == quadrant.sum()
    # x T + y B + z N with T = +y, B = cross(+z, +y) = -x, N = +z
    x, y, z = 2.0 * np.array([128, 217, 217]) / 255.0 - 1.0
    expected = np.array([-y, x, z]) / np.linalg.norm([-y, x, z])
    assert (out[quadrant] == encode(expected, 8)).all()


# --------------------------------------------------------------------------- errors


def run_in_process(*args):
    """The command line in this process (the same click group and error handling, no start-up)."""
    from click.testing import CliRunner

    from tangentbake.cli import main

    result = CliRunner().invoke(main, [str(a) for a in args])
    return subprocess.CompletedProcess(args, result.exit_code, result.stdout, result.stderr)


def one_error_line(result) -> str:
    assert result.returncode == 2, (result.returncode, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tangentbake: error: "), result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""
    return lines[0]


def test_bad_inputs_are_one_line_exit_2_and_write_nothing(tmp_path):
    write_image(tmp_path / "map.png", encode(gl_map(64), 8))
    (tmp_path / "cube.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    sphere_asset(tmp_path / "a.glb", 16, 8)
    sphere_asset(tmp_path / "b.glb", 12, 8)
    out = tmp_path / "out" / "x.png"
    out.parent.mkdir()
    cases = {
        "missing map": (["convert", tmp_path / "nope.png", "-o", out], "nope.png: image file not found"),
        "missing mesh": (
            ["convert", tmp_path / "map.png", "-o", out, "--mesh", tmp_path / "nope.obj", "--from", "object"],
            "nope.obj: file not found",
        ),
        "no uvs": (
            ["convert", tmp_path / "map.png", "-o", out, "--mesh", tmp_path / "cube.obj", "--to", "object", "--unwrap", "never"],
            "has no UVs",
        ),
        "other triangles": (
            ["convert", tmp_path / "map.png", "-o", out, "--mesh", tmp_path / "a.glb", "--from-tangents", tmp_path / "b.glb"],
            "triangles",
        ),
        "no such method or file": (
            ["convert", tmp_path / "map.png", "-o", out, "--mesh", tmp_path / "a.glb", "--from-tangents", "mikk"],
            "neither a tangent method",
        ),
        "contradiction": (
            ["convert", tmp_path / "map.png", "-o", out, "--mesh", tmp_path / "a.glb", "--from", "object", "--to", "object"],
            "nothing to convert",
        ),
        "no mesh": (["convert", tmp_path / "map.png", "-o", out, "--from", "object"], "needs --mesh"),
        "bad format": (["convert", tmp_path / "map.png", "-o", tmp_path / "out" / "x.jpg"], "cannot write '.jpg'"),
        "float to png": (["convert", tmp_path / "map.png", "-o", out, "--depth", "float"], "--depth float"),
    }
    for name, (args, needle) in cases.items():
        line = one_error_line(run_in_process(*args))
        assert needle in line, (name, line)
        assert list(out.parent.iterdir()) == [], name
    # the mismatch names the file and both counts, from a real process too
    line = one_error_line(run_cli(*cases["other triangles"][0]))
    assert str(tmp_path / "b.glb") in line and "168 triangles" in line and "has 224" in line


def test_json_is_the_only_thing_on_stdout_and_quiet_is_silent(tmp_path):
    write_image(tmp_path / "dx.png", flip_green(encode(gl_map(64, seed=2), 8), 8))
    result = run_cli(
        "convert", tmp_path / "dx.png", "-o", tmp_path / "gl.png", "--from-green", "directx", "--green", "opengl", "--json", "-q"
    )
    assert result.returncode == 0 and result.stderr == ""
    summary = json.loads(result.stdout)
    assert summary["texels"] == {"total": 4096, "covered": 4096, "dilated": 0, "kept": 0, "singular": 0}
    assert summary["files"] == [str(tmp_path / "gl.png")]
    result = run_cli("convert", tmp_path / "dx.png", "-o", tmp_path / "gl2.png", "--from-green", "directx", "--green", "opengl")
    assert result.stdout == "" and len(result.stderr.strip().splitlines()) == 1


def test_library_errors_are_tangentbake_errors(tmp_path):
    with pytest.raises(TangentbakeError, match="needs --mesh"):
        ConvertOptions(dilate=3)
    with pytest.raises(TangentbakeError, match="no change of basis"):
        ConvertOptions(mesh="m.obj", method="mikktspace")


# --------------------------------------------------------------------------- same bytes everywhere


@pytest.mark.slow
def test_mesh_conversions_are_byte_identical_across_simd_levels_and_kernels(tmp_path):
    write_image(tmp_path / "seed.png", encode(normals_from_height(bumps(256, seed=11)), 8))
    settings = {
        "installed": {},
        "simd-off": {"NPY_DISABLE_CPU_FEATURES": simd_off_value()},
        "numpy-kernels": {"TANGENTBAKE_NATIVE": "0"},
    }
    digests, reports = {}, {}
    for name, extra in settings.items():
        env = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "TANGENTBAKE_NATIVE")}
        env.update(extra)
        out = tmp_path / f"{name}.png"
        result = run_cli(
            "convert",
            tmp_path / "seed.png",
            "-o",
            out,
            "--mesh",
            SPOT,
            "--from-tangents",
            "seed",
            "--method",
            "mikktspace",
            "--dilate",
            "4",
            "--renormalize",
            "--json",
            "-q",
            env=env,
        )
        assert result.returncode == 0, result.stderr
        report = json.loads(result.stdout)
        for key in ("output", "files", "timings"):
            report.pop(key)
        reports[name] = report
        digests[name] = hashlib.sha256(out.read_bytes()).hexdigest()
    assert len(set(digests.values())) == 1, digests
    assert reports["installed"] == reports["simd-off"] == reports["numpy-kernels"]
    assert reports["installed"]["texels"]["dilated"] > 0


@pytest.mark.parametrize("neighbours", [4, 8])
def test_the_first_frontier_is_scipys_binary_dilation_of_the_covered_mask(neighbours):
    from tangentbake.convert.dilate import OFFSETS, _grown

    structure = np.zeros((3, 3), dtype=bool)
    structure[1, 1] = True
    for dy, dx in OFFSETS[neighbours]:
        structure[1 + dy, 1 + dx] = True
    rng = np.random.default_rng(neighbours)
    for _ in range(100):
        height, width = (int(n) for n in rng.integers(1, 30, 2))
        mask = rng.random((height, width)) < rng.random()
        assert np.array_equal(_grown(mask, OFFSETS[neighbours]), ndimage.binary_dilation(mask, structure=structure))
