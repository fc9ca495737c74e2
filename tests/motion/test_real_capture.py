"""The motion stage on a real-style capture of another person (issue 23): the hard take (a real facial marker
set of 36 with none under the chin or on the lids, strong expressions, its own person's expression style,
centimetres, gaps) of identity PERFORMER played on the demo's face (identity 0), against the target's truth
and against the paper's deformation alone (``reach = 0``, the eyes layer's taper as it is) on the same take."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from conftest import run_stage
from usdface.geometry.query import closest_points
from usdface.motion import quality

#: The take: seed, frames (10 s at 60 Hz: surprise, pucker, jaw open, smile and a cheek puff), the performer.
SEED, FRAMES, PERFORMER = 7, 600, 11


def _points(path):
    stage = Usd.Stage.Open(str(path))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh")).GetPointsAttr()
    times = np.asarray(attr.GetTimeSamples())
    return np.array([np.asarray(attr.Get(t)) for t in times]), times


@pytest.fixture(scope="module")
def played(tmp_path_factory):
    """The demo's stitched face, the performer's take and the target's truth, and the stage's layer with its
    defaults and with the paper's deformation alone."""
    import shared
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    face_path = shared.demo()["eyes"]
    d = tmp_path_factory.mktemp("real_capture")
    take = dict(seed=SEED, frame_count=FRAMES, layout="facial", take="strong", styled=True, gaps=0.1)
    (d / "take").mkdir()
    run_stage("motion-sample", {}, d / "take" / "markers.c3d", subject=PERFORMER, units="cm", **take)
    (d / "truth").mkdir()  # the target (the demo's subject) performing the same take its own way
    run_stage("motion-sample", {}, d / "truth" / "markers.c3d", subject=0, **{**take, "gaps": 0.0})
    inputs = {"markers": d / "take" / "markers.c3d", "face": face_path, "map": d / "take" / "map.json"}
    runs = {}
    # the defaults (the performer's face estimated from the markers: no --max-distance needed), and the paper's
    # deformation alone with the capture as it is (its markers lie up to 14.8 mm off this face)
    for name, params in (("default", {}), ("paper", {"reach": 0.0, "taper_width": 0.0, "retarget": "none",
                                                     "contact": False, "max_distance": 25.0})):
        (d / name).mkdir()
        res = run_stage("motion", inputs, d / name / "motion.usdc", **params)
        runs[name] = (*_points(res.path), res)
    rest = restface.read_rest_face(usdstage.open_stage(face_path), str(face_path), stitched=True)
    return {"rest": rest, "runs": runs, "truth": np.load(d / "truth" / "truth.npz"),
            "take": json.loads((d / "take" / "map.json").read_text())}


def _errors(rest, frames, times, truth):
    """Per-frame vertex error RMS and p95 against the target's truth (mm), over the face region's vertices near
    the truth (the rest face registered to the truth's rest surface by closest-point Kabsch), and the chin's
    (pogonion's) error at the frame where the truth moves most."""
    T, tris = truth["truth_points"], truth["face_triangles"]
    pts = rest.points
    R, t = np.eye(3), np.zeros(3)
    for _ in range(4):
        near = closest_points(pts @ R.T + t, T[0], tris)[3]
        ok = np.linalg.norm(pts @ R.T + t - near, axis=1) < 2.0
        a, b = pts[ok], near[ok]
        U, _, Vt = np.linalg.svd((a - a.mean(0)).T @ (b - b.mean(0)))
        R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
        t = b.mean(0) - R @ a.mean(0)
    _, tri, bary, near = closest_points(pts @ R.T + t, T[0], tris)
    ok = truth["in_region"][tris[tri]].all(1) & (np.linalg.norm(pts @ R.T + t - near, axis=1) < 2.0)
    idx = np.rint(times - times[0]).astype(int)
    true_d = np.einsum("vk,fvkj->fvj", bary[ok], T[idx][:, tris[tri[ok]]]) - near[ok]
    err = np.linalg.norm((frames[:, ok] - pts[ok]) @ R.T - true_d, axis=2)
    return np.sqrt((err ** 2).mean(1)), np.percentile(err, 95, axis=1)


def test_a_sparse_capture_of_another_person_does_not_fold_the_face(played):
    """No fold under the chin or along the jaw and the mask's edge (the extension), no lid vertex inside an
    eyeball, no marker gap that jumps (the temporal fill): against the paper's deformation alone on the same
    take, which folds up to 2,000 triangles a frame."""
    rest = played["rest"]
    ours, times, res = played["runs"]["default"]
    paper, _, paper_res = played["runs"]["paper"]
    flips = quality.flipped_triangles(ours, rest.points, rest.faces)
    paper_flips = quality.flipped_triangles(paper, rest.points, rest.faces)
    print(f"folded triangles a frame: ours at most {flips.max()} ({(flips > 0).sum()} frames), the paper's alone "
          f"{paper_flips.max()} ({(paper_flips > 0).sum()} frames)")
    assert res.metrics["folded_triangles_max"] == flips.max()  # the stage's own report agrees
    assert res.metrics["retarget"] == "estimated, global" and res.metrics["offset_max_mm"] > 10.0
    assert any("estimated from the rest frame's 36 markers" in n for n in res.notes)
    assert paper_flips.max() > 300 and (paper_flips > 0).mean() > 0.5  # the take is hard
    # what is left are a few slivers of the eyes' seam (an angle over 170 degrees) near the canthi, which fold
    # under any displacement that is not affine across them; measured: at most 1 a frame on these 600 frames,
    # 2 on the benchmark's 900 (issue 23 asks 0); the paper's alone: 2,027
    assert flips.max() <= 8
    below_mouth = rest.points[rest.faces].mean(1)[:, 1] < rest.points[rest.features["stomion"], 1] - 5.0
    assert not quality.folded(ours, rest.points, rest.faces)[:, below_mouth].any()  # chin, underside, jaw line
    assert quality.folded(paper, rest.points, rest.faces)[:, below_mouth].any(axis=1).mean() > 0.3
    assert res.metrics["lid_vertices_inside_eyeballs_max"] == 0
    # the gap fill: no step beyond the take's own speed (the performer's jaw, faster than the target's truth)
    jumps = quality.largest_jumps(ours)
    paper_jumps = quality.largest_jumps(paper)
    print(f"largest step: ours {jumps.max():.2f} mm, the paper's (per-frame gap re-solve) {paper_jumps.max():.2f}")
    assert jumps.max() < 5.0


def test_the_fold_free_deformation_is_not_damped(played):
    """The vertex error against the target's truth no worse than the paper's alone with the capture as it is
    (folds are not removed by moving the face less): measured before the retargeting RMS median 0.89 vs 1.04 mm,
    RMS over the frames 1.97 vs 2.44, p95 max 12.1 vs 14.7 mm on this take; the estimated source's places lower
    the RMS over the frames to 1.87 and the p95 max to 11.3 (benchmarks/motion_real.py). The rest of the error
    is the performer's own way of moving (the chin drops 43 mm for the truth's 27: the simulator's per-identity
    gains and modulation, which no neutral face shows)."""
    rest, truth = played["rest"], played["truth"]
    ours, times, _ = played["runs"]["default"]
    paper, _, _ = played["runs"]["paper"]
    rms, p95 = _errors(rest, ours, times, truth)
    rms0, p950 = _errors(rest, paper, times, truth)
    print(f"vertex error RMS median {np.median(rms):.3f} (paper {np.median(rms0):.3f}), max {rms.max():.3f} "
          f"({rms0.max():.3f}); p95 max {p95.max():.3f} ({p950.max():.3f}) mm")
    assert np.median(rms) <= 1.03 * np.median(rms0)
    assert np.sqrt((rms ** 2).mean()) <= 1.02 * np.sqrt((rms0 ** 2).mean())
    assert p95.max() <= 1.02 * p950.max()


def test_the_lips_never_pass_through_each_other(played):
    """The contact step: where the lips would pass through each other (the paper's alone: every lip pair, up to
    4 mm, in the pucker) they are pushed back until they touch, and the stage says how deep it undid."""
    rest = played["rest"]
    ours, _, res = played["runs"]["default"]
    paper, _, _ = played["runs"]["paper"]
    assert quality.lips_crossed(paper, rest.points, rest.lip_pairs).max() == len(rest.lip_pairs)  # all 7 cross
    assert quality.lip_overlap(paper, rest.points, rest.lip_pairs).max() > 2.0
    assert quality.lips_crossed(ours, rest.points, rest.lip_pairs, tol=0.01).max() == 0
    assert res.metrics["lips_crossed_max"] == 0 and res.metrics["lip_contact_max_mm"] > 2.0
    assert any("pushed back to touching" in n for n in res.notes)


def test_no_fold_at_all(played):
    """Not one triangle over 0.01 mm^2 folds in any frame (the seam's slivers, which had folded under any motion
    that is not affine across them, are gone with the least-angle zip of usdface.eyes.stitch)."""
    rest = played["rest"]
    ours, _, res = played["runs"]["default"]
    assert quality.flipped_triangles(ours, rest.points, rest.faces).max() == 0
