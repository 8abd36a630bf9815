"""The mesh side of ``convert``: every primitive of a file with normals, UVs and tangents,
through the pipeline (:func:`tangentbake.bake.run.framed_primitives`)."""

from __future__ import annotations

from .. import ingest
from ..mesh import Asset, Primitive


def bake_asset(path, method: str | None = None, *, unwrap: str = "never", asset: Asset | None = None) -> list[Primitive]:
    """Every primitive of the mesh file ``path``, prepared, with tangents (see
    bake.run.framed_primitives for ``method`` and ``unwrap``). asset : the file already loaded
    (``ingest.load(path)``), to read it once for several calls."""
    from ..bake.run import framed_primitives

    return framed_primitives(ingest.load(path) if asset is None else asset, method, unwrap)
