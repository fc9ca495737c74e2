"""The albedo layer (usd/albedo.py) over the material stage's layer: validation, where the adapter puts the
texels (against geometry.texels and USD's own camera maths), both shaders fed, Blender's import, .tx files."""

from __future__ import annotations


import numpy as np
import pytest

import usdface  # noqa: F401
from tests.conftest import bpy_skip_reason, run_bpy, run_stage

pytest.importorskip("mitsuba")

RES = 192
N_TEX = 4          # texels per side: about 40 pixels each on screen
SPP = 16


def _plane():
    """A 100 mm square in z = 0 facing +Z (two triangles per cell of a 4 x 4 grid), UVs u = (x+50)/100,
    v = (y+50)/100 per vertex. Returns points (V, 3), faces (F, 3), uv (V, 2)."""
    n = 4
    x, y = np.meshgrid(np.linspace(-50, 50, n + 1), np.linspace(-50, 50, n + 1), indexing="xy")
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    uv = (pts[:, :2] + 50.0) / 100.0
    return pts, faces, uv


def _geometry_layer(path):
    from pxr import Sdf, UsdGeom, Vt

    from usdface.usd import stage as usdstage

    pts, faces, uv = _plane()
    s = usdstage.new_stage()
    UsdGeom.Xform.Define(s, "/Face")
    UsdGeom.Xform.Define(s, "/Face/Skin")
    m = UsdGeom.Mesh.Define(s, "/Face/Skin/Mesh")
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    m.CreateFaceVertexCountsAttr([3] * len(faces))
    m.CreateFaceVertexIndicesAttr(faces.ravel().tolist())
    m.CreateSubdivisionSchemeAttr("none")
    m.CreateNormalsAttr([(0.0, 0.0, 1.0)] * len(pts))
    m.SetNormalsInterpolation("vertex")
    m.CreateExtentAttr([tuple(pts.min(0)), tuple(pts.max(0))])
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    pv.Set(Vt.Vec2fArray.FromNumpy(uv.astype(np.float32)))
    usdstage.save_atomic(s, path)


def _shot_layer(path):
    from pxr import UsdGeom, UsdLux

    from usdface.usd import stage as usdstage

    s = usdstage.new_stage()
    UsdGeom.Xform.Define(s, "/Shot")
    cam = UsdGeom.Camera.Define(s, "/Shot/Camera")
    UsdGeom.Xformable(cam).AddTranslateOp().Set((0.0, 0.0, 300.0))
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(20.0)   # 2 atan(10/50): 120 mm across at 300 mm
    cam.CreateVerticalApertureAttr(20.0)
    cam.CreateClippingRangeAttr((1.0, 10000.0))
    light = UsdLux.SphereLight.Define(s, "/Shot/Key")
    light.CreateRadiusAttr(15.0)
    light.CreateIntensityAttr(40.0)
    light.CreateNormalizeAttr(False)
    UsdGeom.Xformable(light).AddTranslateOp().Set((20.0, 30.0, 320.0))
    usdstage.save_atomic(s, path)


def _textures(folder, albedo, specular, tag):
    """Write the albedo (S, S, 3) and specular (S, S) maps as EXR, .tx and PNG into ``folder``; returns
    the layer's ``textures`` dict (relative paths)."""
    from usdface.io import image

    d = folder / "textures"
    d.mkdir(exist_ok=True)
    image.write_exr(albedo, d / f"albedo_{tag}.exr", timestamp=False)
    image.write_exr(specular[..., None], d / f"specular_{tag}.exr", timestamp=False)
    image.write_png(albedo, d / f"albedo_{tag}.png")
    image.write_png(np.round(np.clip(specular, 0, 1) * 255).astype(np.uint8), d / f"specular_{tag}.png")
    image.write_exr(np.ones_like(specular)[..., None], d / f"confidence_{tag}.exr", timestamp=False)
    image.make_tx(d / f"albedo_{tag}.exr", d / f"albedo_{tag}.tx")
    image.make_tx(d / f"specular_{tag}.exr", d / f"specular_{tag}.tx")
    return {k: f"./textures/{k.split('_')[0]}_{tag}.{k.split('_')[1]}" for k in
            ("albedo_exr", "albedo_tx", "albedo_png", "specular_exr", "specular_tx", "specular_png", "confidence_exr")}


def _albedo_layer(folder, albedo, specular, tag):
    from usdface.usd import albedo as usdalbedo
    from usdface.usd import stage as usdstage

    s = usdstage.new_stage()
    roles = usdalbedo.write_albedo_layer(s, _textures(folder, albedo, specular, tag))
    usdstage.save_atomic(s, folder / f"albedo_{tag}.usda")
    return folder / f"albedo_{tag}.usda", roles


def _root(folder, name, layers):
    from usdface.usd import stage as usdstage

    return usdstage.compose_root(folder / name, [folder / n for n in layers])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("albedo_layer")
    # This folder is its own workspace (a .usdface/ in a folder above, e.g. /tmp's, would share its lock).
    (folder / ".usdface").mkdir()
    (folder / ".usdface" / "lock").touch()
    run_stage("material", {}, folder / "material.usda")
    _geometry_layer(folder / "geometry.usda")
    _shot_layer(folder / "shot.usda")
    rng = np.random.default_rng(np.random.SeedSequence(12))
    colours = rng.uniform(0.1, 0.9, (N_TEX, N_TEX, 3)).astype(np.float32)
    checker = ((np.add.outer(np.arange(N_TEX), np.arange(N_TEX)) % 2) == 0).astype(np.float32)
    ones, zeros = np.ones((N_TEX, N_TEX, 3), np.float32), np.zeros((N_TEX, N_TEX), np.float32)
    maps = {"colour": (colours, zeros), "white": (ones, zeros), "gloss": (ones * 0.5, checker),
            "matte": (ones * 0.5, zeros), "full": (ones * 0.5, zeros + 1.0)}
    roots = {}
    for tag, (a, sp) in maps.items():
        _albedo_layer(folder, a, sp, tag)
        roots[tag] = _root(folder, f"face_{tag}.usda", ["shot.usda", f"albedo_{tag}.usda", "material.usda",
                                                        "geometry.usda"])
    return {"folder": folder, "roots": roots, "colours": colours, "checker": checker}


def _open(path, preview=False, variant=None):
    """The composed stage; ``preview``: the usdface render context disconnected in the session layer (so the
    adapter renders the UsdPreviewSurface); ``variant``: the textureFormat selection."""
    from pxr import Usd, UsdShade

    st = Usd.Stage.Open(str(path))
    with Usd.EditContext(st, st.GetSessionLayer()):
        mat = UsdShade.Material(st.GetPrimAtPath("/Face/Looks/Skin"))
        if preview:
            mat.GetSurfaceOutput("usdface").GetAttr().SetConnections([])
        if variant:
            mat.GetPrim().GetVariantSets().GetVariantSet("textureFormat").SetVariantSelection(variant)
    return st


def _render(stage):
    from usdface.render.adapter import render_stage

    img, build, _ = render_stage(stage, camera="/Shot/Camera", resolution=(RES, RES), spp=SPP, integrator="direct")
    return img.astype(np.float64), build


def _texel_pixels(stage):
    """(S, S, 2) pixel (x, y) of each texel centre: geometry.texels.texel_positions on the mesh's chart
    (row 0 = v = 1), projected through USD's own camera frustum (Gf)."""
    from pxr import Gf, Usd, UsdGeom

    from usdface.geometry.texels import texel_positions

    pts, faces, uv = _plane()
    tm = texel_positions(uv, None, pts, faces, N_TEX)
    assert tm.mask.all()
    fr = UsdGeom.Camera(stage.GetPrimAtPath("/Shot/Camera")).GetCamera(Usd.TimeCode.Default()).frustum
    m = fr.ComputeViewMatrix() * fr.ComputeProjectionMatrix()
    ndc = np.array([list(m.Transform(Gf.Vec3d(*map(float, p)))) for p in tm.positions.reshape(-1, 3)])
    px = np.stack([(ndc[:, 0] + 1) / 2 * RES, (1 - ndc[:, 1]) / 2 * RES], 1)
    return px.reshape(N_TEX, N_TEX, 2)


def _at(img, px):
    """img's pixels whose centres are nearest the points px (..., 2) (x, y): (..., 3)."""
    ix = np.clip(np.round(px - 0.5).astype(int), 0, RES - 1)
    return img[ix[..., 1], ix[..., 0]]


def test_layer_validates_over_the_material_layer(scene):
    from pxr import Usd, UsdShade

    from usdface.usd import validate

    root = _root(scene["folder"], "face_check.usda", ["albedo_colour.usda", "material.usda", "geometry.usda"])
    st = Usd.Stage.Open(str(root))
    errors = [p for p in validate.usd_validation(st) if p.severity == validate.ERROR]
    assert not errors, "\n".join(map(str, errors))
    # The albedo layer alone (overs, texture nodes under an over) validates too.
    alone = Usd.Stage.Open(str(scene["folder"] / "albedo_colour.usda"))
    assert not [p for p in validate.usd_validation(alone) if p.severity == validate.ERROR]
    mat = UsdShade.Material(st.GetPrimAtPath("/Face/Looks/Skin"))
    src = lambda shader, name: UsdShade.Shader(st.GetPrimAtPath(f"/Face/Looks/Skin/{shader}")).GetInput(  # noqa: E731
        name).GetConnectedSource()
    assert src("Lafortune", "albedo")[0].GetPath().name == "AlbedoTexture" and src("Lafortune", "albedo")[1] == "rgb"
    assert src("Lafortune", "specular")[0].GetPath().name == "SpecularTexture" and src("Lafortune", "specular")[1] == "r"
    assert src("Preview", "diffuseColor")[0].GetPath().name == "PreviewAlbedoTexture"
    # The preview's F0 is the material layer's ior 1.4 (metallic workflow): no specularColor connection,
    # which Blender would read as a Specular Tint over it (usdface.usd.albedo's docstring).
    assert not UsdShade.Shader(st.GetPrimAtPath("/Face/Looks/Skin/Preview")).GetInput("specularColor")
    tex = lambda name, inp: UsdShade.Shader(st.GetPrimAtPath(f"/Face/Looks/Skin/{name}")).GetInput(inp).Get()  # noqa: E731
    assert tex("AlbedoTexture", "sourceColorSpace") == "raw" and tex("SpecularTexture", "sourceColorSpace") == "raw"
    assert tex("PreviewAlbedoTexture", "sourceColorSpace") == "sRGB"
    assert tex("PreviewSpecularTexture", "sourceColorSpace") == "raw"
    assert tex("PreviewSpecularTexture", "scale")[0] == pytest.approx(0.028, rel=0.01)  # F0 of n = 1.4: 0.0278
    # The material layer's own opinions stay (it owns the network); the albedo layer wins where both speak.
    assert tex("Preview", "roughness") == pytest.approx(0.45)
    assert tex("AlbedoTexture", "file").resolvedPath.endswith("albedo_colour.exr")
    vs = mat.GetPrim().GetVariantSets().GetVariantSet("textureFormat")
    assert vs.GetVariantNames() == ["exr", "tx"] and vs.GetVariantSelection() == "exr"
    vs.SetVariantSelection("tx")
    assert tex("AlbedoTexture", "file").resolvedPath.endswith("albedo_colour.tx")
    assert tex("SpecularTexture", "file").resolvedPath.endswith("specular_colour.tx")
    assert mat.GetPrim().GetAttribute("usdface:albedo:confidence").Get().resolvedPath.endswith("confidence_colour.exr")


def test_missing_texture_key_is_a_one_line_error():
    from usdface.errors import UsdFaceError
    from usdface.usd import albedo as usdalbedo
    from usdface.usd import stage as usdstage

    with pytest.raises(UsdFaceError) as err:
        usdalbedo.write_albedo_layer(usdstage.new_stage(), {"albedo_exr": "./a.exr", "albedo_png": "./a.png"})
    assert "missing specular_exr, specular_png" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("preview", [False, True], ids=["lafortune", "preview"])
def test_renders_put_each_texel_where_texel_positions_says(scene, preview):
    """Rendered over a white-albedo render (the light cancels), each texel centre's pixel shows that texel's
    colour; a v flip (row 0 = v = 0) or a transposed map would not."""
    colour, white = _open(scene["roots"]["colour"], preview), _open(scene["roots"]["white"], preview)
    if preview:  # the preview's specular lobe (ior 1.4) adds light independent of the albedo: turn it off
        from pxr import Usd, UsdShade

        for st in (colour, white):
            with Usd.EditContext(st, st.GetSessionLayer()):
                UsdShade.Shader(st.GetPrimAtPath("/Face/Looks/Skin/Preview")).GetInput("ior").Set(1.0)
    img_c, build = _render(colour)
    img_w, _ = _render(white)
    assert set(build.materials.values()) == {"diffuse" if preview else "lafortune"}  # preview: ior 1 (above)
    px = _texel_pixels(colour)
    ratio = _at(img_c, px) / np.maximum(_at(img_w, px), 1e-9)
    truth = scene["colours"]
    if preview:  # the PNG's 8-bit sRGB codes, decoded
        from usdface.io.image import read_image

        truth = read_image(scene["folder"] / "textures" / "albedo_colour.png", "sRGB")
    err = np.abs(ratio - truth).max()
    # Bilinear texture filtering at a pixel centre up to half a pixel (1/80 texel) from the texel's centre.
    assert err < 0.015
    assert np.abs(ratio - truth[::-1]).max() > 0.2 and np.abs(ratio - truth.transpose(1, 0, 2)).max() > 0.2


def test_the_tx_variant_renders_the_same(scene):
    exr, _ = _render(_open(scene["roots"]["colour"]))
    tx, _ = _render(_open(scene["roots"]["colour"], variant="tx"))
    px = _texel_pixels(_open(scene["roots"]["colour"]))
    assert np.abs(_at(tx, px) / _at(exr, px) - 1).max() < 0.01


def test_the_specular_map_scales_the_specular_lobes_only(scene, preview=False):
    """A checkerboard specular map (1 on even texels, 0 on odd): over the same albedo with specular 0
    everywhere, even texels gain the lobes' light and odd ones gain nothing. The skin shader only: the
    preview's F0 is a constant (usdface.usd.albedo's docstring)."""
    gloss, _ = _render(_open(scene["roots"]["gloss"], preview))
    matte, _ = _render(_open(scene["roots"]["matte"], preview))
    full, _ = _render(_open(scene["roots"]["full"], preview))
    px = _texel_pixels(_open(scene["roots"]["gloss"]))
    g, m, f = (_at(im, px).mean(-1) for im in (gloss, matte, full))
    on, off = scene["checker"] > 0, scene["checker"] == 0
    # Measured: the lobes add 11-14 % (Lafortune) on; off is render noise (16 spp).
    assert np.all(g[on] > m[on] * 1.08)
    assert np.abs(g[off] / m[off] - 1).max() < 0.025
    # Where the map is 1, the lobes are the shader's own (a map of ones everywhere gives the same light).
    assert np.abs(g[on] / f[on] - 1).max() < 0.025


def test_preview_keeps_the_material_layers_f0(scene):
    """Over the albedo layer the preview is still the metallic workflow with ior 1.4 (F0 0.028): the adapter
    renders it as ``principled`` with a specular lobe, brighter than the same surface without one."""
    from pxr import Usd, UsdShade

    st = _open(scene["roots"]["full"], preview=True)
    sh = UsdShade.Shader(st.GetPrimAtPath("/Face/Looks/Skin/Preview"))
    assert sh.GetInput("useSpecularWorkflow").Get() == 0 and sh.GetInput("ior").Get() == pytest.approx(1.4)
    lit, build = _render(st)
    assert build.materials["/Face/Looks/Skin"] == "preview"
    with Usd.EditContext(st, st.GetSessionLayer()):
        sh.GetInput("ior").Set(1.0)   # no specular lobe: the adapter's diffuse
    matte, _ = _render(st)
    px = _texel_pixels(st)
    t, m = (_at(im, px).mean(-1) for im in (lit, matte))
    assert (t - m).max() > 0.02 * m.max()


def test_blender_imports_the_png_on_the_base_colour(scene):
    reason = bpy_skip_reason()
    if reason:
        pytest.skip(reason)
    script = r"""
import json, sys, bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.usd_import(filepath=sys.argv[-1])
out = {}
for mat in bpy.data.materials:
    if not mat.use_nodes:
        continue
    for node in mat.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED":
            links = node.inputs["Base Color"].links
            src = links[0].from_node if links else None
            out[mat.name] = {"type": src.type if src else None,
                             "image": src.image.filepath if src is not None and src.type == "TEX_IMAGE" else None,
                             "colorspace": src.image.colorspace_settings.name if src is not None
                             and src.type == "TEX_IMAGE" else None}
print("RESULT " + json.dumps(out))
"""
    mats = run_bpy(script, scene["roots"]["colour"])
    skin = mats.get("Skin")
    assert skin is not None, mats
    assert skin["type"] == "TEX_IMAGE" and skin["image"].endswith("albedo_colour.png"), skin
    assert skin["colorspace"] == "sRGB", skin


def test_make_tx_is_tiled_and_mip_mapped_and_exposure_time_round_trips(tmp_path, monkeypatch):
    from usdface.io import image

    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    rng = np.random.default_rng(3)
    src = rng.uniform(0, 1, (100, 60, 3)).astype(np.float32)
    image.write_exr(src, tmp_path / "a.exr", timestamp=False)
    image.make_tx(tmp_path / "a.exr", tmp_path / "a.tx")
    levels = image.texture_levels(tmp_path / "a.tx")
    assert [lv[:2] for lv in levels] == [(60, 100), (30, 50), (15, 25), (7, 12), (3, 6), (1, 3), (1, 1)]
    assert all(lv[2] == 64 and lv[3] == 64 for lv in levels)
    assert np.array_equal(image.read_image(tmp_path / "a.tx", "raw"), src)   # level 0 is the image, float
    first = (tmp_path / "a.tx").read_bytes()
    import time

    time.sleep(1.05)  # OpenImageIO stamps the writing time to the second: a later second must not show
    image.make_tx(tmp_path / "a.exr", tmp_path / "a.tx")
    assert (tmp_path / "a.tx").read_bytes() == first   # reproducible bytes (the time stamps are fixed)
    assert b"1970:01:01 00:00:00" in first
    photo = rng.integers(0, 256, (40, 50, 3)).astype(np.uint8)
    for t in (1 / 4000, 1 / 60, 0.25, 2.0, 30.0):
        image.write_jpeg(photo, tmp_path / "p.jpg", 92, exif={"ExposureTime": t, "FNumber": 8.0})
        assert image.exposure_time(tmp_path / "p.jpg") == pytest.approx(t, rel=1e-4)
    back = image.read_photo_rgb(tmp_path / "p.jpg")
    assert back.shape == photo.shape and back.dtype == np.uint8
    image.write_jpeg(photo, tmp_path / "q.jpg")
    assert image.exposure_time(tmp_path / "q.jpg") is None
