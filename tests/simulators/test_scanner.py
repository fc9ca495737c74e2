"""The simulated cylindrical range scanner: exact checks on a sphere, then on the subject's head."""

from __future__ import annotations

import numpy as np

from usdface.geometry import query
import pytest

from usdface.errors import UsdFaceError
from usdface.simulators import scanner, subject

SIGMA = 0.2


def sphere(radius=100.0, center=(0.0, 0.0, 0.0), level=6):
    v, f = subject.icosphere(level)
    return np.asarray(center) + radius * v, f


def scan_sphere(seed=0, **kw):
    V, F = sphere()
    opts = dict(noise_mm=SIGMA, n_angles=128, n_heights=100, axis=(0.0, 0.0), y_range=(-99.5, 99.5),
                n_holes=0, n_outliers=0)
    opts.update(kw)
    return scanner.cylindrical_scan(V, F, np.zeros(len(F), int), np.random.default_rng(seed), **opts)


def test_sphere_noise_matches_and_points_lie_on_it():
    s = scan_sphere()
    r = np.linalg.norm(s.points, axis=1) - 100.0
    # the noise is along the ray: the radial residual is the range error times the cosine of incidence
    est = np.std(r / s.cos_incidence)
    assert est == pytest.approx(SIGMA, rel=0.1)
    assert np.abs(r).max() < 4.5 * SIGMA + 0.01
    assert s.summary["outliers"] == 0 and (s.labels == scanner.SURFACE).all()


def test_sphere_without_noise_is_exact():
    s = scan_sphere(noise_mm=0.0)
    r = np.linalg.norm(s.points, axis=1) - 100.0
    assert np.abs(r).max() < 0.01                              # facets of the icosphere (sag < 0.007 mm)


def test_grazing_samples_drop_out():
    s = scan_sphere(min_cos=0.2)
    assert s.cos_incidence.min() >= 0.2
    assert s.summary["dropped_grazing"] > 0
    # on a sphere centred on the axis the laser's incidence is grazing only near the poles (|y| > 98 mm)
    assert np.abs(s.points[:, 1]).max() < 98.5
    kept = scan_sphere(min_cos=0.0, min_camera_cos=-1.0)
    assert len(kept.points) > len(s.points)


def test_view_dirs_point_to_the_laser_and_normals_agree():
    s = scan_sphere()
    assert np.allclose(np.linalg.norm(s.view_dirs, axis=1), 1.0)
    assert np.allclose(s.view_dirs[:, 1], 0.0)                # horizontal rays
    radial = s.points / np.linalg.norm(s.points, axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", s.view_dirs, radial) > 0).all()
    assert (np.einsum("ij,ij->i", s.normals, s.view_dirs) > 0).all()
    # grid normals agree with the sphere's normal
    assert np.median(np.einsum("ij,ij->i", s.normals, radial)) > 0.99


def test_range_grid_triangulation_wraps_and_respects_the_jump():
    s = scan_sphere()
    n_a, n_h = s.grid.shape
    col = np.full(len(s.points), -1)
    rows, cols = np.nonzero(s.grid >= 0)
    col[s.grid[rows, cols]] = rows
    a = col[s.faces]
    wrap = ((a == 0) & (a.max(1, keepdims=True) == n_a - 1)).any(1)
    assert wrap.any()                                          # triangles across angle 2 pi -> 0
    e = np.concatenate([s.faces[:, [0, 1]], s.faces[:, [1, 2]], s.faces[:, [2, 0]]])
    assert np.linalg.norm(s.points[e[:, 0]] - s.points[e[:, 1]], axis=1).max() < 12.0
    # a closed band of the sphere: almost every vertex is used by a triangle (not the steep rows near the poles)
    used = np.zeros(len(s.points), bool)
    used[s.faces.ravel()] = True
    assert used.mean() > 0.95
    assert used[np.abs(s.points[:, 1]) < 80].all()


def test_holes_and_outliers():
    s = scan_sphere(n_holes=5, hole_radius_mm=(5.0, 8.0), n_outliers=10, outlier_mm=(10.0, 30.0))
    assert s.summary["dropped_holes"] > 20
    assert s.summary["outliers"] == 10
    r = np.abs(np.linalg.norm(s.points, axis=1) - 100.0)
    out = s.labels == scanner.OUTLIER
    # outliers moved 10-30 mm along their ray (less along the sphere's normal at oblique incidence)
    assert out.sum() == 10 and (r[out] / s.cos_incidence[out] > 9.0).all() and (r[~out] < 1.0).all()


def test_same_seed_same_scan_and_bad_parameters():
    a, b = scan_sphere(3, n_holes=3, n_outliers=4), scan_sphere(3, n_holes=3, n_outliers=4)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.faces, b.faces)
    c = scan_sphere(4, n_holes=3, n_outliers=4)
    assert not np.array_equal(a.points, c.points)
    with pytest.raises(UsdFaceError):
        scan_sphere(noise_mm=-1.0)
    with pytest.raises(UsdFaceError):
        scan_sphere(n_angles=2)


def test_range_views_on_a_sphere():
    V, F = sphere()
    views = ((-60.0, 0.0), (0.0, 20.0), (60.0, 0.0))
    s = scanner.range_views(V, F, np.zeros(len(F), int), np.random.default_rng(5), noise_mm=SIGMA, views=views,
                            target=(0.0, 0.0, 0.0), resolution=(80, 80), fov_deg=30.0, n_holes=0, n_outliers=0)
    assert s.grid.shape == (3, 80, 80) and s.summary["views"] == 3
    r = np.linalg.norm(s.points, axis=1) - 100.0
    assert np.std(r / s.cos_incidence) == pytest.approx(SIGMA, rel=0.1)
    assert (np.einsum("ij,ij->i", s.normals, s.view_dirs) > 0).all()
    # each view's rays come from its projector: the view directions of one grid meet at one point
    eyes = [600.0 * np.array([np.cos(np.radians(e)) * np.sin(np.radians(a)), np.sin(np.radians(e)),
                              np.cos(np.radians(e)) * np.cos(np.radians(a))]) for a, e in views]
    for k, eye in enumerate(eyes):
        idx = s.grid[k][s.grid[k] >= 0]
        to_eye = eye - s.points[idx]
        to_eye /= np.linalg.norm(to_eye, axis=1, keepdims=True)
        assert np.allclose(to_eye, s.view_dirs[idx], atol=1e-3)
    # the triangles of a view do not join another view's samples
    view_of = np.zeros(len(s.points), int)
    for k in range(3):
        view_of[s.grid[k][s.grid[k] >= 0]] = k
    assert (view_of[s.faces] == view_of[s.faces[:, :1]]).all()


# --------------------------------------------------------------------------- the subject's head

@pytest.fixture(scope="module")
def head():
    subj = subject.subject_head(0)
    rng = np.random.default_rng(11)
    scan = scanner.scan_subject(subj, rng, noise_mm=SIGMA, n_angles=320, n_heights=260)
    V, F, parts = scanner.subject_scene(subj, np.random.default_rng(0), hair=False)
    dist, tri, _, closest = query.closest_points(scan.points, V, F)
    return subj, scan, (V, F, dist, tri, closest)


def test_head_scan_points_lie_on_the_truth_except_fragments_and_outliers(head):
    subj, scan, (V, F, dist, tri, _) = head
    surf = scan.labels == scanner.SURFACE
    assert surf.mean() > 0.95
    assert (dist[surf] < 4 * SIGMA + 0.05).mean() > 0.999
    assert scan.summary["fragment_points"] > 100                      # the hair clump
    assert np.median(dist[scan.labels == scanner.FRAGMENT]) > 3.0
    assert 5 <= scan.summary["outliers"] <= 100
    # an outlier moved along a grazing ray may land near the skin again
    assert (dist[scan.labels == scanner.OUTLIER] > 2.0).mean() > 0.8
    # the scanner sees the head, the neck and the shoulders
    assert scan.points[:, 1].max() > subj.features["glabella"][1] + 60
    assert scan.points[:, 1].min() < subj.features["menton"][1] - 60
    assert np.ptp(scan.points[:, 0]) > 250


def test_head_scan_noise_level(head):
    subj, scan, (V, F, dist, tri, closest) = head
    fn = np.cross(V[F[tri, 1]] - V[F[tri, 0]], V[F[tri, 2]] - V[F[tri, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    signed = np.einsum("ij,ij->i", scan.points - closest, fn)
    cos = np.einsum("ij,ij->i", fn, scan.view_dirs)
    ok = (scan.labels == scanner.SURFACE) & (cos > 0.5)
    along_ray = signed[ok] / cos[ok]
    mad = 1.4826 * np.median(np.abs(along_ray - np.median(along_ray)))
    assert mad == pytest.approx(SIGMA, rel=0.2)


def test_head_scan_drops_out_in_concavities(head):
    """Fewer samples per area under the nose (hidden from the camera above the laser) than on the cheek."""
    subj, scan, (V, F, dist, tri, _) = head
    P, T = subj.points, subj.faces
    n = query.vertex_normals(P, T)
    f = subj.features
    under = (np.linalg.norm(P - f["subnasale"], axis=1) < 9.0) & (n[:, 1] < -0.4)
    # the cheek: the outermost skin in front of the point between the zygion and the mouth corner
    cheek_c = 0.5 * (f["zygion_r"] + f["cheilion_r"])
    column = np.flatnonzero(np.hypot(P[:, 0] - cheek_c[0], P[:, 1] - cheek_c[1]) < 2.0)
    cheek = np.linalg.norm(P - P[column[np.argmax(P[column, 2])]], axis=1) < 9.0

    def density(mask):
        tri_in = mask[T].all(1)
        area = 0.5 * np.linalg.norm(np.cross(P[T[tri_in, 1]] - P[T[tri_in, 0]], P[T[tri_in, 2]] - P[T[tri_in, 0]]),
                                    axis=1).sum()
        hit = np.zeros(len(F), bool)
        hit[: len(T)] = tri_in
        return hit[tri[scan.labels == scanner.SURFACE]].sum() / area

    d_under, d_cheek = density(under), density(cheek)
    assert d_cheek > 0.1
    assert d_under < 0.5 * d_cheek
    assert scan.summary["dropped_occluded"] > 0 and scan.summary["dropped_grazing"] > 0


def test_head_scan_view_dirs_and_normals(head):
    _, scan, _ = head
    assert np.allclose(np.linalg.norm(scan.view_dirs, axis=1), 1.0)
    assert np.allclose(np.linalg.norm(scan.normals, axis=1), 1.0)
    assert (np.einsum("ij,ij->i", scan.normals, scan.view_dirs) > 0).mean() > 0.99
    assert scan.cos_incidence.min() >= 0.2


def test_scan_ply_round_trip(head, tmp_path):
    from usdface.io.ply import read_ply

    _, scan, _ = head
    path = scanner.write_scan(scan, tmp_path / "scan.ply")
    back = read_ply(path)
    assert np.allclose(back.points, scan.points, atol=1e-3)
    assert np.array_equal(back.faces, scan.faces)
    assert np.allclose(back.normals, scan.normals, atol=1e-5)
    assert np.allclose(back.view_dirs, scan.view_dirs, atol=1e-5)
    assert b"comment units mm" in path.read_bytes()[:1000]


def test_scan_subject_options(head):
    subj, _, _ = head
    with pytest.raises(UsdFaceError, match="unknown"):
        scanner.scan_subject(subj, np.random.default_rng(0), n_angels=10)
    with pytest.raises(UsdFaceError, match="unknown scanner"):
        scanner.scan_subject(subj, np.random.default_rng(0), scanner="lidar")
    s = scanner.scan_subject(subj, np.random.default_rng(0), scanner="views", resolution=(96, 96))
    assert s.parameters["kind"] == "range_views" and len(s.points) > 5000
