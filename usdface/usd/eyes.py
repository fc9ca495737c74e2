"""Authoring an eyeball: an ``Xform`` pivoting at the globe's centre, four meshes and their materials.

``write_eyeball(stage, "/Face/Eyes/Left", parts, pose, textures)`` defines

- ``/Face/Eyes/Left`` (``Xform``), ``xformOpOrder = [xformOp:translate, xformOp:orient:gaze,
  xformOp:orient:pose]``, so that ``p_head = c + G R p_local``:

  - ``xformOp:translate`` (double3): the pose's centre ``c``, the globe's centre in the parent's (head)
    frame: the pivot of every rotation below;
  - ``xformOp:orient:gaze`` (quatf, :data:`GAZE_OP`): the gaze rotation ``G`` in head-frame axes about the
    globe's centre; identity by default, time-sampled by the gaze layer (which overrides only this
    attribute's samples; the rest position stays in this layer);
  - ``xformOp:orient:pose`` (quatf): the eye's rest orientation ``R`` (columns: eye-local X, Y, Z in the
    head frame);

- child meshes ``Sclera``, ``Iris``, ``Pupil``, ``Cornea`` (``subdivisionScheme = none``, triangles,
  vertex normals, face-varying ``primvars:st``), points in eye-local millimetres;
- materials ``{prefix}Sclera``, ``{prefix}Iris``, ``{prefix}Pupil``, ``{prefix}Cornea`` (default prefix
  ``/Face/Looks/Eye`` + the Xform's name, e.g. ``/Face/Looks/EyeLeftIris``), each a ``UsdPreviewSurface``:

  - sclera: specular workflow, its texture as ``diffuseColor``, ``specularColor`` 0.021 (the tear film's
    normal-incidence reflectance, water n = 1.336: ((n - 1)/(n + 1))^2) and roughness 0.25;
  - iris: its texture, no specular lobe (the cornea in front of it reflects): the adapter renders it
    Lambertian;
  - pupil: dark Lambertian (:data:`PUPIL_COLOUR`);
  - cornea: ``bool usdface:cornea = true`` on the material, which the renderer's adapter
    (:mod:`usdface.render.materials`) turns into Mitsuba's ``thindielectric`` (specular reflection,
    straight transmission: the eye lit and seen through the cornea without refraction, as the paper does),
    plus a nearly transparent, glossy ``UsdPreviewSurface`` (``opacity`` 0.1, ``ior`` 1.376) for viewers.

Texture paths are authored as given (relative to the layer being written, e.g.
``./textures/eye_left_iris.exr``), with ``sourceColorSpace = raw`` (the textures are linear EXRs).
"""

from __future__ import annotations

import os

import numpy as np

from usdface.errors import UsdFaceError

PART_NAMES = {"sclera": "Sclera", "iris": "Iris", "pupil": "Pupil", "cornea": "Cornea"}
#: The op the gaze layer time-samples (quatf).
GAZE_OP = "xformOp:orient:gaze"
POSE_OP = "xformOp:orient:pose"
#: Normal-incidence reflectance of the tear film over the sclera (water, n = 1.336).
TEAR_FILM_F0 = ((1.336 - 1) / (1.336 + 1)) ** 2
SCLERA_ROUGHNESS = 0.25
#: The pupil's apparent reflectance: the fundus reflects a few percent (Delori & Pflibsen 1989,
#: "Spectral reflectance of the human ocular fundus", Appl. Opt. 28), of which off-axis light and a small
#: pupil let almost nothing back out: near black, a little red.
PUPIL_COLOUR = (0.006, 0.004, 0.004)
#: Le Grand's corneal index (as :data:`usdface.render.materials.CORNEA_IOR`), for viewers' preview.
CORNEA_IOR = 1.376
#: Fallback diffuse colours when a part has no texture (sclera off-white, iris mid-brown).
FALLBACK = {"sclera": (0.72, 0.66, 0.60), "iris": (0.10, 0.05, 0.02)}


def _rotation_quat(rotation):
    """``Gf.Quatf`` of a (3, 3) rotation matrix (columns: local axes in the parent frame)."""
    from pxr import Gf

    r = np.asarray(rotation, np.float64)
    if r.shape != (3, 3) or not np.isfinite(r).all():
        raise UsdFaceError(f"eye pose: rotation must be a finite 3 x 3 matrix (got shape {r.shape})")
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise UsdFaceError("eye pose: rotation is not a proper rotation (orthonormal, determinant +1)")
    # USD's matrices act on row vectors (p' = p M): M = R^T
    q = Gf.Matrix4d().SetRotate(Gf.Matrix3d(*r.T.ravel().tolist())).ExtractRotationQuat()
    return Gf.Quatf(float(q.GetReal()), *map(float, q.GetImaginary()))


def _pose(pose):
    """(centre (3,), rotation (3, 3)) of a pose object (``center``, ``rotation``) or a (4, 4) matrix."""
    if hasattr(pose, "center") and hasattr(pose, "rotation"):
        c, r = np.asarray(pose.center, np.float64), np.asarray(pose.rotation, np.float64)
    else:
        m = np.asarray(pose, np.float64)
        if m.shape != (4, 4):
            raise UsdFaceError(f"eye pose: need an object with center and rotation or a 4 x 4 matrix (got {m.shape})")
        c, r = m[:3, 3], m[:3, :3]
    if c.shape != (3,) or not np.isfinite(c).all():
        raise UsdFaceError("eye pose: center must be 3 finite numbers")
    return c, r


def _st_reader(stage, material_path):
    from pxr import Sdf, UsdShade

    reader = UsdShade.Shader.Define(stage, f"{material_path}/stReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    return reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)


def _preview_material(stage, path, diffuse, texture=None, specular=None, roughness=0.5, opacity=1.0, ior=None):
    """A ``UsdPreviewSurface`` material; ``specular`` None: no specular lobe (specular workflow, colour 0)."""
    from pxr import Sdf, UsdShade

    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Preview")
    shader.CreateIdAttr("UsdPreviewSurface")
    d = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture is not None:
        tex = UsdShade.Shader.Define(stage, f"{path}/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(os.fspath(texture)))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(_st_reader(stage, path))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set((*map(float, diffuse), 1.0))
        d.ConnectToSource(tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    else:
        d.Set(tuple(map(float, diffuse)))
    shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set((float(specular or 0.0),) * 3)
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    if opacity < 1:
        shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(float(opacity))
    if ior is not None:
        shader.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(float(ior))
    material.CreateSurfaceOutput().ConnectToSource(shader.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    return material


def write_eyeball(stage, prim_path: str, parts: dict, pose, texture_paths: dict | None = None,
                  material_prefix: str | None = None):
    """Define one eyeball at ``prim_path`` (see the module docstring for what is authored).

    Parameters
    ----------
    stage : pxr.Usd.Stage
    prim_path : str
        E.g. ``/Face/Eyes/Left`` (the subject's left).
    parts : dict
        ``{"sclera", "iris", "pupil", "cornea"}`` -> ``(points (N, 3), faces (M, 3), uv (N, 2),
        normals (N, 3))`` in eye-local millimetres (:func:`usdface.eyes.model.eyeball_parts`).
    pose : object with ``center`` (3,) and ``rotation`` (3, 3), or a (4, 4) matrix
        Eye-local to the parent's frame: ``p = rotation @ p_local + center``.
    texture_paths : dict, optional
        ``{"sclera": path, "iris": path}``: asset paths as they are to be authored (relative to the layer).
    material_prefix : str, optional
        Default ``/Face/Looks/Eye`` + the prim's name.

    Returns
    -------
    pxr.UsdGeom.Xform
    """
    from pxr import Gf, Sdf, UsdGeom, UsdShade

    from usdface.usd import material as usdmaterial
    from usdface.usd import mesh as usdmesh

    missing = sorted(set(PART_NAMES) - set(parts))
    if missing:
        raise UsdFaceError(f"eyeball {prim_path}: missing parts {', '.join(missing)}")
    centre, rotation = _pose(pose)
    quat = _rotation_quat(rotation)
    textures = dict(texture_paths or {})
    unknown = sorted(set(textures) - {"sclera", "iris"})
    if unknown:
        raise UsdFaceError(f"eyeball {prim_path}: textures only for sclera and iris (got {', '.join(unknown)})")

    xform = UsdGeom.Xform.Define(stage, prim_path)
    xform.AddTranslateOp().Set(Gf.Vec3d(*map(float, centre)))
    xform.AddOrientOp(UsdGeom.XformOp.PrecisionFloat, "gaze").Set(Gf.Quatf(1.0, 0.0, 0.0, 0.0))
    xform.AddOrientOp(UsdGeom.XformOp.PrecisionFloat, "pose").Set(quat)

    name = Sdf.Path(prim_path).name
    prefix = material_prefix or f"/Face/Looks/Eye{name}"
    looks = Sdf.Path(prefix).GetParentPath()
    if not stage.GetPrimAtPath(looks):
        UsdGeom.Scope.Define(stage, looks)
    materials = {
        "sclera": _preview_material(stage, f"{prefix}Sclera", FALLBACK["sclera"], textures.get("sclera"),
                                    specular=TEAR_FILM_F0, roughness=SCLERA_ROUGHNESS),
        "iris": _preview_material(stage, f"{prefix}Iris", FALLBACK["iris"], textures.get("iris"), roughness=0.6),
        "pupil": _preview_material(stage, f"{prefix}Pupil", PUPIL_COLOUR, roughness=0.6),
        "cornea": _preview_material(stage, f"{prefix}Cornea", (0.0, 0.0, 0.0), specular=None, roughness=0.02,
                                    opacity=0.1, ior=CORNEA_IOR),
    }
    cornea_mat = materials["cornea"].GetPrim()
    cornea_mat.CreateAttribute("usdface:cornea", Sdf.ValueTypeNames.Bool, custom=True).Set(True)
    shader = UsdShade.Shader(stage.GetPrimAtPath(f"{prefix}Cornea/Preview"))
    shader.GetInput("useSpecularWorkflow").Set(0)  # metallic workflow: the specular lobe follows ior

    for key, child in PART_NAMES.items():
        points, faces, uv, normals = (np.asarray(a) for a in parts[key])
        mesh = usdmesh.write_render_mesh(stage, f"{prim_path}/{child}", points, faces, uv=uv, normals=normals)
        usdmaterial.bind_material(mesh, materials[key])
    return xform


def gaze_op(stage, prim_path: str):
    """The ``xformOp:orient:gaze`` op of an eyeball written by :func:`write_eyeball` (for the gaze stage)."""
    from pxr import UsdGeom

    attr = stage.GetPrimAtPath(prim_path).GetAttribute(GAZE_OP) if stage.GetPrimAtPath(prim_path) else None
    if not attr:
        raise UsdFaceError(f"no eyeball with a gaze op at {prim_path}")
    return UsdGeom.XformOp(attr)


#: What the eyes stage authors on each eyeball's Xform beside its ops (read back by the gaze and motion stages).
EYE_ATTRIBUTES = ("usdface:lidUpperRest", "usdface:lidLowerRest", "usdface:eye:globeRadius",
                  "usdface:eye:corneaRadius", "usdface:eye:corneaOffset")


def read_eyeball(stage, prim_path: str, source=None) -> dict:
    """An eyeball's rest pose and sizes as written by the eyes stage.

    Returns a dict with ``center`` (3,) and ``rotation`` (3, 3) (columns: eye-local X, Y, Z in the
    parent's frame), ``lid_rest`` (upper, lower margin angles, degrees above the optical axis) and
    ``eyeball`` (globe radius, cornea radius, cornea offset, mm).
    """
    from pxr import Gf, UsdGeom

    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not prim.IsA(UsdGeom.Xform):
        raise UsdFaceError(f"has no eyeball at {prim_path}: give the eyes stage's layer", source)
    values = {a: prim.GetAttribute(a).Get() if prim.HasAttribute(a) else None
              for a in ("xformOp:translate", POSE_OP) + EYE_ATTRIBUTES}
    missing = [a for a, v in values.items() if v is None]
    if missing:
        raise UsdFaceError(f"{prim_path} lacks the eyeball's {', '.join(missing)}", source)
    # Gf matrices act on row vectors: the rotation's columns (eye-local axes) are the Gf matrix's rows
    rotation = np.array(Gf.Matrix4d().SetRotate(Gf.Quatd(values[POSE_OP])).ExtractRotationMatrix()).T
    center = np.array(values["xformOp:translate"], np.float64)
    sizes = tuple(float(values[a]) for a in EYE_ATTRIBUTES[2:])
    lid = (float(values[EYE_ATTRIBUTES[0]]), float(values[EYE_ATTRIBUTES[1]]))
    if not (np.isfinite(center).all() and np.isfinite(rotation).all() and np.isfinite(lid + sizes).all()):
        raise UsdFaceError(f"{prim_path}: the eyeball's pose or sizes are not finite", source)
    return {"center": center, "rotation": rotation, "lid_rest": lid, "eyeball": sizes}


def write_eyeball_metadata(prim, lid_rest, eyeball) -> None:
    """Author :data:`EYE_ATTRIBUTES` on an eyeball's Xform: the lid margins' rest angles (degrees) and the
    eyeball's sizes (globe radius, cornea radius, cornea offset, mm), read back by :func:`read_eyeball`."""
    from pxr import Sdf

    prim = prim.GetPrim() if hasattr(prim, "GetPrim") else prim
    for name, value in zip(EYE_ATTRIBUTES, tuple(lid_rest) + tuple(eyeball)):
        kind = Sdf.ValueTypeNames.Float if "lid" in name else Sdf.ValueTypeNames.Double
        prim.CreateAttribute(name, kind, custom=True).Set(float(value))


def write_eyes_layer(mesh: dict, poses: dict, lid_rest: dict, parts, eyeball, textures: dict, *, level: int,
                     geometry, source):
    """The eyes layer (a new ``Usd.Stage``, to be exported): both eyeballs and the stitched skin.

    Parameters
    ----------
    mesh : the stitch's mesh (:func:`usdface.eyes.stitch.stitch`): ``points`` (V, 3), ``faces`` (T, 3), ``uv``,
        ``uv_indices``, ``primvars`` (name -> per-vertex array), ``lid_upper``, ``lid_lower``, ``taper`` (V,),
        ``features`` (name -> vertex), ``lip_pairs`` (P, 2), ``from_face`` (V,) (the geometry layer's vertex
        each came from, -1 for a new one)
    poses, lid_rest : side -> the eye's pose and its (upper, lower) rest lid angles (degrees)
    parts : :func:`usdface.eyes.model.eyeball_parts`; eyeball : (globe radius, cornea radius, cornea offset)
    textures : ``left_iris``, ``right_iris``, ``sclera`` -> asset paths relative to the layer
    level : the fit's subdivision level (the stitch adds none); geometry : the geometry layer's stage (its
        proxy and lod variants are carried over); source : its path, for errors
    """
    from types import SimpleNamespace

    from pxr import Sdf, UsdGeom, Vt

    from usdface.geometry.query import vertex_normals
    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage
    from usdface.usd.restface import STITCHED

    m = mesh
    stage = usdstage.new_stage()
    UsdGeom.Scope.Define(stage, usdstage.SKIN)
    UsdGeom.Scope.Define(stage, usdstage.EYES)
    for side, name in (("left", "Left"), ("right", "Right")):
        eye = write_eyeball(stage, f"{usdstage.EYES}/{name}", parts, poses[side],
                            {"sclera": textures["sclera"], "iris": textures[f"{side}_iris"]})
        # the lid rest angles (the gaze stage's lids start there) and the sizes (the motion stage's lids slide
        # over the cornea, never into it)
        write_eyeball_metadata(eye, lid_rest[side], eyeball)
    primvars = {k: v for k, v in m["primvars"].items() if k != "displayColor"}
    primvars.update(lidUpper=m["lid_upper"], lidLower=m["lid_lower"], taper=m["taper"])
    skin = usdmesh.write_render_mesh(stage, usdstage.RENDER, m["points"], m["faces"], m["uv"], m["uv_indices"],
                                     normals=vertex_normals(m["points"], m["faces"]), primvars=primvars)
    # the displayColor variants for the stitched skin's own vertex count: the skin colour, the fit-error heat map
    usdmesh.write_display_color_variants(
        skin, usdmesh.error_colors(m["primvars"]["fitError"]) if "fitError" in m["primvars"] else None)
    # the geometry layer's proxy and the lod variants beside the re-authored skin (the motion stage reads both)
    usdmesh.copy_proxy(geometry, stage, source)
    prim = skin.GetPrim()
    # the features and lip pairs renumbered by the stitch; the level stays the fit's (the stitch adds no level)
    usdmesh.apply_face_api(skin, SimpleNamespace(features=m["features"], lip_pairs=np.asarray(m["lip_pairs"])),
                           role="render", level=level)
    prim.CreateAttribute(STITCHED, Sdf.ValueTypeNames.Bool, custom=True).Set(True)
    pv = UsdGeom.PrimvarsAPI(skin).CreatePrimvar("fromFace", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex)
    pv.Set(Vt.IntArray.FromNumpy(np.asarray(m["from_face"], np.int32)))
    return stage
