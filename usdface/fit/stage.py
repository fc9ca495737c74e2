"""``usdface fit``: the fit stage from files to ``geometry.usdc``.

Inputs: a scan (PLY/OBJ), landmarks (JSON), the base mesh. Steps, as in the
paper's section 3.1: initial similarity alignment from the landmarks, the
iterated least-squares fit (:mod:`usdface.fit.fitting`), subdivision of the
fitted surface to the render level, displacement onto the scan
(:mod:`usdface.fit.displace`). Output: the geometry layer (control mesh with
``FaceMeshAPI``, render mesh with ``primvars:displacement``, displaced points,
UVs, per-vertex ``fitError``, the ``displayColor`` variants; the proxy mesh and the ``lod``
variants), its provenance and metrics, and a convergence
plot beside it. Every check on the inputs happens before anything is written.
"""

from __future__ import annotations

import dataclasses
import pathlib
import time
from dataclasses import dataclass

import numpy as np

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.errors import UsdFaceError
from usdface.files import USD_SUFFIXES


def check_overlap(scan_points, landmarks: dict, scan_path, landmarks_path):
    """Raise a one-line error when the landmarks do not lie on the scan (wrong units, wrong files)."""
    lm = np.array(list(landmarks.values()), dtype=np.float64)
    scan_points = np.asarray(scan_points, np.float64)

    def nearest(points):  # a few dozen landmarks: brute force, no tree to build over the scan
        return np.array([np.sqrt(np.min(np.einsum("ij,ij->i", points - p, points - p))) for p in lm])

    lm_extent = float(np.linalg.norm(lm.max(axis=0) - lm.min(axis=0)))
    limit = max(10.0, 0.1 * lm_extent)
    # Every k-th point first: its distances bound the true ones from above, so a pass there is a pass.
    if np.median(nearest(scan_points[:: max(1, len(scan_points) // 20_000)])) <= limit:
        return
    dist = nearest(scan_points)
    if np.median(dist) <= limit:
        return
    scan_extent = float(np.linalg.norm(scan_points.max(axis=0) - scan_points.min(axis=0)))
    ratio = scan_extent / max(lm_extent, 1e-12)
    if ratio > 20 or ratio < 1 / 20:
        raise UsdFaceError(f"the scan spans {scan_extent:.4g} mm but the landmarks ({landmarks_path}) span "
                           f"{lm_extent:.4g} mm: are they in different units? (give --units, or fix the "
                           "landmarks' \"units\")", scan_path)
    raise UsdFaceError(f"the landmarks of {landmarks_path} lie {np.median(dist):.3g} mm (median) from the scan: "
                       "the scan does not overlap them", scan_path)


def align_base(face, landmarks: dict, limit, landmarks_path=None):
    """The base mesh moved by the similarity that best maps its feature limit positions to the landmarks.

    Returns the aligned FaceMesh and a dict (scale, rotation, translation, rms_mm, residuals_mm by name).
    """
    from usdface.fit.align import apply_similarity, similarity_transform

    names = [n for n in sorted(landmarks) if n in face.features]
    src = (limit @ face.points)[[face.features[n] for n in names]]
    dst = np.array([landmarks[n] for n in names])
    s, R, t = similarity_transform(src, dst)
    if not (0.25 < s < 4.0):
        raise UsdFaceError(f"aligning the base mesh to the landmarks needs a scale of {s:.3g}: the landmarks do "
                           "not look like a face in millimetres", landmarks_path)
    residuals = np.linalg.norm(apply_similarity(src, s, R, t) - dst, axis=1)
    rms = float(np.sqrt(np.mean(residuals ** 2)))
    aligned = dataclasses.replace(face, points=apply_similarity(face.points, s, R, t))
    return aligned, {"scale": s, "rotation": R, "translation": t, "rms_mm": rms,
                     "residuals_mm": dict(zip(names, residuals.tolist()))}


def check_landmark_residuals(alignment: dict, limit_mm: float, landmarks_path) -> None:
    """A one-line error naming the worst landmarks when the similarity leaves any of them more than
    ``limit_mm`` from where the base face puts it: swapped or mislabelled landmarks, not a face shape."""
    res = alignment["residuals_mm"]
    worst = sorted(res, key=res.get, reverse=True)
    if res[worst[0]] <= limit_mm:
        return
    named = ", ".join(f"{n} {res[n]:.1f} mm" for n in worst[:3])
    raise UsdFaceError(f"the landmarks do not fit a face: after the best similarity the worst are {named} off "
                       f"(limit {limit_mm:g} mm): are names swapped or points mislabelled?", landmarks_path)


def _scan_directions(scan, log):
    if scan.view_dirs is not None:
        return scan.view_dirs, "view directions"
    if scan.normals is not None:
        log("the scan has no view directions: the fit tests orientation with the scan's normals")
        return scan.normals, "scan normals"
    if scan.faces is not None and len(scan.faces):
        from usdface.geometry.query import vertex_normals

        log("the scan has no view directions or normals: the fit tests orientation with normals of its triangles")
        return vertex_normals(scan.points, scan.faces), "triangle normals"
    log("the scan has no view directions, normals or triangles: the fit cannot test orientation")
    return None, "none"


def error_colors(error, top=2.0):
    """Per-vertex colours (V, 3) for an error in mm (:func:`usdface.usd.mesh.error_colors`)."""
    from usdface.usd.mesh import error_colors as colors

    return colors(error, top)


#: The plot's series: history key, legend label, colour (RGB), dashed, on the right-hand axis.
_PLOT_SERIES = (("E_d", "E_d (mm^2)", (31, 119, 180), False, False), ("E_s", "E_s (mm^2)", (255, 127, 14), False, False),
                ("E_c", "E_c (mm^2)", (44, 160, 44), False, False), ("E", "E total", (214, 39, 40), False, False),
                ("lam", "lambda (right)", (0, 0, 0), True, True), ("mu", "mu (right)", (110, 110, 110), True, True))


def _log_range(values):
    lo, hi = np.floor(np.log10(min(values))), np.ceil(np.log10(max(values)))
    return (lo, hi) if hi > lo else (lo - 1, hi + 1)


def _dashed(draw, xy, fill, dash=6.0):
    """A polyline drawn in dashes of ``dash`` pixels (a loop over its few segments)."""
    for (x0, y0), (x1, y1) in zip(xy[:-1], xy[1:]):
        length = float(np.hypot(x1 - x0, y1 - y0))
        for a in np.arange(0.0, length, 2 * dash):
            b = min(a + dash, length)
            draw.line([(x0 + (x1 - x0) * a / length, y0 + (y1 - y0) * a / length),
                       (x0 + (x1 - x0) * b / length, y0 + (y1 - y0) * b / length)], fill=fill, width=1)


def write_convergence_plot(history, path):
    """The energy terms (left, log scale) and the weights lambda and mu (right, log scale) per iteration,
    as a 660 x 396 PNG at ``path`` (the runner's temporary file).

    Drawn with Pillow's ImageDraw and its built-in font (tens of milliseconds; matplotlib's import and
    first figure cost 1-2 s of a fit command). The same fit gives the same bytes.
    """
    from PIL import Image, ImageDraw, ImageFont

    width, height, left, right, top, bottom = 660, 396, 70, 590, 34, 340
    img = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=11)
    it = np.array([h["iteration"] + 1 for h in history], np.float64)
    x_lo, x_hi = 1.0, max(float(it.max()), 2.0)
    sx = lambda x: left + (x - x_lo) / (x_hi - x_lo) * (right - left)  # noqa: E731
    ranges = {}
    for side, keys in ((False, ("E_d", "E_s", "E_c", "E")), (True, ("lam", "mu"))):
        ranges[side] = _log_range([max(h[k], 1e-12) for h in history for k in keys])
    sy = lambda v, side: bottom - (np.log10(max(v, 1e-12)) - ranges[side][0]) / (ranges[side][1] - ranges[side][0]) * (bottom - top)  # noqa: E731,E501
    draw.rectangle([left, top, right, bottom], outline=(0, 0, 0))
    for side, x_text, anchor in ((False, left - 6, "rm"), (True, right + 6, "lm")):
        lo, hi = ranges[side]
        for e in np.arange(lo, hi + 1):
            y = sy(10.0 ** e, side)
            if not side:
                draw.line([(left, y), (right, y)], fill=(225, 225, 225))
            draw.line([(left - 4, y), (left, y)] if not side else [(right, y), (right + 4, y)], fill=(0, 0, 0))
            draw.text((x_text, y), f"1e{int(e)}", fill=(0, 0, 0), font=font, anchor=anchor)
    for x in range(1, int(x_hi) + 1, max(1, int(x_hi) // 10)):
        draw.line([(sx(x), bottom), (sx(x), bottom + 4)], fill=(0, 0, 0))
        draw.text((sx(x), bottom + 6), str(x), fill=(0, 0, 0), font=font, anchor="mt")
    draw.text(((left + right) / 2, bottom + 24), "iteration", fill=(0, 0, 0), font=font, anchor="mt")
    draw.text(((left + right) / 2, 12), "usdface fit: energy terms", fill=(0, 0, 0), font=font, anchor="mt")
    for n, (key, label, colour, dashed, side) in enumerate(_PLOT_SERIES):
        xy = [(sx(x), sy(h[key], side)) for x, h in zip(it, history)]
        if dashed:
            _dashed(draw, xy, colour)
        elif len(xy) > 1:
            draw.line(xy, fill=colour, width=2)
        ly = top + 10 + 14 * n  # the legend, top right inside the axes
        if dashed:
            _dashed(draw, [(right - 130, ly), (right - 106, ly)], colour, dash=4.0)
        else:
            draw.line([(right - 130, ly), (right - 106, ly)], fill=colour, width=2)
        draw.text((right - 100, ly), label, fill=(0, 0, 0), font=font, anchor="lm")
    img.save(path, format="PNG", optimize=False)
    return pathlib.Path(path)


#: Where the output is placed: the base mesh's head frame, or the scanner's coordinates.
FRAMES = ("head", "scan")
UNITS = ("", "mm", "cm", "dm", "m", "in")


@dataclass
class Params:
    """Parameters of the fit stage (paper section 3.1); distances in millimetres."""

    level: int = param(3, "render mesh subdivision level (level 4: 106k triangles)", min=1, max=6, soft_max=4)
    proxy_level: int | None = param(None, "subdivision level of the proxy mesh /Face/Skin/Proxy (purpose proxy; "
                                    "below --level; default 1, 0 with --level 1)", min=0, max=5)
    frame: str = param("head", "output coordinates: head (the base mesh's head frame: origin between the eyes, "
                       "Y up, looking down +Z) or scan (the scanner's)", choices=FRAMES)
    units: str = param("", "units of the scan (mm, cm, dm, m, in; default: from the file, else mm)",
                       choices=UNITS)
    bound: float = param(4.0, "largest displacement", units="mm", min=0.0, min_open=True, max=100.0)
    smooth: int = param(1, "averaging passes over the displacement against scan noise (0: raw hits)",
                        min=0, max=50)
    iterations: int = param(14, "least-squares iterations", min=1, max=200)
    d0: tuple[float, float] = param((12.0, 3.0), "rejection distance schedule START END", units="mm",
                                    min=0.0, min_open=True, max=1000.0, metavar=("START", "END"))
    lam: tuple[float, float] = param((3.0, 0.001), "smoothness weight schedule START END", flag="--lambda",
                                     min=0.0, min_open=True, max=1e6, metavar=("START", "END"))
    mu: tuple[float, float] = param((0.03, 1.0), "landmark weight schedule START END", min=0.0, min_open=True,
                                    max=1e6, metavar=("START", "END"))
    sample: int = param(50_000, "scan points the iterations use: a stratified subset of those near the face "
                        "(0: all of them)", min=0)
    project_level: int = param(2, "subdivision level the scan is projected onto", min=1, max=4)
    min_fragment: float = param(0.05, "drop scan pieces with fewer points than this fraction of the largest",
                                min=0.0, max=1.0)
    max_landmark_error: float = param(25.0, "largest landmark residual after the initial similarity before the "
                                      "landmarks are called wrong", units="mm", min=0.0, min_open=True)
    verbose: bool = param(False, "print every iteration", flag="--verbose", cli=True)

    def check(self):
        from usdface.errors import UsdFaceError

        if self.proxy_level is not None and self.proxy_level >= self.level:
            raise UsdFaceError(f"--proxy-level {self.proxy_level} is not below --level {self.level}: the proxy is a "
                               f"coarser mesh than the render mesh (use "
                               + ("0)" if self.level == 1 else f"0 to {self.level - 1})"))

    def proxy(self) -> int:
        """The proxy mesh's subdivision level: ``proxy_level``, by default 1 (0 when the render level is 1)."""
        return min(1, self.level - 1) if self.proxy_level is None else self.proxy_level

    def schedule(self):
        """The :class:`usdface.fit.fitting.Schedule` these parameters describe."""
        from usdface.fit.fitting import Schedule

        return Schedule(iterations=self.iterations, d0_start=self.d0[0], d0_end=self.d0[1], lam_start=self.lam[0],
                        lam_end=self.lam[1], mu_start=self.mu[0], mu_end=self.mu[1], level=self.project_level)


def rigid_to_head(alignment: dict) -> np.ndarray:
    """The 4x4 rigid transform (column vectors) from scan millimetres to the base mesh's head frame.

    The landmark similarity maps the base to the scan, ``x = s R b + t``; its rigid part inverted,
    ``h = R^T (x - t)``, puts the subject's origin where the base's is (between the eyes) and its
    axes along the base's (Y up, +Z forward) without resizing the subject (the scale ``s`` stays
    out: the subject keeps its own size).
    """
    R, t = alignment["rotation"], alignment["translation"]
    M = np.eye(4)
    M[:3, :3] = R.T
    M[:3, 3] = -R.T @ t
    return M


def _transform_scan(scan, landmarks: dict, directions, M: np.ndarray):
    R, t = M[:3, :3], M[:3, 3]
    moved = dataclasses.replace(scan, points=scan.points @ R.T + t,
                                normals=None if scan.normals is None else scan.normals @ R.T,
                                view_dirs=None if scan.view_dirs is None else scan.view_dirs @ R.T)
    lm = {k: (np.asarray(v, np.float64) @ R.T + t) for k, v in landmarks.items()}
    return moved, lm, None if directions is None else directions @ R.T


def run(inputs: dict, output: Output, params: Params) -> StageResult:
    """Fit the base mesh to a scan and displace it onto the scan (the geometry layer and its plot).

    Inputs: ``scan`` (PLY/OBJ), ``landmarks`` (JSON), ``base`` (the base mesh layer). Steps, as in
    the paper's section 3.1: similarity alignment from the landmarks (and, in the head frame, the
    scan moved rigidly into the base's frame), the iterated least-squares fit
    (:func:`usdface.fit.fitting.fit_surface`), subdivision to the render level, displacement
    onto the scan (:mod:`usdface.fit.displace`).
    """
    from usdface.fit.clean import remove_fragments
    from usdface.fit.displace import displace_surface
    from usdface.fit.fitting import fit_surface, stratified_subset, surface_operators
    from usdface.geometry import loop
    from usdface.geometry.query import MeshIndex, closest_points, vertex_normals
    from usdface.io.landmarks import read_landmarks, validate_landmarks
    from usdface.io.scan import read_scan
    from usdface.usd import basemesh
    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    scan_path, landmarks_path = inputs["scan"], inputs["landmarks"]
    log = output.log
    notes = []
    t_start = time.perf_counter()
    schedule = params.schedule()
    face = basemesh.load_base_mesh(inputs["base"])
    scan = read_scan(scan_path, units=params.units or None)
    scan, _ = remove_fragments(scan, params.min_fragment)
    notes += [f"{scan_path}: {note}" for note in scan.notes]
    landmarks = validate_landmarks(read_landmarks(landmarks_path), face.features.keys(), minimum=6,
                                   path=landmarks_path)
    check_overlap(scan.points, landmarks, scan_path, landmarks_path)
    directions, direction_source = _scan_directions(scan, notes.append)

    ops = surface_operators(face, schedule.level)
    aligned, alignment = align_base(face, landmarks, ops.limit, landmarks_path)
    check_landmark_residuals(alignment, params.max_landmark_error, landmarks_path)
    scan_to_head = np.eye(4)
    if params.frame == "head":
        scan_to_head = rigid_to_head(alignment)
        scan, landmarks, directions = _transform_scan(scan, landmarks, directions, scan_to_head)
        aligned, alignment = align_base(face, landmarks, ops.limit, landmarks_path)
    log(f"aligned the base mesh to {len(landmarks)} landmarks: scale {alignment['scale']:.4f}, "
        f"RMS {alignment['rms_mm']:.2f} mm")

    # Points far beyond the reach of the fit (shoulders, hair, the back of the head) are dropped once here.
    reach = 3.0 * schedule.d0_start
    X = ops.matrix @ aligned.points
    # Only points inside the surface's bounding box grown by the reach can be within reach of it.
    near = np.all((scan.points >= X.min(axis=0) - reach) & (scan.points <= X.max(axis=0) + reach), axis=1)
    near[near] = closest_points(scan.points[near], X, ops.faces)[0] < reach
    # The iterations need only an even spread of the near points: a stratified subset of them (the error
    # cost, measured on the ground-truth subjects, is in benchmarks/RESULTS.md); the displacement and the
    # error map use the whole scan.
    near_idx = np.flatnonzero(near)
    if params.sample:
        # chosen in the head frame by the points' file order: the same subset whatever the scanner's pose
        to_head = rigid_to_head(alignment) if params.frame == "scan" else np.eye(4)
        in_head = scan.points[near_idx] @ to_head[:3, :3].T + to_head[:3, 3]
        near_idx = near_idx[stratified_subset(in_head, params.sample, ids=near_idx)]
    q = scan.points[near_idx]
    dirs = None if directions is None else directions[near_idx]
    # One search structure over the scan's triangles near the face, shared by the displacement and the
    # error map (the rest of the head lies beyond the displacement's bound and the fit's reach).
    index, near_faces = None, None
    if scan.faces is not None and len(scan.faces):
        near_faces = scan.faces[near[scan.faces].any(axis=1)]
        index = MeshIndex(scan.points, near_faces)
    t_fit = time.perf_counter()
    iteration_log = log if params.verbose else (lambda msg: None)
    try:
        result = fit_surface(aligned, q, landmarks, dirs, schedule, ops, log=iteration_log)
    except UsdFaceError as exc:
        raise UsdFaceError(exc.message, scan_path) from None
    t_fit = time.perf_counter() - t_fit
    fitted = dataclasses.replace(aligned, points=result.points)

    # The render mesh: level-N limit surface, displaced along its limit normals onto the scan.
    fine = loop.subdivision_levels(fitted.faces, len(fitted.points), fitted.sharp_edges, params.level,
                                   uv=fitted.uv)[-1]
    q_fine = fine.matrix @ fitted.points
    normals = loop.limit_normals(fine.faces, q_fine, fine.sharp_edges)
    limit_points = loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) @ q_fine
    displaced, disp, valid = displace_surface(limit_points, normals, fine.faces, scan.points, near_faces,
                                              bound=params.bound, smooth=params.smooth,
                                              lip_pairs=fitted.lip_pairs, scan_directions=directions,
                                              index=index)
    if index is not None:
        fit_error = index.closest_points(limit_points)[0]
    else:
        from scipy.spatial import cKDTree

        fit_error = cKDTree(scan.points).query(limit_points)[0]

    names = sorted(landmarks)
    feature_limit = (ops.limit @ fitted.points)[[fitted.features[n] for n in names]]
    feature_err = np.linalg.norm(feature_limit - np.array([landmarks[n] for n in names]), axis=1)
    h = result.history[-1]
    metrics = {
        "iterations": len(result.history),
        "scan_points": int(len(scan.points)),
        "scan_points_near": int(near.sum()),
        "scan_points_fit": int(len(q)),
        "points_used_last": int(h["points_used"]),
        "fit_rms_mm": float(np.sqrt(h["E_d"])),
        "landmark_rms_mm": float(np.sqrt(np.mean(feature_err ** 2))),
        "landmark_max_mm": float(feature_err.max()),
        "alignment_scale": float(alignment["scale"]),
        "alignment_rms_mm": float(alignment["rms_mm"]),
        "displacement_valid_fraction": float(valid.mean()),
        "displacement_rms_mm": float(np.sqrt(np.mean(disp[valid] ** 2))) if valid.any() else 0.0,
        "displacement_max_mm": float(np.abs(disp).max()),
        "direction_source": direction_source,
        "render_vertices": int(fine.n_vertices),
        "render_faces": int(len(fine.faces)),
        "proxy_level": params.proxy(),
        "frame": params.frame,
        # Row-major 4x4, column vectors: head = M @ scan (scan in millimetres, after the units change).
        "scan_to_head": [float(x) for x in scan_to_head.ravel()],
        "scan_units_to_mm": _units_scale(params.units, scan),
    }
    stage = usdstage.new_stage()
    usdmesh.write_skin(stage, fitted, params.level, points_fine=displaced,
                       primvars={"displacement": disp, "fitError": fit_error,
                                 "displacementValid": valid.astype(np.float32)},
                       normals_fine=vertex_normals(displaced, fine.faces), display_color=error_colors(fit_error),
                       proxy_level=params.proxy())
    metrics["history"] = {f"{h['iteration']:02d}": {k: v for k, v in h.items() if k != "iteration"}
                          for h in result.history}
    write_convergence_plot(result.history, output.temp("plot"))
    log(f"fit: {metrics['iterations']} iterations, RMS {metrics['fit_rms_mm']:.3f} mm to the scan, landmarks RMS "
        f"{metrics['landmark_rms_mm']:.2f} mm; displacement valid on "
        f"{100 * metrics['displacement_valid_fraction']:.1f}% of {fine.n_vertices} vertices")
    return StageResult(layer=stage, metrics=metrics, notes=notes,
                       timings={"fit_seconds": t_fit, "stage_seconds": time.perf_counter() - t_start},
                       extra={"fitted": fitted, "render_points": displaced, "render_faces": fine.faces,
                              "limit_points": limit_points, "valid": valid, "result": result,
                              "scan_to_head": scan_to_head})


def _units_scale(units: str, scan) -> float | str:
    from usdface.io.scan import UNIT_SCALE

    if units:
        return UNIT_SCALE[units]
    return float(getattr(scan, "to_mm", 0.0)) or "from the file"


STAGE = Stage(
    name="fit", help="fit the base mesh to a range scan and displace it (the geometry layer)",
    description="Fits the generic base face mesh to a scan by iterated linear least squares (distance, "
                "smoothness and landmark terms; paper section 3.1), then displaces the subdivided surface "
                "onto the scan. Writes the geometry layer and a convergence plot beside it.",
    params=Params,
    inputs={"scan": Input("range scan (.ply or .obj)", (".ply", ".obj"), positional=True),
            "landmarks": Input("named landmarks on the scan (JSON)", (".json",)),
            "base": Input("base mesh layer (default: the shipped one)", USD_SUFFIXES,
                          default="resource:base.usda")},
    output="geometry.usdc", suffixes=USD_SUFFIXES, run=run,
    products=lambda out, params: {"plot": out.with_name(out.stem + ".convergence.png")})
