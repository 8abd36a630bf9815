"""validate walks maps in row bands: the report must not depend on how the rows are cut.

* Exact sums (validate/bands.py): the same bits whatever order and grouping the values come in.
* The whole report of a map (8-bit, 16-bit, float with NaN, two-channel, odd sizes, with a
  mesh's islands) is identical with the default bands, with bands of 2 rows, and in one band
  (the whole map at once), and identical whether step 3 goes through the histogram of 8-bit
  codes or texel by texel.
* An 8192 x 8192 map validates, and says the same as the 1024 x 1024 tile it repeats.
"""

from __future__ import annotations

import math

import normalmap_fixtures as F
import numpy as np
import pytest

from tangentbake import kernels
from tangentbake.validate import ValidateOptions, validate_file
from tangentbake.validate import bands as B
from tangentbake.validate import green as G
from tangentbake.validate import normalmap as N


def test_exact_sum_does_not_depend_on_grouping():
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.normal(size=50_000), rng.normal(size=1000) * 1e-9, [0.75, -0.75, 1e-30]])
    rng.shuffle(values)
    results = set()
    for cuts in ([], [1], [7, 300, 40_000], list(range(0, len(values), 997))):
        total = B.ExactSum(B.bound_exponent(np.abs(values).max()))
        for part in np.split(values, cuts):
            total.add(part)
        results.add(total.value)
    shuffled = B.ExactSum(B.bound_exponent(np.abs(values).max()))
    shuffled.add(values[::-1].copy())
    results.add(shuffled.value)
    assert len(results) == 1
    # and it is the sum: within the 2^-52-of-the-bound rounding of each value
    (value,) = results
    assert abs(value - math.fsum(values)) <= len(values) * 2.0 ** (B.bound_exponent(np.abs(values).max()) - 53)


@pytest.mark.parametrize("version", ["numpy", pytest.param("compiled", marks=pytest.mark.native)])
def test_weighted_tile_and_island_sums_agree_with_plain_sums(version, monkeypatch):
    rng = np.random.default_rng(4)
    values = rng.normal(size=2000)
    weights = rng.integers(1, 50, size=2000)
    plain, weighted = B.ExactSum(4), B.ExactSum(4)
    plain.add(np.repeat(values, weights))
    weighted.add(values, weights)
    assert plain.value == weighted.value
    # the green check's per-tile and per-island sums (clipped_sums, fed in bands of 6 rows) are
    # the ExactSum of the same clipped products over each tile and island
    if version == "compiled" and not kernels.available():
        pytest.fail("the compiled kernels are not built")
    clipped_sums = getattr(G.clipped_sums, version)
    a, b = rng.normal(size=(2, 37, 29))
    ok = rng.random((37, 29)) < 0.8
    labels = rng.integers(-1, 7, size=(37, 29))
    limit_a, limit_b, exponent = 1.5, 1.2, B.bound_exponent(1.5**2)
    tiles = np.zeros((5, 4, G.SUMS), dtype=np.int64)
    islands = np.zeros((7, G.SUMS), dtype=np.int64)
    whole = np.zeros(G.SUMS, dtype=np.int64)
    for y0 in range(0, 37, 6):
        rows = slice(y0, y0 + 6)
        band_tiles, band_islands = clipped_sums(a[rows], b[rows], ok[rows], limit_a, limit_b, exponent, 8, y0, labels[rows], 7)
        tiles[y0 // 8 : y0 // 8 + len(band_tiles)] += band_tiles
        islands += band_islands
        one, none = clipped_sums(a[rows], b[rows], ok[rows], limit_a, limit_b, exponent, 0, y0, None, 0)
        assert none is None and one.shape == (1, 1, G.SUMS)
        whole += one[0, 0]
    ca, cb = np.clip(a, -limit_a, limit_a), np.clip(b, -limit_b, limit_b)
    products = (ca * cb, ca * ca, cb * cb)

    def exact(where, k):
        one = B.ExactSum(exponent)
        one.add(products[k][where])
        return one.value

    def rebuilt(parts, k):
        return float(B.parts_total(float(parts[2 * k]), float(parts[2 * k + 1]), exponent))

    for k in range(3):
        assert rebuilt(whole, k) == exact(ok, k)
        for ty in range(5):
            for tx in range(4):
                cell = np.zeros_like(ok)
                cell[8 * ty : 8 * ty + 8, 8 * tx : 8 * tx + 8] = True
                assert rebuilt(tiles[ty, tx], k) == exact(ok & cell, k)
        for key in range(7):
            assert rebuilt(islands[key], k) == exact(ok & (labels == key), k)
    assert tiles[..., 6].sum() == whole[6] == ok.sum()
    assert [int(islands[key, 6]) for key in range(7)] == [int((ok & (labels == key)).sum()) for key in range(7)]
    with pytest.raises(IndexError):
        clipped_sums(a, b, ok, limit_a, limit_b, exponent, 8, 0, labels, 6)


def test_reduce_bands_combines_in_order_holds_a_bounded_window_and_raises_the_first_error(monkeypatch):
    import os
    import threading

    monkeypatch.setattr(B, "BAND_ROWS", 2)
    monkeypatch.setattr(B, "REDUCE_BANDS", 4)
    monkeypatch.setattr(os, "cpu_count", lambda: 3)  # threads on any machine (a 1-core one makes every band itself)
    height, width = 200, 7
    expected = list(B.bands(height, width))
    assert len(expected) > 4 * B.REDUCE_BANDS
    lock, counts, widest, combined = threading.Lock(), {"made": 0, "combined": 0}, [0], []

    def function(y0, y1):
        with lock:
            counts["made"] += 1
            widest[0] = max(widest[0], counts["made"] - counts["combined"])
        return y0, y1, threading.get_ident()

    def combine(result):
        combined.append(result)
        with lock:
            counts["combined"] += 1

    before = threading.active_count()
    B.reduce_bands(function, combine, height, width)
    assert [r[:2] for r in combined] == expected  # every band once, in band order
    assert 1 <= widest[0] <= B.REDUCE_BANDS  # never more made than the window past the last combined
    assert threading.get_ident() not in {r[2] for r in combined}  # made on the threads
    assert threading.active_count() == before  # none left behind

    def failing(y0, y1):
        if y0 in (30, 90):
            raise ValueError(f"band {y0}")
        return y0

    seen = []
    with pytest.raises(ValueError, match="band 30"):
        B.reduce_bands(failing, seen.append, height, width)
    before_error = [y0 for y0, _ in expected if y0 < 30]
    assert seen == before_error[: len(seen)]  # bands above the error only, in order (a group may be dropped whole)
    assert threading.active_count() == before

    # where no thread can be started, the calling thread makes every band, the same results
    def no_thread(self):
        raise RuntimeError("can't start new thread")

    monkeypatch.setattr(threading.Thread, "start", no_thread)
    alone = []
    B.reduce_bands(function, alone.append, height, width)
    assert [r[:2] for r in alone] == expected and {r[2] for r in alone} == {threading.get_ident()}


def _maps(folder):
    """Maps that take every path of the checks, with sizes that do not divide into bands."""
    n = F.normals_from_height(F.bumps(256, count=25, seed=8)[:203, :157])
    maps = {
        "8bit": F.write_image(folder / "a.png", F.encode(n)),
        "16bit": F.write_image(folder / "b.png", F.encode(n, bits=16)),
        "widened": F.write_image(folder / "c.png", F.encode(n).astype(np.uint16) * 257),
        "two_channel": F.write_image(folder / "d.png", F.encode(n)[..., :2]),
        "gamma": F.write_image(folder / "e.png", F.damage(F.encode(n), "srgb_decoded")),
        "object_space": F.write_image(folder / "f.png", F.encode(F.object_space_map(130)[:, :97])),
    }
    floats = n.astype(np.float32) * 2.0 - 1.0  # signed float data
    floats[5:9, 11:14] = np.nan
    maps["float"] = F.write_image(folder / "g.exr", floats)
    rects = [(0.05, 0.05, 0.45, 0.45), (0.55, 0.05, 0.95, 0.45), (0.05, 0.55, 0.45, 0.95), (0.55, 0.55, 0.95, 0.95)]
    positions, uvs, faces = F.island_quads(rects)
    image = F.write_image(folder / "islands.png", F.island_map(256, rects, ["gl", "gl", "dx", "gl"], padding=3))
    maps["gltf"] = F.write_gltf(folder, "quads", positions, uvs, faces, image)
    return maps


def _report(path) -> dict:
    files = validate_file(path, ValidateOptions(compare=())).as_dict()
    files.pop("seconds")
    return files


def test_report_does_not_depend_on_the_bands(tmp_path, monkeypatch):
    maps = _maps(tmp_path)
    default = {name: _report(path) for name, path in maps.items()}
    assert all(r["status"] == "checked" for r in default.values()), default
    assert default["gltf"]["images"][0]["islands"]["green_votes"] == {"gl": 3, "dx": 1}
    assert any(f["code"] == "NORMALMAP_NOT_FINITE" for f in default["float"]["findings"])
    assert any(f["code"] == "NORMALMAP_GAMMA_DECODED" for f in default["gamma"]["findings"])
    assert any(f["code"] == "NORMALMAP_OBJECT_SPACE" for f in default["object_space"]["findings"])
    for rows in (2, 4096):
        monkeypatch.setattr(B, "BAND_ROWS", rows)
        for name, path in maps.items():
            assert _report(path) == default[name], (rows, name)
    monkeypatch.setattr(B, "BAND_ROWS", None)
    monkeypatch.setattr(N, "_code_keys", lambda m: None)  # step 3 texel by texel, never by code
    for name, path in maps.items():
        assert _report(path) == default[name], ("by texel", name)


@pytest.mark.native
def test_report_is_the_same_with_the_numpy_kernels(tmp_path, monkeypatch):
    """The compiled passes (validate/native.py) and their numpy twins give the same report."""
    maps = _maps(tmp_path)
    monkeypatch.setenv("TANGENTBAKE_NATIVE", "1")
    assert kernels.available(), "the compiled kernels are not built"
    compiled = {name: _report(path) for name, path in maps.items()}
    monkeypatch.setenv("TANGENTBAKE_NATIVE", "0")
    assert not kernels.available()
    for name, path in maps.items():
        assert _report(path) == compiled[name], name
    # and the reports hold what the passes compute: the green verdict of each tangent-space map
    codes = {name: {f["code"] for f in report["findings"]} for name, report in compiled.items()}
    assert all("NORMALMAP_GREEN_CONVENTION" in codes[name] for name in ("8bit", "16bit", "widened", "two_channel"))


@pytest.mark.slow
def test_an_8192_map_validates_and_matches_its_tile(tmp_path):
    tile = F.encode(F.normals_from_height(F.fractal(1024, seed=7)))
    small = _report(F.write_image(tmp_path / "tile.png", tile))
    # 64 copies of a periodic tile: every fraction and mean of the texels is the tile's.
    big = _report(F.write_image(tmp_path / "big.tif", np.tile(tile, (8, 8, 1)), compression="none"))
    assert big["status"] == "checked" and big["counts"]["error"] == 0, big
    stats, reference = big["images"][0], small["images"][0]
    assert (stats["width"], stats["height"], stats["texels_checked"]) == (8192, 8192, 8192 * 8192)
    assert stats["green"]["verdict"] == reference["green"]["verdict"] == "gl"
    assert stats["unit"]["fraction"] == reference["unit"]["fraction"]
    assert stats["z"] == reference["z"]
    assert stats["clipped_fraction"] == reference["clipped_fraction"]
    # an order statistic: the rank 0.99 (n - 1) of 64 n texels falls on the tile's rank or the next
    assert abs(stats["p99_tilt_degrees"] - reference["p99_tilt_degrees"]) < 0.05
    assert sorted(f["code"] for f in big["findings"]) == sorted(f["code"] for f in small["findings"])


# --- maps too big to hold whole-level arrays: the same report, streamed ---------------------------


def test_select_is_the_partition(monkeypatch):
    """bands.select gives np.partition's k-th of each stream, whatever the band cut, through
    every narrowing: a tiny GATHER makes ties and zeros narrow down to all 64 bits."""
    monkeypatch.setattr(B, "GATHER", 3)
    rng = np.random.default_rng(5)
    a = np.abs(rng.normal(size=5000)) * np.exp2(rng.integers(-30, 30, size=5000))
    b = np.concatenate([np.full(3000, 0.25), np.zeros(500), rng.random(10), [np.nextafter(0.25, 1.0)] * 7])
    rng.shuffle(b)
    streams = (a, b)

    def walk(consume, combine):
        cuts = [np.array_split(s, 7) for s in streams]
        for parts in zip(*cuts):
            combine(consume(parts))

    ranks = [(0, 0), (0, 4999), (0, 2500), (1, 0), (1, 499), (1, 500), (1, 3509), (1, 3510), (1, 3516), (1, 1234)]
    found = B.select(walk, ranks)
    assert found == {(s, k): float(np.partition(streams[s], k)[k]) for s, k in ranks}
    assert B.select(walk, ranks, [B.top_counts(a), B.top_counts(b)]) == found


def test_percentile_from_order_statistics_is_numpys():
    """bands.percentile (and so _Weighted.percentile, which no longer repeats the values) gives
    np.percentile's bits from the two order statistics around the index."""
    rng = np.random.default_rng(6)
    for n in [1, 2, 3, 20, 21, 997, 4096, 100_003]:
        values = rng.random(n) * rng.choice([1e-3, 1.0, 7.0])
        ordered = np.sort(values)
        for q in (0, 5, 33.3, 50, 95, 99, 99.9, 100):
            assert B.percentile(lambda k: float(ordered[k]), n, q) == float(np.percentile(values, q)), (n, q)
            assert set(B.percentile_ranks(n, q)) <= {n - 1, *range(n)}
    distinct = np.sort(rng.random(300))
    weights = rng.integers(1, 40, size=300)
    weighted = N._Weighted(distinct, weights)
    for q in (50, 95):
        assert weighted.percentile(q) == float(np.percentile(np.repeat(distinct, weights), q))


def test_median_and_gathered_percentile_are_numpys_bits():
    """bands.median (green's median mip score, step 2's median length, the mip check's median
    angle) and Gathered.percentile select with np.partition instead of calling np.median and
    np.percentile (whose first call imports numpy.ma): the same bits (the median's of signed
    zeros and NaN too; a Gathered holds values >= +0)."""
    rng = np.random.default_rng(11)
    for n in [*range(1, 12), 100, 101, 4096, 4097]:
        for trial in range(8):
            values = rng.normal(size=n) * 10.0 ** int(rng.integers(-6, 6))
            if trial % 3 == 1:
                values = np.round(values, 1)
            if trial % 4 == 2:
                values = np.where(rng.random(n) < 0.5, 0.0, -0.0)  # only signed zeros
            if trial == 7:
                values[int(rng.integers(n))] = np.nan
            expected = np.float64(np.median(values)).tobytes()
            assert np.float64(B.median(values)).tobytes() == expected, (n, trial)
            assert np.float64(B.median(list(values))).tobytes() == expected, (n, trial)
            if trial == 7:
                continue
            values = np.abs(values)  # what a Gathered holds: | |n| - 1 | and tilt sines, >= +0
            for q in (0, 5, 50, 95, 99, 100):
                gathered = B.Gathered(n + 3)
                gathered.add(values[: n // 2])
                gathered.add(values[n // 2 :])
                got = np.float64(gathered.percentile(q)).tobytes()
                assert got == np.float64(np.percentile(values, q)).tobytes(), (n, trial, q)


def test_big_levels_are_read_in_chunks_with_the_same_values(tmp_path, monkeypatch):
    from tangentbake.io import images

    maps = _maps(tmp_path)
    whole = {name: images.read_stored(path, mips=True).levels for name, path in maps.items() if name != "gltf"}
    monkeypatch.setattr(images, "CHUNK_BYTES", 1000)  # a few rows at a time
    for name, levels in whole.items():
        chunked = images.read_stored(maps[name], mips=True).levels
        assert len(chunked) == len(levels) and all(
            x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True) for x, y in zip(chunked, levels)
        ), name


@pytest.mark.parametrize("native", [pytest.param("compiled", marks=pytest.mark.native), "numpy"])
def test_report_does_not_depend_on_streaming(tmp_path, monkeypatch, native):
    """With no room for any whole-level array (WHOLE_BYTES 0: every green level's blocks and next
    mip streamed, the order statistics of 16-bit and float maps selected in passes), selections
    narrowed to a few values (GATHER 5), 6-row bands and levels read a few rows at a time, every
    map's report is the same as with the defaults, with the compiled kernels and their twins."""
    from tangentbake.io import images

    if native == "compiled" and not kernels.available():
        pytest.fail("the compiled kernels are not built")
    monkeypatch.setenv("TANGENTBAKE_NATIVE", "1" if native == "compiled" else "0")
    maps = _maps(tmp_path)
    default = {name: _report(path) for name, path in maps.items()}
    streamed = {"levels": 0, "selections": 0}
    level, selection = G._streamed_level, B.select

    def counted(name, function):
        def run(*args, **kwargs):
            streamed[name] += 1
            return function(*args, **kwargs)

        return run

    monkeypatch.setattr(G, "_streamed_level", counted("levels", level))
    monkeypatch.setattr(B, "select", counted("selections", selection))
    monkeypatch.setattr(G, "select", B.select)
    for name, value in (("WHOLE_BYTES", 0), ("GATHER", 5), ("BAND_ROWS", 6)):
        monkeypatch.setattr(B, name, value)
    monkeypatch.setattr(images, "CHUNK_BYTES", 4096)
    for name, path in maps.items():
        assert _report(path) == default[name], name
    assert streamed["levels"] >= 4 * len(maps) - 4 and streamed["selections"] > streamed["levels"]


def _tall_map(folder):
    """A 4096 x 16384 map (2^26 texels, as many as 8192^2, for which the whole-array checks took
    2.0 GiB: docs/benchmarks.md) of a periodic 1024^2 tile, uncompressed so it is written fast;
    and the tile's own report."""
    tile = F.encode(F.normals_from_height(F.fractal(1024, seed=7)))
    small = _report(F.write_image(folder / "tile.png", tile))
    return F.write_image(folder / "tall.tif", np.tile(tile, (16, 4, 1)), compression="none"), small


# The child records its own peak (VmHWM, reset at exec): wait4's ru_maxrss would also count the
# forked copy of this test process's memory, which preexec_fn's fork makes before the exec.
LIMITED_CHILD = (
    "import atexit, runpy, sys\n"
    "def peak(target=sys.argv[1]):\n"
    "    status = open('/proc/self/status').read().split('VmHWM:')[1].split()[0]\n"
    "    open(target, 'w').write(status)\n"
    "atexit.register(peak)\n"
    "sys.argv = ['tangentbake', *sys.argv[2:]]\n"
    "runpy.run_module('tangentbake', run_name='__main__', alter_sys=True)\n"
)


def _validate_limited(path, limit: int, folder):
    """``tangentbake validate --json`` of ``path`` in a child process under an address-space limit
    of ``limit`` bytes: (exit code, stdout, stderr, the child's peak RSS in bytes)."""
    import resource
    import subprocess
    import sys

    peak = folder / "limited.peak"
    result = subprocess.run(
        [sys.executable, "-c", LIMITED_CHILD, str(peak), "validate", "--json", str(path)],
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_AS, (limit, limit)),
    )
    return result.returncode, result.stdout, result.stderr, int(peak.read_text()) * 1024


@pytest.mark.slow
def test_a_big_map_validates_in_bands_under_an_address_space_limit(tmp_path):
    """Under a 2 GiB address-space limit (the whole-array checks needed 2.0 GiB of RSS alone for
    as many texels), a 2^26-texel map validates, says what its tile says, and peaks at the
    stored 192 MiB plus the band-wise working set."""
    import json

    path, small = _tall_map(tmp_path)
    code, out, err, peak = _validate_limited(path, 2 << 30, tmp_path)
    assert code == 0, err
    report = json.loads(out)["files"][0]
    stats, reference = report["images"][0], small["images"][0]
    assert (stats["width"], stats["height"], stats["texels_checked"]) == (4096, 16384, 1 << 26)
    assert stats["green"]["verdict"] == reference["green"]["verdict"] == "gl"
    assert stats["unit"]["fraction"] == reference["unit"]["fraction"] and stats["z"] == reference["z"]
    assert sorted(f["code"] for f in report["findings"]) == sorted(f["code"] for f in small["findings"])
    # the band-wise working set: 640 MiB with the compiled kernels (measured 718 MiB in all);
    # their numpy twins hold more temporaries per band (measured 994 MiB in all where the
    # extension is absent), still far under the 2 GiB the whole-array checks needed
    working = (640 << 20) if kernels.available() else (960 << 20)
    assert peak <= (192 << 20) + working, peak / 2**20


@pytest.mark.slow
def test_a_map_that_cannot_fit_the_limit_is_refused_naming_the_memory(tmp_path):
    """Under a 1 GiB address-space limit the same map cannot be checked: exit 2, one line naming
    the file, the memory it needs and the limit, before any pixel is decoded (not an internal
    error halfway)."""
    import json

    from tangentbake.validate.image import memory_needed

    path, _ = _tall_map(tmp_path)
    code, out, err, peak = _validate_limited(path, 1 << 30, tmp_path)
    assert code == 2, (out, err)
    (problem,) = json.loads(out)["files"][0]["input_errors"]
    need = memory_needed(4096, 16384, 3, 1, False)
    assert problem.startswith(f"{path}: a 4096 x 16384 map with 3 channels needs about {need / 2**30:.2f} GiB of memory")
    assert "the address-space limit of 1.00 GiB" in problem and "nothing was decoded" in problem
    assert "internal error" not in err and "Traceback" not in err
    assert peak < (192 << 20), peak / 2**20  # the pixels were never decoded
