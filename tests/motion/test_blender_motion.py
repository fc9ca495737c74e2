"""The composed stage animates in Blender: ``bpy`` imports the root layer and its skin's evaluated vertices
follow USD's composed points, frame by frame, for a motion layer written inline and one written as value
clips (issue 11, "Show").

The asset: a simulated subject fitted at level 2, its eyes, a one-second gaze take with a blink, the
motion stage's lids on the stitched skin (inline, and with ``--max-frames 25`` so the 61 frames go to
three value clips), and a head-motion layer that moves ``/Face`` (rotation and translation, time-sampled
as the track stage writes it), composed by the compose stage as the sample recipe's root does.

Blender (5.0.1, the ``bpy`` module, in a subprocess: it is heavy and global) imports ``face.usda`` with
``wm.usd_import``'s defaults: the animated skin gets a Mesh Sequence Cache modifier, ``/Face`` a
Transform Cache constraint, and the root object the importer's conversion from the stage's
millimetres and Y up to Blender's metres and Z up (scale ``metersPerUnit`` = 0.001, +90 degrees about X).
Measured: a Blender frame number is the USD time code (the scene runs at 24 fps; the caches read the
stage's own time codes); Blender keeps USD's point order; value clips are read (the importer goes through
a ``UsdStage``, which resolves them); the world positions agree to about 1e-5 mm.

USD's side: ``Usd.Stage.Open(face.usda)``, ``/Face/Skin/Mesh``'s points at the time code, times the
mesh's local-to-world transform (the head layer's ``/Face`` motion).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import bpy_skip_reason, run_fit, run_stage

SEED = 9401
GAZE_SEED = 16  # a blink in the first second
CLIP_FRAMES = 25
#: Blender world = C @ (USD world), C the importer's Y-up-millimetre to Z-up-metre conversion
C = 1e-3 * np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: agreement asked for: 1e-3 of a scene unit (1 micrometre)
TOL_MM = 1e-3

BLENDER_SCRIPT = textwrap.dedent("""
    import array, json, sys
    import bpy
    usd, out, frames = sys.argv[1], sys.argv[2], [int(f) for f in sys.argv[3].split(",")]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=usd)
    sc = bpy.context.scene
    skin = [o for o in bpy.data.objects if o.type == 'MESH' and o.parent and o.parent.name == 'Skin']
    assert len(skin) == 1, [o.name for o in bpy.data.objects]
    skin = skin[0]
    face = bpy.data.objects['Face']
    res = {"modifiers": [m.type for m in skin.modifiers], "constraints": [c.type for c in face.constraints],
           "fps": sc.render.fps, "frames": {}}
    me = skin.data
    loops = array.array('i', [0]) * len(me.loops)
    me.loops.foreach_get('vertex_index', loops)
    counts = array.array('i', [0]) * len(me.polygons)
    me.polygons.foreach_get('loop_total', counts)
    res["loops"], res["counts"] = loops.tolist(), counts.tolist()
    for f in frames:  # a loop over frames
        sc.frame_set(f)
        ev = skin.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = ev.to_mesh()
        co = array.array('f', [0.0]) * (3 * len(mesh.vertices))
        mesh.vertices.foreach_get('co', co)
        res["frames"][str(f)] = {"co": co.tolist(), "matrix_world": [list(r) for r in ev.matrix_world]}
        ev.to_mesh_clear()
    json.dump(res, open(out, 'w'))
""")


@pytest.fixture(scope="module")
def blender():
    reason = bpy_skip_reason()
    if reason:
        pytest.skip(reason)

    def read(usd_path, frames, out_dir):
        script = out_dir / "blender_points.py"
        script.write_text(BLENDER_SCRIPT)
        out = out_dir / "blender_points.json"
        proc = subprocess.run([sys.executable, str(script), str(usd_path), str(out), ",".join(map(str, frames))],
                              capture_output=True, text=True, timeout=240, cwd=str(out_dir))
        assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
        return json.loads(out.read_text())

    return read


def _head_layer(path, times):
    """A head-motion layer as the track stage writes it: ``/Face`` turning (up to ~20 degrees) and moving."""
    from scipy.spatial.transform import Rotation

    from usdface.usd import capture as usdcapture
    from usdface.usd import stage as usdstage

    F = len(times)
    M = np.tile(np.eye(4), (F, 1, 1))
    M[:, :3, :3] = Rotation.from_rotvec(np.outer(np.sin(times / 20), [0.1, 0.3, 0.05])).as_matrix()
    M[:, :3, 3] = np.outer(times, [0.5, -0.2, 1.0]) + [10.0, 20.0, 30.0]
    stage = usdstage.new_stage()
    usdcapture.write_head_motion(stage, times, M, {"corners": np.full(F, 9), "rms_px": np.full(F, 0.1),
                                                   "interpolated": np.zeros(F, bool)}, 60.0)
    return usdstage.save_atomic(stage, path)


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    """Both composed roots (inline and value-clip motion) and the frames to compare (from the lid angles)."""
    from pxr import Sdf

    from usdface.simulators import subject

    d = tmp_path_factory.mktemp("blender_motion")
    # a coarser scan than the default (a quarter of the rays): the fit needs no more at level 2
    # its own (not shared): a finer scan than test_cycles' and test_blender_asset's shared face
    paths = subject.make_subject(d / "subject", seed=SEED, noise_mm=0.2, n_angles=256, n_heights=200)
    run_fit(paths["scan"], paths["landmarks"], d / "geometry.usda", level=2)
    eyes = run_stage("eyes", {"geometry": d / "geometry.usda"}, d / "eyes.usda", seed=3, texture_size=64)
    gaze = run_stage("gaze", {"eyes": eyes.path}, d / "gaze.usdc", frames="0:60", fps=60.0, seed=GAZE_SEED)
    assert gaze.metrics["blinks"] >= 1
    layer = Sdf.Layer.FindOrOpen(str(gaze.path))
    lid = Sdf.Path("/Face/Eyes/Left.usdface:lidUpper")
    times = np.array(layer.ListTimeSamplesForPath(lid), np.float64)
    upper = np.array([layer.QueryTimeSample(lid, t) for t in times])
    # the first frame, the blink's most closed frame, the frame where the lid is most open after it
    shut = int(np.argmin(upper))
    frames = sorted({0, shut, shut + int(np.argmax(upper[shut:]))})
    head = _head_layer(d / "head.usda", times)
    roots = {}
    for kind, max_frames in (("inline", 600), ("clips", CLIP_FRAMES)):
        sub = d / kind
        sub.mkdir()
        motion = run_stage("motion", {"eyes": eyes.path, "gaze": gaze.path}, sub / "motion.usdc",
                           max_frames=max_frames)
        assert motion.metrics["clips"] == (0 if kind == "inline" else -(-len(times) // CLIP_FRAMES))
        roots[kind] = run_stage("compose", {"layers": [motion.path, head, gaze.path, eyes.path,
                                                       d / "geometry.usda"]}, sub / "face.usda").path
    return {"roots": roots, "frames": [int(times[k]) for k in frames], "dir": d}


def _usd_world(root, t):
    """USD's composed skin at time code ``t``: points (V, 3) in world millimetres, and the face indices."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(root))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    p = np.array(mesh.GetPointsAttr().Get(t), np.float64)
    W = np.array(mesh.ComputeLocalToWorldTransform(t))  # row-vector convention: world = [p 1] @ W
    return p @ W[:3, :3] + W[3, :3], np.array(mesh.GetFaceVertexIndicesAttr().Get(), np.int64), \
        np.array(mesh.GetFaceVertexCountsAttr().Get(), np.int64)


@pytest.mark.parametrize("kind", ["inline", "clips"])
def test_blender_mesh_follows_usd_points(blender, asset, kind, tmp_path):  # bpy checked before the build
    root, frames = asset["roots"][kind], asset["frames"]
    if kind == "clips":  # the compared frames lie in different clips
        assert len({f // CLIP_FRAMES for f in frames}) >= 2, frames
    got = blender(root, frames, tmp_path)
    assert "MESH_SEQUENCE_CACHE" in got["modifiers"] and "TRANSFORM_CACHE" in got["constraints"], got
    usd = {f: _usd_world(root, float(f)) for f in frames}
    _, indices, counts = usd[frames[0]]
    # Blender keeps USD's point order: the same polygons over the same vertex indices. (The importer
    # reverses each polygon's winding for a left-handed mesh; here USD's are right-handed, the default.)
    assert np.array_equal(got["counts"], counts)
    assert np.array_equal(got["loops"], indices)
    worlds = {}
    for f in frames:
        b = got["frames"][str(f)]
        co = np.array(b["co"], np.float64).reshape(-1, 3)
        mw = np.array(b["matrix_world"], np.float64)  # Blender's column-vector convention
        worlds[f] = co @ mw[:3, :3].T + mw[:3, 3]
        want = usd[f][0] @ C.T
        err_mm = np.abs(worlds[f] - want).max() / 1e-3
        print(f"{kind} frame {f}: Blender - USD world, largest {err_mm:.2e} mm")
        assert err_mm < TOL_MM, (kind, f, err_mm)
    # and the frames do differ: the head moves the whole face, the blink the lids on top of it (Blender's own
    # local vertices, before the head's transform: the skin's points as the cache read them)
    first = frames[0]
    local = {f: np.array(got["frames"][str(f)]["co"], np.float64).reshape(-1, 3) for f in frames}
    for f in frames[1:]:
        assert np.abs(worlds[f] - worlds[first]).max() / 1e-3 > 5.0
    moved = max(np.linalg.norm(local[f] - local[first], axis=1).max() for f in frames[1:])
    print(f"{kind}: frames {frames}, largest lid vertex motion in Blender {moved:.2f} mm")
    assert moved > 3.0
