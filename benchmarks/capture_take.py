"""The capture stage end to end on the full simulator (pyrender: the subject's head, the hat, hands
passing in front of it; lens distortion, noise, JPEG): board photographs -> `usdface calibrate` ->
`usdface track` -> head.usda, against the simulator's truth.

Usage: ``python benchmarks/capture_take.py [--seed 5] [--frames 300] [--out DIR]``

Two registrations are measured: the head's known pose in frame 0 (``--head-pose``, so that the
figures are the tracking's alone) and landmarks clicked in three frames (``--clicks``, against
the subject's true features: the registration's error is added). Errors per frame: rotation of the
head (degrees), translation of the head frame's origin (between the eyes) and the largest error
over the face's features (mm), median and p95 over the frames tracked and over the interpolated.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import usdface  # noqa: E402


def _errors(est, truth, features):
    r = np.einsum("fij,fkj->fik", est[:, :3, :3], truth[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    tr = np.linalg.norm(est[:, :3, 3] - truth[:, :3, 3], axis=1)
    fe = np.einsum("fij,nj->fni", est[:, :3, :3], features) + est[:, None, :3, 3]
    ft = np.einsum("fij,nj->fni", truth[:, :3, :3], features) + truth[:, None, :3, 3]
    return ang, tr, np.linalg.norm(fe - ft, axis=2).max(axis=1)


def _row(name, ang, tr, fe, mask):
    def s(a):
        if not mask.any() or np.isnan(a[mask]).all():
            return "-"
        return f"{np.median(a[mask]):.3f} / {np.percentile(a[mask], 95):.3f}"
    return f"| {name} | {int(mask.sum())} | {s(ang)} | {s(tr)} | {s(fe)} |"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--out", default="/tmp/usdface-capture-take")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    t0 = time.perf_counter()
    usdface.run_stage("capture-sample", {}, out / "truth.json",
                      {"seed": a.seed, "frame_count": a.frames, "stills": 0, "board_photos": 16, "clicks": 3},
                      create_folder=True, log=lambda m: None, skip_current=True)
    t_sim = time.perf_counter() - t0
    photos = sorted(str(p) for p in (out / "board").glob("view_*.jpg"))
    cam = usdface.run_stage("calibrate", {"photos": photos, "board": out / "board.json"}, out / "camera.json",
                            log=lambda m: None)
    truth = json.loads((out / "truth.json").read_text())
    head_to_cam = np.array(truth["head_to_cam"], np.float64)
    true_cam = json.loads((out / "camera_truth.json").read_text())
    (out / "pose.json").write_text(json.dumps({"frame": 0, "head_to_camera": head_to_cam[0].tolist()}))
    from usdface.simulators import subject as subj
    from usdface.usd import capture as ucap

    sub = subj.subject_head(a.seed)
    names = sorted(sub.features)
    features = np.array([sub.features[n] for n in names])
    # the rest asset for the clicks: the subject's scan fitted as the demo does (its features carry the
    # fit's own error, so the clicked registration is measured at the face as a user would get it)
    sim = usdface.run_stage("subject", {}, out / "subject" / "truth.usda", {"seed": a.seed}, create_folder=True,
                            log=lambda m: None, skip_current=True)
    fit = usdface.run_stage("fit", {"scan": sim.products["scan"], "landmarks": sim.products["landmarks"]},
                            out / "geometry.usdc", {"level": 2}, log=lambda m: None, skip_current=True)
    from pxr import UsdGeom

    from usdface.usd import mesh as umesh
    from usdface.usd import stage as ustage

    fit_stage = ustage.open_stage(fit.products["main"])  # kept: its prims expire with it
    prim = fit_stage.GetPrimAtPath(ustage.RENDER)
    fidx, _ = umesh.read_face_structure(prim)
    fpts = umesh.read_mesh_arrays(UsdGeom.Mesh(prim))[0]
    common = [n for n in names if n in fidx]
    fitted = np.array([fpts[fidx[n]] for n in common])
    truth_f = np.array([sub.features[n] for n in common])
    (out / "camera_true.json").write_text(json.dumps(true_cam))
    print(f"seed {a.seed}, {a.frames} frames at {truth['fps']:g} fps, simulated in {t_sim:.0f} s; calibration "
          f"fx {cam.metrics['fx']:.2f} (true {true_cam['focal_px'][0]:.2f}), RMS {cam.metrics['rms_px']:.3f} px\n")
    print("| registration, camera | frames | rotation median / p95 (deg) | origin median / p95 (mm) | "
          "worst feature median / p95 (mm) |")
    print("|---|---|---|---|---|")
    runs = (("known pose in frame 0, calibrated", {"head_pose": out / "pose.json"}, out / "camera.json"),
            ("known pose in frame 0, true camera", {"head_pose": out / "pose.json"}, out / "camera_true.json"),
            ("clicks in 3 frames on the fitted face, calibrated",
             {"clicks": out / "clicks.json", "face": fit.products["main"]}, out / "camera.json"))
    for i, (label, extra, camera) in enumerate(runs):
        t1 = time.perf_counter()
        r = usdface.run_stage("track", {"footage": out / "take.mp4", "camera": camera, "hat": out / "hat.json",
                                        **extra}, out / f"head_{i}.usda", log=lambda m: None)
        t_track = time.perf_counter() - t1
        h = ucap.read_head_motion(r.products["main"])
        est = np.linalg.inv(h["cam_to_world"]) @ h["head_to_world"]
        if "clicks" in extra:
            # the fitted face's head frame is not the truth's: compare where each frame puts the features
            fe = np.einsum("fij,nj->fni", est[:, :3, :3], fitted) + est[:, None, :3, 3]
            ft = np.einsum("fij,nj->fni", head_to_cam[:, :3, :3], truth_f) + head_to_cam[:, None, :3, 3]
            err = np.linalg.norm(fe - ft, axis=2)
            nan = np.full(len(est), np.nan)
            ang, tr, worst = nan, nan, err.max(axis=1)
            print(f"|  ({label}: mean feature error median {np.median(err.mean(axis=1)):.3f} mm; the fitted "
                  f"features alone are {np.linalg.norm(fitted - truth_f, axis=1).mean():.3f} mm off the truth "
                  f"before any alignment) | | | | |")
        else:
            ang, tr, worst = _errors(est, head_to_cam, features)
        interp = np.asarray(h["interpolated"], bool)
        print(_row(f"{label}, tracked", ang, tr, worst, ~interp))
        print(_row(f"{label}, interpolated", ang, tr, worst, interp))
        print(f"|  ({label}: track {t_track:.1f} s = {a.frames / t_track:.0f} frames/s, whole stage) | | | | |")
    occluded = np.asarray(truth["occluded"], bool)
    print(f"\n{int(occluded.sum())} frames with a hand in view")
    return 0


if __name__ == "__main__":
    sys.exit(main())
