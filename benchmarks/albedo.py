"""Benchmark the albedo stage (issue 12): accuracy against the simulator's truth, each step's worth, speed.

Usage: ``python benchmarks/albedo.py [--seed N] [--photos 15] [--width 1600 --height 1200]
[--sizes 1024 2048] [--folder DIR]``

1. The sample chain for one unseen seed through the runner (``usdface build`` of the shipped recipe up to
   ``albedo``, with ``--photos`` photographs of ``--width`` x ``--height``): subject, fit, eyes,
   ``albedo-sample``, ``calibrate`` (the stills camera from its board photographs), ``track --fps 0``
   (a pose per photograph, registered by clicks) and ``albedo`` at the first size.
2. The albedo stage run again in this process at every size (timings from the runner), each map against
   the truth (:func:`usdface.simulators.evaluate.albedo_errors`: texels of the true chart seen by two or more
   photographs; mean and p95 relative error where the truth is above 0.1, absolute error below).
3. The response (own Debevec-Malik solve and OpenCV's) against the true one, normalised at code 128, over
   codes 10-245; the flat field against the truth where the card is seen.
4. Each step switched off in turn (no visibility classes, a uniform weight, no flat field, no response
   curve, no reference sample) at the first size: the error table.
5. Speed: texel samples per second of the map against Embree's bare any-hit throughput on the same
   occluder scene, in the same process; rays per texel.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from usdface import pipeline  # noqa: E402
from usdface.files import resource_path  # noqa: E402

RECIPE = resource_path("pipelines", "sample.toml")


def _row(name, e, extra=""):
    pct = lambda a: " ".join(f"{100 * v:.2f}" for v in a)  # noqa: E731
    return (f"| {name} | {e['texels']} | {pct(e['mean_rel'])} | {pct(e['p95_rel'])} | "
            f"{' '.join(f'{v:.3f}' for v in e['median_ratio'])} |{extra}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--photos", type=int, default=15)
    ap.add_argument("--width", type=int, default=1600)
    ap.add_argument("--height", type=int, default=1200)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048])
    ap.add_argument("--folder", type=pathlib.Path, default=None)
    ap.add_argument("--hat-seat", default="hair", choices=("hair", "forehead"))
    ap.add_argument("--sections", nargs="+", default=["stage", "calibration", "causes", "steps", "speed"],
                    choices=("stage", "calibration", "causes", "steps", "speed", "fill"))
    args = ap.parse_args(argv)

    from usdface.albedo.stage import load_inputs
    from usdface.simulators.albedo import true_albedo

    folder = args.folder or pathlib.Path(tempfile.mkdtemp(prefix="usdface-albedo-"))
    sets = [f"subject.seed={args.seed}", f"photos.seed={args.seed}", f"photos.photos={args.photos}",
            f"photos.width={args.width}", f"photos.height={args.height}", f"albedo.size={args.sizes[0]}",
            f"photos.texture_size={args.sizes[0]}", f"photos.hat_seat={args.hat_seat}"]
    t = time.perf_counter()
    pipeline.build(RECIPE, folder, sets, only=["albedo"], log=lambda m: None)
    print(f"folder: {folder}; the chain up to albedo built in {time.perf_counter() - t:.0f} s "
          f"({args.photos} photographs {args.width} x {args.height}, seed {args.seed})")
    d = folder / "photos"
    inputs = {"photos": sorted((d / "photos").glob("photo_*.jpg")), "face": folder / "eyes.usdc",
              "camera": d / "camera.json", "lights": d / "lights.json", "poses": d / "poses.usda", "hat": d / "hat.json",
              "bracket": sorted((d / "bracket").glob("exposure_*.jpg")), "card": d / "card.jpg"}
    data = load_inputs(inputs)
    skin = data["skin"]
    truths = {}

    def truth_at(size):
        if size not in truths:
            truths[size] = true_albedo(args.seed, size, uv=skin.uv, features=skin.features,
                                       points=skin.points, faces=skin.faces, uv_indices=skin.uv_indices)[0]
        return truths[size]

    if "stage" in args.sections:
        stage_section(args, folder, inputs, truth_at)
    if "calibration" in args.sections:
        calibration_section(d, data)
    if "causes" in args.sections:
        causes_section(args, d, inputs, data, truth_at)
    if "fill" in args.sections:
        fill_section(args, d, data, truth_at)
    if "steps" in args.sections or "speed" in args.sections:
        steps_and_speed(args, inputs, data, truth_at)


def stage_section(args, folder, inputs, truth_at):
    from usdface.io.image import read_exr
    from usdface.simulators.evaluate import albedo_errors

    print("\n## accuracy and time of the stage (texels of the true chart seen by >= 2 photographs; percent)\n")
    print("| map | texels | mean rel R G B | p95 rel R G B | median est/true R G B | map s | stage s | rays/texel |")
    print("|---|---|---|---|---|---|---|---|")
    timing = {}
    for size in args.sizes:
        out = folder / f"bench_{size}" / "albedo.usda"
        r = pipeline.run_stage("albedo", inputs, out, {"size": size}, log=lambda m: None, create_folder=True)
        est, _ = read_exr(r.products["albedo_exr"])
        conf, _ = read_exr(r.products["confidence_exr"])
        e = albedo_errors(est, truth_at(size), conf[..., 1])
        timing[size] = r.timings
        print(_row(f"{size}^2", e, f" {r.timings['map_seconds']:.1f} | {r.timings['seconds']:.1f} | "
                   f"{r.metrics['rays_per_texel']} |"))
    if len(args.sizes) > 1:
        a, b = args.sizes[0], args.sizes[-1]
        print(f"\nmap time {b}^2 / {a}^2: {timing[b]['map_seconds'] / timing[a]['map_seconds']:.2f} "
              f"(texels {(b / a) ** 2:.0f}x)")



def calibration_section(d, data):
    """The response and the flat field against the truth."""
    import json

    from usdface.albedo import calibrate, lighting
    from usdface.io.image import read_exr

    truth = json.loads((d / "truth.json").read_text())
    true_inv = np.asarray(truth["response_inverse"], np.float64)
    codes = np.arange(10, 246)
    err = lambda r: 100 * float(np.max(np.abs(r[codes] / true_inv[codes] - 1)))  # noqa: E731
    own = calibrate.recover_response(data["bracket"], data["bracket_times"])
    ocv = calibrate.opencv_response(data["bracket"], data["bracket_times"])
    print(f"\nresponse, max relative error over codes 10-245: own {err(own):.2f} %, OpenCV createCalibrateDebevec "
          f"{err(ocv):.2f} % ({len(data['bracket'])} exposures)")
    flat_true, _ = read_exr(d / "truth_flat.exr")
    _, mask = lighting.plane_irradiance(data["camera"], data["rig"].card, data["rig"].lights)
    fe = np.abs(data["calibration"].flat / flat_true - 1)[mask]
    print(f"flat field: mean {100 * fe.mean():.2f} %, p95 {100 * np.percentile(fe, 95):.2f} %, max "
          f"{100 * fe.max():.2f} % relative error where the card is seen")



def steps_and_speed(args, inputs, data, truth_at):
    """Each step switched off in turn; texel samples per second against bare Embree rays."""
    from usdface.albedo import reconstruct
    from usdface.albedo.stage import load_inputs
    from usdface.geometry.query import RayCaster
    from usdface.simulators.evaluate import albedo_errors

    skin = data["skin"]
    size = args.sizes[0]
    print(f"\n## each step switched off ({size}^2; percent)\n")
    print("| configuration | texels | mean rel R G B | p95 rel R G B | median est/true R G B |")
    print("|---|---|---|---|---|")
    configs = [("all steps", reconstruct.Steps())] + ([] if "steps" not in args.sections else [
               ("no visibility classes", reconstruct.Steps(visibility=False)),
               ("uniform weight", reconstruct.Steps(weights=False)),
               ("no flat field", reconstruct.Steps(flat_field=False)),
               ("no response curve", reconstruct.Steps(response=False)),
               ("no reference sample", reconstruct.Steps(reference=False))])
    runs = {}
    for name, steps in configs:
        dd = load_inputs(inputs, steps=steps) if name != "all steps" else data
        t = time.perf_counter()
        res = reconstruct.albedo_map(dd["linear"], dd["face_to_cam"], dd["camera"], dd["rig"], dd["skin"],
                                     dd["occluders"], size=size, gains=dd["calibration"].gains, steps=steps,
                                     shadow_occluders=dd["shadow_occluders"])
        runs[name] = (time.perf_counter() - t, res)
        print(_row(name, albedo_errors(res.albedo, truth_at(size), res.count)))

    if "speed" not in args.sections:
        return
    t_map, res = runs["all steps"]
    caster = RayCaster(*data["occluders"])
    rng = np.random.default_rng(0)
    n = 2_000_000
    o = skin.points[rng.integers(0, len(skin.points), n)] + rng.normal(0, 0.5, (n, 3))
    dirs = rng.normal(0, 1, (n, 3)) * 300.0
    best = 0.0
    for _ in range(3):
        t = time.perf_counter()
        caster.occluded(o, dirs, np.ones(n))
        best = max(best, n / (time.perf_counter() - t))
    photos = len(data["photos"])
    sps = res.samples * photos / t_map
    per = res.rays / res.chart.sum() / photos
    print(f"\nspeed ({size}^2, {photos} photographs): map {t_map:.1f} s, {per:.1f} rays "
          f"per chart texel and photograph, {res.rays / t_map / 1e6:.2f} M rays/s; texel samples {sps / 1e6:.2f} M/s; "
          f"bare Embree any-hit rays {best / 1e6:.2f} M/s; samples / bare rays {sps / best:.2f}, rays / bare rays "
          f"{res.rays / t_map / best:.2f}")


def causes_section(args, d, inputs, data, truth_at):
    """The map's error by cause: each measured calibration replaced by the simulator's truth, cumulatively
    (the response, then the flat field, then the lights); what remains is the tracking's (poses against the
    calibrated camera), the sensor's (noise, blur, JPEG) and the sampling's. The reference sample stays the
    scale in every row; the grey scale, when the rig has one, corrects the measured response in the first row
    only (the true response needs none)."""
    import json

    from usdface.albedo import calibrate, reconstruct
    from usdface.io.image import read_exr
    from usdface.io.lights import Rig, light_from_dict
    from usdface.simulators.evaluate import albedo_errors

    truth = json.loads((d / "truth.json").read_text())
    size = args.sizes[0]
    inv = np.asarray(truth["response_inverse"], np.float64)
    flat_true, _ = read_exr(d / "truth_flat.exr")
    flat_true = np.asarray(flat_true, np.float32)
    flat_true = flat_true[..., :1] if flat_true.ndim == 3 else flat_true[..., None]
    true_lights = tuple(light_from_dict(e, None, k) for k, e in enumerate(truth["lights"]))
    print(f"\n## the error by cause ({size}^2; each row adds the truth of one more calibration; percent)\n")
    print("| calibration from the truth | mean rel R G B | p95 rel R G B | median est/true R G B | mean gain R G B |")
    print("|---|---|---|---|---|")
    rows = [("none (as measured)", {}), ("none, without the grey scale", {"no grey"}), ("+ the response", {"response"}),
            ("+ the flat field", {"response", "flat"}),
            ("+ the lights", {"response", "flat", "lights"})]
    images, card = data["images"], data["card"]
    for name, oracle in rows:
        if not oracle:
            cal, rig, face_to_cam = data["calibration"], data["rig"], data["face_to_cam"]
        elif oracle == {"no grey"}:
            rig, face_to_cam = Rig(data["rig"].lights, data["rig"].reference, data["rig"].card), data["face_to_cam"]
            cal = reconstruct.calibrate_photos(images, data["camera"], rig, bracket=data["bracket"],
                                               bracket_times=data["bracket_times"], card=card)
        else:
            rig = Rig(true_lights, data["rig"].reference, data["rig"].card) if "lights" in oracle else data["rig"]
            lin = [calibrate.linearise(im, inv) for im in images]
            cardl = calibrate.linearise(card, inv)
            if "flat" in oracle:
                lin = [li / flat_true for li in lin]
                cardl = None
            cal = reconstruct.calibrate_photos(lin, data["camera"], rig, card=cardl)  # float: no grey-scale step
            # the poses stay the tracked ones: the true poses belong to the true camera, not the calibrated one
            face_to_cam = data["face_to_cam"]
        res = reconstruct.albedo_map(cal.linear, face_to_cam, data["camera"], rig, data["skin"], data["occluders"],
                                     size=size, gains=cal.gains, shadow_occluders=data["shadow_occluders"])
        e = albedo_errors(res.albedo, truth_at(size), res.count)
        pct = lambda a: " ".join(f"{100 * v:.2f}" for v in a)  # noqa: E731
        ratio, gain = (" ".join(f"{v:.3f}" for v in a) for a in (e["median_ratio"], cal.gains.mean(0)))
        print(f"| {name} | {pct(e['mean_rel'])} | {pct(e['p95_rel'])} | {ratio} | {gain} |")


def fill_section(args, d, data, truth_at):
    """The filled texels against the skin around them: mean and 1-5 mm band-pass energy (issue 27)."""
    from usdface.albedo import reconstruct
    from usdface.simulators.evaluate import fill_region, fill_statistics

    size = args.sizes[0]
    res = reconstruct.albedo_map(data["linear"], data["face_to_cam"], data["camera"], data["rig"], data["skin"],
                                 data["occluders"], size=size, gains=data["calibration"].gains,
                                 shadow_occluders=data["shadow_occluders"])
    region = fill_region(res.filled)
    print(f"\n## the largest filled region ({size}^2, hat seat {args.hat_seat}): {int(region.sum())} of "
          f"{int(res.filled.sum())} filled texels, a texel {res.texel_mm:.3f} mm\n")
    print("| map | region mean / ring mean R G B | band-pass energy region / ring R G B |")
    print("|---|---|---|")
    for name, img in (("measured, filled", res.albedo), ("truth", truth_at(size))):
        st = fill_statistics(img, region, res.chart, texel_mm=res.texel_mm)
        print(f"| {name} | {' '.join(f'{v:.3f}' for v in st['mean_ratio'])} | "
              f"{' '.join(f'{v:.2f}' for v in st['energy_ratio'])} |")


if __name__ == "__main__":
    main()
