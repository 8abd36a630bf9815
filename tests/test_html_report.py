"""batch --html and tangentbake.report.html, checked in a headless Chromium (Debian's chromium and
chromium-driver, driven by Selenium; .ci/run installs them).

A real report of a small tree (a good glTF, a good GLB, a glTF whose stored w is flipped, which
--validate fails, and a truncated GLB) is opened from file://: no console message at warning
level or above, no request that is not file://, every image decodes, the filters and the sort
change the rows, the sort buttons work from the keyboard; its preview files are the bytes
render_preview writes by hand, and a second run renders nothing again. A synthetic 1,000-asset
report has all its rows, filters and sorts them, and fetches only the thumbnails near the
screen (lazy loading). Its speed is measured in tests/bench/bench_html.py, not here.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from helpers import FIXTURES

from tangentbake.preview.run import heat_legend
from tangentbake.report.html import render_html, tally, validate_records, write_html

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
BROWSER_FLAGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--window-size=1280,1000",
)


def start_browser(profile: Path):
    """Headless Chromium with a fresh profile, logging the console."""
    if not (Path(CHROMIUM).is_file() and Path(CHROMEDRIVER).is_file()):
        raise RuntimeError("these tests need Debian's chromium and chromium-driver: apt-get install -y chromium chromium-driver")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*BROWSER_FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    # the performance log carries the DevTools Network events: every request the page makes,
    # file:// ones included (Resource Timing leaves those out)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


@pytest.fixture(scope="module")
def browser():
    profile = Path(tempfile.mkdtemp(prefix="chromium-profile-"))
    driver = start_browser(profile)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def open_page(driver, page: Path) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get_log("performance")  # drop the requests of earlier pages
    driver.get(page.resolve().as_uri())
    WebDriverWait(driver, 30).until(lambda d: d.execute_script("return document.documentElement.dataset.ready === '1'"))


def visible_paths(driver) -> list[str]:
    return driver.execute_script(
        "return Array.from(document.querySelectorAll('#asset-table tbody tr')).filter(r => !r.hidden).map(r => r.dataset.path)"
    )


def set_control(driver, element_id: str, value: str) -> None:
    """Set a filter control as a user would: a select by its option, a text box by typing."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    element = driver.find_element(By.ID, element_id)
    if element.tag_name == "select":
        Select(element).select_by_value(value)
    else:
        element.clear()
        element.send_keys(value)


def reset(driver) -> None:
    from selenium.webdriver.common.by import By

    driver.find_element(By.ID, "f-reset").click()


def console_problems(driver) -> list:
    return [entry for entry in driver.get_log("browser") if entry["level"] in ("WARNING", "SEVERE")]


def requested(driver) -> list[str]:
    """The URL of every request since the last call (DevTools Network.requestWillBeSent)."""
    urls = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message.get("method") == "Network.requestWillBeSent":
            urls.append(message["params"]["request"]["url"])
    return urls


# ------------------------------------------------------------------------------ a real batch


@pytest.fixture(scope="module")
def real_report(tmp_path_factory):
    root = tmp_path_factory.mktemp("html-real")
    src = root / "src"
    src.mkdir()
    shutil.copytree(FIXTURES / "Avocado", src / "good" / "Avocado")
    shutil.copy(FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb", src / "good" / "NormalTangentTest.glb")
    shutil.copytree(FIXTURES / "Cube", src / "flipped" / "Cube")  # its stored w disagrees with its UVs
    (src / "damaged").mkdir()
    (src / "damaged" / "broken.glb").write_bytes((FIXTURES / "NormalTangentTest" / "NormalTangentTest.glb").read_bytes()[:300])
    page = root / "report" / "index.html"
    page.parent.mkdir()
    args = [sys.executable, "-m", "tangentbake", "batch", str(src), "-o", str(root / "out"), "--validate", "-j", "2"]
    args += ["--html", str(page), "--preview-size", "64", "--report", str(root / "report" / "records.json")]
    done = subprocess.run(args, capture_output=True, text=True)
    assert done.returncode == 1, done.stderr  # two files fail
    failures = [line for line in done.stderr.splitlines() if "tangentbake: error" in line]
    assert len(failures) == 2 and "Traceback" not in done.stderr  # the two failed files' lines, nothing else
    assert all(line.split("tangentbake: error: ")[1].startswith(str(src)) for line in failures), failures
    return {"root": root, "page": page, "args": args, "stderr": done.stderr}


PATHS = ["damaged/broken.glb", "flipped/Cube/Cube.gltf", "good/Avocado/Avocado.gltf", "good/NormalTangentTest.glb"]


def test_real_report_opens_offline_with_every_image(browser, real_report):
    page = real_report["page"]
    open_page(browser, page)
    assert visible_paths(browser) == PATHS
    statuses = browser.execute_script(
        "return Array.from(document.querySelectorAll('#asset-table tbody tr')).map(r => r.dataset.status)"
    )
    assert statuses == ["failed", "failed", "ok", "ok"]
    images = browser.execute_script("return Array.from(document.images).map(i => i.getAttribute('src'))")
    # preview + heat map for the three renderable assets, normal maps for the two that have one
    assert len(images) == 3 + 3 + 2
    assert all(src.startswith("index_files/") and (page.parent / src).is_file() for src in images)
    assert browser.execute_script("return Array.from(document.images).every(i => i.loading === 'lazy' && i.alt.length > 10)")
    for k in range(len(images)):  # scroll each into view: lazy images load only near the screen
        browser.execute_script("document.images[arguments[0]].scrollIntoView()", k)
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(browser, 30).until(lambda d: d.execute_script("return Array.from(document.images).every(i => i.complete)"))
    widths = browser.execute_script("return Array.from(document.images).map(i => i.naturalWidth)")
    assert all(w > 0 for w in widths), widths
    urls = requested(browser)
    assert len(urls) == 1 + len(images) and all(url.startswith("file://") for url in urls), urls
    assert console_problems(browser) == []


def test_real_report_names_no_outside_address(real_report):
    text = real_report["page"].read_text(encoding="utf-8")
    addresses = re.findall(r'(?:src|href)="([^"]*)"', text)
    assert addresses and all(a.startswith(("index_files/", "#")) for a in addresses), addresses
    # the SVG namespace is the only absolute URL, and it is never fetched
    assert set(re.findall(r"https?://[^\s\"'<>]+", text)) == {"http://www.w3.org/2000/svg"}
    assert "default-src 'none'" in text and "@import" not in text and "url(http" not in text


def test_real_report_filters_and_sorts(browser, real_report):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    open_page(browser, real_report["page"])
    set_control(browser, "f-status", "failed")
    assert visible_paths(browser) == ["damaged/broken.glb", "flipped/Cube/Cube.gltf"]
    assert browser.find_element(By.ID, "shown").text == "Showing 2 of 4 assets"
    reset(browser)
    set_control(browser, "f-code", "TANGENT_SIGN_MISMATCH")
    assert visible_paths(browser) == ["flipped/Cube/Cube.gltf"]
    reset(browser)
    set_control(browser, "f-code", "input")
    assert visible_paths(browser) == ["damaged/broken.glb"]
    reset(browser)
    set_control(browser, "f-verify", "failed")  # the flipped w: 90 degrees off on every pixel
    assert visible_paths(browser) == ["flipped/Cube/Cube.gltf"]
    reset(browser)
    set_control(browser, "f-verify", "none")  # nothing could be drawn of the damaged file
    assert visible_paths(browser) == ["damaged/broken.glb"]
    reset(browser)
    set_control(browser, "f-text", "AVOCADO")
    assert visible_paths(browser) == ["good/Avocado/Avocado.gltf"]
    reset(browser)
    assert visible_paths(browser) == PATHS
    # sort by verify p99 from the keyboard: focus the column's button, Enter, Enter again
    button = browser.find_element(By.CSS_SELECTOR, "button[data-key=p99]")
    button.send_keys(Keys.ENTER)
    p99 = browser.execute_script("return Array.from(document.querySelectorAll('#asset-table tbody tr')).map(r => r.dataset.p99)")
    assert p99[0] == "" and [float(v) for v in p99[1:]] == sorted(float(v) for v in p99[1:])
    assert visible_paths(browser)[-1] == "flipped/Cube/Cube.gltf"
    assert button.find_element(By.XPATH, "..").get_attribute("aria-sort") == "ascending"
    button.send_keys(Keys.ENTER)
    assert visible_paths(browser)[0] == "flipped/Cube/Cube.gltf"
    assert button.find_element(By.XPATH, "..").get_attribute("aria-sort") == "descending"
    browser.find_element(By.CSS_SELECTOR, "button[data-key=status]").click()
    assert visible_paths(browser) == PATHS  # failed < ok, then by path
    assert console_problems(browser) == []


def test_real_report_counts_and_verdicts(real_report):
    from tangentbake.report.html import records_from_ndjson

    records, summary = records_from_ndjson((real_report["page"].parent / "records.json").read_text(encoding="utf-8"))
    counts = tally(records)
    assert counts["status"] == {"failed": 2, "ok": 2}
    codes = {(c["code"], c["severity"]): c["assets"] for c in counts["codes"]}
    assert codes[("input", "failure")] == 1 and codes[("validation", "failure")] == 1
    assert codes[("TANGENT_SIGN_MISMATCH", "error")] == 1
    folder = real_report["page"].parent / "index_files"
    sidecars = {json.loads(p.read_text())["path"]: json.loads(p.read_text()) for p in folder.glob("*.json")}
    assert set(sidecars) == set(PATHS)
    assert sidecars["flipped/Cube/Cube.gltf"]["verify"]["passed"] is False
    assert sidecars["flipped/Cube/Cube.gltf"]["verify"]["p99"] == pytest.approx(90.0, abs=0.5)
    assert sidecars["good/Avocado/Avocado.gltf"]["verify"]["passed"] is True
    assert "truncated GLB" in sidecars["damaged/broken.glb"]["error"]
    assert "preview" not in sidecars["damaged/broken.glb"]
    # the numbers of the page are the records'
    text = real_report["page"].read_text(encoding="utf-8")
    assert f"exit code {summary['exit_code']}" in text and "verify: 2 passed, 1 failed" in text


def test_preview_files_are_render_preview_bytes(real_report, tmp_path):
    from tangentbake.preview.options import PreviewOptions
    from tangentbake.preview.run import render_preview

    folder = real_report["page"].parent / "index_files"
    info = next(
        json.loads(p.read_text()) for p in folder.glob("*.json") if json.loads(p.read_text())["path"].endswith("Avocado.gltf")
    )
    # an ok asset is drawn from its baked output
    render_preview(
        real_report["root"] / "out" / "good" / "Avocado" / "Avocado.glb",
        tmp_path / "a.png",
        PreviewOptions(size=(64, 64)),
        verify=True,
    )
    assert (folder / info["preview"]).read_bytes() == (tmp_path / "a.png").read_bytes()
    assert (folder / info["heat"]).read_bytes() == (tmp_path / "a-heat.png").read_bytes()
    assert info["sizes"] == {"preview": [64, 64], "heat": [64, 64 + heat_legend(64, [("MAP", 1.0)]).shape[0]], "normal": [64, 64]}


def test_second_run_renders_nothing_and_keeps_the_files(real_report):
    folder = real_report["page"].parent / "index_files"
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.iterdir()}
    done = subprocess.run(real_report["args"], capture_output=True, text=True)
    assert done.returncode == 1
    assert "rendering" in real_report["stderr"] and "rendering" not in done.stderr
    after = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.iterdir()}
    assert after == before


def test_preview_size_needs_html(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "tangentbake", "batch", str(FIXTURES / "Cube"), "-o", str(tmp_path / "o"), "--preview-size", "32"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and done.stderr.strip().endswith("--preview-size is an --html option: it needs --html FILE.html")
    assert not (tmp_path / "o").exists()
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "tangentbake",
            "batch",
            str(FIXTURES / "Cube"),
            "-o",
            str(tmp_path / "o"),
            "--html",
            str(tmp_path / "no" / "r.html"),
        ],
        capture_output=True,
        text=True,
    )
    # the HTML report's folder is created, as OUT_DIR is
    assert done.returncode == 0 and (tmp_path / "no" / "r.html").stat().st_size > 0, done.stderr


# ------------------------------------------------------------------------------ 1,000 assets

CODES = ("NORMALMAP_NOT_UNIT", "NORMALMAP_PADDING_SHORT", "TANGENT_SIGN_MISMATCH", "GREEN_CONVENTION_MISMATCH")


def synthetic_report(folder: Path, count: int = 1000) -> tuple[Path, list, dict]:
    """A report of ``count`` made-up records, each with three distinct 8x8 thumbnails."""
    from tangentbake.io.images import AtomicOutputs

    rng = np.random.default_rng(7)
    files = folder / "big_files"
    files.mkdir(parents=True)
    probe = folder / "probe.png"
    outputs = AtomicOutputs()
    outputs.add(probe, np.full((8, 8, 3), 128, dtype=np.uint8))
    outputs.commit()
    png = probe.read_bytes()
    records, assets = [], {}
    for k in range(count):
        path = f"set{k % 7}/asset{k:04d}.glb"
        failed = k % 9 == 0
        findings = [
            {"code": CODES[j], "severity": "error" if j == 2 else "warning", "message": f"finding {j} of {k}", "location": {}}
            for j in range(len(CODES))
            if rng.random() < 0.2
        ]
        errors = sum(1 for f in findings if f["severity"] == "error")
        records.append(
            {
                "type": "file",
                "path": path,
                "status": "failed" if failed else ("skipped" if k % 5 == 0 else "ok"),
                "output": path,
                "error": {"code": "input", "message": f"{path}: broken"} if failed else None,
                "validation": {"errors": errors, "warnings": len(findings) - errors, "findings": findings},
            }
        )
        entry = {"verify": {"passed": k % 4 != 0, "p99": round(float(rng.random() * 3), 3), "primitives": []}, "sizes": {}}
        for role in ("preview", "heat", "normal"):
            name = f"{k:04d}.{role}.png"
            (files / name).write_bytes(png)
            entry[role] = f"big_files/{name}"
            entry["sizes"][role] = [8, 8]
        assets[path] = entry
    page = write_html(folder / "big.html", records, {"type": "summary", "files": count, "exit_code": 1}, assets=assets)
    return page, records, assets


def test_thousand_assets_filter_and_sort(browser, tmp_path):
    from selenium.webdriver.common.by import By

    page, records, assets = synthetic_report(tmp_path)
    open_page(browser, page)
    assert len(visible_paths(browser)) == 1000
    assert browser.execute_script("return document.querySelectorAll('#asset-table tbody tr').length") == 1000
    # only the thumbnails near the screen are fetched: lazy loading works at this size
    fetched = [u for u in requested(browser) if u.endswith(".png")]
    assert 0 < len(fetched) < 300, len(fetched)
    want = sorted(r["path"] for r in records if any(f["code"] == "TANGENT_SIGN_MISMATCH" for f in r["validation"]["findings"]))
    set_control(browser, "f-code", "TANGENT_SIGN_MISMATCH")
    assert sorted(visible_paths(browser)) == want and 50 < len(want) < 950
    set_control(browser, "f-status", "failed")
    assert sorted(visible_paths(browser)) == sorted(
        p for p in want if next(r for r in records if r["path"] == p)["status"] == "failed"
    )
    reset(browser)
    set_control(browser, "f-text", "set3/")
    assert visible_paths(browser) == sorted(r["path"] for r in records if r["path"].startswith("set3/"))
    reset(browser)
    browser.find_element(By.CSS_SELECTOR, "button[data-key=warnings]").click()
    browser.find_element(By.CSS_SELECTOR, "button[data-key=warnings]").click()  # descending
    by_warnings = sorted(records, key=lambda r: (-r["validation"]["warnings"], r["path"]))
    assert visible_paths(browser) == [r["path"] for r in by_warnings]
    set_control(browser, "f-verify", "failed")
    assert visible_paths(browser) == [r["path"] for r in by_warnings if not assets[r["path"]]["verify"]["passed"]]
    assert console_problems(browser) == []


# ------------------------------------------------------------------------------ the writer alone


def test_page_bytes_depend_only_on_the_records(tmp_path):
    records = [
        {"type": "file", "path": "b.glb", "status": "ok", "error": None},
        {"type": "file", "path": "a.glb", "status": "failed", "error": {"code": "input", "message": 'a.glb: <bad> & "odd"'}},
    ]
    one = write_html(tmp_path / "one.html", records, {"exit_code": 1}).read_bytes()
    two = write_html(tmp_path / "two.html", list(reversed(records)), {"exit_code": 1}).read_bytes()
    assert one == two
    text = one.decode("utf-8")
    assert "a.glb: &lt;bad&gt; &amp; &quot;odd&quot;" in text and "<bad>" not in text
    assert text.index('data-path="a.glb"') < text.index('data-path="b.glb"')
    assert not list(tmp_path.glob(".*.tmp"))


def test_validate_records_shape():
    report = {
        "summary": {"files": 2, "errors": 1, "exit_code": 1},
        "files": [
            {
                "path": "m.glb",
                "counts": {"error": 1, "warning": 1, "info": 3},
                "input_errors": [],
                "findings": [
                    {"code": "TANGENT_SIGN_MISMATCH", "severity": "error", "message": "w", "location": {}},
                    {"code": "NORMALMAP_NOT_UNIT", "severity": "warning", "message": "u", "location": {}},
                    {"code": "TANGENT_METHOD_AGREES", "severity": "info", "message": "i", "location": {}},
                ],
            },
            {
                "path": "bad.png",
                "counts": {"error": 0, "warning": 0, "info": 0},
                "input_errors": ["bad.png: truncated"],
                "findings": [],
            },
        ],
    }
    records, summary = validate_records(report)
    assert [(r["path"], r["status"]) for r in records] == [("m.glb", "failed"), ("bad.png", "failed")]
    assert records[0]["validation"] == {
        "errors": 1,
        "warnings": 1,
        "infos": 3,
        "findings": report["files"][0]["findings"][:2],
    }
    assert records[1]["error"] == {"code": "input", "message": "bad.png: truncated"}
    assert summary == {"files": 2, "errors": 1, "exit_code": 1, "type": "summary"}
    text = render_html(records, summary, title="tangentbake validate report")
    assert "<h1>tangentbake validate report</h1>" in text and "TANGENT_METHOD_AGREES" not in text


def test_heat_legend_labels_in_degrees():
    from tangentbake.preview.run import _text_mask

    strip = heat_legend(256, [("MAP", 1.0), ("PROBE", 10.0)])
    assert strip.dtype == np.uint8 and strip.shape[1] == 256
    white = np.all(strip == 255, axis=2)
    # every label is somewhere in its row, as drawn by the font: find "0.5°" of the MAP row
    mask = _text_mask("0.5°")
    rows, cols = mask.shape
    found = any(
        np.array_equal(white[top : top + rows, left : left + cols], mask)
        for top in range(strip.shape[0] - rows + 1)
        for left in range(strip.shape[1] - cols + 1)
    )
    assert found
    for label in ("20°", "15°", "2°"):
        m = _text_mask(label)
        assert any(
            np.array_equal(white[t : t + 5, left : left + m.shape[1]], m)
            for t in range(strip.shape[0] - 4)
            for left in range(strip.shape[1] - m.shape[1] + 1)
        ), label
    # the ramp row: blue at its left end, red at its right end
    bar = strip[3]
    coloured = np.flatnonzero(bar.any(axis=1))
    assert tuple(bar[coloured[0]]) == (0, 0, 153) and tuple(bar[coloured[-1]]) == (255, 0, 0)
    assert np.array_equal(heat_legend(256, [("MAP", 1.0), ("PROBE", 10.0)]), strip)
