"""The README's demo runs on the shipped sample and writes valid layers and a picture."""

import numpy as np
import OpenImageIO as oiio
from pxr import Usd, UsdGeom

from usdface.usd import validate


def test_demo(tmp_path, cli):
    r = cli("demo", "-o", tmp_path / "demo")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "demo"
    for name in ("base.usda", "geometry.usda", "face.usda", "preview.png"):
        assert (out / name).is_file(), name
    for name in ("base.usda", "geometry.usda", "face.usda"):
        assert [p for p in validate.check_file(out / name) if p.severity == validate.ERROR] == [], name
    stage = Usd.Stage.Open(str(out / "face.usda"))
    render = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    control = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Control"))
    assert len(render.GetPointsAttr().Get()) == 13464  # 227 + edges, refined three times
    assert control.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.loop
    assert UsdGeom.Imageable(control).GetPurposeAttr().Get() == UsdGeom.Tokens.guide
    img = oiio.ImageBuf(str(out / "preview.png")).get_pixels(oiio.UINT8)
    assert img.shape == (640, 640, 3)
    background = np.all(np.abs(img.astype(int) - img[0, 0].astype(int)) < 3, axis=2)
    assert 0.15 < 1 - background.mean() < 0.8  # the face fills a good part of the frame
