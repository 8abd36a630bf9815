"""What ``bake-map`` does, in order (docs/bake-map.md):

1. LOW through the pipeline exactly as ``bake`` writes it (``bake.run.bake_asset``: normals,
   UVs, tangents, the output contract), so the map is expressed in the very tangents written to
   ``--mesh-out`` or named in the report; HIGH loaded with its vertex normals (computed as
   preview computes them where it has none); a ``--cage`` checked against LOW.
2. LOW's UV triangles rasterized (``tangentbake/uvraster.py``) at the sample grid: each sample
   gets LOW's surface point, interpolated normal and tangent (and the cage's point).
3. One ray per sample (``raycast.py``): from P + d·N̂ toward −N̂ over 2d, or from the cage point
   through P to as far beyond it; the first hit on HIGH, ties to the lower triangle.
4. HIGH's vertex normals interpolated at the hit and normalized; a miss keeps LOW's own normal.
5. Into LOW's frame as a MikkTSpace renderer builds it per pixel (``convert/space.py``: the
   inverse of the unnormalized interpolated [T B N], B = w·cross(N, T)), normalized; the samples
   of a texel averaged and normalized; the green convention; dilation; encoding; one atomic write
   (and with ``--mesh-out`` LOW with the map as its normalTexture, written after the map).

Nothing is written until every step has succeeded.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from ..arrays import parallel_map
from ..errors import InputError, OptionsError, OutputError
from ..formats import GLTF_SUFFIXES
from ..io import progress
from .options import MISS_WARNING, OUTPUT_FORMATS, OVERLAP_LIMIT, BakeMapOptions, parse_distance

UV_MATCH = 1e-5  # corner UVs of a cage may differ from LOW's by this much (float32 storage, OBJ text)
ENCODE_BLOCK = 1 << 18  # texels per block of the encoding (threads, bounded temporaries)
BATCH = 1 << 18  # samples per ray-casting batch (bounded memory whatever the map's size; two in flight)
# zlib level 2 (with io/png.py's Up filter): a 4096^2 map in 0.6 s and 3.3 MB, against 2.8 s and
# 2.0 MB with libpng's defaults (level 6, adaptive filters); measured on a baked map (docs/bake-map.md)
PNG_LEVEL = 2


@dataclass
class Low:
    """LOW as baked: its primitives (bake's output), their concatenated corner attributes and w."""

    asset: object
    primitives: list
    changes: list
    reports: list
    uv_triangles: np.ndarray  # (m, 3, 2)
    corners: np.ndarray  # (m, 3, 9): position, normal, tangent xyz of each corner (12: and the cage's point)
    w: np.ndarray  # (m,) +-1
    cage: np.ndarray | None  # (m, 3, 3) cage corner positions, or None


def check_output(path, options: BakeMapOptions) -> str:
    """The depth the map at ``path`` is written with; refused before any work where the format
    cannot hold it."""
    suffix = Path(os.fspath(path)).suffix.lower()
    if suffix not in OUTPUT_FORMATS:
        raise OutputError(
            f"{os.fspath(path)}: cannot write '{suffix or 'no extension'}' files: the map must be {', '.join(OUTPUT_FORMATS)}"
        )
    allowed = OUTPUT_FORMATS[suffix]
    depth = options.depth or allowed[0]
    if depth not in allowed:
        raise OptionsError(
            f"--depth {depth}: {suffix} files hold {' or '.join(d + '-bit' if d != 'float' else d for d in allowed)} data"
        )
    folder = Path(os.fspath(path)).parent
    if not folder.is_dir():
        raise OutputError(f"{os.fspath(path)}: cannot write: folder '{folder}' does not exist")
    if options.mesh_out is not None:
        out = Path(options.mesh_out)
        if out.suffix.lower() not in GLTF_SUFFIXES:
            raise OutputError(f"{options.mesh_out}: the mesh output must end in .glb or .gltf")
        if not out.parent.is_dir():
            raise OutputError(f"{options.mesh_out}: the output folder does not exist")
        if suffix != ".png":
            raise OptionsError(f"--mesh-out {options.mesh_out}: a glTF normal map is a PNG; write the map as .png")
        if out.suffix.lower() == ".gltf":
            relative = os.path.relpath(os.path.realpath(path), os.path.realpath(out.parent))
            if relative.startswith(os.pardir):
                raise OptionsError(
                    f"--mesh-out {options.mesh_out}: a .gltf names its map by a URI inside its own folder; "
                    f"write the map into that folder (or below it), or write a .glb, which embeds the map"
                )
    return depth


def _bake_options(options: BakeMapOptions):
    from ..bake.options import BakeOptions, IngestOptions, TangentOptions

    method = options.method or TangentOptions().method
    return BakeOptions(
        ingest=IngestOptions(crease=options.crease, unwrap=options.unwrap),
        tangents=TangentOptions(method=method),
        overwrite=options.method is not None,
        morph_tangents=False,
    )


def load_low(path, options: BakeMapOptions, timings: dict) -> Low:
    """LOW baked as ``bake`` would write it with these options."""
    from .. import ingest
    from ..bake.run import bake_asset
    from ..gltf.material import apply_uv_transform, normal_texture_info, uv_transform

    mark = time.perf_counter()
    asset = ingest.load(path)
    timings["load_low"] = time.perf_counter() - mark
    mark = time.perf_counter()
    primitives, changes, reports = bake_asset(asset, _bake_options(options))
    timings["tangents"] = time.perf_counter() - mark
    if options.mesh_out is None and any(p.stats.unwrapped for p in primitives):
        raise InputError(
            path,
            "LOW has no UVs, and the map of an unwrap is only usable with the unwrapped mesh: give --mesh-out "
            "LOW_OUT.glb to write it beside the map (or --unwrap never to refuse such input)",
        )
    uv_triangles, corners, w = [], [], []
    for primitive in primitives:
        matrix = uv_transform(normal_texture_info(asset, primitive))
        uv_triangles.append(apply_uv_transform(primitive.uvs, matrix)[primitive.faces])
        faces = primitive.faces
        corners.append(
            np.concatenate([primitive.positions[faces], primitive.normals[faces], primitive.tangents[faces, :3]], axis=2)
        )
        w.append(np.where(primitive.tangents[faces[:, 0], 3] < 0.0, -1.0, 1.0))
    low = Low(asset, primitives, changes, reports, np.concatenate(uv_triangles), np.concatenate(corners), np.concatenate(w), None)
    if options.cage is not None:
        low.cage = _cage_corners(options.cage, asset, primitives)
        low.corners = np.concatenate([low.corners, low.cage], axis=2)  # the cage's point after LOW's
    return low


def _cage_corners(path, low_asset, primitives) -> np.ndarray:
    """(m, 3, 3) the cage's corner positions, triangle by triangle as LOW's; refused unless the
    cage has LOW's primitives, triangles and UVs (as loaded)."""
    from .. import ingest

    cage = ingest.load(path)
    if len(cage.primitives) != len(low_asset.primitives):
        raise InputError(
            path,
            f"the cage has {len(cage.primitives)} primitives, LOW {len(low_asset.primitives)}: a cage has LOW's triangles and UVs",
        )
    out = []
    for number, (source, mine, baked) in enumerate(zip(low_asset.primitives, cage.primitives, primitives)):
        if mine.faces.shape != source.faces.shape or not np.array_equal(mine.faces, source.faces):
            raise InputError(
                path, f"primitive {number}: the cage's triangles differ from LOW's (a cage has LOW's triangles and UVs)"
            )
        if source.uvs is not None:
            if (
                mine.uvs is None
                or mine.uvs.shape != source.uvs.shape
                or not bool(np.all(np.abs(mine.uvs - source.uvs) <= UV_MATCH))
            ):
                raise InputError(
                    path, f"primitive {number}: the cage's UVs differ from LOW's (a cage has LOW's triangles and UVs)"
                )
        if not np.isfinite(mine.positions).all():
            raise InputError(path, f"primitive {number}: the cage has non-finite positions")
        # the baked primitive's vertices point at the loaded ones (seams split, creases cut)
        out.append(mine.positions[baked.source_vertex][baked.faces])
    return np.concatenate(out)


@dataclass
class High:
    positions: np.ndarray  # (n, 3)
    faces: np.ndarray  # (m, 3)
    normals: np.ndarray  # (n, 3) unit vertex normals
    triangles: int


def load_high(path, timings: dict) -> High:
    """HIGH's primitives as one mesh with vertex normals (its own, or computed as preview does)."""
    from .. import ingest
    from ..bake.run import with_normals

    mark = time.perf_counter()
    asset = ingest.load(path)
    positions, faces, normals, offset = [], [], [], 0
    for primitive in asset.primitives:
        primitive = with_normals(primitive, path)
        positions.append(primitive.positions)
        faces.append(primitive.faces + offset)
        normals.append(primitive.normals)
        offset += primitive.vertex_count
    high = High(np.concatenate(positions), np.concatenate(faces), np.concatenate(normals), sum(len(f) for f in faces))
    if high.triangles == 0:
        raise InputError(path, "HIGH has no triangles")
    timings["load_high"] = time.perf_counter() - mark
    return high


def _unit(v: np.ndarray) -> np.ndarray:
    """(3, k) rows scaled to unit length; zero rows stay zero."""
    length = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return v / np.where(length > 0.0, length, 1.0)


def bake_map(low_path, high_path, output_path, options: BakeMapOptions = BakeMapOptions()) -> dict:
    """Bake the normal map of ``high_path`` onto ``low_path``'s UVs into ``output_path``; returns
    the summary (docs/bake-map.md)."""
    with progress.task("bake-map", total=1.0) as bar:
        bar.step = "load"
        return _bake_map(low_path, high_path, output_path, options)


def _bake_map(low_path, high_path, output_path, options: BakeMapOptions) -> dict:
    from ..convert.dilate import dilate
    from ..convert.image import encode
    from ..uvraster import Rasterization, rasterize
    from . import raycast

    started = time.perf_counter()
    timings: dict = {}
    depth = check_output(output_path, options)
    low = load_low(low_path, options, timings)
    high = load_high(high_path, timings)

    distance, relative = parse_distance(options.distance)
    corners = low.corners[..., :3].reshape(-1, 3)
    diagonal = float(np.linalg.norm(corners.max(axis=0) - corners.min(axis=0))) if len(corners) else 0.0
    if relative:
        distance *= diagonal
    if not (distance > 0.0 and np.isfinite(distance)):
        raise InputError(low_path, "LOW has no extent to measure --distance against; give an absolute --distance")

    width, height = options.size
    s = int(round(options.samples**0.5))
    stats = Rasterization(width * s, height * s)
    texels = width * height
    # allocated before the tree: in the memory HIGH's reading freed (the CLI keeps freed memory
    # in its heap), not above it
    sums = np.zeros((3, texels), dtype=np.float64)
    hits_per_texel = np.zeros(texels, dtype=np.uint8)  # counts of at most 16 samples
    samples_per_texel = np.zeros(texels, dtype=np.uint8)

    mark = time.perf_counter()
    bvh = raycast.build(high.positions, high.faces)
    timings["build"] = time.perf_counter() - mark
    singular = 0
    progress.update("bake-map", step="rays", total=float(texels))

    mark = time.perf_counter()
    pending: list = []
    pending_count = 0
    # One batch shades in a worker thread (its kernel on every core, without the GIL) while the
    # next is rasterized here; batches shade one after the other, in raster order, so the sums
    # add in the same order as one thread would add them.
    shading = _Background()

    def collect(result):
        nonlocal singular
        count, samples = result
        singular += count
        progress.update("bake-map", advance=samples / float(s * s))

    def flush():
        if not pending:
            return
        if len(pending) == 1:  # the raster's chunks are batch-sized: mostly one, used as it is
            flat, triangle, values = pending[0].texels, pending[0].triangles, pending[0].values
        else:
            flat = np.concatenate([part.texels for part in pending])
            triangle = np.concatenate([part.triangles for part in pending])
            values = np.concatenate([part.values for part in pending], axis=1)
        pending.clear()
        shading.wait(collect)

        def job():
            args = (flat, triangle, values, low, high, bvh, distance, options, width, s)
            return _shade(*args, sums, hits_per_texel, samples_per_texel), len(flat)

        shading.start(job)

    try:
        for part in rasterize(low.uv_triangles, width * s, height * s, stats, texels=BATCH):  # barycentric weights
            pending.append(part)
            pending_count += len(part.texels)
            if pending_count >= BATCH:
                flush()
                pending_count = 0
        flush()
        shading.wait(collect)
    finally:
        shading.close()
    timings["rays"] = time.perf_counter() - mark

    covered = samples_per_texel > 0
    covered_count = int(np.count_nonzero(covered))
    if covered_count == 0:
        raise InputError(low_path, f"LOW's UV triangles cover no texel of a {width}x{height} map")
    overlap = stats.contested / max(stats.texels + stats.contested, 1)
    if overlap > OVERLAP_LIMIT:
        raise InputError(
            low_path,
            f"{overlap:.2%} of the map's texels lie under more than one of LOW's UV triangles (more than "
            f"{OVERLAP_LIMIT:.0%}: the map would be ambiguous there); unwrap LOW (--unwrap always --mesh-out LOW_OUT.glb) "
            "or separate its overlapping UV islands",
        )
    missed = covered & (hits_per_texel == 0)
    missed_count = int(np.count_nonzero(missed))
    if missed_count == covered_count:
        raise InputError(
            high_path,
            f"no ray from LOW reached HIGH within {distance:.6g} of LOW's surface: check that the two meshes are placed "
            "together, or raise --distance",
        )

    mark = time.perf_counter()
    vectors = sums  # with several samples, normalized in place: the texel's mean direction
    if s > 1:
        length = np.sqrt((vectors[0] * vectors[0] + vectors[1] * vectors[1]) + vectors[2] * vectors[2])
        length[~(length > 0.0)] = 1.0  # uncovered texels stay zero
        vectors /= length
        del length
    mask = covered.reshape(height, width).copy()
    filled = dilate(vectors, mask, options.dilate) if options.dilate else np.zeros_like(mask)
    if options.space == "tangent":
        vectors[2, ~mask.reshape(-1)] = 1.0  # texels no island reaches: the flat normal (0, 0, 1)
    if options.green == "directx" and options.space == "tangent":
        vectors[1] = -vectors[1]
    pixels = np.zeros((height * width, 3), dtype=encode(np.zeros((1, 1)), depth).dtype)
    blocks = [(a, min(a + ENCODE_BLOCK, texels)) for a in range(0, texels, ENCODE_BLOCK)]
    parallel_map(partial(_encode_rows, encode, pixels, vectors, depth), blocks)
    pixels = pixels.reshape(height, width, 3)
    del vectors
    timings["encode"] = time.perf_counter() - mark

    mark = time.perf_counter()
    carried: list = []  # input damage the mesh's writer kept and names (gltf/repair.py)
    written = _write(output_path, pixels, low, options, carried)
    timings["write"] = time.perf_counter() - mark
    timings["total"] = time.perf_counter() - started

    warnings = []
    miss_share = missed_count / covered_count
    if miss_share > MISS_WARNING:
        warnings.append(
            f"{miss_share:.2%} of the covered texels found no HIGH surface within {distance:.6g} (more than "
            f"{MISS_WARNING:.0%}); they keep LOW's own normal: raise --distance or check the meshes' placement"
        )
    if overlap > 0.0:
        warnings.append(
            f"{overlap:.3%} of the covered texels lie under more than one UV triangle (the lowest-numbered one baked them)"
        )
    ys, xs = np.divmod(np.flatnonzero(missed), width)
    method = _bake_options(options).tangents.method
    tangents = sorted({_tangent_source(report, method) for report in low.reports})
    return {
        "low": str(low_path),
        "high": str(high_path),
        "output": str(output_path),
        "files": written,
        "size": [width, height],
        "space": options.space,
        "green": options.green,
        "depth": depth,
        "samples": options.samples,
        "distance": float(distance) if low.cage is None else None,
        "cage": options.cage,
        "tangents": tangents[0] if len(tangents) == 1 else tangents,
        "mesh_out": options.mesh_out,
        "primitives": [
            {"name": p.name, "triangles": p.face_count, "tangents": _tangent_source(r, method)}
            for p, r in zip(low.primitives, low.reports)
        ],
        "high_triangles": high.triangles,
        "texels": {
            "covered": covered_count,
            "missed": missed_count,
            "missed_share": round(miss_share, 6),
            "missed_box": [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())] if missed_count else None,
            "dilated": int(np.count_nonzero(filled)),
            "overlap_share": round(overlap, 6),
            "singular_frames": int(singular),
        },
        "raster": {"triangles": stats.triangles, "degenerate": stats.degenerate, "tiled": stats.tiled},
        "warnings": warnings,
        "carried": carried,
        "timings": {k: round(v, 6) for k, v in timings.items()},
    }


def _encode_rows(encode, pixels, vectors, depth, bounds) -> None:
    """The codes of texels [start, stop): element by element, so the same in any blocks, on any
    number of threads."""
    start, stop = bounds
    for i in range(3):
        pixels[start:stop, i] = encode(vectors[i, start:stop], depth)


class _Background:
    """One job at a time on a worker thread (or on the calling thread where no thread can be
    started); wait() hands the finished job's result to a callback, or raises its exception."""

    def __init__(self):
        self._pool = None
        self._job = None

    def start(self, job) -> None:
        from concurrent.futures import Future, ThreadPoolExecutor

        try:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=1)
            self._job = self._pool.submit(job)
        except RuntimeError:  # "can't start new thread": run it here
            self._job = Future()
            self._job.set_result(job())

    def wait(self, callback) -> None:
        if self._job is not None:
            job, self._job = self._job, None
            callback(job.result())

    def close(self) -> None:
        """Wait for the running job (its result dropped) and stop the thread."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._job = None


def _tangent_source(report: dict, method: str) -> str:
    """'file' for a primitive whose TANGENT was kept, else the method that baked it."""
    return "file" if report.get("status") == "kept" else method


def _shade(
    flat, triangle, weights, low: Low, high: High, bvh, distance, options, width, s, sums, hits_per_texel, samples_per_texel
) -> int:
    """Shade a batch of samples (shade.py) and add their vectors into their texels' sums; returns
    the samples whose frame has no usable inverse."""
    from .shade import shade, shade_into

    if s == 1:  # every texel is one sample, met once in the whole raster: stored straight into it
        return shade_into(
            bvh,
            high.faces,
            high.normals,
            triangle,
            weights,
            low.corners,
            low.w,
            distance,
            low.cage is not None,
            options.space == "tangent",
            flat,
            sums,
            hits_per_texel,
            samples_per_texel,
        )
    result, hit, singular = shade(
        bvh,
        high.faces,
        high.normals,
        triangle,
        weights,
        low.corners,  # with the cage's point after LOW's attributes where there is a cage
        low.w,
        distance,
        low.cage is not None,
        options.space == "tangent",
    )
    # the samples of a texel in raster order (a fixed order: the same sums everywhere)
    y, x = np.divmod(flat, width * s)  # the raster ran s times finer
    texel = (y // s) * width + x // s
    for i in range(3):
        np.add.at(sums[i], texel, result[i])
    np.add.at(hits_per_texel, texel, hit.astype(np.uint8))
    np.add.at(samples_per_texel, texel, np.uint8(1))
    return int(np.count_nonzero(singular))


def _write(output_path, pixels, low: Low, options: BakeMapOptions, carried: list) -> list[str]:
    """The map, then (with --mesh-out) LOW with the map as its normalTexture; atomic each, and the
    map removed again if the mesh cannot be written."""
    if Path(os.fspath(output_path)).suffix.lower() == ".png":  # compressed on every core (io/png.py)
        from ..io import png
        from ..io.files import AtomicFiles

        with AtomicFiles(durable=False) as outputs:
            outputs.stage(output_path, lambda temporary: png.write(temporary, pixels, PNG_LEVEL), keep_suffix=True)
            outputs.commit()
        written = [str(output_path)]
    else:
        from ..io.images import AtomicOutputs

        outputs = AtomicOutputs()
        outputs.add(output_path, pixels)
        written = outputs.commit()
    if options.mesh_out is None:
        return written
    from ..gltf.writer import write_asset

    try:
        files = write_asset(
            low.asset,
            low.primitives,
            options.mesh_out,
            low.changes,
            normal_map=os.fspath(output_path),
            compress="keep",
            carried=carried,
        )
    except BaseException:
        os.unlink(output_path)
        raise
    return written + [str(f) for f in files]
