"""Hole filling and the gutter of a texture chart (paper section 5.1: texels no photograph saw).

Two steps, both vectorised over texels:

1. **Holes inside the chart** (under the chin, inside the nostrils) are filled by a *thin-plate*
   (biharmonic) interpolation of the known texels: the hole's values minimise the discrete energy
   sum (u_xx^2 + 2 u_xy^2 + u_yy^2) over every difference stencil lying in the chart, with every
   texel outside the hole held fixed. Its Euler-Lagrange equation is the biharmonic equation in
   the hole, which matches the surrounding values *and* their gradient at the hole's border (C1,
   no crease or step at the seam) and reproduces linear ramps exactly; at the chart's own border
   the energy leaves the values free (a natural boundary, well posed because the energy's null
   space is only the linear functions). The normal equations B^T B u_H = -B^T (fixed part) are
   sparse, symmetric positive definite and solved directly (SuperLU, one factorisation for all
   channels; about 1.7 s for 19 000 hole texels in a 1024^2 map, 5 s for 76 000 and 14 s for 200 000
   in a 2048^2 map on this 2-core machine, push-pull included). ``method="harmonic"`` minimises
   sum (u_x^2 + u_y^2) instead (C0 only); ``method="pushpull"`` keeps the push-pull values alone.
   By default a little membrane energy is added to the thin plate's (:data:`TENSION`, a tension
   spline): on real, textured albedo the pure thin plate carries a border texel's gradient (a
   freckle, noise) far into the hole; the tension lets it die out over a few texels.
   **Open holes** (the chart's edge at least :data:`OPEN_FRACTION` of their border: the forehead under
   the target hat's band, up to the hairline) have data on one side only: a spline would carry the
   border's slope on without bound and no texture at all (a flat, plastic band). They are filled
   from the statistics of the skin within :data:`RING_MM` of them: the smooth part of the skin (a
   normalised Gaussian blur at :data:`TEXTURE_MM`) interpolated across the hole by the harmonic fill,
   which the maximum principle bounds by it (nothing brightens or darkens towards the chart's edge),
   plus a texture synthesised from that skin's finer detail (Heeger & Bergen 1995 on a Laplacian
   stack, colour decorrelated by PCA: its colour, its spots' skew and its energy per octave), seeded.
2. **The gutter outside the chart**: push-pull (Gortler et al. 1996, the Lumigraph's pyramid of
   weighted averages) from the filled chart, so that bilinear lookups and mip-maps (whose coarse
   levels average whole blocks of the texture) never read black across the chart's border. Push:
   each level halves the resolution, a texel's value the weighted mean of its 2 x 2 children,
   its weight their summed weights clamped to 1; pull: from the coarsest level down, each level's
   missing part (1 - w) is taken from the bilinear upsampling of the level below.

A first push-pull from the known texels alone is the hole solve's weak prior (a 1e-10 Tikhonov
term): it decides only texels no whole stencil reaches (a chart sliver one texel wide).
"""

from __future__ import annotations

import numpy as np


def _upsample(x: np.ndarray, shape) -> np.ndarray:
    """Bilinear upsampling by 2 of x (h, w, C) to shape (H, W) (H <= 2h, W <= 2w), texel centres aligned."""
    for axis, n_fine in ((0, shape[0]), (1, shape[1])):
        n = x.shape[axis]
        c = np.clip((np.arange(n_fine) - 0.5) / 2.0, 0.0, n - 1)
        j0 = np.minimum(np.floor(c).astype(np.int64), max(n - 2, 0))
        j1 = np.minimum(j0 + 1, n - 1)
        t = (c - j0).reshape((-1,) + (1,) * (x.ndim - 1 - axis)).astype(x.dtype)
        x = np.take(x, j0, axis=axis) * (1.0 - t) + np.take(x, j1, axis=axis) * t
    return x


def push_pull(image: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Push-pull interpolation (Gortler et al. 1996) of an image with per-texel weights.

    Parameters
    ----------
    image : (H, W, C) values (ignored, may be NaN, where weight is 0)
    weight : (H, W) in [0, 1] (1 = known)

    Returns
    -------
    (H, W, C) float64 (float32 for a float32 image): the known texels unchanged where weight is 1, every
    other texel a blend of its own value (weight w) and the coarser levels' interpolation (1 - w).
    Zeros if no weight.
    """
    # float32 images are pushed and pulled in float32 (half the memory traffic, ample for reflectances).
    dtype = np.float64 if np.asarray(image).dtype == np.float64 else np.float32
    w = np.clip(np.asarray(weight, dtype), 0.0, 1.0)
    x = np.where(w[..., None] > 0, np.nan_to_num(np.asarray(image, dtype)), dtype(0.0))
    levels = [(x, w)]
    while max(x.shape[:2]) > 1:
        h, wd = x.shape[:2]
        ph, pw = h % 2, wd % 2
        if ph or pw:  # an odd side: pad with weight 0 (adds nothing)
            x = np.pad(x, ((0, ph), (0, pw), (0, 0)))
            w = np.pad(w, ((0, ph), (0, pw)))
        ws = np.minimum(w, 1.0)
        wsum = ws.reshape(x.shape[0] // 2, 2, x.shape[1] // 2, 2).sum(axis=(1, 3))
        xsum = (ws[..., None] * x).reshape(x.shape[0] // 2, 2, x.shape[1] // 2, 2, -1).sum(axis=(1, 3))
        x = np.where(wsum[..., None] > 0, xsum / np.maximum(wsum, 1e-30)[..., None], dtype(0.0)).astype(dtype)
        w = np.minimum(wsum, 1.0).astype(dtype)
        levels.append((x, w))
    x = levels[-1][0]
    for xf, wf in reversed(levels[:-1]):
        up = _upsample(x, xf.shape[:2])
        x = wf[..., None] * xf + (1.0 - wf[..., None]) * up
    return x


#: Difference stencils (offsets (drow, dcol), coefficients) of the two energies. Thin plate:
#: u_xx^2 + 2 u_xy^2 + u_yy^2 (its null space is the linear functions only, so a free border is
#: well posed, unlike (Laplacian u)^2 whose null space holds every harmonic function); membrane:
#: u_x^2 + u_y^2 (the harmonic fill with Neumann borders).
_THIN_PLATE = (
    (((0, -1), (0, 0), (0, 1)), (1.0, -2.0, 1.0)),
    (((-1, 0), (0, 0), (1, 0)), (1.0, -2.0, 1.0)),
    (((0, 0), (0, 1), (1, 0), (1, 1)), tuple(np.sqrt(2.0) * np.array([1.0, -1.0, -1.0, 1.0]))),
)
_MEMBRANE = (
    (((0, 0), (0, 1)), (-1.0, 1.0)),
    (((0, 0), (1, 0)), (-1.0, 1.0)),
)

#: The default tension of the hole fill (``fill_holes(tension=...)``): the weight of the membrane energy
#: next to the thin plate's, in texel units (it takes over beyond ~1 / sqrt(TENSION) = 6 texels from
#: the known data). Pure thin plate (0) is exact on smooth data but carries the gradient of whatever
#: lies at a hole's border (a freckle, noise) far into it, and extrapolates linearly where a hole
#: reaches the chart's border; measured on the simulator's albedo with holes under the chin and
#: at the nostrils (512^2): median / p95 relative error 2.9 % / 17 % at 0, 1.3 % / 5.5 % at 0.03
#: (OpenImageIO's push-pull 1.7 % / 5.6 %), while a smooth field's worst error stays 2.5x below
#: push-pull's and the seams ~10x smoother.
TENSION = 0.03

#: A weak pull towards the push-pull values (relative to the unit difference stencils): it decides
#: only what the smoothness leaves free (a sliver of chart no whole stencil covers), far below
#: the smallest eigenvalue of the energy for any hole of a 16384^2 texture.
_TIKHONOV = 1e-10


def _difference_system(domain: np.ndarray, holes: np.ndarray, values: np.ndarray, stencils):
    """Every stencil placement lying wholly in ``domain`` and touching ``holes``, split into its hole
    part B (R, |H|) sparse (columns in flat-index order of the holes) and its fixed part (R, C) (the
    stencil applied to ``values`` (H * W, C) outside the holes). Work is O(|H|), not O(H * W)."""
    import scipy.sparse as sp

    h, w = domain.shape
    dom = domain.ravel()
    hole_flat = holes.ravel()
    h_idx = np.flatnonzero(hole_flat)
    col_of = np.full(h * w, -1, np.int64)
    col_of[h_idx] = np.arange(len(h_idx))
    hr, hc = np.divmod(h_idx, w)
    ii, jj, vv, fixed = [], [], [], []
    n = 0
    for offsets, coeffs in stencils:  # a loop over the few stencils, each vectorised over the holes
        # The anchors whose stencil covers a hole: each hole minus each offset.
        ar = np.concatenate([hr - dr for dr, dc in offsets])
        ac = np.concatenate([hc - dc for dr, dc in offsets])
        keep = (ar >= 0) & (ar < h) & (ac >= 0) & (ac < w)
        ar, ac = np.divmod(np.unique(ar[keep] * w + ac[keep]), w)
        ok = np.ones(len(ar), bool)
        for dr, dc in offsets:
            r, c = ar + dr, ac + dc
            inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            ok &= inside
            ok[inside] &= dom[r[inside] * w + c[inside]]
        ar, ac = ar[ok], ac[ok]
        rows = n + np.arange(len(ar))
        fix = np.zeros((len(ar), values.shape[1]))
        for (dr, dc), coef in zip(offsets, coeffs):
            t = (ar + dr) * w + (ac + dc)
            is_h = hole_flat[t]
            ii.append(rows[is_h])
            jj.append(col_of[t[is_h]])
            vv.append(np.full(is_h.sum(), coef))
            fix[~is_h] += coef * values[t[~is_h]]
        fixed.append(fix)
        n += len(ar)
    b = sp.csr_matrix((np.concatenate(vv), (np.concatenate(ii), np.concatenate(jj))), shape=(n, len(h_idx)))
    return b, np.concatenate(fixed), h_idx


def solve_holes(values: np.ndarray, holes: np.ndarray, domain: np.ndarray, method: str = "biharmonic",
                prior: np.ndarray | None = None, tension: float = 0.0) -> np.ndarray:
    """Replace ``values`` in ``holes`` by the smoothest interpolation of the rest of ``domain``.

    ``"biharmonic"``: minimise the discrete thin-plate energy sum (u_xx^2 + 2 u_xy^2 + u_yy^2) over
    every stencil inside the domain (Euler-Lagrange: the biharmonic equation in the holes; the
    chart's border is free, a natural boundary, and linear ramps are reproduced up to it).
    ``"harmonic"``: the membrane energy sum (u_x^2 + u_y^2) (Laplace's equation, Neumann borders).
    ``tension`` > 0 adds tension * the membrane energy to the thin plate's (a tension spline: still C1
    at the seams, but a border's gradient dies out over ~1 / sqrt(tension) texels).
    The normal equations B^T B u_H = -B^T D x_fixed (B = D[:, H]) are solved by SuperLU.

    Parameters
    ----------
    values : (H, W, C), finite on domain & ~holes (the holes' values are ignored)
    holes : (H, W) bool; domain : (H, W) bool (the chart)
    prior : (H, W, C) values that decide what the smoothness leaves free (default: 0)

    Returns
    -------
    (H, W, C) float64, equal to ``values`` outside the holes
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    stencils = {"biharmonic": _THIN_PLATE, "harmonic": _MEMBRANE}.get(method)
    if stencils is None:
        raise ValueError(f"solve_holes: unknown method {method!r}")
    if method == "biharmonic" and tension > 0:
        stencils = stencils + tuple((o, tuple(np.sqrt(tension) * np.asarray(c))) for o, c in _MEMBRANE)
    out = np.array(values, np.float64)
    holes = holes & domain
    if not holes.any():
        return out
    ch = out.shape[2]
    flat = out.reshape(-1, ch)
    b, fixed, h_idx = _difference_system(domain, holes, np.nan_to_num(flat), stencils)
    b = b.tocsc()
    p = np.zeros((len(h_idx), ch)) if prior is None else np.asarray(prior, np.float64).reshape(-1, ch)[h_idx]
    a = (b.T @ b + _TIKHONOV * sp.identity(len(h_idx))).tocsc()
    rhs = -(b.T @ fixed) + _TIKHONOV * p
    # A is symmetric positive definite: a symmetric ordering, no pivoting (less fill than COLAMD).
    lu = sla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    flat[h_idx] = lu.solve(np.asarray(rhs, np.float64))
    return out


#: What a texel measures when the caller does not say: a face's chart spans about 200 mm, so a texel of
#: an S x S map is 200 / S mm.
CHART_SPAN_MM = 200.0
#: The skin around an open hole whose statistics its fill takes (mm): its colour and its texture.
RING_MM = 10.0
#: The finest scales the open holes' texture synthesis draws, up to this (mm, the Gaussian's sigma of the
#: split into a smooth part and the texture): the texture of the skin within RING_MM of a hole; coarser
#: variation (the mottling's 12-45 mm) comes from the smooth part, interpolated across the hole.
TEXTURE_MM = 2.5
#: Heeger-Bergen iterations of the texture synthesis (its statistics settle after two or three).
SYNTHESIS_ITERATIONS = 3


def _normalised_blur(x: np.ndarray, weight: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur (sigma in texels) of x (H, W, C) over the texels of ``weight`` (H, W) only
    (normalised convolution: blur(w x) / blur(w)); NaN where no weight reaches."""
    from scipy import ndimage

    w = weight.astype(np.float64)
    num = ndimage.gaussian_filter(x * w[..., None], (sigma, sigma, 0), mode="constant", truncate=3.0)
    den = ndimage.gaussian_filter(w, sigma, mode="constant", truncate=3.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den[..., None] > 1e-6, num / den[..., None], np.nan)


def _match_histogram(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``values`` (n,) remapped so that their sorted order takes the quantiles of ``reference`` (m,)."""
    order = np.argsort(values, kind="stable")
    ref = np.sort(np.asarray(reference, np.float64))
    # the reference's quantiles at (i + 0.5) / n, linearly interpolated between its sorted values (np.quantile
    # with n levels partitions once per level: minutes for a million texels)
    q = (np.arange(len(values)) + 0.5) / len(values) * (len(ref) - 1)
    out = np.empty(len(values))
    out[order] = np.interp(q, np.arange(len(ref)), ref)
    return out


def _bands(x: np.ndarray, sigmas, weight=None) -> list:
    """The Laplacian stack of x (H, W, C): differences of Gaussian blurs at 0 < sigmas[0] < sigmas[1] ...,
    the finest band x - blur(sigmas[0]) first; the blurs are normalised over ``weight`` when given."""
    from scipy import ndimage

    blur = (lambda a, s: _normalised_blur(a, weight, s)) if weight is not None else \
        (lambda a, s: ndimage.gaussian_filter(a, (s, s, 0), mode="reflect", truncate=3.0))
    levels = [x] + [blur(x, s) for s in sigmas]
    return [levels[k] - levels[k + 1] for k in range(len(sigmas))]


def synthesize_texture(ring_detail: np.ndarray, shape: tuple, region: np.ndarray, sigmas, ring_bands, seed: int = 0,
                       iterations: int = SYNTHESIS_ITERATIONS) -> np.ndarray:
    """A texture with the statistics of the measured skin beside a hole (Heeger & Bergen 1995,
    "Pyramid-based texture analysis/synthesis", on an isotropic Laplacian stack, colour decorrelated
    by PCA as they do).

    The measured texture's colour is rotated to its principal axes (the eigenvectors of its 3 x 3
    covariance), where its channels are uncorrelated; in each, seeded white noise is split into the
    same bands as the measurement, each band's histogram matched to the measured band's, the bands
    summed and the sum's histogram matched to the measured texture's, ``iterations`` times. So the
    result has the measurement's colour, its spots' skew (dark freckles) and its energy per octave,
    but none of its positions.

    Parameters
    ----------
    ring_detail : (n, C) the measured texture (the skin minus its smooth part) at the ring's texels
    shape : (h, w) of the synthesis window; region : (h, w) bool, its texels whose statistics are matched
        (the hole and a margin of the bands' largest blur round it); outside it the texture is held at 0,
        its mean, so that no unmatched noise leaks into the region's bands through the blurs
    sigmas : the bands' Gaussian sigmas in texels (increasing)
    ring_bands : list of (n, C), the measured texture's bands at the ring's texels (same sigmas)

    Returns
    -------
    (h, w, C) float64 texture (zero mean), matched over ``region``
    """
    d = np.asarray(ring_detail, np.float64)
    c = d.shape[1]
    cov = np.cov(d, rowvar=False).reshape(c, c) if len(d) > 1 else np.eye(c)
    _, vec = np.linalg.eigh(cov)  # columns: principal axes
    ref = d @ vec
    ref_bands = [np.asarray(b, np.float64) @ vec for b in ring_bands]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E47]))
    t = rng.standard_normal((*shape, c))
    outside = ~np.asarray(region, bool)
    for _ in range(int(iterations)):
        t[outside] = 0.0  # the texture's mean: nothing unmatched leaks into the region's bands
        bands = _bands(t, sigmas)
        t = np.zeros_like(t)
        for band, rb in zip(bands, ref_bands):  # a loop over the few octaves, each vectorised over texels
            for j in range(c):
                band[..., j][region] = _match_histogram(band[..., j][region], rb[:, j])
            t += band
        for j in range(c):
            t[..., j][region] = _match_histogram(t[..., j][region], ref[:, j])
    t[outside] = 0.0
    return t @ vec.T


def _open_hole_fill(x, known, holes, domain, open_labels, texel_mm: float, seed: int):
    """The fill of the holes a chart's edge bounds (see :func:`fill_holes`): per hole, the smooth part
    of the skin around it (a normalised Gaussian blur at :data:`TEXTURE_MM`) interpolated across it by
    the harmonic (membrane) fill, bounded by it (the maximum principle: nothing brightens or darkens
    towards the chart's edge), plus a texture synthesised from the skin within :data:`RING_MM` of it
    (:func:`synthesize_texture`), faded in over the first :data:`TEXTURE_MM` / 2 from the hole's border.

    x : (H, W, C) float64 with the known values; known, holes, domain : (H, W) bool;
    open_labels : (H, W) int, 0 outside the open holes, one label per hole. Returns (H, W, C), set in
    the open holes only (NaN elsewhere).
    """
    from scipy import ndimage

    out = np.full(x.shape, np.nan)
    open_holes = open_labels > 0
    sigma_smooth = TEXTURE_MM / texel_mm
    ring_px = RING_MM / texel_mm
    smooth = _normalised_blur(np.where(known[..., None], x, 0.0), known, sigma_smooth)
    smooth = np.where(known[..., None] & np.isfinite(smooth), smooth, np.nan_to_num(x))
    # the push-pull values (in x) decide what no stencil reaches: a chart island no photograph saw at all
    base = solve_holes(smooth, open_holes, domain, "harmonic", prior=x)
    out[open_holes] = base[open_holes]
    sigmas = [float(s) for s in 2.0 ** np.arange(0, 8) if s < sigma_smooth] + [sigma_smooth]
    margin = int(np.ceil(ring_px + 3.0 * sigma_smooth)) + 1
    dist_in = ndimage.distance_transform_edt(open_holes)  # texels from the hole's border, inside it
    fade = np.clip(dist_in / max(0.5 * sigma_smooth, 1.0), 0.0, 1.0)
    for label, sl in enumerate(ndimage.find_objects(open_labels), start=1):  # a loop over the few open holes
        if sl is None:
            continue
        r0, r1 = max(sl[0].start - margin, 0), min(sl[0].stop + margin, x.shape[0])
        c0, c1 = max(sl[1].start - margin, 0), min(sl[1].stop + margin, x.shape[1])
        win = (slice(r0, r1), slice(c0, c1))
        hole = open_labels[win] == label
        if hole.sum() < 4:
            continue
        kn = known[win]
        dist_out = ndimage.distance_transform_edt(~hole)
        ring = kn & (dist_out <= ring_px)
        if ring.sum() < 16:
            continue
        xw = np.where(kn[..., None], x[win], 0.0)
        ring_bands = [np.nan_to_num(b[ring]) for b in _bands(xw, sigmas, weight=kn)]
        # the skin's texture at the ring: the bands' sum, the skin less its blur at the last sigma (TEXTURE_MM)
        detail = np.sum(ring_bands, axis=0)
        # matched over the hole and a margin of the largest blur, not the hole alone: beside a thin hole the
        # blurs would otherwise mix in whatever lies outside it (measured: a flat middle, 0.06 of the energy)
        texture = synthesize_texture(detail, hole.shape, dist_out <= 3.0 * sigma_smooth, sigmas, ring_bands,
                                     seed=seed + label)
        out[win][hole] += fade[win][hole, None] * texture[hole]
    return out


#: A hole is open (filled from statistics) when at least this fraction of its border lies on the chart's
#: edge: a hole that only touches the edge somewhere has data nearly all round, which the spline uses.
OPEN_FRACTION = 0.2


def _open_holes(holes: np.ndarray, known: np.ndarray, chart: np.ndarray) -> np.ndarray:
    """(H, W) bool: the holes (8-connected components of ``holes``) whose border lies on the chart's edge
    (or the texture's) for at least :data:`OPEN_FRACTION` of its texels, the rest of it on known texels."""
    from scipy import ndimage

    ring8 = np.ones((3, 3))
    labels, n = ndimage.label(holes, structure=ring8)
    if not n:
        return np.zeros(holes.shape, bool)
    outside = np.pad(~(chart | known), 1, constant_values=True)
    near_out = ndimage.binary_dilation(outside, structure=ring8)[1:-1, 1:-1]
    near_known = ndimage.binary_dilation(known, structure=ring8)
    border = holes & (near_out | near_known)
    n_out = np.bincount(labels[border & near_out], minlength=n + 1)
    n_all = np.bincount(labels[border], minlength=n + 1)
    is_open = n_out >= OPEN_FRACTION * np.maximum(n_all, 1)
    is_open[0] = False
    return is_open[labels]


def fill_holes(image: np.ndarray, known: np.ndarray, chart: np.ndarray, *, pad: int | None = None,
               method: str = "biharmonic", tension: float = TENSION, texel_mm: float | None = None,
               seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Fill a texture's holes inside its chart smoothly, and a gutter outside it (see the module).

    Parameters
    ----------
    image : (S, S, C) or (S, S) values (NaN allowed where not known)
    known : (S, S) bool, the measured texels (a known texel with a NaN value counts as unknown)
    chart : (S, S) bool, the texels inside the UV chart
    pad : the gutter's width in texels outside the chart; None (the default) fills every texel
        outside the chart, which is what mip-maps need (their coarse levels average whole blocks);
        texels beyond ``pad`` are 0
    method : "biharmonic" (default), "harmonic" or "pushpull" for the closed holes inside the chart (the open
        ones are filled from statistics unless "pushpull")
    tension : the biharmonic fill's membrane weight (see :data:`TENSION`; 0 = pure thin plate)
    texel_mm : the size of a texel on the surface (mm; default :data:`CHART_SPAN_MM` / S), the scale of
        the open holes' statistics (:data:`RING_MM`, :data:`TEXTURE_MM`)
    seed : the open holes' texture synthesis

    Returns
    -------
    filled : like image (float32 unless image is float64), the known texels unchanged
    filled_mask : (S, S) bool, the texels whose value the fill made (holes in the chart and gutter)
    """
    from scipy import ndimage

    img = np.asarray(image)
    squeeze = img.ndim == 2
    x = img[..., None] if squeeze else img
    known = np.asarray(known, bool) & np.isfinite(x).all(axis=-1)
    chart = np.asarray(chart, bool)
    if x.shape[:2] != known.shape or known.shape != chart.shape:
        raise ValueError(f"fill_holes: image {img.shape}, known {known.shape} and chart {chart.shape} differ")
    if not known.any():
        raise ValueError("fill_holes: no known texel to fill from")
    texel_mm = CHART_SPAN_MM / x.shape[0] if texel_mm is None else float(texel_mm)
    if not (np.isfinite(texel_mm) and texel_mm > 0):
        raise ValueError(f"fill_holes: texel_mm must be a positive size, not {texel_mm}")
    first = push_pull(x, known)
    holes = chart & ~known
    values = np.where(known[..., None], np.nan_to_num(x.astype(np.float64)), first)
    if method == "pushpull" or not holes.any():
        inside = first
    else:
        # A hole the chart's edge bounds on some side (the forehead under the target hat's band, reaching
        # the hairline) has data on one side only: a spline carries the border's slope on without bound
        # (to white or below zero) and its texture not at all. Such holes are filled from the statistics
        # of the skin around them (_open_hole_fill); the closed ones, data all round, by the spline.
        open_holes = _open_holes(holes, known, chart)
        inside = solve_holes(values, holes & ~open_holes, chart | known, method, prior=first, tension=tension)
        if open_holes.any():
            open_labels, _ = ndimage.label(open_holes, structure=np.ones((3, 3)))
            stats = _open_hole_fill(values, known, holes, chart | known, open_labels, texel_mm, seed)
            inside = np.where(open_holes[..., None], stats, inside)
    inside = np.where(known[..., None], x, inside)
    # The gutter from the whole (filled) chart, so it continues the holes' values too.
    source = chart | known
    gutter = ~source
    if pad is not None:
        dist = ndimage.distance_transform_cdt(~source, metric="chessboard")
        gutter &= dist <= pad
    out = np.where(gutter[..., None], push_pull(inside, source), inside)
    if pad is not None:
        out = np.where((~source & ~gutter)[..., None], 0.0, out)
    dtype = np.float64 if img.dtype == np.float64 else np.float32
    out = out.astype(dtype)
    return (out[..., 0] if squeeze else out), (holes | gutter)
