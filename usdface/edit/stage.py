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
Object transforms made in the DCC tool are baked into the points.
"""

from __future__ import annotations

from dataclasses import dataclass

from usdface.contract import Input, Output, Stage, StageResult, param

USD_SUFFIXES = (".usda", ".usdc", ".usd")


@dataclass
class Params:
    """Parameters of the edit layer."""

    tolerance: float = param(1e-3, "a vertex counts as moved when a coordinate changed by more than this",
                             units="mm", min=0.0, max=1000.0)
    normals: str = param("blender", "normals of the edited meshes: 'blender' (the export's, where they changed) "
                                    "or 'keep' (usdface's)", choices=("blender", "keep"))
    uvs: str = param("blender", "UVs (primvars:st) of the edited meshes: 'blender' (the export's, where they "
                                "changed) or 'keep' (usdface's)", choices=("blender", "keep"))


def _matrix(prim):
    import numpy as np
    from pxr import UsdGeom

    return np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(0.0), np.float64)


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


def _run(inputs: dict, output: Output, params: Params) -> StageResult:
    import numpy as np
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    from usdface.edit import match
    from usdface.errors import UsdFaceError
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
        # export mesh local -> export world -> asset world -> asset mesh local
        m = _matrix(eprim) @ to_asset @ np.linalg.inv(_matrix(aprim))
        # Blender's import and export conversions cancel to within float precision (0.0009999999 * 1000):
        # taken as the identity, the export's points arrive as Blender wrote them.
        m = np.eye(4) if np.allclose(m, np.eye(4), rtol=0.0, atol=1e-6) else m
        new_points, moved = match.merge_changes(apoints, match.transform_points(epoints, m), params.tolerance)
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
    if not metrics:
        raise UsdFaceError(f"none of its meshes matches a mesh of {asset_path} (by path or faces)", export_path)
    if unmatched:
        notes.append(f"meshes of the export with no usdface counterpart, not carried over: {', '.join(unmatched)}")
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
