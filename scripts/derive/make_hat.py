"""Write the default target hat (``usdface/resources/capture/hat.json``, package data) from
:func:`usdface.capture.hat.default_hat`, so that the simulator (which may not import the capture
stage) and ``usdface hat`` describe the same hat; ``tests/capture/test_hat.py`` checks they agree.

Run from the repository root::

    python scripts/derive/make_hat.py

The layout (see :mod:`usdface.capture.hat`): six rigid, flat ChArUco plates (DICT_4X4_250, 18 mm
squares, 13.5 mm markers, each with its own range of marker ids) on an elliptic head band: front
(6 x 3 squares), front_left and front_right (4 x 3, 50 degrees round), left and right (6 x 3, over the
ears) and top (5 x 4, on the strap over the crown, tipped forward). Hat frame: origin at the band's
centre, Y up, +Z towards the face's front, X the subject's left.
"""

from __future__ import annotations

import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from usdface.capture.hat import default_hat  # noqa: E402
from usdface.io.capture import write_json  # noqa: E402

OUT = ROOT / "usdface" / "resources" / "capture" / "hat.json"

if __name__ == "__main__":
    write_json(default_hat().to_dict(), OUT)
    print(f"wrote {OUT}")
