"""Build small glTF files by hand for writer tests: every encoding the writer must carry over.

The "kitchen sink" asset is a u-mirrored strip (so baking must split the seam vertices) with an
interleaved POSITION/NORMAL buffer view, normalized-ushort TEXCOORD_0, normalized-ubyte COLOR_0,
JOINTS_0/WEIGHTS_0 and a skin, a sparse morph target, an animation, a material with a normal
texture (an external PNG), extras and an extension.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from tangentbake.bench import generate


def write_flat_normal_png(path: Path, size: int = 4) -> None:
    """A size x size PNG of the flat tangent-space normal (128, 128, 255)."""
    import OpenImageIO as oiio

    pixels = np.zeros((size, size, 3), dtype=np.uint8)
    pixels[...] = (128, 128, 255)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(size, size, 3, "uint8"))
    out.write_image(pixels)
    out.close()


class _Blob:
    def __init__(self):
        self.data = bytearray()
        self.views = []

    def view(self, payload: bytes, target=None, stride=None) -> int:
        self.data += b"\0" * ((-len(self.data)) % 4)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(payload)}
        if target:
            view["target"] = target
        if stride:
            view["byteStride"] = stride
        self.data += payload
        self.views.append(view)
        return len(self.views) - 1


def kitchen_sink(folder: Path, name: str = "sink.gltf") -> Path:
    primitive, _ = generate.mirrored_strip(2)
    n = primitive.vertex_count
    blob = _Blob()
    accessors = []

    def accessor(view, component, count, kind, offset=0, **extra):
        accessors.append(
            {"bufferView": view, "byteOffset": offset, "componentType": component, "count": count, "type": kind, **extra}
        )
        return len(accessors) - 1

    positions = primitive.positions.astype(np.float32)
    normals = primitive.normals.astype(np.float32)
    interleaved = np.concatenate([positions, normals], axis=1).astype("<f4").tobytes()
    v_interleaved = blob.view(interleaved, 34962, stride=24)
    a_position = accessor(v_interleaved, 5126, n, "VEC3", 0, min=positions.min(0).tolist(), max=positions.max(0).tolist())
    a_normal = accessor(v_interleaved, 5126, n, "VEC3", 12)
    uv16 = np.round(np.clip(primitive.uvs, 0, 1) * 65535).astype("<u2")
    a_uv = accessor(blob.view(uv16.tobytes(), 34962), 5123, n, "VEC2", normalized=True)
    colors = (np.arange(n * 4) % 251).astype(np.uint8).reshape(n, 4)
    a_color = accessor(blob.view(colors.tobytes(), 34962), 5121, n, "VEC4", normalized=True)
    joints = np.zeros((n, 4), dtype=np.uint8)
    a_joints = accessor(blob.view(joints.tobytes(), 34962), 5121, n, "VEC4")
    weights = np.tile(np.array([1, 0, 0, 0], dtype="<f4"), (n, 1))
    a_weights = accessor(blob.view(weights.tobytes(), 34962), 5126, n, "VEC4")
    indices = primitive.faces.astype("<u2").ravel()
    a_indices = accessor(blob.view(indices.tobytes(), 34963), 5123, len(indices), "SCALAR")
    # Sparse morph target: two vertices move up in z (one of them on the seam).
    moved = np.array([1, 2], dtype="<u2")
    deltas = np.array([[0, 0, 0.25], [0, 0, 0.5]], dtype="<f4")
    accessors.append(
        {
            "componentType": 5126,
            "count": n,
            "type": "VEC3",
            "min": [0.0, 0.0, 0.0],
            "max": [0.0, 0.0, 0.5],
            "sparse": {
                "count": 2,
                "indices": {"bufferView": blob.view(moved.tobytes()), "componentType": 5123},
                "values": {"bufferView": blob.view(deltas.tobytes())},
            },
        }
    )
    a_morph = len(accessors) - 1
    inverse_bind = np.eye(4, dtype="<f4").T.ravel()
    a_ibm = accessor(blob.view(inverse_bind.tobytes()), 5126, 1, "MAT4")
    times = np.array([0.0, 1.0], dtype="<f4")
    a_times = accessor(blob.view(times.tobytes()), 5126, 2, "SCALAR", min=[0.0], max=[1.0])
    moves = np.array([[0, 0, 0], [0, 1, 0]], dtype="<f4")
    a_moves = accessor(blob.view(moves.tobytes()), 5126, 2, "VEC3")
    for a in accessors:
        if a.get("byteOffset") == 0:
            del a["byteOffset"]

    folder.mkdir(parents=True, exist_ok=True)
    write_flat_normal_png(folder / "flat normal.png")
    bin_name = Path(name).with_suffix(".bin").name
    (folder / bin_name).write_bytes(bytes(blob.data))
    tree = {
        "asset": {"version": "2.0", "generator": "tangentbake tests", "extras": {"note": "keep me"}},
        "extensionsUsed": ["KHR_materials_emissive_strength"],
        "scene": 0,
        "scenes": [{"nodes": [0, 1], "name": "Scene"}],
        "nodes": [
            {"name": "strip", "mesh": 0, "skin": 0, "extras": {"lod": 2}},
            {"name": "joint", "translation": [0.0, 0.0, 0.0]},
        ],
        "skins": [{"joints": [1], "inverseBindMatrices": a_ibm}],
        "meshes": [
            {
                "name": "strip",
                "weights": [0.0],
                "primitives": [
                    {
                        "attributes": {
                            "POSITION": a_position,
                            "NORMAL": a_normal,
                            "TEXCOORD_0": a_uv,
                            "COLOR_0": a_color,
                            "JOINTS_0": a_joints,
                            "WEIGHTS_0": a_weights,
                        },
                        "indices": a_indices,
                        "material": 0,
                        "targets": [{"POSITION": a_morph}],
                        "extras": {"primitive": "extra"},
                    }
                ],
            }
        ],
        "materials": [
            {
                "name": "mat",
                "normalTexture": {"index": 0, "scale": 0.8},
                "emissiveFactor": [1.0, 1.0, 1.0],
                "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 2.0}},
            }
        ],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33648, "wrapT": 33071}],
        "images": [{"uri": "flat%20normal.png"}],
        "animations": [
            {
                "name": "move",
                "samplers": [{"input": a_times, "output": a_moves, "interpolation": "LINEAR"}],
                "channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}}],
            }
        ],
        "accessors": accessors,
        "bufferViews": blob.views,
        "buffers": [{"uri": bin_name, "byteLength": len(blob.data)}],
    }
    path = folder / name
    path.write_text(json.dumps(tree, indent=1))
    return path


def glb_from_gltf_json(tree: dict, binary: bytes) -> bytes:
    """Pack a JSON tree and one binary buffer as GLB (buffer 0 must have no uri)."""
    text = json.dumps(tree).encode()
    text += b" " * ((-len(text)) % 4)
    binary = binary + b"\0" * ((-len(binary)) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def morph_glb(path: Path, positions, normals, uvs, faces, targets=(), extra=None) -> Path:
    """A GLB of one indexed primitive (float POSITION, NORMAL, TEXCOORD_0, and the float
    attributes of ``extra``, {semantic: (n, k)}) with morph targets, each a dict of float deltas
    {"POSITION": (n, 3), "NORMAL": (n, 3), "TEXCOORD_0": (n, 2)}; the mesh's default weights are 0."""
    blob = _Blob()
    accessors = []

    def add(values, component, kind, target=34962, bounds=False):
        values = np.ascontiguousarray(values, dtype="<f4" if component == 5126 else "<u2")
        accessor = {"bufferView": blob.view(values.tobytes(), target), "componentType": component}
        accessor.update(count=len(values), type=kind)
        if bounds:
            accessor.update(min=values.min(axis=0).tolist(), max=values.max(axis=0).tolist())
        accessors.append(accessor)
        return len(accessors) - 1

    attributes = {
        "POSITION": add(positions, 5126, "VEC3", bounds=True),
        "NORMAL": add(normals, 5126, "VEC3"),
        "TEXCOORD_0": add(uvs, 5126, "VEC2"),
    }
    for semantic, values in (extra or {}).items():
        attributes[semantic] = add(values, 5126, f"VEC{np.shape(values)[1]}")
    indices = add(np.asarray(faces).ravel(), 5123, "SCALAR", target=34963)
    primitive = {"attributes": attributes, "indices": indices}
    if targets:
        # The validator wants bounds on POSITION deltas.
        primitive["targets"] = [
            {
                semantic: add(values, 5126, f"VEC{np.shape(values)[1]}", bounds=semantic == "POSITION")
                for semantic, values in target.items()
            }
            for target in targets
        ]
    mesh = {"primitives": [primitive]}
    if targets:
        mesh["weights"] = [0.0] * len(targets)
    tree = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [mesh],
        "accessors": accessors,
        "bufferViews": blob.views,
        "buffers": [{"byteLength": len(blob.data)}],
    }
    path.write_bytes(glb_from_gltf_json(tree, bytes(blob.data)))
    return path
