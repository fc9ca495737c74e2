"""The motion-capture simulator: expression targets' units and sides, the sequence, markers, gaps, C3D."""

import json

import numpy as np
import pytest

from usdface.geometry.query import closest_points
from usdface.simulators import makehuman, motion, subject

SEED, FRAMES, RATE = 5, 240, 60.0


@pytest.fixture(scope="module")
def sim():
    return motion.simulate_motion(SEED, FRAMES, RATE, truth_stride=40)


def test_expression_targets_units_and_sides():
    head = makehuman.load_head()
    names = makehuman.EXPRESSION_NAMES
    assert head.expression_names == names and len(names) == 52
    B = head.expression_basis()
    P = head.points[: head.n_skin]
    feats, _ = subject.neutral_features()
    # jawOpen (weight 1: the jaw fully open) drops and retracts the chin by centimetres (mm, not dm or m)
    chin = np.argmin(np.linalg.norm(P - feats["pogonion"], axis=1))
    d = B[names.index("jawOpen"), chin]
    assert -35.0 < d[1] < -15.0 and d[2] < -10.0 and 20.0 < np.linalg.norm(d) < 50.0
    # eyeBlinkLeft closes the subject's LEFT eye (+X): the upper lid moves down 8-20 mm there
    for name, sign in (("eyeBlinkLeft", 1.0), ("eyeBlinkRight", -1.0)):
        D = B[names.index(name), : head.n_skin]
        a = np.linalg.norm(D, axis=1)
        same = sign * P[:, 0] > 0
        assert a[same].sum() > 5.0 * a[~same].sum()
        lid = np.argmin(np.linalg.norm(P - feats["palpebrale_superius_" + ("l" if sign > 0 else "r")], axis=1))
        assert -20.0 < D[lid, 1] < -5.0
    # a smile's left target pulls the left mouth corner up and outwards
    corner = np.argmin(np.linalg.norm(P - feats["cheilion_l"], axis=1))
    d = B[names.index("mouthSmileLeft"), corner]
    assert d[1] > 3.0 and d[0] > 0.0
    # identities never draw expression targets
    assert not any(k.startswith("faceunits/") for k in subject.identity_weights(3))


def test_sequence_spectrum_and_ranges():
    rate = 120.0
    for seed in (0, 1, 2):
        W, ev = motion.expression_sequence(seed, int(60 * rate), rate)
        names = makehuman.EXPRESSION_NAMES
        assert W.dtype == np.float32 and W.min() >= 0.0 and W.max() <= 1.0
        assert not W[: int(0.4 * rate)].any()                         # the neutral lead-in (rest frame)
        assert np.abs(np.diff(W, axis=0)).max() < 0.35                 # smooth at 120 Hz (a blink closes in 40-60 ms)
        jaw = W[:, names.index("jawOpen")].astype(float)
        spec = np.abs(np.fft.rfft(jaw - jaw.mean())) ** 2
        f = np.fft.rfftfreq(len(jaw), 1.0 / rate)
        # syllables at 3-6 Hz (the phrases and pauses put the rest below 1 Hz)
        assert spec[(f > 2.0) & (f < 8.0)].sum() > 0.3 * spec.sum()
        above = f > 1.5
        assert 3.0 <= f[above][np.argmax(spec[above])] <= 6.0  # the syllable rates (3-6 Hz; 3.7-5.4 measured)
        c = np.array([s[0] for s in ev["syllables"]])
        r = np.array([s[1] for s in ev["syllables"]])
        same = np.diff(r) == 0                                         # consecutive syllables of one phrase
        step = np.diff(c)[same] * r[1:][same]
        assert ((r >= 3.0) & (r <= 6.0)).all() and ((step > 0.84) & (step < 1.16)).all()
        assert spec[f > 15.0].sum() < 0.01 * spec.sum()
        assert 0.15 < jaw.max() < 0.6
        blinks = np.array([d for _, d in ev["blinks"]])
        assert 7 <= len(blinks) <= 24 and ((blinks >= 0.1) & (blinks <= 0.15)).all()
        blink = W[:, names.index("eyeBlinkLeft")]
        assert blink.max() > 0.85 and np.array_equal(blink, W[:, names.index("eyeBlinkRight")])
        for n in ("mouthClose", "mouthFunnel", "mouthPucker", "mouthStretchLeft", "browInnerUp",
                  "browOuterUpRight"):
            assert W[:, names.index(n)].max() > 0.1, n
        assert len(ev["smiles"]) >= 1 and W[:, names.index("mouthSmileLeft")].max() > 0.2
        # rigid head motion: a few degrees, a few mm, below 2 Hz
        H = motion.head_motion(seed, int(60 * rate), rate)
        rel = np.linalg.inv(H[0]) @ H
        ang = np.degrees(np.arccos(np.clip((np.einsum("fii->f", rel[:, :3, :3]) - 1) / 2, -1, 1)))
        # peaks of 4, 3, 2 degrees and 3 mm a component (head_motion's defaults): 4.1-6.7 degrees and 9.0-11.4 mm
        # from the first frame measured (the rotation about the pivot moves the head too); half or twice fails
        assert 3.0 < ang.max() < 9.0 and 5.0 < np.linalg.norm(rel[:, :3, 3], axis=1).max() < 15.0
        x = H[:, 0, 3] - H[:, 0, 3].mean()
        sx = np.abs(np.fft.rfft(x)) ** 2
        assert sx[f > 2.5].sum() < 0.01 * sx.sum()


def test_deterministic_and_prefix():
    a = motion.expression_sequence(9, 300, 60.0)[0]
    assert np.array_equal(a, motion.expression_sequence(9, 300, 60.0)[0])
    assert np.array_equal(a[:200], motion.expression_sequence(9, 200, 60.0)[0])   # a short take is a piece
    assert not np.array_equal(a, motion.expression_sequence(10, 300, 60.0)[0])
    assert np.array_equal(motion.head_motion(9, 300), motion.head_motion(9, 300))


def test_markers_on_the_true_surface(sim):
    subj = sim["subject"]
    names = sim["names"]
    M = len(sim["layout"]["names"])
    assert 100 <= M <= 180 and 4 <= len(sim["map"]["stabilise"]) <= 6 and len(set(names)) == len(names)
    assert names[0] == "M001" and names[M] == "STAB_FH_R"
    tris = sim["face_triangles"]
    for g, fr in enumerate(sim["truth_frames"]):
        pts = sim["truth_points"][g].astype(float)
        d, *_ = closest_points(sim["markers_head"][fr, :M].astype(float), pts, tris)
        assert d.max() < 0.01, fr                                # the noise-free markers ride on the truth
    # the truth at the rest frame is the subject's own surface
    np.testing.assert_allclose(sim["truth_points"][0], subj.points[sim["face_index"]], atol=1e-3)
    assert sim["in_region"].mean() > 0.99
    # the observed rest frame, back in the head frame: off the surface by the noise only
    H0 = sim["head_to_world"][0]
    obs = (sim["markers"][0, :M].astype(float) - H0[:3, 3]) @ H0[:3, :3]
    d, *_ = closest_points(obs, sim["truth_points"][0].astype(float), tris)
    assert np.sqrt((d ** 2).mean()) < 1.5 * sim["noise_mm"] and d.max() < 5 * sim["noise_mm"]
    err = np.linalg.norm(sim["markers"][0] - sim["markers_true"][0], axis=1)
    assert 0.5 * sim["noise_mm"] < np.sqrt((err ** 2).mean() / 3) < 1.5 * sim["noise_mm"]
    # mapped features: one marker exactly at each true feature
    feats = sim["map"]["features"]
    assert len(feats) >= 6
    for feat, m in feats.items():
        np.testing.assert_allclose(sim["markers_head"][0, names.index(m)], subj.features[feat], atol=1e-6)
    # no markers over the eyeballs (lids) or on the lip contact; denser around the mouth than the forehead
    rest = sim["markers_head"][0, :M].astype(float)
    face_only = np.array([n not in feats.values() for n in names[:M]])
    for e in subj.eyes.values():
        assert (np.linalg.norm(rest[face_only] - e["center"], axis=1) > e["radius"] + 4.9).all()
    f = subj.features
    near_mouth = np.linalg.norm(rest - f["stomion"], axis=1) < 25.0
    near_brow = np.linalg.norm(rest - (f["glabella"] + (0, 30.0, 0)), axis=1) < 25.0
    assert near_mouth.sum() > 1.3 * near_brow.sum()
    # the markers move with the expression (the jaw) by mm, the stabilisers do not in the head frame
    disp = np.linalg.norm(sim["markers_head"] - sim["markers_head"][:1], axis=2)
    assert disp[:, :M].max() > 4.0 and disp[:, M:].max() < 1e-4


def test_gaps_and_stabilisers(sim):
    m, gap = sim["markers"], sim["gaps"]
    M = len(sim["layout"]["names"])
    assert np.array_equal(np.isnan(m).any(2), gap) and np.array_equal(np.isnan(m).all(2), gap)
    assert gap.any() and not gap[0].any() and (m[~gap] != 0).any(1).all()
    assert ((~gap[:, M:]).sum(1) >= 3).all()
    # the stabilisers move rigidly: the head motion applied to their rest positions
    stab = sim["markers_true"][:, M:].astype(float)
    rest = sim["layout"]["stabiliser_rest"]
    H = sim["head_to_world"]
    np.testing.assert_allclose(stab, np.einsum("fij,kj->fki", H[:, :3, :3], rest) + H[:, None, :3, 3], atol=1e-3)
    dist = np.linalg.norm(stab[:, :, None] - stab[:, None], axis=3)
    assert np.abs(dist - dist[:1]).max() < 1e-3


def test_motion_sample_stage(tmp_path):
    import ezc3d

    from conftest import run_stage

    out = tmp_path / "sample" / "markers.c3d"
    out.parent.mkdir()  # a stage run never creates the folder it writes into
    r = run_stage("motion-sample", {}, out, seed=2, frame_count=30, rate=100.0, markers=120, gaps=2.0)
    c = ezc3d.c3d(str(out))
    labels = list(c["parameters"]["POINT"]["LABELS"]["value"])
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == 100.0
    assert len(labels) == 125 and labels[0] == "M001" and c["data"]["points"].shape == (4, 125, 30)
    mapping = json.loads((tmp_path / "sample" / "map.json").read_text())
    assert set(mapping["features"].values()) | set(mapping["stabilise"]) <= set(labels)
    truth = np.load(tmp_path / "sample" / "truth.npz")
    assert truth["truth_points"].dtype == np.float32 and truth["truth_points"].shape[0] == 30
    assert list(truth["marker_names"]) == labels
    pts = c["data"]["points"][:3].transpose(2, 1, 0)
    resid = c["data"]["meta_points"]["residuals"][0].T
    gap = truth["gaps"]
    assert gap.any() and np.array_equal(resid < 0, gap)
    # the written positions are the noisy truth (0.2 mm), in mm
    err = np.linalg.norm(pts[~gap] - truth["markers_true"][~gap], axis=1)
    assert err.max() < 2.0 and 0.1 < np.sqrt((err ** 2).mean() / 3) < 0.3
    assert r.metrics["markers"] == 125 and r.metrics["gap_fraction"] > 0
