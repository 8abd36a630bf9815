"""USD input through usd-core: every UsdGeomMesh with its normals and UV primvars in every
interpolation, GeomSubsets as primitives with their materials, world transforms, the stage's up
axis and units, and left-handed orientation.

The Blender exports in fixtures/FbxUsd/ are checked against their glTF originals; the
interpolations, units, axes and orientation against small stages written here with pxr.
"""

from __future__ import annotations

import numpy as np
import pytest
from scene_checks import (
    AVOCADO_GLTF,
    CUBE_GLTF,
    FIXTURES,
    assert_avocado_scene,
    assert_embedded_map_used,
    assert_fails,
    assert_same_tangents,
    bake,
    mesh_worlds,
    run,
    world_corners,
)

from tangentbake.gltf.reader import read_gltf

AVOCADO_USD = FIXTURES / "FbxUsd" / "Avocado.usdc"
SCENE_USD = FIXTURES / "FbxUsd" / "AvocadoScene.usdc"
CUBE_USD = FIXTURES / "FbxUsd" / "Cube.usda"


@pytest.mark.parametrize(("source", "reference"), [(AVOCADO_USD, AVOCADO_GLTF), (CUBE_USD, CUBE_GLTF)], ids=["Avocado", "Cube"])
def test_mikktspace_bake_of_the_usd_equals_the_bake_of_its_gltf(tmp_path, source, reference):
    """Same tolerance as FBX (p99 0.01 degrees): Blender writes the glTF's float32 values to USD
    unchanged, so only the Z-up stage's axis swap lies between the two."""
    summary = bake(source, tmp_path / "usd.glb", "--method", "mikktspace")
    bake(reference, tmp_path / "gltf.glb", "--method", "mikktspace", "--replace-tangents")
    (baked,), (expected,) = world_corners(tmp_path / "usd.glb"), world_corners(tmp_path / "gltf.glb")
    assert_same_tangents(baked, expected)
    report = summary["primitives"][0]
    assert report["normals"] == "supplied" and "lost" not in report


def test_several_meshes_keep_their_nodes_materials_and_uv_sets(tmp_path):
    out = tmp_path / "scene.glb"
    assert_avocado_scene(SCENE_USD, out)
    assert sorted(n["name"] for n in read_gltf(out).gltf.json["nodes"]) == [
        "/Scene/QuadCube/Avocado/Avocado",
        "/Scene/QuadCube/QuadCube",
    ]


def _stage(path, *, up="Z", meters=0.01, orientation="leftHanded", normals="uniform", translate=(0.0, 0.0, 100.0)):
    """A unit square (as a quad) and a pentagon beside it, in the stage's units, under an Xform
    moved by ``translate``; ``st`` indexed face-varying, ``uv2`` per point; normals as asked."""
    from pxr import Gf, Sdf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up == "Z" else UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, meters)
    xform = UsdGeom.Xform.Define(stage, "/World")
    xform.AddTranslateOp().Set(Gf.Vec3d(*translate))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Shapes")
    points = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (3, 0, 0), (3.3, 1, 0), (2.5, 1.6, 0), (1.7, 1, 0)]
    mesh.GetPointsAttr().Set([Gf.Vec3f(*p) for p in points])
    mesh.GetFaceVertexCountsAttr().Set([4, 5])
    square, pentagon = [0, 1, 2, 3], [4, 5, 6, 7, 8]
    if orientation == "leftHanded":  # the same faces listed clockwise about +Z
        square, pentagon = square[::-1], pentagon[::-1]
    mesh.GetFaceVertexIndicesAttr().Set(square + pentagon)
    mesh.GetOrientationAttr().Set(orientation)
    mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)  # polygons, as DCC exports write them
    api = UsdGeom.PrimvarsAPI(mesh.GetPrim())
    faces = square + pentagon
    st = api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set([Gf.Vec2f(p[0] / 4.0, p[1] / 2.0) for p in points])  # one value per point, indexed per corner
    st.SetIndices(faces)
    uv2 = api.CreatePrimvar("uv2", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    uv2.Set([Gf.Vec2f(p[1] / 2.0, p[0] / 4.0) for p in points])
    if normals == "uniform":
        api.CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.uniform).Set([(0, 0, 1), (0, 0, 1)])
    elif normals == "constant":
        mesh.GetNormalsAttr().Set([(0, 0, 1)])
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.constant)
    elif normals == "short":  # vertex interpolation with too few values
        mesh.GetNormalsAttr().Set([(0, 0, 1)] * 3)
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    stage.GetRootLayer().Save()
    return points


@pytest.mark.parametrize("orientation", ["leftHanded", "rightHanded"])
@pytest.mark.parametrize("normals", ["uniform", "constant"])
def test_units_axes_orientation_and_interpolations(tmp_path, orientation, normals):
    source = tmp_path / "shapes.usda"
    points = np.array(_stage(source, orientation=orientation, normals=normals), dtype=np.float64)
    out = tmp_path / "shapes.glb"
    summary = bake(source, out)
    (report,) = summary["primitives"]
    assert report["normals"] == "supplied" and report["triangles"] == 2 + 3 and "lost" not in report
    asset = read_gltf(out)
    (world,) = mesh_worlds(asset.gltf.json)[0]
    primitive = asset.primitives[0]
    corners = primitive.faces.reshape(-1)
    positions = primitive.positions @ world[:3, :3].T + world[:3, 3]
    # centimetres, Z up, moved 100 up: glTF (x, z, -y) / 100 + (0, 1, 0)
    expected = np.column_stack([points[:, 0], points[:, 2], -points[:, 1]]) / 100.0 + [0.0, 1.0, 0.0]
    distance = np.abs(positions[:, None, :] - expected[None]).max(axis=2)
    assert distance.min(axis=1).max() < 1e-9
    point = distance.argmin(axis=1)
    # every triangle is counter-clockwise about its normal (+Z in USD, +Y in glTF)
    p = positions[primitive.faces]
    up = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (up[:, 1] > 0).all() and np.allclose(up[:, [0, 2]], 0.0)
    normals_world = primitive.normals @ np.linalg.inv(world[:3, :3])
    np.testing.assert_allclose(
        normals_world / np.linalg.norm(normals_world, axis=1, keepdims=True), [[0, 1, 0]] * len(positions), atol=1e-12
    )
    # st and uv2, v flipped to glTF's convention
    np.testing.assert_allclose(primitive.uvs, np.column_stack([points[point, 0] / 4, 1 - points[point, 1] / 2]), atol=1e-7)
    tree = asset.gltf.json
    uv2 = read_gltf(out).gltf  # the second set as written
    from tangentbake.gltf.document import read_accessor

    second = read_accessor(uv2, tree["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_1"])
    np.testing.assert_allclose(second, np.column_stack([points[point, 1] / 2, 1 - points[point, 0] / 4]), atol=1e-7)
    assert len(np.unique(corners)) == primitive.vertex_count


def test_normals_that_do_not_fit_their_interpolation_are_reported_and_computed(tmp_path):
    source = tmp_path / "short.usda"
    _stage(source, normals="short", orientation="rightHanded")
    (report,) = bake(source, tmp_path / "out.glb")["primitives"]
    assert report["normals"] == "computed"
    assert report["lost"] == ["normals (3 values for vertex interpolation, which needs 9; computed)"]


def test_y_up_metres_stage_is_placed_as_it_is(tmp_path):
    source = tmp_path / "y.usda"
    _stage(source, up="Y", meters=1.0, orientation="rightHanded", translate=(1.0, 2.0, 3.0))
    tree = read_gltf(bake(source, tmp_path / "y.glb") and tmp_path / "y.glb").gltf.json
    (world,) = mesh_worlds(tree)[0]
    np.testing.assert_array_equal(world, [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])


def test_damaged_usd_is_one_line_and_no_output(tmp_path):
    text = tmp_path / "broken.usda"
    text.write_text('#usda 1.0\ndef Mesh "m" {\n    point3f[] points = [(0, 0, 0), (1, 0\n')
    assert_fails(tmp_path, text, "cannot parse USD: ")
    binary = tmp_path / "broken.usdc"
    binary.write_bytes(AVOCADO_USD.read_bytes()[:5000])
    assert_fails(tmp_path, binary, "cannot parse USD: ")
    garbage = tmp_path / "garbage.usd"
    garbage.write_bytes(bytes(range(256)) * 16)
    assert_fails(tmp_path, garbage, "cannot parse USD: ")


def test_usd_faces_outside_the_points_are_one_line(tmp_path):
    source = tmp_path / "bad.usda"
    source.write_text(
        '#usda 1.0\ndef Mesh "m" {\n    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]\n'
        "    int[] faceVertexCounts = [3]\n    int[] faceVertexIndices = [0, 1, 7]\n}\n"
    )
    assert_fails(tmp_path, source, "prim /m: faceVertexIndices outside its 3 points")


def test_without_usd_core_the_error_names_the_extra(tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *args: None if name == "pxr" else real(name, *args))
    out = tmp_path / "out.glb"
    result = run(CUBE_USD, "-o", out)
    assert result.exit_code == 2
    assert result.stderr == (
        "tangentbake: error: reading USD files needs the package 'usd-core' — pip install 'tangentbake[usd]'\n"
    )
    assert result.stdout == "" and not out.exists()


@pytest.mark.parametrize("mirror", [1.0, -1.0], ids=["sheared", "sheared-and-mirrored"])
def test_a_sheared_world_transform_is_applied_to_the_vertices(tmp_path, mirror):
    """A non-uniform scale above a rotation shears: no glTF node matrix can hold that, so the
    vertices carry it (normals by the inverse transpose), and a mirror also reverses the winding
    so front faces stay in front."""
    from pxr import Gf, Usd, UsdGeom

    source = tmp_path / "sheared.usda"
    stage = Usd.Stage.CreateNew(str(source))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)  # unauthored, USD means centimetres
    parent = UsdGeom.Xform.Define(stage, "/Parent")
    parent.AddScaleOp().Set(Gf.Vec3f(2.0 * mirror, 1.0, 1.0))
    child = UsdGeom.Xform.Define(stage, "/Parent/Child")
    child.AddRotateZOp().Set(30.0)
    mesh = UsdGeom.Mesh.Define(stage, "/Parent/Child/Square")
    mesh.GetPointsAttr().Set([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)])
    mesh.GetFaceVertexCountsAttr().Set([4])
    mesh.GetFaceVertexIndicesAttr().Set([0, 1, 2, 3])
    mesh.GetNormalsAttr().Set([(0, 0, 1)])
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.constant)
    mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    stage.GetRootLayer().Save()
    out = tmp_path / "sheared.glb"
    bake(source, out)  # validator-clean: no non-TRS matrix written
    asset = read_gltf(out)
    assert "matrix" not in asset.gltf.json["nodes"][0]
    primitive = asset.primitives[0]
    angle = np.radians(30.0)
    rotate = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    world = np.diag([2.0 * mirror, 1.0, 1.0]) @ rotate
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64) @ world.T
    distance = np.abs(primitive.positions[:, None, :] - square[None]).max(axis=2)
    assert distance.min(axis=1).max() < 1e-6 and primitive.vertex_count == 4
    # the normal stays +Z (the square lies in z = 0), and every triangle winds counter-clockwise about it
    np.testing.assert_allclose(primitive.normals, [[0, 0, 1]] * 4, atol=1e-12)
    p = primitive.positions[primitive.faces]
    assert (np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] > 0).all()


def test_world_matrices_are_composed_from_the_ops_as_usd_composes_them(tmp_path):
    """Every xformOp type, inverse (pivot) ops and resetXformStack, against UsdGeom.XformCache.
    tangentbake composes them itself, with fpmath's sine and cosine, so the node matrices do not
    depend on the machine's libm."""
    from pxr import Gf, Usd, UsdGeom

    from tangentbake.ingest.usd import world_matrix

    source = tmp_path / "ops.usda"
    stage = Usd.Stage.CreateNew(str(source))
    top = UsdGeom.Xform.Define(stage, "/Top")
    top.AddTranslateOp().Set(Gf.Vec3d(1.0, -2.0, 0.5))
    top.AddRotateZYXOp().Set(Gf.Vec3f(10.0, 20.0, 30.0))
    top.AddScaleOp().Set(Gf.Vec3f(1.0, 2.0, 0.5))
    middle = UsdGeom.Xform.Define(stage, "/Top/Middle")
    pivot = middle.AddTranslateOp(opSuffix="pivot")
    pivot.Set(Gf.Vec3d(0.3, 0.2, 0.1))
    # double precision: a float quaternion is unit only to float precision, and USD uses it as unit
    middle.AddOrientOp(precision=UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(0.9, 0.1, 0.3, -0.2).GetNormalized())
    middle.AddRotateXOp().Set(-45.0)
    middle.AddTranslateXOp().Set(0.25)
    middle.AddScaleYOp().Set(3.0)
    middle.AddTranslateOp(opSuffix="pivot", isInverseOp=True)
    reset = UsdGeom.Xform.Define(stage, "/Top/Middle/Reset")
    reset.SetResetXformStack(True)
    reset.AddTransformOp().Set(Gf.Matrix4d(2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 5, 6, 7, 1))
    for parent in ("/Top/Middle", "/Top/Middle/Reset"):
        mesh = UsdGeom.Mesh.Define(stage, parent + "/Tri")
        mesh.AddRotateYXZOp().Set(Gf.Vec3f(5.0, 15.0, 25.0))
        mesh.GetPointsAttr().Set([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
        mesh.GetFaceVertexCountsAttr().Set([3])
        mesh.GetFaceVertexIndicesAttr().Set([0, 1, 2])
    stage.GetRootLayer().Save()
    from tangentbake.ingest.load import run_reader

    _, data = run_reader(str(source), "usd", "TANGENTBAKE_USD_TIMEOUT")
    cache = UsdGeom.XformCache(Usd.TimeCode.EarliestTime())
    for mesh in data["meshes"]:
        expected = np.array(cache.GetLocalToWorldTransform(stage.GetPrimAtPath(mesh["path"]))).T
        np.testing.assert_allclose(world_matrix(mesh["xforms"]), expected, rtol=0, atol=1e-12)
    assert len(data["meshes"]) == 2


def test_a_normal_map_inside_a_usdz_is_embedded(tmp_path):
    import base64
    import json
    import shutil

    from pxr import Sdf, UsdUtils

    for name in ("Avocado.usdc", "Avocado_normal.png"):
        shutil.copy(FIXTURES / "FbxUsd" / name, tmp_path / name)
    package = tmp_path / "Avocado.usdz"
    UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(tmp_path / "Avocado.usdc")), str(package))
    (tmp_path / "Avocado_normal.png").unlink()  # only the copy inside the package is left
    assert_embedded_map_used(package, tmp_path / "out.glb")
    png = (FIXTURES / "FbxUsd" / "Avocado_normal.png").read_bytes()
    bake(package, tmp_path / "out.gltf")
    (image,) = json.loads((tmp_path / "out.gltf").read_text())["images"]
    assert base64.b64decode(image["uri"].removeprefix("data:image/png;base64,")) == png


def test_holes_are_left_out_and_a_subdivision_surface_is_reported(tmp_path):
    """holeIndices drop their faces; USD's default subdivision scheme (catmullClark, unauthored
    here) means the file describes a smooth surface, of which the control mesh is baked."""
    source = tmp_path / "holes.usda"
    source.write_text(
        '#usda 1.0\n(\n    metersPerUnit = 1\n    upAxis = "Y"\n)\ndef Mesh "m" {\n'
        "    point3f[] points = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)]\n"
        "    int[] faceVertexCounts = [4, 4]\n    int[] faceVertexIndices = [0, 1, 2, 3, 1, 4, 5, 2]\n"
        "    int[] holeIndices = [1]\n"
        '    texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1), (2, 0), (2, 1)] (interpolation = "vertex")\n}\n'
    )
    summary = bake(source, tmp_path / "out.glb")
    (report,) = summary["primitives"]
    assert report["triangles"] == 2
    assert report["lost"] == ["subdivision (catmullClark): the control mesh is baked"]
    primitive = read_gltf(tmp_path / "out.glb").primitives[0]
    assert primitive.positions[:, 0].max() == 1.0  # the second quad (x up to 2) is the hole


def test_a_stage_without_meshes_is_one_line(tmp_path):
    source = tmp_path / "empty.usda"
    source.write_text('#usda 1.0\ndef Xform "nothing" {\n}\n')
    assert_fails(tmp_path, source, "no triangles")


@pytest.mark.parametrize("source", [SCENE_USD, FIXTURES / "FbxUsd" / "AvocadoScene.fbx"], ids=["usd", "fbx"])
def test_same_bytes_without_the_compiled_kernels_and_numpy_simd(tmp_path, source):
    import os
    import subprocess
    import sys

    from helpers import simd_off_value

    bake(source, tmp_path / "here.glb")
    env = {**os.environ, "TANGENTBAKE_NATIVE": "0", "NPY_DISABLE_CPU_FEATURES": simd_off_value()}
    command = [sys.executable, "-m", "tangentbake", "bake", str(source), "-o", str(tmp_path / "there.glb"), "-q"]
    subprocess.run(command, env=env, check=True, capture_output=True, timeout=300)
    assert (tmp_path / "here.glb").read_bytes() == (tmp_path / "there.glb").read_bytes()


def test_every_packaged_normal_map_of_a_stage_is_read(tmp_path, monkeypatch):
    """Two materials with normal maps inside the package: each gets its own image."""
    from tangentbake.ingest import usd

    monkeypatch.setattr(usd, "packaged_image", lambda path, authored, resolved: (f"image of {authored}".encode(), None))
    quad = {
        "path": "/quad",
        "name": "quad",
        "points": np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64),
        "counts": np.array([4]),
        "indices": np.array([0, 1, 2, 3]),
        "normals": None,
        "uv_sets": [],
        "subsets": [],
        "world": np.eye(4),
        "xforms": [],
        "left_handed": False,
        "holes": None,
        "subdivision": "none",
    }
    materials = {
        f"/{name}": {"name": name, "normal": (f"{name}.png", f"pack.usdz[{name}.png]"), "varname": None, "packaged": True}
        for name in ("a", "b")
    }
    data = {
        "up": "Y",
        "meters": 1.0,
        "materials": materials,
        "meshes": [{**quad, "material": "/a"}, {**quad, "path": "/q2", "material": "/b"}],
    }
    asset = usd._asset(str(tmp_path / "pack.usdz"), data)
    images = [material.normal_image for material in asset.scene.materials]
    assert images == [b"image of a.png", b"image of b.png"]
