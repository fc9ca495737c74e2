"""The simulator's true jaw: a hinge rotation and a glide the motion simulator records per frame (the mouth issue).

MakeHuman's ``jawOpen`` target is a vertex delta with no hinge: a straight-line displacement whose jaw angle no one
knows. The true jaw replaces it with the mandible's own motion, as the motion stage models it but placed from the
simulator's own anatomy (not usdface's rule, so that a wrong hinge costs the solve what it would on a real face):

* the condyles (:func:`true_hinge`): each gonion raised by the ramus height, ``U(0.53, 0.62)`` of the bigonial width
  (condylion to gonion 50-60 mm against a bigonial width of 90-105 mm in adults: Jarabak's ramus height and
  Farkas 1994), the ramus leaning back by ``U(4, 12)`` degrees (a gonial angle of 120-130 degrees against a
  mandibular plane at 25-30 degrees) and the condyles ``U(0, 6) %`` wider apart than the gonions;
* the glide: the condyles slide forward and down along the articular eminence, inclined ``U(25, 45)`` degrees
  below the head frame's horizontal (the eminence's slope, 30-60 degrees to the Frankfort plane in adults), by
  ``g = G (theta / theta_1)^2`` with ``G ~ U(3, 7)`` mm: little while the jaw only turns, more as it opens wide
  (the rotation-then-translation of a real opening);
* the opening: ``theta = theta_1 w`` for the take's ``jawOpen`` weight w, with ``theta_1`` the angle at which the
  mandible's pogonion moves as far as MakeHuman's ``jawOpen`` moves it at 1 (37 mm on the base head);
* the skin follows the mandible by a share s in [0, 1] per control point (:func:`jaw_share`): MakeHuman's delta
  projected onto the rigid motion at ``theta_1``, so the chin and the lower lip ride on the jaw, the upper lip stays
  and the cheeks blend, as an artist painted them.

The rigid motion ``c + g e + R_a(theta) (x - c)`` is linear in ``(sin theta, 1 - cos theta, g)``
(Rodrigues: ``R v = v + sin theta (a x v) + (1 - cos theta) a x (a x v)``), so the true jaw enters the simulator's
linear model as three fields with those per-frame weights (:func:`hinge_fields`, :func:`hinge_weights`), and the
markers and the truth surface stay exact.
"""

from __future__ import annotations

import numpy as np


def true_hinge(features: dict, seed: int) -> dict:
    """The subject's temporomandibular joints (head frame: Y up, face +Z, X the subject's left), seeded per
    identity: ``condyles`` (2, 3) left then right, ``pivot`` (3,) their midpoint, ``axis`` (3,) unit right to left,
    ``glide_dir`` (3,) unit (forward and down along the eminence), ``glide_mm`` G, the glide at theta_1."""
    from usdface.simulators.motion import seeded_rng

    f = {k: np.asarray(v, np.float64) for k, v in features.items()}
    rng = seeded_rng(seed, 0x7A3)
    width = float(np.linalg.norm(f["gonion_l"] - f["gonion_r"]))
    height = rng.uniform(0.53, 0.62) * width
    lean = np.radians(rng.uniform(4.0, 12.0))
    spread = rng.uniform(0.0, 0.06) * width / 2
    up, fwd = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    cond = []
    for side, x in (("l", 1.0), ("r", -1.0)):
        cond.append(f[f"gonion_{side}"] + height * np.cos(lean) * up - height * np.sin(lean) * fwd
                    + spread * x * np.array([1.0, 0.0, 0.0]))
    cond = np.array(cond)
    slope = np.radians(rng.uniform(25.0, 45.0))
    axis = (cond[0] - cond[1]) / np.linalg.norm(cond[0] - cond[1])
    glide = np.cos(slope) * fwd - np.sin(slope) * up
    glide -= axis * (axis @ glide)
    return {"condyles": cond, "pivot": cond.mean(0), "axis": axis, "glide_dir": glide / np.linalg.norm(glide),
            "glide_mm": float(rng.uniform(3.0, 7.0))}


def rigid(points, theta, glide, hinge: dict):
    """The mandible's motion of ``points`` (N, 3) at angles ``theta`` (F,) radians and glides ``glide`` (F,) mm:
    ``c + g e + R_a(theta) (p - c)``, (F, N, 3)."""
    from scipy.spatial.transform import Rotation

    c = hinge["pivot"]
    R = Rotation.from_rotvec(np.asarray(theta, np.float64)[:, None] * hinge["axis"]).as_matrix()
    p = np.asarray(points, np.float64) - c
    return c + np.asarray(glide, np.float64)[:, None, None] * hinge["glide_dir"] + np.einsum("fij,nj->fni", R, p)


def glide_of(theta, theta_1: float, hinge: dict):
    """The condyles' glide (F,) mm at angles ``theta`` (F,): ``G (theta / theta_1)^2``."""
    return hinge["glide_mm"] * (np.asarray(theta, np.float64) / theta_1) ** 2


def opening_angle(rest_point, reach_mm: float, hinge: dict) -> float:
    """theta_1 (radians): the angle at which the mandible moves ``rest_point`` (3,) by ``reach_mm`` (its glide
    included), by bisection within 2-34 degrees."""
    lo, hi = np.radians(2.0), np.radians(34.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        moved = rigid(rest_point[None], [mid], glide_of([mid], mid, hinge), hinge)[0, 0]
        lo, hi = (mid, hi) if np.linalg.norm(moved - rest_point) < reach_mm else (lo, mid)
    return 0.5 * (lo + hi)


def jaw_share(points, delta, theta_1: float, hinge: dict) -> np.ndarray:
    """How much of the mandible's motion each point follows: (N,) in [0, 1], the least-squares share of the
    rigid displacement ``D`` at theta_1 that reproduces ``delta`` (N, 3) (MakeHuman's ``jawOpen`` at 1):
    ``clip(D . delta / |D|^2, 0, 1)`` (0 where the jaw hardly moves a point)."""
    P = np.asarray(points, np.float64)
    D = rigid(P, [theta_1], glide_of([theta_1], theta_1, hinge), hinge)[0] - P
    dd = (D * D).sum(1)
    return np.clip(np.where(dd > 1e-9, (D * np.asarray(delta, np.float64)).sum(1) / np.maximum(dd, 1e-9), 0.0),
                   0.0, 1.0)


def hinge_fields(points, share, hinge: dict) -> np.ndarray:
    """The three displacement fields (3, N, 3) whose weights :func:`hinge_weights` gives: ``s a x (p - c)``,
    ``s a x (a x (p - c))`` and ``s e`` (the rotation's two parts and the glide), for points (N, 3), share s (N,)."""
    v = np.asarray(points, np.float64) - hinge["pivot"]
    a = hinge["axis"]
    av = np.cross(a, v)
    s = np.asarray(share, np.float64)[:, None]
    return np.stack([s * av, s * np.cross(a, av), s * np.broadcast_to(hinge["glide_dir"], v.shape)])


def hinge_weights(theta, glide) -> np.ndarray:
    """The fields' weights (F, 3): ``sin theta``, ``1 - cos theta``, ``g``."""
    theta = np.asarray(theta, np.float64)
    return np.stack([np.sin(theta), 1.0 - np.cos(theta), np.asarray(glide, np.float64)], axis=1)
