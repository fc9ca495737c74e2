"""Benchmark the fit stage: usdface vs trimesh's nricp_amberg on an equal footing, and fit time against scan size.

Usage: ``python benchmarks/fit.py [--seed N] [--repeats 3] [--peer best|all|none] [--sizes 100000 1000000]``

1. One synthetic subject (0.2 mm noise): the same scan (fragments removed by the
   same function) and the same landmarks, fitted by ``usdface fit`` and by
   ``trimesh.registration.nricp_amberg``. The peer's template is the base mesh
   after the same landmark similarity alignment (:func:`usdface.fit.align.align_base`),
   subdivided to level 1, 2 or 3 at its limit positions; its landmarks are the
   base mesh's feature vertices (a control vertex keeps its index in every level).
   nricp_amberg rescales everything by the template's bounding-box diagonal
   (``Trimesh.scale``), so a threshold of ``t`` mm is passed as ``t / diagonal``
   (:func:`peer_kwargs`).
2. Both results are measured by one function (:func:`measure`, pymeshlab's
   Hausdorff filter through :func:`usdface.simulators.evaluate.surface_distance`,
   vertices in the face region to ``truth.usda``), twice: the fit surface (usdface's
   limit surface, the peer's output mesh) and the displaced mesh, where the peer's
   output refined to usdface's render level (Loop, sharp edges kept) is put through
   usdface's own displacement step (:func:`usdface.fit.displace.displace_surface`,
   the stage's defaults, limit normals of the refined mesh) exactly as usdface's is.
3. Times: ``usdface fit`` as a user runs it (a subprocess, the whole command, import
   and writing included) and in-process (the stage through the runner); the peer
   in-process (its call alone: it has no command). Medians of ``--repeats``.
4. Fit time for scans of about 100k and 1M points (scanner resolution raised).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usdface import pipeline  # noqa: E402
from usdface.fit import align, displace, stage  # noqa: E402
from usdface.fit.clean import remove_fragments  # noqa: E402
from usdface.geometry import loop  # noqa: E402
from usdface.io.landmarks import read_landmarks  # noqa: E402
from usdface.io.scan import read_scan  # noqa: E402
from usdface.simulators import evaluate, subject  # noqa: E402
from usdface.usd import basemesh  # noqa: E402

#: Every peer configuration tried (levels x use_faces at a true 10 mm, and 5 mm at levels 1 and 2).
PEER_CONFIGS = ([{"level": lv, "use_faces": uf, "threshold_mm": 10.0} for lv in (1, 2, 3) for uf in (True, False)]
                + [{"level": lv, "use_faces": uf, "threshold_mm": 5.0} for lv in (1, 2) for uf in (True, False)])
#: The best of PEER_CONFIGS, measured before usdface fit was optimised (benchmarks/RESULTS.md), fixed since:
#: the fastest, and more accurate than every level-2 and level-3 configuration.
PEER_BEST = {"level": 1, "use_faces": False, "threshold_mm": 10.0}
#: usdface's render level: the peer's output is refined to it before the displacement step.
RENDER_LEVEL = stage.Params().level


def run_fit(scan, landmarks, output, **params):
    """The fit stage through the runner (in-process), as ``usdface fit`` runs it."""
    r = pipeline.run_stage("fit", {"scan": scan, "landmarks": landmarks}, output, params, log=lambda m: None)
    return {**r.extra, "metrics": {**r.metrics, **r.timings}}


def fit_command(scan, landmarks, output):
    """The ``usdface fit`` command line a user types (scanner frame, defaults otherwise)."""
    exe = pathlib.Path(sys.executable).with_name("usdface")
    return [str(exe), "fit", str(scan), "--landmarks", str(landmarks), "-o", str(output), "--frame", "scan"]


def time_command(argv) -> float:
    """Wall time (s) of one command run as a subprocess, this checkout first on the path."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t = time.perf_counter()
    subprocess.run(argv, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def measure(points, faces, truth) -> dict:
    """The one error measure of both methods: vertices in the face region to the truth (RMS, mean, max mm)."""
    return evaluate.surface_distance(points, faces, truth)


def peer_template(face, landmarks, level):
    """The peer's template: the aligned base mesh at level ``level``, limit positions.

    Returns (points (V, 3), refined level (loop.Level), landmark vertex indices, landmark positions (J, 3)).
    """
    from usdface.geometry.fitting import surface_operators

    ops = surface_operators(face, 1)
    aligned, _ = align.align_base(face, landmarks, ops.limit)
    fine = loop.subdivision_levels(aligned.faces, len(aligned.points), aligned.sharp_edges, level)[-1]
    points = loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) @ (fine.matrix @ aligned.points)
    names = [n for n in sorted(landmarks) if n in face.features]
    idx = np.array([face.features[n] for n in names])  # control vertices keep their index in every level
    return points, fine, idx, np.array([landmarks[n] for n in names])


def template_diagonal(points) -> float:
    """The template's bounding-box diagonal (mm): nricp_amberg's unit (``Trimesh.scale``)."""
    return float(np.linalg.norm(np.ptp(np.asarray(points, np.float64), axis=0)))


def peer_kwargs(config: dict, template_points) -> dict:
    """nricp_amberg's keyword arguments for ``config``: the threshold in its normalised units, mm / diagonal."""
    return {"distance_threshold": config["threshold_mm"] / template_diagonal(template_points),
            "use_faces": config["use_faces"]}


def run_peer(scan, landmarks, config: dict, face=None):
    """nricp_amberg on the cleaned scan from the aligned template; returns (points, level, seconds, kwargs)."""
    import trimesh
    from trimesh.registration import nricp_amberg

    face = face or basemesh.load_base_mesh()
    pts, fine, idx, pos = peer_template(face, landmarks, config["level"])
    kwargs = peer_kwargs(config, pts)
    template = trimesh.Trimesh(pts, fine.faces, process=False)
    target = trimesh.Trimesh(scan.points, scan.faces, process=False)
    t = time.perf_counter()
    out = nricp_amberg(template, target, source_landmarks=idx, target_positions=pos, **kwargs)
    return np.asarray(out, np.float64), fine, time.perf_counter() - t, kwargs


def peer_displaced(points, level_from: int, face, scan, directions):
    """usdface's displacement step applied to the peer's output (level ``level_from``, (V, 3)).

    The output is refined to the render level by Loop subdivision (its vertices kept where
    they are), normals are the refined mesh's limit normals, and
    :func:`usdface.fit.displace.displace_surface` runs with the fit stage's defaults.
    Returns (displaced (V', 3), faces (F', 3)).
    """
    base = loop.subdivision_levels(face.faces, len(face.points), face.sharp_edges, level_from)[-1]
    extra = RENDER_LEVEL - level_from
    faces, pts = base.faces, np.asarray(points, np.float64)
    if extra > 0:
        fine = loop.subdivision_levels(base.faces, base.n_vertices, base.sharp_edges, extra)[-1]
        faces, pts, sharp = fine.faces, fine.matrix @ pts, fine.sharp_edges
    else:
        sharp = base.sharp_edges
    normals = loop.limit_normals(faces, pts, sharp)
    defaults = stage.Params()
    displaced, _, _ = displace.displace_surface(pts, normals, faces, scan.points, scan.faces, bound=defaults.bound,
                                                smooth=defaults.smooth, lip_pairs=face.lip_pairs,
                                                scan_directions=directions)
    return displaced, faces


def compare(seed: int, repeats: int, peer: str, work: pathlib.Path) -> None:
    d = work / "subject"
    paths = subject.make_subject(d, seed=seed, noise_mm=0.2)
    truth = evaluate.load_truth(paths["truth"])
    cmd = [time_command(fit_command(paths["scan"], paths["landmarks"], d / f"cmd{i}.usda")) for i in range(repeats)]
    inproc, out = [], None
    for i in range(repeats):
        t = time.perf_counter()
        out = run_fit(paths["scan"], paths["landmarks"], d / f"geometry{i}.usda", frame="scan")
        inproc.append(time.perf_counter() - t)
    ours_d = measure(out["render_points"], out["render_faces"], truth)
    ours_l = measure(out["limit_points"], out["render_faces"], truth)
    t_cmd, t_in = statistics.median(cmd), statistics.median(inproc)
    print(f"subject seed {seed}: scan {out['metrics']['scan_points']} points (load {os.getloadavg()[0]:.2f})")
    print(f"usdface fit: command {t_cmd:.2f} s (runs {', '.join(f'{x:.2f}' for x in cmd)}), in-process {t_in:.2f} s "
          f"(fit {out['metrics']['fit_seconds']:.2f} s); RMS displaced {ours_d['rms']:.3f} mm, "
          f"limit {ours_l['rms']:.3f} mm; {out['metrics']['iterations']} iterations")
    if peer == "none":
        return
    face = basemesh.load_base_mesh()
    scan, _ = remove_fragments(read_scan(paths["scan"]))
    directions, _ = align.scan_directions(scan, lambda m: None)
    lms = read_landmarks(paths["landmarks"]).points
    configs = {"all": PEER_CONFIGS, "best": [PEER_BEST],
               "level1-5mm": [c for c in PEER_CONFIGS if c["level"] == 1 and c["threshold_mm"] == 5.0] + [PEER_BEST]}[peer]
    print("| peer configuration | threshold passed | template vertices | time | RMS fit surface | RMS displaced |")
    print("|---|---|---|---|---|---|")
    rows = []
    for config in configs:
        n = repeats if config == PEER_BEST else 1
        times, res = [], None
        for _ in range(n):
            res = run_peer(scan, lms, config, face)
            times.append(res[2])
        pts, fine, _, kwargs = res
        fit_err = measure(pts, fine.faces, truth)
        disp_err = measure(*peer_displaced(pts, config["level"], face, scan, directions), truth)
        t = statistics.median(times)
        rows.append((config, t, fit_err, disp_err))
        print(f"| level {config['level']}, use_faces={config['use_faces']}, {config['threshold_mm']:g} mm | "
              f"{kwargs['distance_threshold']:.4f} | {fine.n_vertices} | {t:.2f} s ({n} runs) | "
              f"{fit_err['rms']:.3f} mm | {disp_err['rms']:.3f} mm |", flush=True)
    best = [r for r in rows if r[0] == PEER_BEST][0]
    _, t, fit_err, disp_err = best
    print(f"ratios against the fixed best peer {PEER_BEST}: time peer/usdface command {t / t_cmd:.2f}, "
          f"in-process {t / t_in:.2f}; RMS peer/usdface displaced {disp_err['rms'] / ours_d['rms']:.2f}, "
          f"fit surface {fit_err['rms'] / ours_l['rms']:.2f}")


def sizes(seed: int, ns, work: pathlib.Path) -> None:
    for n in ns:
        # A cylindrical scan has about 0.9 n_angles * n_heights points on this subject.
        k = np.sqrt(n / 0.9 / (512 * 400))
        dn = work / f"scan{n}"
        p = subject.make_subject(dn, seed=seed, noise_mm=0.2, n_angles=int(512 * k), n_heights=int(400 * k))
        t_cmd = time_command(fit_command(p["scan"], p["landmarks"], dn / "cmd.usda"))
        t = time.perf_counter()
        o = run_fit(p["scan"], p["landmarks"], dn / "geometry.usda", frame="scan")
        total = time.perf_counter() - t
        m = o["metrics"]
        print(f"scan {m['scan_points']:8d} points: command {t_cmd:6.2f} s, in-process {total:6.2f} s "
              f"(iterations {m['fit_seconds']:.2f} s)", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--peer", choices=("best", "all", "none", "level1-5mm"), default="best")
    ap.add_argument("--sizes", type=int, nargs="*", default=[100_000, 1_000_000])
    args = ap.parse_args(argv)
    work = pathlib.Path(tempfile.mkdtemp(prefix="usdface-bench-fit-"))
    compare(args.seed, args.repeats, args.peer, work)
    sizes(args.seed, args.sizes, work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
