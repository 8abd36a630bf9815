"""``validate --fix``: the repairs validate's findings name, applied through convert.

The fixable findings (explain.AUTOFIX) are damage in a map's pixels that the finding alone says
how to undo: NORMALMAP_GREEN_FLIPPED (green flipped to the declared convention, from the other
one: never re-detected), NORMALMAP_GAMMA_ENCODED (``--linearize``) and NORMALMAP_GAMMA_DECODED
(``--delinearize``). A map file is converted as ``tangentbake convert`` converts it; the maps of
a glTF/GLB are rewritten inside a copy of the asset that keeps every other byte
(tangentbake/convert/gltf_maps.py). Each fixed file is validated again, and the report shows the
fixed file in place of the input: what is left to fix, and the exit code that follows from it.

The input is never overwritten unless ``in_place`` is asked for; without it, one input is fixed
into ``output`` (which must not be the input itself). An input with nothing to fix is copied to
``output`` unchanged, so a pipeline that reads ``output`` finds the file either way.
"""

from __future__ import annotations

import os
from pathlib import Path

from .. import green_names
from ..errors import OptionsError
from .explain import AUTOFIX
from .findings import FileReport

NAMES = green_names.ALIASES


def planned_fixes(file: FileReport, convention: str) -> dict:
    """{image index (a glTF's) or None (a map file): {"codes": [...], "options": dict of
    ConvertOptions fields}} for the fixable findings of ``file``."""
    plan: dict = {}
    for f in file.findings:
        if f.code not in AUTOFIX:
            continue
        pointer = str(f.location.get("pointer", ""))
        if file.kind == "gltf":
            if not (pointer.startswith("/images/") and pointer[8:].isdigit()):
                continue
            key = int(pointer[8:])
        elif file.kind == "image":
            key = None
        else:
            continue  # a mesh's --normal-map is a file of its own: fix it as an image input
        entry = plan.setdefault(key, {"codes": [], "options": {}})
        entry["codes"].append(f.code)
        if f.code == "NORMALMAP_GREEN_FLIPPED":
            declared = NAMES.get(convention, convention)
            entry["options"].update(green=declared, from_green="directx" if declared == "opengl" else "opengl")
        elif f.code == "NORMALMAP_GAMMA_ENCODED":
            entry["options"]["linearize"] = True
        elif f.code == "NORMALMAP_GAMMA_DECODED":
            entry["options"]["delinearize"] = True
    return plan


def check_targets(paths: list[str], output: str | None, in_place: bool) -> None:
    """Refuse a --fix that would overwrite an input unasked, before any work."""
    if in_place and output is not None:
        raise OptionsError("--fix-output and --in-place contradict each other: write the fixes to a new file or into the input")
    if not in_place:
        if output is None:
            raise OptionsError("--fix needs --fix-output OUT (a new file), or --in-place to overwrite the input")
        if len(paths) != 1 or Path(paths[0]).is_dir():
            raise OptionsError("--fix-output takes one input file; fix several (or a folder) with --in-place")
        source, target = Path(paths[0]), Path(output)
        if target.exists() and os.path.exists(source) and os.path.samefile(source, target):
            raise OptionsError(f"{output}: --fix-output is the input itself; pass --in-place to overwrite the input")
        if source.suffix.lower() != target.suffix.lower():
            raise OptionsError(f"{output}: the fixed file keeps the input's format ({source.suffix or 'no extension'})")
        if not target.absolute().parent.is_dir():
            raise OptionsError(f"{output}: the output's folder does not exist")


def fix_file(file: FileReport, convention: str, output: str) -> dict:
    """Apply the fixes ``file``'s findings name and write ``output``; returns what was done."""
    from ..convert.options import ConvertOptions

    plan = planned_fixes(file, convention)
    done = {"input": file.path, "output": output, "fixed": []}
    if file.kind == "image":
        from ..convert.run import convert_map

        if not plan:
            if not (os.path.exists(output) and os.path.samefile(file.path, output)):
                _copy(file.path, output)
            return done
        entry = plan[None]
        summary = convert_map(file.path, output, ConvertOptions(**entry["options"]))
        done["fixed"].append({"image": file.path, "codes": entry["codes"], "operations": summary["operations"]})
        return done
    if file.kind != "gltf":
        _copy(file.path, output)  # a mesh: its tangent data has no automatic fix
        return done
    from ..convert.gltf_maps import convert_gltf_maps

    summary = convert_gltf_maps(
        file.path, output, images={index: ConvertOptions(**entry["options"]) for index, entry in plan.items()}
    )
    for image in summary["images"]:
        done["fixed"].append(
            {"image": image["pointer"], "codes": plan[image["image"]]["codes"], "operations": image["operations"]}
        )
    return done


def _copy(source: str, target: str) -> None:
    from ..batch.manifest import write_atomic

    write_atomic(Path(target).absolute(), Path(source).read_bytes())
