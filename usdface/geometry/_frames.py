"""Compiled kernels over the frames of a take (numba, cached once per installation: ``cache=True``).

A take's frames share one triangulation; per frame, a pass over its triangles does in one loop what numpy does
with several (F, T, 3) temporaries (the gathers, the cross product, the scatter of each triangle's normal to its
corners). The frames are independent, so they are split over the cores. The sums are float64 whatever the
frames' type, in the triangles' order, so the result does not depend on the number of threads.
"""

import numba
import numpy as np


def compiled(fn, **options):
    """``numba.njit(fn, cache=True, **options)``, or the same uncached where numba finds no folder it can write its
    cache to (a read-only installation run by a user whose HOME is not writable, without ``NUMBA_CACHE_DIR``):
    then each process compiles the kernel once, as it would without a cache."""
    try:
        return numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return numba.njit(cache=False, **options)(fn)


def _normal(p, a, b, c):
    """(b - a) x (c - a) of the points ``p[a]``, ``p[b]``, ``p[c]`` (float64 whatever ``p``'s type)."""
    ax, ay, az = np.float64(p[a, 0]), np.float64(p[a, 1]), np.float64(p[a, 2])
    ux, uy, uz = p[b, 0] - ax, p[b, 1] - ay, p[b, 2] - az
    vx, vy, vz = p[c, 0] - ax, p[c, 1] - ay, p[c, 2] - az
    return uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx


def vertex_normals_frames(frames, faces, out):
    """out[t] = the area-weighted unit vertex normals of ``frames[t]``: for each vertex the sum over its triangles
    (a, b, c) of (b - a) x (c - a), normalised (zero where the sum is zero). frames (F, V, 3), faces (T, 3) int64,
    out (F, V, 3) float32 or float64."""
    nf, nv = frames.shape[0], frames.shape[1]
    for t in numba.prange(nf):
        acc = np.zeros((nv, 3), np.float64)
        p = frames[t]
        for k in range(faces.shape[0]):
            a, b, c = faces[k, 0], faces[k, 1], faces[k, 2]
            nx, ny, nz = _normal(p, a, b, c)
            for i in (a, b, c):
                acc[i, 0] += nx
                acc[i, 1] += ny
                acc[i, 2] += nz
        for i in range(nv):
            s = np.sqrt(acc[i, 0] ** 2 + acc[i, 1] ** 2 + acc[i, 2] ** 2)
            if s > 0.0:
                out[t, i, 0], out[t, i, 1], out[t, i, 2] = acc[i, 0] / s, acc[i, 1] / s, acc[i, 2] / s
            else:
                out[t, i, 0], out[t, i, 1], out[t, i, 2] = 0.0, 0.0, 0.0


def normal_dots(frames, faces, ref, out):
    """out[t, k] = ((b - a) x (c - a)) . ref[k] for triangle k = (a, b, c) of ``frames[t]``: the sign says whether
    the triangle still faces the way ``ref`` does. frames (F, V, 3), faces (T, 3) int64, ref (T, 3) float64,
    out (F, T) float64."""
    for t in numba.prange(frames.shape[0]):
        p = frames[t]
        for k in range(faces.shape[0]):
            nx, ny, nz = _normal(p, faces[k, 0], faces[k, 1], faces[k, 2])
            out[t, k] = nx * ref[k, 0] + ny * ref[k, 1] + nz * ref[k, 2]


_normal = compiled(_normal, inline="always")
vertex_normals_frames = compiled(vertex_normals_frames, parallel=True)
normal_dots = compiled(normal_dots, parallel=True)
