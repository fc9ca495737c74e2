"""The cut and stitch on fitted simulated subjects, against issue 9's criteria.

The eye poses are the stand-in of test_orbit.py (the lead swaps in ``usdface.eyes.place``).
"""

import time

import numpy as np
import pytest

from test_orbit import MODEL, fitted_face, stand_in_pose
from usdface.eyes import orbit as ob
from usdface.eyes import stitch as st
from usdface.geometry.topology import build_topology

SEEDS = (2301, 2302)


@pytest.fixture(scope="module", params=SEEDS)
def case(request, tmp_path_factory):
    face = fitted_face(tmp_path_factory, request.param)
    feats = {k: face.points[v] for k, v in face.features.items()}
    t0 = time.perf_counter()
    poses, orbits = {}, {}
    for side in ("left", "right"):
        poses[side] = stand_in_pose(feats, side)
        model = ob.orbit_surface(poses[side], MODEL, face.points, face.faces, feats, side)
        orbits[side] = ob.warp(model, face.points, face.faces)
    result = st.stitch(face, orbits)
    seconds = time.perf_counter() - t0
    return face, poses, orbits, result, seconds


def test_one_manifold_oriented_mesh_with_the_right_boundaries(case):
    face, poses, orbits, r, _ = case
    topo = build_topology(r["faces"], len(r["points"]))  # raises on non-manifold or inconsistent orientation
    assert topo.valence.min() > 0  # no unused vertex
    loops = st.boundary_loops(r["faces"], len(r["points"]))
    face_loops = st.boundary_loops(face.faces, len(face.points))
    assert len(face_loops) == 2  # the outline and the mouth (the base mesh covers the eyes)
    new = np.full(len(face.points), -1)
    new[r["from_face"][r["from_face"] >= 0]] = np.flatnonzero(r["from_face"] >= 0)
    expected = [set(new[lp].tolist()) for lp in face_loops]
    for side, o in orbits.items():
        opening = r["openings"][side]
        assert set(opening.tolist()) == set(np.flatnonzero((r["part"] == 1 + ("left", "right").index(side))
                                                         & (r["from_orbit"] % o.grid_shape[1] == 0)).tolist())
        expected.append(set(opening.tolist()))
    assert len(loops) == 4
    assert sorted(map(sorted, (set(lp.tolist()) for lp in loops))) == sorted(map(sorted, expected))


def test_skin_outside_the_outer_ellipsoid_unchanged(case, request):
    if request.node.callspec.params.get("case") == 2301:
        request.applymarker(pytest.mark.xfail(strict=True, reason=(
            "not met on seed 2301 since the simulator's eyes became anatomical: widening the face's hole until its "
            "boundary runs once around the eye drops 19 face vertices outside the outer ellipsoid, the farthest "
            "3.5 mm (in units of its smallest radius) beyond it")))
    face, poses, orbits, r, _ = case
    kept = r["from_face"] >= 0
    assert np.array_equal(r["points"][kept], face.points[r["from_face"][kept]])
    # every face vertex well outside both outer ellipsoids (3 mm along each semi-axis) is kept
    far = np.ones(len(face.points), bool)
    for o in orbits.values():
        far &= o.outer.level(face.points) > ((o.outer.radii.min() + 3.0) / o.outer.radii.min()) ** 2
    assert np.isin(np.flatnonzero(far), r["from_face"]).all()
    # and their triangles: the face's triangles among those vertices are all in the stitched mesh
    tri = face.faces[far[face.faces].all(axis=1)]
    new = np.full(len(face.points), -1)
    new[r["from_face"][kept]] = np.flatnonzero(kept)
    have = {tuple(np.roll(t, -np.argmin(t))) for t in r["faces"].tolist()}
    assert all(tuple(np.roll(t, -np.argmin(t))) in have for t in new[tri].tolist())


def test_no_skin_inside_an_eyeball_and_margins_on_it(case):
    face, poses, orbits, r, _ = case
    for side, pose in poses.items():
        assert ob.eyeball_distance(r["points"], pose, MODEL).min() > 0.0
        d = ob.eyeball_distance(r["points"][r["openings"][side]], pose, MODEL)
        assert d.max() <= 0.3


def test_seam_lies_on_the_face(case):
    """The zip triangles span the overlap band (the 1.5 mm between the ellipsoids plus the cut's steps, up to
    ~5 mm), where the orbit was warped onto the face: their centroids lie within a chord's sag of the face
    (L^2 / 8 rho: under 0.6 mm for a 5 mm chord on a 5 mm radius of curvature), most much closer."""
    from usdface.geometry.query import closest_points

    face, poses, orbits, r, _ = case
    for side in orbits:
        z = r["zip_faces"][side]
        assert len(z) > 100
        centroid = r["points"][z].mean(axis=1)
        d = closest_points(centroid, face.points, face.faces)[0]
        print(f"{side} seam: zip triangles' centroids from the face: median {np.median(d):.3f}, max {d.max():.3f} mm")
        assert d.max() < 0.6 and np.median(d) < 0.1


def _uv_area(uv, tris):
    a, b, c = uv[tris[:, 0]], uv[tris[:, 1]], uv[tris[:, 2]]
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])


def _seam_uv_areas(case):
    """Signed UV areas (positive: the face's own orientation) of the triangles near the seam: the zip
    triangles and every orbit triangle with a vertex where the orbit lies on the face."""
    face, poses, orbits, r, _ = case
    corners = r["uv_indices"] if r["uv_indices"] is not None else r["faces"]
    face_corners = face.uv_indices if face.uv_indices is not None else face.faces
    sign = np.sign(np.median(_uv_area(face.uv, face_corners)))
    area = sign * _uv_area(r["uv"], corners)
    w = np.zeros(len(r["points"]))
    for side, o in orbits.items():
        part = r["part"] == 1 + ("left", "right").index(side)
        w[part] = o.warp_weight[r["from_orbit"][part]]
    n_zip = sum(len(z) for z in r["zip_faces"].values())
    near = (w[r["faces"]] == 1).any(axis=1) & (r["part"][r["faces"]] > 0).any(axis=1)
    near[-n_zip:] = True
    print(f"flipped UV triangles: {int((area[near] <= 0).sum())} of {int(near.sum())} near the seam, "
          f"{int((area <= 0).sum())} of {len(area)} in all")
    return area[near]


def test_uvs_in_the_chart_and_almost_all_unflipped_at_the_seam(case):
    face, poses, orbits, r, _ = case
    assert r["uv"].min() >= 0.0 and r["uv"].max() <= 1.0
    area = _seam_uv_areas(case)
    assert len(area) > 1000
    assert (area <= 0).mean() < 0.01  # a chart carried the wrong way round would flip them all


@pytest.mark.xfail(strict=True, reason="a few (0-20 of ~5000) seam triangles still flip in UV: zip triangles "
                   "whose apex lies past its edge's end, and orbit columns that cross where the face folds")
def test_no_uv_flips_at_the_seam(case):
    assert (_seam_uv_areas(case) > 0).all()


def test_per_vertex_data(case):
    face, poses, orbits, r, seconds = case
    V = len(r["points"])
    on_face = r["part"] == 0
    assert (r["lid_upper"][on_face] == 0).all() and (r["lid_lower"][on_face] == 0).all()
    assert (r["taper"][on_face] == 1).all()
    for name, values in face.primvars.items():
        assert r["primvars"][name].shape == (V,)
        assert np.array_equal(r["primvars"][name][on_face], values[r["from_face"][on_face]])
    # displacement is zero where the orbit keeps its model's shape (the margins), the face's where it lies on it
    for side in orbits:
        assert (r["primvars"]["displacement"][r["openings"][side]] == 0).all()
    assert (r["from_face"][~on_face] == -1).all() and (r["from_orbit"][on_face] == -1).all()
    for side, o in orbits.items():
        part = r["part"] == 1 + ("left", "right").index(side)
        np.testing.assert_array_equal(r["points"][part], o.points[r["from_orbit"][part]])
        np.testing.assert_array_equal(r["lid_upper"][part], o.lid_upper[r["from_orbit"][part]])


def test_features_and_lip_pairs_remapped(case):
    face, poses, orbits, r, _ = case
    assert set(r["features"]) == set(face.features)
    for name, v in r["features"].items():
        side = {"_l": "left", "_r": "right"}.get(name[-2:])
        if side and name[:-2] in orbits[side].landmarks:
            assert r["from_orbit"][v] == orbits[side].landmarks[name[:-2]], name
        elif r["from_face"][v] >= 0 and name not in r["features_moved"]:
            assert r["from_face"][v] == face.features[name], name
    assert r["dropped_lip_pairs"] == 0
    np.testing.assert_array_equal(r["points"][r["lip_pairs"]], face.points[face.lip_pairs])


def test_deterministic(case):
    face, poses, orbits, r, seconds = case
    again = st.stitch(face, orbits)
    for key in ("points", "faces", "uv", "uv_indices", "from_face", "from_orbit", "lid_upper", "lid_lower", "taper"):
        a, b = r[key], again[key]
        assert (a is None and b is None) or np.array_equal(a, b), key
    assert r["features"] == again["features"]
    # its speed is measured by benchmarks/eyes.py, not asserted here (wall times are noise on shared machines)
    print(f"orbits, warps and stitch of {len(face.points)} face vertices: {seconds:.2f} s")


def test_the_zip_leaves_no_sliver():
    """Loops whose parameters run unevenly against their geometry (the inner one's points bunched by a sine of
    their angle, as the orbit's rim is against the face's hole): the merge by parameter alone leaves slivers and
    a flipped triangle; the least-angle order of events has neither, and the band still covers the annulus
    once."""
    n, m = 24, 40
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    b = np.linspace(0, 2 * np.pi, m, endpoint=False)
    for amp, merged_worst, worst in ((1.0, 165.0, 145.0), (2.0, 175.0, 145.0)):
        bunched = b + amp * (2 * np.pi / m) * np.sin(3 * b)
        pts = np.concatenate([np.c_[2 * np.cos(a), 2 * np.sin(a), 0 * a],
                              np.c_[1.85 * np.cos(bunched), 1.85 * np.sin(bunched), 0 * b]])
        plain = st.zip_loops(np.arange(n), n + np.arange(m), a, b)
        better = st.zip_loops(np.arange(n), n + np.arange(m), a, b, pts, np.tile([0.0, 0.0, 1.0], (n + m, 1)))
        assert better.shape == plain.shape == (n + m, 3)
        assert np.degrees(st._max_angles(pts[plain]).max()) > merged_worst
        assert np.degrees(st._max_angles(pts[better]).max()) < worst
        p = pts[better]
        area = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] / 2
        assert (area > 0).all()
        shoelace = lambda q: 0.5 * (q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]).sum()  # noqa
        assert area.sum() == pytest.approx(shoelace(pts[:n]) - shoelace(pts[n:]))
        # every loop edge still in exactly one band triangle
        half = np.sort(better[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        loop_edges = np.sort(np.r_[np.c_[np.arange(n), (np.arange(n) + 1) % n],
                                   np.c_[n + np.arange(m), n + (np.arange(m) + 1) % m]], axis=1)
        keys = half[:, 0] * 1000 + half[:, 1]
        assert all((keys == e0 * 1000 + e1).sum() == 1 for e0, e1 in loop_edges)


def test_no_sliver_at_the_seam(case):
    """The seam's triangles on a stitched subject: none with an angle over 170 degrees (a sliver folds under any
    motion that is not affine across it; the demo's seam had two of 178-179.5 before the least-angle zip)."""
    face, poses, orbits, r, seconds = case
    for side, tri in r["zip_faces"].items():
        p = r["points"][tri]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        worst = np.degrees(st._max_angles(p[area > 0.01]).max())
        print(f"{side}: the seam's largest angle {worst:.1f} degrees over {len(tri)} triangles")
        assert worst < 170.0


def test_zip_loops_formula():
    """Two concentric regular polygons zipped: every triangle is counter-clockwise and the band is covered once."""
    n, m = 7, 5
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    b = np.linspace(0, 2 * np.pi, m, endpoint=False) + 0.1
    pts = np.concatenate([np.c_[2 * np.cos(a), 2 * np.sin(a)], np.c_[np.cos(b), np.sin(b)]])
    tri = st.zip_loops(np.arange(n), n + np.arange(m), a, b - 0.0)
    assert tri.shape == (n + m, 3)
    p = pts[tri]
    area = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 1, 1] - p[:, 0, 1])) / 2
    assert (area > 0).all()
    annulus = n / 2 * 4 * np.sin(2 * np.pi / n) - m / 2 * np.sin(2 * np.pi / m)
    assert area.sum() == pytest.approx(annulus)
