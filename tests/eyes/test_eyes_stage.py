"""The eyes, gaze and motion stages end to end on a fitted simulated subject, against issue 9's criteria:
lid margins on the eyeball, no skin inside it, one manifold mesh with the right boundaries, the skin
outside the cut unchanged, valid layers; a take of gaze and blinks whose lids close fully without
entering the eyeball; bad input as one-line errors."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom

from conftest import run_fit, run_stage
from usdface.errors import UsdFaceError
from usdface.eyes import orbit as ob
from usdface.eyes import stitch as st
from usdface.geometry.query import closest_points
from usdface.geometry.topology import build_topology
from usdface.simulators import subject
from usdface.usd import validate

SEED = 9401


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("eyes_stage")
    # its own (not shared): the eyes stage's own products and a 900-frame lid take of this identity
    paths = subject.make_subject(d / "subject", seed=SEED, noise_mm=0.2)
    fit = run_fit(paths["scan"], paths["landmarks"], d / "geometry.usda")
    eyes = run_stage("eyes", {"geometry": d / "geometry.usda"}, d / "eyes.usda", seed=3)
    gaze = run_stage("gaze", {"eyes": eyes.path}, d / "gaze.usdc", frames="0:900", fps=60.0, seed=5)
    motion = run_stage("motion", {"eyes": eyes.path, "gaze": gaze.path}, d / "motion.usdc")
    return {"dir": d, "fit": fit, "eyes": eyes, "gaze": gaze, "motion": motion}


def test_lid_margins_rest_on_the_eyeballs_and_no_skin_is_inside(built):
    r = built["eyes"].extra
    m = r["mesh"]
    for side in ("left", "right"):
        opening = m["openings"][side]
        d = ob.eyeball_distance(m["points"][opening], r["poses"][side])
        assert len(opening) >= 48 and d.min() >= 0.0 and d.max() <= 0.3, (side, d.min(), d.max())
        assert (ob.eyeball_distance(m["points"], r["poses"][side]) >= 0).all()
    assert built["eyes"].metrics["left_skin_inside_eyeball"] == built["eyes"].metrics["right_skin_inside_eyeball"] == 0


def test_one_manifold_mesh_bounded_by_outline_mouth_and_openings(built):
    m = built["eyes"].extra["mesh"]
    build_topology(m["faces"], len(m["points"]))  # raises on a non-manifold or inconsistently oriented mesh
    loops = st.boundary_loops(m["faces"], len(m["points"]))
    openings = {frozenset(m["openings"][s].tolist()) for s in ("left", "right")}
    assert len(loops) == 4 and openings <= {frozenset(lp.tolist()) for lp in loops}
    # the other two are the face's outline and mouth, carried over vertex for vertex
    fit = built["fit"]
    face_loops = st.boundary_loops(fit["render_faces"], len(fit["render_points"]))
    new = np.full(len(fit["render_points"]), -1)
    kept = m["from_face"] >= 0
    new[m["from_face"][kept]] = np.flatnonzero(kept)
    assert {frozenset(new[lp].tolist()) for lp in face_loops} == {frozenset(lp.tolist()) for lp in loops} - openings


def test_skin_outside_the_cut_is_unchanged_and_the_orbits_lie_on_the_face(built):
    m, fit = built["eyes"].extra["mesh"], built["fit"]
    kept = m["from_face"] >= 0
    geometry = Usd.Stage.Open(str(built["dir"] / "geometry.usda"))
    authored = np.asarray(UsdGeom.Mesh(geometry.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr().Get(), np.float64)
    assert np.array_equal(m["points"][kept], authored[m["from_face"][kept]])
    for side, orbit in built["eyes"].extra["orbits"].items():
        on_face = orbit.warp_weight >= 1.0
        d = closest_points(orbit.points[on_face], fit["render_points"], fit["render_faces"])[0]
        assert d.max() < 0.1, (side, d.max())
    # feature indices and lip pairs renumbered onto the same points
    for name in ("pronasale", "stomion", "menton"):
        assert np.array_equal(m["points"][m["features"][name]], authored[fit["fitted"].features[name]])


def test_layers_validate_and_compose(built):
    d = built["dir"]
    for layer in ("eyes.usda", "gaze.usdc", "motion.usdc"):
        assert not [p for p in validate.check_file(d / layer) if p.severity == validate.ERROR], layer
    root = run_stage("compose", {"layers": [built["motion"].path, built["gaze"].path, built["eyes"].path,
                                            d / "geometry.usda"]}, d / "face.usda")
    assert not [p for p in validate.check_file(root.path) if p.severity == validate.ERROR]
    gaze = Sdf.Layer.FindOrOpen(str(built["gaze"].path))
    codes = np.array(gaze.ListTimeSamplesForPath("/Face/Eyes/Left.xformOp:orient:gaze"))
    np.testing.assert_array_equal(codes, np.arange(901.0))  # frame i at time code i exactly
    stage = Usd.Stage.Open(str(root.path))
    assert stage.GetTimeCodesPerSecond() == 60 and (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, 900)
    eye = UsdGeom.Xformable(stage.GetPrimAtPath("/Face/Eyes/Left"))
    a, b = (np.array(eye.ComputeLocalToWorldTransform(t).ExtractRotationMatrix()) for t in (0, 450))
    assert np.abs(a - b).max() > 1e-3  # the eye looks around
    pose = built["eyes"].extra["poses"]["left"]
    centre = np.array(eye.ComputeLocalToWorldTransform(450).ExtractTranslation())
    np.testing.assert_allclose(centre, pose.center, atol=1e-4)  # gaze turns about the globe's centre


def test_blinks_close_the_lids_fully_without_entering_the_eyeballs(built):
    d = built["dir"]
    assert built["motion"].metrics["lowest_lid_clearance_mm"] >= 0.0
    layer = Sdf.Layer.FindOrOpen(str(d / "gaze.usdc"))
    path = Sdf.Path("/Face/Eyes/Left.usdface:lidUpper")
    times = np.array(layer.ListTimeSamplesForPath(path))
    upper = np.array([layer.QueryTimeSample(path, t) for t in times])
    closed = float(times[np.argmin(upper)])
    assert built["gaze"].metrics["blinks"] >= 1
    stage = Usd.Stage.Open(str(d / "motion.usdc"))
    pts = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr().Get(closed))
    m = built["eyes"].extra["mesh"]
    for side in ("left", "right"):
        pose = built["eyes"].extra["poses"][side]
        areas = []
        for p in (m["points"], pts):
            # the opening in (x, elevation arc) of the eye's frame: the lids turn about its X axis
            q = (p[m["openings"][side]] - pose.center) @ pose.rotation
            x, arc = q[:, 0], np.arctan2(q[:, 1], q[:, 2]) * pose.radius
            areas.append(0.5 * abs(np.dot(x, np.roll(arc, 1)) - np.dot(arc, np.roll(x, 1))))
            width = x.max() - x.min()
        print(f"{side}: opening {areas[0]:.1f} mm^2 open, {areas[1]:.1f} mm^2 at the blink's frame {closed:g} "
              f"(mean gap {areas[1] / width:.2f} mm over {width:.1f} mm)")
        # shut: the margins meet, apart by about their two tear-film gaps
        assert areas[0] > 60 and areas[1] < 0.1 * areas[0] and areas[1] / width < 0.6


def test_bad_input_is_one_line(built, tmp_path):
    d = built["dir"]
    with pytest.raises(UsdFaceError, match="stitched already"):
        run_stage("eyes", {"geometry": built["eyes"].path}, tmp_path / "e.usda")
    with pytest.raises(UsdFaceError, match="has no eyeball at /Face/Eyes/Left"):
        run_stage("gaze", {"eyes": d / "geometry.usda"}, tmp_path / "g.usdc")
    with pytest.raises(UsdFaceError, match="runs backwards"):
        run_stage("gaze", {"eyes": built["eyes"].path}, tmp_path / "g.usdc", frames="10:5")
    with pytest.raises(UsdFaceError, match="fps must be > 0"):
        run_stage("gaze", {"eyes": built["eyes"].path}, tmp_path / "g.usdc", fps=0.0)
    with pytest.raises(UsdFaceError, match="stitched skin"):
        run_stage("motion", {"eyes": d / "geometry.usda", "gaze": built["gaze"].path}, tmp_path / "m.usdc")
    # a geometry layer without the eye features
    from pxr import Vt

    stage = Usd.Stage.Open(str(d / "geometry.usda"))
    prim = stage.GetPrimAtPath("/Face/Skin/Mesh")
    names = list(prim.GetAttribute("usdface:featureNames").Get())
    idx = list(prim.GetAttribute("usdface:featureIndices").Get())
    keep = [i for i, n in enumerate(names) if not n.startswith("palpebrale")]
    prim.GetAttribute("usdface:featureNames").Set(Vt.TokenArray([names[i] for i in keep]))
    prim.GetAttribute("usdface:featureIndices").Set(Vt.IntArray([idx[i] for i in keep]))
    stage.GetRootLayer().Export(str(tmp_path / "nofeatures.usda"))
    stage.GetRootLayer().Reload()  # leave the module's geometry layer as it was on disk
    with pytest.raises(UsdFaceError, match="lacks the features the eyes need: palpebrale_superius_l"):
        run_stage("eyes", {"geometry": tmp_path / "nofeatures.usda"}, tmp_path / "e.usda")
    assert not (tmp_path / "e.usda").exists() and not (tmp_path / "g.usdc").exists()


def test_a_take_longer_than_max_frames_goes_to_value_clips_and_a_shorter_rerun_removes_them(built, tmp_path):
    d = built["dir"]
    inline = Usd.Stage.Open(str(d / "motion.usdc"))
    ref = UsdGeom.Mesh(inline.GetPrimAtPath("/Face/Skin/Mesh"))
    out = tmp_path / "motion.usdc"
    r = run_stage("motion", {"eyes": built["eyes"].path, "gaze": built["gaze"].path}, out, max_frames=400)
    assert r.metrics["clips"] == 3 and r.metrics["frames"] == built["motion"].metrics["frames"]
    assert {k for k in r.products if k.startswith("clip_")} == {"clip_0000", "clip_0001", "clip_0002"}
    stage = Usd.Stage.Open(str(out))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    for t in (0.0, 399.0, 400.0, 777.0, float(built["motion"].metrics["frames"] - 1)):
        np.testing.assert_array_equal(np.array(mesh.GetPointsAttr().Get(t)), np.array(ref.GetPointsAttr().Get(t)))
        np.testing.assert_allclose(np.array(mesh.GetNormalsAttr().Get(t)), np.array(ref.GetNormalsAttr().Get(t)),
                                   atol=1e-6)
    assert not [p for p in validate.check_file(out) if p.severity == validate.ERROR]
    r2 = run_stage("motion", {"eyes": built["eyes"].path, "gaze": built["gaze"].path}, out, max_frames=400,
                   frames="0:500")
    assert r2.metrics["clips"] == 2
    assert sorted(p.name for p in (out.parent / "motion.clips").iterdir()) == ["clip_0000.usdc", "clip_0001.usdc"]


def test_the_eyes_layer_keeps_the_proxy_and_its_lids_blink_with_the_skin(built):
    """The eyes layer re-authors the geometry layer's proxy and the lod variants; its stitched skin has the
    displayColor variants for its own vertex count; the lids-only motion turns the proxy's lids as the skin's
    (a vertex the stitch kept moves exactly as its skin vertex), everything else stays at rest."""
    d = built["dir"]
    eyes, geo = Usd.Stage.Open(str(d / "eyes.usda")), Usd.Stage.Open(str(d / "geometry.usda"))
    rest = np.array(UsdGeom.Mesh(eyes.GetPrimAtPath("/Face/Skin/Proxy")).GetPointsAttr().Get())
    np.testing.assert_array_equal(rest, np.array(UsdGeom.Mesh(geo.GetPrimAtPath("/Face/Skin/Proxy"))
                                                 .GetPointsAttr().Get()))
    assert eyes.GetPrimAtPath("/Face/Skin").GetVariantSet("lod").GetVariantNames() == ["full", "proxy"]
    skin = eyes.GetPrimAtPath("/Face/Skin/Mesh")
    n_skin = len(UsdGeom.Mesh(skin).GetPointsAttr().Get())
    skin.GetVariantSet("displayColor").SetVariantSelection("fitError")
    assert len(UsdGeom.PrimvarsAPI(skin).GetPrimvar("displayColor").Get()) == n_skin
    from_face = np.array(UsdGeom.PrimvarsAPI(skin).GetPrimvar("fromFace").Get())
    kept = np.flatnonzero((from_face >= 0) & (from_face < len(rest)))
    layer = Sdf.Layer.FindOrOpen(str(d / "gaze.usdc"))
    path = Sdf.Path("/Face/Eyes/Left.usdface:lidUpper")
    times = np.array(layer.ListTimeSamplesForPath(path))
    closed = float(times[np.argmin([layer.QueryTimeSample(path, t) for t in times])])
    motion = Usd.Stage.Open(str(d / "motion.usdc"))
    proxy_pts = UsdGeom.Mesh(motion.GetPrimAtPath("/Face/Skin/Proxy")).GetPointsAttr()
    assert len(proxy_pts.GetTimeSamples()) == built["motion"].metrics["frames"]
    shut = np.array(proxy_pts.Get(closed))
    skin_shut = np.array(UsdGeom.Mesh(motion.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr().Get(closed))
    np.testing.assert_allclose(shut[from_face[kept]], skin_shut[kept], atol=1e-4)
    move = np.linalg.norm(shut - rest, axis=1)
    print(f"proxy at the blink: {int((move > 0.5).sum())} of {len(rest)} vertices move, at most {move.max():.2f} mm")
    assert move.max() > 2.0  # the lids close
    far = np.min([np.linalg.norm(rest - built["eyes"].extra["poses"][s].center, axis=1) for s in ("left", "right")],
                 axis=0) > 30.0
    assert far.any() and move[far].max() < 1e-6  # no marker motion here: only the lids move


def test_the_lids_alone_from_the_command_line(built, tmp_path, cli):
    """``usdface motion --eyes E --gaze G`` (the lids alone, no markers) runs; the old positional form still
    does, with its deprecation warning, and writes the same points."""
    eyes, gaze = str(built["eyes"].path), str(built["gaze"].path)
    new = cli("motion", "--eyes", eyes, "--gaze", gaze, "--frames", "0:12", "-o", tmp_path / "new.usdc")
    assert new.returncode == 0, new.stderr
    assert "warning" not in new.stderr
    old = cli("motion", eyes, "--gaze", gaze, "--frames", "0:12", "-o", tmp_path / "old.usdc")
    assert old.returncode == 0, old.stderr
    assert "give the eyes layer with --eyes" in old.stderr
    both = cli("motion", eyes, "--eyes", eyes, "--gaze", gaze, "-o", tmp_path / "both.usdc")
    assert both.returncode != 0 and "give the eyes layer once" in both.stderr
    samples = [Sdf.Layer.FindOrOpen(str(tmp_path / f"{n}.usdc")).QueryTimeSample("/Face/Skin/Mesh.points", 8.0)
               for n in ("new", "old")]
    assert samples[0] is not None and len(samples[0]) == len(built["eyes"].extra["mesh"]["points"])
    np.testing.assert_array_equal(np.asarray(samples[0]), np.asarray(samples[1]))
