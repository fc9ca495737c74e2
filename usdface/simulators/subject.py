"""A synthetic subject with ground truth: a MakeHuman head with a seeded identity, its scan and landmarks.

``make_subject(out_dir, seed, noise_mm)`` writes

* ``truth.usda``: the subject's exact surface at ``/Face/Skin/Mesh`` (the
  MakeHuman skin with the identity's targets applied, refined by two levels of
  Loop subdivision and then, over the face, by red-green splits of the edges
  longer than 1.4 mm with interpolating butterfly points), a per-vertex
  ``faceRegion`` primvar (1 where the base mesh covers the outer skin: forehead
  to below the chin, ear to ear; 0 elsewhere), the eyeballs at
  ``/Face/Eyes/{Right,Left}``, the true feature positions
  (``usdface:truth:featureNames/featurePoints`` on the mesh and in the provenance
  metrics) and in its provenance the seed and the target weights;
* ``scan.ply``: a simulated cylindrical range scan of it (:mod:`usdface.simulators.scanner`);
* ``landmarks.json``: the base mesh's features placed on the subject with a person's
  clicking error (about 1 mm, tangential to the surface).

Steps: :func:`identity_weights` (seeded target weights), :func:`subject_head`
(deformed, refined surface, eyes, face region, true features),
:func:`click_landmarks`, :func:`usdface.simulators.scanner.cylindrical_scan`, the writers.
"""

from __future__ import annotations

import functools
import json
import os
import pathlib
import time
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError
from usdface.geometry.query import closest_points, vertex_normals
from usdface.simulators import makehuman

#: Levels of Loop subdivision from the MakeHuman skin (about 4 mm edges on the face) to the truth.
TRUTH_LEVELS = 2

#: Opposite target suffixes: a modifier m in [-1, 1] puts |m| on the positive or negative target.
_PAIRS = {"incr": "decr", "out": "in", "up": "down", "forward": "backward", "convex": "concave",
          "uncompress": "compress"}

#: Standard deviation and bound of the modifiers per target category.
MODIFIER_SIGMA = {"head": 0.35, "nose": 0.4, "mouth": 0.3, "chin": 0.35, "cheek": 0.4, "eyes": 0.3,
                  "forehead": 0.35, "eyebrows": 0.35, "ears": 0.25}
MODIFIER_BOUND = 0.8
#: Single (unpaired) targets, e.g. head and ear shapes, get half the draw.
SINGLE_SCALE = 0.5
#: Left/right modifiers share a value; each side gets this much (relative) asymmetry.
ASYMMETRY = 0.15

#: Clicking error of the landmarks: Gaussian per tangent axis (mm), radially truncated.
CLICK_SIGMA_MM = 0.8
CLICK_MAX_MM = 2.0


# --------------------------------------------------------------------------- identity

#: Expression targets (the Face Units, ``faceunits/jawOpen``...) are never part of an identity.
EXPRESSION_CATEGORY = makehuman.EXPRESSION_CATEGORY

def _modifiers(names):
    """Group target names into modifiers: ``{key: {"pos": [...], "neg": [...], "single": [...]}}``.

    The key drops the side prefix (``l-``/``r-``) so both sides share one draw.
    """
    groups: dict[str, dict[str, list]] = {}
    present = set(names)
    for name in names:
        cat, stem = name.split("/", 1)
        if cat in ("macrodetails", EXPRESSION_CATEGORY):
            continue
        base, _, suffix = stem.rpartition("-")
        side = ""
        if stem[:2] in ("l-", "r-"):
            side, base = stem[0], base[2:]
        neg = {v: k for k, v in _PAIRS.items()}
        if suffix in _PAIRS and f"{cat}/{stem[:-len(suffix)]}{_PAIRS[suffix]}" in present:
            role, key = "pos", f"{cat}/{base}"
        elif suffix in neg and f"{cat}/{stem[:-len(suffix)]}{neg[suffix]}" in present:
            role, key = "neg", f"{cat}/{base}"
        else:
            role, key = "single", f"{cat}/{base}-{suffix}"
        groups.setdefault(key, {"pos": [], "neg": [], "single": []})[role].append((side, name))
    return groups


def identity_weights(seed: int, strength: float = 1.0, names=None) -> dict[str, float]:
    """Target weights of the subject drawn from ``seed``.

    Paired targets (``...-decr``/``...-incr`` and the like) get one modifier
    ``m ~ N(0, sigma_category)`` clipped to [-0.8, 0.8] (|m| on the ``incr`` or
    ``decr`` target), shared by the two sides with a 15 % asymmetry; single
    targets (head shapes, ear shapes, chin triangle) get ``max(0, m) / 2``. The
    macro targets mix gender ``g ~ U(0, 1)`` and ancestry ``r ~ Dirichlet(1, 1, 1)``
    as MakeHuman does (weight ``r_race * g`` on ``race-male-young``, ``r_race * (1 - g)``
    on ``race-female-young``), scaled by ``strength``.

    Parameters
    ----------
    seed : int
    strength : float
        Scale of every weight (0: the neutral MakeHuman head).
    names : sequence of str, optional
        Target names (default: those of the shipped head data).

    Returns
    -------
    dict of target name to float (only non-zero weights)
    """
    if names is None:
        names = makehuman.load_head().target_names
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
    w: dict[str, float] = {}
    g = rng.uniform(0.0, 1.0)
    races = rng.dirichlet(np.ones(3))
    for race, r in zip(("african", "asian", "caucasian"), races):
        for sex, s in (("female", 1.0 - g), ("male", g)):
            name = f"macrodetails/{race}-{sex}-young"
            if name in names:
                w[name] = float(strength * r * s)
    groups = _modifiers(names)
    for key in sorted(groups):
        grp = groups[key]
        sigma = MODIFIER_SIGMA.get(key.split("/")[0], 0.3)
        m = rng.normal(0.0, sigma)
        sides = {side for side, _ in grp["pos"] + grp["neg"] + grp["single"]}
        per_side = {side: float(np.clip(m * (1.0 + ASYMMETRY * rng.normal()) if side else m,
                                        -MODIFIER_BOUND, MODIFIER_BOUND)) for side in sorted(sides)}
        for side, name in grp["pos"]:
            if per_side[side] > 0:
                w[name] = strength * per_side[side]
        for side, name in grp["neg"]:
            if per_side[side] < 0:
                w[name] = -strength * per_side[side]
        for side, name in grp["single"]:
            if per_side[side] > 0:
                w[name] = strength * SINGLE_SCALE * per_side[side]
    return {k: float(v) for k, v in sorted(w.items()) if v != 0.0}


# --------------------------------------------------------------------------- surface

def split_long_edges(faces, n_vertices, marked):
    """One red-green refinement step of the marked edges, new points by the butterfly rule.

    Triangles with two marked edges get the third marked too (closure); then a
    triangle with three marked edges splits 1-to-4, one with a single marked
    edge is bisected. The new point of an interior edge ``ab`` with wings ``c, d``
    is Dyn's butterfly ``1/2 (a + b) + 1/8 (c + d) - 1/16 (e1 + e2 + e3 + e4)``
    (interpolating: old points stay, new ones land near the smooth surface);
    Loop's ``3/8, 3/8, 1/8, 1/8`` where an outer wing is missing, the midpoint on the boundary.

    Parameters
    ----------
    faces : (F, 3) int array
    n_vertices : int
    marked : (E,) bool array
        Edges (in the order of :func:`usdface.geometry.topology.edges`) to split.

    Returns
    -------
    faces : (F', 3) int64 array
    matrix : (V + S, V) scipy.sparse.csr_matrix
        New points ``= matrix @ points``; the old points keep their indices.
    """
    # over 80 lines, kept whole: one refinement loop over the same edge arrays
    import scipy.sparse as sp

    from usdface.geometry.topology import build_topology

    topo = build_topology(faces, n_vertices)
    f, fe = topo.faces, topo.face_edges
    marked = np.asarray(marked, bool).copy()
    while True:
        count = marked[fe].sum(1)
        more = fe[count == 2]
        if not len(more):
            break
        marked[more.ravel()] = True
    E = len(topo.edges)
    new_id = np.full(E, -1, np.int64)
    sel = np.flatnonzero(marked)
    new_id[sel] = n_vertices + np.arange(len(sel))
    # butterfly stencils from the half-edges: h = 3 face + k is faces[face, k] -> faces[face, k + 1]
    F = len(f)
    opp = f[np.arange(F)[:, None], (np.arange(3)[None, :] + 2) % 3].ravel()      # vertex opposite half-edge h
    twin = topo.twin
    h_of_edge = np.full(E, -1, np.int64)
    h_of_edge[fe.ravel()[::-1]] = np.arange(3 * F)[::-1]
    h1 = h_of_edge[sel]
    h2 = twin[h1]
    a, b = f.ravel()[h1], f[h1 // 3, (h1 % 3 + 1) % 3]
    c = opp[h1]
    interior = h2 >= 0
    d = np.where(interior, opp[np.maximum(h2, 0)], -1)

    def outer(h, step):
        t = twin[3 * (h // 3) + (h % 3 + step) % 3]
        return np.where(t >= 0, opp[np.maximum(t, 0)], -1)

    e1, e2 = outer(h1, 1), outer(h1, 2)
    h2s = np.maximum(h2, 0)
    e3, e4 = np.where(interior, outer(h2s, 1), -1), np.where(interior, outer(h2s, 2), -1)
    full = interior & (e1 >= 0) & (e2 >= 0) & (e3 >= 0) & (e4 >= 0)
    loopish = interior & ~full
    rows, cols, vals = [np.arange(n_vertices)], [np.arange(n_vertices)], [np.ones(n_vertices)]
    r = new_id[sel]
    for m, stencil in ((full, ((a, .5), (b, .5), (c, .125), (d, .125), (e1, -1 / 16), (e2, -1 / 16), (e3, -1 / 16),
                               (e4, -1 / 16))),
                       (loopish, ((a, .375), (b, .375), (c, .125), (d, .125))),
                       (~interior, ((a, .5), (b, .5)))):
        for v, w in stencil:
            rows.append(r[m])
            cols.append(v[m])
            vals.append(np.full(int(m.sum()), w))
    matrix = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(n_vertices + len(sel), n_vertices))
    count = marked[fe].sum(1)
    m = new_id[fe]
    out = [f[count == 0]]
    red = count == 3
    fr, mr = f[red], m[red]
    out += [np.stack([fr[:, 0], mr[:, 0], mr[:, 2]], 1), np.stack([mr[:, 0], fr[:, 1], mr[:, 1]], 1),
            np.stack([mr[:, 2], mr[:, 1], fr[:, 2]], 1), np.stack([mr[:, 0], mr[:, 1], mr[:, 2]], 1)]
    green = np.flatnonzero(count == 1)
    k = np.argmax(marked[fe[green]], axis=1)
    fa, fb, fc = f[green, k], f[green, (k + 1) % 3], f[green, (k + 2) % 3]
    mid = m[green, k]
    out += [np.stack([fa, mid, fc], 1), np.stack([mid, fb, fc], 1)]
    return np.concatenate(out), matrix


#: Truth refinement over the face: edges longer than this (on the neutral head) are split.
TRUTH_MAX_EDGE_MM = 1.4


@functools.lru_cache(maxsize=2)
def _loop_operator(levels: int = TRUTH_LEVELS):
    """Loop subdivision operator from the MakeHuman skin to level ``levels``, and that level's triangles."""
    from usdface.geometry import loop

    head = makehuman.load_head()
    lev = loop.subdivision_levels(head.faces, head.n_skin, np.zeros((0, 2), np.int64), levels)[-1]
    return lev.matrix.tocsr(), lev.faces


def refine_face(points, faces, region, max_edge_mm: float = TRUTH_MAX_EDGE_MM, rounds: int = 3):
    """Split the edges longer than ``max_edge_mm`` that touch the face region (up to ``rounds`` times).

    Parameters
    ----------
    points : (V, 3) float array
    faces : (F, 3) int array
    region : (V,) bool array
        Vertices of the face region; new vertices join it when a point of their stencil is in it.

    Returns
    -------
    points : (V', 3) float array, faces : (F', 3) int array, matrix : (V', V) sparse operator
    """
    import scipy.sparse as sp

    from usdface.geometry.topology import edges

    M = sp.identity(len(points), format="csr")
    p = np.asarray(points, float)
    region = np.asarray(region, bool)
    for _ in range(rounds):
        e, _ = edges(faces)
        length = np.linalg.norm(p[e[:, 0]] - p[e[:, 1]], axis=1)
        marked = (length > max_edge_mm) & (region[e[:, 0]] | region[e[:, 1]])
        if not marked.any():
            break
        faces, step = split_long_edges(faces, len(p), marked)
        M = (step @ M).tocsr()
        p = step @ p
        region = (abs(step) @ region.astype(float)) > 0
    return p, faces, M


def icosphere(subdivisions: int = 4):
    """Unit icosphere: (V, 3) points, (F, 3) outward triangles."""
    from usdface.geometry.topology import edges

    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(subdivisions):
        e, fe = edges(f)
        m = len(v) + fe
        v = np.concatenate([v, 0.5 * (v[e[:, 0]] + v[e[:, 1]])])
        f = np.concatenate([np.stack([f[:, 0], m[:, 0], m[:, 2]], 1), np.stack([m[:, 0], f[:, 1], m[:, 1]], 1),
                            np.stack([m[:, 2], m[:, 1], f[:, 2]], 1), np.stack([m[:, 0], m[:, 1], m[:, 2]], 1)])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def _embree_first_hit(V, F, origins, dirs):
    """First hits of rays on a triangle mesh: (distance (inf: miss), triangle id (-1: miss))."""
    from embreex import rtcore_scene as rtcs
    from embreex.mesh_construction import TriangleMesh

    scene = rtcs.EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.int32))
    res = scene.run(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(dirs, np.float32), output=1)
    prim = np.asarray(res["primID"]).astype(np.int64)
    hit = np.asarray(res["geomID"]) >= 0
    prim[~hit] = -1
    t = np.where(hit, np.asarray(res["tfar"], float), np.inf)
    return t, prim


@dataclass
class Subject:
    """A synthetic subject: exact surface, eyes, face region and true features.

    Attributes
    ----------
    seed : int
    weights : dict of str to float
        The MakeHuman target weights of the identity.
    control_points : (V, 3) float array
        The deformed MakeHuman skin (before refinement) and eyeball helpers.
    points : (N, 3) float array
        The truth skin (``/Face/Skin/Mesh``), millimetres.
    faces : (M, 3) int array
    face_region : (N,) float array
        1 on the face region, 0 elsewhere.
    eyes : dict ``"right"/"left"`` to dict(center, radius, points, faces)
    features : dict of str to (3,) float array
        True feature positions on ``points``/``faces``.
    feature_source : str
        Where the features' positions on the neutral head came from.
    truth_operator : (N, n_skin) scipy.sparse.csr_matrix
        The linear refinement from the MakeHuman skin to the truth skin:
        ``points == truth_operator @ control_points[:n_skin]`` (Loop subdivision, then the
        face's red-green splits; fixed for this subject, so any deformation of the
        control points, e.g. expression targets, maps to an exact truth surface).
    """

    seed: int
    weights: dict
    control_points: np.ndarray
    points: np.ndarray
    faces: np.ndarray
    face_region: np.ndarray
    eyes: dict
    features: dict
    feature_source: str = ""
    info: dict = field(default_factory=dict)
    truth_operator: object = None


def neutral_features():
    """The 29 features on the neutral MakeHuman head, base frame, and where they came from.

    Preferred: the limit positions of the base mesh's feature vertices
    (``usdface/resources/base.usda``); until that exists, the landmarks that
    ``scripts/derive/make_basemesh.py`` placed (``usdface/resources/makehuman/face_reference.npz``).
    """
    from usdface.geometry.basemesh import FEATURE_NAMES
    from usdface.usd import basemesh

    if basemesh.DEFAULT_PATH.is_file():
        try:
            from usdface.geometry import loop

            mesh = basemesh.load_base_mesh()
            limit = loop.limit_matrix(mesh.faces, len(mesh.points), mesh.sharp_edges) @ mesh.points
            feats = {name: limit[i] for name, i in mesh.features.items()}
            if set(FEATURE_NAMES) <= set(feats):
                return {n: feats[n] for n in FEATURE_NAMES}, "usdface/resources/base.usda (limit positions)"
        except UsdFaceError:
            pass
    ref = makehuman.FACE_REFERENCE_PATH
    if not ref.is_file():
        raise UsdFaceError("no base mesh features: neither usdface/resources/base.usda nor "
                           "usdface/resources/makehuman/face_reference.npz exists (run scripts/derive/make_basemesh.py)")
    d = np.load(ref)
    feats = dict(zip(map(str, d["landmark_names"]), d["landmarks"].astype(np.float64)))
    missing = set(FEATURE_NAMES) - set(feats)
    if missing:
        raise UsdFaceError(f"lacks the features {sorted(missing)}", ref)
    return {n: feats[n] for n in FEATURE_NAMES}, "usdface/resources/makehuman/face_reference.npz (landmarks)"


def outer_skin(points, faces, eyes=()):
    """Vertices on the outer skin: a ray along the normal, or (facing forwards) towards +Z, leaves the head.

    This excludes the mouth, nostril and orbit interiors (the eyeballs block the rays there).
    """
    p = np.asarray(points, float)
    n = vertex_normals(p, faces)
    V, F = [p], [faces]
    off = len(p)
    for e in eyes:
        V.append(e["points"])
        F.append(e["faces"] + off)
        off += len(e["points"])
    V, F = np.concatenate(V), np.concatenate(F)
    front = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    t, _ = _embree_first_hit(V, F, np.concatenate([p + 0.05 * n, p + 0.05 * front]), np.concatenate([n, front]))
    t1, t2 = t[: len(p)], t[len(p):]
    return np.isinf(t1) | (np.isinf(t2) & (n[:, 2] > 0.0))


def base_mesh_cover(points, max_distance_mm: float = 3.0, boundary_margin_mm: float = 3.0):
    """Points that the base mesh covers: within ``max_distance_mm`` of its limit surface (three
    levels of Loop subdivision, pushed to the limit), with the closest point at least
    ``boundary_margin_mm`` from its boundary. None when ``usdface/resources/base.usda`` is missing."""
    from scipy.spatial import cKDTree

    from usdface.geometry import loop
    from usdface.geometry.topology import build_topology
    from usdface.usd import basemesh

    if not basemesh.DEFAULT_PATH.is_file():
        return None
    try:
        m = basemesh.load_base_mesh()
        lev = loop.subdivision_levels(m.faces, len(m.points), m.sharp_edges, 3)[-1]
        P = loop.limit_matrix(lev.faces, lev.n_vertices, lev.sharp_edges) @ (lev.matrix @ m.points)
    except UsdFaceError:
        return None
    boundary = build_topology(lev.faces, lev.n_vertices).boundary_vertex
    d, _, _, c = closest_points(points, P, lev.faces)
    db, _ = cKDTree(P[boundary]).query(c)
    return (d < max_distance_mm) & (db > boundary_margin_mm)


def face_region(points, faces, features, eyes=(), use_base_mesh: bool = True):
    """Per-vertex face region of a head mesh (1 inside, 0 outside).

    Inside: on the outer skin (:func:`outer_skin`) and covered by the base mesh
    (:func:`base_mesh_cover`: forehead to below the chin, ear to ear). Without a
    base mesh: above the menton minus 3 mm and below the glabella plus 45 mm, in
    front of the ears (more than 8 mm in front of the gonia), above the jaw
    plane (gonia and menton) minus 3 mm, not under the chin.
    Decide it on the neutral head (the base mesh is fitted to that).
    """
    p = np.asarray(points, float)
    region = outer_skin(p, faces, eyes)
    cover = base_mesh_cover(p) if use_base_mesh else None
    if cover is not None:
        return (region & cover).astype(np.float32)
    n = vertex_normals(p, faces)
    f = features
    y, z = p[:, 1], p[:, 2]
    box = (y > f["menton"][1] - 3.0) & (y < f["glabella"][1] + 45.0)
    box &= z > 0.5 * (f["gonion_r"][2] + f["gonion_l"][2]) + 8.0
    box &= ~((n[:, 1] < -0.6) & (y < f["pogonion"][1]))
    box &= _above_jaw(p, f, -3.0)
    return (region & box).astype(np.float32)


def _above_jaw(p, f, offset_mm):
    """Points above the plane through the gonia and the menton (plus ``offset_mm`` along its upward normal)."""
    a, b, c = (np.asarray(f[k], float) for k in ("gonion_r", "gonion_l", "menton"))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n)
    if n[1] < 0:
        n = -n
    return (p - a) @ n > offset_mm


def transport(points_from, faces, points_to, features):
    """Carry named points from one pose of a mesh to another of the same topology (closest point, barycentrics)."""
    names = list(features)
    _, tri, bary, _ = closest_points(np.array([features[k] for k in names]), points_from, faces)
    q = np.einsum("ij,ijk->ik", bary, np.asarray(points_to)[faces[tri]])
    return dict(zip(names, q))


# The truth's eyes are anatomical, not MakeHuman's CG-sized helpers (14.95 mm radius): a schematic eye.
#: Globe radius (mm): axial length about 24 mm (Atchison & Smith 2000, "Optics of the Human Eye", ch. 5).
EYE_GLOBE_RADIUS_MM = 12.0
#: Anterior corneal radius (mm): 7.8 (Gullstrand's and Le Grand's schematic eyes; Atchison & Smith 2000).
EYE_CORNEA_RADIUS_MM = 7.8
#: Visible limbus diameter, white to white (mm): 11.71 +- 0.42 (Ruefer, Schroeder & Erb 2005, Cornea 24:259).
EYE_LIMBUS_DIAMETER_MM = 11.7
#: Distance from the globe's centre to the corneal sphere's centre (mm), such that the two spheres meet at the
#: limbus: sqrt(R^2 - (L/2)^2) - sqrt(r_c^2 - (L/2)^2) = 10.478 - 5.159 = 5.32.
EYE_CORNEA_OFFSET_MM = float(np.sqrt(EYE_GLOBE_RADIUS_MM ** 2 - (EYE_LIMBUS_DIAMETER_MM / 2) ** 2)
                             - np.sqrt(EYE_CORNEA_RADIUS_MM ** 2 - (EYE_LIMBUS_DIAMETER_MM / 2) ** 2))
#: Optical axis in the primary position: straight ahead, parallel to the head's sagittal plane (the face looks
#: down +Z in the base frame); the small angle between optical and visual axis (kappa) is neglected.
EYE_AXIS = np.array([0.0, 0.0, 1.0])


def schematic_eye_surface(center, axis, sphere, radius=EYE_GLOBE_RADIUS_MM, cornea_radius=EYE_CORNEA_RADIUS_MM,
                          cornea_offset=EYE_CORNEA_OFFSET_MM):
    """The outer surface of a schematic eye: the globe sphere with the corneal cap in front of it.

    Along each unit direction ``u`` of ``sphere`` (from the globe's centre) the surface lies at
    ``max(R, d cos t + sqrt(r_c^2 - d^2 sin^2 t))`` where ``t`` is the angle between ``u`` and the axis,
    ``d`` the cornea offset and ``r_c`` the corneal radius (the union of the two spheres is star-shaped
    about the globe's centre, which lies inside both).

    Parameters
    ----------
    center : (3,) float array, axis : (3,) unit float array
    sphere : ((N, 3) unit float array, (M, 3) int array)
        Directions and triangles of a unit sphere (e.g. :func:`icosphere`).

    Returns
    -------
    points : (N, 3) float array, normals : (N, 3) float array
    """
    u, axis = np.asarray(sphere[0], float), np.asarray(axis, float)
    cos = u @ axis
    sin2 = np.clip(1.0 - cos ** 2, 0.0, 1.0)
    t_cornea = cornea_offset * cos + np.sqrt(np.maximum(cornea_radius ** 2 - cornea_offset ** 2 * sin2, 0.0))
    on_cornea = t_cornea > radius
    t = np.where(on_cornea, t_cornea, radius)
    points = np.asarray(center, float) + t[:, None] * u
    cc = np.asarray(center, float) + cornea_offset * axis
    n = np.where(on_cornea[:, None], (points - cc) / cornea_radius, u)
    return points, n / np.linalg.norm(n, axis=1, keepdims=True)


def _eye(head_points, idx, sphere):
    """An anatomical eye placed from a MakeHuman eyeball helper, independently of the lids' features.

    The helper is a sphere of about 15 mm radius; the artist put its front where the cornea is. The
    schematic eye keeps that corneal apex (the point of the helper furthest along the primary axis)
    and sits behind it: globe centre = apex - (cornea offset + corneal radius) * axis, 13.1 mm, close
    to the 13.5 mm from the corneal apex to the centre of rotation (Fry & Hill 1962, Am J Optom 39:581).
    The centres keep the helpers' spacing (57-62 mm over the shipped identities: within the adult
    interpupillary distances of Dodgson 2004, Proc. SPIE 5291: mean about 63 mm, most adults 50-75 mm).
    """
    ev = head_points[idx]
    c = ev.mean(0)
    r = float(np.linalg.norm(ev - c, axis=1).mean())
    apex = c + r * EYE_AXIS
    center = apex - (EYE_CORNEA_OFFSET_MM + EYE_CORNEA_RADIUS_MM) * EYE_AXIS
    points, normals = schematic_eye_surface(center, EYE_AXIS, sphere)
    return dict(center=center, radius=EYE_GLOBE_RADIUS_MM, axis=EYE_AXIS.copy(), apex=apex,
                cornea_radius=EYE_CORNEA_RADIUS_MM, cornea_offset=EYE_CORNEA_OFFSET_MM,
                points=points, normals=normals, faces=sphere[1])


def subject_head(seed: int = 0, strength: float = 1.0, weights: dict | None = None) -> Subject:
    """The subject's head: identity from ``seed``, skin refined to the truth, eyes, face region, features.

    Heads drawn from a seed are cached (the last four); their arrays are read-only.

    Parameters
    ----------
    seed : int
    strength : float
        Scale of the identity's target weights (0: the neutral MakeHuman head).
    weights : dict, optional
        Explicit target weights (overrides ``seed``'s draw; not cached).
    """
    if weights is None:
        return _cached_head(int(seed), float(strength))
    return _build_head(int(seed), float(strength), dict(weights))


@functools.lru_cache(maxsize=4)
def _cached_head(seed: int, strength: float) -> Subject:
    s = _build_head(seed, strength, None)
    for arr in (s.control_points, s.points, s.faces, s.face_region, *s.features.values(),
                *(e[k] for e in s.eyes.values() for k in ("center", "axis", "apex", "points", "normals", "faces"))):
        arr.setflags(write=False)
    return s


def _build_head(seed: int, strength: float, weights: dict | None) -> Subject:
    from scipy.spatial import cKDTree

    head = makehuman.load_head()
    S, faces2 = _loop_operator()
    neutral = _neutral_level()
    w = identity_weights(seed, strength, head.target_names) if weights is None else dict(weights)
    ctrl = head.deform(w)
    # 1. the skin: Loop subdivision of the deformed MakeHuman skin, then long edges split over the face
    p2 = S @ ctrl[: head.n_skin]
    pts, faces, M = refine_face(p2, faces2, neutral["face_region"] > 0)
    # 2. the face region of the neutral head, carried to the new points (inside where all stencil points are)
    region = ((abs(M) @ (1.0 - neutral["face_region"])) == 0).astype(np.float32)
    # 3. the features ride on the Loop level (the neutral head's topology), then onto the refined skin
    feats0, source = neutral_features()
    feats2 = transport(neutral["points"], faces2, p2, feats0)
    q = np.array([feats2[k] for k in feats0])
    near = np.flatnonzero(cKDTree(q).query(pts[faces[:, 0]], distance_upper_bound=10.0)[0] < 10.0)
    _, _, _, q = closest_points(q, pts, faces[near])
    # 4. the eyeballs: anatomical schematic eyes behind the deformed helpers' corneal apices
    sphere = icosphere(4)
    eyes = {"right": _eye(ctrl, head.eye_r, sphere), "left": _eye(ctrl, head.eye_l, sphere)}
    return Subject(seed=int(seed), weights=w, control_points=ctrl, points=pts, faces=faces, face_region=region,
                   eyes=eyes, features=dict(zip(feats0, q)), feature_source=source,
                   truth_operator=(M @ S).tocsr())


@functools.lru_cache(maxsize=1)
def _neutral_level():
    """The neutral head at the Loop level: points and face region."""
    head = makehuman.load_head()
    S, faces = _loop_operator()
    p = S @ head.points[: head.n_skin]
    sphere = icosphere(4)
    eyes = [_eye(head.points, head.eye_r, sphere), _eye(head.points, head.eye_l, sphere)]
    feats0, _ = neutral_features()
    return {"points": p, "face_region": face_region(p, faces, feats0, eyes)}


# --------------------------------------------------------------------------- landmarks

def click_landmarks(rng, features, points, faces, sigma_mm: float = CLICK_SIGMA_MM, max_mm: float = CLICK_MAX_MM):
    """The features as a person would click them: a tangential Gaussian error, projected back onto the surface.

    The error is ``sigma_mm`` per tangent axis (mean distance about 1.25 sigma),
    truncated at ``max_mm``; the moved point is replaced by its closest point on the mesh.
    """
    names = list(features)
    p = np.array([features[k] for k in names], float)
    _, tri, _, _ = closest_points(p, points, faces)
    a, b, c = (points[faces[tri, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1 = np.cross(n, [0.0, 0.0, 1.0])
    bad = np.linalg.norm(t1, axis=1) < 1e-6
    t1[bad] = np.cross(n[bad], [1.0, 0.0, 0.0])
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    e = rng.normal(0.0, sigma_mm, size=(len(names), 2))
    r = np.linalg.norm(e, axis=1, keepdims=True)
    e *= np.minimum(1.0, max_mm / np.maximum(r, 1e-12))
    q = p + e[:, :1] * t1 + e[:, 1:] * t2
    _, _, _, q = closest_points(q, points, faces)
    return dict(zip(names, q))


# --------------------------------------------------------------------------- writers

def write_truth(subject: Subject, path, parameters: dict, metrics: dict | None = None) -> pathlib.Path:
    """Write the subject's exact surface (:func:`truth_stage`) as a usdface layer, atomically."""
    from usdface.usd import basemesh
    from usdface.usd import stage as usdstage

    stage, m = truth_stage(subject, metrics)
    params = dict(parameters)
    params["target_weights"] = {k: float(v) for k, v in subject.weights.items()}
    inputs = {"head_data": makehuman.DEFAULT_PATH}
    if subject.feature_source.startswith("usdface/resources/base.usda"):
        inputs["base_mesh"] = basemesh.DEFAULT_PATH
    usdstage.set_provenance(stage, "samples.subject", params, inputs, m)
    return usdstage.save_atomic(stage, path)


def truth_stage(subject: Subject, metrics: dict | None = None):
    """The subject's exact surface as an in-memory usdface stage (``/Face/Skin/Mesh``, ``/Face/Eyes/*``).

    Returns (pxr.Usd.Stage, metrics with the true feature points added).
    """
    from usdface.usd.truth import write_truth_stage

    stage = write_truth_stage(subject.points, subject.faces, subject.face_region, subject.features, subject.eyes)
    m = dict(metrics or {})
    m["features"] = {k: [float(x) for x in v] for k, v in subject.features.items()}
    return stage, m


def _atomic_write_text(path: pathlib.Path, text: str) -> None:
    from usdface.files import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_landmarks(path, points: dict, units: str = "mm") -> pathlib.Path:
    """``{"units": "mm", "points": {name: [x, y, z]}}``, written atomically (by ``usdface.io.landmarks``)."""
    try:
        from usdface.io.landmarks import write_landmarks as _io_write
    except ImportError:
        _io_write = None
    if _io_write is not None:
        _io_write(path, points, units=units)
        return pathlib.Path(path)
    path = pathlib.Path(path)
    doc = {"units": units, "points": {k: [round(float(x), 4) for x in v] for k, v in points.items()}}
    _atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    return path


# --------------------------------------------------------------------------- entry point

def make_subject(out_dir, seed: int = 0, noise_mm: float = 0.2, *, strength: float = 1.0,
                 click_sigma_mm: float = CLICK_SIGMA_MM, **scanner_options) -> dict:
    """Make a synthetic subject in ``out_dir``: ``truth.usda``, ``scan.ply``, ``landmarks.json``.

    Parameters
    ----------
    out_dir : path
        An existing or creatable folder.
    seed : int
        Identity, scan noise, holes, outliers and clicking errors all follow from it.
    noise_mm : float
        Standard deviation of the range noise (mm, along the scanner's rays).
    strength : float
        Scale of the identity (0: the neutral MakeHuman head).
    click_sigma_mm : float
        Clicking error per tangent axis.
    **scanner_options
        Passed to :func:`usdface.simulators.scanner.scan_subject`: ``scanner="cylindrical"``
        (default, :func:`~usdface.simulators.scanner.cylindrical_scan`: ``n_angles``,
        ``n_heights``, ``radius_mm``, ...) or ``scanner="views"``
        (:func:`~usdface.simulators.scanner.range_views`), ``hair=False`` for no hair clump.

    Raises
    ------
    UsdFaceError
        For a negative noise, strength or seed, an unknown scanner option, or an
        output folder that cannot be created or written.

    Returns
    -------
    dict with ``truth``, ``scan``, ``landmarks`` (paths) and ``summary`` (figures)
    """
    out = pathlib.Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsdFaceError(f"cannot create the output folder ({exc.strerror})", out) from None
    if not os.access(out, os.W_OK):
        raise UsdFaceError("the output folder is not writable", out)
    t0 = time.perf_counter()
    sim = simulate(seed, noise_mm, strength=strength, click_sigma_mm=click_sigma_mm, **scanner_options)
    from usdface.simulators import scanner

    paths = {}
    paths["scan"] = scanner.write_scan(sim["scan"], out / "scan.ply")
    paths["landmarks"] = write_landmarks(out / "landmarks.json", sim["landmarks"])
    summary = dict(sim["summary"], seconds=float(time.perf_counter() - t0))
    paths["truth"] = write_truth(sim["subject"], out / "truth.usda", sim["parameters"], summary)
    return {**{k: pathlib.Path(v) for k, v in paths.items()}, "summary": summary}


def simulate(seed: int = 0, noise_mm: float = 0.2, *, strength: float = 1.0, click_sigma_mm: float = CLICK_SIGMA_MM,
             **scanner_options) -> dict:
    """A synthetic subject, its simulated range scan and clicked landmarks, in memory.

    Parameters are those of :func:`make_subject`. Returns a dict with ``subject``
    (:class:`Subject`), ``scan`` (:class:`usdface.simulators.scanner.RangeScan`), ``landmarks``
    (name -> (3,) clicked point), ``summary`` (figures) and ``parameters``.
    """
    from usdface.simulators import scanner

    if not np.isfinite(noise_mm) or noise_mm < 0:
        raise UsdFaceError(f"--noise must be a non-negative number of millimetres, got {noise_mm}")
    if not np.isfinite(strength) or strength < 0:
        raise UsdFaceError(f"the identity strength must be non-negative, got {strength}")
    if click_sigma_mm < 0:
        raise UsdFaceError(f"the click error must be non-negative, got {click_sigma_mm}")
    try:
        seed = int(seed)
    except (TypeError, ValueError):
        raise UsdFaceError(f"--seed must be an integer, got {seed!r}") from None
    if seed < 0:
        raise UsdFaceError(f"--seed must be non-negative, got {seed}")
    subject = subject_head(seed, strength)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5CA7]))
    scan = scanner.scan_subject(subject, rng, noise_mm=noise_mm, **scanner_options)
    clicked = click_landmarks(np.random.default_rng(np.random.SeedSequence([seed, 0xC11C])), subject.features,
                              subject.points, subject.faces, sigma_mm=click_sigma_mm)
    err = np.array([np.linalg.norm(clicked[k] - subject.features[k]) for k in subject.features])
    summary = dict(scan.summary)
    summary.update(
        seed=seed, noise_mm=float(noise_mm), strength=float(strength),
        truth_vertices=int(len(subject.points)), truth_triangles=int(len(subject.faces)),
        face_region_vertices=int(subject.face_region.sum()),
        landmark_error_mean_mm=float(err.mean()), landmark_error_max_mm=float(err.max()),
        feature_source=subject.feature_source,
    )
    parameters = dict(seed=seed, noise_mm=float(noise_mm), strength=float(strength),
                      click_sigma_mm=float(click_sigma_mm), truth_levels=TRUTH_LEVELS,
                      scanner=scan.parameters, feature_source=subject.feature_source,
                      head_data="usdface/resources/subject/head.npz")
    return {"subject": subject, "scan": scan, "landmarks": clicked, "summary": summary, "parameters": parameters}
