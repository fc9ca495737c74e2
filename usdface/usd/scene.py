"""The albedo simulator's photo studio as a USD stage (:mod:`usdface.simulators.photos` makes the geometry): the
rest asset under its pose, the hat, the reference sample, the white card and the backdrop as Lambertian
``UsdPreviewSurface`` meshes, ``UsdLux.SphereLight``\\ s and the pinhole camera, rendered by usdface's own
adapter like any other stage. World = the camera's OpenCV frame, millimetres, Y up.
"""

from __future__ import annotations

import pathlib
from typing import NamedTuple

import numpy as np

from usdface.usd import stage as usdstage


class Diffuse(NamedTuple):
    """A Lambertian look (``/Sim/Looks/<name>``): a constant ``colour`` (3,), or a ``texture`` read raw with an
    optional ``scale`` and ``bias`` (4,) each."""

    name: str
    colour: object = None
    texture: str | None = None
    scale: tuple | None = None
    bias: tuple | None = None


class SceneMesh(NamedTuple):
    """A mesh of the studio: its prim ``name``, ``points`` (N, 3), ``faces`` (F, k), its ``look`` and optional
    per-vertex ``st`` (N, 2)."""

    name: str
    points: object
    faces: object
    look: Diffuse
    st: object = None


class SphereLight(NamedTuple):
    """A small spherical light: ``name``, ``position`` (3,) and ``radius`` (mm), ``radiance`` (3,)."""

    name: str
    position: object
    radius: float
    radiance: object


def _diffuse_material(stage, look: Diffuse):
    """A Lambertian ``UsdPreviewSurface`` (specular workflow, specularColor 0: the adapter's ``diffuse``)."""
    from pxr import Gf, Sdf, UsdShade

    path = f"/Sim/Looks/{look.name}"
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, f"{path}/Preview")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    sh.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    diffuse = sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if look.texture is None:
        diffuse.Set(Gf.Vec3f(*[float(c) for c in look.colour]))
    else:
        reader = UsdShade.Shader.Define(stage, f"{path}/stReader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
        tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(look.texture))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        if look.scale is not None:
            tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*look.scale))
        if look.bias is not None:
            tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*look.bias))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def _mesh(stage, path: str, mesh: SceneMesh):
    """The mesh at ``path`` (no subdivision), its look defined first and bound."""
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    material = _diffuse_material(stage, mesh.look)
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(mesh.points, np.float32)))
    f = np.asarray(mesh.faces, np.int32)
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(f), f.shape[1], np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(f.ravel()))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if mesh.st is not None:
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec2fArray.FromNumpy(np.asarray(mesh.st, np.float32)))
    UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(material)
    return m


def _diffuse_only(prim) -> None:
    """Author ``specularColor = 0`` (specular workflow) on the ``UsdPreviewSurface`` bound to ``prim``."""
    from pxr import Gf, Sdf, UsdShade

    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    if not material:
        return
    out = material.GetSurfaceOutput()
    if not (out and out.HasConnectedSource()):
        return
    shader = UsdShade.Shader(out.GetConnectedSource()[0].GetPrim())
    if shader.GetIdAttr().Get() == "UsdPreviewSurface":
        shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))


def photo_stage(face_path, albedo_texture, face_to_cam, hat_to_cam, hat_meshes, meshes, lights, pinhole):
    """The studio as an in-memory ``Usd.Stage``.

    Parameters
    ----------
    face_path : the rest asset, sublayered (None: a photograph without the subject); its ``/Face`` transform is
        replaced by ``face_to_cam`` (N, 4, 4) at time codes 0 .. N-1, its skin bound to a Lambertian look reading
        ``albedo_texture``; every other mesh but the eyeballs is made invisible (the corneas too), and the
        eyeballs' preview surfaces lose their specular lobe (cross-polarised light)
    hat_to_cam : (N, 4, 4) the hat's placement per time code (``/Sim/Hat``), or None; hat_meshes : its
        :class:`SceneMesh` es in the hat's frame
    meshes : the other :class:`SceneMesh` es (camera frame), under ``/Sim``
    lights : :class:`SphereLight` s: ``normalize = 0``, ``intensity`` the brightest channel's radiance, ``color``
        the ratios
    pinhole : the :class:`usdface.io.capture.Camera` written at ``/Sim/Camera``
    """
    from pxr import Usd, UsdGeom, UsdLux, UsdShade

    from usdface.usd.capture import write_camera

    stage = Usd.Stage.CreateInMemory("albedo_sample.usda")
    UsdGeom.SetStageMetersPerUnit(stage, 0.001)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = stage.GetRootLayer()
    if face_path is not None:
        root.subLayerPaths.append(str(pathlib.Path(face_path).resolve()))
    UsdGeom.Xform.Define(stage, "/Sim")
    UsdGeom.Scope.Define(stage, "/Sim/Looks")
    n_times = 0 if face_to_cam is None else len(face_to_cam)
    if n_times:
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(max(n_times - 1, 0))
    if face_path is not None:
        face = stage.GetPrimAtPath("/Face")
        xf = UsdGeom.Xformable(face)
        xf.ClearXformOpOrder()  # the rest pose: the asset's own /Face transform (if any) is replaced
        op = xf.AddTransformOp(opSuffix="albedoSample")
        for t, m in enumerate(face_to_cam):
            op.Set(usdstage.gf_matrix(m), Usd.TimeCode(t))
        skin = _diffuse_material(stage, Diffuse("TrueSkin", texture=albedo_texture))
        for prim in Usd.PrimRange(face):
            if not prim.IsA(UsdGeom.Mesh):
                continue
            path = str(prim.GetPath())
            if path == "/Face/Skin/Mesh":
                UsdShade.MaterialBindingAPI.Apply(prim).Bind(skin, UsdShade.Tokens.strongerThanDescendants)
            elif not path.startswith("/Face/Eyes/") or "cornea" in prim.GetName().lower():
                UsdGeom.Imageable(prim).MakeInvisible()
            else:  # the polariser removes the sclera's specular reflection too: its preview surface made diffuse
                _diffuse_only(prim)
    if hat_to_cam is not None:
        hop = UsdGeom.Xform.Define(stage, "/Sim/Hat").AddTransformOp()
        for t, m in enumerate(hat_to_cam):
            hop.Set(usdstage.gf_matrix(m), Usd.TimeCode(t))
        for mesh in hat_meshes:
            _mesh(stage, f"/Sim/Hat/{mesh.name}", mesh)
    for mesh in meshes:
        _mesh(stage, f"/Sim/{mesh.name}", mesh)
    UsdGeom.Scope.Define(stage, "/Sim/Lights")
    for lt in lights:
        sl = UsdLux.SphereLight.Define(stage, f"/Sim/Lights/{lt.name}")
        L = np.asarray(lt.radiance, np.float64)
        sl.CreateRadiusAttr(float(lt.radius))
        sl.CreateIntensityAttr(float(L.max()))
        sl.CreateColorAttr(tuple(float(c) for c in L / L.max()))
        sl.CreateNormalizeAttr(False)
        sl.AddTranslateOp().Set(tuple(float(c) for c in lt.position))
    write_camera(stage, "/Sim/Camera", pinhole)
    return stage
