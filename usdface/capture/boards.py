"""ChArUco boards with OpenCV: the printable pattern and its detection in photographs.

A :class:`usdface.io.capture.Board` (the ``board.json`` description) becomes an OpenCV
``CharucoBoard`` (:func:`cv_board`), a printable image at an exact scale (:func:`board_image`),
and the ChArUco corners found in a grey photograph (:func:`detect_board`): ArUco markers first
(an ``ArucoDetector`` whose parameters are tuned to the image's size, :func:`detector_parameters`),
then the chessboard corners between them interpolated and refined to sub-pixel accuracy by
OpenCV's ``CharucoDetector`` (local homographies, or an approximate pose when a camera is known).

:func:`layout_agreement` checks that the markers found sit where the board description puts
them (each marker's own homography predicts its neighbours): a ``board.json`` that does not
match the printed board (other squares, the legacy pattern) finds markers but puts them in the
wrong places, and this is how the calibration stage says so in one line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from usdface.io.capture import Board, Camera

#: Dictionaries tried (failure path only) to name the dictionary printed on a board that was not found.
GUESS_DICTIONARIES = ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                      "DICT_APRILTAG_36h11")


def cv_dictionary(name: str):
    """The OpenCV predefined ArUco dictionary ``name`` (e.g. ``DICT_5X5_250``) as a ``cv2.aruco.Dictionary``."""
    import cv2

    code = getattr(cv2.aruco, name, None)
    if not isinstance(code, int):
        raise ValueError(f"unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(code)


def cv_board(board: Board):
    """The ``cv2.aruco.CharucoBoard`` of ``board``: its squares, sizes (mm), marker ids and pattern.

    The board frame is OpenCV's (origin at the chessboard's top-left corner, +X along the
    columns, +Y down the rows); corner ``i``'s object point equals ``board.corners_3d()[i]``.
    """
    import cv2

    b = cv2.aruco.CharucoBoard((int(board.squares[0]), int(board.squares[1])), float(board.square_mm),
                               float(board.marker_mm), cv_dictionary(board.dictionary), board.ids.astype(np.int32))
    b.setLegacyPattern(bool(board.legacy))
    return b


def board_image(board: Board, px_per_mm: float, margin_mm: float | None = None) -> np.ndarray:
    """The printable board: a grey image at exactly ``px_per_mm`` pixels per millimetre.

    The pattern is drawn by OpenCV at an integer number of pixels per square (at least twice the
    output's resolution) and area-averaged down to the output size, so squares whose size in
    output pixels is not an integer keep their exact size (their edges become grey pixels)
    rather than being rounded square by square. The output's size is the board plus margins,
    rounded to whole pixels: the scale is exact to half a pixel over the whole print.

    Parameters
    ----------
    board : the board
    px_per_mm : output resolution (``dpi / 25.4``)
    margin_mm : white border around the chessboard (default: one marker border's worth, at least
        the quiet zone the detector needs: half a square)

    Returns
    -------
    (H, W) uint8 array, 0 black and 255 white; the chessboard's top-left corner lies at
    ``margin_mm * px_per_mm`` pixels (pixel-edge coordinates) from the image's top-left corner.
    """
    import cv2

    if not (px_per_mm > 0 and math.isfinite(px_per_mm)):
        raise ValueError(f"px_per_mm must be positive, got {px_per_mm}")
    margin = 0.5 * board.square_mm if margin_mm is None else float(margin_mm)
    cols, rows = board.squares
    width_mm, height_mm = cols * board.square_mm + 2 * margin, rows * board.square_mm + 2 * margin
    out_w, out_h = max(1, round(width_mm * px_per_mm)), max(1, round(height_mm * px_per_mm))
    cvb = cv_board(board)
    # high resolution: an integer number of pixels per square, >= 2x the output, bounded in memory, and enough
    # for OpenCV to draw a marker's bits and border (markerSize + 2 pixels across the marker)
    bits = cvb.getDictionary().markerSize + 2
    drawable = math.ceil(bits * board.square_mm / board.marker_mm) + 1
    per_square = max(8, drawable, math.ceil(2 * board.square_mm * px_per_mm))
    while per_square > max(8, drawable) and (cols * per_square) * (rows * per_square) > 120e6:
        per_square = max(8, drawable, per_square * 3 // 4)
    hi = cvb.generateImage((cols * per_square, rows * per_square), marginSize=0, borderBits=1)
    hi_per_mm = per_square / board.square_mm
    m = round(margin * hi_per_mm)
    hi = cv2.copyMakeBorder(hi, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
    return cv2.resize(hi, (out_w, out_h), interpolation=cv2.INTER_AREA)


def detector_parameters(image_size: tuple[int, int]):
    """``cv2.aruco.DetectorParameters`` tuned for photographs of ``image_size`` (width, height).

    - Adaptive thresholding over windows from 3 px up to about 1/25 of the image's smaller side
      (OpenCV's default stops at 23 px, too small for the large markers of a board filling a
      24-megapixel frame; more windows cost time, so about six are used).
    - The smallest marker accepted has a perimeter of about 40 px (OpenCV's default, 3 % of the
      image's larger side, drops the small markers of a distant board in a large photograph).
    - Marker corners refined to sub-pixel accuracy (``CORNER_REFINE_SUBPIX``): the ChArUco
      interpolation starts from them.
    """
    import cv2

    w, h = (int(image_size[0]), int(image_size[1]))
    p = cv2.aruco.DetectorParameters()
    win_max = max(23, int(min(w, h) / 25) | 1)
    p.adaptiveThreshWinSizeMin = 3
    p.adaptiveThreshWinSizeMax = win_max
    p.adaptiveThreshWinSizeStep = max(4, (win_max - 3) // 5)
    p.minMarkerPerimeterRate = float(np.clip(40.0 / max(w, h), 0.002, 0.03))
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    p.cornerRefinementMaxIterations = 50
    p.cornerRefinementMinAccuracy = 0.01
    return p


@dataclass
class Detection:
    """What :func:`detect_board_details` found in one image.

    Attributes
    ----------
    ids : (n,) int64 array
        ChArUco corner ids (``board.corners_3d()`` rows), ascending.
    corners : (n, 2) float64 array
        Their pixel positions (OpenCV pixel coordinates, sub-pixel).
    marker_ids : (m,) int64 array
        Ids of every marker of the board's dictionary found (the board's own and others).
    marker_corners : (m, 4, 2) float64 array
        Their corners, clockwise from the top-left of the marker as printed.
    """

    ids: np.ndarray
    corners: np.ndarray
    marker_ids: np.ndarray
    marker_corners: np.ndarray

    def on_board(self, board: Board) -> np.ndarray:
        """(m,) bool array: which markers found are the board's."""
        return (self.marker_ids >= board.first_id) & (self.marker_ids < board.first_id + board.n_markers)


def _detector(board: Board, image_size, camera: Camera | None):
    import cv2

    cb = cv_board(board)
    cp = cv2.aruco.CharucoParameters()
    cp.tryRefineMarkers = True  # look again for the board's missed markers where the found ones put them
    cp.minMarkers = 2  # a corner needs both of its neighbouring markers: no corner from one marker alone
    if camera is not None:
        cp.cameraMatrix = camera.matrix.astype(np.float64)
        cp.distCoeffs = np.asarray(camera.distortion, np.float64).reshape(1, 5)
    return cv2.aruco.CharucoDetector(cb, cp, detector_parameters(image_size), cv2.aruco.RefineParameters())


def detect_board_details(gray: np.ndarray, board: Board, camera: Camera | None = None) -> Detection:
    """The board's ChArUco corners and the ArUco markers found in a grey image.

    Parameters
    ----------
    gray : (H, W) uint8 array
    board : the board printed
    camera : a calibrated camera for ``gray``'s size, optional: then the corners are interpolated
        from an approximate pose of the board (OpenCV's ``approxCalib`` path) instead of local
        homographies, which reaches corners between distant markers in distorted images

    Returns
    -------
    :class:`Detection`
    """
    gray = np.ascontiguousarray(gray)
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise ValueError(f"detect_board needs an (H, W) uint8 image, got {gray.dtype} {gray.shape}")
    h, w = gray.shape
    if camera is not None and tuple(camera.image_size) != (w, h):
        camera = camera.scaled_to(w, h)
    det = _detector(board, (w, h), camera)
    ch_corners, ch_ids, m_corners, m_ids = det.detectBoard(gray)
    if ch_ids is None or len(ch_ids) == 0:
        ids, corners = np.zeros(0, np.int64), np.zeros((0, 2))
    else:
        ids = np.asarray(ch_ids, np.int64).reshape(-1)
        corners = np.asarray(ch_corners, np.float64).reshape(-1, 2)
        order = np.argsort(ids, kind="stable")
        ids, corners = ids[order], corners[order]
    if m_ids is None or len(m_ids) == 0:
        mids, mcorners = np.zeros(0, np.int64), np.zeros((0, 4, 2))
    else:
        mids = np.asarray(m_ids, np.int64).reshape(-1)
        mcorners = np.asarray(m_corners, np.float64).reshape(-1, 4, 2)
    # markers of the dictionary that are not the board's (another board in view) could only be misread
    # corners if fed to the interpolation; OpenCV's board ignores them already. Keep them for diagnostics.
    return Detection(ids, corners, mids, mcorners)


def detect_board(gray: np.ndarray, board: Board, camera: Camera | None = None) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco corners of ``board`` found in one grey image (sub-pixel refined), possibly none.

    Returns
    -------
    ids : (n,) int64 array, ascending corner ids
    corners : (n, 2) float64 array, pixel positions
    """
    d = detect_board_details(gray, board, camera)
    return d.ids, d.corners


def marker_corners_board(board: Board) -> np.ndarray:
    """(n_markers, 4, 2) float array: each marker's corners in the board frame (mm), by marker index."""
    obj = cv_board(board).getObjPoints()
    return np.asarray(obj, np.float64).reshape(-1, 4, 3)[:, :, :2]


def layout_agreement(detection: Detection, board: Board) -> tuple[int, int]:
    """How many neighbouring marker pairs sit where the board's layout puts them.

    Each board marker found gives a homography (board mm -> px) from its own four corners; it
    predicts the centre of every other marker found within two squares of it on the board. A
    prediction agrees when it falls within half a marker side of where that marker was found:
    perspective and lens distortion change little over two squares, while a marker in the wrong
    place (another layout, the legacy pattern, another board with the same ids) misses by a
    square or more.

    Returns
    -------
    (agreeing, pairs) : ints
    """
    import cv2

    sel = detection.on_board(board)
    mids, mc = detection.marker_ids[sel], detection.marker_corners[sel]
    if len(mids) < 2:
        return 0, 0
    ref = marker_corners_board(board)[mids - board.first_id]  # (m, 4, 2) mm
    centres_mm, centres_px = ref.mean(axis=1), mc.mean(axis=1)
    side_px = np.linalg.norm(mc - np.roll(mc, 1, axis=1), axis=2).mean(axis=1)
    d = np.linalg.norm(centres_mm[:, None] - centres_mm[None], axis=2)
    near = (d > 0) & (d <= 2.01 * board.square_mm * math.sqrt(2))
    agree = pairs = 0
    for i in range(len(mids)):  # a loop over markers found (tens), not pixels
        js = np.flatnonzero(near[i])
        if not len(js):
            continue
        H, _ = cv2.findHomography(ref[i], mc[i])
        if H is None:
            continue
        pred = cv2.perspectiveTransform(centres_mm[js][None], H)[0]
        err = np.linalg.norm(pred - centres_px[js], axis=1)
        pairs += len(js)
        agree += int(np.sum(err < 0.5 * side_px[i]))
    return agree, pairs


def guess_dictionary(gray: np.ndarray) -> tuple[str, int] | None:
    """The predefined dictionary family whose markers appear most in ``gray`` (at least 3), or None.

    Used only to explain a failure ("the photographs show DICT_4X4 markers"); tries the 1000-marker
    version of each family, so the name returned says the family, not the size.
    """
    import cv2

    best = None
    params = detector_parameters(gray.shape[::-1])
    for name in GUESS_DICTIONARIES:
        _, ids, _ = cv2.aruco.ArucoDetector(cv_dictionary(name), params).detectMarkers(gray)
        n = 0 if ids is None else len(ids)
        if n >= 3 and (best is None or n > best[1]):
            best = (name, n)
    return best
