"""The motion simulator's true jaw (usdface.simulators.jaw): condyles placed from the subject's own anatomy, the
truth surface exactly the mandible's rigid motion shared by the skin (checked against scipy's rotation, not the
simulator's linear fields), the record per frame, and MakeHuman's target kept as the other mode."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdface.simulators import jaw as simjaw
from usdface.simulators import makehuman, motion, subject

SEED, FRAMES = 4, 120  # seed 4: the jaw opens at 0.63-1.92 s


@pytest.fixture(scope="module")
def takes():
    kw = dict(n_markers=60, truth_stride=1, layout="facial", take="strong")
    return (motion.simulate_motion(SEED, FRAMES, 60.0, **kw), motion.simulate_motion(SEED, FRAMES, 60.0, jaw="target",
                                                                                    **kw))


@pytest.mark.parametrize("seed", [0, 4, 11])
def test_the_condyles_sit_where_anatomy_puts_them(seed):
    f = subject.subject_head(seed).features
    h = simjaw.true_hinge(f, seed)
    cl, cr = h["condyles"]
    for c, side in ((cl, "l"), (cr, "r")):
        rel = c - f[f"gonion_{side}"]
        assert 45.0 < rel[1] < 70.0          # the ramus' height above the gonion
        assert -15.0 < rel[2] < -2.0         # leaning back
    np.testing.assert_allclose(cl * [-1, 1, 1], cr, atol=1.0)  # symmetric about the midline
    assert h["axis"][0] > 0.999              # right condyle to left: +X
    g = h["glide_dir"]
    down = np.degrees(np.arctan2(-g[1], g[2]))
    assert 25.0 - 1e-6 <= down <= 45.0 + 1e-6 and abs(g @ h["axis"]) < 1e-12
    assert simjaw.true_hinge(f, seed)["glide_mm"] == h["glide_mm"]  # seeded


def test_the_fields_are_the_rigid_motion():
    """Rodrigues' three fields with (sin, 1 - cos, g) reproduce scipy's rotation about the axis plus the glide."""
    f = subject.subject_head(0).features
    h = simjaw.true_hinge(f, 0)
    rng = np.random.default_rng(0)
    p = rng.normal(0.0, 60.0, (50, 3))
    s = rng.uniform(0.0, 1.0, 50)
    theta, g = np.radians([0.0, 7.0, 21.0, 33.0]), np.array([0.0, 0.4, 3.1, 6.9])
    fields = simjaw.hinge_fields(p, s, h)
    lin = p + np.einsum("ft,tnk->fnk", simjaw.hinge_weights(theta, g), fields)
    R = Rotation.from_rotvec(theta[:, None] * h["axis"]).as_matrix()
    rigid = h["pivot"] + g[:, None, None] * h["glide_dir"] + np.einsum("fij,nj->fni", R, p - h["pivot"])
    np.testing.assert_allclose(lin, p + s[:, None] * (rigid - p), atol=1e-9)
    # the opening angle moves the point by the reach asked, its glide included
    pog = np.asarray(f["pogonion"], float)
    t1 = simjaw.opening_angle(pog, 30.0, h)
    moved = simjaw.rigid(pog[None], [t1], simjaw.glide_of([t1], t1, h), h)[0, 0]
    assert abs(np.linalg.norm(moved - pog) - 30.0) < 1e-6


def test_the_truth_is_the_mandibles_motion(takes):
    """Every truth frame equals an independent evaluation: the control points moved by the other targets plus the
    share of the mandible's rigid motion (scipy), refined by the subject's operator."""
    sim, _ = takes
    j, subj = sim["jaw"], sim["subject"]
    names = makehuman.EXPRESSION_NAMES
    L = subj.truth_operator[sim["face_index"]]
    n = L.shape[1]
    ctrl = np.asarray(subj.control_points[:n], float)
    B = makehuman.load_head().expression_basis()[:, :n].copy()
    B[names.index("jawOpen")] = 0.0
    k = int(np.argmax(j["theta"]))
    for fr in (0, k // 2, k):
        R = Rotation.from_rotvec(j["theta"][fr] * j["axis"]).as_matrix()
        moved = j["pivot"] + j["glide"][fr] * j["glide_dir"] + (ctrl - j["pivot"]) @ R.T
        pts = ctrl + np.einsum("t,tnk->nk", sim["weights"][fr].astype(float), B) + j["share"][:, None] * (moved - ctrl)
        np.testing.assert_allclose(sim["truth_points"][fr], L @ pts, atol=2e-3)  # float32 truth
    # the angle follows the take's jawOpen weight; the record's chin is the mandible's pogonion
    w = sim["weights"][:, names.index("jawOpen")]
    np.testing.assert_allclose(j["theta"], j["theta_1"] * w, atol=1e-7)
    assert w.max() > 0.8 and 25.0 < np.linalg.norm(j["chin"][k] - j["chin"][0]) < 45.0
    pog = np.asarray(subj.features["pogonion"], float)
    np.testing.assert_allclose(j["chin"], simjaw.rigid(pog[None], j["theta"], j["glide"], j)[:, 0])
    # the skin over the chin rides on the bone
    row = int(np.argmin(np.linalg.norm(np.asarray(subj.points) - pog, axis=1)))
    assert (subj.truth_operator[row] @ j["share"])[0] > 0.99


def test_the_target_mode_keeps_makehumans_delta(takes, tmp_path):
    hinge, target = takes
    assert target["jaw"] is None
    np.testing.assert_array_equal(hinge["weights"], target["weights"])
    # the same take; the two jaws differ where the jaw moves, by less than the jaw's own reach
    d = np.linalg.norm(hinge["truth_points"] - target["truth_points"], axis=2)
    assert d[0].max() < 1e-4 and 1.0 < d.max() < 0.5 * hinge["jaw"]["reach_mm"]
    # the truth file records the jaw per frame, and only with the hinge
    a = np.load(motion.write_truth(tmp_path / "h.npz", hinge))
    np.testing.assert_allclose(a["jaw_theta_deg"], np.degrees(hinge["jaw"]["theta"]))
    assert a["jaw_chin"].shape == (FRAMES, 3) and a["jaw_condyles"].shape == (2, 3)
    assert "jaw_theta_deg" not in np.load(motion.write_truth(tmp_path / "t.npz", target)).files
