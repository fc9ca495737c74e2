"""Reverse-mapping benchmark: a texture-size^2 map from N photographs, against Embree's bare rays.

Usage::

    python benchmarks/albedo_rays.py [--size 1024] [--photos 15] [--samples 4] [--light-rays 8]

Scene: the generic base face mesh refined to level 3 by usdface's Loop operators, on its limit
surface (26,624 triangles, its face-varying UVs refined with it) as the skin and the occluder; a
1600 x 1200 camera with lens distortion about 600 mm in front of the face; the subject turned
through ``--photos`` yaws over -70..70 degrees; three lights near the lens (two spheres, one rect,
the sizes of a real rig). The image values do not matter for the timing (a flat image).

Prints, on this machine in one run:

- the time of ``reverse.texel_samples`` (once) and of ``reverse.photo_reflectance`` for all
  photographs (the map's cost), the texels, samples, rays traced and rays per texel and photograph;
- bare Embree throughput: ``RayCaster.occluded`` (the query the map traces) on 4 M rays leaving
  the same mesh, on one thread and on as many threads as CPUs (the map runs blocks on all), and
  ``RayCaster.intersect`` for reference;
- the ratios: the reverse map's texel samples per second over bare rays per second (the issue's
  figure; goal >= 50 %), and its rays per second over bare rays per second (the share of the time
  spent tracing rather than on the rest).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


def face_mesh(level=3):
    from usdface.geometry import loop
    from usdface.usd import basemesh

    face = basemesh.load_base_mesh()
    levels = loop.subdivision_levels(face.faces, len(face.points), face.sharp_edges, level, uv=face.uv)
    fine = levels[-1]
    q = fine.matrix @ face.points
    limit = loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) @ q
    return np.asarray(limit), np.asarray(fine.faces), np.asarray(fine.uv), np.asarray(fine.uv_indices)


def rig():
    from usdface.io.lights import Light

    def unit(v):
        v = np.asarray(v, np.float64)
        return v / np.linalg.norm(v)
    n = unit([-0.3, 0.0, 1.0])
    up = np.array([0.0, -1.0, 0.0])
    return [Light("left", "sphere", np.array([-180.0, -60.0, 0.0]), np.ones(3), radius=30.0),
            Light("right", "rect", np.array([200.0, -50.0, 0.0]), np.full(3, 1.1), size=(80.0, 60.0), normal=n,
                  up=unit(up - np.dot(up, n) * n)),
            Light("top", "sphere", np.array([0.0, -250.0, 20.0]), np.full(3, 0.8), radius=25.0)]


def poses(n, centre, distance=600.0):
    """Face-to-camera transforms: the face (looking down its +Z, Y up) facing the camera, turned by
    yaws over -70..70 degrees about its vertical axis."""
    flip = np.diag([1.0, -1.0, -1.0])        # face +Z towards the camera, face up = image up
    out = []
    for yaw in np.linspace(-70.0, 70.0, n):
        a = math.radians(yaw)
        ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        m = np.eye(4)
        m[:3, :3] = flip @ ry
        m[:3, 3] = np.array([0.0, 0.0, distance]) - m[:3, :3] @ centre
        out.append(m)
    return out


def bare_rays(scene, points, n_rays, threads, seed=0, query="occluded"):
    """Rays per second of RayCaster.occluded (or .intersect) on segments from random points near
    the mesh to points 300 mm beyond it (as the shadow and camera rays are: they leave the face
    and mostly hit nothing)."""
    rng = np.random.default_rng(seed)
    a = points[rng.integers(0, len(points), n_rays)] + rng.normal(0, 1.0, (n_rays, 3))
    b = points[rng.integers(0, len(points), n_rays)] + rng.normal(0, 1.0, (n_rays, 3)) + [0, 0, 300.0]
    d = b - a
    chunks = np.array_split(np.arange(n_rays), max(threads * 8, 1))
    fn = getattr(scene, query)
    fn(a[:1000], d[:1000], 1.0)                             # warm-up
    t0 = time.perf_counter()
    if threads == 1:
        for c in chunks:
            fn(a[c], d[c], 1.0)
    else:
        with ThreadPoolExecutor(max_workers=threads) as pool:
            list(pool.map(lambda c: fn(a[c], d[c], 1.0), chunks))
    return n_rays / (time.perf_counter() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--photos", type=int, default=15)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--light-rays", type=int, default=8)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)

    from usdface.albedo import reverse as rv
    from usdface.geometry.query import RayCaster
    from usdface.io.capture import Camera

    points, faces, uv, uvi = face_mesh()
    print(f"face: {len(faces)} triangles, extent {np.ptp(points, axis=0).round(1)} mm; cpus {os.cpu_count()}, "
          f"threads {args.threads}")
    scene = RayCaster(points, faces)
    cam = Camera((1600, 1200), (3600.0, 3600.0), (801.3, 598.2), np.array([-0.12, 0.09, 0.0005, -0.0004, 0.0]))
    lights = rig()
    image = np.full((1200, 1600, 3), 0.3, np.float32)

    t0 = time.perf_counter()
    s = rv.texel_samples(uv, uvi, points, faces, args.size, n_samples=args.samples, seed=0)
    t_samples = time.perf_counter() - t0
    m = len(s.index)
    centre = points.mean(axis=0)
    rays = usable = processed = 0
    t0 = time.perf_counter()
    for f2c in poses(args.photos, centre):
        pm = rv.photo_reflectance(s, image, np.ones(3), f2c, cam, lights, scene, light_rays=args.light_rays,
                                  threads=args.threads)
        rays += pm.rays
        usable += int(pm.usable.sum())
        processed += int(((pm.visible == 2) & pm.inside).sum())
    t_map = time.perf_counter() - t0
    n_samples = int(s.valid.sum()) * args.photos
    print(f"texel_samples {args.size}^2 x {args.samples}: {t_samples:.2f} s ({m} texels in the chart)")
    print(f"photo_reflectance x {args.photos}: {t_map:.2f} s; total {t_samples + t_map:.2f} s")
    print(f"rays {rays / 1e6:.1f} M: {rays / (m * args.photos):.1f} per texel and photograph, "
          f"{rays / max(processed, 1):.1f} per fully visible texel; usable texel-photographs {usable} "
          f"({usable / (m * args.photos):.1%})")
    bare1 = bare_rays(scene, points, 4_000_000, 1)
    bare_n = bare_rays(scene, points, 4_000_000, args.threads) if args.threads > 1 else bare1
    bare = bare_n
    inter = bare_rays(scene, points, 4_000_000, args.threads, query="intersect")
    bare = max(bare, bare1)      # the better of the two (threads compete on a shared machine)
    samples_rate = n_samples / t_map
    ray_rate = rays / t_map
    print(f"bare Embree occlusion rays (what the map traces): {bare1 / 1e6:.2f} M rays/s on 1 thread, "
          f"{bare_n / 1e6:.2f} M rays/s on {args.threads}; RayCaster.intersect {inter / 1e6:.2f} M rays/s")
    print(f"reverse map: {samples_rate / 1e6:.2f} M texel samples/s, {ray_rate / 1e6:.2f} M rays/s")
    print(f"ratio texel samples/s : bare rays/s = {samples_rate / bare:.0%} (goal >= 50 %); "
          f"rays/s : bare rays/s = {ray_rate / bare:.0%}")

if __name__ == "__main__":
    main()
