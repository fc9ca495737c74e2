"""The capture simulator: a subject wearing the target hat, filmed and photographed by a known camera.

Ground truth for the capture stage (calibration, hat tracking, hat-to-head registration):

* :func:`head_trajectory`: natural head motion (turns, nods, tilts, sway) as seeded sums of
  band-limited components between 0.1 and 2 Hz, as head-to-camera transforms (OpenCV frame);
* :func:`place_hat`: the hat's pose on the subject's head (seeded tilt and shift, the band
  resting on the forehead above the brows, pushed out to the head's surface);
* :class:`Rasteriser`: pyrender (EGL on Mesa's llvmpipe) renders of the head (skin), the
  band (dark fabric), the ChArUco targets (textured quads of OpenCV's printable boards) and
  optional occluders (a hand passing in front), through the ideal pinhole camera of
  :func:`usdface.simulators.sensor.pinhole_camera_for`; :func:`usdface.simulators.sensor.photograph`
  turns each render into the camera's photograph (distortion, blur, noise, JPEG);
* :func:`simulate_take` (video), :func:`simulate_stills` (a rotating chair in front of a still
  camera, for the albedo stage), :func:`click_features` (a person's clicks of the face's
  features in a frame), :func:`write_take`.

Frames: the head frame is usdface's (origin between the eyes, Y up, the face looks along +Z,
X the subject's left); the hat frame (:mod:`usdface.io.capture`); the camera frame is OpenCV's
(+X right, +Y down, +Z forward). A head looking straight into the camera is
``diag(1, -1, -1)`` (half a turn about X): its +Z (the face's front) points back at the camera,
its Y up is the image's up (-Y) and its X (the subject's left) is the image's right.
Lengths are millimetres.
"""

from __future__ import annotations

import functools
import os
import pathlib
from dataclasses import dataclass

import numpy as np

from usdface.io.capture import Camera, Hat

#: A head facing the camera: head frame -> OpenCV camera frame (half a turn about X).
FACING = np.diag([1.0, -1.0, -1.0])

#: Skin, fabric and backdrop colours (linear RGB).
SKIN_RGB = (0.62, 0.42, 0.33)
FABRIC_RGB = (0.05, 0.05, 0.06)
BACKDROP_RGB = (0.03, 0.03, 0.035)
#: Printed boards: paper white and ink black (linear reflectance).
PAPER, INK = 0.85, 0.04
#: Texture resolution of the printed boards and their white margin.
TEXTURE_PX_PER_MM = 10.0
BOARD_MARGIN_MM = 4.0

#: Band geometry passed to :func:`usdface.geometry.hat.strap_mesh`.
BAND_MM, BAND_THICKNESS_MM, BAND_GAP_MM = 30.0, 2.0, 4.0


#: pyrender's 8-bit output codes to linear values.
_LINEAR = ((np.arange(256) / 255.0) ** 2.2).astype(np.float32)


def _rng(seed, *tags):
    return np.random.default_rng(np.random.SeedSequence([int(seed), *[int(t) for t in tags]]))


def rotation(yaw=0.0, pitch=0.0, roll=0.0) -> np.ndarray:
    """``Ry(yaw) Rx(pitch) Rz(roll)`` (radians; arrays broadcast): (..., 3, 3).

    In the head frame: +yaw turns the face towards the subject's left (+X), +pitch nods it
    down (+Z towards -Y), +roll tilts the head towards the subject's right shoulder... about +Z.
    """
    yaw, pitch, roll = np.broadcast_arrays(*(np.asarray(a, np.float64) for a in (yaw, pitch, roll)))
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    o, z = np.ones_like(yaw), np.zeros_like(yaw)
    Ry = np.stack([np.stack([cy, z, sy], -1), np.stack([z, o, z], -1), np.stack([-sy, z, cy], -1)], -2)
    Rx = np.stack([np.stack([o, z, z], -1), np.stack([z, cp, -sp], -1), np.stack([z, sp, cp], -1)], -2)
    Rz = np.stack([np.stack([cr, -sr, z], -1), np.stack([sr, cr, z], -1), np.stack([z, z, o], -1)], -2)
    return Ry @ Rx @ Rz


def _rigid(R, t) -> np.ndarray:
    R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
    m = np.zeros(R.shape[:-2] + (4, 4))
    m[..., :3, :3], m[..., :3, 3], m[..., 3, 3] = R, t, 1.0
    return m


# --------------------------------------------------------------------------- motion

def band_limited(rng, times, amplitude, f_lo=0.1, f_hi=2.0, n=8, slope=1.0, window_s=10.0):
    """A seeded smooth signal: ``sum_k a_k sin(2 pi f_k t + phi_k)``, peak ``amplitude``.

    ``f_k`` log-uniform in [f_lo, f_hi], ``a_k`` proportional to ``f_k^-slope`` (slow motion is
    larger), random phases; scaled so that its peak over the first ``window_s`` seconds is
    ``amplitude`` (a short take is a piece of the same motion, not a compressed one).

    Returns
    -------
    (len(times),) float array
    """
    f = np.exp(rng.uniform(np.log(f_lo), np.log(f_hi), n))
    a = f ** -slope * rng.uniform(0.5, 1.0, n)
    phase = rng.uniform(0.0, 2.0 * np.pi, n)
    t = np.asarray(times, np.float64)
    span = float(window_s)
    grid = np.linspace(0.0, span, int(span * 50) + 2)
    peak = np.abs(np.sin(2 * np.pi * grid[:, None] * f + phase) @ a).max()
    return amplitude * (np.sin(2 * np.pi * t[:, None] * f + phase) @ a) / peak


def head_trajectory(seed: int, n_frames: int, fps: float = 30.0, *, yaw_deg: float = 45.0,
                    pitch_deg: float = 15.0, roll_deg: float = 8.0, shift_mm: float = 20.0,
                    distance_mm=(500.0, 900.0), aim_head=(0.0, 25.0, -40.0)) -> np.ndarray:
    """Natural head motion in front of a camera: (F, 4, 4) head-to-camera transforms (OpenCV frame).

    ``R(t) = FACING Ry(yaw) Rx(pitch) Rz(roll)``, each angle a band-limited signal
    (:func:`band_limited`, 0.1-2 Hz; turns slowest, peaks ``yaw_deg``, ``pitch_deg``,
    ``roll_deg``), and the head point ``aim_head`` (about the hat's middle) held at
    ``(dx, dy, D + dz)`` with ``dx, dy, dz`` band-limited of peak ``shift_mm`` and ``D`` drawn
    uniformly so that ``D +- shift`` stays within ``distance_mm``.
    """
    t = np.arange(int(n_frames)) / float(fps)
    return _head_motion(seed, t, int(n_frames) / float(fps), yaw_deg=yaw_deg, pitch_deg=pitch_deg,
                        roll_deg=roll_deg, shift_mm=shift_mm, distance_mm=distance_mm, aim_head=aim_head)


def _head_motion(seed, t, span, yaw_deg=45.0, pitch_deg=15.0, roll_deg=8.0, shift_mm=20.0,
                 distance_mm=(500.0, 900.0), aim_head=(0.0, 25.0, -40.0)):
    rng = _rng(seed, 0x7A4E)
    w = max(10.0, span)
    yaw = np.radians(band_limited(rng, t, yaw_deg, 0.1, 1.0, n=6, slope=1.5, window_s=w))
    pitch = np.radians(band_limited(rng, t, pitch_deg, 0.15, 2.0, n=8, window_s=w))
    roll = np.radians(band_limited(rng, t, roll_deg, 0.1, 2.0, n=8, window_s=w))
    shift = np.stack([band_limited(rng, t, shift_mm, 0.1, 1.5, n=6, window_s=w) for _ in range(3)], axis=1)
    lo, hi = distance_mm
    D = rng.uniform(lo + shift_mm, max(hi - shift_mm, lo + shift_mm))
    R = FACING @ rotation(yaw, pitch, roll)
    centre = shift + np.array([0.0, 0.0, D])
    return _rigid(R, centre - R @ np.asarray(aim_head, np.float64))


# --------------------------------------------------------------------------- the hat on the head

def hat_arrays(hat: Hat):
    """(T, 4, 4) board-to-hat matrices and (T, 2) board sizes of ``hat``'s targets."""
    return (np.array([t.to_hat for t in hat.targets], np.float64),
            np.array([t.board.size_mm for t in hat.targets], np.float64))


def hat_band(hat: Hat):
    """The band and strap mesh of ``hat`` in the hat frame: ``(points (N, 3), faces (M, 3))``."""
    from usdface.geometry.hat import strap_mesh

    return strap_mesh(*hat_arrays(hat), band_mm=BAND_MM, thickness_mm=BAND_THICKNESS_MM, gap_mm=BAND_GAP_MM)


def default_hat() -> Hat:
    """The shipped hat (``resources/capture/hat.json``)."""
    from usdface.files import resource_path
    from usdface.io.capture import read_hat

    return read_hat(resource_path("capture", "hat.json"))


def place_hat(seed: int, head_points, features: dict, hat: Hat, *, seat: str = "forehead",
              brow_clearance_mm: float = 4.0, hair_clearance_mm: float = 3.0, tilt_deg: float = 8.0,
              jitter_deg: float = 2.5, jitter_mm: float = 2.0) -> np.ndarray:
    """Where the hat sits on the head: its (4, 4) hat-to-head transform.

    The band is tipped back by ``tilt_deg`` (front higher, as a band on the forehead sits; level on the
    hair, on the crown) plus seeded jitter on every axis. Its height depends on ``seat``:

    - ``"forehead"``: the front boards' lower edge ``brow_clearance_mm`` (+ jitter) above the
      highest brow feature, the band across the forehead (where a tracking session wears it: the
      boards close to the face's rigid bone);
    - ``"hair"``: as a photo rig seats it, to hide as little skin as possible: the boards' lower edge
      ``hair_clearance_mm`` (+ jitter) above the hairline (the highest point of the head's mask near
      the midline), the band on the hair, the forehead seen.

    Then it is slid along the head's -Z until its inner surface rests on the head: the most
    posterior position at which no head point within the band's height pokes through the band's
    inner ellipse. Above the mask (the hair seat) the head is taken as the mask's top rim (its
    points within 15 mm of the hairline) carried straight up through the band's height: the skull
    behind the hairline curves back, so the band rests a few millimetres off the scalp, as on hair.
    """
    from usdface.geometry.hat import band_ellipse

    if seat not in ("forehead", "hair"):
        raise ValueError(f"place_hat: seat is 'forehead' or 'hair', not {seat!r}")
    rng = _rng(seed, 0x4A7)
    to_hats, sizes = hat_arrays(hat)
    a, b = band_ellipse(to_hats, sizes, BAND_GAP_MM, BAND_THICKNESS_MM)
    tilt = tilt_deg if seat == "forehead" else 0.0  # on the crown a band sits level
    R = rotation(np.radians(rng.normal(0.0, jitter_deg)), np.radians(-tilt + rng.normal(0.0, jitter_deg)),
                 np.radians(rng.normal(0.0, jitter_deg)))
    side = np.abs(-to_hats[:, 1, 2]) < 0.5
    half_board = float(sizes[side, 1].max()) / 2.0
    p = np.asarray(head_points, np.float64)
    z_hi = float(p[:, 2].max())
    if seat == "forehead":
        brow = max(float(v[1]) for k, v in features.items() if k.startswith("brow"))
        y = brow + brow_clearance_mm + half_board + rng.uniform(0.0, 3.0)
    else:
        front = p[(np.abs(p[:, 0]) < 25.0) & (p[:, 2] > z_hi - 60.0)]
        hairline = float((front if len(front) else p)[:, 1].max())
        # the hat's lowest point over the face (its boards, band and strap in front, as tipped by R)
        y = hairline + hair_clearance_mm + rng.uniform(0.0, 3.0) - _lowest_front(hat, R)
        # the scalp above the mask: its top rim carried straight up, through the band's height at any tilt
        rim = p[p[:, 1] > hairline - 15.0]
        heights = y + np.arange(-BAND_MM - 20.0, BAND_MM + 20.0 + 1e-9, 2.5)
        wall = np.repeat(rim, len(heights), axis=0)
        wall[:, 1] = np.tile(heights, len(rim))
        p = np.concatenate([p, wall])
    x = rng.normal(0.0, jitter_mm)
    # only points that can reach the band's height at any candidate position (tilts are small)
    p = p[(np.abs(p[:, 1] - y) < BAND_MM + 0.5 * b) & (p[:, 2] > z_hi - 2.5 * b)]
    zs = np.linspace(z_hi - 2.0 * b, z_hi, 400)  # candidate z of the band's centre in the head frame
    ok = _poking_points(p - [x, y, 0.0], R, zs, a, b, BAND_MM / 2.0) == 0
    if not ok.any():
        raise ValueError("the hat's band is too small for this head")
    z = zs[np.argmax(ok)]  # the first (most posterior) position where nothing pokes through
    return _rigid(R, [x, y, z])


def _lowest_front(hat: Hat, R: np.ndarray) -> float:
    """The lowest height (Y, mm) of the hat's boards, band and strap in its front half (hat frame +Z,
    where the face is), in the hat frame rotated by ``R`` (3, 3)."""
    from usdface.geometry.hat import plate_quads

    boards, _ = plate_quads(*hat_arrays(hat), margin_mm=BOARD_MARGIN_MM)  # the boards with their white margins
    pts = np.concatenate([hat_band(hat)[0], boards]) @ R.T
    front = pts[pts[:, 2] > 0.0]
    return float((front if len(front) else pts)[:, 1].min())


def _poking_points(p, R, zs, a, b, half_height):
    """For each candidate ``zs`` (Z,): how many points ``p`` (N, 3) poke through the band's inner ellipse?

    In the hat frame a point is ``l(z) = (p - z e_z) R = l0 - z r`` (``r`` = R's third row), linear
    in the candidate z; it pokes through where ``|l_y(z)| < half_height`` (within the band's height)
    and ``(l_x / a)^2 + (l_z / b)^2 > 1`` (outside the ellipse). The first is an open interval of z,
    the second the complement of the closed interval between the roots of a quadratic in z, so
    each point's bad set is at most two intervals: they are counted on the sorted candidates with
    a difference array, O(N log Z) instead of the O(N Z) test of every point at every candidate.
    Returns (Z,) int64.
    """
    l0 = np.asarray(p, np.float64) @ R
    r = np.asarray(R, np.float64)[2]
    zs = np.asarray(zs, np.float64)
    Z = len(zs)
    # the slab: |l0_y - z r_y| < h, an open interval (lo, hi) of z (all or nothing when r_y = 0)
    if abs(r[1]) > 1e-12:
        s0, s1 = (l0[:, 1] - half_height) / r[1], (l0[:, 1] + half_height) / r[1]
        lo, hi = np.minimum(s0, s1), np.maximum(s0, s1)
    else:
        inside = np.abs(l0[:, 1]) < half_height
        lo, hi = np.where(inside, -np.inf, np.inf), np.where(inside, np.inf, -np.inf)
    # the ellipse: A z^2 - 2 B z + C <= 1 between its roots e0 <= e1 (none when the discriminant < 0)
    A = (r[0] / a) ** 2 + (r[2] / b) ** 2
    B = l0[:, 0] * r[0] / a ** 2 + l0[:, 2] * r[2] / b ** 2
    C = (l0[:, 0] / a) ** 2 + (l0[:, 2] / b) ** 2
    disc = B * B - A * (C - 1.0)
    root = np.sqrt(np.maximum(disc, 0.0))
    e0 = np.where(disc >= 0, (B - root) / A, np.inf)
    e1 = np.where(disc >= 0, (B + root) / A, np.inf)
    # bad = (lo, hi) minus [e0, e1]: (lo, min(hi, e0)) and (max(lo, e1), hi); open ends, as the test's
    count = np.zeros(Z + 1, np.int64)
    for u, v in ((lo, np.minimum(hi, e0)), (np.maximum(lo, e1), hi)):
        i = np.searchsorted(zs, u, side="right")   # first candidate > u
        j = np.searchsorted(zs, v, side="left")    # first candidate >= v
        keep = i < j
        np.add.at(count, i[keep], 1)
        np.add.at(count, j[keep], -1)
    return np.cumsum(count[:Z])


# --------------------------------------------------------------------------- the printed boards

def board_texture(board, px_per_mm: float = TEXTURE_PX_PER_MM, margin_mm: float = BOARD_MARGIN_MM) -> np.ndarray:
    """The printed board with a white margin: (H, W) uint8, ``px_per_mm`` to scale.

    OpenCV's ``CharucoBoard.generateImage`` of the board (its object points: origin at the
    chessboard's top-left corner, +x along the columns, +y down the rows, as
    :meth:`usdface.io.capture.Board.corners_3d`) framed by ``margin_mm`` of paper.
    """
    import cv2

    from usdface.simulators.calibration import charuco_image

    w, h = (int(round(s * px_per_mm)) for s in board.size_mm)
    m = int(round(margin_mm * px_per_mm))
    img = charuco_image(board, (w, h))
    return cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)


# --------------------------------------------------------------------------- the rasteriser

def _pyrender():
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import pyrender

    return pyrender


@functools.lru_cache(maxsize=2)
def render_head(seed: int, max_faces: int = 40_000, below_mm: float = -170.0):
    """The subject's head for rasterising: the truth skin above the shoulders, decimated.

    Returns (points (V, 3), faces (F, 3)) in the head frame: quadric edge collapse (fast-simplification,
    Garland-Heckbert quadrics, to about ``max_faces`` triangles: it stops after 100 passes; about 0.5 s where
    pymeshlab's filter took 5-6 s). Every truth vertex more than 10 mm above the cut stays within 0.1 mm of
    the decimated surface and every decimated vertex within 0.1 mm of the truth (0.068 mm measured at 40,000
    triangles, tests/simulators/test_capture_sim.py): under a fifth of a pixel at the nearest distance a take
    allows (500 mm, 2.8 px/mm), so the silhouette does not move visibly. The software rasteriser's time grows
    with the triangles (1280 x 720 frames: 1.2 s at 120,000, 0.75 s at 40,000, measured). The cut's own rim (an
    open boundary the quadrics do not pin) may move by a few mm.
    """
    from usdface.simulators.subject import subject_head

    s = subject_head(seed)
    keep = np.all(s.points[s.faces][..., 1] > below_mm, axis=1)
    faces = s.faces[keep]
    used, inv = np.unique(faces, return_inverse=True)
    pts, faces = s.points[used], inv.reshape(-1, 3)
    if len(faces) > max_faces:
        import fast_simplification

        pts, faces = fast_simplification.simplify(np.ascontiguousarray(pts, np.float32),
                                                  np.ascontiguousarray(faces, np.int32),
                                                  target_count=int(max_faces))
    return np.asarray(pts, np.float64), np.asarray(faces, np.int64)


@dataclass
class Lighting:
    """One frame's light: a directional key (camera frame direction it travels along) and ambient fill."""

    key_dir: np.ndarray
    key: float
    ambient: float


def take_lighting(seed: int, n_frames: int, fps: float, vary: bool = True) -> list[Lighting]:
    """Lighting that drifts across a take: the key light's direction swings by about 20 degrees
    and its intensity by +-25 % (band-limited, 0.05-0.3 Hz), the ambient by +-30 %."""
    rng = _rng(seed, 0x11647)
    t = np.arange(int(n_frames)) / float(fps)
    az = np.radians(rng.uniform(-35, 35) + (band_limited(rng, t, 20.0, 0.05, 0.3, n=4) if vary else 0 * t))
    el = np.radians(rng.uniform(15, 40) + (band_limited(rng, t, 10.0, 0.05, 0.3, n=4) if vary else 0 * t))
    key = rng.uniform(2.2, 3.0) * (1.0 + (band_limited(rng, t, 0.25, 0.05, 0.3, n=4) if vary else 0 * t))
    amb = rng.uniform(0.25, 0.35) * (1.0 + (band_limited(rng, t, 0.3, 0.05, 0.3, n=4) if vary else 0 * t))
    # the key comes from the camera's side, above (camera frame: -Y up, +Z away from the camera)
    d = np.stack([-np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)], axis=1)
    return [Lighting(d[i] / np.linalg.norm(d[i]), float(key[i]), float(amb[i])) for i in range(len(t))]


class Rasteriser:
    """pyrender scene of the subject, the hat and occluders seen by an ideal pinhole camera.

    Parameters
    ----------
    head : (points (V, 3), faces (F, 3)), head frame
    hat : Hat
    hat_to_head : (4, 4)
    K : (3, 3) the pinhole render's intrinsics (OpenCV convention, pixel centres at integers)
    size : (W, H) the pinhole render's size
    """

    def __init__(self, head, hat: Hat, hat_to_head, K, size):
        pyrender = _pyrender()
        import trimesh

        self.pyrender = pyrender
        self.size = (int(size[0]), int(size[1]))
        W, H = self.size
        self.scene = pyrender.Scene(bg_color=(*BACKDROP_RGB, 1.0), ambient_light=(0.3, 0.3, 0.3))
        skin = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*SKIN_RGB, 1.0), metallicFactor=0.0,
                                                  roughnessFactor=0.55)
        tm = trimesh.Trimesh(head[0], head[1], process=False)
        self.head_node = self.scene.add(pyrender.Mesh.from_trimesh(tm, material=skin, smooth=True))
        fabric = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*FABRIC_RGB, 1.0), metallicFactor=0.0,
                                                    roughnessFactor=0.9, doubleSided=True)
        bp, bf = hat_band(hat)
        prims = [pyrender.Mesh.from_trimesh(trimesh.Trimesh(bp, bf, process=False), material=fabric,
                                            smooth=False).primitives[0]]
        for t in hat.targets:
            prims.append(self._board_primitive(t))
        self.hat_node = self.scene.add(pyrender.Mesh(prims))
        self.hat_to_head = np.asarray(hat_to_head, np.float64)
        (fx, fy), (cx, cy) = (K[0, 0], K[1, 1]), (K[0, 2], K[1, 2])
        # pyrender's image (rows from the top, as it returns them): the continuous coordinates from the
        # top-left corner are (fx X/Z + cx', fy Y/Z + cy') in OpenCV's camera frame; OpenCV's pixel
        # centres sit at integers (the corner at -0.5), so cx' = cx + 0.5 (tests/simulators/test_capture_sim.py)
        cam = pyrender.IntrinsicsCamera(fx, fy, cx + 0.5, cy + 0.5, znear=20.0, zfar=1e4)
        # the GL camera looks along its -Z with +Y up: diag(1, -1, -1) of OpenCV's
        self.scene.add(cam, pose=np.diag([1.0, -1.0, -1.0, 1.0]))
        self.light = pyrender.DirectionalLight(color=np.ones(3), intensity=3.0)
        self.light_node = self.scene.add(self.light, pose=np.eye(4))
        occ = pyrender.MetallicRoughnessMaterial(baseColorFactor=(*SKIN_RGB, 1.0), metallicFactor=0.0,
                                                 roughnessFactor=0.6)
        sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        self.occluder_mesh = pyrender.Mesh.from_trimesh(sphere, material=occ, smooth=True)
        self.occluder_nodes = []
        self.renderer = pyrender.OffscreenRenderer(W, H)

    def _board_primitive(self, target):
        pyrender = self.pyrender
        img = board_texture(target.board)
        rgb = np.where(img[..., None] > 127, PAPER, INK) * np.ones(3)
        # pyrender reads 8-bit textures as sRGB: store the reflectance in sRGB so it arrives linear
        srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * rgb ** (1 / 2.4) - 0.055)
        tex = pyrender.Texture(source=np.round(srgb * 255).astype(np.uint8), source_channels="RGB",
                               sampler=pyrender.Sampler(magFilter=9729, minFilter=9987))  # LINEAR, LINEAR_MIPMAP_LINEAR
        w, h = target.board.size_mm
        m = BOARD_MARGIN_MM
        corners = np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], np.float64)
        pos = corners @ target.to_hat[:3, :3].T + target.to_hat[:3, 3]
        # pyrender uploads the image's first row at v = 0 and samples GL-style: v runs up the image
        uv = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]])
        normal = np.tile(-target.to_hat[:3, 2], (4, 1))
        # the printed face looks along the board's -Z: (0, 1, 2) runs clockwise seen from there, so flip
        faces = np.array([[0, 2, 1], [0, 3, 2]])
        mat = pyrender.MetallicRoughnessMaterial(baseColorTexture=tex, metallicFactor=0.0, roughnessFactor=0.8,
                                                 baseColorFactor=(1.0, 1.0, 1.0, 1.0))
        return pyrender.Primitive(positions=pos.astype(np.float32), normals=normal.astype(np.float32),
                                  texcoord_0=uv.astype(np.float32), indices=faces.astype(np.uint32), material=mat)

    def render(self, head_to_cam, light: Lighting, occluders=()) -> np.ndarray:
        """One linear render (H, W, 3) float32 in [0, 1] of the head at ``head_to_cam`` (OpenCV frame).

        ``occluders``: (centre (3,), radius) spheres in the camera frame (a hand's stand-in).
        """
        m = np.asarray(head_to_cam, np.float64)
        self.scene.set_pose(self.head_node, m)
        self.scene.set_pose(self.hat_node, m @ self.hat_to_head)
        # the light travels along key_dir (camera frame, OpenCV); a pyrender light shines along its -Z
        d = np.asarray(light.key_dir, np.float64)
        z = -d
        x = np.cross([0.0, 1.0, 0.0], z)
        if np.linalg.norm(x) < 1e-6:
            x = np.array([1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        pose = np.eye(4)
        pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, np.cross(z, x), z
        self.scene.set_pose(self.light_node, pose)
        self.light.intensity = float(light.key)
        self.scene.ambient_light = np.full(3, float(light.ambient))
        for node in self.occluder_nodes:
            self.scene.remove_node(node)
        self.occluder_nodes = []
        for centre, radius in occluders:
            pose = np.diag([radius, radius, radius, 1.0])
            pose[:3, 3] = centre
            self.occluder_nodes.append(self.scene.add(self.occluder_mesh, pose=pose))
        color, _ = self.renderer.render(self.scene)
        # pyrender writes colour ** (1 / 2.2); undo it (a lookup table over the 256 codes)
        return _LINEAR[color]

    def close(self):
        self.renderer.delete()


# --------------------------------------------------------------------------- cameras and occluders

def random_camera(seed: int, size=(1280, 720), focal_px: float = 1400.0) -> Camera:
    """A seeded realistic camera: ``f`` = ``focal_px`` x (width / 1280) within +-7 %, square pixels
    within 0.1 %, the principal point up to 20 px (at 1280 wide) off the centre, k1 in [-0.1, 0.05],
    k2 in [-0.02, 0.06], tangential terms of about 5e-4, no k3."""
    rng = _rng(seed, 0xCA3E4A)
    W, H = (int(v) for v in size)
    s = W / 1280.0
    f = focal_px * s * rng.uniform(0.93, 1.07)
    fy = f * (1.0 + rng.normal(0.0, 0.001))
    cx = (W - 1) / 2.0 + rng.uniform(-20.0, 20.0) * s
    cy = (H - 1) / 2.0 + rng.uniform(-20.0, 20.0) * s
    dist = np.array([rng.uniform(-0.1, 0.05), rng.uniform(-0.02, 0.06), rng.normal(0, 5e-4), rng.normal(0, 5e-4), 0.0])
    return Camera((W, H), (float(f), float(fy)), (float(cx), float(cy)), dist)


def occluder_events(seed: int, n_frames: int, fps: float, per_s: float = 0.2, duration_s=(0.6, 1.2)):
    """Seeded hand passes: a list of (first frame, last frame, direction +-1, height offset mm, depth mm)."""
    rng = _rng(seed, 0x0CC1)
    span = n_frames / float(fps)
    # at least one pass in a take long enough to show one and the clear frames around it
    n = max(1 if span >= 2.0 * duration_s[1] else 0, int(round(span * per_s)))
    events = []
    for _ in range(n):
        d = rng.uniform(*duration_s)
        start = rng.uniform(0.0, max(span - d, 0.0))
        events.append((int(start * fps), int(min((start + d) * fps, n_frames - 1)), float(rng.choice([-1.0, 1.0])),
                       float(rng.uniform(-40.0, 40.0)), float(rng.uniform(90.0, 160.0))))
    return events


def occluders_at(events, k: int, hat_centre_cam) -> list:
    """The occluding spheres (camera frame) of frame ``k``: a palm (45 mm) and two fingers (22 mm)
    sweeping 500 mm across in front of the hat's centre during each event."""
    out = []
    for first, last, direction, dy, depth in events:
        if first <= k <= last:
            s = (k - first) / max(last - first, 1)
            c = np.asarray(hat_centre_cam, np.float64) + [direction * (500.0 * s - 250.0), dy, -depth]
            out += [(c, 45.0), (c + [0.0, -55.0, 0.0], 22.0), (c + [25.0, -50.0, 0.0], 22.0)]
    return out


# --------------------------------------------------------------------------- the take

def _trajectory(seed, n_frames, fps, times=None, **kw):
    """head_trajectory at arbitrary times (for sub-frame motion blur), same motion as the frames'."""
    if times is None:
        return head_trajectory(seed, n_frames, fps, **kw)
    return _head_motion(seed, np.asarray(times, np.float64), n_frames / float(fps), **kw)


def simulate_take(seed: int = 0, n_frames: int = 300, fps: float = 30.0, size=(1280, 720), camera: Camera | None = None,
                  hat: Hat | None = None, occlusions: bool = True, motion_blur: bool = False, *, supersample: int = 1,
                  noise: float = 0.008, jpeg_quality: int | None = 90, blur_px: float = 0.5, shutter: float = 0.5,
                  sub_frames: int = 3, vary_light: bool = True, trajectory: dict | None = None) -> dict:
    """A simulated take of the subject wearing the hat.

    Parameters
    ----------
    seed : int
        Subject (:func:`usdface.simulators.subject.subject_head`), hat placement, motion, lighting,
        occluders and noise all follow from it.
    n_frames, fps : the take's length and rate
    size : (W, H) of the frames (when ``camera`` is None)
    camera : the camera (default :func:`random_camera`)
    hat : the hat (default :func:`default_hat`)
    occlusions : hands passing in front of the hat (about one pass per 5 s)
    motion_blur : average ``sub_frames`` renders over the open ``shutter`` (fraction of a frame)
    supersample, noise, jpeg_quality, blur_px : the render and the sensor (:func:`usdface.simulators.sensor.photograph`);
        the rasteriser already antialiases with 4x MSAA, so 1 (the default) halves the time of 2 and keeps
        corners within 0.3 px (tests/simulators/test_capture_sim.py)
    trajectory : keyword arguments of :func:`head_trajectory`

    Returns
    -------
    dict with ``frames`` (an iterator of (H, W, 3) uint8 RGB frames, rendered lazily; each frame's
    noise is seeded by its index, so any frame is reproducible), ``n_frames`` and ``truth``: dict
    ``head_to_cam`` (F, 4, 4) at each frame's mid-exposure, ``hat_to_head`` (4, 4), ``camera``,
    ``hat``, ``subject`` (the :class:`usdface.simulators.subject.Subject`), ``fps``, ``occluded`` (F,) bool
    (an occluder was in view), ``seed``.
    """
    from usdface.simulators.subject import subject_head

    camera = camera or random_camera(seed, size)
    hat = hat or default_hat()
    subject = subject_head(seed)
    hat_to_head = place_hat(seed, subject.points, subject.features, hat)
    kw = dict(trajectory or {})
    head_to_cam = head_trajectory(seed, n_frames, fps, **kw)
    events = occluder_events(seed, n_frames, fps) if occlusions else []
    occluded = np.array([bool(occluders_at(events, k, np.zeros(3))) for k in range(n_frames)], bool)
    lights = take_lighting(seed, n_frames, fps, vary_light)
    truth = {"head_to_cam": head_to_cam, "hat_to_head": hat_to_head, "camera": camera, "hat": hat,
             "subject": subject, "fps": float(fps), "occluded": occluded, "events": events, "seed": int(seed)}

    def frames():
        from usdface.simulators import sensor

        K, psize = sensor.pinhole_camera_for(camera, supersample)
        maps = sensor.distortion_map(camera, K, psize, supersample=supersample)
        ras = Rasteriser(render_head(seed), hat, hat_to_head, K, psize)
        try:
            for k in range(n_frames):
                if motion_blur and sub_frames > 1:
                    dt = (np.arange(sub_frames) + 0.5) / sub_frames - 0.5
                    poses = _trajectory(seed, n_frames, fps, (k + shutter * dt) / fps, **kw)
                else:
                    poses = head_to_cam[k:k + 1]
                img = None
                for pose in poses:
                    occ = occluders_at(events, k, (pose @ hat_to_head)[:3, 3])
                    r = ras.render(pose, lights[k], occ)
                    img = r if img is None else img + r
                img /= len(poses)
                yield sensor.photograph(img, camera, K, _rng(seed, 0xF4A3E, k), noise=noise,
                                        jpeg_quality=jpeg_quality, blur_px=blur_px, maps=maps)
        finally:
            ras.close()

    return {"frames": frames(), "n_frames": int(n_frames), "truth": truth}


# --------------------------------------------------------------------------- clicked landmarks

def hat_mesh_head(hat: Hat, hat_to_head):
    """The hat's band, strap and board quads (with margins) as one mesh in the head frame."""
    bp, bf = hat_band(hat)
    pts, faces = [bp], [bf]
    n = len(bp)
    m = BOARD_MARGIN_MM
    for t in hat.targets:
        w, h = t.board.size_mm
        q = np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], np.float64)
        pts.append(q @ t.to_hat[:3, :3].T + t.to_hat[:3, 3])
        faces.append(np.array([[0, 2, 1], [0, 3, 2]]) + n)
        n += 4
    p = np.concatenate(pts)
    M = np.asarray(hat_to_head, np.float64)
    return p @ M[:3, :3].T + M[:3, 3], np.concatenate(faces)


class _FeatureScene:
    """What :func:`visible_features` needs of a subject and its hat, whatever the pose (head frame): the
    features (names, (n, 3) points), their triangles' normals, and a ray caster over the skin and the hat."""

    def __init__(self, subject, hat: Hat, hat_to_head):
        from usdface.geometry.query import RayCaster, closest_points, face_normals

        self.names = list(subject.features)
        self.points = np.array([subject.features[k] for k in self.names], np.float64).reshape(-1, 3)
        _, face, _, _ = closest_points(self.points, subject.points, subject.faces)
        self.normals = face_normals(subject.points, subject.faces[face])
        hp, hf = hat_mesh_head(hat, hat_to_head)
        self.caster = RayCaster(np.concatenate([subject.points, hp]),
                                np.concatenate([subject.faces, hf + len(subject.points)]))


def visible_features(subject, hat: Hat, hat_to_head, head_to_cam, camera: Camera, occluders=(), margin_px=2.0,
                     scene: _FeatureScene | None = None):
    """Which of ``subject.features`` a camera sees: in the image, facing it, and not hidden.

    Facing: the skin's normal at the feature (its triangle's) points towards the camera. Hidden:
    a ray from the camera's centre to the feature meets the head, the hat or an occluding sphere
    (camera frame ``(centre, radius)``) more than 0.5 mm before it. ``scene``: the subject's and hat's
    :class:`_FeatureScene`, made once for several poses (built here when None).

    Returns
    -------
    names : list of str
    uv : (n, 2) float array, the true (distorted) pixel positions of the visible features
    """
    scene = scene or _FeatureScene(subject, hat, hat_to_head)
    p, n = scene.points, scene.normals
    M = np.asarray(head_to_cam, np.float64)
    eye = np.linalg.inv(M)[:3, 3]  # the camera's centre in the head frame
    ray = p - eye
    dist = np.linalg.norm(ray, axis=1)
    facing = np.einsum("ij,ij->i", n, -ray) > 0
    t, _, _ = scene.caster.intersect(np.tile(eye, (len(p), 1)), ray / dist[:, None])
    clear = t >= dist - 0.5
    pc = p @ M[:3, :3].T + M[:3, 3]
    for centre, radius in occluders:  # ray-sphere tests in the camera frame (rays from the origin)
        d = pc / np.linalg.norm(pc, axis=1, keepdims=True)
        b = d @ np.asarray(centre, np.float64)
        disc = b * b - (np.dot(centre, centre) - radius * radius)
        near = b - np.sqrt(np.maximum(disc, 0.0))
        clear &= ~((disc > 0) & (near > 0) & (near < np.linalg.norm(pc, axis=1)))
    uv = camera.project(pc)
    W, H = camera.image_size
    inside = (pc[:, 2] > 0) & np.all(uv >= -0.5 + margin_px, axis=1) & (uv[:, 0] < W - 0.5 - margin_px) & (
        uv[:, 1] < H - 0.5 - margin_px)
    keep = facing & clear & inside
    return [k for k, v in zip(scene.names, keep) if v], uv[keep]


def click_frames(truth: dict, n: int = 1) -> list[int]:
    """The ``n`` frames a person would click on: in each of ``n`` equal parts of the take, the frame
    whose face looks most directly into the camera, with no occluder in view."""
    M = truth["head_to_cam"]
    front = M[:, :3, 2]  # the face's +Z in the camera frame
    centre = M[:, :3, 3] / np.linalg.norm(M[:, :3, 3], axis=1, keepdims=True)
    score = -np.einsum("ij,ij->i", front, centre)  # 1: looking straight into the lens
    score = np.where(truth["occluded"], -2.0, score)
    parts = np.array_split(np.arange(len(M)), max(int(n), 1))
    return [int(part[np.argmax(score[part])]) for part in parts if len(part)]


def click_features(truth: dict, frames, rng, sigma_px: float = 1.0, max_px: float = 2.0) -> dict:
    """Clicked landmarks: the visible features' true pixels plus a person's error.

    The error is Gaussian (``sigma_px`` per axis) truncated to a ``max_px`` radius (redrawn).

    Returns
    -------
    dict ``{"units": "px", "frames": [{"frame": k, "points": {name: [u, v]}}]}`` (clicks.json)
    """
    out = []
    scene = _FeatureScene(truth["subject"], truth["hat"], truth["hat_to_head"]) if len(frames) else None
    for k in frames:
        M = truth["head_to_cam"][k]
        occ = occluders_at(truth["events"], k, (M @ truth["hat_to_head"])[:3, 3])
        names, uv = visible_features(truth["subject"], truth["hat"], truth["hat_to_head"], M, truth["camera"], occ,
                                     scene=scene)
        err = rng.normal(0.0, sigma_px, uv.shape)
        for _ in range(20):
            bad = np.linalg.norm(err, axis=1) > max_px
            if not bad.any():
                break
            err[bad] = rng.normal(0.0, sigma_px, (int(bad.sum()), 2))
        err[np.linalg.norm(err, axis=1) > max_px] = 0.0
        clicked = uv + err
        out.append({"frame": int(k), "points": {n: [round(float(u), 3), round(float(v), 3)]
                                                for n, (u, v) in zip(names, clicked)}})
    return {"units": "px", "frames": out}


# --------------------------------------------------------------------------- stills

def chair_poses(seed: int, n: int = 15, yaw_deg=(-70.0, 70.0), distance_mm: float = 850.0,
                axis_head=(0.0, 0.0, -90.0), height_mm: float = -25.0) -> np.ndarray:
    """(n, 4, 4) head-to-camera transforms of a subject on a rotating chair before a still camera.

    The chair turns about a vertical axis through ``axis_head`` (head frame, behind the eyes);
    the yaws are evenly spaced over ``yaw_deg`` with +-2 degrees of jitter, with small seeded
    pitch (sd 3 degrees) and roll (sd 2) of the head, the axis ``distance_mm`` from the camera and
    ``height_mm`` along the camera's +Y (down) from its optical axis.
    """
    rng = _rng(seed, 0xC4A1)
    yaw = np.linspace(np.radians(yaw_deg[0]), np.radians(yaw_deg[1]), int(n)) + np.radians(rng.uniform(-2, 2, n))
    pitch, roll = np.radians(rng.normal(0, 3, n)), np.radians(rng.normal(0, 2, n))
    R = FACING @ rotation(yaw, pitch, roll)
    a = np.asarray(axis_head, np.float64)
    centre = np.array([0.0, height_mm, distance_mm]) + rng.normal(0, 3, (n, 3))
    return _rigid(R, centre - R @ a)


def simulate_stills(seed: int = 0, n: int = 15, size=(1600, 1200), camera: Camera | None = None,
                    hat: Hat | None = None, *, yaw_deg=(-70.0, 70.0), supersample: int = 2, noise: float = 0.004,
                    jpeg_quality: int | None = 95, blur_px: float = 0.4) -> dict:
    """Still photographs of the subject (wearing the same hat as :func:`simulate_take` of ``seed``) on a
    rotating chair through ``n`` yaws in ``yaw_deg``, before a stationary camera, under fixed light.

    Returns
    -------
    dict ``images`` (list of (H, W, 3) uint8 RGB) and ``truth``: dict ``head_to_cam`` (n, 4, 4),
    ``yaw_deg`` (n,), ``hat_to_head``, ``camera`` (default: a seeded still camera, f about 1.1 x
    the image width), ``hat``, ``subject``
    """
    from usdface.simulators import sensor
    from usdface.simulators.subject import subject_head

    camera = camera or random_camera(int(seed) + 7919, size, focal_px=1750.0 * 1280.0 / max(size[0], 1) *
                                     size[0] / 1600.0)
    hat = hat or default_hat()
    subject = subject_head(seed)
    hat_to_head = place_hat(seed, subject.points, subject.features, hat)
    poses = chair_poses(seed, n, yaw_deg)
    K, psize = sensor.pinhole_camera_for(camera, supersample)
    maps = sensor.distortion_map(camera, K, psize, supersample=supersample)
    light = take_lighting(seed + 104729, 1, 1.0, vary=False)[0]
    ras = Rasteriser(render_head(seed), hat, hat_to_head, K, psize)
    images = []
    try:
        for k, pose in enumerate(poses):
            img = ras.render(pose, light)
            images.append(sensor.photograph(img, camera, K, _rng(seed, 0x57111, k), noise=noise,
                                            jpeg_quality=jpeg_quality, blur_px=blur_px, maps=maps))
    finally:
        ras.close()
    yaw = np.degrees(np.arctan2(poses[:, 0, 2], -poses[:, 2, 2]))
    return {"images": images, "truth": {"head_to_cam": poses, "yaw_deg": yaw, "hat_to_head": hat_to_head,
                                        "camera": camera, "hat": hat, "subject": subject}}


# --------------------------------------------------------------------------- writing

def write_take(out, frames, fps: float = 30.0) -> pathlib.Path:
    """Write frames as an mp4 (``out`` ends in .mp4 or .avi: cv2.VideoWriter, 'mp4v') or as PNG files
    ``frame_00000.png ...`` in the folder ``out`` (any other name). Frames are RGB uint8 (or gray).
    Returns ``out``; the number of frames written is ``len`` of what was iterated."""
    import cv2

    out = pathlib.Path(out)
    writer = None
    count = 0
    try:
        for img in frames:
            bgr = img[..., ::-1] if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            if out.suffix.lower() in (".mp4", ".avi"):
                if writer is None:
                    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                                             (bgr.shape[1], bgr.shape[0]))
                    if not writer.isOpened():
                        raise OSError(f"{out}: OpenCV cannot write this video")
                writer.write(np.ascontiguousarray(bgr))
            else:
                out.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(out / f"frame_{count:05d}.png"), np.ascontiguousarray(bgr))
            count += 1
    finally:
        if writer is not None:
            writer.release()
    return out


def truth_dict(truth: dict, files=None) -> dict:
    """The JSON-able ground truth of a take or of stills (transforms as nested lists, mm)."""
    d = {"usdface": "capture-truth", "units": "mm", "camera_frame": "opencv (+X right, +Y down, +Z forward)",
         "head_frame": "origin between the eyes, Y up, the face looks along +Z, X the subject's left",
         "head_to_cam": np.asarray(truth["head_to_cam"]).round(9).tolist(),
         "hat_to_head": np.asarray(truth["hat_to_head"]).round(9).tolist(),
         "camera": truth["camera"].to_dict(), "subject_seed": int(truth["subject"].seed)}
    if "fps" in truth:
        d["fps"] = float(truth["fps"])
    if "occluded" in truth:
        d["occluded"] = [bool(x) for x in truth["occluded"]]
    if "yaw_deg" in truth:
        d["yaw_deg"] = [round(float(x), 6) for x in truth["yaw_deg"]]
    if files is not None:
        d["files"] = list(files)
    return d
