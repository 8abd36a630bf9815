"""Generated normal-map fixtures for the validate tests: analytic height fields rendered to maps
in both green conventions, 8 and 16 bit, and the damaged copies users actually ship.

Nothing here is stored as a binary: every file is written into a pytest tmp_path on demand.

Conventions (research notes §3.2): image rows r grow downward; an OpenGL (+Y up) map of a
height field h stores n ~ (-dh/dx, +dh/dr, 1), a DirectX map negates the green component.

DDS: OpenImageIO 3.2 reads DDS but cannot write it, so this module writes its own: uncompressed
32-bit BGRA/BGRX with a mip chain, and BC5 (ATI2: two BC4 blocks per 4x4 texels, red then
green) with a small whole-array BC4 encoder (endpoints = block min and max, 8-value palette,
nearest index). That is the encoder texconv's fast path uses too; it is not quality-optimal,
which makes it a fair stand-in for real block compression error.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

# --- height fields ----------------------------------------------------------------------------


def bumps(size: int = 512, count: int = 60, seed: int = 1) -> np.ndarray:
    """Random Gaussian bumps and dents on a periodic square (wrapped distances)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    h = np.zeros((size, size))
    for cx, cy, radius, sign in zip(
        rng.uniform(0, size, count),
        rng.uniform(0, size, count),
        rng.uniform(size / 40, size / 10, count),
        rng.choice([-1.0, 1.0], count),
    ):
        dx = (x - cx + size / 2) % size - size / 2
        dy = (y - cy + size / 2) % size - size / 2
        h += sign * radius * 0.6 * np.exp(-(dx * dx + dy * dy) / (2 * radius * radius))
    return h


def fractal(size: int = 512, beta: float = 2.2, seed: int = 2, amplitude: float = 12.0) -> np.ndarray:
    """Periodic fractal noise by spectral synthesis (amplitude ~ 1 / f^(beta / 2))."""
    rng = np.random.default_rng(seed)
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    spectrum = (rng.normal(size=f.shape) + 1j * rng.normal(size=f.shape)) / f ** (beta / 2)
    spectrum[0, 0] = 0.0
    h = np.fft.irfft2(spectrum, s=(size, size))
    return h / np.abs(np.gradient(h)[0]).max() * amplitude * 0.05


def egg_crate(size: int = 512, periods: int = 8, depth: float = 6.0) -> np.ndarray:
    """sin(x) sin(y): saddles between bumps (has a cross derivative, unlike a separable sum)."""
    t = 2 * np.pi * periods * np.arange(size) / size
    return depth * np.sin(t)[None, :] * np.sin(t)[:, None]


def bricks(
    size: int = 512, angle_degrees: float = 0.0, brick=(64.0, 32.0), mortar: float = 4.0, depth: float = 3.0
) -> np.ndarray:
    """Raised bricks with bevelled mortar grooves, optionally rotated."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    a = np.radians(angle_degrees)
    u = np.cos(a) * x + np.sin(a) * y
    v = -np.sin(a) * x + np.cos(a) * y
    row = np.floor(v / brick[1])
    u = u + (row % 2) * brick[0] / 2
    du = np.minimum(u % brick[0], brick[0] - u % brick[0])
    dv = np.minimum(v % brick[1], brick[1] - v % brick[1])
    edge = np.minimum(du, dv)
    return depth * np.clip((edge - mortar / 2) / mortar, 0.0, 1.0)


def ridges(size: int = 512, periods: int = 10, depth: float = 6.0) -> np.ndarray:
    """One-directional relief h = sin(x): no information about green at all."""
    t = 2 * np.pi * periods * np.arange(size) / size
    return np.broadcast_to(depth * np.sin(t)[None, :], (size, size)).copy()


def separable(size: int = 512, periods: int = 8, depth: float = 6.0) -> np.ndarray:
    """h = cos(x) - cos(y): separable, no cross derivative, curl score exactly 0 under both hypotheses."""
    t = 2 * np.pi * periods * np.arange(size) / size
    return depth * (np.cos(t)[None, :] - np.cos(t)[:, None])


HEIGHT_FIELDS = {
    "bumps": bumps,
    "fractal": fractal,
    "egg_crate": egg_crate,
    "bricks": bricks,
    "bricks_30": lambda size=512: bricks(size, 30.0),
}


# --- rendering and encoding -----------------------------------------------------------------


def normals_from_height(h: np.ndarray, convention: str = "gl") -> np.ndarray:
    """(h, w, 3) unit tangent-space normals of a height field (height in texel units)."""
    dh_dr, dh_dx = np.gradient(h)
    n = np.stack([-dh_dx, dh_dr if convention == "gl" else -dh_dr, np.ones_like(h)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def encode(n: np.ndarray, bits: int = 8) -> np.ndarray:
    """Codes c = round((n + 1) / 2 * max), the correct rounding of research notes §2.4."""
    top = 2**bits - 1
    return np.clip(np.rint((n + 1.0) * 0.5 * top), 0, top).astype(np.uint8 if bits == 8 else np.uint16)


def srgb_encode(c):
    c = np.clip(c, 0, 1)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def srgb_decode(c):
    c = np.clip(c, 0, 1)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def damage(codes: np.ndarray, kind: str, n: np.ndarray | None = None) -> np.ndarray:
    """A damaged copy of 8-bit codes: srgb_encoded, srgb_decoded, z_zero, green_flipped."""
    c = codes.astype(np.float64) / 255.0
    if kind == "srgb_encoded":
        return np.rint(srgb_encode(c) * 255).astype(np.uint8)
    if kind == "srgb_decoded":
        return np.rint(srgb_decode(c) * 255).astype(np.uint8)
    if kind == "green_flipped":
        out = codes.copy()
        out[..., 1] = 255 - out[..., 1]
        return out
    if kind == "z_zero":
        out = codes.copy()
        out[..., 2] = np.clip(np.rint(n[..., 2] * 255), 0, 255).astype(np.uint8)
        return out
    raise ValueError(kind)


def object_space_map(size: int = 512) -> np.ndarray:
    """Object-space normals of a sphere laid out equirectangularly (u = longitude, v = latitude)."""
    u = (np.arange(size) + 0.5) / size
    v = (np.arange(size) + 0.5) / size
    phi = 2 * np.pi * u[None, :]
    theta = np.pi * v[:, None]
    return np.stack(np.broadcast_arrays(np.sin(theta) * np.cos(phi), np.cos(theta), np.sin(theta) * np.sin(phi)), axis=-1)


# --- files ------------------------------------------------------------------------------------


def write_image(path: Path, codes: np.ndarray, **attributes) -> Path:
    """Write codes (uint8/uint16, (h, w, k)) with OpenImageIO; attributes go onto the spec."""
    import OpenImageIO as oiio

    path = Path(path)
    h, w = codes.shape[:2]
    k = 1 if codes.ndim == 2 else codes.shape[2]
    spec = oiio.ImageSpec(w, h, k, "uint8" if codes.dtype == np.uint8 else ("uint16" if codes.dtype == np.uint16 else "float"))
    if k in (2, 4):
        # Our data is not premultiplied: without this the PNG writer "un-premultiplies" colour by
        # alpha on the way out and a grey+alpha two-channel map's X is destroyed.
        spec.attribute("oiio:UnassociatedAlpha", 1)
    for key, value in attributes.items():
        spec.attribute(key.replace("__", ":"), value)
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), spec), out.geterror()
    assert out.write_image(np.ascontiguousarray(codes)), out.geterror()
    out.close()
    return path


def mip_chain(n: np.ndarray, levels: int | None = None, renormalize: bool = True) -> list[np.ndarray]:
    """Box-filtered mips of unit normals (renormalized unless told otherwise)."""
    chain = [n]
    while min(chain[-1].shape[:2]) > 1 and (levels is None or len(chain) < levels):
        a = chain[-1]
        b = 0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2])
        if renormalize:
            b = b / np.linalg.norm(b, axis=-1, keepdims=True)
        chain.append(b)
    return chain


_DDSD_CAPS, _DDSD_HEIGHT, _DDSD_WIDTH, _DDSD_PITCH, _DDSD_PIXELFORMAT, _DDSD_MIPMAPCOUNT, _DDSD_LINEARSIZE = (
    0x1,
    0x2,
    0x4,
    0x8,
    0x1000,
    0x20000,
    0x80000,
)
_DDPF_ALPHAPIXELS, _DDPF_FOURCC, _DDPF_RGB = 0x1, 0x4, 0x40
_DDSCAPS_COMPLEX, _DDSCAPS_TEXTURE, _DDSCAPS_MIPMAP = 0x8, 0x1000, 0x400000


def _dds_header(width: int, height: int, mips: int, pixel_format: bytes, first_size: int, compressed: bool) -> bytes:
    flags = _DDSD_CAPS | _DDSD_HEIGHT | _DDSD_WIDTH | _DDSD_PIXELFORMAT | (_DDSD_LINEARSIZE if compressed else _DDSD_PITCH)
    caps = _DDSCAPS_TEXTURE
    if mips > 1:
        flags |= _DDSD_MIPMAPCOUNT
        caps |= _DDSCAPS_MIPMAP | _DDSCAPS_COMPLEX
    header = struct.pack("<4sIIIIIII", b"DDS ", 124, flags, height, width, first_size, 0, mips)
    header += b"\0" * 44 + pixel_format + struct.pack("<IIIII", caps, 0, 0, 0, 0)
    assert len(header) == 128
    return header


def write_dds_bgra(path: Path, levels: list[np.ndarray]) -> Path:
    """Uncompressed 32-bit DDS (B8G8R8A8, alpha = 255) with the given uint8 (h, w, 3) mip levels."""
    pixel_format = struct.pack(
        "<II4sIIIII", 32, _DDPF_RGB | _DDPF_ALPHAPIXELS, b"\0\0\0\0", 32, 0x00FF0000, 0x0000FF00, 0x000000FF, 0xFF000000
    )
    body = b""
    for level in levels:
        h, w = level.shape[:2]
        bgra = np.concatenate([level[..., 2::-1], np.full((h, w, 1), 255, np.uint8)], axis=-1)
        body += np.ascontiguousarray(bgra).tobytes()
    h, w = levels[0].shape[:2]
    Path(path).write_bytes(_dds_header(w, h, len(levels), pixel_format, w * 4, compressed=False) + body)
    return Path(path)


def _bc4_blocks(channel: np.ndarray) -> bytes:
    """BC4 (unsigned) blocks of a uint8 (h, w) channel; h, w multiples of 4 (edges replicated before)."""
    h, w = channel.shape
    blocks = channel.reshape(h // 4, 4, w // 4, 4).transpose(0, 2, 1, 3).reshape(-1, 16).astype(np.int64)
    e0 = blocks.max(axis=1)
    e1 = blocks.min(axis=1)
    # Palette of the e0 > e1 mode: p0 = e0, p1 = e1, p2..p7 = ((8 - k) e0 + (k - 1) e1) / 7.
    weights0 = np.array([7, 0, 6, 5, 4, 3, 2, 1], dtype=np.float64) / 7.0
    palette = weights0[None, :] * e0[:, None] + (1.0 - weights0[None, :]) * e1[:, None]
    index = np.abs(blocks[:, :, None] - palette[:, None, :]).argmin(axis=2)
    index[e0 == e1] = 0
    packed = np.zeros(len(blocks), dtype=np.uint64)
    for k in range(16):
        packed |= index[:, k].astype(np.uint64) << np.uint64(3 * k)
    out = np.zeros((len(blocks), 8), dtype=np.uint8)
    out[:, 0] = e0
    out[:, 1] = e1
    for byte in range(6):
        out[:, 2 + byte] = ((packed >> np.uint64(8 * byte)) & np.uint64(0xFF)).astype(np.uint8)
    return out


def write_dds_bc5(path: Path, levels: list[np.ndarray]) -> Path:
    """BC5 (FourCC ATI2) DDS from uint8 (h, w, >=2) levels: red and green, blue dropped."""
    pixel_format = struct.pack("<II4sIIIII", 32, _DDPF_FOURCC, b"ATI2", 0, 0, 0, 0, 0)
    body = b""
    for level in levels:
        h, w = level.shape[:2]
        ph, pw = -(-h // 4) * 4, -(-w // 4) * 4
        padded = np.pad(level[..., :2], ((0, ph - h), (0, pw - w), (0, 0)), mode="edge")
        red, green = _bc4_blocks(padded[..., 0]), _bc4_blocks(padded[..., 1])
        body += np.concatenate([red, green], axis=1).tobytes()
    h, w = levels[0].shape[:2]
    first = max(1, -(-w // 4)) * max(1, -(-h // 4)) * 16
    Path(path).write_bytes(_dds_header(w, h, len(levels), pixel_format, first, compressed=True) + body)
    return Path(path)


# --- meshes with UV islands -----------------------------------------------------------------


def island_quads(rects, world_sizes=None):
    """Square quads in z = 0, one per UV rectangle (u0, v0, u1, v1); each quad is its own island.

    Returns positions (n, 3), uvs (n, 2), faces (m, 3). Quads sit side by side in world space;
    ``world_sizes`` scales each (default 1), which changes the texel density.
    """
    positions, uvs, faces = [], [], []
    for i, (u0, v0, u1, v1) in enumerate(rects):
        s = 1.0 if world_sizes is None else world_sizes[i]
        x = 2.0 * i
        base = 4 * i
        # Corner order: top-left, top-right, bottom-right, bottom-left in UV (v down); world y up.
        positions += [(x, s, 0), (x + s, s, 0), (x + s, 0, 0), (x, 0, 0)]
        uvs += [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]
        faces += [(base, base + 2, base + 1), (base, base + 3, base + 2)]
    return np.array(positions, float), np.array(uvs, float), np.array(faces, np.int64)


def island_map(size: int, rects, conventions, height=None, padding: int = 0, background=(0, 0, 0)) -> np.ndarray:
    """An 8-bit map with each UV rectangle filled from a height field in its own convention.

    Texels outside the rectangles are ``background``, except ``padding`` texels around each
    rectangle, which repeat its edge texels (dilation padding, as bakers do).
    """
    h = fractal(size, seed=5) if height is None else height
    out = np.zeros((size, size, 3), np.uint8)
    out[...] = background
    maps = {c: encode(normals_from_height(h, c)) for c in set(conventions)}
    for (u0, v0, u1, v1), convention in zip(rects, conventions):
        x0, x1 = int(round(u0 * size)), int(round(u1 * size))
        y0, y1 = int(round(v0 * size)), int(round(v1 * size))
        block = maps[convention][y0:y1, x0:x1]
        if padding:
            block = np.pad(block, ((padding, padding), (padding, padding), (0, 0)), mode="edge")
            ya, xa = y0 - padding, x0 - padding
            yb, xb = ya + block.shape[0], xa + block.shape[1]
            cy0, cx0 = max(ya, 0), max(xa, 0)
            out[cy0 : min(yb, size), cx0 : min(xb, size)] = block[cy0 - ya : min(yb, size) - ya, cx0 - xa : min(xb, size) - xa]
        else:
            out[y0:y1, x0:x1] = block
    # Island texels themselves always win over a neighbour's padding.
    for (u0, v0, u1, v1), convention in zip(rects, conventions):
        x0, x1 = int(round(u0 * size)), int(round(u1 * size))
        y0, y1 = int(round(v0 * size)), int(round(v1 * size))
        out[y0:y1, x0:x1] = maps[convention][y0:y1, x0:x1]
    return out


def write_gltf(folder: Path, name: str, positions, uvs, faces, image: Path | None, normals=None, tangents=None) -> Path:
    """A minimal .gltf + .bin with POSITION, NORMAL, TEXCOORD_0, optional TANGENT, one material
    whose normalTexture is ``image`` (a file next to the .gltf)."""
    import json

    folder = Path(folder)
    n = len(positions)
    normals = np.tile([0.0, 0.0, 1.0], (n, 1)) if normals is None else normals
    chunks, views, accessors = [], [], []

    def add(array, kind, component=5126, target=34962, minmax=False):
        data = np.ascontiguousarray(array, dtype="<f4" if component == 5126 else "<u4").tobytes()
        offset = sum(len(c) for c in chunks)
        chunks.append(data + b"\0" * ((-len(data)) % 4))
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data), "target": target})
        accessor = {"bufferView": len(views) - 1, "componentType": component, "count": int(len(array)), "type": kind}
        if minmax:
            accessor["min"] = [float(v) for v in np.asarray(array, np.float32).min(axis=0)]
            accessor["max"] = [float(v) for v in np.asarray(array, np.float32).max(axis=0)]
        accessors.append(accessor)
        return len(accessors) - 1

    attributes = {"POSITION": add(positions, "VEC3", minmax=True), "NORMAL": add(normals, "VEC3"), "TEXCOORD_0": add(uvs, "VEC2")}
    if tangents is not None:
        attributes["TANGENT"] = add(tangents, "VEC4")
    indices = add(np.asarray(faces).reshape(-1), "SCALAR", component=5125, target=34963)
    binary = b"".join(chunks)
    (folder / f"{name}.bin").write_bytes(binary)
    tree = {
        "asset": {"version": "2.0", "generator": "tangentbake tests"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": attributes, "indices": indices, "material": 0}]}],
        "materials": [{"normalTexture": {"index": 0}} if image is not None else {}],
        "buffers": [{"uri": f"{name}.bin", "byteLength": len(binary)}],
        "bufferViews": views,
        "accessors": accessors,
    }
    if image is not None:
        tree["textures"] = [{"source": 0}]
        tree["images"] = [{"uri": Path(image).name}]
    path = folder / f"{name}.gltf"
    path.write_text(json.dumps(tree))
    return path


def glb_image_bytes(path: Path, image_index: int) -> bytes:
    """The bytes of an image stored in a GLB's binary chunk (the test reads them itself, not
    through the code under test)."""
    import json

    data = Path(path).read_bytes()
    json_length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + json_length])
    offset = 20 + json_length
    bin_length = struct.unpack_from("<I", data, offset)[0]
    binary = data[offset + 8 : offset + 8 + bin_length]
    view = tree["bufferViews"][tree["images"][image_index]["bufferView"]]
    start = view.get("byteOffset", 0)
    return binary[start : start + view["byteLength"]]
