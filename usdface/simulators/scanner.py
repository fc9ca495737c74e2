"""A simulated cylindrical laser range scanner (like the Cyberware head scanners of the paper's time).

The scanner turns about the vertical axis ``x = axis[0], z = axis[1]``. At each
of ``n_angles`` angles a laser on a circle of ``radius_mm`` casts a vertical fan
of ``n_heights`` horizontal rays towards the axis; the range of a sample is the
first hit. A triangulation camera offset vertically from the laser
(``camera_offsets_mm``) must see the lit point, so samples drop out in concave
places (under the nose, nostrils, eye corners, ear folds); samples also drop out
where the laser or the camera meets the surface at a grazing angle. Then:
Gaussian range noise along the ray, a few holes (blobs of missing samples),
stray fragments (anything in the scene that is not the subject: a hair clump
over the scalp) and a few outliers (samples moved far along their ray).

The range grid is triangulated between neighbouring valid samples whose ranges
differ by less than ``max_range_jump_mm`` (wrapping around in angle). Each
vertex has a normal (from the triangulated grid) and a view direction (unit
vector from the point towards the laser). All of it is vectorised: one Embree
call per ray set, no Python loop over rays or points.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError
from usdface.geometry.query import RayCaster, vertex_normals

#: Point labels in :class:`RangeScan`.
SURFACE, FRAGMENT, OUTLIER = 0, 1, 2
#: Scene part ids: the subject's skin and eyes are the truth; other parts are fragments.
PART_SKIN, PART_EYE, PART_HAIR = 0, 1, 2


@dataclass
class RangeScan:
    """A triangulated range scan.

    Attributes
    ----------
    points : (P, 3) float array, millimetres
    faces : (T, 3) int array
        Triangles of the range grid, oriented towards the scanner.
    normals : (P, 3) float array
        Unit vertex normals from the triangulated grid (the view direction for isolated points).
    view_dirs : (P, 3) float array
        Unit vectors from each point towards the laser that lit it.
    labels : (P,) int8 array
        ``SURFACE`` (on the subject), ``FRAGMENT`` (stray geometry) or ``OUTLIER``.
    parts : (P,) int8 array
        Scene part hit (``PART_SKIN``, ``PART_EYE``, ``PART_HAIR``).
    grid : (n_angles, n_heights) int array
        Point index of each grid sample, -1 where it dropped out.
    cos_incidence : (P,) float array
        Cosine between the true surface normal and the laser ray.
    summary : dict
        Counts and fractions.
    parameters : dict
        The scanner parameters.
    """

    points: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    view_dirs: np.ndarray
    labels: np.ndarray
    parts: np.ndarray
    grid: np.ndarray
    cos_incidence: np.ndarray
    summary: dict = field(default_factory=dict)
    parameters: dict = field(default_factory=dict)


class _Scene:
    """One Embree scene of concatenated triangle meshes with a part id per triangle."""

    def __init__(self, V, F, part):
        self.V = np.ascontiguousarray(V, np.float64)
        self.F = np.ascontiguousarray(F, np.int64)
        self.part = np.asarray(part, np.int8)
        n = np.cross(self.V[self.F[:, 1]] - self.V[self.F[:, 0]], self.V[self.F[:, 2]] - self.V[self.F[:, 0]])
        self.normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.caster = RayCaster(self.V, self.F)

    def first_hit(self, origins, dirs):
        """(distance, triangle) of the first hit of each ray; inf / -1 for misses."""
        t, prim, _ = self.caster.intersect(origins, dirs)
        return t, prim


def _range_grid(scene, origin, d, cameras, shape, wrap, rng, *, noise_mm, min_cos, min_camera_cos, n_holes,
                hole_radius_mm, hole_region, n_outliers, outlier_mm, max_range_jump_mm, truth_parts):
    """Cast one grid of rays (``shape``, rows wrapping when ``wrap``), keep the samples the cameras
    see, add holes, noise and outliers, and triangulate the grid. Returns a RangeScan without parameters."""
    # over 80 lines, kept whole: one ray grid's steps (hits, the cameras' visibility, holes, noise, outliers,
    # the triangulation) index the same grid arrays in turn
    t, tri = scene.first_hit(origin, d)
    hit = tri >= 0
    tri_safe = np.maximum(tri, 0)
    p = origin + np.where(hit, t, 0.0)[:, None] * d
    n = scene.normals[tri_safe]
    cos_l = -(n * d).sum(1)
    valid = hit & (cos_l >= min_cos)
    n_hit = int(hit.sum())
    n_grazing = int((hit & (cos_l < min_cos)).sum())

    # the triangulation cameras: is the lit point visible and not grazing?
    seen = np.zeros(len(p), bool)
    for cam in cameras:
        v = p - cam
        dist = np.linalg.norm(v, axis=1)
        v = v / np.maximum(dist, 1e-12)[:, None]
        tc, _ = scene.first_hit(cam[valid], v[valid])
        ok = np.zeros(len(p), bool)
        ok[valid] = tc >= dist[valid] - 0.05
        cos_c = -(n * v).sum(1)
        seen |= ok & (cos_c >= min_camera_cos)
    n_occluded = int((valid & ~seen).sum())
    valid &= seen

    # holes: blobs of missing samples around random valid samples (a loop over the few holes)
    from scipy.spatial import cKDTree

    n_in_holes = 0
    cand = np.flatnonzero(valid)
    if hole_region is not None and len(cand):
        cand = cand[np.asarray(hole_region(p[cand]), bool)]
    if n_holes > 0 and len(cand):
        idx_valid = np.flatnonzero(valid)
        tree = cKDTree(p[idx_valid])
        centres = rng.choice(cand, size=min(n_holes, len(cand)), replace=False)
        radii = rng.uniform(hole_radius_mm[0], hole_radius_mm[1], size=len(centres))
        drop = np.concatenate([np.asarray(tree.query_ball_point(p[c], r), np.int64).ravel()
                               for c, r in zip(centres, radii)] or [np.zeros(0, np.int64)])
        drop = idx_valid[np.unique(drop)]
        n_in_holes = int(len(drop))
        valid[drop] = False

    # range noise along the ray, outliers far along it
    noise = rng.normal(0.0, noise_mm, size=len(p)) if noise_mm > 0 else np.zeros(len(p))
    rng_t = np.where(valid, t, np.nan) + noise
    labels = np.where(np.isin(scene.part[tri_safe], truth_parts), SURFACE, FRAGMENT).astype(np.int8)
    idx_valid = np.flatnonzero(valid)
    n_out = min(n_outliers, len(idx_valid))
    out = rng.choice(idx_valid, size=n_out, replace=False) if n_out else np.zeros(0, np.int64)
    rng_t[out] += rng.choice([-1.0, 1.0], size=n_out) * rng.uniform(outlier_mm[0], outlier_mm[1], size=n_out)
    labels[out] = OUTLIER
    pts = origin + np.nan_to_num(rng_t)[:, None] * d

    # triangulate the range grid between neighbouring valid samples of similar range
    n_a, n_h = shape
    grid = np.full(len(p), -1, np.int64)
    grid[idx_valid] = np.arange(len(idx_valid))
    grid = grid.reshape(n_a, n_h)
    R = rng_t.reshape(n_a, n_h)
    i0 = np.arange(n_a) if wrap else np.arange(n_a - 1)
    i1 = (i0 + 1) % n_a
    a, b = grid[i0, :-1], grid[i1, :-1]
    c, e = grid[i1, 1:], grid[i0, 1:]
    ra, rb, rc, re = R[i0, :-1], R[i1, :-1], R[i1, 1:], R[i0, 1:]

    def keep(*rs):
        stack = np.stack(rs)
        finite = np.all(np.isfinite(stack), 0)
        spread = np.where(finite, np.nan_to_num(stack).max(0) - np.nan_to_num(stack).min(0), np.inf)
        return finite & (spread < max_range_jump_mm)

    k1, k2 = keep(ra, rb, rc), keep(ra, rc, re)
    faces = np.concatenate([np.stack([a[k1], b[k1], c[k1]], 1), np.stack([a[k2], c[k2], e[k2]], 1)])
    P = pts[idx_valid]
    view = -d[idx_valid]
    if len(faces):
        # orient the grid triangles towards the scanner; where the grid folds over (a surface seen
        # past the axis) flip single triangles
        fn = np.cross(P[faces[:, 1]] - P[faces[:, 0]], P[faces[:, 2]] - P[faces[:, 0]])
        away = (fn * view[faces].mean(1)).sum(1) < 0
        faces[away] = faces[away][:, ::-1]
    vn = vertex_normals(P, faces) if len(faces) else np.zeros_like(P)
    isolated = np.linalg.norm(vn, axis=1) < 1e-12
    vn[isolated] = view[isolated]
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)

    lab = labels[idx_valid]
    summary = dict(
        grid_samples=int(n_a * n_h), rays_hit=n_hit, points=int(len(P)), triangles=int(len(faces)),
        dropped_grazing=n_grazing, dropped_occluded=n_occluded, dropped_holes=n_in_holes,
        dropped_fraction=float(1.0 - len(P) / max(n_hit, 1)),
        fragment_points=int((lab == FRAGMENT).sum()), outliers=int((lab == OUTLIER).sum()),
        outlier_fraction=float((lab == OUTLIER).mean()) if len(lab) else 0.0,
    )
    return RangeScan(points=P, faces=faces, normals=vn, view_dirs=view, labels=lab,
                     parts=scene.part[tri_safe][idx_valid], grid=grid, cos_incidence=cos_l[idx_valid],
                     summary=summary)


def _check(noise_mm, shape):
    if not np.isfinite(noise_mm) or noise_mm < 0:
        raise UsdFaceError(f"scanner noise must be a non-negative number of millimetres, got {noise_mm}")
    if shape[0] < 3 or shape[1] < 2:
        raise UsdFaceError(f"the scanner grid needs at least 3 x 2 samples, got {shape[0]} x {shape[1]}")


def cylindrical_scan(V, F, parts, rng, *, noise_mm: float = 0.2, n_angles: int = 512, n_heights: int = 400,
                     radius_mm: float = 300.0, axis=(0.0, -55.0), y_range=None,
                     camera_offsets_mm=(90.0, -90.0), min_cos: float = 0.2, min_camera_cos: float = 0.1,
                     n_holes: int = 6, hole_radius_mm=(3.0, 7.0), hole_region=None,
                     n_outliers: int = 25, outlier_mm=(8.0, 40.0), max_range_jump_mm: float = 5.0,
                     truth_parts=(PART_SKIN, PART_EYE)) -> RangeScan:
    """Scan a scene of triangles with a cylindrical range scanner.

    Parameters
    ----------
    V : (N, 3) float array
        Scene vertices (millimetres, Y up).
    F : (M, 3) int array
        Scene triangles, oriented outwards.
    parts : (M,) int array
        Part id of each triangle; ``truth_parts`` are the subject, others are fragments.
    rng : numpy.random.Generator
    noise_mm : float
        Gaussian range noise (standard deviation along the ray).
    n_angles, n_heights : int
        Angular and vertical samples (the angle wraps around).
    radius_mm : float
        Radius of the laser's circle about the axis.
    axis : (x, z)
        Position of the vertical rotation axis (inside the head and the neck, so
        that every ray meets the near side first).
    y_range : (low, high), optional
        Heights of the lowest and highest rays; default: from 2 mm above the top of
        the scene down 335 mm (the head, the neck and the top of the shoulders).
    camera_offsets_mm : sequence of float
        Vertical offsets of the triangulation cameras from the laser; a sample is
        kept when any camera sees it. The default views the stripe from above and
        below, as the mirror pair of Cyberware's head scanners does.
    min_cos, min_camera_cos : float
        Smallest cosine of incidence of the laser / the camera view at the surface.
    n_holes : int
        Blobs of missing samples (radii ``hole_radius_mm``), centred on random
        samples (inside ``hole_region`` (P,3)->bool when given).
    n_outliers : int
        Samples moved by ``outlier_mm`` (uniform range, random sign) along their ray.
    max_range_jump_mm : float
        Neighbouring samples are joined only when their ranges differ less than this.

    Returns
    -------
    RangeScan
        ``grid`` is (n_angles, n_heights).
    """
    _check(noise_mm, (n_angles, n_heights))
    scene = _Scene(V, F, parts)
    if y_range is None:
        top = float(scene.V[:, 1].max()) + 2.0
        y_range = (top - 335.0, top)
    ax = np.array([axis[0], 0.0, axis[1]], float)
    theta = np.arange(n_angles) * (2 * np.pi / n_angles)
    heights = np.linspace(y_range[0], y_range[1], n_heights)
    T, H = np.meshgrid(theta, heights, indexing="ij")
    radial = np.stack([np.sin(T), np.zeros_like(T), np.cos(T)], -1).reshape(-1, 3)
    origin = ax + radius_mm * radial
    origin[:, 1] = H.ravel()
    cameras = [origin + np.array([0.0, off, 0.0]) for off in camera_offsets_mm]
    scan = _range_grid(scene, origin, -radial, cameras, (n_angles, n_heights), True, rng, noise_mm=noise_mm,
                       min_cos=min_cos, min_camera_cos=min_camera_cos, n_holes=n_holes,
                       hole_radius_mm=hole_radius_mm, hole_region=hole_region, n_outliers=n_outliers,
                       outlier_mm=outlier_mm, max_range_jump_mm=max_range_jump_mm, truth_parts=truth_parts)
    scan.parameters = dict(kind="cylindrical", noise_mm=float(noise_mm), n_angles=int(n_angles),
                           n_heights=int(n_heights), radius_mm=float(radius_mm), axis=[float(x) for x in axis],
                           y_range=[float(x) for x in y_range],
                           camera_offsets_mm=[float(x) for x in camera_offsets_mm], min_cos=float(min_cos),
                           min_camera_cos=float(min_camera_cos), n_holes=int(n_holes),
                           hole_radius_mm=[float(x) for x in hole_radius_mm], n_outliers=int(n_outliers),
                           outlier_mm=[float(x) for x in outlier_mm], max_range_jump_mm=float(max_range_jump_mm))
    return scan


def range_views(V, F, parts, rng, *, noise_mm: float = 0.2, views=((-50.0, 10.0), (0.0, -10.0), (50.0, 10.0)),
                target=(0.0, -30.0, -20.0), distance_mm: float = 600.0, fov_deg: float = 28.0,
                resolution=(320, 320), baseline_mm: float = 120.0, min_cos: float = 0.2,
                min_camera_cos: float = 0.1, n_holes: int = 2, hole_radius_mm=(3.0, 7.0), hole_region=None,
                n_outliers: int = 8, outlier_mm=(8.0, 40.0), max_range_jump_mm: float = 5.0,
                truth_parts=(PART_SKIN, PART_EYE)) -> RangeScan:
    """Scan a scene with several structured-light range views (the alternative to the cylindrical scanner).

    Each view is a projector on a sphere of ``distance_mm`` about ``target``
    (``views``: azimuth about +Y from +Z and elevation, in degrees) looking at
    the target through a ``resolution`` pixel grid over ``fov_deg``, with a camera
    ``baseline_mm`` to its right; the samples of all views are merged (each view
    triangulated on its own grid). Noise, drop-outs, holes and outliers as in
    :func:`cylindrical_scan` (holes and outliers per view).

    Returns
    -------
    RangeScan
        ``grid`` is (n_views, nu, nv) with indices into the merged points.
    """
    _check(noise_mm, resolution)
    scene = _Scene(V, F, parts)
    nu, nv = int(resolution[0]), int(resolution[1])
    c = np.asarray(target, float)
    half = np.tan(np.radians(fov_deg) / 2)
    u, v = np.meshgrid(np.linspace(-half, half, nu), np.linspace(half, -half, nv), indexing="ij")
    parts_out, grids, offset = [], [], 0
    for az, el in views:
        a, e = np.radians(az), np.radians(el)
        back = np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])
        eye = c + distance_mm * back
        fwd = -back
        right = np.cross(fwd, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        d = fwd + u.reshape(-1, 1) * right + v.reshape(-1, 1) * up
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        origin = np.broadcast_to(eye, d.shape).copy()
        s = _range_grid(scene, origin, d, [origin + baseline_mm * right], (nu, nv), False, rng, noise_mm=noise_mm,
                        min_cos=min_cos, min_camera_cos=min_camera_cos, n_holes=n_holes,
                        hole_radius_mm=hole_radius_mm, hole_region=hole_region, n_outliers=n_outliers,
                        outlier_mm=outlier_mm, max_range_jump_mm=max_range_jump_mm, truth_parts=truth_parts)
        parts_out.append(s)
        grids.append(np.where(s.grid >= 0, s.grid + offset, -1))
        offset += len(s.points)
    cat = lambda name: np.concatenate([getattr(s, name) for s in parts_out])
    faces = np.concatenate([s.faces + off for s, off in
                            zip(parts_out, np.cumsum([0] + [len(s.points) for s in parts_out[:-1]]))])
    summary = {k: sum(s.summary[k] for s in parts_out) for k in parts_out[0].summary
               if k not in ("dropped_fraction", "outlier_fraction")}
    summary["dropped_fraction"] = float(1.0 - summary["points"] / max(summary["rays_hit"], 1))
    labels = cat("labels")
    summary["outlier_fraction"] = float((labels == OUTLIER).mean()) if len(labels) else 0.0
    summary["views"] = len(parts_out)
    parameters = dict(kind="range_views", noise_mm=float(noise_mm), views=[[float(a), float(e)] for a, e in views],
                      target=[float(x) for x in target], distance_mm=float(distance_mm), fov_deg=float(fov_deg),
                      resolution=[nu, nv], baseline_mm=float(baseline_mm), min_cos=float(min_cos),
                      min_camera_cos=float(min_camera_cos), n_holes=int(n_holes),
                      hole_radius_mm=[float(x) for x in hole_radius_mm], n_outliers=int(n_outliers),
                      outlier_mm=[float(x) for x in outlier_mm], max_range_jump_mm=float(max_range_jump_mm))
    return RangeScan(points=cat("points"), faces=faces, normals=cat("normals"), view_dirs=cat("view_dirs"),
                     labels=labels, parts=cat("parts"), grid=np.stack(grids), cos_incidence=cat("cos_incidence"),
                     summary=summary, parameters=parameters)


# --------------------------------------------------------------------------- the subject's scene

def hair_clump(points, faces, features, rng, *, height_mm=(4.0, 10.0), size_mm=(45.0, 28.0)):
    """A stray fragment: a bumpy shell of 'hair' floating 4-10 mm over the scalp above the forehead.

    The scalp triangles inside an ellipse (``size_mm`` half-axes across and
    front to back) centred 60 mm above the glabella are copied and pushed out
    along the skin normal by a smooth random height.

    Returns
    -------
    (K, 3) float array, (L, 3) int array
    """
    from usdface.geometry.query import vertex_normals

    p = np.asarray(points, float)
    g = np.asarray(features["glabella"], float)
    # the scalp point on the midline 60 mm above the glabella (highest z there)
    midline = np.abs(p[:, 0]) < 3.0
    if not midline.any():
        raise UsdFaceError("cannot place the hair clump: no skin on the midline")
    # 60 mm above the glabella, or just below the top of the head on a smaller head
    height = min(g[1] + 60.0, p[midline, 1].max() - 5.0)
    band = midline & (np.abs(p[:, 1] - height) < 3.0)
    if not band.any():
        raise UsdFaceError("cannot place the hair clump: no scalp above the glabella")
    top = p[np.flatnonzero(band)[np.argmax(p[band, 2])]]
    top = top + np.array([rng.uniform(-15, 15), rng.uniform(0, 15), 0.0])
    cen = p[faces].mean(1)
    rel = cen - top
    q = (rel[:, 0] / size_mm[0]) ** 2 + ((rel[:, 1] ** 2 + rel[:, 2] ** 2) / size_mm[1] ** 2)
    sel = faces[(q < 1.0) & (cen[:, 1] > g[1] + 45.0)]
    used, inv = np.unique(sel, return_inverse=True)
    vn = vertex_normals(p, faces)[used]
    k = rng.normal(size=(6, 3)) / 12.0
    ph = rng.uniform(0, 2 * np.pi, size=6)
    bump = np.sin(p[used] @ k.T + ph).sum(1) / np.sqrt(6 / 2)
    h = np.clip(0.5 * (height_mm[0] + height_mm[1]) + 0.25 * (height_mm[1] - height_mm[0]) * bump,
                height_mm[0], height_mm[1])
    return p[used] + h[:, None] * vn, inv.reshape(-1, 3)


def subject_scene(subject, rng, hair: bool = True):
    """The scanner's scene: the subject's skin and eyeballs (the truth) and a hair clump (a fragment)."""
    V, F, parts = [subject.points], [subject.faces], [np.full(len(subject.faces), PART_SKIN)]
    off = len(subject.points)
    for side in ("right", "left"):
        e = subject.eyes[side]
        V.append(e["points"])
        F.append(e["faces"] + off)
        parts.append(np.full(len(e["faces"]), PART_EYE))
        off += len(e["points"])
    if hair:
        hv, hf = hair_clump(subject.points, subject.faces, subject.features, rng)
        V.append(hv)
        F.append(hf + off)
        parts.append(np.full(len(hf), PART_HAIR))
    return np.concatenate(V), np.concatenate(F), np.concatenate(parts)


SCANNERS = {"cylindrical": cylindrical_scan, "views": range_views}


def scan_subject(subject, rng, *, noise_mm: float = 0.2, hair: bool = True, scanner: str = "cylindrical",
                 **options) -> RangeScan:
    """Scan a :class:`usdface.simulators.subject.Subject` (``scanner``: ``"cylindrical"`` for
    :func:`cylindrical_scan`, ``"views"`` for :func:`range_views`); holes fall on the head.

    Raises
    ------
    UsdFaceError
        For an unknown scanner or scanner option.
    """
    import inspect

    if scanner not in SCANNERS:
        raise UsdFaceError(f"unknown scanner {scanner!r} (use one of {', '.join(SCANNERS)})")
    func = SCANNERS[scanner]
    known = set(inspect.signature(func).parameters) - {"V", "F", "parts", "rng"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise UsdFaceError(f"unknown {scanner} scanner option(s) {', '.join(unknown)} "
                           f"(known: {', '.join(sorted(known))})")
    V, F, parts = subject_scene(subject, rng, hair)
    g = np.asarray(subject.features["glabella"], float)
    options.setdefault("hole_region", lambda q: (q[:, 1] > g[1] - 150.0) & (q[:, 1] < g[1] + 60.0))
    return func(V, F, parts, rng, noise_mm=noise_mm, **options)


# --------------------------------------------------------------------------- PLY

def write_scan(scan: RangeScan, path) -> pathlib.Path:
    """Write a scan as binary PLY (points, normals, view directions, triangles), millimetres."""
    comments = (f"usdface simulated range scan ({scan.parameters.get('kind', 'unknown')} scanner)",
                "vx vy vz: unit vector from the point towards the scanner")
    try:
        from usdface.io.ply import write_ply as _io_write
    except ImportError:
        _io_write = None
    if _io_write is not None:
        _io_write(path, scan.points, faces=scan.faces, normals=scan.normals, view_dirs=scan.view_dirs,
                  binary=True, comments=comments, units="mm")
        return pathlib.Path(path)
    return _write_ply(path, scan.points, scan.faces, scan.normals, scan.view_dirs, comments + ("units mm",))


def _write_ply(path, points, faces, normals, view_dirs, comments=()):
    """Minimal binary little-endian PLY writer (used until ``usdface.io.ply`` exists)."""
    from usdface.files import atomic_path

    path = pathlib.Path(path)
    n = len(points)
    header = ["ply", "format binary_little_endian 1.0", *[f"comment {c}" for c in comments],
              f"element vertex {n}", "property float x", "property float y", "property float z",
              "property float nx", "property float ny", "property float nz",
              "property float vx", "property float vy", "property float vz",
              f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    vert = np.concatenate([points, normals, view_dirs], 1).astype("<f4")
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    farr = np.empty(len(faces), fdt)
    farr["n"] = 3
    farr["i"] = faces
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(("\n".join(header) + "\n").encode("ascii"))
            f.write(vert.tobytes())
            f.write(farr.tobytes())
    return path
