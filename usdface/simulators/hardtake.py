"""The hard facial take: a real marker layout, strong expressions, and expressions that differ per identity.

The dense simulator (:func:`usdface.simulators.motion.place_markers`, :func:`~usdface.simulators.motion.
expression_sequence`) flatters the motion stage: 150 markers spread over the whole face (off the hard places),
speech-sized motion, and every identity performing the same MakeHuman deltas. A real capture is none of that.
This module makes the take of issue 23:

* :func:`facial_set`: about 40 markers where facial capture sets put them (brows, forehead, nose, cheeks,
  nasolabial folds, lips, mouth corners, the chin's front, the jaw line), each placed from the subject's own
  features, so it lands on every identity's anatomy; **none under the chin, none on the lids** (the regions a
  sparse set leaves to the deformation), plus the dense simulator's five stabilisers;
* :func:`strong_sequence`: held, ramped expressions at the extremes a performer reaches: the jaw open 35 mm
  (MakeHuman's ``jawOpen`` at 0.95: the pogonion drops 37 mm at 1), brows raised 12-15 mm (its brow targets
  raise the brow 4.7-6.3 mm at 1; a full raise is driven at 2.2-2.6, the one place the take leaves ARKit's
  [0, 1]), a cheek puff, a nose wrinkle, a lip pucker, a wide smile with cheek squint, surprise (jaw and
  brows), and blinks between them;
* :func:`identity_style`: each identity performs an expression its own way: per target a gain
  ``U(0.85, 1.15)``, a blend of a related target (``U(0, 0.25)`` of it: the jaw opening pulls the lower lip
  down for one person more than another) and a smooth spatial modulation of the delta field
  (``1 + 0.25 n(x)``, ``n`` a sum of three random plane waves of 60-140 mm wavelength, in [-1, 1]), so a
  capture of one person played on another is not the other's truth by construction (the same deltas on every
  identity favour plain similarity retargeting).
"""

from __future__ import annotations

import numpy as np

from usdface.simulators import makehuman

#: Face markers of :func:`facial_set`, Plug-in Gait-style names (upper case; L/R the subject's left/right)
#: and the usdface feature each one sits on exactly (None: placed from features, see :func:`_guesses`).
FACIAL_MARKERS = (
    ("GLAB", "glabella"), ("FORE", None), ("LFOR", None), ("RFOR", None),
    ("LBRI", "brow_inner_l"), ("RBRI", "brow_inner_r"), ("LBRM", None), ("RBRM", None),
    ("LBRO", "brow_outer_l"), ("RBRO", "brow_outer_r"),
    ("NOSE", "pronasale"), ("LNOS", "alare_l"), ("RNOS", "alare_r"), ("SNOS", "subnasale"),
    ("LCHL", None), ("RCHL", None), ("LCHK", None), ("RCHK", None), ("LCHB", "zygion_l"), ("RCHB", "zygion_r"),
    ("LNLB", None), ("RNLB", None),
    ("LMTH", "cheilion_l"), ("RMTH", "cheilion_r"), ("ULIP", "labiale_superius"), ("LLIP", "labiale_inferius"),
    ("LULP", None), ("RULP", None), ("LLLP", None), ("RLLP", None),
    ("CHIN", "pogonion"), ("MNTL", None), ("LJAW", "gonion_l"), ("RJAW", "gonion_r"), ("LJWM", None), ("RJWM", None),
)
#: The lid exclusion: no face marker within this distance of an eyeball's globe (mm).
LID_CLEARANCE_MM = 5.0


def _guesses(f: dict) -> dict:
    """name -> (3,) a point near the surface for the markers of :data:`FACIAL_MARKERS` not on a feature, from the
    features ``f`` (name -> (3,), head frame: Y up, face +Z, X the subject's left); each is projected onto the
    surface by the caller."""
    up, fwd = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    out = {"FORE": f["glabella"] + 40.0 * up + 2.0 * fwd}
    for s, S, x in (("l", "L", 1.0), ("r", "R", -1.0)):
        brow_mid = 0.5 * (f[f"brow_inner_{s}"] + f[f"brow_outer_{s}"])
        eye_mid = 0.5 * (f[f"endocanthion_{s}"] + f[f"exocanthion_{s}"])
        out[f"{S}FOR"] = brow_mid + 24.0 * up + 6.0 * fwd
        out[f"{S}BRM"] = brow_mid + 2.0 * up + 4.0 * fwd
        out[f"{S}CHL"] = eye_mid - 19.0 * up + 4.0 * fwd          # the infraorbital cheek, below the lower lid
        out[f"{S}CHK"] = 0.5 * (f[f"zygion_{s}"] + f[f"cheilion_{s}"]) + 18.0 * fwd
        out[f"{S}NLB"] = 0.5 * (f[f"alare_{s}"] + f[f"cheilion_{s}"]) + 6.0 * x * np.array([1.0, 0, 0]) + 3.0 * fwd
        out[f"{S}ULP"] = 0.5 * (f["labiale_superius"] + f[f"cheilion_{s}"]) + 1.0 * up + 2.0 * fwd
        out[f"{S}LLP"] = 0.5 * (f["labiale_inferius"] + f[f"cheilion_{s}"]) - 1.0 * up + 2.0 * fwd
        out[f"{S}JWM"] = 0.5 * (f[f"gonion_{s}"] + f["pogonion"]) + 8.0 * fwd
    out["MNTL"] = 0.5 * (f["labiale_inferius"] + f["pogonion"]) + 4.0 * fwd
    return out


def facial_set(subject, stabilisers) -> dict:
    """The facial marker layout on ``subject``'s rest truth surface (head frame), in the layout of
    :func:`usdface.simulators.motion.place_markers`' result.

    Each marker of :data:`FACIAL_MARKERS` is its feature's exact point, or the closest surface point to its
    feature-built guess (:func:`_guesses`); a guess that lands within :data:`LID_CLEARANCE_MM` of an eyeball's
    globe is moved down the face until it is clear (the infraorbital markers on a small face). ``stabilisers``
    is ``(names, rest (K, 3))``, the dense simulator's five.

    Returns dict ``names`` (M,), ``vertex_rows`` (M, 3), ``vertex_weights`` (M, 3), ``rest`` (M, 3),
    ``features`` {feature: marker}, ``stabilisers``, ``stabiliser_rest``.
    """
    from usdface.geometry.query import closest_points

    P, F = np.asarray(subject.points, np.float64), np.asarray(subject.faces)
    f = {k: np.asarray(v, np.float64) for k, v in subject.features.items()}
    guesses = _guesses(f)
    names = [n for n, _ in FACIAL_MARKERS]
    want = np.array([f[feat] if feat else guesses[n] for n, feat in FACIAL_MARKERS])
    eyes = [(np.asarray(e["center"], np.float64), float(e["radius"])) for e in subject.eyes.values()]
    for _ in range(8):  # a few steps down the face at most
        _, tri, bary, near = closest_points(want, P, F)
        close = np.zeros(len(want), bool)
        for c, r in eyes:
            close |= np.linalg.norm(near - c, axis=1) < r + LID_CLEARANCE_MM
        if not close.any():
            break
        want[close] = near[close] - np.array([0.0, 3.0, 0.0])
    else:
        from usdface.errors import UsdFaceError

        raise UsdFaceError(f"the facial marker set: marker {names[int(np.flatnonzero(close)[0])]} stays within "
                           f"{LID_CLEARANCE_MM:g} mm of an eyeball (a subject with unusual eyes?)")
    rows = F[tri]
    rest = np.einsum("mk,mkj->mj", bary, P[rows])
    return dict(names=names, vertex_rows=rows, vertex_weights=bary, rest=rest,
                features={feat: n for n, feat in FACIAL_MARKERS if feat}, stabilisers=list(stabilisers[0]),
                stabiliser_rest=np.asarray(stabilisers[1], np.float64))


#: The hard take's expressions: name -> targets and their weights at the expression's peak.
EXPRESSIONS = {
    "jaw_open": {"jawOpen": 0.95, "mouthLowerDownLeft": 0.3, "mouthLowerDownRight": 0.3},
    "brows_up": {"browInnerUp": 2.6, "browOuterUpLeft": 2.2, "browOuterUpRight": 2.2, "eyeWideLeft": 0.4,
                 "eyeWideRight": 0.4},
    "cheek_puff": {"cheekPuff": 1.0, "mouthClose": 0.3},
    "nose_wrinkle": {"noseSneerLeft": 1.0, "noseSneerRight": 1.0, "mouthUpperUpLeft": 0.4, "mouthUpperUpRight": 0.4,
                     "browDownLeft": 0.5, "browDownRight": 0.5},
    "pucker": {"mouthPucker": 1.0, "mouthFunnel": 0.3},
    "smile": {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0, "cheekSquintLeft": 0.8, "cheekSquintRight": 0.8},
    "surprise": {"jawOpen": 0.6, "browInnerUp": 2.4, "browOuterUpLeft": 2.0, "browOuterUpRight": 2.0},
}


def strong_sequence(seed: int, n_frames: int, rate: float = 60.0):
    """The hard take's expression weights (F, 52) float32 (columns in :data:`makehuman.EXPRESSION_NAMES`
    order) and its events.

    After the neutral lead-in (``motion.LEAD_IN_S``), every expression of :data:`EXPRESSIONS` once in a seeded
    order, then again in another while frames remain: each a plateau (raised-cosine ramps of 0.35-0.6 s: a
    35 mm jaw opening peaks near 150 mm/s, 2.5 mm a frame at 60 Hz,
    held 0.4-0.9 s) at 0.9-1.0 of its peak weights, 0.15-0.5 s apart; blinks (``eyeBlink`` 0.95-1, 120-150
    ms) every 1.5-3 s, between and during expressions.

    Returns ``(weights, events)``; events: ``expressions`` (name, start s, end s), ``blinks`` (start s,
    duration s).
    """
    from usdface.simulators.motion import LEAD_IN_S, blink_shape, plateau, seeded_rng, weight_grid

    names, col, t, end, W = weight_grid(n_frames, rate)
    rng = seeded_rng(seed, 0x4A4D)
    done, s = [], LEAD_IN_S + rng.uniform(0.1, 0.3)
    while s < end:
        for k in rng.permutation(len(EXPRESSIONS)):  # a loop over the expressions of one round
            name = list(EXPRESSIONS)[k]
            ramp, hold = rng.uniform(0.35, 0.6), rng.uniform(0.4, 0.9)
            if s + 2 * ramp + hold > end:
                s = end
                break
            p = plateau(t, s, s + 2 * ramp + hold, ramp) * rng.uniform(0.9, 1.0)
            for target, w in EXPRESSIONS[name].items():
                W[:, col[target]] += w * p
            done.append((name, float(s), float(s + 2 * ramp + hold)))
            s += 2 * ramp + hold + rng.uniform(0.15, 0.5)
    rng = seeded_rng(seed, 0xB11D)
    blinks, b = [], LEAD_IN_S + rng.uniform(0.5, 1.5)
    while b < end:
        d = rng.uniform(0.12, 0.15)
        shape = blink_shape(t, b, d) * rng.uniform(0.95, 1.0)
        for side in ("Left", "Right"):
            W[:, col[f"eyeBlink{side}"]] += shape
        blinks.append((float(b), float(d)))
        b += rng.uniform(1.5, 3.0)
    W[:, [col["eyeBlinkLeft"], col["eyeBlinkRight"]]] = np.clip(W[:, [col["eyeBlinkLeft"], col["eyeBlinkRight"]]],
                                                                0.0, 1.0)
    return W.astype(np.float32), {"expressions": done, "blinks": blinks}


#: Related targets an identity blends into each other (:func:`identity_style`): each pair both ways.
BLENDS = (("jawOpen", "mouthLowerDownLeft"), ("jawOpen", "mouthLowerDownRight"), ("browInnerUp", "browOuterUpLeft"),
          ("browInnerUp", "browOuterUpRight"), ("mouthSmileLeft", "cheekSquintLeft"),
          ("mouthSmileRight", "cheekSquintRight"), ("noseSneerLeft", "mouthUpperUpLeft"),
          ("noseSneerRight", "mouthUpperUpRight"), ("mouthPucker", "mouthFunnel"), ("cheekPuff", "mouthPucker"))


def identity_style(subject_seed: int, basis, points):
    """The expression deltas as identity ``subject_seed`` performs them: ``basis`` (T, N, 3) (the 52 targets'
    deltas at the N control points ``points`` (N, 3), head frame) with, per target t,

        B'_t(x) = (1 + 0.25 n_t(x)) (g_t B_t(x) + sum_u b_tu B_u(x)),

    ``g_t ~ U(0.85, 1.15)`` its gain, ``b_tu ~ U(0, 0.25)`` for the related targets u of :data:`BLENDS`, and
    ``n_t(x)`` in [-1, 1], the mean of three plane waves ``cos(2 pi k.x / lambda + phi)`` (random directions,
    ``lambda ~ U(60, 140)`` mm): a smooth field over the face, so the expression's shape, not only its size,
    differs from one person to the next. Returns (T, N, 3) float64."""
    from usdface.simulators.motion import seeded_rng

    names = makehuman.EXPRESSION_NAMES
    col = {n: i for i, n in enumerate(names)}
    B = np.asarray(basis, np.float64)
    X = np.asarray(points, np.float64)
    rng = seeded_rng(subject_seed, 0x571E)
    gain = rng.uniform(0.85, 1.15, len(names))
    mix = np.diag(gain)
    for a, b in BLENDS:
        mix[col[a], col[b]] = rng.uniform(0.0, 0.25)
        mix[col[b], col[a]] = rng.uniform(0.0, 0.25)
    out = np.einsum("tu,unk->tnk", mix, B)
    k = rng.normal(size=(len(names), 3, 3))
    k /= np.linalg.norm(k, axis=2, keepdims=True)
    lam = rng.uniform(60.0, 140.0, (len(names), 3))
    phase = rng.uniform(0.0, 2 * np.pi, (len(names), 3))
    waves = np.cos(2 * np.pi * np.einsum("twk,nk->twn", k, X) / lam[..., None] + phase[..., None]).mean(axis=1)
    return out * (1.0 + 0.25 * waves)[..., None]
