"""Benchmark the albedo stage (issue 12): accuracy against the simulator's truth, each step's worth, speed.

Usage: ``python benchmarks/albedo.py [--seed N] [--photos 15] [--sizes 1024 2048] [--ablation-size 1024]
[--folder DIR]``

1. The sample chain for one unseen seed, through the runner (``usdface build`` of the shipped
   recipe's steps up to ``albedo``): subject, fit, eyes, ``albedo-sample`` (the photographs, their
   board photographs, bracket, white card, lights.json, clicks), ``calibrate`` (the stills camera),
   ``track --fps 0`` (a pose per photograph) and ``albedo``.
2. The albedo at each size against ``truth_albedo.exr`` (:func:`usdface.samples.evaluate.albedo_errors`:
   texels seen by two or more photographs; mean and p95 relative error where the truth is above 0.1,
   absolute error below), the recovered response against the true one (normalised at code 128,
   codes 10-245, own solve and OpenCV's), the flat field against the truth (within the card's view).
3. Each of the paper's steps switched off in turn (no visibility classes, a uniform weight, no flat
   field, no response curve, no reference sample) at ``--ablation-size``: the error table.
4. Speed: the stage's map time per size (and the 2048 / 1024 ratio), texel samples per second
   against Embree's bare first-hit throughput on the same occluder scene in the same process, rays
   per texel.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from usdface import pipeline  # noqa: E402
from usdface.files import resource_path  # noqa: E402

RECIPE = resource_path("pipelines", "sample.toml")


def build_chain(folder, seed, photos, size, extra=()):
    """The sample recipe's steps up to ``albedo`` in ``folder`` (cached by the runner between calls)."""
    sets = [f"subject.seed={seed}", f"photos.seed={seed}", f"photos.photos={photos}", f"albedo.size={size}",
            *extra]
    t = time.perf_counter()
    pipeline.build(RECIPE, folder, sets, only=["albedo"], log=lambda m: None)
    return time.perf_counter() - t


def _errors_line(name, e):
    f = lambda a: " ".join(f"{100 * v:5.2f}" for v in a)  # noqa: E731
    return (f"| {name} | {e['texels']} | {f(e['mean_rel'])} | {f(e['p95_rel'])} | "
            f"{' '.join(f'{v:.4f}' for v in e['median_ratio'])} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--photos", type=int, default=15)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048])
    ap.add_argument("--ablation-size", type=int, default=1024)
    ap.add_argument("--folder", type=pathlib.Path, default=None)
    args = ap.parse_args(argv)

    from usdface.albedo import calibrate, reconstruct
    from usdface.albedo.stage import _hat_mesh, _read_skin
    from usdface.geometry.query import RayCaster
    from usdface.io import capture as iocap
    from usdface.io.image import read_exr, read_photo_rgb
    from usdface.io.lights import read_lights
    from usdface.samples.evaluate import albedo_errors
    from usdface.usd.capture import read_head_motion

    folder = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="usdface-albedo-"))
    print(f"folder: {folder}")
    results = {}
    for size in args.sizes:
        t = build_chain(folder / f"s{size}", args.seed, args.photos, size)
        results[size] = {"build_seconds": t}
    base = folder / f"s{args.sizes[0]}"
    truth = json.loads((base / "photos" / "truth.json").read_text())
    true_albedo = {}
    print("\n## accuracy against the truth (texels seen by >= 2 photographs; percent)\n")
    print("| map | texels | mean rel R G B | p95 rel R G B | median est/true R G B |")
    print("|---|---|---|---|---|")
    for size in args.sizes:
        d = folder / f"s{size}"
        est, _ = read_exr(d / "albedo.textures" / "albedo.exr")
        conf, _ = read_exr(d / "albedo.textures" / "confidence.exr")
        tru, _ = read_exr(d / "photos" / "truth_albedo.exr") if size == truth.get("texture_size") else (None, None)
        if tru is None:
            from usdface.samples.albedo import true_albedo

            skin, _ = _read_skin(d / "eyes.usda")
            tru, _ = true_albedo(args.seed, size, uv=skin["uv"], features=skin["features"], points=skin["points"],
                                 faces=skin["faces"], uv_indices=skin["uv_indices"])
        true_albedo[size] = tru
        e = albedo_errors(est, tru, conf[..., 1])
        results[size]["errors"] = e
        print(_errors_line(f"{size}^2", e))

    # the response and the flat field
    d = base
    rig = read_lights(d / "photos" / "lights.json")
    camera = iocap.read_camera(d / "photos" / "camera.json")
    bracket_files = sorted((d / "photos" / "bracket").glob("exposure_*.jpg"))
    bracket = [read_photo_rgb(p) for p in bracket_files]
    times = truth["bracket_times"]
    true_inv = np.asarray(truth["response_inverse"], np.float64)
    codes = np.arange(10, 246)
    own = calibrate.recover_response(bracket, times)
    ocv = calibrate.opencv_response(bracket, times)
    err = lambda r: float(np.max(np.abs(r[codes] / true_inv[codes] - 1)))  # noqa: E731
    print(f"\nresponse (max relative error, codes 10-245): own {100 * err(own):.2f} %, OpenCV {100 * err(ocv):.2f} %")
    photos = sorted((d / "photos" / "photos").glob("photo_*.jpg"))
    names = [str(p) for p in photos]
    images = [read_photo_rgb(p) for p in photos]
    card = read_photo_rgb(d / "photos" / "card.jpg")
    cal = reconstruct.calibrate_photos(images, camera, rig, bracket=bracket, bracket_times=times, card=card,
                                       names=names)
    flat_true, _ = read_exr(d / "photos" / "truth_flat.exr")
    from usdface.albedo import lighting

    _, mask = lighting.plane_irradiance(camera, rig.card, rig.lights)
    fe = np.abs(cal.flat / flat_true - 1)[mask]
    print(f"flat field: mean {100 * fe.mean():.2f} %, p95 {100 * np.percentile(fe, 95):.2f} % relative error")

    # the steps switched off in turn
    head = read_head_motion(d / "photos" / "poses.usda")
    from usdface.albedo.stage import _match_photos

    idx = _match_photos(photos, head, d / "photos" / "poses.usda")
    f2c = np.stack([np.linalg.inv(head["cam_to_world"]) @ head["head_to_world"][i] for i in idx])
    skin, eyes_mesh = _read_skin(d / "eyes.usda")
    hat = iocap.read_hat(d / "photos" / "hat.json")
    hp, hf = _hat_mesh(hat, head["head_to_hat"])
    occ = (np.concatenate([skin["points"], eyes_mesh[0], hp]),
           np.concatenate([skin["faces"], eyes_mesh[1] + len(skin["points"]),
                           hf + len(skin["points"]) + len(eyes_mesh[0])]))
    size = args.ablation_size
    tru = true_albedo.get(size)
    if tru is None:
        from usdface.samples.albedo import true_albedo as ta

        tru, _ = ta(args.seed, size, uv=skin["uv"], features=skin["features"], points=skin["points"],
                    faces=skin["faces"], uv_indices=skin["uv_indices"])
    print(f"\n## each step switched off ({size}^2; percent)\n")
    print("| configuration | texels | mean rel R G B | p95 rel R G B | median est/true R G B |")
    print("|---|---|---|---|---|")
    configs = [("all steps", reconstruct.Steps()), ("no visibility classes", reconstruct.Steps(visibility=False)),
               ("uniform weight", reconstruct.Steps(weights=False)), ("no flat field", reconstruct.Steps(flat_field=False)),
               ("no response curve", reconstruct.Steps(response=False)),
               ("no reference sample", reconstruct.Steps(reference=False))]
    timing = {}
    for name, steps in configs:
        c = reconstruct.calibrate_photos(images, camera, rig, bracket=bracket, bracket_times=times, card=card,
                                         names=names, steps=steps)
        lin = [reconstruct.linearise_photo(im, c.response) for im in images]
        if c.flat is not None:
            lin = [calibrate.apply_flat_field(x, c.flat) for x in lin]
        t = time.perf_counter()
        res = reconstruct.albedo_map(lin, f2c, camera, rig, skin, occ, size=size, gains=c.gains, steps=steps)
        timing[name] = (time.perf_counter() - t, res)
        print(_errors_line(name, albedo_errors(res.albedo, tru, res.count)))

    # speed: texel samples per second against bare Embree rays on the same scene
    t_map, res = timing["all steps"]
    caster = RayCaster(*occ)
    rng = np.random.default_rng(0)
    n = 2_000_000
    o = skin["points"][rng.integers(0, len(skin["points"]), n)] + rng.normal(0, 1, (n, 3))
    dirs = rng.normal(0, 1, (n, 3))
    t = time.perf_counter()
    caster.intersect(o, dirs)
    bare = n / (time.perf_counter() - t)
    sps = res.samples * len(photos) / t_map
    print(f"\nspeed ({size}^2, {len(photos)} photographs): map {t_map:.1f} s, {res.rays / res.chart.sum():.1f} rays a "
          f"texel, {res.rays / t_map / 1e6:.2f} M rays/s; texel samples {sps / 1e6:.2f} M/s against bare Embree "
          f"{bare / 1e6:.2f} M rays/s: ratio {sps / bare:.2f}")
    if len(args.sizes) > 1:
        for s in args.sizes:
            print(f"build up to albedo at {s}^2: {results[s]['build_seconds']:.1f} s (first size includes the chain)")


if __name__ == "__main__":
    main()
