"""Preview goldens, compared exactly: every pixel code, and the PNG file's bytes.

The project promises the same PNG bytes on every machine (docs/reproducibility.md), so no
golden here has a tolerance. There are two kinds:

* Independent goldens (``test_render_matches_independent_reference``): tiny scenes built by this
  file, whose expected images are computed here by a ray caster written from the formulas of
  docs/preview.md (camera, one sample at each pixel centre, the MikkTSpace pixel rule,
  Blinn-Phong, the sRGB curve), sharing no code with the renderer. A flat plane lit head-on, a
  tilted plane (perspective-correct UVs and a varying highlight) and two normal-mapped quads of
  opposite handedness. These are right by construction, not by inspection.
* Regression goldens (``test_render_matches_regression_golden``): the renderer's own output for
  bundled assets (the Cube in every debug view, the AnisotropyRotationTest, the Avocado),
  stored in fixtures/golden/preview/ by tests/tools/make_preview_goldens.py and checked by a
  person when made. They catch any change, but they can only say "as before".

Why the independent comparison can be exact although the reference's float64 arithmetic is not
the renderer's (another order of operations, Python's math.pow and math.tan instead of
tangentbake.fpmath): the two agree to about 1e-12, not bit for bit, so before comparing, the
test asserts that every expected value lies at least CODE_MARGIN of an 8-bit step from a
rounding boundary (and every UV at least that far from an integer, where frac jumps), and every
pixel centre at least EDGE_MARGIN (barycentric) from every triangle edge. A difference a
million times larger than the disagreement could then still not change one code, so "equal"
is the right predicate. Should a scene ever fail those margins, change the scene, not the
margins.

Division of labour with tests/test_preview_bytes.py: that file renders other scenes under three
settings in one run (as installed, numpy's SIMD kernels and BLAS's and libm's wide variants off,
the numpy twins of the compiled kernels) and compares them with each other, including the
--verify heat map, the EXR and the JSON summary; it stores nothing. This file compares against
stored or independently computed images under whatever settings it runs in; .ci/run runs it
again with numpy's SIMD kernels off.
"""

from __future__ import annotations

import base64
import json
import math
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

from tangentbake.io.images import AtomicOutputs
from tangentbake.preview import render_preview
from tangentbake.preview.scene import PreviewOptions

sys.path.insert(0, str(ROOT / "tests" / "tools"))
from make_preview_goldens import CASES, golden_path, pixel_codes, render  # noqa: E402

CODE_MARGIN = 1e-6  # of one 8-bit step
EDGE_MARGIN = 1e-9  # barycentric

# --------------------------------------------------------------------------- regression goldens


@pytest.mark.parametrize("source, name, mode", CASES, ids=[f"{n}-{m}" for _, n, m in CASES])
def test_render_matches_regression_golden(tmp_path, source, name, mode):
    out = tmp_path / "out.png"
    render(source, mode, out)
    golden = golden_path(name, mode)
    got, want = pixel_codes(out), pixel_codes(golden)
    assert got.shape == want.shape
    differ = np.any(got != want, axis=2)
    if differ.any():
        first = tuple(int(i) for i in np.argwhere(differ)[0])
        steps = int(np.abs(got.astype(int) - want.astype(int)).max())
        pytest.fail(
            f"{golden.name}: {int(differ.sum())} pixel(s) differ, by up to {steps} step(s), the first at (row, col) {first}"
        )
    # Same pixels: then the file must be the same too, or the PNG encoder (OpenImageIO's, with
    # its libpng and zlib) now writes other bytes for them, which breaks the promise as well.
    assert out.read_bytes() == golden.read_bytes(), f"{golden.name}: same pixels, different PNG bytes (the PNG encoder changed)"


# --------------------------------------------------------------------------- independent goldens

SIZE = (64, 48)  # not square, and not a whole number of 32-pixel tiles high


# The tilted plane's rotation: about x by atan2(−4, 3) (−53.1°), then about y by atan2(5, 12)
# (22.6°), both from Pythagorean triples and composed in exact fractions, so the scene's float32
# positions are the same on every machine (no libm, no BLAS).
_RX = ((1, 0, 0), (0, Fraction(3, 5), Fraction(4, 5)), (0, Fraction(-4, 5), Fraction(3, 5)))
_RY = ((Fraction(12, 13), 0, Fraction(5, 13)), (0, 1, 0), (Fraction(-5, 13), 0, Fraction(12, 13)))
TILT = tuple(tuple(sum(_RY[i][k] * _RX[k][j] for k in range(3)) for j in range(3)) for i in range(3))


def _turned(turn, vectors) -> np.ndarray:
    """Rows of ``vectors`` (exact decimals) through the matrix ``turn``, exactly, then rounded."""
    rows = [[Fraction(str(x)) for x in v] for v in vectors]
    return np.array([[float(sum(turn[i][k] * v[k] for k in range(3))) for i in range(3)] for v in rows])


def quad(x0, x1, y0, y1, uv=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)), turn=None, w=1.0) -> dict:
    """A rectangle in the z = 0 plane facing +z (corners counter-clockwise from (x0, y0)),
    optionally turned by the exact rotation ``turn``. Stored as float32, as the file holds it."""
    corners = [(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)]
    normal, tangent = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    if turn is not None:
        corners = _turned(turn, corners)
        normal, tangent = _turned(turn, [(0, 0, 1), (1, 0, 0)])
    return {
        "position": np.array(corners, dtype=np.float32),
        "normal": np.tile(normal, (4, 1)).astype(np.float32),
        "tangent": np.tile(np.append(tangent, w), (4, 1)).astype(np.float32),
        "uv": np.array(uv, dtype=np.float32),
    }


NORMAL_CODES = (170, 90, 220)  # one tangent-space normal, tilted in x and y

SCENES = {
    # Head-on: n·L = 1 everywhere; without a highlight every covered pixel has one colour,
    # round(255·srgb(0.7·base)) — the one number of this file a person can check by hand.
    "plane-head-on-diffuse": {
        "quads": [quad(-1.0, 1.0, -0.61, 0.61)],
        "options": {"view": (0.0, 0.0, 1.0), "light": (0.0, 0.0, 1.0), "ks": 0.0},
    },
    "plane-head-on-shaded": {
        "quads": [quad(-1.0, 1.0, -0.61, 0.61)],
        "options": {"view": (0.0, 0.0, 1.0), "light": (0.0, 0.0, 1.0)},
    },
    # Tilted away from the eye, so w varies over the plane: UVs only come out right with
    # perspective correction; UVs past 1 test frac.
    "plane-tilted-uv": {
        "quads": [quad(-1.0, 1.0, -0.7, 0.7, uv=((-0.3, 0.1), (1.7, 0.1), (1.7, 1.3), (-0.3, 1.3)), turn=TILT)],
        "options": {"view": (0.2, 0.1, 1.0), "fov": 50.0, "mode": "uv"},
    },
    "plane-tilted-shaded": {
        "quads": [quad(-1.0, 1.0, -0.7, 0.7, turn=TILT)],
        "options": {"view": (0.2, 0.1, 1.0), "fov": 50.0, "light": (0.2, 1.0, -0.1)},  # near the mirror direction
    },
    # Two quads with one normal map, the right one mirrored (w = −1): B = w·cross(N, T) flips.
    "quads-handedness-normals": {
        "quads": [quad(-1.0, -0.13, -0.55, 0.55), quad(0.13, 1.0, -0.55, 0.55, w=-1.0)],
        "normal_map": NORMAL_CODES,
        "options": {"view": (0.0, 0.0, 1.0), "mode": "normals"},
    },
    "quads-handedness-shaded": {
        "quads": [quad(-1.0, -0.13, -0.55, 0.55), quad(0.13, 1.0, -0.55, 0.55, w=-1.0)],
        "normal_map": NORMAL_CODES,
        "options": {"view": (0.0, 0.0, 1.0), "light": (0.2, 0.5, 1.0)},
    },
}
BASE_FACTOR = (0.8, 0.5, 0.2)


def write_scene(folder: Path, scene: dict) -> Path:
    """The quads as one glTF primitive (float32 attributes, uint16 indices, an embedded buffer),
    with a material of BASE_FACTOR and, if asked, a uniform 4×4 normal-map PNG beside it."""
    quads = scene["quads"]
    attributes = {name: np.concatenate([q[name] for q in quads]) for name in ("position", "normal", "tangent", "uv")}
    faces = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]]) + 4 * i for i in range(len(quads))]).astype("<u2")
    blob, views, accessors = b"", [], []
    for name, kind in (("position", "VEC3"), ("normal", "VEC3"), ("tangent", "VEC4"), ("uv", "VEC2")):
        data = attributes[name].astype("<f4")
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": data.nbytes})
        accessor = {"bufferView": len(views) - 1, "componentType": 5126, "count": len(data), "type": kind}
        if name == "position":
            accessor.update(min=data.min(axis=0).tolist(), max=data.max(axis=0).tolist())
        accessors.append(accessor)
        blob += data.tobytes()
    views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": faces.nbytes})
    accessors.append({"bufferView": len(views) - 1, "componentType": 5123, "count": faces.size, "type": "SCALAR"})
    blob += faces.tobytes()
    material = {"pbrMetallicRoughness": {"baseColorFactor": [*BASE_FACTOR, 1.0]}}
    tree = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [
            {
                "primitives": [
                    {
                        "attributes": {"POSITION": 0, "NORMAL": 1, "TANGENT": 2, "TEXCOORD_0": 3},
                        "indices": 4,
                        "material": 0,
                    }
                ]
            }
        ],
        "materials": [material],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
    }
    if "normal_map" in scene:
        pixels = np.zeros((4, 4, 3), dtype=np.uint8)
        pixels[...] = scene["normal_map"]
        outputs = AtomicOutputs()
        outputs.add(folder / "normal.png", pixels)
        outputs.commit()
        material["normalTexture"] = {"index": 0}
        tree["textures"] = [{"source": 0}]
        tree["images"] = [{"uri": "normal.png"}]
    path = folder / "scene.gltf"
    path.write_text(json.dumps(tree))
    return path


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(axis=-1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.sqrt(_dot(v, v))[..., None]


def _codes(values: np.ndarray, what: str) -> np.ndarray:
    """round(255·values) after asserting no value is near a rounding boundary."""
    scaled = 255.0 * np.clip(values, 0.0, 1.0)
    distance = np.abs(scaled - np.floor(scaled) - 0.5)
    assert distance.min() >= CODE_MARGIN, f"{what}: a pixel is {distance.min():.1e} of a step from rounding the other way"
    return np.round(scaled).astype(np.uint8)


def _srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    curve = np.array([1.055 * math.pow(x, 1.0 / 2.4) - 0.055 for x in c.ravel()]).reshape(c.shape)
    return np.where(c <= 0.0031308, 12.92 * c, curve)


def reference_render(scene: dict, options: PreviewOptions) -> np.ndarray:
    """(height, width, 3) uint8: the scene ray cast at each pixel centre, from docs/preview.md."""
    quads = scene["quads"]
    position = np.concatenate([q["position"] for q in quads]).astype(np.float64)
    normal = np.concatenate([q["normal"] for q in quads]).astype(np.float64)
    tangent = np.concatenate([q["tangent"] for q in quads]).astype(np.float64)
    uv = np.concatenate([q["uv"] for q in quads]).astype(np.float64)
    triangles = [(4 * i, 4 * i + a, 4 * i + b) for i in range(len(quads)) for a, b in ((1, 2), (2, 3))]

    # Camera: looks at the bounding-box centre c from R / sin(fov/2) along --view, +Y up.
    centre = 0.5 * (position.min(axis=0) + position.max(axis=0))
    radius = np.sqrt(_dot(position - centre, position - centre)).max()
    half = math.radians(options.fov) / 2.0
    eye = centre + radius / math.sin(half) * _unit(np.array(options.view, dtype=np.float64))
    forward = _unit(centre - eye)
    side = _unit(_cross(forward, np.array([0.0, 1.0, 0.0])))
    up = _cross(side, forward)
    width, height = options.size
    sx = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * math.tan(half) * width / height
    sy = (1.0 - (np.arange(height) + 0.5) / height * 2.0) * math.tan(half)
    ray = forward + sx[None, :, None] * side + sy[:, None, None] * up  # (height, width, 3)

    # Ray against each triangle (Möller–Trumbore): barycentrics of the hit.
    hit = np.full((height, width), -1)
    weights = np.zeros((height, width, 3))
    distance = np.full((height, width), np.inf)
    for index, corners in enumerate(triangles):
        p0, p1, p2 = position[list(corners)]
        e1, e2 = p1 - p0, p2 - p0
        pvec = _cross(ray, e2)
        det = _dot(pvec, e1)
        offset = eye - p0
        b1 = _dot(pvec, offset) / det
        qvec = _cross(offset, e1)
        b2 = _dot(ray, qvec) / det
        along = _dot(qvec, e2) / det
        b = np.stack([1.0 - b1 - b2, b1, b2], axis=-1)
        nearest = b.min(axis=-1)
        assert np.abs(nearest).min() >= EDGE_MARGIN, f"triangle {index}: a pixel centre is on an edge"
        inside = (nearest > 0.0) & (along > 0.0)
        assert not (inside & (hit >= 0)).any(), "the scene's triangles overlap on screen"
        hit[inside], weights[inside], distance[inside] = index, b[inside], along[inside]

    covered = hit >= 0
    corner = np.array(triangles)[hit[covered]]  # (k, 3) vertex indices
    w = weights[covered][:, :, None]

    def at_hit(values):
        return (values[corner] * w).sum(axis=1)

    n_vertex, t_vertex = at_hit(normal), at_hit(tangent)
    if "normal_map" in scene:
        # Textures are decoded in float64 and stored in float32 (docs/preview.md).
        texel = np.array([np.float32(c / 255.0) for c in scene["normal_map"]], dtype=np.float64)
        t = 2.0 * texel - 1.0
        bitangent = t_vertex[:, 3:4] * _cross(n_vertex, t_vertex[:, :3])
        n = _unit(t[0] * t_vertex[:, :3] + t[1] * bitangent + t[2] * n_vertex)
    else:
        n = _unit(n_vertex)

    image = np.zeros((height, width, 3))
    if options.mode == "uv":
        u = at_hit(uv)
        fraction = np.abs(u - np.round(u))
        assert fraction.min() >= CODE_MARGIN / 255.0, "a pixel's UV is on an integer, where frac jumps"
        image[covered, :2] = u - np.floor(u)
        return _codes(image, "uv")
    if options.mode == "normals":
        image[covered] = 0.5 + 0.5 * n
        return _codes(image, "normals")
    assert options.mode == "shaded" and options.shininess == 32.0
    light = _unit(np.array(options.light, dtype=np.float64))
    n_dot_l = _dot(n, light)
    point = eye + distance[covered][:, None] * ray[covered]
    halfway = _unit(_unit(eye - point) + light)
    highlight = np.maximum(_dot(n, halfway), 0.0)
    for _ in range(5):  # the 32nd power by squaring
        highlight = highlight * highlight
    specular = np.where(n_dot_l > 0.0, highlight, 0.0)
    base = np.array(BASE_FACTOR)
    image[covered] = base * (options.ka + options.kd * np.maximum(n_dot_l, 0.0))[:, None] + (options.ks * specular)[:, None]
    return _codes(_srgb(image), "shaded")


@pytest.mark.parametrize("name", list(SCENES))
def test_render_matches_independent_reference(tmp_path, name):
    scene = SCENES[name]
    options = PreviewOptions(size=SIZE, tile=32, **scene["options"])
    want = reference_render(scene, options)
    covered = want.any(axis=2)
    # The scene is in view, not cut by the border, and not a speck.
    assert 0.15 < covered.mean() < 0.9 and not (
        covered[0].any() or covered[-1].any() or covered[:, 0].any() or covered[:, -1].any()
    )
    out = tmp_path / "render.png"
    render_preview(write_scene(tmp_path, scene), out, options)
    got = pixel_codes(out)
    assert got.shape == want.shape
    differ = np.any(got != want, axis=2)
    if differ.any():
        first = tuple(int(i) for i in np.argwhere(differ)[0])
        pytest.fail(
            f"{name}: {int(differ.sum())} pixel(s) differ from the reference, the first at (row, col) {first}: "
            f"rendered {got[first].tolist()}, expected {want[first].tolist()}"
        )
    # And the file is exactly the PNG the project's writer makes of those codes: no other
    # chunks, no other encoding.
    expected_file = AtomicOutputs()
    expected_file.add(tmp_path / "expected.png", want)
    expected_file.commit()
    assert out.read_bytes() == (tmp_path / "expected.png").read_bytes()


def test_head_on_diffuse_plane_is_one_colour():
    """The simplest independent golden, by hand: 0.7 × (0.8, 0.5, 0.2) = (0.56, 0.35, 0.14)
    linear is sRGB 1.055·c^(1/2.4) − 0.055 = (0.7736, 0.6262, 0.4100), codes (197, 160, 105), on
    black."""
    scene = SCENES["plane-head-on-diffuse"]
    image = reference_render(scene, PreviewOptions(size=SIZE, tile=32, **scene["options"]))
    colours = {tuple(c) for c in image.reshape(-1, 3).tolist()}
    assert colours == {(0, 0, 0), (197, 160, 105)}
