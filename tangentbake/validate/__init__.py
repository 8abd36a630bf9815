"""The validate stage: normal-map image checks, tangent-data checks, findings and report.

Library entry points:

* :func:`validate_paths` / :func:`validate_file`: what ``tangentbake validate`` runs.
* :func:`check_normal_map` (image + optional islands) and :func:`check_tangent_data` (one
  primitive): the array-level checks, free of file I/O.
* :func:`read_map`: a normal-map image with its mip levels (OpenImageIO, imported lazily).
"""

from ..lazy import exports as _exports

_EXPORTS = {
    "CODES": ".findings",
    "JSON_SCHEMA": ".findings",
    "SCHEMA": ".findings",
    "FileReport": ".findings",
    "Finding": ".findings",
    "Report": ".findings",
    "check_tangent_data": ".frames",
    "MapImage": ".image",
    "read_map": ".image",
    "IslandMap": ".islands",
    "MeshUV": ".islands",
    "build_islands": ".islands",
    "check_normal_map": ".normalmap",
    "COMPARE_METHODS": ".options",
    "Thresholds": ".options",
    "ValidateOptions": ".options",
    "validate_file": ".run",
    "validate_paths": ".run",
}

__all__ = [
    "CODES",
    "JSON_SCHEMA",
    "SCHEMA",
    "FileReport",
    "Finding",
    "Report",
    "check_tangent_data",
    "MapImage",
    "read_map",
    "IslandMap",
    "MeshUV",
    "build_islands",
    "check_normal_map",
    "COMPARE_METHODS",
    "Thresholds",
    "ValidateOptions",
    "validate_file",
    "validate_paths",
]

__getattr__ = _exports(__name__, _EXPORTS)  # the CLI imports validate.command for --help, without numpy
