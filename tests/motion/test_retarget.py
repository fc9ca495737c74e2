"""Retargeting through local surface frames against similarity scaling."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdface.errors import UsdFaceError
from usdface.motion import retarget


def test_retarget_between_faces_of_the_same_topology():
    from tests.motion.test_deform import _grid

    V, F = _grid(12)
    rng = np.random.default_rng(np.random.SeedSequence(20))
    tri = rng.choice(len(F), 30, replace=False)
    d = rng.normal(0, 2, (4, 30, 3))
    Bs = retarget.surface_frames(V, F, tri)
    # a similar face: exactly s R d
    R = Rotation.from_euler("y", 25, degrees=True).as_matrix()
    Vt = 1.3 * V @ R.T + 5
    out = retarget.retarget(d, Bs, retarget.surface_frames(Vt, F, tri))
    np.testing.assert_allclose(out, retarget.retarget_similarity(d, 1.3, R), atol=1e-9)
    # a face twice as wide: a displacement along the surface stretches with it, the normal part scales
    # with sqrt(area); similarity scaling (s = the mean scale) cannot do both
    A = np.diag([2.0, 1.0, 1.0])
    Vw = V @ A.T
    tangent = np.einsum("sij,fsj->fsi", Bs[:, :, :2], rng.normal(0, 1, (4, 30, 2)))
    out = retarget.retarget(tangent, Bs, retarget.surface_frames(Vw, F, tri))
    np.testing.assert_allclose(out, tangent @ A.T, atol=1e-9)
    base = retarget.retarget_similarity(tangent, np.sqrt(2.0))
    assert np.abs(base - tangent @ A.T).max() > 0.1


def _bumpy(n=30, size=90.0):
    from tests.motion.test_deform import _grid

    return _grid(n, size)


def test_local_maps_are_the_similarity_between_similar_faces():
    """J = s R at every sample when the target is a similarity of the source (points and normals alike)."""
    from usdface.geometry.query import vertex_normals

    V, F = _bumpy()
    R = Rotation.from_euler("xyz", [10, 35, -20], degrees=True).as_matrix()
    Vt = 0.8 * V @ R.T + [3.0, -40.0, 7.0]
    at = V[[200, 455, 610]] + [0.3, -0.2, 0.0]
    J = retarget.local_maps(V, vertex_normals(V, F), Vt, vertex_normals(Vt, F), at, 12.0)
    np.testing.assert_allclose(J, np.broadcast_to(0.8 * R, J.shape), atol=1e-9)


def test_local_maps_follow_a_stretch_and_a_smooth_warp():
    """On a plane stretched twice along x the tangent columns of J are the stretch exactly; on a smooth
    nonlinear warp of the bumpy sheet J applied to tangent vectors is the warp's Jacobian (by central
    differences) to 2 %, where one global similarity is off by 15 % and more."""
    from usdface.geometry.query import vertex_normals

    V, F = _bumpy()
    flat = V * [1, 1, 0]
    A = np.diag([2.0, 1.0, 1.0])
    at = flat[[400, 470]]
    J = retarget.local_maps(flat, vertex_normals(flat, F), flat @ A.T, vertex_normals(flat @ A.T, F), at, 15.0)
    np.testing.assert_allclose(J[:, :, :2], np.broadcast_to(A[:, :2], (2, 3, 2)), atol=1e-9)

    def warp(x):  # a smooth warp: stretch growing along x, a shear in y, a lift
        return np.c_[x[:, 0] + 0.004 * x[:, 0] ** 2, x[:, 1] + 0.2 * x[:, 0], x[:, 2] + 0.01 * x[:, 1] ** 1.5]

    Vt = warp(V)
    k = [380, 425, 500]
    J = retarget.local_maps(V, vertex_normals(V, F), Vt, vertex_normals(Vt, F), V[k], 8.0)
    n = vertex_normals(V, F)[k]
    t1 = np.cross(n, [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    h = 1e-4
    jac = (warp(V[k] + h * t1) - warp(V[k] - h * t1)) / (2 * h)
    got = np.einsum("sij,sj->si", J, t1)
    assert (np.linalg.norm(got - jac, axis=1) / np.linalg.norm(jac, axis=1)).max() < 0.02
    s = np.sqrt(((Vt - Vt.mean(0)) ** 2).sum() / ((V - V.mean(0)) ** 2).sum())
    assert (np.linalg.norm(s * t1 - jac, axis=1) / np.linalg.norm(jac, axis=1)).min() > 0.15


def test_correspondence_through_the_shared_topology():
    """Source vertex -> target vertex of the same fitted-face index; -1 where either side has none."""
    src = np.array([0, 1, 2, 3, -1, 5])
    tgt = np.array([5, 3, -1, 0, 1, 7])
    np.testing.assert_array_equal(retarget.correspondence(src, tgt), [3, 4, -1, 1, -1, 0])
    assert (retarget.face_ids({}, 4) == np.arange(4)).all()
    np.testing.assert_array_equal(retarget.face_ids({"fromFace": np.array([2.0, -1.0])}, 2), [2, -1])


def test_transfer_between_similar_faces_is_the_similarity():
    """Markers registered on a source face that is a similarity of the target: their sample points carried to
    the same places on the target and their displacements multiplied by s R (the transfer's maps)."""
    from dataclasses import replace

    from usdface.motion import drive, register

    V, F = _bumpy()
    R = Rotation.from_euler("y", 20, degrees=True).as_matrix()
    Vs = 1.25 * V @ R.T + [10.0, 0.0, -3.0]
    rng = np.random.default_rng(np.random.SeedSequence(21))
    tri = rng.choice(len(F), 12, replace=False)
    bary = rng.dirichlet([2, 2, 2], 12)
    on_s = np.einsum("kc,kcj->kj", bary, Vs[F[tri]])
    samples, dist, t_s, b_s = register.project_to_surface(on_s, Vs, F)
    reg = drive.Registration(used=np.arange(12), rest=on_s, scale=1.0, rotation=np.eye(3), translation=np.zeros(3),
                             samples=samples, distance=dist, corners=F[t_s], bary=b_s, feature_rms=0.0)
    out = drive.transfer(reg, Vs, F, np.arange(len(V)), V, F, 12.0, [f"m{i}" for i in range(12)], "test")
    np.testing.assert_allclose(out.registration.samples, np.einsum("kc,kcj->kj", bary, V[F[tri]]), atol=1e-9)
    d = rng.normal(0, 2, (3, 12, 3))
    np.testing.assert_allclose(out.carry(d), d @ R / 1.25, atol=1e-9)  # d_t = R^T d_s / s
    # a marker on a triangle whose corners have no index in the shared topology (the orbit skin) is carried by
    # the similarity between the faces: here exact
    lost = np.arange(len(V))
    lost[F[tri[4]]] = -1
    out = drive.transfer(replace(reg), Vs, F, lost, V, F, 12.0, [f"m{i}" for i in range(12)], "test")
    np.testing.assert_allclose(out.registration.samples[4], np.einsum("c,cj->j", bary[4], V[F[tri[4]]]), atol=1e-6)
    # ... and refused, by name, where that lands far from this face (a hole in it there)
    hole = np.linalg.norm(V[F].mean(axis=1) - out.registration.samples[4], axis=1) > 12.0
    with pytest.raises(UsdFaceError, match="no corresponding vertex, [0-9.]+ mm from it"):
        drive.transfer(replace(reg), Vs, F, lost, V, F[hole], 12.0, [f"m{i}" for i in range(12)], "test")


def test_a_patch_too_small_for_a_local_map_takes_the_fallback():
    """Fewer than three points within the radius leave J open: such a sample takes the fallback (the similarity
    between the faces), the others their own maps."""
    from usdface.geometry.query import vertex_normals

    V, F = _bumpy()
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    Vt = 1.1 * V @ R.T
    far = np.array([[1000.0, 1000.0, 0.0]])  # no vertex within the radius
    at = np.r_[V[[300]], far]
    J = retarget.local_maps(V, vertex_normals(V, F), Vt, vertex_normals(Vt, F), at, 5.0, fallback=2.0 * np.eye(3))
    np.testing.assert_allclose(J[0], 1.1 * R, atol=1e-9)
    np.testing.assert_array_equal(J[1], 2.0 * np.eye(3))
