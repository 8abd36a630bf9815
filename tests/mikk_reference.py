"""Run the MikkTSpace reference (npm `mikktspace`) on a mesh: per-corner glTF tangents.

The reference expects v-up texture coordinates; it is fed (u, 1 - v) of the glTF UVs, so its
sign is the glTF w directly (docs/conventions.md). Inputs are cast to float32, as the reference reads them.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = Path(__file__).resolve().parent / "tools" / "mikk_reference.mjs"


def reference_corner_tangents(positions, normals, uvs, faces) -> np.ndarray:
    """(m, 3, 4) float64 tangents the reference writes at every triangle corner."""
    node = shutil.which("node")
    if node is None or not (ROOT / "node_modules" / "mikktspace").is_dir():
        raise RuntimeError("the MikkTSpace reference is not installed: run `npm ci` in the project root")
    flat = np.asarray(faces).ravel()
    mikk_uv = np.stack([uvs[:, 0], 1.0 - uvs[:, 1]], axis=1)
    corners = np.concatenate([positions[flat], normals[flat], mikk_uv[flat]], axis=1).astype("<f4")
    with tempfile.TemporaryDirectory() as folder:
        source = Path(folder) / "in.f32"
        target = Path(folder) / "out.f32"
        source.write_bytes(corners.tobytes())
        subprocess.run([node, str(SCRIPT), str(source), str(target)], check=True, capture_output=True)
        out = np.frombuffer(target.read_bytes(), dtype="<f4").astype(np.float64)
    return out.reshape(len(flat) // 3, 3, 4)
