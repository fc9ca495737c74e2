"""``usdface eyes`` and ``usdface gaze``: eyes placed, warped and stitched into the face, and their motion.

The eyes stage (paper section 3.2) reads the geometry layer, places an anatomical eyeball behind
each palpebral opening (:mod:`usdface.eyes.place`, :mod:`usdface.eyes.model`), builds the orbit
surface around it (:mod:`usdface.eyes.orbit`), warps the face and the orbit onto each other, cuts
them with two ellipsoids and stitches them into one mesh (:mod:`usdface.eyes.stitch`), and writes
``eyes.usdc``: the eyeballs under ``/Face/Eyes/{Left,Right}`` with their materials and textures,
and the stitched skin over ``/Face/Skin/Mesh`` with the lid weights and the taper map.

The gaze stage (paper section 4.2) writes ``gaze.usdc``: time samples of each eyeball's gaze
rotation (``xformOp:orient:gaze``: saccades on the main sequence, Listing's law, vergence on
targets) and of the upper and lower lid angles (``usdface:lidUpper``, ``usdface:lidLower``,
degrees about the eye's horizontal axis through the globe's centre, following the gaze and
closing in blinks). It never writes skin points: the motion stage applies the lid rotations.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

import numpy as np

from usdface.contract import Input, Output, Stage, StageResult, param
from usdface.files import USD_SUFFIXES

SIDES = (("left", "Left"), ("right", "Right"))
EYES_PATH = "/Face/Eyes"


# --------------------------------------------------------------------------- eyes

@dataclass
class EyesParams:
    """Parameters of the eyes stage.

    >>> from usdface.contract import make_params
    >>> p = make_params(EyesParams, {"iris": "green", "pupil": "5"})
    >>> p.iris, p.pupil, p.texture_size
    ('green', 5.0, 512)
    >>> make_params(EyesParams, {"pupil": 9})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: pupil must be <= 8...
    """

    seed: int = param(0, "seed of the iris and sclera textures (and the iris colour unless --iris is given)",
                      min=0, max=2**32 - 1)
    iris: str = param("", "iris colour family (default: drawn from the seed)",
                      choices=("", "brown", "hazel", "green", "blue", "grey"))
    pupil: float = param(4.0, "pupil diameter", units="mm", min=2.0, max=8.0)
    texture_size: int = param(512, "size of the iris and sclera textures", units="px", min=64, max=8192,
                              soft_max=2048)


def check_eye_features(face, source) -> None:
    """Refuse a rest face (:class:`usdface.usd.restface.RestFace`) that lacks a feature the eyes are placed
    and cut by (the canthi and the palpebral points of both eyes)."""
    from usdface.errors import UsdFaceError
    from usdface.usd import stage as usdstage

    needed = [f"{n}_{s}" for s in ("l", "r") for n in ("endocanthion", "exocanthion", "palpebrale_superius",
                                                        "palpebrale_inferius")]
    missing = [n for n in needed if n not in face.features]
    if missing:
        raise UsdFaceError(f"{usdstage.RENDER} lacks the features the eyes need: {', '.join(missing)}", source)


def stitch_eyes(face, model) -> dict:
    """Place both eyes, build, warp and stitch their orbits into the face (pure).

    Parameters
    ----------
    face : :class:`usdface.usd.restface.RestFace` of the geometry layer
    model : :class:`usdface.eyes.model.EyeModel`

    Returns
    -------
    dict with ``poses`` (side -> EyePose), ``orbits`` (side -> warped Orbit), ``mesh`` (the stitch's
    result, :func:`usdface.eyes.stitch.stitch`) and ``lid_rest`` (side -> (upper, lower) margin angles in
    degrees above the eye's optical axis, at palpebrale superius and inferius).
    """
    from usdface.eyes import orbit as ob
    from usdface.eyes import place, stitch

    P, F = face.points, face.faces
    feats = face.feature_points()
    poses = place.place_eyes(P, F, feats, model)
    orbits = {}
    for side in ("left", "right"):
        o = ob.orbit_surface(poses[side], model, P, F, feats, side)
        orbits[side] = ob.warp(o, P, F)
    mesh = stitch.stitch(face, orbits)
    lid_rest = {}
    for side, suffix in (("left", "_l"), ("right", "_r")):
        pose = poses[side]
        angles = []
        for name in ("palpebrale_superius", "palpebrale_inferius"):
            q = (mesh["points"][mesh["features"][name + suffix]] - pose.center) @ pose.rotation
            angles.append(float(np.degrees(np.arctan2(q[1], q[2]))))
        lid_rest[side] = tuple(angles)
    return {"poses": poses, "orbits": orbits, "mesh": mesh, "lid_rest": lid_rest}


def _texture_products(out: pathlib.Path, params) -> dict:
    folder = out.with_name("textures")
    stem = out.stem
    return {f"{side}_iris": folder / f"{stem}_{side}_iris.exr" for side in ("left", "right")} | {
        "sclera": folder / f"{stem}_sclera.exr"}


def _run_eyes(inputs: dict, output: Output, params: EyesParams) -> StageResult:
    import os
    import time

    from usdface.eyes import model as eyemodel
    from usdface.eyes import textures
    from usdface.io import image
    from usdface.usd import eyes as usdeyes
    from usdface.usd import restface
    from usdface.usd import stage as usdstage

    t0 = time.perf_counter()
    source = inputs["geometry"]
    geometry = usdstage.open_stage(source)
    usdstage.check_frame(geometry, source)
    face = restface.read_rest_face(geometry, source, stitched=False, hint="give the fit stage's geometry layer")
    check_eye_features(face, source)
    model = eyemodel.EyeModel(pupil_diameter=params.pupil)
    result = stitch_eyes(face, model)
    t_stitch = time.perf_counter() - t0
    m = result["mesh"]

    # textures: one iris per eye (the two irises of a person match in colour, not in pattern), one sclera
    rng = np.random.default_rng(np.random.SeedSequence([params.seed, 0x1215]))
    family = params.iris or textures.FAMILIES[int(rng.integers(len(textures.FAMILIES)))]
    folder = output.path.parent
    rel = {}
    for key in ("left_iris", "right_iris", "sclera"):
        sub = np.random.default_rng(np.random.SeedSequence([params.seed, 0x1215, len(rel)]))
        img = (textures.iris_texture(sub, params.texture_size, family=family, model=model) if key != "sclera"
               else textures.sclera_texture(sub, params.texture_size, model=model))
        image.write_exr(img, output.temp(key), timestamp=False)
        rel[key] = "./" + os.path.relpath(output.products[key], folder).replace(os.sep, "/")

    stage = usdeyes.write_eyes_layer(m, result["poses"], result["lid_rest"], eyemodel.eyeball_parts(model),
                                     (model.globe_radius, model.cornea_radius, model.cornea_offset), rel,
                                     level=face.level, geometry=geometry, source=source)

    dist = {}
    from usdface.eyes import orbit as ob

    for side in ("left", "right"):
        opening = m["openings"][side]
        d = ob.eyeball_distance(m["points"][opening], result["poses"][side], model)
        inside = ob.eyeball_distance(m["points"], result["poses"][side], model) < 0
        dist[side] = (float(d.min()), float(d.max()), int(inside.sum()))
    metrics = {"vertices": int(len(m["points"])), "triangles": int(len(m["faces"])),
               "face_vertices_kept": int((m["from_face"] >= 0).sum()), "iris": family,
               "pupil_mm": params.pupil, "dropped_lip_pairs": int(m.get("dropped_lip_pairs", 0))}
    for side in ("left", "right"):
        pose = result["poses"][side]
        metrics[f"{side}_center"] = [float(x) for x in pose.center]
        metrics[f"{side}_margin_gap_mm"] = [dist[side][0], dist[side][1]]
        metrics[f"{side}_skin_inside_eyeball"] = dist[side][2]
        metrics[f"{side}_lid_rest_deg"] = list(result["lid_rest"][side])
    output.log(f"eyes: {family} irises, pupils {params.pupil:g} mm; stitched skin {len(m['points'])} vertices, "
               f"{len(m['faces'])} triangles; lid margins {min(d[0] for d in dist.values()):.2f}-"
               f"{max(d[1] for d in dist.values()):.2f} mm from the eyeballs")
    return StageResult(layer=stage, metrics=metrics,
                       timings={"stitch_seconds": t_stitch, "stage_seconds": time.perf_counter() - t0},
                       extra=result)


EYES = Stage(
    name="eyes", help="anatomical eyes placed in the face, their orbits warped, cut and stitched into the skin",
    description="Places an anatomical eyeball behind each palpebral opening of the fitted face, builds the "
                "orbit surface (lids resting on the eyeball), warps face and orbit onto each other, cuts them "
                "with two concentric ellipsoids and stitches them into one mesh (paper section 3.2). Writes "
                "the eyes layer (eyeballs, their materials and textures, the stitched skin with lid weights "
                "and the taper map).",
    params=EyesParams,
    inputs={"geometry": Input("the fit stage's geometry layer", USD_SUFFIXES, positional=True)},
    output="eyes.usdc", suffixes=USD_SUFFIXES, run=_run_eyes, products=_texture_products)


# --------------------------------------------------------------------------- gaze

@dataclass
class GazeParams:
    """Parameters of the eye and lid animation.

    >>> from usdface.contract import make_params
    >>> make_params(GazeParams, {}).range(), make_params(GazeParams, {"frames": "24:48"}).range()
    ((0.0, 600.0), (24.0, 48.0))
    """

    frames: str = param("0:600", "frame range A:B of the take, in its own time codes", metavar="A:B")
    fps: float = param(60.0, "time codes per second of the take", units="1/s", min=0.0, min_open=True, max=1000.0)
    seed: int = param(0, "seed of the fixations, saccades and blinks", min=0, max=2**32 - 1)
    mode: str = param("rest", "blink statistics (Bentivoglio et al. 1997): rest 17/min, conversation 26/min, "
                      "reading 4.5/min", choices=("rest", "conversation", "reading"))

    def range(self) -> tuple[float, float]:
        """(first, last) time code of the take, checked."""
        from usdface.contract import parse_range
        from usdface.errors import UsdFaceError

        shown = self.frames if len(self.frames) <= 40 else self.frames[:37] + "..."
        a, b, _ = parse_range(self.frames)
        if b == a:
            raise UsdFaceError(f"--frames {shown!r}: the range is empty (need A < B)")
        if (b - a) / self.fps > 4 * 3600:
            raise UsdFaceError(f"--frames {shown!r} at {self.fps:g} fps is over four hours")
        return a, b

    def check(self):
        self.range()


def read_eye_poses(stage, source) -> dict:
    """Per side: the eyes layer's eyeball (:func:`usdface.usd.eyes.read_eyeball`)."""
    from usdface.usd import eyes as usdeyes

    return {side: usdeyes.read_eyeball(stage, f"{EYES_PATH}/{name}", source) for side, name in SIDES}


def gaze_take(poses: dict, params: GazeParams, targets=None) -> dict:
    """The animation of both eyes over the take (pure): per-frame gaze rotations and lid angles.

    Returns a dict with ``times`` (T,) time codes, and per side ``rotation`` (T, 3, 3) head-frame
    gaze rotations about the globe's centre (Listing's law from the eye's rest axis),
    ``lid_upper``/``lid_lower`` (T,) degrees, plus ``saccades`` and ``closure`` (T,).
    """
    from usdface.eyes import gaze

    first, last = params.range()
    duration = (last - first) / params.fps
    rng = np.random.default_rng(np.random.SeedSequence([params.seed, 0x6A2E]))
    centres = {side: poses[side]["center"] for side in ("left", "right")}
    seq = gaze.saccade_sequence(rng, duration, params.fps, eye_centers=centres, targets=targets)
    closure = gaze.blink_sequence(np.random.default_rng(np.random.SeedSequence([params.seed, 0xB117])),
                                  duration, params.fps, params.mode)
    n = min(len(seq["times"]), len(closure))
    # frame i of the take is time code first + i exactly (seq["times"] are i / fps, whose product with fps
    # is not always exact)
    out = {"times": first + np.arange(n, dtype=np.float64), "closure": closure[:n],
           "saccades": seq["saccades"]}
    for side in ("left", "right"):
        pose = poses[side]
        rest_axis = pose["rotation"][:, 2]
        dirs = np.asarray(seq[side][:n])
        out[side] = {"rotation": gaze.eye_rotations(dirs, primary=rest_axis)}
        # the lids follow the gaze's elevation in the eye's own frame
        local = dirs @ pose["rotation"]
        _, pitch = gaze.angles_from_direction(local)
        lid = gaze.LidParams(upper_open_deg=pose["lid_rest"][0], lower_open_deg=pose["lid_rest"][1])
        upper, lower = gaze.lid_angles(pitch, closure[:n], lid)
        out[side]["lid_upper"], out[side]["lid_lower"] = upper, lower
    return out


def _run_gaze(inputs: dict, output: Output, params: GazeParams) -> StageResult:
    from scipy.spatial.transform import Rotation

    from usdface.usd import gaze as usdgaze
    from usdface.usd import stage as usdstage

    source = inputs["eyes"]
    poses = read_eye_poses(usdstage.open_stage(source), usdstage.source_name(source))
    targets = _read_targets(inputs.get("targets")) if inputs.get("targets") else None
    take = gaze_take(poses, params, targets)
    sides = {side: {"quats": Rotation.from_matrix(take[side]["rotation"]).as_quat(),  # (x, y, z, w)
                    "lid_upper": take[side]["lid_upper"], "lid_lower": take[side]["lid_lower"]}
             for side, _ in SIDES}
    layer = usdgaze.write_gaze_layer(take["times"], sides, params.fps)
    times = take["times"]
    sac = take["saccades"]
    blinks = int(np.count_nonzero(np.diff((take["closure"] >= 0.999).astype(np.int8)) == 1))
    metrics = {"frames": len(times), "fps": params.fps, "seconds": float(times[-1] - times[0]) / params.fps,
               "saccades": int(len(sac["amplitude_deg"])) if "amplitude_deg" in sac else 0,
               "blinks": blinks, "mode": params.mode}
    output.log(f"gaze: {metrics['frames']} frames at {params.fps:g} fps, {metrics['saccades']} saccades, "
               f"{blinks} blinks")
    return StageResult(layer=layer, metrics=metrics)


def _read_targets(path):
    """Targets JSON: ``{"units": "mm", "points": [[x, y, z], ...]}`` in the head frame (one point: a camera)."""
    from usdface.errors import UsdFaceError
    from usdface.io.common import UNIT_SCALE, normalize_units, read_json

    doc = read_json(path, "targets", 16 << 20, object_only=False)
    if not isinstance(doc, dict) or not isinstance(doc.get("points"), list) or not doc["points"]:
        raise UsdFaceError('expected {"units": "mm", "points": [[x, y, z], ...]} with at least one point', path)
    scale = UNIT_SCALE[normalize_units(doc.get("units", "mm"), path)]
    try:
        pts = np.array(doc["points"], dtype=np.float64)
    except (TypeError, ValueError):
        raise UsdFaceError("every target must be three numbers", path) from None
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all() or len(pts) > 100_000:
        raise UsdFaceError("every target must be three finite numbers (at most 100000 targets)", path)
    return pts * scale


GAZE = Stage(
    name="gaze", help="eye and lid animation: saccades, vergence, Listing's law, blinks (time samples, no skin)",
    description="Writes a take of time-sampled eyeball rotations (saccades on the main sequence, fixations "
                "and amplitudes from measured distributions, Listing's law, vergence on targets) and lid angles "
                "(following the gaze, closing in blinks at measured rates) over the eyes layer's eyeballs.",
    params=GazeParams,
    inputs={"eyes": Input("the eyes stage's layer (eyeball poses), or several layers composed", USD_SUFFIXES,
                          positional=True, layers=True),
            "targets": Input("points to look at (JSON, head frame); default: a seeded random walk", (".json",),
                             optional=True)},
    output="gaze.usdc", suffixes=USD_SUFFIXES, run=_run_gaze)
