"""The fit's parts against exact answers: alignment, umbrella, projection weights, displacement."""

import numpy as np
import pytest

from usdface.fit.align import apply_similarity, similarity_transform
from usdface.fit.displace import scalar_displacement, smooth_displacement
from usdface.geometry.fitting import Schedule, fit_surface, surface_operators, umbrella_operator
from usdface.geometry import loop
from usdface.usd import basemesh
from conftest import grid_patch


def test_similarity_transform_recovers_known_transform():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(29, 3)) * 50
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    th = 0.7
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
    dst = 1.3 * src @ R.T + [4.0, -7.0, 2.0]
    s, R2, t = similarity_transform(src, dst)
    assert s == pytest.approx(1.3, rel=1e-12)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(apply_similarity(src, s, R2, t), dst, atol=1e-9)
    # a reflection is never returned
    s, R3, _ = similarity_transform(src, src * [-1, 1, 1])
    assert np.linalg.det(R3) > 0


def test_umbrella_operator_is_vertex_minus_neighbour_mean():
    p, f, _ = grid_patch(3)
    U = umbrella_operator(f, len(p))
    np.testing.assert_allclose(U @ np.ones(len(p)), 0, atol=1e-14)
    # interior vertex 5 of a 4x4 grid with mixed diagonals: check against its neighbours by hand
    e = {tuple(sorted(x)) for tri in f for x in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))}
    nb = sorted({b if a == 5 else a for a, b in e if 5 in (a, b)})
    np.testing.assert_allclose((U @ p)[5], p[5] - p[nb].mean(axis=0), atol=1e-12)


def test_fit_recovers_a_smoothly_deformed_base_surface():
    """Scan = limit surface of a deformed base mesh; the fit must find that surface."""
    face = basemesh.load_base_mesh()
    target = face.points + np.stack([0.5 * np.sin(face.points[:, 1] / 30), 0 * face.points[:, 0],
                                     1.5 * np.cos(face.points[:, 0] / 40)], axis=1)
    fine = loop.subdivision_levels(face.faces, len(face.points), face.sharp_edges, 4)[-1]
    scan = loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) @ (fine.matrix @ target)
    A = loop.limit_matrix(face.faces, len(face.points), face.sharp_edges)
    landmarks = {n: (A @ target)[i] for n, i in face.features.items()}
    res = fit_surface(face, scan, landmarks, schedule=Schedule(iterations=12))
    import pymeshlab

    ops = surface_operators(face, 3)
    ms = pymeshlab.MeshSet()  # distances by an independent implementation
    ms.add_mesh(pymeshlab.Mesh(ops.matrix @ res.points, ops.faces))
    ms.add_mesh(pymeshlab.Mesh(scan, fine.faces))
    r = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, samplenum=len(ops.faces))
    # not exact: the last lambda (0.001) still pulls towards the base shape; a wrong term would be mm off
    assert r["RMS"] < 0.1 and r["max"] < 1.0, r
    assert len(res.history) <= 12
    e = [h["E"] for h in res.history]
    assert e[-1] < 0.1 * e[0]


def test_displacement_along_normals_to_a_plane():
    # scan: the plane z = 1 (two big triangles); surface points at z = 0 with normals +z and tilted
    scan_v = np.array([[-10, -10, 1], [10, -10, 1], [10, 10, 1], [-10, 10, 1]], float)
    scan_f = np.array([[0, 1, 2], [0, 2, 3]])
    pts = np.array([[0, 0, 0], [1, 2, 0], [3, -1, 2.5], [50, 50, 0]], float)
    n = np.array([[0, 0, 1], [0, 0.6, 0.8], [0, 0, 1], [0, 0, 1]], float)
    d, ok = scalar_displacement(pts, n, scan_v, scan_f, bound=2.0)
    np.testing.assert_allclose(d[:3], [1.0, 1.0 / 0.8, -1.5], atol=1e-6)  # both directions
    assert ok.tolist() == [True, True, True, False] and d[3] == 0  # off the scan: zero and flagged
    d2, ok2 = scalar_displacement(pts[:1], n[:1], scan_v, scan_f, bound=0.5)
    assert not ok2[0] and d2[0] == 0  # beyond the bound


def test_point_cloud_displacement_and_smoothing():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-10, 10, size=(4000, 2))
    cloud = np.c_[xy, 0.7 + 0 * xy[:, 0]]
    p, f, _ = grid_patch(8)
    p = p - [5, 5, 0]
    p[:, 2] = 0
    n = np.tile([0, 0, 1.0], (len(p), 1))
    d, ok = scalar_displacement(p, n, cloud, None, bound=2.0)
    assert ok.all()
    np.testing.assert_allclose(d, 0.7, atol=1e-9)
    noisy = d + rng.normal(0, 0.1, len(d))
    sm = smooth_displacement(noisy, ok, f, passes=2)
    assert np.std(sm - 0.7) < 0.75 * np.std(noisy - 0.7)
    ok[3] = False
    assert smooth_displacement(np.where(ok, noisy, 0.0), ok, f, 1)[3] == 0.0  # flagged stays zero


def test_stratified_subset_is_even_seeded_and_stable():
    """One point per grid cell: even over the area whatever the sampling density, fewer gaps than a random
    draw, and the same subset for the same points in another order or after rounding-level changes."""
    from scipy.spatial import cKDTree

    from usdface.geometry.fitting import stratified_subset

    rng = np.random.default_rng(np.random.SeedSequence(7))
    # a surface sampled unevenly: a dense patch (x < 20, a fifth of the area, two thirds of the points)
    dense = rng.uniform([0, 0], [20, 100], (40_000, 2))
    sparse = rng.uniform([20, 0], [100, 100], (20_000, 2))
    uv = np.concatenate([dense, sparse])
    pts = np.c_[uv, 5 * np.sin(uv[:, 0] / 10)]
    idx = stratified_subset(pts, 5000, seed=3)
    assert 4000 < len(idx) < 7500 and len(np.unique(idx)) == len(idx) and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(idx, stratified_subset(pts, 5000, seed=3))
    assert not np.array_equal(idx, stratified_subset(pts, 5000, seed=4))
    # even over the area: about a fifth in the dense patch (a random draw would take two thirds) ...
    assert abs(np.mean(idx < 40_000) - 0.2) < 0.04
    # ... and the largest hole (farthest point from the subset) smaller than a random subset's
    rand = rng.choice(len(pts), len(idx), replace=False)
    gap = cKDTree(pts[idx]).query(pts)[0].max()
    gap_random = cKDTree(pts[rand]).query(pts)[0].max()
    assert gap < 0.8 * gap_random, (gap, gap_random)
    # the choice follows the points' ids, not their order, and survives rounding-level noise
    perm = rng.permutation(len(pts))
    again = perm[stratified_subset(pts[perm] + rng.normal(0, 1e-9, pts.shape), 5000, seed=3, ids=perm)]
    assert len(np.setxor1d(again, idx)) < 0.005 * len(idx)
    np.testing.assert_array_equal(stratified_subset(pts[:100], 5000), np.arange(100))
