"""Camera calibration from ChArUco board photographs: Zhang's method through OpenCV, made robust.

Zhang (2000) recovers a pinhole camera from several views of a planar pattern: each view's
homography (board plane -> image) gives two linear constraints on the image of the absolute
conic, from which a closed-form guess of the intrinsics follows; a Levenberg-Marquardt
refinement of all intrinsics, distortion coefficients and per-view poses then minimises the
reprojection error. ``cv2.calibrateCamera`` does both (its planar initialisation is Zhang's);
this module feeds it the object/image point pairs of ``CharucoBoard.matchImagePoints`` and adds
what real photographs need:

- **Views checked first.** A view with fewer than ``min_corners`` corners (8), or whose
  corners lie on one line (no homography), is skipped with a note naming its file. Fewer than
  ``min_views`` (4) usable views is an error naming the photographs and the board.
- **Outlier views rejected iteratively, by leave-one-out.** Each view's RMS reprojection error
  under the camera calibrated from the *other* views (its pose re-solved by PnP) is compared with
  the others'; the worst view is dropped while it exceeds ``max(3 x median, 0.25 px)``, and the
  rest are refitted (at most a third of the views go). Measured: a view taken after the zoom moved
  (focal length +15 %) is largely absorbed by its own pose in a joint fit (in-sample RMS 0.37 px
  against a median of 0.09 px, under the usual 1 px floor) while it moves the focal length by
  0.7 % and the principal point by 6 px; with the others' camera it stands out. Views at 55-62
  degrees of tilt, whose corners the blur-then-gamma of a real sensor biases by up to 1.5 px,
  are often rejected too, which improves the result. Each rejection is a note naming the file.
- **Outlier corners.** A final pass drops single corners whose residual exceeds
  ``max(4 sigma, 1 px)`` (sigma from the median absolute residual) and refits.
- **The distortion model, chosen by measurement: all five of k1 k2 p1 p2 k3.** Measured on
  simulated photographs (16 views, the hard cases; ``benchmarks/calibration.py``, its figures in
  ``benchmarks/RESULTS.md``), against
  the truth's distortion over the whole image (95th percentile / max): radial ``k1 k2`` only
  1.3-2.9 / 3.2-8.2 px, and it drags the principal point 2-5 px off (the tangential terms of a
  slightly decentred lens are then absorbed by cx, cy); ``k1 k2 p1 p2`` (k3 fixed at 0) 0.30-0.68
  / 1.1-3.9 px; all five 0.09-0.26 / 0.30-1.10 px, the best on every seed. k3 is often fixed
  because, with views that leave the image's corners unseen, it fits noise there; with the board
  photographed into the frame's corners (what the stage's notes ask for) it is determined, and
  leaving it out biases k2 and the focal length instead. Fewer coefficients remain a choice
  (``model``) for lenses known to have none.
- **Uncertainty.** ``cv2.calibrateCameraExtended``'s standard deviations of the intrinsics
  (from the Jacobian at the optimum, scaled by the residual variance) go into the camera's notes.

The result is a :class:`usdface.io.capture.Camera` with ``views`` (per-view file, corners,
RMS, used, why) and ``notes``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.capture import Board, Camera

#: The distortion models tried, as (name, OpenCV flags' names): nested, fewest coefficients first.
MODELS = (("k1 k2", ("CALIB_FIX_TANGENT_DIST", "CALIB_FIX_K3")), ("k1 k2 p1 p2", ("CALIB_FIX_K3",)),
          ("k1 k2 p1 p2 k3", ()))
#: Distortion coefficients each model estimates.
MODEL_PARAMS = {"k1 k2": 2, "k1 k2 p1 p2": 4, "k1 k2 p1 p2 k3": 5}


@dataclass
class _Fit:
    rms: float
    K: np.ndarray
    dist: np.ndarray
    rvecs: list
    tvecs: list
    std: np.ndarray
    view_rms: np.ndarray
    residuals: list  # per view (n_i, 2)
    model: str


def _flags(names) -> int:
    import cv2

    f = 0
    for n in names:
        f |= getattr(cv2, n)
    return f


def _fit(obj: list, img: list, image_size, model: str, flags_names, guess: _Fit | None = None) -> _Fit:
    """One ``calibrateCameraExtended`` with the model's flags; per-view RMS and residuals."""
    import cv2

    flags = _flags(flags_names)
    K0, d0 = None, None
    if guess is not None:  # start from the previous fit's intrinsics (same views or a subset)
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
        K0, d0 = guess.K.copy(), guess.dist.copy()
        for name, idx in (("CALIB_FIX_TANGENT_DIST", (2, 3)), ("CALIB_FIX_K3", (4,))):
            if name in flags_names:
                d0[list(idx)] = 0.0
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, K, dist, rvecs, tvecs, std_i, _, per_view = cv2.calibrateCameraExtended(
        obj, img, tuple(int(s) for s in image_size), K0, d0, flags=flags, criteria=criteria)
    dist = np.asarray(dist, np.float64).reshape(-1)[:5]
    residuals = []
    for o, p, r, t in zip(obj, img, rvecs, tvecs):  # a loop over views
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        residuals.append(proj.reshape(-1, 2).astype(np.float64) - p.reshape(-1, 2))
    view_rms = np.array([math.sqrt(float(np.mean(np.sum(e * e, axis=1)))) for e in residuals])
    return _Fit(float(rms), np.asarray(K, np.float64), dist, list(rvecs), list(tvecs),
                np.asarray(std_i, np.float64).reshape(-1), view_rms, residuals, model)


def _loo_rms(obj: list, img: list, image_size, fit: _Fit, flags_names) -> np.ndarray:
    """(V,) each view's RMS reprojection error under the camera calibrated from the other views.

    A view taken through another lens setting is largely absorbed by its own pose in a joint
    fit (a longer focal length looks like a nearer board) while it pulls the shared intrinsics;
    its in-sample RMS stays small, but the camera of the others cannot explain it.
    """
    import cv2

    out = np.zeros(len(obj))
    for i in range(len(obj)):  # a loop over views (refits start from the joint fit: a few iterations each)
        rest = _fit(obj[:i] + obj[i + 1:], img[:i] + img[i + 1:], image_size, fit.model, flags_names, fit)
        ok, rvec, tvec = cv2.solvePnP(obj[i], img[i], rest.K, rest.dist, fit.rvecs[i].copy(), fit.tvecs[i].copy(),
                                      useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        proj, _ = cv2.projectPoints(obj[i], rvec, tvec, rest.K, rest.dist)
        e = proj.reshape(-1, 2).astype(np.float64) - img[i].reshape(-1, 2)
        out[i] = math.sqrt(float(np.mean(np.sum(e * e, axis=1))))
    return out


def usable_view(ids: np.ndarray, corners: np.ndarray, board: Board, min_corners: int = 8) -> str:
    """Why a view cannot be used for calibration ('' when it can).

    Parameters
    ----------
    ids : (n,) int ChArUco corner ids
    corners : (n, 2) pixel positions
    """
    n = len(ids)
    if n == 0:
        return "no board corners found"
    if n < min_corners:
        return f"only {n} board corners found (at least {min_corners} needed)"
    pts = board.corners_3d()[np.asarray(ids, np.int64), :2]
    # the corners' spread across their principal directions: on one line (or nearly) they give no homography
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if s[1] / math.sqrt(n) < 0.5 * board.square_mm:
        return f"its {n} corners lie (nearly) on one line"
    return ""


def _same_view(ids, corners, earlier, limit_px: float) -> str:
    """Why a view is the same as one of ``earlier`` ((name, (ids, corners)) of the views used so far), or ""."""
    for name, (ids2, corners2) in earlier:  # a loop over the views used so far
        ids2 = np.asarray(ids2, np.int64).reshape(-1)
        common, a, b = np.intersect1d(ids, ids2, return_indices=True)
        if len(common) < 0.9 * max(len(ids), len(ids2)):
            continue
        d = float(np.median(np.linalg.norm(corners[a] - np.asarray(corners2, np.float64).reshape(-1, 2)[b], axis=1)))
        if d < limit_px:
            return f"the same view as {name} (its {len(common)} corners {d:.3f} px apart in the median): a copy"
    return ""


def calibrate(detections: Sequence[tuple[np.ndarray, np.ndarray]], board: Board, image_size: tuple[int, int],
              names: Sequence[str], **options) -> Camera:
    """Calibrate a camera from the ChArUco corners found in several photographs (:func:`calibrate_info`'s camera)."""
    return calibrate_info(detections, board, image_size, names, **options)[0]


def calibrate_info(detections: Sequence[tuple[np.ndarray, np.ndarray]], board: Board, image_size: tuple[int, int],
                   names: Sequence[str], *, board_path=None, min_corners: int = 8, min_views: int = 4,
                   model: str = "k1 k2 p1 p2 k3", reject_factor: float = 3.0,
                   reject_floor_px: float = 0.25, same_view_px: float = 0.1) -> tuple[Camera, dict]:
    """Calibrate a camera from the ChArUco corners found in several photographs (Zhang's method).

    Parameters
    ----------
    detections : per photograph ``(ids (n,) int, corners (n, 2) px)`` (:func:`usdface.capture.boards.detect_board`)
    board : the board photographed
    image_size : (width, height) of every photograph
    names : per photograph, the name used in notes and errors (its file)
    board_path : the board's file, named in errors
    min_corners, min_views : a view needs ``min_corners`` corners; a calibration ``min_views`` views
    model : the coefficients estimated, one of :data:`MODEL_PARAMS`'s names (module docstring)
    reject_factor, reject_floor_px : a view is an outlier when its RMS exceeds
        ``max(reject_factor x median view RMS, reject_floor_px)``
    same_view_px : a view whose corners are an earlier used view's (nine in ten of the same corners, their
        median distance under this) is skipped as the same view: a copy of a photograph saved again (another
        JPEG quality, another format) adds no pose, and a view counted twice weighs double and always
        predicts its twin in the leave-one-out outlier test

    Returns
    -------
    camera : :class:`Camera` with ``rms_px`` (all used corners), ``views`` (one dict per photograph: file,
    corners, rms_px, used, why) and ``notes`` (skipped and rejected views, the model and its
    reason, the intrinsics' standard deviations)

    Raises
    ------
    UsdFaceError
        Fewer than ``min_views`` usable views (naming the photographs and ``board_path``).
    """
    if len(detections) != len(names):
        raise ValueError("one name per detection")
    if model not in MODEL_PARAMS:
        raise ValueError(f"unknown distortion model {model!r}")
    views = [{"file": str(n), "corners": int(len(d[0])), "rms_px": None, "used": False, "why": ""}
             for n, d in zip(names, detections)]
    notes: list[str] = []
    obj, img, index = _usable_views(detections, board, names, views, notes, min_corners, same_view_px)

    def too_few(k: int, what: str):
        where = f" with board {board_path}" if board_path is not None else ""
        shown = ", ".join(map(str, names[:3])) + (", ..." if len(names) > 3 else "")
        return UsdFaceError(f"only {k} of {len(names)} photographs ({shown}) {what}{where}: a calibration needs at "
                            f"least {min_views} views of the board, at different angles")

    if len(obj) < min_views:
        raise too_few(len(obj), f"show at least {min_corners} board corners")

    flags = dict(MODELS)[model]
    # 1. outlier views by their leave-one-out prediction error
    fit, active = _reject_views(obj, img, image_size, model, flags, names, index, views, notes, min_views,
                                reject_factor, reject_floor_px)
    # 2. outlier corners: one pass with a robust sigma of the residuals
    fit, o_act, dropped = _drop_corners(fit, [obj[j] for j in active], [img[j] for j in active], image_size, model,
                                        flags, min_corners, notes)
    best = fit
    for k, j in enumerate(active):  # a loop over views
        v = views[index[j]]
        v["used"], v["rms_px"] = True, round(float(best.view_rms[k]), 4)
        v["corners_used"] = int(len(o_act[k]))
    s = best.std
    notes.append(f"1-sigma: fx {s[0]:.3g} px, fy {s[1]:.3g} px, cx {s[2]:.3g} px, cy {s[3]:.3g} px, "
                 f"k1 {s[4]:.2g}, k2 {s[5]:.2g}, p1 {s[6]:.2g}, p2 {s[7]:.2g}, k3 {s[8]:.2g}")
    fx, fy = float(best.K[0, 0]), float(best.K[1, 1])
    if s[0] > 0.01 * fx:
        notes.append(f"the focal length is poorly determined (+-{100 * s[0] / fx:.1f} %): photograph the board "
                     f"tilted 30-60 degrees, from several sides, filling the frame's corners")
    cam = Camera((int(image_size[0]), int(image_size[1])), (fx, fy), (float(best.K[0, 2]), float(best.K[1, 2])),
                 best.dist.copy(), best.rms, views, notes)
    std = {"fx": float(s[0]), "fy": float(s[1]), "cx": float(s[2]), "cy": float(s[3]),
           **{n: float(x) for n, x in zip(("k1", "k2", "p1", "p2", "k3"), s[4:9])}}
    skipped = sum(1 for v in views if not v["used"] and not v["why"].startswith("outlier"))
    info = {"std": std, "model": best.model, "used": len(active), "rejected": len(obj) - len(active),
            "skipped": skipped,
            "corners_dropped": dropped}
    return cam, info


def _usable_views(detections, board: Board, names, views: list, notes: list, min_corners: int,
                  same_view_px: float):
    """The views a calibration can use (enough corners, not on one line, not a copy of an earlier view), as
    OpenCV's object and image points ``(obj, img, index)`` (index: each one's photograph); the others get their
    reason in ``views`` and a note."""
    cb_check = None
    obj, img, index = [], [], []
    for i, (ids, corners) in enumerate(detections):  # a loop over views
        ids = np.asarray(ids, np.int64).reshape(-1)
        corners = np.asarray(corners, np.float64).reshape(-1, 2)
        why = usable_view(ids, corners, board, min_corners)
        if not why:
            if cb_check is None:
                from usdface.capture.boards import cv_board

                cb_check = cv_board(board)
            if cb_check.checkCharucoCornersCollinear(ids.astype(np.int32).reshape(-1, 1)):
                why = f"its {len(ids)} corners lie on one line"
        if not why:
            why = _same_view(ids, corners, [(names[j], detections[j]) for j in index], same_view_px)
        if why:
            views[i]["why"] = why
            notes.append(f"skipped {names[i]}: {why}")
            continue
        o = np.ascontiguousarray(board.corners_3d()[ids].reshape(-1, 1, 3), np.float32)
        p = np.ascontiguousarray(corners.reshape(-1, 1, 2), np.float32)
        obj.append(o)
        img.append(p)
        index.append(i)
    return obj, img, index


def _reject_views(obj, img, image_size, model, flags, names, index, views: list, notes: list, min_views: int,
                  reject_factor: float, reject_floor_px: float):
    """Outlier views by their leave-one-out prediction error: the worst view goes while its RMS with the other
    views' camera exceeds ``max(reject_factor x median, reject_floor_px)``, at most a third of them. Returns the
    fit of those kept and their indices into ``obj``."""
    active = list(range(len(obj)))
    fit = _fit(obj, img, image_size, model, flags)
    # at most a third of the usable views go: when more look like outliers the set itself is inconsistent
    keep_at_least = max(min_views, len(obj) - len(obj) // 3)
    while True:
        loo = _loo_rms([obj[j] for j in active], [img[j] for j in active], image_size, fit, flags)
        med = float(np.median(loo))
        limit = max(reject_factor * med, reject_floor_px)
        worst = int(np.argmax(loo))
        if loo[worst] <= limit:
            break
        if len(active) <= keep_at_least:
            notes.append(f"kept {names[index[active[worst]]]} (RMS {loo[worst]:.2f} px with the other views' camera, "
                         f"over {limit:.2f} px): no more views can be spared; the calibration may be poor")
            break
        k = active.pop(worst)
        v = views[index[k]]
        v["rms_px"], v["loo_rms_px"] = round(float(fit.view_rms[worst]), 4), round(float(loo[worst]), 4)
        v["why"] = (f"outlier: reprojection RMS {loo[worst]:.2f} px with the other views' camera > {limit:.2f} px "
                    f"(max of {reject_factor:g} x median {med:.2f} px and {reject_floor_px:g} px)")
        notes.append(f"rejected {names[index[k]]}: {v['why']}")
        fit = _fit([obj[j] for j in active], [img[j] for j in active], image_size, model, flags, fit)
    return fit, active


def _drop_corners(fit, o_act, p_act, image_size, model, flags, min_corners: int, notes: list):
    """Outlier corners, one pass: those with a residual over max(4 sigma, 1 px), sigma the residuals' robust
    spread, are dropped and the camera refitted, unless a view would keep fewer than ``min_corners``. Returns
    (the fit, the object points kept per view, how many corners were dropped)."""
    r = np.concatenate([np.linalg.norm(e, axis=1) for e in fit.residuals])
    sigma = 1.4826 * float(np.median(r)) / 1.1774  # a 2-D Gaussian's median radius is 1.1774 sigma
    cut = max(4.0 * sigma, 1.0)
    dropped = 0
    if np.any(r > cut):
        o2, p2 = [], []
        for o, p, e in zip(o_act, p_act, fit.residuals):  # a loop over views
            keep = np.linalg.norm(e, axis=1) <= cut
            dropped += int(np.sum(~keep))
            o2.append(np.ascontiguousarray(o[keep]))
            p2.append(np.ascontiguousarray(p[keep]))
        if all(len(o) >= min_corners for o in o2):
            o_act, p_act = o2, p2
            notes.append(f"dropped {dropped} single corners with residuals over {cut:.2f} px")
            fit = _fit(o_act, p_act, image_size, model, flags, fit)
        else:
            dropped = 0
    return fit, o_act, dropped
