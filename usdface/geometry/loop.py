"""Loop subdivision with sharp edges as sparse linear operators.

The rules are those of Hoppe et al. (1994) as Marschner et al. (EGWR 2000)
use them (Loop's masks, infinitely sharp edges, darts, creases, corners):

* inputs: triangles, the vertex count, the interior sharp edges (boundary
  edges are always sharp and need not be listed);
* :func:`vertex_classes` labels every vertex SMOOTH, DART, CREASE or CORNER
  from its sharp edges, after the chain-length rule;
* :func:`refine` builds one level: the child topology, its sharp edges after
  the dart rule, and the sparse matrix from parent to child points;
* :func:`subdivision_levels` composes levels (and refines face-varying UVs
  linearly);
* :func:`limit_matrix`, :func:`tangent_matrices` and :func:`limit_normals`
  give limit positions, limit tangents and unit normals of the control points.

Every operator is a ``scipy.sparse.csr_matrix`` applied as ``matrix @ points``;
no operator is built with a Python loop over vertices, edges or faces.

Decisions beyond the paper's text (tested in ``tests/geometry/test_loop.py``):

* A boundary vertex has two sharp (boundary) edges, so it is a CREASE vertex,
  also when it has a single face; one interior sharp edge more makes it a CORNER.
* Chains are maximal paths of listed interior sharp edges joined at interior
  vertices with exactly two sharp edges. A chain shorter than ``min_chain``
  (3) is *demoted*: its edges are smooth for the masks. Demotion is repeated
  until no chain changes, because removing a short chain can join two others.
  Demoted edges stay listed in the child, but a demoted edge loses its child
  next to an end vertex that does not have exactly two listed sharp edges, so
  a demoted chain never grows into a crease (1 edge -> gone, 2 edges -> 2).
* Dart rule: a surviving sharp edge between a DART and a CREASE vertex keeps
  only its child next to the crease vertex; every other sharp edge keeps both.
* Limit tangents across a crease use the left eigenvectors of the crease-side
  subdivision matrix (:func:`_sector_masks`). The across mask
  ``sin(theta)(v_0 + v_k) + (2 cos(theta) - 2) sum sin(i theta) v_i`` quoted
  for Hoppe's rules is not an eigenvector of these masks for ``k >= 3`` faces
  on a side and misses the surface by 0.02-0.06 rad in the tests.
* Corner normals: the unit normals of its sectors, averaged. A sector of one
  or two faces has the plane of the limit tangents of its two sharp curves
  (exact); a larger sector has no tangent plane under Hoppe's corner rule and
  gets the mean plane of the fold along its interior direction.
* Darts (smooth masks, but a sharp edge midpoint in their ring) are smooth one
  level down; their limit masks are the smooth masks of that level composed
  with one subdivision step, which is exact (see :func:`_dart_rows`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from usdface.errors import UsdFaceError
from usdface.geometry.topology import Topology, build_topology, edges

__all__ = [
    "SMOOTH", "DART", "CREASE", "CORNER", "Level", "edges", "refine", "subdivision_levels",
    "subdivision_matrix", "vertex_classes", "limit_matrix", "tangent_matrices",
    "sector_tangent_matrices", "sector_normals", "limit_normals", "loop_beta", "crease_edges",
]

SMOOTH, DART, CREASE, CORNER = 0, 1, 2, 3


@dataclass
class Level:
    """One subdivision level: its topology and the operator that produces its points.

    Attributes
    ----------
    faces : (F', 3) int64 array
        Child triangles (each parent face ``(a, b, c)`` becomes
        ``(a, m_ab, m_ca), (m_ab, b, m_bc), (m_ca, m_bc, c), (m_ab, m_bc, m_ca)``,
        in parent face order).
    n_vertices : int
        ``V' = V + E``: parent vertices keep their indices, then one new vertex
        per parent edge in the order of :func:`edges`.
    sharp_edges : (S', 2) int64 array
        Sorted pairs: interior sharp edges of the child mesh after the dart rule
        (children of demoted edges stay listed, see the module notes).
    matrix : (V', V_0) scipy.sparse.csr_matrix
        Child points ``= matrix @ points``. From :func:`refine` ``V_0`` is the
        parent; from :func:`subdivision_levels` it is the control mesh (composed).
    step : (V', V) scipy.sparse.csr_matrix
        The one-level operator from the parent level.
    uv : (N', 2) float64 array or None
        Face-varying texture coordinates, refined linearly.
    uv_indices : (F', 3) int64 array or None
        Per face corner index into ``uv``.
    """

    faces: np.ndarray
    n_vertices: int
    sharp_edges: np.ndarray
    matrix: sp.csr_matrix
    step: sp.csr_matrix | None = None
    uv: np.ndarray | None = None
    uv_indices: np.ndarray | None = None


@dataclass
class _Classified:
    """A validated mesh with its sharp-edge classification (internal)."""

    topo: Topology
    tagged: np.ndarray      # (E,) bool: listed interior sharp edges
    sharp: np.ndarray       # (E,) bool: boundary or surviving (crease) edges
    demoted: np.ndarray     # (E,) bool: listed edges of chains shorter than min_chain
    tag_count: np.ndarray   # (V,) int64: boundary + listed edges per vertex
    classes: np.ndarray     # (V,) int8
    min_chain: int


def loop_beta(n):
    """Loop's vertex weight.

    ``beta(n) = (5/8 - (3/8 + cos(2 pi / n) / 4)^2) / n``; 0 where ``n == 0``.

    Parameters
    ----------
    n : (V,) int array
        Valences.

    Returns
    -------
    (V,) float64 array
    """
    n = np.asarray(n, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = (5.0 / 8.0 - (3.0 / 8.0 + np.cos(2.0 * np.pi / n) / 4.0) ** 2) / n
    return np.where(n > 0, b, 0.0)


def _tagged_edges(topo, sharp_edges):
    """(E,) bool of listed interior sharp edges; validates the pairs."""
    E = len(topo.edges)
    tagged = np.zeros(E, bool)
    if sharp_edges is None:
        return tagged
    se = np.asarray(sharp_edges)
    if se.size == 0:
        return tagged
    if se.ndim != 2 or se.shape[1] != 2 or not np.issubdtype(se.dtype, np.integer):
        raise UsdFaceError(f"sharp edges must be an (S, 2) integer array of vertex pairs, got shape {se.shape}")
    se = se.astype(np.int64)
    V = topo.n_vertices
    bad = np.flatnonzero(((se < 0) | (se >= V)).any(axis=1))
    if len(bad):
        raise UsdFaceError(f"sharp edge {se[bad[0]].tolist()} has a vertex index out of range [0, {V})")
    idx = topo.edge_index(se)
    bad = np.flatnonzero(idx < 0)
    if len(bad):
        raise UsdFaceError(
            f"sharp edge {se[bad[0]].tolist()} names no edge of the mesh ({len(bad)} such pairs); "
            f"sharp edges must join two vertices of one face")
    tagged[idx] = True
    return tagged & ~topo.boundary


def _classify(topo, sharp_edges, min_chain=3):
    """Chain-length rule and vertex classes."""
    tagged = _tagged_edges(topo, sharp_edges)
    V = topo.n_vertices
    b_count = topo.vertex_edge_count(topo.boundary)
    alive = tagged.copy()
    while True:  # demotion rounds; each round only removes chains
        idx = np.flatnonzero(alive)
        if len(idx) == 0:
            break
        count = np.bincount(topo.edges[idx].ravel(), minlength=V)
        joint = (count == 2) & (b_count == 0)
        ends = topo.edges[idx].ravel()
        local = np.repeat(np.arange(len(idx)), 2)
        keep = joint[ends]
        ends, local = ends[keep], local[keep]
        order = np.argsort(ends, kind="stable")
        pairs = local[order].reshape(-1, 2)  # each joint vertex has exactly two entries
        graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(idx), len(idx)))
        _, labels = connected_components(graph, directed=False)
        short = np.bincount(labels)[labels] < min_chain
        if not short.any():
            break
        alive[idx[short]] = False
    sharp = topo.boundary | alive
    s_count = topo.vertex_edge_count(sharp)
    classes = np.minimum(s_count, 3).astype(np.int8)  # 0 smooth, 1 dart, 2 crease, >=3 corner
    classes[topo.valence == 0] = CORNER
    tag_count = topo.vertex_edge_count(topo.boundary | tagged)
    return _Classified(topo=topo, tagged=tagged, sharp=sharp, demoted=tagged & ~alive,
                       tag_count=tag_count, classes=classes, min_chain=min_chain)


def vertex_classes(faces, n_vertices, sharp_edges, min_chain=3):
    """Classify vertices by their sharp edges.

    A vertex with 0 sharp edges is SMOOTH, 1 a DART, 2 a CREASE, 3 or more a
    CORNER. Boundary edges are sharp; listed interior edges count only if
    their chain has at least ``min_chain`` edges (see the module notes).
    Vertices without faces are CORNERs (they never move).

    Parameters
    ----------
    faces : (F, 3) int array
    n_vertices : int
    sharp_edges : (S, 2) int array
        Interior sharp edges as vertex pairs (any order; boundary pairs are ignored).
    min_chain : int, optional
        Shortest sharp chain that makes a crease.

    Returns
    -------
    (V,) int8 array
        SMOOTH, DART, CREASE or CORNER per vertex.
    """
    return _classify(build_topology(faces, n_vertices), sharp_edges, min_chain).classes


def _subdivision_step(c):
    """One-level operator (V + E, V) for a classified mesh.

    Vertex points: SMOOTH and DART ``(1 - n beta) v + beta sum(neighbours)``;
    CREASE ``3/4 v + 1/8 (a + b)`` over the two sharp neighbours; CORNER ``v``.
    Edge points: sharp ``1/2, 1/2``; smooth ``3/8, 3/8`` on the edge and
    ``1/8, 1/8`` on the two opposite vertices.
    """
    topo, cls = c.topo, c.classes
    V, E = topo.n_vertices, len(topo.edges)
    n = topo.valence
    beta = loop_beta(n)
    smoothish = (cls == SMOOTH) | (cls == DART)
    diag = np.where(smoothish, 1.0 - n * beta, np.where(cls == CREASE, 0.75, 1.0))
    a, b = topo.edges[:, 0], topo.edges[:, 1]

    def spoke(v):
        return np.where(smoothish[v], beta[v], np.where((cls[v] == CREASE) & c.sharp, 0.125, 0.0))

    F = len(topo.faces)
    k = np.tile(np.arange(3), F)
    fe = topo.face_edges.ravel()
    opp = topo.faces[np.repeat(np.arange(F), 3), (k + 2) % 3]
    w_edge = np.where(c.sharp, 0.5, 0.375)
    rows = np.concatenate([np.arange(V), a, b, V + np.arange(E), V + np.arange(E), V + fe])
    cols = np.concatenate([np.arange(V), b, a, a, b, opp])
    vals = np.concatenate([diag, spoke(a), spoke(b), w_edge, w_edge, np.where(c.sharp[fe], 0.0, 0.125)])
    m = sp.csr_matrix((vals, (rows, cols)), shape=(V + E, V))
    m.eliminate_zeros()
    return m


def _split_faces(f, m):
    """The 1-to-4 split of triangles ``f`` (F, 3) with edge midpoints ``m`` (F, 3) (``m[:, k]`` on the edge from
    corner k to corner k+1): (4F, 3), each face's three corner triangles then its middle one, all CCW."""
    return np.stack([
        np.stack([f[:, 0], m[:, 0], m[:, 2]], 1),
        np.stack([m[:, 0], f[:, 1], m[:, 1]], 1),
        np.stack([m[:, 2], m[:, 1], f[:, 2]], 1),
        np.stack([m[:, 0], m[:, 1], m[:, 2]], 1),
    ], axis=1).reshape(-1, 3)


def _child_topology(c):
    """Child faces and listed child sharp edges (dart rule applied)."""
    topo, cls = c.topo, c.classes
    V = topo.n_vertices
    f, m = topo.faces, topo.n_vertices + topo.face_edges
    child = _split_faces(f, m)
    idx = np.flatnonzero(c.tagged)
    a, b = topo.edges[idx, 0], topo.edges[idx, 1]
    dem = c.demoted[idx]
    keep_a = np.where(dem, c.tag_count[a] == 2, ~((cls[a] == DART) & (cls[b] == CREASE)))
    keep_b = np.where(dem, c.tag_count[b] == 2, ~((cls[b] == DART) & (cls[a] == CREASE)))
    mid = V + idx
    sharp = np.concatenate([np.stack([a[keep_a], mid[keep_a]], 1), np.stack([b[keep_b], mid[keep_b]], 1)])
    sharp = sharp[np.lexsort((sharp[:, 1], sharp[:, 0]))]
    return child, sharp


def _refine(c):
    faces, sharp = _child_topology(c)
    step = _subdivision_step(c)
    return Level(faces=faces, n_vertices=step.shape[0], sharp_edges=sharp, matrix=step, step=step)


def refine(faces, n_vertices, sharp_edges, min_chain=3):
    """One Loop subdivision step with sharp edges.

    Parameters
    ----------
    faces : (F, 3) int array
        Consistently oriented manifold triangles.
    n_vertices : int
    sharp_edges : (S, 2) int array
        Interior sharp edges (vertex pairs).
    min_chain : int, optional
        Shortest sharp chain that is a crease (3 in the paper).

    Returns
    -------
    Level
        ``matrix`` and ``step`` are the (V + E, V) one-step operator.

    Raises
    ------
    UsdFaceError
        For invalid meshes or sharp edges that are not edges of the mesh.
    """
    return _refine(_classify(build_topology(faces, n_vertices), sharp_edges, min_chain))


def _refine_uv(uv, uv_indices):
    """Linear (midpoint) face-varying refinement, same face split as :func:`refine`."""
    N = len(uv)
    ue, ufe = edges(uv_indices)
    new_uv = np.concatenate([uv, 0.5 * (uv[ue[:, 0]] + uv[ue[:, 1]])])
    f, m = uv_indices, N + ufe
    child = _split_faces(f, m)
    return new_uv, child


def subdivision_levels(faces, n_vertices, sharp_edges, levels, uv=None, uv_indices=None, min_chain=3):
    """Levels 1..``levels`` of Loop subdivision with composed operators.

    Parameters
    ----------
    faces : (F, 3) int array
    n_vertices : int
    sharp_edges : (S, 2) int array
    levels : int
        Number of subdivision steps.
    uv : (N, 2) float array, optional
        Face-varying texture coordinates (with ``uv_indices``) or per-vertex
        ones (``N == n_vertices``, ``uv_indices`` None). They are refined
        linearly (USD ``faceVaryingLinearInterpolation = "all"``).
    uv_indices : (F, 3) int array, optional
        Index of each face corner into ``uv``.
    min_chain : int, optional

    Returns
    -------
    list of Level
        ``levels[k - 1].matrix`` is the (V_k, V_0) operator from control points
        to level ``k``; ``step`` is the one-level operator.
    """
    faces = np.asarray(faces)
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise UsdFaceError(f"uv must be an (N, 2) array, got shape {uv.shape}")
        if uv_indices is None:
            if len(uv) != n_vertices:
                raise UsdFaceError(
                    f"per-vertex uv has {len(uv)} values for {n_vertices} vertices; pass uv_indices "
                    f"for face-varying uv")
            uv_indices = np.asarray(faces, dtype=np.int64)
        else:
            uv_indices = np.asarray(uv_indices, dtype=np.int64)
            if uv_indices.shape != np.shape(faces):
                raise UsdFaceError(f"uv_indices has shape {uv_indices.shape}, faces {np.shape(faces)}")
            if uv_indices.size and (uv_indices.min() < 0 or uv_indices.max() >= len(uv)):
                raise UsdFaceError(f"uv_indices out of range [0, {len(uv)})")
    out = []
    composed = sp.identity(int(n_vertices), format="csr")
    f, nv, se = faces, n_vertices, sharp_edges
    for i in range(int(levels)):
        lev = _refine(_classify(build_topology(f, nv, check_fans=i == 0), se, min_chain))
        composed = (lev.step @ composed).tocsr()
        lev.matrix = composed
        if uv is not None:
            uv, uv_indices = _refine_uv(uv, uv_indices)
            lev.uv, lev.uv_indices = uv, uv_indices
        out.append(lev)
        f, nv, se = lev.faces, lev.n_vertices, lev.sharp_edges
    return out


def subdivision_matrix(faces, n_vertices, sharp_edges, level, min_chain=3):
    """Composed operator from control points to subdivision level ``level``.

    Returns
    -------
    (V_level, V_0) scipy.sparse.csr_matrix
        The identity for ``level == 0``.
    """
    if level == 0:
        build_topology(faces, n_vertices)
        return sp.identity(int(n_vertices), format="csr")
    return subdivision_levels(faces, n_vertices, sharp_edges, level, min_chain=min_chain)[-1].matrix


def _dart_rows(c, weights):
    """Masks of DART vertices one level down, composed with the subdivision step.

    A dart has smooth masks, but the midpoint of its sharp edge is computed
    with the crease edge rule, so the smooth limit masks applied to its
    control ring are not exact. One level down the dart rule has dropped the
    child sharp edge next to the dart (its sharp neighbour is a crease vertex
    when ``min_chain >= 2``), so the dart is smooth there, with the same
    valence and its new ring the midpoints of its edges in the same order:
    the exact mask is ``(w_0 e_d + sum_i w_i e_{m_i}) @ step``.

    Parameters
    ----------
    weights : callable
        ``weights(darts)`` returns ``(centre (D,), ring_edges (D, R), ring_weights (D, R))``:
        the smooth mask of each dart in terms of its edges (``-1`` padding).

    Returns
    -------
    (V, V) scipy.sparse.csr_matrix
        Rows of the darts (zero elsewhere).
    """
    topo = c.topo
    V, E = topo.n_vertices, len(topo.edges)
    darts = np.flatnonzero(c.classes == DART)
    centre, ring_edges, ring_w = weights(darts)
    ok = ring_edges >= 0
    rows = np.concatenate([darts, np.broadcast_to(darts[:, None], ring_edges.shape)[ok]])
    cols = np.concatenate([darts, V + ring_edges[ok]])
    down = sp.csr_matrix((np.concatenate([centre, ring_w[ok]]), (rows, cols)), shape=(V, V + E))
    return (down @ _subdivision_step(c)).tocsr()


def _replace_rows(m, rows_mask, replacement):
    keep = sp.diags((~rows_mask).astype(np.float64))
    return (keep @ m + replacement).tocsr()


def _vertex_edges(topo, vertices):
    """(D, R) edge ids at each vertex (unordered, ``-1`` padding)."""
    e = topo.edges
    ends = np.concatenate([e[:, 0], e[:, 1]])
    eid = np.concatenate([np.arange(len(e)), np.arange(len(e))])
    order = np.argsort(ends, kind="stable")
    ends, eid = ends[order], eid[order]
    start = np.searchsorted(ends, vertices)
    cnt = topo.valence[vertices]
    R = int(cnt.max()) if len(vertices) else 0
    j = np.arange(R)[None, :]
    return np.where(j < cnt[:, None], eid[np.minimum(start[:, None] + j, len(eid) - 1)], -1)


def _limit(c):
    """Limit-position operator of a classified mesh.

    SMOOTH: ``(1 - n chi) v + chi sum(neighbours)``, ``chi = 1 / (n + 3 / (8 beta))``;
    CREASE: ``2/3 v + 1/6 (a + b)`` over the sharp neighbours; CORNER: ``v``;
    DART: the smooth mask one level down, see :func:`_dart_rows`.
    """
    topo, cls = c.topo, c.classes
    V = topo.n_vertices
    n = topo.valence.astype(np.float64)
    beta = loop_beta(topo.valence)
    with np.errstate(divide="ignore"):
        chi = np.where(n > 0, 1.0 / (n + 3.0 / (8.0 * np.where(beta > 0, beta, 1.0))), 0.0)
    smoothish = (cls == SMOOTH) | (cls == DART)
    diag = np.where(smoothish, 1.0 - n * chi, np.where(cls == CREASE, 2.0 / 3.0, 1.0))
    a, b = topo.edges[:, 0], topo.edges[:, 1]

    def spoke(v):
        return np.where(smoothish[v], chi[v], np.where((cls[v] == CREASE) & c.sharp, 1.0 / 6.0, 0.0))

    m = sp.csr_matrix((np.concatenate([diag, spoke(a), spoke(b)]),
                       (np.concatenate([np.arange(V), a, b]), np.concatenate([np.arange(V), b, a]))),
                      shape=(V, V))
    m.eliminate_zeros()
    darts = cls == DART
    if not darts.any():
        return m

    def weights(d):
        ring = _vertex_edges(topo, d)
        return 1.0 - n[d] * chi[d], ring, np.broadcast_to(chi[d][:, None], ring.shape)

    return _replace_rows(m, darts, _dart_rows(c, weights))


def limit_matrix(faces, n_vertices, sharp_edges, min_chain=3):
    """Limit positions of the control points.

    Parameters
    ----------
    faces : (F, 3) int array
    n_vertices : int
    sharp_edges : (S, 2) int array
    min_chain : int, optional

    Returns
    -------
    (V, V) scipy.sparse.csr_matrix
        Row ``j`` is the mask ``A_j``: the limit position of vertex ``j`` is
        ``A_j @ points``. SMOOTH ``(1 - n chi) v + chi sum(neighbours)`` with
        ``chi = 1 / (n + 3 / (8 beta))``; CREASE ``1/6, 2/3, 1/6``; CORNER the
        vertex itself; DART the smooth mask one level down composed with the step.
    """
    return _limit(_classify(build_topology(faces, n_vertices), sharp_edges, min_chain))


def _smooth_tangents(c, ring, n):
    """Loop's tangents ``sum cos(2 pi i / n) v_i`` and ``sum sin(2 pi i / n) v_i`` (V, V) each."""
    V, R = ring.shape
    i = np.arange(R)[None, :]
    valid = (i < n[:, None]) & (ring >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ang = 2.0 * np.pi * i / np.maximum(n, 1)[:, None]
    rows = np.broadcast_to(np.arange(V)[:, None], ring.shape)[valid]
    cols = ring[valid]
    t1 = sp.csr_matrix((np.cos(ang)[valid], (rows, cols)), shape=(V, V))
    t2 = sp.csr_matrix((np.sin(ang)[valid], (rows, cols)), shape=(V, V))
    return t1, t2


@dataclass
class _Sectors:
    vertex: np.ndarray   # (N,) vertex of each sector
    first: np.ndarray    # (N,) first bounding sharp neighbour v_0 (-1 for smooth)
    last: np.ndarray     # (N,) last bounding sharp neighbour v_k (-1 for smooth)
    k: np.ndarray        # (N,) faces in the sector (valence for smooth)
    t1: sp.csr_matrix    # (N, V)
    t2: sp.csr_matrix    # (N, V)
    fan_rows: np.ndarray  # (M,) sector of each member, members in ring order
    fan_cols: np.ndarray  # (M,) the member's vertex


def _sector_members(c, ring, n):
    """Flatten the sharp-bounded sectors of CREASE and CORNER vertices.

    Returns sector id, local index ``i`` (0..k) and neighbour per member, and
    the sector's vertex.
    """
    topo, cls = c.topo, c.classes
    V, R = ring.shape
    sel = np.flatnonzero((cls == CREASE) | ((cls == CORNER) & (topo.valence > 0)))
    rs, ns = ring[sel], n[sel]
    bnd = topo.boundary_vertex[sel]
    pos = np.arange(R)[None, :]
    valid = pos < ns[:, None]
    centre = np.broadcast_to(sel[:, None], rs.shape)
    eidx = np.full(rs.shape, -1, np.int64)
    eidx[valid] = topo.edge_index(np.stack([centre[valid], rs[valid]], 1))
    sharp = np.zeros(rs.shape, bool)
    sharp[valid] = c.sharp[eidx[valid]]
    # interior rings: rotate to start at the first sharp neighbour and close the cycle
    r0 = np.where(bnd, 0, np.argmax(sharp, axis=1))
    L = np.where(bnd, ns, ns + 1)
    j = np.arange(R + 1)[None, :]
    src = (r0[:, None] + j) % np.maximum(ns, 1)[:, None]
    seq = np.take_along_axis(np.concatenate([rs, rs[:, :1]], 1), src, 1)
    sseq = np.take_along_axis(np.concatenate([sharp, sharp[:, :1]], 1), src, 1)
    ok = j < L[:, None]
    vid = np.broadcast_to(np.arange(len(sel))[:, None], seq.shape)[ok]
    jj = np.broadcast_to(j, seq.shape)[ok]
    nb, sh = seq[ok], sseq[ok]
    last = jj == (L[vid] - 1)
    start = sh & ~last
    sid = np.cumsum(start) - 1
    start_j = jj[start]
    # member as start/interior of sector sid, and as the end of sector sid - 1
    also_end = sh & (jj > 0) & ~last
    m_sid = np.concatenate([sid, sid[also_end] - 1])
    m_i = np.concatenate([jj - start_j[sid], jj[also_end] - start_j[sid[also_end] - 1]])
    m_nb = np.concatenate([nb, nb[also_end]])
    order = np.lexsort((m_i, m_sid))
    m_sid, m_i, m_nb = m_sid[order], m_i[order], m_nb[order]
    n_sec = len(start_j)
    k = np.zeros(n_sec, np.int64)
    np.maximum.at(k, m_sid, m_i)
    sec_vertex = sel[vid[start]]
    return m_sid, m_i, m_nb, sec_vertex, k


def _sector_masks(c, m_sid, m_i, m_nb, sec_vertex, k):
    """Tangent masks of crease sides and corner sectors.

    For a sector with neighbours ``v_0 .. v_k`` (``k`` faces; ``v_0``, ``v_k``
    on its bounding sharp edges, counter-clockwise) and ``theta = pi / k``:

    CREASE side: along ``t1 = v_0 - v_k``; across (into the side)
    ``k = 1``: ``v_0 + v_1 - 2 v``; ``k >= 2``:
    ``t2 = l_0 (v_0 + v_k) + sum_{i=1}^{k-1} sin(i theta) v_i - (2 l_0 + S) v`` with
    ``S = sum sin(i theta) = cot(theta / 2)`` and
    ``l_0 = (sin theta - S) / (1 + 2 cos theta)``: the left eigenvector of the
    side's subdivision matrix with eigenvalue ``3/8 + cos(theta) / 4``
    (``k = 2`` gives Hoppe's ``v_1 - v``).

    CORNER sector, ``k <= 2``: ``t1 = v_0 - c``, ``t2 = v_k - c``, the limit
    tangents of the two bounding sharp curves, which span the sector's tangent
    plane (the edge modes, eigenvalue 1/2, dominate the interior ones,
    ``3/8 + cos(i theta)/4 < 1/2``). ``k >= 3``: the interior mode (eigenvalue
    ``3/8 + cos(theta)/4 >= 1/2``) dominates, and Hoppe's corner rule gives the
    sector no tangent plane (``k >= 4``: the surface folds along the interior
    direction; ``k = 3``: a Jordan block, the surface reaches the curves'
    plane only like ``1/level``). We use the plane through ``t1 = v_0 - v_k``
    and the dominant interior direction
    ``t2 = l_0 (v_0 + v_k) + sum sin(i theta) v_i - (2 l_0 + S) c`` with
    ``l_0 = sin theta / (2 cos theta - 1)`` (``0`` for ``k = 3``): its normal
    is the sum of the normals of the two planes ``(v_0 - c, t2)`` and
    ``(t2, v_k - c)`` that the fine surface follows.

    ``t1 x t2`` points to the front side of counter-clockwise faces.
    """
    cls = c.classes
    V = c.topo.n_vertices
    kk = k[m_sid]
    theta = np.pi / np.maximum(kk, 1)
    S = 1.0 / np.tan(theta / 2.0)
    is_corner = cls[sec_vertex][m_sid] == CORNER
    with np.errstate(divide="ignore", invalid="ignore"):
        l0_crease = np.where(kk >= 2, (np.sin(theta) - S) / (1.0 + 2.0 * np.cos(theta)), 1.0)
        l0_corner = np.where(kk >= 4, np.sin(theta) / (2.0 * np.cos(theta) - 1.0), 0.0)
    l0 = np.where(is_corner, l0_corner, l0_crease)
    is_end = (m_i == 0) | (m_i == kk)
    inner = np.sin(m_i * theta)
    # across / interior-direction weights on the ring members
    w2 = np.where(is_end, l0, inner)
    centre2 = -(2.0 * l0 + np.where(kk >= 2, S, 0.0))
    # along weights: v_0 - v_k
    w1 = np.where(m_i == 0, 1.0, np.where(m_i == kk, -1.0, 0.0))
    # corners with k <= 2: t1 = v_0 - c, t2 = v_k - c
    small = is_corner & (kk <= 2)
    w1 = np.where(small, (m_i == 0).astype(float), w1)
    w2 = np.where(small, (m_i == kk).astype(float), w2)
    sec_small = np.zeros(len(k), bool)
    sec_small[m_sid[small]] = True
    n_sec = len(k)
    per_sec_c2 = np.zeros(n_sec)
    per_sec_c2[m_sid] = centre2
    per_sec_c2[sec_small] = -1.0
    per_sec_c1 = np.zeros(n_sec)
    per_sec_c1[sec_small] = -1.0
    rows = np.concatenate([m_sid, np.arange(n_sec)])
    cols = np.concatenate([m_nb, sec_vertex])
    t1 = sp.csr_matrix((np.concatenate([w1, per_sec_c1]), (rows, cols)), shape=(n_sec, V))
    t2 = sp.csr_matrix((np.concatenate([w2, per_sec_c2]), (rows, cols)), shape=(n_sec, V))
    t1.eliminate_zeros()
    t2.eliminate_zeros()
    return t1, t2


def _smooth_tangent_masks(c, ring, n):
    """Loop's tangent masks (V, V) each; DART rows one level down (see :func:`_dart_rows`)."""
    s1, s2 = _smooth_tangents(c, ring, n)
    darts = c.classes == DART
    if not darts.any():
        return s1, s2
    topo = c.topo
    d = np.flatnonzero(darts)
    rd, nd = ring[d], n[d]
    ok = (np.arange(ring.shape[1])[None, :] < nd[:, None]) & (rd >= 0)
    ring_edges = np.full(rd.shape, -1, np.int64)
    ring_edges[ok] = topo.edge_index(np.stack([np.broadcast_to(d[:, None], rd.shape)[ok], rd[ok]], 1))
    ang = 2.0 * np.pi * np.arange(ring.shape[1])[None, :] / np.maximum(nd, 1)[:, None]
    zero = np.zeros(len(d))
    t1 = _dart_rows(c, lambda _: (zero, ring_edges, np.cos(ang)))
    t2 = _dart_rows(c, lambda _: (zero, ring_edges, np.sin(ang)))
    return _replace_rows(s1, darts, t1), _replace_rows(s2, darts, t2)


def _sectors(c):
    topo, cls = c.topo, c.classes
    ring, n = topo.rings()
    s1, s2 = _smooth_tangent_masks(c, ring, n)
    smooth_v = np.flatnonzero(((cls == SMOOTH) | (cls == DART)) & (topo.valence > 0))
    m_sid, m_i, m_nb, sec_vertex, k = _sector_members(c, ring, n)
    c1, c2 = _sector_masks(c, m_sid, m_i, m_nb, sec_vertex, k)
    ns = len(smooth_v)
    vertex = np.concatenate([smooth_v, sec_vertex])
    first = np.full(len(vertex), -1, np.int64)
    lastn = np.full(len(vertex), -1, np.int64)
    first[ns:] = m_nb[m_i == 0]
    lastn[ns:] = m_nb[m_i == k[m_sid]]
    return _Sectors(vertex=vertex, first=first, last=lastn,
                    k=np.concatenate([n[smooth_v], k]),
                    t1=sp.vstack([s1[smooth_v], c1]).tocsr(), t2=sp.vstack([s2[smooth_v], c2]).tocsr(),
                    fan_rows=ns + m_sid, fan_cols=m_nb)


def sector_tangent_matrices(faces, n_vertices, sharp_edges, min_chain=3):
    """Limit tangent masks per sector.

    SMOOTH and DART vertices have one sector (their whole ring); a CREASE
    vertex has one sector per side (one on the boundary); a CORNER one per
    pair of consecutive sharp edges. The masks are given in :func:`_sector_masks`
    and, for smooth vertices, Loop's ``sum cos(2 pi i / n) v_i``,
    ``sum sin(2 pi i / n) v_i`` over the counter-clockwise ring.

    Returns
    -------
    vertex : (N,) int64 array
        Vertex of each sector.
    first, last : (N,) int64 arrays
        Bounding sharp neighbours ``v_0`` and ``v_k`` (counter-clockwise), ``-1`` for smooth vertices.
    t1, t2 : (N, V) scipy.sparse.csr_matrix
        Tangent masks; ``(t1 @ P) x (t2 @ P)`` points to the front side.
    """
    s = _sectors(_classify(build_topology(faces, n_vertices), sharp_edges, min_chain))
    return s.vertex, s.first, s.last, s.t1, s.t2


def tangent_matrices(faces, n_vertices, sharp_edges, min_chain=3):
    """Limit tangent masks, one pair per vertex, of the mesh :func:`limit_matrix` takes (the same arguments).

    Returns
    -------
    T1, T2 : (V, V) scipy.sparse.csr_matrix
        SMOOTH and DART: Loop's cosine and sine masks over the
        counter-clockwise ring (DART one level down, composed with the step);
        CREASE: along ``v_a - v_b`` and across of the first side; CORNER: the
        tangents of its first sector (see :func:`sector_tangent_matrices`).
        ``(T1 @ P) x (T2 @ P)`` points to the front side of CCW faces.
    """
    s = _sectors(_classify(build_topology(faces, n_vertices), sharp_edges, min_chain))
    V = int(n_vertices)
    _, first = np.unique(s.vertex, return_index=True)
    pick = sp.csr_matrix((np.ones(len(first)), (s.vertex[first], first)), shape=(V, len(s.vertex)))
    return (pick @ s.t1).tocsr(), (pick @ s.t2).tocsr()


def _unit(x):
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.divide(x, norm, out=np.zeros_like(x), where=norm > 0)


def _sector_normals(c, points):
    s = _sectors(c)
    P = np.asarray(points, dtype=np.float64)
    nrm = np.cross(s.t1 @ P, s.t2 @ P)
    # orientation and degeneracy guard for sharp sectors: the sector's control fan
    rows, cols = s.fan_rows, s.fan_cols
    d = P[cols] - P[s.vertex[rows]]
    nxt_same = np.r_[rows[1:] == rows[:-1], False]
    cr = np.cross(d[:-1], d[1:]) * nxt_same[:-1, None] if len(d) > 1 else np.zeros((0, 3))
    fan = np.zeros_like(nrm)
    if len(cr):
        np.add.at(fan, rows[:-1], cr)
    sharp_sec = s.first >= 0
    flip = sharp_sec & (np.einsum("ij,ij->i", nrm, fan) < 0)
    nrm[flip] *= -1.0
    scale = np.linalg.norm(fan, axis=1)
    tiny = sharp_sec & (np.linalg.norm(nrm, axis=1) <= 1e-12 * np.maximum(scale, 1e-300))
    nrm[tiny] = fan[tiny]
    return s, _unit(nrm)


def sector_normals(faces, points, sharp_edges, min_chain=3):
    """Unit limit normals per sector (per crease side, per corner sector).

    Parameters
    ----------
    faces : (F, 3) int array
    points : (V, 3) float array
    sharp_edges : (S, 2) int array
    min_chain : int, optional

    Returns
    -------
    vertex : (N,) int64 array
    first, last : (N,) int64 arrays
        Bounding sharp neighbours of each sector (``-1`` for smooth vertices).
    normals : (N, 3) float64 array
        ``(t1 @ P) x (t2 @ P)`` normalised; for sharp sectors flipped to agree
        with the sector's control fan (and replaced by it where the tangents are parallel).
    """
    points = np.asarray(points, dtype=np.float64)
    c = _classify(build_topology(faces, len(points)), sharp_edges, min_chain)
    s, nrm = _sector_normals(c, points)
    return s.vertex, s.first, s.last, nrm


def limit_normals(faces, points, sharp_edges, min_chain=3):
    """Unit limit normals of the control points.

    SMOOTH and DART: ``t1 x t2`` of Loop's tangent masks. CREASE: the two side
    normals (along x across), as unit vectors, averaged and normalised (one
    side on the boundary). CORNER: the unit normals of its sectors averaged
    and normalised; a sector of one or two faces has the plane of its
    bounding curves' limit tangents, a larger one (no tangent plane under
    Hoppe's corner rule) the mean plane of the fold along its interior
    direction (see :func:`_sector_masks`).

    Parameters
    ----------
    faces : (F, 3) int array
        Counter-clockwise triangles: normals point to the side they are seen
        counter-clockwise from (outward for a closed mesh).
    points : (V, 3) float array
    sharp_edges : (S, 2) int array
    min_chain : int, optional

    Returns
    -------
    (V, 3) float64 array
        Unit normals (zero for vertices without faces).
    """
    points = np.asarray(points, dtype=np.float64)
    c = _classify(build_topology(faces, len(points)), sharp_edges, min_chain)
    s, nrm = _sector_normals(c, points)
    out = np.zeros_like(points)
    np.add.at(out, s.vertex, nrm)
    return _unit(out)


def crease_edges(faces, n_vertices, sharp_edges, min_chain=3):
    """Listed interior sharp edges that survive the chain-length rule.

    Returns
    -------
    (C, 2) int64 array
        Sorted vertex pairs of the interior edges that act sharp.
    """
    c = _classify(build_topology(faces, n_vertices), sharp_edges, min_chain)
    return c.topo.edges[c.sharp & ~c.topo.boundary]
