"""Preview options and their allowed values (no numpy: the CLI imports this to build --help)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import OptionsError

MODES = ("shaded", "normals", "tangents", "bitangents", "uv", "handedness")
CULL_MODES = ("none", "back")
ENCODINGS = ("srgb", "linear")
GREEN = ("opengl", "directx")
TANGENT_SOURCES = ("file", "bake")
MAX_FOV = 170.0  # beyond this the near plane (dist − 1.01R) would cut into the bounding sphere


@dataclass(frozen=True)
class PreviewOptions:
    """How ``preview`` renders (every field is a CLI option of the same name).

    size: (width, height) in pixels.
    fov: vertical field of view in degrees, 0 < fov <= 170.
    view: direction from the bounding-box centre towards the eye.
    light: direction towards the (white, intensity 1, directional) light.
    ka, kd, ks, shininess: ambient, diffuse, specular weights and Blinn-Phong exponent.
    mode: shaded, or a debug view: normals, tangents, bitangents, uv, handedness.
    cull: ``none`` or ``back`` (counter-clockwise is front, as in glTF).
    encode: ``srgb`` (the standard curve before 8-bit rounding) or ``linear``.
    exr: also write the linear float image beside the PNG.
    shadows: one shadow map (a DEFAULT resource) from the light, point-sampled.
    shadow_size: shadow map width and height.
    tile: screen tile size of one draw call, in pixels.
    green: normal-map green convention: ``opengl`` (+Y up, glTF) or ``directx``.
    tangents: ``file`` (the file's TANGENT where present, baked where missing) or ``bake``
        (always bake with ``method``).
    method: tangent method for baking (tangentbake.bake.options.METHODS).
    tolerance: --verify fails when the 99th percentile of the per-pixel angle is above this
        many degrees.
    max_losses: a frame that has not completed after this many device losses is an error
        (a schedule like every:2 can never complete one).
    """

    size: tuple[int, int] = (512, 512)
    fov: float = 45.0
    view: tuple[float, float, float] = (1.0, 0.5, 1.0)
    light: tuple[float, float, float] = (0.0, 1.0, 1.0)
    ka: float = 0.1
    kd: float = 0.6
    ks: float = 0.3
    shininess: float = 32.0
    mode: str = "shaded"
    cull: str = "none"
    encode: str = "srgb"
    exr: bool = False
    shadows: bool = False
    shadow_size: int = 1024
    tile: int = 128
    green: str = "opengl"
    tangents: str = "file"
    method: str = "mikktspace"
    tolerance: float = 1.0
    max_losses: int = 64

    def __post_init__(self):
        from ..bake.options import METHODS

        width, height = self.size
        if not (1 <= int(width) <= 16384 and 1 <= int(height) <= 16384):
            raise OptionsError(f"--size must be between 1 and 16384 pixels per side, got {width}x{height}")
        if not (0.0 < float(self.fov) <= MAX_FOV):
            raise OptionsError(f"--fov must be in (0, {MAX_FOV:g}] degrees, got {self.fov}")
        for name in ("view", "light"):
            vector = tuple(getattr(self, name))
            finite = len(vector) == 3 and all(math.isfinite(float(x)) for x in vector)
            if not finite or not any(float(x) != 0.0 for x in vector):
                raise OptionsError(f"--{name} must be three finite numbers, not all zero, got {getattr(self, name)!r}")
        for name in ("ka", "kd", "ks", "shininess", "tolerance"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise OptionsError(f"--{name} must be a finite number >= 0, got {value}")
        for name, allowed in (
            ("mode", MODES),
            ("cull", CULL_MODES),
            ("encode", ENCODINGS),
            ("green", GREEN),
            ("tangents", TANGENT_SOURCES),
            ("method", METHODS),
        ):
            if getattr(self, name) not in allowed:
                raise OptionsError(f"--{name}: unknown value {getattr(self, name)!r}; choose one of {', '.join(allowed)}")
        if not (1 <= int(self.tile) <= 4096):
            raise OptionsError(f"--tile must be between 1 and 4096 pixels, got {self.tile}")
        if not (1 <= int(self.shadow_size) <= 16384):
            raise OptionsError(f"--shadow-size must be between 1 and 16384, got {self.shadow_size}")
        if int(self.max_losses) < 1:
            raise OptionsError(f"--max-losses must be >= 1, got {self.max_losses}")


def reference_method() -> str:
    """The method --verify compares against: MikkTSpace once it exists, the exact method until then."""
    from ..bake.options import METHODS

    return "mikktspace" if "mikktspace" in METHODS else "exact"
