"""The rest face as one typed value (:class:`RestFace`): the one reader of ``/Face/Skin/Mesh`` that the
eyes, motion and albedo stages (and the benchmarks) share, instead of a dict each.

A rest face is a geometry layer (the fit stage's render mesh) or an eyes layer (the same mesh with the
eyes stitched in: ``usdface:stitched``, ``primvars:taper``, the lid weights), or a root composing them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError

#: The attribute the eyes stage authors on a skin it stitched.
STITCHED = "usdface:stitched"


@dataclass(frozen=True)
class RestMesh:
    """A triangle mesh of the rest face: ``points`` (V, 3) mm, ``faces`` (F, 3) int64."""

    points: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class RestFace:
    """The skin of a rest face (``/Face/Skin/Mesh``), in its prim's own coordinates.

    Attributes
    ----------
    points : (V, 3) float64, millimetres
    faces : (F, 3) int64 triangles
    uv : (K, 2) float64 or None; uv_indices : (F, 3) int64 or None (face-varying ``st``)
    features : name -> vertex index (FaceMeshAPI), every index checked against V
    lip_pairs : (P, 2) int64 vertex pairs across the mouth, checked against V
    primvars : name -> (V,) or (V, k) float64: every vertex- or varying-interpolated primvar but ``st``
    level : the render mesh's subdivision level (``usdface:subdivisionLevel``; 0 when not authored)
    stitched : whether the eyes stage stitched the eyes into it
    proxy : ``/Face/Skin/Proxy`` as a :class:`RestMesh`, or None
    """

    points: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    uv_indices: np.ndarray | None
    features: dict[str, int]
    lip_pairs: np.ndarray
    primvars: dict[str, np.ndarray] = field(default_factory=dict)
    level: int = 0
    stitched: bool = False
    proxy: RestMesh | None = None

    def feature_points(self) -> dict[str, np.ndarray]:
        """Name -> (3,) position of every feature."""
        return {n: self.points[i] for n, i in self.features.items()}

    def vertex_map(self, name: str, source=None, hint: str = "") -> np.ndarray:
        """The per-vertex primvar ``name`` (V,), finite; :class:`UsdFaceError` naming ``source`` when it is
        missing, of another length or not finite (``hint`` says which layer has it)."""
        from usdface.usd import stage as usdstage

        values = self.primvars.get(name)
        if values is None or values.shape != (len(self.points),) or not np.isfinite(values).all():
            raise UsdFaceError(f"{usdstage.RENDER} has no finite primvars:{name} per vertex"
                               + (f": {hint}" if hint else ""), source)
        return values


def read_rest_face(stage, source, *, stitched: bool | None = None, structure: bool = True,
                   hint: str = "give the rest face") -> RestFace:
    """The rest face of an open ``stage`` (read from ``source``, named in errors).

    Parameters
    ----------
    stitched : True to require a skin the eyes stage stitched, False to refuse one, None for either
    structure : require FaceMeshAPI (features and lip pairs); without it ``features`` may be empty
    hint : what to give instead, appended to the errors about the wrong kind of layer

    Raises
    ------
    UsdFaceError
        For a missing, malformed or wrong kind of skin (:func:`usdface.usd.mesh.read_mesh_arrays`'s checks,
        features or lip pairs naming vertices the mesh does not have).
    """
    from pxr import UsdGeom

    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    usdstage.check_frame(stage, source)  # the points are read as millimetres, Y up
    prim = stage.GetPrimAtPath(usdstage.RENDER)
    is_stitched = bool(prim and prim.HasAttribute(STITCHED) and prim.GetAttribute(STITCHED).Get())
    if not prim or not prim.IsA(UsdGeom.Mesh) or (stitched and not is_stitched):
        raise UsdFaceError(f"has no {'stitched skin' if stitched else 'render mesh'} at {usdstage.RENDER}: {hint}",
                           source)
    if stitched is False and is_stitched:
        raise UsdFaceError(f"{usdstage.RENDER} is stitched already: {hint}", source)
    mesh = UsdGeom.Mesh(prim)
    points, faces, uv, uv_indices = usdmesh.read_mesh_arrays(mesh, source=source)
    from usdface.usd.basemesh import check_face_size

    check_face_size(points, prim, source, "a face's skin")
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    found = usdmesh.read_face_structure(prim, source)
    if found is None and structure:
        raise UsdFaceError(f"{usdstage.RENDER} has no FaceMeshAPI (features, lip pairs): {hint}", source)
    features, lip_pairs = found if found is not None else ({}, np.zeros((0, 2), np.int64))
    bad = [n for n, i in features.items() if not 0 <= i < len(points)]
    if bad:
        raise UsdFaceError(f"{usdstage.RENDER}: feature {bad[0]!r} names vertex {features[bad[0]]}, past its "
                           f"{len(points)} points", source)
    if len(lip_pairs) and (lip_pairs.min() < 0 or lip_pairs.max() >= len(points)):
        raise UsdFaceError(f"{usdstage.RENDER}: usdface:lipPairs name vertices past its {len(points)} points",
                           source)
    primvars = {}
    for pv in UsdGeom.PrimvarsAPI(mesh).GetPrimvars():
        name = pv.GetPrimvarName()
        if name == "st" or pv.GetInterpolation() not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            continue
        values = pv.ComputeFlattened()
        values = np.asarray(values, np.float64) if values is not None else None
        if values is not None and len(values) == len(points) and values.ndim in (1, 2):
            primvars[name] = values
    proxy = None
    proxy_prim = stage.GetPrimAtPath(usdstage.PROXY)
    if proxy_prim and proxy_prim.IsA(UsdGeom.Mesh):
        pp, pf, _, _ = usdmesh.read_mesh_arrays(UsdGeom.Mesh(proxy_prim), source=source)
        proxy = RestMesh(pp, np.asarray(pf, np.int64).reshape(-1, 3))
    level = prim.GetAttribute("usdface:subdivisionLevel").Get()
    return RestFace(points=points, faces=faces, uv=uv, uv_indices=uv_indices, features=features,
                    lip_pairs=lip_pairs, primvars=primvars, level=int(level or 0), stitched=is_stitched, proxy=proxy)


def open_rest_face(path, **options) -> RestFace:
    """:func:`read_rest_face` of the layer (or composed root) at ``path``."""
    from usdface.usd import stage as usdstage

    return read_rest_face(usdstage.open_stage(path), usdstage.source_name(path), **options)


def render_feature_points(face_path, output_path) -> dict:
    """name -> (3,) head-frame position of the features of the rest asset ``face_path``'s render mesh (its
    FaceMeshAPI features); refuses a root layer that includes ``output_path``, the layer being written."""
    import os

    from pxr import UsdGeom

    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(face_path)
    source = usdstage.source_name(face_path)  # one file, or several layers
    target = os.path.realpath(output_path)
    for layer in stage.GetUsedLayers():
        real = layer.realPath
        if real and os.path.realpath(real) == target:
            raise UsdFaceError(f"includes {os.path.basename(output_path)}, the layer being written: give the rest "
                               f"asset (geometry + eyes), not a root that composes the head motion", source)
    prim = stage.GetPrimAtPath(usdstage.RENDER)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise UsdFaceError(f"has no render mesh at {usdstage.RENDER}: give the rest asset", source)
    structure = usdmesh.read_face_structure(prim, source)
    if structure is None or not structure[0]:
        raise UsdFaceError(f"{usdstage.RENDER} has no FaceMeshAPI features to register the clicks against", source)
    points, _, _, _ = usdmesh.read_mesh_arrays(UsdGeom.Mesh(prim), source=source)
    features = {name: np.asarray(points[i], np.float64) for name, i in structure[0].items() if 0 <= i < len(points)}
    return features
