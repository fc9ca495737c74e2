"""Motion-capture marker takes: C3D (through ``ezc3d``), TRC and a plain CSV, and the marker map.

Every reader returns a :class:`MarkerTake`: the marker names, the rate, the units the file
declared, the frame count and the file's first frame number; positions come as float32
millimetres, ``NaN`` where a marker is missing (a gap is never a zero position), either all at
once (:meth:`MarkerTake.read_all`) or in chunks of frames (:meth:`MarkerTake.chunks`).

Streaming: ``ezc3d`` reads a whole C3D file into memory (it has no partial read), so a C3D take
is held whole (float32, 12 bytes per marker per frame). TRC and CSV are parsed in blocks of
lines (:data:`STREAM_BLOCK_BYTES`): :func:`read_markers` checks every line once (cell counts,
numbers, consecutive frames, which markers are never seen) and keeps the positions when they
fit in :data:`CACHE_BYTES`; longer takes are parsed again, block by block, by ``chunks``.

Parsing is vectorised over the bytes of a block (cell boundaries, empty cells and numbers found
with numpy, no Python loop per value); only an error path walks lines to name the bad one.

Gaps: C3D residual < 0, a point exactly (0, 0, 0), or NaN; TRC/CSV an empty cell or NaN.

The marker map (``map.json``, :func:`read_marker_map`)::

    {"features": {"pronasale": "NOSE", ...},   # usdface feature -> marker (>= 6)
     "stabilise": ["LFHD", "RFHD", ...],        # markers on rigid parts of the head (>= 3)
     "ignore": [...], "rest_frame": 0,          # rest_frame: an index into the take (0 = first frame)
     "units": "cm"}                             # the marker file's units when it does not say them
"""

from __future__ import annotations

import math
import os
import pathlib
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError
from usdface.files import atomic_path, check_input_file
from usdface.io.common import UNIT_SCALE, parse_numbers, read_json, short, units_from_comment

#: Bytes of text parsed at a time when streaming a TRC/CSV take (whole lines).
STREAM_BLOCK_BYTES = 8 << 20
#: Positions (float32 mm) up to this many bytes are kept after the checking pass; larger takes re-parse.
CACHE_BYTES = 256 << 20
#: The map's minimum numbers of mapped features and stabilising markers (issue 11).
MIN_FEATURES = 6
MIN_STABILISE = 3

MARKER_SUFFIXES = (".c3d", ".trc", ".csv")
#: Seconds the (isolated) ezc3d read of a C3D file may take, plus one per 10 MB of file.
C3D_TIME_LIMIT_S = 20.0

# Unit spellings written by real systems, beyond usdface.io.common's aliases.
_UNIT_ALIASES = {
    "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm", "mms": "mm",
    "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm", "cms": "cm",
    "dm": "dm", "decimeter": "dm", "decimeters": "dm", "decimetre": "dm", "decimetres": "dm",
    "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m", "mtr": "m", "mtrs": "m",
    "in": "in", "inch": "in", "inches": "in", "ins": "in", '"': "in",
}


def marker_units(units, path, what: str = "units") -> str:
    """The canonical unit name (mm, cm, dm, m, in) of a spelling a file or a caller gives, or a UsdFaceError.

    Tolerates case, padding (C3D strings are space- or NUL-padded) and a trailing dot (``"mm."``).
    """
    key = str(units).replace("\x00", " ").strip().lower().rstrip(".").strip()
    if key not in _UNIT_ALIASES:
        raise UsdFaceError(f"unknown {what} {short(str(units).strip(), 30)}: use one of {', '.join(UNIT_SCALE)}", path)
    return _UNIT_ALIASES[key]


# --------------------------------------------------------------------------------------------------- the take


#: A marker position farther than this from the capture volume's origin (millimetres: 10 km) is no body's:
#: a glitch of the capture system (a 1e30 coordinate), read as a gap in that frame, not as a motion.
MAX_MARKER_MM = 1e7


def _wild(pos: np.ndarray) -> np.ndarray:
    """(F, M) bool: positions (F, M, 3) mm farther than :data:`MAX_MARKER_MM` along an axis."""
    with np.errstate(invalid="ignore"):
        return (np.abs(pos) > MAX_MARKER_MM).any(axis=2)


def _note_wild(n: int, notes: list) -> None:
    if n:
        notes.append(f"{n} marker position{'s' if n > 1 else ''} more than {MAX_MARKER_MM / 1000:g} m from the "
                     f"origin read as gaps (capture glitches)")


@dataclass
class MarkerTake:
    """A marker take: M named markers over F frames.

    Attributes
    ----------
    names : list of str, (M,)
    rate : float
        Frames per second.
    units : str
        The units as the file (or the caller's override) said them; positions are returned in mm.
    n_frames : int
    first_frame : int
        The file's number of its first frame (C3D header, TRC ``Frame#``, CSV ``frame``).
    notes : list of str
        What a reader noticed (markers never seen, overrides), one line each.
    source : str
    present : (M,) int64 array
        Frames in which each marker has a position.
    """

    names: list[str]
    rate: float
    units: str
    n_frames: int
    first_frame: int
    notes: list[str]
    source: str
    present: np.ndarray = field(default=None, repr=False)
    _cache: np.ndarray | None = field(default=None, repr=False)
    _blocks: object = field(default=None, repr=False)     # () -> iterator of (F_b, M, 3) float32 mm

    def chunks(self, size: int = 512) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(start_index, positions)``: positions (f, M, 3) float32 mm (f = size, the last shorter)."""
        size = max(1, int(size))
        if self._cache is not None:
            for s in range(0, self.n_frames, size):
                yield s, self._cache[s:s + size]
            return
        yield from _rechunk(self._blocks(), size)

    def read_all(self) -> np.ndarray:
        """All positions, (F, M, 3) float32 mm, NaN in gaps (for short takes and tests)."""
        if self._cache is not None:
            return self._cache.copy()
        parts = [p for _, p in self.chunks(65536)]
        return np.concatenate(parts) if parts else np.zeros((0, len(self.names), 3), np.float32)

    def index(self, name: str) -> int:
        """The column of marker ``name``."""
        return self.names.index(name)


def _rechunk(blocks, size: int):
    """Regroup an iterator of (f_b, M, 3) arrays into (size, M, 3) chunks with their start index."""
    pending, n_pending, start = [], 0, 0
    for b in blocks:
        pending.append(b)
        n_pending += len(b)
        while n_pending >= size:
            buf = np.concatenate(pending) if len(pending) > 1 else pending[0]
            yield start, buf[:size]
            start += size
            rest = buf[size:]
            pending, n_pending = ([rest] if len(rest) else []), len(rest)
    if n_pending:
        yield start, np.concatenate(pending)


def read_markers(path: str | os.PathLike, units: str | None = None, rate: float | None = None) -> MarkerTake:
    """Read a marker take (.c3d, .trc, .csv by suffix); ``units``/``rate`` override what the file says.

    Raises
    ------
    UsdFaceError
        Not a readable file of a known format, no markers or frames, rows with the wrong number of
        cells (the line named), unknown or missing units or rate, duplicate names.
    """
    path = pathlib.Path(path)
    ext = path.suffix.lower()
    if ext not in MARKER_SUFFIXES:
        raise UsdFaceError(f"unknown marker file format {short(ext or '(none)', 20)}: use a .c3d, .trc or .csv file",
                           path)
    check_input_file(path)
    override_units = None if units is None else marker_units(units, path, "units argument")
    if rate is not None and not (math.isfinite(float(rate)) and float(rate) > 0):
        raise UsdFaceError(f"the rate must be a positive number of frames per second, not {short(rate)}", path)
    take = {".c3d": _read_c3d, ".trc": _read_trc, ".csv": _read_csv}[ext](path, override_units, rate)
    never = [n for n, c in zip(take.names, take.present) if c == 0]
    if never:
        take.notes.append(f"{len(never)} marker{'s are' if len(never) > 1 else ' is'} missing in every frame: "
                          f"{', '.join(never[:8])}{' ...' if len(never) > 8 else ''}")
    return take


def _finish_units(declared: str | None, override: str | None, path, notes: list[str], hint: str) -> tuple[str, float]:
    """(units name, mm per unit) from the file's declaration and the caller's override."""
    if override is not None:
        if declared is not None and marker_units(declared, path) != override:
            notes.append(f"the file says {declared.strip()} but units={override} was given: using {override}")
        return override, UNIT_SCALE[override]
    if declared is None or not str(declared).replace("\x00", "").strip():
        raise UsdFaceError(f"the file does not say its units: {hint}", path)
    name = marker_units(declared, path)
    return str(declared).replace("\x00", "").strip(), UNIT_SCALE[name]


def _finish_rate(declared: float | None, override: float | None, path, notes: list[str], hint: str) -> float:
    if override is not None:
        if declared is not None and math.isfinite(declared) and declared > 0 and abs(declared - override) > 1e-6:
            notes.append(f"the file says {declared:g} Hz but rate={float(override):g} was given")
        return float(override)
    if declared is None or not math.isfinite(declared) or declared <= 0:
        raise UsdFaceError(f"the file does not give a frame rate: {hint}", path)
    return float(declared)


# --------------------------------------------------------------------------------------------------- C3D


def _check_c3d_header(path) -> tuple[int | None, int]:
    """Check the C3D header's fixed bytes (before ezc3d opens it, so a non-C3D file gets a clear message);
    return the frame count the header declares (None where it cannot: 65,535 frames or more) and its
    number of 3D points."""
    with open(path, "rb") as f:
        head = f.read(512)
        size = os.fstat(f.fileno()).st_size
        if len(head) < 512 or head[1] != 0x50:
            raise UsdFaceError("not a C3D file (no C3D header: its second byte must be 0x50)", path)
        if head[0] < 2 or head[0] * 512 > size:
            raise UsdFaceError(f"not a valid C3D file (its parameter section, block {head[0]}, is past the end)",
                               path)
        f.seek((head[0] - 1) * 512)
        proc = f.read(4)[3:4]
    order = "big" if proc == b"\x56" else "little"            # processor 86 = MIPS (big-endian); 84 Intel, 85 DEC
    first, last = (int.from_bytes(head[k:k + 2], order) for k in (6, 8))
    n_points = int.from_bytes(head[2:4], order)
    return (last - first + 1 if 0 < first <= last < 65535 else None), n_points


def _c3d_contents(path) -> dict:
    """What usdface needs of a C3D file, read by ezc3d: labels, units, rate, first frame, points, residuals."""
    import ezc3d  # only for C3D

    try:
        c3d = ezc3d.c3d(os.fspath(path))
    except Exception as e:      # ezc3d raises OSError, RuntimeError, IndexError, ... on malformed files
        return {"error": str(e).splitlines()[0] if str(e) else type(e).__name__}
    params = c3d["parameters"].get("POINT", {})
    labels = []
    for key in ["LABELS"] + [f"LABELS{i}" for i in range(2, 100)]:
        if key not in params:
            break
        labels += [str(v) for v in params[key]["value"]]
    value = lambda key: list(np.ravel(params[key]["value"])) if key in params else []  # noqa: E731
    analogs = np.asarray(c3d["data"].get("analogs", np.zeros(0)))
    res = c3d["data"].get("meta_points", {}).get("residuals")
    return {"labels": labels, "units": [str(u) for u in value("UNITS")], "rate": [float(r) for r in value("RATE")],
            "header_rate": float(c3d["header"]["points"]["frame_rate"]),
            "first_frame": int(c3d["header"]["points"]["first_frame"]),
            "data_start": [int(v) for v in value("DATA_START")], "scale": [float(v) for v in value("SCALE")],
            "n_analog": int(analogs.size), "points": np.asarray(c3d["data"]["points"]),
            "residuals": None if res is None else np.asarray(res)}


def _c3d_child(path, conn) -> None:
    import faulthandler
    faulthandler.disable()                   # a crash here is reported by the parent, in one line
    try:
        conn.send(_c3d_contents(path))
    finally:
        conn.close()


def _read_c3d_isolated(path) -> dict:
    """:func:`_c3d_contents` in a forked process: ezc3d 1.7.2 crashes the process (SIGSEGV) on some
    corrupt parameter sections (measured: random byte changes), so a bad file must not take usdface down."""
    import multiprocessing

    try:
        ctx = multiprocessing.get_context("fork")
    except ValueError:                       # no fork (not POSIX): read in this process
        return _c3d_contents(path)
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_c3d_child, args=(os.fspath(path), send), daemon=True)
    proc.start()
    send.close()
    # ezc3d can also spin for a minute on a corrupt file: a generous limit (it reads ~30 MB/s here)
    limit = C3D_TIME_LIMIT_S + os.path.getsize(path) / 10e6
    try:
        out = recv.recv() if recv.poll(limit) else "timeout"
    except EOFError:
        out = None
    finally:
        recv.close()
        if proc.is_alive() and out in (None, "timeout"):
            proc.kill()
        proc.join()
    if out == "timeout":
        raise UsdFaceError(f"not a readable C3D file (the C3D reader ezc3d did not finish in {limit:.0f} s)", path)
    if out is None:
        raise UsdFaceError(f"not a readable C3D file (the C3D reader ezc3d crashed on it, "
                           f"exit status {proc.exitcode}: a corrupt parameter section)", path)
    return out


def _read_c3d(path, override_units, override_rate) -> MarkerTake:
    """A C3D take through ezc3d (the whole file is read: ezc3d has no partial read)."""
    declared, header_points = _check_c3d_header(path)
    c = _read_c3d_isolated(path)
    if "error" in c:
        raise UsdFaceError(f"not a readable C3D file ({short(c['error'], 80)})", path)
    pts = c["points"]
    if pts.ndim != 3 or pts.shape[1] == 0:
        raise UsdFaceError("the C3D file has no 3D points (POINT:USED is 0)", path)
    n_m, n_f = pts.shape[1], pts.shape[2]
    if n_f == 0:
        raise UsdFaceError("the C3D file has no frames", path)
    # ezc3d stops at the end of a truncated file without a word (and rewrites its header's frame count)
    if declared is not None and n_f < declared:
        raise UsdFaceError(f"the C3D file is truncated: its header declares {declared} frames, "
                           f"the data section holds {n_f}", path)
    if declared is not None and n_f > declared:
        raise UsdFaceError(f"the C3D file contradicts itself: its header declares {declared} frames, its data "
                           f"section holds {n_f} (a corrupt or hand-edited file)", path)
    if header_points != n_m:
        raise UsdFaceError(f"the C3D file contradicts itself: its header declares {header_points} points, its "
                           f"POINT:USED parameter {n_m} (a corrupt or hand-edited file)", path)
    if c["data_start"] and c["scale"]:
        word = 4 if c["scale"][0] < 0 else 2
        need = (c["data_start"][0] - 1) * 512 + (n_f * n_m * 4 + c["n_analog"]) * word
        size = os.path.getsize(path)
        if size < need:
            raise UsdFaceError(f"the C3D file is truncated: its {n_f} frames of {n_m} points need "
                               f"{need} bytes, the file has {size}", path)
    notes: list[str] = []
    labels = [v.replace("\x00", "").strip() for v in c["labels"]]
    names = _unique_names(labels[:n_m] + [""] * max(0, n_m - len(labels)), notes, "POINT")
    units, scale = _finish_units(c["units"][0] if c["units"] else None, override_units, path, notes,
                                 "POINT:UNITS is empty; give the units (the map's \"units\")")
    file_rate = c["rate"][0] if c["rate"] else c["header_rate"]
    rate = _finish_rate(file_rate, override_rate, path, notes, "POINT:RATE is missing; give the rate")
    pos = np.ascontiguousarray(pts[:3].transpose(2, 1, 0), dtype=np.float64)          # (F, M, 3)
    with np.errstate(invalid="ignore"):
        gap = ~np.isfinite(pos).all(axis=2) | (pos == 0).all(axis=2)
        res = c["residuals"]
        if res is not None and res.shape == (1, n_m, n_f):
            gap |= res[0].T < 0
        out = (pos * scale).astype(np.float32)
    gap |= ~np.isfinite(out).all(axis=2)
    wild = _wild(out) & ~gap
    gap |= wild
    out[gap] = np.nan
    _note_wild(int(wild.sum()), notes)
    first = c["first_frame"] + 1            # ezc3d counts from 0; the file from 1
    return MarkerTake(names, rate, units, n_f, first, notes, os.fspath(path),
                      present=(~gap).sum(axis=0).astype(np.int64), _cache=out)


def _unique_names(labels: Sequence[str], notes: list[str], prefix: str) -> list[str]:
    """Labels with empty ones named ``PREFIX<n>`` and repeats suffixed ``#2``, ``#3`` (noted)."""
    out, seen = [], {}
    for i, name in enumerate(labels):
        if not name:
            name = f"{prefix}{i + 1}"
            notes.append(f"marker {i + 1} has no label: named {name}")
        if name in seen:
            seen[name] += 1
            new = f"{name}#{seen[name]}"
            notes.append(f"the label {short(name, 30)} repeats: the repeat is named {new}")
            name = new
        seen.setdefault(name, 1)
        out.append(name)
    return out


def write_c3d(path, names: Sequence[str], positions: np.ndarray, rate: float, units: str = "mm",
              first_frame: int = 1, residuals: np.ndarray | None = None) -> pathlib.Path:
    """Write a C3D take atomically: positions (F, M, 3) mm (NaN = gap, written as residual -1).

    ``units`` is what the file declares (POINT:UNITS); positions are converted to it.
    ``residuals`` (F, M), optional: the residual of present points (default 0).
    """
    import ezc3d

    path = pathlib.Path(path)
    names, pos = _check_write(path, names, positions, rate)
    unit = marker_units(units, path)
    n_f, n_m = pos.shape[:2]
    gap = ~np.isfinite(pos).all(axis=2)
    data = np.ones((4, n_m, n_f))
    data[:3] = np.where(gap[..., None], 0.0, pos / UNIT_SCALE[unit]).transpose(2, 1, 0)
    res = np.zeros((n_f, n_m)) if residuals is None else np.asarray(residuals, np.float64).reshape(n_f, n_m)
    res = np.where(gap, -1.0, res)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(names)
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c["data"]["points"] = data
    c["data"]["meta_points"] = {"residuals": res.T[None], "camera_masks": np.zeros((7, n_m, n_f), dtype=bool)}
    c["header"]["points"]["first_frame"] = int(first_frame) - 1
    with atomic_path(path) as tmp:
        c.write(os.fspath(tmp))
    return path


def _check_write(path, names, positions, rate):
    names = [str(n) for n in names]
    pos = np.asarray(positions, np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != len(names) or pos.shape[0] < 1 or not names:
        raise UsdFaceError(f"positions must be (frames, {len(names)} markers, 3), not {pos.shape}", path)
    if len(set(names)) != len(names):
        raise UsdFaceError("marker names must be unique", path)
    if not (math.isfinite(float(rate)) and float(rate) > 0):
        raise UsdFaceError("the rate must be positive", path)
    return names, pos


# --------------------------------------------------------------------------------------------------- text parsing


def _line_blocks(path, offset: int, line0: int, block_bytes: int):
    """Yield (number of the block's first line, 1-based; bytes of whole lines) from byte ``offset``."""
    with open(path, "rb") as f:
        f.seek(offset)
        carry = b""
        while True:
            data = f.read(block_bytes)
            if not data:
                break
            data = carry + data
            cut = data.rfind(b"\n") + 1
            if cut == 0:
                carry = data
                continue
            block, carry = data[:cut], data[cut:]
            yield line0, block
            line0 += block.count(b"\n")
        if carry:
            yield line0, carry + b"\n"


def _parse_rows(buf: bytes, delim: bytes, n_cells: int, line0: int, path, fmt: str) -> np.ndarray:
    """The cells of the data lines in ``buf``, (rows, n_cells) float64, NaN for empty cells.

    Vectorised over bytes: cells are the spans between delimiters and newlines; a line must have
    ``n_cells`` cells (more only when the extra ones are empty: a trailing delimiter); blank lines
    are skipped. ``line0`` is the file's number of the first line in ``buf`` (for messages).
    """
    arr = np.frombuffer(buf, np.uint8)
    d = delim[0]
    is_bound = (arr == d) | (arr == 10)
    bounds = np.flatnonzero(is_bound)                                        # each cell ends at one
    if bounds.size == 0 or arr[-1] != 10:
        return np.zeros((0, n_cells))
    starts = np.concatenate(([0], bounds[:-1] + 1))
    filled = _cells_filled(arr, starts, bounds, d)
    at_nl = arr[bounds] == 10
    n_lines = int(at_nl.sum())
    line = np.cumsum(at_nl) - at_nl                                          # line of each cell
    per_line = np.bincount(line, minlength=n_lines)
    first_cell = np.concatenate(([0], np.cumsum(per_line)[:-1]))
    col = np.arange(bounds.size) - first_cell[line]
    # the last filled column of each line (cells are in order: the last filled cell of its line)
    idx = np.flatnonzero(filled)
    lf = line[idx]
    ends = np.concatenate((lf[1:] != lf[:-1], [True])) if idx.size else np.zeros(0, bool)
    last = np.full(n_lines, -1)
    last[lf[ends]] = col[idx[ends]]
    line_filled = last >= 0
    bad = line_filled & ((per_line < n_cells) | (last >= n_cells))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        n_have = int(last[i] + 1) if last[i] >= n_cells else int(per_line[i])
        raise UsdFaceError(f"line {line0 + i}: {n_have} cells where the header gives {n_cells} "
                           f"(a row with the wrong number of markers)", path)
    keep = line_filled[line] & (col < n_cells)
    rows = int(line_filled.sum())
    want = filled & keep
    text = buf.replace(delim, b" ") if d > 32 else buf
    try:
        values = parse_numbers(text, int(want.sum()), path, fmt)
    except UsdFaceError:
        _raise_bad_line(buf, delim, line0, path)
        raise
    out = np.full(rows * n_cells, np.nan)
    out[np.flatnonzero(want[keep])] = values
    return out.reshape(rows, n_cells)


def _cells_filled(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, d: int) -> np.ndarray:
    """Which cells ``arr[starts[k]:ends[k]]`` hold a non-space byte (vectorised over cells).

    A cell starting with a printable byte is filled, an empty one is not; a cell starting with
    whitespace (CR, padding) is walked byte by byte, all such cells at once (runs are short).
    """
    first = arr[np.minimum(starts, arr.size - 1)]
    filled = (starts < ends) & (first > 32) & (first != d)
    amb = np.flatnonzero((starts < ends) & ~filled)
    cur = starts[amb]
    for _ in range(64):
        if not amb.size:
            return filled
        cur = cur + 1
        live = cur < ends[amb]
        b = arr[np.minimum(cur, arr.size - 1)]
        hit = live & (b > 32) & (b != d)
        filled[amb[hit]] = True
        keep = live & ~hit
        amb, cur = amb[keep], cur[keep]
    if amb.size:          # long whitespace runs: count non-space bytes per cell with a prefix sum
        content = (arr > 32) & (arr != d)
        cs = np.concatenate(([0], np.cumsum(content, dtype=np.int64)))
        filled[amb] = cs[ends[amb]] > cs[starts[amb]]
    return filled


def _raise_bad_line(buf: bytes, delim: bytes, line0: int, path) -> None:
    """(Error path only) name the first line holding a cell that is not one number."""
    for i, ln in enumerate(buf.split(b"\n")):
        for cell in ln.split(delim):
            cell = cell.strip()
            if not cell:
                continue
            try:
                float(cell)
            except ValueError:
                raise UsdFaceError(f"line {line0 + i}: {short(cell.decode('latin-1'), 30)} is not a number",
                                   path) from None
            if len(cell.split()) > 1:
                raise UsdFaceError(f"line {line0 + i}: a cell holds several values "
                                   f"({short(cell.decode('latin-1'), 30)})", path)


def _text_take(path, names, offset, line0, delim, lead, units, scale, rate, notes, fmt) -> MarkerTake:
    """Check every data line of a TRC/CSV take once (block by block) and build its MarkerTake.

    ``lead`` columns (frame number, time) come before the 3 M coordinates.
    """
    n_m = len(names)
    n_cells = lead + 3 * n_m
    block_bytes = STREAM_BLOCK_BYTES

    def blocks(check: bool):
        expect = None
        for l0, buf in _line_blocks(path, offset, line0, block_bytes):
            rows = _parse_rows(buf, delim, n_cells, l0, path, fmt)
            if not len(rows):
                continue
            if check:
                frames = rows[:, 0]
                if not np.isfinite(frames).all() or (frames != np.round(frames)).any():
                    raise UsdFaceError(f"lines {l0}-: the frame column must hold whole numbers", path)
                seq = frames if expect is None else np.concatenate(([expect - 1], frames))
                jump = np.flatnonzero(np.diff(seq) != 1)
                if jump.size:
                    j = int(jump[0])
                    k = j + 1 if expect is None else j          # the row whose frame number is wrong
                    raise UsdFaceError(f"frame {int(seq[j + 1])} follows frame {int(seq[j])}: the frame numbers "
                                       f"must count up by one (a dropped or repeated row, near line {l0 + k})", path)
                expect = frames[-1] + 1
            pos = (rows[:, lead:].reshape(-1, n_m, 3) * scale).astype(np.float32)
            yield rows[0, 0], pos

    # The checking pass: every line once; positions kept when they fit the cache.
    present = np.zeros(n_m, np.int64)
    kept, n_f, first, budget = [], 0, None, CACHE_BYTES
    n_wild = 0
    for f0, pos in blocks(True):
        first = int(f0) if first is None else first
        gap = np.isnan(pos).any(axis=2)
        wild = _wild(pos) & ~gap
        n_wild += int(wild.sum())
        gap |= wild
        pos[gap] = np.nan
        present += (~gap).sum(axis=0)
        n_f += len(pos)
        if kept is not None and n_f * n_m * 12 <= budget:
            kept.append(pos)
        else:
            kept = None
    if n_f == 0:
        raise UsdFaceError("the file has no frames (no data lines after the header)", path)
    _note_wild(n_wild, notes)

    def stream():
        for _, pos in blocks(False):
            pos[np.isnan(pos).any(axis=2) | _wild(pos)] = np.nan
            yield pos

    cache = np.concatenate(kept) if kept is not None else None
    return MarkerTake(names, rate, units, n_f, first, notes, os.fspath(path), present=present,
                      _cache=cache, _blocks=stream)


def _head_lines(path, n: int, max_bytes: int = 1 << 20) -> tuple[list[str], list[int]]:
    """The first lines of a text file (decoded latin-1, CR stripped) and each line's end offset."""
    with open(path, "rb") as f:
        head = f.read(max_bytes)
    lines, ends, pos = [], [], 0
    if head.startswith(b"\xef\xbb\xbf"):           # a UTF-8 byte order mark (spreadsheet exports)
        head, pos = head[3:], 3
    for raw in head.split(b"\n")[:n]:
        pos += len(raw) + 1
        lines.append(raw.rstrip(b"\r").decode("latin-1"))
        ends.append(min(pos, len(head)))
    return lines, ends


# --------------------------------------------------------------------------------------------------- TRC


def _read_trc(path, override_units, override_rate) -> MarkerTake:
    """A TRC take (OpenSim / Motion Analysis): 5 header lines, then tab-separated Frame#, Time, X Y Z per marker."""
    lines, ends = _head_lines(path, 6)
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise UsdFaceError("not a TRC file (its first line must start with PathFileType)", path)
    keys = [k.strip() for k in lines[1].split("\t")]
    vals = [v.strip() for v in lines[2].split("\t")]
    if "NumMarkers" not in keys or len(vals) < len(keys) - 1:
        raise UsdFaceError("line 2-3: the TRC header lacks NumMarkers (DataRate CameraRate NumFrames NumMarkers "
                           "Units ...)", path)
    header = dict(zip(keys, vals))
    names_row = lines[3].split("\t")
    if not names_row or names_row[0].strip() != "Frame#":
        raise UsdFaceError("line 4: the TRC marker row must start with Frame#", path)
    names = [n.strip() for n in names_row[2:] if n.strip()]
    try:
        n_declared = int(float(header["NumMarkers"]))
    except ValueError:
        raise UsdFaceError(f"line 3: NumMarkers {short(header['NumMarkers'], 20)} is not a number", path) from None
    if not names:
        raise UsdFaceError("line 4: the TRC file names no markers", path)
    if n_declared != len(names):
        raise UsdFaceError(f"line 4: {len(names)} marker names where the header says NumMarkers {n_declared}", path)
    notes: list[str] = []
    names = _unique_names(names, notes, "M")
    units, scale = _finish_units(header.get("Units"), override_units, path, notes, "give the units")
    try:
        file_rate = float(header.get("DataRate", "nan"))
    except ValueError:
        file_rate = None
    rate = _finish_rate(file_rate, override_rate, path, notes, "give the rate")
    take = _text_take(path, names, ends[4], 6, b"\t", 2, units, scale, rate, notes, "TRC data")
    declared_f = header.get("NumFrames", "")
    if declared_f.strip().isdigit() and int(declared_f) != take.n_frames:
        take.notes.append(f"the header says NumFrames {int(declared_f)} but the file has {take.n_frames} frames")
    return take


def _fmt_rows(positions_u: np.ndarray, frames: np.ndarray, times: np.ndarray | None, delim: str) -> bytes:
    """Text rows: frame, [time,] x y z per marker (``%.9g``: float32 round-trips); NaN cells empty."""
    n_f, n_m = positions_u.shape[:2]
    lead = [frames[:, None].astype(np.float64)] + ([times[:, None]] if times is not None else [])
    table = np.concatenate(lead + [positions_u.reshape(n_f, 3 * n_m)], axis=1)
    fmt = delim.join(["%d"] + (["%.6f"] if times is not None else []) + ["%.9g"] * (3 * n_m)) + "\n"
    text = "".join(fmt % tuple(row) for row in table.tolist())       # one format per frame
    return text.replace(f"{delim}nan", delim).replace(f"{delim}nan", delim).encode("ascii")


def write_trc(path, names: Sequence[str], positions: np.ndarray, rate: float, units: str = "mm",
              first_frame: int = 1) -> pathlib.Path:
    """Write a TRC take atomically: positions (F, M, 3) mm (NaN = empty cells), converted to ``units``."""
    path = pathlib.Path(path)
    names, pos = _check_write(path, names, positions, rate)
    unit = marker_units(units, path)
    n_f, n_m = pos.shape[:2]
    frames = np.arange(first_frame, first_frame + n_f)
    head = (f"PathFileType\t4\t(X/Y/Z)\t{path.name}\n"
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
            f"{rate:.2f}\t{rate:.2f}\t{n_f}\t{n_m}\t{units}\t{rate:.2f}\t{first_frame}\t{n_f}\n"
            "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in names) + "\n"
            "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, n_m + 1)) + "\n\n")
    body = _fmt_rows(pos / UNIT_SCALE[unit], frames, (frames - first_frame) / float(rate), "\t")
    with atomic_path(path) as tmp:
        pathlib.Path(tmp).write_bytes(head.encode("utf-8") + body)
    return path


# --------------------------------------------------------------------------------------------------- CSV

_RATE_COMMENT = re.compile(r"^\s*+(?:rate|fps|frame[ _]?rate)\s*+[:=]?+\s*+([0-9.eE+-]++)\s*+(?:hz)?\s*+$",
                           re.IGNORECASE)
_AXIS = re.compile(r"^(.*?)[ _.:\-]?([xyzXYZ])$")


def _read_csv(path, override_units, override_rate) -> MarkerTake:
    """A CSV take: ``# units: cm`` / ``# rate: 120`` comments, a header ``frame[,time],NAME_x,NAME_y,NAME_z,...``
    (or ``frame,NAME,,,...``), an optional axis row (``,x,y,z,...``), then one row per frame."""
    lines, ends = _head_lines(path, 64)
    declared_units = declared_rate = None
    i = 0
    while i < len(lines) and (lines[i].lstrip().startswith("#") or not lines[i].strip()):
        text = lines[i].lstrip().lstrip("#")
        declared_units = units_from_comment(text) or declared_units
        m = _RATE_COMMENT.match(text)
        if m:
            try:
                declared_rate = float(m.group(1))
            except ValueError:
                pass
        i += 1
    if i >= len(lines):
        raise UsdFaceError("the CSV file has no header line (frame,NAME_x,NAME_y,NAME_z,...)", path)
    cells = [c.strip() for c in lines[i].split(",")]
    if not cells[0].lower().startswith("frame"):
        raise UsdFaceError(f"line {i + 1}: the header must start with a frame column, not {short(cells[0], 20)}", path)
    lead = 2 if len(cells) > 1 and cells[1].lower() in ("time", "t", "time_s", "seconds") else 1
    while len(cells) > lead and not cells[-1] and (len(cells) - lead) % 3:
        cells.pop()                        # "frame,NAME,," : the last marker's empty cells may be cut short
    rest = cells[lead:]
    if not rest or len(rest) % 3:
        raise UsdFaceError(f"line {i + 1}: {len(rest)} coordinate columns after the frame column: expected "
                           f"three (x, y, z) per marker", path)
    names = []
    for k in range(0, len(rest), 3):
        a, b, c = rest[k:k + 3]
        ma, mb, mc = (_AXIS.match(x) for x in (a, b, c))
        if a and not b and not c:
            names.append(a)
        elif ma and mb and mc and ma.group(1) == mb.group(1) == mc.group(1) and ma.group(1) and \
                (ma.group(2) + mb.group(2) + mc.group(2)).lower() == "xyz":
            names.append(ma.group(1))
        else:
            raise UsdFaceError(f"line {i + 1}: columns {lead + k + 1}-{lead + k + 3} ({short(a, 20)}, {short(b, 20)}, "
                               f"{short(c, 20)}) are not one marker's x, y, z", path)
    i += 1
    # an optional axis row (",x,y,z,..." or ",X1,Y1,Z1,..."): no number in its coordinate cells
    if i < len(lines):
        row = [c.strip() for c in lines[i].split(",")][lead:lead + 3]
        if row and all(c and c[0].lower() in "xyz" for c in row):
            i += 1
    notes: list[str] = []
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise UsdFaceError(f"the marker {short(dup, 30)} appears twice in the header", path)
    units, scale = _finish_units(declared_units, override_units, path, notes,
                                 "add a '# units: mm' line or give units (the map's \"units\")")
    rate = _finish_rate(declared_rate, override_rate, path, notes, "add a '# rate: 120' line or give the rate")
    return _text_take(path, names, ends[i - 1], i + 1, b",", lead, units, scale, rate, notes, "CSV data")


def write_csv(path, names: Sequence[str], positions: np.ndarray, rate: float, units: str = "mm",
              first_frame: int = 1) -> pathlib.Path:
    """Write a CSV take atomically: ``# units:``/``# rate:`` comments, ``frame,NAME_x,NAME_y,NAME_z,...``."""
    path = pathlib.Path(path)
    names, pos = _check_write(path, names, positions, rate)
    unit = marker_units(units, path)
    if any("," in n for n in names):
        raise UsdFaceError("marker names must not contain commas in a CSV file", path)
    head = (f"# units: {units}\n# rate: {float(rate):g}\n"
            "frame," + ",".join(f"{n}_x,{n}_y,{n}_z" for n in names) + "\n")
    body = _fmt_rows(pos / UNIT_SCALE[unit], np.arange(first_frame, first_frame + len(pos)), None, ",")
    with atomic_path(path) as tmp:
        pathlib.Path(tmp).write_bytes(head.encode("utf-8") + body)
    return path


# --------------------------------------------------------------------------------------------------- the map


@dataclass
class MarkerMap:
    """Which markers sit on which usdface features, and which stabilise the head.

    Attributes
    ----------
    features : dict str -> str
        usdface feature name -> marker name (>= 6).
    stabilise : list of str
        Markers on rigid parts of the head (>= 3).
    ignore : list of str
    rest_frame : int or None
        Index into the take (0 = its first frame).
    units : str or None
        The marker file's units, for a file that does not say them.
    source : str
    """

    features: dict[str, str]
    stabilise: list[str]
    ignore: list[str]
    rest_frame: int | None
    units: str | None
    source: str

    def markers(self) -> list[str]:
        """Every marker the map names (features, then stabilising markers), each once."""
        return list(dict.fromkeys(list(self.features.values()) + self.stabilise))


def read_marker_map(path: str | os.PathLike) -> MarkerMap:
    """Read a ``map.json`` (format in the module docstring) and check it on its own.

    Raises
    ------
    UsdFaceError
        Not JSON, fewer than six features or three stabilising markers, names not strings or repeated,
        a marker both used and ignored, a bad rest frame or units.
    """
    path = pathlib.Path(path)
    doc = read_json(path, "marker map", 16 << 20, object_only=False)
    if not isinstance(doc, dict):
        raise UsdFaceError('expected an object like {"features": {"pronasale": "NOSE", ...}, "stabilise": [...]}',
                           path)
    unknown = set(doc) - {"features", "stabilise", "ignore", "rest_frame", "units"}
    if unknown:
        raise UsdFaceError(f"unknown key {short(sorted(unknown)[0], 30)} (known: features, stabilise, ignore, "
                           f"rest_frame, units)", path)
    feats = doc.get("features")
    if not isinstance(feats, dict) or not all(isinstance(v, str) and v for v in feats.values()):
        raise UsdFaceError('"features" must map usdface feature names to marker names', path)
    if len(feats) < MIN_FEATURES:
        raise UsdFaceError(f"{len(feats)} mapped feature{'s' if len(feats) != 1 else ''}: at least {MIN_FEATURES} "
                           f"are needed to align the markers to the face", path)
    by_marker = {}
    for f, m in feats.items():
        if m in by_marker:
            raise UsdFaceError(f"the marker {short(m, 30)} is mapped to two features ({short(by_marker[m], 30)} "
                               f"and {short(f, 30)})", path)
        by_marker[m] = f
    lists = {}
    for key in ("stabilise", "ignore"):
        v = doc.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
            raise UsdFaceError(f'"{key}" must be a list of marker names', path)
        if len(set(v)) != len(v):
            dup = next(x for x in v if v.count(x) > 1)
            raise UsdFaceError(f'the marker {short(dup, 30)} appears twice in "{key}"', path)
        lists[key] = v
    if len(lists["stabilise"]) < MIN_STABILISE:
        raise UsdFaceError(f'{len(lists["stabilise"])} stabilising markers: at least {MIN_STABILISE} on rigid parts '
                           f'of the head (forehead, nose bridge, temples, a hat) are needed', path)
    used = set(feats.values()) | set(lists["stabilise"])
    both = sorted(used & set(lists["ignore"]))
    if both:
        raise UsdFaceError(f'the marker {short(both[0], 30)} is both used and in "ignore"', path)
    rest = doc.get("rest_frame")
    if rest is not None and (isinstance(rest, bool) or not isinstance(rest, int) or rest < 0):
        raise UsdFaceError(f'"rest_frame" must be a frame index >= 0 or null, not {short(rest)}', path)
    units = doc.get("units")
    if units is not None:
        if not isinstance(units, str):
            raise UsdFaceError('"units" must be a unit name such as "mm" or "cm"', path)
        marker_units(units, path)
    return MarkerMap(dict(feats), lists["stabilise"], lists["ignore"], rest, units, os.fspath(path))


def check_map(mmap: MarkerMap, take: MarkerTake) -> None:
    """Check a map against a take: every named marker present, seen in some frame, the rest frame in range.

    Raises
    ------
    UsdFaceError
        Naming the map file and the missing (or never seen) marker.
    """
    have = {n: i for i, n in enumerate(take.names)}
    for name in mmap.markers():
        if name not in have:
            role = "stabilising marker" if name not in mmap.features.values() else \
                f"marker of {next(f for f, m in mmap.features.items() if m == name)}"
            raise UsdFaceError(f"the {role} {short(name, 30)} is not in {short(os.path.basename(take.source), 60)} "
                               f"({len(take.names)} markers)", mmap.source)
        if take.present is not None and take.present[have[name]] == 0:
            raise UsdFaceError(f"the marker {short(name, 30)} is missing in every frame of "
                               f"{short(os.path.basename(take.source), 60)}", mmap.source)
    if mmap.rest_frame is not None and mmap.rest_frame >= take.n_frames:
        raise UsdFaceError(f"rest_frame {mmap.rest_frame} is past the take's {take.n_frames} frames", mmap.source)
