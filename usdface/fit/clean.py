"""Scan clean-up before fitting: stray fragments (hair, pieces of clothing, outliers) removed.

A range scan's triangulation falls apart where the range jumps; small pieces
away from the face (a hair clump, an isolated outlier, a strand) would pull the
fit towards surfaces that are not skin. Pieces much smaller than the largest
one are dropped.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def connected_pieces(n_points, faces):
    """Label (N,) int64 of the connected component of every point of a triangulation (isolated points alone)."""
    faces = np.asarray(faces, dtype=np.int64)
    a = faces.ravel()
    b = np.roll(faces, 1, axis=1).ravel()
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n_points, n_points))
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64)


def remove_fragments(scan, min_fraction: float = 0.05):
    """Drop the pieces of a triangulated scan with fewer than ``min_fraction`` of the largest piece's points.

    Parameters
    ----------
    scan : usdface.io.scan.Scan
    min_fraction : float

    Returns
    -------
    (Scan, int)
        The cleaned scan (faces re-indexed, a note added) and the number of points dropped.
        Point clouds (no faces) are returned unchanged.
    """
    if scan.faces is None or not len(scan.faces) or min_fraction <= 0:
        return scan, 0
    labels = connected_pieces(len(scan.points), scan.faces)
    counts = np.bincount(labels)
    keep = counts[labels] >= min_fraction * counts.max()
    dropped = int((~keep).sum())
    if not dropped:
        return scan, 0
    remap = np.cumsum(keep) - 1
    faces = remap[scan.faces[keep[scan.faces].all(axis=1)]]
    n_pieces = int((counts < min_fraction * counts.max()).sum())
    cleaned = dataclasses.replace(
        scan, points=scan.points[keep], faces=faces,
        normals=None if scan.normals is None else scan.normals[keep],
        view_dirs=None if scan.view_dirs is None else scan.view_dirs[keep],
        notes=list(scan.notes) + [f"dropped {dropped} points in {n_pieces} stray pieces smaller than "
                                  f"{100 * min_fraction:g}% of the largest"])
    return cleaned, dropped
