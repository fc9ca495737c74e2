"""Authoring usdface's skin material: a ``UsdPreviewSurface`` network and the Lafortune skin shader.

``/Face/Looks/Skin`` (a ``UsdShade.Material``) has two surface outputs fed by
the same textures:

- ``outputs:surface`` -> ``Preview`` (``UsdPreviewSurface``, metallic workflow:
  ``useSpecularWorkflow = 0``, ``metallic = 0``, ``ior = 1.4``, so F0 =
  ((n - 1) / (n + 1))^2 = 0.028, skin's normal-incidence reflectance;
  roughness 0.45), with ``diffuseColor`` from ``AlbedoTexture``
  (``UsdUVTexture`` reading ``primvars:st`` through ``stReader``) or the
  measured rho_d: what usdview and DCC tools show. The metallic workflow is the
  one that carries over: Blender 5.0's importer maps ``ior`` to the Principled
  BSDF's IOR (F0 = 0.028 measured on the imported node tree), while the
  specular workflow's ``specularColor`` 0.028 becomes its *Specular Tint* over
  the default IOR 1.5 (F0 = 0.04 x 0.028 = 0.001, 25x too weak);
- ``outputs:usdface:surface`` (render context ``usdface``) -> ``Lafortune``,
  the usdface skin shader: inputs ``albedo`` (color3f, the same texture),
  ``specular`` (float, ``SpecularTexture``'s red channel, default 1),
  ``lobeCxy``, ``lobeCz``, ``lobeN`` (color3f[], one RGB triple per lobe,
  default the measured skin fit of :mod:`usdface.shading.skin`).

UsdValidation's ``ShaderSdrCompliance`` rejects an ``info:id`` that USD's
shader registry (Sdr) does not know (``usdface:LafortuneSkin`` is reported as
``MissingShaderIdInRegistry``). The Lafortune shader is therefore authored with
``info:implementationSource = "sourceAsset"``,
``info:usdface:sourceAsset = @.../LafortuneSkin.usda@`` and sub-identifier
``LafortuneSkin``: Sdr parses that shipped definition
(``usdface/resources/shaders/LafortuneSkin.usda``) and the validator checks
the inputs' names and types against it (a ``color3f inputs:specular`` is an
error, as it should be). USD prints one harmless warning while doing so
("Invalid prim name '...<LafortuneSkin><usdface>'": its parser first tries the
asset hash as a prim name).

The definition must resolve wherever the layer is opened. By default the
installed package's copy is referenced by absolute path; a stage that writes an
asset folder should call :func:`export_shader_definition` into it and pass the
relative path (e.g. ``"./shaders/LafortuneSkin.usda"``) as ``definition``.
"""

from __future__ import annotations

import os
import pathlib
import shutil

import numpy as np

from usdface import files
from usdface.errors import UsdFaceError

SKIN_MATERIAL = "/Face/Looks/Skin"
RENDER_CONTEXT = "usdface"
SOURCE_TYPE = "usdface"
SUB_IDENTIFIER = "LafortuneSkin"
#: UsdPreviewSurface stand-in for viewers: skin's refractive index, its normal-incidence reflectance
#: ((n - 1) / (n + 1))^2 = 0.028, and a soft lobe.
PREVIEW_IOR = 1.4
PREVIEW_SPECULAR = ((PREVIEW_IOR - 1) / (PREVIEW_IOR + 1)) ** 2
PREVIEW_ROUGHNESS = 0.45

_DEFINITION = files.resource_path("shaders", "LafortuneSkin.usda")


def shader_definition_path() -> pathlib.Path:
    """The shipped Sdr definition of the Lafortune skin shader."""
    return _DEFINITION


def export_shader_definition(folder) -> pathlib.Path:
    """Copy the shader definition into ``folder/shaders/`` (for self-contained asset folders); returns the copy."""
    folder = files.check_output_folder(folder)
    (folder / "shaders").mkdir(exist_ok=True)
    out = folder / "shaders" / _DEFINITION.name
    shutil.copyfile(_DEFINITION, out)
    return out


def _texture(stage, path, file, st_output, color_space, wrap="clamp"):
    from pxr import Sdf, UsdShade

    tex = UsdShade.Shader.Define(stage, path)
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(os.fspath(file)))
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_output)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
    return tex


def set_specular_scale(stage, scale: float, material_path: str = SKIN_MATERIAL) -> None:
    """Set the skin material's constant specular scale (the ``LafortuneSkin`` shader's ``specular`` input)."""
    from pxr import UsdShade

    UsdShade.Shader(stage.GetPrimAtPath(f"{material_path}/Lafortune")).GetInput("specular").Set(float(scale))


def write_skin_material(stage, material_path: str = SKIN_MATERIAL, albedo_texture=None, specular_texture=None,
                        lobes=None, albedo=None, albedo_color_space: str = "auto", definition=None,
                        preview_ior: float = PREVIEW_IOR, preview_roughness: float = PREVIEW_ROUGHNESS):
    """Define the usdface skin material at ``material_path``.

    Parameters
    ----------
    stage : pxr.Usd.Stage
    material_path : str
    albedo_texture : str or path, optional
        Albedo (rho_d) map, authored as given (use a path relative to the layer, e.g. ``./textures/albedo.exr``).
    specular_texture : str or path, optional
        Specular-scale map (its red channel scales the lobes).
    lobes : LafortuneParams or dict with ``cxy``, ``cz``, ``n`` ((k, 3) arrays), optional
        Default: the measured skin fit. ``LafortuneParams`` must be isotropic (``cx == cy``).
    albedo : (3,) float, optional
        Constant rho_d when there is no albedo map (default the measured one).
    albedo_color_space : ``auto`` | ``raw`` | ``sRGB``
        ``UsdUVTexture.sourceColorSpace`` of the albedo map.
    definition : str, optional
        Asset path of the shader definition (default: the installed package's file).
    preview_ior, preview_roughness : float
        The viewers' preview surface's refractive index and roughness (default skin's: 1.4, 0.45).

    Returns
    -------
    pxr.UsdShade.Material
    """
    # over 80 lines, kept whole: one shader network authored node by node: split, its connections would cross
    # functions
    from pxr import Sdf, UsdGeom, UsdShade

    from usdface.shading.skin import SKIN_CXY, SKIN_CZ, SKIN_N, SKIN_RHO_D

    if lobes is None:
        cxy, cz, n = SKIN_CXY, SKIN_CZ, SKIN_N
    elif isinstance(lobes, dict):
        cxy, cz, n = (np.asarray(lobes[k], np.float64).reshape(-1, 3) for k in ("cxy", "cz", "n"))
    else:
        if not np.allclose(lobes.cx, lobes.cy):
            raise UsdFaceError("the skin shader's lobes are isotropic (Cx = Cy); got different cx and cy")
        cxy, cz, n = (np.asarray(a, np.float64).reshape(-1, 3) for a in (lobes.cx, lobes.cz, lobes.n))
        if albedo is None:
            albedo = lobes.rho_d
    if not (len(cxy) == len(cz) == len(n)):
        raise UsdFaceError(f"lobes: cxy, cz and n have {len(cxy)}, {len(cz)}, {len(n)} rows")
    rho = tuple(float(x) for x in (SKIN_RHO_D if albedo is None else np.broadcast_to(albedo, (3,))))

    UsdGeom.Scope.Define(stage, Sdf.Path(material_path).GetParentPath())  # Looks: a Scope (asset structure)
    material = UsdShade.Material.Define(stage, material_path)
    mp = material.GetPath()
    reader = UsdShade.Shader.Define(stage, mp.AppendChild("stReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    st_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    albedo_out = spec_out = None
    if albedo_texture is not None:
        tex = _texture(stage, mp.AppendChild("AlbedoTexture"), albedo_texture, st_out, albedo_color_space)
        tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set((*rho, 1.0))
        albedo_out = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    if specular_texture is not None:
        tex = _texture(stage, mp.AppendChild("SpecularTexture"), specular_texture, st_out, "raw")
        tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set((1.0, 1.0, 1.0, 1.0))
        spec_out = tex.CreateOutput("r", Sdf.ValueTypeNames.Float)

    preview = UsdShade.Shader.Define(stage, mp.AppendChild("Preview"))
    preview.CreateIdAttr("UsdPreviewSurface")
    diffuse = preview.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if albedo_out is not None:
        diffuse.ConnectToSource(albedo_out)
    else:
        diffuse.Set(rho)
    preview.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
    preview.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    preview.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(float(preview_ior))
    preview.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(preview_roughness))
    material.CreateSurfaceOutput().ConnectToSource(preview.CreateOutput("surface", Sdf.ValueTypeNames.Token))

    skin = UsdShade.Shader.Define(stage, mp.AppendChild("Lafortune"))
    skin.SetSourceAsset(Sdf.AssetPath(os.fspath(definition or _DEFINITION)), SOURCE_TYPE)
    skin.SetSourceAssetSubIdentifier(SUB_IDENTIFIER, SOURCE_TYPE)
    a = skin.CreateInput("albedo", Sdf.ValueTypeNames.Color3f)
    if albedo_out is not None:
        a.ConnectToSource(albedo_out)
    else:
        a.Set(rho)
    s = skin.CreateInput("specular", Sdf.ValueTypeNames.Float)
    if spec_out is not None:
        s.ConnectToSource(spec_out)
    else:
        s.Set(1.0)
    from pxr import Vt

    for name, arr in (("lobeCxy", cxy), ("lobeCz", cz), ("lobeN", n)):
        skin.CreateInput(name, Sdf.ValueTypeNames.Color3fArray).Set(
            Vt.Vec3fArray.FromNumpy(np.asarray(arr, np.float32).reshape(-1, 3)))
    material.CreateSurfaceOutput(RENDER_CONTEXT).ConnectToSource(skin.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    return material


def bind_material(prim, material) -> None:
    """Bind ``material`` to ``prim`` (applies ``MaterialBindingAPI``)."""
    from pxr import UsdShade

    prim = prim.GetPrim() if hasattr(prim, "GetPrim") else prim
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)
