"""The edit stage's USD (``usdface edit``): a DCC tool's re-export read against the asset, and the sparse overs
written back.

:func:`read_edit` pairs every mesh of the re-export with the asset's mesh it stands for (by path, with
Blender's root prim taken off, else by identical faces) and reads both as arrays, with the 4x4 row-vector
matrix that carries the export mesh's local frame into the asset mesh's (relative to the component roots,
``/root/Face`` and ``/Face``, in the asset's units and up axis); :func:`write_edit_layer` authors the overs the
stage computed (:mod:`usdface.edit.match` holds the arithmetic). See :mod:`usdface.edit.stage` for the rules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from usdface.errors import UsdFaceError

#: Blender's export of a Z-up stage to usdface's Y-up frame (row vectors: p_y = p_z @ Z_UP_TO_Y_UP).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass
class MeshPair:
    """One re-exported mesh and the asset's mesh it stands for, as arrays.

    ``export_prim``, ``asset_prim``: their prim paths; ``export_points`` (N, 3) in the export mesh's local frame,
    ``asset_points`` (N, 3), ``counts`` and ``indices`` (the faces, equal in both); ``to_asset`` (4, 4) row-vector,
    export mesh local -> asset mesh local; normals (``*_normals`` (K, 3) or None) with their interpolation
    tokens; ``*_st`` the UVs flattened to one value per corner (or None).
    """

    export_prim: str
    asset_prim: str
    export_points: np.ndarray
    asset_points: np.ndarray
    counts: np.ndarray
    indices: np.ndarray
    to_asset: np.ndarray
    export_normals: np.ndarray | None = None
    asset_normals: np.ndarray | None = None
    export_normals_interp: str = ""
    asset_normals_interp: str = ""
    export_st: np.ndarray | None = None
    asset_st: np.ndarray | None = None


@dataclass
class Proxy:
    """The asset's proxy mesh: ``path``, ``points`` (P, 3), ``counts``, ``indices``, its authored ``normals``
    (or None) with their interpolation ``interp``, and ``to_render`` (4, 4) row-vector, proxy local -> render
    mesh local."""

    path: str
    points: np.ndarray
    counts: np.ndarray
    indices: np.ndarray
    normals: np.ndarray | None
    interp: str
    to_render: np.ndarray


@dataclass
class EditInputs:
    """What :func:`read_edit` found: the ``pairs``, the export's meshes with no counterpart (``unmatched``), the
    asset's mesh paths (``asset_meshes``) and ``meters_per_unit``; :meth:`proxy` reads the asset's proxy when
    the export lacks it (an edit of the render mesh carries it along)."""

    pairs: list[MeshPair]
    unmatched: list[str]
    asset_meshes: list[str]
    meters_per_unit: float
    _proxy: Callable[[], Proxy | None] = field(default=lambda: None, repr=False)

    def proxy(self) -> Proxy | None:
        """The asset's proxy as arrays (read now: only an edit of the render mesh needs it), or None when the
        asset has none or the export holds it."""
        return self._proxy()


def _matrix(prim, time=None):
    """The prim's 4x4 row-vector local-to-world matrix at ``time`` (default: its stage's earliest time)."""
    from pxr import Usd, UsdGeom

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
    return float(np.cbrt(np.linalg.det(np.asarray(matrix, np.float64)[:3, :3])))


def _root_map(asset_root, export_root, to_asset, source):
    """The 4x4 row-vector matrix from the export's component root's frame (``/root/Face``) to the asset's (``/Face``).

    ``/Face`` still: the export root's world, carried into the asset's world by ``to_asset`` (units, up axis),
    times the inverse of the asset root's world, so an object transform given the whole face in the DCC tool
    is baked into the points as before. ``/Face`` time-sampled (the head layer's pose): the DCC tool exported
    it at a frame of its own, unknown here; Blender authors that pose with its import conversion (0.001, a
    turn about X) on ``/root/Face``, so the two root frames are the same frame (the identity), provided the
    export root's scale carried by ``to_asset`` is the asset root's; refused otherwise.
    """
    from pxr import UsdGeom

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
    from pxr import UsdGeom

    m = np.eye(4)
    m[:3, :3] *= UsdGeom.GetStageMetersPerUnit(export_stage) / UsdGeom.GetStageMetersPerUnit(asset_stage)
    up_e, up_a = UsdGeom.GetStageUpAxis(export_stage), UsdGeom.GetStageUpAxis(asset_stage)
    if up_e != up_a:
        turn = Z_UP_TO_Y_UP if up_e == UsdGeom.Tokens.z else Z_UP_TO_Y_UP.T
        m[:3, :3] = m[:3, :3] @ turn
    return m


def _flat_st(mesh):
    """The mesh's ``primvars:st`` flattened (one value per index, (K, 2) float64), or None."""
    from pxr import UsdGeom

    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    if not pv or not pv.HasValue():
        return None
    values = pv.ComputeFlattened()
    return None if values is None else np.asarray(values, np.float64).reshape(-1, 2)


def path_candidates(path: str, root: str | None) -> list[str]:
    """usdface prim paths a re-exported mesh at ``path`` may stand for, most likely first.

    ``root`` is the export's own top prim (Blender's ``/root``), dropped; a Mesh named like its
    parent Xform (an object and its data) stands for the parent's path.

    Example: ``/root/Face/Skin/Mesh/Mesh`` -> ``["/Face/Skin/Mesh", "/Face/Skin/Mesh/Mesh"]``.
    """
    parts = [p for p in path.split("/") if p]
    if root and len(parts) > 1 and parts[0] == root:
        parts = parts[1:]
    out = []
    if len(parts) > 1 and parts[-1] == parts[-2]:
        out.append("/" + "/".join(parts[:-1]))
    out.append("/" + "/".join(parts))
    return out


def _pair(export_prim, asset_stage, asset_meshes, root, taken):
    """The asset's mesh prim a re-exported mesh stands for, or None."""
    from pxr import UsdGeom

    for path in path_candidates(str(export_prim.GetPath()), root):
        prim = asset_stage.GetPrimAtPath(path)
        if prim and prim.IsA(UsdGeom.Mesh) and path not in taken:
            return prim
    # Renamed in Blender (Mesh.001, ...): the one unmatched asset mesh with the same faces.
    idx = np.asarray(UsdGeom.Mesh(export_prim).GetFaceVertexIndicesAttr().Get() or [], np.int64)
    same = [p for p in asset_meshes if str(p.GetPath()) not in taken
            and np.array_equal(np.asarray(UsdGeom.Mesh(p).GetFaceVertexIndicesAttr().Get() or [], np.int64), idx)]
    return same[0] if len(same) == 1 else None


def _refuse_animated(mesh, path: str, source) -> None:
    """An asset mesh whose points are time-sampled cannot take the edit: a default value in a stronger layer
    would hold the animation still."""
    if mesh.GetPointsAttr().GetNumTimeSamples():
        raise UsdFaceError(f"{path}'s points are time-sampled (motion): the edit's points would hold them still; "
                           f"give --asset the rest asset (its layers without the motion layer)", source)


def _read_pair(eprim, aprim, export_stage, asset_stage, root, to_asset, export_path, asset_path) -> MeshPair:
    """One pair read and checked: equal vertex counts and faces, the asset's points not time-sampled, no
    time-sampled transform below its component root; the matrix export local -> asset local."""
    from pxr import UsdGeom

    from usdface.usd import mesh as usdmesh

    where, apath = str(eprim.GetPath()), str(aprim.GetPath())
    emesh, amesh = UsdGeom.Mesh(eprim), UsdGeom.Mesh(aprim)
    epoints, ecounts, eidx = usdmesh.read_polygons(emesh, source=export_path)
    apoints, acounts, aidx = usdmesh.read_polygons(amesh, source=asset_path)
    if len(epoints) != len(apoints):
        raise UsdFaceError(f"{where} has {len(epoints)} vertices, {apath} has {len(apoints)}: only moved "
                           f"vertices carry over (no vertices added, removed or merged)", export_path)
    if not (np.array_equal(ecounts, acounts) and np.array_equal(eidx, aidx)):
        raise UsdFaceError(f"{where}: its faces differ from {apath}'s (re-triangulated or reordered; export "
                           f"with triangulate_meshes off and move vertices only)", export_path)
    _refuse_animated(amesh, apath, asset_path)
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
    m = rel_e @ _root_map(aroot, eroot, to_asset, export_path) @ np.linalg.inv(rel_a)
    anormals, enormals = amesh.GetNormalsAttr().Get(), emesh.GetNormalsAttr().Get()
    return MeshPair(where, apath, epoints, apoints, acounts, aidx, m,
                    export_normals=None if enormals is None else np.asarray(enormals, np.float64),
                    asset_normals=None if anormals is None else np.asarray(anormals, np.float64),
                    export_normals_interp=str(emesh.GetNormalsInterpolation()),
                    asset_normals_interp=str(amesh.GetNormalsInterpolation()),
                    export_st=_flat_st(emesh), asset_st=_flat_st(amesh))


def _read_proxy(asset_stage, render_prim, source) -> Proxy | None:
    """The asset's proxy (``/Face/Skin/Proxy``) as arrays, or None without one."""
    from pxr import UsdGeom

    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    prim = asset_stage.GetPrimAtPath(usdstage.PROXY)
    if not (prim and prim.IsA(UsdGeom.Mesh)):
        return None
    pmesh = UsdGeom.Mesh(prim)
    _refuse_animated(pmesh, usdstage.PROXY, source)
    points, counts, idx = usdmesh.read_polygons(pmesh, source=source)
    normals, interp = pmesh.GetNormalsAttr().Get(), str(pmesh.GetNormalsInterpolation())
    # proxy local -> render local (both below /Face/Skin: the identity in usdface's layers)
    to_render = _matrix(prim) @ np.linalg.inv(_matrix(render_prim))
    return Proxy(usdstage.PROXY, points, counts, idx, None if normals is None else np.asarray(normals, np.float64),
                 interp, to_render)


def read_edit(export_path, asset_path) -> EditInputs:
    """The re-export ``export_path`` read against the asset ``asset_path``: every export mesh paired (or listed
    as unmatched), each pair read and checked (:class:`MeshPair`), and the asset's proxy when the export
    lacks it and the asset has a render mesh."""
    from pxr import UsdGeom

    from usdface.usd import stage as usdstage

    export_stage = usdstage.open_stage(export_path)
    asset_stage = usdstage.open_stage(asset_path)
    root = export_stage.GetDefaultPrim()
    root = root.GetName() if root and not asset_stage.GetPrimAtPath(root.GetPath()) else None
    asset_meshes = [p for p in asset_stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    to_asset = _to_asset(export_stage, asset_stage)
    pairs, unmatched, taken = [], [], set()
    for eprim in (p for p in export_stage.Traverse() if p.IsA(UsdGeom.Mesh)):
        aprim = _pair(eprim, asset_stage, asset_meshes, root, taken)
        if aprim is None:
            unmatched.append(str(eprim.GetPath()))
            continue
        taken.add(str(aprim.GetPath()))
        pairs.append(_read_pair(eprim, aprim, export_stage, asset_stage, root, to_asset, export_path, asset_path))
    render = asset_stage.GetPrimAtPath(usdstage.RENDER)

    def proxy():
        if usdstage.PROXY in taken or not (render and render.IsA(UsdGeom.Mesh)):
            return None
        return _read_proxy(asset_stage, render, asset_path)

    return EditInputs(pairs, unmatched, [str(p.GetPath()) for p in asset_meshes],
                      float(UsdGeom.GetStageMetersPerUnit(asset_stage)), proxy)


def write_edit_layer(overs: dict):
    """The edit layer (a new in-memory ``Usd.Stage``, default prim an ``over`` of ``/Face``) of sparse overs:
    ``overs`` prim path -> {``points`` (N, 3) (with its extent), ``normals`` (N, 3), ``st`` (K, 2): one value
    per corner, authored faceVarying with identity indices so the weaker layer's indices cannot scramble
    them}, each key optional, authored in the order given."""
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    from usdface.usd import stage as usdstage

    stage = Usd.Stage.CreateInMemory()
    usdstage.set_stage_metadata(stage)
    stage.SetDefaultPrim(stage.OverridePrim(usdstage.FACE))
    for path, over in overs.items():
        for key, value in over.items():
            mesh = UsdGeom.Mesh(stage.OverridePrim(path))
            if key == "points":
                mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(value.astype(np.float32)))
                lo, hi = value.min(axis=0), value.max(axis=0)
                mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
            elif key == "normals":
                mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(value.astype(np.float32)))
            elif key == "st":
                pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                             UsdGeom.Tokens.faceVarying)
                pv.Set(Vt.Vec2fArray.FromNumpy(value.astype(np.float32)))
                pv.SetIndices(Vt.IntArray.FromNumpy(np.arange(len(value), dtype=np.int32)))
            else:
                raise ValueError(f"write_edit_layer: unknown over {key!r}")
    return stage
