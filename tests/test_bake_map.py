"""bake-map: normal maps baked from a high-poly mesh onto a low-poly one, held against the analytic
normal of the surface, against Blender's Cycles bake of the same meshes, against convert, against
validate, and through the CLI's refusals (docs/bake-map.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import FIXTURES

from tangentbake.bakemap import BakeMapOptions, bake_map
from tangentbake.bench import generate
from tangentbake.errors import InputError, OptionsError, OutputError
from tangentbake.gltf.writer import write_asset
from tangentbake.ingest import load
from tangentbake.mesh import Asset
from tangentbake.preview.images import read_image
from tangentbake.uvraster import rasterize

BAKEMAP = FIXTURES / "BakeMap"
REFERENCES = json.loads((BAKEMAP / "references.json").read_text(encoding="utf-8"))


def _codes(path) -> np.ndarray:
    """(h, w, 3) int64 8-bit codes of a PNG as stored."""
    return np.rint(read_image(path)[..., :3] * 255.0).astype(np.int64)


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    """The analytic case: HIGH = bumpy_sphere(80_000) as a GLB, LOW = uv_sphere(64, 32) (the
    fixture OBJ Blender baked onto), both as generated."""
    folder = tmp_path_factory.mktemp("sphere")
    high, _ = generate.bumpy_sphere(REFERENCES["sphere"]["high"]["target_triangles"])
    high = high.with_(uvs=None, tangents=None)
    write_asset(Asset(path="high", primitives=[high]), [high], folder / "high.glb", [{"faces": True, "normals": True}])
    return folder


def _texel_frames(mesh_path, width, height):
    """Per covered texel centre of the written mesh's UVs: flat index, P, N, T (interpolated,
    unnormalized) and w, from the file as written (float32 tangents and all)."""
    primitive = load(mesh_path).primitives[0]
    faces = primitive.faces
    flats, weights, owners = [], [], []
    for part in rasterize(primitive.uvs[faces], width, height):
        flats.append(part.texels)
        weights.append(part.values)
        owners.append(part.triangles)
    flat, b, owner = np.concatenate(flats), np.concatenate(weights, axis=1), np.concatenate(owners)
    corners = faces[owner]

    def interpolate(values):
        return sum(b[c][:, None] * values[corners[:, c]] for c in range(3))

    w = np.where(primitive.tangents[corners[:, 0], 3] < 0.0, -1.0, 1.0)
    return flat, interpolate(primitive.positions), interpolate(primitive.normals), interpolate(primitive.tangents[:, :3]), w


def _analytic_hit(origin, direction, t_max):
    """The first point of the analytic bumpy sphere along each ray (bisection on |X| - r(X/|X|),
    positive outside), its parameter in [0, t_max]."""
    lo = np.zeros(len(origin))
    hi = np.full(len(origin), t_max)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        x = origin + mid[:, None] * direction
        outside = np.linalg.norm(x, axis=1) > generate.bumpy_sphere_radius(x)
        lo = np.where(outside, mid, lo)
        hi = np.where(outside, hi, mid)
    return origin + (0.5 * (lo + hi))[:, None] * direction


@pytest.mark.parametrize("method", ["exact", "mikktspace"])
def test_the_analytic_normal_in_the_written_tangents(sphere, tmp_path, method):
    """>= 99% of covered texels within one 8-bit step of the analytic surface normal expressed in
    the tangent frame the written LOW gives at that texel (solved per texel, not the closed form
    the baker uses)."""
    size, distance = 512, 0.1
    low, _ = generate.uv_sphere(64, 32)
    low = low.with_(tangents=None)
    write_asset(Asset(path="low", primitives=[low]), [low], tmp_path / "low.glb", [{"faces": True, "normals": True, "uvs": True}])
    summary = bake_map(
        tmp_path / "low.glb",
        sphere / "high.glb",
        tmp_path / "map.png",
        BakeMapOptions(size=(size, size), distance=str(distance), method=method, dilate=0, mesh_out=str(tmp_path / "out.glb")),
    )
    assert summary["tangents"] == method and summary["texels"]["missed"] == 0
    flat, p, n, t, w = _texel_frames(tmp_path / "out.glb", size, size)
    assert len(flat) == summary["texels"]["covered"]
    unit_n = n / np.linalg.norm(n, axis=1, keepdims=True)
    hit = _analytic_hit(p + distance * unit_n, -unit_n, 2 * distance)
    normal = generate.bumpy_sphere_normal(hit)
    frame = np.stack([t, w[:, None] * np.cross(n, t), n], axis=2)  # columns T, B, N
    expected = np.linalg.solve(frame, normal[:, :, None])[:, :, 0]
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    want = np.rint((expected + 1.0) * 0.5 * 255.0).astype(np.int64)
    got = _codes(tmp_path / "map.png").reshape(-1, 3)[flat]
    within = (np.abs(got - want) <= 1).all(axis=1)
    assert within.mean() >= 0.99, within.mean()


def _interior(covered: np.ndarray, margin: int = 2) -> np.ndarray:
    """Covered texels whose every neighbour within ``margin`` texels is covered too (away from
    chart borders, where a sample a hair inside one rasterizer is outside the other)."""
    from scipy import ndimage

    return ndimage.binary_erosion(covered, structure=np.ones((2 * margin + 1, 2 * margin + 1), bool), border_value=0)


@pytest.mark.parametrize("case", ["sphere", "bunny"])
def test_agrees_with_blenders_cycles_bake(case, sphere, tmp_path):
    """>= 99% of the covered texels away from chart borders within 2 steps of Blender's bake of the
    same HIGH onto the same LOW with Blender's own MikkTSpace tangents."""
    reference = REFERENCES[case]
    if case == "sphere":
        low, high = BAKEMAP / reference["low"]["file"], sphere / "high.glb"
    else:
        low, high = BAKEMAP / "bunny_low.glb", FIXTURES / "StanfordBunny" / "stanford-bunny.obj"
    settings = reference["blender"]["settings"]
    width, height = reference["blender"]["size"]
    bake_map(
        low,
        high,
        tmp_path / "map.png",
        BakeMapOptions(size=(width, height), distance=str(settings["cage_extrusion"]), method="mikktspace", dilate=0),
    )
    blender = _codes(BAKEMAP / reference["blender"]["map"])
    ours = _codes(tmp_path / "map.png")
    baked = (blender != 0).any(axis=2)
    interior = _interior(baked)
    assert interior.sum() > 0.5 * baked.sum()
    within = (np.abs(ours - blender) <= 2).all(axis=2)[interior]
    assert within.mean() >= 0.99, within.mean()


def test_object_space_then_convert_equals_the_tangent_space_bake(sphere, tmp_path):
    from tangentbake.convert import ConvertOptions, convert_map

    low = BAKEMAP / "sphere_low.obj"
    common = dict(size=(256, 256), distance="0.1", method="mikktspace", dilate=0)
    bake_map(low, sphere / "high.glb", tmp_path / "ts.png", BakeMapOptions(**common))
    bake_map(low, sphere / "high.glb", tmp_path / "os.png", BakeMapOptions(space="object", **common))
    convert_map(
        tmp_path / "os.png",
        tmp_path / "converted.png",
        ConvertOptions(mesh=str(low), from_space="object", to_space="tangent", method="mikktspace"),
    )
    direct, converted = _codes(tmp_path / "ts.png"), _codes(tmp_path / "converted.png")
    covered = (_codes(tmp_path / "os.png") != 128).any(axis=2)
    assert covered.sum() > 30_000
    assert np.abs(direct - converted)[covered].max() <= 1


@pytest.mark.parametrize("green", ["opengl", "directx"])
def test_validate_finds_no_error_and_the_green_it_was_baked_in(sphere, tmp_path, green):
    from tangentbake.validate import ValidateOptions, validate_file

    bake_map(
        BAKEMAP / "sphere_low.obj",
        sphere / "high.glb",
        tmp_path / "map.png",
        BakeMapOptions(size=(512, 512), distance="0.1", method="mikktspace", green=green),
    )
    findings = validate_file(str(tmp_path / "map.png"), ValidateOptions(convention=green)).as_dict()["findings"]
    assert not [f for f in findings if f["severity"] == "error"], findings
    (verdict,) = [f for f in findings if f["code"].startswith("NORMALMAP_GREEN")]
    assert verdict["code"] == "NORMALMAP_GREEN_CONVENTION", verdict
    # and the verdict really reads the map: declared the other way, the same map is flipped
    other = "directx" if green == "opengl" else "opengl"
    findings = validate_file(str(tmp_path / "map.png"), ValidateOptions(convention=other)).as_dict()["findings"]
    assert "NORMALMAP_GREEN_FLIPPED" in {f["code"] for f in findings}


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "tangentbake", "bake-map", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=600
    )


def test_the_mesh_out_carries_the_map_and_the_tangents(sphere, tmp_path):
    from helpers import assert_valid_gltf

    done = _cli(
        BAKEMAP / "sphere_low.obj",
        "--high", sphere / "high.glb",
        "-o", tmp_path / "map.png",
        "--size", "128",
        "--distance", "0.1",
        "--method", "exact",
        "--mesh-out", tmp_path / "low.gltf",
        "--json",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["tangents"] == "exact" and summary["mesh_out"] == str(tmp_path / "low.gltf")
    # the shipped schema holds the summary, and --output-format jsonl is the same summary on one line
    from importlib.resources import files

    import jsonschema

    schema = json.loads(files("tangentbake").joinpath("schemas/bake-map-summary.json").read_text(encoding="utf-8"))
    jsonschema.validate(summary, schema)
    again = _cli(BAKEMAP / "sphere_low.obj", "--high", sphere / "high.glb", "-o", tmp_path / "map2.png", "--size", "128",
                 "--distance", "0.1", "--method", "exact", "--output-format", "jsonl", "-q")  # fmt: skip
    assert again.returncode == 0 and again.stdout.count("\n") == 1
    line = json.loads(again.stdout)
    jsonschema.validate(line, schema)
    assert line["texels"] == summary["texels"]
    tree = json.loads((tmp_path / "low.gltf").read_text(encoding="utf-8"))
    (material,) = tree["materials"]
    image = tree["images"][tree["textures"][material["normalTexture"]["index"]]["source"]]
    assert image["uri"] == "map.png"
    assert "TANGENT" in tree["meshes"][0]["primitives"][0]["attributes"]
    assert_valid_gltf(tmp_path / "low.gltf")
    # the tangents written are the ones bake writes with the same method
    from tangentbake.bake.run import bake_file

    bake_file(BAKEMAP / "sphere_low.obj", tmp_path / "baked.glb", _bake_options("exact"))
    np.testing.assert_array_equal(
        load(tmp_path / "low.gltf").primitives[0].tangents, load(tmp_path / "baked.glb").primitives[0].tangents
    )


def _bake_options(method):
    from tangentbake.bake.options import BakeOptions, TangentOptions

    return BakeOptions(tangents=TangentOptions(method=method), overwrite=True, morph_tangents=False)


def test_same_bytes_with_the_numpy_kernels_and_any_thread_count(sphere, tmp_path):
    args = (
        BAKEMAP / "sphere_low.obj",
        "--high",
        sphere / "high.glb",
        "--size",
        "96",
        "--distance",
        "0.1",
        "--samples",
        "4",
        "-q",
    )
    outputs = {}
    for name, env in {"installed": {}, "numpy": {"TANGENTBAKE_NATIVE": "0"}}.items():
        out = tmp_path / f"{name}.png"
        done = subprocess.run(
            [sys.executable, "-m", "tangentbake", "bake-map", *map(str, args), "-o", str(out)],
            capture_output=True,
            text=True,
            env={**os.environ, **env},
            timeout=600,
        )
        assert done.returncode == 0, done.stderr
        outputs[name] = out.read_bytes()
    assert outputs["installed"] == outputs["numpy"]


def test_same_bytes_whatever_the_batches_and_without_the_shading_thread(sphere, tmp_path, monkeypatch):
    """Batches shade in a worker thread while the next is rasterized, one after the other: with
    four samples a texel's sum depends on the order of its additions, and the map is the same
    bytes from one batch, from many, and with the batches shaded on the calling thread."""
    from concurrent.futures import ThreadPoolExecutor

    from tangentbake.bakemap import run

    options = BakeMapOptions(size=(96, 96), distance="0.1", samples=4)
    maps = {}
    for name, batch, threads in (("one batch", 1 << 30, True), ("many", 4096, True), ("no thread", 4096, False)):
        monkeypatch.setattr(run, "BATCH", batch)
        if not threads:

            def refuse(self, *args, **kwargs):
                raise RuntimeError("can't start new thread")

            monkeypatch.setattr(ThreadPoolExecutor, "submit", refuse)
        out = tmp_path / f"{name}.png"
        summary = bake_map(BAKEMAP / "sphere_low.obj", sphere / "high.glb", out, options)
        maps[name] = (out.read_bytes(), summary["texels"])
    assert maps["many"] == maps["one batch"]
    assert maps["no thread"] == maps["one batch"]


def test_misses_keep_the_flat_normal_and_are_counted(sphere, tmp_path):
    # a distance shorter than the bumps: some rays end before reaching HIGH
    summary = bake_map(
        BAKEMAP / "sphere_low.obj",
        sphere / "high.glb",
        tmp_path / "map.png",
        BakeMapOptions(size=(128, 128), distance="0.004", dilate=0),
    )
    t = summary["texels"]
    assert 0 < t["missed"] < t["covered"]
    assert t["missed_share"] == round(t["missed"] / t["covered"], 6)
    x0, y0, x1, y1 = t["missed_box"]
    assert 0 <= x0 <= x1 < 128 and 0 <= y0 <= y1 < 128
    assert any("found no HIGH surface" in w for w in summary["warnings"]) == (t["missed_share"] > 0.01)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--size", "0"], "each side must be"),
        (["--size", "70000x2"], "each side must be"),
        (["--size", "40000", "--max-pixels", "1000000"], "more than --max-pixels"),
        (["--distance", "-1"], "positive distance"),
        (["--distance", "nan"], "positive distance"),
        (["--samples", "3"], "is not one of"),
        (["--depth", "float"], ".png files hold"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(sphere, tmp_path, args, message):
    done = _cli(BAKEMAP / "sphere_low.obj", "--high", sphere / "high.glb", "-o", tmp_path / "map.png", *args)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_bad_inputs_are_one_line_exit_2_and_write_nothing(sphere, tmp_path):
    far = tmp_path / "far"
    far.mkdir()
    high, _ = generate.bumpy_sphere(2_000)
    moved = high.with_(positions=high.positions + 10.0, uvs=None, tangents=None)
    write_asset(Asset(path="far", primitives=[moved]), [moved], far / "far.glb", [{"faces": True, "normals": True}])
    no_uvs = tmp_path / "no_uvs.obj"
    no_uvs.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", encoding="utf-8")
    out = tmp_path / "out"
    out.mkdir()
    cases = [
        ([tmp_path / "missing.obj", "--high", sphere / "high.glb"], "missing.obj"),
        ([BAKEMAP / "sphere_low.obj", "--high", far / "far.glb"], "no ray from LOW reached HIGH"),
        ([no_uvs, "--high", sphere / "high.glb", "--unwrap", "never"], "no_uvs.obj"),
        ([no_uvs, "--high", sphere / "high.glb"], "--mesh-out"),
        ([BAKEMAP / "sphere_low.obj", "--high", sphere / "high.glb", "--cage", BAKEMAP / "bunny_low.obj"], "cage"),
        ([BAKEMAP / "sphere_low.obj", "--high", sphere / "high.glb", "--mesh-out", out / "low.tif"], "must end in .glb or .gltf"),
    ]
    for args, message in cases:
        done = _cli(*args, "-o", out / "map.png", "--size", "64")
        assert done.returncode == 2, (args, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0] and "Traceback" not in done.stderr, (args, done.stderr)
        assert list(out.iterdir()) == [], args


def test_overlapping_uvs_are_refused_above_the_limit(sphere, tmp_path):
    # LOW's UVs squeezed onto one half of the map: every texel there is claimed twice
    low, _ = generate.uv_sphere(64, 32)
    folded = low.uvs.copy()
    folded[:, 0] = np.abs(folded[:, 0] - 0.5) * 2.0
    low = low.with_(uvs=folded, tangents=None)
    write_asset(Asset(path="low", primitives=[low]), [low], tmp_path / "low.glb", [{"faces": True, "normals": True, "uvs": True}])
    with pytest.raises(InputError, match="more than one of LOW's UV triangles"):
        bake_map(tmp_path / "low.glb", sphere / "high.glb", tmp_path / "map.png", BakeMapOptions(size=(64, 64), distance="0.1"))
    assert not (tmp_path / "map.png").exists()


def test_a_cage_bakes_like_the_distance_it_encodes(sphere, tmp_path):
    """A cage at LOW pushed out by d along its normals casts the same rays as --distance d (up to
    the rounding of the cage's points), so the maps agree within a step."""
    low = load(BAKEMAP / "sphere_low.obj").primitives[0]
    cage = low.with_(
        positions=low.positions + 0.1 * low.normals / np.linalg.norm(low.normals, axis=1, keepdims=True), tangents=None
    )
    write_asset(
        Asset(path="cage", primitives=[cage]), [cage], tmp_path / "cage.glb", [{"faces": True, "normals": True, "uvs": True}]
    )
    common = dict(size=(128, 128), method="mikktspace", dilate=0)
    bake_map(BAKEMAP / "sphere_low.obj", sphere / "high.glb", tmp_path / "d.png", BakeMapOptions(distance="0.1", **common))
    summary = bake_map(
        BAKEMAP / "sphere_low.obj",
        sphere / "high.glb",
        tmp_path / "c.png",
        BakeMapOptions(cage=str(tmp_path / "cage.glb"), **common),
    )
    assert summary["cage"] == str(tmp_path / "cage.glb") and summary["distance"] is None
    a, b = _codes(tmp_path / "d.png"), _codes(tmp_path / "c.png")
    assert (np.abs(a - b) <= 1).all(axis=2).mean() >= 0.999


def test_options_are_checked_before_any_work():
    with pytest.raises(OptionsError):
        BakeMapOptions(samples=2)
    with pytest.raises(OptionsError):
        BakeMapOptions(size=(20000, 20000))
    with pytest.raises(OptionsError):
        BakeMapOptions(distance="0")
    for wrong in ({"space": "object"}, {"green": "directx"}):  # glTF's normalTexture is tangent space, OpenGL green
        with pytest.raises(OptionsError, match="--mesh-out"):
            BakeMapOptions(mesh_out="low.glb", **wrong)
    assert BakeMapOptions(size=(20000, 20000), max_pixels=1 << 30).size == (20000, 20000)


def test_the_map_folder_must_exist(sphere, tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        bake_map(BAKEMAP / "sphere_low.obj", sphere / "high.glb", tmp_path / "no" / "map.png", BakeMapOptions(size=(8, 8)))


def _normals_render(path, options, camera_of=None, normal_map=None):
    """The preview's shading normals of ``path`` (and its scene), framed like ``camera_of``'s scene."""
    from tangentbake.preview.render import render_scene
    from tangentbake.preview.scene import build_scene

    scene = build_scene(load(path), options, normal_map=normal_map)
    if camera_of is not None:
        scene.centre, scene.radius = camera_of.centre, camera_of.radius
    return scene, render_scene(scene, options, normals_target=True)


def test_low_with_its_map_renders_like_high_and_other_tangents_do_not(tmp_path):
    """The proof that map and tangents are synced: LOW rendered through preview with the baked
    map and the tangents --mesh-out wrote shades like HIGH (same camera and light) on >= 99% of the
    interior pixels within 2 degrees, for every method; the same map under the tangents of another
    method does not. HIGH is a fine sphere with strongly bumped vertex normals on the sphere itself,
    so no parallax between HIGH and LOW blurs the comparison; LOW's UVs are sheared, where the
    seed method's tangents differ from the others' by 7 to 30 degrees."""
    from scipy import ndimage

    from tangentbake.mesh import Primitive
    from tangentbake.preview.options import PreviewOptions

    directions, faces = generate.icosphere(6)
    high = Primitive(positions=directions, faces=faces, normals=generate.bumpy_sphere_normal(directions, amplitude=0.05))
    write_asset(Asset(path="high", primitives=[high]), [high], tmp_path / "high.glb", [{"faces": True, "normals": True}])
    low, _ = generate.uv_sphere(64, 32)
    sheared = low.uvs.copy()
    sheared[:, 0] = 0.5 * sheared[:, 0] + 0.25 * sheared[:, 1]
    low = low.with_(uvs=sheared, tangents=None)
    write_asset(Asset(path="low", primitives=[low]), [low], tmp_path / "low.glb", [{"faces": True, "normals": True, "uvs": True}])
    for method in ("exact", "mikktspace", "seed"):
        bake_map(
            tmp_path / "low.glb",
            tmp_path / "high.glb",
            tmp_path / f"{method}.png",
            BakeMapOptions(size=(512, 512), distance="0.05", method=method, mesh_out=str(tmp_path / f"{method}.glb")),
        )
    options = PreviewOptions(size=(256, 256), mode="normals")
    high_scene, reference = _normals_render(tmp_path / "high.glb", options)
    view = np.array(options.view) / np.linalg.norm(options.view)

    def agreement(mesh, normal_map=None):
        _, frame = _normals_render(mesh, options, high_scene, normal_map)
        inside = ndimage.binary_erosion(reference.covered & frame.covered, iterations=2) & ((reference.normal @ view) > 0.5)
        angle = np.degrees(np.arccos(np.clip((reference.normal * frame.normal).sum(axis=2), -1.0, 1.0)))[inside]
        assert inside.sum() > 30_000
        return float((angle <= 2.0).mean())

    for method in ("exact", "mikktspace", "seed"):
        assert agreement(tmp_path / f"{method}.glb") >= 0.99, method
    # the exact method's map drawn with the seed method's tangents (and the other way round)
    exact_map = read_image(tmp_path / "exact.png")[..., :3]
    seed_map = read_image(tmp_path / "seed.png")[..., :3]
    assert agreement(tmp_path / "seed.glb", exact_map) < 0.9
    assert agreement(tmp_path / "exact.glb", seed_map) < 0.9


def test_the_mesh_out_names_what_it_carries_from_low(sphere, tmp_path):
    """Damage LOW's file already had and the writer cannot repair (here an image whose bytes are
    no image) is named in the summary's carried list and on stderr, as bake names it."""
    low, _ = generate.uv_sphere(16, 8)
    low = low.with_(tangents=None)
    write_asset(
        Asset(path="low", primitives=[low]), [low], tmp_path / "low.gltf", [{"faces": True, "normals": True, "uvs": True}]
    )
    tree = json.loads((tmp_path / "low.gltf").read_text(encoding="utf-8"))
    tree.update(
        images=[{"uri": "bad.png"}],
        textures=[{"source": 0}],
        materials=[{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
    )
    tree["meshes"][0]["primitives"][0]["material"] = 0
    (tmp_path / "low.gltf").write_text(json.dumps(tree), encoding="utf-8")
    (tmp_path / "bad.png").write_bytes(bytes(16))
    out = tmp_path / "out"
    out.mkdir()
    done = _cli(tmp_path / "low.gltf", "--high", sphere / "high.glb", "-o", out / "n.png", "--size", "32", "--distance", "0.2",
                "--mesh-out", out / "m.gltf", "--json", "-q")  # fmt: skip
    assert done.returncode == 0, done.stderr
    carried = json.loads(done.stdout)["carried"]
    assert [(c["code"], c["pointer"]) for c in carried] == [("IMAGE_UNRECOGNIZED_FORMAT", "/images/0")]
    assert (
        f"tangentbake: carried {carried[0]['severity']}: {out / 'm.gltf'}: IMAGE_UNRECOGNIZED_FORMAT at /images/0" in done.stderr
    )
