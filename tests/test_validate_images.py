"""validate's image reading on broken, hostile and unusual files: every file gets a correct check
or one InputError line naming it (exit 2), never a traceback, and no pixel is decoded before the
declared size has passed --max-pixels."""

from __future__ import annotations

import base64
import json
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import normalmap_fixtures as F
import numpy as np
import pytest
from click.testing import CliRunner
from helpers import FIXTURES

from tangentbake.cli import main
from tangentbake.io import images as image_module
from tangentbake.validate import Report, ValidateOptions, read_map, validate_file
from tangentbake.validate.options import DEFAULT_MAX_PIXELS

SMALL_PNGS = sorted((FIXTURES / "TextureTransformTest").glob("*.png")) + [FIXTURES / "Cube" / "Cube_MetallicRoughness.png"]


def invoke(*args):
    return CliRunner().invoke(main, ["validate", *map(str, args)])


def run_cli(*args):
    """The real process, so what native code prints on file descriptor 2 is seen too."""
    return subprocess.run(
        [sys.executable, "-m", "tangentbake", "validate", *map(str, args)], capture_output=True, text=True, check=False
    )


# --- a small PNG writer, for the layouts OpenImageIO does not write ----------------------------


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png(width: int, height: int, rows: list[bytes], bits: int = 8, colour: int = 2, extra: bytes = b"") -> bytes:
    """A PNG of filter-0 rows; colour 0 grey, 2 RGB, 3 palette, 4 grey+alpha, 6 RGBA."""
    raw = b"".join(b"\0" + row for row in rows)
    header = struct.pack(">IIBBBBB", width, height, bits, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + extra + _chunk(b"IDAT", zlib.compress(raw)) + _chunk(b"IEND", b"")


def rows_of(pixels: np.ndarray) -> list[bytes]:
    return [np.ascontiguousarray(row).tobytes() for row in pixels]


def bomb(width: int = 100_000, height: int = 100_000) -> bytes:
    """A 70-byte PNG declaring width x height RGB pixels (an empty deflate stream)."""
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(b"")) + _chunk(b"IEND", b"")


# --- sizes before pixels ----------------------------------------------------------------------


@pytest.fixture
def no_decoding(monkeypatch):
    """Any attempt to decode pixels fails the test."""

    def refuse(*args, **kwargs):
        raise AssertionError("pixels were decoded")

    monkeypatch.setattr(image_module, "_read_levels", refuse)


def test_decompression_bomb_is_refused_from_its_header(tmp_path, no_decoding):
    path = tmp_path / "bomb.png"
    path.write_bytes(bomb())
    assert len(path.read_bytes()) < 100
    report = validate_file(path)
    assert report.input_errors == [
        f"{path}: image declares 100000 x 100000 = 10,000,000,000 pixels, more than --max-pixels 268,435,456 "
        "(a corrupt or malicious header, or a map far larger than any renderer samples); nothing was decoded"
    ]
    assert Report([report]).exit_code == 2


def test_bomb_inside_a_gltf_and_as_a_dds(tmp_path, no_decoding):
    positions, uvs, faces = F.island_quads([(0.0, 0.0, 1.0, 1.0)])
    (tmp_path / "bomb.png").write_bytes(bomb(70_000, 70_000))
    asset = F.write_gltf(tmp_path, "quad", positions, uvs, faces, tmp_path / "bomb.png")
    report = validate_file(asset)
    assert len(report.input_errors) == 1
    assert report.input_errors[0].startswith(f"{asset}: bomb.png: image declares 70000 x 70000 = 4,900,000,000 pixels")
    # The same bytes embedded as a data: URI.
    tree = json.loads(asset.read_text())
    tree["images"][0] = {"uri": "data:image/png;base64," + base64.b64encode(bomb(70_000, 70_000)).decode()}
    asset.write_text(json.dumps(tree))
    report = validate_file(asset)
    assert len(report.input_errors) == 1 and "image declares 70000 x 70000" in report.input_errors[0]
    dds = tmp_path / "bomb.dds"
    dds.write_bytes(b"DDS " + struct.pack("<IIII", 124, 0x1007, 65536, 65536) + bytes(112))
    report = validate_file(dds)
    assert report.input_errors == [
        f"{dds}: image declares 65536 x 65536 = 4,294,967,296 pixels, more than --max-pixels 268,435,456 "
        "(a corrupt or malicious header, or a map far larger than any renderer samples); nothing was decoded"
    ]


def test_bomb_through_the_command_line(tmp_path):
    path = tmp_path / "bomb.png"
    path.write_bytes(bomb())
    result = run_cli("-q", path)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"tangentbake: error: {path}: image declares 100000 x 100000 = 10,000,000,000 pixels, "
        "more than --max-pixels 268,435,456 (a corrupt or malicious header, or a map far larger "
        "than any renderer samples); nothing was decoded"
    ]


@pytest.mark.parametrize("suffix", [".png", ".tif", ".exr"])
def test_max_pixels_option(tmp_path, suffix):
    n = F.normals_from_height(F.bumps(64))
    path = F.write_image(tmp_path / f"map{suffix}", n.astype(np.float32) if suffix == ".exr" else F.encode(n))
    result = invoke("-q", "--max-pixels", 4095, path)
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        f"tangentbake: error: {path}: image declares 64 x 64 = 4,096 pixels, more than --max-pixels 4,095 "
        "(a corrupt or malicious header, or a map far larger than any renderer samples); nothing was decoded"
    )
    result = invoke("--json", "--max-pixels", 4096, path)
    assert result.exit_code == 0 and json.loads(result.stdout)["options"]["max_pixels"] == 4096


def test_max_pixels_default_and_usage():
    assert DEFAULT_MAX_PIXELS == 16384 * 16384 == ValidateOptions().max_pixels
    result = invoke("--max-pixels", 0, "x.png")
    assert result.exit_code == 2 and "--max-pixels" in result.output + result.stderr


# --- broken files: one line each ---------------------------------------------------------------


def _broken_files(folder: Path) -> dict[str, Path]:
    good = (FIXTURES / "TextureTransformTest" / "UV.png").read_bytes()
    files = {}

    def put(name, data):
        files[name] = folder / name
        files[name].write_bytes(data)

    put("truncated.png", good[: len(good) // 2])
    put("truncated-header.png", good[:20])
    crc = bytearray(good)
    crc[29] ^= 0xFF  # the IHDR chunk's CRC
    put("bad-ihdr-crc.png", bytes(crc))
    idat = good.index(b"IDAT")
    crc = bytearray(good)
    crc[idat + 40] ^= 0x5A  # inside the first IDAT chunk: its CRC no longer matches
    put("bad-idat-crc.png", bytes(crc))
    put("empty.png", b"")
    put("random.png", np.random.default_rng(0).bytes(300))
    put("grey.png", png(8, 8, rows_of(np.full((8, 8), 128, np.uint8)), colour=0))
    put("garbage.exr", b"\x76\x2f\x31\x01" + np.random.default_rng(1).bytes(400))
    put("garbage.dds", b"DDS " + struct.pack("<I", 124) + np.random.default_rng(2).bytes(200))
    put("garbage.tif", b"II*\x00" + np.random.default_rng(3).bytes(400))
    put("garbage.ktx2", image_module.KTX2_MAGIC + np.random.default_rng(4).bytes(60))
    put("truncated.ktx2", image_module.KTX2_MAGIC + struct.pack("<9I", 37, 1, 64, 64, 0, 0, 1, 1, 0) + bytes(32) + bytes(24)[:10])
    return files


def test_broken_files_are_one_line_input_errors(tmp_path):
    files = _broken_files(tmp_path)
    result = run_cli("-q", "--json", *files.values())
    assert result.returncode == 2
    lines = result.stderr.splitlines()
    # One line per file, in input order, naming it; nothing else (no libpng chatter, no traceback).
    assert len(lines) == len(files), result.stderr
    for line, path in zip(lines, files.values()):
        assert line.startswith(f"tangentbake: error: {path}: "), line
    report = json.loads(result.stdout)
    assert [f["status"] for f in report["files"]] == ["unreadable"] * len(files)
    by_name = {Path(f["path"]).name: f["input_errors"][0] for f in report["files"]}
    assert by_name["grey.png"].endswith("single-channel image: a height or mask map, not a normal map")
    assert by_name["empty.png"].endswith("file is empty")
    assert "Read error" in by_name["truncated.png"] or "end of file" in by_name["truncated.png"]


def test_a_sound_ktx2_is_reported_not_checked(tmp_path):
    # Header, level index and data of a 64 x 64 one-level uncompressed file.
    header = image_module.KTX2_MAGIC + struct.pack("<9I", 37, 1, 64, 64, 0, 0, 1, 1, 0)
    index = struct.pack("<IIIIQQ", 104, 4, 0, 0, 0, 0) + struct.pack("<QQQ", 108, 64 * 64 * 4, 64 * 64 * 4)
    path = tmp_path / "map.ktx2"
    path.write_bytes(header + index + bytes(4 + 4) + bytes(64 * 64 * 4))
    report = validate_file(path)
    assert report.input_errors == []
    assert [(f.code, f.severity) for f in report.findings] == [("NORMALMAP_UNSUPPORTED_FORMAT", "warning")]
    # vkFormat 37 (R8G8B8A8_UNORM): a sound file, but no Basis Universal payload to transcode
    assert "its payload is not one this decoder reads" in report.findings[0].message
    assert report.images[0]["width"] == 64 and report.images[0]["height"] == 64
    assert validate_file(path, ValidateOptions(max_pixels=4095)).input_errors[0].startswith(f"{path}: image declares 64 x 64")


# --- unusual layouts: a correct check ------------------------------------------------------------

PALETTE = np.array([(128, 128, 255), (200, 128, 230), (60, 128, 230), (128, 200, 230), (128, 60, 230), (170, 170, 220)], np.uint8)


def _indices(size=64):
    return (np.add.outer(np.arange(size) // 8, np.arange(size) // 8) % len(PALETTE)).astype(np.uint8)


def _same_check(a: Path, b: Path, extra_b=()):
    ra, rb = validate_file(a, ValidateOptions(compare=())), validate_file(b, ValidateOptions(compare=()))
    assert ra.input_errors == rb.input_errors == []
    assert sorted(f.code for f in rb.findings) == sorted([f.code for f in ra.findings] + list(extra_b))
    return read_map(a), read_map(b)


@pytest.mark.parametrize("bits", [8, 4])
def test_palette_png_is_checked_as_its_colours(tmp_path, bits):
    index = _indices()
    rgb = F.write_image(tmp_path / "rgb.png", PALETTE[index])
    packed = index if bits == 8 else (index[:, 0::2] << 4 | index[:, 1::2]).astype(np.uint8)
    path = tmp_path / "palette.png"
    path.write_bytes(png(64, 64, rows_of(packed), bits=bits, colour=3, extra=_chunk(b"PLTE", PALETTE.tobytes())))
    a, b = _same_check(rgb, path)
    assert np.array_equal(a.levels[0], b.levels[0]) and b.kind == "uint8" and not b.alpha


def test_palette_with_transparency_is_rgba(tmp_path):
    index = _indices()
    path = tmp_path / "palette.png"
    path.write_bytes(
        png(64, 64, rows_of(index), colour=3, extra=_chunk(b"PLTE", PALETTE.tobytes()) + _chunk(b"tRNS", bytes([255, 200])))
    )
    a, b = _same_check(F.write_image(tmp_path / "rgb.png", PALETTE[index]), path, extra_b=["NORMALMAP_HAS_ALPHA"])
    assert b.alpha and np.array_equal(a.levels[0], b.levels[0][..., :3])


def test_sixteen_bit_rgb_and_rgba(tmp_path):
    n = F.normals_from_height(F.bumps(64))
    codes16 = F.encode(n, 16)
    rgb = tmp_path / "rgb16.png"
    rgb.write_bytes(png(64, 64, rows_of(codes16.astype(">u2")), bits=16))
    image = read_map(rgb)
    assert image.kind == "uint16" and image.effective_bits == 16 and np.array_equal(image.levels[0], codes16 / 65535.0)
    rgba = tmp_path / "rgba16.png"
    alpha = np.full((64, 64, 1), 65535, np.uint16)
    rgba.write_bytes(png(64, 64, rows_of(np.concatenate([codes16, alpha], axis=-1).astype(">u2")), bits=16, colour=6))
    a, b = _same_check(rgb, rgba, extra_b=["NORMALMAP_HAS_ALPHA"])
    assert np.array_equal(a.levels[0], b.levels[0][..., :3])


@pytest.mark.parametrize("bits", [8, 16])
def test_grey_alpha_is_a_two_channel_map(tmp_path, bits):
    n = F.normals_from_height(F.bumps(64))
    xy = F.encode(n, bits)[..., :2]
    path = tmp_path / "xy.png"
    path.write_bytes(png(64, 64, rows_of(xy.astype(">u2") if bits == 16 else xy), bits=bits, colour=4))
    image = read_map(path)
    assert image.two_channel and not image.alpha
    assert np.array_equal(image.levels[0], xy / (2.0**bits - 1))  # alpha is data here, never premultiplied
    report = validate_file(path, ValidateOptions(compare=()))
    assert "NORMALMAP_TWO_CHANNEL" in {f.code for f in report.findings} and report.images[0]["green"]["verdict"] == "gl"


def test_rgba_alpha_is_ignored(tmp_path):
    codes8 = F.encode(F.normals_from_height(F.bumps(64)))
    alpha = np.random.default_rng(0).integers(0, 256, (64, 64, 1), dtype=np.uint8)
    rgb = F.write_image(tmp_path / "rgb.png", codes8)
    rgba = tmp_path / "rgba.png"
    rgba.write_bytes(png(64, 64, rows_of(np.concatenate([codes8, alpha], axis=-1)), colour=6))
    a, b = _same_check(rgb, rgba, extra_b=["NORMALMAP_HAS_ALPHA"])
    assert np.array_equal(a.levels[0], b.levels[0][..., :3])  # colour not premultiplied by alpha


@pytest.mark.parametrize("bits", [1, 8, 16])
def test_grey_is_an_input_error(tmp_path, bits):
    top = 2**bits - 1
    values = np.full((8, 8), top // 2, np.uint16 if bits == 16 else np.uint8)
    rows = rows_of(values.astype(">u2")) if bits == 16 else ([bytes(1)] * 8 if bits == 1 else rows_of(values))
    path = tmp_path / "grey.png"
    path.write_bytes(png(8, 8, rows, bits=bits, colour=0))
    report = validate_file(path)
    assert report.input_errors == [f"{path}: single-channel image: a height or mask map, not a normal map"]


# --- a seeded mutation loop ----------------------------------------------------------------------


def _mutate(data: bytes, rng) -> bytes:
    data = bytearray(data)
    kind = rng.integers(4)
    if kind == 0:  # truncated anywhere
        return bytes(data[: rng.integers(0, len(data))])
    if kind == 1:  # a few bits flipped anywhere
        for _ in range(rng.integers(1, 4)):
            data[rng.integers(len(data))] ^= 1 << rng.integers(8)
    elif kind == 2:  # one header byte replaced (sizes, bit depth, colour type, chunk names)
        data[rng.integers(8, min(40, len(data)))] = rng.integers(256)
    else:  # four random bytes anywhere
        at = rng.integers(len(data))
        data[at : at + 4] = rng.bytes(4)
    return bytes(data)


CASES = 300


def test_mutated_pngs_get_a_check_or_one_line(tmp_path):
    rng = np.random.default_rng(20240617)
    sources = [p.read_bytes() for p in SMALL_PNGS]
    sources.append(F.glb_image_bytes(FIXTURES / "AnisotropyRotationTest" / "AnisotropyRotationTest.glb", 4))
    positions, uvs, faces = F.island_quads([(0.0, 0.0, 1.0, 1.0)])
    outcomes = {"checked": 0, "unreadable": 0}
    for case in range(CASES):
        data = _mutate(sources[case % len(sources)], rng)
        if case % 5 == 4:
            # Embedded in a glTF as a data: URI: the bytes path of the reader.
            asset = F.write_gltf(tmp_path, f"case{case}", positions, uvs, faces, tmp_path / "unused.png")
            tree = json.loads(asset.read_text())
            tree["images"][0] = {"uri": "data:image/png;base64," + base64.b64encode(data).decode()}
            asset.write_text(json.dumps(tree))
            path = asset
        else:
            path = tmp_path / f"case{case}.png"
            path.write_bytes(data)
        report = validate_file(path, ValidateOptions(compare=()))
        assert Report([report]).exit_code in (0, 1, 2)
        for problem in report.input_errors:
            assert problem.startswith(f"{path}: ") and len(problem.splitlines()) == 1, problem
        outcomes[report.status] += 1
    # The loop reaches both outcomes (it is not only feeding the decoder what it rejects at once).
    assert outcomes["checked"] >= 10 and outcomes["unreadable"] >= 100, outcomes


def test_mutated_pngs_through_the_command_line(tmp_path):
    rng = np.random.default_rng(7)
    sources = [p.read_bytes() for p in SMALL_PNGS]
    paths = []
    for case in range(40):
        path = tmp_path / f"case{case}.png"
        path.write_bytes(_mutate(sources[case % len(sources)], rng))
        paths.append(path)
    result = run_cli("-q", "--json", *paths)
    assert result.returncode in (0, 1, 2) and "Traceback" not in result.stderr
    report = json.loads(result.stdout)
    unreadable = [f["path"] for f in report["files"] if f["status"] == "unreadable"]
    lines = result.stderr.splitlines()
    assert len(lines) == len(unreadable) > 0
    assert all(line.startswith(f"tangentbake: error: {path}: ") for line, path in zip(lines, unreadable))
    assert result.returncode == (2 if unreadable else report["summary"]["exit_code"])
