"""Reading and writing the base face mesh: every fitted face shares its topology and features.

The shipped base mesh is ``usdface/resources/base.usda`` (``/Face/Skin/Control``,
a Loop mesh with ``FaceMeshAPI``), derived from the CC0 MakeHuman head by
``scripts/derive/make_basemesh.py``.
"""

from __future__ import annotations

import os
import pathlib

from usdface import files
from usdface.errors import UsdFaceError
from usdface.geometry.facemesh import FaceMesh
from usdface.geometry.query import longest_side
from usdface.usd import mesh as usdmesh
from usdface.usd import stage as usdstage

#: The shipped base mesh (package data).
DEFAULT_PATH = files.resource_path("base.usda")


def save_base_mesh(mesh: FaceMesh, path: str | os.PathLike, provenance: dict | None = None) -> pathlib.Path:
    """Write a base mesh as a usdface layer: ``/Face/Skin/Control`` with ``FaceMeshAPI``.

    Parameters
    ----------
    mesh : FaceMesh
    path : path of the ``.usda``/``.usdc`` layer (written atomically)
    provenance : dict, optional
        ``{"parameters": ..., "inputs": ..., "metrics": ...}`` for ``customLayerData``.
    """
    stage = base_mesh_stage(mesh)
    provenance = provenance or {}
    usdstage.set_provenance(stage, "basemesh", provenance.get("parameters"), provenance.get("inputs"),
                            provenance.get("metrics"))
    return usdstage.save_atomic(stage, path)


def base_mesh_stage(mesh: FaceMesh):
    """An in-memory usdface stage holding ``mesh`` at ``/Face/Skin/Control`` with ``FaceMeshAPI``."""
    from pxr import UsdGeom

    stage = usdstage.new_stage()
    UsdGeom.Scope.Define(stage, usdstage.SKIN)
    control = usdmesh.write_loop_mesh(stage, usdstage.CONTROL, mesh.points, mesh.faces, mesh.sharp_edges, mesh.uv)
    usdmesh.apply_face_api(control, mesh, role="control")
    return stage


#: The extents (largest side of the bounding box, mm) a face's base mesh may have: a head is 150-300 mm; a
#: layer outside these is scaled or mislabelled (a 1e30 mm "face" once passed unnoticed).
MIN_EXTENT_MM, MAX_EXTENT_MM = 20.0, 2000.0
#: The looser extents any face mesh that is shot, rendered, previewed, subdivided or read as a rest face may
#: have: outside them it is in other units than its layer says (metres read as millimetres span 0.2 mm, a
#: millimetre face in a metre layer 200 m), while a test's small patch or a child's face still passes.
ANY_FACE_MM = (1.0, 10_000.0)


def load_base_mesh(path: str | os.PathLike | None = None) -> FaceMesh:
    """Read a base (or fitted) face mesh: the control mesh at ``/Face/Skin/Control`` of a usdface layer.

    Parameters
    ----------
    path : path, optional
        Defaults to the shipped base mesh, :data:`DEFAULT_PATH`.
    """
    from pxr import UsdGeom

    path = pathlib.Path(path) if path is not None else DEFAULT_PATH
    stage = usdstage.open_stage(path)
    usdstage.check_frame(stage, path)  # the control points are read as millimetres, Y up
    prim = stage.GetPrimAtPath(usdstage.CONTROL)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise UsdFaceError(f"has no control mesh at {usdstage.CONTROL}", path)
    data = usdmesh.read_loop_mesh(UsdGeom.Mesh(prim), source=path)
    if data.face is None:
        raise UsdFaceError(f"{usdstage.CONTROL} is not a usdface face mesh (no FaceMeshAPI)", path)
    wrong = extent_problem(data.face.points)
    if wrong:
        raise UsdFaceError(f"{usdstage.CONTROL} {wrong}", path)
    return data.face


def check_face_size(points, prim, source=None, what: str = "a face's mesh") -> None:
    """Refuse (:class:`UsdFaceError` naming ``source``) the points (V, 3) of a face mesh ``prim`` whose size,
    in its stage's units, lies outside :data:`ANY_FACE_MM`: a face in other units than its layer says."""
    from pxr import UsdGeom

    wrong = extent_problem(points, what, UsdGeom.GetStageMetersPerUnit(prim.GetStage()) * 1000.0, ANY_FACE_MM)
    if wrong:
        raise UsdFaceError(f"{prim.GetPath()} {wrong}", source)


def extent_problem(points, what: str = "a face's base mesh", mm_per_unit: float = 1.0,
                   bounds: tuple[float, float] = (MIN_EXTENT_MM, MAX_EXTENT_MM)) -> str:
    """Why (V, 3) points (in units of ``mm_per_unit`` millimetres) cannot be ``what`` (a face's control, render
    or proxy mesh) by their size, or "" (finite points whose bounding box's largest side lies in ``bounds``,
    millimetres: by default a base mesh's, :data:`ANY_FACE_MM` for any face mesh)."""
    extent = longest_side(points) * mm_per_unit
    lo, hi = bounds
    if lo <= extent <= hi:
        return ""
    return (f"spans {extent:.4g} mm: {what} spans about 150-300 mm (between {lo:g} and {hi:g} accepted); is it "
            f"scaled, or in other units than its metersPerUnit says?")
