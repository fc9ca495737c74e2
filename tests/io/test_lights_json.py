"""lights.json: the rig's lights, reference sample and white card, read back exactly and checked field by field."""

import json

import numpy as np
import pytest

from usdface.errors import UsdFaceError
from usdface.io import lights as L

RIG = {"usdface": "lights", "units": "mm",
       "lights": [{"name": "left", "shape": "sphere", "position": [-160, -40, 10], "radius": 30,
                   "intensity": [1.0, 0.98, 0.95]},
                  {"name": "right", "shape": "rect", "position": [170, -40, 10], "size": [80, 60],
                   "normal": [-0.2, 0.0, 1.0], "up": [0, -1, 0.1], "intensity": 1.1},
                  {"name": "fill", "shape": "disk", "position": [0, -250, 0], "radius": 40, "normal": [0, 0.3, 1]},
                  {"name": "bare", "shape": "point", "position": [0, 200, -20]}],
       "reference_sample": {"patch": "neutral 6.5 (.44 D)", "chart": "ColorChecker N Ohta",
                            "corners": [[200, 100, 800], [240, 100, 800], [240, 140, 800], [200, 140, 800]]},
       "white_card": {"reflectance": 0.9,
                      "corners": [[-900, -700, 850], [900, -700, 850], [900, 700, 850], [-900, 700, 850]]}}


def test_round_trip(tmp_path):
    p = tmp_path / "lights.json"
    p.write_text(json.dumps(RIG))
    rig = L.read_lights(p)
    assert [x.name for x in rig.lights] == ["left", "right", "fill", "bare"]
    left, right, fill, bare = rig.lights
    np.testing.assert_allclose(left.intensity, [1.0, 0.98, 0.95])
    np.testing.assert_allclose(right.intensity, [1.1] * 3)
    assert abs(np.linalg.norm(right.normal) - 1) < 1e-12 and abs(np.dot(right.up, right.normal)) < 1e-12
    np.testing.assert_allclose(np.cross(right.right, right.up), right.normal, atol=1e-12)  # width, height, normal
    assert left.area == pytest.approx(4 * np.pi * 900) and fill.area == pytest.approx(np.pi * 1600)
    assert right.area == pytest.approx(4800) and bare.area == 0
    # a sphere's intensity is its radiance times its projected area; a disk's along its normal times its area
    np.testing.assert_allclose(left.radiance * np.pi * 900, left.intensity)
    np.testing.assert_allclose(fill.radiance * fill.area, fill.intensity)
    assert rig.reference.name == "neutral 6.5 (.44 D)"
    grey = rig.reference.reflectance
    assert 0.3 < grey.mean() < 0.4 and np.ptp(grey) < 0.02  # a neutral patch, about 0.36
    np.testing.assert_allclose(rig.reference.normal, [0, 0, -1])  # faces the camera
    np.testing.assert_allclose(rig.card.reflectance, [0.9] * 3)
    out = L.write_lights(rig, tmp_path / "again.json")
    again = L.read_lights(out)
    for a, b in zip(rig.lights, again.lights):
        assert a.shape == b.shape and a.name == b.name
        np.testing.assert_allclose(a.position, b.position)
        np.testing.assert_allclose(a.intensity, b.intensity)
    np.testing.assert_allclose(again.reference.reflectance, grey, atol=1e-9)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("lights"), "has no 'lights'"),
    (lambda d: d.update(units="cm"), "units must be 'mm'"),
    (lambda d: d.update(usdface="camera"), "not a lights file"),
    (lambda d: d["lights"][0].update(shape="spot"), "unknown shape"),
    (lambda d: d["lights"][0].pop("radius"), "'radius' must be a positive number"),
    (lambda d: d["lights"][0].update(radius=-3), "'radius' must be a positive number"),
    (lambda d: d["lights"][1].update(normal=[0, 0, 0]), "'normal' must not be zero"),
    (lambda d: d["lights"][1].update(up=[-0.2, 0, 1]), "'up' is parallel to 'normal'"),
    (lambda d: d["lights"][2].update(position=[0, 1]), "'position' must be a list of 3 numbers"),
    (lambda d: d["lights"][2].update(position=[0, float("nan"), 1]), "not valid JSON"),
    (lambda d: d["lights"][3].update(intensity=[0, 0, 0]), "not all zero"),
    (lambda d: d["lights"][3].update(name="left"), "appears twice"),
    (lambda d: d["reference_sample"].update(patch="neutral 99"), "has no patch 'neutral 99'"),
    (lambda d: d["reference_sample"].update(chart="Munsell"), "unknown chart 'Munsell'"),
    (lambda d: d["reference_sample"].update(corners=[[0, 0, 1]] * 4), "do not span a patch"),
    (lambda d: d["white_card"].update(reflectance=1.5), "must lie in (0, 1]"),
    (lambda d: d["white_card"].update(corners=[[-900, -700, -5], [900, -700, 850], [900, 700, 850],
                                               [-900, 700, 850]]), "not in front of the camera"),
    (lambda d: d["white_card"].pop("reflectance"), "give its 'reflectance' or a ColorChecker 'patch'"),
])
def test_bad_fields_name_the_file_and_the_field(tmp_path, edit, message):
    d = json.loads(json.dumps(RIG))
    edit(d)
    p = tmp_path / "lights.json"
    p.write_text(json.dumps(d).replace("NaN", "nan"))
    with pytest.raises(UsdFaceError) as err:
        L.read_lights(p)
    assert message in str(err.value) and "lights.json" in str(err.value)


def test_not_json(tmp_path):
    p = tmp_path / "lights.json"
    p.write_text("{lights: 1")
    with pytest.raises(UsdFaceError, match="not valid JSON"):
        L.read_lights(p)
    with pytest.raises(UsdFaceError):
        L.read_lights(tmp_path / "missing.json")

