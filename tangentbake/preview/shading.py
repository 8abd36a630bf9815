"""Per-fragment shading: texture sampling, the MikkTSpace pixel rule, Blinn-Phong, debug views.

Kernels first (pure functions of arrays), then :class:`Effect`, the D3DX-effect-like object the
render loop sets parameters on and the device calls per draw.

The pixel rule is the one MikkTSpace's author specifies for bakers and renderers to agree:
interpolate the *unnormalized* vertex N and T.xyz and the per-vertex w, then per pixel
B = w·cross(N, T) and n = normalize(t.x·T + t.y·B + t.z·N) with t = 2·texel − 1 (x, y scaled
by the glTF normalTexture.scale). Normalizing T or N per pixel first, or rebuilding B from
normalized vectors, gives a slightly different n and is exactly the mismatch --verify exists to
catch, so it is not done.
"""

from __future__ import annotations

import numpy as np

from .. import arrays, fpmath
from .device import HResult, pack_attributes
from .raster import Fragments

# glTF sampler wrap modes (KHR constants).
REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT = 10497, 33071, 33648
from .options import MODES  # noqa: E402,F401


def _wrap(index: np.ndarray, size: int, mode: int) -> np.ndarray:
    if mode == CLAMP_TO_EDGE:
        return np.clip(index, 0, size - 1)
    if mode == MIRRORED_REPEAT:
        m = np.mod(index, 2 * size)
        return np.where(m >= size, 2 * size - 1 - m, m)
    return np.mod(index, size)


def sample_bilinear(texture: np.ndarray, uv: np.ndarray, wrap_s: int = REPEAT, wrap_t: int = REPEAT) -> np.ndarray:
    """Bilinear lookup without mipmaps. texture : (h, w, c) float32 or float64, row 0 at the
    image top (glTF: v = 0 is the top row); uv : (k, 2). Texel centres sit at (i + ½)/w.
    Returns (k, c) float64: the weights are float64, so float32 texels are widened here."""
    height, width = texture.shape[:2]
    texels = texture.reshape(height * width, -1)
    x = uv[:, 0] * width - 0.5
    y = uv[:, 1] * height - 0.5
    fx0 = np.floor(x)
    fy0 = np.floor(y)
    fx = (x - fx0)[:, None]
    fy = (y - fy0)[:, None]
    ix0 = fx0.astype(np.int64)
    iy0 = fy0.astype(np.int64)
    xa, xb = _wrap(ix0, width, wrap_s), _wrap(ix0 + 1, width, wrap_s)
    ya, yb = _wrap(iy0, height, wrap_t) * width, _wrap(iy0 + 1, height, wrap_t) * width
    # One flat row gather per corner: indexing (h, w, c) with two index arrays measured about
    # 10% slower than computing the flat index once.
    top = texels[ya + xa] * (1.0 - fx)
    top += texels[ya + xb] * fx
    bottom = texels[yb + xa] * (1.0 - fx)
    bottom += texels[yb + xb] * fx
    top *= 1.0 - fy
    bottom *= fy
    top += bottom
    return top


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Column by column: np.cross measured about 1.5× slower on (k, 3) fragment arrays (it
    # moves axes and broadcasts generally); same products, same rounding.
    out = np.zeros((len(a), 3))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    length = np.sqrt(_dot(v, v))[:, None]
    return np.divide(v, length, out=np.zeros(v.shape), where=length > 0.0)


def perturbed_normal(
    normal: np.ndarray, tangent: np.ndarray, texel: np.ndarray, scale: float = 1.0, green_down: bool = False
) -> np.ndarray:
    """The MikkTSpace pixel rule. normal : (k, 3) interpolated N; tangent : (k, 4) interpolated
    T.xyz and w; texel : (k, 3) normal-map values in [0, 1]. Returns unit (k, 3)."""
    t = 2.0 * texel[:, :3] - 1.0
    t[:, :2] *= scale
    if green_down:  # DirectX-convention maps store −Y
        t[:, 1] = -t[:, 1]
    tangent_xyz = tangent[:, :3]
    bitangent = _cross(normal, tangent_xyz)
    bitangent *= tangent[:, 3:4]
    bitangent *= t[:, 1:2]
    bitangent += t[:, 0:1] * tangent_xyz
    bitangent += t[:, 2:3] * normal
    return _unit(bitangent)


def blinn_phong(
    base: np.ndarray,
    n: np.ndarray,
    position: np.ndarray,
    eye: np.ndarray,
    light: np.ndarray,
    ka: float,
    kd: float,
    ks: float,
    shininess: float,
    lit: np.ndarray | None = None,
) -> np.ndarray:
    """c = base·(ka + kd·max(n·L, 0)) + ks·(n·L > 0 ? max(n·H, 0)^shininess : 0), white light of
    intensity 1; ``lit`` (k,) bool drops the direct terms where the shadow map says so."""
    n_dot_l = n[:, 0] * light[0] + n[:, 1] * light[1] + n[:, 2] * light[2]
    view = _unit(eye - position)
    view += light
    half = _unit(view)
    # fpmath's power, not numpy's (whose kernel depends on the processor); x**0 is 1 for every x.
    highlight = fpmath.power(np.maximum(_dot(n, half), 0.0), shininess) if shininess != 0.0 else np.ones(len(n))
    specular = np.where(n_dot_l > 0.0, highlight, 0.0)
    diffuse = np.maximum(n_dot_l, 0.0)
    if lit is not None:
        diffuse = np.where(lit, diffuse, 0.0)
        specular = np.where(lit, specular, 0.0)
    return base * (ka + kd * diffuse)[:, None] + (ks * specular)[:, None]


def shadow_lit(position: np.ndarray, light_view_projection: np.ndarray, shadow_map: np.ndarray, bias: float) -> np.ndarray:
    """True where ``position`` (k, 3) is not behind the shadow map's nearest surface (point
    sampling, constant depth bias: enough for a preview, no filtering)."""
    size_y, size_x = shadow_map.shape
    # arrays.apply/dot, not ``@``: BLAS's kernels (and their fused multiply-adds) vary by processor.
    clip = arrays.apply(light_view_projection[:3, :3], position) + light_view_projection[:3, 3]
    w = arrays.dot(position, light_view_projection[3, :3]) + light_view_projection[3, 3]
    x = (clip[:, 0] / w + 1.0) * (0.5 * size_x)
    y = (1.0 - clip[:, 1] / w) * (0.5 * size_y)
    z = clip[:, 2] / w
    ix = np.clip(np.floor(x).astype(np.int64), 0, size_x - 1)
    iy = np.clip(np.floor(y).astype(np.int64), 0, size_y - 1)
    return z <= shadow_map[iy, ix] + bias


def interpolate_all(attributes: dict, faces: np.ndarray, fragments: Fragments) -> dict:
    """Every vertex attribute at every fragment: name -> (k, c) float64.

    With an interleaved vertex buffer (``attributes.packed``, see device.VertexData) the three
    corners of each fragment are one row gather each for all attributes together; that
    measured about 2× faster than one gather and einsum per attribute. A plain dict is packed
    here first.
    """
    packed, layout = getattr(attributes, "packed", None), getattr(attributes, "layout", None)
    if packed is None:
        layout, packed = pack_attributes(attributes)
    corners = faces[fragments.triangle]
    weights = fragments.weights
    out = packed[corners[:, 0]] * weights[:, 0:1]
    out += packed[corners[:, 1]] * weights[:, 1:2]
    out += packed[corners[:, 2]] * weights[:, 2:3]
    return {name: out[:, columns] for name, columns in layout.items()}


def shade_fragments(
    fragments: Fragments, attributes: dict, faces: np.ndarray, textures: dict, constants: dict, front: np.ndarray
) -> dict:
    """Colour (k, 3) linear and shading normal (k, 3) unit, per fragment.

    attributes: ``position``, ``normal`` (n, 3), optional ``tangent`` (n, 4) and ``uv`` (n, 2).
    textures: optional ``base`` (h, w, 3) linear, ``normal`` (h, w, 3) in [0, 1], ``shadow``.
    front : (m,) bool per face, True where the triangle faces the camera.
    """
    values = interpolate_all(attributes, faces, fragments)
    position = values["position"]
    normal = values["normal"]
    uv = values.get("uv")
    tangent = values.get("tangent")
    if constants.get("normal_function") is not None:
        # Analytic truth for the self-check: normals from the exact surface at (u, v).
        n = _unit(constants["normal_function"](uv, position))
    elif "normal" in textures and tangent is not None and uv is not None:
        texel = sample_bilinear(textures["normal"], uv, *constants["normal_wrap"])
        n = perturbed_normal(normal, tangent, texel, constants["normal_scale"], constants["green_down"])
    else:
        n = _unit(normal)
    if constants["double_sided"]:
        # glTF doubleSided: a back face is lit as the other side of the surface.
        back = ~front[fragments.triangle]
        n[back] = -n[back]

    mode = constants["technique"]
    if mode == "shaded":
        base = np.broadcast_to(np.asarray(constants["base_factor"], dtype=np.float64), (len(position), 3))
        base_uv = values.get(constants["base_uv"], uv)
        if "base" in textures and base_uv is not None:
            base = sample_bilinear(textures["base"], base_uv, *constants["base_wrap"])[:, :3] * base
        lit = None
        if "shadow" in textures:
            lit = shadow_lit(position, constants["light_view_projection"], textures["shadow"], constants["shadow_bias"])
        color = blinn_phong(
            base,
            n,
            position,
            constants["eye"],
            constants["light"],
            constants["ka"],
            constants["kd"],
            constants["ks"],
            constants["shininess"],
            lit,
        )
    elif mode == "normals":
        color = 0.5 + 0.5 * n
    elif mode in ("tangents", "bitangents"):
        if tangent is None:
            color = np.zeros_like(n)
        else:
            vector = tangent[:, :3] if mode == "tangents" else tangent[:, 3:4] * _cross(normal, tangent[:, :3])
            color = 0.5 + 0.5 * _unit(vector)
    elif mode == "uv":
        color = np.zeros_like(n)
        if uv is not None:
            color[:, :2] = uv - np.floor(uv)
    elif mode == "handedness":
        color = np.zeros_like(n)
        if tangent is not None:
            w = np.clip(tangent[:, 3], -1.0, 1.0)
            color[:, 0] = 0.5 * (1.0 - w)  # red: w = −1 (mirrored UVs)
            color[:, 1] = 0.5 * (1.0 + w)  # green: w = +1
    else:
        raise ValueError(f"unknown technique {mode!r}")
    return {"color": color, "normal": n}


class Effect:
    """The shader and its parameters, like an ID3DXEffect.

    The CPU copy of the parameters survives a device loss; the device-side constant table is a
    DEFAULT-pool resource, so ``on_lost_device()`` must release it before ``reset`` and
    ``on_reset_device()`` re-creates it (a fault point: the device can be lost again there).
    """

    def __init__(self, device, params: dict):
        self.device = device
        self.params = dict(params)
        self._textures: dict = {}
        self._table = None
        self.transform_version = 0
        self.set()

    def on_reset_device(self):
        if self._table is not None:
            return HResult.OK
        result, table = self.device.create_constant_table(self.params, "effect constants")
        if table is not None:
            self._table = table
        return result

    def on_lost_device(self) -> None:
        if self._table is not None:
            self._table.release()
            self._table = None

    def release(self) -> None:
        self.on_lost_device()

    def set(self, **values) -> None:
        """Set parameters (CPU copy, and the resident table when there is one: CommitChanges)."""
        if "view_projection" in values or "technique" in values:
            self.transform_version += 1
        self.params.update(values)
        self.params["transform_key"] = (self.transform_version, self.params.get("technique") == "depth")
        if self._table is not None and self._table.data is not None:
            self._table.data.update(self.params)

    def set_textures(self, **textures) -> None:
        """Bind textures by slot name; None unbinds."""
        for name, texture in textures.items():
            if texture is None:
                self._textures.pop(name, None)
            else:
                self._textures[name] = texture

    def textures(self) -> dict:
        return dict(self._textures)

    def constants(self) -> dict | None:
        if self._table is None or self._table.data is None:
            return None
        return self._table.data

    def shade(self, fragments, attributes, faces, textures, front) -> dict:
        return shade_fragments(fragments, attributes, faces, textures, self.constants(), front)
