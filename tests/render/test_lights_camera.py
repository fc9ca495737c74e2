"""UsdLux lights against analytic irradiance, and UsdGeomCamera framing, projection and depth of field."""

from __future__ import annotations

import math

import numpy as np
import pytest

import usdface  # noqa: F401

pytest.importorskip("mitsuba")

ALBEDO = 0.5


def _stage_with_floor(albedo=ALBEDO, size=400.0):
    """A diffuse floor (y = 0, facing +Y) and a narrow camera looking at the origin from 45 degrees."""
    from pxr import Sdf, UsdGeom, UsdShade

    from usdface.usd import stage as st

    s = st.new_stage()
    m = UsdGeom.Mesh.Define(s, "/Face/Floor")
    h = size / 2
    m.CreatePointsAttr([(-h, 0, -h), (-h, 0, h), (h, 0, h), (h, 0, -h)])
    m.CreateFaceVertexCountsAttr([4])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    m.CreateSubdivisionSchemeAttr("none")
    mat = UsdShade.Material.Define(s, "/Face/Looks/Floor")
    sh = UsdShade.Shader.Define(s, "/Face/Looks/Floor/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((albedo,) * 3)
    sh.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
    cam = UsdGeom.Camera.Define(s, "/Face/Camera")
    x = UsdGeom.Xformable(cam)
    x.AddTranslateOp().Set((0.0, 300.0, 300.0))
    x.AddRotateXOp().Set(-45.0)
    cam.CreateFocalLengthAttr(5000.0)  # narrow: the centre pixels see about a millimetre of floor
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    return s


def _centre(s, spp=256, res=(16, 16)):
    from usdface.render import adapter

    img, build, _ = adapter.render_stage(s, resolution=res, spp=spp, seed=5)
    c = res[0] // 2
    return float(img[c - 2:c + 2, c - 2:c + 2].mean()), build


def _rect_factor(a, b, h):
    """Irradiance / radiance at a point below the corner of an a x b rectangle parallel to it at height h."""
    A, B = a / h, b / h
    sa, sb = math.sqrt(1 + A * A), math.sqrt(1 + B * B)
    return 0.5 * (A / sa * math.atan(B / sa) + B / sb * math.atan(A / sb))


def _rect(s, w, h, height, intensity, normalize=False):
    from pxr import UsdGeom, UsdLux

    light = UsdLux.RectLight.Define(s, "/Face/Key")
    light.CreateWidthAttr(w)
    light.CreateHeightAttr(h)
    light.CreateIntensityAttr(intensity)
    light.CreateNormalizeAttr(normalize)
    x = UsdGeom.Xformable(light)
    x.AddTranslateOp().Set((0.0, height, 0.0))
    x.AddRotateXOp().Set(-90.0)  # -Z (emission) -> -Y, down
    return light


def test_rect_light_gives_the_analytic_irradiance():
    s = _stage_with_floor()
    w, h, height, L = 60.0, 40.0, 50.0, 10.0
    _rect(s, w, h, height, L)
    got, build = _centre(s)
    e = 4 * L * _rect_factor(w / 2, h / 2, height)  # four corner rectangles
    want = ALBEDO / math.pi * e
    print(f"rect light: rendered {got:.5f}, analytic {want:.5f} ({got / want - 1:+.2%})")
    assert build.lights[0].kind == "rect"
    assert got == pytest.approx(want, rel=0.015)


def test_normalize_divides_by_world_area():
    from pxr import UsdGeom

    s = _stage_with_floor()
    w, h, height, L = 60.0, 40.0, 50.0, 10.0
    light = _rect(s, w / 2, h, height, L * w * h, normalize=True)
    UsdGeom.Xformable(light).AddScaleOp().Set((2.0, 1.0, 1.0))  # world width w
    got, build = _centre(s)
    want = ALBEDO / math.pi * 4 * L * _rect_factor(w / 2, h / 2, height)
    assert build.lights[0].area == pytest.approx(w * h)
    assert got == pytest.approx(want, rel=0.015)


def test_exposure_and_colour():
    from usdface.render import lights

    s = _stage_with_floor()
    light = _rect(s, 10.0, 10.0, 50.0, 2.0)
    light.CreateExposureAttr(3.0)
    light.CreateColorAttr((1.0, 0.5, 0.25))
    from pxr import Usd

    info = lights.read_lights(s, Usd.TimeCode.Default())[0]
    np.testing.assert_allclose(info.radiance, [16.0, 8.0, 4.0])


def test_colour_temperature_is_white_near_d65():
    from usdface.render.lights import blackbody_rgb

    rgb = blackbody_rgb(6504)
    assert np.ptp(rgb / rgb.mean()) < 0.1
    warm = blackbody_rgb(3000)
    assert warm[0] > warm[1] > warm[2]


def test_disk_light_on_axis():
    from pxr import UsdGeom, UsdLux

    s = _stage_with_floor()
    r, height, L = 30.0, 60.0, 10.0
    light = UsdLux.DiskLight.Define(s, "/Face/Key")
    light.CreateRadiusAttr(r)
    light.CreateIntensityAttr(L)
    x = UsdGeom.Xformable(light)
    x.AddTranslateOp().Set((0.0, height, 0.0))
    x.AddRotateXOp().Set(-90.0)
    got, _ = _centre(s)
    want = ALBEDO / math.pi * math.pi * L * r * r / (height * height + r * r)
    assert got == pytest.approx(want, rel=0.015)


def test_sphere_light_overhead():
    from pxr import UsdGeom, UsdLux

    s = _stage_with_floor()
    r, d, L = 10.0, 80.0, 10.0
    light = UsdLux.SphereLight.Define(s, "/Face/Key")
    light.CreateRadiusAttr(r)
    light.CreateIntensityAttr(L)
    UsdGeom.Xformable(light).AddTranslateOp().Set((0.0, d, 0.0))
    got, _ = _centre(s)
    want = ALBEDO / math.pi * math.pi * L * (r / d) ** 2
    assert got == pytest.approx(want, rel=0.015)


@pytest.mark.parametrize("normalize", [True, False])
def test_distant_light_irradiance(normalize):
    from pxr import UsdGeom, UsdLux

    s = _stage_with_floor()
    light = UsdLux.DistantLight.Define(s, "/Face/Sun")
    light.CreateIntensityAttr(3.0)
    light.CreateNormalizeAttr(normalize)
    light.CreateAngleAttr(5.0)
    UsdGeom.Xformable(light).AddRotateXOp().Set(-60.0)  # 30 degrees from the floor's normal
    got, build = _centre(s, spp=16)
    e = 3.0 if normalize else 3.0 * 2 * math.pi * (1 - math.cos(math.radians(2.5)))
    want = ALBEDO / math.pi * e * math.cos(math.radians(30))
    assert got == pytest.approx(want, rel=1e-3)


def _card_stage(focal, h_ap, v_ap, dist=500.0, width=100.0, projection="perspective"):
    from pxr import UsdGeom, UsdLux

    from usdface.usd import stage as st

    s = st.new_stage()
    m = UsdGeom.Mesh.Define(s, "/Face/Card")
    w = width / 2
    m.CreatePointsAttr([(-w, -w, 0), (w, -w, 0), (w, w, 0), (-w, w, 0)])
    m.CreateFaceVertexCountsAttr([4])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    m.CreateSubdivisionSchemeAttr("none")
    dome = UsdLux.DomeLight.Define(s, "/Face/Dome")
    dome.CreateIntensityAttr(1.0)
    cam = UsdGeom.Camera.Define(s, "/Face/Camera")
    UsdGeom.Xformable(cam).AddTranslateOp().Set((0.0, 0.0, dist))
    cam.CreateFocalLengthAttr(focal)
    cam.CreateHorizontalApertureAttr(h_ap)
    cam.CreateVerticalApertureAttr(v_ap)
    cam.CreateProjectionAttr(projection)
    return s, cam


def _card_width_px(img):
    # the card (grey 0.5 under a white dome) against the dome (1.0)
    dark = img.mean(axis=2) < 0.75
    return dark.sum(axis=1).max(), dark.sum(axis=0).max()


def test_fov_from_apertures():
    from usdface.render import adapter, camera

    s, _ = _card_stage(focal=50.0, h_ap=36.0, v_ap=24.0)
    build = adapter.build_scene(s, resolution=(96, 64), spp=1)
    fov, axis = build.camera.fov((96, 64))
    assert axis == "y" or axis == "x"
    assert build.camera.fov((96, 64))[0] == pytest.approx(math.degrees(2 * math.atan(24 / 100)))  # aspects match
    assert build.camera.fov((64, 64)) == (pytest.approx(math.degrees(2 * math.atan(36 / 100))), "x")  # fit: width
    img, _ = adapter.render(build)
    wpx, hpx = _card_width_px(img)
    # the card spans width / (2 d tan(fov_x / 2)) of the image: 100 / (2 * 500 * 0.36) of 96 px
    assert wpx == pytest.approx(96 * 100 / (2 * 500 * 0.36), abs=1.5)
    assert hpx == pytest.approx(64 * 100 / (2 * 500 * 0.24), abs=1.5)
    assert camera.sensor_dict(build.camera, (96, 64))["type"] == "perspective"
    assert adapter.build_scene(s, resolution=None, spp=1).resolution == (512, 341)  # the aperture's 3:2


def test_orthographic_spans_the_aperture_in_tenths_of_a_unit():
    from usdface.render import adapter

    s, _ = _card_stage(focal=50.0, h_ap=2000.0, v_ap=2000.0, projection="orthographic")  # 200 units wide
    img, build, _ = adapter.render_stage(s, resolution=(64, 64), spp=4)
    wpx, hpx = _card_width_px(img)
    assert wpx == pytest.approx(32, abs=1.5) and hpx == pytest.approx(32, abs=1.5)


def _edge_width(row):
    g = (row - row.min()) / max(np.ptp(row), 1e-9)
    return int(((g > 0.1) & (g < 0.9)).sum())


def test_thinlens_focuses_at_focus_distance():
    from usdface.render import adapter

    s, cam = _card_stage(focal=500.0, h_ap=360.0, v_ap=360.0, dist=500.0)
    cam.CreateFStopAttr(2.0)
    cam.CreateFocusDistanceAttr(500.0)
    sharp, build, _ = adapter.render_stage(s, resolution=(64, 64), spp=64)
    assert build.camera.aperture_radius == pytest.approx(0.1 * 500 / 4)  # 12.5 scene units
    assert build.scene["sensor"]["type"] == "thinlens"
    cam.GetFocusDistanceAttr().Set(250.0)
    blurred, _, _ = adapter.render_stage(s, resolution=(64, 64), spp=64)
    r = 32
    e_sharp, e_blur = _edge_width(sharp[r, :, 0]), _edge_width(blurred[r, :, 0])
    print(f"thinlens edge widths: in focus {e_sharp} px, defocused {e_blur} px")
    assert e_sharp <= 3  # the pixel filter's width
    # defocus blur: circle of confusion = 2 R |d - f| / f of scene width at the card: 25 * 250 / 250 = 25 units,
    # the image spans 2 * 500 * 0.36 = 360 units / 64 px: about 4.4 px
    assert e_blur >= e_sharp + 3


def test_dome_texture_follows_the_openexr_latlong_convention(tmp_path):
    """USD domes are OpenEXR lat-long maps (u = 0.25 is +X, the top row +Y), as Mitsuba's envmap: no extra rotation."""
    import OpenImageIO as oiio
    from pxr import Sdf, UsdGeom, UsdLux

    from usdface.render import adapter
    from usdface.usd import stage as st

    w, h = 64, 32
    env = np.full((h, w, 3), 0.01, np.float32)
    env[12:20, 14:18] = 50.0  # around u = 0.25, v = 0.5: the +X horizon
    path = tmp_path / "env.exr"
    buf = oiio.ImageBuf(oiio.ImageSpec(w, h, 3, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(0, w, 0, h), env)
    assert buf.write(str(path))
    s = st.new_stage()
    dome = UsdLux.DomeLight.Define(s, "/Face/Dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath(str(path)))
    cam = UsdGeom.Camera.Define(s, "/Face/Camera")
    build = adapter.build_scene(s, resolution=(8, 8), spp=1)
    assert build.lights[0].texture == str(path)
    from usdface.render import lights as lightmod

    mi = adapter.mitsuba()
    envmap = mi.load_dict(lightmod.emitter_entries(build.lights[0])["Face_Dome"])
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(-1.0, 0.0, 0.0)  # looking from the scene towards +X
    plus_x = float(np.asarray(envmap.eval(si))[0].ravel()[0])
    si.wi = mi.Vector3f(1.0, 0.0, 0.0)
    minus_x = float(np.asarray(envmap.eval(si))[0].ravel()[0])
    assert plus_x == pytest.approx(50.0, rel=1e-3) and minus_x == pytest.approx(0.01, rel=1e-3)
