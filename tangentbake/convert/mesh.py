"""The mesh side of ``convert``: every primitive of a file with normals, UVs and tangents.

:func:`bake_asset` belongs in ``tangentbake/pipeline.py`` (the one place that knows the order of
the stages) and will be moved there; it lives here until then. It is the bake pipeline without
the writer: load, prepare (normals, UVs), tangents (the file's TANGENT kept unless a method is
asked for), and the output-contract check.
"""

from __future__ import annotations

from .. import ingest
from ..errors import InputError, InternalError
from ..mesh import Asset, Primitive
from ..options import IngestOptions, TangentOptions
from ..pipeline import check_tangents
from ..tangents import bake_tangents


# Belongs in tangentbake/pipeline.py (the bake pipeline without the writer); it will be moved there.
def bake_asset(path, method: str | None = None, *, unwrap: str = "never", asset: Asset | None = None) -> list[Primitive]:
    """Every primitive of the mesh file ``path``, prepared, with tangents.

    method : None keeps a primitive's TANGENT (it must meet the output contract of
        docs/conventions.md: unit xyz, w = ±1, one w per triangle) and bakes the default method
        where there is none; a method name bakes every primitive with it.
    unwrap : ingest's unwrap mode (``never``: a primitive without UVs is an InputError).
    asset : the file already loaded (``ingest.load(path)``), to read it once for several calls.

    Each primitive's ``stats['tangent_source']`` says where its tangents came from: ``file`` or
    the method baked. Triangle order is kept by every stage, so triangle i of the result is
    triangle i of the file.
    """
    if asset is None:
        asset = ingest.load(path)
    options = IngestOptions(unwrap=unwrap)
    result = []
    for primitive in asset.primitives:
        try:
            prepared = ingest.prepare(primitive, options)
        except InputError as error:
            if error.path is None:
                raise InputError(asset.path, error.problem) from None
            raise
        if method is None and prepared.tangents is not None:
            try:
                check_tangents(prepared)
            except InternalError:
                raise InputError(asset.path, f"{prepared.name}: its TANGENT is not usable as stored (it must be finite, "
                                             "unit length, w = +-1 and one w per triangle); pass --method exact or "
                                             "--method mikktspace to bake new tangents") from None
            result.append(prepared.with_(stats={**prepared.stats, "tangent_source": "file"}))
            continue
        chosen = method or TangentOptions().method
        baked = bake_tangents(prepared, TangentOptions(method=chosen))
        check_tangents(baked)
        result.append(baked.with_(stats={**baked.stats, "tangent_source": chosen}))
    return result
