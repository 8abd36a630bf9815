"""tangentbake: bake tangent frames into meshes, validate them, and prove them by rendering."""

__version__ = "0.1.0"
