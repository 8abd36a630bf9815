"""KTX2 (KHR_texture_basisu) normal maps, decoded through opengl_basisu (the ktx2 extra).

fixtures/KTX2 holds a 256 x 256 map reduced from Avocado's and its UASTC encoding
(tests/tools/make_ktx2_fixture.py). The KTX2 must get the findings its source PNG gets, with
numbers that differ only by what UASTC's error explains; without the decoder it is reported as
not checked, with the reason; glTF texture sources put it first where it decodes, and preview
draws it.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
from click.testing import CliRunner
from helpers import FIXTURES

import tangentbake.io.images
from tangentbake.cli import main
from tangentbake.preview.images import read_image
from tangentbake.validate import ValidateOptions, read_map, validate_file
from tangentbake.validate.normalmap import UASTC_LEVELS

PNG = FIXTURES / "KTX2" / "Avocado_normal_256.png"
KTX2 = FIXTURES / "KTX2" / "Avocado_normal_256_uastc.ktx2"


def _codes(report) -> list[str]:
    return sorted(f.code for f in report.findings)


def test_uastc_decodes_to_the_source_within_the_codec_error():
    png, ktx2 = read_map(PNG), read_map(KTX2)
    assert (ktx2.file_format, ktx2.compression, ktx2.kind, ktx2.alpha, len(ktx2.raw)) == ("ktx2", "UASTC", "uint8", False, 1)
    error = np.abs(png.raw[0].astype(int) - ktx2.raw[0].astype(int))
    assert ktx2.raw[0].shape == png.raw[0].shape == (256, 256, 3)
    # UASTC at quality 100: close to the source everywhere, exact nowhere near everywhere
    assert 0 < error.mean() < 0.5 and error.max() <= 12


def test_ktx2_findings_equal_its_source_png():
    options = ValidateOptions(compare=())
    png, ktx2 = validate_file(PNG, options), validate_file(KTX2, options)
    assert png.input_errors == ktx2.input_errors == []
    assert _codes(ktx2) == _codes(png) == ["NORMALMAP_GREEN_CONVENTION"]
    a, b = png.images[0], ktx2.images[0]
    assert (b["format"], b["compression"], b["width"], b["height"]) == ("ktx2", "UASTC", 256, 256)
    # the unit tolerance is UASTC's (three 8-bit steps), and both are unit within their own
    assert abs(b["unit"]["tolerance"] - UASTC_LEVELS * a["unit"]["tolerance"]) < 1e-15
    assert a["unit"]["fraction"] >= 0.99 and b["unit"]["fraction"] >= 0.99
    assert a["green"]["verdict"] == b["green"]["verdict"] == "gl"
    assert a["green"]["tiles_voting"] == b["green"]["tiles_voting"]
    # the codec's error moves the scores a little (it adds fine noise, most at mip 0)
    for s, t in zip(a["green"]["mip_scores"], b["green"]["mip_scores"]):
        assert abs(s - t) < 0.08
    assert abs(a["z"]["mean"] - b["z"]["mean"]) < 1e-3 and a["z"]["nonpositive_fraction"] == b["z"]["nonpositive_fraction"]


def test_ktx2_without_the_decoder_is_reported_not_checked(monkeypatch):
    monkeypatch.setattr(tangentbake.io.images, "ktx2_decoder", lambda: None)
    report = validate_file(KTX2, ValidateOptions(compare=()))
    assert report.input_errors == []
    assert [(f.code, f.severity) for f in report.findings] == [("NORMALMAP_UNSUPPORTED_FORMAT", "warning")]
    assert (
        "the ktx2 extra (opengl_basisu" in report.findings[0].message
        and "256 x 256 map was not checked" in report.findings[0].message
    )
    assert report.images[0]["width"] == 256 and report.images[0]["format"] == "ktx2"


def _avocado_with_ktx2(folder, core_png: bool = True):
    """Avocado with its normalTexture shown from the 256 PNG (core source) and the KTX2
    (KHR_texture_basisu), or from the KTX2 alone."""
    shutil.copytree(FIXTURES / "Avocado", folder)
    shutil.copy(PNG, folder / "normal256.png")
    shutil.copy(KTX2, folder / "normal256.ktx2")
    path = folder / "Avocado.gltf"
    tree = json.loads(path.read_text())
    index = tree["materials"][0]["normalTexture"]["index"]
    tree["images"] += [{"uri": "normal256.png"}, {"uri": "normal256.ktx2", "mimeType": "image/ktx2"}]
    texture = {"extensions": {"KHR_texture_basisu": {"source": len(tree["images"]) - 1}}}
    if core_png:
        texture["source"] = len(tree["images"]) - 2
    tree["textures"][index] = texture
    tree["extensionsUsed"] = sorted(set(tree.get("extensionsUsed", [])) | {"KHR_texture_basisu"})
    if not core_png:
        tree["extensionsRequired"] = ["KHR_texture_basisu"]
    path.write_text(json.dumps(tree))
    return path


def test_gltf_checks_both_sources_of_a_basisu_texture(tmp_path):
    report = validate_file(_avocado_with_ktx2(tmp_path / "a"), ValidateOptions(compare=()))
    assert report.input_errors == []
    images = {entry["image"]: entry for entry in report.images}
    assert images["normal256.png"]["format"] == "png" and images["normal256.ktx2"]["format"] == "ktx2"
    assert images["normal256.png"]["green"]["verdict"] == images["normal256.ktx2"]["green"]["verdict"] == "gl"
    codes = {name: sorted(f.code for f in report.findings if f.location.get("image") == name) for name in images}
    assert codes["normal256.png"] == codes["normal256.ktx2"]
    assert not [f for f in report.findings if f.severity == "error"]


def _render(path, out):
    result = CliRunner().invoke(main, ["preview", str(path), "-o", str(out), "--size", "128", "-q"])
    assert result.exit_code == 0, result.output
    return np.round(read_image(out) * 255).astype(int)


def test_preview_draws_the_ktx2(tmp_path, monkeypatch):
    both = _render(_avocado_with_ktx2(tmp_path / "both"), tmp_path / "both.png")
    alone = _render(_avocado_with_ktx2(tmp_path / "alone", core_png=False), tmp_path / "alone.png")
    assert np.array_equal(both, alone)  # the KTX2 is the source drawn when it decodes
    monkeypatch.setattr(tangentbake.io.images, "ktx2_available", lambda: False)
    png = _render(tmp_path / "both" / "Avocado.gltf", tmp_path / "png.png")  # now the core PNG is drawn
    covered = png.sum(axis=2) > 0
    assert covered.mean() > 0.1 and np.array_equal(covered, both.sum(axis=2) > 0)
    difference = np.abs(png - both)[covered]
    # the same map up to UASTC's error: close, and not the same bytes
    assert 0 < difference.mean() < 1.0 and difference.max() <= 24


def test_a_ktx2_declaring_srgb_is_an_error(tmp_path):
    # the same file with its data format descriptor's transfer function set to sRGB (KTX 2.0
    # section 3.10: the basic descriptor block follows dfdTotalSize; transferFunction is its
    # 11th byte, KHR_DF_TRANSFER_SRGB = 2, linear = 1)
    data = bytearray(KTX2.read_bytes())
    transfer = int.from_bytes(data[48:52], "little") + 4 + 10
    assert data[transfer] == 1  # linear, as made
    data[transfer] = 2
    path = tmp_path / "srgb.ktx2"
    path.write_bytes(bytes(data))
    options = ValidateOptions(compare=())
    flagged, plain = validate_file(path, options), validate_file(KTX2, options)
    assert _codes(flagged) == sorted(_codes(plain) + ["NORMALMAP_SRGB_TRANSFER"])
    (srgb,) = [f for f in flagged.findings if f.code == "NORMALMAP_SRGB_TRANSFER"]
    assert srgb.severity == "error" and flagged.counts()["error"] == 1
    # the texels are checked as stored: every statistic is the linear file's
    assert flagged.images[0]["green"] == plain.images[0]["green"] and flagged.images[0]["unit"] == plain.images[0]["unit"]
