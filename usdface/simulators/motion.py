"""A motion-capture simulator with ground truth: a synthetic subject speaking, smiling, raising brows, blinking.

``simulate_motion(seed, n_frames, rate)`` gives

* the expression: per-frame weights of the 52 ARKit-named Face Units targets
  (:data:`usdface.simulators.makehuman.EXPRESSION_NAMES`) from :func:`expression_sequence`:
  speech-like jaw and lip motion (phrases of syllables at 3-6 Hz, each syllable a
  viseme: open, rounded, bilabial, spread), smiles, brow raises and blinks (10-20 a
  minute, 100-150 ms), every event a raised-cosine bump or ramp (smooth onsets);
  a neutral lead-in of :data:`LEAD_IN_S` (the rest frame 0);
* the true surface: the subject's control points plus the weighted target deltas,
  refined to the truth skin by the subject's own linear operator
  (:attr:`usdface.simulators.subject.Subject.truth_operator`), so every frame's truth is
  exact; the ``jawOpen`` weight turns the true jaw (:mod:`usdface.simulators.jaw`: the mandible about the
  subject's own condyles, gliding, the skin following by its share; recorded per frame) in place of
  MakeHuman's straight-line delta (``jaw="target"`` keeps that); then the rigid head motion
  (:func:`head_motion`: a few degrees, a few mm, 0.1-2 Hz, :func:`usdface.simulators.capture.band_limited`)
  and a fixed seeded placement
  in the capture volume (Y up, millimetres);
* markers (:func:`place_markers`): one exactly at each of :data:`FEATURE_MARKERS`'
  features, the rest spread over the face region by a density-weighted farthest-point
  draw (denser around the mouth and eyes, as Guenter et al. 1998 placed theirs; none
  on the lids over the eyeballs or on the lip contact), riding on the deformed truth
  triangles; plus :data:`STABILISERS` on rigid parts (forehead, nose bridge, temples)
  that move only rigidly; sampled with Gaussian noise and seeded occlusion gaps (NaN).

Frames: ``head`` is usdface's head frame (the subject's base frame: origin between the
eyes, Y up, face towards +Z, X = subject's left); ``world`` the capture volume,
``world = head_to_world[f] @ head``.
"""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np

from usdface.simulators import makehuman

#: Neutral lead-in before the first expression event (s): frame 0 is the rest frame.
LEAD_IN_S = 0.5
#: The features that get a marker exactly on them (usdface feature name -> marker name).
FEATURE_MARKERS = ("pronasale", "glabella", "cheilion_r", "cheilion_l", "labiale_superius", "labiale_inferius",
                   "pogonion", "exocanthion_r", "exocanthion_l")
#: Stabilising markers on rigid parts of the head: name -> how its rest position is found (see place_markers).
STABILISERS = ("STAB_FH_R", "STAB_FH_L", "STAB_NB", "STAB_TP_R", "STAB_TP_L")
#: Centre of the head's rotations in the head frame (mm): about the upper cervical joints, below and behind
#: the eyes.
PIVOT_MM = (0.0, -70.0, -60.0)


def seeded_rng(seed, *tags):
    return np.random.default_rng(np.random.SeedSequence([int(seed), *[int(t) for t in tags]]))


# --------------------------------------------------------------------------- expression

def _bump(t, centre, half_width):
    """Raised-cosine bump ``0.5 + 0.5 cos(pi (t - c) / hw)`` inside ``|t - c| < hw``, 0 outside: (len(t),)."""
    x = (t - centre) / half_width
    return np.where(np.abs(x) < 1.0, 0.5 + 0.5 * np.cos(np.pi * np.clip(x, -1.0, 1.0)), 0.0)


def plateau(t, start, end, ramp):
    """0 before ``start``, a raised-cosine rise over ``ramp`` s to 1, held, a fall ending at ``end``: (len(t),)."""
    up = np.clip((t - start) / ramp, 0.0, 1.0)
    down = np.clip((end - t) / ramp, 0.0, 1.0)
    return (0.5 - 0.5 * np.cos(np.pi * up)) * (0.5 - 0.5 * np.cos(np.pi * down))


def blink_shape(t, start, duration, close_fraction=0.4):
    """A blink: the lid closes (raised-cosine) over ``close_fraction`` of ``duration``, reopens over the rest."""
    tc = start + close_fraction * duration
    close = np.clip((t - start) / (tc - start), 0.0, 1.0)
    reopen = np.clip((start + duration - t) / (start + duration - tc), 0.0, 1.0)
    return np.where(t < tc, 0.5 - 0.5 * np.cos(np.pi * close), 0.5 - 0.5 * np.cos(np.pi * reopen))


def _poisson_events(rng, start, end, per_s, duration):
    """Non-overlapping events: gaps exponential with mean ``1/per_s``, durations uniform in ``duration``."""
    out, t = [], start + rng.exponential(1.0 / per_s)
    while t < end:
        d = rng.uniform(*duration)
        out.append((t, d))
        t += d + rng.exponential(1.0 / per_s)
    return out


#: Visemes of a syllable: extra targets as (name, low, high) weights relative to 1 (jaw: relative to the jaw).
VISEMES = {
    "open": (("jawOpen", 1.0, 1.0), ("mouthLowerDownLeft", 0.2, 0.4), ("mouthLowerDownRight", 0.2, 0.4)),
    "round": (("jawOpen", 0.4, 0.6), ("mouthFunnel", 0.3, 0.6), ("mouthPucker", 0.2, 0.5)),
    "bilabial": (("jawOpen", 0.2, 0.35), ("mouthClose", 0.2, 0.3), ("mouthPressLeft", 0.2, 0.4),
                 ("mouthPressRight", 0.2, 0.4)),
    "spread": (("jawOpen", 0.5, 0.7), ("mouthStretchLeft", 0.2, 0.45), ("mouthStretchRight", 0.2, 0.45)),
}
VISEME_P = (0.4, 0.2, 0.2, 0.2)


def weight_grid(n_frames: int, rate: float):
    """The frame of an expression sequence: the target names (52,), name -> column, the frames' times t (F,)
    in seconds, the take's end (s) and zero weights (F, 52)."""
    names = makehuman.EXPRESSION_NAMES
    t = np.arange(int(n_frames)) / float(rate)
    return names, {n: i for i, n in enumerate(names)}, t, len(t) / float(rate), np.zeros((len(t), len(names)))


def expression_sequence(seed: int, n_frames: int, rate: float = 60.0):
    """Seeded ARKit expression weights per frame and the events behind them.

    Speech: phrases of 1.2-3.5 s after pauses of 0.4-1.5 s; each phrase has a syllable rate
    ``r ~ U(3, 6)`` Hz, its syllables (spacing ``1/r`` +- 15 %) are raised-cosine bumps of
    half-width ``0.6 / r`` with a jaw amplitude ``U(0.15, 0.45)`` and a viseme
    (:data:`VISEMES`). Smiles (0.08 /s, 1-3 s, ramps 0.25-0.5 s, 0.3-0.8, 15 % asymmetry,
    cheek squint 0.3 of it), brow raises (0.12 /s, 0.4-1.2 s, ramps 0.15-0.3 s), blinks at
    ``U(10, 20)`` per minute (gamma intervals of shape 4, at least 0.8 s apart), each
    ``U(100, 150)`` ms long (closing over 40 %), both eyes, depth 0.9-1. Nothing before
    :data:`LEAD_IN_S`. Weights are clipped to [0, 1] (a no-op by construction but for rare overlaps).

    Returns
    -------
    weights : (F, 52) float32 array, columns in :data:`makehuman.EXPRESSION_NAMES` order
    events : dict of lists (``syllables``: (centre s, rate Hz, viseme), ``smiles``, ``brows``,
        ``blinks``: (start s, duration s)), and ``blinks_per_min``
    """
    names, col, t, end, W = weight_grid(n_frames, rate)
    rng = seeded_rng(seed, 0x5BEE)
    # speech
    syllables, s = [], LEAD_IN_S + rng.uniform(0.0, 0.5)
    while s < end:
        length, r = rng.uniform(1.2, 3.5), rng.uniform(3.0, 6.0)
        c = s + 0.6 / r
        while c < s + length:
            v = list(VISEMES)[rng.choice(len(VISEMES), p=VISEME_P)]
            jaw = rng.uniform(0.15, 0.45)
            b = _bump(t, c, 0.6 / r)
            for name, lo, hi in VISEMES[v]:
                W[:, col[name]] += (jaw if name == "jawOpen" else 1.0) * rng.uniform(lo, hi) * b
            syllables.append((float(c), float(r), v))
            c += (1.0 + 0.15 * rng.uniform(-1.0, 1.0)) / r
        s = c + rng.uniform(0.4, 1.5)
    # smiles
    rng = seeded_rng(seed, 0x5A11)
    smiles = _poisson_events(rng, LEAD_IN_S, end, 0.08, (1.0, 3.0))
    for start, d in smiles:
        p = plateau(t, start, start + d, rng.uniform(0.25, 0.5)) * rng.uniform(0.3, 0.8)
        for side in ("Left", "Right"):
            a = 1.0 + 0.15 * rng.uniform(-1.0, 1.0)
            W[:, col[f"mouthSmile{side}"]] += a * p
            W[:, col[f"cheekSquint{side}"]] += 0.3 * a * p
    # brow raises
    rng = seeded_rng(seed, 0xB404)
    brows = _poisson_events(rng, LEAD_IN_S, end, 0.12, (0.4, 1.2))
    for start, d in brows:
        p = plateau(t, start, start + d, rng.uniform(0.15, 0.3))
        W[:, col["browInnerUp"]] += rng.uniform(0.3, 0.9) * p
        outer = rng.uniform(0.2, 0.8)
        for side in ("Left", "Right"):
            W[:, col[f"browOuterUp{side}"]] += outer * (1.0 + 0.1 * rng.uniform(-1.0, 1.0)) * p
    # blinks
    rng = seeded_rng(seed, 0xB11C)
    per_min = rng.uniform(10.0, 20.0)
    blinks, b = [], LEAD_IN_S + rng.uniform(0.0, 60.0 / per_min)
    while b < end:
        d = rng.uniform(0.10, 0.15)
        depth = rng.uniform(0.9, 1.0)
        shape = blink_shape(t, b, d)
        for side in ("Left", "Right"):
            W[:, col[f"eyeBlink{side}"]] += depth * shape
        blinks.append((float(b), float(d)))
        b += max(0.8, rng.gamma(4.0, 60.0 / per_min / 4.0))
    events = dict(syllables=syllables, smiles=[(float(a), float(d)) for a, d in smiles],
                  brows=[(float(a), float(d)) for a, d in brows], blinks=blinks, blinks_per_min=float(per_min))
    return np.clip(W, 0.0, 1.0).astype(np.float32), events


# --------------------------------------------------------------------------- rigid motion

def head_motion(seed: int, n_frames: int, rate: float = 60.0, *, yaw_deg: float = 4.0, pitch_deg: float = 3.0,
                roll_deg: float = 2.0, shift_mm: float = 3.0):
    """Natural small head motion in a capture volume: (F, 4, 4) head-to-world transforms.

    ``H(t) = PLACE @ T(pivot) Ry(yaw) Rx(pitch) Rz(roll) T(-pivot) + shift``: each angle and
    shift component a band-limited signal (:func:`usdface.simulators.capture.band_limited`,
    0.1-2 Hz, peaks ``yaw_deg``... over 10 s) about :data:`PIVOT_MM`; ``PLACE`` a fixed seeded
    placement of the head in the volume (yaw within +-30 degrees, the eyes at 1.5-1.75 m).
    """
    from usdface.simulators.capture import band_limited, rotation

    rng = seeded_rng(seed, 0x4EAD)
    t = np.arange(int(n_frames)) / float(rate)
    w = max(10.0, len(t) / float(rate))
    yaw = np.radians(band_limited(rng, t, yaw_deg, 0.1, 1.0, n=6, slope=1.5, window_s=w))
    pitch = np.radians(band_limited(rng, t, pitch_deg, 0.15, 2.0, n=8, window_s=w))
    roll = np.radians(band_limited(rng, t, roll_deg, 0.1, 2.0, n=8, window_s=w))
    shift = np.stack([band_limited(rng, t, shift_mm, 0.1, 1.5, n=6, window_s=w) for _ in range(3)], axis=1)
    R = rotation(yaw, pitch, roll)
    c = np.asarray(PIVOT_MM, float)
    H = np.zeros((len(t), 4, 4))
    H[:, :3, :3] = R
    H[:, :3, 3] = c - R @ c + shift
    H[:, 3, 3] = 1.0
    place = np.eye(4)
    place[:3, :3] = rotation(np.radians(rng.uniform(-30.0, 30.0)))
    place[:3, 3] = (rng.uniform(-300.0, 300.0), rng.uniform(1500.0, 1750.0), rng.uniform(-300.0, 300.0))
    return place @ H


def _apply(H, p):
    """``H[f] @ p[f]`` for (F, 4, 4) transforms and (F, N, 3) or (N, 3) points: (F, N, 3)."""
    return np.einsum("fij,f...j->f...i", H[:, :3, :3], np.broadcast_to(p, (len(H),) + np.shape(p)[-2:])) \
        + H[:, None, :3, 3]


# --------------------------------------------------------------------------- markers

def _segment_distance(p, a, b):
    """Distance of points (N, 3) to the segment ``a b``: (N,)."""
    ab = b - a
    s = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def stabiliser_guesses(f: dict) -> np.ndarray:
    """(5, 3) points near the rigid parts for :data:`STABILISERS` from the features ``f`` (name -> (3,)): the
    forehead 30 mm above the glabella and 25 mm to each side, the nose bridge 35 % of the way from the nasion
    to the pronasale, the temples 14 mm outside, 10 mm above and 22 mm behind each exocanthion; the caller
    takes each one's closest surface point."""
    guesses = [f["glabella"] + (-25.0, 30.0, 0.0), f["glabella"] + (25.0, 30.0, 0.0),
               f["nasion"] + 0.35 * (f["pronasale"] - f["nasion"])]
    for side, sgn in (("r", -1.0), ("l", 1.0)):
        e = f[f"exocanthion_{side}"]
        guesses.append(e + (sgn * 14.0, 10.0, -22.0))
    guesses = np.array(guesses)
    guesses[:2, 2] += 30.0  # in front of the forehead: the closest point is on its front, not under it
    return guesses


def place_markers(subject, seed: int, n_markers: int = 150, *, lid_margin_mm: float = 5.0,
                  lip_margin_mm: float = 2.5, stabiliser_clearance_mm: float = 10.0):
    """Marker positions on the subject's rest truth surface (head frame).

    Face markers: ``M001`` ... first one exactly at each feature of :data:`FEATURE_MARKERS`,
    then a farthest-point draw over a seeded 30 % of the face-region vertices, each pick
    maximising ``d_min / s(p)`` where ``d_min`` is the distance to the markers so far and the
    spacing ``s(p) = 0.45 + 0.55 smoothstep((d - 12) / 28)`` with ``d`` the distance to the
    nearest of the mouth (stomion) and the eyes' exocanthion-endocanthion midpoints: about
    twice as dense within 12 mm of them. Left out: vertices closer than ``lid_margin_mm``
    to an eyeball's globe (the lids), within ``lip_margin_mm`` of the lip contact line
    (cheilion - stomion - cheilion, it turns inward when the mouth opens), within
    ``stabiliser_clearance_mm`` of a stabiliser.

    Stabilisers (rigid parts): forehead 30 mm above the glabella and 25 mm to each side,
    the nose bridge 35 % of the way from the nasion to the pronasale, the temples 14 mm
    outside and 10 mm above each exocanthion, 22 mm behind it; each the closest point of
    the truth surface to that guess.

    Returns
    -------
    dict: ``names`` (M,) face marker names, ``vertex_rows`` (M, 3) int and ``vertex_weights``
    (M, 3) float (each marker a barycentric point of a truth triangle), ``rest`` (M, 3),
    ``features`` {feature: marker name}, ``stabilisers`` (K,) names, ``stabiliser_rest`` (K, 3).
    """
    from usdface.geometry.query import closest_points

    P, F, feats = np.asarray(subject.points, float), np.asarray(subject.faces), subject.features
    f = {k: np.asarray(v, float) for k, v in feats.items()}
    guesses = stabiliser_guesses(f)
    # features, exactly (they lie on the surface: their closest points are themselves), in one query
    names_f = list(FEATURE_MARKERS)
    _, tri, bary, near = closest_points(np.concatenate([guesses, [f[k] for k in names_f]]), P, F)
    stab, tri_f, bary_f = near[: len(guesses)], tri[len(guesses):], bary[len(guesses):]
    # candidates
    rng = seeded_rng(seed, 0x3A4C)
    cand = np.flatnonzero(subject.face_region > 0)
    q = P[cand]
    keep = np.ones(len(cand), bool)
    for e in subject.eyes.values():
        keep &= np.linalg.norm(q - e["center"], axis=1) > e["radius"] + lid_margin_mm
    lip = np.minimum(_segment_distance(q, f["cheilion_r"], f["stomion"]),
                     _segment_distance(q, f["stomion"], f["cheilion_l"]))
    keep &= lip > lip_margin_mm
    keep &= np.linalg.norm(q[:, None] - stab[None], axis=2).min(1) > stabiliser_clearance_mm
    keep &= rng.random(len(cand)) < 0.3
    cand, q = cand[keep], q[keep]
    centres = np.array([f["stomion"], 0.5 * (f["exocanthion_r"] + f["endocanthion_r"]),
                        0.5 * (f["exocanthion_l"] + f["endocanthion_l"])])
    d = np.linalg.norm(q[:, None] - centres[None], axis=2).min(1)
    x = np.clip((d - 12.0) / 28.0, 0.0, 1.0)
    spacing = 0.45 + 0.55 * x * x * (3.0 - 2.0 * x)
    chosen = [f[k] for k in names_f]
    dmin = np.linalg.norm(q[:, None] - np.array(chosen)[None], axis=2).min(1)
    picks = []
    for _ in range(int(n_markers) - len(names_f)):       # one pick per marker
        k = int(np.argmax(dmin / spacing))
        picks.append(k)
        dmin = np.minimum(dmin, np.linalg.norm(q - q[k], axis=1))
    # a picked vertex is the first corner (weight 1) of one of its triangles: the truth keeps that triangle
    v = cand[picks]
    owner = np.empty(len(P), np.int64)
    owner[F.ravel()[::-1]] = np.repeat(np.arange(len(F)), 3)[::-1]
    tv = F[owner[v]]
    tv = np.take_along_axis(tv, (np.argmax(tv == v[:, None], 1)[:, None] + np.arange(3)) % 3, 1)
    rows = np.concatenate([F[tri_f], tv])
    wts = np.concatenate([bary_f, np.tile([1.0, 0.0, 0.0], (len(picks), 1))])
    n = len(rows)
    names = [f"M{i + 1:03d}" for i in range(n)]
    rest = np.einsum("mk,mkj->mj", wts, P[rows])
    return dict(names=names, vertex_rows=rows, vertex_weights=wts, rest=rest,
                features={k: names[i] for i, k in enumerate(names_f)},
                stabilisers=list(STABILISERS), stabiliser_rest=stab)


def occlusion_gaps(seed: int, n_frames: int, n_markers: int, rate: float, per_s: float = 0.03,
                   duration_s=(0.05, 0.8), first_frame: int = 1):
    """Seeded occlusion gaps: (F, M) bool, True where a marker is missing.

    Per marker a Poisson number of gaps (``per_s`` per second), each of a uniform duration in
    ``duration_s``, starting uniformly at or after ``first_frame`` (the rest frame is complete).
    """
    rng = seeded_rng(seed, 0x6A75)
    F = int(n_frames)
    gap = np.zeros((F, n_markers), bool)
    span = max(F - first_frame, 0)
    counts = rng.poisson(per_s * span / rate, n_markers)
    for m, c in enumerate(counts):                   # per marker, a few gaps each
        if c == 0 or span == 0:
            continue
        start = first_frame + rng.integers(0, span, c)
        length = np.maximum(1, np.rint(rng.uniform(*duration_s, c) * rate)).astype(int)
        for s, n in zip(start, length):
            gap[s:s + n, m] = True
    return gap


def simulate_motion(seed: int = 0, n_frames: int = 600, rate: float = 60.0, *, n_markers: int = 150,
                    noise_mm: float = 0.2, gaps_per_s: float = 0.03, subject_seed: int | None = None,
                    truth_stride: int = 1, layout: str = "dense", take: str = "speech", styled: bool = False,
                    jaw: str = "hinge"):
    """A simulated facial motion capture with its ground truth.

    Parameters
    ----------
    seed : int
        Take seed (expression, head motion, marker layout, noise and gaps).
    n_frames : int, rate : float (Hz)
    n_markers : int
        Face markers (the stabilisers come on top).
    noise_mm : float
        Gaussian noise per axis of every observed marker position.
    gaps_per_s : float
        Occlusion gaps per marker per second.
    subject_seed : int, optional
        The subject (:func:`usdface.simulators.subject.subject_head`); default ``seed``.
    truth_stride : int
        Keep the truth surface every this many frames (1: all).
    layout : ``"dense"`` or ``"facial"``
        :func:`place_markers` (``n_markers`` spread over the face) or the real facial set of
        :func:`usdface.simulators.hardtake.facial_set` (36 face markers; ``n_markers`` is not used).
    take : ``"speech"`` or ``"strong"``
        :func:`expression_sequence` or the hard take's :func:`usdface.simulators.hardtake.strong_sequence`.
    styled : bool
        The subject performs the targets its own way (:func:`usdface.simulators.hardtake.identity_style`:
        per-identity gains, blends and a smooth spatial modulation); False: MakeHuman's deltas as they are.
    jaw : ``"hinge"`` or ``"target"``
        The true jaw (:mod:`usdface.simulators.jaw`: the ``jawOpen`` weight turns the mandible about the
        subject's own condyles and glides them, the skin following by its share; recorded per frame) or
        MakeHuman's ``jawOpen`` vertex delta (no hinge, no jaw truth).

    Returns
    -------
    dict: ``names`` (M + K,) marker names (face markers, then stabilisers), ``markers``
    (F, M + K, 3) float32 observed world positions (NaN: gap), ``markers_true`` (F, M + K, 3)
    float32 noise-free, gap-free world positions, ``markers_head`` (F, M + K, 3) float32 the
    same in the head frame, ``head_to_world`` (F, 4, 4), ``weights`` (F, 52) float32,
    ``weight_names``, ``events``, ``face_index`` (N,) truth-vertex indices of the face region and
    of the markers' triangles, ``in_region`` (N,) bool (False: only a marker's triangle's),
    ``face_triangles`` (T, 3) triangles among them, ``truth_frames`` (G,) frame indices and
    ``truth_points`` (G, N, 3) float32 true surface in the head frame, ``map`` (the map.json
    dict), ``subject``, ``rate``, and with the true jaw ``jaw``: ``theta`` (F,) radians, ``glide`` (F,) mm,
    ``chin`` (F, 3) the mandible's pogonion (head frame), ``condyles`` (2, 3), ``axis``, ``glide_dir``, ``pivot``
    (3,), ``theta_1`` (the angle at ``jawOpen`` 1).
    """
    # over 80 lines, kept whole: the take's steps in order over the same frame arrays
    import scipy.sparse as sp

    from usdface.simulators.subject import subject_head

    from usdface.simulators import hardtake

    if layout not in ("dense", "facial") or take not in ("speech", "strong") or jaw not in ("hinge", "target"):
        raise ValueError(f"simulate_motion: layout {layout!r} / take {take!r} / jaw {jaw!r}")
    subj = subject_head(int(seed if subject_seed is None else subject_seed))
    head = makehuman.load_head()
    n_skin = subj.truth_operator.shape[1]
    W, events = (expression_sequence if take == "speech" else hardtake.strong_sequence)(seed, n_frames, rate)
    basis = head.expression_basis()[:, :n_skin]                  # (52, n_skin, 3)
    ctrl = np.asarray(subj.control_points[:n_skin], float)
    L = subj.truth_operator
    true_jaw = None
    if jaw == "hinge":
        basis, W_lin, true_jaw = _hinge_jaw(subj, basis, ctrl, W)
    else:
        W_lin = W
    if styled:
        basis = hardtake.identity_style(subj.seed, basis, ctrl)
    if true_jaw is not None:                                     # the mandible's three fields after the style's
        basis = np.concatenate([basis, true_jaw.pop("fields")])
    used = np.flatnonzero(W_lin.any(0))
    # markers: barycentric rows on the truth mesh -> one operator from the control points
    if layout == "dense":
        lay = place_markers(subj, seed, n_markers)
    else:
        from usdface.geometry.query import closest_points

        guesses = stabiliser_guesses({k: np.asarray(v, float) for k, v in subj.features.items()})
        stab_rest = closest_points(guesses, np.asarray(subj.points, float), np.asarray(subj.faces))[3]
        lay = hardtake.facial_set(subj, (STABILISERS, stab_rest))
    M = len(lay["names"])
    B = sp.csr_matrix((lay["vertex_weights"].ravel(), (np.repeat(np.arange(M), 3), lay["vertex_rows"].ravel())),
                      shape=(M, L.shape[0]))
    K = (B @ L).tocsr()
    Bu = basis[used].transpose(1, 0, 2).reshape(n_skin, -1)      # (n_skin, U*3)
    mk_rest = K @ ctrl
    mk_basis = (K @ Bu).reshape(M, len(used), 3)
    head_pos = mk_rest[None] + (W_lin[:, used].astype(float) @ mk_basis.transpose(1, 0, 2).reshape(len(used), M * 3)
                                ).reshape(len(W), M, 3)
    stab = np.broadcast_to(lay["stabiliser_rest"], (len(W),) + lay["stabiliser_rest"].shape)
    head_all = np.concatenate([head_pos, stab], axis=1)
    H = head_motion(seed, n_frames, rate)
    world = _apply(H, head_all)
    # observation: noise and gaps (>= 3 stabilisers present in every frame)
    rng = seeded_rng(seed, 0x0B5E)
    obs = world + rng.normal(0.0, noise_mm, world.shape)
    gap = occlusion_gaps(seed, len(W), world.shape[1], rate, gaps_per_s)
    st = gap[:, M:]
    short = st.sum(1) > len(STABILISERS) - 3
    for fr in np.flatnonzero(short):                             # rare frames: restore the first missing ones
        missing = np.flatnonzero(st[fr])
        st[fr, missing[: int(st[fr].sum()) - (len(STABILISERS) - 3)]] = False
    obs[gap] = np.nan
    # the truth surface on the face region
    # (plus the triangles the markers sit on: the mouth corners' lie just outside the face region)
    face = np.union1d(np.flatnonzero(subj.face_region > 0), lay["vertex_rows"].ravel())
    Lf = L[face]
    rest_f = Lf @ ctrl
    # (U, N * 3) float32: the truth is float32 anyway, and this is the one large product
    basis_f = (Lf @ Bu).reshape(len(face), len(used), 3).transpose(1, 0, 2).reshape(len(used), len(face) * 3)
    basis_f, rest_f = basis_f.astype(np.float32), rest_f.astype(np.float32).ravel()
    frames = np.arange(0, len(W), max(1, int(truth_stride)))
    truth = np.empty((len(frames), len(face), 3), np.float32)
    for i in range(0, len(frames), 64):                          # chunks of frames
        fr = frames[i:i + 64]
        truth[i:i + 64] = (rest_f + W_lin[fr][:, used].astype(np.float32) @ basis_f).reshape(len(fr), len(face), 3)
    remap = np.full(len(subj.points), -1)
    remap[face] = np.arange(len(face))
    tris = remap[subj.faces]
    tris = tris[(tris >= 0).all(1)]
    names = lay["names"] + lay["stabilisers"]
    mapping = {"features": dict(lay["features"]), "stabilise": list(lay["stabilisers"]), "ignore": [],
               "rest_frame": 0, "units": "mm"}
    return dict(names=names, markers=obs.astype(np.float32), markers_true=world.astype(np.float32),
                markers_head=head_all.astype(np.float32), gaps=gap, head_to_world=H, weights=W,
                weight_names=makehuman.EXPRESSION_NAMES, events=events, face_index=face, face_triangles=tris,
                in_region=subj.face_region[face] > 0,
                truth_frames=frames, truth_points=truth, map=mapping, subject=subj, rate=float(rate),
                layout=lay, noise_mm=float(noise_mm), jaw=true_jaw)


def _hinge_jaw(subj, basis, ctrl, W):
    """The true jaw in the linear model: ``basis`` (52, n, 3) with ``jawOpen``'s delta zeroed (the style, if any,
    still blends the other targets into its row; its gain and spatial modulation of the jaw's own delta, and the
    jaw's share blended into ``mouthLowerDown``, no longer apply: the identity's jaw is its own hinge, opening
    and share instead), the weights (F, 55) with the mandible's three
    (:func:`usdface.simulators.jaw.hinge_weights`) after the 52, and the jaw's record (its ``fields`` (3, n, 3)
    for the caller to append after the style)."""
    from usdface.simulators import jaw as simjaw

    j = makehuman.EXPRESSION_NAMES.index("jawOpen")
    hinge = simjaw.true_hinge(subj.features, subj.seed)
    delta = basis[j].copy()
    pog = np.asarray(subj.features["pogonion"], float)
    row = int(np.argmin(np.linalg.norm(np.asarray(subj.points) - pog, axis=1)))
    reach = float(np.linalg.norm(subj.truth_operator[row] @ delta))
    theta_1 = simjaw.opening_angle(pog, reach, hinge)
    share = simjaw.jaw_share(ctrl, delta, theta_1, hinge)
    # the chin's soft tissue rides on the bone: the share relative to the pogonion's (MakeHuman's straight
    # delta is a chord of another arc, so its projection there falls a little short of 1)
    share = np.minimum(1.0, share / max(float((subj.truth_operator[row] @ share)[0]), 0.5))
    basis = basis.copy()
    basis[j] = 0.0
    theta = theta_1 * W[:, j].astype(np.float64)
    glide = simjaw.glide_of(theta, theta_1, hinge)
    W_lin = np.concatenate([W.astype(np.float64), simjaw.hinge_weights(theta, glide)], axis=1)
    rec = dict(hinge, theta=theta, glide=glide, chin=simjaw.rigid(pog[None], theta, glide, hinge)[:, 0],
               theta_1=float(theta_1), reach_mm=reach, fields=simjaw.hinge_fields(ctrl, share, hinge), share=share)
    return basis, W_lin, rec


# --------------------------------------------------------------------------- writers

def write_truth(path, sim: dict) -> pathlib.Path:
    """The ground truth as an ``.npz`` (uncompressed; atomic).

    Arrays: ``truth_points`` (G, N, 3) float32 head frame, ``truth_frames`` (G,),
    ``face_index`` (N,) into the subject's truth skin (the face region and the markers' triangles),
    ``in_region`` (N,) bool (the face region proper: excludes the eye openings and the mouth's inside), ``face_triangles`` (T, 3) into the N points,
    ``markers_true`` (F, M, 3) float32 world (noise-free), ``markers_head`` (F, M, 3) float32,
    ``marker_names`` (M,), ``head_to_world`` (F, 4, 4) float64, ``weights`` (F, 52) float32,
    ``weight_names`` (52,), ``gaps`` (F, M) bool, ``rate``, ``subject_seed``, ``noise_mm``, ``meta`` (JSON:
    units, frames, the events), and with the true jaw ``jaw_theta_deg`` (F,), ``jaw_glide_mm`` (F,), ``jaw_chin``
    (F, 3) the mandible's pogonion (head frame), ``jaw_condyles`` (2, 3) left then right, ``jaw_glide_dir`` (3,).
    """
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    meta = dict(units="mm", frames="truth_points, markers_head: head frame (origin between the eyes, Y up, "
                "face +Z, X = subject's left); markers_true: world = head_to_world @ head",
                events=sim["events"], rest_frame=0)
    with open(tmp, "wb") as fh:
        np.savez(fh, truth_points=sim["truth_points"], truth_frames=sim["truth_frames"],
                 face_index=sim["face_index"].astype(np.int32), in_region=sim["in_region"], face_triangles=sim["face_triangles"].astype(np.int32),
                 markers_true=sim["markers_true"], markers_head=sim["markers_head"],
                 marker_names=np.asarray(sim["names"]), head_to_world=sim["head_to_world"], weights=sim["weights"],
                 weight_names=np.asarray(sim["weight_names"]), gaps=sim["gaps"], rate=np.float64(sim["rate"]),
                 subject_seed=np.int64(sim["subject"].seed), noise_mm=np.float64(sim["noise_mm"]),
                 meta=np.asarray(json.dumps(meta)), **_jaw_arrays(sim.get("jaw")))
    os.replace(tmp, path)
    return path


def _jaw_arrays(jaw) -> dict:
    if jaw is None:
        return {}
    return {"jaw_theta_deg": np.degrees(jaw["theta"]), "jaw_glide_mm": jaw["glide"], "jaw_chin": jaw["chin"],
            "jaw_condyles": jaw["condyles"], "jaw_glide_dir": jaw["glide_dir"]}


def write_map(path, sim: dict) -> pathlib.Path:
    """The marker map (``usdface/io/markers.py``'s ``read_marker_map`` layout) as JSON (atomic)."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(sim["map"], indent=1) + "\n")
    os.replace(tmp, path)
    return path


def _write_c3d_min(path, names, positions, rate: float, units: str = "mm") -> pathlib.Path:
    """A minimal C3D writer (ezc3d): POINT:LABELS, POINT:RATE, POINT:UNITS; gaps (NaN) as residual -1 at 0.

    Stands in until ``usdface.io.markers.write_c3d`` lands (the lead switches to it).

    Parameters
    ----------
    positions : (F, M, 3) float array, millimetres (``units``), NaN = gap
    """
    import ezc3d

    path = pathlib.Path(path)
    P = np.asarray(positions, np.float64)
    gap = np.isnan(P).any(2)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate)]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(str(n) for n in names)
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    pts = np.ones((4, P.shape[1], P.shape[0]))
    pts[:3] = np.where(gap[..., None], 0.0, P).transpose(2, 1, 0)
    pts[3] = np.where(gap.T, 0.0, 1.0)
    c["data"]["points"] = pts
    c["data"]["meta_points"] = {"residuals": np.where(gap.T, -1.0, 0.0)[None],
                                "camera_masks": np.zeros((7, P.shape[1], P.shape[0]), bool)}
    tmp = path.with_name(path.name + ".tmp.c3d")
    c.write(str(tmp))
    os.replace(tmp, path)
    return path
