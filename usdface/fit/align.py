"""Initial alignment of the base mesh to the subject: a similarity transform from landmarks."""

from __future__ import annotations

import numpy as np


def similarity_transform(src, dst):
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991).

    Parameters
    ----------
    src, dst : (K, 3) float arrays of corresponding points, K >= 3 and not collinear

    Returns
    -------
    scale : float
    rotation : (3, 3) float64 array (proper: det = +1)
    translation : (3,) float64 array
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rotation = u @ np.diag(d) @ vt
    var_s = (xs ** 2).sum() / len(src)
    scale = float((sig * d).sum() / var_s)
    translation = mu_d - scale * rotation @ mu_s
    return scale, rotation, translation


def apply_similarity(points, scale, rotation, translation):
    """``s R p + t`` for (N, 3) points."""
    return scale * np.asarray(points, dtype=np.float64) @ rotation.T + translation
