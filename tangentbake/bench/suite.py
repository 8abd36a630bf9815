"""The measurement runs ``tangentbake bench`` prints: generated meshes, or the user's meshes.

Generated set (analytic truth from tangentbake.bench.generate), each family built at a target
triangle count so the same set scales from 10k to 1M triangles:

    sphere            UV sphere, near-square cells (poles excluded from the statistics)
    torus             ring torus, 2:1 UV cells (the seed variant's bias shows here)
    plane-aniso       plane, u = 2x, v = y (anisotropic texel stretch)
    plane-shear       plane, u = x + y, v = y (sheared UVs)
    cylinder-stretch  open cylinder, u stretched 4x around

On the user's meshes there is no analytic truth: every configuration is compared per corner
with --method mikktspace, the tangent basis bakers use.
"""

from __future__ import annotations

import math
import re

import numpy as np

from ..errors import OptionsError
from . import generate
from .accuracy import vertex_errors
from .metrics import Configuration, angle_degrees, contract, summarize
from .timing import timed_bake, warm_up

DEFAULT_SIZES = (10_000, 100_000)
LARGE_SIZE = 1_000_000


def _side(target: int, ratio: float = 1.0) -> tuple[int, int]:
    """Grid (a, b) with a = ratio * b and 2ab close to the target triangle count."""
    b = max(3, round(math.sqrt(target / (2.0 * ratio))))
    a = max(3, round(target / (2.0 * b)))
    return a, b


def _sphere(target):
    return generate.sphere_mesh(target)


def _torus(target):
    return generate.torus(*_side(target, 2.0))


def _plane_aniso(target):
    return generate.plane(*_side(target), uv_matrix=((2.0, 0.0), (0.0, 1.0)))


def _plane_shear(target):
    return generate.plane(*_side(target), uv_matrix=((1.0, 1.0), (0.0, 1.0)))


def _cylinder(target):
    return generate.cylinder(*_side(target, 2.0), u_scale=4.0, v_scale=1.0)


FAMILIES = {
    "sphere": _sphere,
    "torus": _torus,
    "plane-aniso": _plane_aniso,
    "plane-shear": _plane_shear,
    "cylinder-stretch": _cylinder,
}

_SIZE = re.compile(r"\s*(\d+(?:\.\d+)?)\s*([kKmM]?)\s*")


def parse_size(text: str) -> int:
    """'10k', '100k', '1M' or a plain number of triangles."""
    match = _SIZE.fullmatch(str(text))
    if not match:
        raise OptionsError(f"bench: a size is a triangle count such as 10k, 100k or 1M, got {text!r}")
    value = float(match.group(1)) * {"": 1, "k": 1e3, "m": 1e6}[match.group(2).lower()]
    if not 12 <= value <= 50e6:
        raise OptionsError(f"bench: sizes must be between 12 and 50M triangles, got {text!r}")
    return int(value)


def _row(mesh, triangles, configuration, best, median, stats, vertices_out: int) -> dict:
    row = {
        "mesh": mesh,
        "triangles": int(triangles),
        "method": configuration.method,
        "weight": None if configuration.method == "mikktspace" else configuration.weight,
        "configuration": configuration.label,
        "seconds": best,
        "median_seconds": median,
        "mtri_per_s": triangles / best / 1e6 if best > 0 else float("inf"),
        "vertices_out": int(vertices_out),
    }
    row.update(stats)
    return row


def run_generated(
    configurations: list[Configuration], sizes=DEFAULT_SIZES, families=None, repeats: int = 3, progress=None
) -> list[dict]:
    """One row per (family, size, configuration): time, accuracy against truth, contract."""
    warm_up(configurations)
    rows = []
    for family in families or FAMILIES:
        for size in sizes:
            primitive, truth = FAMILIES[family](size)
            runs = 1 if size >= LARGE_SIZE else repeats
            for configuration in configurations:
                best, median, baked = timed_bake(primitive, configuration, runs)
                angle, w_ok = vertex_errors(baked, truth)
                stats = summarize(angle)
                stats["w_mismatch"] = int(np.count_nonzero(~w_ok))
                stats["valid"] = contract(baked.tangents, baked.normals, baked.faces)["valid"]
                row = _row(family, primitive.face_count, configuration, best, median, stats, baked.vertex_count)
                row["reference"] = "analytic"
                rows.append(row)
                if progress:
                    progress(row)
    return rows


def run_meshes(paths, configurations: list[Configuration], repeats: int = 3, progress=None) -> list[dict]:
    """One row per (file, configuration): time over all primitives, agreement with mikktspace.

    Files are read and prepared as ``tangentbake bake`` does (computed normals where missing,
    UVs unwrapped where missing); the errors of all primitives of a file are pooled.
    """
    from ..bake.options import IngestOptions, TangentOptions
    from ..errors import InputError
    from ..ingest import load, prepare
    from ..tangents import bake_tangents

    warm_up(configurations)
    rows = []
    for path in paths:
        asset = load(path)
        prepared = []
        for primitive in asset.primitives:
            try:
                prepared.append(prepare(primitive, IngestOptions()))
            except InputError as error:
                raise InputError(path, error.problem) from None
        references = [bake_tangents(p, TangentOptions(method="mikktspace")) for p in prepared]
        reference_corners = [r.tangents[r.faces] for r in references]
        triangles = sum(p.face_count for p in prepared)
        for configuration in configurations:
            best = median = 0.0
            angles, w_mismatch, valid, vertices = [], 0, True, 0
            for primitive, reference in zip(prepared, reference_corners):
                b, m, baked = timed_bake(primitive, configuration, repeats)
                best += b
                median += m
                ours = baked.tangents[baked.faces].reshape(-1, 4)
                ref = reference.reshape(-1, 4)
                angles.append(angle_degrees(ours[:, :3], ref[:, :3]))
                w_mismatch += int(np.count_nonzero(ours[:, 3] != ref[:, 3]))
                valid &= contract(baked.tangents, baked.normals, baked.faces)["valid"]
                vertices += baked.vertex_count
            stats = summarize(np.concatenate(angles) if angles else np.zeros(0))
            stats["w_mismatch"] = w_mismatch
            stats["valid"] = valid
            row = _row(str(path), triangles, configuration, best, median, stats, vertices)
            row["reference"] = "mikktspace"
            rows.append(row)
            if progress:
                progress(row)
    return rows
