"""``usdface motion``: the skin's time-sampled points (``motion.usdc``).

The one owner of the skin's animated points. Two ways in:

- lids only (``usdface motion --eyes eyes.usdc --gaze gaze.usdc``): the gaze layer's lid angles turn the eyes
  layer's stitched skin by its lid weights (paper section 4.2, :mod:`usdface.motion.lids`);
- markers (``usdface motion MARKERS --face REST --map map.json [--gaze gaze.usdc] [--source-face PERFORMER]``):
  the markers, stabilised (the rigid head motion goes to the ``head.usda`` product) and carried from the
  performer's face (given, or estimated from the rest frame's markers) to this one, drive the rest face
  through the raised-cosine weights and the clamped inverse (section 4.1); the lips' contact is kept, and
  the gaze layer's lids are turned after.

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
#: The warning for markers given as the eyes input (the command line's and a recipe's old form).
MARKERS_AS_EYES = ("motion: the eyes input takes the eyes layer; give the markers file as the markers input (a "
                   "recipe's inputs.markers; the old name works until the next release)")


@dataclass
class MotionParams:
    """Parameters of the skin motion.

    >>> from usdface.contract import make_params
    >>> p = make_params(MotionParams, {"radius": "25", "frames": "0:120"})
    >>> p.radius, p.clamp, p.range()
    (25.0, 1.5, (0.0, 120.0))
    >>> make_params(MotionParams, {}).range() is None  # the whole take
    True
    """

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
    # reach and taper_width by benchmarks/motion_real.py (RESULTS.md "motion_real.py"; the hard take, 36 markers
    # of identity 11 on the demo's face, 900 frames): the paper's weights fold up to 2,032 triangles a frame
    # (vertex error RMS median 1.18 mm); reach 40 / taper 20: at most 2 (seam slivers), RMS median 1.00 mm.
    # Reach 30 folds the jaw line (19), 45-50 move more than the truth far from the markers (1.17-1.22 mm);
    # taper 8-12 folds the orbit band (224-1,494), 16-24 does not.
    reach: float = param(40.0, "extend the weights to the vertices no marker reaches, fading to the rigid head "
                         "motion this far from every marker (0: the paper's weights, with its normalisation)",
                         units="mm", min=0.0, max=1e6)
    taper_width: float = param(20.0, "widen the eyes layer's taper: from 0 at the lid margins to 1 this far from "
                               "them (0: the eyes layer's taper as it is)", units="mm", min=0.0, max=100.0)
    # global by benchmarks/motion_real.py (RESULTS.md "Retargeting"; the hard take on the demo's face, frame RMS
    # over 600 frames against the target's truth): performer 11: none 1.97 mm, estimated face 1.87, own face
    # 1.79 (local frames 1.68); performer 23: none 1.75, estimated 1.71, own face 1.69 (local 1.79, folding
    # 46 triangles). Local frames from an estimated face are worse than none (3.00: the fit's proportions).
    retarget: str = param("global", "how a capture reaches this face: from the performer's face (--source-face, "
                          "else estimated from the rest frame's markers) to the same places on this one, its "
                          "displacements carried by one 'global' similarity between the faces or through 'local' "
                          "surface frames; or 'none': the aligned markers projected onto this face, their "
                          "displacements scaled by the markers' similarity (the capture as it is)",
                          choices=("global", "local", "none"))
    retarget_radius: float = param(15.0, "radius of the surface patches whose local maps carry the displacements "
                                   "(--retarget local)", units="mm", min=2.0, max=200.0)
    max_offset: float = param(30.0, "largest distance of a rest marker from this face when the performer's face is "
                              "estimated from the markers", units="mm", min=0.0, min_open=True, max=1000.0)
    lid_open_width: float = param(40.0, "widen the lids' weights onto the face for a lid opening past rest (the "
                                  "upper raised, the lower lowered): a smoothstep over this many degrees about the "
                                  "eye's axis, so a lid opens by up to two thirds of it without folding the skin (0: "
                                  "the eyes layer's weights)", units="deg", min=0.0, max=120.0)
    lid_close: bool = param(True, "change the lids' weights for a lid closing from rest (a blink, downgaze) as "
                            "little as keeps the skin at the canthi from folding over the lids' whole range (off: "
                            "the eyes layer's weights)")
    contact: bool = param(True, "push lips that pass through each other back until they touch (off: the linear "
                          "deformation alone)")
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


def _read_lids(stage, face, source, open_width: float = 0.0, close: bool = False):
    """The eyes layer's lid weights (``lidUpper``, ``lidLower``: name -> (V,)) on the rest ``face``, with the
    weights of the lids opening past rest widened by ``open_width`` degrees (:func:`usdface.motion.lids.
    open_weights`; 0: the eyes layer's), with ``close`` those of the lids closing from rest (:func:`usdface.
    motion.lids.close_weights`), and its eyes' poses (side -> :func:`usdface.usd.eyes.read_eyeball`)."""
    from usdface.motion.lids import close_weights, open_weights
    from usdface.usd import eyes as usdeyes
    from usdface.usd import stage as usdstage

    weights = {name: face.vertex_map(name, source, "give the eyes stage's layer") for name in ("lidUpper", "lidLower")}
    poses = {side: usdeyes.read_eyeball(stage, f"{usdstage.EYES}/{name}", source) for side, name in SIDES}
    if open_width > 0:
        weights.update(open_weights(face.points, weights, poses, open_width))
    if close:
        weights.update(close_weights(face.points, face.faces, weights, poses))
    return weights, poses


def _name(path) -> str:
    """A rest input (one file, or several layers) as messages name it."""
    from usdface.usd.stage import source_name

    return source_name(path)


def _read_rest(path, hint: str, structure: bool = False, stitched: bool | None = True):
    """The rest face of ``path`` (:class:`usdface.usd.restface.RestFace`, its skin stitched unless ``stitched``
    is None; with its features and lip pairs when ``structure``) and its stage."""
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    stage = usdstage.open_stage(path)  # held: the eyeballs are read from it too
    return restface.read_rest_face(stage, usdstage.source_name(path), stitched=stitched, structure=structure,
                                   hint=hint), stage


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


def _lid_rigs(face, proxy, weights, poses):
    """The lid step of the skin and, with a proxy, of the proxy (its lid weights the nearest skin vertex's)."""
    from usdface.motion.lids import LidRig

    skin = LidRig(face.points, weights, poses)
    if proxy is None:
        return skin, None
    return skin, LidRig(proxy["points"], {k: v[proxy["nearest"]] for k, v in weights.items()}, poses)


def _with_normals(frames, faces):
    """``(frames, normals)`` float32 (f, V, 3): the area-weighted vertex normals recomputed on every frame (the
    rest normals must not shade a deformed face)."""
    from usdface.geometry.query import vertex_normals_frames

    return frames.astype(np.float32), vertex_normals_frames(frames, faces)


def _write(output: Output, times, fps, chunks, params: MotionParams, meshes=None):
    """The motion layer through :func:`usdface.usd.motion.build_motion`: inline up to ``--max-frames`` frames, else
    value clips of that many frames, each a product registered at run time; ``meshes`` the animated prims (default
    the render mesh; with the proxy, each chunk holds both meshes' (points, normals))."""
    from usdface.usd import motion as usdmotion

    def place(name, final):
        output.add_product(name, final)
        return output.temp(name)

    from usdface.usd import stage as usdstage

    with usdstage.write_errors("cannot write the motion layer's files", output.path):
        layer, files = usdmotion.build_motion(output.path, times, chunks, fps, clip_frames=params.max_frames,
                                              place=place, **({"meshes": meshes} if meshes else {}))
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


def _old_names(inputs: dict):
    """(markers, eyes) from ``inputs``, taking the old forms for one more release, with a warning: an eyes layer
    given positionally (``usdface motion eyes.usdc --gaze g.usdc``), a markers file as the ``eyes`` input (a
    recipe's ``inputs.eyes = "@mocap"``)."""
    from usdface.errors import UsdFaceError, deprecated

    markers, eyes = inputs.get("markers"), inputs.get("eyes")
    if markers is not None and markers.suffix.lower() not in MARKER_SUFFIXES:
        if eyes is not None:
            raise UsdFaceError("give the eyes layer once (with --eyes), and the markers file positionally", markers)
        deprecated("motion: the positional input is the markers file; give the eyes layer with --eyes (lids only; "
                   "the old form works until the next release)")
        markers, eyes = None, markers
    if eyes is not None and not isinstance(eyes, list) and eyes.suffix.lower() in MARKER_SUFFIXES:
        if markers is not None:
            raise UsdFaceError("give the markers once (positionally, or a recipe's inputs.markers)", eyes)
        deprecated(MARKERS_AS_EYES)
        markers, eyes = eyes, None
    return markers, eyes


def _legacy_recipe_inputs(inputs: dict, suffix_of) -> dict:
    """A recipe step's markers given as its ``eyes`` input (the old sample recipe's ``eyes = "@mocap"``, or a
    ``--set motion.eyes=take.c3d`` over it) become its ``markers``, replacing an inherited ``markers``: the
    user named them last. With a warning, for one more release."""
    eyes = inputs.get("eyes")
    if not isinstance(eyes, str) or suffix_of(eyes).lower() not in MARKER_SUFFIXES:
        return inputs
    from usdface.errors import deprecated

    deprecated(MARKERS_AS_EYES)
    return {**{k: v for k, v in inputs.items() if k != "eyes"}, "markers": eyes}


def _run(inputs: dict, output: Output, params: MotionParams) -> StageResult:
    from usdface.errors import UsdFaceError

    markers, eyes = _old_names(inputs)
    inputs = {**inputs, "markers": markers, "eyes": eyes}
    if markers is not None:
        if eyes is not None:
            raise UsdFaceError("with markers, give the rest face with --face, not an eyes layer", _name(eyes))
        return _run_markers(inputs, markers, output, params)
    if eyes is None or inputs.get("gaze") is None:
        raise UsdFaceError("give the markers file with --face and --map, or --eyes and --gaze (lids only)")
    return _run_lids(inputs, output, params)


def _run_lids(inputs: dict, output: Output, params: MotionParams) -> StageResult:
    """The gaze layer's lid angles on the rest skin (no markers)."""
    from usdface.usd.gaze import read_lid_angles

    face, stage = _read_rest(inputs["eyes"], "give the eyes stage's layer")
    points, faces = face.points, face.faces
    angles, fps = read_lid_angles(inputs["gaze"])
    times = angles[("left", "Upper")][0]
    notes: list[str] = []
    keep = _keep(times, params, inputs["gaze"], notes)
    first = int(np.flatnonzero(keep)[0])
    times = times[keep]
    proxy = _proxy_of(face)
    lid_weights, eyeballs = _read_lids(stage, face, _name(inputs["eyes"]), params.lid_open_width, params.lid_close)
    lids, p_lids = _lid_rigs(face, proxy, lid_weights, eyeballs)
    watch = Watch(points, faces, face.lip_pairs, lid_weights, eyeballs)

    def chunks():
        for start in range(0, len(times), CHUNK):
            f = min(CHUNK, len(times) - start)
            sel = slice(first + start, first + start + f)
            frames = np.broadcast_to(points, (f,) + points.shape).copy()
            lids.turn(frames, points, angles, sel, params.gap)
            watch.add(frames, lids.turns())
            if proxy is None:
                yield _with_normals(frames, faces)
                continue
            pts = proxy["points"]
            p_frames = np.broadcast_to(pts, (f,) + pts.shape).copy()
            p_lids.turn(p_frames, pts, angles, sel, params.gap)
            yield _with_normals(frames, faces), _with_normals(p_frames, proxy["faces"])

    layer, n_clips = _write(output, times, fps, chunks(), params, _meshes(proxy))
    metrics = {"frames": int(len(times)), "fps": fps, "skin_vertices": int(len(points)),
               "lid_vertices": lids.n_vertices, "lowest_lid_clearance_mm": float(min(lids.lowest.values())),
               "clips": n_clips, "proxy_vertices": 0 if proxy is None else int(len(proxy["points"]))}
    metrics.update(watch.metrics(times))
    notes += watch.notes(times)
    output.log(f"motion: lids of {metrics['lid_vertices']} vertices over {len(times)} frames"
               + (f" ({n_clips} value clips)" if n_clips else "") + "; lowest clearance "
               f"from the eyeballs {metrics['lowest_lid_clearance_mm']:.3f} mm")
    return StageResult(layer=layer, metrics=metrics, notes=notes)


def _read_take(inputs: dict, markers, params: MotionParams, notes: list):
    """The take and its map, checked against each other (:func:`usdface.io.markers.check_map`): ``(take, map,
    the take's time codes (N,), the kept frames' mask (N,), the rest frame, the driving markers, the
    stabilising markers)``."""
    from usdface.errors import UsdFaceError
    from usdface.io.markers import check_map, read_marker_map, read_markers

    if inputs.get("face") is None or inputs.get("map") is None:
        raise UsdFaceError("a markers file needs the rest face (--face) and the marker map (--map)", markers)
    marker_map = read_marker_map(inputs["map"])
    take = read_markers(markers, units=params.units or marker_map.units or None)
    if take.n_frames < 1 or not take.names:
        raise UsdFaceError(f"holds no marker positions ({len(take.names)} markers, {take.n_frames} frames)", markers)
    check_map(marker_map, take)
    times = take.first_frame + np.arange(take.n_frames, dtype=np.float64)
    keep = _keep(times, params, markers, notes)
    rest_frame = params.rest_frame if params.rest_frame >= 0 else (marker_map.rest_frame or 0)
    if rest_frame >= take.n_frames:
        raise UsdFaceError(f"--rest-frame {rest_frame}: the take has {take.n_frames} frames", markers)
    index = {n: i for i, n in enumerate(take.names)}
    stab = [index[n] for n in marker_map.stabilise]
    skip = set(marker_map.ignore) | set(marker_map.stabilise)  # stabilisers only stabilise: they sit on rigid parts
    used = [i for i, n in enumerate(take.names) if n not in skip]
    if take.present is not None:
        never = [i for i in used if take.present[i] == 0]
        if never:
            raise UsdFaceError(f"marker {take.names[never[0]]!r} is missing in every frame ({len(never)} such "
                               "markers): list them under \"ignore\" in the map", markers)
    return take, marker_map, times, keep, rest_frame, used, stab


def _gaze_lids(inputs, rest_stage, rest, proxy, at, notes, lid_data=None, open_width: float = 0.0,
               close: bool = False):
    """With ``--gaze``: the gaze take's lid angles at the markers' times ``at`` (seconds, carried into the gaze
    take's time codes by its rate), and the lid steps of the skin and the proxy; else (None, None, None)."""
    from usdface.motion.lids import resample_angles
    from usdface.usd.gaze import read_lid_angles

    if inputs.get("gaze") is None:
        return None, None, None
    angles, gaze_fps = read_lid_angles(inputs["gaze"])
    at = at * gaze_fps
    g_first, g_last = (float(v) for v in next(iter(angles.values()))[0][[0, -1]])
    outside = (at < g_first - 1e-6) | (at > g_last + 1e-6)
    if outside.any():
        notes.append(f"{int(outside.sum())} of {len(at)} marker frames lie outside the gaze take "
                     f"({g_first / gaze_fps:g}-{g_last / gaze_fps:g} s): the lids hold its first or last "
                     f"angles there")
    lid_rigs = _lid_rigs(rest, proxy, *(lid_data or _read_lids(rest_stage, rest, _name(inputs["face"]),
                                                                open_width, close)))
    return (resample_angles(angles, at), *lid_rigs)


def _register(inputs, params: MotionParams, rest, side_v, at_rest, used, take, marker_map, rest_frame, markers,
              notes: list):
    """The rest markers registered on the performer's face and carried onto this one (issue 23):
    ``(reg_s, carried, (s, R, t), lips, metrics)``.

    ``reg_s`` (:class:`usdface.motion.drive.Registration`) the markers on the face they were captured on: the
    ``--source-face``, else one estimated from the rest frame's markers (:func:`usdface.motion.drive.
    estimate_source`), or with ``--retarget none`` this face itself; ``carried`` the
    :class:`usdface.motion.drive.Transfer` onto this face (None for ``none``); ``(s, R, t)`` the similarity
    from the capture to this face (the head layer's frame); ``lips`` the markers' own lip sides."""
    from usdface.errors import UsdFaceError
    from usdface.motion import deform, drive, register, retarget

    index = {n: i for i, n in enumerate(take.names)}
    points, faces, names = rest.points, rest.faces, take.names
    mapped = drive.mapped_features(marker_map.features, rest.features, index, inputs["map"])
    given = inputs.get("source_face")
    if params.retarget == "none":
        if given is not None:
            raise UsdFaceError("--source-face carries the capture from the performer's face: give it without "
                               "--retarget none", _name(given))
        reg = drive.register_rest(at_rest, used, mapped, points, faces, max_distance=params.max_distance,
                                  names=names, rest_frame=rest_frame, source=markers)
        lips = drive.lip_sides(reg, at_rest, marker_map.features, index)
        reg = drive.onto_own_lip(reg, lips, points, faces, side_v[0], params.max_distance, names, markers)
        return reg, None, (reg.scale, reg.rotation, reg.translation), lips, {"retarget": "none"}
    m_idx = np.array([i for i, _ in mapped])
    if given is not None:
        src, _ = _read_rest(given, "give the performer's face: the eyes stage's layer of their fit, or the fit's "
                                   "geometry layer", structure=True, stitched=None)
        to_target = retarget.correspondence(retarget.face_ids(src.primvars, len(src.points)),
                                            retarget.face_ids(rest.primvars, len(rest.points)))
        if src.level != rest.level or (to_target >= 0).sum() < 0.5 * len(rest.points):
            raise UsdFaceError(f"does not share the rest face's fitted topology (subdivision level {src.level} "
                               f"against {rest.level}, {(to_target >= 0).sum()} of {len(rest.points)} vertices "
                               f"correspond): fit both with the same base mesh and --level", _name(given))
        reg_s = drive.register_rest(at_rest, used, drive.mapped_features(marker_map.features, src.features, index,
                                                                         inputs["map"]),
                                    src.points, src.faces, max_distance=params.max_distance, names=names,
                                    rest_frame=rest_frame, source=markers, limit="source")
        s_points, s_faces = src.points, src.faces
        s_codes = deform.side_tags(s_points, src.features, src.lip_pairs, faces=s_faces)
        to_face = register.align_to_face(at_rest, (m_idx, points[[v for _, v in mapped]]))
        metrics = {"retarget": f"source face, {params.retarget}"}
        notes.append(f"the capture carried from the performer's face {_name(given)} through {_how(params)}")
    else:
        reg0 = drive.register_rest(at_rest, used, mapped, points, faces, max_distance=params.max_offset, names=names,
                                   rest_frame=rest_frame, source=markers, limit="max-offset")
        fit = drive.estimate_source(reg0, mapped, points, faces)
        s_points, s_faces, s_codes = fit.points, faces, side_v[0]  # this face's topology, so its tags
        to_target = np.arange(len(points))
        reg_s = drive.register_rest(at_rest, used, mapped, s_points, s_faces, max_distance=params.max_distance,
                                    names=names, rest_frame=rest_frame, source=markers, limit="estimated")
        to_face = (reg0.scale, reg0.rotation, reg0.translation)
        moved = np.linalg.norm(fit.points - points, axis=1)
        metrics = {"retarget": f"estimated, {params.retarget}", "offset_max_mm": float(reg0.distance.max()),
                   "offset_mean_mm": float(reg0.distance.mean()), "source_moved_max_mm": float(moved.max()),
                   "source_fit_rms_mm": float(np.sqrt(np.mean(fit.distance ** 2))) if len(fit.distance) else 0.0,
                   "source_anchor_rms_mm": fit.anchor_rms}
        notes.append(f"the capture carried through {_how(params)} from the performer's face estimated from the "
                     f"rest frame's {len(used)} markers (they lay up to {reg0.distance.max():.1f} mm off this face; "
                     f"the estimate moves it up to {moved.max():.1f} mm; give --source-face for the performer's own)")
    lips = drive.lip_sides(reg_s, at_rest, marker_map.features, index)
    reg_s = drive.onto_own_lip(reg_s, lips, s_points, s_faces, s_codes, params.max_distance, names, markers)
    carried = drive.transfer(reg_s, s_points, s_faces, to_target, points, faces, params.retarget_radius, names,
                             markers, local=params.retarget == "local")
    return reg_s, carried, to_face, lips, metrics


def _how(params: MotionParams) -> str:
    """How the displacements are carried, as the notes say it."""
    if params.retarget == "local":
        return f"local surface frames ({params.retarget_radius:g} mm)"
    return "one similarity between the faces"


def _run_markers(inputs: dict, markers, output: Output, params: MotionParams) -> StageResult:
    """Markers drive the rest face (paper section 4.1, the steps of :mod:`usdface.motion.drive`), the gaze
    layer's lids composed after.

    Every check runs before the first frame is deformed: the take and the map (:func:`usdface.io.markers.
    check_map`), the rest face, the similarity from the mapped features, each marker's distance from the face
    and the stabilisation of every frame (one pass over the take: (F, K, 3) is small)."""
    from usdface.errors import UsdFaceError
    from usdface.motion import deform, drive
    from usdface.motion.contact import LipContact
    from usdface.usd import stage as usdstage

    notes: list[str] = []
    take, marker_map, times, keep, rest_frame, used, stab = _read_take(inputs, markers, params, notes)
    rest, rest_stage = _read_rest(inputs["face"], "give the rest face (the eyes stage's layer, or the geometry "
                                                  "and eyes layers composed)", structure=True)
    taper = deform.widen_taper(rest.vertex_map("taper", _name(inputs["face"]), "give the eyes stage's layer"),
                               rest.points, rest.faces, params.taper_width)
    points, faces = rest.points, rest.faces
    at_rest = drive.rest_markers(take, rest_frame, used, stab, markers, notes)  # (M, 3) mm
    side_v = deform.side_tags(points, rest.features, rest.lip_pairs, faces=faces, strength=True)
    reg_s, carried, to_face, lips, reg_metrics = _register(inputs, params, rest, side_v, at_rest, used, take,
                                                           marker_map, rest_frame, markers, notes)
    reg = reg_s if carried is None else carried.registration  # the sample points on this face
    kept = np.flatnonzero(keep)
    heads, rms, n_used = drive.head_motion(take, kept, stab, at_rest[stab], times, markers)
    proxy = _proxy_of(rest)
    rig, p_rig = drive.build_rig(points, faces, rest.features, rest.lip_pairs, taper, reg.samples, params.radius,
                                 params.clamp, proxy, reach=params.reach, lips=lips, side_v=side_v)
    # the closing weights (a linear programme per eye) only where a gaze take turns the lids
    close = params.lid_close and inputs.get("gaze") is not None
    try:  # the lid vertices are watched for entering the eyeballs where the rest face says which they are
        lid_data = _read_lids(rest_stage, rest, _name(inputs["face"]), params.lid_open_width, close)
    except UsdFaceError:
        lid_data = None  # with --gaze, _gaze_lids reads them again and says what is missing
    # the gaze take's lids at the markers' times (seconds: the two takes' rates may differ)
    angles, lids, p_lids = _gaze_lids(inputs, rest_stage, rest, proxy, times[kept] / take.rate, notes, lid_data,
                                      params.lid_open_width, close)
    inv = np.linalg.inv(heads)
    residuals = drive.Residuals()  # |surface - marker| over the observed markers
    # every kept frame's sample displacements at once ((F, S, 3) is small), their gaps filled along time
    observed = []
    for start, pos in take.chunks(CHUNK):
        lo, hi = np.searchsorted(kept, [start, start + len(pos)])  # kept is sorted
        if lo < hi:
            d = drive.sample_displacements(np.asarray(pos[kept[lo:hi] - start][:, reg_s.used], np.float64),
                                           inv[lo:hi], reg_s)
            observed.append(d if carried is None else carried.carry(d))
    observed = np.concatenate(observed).astype(np.float32)  # the deformer's precision, half the memory of a long take
    filled, n_gaps = drive.fill_gaps(observed, rig.A, params.clamp)
    filled = filled.astype(np.float32)
    lid_weights, eyeballs = lid_data or (None, {})
    watch = Watch(points, faces, rest.lip_pairs, lid_weights, eyeballs)
    contact = LipContact(points, rest.lip_pairs, side_v[0]) if params.contact else None
    undone = []  # per frame, the deepest the lips had passed through before the contact step
    jaw = _jaw_rig(rest_stage, rest, _name(inputs["face"]), side_v[0])

    def chunks():
        for done in range(0, len(filled), CHUNK):
            sel = slice(done, done + CHUNK)
            disp = filled[sel]
            frames = points[None] + rig.displace(disp)
            residuals.add(drive.marker_distances(frames, observed[sel], reg))
            depth = None if contact is None else contact.apply(frames)
            if depth is not None:
                undone.append(depth.max(axis=1, initial=0.0))
            if jaw is not None:  # the jaw from the chin, then the lips kept out of the teeth
                R, t = jaw.solve(frames)
                pushed = jaw.clear(frames, R, t)
            if lids is not None:
                lids.turn(frames, frames.copy(), angles, sel, params.gap)
            watch.add(frames, None if lids is None else lids.turns())
            meshes = [_with_normals(frames, faces)]
            if proxy is not None:
                p_frames = proxy["points"][None] + p_rig.displace(disp)
                if depth is not None:
                    contact.apply(p_frames, depth, proxy["nearest"])
                if jaw is not None:
                    jaw.carry(p_frames, pushed, proxy["nearest"])
                if lids is not None:
                    p_lids.turn(p_frames, p_frames.copy(), angles, sel, params.gap)
                meshes.append(_with_normals(p_frames, proxy["faces"]))
            if jaw is not None:
                meshes.append(_with_normals(jaw.follow(frames, R, t), jaw.faces))
            yield meshes[0] if len(meshes) == 1 else tuple(meshes)

    animated = _meshes(proxy) or (usdstage.RENDER,)
    if jaw is not None:
        from usdface.usd import mouth as usdmouth

        animated = (*animated, usdmouth.CAVITY)
    layer, n_clips = _write(output, times[keep], take.rate, chunks(), params, animated if len(animated) > 1 else None)
    if jaw is not None:
        usdmouth.write_jaw_samples(layer, times[keep], *jaw.samples())
    _write_head(output, times[keep], drive.head_in_face_frame(heads, *to_face), rms, n_used, take.rate)
    metrics = {"frames": int(keep.sum()), "fps": float(take.rate), "skin_vertices": int(len(points)),
               "markers": len(used), "stabilisers": len(stab), "clips": n_clips, "scale": float(to_face[0]),
               **reg_metrics,
               "feature_rms_mm": reg.feature_rms, "projection_max_mm": float(reg.distance.max()),
               "projection_mean_mm": float(reg.distance.mean()),
               "projection_mm": {take.names[i]: round(float(d), 3) for i, d in zip(used, reg.distance)},
               "stabilise_rms_max_mm": float(np.max(rms)), "stabilisers_used_min": int(n_used.min()),
               "gaps": residuals.gaps, "gap_runs_filled": n_gaps, "clamp": float(params.clamp),
               "marker_residual_rms_mm": residuals.rms, "marker_residual_max_mm": residuals.largest,
               "proxy_vertices": 0 if proxy is None else int(len(proxy["points"]))}
    if lids is not None:
        metrics["lowest_lid_clearance_mm"] = float(min(lids.lowest.values()))
    if jaw is not None:
        metrics.update(jaw.metrics(times[keep]))
        notes += jaw.notes()
    if contact is not None:
        deepest = np.concatenate(undone) if undone else np.zeros(0)
        metrics.update(lip_contact_frames=int((deepest > 0.1).sum()),
                       lip_contact_max_mm=float(deepest.max(initial=0.0)))
        if (deepest > 0.1).any():
            notes.append(f"the lips passed through each other in {int((deepest > 0.1).sum())} frames (up to "
                         f"{deepest.max():.2f} mm) and were pushed back to touching ({contact.n_vertices} vertices "
                         f"of the lips can move so)")
    metrics.update(watch.metrics(times[keep]))
    notes += watch.notes(times[keep])
    output.log(f"motion: {len(used)} markers drove {len(points)} vertices over {metrics['frames']} frames"
               + (f" ({n_clips} value clips)" if n_clips else "")
               + f"; projection <= {metrics['projection_max_mm']:.2f} mm, stabilising RMS <= "
               f"{metrics['stabilise_rms_max_mm']:.2f} mm, markers reproduced to "
               f"{metrics['marker_residual_rms_mm']:.3f} mm RMS (M = {params.clamp:g})")
    return StageResult(layer=layer, metrics=metrics, notes=notes)


def _jaw_rig(rest_stage, rest, source, skin_side):
    """With a mouth layer in the rest face: the jaw and the cavity's rig (:class:`JawRig`; ``skin_side`` (V,) the
    skin's mouth side codes, :func:`usdface.motion.deform.side_tags`); else None."""
    from usdface.errors import UsdFaceError
    from usdface.usd import mouth as usdmouth

    mouth = usdmouth.read_mouth(rest_stage, source)
    if mouth is None:
        return None
    rim = mouth["rim"]
    if rim.max() >= len(rest.points) or not np.allclose(mouth["cavity"][0][:len(rim)], rest.points[rim], atol=1e-3):
        raise UsdFaceError("the mouth layer's cavity does not sit on this face's mouth boundary (it was built on "
                           "another face: run the mouth stage on this eyes layer)", source)
    if "pogonion" not in rest.features:
        raise UsdFaceError(f"{usdmouth.MOUTH}: the rest face lacks the pogonion the jaw is tracked by", source)
    from usdface.motion.deform import MOUTH

    codes = np.asarray(skin_side)
    return JawRig(rest.points, rest.faces, rest.features, mouth, np.where(np.abs(codes) == MOUTH, np.sign(codes), 0))


class JawRig:
    """The jaw and the oral cavity over a take (:mod:`usdface.motion.jaw`): the chin pad whose deformed skin the
    jaw is solved from (skin vertices within :data:`CHIN_PAD_MM` of the pogonion, farther than
    :data:`CHIN_LIP_MM` from the mouth's rim), the cavity's wall (:class:`usdface.motion.jaw.CavityWall`), and
    per chunk the jaw's samples and the lips' clearance from the teeth."""

    def __init__(self, points, faces, features, mouth, skin_side):
        from scipy.spatial import cKDTree

        from usdface.geometry.query import MeshIndex, face_normals
        from usdface.motion import jaw

        self.mouth = mouth
        self.rest = np.asarray(points, np.float64)
        rim_pts = self.rest[mouth["rim"]]
        k = self.scale = mouth["scale"]  # the mouth's size against an adult's: the bands and limits scale with it
        d_pog = np.linalg.norm(self.rest - self.rest[features["pogonion"]], axis=1)
        d_rim = cKDTree(rim_pts).query(self.rest)[0]
        self.pad = np.flatnonzero((d_pog < CHIN_PAD_MM * k) & (d_rim > CHIN_LIP_MM * k))
        if len(self.pad) < 6:
            from usdface.errors import UsdFaceError

            raise UsdFaceError(f"the chin has {len(self.pad)} skin vertices to track the jaw by (need 6)")
        self.lips = np.flatnonzero(d_rim < LIP_BAND_MM * k)  # the lips' vertices, whose clearance from the teeth counts
        c = mouth["condyles"]
        self.pivot, self.axis, self.glide = mouth["pivot"], c[0] - c[1], mouth["glide"]
        self.cav_rest, self.faces = mouth["cavity"]
        self.j = mouth["jaw_share"]

        def parts(keys):
            return np.concatenate([mouth[key][0] for key in keys if len(mouth[key][0])] or [np.zeros((0, 3))])

        self.wall = jaw.CavityWall(self.cav_rest, self.faces, len(mouth["rim"]), self.j,
                                   parts(("upper_teeth", "upper_gums")), parts(("lower_teeth", "lower_gums", "tongue")),
                                   k)
        # each tooth mesh's search tree, and its unit face normals (rigid: computed once)
        self.teeth = {key: MeshIndex(*mouth[key]) for key in ("upper_teeth", "lower_teeth") if len(mouth[key][0])}
        self.teeth_normals = {key: face_normals(*mouth[key]) for key in self.teeth}
        # the lips' kernel for the teeth's contact (C, C): a Gaussian of the rest distance, cut at 3 sigma
        d = np.linalg.norm(self.rest[self.lips][:, None] - self.rest[self.lips][None], axis=2)
        sigma = TEETH_SPREAD_MM * k
        # (each lip its own: in a closed mouth the two lips' rim vertices coincide, and one lip's push is not the
        # other's)
        own = np.sign(np.asarray(skin_side))[self.lips]
        self.kernel = np.where((d < TEETH_REACH_MM * k) & (own[:, None] * own[None] >= 0),
                               np.exp(-0.5 * (d / sigma) ** 2), 0.0)
        self.theta, self.slide_s, self.rms, self.clearance, self.clearance_before = [], [], [], [], []

    def solve(self, frames):
        """The jaw's transforms (R (f, 3, 3), t (f, 3)) for the skin's frames (f, V, 3), recording its samples."""
        from usdface.motion import jaw

        frames = np.asarray(frames)
        theta, s, rms = jaw.solve_jaw(self.rest[self.pad], frames[:, self.pad].astype(np.float64), self.pivot,
                                      self.axis, self.glide, max_glide=jaw.MAX_GLIDE_MM * self.scale)
        R, t, _, _ = jaw.jaw_motion(theta, s, self.pivot, self.axis, self.glide)
        self.theta.append(theta)
        self.slide_s.append(s)
        self.rms.append(rms)
        return R, t

    def _gaps(self, lips, R, t):
        """The lips' points ``lips`` (f, C, 3) against the teeth: the least signed gap (f, C) and, per point, the
        outward normal (f, C, 3, head frame) of the nearest tooth surface."""
        gap = np.full(lips.shape[:2], np.inf)
        normal = np.zeros(lips.shape)
        for key, index in self.teeth.items():
            # the lower teeth move with the jaw: the lips into the jaw's frame instead
            q = lips if key == "upper_teeth" else np.einsum("fji,fnj->fni", R, lips - t[:, None])
            _, tri, _, near = index.closest_points(q.reshape(-1, 3))
            n = self.teeth_normals[key][tri]
            d = q.reshape(-1, 3) - near
            g = np.where((d * n).sum(axis=1) < 0, -1.0, 1.0) * np.linalg.norm(d, axis=1)
            g, n = g.reshape(gap.shape), n.reshape(lips.shape)
            if key != "upper_teeth":
                n = np.einsum("fij,fnj->fni", R, n)
            closer = g < gap
            gap = np.where(closer, g, gap)
            normal = np.where(closer[..., None], n, normal)
        return gap, normal

    def clear(self, frames, R, t):
        """Push the lips of ``frames`` (f, V, 3), in place, out of the teeth to :data:`TEETH_CLEARANCE_MM`; returns
        the push (f, C, 3) of the lips' vertices ``self.lips`` (for the proxy) and records the clearance before
        and after.

        A lip vertex inside the teeth (or nearer than the clearance) is pushed along the nearest tooth surface's
        outward normal by its depth; its neighbours on its own lip take the Gaussian-weighted mean of the pushes
        near them, times the Gaussian of the distance to the nearest pushed vertex (sigma
        :data:`TEETH_SPREAD_MM`, cut at :data:`TEETH_REACH_MM`), so that the lip slides over the teeth as one
        surface. Three rounds (the neighbours' pushes move a vertex too). A vertex deeper than half a tooth's
        thickness would be pushed out behind it: the lips' motion between frames is far smaller."""
        lips = np.asarray(frames[:, self.lips], np.float64)
        gap, normal = self._gaps(lips, R, t)
        self.clearance_before.append(gap.min(axis=1, initial=np.inf))
        total = np.zeros(lips.shape)
        for _ in range(3):
            depth = np.maximum(TEETH_CLEARANCE_MM - gap, 0.0)  # (f, C)
            if not depth.any():
                break
            active = (depth > 0).astype(np.float64)
            push = depth[..., None] * normal
            w = active @ self.kernel.T  # (f, C): the kernel's weight of the pushed vertices near each
            mean = np.einsum("ic,fck->fik", self.kernel, push) / np.maximum(w, 1e-12)[..., None]
            reach = np.zeros(depth.shape)  # the kernel's weight of the nearest pushed vertex, frame by frame
            for fr in np.flatnonzero(active.any(axis=1)):  # (f, C, C) at once would be hundreds of MB
                reach[fr] = self.kernel[:, active[fr] > 0].max(axis=1)
            step = mean * reach[..., None]
            step = np.where(active[..., None] > 0, np.maximum((step * normal).sum(-1), depth)[..., None] * normal
                            + (step - (step * normal).sum(-1, keepdims=True) * normal), step)
            lips += step
            total += step
            gap, normal = self._gaps(lips, R, t)
        frames[:, self.lips] = lips.astype(frames.dtype)
        self.clearance.append(gap.min(axis=1, initial=np.inf))
        return total

    def follow(self, frames, R, t):
        """The cavity's wall (f, C, 3) for the skin's frames (f, V, 3) and the jaw's transforms
        (:class:`usdface.motion.jaw.CavityWall`)."""
        return self.wall.at(np.asarray(frames)[:, self.mouth["rim"]], R, t)

    def carry(self, frames, pushed, nearest):
        """The teeth's pushes ``pushed`` (f, C, 3) (:meth:`clear`'s) on another mesh's ``frames`` (f, V', 3), in
        place: each vertex whose ``nearest`` (V',) skin vertex is one of the lips' takes that vertex's push."""
        from usdface.motion.contact import nearest_rows

        where, rows = nearest_rows(self.lips, len(self.rest), nearest)
        frames[:, where] += pushed[:, rows].astype(frames.dtype)

    def samples(self):
        """The jaw's ``orient:jaw`` quaternions (F, 4) and ``translate:slide`` (F, 3) over the take."""
        from usdface.motion import jaw

        _, _, quats, slides = jaw.jaw_motion(np.concatenate(self.theta), np.concatenate(self.slide_s), self.pivot,
                                             self.axis, self.glide)
        return quats, slides

    def metrics(self, times) -> dict:
        """The take's figures; ``times`` (F,) its time codes."""
        theta, s, rms, gap, before = (np.concatenate(x) for x in (self.theta, self.slide_s, self.rms, self.clearance,
                                                                   self.clearance_before))
        return {"jaw_open_max_deg": float(np.degrees(theta.max(initial=0.0))),
                "jaw_open_frame": float(times[int(np.argmax(theta))]) if len(theta) else None,
                "jaw_glide_max_mm": float(s.max(initial=0.0)), "jaw_fit_rms_max_mm": float(rms.max(initial=0.0)),
                "lips_teeth_clearance_min_mm": float(gap.min(initial=np.inf)),
                "lips_teeth_clearance_before_push_min_mm": float(before.min(initial=np.inf)),
                "lips_teeth_push_frames": int((before < TEETH_CLEARANCE_MM).sum()),
                "cavity_vertices": int(len(self.cav_rest)), "chin_pad_vertices": int(len(self.pad)),
                "cavity_wall_pushes": int(self.wall.pushed)}

    def notes(self) -> list:
        from usdface.motion.jaw import MAX_OPEN_DEG

        theta = np.degrees(np.concatenate(self.theta))
        out = []
        if (theta >= MAX_OPEN_DEG - 1e-6).any():
            n = int((theta >= MAX_OPEN_DEG - 1e-6).sum())
            out.append(f"the jaw reached its range's end ({MAX_OPEN_DEG:g} degrees) in {n} frames: the chin asked "
                       "for more")
        return out


#: The chin pad the jaw is solved from: skin within this distance of the pogonion (mm, times the mouth's scale),
#: but this far from the mouth's rim (the lower lip moves on its own).
CHIN_PAD_MM = 15.0
CHIN_LIP_MM = 8.0
#: The lips whose clearance from the teeth is reported and kept: skin within this distance of the rim (mm, times
#: the scale).
LIP_BAND_MM = 6.0
#: The teeth's contact (JawRig.clear): the least distance kept between lips and teeth (mm; the lips' mucosa
#: rests on the enamel with a film of saliva), the pushes' spread along the lip (the Gaussian's sigma) and their
#: reach (mm, times the scale).
TEETH_CLEARANCE_MM = 0.2
TEETH_SPREAD_MM = 2.0
TEETH_REACH_MM = 6.0


class Watch:
    """The skin's quality over a take, frame by frame as the chunks pass (:mod:`usdface.motion.quality`):
    folded triangles, lip pairs through each other, lid vertices inside an eyeball, the largest step of a
    vertex between frames."""

    def __init__(self, rest, faces, lip_pairs, lid_weights, eyeballs):
        self.rest, self.faces, self.pairs = rest, faces, lip_pairs
        # every vertex the lids turn: the eyes layer's lid weights and, where given, the opening ones
        self.lid = (np.zeros(0, np.int64) if lid_weights is None else
                    np.flatnonzero(np.any([np.asarray(w) > 0 for w in lid_weights.values()], axis=0)))
        self.eyeballs = list(eyeballs.values())
        self.flips, self.crossed, self.inside, self.jumps, self.depth = [], [], [], [], []
        self.last = None

    def add(self, frames, turns=None) -> None:
        """One chunk of frames (f, V, 3); ``turns``: the lids' turns in it (:meth:`usdface.motion.lids.LidRig.turns`),
        against which the lids' triangles are judged (:func:`usdface.motion.quality.folded`)."""
        from usdface.motion import quality

        self.flips.append(quality.flipped_triangles(frames, self.rest, self.faces, turns=turns))
        overlap = quality.lip_overlap(frames, self.rest, self.pairs)
        self.crossed.append((overlap > 0.1).sum(axis=1))
        self.depth.append(overlap.max(axis=1, initial=0.0))
        self.inside.append(quality.inside_eyeballs(frames, self.lid, self.eyeballs))
        self.jumps.append(quality.largest_jumps(frames, self.last))
        self.last = np.array(frames[-1])

    def metrics(self, times) -> dict:
        flips, crossed, inside = (np.concatenate(x) for x in (self.flips, self.crossed, self.inside))
        jumps = np.concatenate(self.jumps)
        return {"folded_triangles_max": int(flips.max(initial=0)), "frames_with_folds": int((flips > 0).sum()),
                "lips_crossed_max": int(crossed.max(initial=0)), "frames_with_lips_crossed": int((crossed > 0).sum()),
                "lips_crossed_depth_mm": float(np.concatenate(self.depth).max(initial=0.0)),
                "lid_vertices_inside_eyeballs_max": int(inside.max(initial=0)),
                "largest_step_mm": float(jumps.max(initial=0.0)),
                "largest_step_frame": int(times[int(np.argmax(jumps)) + 1]) if len(jumps) else None}

    def notes(self, times) -> list[str]:
        from usdface.motion.quality import MIN_AREA_MM2

        flips, crossed = np.concatenate(self.flips), np.concatenate(self.crossed)
        out = []
        if flips.any():
            worst = int(np.argmax(flips))
            out.append(f"{int((flips > 0).sum())} frames have folded skin triangles (of rest area over "
                       f"{MIN_AREA_MM2} mm^2; at most {int(flips[worst])}, in frame {int(times[worst])})")
        if crossed.any():
            depth = np.concatenate(self.depth)
            worst = int(np.argmax(depth))
            out.append(f"the lips pass through each other in {int((crossed > 0).sum())} frames (by more than 0.1 mm; "
                       f"at most {int(crossed.max())} lip pairs, deepest {depth[worst]:.2f} mm in frame "
                       f"{int(times[worst])})")
        return out


def _write_head(output: Output, times, head_to_face, rms, n_used, rate):
    """The stabilised head motion (``head_to_face`` (F, 4, 4), :func:`usdface.motion.drive.head_in_face_frame`)
    as the head-motion layer product (``<output stem>.head.usda`` beside the output: not the capture stage's
    ``head.usda``). Quality: the stabilising markers kept per frame, the rigid fit's RMS (mm), nothing
    interpolated."""
    from usdface.usd import capture as usdcapture
    from usdface.usd import stage as usdstage

    stage = usdstage.new_stage()
    usdcapture.write_head_motion(stage, times, head_to_face, {"markers": np.asarray(n_used, np.int64),
                                                              "rms_mm": np.asarray(rms, np.float64),
                                                              "interpolated": np.zeros(len(head_to_face), bool)},
                                 rate, source="stabilise")
    final = output.add_product("head", output.path.with_name(f"{output.path.stem}.head.usda"))
    usdstage.export_layer(stage, output.temp("head"), final)


STAGE = Stage(
    name="motion", help="the skin's time-sampled points: motion-capture markers (and/or the gaze layer's lids) "
                        "on the stitched skin",
    description="Markers (C3D, TRC, CSV) with --face REST --map map.json: the rigid head motion is removed by a "
                "robust fit to the stabilising markers (written as the head-motion layer <output>.head.usda), the "
                "rest frame's markers are registered on the performer's face (--source-face, else one estimated "
                "from them) and carried to the same places on this face (--retarget none: aligned by a similarity "
                "from the mapped features and projected onto it), and their displacements drive the skin through "
                "raised-cosine weights and the SVD-clamped inverse (paper section 4.1); lips that pass through "
                "each other are pushed back to touching; --gaze turns the lids after. Lids only: an eyes layer and "
                "--gaze turn each lid vertex about its eye's axis by the gaze layer's lid angles (section 4.2). "
                "Normals and extent are recomputed per frame; long takes go to value clips.",
    params=MotionParams,
    # markers also takes an eyes layer, and eyes a markers file, for one more release (the old names: see _old_names)
    inputs={"markers": Input("the markers file (C3D, TRC, CSV)", MARKER_SUFFIXES + USD_SUFFIXES, positional=True,
                             optional=True),
            "eyes": Input("the eyes stage's layer, for the lids alone (with --gaze, no markers)",
                          USD_SUFFIXES + MARKER_SUFFIXES, optional=True, layers=True),
            "face": Input("the rest face with markers: the eyes stage's layer, or several layers composed "
                          "(strongest first: --face mouth.usda eyes.usdc)", USD_SUFFIXES, optional=True, layers=True),
            "map": Input("the marker map (features, stabilising markers)", (".json",), optional=True),
            "source_face": Input("the performer's own face (their fit's eyes or geometry layer), when the capture is "
                                 "of another person than the rest face's", USD_SUFFIXES, optional=True, layers=True),
            "gaze": Input("the gaze stage's layer (lid angles)", USD_SUFFIXES, optional=True)},
    output="motion.usdc", suffixes=USD_SUFFIXES, run=_run, legacy_inputs=_legacy_recipe_inputs)
