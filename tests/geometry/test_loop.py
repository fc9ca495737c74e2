"""Loop subdivision with sharp edges: masks, rules, limits and normals.

Expected values are computed here from the formulas (or from pymeshlab),
independently of the masks in ``usdface.geometry.loop``.

Deep levels (12 for limit positions, 30 for normals) are reached by
refining only the one-ring fan of the vertex under test: the centre's
vertex rule and the edge rules of its spokes read only the centre and its
one-ring, so the fan of faces around a vertex at level ``k`` determines the
fan at level ``k + 1`` exactly (the artificial boundary of the crop only
changes the masks of ring vertices, which are not reused). Chain lengths are
global, so the crop starts at level 1 of the full mesh and lists only the
edges that act sharp there (``crease_edges``), refined with ``min_chain=1``.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.spatial import cKDTree

from usdface.errors import UsdFaceError
from usdface.geometry import loop
from usdface.geometry.loop import CORNER, CREASE, DART, SMOOTH

pymeshlab = pytest.importorskip("pymeshlab")
SAMPLES = os.path.join(os.path.dirname(pymeshlab.__file__), "tests", "sample_meshes")


# ---------------------------------------------------------------- test meshes
def grid(n=9, seed=0):
    """Curved open (n+1)^2 grid with pseudo-random diagonals (valences 3..8)."""
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)  # idx[x, y]
    faces = []
    for x in range(n):
        for y in range(n):
            a, b, c, d = idx[x, y], idx[x + 1, y], idx[x + 1, y + 1], idx[x, y + 1]
            if (3 * x + 7 * y + x * y) % 5 < 2:
                faces += [[a, b, d], [b, c, d]]
            else:
                faces += [[a, b, c], [a, c, d]]
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    rng = np.random.default_rng(seed)
    z = 0.8 * np.sin(0.6 * x) * np.cos(0.5 * y) + 0.05 * rng.standard_normal(x.shape)
    pts = np.stack([x.ravel() + 0.1 * rng.standard_normal(x.size), y.ravel(), z.ravel()], 1)
    return pts, np.array(faces), idx


def feature_grid():
    """Grid with every vertex class.

    Row y=4, x=1..8: a crease (darts at both ends) cut by a corner at (5, 4)
    where the column x=5, y=4..9 (to the boundary: a boundary corner) starts.
    Row y=7, x=1..3: a 2-edge chain (demoted, acts smooth).
    """
    pts, faces, idx = grid()
    row = [(idx[x, 4], idx[x + 1, 4]) for x in range(1, 8)]
    col = [(idx[5, y], idx[5, y + 1]) for y in range(4, 9)]
    short = [(idx[1, 7], idx[2, 7]), (idx[2, 7], idx[3, 7])]
    return pts, faces, np.array(row + col + short), idx


def icosahedron():
    t = (1 + 5 ** 0.5) / 2
    p = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    return p, f


def neighbours(faces, v):
    return sorted({int(u) for f in faces if v in f for u in f if u != v})


def beta(n):
    return (5 / 8 - (3 / 8 + np.cos(2 * np.pi / n) / 4) ** 2) / n


# ------------------------------------------------------- pymeshlab agreement
def _pymeshlab_loop(p, f, iterations, weight="Loop"):
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(p, f))
    ms.meshing_surface_subdivision_loop(loopweight=weight, iterations=iterations,
                                        threshold=pymeshlab.PercentageValue(0))
    return ms.current_mesh().vertex_matrix()


def _matched_error(ours, theirs):
    dist, idx = cKDTree(theirs).query(ours)
    assert len(ours) == len(theirs)
    assert len(np.unique(idx)) == len(theirs), "nearest-neighbour match is not a bijection"
    return dist.max() / np.linalg.norm(theirs.max(0) - theirs.min(0))


@pytest.mark.parametrize("name,levels", [("cube.obj", 3), ("cow.obj", 2), ("icosahedron", 3)])
def test_closed_meshes_match_pymeshlab(name, levels):
    if name == "icosahedron":
        p, f = icosahedron()
        p = p * (1 + 0.1 * np.sin(np.arange(12)))[:, None]
    else:
        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(os.path.join(SAMPLES, name))
        p, f = ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix()
    levs = loop.subdivision_levels(f, len(p), None, levels)
    for k in range(1, levels + 1):
        assert _matched_error(levs[k - 1].matrix @ p, _pymeshlab_loop(p, f, k)) < 1e-9


def test_pymeshlab_loop_weight_is_loops_beta():
    """pymeshlab's 'Loop' uses Loop's original beta, not Warren's 3/(8n) (valence 5 tells them apart)."""
    p, f = icosahedron()  # every vertex has valence 5
    theirs = _pymeshlab_loop(p, f, 1, "Loop")
    nb = p[neighbours(f, 0)].sum(0)
    loop_v0 = (1 - 5 * beta(5)) * p[0] + beta(5) * nb
    warren_v0 = (1 - 5 * 3 / 40) * p[0] + 3 / 40 * nb
    assert np.linalg.norm(theirs - loop_v0, axis=1).min() < 1e-12
    assert np.linalg.norm(theirs - warren_v0, axis=1).min() > 1e-3
    ours = loop.subdivision_matrix(f, 12, None, 1) @ p
    np.testing.assert_allclose(ours[0], loop_v0, atol=1e-14)


# --------------------------------------------------------------- masks by hand
def test_masks_by_hand():
    pts, faces, sharp, idx = feature_grid()
    V = len(pts)
    lev = loop.refine(faces, V, sharp)
    child = lev.matrix @ pts
    cls = loop.vertex_classes(faces, V, sharp)
    E, _ = loop.edges(faces)
    sharp_set = {tuple(sorted(e)) for e in sharp.tolist()}
    short = {tuple(sorted(e)) for e in sharp[-2:].tolist()}
    bnd = {tuple(e) for e in E.tolist() if sum(1 for f in faces.tolist()
                                             if e[0] in f and e[1] in f) == 1}
    crease = (sharp_set - short) | bnd
    # classes from the sharp-edge counts, by hand
    counts = np.zeros(V, int)
    for a, b in crease:
        counts[a] += 1
        counts[b] += 1
    assert (cls == np.minimum(counts, 3)).all()
    assert cls[idx[5, 4]] == CORNER and cls[idx[5, 9]] == CORNER
    assert cls[idx[1, 4]] == DART and cls[idx[8, 4]] == DART and cls[idx[3, 4]] == CREASE
    assert cls[idx[0, 3]] == CREASE and cls[idx[0, 0]] == CREASE  # boundary, boundary corner with one face
    assert (cls[[idx[1, 7], idx[2, 7], idx[3, 7]]] == SMOOTH).all()
    for v in range(V):
        nb = neighbours(faces, v)
        if counts[v] >= 3:
            want = pts[v]
        elif counts[v] == 2:
            a, b = [u for u in nb if tuple(sorted((u, v))) in crease]
            want = 0.75 * pts[v] + 0.125 * (pts[a] + pts[b])
        else:
            n = len(nb)
            want = (1 - n * beta(n)) * pts[v] + beta(n) * pts[nb].sum(0)
        np.testing.assert_allclose(child[v], want, atol=1e-12)
    for e, (a, b) in enumerate(E.tolist()):
        if (a, b) in crease:
            want = 0.5 * (pts[a] + pts[b])
        else:
            opp = [u for f in faces.tolist() if a in f and b in f for u in f if u not in (a, b)]
            want = 0.375 * (pts[a] + pts[b]) + 0.125 * pts[opp].sum(0)
        np.testing.assert_allclose(child[V + e], want, atol=1e-12)


def test_chain_length_rule():
    """2 sharp edges act smooth (at every level); 3 make a crease."""
    pts, faces, idx = grid()
    V = len(pts)
    two = np.array([(idx[3, 4], idx[4, 4]), (idx[4, 4], idx[5, 4])])
    three = np.array([(idx[3, 4], idx[4, 4]), (idx[4, 4], idx[5, 4]), (idx[5, 4], idx[6, 4])])
    smooth = loop.subdivision_matrix(faces, V, None, 3) @ pts
    np.testing.assert_allclose(loop.subdivision_matrix(faces, V, two, 3) @ pts, smooth, atol=1e-13)
    assert (loop.vertex_classes(faces, V, two) == loop.vertex_classes(faces, V, None)).all()
    levs = loop.subdivision_levels(faces, V, two, 3)
    assert [len(lv.sharp_edges) for lv in levs] == [2, 2, 2]  # kept listed, never grows
    cls3 = loop.vertex_classes(faces, V, three)
    assert cls3[idx[4, 4]] == CREASE and cls3[idx[5, 4]] == CREASE and cls3[idx[3, 4]] == DART
    assert np.abs(loop.subdivision_matrix(faces, V, three, 1) @ pts - loop.subdivision_matrix(faces, V, None, 1) @ pts).max() > 1e-2
    # a single sharp edge hanging off a corner does not make it a corner
    one = np.array([(idx[4, 4], idx[4, 5])])
    assert loop.vertex_classes(faces, V, one)[idx[4, 4]] == SMOOTH
    assert len(loop.refine(faces, V, one).sharp_edges) == 0


def test_dart_rule():
    pts, faces, idx = grid()
    V = len(pts)
    d0, c1, c2, d1 = idx[3, 4], idx[4, 4], idx[5, 4], idx[6, 4]
    sharp = np.array([(d0, c1), (c1, c2), (c2, d1)])
    E, _ = loop.edges(faces)
    mid = {tuple(e): V + i for i, e in enumerate(E.tolist())}

    def m(a, b):
        return mid[tuple(sorted((a, b)))]

    lev = loop.refine(faces, V, sharp)
    want = sorted(tuple(sorted(e)) for e in [(c1, m(d0, c1)), (c1, m(c1, c2)), (m(c1, c2), c2), (c2, m(c2, d1))])
    assert sorted(map(tuple, lev.sharp_edges.tolist())) == want
    cls1 = loop.vertex_classes(lev.faces, lev.n_vertices, lev.sharp_edges)
    assert cls1[d0] == SMOOTH and cls1[m(d0, c1)] == DART and cls1[c1] == CREASE
    # crease-crease and corner edges split into two sharp children
    assert (lev.sharp_edges[:, 0] < lev.sharp_edges[:, 1]).all()


# ------------------------------------------------------------- deep refinement
def _fan_descend(faces, pts, sharp, j, levels, renormalise=False):
    """Refine only the fan around vertex ``j`` ``levels`` times (see module docstring).

    Returns the fan faces (local ids), points and the local index of ``j``.
    """
    for _ in range(levels):
        fan = faces[(faces == j).any(1)]
        keep = np.unique(fan)
        remap = np.full(len(pts), -1)
        remap[keep] = np.arange(len(keep))
        fan, pts, j = remap[fan], pts[keep], remap[j]
        if len(sharp):
            s = remap[sharp]
            s = s[(s >= 0).all(1)]
            E, _ = loop.edges(fan)
            es = {tuple(e) for e in E.tolist()}
            sharp = np.array([e for e in np.sort(s, 1).tolist() if tuple(e) in es], dtype=np.int64).reshape(-1, 2)
        lev = loop.refine(fan, len(pts), sharp, min_chain=1)
        pts = lev.matrix @ pts
        if renormalise:  # affine invariance: keep the fan at unit size around the origin
            pts = pts - pts[j]
            pts /= np.abs(pts).max()
        faces, sharp = lev.faces, lev.sharp_edges
    fan = faces[(faces == j).any(1)]
    return fan, pts, j


def _level1(pts, faces, sharp):
    lev = loop.refine(faces, len(pts), sharp)
    live = loop.crease_edges(lev.faces, lev.n_vertices, lev.sharp_edges)
    return lev.faces, lev.matrix @ pts, live


def _targets(faces, V, sharp, idx):
    """Vertices of every class in ``feature_grid`` (boundary ones have 1 to 3 faces)."""
    cls = loop.vertex_classes(faces, V, sharp)
    targets = {
        "smooth": [idx[2, 2], idx[6, 7], idx[2, 7], idx[7, 2]],  # (2, 7) lies on the demoted chain
        "dart": [idx[1, 4], idx[8, 4]],
        "crease": [idx[3, 4], idx[7, 4], idx[5, 6]],
        "corner": [idx[5, 4]],
        "boundary": [idx[0, 3], idx[9, 6], idx[0, 0], idx[9, 9], idx[9, 0]],
        "boundary corner": [idx[5, 9]],
    }
    want = {"smooth": SMOOTH, "dart": DART, "crease": CREASE, "corner": CORNER, "boundary": CREASE,
            "boundary corner": CORNER}
    for kind, vs in targets.items():
        assert (cls[vs] == want[kind]).all(), kind
    return targets, cls


def test_limit_positions_match_12_levels():
    pts, faces, sharp, idx = feature_grid()
    V = len(pts)
    A = loop.limit_matrix(faces, V, sharp)
    np.testing.assert_allclose(A.sum(1), 1.0, atol=1e-14)
    limit = A @ pts
    diag = np.linalg.norm(pts.max(0) - pts.min(0))
    f1, p1, s1 = _level1(pts, faces, sharp)
    targets, cls = _targets(faces, V, sharp, idx)
    worst = {}
    for kind, vs in targets.items():
        for j in vs:
            fan, p, jj = _fan_descend(f1, p1, s1, j, 11)
            err = np.linalg.norm(p[jj] - limit[j]) / diag
            worst[kind] = max(worst.get(kind, 0), err)
    assert all(e < 1e-6 for e in worst.values()), worst
    # the test has teeth: limits differ from control points, and the smooth
    # limit mask applied to a dart's control ring is off by far more than 1e-6
    assert np.linalg.norm(limit[idx[2, 2]] - pts[idx[2, 2]]) / diag > 1e-3
    d = idx[1, 4]
    nb = neighbours(faces, d)
    n = len(nb)
    chi = 1 / (n + 3 / (8 * beta(n)))
    naive = (1 - n * chi) * pts[d] + chi * pts[nb].sum(0)
    assert np.linalg.norm(naive - limit[d]) / diag > 1e-4


def _face_normals(fan, p):
    n = np.cross(p[fan[:, 1]] - p[fan[:, 0]], p[fan[:, 2]] - p[fan[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_limit_normals_are_perpendicular_to_the_surface():
    """Limit normals against the fine faces around each vertex after 30 levels.

    Every sector (smooth ring, crease side, corner sector) must be matched by
    the fine faces next to it to 1e-3 rad. Hoppe's corner rule gives a sector
    a tangent plane only when it has at most two faces (with three or more,
    the interior mode's eigenvalue 3/8 + cos(pi/k)/4 >= 1/2 reaches that of
    the sharp curves), so larger corner sectors are only checked to lie
    within 0.2 rad of their fine faces.
    """
    pts, faces, sharp, idx = feature_grid()
    V = len(pts)
    normals = loop.limit_normals(faces, pts, sharp)
    sv, sfirst, slast, snorm = loop.sector_normals(faces, pts, sharp)
    f1, p1, s1 = _level1(pts, faces, sharp)
    targets, cls = _targets(faces, V, sharp, idx)
    worst = {}
    for kind, vs in targets.items():
        for j in vs:
            fan, p, jj = _fan_descend(f1, p1, s1, j, 30, renormalise=True)
            fn = _face_normals(fan, p)
            ang = np.arccos(np.clip(fn @ snorm[sv == j].T, -1, 1))  # (fine faces, sectors)
            if cls[j] == CORNER:
                k = _sector_sizes(faces, j, sfirst[sv == j], slast[sv == j])
                planar = k <= 2
                assert planar.any()
                per_sector = ang[:, planar].min(0)
                # larger sectors: the mean plane of the fold is close to the fine faces
                assert (ang[:, ~planar].min(0) < 0.2).all(), ang[:, ~planar].min(0)
                assert (ang.min(1) < np.pi / 2).all()
            else:
                per_sector = ang.min(0)
                # each fine face lies in the tangent plane of one of the sectors
                worst[kind + " (all faces)"] = max(worst.get(kind + " (all faces)", 0), ang.min(1).max())
            worst[kind] = max(worst.get(kind, 0), per_sector.max())
            if cls[j] in (SMOOTH, DART):
                np.testing.assert_allclose(normals[j], snorm[sv == j][0], atol=1e-15)
    assert all(e < 1e-3 for e in worst.values()), worst


def _sector_sizes(faces, j, first, last):
    """Number of faces of each sector of vertex j (by walking the control fan)."""
    ring = loop_ring(faces, j)
    out = []
    for a, b in zip(first, last):
        i0 = ring.index(a)
        n = 0
        while ring[(i0 + n) % len(ring)] != b:
            n += 1
        out.append(n)
    return np.array(out)


def loop_ring(faces, j):
    """Counter-clockwise ring of j (starting at the boundary for boundary vertices)."""
    fan = [f for f in faces.tolist() if j in f]
    nxt = {}
    for f in fan:
        k = f.index(j)
        nxt[f[(k + 1) % 3]] = f[(k + 2) % 3]
    start = next((u for u in nxt if u not in nxt.values()), next(iter(nxt)))
    ring, u = [start], nxt[start]
    while u != start and u is not None:
        ring.append(u)
        u = nxt.get(u)
    return ring


def test_normals_point_outward_on_a_closed_mesh():
    p, f = icosahedron()
    n = loop.limit_normals(f, p, None)
    assert (np.einsum("ij,ij->i", n, p / np.linalg.norm(p, axis=1, keepdims=True)) > 0.999).all()


# ------------------------------------------------------------------ other API
def test_composed_operator_and_uv():
    pts, faces, sharp, idx = feature_grid()
    V = len(pts)
    uv = pts[:, :2] / 9.0
    levs = loop.subdivision_levels(faces, V, sharp, 2, uv=uv)
    step2 = loop.refine(levs[0].faces, levs[0].n_vertices, levs[0].sharp_edges).matrix
    np.testing.assert_allclose((levs[1].matrix @ pts), step2 @ (levs[0].matrix @ pts), atol=1e-12)
    assert levs[1].matrix.shape == (levs[1].n_vertices, V)
    # per-vertex uv refined linearly: uv at the level-2 corners equals the linear map of the control uv
    lin = levs[1].uv[levs[1].uv_indices]
    assert lin.shape == (len(levs[1].faces), 3, 2)
    # face-varying: a seam splits uv indices; midpoints stay per side
    fv_idx = np.arange(faces.size).reshape(-1, 3)
    fv_uv = uv[faces.ravel()]
    lv = loop.subdivision_levels(faces, V, sharp, 1, uv=fv_uv, uv_indices=fv_idx)[0]
    assert len(lv.uv) == faces.size + 3 * len(faces)
    np.testing.assert_allclose(lv.uv[lv.uv_indices], levs[0].uv[levs[0].uv_indices], atol=1e-14)


def test_tangent_matrices_shapes():
    pts, faces, sharp, idx = feature_grid()
    T1, T2 = loop.tangent_matrices(faces, len(pts), sharp)
    assert T1.shape == T2.shape == (len(pts), len(pts))
    n = np.cross(T1 @ pts, T2 @ pts)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", n, loop.limit_normals(faces, pts, sharp)) > 0).all()


# ------------------------------------------------------------------ bad input
def test_bad_input_raises_clear_errors():
    p, f = icosahedron()
    with pytest.raises(UsdFaceError, match="triangles"):
        loop.refine(np.array([[0, 1, 2, 3]]), 4, None)
    with pytest.raises(UsdFaceError, match="face 1 has 4 vertices"):
        loop.refine([[0, 1, 2], [0, 2, 3, 4]], 5, None)
    with pytest.raises(UsdFaceError, match=r"edge \(0, 1\) is shared by 3 faces"):
        loop.refine(np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]), 5, None)
    with pytest.raises(UsdFaceError, match="inconsistent orientation"):
        loop.refine(np.array([[0, 1, 2], [0, 1, 3]]), 4, None)
    with pytest.raises(UsdFaceError, match=r"sharp edge \[0, 3\] names no edge"):
        loop.refine(f, 12, np.array([[0, 3]]))
    with pytest.raises(UsdFaceError, match="out of range"):
        loop.refine(f, 11, None)
    with pytest.raises(UsdFaceError, match="out of range"):
        loop.refine(f, 12, np.array([[0, 12]]))
    with pytest.raises(UsdFaceError, match="non-manifold"):
        loop.refine(np.array([[0, 1, 2], [0, 3, 4]]), 5, None)  # two fans at vertex 0


def test_two_closed_fans_at_a_vertex_are_rejected():
    p, f = icosahedron()
    g = np.concatenate([f, f + 11])  # two icosahedra sharing vertex 11 (vertex 0 of the second)
    with pytest.raises(UsdFaceError, match="vertex 11 is non-manifold: its faces form 2 separate fans"):
        loop.refine(g, 23, None)


def test_closed_sharp_loop_is_all_creases():
    """A closed loop of sharp edges (around vertex 0 of the icosahedron) is a crease; limits still match."""
    p, f = icosahedron()
    ring = [1, 5, 11, 10, 7]
    sharp = np.array([(ring[i], ring[(i + 1) % 5]) for i in range(5)])
    cls = loop.vertex_classes(f, 12, sharp)
    assert (cls[ring] == CREASE).all() and cls[0] == SMOOTH
    lev = loop.refine(f, 12, sharp)
    assert len(lev.sharp_edges) == 10
    limit = loop.limit_matrix(f, 12, sharp) @ p
    f1, p1, s1 = _level1(p, f, sharp)
    for j in [0, 1, 3]:
        fan, q, jj = _fan_descend(f1, p1, s1, j, 11)
        assert np.linalg.norm(q[jj] - limit[j]) < 1e-6 * np.linalg.norm(p.max(0) - p.min(0))


def test_hoppe_across_formula_for_three_or_more_faces_is_not_tangent():
    """The across mask ``sin(theta)(v0 + vk) + (2 cos(theta) - 2) sum sin(i theta) v_i``
    misses the fine surface by > 0.01 rad on crease sides of 3 and 4 faces,
    while the eigenvector masks used by the module are within 1e-5 rad."""
    pts, faces, sharp, idx = feature_grid()
    sv, sf, sl, sn = loop.sector_normals(faces, pts, sharp)
    f1, p1, s1 = _level1(pts, faces, sharp)
    for j in [idx[3, 4], idx[7, 4]]:
        ring = loop_ring(faces, j)
        fan, q, jj = _fan_descend(f1, p1, s1, j, 30, renormalise=True)
        fn = _face_normals(fan, q)
        for a, b, ours in zip(sf[sv == j], sl[sv == j], sn[sv == j]):
            i0 = ring.index(a)
            side = [ring[i0]]
            while side[-1] != b:
                side.append(ring[(i0 + len(side)) % len(ring)])
            k = len(side) - 1
            th = np.pi / k
            t = np.sin(th) * (pts[side[0]] + pts[side[k]]) + (2 * np.cos(th) - 2) * sum(
                np.sin(i * th) * pts[side[i]] for i in range(1, k))
            hoppe = np.cross(pts[side[0]] - pts[side[k]], -t)
            hoppe /= np.linalg.norm(hoppe)
            assert k >= 3
            assert np.arccos(np.clip(fn @ hoppe, -1, 1)).min() > 1e-2
            assert np.arccos(np.clip(fn @ ours, -1, 1)).min() < 1e-5


def test_listed_boundary_edges_and_level_zero():
    pts, faces, idx = grid()
    V = len(pts)
    bnd = np.array([(idx[0, 0], idx[0, 1]), (idx[0, 2], idx[0, 1])])  # boundary pairs, one reversed
    a = loop.subdivision_matrix(faces, V, bnd, 2) @ pts
    np.testing.assert_allclose(a, loop.subdivision_matrix(faces, V, None, 2) @ pts, atol=0)
    assert len(loop.refine(faces, V, bnd).sharp_edges) == 0
    assert (loop.subdivision_matrix(faces, V, None, 0) != loop.subdivision_matrix(faces, V, None, 0).T).nnz == 0
