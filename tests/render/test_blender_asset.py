"""A composed usdface asset, imported into Blender through ``bpy``: meshes, UVs, materials, lights, camera and
the gaze's animation arrive (issue 13, "Show").

The asset: a simulated subject (a coarse scan) fitted at level 2, its eyes, a one-second gaze take at 24 fps,
the material layer, composed by the compose stage (gaze, eyes, material, geometry, as the sample recipe's
root), and the shot layer over it. Blender (5.0.1, in a subprocess) imports ``shot.usda`` with
``wm.usd_import``'s defaults into a scene that has a world (the importer writes the dome light there).

Measured: every mesh arrives with its ``st`` UV map and its bound material (the skin's Principled BSDF
with IOR 1.4), the three area lights unnormalized with power pi * radiance, the dome as the world's
background, the camera's 85 mm lens on its 24 mm gate, and each eye's ``orient:gaze`` time samples as a
Transform Cache constraint whose rotation follows USD's composed one frame by frame (Blender frame = time
code), after the importer's Y-up millimetre to Z-up metre conversion.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import bpy_skip_reason, run_stage

#: Blender world = C @ USD world (rotation part; the importer's Y-up to Z-up turn, +90 degrees about X)
C = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
FRAMES = (0, 6, 12, 18)

BLENDER_SCRIPT = textwrap.dedent("""
    import json, sys
    import bpy
    usd, out, frames = sys.argv[1], sys.argv[2], [int(f) for f in sys.argv[3].split(",")]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.world = bpy.data.worlds.new("World")
    bpy.ops.wm.usd_import(filepath=usd)
    res = {"objects": {}, "materials": {}, "world": None, "anim": {}}
    for o in bpy.data.objects:
        rec = {"type": o.type, "parent": o.parent.name if o.parent else None,
               "constraints": [c.type for c in o.constraints]}
        if o.type == 'MESH':
            rec.update(vertices=len(o.data.vertices), uv=[u.name for u in o.data.uv_layers],
                       materials=[m.name for m in o.data.materials if m])
        if o.type == 'LIGHT':
            rec.update(light=o.data.type, energy=o.data.energy, normalize=o.data.normalize)
        if o.type == 'CAMERA':
            rec.update(lens=o.data.lens, sensor=o.data.sensor_width)
        res["objects"][o.name] = rec
    for m in bpy.data.materials:
        for n in (m.node_tree.nodes if m.node_tree else []):
            if n.bl_idname == 'ShaderNodeBsdfPrincipled':
                res["materials"][m.name] = {"ior": n.inputs['IOR'].default_value,
                                            "roughness": n.inputs['Roughness'].default_value}
    for n in sc.world.node_tree.nodes:
        if n.bl_idname == 'ShaderNodeBackground':
            res["world"] = n.inputs['Strength'].default_value
    eyes = [o for o in bpy.data.objects if o.constraints and o.parent and o.parent.name == 'Eyes']
    for f in frames:  # a loop over frames
        sc.frame_set(f)
        for o in eyes:
            m = o.matrix_world.to_3x3().normalized()
            res["anim"].setdefault(o.name, {})[str(f)] = [list(r) for r in m]
    json.dump(res, open(out, 'w'))
""")


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    reason = bpy_skip_reason()
    if reason:
        pytest.skip(reason)
    import shared

    d = tmp_path_factory.mktemp("blender_asset")
    face = shared.rest_face(9401, level=2, texture_size=64, n_angles=128, n_heights=100)  # test_cycles' too
    gaze = run_stage("gaze", {"eyes": face["eyes"]}, d / "gaze.usdc", frames="0:24", fps=24.0, seed=16)
    mat = run_stage("material", {}, d / "material.usda")
    root = run_stage("compose", {"layers": [gaze.path, face["eyes"], mat.path, face["geometry"]]}, d / "face.usda")
    shot = run_stage("shot", {"asset": root.path}, d / "shot.usda")
    script = d / "blender_asset.py"
    script.write_text(BLENDER_SCRIPT)
    out = d / "blender_asset.json"
    proc = subprocess.run([sys.executable, str(script), str(shot.path), str(out), ",".join(map(str, FRAMES))],
                          capture_output=True, text=True, timeout=240, cwd=str(d))
    assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    return {"blender": json.loads(out.read_text()), "shot": shot.path}


def test_meshes_uvs_and_materials_arrive(imported):
    from pxr import Usd, UsdGeom, UsdShade

    objects = imported["blender"]["objects"]
    stage = Usd.Stage.Open(str(imported["shot"]))
    usd_meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)
                  and UsdGeom.Imageable(p).ComputePurpose() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)]
    meshes = {k: v for k, v in objects.items() if v["type"] == "MESH"}
    assert len(meshes) == len(usd_meshes) >= 9  # skin + 2 x (sclera, iris, pupil, cornea)
    for name, rec in meshes.items():
        assert rec["uv"] == ["st"], name
        assert len(rec["materials"]) == 1, name
    skin = [rec for rec in meshes.values() if rec["parent"] == "Skin"]
    assert len(skin) == 1 and skin[0]["materials"] == ["Skin"]
    n_points = len(UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr().Get(0))
    assert skin[0]["vertices"] == n_points
    mats = imported["blender"]["materials"]
    bound = {UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial()[0].GetPrim().GetName() for p in usd_meshes}
    assert bound <= set(mats)
    assert mats["Skin"]["ior"] == pytest.approx(1.4, rel=1e-5) and mats["Skin"]["roughness"] == pytest.approx(0.45)


def test_lights_and_camera_arrive(imported):
    from pxr import Usd, UsdLux

    objects = imported["blender"]["objects"]
    stage = Usd.Stage.Open(str(imported["shot"]))
    for name in ("Key", "Fill", "Rim"):
        rec = objects[name]
        radiance = UsdLux.RectLight(stage.GetPrimAtPath(f"/Shot/Lights/{name}")).GetIntensityAttr().Get()
        assert rec["light"] == "AREA" and rec["normalize"] is False
        assert rec["energy"] == pytest.approx(math.pi * radiance, rel=1e-5)
    assert imported["blender"]["world"] == pytest.approx(0.03, rel=1e-5)
    cams = [rec for rec in objects.values() if rec["type"] == "CAMERA"]
    assert len(cams) == 1 and cams[0]["lens"] == pytest.approx(85.0) and cams[0]["sensor"] == pytest.approx(24.0)


def test_the_gaze_animates_the_eyes(imported):
    """Each eye's world rotation in Blender, frame by frame, is USD's composed one (turned to Z up)."""
    from pxr import Usd, UsdGeom

    anim = imported["blender"]["anim"]
    assert len(anim) == 2
    stage = Usd.Stage.Open(str(imported["shot"]))
    moved = 0.0
    for side in ("Left", "Right"):
        prim = stage.GetPrimAtPath(f"/Face/Eyes/{side}")
        assert UsdGeom.Xformable(prim).TransformMightBeTimeVarying()
        rec = anim[side]
        for f in FRAMES:
            W = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(f), np.float64)[:3, :3].T
            W /= np.cbrt(np.linalg.det(W))
            assert np.abs(np.array(rec[str(f)]) - C @ W).max() < 1e-4, (side, f)
        first, last = (np.array(rec[str(f)]) for f in (FRAMES[0], FRAMES[-1]))
        moved = max(moved, math.degrees(math.acos(np.clip((np.trace(first.T @ last) - 1) / 2, -1, 1))))
    assert moved > 1.0  # the gaze turned the eyes by more than a degree between the frames compared
