"""The photo-capture simulator's true albedo texture on the sample's stitched skin."""

import numpy as np
import pytest
from scipy import ndimage

from usdface.geometry.texels import texel_positions
from usdface.simulators import albedo as alb

SIZE = 512  # 1.2 mm texels on the chart: freckles (0.5-1.3 mm radius) still show


@pytest.fixture(scope="module")
def skin():
    """The sample subject fitted (level 2) and stitched by the eyes stage, read with usdface.usd."""
    from pxr import Usd, UsdGeom

    import shared
    from usdface.usd import mesh as usdmesh

    face = shared.rest_face(0, level=2, texture_size=64)  # shared with the other modules that need it
    stage = Usd.Stage.Open(str(face["eyes"]))  # kept alive while its prim is read
    prim = stage.GetPrimAtPath("/Face/Skin/Mesh")
    points, faces, uv, uv_indices = usdmesh.read_mesh_arrays(UsdGeom.Mesh(prim))
    features, _ = usdmesh.read_face_structure(prim)
    assert uv_indices is not None  # the stitched skin's st is face-varying
    return {"points": points, "faces": faces, "uv": uv, "uv_indices": uv_indices, "features": features}


@pytest.fixture(scope="module")
def texture(skin):
    a, mask = alb.true_albedo(11, SIZE, uv=skin["uv"], features=skin["features"], points=skin["points"],
                              faces=skin["faces"], uv_indices=skin["uv_indices"])
    tm = texel_positions(skin["uv"], skin["uv_indices"], skin["points"], skin["faces"], SIZE)
    regions = alb.region_weights(tm.positions, skin["points"], skin["features"])
    return a, mask, regions


def test_deterministic_and_seeded(skin, texture):
    a, mask, _ = texture
    kw = dict(uv=skin["uv"], features=skin["features"], points=skin["points"], faces=skin["faces"],
              uv_indices=skin["uv_indices"])
    again, mask2 = alb.true_albedo(11, SIZE, **kw)
    np.testing.assert_array_equal(a, again)
    np.testing.assert_array_equal(mask, mask2)
    other, _ = alb.true_albedo(12, SIZE, **kw)
    assert np.abs(other - a)[mask].mean() > 0.005


def test_ranges_and_outside(texture):
    a, mask, _ = texture
    assert a.dtype == np.float32 and a.shape == (SIZE, SIZE, 3)
    inside = a[mask]
    assert (inside >= alb.ALBEDO_MIN - 1e-6).all() and (inside <= alb.ALBEDO_MAX + 1e-6).all()
    assert (a[~mask] == 0).all()
    # Skin, not a constant: red above green above... and visible spatial variation.
    mean = inside.mean(axis=0)
    assert mean[0] > mean[1] and mean[0] > mean[2]
    assert inside.std(axis=0).min() > 0.005


def test_coverage_matches_uv_area(skin, texture):
    _, mask, _ = texture
    t = skin["uv"][skin["uv_indices"]]
    area = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                        - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1])).sum()
    assert mask.mean() == pytest.approx(area, rel=0.01)


def _lum(rgb):
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def test_regions(texture):
    a, mask, r = texture
    # "Pure" regions: one region's weight high, the others low.
    others = lambda *names: sum(r[k] for k in ("cheeks", "nose", "brows", "lips", "forehead", "chin")
                                if k not in names)
    forehead = mask & (r["forehead"] > 0.5) & (others("forehead") < 0.02)
    brows = mask & (r["brows"] > 0.9)
    lips = mask & (r["lips"] > 0.9)
    cheeks = mask & (r["cheeks"] > 0.6) & (r["nose"] < 0.05) & (r["lips"] < 0.01)
    for m in (forehead, brows, lips, cheeks):
        assert m.sum() > 50
    med = lambda m, f: float(np.median(f(a[m])))
    red = lambda x: x[:, 0] / x[:, 1]  # haemoglobin absorbs green
    assert med(brows, _lum) < 0.75 * med(forehead, _lum)
    assert med(lips, red) > 1.2 * med(cheeks, red)
    assert med(cheeks, red) > 1.08 * med(forehead, red)


def test_freckles_denser_on_nose_and_cheeks(texture):
    """Freckles found in the image (texels at least 8 % darker in blue than their 5-texel
    neighbourhood) cover more of the nose and cheeks than of the chin."""
    a, mask, r = texture
    blue = a[..., 2].astype(np.float64)
    m = mask.astype(np.float64)
    local = ndimage.gaussian_filter(blue, 2.5) / np.maximum(ndimage.gaussian_filter(m, 2.5), 1e-9)
    spots = mask & (blue < 0.92 * local) & (r["brows"] < 0.01) & (r["lips"] < 0.01)
    face = mask & (ndimage.binary_erosion(mask, iterations=4))
    nose_cheeks = face & (np.maximum(r["nose"], r["cheeks"]) > 0.5)
    chin = face & (r["chin"] > 0.5) & (r["lips"] < 0.01)
    f_nc = spots[nose_cheeks].mean()
    f_chin = spots[chin].mean()
    assert f_nc > 0.02
    assert f_nc > 3.0 * f_chin


def test_write_true_albedo(tmp_path, texture):
    from usdface.io.image import read_exr

    a, _, _ = texture
    path = alb.write_true_albedo(tmp_path / "albedo.exr", a, {"seed": "11"})
    back, meta = read_exr(path)
    np.testing.assert_array_equal(back, a)
    assert meta["seed"] == "11"
    assert (tmp_path / "albedo.exr").read_bytes() == alb.write_true_albedo(tmp_path / "b.exr", a,
                                                                          {"seed": "11"}).read_bytes()
