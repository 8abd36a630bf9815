"""Preview: render a mesh through the emulated D3D9-style device and verify tangents by rendering.

``render_preview``, ``verify_frames``, ``probe_normal_map`` and ``heat_map`` live in
:mod:`tangentbake.preview.run`; they are imported on first use so that building the CLI (which
imports :mod:`tangentbake.preview.command`) does not import numpy.
"""

_RUN_NAMES = ("render_preview", "verify_frames", "probe_normal_map", "heat_map")


def __getattr__(name):
    if name in _RUN_NAMES:
        from . import run

        return getattr(run, name)
    raise AttributeError(f"module 'tangentbake.preview' has no attribute {name!r}")
