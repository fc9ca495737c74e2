"""``usdface motion``: the skin's time-sampled points (``motion.usdc``).

The one owner of the skin's animated points. Two ways in:

- lids only (``usdface motion eyes.usdc --gaze gaze.usdc``): the gaze layer's lid angles turn the eyes
  layer's stitched skin by its lid weights (paper section 4.2, :mod:`usdface.motion.lids`);
- markers (``usdface motion MARKERS --face REST --map map.json [--gaze gaze.usdc]``): the markers,
  stabilised (the rigid head motion goes to the ``head.usda`` product), drive the rest face through
  the raised-cosine weights and the clamped inverse (section 4.1), the gaze layer's lids turned after.

The rest face's proxy (``/Face/Skin/Proxy``) moves too: the same controls, its weights evaluated at its own rest
points (side tags, taper and lid weights from the nearest skin vertex). Either way the points, their recomputed
normals and the extent of both meshes are written per frame through
:func:`usdface.usd.motion.build_motion`: inline up to ``--max-frames`` frames, else as value clips
(``motion.clips/clip_NNNN.usdc``, products registered at run time), streamed chunk by chunk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.files import USD_SUFFIXES

MARKER_SUFFIXES = (".c3d", ".trc", ".csv")
SIDES = (("left", "Left"), ("right", "Right"))
#: Frames held in memory at once while the samples are computed.
CHUNK = 64
#: Mapped features the similarity to the face needs at least (issue 11).
MIN_MAPPED = 6


@dataclass
class MotionParams:
    """Parameters of the skin motion."""

    frames: str = param("", "frame range A:B (in the gaze take's time codes; default: the whole take)",
                        metavar="A:B")
    gap: float = param(0.2, "largest tear-film gap kept between a moving lid and the eyeball", units="mm",
                       min=0.0, max=2.0)
    max_frames: int = param(600, "most frames written inline; a longer take goes to value clips of this many "
                            "frames (motion.clips/)", min=1, max=1_000_000, soft_max=5000)
    rest_frame: int = param(-1, "the markers' rest frame (-1: the map's, else the first)", min=-1, max=10_000_000)
    # r = 30 mm by benchmarks/motion_eval.py (RESULTS.md "motion_eval.py"; seed 7, 150 markers, clamp 1.5):
    # vertex RMS 0.647 mm (25: 0.650, 20: 0.665, 40: 0.654, 15: 0.715) with the fewest flips (45 vs 65 at
    # 25, 138 at 20, 2478 at 15); the error is flat from 25 to 40, the flips rise on either side.
    radius: float = param(30.0, "radius r of a marker's raised-cosine weights", units="mm", min=0.0,
                          min_open=True, max=500.0)
    clamp: float = param(1.5, "largest singular value M of the clamped inverse of A", min=0.0, min_open=True,
                         max=1e6)
    max_distance: float = param(10.0, "largest distance of a rest marker from the face", units="mm", min=0.0,
                                min_open=True, max=1000.0)
    units: str = param("", "units of a CSV markers file that does not say (mm, cm, m)",
                       choices=("", "mm", "cm", "m"))

    def range(self):
        """(first, last) time codes asked for, or None for the whole take; checked."""
        from usdface.contract import parse_range

        if not self.frames:
            return None
        a, b, _ = parse_range(self.frames)
        return a, b

    def check(self):
        self.range()


def _read_lids(stage, face, source):
    """The eyes layer's lid weights (``lidUpper``, ``lidLower``: name -> (V,)) on the rest ``face`` and its eyes'
    poses (side -> :func:`usdface.usd.eyes.read_eyeball`)."""
    from usdface.usd import eyes as usdeyes
    from usdface.usd import stage as usdstage

    weights = {name: face.vertex_map(name, source, "give the eyes stage's layer") for name in ("lidUpper", "lidLower")}
    poses = {side: usdeyes.read_eyeball(stage, f"{usdstage.EYES}/{name}", source) for side, name in SIDES}
    return weights, poses


def _read_lid_angles(gaze_path):
    """The gaze layer's lid angles ((side, "Upper"/"Lower") -> (times (T,), degrees (T,))) and its rate."""
    from pxr import Sdf

    from usdface.errors import UsdFaceError
    from usdface.usd import stage as usdstage
    from usdface.usd.reading import open_layer

    layer, _ = open_layer(gaze_path)  # crate layout and every value checked before they are used
    angles, first_times = {}, None
    for side, name in SIDES:
        for which in ("Upper", "Lower"):
            path = Sdf.Path(f"{usdstage.EYES}/{name}.usdface:lid{which}")
            times = np.array(layer.ListTimeSamplesForPath(path), np.float64)
            if not len(times):
                raise UsdFaceError(f"has no time samples of {path}: give the gaze stage's layer", gaze_path)
            values = np.array([layer.QueryTimeSample(path, t) for t in times], dtype=np.float64)
            if values.shape != times.shape or not np.isfinite(values).all():
                raise UsdFaceError(f"{path} must hold one finite angle per time sample", gaze_path)
            if first_times is None:
                first_times = times
            elif not np.array_equal(times, first_times):
                raise UsdFaceError(f"{path} is sampled at other times than the other lids", gaze_path)
            angles[(side, which)] = (times, values)
    fps = (layer.timeCodesPerSecond if layer.HasTimeCodesPerSecond() else
           layer.framesPerSecond if layer.HasFramesPerSecond() else 24.0)
    return angles, float(fps)


def _read_rest(path, hint: str, structure: bool = False):
    """The rest face of ``path`` (:class:`usdface.usd.restface.RestFace`, its skin stitched; with its features
    and lip pairs when ``structure``) and its stage."""
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(path)  # held: the eyeballs are read from it too
    return restface.read_rest_face(stage, path, stitched=True, structure=structure, hint=hint), stage


def _lid_vertices(points, weights, poses):
    """Per eye, the indices of the lid vertices it turns (weighted, and nearer to it than to the other eye)."""
    moving = {}
    sel = (weights["lidUpper"] > 0) | (weights["lidLower"] > 0)
    for side, _ in SIDES:
        other = poses["right" if side == "left" else "left"]["center"]
        near = np.linalg.norm(points - poses[side]["center"], axis=1) < np.linalg.norm(points - other, axis=1)
        moving[side] = np.flatnonzero(sel & near)
    return moving


def _turn_lids(frames, base, weights, poses, moving, angles, sel, gap, lowest):
    """Turn the lid vertices of ``frames`` (f, V, 3) in place by the gaze layer's lid angles at ``sel`` (a slice of
    the gaze take's samples); ``base`` is what the lids turn from: the rest points (V, 3) or the frames
    deformed by the markers (f, V, 3). Updates ``lowest`` (per eye: the least clearance from the eyeball)."""
    from usdface.motion.lids import rotate_lids

    for side, _ in SIDES:
        idx = moving[side]
        pose = poses[side]
        d_up = angles[(side, "Upper")][1][sel] - pose["lid_rest"][0]
        d_lo = angles[(side, "Lower")][1][sel] - pose["lid_rest"][1]
        src = base[idx] if base.ndim == 2 else base[:, idx]
        frames[:, idx] = rotate_lids(src, weights["lidUpper"][idx], weights["lidLower"][idx], pose["center"],
                                     pose["rotation"], d_up, d_lo, pose["eyeball"], gap)
        lowest[side] = min(lowest[side], float(_eyeball_clearance(frames[:, idx], pose).min()))


def _proxy_of(face):
    """The rest ``face``'s proxy mesh (``/Face/Skin/Proxy``) as ``points`` (P, 3), ``faces`` (T, 3) and
    ``nearest`` (P,): each proxy vertex's nearest vertex of the stitched skin, through which the proxy takes
    the skin's per-vertex maps (side tags, taper, lid weights; a proxy vertex the stitch kept is the same point
    as its skin vertex, so it gets exactly the skin's values); None without a proxy."""
    from scipy.spatial import cKDTree

    if face.proxy is None:
        return None
    return {"points": face.proxy.points, "faces": face.proxy.faces,
            "nearest": cKDTree(face.points).query(face.proxy.points)[1]}


def _proxy_lids(proxy, weights, poses):
    """The proxy's lid weights (the nearest skin vertex's) and, per eye, the lid vertices they move."""
    w = {k: v[proxy["nearest"]] for k, v in weights.items()}
    return w, _lid_vertices(proxy["points"], w, poses)


def _with_normals(frames, faces):
    """``(frames, normals)`` float32 (f, V, 3): the area-weighted vertex normals recomputed on every frame (the
    rest normals must not shade a deformed face), as one bincount over the chunk's frames."""
    from usdface.geometry.query import vertex_normals

    T, V = frames.shape[:2]
    normals = vertex_normals(frames.reshape(-1, 3), (faces[None] + (np.arange(T) * V)[:, None, None]).reshape(-1, 3))
    return frames.astype(np.float32), normals.reshape(T, V, 3).astype(np.float32)


def _write(output: Output, times, fps, chunks, params: MotionParams, meshes=None):
    """The motion layer through :func:`usdface.usd.motion.build_motion`: inline up to ``--max-frames`` frames, else
    value clips of that many frames, each a product registered at run time; ``meshes`` the animated prims (default
    the render mesh; with the proxy, each chunk holds both meshes' (points, normals))."""
    from usdface.usd import motion as usdmotion

    def place(name, final):
        output.add_product(name, final)
        return output.temp(name)

    from pxr import Tf

    from usdface.errors import UsdFaceError

    try:
        layer, files = usdmotion.build_motion(output.path, times, chunks, fps, clip_frames=params.max_frames,
                                              place=place, **({"meshes": meshes} if meshes else {}))
    except (OSError, Tf.ErrorException) as exc:  # a full disk, a folder not writable: one line, not a traceback
        msg = getattr(exc, "strerror", None) or str(exc).strip().splitlines()[-1][:200]
        raise UsdFaceError(f"cannot write the motion layer's files ({msg})", output.path) from None
    return layer, sum(1 for k in files if k.startswith("clip_"))


def _meshes(proxy):
    """The animated prims: the render mesh, and the proxy when the rest face has one."""
    from usdface.usd import stage as usdstage

    return None if proxy is None else (usdstage.RENDER, usdstage.PROXY)


def _keep(times, params: MotionParams, source, notes: list):
    """Which of the take's ``times`` the --frames range keeps; a range reaching past the take is cut to it,
    with a note (``0:3`` of a take that starts at 1 means its first frames; ``0:99999`` all of it)."""
    from usdface.errors import UsdFaceError

    shown = params.frames if len(params.frames) <= 40 else params.frames[:37] + "..."
    span = params.range()
    keep = np.ones(len(times), bool) if span is None else (times >= span[0]) & (times <= span[1])
    if not keep.any():
        raise UsdFaceError(f"--frames {shown!r} holds none of the take's frames ({times[0]:g}:{times[-1]:g})", source)
    slack = 0.5 * float(np.median(np.diff(times))) if len(times) > 1 else 1e-6
    if span is not None and (span[0] < times[0] - slack or span[1] > times[-1] + slack):
        kept = times[keep]
        notes.append(f"--frames {shown} reaches beyond the take ({times[0]:g}:{times[-1]:g}): wrote its frames "
                     f"{kept[0]:g}:{kept[-1]:g}")
    return keep


def _run(inputs: dict, output: Output, params: MotionParams) -> StageResult:
    from usdface.errors import UsdFaceError

    markers = inputs.get("markers")
    eyes = inputs.get("eyes")
    if eyes is not None and eyes.suffix.lower() in MARKER_SUFFIXES:
        if markers is not None:
            raise UsdFaceError("give the markers once (positionally or with --markers)", eyes)
        markers, eyes = eyes, None
    if markers is not None:
        if eyes is not None:
            raise UsdFaceError("with markers, give the rest face with --face, not an eyes layer", eyes)
        return _run_markers(inputs, markers, output, params)
    if eyes is None or inputs.get("gaze") is None:
        raise UsdFaceError("give the eyes layer and --gaze (lids only), or a markers file with --face and --map")
    return _run_lids(inputs, output, params)


def _run_lids(inputs: dict, output: Output, params: MotionParams) -> StageResult:
    """The gaze layer's lid angles on the rest skin (no markers)."""
    face, stage = _read_rest(inputs["eyes"], "give the eyes stage's layer")
    points, faces = face.points, face.faces
    weights, poses = _read_lids(stage, face, inputs["eyes"])
    angles, fps = _read_lid_angles(inputs["gaze"])
    times = angles[("left", "Upper")][0]
    notes: list[str] = []
    keep = _keep(times, params, inputs["gaze"], notes)
    first = int(np.flatnonzero(keep)[0])
    times = times[keep]
    moving = _lid_vertices(points, weights, poses)
    lowest = {side: np.inf for side, _ in SIDES}
    proxy = _proxy_of(face)
    if proxy is not None:
        p_weights, p_moving = _proxy_lids(proxy, weights, poses)
        p_lowest = dict(lowest)

    def chunks():
        for start in range(0, len(times), CHUNK):
            f = min(CHUNK, len(times) - start)
            sel = slice(first + start, first + start + f)
            frames = np.broadcast_to(points, (f,) + points.shape).copy()
            _turn_lids(frames, points, weights, poses, moving, angles, sel, params.gap, lowest)
            if proxy is None:
                yield _with_normals(frames, faces)
                continue
            pts = proxy["points"]
            p_frames = np.broadcast_to(pts, (f,) + pts.shape).copy()
            _turn_lids(p_frames, pts, p_weights, poses, p_moving, angles, sel, params.gap, p_lowest)
            yield _with_normals(frames, faces), _with_normals(p_frames, proxy["faces"])

    layer, n_clips = _write(output, times, fps, chunks(), params, _meshes(proxy))
    metrics = {"frames": int(len(times)), "fps": fps, "skin_vertices": int(len(points)),
               "lid_vertices": int(sum(len(v) for v in moving.values())),
               "lowest_lid_clearance_mm": float(min(lowest.values())), "clips": n_clips,
               "proxy_vertices": 0 if proxy is None else int(len(proxy["points"]))}
    output.log(f"motion: lids of {metrics['lid_vertices']} vertices over {len(times)} frames"
               + (f" ({n_clips} value clips)" if n_clips else "") + "; lowest clearance "
               f"from the eyeballs {metrics['lowest_lid_clearance_mm']:.3f} mm")
    return StageResult(layer=layer, metrics=metrics, notes=notes)


def _run_markers(inputs: dict, markers, output: Output, params: MotionParams) -> StageResult:
    """Markers drive the rest face (paper section 4.1), the gaze layer's lids composed after.

    Every check runs before the first frame is deformed: the take and the map (:func:`usdface.io.markers.
    check_map`), the rest face, the similarity from the mapped features, each marker's distance from the face
    and the stabilisation of every frame (one pass over the take: (F, K, 3) is small)."""
    from scipy.spatial import cKDTree

    notes = []

    from usdface.errors import UsdFaceError
    from usdface.io.markers import check_map, read_marker_map, read_markers
    from usdface.motion import deform, register

    if inputs.get("face") is None or inputs.get("map") is None:
        raise UsdFaceError("a markers file needs the rest face (--face) and the marker map (--map)", markers)
    mmap = read_marker_map(inputs["map"])
    take = read_markers(markers, units=params.units or mmap.units or None)
    if take.n_frames < 1 or not take.names:
        raise UsdFaceError(f"holds no marker positions ({len(take.names)} markers, {take.n_frames} frames)", markers)
    check_map(mmap, take)
    index = {n: i for i, n in enumerate(take.names)}
    rest, rest_stage = _read_rest(inputs["face"], "give the rest face (the eyes stage's layer, or the geometry "
                                                  "and eyes layers composed)", structure=True)
    taper = rest.vertex_map("taper", inputs["face"], "give the eyes stage's layer")
    points, faces = rest.points, rest.faces
    times = take.first_frame + np.arange(take.n_frames, dtype=np.float64)
    keep = _keep(times, params, markers, notes)
    rest_frame = params.rest_frame if params.rest_frame >= 0 else (mmap.rest_frame or 0)
    if rest_frame >= take.n_frames:
        raise UsdFaceError(f"--rest-frame {rest_frame}: the take has {take.n_frames} frames", markers)
    stab = [index[n] for n in mmap.stabilise]
    skip = set(mmap.ignore) | set(mmap.stabilise)  # stabilisers only stabilise: they sit on rigid parts
    used = [i for i, n in enumerate(take.names) if n not in skip]
    if take.present is not None:
        never = [i for i in used if take.present[i] == 0]
        if never:
            raise UsdFaceError(f"marker {take.names[never[0]]!r} is missing in every frame ({len(never)} such "
                               "markers): list them under \"ignore\" in the map", markers)
    rest_markers = _frame(take, rest_frame)  # (M, 3) mm
    gone = [i for i in used + stab if not np.isfinite(rest_markers[i]).all()]
    if gone:
        # a real take often misses a marker in the rest frame: take it from the nearest frame that has it,
        # carried into the rest frame by the rigid motion of the stabilisers the two frames share
        rest_markers, filled = _fill_rest(take, rest_frame, rest_markers, gone, stab)
        lost = [i for i in gone if i not in filled]
        if lost:
            raise UsdFaceError(f"marker {take.names[lost[0]]!r} is missing in the rest frame {rest_frame} and no "
                               f"frame shows it with 3 stabilising markers in common ({len(lost)} such markers): "
                               f"choose another --rest-frame", markers)
        notes.append(f"{len(filled)} marker(s) missing in the rest frame {rest_frame} taken from the nearest frame "
                     f"showing them: " + ", ".join(f"{take.names[i]} (frame {k})" for i, k in list(filled.items())[:6]))
    # similarity markers -> face from the mapped features, then each marker onto the surface: its sample point
    unknown = sorted(set(mmap.features) - set(rest.features))
    if unknown:  # a typo, or a map for another face: the marker would be aligned to nothing
        names = ", ".join(n[:30] for n in unknown[:4])
        known = ", ".join(sorted(rest.features)[:8])
        raise UsdFaceError(f"the map names the feature{'s' if len(unknown) > 1 else ''} {names}, which the face "
                           f"does not have (its features: {known} ...)", inputs["map"])
    mapped = [(index[m], rest.features[f]) for f, m in mmap.features.items() if f in rest.features]
    if len(mapped) < MIN_MAPPED:
        lacking = sorted(set(mmap.features) - set(rest.features))
        raise UsdFaceError(f"{len(mapped)} of the map's features are on the rest face (at least {MIN_MAPPED} are "
                           f"needed; the face lacks {', '.join(lacking[:4])})", inputs["map"])
    m_idx = np.array([i for i, _ in mapped])
    spread = np.linalg.svd(rest_markers[m_idx] - rest_markers[m_idx].mean(axis=0), compute_uv=False)
    if not (spread[0] > 1e-3 and spread[1] > 1e-3 * spread[0]):  # the similarity needs a plane of markers
        shape = "at one point" if spread[0] <= 1e-3 else "on one line"
        raise UsdFaceError(f"the {len(mapped)} mapped markers are {shape} at the rest frame {rest_frame}: the face "
                           f"cannot be aligned to them (a broken take, or --rest-frame a frame before the capture "
                           f"started)", markers)
    s, R, t = register.align_to_face(rest_markers, (m_idx, points[[v for _, v in mapped]]))
    aligned = s * rest_markers[used] @ R.T + t
    feature_rms = float(np.sqrt(np.mean(np.sum((s * rest_markers[m_idx] @ R.T + t
                                                 - points[[v for _, v in mapped]]) ** 2, axis=1))))
    samples, dist, tri, bary = register.project_to_surface(aligned, points, faces)
    corners = faces[tri]  # (S, 3): p_j's rest triangle, its barycentrics carry it to every frame
    far = np.flatnonzero(dist > params.max_distance)
    if len(far):
        worst = far[np.argmax(dist[far])]
        raise UsdFaceError(f"marker {take.names[used[worst]]!r} is {dist[worst]:.1f} mm off the face at the rest "
                           f"frame (more than --max-distance {params.max_distance:g} mm; {len(far)} such)", markers)
    # the rigid head motion of every frame, before anything is written (a frame without 3 stabilisers fails here)
    kept = np.flatnonzero(keep)
    stab_pos = np.concatenate([pos[:, stab] for _, pos in take.chunks(512)])[kept]
    try:
        heads, rms, n_used = register.stabilise(stab_pos, rest_markers[stab], return_used=True, source=markers)
    except UsdFaceError as e:  # name the take's own frame number, not the index among the kept frames
        if hasattr(e, "shape"):  # markers collapsed to a point or a line
            raise UsdFaceError(f"frame {int(times[kept[e.frame]])}'s stabilising markers are {e.shape} ({e.count} "
                               f"such frames): the head's rotation there is unknown", markers) from None
        few = np.flatnonzero(np.isfinite(stab_pos).all(axis=2).sum(axis=1) < 3)
        raise UsdFaceError(f"frame {int(times[kept[few[0]]]) if len(few) else '?'} has fewer than 3 of the "
                           f"{len(stab)} stabilising markers ({len(few)} such frames)", markers) from e
    # the side rule (geodesic on the mesh) and the weights of section 4.1
    side_v = deform.side_tags(points, rest.features, rest.lip_pairs, faces=faces, strength=True)
    nearest = cKDTree(points).query(samples)[1]
    side_s = (side_v[0][nearest], side_v[1][nearest])
    W = deform.control_weights(points, samples, params.radius, side_v, side_s, taper)
    A = deform.sample_matrix(samples, params.radius, side_s)
    Ainv = deform.clamped_inverse(A, params.clamp)
    deformer = deform.Deformer(W, Ainv, A=A, M=params.clamp)
    # the proxy: the same controls q_t = A^-1 p_t, the weights evaluated at its own rest points (side tags and
    # taper taken from the nearest skin vertex, so a vertex both meshes share moves alike in both)
    proxy = _proxy_of(rest)
    if proxy is not None:
        nn = proxy["nearest"]
        W_p = deform.control_weights(proxy["points"], samples, params.radius, (side_v[0][nn], side_v[1][nn]),
                                     side_s, taper[nn])
        proxy["deformer"] = deform.Deformer(W_p, Ainv, A=A, M=params.clamp)
    lids = None
    if inputs.get("gaze") is not None:
        weights, poses = _read_lids(rest_stage, rest, inputs["face"])
        angles, gaze_fps = _read_lid_angles(inputs["gaze"])
        # the gaze take's lids at the markers' times (seconds: the two takes' rates may differ)
        at = times[kept] / take.rate * gaze_fps
        g_first, g_last = (float(v) for v in next(iter(angles.values()))[0][[0, -1]])
        outside = (at < g_first - 1e-6) | (at > g_last + 1e-6)
        if outside.any():
            notes.append(f"{int(outside.sum())} of {len(at)} marker frames lie outside the gaze take "
                         f"({g_first / gaze_fps:g}-{g_last / gaze_fps:g} s): the lids hold its first or last "
                         f"angles there")
        angles = {k: (at, np.interp(at, g_t, g_v)) for k, (g_t, g_v) in angles.items()}
        lids = (weights, poses, angles, _lid_vertices(points, weights, poses), {side: np.inf for side, _ in SIDES})
        if proxy is not None:
            proxy["lids"] = (*_proxy_lids(proxy, weights, poses), {side: np.inf for side, _ in SIDES})
    inv = np.linalg.inv(heads)
    marker_res = [0.0, 0, 0.0, 0]  # sum of squares, count, max, gaps of |surface - marker| over the take

    def chunks():
        done = 0
        for start, pos in take.chunks(CHUNK):
            lo, hi = np.searchsorted(kept, [start, start + len(pos)])  # kept is sorted
            if lo == hi:
                continue
            sel = slice(lo, hi)
            pos = np.asarray(pos[kept[sel] - start][:, used], np.float64)
            h = inv[done:done + len(pos)]
            local = np.einsum("fij,fmj->fmi", h[:, :3, :3], pos) + h[:, None, :3, 3]
            disp = s * (local - rest_markers[used]) @ R.T  # the samples' displacements in the face's frame
            frames = points[None] + deformer.displace(disp.astype(np.float32))
            # how far the deformed surface passes from each observed marker (NaN in gaps)
            at = np.einsum("sk,fskj->fsj", bary, frames[:, corners])
            r = np.linalg.norm(at - (samples[None] + disp), axis=2)
            ok = np.isfinite(r)
            # running figures, not the (F, S) residuals: a long take's memory stays bounded
            marker_res[0] += float((r[ok] ** 2).sum())
            marker_res[1] += int(ok.sum())
            marker_res[2] = max(marker_res[2], float(r[ok].max(initial=0.0)))
            marker_res[3] += int((~ok).sum())
            sel = slice(done, done + len(pos))
            if lids is not None:
                w, poses, angles, moving, lowest = lids
                _turn_lids(frames, frames.copy(), w, poses, moving, angles, sel, params.gap, lowest)
            done += len(pos)
            if proxy is None:
                yield _with_normals(frames, faces)
                continue
            p_frames = proxy["points"][None] + proxy["deformer"].displace(disp.astype(np.float32))
            if lids is not None:
                p_w, p_moving, p_lowest = proxy["lids"]
                _turn_lids(p_frames, p_frames.copy(), p_w, lids[1], p_moving, lids[2], sel, params.gap, p_lowest)
            yield _with_normals(frames, faces), _with_normals(p_frames, proxy["faces"])

    layer, n_clips = _write(output, times[keep], take.rate, chunks(), params, _meshes(proxy))
    _write_head(output, times[keep], heads, s, R, t, rms, n_used, take.rate)
    metrics = {"frames": int(keep.sum()), "fps": float(take.rate), "skin_vertices": int(len(points)),
               "markers": len(used), "stabilisers": len(stab), "clips": n_clips, "scale": float(s),
               "feature_rms_mm": feature_rms, "projection_max_mm": float(dist.max()),
               "projection_mean_mm": float(dist.mean()),
               "projection_mm": {take.names[i]: round(float(d), 3) for i, d in zip(used, dist)},
               "stabilise_rms_max_mm": float(np.max(rms)), "stabilisers_used_min": int(n_used.min()),
               "gaps": marker_res[3], "clamp": float(params.clamp),
               "marker_residual_rms_mm": float(np.sqrt(marker_res[0] / max(marker_res[1], 1))),
               "marker_residual_max_mm": marker_res[2],
               "proxy_vertices": 0 if proxy is None else int(len(proxy["points"]))}
    if lids is not None:
        metrics["lowest_lid_clearance_mm"] = float(min(lids[4].values()))
    output.log(f"motion: {len(used)} markers drove {len(points)} vertices over {metrics['frames']} frames"
               + (f" ({n_clips} value clips)" if n_clips else "")
               + f"; projection <= {metrics['projection_max_mm']:.2f} mm, stabilising RMS <= "
               f"{metrics['stabilise_rms_max_mm']:.2f} mm, markers reproduced to "
               f"{metrics['marker_residual_rms_mm']:.3f} mm RMS (M = {params.clamp:g})")
    return StageResult(layer=layer, metrics=metrics, notes=notes)


def _fill_rest(take, rest_frame, rest_markers, gone, stab):
    """Rest positions of markers missing in the rest frame: each from the nearest frame where it and at least
    3 stabilising markers also present in the rest frame are seen, moved by the rigid transform (Kabsch)
    from that frame's stabilisers to the rest frame's. Returns (positions (M, 3), {marker: frame used})."""
    from usdface.motion import register

    out = np.array(rest_markers, np.float64)
    rest_stab = [j for j in stab if np.isfinite(out[j]).all() and j not in gone]
    best = {i: (np.inf, None, None) for i in gone}  # marker -> (distance in frames, frame, its position there)
    if len(rest_stab) < 3:
        return out, {}
    for start, pos in take.chunks(CHUNK):  # one pass over the take
        frames = start + np.arange(len(pos))
        stab_ok = np.isfinite(pos[:, rest_stab]).all(axis=2).sum(axis=1) >= 3
        for i in gone:
            ok = np.flatnonzero(stab_ok & np.isfinite(pos[:, i]).all(axis=1))
            if not len(ok):
                continue
            k = ok[np.argmin(np.abs(frames[ok] - rest_frame))]
            if abs(frames[k] - rest_frame) < best[i][0]:
                best[i] = (abs(frames[k] - rest_frame), int(frames[k]), (pos[k, i].astype(np.float64),
                                                                         pos[k, rest_stab].astype(np.float64)))
    filled = {}
    for i, (_, k, found) in best.items():
        if k is None:
            continue
        x, there = found
        head, _ = register.stabilise(there[None], out[rest_stab])  # rest -> frame k
        inv = np.linalg.inv(head[0])
        out[i] = inv[:3, :3] @ x + inv[:3, 3]
        filled[i] = k
    return out, filled


def _frame(take, index):
    """One frame's marker positions (M, 3) from a streamed take."""
    for start, pos in take.chunks(CHUNK):
        if start <= index < start + len(pos):
            return np.asarray(pos[index - start], np.float64)
    raise IndexError(index)


def _write_head(output: Output, times, heads, s, R, t, rms, n_used, rate):
    """The stabilised head motion as the head-motion layer product (``<output stem>.head.usda`` beside the
    output: not the capture stage's ``head.usda``), in the face's frame: the marker-space rigid motion T_f
    (rest frame -> frame f) conjugated by the similarity S(m) = s R m + t, S T_f S^-1 (rotation R R_f R^T,
    translation s R t_f + t - R R_f R^T t), so ``/Face`` is at the identity in the rest frame. Quality: the
    stabilising markers kept per frame, the rigid fit's RMS (mm), nothing interpolated."""
    from usdface.usd import capture as usdcapture
    from usdface.usd import stage as usdstage

    H = np.array(heads, np.float64)
    out = np.tile(np.eye(4), (len(H), 1, 1))
    out[:, :3, :3] = R @ H[:, :3, :3] @ R.T
    out[:, :3, 3] = s * H[:, :3, 3] @ R.T + t - np.einsum("fij,j->fi", out[:, :3, :3], t)
    stage = usdstage.new_stage()
    usdcapture.write_head_motion(stage, times, out, {"markers": np.asarray(n_used, np.int64),
                                                     "rms_mm": np.asarray(rms, np.float64),
                                                     "interpolated": np.zeros(len(H), bool)}, rate,
                                 source="stabilise")
    final = output.add_product("head", output.path.with_name(f"{output.path.stem}.head.usda"))
    usdstage.export_layer(stage, output.temp("head"), final)


def _eyeball_clearance(frames, pose):
    """Signed distance (T, N) of moved vertices to the eyeball (globe and corneal cap union)."""
    from usdface.geometry.query import eyeball_distance_local

    return eyeball_distance_local((frames - pose["center"]) @ pose["rotation"], *pose["eyeball"])


STAGE = Stage(
    name="motion", help="the skin's time-sampled points: motion-capture markers (and/or the gaze layer's lids) "
                        "on the stitched skin",
    description="Markers (C3D, TRC, CSV) with --face REST --map map.json: the rigid head motion is removed by a "
                "robust fit to the stabilising markers (written as the head-motion layer <output>.head.usda), the "
                "rest frame's markers are aligned to the face by a similarity from the mapped features and "
                "projected onto it, and their displacements drive the skin through raised-cosine weights and the "
                "SVD-clamped inverse (paper section 4.1); --gaze turns the lids after. Lids only: an eyes layer and "
                "--gaze turn each lid vertex about its eye's axis by the gaze layer's lid angles (section 4.2). "
                "Normals and extent are recomputed per frame; long takes go to value clips.",
    params=MotionParams,
    inputs={"eyes": Input("INPUT: a markers file (C3D, TRC, CSV), or the eyes stage's layer (lids only)",
                          USD_SUFFIXES + MARKER_SUFFIXES, positional=True, optional=True),
            "markers": Input("a markers file (also taken positionally)", MARKER_SUFFIXES, optional=True),
            "face": Input("the rest face with markers: geometry and eyes layers composed", USD_SUFFIXES,
                          optional=True),
            "map": Input("the marker map (features, stabilising markers)", (".json",), optional=True),
            "gaze": Input("the gaze stage's layer (lid angles)", USD_SUFFIXES, optional=True)},
    output="motion.usdc", suffixes=USD_SUFFIXES, run=_run)
