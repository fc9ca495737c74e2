"""Marker-driven skin deformation (Marschner et al. 2000, section 4.1): raised-cosine control points.

Every sample point ``p_j`` (a marker projected onto the rest face) carries a control point whose
displacement ``q_j`` moves the skin vertex ``w_i`` by

    d_i = sum_j (alpha_ij / beta_i) q_j,        alpha_ij = h(|w_i - p_j| / r),
    h(x) = 1/2 + 1/2 cos(pi x)  for x < 1,  0 otherwise,

    beta_i = sum_k alpha_ik  where vertex i has several controls,  1 where it has one,

so overlapping controls blend to a partition of unity while a lone control fades to zero at its radius
``r``. The exceptions: a control above the mouth never moves a vertex below it (and vice versa), likewise
for each eye's upper and lower lid (:func:`side_tags`), and the eyes stage's taper map scales each row
(0 at the lid margins).

The markers measure the *surface*, not the controls: the same weights evaluated at the sample points give
``p = A q`` with ``A_kj = alpha_kj / beta_k`` (:func:`sample_matrix`), so the controls are
``q = A^-1 p``. ``A`` may be badly conditioned (close samples), so ``A^-1`` is formed through the SVD
``A = U S V^T`` as ``V diag(min(1/s, M)) U^T``: the singular values of the inverse are clamped at ``M``
(1.5 in the paper; ``M = inf`` is the plain inverse, reproducing the samples exactly).

:class:`Deformer` evaluates ``D_t = W A^-1 P_t`` for many frames at once: ``Q = A^-1 [P_1 .. P_F]``
(S x 3F, dense, small), then one sparse-times-dense product ``W Q`` over the chunk, written straight into
the (F, V, 3) layout and split by rows over the cores (a numba kernel when numba is installed, else
scipy's CSR product).
"""

from __future__ import annotations

from collections import OrderedDict
import os

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

#: Region codes of :func:`side_tags`: a sample with code ``s != 0`` never moves a vertex with code ``-s``.
MOUTH, EYE_R, EYE_L = 1, 2, 3


def smoothstep(t):
    """The C1 ramp 3 t^2 - 2 t^3 of ``t`` clipped to [0, 1], elementwise (the taper's widening, the lids' opening
    weights and the lips' contact fall-off)."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def raised_cosine(x):
    """h(x) = 1/2 + 1/2 cos(pi x) for x < 1, else 0 (x >= 0 a distance over the radius); same shape as x."""
    x = np.asarray(x)
    return np.where(x < 1.0, 0.5 + 0.5 * np.cos(np.pi * np.minimum(x, 1.0)), 0.0).astype(
        np.result_type(x.dtype, np.float32))


def _alpha(points, samples, radius, point_side, sample_side):
    """alpha_ij = h(|w_i - p_j| / r) as COO (rows, cols, values float64) with the side rule applied."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    samples = np.asarray(samples, np.float64).reshape(-1, 3)
    dist = cKDTree(points).sparse_distance_matrix(cKDTree(samples), float(radius), output_type="coo_matrix")
    rows, cols, d = dist.row, dist.col, dist.data
    # sparse_distance_matrix drops exact zeros (a sample on a vertex): add those pairs back
    hit = cKDTree(points).query_ball_point(samples, 1e-12)
    extra = [(i, j) for j, ii in enumerate(hit) for i in ii]  # a loop over samples, not points
    if extra:
        er, ec = np.array(extra, np.int64).T
        rows, cols, d = np.r_[rows, er], np.r_[cols, ec], np.r_[d, np.zeros(len(er))]
        key = np.unique(rows * len(samples) + cols, return_index=True)[1]
        rows, cols, d = rows[key], cols[key], d[key]
    a = raised_cosine(d / radius).astype(np.float64)
    if point_side is not None and sample_side is not None:
        point_side, point_strength = _codes(point_side)
        sample_side, sample_strength = _codes(sample_side)
        vs = np.asarray(point_side, np.int64)[rows]
        ss = np.asarray(sample_side, np.int64)[cols]
        opposite = (ss != 0) & (vs == -ss)
        if point_strength is None or sample_strength is None:
            a = np.where(opposite, 0.0, a)
        else:
            # alpha_ij (1 - t_i t_j): the paper's exclusion where both are well inside a tagged region
            # (t = 1), fading out towards the region's edges, so no tear opens where the rule stops
            a = np.where(opposite, a * (1.0 - point_strength[rows] * sample_strength[cols]), a)
    keep = a > 0
    return rows[keep], cols[keep], a[keep]


def _codes(side):
    """(codes, strengths or None) from a :func:`side_tags` result: codes alone, or a (codes, strengths) pair."""
    if isinstance(side, tuple):
        return np.asarray(side[0]), np.asarray(side[1], np.float64)
    return side, None


def control_weights(points, samples, radius, vertex_side=None, sample_side=None, taper=None, continuous=False):
    """The deformation weights W_ij = taper_i alpha_ij / beta_i of every vertex for every control.

    Parameters
    ----------
    points : (V, 3) rest vertices w_i, mm
    samples : (S, 3) sample points p_j on the rest surface, mm
    radius : float, r (mm), the controls' support
    vertex_side, sample_side : (V,), (S,) int8 region codes of :func:`side_tags` (or None: no exceptions);
        alpha_ij = 0 where sample_side_j = s != 0 and vertex_side_i = -s. Either may be a pair
        (codes, strengths) (``side_tags(..., strength=True)``): then alpha_ij is scaled by
        1 - t_i t_j instead, the exclusion fading out at the tagged regions' edges.
    taper : (V,) float or None, scales each row (the eyes stage's taper: 0 at the lid margins)
    continuous : bool
        beta_i = max(1, sum_k alpha_ik) instead of the paper's rule (the sum where a vertex has several
        controls, else 1). The paper's rule jumps where a second control's support begins on a vertex a
        first one reaches weakly (from alpha_1 to alpha_1 / (alpha_1 + alpha_2) ~ 1): on a sparse set those
        fringes are wide and the jump tears the surface. The max is continuous, equals the paper's rule
        wherever the alphas sum to at least 1, and leaves the sample matrix unchanged (alpha_kk = 1).

    Returns
    -------
    scipy.sparse.csr_matrix (V, S) float32 with sorted indices; rows with no control are empty.
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    samples = np.asarray(samples, np.float64).reshape(-1, 3)
    rows, cols, a = _alpha(points, samples, radius, vertex_side, sample_side)
    count = np.bincount(rows, minlength=len(points))
    total = np.bincount(rows, weights=a, minlength=len(points))
    beta = np.maximum(total, 1.0) if continuous else np.where(count > 1, total, 1.0)
    val = a / beta[rows]
    if taper is not None:
        val = val * np.asarray(taper, np.float64)[rows]
    W = sp.csr_matrix((val.astype(np.float32), (rows, cols)), shape=(len(points), len(samples)))
    W.eliminate_zeros()
    W.sort_indices()
    return W


def coverage(points, samples, radius, vertex_side=None, sample_side=None):
    """c_i = min(1, sum_j alpha_ij) (V,): how fully the controls reach each vertex (1: the weights are a
    partition of unity there, 0: no control reaches it); the alphas of :func:`control_weights`."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    rows, _, a = _alpha(points, samples, radius, vertex_side, sample_side)
    return np.minimum(np.bincount(rows, weights=a, minlength=len(points)), 1.0)


def mesh_laplacian(points, faces):
    """The cotangent Laplacian (V, V) csr of the mesh's intrinsic Delaunay triangulation (libigl), its few
    negative off-diagonal weights (non-manifold edges, the orbits' slivers) set to 0 and the diagonal made
    again: an M-matrix, so a harmonic function's value at a vertex is a convex combination of its
    neighbours' (the maximum principle: an extension never overshoots the weights it extends)."""
    import igl

    P = np.asarray(points, np.float64)
    T = np.asarray(faces, np.int64).reshape(-1, 3)
    # a triangle with a repeated corner or no area has no cotangents (NaN weights): it joins nothing
    area = np.linalg.norm(np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]]), axis=1)
    T = T[(T[:, 0] != T[:, 1]) & (T[:, 1] != T[:, 2]) & (T[:, 0] != T[:, 2]) & (area > 1e-12)]
    L = sp.csr_matrix((len(P), len(P)))
    if len(T):
        L_t = sp.coo_matrix(igl.intrinsic_delaunay_cotmatrix(P, T)[0])
        keep = np.isfinite(L_t.data)
        # libigl sizes L by the largest index a triangle uses: vertices past it (unused) get no row
        L = sp.csr_matrix((L_t.data[keep], (L_t.row[keep], L_t.col[keep])), shape=(len(P), len(P)))
    off = (L - sp.diags(L.diagonal())).tocsr()
    off.data = np.maximum(off.data, 0.0)
    off.eliminate_zeros()
    off = off.maximum(off.T)
    return (off - sp.diags(np.asarray(off.sum(axis=1)).ravel())).tocsr()


def extend_weights(W, cover, points, faces, samples, reach, laplacian=None):
    """The weights W (V, S) extended to the vertices the controls do not fully reach (issue 23):

        W'_i = W_i + (1 - c_i) H_i,

    ``cover`` c (V,) from :func:`coverage`, and H (V, S) the harmonic extension over the mesh (the cotangent
    Laplacian of :func:`mesh_laplacian`, L H = 0 on the free vertices) of the weights of the fully reached
    vertices (c_i = 1, H_i = W_i: rows summing to 1), fading to 0 (the rigid head motion: no displacement in
    the face's frame) at the vertices farther than ``reach`` mm from every sample point. So a vertex beyond
    every marker's reach (the chin's underside, the jaw line, the mask's outline) follows its neighbourhood
    smoothly instead of standing still under a moving chin; where the controls reach fully W' = W, the
    paper's weights. H is a convex combination of the rows it extends (the maximum principle), W' stays
    linear in the controls (one fixed matrix) and sums to at most 1 per row.

    ``W`` the untapered weights of :func:`control_weights` (``continuous=True``: a partial row is the raw
    alphas, so that W_i + (1 - c_i) H_i is continuous where c reaches 1); ``points`` (V, 3), ``faces`` (T, 3),
    ``samples`` (S, 3); ``reach`` in mm (``inf``: no fade, every vertex of a connected mesh follows).
    Returns csr (V, S) float32 with sorted indices.
    """
    from scipy.sparse.linalg import splu

    W = sp.csr_matrix(W, dtype=np.float64)
    cover = np.asarray(cover, np.float64)
    full = cover >= 1.0 - 1e-9
    # a fully reached vertex keeps its row even past the reach (a reach shorter than the radius)
    far = (cKDTree(np.asarray(samples, np.float64)).query(np.asarray(points, np.float64))[0] > reach) & ~full
    known = full | far
    free = np.flatnonzero(~known)
    if not len(free):
        return W.astype(np.float32)
    L = mesh_laplacian(points, faces) if laplacian is None else laplacian
    fixed = np.flatnonzero(known)
    Hk = W[fixed].multiply((~far[fixed])[:, None]).tocsr()  # the far vertices are held at 0
    L_free = L[free]
    L_ff, L_fk = L_free[:, free].tocsc(), L_free[:, fixed]
    rhs = -(L_fk @ Hk).toarray()
    # a free region cut off from every fixed vertex (an island of the mesh) has a singular block: pin it at 0
    from scipy.sparse.csgraph import connected_components

    touches = np.asarray(abs(L_fk).sum(axis=1)).ravel() > 0
    n, label = connected_components(L_ff, directed=False)
    touched = np.zeros(n, bool)
    touched[label[touches]] = True
    pinned = ~touched[label]
    if pinned.any():
        L_ff = (L_ff - sp.diags(pinned.astype(np.float64))).tocsc()  # L is negative semi-definite
        rhs[pinned] = 0.0
    H_free = splu(L_ff).solve(rhs)  # (F, S)
    H_free[np.abs(H_free) < 1e-6] = 0.0
    extra = sp.csr_matrix((1.0 - cover[free])[:, None] * H_free)
    E = sp.csr_matrix((extra.data, extra.indices, extra.indptr), shape=(len(free), W.shape[1]))
    P = sp.csr_matrix((np.ones(len(free)), (free, np.arange(len(free)))), shape=(W.shape[0], len(free)))
    out = (W + P @ E).astype(np.float32).tocsr()
    out.eliminate_zeros()
    out.sort_indices()
    return out


def widen_taper(taper, points, faces, width: float):
    """The taper (V,) held at 0 on the lid margins (the vertices where the eyes stage's ``taper`` is 0) and
    rising as a smoothstep of the edge-path distance d from them to 1 at ``width`` mm:
    min(taper, smoothstep(d / width)).

    The eyes stage's taper rises to 1 within 3-6 mm of the margins (its orbit band): a cheek raise or a
    brow lowering of 6-10 mm moving the skin towards a margin held still over that band folds it (measured
    on the hard take, benchmarks/motion_real.py: 1,571 flipped orbit triangles in one frame). Over a band
    wider than the motion the same hold compresses the skin without a fold, and the skin near the eyes
    follows the markers less, which the truth agrees with (the error fell too: RESULTS.md)."""
    from scipy.sparse.csgraph import dijkstra

    taper = np.asarray(taper, np.float64)
    margin = np.flatnonzero(taper <= 0.0)
    if not width or not len(margin):
        return taper
    d = dijkstra(edge_graph(np.asarray(points, np.float64), faces), indices=margin, min_only=True,
                 limit=float(width))
    return np.minimum(taper, smoothstep(np.where(np.isfinite(d), d, width) / width))


def rig_weights(points, faces, samples, radius, vertex_side, sample_side, taper, reach: float = 0.0):
    """The skin's weights W (V, S) csr float32: the paper's (:func:`control_weights`, ``reach`` 0) or,
    with ``reach`` > 0 mm, the continuous weights extended beyond the controls' reach
    (:func:`extend_weights`), the taper applied last (it scales the extended rows too)."""
    if not reach:
        return control_weights(points, samples, radius, vertex_side, sample_side, taper)
    W = control_weights(points, samples, radius, vertex_side, sample_side, None, continuous=True)
    W = extend_weights(W, coverage(points, samples, radius, vertex_side, sample_side), points, faces, samples,
                       reach)
    if taper is not None:
        W = (sp.diags(np.asarray(taper, np.float64)) @ W.astype(np.float64)).tocsr()
    W = W.astype(np.float32)
    W.eliminate_zeros()
    W.sort_indices()
    return W


def sample_matrix(samples, radius, sample_side=None):
    """A (S, S) float64: the weights of :func:`control_weights` evaluated at the sample points, p = A q
    (A_kj = alpha_kj / beta_k; the diagonal's alpha_kk = 1). No taper: the markers sit off the lid margins."""
    W = control_weights(samples, samples, radius, sample_side, sample_side, None)
    return W.astype(np.float64).toarray()


def clamped_inverse(A, M=1.5):
    """A^-1 (S, S) float64 through the SVD A = U diag(s) V^T: V diag(min(1/s, M)) U^T.

    The singular values of the result are min(1/s_k, M) <= M; M = inf gives the exact inverse (a zero
    singular value of A maps to 0, the pseudo-inverse)."""
    A = np.asarray(A, np.float64)
    U, s, Vt = np.linalg.svd(A)
    with np.errstate(divide="ignore"):
        inv = np.where(s > s.max(initial=0.0) * 1e-13, 1.0 / s, 0.0)
    inv = np.minimum(inv, M)
    return (Vt.T * inv) @ U.T


def curve_side(points, left, right, line, up, reach, lateral, mask=False, tau=0.0):
    """+1 / -1 / 0: above / below a curve through ``line`` (K, 3) (sorted along right -> left, extended
    flat beyond its ends) by more than ``tau`` mm, for points within ``reach`` (x the half-width) of the
    curve's middle and within ``lateral`` x the half-width of its middle along the right -> left axis; 0
    elsewhere (``mask``: that region as a bool array)."""
    x_axis = left - right
    half = 0.5 * np.linalg.norm(x_axis)
    x_axis = x_axis / (2 * half)
    y_axis = up - np.dot(up, x_axis) * x_axis
    y_axis /= np.linalg.norm(y_axis)
    mid = 0.5 * (left + right)
    lx, ly = (line - mid) @ x_axis, (line - mid) @ y_axis
    order = np.argsort(lx)
    rel = points - mid
    x, y = rel @ x_axis, rel @ y_axis
    y_line = np.interp(x, lx[order], ly[order])
    near = (np.abs(x) <= lateral * half) & (np.linalg.norm(rel, axis=1) <= reach * half)
    if mask:
        return near
    return np.where(near & (np.abs(y - y_line) > tau), np.sign(y - y_line), 0).astype(np.int8)


def _geodesic_side(graph, above, below, tau, limit, diff=False):
    """+1 / -1 / 0 per vertex: the sign of d(below) - d(above), the geodesic (edge-path) distances to the
    two seed sets, where it exceeds ``tau`` mm; 0 where neither is within ``limit`` mm (``diff``: also the
    difference itself)."""
    from scipy.sparse.csgraph import dijkstra

    da = dijkstra(graph, indices=np.asarray(above), min_only=True, limit=limit)
    db = dijkstra(graph, indices=np.asarray(below), min_only=True, limit=limit)
    da, db = np.where(np.isfinite(da), da, limit), np.where(np.isfinite(db), db, limit)
    d = db - da
    side = np.where(np.abs(d) > tau, np.sign(d), 0).astype(np.int8)
    return (side, d) if diff else side


def edge_graph(points, faces):
    """The mesh's edges as a symmetric csr (V, V) of edge lengths (mm); faces (T, 3)."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    e = np.r_[faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]
    length = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
    g = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(len(points),) * 2).tocsr()
    return g.maximum(g.T).tocsr()


def _fall(v, inner, outer):
    """1 for v <= inner, 0 for v >= outer, a raised cosine between."""
    t = np.clip((np.asarray(v, np.float64) - inner) / max(outer - inner, 1e-9), 0.0, 1.0)
    return 0.5 + 0.5 * np.cos(np.pi * t)


def region_strength(points, left, right, up, reach, lateral, fade=0.3):
    """How deep (1) inside the region of :func:`curve_side` each point is, falling to 0 at its lateral and
    reach limits over the outer ``fade`` of each."""
    x_axis = left - right
    half = 0.5 * np.linalg.norm(x_axis)
    x_axis = x_axis / (2 * half)
    rel = points - 0.5 * (left + right)
    x = np.abs(rel @ x_axis)
    r = np.linalg.norm(rel, axis=1)
    return (_fall(x, (1 - fade) * lateral * half, lateral * half)
            * _fall(r, (1 - fade) * reach * half, reach * half))


def side_tags(points, features, lip_pairs, eyes=None, query=None, faces=None, up=(0.0, 1.0, 0.0),
              mouth_reach=2.0, eye_reach=1.8, lateral=1.1, tau=0.1, strength=False):
    """Region codes (V,) int8 of the mesh's vertices (or (Q,) of ``query`` points on the mesh, each taking
    its nearest vertex's code): +-MOUTH above / below the mouth, +-EYE_R, +-EYE_L above / below each eye's
    lid line, 0 neither.

    With ``faces`` (the robust rule): topological. The mouth opening (the lip pairs are distinct, often
    coincident, upper- and lower-lip vertices: a seam) separates the lips on the mesh, so a vertex is
    above the mouth when its geodesic (edge-path) distance to the upper lip's vertices is shorter than to
    the lower lip's by more than ``tau`` x the mouth's half-width, and below in the opposite case; the
    fronts meet only past the corners, where the difference is ~0: 'neither'. Likewise for each eye, the
    eye opening separating the palpebrale superius from the palpebrale inferius. Without ``faces``: the
    signed side along ``up`` of the lip line (lip pairs' midpoints, cheilia) or the line through the
    canthi, extended flat past the corners.
    Both rules apply only within ``mouth_reach`` (``eye_reach``) x the half-width of the mouth (eye, from
    the canthi) of its middle, and laterally within ``lateral`` x the half-width (the cheek past the
    corners is one surface: 'neither'). The eyes' codes win where regions meet; the lip pairs' own
    vertices are tagged +MOUTH (first, upper) and -MOUTH (second, lower).

    Parameters
    ----------
    points : (V, 3) mesh vertices, head frame mm (Y up)
    features : dict name -> vertex index (FaceMeshAPI: stomion, cheilion_l/r, endocanthion_l/r,
        exocanthion_l/r, palpebrale_superius/inferius_l/r)
    lip_pairs : (P, 2) vertex indices (upper lip, lower lip)
    eyes : unused placeholder for eye centres {"l"/"r": (3,)} (the canthi and palpebrale suffice)
    query : (Q, 3) or None: tag these points (e.g. the sample points) instead of the vertices
    faces : (T, 3) triangles or None
    strength : also return (V,) (or (Q,)) float strengths t in [0, 1]: 1 well inside a tagged region,
        falling smoothly to 0 at its lateral and reach limits and, with ``faces``, where the two geodesic
        fronts meet past the corners (over half the opening's half-width beyond ``tau``), so that
        :func:`control_weights` can fade the exclusion out instead of stopping it at a hard edge (a hard
        edge tears the surface there: the triangle flips measured in benchmarks/motion_eval.py)
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    up = np.asarray(up, np.float64)
    f = {k: points[v] for k, v in features.items()}
    pairs = np.asarray(lip_pairs, np.int64).reshape(-1, 2)
    graph = edge_graph(points, faces) if faces is not None else None
    tags = np.zeros(len(points), np.int8)
    depth = np.zeros(len(points))
    if "cheilion_l" in f and "cheilion_r" in f:
        left, right = f["cheilion_l"], f["cheilion_r"]
        half = 0.5 * np.linalg.norm(left - right)
        near = curve_side(points, left, right, np.array([left, right]), up, mouth_reach, lateral, mask=True)
        t = region_strength(points, left, right, up, mouth_reach, lateral)
        if graph is not None and len(pairs):
            side, diff = _geodesic_side(graph, pairs[:, 0], pairs[:, 1], max(1.5, tau * half),
                                        2 * mouth_reach * half, diff=True)
            t = t * (1.0 - _fall(np.abs(diff), max(1.5, tau * half), max(1.5, tau * half) + 0.5 * half))
        else:
            line = [left, right] + list(0.5 * (points[pairs[:, 0]] + points[pairs[:, 1]]))
            side = curve_side(points, left, right, np.array(line), up, mouth_reach, lateral)
        tags = (MOUTH * np.where(near, side, 0)).astype(np.int8)
        depth = np.where(tags != 0, t, 0.0)
        if len(pairs):
            tags[pairs[:, 0]] = MOUTH
            tags[pairs[:, 1]] = -MOUTH
            depth[pairs.ravel()] = np.maximum(depth[pairs.ravel()], t[pairs.ravel()])
    for code, s in ((EYE_R, "r"), (EYE_L, "l")):
        en, ex = f.get(f"endocanthion_{s}"), f.get(f"exocanthion_{s}")
        if en is None or ex is None:
            continue
        left, right = (en, ex) if en[0] > ex[0] else (ex, en)  # right -> left along the head's +X
        half = 0.5 * np.linalg.norm(left - right)
        near = curve_side(points, left, right, np.array([left, right]), up, eye_reach, lateral, mask=True)
        t = region_strength(points, left, right, up, eye_reach, lateral)
        sup, inf = features.get(f"palpebrale_superius_{s}"), features.get(f"palpebrale_inferius_{s}")
        if graph is not None and sup is not None and inf is not None:
            side, diff = _geodesic_side(graph, [sup], [inf], max(1.5, tau * half), 2 * eye_reach * half, diff=True)
            t = t * (1.0 - _fall(np.abs(diff), max(1.5, tau * half), max(1.5, tau * half) + 0.5 * half))
        else:
            side = curve_side(points, left, right, np.array([left, right]), up, eye_reach, lateral)
        eye = np.where(near, side, 0)
        tags = np.where(eye != 0, code * eye, tags).astype(np.int8)
        depth = np.where(eye != 0, t, depth)
    if query is None:
        return (tags, depth) if strength else tags
    _, nearest = cKDTree(points).query(np.asarray(query, np.float64).reshape(-1, 3))
    return (tags[nearest], depth[nearest]) if strength else tags[nearest]


# --- the multi-frame sparse product -------------------------------------------------------------------

_KERNEL = None


def _numba_kernel():
    """The parallel CSR x dense kernel (:mod:`usdface.motion._spmm`, compiled once per installation), or None
    without numba."""
    global _KERNEL
    if _KERNEL is None:
        try:
            from usdface.motion._spmm import spmm_fv3
        except ImportError:  # optional: scipy's product is the fallback
            _KERNEL = False
            return None
        _KERNEL = spmm_fv3
    return _KERNEL or None


class Deformer:
    """Vertex displacements D_t = W A^-1 P_t for many frames at once.

    Parameters
    ----------
    W : csr_matrix (V, S), the weights of :func:`control_weights`
    Ainv : (S, S), the inverse of :func:`clamped_inverse` (the identity for q = p)
    A : (S, S) or None, the sample matrix; needed for gaps (see :meth:`displace`)
    M : float, the clamp used when a gap pattern's present samples are re-solved
    threads : cores used (default: all; numba's threads)
    chunk : frames per product (bounds the temporary Q; the output is the caller's F frames)
    """

    def __init__(self, W, Ainv, A=None, M=1.5, threads=None, chunk=32, cache=64):
        W = sp.csr_matrix(W, dtype=np.float32)
        W.sort_indices()
        self.W = W
        self.Ainv = np.asarray(Ainv, np.float64)
        self.A = None if A is None else np.asarray(A, np.float64)
        self.M = M
        self.n_vertices, self.n_samples = W.shape
        self.threads = threads or os.cpu_count() or 1
        self.chunk = int(chunk)
        # vertices with no control never move: skipped by the kernel, zero in the output
        self.rows = np.flatnonzero(np.diff(W.indptr) > 0).astype(np.int64)
        self._ainv32 = self.Ainv.astype(np.float32)
        self._patterns = OrderedDict()
        self._cache = cache

    # gaps --------------------------------------------------------------------------------------------
    def gap_inverse(self, present):
        """The (S, S) matrix G_present with q = G p (p's missing entries ignored) for one gap pattern.

        The choice: the missing samples are *filled* from the present ones through the same weights,
        then the full inverse applies. With J the present and m the missing samples, the present samples'
        own control problem A_JJ' (the weights of :func:`sample_matrix` among the present samples only,
        renormalised) is solved by the clamped SVD, q_J' = A_JJ'^-1 p_J, and the missing marker's position
        is what that surface gives at its sample point, p_m = A_mJ' q_J' (the present controls' weights at
        p_m, renormalised over the present controls; 0 when none is within r). Then q = A^-1 [p_J; p_m].
        Cached per pattern (LRU). Without ``A``, p_m = 0 (the marker at rest)."""
        key = np.packbits(present).tobytes()
        hit = self._patterns.get(key)
        if hit is not None:
            self._patterns.move_to_end(key)
            return hit
        S = self.n_samples
        J = np.flatnonzero(present)
        m = np.flatnonzero(~present)
        fill = np.zeros((S, S))
        fill[J, J] = 1.0
        if self.A is not None and len(J):
            # A_kj = alpha_kj / beta_k and alpha_kk = h(0) = 1, so alpha = A / diag(A) row-wise
            alpha = self.A / np.diag(self.A)[:, None]
            aJJ = _renormalise(alpha[np.ix_(J, J)])
            amJ = _renormalise(alpha[np.ix_(m, J)])
            fill[np.ix_(m, J)] = amJ @ clamped_inverse(aJJ, self.M)
        G = self.Ainv @ fill
        self._patterns[key] = G.astype(np.float32)
        if len(self._patterns) > self._cache:
            self._patterns.popitem(last=False)
        return self._patterns[key]

    def controls(self, P):
        """Q (S, F*3) float32: the controls q_t = A^-1 p_t of each frame (columns frame-major, xyz);
        NaN samples (gaps) through :meth:`gap_inverse`, grouped by gap pattern."""
        P = np.asarray(P, np.float32)
        F, S, _ = P.shape
        Pm = np.ascontiguousarray(P.transpose(1, 0, 2)).reshape(S, F * 3)  # (S, F*3)
        present = np.isfinite(P).all(axis=2)  # (F, S)
        full = present.all(axis=1)
        Q = np.empty((S, F * 3), np.float32)
        if full.all():
            np.matmul(self._ainv32, Pm, out=Q)
            return Q
        cols = lambda fr: (fr[:, None] * 3 + np.arange(3)).ravel()  # noqa: E731
        if full.any():
            c = cols(np.flatnonzero(full))
            Q[:, c] = self._ainv32 @ Pm[:, c]
        gaps = np.flatnonzero(~full)
        keys, inverse = np.unique(present[gaps], axis=0, return_inverse=True)
        for k, pattern in enumerate(keys):  # a loop over gap patterns
            fr = gaps[inverse.ravel() == k]
            c = cols(fr)
            G = self.gap_inverse(pattern)
            Q[:, c] = G @ np.nan_to_num(Pm[:, c], nan=0.0)
        return Q

    # the product -------------------------------------------------------------------------------------
    def displace(self, P, out=None):
        """Vertex displacements (F, V, 3) float32 of sample displacements P (F, S, 3) (mm; NaN = gap).

        ``out``: an optional (>= F, V, 3) float32 buffer to write into (its first F frames are returned),
        so a long take reuses one buffer per chunk."""
        P = np.asarray(P, np.float32)
        F = P.shape[0]
        if P.shape[1:] != (self.n_samples, 3):
            raise ValueError(f"P has shape {P.shape}, expected (F, {self.n_samples}, 3)")
        if out is None:
            out = np.empty((F, self.n_vertices, 3), np.float32)
        res = out[:F]
        if len(self.rows) < self.n_vertices:
            res[:] = 0.0  # rows with no control; the kernel writes the others
        kernel = _numba_kernel()
        for f0 in range(0, F, self.chunk):
            f1 = min(F, f0 + self.chunk)
            Q = self.controls(P[f0:f1])
            if kernel is not None:
                import numba

                numba.set_num_threads(max(1, min(self.threads, numba.config.NUMBA_NUM_THREADS)))
                kernel(self.W.indptr, self.W.indices, self.W.data, self.rows, Q, res[f0:f1], 1024)
            else:
                D = (self.W @ Q).reshape(self.n_vertices, f1 - f0, 3)
                res[f0:f1] = D.transpose(1, 0, 2)
        return res


def _renormalise(alpha):
    """Rows of a block of alpha_kj divided by beta_k of the block: the row's sum where it has several
    nonzero entries, 1 where it has one (the rule of :func:`control_weights`)."""
    count = (alpha > 0).sum(axis=1)
    beta = np.where(count > 1, alpha.sum(axis=1), 1.0)
    return alpha / beta[:, None]
