"""Matching a DCC tool's re-export to usdface's meshes and finding what an edit changed (pure numpy).

Blender 5.0 (``bpy.ops.wm.usd_export``) writes every object under its own root prim, as an Xform
named after the object holding a Mesh named after the object's data
(``/root/Face/Skin/Mesh/Mesh`` for usdface's ``/Face/Skin/Mesh``), in metres and Z up with the
import's conversion (a 0.001 scale and a 90 degree turn about X) on the top Xform. It keeps the
vertex order, the faces and the face-vertex order of the meshes it imported (measured on
triangle meshes, with ``triangulate_meshes`` off). So the points of a re-exported mesh, carried
into usdface's frame, compare vertex by vertex with usdface's own. (The prims are paired, and their
frames read, by :mod:`usdface.usd.edit`.)
"""

from __future__ import annotations

import numpy as np


def transform_points(points, matrix) -> np.ndarray:
    """Points (N, 3) times a 4x4 row-vector matrix (USD's convention: p' = [p 1] M)."""
    p = np.asarray(points, np.float64)
    m = np.asarray(matrix, np.float64)
    return p @ m[:3, :3] + m[3, :3]


def transform_normals(normals, matrix) -> np.ndarray:
    """Unit normals (N, 3) under a 4x4 row-vector matrix: times the inverse transpose of its linear part."""
    lin = np.linalg.inv(np.asarray(matrix, np.float64)[:3, :3]).T
    n = np.asarray(normals, np.float64) @ lin
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def corners_to_vertices(values, corners, n_vertices: int) -> np.ndarray:
    """Per-vertex unit means (V, 3) of face-varying normals (C, 3) whose corners name vertices ``corners`` (C,)."""
    v = np.asarray(values, np.float64)
    c = np.asarray(corners, np.int64)
    out = np.stack([np.bincount(c, v[:, k], minlength=n_vertices) for k in range(v.shape[1])], axis=1)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def merge_changes(old, new, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """``old`` (N, k) with the rows where ``new`` differs by more than ``tolerance`` (max norm) replaced.

    Rows within the tolerance keep their old values bit for bit, so a re-export's rounding
    (float32 through Blender's unit conversion) is not mistaken for an edit.

    Returns
    -------
    (values (N, k) float64, changed (M,) int64 row indices)
    """
    old = np.asarray(old, np.float64)
    new = np.asarray(new, np.float64)
    changed = np.flatnonzero(np.abs(new - old).max(axis=1) > tolerance)
    values = old.copy()
    values[changed] = new[changed]
    return values, changed


def carry_to_proxy(rest, edited, proxy_rest) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The proxy's points under an edit of the render mesh: ``proxy_rest`` (P, 3) plus the render mesh's
    displacement ``edited - rest`` (V, 3) at each proxy vertex's nearest render-mesh rest vertex.

    A proxy vertex the render mesh shares (a refinement keeps the coarser vertices first, at the same
    point) moves exactly as its render vertex; the others take their nearest one's move (as the
    motion stage maps the proxy to the skin).

    Returns
    -------
    (points (P, 3) float64, moved (M,) int64 proxy vertices that moved, nearest (P,) int64)
    """
    from scipy.spatial import cKDTree

    rest = np.asarray(rest, np.float64)
    proxy_rest = np.asarray(proxy_rest, np.float64)
    nearest = cKDTree(rest).query(proxy_rest)[1].astype(np.int64)
    move = np.asarray(edited, np.float64)[nearest] - rest[nearest]
    moved = np.flatnonzero(np.any(move != 0.0, axis=1))
    points = proxy_rest.copy()
    points[moved] += move[moved]
    return points, moved, nearest


def renormal(points, faces, normals, moved) -> tuple[np.ndarray, np.ndarray]:
    """``normals`` (V, 3) with the rows of the vertices of every triangle ``faces`` (T, 3) that touches a
    ``moved`` vertex replaced by the area-weighted vertex normals of ``points`` (V, 3); the others kept.

    Returns (normals (V, 3) float64, changed (K,) int64 vertex indices).
    """
    from usdface.geometry.query import vertex_normals

    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    hit = np.zeros(len(points), bool)
    hit[np.asarray(moved, np.int64)] = True
    changed = np.unique(faces[hit[faces].any(axis=1)])
    out = np.asarray(normals, np.float64).copy()
    out[changed] = vertex_normals(points, faces)[changed]
    return out, changed
