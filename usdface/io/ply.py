"""PLY scans: a vectorised reader (ASCII, binary little and big endian) and a writer.

The reader parses every element of the file (so that binary files with extra
elements, properties and lists are skipped correctly) and uses these:

``vertex`` element
    ``x, y, z`` (required) · normals ``nx, ny, nz`` or ``normal_x, normal_y, normal_z`` ·
    view directions (from the point towards the scanner) ``vx, vy, vz``,
    ``view_x, view_y, view_z`` or ``view_dir_x, view_dir_y, view_dir_z`` ·
    scanner position per vertex (view direction = normalize(s - p))
    ``sx, sy, sz``, ``scanner_x, scanner_y, scanner_z`` or
    ``viewpoint_x, viewpoint_y, viewpoint_z``.
``face`` element
    the list ``vertex_indices`` (or ``vertex_index``); polygons are split
    into triangle fans.
``camera`` element (VCG / MeshLab, PCL)
    ``view_px, view_py, view_pz``, the viewpoint: view direction =
    normalize(viewpoint - p) for every vertex.

Per-vertex view directions win over per-vertex scanner positions, which win
over a ``camera`` element. A ``comment units mm`` line in the header declares
the units. Everything else (colours, quality, texture coordinates, other
elements) is parsed and ignored.

Binary elements without lists are read with one ``np.frombuffer`` of a
structured dtype. Elements with lists take the same path when every row has
the same list lengths (all triangles); only elements whose lists vary in
length (mixed triangles and quads) walk their rows in Python to find where
each row starts, and then gather the values vectorised.
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.common import (Scan, fan_triangulate, finish_scan, fmt_bytes, fmt_float, parse_numbers, read_bytes,
                               short, tokens_per_line, units_from_comment)

#: PLY scalar type names and their numpy types.
PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}

NORMAL_NAMES = (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z"))
VIEW_DIR_NAMES = (("vx", "vy", "vz"), ("view_x", "view_y", "view_z"), ("view_dir_x", "view_dir_y", "view_dir_z"))
SCANNER_NAMES = (("sx", "sy", "sz"), ("scanner_x", "scanner_y", "scanner_z"),
                 ("viewpoint_x", "viewpoint_y", "viewpoint_z"))
CAMERA_NAMES = ("view_px", "view_py", "view_pz")
FACE_LIST_NAMES = ("vertex_indices", "vertex_index")

_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class _Property:
    name: str
    dtype: str                      # numpy type of the value
    count_dtype: str | None = None  # numpy type of the list length; None for a scalar


@dataclass
class _Element:
    name: str
    count: int
    properties: list


@dataclass
class _Header:
    fmt: str                        # "ascii", "binary_little_endian", "binary_big_endian"
    elements: list
    comments: list
    body_offset: int


def read_ply(path: str | os.PathLike, units: str | None = None, *, max_bytes: int | None = None) -> Scan:
    """Read a PLY scan (points or polygons, ASCII or binary) in millimetres: a :class:`Scan`, as
    :func:`usdface.io.scan.read_scan` documents (``units`` None reads a ``comment units ...`` header
    line, else assumes millimetres with a note).

    Raises UsdFaceError on a file that is not regular or too large, a bad header, a header that
    promises more data than the file holds, a truncated or malformed body, face indices declared as
    floats, faces indexing missing vertices, no points, all points NaN, or unknown units. Data after
    the last element is ignored with a note.
    """
    data = read_bytes(path, max_bytes)
    header = _parse_header(data, path)
    _check_size(header, len(data) - header.body_offset, path)
    notes = []
    elements = _parse_body(data, header, path, notes)

    vertex = elements.get("vertex")
    if vertex is None:
        raise UsdFaceError("the PLY file has no 'vertex' element", path)
    missing = [c for c in "xyz" if c not in vertex]
    if missing:
        have = ", ".join(short(n, 20) for n in list(vertex)[:8]) + (", ..." if len(vertex) > 8 else "")
        raise UsdFaceError(f"the 'vertex' element has no {', '.join(missing)} properties "
                           f"(it has {have or 'none'})", path)
    lists = [c for c in "xyz" if isinstance(vertex[c], tuple)]
    if lists:
        raise UsdFaceError(f"the vertex property {lists[0]!r} is a list; x, y, z must be scalar properties", path)
    points = _columns(vertex, "xyz")

    faces = None
    if "face" in elements:
        face = elements["face"]
        name = next((n for n in FACE_LIST_NAMES if n in face), None)
        if name is None:
            notes.append("the 'face' element has no vertex_indices list: read as a point cloud")
        elif not isinstance(face[name], tuple):
            raise UsdFaceError(f"the face property {name!r} is not a list", path)
        elif face[name][1].dtype.kind == "f":
            raise UsdFaceError(f"the face list {name!r} is declared as floats; vertex indices must have an "
                               f"integer type (e.g. 'property list uchar int {name}')", path)
        else:
            counts, indices = face[name]
            faces, dropped = fan_triangulate(counts, indices)
            if dropped:
                notes.append(f"ignored {dropped} faces with fewer than 3 vertices")
            if np.any(counts > 3):
                notes.append(f"split {int(np.count_nonzero(counts > 3))} polygons into triangles")

    normals = _find_columns(vertex, NORMAL_NAMES)
    view_dirs, view_source = _find_columns(vertex, VIEW_DIR_NAMES), "per-vertex view directions"
    if view_dirs is None:
        scanner = _find_columns(vertex, SCANNER_NAMES)
        if scanner is not None:
            with np.errstate(over="ignore", invalid="ignore"):
                view_dirs, view_source = scanner - points, "per-vertex scanner positions"
    if view_dirs is None and "camera" in elements and all(
            n in elements["camera"] and not isinstance(elements["camera"][n], tuple) for n in CAMERA_NAMES):
        camera = elements["camera"]
        viewpoint = _columns(camera, CAMERA_NAMES)
        if len(viewpoint) and np.isfinite(viewpoint[0]).all():
            if len(viewpoint) > 1:
                notes.append(f"the file has {len(viewpoint)} cameras: using the first")
            with np.errstate(over="ignore", invalid="ignore"):
                view_dirs = viewpoint[0] - points
            view_source = "the camera element's viewpoint " + _fmt_point(viewpoint[0])

    file_units = next((u for u in map(units_from_comment, header.comments) if u), None)
    return finish_scan(points, faces, normals, view_dirs, path=path, units=units, file_units=file_units,
                       notes=notes, view_source=view_source)


def write_ply(path: str | os.PathLike, points, faces=None, normals=None, view_dirs=None, binary: bool = True,
              comments: Sequence[str] = (), *, units: str | None = None, dtype="f4",
              byte_order: str = "<") -> None:
    """Write points (and triangles, normals, view directions) to a PLY file atomically.

    Parameters
    ----------
    path : str or os.PathLike
    points : (N, 3) float array
    faces : (M, 3) int array, optional
        Written as ``property list uchar int vertex_indices``.
    normals : (N, 3) float array, optional
        Written as ``nx, ny, nz``.
    view_dirs : (N, 3) float array, optional
        Directions towards the scanner, written as ``vx, vy, vz``.
    binary : bool
        Binary (default) or ASCII.
    comments : sequence of str
        Header comment lines.
    units : str, optional
        Adds ``comment units UNITS``.
    dtype : {"f4", "f8"}
        Float type of the vertex properties (``float`` or ``double``).
    byte_order : {"<", ">"}
        Little or big endian, for binary files.
    """
    from usdface.files import atomic_path, check_output_file

    points = np.asarray(points, np.float64).reshape(-1, 3)
    dtype = np.dtype(dtype).str[1:]
    if dtype not in ("f4", "f8"):
        raise ValueError(f"dtype must be float32 or float64, not {dtype}")
    if byte_order not in "<>":
        raise ValueError("byte_order must be '<' or '>'")
    columns, names = [points], ["x", "y", "z"]
    for arr, nm in ((normals, NORMAL_NAMES[0]), (view_dirs, VIEW_DIR_NAMES[0])):
        if arr is not None:
            columns.append(np.asarray(arr, np.float64).reshape(len(points), 3))
            names += nm
    table = np.concatenate(columns, axis=1)
    faces = None if faces is None else np.asarray(faces, np.int64).reshape(-1, 3)

    fmt = ("binary_little_endian" if byte_order == "<" else "binary_big_endian") if binary else "ascii"
    type_name = "float" if dtype == "f4" else "double"
    lines = ["ply", f"format {fmt} 1.0"]
    lines += [f"comment {c}" for c in comments]
    if units is not None:
        lines.append(f"comment units {units}")
    lines.append(f"element vertex {len(points)}")
    lines += [f"property {type_name} {n}" for n in names]
    if faces is not None:
        lines += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode("ascii")

    check_output_file(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(head)
        if binary:
            f.write(table.astype(byte_order + dtype).tobytes())
            if faces is not None:
                rec = np.empty(len(faces), [("n", "u1"), ("v", byte_order + "i4", (3,))])
                rec["n"], rec["v"] = 3, faces
                f.write(rec.tobytes())
        else:
            np.savetxt(f, table.astype(dtype), fmt="%.9g" if dtype == "f4" else "%.17g")
            if faces is not None:
                np.savetxt(f, np.concatenate([np.full((len(faces), 1), 3), faces], axis=1), fmt="%d")


# --- header --------------------------------------------------------------------------------------------------

#: The ``end_header`` line: alone on its line (trailing spaces and a CR allowed).
_END_HEADER = re.compile(rb"(?:^|\n)end_header[ \t\r]*(?:\n|$)")

_TYPE_HELP = "char, uchar, short, ushort, int, uint, float, double (or int8 ... float64)"


def _parse_header(data: bytes, path) -> _Header:
    if not data.startswith(b"ply"):
        raise UsdFaceError("not a PLY file: it does not start with 'ply'" if data else "the file is empty", path)
    end = _END_HEADER.search(data)
    if end is None:
        raise UsdFaceError("the PLY header has no 'end_header' line (is the file truncated?)", path)
    body_offset = end.end()
    lines = data[:end.start()].decode("latin-1").split("\n")
    fmt, elements, comments = None, [], []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words:
            continue
        key = words[0]

        def bad(why, _n=number, _line=line):
            return UsdFaceError(f"bad PLY header line {_n} ({short(_line.strip(), 40)}): {why}", path)

        if key == "format":
            if len(words) < 2 or words[1] not in _FORMATS:
                raise bad(f"the format must be one of {', '.join(_FORMATS)}")
            fmt = words[1]
        elif key in ("comment", "obj_info"):
            comments.append(line.split(None, 1)[1] if len(words) > 1 else "")
        elif key == "element":
            if len(words) != 3 or not re.fullmatch(r"[0-9]+", words[2]):
                raise bad("expected 'element NAME COUNT' with a non-negative integer count")
            if len(words[2]) > 30:
                raise bad(f"the count has {len(words[2])} digits, far more rows than any file holds")
            if elements and not elements[-1].properties and elements[-1].count:
                raise bad(f"the element before it, {short(elements[-1].name, 30)}, has rows but no properties")
            elements.append(_Element(words[1], int(words[2]), []))
        elif key == "property":
            if not elements:
                raise bad("a property before any element")
            if len(words) >= 2 and words[1] == "list":
                if len(words) != 5 or words[2] not in PLY_TYPES or words[3] not in PLY_TYPES:
                    raise bad(f"expected 'property list COUNT_TYPE VALUE_TYPE NAME', types {_TYPE_HELP}")
                if PLY_TYPES[words[2]][0] == "f":
                    raise bad("a list's length type must be an integer type")
                elements[-1].properties.append(_Property(words[4], PLY_TYPES[words[3]], PLY_TYPES[words[2]]))
            else:
                if len(words) != 3 or words[1] not in PLY_TYPES:
                    raise bad(f"expected 'property TYPE NAME', types {_TYPE_HELP}")
                elements[-1].properties.append(_Property(words[2], PLY_TYPES[words[1]]))
        else:
            raise bad(f"unknown keyword {short(key, 20)}")
    if fmt is None:
        raise UsdFaceError("the PLY header has no 'format' line", path)
    if elements and not elements[-1].properties and elements[-1].count:
        raise UsdFaceError(f"the PLY element {short(elements[-1].name, 30)} has rows but no properties", path)
    return _Header(fmt, elements, comments, body_offset)


def _check_size(header: _Header, body_bytes: int, path) -> None:
    """A UsdFaceError, before any parsing, when the header promises more rows than the body can hold.

    A binary row takes at least its scalars and list lengths, an ASCII row at least one
    value and a newline. So no count in the header, however large, makes the reader
    allocate more than a few times the file's size.
    """
    binary = header.fmt != "ascii"
    need = 0
    for el in header.elements:
        if binary:
            row = sum(np.dtype(p.count_dtype or p.dtype).itemsize for p in el.properties)
        else:
            row = 2 if el.properties else 0                      # a value and a newline
        need += el.count * row
        if need > body_bytes + (0 if binary else 1):
            raise UsdFaceError(f"the file ends early: the header promises {el.count} {short(el.name, 30)} rows "
                               f"(at least {fmt_bytes(need)} with those before), only {fmt_bytes(body_bytes)} "
                               f"follow the header (is it truncated, or a count wrong?)", path)


# --- body ----------------------------------------------------------------------------------------------------


def _parse_body(data: bytes, header: _Header, path, notes: list) -> dict:
    """Every element's properties: name -> {property: (n,) array, or (counts, flat values) for a list}.

    Data after the last element is ignored, with a note in ``notes``.
    """
    if header.fmt == "ascii":
        return _parse_ascii(data[header.body_offset:], header.elements, path, notes)
    order = _FORMATS[header.fmt]
    offset, out = header.body_offset, {}
    for el in header.elements:
        values, offset = _parse_binary_element(data, offset, el, order, path)
        out.setdefault(el.name, values)
    if offset < len(data) and data[offset:].strip(b" \t\r\n"):
        notes.append(f"ignored {fmt_bytes(len(data) - offset)} after the last element the header declares "
                     f"(check the header's element counts)")
    return out


def _parse_binary_element(data: bytes, offset: int, el: _Element, order: str, path):
    n = el.count
    lists = [p for p in el.properties if p.count_dtype]
    if not lists:
        dt = np.dtype([(f"f{i}", order + p.dtype) for i, p in enumerate(el.properties)])
        _need(data, offset, n * dt.itemsize, el, path)
        rec = np.frombuffer(data, dt, count=n, offset=offset) if n and dt.itemsize else np.zeros(n, dt)
        return {p.name: rec[f"f{i}"] for i, p in enumerate(el.properties)}, offset + n * dt.itemsize
    if n == 0:
        return {p.name: (np.zeros(0, np.int64), np.zeros(0, p.dtype)) if p.count_dtype else np.zeros(0, p.dtype)
                for p in el.properties}, offset

    # Fast path: every row has the first row's list lengths (e.g. all triangles).
    first = _row_list_counts(data, offset, el, order, path)
    row_bytes = sum(np.dtype(p.dtype).itemsize * first.get(i, 1) + (np.dtype(p.count_dtype).itemsize
                    if p.count_dtype else 0) for i, p in enumerate(el.properties))
    if offset + n * row_bytes <= len(data) and row_bytes < 2 ** 31:      # numpy's largest dtype
        fields = []
        for i, p in enumerate(el.properties):
            if p.count_dtype:
                fields.append((f"n{i}", order + p.count_dtype))
                fields.append((f"f{i}", order + p.dtype, (first[i],)))
            else:
                fields.append((f"f{i}", order + p.dtype))
        rec = np.frombuffer(data, np.dtype(fields), count=n, offset=offset)
        if all(np.all(rec[f"n{i}"] == first[i]) for i in first):
            out = {}
            for i, p in enumerate(el.properties):
                if p.count_dtype:
                    out[p.name] = (np.full(n, first[i], np.int64), rec[f"f{i}"].reshape(-1))
                else:
                    out[p.name] = rec[f"f{i}"]
            return out, offset + n * row_bytes

    # Ragged lists: walk the rows to find where each starts, then gather vectorised.
    buf = np.frombuffer(data, np.uint8)
    starts = np.empty(n, np.int64)
    readers = [(struct.Struct(order + _struct_code(p.count_dtype)) if p.count_dtype else None,
                np.dtype(p.dtype).itemsize) for p in el.properties]
    pos = offset
    try:
        for r in range(n):
            starts[r] = pos
            for reader, size in readers:
                if reader is None:
                    pos += size
                else:
                    c = reader.unpack_from(data, pos)[0]
                    if c < 0:
                        raise UsdFaceError(f"element {short(el.name, 30)} row {r} has a negative list length {c}",
                                           path)
                    pos += reader.size + c * size
    except struct.error:
        raise UsdFaceError(f"the file ends early, in element {short(el.name, 30)} ({n} rows) (is it truncated?)",
                           path) from None
    _need(data, offset, pos - offset, el, path)
    out, cursor = {}, starts.copy()
    for p in el.properties:
        size = np.dtype(p.dtype).itemsize
        if p.count_dtype:
            csize = np.dtype(p.count_dtype).itemsize
            counts = _gather(buf, cursor, order + p.count_dtype).astype(np.int64)
            cursor += csize
            total = int(counts.sum())
            first_of_row = np.cumsum(counts) - counts
            byte_pos = np.repeat(cursor, counts) + (np.arange(total) - np.repeat(first_of_row, counts)) * size
            out[p.name] = (counts, _gather(buf, byte_pos, order + p.dtype))
            cursor += counts * size
        else:
            out[p.name] = _gather(buf, cursor, order + p.dtype)
            cursor += size
    return out, pos


def _struct_code(numpy_type: str) -> str:
    return {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I"}[numpy_type]


def _row_list_counts(data, offset, el, order, path) -> dict:
    """The list lengths of the row at ``offset``: property index -> length."""
    counts, pos = {}, offset
    for i, p in enumerate(el.properties):
        if p.count_dtype:
            code = struct.Struct(order + _struct_code(p.count_dtype))
            _need(data, pos, code.size, el, path)
            c = code.unpack_from(data, pos)[0]
            if c < 0:
                raise UsdFaceError(f"element {short(el.name, 30)} row 0 has a negative list length {c}", path)
            counts[i] = c
            pos += code.size + c * np.dtype(p.dtype).itemsize
        else:
            pos += np.dtype(p.dtype).itemsize
    return counts


def _gather(buf: np.ndarray, byte_pos: np.ndarray, dtype: str) -> np.ndarray:
    """Values of ``dtype`` starting at each of ``byte_pos`` in the byte array ``buf``."""
    size = np.dtype(dtype).itemsize
    raw = buf[byte_pos[:, None] + np.arange(size)]
    return np.ascontiguousarray(raw).view(dtype).reshape(-1)


def _need(data: bytes, offset: int, nbytes: int, el: _Element, path) -> None:
    if offset + nbytes > len(data):
        raise UsdFaceError(f"the file ends early: element {short(el.name, 30)} ({el.count} rows) needs "
                           f"{fmt_bytes(nbytes)}, only {fmt_bytes(max(len(data) - offset, 0))} remain "
                           f"(is it truncated?)", path)


def _parse_ascii(body: bytes, elements: list, path, notes: list) -> dict:
    """ASCII body: one row per non-blank line; properties gathered column-wise, vectorised over rows."""
    ntok = tokens_per_line(body)
    ntok = ntok[ntok > 0]
    needed_rows = sum(el.count for el in elements)
    if len(ntok) < needed_rows:
        promised = ", ".join(f"{e.count} {short(e.name, 20)}" for e in elements[:4]) + (", ..." if len(elements) > 4
                                                                                       else "")
        raise UsdFaceError(f"the file ends early: the header promises {needed_rows} rows ({promised}), "
                           f"the body has {len(ntok)} lines (is it truncated?)", path)
    total = int(ntok[:needed_rows].sum())
    line_start = np.concatenate(([0], np.cumsum(ntok)))
    if len(ntok) > needed_rows:
        # Extra lines after the last element: parse only the promised rows, and say so.
        notes.append(f"ignored {len(ntok) - needed_rows} lines after the last element the header declares "
                     f"(check the header's element counts)")
        body = body[:_offset_after_lines(body, needed_rows)]
    flat = parse_numbers(body, total, path, "the PLY body")
    out, row = {}, 0
    for el in elements:
        starts = line_start[row:row + el.count]
        ends = line_start[row + 1:row + el.count + 1]
        row += el.count
        cursor, values = starts.copy(), {}
        for p in el.properties:
            short_rows = cursor >= ends
            if np.any(short_rows):
                _ascii_row_error(el, p, int(np.flatnonzero(short_rows)[0]), "has too few values", path)
            if p.count_dtype:
                raw = flat[cursor]
                ok = _representable(raw, p.count_dtype) & (raw >= 0)
                if not np.all(ok):
                    r = int(np.flatnonzero(~ok)[0])
                    _ascii_row_error(el, p, r, f"has the list length {fmt_float(raw[r])}, not an integer "
                                               f"of its type", path)
                counts = raw.astype(np.int64)
                cursor = cursor + 1
                over = cursor + counts > ends
                if np.any(over):
                    _ascii_row_error(el, p, int(np.flatnonzero(over)[0]),
                                     "has fewer values than its list length says", path)
                first_of_row = np.cumsum(counts) - counts
                idx = np.repeat(cursor, counts) + (np.arange(int(counts.sum())) - np.repeat(first_of_row, counts))
                values[p.name] = (counts, _as_type(flat[idx], p, el, path))
                cursor = cursor + counts
            else:
                values[p.name] = _as_type(flat[cursor], p, el, path)
                cursor = cursor + 1
        extra = cursor != ends
        if np.any(extra):
            r = int(np.flatnonzero(extra)[0])
            raise UsdFaceError(f"element {short(el.name, 30)} row {r} has {int(ends[r] - starts[r])} values, "
                               f"the header says {int(cursor[r] - starts[r])}", path)
        out.setdefault(el.name, values)
    return out


def _offset_after_lines(body: bytes, nlines: int) -> int:
    """Byte offset just after the ``nlines``-th non-blank line."""
    if nlines == 0:
        return 0
    line = int(np.flatnonzero(tokens_per_line(body) > 0)[nlines - 1])
    newlines = np.flatnonzero(np.frombuffer(body, np.uint8) == 10)
    return len(body) if line >= len(newlines) else int(newlines[line]) + 1


def _representable(values: np.ndarray, dtype: str) -> np.ndarray:
    """Which of the float64 ``values`` are integers within the range of the integer type ``dtype``."""
    info = np.iinfo(dtype)
    with np.errstate(invalid="ignore"):
        return (values == np.round(values)) & (values >= info.min) & (values <= info.max)


def _as_type(values: np.ndarray, p: _Property, el: _Element, path) -> np.ndarray:
    """ASCII values as the property's declared type (a ``float`` is rounded to float32, as in binary files).

    Values of an integer property must be integers within its type's range.
    """
    if p.dtype[0] == "f":
        with np.errstate(over="ignore"):
            return values.astype(p.dtype)
    bad = ~_representable(values, p.dtype)
    if np.any(bad):
        raise UsdFaceError(f"element {short(el.name, 30)} property {short(p.name, 30)} is of integer type "
                           f"{np.dtype(p.dtype).name} but has the value {fmt_float(values[bad][0])}", path)
    return values.astype(p.dtype)


def _ascii_row_error(el, p, row, why, path):
    raise UsdFaceError(f"element {short(el.name, 30)} row {row} {why} (at property {short(p.name, 30)})", path)


# --- helpers -------------------------------------------------------------------------------------------------


def _columns(values: dict, names) -> np.ndarray:
    with np.errstate(invalid="ignore"):         # a signalling NaN (e.g. a flipped byte) becomes a quiet one
        return np.stack([np.asarray(values[n], np.float64) for n in names], axis=1)


def _find_columns(values: dict, name_sets) -> np.ndarray | None:
    for names in name_sets:
        if all(n in values and not isinstance(values[n], tuple) for n in names):
            return _columns(values, names)
    return None


def _fmt_point(p) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in p) + ")"
