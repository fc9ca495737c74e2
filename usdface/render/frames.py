"""Time codes and frame ranges, output names, raster previews (used by :mod:`usdface.render.stage`).

Output names for a frame range: ``frame.####.exr`` (the ``#`` run is replaced
by the zero-padded frame number) or ``frame.exr`` -> ``frame.0001.exr``. An
``.exr`` output also writes an sRGB ``.png`` beside it.
"""

from __future__ import annotations

import math
import os
import pathlib
import re

import numpy as np


from usdface.errors import UsdFaceError


def parse_frames(frames, max_frames: int = 100_000) -> list[float]:
    """``"A:B"`` (inclusive, step 1), ``"A:B:S"``, ``"A"``, or an (A, B) pair -> list of time codes
    (:func:`usdface.contract.parse_range`).

    The range is at most ``max_frames`` long, checked before the list is built (``1:1e9`` is an error,
    not a billion-element list).
    """
    from usdface.contract import parse_range

    a, b, step = parse_range(frames, step=True, single=True)
    count = math.floor((b - a) / step + 1e-9) + 1
    if count > max_frames:
        text = f"{frames!r}" if len(repr(frames)) <= 40 else f"{repr(frames)[:37]}..."
        raise UsdFaceError(f"--frames {text}: {count:.0f} frames, more than the limit of {max_frames}")
    return [a + i * step for i in range(int(count))]


def frame_path(output, frame: float, many: bool) -> pathlib.Path:
    """The file name of ``frame`` for the output pattern ``output``."""
    output = pathlib.Path(output)
    label = f"{frame:g}" if frame != int(frame) else None
    m = re.search(r"#+", output.name)
    if m:
        n = len(m.group(0))
        text = label.replace(".", "_") if label else f"{int(frame):0{n}d}"
        return output.with_name(output.name[:m.start()] + text + output.name[m.end():])
    if not many:
        return output
    text = label.replace(".", "_") if label else f"{int(frame):04d}"
    return output.with_name(f"{output.stem}.{text}{output.suffix}")


def _open(stage):
    from usdface.usd import stage as usdstage

    if hasattr(stage, "GetRootLayer"):
        return stage, stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
    return usdstage.open_stage(stage), os.fspath(stage)


def preview_meshes(stage, time, loop_level=1):
    """World-space points, faces and normals (or None) of a stage's renderable meshes, merged."""
    from usdface.render import adapter

    tc = adapter.resolve_time(stage, time)
    reader = adapter.MeshReader(loop_level)
    prims, _ = adapter.renderable_prims(stage, tc)
    pts, faces, nrms, off = [], [], [], 0
    for prim in prims:
        for part in reader.read(prim, tc):
            pts.append(part.points)
            faces.append(part.faces + off)
            nrms.append(part.normals)
            off += len(part.points)
    if not pts:
        raise UsdFaceError("nothing to preview: the stage has no renderable meshes")
    normals = None if any(n is None for n in nrms) else np.concatenate(nrms)
    return np.concatenate(pts), np.concatenate(faces), normals


def contact_sheet(images: list[np.ndarray], columns: int | None = None, gap: int = 4) -> np.ndarray:
    """Tile equally sized (H, W, 3) uint8 images row by row on a dark background."""
    n = len(images)
    if n == 1:
        return images[0]
    cols = columns or int(math.ceil(math.sqrt(n)))
    rows = int(math.ceil(n / cols))
    h, w = images[0].shape[:2]
    sheet = np.full((rows * h + (rows + 1) * gap, cols * w + (cols + 1) * gap, 3), 20, np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, cols)
        y, x = gap + r * (h + gap), gap + c * (w + gap)
        sheet[y:y + h, x:x + w] = img
    return sheet
