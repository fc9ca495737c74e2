"""``usdface edit``: an edit made in Blender (or another DCC tool), layered back over usdface's layers.

A DCC tool's re-export loses what makes the asset a usdface face (``FaceMeshAPI``, the Loop
scheme, the crease chains, the guide purpose, the Lafortune shader: ``usdface check`` names
them), so it must not replace usdface's layers. This stage reads the re-export, matches its
meshes to the asset's (by path, with Blender's root prim and object Xforms taken off, else by
identical topology), carries their points (and normals, UVs) into the asset's frame and units,
and writes only what changed as sparse overs: an ``over`` per edited mesh with ``points`` and
``extent`` (``normals``, ``primvars:st`` when they changed). Composed strongest in the root
(``usdface compose edit.usda material.usda geometry.usda -o face.usda``), the edit moves the
vertices and everything else (schema, creases, shaders) still comes from usdface's layers.

Only moved vertices carry over: a mesh whose vertex count or faces differ (vertices added or
removed, re-triangulated, reordered) is refused with one line, as is an edit of a mesh whose
points are time-sampled (a default value in a stronger layer would hold the animation still).
Object transforms made in the DCC tool are baked into the points. Transforms compare relative to the
component root (``/Face`` in the asset, ``/root/Face`` in Blender's export), so a time-sampled ``/Face``
(the head layer's pose, exported by Blender at a frame of its own) is not taken for an edit; a time-sampled
transform below ``/Face`` is refused. The proxy (``/Face/Skin/Proxy``, which Blender does not import and
usdview shows) follows an edit of the render mesh: each proxy vertex moves as its nearest render vertex.
"""

from __future__ import annotations

from dataclasses import dataclass

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.files import USD_SUFFIXES



@dataclass
class Params:
    """Parameters of the edit layer."""

    tolerance: float = param(1e-3, "a vertex counts as moved when a coordinate changed by more than this",
                             units="mm", min=0.0, max=1000.0)
    normals: str = param("blender", "normals of the edited meshes: 'blender' (the export's, where they changed) "
                                    "or 'keep' (usdface's)", choices=("blender", "keep"))
    uvs: str = param("blender", "UVs (primvars:st) of the edited meshes: 'blender' (the export's, where they "
                                "changed) or 'keep' (usdface's)", choices=("blender", "keep"))


#: An export's mesh may be this much smaller (or its inverse larger) than the asset's, in the asset's frame.
MIN_SIZE_RATIO = 0.5


def _matrix(prim, time=None):
    """The prim's 4x4 row-vector local-to-world matrix at ``time`` (default: its stage's earliest time)."""
    import numpy as np
    from pxr import Usd, UsdGeom

    from usdface.errors import UsdFaceError

    time = Usd.TimeCode.EarliestTime() if time is None else time
    m = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time), np.float64)
    # every transform is inverted (points carried back, normals by the inverse transpose): a singular one
    # (a zero scale) or a NaN has no inverse, and would be a LinAlgError or NaN points
    if not np.isfinite(m).all() or np.linalg.cond(m[:3, :3]) > 1e12:
        layer = prim.GetStage().GetRootLayer()
        raise UsdFaceError(f"{prim.GetPath()}'s transform is singular or not finite (a zero scale?): its points "
                           f"cannot be carried between the export and the asset", layer.realPath or None)
    return m


def _component_root(prim):
    """The prim's ancestor just below the pseudo-root (``/Face`` for ``/Face/Skin/Mesh``)."""
    while prim.GetParent() and not prim.GetParent().IsPseudoRoot():
        prim = prim.GetParent()
    return prim


def _varying_below(prim, top):
    """The first of ``prim`` and its ancestors below ``top`` whose transform is time-sampled, or None."""
    from pxr import UsdGeom

    while prim and prim != top and not prim.IsPseudoRoot():
        if prim.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(prim).TransformMightBeTimeVarying():
            return prim
        prim = prim.GetParent()
    return None


def _scale(matrix):
    """The uniform scale of a 4x4 matrix's linear part (cube root of its determinant)."""
    import numpy as np

    return float(np.cbrt(np.linalg.det(np.asarray(matrix, np.float64)[:3, :3])))


def _root_map(export_stage, asset_stage, asset_root, export_root, to_asset, source):
    """The 4x4 row-vector matrix from the export's component root's frame (``/root/Face``) to the asset's (``/Face``).

    ``/Face`` still: the export root's world, carried into the asset's world by ``to_asset`` (units, up axis),
    times the inverse of the asset root's world, so an object transform given the whole face in the DCC tool
    is baked into the points as before. ``/Face`` time-sampled (the head layer's pose): the DCC tool exported
    it at a frame of its own, unknown here; Blender authors that pose with its import conversion (0.001, a
    turn about X) on ``/root/Face``, so the two root frames are the same frame (the identity), provided the
    export root's scale carried by ``to_asset`` is the asset root's; refused otherwise.
    """
    import numpy as np
    from pxr import UsdGeom

    from usdface.errors import UsdFaceError

    e = _matrix(export_root) if export_root else np.eye(4)
    a = _matrix(asset_root)
    if not UsdGeom.Xformable(asset_root).TransformMightBeTimeVarying():
        return e @ to_asset @ np.linalg.inv(a)
    se, sa = _scale(e @ to_asset), _scale(a)
    if not np.isclose(se, sa, rtol=1e-5, atol=0.0):
        raise UsdFaceError(f"{asset_root.GetPath()}'s transform is time-sampled and the export's "
                           f"{export_root.GetPath() if export_root else 'root'} is not its frame (scale {se:g} "
                           f"against {sa:g}): the frame it was exported at is unknown; give --asset the asset "
                           f"without its animated layer", source)
    return np.eye(4)


def _to_asset(export_stage, asset_stage):
    """The 4x4 row-vector matrix from the export's world to the asset's world (units, up axis)."""
    import numpy as np
    from pxr import UsdGeom

    from usdface.edit import match

    m = np.eye(4)
    m[:3, :3] *= UsdGeom.GetStageMetersPerUnit(export_stage) / UsdGeom.GetStageMetersPerUnit(asset_stage)
    up_e, up_a = UsdGeom.GetStageUpAxis(export_stage), UsdGeom.GetStageUpAxis(asset_stage)
    if up_e != up_a:
        turn = match.Z_UP_TO_Y_UP if up_e == UsdGeom.Tokens.z else match.Z_UP_TO_Y_UP.T
        m[:3, :3] = m[:3, :3] @ turn
    return m


def _flat_st(mesh):
    import numpy as np
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    if not pv or not pv.HasValue():
        return None, None
    values = pv.ComputeFlattened()
    return (None, None) if values is None else (np.asarray(values, np.float64).reshape(-1, 2), pv.GetInterpolation())


def _pair(export_prim, asset_stage, asset_meshes, root, taken):
    """The asset's mesh prim a re-exported mesh stands for, or None."""
    import numpy as np
    from pxr import UsdGeom

    from usdface.edit import match

    for path in match.path_candidates(str(export_prim.GetPath()), root):
        prim = asset_stage.GetPrimAtPath(path)
        if prim and prim.IsA(UsdGeom.Mesh) and path not in taken:
            return prim
    # Renamed in Blender (Mesh.001, ...): the one unmatched asset mesh with the same faces.
    idx = np.asarray(UsdGeom.Mesh(export_prim).GetFaceVertexIndicesAttr().Get() or [], np.int64)
    same = [p for p in asset_meshes if str(p.GetPath()) not in taken
            and np.array_equal(np.asarray(UsdGeom.Mesh(p).GetFaceVertexIndicesAttr().Get() or [], np.int64), idx)]
    return same[0] if len(same) == 1 else None


def _carry_to_proxy(layer_stage, pmesh, render_prim, rest, edited, source, notes) -> dict:
    """Author the over of the asset's proxy ``pmesh`` under an edit of the render mesh (``rest`` -> ``edited``,
    (V, 3) in the render mesh's frame): points and extent (:func:`usdface.edit.match.carry_to_proxy`), and the
    normals of the vertices around the moved ones recomputed where the proxy authors vertex normals."""
    import numpy as np
    from pxr import Gf, UsdGeom, Vt

    from usdface.edit import match
    from usdface.errors import UsdFaceError
    from usdface.usd import mesh as usdmesh

    ppath = str(pmesh.GetPath())
    if pmesh.GetPointsAttr().GetNumTimeSamples():
        raise UsdFaceError(f"{ppath}'s points are time-sampled (motion): the edit's points would hold them "
                           f"still; give --asset the rest asset (its layers without the motion layer)", source)
    points, counts, idx = usdmesh.read_polygons(pmesh, source=source)
    # proxy local -> render local and back (both below /Face/Skin: the identity in usdface's layers)
    to_render = _matrix(pmesh.GetPrim()) @ np.linalg.inv(_matrix(render_prim))
    carried, moved, _ = match.carry_to_proxy(rest, edited, match.transform_points(points, to_render))
    new = points.copy()
    new[moved] = match.transform_points(carried[moved], np.linalg.inv(to_render))
    figures = {"vertices_moved": int(len(moved))}
    if not len(moved):
        return figures
    over = UsdGeom.Mesh(layer_stage.OverridePrim(ppath))
    over.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(new.astype(np.float32)))
    lo, hi = new.min(axis=0), new.max(axis=0)
    over.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    normals = pmesh.GetNormalsAttr().Get()
    if normals is not None:
        normals = np.asarray(normals, np.float64)
        if (pmesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex and normals.shape == points.shape
                and np.all(counts == 3)):
            normals, changed = match.renormal(new, idx, normals, moved)
            over.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
            figures["normals_changed"] = int(len(changed))
        else:
            notes.append(f"{ppath}: its normals ({pmesh.GetNormalsInterpolation()}) were not recomputed")
    return figures


def _run(inputs: dict, output: Output, params: Params) -> StageResult:
    import numpy as np
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    from usdface.edit import match
    from usdface.errors import UsdFaceError
    from usdface.geometry.query import size_ratio
    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    export_path, asset_path = inputs["export"], inputs["asset"]
    export_stage = usdstage.open_stage(export_path)
    asset_stage = usdstage.open_stage(asset_path)
    root = export_stage.GetDefaultPrim()
    root = root.GetName() if root and not asset_stage.GetPrimAtPath(root.GetPath()) else None
    asset_meshes = [p for p in asset_stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    to_asset = _to_asset(export_stage, asset_stage)

    layer_stage = Usd.Stage.CreateInMemory()
    usdstage.set_stage_metadata(layer_stage)
    layer_stage.SetDefaultPrim(layer_stage.OverridePrim(usdstage.FACE))
    taken, metrics, notes, unmatched = set(), {}, [], []
    render_edit = None
    for eprim in (p for p in export_stage.Traverse() if p.IsA(UsdGeom.Mesh)):
        aprim = _pair(eprim, asset_stage, asset_meshes, root, taken)
        if aprim is None:
            unmatched.append(str(eprim.GetPath()))
            continue
        where, apath = str(eprim.GetPath()), str(aprim.GetPath())
        taken.add(apath)
        emesh, amesh = UsdGeom.Mesh(eprim), UsdGeom.Mesh(aprim)
        epoints, ecounts, eidx = usdmesh.read_polygons(emesh, source=export_path)
        apoints, acounts, aidx = usdmesh.read_polygons(amesh, source=asset_path)
        if len(epoints) != len(apoints):
            raise UsdFaceError(f"{where} has {len(epoints)} vertices, {apath} has {len(apoints)}: only moved "
                               f"vertices carry over (no vertices added, removed or merged)", export_path)
        if not (np.array_equal(ecounts, acounts) and np.array_equal(eidx, aidx)):
            raise UsdFaceError(f"{where}: its faces differ from {apath}'s (re-triangulated or reordered; export "
                               f"with triangulate_meshes off and move vertices only)", export_path)
        if amesh.GetPointsAttr().GetNumTimeSamples():
            raise UsdFaceError(f"{apath}'s points are time-sampled (motion): the edit's points would hold them "
                               f"still; give --asset the rest asset (its layers without the motion layer)", asset_path)
        # export mesh local -> export component root (/root/Face) -> asset component root (/Face) -> asset
        # mesh local: relative to the roots, so a time-sampled /Face (the head layer) compares at no frame
        aroot = _component_root(aprim)
        varying = _varying_below(aprim, aroot)
        if varying:
            raise UsdFaceError(f"{varying.GetPath()}'s transform is time-sampled below {aroot.GetPath()}: the "
                               f"frame the export was made at is unknown; give --asset the asset without its "
                               f"animated layer", asset_path)
        eroot = export_stage.GetPrimAtPath(f"/{root}{aroot.GetPath()}" if root else str(aroot.GetPath()))
        eroot = eroot if eroot and eroot.IsA(UsdGeom.Xformable) else None
        rel_e = _matrix(eprim) @ (np.linalg.inv(_matrix(eroot)) if eroot else np.eye(4))
        rel_a = _matrix(aprim) @ np.linalg.inv(_matrix(aroot))
        m = rel_e @ _root_map(export_stage, asset_stage, aroot, eroot, to_asset, export_path) @ np.linalg.inv(rel_a)
        # Blender's import and export conversions cancel to within float precision (0.0009999999 * 1000):
        # taken as the identity, the export's points arrive as Blender wrote them.
        m = np.eye(4) if np.allclose(m, np.eye(4), rtol=0.0, atol=1e-6) else m
        edited = match.transform_points(epoints, m)
        ratio = size_ratio(edited, apoints)
        if not MIN_SIZE_RATIO <= ratio <= 1.0 / MIN_SIZE_RATIO:
            raise UsdFaceError(f"{where} is {ratio:.3g} times the size of {apath} in the asset's frame (an edit moves "
                               "vertices; this is a unit or scale mismatch: check the export's metersPerUnit and "
                               "the transforms above the mesh)", export_path)
        new_points, moved = match.merge_changes(apoints, edited, params.tolerance)
        figures = {"vertices_moved": int(len(moved))}
        over = None

        def over_prim():
            return layer_stage.OverridePrim(apath)

        if len(moved):
            over = UsdGeom.Mesh(over_prim())
            over.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(new_points.astype(np.float32)))
            lo, hi = new_points.min(axis=0), new_points.max(axis=0)
            over.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
            figures["max_move_mm"] = round(float(np.abs(new_points - apoints).max()) *
                                           UsdGeom.GetStageMetersPerUnit(asset_stage) / 0.001, 6)
        anormals = amesh.GetNormalsAttr().Get()
        enormals = emesh.GetNormalsAttr().Get()
        if params.normals == "blender" and anormals is not None and enormals is not None:
            an = np.asarray(anormals, np.float64)
            en = match.transform_normals(np.asarray(enormals, np.float64), m)
            a_interp, e_interp = amesh.GetNormalsInterpolation(), emesh.GetNormalsInterpolation()
            if e_interp == UsdGeom.Tokens.faceVarying and a_interp == UsdGeom.Tokens.vertex and len(en) == len(eidx):
                en = match.corners_to_vertices(en, eidx, len(epoints))
            if en.shape == an.shape:
                normals, turned = match.merge_changes(an, en, 1e-3)
                if len(turned):
                    over = UsdGeom.Mesh(over_prim())
                    over.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)))
                figures["normals_changed"] = int(len(turned))
            else:
                notes.append(f"{apath}: the export's normals ({e_interp}) do not map onto usdface's ({a_interp}): kept")
        if params.uvs == "blender":
            ast, _ = _flat_st(amesh)
            est, _ = _flat_st(emesh)
            if ast is not None and est is not None and ast.shape == est.shape == (len(aidx), 2):
                st, changed = match.merge_changes(ast, est, 1e-6)
                if len(changed):
                    pv = UsdGeom.PrimvarsAPI(over_prim()).CreatePrimvar(
                        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
                    pv.Set(Vt.Vec2fArray.FromNumpy(st.astype(np.float32)))
                    # one value per corner: the weaker layer's indices would scramble them otherwise
                    pv.SetIndices(Vt.IntArray.FromNumpy(np.arange(len(st), dtype=np.int32)))
                figures["uv_corners_changed"] = int(len(changed))
        metrics[apath] = figures
        if apath == usdstage.RENDER and len(moved):
            render_edit = (aprim, apoints, new_points)
    if not metrics:
        raise UsdFaceError(f"none of its meshes matches a mesh of {asset_path} (by path or faces)", export_path)
    if unmatched:
        notes.append(f"meshes of the export with no usdface counterpart, not carried over: {', '.join(unmatched)}")
    proxy = asset_stage.GetPrimAtPath(usdstage.PROXY)
    if render_edit and proxy and proxy.IsA(UsdGeom.Mesh) and usdstage.PROXY not in taken:
        # Blender does not import the proxy (purpose proxy), and usdview shows it: it follows the render mesh
        metrics[usdstage.PROXY] = _carry_to_proxy(layer_stage, UsdGeom.Mesh(proxy), *render_edit, asset_path, notes)
        taken.add(usdstage.PROXY)
        notes.append(f"{usdstage.PROXY}: not in the export; moved with {usdstage.RENDER} "
                     f"(each vertex as its nearest render-mesh vertex)")
    missing = [str(p.GetPath()) for p in asset_meshes if str(p.GetPath()) not in taken]
    if missing:
        notes.append(f"meshes of the asset the export lacks, left as they are: {', '.join(missing)}")
    return StageResult(layer=layer_stage, metrics={"meshes": metrics}, notes=notes)


STAGE = Stage(
    name="edit", help="layer an edit made in Blender back over usdface's layers (sparse overs of what changed)",
    description="Reads a DCC tool's USD export of a usdface asset (Blender 5.0's usd_export), matches its meshes "
                "to the asset's and writes only the values the edit changed (points and extent, normals, UVs) "
                "as overs. Compose it strongest: usdface compose edit.usda material.usda geometry.usda -o "
                "face.usda. The schema, creases and shaders stay usdface's.",
    params=Params,
    inputs={"export": Input("the DCC tool's USD export of the asset", USD_SUFFIXES, positional=True),
            "asset": Input("the usdface asset (root or layer) the export was made from", USD_SUFFIXES)},
    output="edit.usda", suffixes=USD_SUFFIXES, run=_run)
