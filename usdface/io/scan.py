"""Scans: the :class:`Scan` every scan reader returns, units, and :func:`read_scan`.

A scan is a set of measured surface points in millimetres, with optional
triangles, unit normals and unit view directions (from each point towards the
scanner, the direction the fit weights its residuals along; Marschner et al.
2000, section 3). The format readers (:mod:`usdface.io.ply`,
:mod:`usdface.io.obj`) only parse; :func:`finish_scan` does what every format
shares: it drops points with NaN or infinite coordinates (and the faces that
used them), checks face indices, normalises directions, converts to
millimetres, and records in ``Scan.notes`` everything it assumed or changed.
"""

from __future__ import annotations

import os
import pathlib
import re
import warnings
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError

#: Millimetres per unit, for the unit names that files and callers may give.
UNIT_SCALE = {"mm": 1.0, "cm": 10.0, "dm": 100.0, "m": 1000.0, "in": 25.4}

_UNIT_ALIASES = {
    "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
    "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm",
    "dm": "dm", "decimeter": "dm", "decimeters": "dm", "decimetre": "dm", "decimetres": "dm",
    "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
    "in": "in", "inch": "in", "inches": "in",
}

#: A comment that declares the file's units: ``units mm``, ``Units: metres``, ``unit = cm``.
_UNITS_COMMENT = re.compile(r"^\s*units?\s*[:=]?\s*([A-Za-z]+)\s*$", re.IGNORECASE)

#: Extents (mm) outside which a scan is unlikely to be a face, so its units are suspect.
_FACE_EXTENT_MM = (20.0, 5000.0)

SCAN_EXTENSIONS = (".ply", ".obj")


@dataclass
class Scan:
    """A measured surface in millimetres.

    Attributes
    ----------
    points : (N, 3) float64 array
        Point positions in millimetres, all finite.
    faces : (M, 3) int64 array or None
        Triangles indexing ``points``; None for a point cloud.
    normals : (N, 3) float64 array or None
        Unit normals, when the file has usable ones.
    view_dirs : (N, 3) float64 array or None
        Unit vectors from each point towards the scanner, when the file says
        where the scanner was.
    source : str
        The file the scan was read from.
    units : str
        Always ``"mm"``: the units of ``points`` after conversion.
    notes : list of str
        What the reader assumed or changed (units assumed, points dropped,
        no view directions, ...), for the fit to report.
    """

    points: np.ndarray
    faces: np.ndarray | None = None
    normals: np.ndarray | None = None
    view_dirs: np.ndarray | None = None
    source: str = ""
    units: str = "mm"
    notes: list[str] = field(default_factory=list)


def read_scan(path: str | os.PathLike, units: str | None = None) -> Scan:
    """Read a scan from a PLY or OBJ file, in millimetres.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.ply`` or ``.obj`` file.
    units : {"mm", "cm", "dm", "m", "in"} or None
        The file's units. None reads them from a comment in the file
        (PLY ``comment units mm``, OBJ ``# units m``) and otherwise assumes
        millimetres, saying so in ``Scan.notes``.

    Returns
    -------
    Scan

    Raises
    ------
    UsdFaceError
        The file is missing, unreadable, malformed, empty or all NaN, or the
        units are unknown.
    """
    from usdface.io import obj, ply

    ext = pathlib.Path(path).suffix.lower()
    if ext == ".ply":
        return ply.read_ply(path, units=units)
    if ext == ".obj":
        return obj.read_obj(path, units=units)
    what = f"unknown scan format {ext!r}" if ext else "the file name has no extension"
    raise UsdFaceError(f"{what}: use a .ply or .obj file", path)


def normalize_units(units: str, path=None, what: str = "units") -> str:
    """The canonical name (``"mm"``, ``"cm"``, ``"dm"``, ``"m"``, ``"in"``) of a unit name, or a UsdFaceError."""
    key = str(units).strip().lower()
    if key not in _UNIT_ALIASES:
        raise UsdFaceError(f"unknown {what} {units!r}: use one of {', '.join(UNIT_SCALE)}", path)
    return _UNIT_ALIASES[key]


def units_from_comment(text: str) -> str | None:
    """The unit name a comment declares (``units mm``, ``Units: metres``), or None."""
    m = _UNITS_COMMENT.match(text)
    return m.group(1) if m else None


def read_bytes(path: str | os.PathLike) -> bytes:
    """A file's bytes, with a UsdFaceError for a missing or unreadable file."""
    try:
        with open(path, "rb") as f:
            return f.read()
    except FileNotFoundError:
        raise UsdFaceError("no such file", path) from None
    except IsADirectoryError:
        raise UsdFaceError("is a folder, not a file", path) from None
    except PermissionError:
        raise UsdFaceError("cannot read the file: permission denied", path) from None
    except OSError as e:
        raise UsdFaceError(f"cannot read the file: {e.strerror or e}", path) from None


def tokens_per_line(buf: bytes) -> np.ndarray:
    """The number of whitespace-separated tokens on each line of ``buf`` (split at ``\\n``).

    Vectorised over bytes: any byte <= 32 (space, tab, CR, LF, ...) separates
    tokens.

    Returns
    -------
    (L,) int64 array
        One count per line; ``L`` is the number of newlines plus one.
    """
    arr = np.frombuffer(buf, np.uint8)
    ws = arr <= 32
    starts = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))
    newlines = np.flatnonzero(arr == 10)
    line_of_token = np.searchsorted(newlines, starts)
    return np.bincount(line_of_token, minlength=newlines.size + 1).astype(np.int64)


def parse_numbers(text: str, expected: int, path, what: str) -> np.ndarray:
    """All whitespace-separated numbers in ``text`` as float64; a UsdFaceError unless there are ``expected``."""
    if expected == 0:
        return np.zeros(0)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)       # numpy < 3 warns on unparsable text
            values = np.fromstring(text, sep=" ")
    except (ValueError, DeprecationWarning):
        values = None
    if values is None or values.size != expected:
        bad = next((t for t in text.split() if not _is_number(t)), None)
        if bad is not None:
            raise UsdFaceError(f"{what}: {bad[:40]!r} is not a number", path)
        raise UsdFaceError(f"{what}: expected {expected} numbers, found "
                           f"{'fewer' if values is None else values.size}", path)
    return values


def _is_number(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def fan_triangulate(counts: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, int]:
    """Split polygons into triangle fans, keeping face order.

    Parameters
    ----------
    counts : (F,) int array
        Number of corners of each polygon.
    indices : (sum(counts),) int array
        The polygons' corners, one after another.

    Returns
    -------
    triangles : (T, 3) int64 array
        Polygon ``(v0, v1, ..., vk)`` becomes ``(v0, vi, vi+1)`` for ``i = 1..k-1``.
    dropped : int
        Number of polygons with fewer than three corners (left out).
    """
    counts = np.asarray(counts, np.int64)
    indices = np.asarray(indices, np.int64)
    if counts.size and counts.min() == counts.max() == 3 and indices.size == 3 * counts.size:
        return indices.reshape(-1, 3), 0                                          # all triangles
    offsets = np.cumsum(counts) - counts
    ntri = np.maximum(counts - 2, 0)
    tri_start = np.cumsum(ntri) - ntri
    out = np.empty((int(ntri.sum()), 3), np.int64)
    for c in np.unique(counts[counts >= 3]):
        rows = np.flatnonzero(counts == c)
        poly = indices[offsets[rows, None] + np.arange(c)]                     # (k, c)
        tris = np.stack([np.broadcast_to(poly[:, :1], (len(rows), c - 2)), poly[:, 1:-1], poly[:, 2:]], axis=-1)
        out[tri_start[rows, None] + np.arange(c - 2)] = tris
    return out, int(np.count_nonzero(counts < 3))


def check_face_indices(faces: np.ndarray, n_points: int, path, where=None) -> None:
    """A UsdFaceError if a face uses a vertex index outside ``0 .. n_points - 1``.

    ``where`` maps a face row to a description for the message (e.g. ``"line 12"``);
    by default the message says ``face I``.
    """
    if faces.size == 0:
        return
    bad = (faces < 0) | (faces >= n_points)
    if bad.any():
        row = int(np.flatnonzero(bad.any(axis=1))[0])
        index = int(faces[row][bad[row]][0])
        place = where(row) if where else f"face {row}"
        raise UsdFaceError(f"{place} uses vertex {index}, but the file has {n_points} vertices "
                           f"(valid indices 0 .. {n_points - 1}); "
                           f"{int(bad.any(axis=1).sum())} faces index missing vertices", path)


def finish_scan(points, faces, normals, view_dirs, *, path, units=None, file_units=None,
                notes=(), view_source=None) -> Scan:
    """Check, clean and convert what a format reader parsed into a :class:`Scan`.

    Parameters
    ----------
    points : (N, 3) array
        Positions in the file's units.
    faces : (M, 3) int array or None
        Triangles; indices are checked against ``N`` (a UsdFaceError when out of range).
    normals, view_dirs : (N, 3) arrays or None
        Directions (any length); normalised here. ``view_dirs`` point from the
        surface towards the scanner.
    path : str or os.PathLike
        The file, for messages and ``Scan.source``.
    units : str or None
        Units the caller gave; they win over ``file_units``.
    file_units : str or None
        Units the file declares.
    notes : sequence of str
        Notes from the format reader.
    view_source : str or None
        Where the view directions came from, for the notes.
    """
    notes = list(notes)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(points)
    if n == 0:
        raise UsdFaceError("the scan has no points", path)
    if faces is not None:
        faces = np.asarray(faces, np.int64).reshape(-1, 3)
        check_face_indices(faces, n, path)

    # Units: the caller's, else the file's, else millimetres (said so).
    if units is not None:
        unit = normalize_units(units, path)
        if file_units is not None:
            declared = normalize_units(file_units, path, "units in the file")
            if declared != unit:
                notes.append(f"the file says its units are {declared!r}; using {unit!r} as asked")
    elif file_units is not None:
        unit = normalize_units(file_units, path, "units in the file")
    else:
        unit = "mm"
        notes.append("no units given or in the file: assuming millimetres")

    # Points with NaN or infinite coordinates, and the faces that used them.
    valid = np.isfinite(points).all(axis=1)
    if not valid.any():
        raise UsdFaceError(f"all {n} points have NaN or infinite coordinates", path)
    if not valid.all():
        dropped = n - int(valid.sum())
        points = points[valid]
        normals = None if normals is None else np.asarray(normals)[valid]
        view_dirs = None if view_dirs is None else np.asarray(view_dirs)[valid]
        msg = f"dropped {dropped} points with NaN or infinite coordinates"
        if faces is not None:
            keep = valid[faces].all(axis=1)
            remap = np.cumsum(valid) - 1
            if not keep.all():
                msg += f" and the {int((~keep).sum())} faces that used them"
            faces = remap[faces[keep]]
        notes.append(msg)
    if faces is not None and len(faces) == 0:
        faces = None

    normals = _unit_or_none(normals, "normals", notes)
    view_dirs = _unit_or_none(view_dirs, "view directions", notes)
    if view_dirs is not None and view_source:
        notes.append(f"view directions from {view_source}")
    if view_dirs is None:
        if normals is not None:
            notes.append("no view directions: the fit will use the file's normals")
        elif faces is not None:
            notes.append("no view directions: the fit will use normals of the triangles")
        else:
            notes.append("no view directions and no normals: the fit must estimate normals from the points")

    points = points * UNIT_SCALE[unit]
    extent = float(np.ptp(points, axis=0).max())
    if not _FACE_EXTENT_MM[0] <= extent <= _FACE_EXTENT_MM[1]:
        notes.append(f"the scan is {extent:.4g} mm across, which is unlike a face: check its units "
                     f"(read as {unit!r})")
    return Scan(points=points, faces=faces, normals=normals, view_dirs=view_dirs,
                source=os.fspath(path), units="mm", notes=notes)


def _unit_or_none(vectors, what: str, notes: list) -> np.ndarray | None:
    """Normalise (N, 3) vectors; None (with a note) if any is zero, NaN or infinite."""
    if vectors is None:
        return None
    vectors = np.asarray(vectors, np.float64).reshape(-1, 3)
    length = np.linalg.norm(vectors, axis=1)
    bad = ~(np.isfinite(length) & (length > 0))
    if bad.any():
        notes.append(f"ignoring the file's {what}: {int(bad.sum())} of {len(vectors)} are zero, NaN or infinite")
        return None
    return vectors / length[:, None]
