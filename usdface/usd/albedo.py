"""The albedo layer (``albedo.usda``): the measured albedo and specular maps bound to the skin material.

The material layer (``material.usda``, :mod:`usdface.usd.material`) owns ``/Face/Looks/Skin``: its
``stReader``, ``Preview`` (``UsdPreviewSurface``) and ``Lafortune`` (``LafortuneSkin``) shaders. This
layer, composed *above* it (stronger: earlier in the root's sublayers), only adds texture nodes under
the material and authors **overs** of the two shaders' inputs, connecting them:

========================== ============================= ====================== ==============================
node (``UsdUVTexture``)    file                          ``sourceColorSpace``   feeds
========================== ============================= ====================== ==============================
``AlbedoTexture``          linear EXR (or ``.tx``)        ``raw``                ``Lafortune.inputs:albedo`` (rgb)
``SpecularTexture``        EXR (or ``.tx``), scalar       ``raw``                ``Lafortune.inputs:specular`` (r)
``PreviewAlbedoTexture``   8-bit sRGB PNG                 ``sRGB``               ``Preview.inputs:diffuseColor``
``PreviewSpecularTexture`` 8-bit PNG, scale 0.028         ``raw``                (not connected)
========================== ============================= ====================== ==============================

So viewers and DCC tools (usdview, Blender) read the albedo PNG through the preview surface, and
usdface's renderer reads the linear maps through the skin shader: the diffuse lobe is the albedo map,
the specular lobes are scaled by the specular map (paper section 5).

The preview's specular lobe is the material layer's: metallic workflow, ``ior = 1.4`` (F0 = 0.028), the
workflow whose F0 Blender's importer carries over (see :mod:`usdface.usd.material`). UsdPreviewSurface's
metallic workflow has no per-texel F0 input (``specularColor`` is ignored there by the spec, and Hydra
ignores it), while Blender's importer connects ``specularColor`` to the Principled BSDF's *Specular
Tint* in either workflow (measured with bpy 5.0.1: a 0.028-scaled map would give F0 = 0.028^2). The two
would disagree, so ``PreviewSpecularTexture`` (the PNG, F0 values: the map x 0.028) is authored for
tools that want it but connected to nothing.

**The .tx choice.** The skin shader's two files are authored only inside the variant set
``textureFormat`` of the material: ``exr`` (the default selection) points them at the EXRs, ``tx`` at
the tiled, mip-mapped ``.tx`` files (:func:`usdface.io.image.make_tx`) for renderers that want them
(``variants = {"textureFormat": "tx"}`` in a stronger layer, or ``usdface``'s renderer either way: it
reads both). The files are authored nowhere else in this layer, because a local opinion on the same
prim would beat any variant's. The PNGs of the preview network have no variant (viewers take PNG).

The confidence map (per-texel sum of merge weights, 0 for filled holes) is not a shading input: it
is recorded as the material's ``asset usdface:albedo:confidence``.

All asset paths are authored as given: paths relative to the albedo layer (``./albedo/albedo.exr``).
"""

from __future__ import annotations

import os

import numpy as np

from usdface.errors import UsdFaceError
from usdface.usd.material import PREVIEW_SPECULAR, SKIN_MATERIAL

#: The ``textures`` keys :func:`write_albedo_layer` reads (``*_tx`` and ``confidence_exr`` optional).
TEXTURE_KEYS = ("albedo_exr", "albedo_tx", "albedo_png", "specular_exr", "specular_tx", "specular_png",
                "confidence_exr")
REQUIRED_KEYS = ("albedo_exr", "albedo_png", "specular_exr", "specular_png")
VARIANT_SET = "textureFormat"
CONFIDENCE_ATTR = "usdface:albedo:confidence"


def _texture(stage, path, st_source, color_space, fallback, scale=None):
    """A ``UsdUVTexture`` at ``path`` reading ``st`` from ``st_source`` (no file yet); the shader."""
    from pxr import Sdf, UsdShade

    tex = UsdShade.Shader.Define(stage, path)
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_source)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
    # Clamp: the maps carry a gutter around the chart (hole filling pads it), so bilinear and MIP lookups
    # near the chart's edge read skin, and the chart's edges never wrap onto the other side.
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(tuple(float(x) for x in fallback))
    if scale is not None:
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(tuple(float(x) for x in scale))
    return tex


def _file(shader, path) -> None:
    from pxr import Sdf

    shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(os.fspath(path)))


def write_albedo_layer(stage, textures: dict, material_path: str = SKIN_MATERIAL) -> dict:
    """Author the albedo layer's opinions on ``stage`` (a new, empty layer's stage, e.g.
    :func:`usdface.usd.stage.new_stage`): texture nodes under ``material_path`` and overs of its
    ``Preview`` and ``Lafortune`` shaders' inputs (see the module docstring).

    Parameters
    ----------
    stage : pxr.Usd.Stage
        Its root layer becomes ``albedo.usda``; the material itself (``stReader`` and both shaders) is
        the material layer's, composed below.
    textures : dict
        ``albedo_exr``, ``albedo_png``, ``specular_exr``, ``specular_png`` (required), ``albedo_tx``,
        ``specular_tx`` (both or neither: the ``tx`` variant), ``confidence_exr`` (optional); asset
        paths relative to the layer.
    material_path : str

    Returns
    -------
    dict : role -> prim path of the texture nodes (``albedo``, ``specular``, ``preview_albedo``,
    ``preview_specular``) and ``variants`` (the variant names authored).
    """
    # over 80 lines, kept whole: one layer's texture nodes and overs, authored in the order they connect
    from pxr import Sdf, UsdShade

    from usdface.shading.skin import SKIN_RHO_D

    unknown = sorted(set(textures) - set(TEXTURE_KEYS))
    missing = [k for k in REQUIRED_KEYS if not textures.get(k)]
    if unknown or missing:
        raise UsdFaceError(f"albedo layer textures: {'unknown ' + ', '.join(unknown) if unknown else ''}"
                           f"{'; ' if unknown and missing else ''}{'missing ' + ', '.join(missing) if missing else ''}")
    has_tx = [bool(textures.get(k)) for k in ("albedo_tx", "specular_tx")]
    if has_tx[0] != has_tx[1]:
        raise UsdFaceError("albedo layer textures: give both albedo_tx and specular_tx, or neither")

    mp = Sdf.Path(material_path)
    material = UsdShade.Material(stage.OverridePrim(mp))
    st_source = UsdShade.ConnectableAPI(stage.OverridePrim(mp.AppendChild("stReader"))).CreateOutput(
        "result", Sdf.ValueTypeNames.Float2)
    rho = tuple(float(x) for x in SKIN_RHO_D)

    albedo = _texture(stage, mp.AppendChild("AlbedoTexture"), st_source, "raw", (*rho, 1.0))
    specular = _texture(stage, mp.AppendChild("SpecularTexture"), st_source, "raw", (1.0, 1.0, 1.0, 1.0))
    p_albedo = _texture(stage, mp.AppendChild("PreviewAlbedoTexture"), st_source, "sRGB", (*rho, 1.0))
    _file(p_albedo, textures["albedo_png"])
    p_spec = _texture(stage, mp.AppendChild("PreviewSpecularTexture"), st_source, "raw",
                      (PREVIEW_SPECULAR, PREVIEW_SPECULAR, PREVIEW_SPECULAR, 1.0),
                      scale=(PREVIEW_SPECULAR, PREVIEW_SPECULAR, PREVIEW_SPECULAR, 1.0))
    _file(p_spec, textures["specular_png"])

    # The skin shader's files live only in the variants (a local opinion would beat them).
    vset = material.GetPrim().GetVariantSets().AddVariantSet(VARIANT_SET)
    variants = {"exr": (textures["albedo_exr"], textures["specular_exr"])}
    if has_tx[0]:
        variants["tx"] = (textures["albedo_tx"], textures["specular_tx"])
    for name, (a_file, s_file) in variants.items():
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            _file(UsdShade.Shader(stage.GetPrimAtPath(albedo.GetPath())), a_file)
            _file(UsdShade.Shader(stage.GetPrimAtPath(specular.GetPath())), s_file)
    vset.SetVariantSelection("exr")

    a_out = albedo.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    s_out = specular.CreateOutput("r", Sdf.ValueTypeNames.Float)
    pa_out = p_albedo.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    p_spec.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)  # not connected: see the module docstring

    preview = UsdShade.Shader(stage.OverridePrim(mp.AppendChild("Preview")))
    preview.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(pa_out)
    skin = UsdShade.Shader(stage.OverridePrim(mp.AppendChild("Lafortune")))
    skin.CreateInput("albedo", Sdf.ValueTypeNames.Color3f).ConnectToSource(a_out)
    skin.CreateInput("specular", Sdf.ValueTypeNames.Float).ConnectToSource(s_out)

    if textures.get("confidence_exr"):
        material.GetPrim().CreateAttribute(CONFIDENCE_ATTR, Sdf.ValueTypeNames.Asset, custom=True).Set(
            Sdf.AssetPath(os.fspath(textures["confidence_exr"])))
    for path in (mp, mp.GetParentPath()):  # Shader.Define made the material and Looks typeless defs: overs again
        spec = stage.GetRootLayer().GetPrimAtPath(path)
        if spec is not None and not spec.typeName:
            spec.specifier = Sdf.SpecifierOver
    return {"albedo": str(albedo.GetPath()), "specular": str(specular.GetPath()),
            "preview_albedo": str(p_albedo.GetPath()), "preview_specular": str(p_spec.GetPath()),
            "variants": list(variants)}


def sample_map(image, uv):
    """Bilinear samples (N, C) of ``image`` (H, W, C) at texture coordinates ``uv`` (N, 2), in the chart's
    convention (:mod:`usdface.geometry.texels`: column ``u W - 1/2``, row ``(1 - v) H - 1/2``, row 0 the top),
    clamped at the image's edges."""
    image = np.asarray(image, np.float64)
    H, W = image.shape[:2]
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    x = np.clip(uv[:, 0] * W - 0.5, 0.0, W - 1.0)
    y = np.clip((1.0 - uv[:, 1]) * H - 0.5, 0.0, H - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), W - 2 if W > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(np.int64), H - 2 if H > 1 else 0)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    img = image.reshape(H, W, -1)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def skin_uv_sets(face_path) -> dict:
    """The UVs of the rest asset's skin meshes: prim path -> (uv (K, 2), uv_indices (F, 3) or None), for
    ``/Face/Skin/Mesh`` and ``/Face/Skin/Proxy`` where they exist with ``primvars:st``."""
    from pxr import UsdGeom

    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(face_path)
    source = usdstage.source_name(face_path)  # one file, or several layers
    out = {}
    for path in (usdstage.RENDER, usdstage.PROXY):
        prim = stage.GetPrimAtPath(path)
        if prim and prim.IsA(UsdGeom.Mesh):
            _, _, uv, uv_indices = usdmesh.read_mesh_arrays(UsdGeom.Mesh(prim), source=source)
            if uv is not None:
                out[path] = (uv, uv_indices)
    return out


def write_display_colors(stage, albedo, uv_sets: dict) -> None:
    """The skin colour the viewers show: ``primvars:displayColor`` of each mesh of ``uv_sets`` (prim path ->
    (uv, uv_indices)) sampled from the ``albedo`` map (H, W, 3, linear) at its UVs (:func:`sample_map`),
    face-varying with the UVs' indices (per vertex when ``uv_indices`` is None), authored only inside the
    ``skin`` variant of the mesh's ``displayColor`` variant set (the selection stays the weaker layers')."""
    from pxr import UsdGeom

    from usdface.usd import mesh as usdmesh

    for path, (uv, uv_indices) in uv_sets.items():
        colors = np.clip(sample_map(albedo, uv)[:, :3], 0.0, 1.0)
        usdmesh.write_display_color_variants(UsdGeom.Mesh(stage.OverridePrim(path)), skin_colors=colors,
                                             skin_indices=None if uv_indices is None else np.asarray(uv_indices),
                                             select=False)
