"""The gaze layer (``gaze.usdc``, paper section 4.2): its one writer and its one reader.

Over ``/Face/Eyes/{Left,Right}`` (``over`` specs: the eyes layer defines the eyeballs), time samples of

- ``xformOp:orient:gaze`` (quatf): the eyeball's gaze rotation about its globe's centre (the eyes layer
  puts the op in the eyeball's op order; this layer only animates it);
- ``usdface:lidUpper``, ``usdface:lidLower`` (float, custom): the lid angles in degrees about the eye's
  horizontal axis through the globe's centre, which the motion stage applies to the skin's lid vertices.

The layer's ``timeCodesPerSecond`` and ``framesPerSecond`` are the take's rate.
"""

from __future__ import annotations

import numpy as np

from usdface.errors import UsdFaceError
from usdface.usd.eyes import GAZE_OP
from usdface.usd.stage import EYES as EYES_PATH

SIDES = (("left", "Left"), ("right", "Right"))
LID_UPPER = "usdface:lidUpper"
LID_LOWER = "usdface:lidLower"


def _time_samples(layer, path, times, values) -> None:
    # USD has no bulk time-sample setter in Python; the Sdf call costs ~3 us a sample (0.1 s for 10 min at 60 fps).
    for t, v in zip(times, values):
        layer.SetTimeSample(path, t, v)


def write_gaze_layer(times, sides: dict, fps: float):
    """The gaze layer (an anonymous ``Sdf.Layer``, to be exported) for a take.

    Parameters
    ----------
    times : (T,) time codes
    sides : ``"left"``/``"right"`` -> ``quats`` (T, 4) the gaze rotations as (x, y, z, w), ``lid_upper`` and
        ``lid_lower`` (T,) degrees
    fps : the take's rate (time codes per second)
    """
    from pxr import Gf, Sdf

    from usdface.usd import stage as usdstage

    layer = Sdf.Layer.CreateAnonymous(".usdc")
    root = Sdf.CreatePrimInLayer(layer, "/Face")
    root.specifier = Sdf.SpecifierOver
    layer.defaultPrim = "Face"
    layer.timeCodesPerSecond = fps
    layer.framesPerSecond = fps
    times = [float(t) for t in times]
    layer.startTimeCode, layer.endTimeCode = times[0], times[-1]
    for side, name in SIDES:
        prim = Sdf.CreatePrimInLayer(layer, f"{EYES_PATH}/{name}")
        prim.specifier = Sdf.SpecifierOver
        prim.nameParent.specifier = Sdf.SpecifierOver
        take = sides[side]
        q = Sdf.AttributeSpec(prim, GAZE_OP, Sdf.ValueTypeNames.Quatf)
        upper = Sdf.AttributeSpec(prim, LID_UPPER, Sdf.ValueTypeNames.Float, declaresCustom=True)
        lower = Sdf.AttributeSpec(prim, LID_LOWER, Sdf.ValueTypeNames.Float, declaresCustom=True)
        _time_samples(layer, q.path, times, [Gf.Quatf(float(w), float(x), float(y), float(z))
                                             for x, y, z, w in take["quats"]])
        _time_samples(layer, upper.path, times, np.asarray(take["lid_upper"]).astype(float).tolist())
        _time_samples(layer, lower.path, times, np.asarray(take["lid_lower"]).astype(float).tolist())
    layer.pseudoRoot.SetInfo("metersPerUnit", usdstage.METERS_PER_UNIT)
    layer.pseudoRoot.SetInfo("upAxis", usdstage.UP_AXIS)
    return layer


def read_lid_angles(path):
    """The gaze layer's lid angles: ``((side, "Upper"/"Lower") -> (times (T,), degrees (T,)), rate)``, the rate
    in time codes per second (24 when the layer says none). Every value is checked: the four lids sampled
    at the same times, one finite angle per sample; a layer without them raises UsdFaceError naming it."""
    from pxr import Sdf

    from usdface.usd.reading import open_layer

    layer, _ = open_layer(path)  # crate layout and every value checked before they are used
    angles, first_times = {}, None
    for side, name in SIDES:
        for which, attr in (("Upper", LID_UPPER), ("Lower", LID_LOWER)):
            spec = Sdf.Path(f"{EYES_PATH}/{name}.{attr}")
            times = np.array(layer.ListTimeSamplesForPath(spec), np.float64)
            if not len(times):
                raise UsdFaceError(f"has no time samples of {spec}: give the gaze stage's layer", path)
            values = np.array([layer.QueryTimeSample(spec, t) for t in times], dtype=np.float64)
            if values.shape != times.shape or not np.isfinite(values).all():
                raise UsdFaceError(f"{spec} must hold one finite angle per time sample", path)
            if first_times is None:
                first_times = times
            elif not np.array_equal(times, first_times):
                raise UsdFaceError(f"{spec} is sampled at other times than the other lids", path)
            angles[(side, which)] = (times, values)
    fps = (layer.timeCodesPerSecond if layer.HasTimeCodesPerSecond() else
           layer.framesPerSecond if layer.HasFramesPerSecond() else 24.0)
    return angles, float(fps)
