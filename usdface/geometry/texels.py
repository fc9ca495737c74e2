"""The texel map of a UV chart: which surface point each texel of a texture shows.

A texture of ``size x size`` texels covers the unit square of ``primvars:st``. Texel
``(row, col)`` samples the chart at

    u = (col + ox) / size,    v = 1 - (row + oy) / size

with ``(ox, oy) = (0.5, 0.5)`` its centre (row 0 is the image's top, ``v = 1``: ``UsdUVTexture``
reads ``st = (0, 0)`` at the image's bottom-left corner). Each sample inside a UV triangle gets
that triangle's barycentric interpolation of the 3D points and of the vertex normals. Used by the
true-albedo generator (``usdface.simulators.albedo``) and by the albedo stage's reverse mapping, so
that both agree texel for texel.

Rasterisation is vectorised over triangle batches: every triangle's texel bounding box is
expanded into candidate texels (a ragged ``np.repeat``), barycentrics are computed for all of them
at once and the inside ones kept. A texel on an edge shared by two triangles goes to the later
one (in face order), deterministically.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from usdface.geometry.query import vertex_normals

#: Candidate texels per batch (bounds the working memory to a few hundred MB).
BATCH_TEXELS = 4_000_000


class TexelMap(NamedTuple):
    """What each texel of a ``size x size`` texture shows.

    positions : (size, size, 3) float64, the surface point (millimetres; 0 outside the chart)
    normals : (size, size, 3) float64, the unit interpolated vertex normal (0 outside)
    triangles : (size, size) int64, the face index (-1 outside)
    mask : (size, size) bool, inside the chart
    """

    positions: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    mask: np.ndarray


def texel_uv(size: int, offset=(0.5, 0.5)) -> np.ndarray:
    """The (size, size, 2) chart coordinates ``(u, v)`` of each texel's sample point (see the module)."""
    ox, oy = offset
    col = (np.arange(size) + ox) / size
    row = 1.0 - (np.arange(size) + oy) / size
    return np.stack(np.broadcast_arrays(col[None, :], row[:, None]), axis=-1)


def rasterise(tri_uv: np.ndarray, size: int, offset=(0.5, 0.5)) -> tuple[np.ndarray, np.ndarray]:
    """Triangle index and barycentrics of each texel sample covered by UV triangles.

    Parameters
    ----------
    tri_uv : (F, 3, 2) float array, the UV corners of each triangle
    size : int, texels per side
    offset : (ox, oy), the sample point inside each texel in texel units ((0.5, 0.5) = the centre)

    Returns
    -------
    triangles : (size, size) int64, -1 where no triangle covers the sample
    bary : (size, size, 3) float64, barycentric weights of the triangle's corners (0 outside)
    """
    tri_uv = np.asarray(tri_uv, np.float64).reshape(-1, 3, 2)
    ox, oy = offset
    # Texel-space corners: x = u * size - ox (a column index), y = (1 - v) * size - oy (a row index).
    x = tri_uv[..., 0] * size - ox
    y = (1.0 - tri_uv[..., 1]) * size - oy
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    x0 = np.clip(np.ceil(x.min(axis=1)), 0, size).astype(np.int64)
    x1 = np.clip(np.floor(x.max(axis=1)), -1, size - 1).astype(np.int64)
    y0 = np.clip(np.ceil(y.min(axis=1)), 0, size).astype(np.int64)
    y1 = np.clip(np.floor(y.max(axis=1)), -1, size - 1).astype(np.int64)
    w = np.maximum(x1 - x0 + 1, 0)
    h = np.maximum(y1 - y0 + 1, 0)
    n = w * h
    n[np.abs(area2) < 1e-12] = 0  # degenerate in UV: covers nothing
    triangles = np.full(size * size, -1, np.int64)
    bary = np.zeros((size * size, 3))
    ends = np.cumsum(n)
    start = 0
    while start < len(n):
        # The batch: triangles start..stop whose candidates fit BATCH_TEXELS (at least one triangle).
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + BATCH_TEXELS, side="right")), start + 1)
        idx = np.arange(start, stop)
        counts = n[idx]
        total = int(counts.sum())
        start = stop
        if total == 0:
            continue
        t = np.repeat(idx, counts)
        local = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        px = x0[t] + local % w[t]
        py = y0[t] + local // w[t]
        # Barycentrics of (px, py) in triangle t (edge functions over twice the signed area).
        ax, ay, bx, by, cx, cy = x[t, 0], y[t, 0], x[t, 1], y[t, 1], x[t, 2], y[t, 2]
        l1 = ((px - ax) * (cy - ay) - (cx - ax) * (py - ay)) / area2[t]
        l2 = ((bx - ax) * (py - ay) - (px - ax) * (by - ay)) / area2[t]
        l0 = 1.0 - l1 - l2
        eps = -1e-9
        inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
        pix = py[inside] * size + px[inside]
        # Later triangles win on shared edges: numpy's fancy assignment keeps the last write.
        triangles[pix] = t[inside]
        bary[pix] = np.clip(np.stack([l0[inside], l1[inside], l2[inside]], axis=1), 0.0, 1.0)
    return triangles.reshape(size, size), bary.reshape(size, size, 3)


def texel_positions(uv, uv_indices, points, faces, size: int, offset=(0.5, 0.5), normals=None) -> TexelMap:
    """The surface point, normal and triangle each texel of a UV chart shows (:class:`TexelMap`).

    Parameters
    ----------
    uv : (N, 2) float array, ``primvars:st`` values
    uv_indices : (F, 3) int array (face-varying index of each corner into ``uv``), or None when
        ``uv`` is per vertex (N = V)
    points : (V, 3) float array, millimetres
    faces : (F, 3) int array
    size : int, texels per side
    offset : the sample point inside each texel, in texel units (centre by default; the albedo
        stage jitters it to supersample a texel's footprint)
    normals : (V, 3) float array, optional vertex normals (default: area-weighted ones of the mesh)

    Returns
    -------
    TexelMap (positions, normals, triangles, mask), each (size, size, ...)
    """
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    corners = faces if uv_indices is None else np.asarray(uv_indices, np.int64).reshape(-1, 3)
    tri, bary = rasterise(uv[corners], size, offset)
    mask = tri >= 0
    vn = vertex_normals(points, faces) if normals is None else np.asarray(normals, np.float64).reshape(-1, 3)
    positions = np.zeros((size, size, 3))
    nrm = np.zeros((size, size, 3))
    f = faces[tri[mask]]  # (M, 3) vertex indices of each covered texel's triangle
    b = bary[mask][..., None]
    positions[mask] = (points[f] * b).sum(axis=1)
    n = (vn[f] * b).sum(axis=1)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    nrm[mask] = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    return TexelMap(positions, nrm, tri, mask)
