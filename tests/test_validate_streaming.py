"""validate checks a PNG while it is decoded (io/images.py read_stored's ``consume``,
validate/normalmap.py early_checks): the same reports as reading it first, and the same one
error line when the file breaks part way through its rows.

* read_stored with a consumer: the rows it waits for have landed (their final values), the
  levels equal a plain read's, the consumer's return value is the image's ``early``.
* Every map of test_validate_large's set (8-bit, 16-bit, widened, two channels, gamma damage,
  object space, float, a glTF with islands) gives the same report with and without the work
  done ahead, in the default bands, in 2- and 6-row bands and with every level streamed; the
  work ahead is taken where its assumptions hold (8-bit tangent-space maps).
* A PNG truncated or corrupt in the middle of its rows: one line, exit 2, the message a plain
  read gives; a consumer's own error is raised as itself, never as the file's problem.
"""

from __future__ import annotations

import subprocess
import sys
import threading

import normalmap_fixtures as F
import numpy as np
import pytest
from test_validate_large import _maps, _report

from tangentbake.errors import InputError
from tangentbake.io import images
from tangentbake.validate import bands as B
from tangentbake.validate import normalmap as N
from tangentbake.validate import run as R


def _png(folder, size=256, name="map.png"):
    return F.write_image(folder / name, F.encode(F.normals_from_height(F.fractal(size, seed=4))))


def test_a_consumer_sees_only_rows_that_have_landed(tmp_path, monkeypatch):
    path = _png(tmp_path)
    plain = images.read_stored(path).levels[0]
    monkeypatch.setattr(images, "STREAM_BYTES", 5 * 256 * 3)  # five rows at a time
    seen = []

    def consume(stored, wait):
        pixels = stored.levels[0]
        assert pixels.shape == plain.shape and pixels.dtype == plain.dtype
        for rows in (1, 7, 64, 200, 256):
            wait(rows)
            seen.append(np.array_equal(pixels[:rows], plain[:rows]))
        return "ahead"

    stored = images.read_stored(path, consume=consume)
    assert seen == [True] * 5
    assert stored.early == "ahead"
    assert len(stored.levels) == 1 and np.array_equal(stored.levels[0], plain)
    # other formats are read first and never consumed
    exr = F.write_image(tmp_path / "map.exr", plain.astype(np.float32) / 255.0)
    assert images.read_stored(exr, consume=lambda stored, wait: pytest.fail("consumed")).early is None


def test_reports_are_the_same_with_and_without_the_work_ahead(tmp_path, monkeypatch):
    maps = _maps(tmp_path)
    taken = {"green": 0, "histogram": 0, "texels": 0}
    take_green, take_histogram, take_texels = N._Early.take_green, N._Early.take_histogram, N._Early.take_texels

    def counted(name, take):
        def run(self, *args):
            found = take(self, *args)
            taken[name] += found is not None
            return found

        return run

    monkeypatch.setattr(N._Early, "take_green", counted("green", take_green))
    monkeypatch.setattr(N._Early, "take_histogram", counted("histogram", take_histogram))
    monkeypatch.setattr(N._Early, "take_texels", counted("texels", take_texels))
    monkeypatch.setattr(images, "STREAM_BYTES", 2000)
    settings = [(), (("BAND_ROWS", 2),), (("BAND_ROWS", 6), ("WHOLE_BYTES", 0))]
    for setting in settings:
        for name, value in setting:
            monkeypatch.setattr(B, name, value)
        ahead = {name: _report(path) for name, path in maps.items()}
        with monkeypatch.context() as plain:
            plain.setattr(R, "early_checks", lambda options: None)
            for name, path in maps.items():
                assert _report(path) == ahead[name], (setting, name)
    # The codes' histogram of every 8-bit map (8bit, two_channel, gamma, object_space) in every
    # setting; the green pass of the 8-bit tangent-space maps (8bit, two_channel: the gamma-damaged
    # map decodes otherwise, the object-space one has no green check) and, where level 0 streams
    # (WHOLE_BYTES 0), of the 16-bit map, whose step 3 then runs on that pass's bands (the widened
    # one is 8-bit data: dropped); step 3 of the 16-bit map in every setting
    assert taken == {"histogram": 4 * len(settings), "green": 2 * len(settings) + 1, "texels": len(settings)}


def _broken(folder):
    path = _png(folder, 512, "whole.png")
    data = path.read_bytes()
    truncated = folder / "truncated.png"
    truncated.write_bytes(data[: len(data) // 2])
    corrupt = bytearray(data)
    corrupt[len(data) // 2 : len(data) // 2 + 3000] = bytes(3000)
    (folder / "corrupt.png").write_bytes(bytes(corrupt))
    return truncated, folder / "corrupt.png"


@pytest.mark.parametrize("which", [0, 1])
def test_a_png_broken_in_the_middle_is_one_line(tmp_path, monkeypatch, which):
    path = _broken(tmp_path)[which]
    try:
        images.read_stored(path)
    except InputError as error:
        expected = str(error)
    else:
        pytest.fail("the broken PNG decoded")
    monkeypatch.setattr(images, "STREAM_BYTES", 16 * 512 * 3)
    landed = []

    def consume(stored, wait):
        for rows in range(16, 513, 16):
            try:
                wait(rows)
            except images.StreamInterrupted:
                landed.append(rows - 16)
                raise
        pytest.fail("every row landed")

    with pytest.raises(InputError) as raised:
        images.read_stored(path, consume=consume)
    assert str(raised.value) == expected
    assert landed and landed[0] >= 16  # it broke part way through, after rows had been checked
    result = subprocess.run(
        [sys.executable, "-m", "tangentbake", "validate", "-q", str(path)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2
    assert result.stderr.splitlines() == [f"tangentbake: error: {expected}"]
    assert "Traceback" not in result.stdout + result.stderr


def test_a_consumer_error_is_raised_as_itself(tmp_path):
    path = _png(tmp_path, 512)
    before = threading.active_count()

    def consume(stored, wait):
        wait(10)
        raise ValueError("consumer bug")

    with pytest.raises(ValueError, match="consumer bug"):
        images.read_stored(path, consume=consume)
    assert threading.active_count() == before  # the decoder thread was stopped and joined
