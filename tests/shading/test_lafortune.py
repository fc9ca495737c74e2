"""The numpy Lafortune reference: the formula, reciprocity, the sampling density, and energy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from usdface.errors import UsdFaceError
from usdface.shading import (SKIN, LafortuneParams, directional_albedo, energy_clamped, evaluate, mixture_weights,
                             pdf, sample, sampling_density)
from usdface.shading.lafortune import hemisphere_quadrature


def normalised_lobe(cxy, cz, n, reflectance=0.9):
    """A single lobe scaled so that its peak is ``reflectance (n + 2) / (2 pi)`` for ``|C * wi| = 1``.

    For ``|Cx| = |Cy| = |Cz|`` the lobe is then a normalised Phong lobe: its albedo is
    ``reflectance`` at normal incidence and less elsewhere (the horizon cuts it).
    """
    k = (reflectance * (n + 2) / (2 * np.pi)) ** (1.0 / n)
    return LafortuneParams.single_lobe(cxy * k, cz * k, n)


#: Parameter sets used throughout: the measured skin and single lobes, sharp and broad,
#: mirror-like (forward), retro-reflective and off-specular, with and without a diffuse term.
SETS = {
    "skin": SKIN,
    "sharp": normalised_lobe(-1, 1, 64),
    "broad": normalised_lobe(-1, 1, 3),
    "retro": normalised_lobe(1, 1, 20),
    "offspecular": LafortuneParams.single_lobe(-1.05, 0.95, 12, rho_d=0.3),
}


def directions(n, rng, upper=True):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if upper:
        v[:, 2] = np.abs(v[:, 2])
    return v


def spherical(theta_deg, phi_deg=0.0):
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return np.stack(np.broadcast_arrays(np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)), axis=-1)


# ---------------------------------------------------------------------------------------------------
# The formula


def direct_formula(params, wi, wo, albedo, spec):
    """f for one pair of directions, written out with scalars (independent of the vectorised code)."""
    if wi[2] <= 0 or wo[2] <= 0:
        return [0.0, 0.0, 0.0]
    out = []
    for c in range(3):
        f = albedo[c] / math.pi
        for i in range(params.lobe_count):
            base = (params.cx[i, c] * wi[0] * wo[0] + params.cy[i, c] * wi[1] * wo[1]
                    + params.cz[i, c] * wi[2] * wo[2])
            if base > 0:
                f += spec * base ** params.n[i, c]
        out.append(f)
    return out


@pytest.mark.parametrize("name", SETS)
def test_evaluate_matches_direct_formula(name):
    rng = np.random.default_rng(1)
    params = SETS[name]
    wi, wo = directions(300, rng, upper=False), directions(300, rng, upper=False)
    albedo, spec = rng.uniform(0, 0.8, (300, 3)), rng.uniform(0, 2, 300)
    got = evaluate(params, wi, wo, albedo, spec)
    want = np.array([direct_formula(params, *args) for args in zip(wi, wo, albedo, spec)])
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)


def test_default_albedo_is_rho_d_and_specular_scales_lobes():
    rng = np.random.default_rng(2)
    wi, wo = directions(50, rng), directions(50, rng)
    lobes = evaluate(SKIN, wi, wo) - SKIN.rho_d / np.pi
    np.testing.assert_allclose(evaluate(SKIN, wi, wo, albedo=[0.1, 0.2, 0.3], specular=2.5),
                               np.array([0.1, 0.2, 0.3]) / np.pi + 2.5 * lobes, rtol=1e-12)


def test_lobe_conventions_mirror_and_retro():
    wi = spherical(40.0, 30.0)[None]
    mirror = wi * [-1, -1, 1]
    wos = np.concatenate([mirror, wi, spherical(40.0, 120.0)[None]])
    f_mirror = evaluate(LafortuneParams.single_lobe(-1, 1, 50), np.repeat(wi, 3, 0), wos)[:, 0]
    f_retro = evaluate(LafortuneParams.single_lobe(1, 1, 50), np.repeat(wi, 3, 0), wos)[:, 0]
    assert f_mirror[0] == pytest.approx(1.0) and f_mirror[1] < 1e-3 and f_mirror[2] < 1e-3
    assert f_retro[1] == pytest.approx(1.0) and f_retro[0] < 1e-3


def test_one_sided():
    rng = np.random.default_rng(3)
    up, down = directions(40, rng), -directions(40, rng)
    for params in SETS.values():
        assert not np.any(evaluate(params, up, down)) and not np.any(evaluate(params, down, up))
        assert not np.any(pdf(params, up, down)) and not np.any(pdf(params, down, up))


@pytest.mark.parametrize("name", SETS)
def test_reciprocity(name):
    rng = np.random.default_rng(4)
    wi, wo = directions(2000, rng), directions(2000, rng)
    spec = rng.uniform(0, 2, 2000)
    a, b = evaluate(SETS[name], wi, wo, specular=spec), evaluate(SETS[name], wo, wi, specular=spec)
    assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(a)))


def test_invalid_parameters_raise():
    with pytest.raises(UsdFaceError, match="exponents must be positive"):
        LafortuneParams.single_lobe(-1, 1, 0.0)
    with pytest.raises(UsdFaceError, match="cx, cy, cz, n"):
        LafortuneParams(rho_d=0.5, cx=np.zeros((2, 3)), cy=np.zeros((3, 3)), cz=np.zeros((2, 3)), n=np.ones((2, 3)))


# ---------------------------------------------------------------------------------------------------
# Sampling


def test_mixture_weights():
    rng = np.random.default_rng(5)
    wi = directions(100, rng)
    w = mixture_weights(SKIN, wi)
    assert w.shape == (100, 10)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-14)
    assert np.all(w >= 0)
    # at normal incidence lobe 1 (Cz < 0) points into the surface and is never chosen
    w0 = mixture_weights(SKIN, [[0, 0, 1]])
    assert np.all(w0[0, 1:4] == 0) and w0[0, 0] > 0.5
    # no diffuse term, lobe entirely below the horizon: fall back to the diffuse sampler
    w1 = mixture_weights(LafortuneParams.single_lobe(1, -1, 5), [[0, 0, 1]])
    np.testing.assert_array_equal(w1, [[1, 0, 0, 0]])


def sphere_quadrature(n_theta=160, n_phi=320):
    d, w = hemisphere_quadrature(n_theta, n_phi)
    return np.concatenate([d, d * [1, 1, -1]]), np.concatenate([w, w])


@pytest.mark.parametrize("name", SETS)
@pytest.mark.parametrize("theta", [0.0, 50.0, 85.0])
def test_density_integrates_to_one_and_pdf_to_valid_fraction(name, theta):
    params = SETS[name]
    dirs, weights = sphere_quadrature()
    wi = np.broadcast_to(spherical(theta, 20.0), dirs.shape)
    total = np.sum(sampling_density(params, wi, dirs) * weights)
    assert total == pytest.approx(1.0, abs=0.01)
    upper = np.sum(pdf(params, wi, dirs) * weights)

    rng = np.random.default_rng(6)
    n = 100_000
    wo, p, valid = sample(params, np.broadcast_to(wi[0], (n, 3)), rng.random(n), rng.random((n, 2)))
    frac = valid.mean()
    assert abs(frac - upper) < 5 * math.sqrt(max(frac * (1 - frac), 1e-4) / n) + 0.002
    np.testing.assert_allclose(p[valid], pdf(params, np.broadcast_to(wi[0], (n, 3))[valid], wo[valid]),
                               rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(wo, axis=1), 1.0, rtol=1e-12)


def chi2_sample_test(params, wi, n=200_000, bins=(24, 48), seed=7, model=None):
    """Pearson chi^2 of sample(params) against pdf(model) (default params) on a (cos theta, phi) grid; the p-value.

    Expected counts: the pdf integrated over each cell with a 6 x 6 Gauss-Legendre rule per cell.
    Cells with expected count < 5 are pooled (sorted by expectation, merged until each pool has >= 5).
    """
    rng = np.random.default_rng(seed)
    wo, _, valid = sample(params, np.broadcast_to(wi, (n, 3)), rng.random(n), rng.random((n, 2)))
    wo = wo[valid]
    mu = np.clip(wo[:, 2], 0, 1 - 1e-15)
    phi = np.mod(np.arctan2(wo[:, 1], wo[:, 0]), 2 * np.pi)
    nb_mu, nb_phi = bins
    observed = np.histogram2d(mu, phi, bins=bins, range=[[0, 1], [0, 2 * np.pi]])[0].ravel()

    x, wx = np.polynomial.legendre.leggauss(6)
    cell_mu = (np.arange(nb_mu)[:, None] + (x[None] + 1) / 2) / nb_mu  # (nb_mu, 6)
    cell_phi = (np.arange(nb_phi)[:, None] + (x[None] + 1) / 2) * (2 * np.pi / nb_phi)
    m, p = cell_mu[:, None, :, None], cell_phi[None, :, None, :]
    m, p = np.broadcast_arrays(m, p)
    s = np.sqrt(1 - m ** 2)
    d = np.stack([s * np.cos(p), s * np.sin(p), m], axis=-1).reshape(-1, 3)
    dens = pdf(params if model is None else model, np.broadcast_to(wi, d.shape), d).reshape(nb_mu, nb_phi, 6, 6)
    w2 = (wx[:, None] * wx[None]) / 4 * (1 / nb_mu) * (2 * np.pi / nb_phi)
    expected = (dens * w2).sum(axis=(2, 3)).ravel() * n

    order = np.argsort(expected)
    e, o = expected[order], observed[order]
    assert not np.any((e == 0) & (o > 0)), "samples in a cell of zero density"
    pooled_e, pooled_o, acc_e, acc_o = [], [], 0.0, 0.0
    for ei, oi in zip(e, o):
        acc_e += ei
        acc_o += oi
        if acc_e >= 5:
            pooled_e.append(acc_e)
            pooled_o.append(acc_o)
            acc_e = acc_o = 0.0
    if acc_e > 0 and pooled_e:
        pooled_e[-1] += acc_e
        pooled_o[-1] += acc_o
    pe, po = np.array(pooled_e), np.array(pooled_o)
    # the valid-sample fraction is part of the model: the last "cell" is the rejected mass
    pe = np.append(pe, n - expected.sum())
    po = np.append(po, n - valid.sum())
    keep = pe > 0
    chi2 = np.sum((po[keep] - pe[keep]) ** 2 / pe[keep])
    return stats.chi2.sf(chi2, keep.sum() - 1)


CHI2_CASES = [(name, theta) for name in SETS for theta in (0.0, 45.0, 80.0)]


@pytest.mark.parametrize("name,theta", CHI2_CASES)
def test_sample_distribution_matches_pdf(name, theta):
    p_value = chi2_sample_test(SETS[name], spherical(theta, 10.0))
    alpha = 1 - (1 - 0.01) ** (1 / len(CHI2_CASES))  # Sidak: 1 % for the whole family
    assert p_value > alpha


def test_chi2_rejects_a_wrong_pdf():
    """Negative control: samples of an n = 64 lobe tested against the pdf of n = 48 must fail."""
    p_value = chi2_sample_test(normalised_lobe(-1, 1, 64), spherical(45.0), model=normalised_lobe(-1, 1, 48))
    assert p_value < 1e-6


# ---------------------------------------------------------------------------------------------------
# Energy (white furnace)

THETAS = np.array([0.0, 15, 30, 45, 60, 70, 75, 80, 85, 88, 89.5, 89.999])


@pytest.mark.parametrize("name", SETS)
def test_white_furnace(name):
    """Directional albedo <= 1 for every set (the skin fit as measured; the single lobes by construction)."""
    a = directional_albedo(SETS[name], spherical(THETAS, 0.0))
    assert np.all(a >= 0)
    assert a.max() < 1.0


def test_skin_albedo_measured():
    """The measured fit's white-furnace values (quoted in usdface/shading/skin.py)."""
    a = directional_albedo(SKIN, spherical(THETAS, 0.0))
    np.testing.assert_allclose(a[0], [0.45972, 0.32381, 0.35355], atol=1e-5)
    np.testing.assert_allclose(a[-1], [0.70612, 0.57372, 0.57975], atol=1e-4)
    assert np.all(np.diff(a, axis=0) > 0)  # rises monotonically towards grazing
    # isotropic: the azimuth of wi does not matter
    np.testing.assert_allclose(directional_albedo(SKIN, spherical(THETAS[::3], 37.0)), a[::3], rtol=1e-9)
    # the diffuse part alone integrates to rho_d (checks the quadrature)
    rho_only = LafortuneParams(SKIN.rho_d, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    np.testing.assert_allclose(directional_albedo(rho_only, spherical(THETAS[:3])), np.tile(SKIN.rho_d, (3, 1)),
                               rtol=1e-12)
    clamped = energy_clamped(SKIN)  # conserving already: left unchanged
    assert all(np.array_equal(getattr(clamped, k), getattr(SKIN, k)) for k in ("rho_d", "cx", "cy", "cz", "n"))


def test_normalised_lobe_albedo_at_normal_incidence():
    """A normalised Phong lobe about the normal integrates to its reflectance: 2 pi / (n + 2) exactly."""
    for n in (3, 20, 64):
        a = directional_albedo(normalised_lobe(-1, 1, n, reflectance=0.9), [[0, 0, 1]])
        np.testing.assert_allclose(a, 0.9, rtol=1e-9)


def test_energy_clamped_fixes_an_energy_creating_fit():
    """An off-specular lobe with |Cxy| > Cz grows towards grazing and creates energy; the clamp removes it."""
    raw = LafortuneParams.single_lobe(-1.3, 0.9, 8, rho_d=0.3)
    wi = spherical(np.linspace(0.0, 89.99, 57), 23.0)  # not the clamp's own angles
    a_raw = directional_albedo(raw, wi)
    assert a_raw.max() > 1.4  # measured: 1.478 at grazing (0.570 at normal incidence)
    clamped = energy_clamped(raw)
    a = directional_albedo(clamped, wi)
    assert a.max() <= 1.0 + 1e-6  # quadrature agrees with a 4x finer one to 1e-8
    assert a.max() > 0.99  # scaled down only as far as needed
    np.testing.assert_allclose(clamped.rho_d, raw.rho_d)
    # the clamp only scales lobe values: the shape is kept and reciprocity holds
    rng = np.random.default_rng(9)
    u, v = directions(500, rng), directions(500, rng)
    lobes_raw, lobes_clamped = evaluate(raw, u, v, albedo=0.0), evaluate(clamped, u, v, albedo=0.0)
    lit = lobes_raw[:, 0] > 1e-200
    assert lit.sum() > 100
    ratio = lobes_clamped[lit] / lobes_raw[lit]
    np.testing.assert_allclose(ratio, np.broadcast_to(ratio[0], ratio.shape), rtol=1e-9)
    assert ratio[0, 0] < 1
    np.testing.assert_allclose(evaluate(clamped, u, v), evaluate(clamped, v, u), rtol=1e-12)
