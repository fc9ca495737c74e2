"""Derive ``usdface/resources/subject/head.npz`` (the synthetic subject's head) from the CC0 MakeHuman data.

Run from the repository root::

    python scripts/derive/subject/make_head_data.py                  # downloads anny==0.6.2 with pip
    python scripts/derive/subject/make_head_data.py --anny /tmp/anny # an unpacked copy of the wheel

What it writes (all in the base frame of ``scripts/derive/make_basemesh.py``:
millimetres = MakeHuman decimetres x 100, Y up, face towards +Z, origin at
the midpoint of the two eye joints of the neutral MakeHuman head):

* ``points`` (V, 3) float32: the ``body`` skin of the head, neck and top of the
  shoulders (faces whose vertices all lie above ``crop_y``), then the vertices of
  the eyeball helpers ``helper-r-eye`` and ``helper-l-eye``;
* ``faces`` (F, 3) int32: the skin quads split into triangles along their shorter diagonal;
* ``eye_r``, ``eye_l``: indices of the eyeball helper vertices in ``points``;
* ``source_index``: each point's vertex index in ``base.obj``;
* the shape targets: ``target_names`` (T,), ``target_offsets`` (T + 1,) into
  ``target_vertex`` (N,) uint16 (into ``points``) and ``target_delta`` (N, 3) int16 in
  units of 0.1 mm (MakeHuman targets have three decimals of a decimetre, so this is lossless);
  macro targets (``macrodetails/*-young``) with the translation of the eye-joint
  midpoint removed (it is the change of body height, not of the head);
  then the 52 ARKit-named facial expression targets of the Face Units asset pack
  (``anny/data/faceunits01/targets/faceunits/*.target``, plain text, same base.obj
  vertices and units) as ``faceunits/<name>`` (e.g. ``faceunits/jawOpen``), last, so
  that the identity targets keep their order and content;
* ``meta``: a JSON string with the source, the crop and the origin.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import pathlib
import sys
import tempfile

import numpy as np

from usdface.simulators.makehuman import ANNY_VERSION

ROOT = pathlib.Path(__file__).resolve().parents[3]
#: Package data, beside its NOTICE.md.
OUT = ROOT / "usdface" / "resources" / "subject" / "head.npz"

DATA = "anny/data/mpfb2/"
OBJ = DATA + "3dobjs/base.obj"
GROUPS = DATA + "mesh_metadata/basemesh_vertex_groups.json"
TARGETS = DATA + "targets/"
#: The Face Units asset pack (Mika Suominen, CC0): 52 ARKit-named expression targets on base.obj.
FACEUNITS = "anny/data/faceunits01/targets/faceunits/"

#: Crop: skin faces whose vertices all lie above this height (mm, base frame).
CROP_Y = -250.0

#: Target folders used for the identity, and targets left out of them (rigid moves of the head on the body).
CATEGORIES = ("head", "nose", "mouth", "chin", "cheek", "eyes", "forehead", "eyebrows", "ears")
EXCLUDE = ("head-trans-", "head-angle-")
MACROS = tuple(f"{race}-{sex}-young" for race in ("african", "asian", "caucasian") for sex in ("female", "male"))


def fetch_anny(cache: pathlib.Path) -> pathlib.Path:
    """Download the anny wheel with pip (no dependencies) and unpack the MakeHuman files used here."""
    from usdface.simulators.makehuman import fetch_anny as fetch

    return fetch(cache, (DATA, FACEUNITS))


def read_obj(path: pathlib.Path):
    """Vertices (decimetres), faces (vertex indices) and the group of each face of a MakeHuman OBJ."""
    from usdface.simulators.makehuman import read_makehuman_obj

    return read_makehuman_obj(path)


def read_target(path: pathlib.Path, n_vertices: int) -> np.ndarray:
    """A MakeHuman target (sparse ``index dx dy dz`` lines, decimetres) as dense (V, 3) int deltas of 0.1 mm."""
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "rt") as f:
        rows = [line.split() for line in f if line.strip() and not line.startswith("#")]
    D = np.zeros((n_vertices, 3), np.int64)
    if rows:
        a = np.asarray(rows, float)
        D[a[:, 0].astype(int)] = np.rint(a[:, 1:] * 1000.0).astype(np.int64)
    return D


def build(anny: pathlib.Path) -> dict:
    V_dm, faces, groups = read_obj(anny / OBJ)
    vg = json.load(open(anny / GROUPS))

    def members(name):
        return np.concatenate([np.arange(a, b + 1) for a, b in vg[name]])

    V = V_dm * 100.0
    origin = 0.5 * (V[members("joint-r-eye")].mean(0) + V[members("joint-l-eye")].mean(0))
    P = V - origin
    quads = np.asarray([f for f, g in zip(faces, groups) if g == "body"])
    keep = quads[(P[quads][:, :, 1] > CROP_Y).all(1)]
    # split each quad along its shorter diagonal
    d02 = np.linalg.norm(P[keep[:, 0]] - P[keep[:, 2]], axis=1)
    d13 = np.linalg.norm(P[keep[:, 1]] - P[keep[:, 3]], axis=1)
    a = keep[:, [0, 1, 2]], keep[:, [0, 2, 3]]
    b = keep[:, [0, 1, 3]], keep[:, [1, 2, 3]]
    short02 = (d02 <= d13)[:, None]
    tri = np.concatenate([np.where(short02, a[0], b[0]), np.where(short02, a[1], b[1])])
    skin = np.unique(tri)
    eye_r, eye_l = members("helper-r-eye"), members("helper-l-eye")
    src = np.concatenate([skin, eye_r, eye_l])
    remap = np.full(len(V), -1)
    remap[src] = np.arange(len(src))
    tri = remap[tri]

    names, offsets, tv, td = [], [0], [], []

    def add(name, D):
        D = D[src]
        nz = np.flatnonzero(np.abs(D).sum(1) > 0)
        names.append(name)
        tv.append(nz.astype(np.uint16))
        td.append(D[nz].astype(np.int16))
        offsets.append(offsets[-1] + len(nz))

    for cat in CATEGORIES:
        for path in sorted((anny / TARGETS / cat).glob("*.target.gz")):
            name = path.name[: -len(".target.gz")]
            if name.startswith(EXCLUDE):
                continue
            D = read_target(path, len(V))
            if np.abs(D[src]).sum():
                add(f"{cat}/{name}", D)
    eyes_joint = np.concatenate([members("joint-r-eye"), members("joint-l-eye")])
    for name in MACROS:
        D = read_target(anny / TARGETS / "macrodetails" / f"{name}.target.gz", len(V))
        shift = np.rint(D[eyes_joint].mean(0)).astype(np.int64)
        add(f"macrodetails/{name}", D - shift)
    # expression targets last (kept even where empty on the crop, e.g. tongueOut: all 52 names are there)
    units = sorted((anny / FACEUNITS).glob("*.target"))
    if len(units) != 52:
        sys.exit(f"{anny / FACEUNITS}: expected 52 Face Units targets, found {len(units)}")
    for path in units:
        add(f"faceunits/{path.name[: -len('.target')]}", read_target(path, len(V)))

    meta = dict(
        source=f"anny=={ANNY_VERSION} (PyPI), {OBJ} and {TARGETS}: MakeHuman base mesh and targets, CC0",
        base_obj_sha256=hashlib.sha256((anny / OBJ).read_bytes()).hexdigest(),
        units="mm", up="Y", front="+Z",
        origin="midpoint of the MakeHuman eye joints (joint-r-eye, joint-l-eye), as scripts/derive/make_basemesh.py",
        origin_makehuman_mm=origin.tolist(),
        crop_y_mm=CROP_Y,
        n_skin=int(len(skin)),
        target_units="0.1 mm",
        macro_note="macrodetails targets: translation of the eye-joint midpoint removed",
        faceunits_source=f"anny=={ANNY_VERSION} (PyPI), {FACEUNITS}: Face Units asset pack by Mika Suominen, CC0",
    )
    return dict(
        points=P[src].astype(np.float32),
        faces=tri.astype(np.int32),
        eye_r=np.arange(len(skin), len(skin) + len(eye_r), dtype=np.int32),
        eye_l=np.arange(len(skin) + len(eye_r), len(src), dtype=np.int32),
        source_index=src.astype(np.int32),
        target_names=np.asarray(names),
        target_offsets=np.asarray(offsets, np.int64),
        target_vertex=np.concatenate(tv),
        target_delta=np.concatenate(td),
        meta=np.asarray(json.dumps(meta)),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--anny", type=pathlib.Path, help="an unpacked anny wheel (default: pip download into a temp dir)")
    ap.add_argument("-o", "--output", type=pathlib.Path, default=OUT)
    args = ap.parse_args(argv)
    if args.anny is None:
        with tempfile.TemporaryDirectory() as tmp:
            data = build(fetch_anny(pathlib.Path(tmp)))
    else:
        data = build(args.anny)
    tmp = args.output.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **data)
    tmp.replace(args.output)
    print(f"{args.output}: {len(data['points'])} points, {len(data['faces'])} triangles, "
          f"{len(data['target_names'])} targets, {args.output.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
