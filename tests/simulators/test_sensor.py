"""The simulator's lens and sensor: a photograph puts a point where Camera.project says."""

import numpy as np
import pytest

from usdface.io.capture import Camera
from usdface.simulators import sensor

pytest.importorskip("cv2", reason="opencv-contrib-python-headless is a pinned dependency; absent only in a broken install")


def _camera():
    return Camera((320, 240), (300.0, 296.0), (167.3, 113.8), np.array([-0.25, 0.08, 0.002, -0.0015, -0.01]))


def _dots(K, size, points, sigma):
    """A pinhole render of Gaussian dots (sigma in render pixels) at the pinhole projections of ``points``."""
    w, h = size
    uv = (points[:, :2] / points[:, 2:]) @ K[:2, :2].T + K[:2, 2]
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.zeros((h, w), np.float32)
    for u, v in uv:  # a handful of dots (test scaffolding, not a hot path)
        img += np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * sigma**2)).astype(np.float32)
    return img


@pytest.mark.parametrize("supersample", [1, 3])
def test_photograph_puts_points_where_the_lens_model_does(supersample):
    cam = _camera()
    K, size = sensor.pinhole_camera_for(cam, supersample)
    assert size[0] % supersample == 0 and size[1] % supersample == 0
    # Points spread over the image, including near its corners (where distortion is largest).
    rng = np.random.default_rng(3)
    px = np.stack([rng.uniform(25, 295, 12), rng.uniform(20, 220, 12)], axis=1)
    xy = cam.undistort_pixels(px)
    pts = np.c_[xy * 500.0, np.full(len(xy), 500.0)]
    img = _dots(K, size, pts, sigma=2.0 * supersample)
    photo = sensor.photograph(img, cam, K, rng, noise=0.0, jpeg_quality=None, response_gamma=1.0, full_well=np.inf)
    assert photo.shape == (240, 320)
    truth = cam.project(pts)
    np.testing.assert_allclose(truth, px, atol=1e-9)
    # Centroid of each dot in the photograph (a window around the truth).
    f = photo.astype(np.float64)
    errs = []
    for u, v in truth:
        x0, y0 = int(round(u)) - 7, int(round(v)) - 7
        win = f[y0:y0 + 15, x0:x0 + 15]
        win = np.maximum(win - np.median(win), 0)
        yy, xx = np.mgrid[y0:y0 + 15, x0:x0 + 15]
        errs.append(np.hypot((win * xx).sum() / win.sum() - u, (win * yy).sum() / win.sum() - v))
    # A wrong pixel-centre convention or a distortion applied the wrong way moves dots by >= 0.5 px.
    assert max(errs) < 0.08, errs


def test_photograph_noise_and_jpeg_are_seeded():
    cam = _camera()
    K, size = sensor.pinhole_camera_for(cam, 2)
    img = np.full((size[1], size[0]), 0.4, np.float32)
    a = sensor.photograph(img, cam, K, np.random.default_rng(1), noise=0.02, jpeg_quality=80)
    b = sensor.photograph(img, cam, K, np.random.default_rng(1), noise=0.02, jpeg_quality=80)
    c = sensor.photograph(img, cam, K, np.random.default_rng(2), noise=0.02, jpeg_quality=80)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # Mid-image: 0.4 ** (1 / 2.2) * 255 = 168.3, noise ~ 0.02 * 255 / 2.2 / 0.4**(1-1/2.2)... a few DN.
    centre = a[100:140, 140:180].astype(np.float64)
    assert abs(centre.mean() - 0.4 ** (1 / 2.2) * 255) < 1.0
    # the noise through the response: slope 255 / 2.2 x 0.4^(1/2.2 - 1) times the read and shot noise = 4.13 DN
    # (4.09-4.31 measured without JPEG); quality 80 smooths it to about three quarters (2.9-3.1 measured)
    want = 255 / 2.2 * 0.4 ** (1 / 2.2 - 1) * np.sqrt(0.02 ** 2 + 0.4 / sensor.FULL_WELL)
    raw = sensor.photograph(img, cam, K, np.random.default_rng(1), noise=0.02, jpeg_quality=None)
    assert abs(raw[100:140, 140:180].astype(np.float64).std() / want - 1.0) < 0.1
    assert 0.6 < centre.std() / want < 0.9


def test_motion_kernel_is_normalised_and_oriented():
    k = sensor.motion_kernel(9.0, 0.0)
    assert abs(k.sum() - 1) < 1e-6
    ys, xs = np.nonzero(k > 1e-6)
    assert np.ptp(ys) <= 1 and 8 <= np.ptp(xs) <= 10
