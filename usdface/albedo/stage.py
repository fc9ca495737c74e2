"""``usdface albedo``: the illumination-corrected albedo map and the specular scale map (paper section 5).

``usdface albedo PHOTOS... --face REST --camera camera.json --lights lights.json --poses head.usda
[--bracket B1.jpg B2.jpg B3.jpg] [--card card.jpg] [--hat hat.json] -o albedo.usda --size 2048``

- ``PHOTOS``: the photographs of the subject on the rotating chair, cross-polarised, the target hat
  worn, the reference sample in view (8-bit JPEG/PNG/TIFF through the camera's response, or linear EXR);
- ``--face``: the rest asset (its stitched skin ``/Face/Skin/Mesh`` with ``primvars:st``, the eyes);
- ``--camera``: the stills camera's calibration (``usdface calibrate`` on its board photographs);
- ``--lights``: the rig (:mod:`usdface.io.lights`): lights in the camera's frame, the reference sample,
  the white card;
- ``--poses``: ``usdface track --fps 0`` on the same photographs (one time code a photograph, named by
  ``usdface:capture:files``; the hat-to-head registration in ``usdface:track:headToHat``);
- ``--bracket``: exposures of one scene for the response (times from EXIF, or ``--bracket-times``);
- ``--card``: the white card's photograph for the flat field.

Writes ``albedo.usda`` (overs on the material stage's ``/Face/Looks/Skin``: the maps bound to the
``UsdPreviewSurface`` and to the ``LafortuneSkin`` shader) and its textures in
``albedo.textures/``: ``albedo.exr`` (linear), ``albedo.png`` (8-bit sRGB, for viewers),
``specular.exr``/``.png``, ``confidence.exr`` (sum of weights, photographs used, filled flag) and,
with ``--tx``, tiled mip-mapped ``albedo.tx``/``specular.tx`` (``maketx``).
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

from usdface.contract import Input, Output, Stage, StageResult, check_power_of_two, param
from usdface.files import USD_SUFFIXES

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".exr")
MAX_SIZE = 16384
#: The reverse map's interleave of light points over 2 x 2 texels (usdface.albedo.reverse.STRIDE, kept here
#: so that the parameters are checked without loading the ray tracer; a test holds the two equal).
LIGHT_RAY_STRIDE = 4


@dataclass
class AlbedoParams:
    """Parameters of the albedo map.

    >>> from usdface.contract import make_params
    >>> make_params(AlbedoParams, {}).shadow_points(), make_params(AlbedoParams, {"texel_samples": 9}).shadow_points()
    (4, 12)
    >>> make_params(AlbedoParams, {"bracket_times": "0.01,0.02"}).times()
    [0.01, 0.02]
    >>> make_params(AlbedoParams, {"size": 1000})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: --size ...
    """

    size: int = param(2048, "texture size, texels per side (a power of two)", units="texels", min=16,
                      max=MAX_SIZE, soft_max=8192)
    texel_samples: int = param(4, "jittered samples per texel over its footprint", min=1, max=64,
                               renamed_from=("samples",))
    light_rays: int = param(4, "points per light each texel's shadow rays test, shared among its samples (a "
                            "multiple of 4; raised to --texel-samples when fewer, with a note)", min=4, max=64)
    merge_offset: float = param(0.2, "merge weight offset c in (cos ti cos te - c)^p", min=0.0, max=0.95,
                                renamed_from=("c",))
    merge_power: float = param(4.0, "merge weight exponent p in (cos ti cos te - c)^p", min=0.0, max=16.0,
                               renamed_from=("p",))
    seed: int = param(0, "seed of the texel jitter", min=0, max=2**32 - 1)
    smoothness: float = param(10.0, "the response curve's smoothness (Debevec-Malik lambda; 40 measured better in "
                              "the mid-tones on the simulator's brackets, 10 in the dark codes of hand-held ones)",
                              min=0.0, min_open=True, max=1e4)
    bracket_times: str = param("", "the bracket's exposure times in seconds, comma-separated, in the order "
                               "given (default: each file's EXIF ExposureTime)", metavar="T1,T2,...")
    tx: bool = param(True, "also write tiled, mip-mapped .tx textures (maketx) for renderers that want them")

    def check(self):
        from usdface.errors import UsdFaceError

        check_power_of_two(self.size, "--size")
        if self.light_rays % LIGHT_RAY_STRIDE:
            lo = self.light_rays // LIGHT_RAY_STRIDE * LIGHT_RAY_STRIDE
            raise UsdFaceError(f"--light-rays {self.light_rays} is not a multiple of {LIGHT_RAY_STRIDE} (the 2 x 2 "
                               f"texel interleave shares them in quarters; use {lo} or {lo + LIGHT_RAY_STRIDE})")
        self.times()

    def shadow_points(self) -> int:
        """The light points a texel's shadow rays test per light: ``light_rays``, at least ``texel_samples`` (each
        sample tests one), rounded up to a multiple of the interleave (:data:`usdface.albedo.reverse.STRIDE`)."""
        n = max(self.light_rays, self.texel_samples)
        return -(-n // LIGHT_RAY_STRIDE) * LIGHT_RAY_STRIDE

    def times(self):
        from usdface.errors import UsdFaceError

        if not self.bracket_times:
            return None
        try:
            t = [float(x) for x in self.bracket_times.split(",")]
        except ValueError:
            raise UsdFaceError(f"--bracket-times {self.bracket_times[:40]!r}: give numbers separated by commas") \
                from None
        if any(not (v > 0 and v < 1e6) for v in t):
            raise UsdFaceError(f"--bracket-times {self.bracket_times[:40]!r}: times must be positive seconds")
        return t


TEXTURES = ("albedo_exr", "albedo_png", "specular_exr", "specular_png", "confidence_exr")


def _products(out, params) -> dict:
    folder = pathlib.Path(out).parent / f"{pathlib.Path(out).stem}.textures"
    p = {k: folder / k.replace("_", ".") for k in TEXTURES}
    if params.tx:
        p["albedo_tx"] = folder / "albedo.tx"
        p["specular_tx"] = folder / "specular.tx"
    return p


# --------------------------------------------------------------------------- reading

def _match_photos(photos, head, poses_path):
    """Each photograph's time code in the pose layer (its ``usdface:capture:files``), by relative path
    suffix or file name, and the photographs the track stage left out (``usdface:capture:untracked``: no
    hat found in them), which are skipped; any other photograph without a time code is an error naming it.
    Returns (time code indices, kept photographs, skipped photographs)."""
    from usdface.errors import UsdFaceError

    files = head.get("files")
    if not files:
        raise UsdFaceError("has no usdface:capture:files (run `usdface track --fps 0` on the photographs)",
                           poses_path)
    if len(files) != len(head["times"]):
        raise UsdFaceError(f"names {len(files)} files for {len(head['times'])} time codes", poses_path)
    untracked = {pathlib.PurePosixPath(f).name for f in head.get("untracked") or ()}
    out, kept, skipped = [], [], []
    for photo in photos:
        p = pathlib.Path(photo).resolve()
        hits = [i for i, f in enumerate(files) if p.as_posix().endswith("/" + pathlib.PurePosixPath(f).as_posix())]
        if not hits:
            hits = [i for i, f in enumerate(files) if pathlib.PurePosixPath(f).name == p.name]
        if not hits and p.name in untracked:
            skipped.append(photo)
            continue
        if len(hits) != 1:
            why = "no time code" if not hits else f"{len(hits)} time codes"
            raise UsdFaceError(f"the pose layer {pathlib.Path(poses_path).name} has {why} for this photograph "
                               f"(it has poses for {', '.join(files[:6])}{' ...' if len(files) > 6 else ''})", photo)
        out.append(hits[0])
        kept.append(photo)
    if not kept:
        raise UsdFaceError("the track stage found the hat in none of the photographs given", poses_path)
    return out, kept, skipped


#: The hat's fabric and plates for the occlusion tests, grown and shrunk (mm): the band's height, its
#: thickness, the strap's width and the plates' margin round their chessboards. The hat as built has a
#: 30 mm band 2 mm thick, a 20 mm strap and a few millimetres of white margin (resources/capture).
HAT_GROWN = dict(band_mm=40.0, thickness_mm=6.0, strap_mm=30.0)
HAT_SHRUNK = dict(band_mm=24.0, thickness_mm=2.0, strap_mm=14.0)


def _hat_mesh(hat, head_to_hat, grown: bool = True):
    """The hat's band, strap and plates in the face frame (None without a registration).

    ``grown``: erring on the large side (the paper's footnote, for the lights; the same holds for the hat):
    the registration is good to a millimetre or two, and a texel that sees a sliver of a white plate or of
    the band's edge is a bright or dark outlier, so the camera's rays meet a hat grown by ~5 mm. Shrunk
    (``grown=False``: the band 3 mm lower and higher, the plates their chessboards alone): what certainly
    shadows, for the lights' "none of it" (:func:`usdface.albedo.reverse.photo_reflectance`)."""
    import numpy as np

    from usdface.geometry.hat import plate_quads, strap_mesh

    to_hats = np.array([t.to_hat for t in hat.targets], np.float64)
    sizes = np.array([t.board.size_mm for t in hat.targets], np.float64)
    if grown:
        bp, bf = strap_mesh(to_hats, sizes, **HAT_GROWN)
        margin = max(0.5 * max(t.board.square_mm for t in hat.targets), 4.0) + 6.0
    else:
        bp, bf = strap_mesh(to_hats, sizes, **HAT_SHRUNK)
        margin = 0.0
    qp, qf = plate_quads(to_hats, sizes, margin_mm=margin)
    pts = np.concatenate([bp, qp])
    faces = np.concatenate([bf, qf + len(bp)])
    hat_to_face = np.linalg.inv(head_to_hat)
    return pts @ hat_to_face[:3, :3].T + hat_to_face[:3, 3], faces


def _check_lights(rig, face_to_cam, lights_path, names):
    """Every light must be on the camera's side of the face: a light behind the face plane (seen from the
    face's centre, more than 90 degrees away from the camera) cannot light what the camera sees."""
    import numpy as np

    from usdface.errors import UsdFaceError

    centres = face_to_cam[:, :3, 3]  # the face frame's origin (between the eyes) in the camera frame
    for light in rig.lights:
        to_light = light.position[None] - centres
        to_cam = -centres
        cos = np.einsum("ij,ij->i", to_light, to_cam) / (np.linalg.norm(to_light, axis=1) * np.linalg.norm(to_cam, axis=1))
        bad = np.flatnonzero(cos <= 0.0)
        if bad.size:
            raise UsdFaceError(f"light {light.name!r} at {np.round(light.position).tolist()} mm (camera frame) is "
                               f"behind the face in {names[bad[0]]} (lights.json is in the camera's frame: "
                               f"+Z points from the camera to the subject)", lights_path)


def _read_bracket(paths, times=None):
    """The bracket's exposures (8-bit, one size) and their times: ``--bracket-times`` as given, else each
    file's EXIF ExposureTime label rounded to the shutter's third stops (a "1/15" label is 2^-4 s)."""
    import numpy as np

    from usdface.albedo.calibrate import shutter_times
    from usdface.errors import UsdFaceError
    from usdface.io.image import read_bracket

    if times is not None and len(times) != len(paths):
        raise UsdFaceError(f"--bracket-times gives {len(times)} times for {len(paths)} bracket exposures", paths[0])
    images, labels = read_bracket(paths, times)
    times = labels if times is not None else shutter_times(labels)
    if len(set(np.round(np.log2(np.asarray(times, np.float64)), 3))) < 2:
        raise UsdFaceError("the bracket's exposures all have the same time: it needs different exposures", paths[0])
    return images, list(np.asarray(times, np.float64))


# --------------------------------------------------------------------------- the stage

def load_inputs(inputs: dict, *, seed: int = 0, bracket_times=None, steps=None, smoothness: float = 10.0) -> dict:
    """Everything the albedo map is made from, read, checked and calibrated (the stage's first half; the
    benchmark and docs/pictures.py call it too).

    ``inputs``: the stage's roles (``photos``, ``face``, ``camera``, ``lights``, ``poses``, ``hat``, and
    optionally ``bracket`` and ``card``); ``bracket_times``: seconds, or None for EXIF; ``steps``:
    :class:`usdface.albedo.reconstruct.Steps`. Returns a dict with ``photos`` (paths), ``camera``,
    ``skipped`` (the photographs the track stage found no hat in, left out), ``rig``, ``face_to_cam`` (N, 4, 4),
    ``skin``, ``occluders`` (points, faces; face frame; the hat grown),
    ``shadow_occluders`` (the same with the hat shrunk: what certainly shadows),
    ``calibration`` (:class:`usdface.albedo.reconstruct.Calibration`), ``images`` (the 8-bit photographs),
    ``linear`` (calibrated, flat-fielded), ``bracket``, ``bracket_times``, ``card``, ``notes`` and
    ``seconds`` (``read``, ``calibrate``)."""
    import time

    import numpy as np

    from usdface.albedo import reconstruct
    from usdface.albedo.reverse import occluder_mesh
    from usdface.errors import UsdFaceError
    from usdface.io import capture as iocap
    from usdface.io import image as ioimage
    from usdface.io.lights import read_lights
    from usdface.usd import capture as usdcap
    from usdface.usd.mesh import read_rest_skin

    steps = steps or reconstruct.Steps()
    t0 = time.perf_counter()
    photos = [pathlib.Path(p) for p in inputs["photos"]]
    camera = iocap.read_camera(inputs["camera"])
    rig = read_lights(inputs["lights"])
    head = usdcap.read_head_motion(inputs["poses"])
    hat = iocap.read_hat(inputs["hat"])
    if len(set(map(str, photos))) != len(photos):
        raise UsdFaceError("is given twice", next(p for p in photos if photos.count(p) > 1))
    index, photos, skipped = _match_photos(photos, head, inputs["poses"])
    names = [p.name for p in photos]
    if head.get("cam_to_world") is None:
        raise UsdFaceError("has no /Capture/Camera (the camera's placement): run `usdface track`", inputs["poses"])
    cam_from_world = np.linalg.inv(head["cam_to_world"])
    face_to_cam = np.stack([cam_from_world @ head["head_to_world"][i] for i in index])
    _check_lights(rig, face_to_cam, inputs["lights"], names)
    for p in photos:  # headers only: a wrong size is reported before anything is decoded
        size = ioimage.photo_size(p)
        if tuple(size) != tuple(camera.image_size):
            raise UsdFaceError(f"is {size[0]} x {size[1]}, but the camera {pathlib.Path(inputs['camera']).name} "
                               f"was calibrated at {camera.image_size[0]} x {camera.image_size[1]}", p)
    notes = []
    if skipped:
        notes.append(f"{len(skipped)} photograph(s) the track stage found no hat in, left out: "
                     f"{', '.join(pathlib.Path(p).name for p in skipped[:8])}{' ...' if len(skipped) > 8 else ''}")
    if head.get("head_to_hat") is None:
        notes.append("the pose layer has no hat-to-head registration: the hat is not masked")
    skin, eyes = read_rest_skin(inputs["face"])
    bracket = times = None
    if inputs.get("bracket"):
        bracket, times = _read_bracket([pathlib.Path(p) for p in inputs["bracket"]], bracket_times)
    card = None
    if inputs.get("card"):
        card = ioimage.read_photo_rgb(inputs["card"])
        if card.shape[1::-1] != tuple(camera.image_size):
            raise UsdFaceError(f"is {card.shape[1]} x {card.shape[0]}, but the camera was calibrated at "
                               f"{camera.image_size[0]} x {camera.image_size[1]}", inputs["card"])
        if rig.card is None:
            raise UsdFaceError("has no white_card (its corners in the camera frame) for the card photograph "
                               f"{pathlib.Path(inputs['card']).name}", inputs["lights"])
    images = [ioimage.read_photo_rgb(p) for p in photos]
    kinds = {img.dtype.kind for img in images}
    if len(kinds) > 1:
        raise UsdFaceError("mixes 8-bit and floating-point photographs; give one kind", photos[0])
    t_read = time.perf_counter() - t0

    cal = reconstruct.calibrate_photos(images, camera, rig, bracket=bracket, bracket_times=times, card=card,
                                       names=[str(p) for p in photos], seed=seed, steps=steps, smoothness=smoothness,
                                       lights_name=inputs["lights"], card_name=inputs.get("card"),
                                       bracket_name=inputs["bracket"][0] if inputs.get("bracket") else None)
    notes += cal.notes
    linear = cal.linear
    t_cal = time.perf_counter() - t0 - t_read
    registered = head.get("head_to_hat") is not None
    hat_mesh = _hat_mesh(hat, head["head_to_hat"]) if registered else None
    occluders = occluder_mesh((skin.points, skin.faces), eyes, hat_mesh)
    shrunk = _hat_mesh(hat, head["head_to_hat"], grown=False) if registered else None
    shadow_occluders = occluder_mesh((skin.points, skin.faces), eyes, shrunk) if registered else occluders
    return {"photos": photos, "skipped": skipped, "camera": camera, "rig": rig, "face_to_cam": face_to_cam,
            "skin": skin,
            "occluders": occluders, "shadow_occluders": shadow_occluders, "calibration": cal, "images": images,
            "linear": linear, "bracket": bracket,
            "bracket_times": times, "card": card, "notes": notes, "seconds": {"read": t_read, "calibrate": t_cal}}


def _run(inputs: dict, output: Output, params: AlbedoParams) -> StageResult:
    import time

    import numpy as np

    from usdface.albedo import reconstruct
    from usdface.errors import UsdFaceError
    from usdface.io import image as ioimage
    from usdface.usd import albedo as usdalbedo
    from usdface.usd import stage as usdstage

    t0 = time.perf_counter()
    data = load_inputs(inputs, seed=params.seed, bracket_times=params.times(), smoothness=params.smoothness)
    photos, cal, notes = data["photos"], data["calibration"], data["notes"]
    if params.shadow_points() != params.light_rays:
        notes.append(f"--light-rays {params.light_rays} raised to {params.shadow_points()}: every one of the "
                     f"--texel-samples {params.texel_samples} tests a light point of its own")
    t_read, t_cal = data["seconds"]["read"], data["seconds"]["calibrate"]
    res = reconstruct.albedo_map(data["linear"], data["face_to_cam"], data["camera"], data["rig"], data["skin"],
                                 data["occluders"], size=params.size, gains=cal.gains, n_samples=params.texel_samples,
                                 light_rays=params.shadow_points(), c=params.merge_offset, p=params.merge_power,
                                 seed=params.seed, shadow_occluders=data["shadow_occluders"])
    t_map = time.perf_counter() - t0 - t_read - t_cal
    if not (res.count > 0).any():
        raise UsdFaceError("no texel of the skin is usable in any photograph (check the poses, the camera and "
                           "the lights: is the face in view and lit?)", photos[0])

    meta = {"content": "usdface albedo (linear sRGB diffuse reflectance, paper section 5.1)"}
    ioimage.write_exr(res.albedo, output.temp("albedo_exr"), metadata=meta, timestamp=False)
    ioimage.write_png(res.albedo, output.temp("albedo_png"), metadata=meta)
    spec3 = res.specular[..., None]
    ioimage.write_exr(spec3, output.temp("specular_exr"), metadata={"content": "usdface specular scale"},
                      timestamp=False)
    # the specular scale is data, not colour: its PNG holds the values themselves (sourceColorSpace raw)
    ioimage.write_png(np.round(np.clip(res.specular, 0, 1) * 255).astype(np.uint8), output.temp("specular_png"))
    conf = np.stack([res.confidence, res.count.astype(np.float32), res.filled.astype(np.float32)], axis=2)
    ioimage.write_exr(conf, output.temp("confidence_exr"), metadata={
        "content": "usdface albedo confidence: R sum of merge weights, G photographs used, B 1 where filled"},
        timestamp=False)
    if params.tx:
        ioimage.make_tx(output.temp("albedo_exr"), output.temp("albedo_tx"))
        ioimage.make_tx(output.temp("specular_exr"), output.temp("specular_tx"))

    stage = usdstage.new_stage()
    folder = f"./{output.path.stem}.textures/"
    textures = {k: folder + output.products[k].name for k in output.products if k != "main"}
    usdalbedo.write_albedo_layer(stage, textures)
    # displayColor's skin variant: the map's colours at the skin's and the proxy's UVs (viewers without materials)
    usdalbedo.write_display_colors(stage, res.albedo, usdalbedo.skin_uv_sets(inputs["face"]))
    chart = res.chart
    seen = res.count[chart]
    metrics = {"photos": len(photos), "photos_left_out": len(data["skipped"]), "size": params.size,
               "texels": int(chart.sum()),
               "seen_by_two_or_more": round(float(np.mean(seen >= 2)), 4),
               "filled": round(float(res.filled[chart].mean()), 4), "rays": int(res.rays),
               "rays_per_texel": round(res.rays / max(int(chart.sum()), 1), 2),
               "light_points": params.shadow_points(),
               "response": ("debevec-malik" if data["bracket"] is not None else "none")
               + (" + grey scale" if cal.grey_scale is not None else ""),
               "flat_field": cal.flat is not None, "gains": np.round(cal.gains, 6).tolist(),
               "albedo_median": np.round(np.median(res.albedo[chart & ~res.filled], axis=0), 4).tolist()}
    output.log(f"albedo: {len(photos)} photographs, {metrics['texels']} texels "
               f"({100 * metrics['seen_by_two_or_more']:.0f} % seen by two or more, "
               f"{100 * metrics['filled']:.1f} % filled), {metrics['rays_per_texel']} rays a texel")
    return StageResult(layer=stage, metrics=metrics, notes=notes,
                       timings={"read_seconds": t_read, "calibrate_seconds": t_cal, "map_seconds": t_map,
                                "texel_samples_per_second": res.samples * len(photos) / max(t_map, 1e-9)},
                       extra={"result": res, "calibration": cal})


ALBEDO = Stage(
    name="albedo", help="the albedo and specular maps from calibrated photographs (albedo layer + textures)",
    description="Calibrates the photographs (Debevec-Malik response from a bracket, flat field from a white card, "
                "the reference sample's gain per photograph), maps every texel of the skin's UV chart into every "
                "photograph (jittered samples, visibility classes with Embree rays to the lights and the camera, "
                "the hat masked), divides radiance by irradiance, merges with the weight (cos ti cos te - c)^p, "
                "fills holes and derives a specular scale map; writes the textures (EXR, sRGB PNG, .tx) and "
                "albedo.usda, which binds them to the skin material's UsdPreviewSurface and LafortuneSkin shader.",
    params=AlbedoParams,
    inputs={"photos": Input("the photographs (cross-polarised, the hat worn, the reference sample in view)",
                            PHOTO_SUFFIXES, many=True, positional=True),
            "face": Input("the rest asset (its stitched, UV-mapped skin; several layers are composed)", USD_SUFFIXES,
                          layers=True),
            "camera": Input("the stills camera's calibration (camera.json)", (".json",)),
            "lights": Input("the rig: lights, reference sample, white card (lights.json)", (".json",)),
            "poses": Input("the head's pose in each photograph (usdface track --fps 0: head.usda)", USD_SUFFIXES),
            "hat": Input("the hat's layout (hat.json) for masking it", (".json",), optional=True,
                         default="resource:capture/hat.json"),
            "bracket": Input("exposures of one scene for the camera's response (EXIF times or --bracket-times)",
                             PHOTO_SUFFIXES, many=True, optional=True),
            "card": Input("the white card's photograph (flat field)", PHOTO_SUFFIXES, optional=True)},
    output="albedo.usda", suffixes=USD_SUFFIXES, run=_run, products=_products)
