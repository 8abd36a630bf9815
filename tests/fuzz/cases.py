"""Seeded fuzz cases: mutated copies of small real and generated assets, and the command to run.

A case is a folder of files plus one tangentbake command line. Families:

* ``gltf-json``: the JSON of a GLB or .gltf — wrong types, missing keys, huge counts, offsets and
  strides out of range, bad sparse accessors, out-of-range indices, strips and fans with odd
  counts, deep nesting, numbers with thousands of digits;
* ``payload``: the binary data of a GLB — NaN, inf, 1e38, zero-length normals, all-zero UVs,
  all-equal positions, random bytes;
* ``uri``: the URIs of a .gltf — malformed data: URIs, bad base64, ``..`` in several spellings,
  absolute paths, other schemes, NUL bytes, symlinks leaving the folder, a symlink loop;
* ``mesh-text``: OBJ, PLY (ascii and binary), STL (ascii and binary), OFF — garbage lines, missing,
  negative and huge indices, truncations, huge declared counts, n-gons, byte flips;
* ``image``: normal maps for validate and preview — truncated, bad CRC, huge declared size,
  16-bit, palette, grey, grey+alpha, RGBA, garbage EXR/DDS/TIFF/KTX2;
* ``options``: nonsense option values for bake, validate, preview and batch.

Every random choice comes from one ``random.Random(seed)`` per case, so a case is reproduced by
its (family, seed). Nothing here needs the network or a clock.
"""

from __future__ import annotations

import json
import random
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "fixtures"
FAMILIES = ("gltf-json", "payload", "uri", "mesh-text", "image", "options", "convert", "bake-map", "batch")
SECRET = b"FUZZ-SECRET-7f3a9c: this must never be read or overwritten"


@dataclass
class Case:
    family: str
    seed: int
    name: str  # what the mutation did, for the report
    files: dict = field(default_factory=dict)  # relative path -> bytes
    links: dict = field(default_factory=dict)  # relative path -> symlink target (as written)
    args: list = field(default_factory=list)  # the command line, relative to the case folder
    input: str = ""  # the main input's relative path (for the "names the file" check)
    output: str | None = None  # the output a successful bake writes (relative)
    option: str | None = None  # the option a usage error must name
    meta: dict = field(default_factory=dict)  # facts the judge needs (the URIs a uri case planted)


# ----------------------------------------------------------------------------- base assets


class Bases:
    """The small valid inputs every mutation starts from, built once per run."""

    def __init__(self, folder: Path):
        folder.mkdir(parents=True, exist_ok=True)
        self.box_gltf = _read_gltf_folder(FIXTURES / "BoxWithSpaces", "Box With Spaces.gltf")
        self.cube_gltf = _read_gltf_folder(FIXTURES / "Cube", "Cube.gltf")
        self.box_glb = _pack_glb(self.box_gltf)
        self.torus_glb = _torus_glb()
        self.meshes = _mesh_files()
        self.maps = _normal_maps()
        self.high_ply = _high_ply()


def _read_gltf_folder(folder: Path, name: str) -> dict:
    files = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file() and p.suffix.lower() in (".gltf", ".bin", ".png")}
    return {"main": name, "files": files}


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * ((4 - len(data) % 4) % 4)


def _glb(tree: dict, binary: bytes) -> bytes:
    text = _pad(json.dumps(tree, separators=(",", ":")).encode(), b" ")
    binary = _pad(binary, b"\0")
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks


def _pack_glb(asset: dict) -> bytes:
    """The .gltf asset as one GLB: its buffer becomes the binary chunk, images become views."""
    tree = json.loads(asset["files"][asset["main"]])
    binary = bytearray(asset["files"][tree["buffers"][0]["uri"].replace("%20", " ")])
    for image in tree.get("images", []):
        data = asset["files"][image.pop("uri").replace("%20", " ")]
        while len(binary) % 4:
            binary.append(0)
        tree.setdefault("bufferViews", []).append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(data)})
        binary += data
        image["bufferView"] = len(tree["bufferViews"]) - 1
        image["mimeType"] = "image/png"
    tree["buffers"] = [{"byteLength": len(_pad(bytes(binary), b"\0"))}]
    return _glb(tree, bytes(binary))


def _torus_glb() -> bytes:
    """A 16×8 torus GLB with POSITION, NORMAL, TEXCOORD_0 and indices (float32 / uint16)."""
    from tangentbake.bench import generate

    torus, _ = generate.torus(16, 8)
    p = torus.positions.astype("<f4")
    n = torus.normals.astype("<f4")
    t = torus.uvs.astype("<f4")
    i = torus.faces.astype("<u2").ravel()
    blobs = [p.tobytes(), n.tobytes(), t.tobytes(), i.tobytes()]
    offsets = np.cumsum([0] + [len(b) for b in blobs])
    views = [{"buffer": 0, "byteOffset": int(offsets[k]), "byteLength": len(blobs[k])} for k in range(4)]
    views[3]["target"] = 34963
    accessors = [
        {
            "bufferView": 0,
            "componentType": 5126,
            "count": len(p),
            "type": "VEC3",
            "min": p.min(axis=0).tolist(),
            "max": p.max(axis=0).tolist(),
        },
        {"bufferView": 1, "componentType": 5126, "count": len(n), "type": "VEC3"},
        {"bufferView": 2, "componentType": 5126, "count": len(t), "type": "VEC2"},
        {"bufferView": 3, "componentType": 5123, "count": len(i), "type": "SCALAR"},
    ]
    tree = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "indices": 3}]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": int(offsets[-1])}],
    }
    return _glb(tree, b"".join(blobs))


def _mesh_files() -> dict:
    """name -> bytes: a small generated torus as OBJ (with vt), PLY ascii/binary, STL ascii/binary, OFF."""
    import trimesh

    from tangentbake.bench import generate

    torus, _ = generate.torus(12, 6)
    mesh = trimesh.Trimesh(torus.positions, torus.faces, process=False)
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in torus.positions.tolist()]
    lines += [f"vt {u!r} {1.0 - v!r}" for u, v in torus.uvs.tolist()]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in torus.faces.tolist()]
    files = {"torus.obj": ("\n".join(lines) + "\n").encode()}
    files["torus.ply"] = trimesh.exchange.ply.export_ply(mesh, encoding="ascii")
    files["torus_bin.ply"] = trimesh.exchange.ply.export_ply(mesh, encoding="binary")
    files["torus.stl"] = trimesh.exchange.stl.export_stl_ascii(mesh).encode()
    files["torus_bin.stl"] = trimesh.exchange.stl.export_stl(mesh)
    files["torus.off"] = trimesh.exchange.off.export_off(mesh).encode()
    files["spot.obj"] = (FIXTURES / "Spot" / "spot_triangulated.obj").read_bytes()
    return files


def _high_ply() -> bytes:
    """The HIGH of bake-map cases: a finer torus of the same radii as the OBJ and GLB tori (binary PLY)."""
    import trimesh

    from tangentbake.bench import generate

    torus, _ = generate.torus(32, 16)
    return trimesh.exchange.ply.export_ply(trimesh.Trimesh(torus.positions, torus.faces, process=False), encoding="binary")


def _png(pixels: np.ndarray, bits: int = 8, color_type: int | None = None, palette: bytes | None = None) -> bytes:
    """A PNG written here (zlib and struct only), so its chunks can be mutated precisely."""
    h, w = pixels.shape[:2]
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    if color_type is None:
        color_type = {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    dtype = ">u2" if bits == 16 else "u1"
    rows = pixels.reshape(h, w * channels).astype(dtype)
    raw = b"".join(b"\0" + row.tobytes() for row in rows)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    body = chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, color_type, 0, 0, 0))
    if palette is not None:
        body += chunk(b"PLTE", palette)
    body += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + body


def _normal_maps() -> dict:
    """name -> bytes: small tangent-space normal maps (a dome of bumps) in several encodings."""
    size = 64
    y, x = np.mgrid[0:size, 0:size] / (size - 1) * 2.0 - 1.0
    n = np.stack([0.4 * np.sin(3 * x), 0.4 * np.sin(3 * y), np.ones_like(x)], axis=2)
    n /= np.sqrt((n * n).sum(axis=2, keepdims=True))
    rgb8 = np.round((n * 0.5 + 0.5) * 255).astype(np.uint8)
    rgb16 = np.round((n * 0.5 + 0.5) * 65535).astype(np.uint16)
    maps = {
        "map.png": _png(rgb8),
        "map16.png": _png(rgb16, bits=16),
        "map_rgba.png": _png(np.concatenate([rgb8, np.full((size, size, 1), 255, np.uint8)], axis=2)),
        "map_grey.png": _png(rgb8[..., 0]),
        "map_grey_alpha.png": _png(np.stack([rgb8[..., 0], rgb8[..., 1]], axis=2)),
    }
    palette_index = (rgb8[..., 0] // 32) * 8 + rgb8[..., 1] // 32
    palette = bytes(
        np.stack([np.repeat(np.arange(8) * 32 + 16, 8), np.tile(np.arange(8) * 32 + 16, 8), np.full(64, 250)], axis=1)
        .astype(np.uint8)
        .ravel()
    )
    maps["map_palette.png"] = _png(palette_index.astype(np.uint8), color_type=3, palette=palette)
    return maps


# ----------------------------------------------------------------------------- mutations

HUGE_DIGITS = "9" * 5000


def _json_paths(node, path=()):
    yield path
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _json_paths(value, path + (key,))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from _json_paths(value, path + (index,))


def _get(node, path):
    for key in path:
        node = node[key]
    return node


def _set(node, path, value):
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _delete(node, path):
    parent = _get(node, path[:-1])
    if isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent.pop(path[-1])


WRONG_VALUES = [
    "x",
    "",
    [],
    [1, 2],
    {},
    {"a": 1},
    1.5,
    1.0,
    -1,
    -2147483649,
    2**31,
    2**40,
    2**63,
    True,
    None,
    0,
    1e308,
    "__HUGE__",
]


def mutate_json(tree: dict, rng: random.Random) -> tuple[dict, str, str | None]:
    """(tree, description, raw replacement) — raw replaces the "__HUGE__"/"__DEEP__" markers in
    the serialized text (numbers with 5,000 digits, 1,500-deep arrays: json cannot write them)."""
    tree = json.loads(json.dumps(tree))
    kind = rng.choice(["wrong-type", "delete", "count", "offset", "stride", "sparse", "index", "mode", "deep", "reference"])
    paths = [p for p in _json_paths(tree) if p]
    if kind == "wrong-type" or not paths:
        path = rng.choice(paths)
        value = rng.choice(WRONG_VALUES)
        _set(tree, path, value)
        return tree, f"{'/'.join(map(str, path))} = {value!r}"[:120], None
    if kind == "delete":
        path = rng.choice(paths)
        _delete(tree, path)
        return tree, f"delete {'/'.join(map(str, path))}", None
    accessors = tree.get("accessors", [])
    views = tree.get("bufferViews", [])
    if kind == "count" and accessors:
        a = rng.randrange(len(accessors))
        value = rng.choice([0, 1, 2**31, 2**31 - 1, 2**40, 10**12, accessors[a].get("count", 1) + 1])
        accessors[a]["count"] = value
        if rng.random() < 0.3:
            accessors[a].pop("bufferView", None)
        return tree, f"accessor {a} count {value}", None
    if kind == "offset" and (accessors or views):
        target = rng.choice([("accessors", accessors), ("bufferViews", views)])
        if target[1]:
            k = rng.randrange(len(target[1]))
            value = rng.choice([-4, 1, 3, 2**31, 2**62, 10**9])
            target[1][k]["byteOffset"] = value
            return tree, f"{target[0]} {k} byteOffset {value}", None
    if kind == "stride" and views:
        k = rng.randrange(len(views))
        value = rng.choice([-65536, -16777216, -12, 0, 1, 3, 253, 2**31, 4])
        views[k]["byteStride"] = value
        return tree, f"bufferView {k} byteStride {value}", None
    if kind == "sparse" and accessors:
        a = rng.randrange(len(accessors))
        count = rng.choice([1, 3, 2**31])
        accessors[a]["sparse"] = {
            "count": count,
            "indices": {
                "bufferView": rng.randrange(max(1, len(views))),
                "componentType": rng.choice([5121, 5123, 5125, 5126]),
                "byteOffset": rng.choice([0, 4, 2**31]),
            },
            "values": {"bufferView": rng.randrange(max(1, len(views))), "byteOffset": rng.choice([0, 8])},
        }
        return tree, f"accessor {a} sparse count {count}", None
    meshes = tree.get("meshes", [])
    if kind in ("index", "mode", "reference") and meshes:
        primitive = rng.choice(meshes)["primitives"][0] if meshes[0].get("primitives") else {}
        if kind == "index" and "indices" in primitive:
            primitive["indices"] = rng.choice([len(accessors), -1, 2**40, 0])
            return tree, f"indices -> {primitive['indices']}", None
        if kind == "mode":
            primitive["mode"] = rng.choice([5, 6, 0, 1, 7, -1])
            if rng.random() < 0.5 and "indices" in primitive and primitive["indices"] < len(accessors):
                accessors[primitive["indices"]]["count"] = max(
                    0, accessors[primitive["indices"]].get("count", 3) - rng.choice([1, 2])
                )
            return tree, f"mode {primitive['mode']}", None
        attributes = primitive.get("attributes", {})
        name = rng.choice(sorted(attributes) + ["TANGENT", "TEXCOORD_1", "COLOR_0"])
        attributes[name] = rng.choice([len(accessors), len(accessors) + 5, -3, 0])
        if rng.random() < 0.3:
            tree.setdefault("nodes", [{}])[0].setdefault("extensions", {})["EXT_mesh_gpu_instancing"] = {
                "attributes": {"TRANSLATION": rng.choice([len(accessors) + 2, 0, -1, "x"])}
            }
            tree.setdefault("extensionsUsed", []).append("EXT_mesh_gpu_instancing")
        return tree, f"attribute {name} -> {attributes[name]}", None
    if kind == "deep":
        path = rng.choice(paths)
        _set(tree, path, "__DEEP__")
        return tree, f"{'/'.join(map(str, path))} = 1500-deep list", "[" * 1500 + "]" * 1500
    path = rng.choice(paths)
    _set(tree, path, "__HUGE__")
    return tree, f"{'/'.join(map(str, path))} = 5000-digit integer", None


def dump_json(tree: dict, raw: str | None) -> bytes:
    text = json.dumps(tree)
    text = text.replace('"__HUGE__"', HUGE_DIGITS)
    if raw is not None:
        text = text.replace('"__DEEP__"', raw)
    return text.encode()


def _split_glb(data: bytes) -> tuple[dict, bytes]:
    length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + length])
    rest = data[20 + length :]
    binary = rest[8 : 8 + struct.unpack_from("<I", rest, 0)[0]] if len(rest) >= 8 else b""
    return tree, binary


def _glb_raw(text: bytes, binary: bytes) -> bytes:
    text = _pad(text, b" ")
    binary = _pad(binary, b"\0")
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + binary
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks


def _bake_args(rng: random.Random, source: str, output_suffix: str | None = None) -> tuple[list, str]:
    suffix = output_suffix or rng.choice([".glb", ".glb", ".gltf"])
    output = f"out/result{suffix}"
    args = ["bake", source, "-o", output, "-q"]
    if rng.random() < 0.4:
        args += ["--method", "mikktspace"]
    if rng.random() < 0.3:
        args.append("--replace-tangents")
    if rng.random() < 0.3:
        args.append("--json")
    return args, output


def _command_for_mesh(rng: random.Random, source: str) -> tuple[list, str | None]:
    roll = rng.random()
    if roll < 0.72:
        return _bake_args(rng, source)
    if roll < 0.86:
        return ["validate", source, "--json"], None
    return ["preview", source, "-o", "out/p.png", "--size", "48x32", "-q"] + (
        ["--verify"] if rng.random() < 0.3 else []
    ), "out/p.png"


def case_gltf_json(bases: Bases, seed: int) -> Case:
    rng = random.Random(f"gltf-json:{seed}")
    if rng.random() < 0.6:
        source_glb = rng.choice([bases.torus_glb, bases.box_glb])
        tree, binary = _split_glb(source_glb)
        tree, what, raw = mutate_json(tree, rng)
        files = {"model.glb": _glb_raw(dump_json(tree, raw), binary)}
        main = "model.glb"
    else:
        asset = rng.choice([bases.box_gltf, bases.cube_gltf])
        tree = json.loads(asset["files"][asset["main"]])
        tree, what, raw = mutate_json(tree, rng)
        files = dict(asset["files"])
        files[asset["main"]] = dump_json(tree, raw)
        main = asset["main"]
    args, output = _command_for_mesh(rng, main)
    return Case("gltf-json", seed, what, files=files, args=args, input=main, output=output)


def _float_accessors(tree: dict) -> list:
    out = []
    for k, a in enumerate(tree.get("accessors", [])):
        if a.get("componentType") == 5126 and "bufferView" in a:
            view = tree["bufferViews"][a["bufferView"]]
            width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}.get(a.get("type"), 0)
            if width:
                out.append((k, view.get("byteOffset", 0) + a.get("byteOffset", 0), a["count"], width))
    return out


def case_payload(bases: Bases, seed: int) -> Case:
    rng = random.Random(f"payload:{seed}")
    tree, binary = _split_glb(rng.choice([bases.torus_glb, bases.torus_glb, bases.box_glb]))
    data = bytearray(binary)
    targets = _float_accessors(tree)
    kind = rng.choice(["nan", "inf", "1e38", "zero-normals", "zero-uv", "equal-positions", "random-bytes", "indices"])
    k, offset, count, width = rng.choice(targets)
    values = np.frombuffer(bytes(data[offset : offset + 4 * count * width]), dtype="<f4").reshape(count, width).copy()
    if kind in ("nan", "inf", "1e38"):
        rows = rng.sample(range(count), min(count, rng.choice([1, 3, count])))
        values[rows, rng.randrange(width)] = {"nan": np.nan, "inf": np.inf, "1e38": 3e38}[kind]
    elif kind == "zero-normals":
        values[:] = 0.0
    elif kind == "zero-uv":
        values[:] = 0.0
        tree["accessors"][k].pop("min", None)
        tree["accessors"][k].pop("max", None)
    elif kind == "equal-positions":
        values[:] = values[0]
    if kind in ("nan", "inf", "1e38", "zero-normals", "zero-uv", "equal-positions"):
        data[offset : offset + values.nbytes] = values.astype("<f4").tobytes()
        what = f"accessor {k}: {kind}"
    elif kind == "indices":
        idx = [a for a in tree["accessors"] if a.get("type") == "SCALAR" and "bufferView" in a]
        if idx:
            view = tree["bufferViews"][idx[0]["bufferView"]]
            position = view.get("byteOffset", 0) + 2 * rng.randrange(max(1, idx[0]["count"]))
            data[position : position + 2] = struct.pack("<H", rng.choice([65535, 60000, 0]))
        what = "an index out of range"
    else:
        for _ in range(rng.choice([1, 8, 64])):
            position = rng.randrange(len(data))
            data[position] = rng.randrange(256)
        what = "random bytes"
    main = "model.glb"
    args, output = _command_for_mesh(rng, main)
    return Case("payload", seed, what, files={main: _glb(tree, bytes(data))}, args=args, input=main, output=output)


URI_SPELLINGS = [
    "../secret.bin",
    "..%2Fsecret.bin",
    "%2e%2e/secret.bin",
    "..\\secret.bin",
    "sub/../../secret.bin",
    "./../secret.bin",
    "/etc/hostname",
    "file:///etc/hostname",
    "file:../secret.bin",
    "http://127.0.0.1:1/x.bin",
    "HTTPS://127.0.0.1:1/x.bin",
    "data:application/octet-stream;base64,!!!!",
    "data:;base64,AAA",
    "data:application/gltf-buffer,plain",
    "data:image/png;base64,iVBORw0KGgo=",
    "a\u0000b.bin",
    "link/secret.bin",
    "deep/link/../../secret.bin",
    "loop/x.bin",
    "",
    " ",
    "%",
    "%zz.bin",
    "C:\\Windows\\x.bin",
    "//server/share/x.bin",
    "~/x.bin",
    "Box%20With%20Spaces.bin",
    "missing.bin",
]


def case_uri(bases: Bases, seed: int) -> Case:
    rng = random.Random(f"uri:{seed}")
    asset = bases.box_gltf
    tree = json.loads(asset["files"][asset["main"]])
    target = rng.choice(["buffer", "image", "image", "both"])
    spelling = rng.choice(URI_SPELLINGS)
    meta = {}
    if target in ("buffer", "both"):
        meta["buffer_uri"] = tree["buffers"][0]["uri"] = spelling if target == "buffer" else rng.choice(URI_SPELLINGS)
    if target in ("image", "both"):
        meta["image_uri"] = tree["images"][rng.randrange(len(tree["images"]))]["uri"] = spelling
    files = {f"asset/{name}": data for name, data in asset["files"].items()}
    files[f"asset/{asset['main']}"] = json.dumps(tree).encode()
    links = {"asset/link": "..", "asset/deep/link": "../..", "asset/loop": "loop"}
    main = f"asset/{asset['main']}"
    roll = rng.random()
    if roll < 0.6:
        args, output = _bake_args(rng, main, rng.choice([".gltf", ".gltf", ".glb"]))
    elif roll < 0.8:
        args, output = ["validate", main, "--json"], None
    else:
        args, output = ["preview", main, "-o", "out/p.png", "--size", "48x32", "-q"], "out/p.png"
    what = ", ".join(f"{key.split('_')[0]} uri {value!r}" for key, value in meta.items())
    return Case("uri", seed, what, files=files, links=links, args=args, input=main, output=output, meta=meta)


def _mutate_text_lines(text: str, rng: random.Random) -> tuple[str, str]:
    lines = text.split("\n")
    kind = rng.choice(["garbage", "delete", "index", "truncate", "ngon", "number", "duplicate"])
    k = rng.randrange(len(lines))
    if kind == "garbage":
        lines.insert(
            k,
            rng.choice(
                [
                    "f",
                    "v 1 2",
                    "f 1/2/3/4",
                    "vt nan nan",
                    "v nan inf 1",
                    "\x00\xff",
                    "f a b c",
                    "v 1e400 0 0",
                    "element vertex 3",
                    "3 0 1",
                    "end_header",
                    "facet normal",
                ]
            ),
        )
    elif kind == "delete":
        lines.pop(k)
    elif kind == "index":
        words = lines[k].split(" ")
        if len(words) > 1:
            words[rng.randrange(1, len(words))] = rng.choice(
                ["0", "-1", "-999999", "999999999", "4294967296", "1.5", "-0", "99999999999999999999"]
            )
            lines[k] = " ".join(words)
    elif kind == "truncate":
        return text[: rng.randrange(len(text))], "truncated"
    elif kind == "ngon":
        lines.insert(k, "f " + " ".join(str(rng.randrange(1, 40)) for _ in range(rng.choice([4, 5, 9, 2, 1]))))
    elif kind == "number":
        words = lines[k].split(" ")
        if len(words) > 1:
            words[rng.randrange(1, len(words))] = rng.choice(["nan", "inf", "-inf", "1e38", "1e39", "-0", "x", "1e-320"])
            lines[k] = " ".join(words)
    else:
        lines.insert(k, lines[k])
    return "\n".join(lines), f"{kind} at line {k}"


def _mutate_binary(data: bytes, rng: random.Random, name: str) -> tuple[bytes, str]:
    data = bytearray(data)
    kind = rng.choice(["truncate", "flip", "count"])
    if kind == "truncate":
        return bytes(data[: rng.randrange(len(data))]), "truncated"
    if kind == "count" and name.endswith(".stl"):
        data[80:84] = struct.pack("<I", rng.choice([0, 1, 2**31, 2**32 - 1, 5]))
        return bytes(data), "STL triangle count"
    if kind == "count" and name.endswith(".ply"):
        header_end = data.find(b"end_header")
        header = bytes(data[:header_end]).decode("ascii", "replace")
        count = rng.choice(["0", "1099511627776", "4294967295", "-1", "7"])
        element = rng.choice(["vertex", "face"])
        header = "\n".join(
            (f"element {element} {count}" if line.startswith(f"element {element} ") else line) for line in header.split("\n")
        )
        return header.encode() + bytes(data[header_end:]), f"PLY {element} count {count}"
    for _ in range(rng.choice([1, 4, 32])):
        position = rng.randrange(len(data))
        data[position] = rng.randrange(256)
    return bytes(data), "byte flips"


def case_mesh_text(bases: Bases, seed: int) -> Case:
    rng = random.Random(f"mesh-text:{seed}")
    name = rng.choice(sorted(bases.meshes))
    data = bases.meshes[name]
    if name.endswith(("_bin.ply", "_bin.stl")):
        data, what = _mutate_binary(data, rng, name)
    else:
        text, what = _mutate_text_lines(data.decode("latin-1"), rng)
        if name.endswith(".ply") and rng.random() < 0.3:
            count = rng.choice(["1099511627776", "0", "-3"])
            text = text.replace("element vertex ", f"element vertex {count} #", 1)
            what += f", vertex count {count}"
        if name.endswith(".off") and rng.random() < 0.3:
            lines = text.split("\n")
            lines[1] = rng.choice(["1099511627776 1 0", "3 1099511627776 0", "-1 -1 0", "x y z"])
            text, what = "\n".join(lines), what + ", OFF counts"
        data = text.encode("latin-1")
    args, output = _command_for_mesh(rng, name)
    return Case("mesh-text", seed, f"{name}: {what}", files={name: data}, args=args, input=name, output=output)


def _png_chunks(data: bytes) -> list:
    chunks, position = [], 8
    while position + 8 <= len(data):
        length = struct.unpack_from(">I", data, position)[0]
        chunks.append((position, length, data[position + 4 : position + 8]))
        position += 12 + length
    return chunks


def _mutate_image(bases: Bases, rng: random.Random, kinds=("as-is", "truncate", "crc", "bomb", "flip", "garbage")):
    """(name, bytes, what): one of the base normal maps, mutated."""
    name = rng.choice(sorted(bases.maps))
    data = bytearray(bases.maps[name])
    kind = rng.choice(list(kinds))
    what = kind
    if kind == "truncate":
        data = data[: rng.randrange(8, len(data))]
    elif kind == "crc":
        position, length, _ = rng.choice(_png_chunks(bytes(data)))
        data[position + 8 + length] ^= 0xFF
    elif kind == "bomb":
        width, height = rng.choice([(100000, 100000), (2**31 - 1, 1), (65536, 65536), (1, 2**31 - 1)])
        ihdr = bytearray(data[16:29])
        ihdr[0:8] = struct.pack(">II", width, height)
        data[16:29] = ihdr
        data[29:33] = struct.pack(">I", zlib.crc32(b"IHDR" + bytes(ihdr)) & 0xFFFFFFFF)
        what = f"declares {width}x{height}"
    elif kind == "flip":
        for _ in range(rng.choice([1, 4, 16])):
            position = rng.randrange(8, len(data))
            data[position] = rng.randrange(256)
    elif kind == "garbage":
        suffix = rng.choice([".exr", ".dds", ".tif", ".ktx2", ".png", ".jpg"])
        magic = {
            ".exr": b"\x76\x2f\x31\x01",
            ".dds": b"DDS |",
            ".tif": b"II*\x00",
            ".ktx2": b"\xabKTX 20\xbb\r\n\x1a\n",
            ".png": b"\x89PNG\r\n\x1a\n",
            ".jpg": b"\xff\xd8\xff",
        }[suffix]
        data = bytearray(magic + bytes(rng.randrange(256) for _ in range(rng.choice([0, 16, 300]))))
        name = "garbage" + suffix
        what = f"garbage {suffix}"
    return name, bytes(data), what


def case_image(bases: Bases, seed: int) -> Case:
    rng = random.Random(f"image:{seed}")
    name, data, what = _mutate_image(bases, rng)
    files = {name: bytes(data)}
    if rng.random() < 0.7:
        args = ["validate", name, "--json"] + rng.choice([[], ["--green", "directx"], ["--strict"]])
        output = None
    else:
        files["torus.obj"] = bases.meshes["torus.obj"]
        args = ["preview", "torus.obj", "--normal-map", name, "-o", "out/p.png", "--size", "48x32", "-q"]
        output = "out/p.png"
    return Case("image", seed, f"{name}: {what}", files=files, args=args, input=name, output=output)


OPTION_VALUES = {
    "bake": [
        ("--method", ["nonsense", "", "EXACT"]),
        ("--weight", ["x", "1"]),
        ("--crease", ["-5", "nan", "1e400", "abc", "inf", "361"]),
        ("--unwrap", ["maybe", ""]),
    ],
    "validate": [("--green", ["q", ""]), ("--method", ["nope"]), ("--max-pixels", ["-1", "0", "abc", "1e99"])],
    "preview": [
        ("--size", ["0x0", "100000x100000", "abc", "-5", "1x", "99999999"]),
        ("--mode", ["nonsense"]),
        ("--light", ["nan,0,1", "0,0,0", "a,b,c"]),
        ("--shadow-size", ["-1", "0", "99999999"]),
        ("--lose-device", ["every:0", "every:-1", "zzz"]),
    ],
    "batch": [
        ("--jobs", ["0", "-1", "1e9", "x"]),
        ("--scheduler", ["bad", "tcp://127.0.0.1:1"]),
        ("--timeout", ["-1", "0", "abc"]),
        ("--max-memory", ["1KB", "-1", "zz"]),
    ],
}


def case_options(bases: Bases, seed: int) -> Case:
    rng = random.Random(f"options:{seed}")
    command = rng.choice(sorted(OPTION_VALUES))
    option, values = rng.choice(OPTION_VALUES[command])
    value = rng.choice(values)
    files = {"torus.obj": bases.meshes["torus.obj"], "map.png": bases.maps["map.png"]}
    if command == "bake":
        args, output = ["bake", "torus.obj", "-o", "out/r.glb", "-q", option, value], "out/r.glb"
        main = "torus.obj"
    elif command == "validate":
        args, output, main = ["validate", "map.png", "--json", option, value], None, "map.png"
    elif command == "preview":
        args, output, main = ["preview", "torus.obj", "-o", "out/p.png", "-q", option, value], "out/p.png", "torus.obj"
    else:
        files = {"src/torus.obj": bases.meshes["torus.obj"]}
        args, output, main = ["batch", "src", "-o", "out/tree", "-q", option, value], None, "src"
    return Case(
        "options", seed, f"{command} {option} {value!r}", files=files, args=args, input=main, output=output, option=option
    )


def case_convert(bases: Bases, seed: int) -> Case:
    """convert on a base normal map (mutated half the time), with random conversions, sometimes
    through a mesh (mutated half of those times)."""
    rng = random.Random(f"convert:{seed}")
    if rng.random() < 0.5:
        name, data, what = _mutate_image(bases, rng, kinds=("truncate", "crc", "bomb", "flip", "garbage"))
    else:
        name = rng.choice(sorted(bases.maps))
        data, what = bases.maps[name], "as-is"
    files = {name: data}
    depth = rng.choice([None, None, "8", "16", "float"])
    suffix = (
        {None: ".png", "8": ".png", "16": ".png", "float": ".exr"}[depth]
        if rng.random() < 0.85
        else rng.choice([".tif", ".exr", ".png"])
    )
    args = ["convert", name, "-o", f"out/c{suffix}", "-q"]
    if depth:
        args += ["--depth", depth]
    if rng.random() < 0.4:
        args += [
            "--green",
            rng.choice(["opengl", "directx", "dx"]),
            "--from-green",
            rng.choice(["opengl", "opengl", "directx", "auto"]),
        ]
    if rng.random() < 0.3:
        args.append(rng.choice(["--renormalize", "--linearize", "--delinearize"]))
    if rng.random() < 0.3:
        args += ["--channels", rng.choice(["rgb", "rg"])]
    if rng.random() < 0.35:
        mesh = rng.choice(["torus.obj", "torus.ply", "model.glb"])
        mesh_data = bases.torus_glb if mesh == "model.glb" else bases.meshes[mesh]
        if rng.random() < 0.5 and mesh != "model.glb":
            text, how = _mutate_text_lines(mesh_data.decode("latin-1"), rng)
            mesh_data, what = text.encode("latin-1"), f"{what}; {mesh}: {how}"
        files[mesh] = mesh_data
        args += ["--mesh", mesh] + rng.choice(
            [["--to", "object"], ["--from", "object"], ["--from-tangents", "seed"], ["--dilate", "2"], ["--method", "mikktspace"]]
        )
    if rng.random() < 0.3:
        args.append("--json")
    output = args[args.index("-o") + 1]
    return Case("convert", seed, f"{name}: {what}", files=files, args=args, input=name, output=output)


def case_bake_map(bases: Bases, seed: int) -> Case:
    """bake-map of a fine torus onto a coarse one (either mutated, or neither), small maps."""
    rng = random.Random(f"bake-map:{seed}")
    low = rng.choice(["low.obj", "low.glb"])
    files = {"low.obj": bases.meshes["torus.obj"]} if low == "low.obj" else {"low.glb": bases.torus_glb}
    files["high.ply"] = bases.high_ply
    what = "as-is"
    roll = rng.random()
    if roll < 0.3:
        if low == "low.obj":
            text, what = _mutate_text_lines(files[low].decode("latin-1"), rng)
            files[low] = text.encode("latin-1")
        else:
            tree, binary = _split_glb(files[low])
            tree, what, raw = mutate_json(tree, rng)
            files[low] = _glb_raw(dump_json(tree, raw), binary)
        what = f"{low}: {what}"
    elif roll < 0.5:
        data, what = _mutate_binary(files["high.ply"], rng, "high.ply")
        files["high.ply"], what = data, f"high.ply: {what}"
    depth = rng.choice([None, None, "8", "16", "float"])
    suffix = ".exr" if depth == "float" else (".png" if rng.random() < 0.85 else ".tif")
    size = rng.choice(["16", "32", "24x16", "8x40"])
    args = ["bake-map", low, "--high", "high.ply", "-o", f"out/n{suffix}", "--size", size, "-q"]
    if depth:
        args += ["--depth", depth]
    for option, values in (
        ("--samples", ["1", "4"]),
        ("--space", ["tangent", "object"]),
        ("--green", ["opengl", "directx"]),
        ("--dilate", ["0", "2"]),
        ("--method", ["exact", "seed", "mikktspace"]),
        ("--distance", ["2%", "0.05", "10%", "0.001"]),
    ):
        if rng.random() < 0.3:
            args += [option, rng.choice(values)]
    if rng.random() < 0.15:
        args += ["--cage", low]  # the same triangles and UVs: rays from LOW's own points
    if suffix == ".png" and rng.random() < 0.4:
        args += ["--mesh-out", rng.choice(["out/low.glb", "out/low.gltf"])]
    if rng.random() < 0.3:
        args.append("--json")
    return Case("bake-map", seed, what, files=files, args=args, input=low, output=args[args.index("-o") + 1])


def case_batch(bases: Bases, seed: int) -> Case:
    """batch over a tree of several damaged and good assets (and a LOW/HIGH pair)."""
    rng = random.Random(f"batch:{seed}")
    files, parts = {}, []
    for j in range(rng.choice([2, 3, 4])):
        kind = rng.choice(["good", "gltf-json", "payload", "mesh-text", "pair"])
        if kind == "good":
            name = rng.choice(["torus.obj", "torus.ply", "torus.off"])
            files[f"src/g{j}/{name}"] = bases.meshes[name]
            parts.append(f"g{j}/{name} good")
        elif kind == "pair":
            files[f"src/p{j}/rock_low.obj"] = bases.meshes["torus.obj"]
            files[f"src/p{j}/rock_high.ply"] = bases.high_ply
            if rng.random() < 0.5:
                data, how = _mutate_binary(bases.high_ply, rng, "rock_high.ply")
                files[f"src/p{j}/rock_high.ply"] = data
                parts.append(f"p{j} pair, high {how}")
            else:
                parts.append(f"p{j} pair")
        else:
            inner = MAKERS[kind](bases, seed * 10 + j)
            for relative, data in inner.files.items():
                files[f"src/d{j}/{relative}"] = data
            parts.append(f"d{j} {kind} {inner.name}"[:80])
    args = ["batch", "src", "-o", "out/tree", "-q", "-j", "1"]
    if rng.random() < 0.3:
        args += ["--format", "gltf"]
    if rng.random() < 0.3:
        args.append("--validate")
    if rng.random() < 0.5:
        args += ["--bake-maps", "--size", rng.choice(["16", "8x24"])]
        if rng.random() < 0.3:
            args += rng.choice([["--space", "object"], ["--depth", "16"], ["--green", "directx"], ["--samples", "4"]])
    if rng.random() < 0.3:
        args += ["--report", "out/report.json"]
    if rng.random() < 0.2:
        args += ["--method", "mikktspace", "--replace-tangents"]
    return Case("batch", seed, "; ".join(parts), files=files, args=args, input="src", meta={"timeout": 180.0})


MAKERS = {
    "gltf-json": case_gltf_json,
    "payload": case_payload,
    "uri": case_uri,
    "mesh-text": case_mesh_text,
    "image": case_image,
    "options": case_options,
    "convert": case_convert,
    "bake-map": case_bake_map,
    "batch": case_batch,
}


def make_cases(bases: Bases, count: int, seed: int = 0, families=FAMILIES) -> list[Case]:
    """``count`` cases spread over the families in turn; case k of a family has seed seed + k
    (so a run of fewer families repeats exactly those families' cases of a full run)."""
    cases = []
    for k in range(count):
        family = families[k % len(families)]
        cases.append(MAKERS[family](bases, seed + k // len(families)))
    return cases
