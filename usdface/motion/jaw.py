"""The lower jaw and the oral cavity under the capture (the mouth issue): the jaw's hinge rotation and glide
solved per frame from the deformed chin, and the cavity's wall following the lips' rim and the jaw.

The jaw turns about the temporomandibular axis (through the condyles, the mouth layer's
``usdface:jaw:condyles``) by theta and the condyles glide by s along the articular eminence (``glide``):

    p' = c + s g + R_a(theta) (p - c),

theta >= 0 opening (the chin down and back), a the axis from the right condyle to the left. Per frame, theta and s
minimise sum_i |p_i' - q_i|^2 over the chin pad's skin vertices (rest p_i, deformed q_i: where the markers put
the chin), a Gauss-Newton iteration on all frames at once in the sagittal plane (the rotation and the glide both
lie in it), projected onto the physiological range (theta in [0, 35] degrees: the maximal opening's mandibular
rotation is 30-35 degrees, Travers et al. 2000, J Oral Maxillofac Surg; s in [0, 12] mm times the face's scale,
the condyle's forward glide at maximal opening, about 10-15 mm).

The cavity's wall (:func:`cavity_weights`, :func:`move_cavity`): each vertex takes the jaw's rigid motion by
the mouth layer's share j (1 on the floor of the mouth, 0 on the palate) and, by f, its own lip's motion beyond
that of the nearest skin on its own lip's side (1 on the rim, so the rim is the skin's rim at every frame,
falling to 0 over a band behind the lips and cheeks).
"""

from __future__ import annotations

import numpy as np

#: The jaw's largest rotation and glide (degrees; mm before the face's scale).
MAX_OPEN_DEG = 35.0
MAX_GLIDE_MM = 12.0
#: The cavity's band that follows the lips' rim (mm from it).
LIP_BAND_MM = 10.0


def _sagittal(axis, glide):
    """Unit axis a, and the sagittal plane's basis (e1 along the glide made orthogonal to a, e2 = a x e1)."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    e1 = np.asarray(glide, np.float64) - a * (a @ glide)
    e1 /= np.linalg.norm(e1)
    return a, e1, np.cross(a, e1)


def solve_jaw(rest, frames, pivot, axis, glide, max_open_deg: float = MAX_OPEN_DEG, max_glide: float = MAX_GLIDE_MM,
              iterations: int = 12):
    """The jaw's rotation theta (F,) radians and glide s (F,) mm per frame, and the fit's RMS (F,) mm.

    ``rest`` (N, 3) the chin pad's rest points, ``frames`` (F, N, 3) the same points deformed (head frame),
    ``pivot`` (3,) a point of the axis, ``axis`` (3,) its direction (right condyle -> left), ``glide`` (3,) the
    condyles' glide direction. Gauss-Newton on (theta, s) for every frame at once within [0, max_open] x
    [0, max_glide] (a coordinate whose step would leave its bound stays at it and the other takes its own
    step)."""
    a, e1, e2 = _sagittal(axis, glide)
    p = (np.asarray(rest, np.float64) - pivot)
    q = (np.asarray(frames, np.float64) - pivot)
    P = np.stack([p @ e1, p @ e2], axis=-1)            # (N, 2)
    Q = np.stack([q @ e1, q @ e2], axis=-1)            # (F, N, 2)
    g = np.array([1.0, 0.0])                           # the glide in (e1, e2)
    F = len(Q)
    theta, s = np.zeros(F), np.zeros(F)
    lim = np.radians(max_open_deg)
    for _ in range(iterations):
        c, sn = np.cos(theta)[:, None], np.sin(theta)[:, None]
        # R(theta) turns e1 towards e2: (x, y) -> (c x - s y, s x + c y)
        RP = np.stack([c * P[:, 0] - sn * P[:, 1], sn * P[:, 0] + c * P[:, 1]], axis=-1)  # (F, N, 2)
        dR = np.stack([-sn * P[:, 0] - c * P[:, 1], c * P[:, 0] - sn * P[:, 1]], axis=-1)
        r = RP + s[:, None, None] * g - Q
        j_t, j_s = dR, np.broadcast_to(g, dR.shape)
        A = np.stack([np.stack([(j_t * j_t).sum((1, 2)), (j_t * j_s).sum((1, 2))], -1),
                      np.stack([(j_s * j_t).sum((1, 2)), (j_s * j_s).sum((1, 2))], -1)], -2)
        b = -np.stack([(j_t * r).sum((1, 2)), (j_s * r).sum((1, 2))], -1)
        step = np.linalg.solve(A + 1e-9 * np.eye(2), b[..., None])[..., 0]
        # an active set: a coordinate held at its bound (the step pushing it out), the other's 1-D step alone
        t_new, s_new = theta + step[:, 0], s + step[:, 1]
        t_out = ((t_new < 0) & (theta <= 0)) | ((t_new > lim) & (theta >= lim))
        s_out = ((s_new < 0) & (s <= 0)) | ((s_new > max_glide) & (s >= max_glide))
        only_s = b[:, 1] / np.maximum(A[:, 1, 1], 1e-12)
        only_t = b[:, 0] / np.maximum(A[:, 0, 0], 1e-12)
        t_new = np.where(t_out & ~s_out, theta, np.where(s_out & ~t_out, theta + only_t, t_new))
        s_new = np.where(t_out & ~s_out, s + only_s, np.where(s_out & ~t_out, s, s_new))
        theta = np.clip(np.where(t_out & s_out, theta, t_new), 0.0, lim)
        s = np.clip(np.where(t_out & s_out, s, s_new), 0.0, max_glide)
    c, sn = np.cos(theta)[:, None], np.sin(theta)[:, None]
    RP = np.stack([c * P[:, 0] - sn * P[:, 1], sn * P[:, 0] + c * P[:, 1]], axis=-1)
    out_of_plane = ((q - p) @ a)  # the axial part no rotation about a explains
    rms = np.sqrt(((RP + s[:, None, None] * g - Q) ** 2).sum(-1).mean(-1) + (out_of_plane ** 2).mean(-1))
    return theta, s, rms


def jaw_motion(theta, s, pivot, axis, glide):
    """The jaw's transforms: rotations (F, 3, 3) and translations (F, 3) with p' = R p + t (head frame), and its
    orientation quaternions (F, 4) as x, y, z, w and glide vectors (F, 3) (the Jaw Xform's ``orient:jaw`` and
    ``translate:slide``)."""
    from scipy.spatial.transform import Rotation

    a, e1, _ = _sagittal(axis, glide)
    rot = Rotation.from_rotvec(np.asarray(theta, np.float64)[:, None] * a)
    R = rot.as_matrix()
    slide = np.asarray(s, np.float64)[:, None] * e1
    t = np.asarray(pivot, np.float64) + slide - R @ np.asarray(pivot, np.float64)
    return R, t, rot.as_quat(), slide


def cavity_weights(cavity_points, rim_count: int, rim_of, rim_skin, skin_points, skin_side, scale: float = 1.0):
    """How the cavity's wall (``cavity_points`` (C, 3), its first ``rim_count`` the rim over the skin vertices
    ``rim_skin`` (R,)) follows the skin (``skin_points`` (V, 3), its mouth side codes ``skin_side`` (V,): > 0 above
    the mouth, < 0 below): each vertex's skin vertex (C,), the nearest on its own lip's side (its meridian's rim
    vertex's, ``rim_of``; either side at the corners and the apex), and f (C,) the share of that skin vertex's own
    motion it takes (1 on the rim, a smoothstep to 0 at :data:`LIP_BAND_MM` from the skin, times ``scale``). The
    wall behind the lips and cheeks moves with them; the lips' own side, because in a closed mouth the two lips'
    rim vertices coincide and a wall vertex behind the lower lip must not take the upper lip's motion."""
    from scipy.spatial import cKDTree

    from usdface.motion.deform import smoothstep

    pts = np.asarray(cavity_points, np.float64)
    skin = np.asarray(skin_points, np.float64)
    side = np.sign(np.asarray(skin_side))
    rim_skin = np.asarray(rim_skin, np.int64)
    rim_of = np.asarray(rim_of, np.int64)
    own = np.where(rim_of >= 0, side[rim_skin[np.maximum(rim_of, 0)]], 0)  # each wall vertex's lip: +1, -1, 0
    near = np.zeros(len(pts), np.int64)
    d = np.zeros(len(pts))
    for s in (1, -1, 0):  # three searches: above-the-mouth skin, below it, all of it
        sel = np.flatnonzero(own == s)
        if not len(sel):
            continue
        cand = np.flatnonzero(side != -s) if s else np.arange(len(skin))
        d[sel], k = cKDTree(skin[cand]).query(pts[sel])
        near[sel] = cand[k]
    near[:rim_count], d[:rim_count] = rim_skin, 0.0
    return near, 1.0 - smoothstep(d / (LIP_BAND_MM * scale))


def move_cavity(rest_cavity, rest_skin, frames_skin, rim_skin, near, f, j, R, t):
    """The cavity's wall at each frame (F, C, 3): each vertex takes the jaw's rigid motion by its share j (C,) (the
    mouth layer's ``jawShare``: 1 on the floor, 0 on the palate) and, by f, its skin vertex's motion beyond the
    share of the jaw's that vertex takes (``near`` (C,) into ``frames_skin`` (F, V, 3) against ``rest_skin``
    (V, 3); R (F, 3, 3), t (F, 3) the jaw's transforms):

        p(t) = p + j (J_t p - p) + f (d_skin(t) - j (J_t q - q)),

    so a lower lip riding on the jaw carries its wall rigidly, the wall behind the lips and cheeks moves as they
    do, and the rim (its first R points, over ``rim_skin`` (R,)) is the skin's rim exactly."""
    rest = np.asarray(rest_cavity, np.float64)
    q = np.asarray(rest_skin, np.float64)[near]
    R_ = np.asarray(R, np.float64)
    jawed = np.einsum("fij,cj->fci", R_, rest) + t[:, None] - rest  # (F, C, 3): the jaw's motion at each point
    q_jawed = np.einsum("fij,cj->fci", R_, q) + t[:, None] - q
    moved = np.asarray(frames_skin, np.float64)[:, near] - q
    out = rest + j[None, :, None] * jawed + f[None, :, None] * (moved - j[None, :, None] * q_jawed)
    rim_skin = np.asarray(rim_skin, np.int64)
    out[:, :len(rim_skin)] = np.asarray(frames_skin)[:, rim_skin]
    return out
