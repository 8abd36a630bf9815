"""What ``tangentbake explain CODE`` prints: each finding code's meaning, the evidence it rests
on and the fix.

The meaning and default severity are the ones in findings.CODES (the single source the report
uses); this module adds, per code, the evidence (what in the file made the check fire, with
the threshold names ``-t NAME=VALUE`` and the configuration's ``thresholds`` take) and the fix.
A test checks that every code has both, so a new code cannot ship without them.

Where the tool itself repairs a finding, :data:`FIX_COMMANDS` holds the command that does it, as
a template; the explanation's fix text and the finding's message (:func:`fix_hint`, filled with
the map's name and the finding's numbers) are both made from it, so the two cannot drift.
``validate --fix`` applies the fixes of :data:`AUTOFIX` (tangentbake/validate/fix.py).
"""

from __future__ import annotations

import shlex

from .findings import CODES

# code -> the convert options that repair it (the map, -o and its output filled in by fix_command).
# Placeholders: {found} / {declared} the green conventions, {padding} texels of dilation, {mesh}.
FIX_OPTIONS: dict[str, str] = {
    "NORMALMAP_GREEN_FLIPPED": "--from-green {found} --green {declared}",
    "NORMALMAP_GAMMA_ENCODED": "--linearize",
    "NORMALMAP_GAMMA_DECODED": "--delinearize",
    "NORMALMAP_NOT_UNIT": "--renormalize",
    "NORMALMAP_HAS_ALPHA": "--channels rgb",
    "NORMALMAP_TWO_CHANNEL": "--channels rgb",
    "NORMALMAP_SIGNED_FLOAT": "--depth 16",
    "NORMALMAP_EFFECTIVELY_8BIT": "--depth 8",
    "NORMALMAP_OBJECT_SPACE": "--mesh {mesh} --from object",
    "NORMALMAP_PADDING_SHORT": "--mesh {mesh} --dilate {padding}",
}
# Codes ``validate --fix`` repairs by itself: the damage is in the pixels alone, and undoing it
# needs nothing the finding does not say.
AUTOFIX = ("NORMALMAP_GREEN_FLIPPED", "NORMALMAP_GAMMA_ENCODED", "NORMALMAP_GAMMA_DECODED")
_PLACEHOLDERS = {"found": "directx", "declared": "opengl", "padding": "16", "mesh": "MESH"}


def fix_command(
    code: str, map: str = "MAP", output: str | None = None, *, image: int | str | None = None, **values
) -> str | None:
    """The command that repairs ``code`` on ``map`` (None where the tool has no fix).

    ``image``: the map is ``images[image]`` of the glTF/GLB ``map``: convert rewrites it inside
    the asset (``--image N``), and the asset is its own mesh (no ``--mesh``). ``values`` fill the
    template's placeholders (others keep a generic value).
    """
    options = FIX_OPTIONS.get(code)
    if options is None:
        return None
    fill = {**_PLACEHOLDERS, **{k: str(v) for k, v in values.items() if v is not None}}
    if image is not None:
        options = options.replace("--mesh {mesh} ", "")
    text = options.format(**fill)
    target = shlex.quote(map) if map not in ("MAP", "ASSET") else map
    if image is not None:
        target += f" --image {image}"
    if output is None:
        suffix = "." + map.rsplit(".", 1)[-1].lower() if "." in map else ""
        keep = suffix in (".png", ".exr", ".tif", ".tiff") and code != "NORMALMAP_SIGNED_FLOAT"
        output = "FIXED.glb" if image is not None else "FIXED" + (suffix if keep else ".png")
    return f"tangentbake convert {target} {text} -o {output}"


def fix_hint(code: str, where: dict | None = None, lead: str = "fix", **values) -> str:
    """The end of a finding's message: ``; LEAD: <command>`` for the map ``where`` names (a file
    path, or a glTF image by its JSON pointer, ``ASSET --image N``); empty without a fix."""
    where = where or {}
    pointer = str(where.get("pointer", ""))
    if pointer.startswith("/images/") and pointer[8:].isdigit():
        # an image in a binary chunk is a GLB's; a file or data URI image, a .gltf's (most often)
        output = "FIXED.glb" if str(where.get("image", "")).endswith("(embedded)") else "FIXED.gltf"
        command = fix_command(code, "ASSET", output, image=int(pointer[8:]), **values)
    else:
        command = fix_command(code, str(where.get("image", "MAP")), **values)
    return f"; {lead}: {command}" if command else ""


def _fix(code: str, in_asset: bool = False) -> str:
    """The fix command with placeholders, for the explanation texts (in a glTF: ``ASSET --image N``)."""
    return (fix_command(code, "ASSET", image="N") if in_asset else fix_command(code)) or ""


# code -> (evidence, fix)
EXPLANATIONS: dict[str, tuple[str, str]] = {
    "NORMALMAP_NOT_UNIT": (
        "Fewer than unit_min_fraction (0.99) of the texels (the island texels when a mesh is known) decode "
        "to a vector whose length is 1 within the bit depth's quantization (unit_levels steps).",
        f"Renormalize the map ({_fix('NORMALMAP_NOT_UNIT')}); re-export it from the baker without colour "
        "processing. Renderers normalize, so a map with saturated blue may be acceptable: lower the threshold.",
    ),
    "NORMALMAP_GAMMA_DECODED": (
        "On the sampled texels where the decodings disagree, undoing an sRGB-to-linear decode makes at "
        "least gamma_min_fit of them unit length and beats the standard 2c - 1 decoding by gamma_min_gain; "
        "flat texels sit near (54, 54, 255) instead of (128, 128, 255).",
        f"Mark the texture as linear (non-colour) data in the tool that wrote it and re-export, or repair "
        f"it: {_fix('NORMALMAP_GAMMA_DECODED')}.",
    ),
    "NORMALMAP_GAMMA_ENCODED": (
        "Undoing a linear-to-sRGB encode makes at least gamma_min_fit of the disagreeing texels unit length "
        "and beats the standard decoding by gamma_min_gain; flat texels sit near (187, 187, 255).",
        f"Save the map without gamma correction (linear), or repair it: {_fix('NORMALMAP_GAMMA_ENCODED')}.",
    ),
    "NORMALMAP_Z_ZERO_ENCODING": (
        "Reading blue as z = b (instead of z = 2b - 1) makes far more texels unit length: blue was written "
        "with a 0..1 range for z.",
        "Re-export from the baker with the standard encoding (2c - 1 on all three channels, z = 2b - 1).",
    ),
    "NORMALMAP_XY_ONLY": (
        "Blue is one constant at or below mid-grey on every texel: the file carries only X and Y.",
        "glTF needs Z in blue: export the map with all three channels from the baker.",
    ),
    "NORMALMAP_NEGATIVE_Z": (
        "More than negative_z_max_fraction (0.1 %) of the texels have z <= 0, pointing along or into the surface.",
        "Usually bevels baked to the horizon; check the baker's ray distance and cage. Raise the threshold if "
        "the relief is meant to be that steep.",
    ),
    "NORMALMAP_OBJECT_SPACE": (
        "Among the texels near unit length, the mean normal leans more than object_space_mean_tilt from +Z "
        "with z below object_space_mean_z, or more than object_space_z_fraction point clearly into the "
        "surface (z < -object_space_depth) where a tangent-space map's never do.",
        f"Bake a tangent-space map, or convert this one through its mesh: {_fix('NORMALMAP_OBJECT_SPACE')}.",
    ),
    "NORMALMAP_INTO_SURFACE": (
        "More than object_space_z_fraction of the texels point clearly into the surface (z < -0.25) while the "
        "mean normal is along +Z: a tangent-space map with bevels saturated past the horizon.",
        "Re-bake with a cage or a shorter ray distance so bevels stay above the horizon.",
    ),
    "NORMALMAP_GREEN_FLIPPED": (
        "The curl score s over mips 0-3, the tile vote and the integration all point to the other green "
        "convention than the declared one (--green, opengl for glTF), each clearly (green_* thresholds).",
        f"Flip green: {_fix('NORMALMAP_GREEN_FLIPPED')}; in a glTF/GLB: {_fix('NORMALMAP_GREEN_FLIPPED', True)}, or "
        "tangentbake validate ASSET --fix -o FIXED.glb (or validate with --green directx if the engine wants DirectX maps).",
    ),
    "NORMALMAP_GREEN_INCONCLUSIVE": (
        "The pieces of evidence for the green convention disagree or are weak (mips on both sides, too few "
        "agreeing tiles, no clear preference of the integration, a median score under green_min_score).",
        "Nothing to fix: the pixels do not tell. Check the map by eye in a viewer (tangentbake preview) if "
        "its green convention is in doubt.",
    ),
    "NORMALMAP_GREEN_CONVENTION": (
        "The green convention the pixels show, with the scores, tiles and integration residuals behind it; "
        "it agrees with the declared one.",
        "Nothing to fix.",
    ),
    "NORMALMAP_FLAT": (
        "99 % of the texels tilt less than flat_max_degrees from +Z.",
        "A placeholder map: bake the real one, or drop the normalTexture.",
    ),
    "NORMALMAP_EFFECTIVELY_8BIT": (
        "Every value of the 16-bit file is a multiple of 257 (or 256): 8-bit data widened.",
        f"Bake or export at 16 bits from the source, or save it as 8-bit and save the space: {_fix('NORMALMAP_EFFECTIVELY_8BIT')}.",
    ),
    "NORMALMAP_HAS_ALPHA": (
        "The image has an alpha channel; glTF says a normal map SHOULD NOT and renderers ignore it.",
        f"Write RGB only: {_fix('NORMALMAP_HAS_ALPHA')}.",
    ),
    "NORMALMAP_TWO_CHANNEL": (
        "The image has two channels (X, Y); Z was reconstructed as sqrt(1 - x^2 - y^2) for the checks.",
        f"For glTF write three channels: {_fix('NORMALMAP_TWO_CHANNEL')}.",
    ),
    "NORMALMAP_SIGNED_FLOAT": (
        "A float image holds values below 0: signed vectors, decoded as n = c instead of 2c - 1.",
        f"Nothing to fix if the engine reads signed float maps; for glTF write an 8- or 16-bit PNG ({_fix('NORMALMAP_SIGNED_FLOAT')}).",
    ),
    "NORMALMAP_LOSSY": (
        "The file format or its compression is lossy (JPEG, BC1-BC3, Basis ETC1S) and breaks unit length.",
        "Ship PNG, BC5 or UASTC for normal maps.",
    ),
    "NORMALMAP_SRGB_TRANSFER": (
        "The KTX2 header declares the sRGB transfer function; renderers decode such a texture as colour.",
        "Re-encode the KTX2 with the linear transfer function (toktx --assign_oetf linear, or the encoder's equivalent).",
    ),
    "NORMALMAP_ICC_PROFILE": (
        "The file embeds an ICC colour profile; normal maps are linear data and glTF readers must ignore it.",
        "Save without a colour profile; make sure the tool did not colour-manage the pixels on the way.",
    ),
    "NORMALMAP_CLIPPED": (
        "More than clipped_max_fraction of the texels have R or G at 0 or full scale.",
        "The baker clipped steep slopes: re-bake with a cage or a larger ray distance, or at 16 bits.",
    ),
    "NORMALMAP_NOT_FINITE": (
        "A float map holds NaN or infinite values.",
        "Re-bake or repair the texels named in the region; renderers spread NaN through filtering.",
    ),
    "NORMALMAP_MIP_NOT_NORMALIZED": (
        "A stored mip level has fewer unit-length texels than unit_min_fraction (often: the chain only shrinks).",
        "Regenerate the mips with renormalization (texconv, toktx and most tools have an option for normal maps).",
    ),
    "NORMALMAP_MIP_INCONSISTENT": (
        "The median angle between a stored mip and the renormalized box filter of the level above exceeds mip_max_degrees.",
        "Regenerate the mip chain from mip 0.",
    ),
    "NORMALMAP_MIP_FLIPPED": (
        "A stored mip level's red or green correlates below -0.5 with the box filter of the level above.",
        "Regenerate the mips from mip 0 with the same convention (the tool that made them flipped a channel).",
    ),
    "NORMALMAP_UNSUPPORTED_FORMAT": (
        "The image cannot be decoded here (KTX2 without the ktx2 extra, or a payload that is not Basis "
        "Universal); only its header was checked.",
        "Install the extra (pip install 'tangentbake[ktx2]') or validate the source PNG.",
    ),
    "NORMALMAP_NPOT": (
        "Width or height is not a power of two.",
        "Resize to powers of two if a target platform needs a full mip chain.",
    ),
    "NORMALMAP_ISLANDS_MIXED_GREEN": (
        "UV islands with at least island_min_blocks usable blocks vote |s| > green_tile_min_score on both "
        "sides: some islands are OpenGL, others DirectX.",
        "Mirrored islands baked without the tangent sign, or parts baked in different conventions: re-bake the "
        "whole map in one convention with tangents (tangentbake bake-map).",
    ),
    "NORMALMAP_PADDING_SHORT": (
        "At some gutter distance up to the required padding (padding_px, 0 = max(2, size/128)), fewer than "
        "padding_min_fraction of an island's gutter texels are within padding_degrees of the island's edge.",
        f"Dilate the islands: {_fix('NORMALMAP_PADDING_SHORT')} (in a glTF the asset is its own mesh: "
        f"{_fix('NORMALMAP_PADDING_SHORT', True)}), or bake with more padding.",
    ),
    "NORMALMAP_UNUSED_TEXELS": (
        "UV islands cover less than used_min_fraction of the map.",
        "Pack the UVs tighter or shrink the map.",
    ),
    "NORMALMAP_ISLANDS_OVERLAP": (
        "More than 1 % of the island texels are covered by more than one island.",
        "Intended for mirrored or stacked parts; otherwise re-pack the UVs.",
    ),
    "UV_TEXEL_DENSITY_SPREAD": (
        "The densest island has more than density_max_spread times the texels per world area of the sparsest.",
        "Rescale islands to an even texel density when detail should be uniform.",
    ),
    "UV_STRETCH": (
        "More than stretch_max_fraction of the surface area has UV Jacobians whose singular values differ by "
        "more than stretch_ratio.",
        "Relax or re-unwrap the stretched islands (tangentbake bake --unwrap always re-unwraps with xatlas).",
    ),
    "UV_TILED": (
        "The primitive's UVs span more than one tile (beyond 1.001), so the map repeats.",
        "Nothing to fix for tiling materials; island checks need UVs within one tile.",
    ),
    "UV_DEGENERATE_TRIANGLES": (
        "Triangles with zero UV area (the tangent stage's scale-free test).",
        "Give those triangles UV area (re-unwrap), or accept that they take their neighbours' frames.",
    ),
    "MESH_NO_UVS": (
        "A normal map was given (--normal-map) but the primitive has no UVs to sample it with.",
        "Unwrap the mesh (tangentbake bake unwraps primitives without UVs) and bake the map on those UVs.",
    ),
    "GLTF_RESOURCE_MISSING": (
        "A buffer or image the glTF names by a relative URI is not there (the Khronos validator's IO_ERROR).",
        "Ship the file beside the .gltf at that URI, or pack the asset as a GLB.",
    ),
    "TANGENT_NOT_FINITE": (
        "TANGENT holds NaN or infinite values.",
        "Re-bake the tangents: tangentbake bake ASSET -o FIXED.glb --replace-tangents.",
    ),
    "TANGENT_NOT_UNIT": (
        "TANGENT xyz is off unit length by more than vector_unit_error (0.00674, the Khronos validator's limit); "
        "zero tangents included.",
        "Re-bake the tangents: tangentbake bake ASSET -o FIXED.glb --replace-tangents.",
    ),
    "TANGENT_UNIT_IMPRECISE": (
        "TANGENT xyz is off unit length by more than vector_unit_tolerance (1e-4; quantized data: its grid's "
        "error) but within the validator's limit.",
        "Normalize the tangents after any processing that touched them, or re-bake them (tangentbake bake ASSET -o FIXED.glb --replace-tangents).",
    ),
    "TANGENT_INVALID_SIGN": (
        "TANGENT w is not exactly +1 or -1.",
        "Re-bake the tangents (tangentbake bake ASSET -o FIXED.glb --replace-tangents); w is the bitangent sign and must be +-1.",
    ),
    "TANGENT_NOT_ORTHOGONAL": (
        "|T . N| exceeds orthogonal_tolerance on some vertices (quantized data: the grid's error).",
        "Re-bake the tangents after the normals changed: tangentbake bake ASSET -o FIXED.glb --replace-tangents.",
    ),
    "TANGENT_SIGN_VARIES_IN_TRIANGLE": (
        "The three corners of a triangle carry different w; the tangent space is undefined there.",
        "Split the vertices on the UV mirror seam (tangentbake bake ASSET -o FIXED.glb --replace-tangents does).",
    ),
    "TANGENT_SIGN_MISMATCH": (
        "Fewer than sign_min_agreement of the non-degenerate triangles follow the w rule the data follows best "
        "(glTF's exact rule or MikkTSpace's sign of the UV determinant).",
        "Re-bake the tangents (tangentbake bake ASSET -o FIXED.glb --replace-tangents): w disagrees with the UVs' handedness, so mirrored parts light inside out.",
    ),
    "TANGENT_SIGN_RULE": (
        "Some triangles wind clockwise about their normals, where the two w rules differ; the finding names "
        "the rule the data follows and how many triangles the other fits.",
        "Nothing to fix; bake the normal map with the same rule (MikkTSpace bakers: --method mikktspace).",
    ),
    "TANGENT_METHOD_DISAGREES": (
        "More than agreement_max_fraction of the vertices differ by more than agreement_degrees from tangents "
        "freshly computed by every --method compared.",
        "Bake the map and the mesh tangents with the same method (tangentbake bake ASSET -o FIXED.glb --method M --replace-tangents).",
    ),
    "TANGENT_METHOD_AGREES": (
        "How closely the supplied tangents match freshly computed ones (fractions over 1 and 10 degrees, median).",
        "Nothing to fix.",
    ),
    "TANGENT_MISSING": (
        "A material has a normalTexture but the primitive has no TANGENT: renderers generate MikkTSpace "
        "tangents, which may not match the baker's.",
        "Write the tangents the map was baked with: tangentbake bake ASSET -o FIXED.glb.",
    ),
    "TANGENT_UNUSED": (
        "TANGENT is present but the material uses no normal, anisotropy or clearcoat-normal texture.",
        "Nothing to fix; drop the attribute to save space.",
    ),
    "TANGENT_WITHOUT_NORMAL": (
        "TANGENT without NORMAL; glTF says to ignore the tangents and use flat normals.",
        "Write normals too (tangentbake bake computes missing normals).",
    ),
    "TANGENT_SPACE_MISSING": (
        "A material needs a tangent space (anisotropy, a clearcoat normal map) but there is no TANGENT and no "
        "normalTexture to generate one from.",
        "Bake tangents: tangentbake bake ASSET -o FIXED.glb.",
    ),
    "TEXCOORD_MISSING": (
        "normalTexture.texCoord names a TEXCOORD_n set the primitive does not have.",
        "Point texCoord at an existing UV set, or add the set.",
    ),
    "TEXCOORD_SET_CONFLICT": (
        "Textures that need the tangent frame sample different texCoord sets; one TANGENT can follow one only.",
        "Lay those textures out on one UV set.",
    ),
    "NORMAL_NOT_FINITE": ("NORMAL holds NaN or infinite values.", "Recompute the normals (tangentbake bake repairs them)."),
    "NORMAL_NOT_UNIT": (
        "NORMAL is off unit length by more than vector_unit_error (0.00674, the Khronos validator's limit).",
        "Normalize the normals (tangentbake bake repairs them).",
    ),
    "NORMAL_UNIT_IMPRECISE": (
        "NORMAL is off unit length by more than vector_unit_tolerance (1e-4).",
        "Normalize the normals after processing.",
    ),
}


def explain(code: str) -> str:
    """The text ``tangentbake explain CODE`` prints; KeyError for an unknown code."""
    code = code.strip().upper()
    severity, meaning = CODES[code]
    evidence, fix = EXPLANATIONS[code]
    return "\n".join(
        [
            f"{code} ({severity} by default)",
            "",
            f"Meaning:  {meaning}",
            f"Evidence: {evidence}",
            f"Fix:      {fix}",
            "",
            f"Ignore it with --ignore {code}, or change its severity with --severity {code}=LEVEL.",
        ]
    )
