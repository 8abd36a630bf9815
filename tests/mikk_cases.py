"""The meshes MikkTSpace agreement is measured on, built deterministically.

Each case returns (positions, normals, uvs, faces) as float64 values that are exactly
representable in float32 (the reference reads float32), UVs in the glTF convention. The normals
are as a file gives them (not renormalized): the reference welds on them, and so does a bake
(tangentbake normalizes them afterwards; the tests pass both, as the pipeline does).

Real models whose input takes long to build (the bunny needs an unwrap) are stored with their
golden: fixtures/golden/mikktspace/<name>.npz holds the input arrays next to the reference's
output.
"""

from __future__ import annotations

import numpy as np
from helpers import FIXTURES

from tangentbake import generate
from tangentbake.arrays import cross, dot, unit


def _f32(*arrays):
    return [np.asarray(a, dtype=np.float32).astype(np.float64) for a in arrays]


def _unit(v):
    return unit(v)


def _generated(name):
    if name == "sphere":
        p, _ = generate.uv_sphere(48, 24)
        uvs = p.uvs
    elif name == "torus":
        p, _ = generate.torus(48, 24)
        uvs = p.uvs
    elif name == "u_mirrored_sphere":
        p, _ = generate.uv_sphere(48, 24)
        uvs = p.uvs.copy()
        uvs[:, 0] = np.abs(2.0 * uvs[:, 0] - 1.0)  # both halves share the u = 0.5 seam column
    elif name == "zero_uv_torus":
        p, _ = generate.torus(32, 16)
        uvs = p.uvs.copy()
        rng = np.random.default_rng(7)
        for face in p.faces[rng.choice(len(p.faces), 60, replace=False)]:
            uvs[face] = uvs[face[0]]  # collapse the triangle's UVs to a point
    elif name.startswith("random_hull"):
        from scipy.spatial import ConvexHull

        seed = int(name.rsplit("_", 1)[1])
        rng = np.random.default_rng(seed)
        # points inside the unit ball (uniform draws only: exact on every machine), on the sphere
        cube = rng.uniform(-1.0, 1.0, size=(4000, 3))
        points = _unit(cube[(dot(cube, cube) <= 1.0) & (dot(cube, cube) > 1e-4)][:400])
        faces = ConvexHull(points).simplices.astype(np.int64)
        normal = cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
        outward = dot(normal, points[faces[:, 0]] + points[faces[:, 1]] + points[faces[:, 2]]) > 0
        faces[~outward] = faces[~outward][:, ::-1]
        uvs = rng.uniform(size=(400, 2))  # random UVs: mirrored and stretched triangles everywhere
        positions, normals, uvs = _f32(points, points, uvs)
        return positions, normals, uvs, faces
    else:
        raise KeyError(name)
    positions, normals, uvs = _f32(p.positions, p.normals, uvs)
    return positions, normals, uvs, p.faces


def _asset(name):
    path = {
        "NormalTangentTest": "NormalTangentTest/NormalTangentTest.glb",
        "Avocado": "Avocado/Avocado.gltf",
        "Cube": "Cube/Cube.gltf",
        "BoxWithSpaces": "BoxWithSpaces/Box With Spaces.gltf",
        "AnisotropyRotationTest": "AnisotropyRotationTest/AnisotropyRotationTest.glb",
        "Spot": "Spot/spot_triangulated.obj",
    }[name.split(":")[0]]
    index = int(name.split(":")[1]) if ":" in name else 0
    return prepared_input(FIXTURES / path, index, "never")


def prepared_input(path, index, unwrap):
    """(positions, normals as given, uvs, faces) of primitive ``index`` after ingest.prepare."""
    from tangentbake import ingest
    from tangentbake.options import IngestOptions

    primitive = ingest.prepare(ingest.load(path).primitives[index], IngestOptions(unwrap=unwrap))
    given = primitive.normals if primitive.weld_normals is None else primitive.weld_normals
    positions, normals, uvs = _f32(primitive.positions, given, primitive.uvs)
    return positions, normals, uvs, primitive.faces


STORED_SOURCES = {"StanfordBunny": ("StanfordBunny/stanford-bunny.obj", 0, "auto")}


def _stored(name):
    data = np.load(FIXTURES / "golden" / "mikktspace" / f"{name}.npz")
    return (
        data["positions"].astype(np.float64),
        data["normals"].astype(np.float64),
        data["uvs"].astype(np.float64),
        data["faces"].astype(np.int64),
    )


GENERATED = ["sphere", "torus", "u_mirrored_sphere", "zero_uv_torus", "random_hull_1", "random_hull_2", "random_hull_3"]
ASSETS = ["NormalTangentTest", "Avocado", "Cube", "BoxWithSpaces", "AnisotropyRotationTest:0", "AnisotropyRotationTest:5", "Spot"]
STORED = list(STORED_SOURCES)
CASES = GENERATED + ASSETS + STORED


def build(name):
    if name in STORED:
        return _stored(name)
    return _generated(name) if name in GENERATED else _asset(name)
