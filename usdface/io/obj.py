"""OBJ scans: ``v``, ``vn`` and ``f`` lines, read vectorised.

Faces may use any of the forms ``v``, ``v/vt``, ``v//vn`` and ``v/vt/vn``,
negative (relative) indices, and any number of corners (split into triangle
fans). Vertex normals come from ``vn`` when every vertex gets one consistent
normal through the faces, or when there are exactly as many ``vn`` as ``v``
lines and the faces do not say otherwise (point clouds). ``# units m`` declares
the units. Other statements (``vt``, ``o``, ``g``, ``usemtl``, ``l``, ...) are
ignored. OBJ has no standard way to store where the scanner was, so an OBJ
scan has no view directions.

The file is split into statements, and the numbers parsed and indexed,
vectorised over its bytes with numpy (no Python loop over lines).
"""

from __future__ import annotations

import os
import re

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.common import Scan, fan_triangulate, finish_scan, parse_numbers, read_bytes, tokens_per_line


def read_obj(path: str | os.PathLike, units: str | None = None, *, max_bytes: int | None = None) -> Scan:
    """Read an OBJ scan (points or polygons) in millimetres: a :class:`Scan`, as
    :func:`usdface.io.scan.read_scan` documents (``units`` None reads a ``# units ...``
    comment, else assumes millimetres with a note).

    Raises UsdFaceError on a file that is not regular or too large, malformed statements, faces
    indexing missing vertices, no vertices, all vertices NaN, or unknown units.
    """
    data = read_bytes(path, max_bytes)
    buf, line_end, keyword, arg_start = _statements(data)
    notes = []

    m = _UNITS_COMMENT.search(data)
    file_units = m.group(1).decode("ascii") if m else None

    v_lines = np.flatnonzero(keyword == _V)
    if v_lines.size == 0:
        raise UsdFaceError("the OBJ file has no vertices ('v' lines)" if data.strip() else "the file is empty", path)
    points = _vectors(_arguments(buf, arg_start, line_end, v_lines), v_lines, path, "vertex ('v')")
    vn_lines = np.flatnonzero(keyword == _VN)
    vn = _vectors(_arguments(buf, arg_start, line_end, vn_lines), vn_lines, path, "normal ('vn')") \
        if vn_lines.size else None

    faces, normals = None, None
    f_lines = np.flatnonzero(keyword == _F)
    corner_vn = None
    if f_lines.size:
        counts, corner_v, corner_vn = _face_corners(_arguments(buf, arg_start, line_end, f_lines), f_lines, path)
        # Relative (negative) indices count back from the statements read so far.
        line_of_corner = np.repeat(f_lines, counts)
        corner_v = _resolve(corner_v, np.searchsorted(v_lines, line_of_corner), len(points), "vertex",
                            line_of_corner, path)
        if corner_vn is not None:
            n_vn = 0 if vn is None else len(vn)
            corner_vn = _resolve(corner_vn, np.searchsorted(vn_lines, line_of_corner), n_vn, "normal",
                                 line_of_corner, path)
        faces, dropped = fan_triangulate(counts, corner_v)
        if dropped:
            notes.append(f"ignored {dropped} faces with fewer than 3 vertices")
        if np.any(counts > 3):
            notes.append(f"split {int(np.count_nonzero(counts > 3))} polygons into triangles")

    if vn is not None:
        normals, why = _vertex_normals(len(points), corner_v if f_lines.size else None, corner_vn, vn)
        if normals is None:
            notes.append(f"ignoring the {len(vn)} 'vn' normals: {why}")
    return finish_scan(points, faces, normals, None, path=path, units=units, file_units=file_units, notes=notes)


#: Keyword codes of the statements the reader uses (anything else is ignored).
_OTHER, _V, _VN, _F = 0, 1, 2, 3

_WS = rb"[\x00-\x09\x0b-\x20]*+"         # whitespace within a line (possessive: no backtracking)
#: ``# units mm`` (any number of ``#``, ``unit`` or ``units``, an optional ``:`` or ``=``).
_UNITS_COMMENT = re.compile(rb"^" + _WS + rb"#++" + _WS + rb"units?+" + _WS + rb"[:=]?+" + _WS + rb"([A-Za-z]++)"
                            + _WS + rb"$", re.MULTILINE | re.IGNORECASE)


def _statements(data: bytes):
    """Split an OBJ file into statements, vectorised over bytes.

    Returns
    -------
    buf : (B,) uint8 array
        The file's bytes with a newline appended.
    line_end : (L,) int64 array
        Position of each line's newline in ``buf``.
    keyword : (L,) int8 array
        :data:`_V`, :data:`_VN`, :data:`_F` or :data:`_OTHER` (blank lines, comments, ``vt``, ...).
    arg_start : (L,) int64 array
        Where each line's arguments start (just after its keyword).
    """
    buf = np.frombuffer(data + b"\n", np.uint8)
    line_end = np.flatnonzero(buf == 10)
    line_start = np.concatenate(([0], line_end[:-1] + 1))
    ws = buf <= 32
    token_start = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))
    token_end = np.flatnonzero(~ws & np.concatenate((ws[1:], [True]))) + 1
    del ws
    first = np.minimum(np.searchsorted(token_start, line_start), max(len(token_start) - 1, 0))
    keyword = np.full(len(line_end), _OTHER, np.int8)
    arg_start = line_end.copy()
    if len(token_start):
        s, e = token_start[first], token_end[first]
        has = s < line_end                                           # the line's first token
        n = e - s
        b0, b1 = buf[s], buf[np.minimum(s + 1, len(buf) - 1)]
        keyword[has & (n == 1) & (b0 == ord("v"))] = _V
        keyword[has & (n == 2) & (b0 == ord("v")) & (b1 == ord("n"))] = _VN
        keyword[has & (n == 1) & (b0 == ord("f"))] = _F
        arg_start = np.where(has, e, line_end)
    return buf, line_end, keyword, arg_start


def _arguments(buf: np.ndarray, arg_start: np.ndarray, line_end: np.ndarray, rows: np.ndarray) -> bytes:
    """The arguments of the statements ``rows``, each ending with its newline, one after another."""
    inside = np.zeros(len(buf) + 1, np.int8)
    inside[arg_start[rows]] += 1
    inside[line_end[rows] + 1] -= 1
    return buf[np.cumsum(inside[:-1], dtype=np.int8).astype(bool)].tobytes()


def _vectors(text: bytes, rows: np.ndarray, path, what: str) -> np.ndarray:
    """The first three numbers of each statement (one per line of ``text``, from lines ``rows``), as (n, 3) float64."""
    ntok = tokens_per_line(text)[:len(rows)]
    short = ntok < 3
    if np.any(short):
        r = int(rows[np.flatnonzero(short)[0]])
        raise UsdFaceError(f"line {r + 1}: a {what} needs 3 numbers, found {int(ntok[short][0])}", path)
    flat = parse_numbers(text, int(ntok.sum()), path, f"the {what} lines")
    if np.all(ntok == ntok[0]):
        return flat.reshape(len(rows), -1)[:, :3].copy()
    starts = np.cumsum(ntok) - ntok
    return flat[starts[:, None] + np.arange(3)]


def _face_corners(raw: bytes, rows: np.ndarray, path):
    """Corners of the ``f`` statements ``rows`` (their arguments, one per line of ``raw``).

    Returns
    -------
    counts : (F,) int64 array
        Corners per face.
    corner_v : (sum(counts),) int64 array
        Vertex index of each corner as written (1-based, or negative).
    corner_vn : (sum(counts),) int64 array or None
        Normal index of each corner as written, 0 where the corner has none;
        None when no corner has one.
    """
    counts = tokens_per_line(raw)[:len(rows)]
    arr = np.frombuffer(raw, np.uint8)
    ws = arr <= 32
    token_start = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))
    slashes = np.flatnonzero(arr == 47)
    per_token = np.bincount(np.searchsorted(token_start, slashes, side="right") - 1,
                            minlength=token_start.size)                  # slashes in each corner token
    if np.any(per_token > 2):
        _bad_face(rows, counts, per_token > 2, path, "a corner has more than two '/'")
    line_start = np.cumsum(counts) - counts
    k_line = per_token[line_start[counts > 0]] if per_token.size else np.zeros(0, np.int64)
    k = np.zeros(len(counts), np.int64)
    k[counts > 0] = k_line
    mixed = per_token != np.repeat(k, counts)
    if np.any(mixed):
        _bad_face(rows, counts, mixed, path, "its corners mix the forms v, v/vt, v//vn, v/vt/vn")
    text = raw.replace(b"//", b"/0/").replace(b"/", b" ")
    per_corner = np.repeat(k + 1, counts)
    flat = parse_numbers(text, int(per_corner.sum()), path, "the face ('f') lines")
    first = np.cumsum(per_corner) - per_corner
    for bad_value, why in ((flat != np.round(flat), "an index is not an integer"),
                           (np.abs(flat) > 2.0 ** 53, "an index is far larger than any file holds")):
        bad_value = np.flatnonzero(bad_value)
        if bad_value.size:
            bad = np.zeros(len(first), bool)
            bad[np.searchsorted(first, bad_value, side="right") - 1] = True
            _bad_face(rows, counts, bad, path, why)
    corner_v = flat[first].astype(np.int64)
    has_vn = np.repeat(k == 2, counts)
    corner_vn = None
    if has_vn.any():
        corner_vn = np.zeros(len(corner_v), np.int64)
        corner_vn[has_vn] = flat[first[has_vn] + 2].astype(np.int64)
    return counts, corner_v, corner_vn


def _bad_face(rows, counts, bad_corner, path, why):
    face = int(np.repeat(np.arange(len(counts)), counts)[np.flatnonzero(bad_corner)[0]])
    raise UsdFaceError(f"line {int(rows[face]) + 1}: bad face: {why}", path)


def _resolve(index, n_before, n_total, what, line_of_corner, path):
    """1-based or negative OBJ indices to 0-based ones, checked against what exists."""
    out = np.where(index < 0, n_before + index, index - 1)
    bad = (index == 0) | (out < 0) | (out >= n_total)
    if what == "normal":
        bad &= index != 0                      # 0 marks a corner without a normal
        out = np.where(index == 0, -1, out)
    if np.any(bad):
        c = int(np.flatnonzero(bad)[0])
        i, line = int(index[c]), int(line_of_corner[c]) + 1
        plural = "vertices" if what == "vertex" else what + "s"
        if i == 0:
            why = f"{what} 0, but OBJ indices start at 1"
        elif i < 0:
            why = (f"{what} {i}, which counts back {-i} from line {line}, but only {int(n_before[c])} {plural} "
                   f"come before it")
        else:
            why = f"{what} {i}, but the file has {n_total} {plural} (OBJ indices start at 1)"
        raise UsdFaceError(f"line {line}: a face uses {why}", path)
    return out


def _vertex_normals(n_points, corner_v, corner_vn, vn):
    """Per-vertex normals from ``vn``, or (None, why) when they do not map onto vertices one to one."""
    if corner_vn is None or corner_v is None:
        if len(vn) == n_points:
            return vn, ""
        return None, f"no face says which vertex each belongs to, and there are {n_points} vertices"
    if np.any(corner_vn < 0):
        return None, "some face corners have no normal"
    assigned = np.full(n_points, -1, np.int64)
    assigned[corner_v] = corner_vn
    if np.any(assigned < 0):
        return None, "some vertices are in no face"
    unit = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
    if np.any(np.einsum("ij,ij->i", unit[assigned[corner_v]], unit[corner_vn]) < 1 - 1e-6):
        return None, "faces give the same vertex different normals"
    return vn[assigned], ""
