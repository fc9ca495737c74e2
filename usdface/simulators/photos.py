"""The photo-capture simulator of the albedo stage (paper section 5.1, figure 3): ground truth.

A stationary camera photographs the subject (the rest asset's stitched skin ``/Face/Skin/Mesh`` with
a seeded true albedo texture, and its eyeballs) turning on a chair, wearing the target hat, lit by
2-3 small sphere lights near the lens, cross-polarised: only the diffuse reflection is recorded, so
the skin renders **Lambertian** with the true albedo, and the cornea (a specular reflector) is hidden.
A reference sample (a ColorChecker grey patch) and a grey scale of three more stand beside the head in
every photograph (they correct the response between their codes); a white
card is photographed once under the same lights; a bracket of exposures calibrates the response.

Rendering goes through usdface's own adapter (:mod:`usdface.render.adapter`): :func:`photo_stage`
composes a temporary USD stage over the face asset (the skin's material overridden to a
``UsdPreviewSurface`` with ``useSpecularWorkflow = 1``, ``specularColor = 0`` reading the albedo EXR,
which the adapter makes Mitsuba ``diffuse``; the hat, the reference sample, a black backdrop,
``UsdLux.SphereLight``\\ s with ``normalize = 0`` and the pinhole camera of
:func:`usdface.simulators.sensor.pinhole_camera_for`), rendered with the ``direct`` integrator sampling the
lights only (no interreflection, as the reconstruction assumes; no BSDF samples, which a diffuse surface
lit by small spheres gives no weight). Each light is rendered on its own and the images
summed: with one light in the scene Mitsuba's emitter sampling of a sphere is almost noiseless on a
lit point, whereas with several it picks one light per sample at random (Monte Carlo noise far above
the sensor's). The world frame of the stage is the camera's (OpenCV: +X right, +Y down, +Z forward);
the face is placed with ``face_to_cam`` per photograph (a time code per photograph).

Radiometry (what the albedo stage inverts): a sphere light of radius ``r`` and radiance ``L``
has intensity ``I = L pi r^2`` (:attr:`usdface.io.lights.Light.radiance`); a fully visible sphere
delivers ``E = I cos(theta_i) / d^2`` (exact above the horizon); a Lambertian surface of albedo
``rho`` returns radiance ``rho E / pi``. The sensor records
``X = exposure_scale * time * drift[n] * flat(x, y) * radiance`` (:func:`usdface.simulators.sensor.photograph`
with ``vignetting`` and ``response``), so ``rho = gain * linear / E`` with ``gain = pi / (exposure_scale
* time * drift * flat)``, which the reference sample of known reflectance measures per photograph.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from usdface.io.capture import Camera
from usdface.io.lights import Light, Patch, Rig, patch_reflectance

#: The reference sample: a ColorChecker neutral patch (density 0.44: linear reflectance about 0.36).
REFERENCE_PATCH, REFERENCE_CHART = "neutral 6.5 (.44 D)", "ColorChecker N Ohta"
#: The white card's reflectance and the backdrop's (black velvet).
CARD_REFLECTANCE, BACKDROP_REFLECTANCE = 0.9, 0.01
#: The hat's fabric and its printed boards (linear reflectance).
FABRIC_REFLECTANCE = 0.05
#: Brightest pixel (99.99th percentile of every photograph) as a fraction of full scale.
EXPOSURE_TARGET = 0.85
#: The photographs' exposure time (s); the card's and the bracket's are multiples of it. Every time is a
#: power of two, which EXIF's ExposureTime holds exactly as OpenImageIO writes it (it truncates 1/60 to
#: 0.016666, 1/50 to 0.019999).
PHOTO_TIME = 1.0 / 64.0
#: Focal length in image widths (a short telephoto framing the head, the hat and the reference sample).
FOCAL_PER_WIDTH = 1.4
#: Measured lights: stated sizes this much too large (the paper's footnote), position error (mm, sd).
SIZE_MARGIN, POSITION_ERROR_MM = 1.15, 1.0


def _rng(seed, *tags):
    return np.random.default_rng(np.random.SeedSequence([int(seed), *[int(t) for t in tags]]))


# --------------------------------------------------------------------------- the rig

def true_lights(seed: int) -> tuple[Light, ...]:
    """2 or 3 small sphere lights within about 300 mm of the lens (camera frame, mm): one each side
    of the camera, slightly above it, and sometimes a third above; intensities within 10 % of each
    other, slightly tinted (a few per cent per channel)."""
    rng = _rng(seed, 0x11647)
    n = int(rng.integers(2, 4))
    pos = [np.array([-rng.uniform(170, 240), -rng.uniform(30, 110), rng.uniform(-20, 40)]),
           np.array([rng.uniform(170, 240), -rng.uniform(30, 110), rng.uniform(-20, 40)]),
           np.array([rng.uniform(-40, 40), -rng.uniform(230, 280), rng.uniform(0, 50)])]
    names = ["left", "right", "top"]
    out = []
    for k in range(n):
        tint = np.exp(rng.uniform(-0.03, 0.03, 3))
        intensity = 1.0e6 * rng.uniform(0.9, 1.1) * tint / tint.mean()
        out.append(Light(names[k], "sphere", pos[k], intensity, radius=float(rng.uniform(15.0, 25.0))))
    return tuple(out)


def _quad(centre, normal, up, size) -> np.ndarray:
    """(4, 3) corners of a rectangle (width, height) at ``centre`` facing ``normal``, in order round it."""
    n = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    u = np.asarray(up, np.float64) - np.dot(up, n) * n
    u /= np.linalg.norm(u)
    r = np.cross(u, n)
    w, h = size[0] / 2.0, size[1] / 2.0
    c = np.asarray(centre, np.float64)
    return np.stack([c - r * w - u * h, c + r * w - u * h, c + r * w + u * h, c - r * w + u * h])


#: The grey scale mounted with the reference sample (ColorChecker's neutral row, linear reflectance 0.59, 0.20,
#: 0.09): with the reference (0.36) four known reflectances across the codes of the skin. (A fifth, the white
#: patch, measured worse: it sets the exposure, and a cubic through five patches follows the bracket curve's
#: wiggles no better: seed 5, R 3.12 % against 2.80 %, both before the shadow and silhouette guards.)
GREY_SCALE_PATCHES = ("neutral 8 (.23 D)", "neutral 5 (.70 D)", "neutral 3.5 (1.05 D)")
#: The patches' side and the gap between them (mm).
PATCH_MM, PATCH_GAP_MM = 36.0, 4.0


def reference_sample(seed: int, head_distance_mm: float) -> Patch:
    """The reference sample on its stand: a 36 mm ColorChecker grey patch 145-160 mm to the right of the
    head (camera frame), beside the chin, at the head's depth less 60-90 mm (in front of the turning head,
    so that it is never shadowed by it nor hides the face in profile), facing the camera within a few
    degrees: the top-left patch of the block whose others are :func:`grey_scale`."""
    rng = _rng(seed, 0x5A3B)
    c = np.array([rng.uniform(145, 160), rng.uniform(40, 70), head_distance_mm - rng.uniform(60, 90)])
    normal = -c / np.linalg.norm(c) + rng.normal(0, 0.05, 3)
    rho = patch_reflectance(REFERENCE_PATCH, REFERENCE_CHART)
    return Patch(rho, _quad(c, normal, (0.0, -1.0, 0.0), (PATCH_MM, PATCH_MM)), REFERENCE_PATCH)


def grey_scale(reference: Patch) -> tuple[Patch, ...]:
    """The grey scale mounted with the reference sample: :data:`GREY_SCALE_PATCHES` right of it, below it and
    diagonally (a 2 x 2 block in the reference's plane, :data:`PATCH_GAP_MM` apart)."""
    c = np.asarray(reference.corners, np.float64)
    right = (c[1] - c[0]) / np.linalg.norm(c[1] - c[0])  # the quad's corners run right, then up
    down = (c[0] - c[3]) / np.linalg.norm(c[0] - c[3])
    step = PATCH_MM + PATCH_GAP_MM
    out = []
    for name, (i, j) in zip(GREY_SCALE_PATCHES, ((1, 0), (0, 1), (1, 1))):
        shift = step * (i * right + j * down)
        out.append(Patch(patch_reflectance(name, REFERENCE_CHART), c + shift, name))
    return tuple(out)


def white_card(seed: int, camera: Camera, distance_mm: float) -> Patch:
    """The white card held where the face was: a plane ``distance_mm`` away, tilted a few degrees,
    large enough to fill the frame (with a margin)."""
    rng = _rng(seed, 0xCA4D)
    (fx, fy), (w, h) = camera.focal_px, camera.image_size
    size = (1.6 * w / fx * distance_mm, 1.6 * h / fy * distance_mm)
    normal = np.array([rng.normal(0, 0.05), rng.normal(0, 0.05), -1.0])
    return Patch(np.full(3, CARD_REFLECTANCE), _quad([0.0, 0.0, distance_mm], normal, (0.0, -1.0, 0.0), size))


def measured_rig(seed: int, lights, reference: Patch, card: Patch, grey=()) -> Rig:
    """The rig as measured (what ``lights.json`` holds): positions with ``POSITION_ERROR_MM`` of seeded
    error per axis, sizes stated ``SIZE_MARGIN`` too large, the nominal (drift-free) intensities."""
    rng = _rng(seed, 0x3EA5)
    out = tuple(Light(lt.name, lt.shape, lt.position + rng.normal(0, POSITION_ERROR_MM, 3), lt.intensity,
                      radius=lt.radius * SIZE_MARGIN) for lt in lights)
    return Rig(out, reference, card, tuple(grey))


def flat_field(size: tuple[int, int], corner: float) -> np.ndarray:
    """(H, W) float32 vignetting, a smooth cos^4-like fall-off ``(1 + r^2 / rho^2)^-2`` of the distance
    ``r`` from the image centre ((W - 1) / 2, (H - 1) / 2) in half-diagonals: 1 at the centre,
    ``corner`` at the corners."""
    w, h = size
    x = (np.arange(w) - (w - 1) / 2.0) / math.hypot((w - 1) / 2.0, (h - 1) / 2.0)
    y = (np.arange(h) - (h - 1) / 2.0) / math.hypot((w - 1) / 2.0, (h - 1) / 2.0)
    r2 = x[None, :] ** 2 + y[:, None] ** 2
    rho2 = 1.0 / (corner ** -0.5 - 1.0)
    return (1.0 + r2 / rho2) ** -2.0


def irradiance(points: np.ndarray, normals: np.ndarray, lights) -> np.ndarray:
    """(M, 3) unoccluded irradiance ``sum_l I_l max(cos theta_i, 0) / d^2`` at ``points`` (M, 3) with
    unit ``normals`` (M, 3), all in the lights' frame (exact for spheres above the horizon)."""
    E = np.zeros((len(points), 3))
    for lt in lights:  # a loop over the 2-3 lights
        d = lt.position[None, :] - points
        d2 = np.einsum("ij,ij->i", d, d)
        cos = np.maximum(np.einsum("ij,ij->i", d, normals) / np.sqrt(d2), 0.0)
        E += (cos / d2)[:, None] * lt.intensity[None, :]
    return E


# --------------------------------------------------------------------------- the USD stage

def photo_stage(face_path, albedo_texture, tmp_dir, *, lights, face_to_cam=None, hat=None, hat_to_head=None,
                reference: Patch | None = None, card: Patch | None = None, grey=(), pinhole: Camera,
                backdrop_mm: float = 1600.0):
    """The temporary USD stage of the photographs (world = the camera's OpenCV frame, mm), written by
    :func:`usdface.usd.scene.photo_stage` from the rig's geometry made here.

    Parameters
    ----------
    face_path : the rest asset (sublayered), or None for a photograph without the subject (the card)
    albedo_texture : path of the skin's (padded) albedo EXR, bound to ``/Face/Skin/Mesh``
    tmp_dir : where the hat's board textures are written
    lights : true :class:`Light` s (camera frame); each becomes a ``UsdLux.SphereLight`` (normalize 0,
        ``intensity`` = the radiance ``I / (pi r^2)`` of its brightest channel, ``color`` the ratios)
    face_to_cam : (N, 4, 4) the face's pose at time codes 0 .. N-1
    hat, hat_to_head : the hat and its placement on the head (moves with the face)
    reference, card : the reference sample and the white card (camera frame), when shown; grey: the grey
        scale's patches
    pinhole : the ideal pinhole :class:`Camera` the stage's ``/Sim/Camera`` renders
    backdrop_mm : depth of the black backdrop

    Every mesh of the face asset other than ``/Face/Skin/Mesh`` and the eyeballs is made invisible
    (its guide and proxy meshes are not rendered anyway), and so are the corneas; the eyeballs'
    preview surfaces lose their specular lobe (``specularColor = 0``: cross-polarised light).
    """
    from usdface.simulators.capture import BOARD_MARGIN_MM, INK, PAPER, board_texture, hat_band
    from usdface.usd import scene

    n_times = 0 if face_to_cam is None else len(face_to_cam)
    hat_meshes, hat_to_cam = [], None
    if hat is not None and n_times:
        hat_to_cam = [np.asarray(m) @ hat_to_head for m in face_to_cam]
        bp, bf = hat_band(hat)
        hat_meshes.append(scene.SceneMesh("Band", bp, bf, scene.Diffuse("Fabric", colour=[FABRIC_REFLECTANCE] * 3)))
        m = BOARD_MARGIN_MM
        for k, target in enumerate(hat.targets):  # a loop over the hat's few boards
            img = board_texture(target.board)
            tex = pathlib.Path(tmp_dir) / f"board_{k}.png"
            _write_gray_png(tex, img)
            w, h = target.board.size_mm
            q = np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], np.float64)
            pos = q @ target.to_hat[:3, :3].T + target.to_hat[:3, 3]
            # the image's top row (board y = -margin) at t = 1 (UsdUVTexture's origin is the bottom left)
            st = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
            look = scene.Diffuse(f"Board{k}", texture=str(tex), scale=(PAPER - INK,) * 3 + (1.0,),
                                 bias=(INK,) * 3 + (0.0,))
            hat_meshes.append(scene.SceneMesh(f"Board{k}", pos, [[0, 3, 2, 1]], look, st=st))
    patches = [("Reference", reference), ("Card", card)] + [(f"Grey{k}", g) for k, g in enumerate(grey)]
    if backdrop_mm > 0:
        patches.append(("Backdrop", Patch(np.full(3, BACKDROP_REFLECTANCE),
                                          _quad([0.0, 0.0, backdrop_mm], [0, 0, -1], [0, -1, 0],
                                                (6.0 * backdrop_mm, 4.5 * backdrop_mm)))))
    meshes = [scene.SceneMesh(name, patch.corners, [[0, 1, 2, 3]], scene.Diffuse(name, colour=patch.reflectance))
              for name, patch in patches if patch is not None]
    spheres = [scene.SphereLight(lt.name, lt.position, lt.radius, lt.radiance) for lt in lights]
    return scene.photo_stage(face_path, albedo_texture, face_to_cam, hat_to_cam, hat_meshes, meshes, spheres,
                             pinhole)


def _write_gray_png(path, img: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), np.ascontiguousarray(img)):
        raise OSError(f"{path}: cannot write the board texture")


def pinhole_of(camera: Camera, supersample: int) -> tuple[Camera, np.ndarray]:
    """The ideal pinhole render of ``camera`` (:func:`usdface.simulators.sensor.pinhole_camera_for`) as a
    distortion-free :class:`Camera` and its (3, 3) K."""
    from usdface.simulators.sensor import pinhole_camera_for

    K, size = pinhole_camera_for(camera, supersample)
    return Camera(size, (K[0, 0], K[1, 1]), (K[0, 2], K[1, 2]), np.zeros(5)), K


def render_linear(stage, time, pinhole: Camera, spp: int, seed: int, reader=None,
                  integrator: str = "direct-light") -> np.ndarray:
    """(h, w, 3) float32 linear radiance of ``stage`` at ``time`` through ``/Sim/Camera``: each light
    rendered on its own with Mitsuba's ``direct`` integrator sampling the light only (``integrator``: one
    of :func:`usdface.render.adapter.integrator_dict`'s, for comparing), and the images summed (see the
    module)."""
    import dataclasses
    import warnings

    from usdface.render import adapter

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the eyes' primvar readers and the like: noted by the render stage
        # light sampling alone: the session is cross-polarised (Lambertian skin, no cornea), and a BSDF
        # sample of a diffuse surface all but never meets a small sphere light (MIS gives it no weight),
        # so it would only cost a third of the rays (0.75 s -> 0.55 s a 1280 x 960 render, measured)
        build = adapter.build_scene(stage, time, camera="/Sim/Camera", resolution=pinhole.image_size, spp=spp,
                                    integrator=integrator, reader=reader)
    light_keys = [k for k, p in build.shape_paths.items() if p.startswith("/Sim/Lights/")]
    # A box pixel filter: each pixel is the area average of the radiance over it, as a sensor's pixel
    # integrates (the adapter's default Gaussian would blur by about half a pixel, and costs more).
    sensor_entry = {**build.scene["sensor"], "film": {**build.scene["sensor"]["film"], "rfilter": {"type": "box"}}}
    total = None
    for j, key in enumerate(light_keys):  # a loop over the 2-3 lights
        scene = {k: v for k, v in build.scene.items() if k == key or k not in light_keys}
        scene["sensor"] = sensor_entry
        img, _ = adapter.render(dataclasses.replace(build, scene=scene), seed=seed * 7 + j)
        total = img if total is None else total + img
    return total


# --------------------------------------------------------------------------- the session

def skin_arrays(face_path):
    """The rest asset's stitched skin (points, faces, uv, uv_indices, features) and its eyeball meshes
    (``eyes``: list of (points, faces) in the face frame, corneas excluded): :func:`usdface.usd.mesh.read_rest_skin`."""
    from usdface.usd.mesh import read_rest_skin

    return read_rest_skin(face_path, corneas=False)


def padded_albedo(albedo: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The albedo with every texel outside the chart set to its nearest chart texel's (a gutter, so that
    the renderer's bilinear lookups at the chart's edges never blend in black)."""
    from scipy import ndimage

    _, (iy, ix) = ndimage.distance_transform_edt(~mask, return_indices=True)
    return albedo[iy, ix]


def simulate_photos(face_path, seed: int = 0, n: int = 15, size=(1600, 1200), *, texture_size: int = 1024,
                    spp: int = 2, supersample: int = 1, bracket: int = 5, hat_seat: str = "hair", work_dir=None,
                    log=None) -> dict:
    """The albedo capture session of the rest asset ``face_path``: photographs, card, bracket, truth.

    ``hat_seat``: where the target hat sits (:func:`usdface.simulators.capture.place_hat`): ``"hair"``
    (above the hairline, the forehead seen) or ``"forehead"`` (its band across the forehead).

    Returns a dict: ``photos`` (list of (H, W, 3) uint8), ``card`` ((H, W, 3) uint8), ``bracket``
    (list of (H, W, 3) uint8), ``times`` (photo, card and bracket exposure times), ``rig`` (measured
    :class:`Rig`), ``lights`` (true lights), ``reference``, ``card_patch``, ``camera``, ``hat``,
    ``hat_to_head``, ``head_to_cam`` (n, 4, 4), ``drift`` (n,), ``card_drift``, ``response``
    (:class:`CameraResponse`), ``flat`` ((H, W) float32), ``albedo`` ((S, S, 3) float32), ``mask``,
    ``exposure_scale`` and ``linear`` (the pinhole renders, (n, h, w, 3) float32), ``pinhole``
    (:class:`Camera`), ``skin``.
    """
    # over 80 lines, kept whole: the session's steps in order, sharing the rig, the poses and the truth
    import tempfile
    import time as _time

    from usdface.render.adapter import MeshReader
    from usdface.simulators import albedo as alb
    from usdface.simulators import capture, sensor
    from usdface.simulators.photometry import CameraResponse

    log = log or (lambda msg: None)
    skin, eyes = skin_arrays(face_path)
    albedo, mask = alb.true_albedo(seed, texture_size, uv=skin.uv, features=skin.features,
                                   points=skin.points, faces=skin.faces, uv_indices=skin.uv_indices)
    # f about 1.4 x the width: the head and hat fill about half the frame's height, the reference beside it
    camera = capture.random_camera(int(seed) + 7919, size, focal_px=FOCAL_PER_WIDTH * 1280.0)
    hat = capture.default_hat()
    feature_points = skin.feature_points()
    # the band on the hair, as a photo rig seats it (``hat_seat="forehead"``: across the forehead, the
    # hole-filling's hard case)
    hat_to_head = capture.place_hat(seed, skin.points, feature_points, hat, seat=hat_seat)
    # framed 30 mm lower than the capture's stills: the hat on the hair stands some 40 mm higher, and its
    # band's boards must stay in the frame for the tracking (9 of 40 seeds lost them at 960 x 720)
    head_to_cam = capture.chair_poses(seed, n, height_mm=5.0)
    distance = float(np.median(head_to_cam[:, 2, 3]))
    lights = true_lights(seed)
    reference = reference_sample(seed, distance)
    grey = grey_scale(reference)
    card = white_card(seed, camera, distance)
    rig = measured_rig(seed, lights, reference, card, grey)
    rng = _rng(seed, 0x9407)
    drift = 1.0 + rng.uniform(-0.03, 0.03, n)
    card_drift = 1.0 + float(rng.uniform(-0.03, 0.03))
    flat = flat_field(camera.image_size, float(rng.uniform(0.7, 0.85))).astype(np.float32)
    response = CameraResponse.random(_rng(seed, 0x4E59))
    pinhole, K = pinhole_of(camera, supersample)
    maps = sensor.distortion_map(camera, K, pinhole.image_size, supersample=supersample)
    t0 = _time.perf_counter()
    with tempfile.TemporaryDirectory(dir=work_dir) as tmp:
        tex = pathlib.Path(tmp) / "albedo.exr"
        from usdface.io.image import write_exr

        write_exr(padded_albedo(albedo, mask), tex, timestamp=False)
        stage = photo_stage(face_path, str(tex), tmp, lights=lights, face_to_cam=head_to_cam, hat=hat,
                            hat_to_head=hat_to_head, reference=reference, grey=grey, pinhole=pinhole)
        reader = MeshReader(0)
        linear = []
        for k in range(n):  # a loop over photographs
            linear.append(render_linear(stage, k, pinhole, spp, seed * 1000 + k, reader))
            log(f"photograph {k + 1}/{n} rendered ({_time.perf_counter() - t0:.1f} s)")
        card_stage = photo_stage(None, None, tmp, lights=lights, card=card, pinhole=pinhole, backdrop_mm=0.0)
        card_linear = render_linear(card_stage, None, pinhole, spp, seed * 1000 + 999)
    linear = np.stack(linear)
    render_s = _time.perf_counter() - t0
    # One exposure for all photographs: the brightest pixels (boards, skin, reference) below full scale.
    peak = float(np.percentile(linear * drift[:, None, None, None], 99.99))
    exposure_scale = EXPOSURE_TARGET / (peak * PHOTO_TIME)
    card_peak = float(np.percentile(card_linear, 99.9)) * card_drift
    card_time = _power_of_two(PHOTO_TIME * 2.0 ** math.floor(math.log2(EXPOSURE_TARGET / (card_peak * exposure_scale
                                                                                           * PHOTO_TIME))))
    noise = dict(noise=0.002, blur_px=0.35, jpeg_quality=None, response=response, vignetting=flat, maps=maps)
    photos = [sensor.photograph(linear[k], camera, K, _rng(seed, 0x9407, k),
                                gain=exposure_scale * PHOTO_TIME * drift[k], **noise) for k in range(n)]
    card_img = sensor.photograph(card_linear, camera, K, _rng(seed, 0xCA4D, 1),
                                 gain=exposure_scale * card_time * card_drift, **noise)
    bracket_imgs, bracket_times = [], []
    if bracket:
        # The response is calibrated as a photographer does it: a bracket of an ordinary scene with every
        # tone from shadow to highlight (a room, a chart), not of the photo session's black backdrop, whose
        # few tones leave most codes unconstrained. A seeded 9-stop scene, its median mapped to 18 % at
        # the middle exposure; the same camera (response, vignetting, noise) takes it.
        from usdface.simulators.photometry import scene_radiance

        scene = scene_radiance(linear.shape[1:3], _rng(seed, 0xB4AC), stops=9.0).astype(np.float32)
        scene_gain = 0.18 / float(np.median(scene)) / PHOTO_TIME
        for j in range(int(bracket)):  # about two stops apart, centred on the photographs' exposure
            t = _power_of_two(PHOTO_TIME * 4.0 ** (j - (int(bracket) - 1) / 2.0))
            bracket_times.append(t)
            bracket_imgs.append(sensor.photograph(scene, camera, K, _rng(seed, 0xB4AC, j), gain=scene_gain * t,
                                                  **noise))
        bracket_scene = "scene_radiance"
    else:
        bracket_scene = None
    return {"photos": photos, "card": card_img, "bracket": bracket_imgs, "bracket_scene": bracket_scene,
            "times": {"photo": PHOTO_TIME, "card": card_time, "bracket": bracket_times}, "rig": rig,
            "lights": lights, "reference": reference, "grey_scale": grey, "card_patch": card, "camera": camera,
            "hat": hat,
            "hat_to_head": hat_to_head, "head_to_cam": head_to_cam, "drift": drift, "card_drift": card_drift,
            "response": response, "flat": flat, "albedo": albedo, "mask": mask, "exposure_scale": exposure_scale,
            "linear": linear, "pinhole": pinhole, "K": K, "skin": skin, "eyes": eyes, "render_seconds": render_s,
            "spp": spp, "supersample": supersample}


def _power_of_two(t: float) -> float:
    """``t`` seconds rounded to the nearest power of two (in log)."""
    return float(2.0 ** round(math.log2(t)))


def truth_dict(sim: dict, files: list[str], names: dict) -> dict:
    """truth.json of a session from :func:`simulate_photos` (transforms as nested lists, mm)."""
    inv = sim["response"].inverse()
    inv = inv / inv[128][None, :]
    R = lambda a: np.asarray(a, np.float64).round(9).tolist()  # noqa: E731
    return {"usdface": "albedo-truth", "units": "mm", "camera_frame": "opencv (+X right, +Y down, +Z forward)",
            "head_frame": "the rest asset's (face) frame",
            "head_to_cam": R(sim["head_to_cam"]), "hat_to_head": R(sim["hat_to_head"]),
            "camera": sim["camera"].to_dict(), "files": files,
            "response_inverse": R(inv), "response_inverse_note": "true f^-1 at codes 0..255 (256 x 3), 1 at code 128",
            "response": {"gamma": R(sim["response"].gamma), "contrast": R(sim["response"].contrast),
                         "shift": R(sim["response"].shift)},
            "drift": R(sim["drift"]), "card_drift": round(float(sim["card_drift"]), 9),
            "exposure_time": sim["times"]["photo"], "card_exposure_time": sim["times"]["card"],
            "bracket_times": list(sim["times"]["bracket"]), "bracket_photo": sim["bracket_scene"],
            "exposure_scale": float(sim["exposure_scale"]),
            "gain_note": "sensor X = exposure_scale * time * drift * flat * radiance; radiance = albedo * E / pi "
                         "with E = sum_l I_l cos / d^2 (true lights)",
            "lights": [lt.to_dict() for lt in sim["lights"]],
            "reference_sample": sim["reference"].to_dict(), "white_card": sim["card_patch"].to_dict(),
            "grey_scale": [g.to_dict() for g in sim["grey_scale"]],
            "spp": int(sim["spp"]), "supersample": int(sim["supersample"]), **names}

