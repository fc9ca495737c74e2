"""Input formats: scans (PLY, OBJ) and landmarks (JSON).

Every reader returns arrays in millimetres and raises
:class:`usdface.errors.UsdFaceError` (naming the file) for input a user can get
wrong: a missing file, a malformed or truncated body, an empty or all-NaN
scan, faces that index missing vertices, unknown units, bad landmark
coordinates.
"""

from usdface.io.landmarks import Landmarks, read_landmarks, validate_landmarks, write_landmarks
from usdface.io.obj import read_obj
from usdface.io.ply import read_ply, write_ply
from usdface.io.scan import UNIT_SCALE, Scan, read_scan

__all__ = ["Landmarks", "Scan", "UNIT_SCALE", "read_landmarks", "read_obj", "read_ply", "read_scan",
           "validate_landmarks", "write_landmarks", "write_ply"]
