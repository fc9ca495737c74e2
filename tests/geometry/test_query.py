"""geometry.query.MeshIndex: one libigl tree for closest points and first hits, against Embree and brute force."""

import numpy as np

from usdface.geometry.query import MeshIndex, RayCaster


def _wavy_grid(n=40):
    u, v = np.meshgrid(np.linspace(0, 10, n), np.linspace(0, 10, n))
    vertices = np.c_[u.ravel(), v.ravel(), np.sin(u.ravel())]
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return vertices, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def _rigid(theta=0.3, t=(1.0, 2.0, 3.0)):
    M = np.eye(4)
    M[:3, :3] = [[np.cos(theta), 0, np.sin(theta)], [0, 1, 0], [-np.sin(theta), 0, np.cos(theta)]]
    M[:3, 3] = t
    return M


def test_rays_agree_with_embree_with_per_ray_limits():
    V, F = _wavy_grid()
    rng = np.random.default_rng(np.random.SeedSequence(11))
    origins = rng.uniform([0, 0, -2], [10, 10, 2], (600, 3))
    directions = rng.normal(size=(600, 3))
    limit = rng.uniform(0.5, 3.0, 600)
    M = _rigid()
    moved = V @ M[:3, :3].T + M[:3, 3]
    cases = ((V, origins, directions), (moved, origins @ M[:3, :3].T + M[:3, 3], directions @ M[:3, :3].T))
    for mesh, o, d in cases:
        index = MeshIndex(mesh, F)
        t, face, normal = index.intersect(o, d, limit)
        t_ref, face_ref, normal_ref = RayCaster(mesh, F).intersect(o, d, limit)
        hit = np.isfinite(t_ref)
        assert 20 < hit.sum() < 590
        np.testing.assert_array_equal(np.isfinite(t), hit)
        np.testing.assert_allclose(t[hit], t_ref[hit], atol=1e-5)  # Embree is float32
        assert np.all(t[hit] <= limit[hit]) and np.all(face[~hit] == -1)
        np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", normal, normal_ref))[hit], 1.0, atol=1e-9)


def test_closest_points_against_brute_force_over_dense_samples():
    V, F = _wavy_grid(12)
    rng = np.random.default_rng(np.random.SeedSequence(12))
    query = rng.uniform([1, 1, -1], [9, 9, 2], (100, 3))
    M = _rigid(-0.7, (5.0, -1.0, 0.5))  # a rigid motion of mesh and queries leaves the distances
    index = MeshIndex(V @ M[:3, :3].T + M[:3, 3], F)
    dist, face, bary, closest = index.closest_points(query @ M[:3, :3].T + M[:3, 3])
    # dense barycentric samples of every triangle (in the unmoved frame): an upper bound close to the truth
    w = np.array([(i, j, 30 - i - j) for i in range(31) for j in range(31 - i)]) / 30.0
    samples = np.einsum("sk,fkd->fsd", w, V[F]).reshape(-1, 3)
    brute = np.sqrt(((query[:, None, :] - samples[None]) ** 2).sum(-1)).min(axis=1)
    assert np.all(dist <= brute + 1e-9) and np.all(brute - dist < 0.02)
    # the closest point lies in its face at those barycentrics
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", bary, (V @ M[:3, :3].T + M[:3, 3])[F[face]]), closest,
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(closest - (query @ M[:3, :3].T + M[:3, 3]), axis=1), dist, atol=1e-9)


def _take(seed=3, frames=5):
    """A wavy grid's triangles and a take of it: every vertex moved at random, a few triangles turned over."""
    rng = np.random.default_rng(seed)
    v, f = _wavy_grid(30)
    take = v[None] + rng.normal(0.0, 0.02, (frames, len(v), 3))
    take[2, f[100]] = take[2, f[100]][[1, 0, 2]]  # swap two corners' positions: that triangle folds over
    return v, f, take


def test_vertex_normals_against_trimesh_and_per_frame():
    """The area-weighted vertex normals (numpy) equal trimesh's angle-free area weighting computed its own way
    (a sparse face-vertex incidence times the face normals scaled by their areas), and the compiled per-frame
    kernel equals the numpy function on every frame, in float64 and float32."""
    import trimesh

    from usdface.geometry.query import vertex_normals, vertex_normals_frames

    v, f, take = _take()
    tm = trimesh.Trimesh(v, f, process=False)
    ref = tm.faces_sparse.dot(tm.face_normals * tm.area_faces[:, None])
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    np.testing.assert_allclose(vertex_normals(v, f), ref, atol=1e-12)
    want = np.array([vertex_normals(p, f) for p in take])
    np.testing.assert_allclose(vertex_normals_frames(take, f, np.float64), want, atol=1e-12)
    got32 = vertex_normals_frames(take.astype(np.float32), f)
    assert got32.dtype == np.float32 and np.abs(got32 - want).max() < 1e-5
    # a vertex of no triangle gets a zero normal, as numpy's does
    extra = np.concatenate([take, np.ones((len(take), 1, 3))], axis=1)
    assert (vertex_normals_frames(extra, f)[:, -1] == 0).all()
    assert vertex_normals_frames(np.zeros((0, len(v), 3)), f).shape == (0, len(v), 3)


def _reference_folds(take, v, f, turns=()):
    """numpy's folds (float64): cross products dotted with the rest normals, a lid's triangles against their rest
    normals turned about the eye's X axis by their vertices' mean theta (motion.quality.folded's definition)."""
    from scipy.spatial.transform import Rotation

    from usdface.motion import quality

    t = np.asarray(take, np.float64)
    n0 = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.cross(t[:, f[:, 1]] - t[:, f[:, 0]], t[:, f[:, 2]] - t[:, f[:, 0]])
    big = 0.5 * np.linalg.norm(n0, axis=1) > quality.MIN_AREA_MM2
    ref = np.broadcast_to(n0, n.shape).copy()
    for R, idx, theta in turns:
        slot = np.full(len(v), -1)
        slot[idx] = np.arange(len(idx))
        s = slot[f]
        tri = np.flatnonzero((s >= 0).any(axis=1))
        th = np.where(s[tri][None] >= 0, theta[:, np.maximum(s[tri], 0)], 0.0).mean(axis=2)  # (F, k)
        for i in range(len(t)):  # a loop over the frames: each turn by scipy's rotation about the eye's X
            turn = Rotation.from_rotvec(-th[i][:, None] * np.array([1.0, 0.0, 0.0])).as_matrix()  # (k, 3, 3)
            ref[i, tri] = np.einsum("ab,kbc,kc->ka", R, turn, n0[tri] @ R)
    return ((n * ref).sum(axis=2) <= 0) & big


def test_folds_against_a_plain_cross_product():
    """motion.quality.folded's compiled pass equals numpy's cross products dotted with the rest normals, with and
    without a lid's turn (a rotated eye frame, a turn checked with scipy's rotation), over more frames than one
    chunk (256), in float64 and in float32 (the motion stage's), and finds the triangle the take turned over."""
    from scipy.spatial.transform import Rotation

    from usdface.motion import quality

    v, f, take = _take(frames=300)
    want = _reference_folds(take, v, f)
    got = quality.folded(take, v, f)
    np.testing.assert_array_equal(got, want)
    assert got[2, 100] and got.sum() >= 1
    # a "lid": a few vertices turned by theta (up to 143 degrees: some verdicts turn) about the eye frame's X axis
    idx = np.unique(f[100:140])
    theta = np.linspace(0.0, 1.0, len(take))[:, None] * np.linspace(1.0, 2.5, len(idx))[None]
    R = Rotation.from_euler("xyz", [20.0, -35.0, 10.0], degrees=True).as_matrix()
    want_lid = _reference_folds(take, v, f, [(R, idx, theta)])
    np.testing.assert_array_equal(quality.folded(take, v, f, turns=[(R, idx, theta)]), want_lid)
    assert (want_lid != want).any()  # the turn changes the verdict somewhere: the case is not vacuous
    take32 = take.astype(np.float32)  # float32 frames: the same verdicts as numpy on the same values
    np.testing.assert_array_equal(quality.folded(take32, v, f, turns=[(R, idx, theta)]),
                                  _reference_folds(take32, v, f, [(R, idx, theta)]))


def test_the_kernels_compile_without_a_writable_cache():
    """Where numba finds no folder to write its cache to (a read-only installation, an unwritable HOME, no
    NUMBA_CACHE_DIR: here, no cache locator at all), the compiled kernels still load, uncached, and compute the
    same normals (numba raises "no locator available" for cache=True; the kernels fall back)."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent("""
        import numpy as np
        from numba.core import caching
        caching.CacheImpl._locator_classes = []  # as where nothing is writable
        from usdface.geometry.query import vertex_normals, vertex_normals_frames
        from usdface.motion import deform
        v = np.random.default_rng(0).normal(size=(40, 3)); f = np.array([[0, 1, 2], [1, 3, 2], [4, 5, 6]])
        assert np.allclose(vertex_normals_frames(v[None], f, np.float64)[0], vertex_normals(v, f), atol=1e-12)
        assert deform._numba_kernel() is not None
        W = np.eye(3, dtype=np.float32)
        d = deform.Deformer(W, np.eye(3)).displace(np.arange(9, dtype=np.float32).reshape(1, 3, 3))
        assert np.allclose(d[0], np.arange(9).reshape(3, 3))
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-3000:]
