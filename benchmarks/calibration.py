"""Benchmark camera calibration against the simulator's truth, per distortion model, and detection time.

    .venv/bin/python benchmarks/calibration.py [--seeds 11 12 13] [--views 16]

For each seed: 16 simulated photographs of the default board (13 x 9 squares, 20 mm) through a
seeded camera (1280 x 960, barrel distortion, decentred principal point), with the hard cases
(two partly out of frame, two at 55-62 degrees, two with motion blur, one without a board, JPEG,
uneven light) and one outlier view (view04: focal length +15 %, k1 x 0.3). Each distortion model
is calibrated from the same detections. Errors over a 41 x 31 grid covering the whole image:

- distortion: each camera's own distortion displacement (pixel minus its ideal pinhole position
  with its own fx fy cx cy), estimated against true;
- projection: the estimated camera's Camera.project of each true pixel's ray, against the pixel
  (intrinsics and distortion together).

Detection time is per photograph (ArucoDetector + CharucoDetector), and for 12-megapixel frames.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from usdface.capture import boards  # noqa: E402
from usdface.capture import calibrate as cal  # noqa: E402
from usdface.simulators import calibration as sc  # noqa: E402


def errors(true, est, n=(41, 31)):
    w, h = true.image_size
    u, v = np.meshgrid(np.linspace(0, w - 1, n[0]), np.linspace(0, h - 1, n[1]))
    px = np.stack([u.ravel(), v.ravel()], 1)
    proj = np.linalg.norm(est.distort_normalized(true.undistort_pixels(px)) - px, axis=1)

    def disp(c):
        return px - (c.undistort_pixels(px) * np.array(c.focal_px) + np.array(c.principal_px))

    return proj, np.linalg.norm(disp(true) - disp(est), axis=1)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    ap.add_argument("--views", type=int, default=16)
    args = ap.parse_args(argv)
    print("| seed | model | fx / fy error % | cx / cy error px | distortion p95 / max px | projection median / max px"
          " | RMS px | views used/rejected/skipped | rejected | detect ms/photo | calibrate s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for seed in args.seeds:
        s = sc.simulate_board_photos(seed, args.views, outlier=True)
        t = time.perf_counter()
        dets = [boards.detect_board(im, sc.DEFAULT_BOARD) for im in s["images"]]
        dt = (time.perf_counter() - t) / len(dets)
        true = s["truth"]["camera"]
        for model in cal.MODEL_PARAMS:
            t = time.perf_counter()
            c, info = cal.calibrate_info(dets, sc.DEFAULT_BOARD, true.image_size, s["names"], model=model)
            tc = time.perf_counter() - t
            proj, dist = errors(true, c)
            rejected = ",".join(v["file"][4:6] for v in c.views if v["why"].startswith("outlier"))
            print(f"| {seed} | {model} | {100 * (c.focal_px[0] / true.focal_px[0] - 1):+.3f} / "
                  f"{100 * (c.focal_px[1] / true.focal_px[1] - 1):+.3f} | "
                  f"{c.principal_px[0] - true.principal_px[0]:+.2f}"
                  f" / {c.principal_px[1] - true.principal_px[1]:+.2f} | {np.percentile(dist, 95):.3f} / "
                  f"{dist.max():.3f} | {np.median(proj):.3f} / {proj.max():.3f} | {c.rms_px:.3f} | {info['used']}/"
                  f"{info['rejected']}/{info['skipped']} | {rejected} | {dt * 1000:.0f} | {tc:.2f} |")
    big = sc.simulate_board_photos(3, 2, camera=sc.default_camera(3, (4000, 3000)), hard=False)
    for im in big["images"]:
        t = time.perf_counter()
        ids, _ = boards.detect_board(im, sc.DEFAULT_BOARD)
        print(f"4000 x 3000 photograph: {len(ids)} corners in {time.perf_counter() - t:.2f} s")


if __name__ == "__main__":
    main()
