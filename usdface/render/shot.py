"""The ``shot`` layer: an asset plus a camera framing the face and portrait lighting.

``usdface shot STAGE -o shot.usda`` writes a usdface layer that sublayers the
asset (relative path) and adds:

- ``/Shot/Camera``: an 85 mm portrait lens on a 24 mm square gate (authored in
  tenths of a scene unit, USD's camera units: ``focalLength = 850`` in a
  millimetre stage), looking at the centre of the renderable meshes' box from
  a slight three-quarter view (``DEFAULT_VIEW_DIR``; the face looks along +Z),
  at the distance where the box's bounding sphere fills the frame;
- ``/Shot/Lights/{Key,Fill,Rim}``: soft ``RectLight``s, ``normalize = 0`` with
  ``intensity`` the emitted radiance (nits when the lights' colour is white):
  ``L = E d^2 / (w h)`` for an irradiance ``E`` at the face from a light of
  area ``w h`` at distance ``d`` (independent of the stage's units): the key
  45 degrees to camera left and 30 degrees up (irradiance 2), the fill opposite
  and low (0.5, a 4:1 ratio), the rim behind on the fill side (1.5);
- ``/Shot/Lights/Dome``: a dim constant ``DomeLight`` (radiance 0.03, ``color``
  authored white) so that nothing is pitch black.

Why unnormalized radiance: it is the one convention other renderers read the
same way. Blender 5.0's importer sets an area light's power to
``pi * intensity`` and, for ``normalize = 0``, its *unnormalized* flag, so
Cycles emits radiance ``intensity`` whatever ``metersPerUnit`` is; with
``normalize = 1`` Cycles divides by the area in metres^2 (the importer's unit
scale) where UsdLux divides by scene units^2, so a millimetre stage's light
arrives ``10^6`` times too bright (measured, ``tests/render/test_cycles.py``).
The importer turns the first dome light into the world's ``Background``
(strength ``intensity``, colour ``inputs:color``, or the world's horizon colour
when none is authored: hence the explicit white); it needs a scene with a
world (Blender's default scene has one; ``read_factory_settings(use_empty=True)``
has none).
"""

from __future__ import annotations

import math
import os
import pathlib

import numpy as np

from usdface.errors import UsdFaceError

#: (name, azimuth deg (+ = camera right), elevation deg, distance / radius, size / radius (w, h), irradiance)
PORTRAIT_LIGHTS = (
    ("Key", -45.0, 30.0, 4.0, (2.6, 2.6), 2.0),
    ("Fill", 55.0, 5.0, 4.0, (3.2, 3.2), 0.5),
    ("Rim", 150.0, 35.0, 3.5, (1.0, 2.6), 1.5),
)
DOME_RADIANCE = 0.03


def make_shot(asset_path, out_path, view_dir=None, time=None) -> pathlib.Path:
    """Write the shot layer of :func:`shot_layer` to ``out_path`` atomically; returns the path written."""
    from usdface.usd import stage as usdstage

    out_path = usdstage.check_output_path(out_path)
    layer, metrics = shot_layer(asset_path, out_path, view_dir, time)
    usdstage.set_provenance(layer, "shot", {"view_dir": metrics["view_dir"]}, {"asset": asset_path}, metrics)
    return usdstage.save_atomic(layer, out_path)


def shot_layer(asset_path, out_path, view_dir=None, time=None):
    """The shot layer for ``asset_path``, to be saved at ``out_path``: (pxr.Sdf.Layer, metrics).

    Parameters
    ----------
    asset_path : path
        The asset (e.g. ``face.usda``) to sublayer.
    out_path : path
        The shot layer (``.usda``/``.usdc``).
    view_dir : (3,) float, optional
        Direction from the subject towards the camera (default a slight three-quarter view).
    time : float, optional
        Time code whose meshes are framed (default the start).
    """
    from usdface.render import adapter
    from usdface.render import camera as cammod
    from usdface.render.camera import look_at
    from usdface.usd import shot as usdshot
    from usdface.usd import stage as usdstage

    asset_path = pathlib.Path(asset_path)
    out_path = pathlib.Path(out_path)
    asset = usdstage.open_stage(asset_path)
    tc = adapter.resolve_time(asset, time)
    bounds = adapter.stage_bounds(asset, tc, source=asset_path)
    if bounds is None:
        raise UsdFaceError("no renderable meshes to frame", asset_path)
    lo, hi = bounds
    mpu = usdstage.meters_per_unit(asset)
    view, up = cammod.stage_view(asset, view_dir)
    cam = cammod.framing_camera(lo, hi, mpu, view, up=up)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo) / 2)

    r_ax, u_ax, b_ax = cam.to_world[:3, 0], cam.to_world[:3, 1], cam.to_world[:3, 2]  # right, up, back (to camera)
    rects = []
    eye = cam.to_world[:3, 3]
    tan_half = cam.horizontal_aperture / (2 * cam.focal_length)
    for name, az, el, dist, (w, h), irradiance in PORTRAIT_LIGHTS:
        a = math.radians(az)
        for e in np.radians(np.arange(el, 90.0, 5.0)):  # raise a light until the camera cannot see it
            d = math.cos(e) * (math.sin(a) * r_ax + math.cos(a) * b_ax) + math.sin(e) * u_ax
            pos = centre + d * dist * radius
            m = look_at(pos, centre, u_ax)
            corners = pos + np.array([[sx * w / 2, sy * h / 2] for sx in (-1, 1) for sy in (-1, 1)]) * radius @ \
                np.stack([m[:3, 0], m[:3, 1]])
            v = corners - eye
            depth = v @ -b_ax
            inside = (depth > 0) & (np.abs(v @ r_ax) < 1.2 * tan_half * depth) & \
                (np.abs(v @ u_ax) < 1.2 * tan_half * depth)
            if not inside.any():
                break
        rects.append(usdshot.RectLight(name, m, w * radius, h * radius,
                                       float(irradiance * dist ** 2 / (w * h))))  # radiance: E d^2 / area
    metrics = {"view_dir": [float(x) for x in view], "focal_mm": cammod.PORTRAIT_FOCAL_MM,
               "gate_mm": cammod.PORTRAIT_GATE_MM, "bbox_min": [float(x) for x in lo],
               "bbox_max": [float(x) for x in hi],
               "camera_distance": float(np.linalg.norm(cam.to_world[:3, 3] - centre))}
    rel = os.path.relpath(asset_path.resolve(), out_path.resolve().parent).replace(os.sep, "/")
    layer = usdshot.write_shot_layer(asset, rel if rel.startswith("../") else f"./{rel}", out_path.suffix, cam,
                                     float(np.linalg.norm(cam.to_world[:3, 3] - centre)), rects, DOME_RADIANCE)
    return layer, metrics
