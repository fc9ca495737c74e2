"""Landmarks JSON: round trip, units, bad coordinates, name and count validation."""

import json

import numpy as np
import pytest

from usdface.errors import UsdFaceError
from usdface.io import Landmarks, read_landmarks, validate_landmarks, write_landmarks

NAMES = ["pronasale", "subnasale", "sellion", "gnathion", "exocanthion_l", "exocanthion_r", "cheilion_l"]


def _write(tmp_path, doc, name="lm.json"):
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


def test_round_trip_and_order(tmp_path):
    points = {n: np.array([i, 2.5 * i, -i], float) for i, n in enumerate(NAMES)}
    path = tmp_path / "lm.json"
    write_landmarks(path, points, units="cm")
    lm = read_landmarks(path)
    assert isinstance(lm, Landmarks) and lm.units == "cm" and lm.notes == []
    assert list(lm.points) == NAMES
    for n in NAMES:
        np.testing.assert_array_equal(lm.points[n], points[n] * 10)
        assert lm.points[n].shape == (3,) and lm.points[n].dtype == np.float64
    assert list(tmp_path.iterdir()) == [path]


def test_units(tmp_path):
    path = _write(tmp_path, {"units": "metres", "points": {"a": [0.1, 0, 1]}})
    np.testing.assert_array_equal(read_landmarks(path).points["a"], [100, 0, 1000])
    np.testing.assert_array_equal(read_landmarks(path, units="mm").points["a"], [0.1, 0, 1])
    path = _write(tmp_path, {"points": {"a": [1, 2, 3]}})
    lm = read_landmarks(path)
    assert lm.units == "mm" and "assuming millimetres" in lm.notes[0]


BAD = {
    "not json": ("{points: }", "not valid JSON: Expecting property name enclosed in double quotes at line 1"),
    "not an object": ("[1, 2, 3]", "expected an object like"),
    "no points": ({"units": "mm"}, "expected an object like"),
    "points a list": ({"points": [[1, 2, 3]]}, '"points" must be an object'),
    "empty points": ({"points": {}}, "no landmarks"),
    "unknown units": ({"units": "feet", "points": {"a": [1, 2, 3]}}, "unknown units 'feet'"),
    "units a number": ({"units": 1, "points": {"a": [1, 2, 3]}}, '"units" must be a string'),
    "duplicate": ('{"points": {"a": [1, 2, 3], "a": [1, 2, 3]}}', "the name 'a' appears twice"),
    "non-numeric": ({"points": {"a": [1, "2", 3]}}, "'a' has a non-numeric coordinate \"2\""),
    "bool": ({"points": {"a": [1, True, 3]}}, "'a' has a non-numeric coordinate true"),
    "2d": ({"points": {"a": [1, 2]}}, "'a' has 2 coordinates, needs 3"),
    "not a list": ({"points": {"a": 5}}, "'a' is 5, not a list"),
    "nan": ('{"points": {"a": [1, NaN, 3]}}', "'a' has a coordinate that is nan"),
    "several": ({"points": {"a": [1, 2], "b": [1, 2, 3], "c": [None, 1, 2]}},
                "'a' has 2 coordinates, needs 3; 'c' has a non-numeric coordinate null"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input(tmp_path, case):
    doc, message = BAD[case]
    path = _write(tmp_path, doc, name="bad.json")
    with pytest.raises(UsdFaceError) as e:
        read_landmarks(path)
    text = str(e.value)
    assert text.startswith(str(path) + ": ") and "\n" not in text
    assert message in text, text


def test_missing_and_binary(tmp_path):
    with pytest.raises(UsdFaceError, match="no such file"):
        read_landmarks(tmp_path / "nope.json")
    path = tmp_path / "b.json"
    path.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(UsdFaceError, match="not UTF-8"):
        read_landmarks(path)


def test_validate_landmarks():
    points = {n: np.zeros(3) for n in NAMES[:6]}
    assert validate_landmarks(points, NAMES) is not None
    lm = Landmarks(points, "mm", [])
    assert validate_landmarks(lm, NAMES) == points
    with pytest.raises(UsdFaceError) as e:
        validate_landmarks({**points, "nose_tip": np.zeros(3)}, NAMES, path="lm.json")
    text = str(e.value)
    assert text.startswith("lm.json: unknown landmark name 'nose_tip' (the base mesh has 'cheilion_l',")
    with pytest.raises(UsdFaceError, match="5 usable landmarks, the fit needs at least 6"):
        validate_landmarks(dict(list(points.items())[:5]), NAMES)
    with pytest.raises(UsdFaceError, match=r"unknown landmark names 'x', 'y' .*; 4 usable landmarks"):
        validate_landmarks({**dict(list(points.items())[:4]), "x": 0, "y": 0}, NAMES)
    many = [f"n{i}" for i in range(40)]
    with pytest.raises(UsdFaceError, match=r"\.\.\. \(40 in all\)"):
        validate_landmarks({"q": 0}, many)
