"""Options of every stage, as frozen dataclasses with documented defaults.

The CLI reads its ``default=`` values from these classes, so the library and the command line
cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from ..errors import OptionsError

METHODS = ("exact", "seed", "mikktspace")
WEIGHTS = ("angle", "area", "uniform")
UNWRAP_MODES = ("auto", "always", "never")
COMPRESS_MODES = ("keep", "none", "draco", "meshopt")


@dataclass(frozen=True)
class TangentOptions:
    """How tangent frames are computed.

    method: ``mikktspace`` (the default: reproduces MikkTSpace, which glTF's specification tells
        clients to use when tangents are absent and which Substance, Marmoset, xNormal and
        Blender bake with), ``exact`` (edge/UV-determinant: faster, and the analytic tangent on
        smooth UVs; docs/accuracy.md) or ``seed`` (the original tutorial's variant that
        normalizes edges before the determinant; kept for comparison).
    weight: per-vertex accumulation weight of each incident triangle: ``angle`` (corner angle),
        ``area`` or ``uniform``. ``mikktspace`` always uses its own projected corner angles.
    """

    method: str = "mikktspace"
    weight: str = "angle"

    def __post_init__(self):
        if self.method not in METHODS:
            raise OptionsError(f"unknown tangent method {self.method!r}; choose one of {', '.join(METHODS)}")
        if self.weight not in WEIGHTS:
            raise OptionsError(f"unknown weight {self.weight!r}; choose one of {', '.join(WEIGHTS)}")


@dataclass(frozen=True)
class IngestOptions:
    """How meshes are read and prepared before tangents.

    crease: when normals are computed, faces meeting at more than this many degrees keep
        separate normals (hard edges stay hard); 180 smooths everything. None (the default)
        means 60 for most formats and 0 (flat) for glTF, whose specification says a primitive
        without normals is shaded flat, so the baked asset looks the same in every viewer.
    unwrap: ``auto`` unwraps primitives without UVs with xatlas, ``always`` re-unwraps every
        primitive, ``never`` makes a primitive without UVs an input error.
    """

    crease: float | None = None
    unwrap: str = "auto"

    def __post_init__(self):
        if self.crease is not None and not (0.0 <= float(self.crease) <= 180.0):
            raise OptionsError(f"--crease must be between 0 and 180 degrees, got {self.crease}")
        if self.unwrap not in UNWRAP_MODES:
            raise OptionsError(f"unknown unwrap mode {self.unwrap!r}; choose one of {', '.join(UNWRAP_MODES)}")

    def crease_for(self, is_gltf: bool) -> float:
        """The crease angle in effect for a primitive (see ``crease``)."""
        if self.crease is not None:
            return float(self.crease)
        return 0.0 if is_gltf else 60.0


@dataclass(frozen=True)
class BakeOptions:
    """Everything ``bake`` needs: ingest, tangents and write.

    overwrite: replace TANGENT data already present in a glTF (otherwise it is kept).
    compress: geometry compression of the output: ``keep`` (the input's: Draco or meshopt glTF
        stays so, everything else is written plain), ``none`` (plain float and integer
        accessors), ``draco`` (KHR_draco_mesh_compression) or ``meshopt``
        (EXT_meshopt_compression); docs/bake.md#compression.
    morph_tangents: morph targets that move positions or normals get TANGENT deltas (the
        tangents of the morphed shape, baked the same way, minus the base tangents).
    strict: refuse (an input error, nothing written) an output that would carry a glTF
        validator error the input already had and the writer cannot repair; without it the
        output is written and the summary names each one (docs/bake.md#damaged-inputs).
    allow_missing: images the input names that are missing are dropped from the output and
        named in the summary, instead of being one input error naming them all.
    """

    ingest: IngestOptions = IngestOptions()
    tangents: TangentOptions = TangentOptions()
    overwrite: bool = False
    compress: str = "keep"
    morph_tangents: bool = True
    strict: bool = False
    allow_missing: bool = False

    def __post_init__(self):
        if self.compress not in COMPRESS_MODES:
            raise OptionsError(f"unknown compression {self.compress!r}; choose one of {', '.join(COMPRESS_MODES)}")


def default(cls, name: str):
    """The documented default of field ``name`` of options class ``cls`` (used by the CLI)."""
    for f in fields(cls):
        if f.name == name:
            return f.default
    raise KeyError(name)


def build_bake_options(
    method, weight, crease, unwrap, overwrite, compress=None, morph_tangents=None, strict=None, allow_missing=None
) -> BakeOptions:
    """The BakeOptions the decorated parameters describe (raises OptionsError when out of range);
    ``compress``, ``morph_tangents``, ``strict`` and ``allow_missing`` left None take their
    defaults (the last two are bake's own options; batch's configuration file sets ``strict``)."""
    if compress is None:
        compress = default(BakeOptions, "compress")
    if morph_tangents is None:
        morph_tangents = default(BakeOptions, "morph_tangents")
    return BakeOptions(
        ingest=IngestOptions(crease=crease, unwrap=unwrap),
        tangents=TangentOptions(method=method, weight=weight),
        overwrite=overwrite,
        compress=compress,
        morph_tangents=bool(morph_tangents),
        strict=bool(default(BakeOptions, "strict") if strict is None else strict),
        allow_missing=bool(default(BakeOptions, "allow_missing") if allow_missing is None else allow_missing),
    )
