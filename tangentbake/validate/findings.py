"""Finding codes, severities, the report and its JSON form.

A finding is one line a build engineer can act on: a stable code, a severity, a message with the
numbers, and where the problem is (a glTF JSON pointer, a primitive, an image region, islands).
Codes never change meaning; new checks get new codes. docs/validate.md documents every code
with its meaning and threshold, and a test keeps the two in step.

Severity decides the exit code: any error fails the run (1), warnings fail only with
``--strict``, infos never. An input that cannot be read is not a finding: it is recorded on its
file entry under ``input_errors`` and makes the run exit 2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .. import __version__

SCHEMA = "tangentbake.validate/1"
ERROR, WARNING, INFO = "error", "warning", "info"
SEVERITIES = (ERROR, WARNING, INFO)

# code -> (severity, one-line meaning). Messages add the numbers and the threshold.
CODES: dict[str, tuple[str, str]] = {
    # --- normal-map image ---
    "NORMALMAP_NOT_UNIT": (WARNING, "too few texels decode to unit length within the bit depth's quantization"),
    "NORMALMAP_GAMMA_DECODED": (
        ERROR,
        "the map went through an sRGB-to-linear decode (treated as colour): flat texels near (54, 54, 255)",
    ),
    "NORMALMAP_GAMMA_ENCODED": (
        ERROR,
        "the map went through a linear-to-sRGB encode (saved gamma-corrected): flat texels near (187, 187, 255)",
    ),
    "NORMALMAP_Z_ZERO_ENCODING": (ERROR, "blue stores z = b instead of glTF's z = 2b - 1"),
    "NORMALMAP_XY_ONLY": (ERROR, "blue is constant at or below mid-grey: the map holds only X and Y, which glTF cannot read"),
    "NORMALMAP_NEGATIVE_Z": (WARNING, "texels point into the surface (z <= 0)"),
    "NORMALMAP_OBJECT_SPACE": (ERROR, "an object- or world-space map where a tangent-space map is required"),
    "NORMALMAP_INTO_SURFACE": (
        WARNING,
        "texels point clearly into the surface (z < -0.25) in a map whose mean normal says tangent space (saturated bevels)",
    ),
    "NORMALMAP_GREEN_FLIPPED": (ERROR, "the green channel follows the other convention than the one declared (OpenGL for glTF)"),
    "NORMALMAP_GREEN_INCONCLUSIVE": (
        INFO,
        "the green convention cannot be decided from the pixels (weak, one-directional or separable relief)",
    ),
    "NORMALMAP_GREEN_CONVENTION": (INFO, "the green convention found, with its evidence; it agrees with the declared one"),
    "NORMALMAP_FLAT": (
        INFO,
        "the map is flat (every texel within a degree of +Z): a placeholder, and no evidence for the green check",
    ),
    "NORMALMAP_EFFECTIVELY_8BIT": (WARNING, "a 16-bit file holds only 8-bit data (every value a multiple of 257 or 256)"),
    "NORMALMAP_HAS_ALPHA": (WARNING, "the map has an alpha channel (glTF: SHOULD NOT; ignored by renderers)"),
    "NORMALMAP_TWO_CHANNEL": (
        INFO,
        "a two-channel (X, Y) map; Z was reconstructed as sqrt(1 - x^2 - y^2) (error when a glTF uses it: glTF needs RGB)",
    ),
    "NORMALMAP_SIGNED_FLOAT": (INFO, "a float map holding signed vectors (values below 0), decoded as n = c instead of 2c - 1"),
    "NORMALMAP_LOSSY": (WARNING, "a lossy file format or block compression that breaks unit length (JPEG, BC1-BC3, Basis ETC1S)"),
    "NORMALMAP_SRGB_TRANSFER": (
        ERROR,
        "a KTX2 map declares the sRGB transfer function: renderers decode it as colour when sampling it",
    ),
    "NORMALMAP_ICC_PROFILE": (
        WARNING,
        "the file embeds an ICC profile; normal maps are linear data and glTF readers must ignore it",
    ),
    "NORMALMAP_CLIPPED": (WARNING, "texels with R or G clipped at 0 or full scale"),
    "NORMALMAP_NOT_FINITE": (ERROR, "NaN or infinite values in a float map"),
    "NORMALMAP_MIP_NOT_NORMALIZED": (WARNING, "a stored mip level is not renormalized (too few unit-length texels)"),
    "NORMALMAP_MIP_INCONSISTENT": (WARNING, "a stored mip level is not the renormalized box filter of the level above"),
    "NORMALMAP_MIP_FLIPPED": (ERROR, "a stored mip level has red or green flipped relative to the level above"),
    "NORMALMAP_UNSUPPORTED_FORMAT": (WARNING, "the image format cannot be read here (KTX2/Basis), so the map was not checked"),
    "NORMALMAP_NPOT": (INFO, "width or height is not a power of two (no full mip chain on some platforms)"),
    # --- normal-map image with its mesh ---
    "NORMALMAP_ISLANDS_MIXED_GREEN": (
        ERROR,
        "UV islands vote for different green conventions: mixed handedness, or a bake that ignored the tangent sign",
    ),
    "NORMALMAP_PADDING_SHORT": (WARNING, "islands have less edge padding than the map size needs (Polycount table)"),
    "NORMALMAP_UNUSED_TEXELS": (INFO, "most of the map lies outside every UV island"),
    "NORMALMAP_ISLANDS_OVERLAP": (INFO, "UV islands overlap (intended for mirrored or stacked parts, a bug otherwise)"),
    "UV_TEXEL_DENSITY_SPREAD": (INFO, "texel density differs widely between islands"),
    "UV_STRETCH": (
        WARNING,
        "a large part of the surface has strongly anisotropic UVs (distorts the normal map, weakens the green check)",
    ),
    "UV_TILED": (INFO, "UVs repeat the map (span more than one tile), so island checks were skipped"),
    "UV_DEGENERATE_TRIANGLES": (INFO, "triangles with zero UV area (no tangent direction; they take their neighbours' frames)"),
    "MESH_NO_UVS": (ERROR, "a normal map is to be used but the mesh has no UVs"),
    # --- the glTF's files ---
    "GLTF_RESOURCE_MISSING": (
        ERROR,
        "a buffer or image the glTF names by URI is not there (the Khronos validator's IO_ERROR); a missing buffer leaves nothing else checkable",
    ),
    # --- tangent and normal data ---
    "TANGENT_NOT_FINITE": (ERROR, "NaN or infinite TANGENT values"),
    "TANGENT_NOT_UNIT": (
        ERROR,
        "TANGENT xyz not unit length beyond the Khronos validator's limit (0.00674); zero tangents included",
    ),
    "TANGENT_UNIT_IMPRECISE": (
        WARNING,
        "TANGENT xyz off unit length by more than float precision allows (1e-4) but within the validator's limit",
    ),
    "TANGENT_INVALID_SIGN": (ERROR, "TANGENT w is not exactly +1 or -1"),
    "TANGENT_NOT_ORTHOGONAL": (WARNING, "TANGENT xyz is not perpendicular to NORMAL"),
    "TANGENT_SIGN_VARIES_IN_TRIANGLE": (
        ERROR,
        "the corners of a triangle have different w (the tangent space is undefined there)",
    ),
    "TANGENT_SIGN_MISMATCH": (
        ERROR,
        "w disagrees with the UV handedness under both w rules: the glTF rule w = -sign(dot(cross(N, dP/du), dP/dv)) and MikkTSpace's sign of the UV determinant",
    ),
    "TANGENT_SIGN_RULE": (
        INFO,
        "which w rule the data follows (glTF's exact rule or MikkTSpace's) where the two differ: on triangles wound clockwise about their normals",
    ),
    "TANGENT_METHOD_DISAGREES": (WARNING, "supplied tangents differ from freshly computed ones on many vertices"),
    "TANGENT_METHOD_AGREES": (INFO, "how closely supplied tangents match freshly computed ones"),
    "TANGENT_MISSING": (
        WARNING,
        "a material with a normalTexture but no TANGENT: renderers generate tangents, which may not match the bake",
    ),
    "TANGENT_UNUSED": (INFO, "TANGENT present but no material texture uses it"),
    "TANGENT_WITHOUT_NORMAL": (WARNING, "TANGENT without NORMAL: glTF says to ignore the tangents and use flat normals"),
    "TANGENT_SPACE_MISSING": (
        ERROR,
        "a material needs a tangent space (anisotropy, clearcoat normal) but there is no TANGENT and no normalTexture to generate it from",
    ),
    "TEXCOORD_MISSING": (ERROR, "normalTexture.texCoord names a TEXCOORD set the primitive does not have"),
    "TEXCOORD_SET_CONFLICT": (
        WARNING,
        "textures that need the tangent frame use different texCoord sets (one TANGENT per primitive)",
    ),
    "NORMAL_NOT_FINITE": (ERROR, "NaN or infinite NORMAL values"),
    "NORMAL_NOT_UNIT": (ERROR, "NORMAL not unit length beyond the Khronos validator's limit (0.00674)"),
    "NORMAL_UNIT_IMPRECISE": (WARNING, "NORMAL off unit length by more than float precision allows (1e-4)"),
}

LOCATION_KEYS = ("pointer", "primitive", "image", "mip", "region", "islands", "triangles", "vertices")


@dataclass(frozen=True)
class Finding:
    """One reported problem or fact.

    location: any of ``pointer`` (JSON pointer into the glTF), ``primitive`` (name), ``image``
        (path or glTF image label), ``mip`` (level), ``region`` ([x0, y0, x1, y1] texels, end
        exclusive), ``islands`` (island ids), ``triangles`` / ``vertices`` (up to 10 example indices).
    """

    code: str
    severity: str
    message: str
    location: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"code": self.code, "severity": self.severity, "message": self.message, "location": dict(self.location)}


def finding(code: str, message: str, severity: str | None = None, **location) -> Finding:
    """A finding with the code's default severity (or an explicit one) and a clean location."""
    if code not in CODES:
        raise KeyError(f"unknown finding code {code}")
    severity = severity or CODES[code][0]
    if severity not in SEVERITIES:
        raise ValueError(f"unknown severity {severity}")
    unknown = set(location) - set(LOCATION_KEYS)
    if unknown:
        raise KeyError(f"unknown location keys {sorted(unknown)}")
    clean = {k: _plain(v) for k, v in location.items() if v is not None}
    return Finding(code, severity, message, clean)


def _plain(value):
    """numpy scalars and arrays to plain JSON types."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


@dataclass
class FileReport:
    """Everything found in one input file."""

    path: str
    kind: str = "unknown"  # image | gltf | mesh
    findings: list[Finding] = field(default_factory=list)
    images: list[dict] = field(default_factory=list)
    primitives: list[dict] = field(default_factory=list)
    input_errors: list[str] = field(default_factory=list)
    seconds: float = 0.0
    # findings a per-file cap (max_findings) left out of ``findings``, by severity: still counted
    omitted: dict = field(default_factory=dict)

    def counts(self) -> dict:
        counts = {s: 0 for s in SEVERITIES}
        for f in self.findings:
            counts[f.severity] += 1
        for severity, n in self.omitted.items():
            counts[severity] += n
        return counts

    @property
    def status(self) -> str:
        return "unreadable" if self.input_errors else "checked"

    def as_dict(self) -> dict:
        out = {
            "path": self.path,
            "kind": self.kind,
            "status": self.status,
            "input_errors": list(self.input_errors),
            "counts": self.counts(),
            "findings": [f.as_dict() for f in self.findings],
            "images": self.images,
            "primitives": self.primitives,
            "seconds": round(self.seconds, 4),
        }
        if any(self.omitted.values()):
            out["omitted"] = {s: self.omitted.get(s, 0) for s in SEVERITIES}
        return out


@dataclass
class Report:
    """The run: one FileReport per input, in input order."""

    files: list[FileReport]
    options: dict = field(default_factory=dict)
    strict: bool = False

    def counts(self) -> dict:
        counts = {s: 0 for s in SEVERITIES}
        for file in self.files:
            for severity, n in file.counts().items():
                counts[severity] += n
        return counts

    @property
    def exit_code(self) -> int:
        if any(f.input_errors for f in self.files):
            return 2
        counts = self.counts()
        if counts[ERROR] or (self.strict and counts[WARNING]):
            return 1
        return 0

    def as_dict(self) -> dict:
        counts = self.counts()
        return {
            "schema": SCHEMA,
            "tool": {"name": "tangentbake", "version": __version__},
            "options": self.options,
            "summary": {
                "files": len(self.files),
                "unreadable": sum(1 for f in self.files if f.input_errors),
                "errors": counts[ERROR],
                "warnings": counts[WARNING],
                "infos": counts[INFO],
                "exit_code": self.exit_code,
            },
            "files": [f.as_dict() for f in self.files],
        }

    def text(self, show_info: bool = True) -> str:
        """The human-readable report, grouped by file."""
        lines = []
        for file in self.files:
            counts = file.counts()
            lines.append(f"{file.path}")
            for problem in file.input_errors:
                lines.append(f"  unreadable  {problem}")
            for f in _ordered(file.findings):
                if f.severity == INFO and not show_info:
                    continue
                where = _where(f.location)
                lines.append(f"  {f.severity:<7} {f.code}: {f.message}{where}")
            if any(file.omitted.values()):
                lines.append(f"  ... {sum(file.omitted.values())} more finding(s) not shown (max_findings)")
            lines.append(
                f"  -> {counts[ERROR]} error(s), {counts[WARNING]} warning(s), {counts[INFO]} info ({file.seconds:.2f} s)"
            )
        counts = self.counts()
        unreadable = sum(1 for f in self.files if f.input_errors)
        lines.append(
            f"{len(self.files)} file(s): {counts[ERROR]} error(s), {counts[WARNING]} warning(s), {counts[INFO]} info"
            + (f", {unreadable} unreadable" if unreadable else "")
            + f"; exit {self.exit_code}"
        )
        return "\n".join(lines)


def _ordered(findings: list[Finding]) -> list[Finding]:
    rank = {s: i for i, s in enumerate(SEVERITIES)}
    return sorted(findings, key=lambda f: rank[f.severity])


def _where(location: dict) -> str:
    parts = []
    if "pointer" in location:
        parts.append(location["pointer"])
    if "image" in location and "pointer" not in location:
        parts.append(str(location["image"]))
    if "mip" in location:
        parts.append(f"mip {location['mip']}")
    if "region" in location:
        x0, y0, x1, y1 = location["region"]
        parts.append(f"texels x {x0}..{x1 - 1}, y {y0}..{y1 - 1}")
    if "islands" in location:
        ids = location["islands"]
        parts.append("islands " + ", ".join(map(str, ids[:10])) + (" ..." if len(ids) > 10 else ""))
    return f"  [{'; '.join(parts)}]" if parts else ""


# The JSON schema of ``validate --json`` (draft 2020-12), shipped as tangentbake/schemas/
# validate-report.json; docs/validate.md describes it and the tests check real output against it.
def _schema() -> dict:
    import json
    from importlib import resources

    return json.loads(resources.files("tangentbake").joinpath("schemas", "validate-report.json").read_text("utf-8"))


def __getattr__(name: str):
    """JSON_SCHEMA, read on first use (importlib.resources and the file cost a validate run that
    never looks at it about 5 ms)."""
    if name == "JSON_SCHEMA":
        globals()["JSON_SCHEMA"] = schema = _schema()
        return schema
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
