"""The orbit surface and its warp, on a fitted simulated subject and against exact formulas.

The eye's pose is a stand-in for ``usdface.eyes.place`` (built in parallel): the globe's centre 12 mm
behind the midpoint of palpebrale superius and inferius along -Z, the optical axis +Z, radius 12 mm.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from conftest import run_fit
from usdface.errors import UsdFaceError
from usdface.eyes import orbit as ob
from usdface.geometry.query import closest_points
from usdface.simulators import subject

SEED = 2201
MODEL = SimpleNamespace(globe_radius=12.0, cornea_radius=7.8, cornea_offset=5.3)


def stand_in_pose(features, side):
    """Stand-in EyePose: centre 12 mm behind the palpebral opening's midpoint along -Z, axis +Z."""
    s = ob.SUFFIX[side]
    mid = (features[f"palpebrale_superius{s}"] + features[f"palpebrale_inferius{s}"]) / 2
    return SimpleNamespace(center=mid - np.array([0.0, 0.0, 12.0]), rotation=np.eye(3), radius=12.0)


def load_face(path):
    """The fitted render mesh as the stitch's rest face (:func:`usdface.usd.restface.open_rest_face`)."""
    from usdface.usd.restface import open_rest_face

    return open_rest_face(path)


def fitted_face(tmp_path_factory, seed):
    d = tmp_path_factory.mktemp(f"eyes{seed}")
    # its own: the orbit scored on an identity of its own
    paths = subject.make_subject(d, seed=seed, noise_mm=0.2)
    out = run_fit(paths["scan"], paths["landmarks"], d / "geometry.usda", frame="scan")
    return load_face(out["geometry"])


@pytest.fixture(scope="module")
def face(tmp_path_factory):
    return fitted_face(tmp_path_factory, SEED)


@pytest.fixture(scope="module")
def orbits(face):
    feats = {k: face.points[v] for k, v in face.features.items()}
    out = {}
    for side in ("left", "right"):
        pose = stand_in_pose(feats, side)
        model = ob.orbit_surface(pose, MODEL, face.points, face.faces, feats, side)
        out[side] = (pose, model, ob.warp(model, face.points, face.faces))
    return out


def test_eyeball_radius_formula():
    d = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, np.sin(0.3), np.cos(0.3)]])
    r = ob.eyeball_radius(d, 12.0, 7.8, 5.3)
    assert r[0] == pytest.approx(5.3 + 7.8)
    assert r[1] == pytest.approx(12.0)
    # 0.3 rad off axis: exit from the cornea sphere, t = o cos + sqrt(o^2 cos^2 - o^2 + rc^2)
    c = np.cos(0.3)
    assert r[2] == pytest.approx(max(12.0, 5.3 * c + np.sqrt((5.3 * c) ** 2 - 5.3 ** 2 + 7.8 ** 2)))


def test_azimuthal_round_trip():
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.5, 1.5, (200, 2))
    q = q[np.linalg.norm(q, axis=1) < 2.5]
    d = ob.from_azimuthal(q)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(ob.to_azimuthal(d * 7.0), q, atol=1e-12)
    # psi is the angle from the axis
    np.testing.assert_allclose(np.arccos(d[:, 2]), np.linalg.norm(q, axis=1), atol=1e-12)


def test_margin_curve_passes_through_the_features():
    endo, exo = np.array([-0.5, 0.0]), np.array([0.6, 0.05])
    sup, inf = np.array([-0.05, 0.3]), np.array([0.1, -0.2])
    upper, lower, (origin, e1, e2, length, hu, hl) = ob.margin_curve(endo, exo, sup, inf, n=20001)
    for arc, p in ((upper, sup), (lower, inf)):
        np.testing.assert_allclose(arc[0], endo, atol=1e-12)
        np.testing.assert_allclose(arc[-1], exo, atol=1e-12)
        assert np.min(np.linalg.norm(arc - p, axis=1)) < 1e-4
        # the apex (farthest from the canthal line) is the palpebrale point
        v = (arc - origin) @ e2
        k = np.argmax(np.abs(v))
        assert np.linalg.norm(arc[k] - p) < 1e-4


def test_margin_rests_on_the_eyeball(orbits):
    """Lid margins within 0.3 mm of the eyeball all round the opening, never inside it."""
    for side, (pose, _, o) in orbits.items():
        d = ob.eyeball_distance(o.points[o.margin], pose, MODEL)
        assert d.min() > 0.0 and d.max() <= 0.3, (side, d.min(), d.max())
        assert ob.eyeball_distance(o.points, pose, MODEL).min() > 0.0


def test_canthi_lie_on_the_features_directions(orbits, face):
    feats = {k: face.points[v] for k, v in face.features.items()}
    for side, (pose, model, o) in orbits.items():
        s = ob.SUFFIX[side]
        for name in ("endocanthion", "exocanthion"):
            a = o.points[o.landmarks[name]] - pose.center
            b = feats[name + s] - pose.center
            sin = np.linalg.norm(np.cross(a, b)) / np.linalg.norm(a) / np.linalg.norm(b)
            assert np.dot(a, b) > 0 and sin < 1e-6
        # palpebrale superius is the upper margin's highest point, inferius the lower's lowest
        assert o.points[o.landmarks["palpebrale_superius"], 1] == pytest.approx(o.points[o.margin_upper, 1].max(),
                                                                                abs=0.2)
        assert o.points[o.landmarks["palpebrale_inferius"], 1] == pytest.approx(o.points[o.margin_lower, 1].min(),
                                                                                abs=0.2)


def test_warp_makes_orbit_and_face_coincide(orbits, face):
    """Where the warp weight is 1 the orbit lies on the face (within 0.1 mm), and face vertices in the
    overlap band lie on the warped orbit after the face's side of the warp."""
    P, F = face.points, face.faces
    for side, (pose, model, o) in orbits.items():
        one = o.warp_weight == 1.0
        assert one.sum() > 500
        assert closest_points(o.points[one], P, F)[0].max() < 0.1
        band = (o.outer.level(o.points) < 1) & (o.inner.level(o.points) >= 1)
        assert band.sum() > 100 and (o.warp_weight[band] == 1).all()
        moved = ob.warp_face(P, o)
        fband = (o.outer.level(P) < 1) & (o.inner.level(P) >= 1)
        assert fband.sum() > 20
        assert closest_points(moved[fband], o.points, o.faces)[0].max() < 0.1
        # the model keeps its shape where the weight is 0
        zero = o.warp_weight == 0
        assert np.array_equal(o.points[zero], model.points[zero])


def test_weights(orbits):
    for side, (pose, _, o) in orbits.items():
        n_cols, n_rings = o.grid_shape
        for name in ("warp_weight", "lid_upper", "lid_lower", "taper"):
            w = getattr(o, name)
            assert w.shape == (n_cols * n_rings,) and w.min() >= 0 and w.max() <= 1, name
        g = {k: getattr(o, k).reshape(n_cols, n_rings) for k in ("warp_weight", "lid_upper", "lid_lower", "taper")}
        assert (g["warp_weight"][:, :5] == 0).all() and (g["warp_weight"][:, -1] == 1).all()
        assert (g["taper"][:, 0] == 0).all() and (g["taper"][:, -1] == 1).all()
        # monotone along every column: taper and warp weight rise, lid weights fall
        assert (np.diff(g["taper"], axis=1) >= -1e-12).all() and (np.diff(g["warp_weight"], axis=1) >= -1e-12).all()
        assert (np.diff(g["lid_upper"], axis=1) <= 1e-12).all() and (np.diff(g["lid_lower"], axis=1) <= 1e-12).all()
        # lid weights: 1 at the apex of each lid, 0 at the canthi and wherever the skin follows the face
        assert o.lid_upper[o.landmarks["palpebrale_superius"]] == pytest.approx(1.0)
        assert o.lid_lower[o.landmarks["palpebrale_inferius"]] == pytest.approx(1.0)
        for c in ("endocanthion", "exocanthion"):
            assert o.lid_upper[o.landmarks[c]] == 0 and o.lid_lower[o.landmarks[c]] == 0
        assert (o.lid_upper * o.lid_lower == 0).all()
        assert (o.lid_upper[o.warp_weight == 1] == 0).all() and (o.lid_lower[o.warp_weight == 1] == 0).all()


def test_orbit_mesh_is_an_outward_grid(orbits):
    from usdface.eyes.stitch import boundary_loops
    from usdface.geometry.query import face_normals
    from usdface.geometry.topology import build_topology

    for side, (pose, _, o) in orbits.items():
        build_topology(o.faces, len(o.points))
        loops = boundary_loops(o.faces, len(o.points))
        assert len(loops) == 2
        assert any(set(lp.tolist()) == set(o.margin.tolist()) for lp in loops)
        n = face_normals(o.points, o.faces)
        near = (o.warp_weight[o.faces] == 0).all(axis=1)
        out = o.points[o.faces[near]].mean(axis=1) - pose.center
        assert (np.einsum("ij,ij->i", n[near], out) > 0).mean() > 0.99


def test_missing_features_and_crossing_lids(face):
    feats = {k: face.points[v] for k, v in face.features.items()}
    pose = stand_in_pose(feats, "left")
    partial = {k: v for k, v in feats.items() if k != "exocanthion_l"}
    with pytest.raises(UsdFaceError, match="exocanthion_l"):
        ob.orbit_surface(pose, MODEL, face.points, face.faces, partial, "left")
    crossed = dict(feats, palpebrale_superius_l=feats["palpebrale_inferius_l"])
    with pytest.raises(UsdFaceError, match="cross"):
        ob.orbit_surface(pose, MODEL, face.points, face.faces, crossed, "left")
    close = dict(feats, exocanthion_l=feats["endocanthion_l"] + 0.5)
    with pytest.raises(UsdFaceError):
        ob.orbit_surface(pose, MODEL, face.points, face.faces, close, "left")
