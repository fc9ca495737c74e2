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

The cavity's wall (:func:`cavity_weights`): each vertex follows its nearest rim vertex's displacement by f (1 on
the rim, so the rim is the skin's rim at every frame, falling to 0 over the lips' band), and the rest of its
motion is the jaw's by j (1 below the mouth line, where the floor of the mouth rides on the jaw; 0 above, the
palate rigid with the head).
"""

from __future__ import annotations

import numpy as np

#: The jaw's largest rotation and glide (degrees; mm before the face's scale).
MAX_OPEN_DEG = 35.0
MAX_GLIDE_MM = 12.0
#: The cavity's band that follows the lips' rim (mm from it) and how the floor's share of the jaw rises below the
#: mouth line (mm).
LIP_BAND_MM = 10.0
FLOOR_BAND_MM = 8.0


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


def cavity_weights(cavity_points, rim_count: int, rim_of, frame_up, scale: float = 1.0):
    """How the cavity's wall (``cavity_points`` (C, 3), its first ``rim_count`` the rim) follows: each vertex's rim
    vertex (C,) (``rim_of``: its meridian's, the rim vertex whose lip it lies behind; the nearest for -1), f (C,)
    the share of that rim vertex's displacement it takes (1 on the rim, a smoothstep to 0 at :data:`LIP_BAND_MM`
    from it, times ``scale``) and j (C,) the share of the jaw's motion in the rest (a smoothstep from 0 at the
    mouth line, the rim's mean height along ``frame_up``, to 1 :data:`FLOOR_BAND_MM` below it). The meridian,
    not the nearest rim vertex: in a closed mouth the two lips' rim vertices coincide, and a wall vertex behind
    the lower lip must not take the upper lip's motion."""
    from scipy.spatial import cKDTree

    from usdface.motion.deform import smoothstep

    pts = np.asarray(cavity_points, np.float64)
    rim = pts[:rim_count]
    near = np.asarray(rim_of, np.int64).copy()
    near[:rim_count] = np.arange(rim_count)
    lost = near < 0
    if lost.any():
        near[lost] = cKDTree(rim).query(pts[lost])[1]
    d = np.linalg.norm(pts - rim[near], axis=1)
    f = 1.0 - smoothstep(d / (LIP_BAND_MM * scale))
    up = np.asarray(frame_up, np.float64)
    height = (pts - rim.mean(axis=0)) @ up
    j = smoothstep(-height / (FLOOR_BAND_MM * scale))
    return near, f, j


def move_cavity(rest_cavity, rest_skin_rim, frames_rim, near, f, j, R, t):
    """The cavity's wall at each frame (F, C, 3): its rest points plus f times its rim vertex's displacement
    (``frames_rim`` (F, R, 3) against ``rest_skin_rim`` (R, 3)) plus (1 - f) j times the jaw's (R (F, 3, 3),
    t (F, 3)); the rim itself exactly the skin's rim."""
    rest = np.asarray(rest_cavity, np.float64)
    lip = np.asarray(frames_rim, np.float64)[:, near] - np.asarray(rest_skin_rim, np.float64)[near]
    jawed = np.einsum("fij,cj->fci", R, rest) + t[:, None] - rest
    out = rest + f[:, None] * lip + ((1.0 - f) * j)[:, None] * jawed
    out[:, :len(rest_skin_rim)] = frames_rim
    return out
