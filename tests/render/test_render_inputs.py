"""Render inputs checked before Mitsuba sees them: one-line errors naming the stage file and the prim.

Each test writes a small stage (a card, a camera, a sphere light) with one defect and renders it:
the error names the file and the prim, and no picture (nor a temporary file) is left behind. A
NaN pixel is never written: a material whose colour is NaN fails after rendering, naming the mesh.
"""

import math

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

from usdface.errors import UsdFaceError
from usdface.files import TEMP_MARK
from usdface.render import camera as cammod
from usdface.usd import mesh as M
from usdface.usd import stage as S
from conftest import grid_patch, run_stage

NAN, INF = math.nan, math.inf


def _stage(tmp_path, camera=None, light=None, light_kind="sphere", mesh_xform=None, diffuse=(0.5, 0.5, 0.5),
           name="card.usda"):
    """A lit card seen by ``/Face/Camera``; ``camera``/``light`` map attribute names to values to author
    (``xform``: a 4x4 matrix as nested rows, USD's row-vector convention)."""
    p, f, uv = grid_patch(4)
    st = S.new_stage()
    mesh = M.write_render_mesh(st, "/Face/Card", p - [5, 5, 0], f, uv)
    if mesh_xform is not None:
        UsdGeom.Xformable(mesh).AddTransformOp().Set(Gf.Matrix4d(mesh_xform))
    mat = UsdShade.Material.Define(st, "/Face/Looks/Card")
    shader = UsdShade.Shader.Define(st, "/Face/Looks/Card/Preview")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    mat.CreateSurfaceOutput().ConnectToSource(shader.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)

    kinds = {"sphere": UsdLux.SphereLight, "rect": UsdLux.RectLight, "disk": UsdLux.DiskLight,
             "distant": UsdLux.DistantLight, "dome": UsdLux.DomeLight}
    lt = kinds[light_kind].Define(st, "/Face/Light")
    values = {"intensity": 50.0, **({"radius": 2.0} if light_kind in ("sphere", "disk") else {}),
              **({"width": 4.0, "height": 4.0} if light_kind == "rect" else {}), **(light or {})}
    xf = values.pop("xform", None)
    if xf is not None:
        UsdGeom.Xformable(lt).AddTransformOp().Set(Gf.Matrix4d(xf))
    else:
        UsdGeom.Xformable(lt).AddTranslateOp().Set((0, 0, 20))
    for k, v in values.items():
        attr = lt.GetPrim().GetAttribute(f"inputs:{k}")
        if k == "enableColorTemperature":
            attr.Set(bool(v))
        elif k == "color":
            attr.Set(Gf.Vec3f(*v))
        else:
            attr.Set(float(v))

    cam = UsdGeom.Camera.Define(st, "/Face/Camera")
    values = {"focalLength": 50.0, "horizontalAperture": 24.0, "verticalAperture": 24.0,
              "clippingRange": (1.0, 1000.0), **(camera or {})}
    xf = values.pop("xform", None)
    UsdGeom.Xformable(cam).AddTransformOp().Set(Gf.Matrix4d(
        xf if xf is not None else [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 40, 1]]))
    for k, v in values.items():
        attr = cam.GetPrim().GetAttribute(k)
        attr.Set(Gf.Vec2f(*v) if k == "clippingRange" else float(v))
    return S.save_atomic(st, tmp_path / name)


def _left(tmp_path):
    return sorted(p.name for p in tmp_path.iterdir() if p.suffix in (".exr", ".png") or TEMP_MARK in p.name)


def _fails(tmp_path, stage, *needles):
    out = tmp_path / "frame.exr"
    with pytest.raises(UsdFaceError) as exc:
        run_stage("render", {"shot": stage}, out, spp=1, resolution=(8, 8))
    line = str(exc.value)
    assert "\n" not in line and len(line) < 300, line
    assert str(stage) in line, line
    for n in needles:
        assert n in line, (n, line)
    assert _left(tmp_path) == [], _left(tmp_path)
    return line


def test_the_card_renders(tmp_path):
    """The stage the other tests break renders as is: a lit card, finite, not black."""
    r = run_stage("render", {"shot": _stage(tmp_path)}, tmp_path / "frame.exr", spp=4, resolution=(16, 16))
    assert r.path.is_file() and r.products["png"].is_file()
    assert r.metrics["mean"] > 0.01 and math.isfinite(r.metrics["mean"])


ZERO_SCALE = [[0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 40, 1]]
NAN_XFORM = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [NAN, 0, 40, 1]]


@pytest.mark.parametrize("values, needles", [
    ({"focalLength": NAN}, ("focalLength", "nan")),
    ({"focalLength": INF}, ("focalLength", "inf")),
    ({"focalLength": 0.0}, ("focalLength", "> 0")),
    ({"focalLength": -50.0}, ("focalLength", "-50")),
    ({"horizontalAperture": NAN}, ("horizontalAperture",)),
    ({"horizontalAperture": 0.0}, ("horizontalAperture",)),
    ({"verticalAperture": -1.0}, ("verticalAperture",)),
    ({"verticalAperture": INF}, ("verticalAperture",)),
    ({"clippingRange": (0.0, 1000.0)}, ("clippingRange", "0 < near < far")),
    ({"clippingRange": (-1.0, 1000.0)}, ("clippingRange",)),
    ({"clippingRange": (1000.0, 1.0)}, ("clippingRange", "(1000, 1)")),
    ({"clippingRange": (5.0, 5.0)}, ("clippingRange",)),
    ({"clippingRange": (NAN, 1000.0)}, ("clippingRange", "finite")),
    ({"clippingRange": (1.0, INF)}, ("clippingRange", "finite")),
    ({"xform": ZERO_SCALE}, ("singular",)),
    ({"xform": NAN_XFORM}, ("NaN",)),
])
def test_bad_camera_is_one_line_naming_the_prim(tmp_path, values, needles):
    _fails(tmp_path, _stage(tmp_path, camera=values), "camera /Face/Camera", *needles)


@pytest.mark.parametrize("kind, values, needles", [
    ("sphere", {"intensity": NAN}, ("intensity", "nan")),
    ("sphere", {"intensity": INF}, ("intensity",)),
    ("sphere", {"intensity": -1.0}, ("intensity", ">= 0")),
    ("sphere", {"exposure": NAN}, ("exposure",)),
    ("sphere", {"exposure": 5000.0}, ("overflows",)),
    ("sphere", {"color": (1.0, NAN, 1.0)}, ("color",)),
    ("sphere", {"color": (1.0, -0.5, 1.0)}, ("color", "-0.5")),
    ("sphere", {"radius": NAN}, ("radius",)),
    ("sphere", {"radius": -2.0}, ("radius", ">= 0")),
    ("sphere", {"enableColorTemperature": True, "colorTemperature": NAN}, ("colorTemperature",)),
    ("sphere", {"xform": ZERO_SCALE}, ("singular",)),
    ("sphere", {"xform": NAN_XFORM}, ("NaN",)),
    ("rect", {"width": 0.0}, ("width", "zero size")),
    ("rect", {"height": INF}, ("height",)),
    ("rect", {"xform": ZERO_SCALE}, ("singular",)),
    ("disk", {"radius": 0.0}, ("radius",)),
    ("distant", {"angle": INF}, ("angle",)),
    ("distant", {"intensity": -3.0}, ("intensity",)),
    ("dome", {"intensity": NAN}, ("intensity",)),
    ("dome", {"xform": ZERO_SCALE}, ("singular",)),
])
def test_bad_light_is_one_line_naming_the_prim(tmp_path, kind, values, needles):
    _fails(tmp_path, _stage(tmp_path, light=values, light_kind=kind), "light /Face/Light", *needles)


def test_point_light_needs_only_a_position(tmp_path):
    """A sphere light of radius 0 is a point: a zero-scale transform leaves its position, so it renders."""
    st = _stage(tmp_path, light={"radius": 0.0, "xform": ZERO_SCALE[:3] + [[0, 0, 20, 1]]})
    r = run_stage("render", {"shot": st}, tmp_path / "frame.exr", spp=2, resolution=(8, 8))
    assert r.metrics["mean"] > 0 and math.isfinite(r.metrics["mean"])


def test_singular_mesh_transform(tmp_path):
    st = _stage(tmp_path, mesh_xform=[[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    _fails(tmp_path, st, "mesh /Face/Card", "singular")


def test_nan_mesh_transform(tmp_path):
    st = _stage(tmp_path, mesh_xform=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, INF, 0, 1]])
    _fails(tmp_path, st, "mesh /Face/Card", "NaN or infinite")


def test_nan_material_never_writes_a_nan_picture(tmp_path):
    """Nothing checks a material's colour before rendering; the picture's NaN pixels are caught and the
    mesh they show is named."""
    line = _fails(tmp_path, _stage(tmp_path, diffuse=(NAN, 0.5, 0.5)), "NaN or infinite pixels")
    assert "/Face/Card" in line, line


def test_scaled_camera_renders_as_unscaled(tmp_path):
    """Mitsuba refuses scale in a sensor's transform; a uniformly scaled camera sees exactly what the
    unscaled one sees (same eye, same view rays), so both pictures are identical."""
    a = _stage(tmp_path, name="a.usda")
    b = _stage(tmp_path, name="b.usda", camera={"xform": [[3, 0, 0, 0], [0, 3, 0, 0], [0, 0, 3, 0], [0, 0, 40, 1]]})
    ra = run_stage("render", {"shot": a}, tmp_path / "a.exr", spp=2, resolution=(8, 8))
    rb = run_stage("render", {"shot": b}, tmp_path / "b.exr", spp=2, resolution=(8, 8))
    from usdface.io.image import read_image

    # the same picture, up to the last bits that Mitsuba's parallel sample accumulation leaves to chance
    np.testing.assert_allclose(read_image(ra.path, "auto"), read_image(rb.path, "auto"), rtol=1e-5, atol=1e-7)


def test_resolution_memory_bound(tmp_path, monkeypatch):
    """--resolution within MAX_SIDE but over the pixel cap fails before rendering; the cap is raised (or
    lowered) with USDFACE_MAX_PIXELS."""
    st = _stage(tmp_path)
    with pytest.raises(UsdFaceError, match="USDFACE_MAX_PIXELS") as exc:
        run_stage("render", {"shot": st}, tmp_path / "frame.exr", spp=1, resolution=(16384, 16384))
    assert "268435456 pixels" in str(exc.value) and "128 GiB" in str(exc.value)  # a finished frame's memory
    with pytest.raises(UsdFaceError, match="USDFACE_MAX_PIXELS") as exc:
        run_stage("render", {"shot": st}, tmp_path / "frame.exr", spp=1, resolution=(16384, 16384), denoise=False)
    assert "268435456 pixels" in str(exc.value) and "16 GiB" in str(exc.value)  # the beauty's alone
    monkeypatch.setenv("USDFACE_MAX_PIXELS", "63")
    with pytest.raises(UsdFaceError, match="more than the limit of 63 pixels"):
        run_stage("render", {"shot": st}, tmp_path / "frame.exr", spp=1, resolution=(8, 8))
    monkeypatch.setenv("USDFACE_MAX_PIXELS", "64")
    assert run_stage("render", {"shot": st}, tmp_path / "frame.exr", spp=1, resolution=(8, 8)).path.is_file()
    monkeypatch.setenv("USDFACE_MAX_PIXELS", "lots")
    with pytest.raises(UsdFaceError, match="USDFACE_MAX_PIXELS='lots' must be a positive whole number"):
        run_stage("render", {"shot": st}, tmp_path / "other.exr", spp=1, resolution=(8, 8))
    assert cammod.DEFAULT_MAX_PIXELS * cammod.FILM_BYTES_PER_PIXEL == 2 * 2 ** 30


def test_default_resolution_from_a_thin_aperture_is_bounded(tmp_path):
    """--resolution 0 0 takes the camera's aspect: an aperture 10^6 times taller than wide fails cleanly."""
    st = _stage(tmp_path, camera={"horizontalAperture": 1e-3, "verticalAperture": 1e3})
    _fails_default = tmp_path / "frame.exr"
    with pytest.raises(UsdFaceError, match="more than the limit") as exc:
        run_stage("render", {"shot": st}, _fails_default, spp=1)
    assert str(st) in str(exc.value) and _left(tmp_path) == []


def test_many_passes_average_to_one_picture(tmp_path, monkeypatch):
    """More samples than one Mitsuba pass takes are rendered in passes: a 64-sample picture rendered in
    16 passes of 4 has the same mean as one pass, to Monte Carlo noise."""
    from usdface.render import adapter

    st = _stage(tmp_path)
    one = run_stage("render", {"shot": st}, tmp_path / "one.exr", spp=64, resolution=(16, 16)).metrics["mean"]
    monkeypatch.setattr(adapter, "MAX_SAMPLES_PER_PASS", 16 * 16 * 4)
    many = run_stage("render", {"shot": st}, tmp_path / "many.exr", spp=64, resolution=(16, 16)).metrics["mean"]
    assert many == pytest.approx(one, rel=0.03) and many != one


def test_bad_camera_through_the_cli(tmp_path, cli):
    st = _stage(tmp_path, camera={"clippingRange": (10.0, 1.0)})
    r = cli("render", st, "-o", tmp_path / "frame.exr", "--spp", "1", "--resolution", "8", "8")
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith(f"usdface: error: {st}: camera /Face/Camera: clippingRange"), lines[0]
    assert _left(tmp_path) == []


def test_nan_light_through_the_cli(tmp_path, cli):
    st = _stage(tmp_path, light={"intensity": NAN})
    r = cli("render", st, "-o", tmp_path / "frame.png", "--spp", "1", "--resolution", "8", "8")
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith(f"usdface: error: {st}: light /Face/Light: inputs:intensity"), lines[0]
    assert _left(tmp_path) == []


@pytest.mark.parametrize("params, needle", [
    ({"spp": 10 ** 9}, "spp must be <= 16777216"),
    ({"spp": 10 ** 6}, "spp = 1000000 is over the size limit 65536"),
    ({"resolution": (100000, 100000)}, "resolution must be <= 65536"),
    ({"resolution": (20000, 20000)}, "resolution = 20000 is over the size limit 16384"),
    ({"resolution": (16384, 16384)}, "USDFACE_MAX_PIXELS"),
    ({"resolution": (8, 0)}, "give both sides"),
    ({"frames": "nan:1"}, "finite"),
    ({"frames": "0:inf"}, "finite"),
    ({"frames": "1:1e9"}, "more than the limit"),
    ({"time": INF}, "time must be a finite number"),
    ({"time": 1.0, "frames": "1:2"}, "not both"),
])
def test_render_options_checked_before_work(tmp_path, params, needle):
    """The option examples of issue 8: every one a one-line error before the stage is even opened."""
    st = tmp_path / "not-even-read.usda"
    st.write_text("#usda 1.0\n")
    with pytest.raises(UsdFaceError, match=needle.replace("(", r"\(")) as exc:
        run_stage("render", {"shot": st}, tmp_path / "frame.exr", **params)
    assert "\n" not in str(exc.value) and _left(tmp_path) == []


@pytest.mark.parametrize("params, needle", [
    ({"size": (1, 0)}, "give both sides"),
    ({"size": (0, 5)}, "give both sides"),
    ({"size": (8192, 8192)}, "USDFACE_MAX_PIXELS"),
    ({"size": (2048, 2048), "frames": "1:100"}, "100 frames"),
])
def test_preview_options_checked_before_work(tmp_path, params, needle):
    """Found by tests/test_fuzz_cli.py: ``preview --size 1 0`` divided by zero in the renderer."""
    st = tmp_path / "not-even-read.usda"
    st.write_text("#usda 1.0\n")
    with pytest.raises(UsdFaceError, match=needle):
        run_stage("preview", {"asset": st}, tmp_path / "preview.png", **params)
    assert _left(tmp_path) == []
