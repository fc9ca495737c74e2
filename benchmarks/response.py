"""The response calibration on simulated hand-held JPEG brackets: usdface's Debevec-Malik solve
(albedo.calibrate.recover_response) against OpenCV's createCalibrateDebevec.

    python benchmarks/response.py [--seeds 0 1 2 3 4] [--misalign 1.5] [--jpeg 90]

Each bracket: a seeded scene (samples.photometry.scene_radiance, 9 stops), a seeded camera response,
3 exposures 2 stops apart (or 5 exposures 1 stop apart over the same range), sensor clipping, read and
shot noise, 8 bits, JPEG, a hand-held misalignment of up to --misalign pixels between exposures. The
error is the largest relative error of the recovered inverse response against the true one, both
normalised at code 128, over codes 10..245, the worst channel. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from usdface.albedo import calibrate as cal
from usdface.simulators import photometry as ph

LO, HI = 10, 245
BRACKETS = {3: np.array([0.25, 1.0, 4.0]) * 1.5, 5: np.array([0.25, 0.5, 1.0, 2.0, 4.0]) * 1.5}


def error(recovered, truth, lo=LO, hi=HI):
    t = truth / truth[cal.MID]
    r = recovered / recovered[cal.MID]
    return float(np.abs(r[lo:hi + 1] / t[lo:hi + 1] - 1.0).max())


def bracket(seed, times, jpeg, misalign, shape=(600, 800), sharpen=0.0):
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    resp = ph.CameraResponse.random(rng)
    rad = ph.scene_radiance(shape, rng)
    return resp, ph.bracket(rad, times, resp, rng, jpeg_quality=jpeg, misalign_px=misalign, **({"sharpen": sharpen} if sharpen else {}))


def run(seeds, misalign, jpeg, sharpen):
    rows = []
    for p, times in BRACKETS.items():
        for seed in seeds:
            resp, imgs = bracket(seed, times, jpeg, misalign, sharpen=sharpen)
            truth = resp.inverse()
            t0 = time.perf_counter()
            own = cal.recover_response(imgs, times, seed=seed)
            t_own = time.perf_counter() - t0
            plain = cal.recover_response(imgs, times, seed=seed, align=False, clip_margin=0, monotone_tolerance=None)
            ocv = cal.opencv_response(imgs, times)
            aligned, shifts = cal.align_bracket(imgs)
            ocv_al = cal.opencv_response(list(aligned), times)
            rows.append((p, seed, error(own, truth), error(plain, truth), error(ocv, truth), error(ocv_al, truth),
                         t_own, error(own, truth, 13, 242), error(ocv_al, truth, 13, 242)))
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--misalign", type=float, default=1.5)
    ap.add_argument("--jpeg", type=int, default=90)
    ap.add_argument("--sharpen", type=float, default=0.0)
    a = ap.parse_args()
    rows = run(a.seeds, a.misalign, a.jpeg, a.sharpen)
    print(f"JPEG {a.jpeg}, misalignment up to {a.misalign} px, sharpening {a.sharpen}; max relative error over "
          f"codes {LO}..{HI} (normalised at 128)\n")
    print("| exposures | seed | usdface | usdface (no alignment, no clip margin, no motion test) | OpenCV | "
          "OpenCV (aligned by usdface) | usdface 13..242 | OpenCV aligned 13..242 | usdface s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for p, seed, e1, e2, e3, e4, t, e5, e6 in rows:
        print(f"| {p} | {seed} | {100 * e1:.1f} % | {100 * e2:.1f} % | {100 * e3:.1f} % | {100 * e4:.1f} % | "
              f"{100 * e5:.1f} % | {100 * e6:.1f} % | {t:.2f} |")
    arr = np.array([r[2:6] + r[7:9] for r in rows])
    med = " | ".join(f"{100 * m:.1f} %" for m in np.median(arr, axis=0))
    print(f"| all | median | {med} | |")


if __name__ == "__main__":
    main()
