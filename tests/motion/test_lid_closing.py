"""The lids closing from rest (usdface.motion.lids.close_weights): where the eyes layer's upper-lid weight grows
upwards faster than a closing turn can stretch (at the canthi, the skin beyond the canthus does not move while
the margin beside it does), a blink folds the skin; the closing weights are the least change that keeps every
triangle's stretch along psi at least MIN_STRETCH over the lids' whole range, and a fold is judged against the
rest normal turned with its lid (usdface.motion.quality.folded's ``turns``)."""

import numpy as np
import pytest

from usdface.motion import quality
from usdface.motion.lids import MIN_STRETCH, close_weights, lid_theta, lid_turns, open_weights, rotate_lids

EYEBALL = (12.0, 7.8, 5.3)
REST = (12.0, -21.0)
N_X, N_PSI = 31, 91


def _canthus():
    """Skin on a cylinder of radius 15 mm about the eye's horizontal axis (eye-local X), psi from -30 to 60
    degrees, with the palpebral fissure cut out (|x| < 10 mm, psi -20 to 8.5: the margin at its top). An
    upper-lid weight of 1 from the margin to psi 16, falling to 0 at 22, times a lateral profile falling towards
    x = +-15 mm; beyond the canthi (|x| > 10, blended over 9-11) the weight rises from 0 at psi 7 to 1 at 10 (3
    degrees: the skin beside and below the canthus, which the eyes layer leaves still). No lower-lid weight; the
    right eye is far away."""
    x = np.linspace(-15.0, 15.0, N_X)
    psi = np.radians(np.linspace(-30.0, 60.0, N_PSI))
    X, P = np.meshgrid(x, psi)
    pts = np.c_[X.ravel(), 15.0 * np.sin(P.ravel()), 15.0 * np.cos(P.ravel())]
    i = np.arange(N_PSI - 1)[:, None] * N_X + np.arange(N_X - 1)[None, :]
    a = i.ravel()
    faces = np.r_[np.c_[a, a + 1, a + N_X], np.c_[a + 1, a + N_X + 1, a + N_X]]
    c = pts[faces].mean(axis=1)
    c_deg = np.degrees(np.arctan2(c[:, 1], c[:, 2]))
    faces = faces[~((np.abs(c[:, 0]) < 10.0) & (c_deg > -20.0) & (c_deg < 8.5))]
    deg = np.degrees(P.ravel())
    smooth = lambda t: (lambda u: u * u * (3 - 2 * u))(np.clip(t, 0.0, 1.0))  # noqa: E731
    rise = smooth((deg - 7.0) / 3.0)
    beyond = smooth((np.abs(X.ravel()) - 9.0) / 2.0)
    lateral = np.cos(0.5 * np.pi * X.ravel() / 16.0) ** 0.5
    w = (1.0 - beyond * (1.0 - rise)) * (1.0 - smooth((deg - 16.0) / 6.0)) * lateral
    w[deg <= -20.0] = 0.0  # the lower lid's skin, from the fissure's lower margin down
    poses = {"left": {"center": np.zeros(3), "rotation": np.eye(3), "lid_rest": REST, "eyeball": EYEBALL},
             "right": {"center": np.array([-65.0, 0.0, 0.0]), "rotation": np.eye(3), "lid_rest": REST,
                       "eyeball": EYEBALL}}
    return pts, faces, {"lidUpper": w, "lidLower": np.zeros_like(w)}, poses


@pytest.fixture(scope="module")
def canthus():
    pts, faces, w, poses = _canthus()
    w.update(open_weights(pts, w, poses, 40.0))
    return pts, faces, w, poses, close_weights(pts, faces, w, poses)


def _turned(pts, w, closing, d_up, d_lo):
    """The patch at the lid turns (d_up, d_lo) (T,) degrees, and the turns as quality.folded takes them."""
    opening = (w["lidUpperOpen"], w["lidLowerOpen"])
    frames = rotate_lids(pts, w["lidUpper"], w["lidLower"], np.zeros(3), np.eye(3), d_up, d_lo, EYEBALL,
                         opening=opening, closing=closing)
    theta = lid_theta(w["lidUpper"], w["lidLower"], d_up, d_lo, opening, closing)
    return frames, [(np.eye(3), np.arange(len(pts)), theta)]


def test_the_turns_bound_the_lids_range():
    """The vertices of the reachable (upper, lower) set where a lid closes, from LidParams' ranges: the upper
    margin from -45 to +40, the lower from -55 to +10, the lower never above the upper."""
    t = lid_turns({"lid_rest": REST})
    want = {(-57.0, -34.0), (-57.0, -24.0), (-33.0, 0.0), (-2.0, 31.0), (0.0, 31.0), (28.0, 31.0)}
    assert {tuple(map(float, r)) for r in t} == want
    up, lo = REST[0] + t[:, 0], REST[1] + t[:, 1]
    assert (lo <= up + 1e-9).all() and ((t[:, 0] < 0) | (t[:, 1] > 0)).all()


def test_a_blink_folds_the_eyes_layers_weights_but_not_the_closing_ones(canthus):
    pts, faces, w, poses, c = canthus
    closing = (c["lidUpperClose"], c["lidLowerClose"])
    blink = np.array([-30.0]), np.zeros(1)
    frames, turns = _turned(pts, w, None, *blink)
    assert quality.flipped_triangles(frames, pts, faces, turns=turns)[0] > 50  # 30 degrees over a 3 degree rise
    # every closing the lids can make: the range's corners, half of them and a sweep of the upper lid alone
    t = lid_turns(poses["left"])
    sweep = np.c_[-np.linspace(0.0, 33.0, 34), np.zeros(34)]
    d = np.r_[t, 0.5 * t, sweep]
    frames, turns = _turned(pts, w, closing, d[:, 0], d[:, 1])
    folds = quality.flipped_triangles(frames, pts, faces, turns=turns)
    # the upper lid raised 28 degrees (the range's top) folds the opening weights of width 40 (made for up to
    # 26.7), the closing lid or not: the closing weights add nothing there
    still = np.zeros(len(pts))
    frames, turns = _turned(pts, w, (still, still), d[:, 0], d[:, 1])
    opening_alone = quality.flipped_triangles(frames, pts, faces, turns=turns)
    assert (d[opening_alone > 0, 0] > 26.7).all()
    assert (folds == np.where(d[:, 0] > 26.7, opening_alone, 0)).all()
    # the criterion itself, by finite differences along psi: 1 + D dw/dpsi >= MIN_STRETCH for the largest
    # upper closing D (57 degrees), up to the grid's linear interpolation
    W = c["lidUpperClose"].reshape(N_PSI, N_X)
    psi = np.radians(np.linspace(-30.0, 60.0, N_PSI))
    stretch = 1.0 - np.radians(-t[:, 0].min()) * np.diff(W, axis=0) / np.diff(psi)[:, None]
    edges = np.sort(np.r_[faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)
    up = edges[edges[:, 1] - edges[:, 0] == N_X, 0]  # the skin's edges along psi (none across the fissure)
    assert stretch.ravel()[up].min() >= MIN_STRETCH - 1e-3  # the grid's differences, not the centroid's gradient


def test_the_closing_weights_change_only_where_a_closing_would_fold(canthus):
    pts, faces, w, poses, c = canthus
    W0, W = w["lidUpper"].reshape(N_PSI, N_X), c["lidUpperClose"].reshape(N_PSI, N_X)
    deg = np.linspace(-30.0, 60.0, N_PSI)
    x = np.linspace(-15.0, 15.0, N_X)
    assert ((W >= 0) & (W <= 1)).all()
    changed = np.abs(W - W0) > 1e-6
    # the margin's middle, above the fissure, closes fully: unchanged, and so is the skin above the lid, where
    # the weight falls upwards (a closing stretches it) and below the fissure
    assert not changed[:, np.abs(x) < 6.0].any()
    assert not changed[deg >= 20.0].any() and not changed[deg <= -20.0][:, np.abs(x) < 9.0].any()
    # beyond the canthi the 3 degree rise is spread over at least (1 - 0.25) / 57 degrees per degree: from
    # psi 10 down to -30 the closing weight rises by no more than 0.75 x 40 / 57.2 = 0.52
    assert changed[:, np.abs(x) >= 11.0].any(axis=0).all()
    assert (W[deg == 10.0] - W[deg == -30.0])[0, np.abs(x) >= 11.0].max() <= 0.75 * 40.0 / 57.24 + 1e-3
    assert c["lidLowerClose"].max() == 0.0  # nothing asked of the lower lid
    print(f"changed {int(changed.sum())} of {changed.size} weights, by at most {np.abs(W - W0).max():.3f}")


def test_the_opening_lids_and_the_rest_pose_are_untouched(canthus):
    pts, faces, w, poses, c = canthus
    closing = (c["lidUpperClose"], c["lidLowerClose"])
    up = np.array([25.0]), np.zeros(1)
    a, _ = _turned(pts, w, None, *up)
    b, _ = _turned(pts, w, closing, *up)
    np.testing.assert_array_equal(a, b)
    rest, _ = _turned(pts, w, closing, np.zeros(1), np.zeros(1))
    np.testing.assert_allclose(rest[0], pts, atol=1e-12)


def test_a_fold_is_judged_in_its_lids_turn():
    """A patch turned rigidly by 100 degrees about the eye's axis has no fold in its lid's frame (every
    triangle's normal turned by 100 against the head's frame); a patch mirrored in x folds in
    both."""
    pts, faces, w, poses = _canthus()
    n = len(pts)
    theta = np.full((1, n), np.radians(100.0))
    frames = rotate_lids(pts, np.ones(n), np.zeros(n), np.zeros(3), np.eye(3), np.array([100.0]), np.zeros(1),
                         (1.0, 0.5, 0.0))  # an eyeball too small to push anything
    turns = [(np.eye(3), np.arange(n), theta)]
    assert quality.flipped_triangles(frames, pts, faces)[0] == len(faces)
    assert quality.flipped_triangles(frames, pts, faces, turns=turns)[0] == 0
    mirrored = pts * np.array([-1.0, 1.0, 1.0])  # x -> -x: every triangle reversed in place
    assert quality.flipped_triangles(mirrored[None], pts, faces, turns=[(np.eye(3), np.arange(n),
                                                                         np.zeros((1, n)))])[0] == len(faces)


def test_a_turned_mirror_still_folds_and_the_rig_reports_its_turns(canthus):
    """A fold is not hidden by the lid's frame: the mirrored patch turned by the lid is still counted in full; and
    LidRig.turns() hands the stage's Watch the angles rotate_lids used (its count equals the one from them)."""
    from usdface.motion.lids import CLOSE, OPEN, LidRig
    from usdface.motion.stage import Watch

    pts, faces, w, poses, c = canthus
    n = len(pts)
    theta = np.full((1, n), np.radians(40.0))
    turned = rotate_lids(pts * np.array([-1.0, 1.0, 1.0]), np.ones(n), np.zeros(n), np.zeros(3), np.eye(3),
                         np.array([40.0]), np.zeros(1), (1.0, 0.5, 0.0))
    assert quality.flipped_triangles(turned, pts, faces, turns=[(np.eye(3), np.arange(n), theta)])[0] == len(faces)
    weights = {**{k: w[k] for k in ("lidUpper", "lidLower")}, **{OPEN[k]: w[OPEN[k]] for k in OPEN},
               **{CLOSE[k]: c[CLOSE[k]] for k in CLOSE}}
    rig = LidRig(pts, weights, poses)
    times = np.arange(3.0)
    angles = {("left", "Upper"): (times, REST[0] + np.array([0.0, -30.0, 20.0])),
              ("left", "Lower"): (times, REST[1] + np.zeros(3)),
              ("right", "Upper"): (times, np.full(3, REST[0])), ("right", "Lower"): (times, np.full(3, REST[1]))}
    frames = np.broadcast_to(pts, (3,) + pts.shape).copy()
    rig.turn(frames, pts, angles, slice(0, 3), 0.2)
    (R, idx, th), = [t for t in rig.turns() if len(t[1])]
    want = lid_theta(w["lidUpper"][idx], w["lidLower"][idx], np.array([0.0, -30.0, 20.0]), np.zeros(3),
                     (w["lidUpperOpen"][idx], w["lidLowerOpen"][idx]), (c["lidUpperClose"][idx], c["lidLowerClose"][idx]))
    np.testing.assert_allclose(th, want)
    watch = Watch(pts, faces, np.zeros((0, 2), np.int64), weights, poses)
    watch.add(frames, rig.turns())
    assert watch.metrics(times)["folded_triangles_max"] == 0
    watch = Watch(pts, faces, np.zeros((0, 2), np.int64), weights, poses)
    watch.add(frames)  # against the head's frame the 30 degree blink turns the margin's triangles by 30 only
    assert watch.metrics(times)["folded_triangles_max"] == 0
