"""The validate stage: normal-map image checks, tangent-data checks, findings and report.

Library entry points:

* :func:`validate_paths` / :func:`validate_file`: what ``tangentbake validate`` runs.
* :func:`check_normal_map` (image + optional islands) and :func:`check_tangent_data` (one
  primitive): the array-level checks, free of file I/O.
* :func:`read_map`: a normal-map image with its mip levels (OpenImageIO, imported lazily).
"""

from .findings import CODES, JSON_SCHEMA, SCHEMA, FileReport, Finding, Report
from .frames import check_tangent_data
from .image import MapImage, read_map
from .islands import IslandMap, MeshUV, build_islands
from .normalmap import check_normal_map
from .options import COMPARE_METHODS, Thresholds, ValidateOptions
from .run import validate_file, validate_paths

__all__ = [
    "CODES", "JSON_SCHEMA", "SCHEMA", "FileReport", "Finding", "Report", "check_tangent_data", "MapImage", "read_map",
    "IslandMap", "MeshUV", "build_islands", "check_normal_map", "COMPARE_METHODS", "Thresholds", "ValidateOptions",
    "validate_file", "validate_paths",
]
