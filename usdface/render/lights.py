"""``UsdLux`` lights to Mitsuba emitters.

Radiance of an area light (UsdLux's light quantities)::

    L = intensity * 2**exposure * color [* blackbody(colorTemperature)]   [/ area, if normalize]

``area`` is the world-space emitting area (rect ``w h``, disk ``pi r^2``,
sphere ``4 pi r^2``, times the transform's area scale). Rect and disk lights
emit from one side, along their local -Z; Mitsuba's ``rectangle`` and ``disk``
emit along +Z, so their transform gets a half turn about X. Scene units stay as
authored (usdface stages are in millimetres; Mitsuba is unitless). Both
conventions are read: ``normalize = 0`` (the intensity is the radiance: what
usdface's shot writes, and what Blender's importer carries over unchanged, see
:mod:`usdface.render.shot`) and ``normalize = 1`` (divided by the area in scene
units, as UsdLux says; Blender divides by metres^2 instead).

- ``DistantLight``: Mitsuba ``directional`` (a delta light) with irradiance at
  normal incidence ``E = intensity * 2**exposure * color`` when ``normalize``
  is on (UsdLux: a normalized distant light's intensity is its illuminance);
  otherwise the intensity is the radiance of a disk of angular diameter
  ``angle`` and ``E = L * 2 pi (1 - cos(angle / 2))``.
- ``DomeLight``: Mitsuba ``envmap`` (lat-long ``inputs:texture:file``, scaled
  by the radiance above) or ``constant``.
- ``SphereLight`` with ``treatAsPoint``: a ``point`` light of intensity
  ``L pi r^2`` (the intensity of a sphere of radiance L).
- ``CylinderLight``, ``shaping:*`` cones and IES profiles are not supported
  (warned, the light is skipped or rendered without shaping).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError
from usdface.render.camera import usd_matrix

#: Half turn about X: Mitsuba's +Z-emitting shapes to UsdLux's -Z-emitting ones.
FLIP_Z = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class LightInfo:
    """A light read from a stage.

    Attributes
    ----------
    path : str
    kind : str
        ``rect``, ``disk``, ``sphere``, ``point``, ``distant`` or ``dome``.
    to_world : (4, 4) float array
        Local-to-world matrix (column vectors).
    radiance : (3,) float array
        Emitted radiance (area and dome lights), after normalize; for ``distant``
        the irradiance at normal incidence; for ``point`` the intensity.
    size : dict
        ``width``/``height`` (rect), ``radius`` (disk, sphere), ``angle`` (distant).
    texture : str or None
        Resolved dome texture file.
    """

    path: str
    kind: str
    to_world: np.ndarray
    radiance: np.ndarray
    size: dict = field(default_factory=dict)
    texture: str | None = None
    area: float = 0.0
    authored: dict = field(default_factory=dict)
    normalize: bool = False


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear sRGB colour of a blackbody at ``kelvin``, scaled to unit luminance (Y = 1)
    (:func:`usdface.io.colour.blackbody_rgb`)."""
    from usdface.io import colour

    return colour.blackbody_rgb(kelvin)


def _scale_area(m: np.ndarray, kind: str) -> float:
    """Area scale of a transform for a shape in the local XY plane (or a sphere)."""
    a = m[:3, :3]
    if kind == "sphere":
        return abs(np.linalg.det(a)) ** (2.0 / 3.0)
    return float(np.linalg.norm(np.cross(a[:, 0], a[:, 1])))


def _float(value) -> float:
    """An authored scalar as a float (NaN for a missing or non-numeric value: :func:`check_light` reports it)."""
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return math.nan


def _vec3(value) -> np.ndarray:
    try:
        out = np.asarray(value, np.float64).reshape(3)
    except (TypeError, ValueError):
        out = np.full(3, np.nan)
    return out


def read_light(prim, time, source=None) -> LightInfo | None:
    """Read one ``UsdLux`` light at ``time`` (None, with a warning, for unsupported kinds).

    Values are read as authored (NaN for unreadable ones) and the radiance computed without raising;
    :func:`check_light` then checks both before Mitsuba sees them.
    """
    from pxr import UsdGeom, UsdLux

    where = str(prim.GetPath())
    api = UsdLux.LightAPI(prim)
    intensity = _float(api.GetIntensityAttr().Get(time))
    exposure = _float(api.GetExposureAttr().Get(time))
    color = _vec3(api.GetColorAttr().Get(time))
    authored = {"intensity": intensity, "exposure": exposure, "color": color}
    if api.GetEnableColorTemperatureAttr().Get(time):
        kelvin = _float(api.GetColorTemperatureAttr().Get(time))
        authored["colorTemperature"] = kelvin
        if math.isfinite(kelvin) and kelvin > 0:
            color = color * blackbody_rgb(kelvin)
    normalize = bool(api.GetNormalizeAttr().Get(time))
    with np.errstate(over="ignore", invalid="ignore"):
        scalar = float(np.float64(intensity) * np.exp2(np.float64(exposure)))
    m = usd_matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
    light = _read_shape(prim, time, where, scalar, color, normalize, m, source)
    if light is not None:
        light.authored = authored
        light.normalize = normalize
    return light


def _read_shape(prim, time, where, scalar, color, normalize, m, source=None) -> LightInfo | None:
    from pxr import UsdLux

    if prim.HasAPI(UsdLux.ShapingAPI):
        sh = UsdLux.ShapingAPI(prim)
        angle = sh.GetShapingConeAngleAttr().Get(time)
        if angle is not None and angle < 90:
            warnings.warn(f"light {where}: shaping (cone angle {angle:g}) is not supported; rendered unshaped",
                          stacklevel=4)
    if prim.IsA(UsdLux.RectLight):
        light = UsdLux.RectLight(prim)
        w, h = _float(light.GetWidthAttr().Get(time)), _float(light.GetHeightAttr().Get(time))
        tex = light.GetTextureFileAttr().Get(time)
        if tex and tex.path:
            warnings.warn(f"light {where}: texture:file is not supported; rendered untextured", stacklevel=4)
        area = w * h * _scale_area(m, "rect")
        return LightInfo(where, "rect", m, _radiance(scalar, color, normalize, area, where), {"width": w, "height": h},
                         area=area)
    if prim.IsA(UsdLux.DiskLight):
        r = _float(UsdLux.DiskLight(prim).GetRadiusAttr().Get(time))
        area = math.pi * r * r * _scale_area(m, "disk")
        return LightInfo(where, "disk", m, _radiance(scalar, color, normalize, area, where), {"radius": r}, area=area)
    if prim.IsA(UsdLux.SphereLight):
        light = UsdLux.SphereLight(prim)
        r = _float(light.GetRadiusAttr().Get(time))
        area = 4 * math.pi * r * r * _scale_area(m, "sphere")
        L = _radiance(scalar, color, normalize, area, where)
        if light.GetTreatAsPointAttr().Get(time) or r == 0:
            rs = r * _scale_area(m, "sphere") ** 0.5
            return LightInfo(where, "point", m, L * math.pi * rs * rs if r > 0 else scalar * color, {"radius": r},
                             area=area)
        return LightInfo(where, "sphere", m, L, {"radius": r}, area=area)
    if prim.IsA(UsdLux.DistantLight):
        angle = _float(UsdLux.DistantLight(prim).GetAngleAttr().Get(time))
        if normalize:
            e = scalar * color
        else:
            e = scalar * color * 2 * math.pi * (1 - np.cos(np.radians(angle) / 2))
        return LightInfo(where, "distant", m, e, {"angle": angle})
    if prim.IsA(UsdLux.DomeLight):
        dome = UsdLux.DomeLight(prim)
        attr = dome.GetTextureFileAttr()
        value = attr.Get(time)
        tex = None
        if value is not None and value.path:
            tex = value.resolvedPath
            if not tex:
                raise UsdFaceError(f"dome light {where}: texture file {value.path!r} not found "
                                   f"(authored in {_authoring_layer(attr)})", source)
            fmt = dome.GetTextureFormatAttr().Get(time)
            if fmt not in ("automatic", "latlong"):
                warnings.warn(f"light {where}: texture:format {fmt} is not supported; read as latlong", stacklevel=4)
        return LightInfo(where, "dome", m, scalar * color, texture=tex)
    warnings.warn(f"light {where} ({prim.GetTypeName()}) is not supported; skipped", stacklevel=4)
    return None


def _authoring_layer(attr) -> str:
    stack = attr.GetPropertyStack()
    return stack[0].layer.identifier if stack else "?"


def _radiance(scalar, color, normalize, area, where):
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        if normalize:
            return scalar * color / area if area > 0 else np.full(3, np.inf)  # check_light names the cause
        return scalar * color


#: Shapes whose size must be > 0 (a zero-size area light emits nothing, and its Mitsuba shape is singular).
_SIZES = {"rect": ("width", "height"), "disk": ("radius",), "sphere": ("radius",), "point": ("radius",),
          "distant": ("angle",)}


def check_light(light: LightInfo, source=None) -> None:
    """Check a light's authored values and its radiance before Mitsuba sees them.

    Raises :class:`UsdFaceError` naming the stage file ``source`` and the light's prim when its intensity,
    exposure, colour (or colour temperature) or size is NaN, infinite or negative, when
    ``intensity * 2**exposure`` overflows, when an area light has zero size, or when its transform is
    NaN or singular (a point light needs only a finite position).
    """
    from usdface.render.camera import check_transform

    what = f"light {light.path}"
    a = light.authored
    for name in ("intensity", "exposure"):
        v = a.get(name, 0.0)
        if not math.isfinite(v):
            raise UsdFaceError(f"{what}: inputs:{name} must be a finite number, got {v:g}", source)
    if a.get("intensity", 0.0) < 0:
        raise UsdFaceError(f"{what}: inputs:intensity must be >= 0, got {a['intensity']:g}", source)
    c = np.asarray(a.get("color", np.ones(3)), np.float64)
    if not (np.isfinite(c).all() and (c >= 0).all()):
        raise UsdFaceError(f"{what}: inputs:color must be three finite numbers >= 0, got "
                           f"({', '.join(f'{x:g}' for x in c)})", source)
    if "colorTemperature" in a and not (math.isfinite(a["colorTemperature"]) and a["colorTemperature"] > 0):
        raise UsdFaceError(f"{what}: inputs:colorTemperature must be a finite number > 0 (kelvin), got "
                           f"{a['colorTemperature']:g}", source)
    for name in _SIZES.get(light.kind, ()):
        v = light.size.get(name, 0.0)
        if not (math.isfinite(v) and v >= 0):
            raise UsdFaceError(f"{what}: inputs:{name} must be a finite number >= 0, got {v:g}", source)
        if v == 0 and light.kind in ("rect", "disk"):
            raise UsdFaceError(f"{what}: inputs:{name} is 0 (a {light.kind} light of zero size emits nothing)",
                               source)
    check_transform(light.to_world, what, source, allow_singular=light.kind == "point")
    if light.normalize and light.kind in ("rect", "disk", "sphere") and not light.area > 0:
        raise UsdFaceError(f"{what}: its area is 0 with inputs:normalize on", source)
    if not np.isfinite(light.radiance).all():
        raise UsdFaceError(f"{what}: inputs:intensity * 2^exposure overflows ({a.get('intensity', 0):g} * "
                           f"2^{a.get('exposure', 0):g})", source)


def read_lights(stage, time, source=None) -> list[LightInfo]:
    """Every active, visible ``UsdLux`` light of a stage at ``time``, each checked by :func:`check_light`
    (``source``: the stage file its errors name)."""
    from pxr import Usd, UsdGeom, UsdLux

    out = []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
    for prim in it:
        if prim.IsA(UsdGeom.Imageable):
            img = UsdGeom.Imageable(prim)
            if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
                continue
        if prim.HasAPI(UsdLux.LightAPI) or prim.IsA(UsdLux.BoundableLightBase) \
                or prim.IsA(UsdLux.NonboundableLightBase):
            light = read_light(prim, time, source)
            if light is not None:
                check_light(light, source)
                out.append(light)
    return out


def emitter_entries(light: LightInfo, mi=None) -> dict:
    """Mitsuba scene-dict entries (name -> dict) for a light."""
    import mitsuba as mi

    def tf(m):
        return mi.ScalarTransform4f(np.ascontiguousarray(m, np.float64))

    rgb = {"type": "rgb", "value": [float(x) for x in light.radiance]}
    name = light.path.strip("/").replace("/", "_") or "light"
    # Light shapes absorb what falls on them (black), as a light fixture's front would.
    black = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}
    area = {"type": "area", "radiance": rgb}
    if light.kind == "rect":
        m = light.to_world @ np.diag([light.size["width"] / 2, light.size["height"] / 2, 1.0, 1.0]) @ FLIP_Z
        return {name: {"type": "rectangle", "to_world": tf(m), "bsdf": black, "emitter": area}}
    if light.kind == "disk":
        r = light.size["radius"]
        m = light.to_world @ np.diag([r, r, 1.0, 1.0]) @ FLIP_Z
        return {name: {"type": "disk", "to_world": tf(m), "bsdf": black, "emitter": area}}
    if light.kind == "sphere":
        r = light.size["radius"] * abs(np.linalg.det(light.to_world[:3, :3])) ** (1 / 3)
        c = light.to_world[:3, 3]
        return {name: {"type": "sphere", "center": [float(x) for x in c], "radius": float(r), "bsdf": black,
                       "emitter": area}}
    if light.kind == "point":
        return {name: {"type": "point", "position": [float(x) for x in light.to_world[:3, 3]], "intensity": rgb}}
    if light.kind == "distant":
        d = -light.to_world[:3, 2]
        d = d / np.linalg.norm(d)
        return {name: {"type": "directional", "direction": [float(x) for x in d], "irradiance": rgb}}
    if light.kind == "dome":
        if light.texture is None:
            return {name: {"type": "constant", "radiance": rgb}}
        from usdface.io.image import read_image

        img = read_image(light.texture, "auto")[..., :3] * light.radiance[None, None, :]
        if not np.isfinite(img).all():
            raise UsdFaceError(f"dome light {light.path}: the texture has NaN or infinite pixels", light.texture)
        rot = light.to_world.copy()
        rot[:3, :3] /= np.cbrt(abs(np.linalg.det(rot[:3, :3])))
        rot[:3, 3] = 0
        return {name: {"type": "envmap", "bitmap": mi.Bitmap(img.astype(np.float32)), "to_world": tf(rot)}}
    raise UsdFaceError(f"light {light.path}: unknown kind {light.kind}")
