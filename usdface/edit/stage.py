"""``usdface edit``: an edit made in Blender (or another DCC tool), layered back over usdface's layers.

A DCC tool's re-export loses what makes the asset a usdface face (``FaceMeshAPI``, the Loop
scheme, the crease chains, the guide purpose, the Lafortune shader: ``usdface check`` names
them), so it must not replace usdface's layers. This stage reads the re-export, matches its
meshes to the asset's (by path, with Blender's root prim and object Xforms taken off, else by
identical topology), carries their points (and normals, UVs) into the asset's frame and units,
and writes only what changed as sparse overs: an ``over`` per edited mesh with ``points`` and
``extent`` (``normals``, ``primvars:st`` when they changed). Composed strongest in the root
(``usdface compose edit.usda material.usda geometry.usda -o face.usda``), the edit moves the
vertices and everything else (schema, creases, shaders) still comes from usdface's layers.

Only moved vertices carry over: a mesh whose vertex count or faces differ (vertices added or
removed, re-triangulated, reordered) is refused with one line, as is an edit of a mesh whose
points are time-sampled (a default value in a stronger layer would hold the animation still).
Object transforms made in the DCC tool are baked into the points. Transforms compare relative to the
component root (``/Face`` in the asset, ``/root/Face`` in Blender's export), so a time-sampled ``/Face``
(the head layer's pose, exported by Blender at a frame of its own) is not taken for an edit; a time-sampled
transform below ``/Face`` is refused. The proxy (``/Face/Skin/Proxy``, which Blender does not import and
usdview shows) follows an edit of the render mesh: each proxy vertex moves as its nearest render vertex.
"""

from __future__ import annotations

from dataclasses import dataclass

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.files import USD_SUFFIXES



@dataclass
class Params:
    """Parameters of the edit layer.

    >>> from usdface.contract import make_params
    >>> make_params(Params, {"normals": "keep"}).normals
    'keep'
    >>> make_params(Params, {"normals": "maya"})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: normals must be one of ...
    """

    tolerance: float = param(1e-3, "a vertex counts as moved when a coordinate changed by more than this",
                             units="mm", min=0.0, max=1000.0)
    normals: str = param("blender", "normals of the edited meshes: 'blender' (the export's, where they changed) "
                                    "or 'keep' (usdface's)", choices=("blender", "keep"))
    uvs: str = param("blender", "UVs (primvars:st) of the edited meshes: 'blender' (the export's, where they "
                                "changed) or 'keep' (usdface's)", choices=("blender", "keep"))


#: An export's mesh may be this much smaller (or its inverse larger) than the asset's, in the asset's frame.
MIN_SIZE_RATIO = 0.5


def _carry_to_proxy(proxy, rest, edited, notes) -> tuple[dict, dict]:
    """The over of the asset's ``proxy`` (:class:`usdface.usd.edit.Proxy`) under an edit of the render mesh
    (``rest`` -> ``edited``, (V, 3) in the render mesh's frame): points (:func:`usdface.edit.match.carry_to_proxy`),
    and the normals of the vertices around the moved ones recomputed where the proxy authors vertex normals.
    Returns (the over, its figures)."""
    import numpy as np

    from usdface.edit import match

    carried, moved, _ = match.carry_to_proxy(rest, edited, match.transform_points(proxy.points, proxy.to_render))
    new = proxy.points.copy()
    new[moved] = match.transform_points(carried[moved], np.linalg.inv(proxy.to_render))
    figures = {"vertices_moved": int(len(moved))}
    if not len(moved):
        return {}, figures
    over = {"points": new}
    if proxy.normals is not None:
        if proxy.interp == "vertex" and proxy.normals.shape == proxy.points.shape and np.all(proxy.counts == 3):
            over["normals"], changed = match.renormal(new, proxy.indices, proxy.normals, moved)
            figures["normals_changed"] = int(len(changed))
        else:
            notes.append(f"{proxy.path}: its normals ({proxy.interp}) were not recomputed")
    return over, figures


def _edit_mesh(pair, params: Params, meters_per_unit: float, source, notes) -> tuple[dict, dict]:
    """One re-exported mesh's changes (:class:`usdface.usd.edit.MeshPair`): its points carried into the asset
    mesh's frame, and what moved (points), turned (normals) or changed (UVs). Returns (the over, its figures)."""
    import numpy as np

    from usdface.edit import match
    from usdface.errors import UsdFaceError
    from usdface.geometry.query import size_ratio

    m = pair.to_asset
    # Blender's import and export conversions cancel to within float precision (0.0009999999 * 1000):
    # taken as the identity, the export's points arrive as Blender wrote them.
    m = np.eye(4) if np.allclose(m, np.eye(4), rtol=0.0, atol=1e-6) else m
    edited = match.transform_points(pair.export_points, m)
    ratio = size_ratio(edited, pair.asset_points)
    if not MIN_SIZE_RATIO <= ratio <= 1.0 / MIN_SIZE_RATIO:
        raise UsdFaceError(f"{pair.export_prim} is {ratio:.3g} times the size of {pair.asset_prim} in the asset's "
                           "frame (an edit moves vertices; this is a unit or scale mismatch: check the export's "
                           "metersPerUnit and the transforms above the mesh)", source)
    new_points, moved = match.merge_changes(pair.asset_points, edited, params.tolerance)
    figures, over = {"vertices_moved": int(len(moved))}, {}
    if len(moved):
        over["points"] = new_points
        figures["max_move_mm"] = round(float(np.abs(new_points - pair.asset_points).max()) *
                                       meters_per_unit / 0.001, 6)
    an, en = pair.asset_normals, pair.export_normals
    if params.normals == "blender" and an is not None and en is not None:
        en = match.transform_normals(en, m)
        a_interp, e_interp = pair.asset_normals_interp, pair.export_normals_interp
        if e_interp == "faceVarying" and a_interp == "vertex" and len(en) == len(pair.indices):
            en = match.corners_to_vertices(en, pair.indices, len(pair.export_points))
        if en.shape == an.shape:
            normals, turned = match.merge_changes(an, en, 1e-3)
            if len(turned):
                over["normals"] = normals
            figures["normals_changed"] = int(len(turned))
        else:
            notes.append(f"{pair.asset_prim}: the export's normals ({e_interp}) do not map onto usdface's "
                         f"({a_interp}): kept")
    ast, est = pair.asset_st, pair.export_st
    if params.uvs == "blender" and ast is not None and est is not None and ast.shape == est.shape == (
            len(pair.indices), 2):
        st, changed = match.merge_changes(ast, est, 1e-6)
        if len(changed):
            over["st"] = st
        figures["uv_corners_changed"] = int(len(changed))
    return over, figures


def _run(inputs: dict, output: Output, params: Params) -> StageResult:
    from usdface.errors import UsdFaceError
    from usdface.usd import edit as usdedit
    from usdface.usd import stage as usdstage

    export_path, asset_path = inputs["export"], inputs["asset"]
    found = usdedit.read_edit(export_path, asset_path)
    overs, metrics, notes = {}, {}, []
    render_edit = None
    for pair in found.pairs:
        over, metrics[pair.asset_prim] = _edit_mesh(pair, params, found.meters_per_unit, export_path, notes)
        if over:
            overs[pair.asset_prim] = over
        if pair.asset_prim == usdstage.RENDER and "points" in over:
            render_edit = (pair.asset_points, over["points"])
    if not metrics:
        raise UsdFaceError(f"none of its meshes matches a mesh of {asset_path} (by path or faces)", export_path)
    if found.unmatched:
        notes.append(f"meshes of the export with no usdface counterpart, not carried over: "
                     f"{', '.join(found.unmatched)}")
    taken = set(metrics)
    proxy = found.proxy() if render_edit else None
    if proxy is not None:
        # Blender does not import the proxy (purpose proxy), and usdview shows it: it follows the render mesh
        over, metrics[usdstage.PROXY] = _carry_to_proxy(proxy, *render_edit, notes)
        if over:
            overs[usdstage.PROXY] = over
        taken.add(usdstage.PROXY)
        notes.append(f"{usdstage.PROXY}: not in the export; moved with {usdstage.RENDER} "
                     f"(each vertex as its nearest render-mesh vertex)")
    missing = [p for p in found.asset_meshes if p not in taken]
    if missing:
        notes.append(f"meshes of the asset the export lacks, left as they are: {', '.join(missing)}")
    return StageResult(layer=usdedit.write_edit_layer(overs), metrics={"meshes": metrics}, notes=notes)


STAGE = Stage(
    name="edit", help="layer an edit made in Blender back over usdface's layers (sparse overs of what changed)",
    description="Reads a DCC tool's USD export of a usdface asset (Blender 5.0's usd_export), matches its meshes "
                "to the asset's and writes only the values the edit changed (points and extent, normals, UVs) "
                "as overs. Compose it strongest: usdface compose edit.usda material.usda geometry.usda -o "
                "face.usda. The schema, creases and shaders stay usdface's.",
    params=Params,
    inputs={"export": Input("the DCC tool's USD export of the asset", USD_SUFFIXES, positional=True),
            "asset": Input("the usdface asset (root or layer) the export was made from", USD_SUFFIXES)},
    output="edit.usda", suffixes=USD_SUFFIXES, run=_run)
