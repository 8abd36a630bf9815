"""Read USD (.usd, .usda, .usdc, .usdz) with usd-core (``pxr``, the ``usd`` extra).

Every UsdGeomMesh prim (instance proxies included; guides, proxies and invisible prims left
out) at the stage's earliest time sample: points, faceVertexCounts/Indices (polygons
triangulated as OBJ's are; faces in ``holeIndices`` left out), ``primvars:normals`` or else
``normals`` and every texCoord2 / float2 primvar, indexed or not, with their interpolation
(vertex, varying, faceVarying, uniform, constant) expanded to one value per corner; one
primitive per material-binding GeomSubset (faces in none keep the mesh's own material); the
material's normal map (UsdPreviewSurface ``inputs:normal`` connected to a UsdUVTexture's
``inputs:file``, the UV set its primvar reader names). ``orientation = "leftHanded"`` reverses
every polygon's corners (glTF's front faces are counter-clockwise). Each mesh becomes a glTF
node whose matrix is the prim's world transform composed here from its xformOps with fpmath
(UsdGeom.XformCache's where an op cannot be composed), then the stage's upAxis (Z up is turned
to glTF's Y up: (x, y, z) -> (x, z, -y)) and metersPerUnit (scaled to metres).

Reported as lost: a subdivision scheme other than none (USD's default is catmullClark; the
control mesh is baked), normals or UVs whose value count does not fit their interpolation
(normals are then computed), normal maps outside the input's folder (a map inside the input
.usdz is read from the package and embedded). USD stores no tangents that glTF could use, so
tangents are always baked.

usd-core runs in the reader child (``_reader_child.py``), like ufbx: its native readers are not
trusted with damaged files, and what they print stays off stdout and stderr.
"""

from __future__ import annotations

import importlib.util
import os

import numpy as np

from .. import fpmath
from ..arrays import apply, det3, inverse3, matmul
from ..errors import InputError, MissingDependency
from ..mesh import Asset
from .scene import CornerMesh, build_scene, reversed_corners

USD_TIMEOUT_VARIABLE = "TANGENTBAKE_USD_TIMEOUT"
# glTF is +Y up: a Z-up stage's (x, y, z) is glTF's (x, z, -y)
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def read_usd(path) -> Asset:
    """A USD stage as an Asset with a :class:`~tangentbake.mesh.Scene`; every failure is one
    :class:`InputError`, a missing usd-core a :class:`MissingDependency` naming the extra."""
    from .load import run_reader

    path = os.fspath(path)
    if importlib.util.find_spec("pxr") is None:
        raise MissingDependency("usd-core", "reading USD files", extra="usd")
    payload = run_reader(path, "usd", USD_TIMEOUT_VARIABLE)
    if payload[0] == "error":
        _, kind, text = payload
        raise InputError(path, f"cannot parse USD: {text}" if text else f"cannot parse USD: {kind}")
    return _asset(path, payload[1])


def per_corner(data: dict | None, counts: np.ndarray, indices: np.ndarray, points: int):
    """A primvar as one row per face corner, or (None, why not) where its count does not fit its
    interpolation."""
    if data is None:
        return None, None
    values = data["values"]
    if data["indices"] is not None:
        index = data["indices"]
        if len(index) and (index.min() < 0 or index.max() >= len(values)):
            return None, "indices outside its values"
        values = values[index]
    interpolation = data["interpolation"]
    expected = {
        "vertex": points,
        "varying": points,
        "faceVarying": len(indices),
        "uniform": len(counts),
        "constant": 1,
    }.get(interpolation)
    if expected is None:
        return None, f"interpolation '{interpolation}' is not one USD defines"
    if len(values) < expected or (interpolation != "constant" and len(values) != expected):
        return None, f"{len(values)} values for {interpolation} interpolation, which needs {expected}"
    if interpolation in ("vertex", "varying"):
        return values[indices], None
    if interpolation == "uniform":
        return np.repeat(values, counts, axis=0), None
    if interpolation == "constant":
        return np.repeat(values[:1], len(indices), axis=0), None
    return values, None


_AXES = {"X": 0, "Y": 1, "Z": 2}


def _rotation(axis: str, degrees) -> np.ndarray:
    """The 4x4 rotation about one axis (column vectors), sine and cosine from fpmath."""
    angle = fpmath.radians(np.float64(degrees))
    sine, cosine = float(fpmath.sin(angle)), float(fpmath.cos(angle))
    i, j = (_AXES[axis] + 1) % 3, (_AXES[axis] + 2) % 3  # cyclic, so Y's sine signs come out right
    matrix = np.eye(4)
    matrix[i, i], matrix[i, j], matrix[j, i], matrix[j, j] = cosine, -sine, sine, cosine
    return matrix


def op_matrix(name: str, value: np.ndarray) -> np.ndarray | None:
    """One UsdGeomXformOp as a 4x4 matrix for column vectors; None for an op type USD does not
    define."""
    matrix = np.eye(4)
    if name == "translate":
        matrix[:3, 3] = value
    elif name.startswith("translate") and name[9:] in _AXES:
        matrix[_AXES[name[9:]], 3] = float(value)
    elif name == "scale":
        matrix[:3, :3] = np.diag(value)
    elif name.startswith("scale") and name[5:] in _AXES:
        matrix[_AXES[name[5:]], _AXES[name[5:]]] = float(value)
    elif name.startswith("rotate") and len(name) == 7 and name[6] in _AXES:
        matrix = _rotation(name[6], float(value))
    elif name.startswith("rotate") and len(name) == 9 and sorted(name[6:]) == ["X", "Y", "Z"]:
        # rotateXYZ turns about X first: the column-vector product is Rz Ry Rx
        angles = dict(zip("XYZ", np.asarray(value, dtype=np.float64)))
        for axis in name[6:]:
            matrix = matmul(_rotation(axis, angles[axis]), matrix)
    elif name == "orient":
        w, x, y, z = (float(v) for v in value)
        length = x * x + y * y + z * z + w * w
        if not length > 0.0:
            return None
        s = 2.0 / length
        matrix[:3, :3] = [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    elif name == "transform":
        matrix = np.asarray(value, dtype=np.float64).reshape(4, 4).T  # USD stores row vectors
    else:
        return None
    return matrix


def _inverse(matrix: np.ndarray) -> np.ndarray:
    """Inverse of an affine 4x4 matrix (last row 0 0 0 1)."""
    result = np.eye(4)
    result[:3, :3] = inverse3(matrix[:3, :3])
    result[:3, 3] = -apply(result[:3, :3], matrix[:3, 3][None])[0]
    return result


def world_matrix(chain: list) -> np.ndarray | None:
    """A prim's local-to-world matrix (column vectors) from its Xformables' ops, prim first in
    ``chain``: each local matrix is the product of its ops in xformOpOrder, inverse ops inverted;
    a resetXformStack drops everything above it. None where an op cannot be composed (the caller
    keeps XformCache's matrix)."""
    world = np.eye(4)
    for ops, resets in chain:
        local = np.eye(4)
        for name, value, inverse in ops:
            matrix = op_matrix(name, value)
            if matrix is None or not np.isfinite(matrix).all():
                return None
            if inverse:
                if not abs(det3(matrix[:3, :3])) > 0.0:
                    return None
                matrix = _inverse(matrix)
            local = matmul(local, matrix)
        world = matmul(local, world)
        if resets:
            break
    return world


def packaged_image(path: str, authored: str, resolved: str) -> tuple[bytes | None, str | None]:
    """(bytes, None) of a normal map stored inside the input .usdz (resolved as
    ``package.usdz[inner/path.png]``), or (None, why not)."""
    import zipfile

    from ..io.images import image_mime

    shown = f"normal map '{authored}' (inside the .usdz package"
    outer, _, inner = (resolved or "").partition("[")
    inner = inner[:-1] if inner.endswith("]") else ""
    if not inner or "[" in inner or os.path.realpath(outer) != os.path.realpath(path):
        return None, f"{shown}, in a nested package)"
    try:
        with zipfile.ZipFile(path) as package:
            info = package.getinfo(inner)
            if info.file_size > 1 << 30:
                return None, f"{shown}, larger than 1 GiB)"
            data = package.read(info)
    except (KeyError, OSError, zipfile.BadZipFile, NotImplementedError, RuntimeError, ValueError):
        return None, f"{shown}, cannot be read from it)"
    if image_mime(data) is None:
        return None, f"{shown}, not a PNG, JPEG, WebP, KTX2, AVIF or DDS image)"
    return data, None


def _asset(path: str, data: dict) -> Asset:
    material_paths = list(data["materials"])
    material_index = {p: i for i, p in enumerate(material_paths)}
    convert = np.diag([data["meters"], data["meters"], data["meters"], 1.0])
    if data["up"] == "Z":
        convert = matmul(convert, Z_UP_TO_Y_UP)
    if not (np.isfinite(data["meters"]) and data["meters"] > 0.0):
        raise InputError(path, f"metersPerUnit is {data['meters']!r}, not a positive number")

    meshes, nodes = {}, []
    for key, raw in enumerate(data["meshes"]):
        if raw["points"] is None or raw["counts"] is None or raw["indices"] is None:
            continue  # a mesh prim with no geometry authored: nothing to bake
        meshes[key] = _corner_mesh(path, raw, data["materials"], material_index)
        # composed here with fpmath's sine and cosine, so the matrix is the same on every machine;
        # XformCache's (USD multiplies row vectors) where an op cannot be composed
        world = world_matrix(raw["xforms"])
        if world is None:
            world = np.asarray(raw["world"], dtype=np.float64).T
        nodes.append((raw["path"], matmul(convert, world), key))

    material_list = []
    for material_path in material_paths:
        entry = data["materials"][material_path]
        if entry["normal"] is None:
            material_list.append((entry["name"], None, ()))
            continue
        authored, resolved = entry["normal"]
        if entry["packaged"]:
            image, problem = packaged_image(path, authored, resolved)
            material_list.append((entry["name"], None, (), problem, image))
        else:
            material_list.append((entry["name"], authored, (resolved,)))
    return build_scene(path, "usd", meshes, nodes, material_list)


def _corner_mesh(path: str, raw: dict, described: dict, material_index: dict) -> CornerMesh:
    """One mesh prim's faces as corners: fronts counter-clockwise, UVs flipped to glTF's v, holes
    dropped, each face's material slot (0: the prim's, k: its k-th GeomSubset's)."""
    label = f"prim {raw['path']}"
    points, counts, indices = raw["points"], raw["counts"], raw["indices"]
    _check_faces(path, label, points, counts, indices)
    # left-handed: clockwise fronts become counter-clockwise
    order = reversed_corners(counts) if raw["left_handed"] else np.arange(len(indices))
    lost = []
    normals, problem = per_corner(raw["normals"], counts, indices, len(points))
    if problem:
        lost.append(f"normals ({problem}; computed)")
    normals = None if normals is None else normals[order]
    materials = [raw["material"]] + [m for _, m in raw["subsets"]]
    slot = _face_slots(path, label, raw["subsets"], len(counts))
    uv_sets = _uv_sets(raw["uv_sets"], counts, indices, len(points), order, lost)
    bake_set = _bake_set(materials, described, [name for name, _ in uv_sets])
    if raw.get("subdivision") not in (None, "none", "None"):
        lost.append(f"subdivision ({raw['subdivision']}): the control mesh is baked")
    positions = points[indices[order]]
    holes = raw.get("holes")
    if holes is not None and len(holes):
        if holes.min() < 0 or holes.max() >= len(counts):
            raise InputError(path, f"{label}: holeIndices outside its {len(counts)} faces")
        kept = np.ones(len(counts), dtype=bool)
        kept[holes] = False
        corner_kept = np.repeat(kept, counts)
        positions, counts, slot = positions[corner_kept], counts[kept], slot[kept]
        normals = None if normals is None else normals[corner_kept]
        uv_sets = [(name, uv[corner_kept]) for name, uv in uv_sets]
    return CornerMesh(
        name=raw["name"],
        positions=positions,
        normals=normals,
        uv_sets=uv_sets,
        bake_set=bake_set,
        tangents=None,
        face_sizes=counts,
        face_material=slot,
        materials=[None if m is None else material_index[m] for m in materials],
        lost=lost,
    )


def _check_faces(path: str, label: str, points, counts, indices) -> None:
    """Refuse face counts and indices that do not describe faces over the prim's points."""
    if len(counts) and counts.min() < 0:
        raise InputError(path, f"{label}: negative faceVertexCounts")
    if int(counts.sum()) != len(indices):
        raise InputError(path, f"{label}: faceVertexCounts add up to {int(counts.sum())}, faceVertexIndices has {len(indices)}")
    if len(indices) and (indices.min() < 0 or indices.max() >= len(points)):
        raise InputError(path, f"{label}: faceVertexIndices outside its {len(points)} points")


def _face_slots(path: str, label: str, subsets: list, face_count: int) -> np.ndarray:
    """Each face's material slot: k + 1 for the faces of the k-th GeomSubset, 0 for the rest."""
    slot = np.zeros(face_count, dtype=np.int64)
    for k, (faces, _) in enumerate(subsets):
        if len(faces) and (faces.min() < 0 or faces.max() >= face_count):
            raise InputError(path, f"{label}: a GeomSubset names faces outside its {face_count} faces")
        slot[faces] = k + 1
    return slot


def _uv_sets(primvars: list, counts, indices, point_count: int, order, lost: list) -> list:
    """(name, per-corner UVs with v flipped to glTF's) of each UV primvar, "st" first then by
    name; one that cannot be read per corner is named in ``lost`` and left out."""
    uv_sets = []
    for name, primvar in sorted(primvars, key=lambda item: (item[0] != "st", item[0])):
        uv, problem = per_corner(primvar, counts, indices, point_count)
        if problem:
            lost.append(f"UV set '{name}' ({problem})")
            continue
        uv = uv[order]
        uv_sets.append((name, np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])))
    return uv_sets


def _bake_set(materials: list, described: dict, names: list) -> int:
    """The UV set the first material with a normal map reads it through (its reader's varname), else 0."""
    for material_path in materials:
        entry = described.get(material_path) if material_path else None
        if entry and entry["normal"] and entry["varname"] in names:
            return names.index(entry["varname"])
    return 0
