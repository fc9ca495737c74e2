"""``usdface render / shot / preview`` from the command line: outputs, warnings and one-line errors."""

import numpy as np
from pxr import Sdf, UsdGeom, UsdLux, UsdShade

from usdface.usd import mesh as M
from usdface.usd import stage as S
from conftest import grid_patch


def _stage(tmp_path, texture=None, camera=False):
    p, f, uv = grid_patch(6)
    st = S.new_stage()
    mesh = M.write_render_mesh(st, "/Face/Card", p - [5, 5, 0], f, uv)
    mat = UsdShade.Material.Define(st, "/Face/Looks/Card")
    shader = UsdShade.Shader.Define(st, "/Face/Looks/Card/Preview")
    shader.CreateIdAttr("UsdPreviewSurface")
    if texture is not None:
        reader = UsdShade.Shader.Define(st, "/Face/Looks/Card/st")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        tex = UsdShade.Shader.Define(st, "/Face/Looks/Card/Tex")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture)
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
            reader.CreateOutput("result", Sdf.ValueTypeNames.Float2))
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
            tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    mat.CreateSurfaceOutput().ConnectToSource(shader.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
    light = UsdLux.SphereLight.Define(st, "/Face/Light")
    light.CreateRadiusAttr(2.0)
    light.CreateIntensityAttr(50.0)
    UsdGeom.Xformable(light).AddTranslateOp().Set((0, 0, 20))
    if camera:
        cam = UsdGeom.Camera.Define(st, "/Face/Camera")
        UsdGeom.Xformable(cam).AddTranslateOp().Set((0, 0, 40))
    return S.save_atomic(st, tmp_path / "card.usda")


def test_render_without_camera_warns_and_writes_exr_and_png(tmp_path, cli):
    stage = _stage(tmp_path)
    r = cli("render", stage, "-o", tmp_path / "frame.exr", "--spp", "4", "--resolution", "32", "32")
    assert r.returncode == 0, r.stderr
    assert "no camera" in r.stderr and "default framing camera" in r.stderr
    assert (tmp_path / "frame.exr").is_file() and (tmp_path / "frame.png").is_file()


def test_render_missing_texture_is_one_line(tmp_path, cli):
    stage = _stage(tmp_path, texture="./textures/missing.png", camera=True)
    r = cli("render", stage, "-o", tmp_path / "frame.exr", "--spp", "4", "--resolution", "32", "32")
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "missing.png" in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "frame.exr").exists()


def test_render_missing_stage(tmp_path, cli):
    r = cli("render", tmp_path / "nope.usda", "-o", tmp_path / "frame.exr")
    assert r.returncode == 1 and "nope.usda: no such file" in r.stderr and "Traceback" not in r.stderr


def test_shot_then_render_and_preview(tmp_path, cli):
    stage = _stage(tmp_path)
    r = cli("shot", stage, "-o", tmp_path / "shot.usda")
    assert r.returncode == 0, r.stderr
    r = cli("check", tmp_path / "shot.usda")
    assert r.returncode == 0, r.stdout
    r = cli("render", tmp_path / "shot.usda", "-o", tmp_path / "shot.png", "--spp", "4", "--resolution", "32", "32")
    assert r.returncode == 0 and "no camera" not in r.stderr, r.stderr
    r = cli("preview", tmp_path / "shot.usda", "-o", tmp_path / "preview.png")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "preview.png").read_bytes()[:4] == b"\x89PNG"
