"""What ``convert`` does, in order (docs/convert.md):

1. read the map (codes and bit depth) and decode every texel to a vector: undo sRGB damage on
   the codes (``--linearize`` / ``--delinearize``), n = 2c − 1 (or n = c for signed float data),
   z = sqrt(max(0, 1 − x² − y²)) for two-channel maps;
2. with a mesh: load it, prepare it and give it tangents (``mesh.bake_asset``), pick the
   primitives that sample this map, take their UVs through the material's KHR_texture_transform;
3. decide the input's green convention (``auto``: the curl test of validate, on the islands'
   interiors with a mesh) and bring tangent-space vectors to OpenGL (+Y up);
4. with a change of basis: rasterize the UV triangles (``tangentbake/uvraster.py``) and move every covered
   texel from its input basis (the source tangents, or object space) to its output basis
   (the mesh's tangents, or object space), normalized (``space.py``); texels no triangle covers
   keep their vector;
5. renormalize (asked, or after undoing sRGB damage), dilate (``dilate.py``), apply the output
   green convention, encode at the output depth and channels, write atomically.

Nothing is written until every step has succeeded.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from .. import green_names
from ..bake.options import METHODS
from ..errors import InputError, OptionsError, TangentbakeError
from ..uvraster import Rasterization, rasterize
from . import image as io
from .options import ConvertOptions
from .space import Basis, corner_attributes, frame, normalize, to_object, to_tangent

UV_MATCH = 1e-5  # corner UVs of a --from-tangents mesh may differ by this much (float32 storage, OBJ text)
GREEN_NAMES = green_names.ALIASES  # validate's verdict codes -> convert's spellings


def decode(source: io.SourceMap, options: ConvertOptions) -> np.ndarray:
    """(3, h·w) float64 vectors of every texel as stored (green not yet touched)."""
    from ..gltf.material import linear_to_srgb, srgb_to_linear

    curve = srgb_to_linear if options.linearize else linear_to_srgb if options.delinearize else None
    k = min(source.channels, 3)
    vectors = np.zeros((3, source.width * source.height), dtype=np.float64)
    if source.depth == "float":
        for c in range(k):
            value = source.codes[:, c].astype(np.float64)
            if source.signed:
                vectors[c] = value
            else:
                if curve is not None:
                    value = curve(value)
                vectors[c] = 2.0 * value - 1.0
    else:
        top = io.MAX_CODE[source.depth]
        levels = np.arange(top + 1, dtype=np.float64) / float(top)
        if curve is not None:
            levels = curve(levels)
        table = 2.0 * levels - 1.0  # the same bits as 2 (code / top) - 1 per texel
        for c in range(k):
            vectors[c] = table[source.codes[:, c]]
    if source.channels == 2:
        x, y = vectors[0], vectors[1]
        vectors[2] = np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))
    return vectors


# --------------------------------------------------------------------------- the mesh side


class MeshSide:
    """The primitives a map is converted through: sampled UV triangles and corner frames."""

    def __init__(self, path: str, primitives: list, sampled_uvs: list, reports: list[dict]):
        self.path = path
        self.primitives = primitives
        self.sampled_uvs = sampled_uvs  # per primitive, (n, 2): the UVs the map is sampled at
        self.uv_triangles = np.concatenate([uv[p.faces] for p, uv in zip(primitives, sampled_uvs)])
        self.reports = reports
        self.target: Basis | None = None
        self.source: Basis | None = None


def _normal_texture(asset, primitive):
    """The normalTexture textureInfo of a glTF primitive's material, or None."""
    from ..gltf.material import normal_texture_info

    return normal_texture_info(asset, primitive)


def _samples_image(asset, info, image_index: int) -> bool:
    """True when the textureInfo's texture shows ``images[image_index]``."""
    from ..gltf.material import texture_sources

    return any(index == image_index for index, _, _ in texture_sources(asset.gltf, info.get("index")))


def _samples_file(asset, info, image_path: str) -> bool:
    """True when the textureInfo's image is the file ``image_path``."""
    from ..gltf.material import image_path as file_of
    from ..gltf.material import texture_sources

    document = asset.gltf
    for index, _, _ in texture_sources(document, info.get("index")):
        try:
            target = file_of(document, index)
            if target is not None and target.is_file() and os.path.samefile(target, image_path):
                return True
        except (TangentbakeError, OSError, ValueError):
            continue
    return False


def load_mesh_side(options: ConvertOptions, image_path: str | None, image_index: int | None = None) -> MeshSide:
    """Load ``options.mesh`` and the tangents the conversion reads the map through: the
    primitives whose material samples the file ``image_path`` (or, in the glTF ``options.mesh``
    itself, its ``images[image_index]``)."""
    from .. import ingest
    from ..gltf.material import apply_uv_transform, uv_transform
    from .mesh import bake_asset

    asset = ingest.load(options.mesh)
    target_method = options.method
    primitives = bake_asset(options.mesh, target_method, unwrap=options.unwrap, asset=asset)

    source = None
    source_name = options.from_tangents
    if source_name is not None:
        if source_name in METHODS:
            source = bake_asset(options.mesh, source_name, unwrap=options.unwrap, asset=asset)
        else:
            source = _source_mesh(source_name, options, primitives)

    # The primitives whose material samples this very file; all of them when none names it.
    infos = [_normal_texture(asset, p) for p in asset.primitives]
    if image_index is not None:
        chosen = [i for i, info in enumerate(infos) if info is not None and _samples_image(asset, info, image_index)]
        if not chosen:
            raise InputError(options.mesh, f"no primitive's normalTexture samples images[{image_index}]")
    else:
        chosen = [i for i, info in enumerate(infos) if info is not None and _samples_file(asset, info, image_path)]
    if not chosen:
        chosen = list(range(len(primitives)))
    sampled, reports = [], []
    for i in chosen:
        p, info = primitives[i], infos[i]
        matrix = uv_transform(info) if info is not None else None
        sampled.append(apply_uv_transform(p.uvs, matrix))
        reports.append(
            {
                "name": p.name,
                "triangles": p.face_count,
                "tangents": p.stats.tangent_source,
                "texcoord": p.texcoord,
                "uv_transform": matrix is not None,
                **({"source_tangents": source[i].stats.tangent_source} if source is not None else {}),
            }
        )
    side = MeshSide(str(options.mesh), [primitives[i] for i in chosen], sampled, reports)
    if options.to_space == "tangent":
        side.target = Basis.of(side.primitives)
    if options.from_space == "tangent":
        side.source = Basis.of([source[i] for i in chosen]) if source is not None else Basis.of(side.primitives)
    return side


def _source_mesh(path: str, options: ConvertOptions, primitives: list) -> list:
    """The primitives of a --from-tangents mesh file, checked against the mesh's."""
    from .. import ingest
    from .mesh import bake_asset

    if not Path(path).exists():
        raise InputError(path, f"--from-tangents: neither a tangent method ({', '.join(METHODS)}) nor an existing mesh file")
    asset = ingest.load(path)
    for primitive in asset.primitives:
        if primitive.tangents is None:
            raise InputError(
                path,
                f"{primitive.name} has no TANGENT: --from-tangents needs the tangents the map was made "
                f"for (or name the method: {', '.join(METHODS)})",
            )
    source = bake_asset(path, None, unwrap=options.unwrap, asset=asset)
    if len(source) != len(primitives):
        raise InputError(
            path,
            f"has {len(source)} primitive(s) but {options.mesh} has {len(primitives)}: --from-tangents "
            "needs a mesh with the same triangles and UVs",
        )
    for theirs, ours in zip(source, primitives):
        if theirs.face_count != ours.face_count:
            raise InputError(
                path,
                f"{theirs.name} has {theirs.face_count} triangles but {options.mesh}'s {ours.name} has "
                f"{ours.face_count}: --from-tangents needs a mesh with the same triangles and UVs",
            )
        difference = float(np.max(np.abs(theirs.uvs[theirs.faces] - ours.uvs[ours.faces]), initial=0.0))
        if not difference <= UV_MATCH:
            raise InputError(
                path,
                f"{theirs.name}: its UVs differ from {options.mesh}'s by up to {difference:.3g} (more than "
                f"{UV_MATCH:g}): --from-tangents needs a mesh with the same triangles and UVs",
            )
    return source


# --------------------------------------------------------------------------- green


def detect_green(vectors: np.ndarray, source: io.SourceMap, side: MeshSide | None) -> dict:
    """validate's green verdict on the decoded map (island interiors with a mesh)."""
    from ..validate.green import green_convention
    from ..validate.options import Thresholds

    thresholds = Thresholds()
    h, w = source.height, source.width
    valid = np.ones((h, w), dtype=bool)
    labels = None
    if side is not None:
        from ..validate.islands import MeshUV, build_islands

        meshes = [MeshUV(p.name, p.positions, uv, p.faces) for p, uv in zip(side.primitives, side.sampled_uvs)]
        islands = build_islands(meshes, w, h, thresholds)
        if islands.usable and np.count_nonzero(islands.labels >= 0) >= 64:
            valid = islands.interior
            labels = islands.labels
    normals = np.stack([vectors[0].reshape(h, w), vectors[1].reshape(h, w), vectors[2].reshape(h, w)], axis=-1)
    verdict = green_convention(normals, valid, thresholds, labels)
    return {
        "verdict": verdict.verdict,
        "reason": verdict.reason,
        "median_score": None if verdict.median_score is None else round(verdict.median_score, 4),
        "tiles_voting": verdict.tiles_voting,
        "tiles_agreeing": verdict.tiles_agreeing,
    }


# --------------------------------------------------------------------------- the conversion


def _change_basis(vectors, covered, texels, triangles, values, source, target) -> int:
    """Move texels from the input basis to the output basis (in place); ``source`` / ``target``
    are (Basis, slot) or None for object space. Returns how many texels have no usable frame
    (left as they were, and not covered)."""
    v = np.zeros((3, len(texels)), dtype=np.float64)
    for c in range(3):
        np.take(vectors[c], texels, out=v[c])
    if source is not None:
        basis, slot = source
        v = to_object(*frame(values, slot), basis.w[triangles], v)
    bad = None
    if target is not None:
        basis, slot = target
        v, bad = to_tangent(*frame(values, slot), basis.w[triangles], v)
    v, zero = normalize(v)
    bad = zero if bad is None else bad | zero
    singular = int(np.count_nonzero(bad))
    if singular:
        texels, v = texels[~bad], v[:, ~bad]
    for c in range(3):
        vectors[c][texels] = v[c]
    covered[texels] = True
    return singular


def convert_map(input_path, output_path, options: ConvertOptions = ConvertOptions()) -> dict:
    """Convert the normal map ``input_path`` as ``options`` say and write ``output_path``.

    Returns the summary (what ``--json`` prints). Raises InputError / OptionsError / OutputError
    (one line each) before anything is written.
    """
    started = time.perf_counter()
    input_path, output_path = os.fspath(input_path), os.fspath(output_path)
    io.check_output_path(output_path)
    if options.mesh is not None and not Path(options.mesh).exists():
        raise InputError(options.mesh, "file not found")
    source = io.read_source(input_path)
    timings = {"read": time.perf_counter() - started}
    depth = io.output_depth(output_path, source, options.depth)
    pixels, summary = convert_source(
        source, options, depth, lambda: load_mesh_side(options, input_path) if options.mesh is not None else None, timings
    )
    mark = time.perf_counter()
    written = io.write_output(output_path, pixels)
    timings["write"] = timings.get("write", 0.0) + time.perf_counter() - mark
    timings["total"] = time.perf_counter() - started
    return {
        "input": input_path,
        "output": output_path,
        "files": written,
        **summary,
        "output_format": {**summary["output_format"], "format": Path(output_path).suffix.lower().lstrip(".")},
        "timings": {k: round(v, 6) for k, v in timings.items()},
    }


def convert_source(
    source: io.SourceMap, options: ConvertOptions, depth: str, mesh_side, timings: dict
) -> tuple[np.ndarray, dict]:
    """The conversion itself, on a map already read: returns the (h, w, k) output codes and the
    summary's fields about the texels (``operations``, formats, ``green``, ``texels``, ``mesh``,
    ...; no paths, no timings). ``mesh_side()``: the MeshSide to convert through, or None.
    ``timings`` gets each step's seconds. Shared by map files (:func:`convert_map`) and the maps
    of a glTF (tangentbake/convert/gltf_maps.py)."""
    input_path = source.path
    if source.signed and (options.linearize or options.delinearize):
        raise OptionsError(
            f"{input_path}: signed float data has no sRGB encoding to undo (--linearize / --delinearize apply to 0..1 data)"
        )
    channels = options.channels or ("rg" if source.channels == 2 else "rgb")
    mark = time.perf_counter()
    vectors = decode(source, options)
    timings["decode"] = time.perf_counter() - mark

    side = None
    if options.mesh is not None:
        mark = time.perf_counter()
        side = mesh_side()
        timings["mesh"] = time.perf_counter() - mark

    # Green: tangent-space vectors are held in OpenGL (+Y up) from here on.
    green = {"from": None, "to": None, "detected": None}
    input_green = options.input_green
    if input_green == "auto":
        mark = time.perf_counter()
        detected = detect_green(vectors, source, side)
        timings["green"] = time.perf_counter() - mark
        green["detected"] = detected
        if detected["verdict"] not in GREEN_NAMES:
            raise InputError(
                input_path,
                f"cannot tell the green convention ({detected['reason']}); pass --from-green opengl or --from-green directx",
            )
        input_green = GREEN_NAMES[detected["verdict"]]
    green["from"] = input_green
    if input_green == "directx":
        vectors[1] *= -1.0
    if options.to_space == "tangent":
        green["to"] = options.green or input_green or "opengl"

    total = source.width * source.height
    covered = np.zeros((source.height, source.width), dtype=bool)
    counts = {"total": total, "covered": total, "dilated": 0, "kept": 0, "singular": 0}
    raster = None
    if side is not None:
        mark = time.perf_counter()
        raster = Rasterization(source.width, source.height)
        flat_covered = covered.reshape(-1)
        bases = [b for b in (side.source, side.target) if b is not None] if options.changes_space else []
        attributes, slots = corner_attributes(bases) if bases else (None, [])
        ends = {}
        if side.source is not None and options.changes_space:
            ends["source"] = (side.source, slots[0])
        if side.target is not None and options.changes_space:
            ends["target"] = (side.target, slots[-1])
        for part in rasterize(side.uv_triangles, source.width, source.height, raster, attributes):
            if options.changes_space:
                counts["singular"] += _change_basis(
                    vectors, flat_covered, part.texels, part.triangles, part.values, ends.get("source"), ends.get("target")
                )
            else:
                flat_covered[part.texels] = True
        counts["covered"] = int(np.count_nonzero(covered))
        timings["convert"] = time.perf_counter() - mark
    else:
        covered[:] = True

    renormalize = options.renormalize or options.linearize or options.delinearize
    if renormalize:
        vectors, zero = normalize(vectors)
        vectors[2, zero] = 1.0  # a zero vector has no direction: flat (0, 0, 1)

    if options.dilate:
        from .dilate import dilate

        mark = time.perf_counter()
        filled = dilate(vectors, covered, options.dilate, options.dilate_neighbours)
        counts["dilated"] = int(np.count_nonzero(filled))
        timings["dilate"] = time.perf_counter() - mark
    counts["kept"] = total - counts["covered"] - counts["dilated"]

    if green["to"] == "directx":
        vectors[1] *= -1.0

    mark = time.perf_counter()
    pixels = _encode(vectors, source, depth, channels)
    del vectors
    out_layout = {2: "rg", 3: "rgb", 4: "rgba"}[pixels.shape[1]]
    operations = _operations(options, source, side, green, renormalize, depth, out_layout)
    timings["write"] = time.perf_counter() - mark

    summary = {
        "operations": operations,
        "input_format": source.describe(),
        "output_format": {
            "width": source.width,
            "height": source.height,
            "channels": out_layout,
            "depth": depth,
            "format": None,
            "encoding": "signed" if (depth == "float" and source.signed) else "unorm",
        },
        "green": green,
        "space": {"from": options.from_space, "to": options.to_space},
        "texels": counts,
        "mesh": None,
        "method": None,
        "from_tangents": options.from_tangents,
    }
    if side is not None:
        summary["mesh"] = side.path
        summary["method"] = _target_name(side)
        summary["primitives"] = side.reports
        summary["raster"] = {
            "triangles": raster.triangles,
            "degenerate_uv_triangles": raster.degenerate,
            "tiled_triangles": raster.tiled,
            "contested_claims": raster.contested,
        }
    return pixels.reshape(source.height, source.width, -1), summary


def _operations(options, source, side, green, renormalize, depth, layout) -> list[str]:
    """What was done to the texels, in the order it was done."""
    operations = []
    if options.linearize:
        operations.append("linearize")
    if options.delinearize:
        operations.append("delinearize")
    if green["from"] is not None and green["to"] is not None and green["from"] != green["to"]:
        operations.append(f"green {green['from']} -> {green['to']}")
    if options.from_space == "object":
        operations.append(f"object -> tangent ({_target_name(side)} tangents)")
    elif options.to_space == "object":
        operations.append(f"tangent ({options.from_tangents or _target_name(side)} tangents) -> object")
    elif options.from_tangents is not None:
        operations.append(f"rebase {options.from_tangents} tangents -> {_target_name(side)} tangents")
    if renormalize:
        operations.append("renormalize")
    if options.dilate:
        operations.append(f"dilate {options.dilate} ({options.dilate_neighbours} neighbours)")
    if options.from_space == "object" and green["to"] == "directx":
        operations.append("green -> directx")
    if depth != source.depth:
        operations.append(f"depth {source.depth} -> {depth}")
    if layout != source.layout:
        operations.append(f"channels {source.layout} -> {layout}")
    return operations


def _target_name(side: MeshSide) -> str:
    sources = sorted({r["tangents"] for r in side.reports})
    return sources[0] if len(sources) == 1 else "+".join(sources)


def _encode(vectors: np.ndarray, source: io.SourceMap, depth: str, channels: str) -> np.ndarray:
    """(h·w, k) codes of the vectors at ``depth``, with the input's alpha where kept."""
    keep_alpha = source.channels == 4 and channels == "rgb"
    k = (2 if channels == "rg" else 3) + (1 if keep_alpha else 0)
    signed = depth == "float" and source.signed
    dtype = io.DTYPE[depth]
    pixels = np.zeros((vectors.shape[1], k), dtype=dtype)
    for c in range(2 if channels == "rg" else 3):
        pixels[:, c] = io.encode(vectors[c], depth, signed)
    if keep_alpha:
        pixels[:, 3] = io.convert_alpha(source.codes[:, 3], source.depth, depth)
    return pixels
