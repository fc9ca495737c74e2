"""Denoising the demo's shot (issue 26): relative RMSE against a high-spp reference per region, edge energy,
time per frame, and the temporal noise a frame range would show.

    PYTHONPATH=. python benchmarks/denoise.py --demo DEMO [--spp 64] [--ref-spp 1024] [--frames 8]

DEMO is a built demo folder (``usdface demo -o DEMO``): its ``shot.usda`` is rendered at its first time code.

**Accuracy.** The reference is one render at ``--ref-spp`` with the box filter. Its own noise is subtracted:
two renders at ``--spp`` with different seeds give each pixel's sample variance at ``--spp`` (half their
squared difference), and the reference's is that times spp / ref-spp. Relative RMSE over a region is
``sqrt(mean((x - ref)^2) - var_ref) / mean(ref)`` over its pixels and channels. Regions: the face (every
pixel whose rays all hit the face: alpha 1), the eyes (the eye prims' pixels, dilated by 3 pixels: the lid
margins), the lips (the vermilion of ``usdface.geometry.regions``, at the pixels' hit points carried into the
face frame). Edge energy: the sum of the squared luminance gradient over a region, against the
reference's (1: as sharp as the reference; below: blurred; above: noise).

**Temporal noise.** A still region across frames: the same time code rendered ``--frames`` times; with a
seed per frame (what a renderer that reseeds every frame would do) the pixels change from frame to frame
by their noise, noisy and denoised; usdface renders every frame with the same seed, so a region that does not
move gets the same noise, the same denoised pixels, and no temporal noise at all (checked: the frames are
equal). Temporal noise: the RMS over the face of each pixel's standard deviation over the frames, relative
to the mean.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from usdface.render import adapter, denoise as dn, passes  # noqa: E402
from usdface.usd import stage as usdstage  # noqa: E402


def luminance(img):
    return img[..., :3] @ np.array([0.2126, 0.7152, 0.0722])


def rel_rmse(x, ref, var_ref, mask):
    d2 = ((x - ref) ** 2)[mask].mean() - var_ref[mask].mean()
    return float(np.sqrt(max(d2, 0.0)) / ref[mask].mean())


def edge_energy(x, mask, var_lum=None):
    """The sum over ``mask`` of the squared luminance gradient (central differences), less what a noise of
    per-pixel variance ``var_lum`` adds to it (independent pixels: var / 2 per axis)."""
    y = luminance(x)
    gy, gx = np.gradient(y)
    e = float(((gx ** 2 + gy ** 2)[mask]).sum())
    return e if var_lum is None else e - float(var_lum[mask].sum())


def dilate(mask, r):
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, iterations=r)


def regions(build, scene, demo: pathlib.Path, stage, alpha):
    """Boolean (H, W) masks: face, eyes, lips."""
    from pxr import UsdGeom

    from usdface.geometry.regions import region_weights
    from usdface.render import camera as cammod
    from usdface.usd import restface

    hits = passes.pixel_hits(build, scene)
    eye_ids = [i for i, p in hits.ids.items() if p.startswith("/Face/Eyes/")]
    eyes = dilate(np.isin(hits.object_id, eye_ids), 3)
    tc = adapter.resolve_time(stage, build.time)
    m = cammod.usd_matrix(UsdGeom.Xformable(stage.GetPrimAtPath("/Face")).ComputeLocalToWorldTransform(tc))
    local = (hits.points - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T
    rest = restface.open_rest_face(demo / "eyes.usdc")
    skin = [i for i, p in hits.ids.items() if p == "/Face/Skin/Mesh"]
    lips = (region_weights(local, rest.points, rest.features)["lips"] > 0.5) & np.isin(hits.object_id, skin)
    return {"face": alpha > 0.999, "eyes": eyes, "lips": lips}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=pathlib.Path, required=True)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--ref-spp", type=int, default=1024)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--resolution", type=int, nargs=2, default=None)
    args = ap.parse_args(argv)
    shot = args.demo / "shot.usda"
    stage = usdstage.open_stage(shot)
    res = tuple(args.resolution) if args.resolution else None

    def build(spp, rfilter):
        return adapter.build_scene(stage, None, spp=spp, resolution=res, rfilter=rfilter, source=str(shot))

    box, gauss = build(args.spp, "box"), build(args.spp, "gaussian")
    box_scene = adapter.load_scene(box)
    adapter.render(box, seed=1000, scene=box_scene)  # warm-up: JIT compilation
    t0 = time.perf_counter()
    noisy, render_s = adapter.render(box, seed=0, scene=box_scene)
    noisy2, _ = adapter.render(box, seed=1, scene=box_scene)
    g_noisy, _ = adapter.render(gauss, seed=0)
    print(f"render at {args.spp} spp, {box.resolution[0]} x {box.resolution[1]}: {render_s:.2f} s a frame", flush=True)
    t = time.perf_counter()
    ref_build = build(args.ref_spp, "box")
    ref, ref_s = adapter.render(ref_build, seed=77)
    print(f"reference at {args.ref_spp} spp: {ref_s:.1f} s", flush=True)
    var_ref = 0.5 * (noisy - noisy2) ** 2 * (args.spp / args.ref_spp)
    var_lum_ref = 0.5 * (luminance(noisy) - luminance(noisy2)) ** 2 * (args.spp / args.ref_spp)

    aux = {}
    for aux_spp in (16, 64):
        t = time.perf_counter()
        aux[aux_spp] = passes.render_aux(box, spp=aux_spp)
        aux[aux_spp] = (*aux[aux_spp], time.perf_counter() - t)
    albedo, normal, alpha, aux_s = aux[min(args.spp, passes.MAX_AUX_SPP)]
    masks = regions(box, box_scene, args.demo, stage, alpha)
    print("pixels: " + ", ".join(f"{k} {int(v.sum())}" for k, v in masks.items()))

    def timed(fn):
        t = time.perf_counter()
        out = fn()
        return out, time.perf_counter() - t

    g_alb, g_nrm, _ = passes.render_aux(gauss)
    cases = [
        ("Gaussian (today)", g_noisy, 0.0),
        ("Gaussian, OIDN colour only", *timed(lambda: dn.denoise(g_noisy))),
        ("Gaussian, + albedo + normal, prefiltered", *timed(lambda: dn.denoise(g_noisy, g_alb, g_nrm))),
        ("box", noisy, 0.0),
        ("box, OIDN colour only", *timed(lambda: dn.denoise(noisy))),
        ("box, + albedo", *timed(lambda: dn.denoise(noisy, albedo, prefilter=False))),
        ("box, + albedo + normal", *timed(lambda: dn.denoise(noisy, albedo, normal, prefilter=False))),
        ("box, + aux prefiltered (balanced)",
         *timed(lambda: dn.denoise(noisy, albedo, normal, aux_quality="balanced"))),
        ("box, + aux prefiltered (high)", *timed(lambda: dn.denoise(noisy, albedo, normal, aux_quality="high"))),
        ("box, + aux prefiltered (balanced), OIDN's automatic input scale",
         *timed(lambda: dn.denoise(noisy, albedo, normal, input_scale=None))),
        ("box, + aux prefiltered (balanced), colour balanced",
         *timed(lambda: dn.denoise(noisy, albedo, normal, aux_quality="balanced", quality="balanced"))),
        ("box, + aux prefiltered (fast), colour high",
         *timed(lambda: dn.denoise(noisy, albedo, normal, aux_quality="fast"))),
        ("box, + aux at 16 spp prefiltered (balanced)",
         *timed(lambda: dn.denoise(noisy, aux[16][0], aux[16][1], aux_quality="balanced"))),
        ("box, + aux at 64 spp prefiltered (balanced)",
         *timed(lambda: dn.denoise(noisy, aux[64][0], aux[64][1], aux_quality="balanced"))),
    ]
    ref_edges = {k: edge_energy(ref, m, var_lum_ref) for k, m in masks.items()}
    print()
    print("| 64 spp | face | eyes | lips | edges face | edges eyes | edges lips | denoise s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, img, secs in cases:
        errs = [rel_rmse(img, ref, var_ref, masks[k]) for k in ("face", "eyes", "lips")]
        edges = [edge_energy(img, masks[k]) / ref_edges[k] for k in ("face", "eyes", "lips")]
        print(f"| {name} | " + " | ".join(f"{e:.4f}" for e in errs) + " | "
              + " | ".join(f"{e:.2f}" for e in edges) + f" | {secs:.2f} |", flush=True)
    print(f"\nauxiliary passes: {aux[16][3]:.2f} s at 16 spp, {aux[64][3]:.2f} s at 64 spp; the render "
          f"{render_s:.2f} s")

    # temporal noise in a still region: the same time code, a seed per frame against one seed for all
    face = masks["face"]
    seq = {"noisy, a seed per frame": [], "denoised, a seed per frame": [], "noisy, one seed": [],
           "denoised, one seed": []}
    for k in range(args.frames):
        img, _ = adapter.render(box, seed=k, scene=box_scene)
        seq["noisy, a seed per frame"].append(img)
        seq["denoised, a seed per frame"].append(dn.denoise(img, albedo, normal))
        img0, _ = adapter.render(box, seed=0, scene=box_scene)
        seq["noisy, one seed"].append(img0)
        seq["denoised, one seed"].append(dn.denoise(img0, albedo, normal))
    print(f"\ntemporal noise over {args.frames} frames of a still face (RMS over the face of the per-pixel "
          "standard deviation over the frames, relative to the mean):")
    for name, frames in seq.items():
        a = np.stack(frames)
        sd = a.std(axis=0)
        print(f"  {name}: {np.sqrt((sd ** 2)[face].mean()) / a.mean(axis=0)[face].mean():.5f}"
              f" (largest change {float(np.abs(a - a[0]).max()):.3g})")
    # a still region beside a moving one: frame B is frame A with the mouth's pixels from another seed's render
    # (the mouth moved); how far the denoised change reaches into the pixels that did not change
    from scipy.ndimage import distance_transform_edt

    moving = dilate(masks["lips"], 6)
    frame_b = np.where(moving[..., None], noisy2, noisy)
    den_a, den_b = dn.denoise(noisy, albedo, normal), dn.denoise(frame_b, albedo, normal)
    far = distance_transform_edt(~moving)
    mean = den_a[face].mean()
    print("\na moving mouth beside a still face (frame B = frame A with the mouth's pixels re-rendered): the "
          "denoised still pixels' change, RMS and largest, relative to the face's mean, by distance from the mouth:")
    for lo, hi in ((1, 4), (4, 16), (16, 64), (64, 10 ** 6)):
        ring = face & (far >= lo) & (far < hi)
        if ring.any():
            d = np.abs(den_b - den_a)[ring]
            print(f"  {lo}-{hi} px ({int(ring.sum())} pixels): RMS {np.sqrt((d ** 2).mean()) / mean:.2e}, "
                  f"largest {d.max() / mean:.2e}")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
