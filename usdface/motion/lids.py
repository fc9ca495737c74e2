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


def rotate_lids(rest, w_upper, w_lower, center, rotation, d_upper_deg, d_lower_deg, eyeball, gap_mm=0.2,
                opening=None):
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
    opening : (w_upper_open, w_lower_open) (N,) each, optional
        The weights of a lid opening past its rest angle (the upper lid raised, the lower lowered:
        :func:`open_weights`); ``w_upper``, ``w_lower`` turn a lid closing from it (a blink).

    Returns
    -------
    (T, N, 3) float64: the vertices at each frame.
    """
    R = np.asarray(rotation, np.float64)
    local = (np.asarray(rest, np.float64) - center) @ R  # (N, 3) or (T, N, 3) eye-local
    if local.ndim == 2:
        local = local[None]
    # elevation is a rotation about eye-local X taking +Z towards +Y: angle -theta in the right-handed sense
    d_up = np.radians(np.asarray(d_upper_deg, np.float64))[:, None]
    d_lo = np.radians(np.asarray(d_lower_deg, np.float64))[:, None]
    if opening is None:
        theta = d_up * w_upper[None, :] + d_lo * w_lower[None, :]  # (T, N)
    else:  # the upper lid opens upwards (d > 0), the lower downwards (d < 0)
        theta = (d_up * np.where(d_up > 0, opening[0][None, :], w_upper[None, :])
                 + d_lo * np.where(d_lo < 0, opening[1][None, :], w_lower[None, :]))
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
    moving = (w_upper + w_lower + (0.0 if opening is None else opening[0] + opening[1]))[None, :] > 0
    scale = np.where(moving & (r < floor), floor / np.maximum(r, 1e-12), 1.0)
    moved *= scale[..., None]
    return moved @ R.T + center


SIDES = ("left", "right")


#: The weights of the lids opening past rest, beside the eyes layer's (:func:`open_weights`).
OPEN = {"lidUpper": "lidUpperOpen", "lidLower": "lidLowerOpen"}


def open_weights(points, weights, poses, width_deg: float, reach_mm: float = 30.0) -> dict:
    """The lid weights of a lid opening past its rest angle: ``lidUpperOpen``, ``lidLowerOpen`` -> (N,).

    A vertex turned by theta(psi) = w(psi) d about the eye's horizontal axis (psi its angle about that axis,
    eye-local atan2(y, z)) keeps its order along psi, so its triangles do not fold, while 1 + d dw/dpsi > 0.
    The eyes layer's weights fall from 1 to 0 within about 6 degrees of psi above the upper margin (the
    orbit's lid skin): a lid raised past rest by more than about 6 degrees (the gaze's 17 on the demo's take)
    compresses the skin there past zero. A lid closing (a blink) stretches it instead, so its weights stay.
    Opening, each lid's weight is a smooth function of (x, psi) reaching onto the face beyond its margin:

        g = m(x) (1 - smoothstep((psi - psi_m(x)) / width)) f,    w_open = w + (max(w, g) - w) b(psi),

    ``m(x)``, ``psi_m(x)`` the lid's largest weight and the angle where it starts to fall, per 2 mm of the
    eye-local x (interpolated; m falling to 0 over 8 mm past the lid's ends), ``f`` a smooth fade to 0 at
    ``reach_mm`` from the eye's centre and at its plane, ``b`` a smoothstep from 0 at 3 degrees short of
    psi_m to 1 at 3 beyond: the eyes layer's weight at the margin and the canthi (where it meets the other
    lid's vertices, which keep theirs), the wide fall-off beyond. The smoothstep's steepest slope is
    1.5 / width, so the lid opens by up to width / 1.5 without a fold (40 degrees: 26.7). ``points`` (N, 3),
    ``weights`` ``lidUpper``/``lidLower`` -> (N,), ``poses`` side -> the eyes layer's eyeball."""
    from usdface.motion.deform import smoothstep

    out = {OPEN[k]: np.array(weights[k], np.float64) for k in OPEN}
    if width_deg <= 0:
        return out
    width = np.radians(width_deg)
    for side in SIDES:
        pose = poses[side]
        other = poses["right" if side == "left" else "left"]["center"]
        local = (points - pose["center"]) @ pose["rotation"]
        mine = ((np.linalg.norm(points - pose["center"], axis=1) < np.linalg.norm(points - other, axis=1))
                & (local[:, 2] > 0) & (np.linalg.norm(local, axis=1) < reach_mm))
        x, psi = local[:, 0], np.arctan2(local[:, 1], local[:, 2])
        for key, sign in (("lidUpper", 1.0), ("lidLower", -1.0)):  # the upper lid opens towards +psi
            w = np.asarray(weights[key], np.float64)
            lid = np.flatnonzero(mine & (w > 0))
            if not len(lid):
                continue
            edges = np.arange(x[lid].min(), max(x[lid].max(), x[lid].min() + 1e-6) + 2.0, 2.0)  # >= 2 edges
            b = np.clip(np.searchsorted(edges, x[lid], side="right") - 1, 0, len(edges) - 2)
            m = np.zeros(len(edges) - 1)
            np.maximum.at(m, b, w[lid])
            top = np.full(len(m), -np.inf)  # the plateau's far end, along the opening direction
            plateau = w[lid] >= m[b] - 0.02
            np.maximum.at(top, b[plateau], sign * psi[lid][plateau])
            ok = np.isfinite(top) & (m > 0)
            centres = 0.5 * (edges[:-1] + edges[1:])[ok]
            # m falls to 0 over 8 mm past the lid's ends (a step there would shear the skin at the canthi)
            m_x = np.interp(x, np.r_[centres[0] - 8.0, centres, centres[-1] + 8.0], np.r_[0.0, m[ok], 0.0],
                            left=0.0, right=0.0)
            psi_m = sign * np.interp(x, centres, top[ok])
            t = np.clip(sign * (psi - psi_m) / width, 0.0, 1.0)
            # and fades out smoothly towards the region's own limits (the reach, the plane of the eye's centre)
            fade = smoothstep((reach_mm - np.linalg.norm(local, axis=1)) / 10.0) * smoothstep(local[:, 2] / 5.0)
            g = m_x * (1.0 - smoothstep(t)) * fade  # m_x on the lid's side of psi_m, falling beyond it
            # the eyes layer's own weight up to 3 degrees short of psi_m (the margin, the canthi: continuous with
            # the other lid there), blended into max(w, g) over 6 degrees about psi_m
            blend = smoothstep((sign * (psi - psi_m) + np.radians(3.0)) / np.radians(6.0))
            other_lid = np.asarray(weights["lidLower" if key == "lidUpper" else "lidUpper"], np.float64) > 0
            region = mine & ~other_lid  # never onto the other lid
            wide = w + (np.maximum(w, g) - w) * blend
            out[OPEN[key]][region] = wide[region]
    return out


def lid_vertices(points, weights, poses) -> dict:
    """Per eye (``"left"``, ``"right"``), the indices of the vertices of ``points`` (N, 3) it turns: those with
    a lid weight (``weights``: ``lidUpper``, ``lidLower`` -> (N,)) nearer to its globe's centre than to the
    other's (``poses``: side -> :func:`usdface.usd.eyes.read_eyeball`)."""
    moving = {}
    sel = np.zeros(len(points), bool)
    for w in weights.values():  # the eyes layer's weights, and the opening ones where given
        sel |= np.asarray(w) > 0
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
            opening = (tuple(self.weights[OPEN[k]][idx] for k in ("lidUpper", "lidLower"))
                       if OPEN["lidUpper"] in self.weights else None)
            frames[:, idx] = rotate_lids(src, self.weights["lidUpper"][idx], self.weights["lidLower"][idx],
                                         pose["center"], pose["rotation"], d_up, d_lo, pose["eyeball"], gap_mm,
                                         opening)
            self.lowest[side] = min(self.lowest[side], float(eyeball_clearance(frames[:, idx], pose).min()))
