"""The marker deformation against the simulator's ground truth (the fast version of
benchmarks/motion_eval.py): the truth subject's own surface as the rest face, an unseen take seed."""

import importlib.util
import pathlib

import numpy as np
import pytest

from usdface.simulators.motion import simulate_motion

_spec = importlib.util.spec_from_file_location(
    "motion_eval", pathlib.Path(__file__).parents[2] / "benchmarks" / "motion_eval.py")
me = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(me)


@pytest.fixture(scope="module")
def take():
    sim = simulate_motion(7, 180, 60.0, n_markers=120, truth_stride=8)
    face = me.truth_face(sim)
    return face, sim, me.prepare(face, sim)


def test_harness_scores_the_truth_as_exact(take):
    """The truth's own displacements score 0 error and no flips (the measure is right)."""
    face, _, prep = take
    assert len(prep["eval"]) > 0.8 * len(face["points"]) - 20_000  # the face region less the margins
    m = me.measure(face, prep, (prep["truth"] - prep["truth_rest"]).astype(np.float32))
    assert m["rms"].max() < 1e-4 and m["flips"].sum() == 0
    # and no deformation at all scores the truth's motion
    still = me.measure(face, prep, np.zeros_like(prep["truth"], np.float32))
    truth_rms = np.sqrt((np.linalg.norm(prep["truth"] - prep["truth_rest"], axis=2) ** 2).mean(1))
    assert np.allclose(still["rms"], truth_rms, rtol=1e-5)


def test_registration_recovers_the_samples(take):
    """Stabilised and aligned, the rest markers lie on the truth face (noise 0.2 mm) and the
    sample displacements match the true head-frame marker motion."""
    _, sim, prep = take
    assert np.median(prep["proj_mm"]) < 0.3
    assert np.median(prep["stab_rms"]) < 0.5
    M = len(prep["samples"])
    true = sim["markers_head"][prep["frames"], :M].astype(float)
    err = np.linalg.norm(prep["P"] - (true - true[0]), axis=2)
    # noise 0.2 mm per axis in frame t and in the rest frame: |N(0, 0.08 I)| has median 0.44 mm;
    # unremoved head motion (several mm) or a wrong similarity would be far above this
    assert np.nanmedian(err) < 0.65


def test_clamped_inverse_against_truth_and_alternatives(take):
    """The paper's clamped inverse explains most of the motion; the plain inverse reproduces the markers
    (<= 0.3 mm) but is far worse on the surface; the clamp's residual stays below the motion."""
    face, _, prep = take
    truth_rms = float(np.sqrt((np.linalg.norm(prep["truth"] - prep["truth_rest"], axis=2) ** 2).mean()))
    rows = {}
    for name, M in (("clamped", 1.5), ("none", 0), ("unclamped", np.inf)):
        D, resid, _ = me.deform_paper(face, prep, 25.0, M)
        rows[name] = me.summary(me.measure(face, prep, D), resid)
    D = me.deform_rbf(face, prep, prep["eval"])
    rows["rbf"] = me.summary(me.measure(face, prep, D))
    assert truth_rms > 0.8
    assert rows["clamped"]["rms"] < 0.6 * truth_rms
    assert rows["rbf"]["rms"] < 0.6 * truth_rms
    assert rows["unclamped"]["res_max"] < 0.3
    assert rows["clamped"]["res_rms"] < 0.5 * truth_rms
    assert rows["unclamped"]["rms"] > 2 * rows["clamped"]["rms"]
    assert rows["none"]["res_rms"] >= rows["clamped"]["res_rms"] - 1e-6
