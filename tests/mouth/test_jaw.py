"""The jaw under the capture (usdface.motion.jaw): its hinge rotation and glide recovered from a moved chin, the
physiological range kept, and the cavity's wall (CavityWall) following the lips' rim exactly and the jaw below
the mouth line, without folding and without passing into what it holds."""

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


def _bag(rings=16, R=48):
    """A cavity in model.cavity's layout: a rim loop (the upper lip's arc above z's axis, the lower's below, meeting
    at the corners) and rings on a box-like region behind it, closing at an apex; head frame, the mouth 60 mm below
    the eyes. Returns (points, faces, rim count, jaw share)."""
    from usdface.mouth import model

    a = np.linspace(0.0, 2 * np.pi, R, endpoint=False)
    rim = np.c_[22.0 * np.cos(a), 4.0 * np.sin(a), 2.0 - 0.01 * (22.0 * np.cos(a)) ** 2]
    ul = np.sign(np.round(np.sin(a), 9))
    shape = model.CavityShape(np.array([0.0, -4.0, -20.0]), np.array([30.0, 22.0, 26.0]),
                              (-1.0, -0.01, 0.0, 22.0, -0.02, -0.02), np.array([0.0, -4.0, -12.0]))
    pts, faces = model.cavity(rim, ul, shape, rings)
    phi = model.rim_sides(rim, ul)
    share = model.jaw_share(phi, rings)
    return pts + [0.0, -60.0, 20.0], faces, R, share


def _folds(frames, rest, faces):
    from usdface.motion import quality

    return quality.flipped_triangles(np.asarray(frames), rest, faces)


def test_the_wall_follows_its_rim_harmonically_and_the_jaw():
    """At rest the wall is the rest; the rim is the skin's rim exactly; beyond WALL_DEPTH_MM of the rim the floor
    rides the jaw rigidly and the palate stays; the cheeks between turn without folding as the jaw opens 20
    degrees; a lip's rim rising 14 mm (a broad smile), which folded the nearest-skin band the stage had before,
    folds nothing."""
    pts, faces, R_n, j = _bag()
    wall = jaw.CavityWall(pts, faces, R_n, j, np.zeros((0, 3)), np.zeros((0, 3)))
    eye = np.eye(3)[None]
    np.testing.assert_array_equal(wall.at(pts[None, :R_n], eye, np.zeros((1, 3)))[0], pts)
    # the jaw opens 20 degrees; the lower lip's rim rides on it (by the share of its middle: the corners stretch),
    # the upper stays
    Rm, t, _, _ = jaw.jaw_motion(np.radians([20.0]), np.array([2.0]), PIVOT + [0.0, 0.0, -30.0], AXIS, GLIDE)
    ride = np.clip(-(pts[:R_n, 1] + 60.0) / 4.0, 0.0, 1.0)[:, None]
    rim = (pts[:R_n] + ride * (pts[:R_n] @ Rm[0].T + t[0] - pts[:R_n]))[None]
    out = wall.at(rim, Rm, t)[0]
    np.testing.assert_array_equal(out[:R_n], rim[0])
    far = wall.fixed.copy()
    far[:R_n] = False
    assert far.sum() > 50
    np.testing.assert_allclose(out[far], pts[far] + j[far, None] * (pts[far] @ Rm[0].T + t[0] - pts[far]),
                               atol=1e-9)
    assert _folds(out[None], pts, faces)[0] == 0
    # a wall that all rides the jaw, its rim too, moves rigidly with it (a rotation is not harmonic on a curved
    # wall: the field must not carry it)
    whole = jaw.CavityWall(pts, faces, R_n, np.ones(len(pts)), np.zeros((0, 3)), np.zeros((0, 3)))
    rigid = pts @ Rm[0].T + t[0]
    np.testing.assert_allclose(whole.at(rigid[None, :R_n], Rm, t)[0], rigid, atol=1e-6)
    # the upper lip's middle rises 14 mm (and comes 4 mm forward): the rings behind it make way, none folds
    smile = pts[None, :R_n].copy()
    mid = (pts[:R_n, 1] > -60.0) & (np.abs(pts[:R_n, 0]) < 12.0)
    smile[0, mid] += [0.0, 14.0, 4.0] * np.cos(pts[:R_n][mid, 0] / 12.0 * np.pi / 2)[:, None] ** 2
    out = wall.at(smile, eye, np.zeros((1, 3)))[0]
    np.testing.assert_array_equal(out[:R_n], smile[0])
    assert _folds(out[None], pts, faces)[0] == 0
    assert np.abs(out[R_n:] - pts[R_n:]).max() > 5.0  # the rings behind the lip went with it


def test_behind_a_closed_mouth_each_lip_keeps_its_own_wall():
    """In a closed mouth the two lips' rim vertices coincide: the wall behind the lower lip follows the lower lip
    (the mesh's own connectivity, not whichever rim vertex is nearest), and the upper lip's wall stays."""
    pts, faces, R_n, j = _bag()
    closed = pts.copy()
    closed[:R_n, 1] = -60.0  # the two lips' rims on one line
    wall = jaw.CavityWall(closed, faces, R_n, np.zeros(len(closed)), np.zeros((0, 3)), np.zeros((0, 3)))
    lower = np.flatnonzero(pts[:R_n, 1] < -60.0 - 1e-9)
    rim = closed[None, :R_n].copy()
    rim[0, lower, 1] -= 8.0  # the lower lip drops 8 mm
    out = wall.at(rim, np.eye(3)[None], np.zeros((1, 3)))[0]
    ring1 = np.arange(R_n, 2 * R_n)
    behind_lower = ring1[np.isin(np.arange(R_n), lower)]
    behind_upper = ring1[(pts[:R_n, 1] > -60.0 + 1e-9) & (np.abs(pts[:R_n, 0]) < 12.0)]  # the upper lip's middle
    drop = out[behind_lower, 1] - closed[behind_lower, 1]
    print("ring 1 behind the lower lip moved", drop.round(2), "behind the upper",
          (out[behind_upper, 1] - closed[behind_upper, 1]).round(2))
    assert (drop < -0.35 * 8.0).all() and np.median(drop) < -0.5 * 8.0
    assert (np.abs(out[behind_upper, 1] - closed[behind_upper, 1]) < 0.1 * 8.0).all()


def test_the_wall_keeps_out_of_what_it_holds():
    """The jaw glides 3 mm forward with the lips closed: its front teeth come up behind the lower lip, and the wall
    there, which the harmonic field holds to the still rim, comes nearer them than the mouth's clearance. Kept: every
    wall vertex past the rim has its room from their hull, and nothing folds; the rest is never pushed."""
    from scipy.spatial import ConvexHull

    from usdface.mouth.model import CLEARANCE_MM

    assert jaw.WALL_ROOM_MM == CLEARANCE_MM  # the motion stage keeps the mouth stage's room
    pts, faces, R_n, j = _bag()
    rng = np.random.default_rng(3)
    d = rng.normal(size=(400, 3))
    teeth = d / np.linalg.norm(d, axis=1, keepdims=True) * [14.0, 3.0, 3.0] + [0.0, -66.0, 12.0]  # behind the lip
    E = ConvexHull(teeth).equations
    eye, t = np.eye(3)[None], np.array([[0.0, 0.0, 3.0]])

    def depth(p, shift):
        return ((p[R_n:] - shift) @ E[:, :3].T + E[:, 3]).max(axis=1)

    depth0 = depth(pts, 0.0)
    assert depth0.min() > CLEARANCE_MM  # the wall holds them with room at rest
    wall = jaw.CavityWall(pts, faces, R_n, j, np.zeros((0, 3)), teeth)
    assert np.array_equal(wall.at(pts[None, :R_n], eye, np.zeros((1, 3)))[0], pts) and wall.pushed == 0
    free = jaw.CavityWall(pts, faces, R_n, j, np.zeros((0, 3)), np.zeros((0, 3))).at(pts[None, :R_n], eye, t)[0]
    assert depth(free, t[0]).min() < CLEARANCE_MM - 0.5  # unkept, the wall comes up against them
    out = wall.at(pts[None, :R_n], eye, t)[0]
    assert wall.pushed > 0 and depth(out, t[0]).min() >= CLEARANCE_MM - 1e-6
    assert _folds(out[None], pts, faces)[0] == 0
