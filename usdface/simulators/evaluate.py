"""Measuring a result against a synthetic subject's ground truth, independently of the code under test.

Distances are computed with pymeshlab's Hausdorff filter (VCG's exact
point-to-mesh distance), not with the libigl queries the fit uses. The face
region is the truth's ``primvars:faceRegion``: a sample counts when the
nearest truth vertex lies in it.
"""

from __future__ import annotations

import os

import numpy as np

from usdface.errors import UsdFaceError


def load_truth(path: str | os.PathLike) -> dict:
    """Points (V, 3), faces (F, 3), faceRegion (V,) bool, the true features and eyes of a ``truth.usda``
    (:func:`usdface.usd.truth.read_truth`)."""
    from usdface.usd.truth import read_truth

    return read_truth(path)


def surface_distance(points, faces, truth: dict, samples: str = "vertices") -> dict:
    """RMS, mean and max distance from a mesh's vertices (in the face region) to the truth surface.

    Parameters
    ----------
    points : (V, 3) float array, faces : (F, 3) int array
        The mesh to measure (e.g. the displaced render mesh or the limit surface).
    truth : dict from :func:`load_truth`

    Returns
    -------
    dict with ``rms``, ``mean``, ``max`` (mm) and ``n`` (samples in the face region)
    """
    import pymeshlab
    from scipy.spatial import cKDTree

    points = np.asarray(points, np.float64)
    _, nearest = cKDTree(truth["points"]).query(points)
    keep = truth["face_region"][nearest]
    if not keep.any():
        raise UsdFaceError("no vertex of the mesh lies over the truth's face region")
    # Keep the faces whose three vertices are in the region; the filter samples their vertices.
    keep_face = keep[faces].all(axis=1)
    used = np.unique(faces[keep_face])
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(points[used], remap[faces[keep_face]]))
    ms.add_mesh(pymeshlab.Mesh(truth["points"], truth["faces"]))
    r = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleedge=False,
                                  samplefauxedge=False, sampleface=False, samplenum=len(used),
                                  maxdist=pymeshlab.PercentageValue(50))
    return {"rms": float(r["RMS"]), "mean": float(r["mean"]), "max": float(r["max"]), "n": int(r["n_samples"])}


def albedo_errors(estimate: np.ndarray, truth: np.ndarray, count: np.ndarray, *, min_count: int = 2,
                  bright: float = 0.1) -> dict:
    """An albedo map against the true one, the way issue 12 measures it.

    Over the texels of the true chart (true albedo above 0) seen by at least ``min_count``
    photographs (``count`` (S, S), the merge's photographs with a positive weight): per channel, the relative error ``|est - true| / true``
    where the true albedo is above ``bright``, and the absolute error where it is not. Returns a
    dict with ``texels`` (how many were measured), ``mean_rel`` and ``p95_rel`` (3,), ``mean_abs``
    and ``p95_abs`` (3,) (NaN for a channel with no dark texels), ``median_ratio`` (3,) (est / true:
    a scale error shows here) and ``rms_abs`` (3,).

    estimate, truth : (S, S, 3) linear reflectance
    """
    est = np.asarray(estimate, np.float64)
    tru = np.asarray(truth, np.float64)
    if est.shape != tru.shape:
        raise ValueError(f"estimate {est.shape} and truth {tru.shape} differ")
    # the truth's chart (texel centres inside it): a texel on the chart's border the estimate maps from a
    # jittered sample inside is outside the truth's
    seen = (np.asarray(count) >= min_count) & np.all(tru > 0, axis=-1)
    e, t = est[seen], tru[seen]  # (K, 3)
    out = {"texels": int(seen.sum()), "mean_rel": np.full(3, np.nan), "p95_rel": np.full(3, np.nan),
           "mean_abs": np.full(3, np.nan), "p95_abs": np.full(3, np.nan), "median_ratio": np.full(3, np.nan),
           "rms_abs": np.full(3, np.nan)}
    if not len(e):
        return out
    for c in range(3):
        hi = t[:, c] > bright
        if hi.any():
            rel = np.abs(e[hi, c] - t[hi, c]) / t[hi, c]
            out["mean_rel"][c], out["p95_rel"][c] = rel.mean(), np.percentile(rel, 95)
            out["median_ratio"][c] = np.median(e[hi, c] / t[hi, c])
        if (~hi).any():
            ab = np.abs(e[~hi, c] - t[~hi, c])
            out["mean_abs"][c], out["p95_abs"][c] = ab.mean(), np.percentile(ab, 95)
        out["rms_abs"][c] = np.sqrt(np.mean((e[:, c] - t[:, c]) ** 2))
    return out
