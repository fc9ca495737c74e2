"""Build a layered asset from Python: two synthetic subjects fitted, then staged side by side in one shot.

    python pipelines/two_subjects.py -o build/pair [--seeds 1 2] [--spp 32]

Each subject goes through the same stages as ``usdface build pipelines/sample.toml`` (subject, fit,
material, compose), each into its own folder, so every asset keeps its own root layer
(``subject_N/face.usda``). A scene layer then references both assets (each under its own parent prim,
which moves it apart: the face's own transform is its head motion), and one shot layer frames and
lights the pair; the picture is rendered from it.
Every stage runs through :func:`usdface.run_stage`, which checks, commits and records provenance
exactly as the command line does, and skips nothing (use :func:`usdface.build` for incremental
builds of a recipe).
"""

from __future__ import annotations

import argparse
import pathlib
import sys


def fit_subject(folder: pathlib.Path, seed: int, log=print) -> pathlib.Path:
    """One subject's asset folder: the simulated capture, the fit, the skin, the root layer."""
    import usdface

    truth = usdface.run_stage("subject", {}, folder / "subject" / "truth.usda", {"seed": seed}, log=log,
                              create_folder=True)
    geometry = usdface.run_stage("fit", {"scan": truth.products["scan"], "landmarks": truth.products["landmarks"]},
                                 folder / "geometry.usdc", {"level": 2}, log=log)
    material = usdface.run_stage("material", {}, folder / "material.usda", log=log)
    root = usdface.run_stage("compose", {"layers": [material.path, geometry.path]}, folder / "face.usda",
                             {"name": f"subject_{seed}"}, log=log)
    return root.path


def scene_layer(path: pathlib.Path, assets: list[pathlib.Path], spacing_mm: float = 180.0) -> pathlib.Path:
    """A layer that references each asset at ``/Face/Subject_<i>/Face`` (``/Face`` an assembly), side by side along
    X: ``/Face/Subject_<i>``, a group model, carries the placement, so each face keeps its head motion."""
    import os

    from pxr import Kind, Sdf, Usd, UsdGeom

    from usdface.usd import stage as usdstage

    stage = usdstage.new_stage()
    # an assembly of component models: pipelines walking the model hierarchy find each subject
    Usd.ModelAPI(stage.GetPrimAtPath(usdstage.FACE)).SetKind(Kind.Tokens.assembly)
    for i, asset in enumerate(assets):
        # placed through a parent Xform (a group model): the face's own /Face transform is its head motion,
        # which ops on the referencing prim would override (usdface check warns about that)
        place = UsdGeom.Xform.Define(stage, f"/Face/Subject_{i}")
        Usd.ModelAPI(place.GetPrim()).SetKind(Kind.Tokens.group)
        place.AddTranslateOp().Set(((i - (len(assets) - 1) / 2) * spacing_mm, 0.0, 0.0))
        prim = stage.DefinePrim(f"/Face/Subject_{i}/Face")
        rel = "./" + os.path.relpath(asset, path.parent).replace(os.sep, "/")
        prim.GetReferences().AddReference(Sdf.Reference(rel))
    usdstage.set_provenance(stage, "example.scene", {"spacing_mm": spacing_mm},
                            {f"asset{i}": a for i, a in enumerate(assets)})
    return usdstage.save_atomic(stage, path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", required=True, type=pathlib.Path, help="output folder")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="subject seeds (default 1 2)")
    parser.add_argument("--spp", type=int, default=32, help="samples per pixel (default 32)")
    parser.add_argument("--resolution", type=int, nargs=2, default=(640, 360), metavar=("W", "H"))
    args = parser.parse_args(argv)

    import usdface
    from usdface.errors import UsdFaceError

    try:
        out = args.output
        out.mkdir(parents=True, exist_ok=True)
        assets = [fit_subject(out / f"subject_{seed}", seed) for seed in args.seeds]
        scene = scene_layer(out / "scene.usda", assets)
        shot = usdface.run_stage("shot", {"asset": scene}, out / "shot.usda")
        frame = usdface.run_stage("render", {"shot": shot.path}, out / "pair.exr",
                                  {"spp": args.spp, "resolution": tuple(args.resolution)})
    except UsdFaceError as exc:
        print(f"two_subjects: error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {scene}, {shot.path} and {', '.join(str(p) for p in frame.products.values())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
