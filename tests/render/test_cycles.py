"""The adapter against an independent renderer: Blender's Cycles, importing the same USD stage through ``bpy``.

The stage (``tests/render/test_adapter.py::lambert_stage``): a diffuse floor and
box (``UsdPreviewSurface`` with ``ior = 1``: no specular lobe; face-varying flat
normals authored, because Blender smooths an un-normalled polygonal mesh and
Mitsuba does not), one ``RectLight`` and a camera, in millimetres.

Blender runs in a subprocess (bpy is heavy and global): factory-empty scene,
``wm.usd_import``, Cycles on the CPU, direct lighting only (``max_bounces = 0``,
the adapter's default ``direct`` integrator), no denoising, no adaptive
sampling, view transform ``Standard``, exposure 0, 32-bit linear EXR.

Light units, as Blender 5.0's importer does them (``io/usd/intern/usd_reader_light.cc``):
an area light's power is ``P = pi * intensity`` watts, and ``normalize = false``
sets the light's *unnormalized* flag, for which Cycles emits radiance ``P / pi``:
exactly UsdLux's radiance ``intensity * 2^exposure * color``. So no rescaling
is needed for unnormalized lights (measured: means agree to 0.02 %).
With ``normalize = true`` Cycles divides by the light's area in Blender's
units, i.e. metres after the importer's ``metersPerUnit`` scale, where UsdLux
divides by the area in scene units: a millimetre stage's normalized light is
``(1 / metersPerUnit)^2 = 10^6`` times brighter in Cycles. The second test
measures that factor and compares after dividing it out.

The portrait shot (``usdface shot``: camera, key/fill/rim ``RectLight``s with
``normalize = 0`` and their radiance as intensity, a constant dome) over an
ellipsoid head wearing the skin's preview material (``write_skin_material``
with its usdface render context removed: the same ``UsdPreviewSurface`` on
both sides, metallic workflow, ``ior`` 1.4, roughness 0.45), one light at a
time (the others deactivated, so that neither renderer sees them). Blender's
scene gets a world before the import (the importer puts the dome light into
``scene.world``; the factory-empty scene has none) whose background is black
unless the dome sets it. Each renderer renders each light with two seeds:
their difference is the noise. Blender runs all eight renders in one process. The area lights are
compared on lit pixels inside the head (one pixel in from its silhouette, where the films' pixel filters
differ), the dome on the whole picture. Measured (64 px, 128 spp): means within 1.2 % per light
(key 1.000, fill 0.998, rim 0.989, dome 1.000), mean relative differences 1.0 %, 1.2 %, 3.5 %, 0.2 %
(noise of the comparison 1.0 %, 1.2 %, 3.7 %, 0.1 %). Mitsuba's ``principled`` (Disney diffuse) was
6 % brighter than Cycles on the key and fill; the adapter's layering (``usdface.render.materials``,
the ``cycleslayer`` plugin of ``usdface.render.layered``) fixed that.

The same on a real usdface face: the coarse subject of test_blender_asset.py fitted at level 2 (its
render mesh displaced, with authored smooth normals, open at the back), its material layer, composed,
under its own portrait shot (80 px, 256 spp, the rim 1024 on both sides). A difference showed there
and not on the ellipsoid, fixed on usdface's side: light from behind the triangle's plane (the rim
light reaches the open mesh from behind: Mitsuba's BSDFs lit points whose shading normal sees it, dots
along the jaw, light in the eyelid creases; Cycles does not). The layer under the lobe is dimmed by the
lobe's albedo at the view direction, as Cycles does (with a constant average, and without the plane
test, the ellipsoid's key and fill were 1.3 % darker). Measured: means within 1.3 % (key 0.998, fill 0.999,
rim 0.987, dome 1.000), mean relative differences 1.1 %, 0.9 %, 3.8 %, 0.2 % (noise 0.7 %, 0.8 %,
2.4 %, 0.1 %). On the demo's face (docs/pictures.py --cycles, 320 px, 256 spp, the rim 1024, eyes
included): 0.9 %, 0.9 %, 2.9 %, 0.1 % (noise 0.6 %, 0.7 %, 2.0 %, 0.1 %).
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import usdface  # noqa: F401
from conftest import bpy_skip_reason
from usdface.render.blender import cycles_render

pytest.importorskip("mitsuba")

RES = 64
SPP = 1024

BLENDER_SCRIPT = textwrap.dedent("""
    import sys, bpy
    usd, out, spp, w, h = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=usd)
    sc = bpy.context.scene
    for o in bpy.data.objects:
        if o.type == 'CAMERA':
            sc.camera = o
        if o.type == 'LIGHT':
            print("LIGHT", o.data.type, o.data.energy, o.data.normalize)
    seed = 3
""") + cycles_render()


@pytest.fixture(scope="module")
def blender():
    reason = bpy_skip_reason()
    if reason:
        pytest.skip(reason)

    def render(usd_path, out_path):
        script = out_path.parent / "cycles_render.py"
        script.write_text(BLENDER_SCRIPT)
        proc = subprocess.run([sys.executable, str(script), str(usd_path), str(out_path), str(SPP), str(RES), str(RES)],
                              capture_output=True, text=True, timeout=240, cwd=str(out_path.parent))
        assert proc.returncode == 0 and out_path.exists(), proc.stdout[-2000:] + proc.stderr[-2000:]
        import OpenImageIO as oiio

        img = np.asarray(oiio.ImageBuf(str(out_path)).get_pixels(oiio.FLOAT), np.float32)[..., :3]
        light = [l for l in proc.stdout.splitlines() if l.startswith("LIGHT")]
        return img, light

    return render


PORTRAIT_RES = 64
PORTRAIT_SPP = 128
LIGHTS = ("Key", "Fill", "Rim", "Dome")

PORTRAIT_SCRIPT = textwrap.dedent("""
    import json, math, sys, bpy
    jobs, spp, w, h = json.loads(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    report = {}
    for usd, out, seed, spp in jobs:  # a loop over renders
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = bpy.context.scene
        sc.world = bpy.data.worlds.new("World")  # the importer puts the dome light into the scene's world
        for node in sc.world.node_tree.nodes:  # black unless a dome light sets it (a new world is 0.05 grey)
            if node.bl_idname == 'ShaderNodeBackground':
                node.inputs['Strength'].default_value = 0.0
        bpy.ops.wm.usd_import(filepath=usd)
        rep = {"lights": {}, "world": None, "materials": {}}
        for o in bpy.data.objects:
            if o.type == 'CAMERA':
                sc.camera = o
            if o.type == 'LIGHT':
                rep["lights"][o.name] = {"type": o.data.type, "energy": o.data.energy,
                                         "normalize": o.data.normalize, "size": [o.data.size, o.data.size_y]}
        for node in sc.world.node_tree.nodes:
            if node.bl_idname == 'ShaderNodeBackground':
                rep["world"] = {"color": list(node.inputs['Color'].default_value)[:3],
                                "strength": node.inputs['Strength'].default_value}
        for m in bpy.data.materials:
            for node in (m.node_tree.nodes if m.node_tree else []):
                if node.bl_idname == 'ShaderNodeBsdfPrincipled':
                    val = lambda n: (list(node.inputs[n].default_value)[:3]
                                     if hasattr(node.inputs[n].default_value, '__len__')
                                     else node.inputs[n].default_value)
                    rep["materials"][m.name] = {n: val(n) for n in ("Base Color", "Metallic", "Roughness", "IOR",
                                                                    "Specular IOR Level", "Specular Tint", "Coat Weight")}
        report[out] = rep
""") + cycles_render("    ") + textwrap.dedent("""
    print("REPORT " + json.dumps(report))
""")


def ellipsoid_head(path):
    """A polygonal ellipsoid 'head' (semi-axes 90, 120, 100 mm; exact normals, st) with the skin's preview
    material only (its usdface render context removed), saved to ``path``."""
    from pxr import UsdGeom

    from usdface.usd import material, mesh as usdmesh, stage as st

    nu, nv = 48, 24
    T, P = np.meshgrid(np.linspace(0, np.pi, nv + 1), np.linspace(0, 2 * np.pi, nu + 1), indexing="ij")
    d = np.stack([np.sin(T) * np.sin(P), np.cos(T), np.sin(T) * np.cos(P)], -1).reshape(-1, 3)
    axes = np.array([90.0, 120.0, 100.0])
    normals = d / axes
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    idx = np.arange((nv + 1) * (nu + 1)).reshape(nv + 1, nu + 1)
    a, b, c, e = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, e], 1)])
    uv = np.stack([P.ravel() / (2 * np.pi), 1 - T.ravel() / np.pi], 1)
    s = st.new_stage()
    UsdGeom.Scope.Define(s, "/Face/Skin")
    m = usdmesh.write_render_mesh(s, "/Face/Skin/Head", d * axes, faces, uv=uv, normals=normals)
    mat = material.write_skin_material(s)
    mat.GetPrim().RemoveProperty("outputs:usdface:surface")
    material.bind_material(m, mat)
    return st.save_atomic(s, path)


def one_light_roots(shot_path, folder, preview_only=False):
    """``{light: root}``: a root layer per light sublayering the shot, the other lights deactivated; with
    ``preview_only`` the skin material's usdface render context is disconnected (both renderers see its
    ``UsdPreviewSurface``)."""
    from pxr import Sdf, Usd, UsdShade

    roots = {}
    for name in LIGHTS:
        layer = Sdf.Layer.CreateNew(str(folder / f"only_{name}.usda"))
        layer.subLayerPaths = [f"./{shot_path.name}"]
        s = Usd.Stage.Open(layer)
        for other in LIGHTS:
            if other != name:
                s.OverridePrim(f"/Shot/Lights/{other}").SetActive(False)
        if preview_only:
            UsdShade.Material(s.GetPrimAtPath("/Face/Looks/Skin")).GetSurfaceOutput("usdface").GetAttr() \
                .SetConnections([])
        layer.Save()
        roots[name] = folder / layer.identifier.rsplit("/", 1)[-1]
    return roots


def render_portrait(folder, res=PORTRAIT_RES, spp=PORTRAIT_SPP, shot_path=None, spp_factor=None):
    """Both renderers, each light, two seeds: ``{"usdface": {light: (img1, img2)}, "cycles": ..., "blender": report}``;
    the ellipsoid head's shot, or ``shot_path`` (a usdface shot, shown with the skin's preview material);
    ``spp_factor``: ``{light: k}``, k times ``spp`` for that light on both sides."""
    import json

    import OpenImageIO as oiio

    from usdface.render import adapter, shot
    from usdface.usd import stage as st

    preview_only = shot_path is not None
    if shot_path is None:
        head = ellipsoid_head(folder / "head.usda")
        shot_path = shot.make_shot(head, folder / "shot.usda")
    roots = one_light_roots(shot_path, folder, preview_only)
    spps = {n: spp * (spp_factor or {}).get(n, 1) for n in LIGHTS}
    jobs = [[str(roots[n]), str(folder / f"cycles_{n}_{seed}.exr"), seed, spps[n]] for n in LIGHTS for seed in (1, 2)]
    script = folder / "cycles_portrait.py"
    script.write_text(PORTRAIT_SCRIPT)
    proc = subprocess.run([sys.executable, str(script), json.dumps(jobs), str(spp), str(res), str(res)],
                          capture_output=True, text=True, timeout=400, cwd=str(folder))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads([l for l in proc.stdout.splitlines() if l.startswith("REPORT ")][-1][7:])
    read = lambda p: np.asarray(oiio.ImageBuf(str(p)).get_pixels(oiio.FLOAT), np.float32)[..., :3]  # noqa: E731
    out = {"usdface": {}, "cycles": {}, "blender": report, "roots": roots}
    for n in LIGHTS:
        stage = st.open_stage(roots[n])
        out["usdface"][n] = tuple(adapter.render_stage(stage, resolution=(res, res), spp=spps[n], seed=seed)[0]
                                  for seed in (1, 2))
        out["cycles"][n] = tuple(read(folder / f"cycles_{n}_{seed}.exr") for seed in (1, 2))
    return out


def interior(dome):
    """The head's pixels one pixel away from its silhouette, from usdface's dome-only render (the background
    shows the dome's radiance, 0.03; the head is darker). Silhouette pixels measure the two films' pixel
    filters (Mitsuba's Gaussian, Cycles' Blackman-Harris), not the lights: measured, they raise the rim's
    mean relative difference from 4.6 % to 7.4 % at equal means."""
    from scipy import ndimage

    head = np.abs(dome.mean(axis=2) - 0.03) > 0.003
    return ndimage.binary_erosion(head, np.ones((3, 3), bool))


def compare_light(mine, cycles, inside):
    """Per-light figures on lit pixels (inside the head, usdface's first render above 5 % of its mean): the
    mean relative difference of the two seeds' means, the ratio of means, each renderer's seed-to-seed
    difference and the noise expected of the comparison, ``sqrt(n_usdface^2 + n_cycles^2) / 2`` (seed
    means: each image's noise is 1/sqrt(2) of a seed pair's difference, which is sqrt(2) of one render's)."""
    lit = _lit(mine[0]) & inside
    a, b = (mine[0] + mine[1]) / 2, (cycles[0] + cycles[1]) / 2
    mrd = lambda x, y: float(np.abs(x[lit] - y[lit]).mean() / y[lit].mean())  # noqa: E731
    n_mine, n_cy = mrd(*mine), mrd(*cycles)
    return {"mrd": mrd(a, b), "ratio": float(a[lit].mean() / b[lit].mean()), "noise_usdface": n_mine,
            "noise_cycles": n_cy, "noise": float(np.hypot(n_mine, n_cy) / 2), "lit": float(lit.mean())}


@pytest.fixture(scope="module")
def portrait(tmp_path_factory, blender):
    return render_portrait(tmp_path_factory.mktemp("portrait"))


def test_portrait_lights_and_material_arrive_in_blender(portrait):
    """Blender reads the shot's lights as unnormalized area lights of power pi * radiance (Cycles then
    emits the radiance), the dome as the world's background, the preview as a Principled BSDF with
    F0 = ((ior - 1) / (ior + 1))^2 = 0.028 and the skin's roughness."""
    from pxr import UsdLux

    from usdface.usd import stage as st

    stage = st.open_stage(portrait["roots"]["Key"].parent / "shot.usda")
    key = portrait["blender"][[k for k in portrait["blender"] if "Key" in k][0]]
    light = key["lights"]["Key"]
    usd = UsdLux.RectLight(stage.GetPrimAtPath("/Shot/Lights/Key"))
    assert not usd.GetNormalizeAttr().Get()
    assert light["normalize"] is False and light["type"] == "AREA"
    assert light["energy"] == pytest.approx(math.pi * usd.GetIntensityAttr().Get(), rel=1e-5)
    assert light["energy"] < 100  # watts, not the 1.9 MW of a normalized millimetre light
    assert key["world"]["strength"] == 0.0  # no dome: black
    dome = portrait["blender"][[k for k in portrait["blender"] if "Dome" in k][0]]["world"]
    assert dome["strength"] == pytest.approx(0.03, rel=1e-5) and dome["color"] == pytest.approx([1, 1, 1])
    bsdf = key["materials"]["Skin"]
    f0 = ((bsdf["IOR"] - 1) / (bsdf["IOR"] + 1)) ** 2 * 2 * bsdf["Specular IOR Level"] * bsdf["Specular Tint"][0]
    print(f"Blender: Key {light['energy']:.3f} W (normalize {light['normalize']}), dome {dome}, skin {bsdf}, "
          f"F0 {f0:.4f}")
    assert f0 == pytest.approx(0.028, rel=0.01)
    assert bsdf["Roughness"] == pytest.approx(0.45, rel=1e-5) and bsdf["Metallic"] == 0 and bsdf["Coat Weight"] == 0


@pytest.mark.parametrize("name", LIGHTS)
def test_cycles_matches_the_portrait_per_light(portrait, name):
    """usdface's render of the preview material and Cycles' agree per light, on lit pixels, within 5 %
    mean relative difference or the comparison's noise, whichever is larger; the means within 5 %."""
    inside = interior(portrait["usdface"]["Dome"][0])
    r = compare_light(portrait["usdface"][name], portrait["cycles"][name], inside if name != "Dome" else
                      np.ones(inside.shape, bool))
    print(f"{name}: " + ", ".join(f"{k} {v:.4f}" for k, v in r.items()))
    assert r["lit"] > 0.03
    assert r["mrd"] < max(0.05, 1.2 * r["noise"])
    assert abs(r["ratio"] - 1) < max(0.05, 3 * r["noise"] / math.sqrt(r["lit"] * PORTRAIT_RES ** 2))


FACE_RES = 80
#: The rim light grazes the face, lighting a sliver a few pixels wide: 4 x the samples there, on both sides
FACE_SPP = 256


@pytest.fixture(scope="module")
def face_portrait(tmp_path_factory, blender):
    """The portrait shot of a fitted, displaced usdface face (the coarse subject of test_blender_asset fitted
    at level 2, its material layer, composed), both renderers, each light, two seeds."""
    import shared
    from conftest import run_stage

    d = tmp_path_factory.mktemp("face_portrait")
    face = shared.rest_face(9401, level=2, texture_size=64, n_angles=128, n_heights=100)  # test_blender_asset's
    mat = run_stage("material", {}, d / "material.usda")
    root = run_stage("compose", {"layers": [mat.path, face["geometry"]]}, d / "face.usda")
    shot = run_stage("shot", {"asset": root.path}, d / "shot.usda")
    return render_portrait(d, FACE_RES, FACE_SPP, shot_path=shot.path, spp_factor={"Rim": 4})


@pytest.mark.parametrize("name", LIGHTS)
def test_cycles_matches_the_face_portrait_per_light(face_portrait, name):
    """The same comparison on a fitted, displaced usdface face (smooth authored normals over a displaced,
    open mesh: the rim light behind the head reaches points whose shading normal sees it while their
    triangle's plane hides it; Cycles keeps them dark, and so does the adapter's ``cycleslayer``)."""
    from pxr import UsdGeom

    from usdface.usd import stage as st

    stage = st.open_stage(face_portrait["roots"][name])
    skin = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Skin/Mesh"))
    assert skin and skin.GetNormalsAttr().HasAuthoredValue() and UsdGeom.PrimvarsAPI(skin).HasPrimvar("displacement")
    inside = interior(face_portrait["usdface"]["Dome"][0])
    r = compare_light(face_portrait["usdface"][name], face_portrait["cycles"][name], inside if name != "Dome" else
                      np.ones(inside.shape, bool))
    print(f"face {name}: " + ", ".join(f"{k} {v:.4f}" for k, v in r.items()))
    assert r["lit"] > 0.01
    assert r["mrd"] < max(0.05, 1.2 * r["noise"])
    assert abs(r["ratio"] - 1) < 0.05


def _compare(tmp_path, blender, stage, name):
    from usdface.render import adapter
    from usdface.usd import stage as st

    path = tmp_path / f"{name}.usda"
    st.save_atomic(stage, path)
    cy, light = blender(path, tmp_path / f"{name}.exr")
    mine, _, _ = adapter.render_stage(st.open_stage(path), resolution=(RES, RES), spp=SPP, seed=4)
    return mine, cy, light


def _lit(img):
    """Lit pixels (above 5 % of the mean)."""
    return img.mean(axis=2) > 0.05 * img.mean()


def test_cycles_agrees_on_lit_pixels(tmp_path, blender):
    from tests.render.test_adapter import lambert_stage

    mine, cy, light = _compare(tmp_path, blender, lambert_stage(), "lambert")
    lit = _lit(mine)
    assert lit.mean() > 0.4
    mrd = float(np.abs(mine[lit] - cy[lit]).mean() / cy[lit].mean())
    ratio = float(mine[lit].mean() / cy[lit].mean())
    print(f"adapter vs Cycles: mean |diff| / mean = {mrd:.4f}, mean ratio = {ratio:.5f}; Blender light: {light}")
    assert mrd < 0.03
    assert abs(ratio - 1) < 0.01


def test_cycles_normalized_light_units(tmp_path, blender):
    from pxr import UsdGeom, UsdLux

    from tests.render.test_adapter import lambert_stage

    s = lambert_stage()
    light = UsdLux.RectLight(s.GetPrimAtPath("/Face/Light"))
    light.GetIntensityAttr().Set(20.0 * 80.0 * 40.0)  # the same radiance, 20, once divided by the area (mm^2)
    light.CreateNormalizeAttr(True)
    mine, cy, _ = _compare(tmp_path, blender, s, "normalized")
    lit = _lit(mine)
    factor = (1.0 / UsdGeom.GetStageMetersPerUnit(s)) ** 2  # Blender normalizes by the area in m^2
    ratio = float(cy[lit].mean() / mine[lit].mean())
    print(f"normalized light: Cycles / adapter = {ratio:.4g} (expected (1/metersPerUnit)^2 = {factor:.4g})")
    assert ratio == pytest.approx(factor, rel=0.01)
    mrd = float(np.abs(mine[lit] - cy[lit] / factor).mean() / (cy[lit] / factor).mean())
    assert mrd < 0.03
