"""Displacement: the fitted surface moved along its limit normals onto the scan (Lee, Moreton & Hoppe 2000).

For every vertex of the render mesh (the fitted control mesh subdivided to
the chosen level, at its limit positions), the line through the vertex along
its limit normal is intersected with the scan's triangulation in both
directions. A hit counts only when it lies on the same side of the same sheet
of surface: the scan triangle, oriented to the outside (by the scan's view
directions or normals), must face the way the surface normal does
(``n_scan · n >= min_cos``). Rays that first meet another sheet (the other
lip, the inside of the mouth, the eyeball behind a lid) go on past it; the
nearest consistent hit within ``bound``, on either side, is the displacement.

Vertices without a consistent hit (scan holes, the mouth slit) are filled
from their surroundings by a screened harmonic fill
(:func:`fill_displacement`), and the lips are tied across the mouth only in
the displacement field (:func:`lip_seam_pairs`): the mesh keeps the mouth as
a boundary, as in the paper, so it can open when animated.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from usdface.geometry.query import MeshIndex, face_normals


def _scan_face_sides(scan_points, scan_faces, scan_directions):
    """Unit normals (M, 3) of the scan's triangles turned to the outside.

    With ``scan_directions`` (one outward vector per scan point) each triangle
    takes the side its corners' directions point to; without them the
    triangles' winding is trusted (counter-clockwise = outward).
    """
    n = face_normals(scan_points, scan_faces)
    if scan_directions is None:
        return n
    dirs = np.asarray(scan_directions, np.float64)[scan_faces].sum(axis=1)
    side = np.where(np.einsum("ij,ij->i", n, dirs) < 0, -1.0, 1.0)
    return n * side[:, None]


def _nearest_consistent_hit(caster, tri_n, points, directions, normals, bound, min_cos, rounds):
    """Distance (V,) along ``directions`` to the first scan hit whose outward normal agrees with ``normals``.

    A ray whose hit disagrees is cast again from just past it, at most
    ``rounds`` times in all; ``inf`` where no consistent hit lies within ``bound``.
    """
    n_rays = len(points)
    t_best = np.full(n_rays, np.inf)
    travelled = np.zeros(n_rays)
    active = np.arange(n_rays)
    step = 1e-3 * max(float(bound), 1.0)  # how far past a rejected hit the next ray starts
    for _ in range(int(rounds)):
        if not len(active):
            break
        origin = points[active] + travelled[active, None] * directions[active]
        t, face, _ = caster.intersect(origin, directions[active], bound - travelled[active])
        hit = np.isfinite(t)
        agree = np.zeros(len(active), bool)
        agree[hit] = np.einsum("ij,ij->i", tri_n[face[hit]], normals[active[hit]]) >= min_cos
        done = active[agree]
        t_best[done] = travelled[done] + t[agree]
        again = hit & ~agree
        travelled[active[again]] += t[again] + step
        active = active[again]
        active = active[travelled[active] < bound]
    return t_best


def scalar_displacement(points, normals, scan_points, scan_faces=None, bound=4.0, min_cos=0.3, neighbours=8, *,
                        scan_directions=None, rounds=4, index=None):
    """Signed distances along the normals from the surface to the scan.

    Parameters
    ----------
    points : (V, 3) float array
        Limit positions of the render mesh vertices.
    normals : (V, 3) float array
        Unit limit normals (pointing out of the head).
    scan_points : (N, 3) float array
    scan_faces : (M, 3) int array, optional
        The scan's triangulation. Without it (a point cloud) the line is
        intersected with the plane fitted to the ``neighbours`` nearest scan
        points, accepted when the intersection lies among them.
    bound : float
        Largest accepted |displacement| (scan units).
    min_cos : float
        A hit counts when the scan's outward normal there and the surface
        normal make a cosine of at least ``min_cos`` (a hit on a sheet facing
        elsewhere, such as the other lip or the inside of the mouth, does not).
    scan_directions : (N, 3) float array, optional
        Per scan point, a vector on the outer side of the scan: the direction
        towards the scanner, or an outward normal. It decides which side of
        each scan triangle is outside; without it the triangles' winding does.
    rounds : int
        Rays cast per direction: a ray that meets a disagreeing sheet goes on
        past it up to ``rounds - 1`` times.
    index : optional
        A search structure already built over the scan's triangles, with an
        ``intersect(origins, directions, max_distance)`` method
        (:class:`usdface.geometry.query.MeshIndex`, :class:`~usdface.geometry.query.RayCaster`);
        without it one is built here.

    Returns
    -------
    displacement : (V,) float64 array (0 where there is no consistent hit)
    valid : (V,) bool array
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if scan_faces is not None and len(scan_faces):
        scan_points = np.asarray(scan_points, np.float64)
        scan_faces = np.asarray(scan_faces, np.int64)
        caster = index if index is not None else MeshIndex(scan_points, scan_faces)
        tri_n = _scan_face_sides(scan_points, scan_faces, scan_directions)
        t_out = _nearest_consistent_hit(caster, tri_n, points, normals, normals, bound, min_cos, rounds)
        t_in = _nearest_consistent_hit(caster, tri_n, points, -normals, normals, bound, min_cos, rounds)
        d = np.where(t_out <= t_in, t_out, -t_in)  # the nearest side
        valid = np.isfinite(d)
        return np.where(valid, d, 0.0), valid
    return _point_cloud_displacement(points, normals, np.asarray(scan_points, np.float64), bound, min_cos,
                                     neighbours, scan_directions)


def _point_cloud_displacement(points, normals, scan_points, bound, min_cos, k, scan_directions=None):
    from scipy.spatial import cKDTree

    tree = cKDTree(scan_points)
    dist, idx = tree.query(points, k=k)
    nb = scan_points[idx]  # (V, k, 3)
    centre = nb.mean(axis=1)
    cov = np.einsum("vki,vkj->vij", nb - centre[:, None], nb - centre[:, None]) / k
    _, vecs = np.linalg.eigh(cov)
    plane_n = vecs[:, :, 0]  # smallest eigenvalue: the local plane's normal
    denom = np.einsum("ij,ij->i", plane_n, normals)
    if scan_directions is None:
        ok = np.abs(denom) >= min_cos
    else:  # the plane's outside is where its points' directions point: it must face the way the surface does
        outside = np.einsum("ij,ij->i", plane_n, np.asarray(scan_directions, np.float64)[idx].sum(axis=1))
        ok = np.where(outside < 0, -denom, denom) >= min_cos
    t = np.einsum("ij,ij->i", plane_n, centre - points) / np.where(ok, denom, 1.0)
    hit = points + t[:, None] * normals
    spread = dist.max(axis=1)
    ok &= (np.abs(t) <= bound) & (np.linalg.norm(hit - centre, axis=1) <= spread)
    return np.where(ok, t, 0.0), ok


def lip_seam_pairs(faces, lip_pairs, points):
    """Render-mesh vertex pairs facing each other across the mouth: each mouth-boundary vertex and its partner.

    The mouth is the boundary loop through the control mesh's lip pairs (the
    control vertices keep their indices in a refinement). Its two corners
    (the loop's control vertices in no lip pair) split it into the upper and
    the lower lip; every vertex of either lip is paired with the nearest
    vertex (by ``points``) of the other.

    Parameters
    ----------
    faces : (F, 3) int array of the render mesh
    lip_pairs : (L, 2) int array
        Control mesh ``(upper, lower)`` mouth-boundary pairs (:class:`~usdface.geometry.facemesh.FaceMesh`).
    points : (V, 3) float array
        Render mesh positions (the limit surface).

    Returns
    -------
    (P, 2) int64 array of ``(upper, lower)`` vertex pairs (empty without lip pairs)
    """
    from scipy.spatial import cKDTree

    lip_pairs = np.asarray(lip_pairs, np.int64).reshape(-1, 2)
    if not len(lip_pairs):
        return np.zeros((0, 2), np.int64)
    _, upper, lower = mouth_loop(faces, lip_pairs, len(points))
    if not len(upper) or not len(lower):
        return lip_pairs  # no two separate lips: keep the control pairs only
    points = np.asarray(points, np.float64)
    _, down = cKDTree(points[lower]).query(points[upper])
    _, up = cKDTree(points[upper]).query(points[lower])
    pairs = np.concatenate([np.stack([upper, lower[down]], 1), np.stack([upper[up], lower], 1)])
    return np.unique(pairs, axis=0)


def mouth_loop(faces, lip_pairs, n_vertices):
    """The mouth's boundary vertices of a render mesh, and which of them belong to the upper and the lower lip.

    Returns
    -------
    mouth : (M,) int64 array, every vertex of the boundary loop through ``lip_pairs[0]`` (corners included)
    upper, lower : int64 arrays, the loop's vertices on either side of its two corners (the loop's control
        vertices that are in no lip pair); both empty when the loop does not split in two
    """
    from scipy.sparse.csgraph import connected_components

    from usdface.geometry.topology import build_topology

    topo = build_topology(faces, n_vertices, check_fans=False)
    rim = topo.edges[topo.boundary]
    _, loop_id = connected_components(_graph(rim, n_vertices), directed=False)
    edges_ = rim[loop_id[rim[:, 0]] == loop_id[lip_pairs[0, 0]]]
    mouth = np.unique(edges_)
    n_control = int(lip_pairs.max()) + 1  # control vertices come first in a refinement
    corners = np.setdiff1d(mouth[mouth < n_control], lip_pairs.ravel())
    lips = edges_[~np.isin(edges_, corners).any(axis=1)]
    _, lip_id = connected_components(_graph(lips, n_vertices), directed=False)
    inner = np.setdiff1d(mouth, corners)
    if len(corners) < 2 or lip_id[lip_pairs[0, 0]] == lip_id[lip_pairs[0, 1]]:
        return mouth, np.zeros(0, np.int64), np.zeros(0, np.int64)
    return mouth, inner[lip_id[inner] == lip_id[lip_pairs[0, 0]]], inner[lip_id[inner] == lip_id[lip_pairs[0, 1]]]


def _graph(pairs, n, weights=None):
    """Symmetric (n, n) adjacency of vertex ``pairs`` (weights default 1)."""
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    w = np.ones(len(pairs)) if weights is None else np.asarray(weights, np.float64)
    return sp.coo_matrix((np.r_[w, w], (np.r_[pairs[:, 0], pairs[:, 1]], np.r_[pairs[:, 1], pairs[:, 0]])),
                         shape=(n, n)).tocsr()


def cotangent_weights(points, faces):
    """Edge weights of the cotangent Laplacian: ``w_ij = (cot a_ij + cot b_ij) / 2`` and vertex areas.

    Returns
    -------
    weights : (V, V) scipy.sparse.csr_matrix, symmetric (one cotangent for a boundary edge)
    area : (V,) float64 array, a third of the area of the faces around each vertex (the lumped mass)
    """
    p = np.asarray(points, np.float64)
    f = np.asarray(faces, np.int64)
    n = len(p)
    rows, cols, vals = [], [], []
    double_area = np.linalg.norm(np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]), axis=1)
    for k in range(3):  # the corner k faces the edge (k + 1, k + 2)
        i, j, o = f[:, (k + 1) % 3], f[:, (k + 2) % 3], f[:, k]
        u, v = p[i] - p[o], p[j] - p[o]
        cot = np.einsum("ij,ij->i", u, v) / np.maximum(double_area, 1e-300)
        rows += [i, j]
        cols += [j, i]
        vals += [0.5 * cot, 0.5 * cot]
    weights = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                            shape=(n, n)).tocsr()
    area = np.bincount(f.ravel(), np.repeat(double_area / 6.0, 3), minlength=n)
    return weights, area


def fill_displacement(displacement, valid, points, faces, seam_pairs=None, decay_mm: float | None = 25.0):
    """Displacement across the vertices without a scan hit, filled smoothly from the valid ones around them.

    The missing values ``x`` minimise the membrane energy of the field on the
    surface plus a screening term, with the valid values held fixed
    (Dirichlet conditions)::

        sum_ij w_ij (x_i - x_j)^2 + sum_i A_i x_i^2 / decay_mm^2,

    i.e. they solve ``(L + M / decay_mm^2) x = 0`` on the unknowns, with
    ``L`` the cotangent Laplacian (``w_ij`` from :func:`cotangent_weights`,
    plus weight 1/2 on each ``seam_pairs`` link) and ``M`` the lumped areas.
    Without screening (``decay_mm=None``) this is the harmonic fill: across a
    hole it reproduces any field linear on a planar mesh exactly and never
    leaves the range of the values around the hole. The screening lets the
    fill fall to zero (no detail) over about ``decay_mm`` from the nearest
    data, so that regions the scan never saw keep the fitted smooth surface
    rather than the value at a far edge; across a hole a few millimetres wide
    it changes the harmonic fill by a few per cent. Unknowns connected to no
    valid vertex are zero.

    Parameters
    ----------
    displacement : (V,) float array
    valid : (V,) bool array
    points : (V, 3) float array of the render mesh (limit positions)
    faces : (F, 3) int array
    seam_pairs : (P, 2) int array, optional
        Vertex links that are not mesh edges (:func:`lip_seam_pairs`): the field is continuous across them.
    decay_mm : float or None

    Returns
    -------
    (V,) float64 array: ``displacement`` where valid, the fill elsewhere
    """
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import spsolve

    d = np.where(valid, np.asarray(displacement, np.float64), 0.0)
    valid = np.asarray(valid, bool)
    unknown = np.flatnonzero(~valid)
    if not len(unknown) or not valid.any():
        return d
    n = len(d)
    w, area = cotangent_weights(points, faces)
    if seam_pairs is not None and len(seam_pairs):
        w = w + _graph(seam_pairs, n, np.full(len(seam_pairs), 0.5))
    # Unknown regions that touch no valid vertex have no data to fill from.
    sub = (w[unknown][:, unknown] != 0).astype(np.float64)
    _, comp = connected_components(sub, directed=False)
    touches = np.asarray((w[unknown][:, np.flatnonzero(valid)] != 0).sum(axis=1)).ravel() > 0
    fed = np.zeros(comp.max() + 1, bool)
    fed[comp[touches]] = True
    unknown = unknown[fed[comp]]
    if not len(unknown):
        return d
    known = np.flatnonzero(valid)
    lap = sp.diags(np.asarray(w.sum(axis=1)).ravel()) - w
    system = lap[unknown][:, unknown]
    if decay_mm is not None:
        system = system + sp.diags(area[unknown] / float(decay_mm) ** 2)
    rhs = -(lap[unknown][:, known] @ d[known])
    d[unknown] = spsolve(system.tocsc(), rhs)
    return d


def smooth_displacement(displacement, valid, faces, passes: int = 1, *, points=None, lip_pairs=None,
                        fill: bool = True, decay_mm: float | None = 25.0, seam_mm: float = 3.0,
                        spike_mm: float | None = 0.75):
    """Reduce the scan's noise in a displacement field, fill the holes, make the lips meet.

    First, hits that stand out of their valid neighbours' mean by more than
    ``spike_mm`` (a ray that slipped into a fold, e.g. at the mouth corners
    or a lid) are dropped, twice, and filled like holes. Each of ``passes``
    rounds then replaces every valid displacement by the mean of
    itself and the mean of its valid neighbours (a Laplacian step of 1/2);
    neighbours are the one-ring plus, with ``lip_pairs``, the vertex facing it
    across the mouth (:func:`lip_seam_pairs`). Then, with ``points`` and
    ``fill``, the vertices without a hit are filled from their surroundings
    (:func:`fill_displacement`); without ``points`` they stay zero.

    The lips: the fit ties each lip pair to one point, but the two lips'
    normals there differ (one faces down, the other up), so the displaced lips
    meet only where the displacement is zero. With ``lip_pairs`` and
    ``points`` the displacement is therefore faded to zero at the seam,
    ``d * s(r / seam_mm)`` with ``r`` the distance to the nearest seam vertex
    and ``s(x) = 3x^2 - 2x^3`` (C1, no step); the mouth stays a boundary of
    the mesh.

    Parameters
    ----------
    displacement : (V,) float array
    valid : (V,) bool array
    faces : (F, 3) int array of the render mesh
    passes : int
    points : (V, 3) float array, optional
        Render mesh limit positions (needed for the lip seam and the fill).
    lip_pairs : (L, 2) int array, optional
        The control mesh's ``(upper, lower)`` lip pairs.
    fill : bool
    decay_mm : float or None
        Screening length of the fill (see :func:`fill_displacement`).
    seam_mm : float
        Width of the fade to zero along the lip seam (0: no fade).
    spike_mm : float or None
        Largest accepted difference from the neighbours' mean (None: keep every hit).

    Returns
    -------
    (V,) float64 array
    """
    from usdface.geometry.topology import edges

    d = np.where(valid, np.asarray(displacement, dtype=np.float64), 0.0)
    n = len(d)
    e, _ = edges(faces)
    seam = None
    if lip_pairs is not None and len(lip_pairs):
        seam = lip_pairs if points is None else lip_seam_pairs(faces, lip_pairs, points)
        e = np.concatenate([e, seam])
    adj = _graph(e, n)
    valid = np.asarray(valid, bool).copy()
    for _ in range(2 if spike_mm is not None else 0):
        w = adj @ sp.diags(valid.astype(np.float64))
        count = np.asarray(w.sum(axis=1)).ravel()
        spike = valid & (count > 0) & (np.abs(d - (w @ d) / np.maximum(count, 1.0)) > spike_mm)
        valid &= ~spike
        d[spike] = 0.0
    w = adj @ sp.diags(valid.astype(np.float64))  # only valid neighbours count
    count = np.asarray(w.sum(axis=1)).ravel()
    use = valid & (count > 0)
    for _ in range(max(int(passes), 0)):
        mean = (w @ d) / np.maximum(count, 1.0)
        d = np.where(use, 0.5 * d + 0.5 * mean, d)
    if fill and points is not None:
        d = fill_displacement(d, valid, points, faces, seam, decay_mm)
    if seam is not None and points is not None and seam_mm > 0:
        from scipy.spatial import cKDTree

        points = np.asarray(points, np.float64)
        mouth = mouth_loop(faces, np.asarray(lip_pairs, np.int64).reshape(-1, 2), n)[0]
        r, _ = cKDTree(points[mouth]).query(points, distance_upper_bound=seam_mm)
        x = np.clip(r / seam_mm, 0.0, 1.0)  # inf (beyond seam_mm) clips to 1
        d = d * (3 * x ** 2 - 2 * x ** 3)
    return d


def displace_surface(points, normals, faces, scan_points, scan_faces=None, *, bound=4.0, smooth=1,
                     lip_pairs=None, scan_directions=None, index=None):
    """The fit stage's displacement step: a render mesh moved along its normals onto the scan.

    :func:`scalar_displacement` (consistent hits within ``bound``), then :func:`smooth_displacement`
    (spikes dropped, ``smooth`` averaging passes, holes filled, the lips faded to meet).

    Parameters
    ----------
    points, normals : (V, 3) float arrays, the render mesh's positions and unit normals
    faces : (F, 3) int array; scan_points : (N, 3); scan_faces : (M, 3) or None (a point cloud)
    lip_pairs : (L, 2) int array of control-mesh lip pairs, or None
    index : a search structure over the scan's triangles shared with other queries (see :func:`scalar_displacement`)

    Returns
    -------
    displaced : (V, 3) float64, displacement : (V,) float64, valid : (V,) bool (a consistent hit)
    """
    disp, valid = scalar_displacement(points, normals, scan_points, scan_faces, bound=bound,
                                      scan_directions=scan_directions, index=index)
    disp = smooth_displacement(disp, valid, faces, smooth, points=points, lip_pairs=lip_pairs)
    return np.asarray(points, np.float64) + disp[:, None] * normals, disp, valid
