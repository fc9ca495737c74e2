"""The README's demo runs on the shipped sample and writes valid layers and pictures."""

import numpy as np
import OpenImageIO as oiio
from pxr import Usd, UsdGeom, UsdShade

from usdface.usd import validate


def test_demo(tmp_path, cli):
    out = tmp_path / "demo"
    r = cli("demo", "-o", out, "--spp", "4")
    assert r.returncode == 0, r.stderr
    for name in ("base.usda", "geometry.usdc", "eyes.usdc", "gaze.usdc", "motion.usdc", "material.usda", "face.usda",
                 "shot.usda", "frame.exr", "frame.png", "preview.png", "geometry.convergence.png", "subject/scan.ply",
                 "textures/eyes_left_iris.exr", "textures/eyes_sclera.exr"):
        assert (out / name).is_file(), name
    for name in ("base.usda", "geometry.usdc", "eyes.usdc", "gaze.usdc", "motion.usdc", "material.usda", "face.usda",
                 "shot.usda"):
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
    assert UsdGeom.Imageable(stage.GetPrimAtPath("/Face/Skin/Control")).GetPurposeAttr().Get() == UsdGeom.Tokens.guide
    material, _ = UsdShade.MaterialBindingAPI(render).ComputeBoundMaterial()
    assert material and material.GetPath() == "/Face/Looks/Skin"
    for name in ("frame.png", "preview.png"):
        img = oiio.ImageBuf(str(out / name)).get_pixels(oiio.UINT8)
        background = np.all(np.abs(img.astype(int) - img[0, 0].astype(int)) < 6, axis=2)
        assert 0.08 < 1 - background.mean() < 0.8, name  # the face fills a good part of the frame
    exr = oiio.ImageBuf(str(out / "frame.exr"))
    assert exr.spec().format == oiio.FLOAT and exr.get_pixels(oiio.FLOAT).max() > 0
