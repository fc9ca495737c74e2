"""What every reader under :mod:`usdface.io` shares, below the readers themselves.

- input files: :func:`check_input_file` (a regular, readable file under a size cap) and
  :func:`read_bytes` (its bytes, never blocking on a FIFO nor reading a device);
- dispatch: :func:`reader_for` picks a reader from a table keyed by file suffix
  (``{".ply": read_ply, ".obj": read_obj}``), so a format is added by one entry and the
  readers never import each other;
- JSON: :func:`read_json`, the one JSON reader (depth, huge numbers, duplicate keys, encodings);
- text parsing, vectorised over bytes: :func:`tokens_per_line`, :func:`parse_numbers`;
- messages: :func:`short` (echoed names and values truncated), :func:`fmt_float` (plain
  floats, never a numpy repr), :func:`fmt_bytes`;
- units: :data:`UNIT_SCALE`, :func:`normalize_units`, :func:`units_from_comment`;
- scans: the :class:`Scan` every scan reader returns, :func:`fan_corners` /
  :func:`fan_triangulate` (the one fan triangulation in usdface),
  :func:`check_face_indices` and :func:`finish_scan` (what every scan format shares).

A scan is a set of measured surface points in millimetres, with optional triangles, unit
normals and unit view directions (from each point towards the scanner, the direction the
fit weights its residuals along; Marschner et al. 2000, section 3).
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError

# --- input files: the checks live in usdface.files (every stage's inputs use them too) ---------------------

from usdface.files import DEFAULT_MAX_BYTES, check_input_file, fmt_bytes, read_bytes  # noqa: E402,F401


# --- dispatch ------------------------------------------------------------------------------------------------


def reader_for(path: str | os.PathLike, readers: Mapping[str, Callable], what: str) -> Callable:
    """The reader in ``readers`` (lower-case suffix -> callable) for ``path``'s suffix.

    Raises
    ------
    UsdFaceError
        The suffix is missing or not in the table; the message lists the known ones.
    """
    ext = pathlib.Path(path).suffix.lower()
    known = " or ".join(readers)
    if not ext:
        raise UsdFaceError(f"the file name has no extension: use a {known} file", path)
    if ext not in readers:
        raise UsdFaceError(f"unknown {what} format {short(ext, 20)}: use a {known} file", path)
    return readers[ext]


# --- messages ------------------------------------------------------------------------------------------------


def short(value, limit: int = 60) -> str:
    """``repr`` of a name or token for a message, cut to about ``limit`` characters.

    Strings are quoted and escaped (one line whatever they hold); numbers are formatted
    plainly; other values are described by type, never dumped whole.
    """
    if isinstance(value, str):
        # Cut by escaped length: a control or astral character takes up to 10 characters in a repr.
        width = np.cumsum([len(repr(c)) - 2 for c in value[:limit + 1]])
        keep = int(np.searchsorted(width, limit, side="right")) if len(width) else 0
        text = repr(value[:keep])
        return text if keep >= len(value) else f"{text[:-1]}...{text[-1]} ({len(value)} characters)"
    if isinstance(value, bool) or value is None:
        return {True: "true", False: "false", None: "null"}[value]
    if isinstance(value, (int, np.integer)):
        text = str(int(value)) if abs(int(value)) < 10 ** 30 else f"an integer of {len(str(abs(int(value))))} digits"
        return text
    if isinstance(value, (float, np.floating)):
        return fmt_float(value)
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} item{'s' if len(value) != 1 else ''}"
    if isinstance(value, dict):
        return f"an object of {len(value)} item{'s' if len(value) != 1 else ''}"
    return type(value).__name__


def fmt_float(value) -> str:
    """A float for a message: ``-215.49``, ``1e+300``, ``nan``, ``inf`` (never ``np.float64(...)``)."""
    return f"{float(value):.6g}"


# --- text parsing --------------------------------------------------------------------------------------------

#: Bytes 0..32 (space, tab, CR, LF and other control bytes) become spaces: one notion of whitespace
#: for :func:`tokens_per_line` and :func:`parse_numbers`.
_WHITESPACE = bytes(b if b > 32 else 32 for b in range(256))


def tokens_per_line(buf: bytes) -> np.ndarray:
    """The number of whitespace-separated tokens on each line of ``buf`` (split at ``\\n``).

    Vectorised over bytes: any byte <= 32 (space, tab, CR, LF, ...) separates tokens.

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


def parse_numbers(text: bytes | str, expected: int, path, what: str) -> np.ndarray:
    """All whitespace-separated numbers in ``text`` as float64; a UsdFaceError unless there are ``expected``.

    Whitespace is any byte <= 32, as in :func:`tokens_per_line`; ``str`` text is taken as latin-1.
    """
    if expected == 0:
        return np.zeros(0)
    raw = text.encode("latin-1") if isinstance(text, str) else bytes(text)
    raw = raw.translate(_WHITESPACE)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)       # numpy < 3 warns on unparsable text
            values = np.fromstring(raw, sep=" ")
    except (ValueError, DeprecationWarning):
        values = None
    if values is None or values.size != expected:
        bad = next((t for t in raw.split() if not _is_number(t)), None)
        if bad is not None:
            raise UsdFaceError(f"{what}: {short(bad.decode('latin-1'), 40)} is not a number", path)
        raise UsdFaceError(f"{what}: expected {expected} numbers, found "
                           f"{'fewer' if values is None else values.size}", path)
    return values


def _is_number(token: bytes) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


# --- units ---------------------------------------------------------------------------------------------------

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
#: (Possessive quantifiers: no backtracking, so a long comment costs linear time.)
_UNITS_COMMENT = re.compile(r"^\s*+units?+\s*+[:=]?+\s*+([A-Za-z]++)\s*+$", re.IGNORECASE)


def normalize_units(units: str, path=None, what: str = "units") -> str:
    """The canonical name (``"mm"``, ``"cm"``, ``"dm"``, ``"m"``, ``"in"``) of a unit name, or a UsdFaceError."""
    key = str(units).strip().lower()
    if key not in _UNIT_ALIASES:
        raise UsdFaceError(f"unknown {what} {short(str(units), 30)}: use one of {', '.join(UNIT_SCALE)}", path)
    return _UNIT_ALIASES[key]


def units_from_comment(text: str) -> str | None:
    """The unit name a comment declares (``units mm``, ``Units: metres``), or None."""
    m = _UNITS_COMMENT.match(text)
    return m.group(1) if m else None


# --- scans ---------------------------------------------------------------------------------------------------

#: Extents (mm) outside which a scan is unlikely to be a face, so its units are suspect.
_FACE_EXTENT_MM = (20.0, 5000.0)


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


def fan_corners(counts) -> tuple[np.ndarray, np.ndarray]:
    """Triangle fans of polygons, as positions into their flat corner list.

    Parameters
    ----------
    counts : (F,) int array
        Number of corners of each polygon; polygons with fewer than three get no triangle.

    Returns
    -------
    corners : (T, 3) int64 array
        Triangle ``j`` of polygon ``f`` (starting at flat position ``s``) is
        ``(s, s + j + 1, s + j + 2)``, ``j = 0 .. counts[f] - 3``; triangles in polygon order.
    face_of_triangle : (T,) int64 array
        The polygon each triangle came from.
    """
    counts = np.asarray(counts, np.int64).reshape(-1)
    ntri = np.maximum(counts - 2, 0)
    face_of_triangle = np.repeat(np.arange(len(counts)), ntri)
    start = (np.cumsum(counts) - counts)[face_of_triangle]
    j = np.arange(int(ntri.sum())) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    return np.stack([start, start + j + 1, start + j + 2], axis=1), face_of_triangle


def fan_triangulate(counts, indices) -> tuple[np.ndarray, int]:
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
    counts = np.asarray(counts, np.int64).reshape(-1)
    indices = np.asarray(indices, np.int64).reshape(-1)
    if counts.size and counts.min() == counts.max() == 3 and indices.size == 3 * counts.size:
        return indices.reshape(-1, 3), 0                                          # all triangles
    corners, _ = fan_corners(counts)
    return indices[corners], int(np.count_nonzero(counts < 3))


def check_face_indices(faces: np.ndarray, n_points: int, path, where=None) -> None:
    """A UsdFaceError if a face uses a vertex index outside ``0 .. n_points - 1``.

    ``where`` maps a face row to a description for the message (e.g. ``"line 12"``);
    by default the message says ``face I``.
    """
    if faces.size == 0:
        return
    bad = (faces < 0) | (faces >= n_points)
    if bad.any():
        rows = np.flatnonzero(bad.any(axis=1))
        row = int(rows[0])
        index = int(faces[row][bad[row]][0])
        place = where(row) if where else f"face {row}"
        what = f"vertex {index} (a negative index)" if index < 0 else f"vertex {index}"
        raise UsdFaceError(f"{place} uses {what}, but the file has {n_points} vertices "
                           f"(valid indices 0 .. {n_points - 1}); {len(rows)} faces index missing vertices", path)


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
    # over 80 lines, kept whole: the scan's checks in the order a user meets them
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

    # Points with NaN or infinite coordinates (also after conversion to mm), and the faces that used them.
    with np.errstate(over="ignore", invalid="ignore"):
        points = points * UNIT_SCALE[unit]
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

    with np.errstate(over="ignore", invalid="ignore"):
        extent = float(np.max(points.max(axis=0) - points.min(axis=0)))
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
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        big = np.abs(vectors).max(axis=1, keepdims=True)          # scale first: no overflow for huge vectors
        scaled = vectors / big
        length = np.linalg.norm(scaled, axis=1)
        bad = ~(np.isfinite(big[:, 0]) & (big[:, 0] > 0) & np.isfinite(length) & (length > 0))
    if bad.any():
        notes.append(f"ignoring the file's {what}: {int(bad.sum())} of {len(vectors)} are zero, NaN or infinite")
        return None
    return scaled / length[:, None]


#: Digits of a JSON integer kept as a Python int; a longer one becomes a float (inf past 1e308), so
#: that a 400-digit number is a value the readers' finite checks refuse, never an OverflowError.
JSON_INT_DIGITS = 18

#: Deepest nesting of arrays and objects a JSON input may have (usdface's files nest 4 deep).
JSON_MAX_DEPTH = 64


class DuplicateKey(ValueError):
    """A key repeated in one JSON object (raised by :func:`reject_repeated_keys`; ``args[0]`` is the key)."""


def entry_name(entry, label: str, default: str, path=None) -> str:
    """The ``name`` of one entry of a JSON list (a light, a hat's target): ``entry`` must be an object and its name,
    ``default`` when it gives none, a non-empty string; errors name the file and the entry by ``label``
    (``lights[2]``, ``target 2``)."""
    if not isinstance(entry, dict):
        raise UsdFaceError(f"{label} must be a JSON object", path)
    name = entry.get("name", default)
    if not isinstance(name, str) or not name:
        raise UsdFaceError(f"{label}: 'name' must be a non-empty string", path)
    return name


def reject_repeated_keys(pairs):
    """A ``json.loads`` ``object_pairs_hook``: the object as a dict, :class:`DuplicateKey` on a repeated key."""
    out = {}
    for k, v in pairs:
        if k in out:
            raise DuplicateKey(k)
        out[k] = v
    return out


def _json_int(text: str):
    return int(text) if len(text.lstrip("-")) <= JSON_INT_DIGITS else float(text)


def _json_depth(raw: bytes) -> int:
    """The deepest nesting of ``[`` and ``{`` in JSON text ``raw`` (brackets inside strings aside), vectorised."""
    b = np.frombuffer(raw, np.uint8)
    if not len(b):
        return 0
    quote = b == ord('"')
    # a quote escaped by an odd run of backslashes before it does not open or close a string
    bs = b == ord("\\")
    if bs.any():
        c = np.cumsum(bs, dtype=np.int32)
        reset = np.maximum.accumulate(np.where(bs, 0, c))
        odd = np.zeros(len(b), bool)
        odd[1:] = ((c - reset)[:-1] & 1).astype(bool)
        quote &= ~odd
    inside = (np.cumsum(quote, dtype=np.int32) - quote) & 1
    step = (b == ord("[")).astype(np.int8) + (b == ord("{")) - (b == ord("]")) - (b == ord("}"))
    step[inside.astype(bool)] = 0
    return int(np.cumsum(step, dtype=np.int32).max())


def read_json(path, kind: str, max_bytes: int = 16 << 20, *, unique_keys: bool = True, object_only: bool = True):
    """A JSON file of kind ``kind`` (for messages: "board", "marker map"), every way it can be hostile one
    :class:`UsdFaceError` naming the file: not a regular file or over ``max_bytes``, not UTF-8 (a BOM is
    allowed), not JSON, nested deeper than :data:`JSON_MAX_DEPTH`, a key repeated in an object
    (``unique_keys``), not an object (``object_only``). Integers longer than :data:`JSON_INT_DIGITS`
    digits become floats (so huge ones are inf, for the readers' finite checks); ``NaN`` and
    ``Infinity`` literals are kept for them to refuse."""
    raw = read_bytes(path, max_bytes)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise UsdFaceError(f"is not a {kind} JSON file (not UTF-8 text)", path) from None
    if _json_depth(raw) > JSON_MAX_DEPTH:
        raise UsdFaceError(f"is not a {kind} file: its JSON is nested more than {JSON_MAX_DEPTH} deep", path)
    try:
        hook = reject_repeated_keys if unique_keys else None
        data = json.loads(text, parse_int=_json_int, object_pairs_hook=hook)
    except DuplicateKey as exc:
        raise UsdFaceError(f"the key {short(str(exc.args[0]), 30)!r} appears twice in one object", path) from None
    except json.JSONDecodeError as exc:
        raise UsdFaceError(f"is not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}): not a valid "
                           f"{kind} JSON file", path) from None
    except RecursionError:  # the depth check counts brackets; this is the parser's own limit
        raise UsdFaceError(f"is not a {kind} file: its JSON is nested too deeply", path) from None
    if object_only and not isinstance(data, dict):
        raise UsdFaceError(f"must hold a JSON object (the {kind} description), found {type(data).__name__}", path)
    return data
