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

from tangentbake.arrays import cross, dot, unit
from tangentbake.bench import generate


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
    from tangentbake.bake.options import IngestOptions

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


def _seam_sliver():
    """The smallest mirror-seam case where the order of the reference's groups decides a w.

    A UV layout mirrored about x = 0 (u = 0.5 + |x| / 2): left triangles are orientation-reversing
    (w = -1), right ones preserving (w = +1). In order: a left triangle; a zero-UV-area left
    triangle sharing an edge with it at the sliver's left corner; the sliver (one corner left,
    two right; its left corner and first right corner are mirror images, so they share one UV);
    a right triangle sharing the sliver's two right corners. The left group fills itself through
    the second triangle into the sliver's first corner before the right group exists; the right
    group then finds the sliver taken by w = -1 and cannot enter it.
    """
    xy = np.array([[-0.25, 0.0], [0.25, 0.0], [0.5, 1.0], [1.0, 0.0], [-0.5, 1.0], [-1.0, 0.0]])
    positions = np.concatenate([xy, np.zeros((6, 1))], axis=1)
    normals = np.tile([0.0, 0.0, 1.0], (6, 1))
    uvs = np.stack([0.5 + 0.5 * np.abs(xy[:, 0]), 1.0 - xy[:, 1]], axis=1)
    a, b, c, d, f, g = range(6)
    faces = np.array([[a, f, g], [a, c, f], [a, b, c], [c, b, d]], dtype=np.int64)
    return (*_f32(positions, normals, uvs), faces)


def _sliver_soup(meshes=400):
    """Many small random meshes side by side: integer positions and UVs from a few values (so
    zero-UV-area triangles, both orientations, chains of group-with-anything triangles, repeated
    and non-manifold edges, degenerate triangles), each apart from the others on x."""
    rng = np.random.default_rng(21)
    positions, uvs, faces = [], [], []
    offset = 0
    for k in range(meshes):
        vertices = int(rng.integers(4, 9))
        p = rng.integers(-3, 4, size=(vertices, 3)).astype(np.float64)
        p[:, 0] += 10.0 * k
        positions.append(p)
        uvs.append(rng.integers(0, int(rng.integers(2, 4)), size=(vertices, 2)).astype(np.float64))
        count = int(rng.integers(2, 12))
        faces.append(np.array([rng.permutation(vertices)[:3] for _ in range(count)]) + offset)
        offset += vertices
    positions = np.concatenate(positions)
    return (*_f32(positions, np.tile([0.0, 0.0, 1.0], (len(positions), 1)), np.concatenate(uvs)), np.concatenate(faces))


GENERATED = ["sphere", "torus", "u_mirrored_sphere", "zero_uv_torus", "random_hull_1", "random_hull_2", "random_hull_3"]
ASSETS = ["NormalTangentTest", "Avocado", "Cube", "BoxWithSpaces", "AnisotropyRotationTest:0", "AnisotropyRotationTest:5", "Spot"]
STORED = list(STORED_SOURCES)
CASES = GENERATED + ASSETS + STORED
# Meshes for the orientation groups (which corners the reference assigns, and their w), too
# irregular for the per-corner angle statistics of CASES.
GROUPING = {"seam_sliver": _seam_sliver, "sliver_soup": _sliver_soup}


def build(name):
    if name in GROUPING:
        return GROUPING[name]()
    if name in STORED:
        return _stored(name)
    return _generated(name) if name in GENERATED else _asset(name)
