"""Formats only pymeshlab reads: what MeshLab's reader drops is named in the summary's `lost`
list instead of being recomputed in silence."""

from __future__ import annotations

from scene_checks import bake


def _collada(path, normals: bool, uv_sets: int, tangents: bool):
    """A one-quad COLLADA file (two triangles) with the inputs asked for."""
    sources, inputs, offset, p = [], [], 1, []
    if normals:
        sources.append(
            '<source id="n"><float_array id="n-a" count="3">0 0 1</float_array><technique_common>'
            '<accessor source="#n-a" count="1" stride="3"><param name="X" type="float"/><param name="Y" type="float"/>'
            '<param name="Z" type="float"/></accessor></technique_common></source>'
        )
        inputs.append(f'<input semantic="NORMAL" source="#n" offset="{offset}"/>')
        offset += 1
    for k in range(uv_sets):
        sources.append(
            f'<source id="uv{k}"><float_array id="uv{k}-a" count="8">0 0 1 0 1 1 0 1</float_array><technique_common>'
            f'<accessor source="#uv{k}-a" count="4" stride="2"><param name="S" type="float"/><param name="T" type="float"/>'
            "</accessor></technique_common></source>"
        )
        inputs.append(f'<input semantic="TEXCOORD" source="#uv{k}" offset="{offset}" set="{k}"/>')
        offset += 1
    if tangents:
        sources.append(
            '<source id="t"><float_array id="t-a" count="3">1 0 0</float_array><technique_common>'
            '<accessor source="#t-a" count="1" stride="3"><param name="X" type="float"/><param name="Y" type="float"/>'
            '<param name="Z" type="float"/></accessor></technique_common></source>'
        )
        inputs.append(f'<input semantic="TEXTANGENT" source="#t" offset="{offset}" set="0"/>')
        offset += 1
    for corner in (0, 1, 2, 0, 2, 3):
        p.append(str(corner))
        if normals:
            p.append("0")
        p.extend([str(corner)] * uv_sets)
        if tangents:
            p.append("0")
    path.write_text(f"""<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="meter" meter="1"/><up_axis>Y_UP</up_axis></asset>
  <library_geometries><geometry id="g" name="quad"><mesh>
    <source id="p"><float_array id="p-a" count="12">0 0 0 1 0 0 1 1 0 0 1 0</float_array><technique_common>
      <accessor source="#p-a" count="4" stride="3"><param name="X" type="float"/><param name="Y" type="float"/>
      <param name="Z" type="float"/></accessor></technique_common></source>
    {"".join(sources)}
    <vertices id="v"><input semantic="POSITION" source="#p"/></vertices>
    <triangles count="2"><input semantic="VERTEX" source="#v" offset="0"/>{"".join(inputs)}<p>{" ".join(p)}</p></triangles>
  </mesh></geometry></library_geometries>
  <library_visual_scenes><visual_scene id="s"><node id="n"><instance_geometry url="#g"/></node></visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#s"/></scene>
</COLLADA>
""")
    return path


def test_collada_normals_extra_uv_sets_and_tangents_are_reported_as_lost(tmp_path):
    source = _collada(tmp_path / "quad.dae", normals=True, uv_sets=2, tangents=True)
    summary = bake(source, tmp_path / "quad.glb")
    (report,) = summary["primitives"]
    assert report["normals"] == "computed"
    assert report["lost"] == [
        "normals (MeshLab's reader replaces the file's own; computed)",
        "1 UV sets after the first (MeshLab's reader keeps one)",
        "tangents and bitangents (MeshLab's reader drops them)",
    ]


def test_collada_with_nothing_to_lose_reports_nothing(tmp_path):
    source = _collada(tmp_path / "quad.dae", normals=False, uv_sets=1, tangents=False)
    (report,) = bake(source, tmp_path / "quad.glb")["primitives"]
    assert "lost" not in report


def test_the_losses_are_said_on_stderr_and_stay_out_of_json_stdout(tmp_path):
    import json
    import subprocess
    import sys

    source = _collada(tmp_path / "quad.dae", normals=True, uv_sets=2, tangents=True)
    command = [sys.executable, "-m", "tangentbake.cli", "bake", str(source), "-o", str(tmp_path / "quad.glb"), "--json"]
    result = subprocess.run(command, capture_output=True, text=True, check=True)
    lost = [line for line in result.stderr.splitlines() if line.startswith("  lost: ")]
    assert lost == [
        f"  lost: {json.loads(result.stdout)['primitives'][0]['name']}: {item}"
        for item in (
            "normals (MeshLab's reader replaces the file's own; computed)",
            "1 UV sets after the first (MeshLab's reader keeps one)",
            "tangents and bitangents (MeshLab's reader drops them)",
        )
    ]
