"""A contact sheet of the hard take at its extreme frames (issue 23): docs/motion_hard_take.png.

The hard take of identity --performer played on the demo's face through ``usdface motion`` at its defaults
(benchmarks/motion_real.py, kept in a folder), composed over the demo's shot (the take's points are the
strongest layer) and rendered with ``usdface render`` at the rest frame and the frames where the chin drops
most, the brows rise most, the cheek moves most and the lips push forward most; the renders cropped to the
face and tiled with their names.

    usdface demo -o /tmp/demo
    PYTHONPATH=. python benchmarks/motion_sheet.py --demo /tmp/demo -o docs/motion_hard_take.png
"""

from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys
import tempfile

import numpy as np


def extreme_frames(face, frames, times) -> dict:
    """name -> time code: the rest frame, and where the chin drops, the brows rise, the left cheek moves and the
    lips push forward most (``frames`` (F, V, 3) of the rest ``face``'s skin, ``times`` (F,))."""
    P, f = face.points, face.features
    D = frames - P[None]
    brows = [f[n] for n in ("brow_inner_l", "brow_inner_r", "brow_outer_l", "brow_outer_r")]
    near_brows = np.flatnonzero(np.linalg.norm(P[:, None] - P[brows][None], axis=2).min(axis=1) < 8.0)
    cheek = np.argsort(np.linalg.norm(P - 0.5 * (P[f["zygion_l"]] + P[f["cheilion_l"]]), axis=1))[:80]
    picks = {"rest": 0, "jaw open": int(np.argmin(D[:, f["pogonion"], 1])),
             "brows up": int(np.argmax(D[:, near_brows, 1].mean(axis=1))),
             "cheek": int(np.argmax(np.linalg.norm(D[:, cheek], axis=2).mean(axis=1))),
             "pucker": int(np.argmax(D[:, f["labiale_superius"], 2] + D[:, f["labiale_inferius"], 2]))}
    return {name: int(times[i]) for name, i in picks.items()}


def sheet(images: dict, out: pathlib.Path) -> tuple:
    """Tile ``images`` (name -> RGB array (H, W, 3), all one size) cropped to what differs from the backdrop."""
    from PIL import Image, ImageDraw

    arrays = list(images.values())
    bg = arrays[0][2, 2].astype(int)
    mask = np.zeros(arrays[0].shape[:2], bool)
    for im in arrays:
        mask |= np.abs(im.astype(int) - bg).sum(axis=2) > 30
    ys, xs = np.nonzero(mask)
    y0, y1, x0, x1 = max(ys.min() - 8, 0), ys.max() + 8, max(xs.min() - 8, 0), xs.max() + 8
    tiles = []
    for name, im in images.items():
        tile = Image.fromarray(np.ascontiguousarray(im[y0:y1, x0:x1]))
        canvas = Image.new("RGB", (tile.width, tile.height + 22), (40, 40, 40))
        canvas.paste(tile, (0, 22))
        ImageDraw.Draw(canvas).text((6, 5), name, fill=(230, 230, 230))
        tiles.append(canvas)
    out_img = Image.new("RGB", (sum(t.width for t in tiles), max(t.height for t in tiles)), (40, 40, 40))
    x = 0
    for t in tiles:
        out_img.paste(t, (x, 0))
        x += t.width
    out_img.save(out, optimize=True)
    return out_img.size


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demo", required=True, help="a demo build (its eyes.usdc and shot.usda)")
    ap.add_argument("-o", "--output", default="docs/motion_hard_take.png")
    ap.add_argument("--performer", type=int, default=11)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--spp", type=int, default=32)
    args = ap.parse_args(argv)
    from PIL import Image

    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    import motion_real

    demo = pathlib.Path(args.demo).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        motion_real.main(["--face", str(demo / "eyes.usdc"), "--frames", str(args.frames), "--performer",
                          str(args.performer), "--keep", str(tmp)])
        face, _, _ = motion_real.rest_face(demo / "eyes.usdc")
        kept = np.load(tmp / "frames.npz")
        picks = extreme_frames(face, kept["frames"], kept["times"])
        (tmp / "sheet.usda").write_text(
            '#usda 1.0\n(\n    defaultPrim = "Face"\n    metersPerUnit = 0.001\n    upAxis = "Y"\n'
            f'    timeCodesPerSecond = 60\n    subLayers = [@{tmp / "motion.usdc"}@, @{demo / "shot.usda"}@]\n)\n')
        images = {}
        for name, t in picks.items():
            png = tmp / f"frame_{t}.png"
            subprocess.run([sys.executable, "-m", "usdface.cli", "render", str(tmp / "sheet.usda"), "--time", str(t),
                            "--spp", str(args.spp), "--resolution", "512", "640", "-o", str(png)], check=True,
                           capture_output=True)
            images[f"{name} (frame {t})"] = np.asarray(Image.open(png).convert("RGB"))
        size = sheet(images, pathlib.Path(args.output))
    print(f"wrote {args.output} {size[0]} x {size[1]}: " + ", ".join(f"{k} {v}" for k, v in picks.items()))


if __name__ == "__main__":
    main()
