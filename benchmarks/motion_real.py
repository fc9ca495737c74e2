"""The motion stage on a real-style capture of another person (issue 23), against the target's ground truth.

The hard take (usdface.simulators.hardtake): the real facial marker set (36 face markers, none under the chin
or on the lids, 5 stabilisers), strong expressions (jaw open ~35 mm, brows up 12-15 mm, cheek puff, nose
wrinkle, pucker, smile, surprise, blinks), 60 Hz, gaps, written in centimetres, performed by identity
--performer with its own expression style, and played through ``usdface motion`` (the stage, through the
runner) on the rest face --face (the eyes stage's layer of identity --target, e.g. the demo's). The truth is
the target identity performing the same take (same weights) in its own style.

Per frame, over the whole stitched skin: triangles flipped against rest (rest area over 0.01 mm^2, the
normal turned by more than 90 degrees), skin vertices of the lids inside an eyeball, lip pairs crossed (the
upper lip's vertex below its lower partner by more than 0.1 mm along the face's up axis), the largest
vertex jump between consecutive frames (outside blinks: frames within 0.1 s of one excluded), and the vertex
error against the target's truth (RMS and p95 over the face region's vertices, as tests/motion/
test_motion_stage.py measures it), the chin's (pogonion's) drop at the jaw-open frame against the truth's.
With the mouth layer among --face, the jaw the stage solved against the simulator's true jaw (the target's own
hinge: usdface.simulators.jaw): the opening angle's error per frame (degrees) and the mandible's pogonion moved by
the solved jaw against the recorded one (mm).

    usdface demo -o /tmp/demo   # or: usdface build sample -o /tmp/demo --only eyes
    PYTHONPATH=. python benchmarks/motion_real.py --face /tmp/demo/eyes.usdc --target 0 --performer 11
    PYTHONPATH=. python benchmarks/motion_real.py --face /tmp/demo/mouth.usdc /tmp/demo/eyes.usdc --performer 0
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import numpy as np


def hard_take(folder: pathlib.Path, seed: int, performer: int, frames: int, rate: float = 60.0,
              layout: str = "facial", gaps: float = 0.1, take: str = "strong", styled: bool = True):
    """The performer's take as a real system writes it (C3D in cm, map.json): returns (c3d, map, sim)."""
    from usdface.io.markers import write_c3d
    from usdface.simulators import motion

    sim = motion.simulate_motion(seed, frames, rate, subject_seed=performer, layout=layout, take=take,
                                 styled=styled, gaps_per_s=gaps)
    c3d = write_c3d(folder / "take.c3d", sim["names"], sim["markers"], rate, units="cm", first_frame=1201)
    (folder / "map.json").write_text(json.dumps({**sim["map"], "units": "cm"}, indent=1))
    return c3d, folder / "map.json", sim


def read_motion(path):
    """Points (F, V, 3) of /Face/Skin/Mesh over the motion layer's time samples (value clips included)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr()
    times = attr.GetTimeSamples()
    return np.array([np.asarray(attr.Get(t)) for t in times], np.float32), np.asarray(times)


def read_jaw(path, times):
    """The motion layer's jaw at ``times``: angles (F,) radians and the jaw's transforms, rotations (F, 3, 3) and
    translations (F, 3) (p' = R p + t, the face's frame); None where the layer has no jaw."""
    from pxr import Usd
    from scipy.spatial.transform import Rotation

    from usdface.usd import mouth as usdmouth

    stage = Usd.Stage.Open(str(path))  # held: a prim of a released stage is expired
    prim = stage.GetPrimAtPath(usdmouth.JAW)
    if not prim or not prim.GetAttribute(usdmouth.JAW_OP).GetNumTimeSamples():
        return None
    qs = [prim.GetAttribute(usdmouth.JAW_OP).Get(float(t)) for t in times]
    rot = Rotation.from_quat([[*q.GetImaginary(), q.GetReal()] for q in qs])
    slide = np.array([prim.GetAttribute(usdmouth.SLIDE_OP).Get(float(t)) for t in times], np.float64)
    return rot.magnitude(), rot.as_matrix(), slide


def jaw_errors(jaw, face, mouth_pivot, R, t, truth_jaw, idx) -> dict:
    """The solved jaw against the simulator's true one: the angle's error (degrees) and the mandible's pogonion's
    displacement error (mm), per frame; ``jaw`` :func:`read_jaw`'s, ``mouth_pivot`` (3,) the Jaw's pivot (face
    frame), ``R, t`` the face's registration to the truth's frame, ``truth_jaw`` the truth take's record, ``idx``
    the truth frame of each layer frame."""
    theta, Rj, slide = jaw
    pog = face.points[face.features["pogonion"]]
    ours = mouth_pivot + slide + np.einsum("fij,j->fi", Rj, pog - mouth_pivot) - pog
    true = truth_jaw["chin"][idx] - truth_jaw["chin"][0]
    d_deg = np.degrees(theta - truth_jaw["theta"][idx])
    d_chin = np.linalg.norm(ours @ R.T - true, axis=1)
    k = int(np.argmax(truth_jaw["theta"][idx]))
    return {"jaw_true_max_deg": float(np.degrees(truth_jaw["theta"].max())),
            "jaw_ours_max_deg": float(np.degrees(theta.max())), "jaw_error_max_deg": float(np.abs(d_deg).max()),
            "jaw_error_rms_deg": float(np.sqrt((d_deg ** 2).mean())), "jaw_error_at_widest_deg": float(d_deg[k]),
            "jaw_chin_true_max_mm": float(np.linalg.norm(true, axis=1).max()),
            "jaw_chin_error_max_mm": float(d_chin.max()), "jaw_chin_error_rms_mm": float(np.sqrt((d_chin ** 2).mean())),
            "jaw_chin_error_at_widest_mm": float(d_chin[k])}


def rest_face(path):
    """The stitched rest skin (features, lip pairs), its eyeballs' poses and its lid weight (V,)."""
    from usdface.usd import eyes as usdeyes
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(path)
    face = restface.read_rest_face(stage, usdstage.source_name(path), stitched=True, structure=True)
    balls = [usdeyes.read_eyeball(stage, f"{usdstage.EYES}/{name}", usdstage.source_name(path))
             for name in ("Left", "Right")]
    lid = np.maximum(face.primvars.get("lidUpper", 0.0), face.primvars.get("lidLower", 0.0))
    return face, balls, np.asarray(lid)


def evaluate(frames, face, balls, lid, times, sim_target, rate, blinks, jaw_layer=None, mouth_pivot=None):
    """The figures of the module's docstring; ``sim_target`` the target's truth take; ``jaw_layer``
    (:func:`read_jaw`) and the Jaw's pivot ``mouth_pivot`` (3,) add the jaw's errors against the truth's
    (:func:`jaw_errors`)."""
    from usdface.geometry.query import closest_points

    from usdface.motion import quality

    pts, faces = face.points, face.faces
    fl = quality.flipped_triangles(frames, pts, faces)
    inside = quality.inside_eyeballs(frames, np.flatnonzero(lid > 0), balls)
    crossed = quality.lips_crossed(frames, pts, face.lip_pairs)
    t_s = (times - times[0]) / rate
    near_blink = np.zeros(len(t_s), bool)
    for b, d in blinks:
        near_blink |= (t_s > b - 0.1) & (t_s < b + d + 0.1)
    jump = np.linalg.norm(np.diff(frames, axis=0), axis=2).max(1)
    calm = ~(near_blink[1:] | near_blink[:-1])
    jump_out = float(jump[calm].max(initial=0.0))
    # against the target's truth: the rest face registered to the truth's rest surface (closest-point Kabsch)
    T, tris = sim_target["truth_points"], sim_target["face_triangles"]
    R, t = np.eye(3), np.zeros(3)
    for _ in range(4):
        near = closest_points(pts @ R.T + t, T[0], tris)[3]
        ok = np.linalg.norm(pts @ R.T + t - near, axis=1) < 2.0
        a, b = pts[ok], near[ok]
        ca, cb = a.mean(0), b.mean(0)
        U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
        R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
        t = cb - R @ ca
    _, tri, bary, near = closest_points(pts @ R.T + t, T[0], tris)
    corners = tris[tri]
    ok = sim_target["in_region"][corners].all(1) & (np.linalg.norm(pts @ R.T + t - near, axis=1) < 2.0)
    idx = np.clip(np.rint(times - times[0]).astype(int), 0, len(T) - 1)
    true_d = np.einsum("vk,fvkj->fvj", bary[ok], T[idx][:, corners[ok]]) - near[ok]
    ours_d = (frames[:, ok] - pts[ok]) @ R.T
    err = np.linalg.norm(ours_d - true_d, axis=2)
    true_jump = float(np.linalg.norm(np.diff(true_d, axis=0), axis=2).max(1)[calm].max(initial=0.0))
    rms = np.sqrt((err ** 2).mean(1))
    p95 = np.percentile(err, 95, axis=1)
    pog = face.features["pogonion"]
    jaw = int(np.argmax(np.linalg.norm(true_d, axis=2).max(1)))
    _, ptri, pbary, pnear = closest_points((pts[pog] @ R.T + t)[None], T[0], tris)
    true_pog = np.einsum("k,kj->j", pbary[0], T[idx[jaw]][tris[ptri[0]]]) - pnear[0]
    ours_pog = (frames[jaw, pog] - pts[pog]) @ R.T
    out = {}
    if jaw_layer is not None and sim_target.get("jaw") is not None:
        out = jaw_errors(jaw_layer, face, mouth_pivot, R, t, sim_target["jaw"], idx)
    return out | {"frames": int(len(frames)), "flipped_max": int(fl.max()), "frames_with_flips": int((fl > 0).sum()),
            "lid_vertices_inside_max": int(inside.max()), "lip_pairs_crossed_max": int(np.max(crossed)),
            "jump_max_mm_outside_blinks": jump_out, "truth_jump_max_mm": true_jump,
            "rms_median_mm": float(np.median(rms)),
            "rms_max_mm": float(rms.max()), "p95_max_mm": float(p95.max()), "rms_over_frames_mm":
            float(np.sqrt((rms ** 2).mean())), "compared_vertices": int(ok.sum()),
            "chin_drop_truth_mm": float(np.linalg.norm(true_pog)), "chin_drop_ours_mm": float(np.linalg.norm(ours_pog)),
            "chin_error_mm": float(np.linalg.norm(ours_pog - true_pog))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--face", required=True, nargs="+",
                    help="the target's rest face (the eyes stage's layer; several layers: strongest first)")
    ap.add_argument("--target", type=int, default=0, help="the target face's subject seed (its truth)")
    ap.add_argument("--performer", type=int, default=11, help="the performer's subject seed")
    ap.add_argument("--seed", type=int, default=7, help="the take's seed")
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--layout", default="facial", choices=("facial", "dense"))
    ap.add_argument("--take", default="strong", choices=("strong", "speech"))
    ap.add_argument("--plain", action="store_true", help="MakeHuman's deltas on every identity (no style)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a motion parameter")
    ap.add_argument("--keep", help="a folder to keep the take, the motion layer and the figures in")
    ap.add_argument("--source-face", nargs="+", help="the performer's own face (its eyes stage's layer), given to "
                    "the stage as --source-face")
    args = ap.parse_args(argv)
    from usdface import pipeline
    from usdface.simulators import motion

    face_in = args.face[0] if len(args.face) == 1 else args.face
    face, balls, lid = rest_face(face_in)
    with tempfile.TemporaryDirectory() as scratch:
        tmp = pathlib.Path(args.keep or scratch)
        tmp.mkdir(parents=True, exist_ok=True)
        c3d, mp, sim = hard_take(tmp, args.seed, args.performer, args.frames, layout=args.layout, take=args.take,
                                 styled=not args.plain)
        target = motion.simulate_motion(args.seed, args.frames, 60.0, subject_seed=args.target, layout=args.layout,
                                        take=args.take, styled=not args.plain, gaps_per_s=0.0)
        params = {"max_distance": 25.0, **dict(kv.split("=", 1) for kv in args.set)}
        t0 = time.perf_counter()
        inputs = {"markers": c3d, "face": face_in, "map": mp}
        if args.source_face:
            inputs["source_face"] = args.source_face[0] if len(args.source_face) == 1 else args.source_face
        res = pipeline.run_stage("motion", inputs, tmp / "motion.usdc",
                                 params, log=lambda m: None)
        elapsed = time.perf_counter() - t0
        frames, times = read_motion(tmp / "motion.usdc")
        jaw = read_jaw(tmp / "motion.usdc", times)
        if args.keep:
            np.savez(tmp / "frames.npz", frames=frames, times=times, truth=target["truth_points"],
                     tris=target["face_triangles"], in_region=target["in_region"])
    blinks = sim["events"]["blinks"]
    pivot = None
    if jaw is not None:
        from usdface.usd import mouth as usdmouth
        from usdface.usd import stage as usdstage

        pivot = usdmouth.read_mouth(usdstage.open_stage(face_in), usdstage.source_name(face_in))["pivot"]
    out = evaluate(frames, face, balls, lid, times, target, 60.0, blinks, jaw, pivot)
    out["stage_s"] = round(elapsed, 2)
    out["notes"] = res.notes
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
