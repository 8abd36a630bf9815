"""The one place that knows the order of the stages.

    load -> prepare (normals, UVs) -> tangents -> check -> write

The CLI and the batch runner only call :func:`bake_file`. Stages are functions of arrays; only
ingest and the writer touch the file system, and the writer writes atomically, so an error at any
stage leaves no output behind.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import arrays, ingest
from ..errors import InputError, InternalError, TangentbakeError  # noqa: F401 (InternalError re-exported)
from ..ingest.unwrap import unwrap_many
from ..io import progress
from ..mesh import Primitive
from ..tangents import bake_tangents, contract
from .options import BakeOptions

UNIT_TOLERANCE = contract.UNIT_TOLERANCE


def tangent_problems(primitive: Primitive) -> list[str]:
    """How ``primitive.tangents`` breaks the output contract (tangentbake/tangents/contract.py), a TANGENT
    the file stores as normalized integers judged at the 8-bit quantization's unit tolerance."""
    quantized = primitive.stats.quantized_tangents
    tolerance = contract.QUANTIZED_UNIT_TOLERANCE if quantized else contract.UNIT_TOLERANCE
    return contract.problems(primitive.tangents, primitive.faces, tolerance)


def check_tangents(primitive: Primitive) -> None:
    """Refuse to write baked tangents that break the output contract (docs/conventions.md, Output
    TANGENT), at full float precision whatever the input stored."""
    problems = contract.problems(primitive.tangents, primitive.faces)
    if problems:
        raise InternalError(f"tangents: {primitive.name}: {', '.join(problems)} — this is a bug, please report it")


def _normals_changed(original: Primitive, prepared: Primitive) -> bool:
    if original.normals is None:
        return True
    # The same source_vertex array: every remap since ``original`` kept its vertices (mesh.remap
    # shares the array then), so vertex i is its vertex i and no gather is needed.
    same = prepared.source_vertex is original.source_vertex
    before = original.normals if same else original.normals[prepared.source_vertex]
    if original.stats.quantized_normals:
        # Integer normals are unit only to their quantization step: renormalizing them changes
        # nothing a renderer sees, and the file's encoding (and its compressed stream) is kept.
        before = arrays.unit(before)
    # "not within" rather than "beyond": a NaN normal the prepare stage replaced is a change.
    return not bool(np.all(np.abs(before - prepared.normals) <= UNIT_TOLERANCE))


def _named(path, error: InputError) -> InputError:
    """An InputError from a stage (which does not know the file) with the file's path."""
    return InputError(path, error.problem) if error.path is None else error


def with_normals(primitive: Primitive, path) -> Primitive:
    """``primitive`` with normals: its own, or computed (crease as ``prepare`` would) where it has
    none; no UV or tangent work. For stages that draw without tangents (preview)."""
    if primitive.normals is not None:
        return primitive
    from .options import IngestOptions

    try:
        normals, faces, vertex_map = ingest.vertex_normals(
            primitive.positions, primitive.faces, IngestOptions().crease_for(primitive.key is not None)
        )
    except InputError as error:
        raise _named(path, error) from None
    return primitive.remap(vertex_map, faces, normals=normals)


def bake_primitive(primitive: Primitive, options: BakeOptions, path, timings: dict | None = None, unwrapped=None):
    """One primitive through prepare -> tangents -> check, the way every command bakes.

    Returns (primitive, change, report): the primitive with tangents (or the input's own, kept
    when they meet the output contract and ``options.overwrite`` is off), what the writer must
    write anew ({} for kept), and the summary's record of it. ``timings`` (optional) accumulates
    "prepare" and "tangents" seconds. Errors name ``path``. ``unwrapped``: the primitive's unwrap
    made ahead of time (ingest.prepare)."""
    report = {"name": primitive.name, "vertices_in": primitive.vertex_count, "triangles": primitive.face_count}
    rebake = _rebake(primitive, options)
    lost = list(primitive.stats.lost)  # what the reader could not keep (FBX, USD, pymeshlab)
    if rebake == []:
        report.update(status="kept", vertices_out=primitive.vertex_count, **({"lost": lost} if lost else {}))
        return primitive, {}, report
    timings = {} if timings is None else timings
    mark = time.perf_counter()
    progress.update("bake", step="normals")  # then the unwrap's own line, if it unwraps
    try:
        prepared = ingest.prepare(primitive, options.ingest, unwrapped)
    except InputError as error:
        raise _named(path, error) from None
    timings["prepare"] = timings.get("prepare", 0.0) + time.perf_counter() - mark
    progress.update("bake", step="tangents", advance=_prepare_work(primitive, options))
    mark = time.perf_counter()
    baked = bake_tangents(prepared, options.tangents)
    check_tangents(baked)
    morphs = morph_tangents(prepared, baked, options) if options.morph_tangents else ()
    if any(delta is not None for delta in morphs):
        baked = baked.with_(morph_tangents=morphs)
    timings["tangents"] = timings.get("tangents", 0.0) + time.perf_counter() - mark
    progress.update("bake", advance=primitive.face_count)
    stats = baked.stats
    change = {"tangents": True, "normals": _normals_changed(primitive, prepared), "uvs": stats.unwrapped}
    if rebake:
        report["rebaked"] = "the input TANGENT had " + ", ".join(rebake)
    report.update(
        status="baked",
        vertices_out=baked.vertex_count,
        split_vertices=stats.split_vertices,
        degenerate_triangles=stats.degenerate_triangles,
        inherited_vertices=stats.inherited_vertices,
        fallback_frames=stats.fallback_vertices,
        normals="computed" if stats.normals_computed else "supplied",
        repaired_normals=stats.normals_repaired,
        unwrapped=stats.unwrapped,
        unwrap_reason=stats.unwrap_reason,
        **({"atlas": stats.atlas} if stats.atlas else {}),
        mikktspace_repaired_corners=stats.mikktspace_repaired_corners,
        **({"morph_tangents": sum(delta is not None for delta in morphs)} if primitive.morph_targets else {}),
        **({"lost": lost} if lost else {}),
    )
    return baked, change, report


def morph_tangents(prepared: Primitive, baked: Primitive, options: BakeOptions) -> tuple:
    """TANGENT deltas (xyz, as Blender's glTF exporter writes them) of each morph target of
    ``prepared`` that carries NORMAL and moves positions, normals or the UVs the tangents follow:
    the target's shape (its deltas added to the supplied positions, normals and UVs, the normals
    renormalized as the reader would) baked with the same method on the prepared vertices, taken corner by corner onto
    ``baked``'s vertices (the base's seam splitting), minus the base tangents. None for the
    other targets."""
    deltas = []
    supplied = prepared.weld_normals
    for target in prepared.morph_targets:
        moved_position, moved_normal = target.get("POSITION"), target.get("NORMAL")
        # UV deltas of the bake's set count only where those UVs are the file's (not unwrapped)
        moved_uv = None if prepared.stats.unwrapped else target.get("TEXCOORD")
        moves = any(delta is not None and bool(np.any(delta)) for delta in (moved_position, moved_normal, moved_uv))
        if moved_normal is None or supplied is None or not moves:
            deltas.append(None)
            continue
        source = prepared.source_vertex
        positions = prepared.positions if moved_position is None else prepared.positions + moved_position[source]
        uvs = prepared.uvs if moved_uv is None else prepared.uvs + moved_uv[source]
        raw = supplied + moved_normal[source]
        length = arrays.norm(raw)
        usable = length > 0.0
        normals = np.where(usable[:, None], raw / np.where(usable, length, 1.0)[:, None], prepared.normals)
        shape = bake_tangents(
            prepared.with_(positions=positions, normals=normals, uvs=uvs, weld_normals=raw, tangents=None), options.tangents
        )
        tangents = baked.tangents[:, :3].copy()
        tangents[baked.faces.ravel()] = shape.tangents[shape.faces.ravel(), :3]
        deltas.append(tangents - baked.tangents[:, :3])
    return tuple(deltas)


def _rebake(primitive: Primitive, options: BakeOptions):
    """None where the primitive's tangents are to be baked (it has none, or ``overwrite``), else the
    problems of its input TANGENT: [] keeps it (it meets the contract a baked one does)."""
    return None if primitive.tangents is None or options.overwrite else tangent_problems(primitive)


def _unwrap_ahead(asset, options: BakeOptions, timings: dict) -> dict:
    """{primitive index: (positions, faces, unwrap result)} for the primitives the bake will
    unwrap, all unwrapped at once (ingest.unwrap.unwrap_many: in child processes when there are
    several and enough triangles); {} when fewer than two need it. A primitive whose normals
    cannot be made is left to the bake loop, which reports it in order."""
    sources = {}
    for index, primitive in enumerate(asset.primitives):
        if _rebake(primitive, options) == []:
            continue
        try:
            source = ingest.unwrap_source(primitive, options.ingest)
        except InputError:
            continue
        if source is not None:
            sources[index] = source
    if len(sources) < 2:
        return {}
    mark = time.perf_counter()
    meshes = list(sources.values())
    progress.update("bake", step="unwrap")
    with progress.task("unwrap", total=sum(len(faces) for _, faces in meshes)) as bar:
        results = unwrap_many(meshes, advance=bar.advance)
    timings["prepare"] = timings.get("prepare", 0.0) + time.perf_counter() - mark
    return {index: (*source, result) for (index, source), result in zip(sources.items(), results)}


def bake_asset(asset, options: BakeOptions = BakeOptions(), timings: dict | None = None):
    """Every primitive of a loaded asset through :func:`bake_primitive`: (primitives, changes,
    reports), in the asset's order. The primitives to unwrap are unwrapped first, at the same time
    (:func:`_unwrap_ahead`)."""
    processed, changes, reports = [], [], []
    timings = {} if timings is None else timings
    unwrapped = _unwrap_ahead(asset, options, timings)
    for index, primitive in enumerate(asset.primitives):
        baked, change, report = bake_primitive(primitive, options, asset.path, timings, unwrapped.get(index))
        processed.append(baked)
        changes.append(change)
        reports.append(report)
    return processed, changes, reports


def framed_primitives(asset, method: str | None = None, unwrap: str = "never") -> list[Primitive]:
    """Every primitive of a loaded asset with normals, UVs and tangents, for the stages that read
    maps through the tangents (convert): the pipeline without the writer.

    method : None keeps a primitive's own TANGENT (it must meet the output contract: an
        InputError naming the fix otherwise, since re-baking would silently change the basis
        the map was made for) and bakes the default method where there is none; a method name
        bakes every primitive with it. unwrap : ingest's unwrap mode (``never``: a primitive
        without UVs is an InputError, as a map only means something on its own UVs).
    Each primitive's ``stats.tangent_source`` is ``file`` or the method baked; triangle order
    is kept by every stage."""
    from .options import IngestOptions, TangentOptions

    result = []
    for primitive in asset.primitives:
        if method is None and primitive.tangents is not None:
            try:
                prepared = ingest.prepare(primitive, IngestOptions(unwrap=unwrap))
            except InputError as error:
                raise _named(asset.path, error) from None
            if tangent_problems(prepared):
                raise InputError(
                    asset.path,
                    f"{prepared.name}: its TANGENT is not usable as stored (it must be finite, "
                    "unit length, w = +-1 and one w per triangle); pass --method exact or "
                    "--method mikktspace to bake new tangents",
                )
            result.append(prepared.with_(stats=prepared.stats.with_(tangent_source="file")))
            continue
        chosen = method or TangentOptions().method
        options = BakeOptions(ingest=IngestOptions(unwrap=unwrap), tangents=TangentOptions(method=chosen), overwrite=True)
        baked, _, _ = bake_primitive(primitive.with_(tangents=None), options, asset.path)
        result.append(baked.with_(stats=baked.stats.with_(tangent_source=chosen)))
    return result


def _prepare_work(primitive: Primitive, options: BakeOptions) -> float:
    """Progress units of a primitive's prepare stage: its triangles, 16 times over where it is
    unwrapped (per triangle, the unwrap costs about 16 times the load or the tangents)."""
    unwraps = primitive.uvs is None or options.ingest.unwrap == "always"
    return primitive.face_count * (16.0 if unwraps else 1.0)


def bake_file(input_path, output_path, options: BakeOptions = BakeOptions(), durable: bool = True) -> dict:
    """Bake tangents into ``input_path`` and write glTF to ``output_path``; returns the summary.

    ``durable=False`` skips the fsync of each written file (still written atomically), for a
    caller that flushes many outputs at once, as the batch runner does. The stages report to a
    ``bake`` progress line (tangentbake/io/progress.py; drawn only where the CLI enabled it)."""
    with progress.task("bake", total=1.0) as bar:
        bar.step = "load"
        return _bake_file(input_path, output_path, options, durable)


def depends_on(asset) -> list[str]:
    """The files beside the input that its output is made from, relative to the input's folder
    ('/' separated), sorted: a glTF's external buffers and images, an FBX's or USD's normal maps
    (also those it names that are missing). batch fingerprints them, so editing one, or adding a
    missing one, redoes the asset."""
    found = set()
    if asset.scene is not None:
        found.update(m.normal_texture for m in asset.scene.materials if m.normal_texture and m.normal_image is None)
        # a map the file names but that is not there yet: when it appears, the asset is redone
        found.update(name for m in asset.scene.materials for name in m.missing_textures)
    elif asset.gltf is not None:
        from ..gltf.material import dependencies

        found.update(dependencies(asset.gltf.json))
    return sorted(found)


def _bake_file(input_path, output_path, options: BakeOptions, durable: bool) -> dict:
    timings = {"load": 0.0, "prepare": 0.0, "tangents": 0.0, "write": 0.0}
    started = time.perf_counter()
    asset = ingest.load(input_path)
    timings["load"] = time.perf_counter() - started
    triangles = sum(primitive.face_count for primitive in asset.primitives)
    work = sum(_prepare_work(primitive, options) + primitive.face_count for primitive in asset.primitives)
    progress.update("bake", total=1.5 * triangles + work, advance=triangles)  # load done; write last
    processed, changes, reports = bake_asset(asset, options, timings)

    progress.update("bake", step="write")
    mark = time.perf_counter()
    carried: list[dict] = []  # what the input had wrong that the output still has (gltf/repair.py)
    # The writer here, not at the top: bake-map, convert and preview use this module's bake_asset
    # and framed_primitives and never write a glTF through it.
    from ..gltf.writer import write_asset

    written = write_asset(
        asset,
        processed,
        output_path,
        changes,
        durable=durable,
        compress=options.compress,
        allow_missing=options.allow_missing,
        strict=options.strict,
        carried=carried,
    )
    timings["write"] = time.perf_counter() - mark
    timings["total"] = time.perf_counter() - started

    baked_reports = [r for r in reports if r["status"] == "baked"]
    totals = {
        "primitives": len(reports),
        "baked_primitives": len(baked_reports),
        "kept_primitives": len(reports) - len(baked_reports),
        "vertices_in": sum(r["vertices_in"] for r in reports),
        "vertices_out": sum(r["vertices_out"] for r in reports),
        "triangles": sum(r["triangles"] for r in reports),
    }
    for key in (
        "split_vertices",
        "degenerate_triangles",
        "inherited_vertices",
        "fallback_frames",
        "repaired_normals",
        "mikktspace_repaired_corners",
    ):
        totals[key] = sum(r[key] for r in baked_reports)
    totals["unwrapped_primitives"] = sum(1 for r in baked_reports if r["unwrapped"])
    totals["computed_normals_primitives"] = sum(1 for r in baked_reports if r["normals"] == "computed")
    totals["carried_errors"] = sum(1 for f in carried if f["severity"] == "error")
    totals["carried_warnings"] = sum(1 for f in carried if f["severity"] == "warning")
    return {
        "input": str(input_path),
        "output": str(output_path),
        "files": [str(Path(p)) for p in written],
        "depends_on": depends_on(asset),
        "method": options.tangents.method,
        "weight": options.tangents.weight,
        "totals": totals,
        "primitives": reports,
        "carried": carried,
        "timings": {k: round(v, 6) for k, v in timings.items()},
    }
