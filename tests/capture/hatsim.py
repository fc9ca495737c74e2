"""A small test-only renderer of the target hat (the full simulator is usdface.simulators.capture).

Each outward-facing target's printable image is warped into the frame by its homography
(``cv2.warpPerspective``; back-facing and grazing plates culled, farthest first), at 2x, through the
camera's lens distortion (``cv2.remap``), then area-averaged to 1x, blurred and noised. The head
moves along a seeded trajectory with turns far enough that only a side plate shows.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from usdface.io.capture import Camera

SUPERSAMPLE = 2
PX_PER_MM = 4.0
#: The hat on the head: hat frame -> head frame (the band above the brows, its centre behind the eyes).
HAT_TO_HEAD_T = (1.5, 38.0, -88.0)
HAT_TO_HEAD_TILT_DEG = 6.0


def sim_camera(size=(960, 540)) -> Camera:
    w, h = size
    s = w / 960.0
    return Camera((w, h), (1000.0 * s, 1002.0 * s), (0.5 * w + 4.0 * s, 0.5 * h - 3.0 * s),
                  np.array([-0.11, 0.07, 4e-4, -3e-4, 0.0]))


def rot(axis, deg):
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float)).as_matrix()


def hat_to_head() -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rot([1, 0, 0], -HAT_TO_HEAD_TILT_DEG)
    m[:3, 3] = HAT_TO_HEAD_T
    return m


def head_trajectory(seed: int, n: int, fps: float, max_yaw=80.0, distance=620.0) -> np.ndarray:
    """(n, 4, 4) head-to-camera poses (OpenCV camera frame): turns, nods and tilts of 0.05-2 Hz."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x7EAD]))
    t = np.arange(n) / fps
    ph = rng.uniform(0, 2 * np.pi, 12)
    yaw = max_yaw * np.sin(2 * np.pi * 0.09 * t + ph[0]) + 8 * np.sin(2 * np.pi * 0.6 * t + ph[1]) \
        + 1.0 * np.sin(2 * np.pi * 1.9 * t + ph[2])
    pitch = 12 * np.sin(2 * np.pi * 0.23 * t + ph[3]) + 3 * np.sin(2 * np.pi * 1.1 * t + ph[4]) - 8
    roll = 6 * np.sin(2 * np.pi * 0.15 * t + ph[5]) + 1.0 * np.sin(2 * np.pi * 1.6 * t + ph[6])
    tx = 25 * np.sin(2 * np.pi * 0.12 * t + ph[7])
    ty = 15 * np.sin(2 * np.pi * 0.2 * t + ph[8]) - 20
    tz = 40 * np.sin(2 * np.pi * 0.07 * t + ph[9])
    from scipy.spatial.transform import Rotation

    head = Rotation.from_euler("YXZ", np.stack([yaw, pitch, roll], 1), degrees=True).as_matrix()
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = np.diag([1.0, -1.0, -1.0]) @ head  # the face looks at the camera at zero yaw
    out[:, :3, 3] = np.stack([tx, ty, distance + tz], 1)
    return out


class HatRenderer:
    """Renders the hat at given hat-to-camera poses through ``camera`` (distorted, noisy uint8 gray frames)."""

    def __init__(self, hat, camera: Camera):
        import cv2

        from usdface.capture.hat import target_image, target_margin_mm

        self.hat, self.camera = hat, camera
        s = SUPERSAMPLE
        (fx, fy), (cx, cy) = camera.focal_px, camera.principal_px
        self.K = np.array([[s * fx, 0, s * cx + 0.5 * (s - 1)], [0, s * fy, s * cy + 0.5 * (s - 1)], [0, 0, 1]])
        W, H = camera.image_size
        self.big = (W * s, H * s)
        U, V = np.meshgrid(np.arange(W * s, dtype=np.float64), np.arange(H * s, dtype=np.float64))
        uv = np.stack([(U.ravel() + 0.5) / s - 0.5, (V.ravel() + 0.5) / s - 0.5], 1)
        xy = camera.undistort_pixels(uv)
        self.map_x = (self.K[0, 0] * xy[:, 0] + self.K[0, 2]).reshape(H * s, W * s).astype(np.float32)
        self.map_y = (self.K[1, 1] * xy[:, 1] + self.K[1, 2]).reshape(H * s, W * s).astype(np.float32)
        self.images, self.A = [], []
        for t in hat.targets:
            img = target_image(t.board, PX_PER_MM)
            m = target_margin_mm(t.board)
            self.images.append(img)
            self.A.append(np.array([[1 / PX_PER_MM, 0, 0.5 / PX_PER_MM - m], [0, 1 / PX_PER_MM, 0.5 / PX_PER_MM - m],
                                    [0, 0, 1]]))
        self.srcs = [i.astype(np.float32) / 255.0 for i in self.images]
        self.ones = [np.ones_like(i) for i in self.srcs]
        self.cv2 = cv2

    def pinhole(self, hat_to_cam: np.ndarray, min_cos=0.2) -> np.ndarray:
        """float32 (H s, W s) ideal pinhole render in [0, 1] (white 1, black 0, background 0.45)."""
        cv2 = self.cv2
        img = np.full(self.big[::-1], 0.45, np.float32)
        order = []
        for k, t in enumerate(self.hat.targets):
            b2c = hat_to_cam @ t.to_hat
            centre = b2c[:3, :3] @ np.r_[0.5 * np.array(t.board.size_mm), 0.0] + b2c[:3, 3]
            normal = -b2c[:3, 2]
            cos = -normal @ centre / np.linalg.norm(centre)
            if cos > min_cos and centre[2] > 50:
                order.append((np.linalg.norm(centre), k, b2c))
        for _, k, b2c in sorted(order, reverse=True):
            H = self.K @ np.column_stack([b2c[:3, 0], b2c[:3, 1], b2c[:3, 3]]) @ self.A[k]
            src = self.srcs[k]
            h, w = src.shape
            quad = cv2.perspectiveTransform(np.array([[[0, 0], [w, 0], [w, h], [0, h]]], np.float64), H)[0]
            x0, y0 = np.maximum(np.floor(quad.min(0)).astype(int) - 2, 0)
            x1, y1 = np.minimum(np.ceil(quad.max(0)).astype(int) + 2, self.big)
            if x1 <= x0 or y1 <= y0:
                continue
            # warp only the plate's bounding box (the shift folded into the homography)
            Hs = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]]) @ H
            roi = (int(x1 - x0), int(y1 - y0))
            warped = cv2.warpPerspective(src, Hs, roi, flags=cv2.INTER_LINEAR, borderValue=0)
            mask = cv2.warpPerspective(self.ones[k], Hs, roi, flags=cv2.INTER_LINEAR, borderValue=0)
            sub = img[y0:y1, x0:x1]
            sub *= 1 - mask
            sub += warped
        return img

    def frame(self, hat_to_cam, rng, noise_dn=2.0, blur_px=0.5, visible=True) -> np.ndarray:
        cv2 = self.cv2
        pin = self.pinhole(hat_to_cam) if visible else np.full(self.big[::-1], 0.45, np.float32)
        dist = cv2.remap(pin, self.map_x, self.map_y, cv2.INTER_LINEAR, borderValue=0.45)
        small = cv2.resize(dist, self.camera.image_size, interpolation=cv2.INTER_AREA)
        if blur_px > 0:
            small = cv2.GaussianBlur(small, (0, 0), blur_px)
        dn = 25.5 + 200.0 * small + np.float32(noise_dn) * rng.standard_normal(small.shape, dtype=np.float32)
        return np.clip(dn, 0, 255).astype(np.uint8)


def simulate(seed=0, n=300, fps=30.0, size=(960, 540), hidden=((140, 146),), max_yaw=80.0, **kw):
    """A take: dict(frames list of uint8, hat_to_cam (n,4,4), head_to_cam, hat_to_head, camera, hat, hidden mask)."""
    from usdface.capture.hat import default_hat

    hat = default_hat()
    cam = sim_camera(size)
    head = head_trajectory(seed, n, fps, max_yaw=max_yaw)
    h2h = hat_to_head()
    hat_to_cam = head @ h2h
    r = renderer(size)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xF2A]))
    mask = np.zeros(n, bool)
    for a, b in hidden:
        mask[a:b] = True
    frames = [r.frame(hat_to_cam[i], rng, visible=not mask[i], **kw) for i in range(n)]
    return {"frames": frames, "hat_to_cam": hat_to_cam, "head_to_cam": head, "hat_to_head": h2h, "camera": cam,
            "hat": hat, "hidden": mask, "fps": fps}


@functools.lru_cache(maxsize=4)
def renderer(size=(960, 540)) -> HatRenderer:
    from usdface.capture.hat import default_hat

    return HatRenderer(default_hat(), sim_camera(size))


def rotation_error_deg(Ra, Rb) -> np.ndarray:
    """(F,) angle of Ra Rb^T in degrees."""
    d = np.einsum("fij,fkj->fik", Ra, Rb)
    c = np.clip((np.trace(d, axis1=1, axis2=2) - 1) / 2, -1, 1)
    return np.degrees(np.arccos(c))


#: Face features in the head frame (mm): a rough face, for the registration tests.
FACE_FEATURES = {
    "pronasale": (0, -38, 32), "subnasale": (0, -52, 22), "sellion": (0, 0, 14), "glabella": (0, 12, 16),
    "exocanthion_l": (45, 0, -6), "exocanthion_r": (-45, 0, -6), "endocanthion_l": (16, 0, 2),
    "endocanthion_r": (-16, 0, 2), "cheilion_l": (25, -78, 4), "cheilion_r": (-25, -78, 4),
    "labiale_superius": (0, -68, 18), "gnathion": (0, -118, 8), "zygion_l": (66, -22, -30),
    "zygion_r": (-66, -22, -30), "tragion_l": (72, -15, -85), "tragion_r": (-72, -15, -85),
}


@functools.lru_cache(maxsize=1)
def shared_take():
    """The shared 10 s, 30 fps simulated take (960 x 540), rendered once per test process."""
    return simulate(0, 300, size=(960, 540))


@functools.lru_cache(maxsize=1)
def shared_tracked():
    """(raw Track, smoothed Track) of the shared take."""
    from usdface.capture.smooth import smooth_track
    from usdface.capture.track import track_frames

    t = shared_take()
    raw = track_frames(t["frames"], t["hat"], t["camera"], fps=t["fps"], progress=False)
    return raw, smooth_track(raw)


@pytest.fixture(scope="module")
def take():
    """The shared take (import this fixture into a test module: ``from hatsim import take``)."""
    return shared_take()
