"""The displaced render mesh of a fitted synthetic subject: no seam at the lips, holes filled towards the truth."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from usdface.fit import displace
from conftest import run_fit
from usdface.simulators import evaluate, subject


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    d = tmp_path_factory.mktemp("subject1011")
    # its own: the displacement scored on an identity of its own, in the scan's frame
    paths = subject.make_subject(d, seed=1011, noise_mm=0.2)
    out = run_fit(paths["scan"], paths["landmarks"], d / "geometry.usda", frame="scan")
    return paths, out, evaluate.load_truth(paths["truth"])


def test_lips_meet_without_spikes(fitted):
    _, out, _ = fitted
    face, p, lim, faces = out["fitted"], out["render_points"], out["limit_points"], out["render_faces"]
    pairs = displace.lip_seam_pairs(faces, face.lip_pairs, lim)
    mouth = displace.mouth_loop(faces, face.lip_pairs, len(p))[0]
    assert len(pairs) > 50
    gap = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)
    assert gap.max() < 0.05, gap.max()  # the displaced lips meet (before this fix: 1.1 to 2.6 mm)
    from usdface.geometry.topology import edges

    e, _ = edges(faces)
    d = np.linalg.norm(p - lim, axis=1)  # |displacement|; its sign does not matter for the jumps below
    near = (cKDTree(lim[mouth]).query(lim)[0] < 6.0)[e].all(axis=1)
    jump = np.abs(d[e[near, 0]] - d[e[near, 1]])
    assert jump.max() < 2.0, jump.max()


def test_holes_filled_towards_the_truth(fitted):
    import igl

    paths, out, truth = fitted
    from usdface.io.scan import read_scan

    lim, p = out["limit_points"], out["render_points"]
    scan = read_scan(paths["scan"])
    _, nearest = cKDTree(truth["points"]).query(lim)
    hole = (cKDTree(scan.points).query(lim)[0] > 2.5) & truth["face_region"][nearest]
    assert hole.sum() > 30
    tf = (truth["points"], truth["faces"].astype(np.int64))
    filled = np.sqrt(igl.point_mesh_squared_distance(p[hole], *tf)[0].mean())
    smooth = np.sqrt(igl.point_mesh_squared_distance(lim[hole], *tf)[0].mean())
    # the old zero displacement left the limit surface in the holes: the fill must do better
    assert filled < smooth, (filled, smooth)
    assert evaluate.surface_distance(p, out["render_faces"], truth)["rms"] < 0.25  # as tests/fit/test_fit_truth.py
