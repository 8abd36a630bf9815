"""Options and thresholds of ``tangentbake validate``, as one frozen dataclass.

Every threshold has a documented default (docs/validate.md lists each with the finding it
drives). The CLI reads its defaults from here and sets any of them with
``--threshold NAME=VALUE``, so the command line and the library cannot drift.

The defaults come from the research notes (docs/research/normalmap-validation.md, §3 and §7)
and from measurements on the Khronos sample assets in fixtures/; where the notes give a rule
("z <= 0 on < 0.1 %", "median |s| >= 0.15 over mips 0-3") the number here is that rule. The
object-space and green-convention rules go further than the notes' so that correct real maps get
no error (docs/validate.md, "How the image checks decide", items 4 and 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

from .. import green_names
from ..bake.options import METHODS
from ..errors import OptionsError

# The options, the report and green.py's verdicts use the short codes (tangentbake/green_names.py);
# ValidateOptions takes either spelling.
CONVENTIONS = green_names.CODES
CONVENTION_CODES = green_names.TO_CODE
DEFAULT_MAX_PIXELS = 1 << 28  # 268,435,456 = 16384 x 16384 (validate/image.py refuses larger images)
CONVENTION_NAMES = green_names.LABELS

# The tangent method a fresh comparison runs by default: MikkTSpace, the tangents glTF's
# specification tells a client to compute when a primitive has none and the basis mainstream
# bakers write a map in, so "agrees" means a renderer shows the map as it was baked. Comparing
# with exact too (--method exact) is one option away; comparing with it by default flagged
# correct MikkTSpace data as disagreeing.
COMPARE_METHODS = ("mikktspace",)


@dataclass(frozen=True)
class Thresholds:
    """Every number a finding is decided by. Fractions are in [0, 1], angles in degrees."""

    # --- image: per-texel statistics (§3.1) ---
    unit_levels: float = 1.0
    """Unit-length tolerance in quantization steps: tol = unit_levels * sqrt(3) / (2**bits - 1)
    (8-bit: 0.0068, 16-bit: 2.6e-5); half floats use 2**-11 per channel, float32 2**-20."""
    unit_min_fraction: float = 0.99
    """NORMALMAP_NOT_UNIT when fewer texels (island texels with a mesh) than this are unit."""
    negative_z_max_fraction: float = 0.001
    """NORMALMAP_NEGATIVE_Z when more texels than this have z <= 0."""
    object_space_z_fraction: float = 0.01
    """NORMALMAP_OBJECT_SPACE when more texels (of those near unit length) than this point
    clearly into the surface, z < -object_space_depth ..."""
    object_space_depth: float = 0.25
    """... (z below minus this: more than asin(0.25) = 14.5 deg below the horizon, where no
    bevel of a tangent-space bake reaches) ..."""
    object_space_mean_z: float = 0.5
    """... or when the mean normal has z below this and leans from +Z by more than ..."""
    object_space_mean_tilt: float = 30.0
    """... this many degrees."""
    gamma_min_gain: float = 0.5
    """A gamma or encoding-family hypothesis wins when, on the sampled texels where the
    hypotheses disagree, it makes at least this fraction more of them unit length (within 0.03)
    than the standard 2c - 1 decoding ..."""
    gamma_min_fit: float = 0.8
    """... and makes at least this fraction of them unit length."""
    clipped_max_fraction: float = 0.005
    """NORMALMAP_CLIPPED when more texels than this have R or G at 0 or full scale."""
    flat_max_degrees: float = 1.0
    """NORMALMAP_FLAT when 99 % of texels tilt less than this from +Z."""
    mip_max_degrees: float = 3.0
    """NORMALMAP_MIP_INCONSISTENT when the median angle between a stored mip and the
    renormalized box filter of the level above exceeds this."""
    # --- image: green convention (§3.2) ---
    green_min_z: float = 0.3
    """Texels with z below this are left out of the curl score (slopes blow up near the horizon)."""
    green_min_score: float = 0.15
    """A verdict needs the median curl score over mips 0-3 to be at least this far from 0."""
    green_tile_size: int = 128
    """Tile size (texels at mip 0) of the tile vote."""
    green_tile_min_score: float = 0.2
    """Tiles (and islands) with |s| above this vote."""
    green_tile_agreement: float = 0.8
    """A verdict needs this fraction of the voting tiles on its side."""
    green_mip_conflict: float = 0.1
    """A mip counts for a side when its score is at least this far from 0; no verdict when mips
    count for both sides."""
    green_fit_margin: float = 0.1
    """A verdict needs the integration (where it runs) to leave at most (1 - this) times the
    gradient energy unexplained on its side that it leaves on the other."""
    green_mips: int = 4
    """How many mip levels (from 0) the score is computed on."""
    # --- image with a mesh: islands (§3.2, §3.4, §3.5) ---
    island_erosion: int = 2
    """Island masks are eroded by this many texels before the per-island vote."""
    island_min_blocks: int = 64
    """Islands with fewer usable 2x2 blocks than this do not vote."""
    island_min_agreement: float = 0.8
    """With a global verdict out of reach, islands decide when this fraction of >= 3 voters agree."""
    padding_px: int = 0
    """Required padding in texels; 0 = the Polycount table: max(2, size / 128) (16 px at 2048)."""
    padding_degrees: float = 15.0
    """A gutter texel counts as padded when its normal is within this angle of the nearest island texel."""
    padding_min_fraction: float = 0.9
    """At each distance up to the padding, at least this fraction of an island's gutter texels must be padded."""
    used_min_fraction: float = 0.5
    """NORMALMAP_UNUSED_TEXELS (info) when islands cover less of the map than this."""
    density_max_spread: float = 2.0
    """UV_TEXEL_DENSITY_SPREAD (info) when the densest island is more than this many times the sparsest."""
    stretch_ratio: float = 3.0
    """A triangle is stretched when the singular values of its UV Jacobian differ by more than this ratio ..."""
    stretch_max_fraction: float = 0.1
    """... and UV_STRETCH (warning) when more than this fraction of the surface area is stretched."""
    # --- tangent data (§1.1, §7) ---
    vector_unit_tolerance: float = 1e-4
    """*_UNIT_IMPRECISE (warning) above this | |v| - 1 | (float and SHORT data; BYTE data: the error bound below)."""
    vector_unit_error: float = 0.00674
    """*_NOT_UNIT (error) above this: the Khronos validator's limit (8-bit signed quantization)."""
    orthogonal_tolerance: float = 1e-3
    """TANGENT_NOT_ORTHOGONAL when |T . N| exceeds this (BYTE data: 2x the 8-bit error bound)."""
    sign_min_agreement: float = 0.99
    """TANGENT_SIGN_MISMATCH when fewer non-degenerate triangles than this follow the glTF w rule."""
    agreement_degrees: float = 10.0
    """TANGENT_METHOD_DISAGREES counts vertices off by more than this many degrees ..."""
    agreement_max_fraction: float = 0.05
    """... and warns when they are more than this fraction of the vertices."""

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise OptionsError(f"threshold {f.name} must be a finite number, got {value!r}")
            if f.type == "int" and int(value) != value:
                raise OptionsError(f"threshold {f.name} must be an integer, got {value}")
            if value < 0:
                raise OptionsError(f"threshold {f.name} must not be negative, got {value}")
            if (
                f.name.endswith("_fraction")
                or f.name.endswith("_agreement")
                or f.name in ("gamma_min_fit", "gamma_min_gain", "green_fit_margin", "object_space_depth", "object_space_mean_z")
            ) and value > 1:
                raise OptionsError(f"threshold {f.name} is a fraction and must be at most 1, got {value}")
        if self.green_tile_size < 8:
            raise OptionsError(f"threshold green_tile_size must be at least 8 texels, got {self.green_tile_size}")
        if not 1 <= self.green_mips <= 12:
            raise OptionsError(f"threshold green_mips must be between 1 and 12, got {self.green_mips}")
        if self.object_space_mean_tilt > 90:
            raise OptionsError(
                f"threshold object_space_mean_tilt is an angle from +Z and must be at most 90 degrees, got {self.object_space_mean_tilt}"
            )
        if self.stretch_ratio < 1 or self.density_max_spread < 1:
            raise OptionsError("thresholds stretch_ratio and density_max_spread are ratios and must be at least 1")

    def with_values(self, values: dict[str, str | float]) -> "Thresholds":
        """A copy with some thresholds set from ``{name: value}`` (values may be strings)."""
        known = {f.name: f for f in fields(self)}
        changes = {}
        for name, raw in values.items():
            if name not in known:
                raise OptionsError(f"unknown threshold {name!r}; `tangentbake explain --thresholds` lists them")
            try:
                value = float(raw)
            except (TypeError, ValueError):
                raise OptionsError(f"threshold {name} must be a number, got {raw!r}") from None
            changes[name] = int(value) if known[name].type == "int" and value.is_integer() else value
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class ValidateOptions:
    """What ``validate`` checks and how.

    convention: the green convention normal maps must follow: ``gl`` (OpenGL, +Y up, what glTF
        requires) or ``dx`` (DirectX, Y down); ``opengl`` and ``directx`` are read as those.
    strict: warnings fail the run too (exit code 1).
    compare: tangent methods to compare supplied tangents with (default: every method of the
        tangent stage except the tutorial's ``seed``).
    mesh_checks: run the with-mesh image checks (islands, padding, votes, density, stretch).
    thresholds: every number a finding is decided by.
    max_pixels: images declaring more pixels (width x height, every mip level's first) are input
        errors, refused from their header before any pixel is decoded (default 16384 x 16384).
    """

    convention: str = "gl"
    strict: bool = False
    compare: tuple[str, ...] = COMPARE_METHODS
    mesh_checks: bool = True
    thresholds: Thresholds = field(default_factory=Thresholds)
    max_pixels: int = DEFAULT_MAX_PIXELS

    def __post_init__(self):
        if isinstance(self.max_pixels, bool) or not isinstance(self.max_pixels, int) or self.max_pixels < 1:
            raise OptionsError(f"--max-pixels must be a positive whole number, got {self.max_pixels!r}")
        object.__setattr__(self, "convention", CONVENTION_CODES.get(self.convention, self.convention))
        if self.convention not in CONVENTIONS:
            raise OptionsError(f"unknown convention {self.convention!r}; choose opengl or directx")
        unknown = [m for m in self.compare if m not in METHODS]
        if unknown:
            raise OptionsError(f"unknown tangent method {unknown[0]!r} for --method; choose from {', '.join(METHODS)}")
        object.__setattr__(self, "compare", tuple(dict.fromkeys(self.compare)))

    def as_dict(self) -> dict:
        return {
            "convention": self.convention,
            "strict": self.strict,
            "compare": list(self.compare),
            "mesh_checks": self.mesh_checks,
            "thresholds": self.thresholds.as_dict(),
            "max_pixels": self.max_pixels,
        }
