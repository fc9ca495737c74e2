"""The specular scale map (paper section 5): where the skin's specular lobes apply, and how much.

A scalar texture in [0, 1] that multiplies the Lafortune skin's specular lobes: 0 where there should
be no skin sheen at all (the eyebrows, the lids' lash lines, hair), reduced on the lower face (the
paper lowers it there), 1 elsewhere (forehead, nose, cheeks). It is built, texel by texel, from:

* **the face's regions**: smooth functions of 3D distance to the FaceMeshAPI features (so the map
  follows the face, not the UV layout), with ramps at least :data:`RAMP_MM` wide (no hard masks):
  the brows (a tapering band along brow_inner -> brow_outer, the band of
  :func:`usdface.geometry.regions.region_weights`), the lash lines (polylines endocanthion ->
  palpebrale superius / inferius -> exocanthion), hair outside the face (the scalp above the
  hairline, estimated at :data:`HAIRLINE_MM` above the glabella, and the temples behind the zygia),
  the lower face (below the subnasale, down to :data:`LOWER_FACE` times);
* **the albedo** where the photographs saw it (confidence > 0): hair-like texels, darker than their
  local median (over :data:`MEDIAN_MM`) in *every* channel (hair absorbs all of them; the lips and
  redness darken green, freckles mostly blue, so they are not taken for hair), lower it, through a
  smooth ramp of that ratio blurred over :data:`BLUR_MM`.

The factors multiply. Texels outside the chart get the push-pull gutter of :mod:`usdface.albedo.fill`.
"""

from __future__ import annotations

import numpy as np

from usdface.albedo.fill import fill_holes
from usdface.geometry.regions import segment_distance

#: The narrowest ramp between 0 and 1 of any region factor, mm (smoothstep: slope <= 1.5 / RAMP_MM).
RAMP_MM = 5.0
#: The specular scale on the lower face (the chin, the lips, the jaw below the subnasale).
LOWER_FACE = 0.7
#: The hairline's estimated height above the glabella, mm (the ramp to 0 is centred on it).
HAIRLINE_MM = 50.0
#: The albedo's local median's window, mm (wider than the ~9 mm brow band, so hair is a minority in it).
MEDIAN_MM = 25.0
#: The hair ratio ramp: a texel whose every channel is below HAIR_RATIO[0] x its local median counts as
#: hair (factor 0), above HAIR_RATIO[1] not at all.
HAIR_RATIO = (0.5, 0.75)
#: The Gaussian blur of the albedo's hair factor, mm.
BLUR_MM = 1.5


#: The FaceMeshAPI features the map is built from (names of usdface.geometry.basemesh).
REQUIRED_FEATURES = tuple(f"{k}_{s}" for s in ("l", "r") for k in (
    "brow_inner", "brow_outer", "endocanthion", "exocanthion", "palpebrale_superius", "palpebrale_inferius",
    "zygion")) + ("glabella", "subnasale")


def smoothstep(e0, e1, x):
    """The C1 ramp 0 at e0 to 1 at e1 (3 t^2 - 2 t^3, t = clip((x - e0) / (e1 - e0))), elementwise."""
    t = np.clip((np.asarray(x, np.float64) - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _polyline_distance(p, vertices):
    """Distance (...,) from points p (..., 3) to the polyline through vertices (K, 3)."""
    return np.min([segment_distance(p, a, b)[0] for a, b in zip(vertices[:-1], vertices[1:])], axis=0)


def region_factors(positions: np.ndarray, points: np.ndarray, features: dict[str, int]) -> dict[str, np.ndarray]:
    """The specular map's geometric factors at surface points, each (...,) in [0, 1] (1 = no change).

    Parameters
    ----------
    positions : (..., 3) mm, face frame; points : (V, 3) mesh points; features : name -> vertex

    Returns
    -------
    dict ``brows``, ``lashes``, ``hair``, ``lower`` (the factors) and ``geometric`` (their product)
    """
    missing = [k for k in REQUIRED_FEATURES if k not in features]
    if missing:
        raise ValueError(f"specular map: the skin lacks the features {', '.join(missing)}")
    f = {k: np.asarray(points[v], np.float64) for k, v in features.items()}
    p = np.asarray(positions, np.float64)
    flat = p.reshape(-1, 3)
    brows = np.ones(len(flat))
    lashes = np.ones(len(flat))

    def near(*anchors):
        # Only the points that a ramp can reach (the rest keep 1): a ball around the anchors.
        a = np.stack(anchors)
        centre = a.mean(axis=0)
        radius = np.linalg.norm(a - centre, axis=1).max() + 10.0 + RAMP_MM
        return np.flatnonzero(np.einsum("ij,ij->i", flat - centre, flat - centre) < radius * radius)

    for s in ("l", "r"):
        a, b = f[f"brow_inner_{s}"], f[f"brow_outer_{s}"]
        idx = near(a, b)
        d, t = segment_distance(flat[idx], a, b)
        half = 4.5 - 1.5 * t  # the brow band's half height (geometry.regions), tapering outwards
        brows[idx] = np.minimum(brows[idx], smoothstep(half - 1.5, half - 1.5 + RAMP_MM, d))
        for lid in ("superius", "inferius"):
            line = np.stack([f[f"endocanthion_{s}"], f[f"palpebrale_{lid}_{s}"], f[f"exocanthion_{s}"]])
            idx = near(*line)
            lashes[idx] = np.minimum(lashes[idx], smoothstep(1.0, 1.0 + RAMP_MM, _polyline_distance(flat[idx], line)))
    brows = brows.reshape(p.shape[:-1])
    lashes = lashes.reshape(p.shape[:-1])
    y0 = f["glabella"][1] + HAIRLINE_MM
    scalp = smoothstep(y0 - 0.5 * RAMP_MM - 3.0, y0 + 0.5 * RAMP_MM + 3.0, p[..., 1])
    # The temples' hair (sideburns): behind the zygia and above them.
    zyg = 0.5 * (f["zygion_l"] + f["zygion_r"])
    temples = smoothstep(zyg[2] + 6.0, zyg[2] - 6.0, p[..., 2]) * smoothstep(zyg[1] - 12.0, zyg[1], p[..., 1])
    hair = 1.0 - np.maximum(scalp, temples)
    below = smoothstep(f["subnasale"][1], f["subnasale"][1] - 3.0 * RAMP_MM, p[..., 1])
    lower = 1.0 - (1.0 - LOWER_FACE) * below
    return {"brows": brows, "lashes": lashes, "hair": hair, "lower": lower,
            "geometric": brows * lashes * hair * lower}


def texel_spacing(positions: np.ndarray, chart: np.ndarray) -> float:
    """The median 3D distance (mm) between horizontally adjacent chart texels."""
    both = chart[:, 1:] & chart[:, :-1]
    d = np.linalg.norm(positions[:, 1:] - positions[:, :-1], axis=-1)[both]
    return float(np.median(d)) if d.size else 1.0


def hair_factor(albedo: np.ndarray, valid: np.ndarray, chart: np.ndarray, spacing_mm: float) -> np.ndarray:
    """The albedo's factor (S, S) in [0, 1]: 1 - (hair-likeness), 1 where not ``valid``.

    Hair-likeness: the largest over channels of albedo / (its local median over MEDIAN_MM), through
    1 - smoothstep(HAIR_RATIO), blurred by a Gaussian of BLUR_MM. The median is taken on a grid
    coarsened to ~9 texels per window (for speed), over the valid texels (others push-pull filled).
    """
    from scipy import ndimage

    a = np.asarray(albedo, np.float64)
    valid = valid & np.isfinite(a).all(axis=-1) & (a > 0).all(axis=-1)
    if not valid.any():
        return np.ones(chart.shape)
    log_a, _ = fill_holes(np.log(np.where(valid[..., None], a, 1.0)), valid, chart, method="pushpull")
    log_a = log_a.astype(np.float64)
    size = chart.shape[0]
    window = MEDIAN_MM / spacing_mm
    q = int(max(1, min(round(window / 9.0), size // 4)))
    s0, s1 = (chart.shape[0] // q) * q, (chart.shape[1] // q) * q
    coarse = log_a[:s0, :s1].reshape(s0 // q, q, s1 // q, q, -1).mean(axis=(1, 3))
    k = max(3, int(round(window / q)) | 1)
    med = np.stack([ndimage.median_filter(coarse[..., c], size=k, mode="nearest")
                    for c in range(coarse.shape[-1])], -1)
    rr = (np.arange(chart.shape[0]) + 0.5) / q - 0.5
    cc = (np.arange(chart.shape[1]) + 0.5) / q - 0.5
    grid = np.meshgrid(rr, cc, indexing="ij")
    med_full = np.stack([ndimage.map_coordinates(med[..., c], grid, order=1, mode="nearest")
                         for c in range(med.shape[-1])], -1)
    ratio = np.exp((log_a - med_full).max(axis=-1))
    hairy = np.where(valid, 1.0 - smoothstep(HAIR_RATIO[0], HAIR_RATIO[1], ratio), 0.0)
    hairy = ndimage.gaussian_filter(hairy, BLUR_MM / spacing_mm, mode="nearest")
    return 1.0 - np.clip(hairy, 0.0, 1.0)


def specular_map(positions: np.ndarray, chart: np.ndarray, points: np.ndarray, features: dict,
                 albedo: np.ndarray | None = None, confidence: np.ndarray | None = None) -> np.ndarray:
    """The specular scale map (see the module): region factors times the albedo's hair factor.

    Parameters
    ----------
    positions : (S, S, 3) texel surface points, mm (``texel_positions``); chart : (S, S) bool
    points : (V, 3) the skin mesh's points; features : name -> vertex index (FaceMeshAPI)
    albedo : (S, S, 3) linear reflectance (merged; NaN or 0 where unknown), optional
    confidence : (S, S) the merge's confidence; the albedo counts where it is > 0 (default: where
        the albedo is finite and positive)

    Returns
    -------
    (S, S) float32 in [0, 1], the push-pull gutter outside the chart
    """
    chart = np.asarray(chart, bool)
    if not chart.any():
        raise ValueError("specular_map: the chart is empty")
    spec = np.zeros(chart.shape)
    spec[chart] = region_factors(np.asarray(positions)[chart], points, features)["geometric"]
    if albedo is not None:
        valid = chart if confidence is None else chart & (np.nan_to_num(np.asarray(confidence)) > 0)
        spec = spec * hair_factor(albedo, valid, chart, texel_spacing(positions, chart))
    out, _ = fill_holes(np.where(chart, spec, np.nan), chart, chart, method="pushpull")
    return np.clip(out, 0.0, 1.0).astype(np.float32)
