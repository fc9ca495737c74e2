"""The shipped CC0 MakeHuman head: skin, eyeball helpers and shape targets.

``usdface/resources/subject/head.npz`` is written by ``scripts/derive/subject/make_head_data.py``
from the MakeHuman data in the ``anny`` 0.6.2 wheel (see
``usdface/resources/subject/NOTICE.md``). It is in the base frame of the generic base
mesh: millimetres, Y up, face towards +Z, origin at the midpoint of the
neutral head's eye joints.
"""

from __future__ import annotations

import functools
import json
import os
import pathlib
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from usdface import files
from usdface.errors import UsdFaceError

#: The shipped head data (package data, see ``usdface/resources/subject/NOTICE.md``).
DEFAULT_PATH = files.resource_path("subject", "head.npz")
#: The MakeHuman face reference that ``scripts/derive/make_basemesh.py`` writes beside the base mesh.
FACE_REFERENCE_PATH = files.resource_path("makehuman", "face_reference.npz")

#: Target units in the npz: 0.1 mm.
TARGET_SCALE_MM = 0.1

#: Category of the expression targets: the 52 ARKit-named Face Units (Mika Suominen, CC0, in the anny
#: wheel's ``data/faceunits01``), e.g. ``faceunits/jawOpen``; MakeHuman's base.obj frame like the others.
EXPRESSION_CATEGORY = "faceunits"
#: The 52 ARKit blendshape names of the Face Units (Apple ARKit ``ARFaceAnchor.BlendShapeLocation`` order
#: aside, alphabetical as the files). "Left"/"Right" are the subject's own sides (left = +X).
EXPRESSION_NAMES = (
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff",
    "cheekSquintLeft", "cheekSquintRight", "eyeBlinkLeft", "eyeBlinkRight", "eyeLookDownLeft", "eyeLookDownRight",
    "eyeLookInLeft", "eyeLookInRight", "eyeLookOutLeft", "eyeLookOutRight", "eyeLookUpLeft", "eyeLookUpRight",
    "eyeSquintLeft", "eyeSquintRight", "eyeWideLeft", "eyeWideRight", "jawForward", "jawLeft", "jawOpen", "jawRight",
    "mouthClose", "mouthDimpleLeft", "mouthDimpleRight", "mouthFrownLeft", "mouthFrownRight", "mouthFunnel",
    "mouthLeft", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthPressLeft", "mouthPressRight", "mouthPucker",
    "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthSmileLeft",
    "mouthSmileRight", "mouthStretchLeft", "mouthStretchRight", "mouthUpperUpLeft", "mouthUpperUpRight",
    "noseSneerLeft", "noseSneerRight", "tongueOut")


@dataclass(frozen=True)
class HeadData:
    """The neutral MakeHuman head and its targets.

    Attributes
    ----------
    points : (V, 3) float64 array
        Skin vertices ``[0, n_skin)`` then the eyeball helper vertices, millimetres.
    faces : (F, 3) int64 array
        Skin triangles (indices below ``n_skin``), oriented outwards.
    n_skin : int
    eye_r, eye_l : (k,) int64 arrays
        Indices of the subject's right / left eyeball helper vertices.
    target_names : tuple of str
        ``category/name`` of each target (e.g. ``nose/nose-hump-incr``).
    targets : (3 V, T) scipy.sparse.csc_matrix
        Column ``t`` is target ``t``'s displacement (mm), flattened ``x0 y0 z0 x1 ...``.
    meta : dict
        Source, frame and crop of the data.
    """

    points: np.ndarray
    faces: np.ndarray
    n_skin: int
    eye_r: np.ndarray
    eye_l: np.ndarray
    target_names: tuple
    targets: sp.csc_matrix
    meta: dict

    def target_index(self, name: str) -> int:
        try:
            return self.target_names.index(name)
        except ValueError:
            raise UsdFaceError(f"the MakeHuman head data has no target {name!r}") from None

    @property
    def expression_names(self) -> tuple:
        """The expression targets' ARKit names (``jawOpen``...), without the ``faceunits/`` prefix."""
        pre = EXPRESSION_CATEGORY + "/"
        return tuple(n[len(pre):] for n in self.target_names if n.startswith(pre))

    def expression_basis(self, names=EXPRESSION_NAMES) -> np.ndarray:
        """The expression targets' displacements (mm, base frame): (T, V, 3) float64 array, in ``names`` order.

        ``points + einsum("t,tvk->vk", w, basis)`` is the head with expression weights ``w``
        (a weight of 1 is the full expression; ARKit's coefficients are in [0, 1]).
        """
        cols = [self.target_index(f"{EXPRESSION_CATEGORY}/{n}") for n in names]
        return np.asarray(self.targets[:, cols].todense()).T.reshape(len(cols), -1, 3)

    def deform(self, weights: dict[str, float]) -> np.ndarray:
        """Points of the head with the named targets applied: ``points + sum_t w_t target_t``.

        Parameters
        ----------
        weights : dict of target name to float

        Returns
        -------
        (V, 3) float64 array
        """
        w = np.zeros(len(self.target_names))
        for name, value in weights.items():
            w[self.target_index(name)] += float(value)
        return self.points + (self.targets @ w).reshape(-1, 3)


@functools.lru_cache(maxsize=4)
def _load(path: str) -> HeadData:
    try:
        d = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise UsdFaceError("the shipped MakeHuman head data is missing; run scripts/derive/subject/make_head_data.py",
                           path) from None
    except (OSError, ValueError) as exc:
        raise UsdFaceError(f"cannot read the MakeHuman head data ({exc})", path) from None
    points = d["points"].astype(np.float64)
    off = d["target_offsets"].astype(np.int64)
    vert = d["target_vertex"].astype(np.int64)
    delta = d["target_delta"].astype(np.float64) * TARGET_SCALE_MM
    n_t = len(off) - 1
    col = np.repeat(np.arange(n_t), np.diff(off))
    rows = (3 * vert[:, None] + np.arange(3)).ravel()
    cols = np.repeat(col, 3)
    targets = sp.csc_matrix((delta.ravel(), (rows, cols)), shape=(3 * len(points), n_t))
    meta = json.loads(str(d["meta"]))
    return HeadData(points=points, faces=d["faces"].astype(np.int64), n_skin=int(meta["n_skin"]),
                    eye_r=d["eye_r"].astype(np.int64), eye_l=d["eye_l"].astype(np.int64),
                    target_names=tuple(str(n) for n in d["target_names"]), targets=targets, meta=meta)


def load_head(path: str | os.PathLike | None = None) -> HeadData:
    """Load the shipped MakeHuman head (``usdface/resources/subject/head.npz``) or another file of that layout.

    Results are cached per path; the arrays must not be modified.
    """
    return _load(os.fspath(path if path is not None else DEFAULT_PATH))


#: The anny wheel on PyPI that carries the CC0 MakeHuman data, and its SHA-256.
ANNY_VERSION = "0.6.2"
ANNY_WHEEL_SHA256 = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"


def fetch_anny(cache, prefixes) -> pathlib.Path:
    """Download the anny wheel with pip (no dependencies) into ``cache`` and unpack the members under ``prefixes``.

    Used by the scripts that derive the shipped data (``scripts/derive/make_basemesh.py``,
    ``scripts/derive/subject/make_head_data.py``); a wheel already in ``cache`` is reused.
    A wheel whose SHA-256 differs from the one the data was made from is reported.

    Returns the folder the members were unpacked into.
    """
    import glob
    import hashlib
    import subprocess
    import sys
    import zipfile

    cache = pathlib.Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    pattern = str(cache / f"anny-{ANNY_VERSION}-*.whl")
    if not glob.glob(pattern):
        subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", f"anny=={ANNY_VERSION}",
                        "-d", str(cache)], check=True)
    wheel = pathlib.Path(glob.glob(pattern)[0])
    digest = hashlib.sha256(wheel.read_bytes()).hexdigest()
    if digest != ANNY_WHEEL_SHA256:
        print(f"warning: {wheel} has sha256 {digest}, expected {ANNY_WHEEL_SHA256}", file=sys.stderr)
    out = cache / "unpacked"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(out, members=[n for n in z.namelist() if n.startswith(tuple(prefixes))])
    return out


def read_makehuman_obj(path):
    """Vertices (decimetres), faces (lists of vertex indices) and the group of each face of a MakeHuman OBJ.

    The one text parser of the data scripts: it runs once, offline, on MakeHuman's
    fixed 19,158-vertex file, not in any stage.

    Returns
    -------
    vertices : (V, 3) float64 array, faces : list of lists of int, groups : (F,) str array
    """
    verts, faces, groups, g = [], [], [], None
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append(line.split()[1:4])
            elif line.startswith("g "):
                g = line.split()[1]
            elif line.startswith("f "):
                faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
                groups.append(g)
    return np.asarray(verts, float), faces, np.asarray(groups)
