"""fit_mesh: the fit's functional on a mesh's own vertices, for a few target points (the motion stage's
estimated performer face), against a known smooth deformation."""

import numpy as np

from usdface.geometry.fitting import fit_mesh
from usdface.geometry.query import closest_points


def _sheet(n=40, size=120.0):
    from tests.motion.test_deform import _grid

    return _grid(n, size)


def _bulge(V):
    """A smooth deformation of the sheet: a wide bump and a stretch along x (mm)."""
    c = np.array([60.0, 60.0])
    r2 = ((V[:, :2] - c) ** 2).sum(axis=1)
    out = V.copy()
    out[:, 2] += 8.0 * np.exp(-r2 / (2 * 30.0 ** 2))
    out[:, 0] += 0.06 * (V[:, 0] - 60.0)
    return out


def test_fit_mesh_recovers_a_smooth_deformation_from_a_few_points():
    """40 points on the deformed sheet (and 6 anchored vertices) pull the sheet onto it: the points end on the
    fitted mesh, and its vertices (away from the border, which no point reaches) lie within a fifth of their
    starting distance of the deformed sheet."""
    V, F = _sheet()
    Vd = _bulge(V)
    rng = np.random.default_rng(np.random.SeedSequence(31))
    tri = rng.choice(len(F), 40, replace=False)
    q = np.einsum("kc,kcj->kj", rng.dirichlet([2, 2, 2], 40), Vd[F[tri]])
    anchors = [(int(v), Vd[v]) for v in rng.choice(len(V), 6, replace=False)]
    fit = fit_mesh(V, F, q, anchors, lam=1.0)
    assert fit.points.shape == V.shape and np.sqrt(np.mean(fit.distance ** 2)) < 0.05 and fit.anchor_rms < 0.05
    inner = (np.abs(V[:, :2] - 60.0) < 40.0).all(axis=1)
    before = closest_points(V[inner], Vd, F)[0]
    after = closest_points(fit.points[inner], Vd, F)[0]
    assert np.median(after) < 0.2 * np.median(before) and np.percentile(after, 95) < 0.3 * np.percentile(before, 95)
    # each point's place on the fitted mesh (triangle, barycentrics) is where it lies on it
    on = np.einsum("kc,kcj->kj", fit.bary, fit.points[F[fit.triangle]])
    np.testing.assert_allclose(on, q, atol=0.05)


def test_fit_mesh_keeps_the_mesh_where_the_points_already_lie():
    """Points on the mesh itself change nothing (the smoothness is the umbrella of the change)."""
    V, F = _sheet(20)
    rng = np.random.default_rng(np.random.SeedSequence(32))
    tri = rng.choice(len(F), 15, replace=False)
    q = np.einsum("kc,kcj->kj", rng.dirichlet([2, 2, 2], 15), V[F[tri]])
    fit = fit_mesh(V, F, q, [(3, V[3])])
    np.testing.assert_allclose(fit.points, V, atol=1e-8)


def test_a_piece_no_point_reaches_stays_where_it_was():
    """Two disconnected sheets, points on the first only: the second keeps its place (the umbrella alone would
    leave its translation free)."""
    V, F = _sheet(15)
    V2 = np.r_[V, V + [0.0, 0.0, 50.0]]
    F2 = np.r_[F, F + len(V)]
    rng = np.random.default_rng(np.random.SeedSequence(33))
    tri = rng.choice(len(F), 20, replace=False)
    q = np.einsum("kc,kcj->kj", rng.dirichlet([2, 2, 2], 20), _bulge(V)[F[tri]])
    fit = fit_mesh(V2, F2, q, [])
    np.testing.assert_allclose(fit.points[len(V):], V2[len(V):], atol=1e-4)  # was off by 100 mm without the pull
    assert np.abs(fit.points[:len(V)] - V).max() > 1.0  # the reached sheet moved
