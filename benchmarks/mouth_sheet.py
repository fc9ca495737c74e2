"""A contact sheet of the mouth under the capture (issue 24): each given root layer's shot rendered at its rest
frame and at its jaw's widest frame (the motion layer's ``jaw_open_frame``), cropped to the mouth.

    PYTHONPATH=. python benchmarks/mouth_sheet.py --root DEMO/face.usda [--root HARD/face.usda] -o docs/mouth_open.png
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile

import numpy as np


def _open_frame(root: pathlib.Path) -> float:
    """The jaw's widest time code: the largest rotation of the Jaw's ``orient:jaw`` samples."""
    from pxr import Usd

    from usdface import usd

    usd.load()
    stage = Usd.Stage.Open(str(root))
    attr = stage.GetPrimAtPath("/Face/Mouth/Jaw").GetAttribute("xformOp:orient:jaw")
    times = attr.GetTimeSamples()
    angle = [abs(attr.Get(t).GetReal()) for t in times]
    return float(times[int(np.argmin(angle))])


def _mouth_box(root: pathlib.Path, shot: pathlib.Path, t: float, size: int):
    """The mouth's pixel box in the shot's camera at time t: the cavity's rim projected, padded."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(shot))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/Shot/Camera")).GetCamera(t)
    cav = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Mouth/Cavity"))
    n = cav.GetPrim().GetAttribute("usdface:mouth:rimCount").Get()
    pts = np.array(cav.GetPointsAttr().Get(t), np.float64)[:n]
    M = np.array(UsdGeom.Xformable(cav).ComputeLocalToWorldTransform(t)).T
    world = pts @ M[:3, :3].T + M[:3, 3]
    view = np.array(cam.frustum.ComputeViewMatrix()).T
    proj = np.array(cam.frustum.ComputeProjectionMatrix()).T
    h = np.c_[world, np.ones(len(world))] @ (proj @ view).T
    ndc = h[:, :2] / h[:, 3:]
    px = (ndc[:, 0] * 0.5 + 0.5) * size
    py = (0.5 - ndc[:, 1] * 0.5) * size
    cx, cy = px.mean(), py.mean()
    half = max(np.ptp(px), 1.8 * np.ptp(py)) * 0.8
    return int(cx - half), int(cy - 0.7 * half), int(cx + half), int(cy + 0.7 * half)


def main(argv=None):
    from PIL import Image, ImageDraw

    from usdface import pipeline

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", action="append", required=True, help="a built asset's root layer (face.usda)")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--spp", type=int, default=48)
    ap.add_argument("--size", type=int, default=1400)
    args = ap.parse_args(argv)
    tiles = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        for k, root in enumerate(map(pathlib.Path, args.root)):
            t_open = _open_frame(root)
            from pxr import Usd

            t_rest = Usd.Stage.Open(str(root)).GetStartTimeCode()
            for label, t in (("rest", t_rest), ("jaw open", t_open)):
                shot = root.parent / f"mouth_sheet_shot_{k}_{int(t)}.usda"
                pipeline.run_stage("shot", {"asset": root}, shot, {"time": t}, log=lambda m: None)
                exr = tmp / f"{k}_{int(t)}.exr"
                res = pipeline.run_stage("render", {"shot": shot}, exr, {"time": t, "spp": args.spp,
                                                                         "resolution": (args.size, args.size)},
                                         log=lambda m: None)
                png = next(p for p in res.products.values() if str(p).endswith(".png"))
                box = _mouth_box(root, shot, t, args.size)
                img = Image.open(png).convert("RGB").crop(box).resize((480, 336))
                ImageDraw.Draw(img).text((8, 8), f"{root.parent.name}: {label} (t {t:g})", fill=(255, 255, 255))
                tiles.append(img)
                shot.unlink()
    cols = 2
    sheet = Image.new("RGB", (480 * cols, 336 * ((len(tiles) + 1) // cols)))
    for i, img in enumerate(tiles):
        sheet.paste(img, ((i % cols) * 480, (i // cols) * 336))
    sheet.save(args.output)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
