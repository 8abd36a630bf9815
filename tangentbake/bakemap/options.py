"""The options of ``bake-map``, with their documented defaults (docs/bake-map.md); the command
line reads its defaults from here."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .. import green_names
from ..bake.options import METHODS, UNWRAP_MODES
from ..errors import OptionsError

SPACES = ("tangent", "object")
DEPTHS = ("8", "16", "float")
# output suffix -> the depths it holds, the first being the default
OUTPUT_FORMATS = {".png": ("8", "16"), ".exr": ("float",), ".tif": ("8", "16", "float"), ".tiff": ("8", "16", "float")}
SAMPLES = (1, 4, 9, 16)  # an s x s grid of samples per texel
DEFAULT_DISTANCE = "2%"  # of LOW's bounding-box diagonal
MAX_PIXELS = 1 << 28  # 16384^2: the largest map baked without --max-pixels
OVERLAP_LIMIT = 0.01  # share of covered texels more than one LOW triangle claims, above which baking is refused
MISS_WARNING = 0.01  # share of covered texels whose ray finds HIGH nowhere, above which the report warns
_DISTANCE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(%?)\s*$")


def parse_distance(text: str) -> tuple[float, bool]:
    """``'0.05'`` -> (0.05, False): an absolute distance in LOW's units; ``'2%'`` -> (0.02, True):
    a fraction of LOW's bounding-box diagonal. Refuses zero, negative, NaN and infinite values."""
    match = _DISTANCE.match(str(text))
    value = float(match.group(1)) if match else math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise OptionsError(f"--distance {text!r}: give a positive distance in LOW's units (0.05) or a share of its diagonal (2%)")
    if match.group(2):
        return value / 100.0, True
    return value, False


def parse_size(text: str) -> tuple[int, int]:
    """``'2048'`` or ``'2048x1024'`` (width x height) -> (width, height), each 1 to 65536."""
    match = re.match(r"^\s*(\d+)\s*(?:[xX]\s*(\d+))?\s*$", str(text))
    if not match:
        raise OptionsError(f"--size {text!r}: give WIDTHxHEIGHT (2048x1024) or one number for a square map")
    width = int(match.group(1))
    height = int(match.group(2)) if match.group(2) else width
    if not (1 <= width <= 65536 and 1 <= height <= 65536):
        raise OptionsError(f"--size {text!r}: each side must be 1 to 65536 texels")
    return width, height


@dataclass(frozen=True)
class BakeMapOptions:
    """How ``bake-map`` bakes (docs/bake-map.md).

    size: (width, height) of the map in texels.
    distance: how far from LOW the rays look for HIGH: ``'2%'`` of LOW's bounding-box diagonal
        (the default) or an absolute value in LOW's units; every ray starts that far outside
        LOW along its normal and looks twice as far inward. Ignored with ``cage``.
    cage: a mesh with LOW's triangles and UVs whose points the rays start from, toward LOW.
    method: the tangents the map is expressed in: None keeps LOW's own TANGENT where it has one
        that meets the output contract and bakes bake's default method elsewhere; a method name
        bakes every primitive with it.
    samples: samples per texel on a fixed s x s grid (1, 4, 9 or 16), averaged.
    space: ``tangent`` (in LOW's tangent frame) or ``object`` (object-space normals).
    green: the map's green convention, ``opengl`` (+Y up, glTF's) or ``directx``.
    depth: None (8-bit for PNG and TIFF, float for EXR), ``8``, ``16`` or ``float``.
    dilate: texels filled beyond the UV islands' borders (as bakers pad against bleeding).
    unwrap: LOW without UVs: ``auto`` unwraps it (the UVs exist only in ``mesh_out``, which is
        then required), ``always`` re-unwraps, ``never`` refuses.
    max_pixels: the largest map (width x height) baked.
    mesh_out: write LOW with the tangents the map was baked in and the map as its normalTexture.
    """

    size: tuple[int, int] = (2048, 2048)
    distance: str = DEFAULT_DISTANCE
    cage: str | None = None
    method: str | None = None
    samples: int = 1
    space: str = "tangent"
    green: str = "opengl"
    depth: str | None = None
    dilate: int = 4
    unwrap: str = "auto"
    crease: float | None = None
    max_pixels: int = MAX_PIXELS
    mesh_out: str | None = None

    def __post_init__(self):
        width, height = self.size
        if not (isinstance(width, int) and isinstance(height, int) and width >= 1 and height >= 1):
            raise OptionsError(f"--size {width}x{height}: each side must be a positive number of texels")
        if width * height > self.max_pixels:
            raise OptionsError(
                f"--size {width}x{height}: {width * height} texels is more than --max-pixels {self.max_pixels}; "
                "raise --max-pixels to bake a map this large"
            )
        parse_distance(self.distance)
        if self.method is not None and self.method not in METHODS:
            raise OptionsError(f"unknown tangent method {self.method!r}; choose one of {', '.join(METHODS)}")
        if self.samples not in SAMPLES:
            raise OptionsError(f"--samples {self.samples}: choose one of {', '.join(map(str, SAMPLES))} (an s x s grid)")
        if self.space not in SPACES:
            raise OptionsError(f"--space {self.space!r}: choose one of {', '.join(SPACES)}")
        if self.green not in green_names.OPTION_SPELLINGS:
            raise OptionsError(f"--green {self.green!r}: choose opengl or directx")
        if self.depth is not None and self.depth not in DEPTHS:
            raise OptionsError(f"--depth {self.depth!r}: choose one of {', '.join(DEPTHS)}")
        if not (isinstance(self.dilate, int) and 0 <= self.dilate <= 4096):
            raise OptionsError(f"--dilate {self.dilate}: give 0 to 4096 texels")
        if self.unwrap not in UNWRAP_MODES:
            raise OptionsError(f"unknown unwrap mode {self.unwrap!r}; choose one of {', '.join(UNWRAP_MODES)}")
        if self.crease is not None and not (0.0 <= float(self.crease) <= 180.0):
            raise OptionsError(f"--crease must be between 0 and 180 degrees, got {self.crease}")
        if self.mesh_out is not None and (self.space != "tangent" or self.green != "opengl"):
            raise OptionsError(
                "--mesh-out: a glTF normalTexture is a tangent-space map with OpenGL green (+Y up); "
                "bake with --space tangent --green opengl, or without --mesh-out"
            )
        if not (isinstance(self.max_pixels, int) and self.max_pixels >= 1):
            raise OptionsError(f"--max-pixels {self.max_pixels}: give a positive number")
