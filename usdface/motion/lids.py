"""Eyelid motion (Marschner et al. 2000, section 4.2): lid vertices rotate about the eye's horizontal axis.

Each skin vertex ``p`` with upper and lower lid weights ``w_u``, ``w_l`` (the eyes stage's
``primvars:lidUpper``/``lidLower``: 1 at the lid margin's apex, falling to 0 at the orbit's edge) turns
about the axis through the globe's centre ``c`` along the eye's horizontal (eye-local X) axis by

    theta(t) = w_u (upper(t) - upper_rest) + w_l (lower(t) - lower_rest),

the gaze layer's lid angles relative to the rest angles the eyes stage measured. A lid slides over the
cornea's bulge rather than through it: a rotated vertex that would end inside the eyeball (globe and
corneal cap) is pushed out along its ray from the globe's centre to the eyeball's surface plus the
tear-film gap it had at rest (capped at ``gap_mm``), which is what a lid conforming to the eye does.
"""

from __future__ import annotations

import numpy as np

from usdface.geometry.query import eyeball_radius


def rotate_lids(rest, w_upper, w_lower, center, rotation, d_upper_deg, d_lower_deg, eyeball, gap_mm=0.2):
    """Lid vertices at each frame.

    Parameters
    ----------
    rest : (N, 3) float array, head frame mm: the lid vertices at rest; or (T, N, 3), the vertices at
        each frame before the lids turn (the marker deformation's), turned frame by frame
    w_upper, w_lower : (N,) float in [0, 1]
    center : (3,), rotation : (3, 3)
        The eye's pose (columns: eye-local X, Y, Z in the head frame).
    d_upper_deg, d_lower_deg : (T,) float
        Lid angles relative to rest, degrees; positive raises the lid (an elevation about eye-local X).
    eyeball : (globe_radius, cornea_radius, cornea_offset), mm
    gap_mm : float
        The largest tear-film gap kept when a vertex is pushed out of the eyeball.

    Returns
    -------
    (T, N, 3) float64: the vertices at each frame.
    """
    R = np.asarray(rotation, np.float64)
    local = (np.asarray(rest, np.float64) - center) @ R  # (N, 3) or (T, N, 3) eye-local
    if local.ndim == 2:
        local = local[None]
    # elevation is a rotation about eye-local X taking +Z towards +Y: angle -theta in the right-handed sense
    theta = (np.radians(np.asarray(d_upper_deg))[:, None] * w_upper[None, :]
             + np.radians(np.asarray(d_lower_deg))[:, None] * w_lower[None, :])  # (T, N)
    c, s = np.cos(theta), np.sin(theta)
    y, z = local[..., 1], local[..., 2]
    moved = np.empty(theta.shape + (3,))
    moved[..., 0] = local[..., 0]
    moved[..., 1] = c * y + s * z
    moved[..., 2] = -s * y + c * z
    # no vertex inside the eyeball: push out along its ray from the centre, keeping its rest gap (<= gap_mm)
    r_rest = np.linalg.norm(local, axis=-1)
    dirs_rest = local / np.maximum(r_rest[..., None], 1e-12)
    gap = np.clip(r_rest - eyeball_radius(dirs_rest.reshape(-1, 3), *eyeball).reshape(r_rest.shape), 0.0, gap_mm)
    r = np.linalg.norm(moved, axis=2)
    dirs = moved / np.maximum(r[..., None], 1e-12)
    floor = eyeball_radius(dirs.reshape(-1, 3), *eyeball).reshape(r.shape) + gap
    moving = (w_upper + w_lower)[None, :] > 0
    scale = np.where(moving & (r < floor), floor / np.maximum(r, 1e-12), 1.0)
    moved *= scale[..., None]
    return moved @ R.T + center


SIDES = ("left", "right")


def lid_vertices(points, weights, poses) -> dict:
    """Per eye (``"left"``, ``"right"``), the indices of the vertices of ``points`` (N, 3) it turns: those with
    a lid weight (``weights``: ``lidUpper``, ``lidLower`` -> (N,)) nearer to its globe's centre than to the
    other's (``poses``: side -> :func:`usdface.usd.eyes.read_eyeball`)."""
    moving = {}
    sel = (weights["lidUpper"] > 0) | (weights["lidLower"] > 0)
    for side in SIDES:
        other = poses["right" if side == "left" else "left"]["center"]
        near = np.linalg.norm(points - poses[side]["center"], axis=1) < np.linalg.norm(points - other, axis=1)
        moving[side] = np.flatnonzero(sel & near)
    return moving


def eyeball_clearance(frames, pose) -> np.ndarray:
    """Signed distance (T, N) of the vertices ``frames`` (T, N, 3) to the eyeball of ``pose`` (globe and
    corneal cap union)."""
    from usdface.geometry.query import eyeball_distance_local

    return eyeball_distance_local((frames - pose["center"]) @ pose["rotation"], *pose["eyeball"])


def resample_angles(angles: dict, at) -> dict:
    """The lid angles (key -> (times (T,), degrees (T,))) linearly interpolated at the time codes ``at``
    (N,), held at the first or last angle outside the take: key -> (at, degrees (N,))."""
    return {k: (at, np.interp(at, times, values)) for k, (times, values) in angles.items()}


class LidRig:
    """The lid step of one mesh: which vertices each eye turns, with which weights, and the least clearance
    from the eyeball seen so far (per eye, mm, updated by :meth:`turn`).

    ``points`` (N, 3) the mesh's rest points; ``weights`` ``lidUpper``/``lidLower`` -> (N,); ``poses`` side ->
    the eyes layer's eyeball (centre, rotation, rest lid angles, eyeball sizes).
    """

    def __init__(self, points, weights, poses):
        self.weights = weights
        self.poses = poses
        self.moving = lid_vertices(points, weights, poses)
        self.lowest = {side: np.inf for side in SIDES}

    @property
    def n_vertices(self) -> int:
        return int(sum(len(v) for v in self.moving.values()))

    def turn(self, frames, base, angles, sel, gap_mm) -> None:
        """Turn the lid vertices of ``frames`` (f, N, 3) in place by the lid angles (``angles``: (side,
        ``"Upper"``/``"Lower"``) -> (times, degrees)) at ``sel`` (a slice of their samples); ``base`` is what
        the lids turn from: the rest points (N, 3) or the frames deformed by the markers (f, N, 3)."""
        for side in SIDES:
            idx = self.moving[side]
            pose = self.poses[side]
            d_up = angles[(side, "Upper")][1][sel] - pose["lid_rest"][0]
            d_lo = angles[(side, "Lower")][1][sel] - pose["lid_rest"][1]
            src = base[idx] if base.ndim == 2 else base[:, idx]
            frames[:, idx] = rotate_lids(src, self.weights["lidUpper"][idx], self.weights["lidLower"][idx],
                                         pose["center"], pose["rotation"], d_up, d_lo, pose["eyeball"], gap_mm)
            self.lowest[side] = min(self.lowest[side], float(eyeball_clearance(frames[:, idx], pose).min()))
