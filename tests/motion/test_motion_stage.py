"""The motion stage's marker path end to end on the simulator's take (issue 11), against its ground truth:
the layer valid and timed as the take, normals recomputed per frame, the deformed face against the true
surface (rigid head motion removed), the markers reproduced with the inverse unclamped, no triangle flips,
the stabilised head motion against the true one, value clips for a long take, and bad input as one line."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from conftest import REPO, run_fit, run_stage
from usdface.errors import UsdFaceError
from usdface.geometry.query import closest_points
from usdface.io.markers import read_markers, write_c3d
from usdface.simulators import subject
from usdface.usd import validate

FRAMES, MARKERS, RATE = 50, 80, 25.0  # 2 s: past the neutral lead-in, speech and jaw motion
REPO_DATA = pathlib.Path(REPO) / "tests" / "data"


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """The sample subject (seed 0) fitted and stitched (the rest face), and a short take of it."""
    d = tmp_path_factory.mktemp("motion_stage")
    # its own (not shared): no other module needs this rest face at level 3, nor this take
    paths = subject.make_subject(d / "subject", seed=0, noise_mm=0.2)
    run_fit(paths["scan"], paths["landmarks"], d / "geometry.usda")
    eyes = run_stage("eyes", {"geometry": d / "geometry.usda"}, d / "eyes.usda", seed=3)
    (d / "take").mkdir()
    run_stage("motion-sample", {}, d / "take" / "markers.c3d", seed=0, frame_count=FRAMES, markers=MARKERS, rate=RATE)
    return {"dir": d, "face": eyes.path, "c3d": d / "take" / "markers.c3d", "map": d / "take" / "map.json",
            "truth": np.load(d / "take" / "truth.npz")}


def _frames(path):
    """Time codes (F,), points and normals (F, V, 3) of the composed motion layer, and its stage."""
    stage = Usd.Stage.Open(str(path))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    times = np.array(mesh.GetPointsAttr().GetTimeSamples())
    pts = np.array([np.array(mesh.GetPointsAttr().Get(t)) for t in times])
    nrm = np.array([np.array(mesh.GetNormalsAttr().Get(t)) for t in times])
    return times, pts, nrm, stage


def _rest(face):
    stage = Usd.Stage.Open(str(face))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    return np.array(mesh.GetPointsAttr().Get()), np.array(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)


def _kabsch(a, b):
    """R, t with b ~ R a + t."""
    ca, cb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


def _truth_errors(take, pts):
    """Per-frame (RMS, p95) of the vertex displacement error against the true surface (mm), and the same
    figures for 'nothing moves' (the motion's own size)."""
    tr = take["truth"]
    rest_pts, faces = _rest(take["face"])
    T = tr["truth_points"]
    tris = tr["face_triangles"]
    # the fitted face's frame onto the truth's head frame (the fit's small rigid offset), closest-point Kabsch
    R, t = np.eye(3), np.zeros(3)
    for _ in range(3):
        near = closest_points(rest_pts @ R.T + t, T[0], tris)[3]
        d = np.linalg.norm(rest_pts @ R.T + t - near, axis=1)
        ok = d < 2.0
        R, t = _kabsch(rest_pts[ok], near[ok])
    _, tri, bary, near = closest_points(rest_pts @ R.T + t, T[0], tris)
    corners = tris[tri]
    # vertices whose corresponding point lies in the face region proper, near the truth surface
    ok = tr["in_region"][corners].all(1) & (np.linalg.norm(rest_pts @ R.T + t - near, axis=1) < 2.0)
    true_d = np.einsum("vk,fvkj->fvj", bary[ok], T[:, corners[ok]]) - near[ok]
    ours_d = (pts[:, ok] - rest_pts[ok]) @ R.T
    err = np.linalg.norm(ours_d - true_d, axis=2)
    still = np.linalg.norm(true_d, axis=2)
    rms = lambda e: np.sqrt((e ** 2).mean(1))  # noqa: E731
    return rms(err), np.percentile(err, 95, axis=1), rms(still), np.percentile(still, 95, axis=1), int(ok.sum()), R, t


def test_markers_drive_the_face_end_to_end(take, cli, tmp_path):
    out = tmp_path / "motion.usdc"
    r = cli("motion", take["c3d"], "--face", take["face"], "--map", take["map"], "-o", out)
    assert r.returncode == 0, r.stderr
    assert not [p for p in validate.check_file(out) if p.severity == validate.ERROR]
    assert (tmp_path / "motion.head.usda").exists()
    times, pts, nrm, stage = _frames(out)
    first = read_markers(take["c3d"]).first_frame
    np.testing.assert_array_equal(times, first + np.arange(FRAMES))
    assert stage.GetTimeCodesPerSecond() == RATE
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (first, first + FRAMES - 1)
    # normals recomputed: they follow the points (a rest normal would not change)
    rest_pts, faces = _rest(take["face"])
    moved = np.linalg.norm(pts - rest_pts, axis=2).max(0) > 1.0
    turn = np.degrees(np.arccos(np.clip((nrm[0] * nrm).sum(2), -1, 1)))[:, moved]
    assert moved.sum() > 100 and turn.max() > 5.0
    tri_n = np.cross(pts[:, faces[:, 1]] - pts[:, faces[:, 0]], pts[:, faces[:, 2]] - pts[:, faces[:, 0]])
    vn = nrm[:, faces].mean(2)
    assert ((tri_n * vn).sum(2) > 0).mean() > 0.999
    # against the ground truth
    err_rms, err_p95, still_rms, still_p95, n, _, _ = _truth_errors(take, pts)
    worst = int(np.argmax(still_rms))
    print(f"{n} vertices compared; vertex error RMS per frame: median {np.median(err_rms):.3f}, max "
          f"{err_rms.max():.3f} mm; p95 max {err_p95.max():.3f} mm; the motion itself: RMS max "
          f"{still_rms.max():.3f}, p95 max {still_p95.max():.3f} mm (frame {worst}: error RMS "
          f"{err_rms[worst]:.3f}, p95 {err_p95[worst]:.3f})")
    assert n > 3000
    assert still_p95.max() > 3.0  # the take moves the face: the bounds below mean something
    assert err_rms.max() < 0.35 * still_rms.max() and err_p95.max() < 0.4 * still_p95.max()
    # measured (seed 0, 80 markers, 0.2 mm noise): RMS median 0.58, max 1.08 mm; p95 max 2.1 mm (the motion: 4.0, 10.9)
    assert np.median(err_rms) < 0.9 and err_rms.max() < 1.5 and err_p95.max() < 3.0
    # triangle flips: the above/below rule fades out at its regions' edges, so none tear at the mouth corners
    # or the inner canthi (the hard rule flipped up to 20 a frame there); with this take's 80 markers a few
    # slivers still flip (measured: at most 3 of 32,982 in a frame, 4 in all; 150 markers: none,
    # benchmarks/motion_eval.py)
    rest_n = np.cross(rest_pts[faces[:, 1]] - rest_pts[faces[:, 0]], rest_pts[faces[:, 2]] - rest_pts[faces[:, 0]])
    flipped = (tri_n * rest_n).sum(2) <= 0
    from usdface.usd import mesh as usdmesh
    rest_stage = Usd.Stage.Open(str(take["face"]))
    feats, _ = usdmesh.read_face_structure(rest_stage.GetPrimAtPath("/Face/Skin/Mesh"))
    corners = rest_pts[[feats[k] for k in ("cheilion_l", "cheilion_r", "endocanthion_l", "endocanthion_r")]]
    where = rest_pts[faces[flipped.any(0)]].mean(1)
    print(f"triangle flips: at most {flipped.sum(1).max()} a frame, {flipped.any(0).sum()} triangles in all")
    assert flipped.sum(1).max() <= 5
    near = np.linalg.norm(where[:, None] - corners[None], axis=2).min(1) < 5.0
    print(f"  of which {near.sum()} within 5 mm of the mouth corners / inner canthi")
    assert near.sum() == 0


def test_head_motion_layer_matches_the_true_head_motion(take, tmp_path):
    res = run_stage("motion", {"markers": take["c3d"], "face": take["face"], "map": take["map"]},
                    tmp_path / "motion.usdc")
    assert res.metrics["stabilisers_used_min"] >= 3
    times, pts, _, _ = _frames(res.path)
    *_, Rf, tf = _truth_errors(take, pts[:1])
    head = Usd.Stage.Open(str(tmp_path / "motion.head.usda"))
    xf = UsdGeom.Xformable(head.GetPrimAtPath("/Face"))
    H = take["truth"]["head_to_world"]
    assert not [p for p in validate.check_file(tmp_path / "motion.head.usda") if p.severity == validate.ERROR]
    # its quality figures are the stabilisation's (markers, millimetres), not a tracker's corners and pixels
    from usdface.usd.capture import read_head_motion

    hm = read_head_motion(tmp_path / "motion.head.usda")
    assert hm["source"] == "stabilise" and hm["markers"].min() >= 3 and 0 < hm["rms_mm"].max() < 2.0
    assert not head.GetPrimAtPath("/Face").HasAttribute("usdface:track:rmsPx")
    worst_deg, worst_mm = 0.0, 0.0
    F = np.eye(4)
    F[:3, :3], F[:3, 3] = Rf, tf  # face -> head frame
    for k, tc in enumerate(times):
        G = np.array(xf.ComputeLocalToWorldTransform(tc)).T  # USD's row vectors
        truth = np.linalg.inv(H[0]) @ H[k]  # rest -> frame k, in the head frame
        Gh = F @ G @ np.linalg.inv(F)
        c = np.clip((np.trace(Gh[:3, :3] @ truth[:3, :3].T) - 1) / 2, -1, 1)
        worst_deg = max(worst_deg, float(np.degrees(np.arccos(c))))
        worst_mm = max(worst_mm, float(np.abs(Gh[:3, 3] - truth[:3, 3]).max()))
    print(f"head motion: worst rotation error {worst_deg:.3f} deg, translation {worst_mm:.3f} mm")
    assert worst_deg < 1.0 and worst_mm < 1.5


def test_the_clamp_keeps_the_skin_whole_and_long_takes_go_to_clips(take, tmp_path):
    for sub in "abc":  # a stage run never creates the folder it writes into
        (tmp_path / sub).mkdir()
    inline = run_stage("motion", {"markers": take["c3d"], "face": take["face"], "map": take["map"]},
                       tmp_path / "a" / "motion.usdc", clamp=1e6)
    clamped = run_stage("motion", {"markers": take["c3d"], "face": take["face"], "map": take["map"]},
                        tmp_path / "c" / "motion.usdc")
    for name, res in (("unclamped", inline), ("clamped (M = 1.5)", clamped)):
        print(f"{name}: marker residual RMS {res.metrics['marker_residual_rms_mm']:.4f}, max "
              f"{res.metrics['marker_residual_max_mm']:.4f} mm; folded at most {res.metrics['folded_triangles_max']}")
    # the paper's reason for the clamp (section 4.1): A's small singular values blow the controls up; unclamped
    # the skin folds (measured: 7,402 triangles in the worst frame), clamped not at all
    assert inline.metrics["folded_triangles_max"] > 1000 and clamped.metrics["folded_triangles_max"] == 0
    # and the clamped surface passes the markers within 0.3 mm RMS (measured 0.279). The unclamped one is no
    # closer (0.258 with the seam's old slivers, 0.353 without): the skin's rows of W carry the taper and the
    # side rule, A's do not, and A^-1's large components amplify that difference
    assert clamped.metrics["marker_residual_rms_mm"] < 0.3
    clipped = run_stage("motion", {"markers": take["c3d"], "face": take["face"], "map": take["map"]},
                        tmp_path / "b" / "motion.usdc", clamp=1e6, max_frames=16)
    assert clipped.metrics["clips"] == 4 and len(list((tmp_path / "b" / "motion.clips").glob("*.usdc"))) == 4
    assert not [p for p in validate.check_file(clipped.path) if p.severity == validate.ERROR]
    ta, pa, na, _ = _frames(inline.path)
    tb, pb, nb, _ = _frames(clipped.path)
    np.testing.assert_array_equal(ta, tb)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(na, nb)


def _c3d(path, take, edit):
    """A copy of the take's C3D with ``edit(names, positions)`` -> (names, positions) applied."""
    t = read_markers(take["c3d"])
    names, pos = edit(list(t.names), t.read_all().astype(np.float64))
    write_c3d(path, names, pos, t.rate)
    return path


def test_bad_input_is_one_line_and_writes_nothing(take, tmp_path, cli):
    out = tmp_path / "motion.usdc"
    out.write_bytes(b"#usda 1.0\n")  # an existing layer: a failed run leaves it untouched
    before = out.read_bytes()
    mp = json.loads(take["map"].read_text())
    stab = mp["stabilise"]

    def fails(c3d, mapping=None, match=None, **params):
        with pytest.raises(UsdFaceError, match=match) as e:
            run_stage("motion", {"markers": c3d, "face": take["face"], "map": mapping or take["map"]}, out, **params)
        assert "\n" not in str(e.value)
        assert out.read_bytes() == before and not (tmp_path / "motion.head.usda").exists()
        return str(e.value)

    lacking = _c3d(tmp_path / "lacking.c3d", take, lambda n, p: (n[1:], p[:, 1:]))
    print(fails(lacking, match="M001"))
    # every marker at one point (a broken take): one line at the rest frame's alignment, and in any later frame
    one = _c3d(tmp_path / "one.c3d", take, lambda n, p: (n, np.broadcast_to(p[:1, :1], p.shape).copy()))
    assert "at one point" in fails(one)
    late = _c3d(tmp_path / "late.c3d", take, lambda n, p: (n, np.concatenate([p[:3], np.broadcast_to(
        p[3:4, :1], p[3:].shape)])))
    assert "stabilising markers are at one point" in fails(late)
    typo = tmp_path / "typo.json"  # a feature the face does not have is the map's error, not silently dropped
    feats = dict(mp["features"])
    name, marker = next(iter(feats.items()))
    typo.write_text(json.dumps({**mp, "features": {**{k: v for k, v in feats.items() if k != name},
                                                   name + "_x": marker}}))
    assert name + "_x" in fails(take["c3d"], typo, match="does not have")
    few = tmp_path / "few.json"
    few.write_text(json.dumps({**mp, "features": dict(list(mp["features"].items())[:5])}))
    print(fails(take["c3d"], few, match="few.json.*6"))

    def no_stab(n, p):
        p[7, [n.index(s) for s in stab]] = np.nan
        return n, p
    print(fails(_c3d(tmp_path / "nostab.c3d", take, no_stab), match="nostab.c3d.*fewer than 3"))

    def off(n, p):
        p[:, n.index("M040")] += (0.0, 0.0, 50.0)  # 50 mm in front of the face, in every frame
        return n, p
    print(fails(_c3d(tmp_path / "off.c3d", take, off), match="M040.*off the face"))

    def nan(n, p):
        p[:, n.index("M041")] = np.nan
        return n, p
    print(fails(_c3d(tmp_path / "nan.c3d", take, nan), match="M041.*missing in every frame"))
    # through the CLI: one line, no traceback, non-zero status
    r = cli("motion", tmp_path / "nan.c3d", "--face", take["face"], "--map", take["map"], "-o", out)
    assert r.returncode != 0 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert out.read_bytes() == before
    # the head companion's path is a folder: refused before the commit, nothing half-written, no journal left
    (tmp_path / "motion.head.usda").mkdir()
    with pytest.raises(UsdFaceError, match="folder"):
        run_stage("motion", {"markers": take["c3d"], "face": take["face"], "map": take["map"]}, out, frames="0:3")
    assert out.read_bytes() == before and not list((tmp_path / "motion.head.usda").iterdir())
    assert not [p for p in tmp_path.rglob("*") if "usdface~" in p.name or p.name.startswith("journal")]


def test_a_real_style_take_with_only_its_map(take, cli, tmp_path):
    """tests/data/markers: 40 markers named as a Vicon facial set (tests/io/markers_fixture.py), in centimetres,
    at 60 Hz, first frame 1201, gaps (one marker missing in the rest frame), a Z-up lab frame, on a generic head
    (not this subject: its markers sit up to ~11 mm off this face, hence --max-distance 20)."""
    data = REPO_DATA / "markers"
    out = tmp_path / "motion.usdc"
    r = cli("motion", data / "face_vicon_cm.c3d", "--face", take["face"], "--map", data / "map.json", "-o", out,
            "--max-distance", "20")
    assert r.returncode == 0, r.stderr
    assert "LLLP (frame 5)" in r.stdout  # missing at the rest frame: taken from the nearest frame showing it
    from pxr import Usd

    st = Usd.Stage.Open(str(out))
    assert st.GetTimeCodesPerSecond() == 60 and st.GetStartTimeCode() == 1201
    pts = st.GetPrimAtPath("/Face/Skin/Mesh").GetAttribute("points")
    a, b = (np.asarray(pts.Get(t)) for t in (1201, 1260))
    assert np.isfinite(a).all() and 0.5 < np.abs(a - b).max() < 30.0  # the face moves, within reason
    # the head layer beside it holds the take's rigid head motion, /Face the identity at the rest frame
    head = Usd.Stage.Open(str(tmp_path / "motion.head.usda"))
    m = np.array(head.GetPrimAtPath("/Face").GetAttribute("xformOp:translate").Get(1201))
    assert np.linalg.norm(m) < 1e-6


def _composed(tmp_path, motion, face, lod):
    """A root over the motion layer and the rest face (its geometry layer too), ``lod`` selected."""
    from pxr import Sdf

    root = Sdf.Layer.CreateNew(str(pathlib.Path(motion).with_name(f"root_{lod}.usda")))
    root.subLayerPaths = [str(motion), str(face), str(pathlib.Path(face).with_name("geometry.usda"))]
    root.timeCodesPerSecond = root.framesPerSecond = RATE  # the take's rate: its time codes unscaled
    root.Save()
    stage = Usd.Stage.Open(root.identifier)
    stage.GetPrimAtPath("/Face/Skin").GetVariantSet("lod").SetVariantSelection(lod)
    return stage


def test_the_proxy_moves_with_the_skin_under_lod_proxy_inline_and_in_clips(take, tmp_path):
    """lod=proxy on the composed animated asset shows the proxy moving; every proxy vertex the stitch kept
    (fromFace) moves exactly as its skin vertex (the same controls q_t, the same weights: an independent check
    through the render mesh, tested against the truth above); value clips give the same proxy points."""
    from usdface.render import adapter

    for sub in "ab":  # a stage run never creates the folder it writes into
        (tmp_path / sub).mkdir()
    inline = run_stage("motion", {"markers": take["c3d"], "face": take["face"], "map": take["map"]},
                       tmp_path / "a" / "motion.usdc", frames="0:11")
    clipped = run_stage("motion", {"markers": take["c3d"], "face": take["face"], "map": take["map"]},
                        tmp_path / "b" / "motion.usdc", frames="0:11", max_frames=5)
    assert inline.metrics["proxy_vertices"] > 0 and clipped.metrics["clips"] == 3
    # 0:11 of a take that starts at frame 1 reaches before it: cut to the take, and said so
    assert "--frames 0:11 reaches beyond the take (1:50): wrote its frames 1:11" in inline.notes, inline.notes
    got, times = {}, None
    for name, res in (("inline", inline), ("clips", clipped)):
        stage = _composed(tmp_path, res.path, take["face"], "proxy")
        proxy = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Proxy"))
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
        if times is None:  # the inline layer's samples (a clip set adds its clips' boundaries)
            times = proxy.GetPointsAttr().GetTimeSamples()
            assert len(times) == res.metrics["frames"] >= 10
        got[name] = np.array([np.array(proxy.GetPointsAttr().Get(t)) for t in times])
        skin = np.array([np.array(mesh.GetPointsAttr().Get(t)) for t in times])
        prims, _ = adapter.renderable_prims(stage, times[6])
        assert [str(p.GetPath()) for p in prims if "Skin" in str(p.GetPath())] == ["/Face/Skin/Proxy"]
    np.testing.assert_array_equal(got["inline"], got["clips"])
    face = Usd.Stage.Open(str(take["face"]))
    rest = np.array(UsdGeom.Mesh(face.GetPrimAtPath("/Face/Skin/Proxy")).GetPointsAttr().Get())
    move = np.linalg.norm(got["inline"] - rest[None], axis=2)
    print(f"proxy: {rest.shape[0]} vertices, largest motion {move.max():.2f} mm, mean {move.mean():.3f} mm")
    assert move.max() > 1.0  # it moves (speech and jaw motion)
    from_face = np.array(UsdGeom.PrimvarsAPI(face.GetPrimAtPath("/Face/Skin/Mesh")).GetPrimvar("fromFace").Get())
    kept = np.flatnonzero((from_face >= 0) & (from_face < len(rest)))
    assert len(kept) > 0.8 * len(rest)
    np.testing.assert_allclose(rest[from_face[kept]], _rest(take["face"])[0][kept], atol=1e-5)
    np.testing.assert_allclose(got["inline"][:, from_face[kept]], skin[:, kept], atol=1e-4)
    # the vertices the stitch cut (inside the eyes' ellipsoids) follow their nearest skin vertex
    cut = np.setdiff1d(np.arange(len(rest)), from_face[kept])
    print(f"proxy: {len(cut)} vertices cut by the stitch")


def test_the_rest_face_given_as_several_layers_is_their_composition(take, tmp_path):
    """``--face A B`` (a recipe's ``face = ["@mouth", "@eyes"]``): the motion reads the layers' composition,
    strongest first. An over of the skin's taper, stronger than the eyes layer, changes the motion; the same
    over weaker than it changes nothing (the points equal the eyes layer's own run's, bit for bit)."""
    from pxr import Sdf, Vt

    stage = Usd.Stage.Open(str(take["face"]))
    taper = np.array(stage.GetPrimAtPath("/Face/Skin/Mesh").GetAttribute("primvars:taper").Get())
    assert taper.min() < 0.5 < taper.max()  # the eyes layer's taper holds the lids: an over of it matters
    over = Sdf.Layer.CreateNew(str(tmp_path / "over.usda"))
    over.pseudoRoot.SetInfo("metersPerUnit", 0.001)
    over.pseudoRoot.SetInfo("upAxis", "Y")
    mesh = Sdf.CreatePrimInLayer(over, "/Face/Skin/Mesh")
    mesh.specifier = Sdf.SpecifierOver
    attr = Sdf.AttributeSpec(mesh, "primvars:taper", Sdf.ValueTypeNames.FloatArray)
    attr.default = Vt.FloatArray.FromNumpy(np.ones_like(taper, np.float32))
    over.Save()
    base = {"markers": take["c3d"], "map": take["map"]}
    runs = {}
    for name, face in (("one", take["face"]), ("over", [tmp_path / "over.usda", take["face"]]),
                       ("under", [take["face"], tmp_path / "over.usda"])):
        (tmp_path / name).mkdir()
        run_stage("motion", {**base, "face": face}, tmp_path / name / "motion.usdc", frames="1:12")
        runs[name] = _frames(tmp_path / name / "motion.usdc")[1]
    np.testing.assert_array_equal(runs["under"], runs["one"])
    assert np.abs(runs["over"] - runs["one"]).max() > 0.05  # the stronger over's taper drove the lids' skin


def test_a_capture_of_a_similar_face_given_as_the_source_face_plays_exactly(take, tmp_path):
    """The take captured on another face S(rest) (S a similarity: scale 1.15, turned 12 degrees about the up axis,
    moved), with S(rest) given as ``--source-face``: the markers register on the source, their places and
    displacements are carried onto the rest face through the shared topology, and the motion is the rest face's
    own take played as captured (``--retarget none``), to float32 precision, through the local surface frames
    and through one similarity alike. The head layer's motion too."""
    from pxr import Vt
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("y", 12, degrees=True).as_matrix()
    s, t = 1.15, np.array([8.0, -30.0, 12.0])
    src = Usd.Stage.Open(str(take["face"]))
    src.Export(str(tmp_path / "source.usda"))
    src = Usd.Stage.Open(str(tmp_path / "source.usda"))
    for path in ("/Face/Skin/Mesh", "/Face/Skin/Proxy"):
        attr = src.GetPrimAtPath(path).GetAttribute("points")
        attr.Set(Vt.Vec3fArray.FromNumpy((s * np.asarray(attr.Get(), np.float64) @ R.T + t).astype(np.float32)))
    src.Save()
    m = read_markers(take["c3d"])
    pos = np.concatenate([p for _, p in m.chunks(512)]).astype(np.float64)
    write_c3d(tmp_path / "source.c3d", m.names, (s * pos @ R.T + t).astype(np.float32), m.rate,
              first_frame=m.first_frame)
    runs = {}
    for name, inputs, params in (("none", {"markers": take["c3d"], "face": take["face"]}, {"retarget": "none"}),
                                 ("local", {"markers": tmp_path / "source.c3d", "face": take["face"],
                                            "source_face": tmp_path / "source.usda"}, {"retarget": "local"}),
                                 ("global", {"markers": tmp_path / "source.c3d", "face": take["face"],
                                             "source_face": tmp_path / "source.usda"}, {})):
        (tmp_path / name).mkdir()
        res = run_stage("motion", {**inputs, "map": take["map"]}, tmp_path / name / "motion.usdc", frames="1:20",
                        **params)
        head_stage = Usd.Stage.Open(str(tmp_path / name / "motion.head.usda"))  # held: the prim needs it
        head = head_stage.GetPrimAtPath("/Face").GetAttribute("xformOp:translate")
        runs[name] = (_frames(res.path)[1], np.array([head.Get(f) for f in range(m.first_frame + 1,
                                                                                  m.first_frame + 20)]), res)
    assert [runs[k][2].metrics["retarget"] for k in ("local", "global")] == ["source face, local",
                                                                             "source face, global"]
    moved = np.abs(runs["none"][0] - runs["none"][0][0]).max()
    assert moved > 1.0  # the take moves the face: the equalities below are not of a still face
    for name in ("local", "global"):
        print(f"{name}: points within {np.abs(runs[name][0] - runs['none'][0]).max():.2e} mm, head within "
              f"{np.abs(runs[name][1] - runs['none'][1]).max():.2e} mm of the take played on its own face")
        np.testing.assert_allclose(runs[name][0], runs["none"][0], atol=2e-3)
        np.testing.assert_allclose(runs[name][1], runs["none"][1], atol=2e-3)
    # the performer's face may be an unstitched fitted mesh too (its vertices are the shared topology's): here the
    # rest face's own geometry layer, with the take captured on it, plays as the take on the stitched face does,
    # but for the lid skin the stitch changed (the markers there go by the similarity between the faces)
    (tmp_path / "geometry").mkdir()
    res = run_stage("motion", {"markers": take["c3d"], "face": take["face"], "map": take["map"],
                               "source_face": take["dir"] / "geometry.usda"}, tmp_path / "geometry" / "motion.usdc",
                    frames="1:20")
    pts = _frames(res.path)[1]
    print(f"geometry layer as the source: within {np.abs(pts - runs['none'][0]).max():.3f} mm of the stitched face's")
    assert res.metrics["retarget"] == "source face, global"
    assert np.abs(pts - runs["none"][0]).max() < 0.1  # measured 0.033 mm
    # --source-face with --retarget none is refused in one line
    with pytest.raises(UsdFaceError, match="retarget none"):
        run_stage("motion", {"markers": tmp_path / "source.c3d", "face": take["face"], "map": take["map"],
                             "source_face": tmp_path / "source.usda"}, tmp_path / "x.usdc", retarget="none")
