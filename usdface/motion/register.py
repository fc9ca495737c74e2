"""Registration of markers to the face (issue 11): rigid stabilisation, the similarity to the face, and
the projection of each marker onto the rest surface (its sample point p_j of section 4.1)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from usdface.errors import UsdFaceError


def _weighted_kabsch(src, dst, w):
    """Per-frame rigid fits dst ~ R src + t with weights w: src (K, 3) or (F, K, 3), dst (F, K, 3),
    w (F, K) >= 0 -> R (F, 3, 3), t (F, 3) (batched SVD, no loop over frames)."""
    src = np.broadcast_to(src, dst.shape)
    ws = w.sum(axis=1, keepdims=True)
    cs = (w[..., None] * src).sum(axis=1) / ws
    cd = (w[..., None] * dst).sum(axis=1) / ws
    H = np.einsum("fk,fki,fkj->fij", w, src - cs[:, None], dst - cd[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.transpose(0, 2, 1) @ U.transpose(0, 2, 1)))
    D = np.zeros_like(H)
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = Vt.transpose(0, 2, 1) @ D @ U.transpose(0, 2, 1)
    t = cd - np.einsum("fij,fj->fi", R, cs)
    return R, t


def stabilise(stab, rest, threshold=2.5, floor_mm=1.0, iterations=6, return_used=False, source=None):
    """The rigid head motion of every frame: T_t (4, 4) with stab_t ~ R_t rest + t_t (Kabsch).

    Outliers (a marker that slid or was mislabelled) are rejected per frame: after each fit, markers with a
    residual above max(``threshold`` x the median residual, ``floor_mm``) get weight 0 and the frame is
    refit (``iterations`` times); gaps (NaN) have weight 0 throughout.

    Parameters
    ----------
    stab : (F, K, 3) stabilising markers per frame, mm, NaN = gap
    rest : (K, 3) the same markers at rest (the head frame)

    Returns
    -------
    T : (F, 4, 4) float64, rest (head) -> capture frame; stabilised points are T^-1 applied
    rms : (F,) float64, RMS residual (mm) of the markers kept
    used : (F,) int, markers kept (only with ``return_used``)

    Raises UsdFaceError when a frame has fewer than 3 present markers (naming the first such frame).
    """
    stab = np.asarray(stab, np.float64)
    rest = np.asarray(rest, np.float64)
    present = np.isfinite(stab).all(axis=2)
    few = present.sum(axis=1) < 3
    if few.any():
        raise UsdFaceError(f"frame {int(np.flatnonzero(few)[0])} has fewer than 3 stabilising markers "
                           f"({int(few.sum())} such frames)", source)
    dst = np.where(present[..., None], stab, 0.0)
    w = present.astype(np.float64)
    # a rotation needs markers that span a plane: the spread of each frame's present markers (the singular
    # values of their covariance, vectorised over frames) must not collapse to a point or a line
    n = present.sum(axis=1)[:, None, None]
    centred = np.where(present[..., None], dst - dst.sum(axis=1, keepdims=True) / n, 0.0)
    sv = np.linalg.svd(np.einsum("fki,fkj->fij", centred, centred) / n, compute_uv=False)  # (F, 3) mm^2
    flat = ~((sv[:, 0] > 1e-6) & (sv[:, 1] > 1e-6 * sv[:, 0]))
    if flat.any():
        f = int(np.flatnonzero(flat)[0])
        shape = "at one point" if sv[f, 0] <= 1e-6 else "on one line"
        err = UsdFaceError(f"frame {f}'s stabilising markers are {shape} ({int(flat.sum())} such frames): the "
                           f"head's rotation there is unknown", source)
        err.frame, err.shape, err.count = f, shape, int(flat.sum())
        raise err
    for _ in range(iterations):
        R, t = _weighted_kabsch(rest, dst, w)
        res = np.linalg.norm(np.einsum("fij,kj->fki", R, rest) + t[:, None] - dst, axis=2)
        med = np.nanmedian(np.where(present, res, np.nan), axis=1, keepdims=True)
        keep = present & (res <= np.maximum(threshold * med, floor_mm))
        # never fewer than 3: keep the 3 best where rejection would leave fewer
        short = keep.sum(axis=1) < 3
        if short.any():
            order = np.argsort(np.where(present, res, np.inf), axis=1)[:, :3]
            best = np.zeros_like(keep)
            np.put_along_axis(best, order, True, axis=1)
            keep = np.where(short[:, None], best & present, keep)
        w = keep.astype(np.float64)
    R, t = _weighted_kabsch(rest, dst, w)
    res = np.linalg.norm(np.einsum("fij,kj->fki", R, rest) + t[:, None] - dst, axis=2)
    rms = np.sqrt((w * res ** 2).sum(axis=1) / w.sum(axis=1))
    T = np.tile(np.eye(4), (len(stab), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, t
    return (T, rms, w.sum(axis=1).astype(int)) if return_used else (T, rms)


def align_to_face(markers_rest, pairs):
    """The similarity (Umeyama) taking the rest markers onto the face: face ~ s R m + t.

    Parameters
    ----------
    markers_rest : (M, 3) markers at the rest frame (capture units converted to mm)
    pairs : (marker_indices (N,), face_points (N, 3)): the mapped features (N >= 3, not collinear)

    Returns s float, R (3, 3), t (3,).
    """
    idx, face = pairs
    src = np.asarray(markers_rest, np.float64)[np.asarray(idx, np.int64)]
    dst = np.asarray(face, np.float64).reshape(-1, 3)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    U, sig, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(sig) @ D) / (a ** 2).sum(axis=1).mean())
    return s, R, md - s * R @ ms


def _closest_on_triangles(p, a, b, c):
    """Closest points on triangles (a, b, c) (N, 3) to p (N, 3) (Ericson, Real-Time Collision Detection
    5.1.5), vectorised: -> points (N, 3), barycentrics (N, 3)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(p)
    bary = np.zeros((n, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        bary[:] = np.c_[1 - v - w, v, w]  # the interior
        # edges then vertices overwrite (the order makes the region tests exclusive)
        cases = [
            ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: np.c_[1 - d1 / (d1 - d3), d1 / (d1 - d3), 0 * d1]),
            ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: np.c_[1 - d2 / (d2 - d6), 0 * d2, d2 / (d2 - d6)]),
            ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
             lambda: np.c_[0 * d4, 1 - (d4 - d3) / ((d4 - d3) + (d5 - d6)), (d4 - d3) / ((d4 - d3) + (d5 - d6))]),
            ((d1 <= 0) & (d2 <= 0), lambda: np.tile([1.0, 0, 0], (n, 1))),
            ((d3 >= 0) & (d4 <= d3), lambda: np.tile([0, 1.0, 0], (n, 1))),
            ((d6 >= 0) & (d5 <= d6), lambda: np.tile([0, 0, 1.0], (n, 1))),
        ]
        for mask, value in cases:
            if mask.any():
                bary[mask] = value()[mask]
    bary = np.nan_to_num(bary, nan=1.0 / 3)
    return bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c, bary


def project_to_surface(points, V, F, candidates=32):
    """The closest point of a triangle mesh to each point.

    Parameters
    ----------
    points : (N, 3); V : (Nv, 3) vertices; F : (T, 3) triangles
    candidates : triangles examined per point: those with the nearest centroids, plus every triangle
        touching the nearest vertex

    Returns closest (N, 3), distances (N,), triangle ids (N,) int64, barycentrics (N, 3).
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    k = min(candidates, len(F))
    _, cand = cKDTree(V[F].mean(axis=1)).query(points, k=k)
    cand = cand.reshape(len(points), k)
    # the triangles around the nearest vertex too (a long sliver's centroid can be far)
    _, nv = cKDTree(V).query(points)
    tri_of = np.argsort(F.ravel() // 1, kind="stable")
    order = F.ravel()[tri_of]
    start = np.searchsorted(order, nv)
    ring = np.stack([tri_of[np.minimum(start + i, len(order) - 1)] // 3 for i in range(12)], axis=1)
    ring = np.where(order[np.minimum(start[:, None] + np.arange(12), len(order) - 1)] == nv[:, None], ring,
                    cand[:, :1])
    cand = np.concatenate([cand, ring], axis=1)
    n, c = cand.shape
    tri = F[cand.ravel()]
    p = np.repeat(points, c, axis=0)
    q, bary = _closest_on_triangles(p, V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]])
    d = np.linalg.norm(q - p, axis=1).reshape(n, c)
    best = np.argmin(d, axis=1)
    pick = np.arange(n) * c + best
    return q[pick], d[np.arange(n), best], cand[np.arange(n), best], bary[pick]
