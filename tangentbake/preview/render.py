"""The render loop: draw a frame on the emulated device and survive device loss, in D3D9 order.

A frame is: (shadow pass, only with --shadows: clear the shadow map, one draw per primitive per
shadow-map tile) then the main pass (clear, one draw per primitive per screen tile), end scene,
read the render targets back to system memory, present. Any failed call abandons the frame;
the loop then asks the doorbell (``test_cooperative_level``) and, once the device can be reset,
recovers in the order the D3D9 contract demands:

1. release every DEFAULT-pool resource (render target, shading-normal target, depth surface,
   shadow map),
2. ``on_lost_device()`` on the objects with a CPU backup (the effect),
3. ``reset()``,
4. ``on_reset_device()``,
5. re-create the DEFAULT resources,

and redraws the whole frame: a DEFAULT render target's contents die with the device, so no part
of an interrupted frame can be kept. A loss during recovery (reset, on_reset_device or a
re-creation is itself a fault point) sends the loop back to the doorbell. Because every draw is a
pure function of the MANAGED data and the effect's parameters, the redrawn frame is
byte-identical to an undisturbed one. Every resource is released when the loop ends, whether it
ends with an image or an error, so the device's live count is zero after every render.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import arrays
from ..errors import DeviceError
from ..io import progress
from .device import Device, FaultSchedule, HResult, Pool, PresentParams
from .raster import tile_grid
from .scene import PreviewOptions, Scene, light_camera, make_camera
from .shading import Effect

# The doorbell is polled this many times at most while the device reports DEVICELOST, before
# the loop gives up; the emulated device reports NOT_RESET after ``lost_polls`` polls.
MAX_POLLS = 10_000
SHADOW_BIAS = 0.004  # in shadow-map depth units (the map's depth range is 2.02 R)


@dataclass
class Frame:
    """color : (h, w, 3) float64 linear; normal : (h, w, 3) unit shading normals or None;
    covered : (h, w) bool, pixels some triangle was drawn on; stats: device counters."""

    color: np.ndarray
    normal: np.ndarray | None
    covered: np.ndarray
    stats: dict = field(default_factory=dict)


def _tiles(width: int, height: int, size: int) -> list[tuple[int, int, int, int]]:
    tiles_x, tiles_y = tile_grid(width, height, size)
    return [
        (tx * size, ty * size, min((tx + 1) * size, width), min((ty + 1) * size, height))
        for ty in range(tiles_y)
        for tx in range(tiles_x)
    ]


class Renderer:
    """Renders one :class:`Scene` on its own device. ``device`` may be passed in (tests)."""

    def __init__(
        self,
        scene: Scene,
        options: PreviewOptions,
        faults: FaultSchedule = FaultSchedule(),
        normals_target: bool = False,
        device: Device | None = None,
        normal_function=None,
    ):
        self.scene = scene
        self.options = options
        width, height = options.size
        self.params = PresentParams(width, height)
        self.device = device or Device(self.params, faults)
        self.normals_target = normals_target
        self.camera = make_camera(scene.centre, scene.radius, options)
        light = np.asarray(options.light, dtype=np.float64)
        self.light = light / arrays.norm(light)  # not np.linalg.norm: on a vector that is BLAS's dot
        self.light_view_projection = light_camera(scene.centre, scene.radius, self.light)
        self.normal_function = normal_function
        self._default: dict = {}
        self._managed: list = []
        self.recoveries = 0
        self.timings = {"upload": 0.0, "frames": 0.0, "recovery": 0.0}

    # ---- resources

    def _create_managed(self) -> None:
        device = self.device
        self._buffers = []
        for index, item in enumerate(self.scene.items):
            vertices = device.create_vertex_buffer(item.attributes, f"vertices {index}")
            indices = device.create_index_buffer(item.faces, f"indices {index}")
            self._managed += [vertices, indices]
            self._buffers.append((vertices, indices))
        self._textures = {}
        used = {
            key for item in self.scene.items for key in (item.material.base_image, item.material.normal_image) if key is not None
        }
        for key in sorted(used, key=repr):
            self._textures[key] = device.create_texture(self.scene.images[key], f"texture {key!r}")
            self._managed.append(self._textures[key])
        o = self.options
        self.effect = Effect(
            device,
            {
                "technique": o.mode,
                "view_projection": self.camera.view_projection,
                "eye": self.camera.eye,
                "light": self.light,
                "ka": o.ka,
                "kd": o.kd,
                "ks": o.ks,
                "shininess": o.shininess,
                "cull_back": o.cull == "back",
                "tile_size": o.tile,
                "green_down": o.green == "directx",
                "light_view_projection": self.light_view_projection,
                "shadow_bias": SHADOW_BIAS,
                "normal_function": self.normal_function,
            },
        )

    def _create_default(self) -> bool:
        """Step 5 (and start-up): the DEFAULT resources this frame needs. False if the device
        was lost while creating them (those already made stay listed, for step 1)."""
        width, height = self.options.size
        wanted = [
            ("color", lambda: self.device.create_render_target(width, height, 3, "back buffer")),
            ("depth", lambda: self.device.create_depth_surface(width, height, "depth")),
        ]
        if self.normals_target:
            wanted.append(("normal", lambda: self.device.create_render_target(width, height, 3, "shading normals")))
        if self.options.shadows:
            size = self.options.shadow_size
            wanted.append(("shadow", lambda: self.device.create_depth_surface(size, size, "shadow map")))
        for name, create in wanted:
            if name in self._default:
                continue
            result, surface = create()
            if result is not HResult.OK:
                return False
            self._default[name] = surface
        return True

    def _release_default(self) -> None:
        for surface in self._default.values():
            surface.release()
        self._default.clear()

    def _release_all(self) -> None:
        self._release_default()
        if hasattr(self, "effect"):
            self.effect.release()
        for resource in self._managed:
            if not resource.released:
                resource.release()
        self._managed = []

    # ---- recovery

    def _recover(self) -> None:
        """D3D9 order; returns early (back to the doorbell) if the device is lost again."""
        self._release_default()  # 1
        self.effect.on_lost_device()  # 2
        result = self.device.reset(self.params)  # 3
        if result is HResult.DEVICELOST:
            return
        if result is not HResult.OK:
            alive = self.device.live_resources(Pool.DEFAULT)
            names = ", ".join(repr(r) for r in alive[:5]) + (" ..." if len(alive) > 5 else "")
            raise DeviceError(
                f"preview device: reset failed with {result.value}: {len(alive)} DEFAULT-pool resource(s) still "
                f"alive ({names}); every DEFAULT resource must be released before reset"
            )
        if self.effect.on_reset_device() is not HResult.OK:  # 4
            return
        if self._create_default():  # 5
            self.recoveries += 1

    # ---- one frame

    def _draw_frame(self):
        device, effect, o = self.device, self.effect, self.options
        if device.begin_scene() is not HResult.OK:
            return None
        if o.shadows:
            shadow = self._default["shadow"]
            device.set_render_target(0, None)
            device.set_render_target(1, None)
            device.set_depth_surface(shadow)
            effect.set(technique="depth", view_projection=self.light_view_projection)
            effect.set_textures(shadow=None)
            if device.clear(0.0, 1.0) is not HResult.OK:
                return None
            for rect in _tiles(shadow.width, shadow.height, o.tile):
                for vertices, indices in self._buffers:
                    if device.draw_indexed(vertices, indices, effect, rect) is not HResult.OK:
                        return None
                    progress.update("preview", advance=1)
        device.set_render_target(0, self._default["color"])
        device.set_render_target(1, self._default.get("normal"))
        device.set_depth_surface(self._default["depth"])
        effect.set(technique=o.mode, view_projection=self.camera.view_projection)
        effect.set_textures(shadow=self._default.get("shadow"))
        if device.clear(0.0, 1.0) is not HResult.OK:
            return None
        width, height = o.size
        tiles = _tiles(width, height, o.tile)
        for item, (vertices, indices) in zip(self.scene.items, self._buffers):
            m = item.material
            effect.set(
                base_factor=m.base_factor,
                base_wrap=m.base_wrap,
                base_uv=m.base_uv,
                normal_wrap=m.normal_wrap,
                normal_scale=m.normal_scale,
                double_sided=m.double_sided,
            )
            effect.set_textures(base=self._textures.get(m.base_image), normal=self._textures.get(m.normal_image))
            for rect in tiles:
                if device.draw_indexed(vertices, indices, effect, rect) is not HResult.OK:
                    return None
                progress.update("preview", advance=1)
        if device.end_scene() is not HResult.OK:
            return None
        result, color = device.get_render_target_data(self._default["color"])
        if result is not HResult.OK:
            return None
        normal = None
        if self.normals_target:
            result, normal = device.get_render_target_data(self._default["normal"])
            if result is not HResult.OK:
                return None
        result, depth = device.get_render_target_data(self._default["depth"])
        if result is not HResult.OK:
            return None
        if device.present() is not HResult.OK:
            return None
        return color, normal, depth < 1.0

    def _check_ok_failure(self) -> None:
        # A call that failed on a device the doorbell calls OK is a renderer bug, not a loss.
        if self.device.test_cooperative_level() is HResult.OK:
            raise DeviceError(
                "preview device: a call failed with D3DERR_INVALIDCALL on a working device — this is a bug, please report it"
            )

    # ---- the loop

    def render(self) -> Frame:
        device = self.device
        started = time.perf_counter()
        try:
            self._create_managed()
            self.timings["upload"] = time.perf_counter() - started
            ready = self.effect.on_reset_device() is HResult.OK and self._create_default()
            polls = 0
            while True:
                if ready:
                    mark = time.perf_counter()
                    with progress.task("preview", total=self._calls_per_frame()):  # a draw call per tile
                        frame = self._draw_frame()
                    self.timings["frames"] += time.perf_counter() - mark
                    if frame is not None:
                        break
                    self._check_ok_failure()
                    ready = False
                if len(device.stats.losses) > self.options.max_losses:
                    raise DeviceError(
                        f"preview device: lost {len(device.stats.losses)} times without completing a frame "
                        f"(schedule {device.faults}; a frame needs about {self._calls_per_frame()} device calls) "
                        f"— use a sparser --lose-device schedule or raise --max-losses"
                    )
                result = device.test_cooperative_level()
                if result is HResult.DEVICELOST:
                    polls += 1
                    if polls > MAX_POLLS:
                        raise DeviceError(f"preview device: still lost after {MAX_POLLS} polls")
                    continue
                polls = 0
                mark = time.perf_counter()
                if result is HResult.DEVICENOTRESET:
                    self._recover()
                elif not (self.effect.on_reset_device() is HResult.OK and self._create_default()):
                    pass  # lost while creating: the doorbell will say so
                self.timings["recovery"] += time.perf_counter() - mark
                ready = device.state.value == "ok" and self._has_default()
        finally:
            self._release_all()
        color, normal, covered = frame
        stats = device.stats
        return Frame(
            color=color,
            normal=normal,
            covered=covered,
            stats={
                "calls": stats.calls,
                "failed_calls": stats.failed_calls,
                "draw_calls": stats.draw_calls,
                "losses": [{"call": index, "during": name} for index, name in stats.losses],
                "recoveries": self.recoveries,
                "resets": stats.resets,
                "failed_resets": stats.failed_resets,
                "fragments": stats.fragments,
                "live_resources_at_exit": device.live_count(),
                "timings": {k: round(v, 6) for k, v in self.timings.items()},
            },
        )

    def _has_default(self) -> bool:
        needed = (
            {"color", "depth"} | ({"normal"} if self.normals_target else set()) | ({"shadow"} if self.options.shadows else set())
        )
        return needed <= set(self._default)

    def _calls_per_frame(self) -> int:
        width, height = self.options.size
        draws = len(_tiles(width, height, self.options.tile)) * len(self.scene.items)
        if self.options.shadows:
            draws += len(_tiles(self.options.shadow_size, self.options.shadow_size, self.options.tile)) * len(self.scene.items)
        return draws + 6 + (1 if self.normals_target else 0) + (2 if self.options.shadows else 0)


def render_scene(scene: Scene, options: PreviewOptions, faults: FaultSchedule = FaultSchedule(), **kwargs) -> Frame:
    return Renderer(scene, options, faults, **kwargs).render()
