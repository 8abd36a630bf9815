"""Regenerate the preview goldens in fixtures/golden/preview/ (one small PNG per debug view).

    python tests/tools/make_preview_goldens.py

Run it only after a deliberate change to the rasterizer, the shading or the scene defaults, and
look at every image before committing it: the test compares against these within a tolerance
(tests/test_preview_golden.py), so a golden regenerated from a bug makes the bug the truth.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tangentbake.preview import render_preview  # noqa: E402
from tangentbake.preview.scene import PreviewOptions  # noqa: E402
from tangentbake.preview.shading import MODES  # noqa: E402

GOLDEN = ROOT / "fixtures" / "golden" / "preview"
# The Cube has supplied tangents with both handednesses and a base-colour texture; the
# AnisotropyRotationTest adds instancing, several materials and an embedded normal map.
CASES = [("Cube/Cube.gltf", "cube", mode) for mode in MODES] + [
    ("AnisotropyRotationTest/AnisotropyRotationTest.glb", "aniso", "shaded"),
    ("Avocado/Avocado.gltf", "avocado", "shaded"),
]
SIZE = (64, 64)


def golden_path(name: str, mode: str) -> Path:
    return GOLDEN / f"{name}-{mode}.png"


def render(source: str, mode: str, out: Path) -> None:
    render_preview(ROOT / "fixtures" / source, out, PreviewOptions(size=SIZE, mode=mode, tile=32))


def main() -> None:
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for source, name, mode in CASES:
        render(source, mode, golden_path(name, mode))
        print(golden_path(name, mode).relative_to(ROOT))


if __name__ == "__main__":
    main()
