"""The fit against ground truth: synthetic subjects of seeds used nowhere else in the tests.

Distances are measured with pymeshlab's Hausdorff filter (usdface.simulators.evaluate),
independently of the libigl queries inside the fit.
"""

import numpy as np
import pytest
from pxr import Usd, UsdGeom

from conftest import run_fit
from usdface import files
from usdface.geometry import loop
from usdface.io.landmarks import read_landmarks
from usdface.simulators import evaluate, subject
from usdface.usd import stage as usdstage
from usdface.usd import validate

SEEDS = (1001, 1002, 1003)


def _feature_errors(fitted, truth):
    limit = loop.limit_matrix(fitted.faces, len(fitted.points), fitted.sharp_edges) @ fitted.points
    return {k: float(np.linalg.norm(limit[fitted.features[k]] - v)) for k, v in truth["features"].items()}


@pytest.fixture(scope="module", params=SEEDS)
def fitted(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(f"subject{request.param}")
    # its own: truth tests over identities of their own (a fit is scored on subjects no other test tuned)
    paths = subject.make_subject(d, seed=request.param, noise_mm=0.2)
    out = run_fit(paths["scan"], paths["landmarks"], d / "geometry.usda", frame="scan")
    return paths, out, evaluate.load_truth(paths["truth"])


def test_displaced_and_limit_surface_against_truth(fitted):
    paths, out, truth = fitted
    displaced = evaluate.surface_distance(out["render_points"], out["render_faces"], truth)
    limit = evaluate.surface_distance(out["limit_points"], out["render_faces"], truth)
    print(f"{paths['truth']}: displaced RMS {displaced['rms']:.3f} mm, limit RMS {limit['rms']:.3f} mm")
    assert displaced["n"] > 10000
    assert displaced["rms"] < 0.25
    assert limit["rms"] < 1.5
    assert out["metrics"]["iterations"] < 20


def test_feature_vertices_against_truth(fitted):
    """Feature limit positions land on the true features, up to the clicking error of the landmarks.

    The scan cannot tell where along the surface a landmark should be, so a
    feature can be no closer to the truth than its click; the fit must not add
    more than a quarter millimetre to that, and the RMS over all features must
    stay under 1.5 mm.
    """
    paths, out, truth = fitted
    err = _feature_errors(out["fitted"], truth)
    clicks = read_landmarks(paths["landmarks"]).points
    click = {k: float(np.linalg.norm(clicks[k] - truth["features"][k])) for k in err}
    worst = max(err, key=lambda k: err[k] - click[k])
    assert err[worst] <= click[worst] + 0.25, (worst, err[worst], click[worst])
    assert np.sqrt(np.mean(np.square(list(err.values())))) < 1.5


def test_exact_landmarks_give_every_feature_within_1_5_mm(tmp_path):
    paths = subject.make_subject(tmp_path, seed=SEEDS[0], noise_mm=0.2, click_sigma_mm=0.0)
    out = run_fit(paths["scan"], paths["landmarks"], tmp_path / "geometry.usda", frame="scan")
    err = _feature_errors(out["fitted"], evaluate.load_truth(paths["truth"]))
    assert max(err.values()) < 1.5, err


def test_geometry_layer(fitted):
    paths, out, _ = fitted
    path = out["geometry"]
    assert [p for p in validate.check_file(path) if p.severity == validate.ERROR] == []
    stage_ = Usd.Stage.Open(str(path))
    control = UsdGeom.Mesh(stage_.GetPrimAtPath(usdstage.CONTROL))
    render = UsdGeom.Mesh(stage_.GetPrimAtPath(usdstage.RENDER))
    assert control.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.loop
    assert len(control.GetPointsAttr().Get()) == 227
    assert control.GetPrim().HasAPI("FaceMeshAPI")
    pv = UsdGeom.PrimvarsAPI(render)
    disp = np.asarray(pv.GetPrimvar("displacement").Get())
    valid = np.asarray(pv.GetPrimvar("displacementValid").Get()) > 0.5
    # vertices without a scan hit are filled from their surroundings (fit.displace.fill_displacement)
    assert np.all(np.isfinite(disp)) and np.any(disp[~valid] != 0) and 0.85 < valid.mean() < 1.0
    assert pv.GetPrimvar("fitError") and pv.GetPrimvar("displayColor") and pv.GetPrimvar("st")
    # displaced points = limit points + displacement * limit normal
    np.testing.assert_allclose(np.asarray(render.GetPointsAttr().Get()), out["render_points"], atol=1e-3)
    prov = usdstage.get_provenance(stage_)
    assert prov["stage"] == "fit" and list(prov["parameters"]["d0"]) == [12.0, 3.0]
    assert len(prov["metrics"]["history"]) == out["metrics"]["iterations"]
    # inputs relative to the layer (no absolute paths of this machine), shipped data by resource name
    assert prov["inputs"]["scan"] == {"path": "./scan.ply", "sha256": files.file_sha256(paths["scan"])}
    assert prov["inputs"]["landmarks"]["path"] == "./landmarks.json"
    assert prov["inputs"]["base"]["path"] == "resource:base.usda"
    assert "fit_seconds" not in prov["metrics"] and "total_seconds" not in prov["metrics"]
    assert out["plot"].is_file() and out["plot"].read_bytes()[:4] == b"\x89PNG"


def test_correspondence_between_subjects(tmp_path):
    """Two subjects fitted: same topology, and each control vertex lands on the same anatomical point.

    The anatomical point of a fitted vertex is found on the subject's deformed
    MakeHuman skin (closest point, barycentric coordinates) and carried to the
    neutral head, whose topology all subjects share. Landmarks are clicked
    without error here, so that the figure measures the fit, not the clicks.
    """
    from usdface.geometry.query import closest_points
    from usdface.simulators import makehuman

    head = makehuman.load_head()
    neutral = head.points[: head.n_skin]
    skin_faces = head.faces[(head.faces < head.n_skin).all(axis=1)]
    fits, anatomical, on_skin = [], [], []
    for seed in (4242, 4343):
        d = tmp_path / str(seed)
        paths = subject.make_subject(d, seed=seed, noise_mm=0.2, click_sigma_mm=0.0)
        out = run_fit(paths["scan"], paths["landmarks"], d / "geometry.usda", frame="scan")
        fitted = out["fitted"]
        limit = loop.limit_matrix(fitted.faces, len(fitted.points), fitted.sharp_edges) @ fitted.points
        deformed = subject.subject_head(seed).control_points[: head.n_skin]
        dist, tri, bary, _ = closest_points(limit, deformed, skin_faces)
        # vertices over the covered eyes and the mouth opening have no skin under them
        on_skin.append(dist < 1.0)
        fits.append(fitted)
        anatomical.append(np.einsum("ij,ijk->ik", bary, neutral[skin_faces[tri]]))
    fa, fb = fits
    np.testing.assert_array_equal(fa.faces, fb.faces)
    np.testing.assert_array_equal(fa.sharp_edges, fb.sharp_edges)
    np.testing.assert_array_equal(fa.lip_pairs, fb.lip_pairs)
    assert fa.features == fb.features
    skin = on_skin[0] & on_skin[1]
    d = np.linalg.norm(anatomical[0] - anatomical[1], axis=1)
    feature = np.array(list(fa.features.values()))
    print(f"correspondence over {skin.sum()} control vertices on skin: median {np.median(d[skin]):.2f} mm, "
          f"90% {np.percentile(d[skin], 90):.2f} mm, max {d[skin].max():.2f} mm; features max "
          f"{d[feature][skin[feature]].max():.2f} mm")
    assert skin.sum() > 150
    # the features, which the landmarks tie: the same anatomical points
    assert d[feature][skin[feature]].max() < 1.0
    # elsewhere vertices may slide along the skin (only smoothness holds them); a gross
    # failure of correspondence (a flipped or shifted mesh) would move them by centimetres
    interior = skin & ~np.isin(np.arange(len(d)), _outer_boundary(fa))
    assert np.median(d[interior]) < 3.0


def _outer_boundary(face):
    """Vertices on the boundary of the face mesh, except the mouth (which its lip pairs and corners make)."""
    from usdface.geometry.topology import edges

    e, fe = edges(face.faces)
    boundary = np.unique(e[np.bincount(fe.ravel(), minlength=len(e)) == 1])
    mouth = np.unique(np.r_[face.lip_pairs.ravel(), face.features["cheilion_r"], face.features["cheilion_l"]])
    return np.setdiff1d(boundary, mouth)
