"""Spatial queries on triangle meshes, with compiled BVHs only (libigl's AABB tree, Embree).

No Python loop over points or rays: every function takes whole arrays.
"""

from __future__ import annotations

import numpy as np


def longest_side(points) -> float:
    """The longest side of the axis-aligned bounding box of ``points`` (N, 3), in their units (0 when empty)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    return float(np.ptp(pts, axis=0).max()) if len(pts) else 0.0


def size_ratio(points, reference) -> float:
    """:func:`longest_side` of ``points`` ((N, 3)) over that of ``reference`` ((M, 3)): 1 when both are
    point-like, inf when only the reference is."""
    a, b = longest_side(points), longest_side(reference)
    if b == 0.0:
        return 1.0 if a == 0.0 else float("inf")
    return a / b


def closest_points(points, vertices, faces):
    """Exact closest points on a triangle mesh (libigl's AABB tree).

    Parameters
    ----------
    points : (N, 3) float array
        Query points.
    vertices : (V, 3) float array
    faces : (F, 3) int array

    Returns
    -------
    dist : (N,) float64 array
        Euclidean distance to the mesh.
    face : (N,) int64 array
        Index of the triangle holding the closest point.
    bary : (N, 3) float64 array
        Barycentric coordinates of the closest point in that triangle.
    closest : (N, 3) float64 array
        The closest points.
    """
    import igl

    points = np.ascontiguousarray(points, dtype=np.float64)
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    sqd, face, closest = igl.point_mesh_squared_distance(points, vertices, faces)
    face = np.asarray(face, dtype=np.int64)
    bary = barycentric(closest, vertices[faces[face, 0]], vertices[faces[face, 1]], vertices[faces[face, 2]])
    return np.sqrt(np.maximum(sqd, 0.0)), face, bary, np.asarray(closest)


def barycentric(p, a, b, c):
    """Barycentric coordinates of points ``p`` in triangles ``(a, b, c)``, all (N, 3); returns (N, 3).

    Degenerate triangles give the coordinates of the nearest vertex-ish split (1/3 each)
    rather than NaN.
    """
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = np.abs(den) > 1e-300
    safe = np.where(ok, den, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / safe, 1.0 / 3.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / safe, 1.0 / 3.0)
    return np.stack([1.0 - v - w, v, w], axis=1)


def face_normals(vertices, faces):
    """Unit normals (F, 3) of triangles (counter-clockwise = outward); zero for degenerate triangles."""
    v = np.asarray(vertices, dtype=np.float64)
    n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def vertex_normals(vertices, faces):
    """Area-weighted unit vertex normals (V, 3) of a triangle mesh: each vertex's sum over its triangles
    (a, b, c) of (b - a) x (c - a), normalised (zero where the sum is zero)."""
    v = np.asarray(vertices, dtype=np.float64)
    n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    corners = np.asarray(faces, dtype=np.int64).ravel()
    per_corner = np.repeat(n, 3, axis=0)
    out = np.stack([np.bincount(corners, per_corner[:, c], minlength=len(v)) for c in range(3)], axis=1)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def vertex_normals_frames(frames, faces, dtype=np.float32):
    """:func:`vertex_normals` of every frame of a take (F, V, 3) sharing ``faces`` (T, 3): (F, V, 3) of ``dtype``,
    summed in float64 (a compiled pass per frame, the frames over the cores: usdface.geometry._frames)."""
    from usdface.geometry._frames import vertex_normals_frames as kernel

    frames = np.asarray(frames)
    if frames.dtype not in (np.float32, np.float64):
        frames = frames.astype(np.float64)
    out = np.empty(frames.shape, dtype)
    if frames.size:
        kernel(np.ascontiguousarray(frames), np.ascontiguousarray(faces, np.int64).reshape(-1, 3), out)
    return out


def eyeball_radius(directions, globe_radius, cornea_radius, cornea_offset):
    """Distance from the globe's centre to an eyeball's surface (globe and corneal cap) along rays.

    Parameters
    ----------
    directions : (N, 3) float array
        Unit eye-local directions (optical axis +Z).
    globe_radius, cornea_radius, cornea_offset : float, mm
        The cornea is the sphere of ``cornea_radius`` centred ``cornea_offset`` in front of the globe's centre.

    Returns
    -------
    (N,) float64 array: ``max(globe_radius, t)`` where ``t`` is the ray's exit from the cornea sphere.
    """
    dz = np.asarray(directions, np.float64)[:, 2] * cornea_offset
    disc = dz ** 2 - cornea_offset ** 2 + cornea_radius ** 2
    t = np.where(disc >= 0, dz + np.sqrt(np.maximum(disc, 0.0)), 0.0)
    return np.maximum(globe_radius, t)


def eyeball_distance_local(local, globe_radius, cornea_radius, cornea_offset):
    """Signed distance (mm, negative inside) from eye-local points (..., 3) to an eyeball: the union of the
    globe and the corneal sphere ``cornea_offset`` in front of it (the smaller of the two balls' distances)."""
    local = np.asarray(local, np.float64)
    d_globe = np.linalg.norm(local, axis=-1) - globe_radius
    d_cornea = np.linalg.norm(local - [0.0, 0.0, cornea_offset], axis=-1) - cornea_radius
    return np.minimum(d_globe, d_cornea)


class MeshIndex:
    """One search structure (libigl's AABB tree) over a triangle mesh, for closest points and first hits.

    Built once and shared by every query on the same mesh (the fit's scan: displacement rays and
    the error map), instead of one tree per query.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    """

    def __init__(self, vertices, faces):
        import igl

        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64)
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.faces)

    def closest_points(self, points):
        """As :func:`closest_points` (dist, face, bary, closest), with this tree."""
        p = np.ascontiguousarray(points, dtype=np.float64)
        sqd, face, closest = self._tree.squared_distance(self.vertices, self.faces, p)
        face = np.asarray(face, dtype=np.int64)
        f = self.faces[face]
        bary = barycentric(closest, self.vertices[f[:, 0]], self.vertices[f[:, 1]], self.vertices[f[:, 2]])
        return np.sqrt(np.maximum(sqd, 0.0)), face, bary, np.asarray(closest)

    def intersect(self, origins, directions, max_distance=np.inf):
        """First hits, as :meth:`RayCaster.intersect` (t, face, normal; ``inf`` / -1 / 0 where none)."""
        o = np.ascontiguousarray(origins, dtype=np.float64)
        d = np.ascontiguousarray(directions, dtype=np.float64)
        limit = np.broadcast_to(np.asarray(max_distance, np.float64), (len(o),))
        face, t, _ = self._tree.intersect_ray_first(self.vertices, self.faces, o, d, float(np.max(limit, initial=0.0)))
        face = np.asarray(face, np.int64)
        t = np.asarray(t, np.float64)
        hit = (face >= 0) & (t <= limit)  # the first hit is the nearest: beyond a ray's own limit, no hit
        face = np.where(hit, face, -1)
        normal = np.zeros((len(o), 3))
        normal[hit] = face_normals(self.vertices, self.faces[face[hit]])
        return np.where(hit, t, np.inf), face, normal


class RayCaster:
    """First-hit ray queries against a triangle mesh with Embree (float32, releases the GIL).

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    """

    def __init__(self, vertices, faces):
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcs.EmbreeScene()
        self._mesh = TriangleMesh(self._scene, np.ascontiguousarray(vertices, dtype=np.float32),
                                  np.ascontiguousarray(faces, dtype=np.int32))

    def intersect(self, origins, directions, max_distance=np.inf):
        """Cast rays; returns ``(t, face, normal)``.

        Parameters
        ----------
        origins, directions : (N, 3) float arrays (directions need not be unit; ``t`` is in their units)
        max_distance : float or (N,) array

        Returns
        -------
        t : (N,) float64 array, ``inf`` where nothing was hit within ``max_distance``
        face : (N,) int64 array, -1 where nothing was hit
        normal : (N, 3) float64 array, unit geometric normal of the hit triangle (zero where none)
        """
        origins = np.ascontiguousarray(origins, dtype=np.float32)
        directions = np.ascontiguousarray(directions, dtype=np.float32)
        dists = np.broadcast_to(np.asarray(max_distance, dtype=np.float32), (len(origins),)).copy()
        dists[~np.isfinite(dists)] = np.float32(1e37)
        res = self._scene.run(origins, directions, dists=dists, output=1)
        face = np.asarray(res["primID"], dtype=np.int64)
        hit = face >= 0
        t = np.where(hit, np.asarray(res["tfar"], dtype=np.float64), np.inf)
        ng = np.asarray(res["Ng"], dtype=np.float64)
        length = np.linalg.norm(ng, axis=1, keepdims=True)
        normal = np.divide(ng, length, out=np.zeros_like(ng), where=length > 0)
        return t, face, normal

    def occluded(self, origins, directions, max_distance=np.inf):
        """Occlusion rays (Embree's any-hit query: no hit point, no normal; about twice as fast as
        :meth:`intersect` through this wrapper): (N,) bool, True where something lies along the ray
        within ``max_distance`` (in units of ``directions``, which need not be unit)."""
        origins = np.ascontiguousarray(origins, dtype=np.float32)
        directions = np.ascontiguousarray(directions, dtype=np.float32)
        dists = np.broadcast_to(np.asarray(max_distance, dtype=np.float32), (len(origins),)).copy()
        dists[~np.isfinite(dists)] = np.float32(1e37)
        if len(origins) == 0:
            return np.zeros(0, bool)
        return np.asarray(self._scene.run(origins, directions, dists=dists, query="OCCLUDED")) >= 0
