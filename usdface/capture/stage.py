"""The capture stages: ``usdface board`` / ``calibrate`` / ``camera`` (above) and ``usdface hat`` / ``track`` (below).

# ---- calibration

``usdface board -o board.png --dpi N`` prints a ChArUco board to scale (the PNG records its dpi)
and writes its description ``board.json`` beside it, so the print and its description travel
together. ``usdface calibrate PHOTOS... --board board.json -o camera.json`` finds the board in
every photograph (:mod:`usdface.capture.boards`) and calibrates the camera (Zhang's method,
:mod:`usdface.capture.calibrate`). ``usdface camera camera.json -o camera.usda`` puts a calibrated
camera into a stage as a ``UsdGeomCamera`` (:mod:`usdface.usd.capture`).
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.errors import UsdFaceError
from usdface.files import USD_SUFFIXES

PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff", ".exr")
DEFAULT_BOARD = "resource:capture/board.json"
DISTORTION_MODELS = {"k1-k2": "k1 k2", "k1-k2-p1-p2": "k1 k2 p1 p2", "k1-k2-p1-p2-k3": "k1 k2 p1 p2 k3"}


# ---- calibration

@dataclass
class BoardParams:
    """Parameters of the printable board.

    >>> from usdface.contract import make_params
    >>> p = make_params(BoardParams, {"dpi": "600"})
    >>> p.dpi, p.margin
    (600.0, 10.0)
    """

    dpi: float = param(300.0, "print resolution (recorded in the PNG, so that it prints to scale)", units="1/inch",
                       min=25.0, max=4800.0, soft_max=1200.0)
    margin: float = param(10.0, "white margin around the chessboard", units="mm", min=0.0, max=200.0)


#: The largest board image written: an A0 poster at 600 dpi is about 0.6e9 pixels; 1e9 bounds the memory (1 GB).
MAX_BOARD_PIXELS = 1e9


def _run_board(inputs: dict, output: Output, params: BoardParams) -> StageResult:
    from usdface.capture import boards
    from usdface.io import capture as iocap
    from usdface.io import image

    board = iocap.read_board(inputs["board"])
    ppm = params.dpi / 25.4
    # a printable board: each marker's bits resolved by the printer, the image a size a printer takes
    bits = boards.cv_board(board).getDictionary().markerSize + 2
    if board.marker_mm * ppm < bits:
        raise UsdFaceError(f"its markers would print {board.marker_mm * ppm:.3g} px wide at {params.dpi:g} dpi; "
                           f"{bits} px at least draw their {bits - 2} x {bits - 2} bits and border (larger squares "
                           f"or a higher --dpi)", inputs["board"])
    cols, rows = board.squares
    w_px = (cols * board.square_mm + 2 * params.margin) * ppm
    h_px = (rows * board.square_mm + 2 * params.margin) * ppm
    if w_px * h_px > MAX_BOARD_PIXELS:
        raise UsdFaceError(f"the board would be {w_px:.3g} x {h_px:.3g} px at {params.dpi:g} dpi, over the "
                           f"{MAX_BOARD_PIXELS:.3g} pixels of a poster-sized print (smaller squares or a lower --dpi)",
                           inputs["board"])
    img = boards.board_image(board, ppm, params.margin)
    image.write_png(img, output.temp(), dpi=params.dpi)
    iocap.write_json({"usdface": "board", **board.to_dict()}, output.temp("description"))
    h, w = img.shape
    metrics = {"squares": list(board.squares), "square_mm": board.square_mm, "marker_mm": board.marker_mm,
               "dictionary": board.dictionary, "dpi": params.dpi, "size_px": [w, h],
               "size_mm": [round(w / ppm, 3), round(h / ppm, 3)], "square_px": round(board.square_mm * ppm, 4)}
    output.log(f"{w} x {h} px = {w / ppm:.1f} x {h / ppm:.1f} mm at {params.dpi:g} dpi; print at 100 % scale and "
               f"check that a square measures {board.square_mm:g} mm")
    return StageResult(metrics=metrics)


BOARD = Stage(
    name="board", help="a printable ChArUco calibration board (PNG to scale) and its board.json",
    params=BoardParams,
    inputs={"board": Input("board description (default: the shipped 13 x 9 board, 20 mm squares)", (".json",),
                           default=DEFAULT_BOARD)},
    output="board.png", suffixes=(".png",), run=_run_board,
    products=lambda out, params: {"description": out.with_suffix(".json")})


@dataclass
class CalibrateParams:
    """Parameters of the camera calibration.

    >>> from usdface.contract import make_params
    >>> p = make_params(CalibrateParams, {"distortion": "k1-k2"})
    >>> p.distortion, p.min_views, p.reject_factor
    ('k1-k2', 4, 3.0)
    """

    distortion: str = param("k1-k2-p1-p2-k3", "distortion coefficients estimated (the others stay 0)",
                            choices=tuple(DISTORTION_MODELS))
    min_corners: int = param(8, "board corners a photograph needs to be used", min=4, max=10000)
    min_views: int = param(4, "usable photographs a calibration needs", min=3, max=1000)
    reject_factor: float = param(3.0, "a view is an outlier above this many times the median view RMS", min=1.5,
                                 max=100.0)
    reject_floor: float = param(0.25, "... and above this RMS", units="px", min=0.0, max=100.0)


def _detect_all(photos, board, log):
    """Per photograph: (size, Detection) in order, reading one at a time (bounded memory)."""
    import time

    from usdface.capture import boards
    from usdface.io import image

    out, seconds = [], 0.0
    for k, path in enumerate(photos):  # a loop over photographs
        gray = image.read_photo_gray(path)
        t0 = time.perf_counter()
        det = boards.detect_board_details(gray, board)
        seconds += time.perf_counter() - t0
        out.append(((gray.shape[1], gray.shape[0]), det, gray if k < 3 else None))
        log(f"{pathlib.Path(path).name}: {len(det.ids)} corners, {len(det.marker_ids)} markers")
    return out, seconds


def _check_board_matches(found, board, board_path, photos):
    """Raise one clear error when board.json cannot be the board photographed; returns per-view layout flags."""
    from usdface.capture import boards
    from usdface.errors import UsdFaceError

    desc = f"{board.squares[0]} x {board.squares[1]} squares, {board.dictionary}, ids {board.first_id}.." \
           f"{board.first_id + board.n_markers - 1}"
    own = [int(det.on_board(board).sum()) for _, det, _ in found]
    if sum(own) == 0:
        foreign = sorted({int(i) for _, det, _ in found for i in det.marker_ids})
        # another dictionary's markers? (a few of them may also decode, wrongly, as this dictionary's)
        guess = None
        for _, det, gray in found:
            if gray is not None and guess is None:
                guess = boards.guess_dictionary(gray)
        family = guess[0].rsplit("_", 1)[0] if guess else None
        if family and not board.dictionary.startswith(family + "_") and guess[1] > max(
                len(det.marker_ids) for _, det, gray in found if gray is not None):
            raise UsdFaceError(f"does not match the photographs: they show {family}_* markers, not "
                               f"{board.dictionary} ({len(photos)} photographs; set 'dictionary')", board_path)
        if foreign:
            raise UsdFaceError(f"does not match the photographs: they show {board.dictionary} markers with ids "
                               f"{foreign[0]}..{foreign[-1]}, not the board's ({desc}; check 'first_id')", board_path)
        raise UsdFaceError(f"no board found in any of the {len(photos)} photographs ({photos[0].name}"
                           f"{', ...' if len(photos) > 1 else ''}): no markers of {desc}", board_path)
    silent = [n >= 4 and len(det.ids) == 0 for (_, det, _), n in zip(found, own)]
    if sum(silent) and not any(len(det.ids) for _, det, _ in found):
        raise UsdFaceError(f"does not match the photographs: its markers are found but no chessboard corners between "
                           f"them ({desc}): the board was printed with{'out' if board.legacy else ''} OpenCV's "
                           f"legacy pattern (set 'legacy': {str(not board.legacy).lower()}) or has other squares",
                           board_path)
    bad = []
    for (_, det, _), n in zip(found, own):  # a loop over views
        agree, pairs = boards.layout_agreement(det, board)
        bad.append(pairs >= 4 and agree < 0.5 * pairs)
    with_pairs = sum(1 for (_, det, _), n in zip(found, own) if n >= 3)
    if with_pairs and sum(bad) >= max(1, (with_pairs + 1) // 2):
        raise UsdFaceError(f"does not match the photographs: their markers are not where {desc} puts them in "
                           f"{sum(bad)} of {with_pairs} photographs (other squares, marker size or the legacy "
                           f"pattern?)", board_path)
    return bad


def _run_calibrate(inputs: dict, output: Output, params: CalibrateParams) -> StageResult:
    from usdface.capture import calibrate as cal
    from usdface.errors import UsdFaceError
    from usdface.io import capture as iocap
    from usdface.io import image

    photos = [pathlib.Path(p) for p in inputs["photos"]]
    board_path = inputs["board"]
    board = iocap.read_board(board_path)
    sizes = [image.photo_size(p) for p in photos]  # every header first: a corrupt file fails before the work
    ref = max(set(sizes), key=lambda s: (sizes.count(s), -sizes.index(s)))  # the commonest, ties: the first
    if sizes.count(ref) < min(len(sizes), params.min_views):
        odd = next(p for p, s in zip(photos, sizes) if s != ref)
        size = sizes[photos.index(odd)]
        raise UsdFaceError(f"is {size[0]} x {size[1]}, but {photos[sizes.index(ref)].name} is {ref[0]} x {ref[1]}: "
                           f"one calibration holds for one image size and orientation, and only "
                           f"{sizes.count(ref)} of {len(photos)} photographs share one (at least "
                           f"{params.min_views} needed)", odd)
    found, seconds = _detect_all(photos, board, output.log)
    bad = _check_board_matches(found, board, board_path, photos)
    detections, names, notes = [], [], []
    for p, size, (_, det, _), wrong in zip(photos, sizes, found, bad):  # a loop over photographs
        ids, corners = det.ids, det.corners
        if size != ref:
            notes.append(f"skipped {p.name}: it is {size[0]} x {size[1]}, the others {ref[0]} x {ref[1]} (one "
                         f"calibration holds for one image size and orientation)")
            ids, corners = ids[:0], corners[:0]
        elif wrong:
            notes.append(f"skipped {p.name}: its markers are not where the board's layout puts them")
            ids, corners = ids[:0], corners[:0]
        detections.append((ids, corners))
        names.append(p.name)
    camera, info = cal.calibrate_info(detections, board, ref, names, board_path=board_path,
                                      min_corners=params.min_corners, min_views=params.min_views,
                                      model=DISTORTION_MODELS[params.distortion], reject_factor=params.reject_factor,
                                      reject_floor_px=params.reject_floor)
    camera.notes = notes + camera.notes
    d = camera.to_dict()
    d["std"] = info["std"]
    d["board"] = board.to_dict()
    iocap.write_json(d, output.temp())
    (fx, fy), (cx, cy) = camera.focal_px, camera.principal_px
    metrics = {"rms_px": round(camera.rms_px, 6), "fx": round(fx, 6), "fy": round(fy, 6), "cx": round(cx, 6),
               "cy": round(cy, 6), "distortion": [round(float(v), 8) for v in camera.distortion],
               "image_size": list(ref), "views": len(photos), "views_used": info["used"],
               "views_rejected": info["rejected"], "views_skipped": len(photos) - info["used"] - info["rejected"],
               "std": {k: round(v, 6) for k, v in info["std"].items()}}
    output.log(f"fx {fx:.2f} fy {fy:.2f} cx {cx:.2f} cy {cy:.2f} px, RMS {camera.rms_px:.3f} px from "
               f"{info['used']} of {len(photos)} photographs")
    return StageResult(metrics=metrics, notes=[n for n in camera.notes if not n.startswith("1-sigma")],
                       timings={"detect_seconds_per_photo": seconds / max(1, len(photos))}, extra={"camera": camera})


CALIBRATE = Stage(
    name="calibrate", help="calibrate a camera from photographs of a ChArUco board (intrinsics and lens distortion)",
    params=CalibrateParams,
    inputs={"photos": Input("photographs of the board (JPEG, PNG, TIFF, EXR)", PHOTO_SUFFIXES, many=True, distinct=True,
                            positional=True),
            "board": Input("the board photographed (default: the shipped board)", (".json",), default=DEFAULT_BOARD)},
    output="camera.json", suffixes=(".json",), run=_run_calibrate)


@dataclass
class CameraParams:
    """Parameters of the camera layer.

    >>> from usdface.contract import make_params
    >>> make_params(CameraParams, {"near": 100, "far": 50})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: far (50) must be larger than near (100)
    """

    near: float = param(10.0, "near clipping distance", units="mm", min=0.0, min_open=True, max=1e6)
    far: float = param(1.0e5, "far clipping distance", units="mm", min=0.0, min_open=True, max=1e9)

    def check(self):
        if self.far <= self.near:
            from usdface.errors import UsdFaceError

            raise UsdFaceError(f"far ({self.far:g}) must be larger than near ({self.near:g})")


def _run_camera(inputs: dict, output: Output, params: CameraParams) -> StageResult:
    from usdface.io import capture as iocap
    from usdface.usd import capture as usdcap
    from usdface.usd import stage as usdstage

    camera = iocap.read_camera(inputs["camera"])
    stage = usdstage.new_stage()
    usdcap.write_camera(stage, "/Capture/Camera", camera, None, near=params.near, far=params.far)
    attrs = usdcap.camera_attributes(camera)
    return StageResult(layer=stage, metrics={k: round(v, 6) for k, v in attrs.items()})


CAMERA = Stage(
    name="camera", help="a calibrated camera.json as a UsdGeomCamera layer (/Capture/Camera; distortion stays in the "
                        "JSON)",
    params=CameraParams, inputs={"camera": Input("calibrated camera (camera.json)", (".json",), positional=True)},
    output="camera.usda", suffixes=USD_SUFFIXES, run=_run_camera)


# ---- tracking

#: The default hat's targets (the hat stage's products, one PNG each).
HAT_TARGETS = ("front", "front_left", "left", "right", "front_right", "top")


@dataclass
class HatParams:
    """Parameters of the printable target hat.

    >>> from usdface.contract import make_params
    >>> p = make_params(HatParams, {"top": False})  # usdface hat --no-top
    >>> p.dpi, p.top, p.front_sides
    (300, False, True)
    """

    dpi: int = param(300, "print resolution of the target images (rounded to a whole number of pixels a "
                     "square; the PNGs say the exact value)", units="1/inch", min=72, max=2400, soft_max=1200)
    top: bool = param(True, "a target on the strap over the crown")
    front_sides: bool = param(True, "targets between the front and the sides (front-left, front-right)")


def _hat_names(params) -> list[str]:
    return [n for n in HAT_TARGETS
            if (params.front_sides or not n.startswith("front_")) and (params.top or n != "top")]


def _hat_products(out: pathlib.Path, params) -> dict:
    return {name: out.with_name(f"{name}.png") for name in _hat_names(params)}


def png_bytes(img, dpi: float) -> bytes:
    """A gray uint8 (H, W) image as PNG bytes (OpenCV's encoder) with a ``pHYs`` chunk saying ``dpi``.

    (OpenCV writes no resolution; the chunk goes right after IHDR, as the PNG specification asks.
    OpenImageIO's writer crashed intermittently in a process that had run OpenCV's ArUco code.)
    """
    import struct
    import zlib

    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    data = buf.tobytes()
    ppm = int(round(dpi / 0.0254))  # pixels per metre
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_ihdr = 8 + 8 + 13 + 4  # signature, IHDR length + type, its data, its CRC
    return data[:end_ihdr] + chunk + data[end_ihdr:]


def _run_hat(inputs: dict, output: Output, params: HatParams) -> StageResult:
    from usdface.capture import hat as hatmod
    from usdface.io.capture import write_json

    hat = hatmod.default_hat(top=params.top, front_sides=params.front_sides)
    write_json(hat.to_dict(), output.temp())
    # a whole number of pixels a square (OpenCV draws the board on its pixel grid), so the resolution
    # written into the PNGs is the one that prints the squares at exactly their size
    square = hat.targets[0].board.square_mm
    ppm = max(1, round(square * params.dpi / 25.4)) / square
    dpi = ppm * 25.4
    sizes = {}
    for name, img in hatmod.target_images(hat, ppm).items():
        output.temp(name).write_bytes(png_bytes(img, dpi))
        sizes[name] = [round(img.shape[1] / ppm, 3), round(img.shape[0] / ppm, 3)]
    output.log(f"hat: {len(hat.targets)} targets ({', '.join(t.name for t in hat.targets)}), "
               f"{hat.offsets[-1]} corners; print the PNGs at {dpi:.2f} dpi (actual size, no scaling: "
               f"{square:g} mm squares), mount them flat")
    return StageResult(metrics={"targets": len(hat.targets), "corners": int(hat.offsets[-1]),
                                "dictionary": hat.dictionary, "printed_size_mm": sizes, "dpi": round(dpi, 4)})


HAT = Stage(
    name="hat", help="the target hat: hat.json and one printable ChArUco target per plate",
    description="Writes hat.json (the default hat: ChArUco plates on an elliptic head band, front, sides, "
                "front-left/right and top, DICT_4X4_250, 18 mm squares) and one PNG per target beside it, to "
                "scale at --dpi (each with a white margin of half a square).",
    params=HatParams, inputs={}, output="hat.json", suffixes=(".json",), run=_run_hat, products=_hat_products,
    validate_layer=False)


@dataclass
class TrackParams:
    """Parameters of head tracking.

    >>> from usdface.contract import make_params
    >>> p = make_params(TrackParams, {"fps": 0})  # stills: no smoothing between photographs
    >>> p.fps, p.smooth, p.sigma
    (0.0, 'gaussian', 1.5)
    """

    fps: float = param(30.0, "frame rate of an image sequence (0: the images are independent stills, one pose "
                       "each); a video keeps its own rate", units="1/s", min=0.0, max=1000.0)
    smooth: str = param("gaussian", "zero-phase smoothing over the take (gaussian: local quadratic, measured "
                        "best; rts: Kalman smoother; none)", choices=("gaussian", "rts", "none"))
    sigma: float = param(1.5, "Gaussian smoothing sigma", units="frames", min=0.3, max=30.0)
    min_corners: int = param(8, "fewest ChArUco corners for a frame's pose", min=4, max=10000)
    max_rms: float = param(2.0, "largest reprojection RMS of a frame's pose", units="px", min=0.05, max=100.0)
    outlier: float = param(3.0, "corners reprojecting farther off are dropped", units="px", min=0.2, max=100.0)
    workers: int = param(2, "detection threads", min=1, max=64)


def _frame_index(key, src, source):
    from usdface.errors import UsdFaceError

    kind, value = key
    if kind == "frame":
        return int(value)
    from usdface.io.video import frame_index

    k = None if src.names is None else frame_index(value, src.names, src.paths)
    if k is None:
        raise UsdFaceError(f"names file {value!r}, which is not {'one' if src.names else 'any'} of the tracked "
                           f"images{' (a video has frame numbers: give frame)' if src.names is None else ''}", source)
    return k


def _check_frames(inputs: dict, src, camera, clicks, pose, stills: bool) -> None:
    """Before the tracking: the frames at the calibrated size, each still a different photograph, every click
    inside its frame and every frame a click or the head pose names inside the take."""
    import numpy as np

    from usdface.errors import UsdFaceError

    if tuple(src.size) != tuple(camera.image_size):
        raise UsdFaceError(f"frames are {src.size[0]} x {src.size[1]}, but the camera was calibrated at "
                           f"{camera.image_size[0]} x {camera.image_size[1]} (calibrate at this size)",
                           src.paths[0])
    if stills and len(src.paths) > 1:  # the same photograph twice would count as two views of the head
        from usdface.files import file_sha256

        first: dict[str, pathlib.Path] = {}
        for p in src.paths:
            digest = file_sha256(p)
            if first.setdefault(digest, p) is not p:
                raise UsdFaceError(f"holds the same bytes as {pathlib.Path(first[digest]).name}: each still must be a "
                                   f"different photograph", p)
    w, h = camera.image_size
    for c in clicks or []:  # a click is a pixel of the frame it names: one far outside is a wrong file or units
        out = np.flatnonzero(~((c["uv"][:, 0] >= -0.5) & (c["uv"][:, 0] <= w - 0.5)
                               & (c["uv"][:, 1] >= -0.5) & (c["uv"][:, 1] <= h - 0.5)))
        if len(out):
            name, (u, v) = c["names"][out[0]], c["uv"][out[0]]
            raise UsdFaceError(f"the click of {name!r} at ({u:g}, {v:g}) px is outside the {w} x {h} frame "
                               f"({len(out)} such clicks in that frame)", inputs["clicks"])
    keys = [(c["key"], inputs["clicks"]) for c in clicks] if clicks else []
    if pose is not None:
        keys.append((pose["key"], inputs["head_pose"]))
    for key, source in keys:
        k = _frame_index(key, src, source)
        if src.count is not None and not 0 <= k < src.count:
            raise UsdFaceError(f"names frame {k}, but the take has {src.count} frames", source)


def _register_head(inputs: dict, raw, H, src, clicks, pose, feature_points, camera, notes: list):
    """The hat-to-head registration and the reference frame (world = the head frame there): from the clicked
    landmarks (the frames with a hat pose), from a known head pose, else the identity (the hat's own motion).
    Returns (head_to_hat (4, 4), the reference frame's index, the registration's figures)."""
    import numpy as np

    from usdface.capture import register
    from usdface.errors import UsdFaceError

    if clicks is not None:
        obs, used, lost = [], [], []
        for c in clicks:
            k = _frame_index(c["key"], src, inputs["clicks"])
            if k >= len(raw) or not raw.valid[k]:
                lost.append(f"{k} ({c['key'][1]})" if c["key"][0] == "file" else str(k))
                continue
            obs.append((H[k], c["names"], c["uv"]))
            used.append(k)
        if not obs:
            raise UsdFaceError(f"no clicked frame has a hat pose to register the clicks in (frames {', '.join(lost)}): "
                               f"click frames where the hat is in view", inputs["clicks"])
        if lost:
            notes.append(f"clicked frame(s) {', '.join(lost)} have no hat pose: registered from the other "
                         f"{len(obs)}")
        reg = register.head_to_hat_from_clicks(obs, feature_points, camera, source=inputs["clicks"])
        return reg.head_to_hat, used[0], {"method": "clicks", "frames": len(obs), "points": reg.n_points,
                                          "rms_px": reg.rms_px}
    if pose is not None:
        ref = _frame_index(pose["key"], src, inputs["head_pose"])
        if ref >= len(raw) or not raw.valid[ref]:
            raise UsdFaceError(f"frame {ref} has no hat pose to register the head pose in", inputs["head_pose"])
        return register.head_to_hat_from_pose(pose["head_to_camera"], H[ref]), ref, {"method": "head pose"}
    notes.append("no --clicks or --head-pose: the hat's motion is written (head-to-hat = identity)")
    return np.eye(4), int(np.flatnonzero(raw.valid)[0]), {"method": "none"}


def _face_name(face) -> str:
    """The rest face input as a message names it: the file's name, or its layers' names (``a.usda + b.usdc``)."""
    faces = face if isinstance(face, list) else [face]
    return " + ".join(pathlib.Path(f).name for f in faces)


def _run_track(inputs: dict, output: Output, params: TrackParams) -> StageResult:
    import time

    import numpy as np

    from usdface.capture import smooth, track
    from usdface.errors import UsdFaceError
    from usdface.io import capture as iocap
    from usdface.io import video
    from usdface.usd import capture as usdcap
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    t0 = time.perf_counter()
    camera = iocap.read_camera(inputs["camera"])
    hat = iocap.read_hat(inputs["hat"])
    clicks = iocap.read_clicks(inputs["clicks"]) if inputs.get("clicks") else None
    pose = iocap.read_head_pose(inputs["head_pose"]) if inputs.get("head_pose") else None
    if clicks is not None and pose is not None:
        raise UsdFaceError("give --clicks or --head-pose, not both", inputs["head_pose"])
    if clicks is not None and not inputs.get("face"):
        raise UsdFaceError("clicked landmarks need --face (the rest asset whose features they name)", inputs["clicks"])
    feature_points = restface.render_feature_points(inputs["face"], output.path) if inputs.get("face") else None
    for c in clicks or []:  # before the tracking: a misnamed landmark is the user's to fix first
        missing = [n for n in c["names"] if n not in feature_points]
        if missing:
            raise UsdFaceError(f"clicked landmark {missing[0]!r} is not a feature of the face "
                               f"{_face_name(inputs['face'])} "
                               f"(known: {', '.join(sorted(feature_points)[:6])}...)",
                               inputs["clicks"])
    src = video.open_frames(inputs["footage"], params.fps)
    stills = not src.is_video and params.fps == 0
    _check_frames(inputs, src, camera, clicks, pose, stills)
    raw = track.track_frames(iter(src), hat, camera, min_corners=params.min_corners, outlier_px=params.outlier,
                             max_rms_px=params.max_rms, fps=0.0 if stills else src.fps, names=src.names,
                             workers=params.workers, total=src.count, use_guess=not stills)
    t_track = time.perf_counter() - t0
    first = src.paths[0]
    if not raw.valid.any():
        raise UsdFaceError(f"no hat targets found in any of {len(raw)} frames (is this the hat of the hat JSON, "
                           f"{pathlib.Path(inputs['hat']).name}?)", first)
    notes = []
    if stills:
        keep = np.flatnonzero(raw.valid)
        lost = [src.names[i] for i in np.flatnonzero(~raw.valid)]
        if lost:
            notes.append(f"no hat pose in {len(lost)} photograph(s), left out: {', '.join(lost[:8])}"
                         + (" ..." if len(lost) > 8 else ""))
        tr = raw
    else:
        keep = np.arange(len(raw))
        tr = smooth.smooth_track(raw, params.smooth, sigma_frames=params.sigma, source=first)
        n_interp = int(tr.interpolated.sum())
        if n_interp:
            notes.append(f"{n_interp} of {len(tr)} frames had no hat pose and are interpolated (flagged "
                         f"usdface:track:interpolated)")
    H = tr.matrices()  # hat -> camera
    head_to_hat, ref, registration = _register_head(inputs, raw, H, src, clicks, pose, feature_points, camera, notes)
    head_to_cam = H @ head_to_hat
    cam_to_world = np.linalg.inv(head_to_cam[ref])
    head_to_world = cam_to_world[None] @ head_to_cam
    stage = usdstage.new_stage()  # the head layer: world = the head frame at the reference frame
    quality = {"corners": tr.n_corners[keep], "rms_px": tr.rms_px[keep], "interpolated": tr.interpolated[keep]}
    usdcap.write_head_motion(stage, np.arange(len(keep), dtype=np.float64), head_to_world[keep], quality,
                             0.0 if stills else src.fps,
                             files=[src.names[i] for i in keep] if src.names is not None else None,
                             camera=camera, cam_to_world=cam_to_world,
                             head_to_hat=None if registration["method"] == "none" else head_to_hat,
                             untracked=lost if stills and src.names is not None else None)
    v = raw.valid
    metrics = {"frames": int(len(raw)), "tracked": int(v.sum()), "fps": 0.0 if stills else float(src.fps),
               "stills": bool(stills), "smoothing": "none" if stills else params.smooth,
               "corners_median": float(np.median(raw.n_corners[v])), "rms_px_median": float(np.nanmedian(raw.rms_px)),
               "reference_frame": int(ref), "registration": registration,
               "head_to_hat": np.round(head_to_hat, 9).tolist()}
    output.log(f"track: {metrics['tracked']} of {metrics['frames']} frames tracked, median "
               f"{metrics['corners_median']:.0f} corners, {metrics['rms_px_median']:.2f} px RMS; registration: "
               f"{registration['method']}")
    return StageResult(layer=stage, metrics=metrics, notes=notes,
                       timings={"track_seconds": t_track, "frames_per_second": len(raw) / max(t_track, 1e-9)},
                       extra={"raw": raw, "track": tr, "head_to_hat": head_to_hat, "head_to_cam": head_to_cam})


TRACK = Stage(
    name="track", help="the head's rigid motion from video or photographs of the target hat (head-motion layer)",
    description="Detects the hat's ChArUco targets in every frame, estimates the hat's pose (one PnP over every "
                "visible corner, LM refinement), smooths the take without lag, registers the head to the hat "
                "(clicked landmarks against the rest asset's features, or a known head pose) and writes "
                "/Face's time-sampled translate + orient with per-frame quality, and the calibrated camera at "
                "/Capture/Camera. --fps 0: independent stills, one pose per photograph.",
    params=TrackParams,
    # footage, not frames: --frames A:B is a range everywhere else
    inputs={"footage": Input("a video file, or image files (a sequence, or stills with --fps 0)",
                             (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".mts", ".png",
                              ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".bmp"), many=True, positional=True,
                             renamed_from=("frames",)),
            "camera": Input("the calibrated camera (camera.json)", (".json",)),
            "hat": Input("the hat's layout (hat.json)", (".json",)),
            "face": Input("the rest asset (geometry + eyes, one file or several layers; never a root that "
                          "includes this output)", USD_SUFFIXES, optional=True, layers=True),
            "clicks": Input("face landmarks clicked in frames (clicks.json)", (".json",), optional=True),
            "head_pose": Input("the head's known pose in one frame (pose.json)", (".json",), optional=True)},
    output="head.usda", suffixes=USD_SUFFIXES, run=_run_track)
