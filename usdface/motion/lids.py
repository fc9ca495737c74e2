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
import scipy.sparse as sp

from usdface.geometry.query import eyeball_radius


def lid_theta(w_upper, w_lower, d_upper_deg, d_lower_deg, opening=None, closing=None) -> np.ndarray:
    """(T, N) radians: each vertex's turn theta = w_u d_u + w_l d_l about its eye's horizontal axis, the weights of
    a lid opening past rest (the upper raised, d > 0; the lower lowered, d < 0) ``opening``, of one closing from
    it ``closing`` (each (w_upper, w_lower), default the eyes layer's ``w_upper``, ``w_lower`` (N,))."""
    d_up = np.radians(np.asarray(d_upper_deg, np.float64))[:, None]
    d_lo = np.radians(np.asarray(d_lower_deg, np.float64))[:, None]
    open_u, open_l = opening if opening is not None else (w_upper, w_lower)
    close_u, close_l = closing if closing is not None else (w_upper, w_lower)
    return (d_up * np.where(d_up > 0, open_u[None, :], close_u[None, :])
            + d_lo * np.where(d_lo < 0, open_l[None, :], close_l[None, :]))


def rotate_lids(rest, w_upper, w_lower, center, rotation, d_upper_deg, d_lower_deg, eyeball, gap_mm=0.2,
                opening=None, closing=None):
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
        :func:`open_weights`); without it ``w_upper``, ``w_lower`` turn an opening lid too.
    closing : (w_upper_close, w_lower_close) (N,) each, optional
        The weights of a lid closing from rest (a blink: :func:`close_weights`); without it ``w_upper``,
        ``w_lower``.

    Returns
    -------
    (T, N, 3) float64: the vertices at each frame.
    """
    R = np.asarray(rotation, np.float64)
    local = (np.asarray(rest, np.float64) - center) @ R  # (N, 3) or (T, N, 3) eye-local
    if local.ndim == 2:
        local = local[None]
    theta = lid_theta(w_upper, w_lower, d_upper_deg, d_lower_deg, opening, closing)
    open_u, open_l = opening if opening is not None else (w_upper, w_lower)
    close_u, close_l = closing if closing is not None else (w_upper, w_lower)
    # elevation is a rotation about eye-local X taking +Z towards +Y: angle -theta in the right-handed sense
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
    moving = (w_upper + w_lower + open_u + open_l + close_u + close_l)[None, :] > 0
    scale = np.where(moving & (r < floor), floor / np.maximum(r, 1e-12), 1.0)
    moved *= scale[..., None]
    return moved @ R.T + center


SIDES = ("left", "right")


#: The weights of the lids opening past rest, beside the eyes layer's (:func:`open_weights`).
OPEN = {"lidUpper": "lidUpperOpen", "lidLower": "lidLowerOpen"}


def _eye_region(points, poses, side, reach_mm):
    """One eye's pose, the ``points`` (N, 3) in its frame, and which of them its lids' weights may reach: nearer
    its centre than the other eye's, in front of it and within ``reach_mm``."""
    pose = poses[side]
    other = poses["right" if side == "left" else "left"]["center"]
    local = (points - pose["center"]) @ pose["rotation"]
    near = ((np.linalg.norm(points - pose["center"], axis=1) < np.linalg.norm(points - other, axis=1))
            & (local[:, 2] > 0) & (np.linalg.norm(local, axis=1) < reach_mm))
    return pose, local, near


def open_weights(points, weights, poses, width_deg: float, reach_mm: float = 30.0) -> dict:
    """The lid weights of a lid opening past its rest angle: ``lidUpperOpen``, ``lidLowerOpen`` -> (N,).

    A vertex turned by theta(psi) = w(psi) d about the eye's horizontal axis (psi its angle about that axis,
    eye-local atan2(y, z)) keeps its order along psi, so its triangles do not fold, while 1 + d dw/dpsi > 0.
    The eyes layer's weights fall from 1 to 0 within about 6 degrees of psi above the upper margin (the
    orbit's lid skin): a lid raised past rest by more than about 6 degrees (the gaze's 17 on the demo's take)
    compresses the skin there past zero. A lid closing (a blink) stretches it there instead (its own weights,
    :func:`close_weights`, mend the canthi).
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
        pose, local, mine = _eye_region(points, poses, side, reach_mm)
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


#: The weights of the lids closing from rest (a blink, the upper lid in downgaze), beside the eyes layer's.
CLOSE = {"lidUpper": "lidUpperClose", "lidLower": "lidLowerClose"}

#: The least stretch 1 + d dw/dpsi of the skin along psi that a lid turn may leave (:func:`close_weights`).
MIN_STRETCH = 0.25


def lid_turns(pose, params=None) -> np.ndarray:
    """The lid turns from rest that bound what the gaze layer can ask of one eye: (K, 2) degrees (upper, lower;
    positive raises), the vertices of the reachable set in each quadrant where a lid closes (the upper lowered or
    the lower raised).

    The reachable set is the margins' physical ranges (:class:`usdface.geometry.eyelids.LidParams`: the upper margin
    from -45 to +40 degrees, the lower from -55 to +10) with the lower never above the upper, taken relative to
    the eye's rest angles (``pose["lid_rest"]``). The points left out are those where no lid closes (rest, and
    one lid opening alone): a condition linear in the two turns that holds at these points and at those holds
    over each quadrant's part of the set; :func:`close_weights` leaves the latter to the opening weights."""
    from usdface.geometry.eyelids import LidParams

    params = params or LidParams()
    up, lo = (float(a) for a in pose["lid_rest"])
    (u0, u1), (l0, l1) = params.upper_range_deg, params.lower_range_deg
    # the candidates: where two of the lines u = u0, up, u1, l = l0, lo, l1 and l = u cross
    grid = [(a, b) for a in (u0, up, u1) for b in (l0, lo, l1)]
    diagonal = [(a, a) for a in (u0, up, u1, l0, lo, l1) if u0 <= a <= u1 and l0 <= a <= l1]
    out = [(a - up, b - lo) for a, b in grid + diagonal
           if b <= a + 1e-9 and (a < up or b > lo)]  # reachable, and a lid closes
    return np.unique(np.round(np.array(out, np.float64), 9), axis=0)


def _psi_gradient(local, faces):
    """dw/dpsi of a vertex map's linear interpolant on each triangle, as a linear map of the vertex values: (T, 3)
    coefficients ``c`` with dw/dpsi = sum_k c[t, k] w[faces[t, k]].

    ``local`` (N, 3): the vertices in the eye's frame, the lids turning about its X axis by psi = atan2(y, z).
    The derivative is the triangle's surface gradient of w along d/dpsi = (0, z, -y) at its centroid: a turn of
    every vertex by theta = w d is the shear psi -> psi + d w of the coordinates (x, psi, r), and the triangle
    keeps its side exactly while 1 + d grad_S w . d/dpsi > 0 (the triangle's own gradient, so that a triangle
    steep in r, at the margin where the lid wraps over the eyeball, is judged by what it does, not by its
    projection). 0 for a triangle of no area."""
    p = local[faces]  # (T, 3, 3)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])  # 2 A n_hat
    nn = (n * n).sum(axis=1)
    c = p.mean(axis=1)
    along = np.stack([np.zeros(len(c)), c[:, 2], -c[:, 1]], axis=1)  # d/dpsi at the centroid
    # grad phi_i = n x (p_k - p_j) / |n|^2 for (i, j, k) cyclic: the barycentric coordinates' surface gradients
    coef = np.stack([(np.cross(n, p[:, (i + 2) % 3] - p[:, (i + 1) % 3]) * along).sum(axis=1) for i in range(3)],
                    axis=1)
    return np.where(nn[:, None] > 0, coef / np.where(nn > 0, nn, 1.0)[:, None], 0.0)


def close_weights(points, faces, weights, poses, min_stretch: float = MIN_STRETCH, reach_mm: float = 30.0,
                  min_area: float = 0.01, rounds: int = 4) -> dict:
    """The lid weights of a lid closing from rest: ``lidUpperClose``, ``lidLowerClose`` -> (N,).

    A vertex turned by theta = w d about the eye's horizontal axis moves along psi (its angle about that axis,
    eye-local atan2(y, z)); in the coordinates (x, psi, r) the turn maps psi to psi + d_u w_u + d_l w_l, and a
    triangle keeps its side while 1 + d_u dw_u/dpsi + d_l dw_l/dpsi > 0 (:func:`_psi_gradient`; a shear along x
    changes nothing). A closing upper lid (d_u < 0) compresses the skin where w_u grows upwards, a closing lower
    lid (d_l > 0) where w_l falls upwards. The eyes layer's weights do that at the canthi, where the margin's
    weight (falling towards the canthus with the fissure's height) meets the skin beyond the canthus, which does
    not move: a blink of 25-30 degrees folds the triangles there, and a blink in downgaze (50) more.

    These weights are the eyes layer's changed as little as possible (the least L1 change weighted by vertex
    area, one linear programme per eye, HiGHS) so that on every triangle, at every turn of :func:`lid_turns`
    (the corners, where a lid closes, of all the lids can do),

        1 + d_u dw_u/dpsi + d_l dw_l/dpsi >= s,    0 <= w <= 1,

    with a closing lid's weights the unknowns and an opening lid's the opening weights (``weights``'
    ``lidUpperOpen``/``lidLowerOpen`` where given, else the eyes layer's). ``s`` starts at ``min_stretch``; a
    triangle that still folds at one of these turns or half of it (:func:`rotate_lids` and :func:`usdface.motion.
    quality.folded` against its rest normal turned with the lid; the vertices' push out of the eyeball is not in
    the criterion), unless the opening weights fold it with the closing lid held still, gets ``s`` halfway to 1,
    for up to ``rounds`` rounds. Triangles of rest area under
    ``min_area`` mm^2 are left out (their gradients are ill-conditioned, and they are not counted as folds).

    ``points`` (N, 3), ``faces`` (T, 3), ``weights`` ``lidUpper``/``lidLower`` (and optionally the opening
    weights) -> (N,), ``poses`` side -> the eyes layer's eyeball; the vertices considered per eye: nearer its
    centre than the other's, in front of it and within ``reach_mm``."""
    from scipy.optimize import linprog

    from usdface.errors import UsdFaceError
    from usdface.motion.quality import folded

    points = np.asarray(points, np.float64)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    w0 = {k: np.asarray(weights[k], np.float64) for k in CLOSE}
    out = {CLOSE[k]: w0[k].copy() for k in CLOSE}
    opened = {k: np.asarray(weights.get(OPEN[k], weights[k]), np.float64) for k in OPEN}
    e0, e1 = points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(e0, e1), axis=1)
    mass = np.bincount(faces.ravel(), np.repeat(area / 3.0, 3), minlength=len(points))  # lumped vertex areas
    for side in SIDES:
        pose, local, region = _eye_region(points, poses, side, reach_mm)
        # every triangle touching the region: its vertices there are the unknowns, the others keep their weights
        tris = np.flatnonzero((area > min_area) & region[faces].any(axis=1))
        if not len(tris) or not (region & ((w0["lidUpper"] > 0) | (w0["lidLower"] > 0))).any():
            continue
        coef = _psi_gradient(local, faces[tris])
        verts = np.flatnonzero(region)
        slot = np.full(len(points), -1, np.int64)
        slot[verts] = np.arange(len(verts))
        inv = slot[faces[tris]]
        n, t = len(verts), len(tris)
        on = inv.ravel() >= 0
        G = sp.csr_matrix((coef.ravel()[on], (np.repeat(np.arange(t), 3)[on], inv.ravel()[on])), shape=(t, n))
        g = {k: (coef * w0[k][faces[tris]]).sum(axis=1) for k in CLOSE}  # dw/dpsi of the eyes layer's
        go = {k: (coef * opened[k][faces[tris]]).sum(axis=1) for k in OPEN}  # and of the opening weights
        turns = lid_turns(pose)
        wu, wl = w0["lidUpper"][verts], w0["lidLower"][verts]
        cost = np.tile(mass[verts], 4)  # unknowns: the changes of w_u, w_l on verts as p - q: [pu, pl, qu, ql]
        bounds = np.c_[np.zeros(4 * n), np.r_[1.0 - wu, 1.0 - wl, wu, wl]]
        stretch = np.full(t, float(min_stretch))
        # the count that matters: triangles turned by more than 90 degrees against their lid's turn, at the
        # turns or half of them (over the triangles' vertices, those outside the region with their own weights)
        ring = np.union1d(faces[tris].ravel(), verts)  # a region vertex in no counted triangle too
        ring_tris = np.searchsorted(ring, faces[tris])
        both = np.r_[turns, 0.5 * turns]
        ow = (opened["lidUpper"][ring], opened["lidLower"][ring])
        at = np.searchsorted(ring, verts)

        def folds(cu, cl):
            closing = [w0[k][ring] for k in CLOSE]
            closing[0][at], closing[1][at] = cu, cl
            eyes = (w0["lidUpper"][ring], w0["lidLower"][ring])
            frames = rotate_lids(points[ring], *eyes, pose["center"], pose["rotation"], both[:, 0], both[:, 1],
                                 pose["eyeball"], opening=ow, closing=tuple(closing))
            theta = lid_theta(*eyes, both[:, 0], both[:, 1], ow, tuple(closing))
            return folded(frames, points[ring], ring_tris, min_area,
                          [(pose["rotation"], np.arange(len(ring)), theta)]).any(axis=0)

        # a triangle the opening weights fold with the closing lid held still is not the closing weights' to mend
        theirs = folds(np.zeros(n), np.zeros(n))
        cu, cl = wu, wl
        for _ in range(max(int(rounds), 1)):
            blocks, rhs = [], []
            for du, dl in np.radians(turns):
                # 1 + d_u dw_u/dpsi + d_l dw_l/dpsi >= s with the closing lids' weights w0 + change:
                # a_u G dw_u + a_l G dw_l <= 1 - s + (the opening lid's term) - a_u g_u - a_l g_l
                a_u, a_l = (-du if du < 0 else 0.0), (-dl if dl > 0 else 0.0)
                opening = (du if du > 0 else 0.0) * go["lidUpper"] + (dl if dl < 0 else 0.0) * go["lidLower"]
                Au, Al = G * a_u, G * a_l
                blocks.append(sp.hstack([Au, Al, -Au, -Al]))
                # never more than the opening lid and the fixed vertices leave: closing weights of 0 on the region
                # stay feasible (their left-hand side: the changes -w0)
                zero = -(Au @ wu + Al @ wl)
                rhs.append(np.maximum(1.0 - stretch + opening - a_u * g["lidUpper"] - a_l * g["lidLower"], zero))
            res = linprog(cost, A_ub=sp.vstack(blocks).tocsr(), b_ub=np.concatenate(rhs), bounds=bounds,
                          method="highs")
            if res.status != 0:
                raise UsdFaceError(f"the {side} lids' closing weights: the linear programme failed ({res.message})")
            d = res.x[:2 * n] - res.x[2 * n:]
            cu, cl = np.clip(wu + d[:n], 0.0, 1.0), np.clip(wl + d[n:], 0.0, 1.0)
            bad = folds(cu, cl) & ~theirs
            if not bad.any():
                break
            stretch[bad] = 0.5 * (1.0 + stretch[bad])
        out[CLOSE["lidUpper"]][verts] = cu
        out[CLOSE["lidLower"]][verts] = cl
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
        self.theta = {}  # side -> (f, k) radians: the last turn's angles of the vertices self.moving[side]

    @property
    def n_vertices(self) -> int:
        return int(sum(len(v) for v in self.moving.values()))

    def turn(self, frames, base, angles, sel, gap_mm) -> None:
        """Turn the lid vertices of ``frames`` (f, N, 3) in place by the lid angles (``angles``: (side,
        ``"Upper"``/``"Lower"``) -> (times, degrees)) at ``sel`` (a slice of their samples); ``base`` is what
        the lids turn from: the rest points (N, 3) or the frames deformed by the markers (f, N, 3)."""
        for side in SIDES:
            idx = self.moving[side]
            if not len(idx):  # no skin this eye turns
                continue
            pose = self.poses[side]
            d_up = angles[(side, "Upper")][1][sel] - pose["lid_rest"][0]
            d_lo = angles[(side, "Lower")][1][sel] - pose["lid_rest"][1]
            src = base[idx] if base.ndim == 2 else base[:, idx]
            opening, closing = (tuple(self.weights[names[k]][idx] for k in ("lidUpper", "lidLower"))
                                if names["lidUpper"] in self.weights else None for names in (OPEN, CLOSE))
            self.theta[side] = lid_theta(self.weights["lidUpper"][idx], self.weights["lidLower"][idx], d_up, d_lo,
                                         opening, closing)
            frames[:, idx] = rotate_lids(src, self.weights["lidUpper"][idx], self.weights["lidLower"][idx],
                                         pose["center"], pose["rotation"], d_up, d_lo, pose["eyeball"], gap_mm,
                                         opening, closing)
            self.lowest[side] = min(self.lowest[side], float(eyeball_clearance(frames[:, idx], pose).min()))

    def turns(self) -> list:
        """The last :meth:`turn`'s rotations, as :func:`usdface.motion.quality.folded` takes them: per eye (its frame's
        rotation (3, 3), the vertices it turns (k,), their angles (f, k) radians)."""
        return [(self.poses[side]["rotation"], self.moving[side], self.theta[side]) for side in SIDES
                if side in self.theta]
