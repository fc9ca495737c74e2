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
    """A frame denoised on a Dask worker (one thread) equals the serial render's (all cores), bit for bit, and so
    does one on three threads (more than this machine's cores: OIDN splits the work by tiles, not by cores)."""
    from usdface.render import denoise as dn

    _, noisy, albedo, normal = _checker_scene(np.random.default_rng(4), 40, 56)
    a = dn.denoise(noisy, albedo, normal, threads=1)
    for threads in (0, 2, 3, 1):
        assert np.array_equal(a, dn.denoise(noisy, albedo, normal, threads=threads)), threads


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
    bad = img.copy()
    bad[2, 3, 1] = np.inf
    bad[4, 4, 0] = np.nan
    with pytest.raises(ValueError, match="2 pixels that are not finite"):
        dn.denoise(bad)


# --------------------------------------------------------------------------- the passes of a known scene

FOCAL, APERTURE, CAM_Z, RES = 50.0, 36.0, 500.0, (64, 64)
TILTED_EYE = (160.0, 90.0, 430.0)
PLATE_HALF, PLATE_SHIFT = 40.0, (3.3, -1.7)   # not pixel-aligned: its edge pixels are partly covered
IRIS_Z, CORNEA_Z = 50.0, 60.0


def _passes_stage(path):
    """A grey plate (z = 0), an iris (z = 50, albedo 0.2 0.4 0.7) behind a cornea (z = 60, a thin dielectric),
    one rect light behind the camera, the camera on +Z looking down -Z."""
    from pxr import Gf, UsdGeom, UsdLux

    from tests.render.test_adapter import _diffuse_material, _quad
    from usdface.usd import stage as st

    s = st.new_stage()
    sx, sy = PLATE_SHIFT
    h = PLATE_HALF
    plate = _quad(s, "/Face/Plate", [(sx - h, sy - h, 0), (sx + h, sy - h, 0), (sx + h, sy + h, 0),
                                     (sx - h, sy + h, 0)])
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
    # a camera off the axis, looking at the plate's centre: its rotation is not symmetric
    tilted = UsdGeom.Camera.Define(s, "/Face/Tilted")
    UsdGeom.Xformable(tilted).AddTransformOp().Set(Gf.Matrix4d(*_look_at(TILTED_EYE, (0, 0, 0)).T.ravel()))
    tilted.CreateFocalLengthAttr(FOCAL)
    tilted.CreateHorizontalApertureAttr(APERTURE)
    tilted.CreateVerticalApertureAttr(APERTURE)
    tilted.CreateClippingRangeAttr((1.0, 10000.0))
    ortho = UsdGeom.Camera.Define(s, "/Face/Ortho")
    UsdGeom.Xformable(ortho).AddTranslateOp().Set((0.0, 0.0, CAM_Z))
    ortho.CreateProjectionAttr("orthographic")
    ortho.CreateHorizontalApertureAttr(1200.0)  # tenths of a scene unit: 120 mm across
    ortho.CreateVerticalApertureAttr(1200.0)
    ortho.CreateClippingRangeAttr((1.0, 10000.0))
    st.save_atomic(s, path)
    return path


def _look_at(eye, target):
    """(4, 4) camera-to-world (column vectors) of a camera at ``eye`` looking at ``target``, Y up (USD cameras
    look along their -Z)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    back = (eye - target) / np.linalg.norm(eye - target)
    right = np.cross([0.0, 1.0, 0.0], back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return m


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
    edge = (frame.coverage > 0.2) & (frame.coverage < 0.8)  # half the plate, half nothing: a mean normal
    assert 0.15 < np.linalg.norm(frame.normal[edge], axis=1).min() < 0.85


def test_depth_is_planar_and_ids_name_the_prims(known):
    _, _, _, _, frame = known
    ids = {v: k for k, v in frame.ids.items()}
    # the rect light is a shape (it could be seen); the ids are numbered over the sorted paths
    assert list(frame.ids.values()) == sorted(["/Face/Plate", "/Face/Eye/Iris", "/Face/Eye/Cornea", "/Face/Light"])
    assert sorted(frame.ids) == list(range(1, 5))
    centre, plate = _pixel_of(0, 0, CORNEA_Z), _pixel_of(30, 30, 0)
    assert frame.object_id[centre] == ids["/Face/Eye/Cornea"]  # what the camera sees first
    assert frame.object_id[plate] == ids["/Face/Plate"] and frame.object_id[0, 0] == 0
    assert frame.depth[centre] == pytest.approx(CAM_Z - CORNEA_Z, rel=1e-5)
    # off the axis the ray is longer but the planar depth is the same: Z, not the ray's length
    assert frame.depth[plate] == pytest.approx(CAM_Z, rel=1e-5)
    assert frame.depth[0, 0] == np.inf


@pytest.mark.parametrize("camera", ["/Face/Tilted", "/Face/Ortho"])
def test_depth_is_planar_for_any_camera(known, camera):
    """Off the axis (a rotation that is not symmetric) and orthographic: the depth is the hit's distance along
    the camera's own viewing axis, worked out here from the USD camera, not from Mitsuba's."""
    from pxr import Usd, UsdGeom

    from usdface.render import adapter, passes
    from usdface.usd import stage as usdstage

    path = known[0]
    stage = usdstage.open_stage(path)
    build = adapter.build_scene(stage, None, camera=camera, resolution=RES, spp=1, rfilter="box", source=str(path))
    hits = passes.pixel_hits(build, adapter.load_scene(build))
    m = np.array(UsdGeom.Xformable(stage.GetPrimAtPath(camera)).ComputeLocalToWorldTransform(Usd.TimeCode.Default())).T
    forward, eye = -m[:3, 2] / np.linalg.norm(m[:3, 2]), m[:3, 3]
    plate = hits.object_id == {v: k for k, v in hits.ids.items()}["/Face/Plate"]
    assert plate.sum() > 150
    np.testing.assert_allclose(hits.points[plate][:, 2], 0.0, atol=1e-3)  # the hits are on the plate
    np.testing.assert_allclose(hits.depth[plate], (hits.points[plate] - eye) @ forward, rtol=1e-5)
    if camera == "/Face/Tilted":  # the ray's length is longer, and differs from the depth by a visible amount
        length = np.linalg.norm(hits.points[plate] - eye, axis=1)
        assert (length - hits.depth[plate]).max() > 1.0
    else:  # parallel rays: every plate pixel at the camera's height above it
        np.testing.assert_allclose(hits.depth[plate], CAM_Z, rtol=1e-5)
    assert np.isinf(hits.depth[hits.object_id == 0]).all()


def test_coverage_is_the_covered_area(known):
    """The coverage summed over the image is the plate's projected area in pixels (its edges partly covered),
    within what 64 samples on its ~57 edge pixels leave."""
    _, _, _, _, frame = known
    side = 2 * PLATE_HALF * FOCAL / CAM_Z * RES[0] / APERTURE
    assert frame.coverage.sum() == pytest.approx(side * side, abs=1.5)
    partial = (frame.coverage > 0.02) & (frame.coverage < 0.98)
    assert 50 <= partial.sum() <= 64  # the plate's four edges of about 14.2 pixels, crossing 57 pixels
    assert frame.coverage[0, 0] == 0.0 and frame.coverage[_pixel_of(0, 0, 0)] == 1.0


# --------------------------------------------------------------------------- the render command

def test_render_writes_the_layers_and_the_denoised_png(known, tmp_path, cli):
    """``usdface render`` in a fresh process writes every pass of the frame :func:`passes.finish` makes in this
    one (the same scene, samples and seed), each under its name; the PNG is the denoised beauty."""
    import OpenImageIO as oiio

    from usdface.io import image
    from usdface.render import passes

    path, _, _, _, frame = known
    r = cli("render", path, "-o", tmp_path / "frame.exr", "--spp", "64", "--resolution", *map(str, RES),
            "--camera", "/Face/Camera")
    assert r.returncode == 0, r.stderr
    layers, meta = image.read_exr_layers(tmp_path / "frame.exr")
    assert set(layers) == {name for name, _, _ in passes.CHANNELS} and len(layers) == 15
    for name, field, k in passes.CHANNELS:
        want = getattr(frame, field) if k is None else getattr(frame, field)[..., k]
        np.testing.assert_allclose(layers[name], want, rtol=1e-6, atol=1e-7, err_msg=name)
    assert meta["rfilter"] == "box" and "Open Image Denoise" in meta["denoiser"]
    assert json.loads(meta["objectIds"]) == {str(k): v for k, v in frame.ids.items()}
    beauty = np.dstack([layers[c] for c in "RGB"])
    png = oiio.ImageBuf(str(tmp_path / "frame.png")).get_pixels(oiio.UINT8)
    np.testing.assert_array_equal(png, image.to_srgb8(beauty))  # the PNG is the denoised beauty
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
                              "normal": "VECTOR", "depth": "VALUE", "objectid": "VALUE", "coverage": "VALUE"}, got
