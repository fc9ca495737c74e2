"""Eye and lid animation: saccades between fixations, vergence, Listing's law, blinks, lid angles.

Pure functions on numpy arrays; the gaze stage (``usdface/eyes/stage.py``) turns the arrays into
time samples on the eye prims. Angles are degrees unless a name says radians; lengths millimetres;
times seconds. Directions are unit vectors in the head frame (Y up, the face looks down +Z, the
subject's left is +X) unless a docstring says eye-local.

The model, step by step:

1. Fixation targets: a seeded walk whose step sizes (saccade amplitudes) follow the measured
   distribution of natural saccades, kept inside the oculomotor range; or points given by the caller.
2. Fixation durations: a dead time plus an exponential wait (Harris et al. 1988).
3. Saccade timing from the main sequence: duration D = d A + D0 (Carpenter 1988) and peak velocity
   Vp = Vmax (1 - exp(-A / C)) (Baloh et al. 1975); the velocity profile is an asymmetric bell
   (a Beta density in normalised time) whose peak/mean ratio Q = Vp D / A and skewness are those
   two laws give, so the generated motion reproduces both main sequences at once.
4. Each eye turns to its own target direction from its own centre (vergence); every frame's eye
   rotation is the Listing rotation of that direction (no torsion).
5. Blinks: log-normal inter-blink intervals at the rate Bentivoglio et al. (1997) measured for the
   task; a fast closing and slower opening.
6. Lid angles: the upper lid follows the gaze's elevation, the lower lid less; in a blink both move
   to a meeting angle; never beyond the physical range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from usdface.geometry.eyelids import LidParams  # noqa: F401 (the lids' kinematics, shared with motion)

# --------------------------------------------------------------------------------------------
# Saccades
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SaccadeStats:
    """Statistics of fixations and saccades (defaults cited field by field).

    Attributes
    ----------
    duration_slope_s_per_deg, duration_intercept_s : float
        Main-sequence duration D = slope * A + intercept: 2.2 ms/deg and 21 ms (Carpenter 1988,
        "Movements of the Eyes"; Lee, Badler & Badler 2002 "Eyes Alive" quote d = 2-2.7 ms/deg,
        D0 = 20-30 ms; Baloh et al. 1975 measured 2.7 ms/deg).
    peak_velocity_max_deg_s, peak_velocity_scale_deg : float
        Peak velocity Vp = Vmax (1 - exp(-A / C)), the saturating exponential of Baloh, Sills,
        Kumley & Honrubia 1975 (Neurology 25:1065) and Bahill, Clark & Stark 1975, with Vmax in the
        published 500-700 deg/s. Vmax = 650 deg/s and C = 9 deg are chosen so that, together with
        the duration law, Q = Vp D / A stays within 1.55-1.9 for 0.5-60 deg, the measured
        peak/mean velocity ratio of 1.5-2 (Harwood, Mezey & Harris 1999; Garbutt et al. 2003).
        (C = 14 deg with Vmax <= 700 deg/s gives Q < 1 for A < 2 deg, which no motion can have.)
    acceleration_time_s : float
        Time from onset to peak velocity, about constant (Becker 1991), with the acceleration
        phase a third of the duration for large saccades (Baloh et al. 1975; Van Opstal & Van
        Gisbergen 1987 relate skewness to duration): skew = clip(t_acc / D, 1/3, 1/2). 20 ms.
    amplitude_shape, amplitude_scale_deg : float
        Saccade amplitudes ~ Gamma(shape, scale), fitted here to Malinov, Epelboim, Herst &
        Steinman 2000 (Vision Res 40:2083: 83 % of natural saccades < 15 deg, 53 % < 5 deg),
        consistent with Bahill, Adler & Stark 1975 ("Most naturally occurring human saccades have
        magnitudes of 15 degrees or less"). Gamma(0.643, 12.56) meets both fractions exactly.
    amplitude_min_deg, amplitude_max_deg : float
        Truncation: 1 deg (smaller ones are microsaccades, not modelled) and 30 deg (natural
        saccades stay within about 30 deg without head movement: Lebedev et al. 1996).
    fixation_dead_time_s, fixation_mean_s : float
        Fixation duration = dead time + Exponential(mean - dead time): Harris, Hainline, Abramov,
        Lemerise & Camenzuli 1988 found fixation durations "basically exponential" after a
        refractory period; the 0.1 s dead time is the saccadic dead time of 80-100 ms (Becker &
        Juergens 1979); the 0.33 s mean is scene viewing (Rayner 1998; reading 0.225 s).
    range_yaw_deg, range_pitch_deg : float
        Half-widths of the elliptical range of eye-in-head directions the walk stays in (a choice:
        most natural gaze shifts larger than this are made with the head).
    distance_mm : float
        Distance of random fixation targets from the cyclopean eye: 1000 mm, a conversation
        partner (a choice).
    """

    duration_slope_s_per_deg: float = 0.0022
    duration_intercept_s: float = 0.021
    peak_velocity_max_deg_s: float = 650.0
    peak_velocity_scale_deg: float = 9.0
    acceleration_time_s: float = 0.020
    amplitude_shape: float = 0.643
    amplitude_scale_deg: float = 12.56
    amplitude_min_deg: float = 1.0
    amplitude_max_deg: float = 30.0
    fixation_dead_time_s: float = 0.10
    fixation_mean_s: float = 0.33
    range_yaw_deg: float = 30.0
    range_pitch_deg: float = 22.0
    distance_mm: float = 1000.0


def main_sequence(amplitude_deg, stats: SaccadeStats = SaccadeStats()):
    """Duration (s) and peak velocity (deg/s) of saccades of the given amplitudes.

    D = d A + D0 (Carpenter 1988) and Vp = Vmax (1 - exp(-A / C)) (Baloh et al. 1975).

    Parameters
    ----------
    amplitude_deg : (N,) float array

    Returns
    -------
    duration_s : (N,) float array
    peak_velocity_deg_s : (N,) float array
    """
    a = np.asarray(amplitude_deg, dtype=np.float64)
    duration = stats.duration_slope_s_per_deg * a + stats.duration_intercept_s
    peak = stats.peak_velocity_max_deg_s * (1.0 - np.exp(-a / stats.peak_velocity_scale_deg))
    return duration, peak


def _beta_peak(a, b):
    """The Beta(a, b) density at its mode, (N,) for (N,) a, b > 1."""
    mode = (a - 1.0) / (a + b - 2.0)
    log_pdf = (a - 1.0) * np.log(mode) + (b - 1.0) * np.log1p(-mode) - special.betaln(a, b)
    return np.exp(log_pdf)


def velocity_profile(q_ratio, skew):
    """Beta shape parameters of a bell-shaped saccade velocity profile.

    In normalised time s = (t - onset) / D the velocity is A/D * Beta(s; a, b): it starts and ends
    at rest, peaks at s = skew (the mode, (a-1)/(a+b-2)) and its peak over its mean is q_ratio
    (the Beta density at its mode). Position is the regularised incomplete beta function. Solved
    by bisection on n = a + b - 2 (the peak grows monotonically with n at a fixed mode).

    Parameters
    ----------
    q_ratio : (N,) float array, peak velocity / mean velocity, > 1 (1 is constant velocity; 1.5 a
        symmetric parabola, 1.875 minimum jerk; the main sequence here gives 1.55-1.95).
    skew : (N,) float array in (0, 1), time of peak velocity / duration.

    Returns
    -------
    a, b : (N,) float arrays, both > 1.
    """
    q = np.asarray(q_ratio, dtype=np.float64)
    m = np.asarray(skew, dtype=np.float64)
    lo = np.full(q.shape, 1e-3)
    hi = np.full(q.shape, 200.0)
    for _ in range(60):  # 60 halvings: n to 1e-16 relative; vectorised over saccades
        n = 0.5 * (lo + hi)
        above = _beta_peak(1.0 + m * n, 1.0 + (1.0 - m) * n) > q
        hi = np.where(above, n, hi)
        lo = np.where(above, lo, n)
    n = 0.5 * (lo + hi)
    return 1.0 + m * n, 1.0 + (1.0 - m) * n


def direction_from_angles(yaw_deg, pitch_deg):
    """Unit directions (..., 3) for yaw (about +Y, toward +X) and pitch (toward +Y), degrees."""
    yaw = np.radians(yaw_deg)
    pitch = np.radians(pitch_deg)
    return np.stack([np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)], axis=-1)


def angles_from_direction(directions):
    """Yaw and pitch in degrees, each (...,), of unit directions (..., 3) (inverse of direction_from_angles)."""
    d = np.asarray(directions, dtype=np.float64)
    yaw = np.degrees(np.arctan2(d[..., 0], d[..., 2]))
    pitch = np.degrees(np.arcsin(np.clip(d[..., 1], -1.0, 1.0)))
    return yaw, pitch


def _angle_between(u, v):
    """Angle in radians between unit vectors u and v, (...,), accurate near 0 and pi."""
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1))


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _slerp(u0, u1, p):
    """Great-circle interpolation between unit vectors u0, u1 (N,3) at fractions p (N,)."""
    omega = _angle_between(u0, u1)
    small = omega < 1e-9
    sin_omega = np.where(small, 1.0, np.sin(omega))
    w0 = np.where(small, 1.0 - p, np.sin((1.0 - p) * omega) / sin_omega)
    w1 = np.where(small, p, np.sin(p * omega) / sin_omega)
    return _unit(w0[:, None] * u0 + w1[:, None] * u1)


def _random_walk(rng, count, stats, center_yaw, center_pitch):
    """Fixation angles (count+1, 2) (yaw, pitch) whose steps have Gamma amplitudes, inside the range.

    The walk is sequential (each step depends on where the eye is), so this loops over saccades,
    not frames: about 3 a second, 2,000 for ten minutes, a few milliseconds.
    """
    lo = special.gammainc(stats.amplitude_shape, stats.amplitude_min_deg / stats.amplitude_scale_deg)
    hi = special.gammainc(stats.amplitude_shape, stats.amplitude_max_deg / stats.amplitude_scale_deg)
    # Inverse-CDF sampling of the truncated gamma: exact truncation without rejection.
    u = rng.uniform(lo, hi, count)
    amplitude = stats.amplitude_scale_deg * special.gammaincinv(stats.amplitude_shape, u)
    # The steps must fit inside the range from anywhere in it (toward the centre always does).
    amplitude = np.minimum(amplitude, min(stats.range_yaw_deg, stats.range_pitch_deg))
    heading = rng.uniform(0.0, 2.0 * np.pi, count)
    jitter = rng.uniform(-np.pi / 3.0, np.pi / 3.0, count)
    inv_ry2 = 1.0 / stats.range_yaw_deg ** 2
    inv_rp2 = 1.0 / stats.range_pitch_deg ** 2
    pos = np.zeros((count + 1, 2))
    x = y = 0.0
    # Plain floats: this loop runs once per saccade.
    for i, (amp, head, jit) in enumerate(zip(amplitude.tolist(), heading.tolist(), jitter.tolist())):
        nx, ny = x + amp * math.cos(head), y + amp * math.sin(head)
        if nx * nx * inv_ry2 + ny * ny * inv_rp2 > 1.0:
            # Out of range: head back toward the centre, within +-60 deg of straight at it
            # (straight at it always stays inside, the amplitude being at most the smaller radius).
            home = math.atan2(-y, -x)
            nx, ny = x + amp * math.cos(home + jit), y + amp * math.sin(home + jit)
            if nx * nx * inv_ry2 + ny * ny * inv_rp2 > 1.0:
                nx, ny = x + amp * math.cos(home), y + amp * math.sin(home)
        x, y = nx, ny
        pos[i + 1] = (x, y)
    pos[:, 0] += center_yaw
    pos[:, 1] += center_pitch
    return pos


def saccade_sequence(rng, duration_s, fps, stats: SaccadeStats = SaccadeStats(), *, eye_centers=None,
                     targets=None, look_at=None):
    """A seeded sequence of fixations joined by main-sequence saccades, sampled at ``fps``.

    Parameters
    ----------
    rng : numpy.random.Generator
    duration_s : float, > 0
    fps : float, > 0
    stats : SaccadeStats
    eye_centers : dict {"left": (3,), "right": (3,)} or None
        Globe centres in the head frame (mm). With them, each eye's direction is computed from its
        own centre toward the fixated point (vergence); the cyclopean origin is their midpoint.
        Without them the cyclopean origin is the head frame's origin and no per-eye directions
        are returned.
    targets : (K, 3) float array or None
        Points (head frame, mm) fixated in turn, cycling, each for a drawn fixation duration.
        With K = 1 (a camera to look at) the eyes hold still on it.
    look_at : (3,) float array or None
        With random targets: the centre of the walk's range (e.g. the camera), so that the eyes
        wander around it. Default: straight ahead.

    Returns
    -------
    dict with
        times : (T,) float, seconds, i / fps
        directions : (T, 3) float, cyclopean unit gaze directions (head frame)
        points : (T, 3) float, the point being fixated or approached (the saccade's goal)
        left, right : (T, 3) float, each eye's unit gaze direction (only with eye_centers)
        saccades : dict of (N,) arrays start_s, end_s, amplitude_deg (cyclopean), peak_velocity_deg_s,
            duration_s, q_ratio, skew
    """
    # over 80 lines, kept whole: the fixation loop's state (time, gaze, target, vergence) is every step's
    duration_s = float(duration_s)
    fps = float(fps)
    if not (np.isfinite(duration_s) and duration_s > 0 and np.isfinite(fps) and fps > 0):
        raise ValueError(f"duration_s and fps must be positive, got {duration_s}, {fps}")
    # Every fixation lasts at least the dead time and every saccade the intercept: a sure bound.
    count = int(np.ceil(duration_s / (stats.fixation_dead_time_s + stats.duration_intercept_s))) + 2
    if eye_centers is not None:
        left_c = np.asarray(eye_centers["left"], dtype=np.float64)
        right_c = np.asarray(eye_centers["right"], dtype=np.float64)
        origin = 0.5 * (left_c + right_c)
    else:
        origin = np.zeros(3)

    fixation = stats.fixation_dead_time_s + rng.exponential(
        stats.fixation_mean_s - stats.fixation_dead_time_s, count)
    if targets is not None:
        pts = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        points = pts[np.arange(count) % len(pts)]
        goal = _unit(points - origin)
    else:
        cy, cp = (0.0, 0.0)
        if look_at is not None:
            cy, cp = angles_from_direction(_unit(np.asarray(look_at, dtype=np.float64) - origin))
        ang = _random_walk(rng, count - 1, stats, float(cy), float(cp))
        goal = direction_from_angles(ang[:, 0], ang[:, 1])
        points = origin + stats.distance_mm * goal
    amplitude = np.degrees(_angle_between(goal[:-1], goal[1:]))  # (count-1,) realised, cyclopean
    sac_dur, peak = main_sequence(amplitude, stats)
    moving = amplitude > 1e-9  # repeated targets (K = 1) make no saccade
    sac_dur = np.where(moving, sac_dur, 0.0)
    # Timeline: fixation 0, saccade 0, fixation 1, saccade 1, ...
    step = fixation[:-1] + sac_dur
    start = np.cumsum(np.concatenate([[0.0], step]))[:-1] + fixation[:-1]
    end = start + sac_dur
    n_sac = int(np.searchsorted(start, duration_s, side="left"))  # saccades starting in the shot
    keep = np.arange(n_sac)
    keep = keep[moving[keep]]

    mean_v = amplitude[keep] / sac_dur[keep]
    q = peak[keep] / mean_v
    skew = np.clip(stats.acceleration_time_s / sac_dur[keep], 1.0 / 3.0, 0.5)
    a, b = velocity_profile(q, skew)

    times = np.arange(int(np.floor(duration_s * fps + 1e-9)) + 1) / fps
    # For each frame the last saccade that started at or before it; s its normalised time.
    k = np.searchsorted(start[keep], times, side="right") - 1
    before = k < 0
    kk = np.maximum(k, 0)
    if len(keep):
        s = np.clip((times - start[keep][kk]) / sac_dur[keep][kk], 0.0, 1.0)
        p = special.betainc(a[kk], b[kk], s)
        src = keep[kk]
    else:
        s = np.zeros_like(times)
        p = np.zeros_like(times)
        src = np.zeros(len(times), dtype=np.int64)
    p = np.where(before, 0.0, p)
    # Fixation index reached: before the first kept saccade, fixation 0 (or the first kept one's source).
    i0 = np.where(before, keep[0] if len(keep) else 0, src)
    i1 = np.where(before, i0, src + 1)
    # Static fixations between kept saccades sit on the goal of the last saccade, which is the
    # source of the next (skipped non-moving saccades have the same target).
    directions = _slerp(goal[i0], goal[i1], p)
    point = points[np.where(p > 0, i1, i0)]
    out = {
        "times": times,
        "directions": directions,
        "points": point,
        "saccades": {
            "start_s": start[keep],
            "end_s": end[keep],
            "duration_s": sac_dur[keep],
            "amplitude_deg": amplitude[keep],
            "peak_velocity_deg_s": peak[keep],
            "q_ratio": q,
            "skew": skew,
        },
    }
    if eye_centers is not None:
        for side, c in (("left", left_c), ("right", right_c)):
            g = _unit(points - c)
            out[side] = _slerp(g[i0], g[i1], p)
    return out


# --------------------------------------------------------------------------------------------
# Listing's law
# --------------------------------------------------------------------------------------------


def eye_rotations(directions, primary=(0.0, 0.0, 1.0)):
    """Rotations taking the primary direction to each gaze direction, obeying Listing's law.

    Listing's law: every eye position is reached from the primary position by a single rotation
    about an axis in Listing's plane, the plane through the globe's centre perpendicular to the
    primary direction (Helmholtz 1867; Tweed & Vilis 1990). For a target direction d that axis is
    n = p x d / |p x d| and the angle is the angle between p and d, so (Rodrigues)
    R = I + sin(t) K + (1 - cos(t)) K^2 with K the cross-product matrix of n: zero torsion.

    Parameters
    ----------
    directions : (T, 3) float array, unit gaze directions (any frame; the same frame as primary).
    primary : (3,) float, the primary gaze direction (for an eye-local frame, +Z).

    Returns
    -------
    (T, 3, 3) float array: R[t] @ primary == directions[t].
    """
    d = _unit(np.atleast_2d(np.asarray(directions, dtype=np.float64)))
    p = np.asarray(primary, dtype=np.float64)
    p = p / np.linalg.norm(p)
    axis = np.cross(np.broadcast_to(p, d.shape), d)
    sin_t = np.linalg.norm(axis, axis=-1)
    cos_t = d @ p
    # Near the primary direction (or its opposite) the axis is undefined; use any axis in the plane.
    fallback = np.cross(p, [1.0, 0.0, 0.0] if abs(p[0]) < 0.9 else [0.0, 1.0, 0.0])
    fallback /= np.linalg.norm(fallback)
    n = np.where(sin_t[:, None] > 1e-12, axis / np.maximum(sin_t, 1e-300)[:, None], fallback)
    k = np.zeros(d.shape[:1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2] = -n[:, 2], n[:, 1]
    k[:, 1, 0], k[:, 1, 2] = n[:, 2], -n[:, 0]
    k[:, 2, 0], k[:, 2, 1] = -n[:, 1], n[:, 0]
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + sin_t[:, None, None] * k + (1.0 - cos_t)[:, None, None] * (k @ k)


# --------------------------------------------------------------------------------------------
# Blinks
# --------------------------------------------------------------------------------------------

#: Mean spontaneous blink rates, blinks per minute (Bentivoglio et al. 1997, Movement Disorders
#: 12:1028, 150 subjects): resting quietly, talking freely, reading.
BLINK_RATES_PER_MIN = {"rest": 17.0, "conversation": 26.0, "reading": 4.5}


@dataclass(frozen=True)
class BlinkStats:
    """Statistics of spontaneous blinks.

    Attributes
    ----------
    interval_cv : float
        Coefficient of variation of the eye-open time between blinks, which is log-normal with a
        mean that makes onsets come at 60 / rate s on average. Bentivoglio et al. 1997 found the
        blink *rate* across subjects log-normal (not the intervals); the intervals within a
        subject are highly positively skewed (Cruz et al. 2011, IOVS 52:3419), for which a
        log-normal is the usual model. The CV 0.8 (sigma of log 0.70) is a choice within the
        skewed distributions those papers show, not a fitted value.
    duration_median_s, duration_sigma : float
        Blink duration ~ log-normal(median 0.2 s, sigma 0.3), truncated to duration_range_s:
        blinks last 100-400 ms (Stern, Walrath & Goldstein 1984: about 100 ms to close, at most
        300 ms occluded, about 100 ms to reopen; VanderWerf et al. 2003: spontaneous blinks are
        the longest and most variable).
    duration_range_s : (float, float)
        (0.1, 0.4).
    close_fraction : float
        Share of the blink spent closing: 0.4. Closing is faster than opening (Evinger, Manning &
        Sibony 1991); Sforza et al. 2008 measured closing 40-47 % faster than opening, so the
        closing phase is about 1 / 1.45 of the opening: 0.41 of the movement.
    closed_fraction : float
        Share of the blink held fully closed between the two phases: 0.1 (a choice; the lid
        margins touch briefly in a complete blink).
    """

    interval_cv: float = 0.8
    duration_median_s: float = 0.2
    duration_sigma: float = 0.3
    duration_range_s: tuple = (0.1, 0.4)
    close_fraction: float = 0.4
    closed_fraction: float = 0.1


def _smoothstep(x):
    """Minimum-jerk position 10x^3 - 15x^4 + 6x^5 on [0, 1] (Flash & Hogan 1985)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def _truncated_lognormal_mean(median, sigma, lo, hi):
    """Mean of a log-normal (median, sigma of log) truncated to [lo, hi]."""
    z_lo, z_hi = np.log(lo / median) / sigma, np.log(hi / median) / sigma
    mass = special.ndtr(z_hi) - special.ndtr(z_lo)
    return median * np.exp(0.5 * sigma * sigma) * (special.ndtr(z_hi - sigma) - special.ndtr(z_lo - sigma)) / mass


def blink_open_interval(mode="rest", stats: BlinkStats = BlinkStats()):
    """(mu, sigma) of the log-normal eye-open time between blinks, seconds.

    Its mean is 60 / rate minus the mean blink duration, so that blink onsets come at the
    measured mean rate (onset to onset = blink duration + open time).
    """
    if mode not in BLINK_RATES_PER_MIN:
        raise ValueError(f"mode must be one of {sorted(BLINK_RATES_PER_MIN)}, got {mode!r}")
    lo, hi = stats.duration_range_s
    mean = 60.0 / BLINK_RATES_PER_MIN[mode] - _truncated_lognormal_mean(
        stats.duration_median_s, stats.duration_sigma, lo, hi)
    sigma = math.sqrt(math.log1p(stats.interval_cv ** 2))
    return math.log(mean) - 0.5 * sigma * sigma, sigma


def blink_events(rng, duration_s, fps, mode="rest", stats: BlinkStats = BlinkStats()):
    """Blink onsets and durations (seconds) for a shot.

    Onset to onset = the previous blink's duration + a log-normal eye-open time (see
    blink_open_interval); durations are a log-normal truncated to 100-400 ms. The instant of full
    closure is put on a frame (rounded to the nearest 1/fps) so that every blink is seen fully
    closed at any frame rate. Only blinks that end within the shot are kept.

    Returns
    -------
    onset_s : (B,) float, duration_s : (B,) float
    """
    mu, sigma = blink_open_interval(mode, stats)
    lo, hi = stats.duration_range_s
    u_lo = special.ndtr(math.log(lo / stats.duration_median_s) / stats.duration_sigma)
    u_hi = special.ndtr(math.log(hi / stats.duration_median_s) / stats.duration_sigma)
    chunk = int(duration_s * BLINK_RATES_PER_MIN[mode] / 60.0 * 1.5) + 16
    opens, lengths, total = [], [], 0.0
    while total <= duration_s:  # rarely more than one pass
        o = rng.lognormal(mu, sigma, chunk)
        # Truncated log-normal duration by inverse CDF.
        d = stats.duration_median_s * np.exp(stats.duration_sigma * special.ndtri(rng.uniform(u_lo, u_hi, chunk)))
        opens.append(o)
        lengths.append(d)
        total += float(o.sum() + d.sum())
    open_time = np.concatenate(opens)
    length = np.concatenate(lengths)
    onset = np.cumsum(open_time) + np.concatenate([[0.0], np.cumsum(length)[:-1]])
    close_at = np.round((onset + stats.close_fraction * length) * fps) / fps
    onset = close_at - stats.close_fraction * length
    keep = (onset >= 0.0) & (onset + length <= duration_s)
    return onset[keep], length[keep]


def blink_closure(times, onset_s, duration_s, stats: BlinkStats = BlinkStats()):
    """Lid closure (T,) in [0, 1] (1 = margins meet) at the given times for the given blinks.

    Each blink: a minimum-jerk closing over close_fraction of its duration, closed for
    closed_fraction, then a minimum-jerk opening over the rest (slower, as measured).
    """
    times = np.asarray(times, dtype=np.float64)
    onset_s = np.asarray(onset_s, dtype=np.float64)
    duration_s = np.asarray(duration_s, dtype=np.float64)
    closure = np.zeros(times.shape)
    if len(onset_s) == 0:
        return closure
    k = np.searchsorted(onset_s, times, side="right") - 1
    inside = k >= 0
    kk = np.maximum(k, 0)
    s = (times - onset_s[kk]) / duration_s[kk]
    c, h = stats.close_fraction, stats.closed_fraction
    closing = _smoothstep(s / c)
    opening = 1.0 - _smoothstep((s - c - h) / (1.0 - c - h))
    # The closure instant lies on a frame; a relative 1e-9 absorbs the rounding of (t - onset) / d.
    value = np.where(s < c * (1.0 - 1e-9), closing, np.where(s < c + h, 1.0, opening))
    closure = np.where(inside & (s >= 0.0) & (s <= 1.0), value, 0.0)
    # Rounding keeps a sampled closure instant at exactly 1.
    return np.clip(closure, 0.0, 1.0)


def blink_sequence(rng, duration_s, fps, mode="rest", stats: BlinkStats = BlinkStats()):
    """Lid closure per frame, (T,) in [0, 1], T = floor(duration_s * fps) + 1, frames at i / fps.

    Blinks at the mean rate of ``mode`` ("rest" 17/min, "conversation" 26/min, "reading" 4.5/min:
    Bentivoglio et al. 1997), log-normal intervals, durations 100-400 ms, closing faster than
    opening (see BlinkStats).
    """
    onset, length = blink_events(rng, duration_s, fps, mode, stats)
    times = np.arange(int(np.floor(duration_s * fps + 1e-9)) + 1) / fps
    return blink_closure(times, onset, length, stats)


# --------------------------------------------------------------------------------------------
# Lids
# --------------------------------------------------------------------------------------------


def lid_angles(gaze_pitch_deg, closure, params: LidParams = LidParams()):
    """Upper and lower lid margin angles (degrees) per frame.

    upper_open(t) = clip(upper_open + upper_gain * pitch(t), upper range)
    lower_open(t) = clip(lower_open + lower_gain * pitch(t), lower range), at most upper_open(t)
    meet(t)       = lower_open(t) + (1 - upper_share) (upper_open(t) - lower_open(t)), clipped into
                    both margins' ranges (at extreme gaze the ranges, not the share, decide)
    upper(t)      = meet(t) + (1 - closure(t)) (upper_open(t) - meet(t)), likewise lower.

    With closure 1 the margins meet; with any closure both stay in their ranges (meet lies between
    the two open margins and inside both ranges).

    Parameters
    ----------
    gaze_pitch_deg : (T,) float, the eye's elevation (degrees, up positive), e.g. the pitch of its
        eye-local gaze direction.
    closure : (T,) float in [0, 1]
    params : LidParams

    Returns
    -------
    upper : (T,) float, lower : (T,) float, degrees, upper >= lower.
    """
    pitch = np.asarray(gaze_pitch_deg, dtype=np.float64)
    c = np.clip(np.asarray(closure, dtype=np.float64), 0.0, 1.0)
    up = np.clip(params.upper_open_deg + params.upper_gain * pitch, *params.upper_range_deg)
    lo = np.clip(params.lower_open_deg + params.lower_gain * pitch, *params.lower_range_deg)
    lo = np.minimum(lo, up)
    meet = lo + (1.0 - params.upper_share) * (up - lo)
    # Both margins must reach the meeting angle within their own ranges; [lo, up] always meets
    # [upper min, lower max] because up >= upper min and lo <= lower max.
    meet = np.clip(meet, np.maximum(lo, params.upper_range_deg[0]), np.minimum(up, params.lower_range_deg[1]))
    open_ = 1.0 - c  # written from meet so that closure 1 gives exactly equal angles
    return meet + open_ * (up - meet), meet + open_ * (lo - meet)
