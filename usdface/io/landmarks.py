"""Landmarks: named 3D points on the scan, as JSON.

The file format::

    {"units": "mm", "points": {"pronasale": [x, y, z], "subnasale": [x, y, z], ...}}

``units`` is one of ``mm``, ``cm``, ``dm``, ``m``, ``in`` (or a spelled-out
name); points are returned in millimetres. The fit pairs each landmark with
the base-mesh vertex of the same name (:func:`validate_landmarks` checks the
names and the count).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Collection, Mapping
from typing import NamedTuple

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.common import (UNIT_SCALE, DuplicateKey, fmt_float, normalize_units, read_bytes, reject_repeated_keys,
                               short)


class Landmarks(NamedTuple):
    """Landmarks read from a file.

    Attributes
    ----------
    points : dict of str to (3,) float64 array
        Positions in millimetres, in file order.
    units : str
        The units the file's numbers were in (before conversion to mm).
    notes : list of str
        What the reader assumed (e.g. millimetres when no units were given).
    """

    points: dict
    units: str
    notes: list


#: The largest landmarks file read unless a caller raises it: a thousand landmarks take about 60 kB.
MAX_LANDMARKS_BYTES = 16 << 20


def read_landmarks(path: str | os.PathLike, units: str | None = None, *,
                   max_bytes: int | None = MAX_LANDMARKS_BYTES) -> Landmarks:
    """Read landmarks from JSON, in millimetres.

    Parameters
    ----------
    path : str or os.PathLike
    units : str or None
        The file's units; None uses the file's ``"units"``, else assumes
        millimetres (noted).
    max_bytes : int or None
        The largest file accepted.

    Returns
    -------
    Landmarks
        ``points`` (name to (3,) array in mm), ``units`` (of the file), ``notes``.

    Raises
    ------
    UsdFaceError
        Not a regular file or too large, invalid JSON, nesting too deep, a
        duplicated name, no points, unknown units, or coordinates that are not
        three finite numbers in millimetres (the first few such landmarks are
        named in one message of about 100 characters, names cut to 40).
    """
    raw = read_bytes(path, max_bytes)
    try:
        # Numbers become floats as they are parsed (an integer of 5000 digits is then inf, not a
        # ValueError; NaN and Infinity literals stay, and are reported below).
        doc = json.loads(raw.decode("utf-8-sig"), object_pairs_hook=reject_repeated_keys, parse_int=float)
    except UnicodeDecodeError:
        raise UsdFaceError("not a landmarks JSON file: it is not UTF-8 text", path) from None
    except json.JSONDecodeError as e:
        raise UsdFaceError(f"not valid JSON: {e.msg} at line {e.lineno} column {e.colno}", path) from None
    except RecursionError:
        raise UsdFaceError("not a landmarks file: its JSON is nested too deeply", path) from None
    except DuplicateKey as e:
        raise UsdFaceError(f"the name {short(e.args[0])} appears twice", path) from None
    if not isinstance(doc, dict) or "points" not in doc:
        raise UsdFaceError('expected an object like {"units": "mm", "points": {"pronasale": [x, y, z], ...}}', path)
    pts = doc["points"]
    if not isinstance(pts, dict):
        raise UsdFaceError('"points" must be an object of name: [x, y, z]', path)
    if not pts:
        raise UsdFaceError('"points" is empty: the file has no landmarks', path)

    notes = []
    if units is not None:
        unit = normalize_units(units, path)
    elif "units" in doc:
        if not isinstance(doc["units"], str):
            raise UsdFaceError(f'"units" must be a string such as "mm", not {short(doc["units"])}', path)
        unit = normalize_units(doc["units"], path)
    else:
        unit = "mm"
        notes.append("no units given or in the file: assuming millimetres")

    problems, points = [], {}
    for name, value in pts.items():
        why = _coordinate_problem(value, UNIT_SCALE[unit])
        if why:
            problems.append(f"{short(name, 40)} {why}")
        else:
            points[name] = np.array(value, np.float64) * UNIT_SCALE[unit]
    if problems:
        shown = [problems[0]]                   # as many as fit in about 100 characters, at least one
        for problem in problems[1:]:
            if sum(map(len, shown)) + 2 * len(shown) + len(problem) > 100:
                break
            shown.append(problem)
        listed = "; ".join(shown) + (f"; ... ({len(problems)} in all)" if len(problems) > len(shown) else "")
        raise UsdFaceError(f"bad coordinates (each needs three finite numbers [x, y, z]): {listed}", path)
    return Landmarks(points, unit, notes)


def write_landmarks(path: str | os.PathLike, points: Mapping, units: str = "mm") -> None:
    """Write landmarks to JSON atomically.

    Parameters
    ----------
    path : str or os.PathLike
    points : mapping of str to (3,) array-like
        Positions, in ``units`` (written as given, not converted).
    units : str
        Written as the file's ``"units"``.
    """
    from usdface.files import atomic_path, check_output_file

    unit = normalize_units(units)
    doc = {"units": unit, "points": {}}
    for name, value in points.items():
        p = np.asarray(value, np.float64).reshape(-1)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise UsdFaceError(f"landmark {short(str(name))} must be three finite numbers", path)
        doc["points"][str(name)] = [float(x) for x in p]
    check_output_file(path)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=2)
            f.write("\n")


def validate_landmarks(landmarks, known_names: Collection[str], minimum: int = 6, path=None) -> dict:
    """Check landmark names against the base mesh's and their number against ``minimum``.

    Parameters
    ----------
    landmarks : Landmarks or mapping of str to (3,) array
    known_names : collection of str
        The landmark names the base mesh defines.
    minimum : int
        The fewest landmarks the fit accepts.
    path : str or os.PathLike, optional
        The landmarks file, for the message.

    Returns
    -------
    dict
        The points, unchanged.

    Raises
    ------
    UsdFaceError
        One message listing every unknown name (and, briefly, the known ones)
        and/or saying how many landmarks are missing.
    """
    points = landmarks.points if isinstance(landmarks, Landmarks) else dict(landmarks)
    known = list(known_names)
    problems = []
    known_set = set(known)
    unknown = [n for n in points if n not in known_set]
    if unknown:
        problems.append(f"unknown landmark name{'s' if len(unknown) > 1 else ''} {_brief(unknown, 10, 60)} "
                        f"(the base mesh has {_brief(sorted(known), 12, 80)})")
    usable = len(points) - len(unknown)
    if usable < minimum:
        problems.append(f"{usable} usable landmark{'s' if usable != 1 else ''}, the fit needs at least {minimum}")
    if problems:
        raise UsdFaceError("; ".join(problems), path)
    return points


def _brief(names, limit: int, budget: int = 90) -> str:
    """Up to ``limit`` names (each cut to 30 characters), within about ``budget`` characters, and how many in all."""
    shown = []
    for name in names[:limit]:
        shown.append(short(str(name), 30))
        if sum(map(len, shown)) + 2 * len(shown) > budget:
            break
    text = ", ".join(shown)
    return text + (f", ... ({len(names)} in all)" if len(names) > len(shown) else "") if names else "none"


def _coordinate_problem(value, scale: float) -> str | None:
    if not isinstance(value, (list, tuple)):
        return f"is {_value(value)}, not a list [x, y, z]"
    if len(value) != 3:
        return f"has {len(value)} coordinate{'s' if len(value) != 1 else ''}, needs 3"
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"has a non-numeric coordinate {_value(v)}"
        if not math.isfinite(v):
            return f"has a coordinate that is {fmt_float(v)}" + (" (too large for a float)" if v in (
                math.inf, -math.inf) else "")
        if not math.isfinite(v * scale):
            return f"has a coordinate {fmt_float(v)} too large in millimetres"
    return None


def _value(value) -> str:
    """A JSON value for a message, as JSON for a string (cut to 30 characters), else as :func:`short` says."""
    if isinstance(value, str):
        return json.dumps(value[:30]) + (f"... ({len(value)} characters)" if len(value) > 30 else "")
    return short(value, 30)
