"""The capture stage's small JSON files: ChArUco boards, calibrated cameras and target hats.

All three are plain JSON so that a rig can be described by hand; lengths are millimetres and
pixels, angles never appear (poses are rotation matrices). The readers check every field and
name the file and the field in their errors; the writers are atomic.

``board.json`` (one ChArUco board)::

    {"usdface": "board", "squares": [7, 5], "square_mm": 30.0, "marker_mm": 22.0,
     "dictionary": "DICT_5X5_250", "first_id": 0, "legacy": false}

``squares`` is (columns, rows) of chessboard squares. The board frame is OpenCV's: origin at the
printed board's top-left corner, +X along the columns, +Y down the rows, +Z into the board (the
printed face looks along -Z). ``legacy`` selects OpenCV's pre-4.6 pattern for boards with an even
number of rows (calib.io and older OpenCV print it); a mismatch finds markers but no corners.

``camera.json`` (a calibrated pinhole camera with Brown-Conrady distortion, OpenCV's model)::

    {"usdface": "camera", "image_size": [W, H], "focal_px": [fx, fy], "principal_px": [cx, cy],
     "distortion": {"k1": .., "k2": .., "p1": .., "p2": .., "k3": ..},
     "rms_px": .., "views": [...], "notes": [...]}

Pixel coordinates are OpenCV's: the centre of the top-left pixel is (0, 0), +x right, +y down.
The camera frame is OpenCV's (+X right, +Y down, +Z forward); USD's camera frame is
``diag(1, -1, -1)`` of it.

``hat.json`` (a rigid set of ChArUco targets)::

    {"usdface": "hat", "dictionary": "DICT_4X4_250",
     "targets": [{"name": "front", "board": {board fields, without "usdface"},
                  "to_hat": [[r00, r01, r02, tx], [..], [..], [0, 0, 0, 1]]}, ...]}

``to_hat`` maps the target's board frame to the hat frame (millimetres). Every target uses the
hat's dictionary and its own range of marker ids; ids may not overlap and names are unique.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError
from usdface.files import atomic_path
from usdface.io.common import entry_name, read_json

#: OpenCV's predefined ArUco dictionaries and how many markers each holds.
DICTIONARIES = {f"DICT_{b}X{b}_{n}": n for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)}
DICTIONARIES.update({"DICT_ARUCO_ORIGINAL": 1024, "DICT_APRILTAG_16h5": 30, "DICT_APRILTAG_25h9": 35,
                     "DICT_APRILTAG_36h10": 2320, "DICT_APRILTAG_36h11": 587, "DICT_ARUCO_MIP_36h12": 250})

#: The largest image side a camera description may give, pixels.
MAX_IMAGE_SIDE = 100_000

#: The range of a board's square size, millimetres: a tenth of a millimetre (a microscope target) to ten metres.
SQUARE_MM = (0.1, 10_000.0)

#: Largest JSON file read (these files are a few kilobytes).
MAX_JSON_BYTES = 16 * 1024 * 1024
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3")


# --------------------------------------------------------------------------- data

@dataclass(frozen=True)
class Board:
    """A ChArUco board: a chessboard with ArUco markers in its white squares.

    Attributes
    ----------
    squares : (int, int)
        Columns and rows of chessboard squares (each at least 2).
    square_mm, marker_mm : float
        Side of a square and of a marker (``marker_mm < square_mm``).
    dictionary : str
        An OpenCV predefined dictionary name (:data:`DICTIONARIES`).
    first_id : int
        Id of the board's first marker; its markers are ``first_id .. first_id + n_markers - 1``.
    legacy : bool
        OpenCV's pre-4.6 pattern (matters for an even number of rows only).
    """

    squares: tuple[int, int]
    square_mm: float
    marker_mm: float
    dictionary: str = "DICT_5X5_250"
    first_id: int = 0
    legacy: bool = False

    @property
    def n_markers(self) -> int:
        """Markers on the board (one per white square)."""
        return (self.squares[0] * self.squares[1]) // 2

    @property
    def n_corners(self) -> int:
        """Inner chessboard corners, the points calibration and tracking use."""
        return (self.squares[0] - 1) * (self.squares[1] - 1)

    @property
    def size_mm(self) -> tuple[float, float]:
        """Width and height of the chessboard (without margin)."""
        return self.squares[0] * self.square_mm, self.squares[1] * self.square_mm

    @property
    def ids(self) -> np.ndarray:
        """(n_markers,) int array: the board's marker ids."""
        return np.arange(self.first_id, self.first_id + self.n_markers, dtype=np.int32)

    def corners_3d(self) -> np.ndarray:
        """(n_corners, 3) float array: the inner corners in the board frame, mm, by corner id.

        Corner ``i`` is at column ``i % (cols - 1)``, row ``i // (cols - 1)``, one square in from
        the top-left corner (OpenCV's ``getChessboardCorners`` order).
        """
        cols, rows = self.squares
        i = np.arange(self.n_corners)
        return np.stack([(i % (cols - 1) + 1) * self.square_mm, (i // (cols - 1) + 1) * self.square_mm,
                         np.zeros(self.n_corners)], axis=1)

    def to_dict(self) -> dict:
        return {"squares": [int(self.squares[0]), int(self.squares[1])], "square_mm": float(self.square_mm),
                "marker_mm": float(self.marker_mm), "dictionary": self.dictionary, "first_id": int(self.first_id),
                "legacy": bool(self.legacy)}


@dataclass
class Camera:
    """A calibrated camera: pinhole intrinsics and OpenCV's five-coefficient distortion.

    Attributes
    ----------
    image_size : (int, int)
        Width and height in pixels of the images it was calibrated on.
    focal_px : (float, float)
        fx, fy.
    principal_px : (float, float)
        cx, cy (OpenCV's pixel coordinates: the top-left pixel's centre is (0, 0)).
    distortion : (5,) float array
        k1, k2, p1, p2, k3.
    rms_px : float
        Reprojection RMS of the calibration (NaN when unknown).
    views : list of dict
        Per-view calibration figures (file, corners, rms_px, used, why).
    notes : list of str
    """

    image_size: tuple[int, int]
    focal_px: tuple[float, float]
    principal_px: tuple[float, float]
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    rms_px: float = math.nan
    views: list = field(default_factory=list)
    notes: list = field(default_factory=list)

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float array: the camera matrix K."""
        (fx, fy), (cx, cy) = self.focal_px, self.principal_px
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def project(self, points_cam) -> np.ndarray:
        """Pixel positions of camera-frame points (OpenCV frame, mm), with distortion.

        Parameters
        ----------
        points_cam : (N, 3) float array, Z > 0

        Returns
        -------
        (N, 2) float array
        """
        p = np.asarray(points_cam, np.float64)
        x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        return self.distort_normalized(np.stack([x, y], axis=1))

    def distort_normalized(self, xy) -> np.ndarray:
        """Pixels of ideal normalised image coordinates ``(X/Z, Y/Z)`` (Brown-Conrady, OpenCV's form).

        ``x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)``, likewise for y
        with p1 and p2 swapped; then ``u = fx x' + cx``, ``v = fy y' + cy``.
        """
        xy = np.asarray(xy, np.float64)
        x, y = xy[..., 0], xy[..., 1]
        k1, k2, p1, p2, k3 = (float(c) for c in self.distortion)
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        (fx, fy), (cx, cy) = self.focal_px, self.principal_px
        return np.stack([fx * xd + cx, fy * yd + cy], axis=-1)

    def undistort_pixels(self, pixels) -> np.ndarray:
        """Ideal normalised coordinates ``(X/Z, Y/Z)`` of distorted pixels (inverse of :meth:`distort_normalized`).

        Gauss-Newton on the distortion model from the undistorted guess (a few iterations reach
        1e-6 px over a normal lens's image; OpenCV's ``undistortPoints`` iterates without a
        convergence test and stalls at the corners of strongly distorted images).

        Parameters
        ----------
        pixels : (N, 2) float array

        Returns
        -------
        (N, 2) float array
        """
        uv = np.asarray(pixels, np.float64).reshape(-1, 2)
        (fx, fy), (cx, cy) = self.focal_px, self.principal_px
        target = np.stack([(uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy], axis=1)
        xy = target.copy()
        k1, k2, p1, p2, k3 = (float(c) for c in self.distortion)
        if not np.any(self.distortion):
            return xy
        for _ in range(20):
            x, y = xy[:, 0], xy[:, 1]
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
            fxd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - target[:, 0]
            fyd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - target[:, 1]
            j00 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
            j01 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            j10 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
            j11 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
            det = j00 * j11 - j01 * j10
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (j11 * fxd - j01 * fyd) / det
            dy = (-j10 * fxd + j00 * fyd) / det
            xy[:, 0] -= dx
            xy[:, 1] -= dy
            if max(np.abs(dx).max(initial=0.0), np.abs(dy).max(initial=0.0)) < 1e-12:
                break
        return xy

    def scaled_to(self, width: int, height: int) -> Camera:
        """The same camera for images resampled to ``width`` x ``height`` (same field of view).

        Pixel centres map as ``u' = (u + 0.5) s - 0.5``; distortion is in normalised
        coordinates and does not change.
        """
        sx, sy = width / self.image_size[0], height / self.image_size[1]
        (fx, fy), (cx, cy) = self.focal_px, self.principal_px
        return Camera((int(width), int(height)), (fx * sx, fy * sy), ((cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5),
                      np.array(self.distortion, np.float64), self.rms_px * max(sx, sy), list(self.views),
                      list(self.notes))

    def to_dict(self) -> dict:
        d = {"usdface": "camera", "model": "opencv pinhole, Brown-Conrady k1 k2 p1 p2 k3",
             "image_size": [int(self.image_size[0]), int(self.image_size[1])],
             "focal_px": [float(self.focal_px[0]), float(self.focal_px[1])],
             "principal_px": [float(self.principal_px[0]), float(self.principal_px[1])],
             "distortion": {n: float(v) for n, v in zip(DISTORTION_NAMES, self.distortion)}}
        if math.isfinite(self.rms_px):
            d["rms_px"] = float(self.rms_px)
        if self.views:
            d["views"] = self.views
        if self.notes:
            d["notes"] = list(self.notes)
        return d


@dataclass(frozen=True)
class Target:
    """One board of a target hat, rigidly mounted: ``x_hat = to_hat @ [x_board, 1]``."""

    name: str
    board: Board
    to_hat: np.ndarray  # (4, 4) float

    def corners_hat(self) -> np.ndarray:
        """(n_corners, 3) float array: the board's inner corners in the hat frame, mm."""
        c = self.board.corners_3d()
        return c @ self.to_hat[:3, :3].T + self.to_hat[:3, 3]

    def normal_hat(self) -> np.ndarray:
        """(3,) unit vector: the way the printed face looks, in the hat frame (the board's -Z)."""
        return -self.to_hat[:3, 2]


@dataclass(frozen=True)
class Hat:
    """A rigid set of ChArUco targets sharing one dictionary, with disjoint marker ids.

    Corners are numbered hat-wide: target ``k``'s corner ``i`` is ``offsets[k] + i``.
    """

    targets: tuple[Target, ...]
    dictionary: str

    @property
    def offsets(self) -> np.ndarray:
        """(T + 1,) int array: the hat-wide number of each target's first corner (and the total)."""
        return np.concatenate([[0], np.cumsum([t.board.n_corners for t in self.targets])]).astype(np.int64)

    def corners_hat(self) -> np.ndarray:
        """(N, 3) float array: every target's corners in the hat frame, mm, hat-wide numbering."""
        return np.concatenate([t.corners_hat() for t in self.targets], axis=0)

    def to_dict(self) -> dict:
        return {"usdface": "hat", "dictionary": self.dictionary,
                "targets": [{"name": t.name, "board": {k: v for k, v in t.board.to_dict().items() if k != "dictionary"},
                             "to_hat": np.asarray(t.to_hat, np.float64).round(9).tolist()} for t in self.targets]}


# --------------------------------------------------------------------------- reading

def load_json(path, kind: str) -> dict:
    """A usdface JSON file of ``kind`` (``board``, ``camera``, ``lights``...): read with the bounded reader
    (:func:`usdface.io.common.read_json`), refused when its ``usdface`` tag names another kind."""
    data = read_json(path, kind, MAX_JSON_BYTES)
    tag = data.get("usdface")
    if tag is not None and tag != kind:
        raise UsdFaceError(f"is a usdface {str(tag)[:30]!r} file, not a {kind} file", path)
    return data


def _number(data: dict, key: str, path, where: str, *, positive=False, integer=False, default=None):
    if key not in data:
        if default is not None:
            return default
        raise UsdFaceError(f"{where}has no {key!r}", path)
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise UsdFaceError(f"{where}{key!r} must be a number, found {json.dumps(v)[:40]}", path)
    if not math.isfinite(v):
        raise UsdFaceError(f"{where}{key!r} must be finite", path)
    if integer and v != int(v):
        raise UsdFaceError(f"{where}{key!r} must be an integer, found {v}", path)
    if positive and v <= 0:
        raise UsdFaceError(f"{where}{key!r} must be positive, found {v}", path)
    return int(v) if integer else float(v)


def _pair(data: dict, key: str, path, where: str, integer=False, positive=False):
    v = data.get(key)
    if not isinstance(v, list) or len(v) != 2:
        raise UsdFaceError(f"{where}{key!r} must be a list of two numbers", path)
    return tuple(_number({f"{key}[{i}]": x}, f"{key}[{i}]", path, where, integer=integer, positive=positive)
                 for i, x in enumerate(v))


def board_from_dict(data: dict, path=None, where: str = "", dictionary: str | None = None) -> Board:
    """A :class:`Board` from its JSON fields, every field checked (errors name ``path`` and ``where``)."""
    if not isinstance(data, dict):
        raise UsdFaceError(f"{where}a board must be a JSON object", path)
    cols, rows = _pair(data, "squares", path, where, integer=True, positive=True)
    if cols < 2 or rows < 2 or cols * rows > 100_000:
        raise UsdFaceError(f"{where}'squares' must be at least 2 x 2 (and sensible), found {cols} x {rows}", path)
    square = _number(data, "square_mm", path, where, positive=True)
    marker = _number(data, "marker_mm", path, where, positive=True)
    if not SQUARE_MM[0] <= square <= SQUARE_MM[1]:
        raise UsdFaceError(f"{where}'square_mm' must be between {SQUARE_MM[0]:g} and {SQUARE_MM[1]:g} mm (a board "
                           f"someone can print and photograph), found {square:g}", path)
    if marker >= square:
        raise UsdFaceError(f"{where}'marker_mm' ({marker:g}) must be smaller than 'square_mm' ({square:g})", path)
    name = data.get("dictionary", dictionary or "DICT_5X5_250")
    if dictionary is not None and name != dictionary:
        raise UsdFaceError(f"{where}uses dictionary {name!r}, but the hat's is {dictionary!r}", path)
    if not isinstance(name, str) or name not in DICTIONARIES:
        raise UsdFaceError(f"{where}unknown ArUco dictionary {str(name)[:40]!r} (known: DICT_4X4_50 ... "
                           f"DICT_7X7_1000, DICT_ARUCO_ORIGINAL, DICT_APRILTAG_*)", path)
    first = _number(data, "first_id", path, where, integer=True, default=0)
    legacy = data.get("legacy", False)
    if not isinstance(legacy, bool):
        raise UsdFaceError(f"{where}'legacy' must be true or false", path)
    board = Board((cols, rows), square, marker, name, first, legacy)
    if first < 0 or first + board.n_markers > DICTIONARIES[name]:
        raise UsdFaceError(f"{where}needs marker ids {first}..{first + board.n_markers - 1}, but {name} has only "
                           f"{DICTIONARIES[name]} markers (a larger dictionary or fewer squares)", path)
    return board


def read_board(path: str | os.PathLike) -> Board:
    """Read a ``board.json`` (module docstring)."""
    return board_from_dict(load_json(path, "board"), path)


def read_camera(path: str | os.PathLike) -> Camera:
    """Read a ``camera.json`` (module docstring); every field checked."""
    return read_camera_dict(load_json(path, "camera"), path)


def read_camera_dict(data: dict, path=None) -> Camera:
    """A :class:`Camera` from the fields of a ``camera.json`` (as :meth:`Camera.to_dict` writes them)."""
    w, h = _pair(data, "image_size", path, "", integer=True, positive=True)
    if max(w, h) > MAX_IMAGE_SIDE:
        raise UsdFaceError(f"'image_size' {w} x {h} is larger than any camera's ({MAX_IMAGE_SIDE} px a side at most)",
                           path)
    fx, fy = _pair(data, "focal_px", path, "", positive=True)
    side = max(w, h)
    for name, f in (("fx", fx), ("fy", fy)):
        # a field of view from about 0.01 to 179.5 degrees across the image's longer side
        if not side / 500.0 <= f <= 1e4 * side:
            raise UsdFaceError(f"'focal_px' {name} = {f:g} px is no lens's on a {w} x {h} image (from {side / 500:g} "
                               f"to {1e4 * side:g} px: fields of view of 179.5 to 0.01 degrees)", path)
    cx, cy = _pair(data, "principal_px", path, "")
    dist = data.get("distortion", {})
    if isinstance(dist, list):
        if len(dist) not in (4, 5, 8) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in dist):
            raise UsdFaceError("'distortion' must be {k1, k2, p1, p2, k3} or a list of 4 or 5 numbers", path)
        if len(dist) == 8 and any(dist[5:]):
            raise UsdFaceError("'distortion' has the rational model's k4..k6, which usdface does not use "
                               "(recalibrate with five coefficients)", path)
        coeffs = np.zeros(5)
        coeffs[:min(len(dist), 5)] = dist[:5]
    elif isinstance(dist, dict):
        unknown = sorted(set(dist) - set(DISTORTION_NAMES))
        if unknown:
            raise UsdFaceError(f"'distortion' has unknown coefficients {unknown[:4]} (usdface uses k1 k2 p1 p2 k3)",
                               path)
        coeffs = np.array([_number(dist, n, path, "distortion: ", default=0.0) for n in DISTORTION_NAMES])
    else:
        raise UsdFaceError("'distortion' must be an object {k1, k2, p1, p2, k3}", path)
    if not np.all(np.isfinite(coeffs)):
        raise UsdFaceError("'distortion' has NaN or infinite coefficients", path)
    if not (-w <= cx <= 2 * w and -h <= cy <= 2 * h):
        raise UsdFaceError(f"the principal point ({cx:g}, {cy:g}) is far outside the {w} x {h} image", path)
    rms = data.get("rms_px", math.nan)
    rms = float(rms) if isinstance(rms, (int, float)) and not isinstance(rms, bool) else math.nan
    views = data.get("views", [])
    notes = data.get("notes", [])
    return Camera((w, h), (fx, fy), (cx, cy), coeffs, rms, views if isinstance(views, list) else [],
                  [str(n) for n in notes] if isinstance(notes, list) else [])


def read_hat(path: str | os.PathLike) -> Hat:
    """Read a ``hat.json`` (module docstring): unique names, disjoint ids, rigid ``to_hat`` poses."""
    data = load_json(path, "hat")
    return hat_from_dict(data, path)


def hat_from_dict(data: dict, path=None) -> Hat:
    """A :class:`Hat` from its JSON fields, every field checked."""
    dictionary = data.get("dictionary", "DICT_4X4_250")
    if not isinstance(dictionary, str) or dictionary not in DICTIONARIES:
        raise UsdFaceError(f"unknown ArUco dictionary {str(dictionary)[:40]!r}", path)
    raw = data.get("targets")
    if not isinstance(raw, list) or not raw:
        raise UsdFaceError("has no 'targets' (a list of boards with their poses on the hat)", path)
    targets, names, owner = [], set(), {}
    for k, t in enumerate(raw):
        name = entry_name(t, f"target {k}", f"target{k}", path)
        where = f"target {name!r}: "
        if name in names:
            raise UsdFaceError(f"two targets are named {name!r}", path)
        names.add(name)
        board = board_from_dict(t.get("board"), path, where, dictionary)
        for i in board.ids.tolist():
            if i in owner:
                raise UsdFaceError(f"{where}marker id {i} is also on target {owner[i]!r} (duplicate target ids: "
                                   f"give each board its own 'first_id')", path)
            owner[i] = name
        try:
            m = np.array(t.get("to_hat"), dtype=np.float64)
        except (TypeError, ValueError):
            raise UsdFaceError(f"{where}'to_hat' must be a 4 x 4 matrix of numbers", path) from None
        if m.shape == (3, 4):
            m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise UsdFaceError(f"{where}'to_hat' must be a finite 4 x 4 (or 3 x 4) matrix", path)
        r = m[:3, :3]
        if np.abs(r.T @ r - np.eye(3)).max() > 1e-4 or np.linalg.det(r) < 0 or np.abs(m[3] - [0, 0, 0, 1]).max() > 0:
            raise UsdFaceError(f"{where}'to_hat' is not a rigid transform (its 3 x 3 part must be a rotation)", path)
        targets.append(Target(name, board, m))
    return Hat(tuple(targets), dictionary)


# --------------------------------------------------------------------------- writing

def write_json(data: dict, path: str | os.PathLike) -> pathlib.Path:
    """Write a JSON object atomically (a temporary file beside ``path``, then a rename)."""
    path = pathlib.Path(path)
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        pathlib.Path(tmp).write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------- registration inputs (track stage)

def _frame_key(entry: dict, path, where: str):
    """``("frame", int)`` or ``("file", name)`` of one clicks / head-pose entry."""
    if "frame" in entry:
        k = _number(entry, "frame", path, where, integer=True)
        if k < 0:
            raise UsdFaceError(f"{where}'frame' must be a frame number from 0, found {k}", path)
        return "frame", k
    name = entry.get("file")
    if not isinstance(name, str) or not name:
        raise UsdFaceError(f"{where}needs 'frame' (a frame number) or 'file' (a photograph's file name)", path)
    return "file", name


def read_clicks(path: str | os.PathLike) -> list[dict]:
    """Read a ``clicks.json``: face landmarks clicked in frames or photographs of a take.

    Format::

        {"units": "px", "frames": [{"frame": 12, "points": {"pronasale": [u, v], ...}},
                                   {"file": "IMG_0012.jpg", "points": {...}}]}

    Pixels are OpenCV's (distorted image, the top-left pixel's centre at (0, 0)).

    Returns
    -------
    list of dict(key=("frame", int) or ("file", str), names=list of str, uv=(n, 2) float array)
    """
    data = load_json(path, "clicks")
    units = data.get("units", "px")
    if units not in ("px", "pixels"):
        raise UsdFaceError(f"'units' must be \"px\" (clicked pixel positions), found {str(units)[:20]!r}", path)
    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise UsdFaceError("has no 'frames' (a list of {\"frame\" or \"file\", \"points\"})", path)
    out, seen = [], set()
    for k, entry in enumerate(frames):
        where = f"frames[{k}]: "
        if not isinstance(entry, dict):
            raise UsdFaceError(f"{where}must be a JSON object", path)
        key = _frame_key(entry, path, where)
        if key in seen:
            raise UsdFaceError(f"{where}{key[0]} {key[1]!r} appears twice", path)
        seen.add(key)
        pts = entry.get("points")
        if not isinstance(pts, dict) or not pts:
            raise UsdFaceError(f"{where}'points' must map landmark names to [u, v]", path)
        names = [str(n) for n in pts]
        uv = np.array([_pair(pts, n, path, where) for n in pts], np.float64)
        out.append({"key": key, "names": names, "uv": uv})
    return out


def read_head_pose(path: str | os.PathLike) -> dict:
    """Read a ``pose.json``: the head's known pose in one frame (e.g. from the scan's registration).

    Format: ``{"frame": 0 (or "file": "IMG_0001.jpg"), "head_to_camera": 4 x 4}`` (mm, OpenCV's
    camera frame: ``x_cam = head_to_camera @ [x_head, 1]``).

    Returns dict(key=("frame", int) or ("file", str), head_to_camera=(4, 4) float array).
    """
    data = load_json(path, "head_pose")
    key = _frame_key(data, path, "")
    try:
        m = np.array(data.get("head_to_camera"), dtype=np.float64)
    except (TypeError, ValueError):
        raise UsdFaceError("'head_to_camera' must be a 4 x 4 matrix of numbers", path) from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise UsdFaceError("'head_to_camera' must be a finite 4 x 4 (or 3 x 4) matrix", path)
    r = m[:3, :3]
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-4 or np.linalg.det(r) < 0 or np.abs(m[3] - [0, 0, 0, 1]).max() > 0:
        raise UsdFaceError("'head_to_camera' is not a rigid transform", path)
    return {"key": key, "head_to_camera": m}
