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

_EXPORTS = {
    "load": ("tangentbake.ingest", "load"),
    "prepare": ("tangentbake.ingest", "prepare"),
    "bake_tangents": ("tangentbake.tangents", "bake_tangents"),
    "bake_file": ("tangentbake.pipeline", "bake_file"),
    "write_asset": ("tangentbake.gltf.writer", "write_asset"),
    "BakeOptions": ("tangentbake.options", "BakeOptions"),
    "IngestOptions": ("tangentbake.options", "IngestOptions"),
    "TangentOptions": ("tangentbake.options", "TangentOptions"),
    "Primitive": ("tangentbake.mesh", "Primitive"),
    "Asset": ("tangentbake.mesh", "Asset"),
    "errors": ("tangentbake.errors", None),
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'tangentbake' has no attribute {name!r}")
    import importlib

    module_name, attribute = _EXPORTS[name]
    module = importlib.import_module(module_name)
    value = module if attribute is None else getattr(module, attribute)
    globals()[name] = value
    return value
