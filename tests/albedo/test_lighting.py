"""The lights' irradiance against closed forms and brute-force quadrature written here."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from usdface.albedo import calibrate as cal
from usdface.albedo import lighting as lt
from usdface.io.capture import Camera
from usdface.io.lights import Light, Patch


def _light(shape, position, intensity=(1.0, 0.9, 0.8), **kw):
    kw = {k: (np.asarray(v, np.float64) if k in ("normal", "up") else v) for k, v in kw.items()}
    if "normal" in kw:
        kw["normal"] = kw["normal"] / np.linalg.norm(kw["normal"])
    if "up" in kw:   # as io.lights does: the height direction orthogonal to the normal
        up = kw["up"] - np.dot(kw["up"], kw["normal"]) * kw["normal"]
        kw["up"] = up / np.linalg.norm(up)
    return Light("l", shape, np.asarray(position, np.float64), np.asarray(intensity, np.float64), **kw)


def _sphere_brute(p, n, c, r, L, m=1500):
    """Irradiance at p (normal n) from a Lambertian sphere of radiance L: the integral of
    L cos_s cos_r / dist^2 dA over the part of the sphere p sees (a midpoint grid in (theta, phi)
    about the axis from the centre to p)."""
    d = np.linalg.norm(p - c)
    u = (p - c) / d
    a = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    tmax = math.acos(r / d)
    th = (np.arange(m) + 0.5) / m * tmax
    ph = (np.arange(m) + 0.5) / m * 2 * math.pi
    T, P = np.meshgrid(th, ph, indexing="ij")
    dirs = (np.cos(T)[..., None] * u + np.sin(T)[..., None] * (np.cos(P)[..., None] * a + np.sin(P)[..., None] * b))
    s = c + r * dirs
    q = p - s
    dist = np.linalg.norm(q, axis=-1)
    cos_s = np.einsum("ijk,ijk->ij", dirs, q) / dist
    cos_r = np.maximum(-(q @ n) / dist, 0.0)
    da = r * r * np.sin(T) * (tmax / m) * (2 * math.pi / m)
    return float((L * cos_s * cos_r * da / dist ** 2).sum())


@pytest.mark.parametrize("angle_deg", [0.0, 40.0, 80.0, 84.0, 88.0, 92.0, 95.0])
def test_sphere_light_is_exact_against_quadrature_over_its_visible_surface(angle_deg):
    r, d = 30.0, 200.0      # the sphere subtends 8.6 degrees: 84..95 straddle the horizon
    c = np.array([0.0, 0.0, d])
    t = math.radians(angle_deg)
    n = np.array([math.sin(t), 0.0, math.cos(t)])
    light = _light("sphere", c, radius=r)
    e, cos_i = lt.irradiance(np.zeros((1, 3)), n[None], light)
    L = light.intensity / (math.pi * r * r)
    ref = _sphere_brute(np.zeros(3), n, c, r, 1.0) * L
    assert cos_i[0] == pytest.approx(math.cos(t), abs=1e-12)
    if angle_deg < 90.0 - math.degrees(math.asin(r / d)):   # above the horizon: the point-light formula
        np.testing.assert_allclose(e[0], light.intensity * math.cos(t) / d ** 2, rtol=1e-9)
    np.testing.assert_allclose(e[0], ref, rtol=2e-3, atol=1e-4 * float(light.intensity[0]) / d ** 2)


def test_point_light_inverse_square_and_cosine():
    light = _light("point", [10.0, -20.0, 300.0])
    p = np.array([[0.0, 0, 0], [5.0, 5, 5], [0.0, 0, 0]])
    n = np.array([[0.0, 0, 1], [0.6, 0, 0.8], [0.0, 0, -1]])
    e, cos_i = lt.irradiance(p, n, light)
    to = light.position - p
    d = np.linalg.norm(to, axis=1)
    cos = np.einsum("ij,ij->i", n, to) / d
    np.testing.assert_allclose(cos_i, cos, rtol=1e-12)
    np.testing.assert_allclose(e, np.maximum(cos, 0)[:, None] * light.intensity / d[:, None] ** 2, rtol=1e-12)


@pytest.mark.parametrize("d,r,nq,tol", [(300.0, 40.0, 64, 2e-4), (60.0, 40.0, 400, 2e-3)])
def test_disk_on_axis_matches_the_closed_form(d, r, nq, tol):
    light = _light("disk", [0.0, 0.0, d], radius=r, normal=[0, 0, -1])
    e, cos_i = lt.irradiance(np.zeros((1, 3)), np.array([[0.0, 0, 1]]), light, n_quad=nq)
    L = light.intensity / (math.pi * r * r)
    np.testing.assert_allclose(e[0], math.pi * L * r * r / (r * r + d * d), rtol=tol)
    assert cos_i[0] == pytest.approx(1.0)


def _corner_form_factor(a, b, d):
    """Differential area to a parallel a x b rectangle with a corner above it at height d."""
    A, B = a / d, b / d
    sa, sb = math.sqrt(1 + A * A), math.sqrt(1 + B * B)
    return (A / sa * math.atan(B / sa) + B / sb * math.atan(A / sb)) / (2 * math.pi)


def test_rect_centred_above_matches_the_form_factor():
    w, h, d = 80.0, 60.0, 250.0
    light = _light("rect", [0.0, 0.0, d], size=(w, h), normal=[0, 0, -1], up=[0, -1, 0])
    e, _ = lt.irradiance(np.zeros((1, 3)), np.array([[0.0, 0, 1]]), light)
    L = light.intensity / (w * h)
    np.testing.assert_allclose(e[0], math.pi * L * 4 * _corner_form_factor(w / 2, h / 2, d), rtol=1e-9)


def _polygon_irradiance(p, n, corners, L):
    """Lambert's polygon formula: E = L/2 |sum_k theta_k n . unit(v_k x v_k+1)| (polygon above the horizon)."""
    v = corners - p
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    total = 0.0
    for k in range(len(v)):
        a, b = v[k], v[(k + 1) % len(v)]
        cr = np.cross(a, b)
        total += math.acos(np.clip(np.dot(a, b), -1, 1)) * np.dot(n, cr / np.linalg.norm(cr))
    return 0.5 * L * abs(total)


def test_tilted_offset_rect_and_disk_match_independent_integrals():
    normal = np.array([-0.3, 0.2, -1.0])
    normal /= np.linalg.norm(normal)
    light = _light("rect", [120.0, -60.0, 280.0], size=(90.0, 50.0), normal=normal, up=[0, -1, 0])
    p = np.array([[5.0, 3.0, 10.0], [-20.0, 10.0, 0.0]])
    n = np.array([[0.2, -0.1, 1.0], [0.5, 0.0, 0.9]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e, _ = lt.irradiance(p, n, light)
    c, (w, h) = light.position, light.size
    corners = np.array([c + sx * w / 2 * light.right + sy * h / 2 * light.up for sx, sy in
                        [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    L = light.intensity / (w * h)
    for i in range(2):
        np.testing.assert_allclose(e[i], _polygon_irradiance(p[i], n[i], corners, L), rtol=1e-9)
    # A disk: against a fine polar quadrature (4000 x 400) of the same integrand.
    disk = _light("disk", [120.0, -60.0, 280.0], radius=45.0, normal=normal)
    ed, _ = lt.irradiance(p, n, disk)
    rr = (np.arange(4000) + 0.5) / 4000 * 45.0
    pp = (np.arange(400) + 0.5) / 400 * 2 * math.pi
    R, P = np.meshgrid(rr, pp, indexing="ij")
    a = np.cross(normal, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    q = disk.position + (R * np.cos(P))[..., None] * a + (R * np.sin(P))[..., None] * b
    da = R * (45.0 / 4000) * (2 * math.pi / 400)
    for i in range(2):
        to = q - p[i]
        dist = np.linalg.norm(to, axis=-1)
        g = (-(to @ normal) / dist) * np.maximum(to @ n[i] / dist, 0) / dist ** 2 * da
        np.testing.assert_allclose(ed[i], disk.intensity / disk.area * g.sum(), rtol=3e-4)


def test_rect_straddling_the_horizon_matches_a_clipped_brute_force_integral():
    normal = np.array([-1.0, 0.0, -0.2])
    light = _light("rect", [150.0, 0.0, 20.0], size=(60.0, 90.0), normal=normal, up=[0, 0, 1])
    p = np.zeros((2, 3))
    n = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 1.0]])            # the rect spans z = -25..65: cut by z = 0
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e, _ = lt.irradiance(p, n, light, n_quad=400)
    m = 1200
    x = ((np.arange(m) + 0.5) / m - 0.5) * 60
    y = ((np.arange(m) + 0.5) / m - 0.5) * 90
    X, Y = np.meshgrid(x, y)
    q = light.position + X[..., None] * light.right + Y[..., None] * light.up
    for i in range(2):
        to = q - p[i]
        d = np.linalg.norm(to, axis=-1)
        g = (-(to @ light.normal) / d) * np.maximum(to @ n[i] / d, 0) / d ** 2 * (60 * 90 / m / m)
        np.testing.assert_allclose(e[i], light.intensity / (60 * 90) * g.sum(), rtol=3e-3)


def test_light_samples_lie_on_the_light_and_cover_the_sphere_cone():
    disk = _light("disk", [0.0, 0.0, 100.0], radius=20.0, normal=[0, 0, -1])
    s = lt.light_samples(disk, 32)
    assert s.shape == (32, 3)
    np.testing.assert_allclose(s[:, 2], 100.0)
    r = np.hypot(s[:, 0], s[:, 1])
    assert np.allclose(r[:16], 20.0) and r[16:].max() < 20.0 and len(np.unique(s.round(9), axis=0)) == 32
    rect = _light("rect", [0.0, 0.0, 100.0], size=(40.0, 10.0), normal=[0, 0, -1], up=[0, -1, 0])
    s = lt.light_samples(rect, 16)
    edge = np.isclose(np.abs(s[:, 0]), 20) | np.isclose(np.abs(s[:, 1]), 5)
    assert np.all(np.abs(s[:, 0]) <= 20 + 1e-9) and np.all(np.abs(s[:, 1]) <= 5 + 1e-9)
    assert edge[:8].all() and not edge[8:].any()
    sph = _light("sphere", [0.0, 50.0, 200.0], radius=25.0)
    recv = np.array([[0.0, 0, 0], [30.0, -10, 40]])
    s = lt.light_samples_towards(sph, recv, 64)
    for i in range(2):
        to = s[i] - recv[i]
        axis = sph.position - recv[i]
        ang = np.arccos(to @ axis / np.linalg.norm(to, axis=1) / np.linalg.norm(axis))
        half = math.asin(25.0 / np.linalg.norm(axis))
        assert ang.max() < half * (1 + 1e-9) and np.allclose(ang[:32], half)   # inside the cone, half on its rim
    k = np.array([3, 40])
    np.testing.assert_allclose(lt.light_samples_towards(sph, recv, 64, k), s[[0, 1], k])


def test_patch_irradiance_is_the_solid_angle_over_the_area():
    a, h = 50.0, 300.0
    patch = Patch(np.full(3, 0.4), np.array([[-a / 2, -a / 2, h], [a / 2, -a / 2, h], [a / 2, a / 2, h],
                                             [-a / 2, a / 2, h]]))
    light = _light("point", [0.0, 0.0, 0.0])
    omega = 4 * math.asin(a * a / (a * a + 4 * h * h))
    np.testing.assert_allclose(lt.patch_irradiance(patch, [light]), light.intensity * omega / (a * a), rtol=2e-4)


def _camera(w=480, h=360):
    return Camera((w, h), (520.0, 515.0), (w / 2 - 3.5, h / 2 + 2.0), np.array([-0.18, 0.06, 0.001, -0.0015, 0.0]))


def _card(z=600.0, tilt=0.15, half=900.0):
    n = np.array([0.0, math.sin(tilt), -math.cos(tilt)])
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = np.cross(n, e1)
    c = np.array([10.0, -5.0, z])
    corners = np.array([c + sx * half * e1 + sy * half * e2 for sx, sy in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    return Patch(np.full(3, 0.9), corners)


def _opencv_rays(camera, pixels):
    xy = cv2.undistortPoints(pixels.reshape(-1, 1, 2).astype(np.float64), camera.matrix, camera.distortion,
                             R=np.eye(3), P=np.eye(3),
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    xy = xy.reshape(-1, 2)
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def _point_irradiance_on_plane(camera, card, lights, pixels):
    rays = _opencv_rays(camera, pixels)
    n = card.normal
    x = rays * (np.dot(n, card.centre) / (rays @ n))[:, None]
    e = np.zeros(len(x))
    for light in lights:
        to = light.position - x
        d = np.linalg.norm(to, axis=1)
        e += light.intensity.mean() * np.maximum(to @ n / d, 0) / d ** 2
    return e


LIGHTS = [_light("point", [-150.0, -50.0, 0.0]), _light("sphere", [150.0, -60.0, 20.0], radius=25.0)]


def test_plane_irradiance_matches_opencv_rays_and_the_inverse_square_law():
    cam, card = _camera(), _card()
    e, mask = lt.plane_irradiance(cam, card, LIGHTS)
    assert e.shape == (360, 480) and e.dtype == np.float32 and mask.all()
    ys, xs = np.mgrid[0:360:7, 0:480:7]
    px = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    ref = _point_irradiance_on_plane(cam, card, LIGHTS, px)
    np.testing.assert_allclose(e[ys.ravel(), xs.ravel()], ref, rtol=1e-5)


def test_plane_irradiance_and_flat_field_recover_a_known_vignetting():
    cam, card = _camera(), _card()
    h, w = 360, 480
    ys, xs = np.mgrid[0:h, 0:w]
    px = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    e_true = _point_irradiance_on_plane(cam, card, LIGHTS, px).reshape(h, w)
    rn2 = ((xs - (w - 1) / 2) ** 2 + (ys - (h - 1) / 2) ** 2) / ((w - 1) ** 2 / 4 + (h - 1) ** 2 / 4)
    vig = (1.0 + 0.12 * rn2) ** -2          # about 22 % fall-off at the corners
    card_img = 0.9 * e_true[..., None] * vig[..., None] * np.array([1.1, 1.0, 0.85])
    e_pred, mask = lt.plane_irradiance(cam, card, LIGHTS)
    flat = cal.flat_field(card_img.astype(np.float32), e_pred, mask=mask)
    truth = vig / vig[(h - 1) // 2, (w - 1) // 2]
    assert np.abs(flat / truth[..., None] - 1).max() < 0.01
    # Without dividing by the predicted irradiance the fall-off of the lights is counted as vignetting.
    naive = cal.flat_field(card_img.astype(np.float32), np.ones((h, w), np.float32), mask=mask)
    assert np.abs(naive / truth[..., None] - 1).max() > 0.05


def test_patch_mask_holds_the_pixels_whose_rays_meet_the_patch():
    cam = _camera()
    a = 60.0
    n = np.array([0.3, -0.1, -1.0])
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    c = np.array([-180.0, 90.0, 650.0])    # off-centre, where the distortion bends its edges
    corners = np.array([c + sx * a / 2 * e1 + sy * a / 2 * e2 for sx, sy in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    patch = Patch(np.full(3, 0.4), corners)
    ys, xs = np.mgrid[0:360, 0:480]
    rays = _opencv_rays(cam, np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64))
    x = rays * (np.dot(patch.normal, c) / (rays @ patch.normal))[:, None]
    local = np.stack([(x - c) @ e1, (x - c) @ e2], 1)
    inside = (np.abs(local).max(axis=1) <= a / 2).reshape(360, 480)
    full = lt.patch_mask(cam, patch, shrink_px=0)
    assert (full != inside).sum() <= 2 and inside.sum() > 500
    m = lt.patch_mask(cam, patch, shrink_px=3)
    dist = cv2.distanceTransform(np.pad(inside, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    assert m.sum() > 0 and not np.any(m & (dist < 3.0)) and np.all(m[dist > 4.5])
