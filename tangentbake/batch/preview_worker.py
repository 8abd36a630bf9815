"""The worker's side of ``batch --html`` (previews.py plans the tasks and collects the files):
one asset's preview, its --verify heat map and its normal map's thumbnail, written beside the
report. Kept apart from previews.py, which starts the pool, so the worker imports nothing that
imports it back."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from ..formats import is_gltf

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def _thumbnail(pixels, size: int):
    """Box-filtered to at most ``size`` on its longer side (whole-texel blocks), uint8 RGB."""
    import numpy as np

    h, w = pixels.shape[:2]
    factor = max(1, -(-max(h, w) // size))
    h2, w2 = max(1, h // factor), max(1, w // factor)
    block = np.asarray(pixels[: h2 * factor, : w2 * factor, :3], dtype=np.float64)
    if factor > 1:
        block = block.reshape(h2, factor, w2, factor, block.shape[2]).mean(axis=(1, 3))
    return np.round(255.0 * np.clip(block, 0.0, 1.0)).astype(np.uint8)


def _normal_pixels(path: Path):
    """The pixels of the first normalTexture a glTF's materials name (or of an image file), or None."""
    from ..preview import images as io

    if path.suffix.lower() in IMAGE_SUFFIXES:
        return io.read_image(path)
    if not is_gltf(path):
        return None
    from .. import ingest
    from ..gltf.material import NORMAL_SLOT, materials, texture_info
    from ..preview.scene import _TextureLoader

    document = ingest.load(path).gltf
    if document is None:
        return None
    images: dict = {}
    for material in materials(document):
        info = texture_info(material, NORMAL_SLOT)
        texture = _TextureLoader(document, images).texture(info, False, "normalTexture") if info else None
        if texture is not None:
            return images[texture[0]]
    return None


def preview_task(task: dict) -> dict:
    """One asset's preview files (run in a batch worker); never raises for a problem with the file."""
    from ..errors import TangentbakeError
    from ..io.images import AtomicOutputs
    from ..preview import images as io
    from ..preview.options import PreviewOptions
    from ..preview.run import render_preview

    started = time.perf_counter()
    folder, stem, size = Path(task["folder"]), task["stem"], int(task["size"])
    drawn = Path(task["source"])
    info = {"path": task["relative"], "drawn": drawn.name, "error": None, "verify": None}
    try:
        if drawn.suffix.lower() not in IMAGE_SUFFIXES:
            summary = render_preview(drawn, folder / f"{stem}.preview.png", PreviewOptions(size=(size, size)), verify=True)
            verify = summary["verify"]
            info["preview"], info["heat"] = f"{stem}.preview.png", f"{stem}.preview-heat.png"
            heat = io.read_image(folder / info["heat"])
            info["sizes"] = {"preview": [size, size], "heat": [int(heat.shape[1]), int(heat.shape[0])]}
            info["verify"] = {
                "passed": verify["passed"],
                "p99": round(verify["p99"], 3),
                "max": round(verify["max"], 3),
                "scale": verify["heat_map_scale"],
                "primitives": [
                    {
                        "primitive": p["primitive"],
                        "judged": p["judged"],
                        "passed": p["passed"],
                        "p99": round(p.get("p99", 0.0), 3),
                    }
                    for p in verify["primitives"]
                ],
            }
        pixels = _normal_pixels(drawn)
        if pixels is not None:
            outputs = AtomicOutputs()
            thumbnail = _thumbnail(pixels, size)
            outputs.add(folder / f"{stem}.normal.png", thumbnail)
            info.setdefault("sizes", {})["normal"] = [int(thumbnail.shape[1]), int(thumbnail.shape[0])]
            outputs.commit()
            info["normal"] = f"{stem}.normal.png"
    except TangentbakeError as error:
        info["error"] = str(error).splitlines()[0] if str(error) else type(error).__name__
    except Exception as error:  # noqa: BLE001 - one asset's preview must not end the report
        info["error"] = f"internal error {type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"
    sidecar = folder / f"{stem}.json"
    temporary = sidecar.with_name(f".{sidecar.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(info, sort_keys=True), encoding="utf-8")
    os.replace(temporary, sidecar)  # last: its presence says the files are complete
    return {"status": "ok", "error": None, "seconds": round(time.perf_counter() - started, 6), "recycle": False}
