"""Rasterizer, shading, verify and the preview command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import FIXTURES

from tangentbake.bake.options import TangentOptions
from tangentbake.bench import generate
from tangentbake.cli import main
from tangentbake.gltf.writer import write_asset
from tangentbake.mesh import Asset
from tangentbake.preview import raster
from tangentbake.preview.images import encode_8bit, read_image
from tangentbake.preview.render import Renderer
from tangentbake.preview.scene import PreviewOptions, build_scene, make_camera
from tangentbake.tangents import bake_tangents

# ----------------------------------------------------------------------------- rasterizer kernels


def _draw(positions, faces, width=16, height=16, tile=8):
    """Rasterize world-space triangles with an identity camera (x, y already in NDC, z in [0, 1])."""
    view_projection = np.eye(4)
    screen = raster.transform_vertices(positions, view_projection, width, height)
    setup = raster.setup_triangles(screen, faces, width, height)
    bins = raster.bin_triangles(setup, width, height, tile)
    depth = np.ones((height, width))
    owner = np.full((height, width), -1)
    for ty in range(bins.tiles_y):
        for tx in range(bins.tiles_x):
            rect = (tx * tile, ty * tile, min(width, tx * tile + tile), min(height, ty * tile + tile))
            fragments = raster.rasterize_tile(
                setup, bins.triangles(ty * bins.tiles_x + tx), rect, depth[rect[1] : rect[3], rect[0] : rect[2]]
            )
            owner[fragments.row + rect[1], fragments.col + rect[0]] = fragments.triangle
    return depth, owner


def test_depth_less_keeps_the_nearer_and_the_first_of_equals():
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    near = quad + [0, 0, 0.25]
    far = quad + [0, 0, 0.75]
    positions = np.concatenate([far, near, near])
    all_faces = np.concatenate([faces, faces + 4, faces + 8])  # far, near, near again (a tie)
    depth, owner = _draw(positions, all_faces)
    assert np.all(depth == 0.25)
    assert set(np.unique(owner)) == {2, 3}  # the first near quad wins the tie with the second


def test_perspective_correct_interpolation_matches_the_exact_ray_hit():
    options = PreviewOptions(size=(32, 32), view=(0.3, 0.2, 1.0), tile=16)
    primitive, _ = generate.plane(1, 1, uv_matrix=((0.5, 0.0), (0.0, 0.5)), size=2.0)
    asset = Asset(path="plane", primitives=[primitive.with_(positions=primitive.positions - [1, 1, 0])])
    uv_options = PreviewOptions(size=(32, 32), view=(0.3, 0.2, 1.0), tile=16, mode="uv")
    scene = build_scene(asset, uv_options)
    frame = Renderer(scene, uv_options).render()
    camera = make_camera(scene.centre, scene.radius, options)
    inverse = np.linalg.inv(camera.view_projection)
    rows, cols = np.nonzero(frame.covered)
    ndc = np.stack([(cols + 0.5) / 16 - 1, 1 - (rows + 0.5) / 16, np.zeros_like(rows, float), np.ones_like(rows, float)], axis=1)
    point = ndc @ inverse.T
    point = point[:, :3] / point[:, 3:]
    direction = point - camera.eye
    hit = camera.eye + direction * (-camera.eye[2] / direction[:, 2:3])  # the plane z = 0
    expected_uv = (hit[:, :2] + 1) / 2  # the shifted plane: uv = ((x + 1)/2, (y + 1)/2) in [0, 1)
    got_uv = frame.color[rows, cols, :2]
    assert np.max(np.abs(got_uv - expected_uv)) < 1e-9


# ----------------------------------------------------------------------------- self-check


A_HEIGHT, FREQ_U, FREQ_V = 0.06, 3, 2


def _height_slopes(u, v):
    """Tangent-space normal of the height field h = A sin(2πmu) sin(2πnv) (x along +u, y towards
    decreasing v, the glTF "+Y up" convention)."""
    dh_du = A_HEIGHT * 2 * math.pi * FREQ_U * np.cos(2 * math.pi * FREQ_U * u) * np.sin(2 * math.pi * FREQ_V * v)
    dh_dv = A_HEIGHT * 2 * math.pi * FREQ_V * np.sin(2 * math.pi * FREQ_U * u) * np.cos(2 * math.pi * FREQ_V * v)
    t = np.stack([-dh_du, dh_dv, np.ones_like(u)], axis=-1)
    return t / np.linalg.norm(t, axis=-1, keepdims=True)


def _cylinder_truth(uv, _position):
    phi = 2 * math.pi * uv[:, 0]
    normal = np.stack([np.sin(phi), np.zeros_like(phi), np.cos(phi)], axis=1)
    tangent = np.stack([np.cos(phi), np.zeros_like(phi), -np.sin(phi)], axis=1)
    bitangent = np.cross(normal, tangent)  # w = +1 on the generated cylinder
    t = _height_slopes(uv[:, 0], uv[:, 1])
    return t[:, :1] * tangent + t[:, 1:2] * bitangent + t[:, 2:] * normal


def test_self_check_baked_normal_map_matches_analytic_normals_within_quantization():
    size = 512
    centres = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(centres, centres)
    texels = np.round(255 * (_height_slopes(uu, vv) + 1) / 2) / 255  # an 8-bit map
    primitive, _ = generate.cylinder(256, 8)
    baked = bake_tangents(primitive, TangentOptions())
    options = PreviewOptions(size=(128, 128), tile=64, view=(1.0, 0.3, 1.0))
    scene = build_scene(Asset(path="cylinder", primitives=[baked]), options, normal_map=texels)
    mapped = Renderer(scene, options, normals_target=True).render()
    truth = Renderer(scene, options, normals_target=True, normal_function=_cylinder_truth).render()
    assert np.array_equal(mapped.covered, truth.covered) and mapped.covered.mean() > 0.4
    a, b = mapped.normal[mapped.covered], truth.normal[mapped.covered]
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))
    # 8-bit quantization moves each component of t by up to 1/255 (half a step of 2c − 1):
    # at most sqrt(3)/255 rad = 0.39° on the normal; measured max 0.34°.
    assert angle.max() < math.degrees(math.sqrt(3) / 255)
    difference = np.abs(encode_8bit(mapped.color, True).astype(int) - encode_8bit(truth.color, True).astype(int))
    assert difference.max() <= 1  # measured: max 1 sRGB step, mean 0.06


# ----------------------------------------------------------------------------- verify


def _strip_file(folder, flip_right_half: bool):
    primitive, _ = generate.mirrored_strip(8)
    baked = bake_tangents(primitive, TangentOptions())
    tangents = baked.tangents.copy()
    if flip_right_half:
        centroid_x = baked.positions[baked.faces].mean(axis=1)[:, 0]
        right = np.unique(baked.faces[centroid_x > 0])
        tangents[right, 3] *= -1.0
    path = folder / ("flipped.glb" if flip_right_half else "strip.glb")
    write_asset(
        Asset(path="strip", primitives=[baked]),
        [baked.with_(tangents=tangents)],
        path,
        [{"tangents": True, "normals": True, "uvs": True}],
    )
    return path


@pytest.mark.parametrize("flip", [False, True])
def test_verify_fails_a_w_flipped_half_and_passes_the_correct_one(tmp_path, flip):
    path = _strip_file(tmp_path, flip)
    out = tmp_path / "strip.png"
    result = CliRunner().invoke(
        main,
        ["preview", str(path), "-o", str(out), "--verify", "--json", "-q", "--size", "64", "--view", "0,0,1", "--tile", "32"],
    )
    summary = json.loads(result.stdout)
    verify = summary["verify"]
    assert verify["probe_map"]  # no normal map in the file: the probe map is used
    assert (tmp_path / "strip-heat.png").is_file() and out.is_file()
    if flip:
        assert result.exit_code == 1, result.output
        assert not verify["passed"] and verify["p99"] > 20.0
    else:
        assert result.exit_code == 0, result.output
        assert verify["passed"] and verify["max"] < 0.01


# ----------------------------------------------------------------------------- fixture renders

# (file, expected coverage range at 96², mean sRGB value range over covered pixels)
FIXTURE_RENDERS = [
    ("Avocado/Avocado.gltf", (0.25, 0.40), (40, 140)),
    ("NormalTangentTest/NormalTangentTest.glb", (0.12, 0.28), (60, 200)),
    ("Cube/Cube.gltf", (0.40, 0.60), (15, 120)),
    ("BoxWithSpaces/Box With Spaces.gltf", (0.40, 0.60), (5, 60)),  # a black box with the logo
    ("AnisotropyRotationTest/AnisotropyRotationTest.glb", (0.08, 0.25), (60, 220)),
]


@pytest.mark.parametrize("name, coverage, mean", FIXTURE_RENDERS)
def test_fixture_renders_have_sane_statistics(tmp_path, name, coverage, mean):
    out = tmp_path / "out.png"
    result = CliRunner().invoke(main, ["preview", str(FIXTURES / name), "-o", str(out), "--size", "96", "--json", "-q"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    image = np.round(read_image(out) * 255).astype(int)
    covered = image.sum(axis=2) > 0
    assert coverage[0] < summary["coverage"] < coverage[1]
    assert abs(covered.mean() - summary["coverage"]) < 0.02  # black shaded pixels are rare
    for corner in (image[0, 0], image[0, -1], image[-1, 0], image[-1, -1]):
        assert not corner.any()  # background black, model inside the frame
    assert mean[0] < image[covered].mean() < mean[1]
    assert summary["device"]["live_resources_at_exit"] == 0


def test_shadows_darken_part_of_the_image(tmp_path):
    args = ["preview", str(FIXTURES / "NormalTangentTest/NormalTangentTest.glb"), "--size", "64", "-q", "--light", "1,0.2,0"]
    lit = tmp_path / "lit.png"
    shadowed = tmp_path / "shadowed.png"
    assert CliRunner().invoke(main, args + ["-o", str(lit)]).exit_code == 0
    result = CliRunner().invoke(main, args + ["-o", str(shadowed), "--shadows", "--shadow-size", "128", "--json"])
    assert result.exit_code == 0, result.output
    a, b = read_image(lit), read_image(shadowed)
    assert np.all(b <= a + 1e-9)  # a shadow only removes light
    assert (a - b).max() > 0.1


# ----------------------------------------------------------------------------- command line


def test_help_has_an_example():
    result = CliRunner().invoke(main, ["preview", "--help"])
    assert result.exit_code == 0 and "Example:" in result.output


@pytest.mark.parametrize(
    "args, message",
    [
        (["missing.glb"], "missing.glb: file not found"),
        (["{cube}", "--lose-device", "sometimes"], "--lose-device: cannot read 'sometimes'"),
        (["{cube}", "--fov", "179"], "--fov must be in (0, 170] degrees"),
        (["{cube}", "--normal-map", "nope.png"], "nope.png: file not found"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_no_output(tmp_path, args, message):
    out = tmp_path / "out.png"
    args = [a.replace("{cube}", str(FIXTURES / "Cube/Cube.gltf")) for a in args]
    if args[0] == "missing.glb":
        args[0] = str(tmp_path / "missing.glb")
    result = CliRunner().invoke(main, ["preview", *args, "-o", str(out)])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert list(tmp_path.iterdir()) == []


def test_output_must_be_png(tmp_path):
    result = CliRunner().invoke(main, ["preview", str(FIXTURES / "Cube/Cube.gltf"), "-o", str(tmp_path / "a.jpg")])
    assert result.exit_code == 2 and "must be a .png" in result.stderr


def test_json_reports_losses_recoveries_and_exr(tmp_path):
    out = tmp_path / "cube.png"
    result = CliRunner().invoke(
        main,
        [
            "preview",
            str(FIXTURES / "Cube/Cube.gltf"),
            "-o",
            str(out),
            "--size",
            "32",
            "--tile",
            "16",
            "--lose-device",
            "at:6",
            "--exr",
            "--json",
            "-q",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["device"]["losses"] == [{"call": 6, "during": "draw_indexed"}]
    assert summary["device"]["recoveries"] == 1 and summary["device"]["live_resources_at_exit"] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cube.exr", "cube.png"]
    assert {"load", "scene", "render", "write", "total"} <= set(summary["timings"])


def test_lighting_weights_are_options(tmp_path):
    # ka = 1, kd = ks = 0 on an untextured mesh (white base): every covered pixel is exactly 1.0.
    import OpenImageIO as oiio

    spot = FIXTURES / "Spot" / "spot_triangulated.obj"
    out = tmp_path / "ambient.png"
    result = CliRunner().invoke(
        main,
        ["preview", str(spot), "-o", str(out), "--size", "48", "--ka", "1", "--kd", "0", "--ks", "0", "--encode", "linear", "-q"],
    )
    assert result.exit_code == 0, result.stderr
    ambient = oiio.ImageInput.open(str(out)).read_image("uint8")
    covered = ambient.max(axis=2) > 0
    assert covered.sum() > 300
    assert (ambient[covered] == 255).all()
    plain = tmp_path / "plain.png"
    CliRunner().invoke(main, ["preview", str(spot), "-o", str(plain), "--size", "48", "--encode", "linear", "-q"])
    shaded = oiio.ImageInput.open(str(plain)).read_image("uint8")
    assert (shaded.max(axis=2) > 0).sum() == covered.sum() and (shaded[covered] < 255).any()
