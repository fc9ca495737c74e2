"""The orbit surface: eyelids and the skin around one eye, made in code, and its warp onto the face.

The paper (Marschner et al. 2000, section 3.2) models each eye as an eyeball and an *orbit
surface* (the lids and the skin around them) in a modeller, warps the orbit and the face "according
to a weighting function defined on the orbit surface, so that the face and orbit are coincident
where they overlap", and stitches them. Here the orbit is built parametrically from the eye's pose
and the face's features around the eye:

* a structured grid in (column: angle around the palpebral opening, ring: angular distance from the
  lid margin), in the eye-local frame (origin at the globe's centre, optical axis +Z, Y up);
* the **lid margin** (ring 0) is a closed curve through the canthi (endocanthion, exocanthion) whose
  upper and lower arcs peak at palpebrale superius and inferius; it lies a tear-film gap outside the
  eyeball (globe and corneal cap), along rays from the globe's centre;
* the next rings round the margin over the lid's thickness and run back over the globe as a shell
  of that thickness; further out the model joins the face, looked up along rays from a point 25 mm
  behind the globe (from there the skin around the eye is a height field), and the grid ends a few
  millimetres beyond the **outer ellipsoid** of the cut; the ring just inside the **inner ellipsoid**
  is where the stitch cuts the orbit;
* per-vertex **warp weight** (0 near the eye, 1 from before the inner ellipsoid outward), **lid
  rotation weights** (upper, lower: at the margin proportional to its height above the canthal line,
  so that a rotation that closes the lid's apex brings every margin point to the line; falling to 0
  where the warp weight reaches 1) and the **taper** (0 at the margin, 1 from there outward).

Angles: an eye-local direction ``d`` is written in azimuthal-equidistant coordinates
``q = psi * (dx, dy) / |(dx, dy)|`` (radians; ``psi`` the angle from the optical axis), which stay
regular up to and past 90 degrees, where the canthi and the orbit's rim lie.

Anatomical constants (cited where they are defined) are in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from usdface.geometry.query import eyeball_distance_local, eyeball_radius  # the orbit's and the lids' one rule
from usdface.errors import UsdFaceError

#: Tear-film gap between the lid margin and the eyeball: the precorneal tear film is 3-10 um thick
#: (King-Smith et al. 2004) and the marginal tear strip ~0.2-0.3 mm high (Mainstone et al. 1996);
#: 0.2 mm keeps the margin visibly on the eye without touching it.
TEAR_GAP_MM = 0.2
#: Breadth of the lid margin between its posterior and anterior edges, ~2 mm (Wolff's Anatomy of the Eye
#: and Orbit, 8th ed., 1997, ch. 5): the lid's thickness at the margin.
LID_THICKNESS_MM = 2.0
#: How far the anterior edge's rounding reaches along the globe (a quarter ellipse of this run).
MARGIN_ROUND_MM = 0.8
#: Height of the tarsal plates, measured from the margin: upper ~10 mm, lower ~4-5 mm (Wolff 1997;
#: Bron, Tripathi & Tripathi 1997). The lid stays a shell on the globe over the tarsus before the
#: model starts to blend into the face.
TARSUS_UPPER_MM = 9.0
TARSUS_LOWER_MM = 4.0
#: The cut's ellipsoids, beyond the opening's extent in the eye frame (x: beyond the canthi, y: beyond
#: palpebrale superius/inferius, z: beyond the most anterior feature) and the band between them.
INNER_MARGIN_MM = (6.0, 12.0, 5.0)
BAND_MM = 1.5
#: The orbit's grid goes this far beyond the outer ellipsoid (more than a face edge at level 3, ~1.5 mm).
BEYOND_OUTER_MM = 3.0
#: The face is looked up along rays from this far behind the globe's centre on the optical axis.
PROJECTION_BACK_MM = 25.0
#: ... through points that rise off the lid shell by 1 mm per mm beyond this distance from the margin.
LOOKUP_RISE_FROM_MM = 2.0
#: The warp weight reaches 1 this far inside the inner ellipsoid, and ramps up over at least RAMP_MM.
INSIDE_INNER_MM = 1.5
RAMP_MM = 3.0

# Defaults of the eye model when a model object lacks a field (usdface.eyes.model.EyeModel has them):
# globe radius 12 mm (axial length ~24 mm), anterior cornea radius 7.8 mm, its centre ~5.3 mm in front
# of the globe's (Atchison & Smith, Optics of the Human Eye, 2000: Gullstrand/Le Grand schematic eyes).
_GLOBE_MM, _CORNEA_MM, _CORNEA_OFFSET_MM = 12.0, 7.8, 5.3


@dataclass
class Ellipsoid:
    """An ellipsoid ``{p : |diag(1/radii) axes^T (p - center)| <= 1}`` (head frame, mm).

    Attributes
    ----------
    center : (3,) float array
    axes : (3, 3) float array
        Columns: the unit semi-axis directions.
    radii : (3,) float array
        Semi-axis lengths.
    """

    center: np.ndarray
    axes: np.ndarray
    radii: np.ndarray

    def level(self, points):
        """``sum((axes^T (p - c) / radii)^2)`` for (N, 3) points: (N,) array, < 1 inside."""
        local = (np.asarray(points, np.float64) - self.center) @ self.axes
        return np.sum((local / self.radii) ** 2, axis=1)

    def radius_along(self, directions):
        """Distance from the centre to the surface along (N, 3) unit directions *in the axes' frame*."""
        return 1.0 / np.sqrt(np.sum((np.asarray(directions) / self.radii) ** 2, axis=1))


@dataclass
class Orbit:
    """One eye's orbit surface (lids and surrounding skin) as a structured triangle grid.

    Vertex ``column * n_rings + ring``; ring 0 is the lid margin (the palpebral opening's boundary),
    columns run counter-clockwise seen from the front starting at the exocanthion.

    Attributes
    ----------
    points : (N, 3) float64 array
        Head-frame positions, mm.
    faces : (M, 3) int64 array
        Triangles, outward (counter-clockwise seen from in front of the face).
    warp_weight : (N,) float64 in [0, 1]
        1: the vertex moves onto the face; 0: it keeps the model's shape (near the eye).
    lid_upper, lid_lower : (N,) float64 in [0, 1]
        Weights of the upper and lower lid rotations (about the eye's horizontal axis through the globe's centre).
    taper : (N,) float64 in [0, 1]
        1 away from the eye, tapering smoothly to 0 at the lid margins.
    margin_upper, margin_lower : (k,) int64 arrays
        Margin vertices of the upper and lower lid, from the exocanthion to the endocanthion (both included).
    grid_shape : (n_columns, n_rings)
    landmarks : dict of str to int
        Orbit vertices of ``endocanthion``, ``exocanthion``, ``palpebrale_superius``, ``palpebrale_inferius``.
    face_tri : (N,) int64, face_bary : (N, 3) float64
        Where each vertex meets the face along the ray from the globe's centre (triangle of the face mesh,
        barycentrics): carries UVs and primvars of the face onto the orbit. ``-1`` where the ray missed.
    inner, outer : Ellipsoid
        The cut's concentric ellipsoids (orbit kept inside ``inner``, face kept outside ``outer``).
    center, rotation : (3,), (3, 3)
        The eye's pose (eye-local to head: ``p = rotation @ q + center``).
    side : str
        ``"left"`` or ``"right"`` (the subject's).
    uv : (N, 2) float64 array or None
        Filled by the stitch (the face's chart).
    """

    points: np.ndarray
    faces: np.ndarray
    warp_weight: np.ndarray
    lid_upper: np.ndarray
    lid_lower: np.ndarray
    taper: np.ndarray
    margin_upper: np.ndarray
    margin_lower: np.ndarray
    grid_shape: tuple
    landmarks: dict
    face_tri: np.ndarray
    face_bary: np.ndarray
    inner: Ellipsoid
    outer: Ellipsoid
    center: np.ndarray
    rotation: np.ndarray
    side: str
    eye_radius: np.ndarray = field(default=None)
    uv: np.ndarray | None = None

    @property
    def margin(self):
        """(n_columns,) int64: the margin loop (ring 0), in column order."""
        n_cols, n_rings = self.grid_shape
        return np.arange(n_cols) * n_rings


SUFFIX = {"left": "_l", "right": "_r"}


def _model_sizes(pose, model):
    globe = float(getattr(pose, "radius", None) or getattr(model, "globe_radius", _GLOBE_MM))
    s = globe / float(getattr(model, "globe_radius", _GLOBE_MM))
    return (globe, s * float(getattr(model, "cornea_radius", _CORNEA_MM)),
            s * float(getattr(model, "cornea_offset", _CORNEA_OFFSET_MM)))


def eyeball_distance(points, pose, model=None):
    """Euclidean signed distance (mm) from head-frame points (N, 3) to an eyeball (globe and cornea union).

    Negative inside. The distance to a union of two balls is the smaller of the two distances.
    """
    local = (np.asarray(points, np.float64) - pose.center) @ np.asarray(pose.rotation)
    return eyeball_distance_local(local, *_model_sizes(pose, model))


def to_azimuthal(local):
    """Azimuthal-equidistant coordinates (N, 2) (radians) of eye-local points or directions (N, 3)."""
    local = np.asarray(local, np.float64)
    rxy = np.hypot(local[:, 0], local[:, 1])
    psi = np.arctan2(rxy, local[:, 2])
    safe = np.where(rxy > 0, rxy, 1.0)
    return np.where(rxy[:, None] > 0, local[:, :2] * (psi / safe)[:, None], 0.0)


def from_azimuthal(q):
    """Unit eye-local directions (..., 3) of azimuthal-equidistant coordinates (..., 2)."""
    q = np.asarray(q, np.float64)
    psi = np.linalg.norm(q, axis=-1)
    safe = np.where(psi > 0, psi, 1.0)
    s = np.sin(psi) / safe
    return np.concatenate([q * s[..., None], np.cos(psi)[..., None]], axis=-1)


def _smoothstep(x0, x1, x):
    t = np.clip((x - x0) / np.maximum(x1 - x0, 1e-12), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def margin_curve(endo, exo, sup, inf, n=1024):
    """The lid margin in the azimuthal plane: upper and lower arcs through the canthi and palpebrale points.

    Each arc is ``v(t) = h * sin(pi t^a)`` over the canthal line (``t`` in [0, 1] from the endocanthion
    to the exocanthion, ``v`` perpendicular to it), with ``a = ln(1/2) / ln(t_p)`` so that its apex lies at
    the palpebrale point's ``t_p`` with height ``h``.

    Parameters
    ----------
    endo, exo, sup, inf : (2,) float arrays
        Azimuthal coordinates of endocanthion, exocanthion, palpebrale superius, palpebrale inferius.
    n : int
        Samples per arc.

    Returns
    -------
    upper, lower : (n, 2) float arrays (from the endocanthion to the exocanthion)
    frame : (origin (2,), e1 (2,), e2 (2,), length, h_upper, h_lower)
        The canthal line's frame (``e2`` points from the line towards palpebrale superius).
    """
    e1 = exo - endo
    length = float(np.linalg.norm(e1))
    e1 = e1 / length
    e2 = np.array([-e1[1], e1[0]])
    if np.dot(sup - endo, e2) < 0:
        e2 = -e2
    t = np.linspace(0.0, 1.0, n)
    arcs, heights = [], []
    for p in (sup, inf):  # two arcs
        tp = float(np.clip(np.dot(p - endo, e1) / length, 0.1, 0.9))
        h = float(np.dot(p - endo, e2))
        a = np.log(0.5) / np.log(tp)
        v = h * np.sin(np.pi * t ** a)
        arcs.append(endo + np.outer(t * length, e1) + np.outer(v, e2))
        heights.append(h)
    return arcs[0], arcs[1], (endo, e1, e2, length, heights[0], heights[1])


def orbit_ellipsoids(pose, local_features):
    """The cut's inner and outer ellipsoids: centred on the globe, axes along the eye frame.

    Semi-axes: the opening's extent in the eye frame (canthi in x, palpebrale points in y, the most
    anterior feature in z) plus :data:`INNER_MARGIN_MM`, at least the globe's radius plus 4 mm (so that
    no kept face vertex can be inside the eyeball); the outer adds :data:`BAND_MM`.

    Parameters
    ----------
    pose : EyePose-like (center, rotation, radius)
    local_features : (4, 3) float array
        Eye-local endocanthion, exocanthion, palpebrale superius, palpebrale inferius.
    """
    extent = np.abs(local_features).max(axis=0)
    extent[2] = max(float(local_features[:, 2].max()), 0.0)
    radius = float(getattr(pose, "radius", _GLOBE_MM))
    inner = np.maximum(extent + np.asarray(INNER_MARGIN_MM), radius + 4.0)
    axes = np.asarray(pose.rotation, np.float64)
    c = np.asarray(pose.center, np.float64)
    return Ellipsoid(c, axes, inner), Ellipsoid(c, axes, inner + BAND_MM)


def _last_inside(inside):
    """Per row of an (n, K) bool array: index after the last True (0 where none)."""
    K = inside.shape[1]
    any_ = inside.any(axis=1)
    last = K - 1 - np.argmax(inside[:, ::-1], axis=1)
    return np.where(any_, last + 1, 0)


class _FaceLookup:
    """The face looked up along rays from a point behind the globe (PROJECTION_BACK_MM on the optical axis)
    through the lid shell: seen from there the skin around the eye is a height field, while rays from the
    globe's centre graze the skin beside the nose and jump to far surfaces."""

    def __init__(self, caster, R, c, sizes, gap_mm):
        self.caster, self.R, self.c = caster, R, c
        self.globe, self.rc, self.oc = sizes
        self.gap_mm = gap_mm
        self.origin = np.array([0.0, 0.0, -PROJECTION_BACK_MM])

    def hits(self, shell_local):
        """Face points (..., 3) eye-local along rays from the origin through eye-local shell points (NaN where
        missed), and the face triangles hit."""
        R, eye_o = self.R, self.origin
        d = (shell_local - eye_o).reshape(-1, 3) @ R.T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t, tri, _ = self.caster.intersect(np.broadcast_to(R @ eye_o + self.c, d.shape), d)
        hit = eye_o + (d @ R) * np.where(np.isfinite(t), t, np.nan)[:, None]
        return hit.reshape(shell_local.shape), tri.reshape(shell_local.shape[:-1])

    def shell(self, dirs, sigma):
        """Points the face is looked up through: on the lid shell, rising off it away from the margin (so
        that, seen from the origin, they keep moving outward past the globe's silhouette); and the eyeball's
        radius along ``dirs``."""
        r = eyeball_radius(dirs.reshape(-1, 3), self.globe, self.rc, self.oc).reshape(dirs.shape[:-1])
        rise = np.maximum(sigma * self.globe - LOOKUP_RISE_FROM_MM, 0.0)
        return dirs * (r + self.gap_mm + LID_THICKNESS_MM + rise)[..., None], r


def _margin_columns(endo, exo, sup, inf, n_columns: int, side: str):
    """The lid margin's columns in the azimuthal plane: counter-clockwise about the opening's centre (seen from
    the front, x right and y up), from the exocanthion to the endocanthion and back, each canthus a column.
    Returns (margin points m2 (C, 2), outward directions out2 (C, 2), heights above the canthal line v (C,))."""
    upper, lower, (origin, e1, e2, length, h_up, h_low) = margin_curve(endo, exo, sup, inf)
    if not (h_up > 0 > h_low):
        raise UsdFaceError(f"the {side} eye's palpebrale superius and inferius are not on opposite sides of the "
                           "canthal line: the lids cross")
    centre2 = origin + e1 * length / 2 + e2 * (h_up + h_low) / 2

    def angle(p):
        d = np.atleast_2d(p) - centre2
        return np.arctan2(d[:, 1], d[:, 0])

    g_exo, g_endo = float(angle(exo)[0]), float(angle(endo)[0])
    half = n_columns // 2
    span1 = (g_endo - g_exo) % (2 * np.pi)
    k = np.arange(half) / half
    gamma = np.concatenate([g_exo + span1 * k, g_endo + (2 * np.pi - span1) * k])
    polygon = np.concatenate([upper, lower[::-1][1:-1]])  # closed: endo -> exo (upper), exo -> endo (lower)
    ang = angle(polygon)
    rho = np.linalg.norm(polygon - centre2, axis=1)
    rho_col = np.interp(gamma, ang, rho, period=2 * np.pi)
    rho_col[0] = np.linalg.norm(exo - centre2)
    rho_col[half] = np.linalg.norm(endo - centre2)
    out2 = np.stack([np.cos(gamma), np.sin(gamma)], axis=1)
    m2 = centre2 + out2 * rho_col[:, None]
    v_col = (m2 - origin) @ e2  # height of the margin above the canthal line (radians)
    v_col[[0, half]] = 0.0
    return m2, out2, v_col


def _ring_bounds(lookup, inner, outer, m2, out2, is_upper, side: str):
    """Per column, where the rings go (radians along the globe from the margin): the end of the margin's
    rounding, the lid shell's blend into the face (w0 -> w1), the inner cut and the grid's end beyond the
    outer ellipsoid, from dense samples along each column's outward ray of where the face leaves the inner
    and the outer ellipsoids."""
    globe, R, c = lookup.globe, lookup.R, lookup.c
    step = 0.25 / globe
    psi_m = np.linalg.norm(m2, axis=1)
    sigma_max = max(float(np.radians(115.0) - psi_m.min()), 50 * step)
    sig = np.arange(0.0, sigma_max, step)
    q = m2[:, None, :] + sig[None, :, None] * out2[:, None, :]
    hit, _ = lookup.hits(lookup.shell(from_azimuthal(q), np.broadcast_to(sig, q.shape[:-1]))[0])
    hit_head = hit.reshape(-1, 3) @ R.T + c
    missed = np.isnan(hit_head[:, 0]).reshape(hit.shape[:-1])
    in_inner = (inner.level(np.nan_to_num(hit_head, nan=1e9)) < 1.0).reshape(missed.shape) & ~missed
    in_outer = (outer.level(np.nan_to_num(hit_head, nan=1e9)) < 1.0).reshape(missed.shape) & ~missed
    # the inner crossing is the first; the outer crossing is the last (the face may come back inside)
    first_out = np.where((~in_inner).any(axis=1), np.argmin(in_inner, axis=1), len(sig) - 1)
    sig_in = sig[first_out]
    sig_out = sig[np.minimum(_last_inside(in_outer), len(sig) - 1)]
    if (sig_out >= sig[-1]).any() or (first_out == 0).any():
        raise UsdFaceError(f"the face around the {side} eye does not run from inside the cut's inner ellipsoid to "
                           f"outside its outer one within {np.degrees(sigma_max):.0f} degrees of the lid margin: "
                           "the eye does not fit the face")
    mm = 1.0 / globe  # one millimetre along the globe, in radians
    round_end = MARGIN_ROUND_MM * mm
    sig_end = sig_out + BEYOND_OUTER_MM * mm
    # the last ring kept by the inner cut sits just inside where the face leaves the inner ellipsoid
    # (where that is soon after the margin, at the medial canthus, the ramp is compressed)
    sig_cut = np.maximum(sig_in - step, round_end + 2 * step)
    sig_w1 = np.maximum(sig_cut - INSIDE_INNER_MM * mm, round_end + step)
    tarsus = np.where(is_upper, TARSUS_UPPER_MM, TARSUS_LOWER_MM) * mm
    sig_w0 = np.clip(np.minimum(tarsus, sig_w1 - RAMP_MM * mm), round_end, None)
    return {"round_end": round_end, "cut": sig_cut, "end": sig_end, "w0": sig_w0, "w1": sig_w1}


def _rings(bounds, n_columns: int, n_rings: int, globe: float):
    """Each grid point's run from the margin (radians, (C, N)) and height off the eyeball (mm): the margin's
    rounding (a quarter ellipse in (run along the globe, height)), then the lid shell evenly out to the cut
    ring (two thirds of the rest), then the band evenly to the grid's end."""
    mm = 1.0 / globe
    round_end, sig_cut, sig_end = bounds["round_end"], bounds["cut"], bounds["end"]
    n_round = 5
    n_in = (2 * (n_rings - n_round)) // 3
    phi = np.linspace(0.0, np.pi / 2, n_round)
    run = np.broadcast_to(MARGIN_ROUND_MM * (1.0 - np.cos(phi)) * mm, (n_columns, n_round))
    height = np.broadcast_to(LID_THICKNESS_MM * np.sin(phi), (n_columns, n_round))
    f_in = np.linspace(0.0, 1.0, n_in + 1)[1:]
    f_out = np.linspace(0.0, 1.0, n_rings - n_round - n_in + 1)[1:]
    shell = np.concatenate([round_end + np.outer(sig_cut - round_end, f_in),
                            sig_cut[:, None] + np.outer(sig_end - sig_cut, f_out)], axis=1)
    sigma = np.concatenate([run, shell], axis=1)  # (n_columns, n_rings)
    h = np.concatenate([height, np.full(shell.shape, LID_THICKNESS_MM)], axis=1)
    return sigma, h


def _grid(points, n_columns: int, n_rings: int, c, is_upper):
    """The grid's triangles (two per quad, oriented so that normals point away from the globe's centre ``c``)
    and the margin's upper and lower arcs as column indices, each ordered exo -> endo."""
    half = n_columns // 2
    jj, ii = np.meshgrid(np.arange(n_columns), np.arange(n_rings - 1), indexing="ij")
    a = jj * n_rings + ii
    b = ((jj + 1) % n_columns) * n_rings + ii
    faces = np.concatenate([np.stack([a, b + 1, b], -1).reshape(-1, 3),
                            np.stack([a, a + 1, b + 1], -1).reshape(-1, 3)])
    fn = np.cross(points[faces[:, 1]] - points[faces[:, 0]], points[faces[:, 2]] - points[faces[:, 0]])
    if np.sum(fn * (points[faces].mean(axis=1) - c)) < 0:
        faces = faces[:, ::-1]
    cols = np.arange(n_columns)
    up_cols = np.concatenate([[0], cols[is_upper], [half]])
    low_cols = np.concatenate([[0], cols[~is_upper & (cols != 0) & (cols != half)], [half]])
    if up_cols[1] > half:  # the upper arc runs from the end of the cycle: order it exo -> endo
        up_cols = np.concatenate([[0], cols[is_upper][::-1], [half]])
    else:
        low_cols = np.concatenate([[0], cols[~is_upper & (cols != 0) & (cols != half)][::-1], [half]])
    return faces, up_cols, low_cols


def orbit_surface(pose, model, face_points, face_faces, features, side, n_columns=96, n_rings=36,
                  gap_mm=TEAR_GAP_MM):
    """Build one eye's orbit surface from its pose and the face's features around it.

    Parameters
    ----------
    pose : EyePose-like
        ``center`` (3,), ``rotation`` (3, 3) (columns: eye-local X, Y, Z in the head frame), ``radius``.
    model : EyeModel-like or None
        ``globe_radius``, ``cornea_radius``, ``cornea_offset`` (mm).
    face_points : (V, 3) float array
        The face's render mesh (head frame, mm).
    face_faces : (F, 3) int array
    features : dict of str to (3,) float array
        Feature positions; needs ``endocanthion``, ``exocanthion``, ``palpebrale_superius``,
        ``palpebrale_inferius`` with the side's suffix (``_l``/``_r``).
    side : {"left", "right"}
    n_columns : int
        Columns around the opening (even: the canthi are columns 0 and ``n_columns / 2``).
    n_rings : int
        Rings from the margin outward (the first five round the margin).
    gap_mm : float
        Tear-film gap between the margin and the eyeball.

    Returns
    -------
    Orbit
    """
    from usdface.geometry.query import RayCaster

    if n_columns % 2 or n_columns < 8 or n_rings < 10:
        raise ValueError("n_columns must be even and >= 8, n_rings >= 10")
    suffix = SUFFIX[side]
    names = [f"{n}{suffix}" for n in ("endocanthion", "exocanthion", "palpebrale_superius", "palpebrale_inferius")]
    missing = [n for n in names if n not in features]
    if missing:
        raise UsdFaceError(f"the face lacks the features {', '.join(missing)} that place the {side} eye's lids")
    R = np.asarray(pose.rotation, np.float64)
    c = np.asarray(pose.center, np.float64)
    globe, rc, oc = _model_sizes(pose, model)
    local_f = (np.array([features[n] for n in names], np.float64) - c) @ R
    endo, exo, sup, inf = to_azimuthal(local_f)
    if np.linalg.norm(exo - endo) < np.radians(10.0):
        raise UsdFaceError(f"the {side} eye's canthi are {np.degrees(np.linalg.norm(exo - endo)):.1f} degrees apart "
                           "seen from the eyeball's centre: the eye does not fit between them")
    m2, out2, v_col = _margin_columns(endo, exo, sup, inf, n_columns, side)
    is_upper = v_col > 0
    caster = RayCaster(face_points, face_faces)
    lookup = _FaceLookup(caster, R, c, (globe, rc, oc), gap_mm)
    inner, outer = orbit_ellipsoids(pose, local_f)
    bounds = _ring_bounds(lookup, inner, outer, m2, out2, is_upper, side)
    sigma, h = _rings(bounds, n_columns, n_rings, globe)
    dirs = from_azimuthal(m2[:, None, :] + sigma[..., None] * out2[:, None, :])
    shell_full, r_eye = lookup.shell(dirs, sigma)
    hit, tri = lookup.hits(shell_full)
    blend = _smoothstep(bounds["w0"][:, None], bounds["w1"][:, None], sigma)
    model = dirs * (r_eye + gap_mm + h)[..., None]
    ok = ~np.isnan(hit[..., 0])
    local = np.where(ok[..., None], (1 - blend[..., None]) * model + blend[..., None] * np.nan_to_num(hit), model)
    rr = np.linalg.norm(local, axis=-1)
    floor = eyeball_radius((local / rr[..., None]).reshape(-1, 3), globe, rc, oc).reshape(rr.shape) + gap_mm
    local = local * np.maximum(1.0, floor / rr)[..., None]  # never inside the eyeball
    points = local.reshape(-1, 3) @ R.T + c
    r_eye = floor - gap_mm

    # Weights. Lid rotation at the margin: height above the canthal line over the apex's height.
    mu_up = np.clip(v_col / v_col.max(), 0.0, 1.0)
    mu_low = np.clip(v_col / v_col.min(), 0.0, 1.0)
    fall = 1.0 - blend  # the lids turn the lid shell, not the face it blends into
    faces, up_cols, low_cols = _grid(points, n_columns, n_rings, c, is_upper)
    landmarks = {"exocanthion": 0, "endocanthion": n_columns // 2 * n_rings,
                 "palpebrale_superius": int(np.argmax(v_col)) * n_rings,
                 "palpebrale_inferius": int(np.argmin(v_col)) * n_rings}
    orbit = Orbit(points=points, faces=faces.astype(np.int64), warp_weight=blend.ravel(),
                  lid_upper=(mu_up[:, None] * fall).ravel(), lid_lower=(mu_low[:, None] * fall).ravel(),
                  taper=_smoothstep(0.0, bounds["w1"][:, None], sigma).ravel(), margin_upper=up_cols * n_rings,
                  margin_lower=low_cols * n_rings, grid_shape=(n_columns, n_rings), landmarks=landmarks,
                  face_tri=tri.ravel().astype(np.int64), face_bary=np.zeros((len(points), 3)), inner=inner,
                  outer=outer, center=c, rotation=R, side=side, eye_radius=r_eye.ravel() + gap_mm)
    return correspond(orbit, face_points, face_faces, caster)


def projection_origin(orbit):
    """(3,) head-frame point behind the globe from which the face is looked up (see :func:`orbit_surface`)."""
    return orbit.center - PROJECTION_BACK_MM * orbit.rotation[:, 2]


def correspond(orbit, face_points, face_faces, caster=None):
    """The orbit with ``face_tri``/``face_bary`` set: where the ray from :func:`projection_origin` through
    each vertex meets the face (first hit). Rays from one centre keep the grid's order on the face, so UVs
    carried this way do not fold; on the band, where the orbit lies on the face, the hit is the vertex.
    """
    from usdface.geometry.query import RayCaster, barycentric

    caster = caster or RayCaster(face_points, face_faces)
    o = projection_origin(orbit)
    d = orbit.points - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, tri, _ = caster.intersect(np.broadcast_to(o, d.shape), d)
    hit = tri >= 0
    fp = np.asarray(face_points, np.float64)
    ff = np.asarray(face_faces, np.int64)
    p = o + d * np.where(hit, t, 0.0)[:, None]
    k = np.maximum(tri, 0)
    bary = barycentric(p, fp[ff[k, 0]], fp[ff[k, 1]], fp[ff[k, 2]])
    bary = np.clip(bary, 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    return replace(orbit, face_tri=np.where(hit, tri, -1), face_bary=np.where(hit[:, None], bary, 0.0))


def warp(orbit, face_points, face_faces):
    """Warp the orbit onto the face by its weights (the paper's section 3.2).

    ``p' = (1 - w) p + w closest(p)``: vertices of weight 1 move onto the face surface (its closest points),
    those of weight 0 keep the model's shape; no vertex is left inside the eyeball (those that would be
    move out along the ray from the globe's centre to the tear-film gap). The correspondence on the face
    (``face_tri``, ``face_bary``, from the model) is kept.

    Parameters
    ----------
    orbit : Orbit
    face_points : (V, 3) float array
    face_faces : (F, 3) int array

    Returns
    -------
    Orbit (a new one; the input is not changed)
    """
    from usdface.geometry.query import closest_points

    w = orbit.warp_weight[:, None]
    moving = np.flatnonzero(orbit.warp_weight > 0)
    points = orbit.points.copy()
    if len(moving):
        _, _, _, cp = closest_points(orbit.points[moving], face_points, face_faces)
        points[moving] = (1 - w[moving]) * orbit.points[moving] + w[moving] * cp
    d = points - orbit.center
    r = np.linalg.norm(d, axis=1)
    inside = r < orbit.eye_radius - 1e-9  # (the margin sits at the gap exactly)
    points[inside] = orbit.center + d[inside] * (orbit.eye_radius[inside] / r[inside])[:, None]
    # The correspondence stays the model's (rays through the unwarped grid keep its order on the face, so
    # UVs carried through it do not fold); where the weight is 1 the model lies on the face and the warped
    # vertex is its own correspondence.
    return replace(orbit, points=points)


def warp_face(face_points, orbit):
    """The face's side of the warp: face vertices in the overlap band (inside the outer ellipsoid, outside the
    inner) move onto the warped orbit surface (closest points). Returns (V, 3) new face points.

    Only vertices that the cut removes move (the stitch keeps the face outside the outer ellipsoid), so the
    stitched skin keeps the face's points exactly; this makes the two meshes coincident in the overlap,
    which the tests measure.
    """
    from usdface.geometry.query import closest_points

    p = np.array(face_points, np.float64)
    band = np.flatnonzero((orbit.outer.level(p) < 1.0) & (orbit.inner.level(p) >= 1.0))
    if len(band):
        p[band] = closest_points(p[band], orbit.points, orbit.faces)[3]
    return p
