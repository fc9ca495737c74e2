"""``usdface fit``: the fit stage from files to ``geometry.usdc``.

Inputs: a scan (PLY/OBJ), landmarks (JSON), the base mesh. Steps, as in the
paper's section 3.1: initial similarity alignment from the landmarks, the
iterated least-squares fit (:mod:`usdface.geometry.fitting`), subdivision of the
fitted surface to the render level, displacement onto the scan
(:mod:`usdface.fit.displace`). Output: the geometry layer (control mesh with
``FaceMeshAPI``, render mesh with ``primvars:displacement``, displaced points,
UVs, per-vertex ``fitError``, the ``displayColor`` variants; the proxy mesh and the ``lod``
variants), its provenance and metrics, and a convergence
plot beside it. Every check on the inputs happens before anything is written.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.errors import UsdFaceError
from usdface.files import USD_SUFFIXES


#: Where the output is placed: the base mesh's head frame, or the scanner's coordinates.
FRAMES = ("head", "scan")
UNITS = ("", "mm", "cm", "dm", "m", "in")


@dataclass
class Params:
    """Parameters of the fit stage (paper section 3.1); distances in millimetres.

    >>> Params().proxy(), Params(level=1).proxy(), Params(level=4, proxy_level=2).proxy()
    (1, 0, 2)
    >>> s = Params(d0=(10.0, 2.0)).schedule()
    >>> s.iterations, s.d0_start, s.d0_end
    (14, 10.0, 2.0)
    >>> from usdface.contract import make_params
    >>> make_params(Params, {"level": 2, "proxy_level": 2})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: --proxy-level 2 is not below --level 2: ...
    """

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
        """The :class:`usdface.geometry.fitting.Schedule` these parameters describe."""
        from usdface.geometry.fitting import Schedule

        return Schedule(iterations=self.iterations, d0_start=self.d0[0], d0_end=self.d0[1], lam_start=self.lam[0],
                        lam_end=self.lam[1], mu_start=self.mu[0], mu_end=self.mu[1], level=self.project_level)


def _read_inputs(inputs: dict, params: Params, notes: list):
    """The base mesh, the scan (its small fragments dropped), the checked landmarks and the fit's directions."""
    from usdface.fit import align
    from usdface.fit.clean import remove_fragments
    from usdface.io.landmarks import read_landmarks, validate_landmarks
    from usdface.io.scan import read_scan
    from usdface.usd import basemesh

    scan_path, landmarks_path = inputs["scan"], inputs["landmarks"]
    face = basemesh.load_base_mesh(inputs["base"])
    scan = read_scan(scan_path, units=params.units or None)
    scan, _ = remove_fragments(scan, params.min_fragment)
    notes += [f"{scan_path}: {note}" for note in scan.notes]
    landmarks = validate_landmarks(read_landmarks(landmarks_path), face.features.keys(), minimum=6,
                                   path=landmarks_path)
    align.check_overlap(scan.points, landmarks, scan_path, landmarks_path)
    directions, direction_source = align.scan_directions(scan, notes.append)
    return face, scan, landmarks, directions, direction_source


def _near_points(scan, aligned, ops, alignment, schedule, params: Params):
    """The scan points the iterations use: those within reach of the aligned surface (``near``, (N,) bool over
    the scan), a stratified subset of them (``params.sample``) chosen in the head frame (``idx``)."""
    from usdface.fit import align
    from usdface.geometry.fitting import stratified_subset
    from usdface.geometry.query import closest_points

    # Points far beyond the reach of the fit (shoulders, hair, the back of the head) are dropped once here.
    reach = 3.0 * schedule.d0_start
    X = ops.matrix @ aligned.points
    # Only points inside the surface's bounding box grown by the reach can be within reach of it.
    near = np.all((scan.points >= X.min(axis=0) - reach) & (scan.points <= X.max(axis=0) + reach), axis=1)
    near[near] = closest_points(scan.points[near], X, ops.faces)[0] < reach
    # The iterations need only an even spread of the near points: a stratified subset of them (the error
    # cost, measured on the ground-truth subjects, is in benchmarks/RESULTS.md); the displacement and the
    # error map use the whole scan.
    idx = np.flatnonzero(near)
    if params.sample:
        # chosen in the head frame by the points' file order: the same subset whatever the scanner's pose
        to_head = align.rigid_to_head(alignment) if params.frame == "scan" else np.eye(4)
        in_head = scan.points[idx] @ to_head[:3, :3].T + to_head[:3, 3]
        idx = idx[stratified_subset(in_head, params.sample, ids=idx)]
    return near, idx


def _render_surface(fitted, scan, near, directions, params: Params) -> dict:
    """The render mesh: the fitted surface's level-N limit surface displaced along its limit normals onto the
    scan (:func:`usdface.fit.displace.displace_surface`), and each limit point's distance to the scan."""
    from usdface.fit.displace import displace_surface
    from usdface.geometry import loop
    from usdface.geometry.query import MeshIndex

    # One search structure over the scan's triangles near the face, shared by the displacement and the
    # error map (the rest of the head lies beyond the displacement's bound and the fit's reach).
    index, near_faces = None, None
    if scan.faces is not None and len(scan.faces):
        near_faces = scan.faces[near[scan.faces].any(axis=1)]
        index = MeshIndex(scan.points, near_faces)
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
    return {"fine": fine, "limit_points": limit_points, "displaced": displaced, "disp": disp, "valid": valid,
            "fit_error": fit_error}


def _metrics(result, fitted, ops, landmarks, alignment, scan, near, n_fit, surface, direction_source,
             scan_to_head, params: Params) -> dict:
    """The geometry layer's metrics: the fit's last iteration, the landmarks' residuals on the limit surface,
    the displacement, the render mesh's size, the frame and the units."""
    names = sorted(landmarks)
    feature_limit = (ops.limit @ fitted.points)[[fitted.features[n] for n in names]]
    feature_err = np.linalg.norm(feature_limit - np.array([landmarks[n] for n in names]), axis=1)
    h = result.history[-1]
    disp, valid, fine = surface["disp"], surface["valid"], surface["fine"]
    return {
        "iterations": len(result.history),
        "scan_points": int(len(scan.points)),
        "scan_points_near": int(near.sum()),
        "scan_points_fit": int(n_fit),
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


def run(inputs: dict, output: Output, params: Params) -> StageResult:
    """Fit the base mesh to a scan and displace it onto the scan (the geometry layer and its plot).

    Inputs: ``scan`` (PLY/OBJ), ``landmarks`` (JSON), ``base`` (the base mesh layer). Steps, as in
    the paper's section 3.1: similarity alignment from the landmarks (and, in the head frame, the
    scan moved rigidly into the base's frame), the iterated least-squares fit
    (:func:`usdface.geometry.fitting.fit_surface`), subdivision to the render level, displacement
    onto the scan (:mod:`usdface.fit.displace`).
    """
    from usdface.fit import align
    from usdface.geometry.fitting import fit_surface, surface_operators
    from usdface.fit.plot import write_convergence_plot
    from usdface.geometry.query import vertex_normals
    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    scan_path, landmarks_path = inputs["scan"], inputs["landmarks"]
    log = output.log
    notes = []
    t_start = time.perf_counter()
    schedule = params.schedule()
    face, scan, landmarks, directions, direction_source = _read_inputs(inputs, params, notes)
    ops = surface_operators(face, schedule.level)
    aligned, alignment = align.align_base(face, landmarks, ops.limit, landmarks_path)
    align.check_landmark_residuals(alignment, params.max_landmark_error, landmarks_path)
    scan_to_head = np.eye(4)
    if params.frame == "head":
        scan_to_head = align.rigid_to_head(alignment)
        scan, landmarks, directions = align.transform_scan(scan, landmarks, directions, scan_to_head)
        aligned, alignment = align.align_base(face, landmarks, ops.limit, landmarks_path)
    log(f"aligned the base mesh to {len(landmarks)} landmarks: scale {alignment['scale']:.4f}, "
        f"RMS {alignment['rms_mm']:.2f} mm")
    near, near_idx = _near_points(scan, aligned, ops, alignment, schedule, params)
    t_fit = time.perf_counter()
    try:
        result = fit_surface(aligned, scan.points[near_idx], landmarks,
                             None if directions is None else directions[near_idx], schedule, ops,
                             log=log if params.verbose else (lambda msg: None))
    except UsdFaceError as exc:
        raise UsdFaceError(exc.message, scan_path) from None
    t_fit = time.perf_counter() - t_fit
    fitted = dataclasses.replace(aligned, points=result.points)
    surface = _render_surface(fitted, scan, near, directions, params)
    fine, displaced, fit_error = surface["fine"], surface["displaced"], surface["fit_error"]
    metrics = _metrics(result, fitted, ops, landmarks, alignment, scan, near, len(near_idx), surface,
                       direction_source, scan_to_head, params)
    stage = usdstage.new_stage()
    usdmesh.write_skin(stage, fitted, params.level, points_fine=displaced,
                       primvars={"displacement": surface["disp"], "fitError": fit_error,
                                 "displacementValid": surface["valid"].astype(np.float32)},
                       normals_fine=vertex_normals(displaced, fine.faces),
                       display_color=usdmesh.error_colors(fit_error), proxy_level=params.proxy())
    metrics["history"] = {f"{h['iteration']:02d}": {k: v for k, v in h.items() if k != "iteration"}
                          for h in result.history}
    write_convergence_plot(result.history, output.temp("plot"))
    log(f"fit: {metrics['iterations']} iterations, RMS {metrics['fit_rms_mm']:.3f} mm to the scan, landmarks RMS "
        f"{metrics['landmark_rms_mm']:.2f} mm; displacement valid on "
        f"{100 * metrics['displacement_valid_fraction']:.1f}% of {fine.n_vertices} vertices")
    return StageResult(layer=stage, metrics=metrics, notes=notes,
                       timings={"fit_seconds": t_fit, "stage_seconds": time.perf_counter() - t_start},
                       extra={"fitted": fitted, "render_points": displaced, "render_faces": fine.faces,
                              "limit_points": surface["limit_points"], "valid": surface["valid"],
                              "result": result, "scan_to_head": scan_to_head})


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
