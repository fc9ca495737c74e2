"""usdface.io.colour against colour-science 0.4.7 (the reference it replaces at run time): the sRGB decoding,
the sRGB matrix, blackbody colours (Kang 2002) and the shipped ColorChecker table."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from usdface.errors import UsdFaceError
from usdface.io import colour as C

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import colour


def test_srgb_decode_is_colour_sciences():
    """Bit for bit (as float32, what read_image keeps) on every 8-bit and 16-bit code, as read_image gives them
    (float32 code / (2^n - 1)), and on values around the break point and outside [0, 1]."""
    for bits in (8, 16):
        x = (np.arange(2 ** bits) / np.float32(2 ** bits - 1)).astype(np.float32)
        want = colour.cctf_decoding(np.clip(x, 0, 1), function="sRGB").astype(np.float32)
        np.testing.assert_array_equal(C.srgb_decode(x), want)
    x = np.concatenate([np.linspace(-0.1, 1.1, 10001), 12.92 * 0.0031308 + np.array([-1e-9, 0.0, 1e-9])])
    want = colour.cctf_decoding(np.clip(x, 0, 1), function="sRGB").astype(np.float32)
    np.testing.assert_array_equal(C.srgb_decode(x), want)
    assert C.srgb_decode(x).dtype == np.float32


def test_srgb_matrix_is_colour_sciences():
    s = colour.RGB_COLOURSPACES["sRGB"]
    np.testing.assert_array_equal(C.XYZ_TO_SRGB, s.matrix_XYZ_to_RGB)
    np.testing.assert_array_equal(C.SRGB_TO_XYZ, s.matrix_RGB_to_XYZ)
    xyz = np.random.default_rng(0).uniform(0, 1, (50, 3))
    want = colour.XYZ_to_RGB(xyz, s, s.whitepoint, chromatic_adaptation_transform=None, apply_cctf_encoding=False)
    np.testing.assert_allclose(C.xyz_to_linear_srgb(xyz), want, atol=1e-12)


def test_blackbody_is_colour_sciences():
    kelvin = np.concatenate([np.geomspace(1667, 25000, 400), [2222, 2222.5, 4000, 4000.5, 6500]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        np.testing.assert_allclose(C.blackbody_xy(kelvin), colour.temperature.CCT_to_xy(kelvin, method="Kang 2002"),
                                   atol=1e-12)
    s = colour.RGB_COLOURSPACES["sRGB"]
    for k in (1000.0, 1667.0, 2700.0, 5600.0, 6500.0, 25000.0, 40000.0):
        xyz = colour.xy_to_XYZ(colour.temperature.CCT_to_xy(float(np.clip(k, 1667, 25000)), method="Kang 2002"))
        want = np.clip(colour.XYZ_to_RGB(xyz, s, apply_cctf_encoding=False), 0, None)
        np.testing.assert_allclose(C.blackbody_rgb(k), want, atol=1e-12)
    # a warm light is red-heavy, a cold one blue-heavy, both of unit luminance
    warm, cold = C.blackbody_rgb(2700.0), C.blackbody_rgb(12000.0)
    assert warm[0] > warm[2] and cold[2] > cold[0]
    assert abs(float(C.SRGB_TO_XYZ[1] @ C.blackbody_rgb(6500.0)) - 1.0) < 1e-3


def test_shipped_patch_table_is_colour_sciences():
    shipped = json.loads(C.PATCHES_PATH.read_text())["charts"]
    fresh = C.tabulate_patches()
    assert sorted(shipped) == sorted(fresh) == C.charts()
    for chart in fresh:
        assert sorted(shipped[chart]) == sorted(fresh[chart]), chart
        for name, rgb in fresh[chart].items():
            np.testing.assert_allclose(C.patch_reflectance(name, chart), rgb, atol=1e-12, err_msg=f"{chart}/{name}")
    # the reference sample of the albedo stage: neutral 6.5, of density 0.44, reflects 10^-0.44 = 36 %
    grey = C.patch_reflectance("neutral 6.5 (.44 D)", "ColorChecker N Ohta")
    assert np.all(np.abs(grey - 10 ** -0.44) < 0.01) and np.ptp(grey) < 0.002


def test_names_are_looked_up_as_colour_science_does():
    """Case and punctuation aside, as colour-science's CanonicalMapping (which rig files may have relied on)."""
    want = C.patch_reflectance("neutral 6.5 (.44 D)", "ColorChecker N Ohta")
    for chart, patch in (("colorchecker n ohta", "Neutral 6.5 (.44 D)"), ("colorchecker-n-ohta", "neutral6544d"),
                         ("colorcheckernohta", "neutral 6.5 (.44 d)")):
        np.testing.assert_array_equal(C.patch_reflectance(patch, chart), want)
        sds = colour.SDS_COLOURCHECKERS[chart]
        assert patch in sds  # colour-science finds it too


def test_unknown_chart_or_patch_is_one_line():
    with pytest.raises(UsdFaceError, match="unknown chart 'Nope'.*ColorChecker N Ohta"):
        C.patch_reflectance("white", "Nope", "lights.json")
    with pytest.raises(UsdFaceError, match="has no patch 'mauve'"):
        C.patch_reflectance("mauve", "ColorChecker N Ohta", "lights.json")
