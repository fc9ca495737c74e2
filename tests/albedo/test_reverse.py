"""Reverse mapping against photographs rendered analytically here (a UV-mapped sphere, Lambert,
the lights' closed forms, OpenCV's lens inverse) and visibility classes against cone geometry."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from usdface.albedo import reverse as rv
from usdface.geometry.query import RayCaster, barycentric, vertex_normals
from usdface.geometry.texels import texel_positions
from usdface.io.capture import Camera
from usdface.io.lights import Light

RADIUS = 50.0
CENTRE = np.array([0.0, 0.0, 500.0])       # the subject sphere's centre in the camera frame
GAIN = 1e-5 * np.array([1.2, 1.0, 0.9])


def uv_sphere(radius=RADIUS, n_lon=96, n_lat=48, centre=(0.0, 0.0, 0.0)):
    """A lat-long sphere: unique vertices (poles once), triangles, face-varying UVs (u = longitude,
    v = 1 at the north pole +Y)."""
    lat = np.arange(1, n_lat) / n_lat * math.pi           # rings, without the poles
    lon = np.arange(n_lon) / n_lon * 2 * math.pi
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.sin(la) * np.sin(lo), np.cos(la), np.sin(la) * np.cos(lo)], -1).reshape(-1, 3)
    pts = np.concatenate([[[0, 1.0, 0]], ring, [[0, -1.0, 0]]]) * radius + np.asarray(centre)
    north, south = 0, len(pts) - 1

    def vid(i, k):   # ring i (0..n_lat-2), longitude k
        return 1 + i * n_lon + (k % n_lon)

    # UV grid (n_lat + 1) x (n_lon + 1): row i at v = 1 - i / n_lat, column k at u = k / n_lon.
    uu, vv = np.meshgrid(np.arange(n_lon + 1) / n_lon, 1 - np.arange(n_lat + 1) / n_lat)
    uv = np.stack([uu.ravel(), vv.ravel()], 1)

    def tid(i, k):
        return i * (n_lon + 1) + k

    faces, uvi = [], []
    for k in range(n_lon):
        faces.append([north, vid(0, k), vid(0, k + 1)])
        uvi.append([tid(0, k), tid(1, k), tid(1, k + 1)])
        faces.append([south, vid(n_lat - 2, k + 1), vid(n_lat - 2, k)])
        uvi.append([tid(n_lat, k), tid(n_lat - 1, k + 1), tid(n_lat - 1, k)])
        for i in range(n_lat - 2):
            a, b, c, d = vid(i, k), vid(i, k + 1), vid(i + 1, k + 1), vid(i + 1, k)
            ta, tb, tc, td = tid(i + 1, k), tid(i + 1, k + 1), tid(i + 2, k + 1), tid(i + 2, k)
            faces += [[a, d, c], [a, c, b]]
            uvi += [[ta, td, tc], [ta, tc, tb]]
    faces, uvi = np.array(faces), np.array(uvi)
    # Outward orientation (counter-clockwise seen from outside).
    n = np.cross(pts[faces[:, 1]] - pts[faces[:, 0]], pts[faces[:, 2]] - pts[faces[:, 0]])
    flip = np.einsum("ij,ij->i", n, pts[faces].mean(1) - np.asarray(centre)) < 0
    faces[flip] = faces[flip][:, ::-1]
    uvi[flip] = uvi[flip][:, ::-1]
    return pts, faces, uv, uvi


def albedo(uv):
    """The true albedo (N, 3) at chart coordinates (N, 2): smooth, per channel."""
    u, v = uv[:, 0], uv[:, 1]
    base = np.array([0.55, 0.40, 0.32])
    amp = np.array([0.12, 0.08, 0.06])
    return base + amp * (np.sin(2 * math.pi * 2 * u) * np.cos(math.pi * 3 * v))[:, None] \
        + 0.05 * np.cos(2 * math.pi * (u + v))[:, None]


def camera():
    return Camera((640, 480), (1400.0, 1390.0), (318.0, 243.5), np.array([-0.2, 0.15, 0.0008, -0.001, 0.0]))


def light(shape, position, intensity=1.0, **kw):
    kw = dict(kw)
    if "normal" in kw:
        kw["normal"] = np.asarray(kw["normal"], np.float64) / np.linalg.norm(kw["normal"])
    if "up" in kw:
        up = np.asarray(kw["up"], np.float64)
        up = up - np.dot(up, kw["normal"]) * kw["normal"]
        kw["up"] = up / np.linalg.norm(up)
    return Light(shape, shape, np.asarray(position, np.float64), np.full(3, float(intensity)), **kw)


def face_to_cam(yaw_deg, pitch_deg=0.0):
    a, b = math.radians(yaw_deg), math.radians(pitch_deg)
    ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    m = np.eye(4)
    m[:3, :3] = rx @ ry
    m[:3, 3] = CENTRE
    return m


def _unoccluded_irradiance(lt: Light, x, n):
    """(N,) the closed-form irradiance (channel 0 of a grey light) written for the test: point and
    sphere I cos / d^2 (exact above the horizon), rect by Lambert's polygon formula."""
    if lt.shape in ("point", "sphere"):
        to = lt.position - x
        d = np.linalg.norm(to, axis=1)
        return lt.intensity[0] * np.maximum(np.einsum("ij,ij->i", to, n) / d, 0) / d ** 2
    w, h = lt.size
    right = np.cross(lt.up, lt.normal)
    corners = np.array([lt.position + sx * w / 2 * right + sy * h / 2 * lt.up
                        for sx, sy in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    total = np.zeros(len(x))
    gamma = np.zeros((len(x), 3))
    for k in range(4):
        a = corners[k] - x
        b = corners[(k + 1) % 4] - x
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        cr = np.cross(a, b)
        ang = np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1, 1))
        gamma += ang[:, None] * cr / np.linalg.norm(cr, axis=1, keepdims=True)
    # The sum's sign for a normal towards the rect's centre says which way round the corners go;
    # a rect below the horizon gives nothing (one straddling it is wrong here, and not used).
    towards = np.einsum("ij,ij->i", gamma, lt.position - x)
    total = np.einsum("ij,ij->i", gamma, n) * np.sign(towards)
    return 0.5 * lt.intensity[0] / (w * h) * np.maximum(total, 0.0)


def render(mesh, cam: Camera, f2c, lights, shade_faces=None):
    """The Lambertian photograph (H, W, 3) of the UV-mapped mesh: per pixel centre an OpenCV-
    undistorted ray, the first hit, the barycentric UV and normal, albedo * sum E / GAIN.
    ``shade_faces``: only hits on faces below it are skin (others render black)."""
    pts, faces, uv, uvi = mesh[:4]
    occ_pts, occ_faces = mesh[4] if len(mesh) > 4 else (pts, faces)
    w, h = cam.image_size
    ys, xs = np.mgrid[0:h, 0:w]
    px = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64).reshape(-1, 1, 2)
    xy = cv2.undistortPoints(px, cam.matrix, cam.distortion, R=np.eye(3), P=np.eye(3),
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
    rays_c = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    c2f = np.linalg.inv(f2c)
    o = np.broadcast_to(c2f[:3, 3], rays_c.shape)
    d = rays_c @ c2f[:3, :3].T
    t, face, _ = RayCaster(occ_pts, occ_faces).intersect(o, d)
    img = np.zeros((h * w, 3))
    hit = np.flatnonzero(np.isfinite(t) & (face < len(faces)))
    x = o[hit] + t[hit, None] * d[hit]
    f = faces[face[hit]]
    bary = barycentric(x, pts[f[:, 0]], pts[f[:, 1]], pts[f[:, 2]])
    vn = vertex_normals(pts, faces)
    n = np.einsum("ij,ijk->ik", bary, vn[f])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    st = np.einsum("ij,ijk->ik", bary, uv[uvi[face[hit]]])
    e = np.zeros(len(hit))
    for lt in lights:   # lights into the face frame
        rot = c2f[:3, :3]
        lf = Light(lt.name, lt.shape, rot @ lt.position + c2f[:3, 3], lt.intensity, lt.radius, lt.size,
                   None if lt.normal is None else rot @ lt.normal, None if lt.up is None else rot @ lt.up)
        e += _unoccluded_irradiance(lf, x, n)
    img[hit] = albedo(st) * e[:, None] / GAIN
    return img.reshape(h, w, 3).astype(np.float32)


LIGHTS = [light("point", [-150.0, -80.0, 30.0], 1.0),
          light("sphere", [170.0, -60.0, 10.0], 1.2, radius=20.0),
          light("rect", [0.0, -220.0, 60.0], 0.9, size=(80.0, 60.0), normal=[0.0, 0.45, 1.0], up=[0, 0, 1])]


@pytest.fixture(scope="module")
def sphere_scene():
    pts, faces, uv, uvi = uv_sphere()
    samples = rv.texel_samples(uv, uvi, pts, faces, 128, n_samples=4, seed=3)
    return (pts, faces, uv, uvi), samples


def _truth(samples, size):
    """(M, 3) the true albedo averaged over each texel's valid samples' chart positions."""
    row, col = np.divmod(samples.index, size)
    acc = np.zeros((len(row), 3))
    for j, (ox, oy) in enumerate(samples.offsets):
        st = np.stack([(col + ox) / size, 1 - (row + oy) / size], 1)
        acc += albedo(st) * samples.valid[j][:, None]
    return acc / samples.valid.sum(0)[:, None]


def test_texel_samples_are_texel_positions_at_stratified_offsets(sphere_scene):
    (pts, faces, uv, uvi), s = sphere_scene
    assert s.positions.shape == (4, len(s.index), 3) and s.valid.shape == (4, len(s.index))
    cells = np.floor(s.offsets * 2).astype(int)
    assert len({tuple(c) for c in cells}) == 4          # one sample per stratum
    for j in (0, 3):
        tm = texel_positions(uv, uvi, pts, faces, 128, offset=tuple(s.offsets[j]))
        np.testing.assert_array_equal(tm.mask.ravel()[s.index], s.valid[j])
        np.testing.assert_allclose(s.positions[j][s.valid[j]], tm.positions.reshape(-1, 3)[s.index][s.valid[j]],
                                   atol=1e-4)
    assert s.valid.any(0).all()


def test_reflectance_from_analytic_photographs(sphere_scene):
    mesh, s = sphere_scene
    cam = camera()
    scene = RayCaster(mesh[0], mesh[1])
    errors, cos_e = [], []
    for yaw, pitch in [(0.0, 0.0), (40.0, -15.0)]:
        f2c = face_to_cam(yaw, pitch)
        img = render(mesh, cam, f2c, LIGHTS)
        pm = rv.photo_reflectance(s, img, GAIN, f2c, cam, LIGHTS, scene, light_rays=8, block=4096)
        assert pm.reflectance.shape == (len(s.index), 3) and pm.lit.shape == (len(s.index), 3)
        assert pm.usable.mean() > 0.2
        assert np.all(np.isnan(pm.reflectance[~pm.usable])) and np.all(np.isfinite(pm.reflectance[pm.usable]))
        assert np.all(pm.visible[pm.usable] == 2) and np.all(pm.inside[pm.usable])
        truth = _truth(s, 128)
        errors.append(np.abs(pm.reflectance[pm.usable] / truth[pm.usable] - 1))
        cos_e.append(pm.cos_e[pm.usable])
        # rays: at most J camera rays and, per light, max(8, J) shadow rays per texel
        assert pm.rays <= len(s.index) * (4 + 3 * 8)
    err, ce = np.concatenate(errors), np.concatenate(cos_e)
    good = ce > 0.3     # near the silhouette bilinear lookups mix in the black background
    assert np.percentile(err[good], 50) < 0.002 and np.percentile(err[good], 99) < 0.01, \
        (np.percentile(err[good], [50, 95, 99, 100]))


def test_cos_i_is_the_angle_to_the_summed_vector_irradiance(sphere_scene):
    mesh, s = sphere_scene
    cam = camera()
    two = [light("point", [-200.0, 0.0, 0.0], 1.0), light("point", [200.0, 0.0, 0.0], 3.0)]
    f2c = face_to_cam(0.0)
    img = render(mesh, cam, f2c, two)
    pm = rv.photo_reflectance(s, img, GAIN, f2c, cam, two, RayCaster(mesh[0], mesh[1]))
    both = pm.usable & np.all(pm.lit == 2, axis=1)
    assert both.sum() > 100
    # Texel normal (mean of its samples') and the two lights' I / d^2 vectors, in the face frame.
    c2f = np.linalg.inv(f2c)
    n = (s.normals * s.valid[..., None]).sum(0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = (s.positions * s.valid[..., None]).sum(0) / s.valid.sum(0)[:, None]
    v = np.zeros_like(n, dtype=np.float64)
    for lt in two:
        to = c2f[:3, :3] @ lt.position + c2f[:3, 3] - p
        d = np.linalg.norm(to, axis=1, keepdims=True)
        v += lt.intensity[0] * to / d ** 3
    ref = np.einsum("ij,ij->i", n, v) / np.linalg.norm(v, axis=1)
    np.testing.assert_allclose(pm.cos_i[both], ref[both], atol=2e-3)


def _cone_class(p, light_c, light_r, occ_c, occ_r, margin, deep=0.0):
    """Per point: 2 fully lit, 1 partly, 0 not lit by a sphere light past a sphere occluder (the
    cones from p to both, disjoint / overlapping / nested); -1 within ``margin`` rad of a change;
    partial only where the occluder's cone reaches ``deep`` times the light's angular radius into
    the light's cone and leaves as much of it uncovered."""
    def cone(c, r):
        to = c - p
        d = np.linalg.norm(to, axis=1)
        return to / d[:, None], np.arcsin(np.clip(r / d, 0, 1)), d
    a_dir, alpha, d_l = cone(light_c, light_r)
    b_dir, beta, d_o = cone(occ_c, occ_r)
    gamma = np.arccos(np.clip(np.einsum("ij,ij->i", a_dir, b_dir), -1, 1))
    cls = np.full(len(p), -1)
    behind = d_o > d_l
    cls[(gamma > alpha + beta + margin) | behind] = 2
    cls[~behind & (gamma < alpha + beta - margin - deep * alpha) & (gamma > beta - alpha + margin + deep * alpha)] = 1
    cls[~behind & (gamma + alpha < beta - margin)] = 0
    return cls


def _hidden_fraction(p, light_c, light_r, occ_c, occ_r):
    """(N,) the fraction of a sphere light's disk of directions that a sphere occluder covers seen
    from points p (N, 3): the lens area of two circles of angular radii alpha, beta at angular
    distance gamma over pi alpha^2 (flat-angle approximation, exact to O(angle^2))."""
    def cone(c, r):
        to = c - p
        d = np.linalg.norm(to, axis=1)
        return to / d[:, None], np.arcsin(np.clip(r / d, 0, 1)), d
    a_dir, a, d_l = cone(light_c, light_r)
    b_dir, b, d_o = cone(occ_c, occ_r)
    g = np.arccos(np.clip(np.einsum("ij,ij->i", a_dir, b_dir), -1, 1))
    with np.errstate(invalid="ignore", divide="ignore"):
        c1 = np.clip((g * g + a * a - b * b) / (2 * g * a), -1, 1)
        c2 = np.clip((g * g + b * b - a * a) / (2 * g * b), -1, 1)
        lens = (a * a * np.arccos(c1) + b * b * np.arccos(c2)
                - 0.5 * np.sqrt(np.maximum((-g + a + b) * (g + a - b) * (g - a + b) * (g + a + b), 0)))
    nested = np.minimum(b * b, a * a) / (a * a)
    frac = np.where(g >= a + b, 0.0, np.where(g <= np.abs(b - a), nested, lens / (np.pi * a * a)))
    return np.where(d_o < d_l, frac, 0.0)


def _key_shadow_setup(mesh):
    """The shadow tests' scene: texels of 0.6 x 1.2 mm (smaller than the penumbra, 7 mm here, as on a face at
    1024^2, so that sharing the light points among a texel's samples classifies as all pairs would), a sphere key
    light and a point fill, the camera, and where a ball between the key and the sphere goes (face frame)."""
    s = rv.texel_samples(mesh[2], mesh[3], mesh[0], mesh[1], 256, n_samples=4, seed=1)
    f2c = face_to_cam(10.0)
    c2f = np.linalg.inv(f2c)
    key = light("sphere", [220.0, -120.0, 260.0], 1.0, radius=15.0)
    fill = light("point", [-180.0, 40.0, 0.0], 0.6)
    target = CENTRE + RADIUS * np.array([0.45, -0.35, -0.82])
    to_face = lambda x: x @ c2f[:3, :3].T + c2f[:3, 3]   # noqa: E731
    return s, camera(), f2c, c2f, key, fill, to_face(target + 0.25 * (key.position - target)), to_face


def test_visibility_classes_follow_the_geometry(sphere_scene):
    mesh, _ = sphere_scene
    s, cam, f2c, c2f, key, fill, occ_face, to_face = _key_shadow_setup(mesh)
    # An occluding ball between the key and the sphere (shadows part of it), and a 'hat' ball
    # between the camera and the sphere (hides part of it), both in the camera frame.
    hat_c = CENTRE + np.array([-14.0, 12.0, -125.0])
    occ_r, hat_r = 12.0, 7.0
    ball = uv_sphere(1.0, 64, 32)
    hat_face = to_face(hat_c)
    pts, faces = rv.occluder_mesh((mesh[0], mesh[1]), [(ball[0] * occ_r + occ_face, ball[1])],
                                  (ball[0] * hat_r, ball[1]), np.block([[np.eye(3), hat_face[:, None]],
                                                                        [np.zeros((1, 3)), np.ones((1, 1))]]))
    assert len(faces) == len(mesh[1]) + 2 * len(ball[1])
    scene = RayCaster(pts, faces)
    img = render(mesh + ((pts, faces),), cam, f2c, [fill])     # the values do not matter here
    pm = rv.photo_reflectance(s, img, GAIN, f2c, cam, [key, fill], scene, light_rays=16)
    # Geometry: the texels' sample points in the face frame, the key's cone against the ball's.
    p = s.positions.astype(np.float64)
    n = s.normals.astype(np.float64)
    key_face = to_face(key.position)
    per = np.stack([_cone_class(p[j], key_face, key.radius, occ_face, occ_r, 0.004) for j in range(4)])
    per[~s.valid] = -2
    deep = np.stack([_cone_class(p[j], key_face, key.radius, occ_face, occ_r, 0.004, 0.3) for j in range(4)])
    # Well above the horizon (the key's cone clear of every sample's tangent plane by 5 degrees).
    to_key = key_face - p
    dist_key = np.linalg.norm(to_key, axis=-1)
    elev = np.arcsin(np.clip(np.einsum("jmk,jmk->jm", to_key, n) / dist_key, -1, 1))
    clear = np.all((elev > np.arcsin(key.radius / dist_key) + math.radians(5)) | ~s.valid, axis=0)
    ok = (pm.visible == 2) & pm.inside & clear
    full = ok & np.all((per == 2) | (per == -2), 0)
    none = ok & np.all((per == 0) | (per == -2), 0)
    part = ok & np.any(deep == 1, 0)
    assert full.sum() > 500 and none.sum() > 20 and part.sum() > 20, (full.sum(), none.sum(), part.sum())
    assert np.all(pm.lit[full, 0] == 2)
    assert np.all(pm.lit[none, 0] == 0)
    assert np.all(pm.lit[part, 0] == 1)
    # A sliver of the key hidden at some sample can escape 16 light points (the classes are a
    # sampling): what matters is how much light the texels called 'fully lit' lose. Stated 30 %
    # large (the paper's footnote), the key loses less of it on the texels still called full.
    hidden = np.stack([_hidden_fraction(p[j], key_face, key.radius, occ_face, occ_r) for j in range(4)])
    hidden = np.where(s.valid, hidden, 0).sum(0) / s.valid.sum(0)
    big = replace(key, radius=1.3 * key.radius)
    pm_big = rv.photo_reflectance(s, img, GAIN, f2c, cam, [big, fill], scene, light_rays=16)
    lost, lost_big = hidden[ok & (pm.lit[:, 0] == 2)], hidden[ok & (pm_big.lit[:, 0] == 2)]
    assert lost.max() < 0.025 and lost_big.max() < 1e-3
    assert not np.any(pm.usable & np.any(pm.lit == 1, axis=1))            # partial texels excluded
    assert np.any(pm.usable[none & (pm.lit[:, 1] == 2)])                  # the fill alone suffices
    # The hat ball hides the texels whose rays to the camera pass through it.
    cam_face = c2f[:3, 3]
    seg = cam_face - p
    tt = np.clip(np.einsum("jmk,jmk->jm", hat_face - p, seg) / np.einsum("jmk,jmk->jm", seg, seg), 0, 1)
    dist = np.linalg.norm(p + tt[..., None] * seg - hat_face, axis=-1)
    front = np.einsum("jmk,jmk->jm", seg, n) > 0.05 * np.linalg.norm(seg, axis=-1)
    hidden = np.all((dist < hat_r - 0.3) | ~s.valid, axis=0) & np.all(front | ~s.valid, axis=0)
    shown = np.all((dist > hat_r + 0.3) | ~s.valid, axis=0) & np.all(front | ~s.valid, axis=0) & pm.inside
    assert hidden.sum() > 50
    assert np.all(pm.visible[hidden] == 0) and not np.any(pm.usable[hidden])
    assert np.mean(pm.visible[shown] == 2) > 0.99


def test_wrong_image_size_is_refused(sphere_scene):
    mesh, s = sphere_scene
    with pytest.raises(ValueError, match="camera"):
        rv.photo_reflectance(s, np.zeros((10, 10, 3), np.float32), GAIN, face_to_cam(0), camera(), LIGHTS,
                             RayCaster(mesh[0], mesh[1]))


def test_occluder_mesh_moves_the_hat_into_the_face_frame():
    skin = (np.eye(3), np.array([[0, 1, 2]]))
    eye = (np.eye(3) + 5, np.array([[0, 2, 1]]))
    hat = (np.zeros((3, 3)) + [[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.array([[0, 1, 2]]))
    m = np.eye(4)
    m[:3, 3] = [10, 20, 30]
    pts, faces = rv.occluder_mesh(skin, [eye], hat, m)
    np.testing.assert_array_equal(faces, [[0, 1, 2], [3, 5, 4], [6, 7, 8]])
    np.testing.assert_allclose(pts[6:], hat[0] + [10, 20, 30])


def test_occlusion_rays_agree_with_first_hits(sphere_scene):
    mesh, _ = sphere_scene
    rc = RayCaster(mesh[0], mesh[1])
    rng = np.random.default_rng(4)
    o = rng.uniform(-80, 80, (20000, 3))
    d = rng.uniform(-80, 80, (20000, 3)) - o
    tmax = rng.uniform(0.2, 1.2, 20000)
    t, _, _ = rc.intersect(o, d, tmax)
    np.testing.assert_array_equal(rc.occluded(o, d, tmax), np.isfinite(t))
    assert 0.2 < np.isfinite(t).mean() < 0.8 and rc.occluded(o[:0], d[:0]).shape == (0,)


def test_a_light_hidden_only_by_the_grown_occluder_is_not_dark(sphere_scene):
    """With ``shadow_scene`` (the occluders at their smallest) a light the grown occluders hide counts as
    none of it only where the small ones hide it too: texels in the grown ball's shadow but fully lit past the
    small ball are partly lit (1, unusable), not dark (which would divide their radiance by too little light:
    1.5x too bright beside the hat's band, issue 27); the small ball's own shadow stays dark, the rest lit."""
    mesh, _ = sphere_scene
    s, cam, f2c, c2f, key, fill, occ_face, to_face = _key_shadow_setup(mesh)
    key_face = to_face(key.position)
    ball = uv_sphere(1.0, 64, 32)
    scenes = {r: RayCaster(*rv.occluder_mesh((mesh[0], mesh[1]), [(ball[0] * r + occ_face, ball[1])]))
              for r in (6.0, 16.0)}
    img = render(mesh, cam, f2c, [fill])
    pm = rv.photo_reflectance(s, img, GAIN, f2c, cam, [key, fill], scenes[16.0], light_rays=16,
                              shadow_scene=scenes[6.0])
    p = s.positions.astype(np.float64)
    cls = {r: np.stack([_cone_class(p[j], key_face, key.radius, occ_face, r, 0.004) for j in range(4)])
           for r in (6.0, 16.0)}
    for r in cls:
        cls[r][~s.valid] = -2
    to_key = key_face - p
    dist_key = np.linalg.norm(to_key, axis=-1)
    elev = np.arcsin(np.clip(np.einsum("jmk,jmk->jm", to_key, s.normals.astype(np.float64)) / dist_key, -1, 1))
    clear = np.all((elev > np.arcsin(key.radius / dist_key) + math.radians(5)) | ~s.valid, axis=0)
    ok = (pm.visible == 2) & pm.inside & clear
    every = lambda c, v: np.all((c == v) | (c == -2), 0)  # noqa: E731
    dark = ok & every(cls[6.0], 0)                          # hidden by the small ball: certainly dark
    between = ok & every(cls[16.0], 0) & every(cls[6.0], 2)  # hidden by the grown ball only
    lit = ok & every(cls[16.0], 2)
    assert dark.sum() > 20 and between.sum() > 20 and lit.sum() > 500, (dark.sum(), between.sum(), lit.sum())
    assert np.all(pm.lit[dark, 0] == 0) and np.all(pm.lit[between, 0] == 1) and np.all(pm.lit[lit, 0] == 2)
    assert not np.any(pm.usable[between])
    # without it (the grown ball alone) the in-between texels were called dark, and usable by the fill light
    old = rv.photo_reflectance(s, img, GAIN, f2c, cam, [key, fill], scenes[16.0], light_rays=16)
    assert np.all(old.lit[between, 0] == 0) and np.any(old.usable[between])


def test_no_texel_reads_pixels_across_the_silhouette(sphere_scene):
    """With ``skin_faces`` a texel whose samples fall on pixels beside the sphere's silhouette (where the
    bilinear lookup and the lens mix in the black backdrop) is not used: every usable texel, grazing ones
    included, is within 15 % of the truth (measured 9.8 %: a pixel's footprint along a grazing surface spans
    a stretch of the albedo), 99 % within 1 %; without it the silhouette's texels are off by up to 280 %."""
    mesh, s = sphere_scene
    cam = camera()
    scene = RayCaster(mesh[0], mesh[1])
    truth = _truth(s, 128)
    worst = {}
    for guard in (False, True):
        errs = []
        for yaw, pitch in [(0.0, 0.0), (40.0, -15.0)]:
            f2c = face_to_cam(yaw, pitch)
            img = render(mesh, cam, f2c, LIGHTS)
            pm = rv.photo_reflectance(s, img, GAIN, f2c, cam, LIGHTS, scene, light_rays=8,
                                      skin_faces=len(mesh[1]) if guard else None)
            errs.append(np.abs(pm.reflectance[pm.usable] / truth[pm.usable] - 1))
        worst[guard] = float(np.concatenate(errs).max())
        if guard:
            assert np.percentile(np.concatenate(errs), 99) < 0.01
    assert worst[True] < 0.15 and worst[False] > 1.0, worst
    # the mask itself: the silhouette and a pixel inside it are not clean, the disc's middle is
    f2c = face_to_cam(0.0, 0.0)
    m = f2c
    clean = rv.clean_pixels(s, m[:3, :3], m[:3, 3], cam, rv._normalised_bounds(cam), -m[:3, :3].T @ m[:3, 3], scene,
                            len(mesh[1]))
    centre = cam.project(CENTRE[None])[0]
    assert clean[int(round(centre[1])), int(round(centre[0]))]
    edge = cam.project(np.array([CENTRE + [RADIUS, 0.0, 0.0]]))[0]
    assert not clean[int(round(edge[1])), int(round(edge[0])) - 1]
