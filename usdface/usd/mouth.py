"""The mouth layer: ``/Face/Mouth`` (upper arch, jaw, oral cavity) and its materials ``/Face/Looks/Mouth*``.

- ``/Face/Mouth`` (``Scope``)

  - ``Upper`` (``Xform``, rigid with the head): ``Teeth``, ``Gums``;
  - ``Jaw`` (``Xform``): ``xformOpOrder = [xformOp:translate:pivot, xformOp:orient:jaw, xformOp:translate:slide,
    !invert!xformOp:translate:pivot]``: the jaw turns by ``orient:jaw`` about the temporomandibular axis's
    midpoint (``translate:pivot``, the two condyles in ``usdface:jaw:condyles``) and slides by
    ``translate:slide`` (head frame); identity at rest, time-sampled by the motion stage. It carries ``Teeth``,
    ``Gums`` and ``Tongue``, whose points are in the head's frame (the ops cancel at rest);
  - ``Cavity`` (``Mesh``): the oral cavity's wall, seen from inside (its normals face the cavity); its first
    ``usdface:mouth:rimCount`` points are the skin's mouth boundary (``primvars:fromSkin`` names each one's skin
    vertex, -1 elsewhere), so nothing shows through the seam; ``primvars:displayColor`` its albedo darkened
    with depth, which the viewers' preview surface reads.

- ``/Face/Looks/MouthEnamel``, ``MouthGums``, ``MouthTongue``, ``MouthCavity``: the skin material's network
  (:func:`usdface.usd.material.write_skin_material`): the Lafortune shader for the renderer, with one Phong-like
  lobe per tissue (:func:`usdface.shading.lafortune.phong_lobe`), and a ``UsdPreviewSurface`` for viewers.

Every mesh has default purpose (the same in the render and the proxy view) and vertex normals.
"""

from __future__ import annotations

import numpy as np

MOUTH = "/Face/Mouth"
JAW = "/Face/Mouth/Jaw"
UPPER = "/Face/Mouth/Upper"
CAVITY = "/Face/Mouth/Cavity"
#: The op the motion stage time-samples (the jaw's rotation about its hinge) and the slide after it.
JAW_OP = "xformOp:orient:jaw"
SLIDE_OP = "xformOp:translate:slide"
CONDYLES = "usdface:jaw:condyles"
RIM_COUNT = "usdface:mouth:rimCount"

#: Per tissue: diffuse albedo (linear RGB), the lobe's normal-incidence reflectance and roughness, the
#: preview's refractive index. The albedos are approximate CIELAB colours of dental colourimetry converted to
#: linear sRGB: enamel about L* 75, b* 18 (a Vita A2 shade), attached gingiva about L* 52, a* 28, the tongue's
#: dorsum and the buccal mucosa darker and redder (Paravina & Powers, "Esthetic Color Training in Dentistry",
#: 2004). The specular lobes are a wet surface's: water's normal-incidence reflectance 0.02 over mucosa
#: (saliva, n = 1.33), 0.04 over enamel (n = 1.63 under its film), sharp (roughness 0.1-0.15), the tongue's
#: papillae rougher (0.3).
TISSUES = {
    "Enamel": {"albedo": (0.53, 0.47, 0.33), "rho_s": 0.04, "alpha": 0.10, "ior": 1.5},
    "Gums": {"albedo": (0.36, 0.14, 0.12), "rho_s": 0.02, "alpha": 0.12, "ior": 1.33},
    "Tongue": {"albedo": (0.32, 0.13, 0.12), "rho_s": 0.02, "alpha": 0.30, "ior": 1.33},
    "Cavity": {"albedo": (0.30, 0.10, 0.10), "rho_s": 0.02, "alpha": 0.15, "ior": 1.33},
}


def _materials(stage, definition, enamel=None):
    from pxr import Sdf, UsdShade

    from usdface.shading.lafortune import phong_lobe
    from usdface.usd import material as usdmaterial

    out = {}
    for name, t in TISSUES.items():
        albedo = enamel if name == "Enamel" and enamel is not None else t["albedo"]
        out[name] = usdmaterial.write_skin_material(
            stage, f"/Face/Looks/Mouth{name}", lobes=phong_lobe(t["rho_s"], t["alpha"]), albedo=albedo,
            definition=definition, preview_ior=t["ior"], preview_roughness=t["alpha"] ** 0.5)
    # the cavity's preview reads its vertex colours (the albedo darkened with depth): viewers have no light
    # transport to darken it
    mp = out["Cavity"].GetPath()
    reader = UsdShade.Shader.Define(stage, mp.AppendChild("ShadeReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("displayColor")
    reader.CreateInput("fallback", Sdf.ValueTypeNames.Float3).Set(tuple(map(float, TISSUES["Cavity"]["albedo"])))
    preview = UsdShade.Shader(stage.GetPrimAtPath(mp.AppendChild("Preview")))
    preview.GetInput("diffuseColor").ConnectToSource(reader.CreateOutput("result", Sdf.ValueTypeNames.Float3))
    return out


def _mesh(stage, path, points, faces, material, primvars=None):
    from usdface.geometry.query import vertex_normals
    from usdface.usd import material as usdmaterial
    from usdface.usd import mesh as usdmesh

    mesh = usdmesh.write_render_mesh(stage, path, points, faces, normals=vertex_normals(points, faces),
                                     primvars=primvars)
    usdmaterial.bind_material(mesh, material)
    return mesh


def write_mouth_layer(mouth: dict, rim_vertices, *, definition: str, enamel=None):
    """The mouth layer (a new ``Usd.Stage``): ``mouth`` the meshes of :func:`usdface.mouth.model.build_mouth`
    (head frame), ``rim_vertices`` (R,) the skin's vertex at each of the cavity's first R points, ``definition``
    the Lafortune shader's definition as authored (a path relative to the layer), ``enamel`` the teeth's albedo
    (default :data:`TISSUES`')."""
    from pxr import Gf, Sdf, UsdGeom, Vt

    from usdface.usd import stage as usdstage

    stage = usdstage.new_stage()
    UsdGeom.Scope.Define(stage, MOUTH)
    UsdGeom.Scope.Define(stage, usdstage.LOOKS)
    mats = _materials(stage, definition, enamel)
    UsdGeom.Xform.Define(stage, UPPER)
    _mesh(stage, f"{UPPER}/Teeth", *mouth["upper_teeth"], mats["Enamel"])
    _mesh(stage, f"{UPPER}/Gums", *mouth["upper_gums"], mats["Gums"])

    jaw = UsdGeom.Xform.Define(stage, JAW)
    left, right = (np.asarray(c, np.float64) for c in mouth["hinge"])
    pivot = 0.5 * (left + right)
    jaw.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble, "pivot").Set(Gf.Vec3d(*map(float, pivot)))
    jaw.AddOrientOp(UsdGeom.XformOp.PrecisionFloat, "jaw").Set(Gf.Quatf(1.0, 0.0, 0.0, 0.0))
    jaw.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble, "slide").Set(Gf.Vec3d(0.0, 0.0, 0.0))
    jaw.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble, "pivot", isInverseOp=True)
    jaw.GetPrim().CreateAttribute(CONDYLES, Sdf.ValueTypeNames.Point3dArray, custom=True).Set(
        Vt.Vec3dArray.FromNumpy(np.stack([left, right])))
    _mesh(stage, f"{JAW}/Teeth", *mouth["lower_teeth"], mats["Enamel"])
    _mesh(stage, f"{JAW}/Gums", *mouth["lower_gums"], mats["Gums"])
    _mesh(stage, f"{JAW}/Tongue", *mouth["tongue"], mats["Tongue"])

    points, faces = mouth["cavity"]
    shade = np.asarray(mouth["cavity_shade"], np.float64)[:, None] * np.asarray(TISSUES["Cavity"]["albedo"])
    cavity = _mesh(stage, CAVITY, points, faces, mats["Cavity"])
    colour = cavity.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
    colour.Set(Vt.Vec3fArray.FromNumpy(shade.astype(np.float32)))
    rim = np.asarray(rim_vertices, np.int64)
    from_skin = np.full(len(points), -1, np.int32)
    from_skin[:len(rim)] = rim
    pv = UsdGeom.PrimvarsAPI(cavity).CreatePrimvar("fromSkin", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex)
    pv.Set(Vt.IntArray.FromNumpy(from_skin))
    cavity.GetPrim().CreateAttribute(RIM_COUNT, Sdf.ValueTypeNames.Int, custom=True).Set(int(len(rim)))
    return stage
