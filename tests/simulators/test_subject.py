"""The synthetic subject: its identity, exact surface, landmarks and the files make_subject writes."""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np

from usdface.geometry import query
import pytest

from usdface.errors import UsdFaceError
from usdface.geometry.basemesh import FEATURE_NAMES
from usdface.geometry.topology import build_topology
from usdface.simulators import makehuman, subject
from conftest import REPO


@pytest.fixture(scope="module")
def subj():
    return subject.subject_head(0)


def face_vertices_mask(head):
    """Skin vertices of the front of the head (a fixed box in the base frame)."""
    p = head.points[: head.n_skin]
    return (p[:, 1] > -115) & (p[:, 1] < 70) & (p[:, 2] > -30)


def test_shipped_head_data():
    head = makehuman.load_head()
    path = makehuman.DEFAULT_PATH
    assert path.stat().st_size < 4e6
    assert (path.parent / "NOTICE.md").is_file()  # the licence note travels with the package data
    # the generator writes the package data (its default output is where the package reads it from)
    script = (pathlib.Path(REPO) / "scripts" / "derive" / "subject" / "make_head_data.py").read_text()
    assert 'OUT = ROOT / "usdface" / "resources" / "subject" / "head.npz"' in script
    assert head.faces.max() < head.n_skin and len(head.eye_r) and len(head.eye_l)
    cats = {n.split("/")[0] for n in head.target_names}
    assert {"head", "nose", "mouth", "chin", "cheek", "eyes", "eyebrows", "forehead", "ears", "macrodetails"} <= cats
    # base frame: millimetres, origin between the eyeballs, face towards +Z, right eye at -X
    eye_r, eye_l = head.points[head.eye_r].mean(0), head.points[head.eye_l].mean(0)
    assert np.linalg.norm(0.5 * (eye_r + eye_l)) < 3.0
    assert eye_r[0] < -25 and eye_l[0] > 25
    assert 200 < np.ptp(head.points[:, 1]) < 400
    build_topology(head.faces, head.n_skin)                     # a valid, oriented manifold


def test_same_seed_same_identity_and_seeds_differ_visibly():
    head = makehuman.load_head()
    w0 = subject.identity_weights(7)
    assert w0 == subject.identity_weights(7)
    assert np.array_equal(head.deform(w0), head.deform(subject.identity_weights(7)))
    face = face_vertices_mask(head)
    shapes = [head.deform(subject.identity_weights(s))[: head.n_skin][face] for s in range(5)]
    for i in range(5):
        for j in range(i + 1, 5):
            rms = np.sqrt(((shapes[i] - shapes[j]) ** 2).sum(1).mean())
            assert rms > 3.0, (i, j, rms)
    # ... but stay plausible: no face vertex moves more than 30 mm from the neutral head
    for s in range(5):
        d = np.linalg.norm(shapes[s] - head.points[: head.n_skin][face], axis=1)
        assert d.max() < 30.0 and np.sqrt((d ** 2).mean()) < 12.0
    assert subject.identity_weights(0, strength=0.0) == {}
    assert all(0 < v <= 1.0 for v in w0.values())


def test_truth_is_dense_and_smooth_over_the_face(subj):
    P, F = subj.points, subj.faces
    topo = build_topology(F, len(P))
    region = subj.face_region > 0
    e = topo.edges
    in_face = region[e[:, 0]] & region[e[:, 1]]
    length = np.linalg.norm(P[e[:, 0]] - P[e[:, 1]], axis=1)[in_face]
    assert in_face.sum() > 50000
    assert length.max() < 1.5 and np.median(length) < 1.0
    # dihedral angles across the face's edges
    fn = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    h = np.flatnonzero(topo.twin >= 0)
    h = h[in_face[topo.face_edges.ravel()[h]]]
    cos = np.einsum("ij,ij->i", fn[h // 3], fn[topo.twin[h] // 3])
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert np.median(angle) < 2.0 and np.percentile(angle, 99) < 10.0 and np.percentile(angle, 99.9) < 25.0


def test_face_region(subj):
    P, region = subj.points, subj.face_region > 0
    f = subj.features
    near = lambda name, r=5.0: np.linalg.norm(P - f[name], axis=1) < r
    for name in ("pronasale", "glabella", "zygion_r", "zygion_l", "labiale_superius", "pogonion", "nasion"):
        assert region[near(name)].mean() > 0.5, name
    assert not region[P[:, 2] < f["gonion_r"][2] - 10].any()        # not behind the jaw angle (ears, back)
    assert not region[P[:, 1] > f["glabella"][1] + 80].any()         # not the top of the scalp
    assert 0.3 < region.mean() < 0.8


def test_true_features_on_the_truth_near_the_neutral_ones(subj):
    assert list(subj.features) == list(FEATURE_NAMES)
    q = np.array([subj.features[k] for k in FEATURE_NAMES])
    d, _, _, _ = query.closest_points(q, subj.points, subj.faces)
    assert d.max() < 1e-6
    neutral = subject.subject_head(0, strength=0.0)
    feats0, _ = subject.neutral_features()
    d0 = np.array([np.linalg.norm(neutral.features[k] - feats0[k]) for k in FEATURE_NAMES])
    assert d0.max() < 3.0                                             # base-mesh features lie on the MakeHuman skin
    moved = np.array([np.linalg.norm(subj.features[k] - neutral.features[k]) for k in FEATURE_NAMES])
    assert moved.mean() > 1.0                                         # the identity moves them


def test_clicked_landmarks(subj):
    errs = []
    for seed in range(4):
        clicked = subject.click_landmarks(np.random.default_rng(seed), subj.features, subj.points, subj.faces)
        q = np.array([clicked[k] for k in FEATURE_NAMES])
        d, _, _, _ = query.closest_points(q, subj.points, subj.faces)
        assert d.max() < 1e-6                                         # back on the surface
        errs.append([np.linalg.norm(clicked[k] - subj.features[k]) for k in FEATURE_NAMES])
    errs = np.array(errs)
    # the tangential error is truncated at 2 mm; projecting back onto a curved surface changes it a little
    assert (errs <= subject.CLICK_MAX_MM + 0.05).mean() > 0.97 and errs.max() < subject.CLICK_MAX_MM + 0.5
    assert 0.7 < errs.mean() < 1.3


def test_make_subject_writes_truth_scan_landmarks(tmp_path):
    from usdface.io.landmarks import read_landmarks
    from usdface.io.ply import read_ply
    from usdface.usd import stage as usdstage
    from usdface.usd import validate

    out = tmp_path / "subject"
    res = subject.make_subject(out, seed=1, noise_mm=0.3, n_angles=160, n_heights=120)
    assert {p.name for p in out.iterdir()} == {"truth.usda", "scan.ply", "landmarks.json"}
    problems = validate.check_file(res["truth"])
    assert not [p for p in problems if p.severity == validate.ERROR], problems

    stage = usdstage.open_stage(res["truth"])
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(usdstage.RENDER))
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    region = np.asarray(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("faceRegion").Get())
    assert len(region) == len(mesh.GetPointsAttr().Get()) and set(np.unique(region)) == {0.0, 1.0}
    assert stage.GetPrimAtPath("/Face/Eyes/Left") and stage.GetPrimAtPath("/Face/Eyes/Right")
    prov = usdstage.get_provenance(stage)
    assert prov["stage"] == "samples.subject" and prov["parameters"]["seed"] == 1
    assert prov["parameters"]["noise_mm"] == 0.3 and len(prov["parameters"]["target_weights"]) > 20
    truth = {k: np.asarray(v) for k, v in prov["metrics"]["features"].items()}
    names = mesh.GetPrim().GetAttribute("usdface:truth:featureNames").Get()
    pts = np.asarray(mesh.GetPrim().GetAttribute("usdface:truth:featurePoints").Get())
    assert list(names) == list(FEATURE_NAMES)
    assert np.allclose(pts, [truth[k] for k in names], atol=1e-3)

    doc = json.loads((out / "landmarks.json").read_text())
    assert doc["units"] == "mm" and set(doc["points"]) == set(FEATURE_NAMES)
    lm = read_landmarks(out / "landmarks.json")
    lm_points = lm.points if hasattr(lm, "points") else lm
    err = np.array([np.linalg.norm(np.asarray(lm_points[k]) - truth[k]) for k in FEATURE_NAMES])
    assert err.max() < 2.5 and 0.4 < err.mean() < 1.6

    scan = read_ply(out / "scan.ply")
    assert scan.units == "mm" and len(scan.points) == res["summary"]["points"] > 5000
    assert scan.normals is not None and scan.view_dirs is not None and len(scan.faces) > 5000
    assert res["summary"]["outliers"] > 0 and res["summary"]["fragment_points"] > 0


def test_same_seed_same_files(tmp_path):
    a = subject.make_subject(tmp_path / "a", seed=2, n_angles=96, n_heights=80)
    b = subject.make_subject(tmp_path / "b", seed=2, n_angles=96, n_heights=80)
    for key in ("scan", "landmarks"):
        assert a[key].read_bytes() == b[key].read_bytes()
    strip = lambda t: "\n".join(l for l in t.splitlines() if "seconds" not in l)
    assert strip(a["truth"].read_text()) == strip(b["truth"].read_text())


def test_bad_parameters(tmp_path):
    with pytest.raises(UsdFaceError, match="noise"):
        subject.make_subject(tmp_path / "x", noise_mm=-0.1)
    with pytest.raises(UsdFaceError, match="seed"):
        subject.make_subject(tmp_path / "x", seed=-3)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(UsdFaceError, match="folder"):
        subject.make_subject(blocker / "sub")
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(UsdFaceError, match="writable"):
            subject.make_subject(ro)


def test_truth_eyes_are_anatomical_schematic_eyes(subj):
    """A 12 mm globe with a 7.8 mm corneal cap meeting it at an 11.7 mm limbus, behind the helper's apex."""
    head = makehuman.load_head()
    for side, idx in (("right", head.eye_r), ("left", head.eye_l)):
        e = subj.eyes[side]
        assert e["radius"] == 12.0 and e["cornea_radius"] == 7.8
        np.testing.assert_allclose(e["axis"], [0.0, 0.0, 1.0])
        # the limbus: where the globe and the corneal sphere meet, 11.7 mm across
        d = e["cornea_offset"]
        z = (12.0 ** 2 - 7.8 ** 2 + d ** 2) / (2 * d)
        assert 2 * np.sqrt(144.0 - z * z) == pytest.approx(11.7, abs=1e-9)
        # the corneal apex is the front of MakeHuman's helper; the centre 13.1 mm behind it
        helper = subj.control_points[idx]
        c = helper.mean(0)
        front = c + np.linalg.norm(helper - c, axis=1).mean() * np.array([0.0, 0.0, 1.0])
        np.testing.assert_allclose(e["apex"], front, atol=1e-9)
        np.testing.assert_allclose(e["apex"] - e["center"], [0.0, 0.0, d + 7.8], atol=1e-9)
        # the surface: the globe behind the limbus, the cornea in front; normals outward and unit
        r = np.linalg.norm(e["points"] - e["center"], axis=1)
        rc = np.linalg.norm(e["points"] - (e["center"] + d * e["axis"]), axis=1)
        on_cornea = (e["points"] - e["center"]) @ e["axis"] > z
        np.testing.assert_allclose(r[~on_cornea], 12.0, atol=1e-9)
        np.testing.assert_allclose(rc[on_cornea], 7.8, atol=1e-9)
        assert r.max() == pytest.approx(d + 7.8, abs=0.05) and on_cornea.sum() > 50
        np.testing.assert_allclose(np.linalg.norm(e["normals"], axis=1), 1.0, atol=1e-12)
        assert np.all(np.einsum("ij,ij->i", e["normals"], e["points"] - e["center"]) > 0)
        build_topology(e["faces"], len(e["points"]))
    # interpupillary distance within adult norms (Dodgson 2004: mean about 63 mm, most adults 50-75 mm)
    for seed in (0, 5, 6, 7):
        eyes = subject.subject_head(seed).eyes
        assert 50.0 < np.linalg.norm(eyes["left"]["center"] - eyes["right"]["center"]) < 75.0
        assert eyes["left"]["center"][0] > 25 and eyes["right"]["center"][0] < -25


def test_truth_eyes_written_and_read_back(tmp_path):
    from usdface.simulators import evaluate

    res = subject.make_subject(tmp_path / "s", seed=3, n_angles=160, n_heights=120)
    truth = evaluate.load_truth(res["truth"])
    s = subject.subject_head(3)
    assert set(truth["eyes"]) == {"left", "right"}
    for side, e in truth["eyes"].items():
        for key in ("center", "axis", "apex"):
            np.testing.assert_allclose(e[key], s.eyes[side][key], atol=1e-9)
        assert e["radius"] == 12.0 and e["cornea_radius"] == 7.8
        assert e["cornea_offset"] == pytest.approx(s.eyes[side]["cornea_offset"], abs=1e-12)
    # the eye meshes are part of the truth surface the scanner saw
    n_skin = len(s.points)
    assert len(truth["points"]) == n_skin + 2 * len(s.eyes["left"]["points"])


def test_the_scanner_sees_the_new_eyes_through_the_lid_openings():
    from usdface.simulators import scanner

    sim = subject.simulate(4, n_angles=200, n_heights=160)
    scan, s = sim["scan"], sim["subject"]
    on_eye = (scan.parts == scanner.PART_EYE) & (scan.labels == scanner.SURFACE)
    assert on_eye.sum() > 20
    q = scan.points[on_eye]
    # each hit lies on one of the schematic eyes' exposed front (within the range noise)
    dist = []
    for e in s.eyes.values():
        d, _, _, _ = query.closest_points(q, e["points"], e["faces"])
        dist.append(d)
    dist = np.min(dist, axis=0)
    assert np.percentile(dist, 95) < 1.0
    front = np.array([(q - e["center"]) @ e["axis"] for e in s.eyes.values()]).max(0)
    assert np.all(front > 5.0)                                         # seen through the opening, from the front
