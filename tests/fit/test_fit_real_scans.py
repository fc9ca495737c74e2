"""The fit on scans that look like real ones, not like the simulator's default output.

A single frontal structured-light view (so the sides of the face are missing),
with holes, noise, a stray hair piece and outliers, written as a plain PLY with
triangles only (no normals, no view directions), and the same as a bare point
cloud (no triangles either).
"""

import numpy as np
import pytest

from conftest import run_fit
from usdface.io.ply import write_ply
from usdface.io.scan import read_scan
from usdface.simulators import evaluate, subject

SEED = 2024


@pytest.fixture(scope="module")
def partial(tmp_path_factory):
    d = tmp_path_factory.mktemp("partial")
    # its own: a single-view scan, as a real range scanner makes
    paths = subject.make_subject(d, seed=SEED, noise_mm=0.2, scanner="views", views=((0.0, 0.0),))
    full = read_scan(paths["scan"])
    plain = d / "plain.ply"
    write_ply(plain, full.points, full.faces, binary=False)  # no normals, no view directions, no units
    cloud = d / "cloud.ply"
    write_ply(cloud, full.points, None)
    return paths, plain, cloud, full, evaluate.load_truth(paths["truth"])


def _seen(points, scan_points, radius=2.0):
    """Vertices with scan data nearby: the part of the face the single view saw."""
    from scipy.spatial import cKDTree

    return cKDTree(scan_points).query(points)[0] < radius


def test_single_view_triangles_only(partial, tmp_path):
    paths, plain, _, full, truth = partial
    out = run_fit(plain, paths["landmarks"], tmp_path / "geometry.usda", frame="scan")
    assert any("no view directions" in n for n in out["notes"]), out["notes"]
    assert any("assuming millimetres" in n for n in out["notes"]), out["notes"]
    seen = _seen(out["limit_points"], full.points)
    assert 0.5 < seen.mean() < 0.98  # a partial scan
    faces = out["render_faces"][seen[out["render_faces"]].all(axis=1)]
    displaced = evaluate.surface_distance(out["render_points"], faces, truth)
    limit = evaluate.surface_distance(out["limit_points"], out["render_faces"], truth)
    print(f"single view: displaced RMS (seen part) {displaced['rms']:.3f} mm, limit RMS (all) {limit['rms']:.3f} mm")
    assert displaced["rms"] < 0.3
    assert limit["rms"] < 1.5
    assert out["metrics"]["direction_source"] == "triangle normals"


def test_single_view_point_cloud(partial, tmp_path):
    paths, _, cloud, full, truth = partial
    out = run_fit(cloud, paths["landmarks"], tmp_path / "geometry.usda", frame="scan")
    assert any("cannot test orientation" in n for n in out["notes"]), out["notes"]
    seen = _seen(out["limit_points"], full.points)
    faces = out["render_faces"][seen[out["render_faces"]].all(axis=1)]
    displaced = evaluate.surface_distance(out["render_points"], faces, truth)
    limit = evaluate.surface_distance(out["limit_points"], out["render_faces"], truth)
    print(f"point cloud: displaced RMS (seen part) {displaced['rms']:.3f} mm, limit RMS {limit['rms']:.3f} mm")
    assert displaced["rms"] < 0.35
    assert limit["rms"] < 1.5
