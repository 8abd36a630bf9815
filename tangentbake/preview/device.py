"""An emulated Direct3D9-style device: exactly the resources and calls the preview scene uses.

Why emulate a device at all: build farms render previews on machines without a GPU, but the
renderer must still be written the way a real one is, so that a device loss in the middle of a
frame (a driver reset, a remote-desktop switch) can never leave a half-drawn or stale image on
disk. The device keeps the D3D9 rules that make that hard, so the render loop is tested against
them:

* States OK, LOST (cannot be reset yet) and NOT_RESET (can be reset); ``test_cooperative_level``
  is the doorbell that reports them. A lost device stays LOST for ``lost_polls`` polls (the
  emulated "user has not come back yet"), then reports NOT_RESET.
* DEFAULT-pool resources (render targets, depth surfaces, the shadow map, the effect's
  constant table) live only on the device: their contents are gone the moment the device is
  lost, and ``reset`` refuses (INVALIDCALL) while any of them is still alive — one forgotten
  release breaks recovery, as in D3D9.
* MANAGED resources (vertex/index buffers, textures) keep a CPU copy; the device's resident copy
  is dropped on loss and re-uploaded from the CPU copy by ``reset``.
* While lost, ``clear``/``draw_indexed``/``begin_scene``/``end_scene``/``get_render_target_data``
  and DEFAULT creation fail with INVALIDCALL and ``present`` with DEVICELOST; none of them
  changes anything. ``reset`` also wipes bound state (render targets, depth surface).

Fault injection is deterministic. Every *fallible call* (the calls listed above, plus ``reset``
and DEFAULT-pool creation) gets the next call index 1, 2, 3, ...; a :class:`FaultSchedule` decides
whether the device is lost at that index, in which case the call fails as if the loss happened
just before it. Calls made while the device is already lost are numbered too, so an index names
one call of one run whatever the schedule did before it. Management calls that D3D9 lets
succeed on a lost device (MANAGED creation, ``release``, state setting, the doorbell) are never
fault points.
"""

from __future__ import annotations

import enum
import random
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import DeviceError, OptionsError
from . import raster


class State(enum.Enum):
    OK = "ok"
    LOST = "lost"
    NOT_RESET = "not_reset"


class HResult(enum.Enum):
    OK = "D3D_OK"
    DEVICELOST = "D3DERR_DEVICELOST"
    DEVICENOTRESET = "D3DERR_DEVICENOTRESET"
    INVALIDCALL = "D3DERR_INVALIDCALL"


class Pool(enum.Enum):
    DEFAULT = "default"
    MANAGED = "managed"


@dataclass(frozen=True)
class PresentParams:
    """Back-buffer size; a reset takes new params (the preview always passes the same)."""

    width: int
    height: int


# --------------------------------------------------------------------------- faults


@dataclass(frozen=True)
class FaultSchedule:
    """When the device is lost: ``at:N`` (call N only; ``at:N,M,...`` several), ``every:K`` (calls K, 2K, ...),
    ``random:P:SEED`` (each call with probability P, from a generator seeded with SEED),
    or ``none``."""

    kind: str = "none"
    n: int = 0
    p: float = 0.0
    seed: int = 0
    indices: tuple = ()
    _rng: random.Random | None = field(default=None, compare=False, repr=False)

    @classmethod
    def parse(cls, spec: str | None) -> "FaultSchedule":
        if spec is None or spec == "" or spec == "none":
            return cls()
        if m := re.fullmatch(r"at:(\d+(?:,\d+)*)", spec):
            indices = tuple(sorted({int(part) for part in m.group(1).split(",")}))
            if indices[0] >= 1:
                return cls("at", n=indices[0], indices=indices)
        elif m := re.fullmatch(r"every:(\d+)", spec):
            n = int(m.group(1))
            if n >= 1:
                return cls("every", n=n)
        elif m := re.fullmatch(r"random:([0-9.eE+-]+):(\d+)", spec):
            try:
                p = float(m.group(1))
            except ValueError:
                p = -1.0
            if 0.0 <= p < 1.0:
                return cls("random", p=p, seed=int(m.group(2)), _rng=random.Random(int(m.group(2))))
        raise OptionsError(
            f"--lose-device: cannot read {spec!r}; use at:N[,M...] or every:K (N, K >= 1) or random:P:SEED (0 <= P < 1)"
        )

    def strikes(self, index: int) -> bool:
        if self.kind == "at":
            return index in self.indices
        if self.kind == "every":
            return index % self.n == 0
        if self.kind == "random":
            # One draw per call index, in order: the same seed gives the same losses at the
            # same calls of the same run.
            return self._rng.random() < self.p
        return False

    def __str__(self) -> str:
        return {
            "at": "at:" + ",".join(map(str, self.indices)),
            "every": f"every:{self.n}",
            "random": f"random:{self.p}:{self.seed}",
        }.get(self.kind, "none")


# --------------------------------------------------------------------------- resources


class Resource:
    """Something the device counts. ``release()`` gives it back (once)."""

    kind = "resource"

    def __init__(self, device: "Device", pool: Pool, name: str):
        self.device = device
        self.pool = pool
        self.name = name
        self.released = False

    def release(self) -> None:
        if self.released:
            raise DeviceError(f"preview device: {self.kind} '{self.name}' released twice — this is a bug, please report it")
        self.released = True
        self.device._forget(self)

    def _lose(self) -> None:
        """Called by the device when it is lost: device-side contents are gone."""

    def _restore(self) -> None:
        """Called by a successful reset: MANAGED resources re-upload their CPU copy."""

    def __repr__(self) -> str:
        return f"<{self.pool.value} {self.kind} '{self.name}'>"


class Surface(Resource):
    """A DEFAULT-pool 2-D surface: colour render target (h, w, c) or depth (h, w), float64.

    Colour and depth are float64 like everything else inside (docs/conventions.md, "Precision"); at 1024²
    the colour target is 25 MB, small next to the fragment lists.
    """

    def __init__(self, device, name, kind, width, height, channels):
        super().__init__(device, Pool.DEFAULT, name)
        self.kind = kind
        self.width, self.height, self.channels = width, height, channels
        shape = (height, width) if channels == 0 else (height, width, channels)
        self.data: np.ndarray | None = np.zeros(shape)

    def _lose(self):
        self.data = None  # contents die with the device; the object stays alive until released


class ConstantTable(Resource):
    """The device-side copy of an effect's shader constants (DEFAULT pool)."""

    kind = "constant table"

    def __init__(self, device, name, constants: dict):
        super().__init__(device, Pool.DEFAULT, name)
        self.data: dict | None = dict(constants)

    def _lose(self):
        self.data = None


class ManagedResource(Resource):
    """MANAGED pool: a CPU copy plus a resident (device) copy the device restores on reset.

    Textures and index buffers: the resident copy is a read-only view of the CPU copy, not a
    second array. Nothing ever writes to either, so a view behaves exactly like an uploaded
    copy (it is dropped on loss and re-made by reset like one), and a 2048² RGB map is held
    once instead of twice (the copy was 100 MB at float64). Vertex buffers: see VertexData.
    """

    def __init__(self, device, name, kind, cpu):
        super().__init__(device, Pool.MANAGED, name)
        self.kind = kind
        self.cpu = cpu
        self.resident = self._upload()

    def _upload(self):
        return _read_only(self.cpu)

    def _lose(self):
        self.resident = None

    def _restore(self):
        self.resident = self._upload()


def pack_attributes(attributes: dict) -> tuple[dict, np.ndarray]:
    """(layout name -> column slice, (n, total columns) float64): the attributes side by side, the
    interleaved layout of a vertex buffer (VertexData); shading.interpolate_all packs a plain dict
    the same way."""
    layout, start = {}, 0
    for name, value in attributes.items():
        width = 1 if value.ndim == 1 else value.shape[1]
        layout[name] = slice(start, start + width)
        start += width
    n = len(next(iter(attributes.values()))) if attributes else 0
    packed = np.zeros((n, start))
    for name, value in attributes.items():
        packed[:, layout[name]] = value.reshape(n, -1)
    return layout, packed


class VertexData(dict):
    """The resident copy of a vertex buffer: name -> (n, c) view, all views into ``packed``,
    one (n, Σc) float64 array (an interleaved vertex layout, as a driver would lay it out),
    with ``layout`` name -> column slice. The shader gathers a fragment's three corners as
    three rows of ``packed`` instead of one gather per attribute (shading.interpolate_all)."""

    def __init__(self, attributes: dict):
        self.layout, packed = pack_attributes(attributes)
        packed.flags.writeable = False
        self.packed = packed
        super().__init__({name: packed[:, columns] for name, columns in self.layout.items()})


class VertexBuffer(ManagedResource):
    def _upload(self):
        return VertexData(self.cpu)


def _read_only(value):
    if isinstance(value, np.ndarray):
        view = value.view()
        view.flags.writeable = False
        return view
    return value


# --------------------------------------------------------------------------- the device


@dataclass
class DeviceStats:
    calls: int = 0
    failed_calls: int = 0
    draw_calls: int = 0
    losses: list = field(default_factory=list)  # (call index, call name)
    resets: int = 0
    failed_resets: int = 0
    fragments: int = 0


class Device:
    """The emulated device. See the module docstring for the contract."""

    def __init__(self, params: PresentParams, faults: FaultSchedule = FaultSchedule(), lost_polls: int = 1):
        self.params = params
        self.faults = faults
        self.lost_polls = lost_polls
        self.state = State.OK
        self.stats = DeviceStats()
        self._live: dict[int, Resource] = {}
        self._lost_countdown = 0
        self._targets: dict[int, Surface] = {}
        self._depth: Surface | None = None
        self._in_scene = False
        # Triangle setups and tile bins, per (vertex buffer, index buffer, transform):
        # device memory, so it dies with the device like everything else on it.
        self._transformed: dict = {}

    # ---- bookkeeping

    def live_resources(self, pool: Pool | None = None) -> list[Resource]:
        return [r for r in self._live.values() if pool is None or r.pool is pool]

    def live_count(self, pool: Pool | None = None) -> int:
        return len(self.live_resources(pool))

    def _register(self, resource: Resource) -> Resource:
        self._live[id(resource)] = resource
        return resource

    def _forget(self, resource: Resource) -> None:
        self._live.pop(id(resource), None)
        for slot, target in list(self._targets.items()):
            if target is resource:
                del self._targets[slot]
        if self._depth is resource:
            self._depth = None

    def _fallible(self, name: str) -> bool:
        """Number this call; lose the device if the schedule says so. True if the device is OK."""
        self.stats.calls += 1
        if self.state is State.OK and self.faults.strikes(self.stats.calls):
            self._lose(name)
        if self.state is not State.OK:
            self.stats.failed_calls += 1
            return False
        return True

    def _lose(self, name: str) -> None:
        self.state = State.LOST
        self._lost_countdown = self.lost_polls
        self._in_scene = False
        self.stats.losses.append((self.stats.calls, name))
        for resource in self._live.values():
            resource._lose()
        self._transformed.clear()

    # ---- the doorbell and reset

    def test_cooperative_level(self) -> HResult:
        if self.state is State.OK:
            return HResult.OK
        if self.state is State.LOST:
            if self._lost_countdown > 0:
                self._lost_countdown -= 1
                return HResult.DEVICELOST
            self.state = State.NOT_RESET
        return HResult.DEVICENOTRESET

    def reset(self, params: PresentParams) -> HResult:
        if not self._fallible_reset():
            return HResult.DEVICELOST
        if self.live_count(Pool.DEFAULT):
            self.stats.failed_resets += 1
            return HResult.INVALIDCALL
        self.params = params
        self.state = State.OK
        self._targets.clear()
        self._depth = None
        self._in_scene = False
        for resource in self._live.values():
            resource._restore()
        self.stats.resets += 1
        return HResult.OK

    def _fallible_reset(self) -> bool:
        # Reset is a fault point too (a loss during recovery), but unlike the other calls it is
        # made on a NOT_RESET device: only a LOST one makes it fail.
        self.stats.calls += 1
        if self.state is not State.LOST and self.faults.strikes(self.stats.calls):
            self._lose("reset")
        if self.state is State.LOST:
            self.stats.failed_calls += 1
            return False
        return True

    # ---- creation

    def create_render_target(self, width: int, height: int, channels: int, name: str):
        """(HResult, Surface | None): a DEFAULT colour surface, cleared to 0."""
        if not self._fallible("create_render_target"):
            return HResult.INVALIDCALL, None
        return HResult.OK, self._register(Surface(self, name, "render target", width, height, channels))

    def create_depth_surface(self, width: int, height: int, name: str):
        """(HResult, Surface | None): a DEFAULT depth surface (also used as the shadow map)."""
        if not self._fallible("create_depth_surface"):
            return HResult.INVALIDCALL, None
        return HResult.OK, self._register(Surface(self, name, "depth surface", width, height, 0))

    def create_constant_table(self, constants: dict, name: str):
        if not self._fallible("create_constant_table"):
            return HResult.INVALIDCALL, None
        return HResult.OK, self._register(ConstantTable(self, name, constants))

    def create_vertex_buffer(self, attributes: dict, name: str) -> ManagedResource:
        """MANAGED: works on a lost device too (D3D9 allows it); attributes: name -> (n, k) array."""
        return self._register(VertexBuffer(self, name, "vertex buffer", attributes))

    def create_index_buffer(self, faces: np.ndarray, name: str) -> ManagedResource:
        return self._register(ManagedResource(self, name, "index buffer", np.asarray(faces, dtype=np.int64)))

    def create_texture(self, pixels: np.ndarray, name: str) -> ManagedResource:
        """MANAGED: (h, w, c) float32 or float64 texels are kept as they are (no conversion copy;
        the scene stores textures as float32, see scene.TEXTURE_DTYPE)."""
        pixels = np.asarray(pixels)
        if pixels.dtype not in (np.float32, np.float64):
            pixels = pixels.astype(np.float64)
        return self._register(ManagedResource(self, name, "texture", pixels))

    # ---- state (never fails; wiped by reset)

    def set_render_target(self, slot: int, surface: Surface | None) -> None:
        if surface is None:
            self._targets.pop(slot, None)
        else:
            self._targets[slot] = surface

    def set_depth_surface(self, surface: Surface | None) -> None:
        self._depth = surface

    # ---- drawing

    def begin_scene(self) -> HResult:
        if not self._fallible("begin_scene") or self._in_scene:
            return HResult.INVALIDCALL
        self._in_scene = True
        return HResult.OK

    def end_scene(self) -> HResult:
        if not self._fallible("end_scene") or not self._in_scene:
            return HResult.INVALIDCALL
        self._in_scene = False
        return HResult.OK

    def clear(self, color: float = 0.0, depth: float = 1.0) -> HResult:
        if not self._fallible("clear"):
            return HResult.INVALIDCALL
        for surface in self._targets.values():
            surface.data[...] = color
        if self._depth is not None:
            self._depth.data[...] = depth
        return HResult.OK

    def draw_indexed(self, vertices: ManagedResource, indices: ManagedResource, effect, rect) -> HResult:
        """Draw one primitive into the screen tile ``rect`` = (x0, y0, x1, y1) with ``effect``.

        The effect's technique decides the outputs: ``depth`` writes only the depth surface (the
        shadow pass); the others shade into render target 0 and, if bound, the shading-normal
        target 1.
        """
        if not self._fallible("draw_indexed"):
            return HResult.INVALIDCALL
        self.stats.draw_calls += 1
        constants = effect.constants()
        if (
            not self._in_scene
            or self._depth is None
            or constants is None
            or vertices.resident is None
            or indices.resident is None
            or (constants["technique"] != "depth" and 0 not in self._targets)
        ):
            return HResult.INVALIDCALL
        width, height = self._depth.width, self._depth.height
        key = (id(vertices), id(indices), constants["transform_key"])
        cached = self._transformed.get(key)
        if cached is None:
            screen = raster.transform_vertices(vertices.resident["position"], constants["view_projection"], width, height)
            setup = raster.setup_triangles(screen, indices.resident, width, height, constants["cull_back"])
            bins = raster.bin_triangles(setup, width, height, constants["tile_size"])
            cached = self._transformed[key] = (setup, bins)
        setup, bins = cached
        x0, y0, x1, y1 = rect
        tile = (y0 // bins.tile_size) * bins.tiles_x + x0 // bins.tile_size
        depth_tile = self._depth.data[y0:y1, x0:x1]
        fragments = raster.rasterize_tile(setup, bins.triangles(tile), rect, depth_tile)
        self.stats.fragments += len(fragments.row)
        if constants["technique"] == "depth" or len(fragments.row) == 0:
            return HResult.OK
        textures = {
            name: texture.resident if isinstance(texture, ManagedResource) else texture.data
            for name, texture in effect.textures().items()
        }
        if any(value is None for value in textures.values()):
            return HResult.INVALIDCALL
        outputs = effect.shade(fragments, vertices.resident, indices.resident, textures, setup.front)
        rows, cols = fragments.row + y0, fragments.col + x0
        self._targets[0].data[rows, cols] = outputs["color"]
        if 1 in self._targets:
            self._targets[1].data[rows, cols] = outputs["normal"]
        return HResult.OK

    def get_render_target_data(self, surface: Surface):
        """(HResult, array | None): copy a DEFAULT surface to system memory."""
        if not self._fallible("get_render_target_data") or surface.released or surface.data is None:
            return HResult.INVALIDCALL, None
        return HResult.OK, surface.data.copy()

    def present(self) -> HResult:
        if not self._fallible("present"):
            return HResult.DEVICELOST
        return HResult.OK
