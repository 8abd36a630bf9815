"""Make fixtures/KTX2/: a 256 x 256 tangent-space normal map and its KTX2 (UASTC) encoding.

    python tests/tools/make_ktx2_fixture.py

Needs numpy, Pillow and alktx2 (a Basis Universal encoder) in the interpreter it runs with; none
of them is a dependency of tangentbake or of its tests, which only read the files written here.

1. ``Avocado_normal_256.png``: fixtures/Avocado/Avocado_normal.png reduced 8x: each 8 x 8 block of
   decoded normals (n = 2 c / 255 - 1) summed, renormalized and encoded again as
   round((n + 1) / 2 * 255), so it is a unit-length map like its source.
2. ``Avocado_normal_256_uastc.ktx2``: that PNG through the Basis Universal encoder as UASTC LDR
   4x4 (quality 100, effort 3), linear (no sRGB transfer: a normal map is data), one mip level,
   no alpha, Zstandard supercompression level 9.
"""

from __future__ import annotations

from pathlib import Path

import alktx2
import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]
SOURCE = ROOT / "fixtures" / "Avocado" / "Avocado_normal.png"
OUT = ROOT / "fixtures" / "KTX2"
FACTOR = 8


def reduced_map() -> np.ndarray:
    codes = np.asarray(Image.open(SOURCE).convert("RGB")).astype(np.float64)
    n = 2.0 * codes / 255.0 - 1.0
    h, w = n.shape[0] // FACTOR, n.shape[1] // FACTOR
    summed = n[: h * FACTOR, : w * FACTOR].reshape(h, FACTOR, w, FACTOR, 3).sum(axis=(1, 3))
    summed /= np.sqrt((summed * summed).sum(axis=-1, keepdims=True))
    return np.clip(np.rint((summed + 1.0) * 0.5 * 255.0), 0, 255).astype(np.uint8)


def main() -> None:
    OUT.mkdir(exist_ok=True)
    png = OUT / "Avocado_normal_256.png"
    Image.fromarray(reduced_map(), "RGB").save(png, optimize=True)
    alktx2.encode_image_to_ktx2(
        str(png),
        str(OUT / "Avocado_normal_256_uastc.ktx2"),
        codec="uastc",
        quality=100,
        effort=3,
        srgb=False,
        linear=True,
        mipmaps=False,
        check_for_alpha=True,
        zstd_supercompression_level=9,
    )


if __name__ == "__main__":
    main()
