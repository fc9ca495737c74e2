"""Finished frames (issue 26): the denoiser against known images, the passes against the geometry they see,
the render command's multi-layer EXR and its PNG, and Blender's compositor reading the layers by name.

The denoiser's accuracy on the demo's shot against a 1,024 spp reference is a benchmark
(benchmarks/denoise.py, benchmarks/RESULTS.md), too slow for the suite.
"""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from conftest import bpy_skip_reason, run_bpy

pytest.importorskip("mitsuba")
pytest.importorskip("pyoidn")


def _checker_scene(rng, h=96, w=128, sigma=0.6):
    """(clean, noisy, albedo, normal): a checker albedo (0.15 / 0.75, 8-pixel squares) under smooth shading,
    with multiplicative noise of ``sigma`` per pixel and channel (a few samples per pixel of a path tracer)."""
    yy, xx = np.mgrid[0:h, 0:w]
    albedo = np.where(((yy // 8) + (xx // 8)) % 2 == 0, 0.15, 0.75)[..., None] * np.array([1.0, 0.8, 0.6])
    shading = (0.4 + 0.6 * np.exp(-((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / (2 * 40.0 ** 2)))[..., None]
    clean = (albedo * shading).astype(np.float32)
    noisy = np.maximum(clean * (1.0 + sigma * rng.standard_normal(clean.shape)), 0.0).astype(np.float32)
    normal = np.zeros_like(clean)
    normal[..., 2] = 1.0
    return clean, noisy, albedo.astype(np.float32), normal


def _rel_rmse(x, ref):
    return float(np.sqrt(np.mean((x - ref) ** 2)) / ref.mean())


def _edge_energy(x):
    y = x @ np.array([0.2126, 0.7152, 0.0722])
    gy, gx = np.gradient(y)
    return float((gx ** 2 + gy ** 2).sum())


def test_denoiser_removes_noise_and_keeps_the_albedo_texture():
    """OIDN with the exact albedo cuts the error eightfold (0.71 -> 0.09 measured) and keeps the checker's edges
    (1.06 of their energy); on the colour alone it leaves 0.33 and smooths them (0.83): the albedo buffer is
    what keeps texture, as the issue measured for the freckles."""
    from usdface.render import denoise as dn

    clean, noisy, albedo, normal = _checker_scene(np.random.default_rng(3))
    colour_only = dn.denoise(noisy)
    with_aux = dn.denoise(noisy, albedo, normal)
    e_noisy, e_colour, e_aux = (_rel_rmse(x, clean) for x in (noisy, colour_only, with_aux))
    assert e_noisy > 0.5
    assert e_aux < 0.12 and e_aux < e_colour / 3 and e_aux < e_noisy / 6, (e_noisy, e_colour, e_aux)
    ratio = _edge_energy(with_aux) / _edge_energy(clean)
    assert 0.9 < ratio < 1.15, ratio  # the checker's edges survive
    assert _edge_energy(colour_only) / _edge_energy(clean) < 0.88  # without the albedo they are smoothed
    assert with_aux.dtype == np.float32 and with_aux.shape == clean.shape


def test_denoiser_is_deterministic_across_thread_counts():
    """A frame denoised on a Dask worker (one thread) equals the serial render's (all cores), bit for bit."""
    from usdface.render import denoise as dn

    _, noisy, albedo, normal = _checker_scene(np.random.default_rng(4), 40, 56)
    a = dn.denoise(noisy, albedo, normal, threads=1)
    b = dn.denoise(noisy, albedo, normal, threads=0)
    c = dn.denoise(noisy, albedo, normal, threads=1)
    assert np.array_equal(a, b) and np.array_equal(a, c)


def test_denoiser_refuses_mismatched_buffers():
    from usdface.render import denoise as dn

    img = np.ones((8, 8, 3), np.float32)
    with pytest.raises(ValueError, match="shape"):
        dn.denoise(img, np.ones((8, 9, 3), np.float32))
    with pytest.raises(ValueError, match="only with an albedo"):
        dn.denoise(img, None, np.ones((8, 8, 3), np.float32))
    with pytest.raises(ValueError, match="must be"):
        dn.denoise(np.ones((8, 8), np.float32))
    with pytest.raises(ValueError, match="quality"):
        dn.denoise(img, quality="best")


# --------------------------------------------------------------------------- the passes of a known scene

FOCAL, APERTURE, CAM_Z, RES = 50.0, 36.0, 500.0, (64, 64)
PLATE_HALF, PLATE_SHIFT = 40.0, (3.3, -1.7)   # not pixel-aligned: its edge pixels are partly covered
IRIS_Z, CORNEA_Z = 50.0, 60.0


def _passes_stage(path):
    """A grey plate (z = 0), an iris (z = 50, albedo 0.2 0.4 0.7) behind a cornea (z = 60, a thin dielectric),
    one rect light behind the camera, the camera on +Z looking down -Z."""
    from pxr import UsdGeom, UsdLux

    from tests.render.test_adapter import _diffuse_material, _quad
    from usdface.usd import stage as st

    s = st.new_stage()
    sx, sy = PLATE_SHIFT
    h = PLATE_HALF
    plate = _quad(s, "/Face/Plate", [(sx - h, sy - h, 0), (sx + h, sy - h, 0), (sx + h, sy + h, 0), (sx - h, sy + h, 0)])
    iris = _quad(s, "/Face/Eye/Iris", [(-8, -8, IRIS_Z), (8, -8, IRIS_Z), (8, 8, IRIS_Z), (-8, 8, IRIS_Z)])
    cornea = _quad(s, "/Face/Eye/Cornea", [(-12, -12, CORNEA_Z), (12, -12, CORNEA_Z), (12, 12, CORNEA_Z),
                                           (-12, 12, CORNEA_Z)])
    _diffuse_material(s, "/Face/Looks/Plate", (0.6, 0.6, 0.6), [plate])
    _diffuse_material(s, "/Face/Looks/Iris", (0.2, 0.4, 0.7), [iris])
    _diffuse_material(s, "/Face/Looks/Cornea", (1.0, 1.0, 1.0), [cornea])  # named cornea: a thin dielectric
    light = UsdLux.RectLight.Define(s, "/Face/Light")
    light.CreateWidthAttr(200.0)
    light.CreateHeightAttr(200.0)
    light.CreateIntensityAttr(5.0)
    UsdGeom.Xformable(light).AddTranslateOp().Set((0.0, 0.0, 700.0))
    cam = UsdGeom.Camera.Define(s, "/Face/Camera")
    UsdGeom.Xformable(cam).AddTranslateOp().Set((0.0, 0.0, CAM_Z))
    cam.CreateFocalLengthAttr(FOCAL)
    cam.CreateHorizontalApertureAttr(APERTURE)
    cam.CreateVerticalApertureAttr(APERTURE)
    cam.CreateClippingRangeAttr((1.0, 10000.0))
    st.save_atomic(s, path)
    return path


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    """(stage path, the build, its loaded scene, its box-filtered render, the finished frame)."""
    from usdface.render import adapter, passes
    from usdface.usd import stage as usdstage

    path = _passes_stage(tmp_path_factory.mktemp("passes") / "scene.usda")
    build = adapter.build_scene(usdstage.open_stage(path), None, camera="/Face/Camera", resolution=RES, spp=64,
                                rfilter="box", source=str(path))
    scene = adapter.load_scene(build)
    img, _ = adapter.render(build, scene=scene)
    return path, build, scene, img, passes.finish(build, scene, img)


def _pixel_of(x, y, z):
    """The (row, column) of the pixel whose centre sees the point (x, y, z) (pinhole, the camera on +Z)."""
    px = RES[0] / APERTURE * FOCAL * x / (CAM_Z - z) + RES[0] / 2
    py = RES[1] / 2 - RES[1] / APERTURE * FOCAL * y / (CAM_Z - z)
    return int(py), int(px)


def test_albedo_and_normal_behind_the_cornea_are_the_iris(known):
    _, build, _, _, frame = known
    assert build.rfilter == "box" and build.shape_kinds["Face_Eye_Cornea"] == "cornea"
    centre = _pixel_of(0, 0, IRIS_Z)
    np.testing.assert_allclose(frame.albedo[centre], (0.2, 0.4, 0.7), atol=2e-3)  # not the dielectric's zero
    plate = _pixel_of(30, 30, 0)
    np.testing.assert_allclose(frame.albedo[plate], (0.6, 0.6, 0.6), atol=2e-3)
    np.testing.assert_allclose(frame.normal[centre], (0, 0, 1), atol=1e-4)
    np.testing.assert_allclose(frame.normal[plate], (0, 0, 1), atol=1e-4)
    assert not frame.albedo[0, 0].any() and not frame.normal[0, 0].any()  # nothing there


def test_depth_is_planar_and_ids_name_the_prims(known):
    _, _, _, _, frame = known
    ids = {v: k for k, v in frame.ids.items()}
    assert set(ids) == {"/Face/Plate", "/Face/Eye/Iris", "/Face/Eye/Cornea", "/Face/Light"}
    assert sorted(frame.ids) == list(range(1, 5))  # numbered over the sorted paths
    centre, plate = _pixel_of(0, 0, CORNEA_Z), _pixel_of(30, 30, 0)
    assert frame.object_id[centre] == ids["/Face/Eye/Cornea"]  # what the camera sees first
    assert frame.object_id[plate] == ids["/Face/Plate"] and frame.object_id[0, 0] == 0
    assert frame.depth[centre] == pytest.approx(CAM_Z - CORNEA_Z, rel=1e-5)
    # off the axis the ray is longer but the planar depth is the same: Z, not the ray's length
    assert frame.depth[plate] == pytest.approx(CAM_Z, rel=1e-5)
    assert frame.depth[0, 0] == np.inf


def test_alpha_is_the_covered_area(known):
    """The coverage summed over the image is the plate's projected area in pixels (its edges partly covered),
    within what 64 samples on its ~60 edge pixels leave."""
    _, _, _, _, frame = known
    side = 2 * PLATE_HALF * FOCAL / CAM_Z * RES[0] / APERTURE
    assert frame.alpha.sum() == pytest.approx(side * side, abs=1.5)
    partial = (frame.alpha > 0.02) & (frame.alpha < 0.98)
    assert 40 <= partial.sum() <= 80  # the plate's four edges, about side pixels each... once
    assert frame.alpha[0, 0] == 0.0 and frame.alpha[_pixel_of(0, 0, 0)] == 1.0


def test_finished_frame_is_the_denoised_render(known):
    from usdface.render import denoise as dn

    _, _, _, img, frame = known
    np.testing.assert_array_equal(frame.noisy, img)
    np.testing.assert_array_equal(frame.beauty, dn.denoise(img, frame.albedo, frame.normal))
    assert np.abs(frame.beauty - img).max() > 0  # it did something


# --------------------------------------------------------------------------- the render command

def test_render_writes_the_layers_and_the_denoised_png(known, tmp_path, cli):
    from usdface.io import image

    path = known[0]
    r = cli("render", path, "-o", tmp_path / "frame.exr", "--spp", "16", "--resolution", "32", "32")
    assert r.returncode == 0, r.stderr
    layers, meta = image.read_exr_layers(tmp_path / "frame.exr")
    assert set(layers) == {"R", "G", "B", "A", "noisy.R", "noisy.G", "noisy.B", "albedo.R", "albedo.G",
                           "albedo.B", "normal.X", "normal.Y", "normal.Z", "depth.Z", "objectid.X"}
    assert meta["rfilter"] == "box" and "Open Image Denoise" in meta["denoiser"]
    ids = json.loads(meta["objectIds"])
    assert set(ids.values()) == {"/Face/Plate", "/Face/Eye/Iris", "/Face/Eye/Cornea", "/Face/Light"}
    beauty = np.dstack([layers[c] for c in "RGB"])
    import OpenImageIO as oiio

    png = oiio.ImageBuf(str(tmp_path / "frame.png")).get_pixels(oiio.UINT8)
    np.testing.assert_array_equal(png, image.to_srgb8(beauty))  # the PNG is the denoised beauty
    noisy = np.dstack([layers[f"noisy.{c}"] for c in "RGB"])
    assert np.abs(beauty - noisy).max() > 0
    # --no-denoise: today's picture (the Gaussian filter, the beauty alone)
    r = cli("render", path, "-o", tmp_path / "plain.exr", "--spp", "16", "--resolution", "32", "32",
            "--no-denoise")
    assert r.returncode == 0, r.stderr
    plain, meta = image.read_exr_layers(tmp_path / "plain.exr")
    assert set(plain) == {"R", "G", "B"} and "denoiser" not in meta


BLENDER_LAYERS = textwrap.dedent("""
    import json, sys
    import bpy
    path = sys.argv[1]
    img = bpy.data.images.load(path)
    tree = bpy.data.node_groups.new("Finished", "CompositorNodeTree")
    node = tree.nodes.new("CompositorNodeImage")
    node.image = img
    print("RESULT " + json.dumps({"outputs": {o.name: o.type for o in node.outputs}}))
""")


def test_blender_compositor_reads_the_layers_by_name(known, tmp_path, cli):
    """Blender's compositor opens the EXR as a multi-layer image: its Image node offers every pass by name."""
    reason = bpy_skip_reason()
    if reason:
        pytest.skip(reason)
    r = cli("render", known[0], "-o", tmp_path / "frame.exr", "--spp", "4", "--resolution", "24", "24")
    assert r.returncode == 0, r.stderr
    got = run_bpy(BLENDER_LAYERS, tmp_path / "frame.exr")
    assert got["outputs"] == {"Combined": "RGBA", "Alpha": "VALUE", "noisy": "RGBA", "albedo": "RGBA",
                              "normal": "VECTOR", "depth": "VALUE", "objectid": "VALUE"}, got
