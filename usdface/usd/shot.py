"""The shot layer's USD (``usdface shot``, :mod:`usdface.render.shot` places the camera and the lights): a
``UsdGeomCamera`` at ``/Shot/Camera``, ``RectLight``\\ s under ``/Shot/Lights`` with ``normalize = 0`` (their
``intensity`` the emitted radiance), a dim white ``DomeLight``, and the asset sublayered by a relative path."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class RectLight(NamedTuple):
    """One soft light: its ``name``, ``to_world`` (4, 4) column-vector placement (it emits along its -Z),
    ``width`` and ``height`` (scene units), and ``radiance`` (the unnormalised ``intensity``)."""

    name: str
    to_world: np.ndarray
    width: float
    height: float
    radiance: float


def write_shot_layer(asset, sublayer: str, suffix: str, cam, focus_distance: float, lights, dome_radiance: float):
    """The shot layer (an anonymous ``Sdf.Layer`` of format ``suffix``, to be saved) over the ``asset`` stage.

    Parameters
    ----------
    asset : the asset's ``Usd.Stage``: the shot takes its units, up axis and time-code range
    sublayer : the asset's path relative to the shot layer's folder (``./face.usda``)
    cam : :class:`usdface.render.camera.CameraInfo` (``to_world``, ``focal_length``, apertures, ``near``, ``far``,
        in tenths of a scene unit as USD's cameras are)
    focus_distance : scene units
    lights : sequence of :class:`RectLight`; dome_radiance : the dome light's intensity
    """
    from pxr import Sdf, UsdGeom, UsdLux

    from usdface.usd import stage as usdstage

    stage = usdstage.new_stage()
    mpu = UsdGeom.GetStageMetersPerUnit(asset)
    if abs(mpu - usdstage.METERS_PER_UNIT) > 1e-12:
        UsdGeom.SetStageMetersPerUnit(stage, mpu)  # the shot's numbers are in the asset's units
    if UsdGeom.GetStageUpAxis(asset) != UsdGeom.GetStageUpAxis(stage):
        UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(asset))  # an ordinary (non-usdface) asset
    if asset.HasAuthoredTimeCodeRange():
        stage.SetStartTimeCode(asset.GetStartTimeCode())
        stage.SetEndTimeCode(asset.GetEndTimeCode())
        stage.SetTimeCodesPerSecond(asset.GetTimeCodesPerSecond())
    UsdGeom.Xform.Define(stage, "/Shot")
    camera = UsdGeom.Camera.Define(stage, "/Shot/Camera")
    UsdGeom.Xformable(camera).AddTransformOp().Set(usdstage.gf_matrix(cam.to_world))
    camera.CreateFocalLengthAttr(cam.focal_length)
    camera.CreateHorizontalApertureAttr(cam.horizontal_aperture)
    camera.CreateVerticalApertureAttr(cam.vertical_aperture)
    camera.CreateClippingRangeAttr((cam.near, cam.far))
    camera.CreateFocusDistanceAttr(focus_distance)
    UsdGeom.Scope.Define(stage, "/Shot/Lights")
    for light in lights:
        rect = UsdLux.RectLight.Define(stage, f"/Shot/Lights/{light.name}")
        UsdGeom.Xformable(rect).AddTransformOp().Set(usdstage.gf_matrix(light.to_world))
        rect.CreateWidthAttr(light.width)
        rect.CreateHeightAttr(light.height)
        rect.CreateNormalizeAttr(False)
        rect.CreateIntensityAttr(light.radiance)
    dome = UsdLux.DomeLight.Define(stage, "/Shot/Lights/Dome")
    dome.CreateIntensityAttr(dome_radiance)
    dome.CreateColorAttr((1.0, 1.0, 1.0))  # Blender's importer takes the world's horizon colour otherwise
    # Sublayer the asset on a detached copy: an in-memory stage would try to resolve the relative path now.
    layer = Sdf.Layer.CreateAnonymous(suffix)
    layer.TransferContent(stage.GetRootLayer())
    layer.subLayerPaths = [sublayer]
    return layer
