"""Edge and adjacency tables of an oriented triangle mesh, and its validation.

Conventions used throughout ``usdface.geometry``:

* face edge ``k`` of face ``f`` is the directed half-edge
  ``(faces[f, k], faces[f, (k + 1) % 3])``; its half-edge (and corner) id is ``3 f + k``;
* edges are sorted vertex pairs ``(i, j)``, ``i < j``, numbered in lexicographic order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from usdface.errors import UsdFaceError


def edges(faces):
    """Unique undirected edges of a triangle mesh.

    Parameters
    ----------
    faces : (F, 3) int array
        Triangles.

    Returns
    -------
    edges : (E, 2) int64 array
        Sorted vertex pairs ``(i, j)``, ``i < j``, in lexicographic order.
    face_edges : (F, 3) int64 array
        ``face_edges[f, k]`` is the edge index of face edge ``k``
        (``faces[f, k]`` to ``faces[f, (k + 1) % 3]``).
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = int(faces.max()) + 1 if faces.size else 0
    half = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    lo, hi = half.min(axis=1), half.max(axis=1)
    keys, inverse = np.unique(lo * n + hi, return_inverse=True)
    return np.stack([keys // n, keys % n], axis=1) if n else np.zeros((0, 2), np.int64), inverse.reshape(-1, 3)


@dataclass
class Topology:
    """Adjacency tables of a validated, consistently oriented manifold triangle mesh.

    Attributes
    ----------
    faces : (F, 3) int64 array
    n_vertices : int
    edges : (E, 2) int64 array
        Sorted unique edges (see :func:`edges`).
    face_edges : (F, 3) int64 array
        Edge index of each face edge.
    twin : (3F,) int64 array
        Half-edge on the other side of each half-edge, ``-1`` on the boundary.
    boundary : (E,) bool array
        Edges with a single face.
    valence : (V,) int64 array
        Number of edges at each vertex.
    boundary_vertex : (V,) bool array
        Vertices on a boundary edge.
    """

    faces: np.ndarray
    n_vertices: int
    edges: np.ndarray
    face_edges: np.ndarray
    twin: np.ndarray
    boundary: np.ndarray
    valence: np.ndarray
    boundary_vertex: np.ndarray

    def edge_index(self, pairs):
        """Edge indices of vertex pairs; ``-1`` where a pair is no edge.

        Parameters
        ----------
        pairs : (S, 2) int array

        Returns
        -------
        (S,) int64 array
        """
        pairs = np.sort(np.asarray(pairs, dtype=np.int64).reshape(-1, 2), axis=1)
        n = self.n_vertices
        keys = self.edges[:, 0] * n + self.edges[:, 1]
        query = pairs[:, 0] * n + pairs[:, 1]
        pos = np.minimum(np.searchsorted(keys, query), max(len(keys) - 1, 0))
        found = (len(keys) > 0) & (keys[pos] == query) if len(keys) else np.zeros(len(query), bool)
        return np.where(found, pos, -1)

    def vertex_edge_count(self, mask):
        """Per-vertex count of the edges selected by ``mask`` ((E,) bool); returns (V,) int64."""
        e = self.edges[mask]
        return np.bincount(e.ravel(), minlength=self.n_vertices)

    def rings(self):
        """Cyclically ordered one-rings (counter-clockwise seen from the front side).

        Returns
        -------
        ring : (V, R) int64 array
            ``ring[v, :n[v]]`` are the neighbours of ``v`` in counter-clockwise
            order; for a boundary vertex ``ring[v, 0]`` and ``ring[v, n[v] - 1]``
            are its two boundary neighbours, with the faces between consecutive
            entries. Padding is ``-1``.
        n : (V,) int64 array
            Number of neighbours (the valence).

        Raises
        ------
        UsdFaceError
            For a vertex whose faces form more than one fan (a non-manifold vertex).
        """
        faces, V = self.faces, self.n_vertices
        F = len(faces)
        corner_vertex = faces.ravel()
        k = np.tile(np.arange(3), F)
        fid = np.repeat(np.arange(F), 3)
        nxt = faces[fid, (k + 1) % 3]
        prv = faces[fid, (k + 2) % 3]
        # rotating counter-clockwise about v: the next corner owns half-edge (v, prv)
        rot = self.twin[3 * fid + (k + 2) % 3]
        n_faces = np.bincount(corner_vertex, minlength=V)
        # start corners: the one whose outgoing half-edge is on the boundary, else any
        start = np.full(V, -1, np.int64)
        start[corner_vertex[::-1]] = np.arange(3 * F)[::-1]  # the first corner of each vertex
        bstart = np.flatnonzero(self.twin < 0)
        n_bstart = np.bincount(corner_vertex[bstart], minlength=V)
        bad = np.flatnonzero(n_bstart > 1)
        if len(bad):
            raise UsdFaceError(
                f"vertex {bad[0]} is non-manifold: its faces form {n_bstart[bad[0]]} separate fans "
                f"({len(bad)} such vertices); split it into one vertex per fan")
        start[corner_vertex[bstart]] = bstart
        R = int(n_faces.max()) + 1 if F else 1
        ring = np.full((V, R), -1, np.int64)
        cur = start.copy()
        alive = cur >= 0
        visited = np.zeros(V, np.int64)
        for i in range(R - 1):  # loop over ring positions (bounded by the maximum valence)
            idx = np.flatnonzero(alive)
            ring[idx, i] = nxt[cur[idx]]
            visited[idx] += 1
            last = cur.copy()
            step = np.where(alive, rot[np.maximum(cur, 0)], -1)
            ended = alive & ((step < 0) | (step == start))
            # a boundary fan ends with the previous neighbour of its last corner
            bend = np.flatnonzero(alive & (step < 0))
            ring[bend, i + 1] = prv[last[bend]]
            alive = alive & ~ended
            cur = step
            if not alive.any():
                break
        bad = np.flatnonzero(visited != n_faces)
        if len(bad):
            raise UsdFaceError(
                f"vertex {bad[0]} is non-manifold: its faces form more than one fan "
                f"({len(bad)} such vertices); split it into one vertex per fan")
        n = n_faces + self.boundary_vertex.astype(np.int64)
        return ring, n


def build_topology(faces, n_vertices, check_fans=True):
    """Validate a triangle mesh and build its adjacency tables.

    Parameters
    ----------
    faces : (F, 3) int array
        Triangles, consistently oriented.
    n_vertices : int
        Number of vertices (indices must lie in ``[0, n_vertices)``).
    check_fans : bool, optional
        Also reject interior vertices whose faces form several closed fans
        (a connected-components pass; refined levels of a valid mesh skip it).

    Returns
    -------
    Topology

    Raises
    ------
    UsdFaceError
        For non-triangle faces, indices out of range, degenerate faces,
        non-manifold edges or vertices, and inconsistent orientation.
    """
    # over 80 lines, kept whole: one pass building the half-edge arrays, each step indexing the last's
    try:
        arr = np.asarray(faces)
    except ValueError:
        arr = np.asarray(faces, dtype=object)
    if arr.dtype == object or arr.ndim != 2 or arr.shape[1] != 3:
        if arr.dtype == object or arr.ndim == 1:
            sizes = [len(f) for f in faces]
            bad = next((i for i, s in enumerate(sizes) if s != 3), 0)
            raise UsdFaceError(
                f"face {bad} has {sizes[bad]} vertices; Loop subdivision needs triangles "
                f"(triangulate the mesh first)")
        raise UsdFaceError(
            f"faces have shape {arr.shape}, expected (F, 3): Loop subdivision needs triangles "
            f"(triangulate the mesh first)")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise UsdFaceError(f"face indices must be integers, got {arr.dtype}")
    faces = arr.astype(np.int64)
    V = int(n_vertices)
    if faces.size:
        bad = np.flatnonzero(((faces < 0) | (faces >= V)).any(axis=1))
        if len(bad):
            f = bad[0]
            raise UsdFaceError(
                f"face {f} {faces[f].tolist()} has a vertex index out of range [0, {V})")
        bad = np.flatnonzero((faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2])
                             | (faces[:, 2] == faces[:, 0]))
        if len(bad):
            raise UsdFaceError(f"face {bad[0]} {faces[bad[0]].tolist()} repeats a vertex (degenerate face)")
    F = len(faces)
    half = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    e, face_edges = edges(faces) if F else (np.zeros((0, 2), np.int64), np.zeros((0, 3), np.int64))
    counts = np.bincount(face_edges.ravel(), minlength=len(e))
    bad = np.flatnonzero(counts > 2)
    if len(bad):
        a, b = e[bad[0]]
        raise UsdFaceError(
            f"edge ({a}, {b}) is shared by {counts[bad[0]]} faces (non-manifold edge; "
            f"{len(bad)} such edges); each edge may have at most two faces")
    # the two half-edges of an interior edge are twins; they must run opposite ways
    order = np.argsort(face_edges.ravel(), kind="stable")
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    inner = np.flatnonzero(counts == 2)
    h0, h1 = order[first[inner]], order[first[inner] + 1]
    same = np.flatnonzero(half[h0, 0] == half[h1, 0])
    if len(same):
        g0, g1 = h0[same[0]], h1[same[0]]
        a, b = half[g0]
        raise UsdFaceError(
            f"faces {g0 // 3} and {g1 // 3} both traverse edge {a}->{b}: inconsistent orientation "
            f"(flip one of them so that neighbouring faces wind the same way)")
    twin = np.full(3 * F, -1, np.int64)
    twin[h0], twin[h1] = h1, h0
    boundary = counts == 1
    valence = np.bincount(e.ravel(), minlength=V)
    boundary_vertex = np.zeros(V, bool)
    boundary_vertex[e[boundary].ravel()] = True
    b_count = np.bincount(e[boundary].ravel(), minlength=V)
    bad = np.flatnonzero(b_count > 2)
    if len(bad):
        raise UsdFaceError(
            f"vertex {bad[0]} is non-manifold: it is on {b_count[bad[0]]} boundary edges "
            f"({len(bad)} such vertices); its faces form separate fans, split it into one vertex per fan")
    if check_fans and F:
        k = np.tile(np.arange(3), F)
        rot = twin[3 * np.repeat(np.arange(F), 3) + (k + 2) % 3]
        ok = rot >= 0
        graph = sp.coo_matrix((np.ones(ok.sum()), (np.flatnonzero(ok), rot[ok])), shape=(3 * F, 3 * F))
        _, labels = connected_components(graph, directed=False)
        pairs = np.unique(faces.ravel() * (3 * F) + labels)
        n_fans = np.bincount(pairs // (3 * F), minlength=V)
        bad = np.flatnonzero(n_fans > 1)
        if len(bad):
            raise UsdFaceError(
                f"vertex {bad[0]} is non-manifold: its faces form {n_fans[bad[0]]} separate fans "
                f"({len(bad)} such vertices); split it into one vertex per fan")
    return Topology(faces=faces, n_vertices=V, edges=e, face_edges=face_edges, twin=twin,
                    boundary=boundary, valence=valence, boundary_vertex=boundary_vertex)
