"""The specular scale map (usdface.albedo.specular, paper section 5) and the hole fill on a real stitched skin."""

import numpy as np
import pytest

from usdface.albedo import specular as sp
from usdface.geometry.regions import region_weights
from usdface.geometry.texels import texel_positions
from usdface.simulators import albedo as alb

SIZE = 512


@pytest.fixture(scope="module")
def skin():
    """The sample subject fitted (level 2) and stitched by the eyes stage, its 512^2 texel map and a
    true albedo on it (as in tests/simulators/test_true_albedo.py)."""
    from pxr import Usd, UsdGeom

    import shared
    from usdface.usd import mesh as usdmesh

    face = shared.rest_face(0, level=2, texture_size=64)  # shared with the other modules that need it
    stage = Usd.Stage.Open(str(face["eyes"]))
    prim = stage.GetPrimAtPath("/Face/Skin/Mesh")
    points, faces, uv, uv_indices = usdmesh.read_mesh_arrays(UsdGeom.Mesh(prim))
    features, _ = usdmesh.read_face_structure(prim)
    tm = texel_positions(uv, uv_indices, points, faces, SIZE)
    albedo, _ = alb.true_albedo(11, SIZE, uv=uv, features=features, points=points, faces=faces,
                                uv_indices=uv_indices)
    geo = sp.specular_map(tm.positions, tm.mask, points, features)
    return {"points": points, "features": features, "tm": tm, "albedo": albedo, "geo": geo,
            "regions": region_weights(tm.positions, points, features)}


def _neighbour_pairs(tm):
    """(value index pairs, their 3D distances) of 4-neighbouring chart texels that are neighbours on
    the surface too (closer than 3 median spacings: no UV seam between them)."""
    h = sp.texel_spacing(tm.positions, tm.mask)
    out = []
    for ax in (0, 1):
        sl_a = (slice(0, SIZE - 1), slice(None)) if ax == 0 else (slice(None), slice(0, SIZE - 1))
        sl_b = (slice(1, SIZE), slice(None)) if ax == 0 else (slice(None), slice(1, SIZE))
        d = np.linalg.norm(tm.positions[sl_b] - tm.positions[sl_a], axis=-1)
        ok = tm.mask[sl_a] & tm.mask[sl_b] & (d > 0) & (d < 3 * h)
        out.append((sl_a, sl_b, ok, d))
    return out, h


def test_range_and_gutter(skin):
    s = skin["geo"]
    assert s.dtype == np.float32 and s.shape == (SIZE, SIZE)
    assert np.isfinite(s).all() and s.min() >= 0.0 and s.max() <= 1.0
    np.testing.assert_array_equal(s, sp.specular_map(skin["tm"].positions, skin["tm"].mask, skin["points"],
                                                     skin["features"]))  # deterministic


def test_needs_the_features(skin):
    f = {k: v for k, v in skin["features"].items() if k != "palpebrale_superius_l"}
    with pytest.raises(ValueError, match="palpebrale_superius_l"):
        sp.specular_map(skin["tm"].positions, skin["tm"].mask, skin["points"], f)
    with pytest.raises(ValueError, match="empty"):
        sp.specular_map(skin["tm"].positions, np.zeros_like(skin["tm"].mask), skin["points"], skin["features"])


def test_region_values(skin):
    s, r, m, tm = skin["geo"], skin["regions"], skin["tm"].mask, skin["tm"]
    P, f = skin["points"], skin["features"]
    quiet = lambda *names: sum(r[k] for k in ("cheeks", "nose", "brows", "lips", "forehead", "chin")
                               if k not in names)
    # No sheen on the brows (the true albedo's brow band) ...
    assert np.percentile(s[m & (r["brows"] > 0.9)], 95) < 0.02
    # ... nor on the lash lines: the texels within 1 mm of the lid margins' features.
    for name in ("palpebrale_superius_l", "palpebrale_superius_r", "palpebrale_inferius_l",
                 "palpebrale_inferius_r", "endocanthion_l", "exocanthion_r"):
        near = m & (np.linalg.norm(tm.positions - P[f[name]], axis=-1) < 1.0)
        assert near.sum() > 0 and s[near].max() < 0.02, name
    # Full on the forehead, nose and upper cheeks.
    forehead = m & (r["forehead"] > 0.5) & (quiet("forehead") < 0.02) & (tm.positions[..., 1] < P[f["glabella"]][1] + 40)
    nose = m & (r["nose"] > 0.8) & (tm.positions[..., 1] > P[f["subnasale"]][1] + 3)
    cheeks = m & (r["cheeks"] > 0.8) & (quiet("cheeks") < 0.05)
    for region in (forehead, nose, cheeks):
        assert region.sum() > 200 and np.percentile(s[region], 5) > 0.99 and s[region].min() > 0.95
    # Reduced on the lower face: chin and lips at LOWER_FACE.
    for region in (m & (r["chin"] > 0.5), m & (r["lips"] > 0.9)):
        assert region.sum() > 200
        np.testing.assert_allclose(np.median(s[region]), sp.LOWER_FACE, atol=0.01)
        assert 0.6 <= s[region].min() and s[region].max() <= 0.8
    # Hair: the temples behind the zygia; the scalp above the hairline (this skin ends about there:
    # its top row is ~54 mm above the glabella, the hairline estimated at HAIRLINE_MM = 50).
    y = tm.positions[..., 1]
    g = P[f["glabella"]]
    zyg = P[f["zygion_l"]]
    temple = m & (tm.positions[..., 2] < zyg[2] - 8) & (y > zyg[1] + 5) & (y < g[1])
    assert temple.sum() > 100 and np.median(s[temple]) < 0.02
    top = m & (y > g[1] + 52)
    assert top.sum() > 100 and np.median(s[top]) < 0.2
    scalp = g + np.array([[0.0, 60.0, -10.0], [30.0, 58.0, -30.0], [-20.0, 70.0, -50.0]])
    np.testing.assert_allclose(sp.region_factors(scalp, P, f)["geometric"], 0.0, atol=1e-12)


def test_smooth_no_hard_masks(skin):
    """Neighbouring texels differ by at most the steepest ramp (1.5 / RAMP_MM per mm: a hard mask would
    jump by 1 across 0.6 mm), and the map takes many values in its transitions."""
    s = skin["geo"]
    pairs, h = _neighbour_pairs(skin["tm"])
    for sl_a, sl_b, ok, d in pairs:
        step = np.abs(s[sl_b] - s[sl_a])[ok]
        assert (step / d[ok]).max() < 1.5 / sp.RAMP_MM + 0.01
        assert step.max() < 0.4  # at most ~1.3 mm between neighbours where the chart is stretched most
    mid = (s > 0.05) & (s < 0.65) & skin["tm"].mask
    assert mid.sum() > 0.02 * skin["tm"].mask.sum()


def test_albedo_lowers_it_on_hair_only(skin):
    """The true albedo (freckles, lips, redness, blemishes, brows) leaves the map as it was; a dark
    hair-like patch on the forehead lowers it, smoothly, where the photographs saw it."""
    tm, P, f = skin["tm"], skin["points"], skin["features"]
    a = skin["albedo"]
    conf = np.where(tm.mask, 0.3, 0.0)
    with_true = sp.specular_map(tm.positions, tm.mask, P, f, albedo=a, confidence=conf)
    assert np.abs(with_true - skin["geo"])[tm.mask].max() < 0.02
    # A patch of hair 4 mm around a forehead point, every channel at 35 %, with streaks.
    guess = P[f["glabella"]] + np.array([15.0, 25.0, -5.0])
    centre = tm.positions[tm.mask][np.argmin(np.linalg.norm(tm.positions[tm.mask] - guess, axis=-1))]
    d = np.linalg.norm(tm.positions - centre, axis=-1)
    patch = tm.mask & (d < 4.0)
    hairy = a.copy()
    hairy[patch] *= 0.35 * (1.0 + 0.1 * np.sin(tm.positions[patch][:, :1] * 3.0))
    s = sp.specular_map(tm.positions, tm.mask, P, f, albedo=hairy, confidence=conf)
    assert skin["geo"][patch].min() > 0.99
    assert np.median(s[tm.mask & (d < 2.5)]) < 0.2
    assert np.abs(s - skin["geo"])[tm.mask & (d > 12.0)].max() < 0.02  # local
    pairs, _ = _neighbour_pairs(tm)
    for sl_a, sl_b, ok, dd in pairs:
        assert (np.abs(s[sl_b] - s[sl_a])[ok] / dd[ok]).max() < 0.4  # the blur: no hard edge
    # Not seen (confidence 0 there): no change; NaN albedo there is fine.
    unseen = np.where(patch, 0.0, conf)
    hairy[patch] = np.nan
    s2 = sp.specular_map(tm.positions, tm.mask, P, f, albedo=hairy, confidence=unseen)
    assert np.abs(s2 - skin["geo"])[tm.mask].max() < 0.02


def test_fill_on_the_skin_chart(skin):
    """Holes where no photograph sees (under the chin, reaching the chart's border, and around the
    nostrils) filled on the true albedo: close to the truth (its freckles and mottling cannot be
    guessed), like OpenImageIO's push-pull pointwise, the known texels unchanged; the open hole under the
    chin with the colour and texture of the skin around it, which push-pull's lacks."""
    import OpenImageIO as oiio

    from usdface.albedo.fill import fill_holes
    from usdface.simulators.evaluate import fill_region, fill_statistics

    tm, P, f, a = skin["tm"], skin["points"], skin["features"], skin["albedo"]
    m, p = tm.mask, tm.positions
    holes = m & ((p[..., 1] < P[f["menton"]][1] + 15) | (np.linalg.norm(p - P[f["subnasale"]], axis=-1) < 6))
    known = m & ~holes
    assert holes.sum() > 5000
    img = np.where(known[..., None], a, np.nan).astype(np.float32)
    texel = sp.texel_spacing(p, m)
    out, filled = fill_holes(img, known, m, texel_mm=texel)
    np.testing.assert_array_equal(out[known], a[known])
    assert filled[holes].all() and not filled[known].any() and np.isfinite(out).all()
    rgba = np.concatenate([np.nan_to_num(img), known[..., None].astype(np.float32)], -1)
    theirs = oiio.ImageBufAlgo.fillholes_pushpull(oiio.ImageBuf(rgba)).get_pixels(oiio.FLOAT)[..., :3]
    rel = lambda x: np.abs(x - a)[holes] / a[holes]
    ours, oi = rel(out), rel(theirs)
    # Pointwise: the open hole under the chin gets a texture synthesised from the skin around it, whose
    # statistics are the skin's but not its texels (a texture's pointwise error is about sqrt(2) times its own
    # spread), so it is a little further from the truth texel by texel than a smooth fill (push-pull, the
    # least pointwise error and a flat patch to look at): measured median 2.2 / 1.2 / 1.4 % (1.3 / 0.8 / 0.9
    # with the spline alone)
    assert (np.median(ours, 0) < 0.03).all() and (np.percentile(ours, 95, 0) < 0.08).all()
    assert (np.median(ours, 0) <= 1.5 * np.median(oi, 0)).all()
    chin = fill_region(holes)
    assert chin.sum() > 0.5 * holes.sum()
    st, st_oi = (fill_statistics(x, chin, m, texel_mm=texel) for x in (out, theirs))
    assert np.all(np.abs(st["mean_ratio"] - 1.0) < 0.02), st
    assert np.all((st["energy_ratio"] > 1 / 1.5) & (st["energy_ratio"] < 1.5)), st
    assert np.all(st_oi["energy_ratio"] < 0.2), st_oi
