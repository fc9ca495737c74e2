"""Initial alignment of the base mesh to the subject (paper section 3.1): a similarity transform from the
landmarks, its checks (the landmarks on the scan, in its units, shaped like a face), and the rigid move of the
scan into the base mesh's head frame."""

from __future__ import annotations

import dataclasses

import numpy as np

from usdface.errors import UsdFaceError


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


def check_overlap(scan_points, landmarks: dict, scan_path, landmarks_path):
    """Raise a one-line error when the landmarks do not lie on the scan (wrong units, wrong files)."""
    lm = np.array(list(landmarks.values()), dtype=np.float64)
    scan_points = np.asarray(scan_points, np.float64)

    def nearest(points):  # a few dozen landmarks: brute force, no tree to build over the scan
        return np.array([np.sqrt(np.min(np.einsum("ij,ij->i", points - p, points - p))) for p in lm])

    lm_extent = float(np.linalg.norm(lm.max(axis=0) - lm.min(axis=0)))
    limit = max(10.0, 0.1 * lm_extent)
    # Every k-th point first: its distances bound the true ones from above, so a pass there is a pass.
    if np.median(nearest(scan_points[:: max(1, len(scan_points) // 20_000)])) <= limit:
        return
    dist = nearest(scan_points)
    if np.median(dist) <= limit:
        return
    scan_extent = float(np.linalg.norm(scan_points.max(axis=0) - scan_points.min(axis=0)))
    ratio = scan_extent / max(lm_extent, 1e-12)
    if ratio > 20 or ratio < 1 / 20:
        raise UsdFaceError(f"the scan spans {scan_extent:.4g} mm but the landmarks ({landmarks_path}) span "
                           f"{lm_extent:.4g} mm: are they in different units? (give --units, or fix the "
                           "landmarks' \"units\")", scan_path)
    raise UsdFaceError(f"the landmarks of {landmarks_path} lie {np.median(dist):.3g} mm (median) from the scan: "
                       "the scan does not overlap them", scan_path)


def align_base(face, landmarks: dict, limit, landmarks_path=None):
    """The base mesh moved by the similarity that best maps its feature limit positions to the landmarks.

    Returns the aligned FaceMesh and a dict (scale, rotation, translation, rms_mm, residuals_mm by name).
    """
    names = [n for n in sorted(landmarks) if n in face.features]
    src = (limit @ face.points)[[face.features[n] for n in names]]
    dst = np.array([landmarks[n] for n in names])
    s, R, t = similarity_transform(src, dst)
    if not (0.25 < s < 4.0):
        raise UsdFaceError(f"aligning the base mesh to the landmarks needs a scale of {s:.3g}: the landmarks do "
                           "not look like a face in millimetres", landmarks_path)
    residuals = np.linalg.norm(apply_similarity(src, s, R, t) - dst, axis=1)
    rms = float(np.sqrt(np.mean(residuals ** 2)))
    aligned = dataclasses.replace(face, points=apply_similarity(face.points, s, R, t))
    return aligned, {"scale": s, "rotation": R, "translation": t, "rms_mm": rms,
                     "residuals_mm": dict(zip(names, residuals.tolist()))}


def check_landmark_residuals(alignment: dict, limit_mm: float, landmarks_path) -> None:
    """A one-line error naming the worst landmarks when the similarity leaves any of them more than
    ``limit_mm`` from where the base face puts it: swapped or mislabelled landmarks, not a face shape."""
    res = alignment["residuals_mm"]
    worst = sorted(res, key=res.get, reverse=True)
    if res[worst[0]] <= limit_mm:
        return
    named = ", ".join(f"{n} {res[n]:.1f} mm" for n in worst[:3])
    raise UsdFaceError(f"the landmarks do not fit a face: after the best similarity the worst are {named} off "
                       f"(limit {limit_mm:g} mm): are names swapped or points mislabelled?", landmarks_path)


def scan_directions(scan, log):
    """The directions the fit tests a scan point's orientation with, and where they came from: the scan's view
    directions, else its normals, else its triangles' vertex normals, else none (each fallback noted by
    ``log``)."""
    if scan.view_dirs is not None:
        return scan.view_dirs, "view directions"
    if scan.normals is not None:
        log("the scan has no view directions: the fit tests orientation with the scan's normals")
        return scan.normals, "scan normals"
    if scan.faces is not None and len(scan.faces):
        from usdface.geometry.query import vertex_normals

        log("the scan has no view directions or normals: the fit tests orientation with normals of its triangles")
        return vertex_normals(scan.points, scan.faces), "triangle normals"
    log("the scan has no view directions, normals or triangles: the fit cannot test orientation")
    return None, "none"


def rigid_to_head(alignment: dict) -> np.ndarray:
    """The 4x4 rigid transform (column vectors) from scan millimetres to the base mesh's head frame.

    The landmark similarity maps the base to the scan, ``x = s R b + t``; its rigid part inverted,
    ``h = R^T (x - t)``, puts the subject's origin where the base's is (between the eyes) and its
    axes along the base's (Y up, +Z forward) without resizing the subject (the scale ``s`` stays
    out: the subject keeps its own size).
    """
    R, t = alignment["rotation"], alignment["translation"]
    M = np.eye(4)
    M[:3, :3] = R.T
    M[:3, 3] = -R.T @ t
    return M


def transform_scan(scan, landmarks: dict, directions, M: np.ndarray):
    """The scan (points, normals, view directions), its landmarks and the fit's ``directions`` moved by the rigid
    4x4 ``M`` (column vectors)."""
    R, t = M[:3, :3], M[:3, 3]
    moved = dataclasses.replace(scan, points=scan.points @ R.T + t,
                                normals=None if scan.normals is None else scan.normals @ R.T,
                                view_dirs=None if scan.view_dirs is None else scan.view_dirs @ R.T)
    lm = {k: (np.asarray(v, np.float64) @ R.T + t) for k, v in landmarks.items()}
    return moved, lm, None if directions is None else directions @ R.T
