"""One URI rule for the glTF reader and batch's dependency hashing (tangentbake/gltf/uris.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tangentbake.batch.hashing import dependencies
from tangentbake.gltf.uris import UriRefused, relative_uri_path


@pytest.mark.parametrize(
    "uri, path",
    [
        ("a.bin", "a.bin"),
        ("Box%20With%20Spaces.bin", "Box With Spaces.bin"),
        ("sub/../c.png", "c.png"),
        ("./d/e.png", "d/e.png"),
        ("d\\e.png", "d/e.png"),
        ("d//e.png", "d/e.png"),
    ],
)
def test_relative_paths(uri, path):
    assert relative_uri_path(uri) == path


@pytest.mark.parametrize(
    "uri",
    [
        "../x.bin",
        "%2e%2e/x.bin",
        "..\\x.bin",
        "a/../../x.bin",
        "/etc/hostname",
        "file:///x",
        "http://h/x",
        "C:\\x.bin",
        "//server/x",
        "a\u0000b",
        "line\nbreak",
        "",
        ".",
        7,
        None,
    ],
)
def test_refused(uri):
    with pytest.raises(UriRefused):
        relative_uri_path(uri)


def test_batch_dependencies_follow_the_reader_rule_without_numpy(tmp_path):
    tree = {
        "asset": {"version": "2.0"},
        "buffers": [{"uri": "sub/../data%20file.bin", "byteLength": 4}],
        "images": [
            {"uri": "../outside.png"},
            {"uri": "tex/a.png"},
            {"uri": "data:image/png;base64,AAAA"},
            {"uri": "http://h/x.png"},
        ],
    }
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "model.gltf").write_text(json.dumps(tree))
    assert dependencies(str(tmp_path), "m/model.gltf") == ["m/data file.bin", "m/tex/a.png"]
    code = (
        "import sys, tangentbake.batch.hashing as h; h.dependencies(sys.argv[1], 'm/model.gltf'); print('numpy' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "False", done.stderr
