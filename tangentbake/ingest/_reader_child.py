"""The child process that reads one file with pymeshlab or ufbx (run as a script by ``load.py``).

MeshLab's importers run native code that can crash the process (a damaged 3DS with a face
count past its data is a SIGSEGV), loop forever, or print on standard output; ufbx's Python
wrappers crash the process when the garbage collector traverses them or when one outlives its
scene. So both run here, in a process of their own:
``python _reader_child.py READER FILE TIMEOUT PARENT_PID`` with READER ``pymeshlab``, ``ufbx``
or ``usd`` (usd-core's native readers are not trusted with damaged files either).
The result is a pickle written to the file descriptor that was standard output when the process
started; before the library is imported that descriptor is moved aside and standard output is
pointed at standard error, which the parent captures and never forwards. The process ends with
``os._exit`` once the pickle is written, so no library object is torn down.

The pickle is ``("ok", data)`` or ``("error", exception class name, first line of its message)``.
pymeshlab's data: ``[(label, vertices, faces, wedge_uv or None, vertex_uv or None), ...]``;
ufbx's: see :func:`read_ufbx`. Only the standard library, numpy, the reader's library and
tangentbake/io/children.py (standard library only; the package's own __init__ is lazy) are
imported: this file runs as a script, with the folder holding its package put first on the path.
"""

import os
import pickle
import signal
import sys


def _limit_output() -> None:
    """A reader that prints forever must not fill the disk the parent captures stderr on."""
    try:
        import resource

        limit = 16 << 20
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    except (ImportError, ValueError, OSError):
        pass


def read_pymeshlab(path: str):
    import numpy as np
    import pymeshlab

    meshset = pymeshlab.MeshSet()
    try:
        meshset.load_new_mesh(path)
    except Exception as error:  # MeshLab raises PyMeshLabException with multi-line text
        return _error(error)
    meshes = []
    for layer in range(meshset.mesh_number()):
        mesh = meshset.mesh(layer)
        faces = np.asarray(mesh.face_matrix(), dtype=np.int64)
        wedge = vertex_uv = None
        if len(faces) and mesh.has_wedge_tex_coord():
            wedge = np.asarray(mesh.wedge_tex_coord_matrix(), dtype=np.float64).reshape(-1, 2)
        elif len(faces) and mesh.has_vertex_tex_coord():
            vertex_uv = np.asarray(mesh.vertex_tex_coord_matrix(), dtype=np.float64)
        label = getattr(mesh, "label", None)
        name = label() if callable(label) else None
        meshes.append((name or None, np.asarray(mesh.vertex_matrix(), dtype=np.float64), faces, wedge, vertex_uv))
    return ("ok", meshes)


def _error(error: Exception):
    lines = str(error).strip().splitlines()
    return ("error", type(error).__name__, lines[0][:160] if lines else "")


def read_ufbx(path: str):
    """``("ok", {"meshes": {key: mesh}, "materials": {id: material}, "nodes": [node]})``.

    The scene is converted to +Y up, right-handed, metres in its root transform only, so vertex
    data is as stored and each node's ``matrix`` (4x4, column vectors) is geometry-to-world.
    Lists are indexed, never iterated (the bindings' iterators are unreliable); every value is
    copied into numpy or plain Python before the next wrapper is made."""
    import gc

    gc.disable()  # the collector crashes on ufbx wrappers
    import ufbx

    try:
        scene = ufbx.load_file(
            path,
            target_axes=ufbx.axes_right_handed_y_up,
            target_unit_meters=1.0,
            space_conversion=ufbx.SpaceConversion.TRANSFORM_ROOT,
            load_external_files=False,
            ignore_animation=True,
            ignore_embedded=False,  # a normal map embedded in the file is used where no file is found
        )
    except Exception as error:
        return _error(error)
    # Never freed or collected: the scene's teardown touches wrappers that are already gone (a
    # crash), so it lives until os._exit ends the process.
    _KEPT.append(scene)
    try:
        return ("ok", _ufbx_scene(scene))
    except (ValueError, TypeError, IndexError, AttributeError, OverflowError) as error:
        return _error(error)


def _per_corner(attribute, count: int):
    """A ufbx vertex attribute as (values, index of each corner's value), float64 and int64, or
    None where the file has none (fbx.py expands it: the pickle carries each value once)."""
    import numpy as np

    if not attribute.exists:
        return None
    values = np.array(attribute.values, dtype=np.float64)
    indices = np.array(attribute.indices, dtype=np.int64)
    if len(indices) != count or (len(indices) and (indices.min() < 0 or indices.max() >= len(values))):
        raise ValueError("attribute indices do not match the mesh's corners")
    return values.reshape(len(values), -1), indices


def _texture(material_map):
    texture = material_map.texture
    if texture is None:
        return None
    content = texture.content  # the image's bytes where the FBX embeds it (empty otherwise)
    return (texture.relative_filename, texture.absolute_filename, texture.filename, texture.uv_set, bytes(content or b""))


def _ufbx_scene(scene) -> dict:
    import numpy as np

    meshes: dict = {}
    materials: dict = {}
    nodes = []
    all_nodes = scene.nodes
    for n in range(len(all_nodes)):
        node = all_nodes[n]
        mesh = node.mesh
        if mesh is None:
            continue
        slot_list = node.materials if len(node.materials) else mesh.materials
        slots = []
        for k in range(len(slot_list)):
            material = slot_list[k]
            key = int(material.element_id)
            if key not in materials:
                normal = _texture(material.fbx.normal_map) or _texture(material.pbr.normal_map)
                materials[key] = {"name": material.name, "normal": normal}
            slots.append(key)
        mesh_key = (int(mesh.element_id), tuple(slots))
        if mesh_key not in meshes:
            meshes[mesh_key] = _ufbx_mesh(mesh, slots)
        columns = np.array(node.geometry_to_world, dtype=np.float64)  # 4 columns of 3
        matrix = np.eye(4)
        matrix[:3, :3] = columns[:3].T
        matrix[:3, 3] = columns[3]
        nodes.append({"name": node.name, "matrix": matrix, "mesh": mesh_key})
    return {"meshes": meshes, "materials": materials, "nodes": nodes}


def _ufbx_mesh(mesh, slots: list) -> dict:
    import numpy as np

    faces = np.array(mesh.faces, dtype=np.int64).reshape(-1, 2)
    begin, sizes = faces[:, 0], faces[:, 1]
    total = int(mesh.num_indices)
    # corners in face order (ufbx lays them out so already; this makes sure)
    order = np.repeat(begin, sizes) + (np.arange(int(sizes.sum())) - np.repeat(np.cumsum(sizes) - sizes, sizes))
    if len(order) and (order.min() < 0 or order.max() >= total):
        raise ValueError("face corners outside the mesh's index range")
    uv_sets, frames = [], []
    sets = mesh.uv_sets
    for k in range(len(sets)):
        uv_set = sets[k]
        uv = _per_corner(uv_set.vertex_uv, total)
        if uv is None:
            continue
        uv_sets.append((uv_set.name, (uv[0][:, :2], uv[1])))
        frames.append((_per_corner(uv_set.vertex_tangent, total), _per_corner(uv_set.vertex_bitangent, total)))
    face_material = np.array(mesh.face_material, dtype=np.int64) if len(mesh.face_material) else np.zeros(len(faces), np.int64)
    return {
        "name": mesh.name,
        "order": order,
        "sizes": sizes,
        "positions": _per_corner(mesh.vertex_position, total),
        "normals": None if mesh.generated_normals else _per_corner(mesh.vertex_normal, total),
        "uv_sets": uv_sets,
        "frames": frames,
        "face_material": face_material,
        "slots": slots,
        "colour_sets": len(mesh.color_sets),
        "skinned": len(mesh.skin_deformers) > 0,
        "blend_shapes": len(mesh.blend_deformers) > 0,
    }


def read_usd(path: str):
    """``("ok", {"up": "Y" or "Z", "meters": float, "meshes": [mesh], "materials": {path: material}})``.

    Every UsdGeomMesh prim of the stage (instance proxies included; guides, proxies and
    invisible prims left out) at its earliest time sample (the default value where it has
    none), with its world matrix from UsdGeom.XformCache (row vectors, as USD stores them).
    Primvars are returned as stored (values, indices, interpolation); usd.py expands them."""
    from pxr import Usd, UsdGeom

    try:
        stage = Usd.Stage.Open(path)
    except Exception as error:  # pxr.Tf.ErrorException, with the reader's multi-line report
        return _error(error)
    if stage is None:
        return ("error", "UsdError", "the stage cannot be opened")
    _KEPT.append(stage)
    reader = _UsdReader(stage)
    meshes = [reader.mesh(prim) for prim in stage.Traverse(Usd.TraverseInstanceProxies()) if reader.renders(prim)]
    return (
        "ok",
        {
            "up": str(UsdGeom.GetStageUpAxis(stage)),
            "meters": float(UsdGeom.GetStageMetersPerUnit(stage)),
            "meshes": meshes,
            "materials": reader.materials,
        },
    )


class _UsdReader:
    """One stage read at its earliest time: each mesh prim as plain arrays, and the materials
    they are bound to, each described once."""

    def __init__(self, stage):
        from pxr import Sdf, Usd, UsdGeom

        self.stage = stage
        self.time = Usd.TimeCode.EarliestTime()
        self.cache = UsdGeom.XformCache(self.time)
        self.materials: dict = {}
        self.texcoord_types = {
            Sdf.ValueTypeNames.TexCoord2fArray,
            Sdf.ValueTypeNames.TexCoord2dArray,
            Sdf.ValueTypeNames.TexCoord2hArray,
            Sdf.ValueTypeNames.Float2Array,
            Sdf.ValueTypeNames.Double2Array,
        }

    @staticmethod
    def array(value, width=None):
        import numpy as np

        if value is None:
            return None
        result = np.array(value, dtype=np.float64) if width else np.array(value, dtype=np.int64)
        return result.reshape(-1, width) if width else result.reshape(-1)

    def primvar(self, pv, width):
        if not pv or not pv.HasValue():
            return None
        indices = pv.GetIndices(self.time) if pv.IsIndexed() else None
        return {
            "values": self.array(pv.Get(self.time), width),
            "indices": None if indices is None else self.array(indices),
            "interpolation": str(pv.GetInterpolation()),
        }

    @staticmethod
    def bound(prim):
        from pxr import UsdShade

        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        return str(material.GetPath()) if material else None

    def renders(self, prim) -> bool:
        """A mesh prim that is visible and neither a guide nor a proxy."""
        from pxr import UsdGeom

        if not prim.IsA(UsdGeom.Mesh):
            return False
        imageable = UsdGeom.Imageable(prim)
        if imageable.ComputeVisibility(self.time) == UsdGeom.Tokens.invisible:
            return False
        return imageable.ComputePurpose() not in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)

    def mesh(self, prim) -> dict:
        import numpy as np
        from pxr import UsdGeom

        time, array = self.time, self.array
        mesh = UsdGeom.Mesh(prim)
        subsets = self.subsets(mesh)
        material = self.bound(prim)
        for path_ in [material] + [m for _, m in subsets]:
            self.describe(path_)
        return {
            "path": str(prim.GetPath()),
            "name": prim.GetName(),
            "points": array(mesh.GetPointsAttr().Get(time), 3),
            "counts": array(mesh.GetFaceVertexCountsAttr().Get(time)),
            "indices": array(mesh.GetFaceVertexIndicesAttr().Get(time)),
            "normals": self.normals(mesh, prim),
            "uv_sets": self.uv_sets(prim),
            "subsets": subsets,
            "material": material,
            "world": np.array(self.cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4),
            "xforms": self.xform_chain(prim),
            "left_handed": mesh.GetOrientationAttr().Get(time) == UsdGeom.Tokens.leftHanded,
            "holes": array(mesh.GetHoleIndicesAttr().Get(time)),
            "subdivision": str(mesh.GetSubdivisionSchemeAttr().Get(time)),
        }

    def normals(self, mesh, prim):
        """The normals primvar, else the mesh's normals attribute (never indexed), else None."""
        from pxr import UsdGeom

        normals = self.primvar(UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals"), 3)
        if normals is None and mesh.GetNormalsAttr().HasValue():
            normals = {
                "values": self.array(mesh.GetNormalsAttr().Get(self.time), 3),
                "indices": None,
                "interpolation": str(mesh.GetNormalsInterpolation()),
            }
        return normals

    def uv_sets(self, prim) -> list:
        """(name, primvar) of each texture-coordinate primvar with a value, in the prim's order."""
        from pxr import UsdGeom

        uv_sets = []
        for pv in UsdGeom.PrimvarsAPI(prim).GetPrimvars():
            if pv.GetTypeName() in self.texcoord_types and pv.GetPrimvarName() != "normals":
                data = self.primvar(pv, 2)
                if data is not None:
                    uv_sets.append((str(pv.GetPrimvarName()), data))
        return uv_sets

    def subsets(self, mesh) -> list:
        """(face indices, bound material) of each face subset in the materialBind family (or none)."""
        from pxr import UsdGeom

        subsets = []
        for subset in UsdGeom.Subset.GetAllGeomSubsets(mesh):
            if subset.GetElementTypeAttr().Get() != UsdGeom.Tokens.face:
                continue
            if subset.GetFamilyNameAttr().Get() not in ("materialBind", "", None):
                continue
            subsets.append((self.array(subset.GetIndicesAttr().Get(self.time)), self.bound(subset.GetPrim())))
        return subsets

    def xform_chain(self, prim):
        """[(op name, value, inverse)] per Xformable from the prim up, each with whether it
        resets the transform stack; usd.py composes them (XformCache's matrix is kept too)."""
        import numpy as np
        from pxr import Sdf, UsdGeom

        chain = []
        while prim and prim.GetPath() != Sdf.Path.absoluteRootPath:
            xformable = UsdGeom.Xformable(prim)
            if xformable:
                ops = []
                for op in xformable.GetOrderedXformOps():
                    value = op.Get(self.time)
                    if value is None:
                        continue
                    name = str(UsdGeom.XformOp.GetOpTypeToken(op.GetOpType()))
                    if name == "orient":
                        value = [value.GetReal(), *value.GetImaginary()]
                    elif name == "transform":
                        value = np.array(value, dtype=np.float64).reshape(4, 4)
                    elif not isinstance(value, (int, float)):
                        value = list(value)
                    ops.append((name, np.asarray(value, dtype=np.float64), bool(op.IsInverseOp())))
                chain.append((ops, bool(xformable.GetResetXformStack())))
            prim = prim.GetParent()
        return chain

    def describe(self, material_path) -> None:
        """Record the material's name and its normal map: the file, whether it is inside a
        package, the UV primvar its reader names."""
        from pxr import UsdShade

        if material_path is None or material_path in self.materials:
            return
        material = UsdShade.Material(self.stage.GetPrimAtPath(material_path))
        entry = {"name": material.GetPrim().GetName(), "normal": None, "varname": None, "packaged": False}
        surface = material.ComputeSurfaceSource()[0]
        normal = surface.GetInput("normal") if surface else None
        sources = normal.GetConnectedSources()[0] if normal else []
        for source in sources:
            texture = UsdShade.Shader(source.source.GetPrim())
            file_input = texture.GetInput("file")
            asset = file_input.Get(self.time) if file_input else None
            if asset is None:
                continue
            entry["normal"] = (asset.path, asset.resolvedPath)
            entry["packaged"] = "[" in (asset.resolvedPath or "")
            st = texture.GetInput("st")
            readers = st.GetConnectedSources()[0] if st else []
            for reader in readers:
                varname = UsdShade.Shader(reader.source.GetPrim()).GetInput("varname")
                value = varname.Get(self.time) if varname else None
                if value:
                    entry["varname"] = str(value)
            break
        self.materials[material_path] = entry


_KEPT: list = []  # objects that must not be torn down before the process ends
READERS = {"pymeshlab": read_pymeshlab, "ufbx": read_ufbx, "usd": read_usd}


def _children():
    """tangentbake.io.children of this file's own package (the script runs outside the package)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if sys.path[:1] != [root]:
        sys.path.insert(0, root)
    from tangentbake.io import children

    return children


def main() -> None:
    reader, path, timeout, parent = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
    result = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    _children().die_with_parent(parent)  # SIGKILL: a batch worker stopped for its time-out takes its reader along
    _limit_output()
    if hasattr(signal, "alarm"):
        signal.alarm(int(timeout) + 5)  # a backstop: the parent stops us at `timeout`
    payload = READERS[reader](path)
    pickle.dump(payload, result, protocol=pickle.HIGHEST_PROTOCOL)
    result.close()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    sys.path.pop(0)  # this folder: nothing here may shadow numpy's or the reader's imports
    main()
