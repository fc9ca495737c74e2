"""The lid step on the full vertical range of gaze (issue 23): folds, the margins' clearance, what moves.

A gaze take that sweeps the eyes' elevation from 0 up to +25 degrees, down to -30 and back (6 s at 60 Hz),
with blinks at rest, looking up and looking down (the lid angles of usdface.eyes.gaze.lid_angles, the eyes
layer's own rest angles), and the eyes layer's own gaze take if given, each played through ``usdface motion
--eyes EYES --gaze GAZE`` (the lids alone) for each ``--lid-open-width`` and ``--lid-close`` setting. Per run:
folded triangles (rest area over 0.01 mm^2) at the worst frame and the frames with any, as the stage counts them
(a lid's triangles against their rest normal turned with the lid) and against the rest normal as it is (the
head's frame), the lowest clearance of the lid vertices from the eyeballs, how far the skin outside the eyes
layer's lid weights moves in the blinks and in the sweep's extremes, and the palpebral openings' area at the
most closed frame (a blink must still shut them).

    PYTHONPATH=. python benchmarks/lids.py --eyes DEMO/eyes.usdc [--gaze DEMO/gaze.usdc] --widths 0,30,40,50 \
        [--close on,off]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile

import numpy as np


def sweep_take(poses: dict, fps: float = 60.0):
    """The sweep: (times (T,), side -> quats, lid angles, closure (T,), pitch (T,))."""
    from scipy.spatial.transform import Rotation

    from usdface.eyes import gaze
    from usdface.simulators.motion import blink_shape

    t = np.arange(int(6.0 * fps)) / fps
    knots_t, knots_p = [0.0, 0.5, 1.5, 2.5, 3.5, 4.5, 5.5, 6.0], [0.0, 0.0, 25.0, 25.0, -30.0, -30.0, 0.0, 0.0]
    pitch = np.interp(t, knots_t, knots_p)
    closure = sum(blink_shape(t, s, 0.3) for s in (0.1, 1.9, 3.9))  # at rest, looking up, looking down
    sides = {}
    for side in ("left", "right"):
        pose = poses[side]
        # the eye turns about its own horizontal axis (eye-local X): elevation up is -X rotation of +Z to +Y
        local = Rotation.from_rotvec(np.radians(pitch)[:, None] * np.array([-1.0, 0.0, 0.0]))
        R = Rotation.from_matrix(pose["rotation"]) * local * Rotation.from_matrix(pose["rotation"]).inv()
        lid = gaze.LidParams(upper_open_deg=pose["lid_rest"][0], lower_open_deg=pose["lid_rest"][1])
        upper, lower = gaze.lid_angles(pitch, closure, lid)
        sides[side] = {"quats": R.as_quat(), "lid_upper": upper, "lid_lower": lower}
    return t * fps, sides, closure, pitch


def run(eyes, gaze_path, width, folder, close=True):
    """The lids alone through the stage; (frames (F, V, 3), times, metrics)."""
    from usdface import pipeline

    out = folder / f"lids_{width:g}_{int(close)}.usdc"
    res = pipeline.run_stage("motion", {"eyes": eyes, "gaze": gaze_path}, out,
                             {"lid_open_width": width, "lid_close": close}, log=lambda m: None)
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from motion_real import read_motion

    frames, times = read_motion(out)
    return frames, times, res.metrics


def _openings(face, poses):
    """Per eye, the skin's boundary loop nearest its centre: the palpebral opening (side -> vertex indices)."""
    from usdface.eyes.stitch import boundary_loops

    loops = boundary_loops(face.faces, len(face.points))
    return {side: min(loops, key=lambda lp: np.linalg.norm(face.points[lp].mean(axis=0) - pose["center"]))
            for side, pose in poses.items()}


def _opening_areas(frames, openings, poses):
    """(F, 2) mm^2: each opening's area in (x, the arc of the angle about the eye's X axis at 12 mm), the lids'
    own chart (as tests/eyes/test_eyes_stage.py measures a blink)."""
    out = []
    for side in ("left", "right"):
        pose, lp = poses[side], openings[side]
        q = (frames[:, lp] - pose["center"]) @ pose["rotation"]
        x, arc = q[..., 0], np.arctan2(q[..., 1], q[..., 2]) * 12.0
        out.append(0.5 * np.abs((x * np.roll(arc, 1, axis=1)).sum(axis=1) - (arc * np.roll(x, 1, axis=1)).sum(axis=1)))
    return np.stack(out, axis=1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--eyes", required=True, help="the eyes stage's layer")
    ap.add_argument("--gaze", help="a gaze layer to play as well (e.g. the demo's gaze.usdc)")
    ap.add_argument("--widths", default="0,30,40,50", help="--lid-open-width values (degrees)")
    ap.add_argument("--close", default="on,off", help="--lid-close settings to run (on, off)")
    args = ap.parse_args(argv)
    from usdface.motion import quality
    from usdface.usd import eyes as usdeyes
    from usdface.usd import gaze as usdgaze
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(args.eyes)
    face = restface.read_rest_face(stage, args.eyes, stitched=True, structure=False)
    poses = {side: usdeyes.read_eyeball(stage, f"{usdstage.EYES}/{name}", args.eyes)
             for side, name in (("left", "Left"), ("right", "Right"))}
    w = np.maximum(face.primvars["lidUpper"], face.primvars["lidLower"])
    outside = w == 0
    openings = _openings(face, poses)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        times, sides, closure, pitch = sweep_take(poses)
        layer = usdgaze.write_gaze_layer(times, sides, 60.0)
        layer.Export(str(tmp / "sweep.usdc"))
        takes = [("sweep", tmp / "sweep.usdc")] + ([("given", pathlib.Path(args.gaze))] if args.gaze else [])
        for name, path in takes:
            for width in (float(x) for x in args.widths.split(",")):
                for close in (c.strip() == "on" for c in args.close.split(",")):
                    frames, _, m = run(args.eyes, path, width, tmp, close)
                    moved = np.linalg.norm(frames[:, outside] - face.points[outside], axis=2).max(axis=1)
                    head = quality.flipped_triangles(frames, face.points, face.faces)
                    shut = int(np.argmin(_opening_areas(frames, openings, poses).sum(axis=1)))
                    row = {"take": name, "width_deg": width, "close": close,
                           "folded_max": m["folded_triangles_max"], "frames_with_folds": m["frames_with_folds"],
                           "folded_head_frame_max": int(head.max()), "frames_head_frame": int((head > 0).sum()),
                           "lowest_clearance_mm": round(m["lowest_lid_clearance_mm"], 3),
                           "lid_vertices_inside": m["lid_vertices_inside_eyeballs_max"],
                           "outside_moved_max_mm": round(float(moved.max()), 2),
                           "opening_rest_mm2": [round(float(a), 1) for a in _opening_areas(
                               face.points[None], openings, poses)[0]],
                           "opening_shut_mm2": [round(float(a), 2) for a in _opening_areas(
                               frames[shut:shut + 1], openings, poses)[0]]}
                    if name == "sweep":
                        blink = closure > 0.5
                        row["outside_moved_in_blinks_mm"] = round(float(moved[blink & (np.abs(pitch) < 1)].max()), 2)
                        row["outside_moved_up25_mm"] = round(float(moved[(pitch > 24.9) & ~blink].max()), 2)
                        row["outside_moved_down30_mm"] = round(float(moved[(pitch < -29.9) & ~blink].max()), 2)
                    print(json.dumps(row))
                    results.append(row)
    return results


if __name__ == "__main__":
    main()
