"""Retargeting marker motion between faces (issue 11; the paper's section 7.1 names it as future work).

A marker's displacement on the source face is carried to the target in the local surface frame of its
sample point: with B_s, B_t (3, 3) the frames at the corresponding sample points (columns: the
triangle's two edge vectors and its unit normal times the square root of twice its area, so the frame
scales with the surface, :func:`surface_frames`),

    d_t = B_t B_s^-1 d_s,

exact for a similarity between the faces (it reduces to s R d_s) and, between faces of different
proportions, stretching a displacement with the surface it lies on. The baseline is plain similarity
scaling d_t = s R d_s (:func:`retarget_similarity`).

In the motion stage (issue 23) the frame at a sample is not one triangle's (the fitted meshes' triangles
carry their own shear, which the per-triangle frames passed into the motion: measured worse than similarity,
RESULTS.md "motion_eval.py") but the local linear map between the two faces around it, :func:`local_maps`:
the least-squares J_j taking the source's surface patch of radius rho about the sample (its points and its
normal) onto the target's corresponding patch, d_t = J_j d_s. J_j is s R for a similarity between the faces
(the triangle frames' property) and follows the faces' local proportions (a longer chin, a wider mouth) on a
scale the markers resolve, not the mesh's. The correspondence between the faces is their shared topology: every
fitted face has the base mesh's, and the eyes stage's stitch keeps each face vertex's index in the geometry
layer as ``primvars:fromFace`` (:func:`face_ids`, :func:`correspondence`).
"""

from __future__ import annotations

import numpy as np


def surface_frames(V, F, triangles):
    """Local frames (S, 3, 3) at the triangles ``triangles`` (S,) of the mesh (V (N, 3), F (T, 3)):
    columns e1 = v1 - v0, e2 = v2 - v0, n |e1 x e2|^(1/2) / |n| (the unit normal scaled like a length)."""
    tri = np.asarray(F, np.int64)[np.asarray(triangles, np.int64)]
    V = np.asarray(V, np.float64)
    e1 = V[tri[:, 1]] - V[tri[:, 0]]
    e2 = V[tri[:, 2]] - V[tri[:, 0]]
    n = np.cross(e1, e2)
    area2 = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / area2 * np.sqrt(area2)
    return np.stack([e1, e2, n], axis=2)


def retarget(displacements, source_frames, target_frames):
    """Displacements on the target: d_t = B_t B_s^-1 d_s per sample.

    Parameters
    ----------
    displacements : (F, S, 3) sample displacements on the source (NaN gaps stay NaN)
    source_frames, target_frames : (S, 3, 3) local frames at corresponding sample points (columns the
        basis vectors, e.g. :func:`surface_frames` on two faces of the same topology)

    Returns (F, S, 3) float64.
    """
    Bs = np.asarray(source_frames, np.float64)
    Bt = np.asarray(target_frames, np.float64)
    M = Bt @ np.linalg.inv(Bs)  # (S, 3, 3)
    return np.einsum("sij,fsj->fsi", M, np.asarray(displacements, np.float64))


def retarget_similarity(displacements, s, R=None):
    """The baseline: d_t = s R d_s (R the similarity's rotation, identity if None); (F, S, 3)."""
    d = np.asarray(displacements, np.float64)
    return s * (d if R is None else d @ np.asarray(R, np.float64).T)


def face_ids(primvars: dict, n: int) -> np.ndarray:
    """Each vertex's index in the fitted face's shared topology (V,) int64: the stitched skin's ``fromFace``
    primvar (-1 for the eyes stage's own orbit vertices), or 0..n-1 for an unstitched fitted mesh."""
    ids = primvars.get("fromFace")
    if ids is None:
        return np.arange(n, dtype=np.int64)
    return np.rint(np.asarray(ids, np.float64)).astype(np.int64)


def correspondence(source_ids, target_ids) -> np.ndarray:
    """(V_s,) int64: the target vertex of each source vertex with the same shared-topology index
    (:func:`face_ids`), -1 where the target has none (an orbit vertex, a vertex the stitch cut on either face)."""
    s = np.asarray(source_ids, np.int64)
    t = np.asarray(target_ids, np.int64)
    size = int(max(s.max(initial=-1), t.max(initial=-1))) + 1
    lookup = np.full(size, -1, np.int64)
    ok = t >= 0
    lookup[t[ok]] = np.flatnonzero(ok)
    out = np.full(len(s), -1, np.int64)
    out[s >= 0] = lookup[s[s >= 0]]
    return out


def local_maps(source_points, source_normals, target_points, target_normals, at, radius: float,
               neighbours: int = 1024, fallback=None) -> np.ndarray:
    """The local linear maps J (S, 3, 3) from the source face to the target face at the source points ``at``.

    ``source_points`` (P, 3) and ``target_points`` (P, 3) are corresponding vertices of the two faces (row k of
    one is row k of the other), ``source_normals``, ``target_normals`` (P, 3) their unit normals. About each
    point of ``at`` (S, 3) the patch of source vertices within ``radius`` mm (at most ``neighbours``, Gaussian
    weights w_i = exp(-(d_i / (radius / 2))^2)) and its image on the target give

        J = argmin sum_i w_i |J x_i - y_i|^2 + W |J h_s n_s - h_t n_t|^2,

    x_i, y_i the patch points about their weighted centroids, n_s, n_t the patches' mean normals, h_s, h_t the
    patches' RMS radii and W = sum_i w_i: the normal rows fix J along the normal, which a nearly flat patch
    leaves open, and scale it by the patches' size ratio. Exactly s R when the target is s R (source) + t.
    A patch too small or too flat to fix J (fewer than three points off one line within the radius: the
    least-squares matrix's condition number over 1e6) takes ``fallback`` (3, 3) (e.g. the similarity between
    the faces; the identity if None).
    """
    from scipy.spatial import cKDTree

    Xs = np.asarray(source_points, np.float64)
    Xt = np.asarray(target_points, np.float64)
    at = np.asarray(at, np.float64).reshape(-1, 3)
    k = int(min(neighbours, len(Xs)))
    dist, nb = cKDTree(Xs).query(at, k=k)
    dist, nb = dist.reshape(len(at), k), nb.reshape(len(at), k)
    w = np.where(dist <= radius, np.exp(-(dist / (0.5 * radius)) ** 2), 0.0)
    w[:, 0] = np.maximum(w[:, 0], 1e-12)  # at least the nearest vertex
    wsum = w.sum(axis=1)
    ws = w / wsum[:, None]
    x = Xs[nb] - np.einsum("sk,skj->sj", ws, Xs[nb])[:, None]
    y = Xt[nb] - np.einsum("sk,skj->sj", ws, Xt[nb])[:, None]
    ns = np.einsum("sk,skj->sj", ws, np.asarray(source_normals, np.float64)[nb])
    nt = np.einsum("sk,skj->sj", ws, np.asarray(target_normals, np.float64)[nb])
    ns /= np.maximum(np.linalg.norm(ns, axis=1, keepdims=True), 1e-12)
    nt /= np.maximum(np.linalg.norm(nt, axis=1, keepdims=True), 1e-12)
    hs = np.sqrt(np.einsum("sk,sk->s", ws, (x ** 2).sum(axis=2)))
    ht = np.sqrt(np.einsum("sk,sk->s", ws, (y ** 2).sum(axis=2)))
    a, b = hs[:, None] * ns, ht[:, None] * nt
    Sxx = np.einsum("sk,ski,skj->sij", ws, x, x) + np.einsum("si,sj->sij", a, a)
    Syx = np.einsum("sk,ski,skj->sij", ws, y, x) + np.einsum("si,sj->sij", b, a)
    ok = np.linalg.cond(Sxx) < 1e6
    out = np.broadcast_to(np.eye(3) if fallback is None else np.asarray(fallback, np.float64), Sxx.shape).copy()
    out[ok] = Syx[ok] @ np.linalg.inv(Sxx[ok])
    return out


def apply_maps(maps, displacements) -> np.ndarray:
    """d_t = J_j d_s: ``maps`` (S, 3, 3), ``displacements`` (F, S, 3) (NaN gaps stay NaN); (F, S, 3) float64."""
    return np.einsum("sij,fsj->fsi", np.asarray(maps, np.float64), np.asarray(displacements, np.float64))
