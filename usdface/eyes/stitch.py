"""Cut the face and the orbit surfaces with a pair of concentric ellipsoids and stitch them into one mesh.

The paper (Marschner et al. 2000, section 3.2): the warped meshes are "cut with a pair of concentric
ellipsoids and stitched together into a single mesh". Per eye, the face loses every triangle with a
vertex inside the outer ellipsoid, the orbit every triangle with a vertex outside the inner one; the
band between the two boundary loops (both closed curves around the eye) is filled by zipping them
with an advancing front ordered by their angle about the eye's axis. The result is one manifold,
consistently oriented triangle mesh whose face vertices keep the face's points exactly, with the
face's UVs (orbit vertices get theirs in the face's chart through their correspondence on the face),
per-vertex primvars, remapped features and lip pairs, and the lid weights and taper.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from usdface.errors import UsdFaceError
from usdface.geometry.boundary import boundary_loops  # noqa: F401 (re-exported)
from usdface.geometry.query import vertex_normals

#: Per-vertex primvars that measure the skin's offset from the fitted surface: zero near the eye
#: (the orbit model is not displaced), the face's value where the orbit lies on the face.
ZERO_NEAR_EYE = ("displacement",)


def _outgoing_boundary_count(faces, n):
    half = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = half[:, 0] * n + half[:, 1]
    rev = half[:, 1] * n + half[:, 0]
    bnd = half[~np.isin(key, rev)]
    return np.bincount(bnd[:, 0], minlength=n)


def manifold_region(faces, keep, n_vertices, rounds=20):
    """Make a selection of triangles a manifold region: one connected piece without bow-tie vertices.

    Triangles at vertices where the selection's boundary touches itself (more than one outgoing boundary
    edge) are dropped until there are none (a few rounds: each round drops the fans of all such vertices
    at once); then only the largest edge-connected piece stays.

    Parameters
    ----------
    faces : (F, 3) int array
    keep : (F,) bool array
    n_vertices : int

    Returns
    -------
    (F,) bool array: the kept triangles
    """
    from usdface.geometry.topology import edges

    faces = np.asarray(faces, np.int64)
    keep = np.asarray(keep, bool).copy()
    n = int(n_vertices)
    for _ in range(rounds):  # rounds of whole-mesh passes, not a loop over vertices
        sel = faces[keep]
        bad = _outgoing_boundary_count(sel, n) > 1
        if not bad.any():
            break
        keep &= ~bad[faces].any(axis=1)
    else:
        raise UsdFaceError("the cut leaves bow-tie vertices after 20 rounds: the ellipsoids cross the mesh badly")
    idx = np.flatnonzero(keep)
    if not len(idx):
        return keep
    _, fe = edges(faces[idx])
    ne = int(fe.max()) + 1
    inc = sp.coo_matrix((np.ones(fe.size), (np.repeat(np.arange(len(idx)), 3), fe.ravel())), shape=(len(idx), ne))
    adj = inc @ inc.T
    _, lab = connected_components(adj, directed=False)
    biggest = np.argmax(np.bincount(lab))
    out = np.zeros(len(faces), bool)
    out[idx[lab == biggest]] = True
    return out


def _loop_angle(points, ellipsoid):
    """Angle of points about an ellipsoid's third axis, with x and y scaled by its semi-axes (radians)."""
    local = (points - ellipsoid.center) @ ellipsoid.axes
    return np.arctan2(local[:, 1] / ellipsoid.radii[1], local[:, 0] / ellipsoid.radii[0])


def _monotone_parameter(angle):
    """Unwrapped, non-decreasing parameter along a loop's angles, starting at 0; returns (params, turn)."""
    u = np.unwrap(angle)
    turn = u[-1] - u[0] + np.angle(np.exp(1j * (angle[0] - angle[-1])))
    return np.maximum.accumulate(u - u[0]), turn


def _max_angles(p):
    """(..., ) the largest interior angle (radians) of triangles ``p`` (..., 3, 3); pi for a degenerate one."""
    e = [p[..., (k + 1) % 3, :] - p[..., k, :] for k in range(3)]
    out = np.zeros(p.shape[:-2])
    for k in range(3):  # the angle at vertex k, between the edges to k + 1 and from k + 2
        u, v = e[k], -e[(k + 2) % 3]
        nu, nv = np.linalg.norm(u, axis=-1), np.linalg.norm(v, axis=-1)
        cos = (u * v).sum(axis=-1) / np.maximum(nu * nv, 1e-300)
        out = np.maximum(out, np.where((nu > 0) & (nv > 0), np.arccos(np.clip(cos, -1.0, 1.0)), np.pi))
    return out


def _zip_triangles(kind, outer_seq, inner_seq):
    """The band's triangles for an order of events (``kind`` (n + m,) bool, True where the inner loop advances)."""
    n, m = len(outer_seq), len(inner_seq)
    i = np.cumsum(~kind) - (~kind)  # outer position before each event
    j = np.cumsum(kind) - kind      # inner position before each event
    a, a1 = outer_seq[i % n], outer_seq[(i + 1) % n]
    b, b1 = inner_seq[j % m], inner_seq[(j + 1) % m]
    return np.where(kind[:, None], np.stack([b1, b, a], 1), np.stack([a, a1, b], 1)).astype(np.int64)


def _best_zip(outer_seq, inner_seq, points, normals, power: float = 16.0):
    """The band's order of events (``kind`` (n + m,) bool, True where the inner loop advances) that minimises the
    sum over its triangles of (largest angle / pi) ** ``power`` (close to the least largest angle, and then the
    least of the rest), none facing against ``normals`` (V, 3) (the meshes' vertex normals at the loops: a
    triangle faces their sum at its vertices, or it is never chosen). Dynamic programming over the grid of the
    two loops' positions (Fuchs, Kedem & Uselton 1977), one anti-diagonal at a time; both loops start at their
    first vertices (they face each other)."""
    n, m = len(outer_seq), len(inner_seq)
    i, j = np.meshgrid(np.arange(n + 1), np.arange(m + 1), indexing="ij")
    a, a1 = outer_seq[i % n], outer_seq[(i + 1) % n]
    b, b1 = inner_seq[j % m], inner_seq[(j + 1) % m]

    def cost(tri):  # (n + 1, m + 1, 3) vertex indices -> penalty
        p = points[tri]
        face = np.cross(p[..., 1, :] - p[..., 0, :], p[..., 2, :] - p[..., 0, :])
        facing = (face * normals[tri].sum(axis=-2)).sum(axis=-1) > 0
        return np.where(facing, (_max_angles(p) / np.pi) ** power, np.inf)

    c_out = cost(np.stack([a, a1, b], axis=-1))  # from (i, j) to (i + 1, j)
    c_in = cost(np.stack([b1, b, a], axis=-1))   # from (i, j) to (i, j + 1)
    total = np.full((n + 1, m + 1), np.inf)
    total[0, 0] = 0.0
    came_in = np.zeros((n + 1, m + 1), bool)
    for d in range(1, n + m + 1):  # the cells i + j = d from those at d - 1
        ii = np.arange(max(0, d - m), min(n, d) + 1)
        jj = d - ii
        from_out = np.where(ii > 0, total[np.maximum(ii - 1, 0), jj] + c_out[np.maximum(ii - 1, 0), jj], np.inf)
        from_in = np.where(jj > 0, total[ii, np.maximum(jj - 1, 0)] + c_in[ii, np.maximum(jj - 1, 0)], np.inf)
        came_in[ii, jj] = from_in < from_out
        total[ii, jj] = np.minimum(from_out, from_in)
    if not np.isfinite(total[n, m]):
        return None
    kind = np.zeros(n + m, bool)
    ci, cj = n, m
    for k in range(n + m - 1, -1, -1):  # back along the path: one step per event
        kind[k] = came_in[ci, cj]
        ci, cj = (ci, cj - 1) if kind[k] else (ci - 1, cj)
    return kind


def zip_loops(outer_seq, inner_seq, outer_param, inner_param, points=None, normals=None):
    """Triangulate the band between two closed loops by an advancing front: a merge of their parameters, or with
    ``points`` and ``normals`` the order of events with the smallest largest angles.

    Both loops run the same way (increasing parameter, counter-clockwise seen from the front);
    ``outer_seq`` is the face's hole, ``inner_seq`` the orbit's outer boundary; their first vertices face
    each other. The edges of both loops are taken in the order of their midpoints' parameters; each
    makes one triangle with the other loop's current vertex, so the band gets ``len(outer) + len(inner)``
    triangles, each band edge two of them. With ``points`` (V, 3) and ``normals`` (V, 3) (the meshes' vertex
    normals at the loops), the order of events is instead the one whose triangles have the smallest largest
    angles (:func:`_best_zip`: the merge by angle alone leaves slivers of 172-179.5 degrees where the loops'
    spacings differ), unless no order keeps every triangle facing the normals.

    Parameters
    ----------
    outer_seq : (n,) int array, inner_seq : (m,) int array
        Vertex indices in loop order.
    outer_param : (n,) float array, inner_param : (m,) float array
        Non-decreasing parameters in [0, 2 pi) from the loops' starts (the angle about the eye's axis).
    points, normals : (V, 3) float arrays, optional (both or neither)
        The vertices' positions and the meshes' vertex normals there (which way the band must face).

    Returns
    -------
    (n + m, 3) int64 triangles, oriented like the meshes whose boundaries the loops are (the outer
    loop's half-edges run against its order, the inner loop's with it).
    """
    n, m = len(outer_seq), len(inner_seq)
    two_pi = 2 * np.pi
    # each edge is keyed by its midpoint's parameter: its triangle's apex is the other loop's vertex
    # current at that point, the one facing the edge's middle
    nxt_o = np.append(outer_param[1:], two_pi + outer_param[0])
    nxt_i = np.append(inner_param[1:], two_pi + inner_param[0])
    keys = np.concatenate([(outer_param + nxt_o) / 2, (inner_param + nxt_i) / 2])
    kind = np.concatenate([np.zeros(n, bool), np.ones(m, bool)])  # True: the inner loop advances
    order = np.lexsort((kind, keys))
    kind = kind[order]
    if (points is None) != (normals is None):
        raise ValueError("zip_loops: give points and normals together")
    if points is not None:
        best = _best_zip(np.asarray(outer_seq), np.asarray(inner_seq), np.asarray(points, np.float64),
                         np.asarray(normals, np.float64))
        kind = kind if best is None else best
    return _zip_triangles(kind, np.asarray(outer_seq), np.asarray(inner_seq))


def _orbit_cut(orbit, inner):
    """Orbit triangles kept by the inner ellipsoid: the rings before the first ring that leaves it anywhere.

    Every triangle with a vertex outside the inner ellipsoid goes, and so do the rest of the rings beyond
    the first ring that leaves it, so that the orbit's outer boundary is a whole grid ring: a smooth loop
    that runs once around the eye (the zip needs its angle to increase along it).
    """
    n_cols, n_rings = orbit.grid_shape
    inside = (inner.level(orbit.points) < 1.0).reshape(n_cols, n_rings).all(axis=0)
    k = int(np.argmin(inside)) if not inside.all() else n_rings
    if k < 2:
        raise UsdFaceError(f"the {orbit.side} orbit's margin is not inside the inner ellipsoid of the cut")
    ring = np.arange(len(orbit.points)) % n_rings
    return (ring[orbit.faces] < k).all(axis=1)


def _monotone_hole(faces, keep, points, orbit, outer, rounds=30):
    """Widen the face's hole around an eye until its boundary runs monotonically around the eye's axis.

    The cut leaves a jagged hole; an edge of it that runs backwards in angle would fold a zip triangle.
    Each round removes the face triangles that own such edges (all at once), then restores a manifold region.
    """
    n = len(points)
    for _ in range(rounds):  # rounds over the hole's boundary, each vectorised
        sel = faces[keep]
        hole = _eye_hole(boundary_loops(sel, n), points, orbit)
        ang = _loop_angle(points[hole], outer)
        step = np.angle(np.exp(1j * (np.roll(ang, -1) - ang)))
        bad = np.flatnonzero(step >= 0)  # the hole runs clockwise seen from the front (decreasing angle)
        if not len(bad):
            return keep
        half = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        key = half[:, 0] * n + half[:, 1]
        want = hole[bad] * n + np.roll(hole, -1)[bad]
        owner = np.flatnonzero(np.isin(key, want) & np.repeat(keep, 3)) // 3
        keep = keep.copy()
        keep[owner] = False
        keep = manifold_region(faces, keep, n)
    raise UsdFaceError(f"the face's hole around the {orbit.side} eye does not run once around it after {rounds} "
                       "rounds of widening")


def _eye_hole(loops, points, orbit):
    """The face's boundary loop around an eye: the one nearest the outer ellipsoid that winds about its axis."""
    best, best_level = None, np.inf
    for lp in loops:  # a handful of loops (outline, mouth, eyes)
        _, turn = _monotone_parameter(_loop_angle(points[lp], orbit.outer))
        level = float(np.median(orbit.outer.level(points[lp])))
        if abs(abs(turn) - 2 * np.pi) < 1e-6 and level < best_level:
            best, best_level = lp, level
    if best is None or best_level > 4.0:
        raise UsdFaceError(f"the cut of the face around the {orbit.side} eye leaves no hole around it")
    return best


def stitch(face, orbits, ellipsoids=None):
    """Cut the face and the warped orbits with each eye's ellipsoids and stitch them into one mesh.

    Parameters
    ----------
    face : :class:`usdface.usd.restface.RestFace`
        ``points`` (V, 3), ``faces`` (F, 3), ``uv`` (V, 2) per vertex or (N, 2) with ``uv_indices`` (F, 3)
        (face-varying) or None, ``primvars`` dict of (V,) or (V, k) arrays, ``features`` dict of name to
        vertex index, ``lip_pairs`` (P, 2).
    orbits : dict of side to Orbit
        Warped orbits (:func:`usdface.eyes.orbit.warp`).
    ellipsoids : dict of side to (inner, outer) Ellipsoid, optional
        Default: each orbit's own ``inner`` and ``outer``.

    Returns
    -------
    dict with
        ``points`` (V', 3), ``faces`` (F', 3), ``uv`` and ``uv_indices`` (as the face had them: per vertex
        (V', 2) and None, or face-varying), ``primvars`` (V', ...) each, ``features`` (name to new index),
        ``lip_pairs`` (P', 2), ``from_face`` (V',) int64 (face vertex index, -1 for orbit vertices),
        ``from_orbit`` (V',) int64 (orbit vertex index, -1 for face vertices), ``part`` (V',) int8 (0 face,
        1 left orbit, 2 right orbit), ``lid_upper``, ``lid_lower``, ``taper`` (V',), ``openings`` (side to
        the palpebral opening's loop, new indices), ``dropped_lip_pairs`` (int).
    """
    fp = np.asarray(face.points, np.float64)
    ff = np.asarray(face.faces, np.int64)
    V = len(fp)
    sides = [s for s in ("left", "right") if s in orbits]
    ell = {s: (ellipsoids or {}).get(s, (orbits[s].inner, orbits[s].outer)) for s in sides}

    # 1. the cuts
    keep_face = np.ones(len(ff), bool)
    for s in sides:
        keep_face &= ~(ell[s][1].level(fp)[ff] < 1.0).any(axis=1)
    keep_face = manifold_region(ff, keep_face, V)
    for s in sides:
        keep_face = _monotone_hole(ff, keep_face, fp, orbits[s], ell[s][1])
    keep_orbit = {s: _orbit_cut(orbits[s], ell[s][0]) for s in sides}

    # 2. new vertex numbering: kept face vertices (in order), then each orbit's kept vertices
    used = np.zeros(V, bool)
    used[ff[keep_face].ravel()] = True
    face_new = np.full(V, -1, np.int64)
    face_new[used] = np.arange(used.sum())
    offset = int(used.sum())
    orbit_new, orbit_used = {}, {}
    for s in sides:
        o = orbits[s]
        u = np.zeros(len(o.points), bool)
        u[o.faces[keep_orbit[s]].ravel()] = True
        idx = np.full(len(o.points), -1, np.int64)
        idx[u] = offset + np.arange(u.sum())
        offset += int(u.sum())
        orbit_new[s], orbit_used[s] = idx, u
    n_new = offset

    points = np.concatenate([fp[used]] + [orbits[s].points[orbit_used[s]] for s in sides])
    faces_out = [face_new[ff[keep_face]]] + [orbit_new[s][orbits[s].faces[keep_orbit[s]]] for s in sides]

    # 3. the zips
    face_loops = boundary_loops(face_new[ff[keep_face]], n_new)
    normals = vertex_normals(points, np.concatenate(faces_out))  # which way the band's triangles must face
    openings, zip_faces = {}, {}
    for s in sides:
        openings[s], zip_faces[s] = _zip(s, orbits[s], face_loops, points, faces_out[1 + sides.index(s)],
                                         orbit_new[s], n_new, ell[s][1], normals)
        faces_out.append(zip_faces[s])
    faces_new = np.concatenate(faces_out)

    # 4. per-vertex data: face vertices keep theirs; orbit vertices take the face's at their correspondence
    data = _vertex_data(face, orbits, sides, used, orbit_used, fp, ff)
    uv_out, uvi_out = _stitched_uvs(face, orbits, orbit_used, used, face_new, keep_face, faces_out, n_new, fp, ff)
    features, moved = _stitched_features(face, orbits, sides, face_new, orbit_new, points, fp)
    lips = np.asarray(face.lip_pairs, np.int64).reshape(-1, 2)
    lips_new = face_new[lips]
    ok = (lips_new >= 0).all(axis=1)
    return {"points": points, "faces": faces_new, "uv": uv_out, "uv_indices": uvi_out, **data,
            "features": features, "features_moved": moved, "lip_pairs": lips_new[ok],
            "dropped_lip_pairs": int((~ok).sum()), "openings": openings, "zip_faces": zip_faces}


def _vertex_data(face, orbits, sides, used, orbit_used, fp, ff) -> dict:
    """Per stitched vertex: where it came from (``from_face``, ``from_orbit``, ``part``), the face's primvars
    (an orbit vertex takes the face's at its correspondence, zeroed near the eye for :data:`ZERO_NEAR_EYE`)
    and the orbits' lid weights and taper (0, 0 and 1 on the face)."""
    from_face = np.concatenate([np.flatnonzero(used)] + [np.full(orbit_used[s].sum(), -1, np.int64) for s in sides])
    from_orbit = np.concatenate([np.full(int(used.sum()), -1, np.int64)]
                                + [np.flatnonzero(orbit_used[s]) for s in sides])
    part = np.concatenate([np.zeros(used.sum(), np.int8)]
                          + [np.full(orbit_used[s].sum(), 1 + ("left", "right").index(s), np.int8) for s in sides])
    corr = {s: _correspondence(orbits[s], orbit_used[s], fp, ff) for s in sides}

    def carry(values, zero_near_eye=False):
        values = np.asarray(values)
        parts = [values[used]]
        for s in sides:
            tri, bary = corr[s]
            v = np.einsum("ij,ij...->i...", bary, values[ff[tri]].astype(np.float64))
            if zero_near_eye:
                w = orbits[s].warp_weight[orbit_used[s]]
                v = v * w.reshape((-1,) + (1,) * (v.ndim - 1))
            parts.append(v.astype(values.dtype, copy=False))
        return np.concatenate(parts)

    primvars = {name: carry(vals, name in ZERO_NEAR_EYE) for name, vals in (face.primvars or {}).items()}
    lid_upper = np.concatenate([np.zeros(used.sum())] + [orbits[s].lid_upper[orbit_used[s]] for s in sides])
    lid_lower = np.concatenate([np.zeros(used.sum())] + [orbits[s].lid_lower[orbit_used[s]] for s in sides])
    taper = np.concatenate([np.ones(used.sum())] + [orbits[s].taper[orbit_used[s]] for s in sides])
    return {"primvars": primvars, "from_face": from_face, "from_orbit": from_orbit, "part": part,
            "lid_upper": lid_upper, "lid_lower": lid_lower, "taper": taper}


def _zip(s, o, face_loops, points, orbit_faces, orbit_new, n_new, outer, normals):
    """One eye's seam: the face's hole (the face loop around the orbit) zipped to the cut orbit's outer rim,
    both loops started where they face each other and parametrised monotonically by their angle about the outer
    ellipsoid. Returns (the palpebral opening's loop, the zip's triangles)."""
    hole = _eye_hole(face_loops, points, o)
    o_loops = boundary_loops(orbit_faces, n_new)
    margin_new = orbit_new[o.margin]
    is_margin = [np.isin(lp, margin_new).any() for lp in o_loops]
    if len(o_loops) != 2 or sum(is_margin) != 1:
        raise UsdFaceError(f"the cut of the {s} orbit does not leave a ring (boundary loops: {len(o_loops)})")
    opening = o_loops[int(np.argmax(is_margin))]
    rim = o_loops[int(np.argmin(is_margin))]
    outer_seq = hole[::-1]  # the face's hole runs clockwise seen from the front: reverse it
    ang_o = _loop_angle(points[outer_seq], outer)
    ang_i = _loop_angle(points[rim], outer)
    # start both loops where they face each other: the hole's vertex nearest angle 0, the rim's nearest it
    s0 = int(np.argmin(np.abs(np.angle(np.exp(1j * ang_o)))))
    outer_seq, ang_o = np.roll(outer_seq, -s0), np.roll(ang_o, -s0)
    s1 = int(np.argmin(np.abs(np.angle(np.exp(1j * (ang_i - ang_o[0]))))))
    rim, ang_i = np.roll(rim, -s1), np.roll(ang_i, -s1)
    p_o, turn_o = _monotone_parameter(ang_o)
    p_i, turn_i = _monotone_parameter(ang_i)
    if turn_o < 0 or turn_i < 0:
        raise UsdFaceError(f"the face and the {s} orbit are not oriented alike (outward): cannot stitch them")
    p_i = p_i + np.angle(np.exp(1j * (ang_i[0] - ang_o[0])))
    return opening, zip_loops(outer_seq, rim, p_o, p_i, points, normals)


def _stitched_uvs(face, orbits, orbit_used, used, face_new, keep_face, faces_out, n_new, fp, ff):
    """The stitched mesh's UVs as the face had them: per vertex (uv, None), or face-varying (uv, uv_indices)
    with the UV values no triangle uses any more dropped; (None, None) without UVs."""
    uv, uv_indices = face.uv, face.uv_indices
    if uv is None:
        return None, None
    uv = np.asarray(uv, np.float64)
    if uv_indices is None:
        return np.concatenate([uv[used]] + [orbit_uvs(orbits[s], uv, None, fp, ff)[u]
                                            for s, u in orbit_used.items()]), None
    uv_indices = np.asarray(uv_indices, np.int64)
    orbit_uv = [orbit_uvs(orbits[s], uv, uv_indices, fp, ff)[u] for s, u in orbit_used.items()]
    uv_out = np.concatenate([uv] + orbit_uv)
    # each new vertex's UV index: face vertices the one of a kept corner (the cut is far from UV seams)
    vert_uv = np.full(n_new, -1, np.int64)
    vert_uv[face_new[ff[keep_face]].ravel()] = uv_indices[keep_face].ravel()
    vert_uv[used.sum():] = len(uv) + np.arange(n_new - used.sum())
    uvi_face = uv_indices[keep_face]
    rest = np.concatenate(faces_out[1:]) if len(faces_out) > 1 else np.zeros((0, 3), np.int64)
    uvi_out = np.concatenate([uvi_face, vert_uv[rest]])
    # drop UV values no triangle uses any more
    live = np.zeros(len(uv_out), bool)
    live[uvi_out.ravel()] = True
    remap = np.cumsum(live) - 1
    return uv_out[live], remap[uvi_out]


def _stitched_features(face, orbits, sides, face_new, orbit_new, points, fp):
    """The face's features renumbered: an eye's palpebral features at its orbit's landmarks, the others at their
    kept vertex, those the cut removed at the nearest stitched vertex (returned as moved)."""
    features, moved = {}, []
    for name, v in (face.features or {}).items():
        s = next((s for s in sides if name.endswith({"left": "_l", "right": "_r"}[s])
                  and name[:-2] in orbits[s].landmarks), None)
        if s is not None:
            features[name] = int(orbit_new[s][orbits[s].landmarks[name[:-2]]])
        elif face_new[v] >= 0:
            features[name] = int(face_new[v])
        else:
            moved.append(name)
    if moved:
        from scipy.spatial import cKDTree

        _, nearest = cKDTree(points).query(fp[[face.features[k] for k in moved]])
        features.update({k: int(i) for k, i in zip(moved, nearest)})
    return features, moved


def _correspondence(orbit, used, face_points, face_faces):
    """Face triangle and barycentrics of the kept orbit vertices (closest points where the ray missed)."""
    tri = orbit.face_tri[used].copy()
    bary = orbit.face_bary[used].copy()
    miss = np.flatnonzero(tri < 0)
    if len(miss):
        from usdface.geometry.query import closest_points

        _, t, b, _ = closest_points(orbit.points[used][miss], face_points, face_faces)
        tri[miss], bary[miss] = t, b
    return tri, bary


def orbit_uvs(orbit, uv, uv_indices, face_points, face_faces):
    """UVs (N, 2) of all orbit vertices in the face's chart.

    Where the orbit lies on the face (warp weight 1) a vertex takes the face's UV at its correspondence;
    nearer the eye each column blends linearly (in its distance from the margin) between its margin
    vertex's UV (the face's UV where the margin's ray meets it) and its first vertex of weight 1, so the
    lids' UVs run straight across the ruled band between the two and cannot fold.
    """
    corners = np.asarray(face_faces, np.int64) if uv_indices is None else np.asarray(uv_indices, np.int64)
    used = np.ones(len(orbit.points), bool)
    tri, bary = _correspondence(orbit, used, face_points, face_faces)
    out = np.einsum("ij,ijk->ik", bary, np.asarray(uv, np.float64)[corners[tri]])
    n_cols, n_rings = orbit.grid_shape
    g = out.reshape(n_cols, n_rings, 2)
    w = orbit.warp_weight.reshape(n_cols, n_rings)
    first = np.argmax(w >= 1.0, axis=1)  # the first ring on the face, per column
    first = np.where((w >= 1.0).any(axis=1), first, n_rings - 1)
    pos = np.linalg.norm(np.diff(orbit.points.reshape(n_cols, n_rings, 3), axis=1), axis=2)
    arc = np.concatenate([np.zeros((n_cols, 1)), np.cumsum(pos, axis=1)], axis=1)
    cols = np.arange(n_cols)
    tau = np.clip(arc / np.maximum(arc[cols, first], 1e-12)[:, None], 0.0, 1.0)
    blend = (1 - tau)[..., None] * g[:, :1] + tau[..., None] * g[cols, first][:, None]
    inside = np.arange(n_rings)[None, :] < first[:, None]
    g = np.where(inside[..., None], blend, g)
    return g.reshape(-1, 2)
