"""Figures of a deformed take's quality, frame by frame: folds, lips through each other, lids in the eyes, jumps.

Pure functions on arrays; the motion stage reports them for every take it writes (its metrics), and the
tests and benchmarks/motion_real.py measure the deformation with them.
"""

from __future__ import annotations

import numpy as np

#: Triangles of a smaller rest area are not counted as folds (mm^2): a zero-area triangle has no side.
MIN_AREA_MM2 = 0.01


def folded(frames, rest, faces, min_area: float = MIN_AREA_MM2, turns=None) -> np.ndarray:
    """(F, T) bool: the triangles of rest area over ``min_area`` mm^2 whose normal turned by more than 90
    degrees from the rest pose's (a fold), per frame. ``frames`` (F, V, 3), ``rest`` (V, 3), ``faces`` (T, 3).

    ``turns``: the lids' rotations, a list of (rotation (3, 3): the eye's frame, its columns the eye-local axes;
    vertices (k,); theta (F, k) radians: each vertex's turn about the eye-local X axis, :func:`usdface.motion.
    lids.lid_theta`). A triangle with a turned vertex is judged against its rest normal turned with its lid (by
    its vertices' mean theta), as the whole face is judged in the head's frame: a lid closes by up to 57 degrees,
    and its margin's edge, which faces the fissure, turns with it as well as it tilts where the margin's arch
    flattens, without a fold."""
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    rest = np.asarray(rest, np.float64)
    n0 = np.cross(rest[faces[:, 1]] - rest[faces[:, 0]], rest[faces[:, 2]] - rest[faces[:, 0]])
    big = 0.5 * np.linalg.norm(n0, axis=1) > min_area
    frames = np.asarray(frames)
    lids = []
    for R, idx, theta in turns or ():
        slot = np.full(len(rest), -1, np.int64)
        slot[np.asarray(idx, np.int64)] = np.arange(len(idx))
        s = slot[faces]
        tri = np.flatnonzero((s >= 0).any(axis=1))
        if len(tri):
            lids.append((np.asarray(R, np.float64), tri, s[tri], np.asarray(theta, np.float64)))
    from usdface.geometry._frames import normal_dots

    out = np.zeros((len(frames), len(faces)), bool)
    if frames.dtype not in (np.float32, np.float64):
        frames = frames.astype(np.float64)
    dots = np.empty((min(len(frames), 256), len(faces)))
    for i in range(0, len(frames), 256):  # chunks of frames bound the (f, T) temporaries
        f = np.ascontiguousarray(frames[i:i + 256])
        d = dots[:len(f)]
        normal_dots(f, faces, n0, d)  # the whole face against its rest normals (a compiled pass per frame)
        for R, tri, s, theta in lids:  # the lids' triangles against their rest normals turned with the lid
            th = np.where(s[None] >= 0, theta[i:i + 256][:, np.maximum(s, 0)], 0.0).mean(axis=2)  # (f, k)
            loc = n0[tri] @ R  # eye-local rest normals, turned about X like the vertices (lids.rotate_lids)
            c, sn = np.cos(th), np.sin(th)
            turned = np.stack([np.broadcast_to(loc[:, 0], th.shape), c * loc[:, 1] + sn * loc[:, 2],
                               -sn * loc[:, 1] + c * loc[:, 2]], axis=-1) @ R.T  # (f, k, 3)
            g = f[:, faces[tri]].astype(np.float64)  # (f, k, 3, 3), in float64 as the compiled pass
            n = np.cross(g[:, :, 1] - g[:, :, 0], g[:, :, 2] - g[:, :, 0])
            d[:, tri] = (n * turned).sum(axis=2)
        out[i:i + 256] = (d <= 0) & big
    return out


def flipped_triangles(frames, rest, faces, min_area: float = MIN_AREA_MM2, turns=None) -> np.ndarray:
    """(F,) int: per frame, how many triangles :func:`folded`."""
    return folded(frames, rest, faces, min_area, turns).sum(axis=1)


def lip_overlap(frames, rest, lip_pairs, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """(F, P) mm, >= 0: how far each lip pair's upper vertex (``lip_pairs`` (P, 2): upper, lower) lies below its
    lower partner along ``up``, beyond where it lay at rest (the pairs coincide at rest, or nearly): how deep
    the lips passed through each other there (0: they did not)."""
    pairs = np.asarray(lip_pairs, np.int64).reshape(-1, 2)
    frames = np.asarray(frames)
    if not len(pairs):
        return np.zeros((len(frames), 0))
    up = np.asarray(up, np.float64)
    sep = (frames[:, pairs[:, 0]] - frames[:, pairs[:, 1]]) @ up
    rest_sep = (np.asarray(rest)[pairs[:, 0]] - np.asarray(rest)[pairs[:, 1]]) @ up
    return np.maximum(np.minimum(rest_sep, 0.0) - sep, 0.0)


def lips_crossed(frames, rest, lip_pairs, up=(0.0, 1.0, 0.0), tol: float = 0.1) -> np.ndarray:
    """(F,) int: per frame, the lip pairs that passed through each other by more than ``tol`` mm
    (:func:`lip_overlap`)."""
    return (lip_overlap(frames, rest, lip_pairs, up) > tol).sum(axis=1)


def inside_eyeballs(frames, vertices, eyeballs) -> np.ndarray:
    """(F,) int: per frame, how many of ``vertices`` (indices) lie inside one of ``eyeballs`` (each a pose of
    :func:`usdface.usd.eyes.read_eyeball`: globe and corneal cap, :func:`usdface.geometry.query.
    eyeball_distance_local`)."""
    from usdface.geometry.query import eyeball_distance_local as eyeball_distance

    frames = np.asarray(frames)
    out = np.zeros(len(frames), np.int64)
    for pose in eyeballs:  # two eyes
        local = (frames[:, vertices] - pose["center"]) @ pose["rotation"]
        out += (eyeball_distance(local.reshape(-1, 3), *pose["eyeball"]).reshape(local.shape[:2]) < 0).sum(axis=1)
    return out


def largest_jumps(frames, previous=None) -> np.ndarray:
    """(F - 1,) (or (F,) after ``previous`` (V, 3), the frame before): per step between consecutive frames, the
    largest distance a vertex moved (mm)."""
    frames = np.asarray(frames)
    if previous is not None:
        frames = np.concatenate([np.asarray(previous)[None], frames])
    return np.linalg.norm(np.diff(frames, axis=0), axis=2).max(axis=1)
