"""Merging per-photograph reflectance maps (usdface.albedo.merge, paper section 5.1)."""

from collections import namedtuple

import numpy as np
import pytest

from usdface.albedo import merge as mg


def test_weights_are_the_papers():
    cos_i = np.array([[1.0, 0.8, 0.5, 0.3, 0.9, np.nan]])
    cos_e = np.array([[1.0, 0.9, 0.5, 0.9, 0.9, 1.0]])
    usable = np.array([[True, True, True, True, False, True]])
    w = mg.merge_weights(cos_i, cos_e, usable)
    # (cos_i cos_e - 0.2)^4; 0.25 - 0.2 = 0.05; 0.27 - 0.2 = 0.07; unusable and NaN -> 0.
    np.testing.assert_allclose(w[0], [0.8 ** 4, 0.52 ** 4, 0.05 ** 4, 0.07 ** 4, 0.0, 0.0], rtol=1e-12)
    assert mg.merge_weights([[0.4]], [[0.5]], [[True]])[0, 0] == 0.0  # below c: the bracket is negative
    np.testing.assert_allclose(mg.merge_weights([[0.9]], [[0.9]], [[True]], c=0.1, p=2), [[0.71 ** 2]])


def test_merge_is_the_weighted_mean():
    rng = np.random.default_rng(np.random.SeedSequence(7))
    n, m = 6, 500
    refl = rng.uniform(0.1, 0.6, (n, m, 3))
    refl[rng.uniform(size=(n, m)) < 0.2] = np.nan  # unusable in that photograph
    refl[0, :50, 1] = np.nan  # one channel NaN: the whole photograph drops out for that texel
    w = rng.uniform(0, 1, (n, m)) ** 2
    w[:, 400:] = 0.0  # seen by none
    out = mg.merge(refl, w)
    albedo, conf, count = out  # unpacks like the interface's tuple
    ok = np.isfinite(refl).all(axis=2)
    we = np.where(ok, w, 0.0)
    seen = we.sum(0) > 0
    want = np.stack([np.average(np.nan_to_num(refl[..., c][:, seen]), axis=0, weights=we[:, seen])
                     for c in range(3)], -1)
    np.testing.assert_allclose(albedo[seen], want, rtol=1e-6)
    assert np.isnan(albedo[~seen]).all() and (conf[~seen] == 0).all() and (count[~seen] == 0).all()
    np.testing.assert_allclose(conf, we.sum(0), rtol=1e-6)
    np.testing.assert_array_equal(count, (we > 0).sum(0))
    assert albedo.dtype == np.float32 and conf.dtype == np.float32
    with pytest.raises(ValueError):
        mg.merge(refl[:3], w)


def test_weighting_beats_a_uniform_mean_at_grazing_angles():
    """With the error of an estimate growing as the angles graze (noise / (cos_i cos_e), as a
    registration or normal error does), the paper's weight gives a smaller error than a plain mean."""
    rng = np.random.default_rng(np.random.SeedSequence(8))
    n, m = 12, 20000
    truth = rng.uniform(0.2, 0.6, (m, 3))
    cos_i = rng.uniform(0.05, 1.0, (n, m))
    cos_e = rng.uniform(0.05, 1.0, (n, m))
    refl = truth + rng.normal(0, 0.01, (n, m, 3)) / (cos_i * cos_e)[..., None]
    usable = np.ones((n, m), bool)
    paper = mg.merge(refl, mg.merge_weights(cos_i, cos_e, usable))
    uniform = mg.merge(refl, usable.astype(float))
    seen = paper.count > 0
    e_paper = np.abs(paper.albedo[seen] - truth[seen]).mean()
    e_uniform = np.abs(uniform.albedo[seen] - truth[seen]).mean()
    assert e_paper < 0.3 * e_uniform


def test_merge_photo_maps_and_scatter():
    Map = namedtuple("Map", "reflectance cos_i cos_e usable")
    maps = [Map(np.full((4, 3), 0.3, np.float32), np.ones(4), np.ones(4), np.array([1, 1, 0, 0], bool)),
            Map(np.full((4, 3), 0.5, np.float32), np.full(4, 0.6), np.ones(4), np.array([1, 0, 1, 0], bool))]
    out = mg.merge_photo_maps(maps)
    w0, w1 = 0.8 ** 4, 0.4 ** 4
    np.testing.assert_allclose(out.albedo[0], (0.3 * w0 + 0.5 * w1) / (w0 + w1), rtol=1e-6)
    np.testing.assert_allclose(out.albedo[1:3], [[0.3] * 3, [0.5] * 3], rtol=1e-6)
    assert np.isnan(out.albedo[3]).all()
    np.testing.assert_array_equal(out.count, [2, 1, 1, 0])
    img = mg.scatter(np.array([0, 5, 15]), out.confidence[:3], 4, fill=0.0)
    assert img.shape == (4, 4) and img[0, 0] == pytest.approx(w0 + w1) and img[1, 1] == pytest.approx(w0)
    assert img[3, 3] == pytest.approx(w1) and img.sum() == pytest.approx(2 * w0 + 2 * w1)


def test_accumulator_one_photograph_at_a_time_equals_the_stack():
    from usdface.albedo.merge import Accumulator, merge, merge_weights

    rng = np.random.default_rng(3)
    n, m = 5, 1000
    r = rng.uniform(0.1, 0.7, (n, m, 3))
    r[rng.random((n, m)) < 0.2] = np.nan
    w = merge_weights(rng.random((n, m)), rng.random((n, m)), rng.random((n, m)) < 0.9)
    acc = Accumulator(m)
    for k in range(n):
        acc.add(r[k], w[k])
    a, b = acc.result(), merge(r, w)
    np.testing.assert_array_equal(a.count, b.count)
    np.testing.assert_allclose(a.confidence, b.confidence)
    np.testing.assert_allclose(a.albedo, b.albedo, equal_nan=True)
    # and it is the weighted mean: check one texel by hand
    k = int(np.flatnonzero(b.count >= 2)[0])
    ok = np.isfinite(r[:, k, 0]) & (w[:, k] > 0)
    np.testing.assert_allclose(a.albedo[k], (w[ok, k, None] * r[ok, k]).sum(0) / w[ok, k].sum(), rtol=1e-6)
    with pytest.raises(ValueError):
        acc.add(r[0, :10], w[0])
