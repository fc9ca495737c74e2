"""The response calibration on a hand-held camera's JPEG bracket: EXIF times, alignment, clipping."""

from __future__ import annotations

import numpy as np
import pytest

from usdface.albedo import calibrate as cal
from usdface.errors import UsdFaceError
from usdface.io import image
from usdface.simulators import photometry as ph

LABELS = np.array([1 / 60, 1 / 15, 1 / 4])       # what the camera writes in EXIF
TRUE = np.array([2.0 ** -6, 2.0 ** -4, 2.0 ** -2])  # what its shutter does (third stops of 1 s)
LO, HI = 10, 245


def _error(recovered, truth, lo=LO, hi=HI):
    t = truth / truth[cal.MID]
    r = recovered / recovered[cal.MID]
    return float(np.abs(r[lo:hi + 1] / t[lo:hi + 1] - 1.0).max())


def test_shutter_times_are_the_cameras_third_stops():
    assert np.allclose(cal.shutter_times(LABELS), TRUE)
    assert np.allclose(cal.shutter_times([1 / 125, 1 / 100, 1 / 50, 0.3, 2.5]),
                       2.0 ** (np.array([-21, -20, -17, -5, 4]) / 3))
    assert np.allclose(cal.shutter_times([1 / 90, 1 / 45], step=0.5), 2.0 ** np.array([-6.5, -5.5]))
    assert np.allclose(cal.shutter_times(LABELS, step=None), LABELS)


@pytest.mark.parametrize("shape", [(7, 5), (120, 160)])
def test_the_scenes_fft_gaussian_is_scipys_reflect_filter(shape):
    """The scene's smooth fields by FFT over the mirrored image are scipy's gaussian_filter in
    "reflect" mode, for small sigmas, large ones, and kernels wider than the image."""
    from scipy.ndimage import gaussian_filter

    x = np.random.default_rng(1).standard_normal(shape)
    for sigma in (0.7, 3.0, shape[0] / 4, 3.0 * shape[0]):
        want = gaussian_filter(x, sigma, mode="reflect")
        np.testing.assert_allclose(ph._gaussian_reflect(x, sigma), want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_align_bracket_undoes_integer_shifts():
    rng = np.random.default_rng(np.random.SeedSequence(4))
    resp = ph.CameraResponse.random(rng)
    rad = ph.scene_radiance((240, 320), rng)
    base = [ph.expose(rad, t * 20, resp, rng) for t in TRUE]
    moved = [base[0][5:205, 1:301], base[1][3:203, 4:304], base[2][0:200, 6:306]]   # hand-held: the frame moves
    aligned, shifts = cal.align_bracket(moved)
    # Exposure j shows the scene's (x, y) at (x - x0_j, y - y0_j): the shift that brings it onto the middle
    # exposure is the difference of the crop offsets, (x0_j - x0_1, y0_j - y0_1).
    assert shifts.tolist() == [[-3, 2], [0, 0], [2, -3]]
    assert aligned.shape == (3, 195, 295, 3)
    direct = np.stack([b[5:200, 6:301] for b in base])   # the part all three see, in the scene's pixels
    assert np.array_equal(aligned, direct)


def test_clipped_neighbourhoods_and_moving_pixels_give_no_samples():
    rng = np.random.default_rng(0)
    h, w = 120, 160
    ramp = np.tile(np.linspace(20, 200, w), (h, 1))
    imgs = np.stack([np.clip(ramp * k, 0, 255) for k in (0.5, 1.0, 1.6)]).round().astype(np.uint8)
    imgs = np.repeat(imgs[..., None], 3, axis=-1)
    imgs[:, 40:60, 20:40] = np.array([200, 120, 60], np.uint8)[:, None, None, None]   # darker as exposure grows
    near = cal._near_clipped(imgs, 4, 250, 5)
    clipped = np.any(imgs >= 250, axis=-1)
    assert near[clipped].all() and not near[~clipped].all()
    idx = cal.select_samples(imgs, 1, 500, rng, usable=~near.reshape(3, -1), monotone_tolerance=6,
                             order=np.arange(3))
    ys, xs = np.divmod(idx, w)
    assert idx.size > 100
    assert not np.any((ys >= 40) & (ys < 60) & (xs >= 20) & (xs < 40))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_hand_held_jpeg_bracket_read_from_files(tmp_path, seed):
    """Three sharpened camera JPEGs 2 stops apart, up to 2 px apart, clipped highlights, times only in
    EXIF (as labels): read back, snapped to the shutter's stops, aligned; the response is within 5 % of
    the truth over codes 13..242 and beats OpenCV's solve on the same files."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 12]))
    resp = ph.CameraResponse.random(rng)
    rad = ph.scene_radiance((480, 640), rng)
    imgs = ph.bracket(rad, TRUE * 24, resp, rng, jpeg_quality=100, misalign_px=2.0, sharpen=0.5)
    paths = []
    for k, (img, label) in enumerate(zip(imgs, LABELS)):
        paths.append(image.write_jpeg(img, tmp_path / f"IMG_{k:04d}.JPG", 92,
                                      exif={"ExposureTime": label, "FNumber": 8.0, "Make": "usdface"}))
    photos, labels = image.read_bracket(paths)
    assert np.allclose(labels, LABELS, rtol=1e-4)
    times = cal.shutter_times(labels)
    assert np.allclose(times, TRUE, rtol=1e-6)
    assert np.mean(photos[2] >= 250) > 0.05          # the long exposure clips
    truth = resp.inverse()
    mine = cal.recover_response(photos, times, seed=seed)
    ocv = cal.opencv_response(photos, times)
    plain = cal.recover_response(photos, times, seed=seed, align=False, clip_margin=0, monotone_tolerance=None)
    e_mine, e_cv, e_plain = (_error(r, truth, 13, 242) for r in (mine, ocv, plain))
    assert e_mine < 0.05
    assert e_mine < e_cv and e_mine <= e_plain + 0.005


def test_a_bracket_without_exif_times_is_a_one_line_error(tmp_path):
    img = np.full((20, 30, 3), 128, np.uint8)
    a = image.write_jpeg(img, tmp_path / "a.jpg", exif={"ExposureTime": 0.01})
    b = image.write_jpeg(img, tmp_path / "b.jpg")
    with pytest.raises(UsdFaceError) as err:
        image.read_bracket([a, b])
    assert str(err.value).startswith(str(b)) and "ExposureTime" in str(err.value) and "\n" not in str(err.value)
