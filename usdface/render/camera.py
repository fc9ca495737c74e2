"""``UsdGeomCamera`` to a Mitsuba sensor, and framing cameras for stages that have none.

Conventions (all checked by ``tests/render/test_lights_camera.py``):

- USD's ``focalLength`` and apertures are in tenths of a scene unit
  (``UsdGeom_CameraUnits``); usdface stages are in millimetres, so an 85 mm
  lens on a 24 mm gate is ``focalLength = 850``, ``horizontalAperture = 240``.
  The field of view uses only their ratio, ``fov = 2 atan(aperture / (2 focal))``,
  so the units cancel.
- The aperture window *fits* the image (usdview's default): when the image is
  wider than the aperture the vertical aperture spans the image height, else
  the horizontal aperture spans its width.
- Depth of field (``fStop > 0`` and ``focusDistance > 0``): Mitsuba's
  ``thinlens`` with lens radius ``0.1 * focalLength / (2 fStop)`` scene units
  (the entrance pupil of a lens of that focal length) focused at
  ``focusDistance`` scene units; metersPerUnit does not enter.
- Aperture offsets (``horizontalApertureOffset``/``verticalApertureOffset``, the aperture window's
  centre relative to the optical axis, +x right, +y up, tenths of a unit like the apertures) move
  the principal point: the optical axis lands ``-offset / aperture_span`` of the image from its
  centre (x to the left, y downwards for positive offsets), ``aperture_span`` being the aperture
  that the fit gives the image's width or height. Mitsuba's ``principal_point_offset_x/_y`` are in
  units of the film's width and height (checked against ``Gf.Camera``'s frustum in
  ``tests/render/test_aperture_offset.py``); orthographic cameras shift their view window.
- USD cameras look along their local -Z with +X right; Mitsuba's sensors look
  along +Z with +X to the image's left: the camera-to-world matrix is
  post-multiplied by ``diag(-1, 1, -1)`` (a half turn about Y).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError

#: USD's camera unit: focal length and apertures are in tenths of a scene unit.
LENS_UNIT = 0.1

#: Mitsuba's sensor frame from USD's: a half turn about Y (x -> -x, z -> -z).
USD_TO_MITSUBA_CAMERA = np.diag([-1.0, 1.0, -1.0, 1.0])

#: Mitsuba's principal_point_offset_x/_y against :meth:`CameraInfo.principal_point_offset` (image +x right,
#: +y down), measured by tests/render/test_aperture_offset.py.
PPO_SIGN = (-1.0, -1.0)

#: The default framing: an 85 mm portrait lens on a 24 mm square gate.
PORTRAIT_FOCAL_MM = 85.0
PORTRAIT_GATE_MM = 24.0

#: Where the default camera looks from (direction from the subject, +Z is the face's front).
DEFAULT_VIEW_DIR = (0.4, 0.1, 1.0)


@dataclass
class CameraInfo:
    """A camera read from a stage (or made up to frame it).

    Attributes
    ----------
    path : str or None
        Prim path, None for a default framing camera.
    to_world : (4, 4) float array
        Camera-to-world matrix (column vectors), USD's camera frame (looks along -Z).
    projection : str
        ``perspective`` or ``orthographic``.
    focal_length, horizontal_aperture, vertical_aperture : float
        In tenths of a scene unit, as authored.
    near, far : float
        Clipping range in scene units.
    f_stop, focus_distance : float
        Depth of field when both are > 0.
    """

    path: str | None
    to_world: np.ndarray
    projection: str = "perspective"
    focal_length: float = 50.0
    horizontal_aperture: float = 20.955
    vertical_aperture: float = 15.2908
    near: float = 1.0
    far: float = 1.0e6
    f_stop: float = 0.0
    focus_distance: float = 0.0
    notes: list = field(default_factory=list)
    horizontal_aperture_offset: float = 0.0
    vertical_aperture_offset: float = 0.0

    def image_apertures(self, resolution) -> tuple[float, float]:
        """The apertures (tenths of a unit) the image's width and height span under the fit."""
        w, h = resolution
        if w / h >= self.horizontal_aperture / self.vertical_aperture:
            return self.vertical_aperture * w / h, self.vertical_aperture
        return self.horizontal_aperture, self.horizontal_aperture * h / w

    def principal_point_offset(self, resolution) -> tuple[float, float]:
        """Where the optical axis lands, from the image's centre, in units of the image's width and
        height (+x right, +y down): ``(-hOffset / span_x, vOffset / span_y)``."""
        sx, sy = self.image_apertures(resolution)
        return -self.horizontal_aperture_offset / sx, self.vertical_aperture_offset / sy

    @property
    def aperture_radius(self) -> float:
        """Thin-lens radius in scene units (0 without depth of field)."""
        if self.f_stop <= 0 or self.focus_distance <= 0:
            return 0.0
        return LENS_UNIT * self.focal_length / (2.0 * self.f_stop)

    def fov(self, resolution) -> tuple[float, str]:
        """Mitsuba field of view in degrees and its axis (``x`` or ``y``) for an image of ``resolution``."""
        w, h = resolution
        if w / h >= self.horizontal_aperture / self.vertical_aperture:
            return math.degrees(2 * math.atan(self.vertical_aperture / (2 * self.focal_length))), "y"
        return math.degrees(2 * math.atan(self.horizontal_aperture / (2 * self.focal_length))), "x"

    def metadata(self, resolution) -> dict:
        """Render-settings record of this camera (for EXR metadata)."""
        fov, axis = self.fov(resolution)
        return {"camera": self.path or "(default framing camera)", "projection": self.projection,
                "focalLength": self.focal_length, "horizontalAperture": self.horizontal_aperture,
                "verticalAperture": self.vertical_aperture, "fov": f"{fov:.4f} deg ({axis})",
                "clippingRange": f"{self.near:g} {self.far:g}", "fStop": self.f_stop,
                "apertureOffsets": f"{self.horizontal_aperture_offset:g} {self.vertical_aperture_offset:g}",
                "focusDistance": self.focus_distance}


def usd_matrix(m) -> np.ndarray:
    """A ``Gf.Matrix4d`` (row vectors, translation in the last row) as a (4, 4) column-vector matrix."""
    return np.array(m, dtype=np.float64).T


def read_camera(prim, time) -> CameraInfo:
    """Read a ``UsdGeomCamera`` prim at ``time`` (as authored: :func:`check_camera` checks the values)."""
    from pxr import UsdGeom

    cam = UsdGeom.Camera(prim)
    g = cam.GetCamera(time)
    m = usd_matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
    proj = "orthographic" if cam.GetProjectionAttr().Get(time) == UsdGeom.Tokens.orthographic else "perspective"
    clip = cam.GetClippingRangeAttr().Get(time)
    near, far = (float(x) for x in clip) if clip is not None else (math.nan, math.nan)
    info = CameraInfo(str(prim.GetPath()), m, proj, float(g.focalLength), float(g.horizontalAperture),
                      float(g.verticalAperture), near, far, float(cam.GetFStopAttr().Get(time) or 0.0),
                      float(cam.GetFocusDistanceAttr().Get(time) or 0.0),
                      horizontal_aperture_offset=float(g.horizontalApertureOffset),
                      vertical_aperture_offset=float(g.verticalApertureOffset))
    return info


def _num(x: float) -> str:
    return f"{x:g}"


def check_transform(m, what: str, source=None, *, allow_singular: bool = False) -> None:
    """Raise :class:`UsdFaceError` naming ``what`` (``camera /Shot/Camera``) when the (4, 4) local-to-world
    matrix ``m`` has NaN or infinite entries, or (unless ``allow_singular``) a singular (zero-scale) 3 x 3 part.

    Singular means ``|det| <= 1e-12 * (largest column length)^3``: a scale of zero on some axis (or one
    so small that inverting it for normals and view rays is meaningless).
    """
    m = np.asarray(m, np.float64)
    if not np.isfinite(m).all():
        raise UsdFaceError(f"{what}: its transform has NaN or infinite values (check its xformOps and its parents')",
                           source)
    a = m[:3, :3]
    scale = float(np.max(np.linalg.norm(a, axis=0)))
    if not allow_singular and (scale == 0 or abs(float(np.linalg.det(a))) <= 1e-12 * scale ** 3):
        raise UsdFaceError(f"{what}: its transform is singular (a zero scale; check its xformOps and its parents')",
                           source)


def check_camera(cam: CameraInfo, source=None) -> None:
    """Check a camera's values before Mitsuba sees them; raise :class:`UsdFaceError` naming the stage and prim.

    Focal length (perspective) and apertures must be finite and > 0, the clipping range finite with
    ``0 < near < far``, depth-of-field values finite, the transform finite and not singular.
    """
    what = f"camera {cam.path or '(default framing camera)'}"
    values = {"focalLength": cam.focal_length, "horizontalAperture": cam.horizontal_aperture,
              "verticalAperture": cam.vertical_aperture}
    if cam.projection == "orthographic":
        values.pop("focalLength")
    for name, v in values.items():
        if not (math.isfinite(v) and v > 0):
            raise UsdFaceError(f"{what}: {name} must be a finite number > 0, got {_num(v)}", source)
    near, far = cam.near, cam.far
    if not (math.isfinite(near) and math.isfinite(far)):
        raise UsdFaceError(f"{what}: clippingRange must be finite, got ({_num(near)}, {_num(far)})", source)
    if not 0 < near < far:
        raise UsdFaceError(f"{what}: clippingRange must be (near, far) with 0 < near < far, got "
                           f"({_num(near)}, {_num(far)})", source)
    for name, v in (("fStop", cam.f_stop), ("focusDistance", cam.focus_distance),
                    ("horizontalApertureOffset", cam.horizontal_aperture_offset),
                    ("verticalApertureOffset", cam.vertical_aperture_offset)):
        if not math.isfinite(v):
            raise UsdFaceError(f"{what}: {name} must be finite, got {_num(v)}", source)
    check_transform(cam.to_world, what, source)


#: Peak memory per image pixel of a render, bytes: Mitsuba's film block (RGB, alpha, weight: 5 float32),
#: its developed RGBA image, the float32 copy and the EXR/PNG encoders' buffers (about 35-60 measured).
FILM_BYTES_PER_PIXEL = 64
#: The same for a finished frame (``render``'s default: its auxiliary film, the passes, OIDN's tiles at
#: usdface.render.denoise.MAX_MEMORY_MB, the 15-channel EXR): 2.5 GB peak at 2048 x 2048, measured.
FINISHED_BYTES_PER_PIXEL = 512
#: Default largest image (pixels); the environment variable USDFACE_MAX_PIXELS raises (or lowers) it, and
#: USDFACE_ALLOW_LARGE=1 (which lifts every size limit) multiplies the default by 16.
DEFAULT_MAX_PIXELS = 1 << 25
MAX_PIXELS_ENV = "USDFACE_MAX_PIXELS"


def max_pixels() -> int:
    """The largest image a render may make, in pixels: ``$USDFACE_MAX_PIXELS`` or :data:`DEFAULT_MAX_PIXELS`."""
    import os

    from usdface.contract import ALLOW_LARGE_ENV

    text = os.environ.get(MAX_PIXELS_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_PIXELS * (16 if os.environ.get(ALLOW_LARGE_ENV) == "1" else 1)
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        shown = text if len(text) <= 40 else text[:37] + "..."
        raise UsdFaceError(f"{MAX_PIXELS_ENV}={shown!r} must be a positive whole number of pixels")
    return value


def check_film(width: int, height: int, where: str = "resolution", source=None,
               bytes_per_pixel: int = FILM_BYTES_PER_PIXEL) -> None:
    """Raise :class:`UsdFaceError` when a ``width`` x ``height`` image would need more memory than allowed.

    The bound is on pixels (:func:`max_pixels`); the message's memory at ``bytes_per_pixel`` bytes each
    (:data:`FINISHED_BYTES_PER_PIXEL` for a finished frame).
    """
    w, h = int(width), int(height)
    if w <= 0 or h <= 0:
        raise UsdFaceError(f"{where} must be positive, got {w} x {h}", source)
    limit = max_pixels()
    if w * h > limit:
        gib = w * h * bytes_per_pixel / 2 ** 30
        raise UsdFaceError(f"{where} {w} x {h} is {w * h} pixels (about {gib:.3g} GiB of film), more than the limit "
                           f"of {limit} pixels; use a smaller image or raise it with {MAX_PIXELS_ENV}=N", source)


def _rigid(m: np.ndarray) -> tuple[np.ndarray, bool]:
    """(4, 4) ``m`` with its 3 x 3 part's scale removed (nearest rotation, polar decomposition) and whether
    that part was a uniform scale times a rotation (so that removing the scale changes no view ray)."""
    a = m[:3, :3]
    u, s, vt = np.linalg.svd(a)
    r = u @ vt
    if np.linalg.det(r) < 0:  # a mirror is no rotation: the nearest proper one (and the note)
        r = u @ np.diag([1.0, 1.0, -1.0]) @ vt
    out = m.copy()
    out[:3, :3] = r
    return out, bool(s.max() - s.min() <= 1e-6 * s.max() and np.linalg.det(a) > 0)


def find_camera(stage, path=None, time=None, source=None):
    """The camera to render through: ``path``, else ``/Shot/Camera``, else the first camera (or None).

    Raises
    ------
    UsdFaceError
        When ``path`` is given but is not a camera of the stage (naming the stage file ``source``).
    """
    from pxr import Sdf, UsdGeom

    if path:
        text = str(path)
        prim = None
        if Sdf.Path.IsValidPathString(text) and Sdf.Path(text).IsAbsolutePath() and Sdf.Path(text).IsPrimPath():
            prim = stage.GetPrimAtPath(text)
        if not prim or not prim.IsA(UsdGeom.Camera):
            cams = [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
            shown = text if len(text) <= 60 and text.isprintable() else repr(text[:57]) + "..."
            listed = ", ".join(cams[:5]) + (" ..." if len(cams) > 5 else "")
            raise UsdFaceError(f"no camera at {shown} (cameras in the stage: {listed or 'none'})", source)
        return prim
    shot = stage.GetPrimAtPath("/Shot/Camera")
    if shot and shot.IsA(UsdGeom.Camera):
        return shot
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Camera):
            return prim
    return None


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """(4, 4) camera-to-world matrix of a camera at ``eye`` looking at ``target``.

    The camera looks along its -Z with +Y up, as USD and OpenGL (pyrender) cameras do; when ``up``
    is parallel to the view direction, +X is used to fix the roll.
    """
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-9:
        r = np.cross(f, (1.0, 0.0, 0.0))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, u, -f, eye
    return m


def stage_view(stage, view_dir=None):
    """(view_dir, up) for a stage's up axis: usdface's Y-up default, or its Z-up equivalent (front = -Y)."""
    from pxr import UsdGeom

    d = np.asarray(view_dir if view_dir is not None else DEFAULT_VIEW_DIR, np.float64)
    if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z:
        if view_dir is None:
            d = np.array([d[0], -d[2], d[1]])  # Y-up (x, y, z) -> Z-up (x, -z, y)
        return d, (0.0, 0.0, 1.0)
    return d, (0.0, 1.0, 0.0)


def framing_camera(lo, hi, meters_per_unit=0.001, view_dir=DEFAULT_VIEW_DIR, focal_mm=PORTRAIT_FOCAL_MM,
                   gate_mm=PORTRAIT_GATE_MM, margin=1.15, up=(0.0, 1.0, 0.0)) -> CameraInfo:
    """A perspective camera that frames the box ``lo``..``hi`` from ``view_dir`` (a portrait lens by default).

    Focal length and gate are converted to tenths of a scene unit with ``meters_per_unit``.
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre, radius = (lo + hi) / 2, max(np.linalg.norm(hi - lo) / 2, 1e-6)
    tenth_mm = LENS_UNIT * meters_per_unit * 1000.0  # millimetres per tenth of a scene unit
    focal, gate = focal_mm / tenth_mm, gate_mm / tenth_mm
    half = math.atan(gate / (2 * focal))
    dist = radius * margin / math.sin(half)
    d = np.asarray(view_dir, np.float64)
    d /= np.linalg.norm(d)
    return CameraInfo(None, look_at(centre + d * dist, centre, up), "perspective", focal, gate, gate,
                      max(dist - 3 * radius, dist * 0.01), dist + 3 * radius)


def sensor_dict(cam: CameraInfo, resolution=(512, 512), spp=64, seed=0, pixel_format="rgb",
                rfilter="gaussian") -> dict:
    """The Mitsuba sensor (``perspective``, ``thinlens`` or ``orthographic``) with its film (pixel filter
    ``rfilter``: ``gaussian`` or ``box``) and sampler."""
    w, h = (int(x) for x in resolution)
    check_film(w, h)
    # Mitsuba's sensors refuse scale in their transform; a uniform scale changes no view ray (the rays
    # leave the same point in the same directions), so it is dropped; a shear or non-uniform scale is
    # replaced by the nearest rotation, with a note.
    rigid, uniform = _rigid(np.asarray(cam.to_world, np.float64))
    if not uniform:
        msg = f"camera {cam.path}: its transform has a non-uniform scale, shear or mirror; rendered without it"
        if msg not in cam.notes:
            cam.notes.append(msg)
            warnings.warn(msg, stacklevel=2)
    to_world = rigid @ USD_TO_MITSUBA_CAMERA
    film = {"type": "hdrfilm", "width": w, "height": h, "pixel_format": pixel_format,
            "rfilter": {"type": rfilter}}
    sampler = {"type": "independent", "sample_count": int(spp), "seed": int(seed)}
    common = {"near_clip": float(cam.near), "far_clip": float(cam.far), "film": film, "sampler": sampler}
    if cam.projection == "orthographic":
        # Mitsuba's orthographic view spans local x in [-1, 1] and y in [-1/aspect, 1/aspect].
        if w / h >= cam.horizontal_aperture / cam.vertical_aperture:
            s = LENS_UNIT * cam.vertical_aperture * (w / h) / 2
        else:
            s = LENS_UNIT * cam.horizontal_aperture / 2
        shift = np.eye(4)  # the view window's centre, in the USD camera's frame (x right, y up)
        shift[0, 3] = LENS_UNIT * cam.horizontal_aperture_offset
        shift[1, 3] = LENS_UNIT * cam.vertical_aperture_offset
        to_world = rigid @ shift @ USD_TO_MITSUBA_CAMERA
        return {"type": "orthographic", "to_world": _transform(to_world @ np.diag([s, s, 1.0, 1.0])), **common}
    fov, axis = cam.fov((w, h))
    out = {"type": "perspective", "fov": fov, "fov_axis": axis, "to_world": _transform(to_world), **common}
    ox, oy = cam.principal_point_offset((w, h))
    if ox or oy:
        out["principal_point_offset_x"], out["principal_point_offset_y"] = PPO_SIGN[0] * ox, PPO_SIGN[1] * oy
    if cam.aperture_radius > 0:
        out.update(type="thinlens", aperture_radius=cam.aperture_radius, focus_distance=float(cam.focus_distance))
    return out


def _transform(m):
    import mitsuba as mi

    return mi.ScalarTransform4f(np.ascontiguousarray(m, dtype=np.float64))


def warn_notes(cam: CameraInfo) -> None:
    for note in cam.notes:
        warnings.warn(note, stacklevel=3)
