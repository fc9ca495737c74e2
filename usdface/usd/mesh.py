"""Reading and writing meshes: Loop control meshes with sharp edges, render meshes, FaceMeshAPI.

Arrays cross the boundary with ``Vt.*Array.FromNumpy`` and ``np.asarray``;
there is no per-element loop. Sharp edges are authored as
``creaseIndices/creaseLengths/creaseSharpnesses``: one crease per sharp chain,
sharpness 10 (infinitely sharp, ``UsdGeom.Mesh.SHARPNESS_INFINITE``).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError
from usdface.geometry.facemesh import FaceMesh
from usdface.usd import schema

#: Sharpness at or above which USD (OpenSubdiv) treats an edge as infinitely sharp.
INFINITELY_SHARP = 10.0


@dataclass
class LoopMeshData:
    """A Loop ``UsdGeomMesh`` read from a stage.

    Attributes
    ----------
    path : str
        Prim path.
    points : (V, 3) float64 array
    faces : (F, 3) int64 array
    sharp_edges : (S, 2) int64 array
        Infinitely sharp edges, sorted pairs.
    uv : (N, 2) float64 array or None
        ``primvars:st`` values.
    uv_indices : (F, 3) int64 array or None
        Face-varying index of each face corner into ``uv`` (None when ``uv`` is per vertex).
    face : FaceMesh or None
        The usdface structure when the prim has ``FaceMeshAPI``.
    """

    path: str
    points: np.ndarray
    faces: np.ndarray
    sharp_edges: np.ndarray
    uv: np.ndarray | None = None
    uv_indices: np.ndarray | None = None
    face: FaceMesh | None = None


def sharp_chains(sharp_edges: np.ndarray) -> list[np.ndarray]:
    """Split sharp edges into vertex chains (paths and loops) for authoring as creases.

    Parameters
    ----------
    sharp_edges : (S, 2) int array

    Returns
    -------
    list of (k,) int64 arrays
        Each chain's vertices in order; a closed loop repeats its first vertex at the end.
        Vertices where three or more sharp edges meet end chains.
    """
    # Chains are few and short (a handful per face); this walks edges, not mesh elements.
    edges = [tuple(map(int, e)) for e in np.asarray(sharp_edges).reshape(-1, 2)]
    adj: dict[int, list[int]] = {}
    for a, b in edges:
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    unused = {frozenset(e) for e in edges}
    chains = []

    def walk(start, nxt):
        chain = [start, nxt]
        unused.discard(frozenset((start, nxt)))
        while len(adj[chain[-1]]) == 2:
            cand = [v for v in adj[chain[-1]] if frozenset((chain[-1], v)) in unused]
            if not cand:
                break
            unused.discard(frozenset((chain[-1], cand[0])))
            chain.append(cand[0])
        return chain

    for v in sorted(adj, key=lambda v: (len(adj[v]) == 2, v)):
        for w in adj[v]:
            if frozenset((v, w)) in unused:
                chains.append(np.array(walk(v, w), dtype=np.int64))
    return chains


def _define_triangle_mesh(stage, prim_path, points, faces, scheme):
    """Define a right-handed triangle ``UsdGeomMesh`` with points, topology, extent and subdivision scheme."""
    from pxr import Gf, UsdGeom, Vt

    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    mesh = UsdGeom.Mesh.Define(stage, prim_path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.astype(np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(scheme)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    lo, hi = points.min(axis=0), points.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    return mesh


def write_loop_mesh(stage, prim_path: str, points, faces, sharp_edges=None, uv=None, uv_indices=None):
    """Define a Loop subdivision ``UsdGeomMesh`` at ``prim_path``.

    Parameters
    ----------
    points : (V, 3) float array
    faces : (F, 3) int array
    sharp_edges : (S, 2) int array, optional
        Infinitely sharp edges.
    uv : (V, 2) or (N, 2) float array, optional
        Texture coordinates, authored as face-varying ``primvars:st`` (indexed).
    uv_indices : (F, 3) int array, optional
        Index of each face corner into ``uv``; default: ``faces`` (one UV per vertex).

    Returns
    -------
    pxr.UsdGeom.Mesh
    """
    from pxr import UsdGeom, Vt

    mesh = _define_triangle_mesh(stage, prim_path, points, faces, UsdGeom.Tokens.loop)
    # Boundary edges sharp, boundary vertices with one face not corners: the rules of loop.py.
    mesh.CreateInterpolateBoundaryAttr(UsdGeom.Tokens.edgeOnly)
    # usdface refines face-varying UVs linearly; tell OpenSubdiv clients to do the same.
    mesh.CreateFaceVaryingLinearInterpolationAttr(UsdGeom.Tokens.all)
    if sharp_edges is not None and len(sharp_edges):
        chains = sharp_chains(sharp_edges)
        mesh.CreateCreaseIndicesAttr(Vt.IntArray.FromNumpy(np.concatenate(chains).astype(np.int32)))
        mesh.CreateCreaseLengthsAttr(Vt.IntArray.FromNumpy(np.array([len(c) for c in chains], np.int32)))
        mesh.CreateCreaseSharpnessesAttr(Vt.FloatArray.FromNumpy(np.full(len(chains), INFINITELY_SHARP, np.float32)))
    if uv is not None:
        _write_st(mesh, uv, faces if uv_indices is None else uv_indices)
    return mesh


def _write_st(mesh, uv, uv_indices):
    from pxr import Sdf, UsdGeom, Vt

    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                  UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec2fArray.FromNumpy(np.asarray(uv, dtype=np.float32).reshape(-1, 2)))
    pv.SetIndices(Vt.IntArray.FromNumpy(np.asarray(uv_indices, dtype=np.int32).ravel()))


def write_render_mesh(stage, prim_path: str, points, faces, uv=None, uv_indices=None, normals=None,
                      primvars: dict | None = None):
    """Define a polygonal (``subdivisionScheme = none``) triangle mesh at ``prim_path``.

    Parameters
    ----------
    points : (V, 3) float array
    faces : (F, 3) int array
    uv, uv_indices : as in :func:`write_loop_mesh`
    normals : (V, 3) float array, optional
        Vertex normals (authored with ``vertex`` interpolation).
    primvars : dict of str to (V,) or (V, k) float array, optional
        Extra per-vertex float primvars (e.g. ``displacement``, ``fitError``).
    """
    from pxr import Sdf, UsdGeom, Vt

    mesh = _define_triangle_mesh(stage, prim_path, points, faces, UsdGeom.Tokens.none)
    if normals is not None:
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(normals, np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    if uv is not None:
        _write_st(mesh, uv, faces if uv_indices is None else uv_indices)
    api = UsdGeom.PrimvarsAPI(mesh)
    for name, values in (primvars or {}).items():
        values = np.asarray(values, dtype=np.float32)
        if values.ndim == 1:
            pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
            pv.Set(Vt.FloatArray.FromNumpy(values))
        elif values.shape[1] == 3:
            pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.Float3Array, UsdGeom.Tokens.vertex)
            pv.Set(Vt.Vec3fArray.FromNumpy(values))
        else:
            raise ValueError(f"primvar {name}: unsupported shape {values.shape}")
    return mesh


def apply_face_api(mesh, face: FaceMesh, role: str = "control", level: int = 0) -> None:
    """Apply ``FaceMeshAPI`` to a mesh and author the face structure (features, lip pairs)."""
    from pxr import Vt

    prim = mesh.GetPrim()
    if not prim.ApplyAPI(schema.FACE_MESH_API):
        raise RuntimeError("FaceMeshAPI is not registered (usdface must be imported before any stage is opened)")
    names = sorted(face.features)
    prim.GetAttribute("usdface:meshRole").Set(role)
    prim.GetAttribute("usdface:subdivisionLevel").Set(int(level))
    prim.GetAttribute("usdface:featureNames").Set(Vt.TokenArray(names))
    prim.GetAttribute("usdface:featureIndices").Set(Vt.IntArray([face.features[n] for n in names]))
    prim.GetAttribute("usdface:lipPairs").Set(Vt.Vec2iArray.FromNumpy(face.lip_pairs.astype(np.int32).reshape(-1, 2)))


def authored_value(attr, time=None, source: str | os.PathLike | None = None):
    """The value of ``attr`` at ``time`` (default: its default value, else its earliest time sample),
    checked against the attribute's type.

    An animated mesh may author its points only as time samples; at the default time it then shows
    its first sample. Returns None when nothing is authored; raises :class:`UsdFaceError` (naming
    ``source`` and the attribute) for a value of the wrong type (``string faceVertexIndices``).
    """
    from pxr import Usd

    from usdface.usd import reading

    if not attr:
        return None
    default = time is None or time == Usd.TimeCode.Default()
    try:  # cannot fail on a stage from open_stage (it read every value once); others may be corrupt
        value = attr.Get(Usd.TimeCode.Default() if default else time)
        if value is None and default and attr.GetNumTimeSamples():
            value = attr.Get(Usd.TimeCode.EarliestTime())
    except reading.USD_EXCEPTIONS as exc:
        raise UsdFaceError(f"cannot read {attr.GetPath()}: {reading.tf_detail(exc)}", source) from None
    if value is None:
        return None
    expected = reading.python_type(attr.GetTypeName())
    if expected is None:  # a type USD does not know (an UnregisteredValue): nothing can read it
        raise UsdFaceError(f"{attr.GetPath()} has a value of unknown type {attr.GetTypeName()}", source)
    if not isinstance(value, expected):
        raise UsdFaceError(f"{attr.GetPath()} is {reading.describe(value)}, not {attr.GetTypeName()}", source)
    return value


def _attr_array(prim, name, dtype, source=None):
    value = authored_value(prim.GetAttribute(name), source=source)
    return None if value is None else np.asarray(value, dtype=dtype)


def read_face_structure(prim, source: str | os.PathLike | None = None) -> tuple[dict[str, int], np.ndarray] | None:
    """Features and lip pairs authored by ``FaceMeshAPI``, or None when the prim lacks it."""
    if not prim.HasAPI(schema.FACE_MESH_API):
        return None
    names = authored_value(prim.GetAttribute("usdface:featureNames"), source=source) or []
    idx = _attr_array(prim, "usdface:featureIndices", np.int64, source)
    idx = np.zeros(0, np.int64) if idx is None else idx
    if len(names) != len(idx):
        raise UsdFaceError(f"{prim.GetPath()}: usdface:featureNames and usdface:featureIndices differ in length "
                           f"({len(names)} vs {len(idx)})", source)
    pairs = _attr_array(prim, "usdface:lipPairs", np.int64, source)
    pairs = np.zeros((0, 2), np.int64) if pairs is None else pairs.reshape(-1, 2)
    return dict(zip(map(str, names), map(int, idx))), pairs


#: No coordinate of a face's mesh lies farther from its prim's origin than this (a kilometre): beyond it a
#: float32 point no longer holds a tenth of a millimetre, and the mesh is in other units or corrupt.
MAX_COORDINATE_MM = 1e6


def check_points(points, n: int, where: str, source=None, when: str = "") -> np.ndarray:
    """``points`` as a (n, 3) float64 array, or :class:`UsdFaceError` if it has another length,
    NaN or infinite values, or coordinates beyond :data:`MAX_COORDINATE_MM`."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) != n:
        raise UsdFaceError(f"mesh {where}: points{when} have {len(points)} entries, not {n}", source)
    if not np.isfinite(points).all():
        bad = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
        raise UsdFaceError(f"mesh {where} has NaN or infinite points{when} (point {bad} and "
                           f"{int((~np.isfinite(points).all(axis=1)).sum()) - 1} more)", source)
    far = np.abs(points).max(axis=1) > MAX_COORDINATE_MM if len(points) else np.zeros(0, bool)
    if far.any():
        bad = int(np.flatnonzero(far)[0])
        raise UsdFaceError(f"mesh {where} has points{when} {np.abs(points[bad]).max():.3g} mm from its origin "
                           f"(point {bad} and {int(far.sum()) - 1} more; at most {MAX_COORDINATE_MM:g} mm: another "
                           f"unit, or corrupt values)", source)
    return points


def check_topology(counts, indices, n_points: int, where: str, source=None) -> None:
    """Raise :class:`UsdFaceError` unless ``counts`` (F,) are all at least 3 and add up to the
    ``indices``, and every index names one of the ``n_points`` points."""
    if (counts < 3).any():
        bad = int(np.flatnonzero(counts < 3)[0])
        raise UsdFaceError(f"mesh {where}: {int((counts < 3).sum())} faceVertexCounts are below 3 (face {bad} has "
                           f"{int(counts[bad])})", source)
    if counts.sum() != len(indices):
        raise UsdFaceError(f"mesh {where}: faceVertexCounts add up to {int(counts.sum())} but there are "
                           f"{len(indices)} faceVertexIndices", source)
    if len(indices) and indices.min() < 0:
        raise UsdFaceError(f"mesh {where}: {int((indices < 0).sum())} faceVertexIndices are negative "
                           f"(e.g. {int(indices.min())})", source)
    if len(indices) and indices.max() >= n_points:
        raise UsdFaceError(f"mesh {where}: faceVertexIndices reach vertex {int(indices.max())} but there are "
                           f"{n_points} points (0..{n_points - 1})", source)


def read_polygons(mesh, time=None, source: str | os.PathLike | None = None):
    """Points and polygons of a ``UsdGeomMesh`` at ``time``, checked (any polygon sizes).

    At the default time a mesh whose points are only time-sampled shows its earliest sample.
    Raises :class:`UsdFaceError` (naming ``source``) for a mesh without points or faces, values of
    the wrong type, NaN or infinite points, faces of fewer than 3 vertices, counts that do not add
    up to the indices, or indices outside the points.

    Returns
    -------
    points : (V, 3) float64, counts : (F,) int64 faceVertexCounts, indices : (sum(counts),) int64 faceVertexIndices
    """
    where = f"{mesh.GetPath()}"
    points = authored_value(mesh.GetPointsAttr(), time, source)
    counts = authored_value(mesh.GetFaceVertexCountsAttr(), time, source)
    indices = authored_value(mesh.GetFaceVertexIndicesAttr(), time, source)
    if points is None or counts is None or indices is None or len(points) == 0 or len(counts) == 0:
        raise UsdFaceError(f"mesh {where} has no points or faces", source)
    points = check_points(points, len(points), where, source)
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    check_topology(counts, indices, len(points), where, source)
    return points, counts, indices


def read_mesh_arrays(mesh, time=None, source: str | os.PathLike | None = None):
    """Points, triangles and UVs of a ``UsdGeomMesh``, checked (:func:`read_polygons`, and triangles only).

    Returns
    -------
    points : (V, 3) float64, faces : (F, 3) int64, uv : (N, 2) float64 or None, uv_indices : (F, 3) int64 or None
    """
    from pxr import Usd, UsdGeom

    time = Usd.TimeCode.Default() if time is None else time
    where = f"{mesh.GetPath()}"
    points, counts, indices = read_polygons(mesh, time, source)
    if (counts != 3).any():
        bad = int(np.flatnonzero(counts != 3)[0])
        raise UsdFaceError(f"mesh {where} has {int((counts != 3).sum())} non-triangle faces (face {bad} has "
                           f"{int(counts[bad])} vertices); Loop subdivision needs triangles", source)
    faces = indices.reshape(-1, 3)
    if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        faces = faces[:, ::-1].copy()
    uv = uv_indices = None
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    value = authored_value(pv.GetAttr(), time, source) if pv else None
    if value is not None:
        from pxr import Vt

        if not isinstance(value, (Vt.Vec2fArray, Vt.Vec2dArray, Vt.Vec2hArray)):
            raise UsdFaceError(f"mesh {where}: primvars:st is {pv.GetTypeName()}, not texCoord2f[]", source)
        uv = np.asarray(value, dtype=np.float64).reshape(-1, 2)
        interp = pv.GetInterpolation()
        idx = None
        if pv.IsIndexed():
            raw = authored_value(pv.GetIndicesAttr(), time, source)
            if not isinstance(raw, Vt.IntArray):
                raise UsdFaceError(f"mesh {where}: primvars:st:indices is {pv.GetIndicesAttr().GetTypeName()}, "
                                   f"not int[]", source)
            idx = np.asarray(raw, np.int64)
            if len(idx) and (idx.min() < 0 or idx.max() >= len(uv)):
                raise UsdFaceError(f"mesh {where}: primvars:st indices outside its {len(uv)} values", source)
        if interp == UsdGeom.Tokens.faceVarying:
            uv_indices = idx if idx is not None else np.arange(len(uv), dtype=np.int64)
            if len(uv_indices) != len(indices):
                raise UsdFaceError(f"mesh {where}: face-varying primvars:st has {len(uv_indices)} "
                                   f"{'indices' if idx is not None else 'values'} for {len(indices)} face corners",
                                   source)
            uv_indices = uv_indices.reshape(-1, 3)
            if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
                uv_indices = uv_indices[:, ::-1].copy()
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            if idx is not None:
                uv = uv[idx]
            if len(uv) != len(points):
                raise UsdFaceError(f"mesh {where}: per-vertex primvars:st has {len(uv)} values for "
                                   f"{len(points)} points", source)
            uv_indices = None
        else:
            warnings.warn(f"{os.fspath(source) + ': ' if source else ''}{where}: primvars:st has {interp} "
                          f"interpolation; ignored")
            uv = None
    return points, faces, uv, uv_indices


def read_sharp_edges(mesh, source: str | os.PathLike | None = None) -> np.ndarray:
    """The infinitely sharp edges of a mesh from ``creaseIndices/creaseLengths/creaseSharpnesses``.

    ``creaseSharpnesses`` may hold one value per crease or one per crease
    edge (both are valid USD). Edges with sharpness of at least 10 are
    infinitely sharp; lower, semi-sharp values are treated as smooth with a
    warning (usdface's rules have only sharp and smooth edges).

    Returns
    -------
    (S, 2) int64 array of sorted vertex pairs (not yet checked against the mesh's edges)
    """
    where = f"{mesh.GetPath()}"
    ci = authored_value(mesh.GetCreaseIndicesAttr(), source=source)
    cl = authored_value(mesh.GetCreaseLengthsAttr(), source=source)
    cs = authored_value(mesh.GetCreaseSharpnessesAttr(), source=source)
    if not ci and not cl:
        return np.zeros((0, 2), np.int64)
    ci = np.asarray(ci if ci is not None else [], np.int64)
    cl = np.asarray(cl if cl is not None else [], np.int64)
    cs = np.asarray(cs if cs is not None else [], np.float64)
    if (cl < 2).any() or cl.sum() != len(ci):
        raise UsdFaceError(f"mesh {where}: creaseLengths {cl.tolist()[:8]} do not add up to the "
                           f"{len(ci)} creaseIndices (each crease needs at least 2 vertices)", source)
    n_edges = int((cl - 1).sum())
    if len(cs) == len(cl):
        per_edge = np.repeat(cs, cl - 1)
    elif len(cs) == n_edges:
        per_edge = cs
    else:
        raise UsdFaceError(f"mesh {where}: {len(cs)} creaseSharpnesses for {len(cl)} creases "
                           f"({n_edges} crease edges)", source)
    starts = np.concatenate([[0], np.cumsum(cl)[:-1]])
    # Edge j of crease c joins ci[starts[c] + j] and ci[starts[c] + j + 1].
    first = np.concatenate([np.arange(s, s + l - 1) for s, l in zip(starts, cl)]) if len(cl) else np.zeros(0, int)
    pairs = np.stack([ci[first], ci[first + 1]], axis=1)
    sharp = per_edge >= INFINITELY_SHARP
    semi = (per_edge > 0) & ~sharp
    if semi.any():
        warnings.warn(f"{os.fspath(source) + ': ' if source else ''}{where}: {int(semi.sum())} semi-sharp crease "
                      f"edges (sharpness < {INFINITELY_SHARP:g}) are treated as smooth")
    return np.unique(np.sort(pairs[sharp], axis=1), axis=0).reshape(-1, 2)


def read_loop_mesh(mesh, time=None, source: str | os.PathLike | None = None) -> LoopMeshData:
    """Read a Loop ``UsdGeomMesh`` with its sharp edges, UVs and (if applied) FaceMeshAPI structure.

    The topology (manifold, orientation, crease edges that exist) is checked by
    :func:`usdface.geometry.loop.vertex_classes`; problems are reported with
    ``source`` and the prim path.
    """
    from usdface.geometry import loop

    points, faces, uv, uv_indices = read_mesh_arrays(mesh, time, source)
    sharp = read_sharp_edges(mesh, source)
    try:
        loop.vertex_classes(faces, len(points), sharp)
    except UsdFaceError as exc:
        raise UsdFaceError(f"mesh {mesh.GetPath()}: {exc.message}", source) from None
    face = None
    structure = read_face_structure(mesh.GetPrim(), source)
    if structure is not None:
        features, pairs = structure
        n = len(points)
        bad = {k: i for k, i in features.items() if not 0 <= i < n}
        if bad:
            name = sorted(bad)[0]
            raise UsdFaceError(f"mesh {mesh.GetPath()}: feature {name!r} names vertex {bad[name]}, which the mesh "
                               f"does not have (0 to {n - 1}; {len(bad)} such features)", source)
        out = np.flatnonzero(((pairs < 0) | (pairs >= n)).any(axis=1))
        if len(out):
            raise UsdFaceError(f"mesh {mesh.GetPath()}: lip pair {int(out[0])} {pairs[out[0]].tolist()} names a vertex "
                               f"the mesh does not have (0 to {n - 1}; {len(out)} such pairs)", source)
        same = np.flatnonzero(pairs[:, 0] == pairs[:, 1])
        if len(same):
            raise UsdFaceError(f"mesh {mesh.GetPath()}: lip pair {int(same[0])} joins vertex {int(pairs[same[0], 0])} "
                               f"to itself (a pair is an upper and a lower lip vertex)", source)
        face = FaceMesh(points=points, faces=faces, sharp_edges=sharp,
                        uv=uv if uv_indices is None else _per_vertex_uv(uv, uv_indices, faces, len(points)),
                        features=features, lip_pairs=pairs)
    return LoopMeshData(str(mesh.GetPath()), points, faces, sharp, uv, uv_indices, face)


def _per_vertex_uv(uv, uv_indices, faces, n_vertices):
    """Per-vertex UVs from face-varying ones when every vertex has one UV (a seamless chart), else None."""
    if uv is None:
        return None
    per_vertex = np.full((n_vertices, 2), np.nan)
    per_vertex[faces.ravel()] = uv[uv_indices.ravel()]
    if not np.allclose(per_vertex[faces.ravel()], uv[uv_indices.ravel()]):
        return None
    return per_vertex


def loop_meshes(stage):
    """All ``UsdGeomMesh`` prims of a stage whose ``subdivisionScheme`` is ``loop``."""
    from pxr import UsdGeom

    return [UsdGeom.Mesh(p) for p in stage.Traverse()
            if p.IsA(UsdGeom.Mesh) and UsdGeom.Mesh(p).GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.loop]


def write_skin(stage, face: FaceMesh, level: int, points_fine=None, primvars: dict | None = None,
               normals_fine=None, display_color=None, proxy_level: int | None = None) -> dict:
    """Author ``/Face/Skin/Control`` (Loop control mesh, guide purpose) and ``/Face/Skin/Mesh`` (render mesh).

    The render mesh is the control mesh refined ``level`` times and moved to
    its limit surface (or ``points_fine``, e.g. displaced points), with the
    exact limit normals, UVs refined linearly, and ``FaceMeshAPI``
    (``meshRole = render``; feature indices stay valid because a refinement
    keeps the control vertices first).

    Parameters
    ----------
    face : FaceMesh
    level : int
        Subdivision level of the render mesh (>= 1).
    points_fine : (V_level, 3) float array, optional
        Points of the render mesh; default: the limit positions.
    primvars : dict of str to (V_level,) float array, optional
        Extra vertex primvars on the render mesh (``displacement``, ``fitError``, ...).
    normals_fine : (V_level, 3) float array, optional
        Normals of the render mesh; default: the exact limit normals.
    display_color : (V_level, 3) float array, optional
        The fit-error heat map per vertex: the ``fitError`` variant of the ``displayColor`` variant set
        (:func:`write_display_color_variants`; the default ``skin`` variant is the constant skin colour).
    proxy_level : int, optional
        With a level ``k`` (0 <= k < ``level``): ``/Face/Skin/Proxy`` (:func:`write_proxy`), the control mesh
        refined k times with the first V_k render points (limit positions plus the displacement sampled
        there) and the first V_k entries of each primvar and of ``display_color``, and the ``lod``
        variant set (:func:`write_lod_variants`).

    Returns
    -------
    dict with ``levels`` (the loop.Level list), ``limit_points`` (None when ``points_fine`` was given)
    and ``normals`` of the render mesh, ``proxy`` (the proxy's level, or None).
    """
    from pxr import UsdGeom

    from usdface.geometry import loop
    from usdface.usd import stage as usdstage

    UsdGeom.Scope.Define(stage, usdstage.SKIN)
    control = write_loop_mesh(stage, usdstage.CONTROL, face.points, face.faces, face.sharp_edges, face.uv)
    apply_face_api(control, face, role="control")
    # usdview and renderers show the render mesh; the control cage is a guide.
    UsdGeom.Imageable(control).CreatePurposeAttr(UsdGeom.Tokens.guide)
    levels = loop.subdivision_levels(face.faces, len(face.points), face.sharp_edges, level, uv=face.uv)
    fine = levels[-1]
    q = fine.matrix @ face.points
    # Only what the caller did not compute already (the fit passes displaced points and their normals).
    normals = loop.limit_normals(fine.faces, q, fine.sharp_edges) if normals_fine is None else normals_fine
    limit_points = (loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) @ q
                    if points_fine is None else None)
    render = write_render_mesh(stage, usdstage.RENDER, limit_points if points_fine is None else points_fine,
                               fine.faces, fine.uv, fine.uv_indices, normals, primvars)
    apply_face_api(render, face, role="render", level=level)
    write_display_color_variants(render, display_color)
    proxy = None
    if proxy_level is not None:
        if not 0 <= proxy_level < level:
            raise ValueError(f"proxy level {proxy_level} must lie in 0..{level - 1}")
        proxy = levels[proxy_level - 1] if proxy_level else loop.Level(
            faces=face.faces, n_vertices=len(face.points), sharp_edges=face.sharp_edges, matrix=None, step=None,
            uv=face.uv, uv_indices=None)
        n = proxy.n_vertices
        pts = np.asarray(limit_points if points_fine is None else points_fine)[:n]
        write_proxy(stage, face, proxy, proxy_level, pts,
                    primvars={k: np.asarray(v)[:n] for k, v in (primvars or {}).items()},
                    fit_error_colors=None if display_color is None else np.asarray(display_color)[:n])
        write_lod_variants(stage)
    return {"levels": levels, "limit_points": limit_points, "normals": normals, "proxy": proxy}


def read_rest_skin(face_path, *, corneas: bool = True):
    """The rest asset's skin and its eyeballs' meshes, in /Face's own frame (a /Face transform, such as a
    composed root's head motion, is not applied): what the albedo stage maps and its simulator renders.

    Returns ``skin`` (:class:`usdface.usd.restface.RestFace`, its points in /Face's frame, with its UVs) and
    ``eyes``: a list of (points (P, 3), triangles (Q, 3)), one per visible mesh under /Face/Eyes (without the
    corneas when ``corneas`` is False).

    Raises UsdFaceError naming ``face_path`` when there is no skin or it has no ``primvars:st``.
    """
    import dataclasses

    from pxr import Usd, UsdGeom

    from usdface.io.common import fan_triangulate
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(face_path)
    source = usdstage.source_name(face_path)  # one file, or several layers
    usdstage.check_frame(stage, source)
    face = restface.read_rest_face(stage, source, structure=False, hint="give the rest asset (fit + eyes)")
    if face.uv is None:
        raise UsdFaceError(f"{usdstage.RENDER} has no primvars:st (the albedo map lives in its UV chart)", source)
    prim = stage.GetPrimAtPath(usdstage.RENDER)
    xf = UsdGeom.XformCache(Usd.TimeCode.Default())
    face_from_world = np.linalg.inv(np.array(xf.GetLocalToWorldTransform(stage.GetPrimAtPath(usdstage.FACE)),
                                             np.float64).T)

    def in_face(p, pts):
        m = face_from_world @ np.array(xf.GetLocalToWorldTransform(p), np.float64).T
        return pts @ m[:3, :3].T + m[:3, 3]

    skin = dataclasses.replace(face, points=in_face(prim, face.points))
    eyes = []
    root = stage.GetPrimAtPath(usdstage.EYES)
    for p in (Usd.PrimRange(root) if root else []):  # a loop over the eyes' few meshes
        if not p.IsA(UsdGeom.Mesh) or UsdGeom.Imageable(p).ComputeVisibility() == UsdGeom.Tokens.invisible:
            continue
        if not corneas and "cornea" in p.GetName().lower():
            continue
        pts, counts, indices = read_polygons(UsdGeom.Mesh(p), Usd.TimeCode.Default(), source)
        tris, _ = fan_triangulate(counts, indices)
        eyes.append((in_face(p, pts), tris.reshape(-1, 3)))
        _check_inside_skin(eyes[-1][0], skin.points, p, source)
    return skin, eyes


def reach_outside(points, skin_points, grow: float = 0.1) -> float:
    """How far (in the points' units) ``points`` (P, 3) reach outside the bounding box of ``skin_points``
    (V, 3) grown on every side by ``grow`` times its longest side; 0 when inside (or either is empty). An
    eyeball sits in its orbit, so an eye mesh that reaches outside is in other units or placed elsewhere."""
    points, skin_points = np.asarray(points, np.float64), np.asarray(skin_points, np.float64)
    if not len(points) or not len(skin_points):
        return 0.0
    lo, hi = skin_points.min(axis=0), skin_points.max(axis=0)
    margin = grow * float((hi - lo).max())
    return float(max(0.0, np.max(np.maximum(lo - margin - points, points - hi - margin))))


def _check_inside_skin(points, skin_points, prim, source) -> None:
    """Refuse an eye mesh (points (P, 3), /Face's frame) that reaches outside the skin (:func:`reach_outside`)."""
    far = reach_outside(points, skin_points)
    if far > 0:
        raise UsdFaceError(f"{prim.GetPath()} {EYE_OUTSIDE.format(far=far)}", source)


#: The finding of an eye mesh outside the skin (read_rest_skin's refusal, check's error).
EYE_OUTSIDE = ("reaches {far:.4g} units outside the skin's bounding box: an eye lies inside the face (is it scaled, "
               "in other units, or placed away from the face?)")


#: The level-of-detail variant set on ``/Face/Skin`` and its variants (the first is the default).
LOD_SET, LOD_VARIANTS = "lod", ("full", "proxy")
#: The ``displayColor`` variant set on the skin's meshes and its variants (the first is the default).
DISPLAY_SET, DISPLAY_VARIANTS = "displayColor", ("skin", "fitError")


def error_colors(error, top=2.0):
    """Per-vertex colours (V, 3) for an error in mm: blue (0) through green and yellow to red (>= top)."""
    x = np.clip(np.asarray(error, np.float64) / top, 0.0, 1.0)[:, None]
    stops = np.array([[0.1, 0.2, 0.8], [0.1, 0.7, 0.3], [0.95, 0.85, 0.2], [0.85, 0.1, 0.1]])
    pos = x * (len(stops) - 1)
    lo = np.clip(np.floor(pos).astype(int), 0, len(stops) - 2)[:, 0]
    frac = pos[:, 0] - lo
    return stops[lo] * (1 - frac[:, None]) + stops[lo + 1] * frac[:, None]


def skin_display_color():
    """The constant skin colour (3,) of ``displayColor``'s ``skin`` variant before an albedo layer exists:
    usdface's measured skin diffuse reflectance rho_d (linear RGB, :data:`usdface.shading.skin.SKIN_RHO_D`)."""
    from usdface.shading.skin import SKIN_RHO_D

    return np.asarray(SKIN_RHO_D, np.float64)


def _set_display_color(mesh, colors, indices=None):
    """Author ``primvars:displayColor``: (3,) constant, (V, 3) per vertex, or (N, 3) face-varying with
    ``indices`` (F*3,) into it."""
    from pxr import Sdf, UsdGeom, Vt

    colors = np.asarray(colors, np.float32)
    interp = (UsdGeom.Tokens.constant if colors.ndim == 1 else
              UsdGeom.Tokens.faceVarying if indices is not None else UsdGeom.Tokens.vertex)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, interp)
    pv.Set(Vt.Vec3fArray.FromNumpy(colors.reshape(-1, 3)))
    if indices is not None:
        pv.SetIndices(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32).ravel()))


def write_display_color_variants(mesh, fit_error_colors=None, skin_colors=None, skin_indices=None,
                                 select: bool = True) -> None:
    """The ``displayColor`` variant set on ``mesh`` (its ``primvars:displayColor`` only inside the variants,
    so a stronger layer's variant opinion can replace either):

    - ``skin`` (selected): ``skin_colors`` (default: the constant :func:`skin_display_color`; (V, 3) per
      vertex; (N, 3) face-varying with ``skin_indices``);
    - ``fitError``: ``fit_error_colors`` (V, 3), the fit-error heat map (none authored when None).

    ``primvars:fitError`` stays a primvar of its own, outside the variant set. With ``select`` False the
    selection is left to weaker layers (an albedo layer authors only inside ``skin``).
    """
    vset = mesh.GetPrim().GetVariantSets().AddVariantSet(DISPLAY_SET)
    for name in DISPLAY_VARIANTS:
        vset.AddVariant(name)
    if skin_colors is not None or select:
        vset.SetVariantSelection("skin")
        with vset.GetVariantEditContext():
            _set_display_color(mesh, skin_display_color() if skin_colors is None else skin_colors, skin_indices)
    if fit_error_colors is not None:
        vset.SetVariantSelection("fitError")
        with vset.GetVariantEditContext():
            _set_display_color(mesh, fit_error_colors)
    if select:
        vset.SetVariantSelection(DISPLAY_VARIANTS[0])
    else:  # SetVariantSelection authored a selection while editing: a layer that does not select clears it
        vset.ClearVariantSelection()


def write_lod_variants(stage) -> None:
    """The ``lod`` variant set on ``/Face/Skin`` and ``/Face/Skin/Mesh.proxyPrim`` -> ``/Face/Skin/Proxy``.

    ``full`` (selected): Mesh ``purpose = render``, Proxy ``purpose = proxy``; ``proxy``: Mesh
    ``visibility = invisible``, Proxy ``purpose = default`` (shown by every viewer: usdview hides render
    purpose by default, so ``render`` would show no skin there). Purposes and visibility of the two meshes are
    authored only inside the variants: a local opinion (LIVRPS) would beat every variant.
    """
    from pxr import Sdf, UsdGeom

    from usdface.usd import stage as usdstage

    skin = stage.GetPrimAtPath(usdstage.SKIN)
    UsdGeom.Imageable(stage.GetPrimAtPath(usdstage.RENDER)).CreateProxyPrimRel().SetTargets(
        [Sdf.Path(usdstage.PROXY)])
    vset = skin.GetVariantSets().AddVariantSet(LOD_SET)
    for name in LOD_VARIANTS:
        vset.AddVariant(name)
    for name, mesh_purpose, mesh_vis, proxy_purpose in (
            ("full", UsdGeom.Tokens.render, None, UsdGeom.Tokens.proxy),
            ("proxy", None, UsdGeom.Tokens.invisible, UsdGeom.Tokens.default_)):
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            mesh = UsdGeom.Imageable(stage.GetPrimAtPath(usdstage.RENDER))
            proxy = UsdGeom.Imageable(stage.GetPrimAtPath(usdstage.PROXY))
            if mesh_purpose:
                mesh.CreatePurposeAttr(mesh_purpose)
            if mesh_vis:
                mesh.CreateVisibilityAttr(mesh_vis)
            proxy.CreatePurposeAttr(proxy_purpose)
    vset.SetVariantSelection(LOD_VARIANTS[0])


def write_proxy(stage, face: FaceMesh, fine, level: int, points, normals=None, primvars: dict | None = None,
                fit_error_colors=None):
    """Author ``/Face/Skin/Proxy``: the control mesh refined to ``fine`` (a :class:`usdface.geometry.loop.Level`,
    the proxy level ``level``), with ``points`` (V_k, 3) (the limit positions plus the displacement at those vertices:
    the first V_k vertices of the render mesh, since a refinement keeps its parents' indices), ``normals``
    (default: area-weighted vertex normals of ``points``), face-varying ``primvars:st``, extra vertex
    ``primvars``, ``FaceMeshAPI`` (role ``render``, its level) and the ``displayColor`` variants. Its purpose
    is authored only by :func:`write_lod_variants`."""
    from usdface.geometry.query import vertex_normals
    from usdface.usd import stage as usdstage

    points = np.asarray(points, np.float64)
    normals = vertex_normals(points, fine.faces) if normals is None else normals
    proxy = write_render_mesh(stage, usdstage.PROXY, points, fine.faces, fine.uv, fine.uv_indices, normals,
                              primvars)
    apply_face_api(proxy, face, role="render", level=level)
    write_display_color_variants(proxy, fit_error_colors)
    return proxy


def copy_proxy(source_stage, stage, source=None) -> bool:
    """Author ``source_stage``'s ``/Face/Skin/Proxy`` (points, topology, UVs, normals, vertex primvars,
    ``FaceMeshAPI``, the ``displayColor`` variants for its own vertex count, the fit-error heat map from its
    ``primvars:fitError``) and the ``lod`` variant set into ``stage``: a layer that re-authors the skin
    (the eyes' stitched skin) keeps the proxy beside it, and its purposes in the variants. Returns False
    (nothing written) when the source has no proxy."""
    from types import SimpleNamespace

    from pxr import UsdGeom

    from usdface.usd import stage as usdstage

    prim = source_stage.GetPrimAtPath(usdstage.PROXY)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        return False
    mesh = UsdGeom.Mesh(prim)
    points, faces, uv, uv_indices = read_mesh_arrays(mesh, source=source)
    normals = authored_value(mesh.GetNormalsAttr(), source=source)
    primvars = {}
    for pv in UsdGeom.PrimvarsAPI(mesh).GetPrimvars():
        if pv.GetPrimvarName() in ("st", "displayColor") or pv.GetInterpolation() != UsdGeom.Tokens.vertex:
            continue
        values = np.asarray(pv.ComputeFlattened(), np.float64)
        if len(values) == len(points):
            primvars[pv.GetPrimvarName()] = values
    structure = read_face_structure(prim, source) or ({}, np.zeros((0, 2), np.int64))
    level = int(prim.GetAttribute("usdface:subdivisionLevel").Get() or 0)
    write_proxy(stage, SimpleNamespace(features=structure[0], lip_pairs=structure[1]),
                SimpleNamespace(faces=faces, uv=uv, uv_indices=uv_indices), level, points,
                None if normals is None else np.asarray(normals, np.float64), primvars,
                error_colors(primvars["fitError"]) if "fitError" in primvars else None)
    write_lod_variants(stage)
    return True
