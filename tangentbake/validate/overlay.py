"""``validate --overlay OUT.png``: a normal map with the texels behind its findings drawn over it.

The picture is the map's own RGB at 8 bits (16-bit codes rounded to 8, float data as (n + 1) / 2,
a two-channel map with blue 255, alpha dropped). Over it, for each finding of that map:

* per-texel findings tint the texels their test flags (tangentbake/validate/normalmap.py's
  ``texel_masks``, the tests the finding counts) halfway to the finding's colour,
  ``(map + colour + 1) // 2`` per channel;
* island findings outline the islands they name (their texels with a neighbour outside the
  island) in full colour, or tint them;
* any other finding with a texel region outlines the region's rectangle in white.

A map with no such finding gives back exactly the map. :data:`LEGEND` is the colour legend
(docs/validate.md shows it); later rows draw over earlier ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError, OptionsError

# code -> (texel_masks key, or "islands" / "island-outline", RGB, what is drawn)
LEGEND: dict[str, tuple[str, tuple[int, int, int], str]] = {
    "NORMALMAP_NOT_UNIT": ("not_unit", (255, 128, 0), "orange tint: texels not unit length within the quantization"),
    "NORMALMAP_CLIPPED": ("clipped", (255, 255, 0), "yellow tint: texels with R or G at 0 or full scale"),
    "NORMALMAP_NEGATIVE_Z": ("nonpositive", (255, 0, 0), "red tint: texels with z <= 0"),
    "NORMALMAP_INTO_SURFACE": ("into", (255, 0, 0), "red tint: texels pointing clearly into the surface"),
    "NORMALMAP_OBJECT_SPACE": ("into", (255, 0, 0), "red tint: texels pointing clearly into the surface"),
    "NORMALMAP_NOT_FINITE": ("not_finite", (255, 0, 255), "magenta tint: NaN or infinite texels"),
    "NORMALMAP_ISLANDS_MIXED_GREEN": ("islands", (0, 64, 255), "blue tint: the islands voting for the other convention"),
    "NORMALMAP_PADDING_SHORT": ("island-outline", (0, 255, 255), "cyan outline: islands with too little edge padding"),
}
REGION_COLOUR = (255, 255, 255)  # white outline: the region of any other finding that names one


def check_overlay_target(inputs: list[str], path: str) -> None:
    """Refuse an --overlay the run cannot write, before any work."""
    if len(inputs) != 1 or Path(inputs[0]).is_dir():
        raise OptionsError("--overlay draws one map: give one input file")
    target = Path(path)
    if target.suffix.lower() != ".png":
        raise OptionsError(f"{path}: --overlay writes a .png")
    if not target.absolute().parent.is_dir():
        raise OptionsError(f"{path}: the overlay's folder does not exist")


def base_rgb(image) -> np.ndarray:
    """(h, w, 3) uint8: the map's RGB as the overlay shows it under the marks."""
    raw = image.raw[0]
    h, w, k = raw.shape
    rgb = np.full((h, w, 3), 255, dtype=np.uint8)
    channels = 2 if image.two_channel else min(3, k)
    values = raw[..., :channels]
    if raw.dtype == np.uint8:
        rgb[..., :channels] = values
    elif raw.dtype == np.uint16:
        rgb[..., :channels] = np.rint(values.astype(np.float64) / 257.0).astype(np.uint8)
    else:
        c = np.nan_to_num(values.astype(np.float64), nan=0.0, posinf=1.0, neginf=-1.0)
        if float(np.min(c, initial=0.0)) < -1e-3:  # signed vectors
            c = (c + 1.0) * 0.5
        rgb[..., :channels] = np.rint(np.clip(c, 0.0, 1.0) * 255.0).astype(np.uint8)
    return rgb


def _tint(rgb: np.ndarray, mask: np.ndarray, colour) -> None:
    if mask.any():
        mixed = (rgb[mask].astype(np.uint16) + np.asarray(colour, dtype=np.uint16) + 1) // 2
        rgb[mask] = mixed.astype(np.uint8)


def _border(inside: np.ndarray) -> np.ndarray:
    """Texels of ``inside`` with a 4-neighbour outside it (or at the image's edge)."""
    padded = np.pad(inside, 1, constant_values=False)
    interior = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    return inside & ~interior


def render(image, findings: list, options, islands=None, decoding: str = "standard") -> np.ndarray:
    """The overlay of one map: (h, w, 3) uint8."""
    from .normalmap import texel_masks

    rgb = base_rgb(image)
    codes = {f.code for f in findings}
    masks = None
    for code, (kind, colour, _) in LEGEND.items():
        if code not in codes:
            continue
        if kind in ("islands", "island-outline"):
            if islands is None or not islands.usable:
                continue
            ids = {int(i) for f in findings if f.code == code for i in f.location.get("islands", [])}
            chosen = np.isin(islands.labels, sorted(ids))
            if kind == "islands":
                _tint(rgb, chosen, colour)
            else:
                rgb[_border(chosen)] = colour
            continue
        if masks is None:
            masks = texel_masks(image, options, islands, decoding)
        _tint(rgb, masks[kind], colour)
    h, w = rgb.shape[:2]
    for f in findings:
        region = f.location.get("region")
        if f.code in LEGEND or region is None or f.location.get("mip", 0) != 0:
            continue
        x0, y0, x1, y1 = (int(v) for v in region)
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        if x1 <= x0 or y1 <= y0:
            continue
        box = np.zeros((h, w), dtype=bool)
        box[y0:y1, x0:x1] = True
        rgb[_border(box)] = REGION_COLOUR
    return rgb


def _maps(file, options, normal_map):
    """(name suffix, MapImage, IslandMap or None, findings, decoding) of every map ``file`` checked."""
    from .image import read_map
    from .islands import MeshUV, build_islands

    def decoding_of(key, value):
        for entry in file.images:
            if entry.get(key) == value:
                return entry.get("decoding", "standard")
        return "standard"

    if file.kind == "image":
        image = read_map(file.path, max_pixels=options.max_pixels)
        found = [f for f in file.findings if f.location.get("image") == file.path or "image" not in f.location]
        yield None, image, None, found, decoding_of("image", file.path)
        return
    if file.kind == "mesh":
        if normal_map is None:
            return
        from .. import ingest

        asset = ingest.load(file.path)
        image = read_map(normal_map, max_pixels=options.max_pixels)
        meshes = [MeshUV(p.name, p.positions, p.uvs, p.faces) for p in asset.primitives if p.uvs is not None]
        islands = build_islands(meshes, image.width, image.height, options.thresholds) if meshes and options.mesh_checks else None
        found = [f for f in file.findings if f.location.get("image") == str(normal_map)]
        yield None, image, islands, found, decoding_of("image", str(normal_map))
        return
    from ..gltf.material import normal_texture_info, texture_sources
    from ..gltf.reader import read_gltf
    from .image import read_map_bytes
    from .run import _image_label, _uv_transform

    asset = read_gltf(file.path)
    document = asset.gltf
    users: dict[int, list] = {}
    for primitive in asset.primitives:
        info = normal_texture_info(asset, primitive)
        if info is not None:
            for source, _, _ in texture_sources(document, info.get("index")):
                users.setdefault(source, []).append((primitive, _uv_transform(info)))
    checked = [int(entry["pointer"].rsplit("/", 1)[1]) for entry in file.images if "pointer" in entry and "width" in entry]
    for index in checked:
        label, mime, data, target = _image_label(document, index)
        if data is not None:
            image = read_map_bytes(data, label, document.path, mime, max_pixels=options.max_pixels)
        else:
            image = read_map(target, name=label, report_path=document.path, max_pixels=options.max_pixels)
        meshes = [
            MeshUV(p.name, p.positions, transform(p.uvs) if transform else p.uvs, p.faces)
            for p, transform in users.get(index, [])
            if p.uvs is not None
        ]
        islands = build_islands(meshes, image.width, image.height, options.thresholds) if meshes and options.mesh_checks else None
        pointer = f"/images/{index}"
        found = [f for f in file.findings if f.location.get("pointer") == pointer]
        yield f".image{index}", image, islands, found, decoding_of("pointer", pointer)


def write_overlays(file, options, path: str, normal_map=None) -> list[str]:
    """Draw the overlay of each map ``file`` (a validate FileReport) checked and write it to
    ``path`` (one map) or ``path`` with ``.imageN`` before its suffix (a glTF's several maps)."""
    from ..io.images import AtomicOutputs

    maps = list(_maps(file, options, normal_map))
    if not maps:
        raise InputError(file.path, "no normal map was checked, so there is nothing to draw (--overlay)")
    outputs = AtomicOutputs()
    target = Path(path)
    for suffix, image, islands, found, decoding in maps:
        name = target if len(maps) == 1 or suffix is None else target.with_name(target.stem + suffix + target.suffix)
        outputs.add(name, render(image, found, options, islands, decoding))
    return outputs.commit()
