"""The mouth's geometry, placed from the face's own features (pure functions on arrays).

Everything is built in the *mouth frame*: origin the stomion, x towards the subject's left cheilion, y up
(from the pogonion towards the subnasale, made orthogonal to x), z = x cross y (forward, out of the mouth),
and scaled by ``s`` = the mouth's width (cheilion to cheilion) over 50 mm, the adult mean (Farkas 1994,
"Anthropometry of the Head and Face": ch-ch about 50 mm in women, 54 in men). Nothing is placed at a fixed
coordinate of the head's frame.

- **Dental arches** (:func:`arch_curve`): the beta-function arch form of Braun, Hnat, Fender & Legan (1998,
  "The form of the human dental arch", Angle Orthod 68:29), depth(x) = 3.0314 D ((1/2 + x/W)(1/2 - x/W))^0.8
  for the inter-molar width W, its depth D solved so that the arch's half length equals the sum of its
  seven teeth's mesiodistal widths (no third molars). Crown dimensions: Wheeler's Dental Anatomy, Physiology
  and Occlusion (Nelson & Ash, 9th ed., 2010), the mean mesiodistal width, crown height and labiolingual
  thickness of each permanent tooth (:data:`UPPER_TEETH`, :data:`LOWER_TEETH`).
- **Occlusion:** the upper incisors' labial faces 12 mm (times s) behind the labiale superius (the upper
  lip's soft-tissue thickness at labrale superius, 11-15 mm in adults: Holdaway 1983, Am J Orthod 84:1), their
  incisal edges 1.5 mm below the stomion (the incisal display at rest: Vig & Brundo 1978, J Prosthet Dent
  39:502); the lower incisors 2.5 mm behind (overjet) and 2.5 mm above (overbite) the upper incisal edges,
  both norms of 2-3 mm; the posterior teeth meet on one occlusal plane.
- **Teeth** (:func:`teeth`): rounded boxes (superquadrics, exponent 0.35) with each tooth's three
  dimensions, the incisors and canines thinning towards their incisal edges.
- **Gums** (:func:`gums`): the alveolar ridge as a tube swept along each arch over the teeth's necks.
- **Tongue** (:func:`tongue`): a flattened superellipsoid resting on the floor of the mouth inside the lower
  arch, its tip behind the lower incisors.
- **Oral cavity** (:func:`cavity`): the boundary of a convex region K (:func:`cavity_shape`: a superellipsoid
  holding the teeth, gums and tongue with room for the cheeks, palate, floor and the back of the mouth, cut in
  front by the lips' surface fitted to the skin's mouth boundary, behind the skin above and below it), meshed
  by rays from a point inside K. Its first ring is the skin's mouth boundary itself
  (the same points), so the lips' inner surfaces continue into a closed bag; the teeth, gums and tongue lie
  inside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError

#: The adult mean mouth width (cheilion to cheilion), mm: the scale's reference.
MOUTH_WIDTH_MM = 50.0
#: Per tooth from the midline (central incisor, lateral incisor, canine, first and second premolar, first and
#: second molar): mesiodistal width, crown height, labiolingual thickness (mm; Wheeler's, 9th ed.).
UPPER_TEETH = np.array([[8.5, 10.5, 7.0], [6.5, 9.0, 6.0], [7.5, 10.0, 8.0], [7.0, 8.5, 9.0], [6.5, 8.5, 9.0],
                        [10.0, 7.5, 11.0], [9.0, 7.0, 11.0]])
LOWER_TEETH = np.array([[5.0, 9.0, 6.0], [5.5, 9.5, 6.5], [7.0, 11.0, 7.5], [7.0, 8.5, 7.5], [7.0, 8.0, 8.0],
                        [11.0, 7.5, 10.5], [10.5, 7.0, 10.0]])
#: Front teeth (incisors, canines) thin towards the incisal edge to this share of their thickness.
INCISAL_THICKNESS = 0.35
#: Inter-molar widths of the arches' centre lines at the second molars (mm, times s).
UPPER_WIDTH_MM, LOWER_WIDTH_MM = 55.0, 52.0
UPPER_LIP_MM = 12.0     # labiale superius to the upper incisors' labial faces
INCISAL_DISPLAY_MM = 1.5
OVERJET_MM, OVERBITE_MM = 2.5, 2.5
GUM_HEIGHT_MM = 9.0     # the alveolar ridge's height over the necks
GUM_OVERLAP_MM = 1.5    # how far the gums come down over the crowns
CLEARANCE_MM = 1.5      # the least room between the cavity's wall and what it holds


@dataclass(frozen=True)
class MouthFrame:
    """The mouth frame: ``origin`` (3,) the stomion, ``axes`` (3, 3) its columns x, y, z in the head frame,
    ``scale`` s (the mouth's width / 50 mm), ``width`` the mouth's width (mm)."""

    origin: np.ndarray
    axes: np.ndarray
    scale: float
    width: float

    def to_head(self, local):
        """Mouth-frame points (..., 3) in the head frame."""
        return np.asarray(local, np.float64) @ self.axes.T + self.origin

    def to_local(self, points):
        """Head-frame points (..., 3) in the mouth frame."""
        return (np.asarray(points, np.float64) - self.origin) @ self.axes


REQUIRED = ("stomion", "cheilion_l", "cheilion_r", "labiale_superius", "labiale_inferius", "subnasale",
            "pogonion", "menton", "gonion_l", "gonion_r")


#: The mouth widths (cheilion to cheilion, mm) of people: adults about 45-55 (Farkas), a child's 30-40; a width
#: outside these bounds is a face in other units or features misplaced, not a mouth.
MOUTH_WIDTH_RANGE_MM = (20.0, 100.0)


def mouth_frame(features: dict) -> MouthFrame:
    """The mouth frame from the feature points (name -> (3,) head-frame point; :data:`REQUIRED`)."""
    missing = [k for k in REQUIRED if k not in features]
    if missing:
        raise UsdFaceError(f"the mouth needs the features {', '.join(missing)}")
    f = {k: np.asarray(v, np.float64) for k, v in features.items()}
    x = f["cheilion_l"] - f["cheilion_r"]
    width = float(np.linalg.norm(x))
    up = f["subnasale"] - f["pogonion"]
    lo, hi = MOUTH_WIDTH_RANGE_MM
    if not lo <= width <= hi:
        raise UsdFaceError(f"the mouth is {width:.0f} mm wide (cheilion to cheilion): a face's is {lo:.0f}-{hi:.0f} mm "
                           "(a face in other units, or misplaced features?)")
    if np.linalg.norm(up) < 10.0:
        raise UsdFaceError(f"the mouth's features are degenerate (mouth width {width:.1f} mm, subnasale to "
                           f"pogonion {np.linalg.norm(up):.1f} mm)")
    x /= width
    y = up - x * (up @ x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    back = 0.5 * (f["gonion_l"] + f["gonion_r"])
    if (f["stomion"] - back) @ z <= 0:
        raise UsdFaceError("the mouth's features are mirrored: cheilion_l and cheilion_r (or the gonia) are swapped")
    _check_anatomy(f, width, np.stack([x, y, z], axis=1))
    return MouthFrame(f["stomion"], np.stack([x, y, z], axis=1), width / MOUTH_WIDTH_MM, width)


def _check_anatomy(f: dict, width: float, axes: np.ndarray) -> None:
    """Refuse features no face has, which would place a mouth that cannot move (gonia swapped turn the hinge's
    axis over: the jaw stays shut; a menton above the lips puts the condyles below them): in the mouth frame
    (``axes`` columns: X from cheilion_r to cheilion_l, Y up, Z forward, the origin the stomion; the width is
    checked against :data:`MOUTH_WIDTH_RANGE_MM` before), gonion_l on the left and gonion_r on the right at
    least a mouth's width apart, labiale superius and subnasale above the stomion, labiale inferius, pogonion
    and menton below it, in that order down the chin."""
    local = {k: (v - f["stomion"]) @ axes for k, v in f.items()}
    if not (local["gonion_l"][0] > 0 > local["gonion_r"][0]):
        raise UsdFaceError("gonion_l and gonion_r are on the wrong sides of the mouth (swapped?)")
    if local["gonion_l"][0] - local["gonion_r"][0] < width:
        raise UsdFaceError(f"the gonia are {local['gonion_l'][0] - local['gonion_r'][0]:.0f} mm apart across the "
                           f"face, less than the mouth's width ({width:.0f} mm): not a jaw's angles")
    order = ("subnasale", "labiale_superius", "stomion", "labiale_inferius", "pogonion", "menton")
    heights = [local[k][1] for k in order]
    if not all(a > b for a, b in zip(heights, heights[1:])):
        raise UsdFaceError("the features are not in a face's order down from the nose (height above the stomion: "
                           + ", ".join(f"{k} {h:+.0f}" for k, h in zip(order, heights) if k != "stomion") + " mm)")


# --------------------------------------------------------------------------- the arches


def beta_depth(x, width, depth):
    """The beta-function arch (Braun et al. 1998): depth(x) (N,) from the molars' line, 0 at x = +-W/2, D at 0."""
    u = np.clip(np.asarray(x, np.float64) / width, -0.5, 0.5)
    return 3.0314 * depth * ((0.5 + u) * (0.5 - u)) ** 0.8


def _arch_samples(width, depth, n=2001):
    x = np.linspace(0.0, width / 2, n)
    z = beta_depth(x, width, depth) - depth  # 0 at the incisors, -D at the molars
    arc = np.r_[0.0, np.cumsum(np.hypot(np.diff(x), np.diff(z)))]
    return x, z, arc


def arch_curve(width, length):
    """The half arch (x >= 0) whose centre line is ``length`` long: its depth D by bisection, and a function of
    the arc length from the midline (a (N,)) -> (points (N, 2) in (x, z), z 0 at the incisors; unit tangents
    (N, 2) away from the midline; unit outward normals (N, 2), labial and buccal)."""
    lo, hi = 1.0, 4.0 * width
    for _ in range(60):  # the half arch's length grows with its depth
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _arch_samples(width, mid)[2][-1] < length else (lo, mid)
    depth = 0.5 * (lo + hi)
    xs, zs, arc = _arch_samples(width, depth)

    def at(a):
        a = np.asarray(a, np.float64)
        side = np.where(a < 0, -1.0, 1.0)
        t = np.abs(a)
        x, z = np.interp(t, arc, xs), np.interp(t, arc, zs)
        # past the arch's end (the gums' caps) it goes on straight back
        over = np.maximum(t - arc[-1], 0.0)
        z = z - over
        dx, dz = np.interp(t, arc, np.gradient(xs, arc)), np.interp(t, arc, np.gradient(zs, arc))
        dx, dz = np.where(over > 0, 0.0, dx), np.where(over > 0, -1.0, dz)
        n = np.hypot(dx, dz)
        tan = np.stack([side * dx / n, dz / n], axis=1)
        normal = np.stack([side * -dz / n, dx / n], axis=1)  # the tangent turned outwards (forward at 0)
        return np.stack([side * x, z], axis=1), tan, normal

    return depth, at


# --------------------------------------------------------------------------- primitives


def superquadric(n_u: int = 14, n_v: int = 9, e: float = 0.35):
    """A closed superquadric of semi-axes 1: (points (N, 3), faces (F, 3)), the outward-facing triangles of a
    (n_u around y) x (n_v from pole to pole) grid, p = (c(v)^e c(u)^e, s(v)^e, c(v)^e s(u)^e) with signed
    powers."""
    u = np.linspace(0.0, 2 * np.pi, n_u, endpoint=False)
    v = np.linspace(-np.pi / 2, np.pi / 2, n_v)[1:-1]
    U, V = np.meshgrid(u, v)
    sp = lambda a: np.sign(a) * np.abs(a) ** e  # noqa: E731
    ring = np.stack([sp(np.cos(V)) * sp(np.cos(U)), sp(np.sin(V)), sp(np.cos(V)) * sp(np.sin(U))], axis=-1)
    pts = np.concatenate([[[0.0, -1.0, 0.0]], ring.reshape(-1, 3), [[0.0, 1.0, 0.0]]])
    m = len(v)
    idx = 1 + np.arange(m * n_u).reshape(m, n_u)
    nxt = np.roll(idx, -1, axis=1)
    quads = np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], axis=-1).reshape(-1, 4)
    faces = [np.c_[np.zeros(n_u, np.int64), nxt[0], idx[0]],
             quads[:, [0, 2, 1]], quads[:, [0, 3, 2]],
             np.c_[np.full(n_u, len(pts) - 1), idx[-1], nxt[-1]]]
    return pts, np.concatenate(faces).astype(np.int64)


def _orient_outward(points, faces, centre):
    """Faces (F, 3) turned so that their normals point away from ``centre`` (3,) (a star-shaped closed mesh)."""
    p = points[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = (n * (p.mean(axis=1) - centre)).sum(axis=1) < 0
    out = faces.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


# --------------------------------------------------------------------------- the parts


@dataclass(frozen=True)
class Layout:
    """The arches in the mouth frame (mm): per arch (``upper``, ``lower``) the arch function (:func:`arch_curve`),
    its depth D, the z of its centre line at the midline, the occlusal (incisal) edge's y at the midline and at
    the molars, the tooth table (7, 3) scaled, and the tooth centres' arc lengths (7,)."""

    arches: dict
    s: float


def layout(frame: MouthFrame, features: dict) -> Layout:
    """Where the arches go, from the features (see the module docstring)."""
    s = frame.scale
    ls = frame.to_local(features["labiale_superius"])
    arches = {}
    labial_upper = ls[2] - UPPER_LIP_MM * s
    edge_upper = -INCISAL_DISPLAY_MM * s
    for name, table, width, labial, edge_front, edge_back, sign in (
            ("upper", UPPER_TEETH, UPPER_WIDTH_MM, labial_upper, edge_upper, 0.0, 1.0),
            ("lower", LOWER_TEETH, LOWER_WIDTH_MM, labial_upper - OVERJET_MM * s, edge_upper + OVERBITE_MM * s, 0.0,
             -1.0)):
        t = table * s
        length = t[:, 0].sum()
        depth, at = arch_curve(width * s, length)
        centres = np.cumsum(t[:, 0]) - 0.5 * t[:, 0]
        arches[name] = {"at": at, "depth": depth, "z0": labial - 0.5 * t[0, 2], "edge": (edge_front, edge_back),
                        "teeth": t, "centres": centres, "length": length, "sign": sign}
    return Layout(arches, s)


def _edge_y(arch, a):
    """The occlusal edge's y at arc lengths ``a``: the incisal edge at the front rising (upper) or falling
    (lower) linearly to the molars' shared occlusal plane."""
    f = np.clip(np.abs(a) / arch["length"], 0.0, 1.0)
    return arch["edge"][0] + (arch["edge"][1] - arch["edge"][0]) * f


def teeth(lay: Layout, name: str):
    """One arch's 14 teeth as one mesh in the mouth frame: (points (N, 3), faces (F, 3)), outward normals."""
    arch = lay.arches[name]
    unit, ufaces = superquadric()
    pts, faces = [], []
    a = np.r_[-arch["centres"][::-1], arch["centres"]]
    dims = np.r_[arch["teeth"][::-1], arch["teeth"]]
    front = np.r_[np.arange(7)[::-1], np.arange(7)] < 3  # incisors and canines
    p2, tan, nrm = arch["at"](a)
    for k in range(len(a)):  # 28 teeth, each a small vectorised mesh
        w, h, t = dims[k]
        q = unit * np.array([0.47 * w, 0.5 * h, 0.5 * t])
        # 0 at the occlusal (incisal) edge, 1 at the neck: the edge is the crown's bottom above, its top below
        frac = 0.5 * (1.0 + arch["sign"] * unit[:, 1])
        if front[k]:  # incisors and canines thin towards their edge
            q[:, 2] *= INCISAL_THICKNESS + (1.0 - INCISAL_THICKNESS) * np.sqrt(frac)
        y0 = _edge_y(arch, a[k]) + arch["sign"] * 0.5 * h  # the crown's middle: above (upper) or below the edge
        centre = np.array([p2[k, 0], y0, arch["z0"] + p2[k, 1]])
        ex = np.array([tan[k, 0], 0.0, tan[k, 1]])
        ez = np.array([nrm[k, 0], 0.0, nrm[k, 1]])
        tooth = centre + q[:, :1] * ex + q[:, 1:2] * np.array([0.0, 1.0, 0.0]) + q[:, 2:] * ez
        pts.append(tooth)
        faces.append(_orient_outward(tooth, ufaces, centre) + k * len(unit))
    return np.concatenate(pts), np.concatenate(faces)


def gums(lay: Layout, name: str, n_along: int = 96, n_around: int = 16):
    """One arch's gums (its alveolar ridge) in the mouth frame: a tube swept along the arch over the teeth's
    necks, capped at both ends: (points (N, 3), faces (F, 3)), outward normals."""
    arch = lay.arches[name]
    s, sign = lay.s, arch["sign"]
    cap = 4.0 * s
    a = np.linspace(-arch["length"] - cap, arch["length"] + cap, n_along)
    p2, _, nrm = arch["at"](a)
    # the teeth's thickness and height along the arch (interpolated between the tooth centres)
    cen = np.r_[-arch["centres"][::-1], arch["centres"]]
    dims = np.r_[arch["teeth"][::-1], arch["teeth"]]
    thick = np.interp(a, cen, dims[:, 2])
    height = np.interp(a, cen, dims[:, 1])
    neck = _edge_y(arch, a) + sign * height  # the cervical line
    half_w = 0.5 * thick + 1.0 * s
    half_h = 0.5 * GUM_HEIGHT_MM * s
    centre_y = neck + sign * (half_h - GUM_OVERLAP_MM * s)
    # the caps: the section shrinks to a point over the last ``cap`` mm at each end
    end = np.clip((arch["length"] + cap - np.abs(a)) / cap, 0.0, 1.0)
    shrink = np.sqrt(1.0 - (1.0 - end) ** 2)
    th = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    ring_n = np.cos(th)[None, :] * (half_w * shrink)[:, None]  # along the outward normal
    ring_y = np.sin(th)[None, :] * (half_h * shrink)[:, None]
    x = p2[:, :1] + ring_n * nrm[:, :1]
    z = arch["z0"] + p2[:, 1:] + ring_n * nrm[:, 1:]
    y = centre_y[:, None] + ring_y
    pts = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    idx = np.arange(n_along * n_around).reshape(n_along, n_around)
    nxt = np.roll(idx, -1, axis=1)
    quads = np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], axis=-1).reshape(-1, 4)
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    # the end rings collapse to points (shrink 0): merge each into one vertex
    first, last = idx[0], idx[-1]
    remap = np.arange(len(pts))
    remap[first] = first[0]
    remap[last] = last[0]
    faces = remap[faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    used = np.unique(faces)
    new = np.full(len(pts), -1, np.int64)
    new[used] = np.arange(len(used))
    pts, faces = pts[used], new[faces]
    # outward: away from the section's own centre line
    centres = np.stack([p2[:, 0], centre_y, arch["z0"] + p2[:, 1]], axis=1)
    near = np.argmin(np.abs(pts[:, None, 0] - centres[None, :, 0]) + np.abs(pts[:, None, 2] - centres[None, :, 2]),
                     axis=1)
    tri_c = centres[near[faces]].mean(axis=1)
    p = pts[faces]
    nrm3 = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = (nrm3 * (p.mean(axis=1) - tri_c)).sum(axis=1) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return pts, faces


def tongue(lay: Layout):
    """The tongue in the mouth frame: a superellipsoid flattened on top, inside the lower arch, resting on the
    floor of the mouth with its tip behind the lower incisors: (points (N, 3), faces (F, 3), outward)."""
    arch = lay.arches["lower"]
    s = lay.s
    unit, faces = superquadric(24, 15, 0.7)
    molar_inner = arch["at"](np.array([arch["centres"][-1]]))[0][0, 0] - 0.5 * arch["teeth"][-1, 2]
    half = np.array([molar_inner - 2.0 * s, 8.0 * s, 0.5 * arch["depth"] + 2.0 * s])
    tip = arch["z0"] - 0.5 * arch["teeth"][0, 2] - 2.0 * s
    top = arch["edge"][0] - arch["teeth"][2, 1] * 0.35
    centre = np.array([0.0, top - half[1], tip - half[2]])
    return centre + unit * half, faces


# --------------------------------------------------------------------------- the cavity


#: The cavity region's superellipsoid exponent: 4 is box-like (cheeks, palate and floor nearly flat), convex.
CAVITY_POWER = 4.0


@dataclass(frozen=True)
class CavityShape:
    """The convex region K (mouth frame): the superellipsoid sum(|(p - centre) / radii|^4) <= 1 cut in front by
    the lips' surface z <= a0 + a2 x^2 + a4 x^4 (a2, a4 <= 0: concave, so K stays convex); ``origin`` the rays'
    point inside K."""

    centre: np.ndarray
    radii: np.ndarray
    front: tuple
    origin: np.ndarray

    def level(self, points):
        """(N,) max of the two constraints' values, <= 0 inside K: the superellipsoid's level - 1 (times its
        smallest radius, mm) and the depth in front of the lips' surface (mm)."""
        p = np.asarray(points, np.float64)
        box = (np.abs((p - self.centre) / self.radii) ** CAVITY_POWER).sum(axis=-1) ** (1.0 / CAVITY_POWER) - 1.0
        return np.maximum(box * self.radii.min(), p[..., 2] - self.front_z(p[..., 0], p[..., 1]))

    def front_z(self, x, y=0.0):
        """The lips' surface z at (x, y): the fitted a0 + a2 x^2 + a4 x^4 between the mouth's corners (|x| <= xc),
        its tangent beyond them (the cheeks' inner surface turning back), receding by b_up y^2 above the mouth
        and b_down y^2 below it (behind the skin of the upper lip and of the chin); concave throughout."""
        a0, a2, a4, xc, b_up, b_down = self.front
        ax = np.minimum(np.abs(x), xc)
        slope = 2 * a2 * xc + 4 * a4 * xc ** 3
        y = np.asarray(y, np.float64)
        return (a0 + a2 * ax ** 2 + a4 * ax ** 4 + slope * np.maximum(np.abs(x) - xc, 0.0)
                + np.where(y > 0, b_up, b_down) * y * y)

    def boundary(self, dirs, iterations: int = 48):
        """The boundary points (K, 3) of the region along unit rays ``dirs`` (K, 3) from the origin: the level
        crosses 0 once along each ray (K is convex, the origin inside), found by bisection on all rays at once."""
        dirs = np.asarray(dirs, np.float64)
        lo = np.zeros(len(dirs))
        hi = np.full(len(dirs), 4.0 * float(self.radii.max()))
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            out = self.level(self.origin + mid[:, None] * dirs) > 0
            lo, hi = np.where(out, lo, mid), np.where(out, mid, hi)
        return self.origin + (0.5 * (lo + hi))[:, None] * dirs

    def inside(self, points, margin: float = 0.0):
        """(N,) bool: the points (mouth frame) at least about ``margin`` mm inside K."""
        return self.level(points) <= -margin


#: The least soft tissue kept between the cavity's front and the skin above and below the lips (mm, times s).
SOFT_TISSUE_MM = 2.0
#: How far behind the lip line (the skin's mouth boundary) the cavity's front wall lies: the lips' inner
#: surfaces run back this far from their edge before the vestibule (mm, times s).
LIP_DEPTH_MM = 3.0
#: Skin this far above or below the mouth line is the lips' and the chin's front, which the cavity stays behind.
LIP_HEIGHT_MM = 8.0


def cavity_shape(rim_local, contents_local, s: float, skin_local=None) -> CavityShape:
    """The region K from the skin's mouth boundary (``rim_local`` (R, 3), mouth frame) and what it must hold
    (``contents_local`` (N, 3)): the lips' surface z = a0 + a2 x^2 + a4 x^4 fitted to the rim by least squares
    (kept concave) and moved :data:`LIP_DEPTH_MM` back (the band from the rim to it is the lips' inner surface),
    receding above and below the mouth (b_up, b_down <= 0) just enough to stay :data:`SOFT_TISSUE_MM` behind the
    skin's front (``skin_local`` (V, 3), the mouth frame; its vertices within the mouth's width, from
    :data:`LIP_HEIGHT_MM` to 35 mm above or below the mouth line); the superellipsoid's box the contents' and
    room for the cheeks
    (4 mm), the palate and floor (3 mm) and the back of the mouth (8 mm), its front 8 mm ahead of the lips (so
    that the lips' surface, not the box, is the cavity's front), grown by 5 % steps until every content point
    lies CLEARANCE_MM inside."""
    x, z = rim_local[:, 0], rim_local[:, 2]
    G = np.c_[np.ones_like(x), x ** 2, x ** 4]
    a0, a2, a4 = np.linalg.lstsq(G, z, rcond=None)[0]
    if a2 > 0 or a4 > 0:  # not concave: the best parabola instead (a rim flattening towards its corners)
        (a0, a2), a4 = np.linalg.lstsq(G[:, :2], z, rcond=None)[0], 0.0
        a2 = min(a2, 0.0)
    a0 = a0 - LIP_DEPTH_MM * s
    xc = float(np.abs(x).max())
    b = {"up": 0.0, "down": 0.0}
    if skin_local is not None:
        q = np.asarray(skin_local, np.float64)
        flat = CavityShape(np.zeros(3), np.ones(3), (a0, a2, a4, xc, 0.0, 0.0), np.zeros(3))
        near = (np.abs(q[:, 0]) < xc) & (np.abs(q[:, 1]) > LIP_HEIGHT_MM * s) & (np.abs(q[:, 1]) < 35.0 * s) \
            & (q[:, 2] > a0 - 25.0 * s)
        room = q[:, 2] - SOFT_TISSUE_MM * s - flat.front_z(q[:, 0])  # how far ahead of the flat front the skin is
        for key, sel in (("up", near & (q[:, 1] > 0)), ("down", near & (q[:, 1] < 0))):
            if sel.any():
                b[key] = min(0.0, float((room[sel] / q[sel, 1] ** 2).min()))
    front = (float(a0), float(a2), float(a4), xc, b["up"], b["down"])
    lo, hi = contents_local.min(axis=0), contents_local.max(axis=0)
    half_x = max(hi[0], -lo[0]) + 4.0 * s
    lo = np.array([-half_x, lo[1] - 3.0 * s, lo[2] - 8.0 * s])
    hi = np.array([half_x, hi[1] + 3.0 * s, max(a0, hi[2]) + 8.0 * s])
    centre = 0.5 * (lo + hi)
    origin = np.array([0.0, centre[1], 0.5 * (a0 + lo[2])])
    half = 0.5 * (hi - lo)
    for k in range(40):  # a few steps: the box's corners are where a superellipsoid falls short
        shape = CavityShape(centre, half * 1.05 ** k, front, origin)
        if shape.inside(contents_local, CLEARANCE_MM * s).all():
            return shape
    raise UsdFaceError("the mouth's teeth and tongue do not fit behind its lips: the skin in front of them is "
                       f"closer than {CLEARANCE_MM + SOFT_TISSUE_MM:g} mm (check the mouth's features)")


def rim_sides(rim_local, upper_lower):
    """Each rim vertex's angle phi (R,) about the mouth's z axis for the cavity's rays: the corners at 0 (the
    subject's left, +x) and pi, the upper lip's arc over (0, pi), the lower's over (pi, 2 pi), each in
    proportion to its length along the lip (so that the rays spread evenly, also near the corners, where the lips
    run along z more than along x). ``rim_local`` (R, 3) in loop order, ``upper_lower`` (R,) +1 upper, -1 lower,
    0 at the two corners."""
    ul = np.asarray(upper_lower)
    corners = np.flatnonzero(ul == 0)
    if len(corners) != 2:
        raise UsdFaceError(f"the mouth's boundary needs two corners, got {len(corners)}")
    R = len(rim_local)
    left = corners[int(np.argmax(rim_local[corners, 0]))]
    order = np.roll(np.arange(R), -left)  # from the left corner round the loop and back
    step = np.linalg.norm(np.diff(rim_local[np.r_[order, order[:1]]], axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(step)[:-1]]
    other = int(np.flatnonzero(order == corners[corners != left][0])[0])
    first, second = arc[other], arc[-1] + step[-1] - arc[other]
    phi = np.empty(R)
    phi[order[:other]] = np.pi * arc[:other] / first
    phi[order[other:]] = np.pi + np.pi * (arc[other:] - arc[other]) / second
    if ul[order[1:other]].mean() < 0:  # the lower lip came first: mirror to keep the upper lip in (0, pi)
        phi = np.mod(2 * np.pi - phi, 2 * np.pi)
    return phi


def cavity(rim_local, upper_lower, shape: CavityShape, rings: int = 24):
    """The oral cavity's wall in the mouth frame: ring 0 the rim's points themselves (``rim_local`` (R, 3), in the
    loop's order), then ``rings - 1`` rings on the boundary of K along rays from its origin on the meridians of
    the rim's angles (:func:`rim_sides`), from each rim vertex's own angle off the z axis back to the back of
    the mouth, where they close in one vertex. Returns (points
    (R * rings + 1, 3), faces (F, 3)) facing into the cavity (it is seen from inside, through the lips)."""
    R = len(rim_local)
    phi = rim_sides(rim_local, upper_lower)
    o = shape.origin
    d0 = rim_local - o
    d0 /= np.linalg.norm(d0, axis=1, keepdims=True)
    polar0 = np.arccos(np.clip(d0[:, 2], -1.0, 1.0))
    s = np.arange(1, rings) / rings  # (rings - 1,)
    theta = polar0[None, :] + (np.pi - polar0[None, :]) * s[:, None]
    # the meridians of the rim's angles from the first ring on: the upper lip's rays go up at once, the lower's
    # down (a blend with the rim's own directions, which meet in the closed mouth's slit, would hang a curtain of
    # the two lips' first rings across the opening, in front of the teeth)
    dirs = np.stack([np.sin(theta) * np.cos(phi)[None], np.sin(theta) * np.sin(phi)[None], np.cos(theta)], axis=-1)
    wall = shape.boundary(dirs.reshape(-1, 3)).reshape(rings - 1, R, 3)
    back = shape.boundary(np.array([[0.0, 0.0, -1.0]]))
    pts = np.concatenate([rim_local, wall.reshape(-1, 3), back])
    idx = np.arange(R * rings).reshape(rings, R)
    nxt = np.roll(idx, -1, axis=1)
    quads = np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], axis=-1).reshape(-1, 4)
    apex = len(pts) - 1
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]],
                            np.c_[idx[-1], nxt[-1], np.full(R, apex)]])
    # into the cavity: towards the rays' origin
    p = pts[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    inward = ((n * (o - p.mean(axis=1))).sum(axis=1) > 0).mean() > 0.5
    return pts, faces if inward else faces[:, [0, 2, 1]]


#: The cavity's share of the jaw's motion rises from 0 to 1 as its meridian turns this far below the mouth's
#: corners (as sin of its angle): the lower half rides on the jaw, the upper (the palate) stays with the head.
JAW_SHARE_BAND = 0.35


def jaw_share(phi, rings: int):
    """(R * rings + 1,) in [0, 1]: how much of the jaw's rigid motion each cavity vertex takes, by its meridian
    (``phi`` (R,) the rim's angles, :func:`rim_sides`): a smoothstep of -sin(phi) over :data:`JAW_SHARE_BAND`,
    1 on the lower lip's meridians (the floor of the mouth), 0 on the upper's, 0.5 at the back's apex."""
    t = np.clip(-np.sin(np.asarray(phi, np.float64)) / JAW_SHARE_BAND, 0.0, 1.0)
    per_meridian = t * t * (3 - 2 * t)
    return np.r_[np.tile(per_meridian, rings), 0.5]


def depth_shade(points_local, shape: CavityShape):
    """(N,) in (0, 1]: how much of the cavity's albedo a viewer's preview shows at each wall point, falling with
    depth behind the lips (1 at the lips, 0.25 at the back): viewers' preview surfaces have no light transport,
    so the occlusion the path tracer computes is painted in for them."""
    z = np.asarray(points_local, np.float64)[:, 2]
    front, back = shape.front[0], shape.centre[2] - shape.radii[2]
    t = np.clip((front - z) / max(front - back, 1e-9), 0.0, 1.0)
    return 1.0 - 0.75 * np.sqrt(t)


# --------------------------------------------------------------------------- the jaw's hinge


#: The ramus height (condylion to gonion) as a share of the lower face's height (subnasale to menton): about
#: 57 of 66 mm in adults (Jarabak's ramus height, 44-50 mm from articulare; the condyle's top some 8 mm
#: higher; lower face height ~66 mm: Farkas 1994).
RAMUS_SHARE = 0.85
#: The gonial angle (degrees): between the ramus's posterior border and the mandibular plane, 122 +- 5 in
#: adults (Jarabak & Fizzell 1972; Bjork's sum of angles). The ramus rises from the gonion at this angle to the
#: mandibular plane (gonion to menton), so it leans back where the mandibular plane is steep.
GONIAL_ANGLE_DEG = 122.0


def hinge(frame: MouthFrame, features: dict):
    """The temporomandibular axis in the head frame: (left condyle (3,), right condyle (3,)), each the gonion
    raised by the ramus height (:data:`RAMUS_SHARE` of subnasale to menton) along the ramus: the direction of the
    mandibular plane (from the gonia's midpoint to menton, in the sagittal plane of the mouth's x axis) turned up
    and back by the gonial angle (:data:`GONIAL_ANGLE_DEG`). One direction for both sides: each side's own
    gonion-to-menton line reaches 50 mm across the face, and a mouth axis a few degrees off the gonia's line would
    tilt the two planes apart and turn the hinge's axis."""
    f = {k: np.asarray(v, np.float64) for k, v in features.items()}
    ramus = RAMUS_SHARE * float(np.linalg.norm(f["subnasale"] - f["menton"]))
    _, up, fwd = frame.axes.T
    mp = f["menton"] - 0.5 * (f["gonion_l"] + f["gonion_r"])
    phi = np.arctan2(mp @ up, mp @ fwd) + np.radians(GONIAL_ANGLE_DEG)
    rise = ramus * (np.cos(phi) * fwd + np.sin(phi) * up)
    return f["gonion_l"] + rise, f["gonion_r"] + rise


# --------------------------------------------------------------------------- everything


def build_mouth(features: dict, rim_points, upper_lower, skin_points=None, rings: int = 24) -> dict:
    """The mouth for a rest face: ``features`` name -> head-frame point (:data:`REQUIRED`), ``rim_points``
    (R, 3) the skin's mouth boundary in its loop order, ``upper_lower`` (R,) +1 on the upper lip, -1 on the lower,
    0 at the corners, ``skin_points`` (V, 3) the skin (the cavity stays behind it), ``rings`` the cavity's
    (:func:`cavity`). Returns a dict of meshes in the head frame, each (points, faces): ``upper_teeth``,
    ``upper_gums``, ``lower_teeth``, ``lower_gums``, ``tongue``, ``cavity`` (its first R points the rim's), and
    ``frame``, ``shape`` (the cavity's region, mouth frame), ``hinge`` (two condyles), ``layout``,
    ``cavity_shade`` (the preview's depth shading) and ``cavity_jaw`` (:func:`jaw_share`)."""
    frame = mouth_frame(features)
    lay = layout(frame, features)
    parts = {"upper_teeth": teeth(lay, "upper"), "upper_gums": gums(lay, "upper"),
             "lower_teeth": teeth(lay, "lower"), "lower_gums": gums(lay, "lower"), "tongue": tongue(lay)}
    contents = np.concatenate([p for p, _ in parts.values()])
    rim_local = frame.to_local(rim_points)
    shape = cavity_shape(rim_local, contents, frame.scale, None if skin_points is None else frame.to_local(skin_points))
    wall, wall_faces = cavity(rim_local, np.asarray(upper_lower), shape, rings)
    out = {k: (frame.to_head(p), f) for k, (p, f) in parts.items()}
    wall_head = frame.to_head(wall)
    wall_head[:len(rim_points)] = rim_points  # exactly the skin's points, not their round trip
    out["cavity"] = (wall_head, wall_faces)
    out["cavity_shade"] = depth_shade(wall, shape)
    out["cavity_jaw"] = jaw_share(rim_sides(rim_local, np.asarray(upper_lower)), rings)
    out.update(frame=frame, shape=shape, hinge=hinge(frame, features), layout=lay)
    return out
