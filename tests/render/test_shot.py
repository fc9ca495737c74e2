"""The shot layer, the skin material layer, the render driver (EXR/PNG, frame ranges) and the preview."""

from __future__ import annotations

from conftest import run_stage

import numpy as np
import pytest

import usdface  # noqa: F401
from usdface.errors import UsdFaceError

pytest.importorskip("mitsuba")


def _head_asset(path, animated=False):
    """A Loop-subdivided octahedron 'head' (radius 100 mm) with the usdface skin material, saved to ``path``."""
    from pxr import UsdGeom

    from tests.conftest import octahedron
    from usdface.usd import material, mesh as usdmesh, stage as st

    p, f = octahedron()
    s = st.new_stage()
    UsdGeom.Scope.Define(s, "/Face/Skin")
    m = usdmesh.write_loop_mesh(s, "/Face/Skin/Head", p * [90.0, 120.0, 100.0], f)
    if animated:
        s.SetStartTimeCode(1)
        s.SetEndTimeCode(3)
        op = UsdGeom.Xformable(s.GetPrimAtPath("/Face")).AddTranslateOp()
        op.Set((0.0, 0.0, 0.0), 1)
        op.Set((30.0, 0.0, 0.0), 3)
    mat = material.write_skin_material(s)
    material.bind_material(m, mat)
    st.save_atomic(s, path)
    return path


def test_skin_material_validates_and_renders_with_lafortune(tmp_path):
    from usdface.render import adapter
    from usdface.usd import stage as st
    from usdface.usd import validate

    asset = _head_asset(tmp_path / "head.usda")
    problems = validate.check_file(asset)
    assert not [p for p in problems if p.severity == validate.ERROR], problems
    build = adapter.build_scene(st.open_stage(asset), resolution=(16, 16), spp=1)
    assert build.materials == {"/Face/Looks/Skin": "lafortune"}


def test_skin_material_compliance_catches_wrong_types(tmp_path):
    from pxr import Sdf, UsdShade

    from usdface.usd import material, stage as st, validate

    s = st.new_stage()
    mat = material.write_skin_material(s)
    sh = UsdShade.Shader(s.GetPrimAtPath(f"{mat.GetPath()}/Lafortune"))
    sh.GetPrim().RemoveProperty("inputs:specular")
    sh.CreateInput("specular", Sdf.ValueTypeNames.Color3f).Set((1, 1, 1))
    errors = [p for p in validate.usd_validation(s) if p.severity == validate.ERROR]
    assert any("specular" in p.message and "float" in p.message for p in errors)


def test_shot_layer_frames_and_lights_the_face(tmp_path):
    from pxr import UsdGeom, UsdLux

    from usdface.io import image
    from usdface.render import frames, shot
    from usdface.usd import stage as st
    from usdface.usd import validate

    asset = _head_asset(tmp_path / "face.usda")
    out = shot.make_shot(asset, tmp_path / "shot.usda")
    layer_text = out.read_text()
    assert "./face.usda" in layer_text
    problems = validate.check_file(out)
    assert not [p for p in problems if p.severity == validate.ERROR], problems
    s = st.open_stage(out)
    cam = UsdGeom.Camera(s.GetPrimAtPath("/Shot/Camera"))
    assert cam.GetFocalLengthAttr().Get() == pytest.approx(850.0)  # 85 mm in tenths of a millimetre
    kinds = sorted(p.GetName() for p in s.Traverse() if p.HasAPI(UsdLux.LightAPI))
    assert kinds == ["Dome", "Fill", "Key", "Rim"]
    files = list(run_stage("render", {"shot": out}, tmp_path / "frame.exr", spp=16, resolution=(48, 48))
                 .products.values())
    assert [f.name for f in files] == ["frame.exr", "frame.png"]
    layers, meta = image.read_exr_layers(files[0])
    img = np.dstack([layers[c] for c in "RGB"])  # the finished beauty (its other layers: test_denoise.py)
    assert meta["camera"] == "/Shot/Camera" and meta["spp"] == "16" and meta["integrator"] == "direct"
    assert "variant" in meta and meta["version"].startswith("usdface")
    assert "renderSeconds" not in meta and meta["stage"] == "shot.usda"  # same inputs, same bytes
    g = img.mean(axis=2)
    face = np.abs(g - 0.03) > 0.003  # not the dim dome (constant radiance 0.03) seen directly
    assert 0.12 < face.mean() < 0.9  # framed: the head fills a good part of the picture, not all of it
    ys, xs = np.nonzero(face)
    assert abs(xs.mean() - 24) < 6 and abs(ys.mean() - 24) < 6
    assert 0.05 < float(np.median(g[face])) < 1.0  # exposed sensibly


def test_shot_lights_are_unnormalized_radiance_that_both_conventions_read_alike(tmp_path):
    """The portrait lights are authored as radiance (``normalize = 0``, ``L = E d^2 / (w h)``, the same
    number in any scene unit); the adapter reads the normalized form of the same light (intensity times
    the area in scene units) as the same radiance."""
    from pxr import Usd, UsdLux

    from usdface.render import lights, shot
    from usdface.usd import stage as st

    asset = _head_asset(tmp_path / "face.usda")
    s = st.open_stage(shot.make_shot(asset, tmp_path / "shot.usda"))
    centre = np.zeros(3)
    for name, _, _, dist, (w, h), irradiance in shot.PORTRAIT_LIGHTS:
        prim = s.GetPrimAtPath(f"/Shot/Lights/{name}")
        light = UsdLux.RectLight(prim)
        assert light.GetNormalizeAttr().Get() is False
        assert light.GetIntensityAttr().Get() == pytest.approx(irradiance * dist ** 2 / (w * h), rel=1e-6)
        info = lights.read_light(prim, Usd.TimeCode.Default())
        assert info.radiance == pytest.approx([light.GetIntensityAttr().Get()] * 3, rel=1e-6)
        # the light's solid angle at the head's centre times its radiance is about the irradiance asked for
        d = np.linalg.norm(info.to_world[:3, 3] - centre)
        assert info.radiance[0] * info.area / d ** 2 == pytest.approx(irradiance, rel=0.1)
        light.GetNormalizeAttr().Set(True)
        light.GetIntensityAttr().Set(float(info.radiance[0] * info.area))
        assert lights.read_light(prim, Usd.TimeCode.Default()).radiance == pytest.approx(info.radiance, rel=1e-6)
    dome = UsdLux.DomeLight(s.GetPrimAtPath("/Shot/Lights/Dome"))
    assert tuple(dome.GetColorAttr().Get()) == (1.0, 1.0, 1.0) and "inputs:color" in dome.GetPrim().GetPropertyNames()


def test_frame_range_names(tmp_path):
    from usdface.render import shot

    asset = _head_asset(tmp_path / "face.usda", animated=True)
    out = shot.make_shot(asset, tmp_path / "shot.usda")
    files = run_stage("render", {"shot": out}, tmp_path / "f.##.exr", frames="1:3", spp=2,
                      resolution=(16, 16)).products.values()
    assert sorted(f.name for f in files) == ["f.01.exr", "f.01.png", "f.02.exr", "f.02.png", "f.03.exr", "f.03.png"]
    files = run_stage("render", {"shot": out}, tmp_path / "g.png", frames="2:3", spp=1,
                      resolution=(8, 8)).products.values()
    assert sorted(f.name for f in files) == ["g.0002.png", "g.0003.png"]


def test_render_driver_bad_input(tmp_path):
    from usdface.render import frames

    asset = _head_asset(tmp_path / "face.usda")
    with pytest.raises(UsdFaceError, match="either --time or --frames"):
        run_stage("render", {"shot": asset}, tmp_path / "x.exr", time=1, frames="1:2")
    with pytest.raises(UsdFaceError, match=r"\.exr/\.png"):
        run_stage("render", {"shot": asset}, tmp_path / "x.jpg")
    with pytest.raises(UsdFaceError, match="no such file"):
        run_stage("render", {"shot": tmp_path / "missing.usda"}, tmp_path / "x.exr")
    with pytest.raises(UsdFaceError, match="A:B"):
        frames.parse_frames("1-3")
    with pytest.raises(UsdFaceError, match="finite"):
        frames.parse_frames("nan:1")
    with pytest.raises(UsdFaceError, match="more than the limit"):
        frames.parse_frames("1:1e9")
    assert frames.parse_frames("1:2:0.5") == [1.0, 1.5, 2.0]
    # no camera and no lights: warnings, not tracebacks
    with pytest.warns(UserWarning, match="no camera in .*face.usda: using a default framing camera"):
        run_stage("render", {"shot": asset}, tmp_path / "y.png", spp=1, resolution=(8, 8))


def test_preview_contact_sheet(tmp_path):
    pytest.importorskip("pyrender")
    from usdface.render import frames, shot

    asset = _head_asset(tmp_path / "face.usda", animated=True)
    try:
        files = list(run_stage("preview", {"asset": asset}, tmp_path / "sheet.png", frames="1:3",
                               size=(64, 64)).products.values())
    except UsdFaceError as exc:  # no EGL on this machine
        pytest.skip(str(exc))
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(files[0]))
    spec = buf.spec()
    assert (spec.width, spec.height) == (2 * 64 + 3 * 4, 2 * 64 + 3 * 4)  # 2 x 2 grid for 3 frames


def test_skin_material_with_a_relative_shader_definition(tmp_path):
    """An asset folder that carries its own copy of the shader definition validates and renders wherever it goes."""
    from pxr import UsdShade

    from usdface.render import adapter
    from usdface.render.materials import MaterialResolver, _shader_id
    from usdface.usd import material, stage as st, validate

    copy = material.export_shader_definition(tmp_path)
    assert copy == tmp_path / "shaders" / "LafortuneSkin.usda"
    s = st.new_stage()
    mat = material.write_skin_material(s, definition="./shaders/LafortuneSkin.usda")
    assert mat.GetPath() == "/Face/Looks/Skin"
    layer = st.save_atomic(s, tmp_path / "material.usda")
    root = st.compose_root(tmp_path / "face.usda", [layer])
    assert not [p for p in validate.check_file(root) if p.severity == validate.ERROR]
    stage = st.open_stage(root)
    assert _shader_id(UsdShade.Shader(stage.GetPrimAtPath("/Face/Looks/Skin/Lafortune"))) == "usdface:LafortuneSkin"
    info = MaterialResolver(adapter.resolve_time(stage, None))._material(
        UsdShade.Material(stage.GetPrimAtPath("/Face/Looks/Skin")), stage.GetPrimAtPath("/Face"))
    assert info.kind == "lafortune" and info.bsdf["lobes"] == 3
