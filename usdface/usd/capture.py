"""The capture's USD: the calibrated camera (this part, at the top) and the head-motion layer (below its banner).

# ---- camera (a calibrated camera.json as a UsdGeomCamera)

A :class:`usdface.io.capture.Camera` is a pinhole camera in pixels; a ``UsdGeomCamera`` is a
pinhole camera on a film back. The film back is nominal (:data:`NOMINAL_APERTURE_MM` wide): only
the ratios ``aperture / focal length`` matter, ``horizontalAperture / focalLength = W / fx`` and
``verticalAperture / focalLength = H / fy`` (so non-square pixels are kept). The principal point
becomes the aperture offsets (the film window's centre relative to the lens axis, USD's +x right
and +y up, in the aperture's units):

    horizontalApertureOffset = horizontalAperture * (W / 2 - (cx + 0.5)) / W
    verticalApertureOffset   = verticalAperture   * ((cy + 0.5) - H / 2) / H

(OpenCV's pixel centres are at integers, the image spans ``-0.5 .. W - 0.5``; its y runs down.)
``tests/usd/test_capture_camera.py`` checks the signs against ``Gf.Camera``'s own frustum.
Focal length and apertures are in tenths of a scene unit (millimetres here: ``UsdGeom_CameraUnits``,
:mod:`usdface.render.camera`). Lens distortion has no UsdGeomCamera attribute: it stays in
``camera.json`` (the tools that need it undistort), and is recorded in the prim's ``customData``
(``usdface:camera``) for information only.

The camera's placement ``cam_to_world`` is given in OpenCV's camera frame (+X right, +Y down,
+Z forward); USD's camera frame (+Y up, looking down -Z) is ``diag(1, -1, -1)`` of it.
"""

from __future__ import annotations

import json
import os

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.capture import Camera
from usdface.usd import stage as usdstage

#: The nominal film back's width (mm): a full-frame sensor; any width gives the same projection.
NOMINAL_APERTURE_MM = 36.0
#: USD's camera unit: tenths of a scene unit.
LENS_UNIT = 0.1
#: OpenCV camera frame -> USD camera frame (and back: it is its own inverse).
CV_TO_USD_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])


def camera_attributes(camera: Camera) -> dict:
    """The UsdGeomCamera attribute values of ``camera`` (focal length and apertures in tenths of a mm)."""
    w, h = camera.image_size
    (fx, fy), (cx, cy) = camera.focal_px, camera.principal_px
    h_ap = NOMINAL_APERTURE_MM / LENS_UNIT
    focal = h_ap * fx / w
    v_ap = focal * h / fy
    return {"focalLength": float(focal), "horizontalAperture": float(h_ap), "verticalAperture": float(v_ap),
            "horizontalApertureOffset": float(h_ap * (w / 2.0 - (cx + 0.5)) / w),
            "verticalApertureOffset": float(v_ap * ((cy + 0.5) - h / 2.0) / h)}


def write_camera(stage, path: str, camera: Camera, cam_to_world=None, near: float = 10.0, far: float = 1.0e5):
    """Define a ``UsdGeomCamera`` at ``path`` for a calibrated camera.

    Parameters
    ----------
    stage : Usd.Stage
    path : prim path (e.g. ``/Capture/Camera``)
    camera : the calibrated camera (its distortion goes into customData only)
    cam_to_world : (4, 4) float array, the OpenCV camera frame to world (mm); identity when None
    near, far : clipping range, scene units

    Returns
    -------
    UsdGeom.Camera
    """
    from pxr import Gf, UsdGeom, Vt

    parent = path.rsplit("/", 1)[0]
    if parent and not stage.GetPrimAtPath(parent):
        UsdGeom.Scope.Define(stage, parent)
    cam = UsdGeom.Camera.Define(stage, path)
    for name, value in camera_attributes(camera).items():
        cam.GetPrim().GetAttribute(name).Set(value)
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    cam.CreateClippingRangeAttr(Gf.Vec2f(float(near), float(far)))
    m = np.eye(4) if cam_to_world is None else np.asarray(cam_to_world, np.float64)
    usd = m @ CV_TO_USD_CAMERA  # column vectors: x_world = M_cv diag(1,-1,-1) x_usd
    cam.AddTransformOp().Set(Gf.Matrix4d(usd.T.tolist()))  # Gf matrices are row-vector (transposed)
    info = {"imageSize": Vt.IntArray([int(v) for v in camera.image_size]),
            "focalPx": Vt.DoubleArray([float(v) for v in camera.focal_px]),
            "principalPx": Vt.DoubleArray([float(v) for v in camera.principal_px]),
            "distortion": {n: float(v) for n, v in zip(("k1", "k2", "p1", "p2", "k3"), camera.distortion)},
            "note": "lens distortion is not part of UsdGeomCamera: camera.json holds it; tools undistort"}
    if np.isfinite(camera.rms_px):
        info["rmsPx"] = float(camera.rms_px)
    cam.GetPrim().SetCustomDataByKey("usdface:camera", info)
    return cam


def camera_from_usd(usd_camera, image_size: tuple[int, int], time=None) -> Camera:
    """The pinhole :class:`Camera` (no distortion) a ``UsdGeomCamera`` projects, for images of ``image_size``.

    The inverse of :func:`camera_attributes`: ``fx = W focalLength / horizontalAperture``,
    ``cx = W / 2 - 0.5 - horizontalApertureOffset W / horizontalAperture``, likewise for y with the
    sign of the offset flipped (USD's y is up).
    """
    from pxr import Usd

    t = Usd.TimeCode.Default() if time is None else time
    prim = usd_camera.GetPrim()
    get = lambda name: float(prim.GetAttribute(name).Get(t))  # noqa: E731
    focal, h_ap, v_ap = get("focalLength"), get("horizontalAperture"), get("verticalAperture")
    ox, oy = get("horizontalApertureOffset"), get("verticalApertureOffset")
    w, h = int(image_size[0]), int(image_size[1])
    return Camera((w, h), (w * focal / h_ap, h * focal / v_ap), (w / 2.0 - 0.5 - ox * w / h_ap,
                                                                h / 2.0 - 0.5 + oy * h / v_ap))


def cam_to_world_from_usd(usd_camera, time=None) -> np.ndarray:
    """(4, 4) float array: the camera's OpenCV frame to world (column vectors), from its local-to-world transform."""
    from pxr import Usd

    t = Usd.TimeCode.Default() if time is None else time
    m = np.array(usd_camera.ComputeLocalToWorldTransform(t), np.float64).T
    return m @ CV_TO_USD_CAMERA


# ---- head motion

#: Prim paths and attribute names of the head-motion layer.
CAPTURE = "/Capture"
CAPTURE_CAMERA = "/Capture/Camera"
TRACK_CORNERS = "usdface:track:corners"
TRACK_RMS = "usdface:track:rmsPx"
TRACK_INTERPOLATED = "usdface:track:interpolated"
#: The same figures of a head motion stabilised from motion-capture markers (the motion stage's head layer):
#: stabilising markers used, the rigid fit's RMS in millimetres, filled frames.
STABILISE_MARKERS = "usdface:stabilise:markers"
STABILISE_RMS = "usdface:stabilise:rmsMm"
STABILISE_INTERPOLATED = "usdface:stabilise:interpolated"
CAPTURE_FILES = "usdface:capture:files"
#: The stills the track stage found no hat in (uniform string[]): left out of the poses, named so that the
#: albedo stage leaves them out too instead of taking them for photographs of another session.
CAPTURE_UNTRACKED = "usdface:capture:untracked"
#: The hat-to-head registration (head frame -> hat frame), uniform matrix4d on /Face (row-vector USD order).
TRACK_HEAD_TO_HAT = "usdface:track:headToHat"
CAMERA_JSON = "usdface:camera:json"


def _write_camera_min(stage, path: str, camera: Camera, cam_to_world: np.ndarray, near: float = 10.0,
                      far: float = 1e5):
    """The calibrated camera (:func:`write_camera`) with the whole camera.json kept in ``usdface:camera:json``
    (distortion included), which :func:`read_head_motion` reads back."""
    from pxr import Sdf

    cam = write_camera(stage, path, camera, cam_to_world, near=near, far=far)
    cam.GetPrim().CreateAttribute(CAMERA_JSON, Sdf.ValueTypeNames.String, custom=True).Set(
        json.dumps(camera.to_dict(), sort_keys=True))
    return cam


def write_head_motion(stage, times, head_to_world, quality: dict, rate: float, files=None, camera: Camera | None = None,
                      cam_to_world: np.ndarray | None = None, source: str = "track", head_to_hat=None,
                      untracked=None):
    """Author the head's rigid motion on ``/Face`` of ``stage`` (a :func:`usdface.usd.stage.new_stage`).

    ``/Face`` gets ``xformOp:translate`` (double3) and ``xformOp:orient`` (quatd) time-sampled at
    ``times``, so USD's interpolation between samples (linear, slerp) is rigid; the quality
    attributes ``usdface:track:corners`` (int), ``usdface:track:rmsPx`` (float, -1 where the frame
    had no pose) and ``usdface:track:interpolated`` (bool) are time-sampled alongside;
    ``usdface:capture:files`` (uniform string[], element i is time code i) names the frames'
    files. The layer's ``timeCodesPerSecond``/``framesPerSecond`` are ``rate`` (stills: 1, one time
    code a photograph), start and end the first and last time. With ``camera``, ``/Capture/Camera``
    is the calibrated camera at ``cam_to_world`` (OpenCV camera frame).

    Parameters
    ----------
    times : (F,) float time codes
    head_to_world : (F, 4, 4) rigid transforms (mm)
    quality : dict with ``corners`` (F,) int, ``rms_px`` (F,) float, ``interpolated`` (F,) bool
    rate : time codes per second (0 or None for stills: 1 is written)
    head_to_hat : (4, 4), optional: the hat-to-head registration (head frame -> hat frame), written as
        ``usdface:track:headToHat`` so that the albedo stage can place the hat's geometry on the face
    source : ``"track"`` (the capture stage: corners and pixels) or ``"stabilise"`` (the motion stage's
        markers: ``quality`` holds ``markers`` (F,) int and ``rms_mm`` (F,) float, written as
        ``usdface:stabilise:markers`` / ``rmsMm`` / ``interpolated``)
    untracked : names of the stills with no hat pose, left out (``usdface:capture:untracked``), or None
    """
    from pxr import Gf, Sdf, UsdGeom, Vt
    from scipy.spatial.transform import Rotation

    times = np.asarray(times, np.float64).reshape(-1)
    M = np.asarray(head_to_world, np.float64).reshape(-1, 4, 4)
    if len(times) != len(M) or not len(times):
        raise ValueError("times and head_to_world must have the same, non-zero length")
    layer = stage.GetRootLayer()
    rate = float(rate) if rate else 1.0
    stage.SetTimeCodesPerSecond(rate)
    stage.SetFramesPerSecond(rate)
    stage.SetStartTimeCode(float(times[0]))
    stage.SetEndTimeCode(float(times[-1]))
    face = UsdGeom.Xform(stage.GetPrimAtPath("/Face"))
    translate = face.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble)
    orient = face.AddOrientOp(UsdGeom.XformOp.PrecisionDouble)
    prim = face.GetPrim()
    q = Rotation.from_matrix(M[:, :3, :3]).as_quat()  # (x, y, z, w)
    # continuous signs: USD slerps along the shorter arc anyway, but the samples read back smoothly
    flips = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
    q[1:] *= np.where(np.cumprod(np.where(flips, -1.0, 1.0)) < 0, -1.0, 1.0)[:, None]
    if source not in ("track", "stabilise"):
        raise ValueError(f"source must be 'track' or 'stabilise', not {source!r}")
    names = ((TRACK_CORNERS, TRACK_RMS, TRACK_INTERPOLATED) if source == "track" else
             (STABILISE_MARKERS, STABILISE_RMS, STABILISE_INTERPOLATED))
    for name, tn in zip(names, (Sdf.ValueTypeNames.Int, Sdf.ValueTypeNames.Float, Sdf.ValueTypeNames.Bool)):
        prim.CreateAttribute(name, tn, custom=True)
    count_key, rms_key = ("corners", "rms_px") if source == "track" else ("markers", "rms_mm")
    corners = np.asarray(quality.get(count_key, np.zeros(len(times))), np.int64)
    rms = np.nan_to_num(np.asarray(quality.get(rms_key, np.full(len(times), -1.0)), np.float64), nan=-1.0)
    interp = np.asarray(quality.get("interpolated", np.zeros(len(times), bool)), bool)
    tp, op = translate.GetAttr().GetPath(), orient.GetAttr().GetPath()
    cp, rp, ip = (prim.GetPath().AppendProperty(n) for n in names)
    # Sdf's per-sample setter (USD has no bulk time-sample setter in Python; ~3 us a sample)
    for i, t in enumerate(times.tolist()):
        layer.SetTimeSample(tp, t, Gf.Vec3d(*M[i, :3, 3].tolist()))
        x, y, z, w = q[i].tolist()
        layer.SetTimeSample(op, t, Gf.Quatd(w, x, y, z))
        layer.SetTimeSample(cp, t, int(corners[i]))
        layer.SetTimeSample(rp, t, float(rms[i]))
        layer.SetTimeSample(ip, t, bool(interp[i]))
    if files is not None:
        prim.CreateAttribute(CAPTURE_FILES, Sdf.ValueTypeNames.StringArray, custom=True,
                             variability=Sdf.VariabilityUniform).Set(Vt.StringArray([str(f) for f in files]))
    if untracked:
        prim.CreateAttribute(CAPTURE_UNTRACKED, Sdf.ValueTypeNames.StringArray, custom=True,
                             variability=Sdf.VariabilityUniform).Set(Vt.StringArray([str(f) for f in untracked]))
    if head_to_hat is not None:
        prim.CreateAttribute(TRACK_HEAD_TO_HAT, Sdf.ValueTypeNames.Matrix4d, custom=True,
                             variability=Sdf.VariabilityUniform).Set(usdstage.gf_matrix(head_to_hat))
    if camera is not None:
        UsdGeom.Scope.Define(stage, CAPTURE)
        _write_camera_min(stage, CAPTURE_CAMERA, camera, np.eye(4) if cam_to_world is None else cam_to_world)
    return face


def read_head_motion(path: str | os.PathLike) -> dict:
    """Read a head-motion layer written by :func:`write_head_motion`.

    Returns
    -------
    dict with ``times`` (F,), ``head_to_world`` (F, 4, 4), ``corners`` (F,), ``rms_px`` (F,),
    ``interpolated`` (F,), ``files`` (list or None), ``untracked`` (list, maybe empty), ``rate``, ``camera``
    (Camera or None),
    ``cam_to_world`` ((4, 4) OpenCV camera frame, or None), ``head_to_hat`` ((4, 4) or None) and ``source`` (``track``; ``stabilise`` for the
    motion stage's layer, which adds ``markers`` (F,) and ``rms_mm`` (F,))
    """
    from pxr import UsdGeom
    from scipy.spatial.transform import Rotation

    from usdface.io.capture import read_camera_dict
    from usdface.usd.stage import open_stage

    stage = open_stage(path)
    prim = stage.GetPrimAtPath("/Face")
    if not prim:
        raise UsdFaceError("has no /Face", path)
    t_attr, o_attr = prim.GetAttribute("xformOp:translate"), prim.GetAttribute("xformOp:orient")
    if not t_attr or not o_attr or not t_attr.GetNumTimeSamples():
        raise UsdFaceError("/Face has no time-sampled xformOp:translate and xformOp:orient (not a head-motion layer)",
                           path)
    times = np.array(t_attr.GetTimeSamples(), np.float64)
    M = np.tile(np.eye(4), (len(times), 1, 1))
    quats = np.empty((len(times), 4))
    for i, t in enumerate(times.tolist()):
        M[i, :3, 3] = np.array(t_attr.Get(t), np.float64)
        g = o_attr.Get(t)
        im = g.GetImaginary()
        quats[i] = [im[0], im[1], im[2], g.GetReal()]
    bad = np.flatnonzero(~np.isfinite(M[:, :3, 3]).all(axis=1) | ~np.isfinite(quats).all(axis=1)
                         | (np.linalg.norm(quats, axis=1) < 1e-9))
    if len(bad):
        raise UsdFaceError(f"/Face's pose at time {times[bad[0]]:g} is not a rigid motion (a NaN or infinite "
                           f"translation, or an orientation quaternion that is NaN or zero; {len(bad)} such "
                           f"times)", path)
    M[:, :3, :3] = Rotation.from_quat(quats).as_matrix()

    def samples(name, dtype, fill):
        a = prim.GetAttribute(name)
        if not a:
            return np.full(len(times), fill, dtype)
        return np.array([a.Get(t) for t in times.tolist()], dtype)

    files = prim.GetAttribute(CAPTURE_FILES)
    stabilised = not prim.HasAttribute(TRACK_CORNERS) and prim.HasAttribute(STABILISE_MARKERS)
    out = {"times": times, "head_to_world": M, "corners": samples(TRACK_CORNERS, np.int64, 0),
           "rms_px": samples(TRACK_RMS, np.float64, -1.0),
           "interpolated": samples(STABILISE_INTERPOLATED if stabilised else TRACK_INTERPOLATED, bool, False),
           "source": "stabilise" if stabilised else "track",
           "files": list(files.Get()) if files and files.Get() is not None else None,
           "rate": float(stage.GetTimeCodesPerSecond()), "camera": None, "cam_to_world": None}
    lost = prim.GetAttribute(CAPTURE_UNTRACKED)
    out["untracked"] = list(lost.Get()) if lost and lost.Get() is not None else []
    h2h = prim.GetAttribute(TRACK_HEAD_TO_HAT)
    out["head_to_hat"] = np.array(h2h.Get(), np.float64).T if h2h and h2h.Get() is not None else None
    if stabilised:
        out["markers"] = samples(STABILISE_MARKERS, np.int64, 0)
        out["rms_mm"] = samples(STABILISE_RMS, np.float64, -1.0)
    cam = stage.GetPrimAtPath(CAPTURE_CAMERA)
    if cam and cam.IsA(UsdGeom.Camera):
        m = np.array(UsdGeom.Xformable(cam).ComputeLocalToWorldTransform(0.0), np.float64).T
        out["cam_to_world"] = m @ CV_TO_USD_CAMERA
        js = cam.GetAttribute(CAMERA_JSON)
        if js and js.Get():
            try:
                doc = json.loads(js.Get())
            except (ValueError, RecursionError):
                raise UsdFaceError(f"{CAMERA_JSON} on {CAPTURE_CAMERA} is not a camera's JSON", path) from None
            out["camera"] = read_camera_dict(doc, path)
    return out
