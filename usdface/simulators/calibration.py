"""Simulated photographs of a ChArUco board: calibration with ground truth.

Each view places the printed board (a sheet of paper with the pattern, on a textured
background) at a known pose in front of a known camera, renders the ideal pinhole image at
``supersample`` times the sensor's resolution through a homography (``cv2.warpPerspective`` of
the printed pattern), lights it unevenly (a gradient and a vignette multiplied in), and hands it
to :func:`usdface.simulators.sensor.photograph` for the lens distortion, blur, noise, response and
JPEG. The hard cases of real photographs are drawn from the seed: boards partly out of frame,
steep angles (up to about 60 degrees), small distant boards, motion blur (3-9 px), one photograph without
a board, and (optionally) an outlier view taken through another lens setting.

The printed pattern is drawn with OpenCV's own ``CharucoBoard.generateImage`` here (the capture
package's :func:`usdface.capture.boards.board_image` is on another floor and is what is being
tested: the simulator does not share its code).
"""

from __future__ import annotations

import math

import numpy as np

from usdface.io.capture import Board, Camera
from usdface.simulators import sensor

#: The default simulated camera's image size (a 1.2-megapixel frame keeps tests fast).
DEFAULT_SIZE = (1280, 960)
#: The board the simulator photographs unless told otherwise (the shipped default board: 260 x 180 mm, on A4).
DEFAULT_BOARD = Board((13, 9), 20.0, 15.0, "DICT_5X5_250")
#: Paper reflectance of the board's white and black, and the sheet's margin around the squares (mm).
PAPER, INK, SHEET_MARGIN_MM = 0.85, 0.04, 12.0


def default_camera(seed: int, size: tuple[int, int] = DEFAULT_SIZE) -> Camera:
    """A plausible camera drawn from ``seed``: 55-70 degree horizontal field of view, the principal
    point up to 3 % of the image off centre, barrel distortion of a normal lens (k1 -0.25..-0.05,
    k2 and k3 small, tangential terms of a slightly decentred lens)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7701]))
    w, h = size
    hfov = math.radians(rng.uniform(55, 70))
    fx = w / 2 / math.tan(hfov / 2)
    fy = fx * rng.uniform(0.998, 1.002)
    cx = (w - 1) / 2 + rng.uniform(-0.03, 0.03) * w
    cy = (h - 1) / 2 + rng.uniform(-0.03, 0.03) * h
    k1 = rng.uniform(-0.25, -0.05)
    dist = np.array([k1, rng.uniform(0.0, 0.12), rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3),
                     rng.uniform(-0.03, 0.03)])
    return Camera((int(w), int(h)), (float(fx), float(fy)), (float(cx), float(cy)), dist)


def _rotation(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, np.float64)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def board_views(seed: int, camera: Camera, board: Board = DEFAULT_BOARD, n_views: int = 16, *,
                hard: bool = True) -> list[dict]:
    """Seeded views of a board: poses and photographic conditions.

    Distances 0.3-1.0 m (most near: ``300 + 700 U^2`` mm), the board's centre anywhere in the
    frame, in-plane rotation of any angle, tilts of 15-50 degrees (55-62 for the steep views).
    With ``hard``: two views partly out of frame, two at 55-62
    degrees, two with motion blur (3-9 px), one without a board (the last), uneven light in all.

    Returns
    -------
    list of dict: ``board_to_cam`` (4, 4) OpenCV camera frame (None: no board in the view),
    ``distance_mm``, ``tilt_deg``, ``kind`` (``normal``, ``partial``, ``steep``, ``blur``,
    ``empty``), ``motion_blur_px``, ``motion_angle``, ``light`` (gradient strength, direction,
    vignette), ``jpeg_quality``, ``gain``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7702]))
    w, h = camera.image_size
    kinds = ["normal"] * n_views
    if hard and n_views >= 8:
        kinds[1] = kinds[5] = "partial"
        kinds[2] = kinds[7] = "steep"
        kinds[3] = kinds[6] = "blur"
        kinds[-1] = "empty"
    K = camera.matrix
    centre_mm = np.array([board.size_mm[0] / 2, board.size_mm[1] / 2, 0.0])
    views = []
    for i, kind in enumerate(kinds):  # a loop over views
        # most views near, as a careful photographer fills the frame (the image's corners must be seen for the
        # distortion there), a few far ones; tilts of 15-50 degrees determine the focal length (Zhang)
        z = 300.0 + 700.0 * rng.uniform() ** 2 if kind != "partial" else rng.uniform(300.0, 550.0)
        tilt = math.radians(rng.uniform(55.0, 62.0) if kind == "steep" else rng.uniform(15.0, 50.0))
        if kind == "partial":  # the board's centre near an edge of the frame: a third or so of it outside
            side = rng.integers(4)
            u = [rng.uniform(-0.02, 0.06) * w, rng.uniform(0.94, 1.02) * w, rng.uniform(0.1, 0.9) * w,
                 rng.uniform(0.1, 0.9) * w][side]
            v = [rng.uniform(0.1, 0.9) * h, rng.uniform(0.1, 0.9) * h, rng.uniform(-0.02, 0.06) * h,
                 rng.uniform(0.94, 1.02) * h][side]
        else:  # anywhere in the frame, so that the image's corners (where distortion is largest) are seen
            u, v = rng.uniform(0.08, 0.92) * w, rng.uniform(0.08, 0.92) * h
        spin = rng.uniform(-math.pi, math.pi)
        axis_angle = rng.uniform(0, 2 * math.pi)
        R = _rotation([math.cos(axis_angle), math.sin(axis_angle), 0.0], tilt) @ _rotation([0, 0, 1], spin)
        c_cam = z * np.linalg.solve(K, [u, v, 1.0])
        t = c_cam - R @ centre_mm
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, t
        views.append({"board_to_cam": None if kind == "empty" else M, "distance_mm": float(z),
                      "tilt_deg": math.degrees(tilt), "kind": kind,
                      "motion_blur_px": float(rng.uniform(3.0, 9.0)) if kind == "blur" else 0.0,
                      "motion_angle": float(rng.uniform(0, 180)),
                      "light": (float(rng.uniform(0.1, 0.7) if hard else 0.0), float(rng.uniform(0, 2 * math.pi)),
                                float(rng.uniform(0.2, 0.5) if hard else 0.0)),
                      "jpeg_quality": int(rng.integers(75, 96)), "gain": float(rng.uniform(0.8, 1.2)),
                      "blur_px": float(rng.uniform(0.4, 0.9))})
    return views


def charuco_image(board: Board, size: tuple[int, int]) -> np.ndarray:
    """OpenCV's drawing of ``board`` (``CharucoBoard.generateImage``, its ids, legacy pattern honoured) filling
    ``size`` (W, H) pixels with no margin: uint8 (H, W), 0 black, 255 white. The simulator's one board
    drawing (board photographs here, the hat's targets in :mod:`usdface.simulators.capture`)."""
    import cv2

    cb = cv2.aruco.CharucoBoard(tuple(int(s) for s in board.squares), float(board.square_mm), float(board.marker_mm),
                                cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary)),
                                np.asarray(board.ids, np.int32))
    cb.setLegacyPattern(bool(board.legacy))
    return cb.generateImage((int(size[0]), int(size[1])), marginSize=0, borderBits=1)


def printed_board(board: Board, px_per_mm: float) -> tuple[np.ndarray, float]:
    """The printed sheet as linear reflectance: (h, w) float32, and its margin (mm) around the squares.

    OpenCV's ``CharucoBoard.generateImage`` at an integer number of pixels per square; the sheet
    adds :data:`SHEET_MARGIN_MM` of paper around it.
    """
    import cv2

    per_square = max(8, int(round(board.square_mm * px_per_mm)))
    cols, rows = board.squares
    img = charuco_image(board, (cols * per_square, rows * per_square))
    m = int(round(SHEET_MARGIN_MM * per_square / board.square_mm))
    img = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
    refl = INK + (PAPER - INK) * (img.astype(np.float32) / 255.0)
    return refl, per_square / board.square_mm


def _background(rng, size: tuple[int, int]) -> np.ndarray:
    """A textured, dim background (a smooth random field): (H, W) float32 reflectance."""
    import cv2

    W, H = size
    coarse = rng.uniform(0.1, 0.45, (max(2, H // 64), max(2, W // 64))).astype(np.float32)
    bg = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0.0, 0.03, (max(2, H // 8), max(2, W // 8))).astype(np.float32)
    return np.clip(bg + cv2.resize(fine, (W, H), interpolation=cv2.INTER_LINEAR), 0.02, 0.9)


def render_view(view: dict, camera: Camera, board: Board, rng: np.random.Generator, supersample: int = 2,
                lens: tuple | None = None) -> np.ndarray:
    """One photograph of ``view`` (:func:`board_views`) through ``camera``: (H, W) uint8.

    ``lens``: the cached ``(K_pinhole, size, maps)`` of :func:`lens_maps` for ``camera``.
    """
    import cv2

    cam = camera
    Kp, (Wp, Hp), maps = lens or lens_maps(camera, supersample)
    img = _background(rng, (Wp, Hp))
    M = view["board_to_cam"]
    if M is not None:
        # the sheet's resolution about matches the pinhole render's at the board's distance (no aliasing
        # in warpPerspective's bilinear lookup, and no wasted memory)
        ppm = min(40.0, max(2.0, 1.5 * Kp[0, 0] / max(M[2, 3], 1.0)))
        sheet, ppm = printed_board(board, ppm)
        mm = SHEET_MARGIN_MM
        T = np.array([[1 / ppm, 0, 0.5 / ppm - mm], [0, 1 / ppm, 0.5 / ppm - mm], [0, 0, 1]])  # sheet px -> board mm
        Hb = Kp @ np.column_stack([M[:3, 0], M[:3, 1], M[:3, 3]]) @ T
        # sheet pixels seen from behind or beyond the camera plane never occur for these poses (tilt < 65 deg)
        # premultiplied by the sheet's coverage (border 0), so the sheet's edge blends into the background
        warped = cv2.warpPerspective(sheet, Hb, (Wp, Hp), flags=cv2.INTER_LINEAR, borderValue=0.0)
        cover = cv2.warpPerspective(np.ones_like(sheet), Hb, (Wp, Hp), flags=cv2.INTER_LINEAR, borderValue=0.0)
        img = img * (1.0 - cover) + warped
    strength, direction, vignette = view["light"]
    xn = ((np.arange(Wp, dtype=np.float32) - Kp[0, 2]) / Kp[0, 0])[None, :]  # broadcast, not (H, W) grids
    yn = ((np.arange(Hp, dtype=np.float32) - Kp[1, 2]) / Kp[1, 1])[:, None]
    grad = 1.0 + strength * (math.cos(direction) * xn + math.sin(direction) * yn)
    light = np.clip(grad, 0.15, None) * (1.0 - vignette * np.clip(xn * xn + yn * yn, 0, 1.5))
    img = img * light.astype(np.float32)
    return sensor.photograph(img, cam, Kp, rng, noise=0.01, jpeg_quality=view["jpeg_quality"],
                             blur_px=view["blur_px"], motion_blur_px=view["motion_blur_px"],
                             motion_angle=view["motion_angle"], gain=view["gain"], maps=maps)


def lens_maps(camera: Camera, supersample: int = 2) -> tuple:
    """``(K_pinhole, (W, H), maps)``: the pinhole render and distortion maps of ``camera`` (computed once per lens)."""
    Kp, size = sensor.pinhole_camera_for(camera, supersample)
    return Kp, size, sensor.distortion_map(camera, Kp, size, supersample=supersample)


def simulate_board_photos(seed: int, n_views: int = 16, *, board: Board = DEFAULT_BOARD,
                          camera: Camera | None = None, hard: bool = True, outlier: bool = False,
                          supersample: int = 2) -> dict:
    """Seeded photographs of a ChArUco board with their ground truth.

    Parameters
    ----------
    seed : int
    n_views : photographs (12-20 for a calibration)
    board : the board printed
    camera : the true camera (default :func:`default_camera` of the seed)
    hard : the hard cases of real photographs (:func:`board_views`)
    outlier : view 4 is taken through another lens setting (focal length 15 % longer, k1 x 0.3):
        calibration should reject it and name it
    supersample : the pinhole render's supersampling

    Returns
    -------
    dict with ``images`` (list of (H, W) uint8), ``names`` (``view00.jpg``, ...), and ``truth``:
    ``camera`` (Camera), ``views`` (list from :func:`board_views`), ``board_to_cam`` ((V, 4, 4),
    NaN for a view without a board), ``outlier`` (index or None)
    """
    camera = camera or default_camera(seed)
    views = board_views(seed, camera, board, n_views, hard=hard)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7703]))
    images = []
    out_index = 4 if outlier and n_views > 5 else None
    lens = lens_maps(camera, supersample)
    for i, view in enumerate(views):  # a loop over views
        if i == out_index:  # the zoom moved: another focal length and distortion for this one photograph
            (fx, fy), d = camera.focal_px, np.array(camera.distortion, np.float64)
            d[0] *= 0.3
            other = Camera(camera.image_size, (fx * 1.15, fy * 1.15), camera.principal_px, d)
            images.append(render_view(view, other, board, rng, supersample))
        else:
            images.append(render_view(view, camera, board, rng, supersample, lens))
    poses = np.stack([v["board_to_cam"] if v["board_to_cam"] is not None else np.full((4, 4), np.nan)
                      for v in views])
    return {"images": images, "names": [f"view{i:02d}.jpg" for i in range(n_views)],
            "truth": {"camera": camera, "views": views, "board_to_cam": poses, "outlier": out_index}}
