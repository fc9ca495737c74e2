"""The mouth under the capture: the demo's take (150 markers, its gaze) through ``usdface motion`` on the demo's face
with the mouth layer composed (``--face mouth.usdc eyes.usdc``): the cavity's rim is the lips' rim at every frame,
the jaw turns within its range about a fixed axis, the teeth stay inside the cavity and behind the lips, and rays
through the lips' opening all end in the mouth (none escapes to the backdrop), some on the teeth."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from pxr import Usd, UsdGeom

import shared
from usdface.usd import mouth as usdmouth
from usdface.usd import validate

PARTS = ("Upper/Teeth", "Upper/Gums", "Jaw/Teeth", "Jaw/Gums", "Jaw/Tongue")


@pytest.fixture(scope="module")
def played():
    """The demo's own motion layer (its recipe gives the motion stage the mouth and eyes layers) in the demo's
    root layer."""
    from usdface.usd import stage as usdstage

    demo = shared.demo()
    res = SimpleNamespace(path=demo["motion"], metrics=usdstage.read_provenance(demo["motion"])["metrics"])
    stage = Usd.Stage.Open(str(demo["compose"]))
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    cavity = UsdGeom.Mesh(stage.GetPrimAtPath(usdmouth.CAVITY))
    times = np.array(skin.GetPointsAttr().GetTimeSamples())
    n = cavity.GetPrim().GetAttribute(usdmouth.RIM_COUNT).Get()
    rim = np.array(UsdGeom.PrimvarsAPI(cavity).GetPrimvar("fromSkin").Get())[:n]
    return {"res": res, "stage": stage, "skin": skin, "cavity": cavity, "times": times, "rim": rim,
            "faces": {"skin": np.array(skin.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3),
                      "cavity": np.array(cavity.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)}}


def _part(played, path, t):
    """A mouth part's points at time code t in /Face's frame (its Xform's transform applied), and its faces."""
    mesh = UsdGeom.Mesh(played["stage"].GetPrimAtPath(f"{usdmouth.MOUTH}/{path}"))
    pts = np.array(mesh.GetPointsAttr().Get(t), np.float64)
    M = np.array(UsdGeom.Xformable(mesh).ComputeLocalToWorldTransform(t)).T
    F = np.array(UsdGeom.Xformable(played["stage"].GetPrimAtPath("/Face")).ComputeLocalToWorldTransform(t)).T
    rel = np.linalg.inv(F) @ M
    return pts @ rel[:3, :3].T + rel[:3, 3], np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)


def test_the_layer_is_valid_and_reports_the_jaw(played):
    m = played["res"].metrics
    assert not [p for p in validate.check_file(played["res"].path) if p.severity == validate.ERROR]
    print({k: round(v, 3) if isinstance(v, float) else v for k, v in m.items() if "jaw" in k or "teeth" in k})
    assert 0.0 < m["jaw_open_max_deg"] <= 35.0 and m["jaw_fit_rms_max_mm"] < 2.0
    assert m["lips_teeth_clearance_min_mm"] > 0.5  # the lips never pass through the teeth


def test_the_cavitys_rim_is_the_lips_rim_at_every_frame(played):
    for t in played["times"][::8]:
        skin = np.array(played["skin"].GetPointsAttr().Get(t))
        cav = np.array(played["cavity"].GetPointsAttr().Get(t))
        np.testing.assert_array_equal(cav[:len(played["rim"])], skin[played["rim"]])


def test_the_cavity_never_folds_in_the_demos_take(played):
    """Over every frame of the demo's take, no triangle of the cavity's wall turns over against its rest (the hard
    takes' broad smile and wide jaw still fold a few, 4-6 of its 6,016: benchmarks/RESULTS.md)."""
    from usdface.motion import quality

    cav = played["cavity"]
    rest = np.array(cav.GetPointsAttr().Get(Usd.TimeCode.Default()), np.float64)
    frames = np.array([cav.GetPointsAttr().Get(t) for t in played["times"]], np.float64)
    assert np.abs(frames - rest).max() > 1.0  # it moves
    assert quality.flipped_triangles(frames, rest, played["faces"]["cavity"]).max() == 0


def test_the_jaw_turns_about_a_fixed_axis_within_its_range(played):
    from scipy.spatial.transform import Rotation

    jaw = played["stage"].GetPrimAtPath(usdmouth.JAW)
    condyles = np.array(jaw.GetAttribute(usdmouth.CONDYLES).Get())
    axis = (condyles[0] - condyles[1]) / np.linalg.norm(condyles[0] - condyles[1])
    quat = jaw.GetAttribute(usdmouth.JAW_OP)
    angles = []
    for t in played["times"]:
        q = quat.Get(t)
        rv = Rotation.from_quat([*q.GetImaginary(), q.GetReal()]).as_rotvec()
        angle = np.linalg.norm(rv)
        angles.append(np.degrees(angle))
        if angle > 1e-6:
            np.testing.assert_allclose(rv / angle, axis, atol=1e-6)  # always about the condyles' axis
    angles = np.array(angles)
    assert angles.min() >= 0.0 and angles.max() <= 35.0 + 1e-6 and angles.max() > 2.0


def test_the_jaw_against_the_simulators_true_hinge(played):
    """The demo's take is its subject's own, with the simulator's true jaw (usdface.simulators.jaw: a hinge about the
    subject's own condyles, placed by another rule than the mouth stage's, and a glide along its own eminence): the
    solved opening against the recorded angle at every frame, and the mandible's pogonion moved by the solved jaw
    against the recorded one (the fitted face is in the subject's frame). The chin is solved from the skin of the
    chin pad, which in the simulator also moves over the bone (MakeHuman's lip targets move the pogonion's skin by
    up to 2.3 mm): that, not the angle, is most of the chin's error. The mouth stage's earlier hinge (the gonion
    raised along the mouth's up, 27 mm in front of this subject's condyles) gave 0.51 degrees RMS, 1.47 at worst."""
    from scipy.spatial.transform import Rotation

    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    demo = shared.demo()
    truth = np.load(demo["mocap.truth"])
    jaw = played["stage"].GetPrimAtPath(usdmouth.JAW)
    times = played["times"]
    q = [jaw.GetAttribute(usdmouth.JAW_OP).Get(t) for t in times]
    rot = Rotation.from_quat([[*x.GetImaginary(), x.GetReal()] for x in q])
    slide = np.array([jaw.GetAttribute(usdmouth.SLIDE_OP).Get(t) for t in times])
    pivot = np.array(jaw.GetAttribute("xformOp:translate:pivot").Get())
    idx = np.rint(times - times[0]).astype(int)
    true = truth["jaw_theta_deg"][idx]
    err = np.degrees(rot.magnitude()) - true
    face = restface.read_rest_face(usdstage.open_stage(demo["eyes"]), str(demo["eyes"]), stitched=True)
    pog = face.points[face.features["pogonion"]]
    ours = pivot + slide + rot.apply(pog - pivot) - pog
    chin = np.linalg.norm(ours - (truth["jaw_chin"][idx] - truth["jaw_chin"][0]), axis=1)
    print(f"jaw: truth up to {true.max():.2f} deg, ours {np.degrees(rot.magnitude()).max():.2f}; error RMS "
          f"{np.sqrt((err ** 2).mean()):.3f}, max {np.abs(err).max():.3f} deg; the chin's error RMS "
          f"{np.sqrt((chin ** 2).mean()):.3f}, max {chin.max():.3f} mm")
    assert true.max() > 5.0  # the take opens the jaw
    assert np.sqrt((err ** 2).mean()) < 0.5 and np.abs(err).max() < 1.0
    chin_true = np.linalg.norm(truth["jaw_chin"][idx] - truth["jaw_chin"][0], axis=1).max()
    assert chin.max() < 0.2 * chin_true


def test_the_teeth_stay_inside_the_cavity_and_rays_through_the_lips_end_in_the_mouth(played):
    import igl

    from usdface.geometry.query import RayCaster

    jaw = played["stage"].GetPrimAtPath(usdmouth.JAW).GetAttribute(usdmouth.JAW_OP)
    angle = np.array([2 * np.degrees(np.arccos(min(1.0, abs(jaw.Get(t).GetReal())))) for t in played["times"]])
    rim = played["rim"]
    hit_teeth = 0
    for t in played["times"][[0, int(np.argmax(angle)), len(angle) // 2]]:
        skin = np.array(played["skin"].GetPointsAttr().Get(t), np.float64)
        cav = np.array(played["cavity"].GetPointsAttr().Get(t), np.float64)
        # the cavity closed over the lips' opening holds every part
        n = len(rim)
        V = np.r_[cav, cav[:n].mean(axis=0, keepdims=True)]
        cap = np.c_[np.arange(n), np.roll(np.arange(n), -1), np.full(n, len(cav))]
        closed = np.r_[played["faces"]["cavity"], cap]
        parts = [_part(played, p, t) for p in PARTS]
        inside = igl.winding_number(V, closed, np.concatenate([p for p, _ in parts]))
        assert np.abs(inside).min() > 0.99, t
        # rays from 300 mm in front of the mouth through points of the lips' opening
        centre = skin[rim].mean(axis=0)
        eye = centre + np.array([0.0, 0.0, 300.0])
        w = np.random.default_rng(0).dirichlet(np.ones(3), size=400)
        tri = cap[np.random.default_rng(1).integers(0, n, 400)]
        through = (w[:, :, None] * V[tri]).sum(axis=1)
        dirs = through - eye
        scene = [(skin, played["faces"]["skin"]), (cav, played["faces"]["cavity"]), *parts]
        offset = np.cumsum([0] + [len(p) for p, _ in scene])
        allp = np.concatenate([p for p, _ in scene])
        allf = np.concatenate([f + o for (_, f), o in zip(scene, offset[:-1])])
        tri_off = np.cumsum([0] + [len(f) for _, f in scene])
        hit_t, hit_f, _ = RayCaster(allp, allf).intersect(np.broadcast_to(eye, dirs.shape), dirs)
        assert np.isfinite(hit_t).all(), f"a ray through the lips at time {t} escaped"
        which = np.searchsorted(tri_off, hit_f, side="right") - 1  # 0 skin, 1 cavity, 2.. the parts
        hit_teeth += int(np.isin(which, [2, 4]).sum())
        print(f"t {t:g}: jaw {angle[list(played['times']).index(t)]:.1f} deg; rays through the lips end on the skin "
              f"{(which == 0).mean():.2f}, cavity {(which == 1).mean():.2f}, teeth {np.isin(which, [2, 4]).mean():.2f}")
    assert hit_teeth > 0  # the teeth show between the parted lips


def test_a_take_written_as_value_clips_animates_the_cavity_too(tmp_path):
    """Past --max-frames the motion layer is value clips: the cavity's points are in them as the skin's are (the
    clips' manifest covers every animated mesh, /Face/Skin's and /Face/Mouth's)."""
    from conftest import run_stage

    demo = shared.demo()
    res = run_stage("motion", {"markers": demo["mocap"], "face": [demo["mouth"], demo["eyes"]],
                               "map": demo["mocap.map"]}, tmp_path / "motion.usdc",
                    max_frames=80, frames="100:200")
    assert res.metrics["clips"] == 2 and 100 <= res.metrics["jaw_open_frame"] <= 200
    stage = Usd.Stage.Open(str(tmp_path / "motion.usdc"))
    stage.GetRootLayer().subLayerPaths.append(str(demo["mouth"]))
    stage.GetRootLayer().subLayerPaths.append(str(demo["eyes"]))
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    cavity = UsdGeom.Mesh(stage.GetPrimAtPath(usdmouth.CAVITY))
    n = cavity.GetPrim().GetAttribute(usdmouth.RIM_COUNT).Get()
    rim = np.array(UsdGeom.PrimvarsAPI(cavity).GetPrimvar("fromSkin").Get())[:n]
    rest = np.array(cavity.GetPointsAttr().Get(Usd.TimeCode.Default()))
    t = res.metrics["jaw_open_frame"]
    cav, pts = np.array(cavity.GetPointsAttr().Get(t)), np.array(skin.GetPointsAttr().Get(t))
    np.testing.assert_array_equal(cav[:n], pts[rim])
    assert np.abs(cav - rest).max() > 1.0  # it moved


def test_lips_pressed_into_the_teeth_are_pushed_out_smoothly():
    """The teeth's contact (JawRig.clear) on the demo's face: the upper lip's middle moved onto the upper teeth and
    1.5 mm into them (as a broad smile on another person's face asks) comes out to the clearance kept, every lip
    vertex at least that far from the enamel; the lip around it follows without folding, and nothing beyond the
    pushes' reach of the lip that was moved moves. The mesh's other lip, which never touched, stays where it was."""
    from usdface.motion import deform, quality
    from usdface.motion import stage as mstage
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    demo = shared.demo()
    layers = [demo["mouth"], demo["eyes"]]
    stage = usdstage.open_stage(layers)
    rest = restface.read_rest_face(stage, usdstage.source_name(layers), stitched=True, structure=True)
    P, F = rest.points, np.asarray(rest.faces).reshape(-1, 3)
    side = deform.side_tags(P, rest.features, rest.lip_pairs, faces=F, strength=True)[0]
    rig = mstage._jaw_rig(stage, rest, "demo", side)
    frames = np.repeat(P[None].astype(np.float32), 2, axis=0)
    upper = rig.lips[(side[rig.lips] > 0) & (np.abs(P[rig.lips, 0]) < 12.0)]
    near = rig.teeth["upper_teeth"].closest_points(P[upper])[3]
    into = near - P[upper]
    frames[1, upper] += (into * (1.0 + 1.5 / np.linalg.norm(into, axis=1, keepdims=True))).astype(np.float32)
    R, t = np.repeat(np.eye(3)[None], 2, axis=0), np.zeros((2, 3))
    before = rig._gaps(frames[:, rig.lips].astype(np.float64), R, t)[0].min(axis=1)
    moved = frames.copy()
    rig.clear(moved, R, t)
    after = rig._gaps(moved[:, rig.lips].astype(np.float64), R, t)[0].min(axis=1)
    print(f"lips-teeth gap before {before.round(2)}, after {after.round(3)} mm")
    assert before[1] < -1.0 and after[1] >= mstage.TEETH_CLEARANCE_MM - 1e-3
    np.testing.assert_array_equal(moved[0], frames[0])  # a frame clear of the teeth is left as it is
    assert quality.flipped_triangles(moved[1:], P, F)[0] <= quality.flipped_triangles(frames[1:], P, F)[0]
    # the lip band's vertices beyond the pushes' reach of every vertex that was pushed stay where they were
    pushed = rig.lips[np.linalg.norm(moved[1, rig.lips] - frames[1, rig.lips], axis=1) > 0]
    far = np.linalg.norm(P[rig.lips][:, None] - P[upper][None], axis=2).min(axis=1) > mstage.TEETH_REACH_MM * rig.scale
    assert far.sum() > 100 and len(pushed) >= len(upper) // 2
    np.testing.assert_array_equal(moved[1, rig.lips[far]], frames[1, rig.lips[far]])
    lower = rig.lips[side[rig.lips] < 0]
    np.testing.assert_array_equal(moved[1, lower], frames[1, lower])
