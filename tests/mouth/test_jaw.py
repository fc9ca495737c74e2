"""The jaw under the capture (usdface.motion.jaw): its hinge rotation and glide recovered from a moved chin, the
physiological range kept, and the cavity following the lips' rim exactly and the jaw below the mouth line."""

from __future__ import annotations

import numpy as np
import pytest

from usdface.motion import jaw

PIVOT = np.array([0.0, -20.0, -47.0])
AXIS = np.array([1.0, 0.0, 0.0])  # right condyle -> left
GLIDE = np.array([0.0, -np.sin(np.radians(35.0)), np.cos(np.radians(35.0))])


def _chin(rng, n=60):
    """A chin pad: points about 85 mm below and 65 mm in front of the condyles' axis."""
    return np.array([0.0, -86.0, 21.0]) + rng.normal(scale=[6.0, 4.0, 2.0], size=(n, 3))


def test_a_hinge_rotation_and_glide_are_recovered_from_the_chin():
    rng = np.random.default_rng(4)
    rest = _chin(rng)
    theta = np.radians(np.array([0.0, 5.0, 12.0, 20.0, 31.0]))
    s = np.array([0.0, 0.5, 2.0, 4.0, 8.0])
    R, t, quat, slide = jaw.jaw_motion(theta, s, PIVOT, AXIS, GLIDE)
    frames = np.einsum("fij,nj->fni", R, rest) + t[:, None]
    # the transform: c + s g + R (p - c), the chin down and back as the jaw opens
    np.testing.assert_allclose(frames[:, 0], PIVOT + s[:, None] * GLIDE + (rest[0] - PIVOT) @ R.transpose(0, 2, 1),
                               atol=1e-9)
    assert (np.diff(frames[:, :, 1].mean(axis=1)) < 0).all()
    noisy = frames + rng.normal(scale=0.2, size=frames.shape)  # the markers' noise on the skin
    got_t, got_s, rms = jaw.solve_jaw(rest, noisy, PIVOT, AXIS, GLIDE)
    print("degrees", np.degrees(got_t).round(3), "glide", got_s.round(3), "rms", rms.round(3))
    np.testing.assert_allclose(np.degrees(got_t), np.degrees(theta), atol=0.15)
    np.testing.assert_allclose(got_s, s, atol=0.25)
    assert rms.max() < 0.45  # the noise's (0.2 mm per axis: 0.35 mm)
    # the Xform's quaternion turns about the axis by theta
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(Rotation.from_quat(quat).as_rotvec(), theta[:, None] * AXIS, atol=1e-12)
    np.testing.assert_allclose(slide, s[:, None] * GLIDE, atol=1e-12)


def test_the_range_is_kept_when_the_chin_asks_for_more():
    """A chin that asks for a closing past rest, an opening past the range or a backward glide: the solve keeps the
    range and is the bounded least-squares optimum there (scipy's trust-region reflective solver as the
    independent reference)."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(5)
    rest = _chin(rng)
    theta = np.radians(np.array([-6.0, 50.0, 40.0, 10.0]))
    s = np.array([3.0, 0.0, 5.0, -2.0])
    a, e1, _ = jaw._sagittal(AXIS, GLIDE)
    Rm, t, _, _ = jaw.jaw_motion(theta, np.zeros(4), PIVOT, AXIS, GLIDE)
    frames = np.einsum("fij,nj->fni", Rm, rest) + t[:, None] + s[:, None, None] * e1
    got_t, got_s, rms = jaw.solve_jaw(rest, frames, PIVOT, AXIS, GLIDE)
    assert got_t[0] == 0.0 and got_t[1] == pytest.approx(np.radians(jaw.MAX_OPEN_DEG))
    assert (got_s >= 0).all() and (got_s <= jaw.MAX_GLIDE_MM).all() and got_s[3] == 0.0
    lim = np.radians(jaw.MAX_OPEN_DEG)
    for k in range(4):
        def residual(x, k=k):
            Rk, tk, _, _ = jaw.jaw_motion(x[:1], x[1:], PIVOT, AXIS, GLIDE)
            return (rest @ Rk[0].T + tk[0] - frames[k]).ravel()

        ref = least_squares(residual, [0.1, 1.0], bounds=([0.0, 0.0], [lim, jaw.MAX_GLIDE_MM]), xtol=1e-12,
                            ftol=1e-12).x
        assert abs(got_t[k] - ref[0]) < 2e-4 and abs(got_s[k] - ref[1]) < 2e-3, (k, got_t[k], got_s[k], ref)


def test_the_cavity_follows_its_rim_and_the_jaw():
    """The rim is the skin's rim exactly; far from the lips the floor (jaw share 1) rides the jaw rigidly and the
    palate (share 0) stays with the head; a lower lip riding on the jaw carries its band with it rigidly."""
    rng = np.random.default_rng(6)
    R_n = 20
    rim = np.c_[np.linspace(-20, 20, R_n), np.zeros(R_n), np.zeros(R_n)] + [0.0, -63.0, 31.0]
    deep = rng.uniform([-25, -90, -10], [25, -40, 20], size=(200, 3))
    cav = np.r_[rim, deep]
    near, f = jaw.cavity_weights(cav, R_n, np.full(len(cav), -1), np.arange(R_n), rim, np.zeros(R_n))
    assert (f[:R_n] == 1).all() and (near[:R_n] == np.arange(R_n)).all()
    far = np.linalg.norm(deep[:, None] - rim[None], axis=2).min(axis=1) > jaw.LIP_BAND_MM
    assert (f[R_n:][far] == 0).all() and (f[R_n:][~far] > 0).all()
    j = np.r_[np.zeros(R_n), (deep[:, 1] < -63.0).astype(float)]  # the floor rides the jaw, the palate does not
    theta, s = np.radians([10.0]), np.array([1.0])
    Rm, t, _, _ = jaw.jaw_motion(theta, s, PIVOT, AXIS, GLIDE)
    moved_rim = rim[None] + np.array([0.0, -3.0, 0.5])
    out = jaw.move_cavity(cav, rim, moved_rim, np.arange(R_n), near, f, j, Rm, t)
    np.testing.assert_array_equal(out[0, :R_n], moved_rim[0])  # the rim is the skin's rim, exactly
    floor = np.flatnonzero(far & (j[R_n:] == 1)) + R_n
    np.testing.assert_allclose(out[0, floor], cav[floor] @ Rm[0].T + t[0], atol=1e-9)  # the floor rides the jaw
    palate = np.flatnonzero(far & (j[R_n:] == 0)) + R_n
    np.testing.assert_allclose(out[0, palate], cav[palate], atol=1e-12)  # the palate stays with the head
    # a lip that rides the jaw: its band (share 1) moves rigidly with it, however far the jaw opens
    band = np.flatnonzero(~far & (j[R_n:] == 1)) + R_n
    theta = np.radians([30.0])
    Rm, t, _, _ = jaw.jaw_motion(theta, np.zeros(1), PIVOT, AXIS, GLIDE)
    riding = (rim @ Rm[0].T + t[0])[None]
    out = jaw.move_cavity(cav, rim, riding, np.arange(R_n), near, f, np.where(np.arange(len(cav)) < R_n, 1.0, j), Rm, t)
    np.testing.assert_allclose(out[0, band], cav[band] @ Rm[0].T + t[0], atol=1e-9)


def test_behind_a_closed_mouth_each_lip_keeps_its_own_wall():
    """In a closed mouth the two lips' rim vertices coincide: a wall vertex behind the lower lip follows the lower
    lip (its meridian, rimOf), not whichever rim vertex is nearest."""
    x = np.linspace(-20, 20, 11)
    upper = np.c_[x, np.zeros(11), np.zeros(11)]
    rim = np.r_[upper, upper[::-1][1:-1]]  # the loop: the upper lip, then the lower back along the same points
    R_n = len(rim)
    lower = np.arange(11, R_n)
    wall = rim[lower] + [0.0, -3.0, -2.0]  # a ring behind the lower lip, 3.6 mm from it
    cav = np.r_[rim, wall]
    rim_of = np.r_[np.arange(R_n), lower]
    side = np.r_[np.ones(11), -np.ones(R_n - 11)]  # the loop's first arc is the upper lip, the rest the lower
    near, f = jaw.cavity_weights(cav, R_n, rim_of, np.arange(R_n), rim, side)
    np.testing.assert_array_equal(side[near[R_n:]], -1)  # each wall vertex follows the lower lip's skin
    j = np.zeros(len(cav))
    moved = rim.copy()
    moved[lower] += [0.0, -8.0, 0.0]  # the lower lip drops 8 mm, the upper stays
    Rm, t, _, _ = jaw.jaw_motion(np.zeros(1), np.zeros(1), PIVOT, AXIS, GLIDE)
    out = jaw.move_cavity(cav, rim, moved[None], np.arange(R_n), near, f, j, Rm, t)[0]
    assert (out[R_n:, 1] - wall[:, 1] < -0.5 * 8.0).all()  # the wall behind the lower lip went down with it
