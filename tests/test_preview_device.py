"""The emulated device and the render loop's recovery."""

from __future__ import annotations

import numpy as np
import pytest

from tangentbake.bench import generate
from tangentbake.errors import DeviceError, OptionsError
from tangentbake.mesh import Asset
from tangentbake.preview import probe_normal_map
from tangentbake.preview.device import Device, FaultSchedule, HResult, Pool, PresentParams, State
from tangentbake.preview.images import encode_8bit
from tangentbake.preview.render import Renderer
from tangentbake.preview.scene import PreviewOptions, build_scene

# A tiny scene: 4 screen tiles, one primitive, a normal map; with shadows, 4 shadow tiles more.
TINY = PreviewOptions(size=(24, 24), tile=12, shadow_size=16, shadows=True)


def _tiny_scene(options=TINY):
    primitive, _ = generate.uv_sphere(8, 5)
    asset = Asset(path="sphere", primitives=[primitive])
    return build_scene(asset, options, normal_map=probe_normal_map(16))


def _render(spec=None, options=TINY, device=None):
    scene = _tiny_scene(options)
    renderer = Renderer(scene, options, FaultSchedule.parse(spec), device=device)
    frame = renderer.render()
    return encode_8bit(frame.color, srgb=True).tobytes(), frame, renderer.device


@pytest.fixture(scope="module")
def clean():
    return _render()


def test_fault_free_frame_has_expected_calls_and_no_leak(clean):
    image, frame, device = clean
    assert frame.stats["losses"] == [] and frame.stats["recoveries"] == 0
    # begin, shadow clear + 4 shadow draws, clear + 4 draws, end, 2 readbacks, present, plus the
    # effect table and 3 DEFAULT surfaces created at start-up.
    assert frame.stats["calls"] == 4 + 1 + 1 + 4 + 1 + 4 + 1 + 2 + 1
    assert device.live_count() == 0
    assert 0.2 < frame.covered.mean() < 0.8


def test_every_loss_point_gives_the_identical_image_and_no_leak(clean):
    image, frame, _ = clean
    calls = frame.stats["calls"]
    for index in range(1, calls + 1):
        lost_image, lost_frame, device = _render(f"at:{index}")
        assert lost_image == image, f"loss at call {index} changed the image"
        assert len(lost_frame.stats["losses"]) == 1, index
        assert lost_frame.stats["recoveries"] == 1, index
        assert device.live_count() == 0, index


def test_loss_during_recovery_is_survived(clean):
    image, frame, _ = clean
    # Lose at a mid-frame draw (call 9), then at each call of the recovery that follows:
    # reset (the first call after the loss), the effect's constant table, each DEFAULT surface.
    first = 9
    for second in range(first + 1, first + 7):
        lost_image, lost_frame, device = _render(f"at:{first},{second}")
        assert lost_image == image, second
        assert len(lost_frame.stats["losses"]) == 2, second
        assert device.live_count() == 0


@pytest.mark.parametrize("spec", ["every:23", "every:40", "random:0.05:1", "random:0.1:2"])
def test_schedules_give_the_identical_image(clean, spec):
    image, _, _ = clean
    lost_image, frame, device = _render(spec)
    assert lost_image == image
    assert device.live_count() == 0


def test_a_schedule_that_never_lets_a_frame_finish_is_an_error_not_a_hang():
    with pytest.raises(DeviceError, match="without completing a frame"):
        _render("every:2")


def test_a_leaked_default_resource_makes_reset_fail_clearly():
    device = Device(PresentParams(*TINY.size), FaultSchedule.parse("at:9"))
    result, leaked = device.create_render_target(8, 8, 3, "forgotten overlay")
    assert result is HResult.OK
    with pytest.raises(DeviceError, match="reset failed.*1 DEFAULT-pool resource.*forgotten overlay"):
        _render(device=device)
    # The renderer released everything it owned; only the leak is left.
    assert device.live_resources() == [leaked]


def test_lost_device_calls_fail_and_change_nothing():
    device = Device(PresentParams(4, 4), lost_polls=2)
    _, target = device.create_render_target(4, 4, 3, "rt")
    _, depth = device.create_depth_surface(4, 4, "depth")
    device.set_render_target(0, target)
    device.set_depth_surface(depth)
    assert device.begin_scene() is HResult.OK
    assert device.clear(0.5, 1.0) is HResult.OK
    device._lose("test")
    assert target.data is None  # DEFAULT contents die with the device
    assert device.clear(0.0) is HResult.INVALIDCALL
    assert device.end_scene() is HResult.INVALIDCALL
    assert device.present() is HResult.DEVICELOST
    assert device.create_render_target(4, 4, 3, "x")[0] is HResult.INVALIDCALL
    assert device.test_cooperative_level() is HResult.DEVICELOST
    assert device.reset(PresentParams(4, 4)) is HResult.DEVICELOST
    assert device.test_cooperative_level() is HResult.DEVICELOST
    assert device.test_cooperative_level() is HResult.DEVICENOTRESET
    assert device.state is State.NOT_RESET
    assert device.reset(PresentParams(4, 4)) is HResult.INVALIDCALL  # two DEFAULT surfaces alive
    target.release()
    depth.release()
    assert device.reset(PresentParams(4, 4)) is HResult.OK
    assert device.state is State.OK and device.live_count() == 0


def test_managed_resources_are_restored_from_their_cpu_copy():
    device = Device(PresentParams(4, 4))
    texture = device.create_texture(np.arange(12.0).reshape(2, 2, 3), "t")
    buffer = device.create_vertex_buffer({"position": np.ones((3, 3))}, "vb")
    device._lose("test")
    assert texture.resident is None and buffer.resident is None
    assert device.test_cooperative_level() is HResult.DEVICELOST
    assert device.test_cooperative_level() is HResult.DEVICENOTRESET
    assert device.reset(PresentParams(4, 4)) is HResult.OK
    assert np.array_equal(texture.resident, texture.cpu) and texture.resident is not texture.cpu
    assert np.array_equal(buffer.resident["position"], buffer.cpu["position"])
    assert device.live_count(Pool.MANAGED) == 2
    texture.release()
    with pytest.raises(DeviceError, match="released twice"):
        texture.release()


@pytest.mark.parametrize("spec", ["at:0", "every:0", "random:1.5:3", "random:0.1", "sometimes", "at:x"])
def test_bad_schedules_are_refused(spec):
    with pytest.raises(OptionsError, match="--lose-device"):
        FaultSchedule.parse(spec)


def test_random_schedule_is_deterministic():
    a = FaultSchedule.parse("random:0.3:7")
    b = FaultSchedule.parse("random:0.3:7")
    assert [a.strikes(i) for i in range(1, 200)] == [b.strikes(i) for i in range(1, 200)]
