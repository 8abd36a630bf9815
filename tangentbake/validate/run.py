"""What ``validate`` does with each input: an image alone, a glTF asset as a whole, another mesh.

* An image (.png, .tga, .tif, .exr, .jpg, .webp, .dds, ...): the image checks.
* A glTF/GLB: every triangle primitive's tangent data and material linkage, then every image
  some material uses as its normalTexture, checked together with the primitives that use it,
  on the UV set its texCoord names (after KHR_texture_transform, which moves where it samples).
* Any other mesh ingest reads (OBJ, PLY, ...): tangent data if the format carries it, and with
  ``normal_map`` the with-mesh image checks on its UVs.

An input that cannot be read (missing, corrupt) is recorded on its file entry and the run goes
on with the next input; the run then exits 2. A glTF whose buffers or images are missing is
read as far as it can be: each missing file is a GLTF_RESOURCE_MISSING error, and a missing
buffer ends that file's checks (its geometry cannot be read).
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError, TangentbakeError
from ..formats import GLTF_SUFFIXES
from ..gltf.material import apply_uv_transform, uv_transform
from .findings import FileReport, Report, finding
from .image import (
    IMAGE_SUFFIXES,
    UNREADABLE_MIME,
    Undecodable,
    check_ktx2,
    read_ktx2_head,
    read_map,
    read_map_bytes,
    sniff_suffix,
)
from .normalmap import check_normal_map, early_checks
from .options import ValidateOptions

if TYPE_CHECKING:
    from ..mesh import Primitive

COMPONENT_NAMES = {5126: "FLOAT", 5122: "SHORT", 5120: "BYTE", 5123: "UNSIGNED_SHORT", 5121: "UNSIGNED_BYTE"}


def validate_paths(
    paths,
    options: ValidateOptions = ValidateOptions(),
    *,
    normal_map=None,
    progress=None,
    control=None,
    include=(),
    exclude=(),
    jobs: int = 1,
) -> Report:
    """Validate every input; ``normal_map`` pairs one map with non-glTF meshes.

    A folder among ``paths`` is walked as batch walks SRC_DIR (:func:`expand_inputs`).
    ``control`` (a report.control.FindingControl) drops ignored codes, overrides severities and
    caps each file's findings before anything is counted, so it decides the exit code too.
    ``jobs`` files are validated at once in worker processes (0: one per CPU); the reports come
    back in input order, so the report is the same for any number.
    """
    from ..report.control import FindingControl

    control = control or FindingControl()
    inputs = expand_inputs(paths, include, exclude)
    files = []
    for (path, base), report in zip(inputs, _reports(inputs, options, normal_map, progress, jobs)):
        if not control.empty:
            report.findings, report.omitted = control.apply(report.findings, control.candidate_paths(path, base))
        files.append(report)
    settings = options.as_dict()
    if not control.empty:
        settings["control"] = control.as_dict()
    return Report(files=files, options=settings, strict=options.strict)


def _reports(inputs, options, normal_map, progress, jobs: int):
    """validate_file of each input, in input order: here, or on ``jobs`` worker processes
    (spawned: a forked child would inherit OpenImageIO's and the kernels' threads mid-flight)."""
    if jobs == 0:
        from ..batch.runner import default_jobs

        jobs = default_jobs()
    jobs = min(jobs, len(inputs))
    if jobs <= 1:
        for path, _ in inputs:
            if progress:
                progress(str(path))
            yield validate_file(path, options, normal_map=normal_map)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(validate_file, path, options, normal_map=normal_map) for path, _ in inputs]
        for (path, _), future in zip(inputs, futures):
            if progress:
                progress(str(path))
            yield future.result()


def expand_inputs(paths, include=(), exclude=()) -> list[tuple[str, str | None]]:
    """(path, folder walked or None) of every input: a file as given, a folder walked with
    batch's walker (tangentbake/batch/walk.py: the same globs, sorted, hidden names and folder
    links skipped; default include: every mesh format batch bakes, so a glTF's textures are
    checked through it and not again alone). A folder nothing in matches is an InputError."""
    from ..batch.walk import DEFAULT_INCLUDE, GlobSet, walk

    include_set = GlobSet(tuple(include) or DEFAULT_INCLUDE, what="--include glob")
    exclude_set = GlobSet(tuple(exclude), what="--exclude glob")
    out = []
    for path in paths:
        text = str(path)
        if Path(text).is_dir():
            found = walk(Path(text), include_set, exclude_set)
            if not found:
                raise InputError(
                    text, "no file in this folder matches the include globs (" + ", ".join(include_set.patterns) + ")"
                )
            out.extend((str(Path(text) / relative), text) for relative in found)
        else:
            out.append((text, None))
    return out


def validate_file(path, options: ValidateOptions = ValidateOptions(), *, normal_map=None) -> FileReport:
    """One input's FileReport; input errors are recorded, never raised."""
    started = time.perf_counter()
    path = Path(path)
    suffix = path.suffix.lower()
    kind = "image" if suffix in IMAGE_SUFFIXES else "gltf" if suffix in GLTF_SUFFIXES else "mesh"
    report = FileReport(path=str(path), kind=kind)
    try:
        if kind == "image":
            _validate_image(report, path, options)
        elif kind == "gltf":
            _validate_gltf(report, path, options)
        else:
            _validate_mesh(report, path, options, normal_map)
    except InputError as error:
        report.input_errors.append(str(error))
    except TangentbakeError as error:
        report.input_errors.append(f"{path}: {error}")
    report.seconds = time.perf_counter() - started
    return report


def _validate_image(report: FileReport, path: Path, options: ValidateOptions, islands=None, in_gltf=False, where=None):
    if path.suffix.lower() == ".ktx2":
        if not path.is_file():
            raise InputError(path, "image file not found")
        check_ktx2(*read_ktx2_head(path, str(path), path), str(path), path, options.max_pixels)
    with map_progress() as progress:
        progress("read", 0.0)
        try:
            image = read_map(path, max_pixels=options.max_pixels, early=None if islands is not None else early_checks(options))
        except Undecodable as undecodable:
            _not_checked(report, undecodable, f"{UNREADABLE_MIME['image/ktx2']} images", {"image": str(path)}, image=str(path))
            return
        found, stats = check_normal_map(
            image, options, in_gltf=in_gltf, islands=islands, where=where or {"image": str(path)}, progress=progress
        )
    report.findings.extend(found)
    report.images.append({"image": str(path), **stats})


def _not_checked(report: FileReport, undecodable, what: str, entry: dict, **location) -> None:
    """NORMALMAP_UNSUPPORTED_FORMAT for a sound map this installation cannot decode."""
    facts = undecodable.facts
    report.findings.append(
        finding(
            "NORMALMAP_UNSUPPORTED_FORMAT",
            f"{what} cannot be decoded here ({undecodable.reason}), so this "
            f"{facts['width']} x {facts['height']} map was not checked; validate the source PNG instead",
            **location,
        )
    )
    report.images.append({**entry, **facts})


# Where each stage of one map's checks starts on its progress line, and its share of the work
# (measured on 4096^2 8-bit maps; the read is one call, shown with its elapsed time).
PROGRESS_STAGES = {
    "read": (0.0, 0.2),
    "layout": (0.2, 0.05),
    "sampling": (0.25, 0.05),
    "texels": (0.3, 0.15),
    "green convention": (0.45, 0.55),
}


@contextlib.contextmanager
def map_progress():
    """A ``validate`` progress line for one map (tangentbake/io/progress.py: drawn only when the
    command enabled it, on a terminal), and the ``progress(stage, fraction)`` callback the
    checks report to; thread-safe, and it never moves back."""
    import threading

    from ..io import progress

    with progress.task("validate", total=1.0) as bar:
        state = {"at": 0.0}
        guard = threading.Lock()

        def report(stage: str, fraction: float) -> None:
            start, share = PROGRESS_STAGES[stage]
            at = start + share * min(1.0, max(0.0, fraction))
            with guard:
                if at >= state["at"]:
                    state["at"] = at
                    bar.step = stage
                    bar.set(at)

        yield report


# --- glTF ---------------------------------------------------------------------------------------


def _uv_transform(texture_info: dict):
    """KHR_texture_transform (gltf/material.py) as a function of (n, 2) UVs, or None."""
    matrix = uv_transform(texture_info)
    return None if matrix is None else (lambda uv: apply_uv_transform(uv, matrix))


def _component(document, primitive_json: dict, semantic: str) -> str:
    index = primitive_json.get("attributes", {}).get(semantic)
    accessors = document.list("accessors")
    if isinstance(index, int) and 0 <= index < len(accessors):
        return COMPONENT_NAMES.get(accessors[index].get("componentType"), "FLOAT")
    return "FLOAT"


def _image_label(document, index: int) -> tuple[str, str | None, bytes | None, Path | None]:
    """(label, MIME type, embedded bytes or None, file path or None) of images[index], through
    gltf/material.py (the MIME type from the bytes, else the declared one; validate's overlay
    reads the maps the same way)."""
    import urllib.parse

    from ..gltf.material import image_source

    source = image_source(document, index)
    if source.kind == "file":
        return urllib.parse.unquote(source.uri), source.mime(), None, source.path
    name = f" '{source.name}'" if source.name else ""
    label = f"images[{index}]{name} " + ("(embedded)" if source.kind == "view" else "(data URI)")
    return label, source.mime(), source.data, None


def _missing_resources(path: Path) -> tuple[list, list]:
    """(buffers, images): (index, uri) of each buffer and image the glTF at ``path`` names by a
    relative URI whose file is not there. URIs the reader refuses (outside the folder, ...) and
    unreadable files are left to the reader, which reports them as input errors."""
    from ..gltf.document import GltfDocument, check_structure, parse_json, resolve_uri
    from ..gltf.material import external_uris

    try:
        data = path.read_bytes()
        if data[:4] == b"glTF":
            from ..gltf.document import _split_glb

            data, _ = _split_glb(path, data)
        tree = parse_json(path, data)
        if not isinstance(tree, dict):
            return [], []
        document = GltfDocument(path=path, json=tree)
        check_structure(document)
        found = {"buffers": [], "images": []}
        for key, index, uri in external_uris(document.json):
            if not resolve_uri(document, uri, f"{key[:-1]} {index}").is_file():
                found[key].append((index, uri))
    except (InputError, OSError):
        return [], []
    return found["buffers"], found["images"]


def _report_missing(report: FileReport, path: Path) -> tuple[bool, set]:
    """GLTF_RESOURCE_MISSING for each missing buffer and image; returns (a buffer is missing,
    the indices of the missing images)."""
    import urllib.parse

    buffers, images = _missing_resources(path)
    for key, missing in (("buffers", buffers), ("images", images)):
        for index, uri in missing:
            what = "buffer" if key == "buffers" else "image"
            after = ": the geometry cannot be read, nothing else was checked" if key == "buffers" else ""
            report.findings.append(
                finding(
                    "GLTF_RESOURCE_MISSING",
                    f"{what} {index} file '{urllib.parse.unquote(uri)}' not found{after}",
                    pointer=f"/{key}/{index}/uri",
                )
            )
    return bool(buffers), {index for index, _ in images}


def _validate_gltf(report: FileReport, path: Path, options: ValidateOptions):
    from ..gltf.reader import read_gltf

    buffer_missing, missing_images = _report_missing(report, path)
    if buffer_missing:
        return
    asset = read_gltf(path)
    document = asset.gltf
    meshes_json = document.list("meshes")
    users: dict[int, list] = {}
    for primitive in asset.primitives:
        mesh_index, primitive_index = primitive.key
        primitive_json = meshes_json[mesh_index]["primitives"][primitive_index]
        report.primitives.append(_validate_gltf_primitive(report, document, primitive, primitive_json, options, users))
    for image_index in sorted(users):
        if image_index not in missing_images:  # reported above
            _validate_gltf_image(report, document, image_index, users[image_index], options)


def _validate_gltf_primitive(report: FileReport, document, primitive, primitive_json: dict, options, users: dict) -> dict:
    """One primitive's material-linkage and tangent findings; its report entry. Adds the images
    its normal map shows to ``users`` (image index -> [(primitive, UV transform, implied mime)])."""
    from ..gltf import material as view

    mesh_index, primitive_index = primitive.key
    pointer = f"/meshes/{mesh_index}/primitives/{primitive_index}"
    material_index = view.material_index(primitive_json)
    material = view.material_of(document, primitive_json)
    normal_texture = view.texture_info(material, view.NORMAL_SLOT)
    needs_tangents = (
        normal_texture is not None
        or view.material_extension(material, "KHR_materials_anisotropy") is not None
        or view.texture_info(material, view.CLEARCOAT_NORMAL_SLOT) is not None
    )
    where = {"primitive": primitive.name}
    entry = {
        "name": primitive.name,
        "pointer": pointer,
        "vertices": primitive.vertex_count,
        "triangles": primitive.face_count,
        "material": material_index,
        "tangents": primitive.tangents is not None,
        "texcoord": None,
    }
    material_pointer = f"/materials/{material_index}"
    if normal_texture is not None:
        entry["texcoord"] = texcoord = view.texcoord(normal_texture)
        _normal_texture_findings(report, primitive, primitive_json, texcoord, pointer, material_pointer, where)
        # every image the texture can show (its PNG/JPEG and the extension images renderers
        # that support them use instead): each must be a correct map
        for source, mime, _ in view.texture_sources(document, normal_texture.get("index")):
            users.setdefault(source, []).append((primitive, _uv_transform(normal_texture), mime))
        _texcoord_conflicts(report, material, texcoord, material_pointer, where)
    elif needs_tangents and primitive.tangents is None:
        report.findings.append(
            finding(
                "TANGENT_SPACE_MISSING",
                "the material needs a tangent space (anisotropy or a clearcoat normal map) "
                "but there is no TANGENT and no normalTexture to generate one from",
                pointer=f"{pointer}/attributes",
                **where,
            )
        )
    if primitive.tangents is not None:
        if not needs_tangents:
            report.findings.append(
                finding(
                    "TANGENT_UNUSED",
                    "TANGENT present but the material uses no normal, anisotropy or clearcoat-normal texture",
                    pointer=f"{pointer}/attributes/TANGENT",
                    **where,
                )
            )
        found, stats = _tangent_checks(primitive, options, document, primitive_json, pointer)
        report.findings.extend(found)
        entry.update(stats)
    return entry


def _normal_texture_findings(report, primitive, primitive_json, texcoord: int, pointer, material_pointer, where) -> None:
    """TEXCOORD_MISSING and TANGENT_MISSING of a normal-mapped primitive."""
    if f"TEXCOORD_{texcoord}" not in primitive_json.get("attributes", {}):
        report.findings.append(
            finding(
                "TEXCOORD_MISSING",
                f"the material's normalTexture samples TEXCOORD_{texcoord}, which this primitive does not have",
                pointer=f"{material_pointer}/normalTexture",
                **where,
            )
        )
    if primitive.tangents is None:
        report.findings.append(
            finding(
                "TANGENT_MISSING",
                "normal-mapped but no TANGENT: renderers generate MikkTSpace tangents, which may not match "
                "the baker's; run `tangentbake bake`",
                pointer=f"{pointer}/attributes",
                **where,
            )
        )


def _texcoord_conflicts(report, material, texcoord: int, material_pointer: str, where) -> None:
    """TEXCOORD_SET_CONFLICT for each other tangent-frame slot sampling another UV set than the
    normalTexture (each slot's set after KHR_texture_transform's texCoord override)."""
    from ..gltf import material as view

    for slot in (slot for slot in view.TANGENT_SLOTS if slot != view.NORMAL_SLOT):
        info = view.texture_info(material, slot)
        if info is not None and view.texcoord(info) != texcoord:
            report.findings.append(
                finding(
                    "TEXCOORD_SET_CONFLICT",
                    f"{slot} samples TEXCOORD_{view.texcoord(info)} but normalTexture samples "
                    f"TEXCOORD_{texcoord}; one TANGENT can follow only one of them",
                    pointer=material_pointer,
                    **where,
                )
            )


def _tangent_checks(primitive: Primitive, options, document, primitive_json, pointer):
    from .frames import check_tangent_data

    return check_tangent_data(
        primitive,
        options,
        tangent_component=_component(document, primitive_json, "TANGENT"),
        normal_component=_component(document, primitive_json, "NORMAL"),
        pointer=pointer,
    )


def _validate_gltf_image(report: FileReport, document, image_index: int, image_users: list, options: ValidateOptions):
    pointer = f"/images/{image_index}"
    try:
        label, mime, data, target = _image_label(document, image_index)
        # the bytes' type, else the declared one, else the one the texture's extension implies
        mime = mime or next((m for _, _, m in image_users if m), None)
        if data is not None and sniff_suffix(data) == ".ktx2":  # a KTX2 too short for image_mime
            mime = "image/ktx2"
        if mime in UNREADABLE_MIME:
            # The header and level index first: a file that must exist and hold what it says,
            # whether or not its payload can be decoded here.
            if data is None:
                if not target.is_file():
                    raise InputError(document.path, f"{pointer}: image file '{label}' not found")
                head, size = read_ktx2_head(target, label, document.path)
            else:
                head, size = data, len(data)
            check_ktx2(head, size, label, document.path, options.max_pixels)
        try:
            if data is not None:
                image = read_map_bytes(data, label, document.path, mime, max_pixels=options.max_pixels)
            else:
                if not target.is_file():
                    raise InputError(document.path, f"{pointer}: image file '{label}' not found")
                image = read_map(target, name=label, report_path=document.path, max_pixels=options.max_pixels)
        except Undecodable as undecodable:
            entry = {"image": label, "pointer": pointer, "used_by": [p.name for p, _, _ in image_users]}
            _not_checked(
                report, undecodable, UNREADABLE_MIME[mime or "image/ktx2"] + " normal maps", entry, pointer=pointer, image=label
            )
            return
    except InputError as error:
        report.input_errors.append(str(error))
        return
    islands = None
    if options.mesh_checks:
        from .islands import MeshUV, build_islands  # not imported for a map checked alone

        meshes = []
        for primitive, transform, _ in image_users:
            if primitive.uvs is None:
                continue
            uvs = transform(primitive.uvs) if transform else primitive.uvs
            meshes.append(MeshUV(primitive.name, primitive.positions, uvs, primitive.faces))
        if meshes:
            islands = build_islands(meshes, image.width, image.height, options.thresholds)
    with map_progress() as progress:
        found, stats = check_normal_map(
            image, options, in_gltf=True, islands=islands, where={"image": label, "pointer": pointer}, progress=progress
        )
    report.findings.extend(found)
    report.images.append({"image": label, "pointer": pointer, "used_by": [p.name for p, _, _ in image_users], **stats})


# --- other meshes -------------------------------------------------------------------------------


def _validate_mesh(report: FileReport, path: Path, options: ValidateOptions, normal_map):
    from .. import ingest
    from .islands import MeshUV, build_islands

    if not path.exists():
        raise InputError(path, "file not found")
    load = getattr(ingest, "load", None)
    if load is None:  # pragma: no cover - ingest always provides load once installed whole
        raise InputError(path, "reading this mesh format needs tangentbake.ingest.load, which this installation lacks")
    asset = load(path)
    from .frames import check_tangent_data

    meshes = []
    for primitive in asset.primitives:
        entry = {
            "name": primitive.name,
            "vertices": primitive.vertex_count,
            "triangles": primitive.face_count,
            "tangents": primitive.tangents is not None,
        }
        if primitive.tangents is not None:
            found, stats = check_tangent_data(primitive, options)
            report.findings.extend(found)
            entry.update(stats)
        report.primitives.append(entry)
        if primitive.uvs is not None:
            meshes.append(MeshUV(primitive.name, primitive.positions, primitive.uvs, primitive.faces))
        elif normal_map is not None:
            report.findings.append(
                finding(
                    "MESH_NO_UVS",
                    "a normal map was given but this primitive has no UVs to sample it with",
                    primitive=primitive.name,
                )
            )
    if normal_map is not None:
        image = read_map(normal_map, max_pixels=options.max_pixels)
        islands = build_islands(meshes, image.width, image.height, options.thresholds) if meshes and options.mesh_checks else None
        with map_progress() as progress:
            found, stats = check_normal_map(
                image, options, in_gltf=False, islands=islands, where={"image": str(normal_map)}, progress=progress
            )
        report.findings.extend(found)
        report.images.append({"image": str(normal_map), "used_by": [m.name for m in meshes], **stats})
