"""The README's demo runs on the shipped sample and writes valid layers and pictures; its shot imports into
Blender (bpy, in a subprocess) with its meshes, UVs, materials, lights, camera and the motion layer's animation."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import OpenImageIO as oiio
from pxr import Usd, UsdGeom, UsdShade

from usdface.usd import validate
from conftest import bpy_skip_reason

#: Blender imports demo/shot.usda (wm.usd_import's defaults, a scene with a world for the dome) and reports
#: what arrived, and the skin's evaluated vertices at two frames (the motion layer as a mesh cache).
BLENDER_DEMO = textwrap.dedent("""
    import json, sys
    import bpy
    usd, out, frames, probe = sys.argv[1], sys.argv[2], [int(f) for f in sys.argv[3].split(",")], int(sys.argv[4])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.world = bpy.data.worlds.new("World")
    bpy.ops.wm.usd_import(filepath=usd)
    res = {"meshes": {}, "lights": {}, "cameras": 0, "skin": {}}
    for o in bpy.data.objects:
        if o.type == 'MESH':
            res["meshes"][o.name] = {"parent": o.parent.name if o.parent else None,
                                     "uv": [u.name for u in o.data.uv_layers],
                                     "materials": [m.name for m in o.data.materials if m]}
        elif o.type == 'LIGHT':
            res["lights"][o.name] = o.data.type
        elif o.type == 'CAMERA':
            res["cameras"] += 1
    res["world"] = any(n.bl_idname == 'ShaderNodeBackground' for n in sc.world.node_tree.nodes)
    skin = [o for o in bpy.data.objects if o.type == 'MESH' and o.parent and o.parent.name == 'Skin'][0]
    for f in frames:  # a loop over two frames
        sc.frame_set(f)
        ev = skin.evaluated_get(bpy.context.evaluated_depsgraph_get())
        res["skin"][str(f)] = {"n": len(ev.data.vertices), "probe": list(ev.data.vertices[probe].co)}
    # the jaw's animation: the lower teeth's first vertex in the frame of the skin's parent (the Skin scope's own
    # frame is /Face's, whatever the importer's unit and axis conversion above it)
    teeth = [o for o in bpy.data.objects if o.type == 'MESH' and o.parent and o.parent.name == 'Jaw']
    res["jaw"] = {}
    for f in frames:
        sc.frame_set(f)
        t = [o for o in teeth if o.name.startswith('Teeth')][0]
        res["jaw"][str(f)] = list(skin.parent.matrix_world.inverted() @ t.matrix_world @ t.data.vertices[0].co)
    json.dump(res, open(out, "w"))
""")


def test_demo(tmp_path):
    """The demo as README runs it (``usdface demo``, at 4 samples per pixel), built once per session
    (tests/shared.py) for every test that needs a built asset."""
    import shared

    demo = shared.demo()
    out = demo["folder"]
    assert "demo: 20 stages ran, 0 unchanged" in demo["stdout"], demo["stdout"][-2000:]
    for name in ("base.usda", "geometry.usdc", "eyes.usdc", "mouth.usdc", "gaze.usdc", "motion.usdc", "material.usda",
                 "face.usda", "shot.usda", "frame.exr", "shaders/mouth/LafortuneSkin.usda", "frame.png", "preview.png",
                 "geometry.convergence.png", "subject/scan.ply",
                 "textures/eyes_left_iris.exr", "textures/eyes_sclera.exr"):
        assert (out / name).is_file(), name
    for name in ("base.usda", "geometry.usdc", "eyes.usdc", "mouth.usdc", "gaze.usdc", "motion.usdc", "material.usda",
                 "face.usda", "shot.usda"):
        assert [p for p in validate.check_file(out / name) if p.severity == validate.ERROR] == [], name
    stage = Usd.Stage.Open(str(out / "face.usda"))
    render = stage.GetPrimAtPath("/Face/Skin/Mesh")
    # the eyes layer's stitched skin (the geometry layer's 13,464 vertices, 227 control vertices refined three
    # times, less those cut inside the ellipsoids, plus the two orbits), animated by the motion layer
    geometry = Usd.Stage.Open(str(out / "geometry.usdc"))
    assert len(UsdGeom.Mesh(geometry.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr().Get()) == 13464
    skin = UsdGeom.Mesh(render)
    assert skin.GetPrim().GetAttribute("usdface:stitched").Get() and len(skin.GetPointsAttr().Get()) > 13464
    # the motion layer: the mocap take's 240 frames at 60 Hz (markers drive the skin, the lids after)
    assert skin.GetPointsAttr().GetNumTimeSamples() == 240 and stage.GetTimeCodesPerSecond() == 60
    head = UsdGeom.Xformable(stage.GetPrimAtPath("/Face"))  # the hat video's head motion moves the face
    assert head.GetTimeSamples() or any(op.GetNumTimeSamples() for op in head.GetOrderedXformOps())
    assert stage.GetPrimAtPath("/Face/Eyes/Left/Cornea") and stage.GetPrimAtPath("/Face/Eyes/Right/Iris")
    # the mouth behind the lips, its jaw turned by the take
    assert stage.GetPrimAtPath("/Face/Mouth/Cavity") and stage.GetPrimAtPath("/Face/Mouth/Jaw/Teeth")
    assert stage.GetPrimAtPath("/Face/Mouth/Jaw").GetAttribute("xformOp:orient:jaw").GetNumTimeSamples() == 240
    assert UsdGeom.Imageable(stage.GetPrimAtPath("/Face/Skin/Control")).GetPurposeAttr().Get() == UsdGeom.Tokens.guide
    material, _ = UsdShade.MaterialBindingAPI(render).ComputeBoundMaterial()
    assert material and material.GetPath() == "/Face/Looks/Skin"
    for name in ("frame.png", "preview.png"):
        img = oiio.ImageBuf(str(out / name)).get_pixels(oiio.UINT8)
        background = np.all(np.abs(img.astype(int) - img[0, 0].astype(int)) < 6, axis=2)
        assert 0.08 < 1 - background.mean() < 0.8, name  # the face fills a good part of the frame
    from usdface.io import image

    layers, meta = image.read_exr_layers(out / "frame.exr")  # a finished frame: the denoised beauty, its passes
    assert oiio.ImageBuf(str(out / "frame.exr")).spec().format == oiio.FLOAT
    assert "Open Image Denoise" in meta["denoiser"]
    beauty = np.dstack([layers[c] for c in "RGB"])
    assert np.isfinite(beauty).all() and beauty.max() > 0 and 0.05 < layers["coverage.X"].mean() < 0.8
    skin = [int(k) for k, v in json.loads(meta["objectIds"]).items() if v == "/Face/Skin/Mesh"]
    assert len(skin) == 1 and (layers["objectid.X"] == skin[0]).mean() > 0.05
    _blender_import(out, stage, tmp_path)


def _blender_import(out, stage, work):
    """The demo's shot in Blender: every renderable mesh with its UVs and one material, the shot's key, fill and
    rim lights, its camera, the dome as the world, and the skin's points at two frames equal to the motion
    layer's (the mesh's own millimetres: the importer's unit and axis conversion is on the root object)."""
    reason = bpy_skip_reason()
    if reason:  # the check needs Blender itself; the demo's other checks above ran
        import pytest

        pytest.skip(reason)
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    frames = (int(stage.GetStartTimeCode()), int(stage.GetStartTimeCode()) + 120)
    pts = [np.asarray(skin.GetPointsAttr().Get(f)) for f in frames]
    # and the jaw's widest frame (the motion stage's figure), where the jaw has turned most
    from usdface.usd import stage as usdstage

    jaw_open = int(usdstage.read_provenance(out / "motion.usdc")["metrics"]["jaw_open_frame"])
    probe = int(np.argmax(np.linalg.norm(pts[1] - pts[0], axis=1)))  # the vertex the take moves most
    script = work / "blender_demo.py"
    script.write_text(BLENDER_DEMO)
    result = work / "blender_demo.json"
    proc = subprocess.run([sys.executable, str(script), str(out / "shot.usda"), str(result),
                           ",".join(map(str, (*frames, jaw_open))), str(probe)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and result.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
    got = json.loads(result.read_text())
    renderable = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)
                  and UsdGeom.Imageable(p).ComputePurpose() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)]
    # the skin, each eye's sclera, iris, pupil and cornea, the mouth's teeth, gums, tongue and cavity
    assert len(got["meshes"]) == len(renderable) >= 15
    for name, rec in got["meshes"].items():
        assert rec["uv"] == ["st"] and len(rec["materials"]) == 1, (name, rec)
    assert {k: v for k, v in got["lights"].items()} == {"Key": "AREA", "Fill": "AREA", "Rim": "AREA"}
    assert got["cameras"] == 2 and got["world"]  # the shot's camera and the calibrated capture camera
    moved = float(np.linalg.norm(pts[1][probe] - pts[0][probe]))
    assert moved > 1.0  # the take moves this vertex by millimetres
    for f, p in zip(frames, pts):
        assert got["skin"][str(f)]["n"] == len(p)
        np.testing.assert_allclose(got["skin"][str(f)]["probe"], p[probe], atol=1e-3 * max(1.0, moved))
    # the jaw turns in Blender as in USD: the lower teeth's first vertex in /Face's frame at both frames
    teeth = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Mouth/Jaw/Teeth"))
    v0 = np.array(teeth.GetPointsAttr().Get()[0], np.float64)
    scope = UsdGeom.Xformable(stage.GetPrimAtPath("/Face/Skin"))
    want = {f: (np.linalg.inv(np.array(scope.ComputeLocalToWorldTransform(f)).T)
                @ np.array(teeth.ComputeLocalToWorldTransform(f)).T @ np.r_[v0, 1.0])[:3]
            for f in (frames[0], jaw_open)}
    assert np.linalg.norm(want[jaw_open] - want[frames[0]]) > 5.0  # the jaw has turned: the teeth moved millimetres
    for f, w in want.items():
        np.testing.assert_allclose(got["jaw"][str(f)], w, atol=1e-2)
