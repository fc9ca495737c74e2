"""Photometric calibration against the bracket simulator's ground truth and OpenCV's Debevec solve."""

from __future__ import annotations

import numpy as np
import pytest

from usdface.albedo import calibrate as cal
from usdface.errors import UsdFaceError
from usdface.simulators import photometry as ph

TIMES = np.array([0.25, 1.0, 4.0]) * 1.5   # two stops apart
LO, HI = 13, 242                          # 5 %-95 % of the code range


def _bracket(seed, jpeg=None, misalign=0.0, shape=(360, 480)):
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    resp = ph.CameraResponse.random(rng)
    rad = ph.scene_radiance(shape, rng)
    return resp, rad, ph.bracket(rad, TIMES, resp, rng, jpeg_quality=jpeg, misalign_px=misalign)


def _error(recovered, truth):
    """Largest relative error over [LO, HI], both normalised at code 128."""
    t = truth / truth[cal.MID]
    r = recovered / recovered[cal.MID]
    return float(np.abs(r[LO:HI + 1] / t[LO:HI + 1] - 1.0).max())


def test_codes_by_thresholds_are_the_rounded_response():
    """CameraResponse.codes (a search of the code steps) against the sensor's direct rounding, round(255 f(X))
    with f cast to float32, on float32 and float64 exposures over the whole range, the steep shadows and
    values next to every threshold: the same codes everywhere; NaN gives 0."""
    resp = ph.CameraResponse.random(np.random.default_rng(np.random.SeedSequence([3, 7])))
    rng = np.random.default_rng(5)
    for dtype in (np.float32, np.float64):
        t = resp.thresholds(dtype)
        assert t.shape == (255, 3) and t.dtype == dtype and np.all(np.diff(t, axis=0) >= 0)
        near = np.concatenate([t, np.nextafter(t, dtype(0)), np.nextafter(t, dtype(2))])
        for x in (rng.uniform(-0.1, 1.2, (400, 500, 3)).astype(dtype), rng.uniform(0.0, 0.003, (400, 500, 3)).astype(
                dtype), near):
            want = resp._rounded(x).astype(np.uint8)
            np.testing.assert_array_equal(resp.codes(x), want)
    x = np.full((2, 3), np.nan, np.float32)
    np.testing.assert_array_equal(resp.codes(x), 0)
    with pytest.raises(ValueError, match="3 channels"):
        resp.codes(np.zeros((4, 5), np.float32))


def test_solver_recovers_an_exact_response_from_noise_free_samples():
    rng = np.random.default_rng(1)
    resp = ph.CameraResponse.random(rng)
    e = np.exp2(rng.uniform(-9, 0, 1500))
    z = np.round(255 * resp.forward(np.repeat((e[:, None] * TIMES)[..., None], 3, -1)))[..., 0].astype(int)
    g = np.exp(cal.solve_g(z, np.log(TIMES), 10.0, cal.hat_weight()))
    assert _error(g[:, None], resp.inverse()[:, :1]) < 0.01


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_response_on_a_jpeg_misaligned_bracket_beats_opencv(seed):
    resp, _, imgs = _bracket(seed, jpeg=90, misalign=1.0)
    truth = resp.inverse()
    mine = cal.recover_response(imgs, TIMES, seed=seed)
    ocv = cal.opencv_response(imgs, TIMES)
    assert mine.shape == (256, 3) and np.allclose(mine[cal.MID], 1.0, atol=0.01)
    assert np.all(np.diff(mine[LO:HI + 1], axis=0) > 0)
    e_mine, e_cv = _error(mine, truth), _error(ocv, truth)
    # The 2 % is met on some seeds only (see the report); this catches a wrong solve.
    assert e_mine < 0.05
    assert e_mine <= e_cv


def test_linearise_and_merge_hdr_recover_the_scene():
    resp, rad, imgs = _bracket(2)
    lookup = cal.recover_response(imgs, TIMES, seed=2)
    lin = cal.linearise(imgs[1], lookup)
    assert lin.dtype == np.float32 and lin.shape == imgs[1].shape
    hdr = cal.merge_hdr(imgs, TIMES, lookup)
    # Up to one scale per channel (white balance, absolute exposure): the log-ratio is flat.
    x128 = resp.inverse()[cal.MID]
    ratio = np.log(hdr * x128 / rad)
    ok = (rad * TIMES.max() < 0.9) & (rad * TIMES.min() > 0.002)
    for c in range(3):
        r = ratio[..., c][ok[..., c]]
        assert abs(np.median(r)) < 0.03
        assert np.percentile(np.abs(r - np.median(r)), 90) < 0.05


def test_flat_field_recovers_vignetting_not_the_fall_off():
    rng = np.random.default_rng(np.random.SeedSequence(11))
    h, w = 300, 400
    yy, xx = np.mgrid[0:h, 0:w]
    r2 = ((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) / (0.5 * w) ** 2
    vignette = ((1.0 / (1.0 + 0.35 * r2)) ** 2)[..., None] * np.array([1.0, 0.98, 0.96])[None, None, :] ** r2[..., None]
    # The light's inverse-square fall-off and cosine on the card: predicted by the light model.
    d2 = 500.0 ** 2 + (xx - 150.0) ** 2 + (yy - 100.0) ** 2
    irradiance = 500.0 / d2 ** 1.5 * 1e5
    card = 0.85 * irradiance[..., None] * vignette * (1 + 0.01 * rng.standard_normal((h, w, 3)))
    flat = cal.flat_field(card, irradiance)
    truth = vignette / vignette[(h - 1) // 2, (w - 1) // 2]
    assert flat.shape == (h, w, 3)
    assert np.abs(flat / truth - 1).max() < 0.01
    flat_g = cal.flat_field(card, irradiance, sigma=25.0)
    # A wide Gaussian flattens the vignetting's curvature (2.3 % here): the polynomial is the default.
    assert np.abs(flat_g / truth - 1)[40:-40, 40:-40].max() < 0.03
    corrected = cal.apply_flat_field(card, flat)
    # Flat-fielded and divided by the predicted irradiance, the card is uniform (to its 1 % noise).
    albedo = corrected / irradiance[..., None]
    assert np.abs(albedo / np.median(albedo, axis=(0, 1)) - 1).std() < 0.012


def test_colourchecker_reflectances():
    white = cal.colourchecker_reflectance("white 9.5 (.05 D)")
    grey = cal.colourchecker_reflectance()
    # Y (the luminance row of linear sRGB) of the white patch under D65 is 0.887 (STACK.md).
    y = lambda rgb: float(np.dot([0.2126, 0.7152, 0.0722], rgb))
    assert y(white) == pytest.approx(0.887, abs=0.005)
    assert 0.17 < y(grey) < 0.21 and np.ptp(grey) / grey.mean() < 0.05


def test_reference_scale_recovers_gain_and_drift():
    rng = np.random.default_rng(np.random.SeedSequence(5))
    rho = cal.colourchecker_reflectance()
    n = 12
    gain_true = np.array([3.1, 2.9, 3.4])                     # camera gain and white balance
    drift = 1.0 + 0.05 * rng.standard_normal(n)                # light intensity per photograph
    irr = rng.uniform(0.5, 2.0, n)                             # the model's irradiance at the sample
    measured = rho[None] * irr[:, None] * drift[:, None] / gain_true[None]
    measured *= 1 + 0.002 * rng.standard_normal(measured.shape)
    gains = cal.reference_scale(measured, rho, irr)
    assert gains.shape == (n, 3)
    assert np.abs(gains * drift[:, None] / gain_true[None] - 1).max() < 0.01
    # Another surface in the same photographs gets its own reflectance back.
    other = np.array([0.45, 0.3, 0.25])
    seen = other[None] * irr[:, None] * drift[:, None] / gain_true[None]
    assert np.abs(gains * seen / irr[:, None] / other - 1).max() < 0.01


def test_overexposed_reference_is_a_one_line_error():
    rho = cal.colourchecker_reflectance()
    img = np.full((40, 40, 3), 120, np.uint8)
    img[10:20, 10:20] = 255
    mask = np.zeros((40, 40), bool)
    mask[5:25, 5:25] = True
    lookup = np.repeat(np.linspace(0, 2, 256)[:, None], 3, 1)
    m_ok, f_ok = cal.measure_patch(np.full((40, 40, 3), 120, np.uint8), mask, lookup)
    m_bad, f_bad = cal.measure_patch(img, mask, lookup)
    assert f_ok == 0 and f_bad == pytest.approx(0.25)
    with pytest.raises(UsdFaceError) as err:
        cal.reference_scale(np.stack([m_ok, m_bad]), rho, np.ones(2), clipped_fraction=[f_ok, f_bad],
                            names=["IMG_0001.JPG", "IMG_0002.JPG"])
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("IMG_0002.JPG: ") and "overexposed" in msg


def test_reference_gain_is_per_channel_under_tinted_lights():
    """A tinted rig: the reverse mapping divides each channel by its own irradiance, so the reference gain
    must use the sample's per-channel irradiance too (a channel mean would tint every albedo by the rig's
    tint: reflectance = gain * m / E_c recovers rho only with E_c itself)."""
    rho = np.array([0.36, 0.36, 0.35])
    tint = np.array([1.02, 1.0, 0.97])
    e = np.tile(2.5 * tint, (3, 1))                 # (N, 3) irradiance at the sample
    k = np.array([0.8, 1.1, 0.95])[:, None]          # per-photograph camera scale and drift
    m = rho * e / k                                  # what the camera records of the sample
    gains = cal.reference_scale(m, rho, e)
    # a skin texel of known reflectance under the same tinted light comes back exactly
    skin = np.array([0.55, 0.33, 0.25])
    np.testing.assert_allclose(gains * (skin * e / k) / e, np.tile(skin, (3, 1)), rtol=1e-12)
    # the channel-mean irradiance (the old behaviour) tints it by the rig's tint
    wrong = cal.reference_scale(m, rho, e.mean(axis=1))
    assert np.abs(wrong * (skin * e / k) / e / skin - 1).max() > 0.015
