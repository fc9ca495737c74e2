"""What a sparse real marker set needs of the deformation (issue 23), each step against an independent
computation: the continuous normalisation, the harmonic extension beyond the controls' reach, the widened
taper, the temporal gap fill and the markers' own lip sides."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from conftest import grid_patch
from usdface.motion import deform, drive


def _plane(n=40, size=100.0):
    """A flat (n+1)^2 grid of size x size mm in XY, z = 0, and its triangles."""
    points, faces, _ = grid_patch(n)
    points = points / 10.0 * size
    points[:, 2] = 0.0
    return points, faces


def test_continuous_normalisation_equals_the_papers_where_the_alphas_sum_to_one_and_has_no_jump():
    points, _ = _plane(60)
    samples = np.array([[30.0, 50.0, 0.0], [62.0, 50.0, 0.0]])
    r = 20.0
    paper = deform.control_weights(points, samples, r).toarray()
    cont = deform.control_weights(points, samples, r, continuous=True).toarray()
    d = np.linalg.norm(points[:, None] - samples[None], axis=2)
    alpha = np.where(d < r, 0.5 + 0.5 * np.cos(np.pi * np.minimum(d / r, 1)), 0.0)
    total = alpha.sum(1)
    np.testing.assert_allclose(cont, alpha / np.maximum(total, 1.0)[:, None], atol=1e-6)
    full = total >= 1
    np.testing.assert_allclose(cont[full], paper[full], atol=1e-6)
    # along the line between the two controls, the paper's weight of the first control jumps where the second's
    # support begins (from alpha_1 to ~1); the continuous one does not
    line = np.flatnonzero(np.abs(points[:, 1] - 50.0) < 1e-9)
    line = line[np.argsort(points[line, 0])]
    step = lambda w: np.abs(np.diff(w[line, 0])).max()  # noqa: E731
    spacing = 100.0 / 60
    # the continuous weights change no faster than the raised cosine itself (slope at most pi / (2 r) per mm)
    assert step(paper) > 0.5 and step(cont) <= 1.02 * np.pi / (2 * r) * spacing
    # the sample matrix is the same both ways (alpha_kk = 1: a sample's alphas always sum to at least 1)
    A = deform.sample_matrix(samples, r)
    np.testing.assert_allclose(deform.control_weights(samples, samples, r, continuous=True).toarray(), A, atol=1e-6)


def test_the_extension_is_harmonic_keeps_the_reached_rows_and_fades_to_zero_far_away():
    points, faces = _plane(40)
    samples = np.array([[40.0, 40.0, 0.0], [60.0, 45.0, 0.0], [50.0, 60.0, 0.0]])
    r, reach = 15.0, 35.0
    W = deform.control_weights(points, samples, r, continuous=True)
    cover = deform.coverage(points, samples, r)
    E = deform.extend_weights(W, cover, points, faces, samples, reach).toarray().astype(np.float64)
    Wd = W.toarray()
    full = cover >= 1 - 1e-9
    np.testing.assert_allclose(E[full], Wd[full], atol=1e-6)  # the paper's weights where the controls reach
    far = np.linalg.norm(points[:, None] - samples[None], axis=2).min(1) > reach
    assert far.sum() > 100 and np.abs(E[far]).max() == 0.0
    assert E.min() >= -1e-6 and E.sum(1).max() <= 1 + 1e-5  # a convex combination (the maximum principle)
    # independently: H is harmonic on the free vertices for libigl's cotangent Laplacian (a regular grid has
    # no obtuse angle, so the clipped intrinsic Laplacian is the plain one); W' = W + (1 - c) H
    import igl

    L = sp.csr_matrix(igl.cotmatrix(points, faces))
    free = ~full & ~far
    H = np.zeros_like(E)
    H[full] = Wd[full]
    H[free] = (E[free] - Wd[free]) / (1 - cover[free])[:, None]
    residual = (L @ H)[free]
    assert np.abs(residual).max() < 1e-4 * np.abs(L.diagonal()).max()
    # beyond the reach: nothing; within, a vertex no control reaches moves with its neighbourhood
    gone = free & (cover == 0)
    assert gone.sum() > 50 and E[gone].sum(1).max() > 0.3
    # with no fade (reach inf) a connected mesh's rows are a partition of unity: a rigid translation of the
    # controls moves every vertex by it
    E_inf = deform.extend_weights(W, cover, points, faces, samples, np.inf).toarray()
    np.testing.assert_allclose(E_inf[cover < 1].sum(1) + 0 * 0, np.ones((cover < 1).sum()), atol=1e-4)


def test_the_extension_survives_a_degenerate_triangle_and_an_unused_vertex():
    """A user's face with a triangle that repeats a corner, one of no area and a last vertex no triangle uses:
    the Laplacian leaves them out (libigl gives NaN weights and sizes L by the largest used index)."""
    points, faces = _plane(20)
    points = np.r_[points, [[500.0, 500.0, 0.0]]]  # unused, far from everything
    faces = np.r_[faces, [[5, 5, 6], [0, 1, 1]]]
    samples = np.array([[40.0, 40.0, 0.0], [60.0, 50.0, 0.0]])
    W = deform.control_weights(points, samples, 15.0, continuous=True)
    E = deform.extend_weights(W, deform.coverage(points, samples, 15.0), points, faces, samples, np.inf).toarray()
    assert np.isfinite(E).all() and np.abs(E[-1]).max() == 0.0  # the unused vertex: an island, pinned at rest
    assert E[:-1].sum(1).min() > 0.99  # every used vertex follows (no fade)


def test_the_widened_taper_holds_the_margins_and_rises_smoothly_to_one():
    points, faces = _plane(50)
    taper = np.ones(len(points))
    margin = np.flatnonzero(np.abs(points[:, 0] - 50.0) < 1e-9)  # a vertical line of margin vertices
    taper[margin] = 0.0
    near = np.abs(points[:, 0] - 50.0) <= 4.0
    taper[near & (taper > 0)] = np.abs(points[near & (taper > 0), 0] - 50.0) / 4.0  # the eyes stage's 4 mm ramp
    wide = deform.widen_taper(taper, points, faces, 16.0)
    assert (wide[margin] == 0).all() and (wide <= taper + 1e-12).all()
    x = np.abs(points[:, 0] - 50.0)
    s = np.clip(x / 16.0, 0, 1)
    np.testing.assert_allclose(wide, np.minimum(taper, s * s * (3 - 2 * s)), atol=1e-9)  # edge paths are straight
    assert (wide[x >= 16.0] == 1.0).all()
    # no margin, or no width: the taper as it was
    np.testing.assert_array_equal(deform.widen_taper(np.ones(len(points)), points, faces, 16.0), 1.0)
    np.testing.assert_array_equal(deform.widen_taper(taper, points, faces, 0.0), taper)


def test_a_gap_is_filled_from_the_neighbours_and_the_markers_own_offset_without_a_step():
    rng = np.random.default_rng(4)
    samples = np.c_[rng.uniform(0, 60, (12, 2)), np.zeros(12)]
    A = deform.sample_matrix(samples, 30.0)
    F = 120
    t = np.arange(F) / 60.0
    # every marker follows a smooth common motion; marker 5 adds its own drift (a forehead marker under raised
    # brows moves far less than its neighbours)
    common = np.stack([np.sin(2 * t), 3 * np.sin(3 * t), np.zeros(F)], 1)
    P = np.repeat(common[:, None], 12, axis=1) * (1 + samples[:, 0] / 60.0)[None, :, None]
    P[:, 5] = -0.5 * P[:, 5] + np.c_[0.05 * np.arange(F), np.zeros(F), np.zeros(F)]
    truth = P.copy()
    P[40:70, 5] = np.nan
    P[100:, 7] = np.nan  # a gap to the take's end: the offset is held
    filled, runs = drive.fill_gaps(P, A, 1.5)
    assert runs == 2 and np.isfinite(filled).all()
    np.testing.assert_array_equal(filled[~np.isnan(P)], P[~np.isnan(P)])  # the observed values untouched
    # the fill joins both ends: the step into and out of the gap is no larger than the steps inside it (the
    # neighbours' own speed) or the marker's own; no jump where the marker drops out or comes back
    own = np.abs(np.diff(truth[:, 5], axis=0)).max()
    inner = np.abs(np.diff(filled[40:70, 5], axis=0)).max()
    for a, b in ((39, 40), (69, 70)):
        assert np.abs(filled[b, 5] - filled[a, 5]).max() <= 1.1 * max(inner, own)
    # independently: the spatial prediction of the present markers (their clamped SVD solve, renormalised
    # weights at the missing sample) plus the offset interpolated linearly in time
    alpha = A / np.diag(A)[:, None]
    J = [j for j in range(12) if j != 5]
    aJJ = alpha[np.ix_(J, J)] / np.where((alpha[np.ix_(J, J)] > 0).sum(1) > 1, alpha[np.ix_(J, J)].sum(1), 1)[:, None]
    amJ = alpha[[5]][:, J]
    amJ = amJ / (amJ.sum() if (amJ > 0).sum() > 1 else 1.0)
    row = amJ @ deform.clamped_inverse(aJJ, 1.5)
    pred = np.einsum("j,fjk->fk", row[0], truth[:, J])
    off0, off1 = truth[39, 5] - pred[39], truth[70, 5] - pred[70]
    w = ((np.arange(40, 70) - 40 + 1) / 31.0)[:, None]
    np.testing.assert_allclose(filled[40:70, 5], pred[40:70] + (1 - w) * off0 + w * off1, atol=1e-9)
    # the spatial fill alone (the per-frame re-solve) would have stepped at the gap's start
    assert np.abs(pred[40] - truth[39, 5]).max() > 3 * own


def test_the_markers_lip_sides_come_from_the_takes_own_mouth():
    """Markers above / below the performer's own lip line get +-MOUTH, those on it (the corners) and beyond the
    mouth's region neither; without the four lip features, no sides (the face's vertex tags stand)."""
    from usdface.motion.drive import Registration

    # the performer's mouth: corners at x = +-25, the lip line at y = 0; markers above, below and at the corners
    at_rest = np.array([[25.0, 0.0, 0.0], [-25.0, 0.0, 0.0], [0.0, 6.0, 2.0], [0.0, -6.0, 2.0],
                        [12.0, 4.0, 1.0], [12.0, -4.0, 1.0], [0.0, -40.0, 0.0], [0.0, 0.5, 0.0],
                        [0.0, 70.0, 0.0]])
    names = ["LMTH", "RMTH", "ULIP", "LLIP", "LULP", "LLLP", "CHIN", "MID", "FORE"]
    features = {"cheilion_l": "LMTH", "cheilion_r": "RMTH", "labiale_superius": "ULIP", "labiale_inferius": "LLIP"}
    index = {n: i for i, n in enumerate(names)}
    used = np.arange(len(names))
    reg = Registration(used=used, rest=at_rest, scale=1.0, rotation=np.eye(3), translation=np.zeros(3),
                       samples=at_rest.copy(), distance=np.zeros(len(names)), corners=np.zeros((len(names), 3), int),
                       bary=np.tile([1.0, 0, 0], (len(names), 1)), feature_rms=0.0)
    codes, strength = drive.lip_sides(reg, at_rest, features, index)
    got = dict(zip(names, codes.tolist()))
    # the chin is below the mouth (within twice its half-width), the forehead beyond the mouth's region
    assert got == {"LMTH": 0, "RMTH": 0, "ULIP": 1, "LLIP": -1, "LULP": 1, "LLLP": -1, "CHIN": -1, "MID": 0,
                   "FORE": 0}
    assert (strength[codes != 0] > 0.5).all() and (strength[codes == 0] == 0).all()
    assert drive.lip_sides(reg, at_rest, {k: v for k, v in features.items() if k != "labiale_inferius"}, index) is None
