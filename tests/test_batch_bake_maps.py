"""`batch --bake-maps`: NAME_low.* / NAME_high.* pairs baked with bake-map, incrementally, with the
bytes of one-by-one `bake_map` runs (docs/batch.md#normal-maps-of-lowhigh-pairs---bake-maps)."""

from __future__ import annotations

import json
import os
import struct

import numpy as np
import pytest
from batch_cli import batch, output_files
from batch_tree import write_glb
from click.testing import CliRunner

from tangentbake.bakemap import BakeMapOptions, bake_map
from tangentbake.bench import generate
from tangentbake.cli import main

SIZE = 64


def _high(amplitude: float = 0.03):
    primitive, _ = generate.bumpy_sphere(2_000, amplitude=amplitude)
    # the tree writer wants UVs; HIGH's are never read
    return primitive.with_(uvs=np.zeros((primitive.vertex_count, 2)))


def _low(scale: float = 1.0):
    primitive, _ = generate.uv_sphere(16, 8)
    return primitive.with_(positions=primitive.positions * scale)


def _pair(folder, name, *, cage=False, high_amplitude=0.03, low="_low", high="_high"):
    folder.mkdir(parents=True, exist_ok=True)
    write_glb(folder / f"{name}{low}.glb", _low())
    write_glb(folder / f"{name}{high}.glb", _high(high_amplitude))
    if cage:
        write_glb(folder / f"{name}_cage.glb", _low(1.08))


@pytest.fixture()
def tree(tmp_path):
    """Two pairs in subfolders (one with a cage) and a plain asset."""
    src = tmp_path / "src"
    _pair(src / "rocks", "rock")
    _pair(src / "props" / "deep", "crate", cage=True, high_amplitude=0.02)
    write_glb(src / "props" / "plain.glb", _low(0.5))
    return src


def _by_hand(tmp_path, low, high, name, **options) -> dict[str, bytes]:
    """`bake-map LOW --high HIGH -o NAME_normal.png --mesh-out NAME.glb`, run on its own."""
    folder = tmp_path / "hand" / name
    folder.mkdir(parents=True, exist_ok=True)
    options.setdefault("size", (SIZE, SIZE))
    bake_map(low, high, folder / f"{name}_normal.png", BakeMapOptions(mesh_out=str(folder / f"{name}.glb"), **options))
    return {path.name: path.read_bytes() for path in folder.iterdir()}


def _glb_json(data: bytes) -> tuple[dict, bytes]:
    length, kind = struct.unpack_from("<II", data, 12)
    assert kind == 0x4E4F534A
    tree = json.loads(data[20 : 20 + length])
    binary_length = struct.unpack_from("<I", data, 20 + length)[0]
    return tree, data[28 + length : 28 + length + binary_length]


def test_pairs_give_the_bytes_of_one_by_one_bakes(tree, tmp_path):
    out = tmp_path / "out"
    run = batch(tree, "-o", out, "--bake-maps", "--size", SIZE, "--jobs", 2, "-q")
    assert run.exit_code == 0, run.records
    records = run.by_path()
    assert sorted(records) == ["props/deep/crate_low.glb", "props/plain.glb", "rocks/rock_low.glb"]
    rock = records["rocks/rock_low.glb"]
    assert rock["type"] == "pair" and rock["status"] == "ok" and rock["reason"] == "new"
    assert (rock["high"], rock["cage"], rock["map"]) == ("rocks/rock_high.glb", None, "rocks/rock_normal.png")
    assert rock["output"] == "rocks/rock.glb" and sorted(rock["files"]) == ["rocks/rock.glb", "rocks/rock_normal.png"]
    assert rock["options"] == {
        "size": [SIZE, SIZE],
        "distance": "2%",
        "samples": 1,
        "space": "tangent",
        "green": "opengl",
        "depth": None,
        "dilate": 4,
        "method": None,
        "crease": None,
        "unwrap": "auto",
    }
    assert rock["counts"]["texels"]["covered"] > 0 and rock["counts"]["texels"]["missed"] == 0
    assert rock["counts"]["high_triangles"] == 1280 and rock["timings"]["rays"] >= 0.0
    assert records["props/deep/crate_low.glb"]["cage"] == "props/deep/crate_cage.glb"
    assert records["props/plain.glb"]["type"] == "file" and records["props/plain.glb"]["status"] == "ok"
    assert run.summary["pairs"] == 2 and run.summary["unpaired"] == 0 and run.summary["files"] == 3

    # HIGHs and cages are no assets: the outputs are exactly the pairs' and the plain asset's.
    written = output_files(out)
    assert sorted(written) == [
        "props/deep/crate.glb",
        "props/deep/crate_normal.png",
        "props/plain.glb",
        "rocks/rock.glb",
        "rocks/rock_normal.png",
    ]
    hand = _by_hand(tmp_path, tree / "rocks/rock_low.glb", tree / "rocks/rock_high.glb", "rock")
    assert written["rocks/rock.glb"] == hand["rock.glb"] and written["rocks/rock_normal.png"] == hand["rock_normal.png"]
    crate = _by_hand(
        tmp_path,
        tree / "props/deep/crate_low.glb",
        tree / "props/deep/crate_high.glb",
        "crate",
        cage=str(tree / "props/deep/crate_cage.glb"),
    )
    assert written["props/deep/crate.glb"] == crate["crate.glb"]
    assert written["props/deep/crate_normal.png"] == crate["crate_normal.png"]
    assert written["props/deep/crate_normal.png"] != written["rocks/rock_normal.png"]  # the cage and HIGH mattered

    # The .glb embeds the map as every primitive's normalTexture.
    gltf, binary = _glb_json(written["rocks/rock.glb"])
    (image,) = gltf["images"]
    assert "uri" not in image and image["mimeType"] == "image/png"
    view = gltf["bufferViews"][image["bufferView"]]
    embedded = binary[view.get("byteOffset", 0) : view.get("byteOffset", 0) + view["byteLength"]]
    assert embedded == written["rocks/rock_normal.png"]
    material = gltf["meshes"][0]["primitives"][0]["material"]
    assert gltf["textures"][gltf["materials"][material]["normalTexture"]["index"]]["source"] == 0


def test_incremental_the_high_is_a_dependency(tree, tmp_path):
    out = tmp_path / "out"
    first = batch(tree, "-o", out, "--bake-maps", "--size", SIZE, "-j", 2, "-q")
    assert first.exit_code == 0
    before = output_files(out)

    again = batch(tree, "-o", out, "--bake-maps", "--size", SIZE, "-j", 2, "-q")
    assert again.summary["tasks"] == 0 and again.with_status("skipped") == sorted(first.by_path())
    assert again.by_path()["rocks/rock_low.glb"]["type"] == "pair"

    # A touch without a change of content redoes nothing.
    high = tree / "rocks/rock_high.glb"
    os.utime(high, ns=(high.stat().st_atime_ns, high.stat().st_mtime_ns + 5_000_000_000))
    assert batch(tree, "-o", out, "--bake-maps", "--size", SIZE, "-q").summary["tasks"] == 0

    # New HIGH bytes: exactly that pair is redone, to what a bake by hand of the new HIGH gives.
    write_glb(high, _high(0.045))
    changed = batch(tree, "-o", out, "--bake-maps", "--size", SIZE, "-j", 2, "-q")
    assert changed.with_status("ok") == ["rocks/rock_low.glb"]
    assert changed.by_path()["rocks/rock_low.glb"]["reason"] == "input changed"
    assert changed.with_status("skipped") == ["props/deep/crate_low.glb", "props/plain.glb"]
    after = output_files(out)
    assert after["rocks/rock_normal.png"] != before["rocks/rock_normal.png"]
    assert {k: v for k, v in after.items() if not k.startswith("rocks/")} == {
        k: v for k, v in before.items() if not k.startswith("rocks/")
    }
    hand = _by_hand(tmp_path, tree / "rocks/rock_low.glb", high, "rock")
    assert after["rocks/rock_normal.png"] == hand["rock_normal.png"] and after["rocks/rock.glb"] == hand["rock.glb"]

    # The cage is a dependency too.
    write_glb(tree / "props/deep/crate_cage.glb", _low(1.06))
    assert batch(tree, "-o", out, "--bake-maps", "--size", SIZE, "-q").with_status("ok") == ["props/deep/crate_low.glb"]

    # A map option redoes the pairs and not the plain asset (whose bytes it does not decide).
    resized = batch(tree, "-o", out, "--bake-maps", "--size", 32, "-j", 2, "-q")
    assert resized.with_status("ok") == ["props/deep/crate_low.glb", "rocks/rock_low.glb"]
    assert {r["reason"] for r in resized.records if r["status"] == "ok"} == {"options changed"}
    assert resized.with_status("skipped") == ["props/plain.glb"]
    assert _png_size(out / "rocks/rock_normal.png") == (32, 32)

    # LOW gone: both outputs of its pair are orphaned, and --prune deletes both.
    (tree / "rocks/rock_low.glb").unlink()
    gone = batch(tree, "-o", out, "--bake-maps", "--size", 32, "-q")
    assert gone.by_path()["rocks/rock_low.glb"]["status"] == "orphaned"
    assert sorted(gone.by_path()["rocks/rock_low.glb"]["files"]) == ["rocks/rock.glb", "rocks/rock_normal.png"]
    # its HIGH is now unpaired: reported, nothing written for it
    assert gone.by_path()["rocks/rock_high.glb"]["status"] == "unpaired"
    pruned = batch(tree, "-o", out, "--bake-maps", "--size", 32, "--prune", "-q")
    assert pruned.by_path()["rocks/rock_low.glb"]["status"] == "pruned"
    assert not (out / "rocks").exists()


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_unpaired_ambiguous_and_failed_pairs_are_reported_without_failing_the_others(tmp_path):
    src = tmp_path / "src"
    a = src / "a"
    a.mkdir(parents=True)
    write_glb(a / "lone_low.glb", _low())  # no HIGH: a plain asset
    write_glb(a / "orphan_high.glb", _high())  # no LOW: reported only
    _pair(a, "twin")
    write_glb(a / "twin_high.ply.glb", _high())  # stem twin_high.ply: no role, a plain asset
    write_glb(a / "twin_HIGH.glb", _high(0.02))  # a second HIGH of twin: that pair fails
    _pair(a, "Rock", low="_LOW", high="_High")  # suffixes match in any case
    far = _high().with_(positions=_high().positions + 50.0)
    write_glb(a / "far_low.glb", _low())
    write_glb(a / "far_high.glb", far)  # no ray reaches it: an input error of that pair
    out = tmp_path / "out"
    run = batch(src, "-o", out, "--bake-maps", "--size", SIZE, "-j", 2)
    assert run.exit_code == 1
    records = run.by_path()
    lone = records["a/lone_low.glb"]
    assert lone["type"] == "file" and lone["status"] == "ok" and lone["output"] == "a/lone_low.glb"
    assert lone["unpaired"] == "no a/lone_high.* beside it: baked as a plain asset"
    orphan = records["a/orphan_high.glb"]
    assert orphan["status"] == "unpaired" and orphan["files"] == [] and orphan["output"] is None
    assert orphan["reason"].startswith("no a/orphan_low.* beside it")
    twin = records["a/twin_low.glb"]
    assert twin["type"] == "pair" and twin["status"] == "failed" and twin["error"]["code"] == "pairing"
    assert "a/twin_HIGH.glb" in twin["error"]["message"] and "a/twin_high.glb" in twin["error"]["message"]
    assert records["a/twin_high.ply.glb"]["type"] == "file" and records["a/twin_high.ply.glb"]["status"] == "ok"
    rock = records["a/Rock_LOW.glb"]
    assert rock["status"] == "ok" and rock["high"] == "a/Rock_High.glb" and rock["output"] == "a/Rock.glb"
    far_record = records["a/far_low.glb"]
    assert far_record["status"] == "failed" and far_record["error"]["code"] == "input"
    assert "no ray from LOW reached HIGH" in far_record["error"]["message"]
    assert run.summary["unpaired"] == 2 and run.summary["pairs"] == 3 and run.summary["failed"] == 2
    assert "a/orphan_high.glb: no a/orphan_low.* beside it" in run.stderr
    assert "a/lone_low.glb: no a/lone_high.* beside it" in run.stderr
    assert "3 pairs" in run.stderr.splitlines()[-1] and "2 unpaired" in run.stderr.splitlines()[-1]
    assert sorted(output_files(out)) == ["a/Rock.glb", "a/Rock_normal.png", "a/lone_low.glb", "a/twin_high.ply.glb"]
    # The input failure is remembered (same bytes, same options); the pairing is decided again.
    again = batch(src, "-o", out, "--bake-maps", "--size", SIZE, "-q")
    assert again.by_path()["a/far_low.glb"]["cached"] is True and again.summary["tasks"] == 0
    assert again.by_path()["a/twin_low.glb"]["error"]["code"] == "pairing" and again.exit_code == 1


def test_config_suffixes_options_and_overrides(tmp_path):
    src = tmp_path / "src"
    _pair(src, "x", low="_lo", high="_hi")
    _pair(src / "big", "y", low="_lo", high="_hi")
    _pair(src, "z")  # _low / _high mean nothing with these suffixes: two plain assets
    (src / "tangentbake.toml").write_text(
        "[batch]\nbake_maps = true\njobs = 2\n"
        '[batch.bake_map]\nlow_suffix = "_lo"\nhigh_suffix = "_hi"\nmap_suffix = "_n"\nsize = 32\ndepth = 16\n'
        '[overrides]\n"big/**" = { size = "48x40" }\n'
    )
    out = tmp_path / "out"
    run = batch(src, "-o", out, "-q")
    assert run.exit_code == 0, run.records
    assert sorted(output_files(out)) == ["big/y.glb", "big/y_n.png", "x.glb", "x_n.png", "z_high.glb", "z_low.glb"]
    assert _png_size(out / "x_n.png") == (32, 32) and _png_size(out / "big/y_n.png") == (48, 40)
    assert out.joinpath("x_n.png").read_bytes()[24] == 16  # bit depth
    assert run.by_path()["big/y_lo.glb"]["options"]["size"] == [48, 40]
    # the command line beats [batch.bake_map], the overrides beat the command line
    sized = batch(src, "-o", tmp_path / "out2", "--size", 24, "-q")
    assert _png_size(tmp_path / "out2/x_n.png") == (24, 24) and _png_size(tmp_path / "out2/big/y_n.png") == (48, 40)
    assert sized.summary["pairs"] == 2


@pytest.mark.parametrize(
    "config, problem",
    [
        ('[batch.bake_map]\nlow_suffix = "_lo"\nhigh_suffix = "lo"\n', "one ends the other"),
        ("[batch.bake_map]\ndepth = 'float'\n", "--depth float: batch writes each map as a PNG"),
        ("[batch.bake_map]\nsamples = 3\n", "--samples 3: choose one of 1, 4, 9, 16"),
        ("[batch.bake_map]\nsise = 3\n", "unknown key 'batch.bake_map.sise'"),
        ('[overrides]\n"a/**" = { distance = "-1" }\n', 'overrides."a/**": --distance'),
        ("[batch]\nbake_maps = 1\n", "'batch.bake_maps' must be bool"),
    ],
)
def test_a_bad_map_configuration_is_a_usage_error_before_any_work(tmp_path, config, problem):
    src = tmp_path / "src"
    _pair(src, "x")
    (src / "tangentbake.toml").write_text("[batch]\nbake_maps = true\n" + config if "bake_maps" not in config else config)
    result = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "out")])
    assert result.exit_code == 2, result.stderr
    assert result.stderr.startswith(f"tangentbake: error: {src / 'tangentbake.toml'}: ") and problem in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args, problem",
    [
        (["--size", "0"], "--size '0': each side must be 1 to 65536 texels"),
        (["--distance", "far"], "--distance 'far'"),
    ],
)
def test_a_bad_map_option_is_refused_before_out_is_touched(tmp_path, args, problem):
    src = tmp_path / "src"
    _pair(src, "x")
    result = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "out"), "--bake-maps", *args])
    assert result.exit_code == 2 and problem in result.stderr and not (tmp_path / "out").exists()


def test_a_map_option_without_bake_maps_is_refused(tmp_path):
    src = tmp_path / "src"
    _pair(src, "x")
    result = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "out"), "--samples", "4"])
    assert result.exit_code == 2 and not (tmp_path / "out").exists()
    assert (
        result.stderr
        == "tangentbake: error: --samples is a bake-map option: it needs --bake-maps (or bake_maps = true in [batch])\n"
    )


def test_gltf_format_and_object_space(tmp_path):
    src = tmp_path / "src"
    _pair(src, "rock")
    gltf = batch(src, "-o", tmp_path / "gltf", "--bake-maps", "--size", SIZE, "--format", "gltf", "-q")
    assert gltf.exit_code == 0
    assert sorted(output_files(tmp_path / "gltf")) == ["rock.bin", "rock.gltf", "rock_normal.png"]
    tree = json.loads((tmp_path / "gltf/rock.gltf").read_text())
    assert tree["images"] == [{"name": "rock_normal", "uri": "rock_normal.png"}]
    # object space: the map alone (glTF's normalTexture is a tangent-space map; none to write it with)
    space = batch(src, "-o", tmp_path / "object", "--bake-maps", "--size", SIZE, "--space", "object", "-q")
    assert space.exit_code == 0 and space.by_path()["rock_low.glb"]["output"] == "rock_normal.png"
    assert sorted(output_files(tmp_path / "object")) == ["rock_normal.png"]
    folder = tmp_path / "hand"
    folder.mkdir()
    bake_map(src / "rock_low.glb", src / "rock_high.glb", folder / "m.png", BakeMapOptions(size=(SIZE, SIZE), space="object"))
    assert (tmp_path / "object/rock_normal.png").read_bytes() == (folder / "m.png").read_bytes()
    # DirectX green: the map alone too (a glTF normalTexture is OpenGL green)
    directx = batch(src, "-o", tmp_path / "directx", "--bake-maps", "--size", SIZE, "--green", "directx", "-q")
    assert directx.exit_code == 0 and sorted(output_files(tmp_path / "directx")) == ["rock_normal.png"]
    bake_map(src / "rock_low.glb", src / "rock_high.glb", folder / "d.png", BakeMapOptions(size=(SIZE, SIZE), green="directx"))
    assert (tmp_path / "directx/rock_normal.png").read_bytes() == (folder / "d.png").read_bytes()


def test_validate_checks_the_pairs_mesh(tree, tmp_path):
    run = batch(tree, "-o", tmp_path / "out", "--bake-maps", "--size", SIZE, "--validate", "-j", 2, "-q")
    assert run.exit_code == 0, run.records
    rock = run.by_path()["rocks/rock_low.glb"]
    assert rock["validation"]["errors"] == 0
    hand = _by_hand(tmp_path, tree / "rocks/rock_low.glb", tree / "rocks/rock_high.glb", "rock")
    assert (tmp_path / "out/rocks/rock.glb").read_bytes() == hand["rock.glb"]


def test_help_lists_the_map_options():
    result = CliRunner().invoke(main, ["batch", "--help"])
    assert result.exit_code == 0
    for option in ("--bake-maps", "--size", "--distance", "--samples", "--space", "--green", "--depth", "--dilate"):
        assert option in result.stdout, option


@pytest.mark.slow
def test_dask_run_equals_the_local_run(tree, tmp_path):
    import distributed  # the 'cluster' extra; the 'test' extra includes it (as tests/test_batch_cluster.py)

    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        remote = batch(
            tree, "-o", tmp_path / "dask", "--bake-maps", "--size", SIZE, "--scheduler", cluster.scheduler_address, "-q"
        )
    local = batch(tree, "-o", tmp_path / "local", "--bake-maps", "--size", SIZE, "-j", 2, "-q")
    assert remote.exit_code == local.exit_code == 0
    assert output_files(tmp_path / "dask") == output_files(tmp_path / "local")
    keep = ("path", "type", "status", "output", "files", "options", "counts", "input_hash", "high", "cage", "map")
    assert sorted(({k: r.get(k) for k in keep} for r in remote.records), key=lambda r: r["path"]) == sorted(
        ({k: r.get(k) for k in keep} for r in local.records), key=lambda r: r["path"]
    )
    assert batch(tree, "-o", tmp_path / "dask", "--bake-maps", "--size", SIZE, "-q").summary["tasks"] == 0


def test_a_low_whose_high_appears_becomes_a_pair_and_back(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    write_glb(src / "rock_low.glb", _low())
    out = tmp_path / "out"
    alone = batch(src, "-o", out, "--bake-maps", "--size", SIZE, "-q")
    assert alone.by_path()["rock_low.glb"]["unpaired"] and sorted(output_files(out)) == ["rock_low.glb"]
    write_glb(src / "rock_high.glb", _high())
    paired = batch(src, "-o", out, "--bake-maps", "--size", SIZE, "-q")
    assert paired.by_path()["rock_low.glb"]["type"] == "pair" and paired.by_path()["rock_low.glb"]["status"] == "ok"
    assert sorted(output_files(out)) == ["rock.glb", "rock_normal.png"]  # the plain NAME_low.glb is gone
    # Without --bake-maps both are plain assets again; the pair's outputs go with its entry.
    plain = batch(src, "-o", out, "-q")
    assert plain.with_status("ok") == ["rock_high.glb", "rock_low.glb"] and "pairs" not in plain.summary
    assert sorted(output_files(out)) == ["rock_high.glb", "rock_low.glb"]
    # and back: the HIGH's plain output is left as it is (not selected), the pair is baked again
    back = batch(src, "-o", out, "--bake-maps", "--size", SIZE, "-q")
    assert back.summary["unselected"] == 1 and back.with_status("ok") == ["rock_low.glb"]
    assert sorted(output_files(out)) == ["rock.glb", "rock_high.glb", "rock_normal.png"]
