"""Boundary loops of triangle meshes (the eyes' stitch cuts and zips them; the mouth's cavity joins the skin's
mouth boundary)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from usdface.errors import UsdFaceError


def boundary_loops(faces, n_vertices):
    """Boundary loops of an oriented manifold triangle mesh, each ordered along its half-edges.

    Parameters
    ----------
    faces : (F, 3) int array
    n_vertices : int

    Returns
    -------
    list of (k,) int64 arrays
        Each loop's vertices ``v0 -> v1 -> ...`` following the boundary half-edges (the mesh on the left),
        sorted by their smallest vertex index.
    """
    faces = np.asarray(faces, np.int64)
    half = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    n = int(n_vertices)
    key = half[:, 0] * n + half[:, 1]
    rev = half[:, 1] * n + half[:, 0]
    bnd = half[~np.isin(key, rev)]
    if not len(bnd):
        return []
    if len(np.unique(bnd[:, 0])) != len(bnd):
        raise UsdFaceError("a vertex has more than one outgoing boundary edge (non-manifold boundary)")
    nxt = np.full(n, -1, np.int64)
    nxt[bnd[:, 0]] = bnd[:, 1]
    verts = bnd[:, 0]
    graph = sp.coo_matrix((np.ones(len(bnd)), (bnd[:, 0], bnd[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    lab = label[verts]
    ids, first, sizes = np.unique(lab, return_index=True, return_counts=True)
    # each loop starts at its smallest vertex (verts are in half-edge order, so take the minimum per label)
    roots = np.full(len(ids), n, np.int64)
    np.minimum.at(roots, np.searchsorted(ids, lab), verts)
    # walk all loops together, one position per round (bounded by the longest loop, like Topology.rings)
    seq = np.zeros((len(roots), int(sizes.max())), np.int64)
    cur = roots.copy()
    for i in range(seq.shape[1]):
        seq[:, i] = cur
        cur = nxt[cur]
    loops = [seq[k, :sizes[k]] for k in range(len(roots))]
    return sorted(loops, key=lambda lp: int(lp.min()))
