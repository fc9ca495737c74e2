"""``usdface demo``: the sample subject end to end, as far as the pipeline goes today.

Exports the generic base face mesh, writes a geometry layer with its Loop
control mesh and its level-3 limit surface (refined by usdface's own
operators), composes the root layer ``face.usda``, checks every layer and
writes a preview picture.
"""

from __future__ import annotations

import os
import pathlib

from usdface.errors import UsdFaceError


def run(out_dir: str | os.PathLike, level: int = 3, log=print) -> dict:
    """Run the demo into ``out_dir`` (created if missing); returns the paths it wrote."""
    from usdface.geometry import basemesh
    from usdface.render import preview
    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage
    from usdface.usd import validate

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    face = basemesh.load_base_mesh()
    base_path = basemesh.save_base_mesh(face, out / "base.usda",
                                        {"parameters": {"source": str(basemesh.DEFAULT_PATH)}})
    log(f"base mesh: {len(face.points)} vertices, {len(face.faces)} triangles, "
        f"{len(face.sharp_edges)} sharp edges, {len(face.features)} features -> {base_path}")

    stage = usdstage.new_stage()
    skin = usdmesh.write_skin(stage, face, level)
    fine = skin["levels"][-1]
    usdstage.set_provenance(stage, "demo", {"level": level}, {"base": base_path},
                            {"render_vertices": fine.n_vertices, "render_faces": len(fine.faces)})
    geometry = usdstage.save_atomic(stage, out / "geometry.usda")
    log(f"level-{level} limit surface: {fine.n_vertices} vertices, {len(fine.faces)} triangles -> {geometry}")
    root = usdstage.compose_root(out / "face.usda", [geometry])

    errors = []
    for layer in (base_path, geometry, root):
        found = [p for p in validate.check_file(layer) if p.severity == validate.ERROR]
        errors += found
        log(f"check {layer.name}: {'ok' if not found else f'{len(found)} errors'}")
    if errors:
        raise UsdFaceError("demo layers failed validation: " + "; ".join(map(str, errors[:3])))
    image = preview.render_mesh(skin["limit_points"], fine.faces, skin["normals"], size=(640, 640))
    png = preview.write_png(image, out / "preview.png")
    log(f"preview -> {png}")
    return {"base": base_path, "geometry": geometry, "root": root, "preview": png}
