"""Options of ``tangentbake convert``, as one frozen dataclass (the CLI reads its defaults here).

Contradictions are refused when the options are built (``OptionsError``, exit 2), before any
file is read: a conversion either does what was asked or writes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

from .. import green_names
from ..bake.options import METHODS, UNWRAP_MODES
from ..errors import OptionsError

GREEN = green_names.OPTION_SPELLINGS
FROM_GREEN = (*green_names.OPTION_SPELLINGS, "auto")
SPACES = ("tangent", "object")
CHANNELS = ("rgb", "rg")
DEPTHS = ("8", "16", "float")
NEIGHBOURS = (4, 8)
UNWRAP = UNWRAP_MODES  # auto, always, never: bake's
MAX_DILATE = 1024


@dataclass(frozen=True)
class ConvertOptions:
    """What ``convert`` does to a normal map (docs/convert.md).

    green: the output's green convention, ``opengl`` (+Y up, glTF's) or ``directx`` (Y down).
        None: the input's (tangent-space input), opengl (object-space input).
    from_green: the input's green convention; ``auto`` asks the curl test of
        ``tangentbake/validate/green.py`` and refuses an inconclusive map. None: ``auto`` when
        ``green`` is given (so ``--green opengl`` means "make it OpenGL"), else opengl.
    renormalize: scale every texel to unit length.
    linearize: undo an sRGB encoding applied to a linear map (the curve's decode on each code;
        the result is renormalized, since undoing the curve amplifies quantization).
    delinearize: undo an sRGB decoding applied to a linear map (the curve's encode; renormalized).
    channels: ``rgb`` or ``rg`` (two-channel, Z dropped); None: the input's (RGBA keeps alpha).
    depth: ``8``, ``16`` or ``float``; None: the input's.
    mesh: a mesh file (any format ``bake`` reads) whose UVs the map is laid out on.
    from_space / to_space: ``tangent`` or ``object``: the space the input is in and the output is
        to be in (with a mesh).
    from_tangents: the tangents the input map was made for, when they are not the mesh's: a method
        name (exact, seed, mikktspace) or a mesh file with the same triangles and UVs that carries
        them. The output, read through the mesh's tangents, gives the same object-space normals.
    method: bake the mesh's tangents with this method (None: the file's TANGENT, or the default
        method where it has none).
    unwrap: ``auto`` (the default: a mesh without UVs is unwrapped with xatlas, as ``bake`` does;
        right for maps made through tangentbake's own unwrap, which gives the same UVs for the
        same mesh), ``always`` (every mesh re-unwrapped, as ``bake --unwrap always``) or
        ``never`` (a mesh without UVs is an error: the map is laid out on given UVs only).
    dilate: fill this many texels beyond the UV islands' borders.
    dilate_neighbours: 4 or 8: the neighbours a dilated texel averages.
    """

    green: str | None = None
    from_green: str | None = None
    renormalize: bool = False
    linearize: bool = False
    delinearize: bool = False
    channels: str | None = None
    depth: str | None = None
    mesh: str | None = None
    from_space: str = "tangent"
    to_space: str = "tangent"
    from_tangents: str | None = None
    method: str | None = None
    unwrap: str = "auto"
    dilate: int = 0
    dilate_neighbours: int = 8

    def __post_init__(self):
        def choice(name, value, allowed, flag):
            if value is not None and value not in allowed:
                raise OptionsError(f"{flag} {value!r}: choose one of {', '.join(map(str, allowed))}")

        choice("green", self.green, GREEN, "--green")
        choice("from_green", self.from_green, FROM_GREEN, "--from-green")
        choice("channels", self.channels, CHANNELS, "--channels")
        choice("depth", self.depth, DEPTHS, "--depth")
        choice("from_space", self.from_space, SPACES, "--from")
        choice("to_space", self.to_space, SPACES, "--to")
        choice("method", self.method, METHODS, "--method")
        choice("unwrap", self.unwrap, UNWRAP, "--unwrap")
        choice("dilate_neighbours", self.dilate_neighbours, NEIGHBOURS, "--dilate-neighbours")
        if isinstance(self.dilate, bool) or not isinstance(self.dilate, int) or not 0 <= self.dilate <= MAX_DILATE:
            raise OptionsError(f"--dilate must be a whole number of texels from 0 to {MAX_DILATE}, got {self.dilate!r}")
        if self.linearize and self.delinearize:
            raise OptionsError("--linearize and --delinearize undo opposite damage: pass one of them")
        if self.mesh is None:
            needs = [
                flag
                for flag, used in (
                    ("--from object", self.from_space == "object"),
                    ("--to object", self.to_space == "object"),
                    ("--from-tangents", self.from_tangents is not None),
                    ("--method", self.method is not None),
                    ("--dilate", self.dilate > 0),
                )
                if used
            ]
            if needs:
                raise OptionsError(f"{needs[0]} needs --mesh (the mesh whose UVs the map is laid out on)")
        if self.from_space == "object" and self.to_space == "object":
            raise OptionsError("--from object --to object: both sides are object space, nothing to convert")
        if self.from_space == "object":
            if self.from_tangents is not None:
                raise OptionsError(
                    "--from-tangents names the tangents a tangent-space input was made for; the input is object space (--from object)"
                )
            if self.from_green is not None:
                raise OptionsError("--from-green applies to tangent-space input; the input is object space (--from object)")
        if self.to_space == "object":
            if self.green is not None:
                raise OptionsError("--green applies to tangent-space output; the output is object space (--to object)")
            if self.channels == "rg":
                raise OptionsError("--channels rg drops Z, which an object-space map needs (its sign varies)")
            if self.method is not None and self.from_tangents is not None:
                raise OptionsError(
                    "--to object with --from-tangents reads the input through --from-tangents; --method has nothing to bake"
                )
        if self.method is not None and self.from_space == "tangent" and self.to_space == "tangent" and self.from_tangents is None:
            raise OptionsError(
                "--method names the tangents the output is made for, but without --from-tangents (the ones the input "
                "was made for) or --from/--to object there is no change of basis"
            )

    @property
    def input_green(self) -> str | None:
        """The input's green convention as asked (``auto`` still to be decided); None for object space."""
        if self.from_space == "object":
            return None
        if self.from_green is not None:
            return self.from_green
        return "auto" if self.green is not None else "opengl"

    @property
    def changes_space(self) -> bool:
        """True when texels change basis (and a mesh is needed for it)."""
        return self.from_space != self.to_space or self.from_tangents is not None

    def as_dict(self) -> dict:
        return {
            "green": self.green,
            "from_green": self.from_green,
            "renormalize": self.renormalize,
            "linearize": self.linearize,
            "delinearize": self.delinearize,
            "channels": self.channels,
            "depth": self.depth,
            "mesh": self.mesh,
            "from": self.from_space,
            "to": self.to_space,
            "from_tangents": self.from_tangents,
            "method": self.method,
            "unwrap": self.unwrap,
            "dilate": self.dilate,
            "dilate_neighbours": self.dilate_neighbours,
        }
