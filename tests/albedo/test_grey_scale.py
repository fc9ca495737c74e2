"""The response's correction from a grey scale (usdface.albedo.calibrate.grey_scale_correction): a curve
off by a smooth factor, read through patches of known reflectance in several photographs, against the true
curve; and lights.json's grey_scale."""

import json

import numpy as np
import pytest

from usdface.albedo import calibrate
from usdface.errors import UsdFaceError


def _curves():
    """A true inverse response (256, 3) (a gamma curve with a toe) and an estimate off by a smooth factor of
    up to 5 % (what a bracket's solve leaves), both 1 at code 128."""
    codes = np.arange(256.0)[:, None] / 255.0
    true = (codes ** np.array([2.1, 2.2, 2.35]) + 0.002 * codes) / ((128 / 255) ** np.array([2.1, 2.2, 2.35])
                                                                    + 0.002 * 128 / 255)
    u = np.log(np.maximum(true, 1e-6))
    est = true * np.exp(0.03 * u - 0.012 * u ** 2 + np.array([0.0, 0.01, -0.01]) * u)
    return true, est / est[128]


def test_the_correction_recovers_the_curve_between_the_patches():
    true, est = _curves()
    rng = np.random.default_rng(np.random.SeedSequence(4))
    rho = np.array([0.36, 0.59, 0.20, 0.09])[:, None] * np.ones(3)
    e = np.array([1.0, 0.98, 1.01, 0.99])[:, None] * np.array([1.0, 1.02, 0.97])
    n = 12
    drift = rng.uniform(0.95, 1.05, (n, 1, 1))
    exposure = 2.2 * rho[None] * e[None] * drift  # (N, K, 3) true relative exposure (1 = code 128's)
    inv = lambda x, c: np.interp(x, true[:, c], np.arange(256.0))  # noqa: E731  true exposure -> code
    # each reading the mean over a patch's 400 pixels of noisy 8-bit codes (the noise dithers the rounding)
    noisy = inv_all = np.stack([inv(exposure[..., c], c) for c in range(3)], -1)
    noisy = np.round(inv_all[..., None] + rng.normal(0.0, 1.5, inv_all.shape + (400,)))
    codes = noisy.mean(axis=-1)
    readings = np.stack([np.interp(noisy[..., c, :], np.arange(256.0), est[:, c]).mean(axis=-1)
                         for c in range(3)], -1)
    corr = calibrate.grey_scale_correction(readings, np.ones(readings.shape, bool), rho, e)
    fixed = calibrate.corrected_response(est, corr)
    lo, hi = int(codes.min()), int(codes.max())
    span = slice(lo, hi + 1)
    shape_error = lambda r: float(np.abs(r / np.median(r, axis=0) - 1).max())  # noqa: E731  (a scale is free)
    before, after = shape_error(est[span] / true[span]), shape_error(fixed[span] / true[span])
    # the estimate's shape is 8 % off across the patches' codes; corrected, 0.1 % in the middle, 1.3 % at the ends
    assert before > 0.05 and after < 0.2 * before and after < 0.015, (before, after)
    assert corr.patches == 4 and np.all(corr.worst > 0.005)
    # beyond the patches' span the correction is held, not extrapolated: the curve stays increasing
    assert np.all(np.diff(fixed, axis=0) > 0) and np.allclose(fixed[128], 1.0)


def test_the_correction_needs_two_patches_and_refuses_a_fold():
    rho = np.array([[0.36] * 3])
    with pytest.raises(ValueError, match="fewer than two"):
        calibrate.grey_scale_correction(np.full((3, 1, 3), 0.5), np.ones((3, 1, 3), bool), rho, np.ones(1))
    true, _ = _curves()
    bad = calibrate.GreyScaleCorrection(np.array([[-3.0]] * 3), np.zeros(3), np.full(3, -5.0), np.full(3, 1.0),
                                        np.zeros(3), np.zeros(3), 2)
    with pytest.raises(ValueError, match="fold back"):
        calibrate.corrected_response(true, bad)


def test_lights_json_grey_scale(tmp_path):
    from usdface.io.lights import read_lights, write_lights

    quad = [[100, 40, 800], [140, 40, 800], [140, 0, 800], [100, 0, 800]]
    base = {"usdface": "lights", "units": "mm", "lights": [{"name": "a", "shape": "point", "position": [0, 0, 0]}]}
    path = tmp_path / "lights.json"
    path.write_text(json.dumps({**base, "reference_sample": {"patch": "neutral 6.5 (.44 D)", "corners": quad},
                                "grey_scale": [{"patch": "neutral 8 (.23 D)", "corners": quad},
                                               {"reflectance": [0.2, 0.2, 0.2], "corners": quad}]}))
    rig = read_lights(path)
    assert len(rig.grey_scale) == 2 and np.allclose(rig.grey_scale[1].reflectance, 0.2)
    again = read_lights(write_lights(rig, tmp_path / "again.json"))
    assert [g.name for g in again.grey_scale] == [g.name for g in rig.grey_scale]
    path.write_text(json.dumps({**base, "grey_scale": [{"patch": "neutral 8 (.23 D)", "corners": quad}]}))
    with pytest.raises(UsdFaceError, match="no 'reference_sample'"):
        read_lights(path)
    path.write_text(json.dumps({**base, "reference_sample": {"patch": "neutral 6.5 (.44 D)", "corners": quad},
                                "grey_scale": {"patch": "x"}}))
    with pytest.raises(UsdFaceError, match="must be a list"):
        read_lights(path)
    path.write_text(json.dumps({**base, "reference_sample": {"patch": "neutral 6.5 (.44 D)", "corners": quad},
                                "grey_scale": [{"patch": "neutral 8 (.23 D)", "corners": quad[:3]}]}))
    with pytest.raises(UsdFaceError, match=r"grey_scale\[0\]"):
        read_lights(path)
