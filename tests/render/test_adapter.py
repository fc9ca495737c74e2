"""The adapter against Mitsuba itself, time codes, textures, Loop meshes and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

import usdface  # noqa: F401
from usdface.errors import UsdFaceError

pytest.importorskip("mitsuba")

RES = (64, 64)


def _mi():
    from usdface.render import adapter

    return adapter.mitsuba()


def _quad(stage, path, points, color=None):
    from pxr import UsdGeom

    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([tuple(map(float, p)) for p in points])
    m.CreateFaceVertexCountsAttr([4])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    m.CreateSubdivisionSchemeAttr("none")
    _flat_normals(m, points, [[0, 1, 2, 3]])
    return m


def _cube(stage, path, centre, half):
    from pxr import UsdGeom

    c = np.asarray(centre, float)
    p = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * half + c
    # outward, counter-clockwise quads of the corners (x, y, z) -> index 4x + 2y + z
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([tuple(map(float, q)) for q in p])
    m.CreateFaceVertexCountsAttr([4] * 6)
    m.CreateFaceVertexIndicesAttr([i for q in quads for i in q])
    m.CreateSubdivisionSchemeAttr("none")
    _flat_normals(m, p, quads)
    return m


def _flat_normals(mesh, points, quads):
    """Author face-varying flat normals (renderers differ on what an un-normalled polygonal mesh means)."""
    from pxr import UsdGeom

    p = np.asarray(points, float)
    fv = []
    for q in quads:
        n = np.cross(p[q[1]] - p[q[0]], p[q[2]] - p[q[0]])
        fv += [tuple(n / np.linalg.norm(n))] * len(q)
    mesh.CreateNormalsAttr(fv)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)


def _diffuse_material(stage, path, rgb, bind_to=()):
    from pxr import Sdf, UsdShade

    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, f"{path}/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(tuple(rgb))
    sh.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)  # no specular lobe: Lambertian
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    for prim in bind_to:
        UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(mat)
    return mat, sh


def lambert_stage():
    """Floor + box (diffuse 0.6 / 0.3), one rect light pointing down, a camera looking down at 20 degrees."""
    from pxr import UsdGeom, UsdLux

    from usdface.usd import stage as st

    s = st.new_stage()
    floor = _quad(s, "/Face/Floor", [(-100, 0, -100), (-100, 0, 100), (100, 0, 100), (100, 0, -100)])
    box = _cube(s, "/Face/Box", (0, 30, 0), 30)
    _diffuse_material(s, "/Face/Looks/Floor", (0.6, 0.6, 0.6), [floor])
    _diffuse_material(s, "/Face/Looks/Box", (0.3, 0.5, 0.2), [box])
    light = UsdLux.RectLight.Define(s, "/Face/Light")
    light.CreateWidthAttr(80.0)
    light.CreateHeightAttr(40.0)
    light.CreateIntensityAttr(20.0)
    x = UsdGeom.Xformable(light)
    x.AddTranslateOp().Set((20.0, 200.0, 40.0))
    x.AddRotateXOp().Set(-90.0)
    cam = UsdGeom.Camera.Define(s, "/Face/Camera")
    x = UsdGeom.Xformable(cam)
    x.AddTranslateOp().Set((0.0, 120.0, 260.0))
    x.AddRotateXOp().Set(-20.0)
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateClippingRangeAttr((1.0, 10000.0))
    return s


def lambert_reference_dict(spp):
    """The same scene built directly from Mitsuba's built-in shapes, ``diffuse`` BSDF, area light and camera."""
    mi = _mi()
    T = mi.ScalarTransform4f
    th = math.radians(-20.0)
    origin = mi.ScalarPoint3f(0, 120, 260)
    d = mi.ScalarVector3f(0, math.sin(th), -math.cos(th))
    up = mi.ScalarVector3f(0, math.cos(th), math.sin(th))
    return {
        "type": "scene",
        "integrator": {"type": "direct"},
        "sensor": {"type": "perspective", "fov": math.degrees(2 * math.atan(36 / 100)), "fov_axis": "x",
                   "near_clip": 1.0, "far_clip": 10000.0,
                   "to_world": T().look_at(origin=origin, target=origin + d, up=up),
                   "film": {"type": "hdrfilm", "width": RES[0], "height": RES[1], "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale([100, 100, 1]),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}},
        "box": {"type": "cube", "to_world": T().translate([0, 30, 0]).scale(30),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.3, 0.5, 0.2]}}},
        "light": {"type": "rectangle",
                  "to_world": T().translate([20, 200, 40]).rotate([1, 0, 0], 90).scale([40, 20, 1]),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [20.0, 20.0, 20.0]}}},
    }


def mean_rel_diff(a, b, lit):
    return float(np.abs(a[lit] - b[lit]).mean() / b[lit].mean())


def test_lambertian_scene_matches_mitsuba_builtins():
    from usdface.render import adapter

    mi = _mi()
    spp = 1024
    img, build, _ = adapter.render_stage(lambert_stage(), resolution=RES, spp=spp, seed=1)
    ref = np.array(mi.render(mi.load_dict(lambert_reference_dict(spp)), spp=spp, seed=2))[..., :3]
    assert build.materials == {"/Face/Looks/Floor": "diffuse", "/Face/Looks/Box": "diffuse"}
    lit = ref.mean(axis=2) > 0.05 * ref.mean()
    assert lit.mean() > 0.4
    d = mean_rel_diff(img, ref, lit)
    bias = abs(img[lit].mean() - ref[lit].mean()) / ref[lit].mean()
    print(f"adapter vs Mitsuba built-ins: mean |diff| / mean = {d:.4f}, bias = {bias:.5f}")
    assert d < 0.01
    assert bias < 0.003


def _animated_stage():
    from pxr import UsdGeom, UsdLux

    from usdface.usd import stage as st

    s = st.new_stage()
    s.SetStartTimeCode(1)
    s.SetEndTimeCode(10)
    back = _quad(s, "/Face/Back", [(-200, -200, -50), (200, -200, -50), (200, 200, -50), (-200, 200, -50)])
    back.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set([(0.05, 0.05, 0.05)])
    m = _quad(s, "/Face/Card", [(-20, -20, 0), (20, -20, 0), (20, 20, 0), (-20, 20, 0)])
    pts = m.GetPointsAttr()
    base = np.array(pts.Get(), float)
    pts.Set([tuple(p) for p in base], 1)
    pts.Set([tuple(p) for p in base * [1.0, 2.0, 1.0]], 10)  # taller at frame 10
    x = UsdGeom.Xformable(m).AddTranslateOp()
    x.Set((-60.0, 0.0, 0.0), 1)
    x.Set((60.0, 0.0, 0.0), 10)  # moves right
    light = UsdLux.DistantLight.Define(s, "/Face/Sun")
    light.CreateIntensityAttr(2.0)
    light.CreateNormalizeAttr(True)
    cam = UsdGeom.Camera.Define(s, "/Face/Camera")
    UsdGeom.Xformable(cam).AddTranslateOp().Set((0.0, 0.0, 500.0))
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    return s


def test_time_codes_move_points_and_xforms():
    from usdface.render import adapter

    s = _animated_stage()
    frames = {}
    for t in (1, 10):
        img, build, _ = adapter.render_stage(s, t, resolution=RES, spp=8)
        frames[t] = img
    lit1 = frames[1].mean(axis=2) > 0.2
    lit10 = frames[10].mean(axis=2) > 0.2
    cols = np.arange(RES[0])
    # centre of the lit card: left half at frame 1, right half at frame 10 (Mitsuba images: x to the right)
    c1 = (lit1.sum(axis=0) * cols).sum() / lit1.sum()
    c10 = (lit10.sum(axis=0) * cols).sum() / lit10.sum()
    assert c1 < RES[0] / 2 - 8 and c10 > RES[0] / 2 + 8
    assert lit10.any(axis=1).sum() > 1.6 * lit1.any(axis=1).sum()  # twice as tall


def test_one_reader_across_frames_caches_only_what_cannot_change(tmp_path):
    """A reader shared by the frames of a render keeps a static mesh's triangulation (its transform is still
    applied per frame) and the texture bitmaps, never a mesh with time samples, and reads a texture file again
    once it has changed."""
    from usdface.render import adapter

    s = _animated_stage()
    reader = adapter.MeshReader(0)
    card, back = s.GetPrimAtPath("/Face/Card"), s.GetPrimAtPath("/Face/Back")
    (c1,), (c10,) = reader.read(card, 1), reader.read(card, 10)
    (b1,), (b10,) = reader.read(back, 1), reader.read(back, 10)
    assert [k[1] for k in reader._static] == ["/Face/Back"]
    assert np.ptp(c10.points[:, 1]) == pytest.approx(2 * np.ptp(c1.points[:, 1]))  # taller at frame 10
    assert np.allclose(c10.points.mean(axis=0) - c1.points.mean(axis=0), [120.0, 0.0, 0.0])
    np.testing.assert_array_equal(b1.points, b10.points)
    # the texture: read once for two frames, again when the file changes
    tex = tmp_path / "checker.png"
    _checker_png(tex)
    st = _textured_stage(tex)
    reader = adapter.MeshReader(0)
    for _ in range(2):
        adapter.build_scene(st, resolution=(16, 16), spp=1, reader=reader)
    assert len(reader.bitmaps) == 1
    _checker_png(tex, n=8, size=32)
    b = adapter.build_scene(st, resolution=(16, 16), spp=1, reader=reader)
    assert len(reader.bitmaps) == 2
    assert np.asarray(list(reader.bitmaps.values())[-1]).shape[:2] == (32, 32) and b.resolution == (16, 16)


def test_time_outside_samples_is_clamped_with_warning():
    from usdface.render import adapter

    s = _animated_stage()
    with pytest.warns(UserWarning, match="outside the time samples 1..10; USD holds the last sample"):
        img_out, _, _ = adapter.render_stage(s, 50, resolution=(32, 32), spp=4, seed=3)
    img_last, _, _ = adapter.render_stage(s, 10, resolution=(32, 32), spp=4, seed=3)
    np.testing.assert_allclose(img_out, img_last, atol=1e-6)


def _checker_png(path, n=4, size=64):
    import OpenImageIO as oiio

    y, x = np.mgrid[0:size, 0:size]
    c = (((x * n) // size + (y * n) // size) % 2).astype(np.uint8) * 255
    img = np.stack([c, np.zeros_like(c), 255 - c], axis=2)
    img[: size // n, : size // n] = (0, 255, 0)  # top-left square of the image (st near (0, 1)) is green
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(size, size, 3, oiio.UINT8))
    out.write_image(np.ascontiguousarray(img))
    out.close()


def _textured_stage(tex_file):
    from pxr import Sdf, UsdGeom, UsdLux, UsdShade

    from usdface.usd import stage as st

    s = st.new_stage()
    m = _quad(s, "/Face/Card", [(-50, -50, 0), (50, -50, 0), (50, 50, 0), (-50, 50, 0)])
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    pv.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    mat, sh = _diffuse_material(s, "/Face/Looks/Checker", (0.5, 0.5, 0.5), [m])
    reader = UsdShade.Shader.Define(s, "/Face/Looks/Checker/st")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    tex = UsdShade.Shader.Define(s, "/Face/Looks/Checker/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(tex_file)))
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    sh.GetInput("diffuseColor").ConnectToSource(tex.ConnectableAPI(), "rgb")
    dome = UsdLux.DomeLight.Define(s, "/Face/Dome")
    dome.CreateIntensityAttr(1.0)
    cam = UsdGeom.Camera.Define(s, "/Face/Camera")
    UsdGeom.Xformable(cam).AddTranslateOp().Set((0.0, 0.0, 50.0))
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(100.0)
    cam.CreateVerticalApertureAttr(100.0)
    return s


def test_preview_surface_texture_at_the_right_uvs(tmp_path):
    from usdface.render import adapter

    _checker_png(tmp_path / "checker.png")
    img, build, _ = adapter.render_stage(_textured_stage(tmp_path / "checker.png"), resolution=(64, 64), spp=16)
    # The card fills the image: image pixel (row, col) = st (col/64, 1 - row/64); white dome, albedo = texture.
    # Constant dome radiance 1 on a Lambertian card: outgoing radiance = albedo.
    tl = img[2:14, 2:14].mean(axis=(0, 1))  # st ~ (0.1, 0.9): the green square
    assert tl[1] > 0.8 and tl[0] < 0.1 and tl[2] < 0.1
    a = img[20:28, 2:14].mean(axis=(0, 1))  # second row of squares, first column: checker value 1 (red)
    b = img[20:28, 20:28].mean(axis=(0, 1))  # second row, second column: 0 (blue)
    assert a[0] > 0.8 and a[2] < 0.1
    assert b[2] > 0.8 and b[0] < 0.1


def test_missing_texture_names_the_file(tmp_path):
    from usdface.render import adapter

    with pytest.raises(UsdFaceError, match="nothere.png"):
        adapter.build_scene(_textured_stage(tmp_path / "nothere.png"), resolution=(16, 16), spp=1)


def test_unknown_shader_is_grey_diffuse_with_warning():
    from pxr import UsdShade

    from usdface.render import adapter

    s = lambert_stage()
    mat = UsdShade.Material.Define(s, "/Face/Looks/Weird")
    sh = UsdShade.Shader.Define(s, "/Face/Looks/Weird/Surface")
    sh.CreateIdAttr("ND_standard_surface_surfaceshader")
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI(s.GetPrimAtPath("/Face/Box")).Bind(mat)
    with pytest.warns(UserWarning, match="unknown shader ND_standard_surface_surfaceshader.*grey diffuse"):
        build = adapter.build_scene(s, resolution=(16, 16), spp=1)
    assert build.materials["/Face/Looks/Weird"] == "fallback"


def test_no_camera_uses_default_framing_with_warning():
    from usdface.render import adapter

    s = lambert_stage()
    s.RemovePrim("/Face/Camera")
    with pytest.warns(UserWarning, match="no camera in .*: using a default framing camera"):
        img, build, _ = adapter.render_stage(s, resolution=(32, 32), spp=4, source="test.usda")
    assert build.camera.path is None
    assert img.mean() > 0


def test_unknown_camera_path_is_a_user_error():
    from usdface.render import adapter

    with pytest.raises(UsdFaceError, match="no camera at /Nope.*cameras in the stage: /Face/Camera"):
        adapter.build_scene(lambert_stage(), camera="/Nope", resolution=(16, 16), spp=1)


def test_loop_mesh_is_refined_and_guides_skipped():
    from pxr import UsdGeom

    from tests.conftest import octahedron
    from usdface.render import adapter
    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as st

    p, f = octahedron()
    s = st.new_stage()
    usdmesh.write_loop_mesh(s, "/Face/Ball", p * 40, f)
    g = usdmesh.write_loop_mesh(s, "/Face/Cage", p * 40, f)
    UsdGeom.Imageable(g).CreatePurposeAttr(UsdGeom.Tokens.guide)
    with pytest.warns(UserWarning, match="no camera"):
        build = adapter.build_scene(s, resolution=(16, 16), spp=1, loop_level=2)
    assert [m[0] for m in build.meshes] == ["/Face/Ball"]
    assert build.meshes[0][2] == len(f) * 16  # two Loop levels
    assert any("no lights" in w for w in build.warnings)


def test_loop_mesh_uvs_and_displacement():
    from pxr import Sdf, Usd, UsdGeom

    from tests.conftest import octahedron
    from usdface.geometry import loop
    from usdface.render import adapter
    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as st

    p, f = octahedron()
    uv = (p[:, :2] + 1) / 2
    s = st.new_stage()
    m = usdmesh.write_loop_mesh(s, "/Face/Ball", p * 40, f, uv=uv)
    reader = adapter.MeshReader(loop_level=2)
    plain = reader.read(m.GetPrim(), Usd.TimeCode.Default())[0]
    n_fine = loop.subdivision_levels(f, len(p), np.zeros((0, 2), int), 2)[-1].n_vertices
    assert plain.uv is not None and len(plain.uv) >= n_fine
    UsdGeom.PrimvarsAPI(m).CreatePrimvar("displacement", Sdf.ValueTypeNames.FloatArray,
                                         UsdGeom.Tokens.vertex).Set([5.0] * n_fine)
    moved = reader.read(m.GetPrim(), Usd.TimeCode.Default())[0]
    r0 = np.linalg.norm(plain.points, axis=1)
    r1 = np.linalg.norm(moved.points, axis=1)
    np.testing.assert_allclose(r1 - r0, 5.0, atol=0.2)  # pushed out along the (radial-ish) limit normals


def test_catmull_clark_is_triangulated_with_warning():
    from pxr import UsdGeom

    from usdface.render import adapter

    s = lambert_stage()
    UsdGeom.Mesh(s.GetPrimAtPath("/Face/Box")).GetSubdivisionSchemeAttr().Set("catmullClark")
    with pytest.warns(UserWarning, match="catmullClark is not refined"):
        build = adapter.build_scene(s, resolution=(16, 16), spp=1)
    assert ("/Face/Box", 24, 12, "diffuse") in build.meshes  # 6 quads -> 12 triangles, 4 corners each


def test_cornea_reflects_and_lets_light_and_shadow_rays_through():
    """A cornea (thindielectric) between a card, the camera and the light: the card is lit and seen through it."""
    from pxr import UsdGeom, UsdLux, UsdShade

    from usdface.render import adapter
    from usdface.usd import stage as st

    def stage(with_cornea):
        s = st.new_stage()
        _quad(s, "/Face/Card", [(-60, -60, 0), (60, -60, 0), (60, 60, 0), (-60, 60, 0)])
        light = UsdLux.RectLight.Define(s, "/Face/Light")
        light.CreateWidthAttr(20.0)
        light.CreateHeightAttr(20.0)
        light.CreateIntensityAttr(10.0)
        x = UsdGeom.Xformable(light)
        x.AddTranslateOp().Set((40.0, 0.0, 60.0))
        x.AddRotateYOp().Set(30.0)  # -Z towards the card centre
        cam = UsdGeom.Camera.Define(s, "/Face/Camera")
        UsdGeom.Xformable(cam).AddTranslateOp().Set((0.0, 0.0, 100.0))
        cam.CreateFocalLengthAttr(50.0)
        cam.CreateHorizontalApertureAttr(80.0)
        cam.CreateVerticalApertureAttr(80.0)
        if with_cornea:  # a large plane in front of the card, covering the camera's and the light's view of it
            cornea = _quad(s, "/Face/Eye/Cornea", [(-200, -200, 10), (200, -200, 10), (200, 200, 10), (-200, 200, 10)])
            mat = UsdShade.Material.Define(s, "/Face/Looks/Cornea")
            UsdShade.MaterialBindingAPI.Apply(cornea.GetPrim()).Bind(mat)
        return s

    open_img, _, _ = adapter.render_stage(stage(False), resolution=(32, 32), spp=256, seed=1)
    img, build, _ = adapter.render_stage(stage(True), resolution=(32, 32), spp=256, seed=1)
    assert build.materials["/Face/Looks/Cornea"] == "cornea"
    assert build.scene["integrator"] == {"type": "volpath", "max_depth": 2}
    c = (slice(12, 20), slice(12, 20))
    ratio = img[c].mean() / open_img[c].mean()
    # two passes (light -> card, card -> camera) through a thin dielectric slab of n = 1.376, each transmitting
    # 1 - 2R/(1+R) with R = ((n-1)/(n+1))^2 = 0.025 at normal incidence: about 0.95 each, 0.905 for both
    assert 0.85 < ratio < 0.95
    # the cornea mirrors the light: a highlight where the camera sees the light's reflection
    assert img.max() > 3 * open_img.max()  # radiance 10 x slab reflectance ~0.05: ~0.5, the lit card 0.15


def test_emissive_opacity_and_subsets():
    """emissiveColor makes an area emitter; opacity masks; GeomSubset bindings split a mesh."""
    from pxr import Sdf, UsdGeom, UsdShade

    from usdface.render import adapter
    from usdface.usd import stage as st

    s = st.new_stage()
    m = UsdGeom.Mesh.Define(s, "/Face/Cards")
    m.CreatePointsAttr([(-50, -50, 0), (0, -50, 0), (0, 50, 0), (-50, 50, 0), (50, -50, 0), (50, 50, 0)])
    m.CreateFaceVertexCountsAttr([4, 4])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 1, 4, 5, 2])
    m.CreateSubdivisionSchemeAttr("none")
    _, glow = _diffuse_material(s, "/Face/Looks/Glow", (0.0, 0.0, 0.0))
    glow.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set((2.0, 1.0, 0.5))
    _, ghost = _diffuse_material(s, "/Face/Looks/Ghost", (0.5, 0.5, 0.5))
    ghost.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(0.0)
    api = UsdShade.MaterialBindingAPI.Apply(m.GetPrim())
    left = api.CreateMaterialBindSubset("left", [0])
    right = api.CreateMaterialBindSubset("right", [1])
    UsdShade.MaterialBindingAPI.Apply(left.GetPrim()).Bind(UsdShade.Material(s.GetPrimAtPath("/Face/Looks/Glow")))
    UsdShade.MaterialBindingAPI.Apply(right.GetPrim()).Bind(UsdShade.Material(s.GetPrimAtPath("/Face/Looks/Ghost")))
    cam = UsdGeom.Camera.Define(s, "/Face/Camera")
    UsdGeom.Xformable(cam).AddTranslateOp().Set((0.0, 0.0, 50.0))
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(100.0)
    cam.CreateVerticalApertureAttr(100.0)
    img, build, _ = adapter.render_stage(s, resolution=(32, 32), spp=4)
    assert sorted(m[0] for m in build.meshes) == ["/Face/Cards/left", "/Face/Cards/right"]
    np.testing.assert_allclose(img[8:24, 4:12].mean(axis=(0, 1)), [2.0, 1.0, 0.5], rtol=1e-3)  # left: glows
    assert img[8:24, 20:28].max() < 1e-3  # right: fully transparent, nothing behind it, no lights


def test_skin_material_with_albedo_texture(tmp_path):
    """The lafortune plugin takes the same UsdUVTexture as the preview surface."""
    from usdface.render import adapter
    from usdface.usd import material

    _checker_png(tmp_path / "albedo.png")
    s = _textured_stage(tmp_path / "unused.png")
    s.RemovePrim("/Face/Looks/Checker")
    mat = material.write_skin_material(s, albedo_texture=str(tmp_path / "albedo.png"), albedo_color_space="raw")
    material.bind_material(s.GetPrimAtPath("/Face/Card"), mat)
    img, build, _ = adapter.render_stage(s, resolution=(64, 64), spp=16)
    assert build.materials == {"/Face/Looks/Skin": "lafortune"}
    green, red = img[2:14, 2:14].mean(axis=(0, 1)), img[20:28, 2:14].mean(axis=(0, 1))
    assert green[1] > 3 * max(green[0], green[2]) and red[0] > 3 * max(red[1], red[2])
