"""Preview: render a mesh through the emulated D3D9-style device and verify tangents by rendering.

``render_preview``, ``verify_frames``, ``probe_normal_map`` and ``heat_map`` live in
:mod:`tangentbake.preview.run`; they are imported on first use so that building the CLI (which
imports :mod:`tangentbake.preview.command`) does not import numpy.
"""

from ..lazy import exports as _exports

__all__ = ["render_preview", "verify_frames", "probe_normal_map", "heat_map"]
__getattr__ = _exports(__name__, dict.fromkeys(__all__, ".run"))
