"""``usdface material``: the skin material layer (measured Lafortune skin, constant albedo).

The layer defines ``/Face/Looks/Skin`` (a ``UsdPreviewSurface`` network for viewers and DCC
tools, and the ``LafortuneSkin`` shader for the renderer, :mod:`usdface.usd.material`) and
binds it to the render mesh. The shader's Sdr definition is copied beside the layer
(``shaders/LafortuneSkin.usda``) and referenced relatively, so the asset folder is
self-contained. The albedo stage's layer, composed above this one, replaces the constant
albedo with the measured maps.
"""

from __future__ import annotations

from dataclasses import dataclass

from usdface.contract import Output, Stage, StageResult, param
from usdface.files import USD_SUFFIXES



@dataclass
class Params:
    """Parameters of the skin material.

    >>> from usdface.contract import make_params
    >>> p = make_params(Params, {"albedo": [0.5, 0.4, 0.3], "specular": "0.5"})
    >>> p.albedo, p.specular
    ((0.5, 0.4, 0.3), 0.5)
    >>> Params().albedo  # zeros: the measured skin's rho_d
    (0.0, 0.0, 0.0)
    """

    albedo: tuple[float, float, float] = param((0.0, 0.0, 0.0),
                                               "constant diffuse albedo rho_d, linear RGB (0 0 0: the measured "
                                               "skin's)", min=0.0, max=1.0, metavar=("R", "G", "B"))
    specular: float = param(1.0, "scale of the measured specular lobes", min=0.0, max=10.0)


def _run(inputs: dict, output: Output, params: Params) -> StageResult:
    import os
    import shutil

    from usdface.usd import material
    from usdface.usd import stage as usdstage

    shader = output.products["shader"]
    shutil.copyfile(material.shader_definition_path(), output.temp("shader"))
    rel = "./" + os.path.relpath(shader, output.path.parent).replace(os.sep, "/")
    stage = usdstage.new_stage()
    albedo = params.albedo if any(params.albedo) else None
    mat = material.write_skin_material(stage, definition=rel, albedo=albedo)
    if params.specular != 1.0:
        material.set_specular_scale(stage, params.specular)
    # both skin meshes: usdview shows the proxy by default, and lod=proxy renders it
    for path in (usdstage.RENDER, usdstage.PROXY):
        material.bind_material(stage.OverridePrim(path), mat)
    return StageResult(layer=stage, metrics={"albedo": "measured rho_d" if albedo is None else list(albedo),
                                             "lobes": "measured skin (pbrt-v1 fit)"})


STAGE = Stage(
    name="material", help="the skin material layer: measured Lafortune skin for the renderer, a preview surface "
                          "for viewers",
    params=Params, inputs={},
    output="material.usda", suffixes=USD_SUFFIXES, run=_run,
    products=lambda out, params: {"shader": out.with_name("shaders") / "LafortuneSkin.usda"})
