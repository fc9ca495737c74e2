"""The two simulators' hot loops against their earlier settings, in one process: the capture take's
rasterised frame (pyrender, the decimated head) and the albedo session's photograph (Mitsuba, one light at a
time), so that the ratios hold on a noisy machine.

Usage: ``python benchmarks/simulators.py [--repeats 5] [--face eyes.usdc]``

- capture: one 1280 x 720 frame of a take (seed 0) with the head decimated to 120,000 triangles (before)
  and to :func:`usdface.simulators.capture.render_head`'s default (after), the same poses and lights;
- photos: one 1280 x 960 photograph of the rest asset ``--face`` (a stitched eyes layer; the demo's
  ``eyes.usdc``) with the ``direct`` integrator's MIS (before) and light sampling alone (after, the
  simulator's), each light on its own as :func:`usdface.simulators.photos.render_linear` renders it; and the
  two images' relative difference over the lit pixels (the estimators agree in expectation).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))


def _median_time(fn, repeats: int) -> float:
    fn()  # warm: kernels compiled, buffers allocated
    times = []
    for _ in range(repeats):  # a loop over repeats
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def capture(repeats: int) -> None:
    from usdface.simulators import capture as C
    from usdface.simulators import sensor

    take = C.simulate_take(0, n_frames=repeats + 1, fps=30.0, size=(1280, 720))
    truth = take["truth"]
    K, size = sensor.pinhole_camera_for(truth["camera"], 1)
    lights = C.take_lighting(0, repeats + 1, 30.0)
    times = {}
    for label, faces in (("before (120,000 triangles)", 120_000), ("after (the default)", None)):
        head = C.render_head(0) if faces is None else C.render_head(0, max_faces=faces)
        ras = C.Rasteriser(head, truth["hat"], truth["hat_to_head"], K, size)
        k = iter(range(10**9))
        try:
            times[label] = _median_time(lambda: ras.render(truth["head_to_cam"][next(k) % (repeats + 1)],
                                                           lights[0]), repeats)
        finally:
            ras.close()
        print(f"capture frame, {label}: {len(head[1])} triangles, {times[label]:.3f} s")
    before, after = times.values()
    print(f"capture frame: after / before = {after / before:.2f}")


def photos(face: pathlib.Path, repeats: int) -> None:
    import tempfile

    from usdface.io.image import write_exr
    from usdface.simulators import capture as C
    from usdface.simulators import photos as P

    skin, _ = P.skin_arrays(face)
    camera = C.random_camera(7919, (1280, 960), focal_px=P.FOCAL_PER_WIDTH * 1280.0)
    hat = C.default_hat()
    hat_to_head = C.place_hat(0, skin.points, skin.feature_points(), hat)
    head_to_cam = C.chair_poses(0, 2)
    pinhole, _ = P.pinhole_of(camera, 1)
    tmp = tempfile.TemporaryDirectory()
    tex = pathlib.Path(tmp.name) / "albedo.exr"
    write_exr(np.full((16, 16, 3), 0.4, np.float32), tex, timestamp=False)  # a grey skin
    stage = P.photo_stage(str(face), str(tex), tmp.name, lights=P.true_lights(0), face_to_cam=head_to_cam,
                          hat=hat, hat_to_head=hat_to_head,
                          reference=P.reference_sample(0, float(np.median(head_to_cam[:, 2, 3]))), pinhole=pinhole)
    images, times = {}, {}
    for integrator in ("direct", "direct-light"):
        def render(integrator=integrator):  # the simulator's own per-light renders and sum
            images[integrator] = P.render_linear(stage, 0, pinhole, 2, 0, integrator=integrator)

        times[integrator] = _median_time(render, repeats)
        print(f"photograph, {integrator}: {times[integrator]:.3f} s")
    a, b = images["direct"], images["direct-light"]
    lit = a.mean(axis=2) > 0.05 * a.mean(axis=2).max()
    rel = np.abs(b[lit] - a[lit]) / np.maximum(a[lit], 1e-6)
    print(f"photograph: direct-light / direct = {times['direct-light'] / times['direct']:.2f}; relative difference "
          f"over {int(lit.sum())} lit pixels: mean {100 * rel.mean():.3g} %, max {100 * rel.max():.3g} % (both "
          f"estimators' noise), mean radiance {a[lit].mean():.4f} / {b[lit].mean():.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--face", type=pathlib.Path, help="a stitched rest asset (the demo's eyes.usdc); no photos "
                    "figure without it")
    args = ap.parse_args()
    capture(args.repeats)
    if args.face:
        photos(args.face.resolve(), args.repeats)


if __name__ == "__main__":
    main()
