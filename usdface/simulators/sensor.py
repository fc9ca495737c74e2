"""A camera's sensor and lens for the capture simulator: what turns an ideal pinhole render into a photograph.

The simulator renders an ideal pinhole image (linear radiance, supersampled) that covers the real
lens's field of view; :func:`photograph` then does what a camera does to it, in this order:
area-average to the sensor's pixels, bend it through the lens distortion (the inverse of
:meth:`usdface.io.capture.Camera.undistort_pixels`, so ground truth and calibration use one model),
optical blur, optional linear motion blur, photon and read noise, the response curve, 8-bit
quantisation, and a JPEG round trip. Every step is a whole-image OpenCV or numpy operation.
"""

from __future__ import annotations

import math

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.capture import Camera

#: Margin (in normalised image coordinates) added around the lens's field of view in the pinhole render.
FOV_MARGIN = 0.02
#: Electrons at full scale: the shot noise of a small-pixel sensor (std = sqrt(signal / FULL_WELL)).
FULL_WELL = 6000.0


def _border_pixels(width: int, height: int, n: int = 64) -> np.ndarray:
    """(4 n, 2) pixel positions along the image's border (pixel-edge coordinates)."""
    t = np.linspace(0.0, 1.0, n)
    x0, x1, y0, y1 = -0.5, width - 0.5, -0.5, height - 0.5
    xs, ys = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
    return np.concatenate([np.stack([xs, np.full(n, y0)], 1), np.stack([xs, np.full(n, y1)], 1),
                           np.stack([np.full(n, x0), ys], 1), np.stack([np.full(n, x1), ys], 1)])


def pinhole_camera_for(camera: Camera, supersample: int = 2) -> tuple[np.ndarray, tuple[int, int]]:
    """The ideal pinhole render that covers ``camera``'s distorted field of view.

    Its focal length is the camera's times ``supersample``; its size is a multiple of
    ``supersample`` so that :func:`photograph` can area-average it exactly.

    Returns
    -------
    K : (3, 3) float array
        Intrinsics of the pinhole render (OpenCV convention, pixel centres at integers).
    size : (int, int)
        Its width and height in pixels.
    """
    s = int(supersample)
    if s < 1:
        raise UsdFaceError(f"supersample must be a positive integer, got {supersample}")
    w, h = camera.image_size
    xy = camera.undistort_pixels(_border_pixels(w, h))
    lo, hi = xy.min(axis=0) - FOV_MARGIN, xy.max(axis=0) + FOV_MARGIN
    (fx, fy) = camera.focal_px
    # Sensor-resolution pixels the pinhole image needs on each side of the optical axis.
    left, right = math.ceil(-lo[0] * fx), math.ceil(hi[0] * fx)
    top, bottom = math.ceil(-lo[1] * fy), math.ceil(hi[1] * fy)
    W, H = (left + right) * s, (top + bottom) * s
    if W * H > 400e6:
        raise UsdFaceError(f"the lens's field of view needs a {W} x {H} pinhole render: its distortion is too strong")
    # Pixel edge at 0; the optical axis lies `left` sensor pixels in: pixel centre coordinate left*s - 0.5.
    K = np.array([[fx * s, 0.0, left * s - 0.5], [0.0, fy * s, top * s - 0.5], [0.0, 0.0, 1.0]])
    return K, (W, H)


def distortion_map(camera: Camera, K_pinhole: np.ndarray, pinhole_size: tuple[int, int],
                   supersample: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Where each pixel of the photograph lies in the pinhole render, for ``cv2.remap``.

    Parameters
    ----------
    camera : the real camera (distorted image of ``camera.image_size``)
    K_pinhole, pinhole_size : the pinhole render (:func:`pinhole_camera_for`)
    supersample : the map addresses the render after area-averaging by this factor

    Returns
    -------
    map_x, map_y : (H, W) float32 arrays (pixel coordinates in the averaged render)
    """
    w, h = camera.image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xy = camera.undistort_pixels(np.stack([u.ravel(), v.ravel()], axis=1))
    s = float(supersample)
    px = (K_pinhole[0, 0] * xy[:, 0] + K_pinhole[0, 2] + 0.5) / s - 0.5
    py = (K_pinhole[1, 1] * xy[:, 1] + K_pinhole[1, 2] + 0.5) / s - 0.5
    return px.reshape(h, w).astype(np.float32), py.reshape(h, w).astype(np.float32)


def _supersample_of(camera: Camera, K_pinhole: np.ndarray) -> int:
    s = K_pinhole[0, 0] / camera.focal_px[0]
    if abs(s - round(s)) > 1e-6 or round(s) < 1:
        raise UsdFaceError("the pinhole render's focal length must be an integer multiple of the camera's")
    return int(round(s))


def motion_kernel(length_px: float, angle_deg: float) -> np.ndarray:
    """A normalised linear motion-blur kernel of ``length_px`` along ``angle_deg`` (anti-aliased line)."""
    n = int(math.ceil(length_px)) | 1
    n = max(n, 3)
    k = np.zeros((n * 4 + 1, n * 4 + 1), np.float32)
    c = n * 2
    t = np.linspace(-length_px / 2, length_px / 2, max(16, int(length_px * 8)))
    x, y = c + t * math.cos(math.radians(angle_deg)), c + t * math.sin(math.radians(angle_deg))
    # Bilinear splat of the line's samples (sub-pixel lengths stay exact).
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dx, dy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (y0 + dy, x0 + dx), wgt)
    return k / k.sum()


def photograph(pinhole_linear: np.ndarray, camera: Camera, K_pinhole: np.ndarray, rng: np.random.Generator, *,
               noise: float = 0.01, jpeg_quality: int | None = 90, blur_px: float = 0.0,
               motion_blur_px: float = 0.0, motion_angle: float = 0.0, gain: float = 1.0,
               response_gamma: float = 2.2, maps=None, full_well: float = FULL_WELL, response=None,
               vignetting: np.ndarray | None = None) -> np.ndarray:
    """An 8-bit photograph of an ideal pinhole render through ``camera``'s lens and sensor.

    Parameters
    ----------
    pinhole_linear : (h, w) or (h, w, 3) float array
        Linear radiance of the pinhole render (1 = full scale), of the size and intrinsics from
        :func:`pinhole_camera_for` (its supersampling is inferred from ``K_pinhole``).
    camera : the real camera; the photograph has ``camera.image_size``
    K_pinhole : (3, 3) the render's intrinsics
    rng : the noise's generator
    noise : read noise, standard deviation as a fraction of full scale (shot noise is added from
        ``full_well`` electrons at full scale)
    jpeg_quality : 1..100, or None for no JPEG round trip
    blur_px : optical blur, Gaussian sigma in sensor pixels
    motion_blur_px, motion_angle : linear motion blur length (sensor pixels) and direction (degrees)
    gain : exposure multiplier applied before clipping
    response_gamma : the response curve ``v = clip(E)^(1/gamma)`` (1: linear)
    maps : the cached result of :func:`distortion_map` for this camera and render
    response : a :class:`usdface.simulators.photometry.CameraResponse` used instead of the gamma curve
        (``v = response.forward(clip(E))``, per channel)
    vignetting : (H, W) multiplier on the sensor's pixels (the flat field), applied after the lens
        and before the gain, noise and response

    Returns
    -------
    (H, W) or (H, W, 3) uint8 array
    """
    import cv2

    img = np.asarray(pinhole_linear, np.float32)
    s = _supersample_of(camera, K_pinhole)
    h, w = img.shape[:2]
    if s > 1:
        if h % s or w % s:
            raise UsdFaceError(f"the pinhole render ({w} x {h}) is not a multiple of its supersampling {s}")
        img = cv2.resize(img, (w // s, h // s), interpolation=cv2.INTER_AREA)
    if maps is None:
        maps = distortion_map(camera, K_pinhole, (w, h), supersample=s)
    img = cv2.remap(img, maps[0], maps[1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=0)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(blur_px))
    if motion_blur_px > 0:
        img = cv2.filter2D(img, -1, motion_kernel(motion_blur_px, motion_angle), borderType=cv2.BORDER_REFLECT)
    if vignetting is not None:
        v = np.asarray(vignetting, np.float32)
        if v.shape != img.shape[:2]:
            raise UsdFaceError(f"the vignetting is {v.shape[1]} x {v.shape[0]}, the photograph "
                               f"{img.shape[1]} x {img.shape[0]}")
        img = img * (v if img.ndim == 2 else v[..., None])
    img = np.maximum(img * np.float32(gain), 0.0)
    std = np.sqrt(np.float32(noise) ** 2 + img / np.float32(full_well))
    img = img + rng.standard_normal(img.shape, dtype=np.float32) * std
    if response is not None:
        out = response.codes(img if img.ndim == 3 else img[..., None]).reshape(img.shape)
    else:
        # OpenCV's SIMD power: 4x numpy's on a frame; it differs by an ulp, a few codes in a million
        out = np.round(cv2.pow(np.clip(img, 0.0, 1.0), 1.0 / response_gamma) * 255.0).astype(np.uint8)
    if jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out if out.ndim == 2 else out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY,
                                                                                   int(jpeg_quality)])
        out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        if out.ndim == 3:
            out = out[..., ::-1]
    return np.ascontiguousarray(out)
