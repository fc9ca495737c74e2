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
