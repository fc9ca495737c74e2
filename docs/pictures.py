"""Render the pictures kept in docs/: the sample face under the default shot, a side light and a rim light;
the eyes: a frontal view, a close-up of each eye, and a blink as a contact sheet of close-ups; the capture:
frames of the hat video above the composed face rendered through the calibrated capture camera with the
tracked head motion (``capture_tracking.png``); the motion: the composed shot at six time codes across a
marker-driven take (``motion_take.png``, when the build's motion layer was driven by markers); the
albedo: per-photograph maps, weights and the merged map (``albedo_maps.png``) and the face with the
measured maps next to the true albedo (``albedo_renders.png``), and the hard session of the hole filling,
the hat's band across the forehead, its filled map and renders beside the truth (``albedo_fill.png``); the
shot imported into Blender and
rendered by Cycles beside usdface's render of the same preview material, one light at a time
(``cycles_shot.png``; ``python docs/pictures.py --cycles DEMO_DIR`` renders only it, from a built demo;
``--albedo DEMO_DIR`` only the albedo's three, building the forehead session beside the demo).

Usage: ``python docs/pictures.py [DEMO_DIR]`` (builds the sample recipe into DEMO_DIR first; a current
build is skipped). Each variant is a layer over the demo's ``shot.usda`` that deactivates the portrait
lights and adds its own rect light, so the asset and camera are the same in every picture.
"""

from __future__ import annotations

import math
import pathlib
import shutil
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

import usdface  # noqa: E402
from usdface.render.blender import cycles_render  # noqa: E402
from usdface.render.camera import look_at  # noqa: E402
from usdface.usd import stage as usdstage  # noqa: E402

#: name: (azimuth deg from the face's +Z towards +X, elevation deg, irradiance) of one soft rect light
VARIANTS = {
    "side": [(90.0, 10.0, 2.5)],
    "rim": [(150.0, 20.0, 3.0), (-150.0, 20.0, 3.0)],
}


def variant_layer(shot: pathlib.Path, out: pathlib.Path, lights) -> pathlib.Path:
    from pxr import Gf, Sdf, UsdGeom, UsdLux

    from usdface.render import adapter

    shot_stage = usdstage.open_stage(shot)
    lo, hi = adapter.stage_bounds(shot_stage, adapter.resolve_time(shot_stage, None))
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo) / 2)
    stage = usdstage.new_stage()
    for name in ("Key", "Fill", "Rim"):
        stage.OverridePrim(f"/Shot/Lights/{name}").SetActive(False)
    for i, (az, el, irradiance) in enumerate(lights):
        a, e = math.radians(az), math.radians(el)
        d = np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
        dist = 3.5 * radius
        pos = centre + d * dist
        light = UsdLux.RectLight.Define(stage, f"/Shot/Lights/Variant{i}")
        UsdGeom.Xformable(light).AddTransformOp().Set(Gf.Matrix4d(look_at(pos, centre).T.tolist()))
        w, h = 0.8 * radius, 1.6 * radius
        light.CreateWidthAttr(w)
        light.CreateHeightAttr(h)
        light.CreateNormalizeAttr(False)  # radiance, as the shot's lights (carries over to other renderers)
        light.CreateIntensityAttr(float(irradiance * dist ** 2 / (w * h)))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(stage.GetRootLayer())
    layer.subLayerPaths = [f"./{shot.name}"]
    return usdstage.save_atomic(layer, out)


def camera_layer(shot: pathlib.Path, out: pathlib.Path, eye, target, fps: float) -> pathlib.Path:
    """A layer over ``shot`` with the camera ``/Shot/Close`` at ``eye`` looking at ``target`` (same time base)."""
    from pxr import Gf, Sdf, UsdGeom

    stage = usdstage.new_stage()
    cam = UsdGeom.Camera.Define(stage, "/Shot/Close")
    UsdGeom.Xformable(cam).AddTransformOp().Set(Gf.Matrix4d(look_at(eye, target).T.tolist()))
    cam.CreateFocalLengthAttr(850.0)
    cam.CreateHorizontalApertureAttr(240.0)
    cam.CreateVerticalApertureAttr(240.0)
    cam.CreateClippingRangeAttr((10.0, 5000.0))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(stage.GetRootLayer())
    layer.subLayerPaths = [f"./{shot.name}"]
    layer.timeCodesPerSecond = fps  # a layer without it would run the sublayers' takes at 24 fps
    return usdstage.save_atomic(layer, out)


def eye_pictures(work: pathlib.Path, out: pathlib.Path) -> None:
    """Frontal view, close-ups of both eyes, and a blink of the left eye (the first blink of the gaze take)."""
    from pxr import Sdf, Usd

    from usdface.io import image
    from usdface.render.frames import contact_sheet

    shot = work / "shot.usda"
    stage = Usd.Stage.Open(str(shot))
    fps = stage.GetTimeCodesPerSecond()
    centres = {s: np.array(stage.GetPrimAtPath(f"/Face/Eyes/{s}").GetAttribute("xformOp:translate").Get())
               for s in ("Left", "Right")}
    mid = (centres["Left"] + centres["Right"]) / 2
    front = camera_layer(shot, work / "shot_front.usda", mid + [0, -25, 700], mid + [0, -25, 0], fps)
    usdface.run_stage("render", {"shot": front}, out / "eyes_front.png",
                      {"spp": 256, "resolution": (640, 640), "camera": "/Shot/Close"})
    for side, c in centres.items():
        target = c + [0, 0, 12]
        view = np.array([0.25 if side == "Left" else -0.25, 0.1, 1.0])
        layer = camera_layer(shot, work / f"shot_eye_{side.lower()}.usda", target + 80 * view / np.linalg.norm(view),
                             target, fps)
        usdface.run_stage("render", {"shot": layer}, out / f"eye_{side.lower()}.png",
                          {"spp": 512, "resolution": (480, 480), "camera": "/Shot/Close"})
    gaze = Sdf.Layer.FindOrOpen(str(work / "gaze.usdc"))
    path = Sdf.Path("/Face/Eyes/Left.usdface:lidUpper")
    times = np.array(gaze.ListTimeSamplesForPath(path))
    upper = np.array([gaze.QueryTimeSample(path, t) for t in times])
    shut = float(times[np.argmin(upper)])
    frames = f"{shut - 8:g}:{shut + 12:g}:4"
    layer = work / "shot_eye_left.usda"
    r = usdface.run_stage("render", {"shot": layer}, work / "blink" / "blink.####.png",
                          {"spp": 128, "resolution": (240, 240), "camera": "/Shot/Close", "frames": frames},
                          create_folder=True)
    import OpenImageIO as oiio

    shots = [oiio.ImageBuf(str(p)).get_pixels(oiio.UINT8) for p in sorted(r.products.values())]
    image.write_png(contact_sheet(shots, columns=len(shots)), out / "eye_blink.png")


def rest_time(stage_path: pathlib.Path) -> float:
    """The root time code at which ``/Face``'s transform is closest to the identity (the head motion's
    reference frame), so that portraits show the face at rest whatever the take does."""
    from pxr import UsdGeom

    stage = usdstage.open_stage(stage_path)
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/Face"))
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    best, angle = start, np.inf
    for t in np.arange(start, end + 1.0):  # a loop over time codes (a few hundred)
        m = np.array(xf.ComputeLocalToWorldTransform(float(t)))[:3, :3]
        a = math.acos(max(-1.0, min(1.0, (np.trace(m) - 1) / 2)))
        if a < angle:
            best, angle = float(t), a
    return best


def capture_pictures(work: pathlib.Path, out: pathlib.Path, n: int = 6) -> None:
    """``capture_tracking.png``: ``n`` frames of the simulated hat video (top), the composed asset rendered
    at the same times through ``/Capture/Camera`` (the calibrated camera, placed by the head layer; middle)
    and the two blended (bottom), so the tracked head motion can be compared with the video by eye. The render is a pinhole: the video's lens
    distortion is not applied, which shows at the frame's edges only."""
    import cv2
    import OpenImageIO as oiio
    from pxr import Usd

    from usdface.io import image
    from usdface.render.frames import contact_sheet

    video = cv2.VideoCapture(str(work / "capture" / "take.mp4"))
    frames = []
    while True:
        ok, img = video.read()
        if not ok:
            break
        frames.append(img[..., ::-1])
    head = Usd.Stage.Open(str(work / "head.usda"))
    root = Usd.Stage.Open(str(work / "shot.usda"))
    ratio = root.GetTimeCodesPerSecond() / head.GetTimeCodesPerSecond()
    picks = np.linspace(0, len(frames) - 1, n).round().astype(int)
    w = 320
    h = int(round(w * frames[0].shape[0] / frames[0].shape[1]))
    times = ",".join(f"{k * ratio:g}" for k in picks)
    shots = []
    for k in picks:  # one render per picked frame
        r = usdface.run_stage("render", {"shot": work / "shot.usda"}, work / "capture_frames" / f"track_{k:03d}.png",
                              {"spp": 64, "resolution": (w, h), "camera": "/Capture/Camera",
                               "time": float(k * ratio)}, create_folder=True)
        shots.append(oiio.ImageBuf(str(r.products["main"])).get_pixels(oiio.UINT8)[..., :3])
    video_row = [cv2.resize(frames[k], (w, h), interpolation=cv2.INTER_AREA) for k in picks]
    # the third row blends the two: the fitted face must sit on the filmed one in every frame
    blend = [((v.astype(np.uint16) + r) // 2).astype(np.uint8) for v, r in zip(video_row, shots)]
    image.write_png(contact_sheet(video_row + shots + blend, columns=n), out / "capture_tracking.png")
    print(f"capture_tracking.png: frames {list(picks)} (root time codes {times})")


def motion_uses_markers(motion: pathlib.Path) -> bool:
    """Whether the motion layer was driven by markers (its provenance metrics count them), not the lids alone."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(motion)) if motion.exists() else None
    metrics = usdstage.get_provenance(layer).get("metrics", {}) if layer is not None else {}
    return int(metrics.get("markers", 0) or 0) > 0


def motion_pictures(work: pathlib.Path, out: pathlib.Path, n: int = 6) -> list[float]:
    """``motion_take.png``: the composed shot (``shot.usda``, its own camera and lights) rendered by usdface's
    renderer at ``n`` time codes spread evenly over the skin's animation (the time samples of
    ``/Face/Skin/Mesh.points`` on the composed stage, value clips included), tiled in one row, so that the
    marker-driven expressions, the lids and the head motion can be followed by eye. Returns the time codes."""
    import OpenImageIO as oiio
    from pxr import Usd

    from usdface.io import image
    from usdface.render.frames import contact_sheet

    shot = work / "shot.usda"
    stage = Usd.Stage.Open(str(shot))
    samples = np.array(stage.GetAttributeAtPath("/Face/Skin/Mesh.points").GetTimeSamples(), np.float64)
    if not len(samples):
        raise ValueError(f"{shot}: the skin's points are not animated")
    # the sample nearest to each of n evenly spaced times across the take
    picks = samples[np.abs(samples[None] - np.linspace(samples[0], samples[-1], n)[:, None]).argmin(axis=1)]
    shots = []
    for t in picks:  # one render per picked time code
        r = usdface.run_stage("render", {"shot": shot}, work / "motion_frames" / f"motion_{t:g}.png",
                              {"spp": 64, "resolution": (320, 320), "time": float(t)}, create_folder=True)
        shots.append(oiio.ImageBuf(str(r.products["main"])).get_pixels(oiio.UINT8)[..., :3])
    image.write_png(contact_sheet(shots, columns=n), out / "motion_take.png")
    print(f"motion_take.png: time codes {', '.join(f'{t:g}' for t in picks)}")
    return [float(t) for t in picks]


def albedo_pictures(work: pathlib.Path, out: pathlib.Path, settings: dict) -> None:
    """The albedo map like the paper's figure 4 and the face like its figure 5.

    ``albedo_maps.png``: top row, three of the photographs (left, front, right); second row, their
    per-photograph reflectance maps (black where the texel is not usable in that photograph); third row,
    their merge weights ``(cos ti cos te - 0.2)^4`` (white = 1); bottom row, the merged map, the true
    albedo and the specular scale map.

    ``albedo_renders.png``: the face at rest rendered by usdface with the measured albedo and specular
    maps (top row: the portrait shot, a side light, rim lights) and the same views with the simulator's
    true albedo in place of the measured one (bottom row)."""
    from usdface.albedo import reconstruct
    from usdface.albedo.stage import load_inputs
    from usdface.io import image
    from usdface.io.image import read_exr
    from usdface.render.frames import contact_sheet

    photos = work / "photos"
    inputs = {"photos": sorted((photos / "photos").glob("photo_*.jpg")), "face": work / "eyes.usdc",
              "camera": photos / "camera.json", "lights": photos / "lights.json", "poses": photos / "poses.usda",
              "hat": photos / "hat.json", "bracket": sorted((photos / "bracket").glob("exposure_*.jpg")),
              "card": photos / "card.jpg"}
    size = 512
    data = load_inputs(inputs, seed=0)
    res = reconstruct.albedo_map(data["linear"], data["face_to_cam"], data["camera"], data["rig"], data["skin"],
                                 data["occluders"], size=size, gains=data["calibration"].gains, keep_photo_maps=True,
                                 shadow_occluders=data["shadow_occluders"])
    n = len(data["photos"])
    picks = [0, n // 2, n - 1]
    tile = 256

    def fit(img):
        import cv2

        return cv2.resize(np.ascontiguousarray(img, np.float32), (tile, tile), interpolation=cv2.INTER_AREA)

    def photo_tile(k):
        lin = data["linear"][k] * data["calibration"].gains[k][None, None].astype(np.float32)
        h, w = lin.shape[:2]
        side = min(h, w)
        crop = lin[(h - side) // 2:(h + side) // 2, (w - side) // 2:(w + side) // 2]
        return fit(np.clip(crop * 0.25, 0, 1))

    maps = [fit(np.nan_to_num(res.per_photo[k], nan=0.0)) for k in picks]
    weights = [fit(np.repeat(res.weights[k][..., None], 3, axis=2)) for k in picks]
    truth, _ = read_exr(photos / "truth_albedo.exr")
    import cv2

    truth = cv2.resize(truth, (size, size), interpolation=cv2.INTER_AREA) if truth.shape[0] != size else truth
    bottom = [fit(res.albedo), fit(truth), fit(np.repeat(res.specular[..., None], 3, axis=2))]
    rows = [photo_tile(k) for k in picks] + maps + weights + bottom
    image.write_png(contact_sheet([image.to_srgb8(r) for r in rows], columns=3), out / "albedo_maps.png")
    print(f"albedo_maps.png: photographs {picks} of {n}")

    # the same views with the true albedo: a layer over each shot pointing the skin shader's map at the truth
    views = [work / "shot.usda", work / "shot_side.usda", work / "shot_rim.usda"]
    shots = _measured_and_true_views(views, work / "albedo_views", {**settings, "resolution": (360, 360), "spp": 128})
    image.write_png(contact_sheet(shots, columns=3), out / "albedo_renders.png")
    print("albedo_renders.png: measured maps (top), true albedo (bottom)")


#: Blender (bpy, in a subprocess): each job imports a USD file into a scene with a black world (the
#: importer puts the dome light there) and renders it with Cycles, direct light only, linear EXR.
CYCLES_SCRIPT = """
import json, sys, bpy
jobs, spp, w, h = json.loads(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
for usd, out, frame, seed in jobs:  # a loop over renders
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.world = bpy.data.worlds.new("World")
    for node in sc.world.node_tree.nodes:
        if node.bl_idname == 'ShaderNodeBackground':
            node.inputs['Strength'].default_value = 0.0
    bpy.ops.wm.usd_import(filepath=usd)
    sc.camera = [o for o in bpy.data.objects if o.type == 'CAMERA'][0]
    sc.frame_set(frame)
""" + cycles_render("    ")

SHOT_LIGHTS = ("Key", "Fill", "Rim", "Dome")


def albedo_fill_pictures(work: pathlib.Path, out: pathlib.Path, settings: dict) -> pathlib.Path:
    """The hole filling's hard session (``albedo_fill.png``): the demo rebuilt beside itself with the target
    hat's band across the forehead (``photos.hat_seat = forehead``: a strip of forehead no photograph sees,
    up to the chart's edge). Top row: the measured map with the filled texels outlined, the true albedo, the
    measured map's forehead enlarged (a square over the chart's top, half its width); then the portrait, side-lit
    and rim-lit views rendered with the measured map (middle row) and with the true albedo (bottom row).
    Returns the forehead session's folder."""
    import cv2

    from usdface.io import image
    from usdface.io.image import read_exr
    from usdface.render.frames import contact_sheet

    hard = work.with_name(f"{work.name}-forehead")
    if not hard.exists():
        shutil.copytree(work, hard, ignore=shutil.ignore_patterns("pictures", "albedo_views", "*_truth.usda"))
    products = usdface.build("sample", hard, ["photos.hat_seat=forehead"]).results["albedo"].products
    albedo, _ = read_exr(products["albedo_exr"])
    confidence, _ = read_exr(products["confidence_exr"])
    truth, _ = read_exr(hard / "photos" / "truth_albedo.exr")
    size = albedo.shape[0]
    truth = cv2.resize(truth, (size, size), interpolation=cv2.INTER_AREA) if truth.shape[0] != size else truth
    tile = 320
    known = confidence[..., 0] > 0
    chart = truth.max(axis=-1) > 0
    filled = chart & ~known
    edge = filled & ~cv2.erode(filled.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    outlined = np.where(cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8))[..., None] > 0,
                        np.array([0.0, 0.6, 1.0], np.float32), albedo)
    # the forehead, where the band was: a square over the chart's top, half the chart's width, centred
    rows, cols = np.nonzero(chart)
    side = int(cols.max() - cols.min()) // 2
    r0 = int(np.clip(rows.min() - size // 32, 0, size - side))
    c0 = int(np.clip((cols.min() + cols.max()) // 2 - side // 2, 0, size - side))
    r1, c1 = r0 + side, c0 + side
    fit = lambda img: cv2.resize(np.ascontiguousarray(img, np.float32), (tile, tile),  # noqa: E731
                                 interpolation=cv2.INTER_AREA)
    crop = cv2.resize(np.ascontiguousarray(albedo[r0:r1, c0:c1], np.float32), (tile, tile),
                      interpolation=cv2.INTER_AREA)
    tiles = [image.to_srgb8(fit(outlined)), image.to_srgb8(fit(truth)), image.to_srgb8(crop)]
    views = [hard / "shot.usda"] + [variant_layer(hard / "shot.usda", hard / f"shot_{name}.usda", VARIANTS[name])
                                    for name in ("side", "rim")]
    small = {**settings, "resolution": (tile, tile), "spp": 128}
    tiles += _measured_and_true_views(views, hard / "albedo_views", small)
    image.write_png(contact_sheet(tiles, columns=3), out / "albedo_fill.png")
    print(f"albedo_fill.png: the forehead session ({int(filled.sum())} texels filled), measured (middle row) "
          "and true albedo (bottom row)")
    return hard


def _measured_and_true_views(views, folder: pathlib.Path, settings: dict) -> list:
    """Each shot of ``views`` rendered with the measured albedo, then each with the true one (:func:`_with_truth`):
    a list of (H, W, 3) uint8 images, the measured first."""
    import OpenImageIO as oiio

    out = []
    for truth_too in (False, True):
        for v in views:
            stage_path = _with_truth(v) if truth_too else v
            r = usdface.run_stage("render", {"shot": stage_path}, folder / f"{stage_path.stem}.png", settings,
                                  create_folder=True)
            out.append(oiio.ImageBuf(str(r.products["main"])).get_pixels(oiio.UINT8)[..., :3])
    return out


def _with_truth(src: pathlib.Path) -> pathlib.Path:
    """A layer over ``src`` (a shot) pointing the skin shader's albedo map at the simulator's true albedo."""
    from pxr import Sdf

    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths = [f"./{src.name}"]
    spec = Sdf.CreatePrimInLayer(layer, "/Face/Looks/Skin/AlbedoTexture")
    spec.specifier = Sdf.SpecifierOver
    attr = Sdf.AttributeSpec(spec, "inputs:file", Sdf.ValueTypeNames.Asset)
    attr.default = Sdf.AssetPath("./photos/truth_albedo.exr")
    return usdstage.save_atomic(layer, src.with_name(f"{src.stem}_truth.usda"))


def preview_layer(shot: pathlib.Path, out: pathlib.Path, light: str | None) -> pathlib.Path:
    """A layer over ``shot`` that leaves only ``light`` on (all lights for None) and shows the skin's preview
    material to both renderers: the usdface render context disconnected, and the preview authored as the
    material layer now writes it (metallic workflow, ior 1.4, no specularColor), for builds made before."""
    from pxr import Sdf, Usd, UsdShade

    layer = Sdf.Layer.CreateNew(str(out))
    layer.subLayerPaths = [f"./{shot.name}"]
    stage = Usd.Stage.Open(layer)
    for other in SHOT_LIGHTS:
        if light is not None and other != light:
            stage.OverridePrim(f"/Shot/Lights/{other}").SetActive(False)
    mat = UsdShade.Material(stage.GetPrimAtPath("/Face/Looks/Skin"))
    mat.GetSurfaceOutput("usdface").GetAttr().SetConnections([])
    preview = UsdShade.Shader(stage.GetPrimAtPath("/Face/Looks/Skin/Preview"))
    preview.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
    preview.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    preview.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.4)
    # an older build's specularColor (0.028, or the albedo layer's texture) must go, value and connection:
    # Blender's importer maps it to Specular Tint in either workflow (Cycles' specular would be 0.028 x F0)
    spec = preview.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).GetAttr()
    spec.SetConnections([])
    spec.Block()
    layer.Save()
    return out


#: Samples per pixel of each light's renders relative to ``spp``: the rim light grazes the face, where
#: Mitsuba's area sampling of a rectangle (uniform in area) is noisier than Cycles' (uniform in solid angle).
SPP_FACTOR = {"Rim": 4}


def cycles_pictures(work: pathlib.Path, out: pathlib.Path, size: int = 320, spp: int = 256) -> list[dict]:
    """``cycles_shot.png``: the demo's shot (its camera, each light alone: key, fill, rim, dome, then all) with
    the skin's preview material, usdface's render (left) beside Cycles' (right), at the face's rest time; one
    exposure per row (the brighter render's 99th percentile to 0.9). Each side renders each light with two
    seeds (``spp`` samples per pixel, times :data:`SPP_FACTOR`); the pictures are the seeds' means. Returns the
    per-light figures on lit pixels (usdface's first render above 5 % of its mean): the mean relative
    difference of the means, their ratio, each side's seed-to-seed difference and the comparison's noise
    ``sqrt(n_usdface^2 + n_cycles^2) / 2`` (as tests/render/test_cycles.py)."""
    import json
    import subprocess

    import OpenImageIO as oiio

    from usdface.io import image
    from usdface.render import adapter
    from usdface.render.frames import contact_sheet

    shot = work / "shot.usda"
    frame = int(round(rest_time(shot)))
    names = [*SHOT_LIGHTS, "all"]
    roots = {n: preview_layer(shot, work / f"shot_cycles_{n.lower()}.usda", None if n == "all" else n)
             for n in names}
    spps = {n: spp * SPP_FACTOR.get(n, 1) for n in names}
    exr = lambda n, seed: str(work / "pictures" / f"cycles_{n.lower()}_{seed}.exr")  # noqa: E731
    script = work / "cycles_pictures.py"
    script.write_text(CYCLES_SCRIPT)
    for count in sorted(set(spps.values())):  # a Blender process per sample count
        jobs = [[str(roots[n]), exr(n, seed), frame, seed] for n in names if spps[n] == count for seed in (1, 2)]
        subprocess.run([sys.executable, str(script), json.dumps(jobs), str(count), str(size), str(size)],
                       check=True, capture_output=True, text=True, cwd=str(work))
    tiles, figures = [], []
    for n in names:  # a loop over lights
        stage = usdstage.open_stage(roots[n])
        mine = [adapter.render_stage(stage, float(frame), resolution=(size, size), spp=spps[n], seed=seed)[0]
                for seed in (1, 2)]
        cy = [np.asarray(oiio.ImageBuf(exr(n, seed)).get_pixels(oiio.FLOAT), np.float32)[..., :3] for seed in (1, 2)]
        lit = mine[0].mean(axis=2) > 0.05 * mine[0].mean()
        a, b = (mine[0] + mine[1]) / 2, (cy[0] + cy[1]) / 2
        mrd = lambda x, y: float(np.abs(x[lit] - y[lit]).mean() / y[lit].mean())  # noqa: E731
        n_mine, n_cy = mrd(*mine), mrd(*cy)
        figures.append({"light": n, "spp": spps[n], "mrd": mrd(a, b), "ratio": float(a[lit].mean() / b[lit].mean()),
                        "noise_usdface": n_mine, "noise_cycles": n_cy, "noise": float(np.hypot(n_mine, n_cy) / 2)})
        scale = 0.9 / max(float(np.percentile(np.maximum(a, b), 99)), 1e-6)
        tiles += [image.to_srgb8(a * scale), image.to_srgb8(b * scale)]
        f = figures[-1]
        print(f"cycles_shot.png {n} ({f['spp']} spp x 2 seeds): usdface / Cycles on lit pixels: mean |diff| / "
              f"mean {f['mrd']:.3f} (noise {f['noise']:.3f}; seed to seed: usdface {n_mine:.3f}, Cycles "
              f"{n_cy:.3f}), ratio of means {f['ratio']:.3f}")
    image.write_png(contact_sheet(tiles, columns=2), out / "cycles_shot.png")
    return figures


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--albedo":
        work = pathlib.Path(argv[1]) if len(argv) > 1 else pathlib.Path("demo")
        usdface.build("sample", work)
        (work / "pictures").mkdir(exist_ok=True)
        settings = {"spp": 256, "resolution": (640, 640), "time": rest_time(work / "shot.usda")}
        for name, lights in VARIANTS.items():
            variant_layer(work / "shot.usda", work / f"shot_{name}.usda", lights)
        albedo_pictures(work, work / "pictures", settings)
        albedo_fill_pictures(work, work / "pictures", settings)
        for name in ("albedo_maps.png", "albedo_renders.png", "albedo_fill.png"):
            shutil.copy(work / "pictures" / name, HERE / name)
            print(f"docs/{name}")
        return 0
    if argv and argv[0] == "--cycles":
        work = pathlib.Path(argv[1]) if len(argv) > 1 else pathlib.Path("demo")
        (work / "pictures").mkdir(exist_ok=True)
        cycles_pictures(work, work / "pictures")
        shutil.copy(work / "pictures" / "cycles_shot.png", HERE / "cycles_shot.png")
        print("docs/cycles_shot.png")
        return 0
    work = pathlib.Path(argv[0]) if argv else pathlib.Path("demo")
    usdface.build("sample", work)
    (work / "pictures").mkdir(exist_ok=True)
    # the portraits show the face at rest: the head motion's reference time, where /Face is the identity
    settings = {"spp": 256, "resolution": (640, 640), "time": rest_time(work / "shot.usda")}
    usdface.run_stage("render", {"shot": work / "shot.usda"}, work / "pictures" / "face_shot.png", settings)
    for name, lights in VARIANTS.items():
        layer = variant_layer(work / "shot.usda", work / f"shot_{name}.usda", lights)
        usdface.run_stage("render", {"shot": layer}, work / "pictures" / f"face_{name}.png", settings)
    eye_pictures(work, work / "pictures")
    capture_pictures(work, work / "pictures")
    if motion_uses_markers(work / "motion.usdc"):  # the lids-only motion is eye_blink.png already
        motion_pictures(work, work / "pictures")
    if (work / "albedo.usda").is_file():
        albedo_pictures(work, work / "pictures", settings)
        albedo_fill_pictures(work, work / "pictures", settings)
    cycles_pictures(work, work / "pictures")
    for png in sorted((work / "pictures").glob("*.png")):
        shutil.copy(png, HERE / png.name)
        print(f"docs/{png.name}")
    shutil.copy(work / "pictures" / "face_shot.png", HERE / "demo_frame.png")  # README's picture: the same shot
    print("docs/demo_frame.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
