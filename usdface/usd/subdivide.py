"""``usdface subdivide``: pre-tessellate every Loop mesh of a layer with usdface's operators.

For renderers and DCC tools that lack Loop subdivision (or its sharp-edge
rules): each Loop ``UsdGeomMesh`` becomes a ``subdivisionScheme = none``
triangle mesh at level N, optionally moved to the limit surface (with the
exact limit normals), with its UVs refined, every time sample of its points
refined by the same sparse operator, and ``FaceMeshAPI`` (when applied) kept
valid, because the first vertices of a refinement are the control vertices.
"""

from __future__ import annotations

import os
import warnings

import numpy as np

from usdface.errors import UsdFaceError

#: The most triangles ``subdivide`` makes (all meshes together) unless raised with ``max_triangles``
#: (``--max-triangles``): 20 M triangles are about 1.5 GB of points, operators and topology.
MAX_TRIANGLES = 20_000_000
#: No level above this is ever computed (4**40 triangles per face exceeds any cap).
MAX_LEVEL = 40

_CREASE_ATTRS = ("creaseIndices", "creaseLengths", "creaseSharpnesses", "cornerIndices", "cornerSharpnesses")


def check_level(level: int, n_faces: int, max_triangles: int = MAX_TRIANGLES, source=None) -> int:
    """Raise :class:`UsdFaceError` unless refining ``n_faces`` triangles ``level`` times stays within
    ``max_triangles`` (a level-L refinement has ``n_faces * 4**L`` triangles); computed before any work.

    Returns the number of triangles the refinement will have.
    """
    n_faces = max(int(n_faces), 1)
    count = n_faces * 4 ** level if level <= MAX_LEVEL else None
    if count is not None and count <= max_triangles:
        return count
    highest = 0
    while n_faces * 4 ** (highest + 1) <= max_triangles:
        highest += 1
    made = f"{count:,}" if count is not None else f"{n_faces:,} x 4^{level}"
    raise UsdFaceError(f"--level {level} would turn {n_faces:,} triangles into {made}, over the cap of "
                       f"{max_triangles:,} (--max-triangles); the highest level within it is {highest}", source)


def _refined_level(data, n0: int, level: int):
    """The :class:`usdface.geometry.loop.Level` of ``level`` refinements of the read Loop mesh ``data``; level 0
    is the control mesh itself (its topology checked as a refinement checks it)."""
    import scipy.sparse as sp

    from usdface.geometry import loop
    from usdface.geometry.topology import build_topology

    if level < 0:
        raise ValueError(f"level must be >= 0, got {level}")
    if level > 0:
        return loop.subdivision_levels(data.faces, n0, data.sharp_edges, level, uv=data.uv,
                                       uv_indices=data.uv_indices)[-1]
    build_topology(data.faces, n0)  # the same checks a refinement makes
    return loop.Level(faces=np.asarray(data.faces, np.int64), n_vertices=n0,
                      sharp_edges=np.asarray(data.sharp_edges, np.int64).reshape(-1, 2),
                      matrix=sp.identity(n0, format="csr"), uv=data.uv,
                      uv_indices=(None if data.uv is None else
                                  np.asarray(data.faces if data.uv_indices is None else data.uv_indices, np.int64)))


def _set_st(st, fine) -> None:
    """The refined face-varying UVs on the ``st`` primvar, authored as texCoord2f[] with int indices."""
    from pxr import Sdf, UsdGeom, Vt

    st.SetInterpolation(UsdGeom.Tokens.faceVarying)
    if st.GetTypeName().type != Sdf.ValueTypeNames.TexCoord2fArray.type:  # e.g. double2[]: author ours
        st.GetAttr().SetTypeName(Sdf.ValueTypeNames.TexCoord2fArray)
    st.Set(Vt.Vec2fArray.FromNumpy(fine.uv.astype(np.float32)))
    if st.GetIndicesAttr() and st.GetIndicesAttr().GetTypeName() != Sdf.ValueTypeNames.IntArray:
        st.GetIndicesAttr().SetTypeName(Sdf.ValueTypeNames.IntArray)
    st.SetIndices(Vt.IntArray.FromNumpy(fine.uv_indices.astype(np.int32).ravel()))


def _refine_primvars(primvars, fine, n0: int, limit_op, source) -> None:
    """Other per-vertex primvars follow the surface: refined by the same operator (the limit's too for vertex
    ones with ``limit_op``); one that is not per-vertex numbers of the ``n0`` points is dropped with a warning."""
    from pxr import Usd, UsdGeom

    limit = limit_op is not None
    for pv in primvars.GetPrimvars():
        if pv.GetPrimvarName() == "st" or pv.GetInterpolation() not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            continue
        pv_times = [Usd.TimeCode(t) for t in pv.GetAttr().GetTimeSamples()]
        if pv.GetAttr().Get(Usd.TimeCode.Default()) is not None:
            pv_times.append(Usd.TimeCode.Default())
        refined_pv = {}
        for t in pv_times:
            value = pv.ComputeFlattened(t)
            arr = None if value is None else np.asarray(value)
            if arr is None or len(arr) != n0 or arr.dtype.kind not in "fiu" or not hasattr(type(value), "FromNumpy"):
                break
            out = fine.matrix @ arr.reshape(n0, -1).astype(np.float64)
            if limit and pv.GetInterpolation() == UsdGeom.Tokens.vertex:
                out = limit_op @ out
            refined_pv[t] = type(value).FromNumpy(out.reshape((-1,) + arr.shape[1:]).astype(arr.dtype))
        else:
            for t, value in refined_pv.items():
                pv.GetAttr().Set(value, t)
            if pv.IsIndexed():
                pv.BlockIndices()
            continue
        # Not per-vertex numbers for this mesh: it cannot follow the refined surface.
        pv.GetAttr().Clear()
        warnings.warn(f"{os.fspath(source) + ': ' if source else ''}{pv.GetAttr().GetPath()}: not a per-vertex "
                      f"numeric primvar of the {n0} points; dropped from the refined mesh")


def refine_mesh_prim(mesh, level: int, limit: bool, source=None) -> dict:
    """Replace one Loop mesh prim's topology and points by its level-``level`` refinement, in place.

    Returns a summary dict (prim path, vertex and face counts before and after, time samples).
    """
    from pxr import Gf, Usd, UsdGeom, Vt

    from usdface.geometry import loop
    from usdface.usd import mesh as usdmesh
    from usdface.usd import schema

    data = usdmesh.read_loop_mesh(mesh, source=source)
    if data.face is not None:  # a usdface face: its size says whether its units are right
        from usdface.usd.basemesh import check_face_size

        check_face_size(data.points, mesh.GetPrim(), source)
    n0 = len(data.points)
    if mesh.GetPrim().GetAttribute("holeIndices").HasAuthoredValue():
        raise UsdFaceError(f"mesh {mesh.GetPath()} has holeIndices, which usdface's Loop operators do not support",
                           source)
    fine = _refined_level(data, n0, level)
    limit_op = loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) if limit else None

    points_attr = mesh.GetPointsAttr()
    samples = list(points_attr.GetTimeSamples())
    times = [Usd.TimeCode(t) for t in samples]
    if points_attr.HasAuthoredValue() and points_attr.Get(Usd.TimeCode.Default()) is not None:
        times.append(Usd.TimeCode.Default())
    refined, normals = {}, {}
    for t in times:
        when = "" if t.IsDefault() else f" at time {t.GetValue():g}"
        p = usdmesh.check_points(usdmesh.authored_value(points_attr, t, source), n0, str(mesh.GetPath()), source,
                                 when)
        q = fine.matrix @ p
        if limit:
            normals[t] = loop.limit_normals(fine.faces, q, fine.sharp_edges)
            q = limit_op @ q
        refined[t] = q

    for t, q in refined.items():
        points_attr.Set(Vt.Vec3fArray.FromNumpy(q.astype(np.float32)), t)
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(fine.faces), 3, np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(fine.faces.astype(np.int32).ravel()))
    mesh.GetOrientationAttr().Set(UsdGeom.Tokens.rightHanded)  # read_loop_mesh made faces counter-clockwise
    mesh.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    for name in _CREASE_ATTRS:
        attr = mesh.GetPrim().GetAttribute(name)
        if attr and attr.HasAuthoredValue():
            attr.Clear()
    primvars = UsdGeom.PrimvarsAPI(mesh)
    if data.uv is not None:
        _set_st(primvars.GetPrimvar("st"), fine)
    _refine_primvars(primvars, fine, n0, limit_op, source)
    normals_attr = mesh.GetNormalsAttr()
    if normals:
        for t, n in normals.items():
            normals_attr.Set(Vt.Vec3fArray.FromNumpy(n.astype(np.float32)), t)
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    elif normals_attr.HasAuthoredValue():
        normals_attr.Clear()  # the control mesh's normals do not fit the refined mesh
    extent = mesh.GetExtentAttr()
    extent.Clear()  # the control mesh's extent samples (if any) do not bound the refined points
    for t, q in refined.items():
        lo, hi = q.min(axis=0), q.max(axis=0)
        extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]), t)
    if mesh.GetPrim().HasAPI(schema.FACE_MESH_API):
        prim = mesh.GetPrim()
        prim.GetAttribute("usdface:meshRole").Set("render")
        base = prim.GetAttribute("usdface:subdivisionLevel").Get() or 0
        prim.GetAttribute("usdface:subdivisionLevel").Set(int(base) + int(level))
    return {"prim": str(mesh.GetPath()), "vertices": [n0, fine.n_vertices],
            "faces": [len(data.faces), len(fine.faces)], "time_samples": len(samples)}


def subdivide_file(src: str | os.PathLike, dst: str | os.PathLike, level: int, limit: bool = False,
                   max_triangles: int = MAX_TRIANGLES) -> list[dict]:
    """Refine every Loop mesh of ``src`` (composed, then flattened) and write the result to ``dst`` atomically.

    Raises
    ------
    UsdFaceError
        When ``src`` is missing, unreadable or corrupt, holds no Loop mesh, a mesh is invalid
        (quads, non-manifold, crease indices that name no edge), or the refinement would have more
        than ``max_triangles`` triangles (all meshes together, checked before any work); nothing
        is written then.
    """
    from usdface.usd import stage as usdstage

    if level < 0 or (level == 0 and not limit):
        raise UsdFaceError(f"--level must be at least 1, or 0 with --limit (the control points' limit positions); "
                           f"got {level}")
    from usdface import files
    from usdface.usd import depends

    dst = usdstage.check_output_path(dst)
    files.check_input_file(src)
    # nothing it reads (the file, its sublayers, references, payloads, clips, textures) is written over
    files.check_not_an_input([dst], depends.read_files([src]))
    if max_triangles < 1:
        raise UsdFaceError(f"--max-triangles must be at least 1; got {max_triangles}")
    # Warnings (USD's, semi-sharp creases, dropped primvars) are said only if the whole run succeeds:
    # a failed run says one line, its error.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        summaries, flat = _refine_all(src, level, limit, max_triangles)
    usdstage.set_provenance(flat, "subdivide", {"level": level, "limit": limit}, {"input": src},
                            {"meshes": {s["prim"]: {"vertices": s["vertices"][1], "faces": s["faces"][1]}
                                        for s in summaries}})
    usdstage.save_atomic(flat, dst)
    for w in caught:
        warnings.warn(w.message)
    return summaries


def _refine_all(src, level: int, limit: bool, max_triangles: int):
    """Open ``src``, flatten it, check the level against the cap, refine every Loop mesh: (summaries, stage)."""
    from pxr import Usd

    from usdface.usd import mesh as usdmesh
    from usdface.usd import reading
    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(src)
    with reading.guarded(src, "cannot flatten") as notes:
        flat = Usd.Stage.Open(stage.Flatten())
    for note in dict.fromkeys(notes):  # e.g. metadata fields USD does not know, dropped from the copy
        warnings.warn(f"{os.fspath(src)}: USD: {note}")
    meshes = usdmesh.loop_meshes(flat)
    if not meshes:
        raise UsdFaceError("has no mesh with subdivisionScheme = loop to subdivide", src)
    n_faces = sum(len(usdmesh.authored_value(m.GetFaceVertexCountsAttr(), source=src) or ()) for m in meshes)
    check_level(level, n_faces, max_triangles, src)
    return [refine_mesh_prim(m, level, limit, source=src) for m in meshes], flat
