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


#: The band of issue 27's texture measure: wavelengths 1-5 mm. A Gaussian blur of sigma keeps half the
#: amplitude of a wavelength of 2 pi sigma / sqrt(2 ln 2) = 5.34 sigma, so the band is the difference of
#: the blurs at sigma = 1 / 5.34 and 5 / 5.34 mm.
BAND_MM = (1.0, 5.0)
_HALF_AMPLITUDE = 2.0 * np.pi / np.sqrt(2.0 * np.log(2.0))


def fill_region(filled: np.ndarray) -> np.ndarray:
    """(S, S) bool: the largest 8-connected component of a map's filled texels (the strip under the hat)."""
    from scipy import ndimage

    labels, n = ndimage.label(np.asarray(filled, bool), structure=np.ones((3, 3)))
    if not n:
        return np.zeros(np.shape(filled), bool)
    return labels == 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))


def fill_statistics(image: np.ndarray, region: np.ndarray, chart: np.ndarray, *, texel_mm: float,
                    ring_mm: float = 10.0) -> dict:
    """A filled region of an albedo map against the skin within ``ring_mm`` of it (issue 27's measure).

    ``mean_ratio`` (C,): the region's mean over the ring's, per channel; ``energy_ratio`` (C,): the mean
    square of the 1-5 mm band-pass (:data:`BAND_MM`: the difference of Gaussian blurs over the chart, each
    normalised by the chart's coverage) in the region over that in the ring, both away from the region's
    border by the band's largest sigma (so that neither mixes the other); ``region`` / ``ring`` texel counts.

    image : (S, S, C) or (S, S); region, chart : (S, S) bool; texel_mm : a texel's size on the surface
    """
    from scipy import ndimage

    x = np.asarray(image, np.float64)
    x = x[..., None] if x.ndim == 2 else x
    chart = np.asarray(chart, bool)
    region = np.asarray(region, bool) & chart
    dist_out = ndimage.distance_transform_edt(~region) * texel_mm
    dist_in = ndimage.distance_transform_edt(region) * texel_mm
    ring = chart & ~region & (dist_out <= ring_mm)
    lo, hi = (b / _HALF_AMPLITUDE / texel_mm for b in BAND_MM)
    w = chart.astype(np.float64)

    def blur(s):
        num = ndimage.gaussian_filter(x * w[..., None], (s, s, 0), mode="constant")
        den = ndimage.gaussian_filter(w, s, mode="constant")
        return num / np.maximum(den, 1e-9)[..., None]

    band = blur(lo) - blur(hi)
    margin = BAND_MM[1] / _HALF_AMPLITUDE
    inner = region & (dist_in > margin)
    outer = ring & (dist_out > margin) & (ndimage.distance_transform_edt(chart) * texel_mm > margin)
    if not inner.any() or not outer.any():
        raise ValueError("fill_statistics: the region or its ring is thinner than the band's margin "
                         f"({margin:.2f} mm)")
    energy = lambda m: (band[m] ** 2).mean(axis=0)  # noqa: E731
    return {"mean_ratio": x[region].mean(axis=0) / x[ring].mean(axis=0),
            "energy_ratio": energy(inner) / energy(outer), "region": int(region.sum()), "ring": int(ring.sum())}
