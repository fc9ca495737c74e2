"""The lids opening past rest (usdface.motion.lids.open_weights): the eyes layer's lid weights fall from 1 to 0
within about 6 degrees above the margin, so a lid raised by more folds the skin there; the opening weights
reach onto the face smoothly enough for the whole range, and a closing lid (a blink) keeps the eyes layer's."""

import numpy as np

from usdface.motion import quality
from usdface.motion.lids import open_weights, rotate_lids

EYEBALL = (12.0, 7.8, 5.3)


def _lid(n_x=31, n_psi=61):
    """Skin on a cylinder of radius 15 mm about the eye's horizontal axis (eye-local X) above the upper margin:
    psi (the angle about X) from 10 to 70 degrees; the eyes layer's upper-lid weight 1 up to psi 16, a
    smoothstep to 0 at 22, times a lateral profile falling towards the canthi (x = +-15 mm)."""
    x = np.linspace(-15.0, 15.0, n_x)
    psi = np.radians(np.linspace(10.0, 70.0, n_psi))
    X, P = np.meshgrid(x, psi)
    pts = np.c_[X.ravel(), 15.0 * np.sin(P.ravel()), 15.0 * np.cos(P.ravel())]
    i = np.arange(n_psi - 1)[:, None] * n_x + np.arange(n_x - 1)[None, :]
    a = i.ravel()
    faces = np.r_[np.c_[a, a + 1, a + n_x], np.c_[a + 1, a + n_x + 1, a + n_x]]
    t = np.clip((np.degrees(P.ravel()) - 16.0) / 6.0, 0.0, 1.0)
    lateral = np.cos(0.5 * np.pi * X.ravel() / 16.0) ** 0.5
    w = (1.0 - t * t * (3 - 2 * t)) * lateral
    poses = {"left": {"center": np.zeros(3), "rotation": np.eye(3), "lid_rest": (12.0, -21.0), "eyeball": EYEBALL},
             "right": {"center": np.array([-65.0, 0.0, 0.0]), "rotation": np.eye(3), "lid_rest": (12.0, -21.0),
                       "eyeball": EYEBALL}}
    return pts, faces, {"lidUpper": w, "lidLower": np.zeros_like(w)}, poses


def test_a_lid_raised_25_degrees_folds_the_eyes_layers_weights_but_not_the_opening_ones():
    pts, faces, w, poses = _lid()
    wide = open_weights(pts, w, poses, 40.0)
    up = np.array([25.0])
    zero = np.zeros(1)
    as_is = rotate_lids(pts, w["lidUpper"], w["lidLower"], np.zeros(3), np.eye(3), up, zero, EYEBALL)
    opened = rotate_lids(pts, w["lidUpper"], w["lidLower"], np.zeros(3), np.eye(3), up, zero, EYEBALL,
                         opening=(wide["lidUpperOpen"], wide["lidLowerOpen"]))
    assert quality.flipped_triangles(as_is, pts, faces)[0] > 100  # 25 degrees over a 6 degree fall-off
    assert quality.flipped_triangles(opened, pts, faces)[0] == 0
    # the margin still opens fully, the weight falls smoothly onto the face (the criterion 1 + d dw/dpsi > 0
    # with d = 25 degrees holds everywhere, by finite differences along psi), and never below the eyes layer's
    W = wide["lidUpperOpen"].reshape(61, 31)
    psi = np.radians(np.linspace(10.0, 70.0, 61))
    assert np.allclose(W[0], w["lidUpper"].reshape(61, 31)[0], atol=1e-9)
    assert (1.0 + np.radians(25.0) * np.diff(W, axis=0) / np.diff(psi)[:, None]).min() > 0.0
    assert (W >= w["lidUpper"].reshape(61, 31) - 1e-12).all() and W[-1].max() < 0.05
    # closing (a blink) turns by the eyes layer's weights, exactly as without the opening weights
    down = np.array([-30.0])
    a = rotate_lids(pts, w["lidUpper"], w["lidLower"], np.zeros(3), np.eye(3), down, zero, EYEBALL)
    b = rotate_lids(pts, w["lidUpper"], w["lidLower"], np.zeros(3), np.eye(3), down, zero, EYEBALL,
                    opening=(wide["lidUpperOpen"], wide["lidLowerOpen"]))
    np.testing.assert_array_equal(a, b)
    # no widening asked: the eyes layer's weights
    same = open_weights(pts, w, poses, 0.0)
    np.testing.assert_array_equal(same["lidUpperOpen"], w["lidUpper"])
