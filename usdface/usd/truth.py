"""The simulated subject's truth layer (``subject/truth.usda``, :mod:`usdface.simulators.subject`): its one writer and
its one reader.

``/Face/Skin/Mesh``: the exact surface (a render mesh with a ``faceRegion`` primvar, 1 inside the face region),
with the true feature points as ``usdface:truth:featureNames`` (token[]) and ``usdface:truth:featurePoints``
(point3f[]); ``/Face/Eyes/{Right,Left}``: the schematic eyes' meshes with their ``usdface:truth:center``,
``radius``, ``axis``, ``apex``, ``corneaRadius`` and ``corneaOffset`` (mm). The feature points are also in the
layer's provenance metrics (``features``).
"""

from __future__ import annotations

import os

import numpy as np

from usdface.errors import UsdFaceError


def write_truth_stage(points, faces, face_region, features: dict, eyes: dict):
    """The truth layer as an in-memory usdface stage.

    ``points`` (V, 3), ``faces`` (F, 3), ``face_region`` (V,) the exact surface; ``features`` name -> (3,);
    ``eyes`` ``"left"``/``"right"`` -> ``points``, ``faces``, ``normals`` of the eye's mesh and its ``center``,
    ``radius``, ``axis``, ``apex``, ``cornea_radius``, ``cornea_offset``.
    """
    from pxr import Sdf, UsdGeom, Vt

    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    stage = usdstage.new_stage()
    UsdGeom.Scope.Define(stage, usdstage.SKIN)
    mesh = usdmesh.write_render_mesh(stage, usdstage.RENDER, points, faces,
                                     primvars={"faceRegion": face_region})
    names = list(features)
    prim = mesh.GetPrim()
    prim.CreateAttribute("usdface:truth:featureNames", Sdf.ValueTypeNames.TokenArray, custom=True).Set(
        Vt.TokenArray(names))
    prim.CreateAttribute("usdface:truth:featurePoints", Sdf.ValueTypeNames.Point3fArray, custom=True).Set(
        Vt.Vec3fArray.FromNumpy(np.array([features[k] for k in names], np.float32)))
    UsdGeom.Scope.Define(stage, usdstage.EYES)
    for side, prim_name in (("right", "Right"), ("left", "Left")):
        e = eyes[side]
        m = usdmesh.write_render_mesh(stage, f"{usdstage.EYES}/{prim_name}", e["points"], e["faces"],
                                      normals=e["normals"])
        eye = m.GetPrim()
        for name, type_, value in (("center", Sdf.ValueTypeNames.Point3d, tuple(map(float, e["center"]))),
                                   ("radius", Sdf.ValueTypeNames.Double, float(e["radius"])),
                                   ("axis", Sdf.ValueTypeNames.Vector3d, tuple(map(float, e["axis"]))),
                                   ("apex", Sdf.ValueTypeNames.Point3d, tuple(map(float, e["apex"]))),
                                   ("corneaRadius", Sdf.ValueTypeNames.Double, float(e["cornea_radius"])),
                                   ("corneaOffset", Sdf.ValueTypeNames.Double, float(e["cornea_offset"]))):
            eye.CreateAttribute(f"usdface:truth:{name}", type_, custom=True).Set(value)
    return stage


def read_truth(path: str | os.PathLike) -> dict:
    """Points (V, 3), faces (F, 3), faceRegion (V,) bool, the true features and eyes of a ``truth.usda``.

    ``eyes`` maps ``"left"``/``"right"`` (the subject's sides) to the schematic eye's ``center`` (3,),
    ``radius``, optical ``axis`` (3,) unit, corneal ``apex`` (3,), ``cornea_radius`` and
    ``cornea_offset`` (mm), read from the eye prims' ``usdface:truth:*`` attributes.
    """
    from pxr import UsdGeom

    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(path)
    prim = stage.GetPrimAtPath(usdstage.RENDER)
    if not prim:
        raise UsdFaceError(f"has no truth mesh at {usdstage.RENDER}", path)
    mesh = UsdGeom.Mesh(prim)
    points = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
    region = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("faceRegion")
    region = (np.asarray(region.Get()) > 0.5) if region and region.HasValue() else np.ones(len(points), bool)
    # The eyeballs are part of the visible surface (the scanner sees them through the eye opening,
    # which the base mesh covers with skin): distances are measured to skin and eyeballs together.
    eyes = stage.GetPrimAtPath(usdstage.EYES)
    true_eyes = {}
    for child in (eyes.GetChildren() if eyes else []):
        if child.IsA(UsdGeom.Mesh):
            attrs = {name: child.GetAttribute(f"usdface:truth:{name}") for name in
                     ("center", "radius", "axis", "apex", "corneaRadius", "corneaOffset")}
            if all(a and a.HasValue() for a in attrs.values()):
                v = {k: a.Get() for k, a in attrs.items()}
                true_eyes[child.GetName().lower()] = {
                    "center": np.asarray(v["center"], np.float64), "radius": float(v["radius"]),
                    "axis": np.asarray(v["axis"], np.float64), "apex": np.asarray(v["apex"], np.float64),
                    "cornea_radius": float(v["corneaRadius"]), "cornea_offset": float(v["corneaOffset"])}
            eye = UsdGeom.Mesh(child)
            ep = np.asarray(eye.GetPointsAttr().Get(), np.float64)
            ef = np.asarray(eye.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
            faces = np.concatenate([faces, ef + len(points)])
            points = np.concatenate([points, ep])
            region = np.concatenate([region, np.ones(len(ep), bool)])
    features = usdstage.get_provenance(stage).get("metrics", {}).get("features", {})
    return {"points": points, "faces": faces, "face_region": region,
            "features": {k: np.asarray(v, np.float64) for k, v in features.items()}, "eyes": true_eyes}
