"""Section 4.1's deformation: weights, the sample matrix and its clamped inverse, side tags, the Deformer."""

import numpy as np
import pytest
import scipy.sparse as sp

from usdface.motion import deform


def _grid(n=40, size=100.0):
    """A smooth bumpy sheet (n*n vertices, 2(n-1)^2 triangles), mm."""
    u = np.linspace(0, size, n)
    x, y = np.meshgrid(u, u)
    z = 5 * np.sin(x / 30) * np.cos(y / 40)
    V = np.c_[x.ravel(), y.ravel(), z.ravel()]
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    F = np.r_[np.c_[a, a + 1, a + n], np.c_[a + 1, a + n + 1, a + n]]
    return V, F


def test_raised_cosine():
    x = np.array([0.0, 0.5, 1.0, 2.0, 0.25])
    np.testing.assert_allclose(deform.raised_cosine(x), [1.0, 0.5, 0.0, 0.0, 0.5 + 0.5 * np.cos(np.pi / 4)],
                               atol=1e-7)


def test_weights_match_brute_force():
    rng = np.random.default_rng(np.random.SeedSequence(1))
    P = rng.uniform(0, 50, (300, 3))
    S = rng.uniform(0, 50, (25, 3))
    S[0] = P[7]  # a sample exactly on a vertex
    vs = rng.integers(-1, 2, 300).astype(np.int8)
    ss = rng.integers(-1, 2, 25).astype(np.int8)
    taper = rng.uniform(0, 1, 300)
    r = 12.0
    W = deform.control_weights(P, S, r, vs, ss, taper).toarray()
    ref = np.zeros((300, 25))
    for i in range(300):
        for j in range(25):
            d = np.sqrt(((P[i] - S[j]) ** 2).sum()) / r
            a = 0.5 + 0.5 * np.cos(np.pi * d) if d < 1 else 0.0
            if ss[j] != 0 and vs[i] == -ss[j]:
                a = 0.0
            ref[i, j] = a
        nz = (ref[i] > 0).sum()
        if nz > 1:
            ref[i] /= ref[i].sum()
        ref[i] *= taper[i]
    np.testing.assert_allclose(W, ref, atol=1e-6)
    assert W[7, 0] > 0


def test_inverse_reproduces_samples_and_clamp():
    V, F = _grid()
    rng = np.random.default_rng(np.random.SeedSequence(2))
    S = V[rng.choice(len(V), 60, replace=False)]
    r = 25.0
    field = lambda X: np.c_[2 * np.sin(X[:, 0] / 25), np.cos(X[:, 1] / 30), 0.5 * np.sin((X[:, 0] + X[:, 1]) / 40)]  # noqa: E731
    p = field(S)
    A = deform.sample_matrix(S, r)
    Ainv = deform.clamped_inverse(A, np.inf)
    W = deform.control_weights(S, S, r)
    # the surface through the controls, evaluated at the samples, reproduces them (unclamped)
    assert np.abs(W.toarray() @ (Ainv @ p) - p).max() < 1e-4
    Ac = deform.clamped_inverse(A, 1.5)
    assert np.linalg.svd(Ac, compute_uv=False).max() <= 1.5 + 1e-9
    resid = np.abs(A @ (Ac @ p) - p).max()
    print(f"clamped M=1.5 marker residual {resid:.3f} mm, cond(A) {np.linalg.cond(A):.1f}")
    # the plain inverse satisfies A Ainv = I where A is invertible
    np.testing.assert_allclose(A @ Ainv, np.eye(60), atol=1e-8)


def test_deformer_matches_dense_and_handles_gaps():
    rng = np.random.default_rng(np.random.SeedSequence(3))
    V = rng.uniform(0, 100, (2000, 3)).astype(np.float64)
    S = V[rng.choice(2000, 40, replace=False)]
    r = 30.0
    A = deform.sample_matrix(S, r)
    Ainv = deform.clamped_inverse(A, 1.5)
    W = deform.control_weights(V, S, r)
    P = rng.standard_normal((70, 40, 3)).astype(np.float32)
    d = deform.Deformer(W, Ainv, A=A, chunk=16)
    D = d.displace(P)
    ref = np.einsum("vs,fsk->fvk", W.toarray(), np.einsum("st,ftk->fsk", Ainv, P))
    np.testing.assert_allclose(D, ref, atol=1e-4)
    # a gap: the missing marker is filled from the present ones through the same weights, so a field the
    # present markers reproduce is unchanged when one marker is missing
    smooth = np.broadcast_to(np.array([1.0, -2.0, 0.5], np.float32), (1, 40, 3)).copy()
    Ainf = deform.clamped_inverse(A, np.inf)
    dg = deform.Deformer(W, Ainf, A=A, M=np.inf)
    full = dg.displace(smooth)
    gap = smooth.copy()
    miss = int(np.argmax((A > 0).sum(axis=1)))  # a marker with present neighbours within r
    gap[0, miss] = np.nan
    filled = dg.displace(gap)
    assert np.isfinite(filled).all()
    # the constant field: the filled marker is (nearly) the constant, the result close to the full one
    assert np.abs(filled - full).max() < 0.05 * np.abs(full).max() + 1e-3
    # the fill step itself: the missing p_m is what the present markers' surface gives there
    keep = np.arange(40) != miss
    q = dg.gap_inverse(keep) @ np.nan_to_num(gap[0], nan=0.0)
    np.testing.assert_allclose((A @ q)[keep], smooth[0, keep], atol=1e-3)


def test_scipy_fallback_equals_kernel(monkeypatch):
    rng = np.random.default_rng(np.random.SeedSequence(4))
    W = sp.random(500, 30, density=0.2, random_state=5, format="csr", dtype=np.float32)
    d = deform.Deformer(W, np.eye(30))
    P = rng.standard_normal((5, 30, 3)).astype(np.float32)
    a = d.displace(P).copy()
    monkeypatch.setattr(deform, "_KERNEL", False)
    np.testing.assert_allclose(d.displace(P), a, atol=1e-5)


def _read_face(path):
    from pxr import Usd, UsdGeom

    from usdface.usd import mesh as usdmesh

    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath("/Face/Skin/Mesh")
    points, faces, _, _ = usdmesh.read_mesh_arrays(UsdGeom.Mesh(prim))
    features, pairs = usdmesh.read_face_structure(prim)
    return points, np.asarray(faces).reshape(-1, 3), features, pairs


@pytest.fixture(scope="module")
def real_face():
    """The demo's stitched rest face (the eyes stage's product, as the session's shared demo build recorded it)."""
    import shared

    return _read_face(shared.demo()["eyes"])


def test_side_tags_on_real_face(real_face):
    points, faces, features, pairs = real_face
    tags = deform.side_tags(points, features, pairs, faces=faces)
    M, R, L = deform.MOUTH, deform.EYE_R, deform.EYE_L
    assert tags[features["labiale_superius"]] == M and tags[features["labiale_inferius"]] == -M
    assert tags[features["pogonion"]] == -M and tags[features["subnasale"]] == M
    for code, s in ((R, "r"), (L, "l")):
        assert tags[features[f"palpebrale_superius_{s}"]] == code
        assert tags[features[f"palpebrale_inferius_{s}"]] == -code
    # topological: no mesh edge joins 'above' to 'below' of the same region (the openings separate them)
    e = np.r_[faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]
    a, b = tags[e[:, 0]].astype(int), tags[e[:, 1]].astype(int)
    assert not ((a != 0) & (a == -b)).any()
    # the rule: controls above the mouth never move vertices below it
    rng = np.random.default_rng(np.random.SeedSequence(6))
    samples = points[rng.choice(len(points), 120, replace=False)]
    samples = np.r_[samples, points[[features["labiale_superius"], features["labiale_inferius"]]]]
    ss = deform.side_tags(points, features, pairs, faces=faces, query=samples)
    W = deform.control_weights(points, samples, 20.0, tags, ss).tocoo()
    vs, st = tags[W.row].astype(int), ss[W.col].astype(int)
    assert not ((st != 0) & (vs == -st)).any()
    # the upper lip's control reaches the upper lip but not the lower one 1-2 mm away
    up = len(samples) - 2
    Wd = W.tocsr()
    assert Wd[features["labiale_inferius"], up] == 0 and Wd[features["labiale_superius"], up] > 0
