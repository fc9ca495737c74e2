"""Render benchmark: the Lafortune plugin against Mitsuba's built-in BSDFs, MIS against one-strategy sampling,
samples per second, and frame ranges on Dask against a serial render.

Usage::

    python benchmarks/render.py [--asset FACE.usda] [--cache DIR] [--res 512] [--spp 64] [--repeats 5]
                                [--mis-res 256] [--ref-spp 2048] [--frames 12] [--frame-res 256]
                                [--frame-spp 32] [--skip-mis] [--skip-dask]

Scene: the demo's fitted, displaced face (default: the shipped sample recipe's ``fit`` and
``material`` steps built through the runner into ``--cache``, default ``benchmarks/.cache/render``,
and reused while current; ``--asset`` renders another face asset instead), the usdface skin material
(Lafortune, measured skin lobes), the shot layer's camera (85 mm) and its key and fill ``RectLight``s
only (two area lights), direct lighting (Mitsuba ``direct``).

(a) Time of a ``res x res``, ``spp`` render with the ``lafortune`` BSDF, with ``roughplastic`` (same
    albedo, alpha 0.3, ior 1.4) and with ``diffuse`` (same albedo) on the same meshes, in the same
    process: one untimed warm-up each (JIT compilation), then ``repeats`` interleaved rounds (load from
    other processes hits all alike); medians. Samples per second = res^2 * spp / median time, for each
    BSDF: Mitsuba's own throughput on this scene is the built-in BSDFs' figure. Goal: Lafortune at most
    1.5 x roughplastic.
(b) Equal-time error of the three strategies of Mitsuba's ``direct`` integrator on the Lafortune
    scene at ``mis-res``: MIS (one light and one BSDF sample per pass), light sampling only and BSDF
    sampling only. Calibration: each strategy's time per pass is the median of ``repeats`` interleaved
    probes (all three strategies in each round), so a burst of load moves one round, not one strategy;
    each strategy then gets the passes that fit MIS's time for ``spp`` passes, and the achieved times
    (medians of 4 interleaved seeds) are printed beside it, so that equal time can be checked. Error =
    RMSE over the face's pixels relative to their mean, against a ``ref-spp`` MIS reference. Goal: MIS at
    least 2 x lower than the better of the other two.
(c) A ``frames``-frame range rendered by ``usdface render`` through the runner (as ``usdface render
    --frames``), serially and on a LocalCluster of 2 worker processes (``--workers 2``, cluster start-up
    included, as a user runs it), alternately ``dask-repeats`` times; the speed-up is the ratio of the
    medians, and the frames are checked to be identical.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


def demo_face(cache):
    """The sample recipe's fitted, displaced face with the skin material, built through the runner into
    ``cache`` (skipped when current): the path of a small root layer over its ``fit`` and ``material``
    layers, and the build's seconds."""
    from usdface import pipeline

    cache = pathlib.Path(cache)
    t0 = time.perf_counter()
    recipe = pipeline.load_recipe("sample")
    result = pipeline.build(recipe, cache, only=["fit", "material"], log=lambda m: None)
    outputs = {st.id: cache / st.output for st in recipe.steps}
    root = cache / "bench_face.usda"
    from pxr import Sdf

    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths = [os.path.relpath(outputs["material"], cache), os.path.relpath(outputs["fit"], cache)]
    text = layer.ExportToString()
    if not root.exists() or root.read_text() != text:
        root.write_text(text)
    return root, time.perf_counter() - t0, result.ran


def two_light_shot(asset, folder):
    """The shot layer of ``asset`` with only its key and fill lights, opened."""
    from usdface.render import shot
    from usdface.usd import stage as st

    path = shot.make_shot(asset, os.path.join(folder, "shot.usda"))
    stage = st.open_stage(path)
    for p in ("/Shot/Lights/Rim", "/Shot/Lights/Dome"):
        stage.RemovePrim(p)
    return stage, path


def bsdf_throughput(stage, args, rho):
    """(a): medians of interleaved renders with each BSDF; samples per second."""
    from usdface.render import adapter

    res = (args.res, args.res)
    bsdfs = {"lafortune": None,
             "roughplastic": {"type": "roughplastic", "diffuse_reflectance": {"type": "rgb", "value": rho},
                              "alpha": 0.3, "int_ior": 1.4},
             "diffuse": {"type": "diffuse", "reflectance": {"type": "rgb", "value": rho}}}
    builds = {}
    for name, bsdf in bsdfs.items():
        override = None if bsdf is None else (lambda info, b=bsdf: b if info.kind == "lafortune" else None)
        builds[name] = adapter.build_scene(stage, resolution=res, spp=args.spp, override_bsdf=override)
        adapter.render(builds[name])  # warm-up: JIT compilation
    mi = adapter.mitsuba()
    scenes = {name: mi.load_dict(b.scene, optimize=False) for name, b in builds.items()}
    for name in builds:
        np.asarray(mi.render(scenes[name], spp=args.spp, seed=1))  # warm-up of the loaded scene too
    times = {name: [] for name in builds}  # adapter.render: scene load (BVH) + render + checks
    pure = {name: [] for name in builds}  # mi.render of the loaded scene only: the path tracer's throughput
    for i in range(args.repeats):  # interleaved, so that load from other processes hits all alike
        for name, build in builds.items():
            times[name].append(adapter.render(build, seed=i + 1)[1])
            t0 = time.perf_counter()
            np.asarray(mi.render(scenes[name], spp=args.spp, seed=i + 1))  # to numpy: waits for the kernel
            pure[name].append(time.perf_counter() - t0)
    samples = args.res * args.res * args.spp
    med = {k: statistics.median(v) for k, v in times.items()}
    pmed = {k: statistics.median(v) for k, v in pure.items()}
    for name in builds:
        print(f"(a) {name:12s}: {args.res}x{args.res}, {args.spp} spp, adapter.render median {med[name]:.3f} s "
              f"(min {min(times[name]):.3f}, max {max(times[name]):.3f}; {args.repeats} interleaved runs), "
              f"mi.render alone {pmed[name]:.3f} s: {samples / pmed[name] / 1e6:.2f} M samples/s "
              f"({samples / med[name] / 1e6:.2f} with the scene load)")
    print(f"(a) samples/s lafortune / roughplastic (mi.render alone): {pmed['roughplastic'] / pmed['lafortune']:.2f}, "
          f"lafortune / diffuse {pmed['diffuse'] / pmed['lafortune']:.2f}")
    print(f"(a) lafortune / roughplastic: medians {med['lafortune'] / med['roughplastic']:.2f}, minima "
          f"{min(times['lafortune']) / min(times['roughplastic']):.2f} (goal <= 1.5); lafortune / diffuse "
          f"{med['lafortune'] / med['diffuse']:.2f}")


def equal_time(stage, args):
    """(b): equal-time error of MIS, light-only and BSDF-only sampling, calibrated on medians."""
    from usdface.render import adapter

    mres = (args.mis_res, args.mis_res)
    ref_build = adapter.build_scene(stage, resolution=mres, spp=args.ref_spp)
    t0 = time.perf_counter()
    ref, _ = adapter.render(ref_build, seed=99)
    print(f"reference: {args.mis_res}^2, {args.ref_spp} spp MIS, {time.perf_counter() - t0:.1f} s")
    face = ref.mean(axis=2) > 0.02 * ref.mean()
    strategies = ("direct", "direct-light", "direct-bsdf")
    probes = {k: adapter.build_scene(stage, resolution=mres, spp=args.spp, integrator=k) for k in strategies}
    for b in probes.values():
        adapter.render(b)  # warm-up
    probe_t = {k: [] for k in strategies}
    for i in range(args.repeats):  # interleaved rounds: a burst of load moves a round, not a strategy
        for k in strategies:
            probe_t[k].append(adapter.render(probes[k], seed=50 + i)[1])
    per_pass = {k: statistics.median(v) / args.spp for k, v in probe_t.items()}
    budget = per_pass["direct"] * args.spp
    builds, spps = {}, {}
    for k in strategies:
        spps[k] = max(1, int(round(budget / per_pass[k])))
        builds[k] = adapter.build_scene(stage, resolution=mres, spp=spps[k], integrator=k)
    errs = {k: [] for k in strategies}
    secs = {k: [] for k in strategies}
    means = {k: [] for k in strategies}
    for seed in range(4):
        for k in strategies:
            img, sec = adapter.render(builds[k], seed=10 + seed)
            errs[k].append(np.sqrt(np.mean((img[face] - ref[face]) ** 2)) / ref[face].mean())
            secs[k].append(sec)
            means[k].append(img[face].mean() / ref[face].mean())
    for k in strategies:
        print(f"(b) {k:13s}: {spps[k]:5d} spp, median {statistics.median(secs[k]):.3f} s of 4 (budget "
              f"{budget:.3f} s; probes {min(probe_t[k]):.3f}-{max(probe_t[k]):.3f} s), relative RMSE "
              f"{np.mean(errs[k]):.4f}, mean / reference {np.mean(means[k]):.4f}")
    better = min(np.mean(errs["direct-light"]), np.mean(errs["direct-bsdf"]))
    print(f"(b) MIS error is {better / np.mean(errs['direct']):.2f} x lower than the better single strategy "
          f"(goal >= 2)")


def dask_speedup(shot_path, args, folder):
    """(c): a frame range through the runner, serially and on a LocalCluster of 2 workers."""
    from usdface import pipeline
    from usdface.io import image

    params = dict(frames=f"1:{args.frames}", spp=args.frame_spp, resolution=(args.frame_res, args.frame_res))
    times = {"serial": [], "workers=2": []}
    for i in range(args.dask_repeats):
        runs = [("serial", {}), ("workers=2", {"workers": 2})]
        for name, extra in (runs if i % 2 == 0 else runs[::-1]):  # alternate which goes first
            out = pathlib.Path(folder) / f"{name.replace('=', '')}_{i}" / "f.exr"
            out.parent.mkdir(parents=True)
            t0 = time.perf_counter()
            pipeline.run_stage("render", {"shot": shot_path}, out, {**params, **extra}, log=lambda m: None)
            times[name].append(time.perf_counter() - t0)
    first = pathlib.Path(folder)
    worst = 0.0
    for t in range(1, args.frames + 1):
        a = image.read_exr(first / "serial_0" / f"f.{t:04d}.exr")[0][..., :3]  # the beauty: depth holds inf
        b = image.read_exr(first / "workers2_0" / f"f.{t:04d}.exr")[0][..., :3]
        worst = max(worst, float(np.abs(a - b).max()))
    # A cluster already running (--scheduler), warmed by one range: the steady state, without start-up.
    from distributed import Client, LocalCluster

    warm = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=40) as cluster, Client(cluster):
        for i in range(args.dask_repeats + 1):
            out = pathlib.Path(folder) / f"warm_{i}" / "f.exr"
            out.parent.mkdir(parents=True)
            t0 = time.perf_counter()
            pipeline.run_stage("render", {"shot": shot_path}, out, {**params, "scheduler": cluster.scheduler_address},
                               log=lambda m: None)
            if i:
                warm.append(time.perf_counter() - t0)
    s, d = statistics.median(times["serial"]), statistics.median(times["workers=2"])
    w = statistics.median(warm)
    print(f"(c) {args.frames} frames, {args.frame_res}^2, {args.frame_spp} spp, through the runner: serial "
          f"median {s:.2f} s ({', '.join(f'{x:.2f}' for x in times['serial'])}), LocalCluster of 2 workers "
          f"median {d:.2f} s ({', '.join(f'{x:.2f}' for x in times['workers=2'])}): speed-up {s / d:.2f}; "
          f"largest pixel difference {worst:.2g}")
    print(f"(c) on a running, warmed LocalCluster of 2 workers (--scheduler): median {w:.2f} s "
          f"({', '.join(f'{x:.2f}' for x in warm)}): speed-up {s / w:.2f} against serial")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--asset", "--stage", dest="asset", help="face asset to render (default: the demo's fitted face)")
    ap.add_argument("--cache", default=os.path.join(REPO, "benchmarks", ".cache", "render"),
                    help="build folder for the demo's fitted face (kept between runs)")
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--mis-res", type=int, default=256)
    ap.add_argument("--ref-spp", type=int, default=2048)
    ap.add_argument("--light-scale", type=float, default=1.0,
                    help="scale the key and fill lights' width and height (normalize keeps their power)")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--frame-res", type=int, default=256)
    ap.add_argument("--frame-spp", type=int, default=32)
    ap.add_argument("--dask-repeats", type=int, default=3)
    ap.add_argument("--skip-mis", action="store_true")
    ap.add_argument("--skip-dask", action="store_true")
    args = ap.parse_args(argv)

    import warnings

    warnings.simplefilter("ignore")
    from usdface.render import adapter

    mi = adapter.mitsuba()
    print(f"mitsuba {mi.__version__}, variant {mi.variant()}, {os.cpu_count()} CPUs; load before: "
          f"{os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        if args.asset:
            asset = args.asset
        else:
            asset, seconds, ran = demo_face(args.cache)
            print(f"demo face: {asset} ({'built: ' + ', '.join(ran) if ran else 'current'}, {seconds:.1f} s)")
        stage, shot_path = two_light_shot(asset, tmp)
        if args.light_scale != 1.0:
            for p in ("/Shot/Lights/Key", "/Shot/Lights/Fill"):
                prim = stage.GetPrimAtPath(p)
                for a in ("inputs:width", "inputs:height"):
                    prim.GetAttribute(a).Set(prim.GetAttribute(a).Get() * args.light_scale)
            print(f"key and fill lights scaled by {args.light_scale:g} (same power)")
        laf = adapter.build_scene(stage, resolution=(64, 64), spp=1)
        print(f"scene: {laf.meshes}, lights {[l.path for l in laf.lights]}, materials {laf.materials}")
        rho = [0.428425, 0.301341, 0.331054]
        bsdf_throughput(stage, args, rho)
        if not args.skip_mis:
            equal_time(stage, args)
        if not args.skip_dask:
            stage.GetRootLayer().Save()  # the runner renders the file: the two-light shot
            dask_speedup(shot_path, args, tmp)
    print(f"load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
