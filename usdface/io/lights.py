"""The photographic rig's ``lights.json``: the measured light sources, the reference sample and the white card.

The albedo stage (paper section 5.1) divides each photograph's radiance by the irradiance these
lights deliver, so the file describes them as measured on the rig, in the **camera's frame**
(OpenCV's: +X right, +Y down, +Z forward, origin at the lens's centre of projection, millimetres)::

    {"usdface": "lights", "units": "mm", "frame": "camera",
     "lights": [
       {"name": "left", "shape": "sphere", "position": [-160, -40, 10], "radius": 30,
        "intensity": [1.0, 0.98, 0.95]},
       {"name": "right", "shape": "rect", "position": [170, -40, 10], "size": [80, 60],
        "normal": [-0.2, 0.0, 1.0], "up": [0, -1, 0], "intensity": 1.1},
       {"name": "fill", "shape": "disk", "position": [0, -250, 0], "radius": 40, "normal": [0, 0.3, 1]},
       {"name": "bare", "shape": "point", "position": [0, 200, -20]}],
     "reference_sample": {"patch": "neutral 6.5 (.44 D)", "chart": "ColorChecker N Ohta",
                          "corners": [[x, y, z], [x, y, z], [x, y, z], [x, y, z]]},
     "grey_scale": [{"patch": "neutral 8 (.23 D)", "corners": [[...], ...]},
                    {"patch": "neutral 5 (.70 D)", "corners": [[...], ...]}],
     "white_card": {"reflectance": [0.9, 0.9, 0.9], "corners": [[...], [...], [...], [...]]}}

Lights
    ``shape`` is ``point``, ``sphere`` (``radius``), ``disk`` (``radius``, ``normal``) or ``rect``
    (``size`` = width, height; ``normal``; ``up``, the direction of its height, default the
    camera's up, -Y). ``normal`` is the direction the emitting face looks (towards the subject);
    it need not be unit. ``intensity`` (a number or an RGB triple, default 1) is the radiant
    intensity in relative units, the same for every light of a rig: for ``point`` and ``sphere``
    in every direction; for the one-sided Lambertian ``disk`` and ``rect`` along their normal
    (``I(theta) = intensity cos theta``). The irradiance a light delivers to a point at distance
    ``d`` whose normal makes the angle ``theta_i`` with it is therefore ``intensity cos theta_i / d^2``
    for a point or a fully visible sphere (exact for a sphere above the horizon), and the integral
    of the emitting area's radiance ``intensity / area`` otherwise. Only ratios between lights
    matter: the absolute scale, and each photograph's drift, come from the reference sample.
    Measure the size on the large side: the albedo stage uses only texels that see all of a light
    or none of it (the paper's footnote), so a light estimated too small lets partly shadowed
    texels through.

Reference sample (optional, needed for absolute reflectance)
    A flat Lambertian patch of known reflectance seen in every photograph (cross-polarised like
    the face): ``reflectance`` (RGB, linear) or a ColorChecker ``patch`` name and its ``chart``
    (colour-science's names), and its four ``corners`` in the camera frame, in order round the patch.

Grey scale (optional, beside the reference sample)
    Further neutral patches of known reflectance seen in every photograph (a ColorChecker's grey row),
    each given as the reference sample is. With the reference sample they are two or more known
    reflectances at different codes: the albedo stage corrects the camera's response curve between
    their codes (where the skin lies), which a bracket's curve alone leaves a few per cent off. The
    reference sample stays the absolute scale.

White card (optional, for the flat field)
    The flat white card photographed once to measure the flat field (vignetting): ``reflectance``
    (a number or RGB) and its four ``corners`` in the camera frame. Only its plane and its extent
    matter; it should fill the frame.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.common import entry_name

SHAPES = ("point", "sphere", "disk", "rect")


@dataclass(frozen=True)
class Light:
    """One measured light source in the camera frame (mm).

    Attributes
    ----------
    name : str
    shape : ``point`` | ``sphere`` | ``disk`` | ``rect``
    position : (3,) float, the centre
    intensity : (3,) float, radiant intensity (relative units; along ``normal`` for disk and rect)
    radius : float, sphere and disk (0 for a point)
    size : (2,) float, rect width and height
    normal : (3,) unit float, the emitting side's direction (disk, rect)
    up : (3,) unit float, a rect's height direction (orthogonal to ``normal``)
    """

    name: str
    shape: str
    position: np.ndarray
    intensity: np.ndarray
    radius: float = 0.0
    size: tuple[float, float] = (0.0, 0.0)
    normal: np.ndarray | None = None
    up: np.ndarray | None = None

    @property
    def area(self) -> float:
        """Emitting area in mm^2 (0 for a point; a sphere's whole surface)."""
        if self.shape == "sphere":
            return 4.0 * math.pi * self.radius ** 2
        if self.shape == "disk":
            return math.pi * self.radius ** 2
        if self.shape == "rect":
            return float(self.size[0] * self.size[1])
        return 0.0

    @property
    def radiance(self) -> np.ndarray:
        """(3,) emitted radiance of an area light: ``intensity / (pi r^2)`` for a sphere (its projected
        area), ``intensity / area`` for a disk or rect; ``inf`` for a point."""
        if self.shape == "point":
            return np.full(3, np.inf)
        projected = math.pi * self.radius ** 2 if self.shape == "sphere" else self.area
        return self.intensity / projected

    @property
    def extent(self) -> float:
        """The light's largest half-size in mm (its radius, or half its rect diagonal)."""
        if self.shape == "rect":
            return 0.5 * math.hypot(*self.size)
        return float(self.radius)

    @property
    def right(self) -> np.ndarray | None:
        """A rect's width direction, ``up x normal`` (so width, height, normal is right-handed)."""
        if self.shape != "rect":
            return None
        return np.cross(self.up, self.normal)

    def to_dict(self) -> dict:
        d = {"name": self.name, "shape": self.shape, "position": _list(self.position),
             "intensity": _list(self.intensity)}
        if self.shape in ("sphere", "disk"):
            d["radius"] = round(float(self.radius), 9)
        if self.shape == "rect":
            d["size"] = [round(float(v), 9) for v in self.size]
            d["up"] = _list(self.up)
        if self.shape in ("disk", "rect"):
            d["normal"] = _list(self.normal)
        return d


@dataclass(frozen=True)
class Patch:
    """A flat Lambertian patch of known reflectance (the reference sample or the white card).

    reflectance : (3,) linear RGB; corners : (4, 3) camera frame, mm, in order round the patch;
    name : the ColorChecker patch it was taken from ("" when given as numbers).
    """

    reflectance: np.ndarray
    corners: np.ndarray
    name: str = ""

    @property
    def centre(self) -> np.ndarray:
        return self.corners.mean(axis=0)

    @property
    def normal(self) -> np.ndarray:
        """Unit normal facing the camera (towards the origin)."""
        c = self.corners
        n = np.cross(c[2] - c[0], c[3] - c[1])
        n /= np.linalg.norm(n)
        return -n if np.dot(n, self.centre) > 0 else n

    def to_dict(self) -> dict:
        d = {"corners": np.asarray(self.corners, np.float64).round(9).tolist()}
        if self.name:
            d["patch"] = self.name
        d["reflectance"] = _list(self.reflectance)
        return d


@dataclass(frozen=True)
class Rig:
    """What ``lights.json`` holds: the lights, and optionally the reference sample and the white card."""

    lights: tuple[Light, ...]
    reference: Patch | None = None
    card: Patch | None = None
    grey_scale: tuple[Patch, ...] = ()

    def to_dict(self) -> dict:
        d = {"usdface": "lights", "units": "mm", "frame": "camera (OpenCV: +X right, +Y down, +Z forward)",
             "lights": [light.to_dict() for light in self.lights]}
        if self.reference is not None:
            d["reference_sample"] = self.reference.to_dict()
        if self.grey_scale:
            d["grey_scale"] = [patch.to_dict() for patch in self.grey_scale]
        if self.card is not None:
            d["white_card"] = self.card.to_dict()
        return d


#: The largest radiant intensity a light may have (relative units; past it the irradiance overflows).
MAX_INTENSITY = 1e12

#: The farthest a light may be from the rig's origin, millimetres (a kilometre).
MAX_POSITION_MM = 1e6

def _list(v) -> list:
    return [round(float(x), 9) for x in np.asarray(v, np.float64).ravel()]


# --------------------------------------------------------------------------- reading

def _vector(entry: dict, key: str, path, where: str, n: int = 3, default=None, positive=False) -> np.ndarray:
    if key not in entry:
        if default is not None:
            return np.asarray(default, np.float64)
        raise UsdFaceError(f"{where}has no {key!r}", path)
    v = entry[key]
    if isinstance(v, (int, float)) and not isinstance(v, bool) and n == 3 and key in ("intensity", "reflectance"):
        v = [v, v, v]
    if (not isinstance(v, list) or len(v) != n
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v)):
        raise UsdFaceError(f"{where}{key!r} must be a list of {n} numbers, found {json.dumps(v)[:50]}", path)
    a = np.asarray(v, np.float64)
    if not np.all(np.isfinite(a)):
        raise UsdFaceError(f"{where}{key!r} must be finite", path)
    if positive and np.any(a <= 0):
        raise UsdFaceError(f"{where}{key!r} must be positive, found {v}", path)
    return a


def _positive(entry: dict, key: str, path, where: str) -> float:
    v = entry.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise UsdFaceError(f"{where}{key!r} must be a positive number, found {json.dumps(v)[:40]}", path)
    return float(v)


def _unit(v: np.ndarray, path, where: str, key: str) -> np.ndarray:
    length = float(np.linalg.norm(v))
    if length < 1e-12:
        raise UsdFaceError(f"{where}{key!r} must not be zero", path)
    return v / length


def light_from_dict(entry, path=None, index: int = 0) -> Light:
    """One light from its JSON object (checked; errors name the file and the light)."""
    name = entry_name(entry, f"lights[{index}]", f"light{index}", path)
    where = f"light {name!r}: "
    shape = entry.get("shape", "point")
    if shape not in SHAPES:
        raise UsdFaceError(f"{where}unknown shape {json.dumps(shape)[:30]} (use one of {', '.join(SHAPES)})", path)
    position = _vector(entry, "position", path, where)
    intensity = _vector(entry, "intensity", path, where, default=(1.0, 1.0, 1.0))
    if np.any(intensity < 0) or not np.any(intensity > 0):
        raise UsdFaceError(f"{where}'intensity' must be non-negative and not all zero", path)
    if np.any(intensity > MAX_INTENSITY):
        # relative units: only ratios matter, and past this the irradiance of a photograph overflows
        raise UsdFaceError(f"{where}'intensity' {float(intensity.max()):g} is over {MAX_INTENSITY:g} (relative "
                           f"units: scale the rig's intensities together)", path)
    if np.any(np.abs(position) > MAX_POSITION_MM):
        raise UsdFaceError(f"{where}'position' is more than {MAX_POSITION_MM / 1000:g} m from the rig's origin "
                           f"(millimetres)", path)
    radius, size, normal, up = 0.0, (0.0, 0.0), None, None
    if shape in ("sphere", "disk"):
        radius = _positive(entry, "radius", path, where)
    if shape == "rect":
        size = tuple(float(x) for x in _vector(entry, "size", path, where, n=2, positive=True))
    if shape in ("disk", "rect"):
        normal = _unit(_vector(entry, "normal", path, where), path, where, "normal")
    if shape == "rect":
        up = _vector(entry, "up", path, where, default=(0.0, -1.0, 0.0))
        up = up - np.dot(up, normal) * normal  # orthogonal to the normal
        if np.linalg.norm(up) < 1e-6:
            raise UsdFaceError(f"{where}'up' is parallel to 'normal'", path)
        up = up / np.linalg.norm(up)
    return Light(name, shape, position, intensity, radius, size, normal, up)


def patch_from_dict(entry, path=None, key: str = "reference_sample") -> Patch:
    """The reference sample or the white card from its JSON object."""
    where = f"{key}: "
    if not isinstance(entry, dict):
        raise UsdFaceError(f"{key!r} must be an object", path)
    corners = entry.get("corners")
    if (not isinstance(corners, list) or len(corners) != 4):
        raise UsdFaceError(f"{where}'corners' must be a list of four [x, y, z] points", path)
    c = np.stack([_vector({"c": p}, "c", path, f"{where}corners: ") for p in corners])
    if np.any(c[:, 2] <= 0):
        raise UsdFaceError(f"{where}a corner is not in front of the camera (z <= 0; the frame is the camera's, "
                           "+Z forward)", path)
    n = np.cross(c[2] - c[0], c[3] - c[1])
    if np.linalg.norm(n) < 1e-6 * max(1.0, float(np.abs(c).max())) ** 2:
        raise UsdFaceError(f"{where}the corners do not span a patch", path)
    name = ""
    if "reflectance" in entry:
        rho = _vector(entry, "reflectance", path, where)
        if np.any(rho <= 0) or np.any(rho > 1):
            raise UsdFaceError(f"{where}'reflectance' must lie in (0, 1], found {_list(rho)}", path)
        name = str(entry.get("patch", ""))
    elif "patch" in entry:
        name = entry["patch"]
        chart = entry.get("chart", "ColorChecker N Ohta")
        if not isinstance(name, str) or not isinstance(chart, str):
            raise UsdFaceError(f"{where}'patch' and 'chart' must be strings", path)
        rho = patch_reflectance(name, chart, path, where)
    else:
        raise UsdFaceError(f"{where}give its 'reflectance' or a ColorChecker 'patch'", path)
    return Patch(rho, c, name)


def patch_reflectance(name: str, chart: str = "ColorChecker N Ohta", path=None, where: str = "") -> np.ndarray:
    """A ColorChecker patch's linear sRGB reflectance under D65 (colour-science's spectral data, tabulated:
    :func:`usdface.io.colour.patch_reflectance`)."""
    from usdface.io import colour

    return colour.patch_reflectance(name, chart, path, where)


def rig_from_dict(data: dict, path=None) -> Rig:
    """A :class:`Rig` from a parsed ``lights.json`` (every field checked)."""
    if not isinstance(data, dict):
        raise UsdFaceError("must hold a JSON object (the lights description)", path)
    tag = data.get("usdface")
    if tag is not None and tag != "lights":
        raise UsdFaceError(f"is a usdface {tag!r} file, not a lights file", path)
    units = data.get("units", "mm")
    if units != "mm":
        raise UsdFaceError(f"units must be 'mm' (found {json.dumps(units)[:20]})", path)
    lights = data.get("lights")
    if not isinstance(lights, list) or not lights:
        raise UsdFaceError("has no 'lights' (a non-empty list of light objects)", path)
    out = tuple(light_from_dict(e, path, i) for i, e in enumerate(lights))
    names = [light.name for light in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UsdFaceError(f"light name {dup[0]!r} appears twice", path)
    ref = patch_from_dict(data["reference_sample"], path, "reference_sample") if "reference_sample" in data else None
    card = patch_from_dict(data["white_card"], path, "white_card") if "white_card" in data else None
    grey = data.get("grey_scale", [])
    if not isinstance(grey, list):
        raise UsdFaceError("'grey_scale' must be a list of patch objects", path)
    if grey and ref is None:
        raise UsdFaceError("has a 'grey_scale' but no 'reference_sample' (the grey scale corrects the response; "
                           "the reference sample is the scale)", path)
    patches = tuple(patch_from_dict(e, path, f"grey_scale[{k}]") for k, e in enumerate(grey))
    return Rig(out, ref, card, patches)


def read_lights(path: str | os.PathLike) -> Rig:
    """Read and check ``lights.json`` (one-line UsdFaceError naming the file and the field)."""
    from usdface.io.capture import load_json

    return rig_from_dict(load_json(path, "lights"), path)


def write_lights(rig: Rig, path: str | os.PathLike) -> pathlib.Path:
    """Write ``lights.json`` atomically."""
    from usdface.io.capture import write_json

    return write_json(rig.to_dict(), path)
