"""tangentbake: bake tangent frames into meshes, validate them, and prove them by rendering.

The public API is imported lazily (``tangentbake --help`` must not pay for numpy and scipy):

    load(path) -> Asset                       read any supported mesh file
    prepare(primitive, IngestOptions)         normals and UVs where missing
    bake_tangents(primitive, TangentOptions)  tangent frames (exact, seed, mikktspace)
    bake_file(input, output, BakeOptions)     the whole job, as ``tangentbake bake`` runs it
    write_asset(asset, primitives, out, changed)
    BakeOptions, IngestOptions, TangentOptions, Primitive, Asset, errors
"""

__version__ = "0.1.0"

from .lazy import exports as _exports

_EXPORTS = {
    "load": ".ingest",
    "prepare": ".ingest",
    "bake_tangents": ".tangents",
    "bake_file": ".bake.run",
    "write_asset": ".gltf.writer",
    "BakeOptions": ".bake.options",
    "IngestOptions": ".bake.options",
    "TangentOptions": ".bake.options",
    "Primitive": ".mesh",
    "Asset": ".mesh",
    "errors": ".errors:",
}

__all__ = sorted(_EXPORTS) + ["__version__"]
__getattr__ = _exports(__name__, _EXPORTS)
