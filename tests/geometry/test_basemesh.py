"""The shipped generic base mesh (usdface/resources/base.usda) against the issue's requirements.

The limit-surface distance is measured with pymeshlab's Hausdorff filter against
the shipped MakeHuman reference (usdface/resources/makehuman/face_reference.npz), not with the
code that fitted the mesh.
"""

from __future__ import annotations


import numpy as np
import pytest

from usdface.geometry import loop
from usdface.geometry.basemesh import FEATURE_NAMES
from usdface.geometry.topology import build_topology, edges
from usdface.simulators.makehuman import FACE_REFERENCE_PATH as REFERENCE
from usdface.usd.basemesh import DEFAULT_PATH, load_base_mesh

EYE_CENTRES = np.array([[-30.78, 0.0, 0.0], [30.78, 0.0, 0.0]])   # origin: midpoint of the eye joints
MIDLINE = ("glabella", "nasion", "pronasale", "subnasale", "labiale_superius", "stomion",
           "labiale_inferius", "pogonion", "menton")


@pytest.fixture(scope="module")
def mesh():
    assert DEFAULT_PATH.exists(), "usdface/resources/base.usda is missing: run python scripts/derive/make_basemesh.py"
    return load_base_mesh()


@pytest.fixture(scope="module")
def topo(mesh):
    return build_topology(mesh.faces, len(mesh.points))


@pytest.fixture(scope="module")
def limit0(mesh):
    """Limit positions of the control vertices."""
    return loop.limit_matrix(mesh.faces, len(mesh.points), mesh.sharp_edges) @ mesh.points


@pytest.fixture(scope="module")
def reference():
    return np.load(REFERENCE)


def boundary_loops(faces):
    """Boundary loops as vertex lists, following the boundary half-edges."""
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = {tuple(h) for h in half.tolist()}
    nxt = {a: b for a, b in half.tolist() if (b, a) not in key}
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        lp, v = [], start
        while v not in seen:
            seen.add(v)
            lp.append(v)
            v = nxt[v]
        loops.append(lp)
    return loops


def chains(sharp):
    """Connected components of the sharp-edge graph, as (vertex set, edge count, end vertices)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    n = int(sharp.max()) + 1
    g = csr_matrix((np.ones(len(sharp)), (sharp[:, 0], sharp[:, 1])), (n, n))
    _, lab = connected_components(g, directed=False)
    deg = np.bincount(sharp.ravel(), minlength=n)
    out = []
    for c in np.unique(lab[sharp[:, 0]]):
        e = sharp[lab[sharp[:, 0]] == c]
        vs = np.unique(e)
        out.append((set(vs.tolist()), len(e), set(vs[deg[vs] == 1].tolist())))
    return out


def test_counts_near_the_papers(mesh):
    assert 200 <= len(mesh.points) <= 260
    assert 380 <= len(mesh.faces) <= 450


def test_manifold_and_oriented_outwards(mesh, topo):
    assert topo.n_vertices == len(mesh.points)
    assert np.all(np.isin(np.arange(len(mesh.points)), mesh.faces)), "unused vertices"
    half = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    assert len(np.unique(half, axis=0)) == len(half), "a directed edge is used twice: inconsistent orientation"
    p = mesh.points
    a, b, c = p[mesh.faces[:, 0]], p[mesh.faces[:, 1]], p[mesh.faces[:, 2]]
    n = np.cross(b - a, c - a)
    head_centre = np.array([0.0, -30.0, -100.0])     # behind the face, inside the head
    outward = np.einsum("ij,ij->i", n, (a + b + c) / 3 - head_centre) > 0
    assert outward.mean() > 0.97


def test_two_boundary_loops_outer_and_mouth(mesh, topo):
    loops = boundary_loops(mesh.faces)
    assert len(loops) == 2
    f = mesh.features
    mouth = [lp for lp in loops if f["cheilion_r"] in lp]
    assert len(mouth) == 1
    outer = [lp for lp in loops if lp is not mouth[0]][0]
    assert f["cheilion_l"] in mouth[0] and f["stomion"] in mouth[0]
    assert len(outer) > len(mouth[0])
    assert int(topo.boundary.sum()) == len(outer) + len(mouth[0])
    assert 30 <= topo.boundary.sum() <= 46
    # the mouth loop encloses the lip contact line: it lies between subnasale and pogonion
    y = mesh.points[mouth[0], 1]
    assert y.max() < mesh.points[f["subnasale"], 1] and y.min() > mesh.points[f["pogonion"], 1]


def test_lip_pairs(mesh, limit0):
    loops = boundary_loops(mesh.faces)
    mouth = [lp for lp in loops if mesh.features["cheilion_r"] in lp][0]
    corners = {mesh.features["cheilion_r"], mesh.features["cheilion_l"]}
    pairs = mesh.lip_pairs
    assert len(pairs) >= 3
    assert set(pairs.ravel()) <= set(mouth)
    flat = pairs.ravel().tolist()
    assert sorted(flat) == sorted(set(mouth) - corners), "each non-corner mouth vertex in exactly one pair"
    up, lo = pairs[:, 0], pairs[:, 1]
    assert np.all(mesh.points[up, 1] > mesh.points[lo, 1]), "upper lip control vertex above the lower"
    assert np.all(limit0[up, 1] >= limit0[lo, 1] - 0.5)
    # upper and lower lip are the two arcs of the mouth loop between the corners
    i, j = sorted(mouth.index(c) for c in corners)
    arcs = [set(mouth[i + 1:j]), set(mouth[j + 1:] + mouth[:i])]
    assert set(up.tolist()) in arcs and set(lo.tolist()) in arcs and set(up.tolist()) != set(lo.tolist())
    # partners meet when the mouth is closed: their limit positions lie close together
    assert np.linalg.norm(limit0[up] - limit0[lo], axis=1).max() < 3.0
    assert mesh.features["stomion"] in flat


def test_sharp_chains_at_mouth_corners_and_nose_sides(mesh, topo):
    s = mesh.sharp_edges
    assert len(s) and np.all(s[:, 0] < s[:, 1])
    idx = topo.edge_index(s)
    assert np.all(idx >= 0), "every sharp edge is a mesh edge"
    assert not topo.boundary[idx].any(), "boundary edges are implicitly sharp and must not be listed"
    cs = chains(s)
    assert all(n >= 3 for _, n, _ in cs), "chains shorter than three edges are ignored by the rules"
    f, p = mesh.features, mesh.points
    for side, sign in (("r", -1), ("l", 1)):
        corner = [c for c in cs if f[f"cheilion_{side}"] in c[0]]
        assert len(corner) == 1, f"a chain at the {side} mouth corner"
        vs = np.array(sorted(corner[0][0]))
        # it runs from the corner outwards, not into the lips
        assert np.all(sign * p[vs, 0] >= sign * p[f[f"cheilion_{side}"], 0] - 0.5)
        nose = [c for c in cs if np.min(np.linalg.norm(p[sorted(c[0])] - p[f[f"alare_{side}"]], axis=1)) < 1e-9]
        assert len(nose) == 1, f"a chain through alare_{side}"
        vs = np.array(sorted(nose[0][0]))
        assert np.all(sign * p[vs, 0] > 3.0), "on its own side of the nose"
        assert np.all(np.abs(p[vs, 0]) < abs(p[f[f"endocanthion_{side}"], 0]) + 5)
        assert p[vs, 1].max() > p[f[f"alare_{side}"], 1] + 3, "runs up the side of the nose"
        assert p[vs, 1].min() > p[f["stomion"], 1]
    assert len(cs) == 4


def test_features_present_distinct_and_mirrored(mesh, limit0):
    f = mesh.features
    assert set(FEATURE_NAMES) <= set(f)
    assert len(FEATURE_NAMES) == 29
    ids = [f[n] for n in FEATURE_NAMES]
    assert len(set(ids)) == len(ids)
    assert all(0 <= i < len(mesh.points) for i in ids)
    q = {n: limit0[f[n]] for n in FEATURE_NAMES}
    for n in MIDLINE:
        assert abs(q[n][0]) < 1.0, n
    for n in FEATURE_NAMES:
        if n.endswith("_r"):
            r, l = q[n], q[n[:-2] + "_l"]
            assert r[0] < -3 and l[0] > 3, f"{n}: the subject's right is -X"
            assert abs(r[0] + l[0]) < 2.0 and abs(r[1] - l[1]) < 2.0 and abs(r[2] - l[2]) < 2.0, n


def test_features_on_the_right_anatomy(mesh, limit0, reference):
    f = mesh.features
    q = {n: limit0[f[n]] for n in FEATURE_NAMES}
    ys = [q[n][1] for n in MIDLINE]
    assert np.all(np.diff(ys) < 0), "midline landmarks in order from forehead to chin"
    # pronasale: the most forward point of the face
    assert q["pronasale"][2] >= limit0[:, 2].max() - 0.5
    skin = reference["points"]
    mid = np.abs(skin[:, 0]) < 2.0
    assert q["pronasale"][2] > skin[mid, 2].max() - 1.5
    # menton: the lowest point of the chin's front (the skin forward of 30 mm behind pogonion)
    chin = mid & (skin[:, 2] > q["pogonion"][2] - 30) & (skin[:, 1] < q["pogonion"][1])
    assert abs(q["menton"][1] - skin[chin, 1].min()) < 2.0
    # nasion: deepest point between glabella and pronasale; pogonion: most forward below the lower lip
    assert q["nasion"][2] < q["glabella"][2] and q["nasion"][2] < q["pronasale"][2] - 10
    assert q["pogonion"][2] > q["menton"][2] + 10
    for side, eye in (("r", EYE_CENTRES[0]), ("l", EYE_CENTRES[1])):
        en, ex = q[f"endocanthion_{side}"], q[f"exocanthion_{side}"]
        ps, pi = q[f"palpebrale_superius_{side}"], q[f"palpebrale_inferius_{side}"]
        assert abs(en[0]) < abs(eye[0]) < abs(ex[0])
        assert ps[1] > eye[1] > pi[1] and ps[1] - pi[1] > 3
        assert abs(ps[0] - eye[0]) < 5 and ps[2] > eye[2] + 10
        assert q[f"brow_inner_{side}"][1] > ps[1] and q[f"brow_outer_{side}"][1] > ex[1]
        assert abs(q[f"brow_outer_{side}"][0]) > abs(q[f"brow_inner_{side}"][0])
        al = q[f"alare_{side}"]
        assert q["subnasale"][1] < al[1] < q["pronasale"][1] and 10 < abs(al[0]) < abs(en[0]) + 3
        ch = q[f"cheilion_{side}"]
        assert abs(ch[1] - q["stomion"][1]) < 6 and abs(al[0]) < abs(ch[0]) < abs(ex[0])
        zy, go = q[f"zygion_{side}"], q[f"gonion_{side}"]
        assert abs(zy[0]) > abs(ex[0]) + 15 and zy[2] < ex[2] - 30, "zygion: far out on the cheek bone"
        assert go[1] < ch[1] and go[1] > q["menton"][1] and abs(go[0]) > abs(ch[0]) + 15
    # the feature vertices' limit positions sit on the shipped landmarks
    names = list(reference["landmark_names"])
    lm = reference["landmarks"]
    for n in FEATURE_NAMES:
        assert np.linalg.norm(q[n] - lm[names.index(n)]) < 1.0, n


def test_uv_one_chart_without_flips(mesh):
    uv = mesh.uv
    assert uv.shape == (len(mesh.points), 2)
    assert uv.min() >= 0 and uv.max() <= 1
    a, b, c = uv[mesh.faces[:, 0]], uv[mesh.faces[:, 1]], uv[mesh.faces[:, 2]]
    area = 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    assert np.all(area > 0), "flipped or degenerate UV triangles"

    def poly_area(lp):
        x, y = uv[lp, 0], uv[lp, 1]
        return 0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))

    loops = boundary_loops(mesh.faces)
    mouth = [lp for lp in loops if mesh.features["cheilion_r"] in lp][0]
    outer = [lp for lp in loops if lp is not mouth][0]
    # no flips and the triangles exactly fill the outer loop minus the mouth: the map is one chart
    assert np.isclose(area.sum(), poly_area(outer) - poly_area(mouth), rtol=1e-9)
    # the mouth opening is open in UV (upper and lower lips do not share texels)
    assert poly_area(mouth) > 0
    # low distortion: UV and 3-D triangle areas agree within a factor 4 (after global scaling)
    p = mesh.points
    a3 = 0.5 * np.linalg.norm(np.cross(p[mesh.faces[:, 1]] - p[mesh.faces[:, 0]],
                                       p[mesh.faces[:, 2]] - p[mesh.faces[:, 0]]), axis=1)
    ratio = (area / area.sum()) / (a3 / a3.sum())
    assert np.percentile(ratio, 5) > 0.25 and np.percentile(ratio, 95) < 4


def test_eyes_covered_with_skin(mesh, limit0):
    loops = boundary_loops(mesh.faces)
    for lp in loops:
        d = np.linalg.norm(mesh.points[lp][:, None] - EYE_CENTRES[None], axis=2)
        assert d.min() > 25, "no boundary near the eyes"
    # skin in front of each eyeball: control-mesh faces cover the eye centre's front view
    p = mesh.points
    for e in EYE_CENTRES:
        a, b, c = (p[mesh.faces[:, k], :2] - e[:2] for k in range(3))

        def cross(u, v):
            return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

        s1, s2, s3 = cross(a, b), cross(b, c), cross(c, a)
        inside = ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))
        front = inside & (p[mesh.faces, 2].mean(1) > 0)
        assert front.sum() >= 1


def test_limit_surface_within_2mm_of_makehuman(mesh, reference):
    """RMS over the face of the limit surface's distance to the MakeHuman skin, with pymeshlab."""
    pymeshlab = pytest.importorskip("pymeshlab")
    lev = loop.subdivision_levels(mesh.faces, len(mesh.points), mesh.sharp_edges, 2)[-1]
    limit = loop.limit_matrix(lev.faces, lev.n_vertices, lev.sharp_edges) @ (lev.matrix @ mesh.points)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=limit, face_matrix=lev.faces.astype(np.int32)))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=reference["points"].astype(float),
                               face_matrix=reference["faces"].astype(np.int32)))
    res = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, samplenum=len(limit))
    assert res["RMS"] < 2.0
    assert res["max"] < 8.0
    # the reference is the face itself, not something far away: it is itself close to the limit surface
    ms.set_current_mesh(1)
    back = ms.get_hausdorff_distance(sampledmesh=1, targetmesh=0, samplevert=True,
                                     samplenum=len(reference["points"]))
    assert back["mean"] < 10.0


def test_edges_helper_agrees_with_topology(mesh, topo):
    e, _ = edges(mesh.faces)
    assert len(e) == len(topo.edges)
    # Euler characteristic of a disk with one hole
    assert len(mesh.points) - len(e) + len(mesh.faces) == 0


def test_mirror_symmetric(mesh):
    """Left and right halves mirror each other: topology exactly, positions within 1 mm."""
    from scipy.spatial import cKDTree

    p = mesh.points
    d, m = cKDTree(p).query(p * [-1, 1, 1])
    assert d.max() < 1.0
    assert np.all(m[m] == np.arange(len(p)))
    mirrored = {tuple(sorted(t)) for t in m[mesh.faces].tolist()}
    assert mirrored == {tuple(sorted(t)) for t in mesh.faces.tolist()}
    f = mesh.features
    for n in FEATURE_NAMES:
        if n.endswith("_r"):
            assert m[f[n]] == f[n[:-2] + "_l"], n
