"""``usdface basemesh`` and ``usdface subject``: the shipped base mesh and synthetic subjects as stages."""

from __future__ import annotations

from dataclasses import dataclass

from usdface.contract import Input, Output, Stage, StageResult, check_power_of_two, param
from usdface.errors import UsdFaceError
from usdface.files import USD_SUFFIXES



@dataclass
class BaseMeshParams:
    """The base mesh export has no parameters.

    >>> from usdface.contract import make_params
    >>> make_params(BaseMeshParams, {"level": 2})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: ...level...
    """


def _run_basemesh(inputs: dict, output: Output, params: BaseMeshParams) -> StageResult:
    from usdface.usd import basemesh

    face = basemesh.load_base_mesh(inputs["base"])
    stage = basemesh.base_mesh_stage(face)
    metrics = {"vertices": len(face.points), "triangles": len(face.faces), "sharp_edges": len(face.sharp_edges),
               "features": len(face.features), "lip_pairs": len(face.lip_pairs)}
    output.log(f"{metrics['vertices']} vertices, {metrics['triangles']} triangles, {metrics['sharp_edges']} sharp "
               f"edges, {metrics['features']} features, {metrics['lip_pairs']} lip pairs")
    return StageResult(layer=stage, metrics=metrics)


BASEMESH = Stage(
    name="basemesh", help="export the generic base face mesh (or check and re-export another one)",
    params=BaseMeshParams,
    inputs={"base": Input("base mesh layer to read (default: the shipped one)", USD_SUFFIXES,
                          default="resource:base.usda")},
    output="base.usda", suffixes=USD_SUFFIXES, run=_run_basemesh)


@dataclass
class SubjectParams:
    """Parameters of a synthetic subject (the capture simulator).

    >>> from usdface.contract import make_params
    >>> p = make_params(SubjectParams, {"seed": "7"})
    >>> p.seed, p.noise, p.strength
    (7, 0.2, 1.0)
    """

    seed: int = param(0, "identity seed (identity, scan noise, holes and clicking errors follow from it)",
                      min=0, max=2**32 - 1)
    noise: float = param(0.2, "range noise along the scanner's rays (standard deviation)", units="mm", min=0.0,
                         max=10.0)
    strength: float = param(1.0, "scale of the identity (0: the neutral MakeHuman head)", min=0.0, max=3.0)
    click_sigma: float = param(0.8, "landmark clicking error per tangent axis", units="mm", min=0.0, max=10.0)


def _run_subject(inputs: dict, output: Output, params: SubjectParams) -> StageResult:
    from usdface.simulators import scanner, subject

    sim = subject.simulate(params.seed, params.noise, strength=params.strength, click_sigma_mm=params.click_sigma)
    scanner.write_scan(sim["scan"], output.temp("scan"))
    subject.write_landmarks(output.temp("landmarks"), sim["landmarks"])
    stage, metrics = subject.truth_stage(sim["subject"], sim["summary"])
    metrics["target_weights"] = {k: float(v) for k, v in sim["subject"].weights.items()}
    return StageResult(layer=stage, metrics=metrics, extra=sim)


SUBJECT = Stage(
    name="subject", help="a synthetic subject with ground truth: truth.usda, scan.ply, landmarks.json",
    description="Simulates a subject from seeded MakeHuman identity targets, scans it with a cylindrical "
                "range scanner (noise, holes, drop-outs, hair, outliers) and clicks its landmarks with a "
                "human-sized error. The truth layer holds the exact surface, eyes and feature points.",
    params=SubjectParams, inputs={},
    output="truth.usda", suffixes=USD_SUFFIXES, run=_run_subject,
    products=lambda out, params: {"scan": out.with_name("scan.ply"), "landmarks": out.with_name("landmarks.json")})


@dataclass
class CaptureSampleParams:
    """Parameters of a simulated capture session (the capture simulator).

    >>> from usdface.contract import make_params
    >>> p = make_params(CaptureSampleParams, {"frame_count": 60, "stills": 0})
    >>> p.frame_count, p.fps, (p.width, p.height)
    (60, 30.0, (1280, 720))
    >>> make_params(CaptureSampleParams, {"frame_count": 2, "clicks": 3})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: --clicks 3 is more than the video's --frame-count 2: ...
    """

    seed: int = param(0, "session seed (subject, hat placement, camera, motion, light, noise follow from it)",
                      min=0, max=2**32 - 1)
    frame_count: int = param(300, "frames of the hat video", min=1, max=100_000, soft_max=3600,
                             renamed_from=("frames",))
    fps: float = param(30.0, "frame rate of the video", units="Hz", min=1.0, max=240.0)
    width: int = param(1280, "video frame width", units="px", min=64, max=8192, soft_max=4096)
    height: int = param(720, "video frame height", units="px", min=64, max=8192, soft_max=4096)
    board_photos: int = param(16, "photographs of the ChArUco board (resources/capture/board.json) taken with the "
                              "video camera (board/) and, with stills, the stills camera (stills_board/), for "
                              "`usdface calibrate` (0: none)", min=0, max=60)
    stills: int = param(15, "still photographs on the rotating chair (0: none)", min=0, max=60)
    stills_width: int = param(1600, "still photograph width", units="px", min=64, max=8192, soft_max=4096)
    stills_height: int = param(1200, "still photograph height", units="px", min=64, max=8192, soft_max=4096)
    clicks: int = param(1, "frames with clicked landmarks (clicks.json; at most --frame-count)", min=1, max=10)
    occlusions: bool = param(True, "hands passing in front of the hat")
    motion_blur: bool = param(False, "average sub-frame renders over the open shutter")

    def check(self):
        if self.clicks > self.frame_count:
            raise UsdFaceError(f"--clicks {self.clicks} is more than the video's --frame-count {self.frame_count}: "
                               f"landmarks "
                               f"are clicked in frames of the video")


def _capture_products(out, params) -> dict:
    p = {"take": out.with_name("take.mp4"), "clicks": out.with_name("clicks.json"),
         "camera": out.with_name("camera_truth.json"), "hat": out.with_name("hat.json")}
    if params.stills:
        p["stills_truth"] = out.with_name("stills_truth.json")
        p["stills_camera"] = out.with_name("stills_camera_truth.json")
    for k in range(int(params.stills)):
        p[f"still{k:02d}"] = out.parent / "stills" / f"photo_{k:02d}.jpg"
    if params.board_photos:
        p["board"] = out.with_name("board.json")
    for k in range(int(params.board_photos)):
        p[f"board_{k:02d}"] = out.parent / "board" / f"view_{k:02d}.jpg"
    if params.stills:  # the stills camera is another camera: its own board photographs
        for k in range(int(params.board_photos)):
            p[f"stills_board_{k:02d}"] = out.parent / "stills_board" / f"view_{k:02d}.jpg"
    return p


def _write_jpeg(path, img) -> None:
    """A simulated photograph ((H, W) gray or (H, W, 3) RGB uint8) as a quality-95 JPEG."""
    import cv2
    import numpy as np

    ok, buf = cv2.imencode(".jpg", img if img.ndim == 2 else np.ascontiguousarray(img[..., ::-1]),
                           [cv2.IMWRITE_JPEG_QUALITY, 95])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    path.write_bytes(buf.tobytes())


def _run_capture_sample(inputs: dict, output: Output, params: CaptureSampleParams) -> StageResult:
    import numpy as np

    from usdface.io.capture import write_json
    from usdface.simulators import capture

    take = capture.simulate_take(params.seed, params.frame_count, params.fps, (params.width, params.height),
                                 occlusions=params.occlusions, motion_blur=params.motion_blur)
    truth = take["truth"]
    capture.write_take(output.temp("take"), take["frames"], params.fps)
    frames = capture.click_frames(truth, params.clicks)
    clicks = capture.click_features(truth, frames, np.random.default_rng(np.random.SeedSequence([params.seed, 0xC11])))
    write_json(clicks, output.temp("clicks"))
    write_json(truth["camera"].to_dict(), output.temp("camera"))
    write_json(truth["hat"].to_dict(), output.temp("hat"))
    metrics = {"frames": params.frame_count, "occluded_frames": int(truth["occluded"].sum()), "click_frames": frames,
               "clicked_features": [len(f["points"]) for f in clicks["frames"]]}
    if params.stills:
        st = capture.simulate_stills(params.seed, params.stills, (params.stills_width, params.stills_height))
        names = []
        for k, img in enumerate(st["images"]):
            path = output.temp(f"still{k:02d}")
            path.parent.mkdir(parents=True, exist_ok=True)
            _write_jpeg(path, img)
            names.append(f"stills/photo_{k:02d}.jpg")
        write_json(capture.truth_dict(st["truth"], names), output.temp("stills_truth"))
        write_json(st["truth"]["camera"].to_dict(), output.temp("stills_camera"))
        metrics["stills_yaw_deg"] = [round(float(y), 3) for y in st["truth"]["yaw_deg"]]
    if params.board_photos:
        from usdface.files import resource_path
        from usdface.io.capture import read_board
        from usdface.simulators import calibration

        board = read_board(resource_path("capture", "board.json"))
        cameras = [("board", truth["camera"], params.seed)]
        if params.stills:
            cameras.append(("stills_board", st["truth"]["camera"], params.seed + 7919))
        for prefix, camera, seed in cameras:  # the video camera, and the stills camera when there are stills
            photos = calibration.simulate_board_photos(seed, params.board_photos, board=board, camera=camera)
            for k, img in enumerate(photos["images"]):
                path = output.temp(f"{prefix}_{k:02d}")
                path.parent.mkdir(parents=True, exist_ok=True)
                _write_jpeg(path, img)
            metrics[f"{prefix}_photos_without_board"] = int(np.isnan(photos["truth"]["board_to_cam"][:, 0, 0]).sum())
        write_json({"usdface": "board", **board.to_dict()}, output.temp("board"))
    write_json(capture.truth_dict(truth, ["take.mp4"]), output.temp())
    output.log(f"{params.frame_count} frames ({metrics['occluded_frames']} with a hand in view), "
               f"{params.stills} stills, "
               f"clicks in frame(s) {frames}")
    return StageResult(layer=None, metrics=metrics)


CAPTURE_SAMPLE = Stage(
    name="capture-sample", help="a simulated capture session: hat video, stills, clicks, camera and truth JSON",
    description="Renders a seeded subject wearing the target hat (resources/capture/hat.json) with natural head "
                "motion through a seeded camera (lens distortion, blur, noise, JPEG): take.mp4, clicked landmarks "
                "(clicks.json), still photographs on a rotating chair (stills/), the camera and hat, and the "
                "ground truth (head-to-camera per frame, hat-to-head) in the output JSON.",
    params=CaptureSampleParams, inputs={},
    output="capture/truth.json", suffixes=(".json",), run=_run_capture_sample, products=_capture_products)


@dataclass
class MotionSampleParams:
    """Parameters of a simulated facial motion capture (the motion simulator).

    >>> from usdface.contract import make_params
    >>> p = make_params(MotionSampleParams, {"frame_count": "240", "markers": 60})
    >>> p.frame_count, p.markers, p.rate, p.noise
    (240, 60, 60.0, 0.2)
    >>> make_params(MotionSampleParams, {"rate": 0})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: rate must be >= 1...
    """

    seed: int = param(0, "take seed (subject, expression, head motion, marker layout, noise, gaps follow from it)",
                      min=0, max=2**32 - 1)
    frame_count: int = param(600, "frames of the take", min=1, max=1_000_000, soft_max=36_000,
                             renamed_from=("frames",))
    rate: float = param(60.0, "marker sampling rate", units="Hz", min=1.0, max=1000.0, soft_max=240.0)
    markers: int = param(150, "face markers of the dense layout (the 5 stabilising markers come on top)", min=12,
                         max=400, soft_max=200)
    noise: float = param(0.2, "marker position noise per axis (standard deviation)", units="mm", min=0.0, max=5.0)
    gaps: float = param(0.03, "occlusion gaps per marker per second", units="1/s", min=0.0, max=5.0)
    subject: int = param(-1, "subject seed (-1: the take seed)", min=-1, max=2**32 - 1)
    truth_stride: int = param(1, "keep the true surface every this many frames in truth.npz", min=1,
                              max=100_000)
    layout: str = param("dense", "marker layout: dense (--markers spread over the face) or facial (a real "
                        "facial set of 36: brows, forehead, nose, cheeks, lips, chin front, jaw line; none under "
                        "the chin or on the lids)", choices=("dense", "facial"))
    take: str = param("speech", "expressions: speech (speech-like jaw and lips, smiles, brow raises, blinks) or "
                      "strong (jaw open 35 mm, brows up 12-15 mm, cheek puff, nose wrinkle, pucker, smile, "
                      "surprise)", choices=("speech", "strong"))
    styled: bool = param(False, "the subject performs the expressions its own way (per-identity gains, blends "
                         "and a smooth spatial modulation of the targets)")
    jaw: str = param("hinge", "the jaw: hinge (the jawOpen weight turns the mandible about the subject's own "
                     "condyles and glides them, recorded per frame in truth.npz) or target (MakeHuman's jawOpen "
                     "vertex delta, no hinge)", choices=("hinge", "target"))
    units: str = param("mm", "units the C3D file is written in", choices=("mm", "cm", "m"))


def _run_motion_sample(inputs: dict, output: Output, params: MotionSampleParams) -> StageResult:
    import numpy as np

    from usdface.simulators import motion

    sim = motion.simulate_motion(params.seed, params.frame_count, params.rate, n_markers=params.markers,
                                 noise_mm=params.noise, gaps_per_s=params.gaps,
                                 subject_seed=None if params.subject < 0 else params.subject,
                                 truth_stride=params.truth_stride, layout=params.layout, take=params.take,
                                 styled=params.styled, jaw=params.jaw)
    from usdface.io.markers import write_c3d

    write_c3d(output.temp(), sim["names"], sim["markers"], params.rate, units=params.units)
    sim["map"]["units"] = params.units
    motion.write_map(output.temp("map"), sim)
    motion.write_truth(output.temp("truth"), sim)
    gap = sim["gaps"]
    W = sim["weights"]
    metrics = {"frames": params.frame_count, "rate": params.rate, "markers": len(sim["names"]),
               "stabilisers": len(sim["map"]["stabilise"]), "features": sim["map"]["features"],
               "gap_fraction": float(gap.mean()), "blinks": len(sim["events"]["blinks"]),
               "syllables": len(sim["events"].get("syllables", ())), "smiles": len(sim["events"].get("smiles", ())),
               "brow_raises": len(sim["events"].get("brows", ())),
               "expressions": [e[0] for e in sim["events"].get("expressions", ())],
               "subject_seed": int(sim["subject"].seed),
               "truth_vertices": int(len(sim["face_index"])),
               "max_weight": {n: float(W[:, i].max()) for i, n in enumerate(sim["weight_names"]) if W[:, i].any()},
               "head_rotation_max_deg": float(np.degrees(np.arccos(np.clip(
                   (np.einsum("fii->f", sim["head_to_world"][:, :3, :3] @ sim["head_to_world"][0, :3, :3].T) - 1)
                   / 2, -1, 1))).max())}
    if sim["jaw"] is not None:
        jaw = sim["jaw"]
        metrics.update(jaw_open_max_deg=float(np.degrees(jaw["theta"].max())),
                       jaw_glide_max_mm=float(jaw["glide"].max()),
                       chin_drop_max_mm=float(np.linalg.norm(jaw["chin"] - jaw["chin"][0], axis=1).max()))
    what = (f"{metrics['syllables']} syllables, {metrics['blinks']} blinks, {metrics['smiles']} smiles, "
            f"{metrics['brow_raises']} brow raises" if params.take == "speech" else
            f"{', '.join(metrics['expressions']) or 'no expression'}, {metrics['blinks']} blinks")
    output.log(f"{params.frame_count} frames at {params.rate:g} Hz, {metrics['markers']} markers "
               f"({100 * metrics['gap_fraction']:.1f} % gaps), {what}")
    return StageResult(layer=None, metrics=metrics)


MOTION_SAMPLE = Stage(
    name="motion-sample", help="a simulated facial motion capture: markers.c3d, map.json and truth.npz",
    description="A seeded subject (as `usdface subject`) performs a seeded expression sequence from the 52 "
                "ARKit-named Face Units targets (speech-like jaw and lip motion, smiles, brow raises, blinks) "
                "with small natural head motion; markers on the true surface (denser around the mouth and eyes, "
                "one on each mapped feature) and 5 stabilisers on rigid parts are sampled with noise and "
                "occlusion gaps into a C3D file (mm). map.json names the feature and stabilising markers; "
                "truth.npz holds the true face surface per frame, the noise-free markers, the head motion and "
                "the expression weights.",
    params=MotionSampleParams, inputs={},
    output="motion/markers.c3d", suffixes=(".c3d",), run=_run_motion_sample,
    products=lambda out, params: {"map": out.with_name("map.json"), "truth": out.with_name("truth.npz")})


@dataclass
class AlbedoSampleParams:
    """Parameters of a simulated albedo photo session (the photo-capture simulator).

    >>> from usdface.contract import make_params
    >>> [make_params(AlbedoSampleParams, {"photos": n}).clicked() for n in (9, 1)]
    [2, 1]
    >>> make_params(AlbedoSampleParams, {"texture_size": 1000})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: --texture-size ...
    """

    seed: int = param(0, "session seed (true albedo, camera, chair poses, hat placement, lights, response, noise)",
                      min=0, max=2**32 - 1)
    photos: int = param(15, "photographs on the rotating chair", min=1, max=60)
    width: int = param(1600, "photograph width", units="px", min=64, max=8192, soft_max=4096)
    height: int = param(1200, "photograph height", units="px", min=64, max=8192, soft_max=4096)
    texture_size: int = param(1024, "size of the true albedo texture (a power of two)", units="px", min=16,
                              max=16384, soft_max=4096)
    spp: int = param(2, "render samples per pixel and light (Monte Carlo noise stays far below the sensor's)",
                     min=1, max=4096, soft_max=64)
    bracket: int = param(5, "exposures of the response calibration's bracket, two stops apart (0: none)", min=0,
                         max=9)
    board_photos: int = param(14, "photographs of the ChArUco board (resources/capture/board.json) with the same "
                              "camera, for `usdface calibrate` (0: none)", min=0, max=60)
    hat_seat: str = param("hair", "where the target hat sits: on the hair above the hairline, as a photo rig seats it, "
                          "or with its band across the forehead (a hole in every photograph)",
                          choices=("hair", "forehead"))
    clicks: int | None = param(None, "photographs with clicked landmarks (clicks.json; at most --photos; default 2, "
                               "1 with --photos 1)", min=1, max=10)

    def check(self):
        check_power_of_two(self.texture_size, "--texture-size")
        if self.clicks is not None and self.clicks > self.photos:
            raise UsdFaceError(f"--clicks {self.clicks} is more than --photos {self.photos}: landmarks are clicked "
                               f"in the photographs")

    def clicked(self) -> int:
        """How many photographs have clicked landmarks: ``clicks``, by default 2 (1 of a single photograph)."""
        return min(2, self.photos) if self.clicks is None else self.clicks


def _albedo_products(out, params) -> dict:
    p = {f"photo_{k:02d}": out.parent / "photos" / f"photo_{k:02d}.jpg" for k in range(int(params.photos))}
    if params.board_photos:
        p["board"] = out.with_name("board.json")
    for k in range(int(params.board_photos)):
        p[f"board_{k:02d}"] = out.parent / "board" / f"view_{k:02d}.jpg"
    for k in range(int(params.bracket)):
        p[f"bracket_{k}"] = out.parent / "bracket" / f"exposure_{k}.jpg"
    p.update(card=out.with_name("card.jpg"), lights=out.with_name("lights.json"), hat=out.with_name("hat.json"),
             clicks=out.with_name("clicks.json"), camera_truth=out.with_name("camera_truth.json"),
             albedo_truth=out.with_name("truth_albedo.exr"), flat_truth=out.with_name("truth_flat.exr"))
    return p


def _run_albedo_sample(inputs: dict, output: Output, params: AlbedoSampleParams) -> StageResult:
    import types

    import numpy as np

    from usdface.io.capture import write_json
    from usdface.io.image import write_exr, write_jpeg
    from usdface.io.lights import write_lights
    from usdface.simulators import capture, photos

    size = int(params.texture_size)
    photos.skin_arrays(inputs["face"])  # checks the asset (skin, st) before any rendering
    sim = photos.simulate_photos(inputs["face"], params.seed, params.photos, (params.width, params.height),
                                 texture_size=size, spp=params.spp, bracket=params.bracket,
                                 hat_seat=params.hat_seat, log=output.log)
    times = sim["times"]
    names = []
    for k, img in enumerate(sim["photos"]):
        path = output.temp(f"photo_{k:02d}")
        path.parent.mkdir(parents=True, exist_ok=True)
        write_jpeg(img, path, exif={"ExposureTime": times["photo"]})
        names.append(f"photo_{k:02d}.jpg")
    for k, img in enumerate(sim["bracket"]):
        path = output.temp(f"bracket_{k}")
        path.parent.mkdir(parents=True, exist_ok=True)
        write_jpeg(img, path, exif={"ExposureTime": times["bracket"][k]})
    write_jpeg(sim["card"], output.temp("card"), exif={"ExposureTime": times["card"]})
    write_lights(sim["rig"], output.temp("lights"))
    write_json(sim["hat"].to_dict(), output.temp("hat"))
    write_json(sim["camera"].to_dict(), output.temp("camera_truth"))
    write_exr(sim["albedo"], output.temp("albedo_truth"), metadata={"content": "true albedo (linear sRGB reflectance)",
                                                                   "seed": str(params.seed)}, timestamp=False)
    write_exr(np.repeat(sim["flat"][..., None], 3, axis=2), output.temp("flat_truth"),
              metadata={"content": "true flat field (vignetting), 1 at the image centre"}, timestamp=False)
    skin = sim["skin"]
    subject = types.SimpleNamespace(points=skin.points, faces=skin.faces, features=skin.feature_points())
    truth = {"head_to_cam": sim["head_to_cam"], "hat_to_head": sim["hat_to_head"], "hat": sim["hat"],
             "camera": sim["camera"], "subject": subject, "events": [],
             "occluded": np.zeros(len(sim["head_to_cam"]), bool)}
    frames = capture.click_frames(truth, params.clicked())
    clicks = capture.click_features(truth, frames, np.random.default_rng(np.random.SeedSequence([params.seed, 0xC11])))
    for entry in clicks["frames"]:
        entry["file"] = names[entry.pop("frame")]
    write_json(clicks, output.temp("clicks"))
    if params.board_photos:
        from usdface.files import resource_path
        from usdface.io.capture import read_board
        from usdface.simulators import calibration

        board = read_board(resource_path("capture", "board.json"))
        shots = calibration.simulate_board_photos(params.seed + 7919, params.board_photos, board=board,
                                                  camera=sim["camera"])
        for k, img in enumerate(shots["images"]):
            path = output.temp(f"board_{k:02d}")
            path.parent.mkdir(parents=True, exist_ok=True)
            _write_jpeg(path, img)
        write_json({"usdface": "board", **board.to_dict()}, output.temp("board"))
    extra_names = {"photos": [f"photos/{n}" for n in names], "card": "card.jpg",
                   "bracket": [f"bracket/exposure_{k}.jpg" for k in range(len(sim["bracket"]))],
                   "clicked": [entry["file"] for entry in clicks["frames"]]}
    write_json(photos.truth_dict(sim, names, {"paths": extra_names}), output.temp())
    metrics = {"photos": params.photos, "spp": params.spp, "render_seconds": round(sim["render_seconds"], 2),
               "lights": len(sim["lights"]), "exposure_time": times["photo"], "card_exposure_time": times["card"],
               "bracket_times": times["bracket"], "drift": [round(float(d), 5) for d in sim["drift"]],
               "flat_corner": round(float(sim["flat"][0, 0]), 4), "clicked": extra_names["clicked"]}
    output.log(f"{params.photos} photographs ({len(sim['lights'])} lights, {params.spp} spp) rendered in "
               f"{sim['render_seconds']:.1f} s; card, {len(sim['bracket'])} bracket exposures, "
               f"{params.board_photos} board photographs")
    return StageResult(layer=None, metrics=metrics, extra=sim)


ALBEDO_SAMPLE = Stage(
    name="albedo-sample", help="a simulated albedo photo session: photographs, lights.json, card, bracket, truth",
    description="Photographs the rest asset's stitched skin with a seeded true albedo (Lambertian: cross-polarised "
                "light) and its eyes, wearing the target hat on a rotating chair, under 2-3 small sphere lights near "
                "a stationary camera (lens distortion, vignetting, light drift, noise, a non-linear response, 8-bit "
                "JPEG with EXIF ExposureTime), rendered through usdface's Mitsuba adapter with direct lighting. "
                "Also writes the measured lights (lights.json: lights, reference sample, white card), a white-card "
                "photograph, an exposure bracket, board photographs for `usdface calibrate`, the hat, clicked "
                "landmarks, and the ground truth (truth.json, truth_albedo.exr, truth_flat.exr).",
    params=AlbedoSampleParams,
    inputs={"face": Input("the rest asset (needs /Face/Skin/Mesh with primvars:st: the eyes stage's stitched skin)",
                          USD_SUFFIXES, positional=True)},
    output="albedo_sample/truth.json", suffixes=(".json",), run=_run_albedo_sample, products=_albedo_products)
