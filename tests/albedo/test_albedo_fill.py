"""Hole filling and the chart's gutter (usdface.albedo.fill) on a smooth known field with holes,
against the field itself and against OpenImageIO's fillholes_pushpull (an independent push-pull)."""

import numpy as np
import pytest
from scipy import ndimage

from usdface.albedo.fill import fill_holes, push_pull

S = 256


@pytest.fixture(scope="module")
def field():
    """A smooth 3-channel field (sinusoids, a ramp, a quadratic), a disc chart, two holes in it (one
    12 % of the chart across, one thin ellipse) and one touching the chart's border (data nearly all round it:
    filled by the spline, as the closed ones; the open holes' own tests are below)."""
    yy, xx = np.mgrid[0:S, 0:S] / S
    f = np.stack([0.4 + 0.2 * np.sin(2 * np.pi * xx * 1.5 + 0.3) * np.cos(2 * np.pi * yy) + 0.1 * xx,
                  0.3 + 0.1 * yy ** 2, 0.2 + 0.05 * np.cos(3 * xx + 2 * yy)], -1)
    chart = (xx - 0.5) ** 2 + (yy - 0.5) ** 2 < 0.4 ** 2
    holes = (((xx - 0.45) ** 2 + (yy - 0.5) ** 2 < 0.08 ** 2) | ((xx - 0.7) ** 2 / 4 + (yy - 0.3) ** 2 < 0.03 ** 2)
             | ((xx - 0.5) ** 2 + (yy - 0.86) ** 2 < 0.045 ** 2)) & chart
    known = chart & ~holes
    img = np.where(known[..., None], f, np.nan).astype(np.float32)
    return f, chart, holes, known, img


def _kink(out, f, holes, chart):
    """The largest change of the second difference (out - truth) over texel triples in the chart that
    straddle a hole's border: a step or a crease at the seam shows here, a C1 fill leaves ~ the
    truth's own curvature error."""
    worst = 0.0
    for ax in (0, 1):
        mixed = (np.diff(holes.astype(int), 2, axis=ax) != 0) & (np.diff(chart.astype(int), 2, axis=ax) == 0)
        mixed &= np.take(chart, np.arange(chart.shape[ax] - 2), axis=ax)
        worst = max(worst, float(np.abs(np.diff(out - f, 2, axis=ax))[mixed].max()))
    return worst


def _oiio(img, known):
    import OpenImageIO as oiio

    rgba = np.concatenate([np.nan_to_num(img) * known[..., None], known[..., None]], -1).astype(np.float32)
    res = oiio.ImageBufAlgo.fillholes_pushpull(oiio.ImageBuf(rgba))
    return res.get_pixels(oiio.FLOAT)[..., :3].astype(np.float64)


def test_filled_close_to_field_and_smooth(field):
    f, chart, holes, known, img = field
    out, filled = fill_holes(img, known, chart, tension=0.0)  # the pure thin plate
    assert out.dtype == np.float32 and out.shape == img.shape
    np.testing.assert_array_equal(out[known], img[known])  # the measured texels are untouched
    assert np.array_equal(filled, ~known)  # holes and the whole gutter (pad=None)
    err = np.abs(out - f)[holes]
    # The field spans ~0.5 over the texture; the biggest hole is 40 texels across.
    assert err.max() < 0.005 and np.sqrt((err ** 2).mean()) < 0.0015
    # C1 at the seam: the second difference across the border changes no more than the field's own
    # (max |d2 f| is 2.7e-4 per texel^2); a value step of 0.001 alone would give 0.001 here.
    assert _kink(out, f, holes, chart) < 2e-4
    # The default (a little tension, for textured albedo): still close and C1.
    out, _ = fill_holes(img, known, chart)
    assert np.abs(out - f)[holes].max() < 0.025 and _kink(out, f, holes, chart) < 1e-3


def test_against_oiio_pushpull(field):
    """Our push-pull is a push-pull (errors like OpenImageIO's); the biharmonic fill is 10x closer to
    the truth and has no crease at the seams, which OIIO's and the harmonic fill do."""
    f, chart, holes, known, img = field
    theirs = _oiio(img, known)
    np.testing.assert_allclose(theirs[known], img[known], atol=1e-6)
    rms = lambda out: float(np.sqrt(((out - f)[holes] ** 2).mean()))
    pp, _ = fill_holes(img, known, chart, method="pushpull")
    harm, _ = fill_holes(img, known, chart, method="harmonic")
    bih, _ = fill_holes(img, known, chart, tension=0.0)
    default, _ = fill_holes(img, known, chart)
    assert 0.5 < rms(pp) / rms(theirs) < 2.0
    assert rms(bih) < 0.1 * rms(theirs) and rms(bih) < 0.1 * rms(harm)
    assert _kink(bih, f, holes, chart) < 0.05 * min(_kink(theirs, f, holes, chart), _kink(harm, f, holes, chart))
    assert rms(default) < 0.5 * rms(theirs) and _kink(default, f, holes, chart) < 0.2 * _kink(theirs, f, holes, chart)


def test_linear_ramp_is_exact():
    yy, xx = np.mgrid[0:64, 0:64].astype(np.float64)
    ramp = (0.01 * xx - 0.02 * yy + 0.5)[..., None]
    chart = np.ones((64, 64), bool)
    known = np.ones_like(chart)
    known[20:40, 10:30] = False
    for method, tension in (("biharmonic", 0.0), ("biharmonic", 0.03), ("harmonic", 0.0)):
        out, _ = fill_holes(np.where(known[..., None], ramp, np.nan), known, chart, method=method, tension=tension)
        np.testing.assert_allclose(out, ramp, atol=1e-9)


def test_gutter_keeps_mipmaps_from_black(field):
    f, chart, holes, known, img = field
    out, _ = fill_holes(img, known, chart)
    assert np.isfinite(out).all()
    # Next to the chart the gutter continues it (a step of at most a few texels' gradient).
    ring = ndimage.binary_dilation(chart) & ~chart
    assert np.abs(out - f)[ring].max() < 0.02
    # Every mip level (2x2 box averages) stays within the field's range: no block mixes in black.
    lo, hi = f.reshape(-1, 3).min(0), f.reshape(-1, 3).max(0)
    m = out.astype(np.float64)
    while m.shape[0] > 1:
        m = m.reshape(m.shape[0] // 2, 2, m.shape[1] // 2, 2, 3).mean(axis=(1, 3))
        assert (m > lo - 0.05).all() and (m < hi + 0.05).all()
    # A finite pad: the gutter is pad texels wide, 0 beyond.
    padded, filled = fill_holes(img, known, chart, pad=4)
    dist = ndimage.distance_transform_cdt(~chart, metric="chessboard")
    np.testing.assert_array_equal(padded[(dist > 0) & (dist <= 4)], out[(dist > 0) & (dist <= 4)])
    assert (padded[dist > 4] == 0).all() and not filled[dist > 4].any()


def test_deterministic_and_checked(field):
    f, chart, holes, known, img = field
    a, ma = fill_holes(img, known, chart)
    b, mb = fill_holes(img.copy(), known.copy(), chart.copy())
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ma, mb)
    # Single channel in, single channel out; a NaN marked known counts as a hole.
    k2 = known.copy()
    img1 = img[..., 0].copy()
    img1[holes] = np.nan
    k2[holes] = True
    one, m1 = fill_holes(img1, k2, chart)
    np.testing.assert_array_equal(one, a[..., 0])
    with pytest.raises(ValueError, match="no known"):
        fill_holes(img, np.zeros_like(known), chart)


def test_push_pull_odd_sizes():
    rng = np.random.default_rng(np.random.SeedSequence(5))
    img = rng.uniform(size=(37, 53, 2))
    w = rng.uniform(size=(37, 53)) < 0.1
    out = push_pull(img, w)
    assert out.shape == img.shape and np.isfinite(out).all()
    np.testing.assert_array_equal(out[w], img[w])
    assert out.min() >= img[w].min() - 1e-12 and out.max() <= img[w].max() + 1e-12  # convex combinations


def test_a_hole_reaching_the_edge_stays_within_the_known_range():
    """An accelerating ramp whose bottom rows are missing up to the chart's edge: the thin plate alone carries
    the slope on and overshoots without bound; far from the data (beyond 2 x 16 texels) the fill is the
    harmonic fill's, bounded by the known values, and it changes smoothly in between."""
    from usdface.albedo.fill import fill_holes, push_pull, solve_holes

    s = 128
    y = np.linspace(0, 1, s)[:, None] * np.ones((1, s))
    image = (0.2 + 0.5 * y ** 2)[..., None].repeat(3, axis=2)
    chart = np.ones((s, s), bool)
    known = chart.copy()
    known[-60:] = False  # the bottom rows, up to the chart's edge
    filled, mask = fill_holes(image, known, chart)
    assert mask[-60:].all() and not mask[:-60].any()
    kv = image[known]
    far = filled[-27:]  # 33 texels and more from the last known row
    assert far.max() <= kv.max() + 1e-6 and far.min() >= kv.min() - 1e-6
    assert np.abs(np.diff(filled[..., 0], axis=0)).max() < 0.02  # no step where the blend starts or ends
    np.testing.assert_allclose(filled[known], image[known], atol=1e-6)
    first = push_pull(image, known)
    tp = solve_holes(np.where(known[..., None], image, first), ~known, chart, "biharmonic", prior=first)
    assert tp[-1].max() > kv.max() + 0.2  # the pure thin plate does run away here: the case is a real one


def _textured_skin(s=256, seed=3):
    """A skin-like albedo (S, S, 3): a smooth tone with a gentle vertical ramp, seeded mottling (a Gaussian
    field of 2-6 texel features) and dark freckles (discs of 1-3 texels), each channel its own tint."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    yy, xx = np.mgrid[0:s, 0:s] / s
    base = np.array([0.45, 0.30, 0.25]) * (1.0 + 0.08 * yy + 0.03 * np.sin(2 * np.pi * xx))[..., None]
    mott = ndimage.gaussian_filter(rng.standard_normal((s, s)), 2.0)
    mott /= mott.std()
    spots = np.zeros((s, s))
    spots[rng.integers(0, s, 300), rng.integers(0, s, 300)] = 1.0
    spots = np.clip(ndimage.gaussian_filter(spots, 1.2) * 9.0, 0, 1)
    return base * (1.0 + 0.04 * mott[..., None]) * (1.0 - spots[..., None] * np.array([0.2, 0.3, 0.38]))


def test_an_open_hole_gets_the_colour_and_texture_of_the_skin_around_it():
    """A strip across the chart from one side to the other, reaching its top edge (the forehead under the
    hat's band, up to the hairline): the fill's mean is the surrounding skin's (within 2 %), its 1-5 mm
    band-pass energy within 1.5x of the skin's (the spline's is near zero: a flat, plastic patch), no
    trend towards the chart's edge, values within the skin's range; seeded."""
    from usdface.simulators.evaluate import fill_statistics

    s, texel = 256, 0.25  # a 64 mm chart: the 1-5 mm band is 4-20 texels
    truth = _textured_skin(s)
    chart = np.ones((s, s), bool)
    chart[:20] = False  # the chart's top edge (the hairline) at row 20
    hole = chart & (np.arange(s)[:, None] < 80)  # rows 20-79: 15 mm of skin under the band
    known = chart & ~hole
    img = np.where(known[..., None], truth, np.nan)
    out, filled = fill_holes(img, known, chart, texel_mm=texel, seed=1)
    assert filled[hole].all() and np.isfinite(out).all()
    assert np.array_equal(filled & chart, hole)
    np.testing.assert_array_equal(out[known], img[known])
    st = fill_statistics(out, hole, chart, texel_mm=texel)
    assert np.all(np.abs(st["mean_ratio"] - 1.0) < 0.02), st
    assert np.all((st["energy_ratio"] > 1 / 1.5) & (st["energy_ratio"] < 1.5)), st
    # the spline alone (what a closed hole gets) carries no texture in: the measure does see the difference
    closed = known | (np.arange(s)[:, None] < 20)  # the same strip with skin above it too
    spline = fill_holes(np.where(closed[..., None], truth, np.nan), closed, np.ones((s, s), bool), texel_mm=texel)[0]
    assert np.all(fill_statistics(spline, hole, chart, texel_mm=texel)["energy_ratio"] < 0.3)
    # no trend: the rows nearest the chart's edge have the mean of the rows nearest the data (2 %)
    top, bottom = out[20:35][..., :].reshape(-1, 3).mean(0), out[65:80].reshape(-1, 3).mean(0)
    assert np.all(np.abs(top / bottom - 1.0) < 0.02), (top, bottom)
    lo, hi = truth[known].min(0), truth[known].max(0)  # the synthesis stays within the skin's extremes
    assert np.all(out[hole] >= lo - 0.05 * (hi - lo)) and np.all(out[hole] <= hi + 0.05 * (hi - lo))
    again = fill_holes(img, known, chart, texel_mm=texel, seed=1)[0]
    other = fill_holes(img, known, chart, texel_mm=texel, seed=2)[0]
    np.testing.assert_array_equal(out, again)
    assert not np.array_equal(out[hole], other[hole])
    with pytest.raises(ValueError, match="texel_mm"):
        fill_holes(img, known, chart, texel_mm=0.0)


def test_a_hole_only_touching_the_edge_is_a_closed_one():
    """A hole with data nearly all round that touches the chart's edge at a few texels is filled by the spline
    (it interpolates across it); one whose border is a quarter the chart's edge is filled from statistics."""
    from usdface.albedo.fill import _open_holes

    s = 128
    chart = np.ones((s, s), bool)
    chart[:, :8] = False
    yy, xx = np.mgrid[0:s, 0:s]
    touching = (yy - 64) ** 2 + (xx - 27) ** 2 < 20 ** 2  # reaches column 8 (the chart's edge) over a few texels
    assert (touching & chart)[:, 8].sum() > 0
    assert not _open_holes(touching & chart, chart & ~touching, chart).any()
    half = (yy - 64) ** 2 + (xx - 8) ** 2 < 20 ** 2  # cut in half by the edge
    assert _open_holes(half & chart, chart & ~half, chart)[half & chart].all()


def test_a_chart_island_no_photograph_saw_is_not_black():
    """A UV island with no measured texel at all (the back of an ear) is an open hole with no skin round it:
    it takes the push-pull values of the rest (here the one known island's colour), never zero."""
    s = 64
    chart = np.zeros((s, s), bool)
    chart[8:28, 8:56] = True
    chart[40:56, 8:56] = True  # the second island, unseen
    known = chart.copy()
    known[40:56] = False
    img = np.where(known[..., None], np.array([0.5, 0.35, 0.3]), np.nan)
    out, filled = fill_holes(img, known, chart)
    assert filled[40:56, 8:56].all()
    np.testing.assert_allclose(out[40:56, 8:56], np.broadcast_to([0.5, 0.35, 0.3], (16, 48, 3)), atol=1e-5)
