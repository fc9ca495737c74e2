"""Displacement: the fitted surface moved along its limit normals onto the scan (Lee, Moreton & Hoppe 2000).

For every vertex of the render mesh (the fitted control mesh subdivided to
the chosen level, at its limit positions), the line through the vertex along
its limit normal is intersected with the scan's triangulation in both
directions; the nearest hit within ``bound`` is the displacement. Vertices
without a hit get zero and are flagged.
"""

from __future__ import annotations

import numpy as np

from usdface.geometry.query import RayCaster


def scalar_displacement(points, normals, scan_points, scan_faces=None, bound=4.0, min_cos=0.3, neighbours=8):
    """Signed distances along the normals from the surface to the scan.

    Parameters
    ----------
    points : (V, 3) float array
        Limit positions of the render mesh vertices.
    normals : (V, 3) float array
        Unit limit normals.
    scan_points : (N, 3) float array
    scan_faces : (M, 3) int array, optional
        The scan's triangulation. Without it (a point cloud) the line is
        intersected with the plane fitted to the ``neighbours`` nearest scan
        points, accepted when the intersection lies among them.
    bound : float
        Largest accepted |displacement| (scan units).
    min_cos : float
        Hits on scan triangles tilted more than ``acos(min_cos)`` from the
        normal are rejected (they belong to another sheet of the surface).

    Returns
    -------
    displacement : (V,) float64 array (0 where there is no hit)
    valid : (V,) bool array
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if scan_faces is not None and len(scan_faces):
        caster = RayCaster(scan_points, scan_faces)
        t_out, _, n_out = caster.intersect(points, normals, bound)
        t_in, _, n_in = caster.intersect(points, -normals, bound)
        ok_out = np.isfinite(t_out) & (np.abs(np.einsum("ij,ij->i", n_out, normals)) >= min_cos)
        ok_in = np.isfinite(t_in) & (np.abs(np.einsum("ij,ij->i", n_in, normals)) >= min_cos)
        t_out = np.where(ok_out, t_out, np.inf)
        t_in = np.where(ok_in, t_in, np.inf)
        d = np.where(t_out <= t_in, t_out, -t_in)
        valid = np.isfinite(d)
        return np.where(valid, d, 0.0), valid
    return _point_cloud_displacement(points, normals, np.asarray(scan_points, np.float64), bound, min_cos,
                                     neighbours)


def _point_cloud_displacement(points, normals, scan_points, bound, min_cos, k):
    from scipy.spatial import cKDTree

    tree = cKDTree(scan_points)
    dist, idx = tree.query(points, k=k)
    nb = scan_points[idx]  # (V, k, 3)
    centre = nb.mean(axis=1)
    cov = np.einsum("vki,vkj->vij", nb - centre[:, None], nb - centre[:, None]) / k
    _, vecs = np.linalg.eigh(cov)
    plane_n = vecs[:, :, 0]  # smallest eigenvalue: the local plane's normal
    denom = np.einsum("ij,ij->i", plane_n, normals)
    ok = np.abs(denom) >= min_cos
    t = np.einsum("ij,ij->i", plane_n, centre - points) / np.where(ok, denom, 1.0)
    hit = points + t[:, None] * normals
    spread = dist.max(axis=1)
    ok &= (np.abs(t) <= bound) & (np.linalg.norm(hit - centre, axis=1) <= spread)
    return np.where(ok, t, 0.0), ok


def smooth_displacement(displacement, valid, faces, passes: int = 1):
    """Reduce the scan's noise in a displacement field: ``passes`` rounds of averaging over the mesh.

    Each round replaces every valid displacement by the mean of itself and the
    mean of its valid one-ring neighbours (a Laplacian step of 1/2). Vertices
    without a hit stay zero and flagged; they do not contribute.

    Parameters
    ----------
    displacement : (V,) float array
    valid : (V,) bool array
    faces : (F, 3) int array of the render mesh
    passes : int

    Returns
    -------
    (V,) float64 array
    """
    import scipy.sparse as sp

    from usdface.geometry.topology import edges

    d = np.asarray(displacement, dtype=np.float64).copy()
    if passes <= 0:
        return d
    n = len(d)
    e, _ = edges(faces)
    adj = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
    w = adj.tocsr() @ sp.diags(valid.astype(np.float64))  # only valid neighbours count
    count = np.asarray(w.sum(axis=1)).ravel()
    use = valid & (count > 0)
    for _ in range(passes):
        mean = (w @ d) / np.maximum(count, 1.0)
        d = np.where(use, 0.5 * d + 0.5 * mean, d)
    return d
