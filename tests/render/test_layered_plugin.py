"""The ``cycleslayer`` BSDF (usdface.render.layered) against its parts evaluated by Mitsuba's own BSDFs and the
numpy directional albedo, on a triangle whose smooth shading normals lean away from its plane."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mitsuba")

ETA, ALPHA, RHO = 1.4, 0.45 ** 2, 0.5
TILT = np.radians(25.0)


@pytest.fixture(scope="module")
def hit():
    """A ray straight down onto the z = 0 triangle (geometric normal +z) whose vertex normals lean 25 degrees
    towards +x: the surface interaction, the layered BSDF and its two parts as Mitsuba BSDFs."""
    from usdface.render import adapter
    from usdface.render.adapter import MeshData

    mi = adapter.mitsuba()
    n = np.array([np.sin(TILT), 0.0, np.cos(TILT)])
    data = MeshData("/T", np.array([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0]]), np.array([[0, 1, 2]]),
                    np.tile(n, (3, 1)), None, None)
    diffuse = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [RHO] * 3}}}
    specular = {"type": "twosided", "bsdf": {"type": "roughplastic", "diffuse_reflectance": {"type": "rgb", "value": [0.0] * 3},
                                             "specular_reflectance": 1.0, "alpha": ALPHA, "int_ior": ETA,
                                             "distribution": "ggx", "nonlinear": False}}
    layered = {"type": "cycleslayer", "eta": ETA, "alpha": ALPHA, "diffuse": diffuse, "specular": specular}
    scene = mi.load_dict({"type": "scene", "t": adapter.mitsuba_mesh(mi, data, layered)})
    wi = np.array([0.3, 0.2, 1.0])
    wi /= np.linalg.norm(wi)
    o = np.array([0.1, 0.0, 0.0]) + 2 * wi
    ray = mi.Ray3f(mi.Point3f(*map(float, o)), mi.Vector3f(*map(float, -wi)))
    si = scene.ray_intersect(ray)
    assert bool(si.is_valid()[0])
    return {"mi": mi, "si": si, "bsdf": scene.shapes()[0].bsdf(), "diffuse": mi.load_dict(diffuse),
            "specular": mi.load_dict(specular), "wi": wi, "n": n}


def _eval(h, bsdf, wo_world):
    mi = h["mi"]
    wo = h["si"].to_local(mi.Vector3f(*map(float, wo_world)))
    return np.array(bsdf.eval(mi.BSDFContext(), h["si"], wo))[:, 0]


def test_value_is_the_dimmed_base_plus_the_lobe(hit):
    from usdface.render.materials import dielectric_ggx_directional_albedo

    mu_i = float(np.dot(hit["wi"], hit["n"]))
    e = dielectric_ggx_directional_albedo([mu_i], ETA, ALPHA)[0]
    for wo in ([-0.5, 0.1, 1.0], [0.2, -0.4, 0.8], [-0.3, 0.0, 0.2]):  # above both planes
        wo = np.array(wo) / np.linalg.norm(wo)
        want = (1 - e) * _eval(hit, hit["diffuse"], wo) + _eval(hit, hit["specular"], wo)
        assert _eval(hit, hit["bsdf"], wo) == pytest.approx(want, rel=2e-3)
    assert 0.02 < e < 0.06


def test_no_light_from_below_the_triangles_plane(hit):
    """A light the shading normal sees but the triangle's plane hides: Mitsuba's BSDFs light it, Cycles (and the
    layered BSDF) do not."""
    wo = np.array([0.9, 0.0, -0.15])
    wo /= np.linalg.norm(wo)
    assert np.dot(wo, hit["n"]) > 0 > wo[2]
    assert _eval(hit, hit["diffuse"], wo).min() > 0.01
    assert np.all(_eval(hit, hit["bsdf"], wo) == 0)


def test_sampling_matches_evaluation(hit):
    """The integral of f cos over the sphere estimated from ``sample`` (weights) and from ``eval`` (uniform
    directions) agree: the sampling routine's pdf is the one it evaluates."""
    import drjit as dr

    mi, si, bsdf = hit["mi"], hit["si"], hit["bsdf"]
    n = 1 << 18
    rng = np.random.default_rng(np.random.SeedSequence(5))
    si_n = dr.gather(type(si), si, mi.UInt32(np.zeros(n, np.uint32)))
    bs, w = bsdf.sample(mi.BSDFContext(), si_n, mi.Float(rng.random(n)), mi.Point2f(rng.random(n), rng.random(n)))
    by_sampling = float(np.array(w)[0].mean())
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f = np.array(bsdf.eval(mi.BSDFContext(), si_n, si_n.to_local(mi.Vector3f(d[:, 0], d[:, 1], d[:, 2]))))[0]
    by_eval = float(f.mean() * 4 * np.pi)
    p = np.array(bsdf.pdf(mi.BSDFContext(), si_n, bs.wo))
    assert np.allclose(p, np.array(bs.pdf), rtol=1e-4, atol=1e-6)
    assert by_sampling == pytest.approx(by_eval, rel=0.02)
    assert 0.3 < by_eval < 0.6  # about (1 - E) rho + the lobe's albedo, less what the plane cuts off
