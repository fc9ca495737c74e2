"""Hat-to-head registration: where the head sits in the hat frame, so the written motion is the head's.

``x_hat = head_to_hat @ [x_head, 1]``. Two ways (issue 10):

- from 2D face landmarks clicked in one or several frames whose hat poses are tracked: minimise
  ``sum_k sum_i rho(|pi(hat_to_cam_k head_to_hat f_i) - u_ki|^2)`` over the rigid ``head_to_hat``
  (``pi`` the calibrated camera with its distortion, ``f_i`` the face's 3D features in the head
  frame, ``rho`` a soft-L1 loss of scale ``loss_px`` against a wrong click), Levenberg-Marquardt
  style trust-region least squares from a PnP start. Several frames from different head turns fix
  the depth that one frame's landmarks leave loose.
- from a known head-to-camera pose in one frame (the scan-registered pose):
  ``head_to_hat = hat_to_cam^-1 head_to_cam``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.capture import Camera


@dataclass
class Registration:
    """``head_to_hat`` (4, 4) with the fit's reprojection RMS (px), clicks used and per-frame RMS."""

    head_to_hat: np.ndarray
    rms_px: float
    n_points: int
    frame_rms_px: list


def _rigid(x: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
    m[:3, 3] = x[3:]
    return m


def _project(camera: Camera, p_cam: np.ndarray) -> np.ndarray:
    z = np.where(p_cam[:, 2] > 1e-6, p_cam[:, 2], 1e-6)
    return camera.distort_normalized(p_cam[:, :2] / z[:, None])


def head_to_hat_from_pose(head_to_cam: np.ndarray, hat_to_cam: np.ndarray) -> np.ndarray:
    """(4, 4) head-to-hat from the head's and the hat's poses in the same frame (camera frame, mm)."""
    return np.linalg.inv(np.asarray(hat_to_cam, np.float64)) @ np.asarray(head_to_cam, np.float64)


def head_to_hat_from_clicks(observations, features_head: dict, camera: Camera, *, loss_px: float = 2.0,
                            source=None) -> Registration:
    """Head-to-hat from clicked face landmarks (module docstring).

    Parameters
    ----------
    observations : list of (hat_to_cam (4, 4), names list of n str, uv (n, 2) distorted pixels)
    features_head : dict name -> (3,) the face's feature positions in the head frame, mm
    camera : the calibrated camera the frames were taken with
    loss_px : scale of the soft-L1 loss (clicks farther off than this count less)

    Returns
    -------
    Registration
    """
    import cv2
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    obs = []
    for hat_to_cam, names, uv in observations:
        missing = [n for n in names if n not in features_head]
        if missing:
            raise UsdFaceError(f"clicked landmark {missing[0]!r} is not a feature of the face (known: "
                               f"{', '.join(sorted(features_head)[:6])}...)", source)
        P = np.array([features_head[n] for n in names], np.float64).reshape(-1, 3)
        obs.append((np.asarray(hat_to_cam, np.float64), P, np.asarray(uv, np.float64).reshape(-1, 2)))
    n_points = sum(len(o[1]) for o in obs)
    if n_points < 4 or max(len(o[1]) for o in obs) < 4:
        raise UsdFaceError(f"registration needs at least 4 clicked landmarks in one frame (found {n_points} in "
                           f"{len(obs)} frame(s))", source)
    # start: PnP of the face in the frame with the most clicks
    k0 = int(np.argmax([len(o[1]) for o in obs]))
    H0, P0, uv0 = obs[k0]
    xy = camera.undistort_pixels(uv0)
    ok, rvec, tvec = cv2.solvePnP(P0, xy, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise UsdFaceError("the clicked landmarks admit no head pose (check their names and positions)", source)
    head_to_cam = np.eye(4)
    head_to_cam[:3, :3], head_to_cam[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.reshape(3)
    m0 = head_to_hat_from_pose(head_to_cam, H0)
    x0 = np.concatenate([Rotation.from_matrix(m0[:3, :3]).as_rotvec(), m0[:3, 3]])

    def residuals(x):
        m = _rigid(x)
        out = []
        for H, P, uv in obs:
            T = H @ m
            out.append((_project(camera, P @ T[:3, :3].T + T[:3, 3]) - uv).ravel())
        return np.concatenate(out)

    sol = least_squares(residuals, x0, loss="soft_l1", f_scale=float(loss_px), x_scale="jac", max_nfev=200)
    m = _rigid(sol.x)
    r = residuals(sol.x).reshape(-1, 2)
    sizes = np.cumsum([0] + [len(o[1]) for o in obs])
    per = [float(np.sqrt(np.mean(np.sum(r[a:b] ** 2, axis=1)))) for a, b in zip(sizes[:-1], sizes[1:])]
    return Registration(m, float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))), int(n_points), per)
