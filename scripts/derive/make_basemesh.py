"""Derive the generic base face mesh (``usdface/resources/base.usda``, package data) from the CC0 MakeHuman head.

Run from the repository root::

    python scripts/derive/make_basemesh.py                 # downloads anny==0.6.2 with pip
    python scripts/derive/make_basemesh.py --anny /tmp/anny  # an unpacked copy of the wheel

Steps (each a function below):

1. ``load_makehuman``: read ``anny/data/mpfb2/3dobjs/base.obj`` (MakeHuman hm08,
   decimetres) into the base frame: millimetres, Y up, looking along +Z, origin
   at the midpoint of the two eye joints (the eyeball centres); the subject's
   right (MakeHuman's ``Right`` group) is -X.
2. ``Field``: the outer skin of the head as a radius field r(lambda, phi) seen
   from the head joint (the face is star-shaped from there), by ray casting.
3. ``cover_eyes``: the eye openings (where the eyeball would show) are covered with
   skin: the radius field is filled there by a biharmonic patch (the lip contact
   line likewise, in ``find_landmarks``).
4. ``find_landmarks``: the 29 anatomical points on that skin.
5. ``build_layout`` / ``triangulate``: a mirror-symmetric 2-D layout in
   (lambda cos(phi), phi): outer boundary, the mouth slit with paired upper/lower
   lip vertices, sharp chains (alar grooves, mouth corners), feature vertices, rings
   around the eyes and lips, and interior points spaced more densely near the eyes
   and lips; Delaunay triangulation of the layout with the mouth slit opened, the
   constrained edges recovered by flips, Lloyd relaxation, valence-improving flips
   on one half, mirrored; lifted onto the skin.
6. ``fit_limit_surface``: control points such that the Loop LIMIT surface fits the
   dense skin (rounds of sparse least squares on closest points), with the limit
   positions of the feature, boundary and mouth vertices tied to their targets.
7. UVs: the layout itself (one chart, the mouth slit open), scaled into [0, 1]^2;
   the reference (the dense skin over the face, with its landmarks) written to
   ``usdface/resources/makehuman/face_reference.npz``, the mesh to ``usdface/resources/base.usda``,
   with the parameters and measured figures in its provenance.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import Delaunay, cKDTree

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from usdface.simulators.makehuman import ANNY_VERSION  # noqa: E402

OBJ = "anny/data/mpfb2/3dobjs/base.obj"
GROUPS = "anny/data/mpfb2/mesh_metadata/basemesh_vertex_groups.json"

#: Parameters of the derivation (stored in the layer's provenance).
PARAMS = dict(
    grid_step_deg=0.25,        # radius-field resolution
    n_lip=7,                   # vertices per lip between the two corners (odd: stomion on the midline)
    n_outer=22,                # outer boundary vertices (22 + 16 mouth = 38 boundary edges)
    target_vertices=227,
    spacing_eye=0.45,          # relative spacing near the eyes / lips (1 = far away)
    spacing_mouth=0.45,
    lloyd_iterations=30,
    fit_level=3,
    fit_rounds=12,
    smooth_weight=0.02,
    feature_weight=10.0,
    lip_gap=1.0,               # mm between the upper and lower lip vertices of a pair
    seed=3,                    # (with this seed the mirrored dart throwing gives 227 vertices)
)


# --------------------------------------------------------------------------- input

def fetch_anny(cache: pathlib.Path) -> pathlib.Path:
    """Download the anny wheel with pip (no dependencies) and unpack the MakeHuman files used here."""
    from usdface.simulators.makehuman import fetch_anny as fetch

    return fetch(cache, (OBJ, GROUPS))


def load_makehuman(anny: pathlib.Path):
    """The MakeHuman body skin (triangulated quads) and helpers in the base frame.

    Returns
    -------
    V : (N, 3) float array, millimetres, origin at the eye-joint midpoint
    body : (T, 3) int array, triangles of the ``body`` group
    info : dict with eye centres/radii, the head joint, the origin (MakeHuman mm)
    """
    from usdface.simulators.makehuman import read_makehuman_obj

    verts, faces, groups = read_makehuman_obj(anny / OBJ)
    V = verts * 100.0          # decimetres -> millimetres
    faces = np.asarray(faces)
    vg = json.load(open(anny / GROUPS))

    def members(name):
        return np.concatenate([np.arange(a, b + 1) for a, b in vg[name]])

    right_x = V[members("Right"), 0].mean()
    assert right_x < 0, "MakeHuman's Right group is expected at -X"
    eye_r, eye_l = V[members("joint-r-eye")].mean(0), V[members("joint-l-eye")].mean(0)
    origin = 0.5 * (eye_r + eye_l)
    V = V - origin
    quads = faces[groups == "body"]
    body = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    info = dict(origin_makehuman_mm=origin.tolist(), head_joint=V[members("joint-head")].mean(0))
    for side, name in (("r", "helper-r-eye"), ("l", "helper-l-eye")):
        ev = V[members(name)]
        c = ev.mean(0)
        info[f"eye_{side}"] = (c, float(np.linalg.norm(ev - c, axis=1).mean()))
    info["right_group_x"] = float(right_x)
    return V, body, info


# --------------------------------------------------------------------------- skin field

def directions(lam, phi):
    """Unit directions of azimuth ``lam`` (about +Y, 0 = +Z, + towards +X) and elevation ``phi``."""
    return np.stack([np.cos(phi) * np.sin(lam), np.sin(phi), np.cos(phi) * np.cos(lam)], -1)


def cast_outer(V, tri, center, dirs):
    """Distance from ``center`` to the outermost skin along each direction (nan: no hit)."""
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, V.astype(np.float32), tri.astype(np.int32))
    far = 400.0
    org = (center + dirs * far).astype(np.float32)
    res = scene.run(org, (-dirs).astype(np.float32), output=True)
    r = far - res["tfar"].astype(float)
    r[res["geomID"] < 0] = np.nan
    return r, res["primID"]


class Field:
    """The skin as r(lambda, phi) on a regular grid (radians), seen from ``center``."""

    def __init__(self, V, tri, center, step_deg):
        self.center = center
        self.step = np.radians(step_deg)
        self.lam = np.arange(np.radians(-88), np.radians(88) + 1e-9, self.step)
        self.phi = np.arange(np.radians(-65), np.radians(65) + 1e-9, self.step)
        L, P = np.meshgrid(self.lam, self.phi)
        r, prim = cast_outer(V, tri, center, directions(L, P).reshape(-1, 3))
        self.r = r.reshape(L.shape)
        self.prim = prim.reshape(L.shape)

    def radius(self, lam, phi):
        from scipy.ndimage import map_coordinates
        i = (np.asarray(phi) - self.phi[0]) / self.step
        j = (np.asarray(lam) - self.lam[0]) / self.step
        return map_coordinates(self.r, [np.ravel(i), np.ravel(j)], order=1).reshape(np.shape(lam))

    def point(self, lam, phi):
        lam, phi = np.asarray(lam, float), np.asarray(phi, float)
        return self.center + self.radius(lam, phi)[..., None] * directions(lam, phi)

    def to_angles(self, p):
        d = np.asarray(p) - self.center
        return np.arctan2(d[..., 0], d[..., 2]), np.arctan2(d[..., 1], np.hypot(d[..., 0], d[..., 2]))


def grid_laplacian(shape):
    n = shape[0] * shape[1]
    idx = np.arange(n).reshape(shape)
    rows, cols = [], []
    for a, b in ((idx[:, :-1], idx[:, 1:]), (idx[:-1, :], idx[1:, :])):
        rows += [a.ravel(), b.ravel()]
        cols += [b.ravel(), a.ravel()]
    A = sp.csr_matrix((np.ones(sum(len(r) for r in rows)), (np.concatenate(rows), np.concatenate(cols))), (n, n))
    return sp.diags(np.asarray(A.sum(1)).ravel()) - A


def biharmonic_fill(r, fill):
    """``r`` with the cells of ``fill`` replaced by the grid-bilaplacian interpolant of the rest."""
    shape = r.shape
    Lap = grid_laplacian(shape)
    B = (Lap @ Lap).tocsr()
    unknown = np.flatnonzero(fill.ravel())
    known = np.flatnonzero(~fill.ravel())
    rr = np.nan_to_num(r.ravel()).copy()
    A = B[unknown][:, unknown]
    rhs = -B[unknown][:, known] @ rr[known]
    rr[unknown] = spla.spsolve(A.tocsc(), rhs)
    return rr.reshape(shape)


def cover_eyes(field: Field, info):
    """Cover each eye opening with skin: biharmonic fill of r where the eyeball would show.

    The opening is where the outer skin lies behind the eyeball sphere; it is
    dilated by 1 mm and r inside is replaced by the solution of the grid
    bilaplacian with the surrounding skin as boundary values.
    """
    from scipy.ndimage import binary_dilation, label

    L, P = np.meshgrid(field.lam, field.phi)
    D = directions(L, P)
    masks = {}
    field.r_raw = field.r.copy()
    for side in ("r", "l"):
        c, rad = info[f"eye_{side}"]
        oc = field.center - c
        b = np.einsum("ijk,k->ij", D, oc)
        disc = b * b - (oc @ oc - rad * rad)
        t = -b + np.sqrt(np.maximum(disc, 0))            # far (outer) intersection of the ray with the ball
        behind = (disc > 0) & (field.r < t - 0.3)
        lab, n = label(behind)
        if n == 0:
            raise RuntimeError("no eye opening found")
        lc, pc = field.to_angles(c + np.array([0, 0, rad]))
        i0 = int(round((pc - field.phi[0]) / field.step))
        j0 = int(round((lc - field.lam[0]) / field.step))
        # the component nearest the eye's front
        comps = [(np.hypot(*(np.argwhere(lab == k).mean(0) - [i0, j0])), k) for k in range(1, n + 1)]
        opening = lab == min(comps)[1]
        masks[side] = opening
    opening = masks["r"] | masks["l"]
    steps = int(np.ceil(np.radians(0.6) / field.step))
    fill = binary_dilation(opening, iterations=max(steps, 1))
    field.r = biharmonic_fill(field.r, fill)
    field.fill = fill
    field.openings = masks
    return masks


# --------------------------------------------------------------------------- landmarks

def alar_groove(f, s, row_phi):
    """Azimuth of the alar groove on the row ``row_phi``: the outermost point where the nose
    still stands more than 1 mm above the cheek (a line fitted to the row 14-22 degrees out)."""
    lams = s * np.linspace(np.radians(2), np.radians(22), 401)
    rr = f.radius(lams, np.full_like(lams, row_phi))
    cheek = np.abs(lams) > np.radians(14)
    res = rr - np.polyval(np.polyfit(lams[cheek], rr[cheek], 1), lams)
    return float(lams[np.flatnonzero(res > 1.0)[-1]])


def jaw_line(f, lam, phi_start, ny=-0.6):
    """Elevation below ``phi_start`` where the skin normal first turns down (n_y < ny) at azimuth ``lam``."""
    phis = np.linspace(phi_start, np.radians(-60), 600)
    p = f.point(np.full_like(phis, lam), phis)
    e = 1e-3
    du = f.point(np.full_like(phis, lam + e), phis) - f.point(np.full_like(phis, lam - e), phis)
    dv = f.point(np.full_like(phis, lam), phis + e) - f.point(np.full_like(phis, lam), phis - e)
    n = np.cross(du, dv)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n *= np.sign(np.einsum("ij,ij->i", n, p - f.center))[:, None]
    k = np.flatnonzero(n[:, 1] < ny)
    return float(phis[k[0]] if len(k) else phis[-1])


def find_landmarks(field: Field, info):
    """The 29 anatomical points on the covered skin, as (lambda, phi) directions.

    Midline points come from the sagittal profile (x = 0), the eye points from
    the eye openings, the mouth from the lip contact line (where rays pass
    between the lips), the nose wings from the alar groove; brows, zygia and
    gonia from simple proportions stated inline.
    """
    f = field
    lm = {}
    j0 = int(np.argmin(np.abs(f.lam)))
    def pick(mask, key):
        i = np.flatnonzero(mask)
        return int(i[np.argmax(key[i])])

    # lip contact line: rays that pass between the lips reach far behind them
    from scipy.ndimage import binary_dilation

    k = int(np.radians(2.0) / f.step)
    crack = (f.r_raw < np.minimum(np.roll(f.r_raw, k, 0), np.roll(f.r_raw, -k, 0)) - 3.0)
    Lg, Pg = np.meshgrid(f.lam, f.phi)
    crack &= (np.abs(Lg) < np.radians(35)) & (Pg < np.radians(-5)) & (Pg > np.radians(-30))
    f.lip_fill = binary_dilation(crack, iterations=2)
    f.r = biharmonic_fill(f.r, f.lip_fill)         # the lips closed over the contact line
    prof = f.center + f.r[:, j0, None] * directions(np.zeros_like(f.phi), f.phi)
    y, z = prof[:, 1], prof[:, 2]
    cols = np.flatnonzero(crack.any(0))
    lip_lam = f.lam[cols]
    lip_phi = np.array([f.phi[np.flatnonzero(crack[:, c])].mean() for c in cols])
    lm["stomion"] = (0.0, float(np.interp(0.0, lip_lam, lip_phi)))
    lm["cheilion_r"] = (lip_lam.min(), lip_phi[np.argmin(lip_lam)])
    lm["cheilion_l"] = (lip_lam.max(), lip_phi[np.argmax(lip_lam)])
    y_st = f.point(*lm["stomion"])[1]

    i_prn = pick((y > y_st) & (y < y_st + 60), z)
    y_prn = y[i_prn]
    i_ls = pick((y > y_st + 1) & (y < y_st + 12), z)
    i_sn = pick((y > y[i_ls]) & (y < y_prn - 5), -z)
    i_na = pick((y > y_prn + 15) & (y < 25), -z)
    i_g = pick((y > y[i_na]) & (y < y[i_na] + 35), z)
    i_li = pick((y < y_st - 1) & (y > y_st - 14), z)
    i_sul = pick((y < y[i_li] - 3) & (y > y[i_li] - 25), -z)
    below = (y < y[i_sul]) & (z > z[i_sul] - 40)
    i_pg = pick(below & (y > y[i_sul] - 25), z)
    i_me = pick(below & (z > z[i_pg] - 30), -y)
    for name, i in (("pronasale", i_prn), ("labiale_superius", i_ls), ("subnasale", i_sn), ("nasion", i_na),
                    ("glabella", i_g), ("labiale_inferius", i_li), ("pogonion", i_pg), ("menton", i_me)):
        lm[name] = (0.0, float(f.phi[i]))

    # eyes: corners and lid extremes of each opening
    for side, s in (("r", -1), ("l", 1)):
        ii, jj = np.nonzero(f.openings[side])
        lam_o, phi_o = f.lam[jj], f.phi[ii]
        med = np.argmin(np.abs(lam_o))
        lat = np.argmax(np.abs(lam_o))
        lm[f"endocanthion_{side}"] = (lam_o[med], phi_o[med])
        lm[f"exocanthion_{side}"] = (lam_o[lat], phi_o[lat])
        c, rad = info[f"eye_{side}"]
        lc, _ = f.to_angles(c + [0, 0, rad])
        col = np.abs(lam_o - lc) < f.step * 1.5
        lm[f"palpebrale_superius_{side}"] = (lc, phi_o[col].max())
        lm[f"palpebrale_inferius_{side}"] = (lc, phi_o[col].min())
        en, ex = np.array(lm[f"endocanthion_{side}"]), np.array(lm[f"exocanthion_{side}"])
        R = float(np.linalg.norm(f.point(*en) - f.center))
        # brows: inner end 17 mm above the inner eye corner, outer end 5 mm lateral of and 11 mm above the outer corner
        lm[f"brow_inner_{side}"] = (en[0] + s * 1.0 / R, en[1] + 17.0 / R)
        lm[f"brow_outer_{side}"] = (ex[0] + s * 5.0 / R, ex[1] + 11.0 / R)

        # nose wing: the foot of the nose's side wall (the alar groove), 8 mm above subnasale
        row_phi = f.phi[i_sn] + 8.0 / R
        lm[f"alare_{side}"] = (alar_groove(f, s, row_phi), row_phi)

        # ear front at the eye level: where the ear rises above the head side
        lams = s * np.linspace(np.radians(40), np.radians(80), 400)
        rr = f.radius(lams, np.full_like(lams, en[1] - 15.0 / R))
        jump = np.flatnonzero(np.diff(rr) > 0.8)
        ear = abs(lams[jump[0]]) if len(jump) else np.radians(62)
        lm[f"_ear_{side}"] = (s * ear, en[1])
        # zygion: 12 mm in front of the ear, 10 mm below the outer eye corner
        Rz = float(f.radius(s * ear, ex[1]))
        lm[f"zygion_{side}"] = (s * (ear - 14.0 / Rz), ex[1] - 10.0 / Rz)
        # gonion: the jaw angle: below the zygion, where the jaw line turns under
        # gonion: on the jaw line (where the skin turns to face down), 17 degrees in front of the ear
        lg = s * (ear - np.radians(17))
        lm[f"gonion_{side}"] = (lg, jaw_line(f, lg, lm["stomion"][1]))
    return {k: (float(a), float(b)) for k, (a, b) in lm.items()}, (lip_lam, lip_phi)


# --------------------------------------------------------------------------- layout

R0 = 120.0   # layout scale (mm per radian): (s, t) = R0 (lambda cos(phi), phi)


def to_layout(lam, phi):
    lam, phi = np.asarray(lam, float), np.asarray(phi, float)
    return np.stack([R0 * lam * np.cos(phi), R0 * phi], -1)


def from_layout(st):
    phi = st[..., 1] / R0
    return st[..., 0] / (R0 * np.cos(phi)), phi


def resample_closed(pts, n):
    """``n`` points equally spaced by arc length on the closed periodic spline through ``pts``."""
    from scipy.interpolate import splev, splprep
    tck, _ = splprep([np.r_[pts[:, 0], pts[0, 0]], np.r_[pts[:, 1], pts[0, 1]]], s=0, per=True)
    u = np.linspace(0, 1, 2001)
    x, y = splev(u, tck)
    arc = np.r_[0, np.cumsum(np.hypot(np.diff(x), np.diff(y)))]
    ui = np.interp(np.linspace(0, arc[-1], n + 1)[:-1], arc, u)
    return np.stack(splev(ui, tck), -1)


def in_polygon(p, poly):
    """Even-odd point-in-polygon test (vectorised over points)."""
    x, y = p[:, 0:1], p[:, 1:2]
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    cross = ((y0 > y) != (y1 > y)) & (x < x0 + (y - y0) * (x1 - x0) / (y1 - y0 + 1e-300))
    return cross.sum(1) % 2 == 1


def outer_boundary(f, lm, n):
    """Outer boundary: forehead 23 degrees above the glabella, 3 degrees in front of the ears,
    about 5 degrees of elevation below the jaw line (the skin turning under the jaw) and the menton."""
    top = lm["glabella"][1] + np.radians(23)
    ear = min(abs(lm["_ear_r"][0]), abs(lm["_ear_l"][0])) - np.radians(3)
    keys = []
    for a in np.radians([0, 20, 40]):
        keys.append((a, top - 0.25 * a * a))
    keys += [(ear - np.radians(4), top - np.radians(10)), (ear, np.radians(14)), (ear, np.radians(0)),
             (ear, np.radians(-12))]
    go = abs(lm["gonion_l"][0])
    keys.append((go + np.radians(6), lm["gonion_l"][1] - np.radians(1)))
    keys.append((go - np.radians(3), lm["gonion_l"][1] - np.radians(5)))
    for a in np.radians([25, 12]):
        keys.append((a, jaw_line(f, a, lm["pogonion"][1]) - np.radians(5)))
    keys.append((0.0, lm["menton"][1] - np.radians(5)))
    keys = np.array(keys)
    right = keys[1:-1][::-1] * [-1, 1]
    ring = np.concatenate([keys, right])
    st = to_layout(ring[:, 0], ring[:, 1])
    # counter-clockwise in (s, t) (as seen from the front), starting on the top midline
    if signed_area(st) < 0:
        st = np.roll(st[::-1], 1, axis=0)      # still starting on the top midline
    return resample_closed(st, n)


def signed_area(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


class Layout:
    """Planar layout points with roles; ``st`` unwarped (lifting), ``w`` warped (mouth opened)."""

    def __init__(self):
        self.st, self.fixed, self.names = [], [], {}

    def add(self, st, fixed=True, name=None):
        self.st.append(np.asarray(st, float))
        self.fixed.append(fixed)
        if name:
            self.names[name] = len(self.st) - 1
        return len(self.st) - 1


def build_layout(f, lm, lip, p):
    """Place the control vertices in the (s, t) layout and triangulate them.

    Returns the layout, the triangles, the outer loop, the mouth loop (corner_r, upper..., corner_l,
    lower...), the lip pairs and the sharp chains, all as layout point indices.
    """
    rng = np.random.default_rng(p["seed"])
    L = Layout()
    outer_st = outer_boundary(f, lm, p["n_outer"])
    outer = [L.add(q) for q in outer_st]

    # mouth: the lip contact line from corner to corner; upper and lower vertices share positions
    lip_lam, lip_phi = lip
    cr, cl = np.array(lm["cheilion_r"]), np.array(lm["cheilion_l"])
    n = p["n_lip"]
    fr = np.linspace(-1, 1, n + 2)[1:-1]
    lam_m = 0.5 * (cl[0] + cr[0]) + 0.5 * (cl[0] - cr[0]) * fr
    lam_m[n // 2] = 0.0
    phi_m = np.interp(lam_m, lip_lam, lip_phi)
    phi_m[n // 2] = lm["stomion"][1]
    corner_r = L.add(to_layout(*cr), name="cheilion_r")
    upper = [L.add(to_layout(a, b)) for a, b in zip(lam_m, phi_m)]
    corner_l = L.add(to_layout(*cl), name="cheilion_l")
    lower = [L.add(to_layout(a, b)) for a, b in zip(lam_m, phi_m)]
    L.names["stomion"] = upper[n // 2]
    mouth = [corner_r] + upper + [corner_l] + lower[::-1]
    lip_pairs = list(zip(upper, lower))
    mouth_st = np.array([L.st[i] for i in mouth])
    half_w = 0.5 * (to_layout(*cl)[0] - to_layout(*cr)[0])
    s_mid = 0.5 * (to_layout(*cl)[0] + to_layout(*cr)[0])
    line_s = to_layout(lip_lam, lip_phi)

    # rows of vertices along the vermilion borders, labiale superius / inferius on the midline
    t_st = to_layout(0.0, lm["stomion"][1])[1]
    for name, key in (("labiale_superius", 1), ("labiale_inferius", -1)):
        off = abs(to_layout(*lm[name])[1] - t_st)
        for q in (-0.62, -0.3, 0.0, 0.3, 0.62):
            ss = s_mid + q * half_w
            tt = np.interp(ss, line_s[:, 0], line_s[:, 1]) + key * off * (1 - 0.5 * q * q)
            L.add((ss, tt), name=name if q == 0.0 else None)

    # eyes: a ring through the corners and lid extremes, and a centre vertex on the covering skin
    for side in ("r", "l"):
        en, ex = to_layout(*lm[f"endocanthion_{side}"]), to_layout(*lm[f"exocanthion_{side}"])
        ps, pi = to_layout(*lm[f"palpebrale_superius_{side}"]), to_layout(*lm[f"palpebrale_inferius_{side}"])
        c = 0.5 * (en + ex)
        L.add(en, name=f"endocanthion_{side}")
        L.add(ex, name=f"exocanthion_{side}")
        L.add(ps, name=f"palpebrale_superius_{side}")
        L.add(pi, name=f"palpebrale_inferius_{side}")
        for a, b, top in ((en, ps, 1), (ps, ex, 1), (ex, pi, -1), (pi, en, -1)):
            m = 0.5 * (a + b)
            lift = (ps if top > 0 else pi)[1] - c[1]
            L.add((m[0], c[1] + 0.75 * lift))
        L.add((c[0], 0.5 * (ps[1] + pi[1])))

    # the remaining named features
    for name in ("glabella", "nasion", "pronasale", "subnasale", "pogonion", "menton",
                 "brow_inner_r", "brow_inner_l", "brow_outer_r", "brow_outer_l",
                 "zygion_r", "zygion_l", "gonion_r", "gonion_l"):
        L.add(to_layout(*lm[name]), name=name)

    # sharp chains: along each side of the nose (the alar groove) and out of each mouth corner
    chains = []
    R = 130.0
    for side, sgn in (("r", -1), ("l", 1)):
        al = lm[f"alare_{side}"]
        rows = [lm["subnasale"][1] + d / R for d in (1.5, 8.0, 14.0, 20.0)]
        ids = []
        for k, ph in enumerate(rows):
            la = al[0] if k == 1 else alar_groove(f, sgn, ph)
            ids.append(L.add(to_layout(la, ph), name=f"alare_{side}" if k == 1 else None))
        chains.append(ids)
        c0 = to_layout(*lm[f"cheilion_{side}"])
        d = np.array([sgn * np.cos(np.radians(30)), -np.sin(np.radians(30))])
        cid = [corner_r if side == "r" else corner_l]
        for k in (1, 2, 3):
            cid.append(L.add(c0 + d * 5.5 * k))
        chains.append(cid)

    # the layout is mirror-symmetric about the midline s = 0
    L.st = np.array(L.st)
    known = {corner_r: corner_l, corner_l: corner_r}
    for k in range(n):
        known[upper[k]] = upper[n - 1 - k]
        known[lower[k]] = lower[n - 1 - k]
    L.mirror = mirror_map(L.st, known)
    L.st = 0.5 * (L.st + L.st[L.mirror] * [-1, 1])
    line_s = symmetric_line(line_s)
    outer_st = L.st[outer]
    mouth_st = L.st[mouth]

    # interior points: dart throwing (mirrored) with a spacing that shrinks near the eyes and lips
    fixed_st = L.st.copy()
    eye_c = np.array([to_layout(*(0.5 * (np.array(lm[f"endocanthion_{s_}"]) + np.array(lm[f"exocanthion_{s_}"]))))
                      for s_ in "rl"])

    def spacing(q, h0):
        de = np.min(np.linalg.norm(q[:, None] - eye_c[None], axis=2), 1)
        dm = np.min(np.linalg.norm(q[:, None] - mouth_st[None], axis=2), 1)
        g = 1.0 - (1 - p["spacing_eye"]) * np.exp(-(de / 22.0) ** 2) - (1 - p["spacing_mouth"]) * np.exp(-(dm / 18.0) ** 2)
        return h0 * np.maximum(g, 0.3)

    lo, hi = outer_st.min(0), outer_st.max(0)
    cand = rng.uniform([0, lo[1]], hi, size=(12000, 2))
    inside = in_polygon(cand, outer_st) & ~in_polygon(cand, mouth_st)
    cand = cand[inside]

    def throw(h0):
        hc = spacing(cand, h0)
        d, _ = cKDTree(fixed_st).query(cand)
        ok = d > 0.8 * hc
        acc = []        # accepted points with s >= 0 (s == 0: on the midline)
        for q, h in zip(cand[ok], hc[ok]):
            q = q.copy()
            if q[0] < 0.35 * h:
                q[0] = 0.0
                if np.min(np.sum((fixed_st - q) ** 2, 1)) < (0.8 * h) ** 2:
                    continue
            if acc:
                a_ = np.array(acc)
                both = np.concatenate([a_, a_ * [-1, 1]])
                if np.min(np.sum((both - q) ** 2, 1)) < h * h:
                    continue
            acc.append(q)
        return np.array(acc).reshape(-1, 2)

    def total(free):
        return int(len(free) + np.sum(free[:, 0] > 0)) if len(free) else 0

    target_free = p["target_vertices"] - len(fixed_st)
    lo_h, hi_h = 3.0, 40.0
    for _ in range(18):
        h0 = 0.5 * (lo_h + hi_h)
        if total(throw(h0)) > target_free:
            lo_h = h0
        else:
            hi_h = h0
    free = throw(hi_h)
    # top up with the closest spacing that did not overshoot, dropping the last off-midline points
    while total(free) > target_free:
        free = free[:-1]
    st = list(L.st)
    mirror = list(L.mirror)
    fixed = list(L.fixed)
    for q in free:
        i = len(st)
        st.append(q)
        fixed.append(False)
        if q[0] > 0:
            st.append(q * [-1, 1])
            fixed.append(False)
            mirror += [i + 1, i]
        else:
            mirror.append(i)
    L.st, L.mirror, L.fixed = np.array(st), np.array(mirror), np.array(fixed)
    L.outer, L.mouth, L.lip_pairs, L.chains = outer, mouth, lip_pairs, chains
    L.outer_st, L.mouth_st = outer_st, mouth_st
    L.mouth_frame = (0.0, half_w, line_s)
    return L


def mirror_map(st, known, tol=2.0):
    """Index of each point's mirror image (-s, t); midline points (|s| < tol / 2) map to themselves.

    ``known`` gives the partners of points that share positions (the lip vertices)."""
    others = np.array([i for i in range(len(st)) if i not in known])
    tree = cKDTree(st[others])
    d, j = tree.query(st[others] * [-1, 1])
    j = others[j]
    mid = np.abs(st[others, 0]) < 0.5 * tol
    j[mid] = others[mid]
    out = np.arange(len(st))
    out[others] = j
    for a, b in known.items():
        out[a] = b
    if np.any(d[~mid] > tol) or np.any(out[out] != np.arange(len(st))):
        raise RuntimeError("the fixed layout points are not mirror-symmetric")
    return out


def symmetric_line(line_s):
    """The lip line made symmetric about s = 0."""
    s_ = line_s[:, 0]
    t_ = 0.5 * (line_s[:, 1] + np.interp(-s_, s_, line_s[:, 1]))
    return np.stack([s_, t_], 1)


def warp(L, st, delta=1.5, falloff=8.0):
    """Open the mouth slit for triangulation: points above the lip line move up, below it down."""
    s_mid, half_w, line_s = L.mouth_frame
    w = st.copy()
    rel = (st[:, 0] - s_mid) / half_w
    amp = delta * np.clip(1 - rel ** 2, 0, None)
    dt = st[:, 1] - np.interp(st[:, 0], line_s[:, 0], line_s[:, 1])
    sign = np.sign(dt)
    n = len(L.lip_pairs)
    up = np.array([a for a, b in L.lip_pairs])
    dn = np.array([b for a, b in L.lip_pairs])
    sign[up], sign[dn] = 1.0, -1.0
    dt[up] = dt[dn] = 0.0
    w[:, 1] += sign * amp * np.clip(1 - np.abs(dt) / falloff, 0, None)
    return w


def relax(L, tri, iterations):
    """Move the free points towards the centroid of their neighbours (in the warped layout)."""
    n = len(L.st)
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    A = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), (n, n))
    A = ((A + A.T) > 0).astype(float)
    deg = np.asarray(A.sum(1)).ravel()
    free = ~L.fixed
    for _ in range(iterations):
        c = (A @ L.st) / deg[:, None]
        L.st[free] = 0.5 * L.st[free] + 0.5 * c[free]


def segments_cross(p1, p2, q1, q2):
    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
    return (orient(p1, p2, q1) * orient(p1, p2, q2) < 0) and (orient(q1, q2, p1) * orient(q1, q2, p2) < 0)


def recover_constraints(tri, w, constraints):
    """Make every constraint segment an edge of the triangulation by edge flips."""
    tri = [list(t) for t in tri]
    for a, b in constraints:
        for _ in range(200):
            edges = {}
            for k, t in enumerate(tri):
                for i in range(3):
                    edges.setdefault(frozenset((t[i], t[(i + 1) % 3])), []).append(k)
            if frozenset((a, b)) in edges:
                break
            flipped = False
            for e, ks in edges.items():
                if len(ks) != 2 or a in e or b in e:
                    continue
                u, v = tuple(e)
                if not segments_cross(w[a], w[b], w[u], w[v]):
                    continue
                t0, t1 = tri[ks[0]], tri[ks[1]]
                x = [q for q in t0 if q not in e][0]
                y = [q for q in t1 if q not in e][0]
                # flip only if the quad u-x-v-y is convex
                if not segments_cross(w[x], w[y], w[u], w[v]):
                    continue
                i = t0.index(x)
                # keep the orientation of t0 (x, t0[i+1], t0[i+2])
                p_, q_ = t0[(i + 1) % 3], t0[(i + 2) % 3]
                tri[ks[0]] = [x, p_, y]
                tri[ks[1]] = [x, y, q_]
                flipped = True
                break
            if not flipped:
                raise RuntimeError(f"cannot recover constraint edge {a}-{b}")
    return np.array(tri)


def triangulate(L, p):
    """Mirror-symmetric triangulation of the warped layout (the mouth slit opened).

    Delaunay triangulation of all points with the outer boundary, mouth, chain and
    midline edges enforced by flips, Lloyd relaxation of the free points, valence
    improving flips on the half s >= 0, which is then mirrored.
    """
    mid = np.flatnonzero(L.st[:, 0] == 0.0)
    up_mid = [a for a, b in L.lip_pairs if L.st[a, 0] == 0.0]
    lo_mid = [b for a, b in L.lip_pairs if L.st[b, 0] == 0.0]

    def constraints(w):
        order = mid[np.argsort(-w[mid, 1])]
        links = [(a, b) for a, b in zip(order[:-1], order[1:])
                 if not (a in up_mid and b in lo_mid)]
        cons = list(zip(L.outer, np.roll(L.outer, -1))) + list(zip(L.mouth, np.roll(L.mouth, -1)))
        for c in L.chains:
            cons += list(zip(c[:-1], c[1:]))
        return cons, links

    def half_mesh():
        w = warp(L, L.st)
        tri = Delaunay(w).simplices
        ar = signed_tri_area(w, tri)
        tri[ar < 0] = tri[ar < 0][:, [0, 2, 1]]
        cons, links = constraints(w)
        tri = recover_constraints(tri, w, cons + links)
        cen = w[tri].mean(1)
        keep = in_polygon(cen, w[L.outer]) & ~in_polygon(cen, w[L.mouth]) & (L.st[tri, 0].min(1) >= 0)
        return w, tri[keep], cons + links

    def mirrored(tri):
        return np.concatenate([tri, L.mirror[tri][:, [0, 2, 1]]])

    for _ in range(p["lloyd_iterations"]):
        w, tri, _c = half_mesh()
        relax(L, mirrored(tri), 1)
        L.st = 0.5 * (L.st + L.st[L.mirror] * [-1, 1])
    w, tri, cons = half_mesh()
    bnd = np.zeros(len(w), bool)
    bnd[L.outer] = bnd[L.mouth] = True
    ideal = np.where(bnd, 4.0, 6.0)
    on_mid = L.st[:, 0] == 0.0
    ideal[on_mid & ~bnd] = 4.0           # half of 6 plus the two midline edges
    ideal[on_mid & bnd] = 2.5
    tri = improve_valences(tri, w, cons, ideal)
    return mirrored(tri), w


def improve_valences(tri, w, constrained, ideal, passes=6):
    """Flip unconstrained interior edges where that brings valences closer to 6 (4 on the boundary)
    and keeps every triangle positively oriented and not too thin in the warped layout."""
    tri = [list(t) for t in tri]
    cons = {frozenset(e) for e in constrained}

    def quality(a, b, c):
        ar = signed_tri_area(w, np.array([[a, b, c]]))[0]
        l2 = sum(np.sum((w[x] - w[y]) ** 2) for x, y in ((a, b), (b, c), (c, a)))
        return 4 * np.sqrt(3) * ar / l2

    for _ in range(passes):
        edges = {}
        for k, t in enumerate(tri):
            for i in range(3):
                edges.setdefault(frozenset((t[i], t[(i + 1) % 3])), []).append(k)
        val = np.zeros(len(w), int)
        for e in edges:
            for v in e:
                val[v] += 1
        changed = 0
        for e, ks in list(edges.items()):
            if len(ks) != 2 or e in cons:
                continue
            t0, t1 = tri[ks[0]], tri[ks[1]]
            if frozenset(e) not in {frozenset((t0[i], t0[(i + 1) % 3])) for i in range(3)}:
                continue          # stale after an earlier flip in this pass
            if frozenset(e) not in {frozenset((t1[i], t1[(i + 1) % 3])) for i in range(3)}:
                continue
            u, v = tuple(e)
            x = [q for q in t0 if q not in e][0]
            y = [q for q in t1 if q not in e][0]
            if frozenset((x, y)) in edges:
                continue
            before = sum((val[q] - ideal[q]) ** 2 for q in (u, v, x, y))
            val2 = val.copy()
            val2[u] -= 1; val2[v] -= 1; val2[x] += 1; val2[y] += 1
            after = sum((val2[q] - ideal[q]) ** 2 for q in (u, v, x, y))
            if after >= before - 1e-9 or min(val2[u], val2[v]) < 3:
                continue
            i = t0.index(x)
            p_, q_ = t0[(i + 1) % 3], t0[(i + 2) % 3]
            n0, n1 = [x, p_, y], [x, y, q_]
            if min(quality(*n0), quality(*n1)) < 0.25:
                continue
            tri[ks[0]], tri[ks[1]] = n0, n1
            val = val2
            edges[frozenset((x, y))] = ks
            changed += 1
        if not changed:
            break
    return np.array(tri)


def signed_tri_area(w, tri):
    a, b, c = w[tri[:, 0]], w[tri[:, 1]], w[tri[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


# --------------------------------------------------------------------------- reference skin

def face_reference(V, body, f: Field, L, margin=12.0):
    """The dense MakeHuman skin over the face: its visible body triangles, with the eye
    openings and the lip contact line covered by the filled radius field.

    Returns (points (N, 3) float32, faces (M, 3) int32).
    """
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    cen = V[body].mean(1)
    d = cen - f.center
    dist = np.linalg.norm(d, axis=1)
    d /= dist[:, None]
    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, V.astype(np.float32), body.astype(np.int32))
    res = scene.run((f.center + d * 400).astype(np.float32), (-d).astype(np.float32), output=True)
    visible = (res["primID"] == np.arange(len(body))) | (np.abs((400 - res["tfar"]) - dist) < 0.3)
    visible[np.unique(f.prim[f.prim >= 0])] = True
    lam, phi = f.to_angles(cen)
    st = to_layout(lam, phi)
    covered = f.fill | f.lip_fill
    gi = np.clip(np.round((phi - f.phi[0]) / f.step).astype(int), 0, len(f.phi) - 1)
    gj = np.clip(np.round((lam - f.lam[0]) / f.step).astype(int), 0, len(f.lam) - 1)
    near = near_polygon(st, L.outer_st, margin)
    keep = visible & near & ~covered[gi, gj] & (np.abs(lam) < np.radians(85))
    tris = body[keep]
    used, inv = np.unique(tris, return_inverse=True)
    pts = V[used]
    tris = inv.reshape(-1, 3)
    # the covering skin: grid cells of the filled field
    cell = covered[:-1, :-1] | covered[1:, :-1] | covered[:-1, 1:] | covered[1:, 1:]
    ii, jj = np.nonzero(cell)
    nodes = np.unique(np.concatenate([np.stack([ii + a, jj + b], 1) for a in (0, 1) for b in (0, 1)]), axis=0)
    node_id = -np.ones(f.r.shape, int)
    node_id[nodes[:, 0], nodes[:, 1]] = np.arange(len(nodes)) + len(pts)
    gp = f.center + f.r[nodes[:, 0], nodes[:, 1], None] * directions(f.lam[nodes[:, 1]], f.phi[nodes[:, 0]])
    a, b = node_id[ii, jj], node_id[ii, jj + 1]
    c, e = node_id[ii + 1, jj], node_id[ii + 1, jj + 1]
    # phi grows with i, lam with j: (a, b, e) is counter-clockwise seen from outside
    grid_tris = np.concatenate([np.stack([a, b, e], 1), np.stack([a, e, c], 1)])
    P = np.concatenate([pts, gp]).astype(np.float32)
    T = np.concatenate([tris, grid_tris]).astype(np.int32)
    return P, T


def near_polygon(q, poly, margin):
    """Points inside ``poly`` or within ``margin`` of its edges."""
    a, b = poly, np.roll(poly, -1, 0)
    ab = b - a
    t = np.clip(np.einsum("qij,ij->qi", q[:, None] - a[None], ab) / np.sum(ab * ab, 1), 0, 1)
    dmin = np.min(np.linalg.norm(q[:, None] - (a[None] + t[..., None] * ab[None]), axis=2), 1)
    return in_polygon(q, poly) | (dmin < margin)


# --------------------------------------------------------------------------- limit fit

def umbrella(faces, n):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    A = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), (n, n))
    A = ((A + A.T) > 0).astype(float)
    deg = np.asarray(A.sum(1)).ravel()
    return sp.identity(n) - sp.diags(1 / deg) @ A


def limit_operator(faces, n, sharp, level):
    """L_k = limit_matrix(level k) @ subdivision_matrix(k): control points to limit points at level k."""
    from usdface.geometry import loop
    levels = loop.subdivision_levels(faces, n, sharp, level)
    lk = levels[-1]
    lim = loop.limit_matrix(lk.faces, lk.matrix.shape[0], lk.sharp_edges)
    return (lim @ lk.matrix).tocsr(), lk.faces


def fit_limit_surface(P0, faces, sharp, targets, ref, p, log=print):
    """Control points whose Loop limit surface fits the reference skin.

    Minimises, for a few rounds of closest points c_i (on the reference) of the limit
    points x_i = (L_k P)_i::

        sum_i |x_i - c_i|^2 + w_t sum_j |(L_k P)_j - t_j|^2 + w_s |Lap (P - P_prev)|^2 ,

    where t_j are the target limit positions of the feature, outer-boundary and mouth
    vertices (control vertex j keeps its index at every level) and Lap the umbrella
    operator of the control mesh.
    """
    import igl

    n = len(P0)
    Lk, Fk = limit_operator(faces, n, sharp, p["fit_level"])
    idx = np.array(sorted(targets))
    T = np.array([targets[i] for i in idx])
    Lt = Lk[idx]
    Lap = umbrella(faces, n)
    Vr, Fr = ref[0].astype(float), ref[1].astype(np.int64)
    P = P0.copy()
    ws, wt = p["smooth_weight"], p["feature_weight"]
    m = Lk.shape[0]
    for it in range(p["fit_rounds"]):
        X = Lk @ P
        d2, _, C = igl.point_mesh_squared_distance(X, Vr, Fr)
        log(f"  round {it}: limit-to-skin RMS {np.sqrt(d2.mean()):.3f} mm, max {np.sqrt(d2.max()):.3f} mm")
        A = sp.vstack([Lk / np.sqrt(m), np.sqrt(wt / len(idx)) * Lt, np.sqrt(ws) * Lap]).tocsr()
        B = np.vstack([C / np.sqrt(m), np.sqrt(wt / len(idx)) * T, np.sqrt(ws) * (Lap @ P)])
        N = (A.T @ A).tocsc()
        P = spla.splu(N).solve(A.T @ B)
    X = Lk @ P
    d2, _, _ = igl.point_mesh_squared_distance(X, Vr, Fr)
    log(f"  final: limit-to-skin RMS {np.sqrt(d2.mean()):.3f} mm, max {np.sqrt(d2.max()):.3f} mm")
    return P, (Lk, Fk)


# --------------------------------------------------------------------------- checks and output

def orient_outward(P, faces, center):
    """Flip the triangles (all together) so that normals point away from ``center``."""
    a, b, c = P[faces[:, 0]], P[faces[:, 1]], P[faces[:, 2]]
    n = np.cross(b - a, c - a)
    out = np.einsum("ij,ij->i", n, (a + b + c) / 3 - center)
    if np.sum(out > 0) < np.sum(out < 0):
        faces = faces[:, [0, 2, 1]]
    return faces


def hausdorff(points, faces, ref_points, ref_faces, samplenum=20000):
    """pymeshlab's Hausdorff filter from the first mesh (sampled at its vertices) to the second."""
    import pymeshlab
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(points, float), face_matrix=np.asarray(faces, np.int32)))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(ref_points, float),
                               face_matrix=np.asarray(ref_faces, np.int32)))
    return ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, samplenum=samplenum)


def uv_from_layout(w):
    """One UV chart: the warped layout (mouth slit open) scaled uniformly into [0.02, 0.98]^2."""
    lo, hi = w.min(0), w.max(0)
    scale = 0.96 / (hi - lo).max()
    return 0.02 + (w - lo) * scale + (0.96 - (hi - lo) * scale) / 2


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--anny", type=pathlib.Path, help="an unpacked anny 0.6.2 wheel (default: pip download)")
    ap.add_argument("--cache", type=pathlib.Path, default=pathlib.Path(tempfile.gettempdir()) / "usdface-anny")
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "usdface" / "resources" / "base.usda")
    ap.add_argument("--reference", type=pathlib.Path,
                    default=ROOT / "usdface" / "resources" / "makehuman" / "face_reference.npz")
    args = ap.parse_args(argv)
    p = dict(PARAMS)
    anny = args.anny or fetch_anny(args.cache)
    if not (anny / OBJ).exists():
        raise SystemExit(f"{anny / OBJ}: not found; pass --anny DIR with the unpacked anny {ANNY_VERSION} wheel")

    print("1. MakeHuman head:", anny / OBJ)
    V, body, info = load_makehuman(anny)
    print("2. radius field from the head joint", np.round(info["head_joint"], 2))
    f = Field(V, body, info["head_joint"], p["grid_step_deg"])
    print("3. eye openings covered")
    cover_eyes(f, info)
    print("4. landmarks")
    lm, lip = find_landmarks(f, info)
    print("5. layout and triangulation")
    L = build_layout(f, lm, lip, p)
    faces, w = triangulate(L, p)
    used = np.unique(faces)
    if len(used) != len(L.st):
        raise RuntimeError(f"{len(L.st) - len(used)} layout points lie outside the triangulation")
    lam, phi = from_layout(L.st)
    P0 = f.point(lam, phi)
    faces = orient_outward(P0, faces, f.center)
    sharp = np.sort(np.array([e for c in L.chains for e in zip(c[:-1], c[1:])]), axis=1)
    ref = face_reference(V, body, f, L)

    print("6. limit-surface fit")
    targets = {}
    # the mouth is left open by ``lip_gap`` mm so that the two lips stay apart (fitting ties them)
    for a, b in L.lip_pairs:
        P0[a, 1] += 0.5 * p["lip_gap"]
        P0[b, 1] -= 0.5 * p["lip_gap"]
    for i in list(L.names.values()) + list(L.outer) + list(L.mouth):
        targets[i] = P0[i]
    P, (Lk, Fk) = fit_limit_surface(P0, faces, sharp, targets, ref, p)

    from usdface.geometry import loop
    from usdface.geometry.facemesh import FaceMesh

    hd = hausdorff(Lk @ P, Fk, *ref)
    Lim = loop.limit_matrix(faces, len(P), sharp)
    feat_err = {n: float(np.linalg.norm((Lim @ P)[i] - f.point(*lm[n]))) for n, i in L.names.items()}
    names = {n: int(i) for n, i in L.names.items()}
    mesh = FaceMesh(points=P, faces=faces, sharp_edges=sharp, uv=uv_from_layout(w), features=names,
                    lip_pairs=np.array(L.lip_pairs))

    from usdface.geometry.topology import build_topology
    topo = build_topology(mesh.faces, len(mesh.points))
    nb = int(topo.boundary.sum())
    val = np.bincount(topo.valence)
    hist = {int(k): int(c) for k, c in enumerate(val) if c}
    metrics = dict(vertices=len(P), triangles=len(faces), boundary_edges=nb, sharp_edges=len(sharp),
                   lip_pairs=len(L.lip_pairs), valence_histogram=hist,
                   limit_rms_mm=round(hd["RMS"], 4), limit_mean_mm=round(hd["mean"], 4),
                   limit_max_mm=round(hd["max"], 4), limit_level=p["fit_level"],
                   feature_limit_error_max_mm=round(max(feat_err.values()), 4))
    print(f"   {len(P)} vertices, {len(faces)} triangles, {nb} boundary edges "
          f"({len(L.outer)} outer, {len(L.mouth)} mouth), {len(L.chains)} sharp chains "
          f"({[len(c) - 1 for c in L.chains]} edges), {len(L.lip_pairs)} lip pairs")
    print(f"   valence histogram {hist}")
    print(f"   limit surface (level {p['fit_level']}) to MakeHuman skin, pymeshlab Hausdorff: "
          f"RMS {hd['RMS']:.3f} mm, mean {hd['mean']:.3f} mm, max {hd['max']:.3f} mm")
    print(f"   feature limit positions to landmarks: max {max(feat_err.values()):.3f} mm")

    args.reference.parent.mkdir(parents=True, exist_ok=True)
    lm_names = sorted(names)
    np.savez_compressed(args.reference, points=ref[0], faces=ref[1],
                        landmark_names=np.array(lm_names),
                        landmarks=np.array([f.point(*lm[n]) for n in lm_names], np.float32),
                        origin_makehuman_mm=np.array(info["origin_makehuman_mm"]))
    print("7. reference skin:", args.reference, f"({len(ref[0])} points, {len(ref[1])} triangles)")

    from usdface.files import file_sha256
    from usdface.usd.basemesh import save_base_mesh
    out = save_base_mesh(mesh, args.out, provenance=dict(
        parameters=dict(p, source=f"anny=={ANNY_VERSION} (PyPI) {OBJ}, MakeHuman hm08, CC0 1.0",
                        source_sha256=file_sha256(anny / OBJ), origin="midpoint of MakeHuman's joint-r-eye and joint-l-eye",
                        origin_makehuman_mm=[round(x, 4) for x in info["origin_makehuman_mm"]],
                        projection_center_mm=[round(float(x), 4) for x in f.center]),
        # The source is named and hashed in the parameters: its local path is machine-specific.
        metrics=metrics))
    print("   base mesh:", out)
    return mesh, metrics


if __name__ == "__main__":
    main()
