"""Fitting the base mesh's subdivision surface to a scan (Marschner et al. 2000, section 3.1), and a mesh to a
few points (:func:`fit_mesh`, the same functional on the mesh's own vertices).

The functional

    E(P) = E_d(P) + lambda E_s(P) + mu E_c(P)

over the control points ``P`` is minimised as a sequence of linear
least-squares problems. Before each, every scan point ``q_i`` is projected onto
the level-k approximation of the limit surface, ``X = L_k S_k P`` (the level-k
vertices pushed to their limit positions), and its closest point is written as
a fixed combination of control points, ``x_i = b_i^T X = b_i^T L_k S_k P``
(barycentric row ``b_i`` of the triangle it lands in). Then

* ``E_d = sum_i a_i |q_i - x_i(P)|^2 / sum_i a_i``, with ``a_i = 0`` for points
  farther than ``d0``, points whose scanner direction disagrees with the
  surface normal, and points that project onto the mesh boundary;
* ``E_s = |U (P - P_0)|^2 / V``, the umbrella operator ``U = I - D^-1 A`` on the
  control mesh applied to the change from the aligned base mesh ``P_0`` (the
  default, ``smoothness = "relative"``: where the scan has holes the surface
  keeps the base's shape), or ``|U P|^2 / V`` (``"umbrella"``: the paper's
  term on the positions themselves);
* ``E_c = sum_j |A_j P - l_j|^2 / J``, the limit positions ``A_j P`` of the
  feature vertices tied to the landmarks ``l_j``;
* ``E_lip = sum |(A_u - A_l) P|^2 / pairs`` keeps the paired lip vertices
  together, so that the mouth stays closed (weight ``lip_weight``).

Every term is a mean of squared millimetres, so lambda and mu are
dimensionless. Lambda starts high and mu low, and they end the other way round.
The normal equations are ``V x V`` (V = control vertices) and are assembled
through ``B^T W B`` (level-k vertices), so one iteration costs one
closest-point query plus sparse products linear in the number of scan points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from usdface.errors import UsdFaceError
from usdface.geometry import loop
from usdface.geometry.facemesh import FaceMesh
from usdface.geometry.query import closest_points, face_normals
from usdface.geometry.topology import edges as mesh_edges


@dataclass
class Schedule:
    """Parameters of the iterated least squares (distances in scan units, millimetres).

    ``lam`` and ``mu`` go geometrically from their start to their end values
    over ``iterations``; ``d0`` linearly. ``level`` is the subdivision level of
    the surface the scan points are projected onto.
    """

    iterations: int = 14
    lam_start: float = 3.0
    lam_end: float = 0.001
    mu_start: float = 0.03
    mu_end: float = 1.0
    d0_start: float = 12.0
    d0_end: float = 3.0
    level: int = 2
    lip_weight: float = 10.0
    #: Minimum cosine between the scanner direction (or scan normal) and the surface normal.
    min_cos: float = 0.1
    #: Stop early when the RMS distance changes by less than this (mm) between iterations.
    tolerance: float = 1e-3
    #: "umbrella": E_s = |U P|^2 (the paper's term); "relative": E_s = |U (P - P_0)|^2, the
    #: umbrella of the change from the aligned base mesh P_0 (keeps the base's layout of vertices).
    smoothness: str = "relative"
    #: d0 is also capped at robust_k robust standard deviations (1.4826 MAD) of the distances
    #: (never below d0_end); 0 turns this off and uses the schedule alone.
    robust_k: float = 3.0

    def values(self, i: int) -> tuple[float, float, float]:
        """(lambda, mu, d0) of iteration ``i`` (0-based)."""
        s = i / max(self.iterations - 1, 1)
        lam = self.lam_start * (self.lam_end / self.lam_start) ** s
        mu = self.mu_start * (self.mu_end / self.mu_start) ** s
        d0 = self.d0_start + (self.d0_end - self.d0_start) * s
        return lam, mu, d0


@dataclass
class FitResult:
    """Fitted control points and the record of the iterations.

    Attributes
    ----------
    points : (V, 3) float64 array
        Fitted control points.
    history : list of dict
        Per iteration: lambda, mu, d0, the energy terms, points used, RMS distance.
    weights : (N,) bool array
        ``a_i`` of the last iteration.
    """

    points: np.ndarray
    history: list = field(default_factory=list)
    weights: np.ndarray | None = None


def umbrella_operator(faces, n_vertices) -> sp.csr_matrix:
    """The umbrella operator ``U = I - D^-1 A`` (V, V) of a mesh: each vertex minus the mean of its neighbours."""
    e, _ = mesh_edges(faces)
    adj = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                        shape=(n_vertices, n_vertices)).tocsr()
    deg = np.asarray(adj.sum(axis=1)).ravel()
    inv = sp.diags(np.divide(1.0, deg, out=np.zeros_like(deg), where=deg > 0))
    return (sp.identity(n_vertices, format="csr") - inv @ adj).tocsr()


@dataclass
class SurfaceOperators:
    """The level-k approximation of the limit surface as a function of the control points.

    Attributes
    ----------
    faces : (F_k, 3) int64 array
    matrix : (V_k, V) csr: level-k limit positions = matrix @ control points
    boundary_corner : (F_k, 3) bool array
        True where the edge opposite a corner is a mesh boundary edge.
    limit : (V, V) csr: the limit operator of the control mesh (rows A_j)
    """

    faces: np.ndarray
    matrix: sp.csr_matrix
    boundary_corner: np.ndarray
    limit: sp.csr_matrix


def surface_operators(face: FaceMesh, level: int) -> SurfaceOperators:
    """Build the operators the fit needs for the base mesh's topology (independent of the points)."""
    n0 = len(face.points)
    fine = loop.subdivision_levels(face.faces, n0, face.sharp_edges, level)[-1]
    matrix = (loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) @ fine.matrix).tocsr()
    e, fe = mesh_edges(fine.faces)
    count = np.bincount(fe.ravel(), minlength=len(e))
    # face_edges[:, j] is edge (c_j, c_{j+1}); the edge opposite corner j is face_edges[:, (j + 1) % 3].
    on_boundary = count[fe] == 1
    boundary_corner = on_boundary[:, [1, 2, 0]]
    return SurfaceOperators(fine.faces, matrix, boundary_corner,
                            loop.limit_matrix(face.faces, n0, face.sharp_edges).tocsr())


def _selection(indices, n):
    """Sparse (len(indices), n) matrix picking rows."""
    indices = np.asarray(indices, dtype=np.int64)
    return sp.csr_matrix((np.ones(len(indices)), (np.arange(len(indices)), indices)), shape=(len(indices), n))


def point_weights(dist, bary, face_idx, ops: SurfaceOperators, surface_points, directions, d0, min_cos):
    """The paper's ``a_i``: which projected scan points take part in this iteration.

    Parameters
    ----------
    dist : (N,) distances to the surface; bary : (N, 3); face_idx : (N,)
    surface_points : (V_k, 3) current level-k limit points
    directions : (N, 3) unit scanner directions (or scan normals), or None
    d0 : float, the rejection distance; min_cos : float

    Returns
    -------
    (N,) bool array
    """
    keep = dist < d0
    # Points that land on the boundary of the face mesh lie beyond it: they say nothing about it.
    on_edge = (bary < 1e-6) & ops.boundary_corner[face_idx]
    keep &= ~on_edge.any(axis=1)
    if directions is not None:
        n = face_normals(surface_points, ops.faces)[face_idx]
        keep &= np.einsum("ij,ij->i", n, directions) > min_cos
    return keep


def _mix64(x):
    """splitmix64's finaliser on uint64 (a seeded hash of point indices: stable whatever the coordinates)."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _cell_keys(points, h):
    cell = np.floor(points / h).astype(np.int64)
    cell -= cell.min(axis=0)
    span = cell.max(axis=0) + 1
    return cell[:, 0] + span[0] * (cell[:, 1] + span[1] * cell[:, 2])


def stratified_subset(points, n_max: int, seed: int = 0, ids=None) -> np.ndarray:
    """Indices (sorted, int64) of about ``n_max`` points spread evenly over space: one per grid cell.

    The cell size is chosen so that about ``n_max`` cells are occupied (a surface's count grows
    as 1/h^2; h is snapped to steps of 2^(1/8) so that a rounding-level change of the points
    keeps it), and each cell keeps the point whose seeded hash of its id (``ids``, default the
    row number) is smallest. The choice therefore depends on the points' positions only through
    their cells: the same scan moved rigidly gives the same subset when ``points`` are given in
    a frame fixed to the subject (the fit stage passes them in the head frame). All indices when
    there are no more than ``n_max`` points.
    """
    points = np.asarray(points, np.float64)
    n = len(points)
    if n <= n_max:
        return np.arange(n, dtype=np.int64)
    ids = np.arange(n, dtype=np.uint64) if ids is None else np.asarray(ids).astype(np.uint64)
    # The cell size from every k-th point (about 8 n_max of them, still denser than the cells).
    probe = points[:: max(1, n // (8 * n_max))]
    h = max(float(np.linalg.norm(np.ptp(points, axis=0))), 1e-9) / np.sqrt(2.0 * n_max)  # a sheet's guess
    for _ in range(3):  # occupied cells ~ 1/h^2 on a surface: a few corrections land near n_max
        h *= np.sqrt(len(np.unique(_cell_keys(probe, h))) / n_max)
    h = 2.0 ** (np.round(8 * np.log2(h)) / 8)
    # One point per cell: the smallest hash in each run of equal cell keys.
    keys = _cell_keys(points, h)
    order = np.argsort(keys)
    hashed = _mix64(ids * np.uint64(2654435761) + np.uint64(seed * 0x9E3779B97F4A7C15 % 2 ** 64))[order]
    starts = np.flatnonzero(np.r_[True, np.diff(keys[order]) != 0])
    smallest = np.minimum.reduceat(hashed, starts)
    counts = np.diff(np.r_[starts, n])
    return np.sort(order[hashed == np.repeat(smallest, counts)])


def fit_surface(face: FaceMesh, scan_points, landmarks: dict, directions=None, schedule: Schedule | None = None,
                ops: SurfaceOperators | None = None, log=None) -> FitResult:
    """Minimise ``E_d + lambda E_s + mu E_c`` (+ the lip term) over the control points.

    Parameters
    ----------
    face : FaceMesh
        The base mesh, already aligned to the subject (its points are the start).
    scan_points : (N, 3) float array, millimetres
    landmarks : dict of feature name to (3,) array
        Only names among ``face.features`` are used.
    directions : (N, 3) float array, optional
        Unit vectors from each scan point towards the scanner (or the scan's
        normals); None disables the orientation test.
    schedule : Schedule, optional
    ops : SurfaceOperators, optional
        Precomputed :func:`surface_operators` for ``schedule.level``.

    Returns
    -------
    FitResult
    """
    schedule = schedule or Schedule()
    if schedule.smoothness not in ("relative", "umbrella"):
        raise UsdFaceError(f"smoothness must be 'relative' or 'umbrella', not {schedule.smoothness!r}")
    ops = ops or surface_operators(face, schedule.level)
    q = np.asarray(scan_points, dtype=np.float64)
    n0 = len(face.points)
    P = face.points.copy()

    names = [n for n in sorted(landmarks) if n in face.features]
    A_c = (_selection([face.features[n] for n in names], n0) @ ops.limit).tocsr()
    l_c = np.array([landmarks[n] for n in names], dtype=np.float64).reshape(-1, 3)
    pairs = face.lip_pairs
    A_lip = ((_selection(pairs[:, 0], n0) - _selection(pairs[:, 1], n0)) @ ops.limit).tocsr() if len(pairs) else None
    U = umbrella_operator(face.faces, n0)
    StS_s = (U.T @ U) / n0
    # E_s = |U (P - P_rest)|^2: P_rest is the aligned base mesh ("relative") or zero ("umbrella").
    P_rest = face.points.copy() if schedule.smoothness == "relative" else np.zeros_like(P)
    rest = StS_s @ P_rest
    CtC = (A_c.T @ A_c) / max(len(names), 1)
    Ctl = (A_c.T @ l_c) / max(len(names), 1)
    LtL = (A_lip.T @ A_lip) / len(pairs) if A_lip is not None else None
    M = ops.matrix
    Vk = M.shape[0]

    result = FitResult(P)
    with _one_blas_thread():
        _iterate(result, q, directions, schedule, ops, M, StS_s, rest, CtC, Ctl, LtL, U, P_rest, A_c, l_c, A_lip,
                 names, pairs, n0, Vk, log)
    return result


def _one_blas_thread():
    """A context in which BLAS runs on one thread: the (V, V) dense solves are far too small to share
    (two OpenBLAS threads on a busy 2-core machine turn a 227 x 227 solve from under 1 ms into 15-200 ms)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a pinned dependency; the fit is still right without it
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _iterate(result, q, directions, schedule, ops, M, StS_s, rest, CtC, Ctl, LtL, U, P_rest, A_c, l_c, A_lip,
             names, pairs, n0, Vk, log):
    """The iterations of :func:`fit_surface` (fills ``result``)."""
    P = result.points
    previous_rms = np.inf
    for it in range(schedule.iterations):
        lam, mu, d0 = schedule.values(it)
        X = M @ P
        dist, fidx, bary, _ = closest_points(q, X, ops.faces)
        if schedule.robust_k > 0:
            # d0 no larger than robust_k robust standard deviations of the current distances:
            # clumps of stray surface (hair) stand out from the skin around them from the start.
            near = dist[dist < d0]
            if len(near):
                d0 = float(np.clip(schedule.robust_k * 1.4826 * np.median(near), schedule.d0_end, d0))
        a = point_weights(dist, bary, fidx, ops, X, directions, d0, schedule.min_cos)
        n_used = int(a.sum())
        if n_used < 3 * n0 // 10:
            raise UsdFaceError(f"only {n_used} scan points lie within {d0:g} mm of the aligned base mesh: "
                               "the scan does not cover the face (check the landmarks and the units)")
        cols = ops.faces[fidx[a]].ravel()
        B = sp.csr_matrix((bary[a].ravel(), (np.repeat(np.arange(n_used), 3), cols)), shape=(n_used, Vk))
        BtB = (B.T @ B) / n_used
        Btq = (B.T @ q[a]) / n_used
        H = M.T @ (BtB @ M) + lam * StS_s + mu * CtC
        rhs = M.T @ Btq + mu * Ctl + lam * rest
        if LtL is not None:
            H = H + schedule.lip_weight * LtL
        H = H.toarray() if sp.issparse(H) else np.asarray(H)
        P = np.linalg.solve(H, np.asarray(rhs))

        # Record the energy terms at the new points (the same a_i and projections).
        r = q[a] - B @ (M @ P)
        e_d = float((r ** 2).sum() / n_used)
        e_s = float(((U @ (P - P_rest)) ** 2).sum() / n0)
        e_c = float(((A_c @ P - l_c) ** 2).sum() / max(len(names), 1))
        e_lip = float(((A_lip @ P) ** 2).sum() / len(pairs)) if A_lip is not None else 0.0
        rms = float(np.sqrt(np.mean(dist[a] ** 2)))
        step = dict(iteration=it, lam=lam, mu=mu, d0=d0, E_d=e_d, E_s=e_s, E_c=e_c, E_lip=e_lip,
                    E=e_d + lam * e_s + mu * e_c + schedule.lip_weight * e_lip, points_used=n_used,
                    rms_before=rms)
        result.history.append(step)
        if log:
            log(f"iteration {it + 1:2d}: lambda {lam:.3g} mu {mu:.3g} d0 {d0:.3g} mm  E_d {e_d:.4g} "
                f"E_s {e_s:.4g} E_c {e_c:.4g}  {n_used} points")
        result.weights = a
        if it >= schedule.iterations // 2 and abs(previous_rms - rms) < schedule.tolerance:
            break
        previous_rms = rms
    result.points = P


@dataclass
class MeshFit:
    """The result of :func:`fit_mesh`: ``points`` (V, 3) the fitted vertices; ``triangle`` (N,) and ``bary``
    (N, 3) where each target point's closest point lies on them (the last iteration's projection, so that a
    point's place on the fitted mesh is a place on every mesh of the same topology); ``distance`` (N,) mm from
    each target point to the fitted mesh; ``anchor_rms`` mm; ``history`` the RMS distance per iteration."""

    points: np.ndarray
    triangle: np.ndarray
    bary: np.ndarray
    distance: np.ndarray
    anchor_rms: float
    history: list = field(default_factory=list)


def fit_mesh(points, faces, targets, anchors=(), *, lam: float = 1.0, mu: float = 1.0, iterations: int = 8,
             tolerance: float = 1e-3) -> MeshFit:
    """Fit a mesh's own vertices to a few target points: the functional of :func:`fit_surface` with the mesh as
    its own surface (no subdivision, ``X = P``), for tens of points on a mesh of 10^4 vertices (the motion stage's
    estimate of a performer's face from the rest frame's markers):

        E(X) = sum_i |q_i - b_i^T X|^2 / N  +  lam |U (X - X0)|^2 / V  +  mu sum_j |X_{v_j} - l_j|^2 / J,

    ``b_i`` the barycentric row of q_i's closest point on the current X (projected again before each
    iteration, as the fit projects its scan), ``U`` the umbrella operator (:func:`umbrella_operator`) on the
    change from the mesh's own points X0 (the fit's "relative" smoothness: where no point says otherwise the
    mesh keeps its own shape), ``(v_j, l_j)`` the anchors (vertices tied to known positions: mapped features).
    Each iteration's normal equations are sparse (V x V) and factorised once for the three coordinates.

    Parameters
    ----------
    points : (V, 3) the mesh's vertices X0 (mm); faces : (T, 3)
    targets : (N, 3) the target points q_i
    anchors : sequence of (vertex, (3,) position) pairs
    lam, mu : the weights of the smoothness and the anchors (every term a mean of squared mm)
    iterations : most projections and solves; stops early when the RMS distance changes by less than
        ``tolerance`` mm

    Returns :class:`MeshFit`.
    """
    import scipy.sparse.linalg as spla

    X0 = np.asarray(points, np.float64)
    F = np.asarray(faces, np.int64)
    q = np.asarray(targets, np.float64).reshape(-1, 3)
    n = len(X0)
    U = umbrella_operator(F, n)
    S = (U.T @ U) * (lam / n)
    anchors = list(anchors)
    if anchors:
        C = _selection([v for v, _ in anchors], n)
        l_c = np.array([p for _, p in anchors], np.float64).reshape(-1, 3)
        CtC, Ctl = (C.T @ C) * (mu / len(anchors)), (C.T @ l_c) * (mu / len(anchors))
    else:
        CtC, Ctl = sp.csr_matrix((n, n)), np.zeros((n, 3))
    # a faint pull to the mesh's own points: a part of the mesh no point or anchor reaches (another connected
    # piece) stays where it was instead of being left to the solver (the umbrella leaves its translation free)
    eps = sp.identity(n, format="csr") * (1e-9 * max(lam, mu, 1.0) / n)
    X = X0.copy()
    history, previous = [], np.inf
    for _ in range(max(iterations, 1)):
        dist, tri, bary, _ = closest_points(q, X, F)
        rms = float(np.sqrt(np.mean(dist ** 2))) if len(q) else 0.0
        history.append(rms)
        if abs(previous - rms) < tolerance:
            break
        previous = rms
        B = sp.csr_matrix((bary.ravel(), (np.repeat(np.arange(len(q)), 3), F[tri].ravel())), shape=(len(q), n))
        H = ((B.T @ B) / max(len(q), 1) + S + CtC + eps).tocsc()
        rhs = (B.T @ q) / max(len(q), 1) + S @ X0 + Ctl + eps @ X0
        X = spla.splu(H).solve(np.asarray(rhs))
    dist, tri, bary, _ = closest_points(q, X, F)
    anchor_rms = (float(np.sqrt(np.mean(np.sum((X[[v for v, _ in anchors]] - l_c) ** 2, axis=1))))
                  if anchors else 0.0)
    return MeshFit(points=X, triangle=tri, bary=bary, distance=dist, anchor_rms=anchor_rms, history=history)
