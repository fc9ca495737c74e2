"""``usdface mouth``: teeth, gums, tongue and the oral cavity behind the lips of a stitched rest face.

Reads the eyes stage's layer (the stitched skin with its features), builds the mouth from the face's own
features (:mod:`usdface.mouth.model`) and writes ``mouth.usdc`` (:mod:`usdface.usd.mouth`): the upper arch
rigid with the head, the jaw (lower arch and tongue) under an ``Xform`` that turns about the
temporomandibular axis, and the cavity whose rim is the skin's mouth boundary. The Lafortune shader's
definition is copied beside the layer (``shaders/mouth/LafortuneSkin.usda``: the material stage owns
``shaders/LafortuneSkin.usda``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.errors import UsdFaceError
from usdface.files import USD_SUFFIXES


@dataclass
class MouthParams:
    """Parameters of the mouth stage (every dimension follows the face's features).

    >>> from usdface.contract import make_params
    >>> p = make_params(MouthParams, {"shade": "0.8", "rings": 32})
    >>> p.shade, p.rings, p.enamel()
    (0.8, 32, (0.424, 0.376, 0.264))
    >>> make_params(MouthParams, {"rings": 4})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: rings must be >= 8...
    """

    shade: float = param(1.0, "the teeth's lightness: their enamel's albedo scaled (1: a Vita A2 shade)", min=0.3,
                         max=1.8)
    rings: int = param(24, "rings of the oral cavity's wall from the lips to the back of the mouth", min=8, max=96)

    def enamel(self) -> tuple:
        """The enamel's diffuse albedo (linear RGB): the tissue table's times ``shade``, at most 0.95."""
        from usdface.usd.mouth import TISSUES

        return tuple(round(min(0.95, c * self.shade), 6) for c in TISSUES["Enamel"]["albedo"])


def mouth_rim(points, faces, features, source=None):
    """The skin's mouth boundary: (its vertices (R,) in loop order, each one's lip (R,): +1 upper, -1 lower, 0 at
    the two corners), the boundary loop nearest the stomion, a vertex's lip the side of the mouth line its
    triangles lie on (``points`` (V, 3), ``faces`` (T, 3), ``features`` name -> vertex)."""
    from usdface.geometry.boundary import boundary_loops
    from usdface.mouth.model import mouth_frame

    feats = {k: points[v] for k, v in features.items()}
    try:
        frame = mouth_frame(feats)
    except UsdFaceError as exc:
        raise UsdFaceError(exc.message, source) from None
    loops = boundary_loops(faces, len(points))
    if not loops:
        raise UsdFaceError("the skin has no mouth: it has no boundary at all", source)
    st = feats["stomion"]
    rim = min(loops, key=lambda lp: float(np.linalg.norm(points[lp].mean(axis=0) - st)))
    gap = float(np.linalg.norm(points[rim] - st, axis=1).min())
    if gap > 2.0 or len(rim) < 8:
        raise UsdFaceError(f"the skin has no mouth boundary at the stomion (the nearest boundary passes {gap:.1f} mm "
                           f"from it, {len(rim)} vertices)", source)
    local = frame.to_local(points)
    on = np.zeros(len(points), bool)
    on[rim] = True
    above = np.zeros(len(points))
    centroid_y = local[faces][:, :, 1].mean(axis=1)
    for k in range(3):  # each corner of a triangle on the rim: where the triangle lies against it
        v = faces[:, k]
        m = on[v]
        np.add.at(above, v[m], centroid_y[m] - local[v[m], 1])
    # the loop's two arcs between its corners (its extremes along the mouth's width) are the two lips: each arc
    # is the lip its triangles lie on in sum (one vertex beside a corner can lean the other way)
    xs = local[rim, 0]
    a, b = sorted((int(np.argmax(xs)), int(np.argmin(xs))))
    side = np.zeros(len(rim), np.int64)
    for arc in (np.arange(a + 1, b), np.r_[np.arange(b + 1, len(rim)), np.arange(0, a)]):
        side[arc] = 1 if above[rim[arc]].sum() > 0 else -1
    if b - a < 2 or len(rim) - (b - a) < 2 or side[a + 1] == side[(b + 1) % len(rim)]:
        raise UsdFaceError("the skin's mouth boundary does not split into an upper and a lower lip", source)
    return rim, side


def _run(inputs: dict, output: Output, params: MouthParams) -> StageResult:
    import os
    import shutil

    from usdface.geometry.query import closest_points
    from usdface.mouth import model
    from usdface.usd import material
    from usdface.usd import mouth as usdmouth
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    source = inputs["face"]
    name = usdstage.source_name(source)
    rest = usdstage.open_stage(source)
    face = restface.read_rest_face(rest, name, stitched=True, structure=True, hint="give the eyes stage's layer")
    missing = [k for k in model.REQUIRED if k not in face.features]
    if missing:
        raise UsdFaceError(f"{usdstage.RENDER} lacks the features the mouth is placed by: {', '.join(missing)}", name)
    points, faces = np.asarray(face.points, np.float64), np.asarray(face.faces, np.int64)
    rim, side = mouth_rim(points, faces, face.features, name)
    feats = {k: points[v] for k, v in face.features.items()}
    try:
        mouth = model.build_mouth(feats, points[rim], side, points, rings=params.rings)
    except UsdFaceError as e:  # the model's errors name no file: this face's
        if e.path is not None:
            raise
        raise UsdFaceError(e.message, name) from None

    shader = output.products["shader"]
    shutil.copyfile(material.shader_definition_path(), output.temp("shader"))
    rel = "./" + os.path.relpath(shader, output.path.parent).replace(os.sep, "/")
    layer = usdmouth.write_mouth_layer(mouth, rim, definition=rel, enamel=params.enamel())

    # how far the cavity's wall (beyond its rim and the lips' inner band) and the teeth keep behind the skin
    cav = mouth["cavity"][0][2 * len(rim):]
    inner = np.concatenate([mouth[k][0] for k in ("upper_teeth", "upper_gums", "lower_teeth", "lower_gums",
                                                   "tongue")])
    skin_gap = {k: float(np.linalg.norm(p - closest_points(p, points, faces)[3], axis=1).min())
                for k, p in (("cavity", cav), ("teeth", inner))}
    lay = mouth["layout"]
    metrics = {"mouth_width_mm": mouth["frame"].width, "scale": mouth["frame"].scale,
               "rim_vertices": int(len(rim)), "upper_arch_depth_mm": float(lay.arches["upper"]["depth"]),
               "lower_arch_depth_mm": float(lay.arches["lower"]["depth"]),
               "cavity_triangles": int(len(mouth["cavity"][1])),
               "cavity_skin_gap_mm": skin_gap["cavity"], "teeth_skin_gap_mm": skin_gap["teeth"],
               "hinge_width_mm": float(np.linalg.norm(mouth["hinge"][0] - mouth["hinge"][1]))}
    output.log(f"mouth: width {metrics['mouth_width_mm']:.1f} mm (scale {metrics['scale']:.2f}), arch depths "
               f"{metrics['upper_arch_depth_mm']:.1f} / {metrics['lower_arch_depth_mm']:.1f} mm, 28 teeth, the "
               f"cavity on the {len(rim)}-vertex mouth boundary, {skin_gap['cavity']:.1f} mm behind the skin at "
               f"least")
    return StageResult(layer=layer, metrics=metrics)


STAGE = Stage(
    name="mouth", help="teeth, gums, tongue and an oral cavity behind the lips, the lower jaw under its own Xform",
    description="Builds the dental arches (Braun's beta-function arch, Wheeler's crown dimensions), the gums, the "
                "tongue and the oral cavity from the face's own features, scaled to the mouth's width, the "
                "cavity joined to the skin's mouth boundary (its rim the same points), and writes the mouth "
                "layer: /Face/Mouth/Upper (rigid with the head), /Face/Mouth/Jaw (an Xform about the "
                "temporomandibular axis, carrying the lower teeth, gums and tongue), /Face/Mouth/Cavity, and "
                "their materials /Face/Looks/Mouth* (Lafortune for the renderer, a preview surface for viewers).",
    params=MouthParams,
    inputs={"face": Input("the eyes stage's layer (the stitched rest face), or several layers composed",
                          USD_SUFFIXES, positional=True, layers=True)},
    output="mouth.usdc", suffixes=USD_SUFFIXES, run=_run,
    products=lambda out, params: {"shader": out.with_name("shaders") / "mouth" / "LafortuneSkin.usda"})
